//! Summary statistics with 95% confidence intervals: Student-t intervals for means and
//! Wilson score intervals for rates.

use serde::Serialize;

/// Mean, sample standard deviation (n - 1) and a 95% confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    pub std: f64,
    pub ci95: [f64; 2],
}

/// A rate with its Wilson score interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Wilson {
    pub mean: f64,
    pub std: f64,
    pub ci95: [f64; 2],
}

/// The `p`-quantile of an ascending sample by the nearest rank round((n − 1)·p); NaN when
/// the sample is empty.
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p.clamp(0.0, 1.0)).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// The median (the mean of the two middle values of an even sample); NaN when empty.
pub fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    let n = xs.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => xs[n / 2],
        _ => 0.5 * (xs[n / 2 - 1] + xs[n / 2]),
    }
}

/// Two-sided 97.5% quantile of Student's t with `df` degrees of freedom.
pub fn t_quantile_975(df: usize) -> f64 {
    const TABLE: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => TABLE[df - 1],
        _ => {
            // Cornish-Fisher expansion around the normal quantile (error < 1e-4 for df > 30)
            let z = 1.959_963_984_540_054_f64;
            let n = df as f64;
            let g1 = (z.powi(3) + z) / 4.0;
            let g2 = (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / 96.0;
            let g3 = (3.0 * z.powi(7) + 19.0 * z.powi(5) + 17.0 * z.powi(3) - 15.0 * z) / 384.0;
            z + g1 / n + g2 / (n * n) + g3 / (n * n * n)
        }
    }
}

impl Stat {
    /// Statistics of a sample; `None` when it is empty.
    pub fn of(xs: &[f64]) -> Option<Self> {
        let n = xs.len();
        if n == 0 {
            return None;
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        if n == 1 {
            return Some(Self {
                mean,
                std: 0.0,
                ci95: [mean, mean],
            });
        }
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        let std = var.sqrt();
        let h = t_quantile_975(n - 1) * std / (n as f64).sqrt();
        Some(Self {
            mean,
            std,
            ci95: [mean - h, mean + h],
        })
    }
}

impl Wilson {
    /// Rate of `k` successes in `n` trials with the Wilson score 95% interval; `std` is the
    /// sample standard deviation of the 0/1 outcomes.
    pub fn of(k: usize, n: usize) -> Option<Self> {
        if n == 0 {
            return None;
        }
        let z = 1.959_963_984_540_054_f64;
        let (kf, nf) = (k as f64, n as f64);
        let p = kf / nf;
        let denom = 1.0 + z * z / nf;
        let centre = (p + z * z / (2.0 * nf)) / denom;
        let half = z * (p * (1.0 - p) / nf + z * z / (4.0 * nf * nf)).sqrt() / denom;
        let std = if n > 1 {
            (p * (1.0 - p) * nf / (nf - 1.0)).sqrt()
        } else {
            0.0
        };
        Some(Self {
            mean: p,
            std,
            ci95: [(centre - half).max(0.0), (centre + half).min(1.0)],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_reference_values() {
        // 0 of 10: [0, 0.2775]; 5 of 10: [0.2366, 0.7634] (standard tables)
        let w = Wilson::of(0, 10).unwrap();
        assert!(w.ci95[0] == 0.0 && (w.ci95[1] - 0.2775).abs() < 1e-3);
        let w = Wilson::of(5, 10).unwrap();
        assert!((w.ci95[0] - 0.2366).abs() < 1e-3 && (w.ci95[1] - 0.7634).abs() < 1e-3);
        assert!(Wilson::of(0, 0).is_none());
    }

    #[test]
    fn quantiles_and_medians_by_rank() {
        let xs = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(quantile_sorted(&xs, 0.0), 1.0);
        assert_eq!(quantile_sorted(&xs, 0.5), 3.0);
        assert_eq!(quantile_sorted(&xs, 0.9), 5.0); // round(3.6)
        assert_eq!(quantile_sorted(&xs, 1.0), 5.0);
        assert!(quantile_sorted(&[], 0.5).is_nan());
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(Vec::new()).is_nan());
    }

    #[test]
    fn mean_interval_uses_student_t() {
        let s = Stat::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.mean, 2.5);
        assert!((s.std - 1.2909944).abs() < 1e-6);
        // t_{0.975,3} = 3.182 → half width 3.182 * 1.29099 / 2 = 2.054
        assert!((s.ci95[1] - 2.5 - 2.054).abs() < 1e-3);
        assert!((t_quantile_975(60) - 2.000).abs() < 1e-3);
        assert!((t_quantile_975(120) - 1.980).abs() < 1e-3);
    }
}
