//! The one progress bar of every long command (on stderr): count, unit, rate, an optional
//! message (training: the loss) and the time left.

use indicatif::{ProgressBar, ProgressStyle};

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
