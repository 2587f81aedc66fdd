//! A training run folder as a whole: which algorithm made it, its configuration (read once
//! from `config.json`, typed), its network, and the policy it plays. Every consumer of a
//! run — evaluation, the student's teacher, the entropy report, the study — opens it here.

use crate::cql::CqlRunConfig;
use crate::sac::SacRunConfig;
use crate::trainer::{Objective, RunConfig};
use crate::TrainError;
use std::path::{Path, PathBuf};
use uwdt_nn::{ActionNet, ActionNetPolicyFactory, DtPolicyFactory, Model, Outputs, PlaySettings};
use uwdt_policy::PolicyFactory;

/// What made a run, with its configuration.
#[derive(Clone, Debug, PartialEq)]
pub enum RunKind {
    /// A sequence model: DT, UWDT or BC (`RunConfig::objective` says which).
    Sequence(Box<RunConfig>),
    Cql(Box<CqlRunConfig>),
    Sac(Box<SacRunConfig>),
}

/// An opened run folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    pub dir: PathBuf,
    pub kind: RunKind,
}

/// How a run's policy plays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlayOptions {
    /// Sample the action instead of taking the most likely one (sequence models, SAC).
    pub sample: bool,
    /// Return-to-go asked for at the first step (sequence models; default: the run's).
    pub target_return: Option<f64>,
}

fn bad(file: &Path, message: String) -> TrainError {
    TrainError::Io {
        file: file.to_path_buf(),
        message,
    }
}

/// Opens the run in `dir`: reads and checks its `config.json`. Runs of CQL and SAC carry an
/// `"algorithm"` field; a configuration without one is a sequence model's (DT, UWDT, BC).
pub fn open_run(dir: &Path) -> Result<Run, TrainError> {
    let f = dir.join("config.json");
    let text = uwdt_store::read_to_string(&f).map_err(|e| bad(&f, e.to_string()))?;
    let raw: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(&f, format!("not JSON: {e}")))?;
    let kind = match raw.get("algorithm") {
        None => RunKind::Sequence(Box::new(uwdt_store::from_json(&text).map_err(|e| {
            bad(&f, format!("not a uwdt run config (DT, UWDT or BC): {e}"))
        })?)),
        Some(serde_json::Value::String(a)) if a == "cql" => RunKind::Cql(Box::new(
            uwdt_store::from_json(&text).map_err(|e| bad(&f, format!("not a CQL run config: {e}")))?,
        )),
        Some(serde_json::Value::String(a)) if a == "sac" => RunKind::Sac(Box::new(
            uwdt_store::from_json(&text).map_err(|e| bad(&f, format!("not a SAC run config: {e}")))?,
        )),
        Some(other) => {
            return Err(bad(
                &f,
                format!("field `algorithm`: {other}, expected \"cql\" or \"sac\" (or no field: a DT, UWDT or BC run)"),
            ))
        }
    };
    // the network it describes, checked here so that an edited size is named with the file
    let net = match &kind {
        RunKind::Sequence(c) => c.model.validate(),
        RunKind::Cql(c) => c.net.validate(),
        RunKind::Sac(c) => c.net.validate(),
    };
    net.map_err(|e| bad(&f, e.to_string()))?;
    Ok(Run {
        dir: dir.to_path_buf(),
        kind,
    })
}

impl Run {
    /// The folder's name, the policy's name in reports.
    pub fn name(&self) -> String {
        self.dir
            .file_name()
            .map_or("run".into(), |n| n.to_string_lossy().into_owned())
    }

    /// `dt`, `uwdt`, `bc`, `cql` or `sac`.
    pub fn algorithm(&self) -> &'static str {
        match &self.kind {
            RunKind::Sequence(c) => match c.objective {
                Objective::Dt => "dt",
                Objective::Bc => "bc",
                Objective::Uwdt { .. } => "uwdt",
            },
            RunKind::Cql(_) => "cql",
            RunKind::Sac(_) => "sac",
        }
    }

    /// The saved policy network's file, which must exist.
    fn model_file(&self) -> Result<PathBuf, TrainError> {
        let f = self.dir.join("model.safetensors");
        if !f.exists() {
            return Err(TrainError::Config(format!(
                "{} has no model.safetensors yet: no epoch of that run has finished",
                self.dir.display()
            )));
        }
        Ok(f)
    }

    /// A sequence run's configuration and model (a teacher, for instance).
    pub fn sequence_model(&self) -> Result<(&RunConfig, Model), TrainError> {
        let RunKind::Sequence(cfg) = &self.kind else {
            return Err(TrainError::Config(format!(
                "{} is a {} run, not a DT, UWDT or BC run",
                self.dir.display(),
                self.algorithm().to_uppercase()
            )));
        };
        let model = Model::load(cfg.model.clone(), &self.model_file()?)?;
        Ok((cfg, model))
    }

    /// A sequence run's player (DT, UWDT, BC) with its return target.
    pub fn sequence_policy(&self, opts: &PlayOptions) -> Result<DtPolicyFactory, TrainError> {
        let (cfg, model) = self.sequence_model()?;
        let settings = PlaySettings {
            target_return: opts.target_return.unwrap_or(cfg.target_return),
            rtg_scale: cfg.train.rtg_scale,
            gamma: cfg.train.gamma,
            sample: opts.sample,
        };
        Ok(DtPolicyFactory::new(self.name(), model, settings)?)
    }

    /// The policy the run plays: a sequence model with its return target, CQL greedy in Q,
    /// or SAC's actor.
    pub fn policy(&self, opts: &PlayOptions) -> Result<Box<dyn PolicyFactory>, TrainError> {
        let (net_cfg, outputs) = match &self.kind {
            RunKind::Sequence(_) => return Ok(Box::new(self.sequence_policy(opts)?)),
            RunKind::Cql(c) => {
                if opts.sample || opts.target_return.is_some() {
                    return Err(TrainError::Config(
                        "--sample and --target-return do not apply to a CQL run (it plays the best Q-value)".into(),
                    ));
                }
                (c.net.clone(), Outputs::Values)
            }
            RunKind::Sac(c) => {
                if opts.target_return.is_some() {
                    return Err(TrainError::Config(
                        "--target-return does not apply to a SAC run".into(),
                    ));
                }
                (
                    c.net.clone(),
                    Outputs::Logits {
                        sample: opts.sample,
                    },
                )
            }
        };
        let net = ActionNet::load(net_cfg, &self.model_file()?)?;
        let factory = ActionNetPolicyFactory::new(self.name(), &net, outputs)
            .map_err(|e| TrainError::Config(format!("cannot play {}: {e}", self.dir.display())))?;
        Ok(Box::new(factory))
    }
}
