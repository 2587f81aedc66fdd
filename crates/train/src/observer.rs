//! What every training loop reports while it runs — the sequence learners', CQL's and
//! SAC's: one update ([`StepLog`]), one finished epoch ([`EpochLog`]), and the
//! [`TrainObserver`] that sees them (the CLI's progress bar, or [`Quiet`]).

use serde::{Deserialize, Serialize};

/// One update, as logged.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepLog {
    pub epoch: usize,
    pub step: usize,
    pub loss: f64,
    pub lr: f64,
    pub grad_norm: f64,
    /// Mean teacher entropy and mean weight of the batch (student only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub teacher_entropy: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_weight: Option<f64>,
}

/// One line of a sequence run's `log.jsonl`, as read back: `{"kind": "step", …}` or
/// `{"kind": "epoch", …}`.
#[derive(Clone, Debug, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum LogLine {
    Step(StepLog),
    Epoch(EpochLog),
}

/// One finished epoch, as logged.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub steps: usize,
    pub train_loss: f64,
    /// Unweighted cross-entropy and accuracy on the held-out episodes.
    pub validation_loss: Option<f64>,
    pub validation_accuracy: Option<f64>,
    /// Per action (id order): the share of held-out steps with that label that the model
    /// predicts (greedily); `None` for an action that never is the label.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub validation_recall: Vec<Option<f64>>,
    pub seconds: f64,
    pub steps_per_s: f64,
}

/// What a training loop reports while it runs.
pub trait TrainObserver {
    fn start(&mut self, _steps_done: usize, _steps_total: usize) {}
    fn step(&mut self, _log: &StepLog) {}
    fn epoch(&mut self, _log: &EpochLog) {}
    /// A free-form status line (SAC: episodes, return, collision rate).
    fn message(&mut self, _message: &str) {}
}

/// An observer that ignores everything.
pub struct Quiet;
impl TrainObserver for Quiet {}
