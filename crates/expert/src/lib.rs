//! # uwdt-expert — the MCTS expert
//!
//! UCT (Kocsis & Szepesvári, 2006) over the simulator itself. The world is deterministic
//! after its reset, so the planner's model is exact: each simulation clones the root world
//! and steps it (without observations) along the tree, then rolls out to the horizon.
//! Everything random (untried-action order, roll-outs) comes from a ChaCha20 stream seeded
//! by the episode seed and the decision index, so a plan is a pure function of
//! `(world, config, seed, step)`.
//!
//! Hyper-parameters are the fields of [`MctsConfig`]. The defaults make a *decisive* expert:
//! idle roll-outs, expansion and near-tie breaking in a fixed preference order and the root
//! action chosen by value, so a decision is a function of the state alone (re-planned with
//! any seed it is the same; [`consistency`] measures that) and meets the quality bar (see
//! `docs/expert.md`). [`MctsConfig::legacy`] is the earlier most-visited expert.

pub mod consistency;
pub mod relabel;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;
use uwdt_policy::{Decision, Policy, PolicyFactory};
use uwdt_sim::road::{NodeId, RoadId, RouteLane};
use uwdt_sim::vehicle::Driver;
use uwdt_sim::{MetaAction, Observation, RoadNetwork, World};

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

/// How the root's action is chosen once the budget is spent.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DecisionRule {
    /// The most visited action (ties by mean return, then by lower id): UCT's usual rule.
    Visits,
    /// The best mean return; among the actions within `value_tolerance` of it, the first in
    /// [`PREFERENCE`]. Near-equal actions then always give the same label.
    Value,
}

/// Which action a new node tries first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Expansion {
    /// Uniformly among the untried actions.
    Random,
    /// The first untried action in [`PREFERENCE`].
    Preference,
}

/// What the planner knows of the other vehicles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Belief {
    /// Everything: the simulator's exact state, so the exact future.
    Exact,
    /// What an observer could know: poses and speeds exactly, but each simulation draws the
    /// hidden variables of every background vehicle anew — its destination (uniform over
    /// `destinations`, among those still reachable), its ring-lane preference, its IDM
    /// exponent DELTA and the phase of its lane-change timer (determinised MCTS).
    Observer,
}

/// Which background vehicles the planner knows of.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Visibility {
    /// Every vehicle of the world.
    #[default]
    All,
    /// Only the vehicles whose centre lies in the window of the policies' occupancy grid
    /// (100 m × 82 m around the ego, `GridConfig::default()`): the others are removed from
    /// the planning copy, so the decision depends on what the learners see.
    Grid,
}

impl Visibility {
    fn is_all(&self) -> bool {
        *self == Visibility::All
    }
}

/// Order of preference among near-equal actions: keep moving (FASTER, IDLE), then brake,
/// then lane changes (each costs reward).
pub const PREFERENCE: [MetaAction; N_ACTIONS] = [
    MetaAction::Faster,
    MetaAction::Idle,
    MetaAction::Slower,
    MetaAction::LaneLeft,
    MetaAction::LaneRight,
];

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
    /// How the root action is chosen.
    pub decision: DecisionRule,
    /// With `decision = "value"`: actions whose mean return is within this of the best
    /// count as equal (in units of the discounted return).
    pub value_tolerance: f64,
    /// Which untried action a node expands first.
    pub expansion: Expansion,
    /// What the planner knows of the other vehicles.
    pub belief: Belief,
    /// With `belief = "observer"`: the destinations a background vehicle may have (node names).
    pub destinations: Vec<String>,
    /// Safety margin [m]: a step that ends with another vehicle's centre closer than this
    /// to the ego's costs the planner `margin_penalty` (0 = off). Planning only; the dataset
    /// records the paper's reward.
    pub safety_margin: f64,
    pub margin_penalty: f64,
    /// Which background vehicles the planner knows of (written only when not `all`, so
    /// the settings of earlier datasets keep their hash).
    #[serde(skip_serializing_if = "Visibility::is_all")]
    pub visibility: Visibility,
    /// With `belief = "observer"`: how the belief is sampled. 0 (the default) draws the
    /// hidden variables anew in every simulation of one tree. K > 0 plans by perfect-
    /// information Monte Carlo: K determinised worlds are drawn once per decision, each is
    /// planned with `budget` simulations as an exact world, and the root's action values
    /// are averaged over the K draws — every root action is valued on the same draws
    /// (common random numbers), so a close call is decided by the mean, not by which
    /// draws each action happened to meet. Written only when not 0 (earlier hashes stand).
    #[serde(skip_serializing_if = "is_zero")]
    pub particles: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl Default for MctsConfig {
    fn default() -> Self {
        Self {
            budget: 30,
            horizon: 8,
            gamma: 0.9,
            exploration: 0.7,
            rollout: RolloutPolicy::Idle,
            reuse_tree: false,
            progress_weight: 0.0,
            decision: DecisionRule::Value,
            value_tolerance: 0.02,
            expansion: Expansion::Preference,
            belief: Belief::Exact,
            destinations: vec!["exr".into(), "nxr".into(), "wxr".into()],
            safety_margin: 0.0,
            margin_penalty: 0.5,
            visibility: Visibility::All,
            particles: 0,
        }
    }
}

