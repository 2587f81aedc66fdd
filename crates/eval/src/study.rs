//! What the study compares: per-step profiles of speed and reward (the paper's Fig. 3) and
//! paired differences between two policies evaluated on the same seeds.

use crate::stats::Stat;
use serde::Serialize;
use uwdt_policy::EpisodeRecord;

/// Mean and 95% confidence interval of one quantity at each decision step.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepProfile {
    /// Decision steps 1..=max_steps.
    pub step: Vec<usize>,
    pub mean: Vec<f64>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
}

/// Per-step profile of `f(step record)` over episodes. An episode that ended early (a
/// crash) counts as 0 at every later step: a crashed ego earns no reward and does not
/// move, so the curves show the collisions as the paper's do.
pub fn step_profile(
    eps: &[&EpisodeRecord],
    f: impl Fn(&uwdt_policy::StepRecord) -> f64,
) -> StepProfile {
    let steps = eps.iter().map(|e| e.max_steps).max().unwrap_or(0);
    let mut p = StepProfile {
        step: Vec::new(),
        mean: Vec::new(),
        lo: Vec::new(),
        hi: Vec::new(),
    };
    for t in 0..steps {
        let xs: Vec<f64> = eps.iter().map(|e| e.steps.get(t).map_or(0.0, &f)).collect();
        if let Some(s) = Stat::of(&xs) {
            p.step.push(t + 1);
            p.mean.push(s.mean);
            p.lo.push(s.ci95[0]);
            p.hi.push(s.ci95[1]);
        }
    }
    p
}

/// Why two runs cannot be paired.
#[derive(Debug, thiserror::Error)]
#[error("paired comparison: {0}")]
pub struct PairingError(String);

/// Mean of the per-episode differences `f(a_i) − f(b_i)` with its paired Student-t 95%
/// interval; the runs must hold the same episodes (seeds) in the same order.
pub fn paired_difference(
    a: &[EpisodeRecord],
    b: &[EpisodeRecord],
    f: impl Fn(&EpisodeRecord) -> f64,
) -> Result<Stat, PairingError> {
    if a.len() != b.len() {
        return Err(PairingError(format!(
            "{} episodes against {}",
            a.len(),
            b.len()
        )));
    }
    if let Some((x, y)) = a.iter().zip(b).find(|(x, y)| x.seed != y.seed) {
        return Err(PairingError(format!(
            "episode {} has seed {} in one run and {} in the other",
            x.index, x.seed, y.seed
        )));
    }
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| f(x) - f(y)).collect();
    Stat::of(&d).ok_or_else(|| PairingError("no episodes".into()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use uwdt_policy::StepRecord;
    use uwdt_sim::scenario::Density;

    fn ep(seed: u64, speeds: &[f64], crashed: bool) -> EpisodeRecord {
        EpisodeRecord {
            index: 0,
            seed,
            n_circ: 0,
            n_interact: 0,
            density: Density::Low,
            steps: speeds
                .iter()
                .map(|&s| StepRecord {
                    action: 1,
                    reward: s / 10.0,
                    raw_reward: 0.0,
                    speed: s,
                    crashed: false,
                    arrived: false,
                    entropy: None,
                })
                .collect(),
            crashed,
            arrived: !crashed,
            arrival_step: None,
            travel_distance_m: 0.0,
            halt_duration_s: 0.0,
            decision_s: 7.0 / 15.0,
            max_steps: 3,
            ego_collision: None,
            background_collisions: 0,
        }
    }

    #[test]
    fn profiles_pad_ended_episodes_with_zero() {
        let a = ep(1, &[10.0, 12.0, 14.0], false);
        let b = ep(2, &[8.0], true);
        let p = step_profile(&[&a, &b], |s| s.speed);
        assert_eq!(p.step, vec![1, 2, 3]);
        assert_eq!(p.mean, vec![9.0, 6.0, 7.0]);
        // n = 2: t = 12.706, sd of (10, 8) = √2 → half width 12.706 · √2 / √2
        assert!((p.hi[0] - 9.0 - 12.706).abs() < 1e-3);
    }

    #[test]
    fn paired_differences_need_the_same_seeds() {
        let a = vec![ep(1, &[1.0], true), ep(2, &[1.0], false)];
        let b = vec![ep(1, &[1.0], false), ep(2, &[1.0], false)];
        let d = paired_difference(&a, &b, |e| f64::from(u8::from(e.crashed))).unwrap();
        assert_eq!(d.mean, 0.5);
        let c = vec![ep(1, &[1.0], true), ep(3, &[1.0], false)];
        let e = paired_difference(&a, &c, |e| e.length() as f64).unwrap_err();
        assert!(e.to_string().contains("seed 2"), "{e}");
    }
}
