//! SAC's side of the simulator: the parallel environments, the replay buffer of vehicle
//! poses (grids are recomputed per batch), the counts, and the fingerprint that lets a
//! checkpoint resume by replaying its recorded actions.

use super::{SacRunConfig, TimeLimit};
use crate::transitions::{grids, TransitionBatch};
use crate::TrainError;
use rand::Rng;
use rand_chacha::ChaCha20Rng;
use rayon::prelude::*;
use std::sync::Arc;
use uwdt_sim::observation::{OccupancyGrid, Pose};
use uwdt_sim::{MetaAction, RoadNetwork, World};

/// One stored transition.
pub(super) struct Stored {
    pub(super) s: Arc<Vec<Pose>>,
    pub(super) a: u8,
    pub(super) r: f32,
    pub(super) done: bool,
    pub(super) s2: Arc<Vec<Pose>>,
}

/// A ring buffer of transitions.
pub(super) struct Replay {
    pub(super) items: Vec<Stored>,
    pub(super) next: usize,
    pub(super) capacity: usize,
}

impl Replay {
    pub(super) fn push(&mut self, t: Stored) {
        if self.items.len() < self.capacity {
            self.items.push(t);
        } else {
            self.items[self.next] = t;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    pub(super) fn sample(
        &self,
        b: usize,
        rng: &mut ChaCha20Rng,
        net: &RoadNetwork,
        grid: &OccupancyGrid,
    ) -> TransitionBatch {
        let picks: Vec<&Stored> = (0..b)
            .map(|_| &self.items[rng.gen_range(0..self.items.len())])
            .collect();
        let now: Vec<&[Pose]> = picks.iter().map(|t| t.s.as_slice()).collect();
        let next: Vec<&[Pose]> = picks.iter().map(|t| t.s2.as_slice()).collect();
        TransitionBatch {
            b,
            states: grids(net, grid, &now),
            next_states: grids(net, grid, &next),
            actions: picks.iter().map(|t| t.a as u32).collect(),
            rewards: picks.iter().map(|t| t.r).collect(),
            done: picks.iter().map(|t| f32::from(u8::from(t.done))).collect(),
        }
    }
}

/// One environment and its running episode.
pub(super) struct Env {
    pub(super) world: World,
    pub(super) episode_return: f64,
}

pub(super) fn poses(w: &World) -> Arc<Vec<Pose>> {
    Arc::new(w.vehicles.iter().map(Pose::of).collect())
}

/// The environments, the replay buffer and the counts of what they have produced. Its
/// whole state follows from the seed and the actions taken, which is how a checkpoint
/// restores it (see [`train_sac`]).
pub(super) struct Collector<'a> {
    pub(super) config: &'a SacRunConfig,
    pub(super) net: &'a Arc<RoadNetwork>,
    pub(super) envs: Vec<Env>,
    pub(super) replay: Replay,
    pub(super) episodes_started: usize,
    pub(super) episodes: usize,
    pub(super) transitions: usize,
    /// (return, crashed) of the last 100 finished episodes.
    pub(super) recent: std::collections::VecDeque<(f64, bool)>,
}

impl<'a> Collector<'a> {
    pub(super) fn new(
        config: &'a SacRunConfig,
        net: &'a Arc<RoadNetwork>,
    ) -> Result<Self, TrainError> {
        let mut c = Self {
            config,
            net,
            envs: Vec::new(),
            replay: Replay {
                items: Vec::new(),
                next: 0,
                capacity: config.sac.buffer_capacity,
            },
            episodes_started: 0,
            episodes: 0,
            transitions: 0,
            recent: Default::default(),
        };
        for _ in 0..config.sac.envs {
            let e = c.new_env()?;
            c.envs.push(e);
        }
        Ok(c)
    }

    pub(super) fn new_env(&mut self) -> Result<Env, TrainError> {
        let seed = uwdt_policy::episode_seed(self.config.sac.seed, self.episodes_started);
        self.episodes_started += 1;
        let s = self
            .config
            .scenario
            .sample(self.net, seed, None)
            .map_err(|e| TrainError::Config(format!("scenario: {e}")))?;
        Ok(Env {
            world: s.world,
            episode_return: 0.0,
        })
    }

    /// Every environment's poses (the observations before a vector step).
    pub(super) fn observe(&self) -> Vec<Arc<Vec<Pose>>> {
        self.envs.iter().map(|e| poses(&e.world)).collect()
    }

    /// Steps every environment with its action, in parallel; results in environment order.
    pub(super) fn step(&mut self, actions: &[usize]) -> Vec<uwdt_sim::world::StepResult> {
        self.envs
            .par_iter_mut()
            .zip(actions.par_iter())
            .map(|(e, &a)| e.world.step(MetaAction::from_id(a).expect("5 actions")))
            .collect()
    }

    /// Stores environment `i`'s transition and restarts it if its episode ended. Returns
    /// false (storing nothing) once the run has all its transitions.
    pub(super) fn record(
        &mut self,
        i: usize,
        r: &uwdt_sim::world::StepResult,
        before: &Arc<Vec<Pose>>,
        action: usize,
    ) -> Result<bool, TrainError> {
        if self.transitions >= self.config.sac.env_steps {
            return Ok(false);
        }
        self.envs[i].episode_return += r.reward;
        self.replay.push(Stored {
            s: before.clone(),
            a: action as u8,
            r: self.config.sac.reward.of(r) as f32,
            done: r.terminated || (self.config.sac.time_limit == TimeLimit::Terminal && r.done()),
            s2: poses(&self.envs[i].world),
        });
        self.transitions += 1;
        if r.done() {
            self.episodes += 1;
            self.recent
                .push_back((self.envs[i].episode_return, r.terminated));
            if self.recent.len() > 100 {
                self.recent.pop_front();
            }
            self.envs[i] = self.new_env()?;
        }
        Ok(true)
    }

    /// A fingerprint of every environment's state and the counts, to check that a
    /// checkpoint's actions replay to the state it was written in.
    pub(super) fn fingerprint(&self) -> u64 {
        let mut h = uwdt_store::Fnv1a::default();
        let mut eat = |x: u64| h.write_u64(x);
        eat(self.transitions as u64);
        eat(self.episodes as u64);
        eat(self.episodes_started as u64);
        for e in &self.envs {
            eat(e.episode_return.to_bits());
            eat(e.world.steps);
            eat(e.world.time.to_bits());
            for v in &e.world.vehicles {
                let p = Pose::of(v);
                for x in [p.position[0], p.position[1], p.heading, p.speed] {
                    eat(x.to_bits());
                }
            }
        }
        h.finish()
    }

    pub(super) fn recent_stats(&self) -> (f64, f64) {
        if self.recent.is_empty() {
            return (f64::NAN, f64::NAN);
        }
        let n = self.recent.len() as f64;
        (
            self.recent.iter().map(|r| r.0).sum::<f64>() / n,
            self.recent.iter().filter(|r| r.1).count() as f64 / n,
        )
    }
}
