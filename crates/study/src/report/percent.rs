//! Rates and differences in per cent as every report table prints them: one decimal,
//! `mean [lo, hi]`, signed with `+` where the figure is a difference.

use uwdt_eval::{Stat, Wilson};

/// A fraction in per cent (signed with `+` when `signed`).
pub(crate) fn percent(x: f64, signed: bool) -> String {
    if signed {
        format!("{:+.1}", 100.0 * x)
    } else {
        format!("{:.1}", 100.0 * x)
    }
}

/// `mean [lo, hi]` in per cent.
pub(crate) fn interval(mean: f64, ci: [f64; 2], signed: bool) -> String {
    format!(
        "{} [{}, {}]",
        percent(mean, signed),
        percent(ci[0], signed),
        percent(ci[1], signed)
    )
}

/// A rate with its Wilson interval, `–` when there were no episodes.
pub(crate) fn wilson_rate(w: Option<Wilson>) -> String {
    w.map_or("–".into(), |w| interval(w.mean, w.ci95, false))
}

/// A paired difference of rates in percentage points with its interval.
pub(crate) fn paired_points(s: Stat) -> String {
    interval(s.mean, s.ci95, true)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_and_differences_print_as_the_tables_do() {
        assert_eq!(percent(0.0125, false), "1.2");
        assert_eq!(percent(0.0125, true), "+1.2");
        assert_eq!(percent(-0.031, true), "-3.1");
        assert_eq!(interval(0.5, [0.25, 0.75], false), "50.0 [25.0, 75.0]");
        assert_eq!(wilson_rate(None), "–");
        let w = Wilson::of(1, 4).unwrap();
        assert_eq!(
            wilson_rate(Some(w)),
            format!("25.0 [{:.1}, {:.1}]", 100.0 * w.ci95[0], 100.0 * w.ci95[1])
        );
    }
}
