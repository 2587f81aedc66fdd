//! The environment: one episode's world state and highway-env's stepping order, reward,
//! termination and info (`AbstractEnv.step`, `Road.act/step`, the paper's reward).

use crate::collision::{polygon, polygons_intersecting, LENGTH, WIDTH};
use crate::math::{norm, sub};
use crate::road::{LaneIndex, RoadId, RoadNetwork};
use crate::vehicle::{Driver, MetaAction, Others, Vehicle};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Timing and reward of the environment. Defaults reproduce the paper (and
/// `tools/reference/scenario.py`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// Simulation frames per second [Hz].
    pub simulation_frequency: u32,
    /// Decisions per second [Hz]; frames per decision = `simulation_frequency / policy_frequency`.
    pub policy_frequency: u32,
    /// Episode length in `env.time` seconds (0.5 s per decision): 11 → 22 decisions.
    pub duration: f64,
    /// Weight of the collision indicator `c`.
    pub collision_reward: f64,
    /// Weight of the speed indicator `v` (`lo <= speed <= hi`).
    pub high_speed_reward: f64,
    /// Weight of the lane-change indicator `l` (action LANE_LEFT or LANE_RIGHT).
    pub lane_change_reward: f64,
    /// Inclusive speed range `[lo, hi]` of the speed indicator [m/s].
    pub reward_speed_range: [f64; 2],
    /// What the speed term `v` measures: the paper's indicator of `reward_speed_range`, or
    /// highway-env 1.12.1 roundabout-v0's `speed_index / (n - 1)` (0, 0.5, 1 for target
    /// speeds 0, 8, 16 m/s).
    pub speed_reward: SpeedReward,
    /// Map the raw reward linearly to `[0, 1]` (paper eq. 3).
    pub normalize_reward: bool,
    /// Multiply the reward by `on_road` (stock roundabout-v0 does; the paper does not).
    pub reward_on_road_factor: bool,
    /// Roads whose lanes count as "arrived at the exit" (`[from, to]` node names).
    pub arrival_roads: Vec<[String; 2]>,
    /// Background vehicles also see vehicles on the next and previous lane segments
    /// (highway-env 1.12's `neighbour_vehicles_connected_lanes`, on in `roundabout-v1`).
    /// Off, as in `roundabout-v0`, a ring vehicle cannot see a vehicle just past a segment
    /// boundary and drives into it.
    pub neighbour_vehicles_connected_lanes: bool,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            simulation_frequency: 15,
            policy_frequency: 2,
            duration: 11.0,
            collision_reward: -1.0,
            high_speed_reward: 0.2,
            lane_change_reward: -0.05,
            reward_speed_range: [8.0, 16.0],
            speed_reward: SpeedReward::Indicator,
            normalize_reward: true,
            reward_on_road_factor: false,
            arrival_roads: vec![["nx".into(), "nxs".into()], ["nxs".into(), "nxr".into()]],
            neighbour_vehicles_connected_lanes: false,
        }
    }
}

/// Longest episode a configuration may ask for [s] (the paper's: 11 s).
pub const MAX_DURATION: f64 = 3600.0;
/// Highest simulation frequency [Hz] (the paper's: 15 Hz).
pub const MAX_FREQUENCY: u32 = 1000;

impl EnvConfig {
    /// Simulation frames per decision step.
    pub fn frames_per_decision(&self) -> u32 {
        self.simulation_frequency / self.policy_frequency
    }

    /// Number of decision steps before truncation.
    pub fn max_decisions(&self) -> u32 {
        let mut t = 0.0;
        let mut n = 0;
        while t < self.duration {
            t += 1.0 / self.policy_frequency as f64;
            n += 1;
        }
        n
    }

    /// Checks the values are usable; the message starts with the offending field's name.
    pub fn validate(&self) -> Result<(), String> {
        self.check().map_err(|(_, m)| m)
    }

