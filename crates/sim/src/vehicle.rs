//! Vehicles: the kinematic bicycle model, the lane/speed controllers, the ego's meta-action
//! controller (highway-env's `MDPVehicle`) and IDM/MOBIL background traffic (`IDMVehicle`).

use crate::collision::LENGTH;
use crate::math::{clip, not_zero, wrap_to_pi, Vec2};
use crate::road::lane::Point;
use crate::road::{LaneIndex, RoadNetwork, RouteLane};
use std::f64::consts::{FRAC_PI_3, FRAC_PI_4};

/// Speed bounds of the kinematic model [m/s].
pub const MAX_SPEED: f64 = 40.0;
pub const MIN_SPEED: f64 = -40.0;
const TAU_ACC: f64 = 0.6;
const TAU_HEADING: f64 = 0.2;
const TAU_LATERAL: f64 = 0.6;
const TAU_PURSUIT: f64 = 0.5 * TAU_HEADING;
const KP_A: f64 = 1.0 / TAU_ACC;
const KP_HEADING: f64 = 1.0 / TAU_HEADING;
const KP_LATERAL: f64 = 1.0 / TAU_LATERAL;
/// Steering limit [rad].
pub const MAX_STEERING_ANGLE: f64 = FRAC_PI_3;
/// Speed change of a plain `ControlledVehicle` per FASTER/SLOWER [m/s].
pub const DELTA_SPEED: f64 = 5.0;

/// The ego's discrete meta-actions (highway-env's `DiscreteMetaAction` ids).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MetaAction {
    LaneLeft = 0,
    Idle = 1,
    LaneRight = 2,
    Faster = 3,
    Slower = 4,
}

impl MetaAction {
    /// All actions in id order.
    pub const ALL: [MetaAction; 5] = [
        MetaAction::LaneLeft,
        MetaAction::Idle,
        MetaAction::LaneRight,
        MetaAction::Faster,
        MetaAction::Slower,
    ];

    /// From the integer id 0..=4.
    pub fn from_id(id: usize) -> Option<Self> {
        Self::ALL.get(id).copied()
    }

    pub fn id(self) -> usize {
        self as usize
    }

    /// highway-env's action name.
    pub fn name(self) -> &'static str {
        match self {
            MetaAction::LaneLeft => "LANE_LEFT",
            MetaAction::Idle => "IDLE",
            MetaAction::LaneRight => "LANE_RIGHT",
            MetaAction::Faster => "FASTER",
            MetaAction::Slower => "SLOWER",
        }
    }

    /// Does the action command a lane change (whether or not one happens)?
    pub fn is_lane_change(self) -> bool {
        matches!(self, MetaAction::LaneLeft | MetaAction::LaneRight)
    }
}

/// Low-level command: steering angle [rad] and acceleration [m/s²].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Control {
    pub steering: f64,
    pub acceleration: f64,
}

/// What part a vehicle plays in the paper's scenario.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Ego,
    Circulating,
    Interacting,
    Exiting,
}

impl Role {
    pub fn name(self) -> &'static str {
        match self {
            Role::Ego => "ego",
            Role::Circulating => "circulating",
            Role::Interacting => "interacting",
            Role::Exiting => "exiting",
        }
    }
}

/// IDM and MOBIL parameters (class constants in highway-env, `DELTA` drawn per vehicle).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IdmParams {
    pub acc_max: f64,
    pub comfort_acc_max: f64,
    pub comfort_acc_min: f64,
    pub distance_wanted: f64,
    pub time_wanted: f64,
    pub delta: f64,
    pub delta_range: [f64; 2],
    pub politeness: f64,
    pub lane_change_min_acc_gain: f64,
    pub lane_change_max_braking_imposed: f64,
    pub lane_change_delay: f64,
}

impl Default for IdmParams {
    fn default() -> Self {
        Self {
            acc_max: 6.0,
            comfort_acc_max: 3.0,
            comfort_acc_min: -5.0,
            distance_wanted: 5.0 + LENGTH,
            time_wanted: 1.5,
            delta: 4.0,
            delta_range: [3.5, 4.5],
            politeness: 0.0,
            lane_change_min_acc_gain: 0.2,
            lane_change_max_braking_imposed: 2.0,
            lane_change_delay: 1.0,
        }
    }
}

