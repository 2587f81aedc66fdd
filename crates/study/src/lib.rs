//! # uwdt-study — the study as a library
//!
//! Owns what turns the crates below into the paper's study: training each method into its
//! run folder ([`learners`]: DT, UWDT, BC, CQL, SAC), the teacher's deployment entropy
//! ([`entropy`]), the study's configuration and presets ([`config`]), stage folders that
//! resume and never overwrite ([`stages`]), the methods and evaluation groups compared
//! ([`methods`]), the whole pipeline ([`pipeline::run`]) and its report ([`report`]:
//! tables, figures, episodes), and the multi-seed study of UWDT against DT with the
//! weighting's ablation ([`seeds::run`]), both made of the same stage builders
//! ([`stages`]). The CLI (`uwdt train`, `uwdt entropy`, `uwdt pipeline`, `uwdt seeds`)
//! only parses its arguments and calls these; long jobs show a progress bar on stderr
//! ([`progress`]).

pub mod calibrate;
pub mod config;
pub mod entropy;
pub mod error;
pub mod learners;
pub mod methods;
pub mod paper;
pub mod pipeline;
pub mod progress;
mod report;
pub mod seeds;
pub mod stages;

pub use config::{Preset, SeedsConfig, StudyConfig};
pub use error::StudyError;
pub use pipeline::run;
pub use stages::{Outcome, PlannedStage, Select};

/// An episode count within [1, `uwdt_dataset::MAX_EPISODES`] (results are kept per
/// episode).
pub fn check_episodes(n: usize) -> Result<(), StudyError> {
    uwdt_dataset::check_episode_count(n)
        .map(|_| ())
        .map_err(|e| StudyError::Config(format!("--episodes {e}")))
}
