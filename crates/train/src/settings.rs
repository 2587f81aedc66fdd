//! The TOML files that `--config` reads: a sequence model's ([`TrainFile`]: `[model]`,
//! `[train]`, `[student]`) and the value-based baselines' ([`BaselineFile`]: `[net]`,
//! `[cql]`, `[sac]`). `uwdt train defaults` prints them; every field has the paper's
//! default, and [`TrainFile::validate`] / [`BaselineFile::validate`] check every setting,
//! the network against the simulator too, before any work starts.

use crate::cql::CqlConfig;
use crate::sac::SacConfig;
use crate::{StudentConfig, TrainConfig, TrainError};
use serde::{Deserialize, Serialize};
use uwdt_nn::{ActionNetConfig, ModelConfig};

/// Everything a DT, UWDT or BC run can be configured with.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainFile {
    pub model: ModelConfig,
    pub train: TrainConfig,
    pub student: StudentConfig,
}

impl TrainFile {
    pub fn validate(&self) -> Result<(), TrainError> {
        self.model.validate()?;
        check_plays_simulator(self.model.grid, self.model.actions)?;
        self.train.validate()?;
        self.student.validate()
    }
}

/// The value-based baselines' configuration.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaselineFile {
    pub net: ActionNetConfig,
    pub cql: CqlConfig,
    pub sac: SacConfig,
}

impl BaselineFile {
    pub fn validate(&self) -> Result<(), TrainError> {
        self.net.validate()?;
        check_plays_simulator(self.net.grid, self.net.actions)?;
        self.cql.validate()?;
        self.sac.validate()
    }
}

/// A network must take the simulator's grid and give one output per meta-action.
pub fn check_plays_simulator(grid: [usize; 3], actions: usize) -> Result<(), TrainError> {
    let want = uwdt_sim::observation::OccupancyGrid::new(Default::default()).shape();
    if grid != want {
        return Err(TrainError::Config(format!(
            "model grid {grid:?}: the simulator's occupancy grid is {want:?}"
        )));
    }
    let n = uwdt_sim::MetaAction::ALL.len();
    if actions != n {
        return Err(TrainError::Config(format!(
            "model actions = {actions}: the simulator has {n} meta-actions (expected {n})"
        )));
    }
    Ok(())
}
