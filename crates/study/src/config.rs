//! What a study is made from: the preset it starts from and every stage's settings
//! (`study.toml`, printed by `uwdt pipeline --print-config`).

use crate::error::{Result, StudyError};
use serde::{Deserialize, Serialize};
use uwdt_expert::MctsConfig;
use uwdt_sim::scenario::ScenarioConfig;
use uwdt_train::settings::{check_plays_simulator, BaselineFile, TrainFile};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// 1,000 expert episodes and short training: every table and figure in about ten
    /// minutes (not the paper's scale).
    Quick,
    /// The paper's scale: 5,400 expert episodes, Table III's training, 100 episodes per density.
    Paper,
}

impl Preset {
    pub const NAMES: [&'static str; 2] = ["quick", "paper"];

    pub fn name(&self) -> &'static str {
        match self {
            Preset::Quick => "quick",
            Preset::Paper => "paper",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "quick" => Some(Preset::Quick),
            "paper" => Some(Preset::Paper),
            _ => None,
        }
    }
}

/// Everything the study is made from (printed, and saved as `study.toml`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyConfig {
    /// The preset it started from (the report says whether it is the paper's scale).
    pub preset: Preset,
    /// The expert that writes the dataset (and is evaluated as a reference).
    pub expert: MctsConfig,
    pub dataset_episodes: usize,
    pub dataset_seed: u64,
    /// DART noise of the data collection (see `uwdt generate --dart-epsilon`).
    pub dataset_dart_epsilon: f64,
    pub dataset_dart_noise: uwdt_dataset::DartNoise,
    /// DT teacher (= the DT baseline), UWDT student and BC share these settings.
    pub sequence: TrainFile,
    pub baselines: BaselineFile,
    pub entropy_episodes: usize,
    pub entropy_seed: u64,
    pub eval_episodes_per_density: usize,
    pub eval_seed: u64,
    pub scenario: ScenarioConfig,
}

impl StudyConfig {
    pub fn of(preset: Preset) -> Self {
        let mut sequence = TrainFile::default();
        let mut baselines = BaselineFile::default();
        let (dataset_episodes, entropy_episodes, eval_episodes_per_density) = match preset {
            Preset::Paper => (5400, 400, 100),
            Preset::Quick => {
                // Table III's learning rate (1e-5) learns nothing in a few hundred updates
                sequence.train.epochs = 12;
                sequence.train.learning_rate = 3e-4;
                baselines.cql.updates = 1500;
                baselines.cql.checkpoint_every = 250;
                baselines.cql.target_update_interval = 250;
                baselines.sac.env_steps = 3000;
                baselines.sac.learning_starts = 500;
                baselines.sac.log_every = 50;
                // 1,000 episodes: where the DT (training seed 0) beats the scripted `faster`
                // policy on the same episodes (300 were too few; other seeds by a thinner
                // margin, `docs/method.md`); 500 episodes per group so that a collision
                // rate's interval is about ±4 points
                (1000, 400, 500)
            }
        };
        Self {
            preset,
            expert: MctsConfig::default(),
            dataset_episodes,
            dataset_seed: 0,
            dataset_dart_epsilon: 0.0,
            dataset_dart_noise: uwdt_dataset::DartNoise::Uniform,
            sequence,
            baselines,
            entropy_episodes,
            entropy_seed: 0,
            eval_episodes_per_density,
            eval_seed: 1000,
            scenario: ScenarioConfig::default(),
        }
    }

    /// Every stage's settings, checked before the first stage runs (not hours later, when
    /// the stage comes).
    pub fn validate(&self) -> Result<()> {
        check_common(
            &self.expert,
            &self.sequence,
            self.eval_seed,
            &[
                ("dataset_episodes", self.dataset_episodes),
                ("entropy_episodes", self.entropy_episodes),
                ("eval_episodes_per_density", self.eval_episodes_per_density),
            ],
        )?;
        Ok(self.baselines.validate()?)
    }

    /// The study as TOML, the form `--config` reads.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(self).map_err(StudyError::toml("the study configuration"))
    }
}

/// What the pipeline and the multi-seed study both check: the expert, the sequence
/// learners' settings, an evaluation seed that leaves room for every group, and episode
/// counts (each named by its field).
pub(crate) fn check_common(
    expert: &MctsConfig,
    sequence: &TrainFile,
    eval_seed: u64,
    counts: &[(&str, usize)],
) -> Result<()> {
    expert.validate()?;
    sequence
        .model
        .validate()
        .map_err(uwdt_train::TrainError::from)?;
    check_plays_simulator(sequence.model.grid, sequence.model.actions)?;
    sequence.train.validate()?;
    if eval_seed
        .checked_add(crate::methods::GROUPS.len() as u64)
        .is_none()
    {
        return Err(StudyError::Config(
            "field `eval_seed`: expected a seed below 2^64 − 4 (group i plays seed eval_seed + i)"
                .into(),
        ));
    }
    for (field, n) in counts {
        crate::check_episodes(*n)
            .map_err(|e| StudyError::Config(format!("field `{field}`: {e}")))?;
    }
    Ok(())
}
