//! A UWDT student's teacher as its run folder holds it: the DT run and its deployment
//! entropy (`RUN/entropy.json`, written by `uwdt entropy`), from which the student's
//! weights are made.

use crate::run_dir::{io, write_atomic};
use crate::trainer::TeacherInfo;
use crate::{open_run, EntropyRange, EntropyWeights, StudentConfig, Teacher, TrainError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `RUN/entropy.json`: the teacher's entropy over greedy deployment (eq. 7).
#[derive(Serialize, Deserialize)]
pub struct EntropyReport {
    pub teacher: PathBuf,
    /// FNV-1a of the teacher's `model.safetensors` when it was measured: a student trains
    /// only on the model the entropy describes (absent in reports of earlier versions,
    /// which a student refuses).
    #[serde(default)]
    pub model: Option<String>,
    pub episodes: usize,
    pub seed: u64,
    pub steps: usize,
    pub h_min: f64,
    pub h_max: f64,
    pub mean: f64,
    pub std: f64,
    /// 1, 5, 25, 50, 75, 95, 99 % quantiles.
    pub quantiles: Vec<(f64, f64)>,
    /// Histogram over [0, ln 5] in 50 bins.
    pub histogram_edges: Vec<f64>,
    pub histogram_counts: Vec<usize>,
    /// The deployment episodes' Table I summary.
    pub summary: serde_json::Value,
}

impl EntropyReport {
    /// The one-line result.
    pub fn line(&self) -> String {
        format!(
            "teacher entropy over {} decisions: H_min {:.5}  H_max {:.5}  mean {:.4} ± {:.4} (nats)",
            self.steps, self.h_min, self.h_max, self.mean, self.std
        )
    }

    pub fn read(path: &Path) -> Result<Self, TrainError> {
        let text = uwdt_store::read_to_string(path).map_err(io(path))?;
        let r: Self = uwdt_store::from_json(&text).map_err(|e| TrainError::Io {
            file: path.to_path_buf(),
            message: format!("not an entropy report: {e}"),
        })?;
        r.check().map_err(|message| TrainError::Io {
            file: path.to_path_buf(),
            message,
        })?;
        Ok(r)
    }

    /// What an entropy over the simulator's actions can be: 0 ≤ H_min ≤ mean ≤ H_max ≤
    /// ln |A|, a finite spread, a decision for each entropy.
    fn check(&self) -> Result<(), String> {
        let most = (uwdt_sim::MetaAction::ALL.len() as f64).ln() + 1e-9;
        let (lo, hi) = (self.h_min, self.h_max);
        if !(0.0 <= lo && lo <= hi && hi <= most) {
            return Err(format!(
                "h_min = {lo}, h_max = {hi}: expected 0 <= h_min <= h_max <= ln 5 = {:.4} nats",
                most
            ));
        }
        if !(lo - 1e-9 <= self.mean && self.mean <= hi + 1e-9) {
            return Err(format!(
                "mean = {}: expected it between h_min and h_max",
                self.mean
            ));
        }
        if !(self.std.is_finite() && self.std >= 0.0) || self.steps == 0 {
            return Err(format!(
                "std = {}, steps = {}: expected a finite std >= 0 over at least one decision",
                self.std, self.steps
            ));
        }
        Ok(())
    }

    /// Writes the report to `path` atomically.
    pub fn write(&self, path: &Path) -> Result<(), TrainError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| TrainError::Io {
            file: path.to_path_buf(),
            message: format!("cannot serialise the entropy report: {e}"),
        })?;
        write_atomic(path, text.as_bytes())
    }
}

/// The FNV-1a (hex) of `run/model.safetensors`: what an entropy report is bound to.
pub fn model_fingerprint(run: &Path) -> Result<String, TrainError> {
    let f = run.join("model.safetensors");
    let bytes = uwdt_store::read(&f).map_err(io(&f))?;
    Ok(format!("{:016x}", uwdt_store::fnv1a64(&bytes)))
}

/// The frozen teacher in `run` with the entropy weights its `entropy.json` gives under the
/// student's settings.
pub fn load_teacher(
    run: &Path,
    student: &StudentConfig,
) -> Result<(Teacher, TeacherInfo), TrainError> {
    let model = open_run(run)
        .and_then(|r| r.sequence_model().map(|(_, m)| m))
        .map_err(|e| {
            TrainError::Config(format!("cannot load the teacher {}: {e}", run.display()))
        })?;
    let ef = run.join("entropy.json");
    if !ef.exists() {
        return Err(TrainError::Config(format!(
            "cannot read {}: run `uwdt entropy --teacher {}` first",
            ef.display(),
            run.display()
        )));
    }
    let report = EntropyReport::read(&ef)?;
    let now = model_fingerprint(run)?;
    if report.model.as_deref() != Some(now.as_str()) {
        return Err(TrainError::Config(format!(
            "{}: field `model` is {}, but {} is now {now}: the entropy was measured on another model (an unfinished or resumed teacher, or another run's report); run `uwdt entropy --teacher {}` again",
            ef.display(),
            report.model.as_deref().unwrap_or("absent"),
            run.join("model.safetensors").display(),
            run.display()
        )));
    }
    let range = EntropyRange {
        h_min: report.h_min,
        h_max: report.h_max,
    };
    let weights =
        EntropyWeights::new(&range, student.r, student.w_max, student.h_floor).map_err(|e| {
            TrainError::Config(format!("teacher entropy range from {}: {e}", ef.display()))
        })?;
    Ok((
        Teacher {
            model,
            weights: weights.clone(),
        },
        TeacherInfo {
            run: run.to_path_buf(),
            range,
            weights,
        },
    ))
}
