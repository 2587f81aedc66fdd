//! The paper's Table I metrics over a set of episodes, overall and by density.

use crate::stats::{Stat, Wilson};
use serde::Serialize;
use std::collections::BTreeMap;
use uwdt_policy::EpisodeRecord;
use uwdt_sim::incident::EgoCollisionKind;
use uwdt_sim::scenario::Density;

/// Min / max / mean / std of the per-step action entropy (Table II).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EntropySummary {
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    pub std: f64,
    pub steps: usize,
}

/// Metrics of a group of episodes (`None` = no episodes in the group).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct GroupSummary {
    pub episodes: usize,
    pub collision_rate: Option<Wilson>,
    pub exit_rate: Option<Wilson>,
    /// Exit reached and no collision.
    pub success_rate: Option<Wilson>,
    pub mean_speed: Option<Stat>,
    pub episode_length_steps: Option<Stat>,
    #[serde(rename = "return")]
    pub episode_return: Option<Stat>,
    pub travel_distance_m: Option<Stat>,
    pub time_to_exit_s: Option<Stat>,
    pub halt_duration_s: Option<Stat>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub action_entropy: Option<EntropySummary>,
    /// Share of episodes ending in each kind of ego collision (keys `into_wreck`,
    /// `ego_struck`, `struck_by_other`; they add up to the collision rate).
    pub collision_kinds: BTreeMap<String, Wilson>,
    /// Share of episodes in which two background vehicles collided.
    pub background_collision_rate: Option<Wilson>,
}

impl GroupSummary {
    pub fn of(eps: &[&EpisodeRecord]) -> Self {
        let n = eps.len();
        let count = |f: &dyn Fn(&EpisodeRecord) -> bool| eps.iter().filter(|e| f(e)).count();
        let stat = |f: &dyn Fn(&EpisodeRecord) -> f64| {
            Stat::of(&eps.iter().map(|e| f(e)).collect::<Vec<_>>())
        };
        let entropies: Vec<f64> = eps
            .iter()
            .flat_map(|e| e.steps.iter().filter_map(|s| s.entropy))
            .collect();
        let action_entropy = Stat::of(&entropies).map(|s| EntropySummary {
            min: entropies.iter().copied().fold(f64::INFINITY, f64::min),
            max: entropies.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            mean: s.mean,
            std: s.std,
            steps: entropies.len(),
        });
        Self {
            episodes: n,
            collision_rate: Wilson::of(count(&|e| e.crashed), n),
            exit_rate: Wilson::of(count(&|e| e.arrived), n),
            success_rate: Wilson::of(count(&|e| e.success()), n),
            mean_speed: stat(&|e| e.mean_speed()),
            episode_length_steps: stat(&|e| e.length() as f64),
            episode_return: stat(&|e| e.episode_return()),
            travel_distance_m: stat(&|e| e.travel_distance_m),
            time_to_exit_s: stat(&|e| e.time_to_exit_s()),
            halt_duration_s: stat(&|e| e.halt_duration_s),
            action_entropy,
            collision_kinds: EgoCollisionKind::ALL
                .iter()
                .filter_map(|k| {
                    let c = count(&|e| e.ego_collision.is_some_and(|c| c.kind == *k));
                    Wilson::of(c, n).map(|w| (k.name().to_string(), w))
                })
                .collect(),
            background_collision_rate: Wilson::of(count(&|e| e.background_collisions > 0), n),
        }
    }
}

/// Summary of an evaluation run, as written by `uwdt eval --json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalSummary {
    pub policy: String,
    pub seed: u64,
    pub density: Option<Density>,
    pub overall: GroupSummary,
    /// Keys `low`, `medium`, `high` (by the episode's drawn N_interact).
    pub by_density: BTreeMap<String, GroupSummary>,
}

impl EvalSummary {
    pub fn of(policy: &str, seed: u64, density: Option<Density>, eps: &[EpisodeRecord]) -> Self {
        let all: Vec<&EpisodeRecord> = eps.iter().collect();
        let by_density = Density::ALL
            .iter()
            .map(|d| {
                let g: Vec<&EpisodeRecord> = eps.iter().filter(|e| e.density == *d).collect();
                (d.name().to_string(), GroupSummary::of(&g))
            })
            .collect();
        Self {
            policy: policy.to_string(),
            seed,
            density,
            overall: GroupSummary::of(&all),
            by_density,
        }
    }
}