    /// [`EnvConfig::validate`], with the offending field's key apart from the message.
    pub fn check(&self) -> Result<(), (&'static str, String)> {
        let bad = |field: &'static str, m: String| Err((field, m));
        if self.simulation_frequency == 0 {
            return bad(
                "simulation_frequency",
                "simulation_frequency must be positive".into(),
            );
        }
        if self.policy_frequency == 0 {
            return bad(
                "policy_frequency",
                "policy_frequency must be positive".into(),
            );
        }
        // bounded so that an episode's length (and its frames) is bounded
        if self.simulation_frequency > MAX_FREQUENCY {
            return bad(
                "simulation_frequency",
                format!(
                    "simulation_frequency {} is too large (at most {MAX_FREQUENCY} Hz)",
                    self.simulation_frequency
                ),
            );
        }
        if self.policy_frequency > self.simulation_frequency {
            return bad(
                "policy_frequency",
                "policy_frequency must not exceed simulation_frequency".into(),
            );
        }
        if !(self.duration.is_finite() && self.duration > 0.0 && self.duration <= MAX_DURATION) {
            return bad(
                "duration",
                format!(
                    "duration must be a positive number of seconds, at most {MAX_DURATION}, got {}",
                    self.duration
                ),
            );
        }
        for (name, w) in [
            ("collision_reward", self.collision_reward),
            ("high_speed_reward", self.high_speed_reward),
            ("lane_change_reward", self.lane_change_reward),
        ] {
            if !(-100.0..=100.0).contains(&w) {
                return bad(name, format!("{name} must be in [-100, 100], got {w}"));
            }
        }
        let [slo, shi] = self.reward_speed_range;
        let speed = 0.0..=crate::vehicle::MAX_SPEED;
        if !(speed.contains(&slo) && speed.contains(&shi) && slo <= shi) {
            return bad(
                "reward_speed_range",
                format!(
                    "reward_speed_range must be [lo, hi] with 0 <= lo <= hi <= {} m/s, got [{slo}, {shi}]",
                    crate::vehicle::MAX_SPEED
                ),
            );
        }
        let (lo, hi) = self.reward_bounds();
        if self.normalize_reward && !(hi > lo) {
            return bad(
                "normalize_reward",
                "normalize_reward needs high_speed_reward > collision_reward + lane_change_reward"
                    .into(),
            );
        }
        Ok(())
    }

    /// `(lo, hi)` of the raw reward used for normalisation: `(w_c + w_l, w_v)`.
    pub fn reward_bounds(&self) -> (f64, f64) {
        (
            self.collision_reward + self.lane_change_reward,
            self.high_speed_reward,
        )
    }
}

/// The speed term of the reward.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SpeedReward {
    /// 1 iff `reward_speed_range[0] <= speed <= reward_speed_range[1]` (the paper's text).
    Indicator,
    /// The ego's target-speed index over the highest index (highway-env's roundabout-v0 code).
    SpeedIndex,
}

/// The reward terms of one step (0/1 indicators; the speed term may be fractional).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RewardTerms {
    pub collision_reward: f64,
    pub high_speed_reward: f64,
    pub lane_change_reward: f64,
    pub on_road_reward: f64,
}

/// What the environment reports after a step.
#[derive(Clone, Debug, PartialEq)]
pub struct Info {
    pub crashed: bool,
    /// Sticky: the ego has been on an arrival road at the end of some step.
    pub arrived: bool,
    /// The ego is on an arrival road now.
    pub on_exit_lane: bool,
    pub speed: f64,
    pub lane_index: LaneIndex,
    pub rewards: RewardTerms,
    /// Path length of the ego since the start of the episode, frame by frame [m].
    pub distance_travelled: f64,
}

/// Result of one decision step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    /// Normalised (or raw, per config) reward.
    pub reward: f64,
    /// `w_c c + w_v v + w_l l`.
    pub raw_reward: f64,
    /// The ego crashed.
    pub terminated: bool,
    /// The episode ran out of time.
    pub truncated: bool,
    pub info: Info,
}

