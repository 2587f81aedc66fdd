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
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        serde_json::from_str(&text).map_err(|e| TrainError::Io {
            file: path.to_path_buf(),
            message: format!("not an entropy report: {e}"),
        })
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
