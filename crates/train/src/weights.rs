//! The student's token weights (Sec. IV-B, Algorithm 1): w̃_t = H_t^β with
//! β = ln r / ln(H_max / H_min), normalised to batch mean 1 over the valid tokens (eq. 10),
//! clipped at w_max (eq. 11). H_t is the frozen teacher's entropy (eq. 7).
//!
//! [`sample_weights`] is the one place a training token's loss weight is made from its
//! parts: this entropy weight, the class balance and the criticality.

use serde::{Deserialize, Serialize};

/// The teacher's entropy range under deployment (`uwdt entropy`), in nats.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EntropyRange {
    pub h_min: f64,
    pub h_max: f64,
}

/// Why weights cannot be formed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WeightError {
    #[error("H_max ({h_max}) must be larger than H_min ({h_min}): the teacher's entropy did not vary, so β = ln r / ln(H_max/H_min) is undefined")]
    FlatEntropy { h_min: f64, h_max: f64 },
    #[error("r must be > 1 (got {0})")]
    Ratio(f64),
    #[error("w_max must be ≥ 1 (got {0}): the weights have batch mean 1")]
    Ceiling(f64),
    #[error("the entropy floor must be > 0 (got {0})")]
    Floor(f64),
    #[error("entropies must be finite and ≥ 0 (got {0})")]
    Entropy(f64),
}

/// The weight mapping of one student run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EntropyWeights {
    pub beta: f64,
    pub w_max: f64,
    /// Entropies (H_min, and every token's H_t) are floored here: a teacher that is
    /// certain to machine precision (H = 0) would make ln(H_max/H_min) infinite and H^β 0.
    pub h_floor: f64,
}

impl EntropyWeights {
    /// β from the deployment range and the desired max/min weight ratio `r`.
    pub fn new(
        range: &EntropyRange,
        r: f64,
        w_max: f64,
        h_floor: f64,
    ) -> Result<Self, WeightError> {
        if !(r > 1.0 && r.is_finite()) {
            return Err(WeightError::Ratio(r));
        }
        if !(w_max >= 1.0 && w_max.is_finite()) {
            return Err(WeightError::Ceiling(w_max));
        }
        if !(h_floor > 0.0 && h_floor.is_finite()) {
            return Err(WeightError::Floor(h_floor));
        }
        for h in [range.h_min, range.h_max] {
            if !(h >= 0.0 && h.is_finite()) {
                return Err(WeightError::Entropy(h));
            }
        }
        let (lo, hi) = (range.h_min.max(h_floor), range.h_max.max(h_floor));
        if hi <= lo {
            return Err(WeightError::FlatEntropy {
                h_min: range.h_min,
                h_max: range.h_max,
            });
        }
        Ok(Self {
            beta: r.ln() / (hi / lo).ln(),
            w_max,
            h_floor,
        })
    }

    /// Per-token weights w̄_t from the teacher's entropies; 0 at invalid tokens.
    pub fn weights(&self, entropy: &[f64], valid: &[bool]) -> Result<Vec<f32>, WeightError> {
        let mut raw = vec![0f64; entropy.len()];
        let (mut sum, mut m) = (0.0, 0usize);
        for ((w, h), v) in raw.iter_mut().zip(entropy).zip(valid) {
            if *v {
                if !(*h >= 0.0 && h.is_finite()) {
                    return Err(WeightError::Entropy(*h));
                }
                *w = h.max(self.h_floor).powf(self.beta);
                sum += *w;
                m += 1;
            }
        }
        if m == 0 {
            return Ok(vec![0.0; entropy.len()]);
        }
        let mean = sum / m as f64;
        Ok(raw
            .iter()
            .zip(valid)
            .map(|(w, v)| {
                if *v {
                    (w / mean).min(self.w_max) as f32
                } else {
                    0.0
                }
            })
            .collect())
    }
}