/// The behaviour model driving a vehicle.
#[derive(Clone, Debug, PartialEq)]
pub enum Driver {
    /// The ego: discrete target speeds selected by meta-actions.
    Ego {
        speed_index: usize,
        target_speeds: Vec<f64>,
    },
    /// Background traffic: IDM longitudinal, MOBIL lateral.
    Idm {
        params: IdmParams,
        timer: f64,
        enable_lane_change: bool,
    },
}

/// One vehicle and its controller state.
#[derive(Clone, Debug, PartialEq)]
pub struct Vehicle {
    pub role: Role,
    pub position: Vec2,
    /// Heading [rad], never wrapped.
    pub heading: f64,
    pub speed: f64,
    pub control: Control,
    pub crashed: bool,
    /// Displacement from a predicted collision, applied at the next step.
    pub impact: Option<Vec2>,
    /// Closest lane, updated after every step.
    pub lane_index: LaneIndex,
    pub target_lane_index: LaneIndex,
    pub target_speed: f64,
    pub route: Vec<RouteLane>,
    pub driver: Driver,
    /// `position` with its polar coordinates about the ring centre, refreshed by
    /// [`Vehicle::step`]; ignored (recomputed) whenever it does not match `position`.
    pub point: Point,
}

/// Half-to-even index of the closest discrete target speed (numpy's `round`).
pub fn speed_to_index(target_speeds: &[f64], speed: f64) -> usize {
    let n = target_speeds.len();
    let (lo, hi) = (target_speeds[0], target_speeds[n - 1]);
    let x = (speed - lo) / (hi - lo);
    clip((x * (n - 1) as f64).round_ties_even(), 0.0, (n - 1) as f64) as usize
}

impl Vehicle {
    /// Velocity vector `speed * (cos h, sin h)` (no slip angle, as highway-env).
    #[inline]
    pub fn velocity(&self) -> Vec2 {
        [
            self.speed * self.heading.cos(),
            self.speed * self.heading.sin(),
        ]
    }

    #[inline]
    pub fn direction(&self) -> Vec2 {
        [self.heading.cos(), self.heading.sin()]
    }

    pub fn is_ego(&self) -> bool {
        matches!(self.driver, Driver::Ego { .. })
    }

    /// The position as a [`Point`] (cached polar form when fresh).
    #[inline]
    pub fn here(&self, net: &RoadNetwork) -> Point {
        if self.point.p == self.position {
            self.point
        } else {
            net.point(self.position)
        }
    }

    /// Signed distance along this vehicle's current lane from it to `other`.
    #[inline]
    pub fn lane_distance_to(&self, net: &RoadNetwork, other: &Vehicle) -> f64 {
        let lane = net.lane(self.lane_index);
        lane.local_at(&other.here(net)).0 - lane.local_at(&self.here(net)).0
    }

    /// Is the vehicle on its current lane (no margin)?
    pub fn on_road(&self, net: &RoadNetwork) -> bool {
        net.lane(self.lane_index).on_lane(self.position, 0.0)
    }

    /// Switch to the next lane of the route when the target lane ends.
    pub fn follow_road(&mut self, net: &RoadNetwork) {
        let lane = net.lane(self.target_lane_index);
        if lane.local_at(&self.here(net)).0 > lane.length - crate::road::lane::VEHICLE_LENGTH / 2.0
        {
            self.target_lane_index =
                net.next_lane(self.target_lane_index, &mut self.route, self.position);
        }
    }

    /// Steering command that tracks the centre of a lane (lateral → heading → steering cascade).
    pub fn steering_control(&self, net: &RoadNetwork, target: LaneIndex) -> f64 {
        let lane = net.lane(target);
        let (s, r) = lane.local_at(&self.here(net));
        let s_next = s + self.speed * TAU_PURSUIT;
        let future_heading = lane.heading_at(s_next);
        let lateral_speed_command = -KP_LATERAL * r;
        let heading_command = clip(lateral_speed_command / not_zero(self.speed), -1.0, 1.0).asin();
        let heading_ref = future_heading + clip(heading_command, -FRAC_PI_4, FRAC_PI_4);
        let heading_rate_command = KP_HEADING * wrap_to_pi(heading_ref - self.heading);
        let slip = clip(
            LENGTH / 2.0 / not_zero(self.speed) * heading_rate_command,
            -1.0,
            1.0,
        )
        .asin();
        let steering = (2.0 * slip.tan()).atan();
        clip(steering, -MAX_STEERING_ANGLE, MAX_STEERING_ANGLE)
    }

