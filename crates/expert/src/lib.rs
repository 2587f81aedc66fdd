//! # uwdt-expert — the MCTS expert
//!
//! UCT (Kocsis & Szepesvári, 2006) over the simulator itself. The world is deterministic
//! after its reset, so the planner's model is exact: each simulation clones the root world
//! and steps it (without observations) along the tree, then rolls out to the horizon.
//! Everything random (untried-action order, roll-outs) comes from a ChaCha20 stream seeded
//! by the episode seed and the decision index, so a plan is a pure function of
//! `(world, config, seed, step)`.
//!
//! Hyper-parameters are the fields of [`MctsConfig`]; defaults are the cheapest setting that
//! meets the expert quality bar (see `docs/expert.md`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use uwdt_policy::{Decision, Policy, PolicyFactory};
use uwdt_sim::{MetaAction, Observation, World};

const N_ACTIONS: usize = 5;

/// The policy used to finish a simulation from a new leaf to the horizon.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RolloutPolicy {
    /// Uniform over the five meta-actions.
    Random,
    /// Always IDLE (keep the target speed).
    Idle,
}

/// Planner settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MctsConfig {
    /// Simulations per decision.
    pub budget: usize,
    /// Look-ahead in decision steps (tree depth + roll-out).
    pub horizon: usize,
    /// Discount of future rewards.
    pub gamma: f64,
    /// UCB1 exploration constant, on values normalised to [0, 1].
    pub exploration: f64,
    pub rollout: RolloutPolicy,
    /// Keep the subtree of the chosen action for the next decision (its visits count
    /// towards the next budget).
    pub reuse_tree: bool,
    /// Weight of a progress term added to the planner's per-step objective: the ego's path
    /// length in the step divided by the distance covered at 16 m/s (so in about [0, 1]).
    /// 0 plans on the paper's normalised reward alone. The dataset always records the
    /// paper's reward.
    pub progress_weight: f64,
}

impl Default for MctsConfig {
    fn default() -> Self {
        Self {
            budget: 30,
            horizon: 8,
            gamma: 0.9,
            exploration: 0.7,
            rollout: RolloutPolicy::Random,
            reuse_tree: false,
            progress_weight: 0.0,
        }
    }
}

/// A bad planner setting, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("MCTS config field `{field}`: {message}")]
pub struct MctsConfigError {
    pub field: &'static str,
    pub message: String,
}

impl MctsConfig {
    pub fn validate(&self) -> Result<(), MctsConfigError> {
        let bad = |field, message: &str| {
            Err(MctsConfigError {
                field,
                message: message.into(),
            })
        };
        if self.budget == 0 {
            return bad("budget", "must be at least 1 simulation");
        }
        if self.horizon == 0 {
            return bad("horizon", "must be at least 1 decision step");
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad("gamma", "must be in (0, 1]");
        }
        if !(self.exploration.is_finite() && self.exploration >= 0.0) {
            return bad("exploration", "must be a finite number >= 0");
        }
        if !(self.progress_weight.is_finite() && self.progress_weight >= 0.0) {
            return bad("progress_weight", "must be a finite number >= 0");
        }
        Ok(())
    }

    /// Largest discounted return over the horizon (per-step objective in [0, 1 + w]).
    fn value_scale(&self) -> f64 {
        let per_step = 1.0 + self.progress_weight;
        per_step
            * if self.gamma == 1.0 {
                self.horizon as f64
            } else {
                (1.0 - self.gamma.powi(self.horizon as i32)) / (1.0 - self.gamma)
            }
    }

    /// The planner's objective for one step: the reward, plus the progress term.
    fn objective(&self, w: &World, reward: f64, distance_before: f64) -> f64 {
        if self.progress_weight == 0.0 {
            return reward;
        }
        let full =
            16.0 * w.config.frames_per_decision() as f64 / w.config.simulation_frequency as f64;
        reward + self.progress_weight * (w.distance_travelled - distance_before) / full
    }
}

/// Visit counts and mean returns of the root's actions after planning.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RootStats {
    pub visits: [u32; N_ACTIONS],
    /// Mean discounted return of each action (0 where unvisited).
    pub values: [f64; N_ACTIONS],
}

const NONE: u32 = u32::MAX;

