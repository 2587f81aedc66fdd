//! The one progress bar of every long command (on stderr): count, unit, rate, an optional
//! message (training: the loss) and the time left.

use indicatif::{ProgressBar, ProgressStyle};
use uwdt_train::observer::{EpochLog, StepLog};
use uwdt_train::TrainObserver;

/// A bar of `n` items of `unit` (0 when the length is set later).
pub fn bar(n: u64, unit: &str) -> ProgressBar {
    let b = ProgressBar::new(n);
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {unit}  {{msg}}  {{per_sec}}  elapsed {{elapsed}}  eta {{eta}}"
        ))
        .expect("template"),
    );
    b
}

/// A training run's bar: updates (or transitions) with the loss, and each epoch's
/// validation figures printed above it.
pub struct TrainBar {
    pub bar: ProgressBar,
    t0: std::time::Instant,
    start_step: usize,
    /// A status line that replaces the loss message (SAC).
    message: Option<String>,
}

impl TrainBar {
    /// A bar counting `unit`; its length comes from the trainer.
    pub fn new(unit: &str) -> Self {
        TrainBar {
            bar: bar(0, unit),
            t0: std::time::Instant::now(),
            start_step: 0,
            message: None,
        }
    }
}

impl TrainObserver for TrainBar {
    fn start(&mut self, done: usize, total: usize) {
        self.bar.set_length(total as u64);
        self.bar.set_position(done as u64);
        self.start_step = done;
        self.t0 = std::time::Instant::now();
    }
    fn step(&mut self, l: &StepLog) {
        self.bar.set_position(l.step as u64 + 1);
        if let Some(m) = &self.message {
            self.bar.set_message(m.clone());
            return;
        }
        let rate =
            (l.step + 1 - self.start_step) as f64 / self.t0.elapsed().as_secs_f64().max(1e-9);
        self.bar.set_message(format!(
            "epoch {} loss {:.4} lr {:.2e} {:.2} steps/s",
            l.epoch + 1,
            l.loss,
            l.lr,
            rate
        ));
    }
    fn message(&mut self, m: &str) {
        self.message = Some(m.to_string());
    }
    fn epoch(&mut self, e: &EpochLog) {
        let recall: Vec<String> = e
            .validation_recall
            .iter()
            .enumerate()
            .filter_map(|(a, r)| {
                let name = uwdt_sim::MetaAction::from_id(a)?.name();
                r.map(|r| format!("{name} {r:.2}"))
            })
            .collect();
        let line = format!(
            "epoch {:>3}: train loss {:.4}  validation loss {}  accuracy {}{}  ({:.0} s, {:.2} steps/s)",
            e.epoch + 1,
            e.train_loss,
            e.validation_loss.map_or("-".into(), |v| format!("{v:.4}")),
            e.validation_accuracy.map_or("-".into(), |v| format!("{v:.3}")),
            if recall.is_empty() {
                String::new()
            } else {
                format!(" (recall: {})", recall.join(", "))
            },
            e.seconds,
            e.steps_per_s
        );
        // a hidden bar (no terminal) prints nothing, not even its println
        if self.bar.is_hidden() {
            eprintln!("{line}");
        } else {
            self.bar.println(line);
        }
    }
}