    /// Proportional speed controller.
    #[inline]
    pub fn speed_control(&self, target_speed: f64) -> f64 {
        KP_A * (target_speed - self.speed)
    }

    /// The ego's `act`: apply a meta-action (or none) then compute the low-level control.
    pub fn act_ego(&mut self, net: &RoadNetwork, action: Option<MetaAction>) {
        if let Driver::Ego {
            speed_index,
            target_speeds,
        } = &mut self.driver
        {
            let step: i64 = match action {
                Some(MetaAction::Faster) => 1,
                Some(MetaAction::Slower) => -1,
                _ => 0,
            };
            if step != 0 {
                let idx = speed_to_index(target_speeds, self.speed) as i64 + step;
                let idx = idx.clamp(0, target_speeds.len() as i64 - 1) as usize;
                *speed_index = idx;
                self.target_speed = target_speeds[idx];
                self.controlled_act(net, None);
                return;
            }
        }
        self.controlled_act(net, action);
    }

    /// `ControlledVehicle.act`: follow the road, apply a lane change, then control.
    fn controlled_act(&mut self, net: &RoadNetwork, action: Option<MetaAction>) {
        self.follow_road(net);
        match action {
            Some(MetaAction::Faster) => self.target_speed += DELTA_SPEED,
            Some(MetaAction::Slower) => self.target_speed -= DELTA_SPEED,
            Some(a @ (MetaAction::LaneLeft | MetaAction::LaneRight)) => {
                let t = self.target_lane_index;
                let n = net.n_lanes(t.road) as i64;
                let delta = if a == MetaAction::LaneRight { 1 } else { -1 };
                let id = (t.id as i64 + delta).clamp(0, n - 1) as u8;
                let candidate = LaneIndex { road: t.road, id };
                if net.lane(candidate).is_reachable_from(self.position) {
                    self.target_lane_index = candidate;
                }
            }
            _ => {}
        }
        let steering = clip(
            self.steering_control(net, self.target_lane_index),
            -MAX_STEERING_ANGLE,
            MAX_STEERING_ANGLE,
        );
        self.control = Control {
            steering,
            acceleration: self.speed_control(self.target_speed),
        };
    }

    /// Integrate the bicycle model over `dt`, apply a pending impact, update the lane.
    pub fn step(&mut self, net: &RoadNetwork, dt: f64) {
        if let Driver::Idm { timer, .. } = &mut self.driver {
            *timer += dt;
        }
        // clip_actions
        if self.crashed {
            self.control.steering = 0.0;
            self.control.acceleration = -self.speed;
        }
        if self.speed > MAX_SPEED {
            self.control.acceleration = self
                .control
                .acceleration
                .min(1.0 * (MAX_SPEED - self.speed));
        } else if self.speed < MIN_SPEED {
            self.control.acceleration = self
                .control
                .acceleration
                .max(1.0 * (MIN_SPEED - self.speed));
        }
        let beta = (0.5 * self.control.steering.tan()).atan();
        let v = [
            self.speed * (self.heading + beta).cos(),
            self.speed * (self.heading + beta).sin(),
        ];
        self.position = [self.position[0] + v[0] * dt, self.position[1] + v[1] * dt];
        if let Some(imp) = self.impact.take() {
            self.position = [self.position[0] + imp[0], self.position[1] + imp[1]];
            self.crashed = true;
        }
        self.heading += self.speed * beta.sin() / (LENGTH / 2.0) * dt;
        self.speed += self.control.acceleration * dt;
        self.point = net.point(self.position);
        self.lane_index = net.closest_lane_at(&self.point, self.heading, Some(self.lane_index));
    }
}