impl StepResult {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One episode's world: the road, every vehicle in simulation order (the ego first), time.
#[derive(Clone, Debug)]
pub struct World {
    pub net: Arc<RoadNetwork>,
    pub config: EnvConfig,
    pub vehicles: Vec<Vehicle>,
    /// `env.time`: 0.5 s per decision.
    pub time: f64,
    /// `env.steps`: simulation frames since reset.
    pub steps: u64,
    /// Sticky arrival flag.
    pub arrived: bool,
    /// Path length of the ego so far, summed frame by frame [m].
    pub distance_travelled: f64,
    arrival_roads: Vec<RoadId>,
}

/// Half the diagonal of a vehicle footprint, for the collision pre-check.
fn diagonal() -> f64 {
    (LENGTH * LENGTH + WIDTH * WIDTH).sqrt()
}

impl World {
    /// A world from vehicles (the ego must be `vehicles[0]`). Errors name the problem.
    pub fn new(
        net: Arc<RoadNetwork>,
        config: EnvConfig,
        vehicles: Vec<Vehicle>,
    ) -> Result<Self, String> {
        config.validate()?;
        match vehicles.first() {
            Some(v) if v.is_ego() => {}
            _ => return Err("the first vehicle must be the ego (an MDPVehicle)".into()),
        }
        if vehicles.iter().skip(1).any(|v| v.is_ego()) {
            return Err("only the first vehicle may be the ego".into());
        }
        let mut arrival_roads = Vec::new();
        for [from, to] in &config.arrival_roads {
            let r = net
                .road_by_names(from, to)
                .ok_or_else(|| format!("arrival_roads: no road {from} -> {to} in the network"))?;
            arrival_roads.push(r);
        }
        let mut w = Self {
            net,
            config,
            vehicles,
            time: 0.0,
            steps: 0,
            arrived: false,
            distance_travelled: 0.0,
            arrival_roads,
        };
        w.arrived = w.on_exit_lane();
        Ok(w)
    }

    /// The ego vehicle.
    #[inline]
    pub fn ego(&self) -> &Vehicle {
        &self.vehicles[0]
    }

    /// Is the ego's current lane on an arrival road?
    pub fn on_exit_lane(&self) -> bool {
        self.arrival_roads.contains(&self.ego().lane_index.road)
    }

    /// The meta-actions that change something now (highway-env's
    /// `DiscreteMetaAction.get_available_actions`, in its order): IDLE always; a lane change
    /// towards a side lane of the ego's current lane that is reachable from where it is;
    /// FASTER below the top target speed, SLOWER above the lowest. The others are no-ops.
    pub fn available_actions(&self) -> Vec<MetaAction> {
        let ego = self.ego();
        let mut actions = vec![MetaAction::Idle];
        let here = ego.lane_index;
        for side in self.net.side_lanes(here) {
            if !self.net.lane(side).is_reachable_from(ego.position) {
                continue;
            }
            actions.push(if side.id < here.id {
                MetaAction::LaneLeft
            } else {
                MetaAction::LaneRight
            });
        }
        if let Driver::Ego {
            speed_index,
            target_speeds,
        } = &ego.driver
        {
            if speed_index + 1 < target_speeds.len() {
                actions.push(MetaAction::Faster);
            }
            if *speed_index > 0 {
                actions.push(MetaAction::Slower);
            }
        }
        actions
    }

    /// Has the episode ended (crash or time)?
    pub fn is_done(&self) -> bool {
        self.ego().crashed || self.time >= self.config.duration
    }

    /// Info as returned by `reset()` (no action taken).
    pub fn reset_info(&self) -> Info {
        self.info(self.reward_terms(None))
    }

    fn info(&self, rewards: RewardTerms) -> Info {
        let ego = self.ego();
        Info {
            crashed: ego.crashed,
            arrived: self.arrived,
            on_exit_lane: self.on_exit_lane(),
            speed: ego.speed,
            lane_index: ego.lane_index,
            rewards,
            distance_travelled: self.distance_travelled,
        }
    }