#[derive(Clone, Debug)]
struct Node {
    visits: u32,
    child: [u32; N_ACTIONS],
    action_visits: [u32; N_ACTIONS],
    action_return: [f64; N_ACTIONS],
    /// The step into this node ended the episode (crash or time).
    terminal: bool,
}

impl Node {
    fn new(terminal: bool) -> Self {
        Self {
            visits: 0,
            child: [NONE; N_ACTIONS],
            action_visits: [0; N_ACTIONS],
            action_return: [0.0; N_ACTIONS],
            terminal,
        }
    }
}

/// The UCT planner.
#[derive(Clone, Debug)]
pub struct Mcts {
    pub config: MctsConfig,
    nodes: Vec<Node>,
    root: u32,
}

impl Mcts {
    pub fn new(config: MctsConfig) -> Result<Self, MctsConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            nodes: Vec::new(),
            root: NONE,
        })
    }

    /// Forgets the tree (start of an episode).
    pub fn reset(&mut self) {
        self.nodes.clear();
        self.root = NONE;
    }

    fn push(&mut self, node: Node) -> u32 {
        self.nodes.push(node);
        (self.nodes.len() - 1) as u32
    }

    /// Plans from `world` with `rng`, returns the chosen action and the root statistics.
    pub fn plan(&mut self, world: &World, rng: &mut ChaCha20Rng) -> (MetaAction, RootStats) {
        if !self.config.reuse_tree || self.root == NONE {
            self.nodes.clear();
            self.root = self.push(Node::new(false));
        }
        let scale = self.config.value_scale();
        let mut path: Vec<(u32, usize, f64)> = Vec::with_capacity(self.config.horizon);
        for _ in 0..self.config.budget {
            let mut w = world.clone();
            let mut node = self.root;
            let mut depth = 0;
            path.clear();
            let mut leaf_value = 0.0;
            loop {
                if depth == self.config.horizon || self.nodes[node as usize].terminal {
                    break;
                }
                let a = self.select(node, scale, rng);
                let d0 = w.distance_travelled;
                let r = w.step(MetaAction::from_id(a).expect("action id"));
                path.push((node, a, self.config.objective(&w, r.reward, d0)));
                depth += 1;
                let child = self.nodes[node as usize].child[a];
                if child == NONE {
                    let id = self.push(Node::new(r.done()));
                    self.nodes[node as usize].child[a] = id;
                    if !r.done() {
                        leaf_value = self.rollout(&mut w, self.config.horizon - depth, rng);
                    }
                    break;
                }
                node = child;
            }
            let mut g = leaf_value;
            for &(n, a, r) in path.iter().rev() {
                g = r + self.config.gamma * g;
                let nd = &mut self.nodes[n as usize];
                nd.visits += 1;
                nd.action_visits[a] += 1;
                nd.action_return[a] += g;
            }
        }
        let root = &self.nodes[self.root as usize];
        let mut stats = RootStats {
            visits: root.action_visits,
            values: [0.0; N_ACTIONS],
        };
        for a in 0..N_ACTIONS {
            if root.action_visits[a] > 0 {
                stats.values[a] = root.action_return[a] / root.action_visits[a] as f64;
            }
        }
        // most visited, ties by value, then by lower action id
        let best = (0..N_ACTIONS)
            .max_by(|&a, &b| {
                (stats.visits[a], stats.values[a])
                    .partial_cmp(&(stats.visits[b], stats.values[b]))
                    .expect("finite values")
                    .then(b.cmp(&a))
            })
            .expect("five actions");
        if self.config.reuse_tree {
            let child = root.child[best];
            self.root = if child == NONE { NONE } else { child };
        }
        (MetaAction::from_id(best).expect("action id"), stats)
    }

    /// UCB1: an untried action first (in random order), else the best upper bound.
    fn select(&self, node: u32, scale: f64, rng: &mut ChaCha20Rng) -> usize {
        let nd = &self.nodes[node as usize];
        let untried = nd.action_visits.iter().filter(|&&v| v == 0).count();
        if untried > 0 {
            let k = rng.gen_range(0..untried);
            return (0..N_ACTIONS)
                .filter(|&a| nd.action_visits[a] == 0)
                .nth(k)
                .expect("k < untried");
        }
        let ln_n = (nd.visits as f64).ln();
        let c = self.config.exploration;
        let mut best = (f64::NEG_INFINITY, 0);
        for a in 0..N_ACTIONS {
            let n = nd.action_visits[a] as f64;
            let u = nd.action_return[a] / n / scale + c * (ln_n / n).sqrt();
            if u > best.0 {
                best = (u, a);
            }
        }
        best.1
    }

    /// Discounted return of the roll-out policy for `steps` decisions (0 after the end).
    fn rollout(&self, w: &mut World, steps: usize, rng: &mut ChaCha20Rng) -> f64 {
        let (mut g, mut discount) = (0.0, 1.0);
        for _ in 0..steps {
            let a = match self.config.rollout {
                RolloutPolicy::Random => {
                    MetaAction::from_id(rng.gen_range(0..N_ACTIONS)).expect("action id")
                }
                RolloutPolicy::Idle => MetaAction::Idle,
            };
            let d0 = w.distance_travelled;
            let r = w.step(a);
            g += discount * self.config.objective(w, r.reward, d0);
            discount *= self.config.gamma;
            if r.done() {
                break;
            }
        }
        g
    }
}