/// The vehicles other than the one acting, in list order.
#[derive(Clone, Copy)]
pub struct Others<'a> {
    pub before: &'a [Vehicle],
    pub after: &'a [Vehicle],
    /// Search neighbours on connected lane segments too (highway-env's roundabout-v1).
    pub connected_lanes: bool,
}

impl<'a> Others<'a> {
    pub fn iter(&self) -> impl Iterator<Item = &'a Vehicle> {
        self.before.iter().chain(self.after.iter())
    }
}

/// Preceding and following vehicles of `me` on `lane_index` (highway-env's
/// `Road.neighbour_vehicles`): by default only vehicles on that very lane segment; with
/// `connected_lanes`, also those on the segments that continue it or lead into it, each
/// vehicle counted on the first of these lanes it is on.
fn neighbours<'a>(
    net: &RoadNetwork,
    me: &Vehicle,
    others: Others<'a>,
    lane_index: LaneIndex,
) -> (Option<&'a Vehicle>, Option<&'a Vehicle>) {
    let lane = net.lane(lane_index);
    let s = lane.local_at(&me.here(net)).0;
    let connected: &[(LaneIndex, f64)] = if others.connected_lanes {
        net.connected_lanes(lane_index)
    } else {
        &[]
    };
    let mut front: Option<(f64, &Vehicle)> = None;
    let mut rear: Option<(f64, &Vehicle)> = None;
    for v in others.iter() {
        let here = v.here(net);
        let (s_v, r_v) = lane.local_at(&here);
        let s_v = if lane.on_lane_local(s_v, r_v, 1.0) {
            s_v
        } else {
            let found = connected.iter().find_map(|&(li, offset)| {
                let l = net.lane(li);
                let (s_c, r_c) = l.local_at(&here);
                l.on_lane_local(s_c, r_c, 1.0).then_some(s_c + offset)
            });
            match found {
                Some(s_v) => s_v,
                None => continue,
            }
        };
        if s <= s_v && front.is_none_or(|(sf, _)| s_v <= sf) {
            front = Some((s_v, v));
        }
        if s_v < s && rear.is_none_or(|(sr, _)| s_v > sr) {
            rear = Some((s_v, v));
        }
    }
    (front.map(|f| f.1), rear.map(|r| r.1))
}

impl Vehicle {
    /// IDM acceleration of `ego` behind `front`, with this vehicle's parameters
    /// (highway-env evaluates other vehicles with the caller's own model).
    fn idm_acceleration(
        &self,
        net: &RoadNetwork,
        p: &IdmParams,
        ego: Option<&Vehicle>,
        front: Option<&Vehicle>,
    ) -> f64 {
        let Some(ego) = ego else { return 0.0 };
        let lane = net.lane(ego.lane_index);
        let target = clip(ego.target_speed, 0.0, lane.speed_limit);
        let mut acc =
            p.comfort_acc_max * (1.0 - (ego.speed.max(0.0) / not_zero(target).abs()).powf(p.delta));
        if let Some(front) = front {
            let d = ego.lane_distance_to(net, front);
            let gap = desired_gap(p, ego, front) / not_zero(d);
            acc -= p.comfort_acc_max * (gap * gap);
        }
        acc
    }

    /// `IDMVehicle.act`: route following, MOBIL lane changes, steering and IDM acceleration.
    pub fn act_idm(&mut self, net: &RoadNetwork, others: Others<'_>) {
        let Driver::Idm {
            params,
            enable_lane_change,
            ..
        } = self.driver
        else {
            return;
        };
        if self.crashed {
            return;
        }
        self.follow_road(net);
        if enable_lane_change {
            self.change_lane_policy(net, &params, others);
        }
        let steering = clip(
            self.steering_control(net, self.target_lane_index),
            -MAX_STEERING_ANGLE,
            MAX_STEERING_ANGLE,
        );
        let (front, _) = neighbours(net, self, others, self.lane_index);
        let mut acc = self.idm_acceleration(net, &params, Some(self), front);
        if self.lane_index != self.target_lane_index {
            let (front, _) = neighbours(net, self, others, self.target_lane_index);
            let target_acc = self.idm_acceleration(net, &params, Some(self), front);
            acc = acc.min(target_acc);
        }
        self.control = Control {
            steering,
            acceleration: clip(acc, -params.acc_max, params.acc_max),
        };
    }