/// The loss weight of every token of a batch: its entropy weight (`entropy`, 1 without a
/// teacher) × its label's class weight (`class_weights[target]`, 1 for a label past the
/// table) × its criticality (`criticality`, when `train.criticality` > 0), multiplied in
/// that order.
pub fn sample_weights(
    entropy: &[f32],
    targets: &[u32],
    class_weights: &[f32],
    criticality: Option<&[f32]>,
) -> Vec<f32> {
    let mut w: Vec<f32> = entropy
        .iter()
        .zip(targets)
        .map(|(w, &t)| w * class_weights.get(t as usize).copied().unwrap_or(1.0))
        .collect();
    if let Some(c) = criticality {
        w.iter_mut().zip(c).for_each(|(w, c)| *w *= c);
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_and_weights_match_a_hand_computation() {
        // H_min = 0.1, H_max = 0.4, r = 2 → β = ln 2 / ln 4 = 0.5
        let w = EntropyWeights::new(
            &EntropyRange {
                h_min: 0.1,
                h_max: 0.4,
            },
            2.0,
            1.5,
            1e-6,
        )
        .unwrap();
        assert!((w.beta - 0.5).abs() < 1e-12);
        // tokens H = 0.1, 0.4, (padding), 1.6: w̃ = 0.316, 0.632, 1.265; mean 0.738
        let got = w
            .weights(&[0.1, 0.4, 7.0, 1.6], &[true, true, false, true])
            .unwrap();
        let raw = [0.1f64.sqrt(), 0.4f64.sqrt(), 1.6f64.sqrt()];
        let mean = raw.iter().sum::<f64>() / 3.0;
        let want = [raw[0] / mean, raw[1] / mean, 0.0, (raw[2] / mean).min(1.5)];
        for (g, w) in got.iter().zip(&want) {
            assert!((*g as f64 - w).abs() < 1e-6, "{g} vs {w}");
        }
        assert_eq!(got[3], 1.5); // 1.265 / 0.738 = 1.71 → clipped
                                 // the paper's r = 1.3: the dynamic range over [H_min, H_max] is r
        let w = EntropyWeights::new(
            &EntropyRange {
                h_min: 0.05,
                h_max: 1.2,
            },
            1.3,
            10.0,
            1e-6,
        )
        .unwrap();
        assert!(((1.2f64 / 0.05).powf(w.beta) - 1.3).abs() < 1e-12);
    }

    #[test]
    fn degenerate_ranges_are_errors_or_floored_never_nan() {
        let r = |lo, hi| EntropyRange {
            h_min: lo,
            h_max: hi,
        };
        assert!(matches!(
            EntropyWeights::new(&r(0.3, 0.3), 1.3, 1.5, 1e-6),
            Err(WeightError::FlatEntropy { .. })
        ));
        assert!(matches!(
            EntropyWeights::new(&r(0.0, 0.0), 1.3, 1.5, 1e-6),
            Err(WeightError::FlatEntropy { .. })
        ));
        assert!(EntropyWeights::new(&r(0.1, 0.5), 1.0, 1.5, 1e-6).is_err());
        assert!(EntropyWeights::new(&r(0.1, 0.5), 1.3, 0.9, 1e-6).is_err());
        assert!(EntropyWeights::new(&r(f64::NAN, 0.5), 1.3, 1.5, 1e-6).is_err());
        // H_min = 0 is floored: β finite, zero-entropy tokens get the floor's weight
        let w = EntropyWeights::new(&r(0.0, 1.0), 1.3, 1.5, 1e-6).unwrap();
        assert!(w.beta.is_finite() && w.beta > 0.0);
        let got = w.weights(&[0.0, 1.0, 0.5], &[true; 3]).unwrap();
        assert!(got.iter().all(|v| v.is_finite() && *v > 0.0));
        assert!(w.weights(&[f64::NAN], &[true]).is_err());
        assert_eq!(
            w.weights(&[0.2, 0.3], &[false, false]).unwrap(),
            vec![0.0, 0.0]
        );
    }

    /// A sample's weight is the product of its parts, each 1 where it is off.
    #[test]
    fn a_samples_weight_is_the_product_of_its_parts() {
        let entropy = [1.5f32, 0.5, 1.0];
        let targets = [0u32, 1, 7];
        let class = [2.0f32, 0.25];
        assert_eq!(
            sample_weights(&entropy, &targets, &class, None),
            vec![3.0, 0.125, 1.0]
        );
        assert_eq!(
            sample_weights(&entropy, &targets, &class, Some(&[0.5, 4.0, 3.0])),
            vec![1.5, 0.5, 3.0]
        );
        // nothing on: every weight 1
        assert_eq!(
            sample_weights(&[1.0; 2], &[0, 1], &[1.0, 1.0], None),
            vec![1.0, 1.0]
        );
    }
}