/// The expert as a policy: one plan per decision, seeded by the episode and the step.
#[derive(Clone, Debug)]
pub struct MctsPolicy {
    mcts: Mcts,
    seed: u64,
    step: u64,
    /// Root statistics of the last decision.
    pub last_stats: RootStats,
}

impl MctsPolicy {
    pub fn new(config: MctsConfig) -> Result<Self, MctsConfigError> {
        Ok(Self {
            mcts: Mcts::new(config)?,
            seed: 0,
            step: 0,
            last_stats: RootStats::default(),
        })
    }

    pub fn config(&self) -> &MctsConfig {
        &self.mcts.config
    }

    /// Plans one decision and returns the root statistics with it.
    pub fn plan(&mut self, world: &World) -> (MetaAction, RootStats) {
        let mut rng = ChaCha20Rng::seed_from_u64(self.seed ^ 0x4d43_5453_0000_0000);
        rng.set_stream(self.step);
        self.step += 1;
        let (a, s) = self.mcts.plan(world, &mut rng);
        self.last_stats = s;
        (a, s)
    }
}

impl Policy for MctsPolicy {
    fn begin_episode(&mut self, seed: u64) {
        self.seed = seed;
        self.step = 0;
        self.mcts.reset();
    }

    fn decide(&mut self, world: &World, _obs: Option<&Observation>) -> Decision {
        self.plan(world).0.into()
    }
}

impl PolicyFactory for MctsPolicy {
    fn name(&self) -> String {
        format!(
            "mcts-b{}-h{}",
            self.mcts.config.budget, self.mcts.config.horizon
        )
    }

    fn build(&self) -> Box<dyn Policy> {
        Box::new(self.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use uwdt_sim::scenario::ScenarioConfig;
    use uwdt_sim::RoadNetwork;

    #[test]
    fn planning_is_deterministic_and_counts_the_budget() {
        let net = Arc::new(RoadNetwork::roundabout());
        let w = ScenarioConfig::default()
            .sample(&net, 3, None)
            .unwrap()
            .world;
        let cfg = MctsConfig {
            budget: 40,
            ..MctsConfig::default()
        };
        let mut p1 = MctsPolicy::new(cfg.clone()).unwrap();
        let mut p2 = MctsPolicy::new(cfg).unwrap();
        p1.begin_episode(11);
        p2.begin_episode(11);
        let (a1, s1) = p1.plan(&w);
        let (a2, s2) = p2.plan(&w);
        assert_eq!((a1, s1), (a2, s2));
        assert_eq!(s1.visits.iter().sum::<u32>(), 40);
        assert!(
            s1.visits.iter().all(|&v| v > 0),
            "every root action tried: {s1:?}"
        );
    }

    #[test]
    fn bad_settings_are_named() {
        let e = Mcts::new(MctsConfig {
            budget: 0,
            ..MctsConfig::default()
        })
        .unwrap_err();
        assert_eq!(e.field, "budget");
        let e = Mcts::new(MctsConfig {
            gamma: 1.5,
            ..MctsConfig::default()
        })
        .unwrap_err();
        assert_eq!(e.field, "gamma");
    }
}