    fn change_lane_policy(&mut self, net: &RoadNetwork, p: &IdmParams, others: Others<'_>) {
        if self.lane_index != self.target_lane_index {
            // On the right road but not yet in the target lane: abort if someone else is
            // moving into the same lane close ahead.
            if self.lane_index.road == self.target_lane_index.road {
                for v in others.iter() {
                    if v.lane_index != self.target_lane_index
                        && v.target_lane_index == self.target_lane_index
                    {
                        let d = self.lane_distance_to(net, v);
                        let d_star = desired_gap(p, self, v);
                        if 0.0 < d && d < d_star {
                            self.target_lane_index = self.lane_index;
                            break;
                        }
                    }
                }
            }
            return;
        }
        let Driver::Idm { timer, .. } = &mut self.driver else {
            return;
        };
        if !(p.lane_change_delay < *timer) {
            return;
        }
        *timer = 0.0;
        let sides: Vec<LaneIndex> = net.side_lanes(self.lane_index).collect();
        for lane_index in sides {
            if !net.lane(lane_index).is_reachable_from(self.position) {
                continue;
            }
            if self.speed.abs() < 1.0 {
                continue;
            }
            if self.mobil(net, p, others, lane_index) {
                self.target_lane_index = lane_index;
            }
        }
    }

    fn mobil(
        &self,
        net: &RoadNetwork,
        p: &IdmParams,
        others: Others<'_>,
        lane_index: LaneIndex,
    ) -> bool {
        let (new_preceding, new_following) = neighbours(net, self, others, lane_index);
        let new_following_a = self.idm_acceleration(net, p, new_following, new_preceding);
        let new_following_pred_a = self.idm_acceleration(net, p, new_following, Some(self));
        if new_following_pred_a < -p.lane_change_max_braking_imposed {
            return false;
        }
        let (old_preceding, old_following) = neighbours(net, self, others, self.lane_index);
        let self_pred_a = self.idm_acceleration(net, p, Some(self), new_preceding);
        match self.route.first() {
            Some(RouteLane {
                id: Some(route_id), ..
            }) => {
                let sign = |x: i64| x.signum();
                let t = self.target_lane_index.id as i64;
                if sign(lane_index.id as i64 - t) != sign(*route_id as i64 - t) {
                    return false;
                }
                if self_pred_a < -p.lane_change_max_braking_imposed {
                    return false;
                }
            }
            _ => {
                let self_a = self.idm_acceleration(net, p, Some(self), old_preceding);
                let old_following_a = self.idm_acceleration(net, p, old_following, Some(self));
                let old_following_pred_a =
                    self.idm_acceleration(net, p, old_following, old_preceding);
                let jerk = self_pred_a - self_a
                    + p.politeness
                        * (new_following_pred_a - new_following_a + old_following_pred_a
                            - old_following_a);
                if jerk < p.lane_change_min_acc_gain {
                    return false;
                }
            }
        }
        true
    }
}

/// IDM desired gap `d0 + v T + v Δv / (2 sqrt(a b))` with the projected speed difference.
fn desired_gap(p: &IdmParams, ego: &Vehicle, front: &Vehicle) -> f64 {
    let d0 = p.distance_wanted;
    let tau = p.time_wanted;
    let ab = -p.comfort_acc_max * p.comfort_acc_min;
    let (ve, vf, dir) = (ego.velocity(), front.velocity(), ego.direction());
    let dv = (ve[0] - vf[0]) * dir[0] + (ve[1] - vf[1]) * dir[1];
    d0 + ego.speed * tau + ego.speed * dv / (2.0 * ab.sqrt())
}

/// IDM acceleration and desired gap of a follower behind a leader, exposed for unit tests
/// against highway-env (`primitives.json`).
pub fn idm_point(
    net: &RoadNetwork,
    params: &IdmParams,
    follower: &Vehicle,
    leader: Option<&Vehicle>,
) -> (f64, Option<f64>) {
    let acc = follower.idm_acceleration(net, params, Some(follower), leader);
    (acc, leader.map(|l| desired_gap(params, follower, l)))
}
