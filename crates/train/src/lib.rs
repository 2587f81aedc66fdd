//! # uwdt-train — learning from the expert dataset
//!
//! Owns what happens between the dataset and a checkpoint: returns-to-go and windows of K
//! steps ([`sequence`]), the teacher's entropy weights of the student ([`weights`]), AdamW
//! with warm-up and gradient clipping ([`optim`]), and the training loop with its run
//! directory — JSONL log, validation loss, per-epoch checkpoints, resumption
//! ([`trainer`]); every loop reports through one [`observer`]. The value-based baselines learn from one-step [`transitions`]: discrete
//! CQL offline on the dataset ([`cql`]) and discrete SAC online in the simulator
//! ([`sac`]). A finished run folder is opened, typed, and turned into a policy by
//! [`run`]; a student's teacher (its run and `entropy.json`) by [`teacher`]. The networks
//! themselves are `uwdt-nn`'s.

pub mod cql;
pub mod observer;
pub mod optim;
pub mod run;
mod run_dir;
pub mod sac;
pub mod sequence;
pub mod settings;
pub mod teacher;
pub mod trainer;
pub mod transitions;
pub mod weights;

pub use run::{open_run, PlayOptions, Run, RunKind};
pub use run_dir::{check_progress_record, reseal_progress_record};
pub use sequence::{returns_to_go, Sequences};
pub use trainer::{
    train, Objective, RunConfig, StudentConfig, Summary, Teacher, TrainConfig, TrainObserver,
};
pub use weights::{EntropyRange, EntropyWeights, WeightError};

use std::path::PathBuf;

/// Most epochs of a sequence learner (the paper: 20; the paper preset: 30).
pub const MAX_EPOCHS: usize = 100_000;
/// Largest mini-batch of any learner (the paper: 16).
pub const MAX_BATCH: usize = 4096;
/// Most updates (CQL) or environment steps (SAC) of a run, and the longest intervals.
pub const MAX_UPDATES: usize = 100_000_000;

/// Why training cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{0}")]
    Config(String),
    #[error("{file}: {message}")]
    Io { file: PathBuf, message: String },
    #[error("cannot resume: {0}")]
    Resume(String),
    #[error("training diverged: {0}")]
    Diverged(String),
    /// Another process holds the run folder's lock.
    #[error("{0}")]
    Busy(String),
    #[error(transparent)]
    Weights(#[from] WeightError),
    #[error(transparent)]
    Model(#[from] uwdt_nn::ModelError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}
