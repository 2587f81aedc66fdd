//! One roll-out of a policy in a sampled scenario.

use crate::Policy;
use std::sync::Arc;
use uwdt_sim::incident::{EgoCollision, IncidentLog};
use uwdt_sim::scenario::{Density, ScenarioConfig, ScenarioError};
use uwdt_sim::{Observation, ObservationKind, RoadNetwork};

/// What happened at one decision step (state after the step).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepRecord {
    pub action: usize,
    pub reward: f64,
    pub raw_reward: f64,
    pub speed: f64,
    pub crashed: bool,
    pub arrived: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub entropy: Option<f64>,
}

/// One finished episode.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRecord {
    /// Position in the run (episode `index` of seed `S` has seed `episode_seed(S, index)`).
    pub index: usize,
    pub seed: u64,
    pub n_circ: usize,
    pub n_interact: usize,
    pub density: Density,
    pub steps: Vec<StepRecord>,
    pub crashed: bool,
    pub arrived: bool,
    /// First decision step (1-based) after which the ego was on the exit road.
    pub arrival_step: Option<usize>,
    /// Path length of the ego, summed frame by frame [m].
    pub travel_distance_m: f64,
    /// Simulated time with the ego slower than 1 m/s, frame by frame [s].
    pub halt_duration_s: f64,
    /// Simulated duration of one decision step [s] (7 / 15).
    pub decision_s: f64,
    /// Decision steps of a full-length episode (22).
    pub max_steps: usize,
    /// The ego's collision: into a wreck, into a moving vehicle, or struck by one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ego_collision: Option<EgoCollision>,
    /// Collisions among background vehicles during the episode.
    #[serde(default)]
    pub background_collisions: usize,
}

impl EpisodeRecord {
    pub fn length(&self) -> usize {
        self.steps.len()
    }

    /// Sum of the (normalised) rewards.
    pub fn episode_return(&self) -> f64 {
        self.steps.iter().map(|s| s.reward).sum()
    }

    /// Mean ego speed over the decision steps taken [m/s].
    pub fn mean_speed(&self) -> f64 {
        if self.steps.is_empty() {
            return 0.0;
        }
        self.steps.iter().map(|s| s.speed).sum::<f64>() / self.steps.len() as f64
    }

    /// Simulated time to the exit; a full episode's duration if the exit was never reached.
    pub fn time_to_exit_s(&self) -> f64 {
        self.arrival_step.unwrap_or(self.max_steps) as f64 * self.decision_s
    }

    pub fn success(&self) -> bool {
        self.arrived && !self.crashed
    }
}

/// Derives episode `index`'s scenario seed from a run seed (SplitMix64).
pub fn episode_seed(run_seed: u64, index: usize) -> u64 {
    let mut z = run_seed.wrapping_add(
        (index as u64)
            .wrapping_add(1)
            .wrapping_mul(0x9E37_79B9_7F4A_7C15),
    );
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Plays one episode of `policy` from scenario seed `seed`.
pub fn run_episode(
    config: &ScenarioConfig,
    net: &Arc<RoadNetwork>,
    policy: &mut dyn Policy,
    index: usize,
    seed: u64,
    density: Option<Density>,
) -> Result<EpisodeRecord, ScenarioError> {
    let scenario = config.sample(net, seed, density)?;
    let mut world = scenario.world;
    policy.begin_episode(seed);
    let kind = policy.observation();
    let dt = 1.0 / world.config.simulation_frequency as f64;
    let decision_s = world.config.frames_per_decision() as f64 * dt;
    let max_steps = world.config.max_decisions() as usize;
    let mut steps = Vec::with_capacity(max_steps);
    let mut halt = 0.0;
    let mut arrival_step = None;
    let mut incidents = IncidentLog::new(&world);
    loop {
        let obs = (kind != ObservationKind::None).then(|| Observation::of(kind, &world));
        let decision = policy.decide(&world, obs.as_ref());
        let r = world.step_observed(decision.action, |w| {
            if w.ego().speed.abs() < 1.0 {
                halt += dt;
            }
            incidents.observe(w);
        });
        policy.observe_reward(r.reward);
        steps.push(StepRecord {
            action: decision.action.id(),
            reward: r.reward,
            raw_reward: r.raw_reward,
            speed: r.info.speed,
            crashed: r.info.crashed,
            arrived: r.info.arrived,
            entropy: decision.entropy,
        });
        if r.info.arrived && arrival_step.is_none() {
            arrival_step = Some(steps.len());
        }
        if r.done() {
            return Ok(EpisodeRecord {
                index,
                seed,
                n_circ: scenario.info.n_circ,
                n_interact: scenario.info.n_interact,
                density: Density::of_n_interact(scenario.info.n_interact),
                crashed: r.info.crashed,
                arrived: r.info.arrived,
                arrival_step,
                steps,
                travel_distance_m: r.info.distance_travelled,
                halt_duration_s: halt,
                decision_s,
                max_steps,
                ego_collision: incidents.ego_collision(),
                background_collisions: incidents.background_collisions(),
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ScriptedKind, ScriptedPolicy};
    use uwdt_sim::incident::EgoCollisionKind;

    /// Every crash is explained: one ego collision per crashed episode, none otherwise, and
    /// the scripted policies meet all three kinds.
    #[test]
    fn every_crash_has_a_classified_collision() {
        let net = Arc::new(RoadNetwork::roundabout());
        let cfg = ScenarioConfig::tight();
        let mut kinds = std::collections::HashSet::new();
        for kind in [ScriptedKind::Faster, ScriptedKind::Idle] {
            let mut p = ScriptedPolicy::new(kind);
            for i in 0..150 {
                let e = run_episode(&cfg, &net, &mut p, i, episode_seed(5, i), None).unwrap();
                assert_eq!(e.crashed, e.ego_collision.is_some(), "episode {i}: {e:?}");
                if let Some(c) = e.ego_collision {
                    kinds.insert(c.kind);
                    assert!(c.frame > 0);
                }
            }
        }
        for k in EgoCollisionKind::ALL {
            assert!(kinds.contains(&k), "no {k:?} in 300 scripted episodes");
        }
    }
}