impl MctsConfig {
    /// The expert before the decisive defaults: most-visited root action, random expansion
    /// order, random roll-outs (its labels were decided by the planner's coin; see
    /// `docs/expert.md`).
    pub fn legacy() -> Self {
        Self {
            decision: DecisionRule::Visits,
            expansion: Expansion::Random,
            rollout: RolloutPolicy::Random,
            ..Self::default()
        }
    }
}

/// Most simulations per decision.
pub const MAX_BUDGET: usize = 1_000_000;
/// Longest look-ahead, in decision steps.
pub const MAX_HORIZON: usize = 1_000;
/// Most belief draws per decision.
pub const MAX_PARTICLES: usize = 10_000;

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
        if !(1..=MAX_BUDGET).contains(&self.budget) {
            return bad("budget", "must be in [1, 1000000] simulations");
        }
        if !(1..=MAX_HORIZON).contains(&self.horizon) {
            return bad("horizon", "must be in [1, 1000] decision steps");
        }
        if !(self.gamma > 0.0 && self.gamma <= 1.0) {
            return bad("gamma", "must be in (0, 1]");
        }
        // the planner's values are normalised rewards in [0, 1] per step: its constants are
        // bounded by what can matter on that scale (a larger one only overflows sums)
        if !(0.0..=100.0).contains(&self.exploration) {
            return bad(
                "exploration",
                "must be in [0, 100] (values are normalised to [0, 1])",
            );
        }
        if !(0.0..=100.0).contains(&self.progress_weight) {
            return bad("progress_weight", "must be in [0, 100]");
        }
        if !(0.0..=100.0).contains(&self.safety_margin) {
            return bad("safety_margin", "must be in [0, 100] metres");
        }
        if !(0.0..=100.0).contains(&self.margin_penalty) {
            return bad(
                "margin_penalty",
                "must be in [0, 100] (a step earns at most 1)",
            );
        }
        if !(0.0..=1.0).contains(&self.value_tolerance) {
            return bad(
                "value_tolerance",
                "must be in [0, 1] (values are normalised to [0, 1])",
            );
        }
        if self.particles > MAX_PARTICLES {
            return bad("particles", "must be in [0, 10000] belief draws");
        }
        if self.particles > 0 && self.belief != Belief::Observer {
            return bad(
                "particles",
                "belief draws need belief = \"observer\" (0 with belief = \"exact\")",
            );
        }
        if self.particles > 0 && self.reuse_tree {
            return bad(
                "particles",
                "cannot be combined with reuse_tree (each draw plans its own tree)",
            );
        }
        if self.belief == Belief::Observer {
            if self.destinations.is_empty() {
                return bad(
                    "destinations",
                    "must name at least one node when belief = \"observer\"",
                );
            }
            // the scenario always runs on the roundabout network
            let net = RoadNetwork::roundabout();
            if let Some(n) = self.destinations.iter().find(|n| net.node(n).is_none()) {
                return Err(MctsConfigError {
                    field: "destinations",
                    message: format!("no node {n:?} in the roundabout network"),
                });
            }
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
        let mut g = reward;
        if self.progress_weight != 0.0 {
            let full =
                16.0 * w.config.frames_per_decision() as f64 / w.config.simulation_frequency as f64;
            g += self.progress_weight * (w.distance_travelled - distance_before) / full;
        }
        if self.safety_margin > 0.0 && !w.ego().crashed {
            let p = w.ego().position;
            let m2 = self.safety_margin * self.safety_margin;
            let close = w.vehicles[1..].iter().any(|v| {
                let (dx, dy) = (v.position[0] - p[0], v.position[1] - p[1]);
                dx * dx + dy * dy < m2
            });
            if close {
                g -= self.margin_penalty;
            }
        }
        g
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
    belief: Option<ObserverBelief>,
}