    fn reward_terms(&self, action: Option<MetaAction>) -> RewardTerms {
        let ego = self.ego();
        let [lo, hi] = self.config.reward_speed_range;
        let high_speed_reward = match (self.config.speed_reward, &ego.driver) {
            // highway-env divides by the size of MDPVehicle.DEFAULT_TARGET_SPEEDS (3) less
            // one, whatever target speeds are configured
            (SpeedReward::SpeedIndex, Driver::Ego { speed_index, .. }) => *speed_index as f64 / 2.0,
            _ => (lo <= ego.speed && ego.speed <= hi) as u8 as f64,
        };
        RewardTerms {
            collision_reward: ego.crashed as u8 as f64,
            high_speed_reward,
            lane_change_reward: action.is_some_and(|a| a.is_lane_change()) as u8 as f64,
            on_road_reward: ego.on_road(&self.net) as u8 as f64,
        }
    }

    /// One decision step (7 frames by default) without any per-frame observer.
    pub fn step(&mut self, action: MetaAction) -> StepResult {
        self.step_observed(action, |_| {})
    }

    /// One decision step, calling `on_frame` after every simulation frame.
    pub fn step_observed<F: FnMut(&World)>(
        &mut self,
        action: MetaAction,
        mut on_frame: F,
    ) -> StepResult {
        self.time += 1.0 / self.config.policy_frequency as f64;
        let frames = self.config.frames_per_decision() as u64;
        let dt = 1.0 / self.config.simulation_frequency as f64;
        for _ in 0..frames {
            if self.steps.is_multiple_of(frames) {
                let net = Arc::clone(&self.net);
                self.vehicles[0].act_ego(&net, Some(action));
            }
            self.act_all();
            let before = self.ego().position;
            self.step_all(dt);
            self.distance_travelled += norm(sub(self.ego().position, before));
            self.steps += 1;
            on_frame(self);
        }
        let rewards = self.reward_terms(Some(action));
        let c = &self.config;
        let raw_reward = 0.0
            + c.collision_reward * rewards.collision_reward
            + c.high_speed_reward * rewards.high_speed_reward
            + c.lane_change_reward * rewards.lane_change_reward;
        let mut reward = raw_reward;
        if c.normalize_reward {
            let (lo, hi) = c.reward_bounds();
            reward = (reward - lo) / (hi - lo);
        }
        if c.reward_on_road_factor {
            reward *= rewards.on_road_reward;
        }
        let terminated = self.ego().crashed;
        let truncated = self.time >= c.duration;
        self.arrived |= self.on_exit_lane();
        StepResult {
            reward,
            raw_reward,
            terminated,
            truncated,
            info: self.info(rewards),
        }
    }

    /// `Road.act()`: every vehicle decides, in list order (later ones see earlier decisions).
    fn act_all(&mut self) {
        let net = &*self.net;
        for i in 0..self.vehicles.len() {
            let (before, rest) = self.vehicles.split_at_mut(i);
            let (me, after) = rest.split_first_mut().expect("index in range");
            match me.driver {
                Driver::Ego { .. } => me.act_ego(net, None),
                Driver::Idm { .. } => me.act_idm(
                    net,
                    Others {
                        before,
                        after,
                        connected_lanes: self.config.neighbour_vehicles_connected_lanes,
                    },
                ),
            }
        }
    }

    /// `Road.step(dt)`: integrate every vehicle, then test all pairs `i < j` for collisions.
    fn step_all(&mut self, dt: f64) {
        let net = &*self.net;
        for v in self.vehicles.iter_mut() {
            v.step(net, dt);
        }
        let diag = diagonal();
        let n = self.vehicles.len();
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (&self.vehicles[i], &self.vehicles[j]);
                if norm(sub(b.position, a.position)) > (diag + diag) / 2.0 + a.speed * dt {
                    continue;
                }
                let (va, vb) = (a.velocity(), b.velocity());
                let contact = polygons_intersecting(
                    &polygon(a.position, a.heading),
                    &polygon(b.position, b.heading),
                    [va[0] * dt, va[1] * dt],
                    [vb[0] * dt, vb[1] * dt],
                );
                if contact.will_intersect {
                    if let Some(t) = contact.translation {
                        self.vehicles[i].impact = Some([t[0] / 2.0, t[1] / 2.0]);
                        self.vehicles[j].impact = Some([-t[0] / 2.0, -t[1] / 2.0]);
                    }
                }
                if contact.intersecting {
                    self.vehicles[i].crashed = true;
                    self.vehicles[j].crashed = true;
                }
            }
        }
    }
}