impl Mcts {
    pub fn new(config: MctsConfig) -> Result<Self, MctsConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            nodes: Vec::new(),
            root: NONE,
            belief: None,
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
        if self.config.belief == Belief::Observer && self.belief.is_none() {
            self.belief = Some(ObserverBelief::new(&world.net, &self.config.destinations));
        }
        let seen;
        let world = match self.config.visibility {
            Visibility::All => world,
            Visibility::Grid => {
                seen = visible_part(world);
                &seen
            }
        };
        let stats = if self.config.particles == 0 {
            self.search(world, true, rng)
        } else {
            self.search_particles(world, rng)
        };
        let best = self.choose(&stats);
        if self.config.reuse_tree {
            let child = self.nodes[self.root as usize].child[best];
            self.root = if child == NONE { NONE } else { child };
        }
        (MetaAction::from_id(best).expect("action id"), stats)
    }

    /// One tree of `budget` simulations from `world` (re-drawing the observer's belief in
    /// every simulation when `resample`); the root's statistics.
    fn search(&mut self, world: &World, resample: bool, rng: &mut ChaCha20Rng) -> RootStats {
        if !self.config.reuse_tree || self.root == NONE {
            self.nodes.clear();
            self.root = self.push(Node::new(false));
        }
        let scale = self.config.value_scale();
        let mut path: Vec<(u32, usize, f64)> = Vec::with_capacity(self.config.horizon);
        for _ in 0..self.config.budget {
            let mut w = world.clone();
            if let (true, Some(b)) = (resample, &mut self.belief) {
                b.resample(&mut w, rng);
            }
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
        stats
    }

    /// Perfect-information Monte Carlo over `particles` belief draws: each draw is planned
    /// as an exact world; visits are summed and each action's value is its mean over the
    /// draws that tried it.
    fn search_particles(&mut self, world: &World, rng: &mut ChaCha20Rng) -> RootStats {
        let mut total = RootStats::default();
        let mut draws = [0u32; N_ACTIONS];
        for _ in 0..self.config.particles {
            let mut w = world.clone();
            self.belief
                .as_mut()
                .expect("particles > 0 implies the observer belief")
                .resample(&mut w, rng);
            let s = self.search(&w, false, rng);
            for (a, n) in draws.iter_mut().enumerate() {
                if s.visits[a] > 0 {
                    total.visits[a] += s.visits[a];
                    total.values[a] += s.values[a];
                    *n += 1;
                }
            }
        }
        for (value, &n) in total.values.iter_mut().zip(&draws) {
            if n > 0 {
                *value /= n as f64;
            }
        }
        total
    }

    /// The root's action by the configured rule.
    fn choose(&self, stats: &RootStats) -> usize {
        match self.config.decision {
            // most visited, ties by value, then by lower action id
            DecisionRule::Visits => (0..N_ACTIONS)
                .max_by(|&a, &b| {
                    (stats.visits[a], stats.values[a])
                        .partial_cmp(&(stats.visits[b], stats.values[b]))
                        .expect("finite values")
                        .then(b.cmp(&a))
                })
                .expect("five actions"),
            DecisionRule::Value => {
                let top = (0..N_ACTIONS)
                    .filter(|&a| stats.visits[a] > 0)
                    .map(|a| stats.values[a])
                    .fold(f64::NEG_INFINITY, f64::max);
                PREFERENCE
                    .iter()
                    .map(|a| a.id())
                    .find(|&a| {
                        stats.visits[a] > 0 && stats.values[a] >= top - self.config.value_tolerance
                    })
                    .expect("the best visited action qualifies")
            }
        }
    }

    /// UCB1: an untried action first (in random order), else the best upper bound.
    fn select(&self, node: u32, scale: f64, rng: &mut ChaCha20Rng) -> usize {
        let nd = &self.nodes[node as usize];
        let untried = nd.action_visits.iter().filter(|&&v| v == 0).count();
        if untried > 0 {
            return match self.config.expansion {
                Expansion::Random => {
                    let k = rng.gen_range(0..untried);
                    (0..N_ACTIONS)
                        .filter(|&a| nd.action_visits[a] == 0)
                        .nth(k)
                        .expect("k < untried")
                }
                Expansion::Preference => PREFERENCE
                    .iter()
                    .map(|a| a.id())
                    .find(|&a| nd.action_visits[a] == 0)
                    .expect("an untried action"),
            };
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

/// `world` without the background vehicles outside the occupancy grid's window.
fn visible_part(world: &World) -> World {
    let g = uwdt_sim::observation::GridConfig::default();
    let mut w = world.clone();
    let ego = w.vehicles[0].position;
    let inside = |p: uwdt_sim::math::Vec2| {
        let (dx, dy) = (p[0] - ego[0], p[1] - ego[1]);
        // the grid's own cell rule: floor((d - min) / step) in [0, n)
        let cx = ((dx - g.grid_size[0][0]) / g.grid_step[0]).floor();
        let cy = ((dy - g.grid_size[1][0]) / g.grid_step[1]).floor();
        let nx = ((g.grid_size[0][1] - g.grid_size[0][0]) / g.grid_step[0]).floor();
        let ny = ((g.grid_size[1][1] - g.grid_size[1][0]) / g.grid_step[1]).floor();
        (0.0..nx).contains(&cx) && (0.0..ny).contains(&cy)
    };
    let mut first = true;
    w.vehicles.retain(|v| {
        let keep = first || inside(v.position);
        first = false;
        keep
    });
    w
}

/// The observer's model of the background vehicles: their routes to each possible
/// destination (cached per road) and the ranges of their hidden parameters.
#[derive(Clone, Debug)]
struct ObserverBelief {
    destinations: Vec<NodeId>,
    /// `(from road, destination)` → the roads after `from`, or `None` if unreachable.
    paths: HashMap<(RoadId, NodeId), Option<Vec<RoadId>>>,
}

impl ObserverBelief {
    fn new(net: &RoadNetwork, names: &[String]) -> Self {
        Self {
            // names were checked against the network by `MctsConfig::validate`
            destinations: names.iter().filter_map(|n| net.node(n)).collect(),
            paths: HashMap::new(),
        }
    }

    fn path(&mut self, net: &RoadNetwork, from: RoadId, dest: NodeId) -> Option<&Vec<RoadId>> {
        self.paths
            .entry((from, dest))
            .or_insert_with(|| {
                let start = net.roads[from as usize].to;
                if start == dest {
                    return Some(Vec::new());
                }
                let nodes = net.shortest_path(start, dest);
                (nodes.len() >= 2).then(|| {
                    nodes
                        .windows(2)
                        .filter_map(|w| net.road(w[0], w[1]))
                        .collect()
                })
            })
            .as_ref()
    }

    /// Draws every hidden variable of every moving background vehicle of `w` anew.
    fn resample(&mut self, w: &mut World, rng: &mut ChaCha20Rng) {
        let net = Arc::clone(&w.net);
        for v in w.vehicles.iter_mut().skip(1) {
            if v.crashed {
                continue;
            }
            let Driver::Idm { params, timer, .. } = &mut v.driver else {
                continue;
            };
            params.delta = rng.gen_range(params.delta_range[0]..=params.delta_range[1]);
            *timer = rng.gen_range(0.0..params.lane_change_delay);
            // the route: its head (the road being driven or about to be) stays, the rest is
            // the path to a destination drawn among the reachable ones
            let head = v.route.first().copied().unwrap_or(RouteLane {
                road: v.target_lane_index.road,
                id: None,
            });
            let reachable: Vec<NodeId> = self
                .destinations
                .clone()
                .into_iter()
                .filter(|&d| self.path(&net, head.road, d).is_some())
                .collect();
            if reachable.is_empty() {
                continue;
            }
            let dest = reachable[rng.gen_range(0..reachable.len())];
            let ring_lane: Option<u8> = rng.gen_bool(0.5).then(|| rng.gen_range(0..2));
            let path = self.path(&net, head.road, dest).expect("reachable");
            v.route.clear();
            v.route.push(head);
            v.route.extend(path.iter().map(|&road| {
                RouteLane {
                    road,
                    id: ring_lane
                        .filter(|_| net.n_lanes(road) > 1)
                        .map(|l| l.min(net.n_lanes(road) - 1)),
                }
            }));
        }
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
        let step = self.step;
        self.step += 1;
        self.plan_at(world, step)
    }

    /// Plans as the `step`-th decision of the episode (its random stream), from a fresh
    /// tree unless trees are reused; does not advance the decision counter.
    pub fn plan_at(&mut self, world: &World, step: u64) -> (MetaAction, RootStats) {
        let mut rng = ChaCha20Rng::seed_from_u64(self.seed ^ 0x4d43_5453_0000_0000);
        rng.set_stream(step);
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
        let c = &self.mcts.config;
        match c.particles {
            0 => format!("mcts-b{}-h{}", c.budget, c.horizon),
            k => format!("mcts-b{}-h{}-k{k}", c.budget, c.horizon),
        }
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

    /// The scenario's world of seed `seed` (no density restriction).
    fn world(seed: u64) -> World {
        let net = Arc::new(RoadNetwork::roundabout());
        ScenarioConfig::tight()
            .sample(&net, seed, None)
            .unwrap()
            .world
    }

    #[test]
    fn planning_is_deterministic_and_counts_the_budget() {
        let w = world(3);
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

    /// The decisive defaults are a pure function of the state: re-planned with other seeds
    /// they always agree; the legacy expert (most visited, random expansion) does not.
    #[test]
    fn the_decisive_expert_agrees_with_itself() {
        use crate::consistency::{consistency, ConsistencySpec};
        let net = Arc::new(RoadNetwork::roundabout());
        let spec = ConsistencySpec {
            episodes: 3,
            seed: 4,
            replans: 3,
            jitter: 0.0,
        };
        let small = |c: MctsConfig| MctsConfig {
            budget: 12,
            horizon: 4,
            ..c
        };
        let sc = ScenarioConfig::tight();
        let decisive =
            consistency(&small(MctsConfig::default()), &sc, &net, &spec, &|| {}).unwrap();
        assert!(decisive.overall.states > 10);
        assert_eq!(decisive.overall.agreement, 1.0, "{decisive:?}");
        assert_eq!(decisive.overall.label_entropy, 0.0);
        let legacy = consistency(&small(MctsConfig::legacy()), &sc, &net, &spec, &|| {}).unwrap();
        assert!(legacy.overall.agreement < 0.95, "{legacy:?}");
        assert!(legacy.overall.exact_agreement <= legacy.overall.agreement);
        let e = consistency(
            &MctsConfig::default(),
            &sc,
            &net,
            &ConsistencySpec { replans: 0, ..spec },
            &|| {},
        )
        .unwrap_err();
        assert!(e.to_string().contains("`replans`"), "{e}");
    }

    /// FASTER at the top target speed does what IDLE does; a lane change never does.
    #[test]
    fn effect_classes_merge_only_identical_steps() {
        use crate::consistency::effect_classes;
        let mut w = world(3);
        w.step(MetaAction::Faster);
        w.step(MetaAction::Faster);
        let c = effect_classes(&w);
        assert_eq!(
            c[MetaAction::Faster.id()],
            c[MetaAction::Idle.id()],
            "{c:?}"
        );
        assert_ne!(c[MetaAction::Slower.id()], c[MetaAction::Idle.id()]);
        assert_ne!(c[MetaAction::LaneLeft.id()], c[MetaAction::Idle.id()]);
    }

    /// With `visibility = "grid"` the planner forgets exactly the vehicles outside the
    /// occupancy grid's window: moving one far away does not change the plan, and the
    /// setting is left out of the serialised config when off (earlier hashes stand).
    #[test]
    fn grid_visibility_ignores_vehicles_outside_the_window() {
        let w = world(8);
        assert!(w.vehicles.len() > 2);
        let seen = visible_part(&w);
        let ego = w.vehicles[0].position;
        let far: Vec<bool> = w
            .vehicles
            .iter()
            .map(|v| (v.position[0] - ego[0]).abs() > 50.0 || (v.position[1] - ego[1]).abs() > 41.0)
            .collect();
        assert_eq!(seen.vehicles.len(), far.iter().filter(|f| !**f).count());
        assert!(!far[0], "the ego is always kept");
        // a vehicle moved 500 m away: invisible, so the plan stays the same
        let mut moved = w.clone();
        let i = moved.vehicles.len() - 1;
        moved.vehicles[i].position[0] += 500.0;
        let cfg = MctsConfig {
            budget: 20,
            visibility: Visibility::Grid,
            ..MctsConfig::default()
        };
        let plan = |world: &World| {
            let mut p = MctsPolicy::new(cfg.clone()).unwrap();
            p.begin_episode(5);
            p.plan(world)
        };
        assert_eq!(plan(&visible_part(&moved)), plan(&moved));
        let json = serde_json::to_string(&MctsConfig::default()).unwrap();
        assert!(!json.contains("visibility"), "{json}");
        assert!(serde_json::to_string(&cfg)
            .unwrap()
            .contains("\"visibility\":\"grid\""));
    }

    /// The observer planner plans, stays deterministic for a seed, and names a bad
    /// destination.
    #[test]
    fn observer_belief_plans_and_checks_its_destinations() {
        let w = world(8);
        let cfg = MctsConfig {
            budget: 20,
            belief: Belief::Observer,
            ..MctsConfig::default()
        };
        let mut p1 = MctsPolicy::new(cfg.clone()).unwrap();
        let mut p2 = MctsPolicy::new(cfg.clone()).unwrap();
        p1.begin_episode(2);
        p2.begin_episode(2);
        assert_eq!(p1.plan(&w), p2.plan(&w));
        let e = Mcts::new(MctsConfig {
            destinations: vec!["nowhere".into()],
            ..cfg
        })
        .unwrap_err();
        assert_eq!(e.field, "destinations");
    }

    /// Planning over belief draws: deterministic for a seed, `particles × budget`
    /// simulations, every root action valued on every draw, and the settings it cannot
    /// be combined with are named.
    #[test]
    fn particles_value_every_action_on_the_same_draws() {
        let w = world(8);
        let cfg = MctsConfig {
            budget: 10,
            belief: Belief::Observer,
            particles: 4,
            ..MctsConfig::default()
        };
        let plan = |c: &MctsConfig, seed| {
            let mut p = MctsPolicy::new(c.clone()).unwrap();
            p.begin_episode(seed);
            p.plan(&w)
        };
        let (a, s) = plan(&cfg, 3);
        assert_eq!((a, s), plan(&cfg, 3));
        assert_eq!(s.visits.iter().sum::<u32>(), 40);
        assert!(s.visits.iter().all(|&v| v >= 4), "{s:?}");
        // one draw is one exact plan of a determinised world
        let one = MctsConfig {
            particles: 1,
            ..cfg.clone()
        };
        assert_eq!(plan(&one, 3).1.visits.iter().sum::<u32>(), 10);
        assert!(serde_json::to_string(&cfg)
            .unwrap()
            .contains("\"particles\":4"));
        assert!(!serde_json::to_string(&MctsConfig::default())
            .unwrap()
            .contains("particles"));
        for bad in [
            MctsConfig {
                belief: Belief::Exact,
                ..cfg.clone()
            },
            MctsConfig {
                reuse_tree: true,
                ..cfg.clone()
            },
            MctsConfig {
                particles: MAX_PARTICLES + 1,
                ..cfg.clone()
            },
        ] {
            assert_eq!(Mcts::new(bad).unwrap_err().field, "particles");
        }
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
