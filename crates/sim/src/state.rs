//! The world state as JSON, in the schema of the golden traces (`golden/SCHEMA.md`,
//! `InitialState` / `VehicleFull`): load any such state into a [`World`], write a world back.

use crate::road::{LaneIndex, RoadNetwork, RouteLane};
use crate::vehicle::{Control, Driver, IdmParams, Role, Vehicle};
use crate::world::{EnvConfig, SpeedReward, World};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::sync::Arc;

/// A problem in a state document, with the JSON path of the offending field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `{field}`: {message}")]
pub struct StateError {
    pub field: String,
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> StateError {
    StateError {
        field: field.into(),
        message: message.into(),
    }
}

/// `[from, to, id]` with a nullable id, as highway-env writes lane indices.
pub type LaneJson = (String, String, Option<i64>);

/// Low-level command as stored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlJson {
    pub steering: f64,
    pub acceleration: f64,
}

/// IDM parameters in highway-env's constant names.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct IdmParamsJson {
    pub ACC_MAX: f64,
    pub COMFORT_ACC_MAX: f64,
    pub COMFORT_ACC_MIN: f64,
    pub DISTANCE_WANTED: f64,
    pub TIME_WANTED: f64,
    pub DELTA: f64,
    pub DELTA_RANGE: [f64; 2],
    pub POLITENESS: f64,
    pub LANE_CHANGE_MIN_ACC_GAIN: f64,
    pub LANE_CHANGE_MAX_BRAKING_IMPOSED: f64,
    pub LANE_CHANGE_DELAY: f64,
}

impl From<&IdmParams> for IdmParamsJson {
    fn from(p: &IdmParams) -> Self {
        Self {
            ACC_MAX: p.acc_max,
            COMFORT_ACC_MAX: p.comfort_acc_max,
            COMFORT_ACC_MIN: p.comfort_acc_min,
            DISTANCE_WANTED: p.distance_wanted,
            TIME_WANTED: p.time_wanted,
            DELTA: p.delta,
            DELTA_RANGE: p.delta_range,
            POLITENESS: p.politeness,
            LANE_CHANGE_MIN_ACC_GAIN: p.lane_change_min_acc_gain,
            LANE_CHANGE_MAX_BRAKING_IMPOSED: p.lane_change_max_braking_imposed,
            LANE_CHANGE_DELAY: p.lane_change_delay,
        }
    }
}

impl From<&IdmParamsJson> for IdmParams {
    fn from(p: &IdmParamsJson) -> Self {
        Self {
            acc_max: p.ACC_MAX,
            comfort_acc_max: p.COMFORT_ACC_MAX,
            comfort_acc_min: p.COMFORT_ACC_MIN,
            distance_wanted: p.DISTANCE_WANTED,
            time_wanted: p.TIME_WANTED,
            delta: p.DELTA,
            delta_range: p.DELTA_RANGE,
            politeness: p.POLITENESS,
            lane_change_min_acc_gain: p.LANE_CHANGE_MIN_ACC_GAIN,
            lane_change_max_braking_imposed: p.LANE_CHANGE_MAX_BRAKING_IMPOSED,
            lane_change_delay: p.LANE_CHANGE_DELAY,
        }
    }
}

/// One vehicle (`VehicleState`, plus the `VehicleFull` keys in an initial state).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VehicleJson {
    pub id: usize,
    pub role: Option<String>,
    pub position: [f64; 2],
    pub heading: f64,
    pub speed: f64,
    pub lane_index: LaneJson,
    pub longitudinal: f64,
    pub lateral: f64,
    pub crashed: bool,
    pub target_lane_index: LaneJson,
    pub target_speed: f64,
    pub route: Vec<LaneJson>,
    pub action: ControlJson,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timer: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_index: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub destination: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub destination_position: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on_road: Option<bool>,
    #[serde(default)]
    pub impact: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub controller_params: Option<Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub idm_params: Option<IdmParamsJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub enable_lane_change: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_speeds: Option<Vec<f64>>,
}

/// Scenario counts recorded with a state.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScenarioInfo {
    pub n_circ: usize,
    pub n_interact: usize,
    pub n_interact_spawned: usize,
    pub circ_ring_lanes: Vec<u8>,
    pub n_vehicles: usize,
}

/// A full world state (`InitialState`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateJson {
    pub seed: Option<u64>,
    #[serde(default)]
    pub highway_env_version: Option<String>,
    pub config: Value,
    pub scenario: ScenarioInfo,
    pub roles: Vec<String>,
    pub time: f64,
    pub sim_steps: u64,
    pub vehicles: Vec<VehicleJson>,
}

pub const EGO_CLASS: &str = "highway_env.vehicle.controller.MDPVehicle";
pub const IDM_CLASS: &str = "highway_env.vehicle.behavior.IDMVehicle";

fn parse_role(s: &str, field: &str) -> Result<Role, StateError> {
    match s {
        "ego" => Ok(Role::Ego),
        "circulating" => Ok(Role::Circulating),
        "interacting" => Ok(Role::Interacting),
        "exiting" => Ok(Role::Exiting),
        other => Err(err(
            field,
            format!("unknown role {other:?} (expected ego, circulating, interacting or exiting)"),
        )),
    }
}

/// Resolves a `[from, to, id]` lane; `id` must be present and in range.
pub fn lane_from_json(
    net: &RoadNetwork,
    l: &LaneJson,
    field: &str,
) -> Result<LaneIndex, StateError> {
    let road = net.road_by_names(&l.0, &l.1).ok_or_else(|| {
        err(
            field,
            format!("no road {:?} -> {:?} in the roundabout network", l.0, l.1),
        )
    })?;
    let id =
        l.2.ok_or_else(|| err(field, "lane id is null; a lane index needs an integer id"))?;
    if id < 0 || id >= net.n_lanes(road) as i64 {
        return Err(err(
            field,
            format!(
                "lane id {id} out of range: road {} -> {} has {} lane(s)",
                l.0,
                l.1,
                net.n_lanes(road)
            ),
        ));
    }
    Ok(LaneIndex { road, id: id as u8 })
}

fn route_from_json(net: &RoadNetwork, l: &LaneJson, field: &str) -> Result<RouteLane, StateError> {
    let road = net.road_by_names(&l.0, &l.1).ok_or_else(|| {
        err(
            field,
            format!("no road {:?} -> {:?} in the roundabout network", l.0, l.1),
        )
    })?;
    let id = match l.2 {
        None => None,
        Some(id) if id >= 0 && id < net.n_lanes(road) as i64 => Some(id as u8),
        Some(id) => {
            return Err(err(
                field,
                format!("lane id {id} out of range for road {} -> {}", l.0, l.1),
            ))
        }
    };
    Ok(RouteLane { road, id })
}

/// The `(from, to, id)` names of a lane.
pub fn lane_to_json(net: &RoadNetwork, li: LaneIndex) -> LaneJson {
    let (f, t, id) = net.lane_names(li);
    (f.to_string(), t.to_string(), Some(id as i64))
}

fn route_to_json(net: &RoadNetwork, r: &RouteLane) -> LaneJson {
    let road = &net.roads[r.road as usize];
    (
        net.node_name(road.from).to_string(),
        net.node_name(road.to).to_string(),
        r.id.map(|i| i as i64),
    )
}

fn finite(x: f64, field: &str) -> Result<f64, StateError> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(err(field, format!("must be a finite number, got {x}")))
    }
}

/// Builds a vehicle from its JSON form; `field` is the JSON path prefix for errors.
pub fn vehicle_from_json(
    net: &RoadNetwork,
    v: &VehicleJson,
    role: Role,
    field: &str,
) -> Result<Vehicle, StateError> {
    let f = |k: &str| format!("{field}.{k}");
    for (k, x) in [
        ("position[0]", v.position[0]),
        ("position[1]", v.position[1]),
        ("heading", v.heading),
        ("speed", v.speed),
        ("target_speed", v.target_speed),
        ("action.steering", v.action.steering),
        ("action.acceleration", v.action.acceleration),
    ] {
        finite(x, &f(k))?;
    }
    let lane_index = lane_from_json(net, &v.lane_index, &f("lane_index"))?;
    let target_lane_index = lane_from_json(net, &v.target_lane_index, &f("target_lane_index"))?;
    let route = v
        .route
        .iter()
        .enumerate()
        .map(|(k, r)| route_from_json(net, r, &f(&format!("route[{k}]"))))
        .collect::<Result<Vec<_>, _>>()?;
    let is_ego = match v.class.as_deref() {
        Some(EGO_CLASS) => true,
        Some(IDM_CLASS) => false,
        Some(other) => {
            return Err(err(
                f("class"),
                format!(
                    "unsupported vehicle class {other:?} (expected {EGO_CLASS} or {IDM_CLASS})"
                ),
            ))
        }
        None => role == Role::Ego,
    };
    let driver = if is_ego {
        let target_speeds = v
            .target_speeds
            .clone()
            .unwrap_or_else(|| vec![0.0, 8.0, 16.0]);
        if target_speeds.len() < 2 || target_speeds.iter().any(|x| !x.is_finite()) {
            return Err(err(f("target_speeds"), "needs at least two finite speeds"));
        }
        let speed_index = v
            .speed_index
            .ok_or_else(|| err(f("speed_index"), "missing for the ego vehicle"))?;
        if speed_index >= target_speeds.len() {
            return Err(err(
                f("speed_index"),
                format!(
                    "{speed_index} is out of range for {} target speeds",
                    target_speeds.len()
                ),
            ));
        }
        Driver::Ego {
            speed_index,
            target_speeds,
        }
    } else {
        let params: IdmParams = match &v.idm_params {
            Some(p) => p.into(),
            None => IdmParams::default(),
        };
        let timer = v
            .timer
            .ok_or_else(|| err(f("timer"), "missing for an IDM vehicle"))?;
        Driver::Idm {
            params,
            timer: finite(timer, &f("timer"))?,
            enable_lane_change: v.enable_lane_change.unwrap_or(true),
        }
    };
    Ok(Vehicle {
        role,
        position: v.position,
        heading: v.heading,
        speed: v.speed,
        control: Control {
            steering: v.action.steering,
            acceleration: v.action.acceleration,
        },
        crashed: v.crashed,
        impact: v.impact,
        lane_index,
        target_lane_index,
        target_speed: v.target_speed,
        route,
        driver,
        point: net.point(v.position),
    })
}

/// The JSON form of a vehicle (`full` adds the `VehicleFull` keys).
pub fn vehicle_to_json(net: &RoadNetwork, id: usize, v: &Vehicle, full: bool) -> VehicleJson {
    let (s, r) = net.lane(v.lane_index).local_coordinates(v.position);
    let (timer, speed_index, target_speeds, idm_params, enable_lane_change, class) = match &v.driver
    {
        Driver::Ego {
            speed_index,
            target_speeds,
        } => (
            None,
            Some(*speed_index),
            Some(target_speeds.clone()),
            None,
            None,
            EGO_CLASS,
        ),
        Driver::Idm {
            params,
            timer,
            enable_lane_change,
        } => (
            Some(*timer),
            None,
            None,
            Some(IdmParamsJson::from(params)),
            Some(*enable_lane_change),
            IDM_CLASS,
        ),
    };
    let destination = v.route.last().map(|last| {
        let road = &net.roads[last.road as usize];
        let lane = net.lane(LaneIndex {
            road: last.road,
            id: last.id.unwrap_or(0),
        });
        (
            net.node_name(road.to).to_string(),
            lane.position(lane.length, 0.0),
        )
    });
    VehicleJson {
        id,
        role: Some(v.role.name().to_string()),
        position: v.position,
        heading: v.heading,
        speed: v.speed,
        lane_index: lane_to_json(net, v.lane_index),
        longitudinal: s,
        lateral: r,
        crashed: v.crashed,
        target_lane_index: lane_to_json(net, v.target_lane_index),
        target_speed: v.target_speed,
        route: v.route.iter().map(|r| route_to_json(net, r)).collect(),
        action: ControlJson {
            steering: v.control.steering,
            acceleration: v.control.acceleration,
        },
        timer,
        speed_index,
        class: full.then(|| class.to_string()),
        destination: if full {
            destination.as_ref().map(|d| d.0.clone())
        } else {
            None
        },
        destination_position: if full {
            Some(destination.map(|d| d.1).unwrap_or(v.position))
        } else {
            None
        },
        on_road: full.then(|| v.on_road(net)),
        impact: v.impact,
        controller_params: None,
        idm_params: if full { idm_params } else { None },
        enable_lane_change: if full { enable_lane_change } else { None },
        target_speeds: if full { target_speeds } else { None },
    }
}

fn get<'a>(cfg: &'a Map<String, Value>, key: &str) -> Result<&'a Value, StateError> {
    cfg.get(key)
        .ok_or_else(|| err(format!("config.{key}"), "missing"))
}

fn get_f64(cfg: &Map<String, Value>, key: &str) -> Result<f64, StateError> {
    get(cfg, key)?
        .as_f64()
        .ok_or_else(|| err(format!("config.{key}"), "expected a number"))
}

fn get_u32(cfg: &Map<String, Value>, key: &str) -> Result<u32, StateError> {
    get(cfg, key)?
        .as_u64()
        .and_then(|x| u32::try_from(x).ok())
        .ok_or_else(|| err(format!("config.{key}"), "expected a positive integer"))
}

fn get_bool(cfg: &Map<String, Value>, key: &str, default: bool) -> Result<bool, StateError> {
    match cfg.get(key) {
        None => Ok(default),
        Some(v) => v
            .as_bool()
            .ok_or_else(|| err(format!("config.{key}"), "expected true or false")),
    }
}

/// Reads the environment settings from a highway-env config dictionary (other keys ignored).
pub fn env_config_from_highway_env(config: &Value) -> Result<EnvConfig, StateError> {
    let cfg = config
        .as_object()
        .ok_or_else(|| err("config", "expected an object of highway-env settings"))?;
    let d = EnvConfig::default();
    let range = match cfg.get("reward_speed_range") {
        None => d.reward_speed_range,
        Some(v) => serde_json::from_value::<[f64; 2]>(v.clone())
            .map_err(|_| err("config.reward_speed_range", "expected [lo, hi]"))?,
    };
    let c = EnvConfig {
        simulation_frequency: get_u32(cfg, "simulation_frequency")?,
        policy_frequency: get_u32(cfg, "policy_frequency")?,
        duration: get_f64(cfg, "duration")?,
        collision_reward: get_f64(cfg, "collision_reward")?,
        high_speed_reward: get_f64(cfg, "high_speed_reward")?,
        lane_change_reward: get_f64(cfg, "lane_change_reward")?,
        reward_speed_range: range,
        speed_reward: match cfg.get("speed_reward") {
            None => d.speed_reward,
            Some(v) => serde_json::from_value(v.clone()).map_err(|_| {
                err(
                    "config.speed_reward",
                    "expected \"indicator\" or \"speed_index\"",
                )
            })?,
        },
        normalize_reward: get_bool(cfg, "normalize_reward", d.normalize_reward)?,
        reward_on_road_factor: get_bool(cfg, "reward_on_road_factor", d.reward_on_road_factor)?,
        arrival_roads: match cfg.get("arrival_roads") {
            None => d.arrival_roads,
            Some(v) => serde_json::from_value(v.clone()).map_err(|_| {
                err(
                    "config.arrival_roads",
                    "expected a list of [from, to] node names",
                )
            })?,
        },
        neighbour_vehicles_connected_lanes: get_bool(
            cfg,
            "neighbour_vehicles_connected_lanes",
            d.neighbour_vehicles_connected_lanes,
        )?,
    };
    c.validate().map_err(|m| err("config", m))?;
    Ok(c)
}

/// The highway-env-style config dictionary written with a state.
pub fn env_config_to_highway_env(c: &EnvConfig) -> Map<String, Value> {
    let mut m = Map::new();
    let mut put = |k: &str, v: Value| {
        m.insert(k.to_string(), v);
    };
    put("simulation_frequency", c.simulation_frequency.into());
    put("policy_frequency", c.policy_frequency.into());
    put("duration", c.duration.into());
    put("collision_reward", c.collision_reward.into());
    put("high_speed_reward", c.high_speed_reward.into());
    put("lane_change_reward", c.lane_change_reward.into());
    put(
        "reward_speed_range",
        serde_json::json!(c.reward_speed_range),
    );
    put("normalize_reward", c.normalize_reward.into());
    put("reward_on_road_factor", c.reward_on_road_factor.into());
    // written only when not the paper's defaults, so existing states stay as they were:
    // highway-env's own key, and uwdt's name of the speed term
    if c.neighbour_vehicles_connected_lanes {
        put("neighbour_vehicles_connected_lanes", true.into());
    }
    if c.speed_reward != SpeedReward::Indicator {
        put(
            "speed_reward",
            serde_json::to_value(c.speed_reward).expect("an enum name"),
        );
    }
    // the reference's key of the same name (tools/reference/scenario.py)
    if c.arrival_roads != EnvConfig::default().arrival_roads {
        put("arrival_roads", serde_json::json!(c.arrival_roads));
    }
    m
}

impl StateJson {
    /// Builds the world this state describes. Errors carry the JSON path of the bad field.
    pub fn to_world(&self, net: Arc<RoadNetwork>) -> Result<World, StateError> {
        let config = env_config_from_highway_env(&self.config)?;
        if self.vehicles.is_empty() {
            return Err(err(
                "vehicles",
                "empty: a state needs at least the ego vehicle",
            ));
        }
        if self.roles.len() != self.vehicles.len() {
            return Err(err(
                "roles",
                format!(
                    "{} roles for {} vehicles (one role per vehicle expected)",
                    self.roles.len(),
                    self.vehicles.len()
                ),
            ));
        }
        finite(self.time, "time")?;
        let mut vehicles = Vec::with_capacity(self.vehicles.len());
        for (i, v) in self.vehicles.iter().enumerate() {
            let field = format!("vehicles[{i}]");
            if v.id != i {
                return Err(err(
                    format!("{field}.id"),
                    format!("is {} but the vehicle is at position {i}", v.id),
                ));
            }
            let role = parse_role(&self.roles[i], &format!("roles[{i}]"))?;
            if let Some(r) = &v.role {
                if r != &self.roles[i] {
                    return Err(err(
                        format!("{field}.role"),
                        format!("{r:?} disagrees with roles[{i}] = {:?}", self.roles[i]),
                    ));
                }
            }
            vehicles.push(vehicle_from_json(&net, v, role, &field)?);
        }
        if vehicles[0].role != Role::Ego || !vehicles[0].is_ego() {
            return Err(err(
                "vehicles[0]",
                "the first vehicle must be the ego (role \"ego\", an MDPVehicle)",
            ));
        }
        if let Some(k) = vehicles
            .iter()
            .skip(1)
            .position(|v| v.is_ego() || v.role == Role::Ego)
        {
            return Err(err(
                format!("vehicles[{}]", k + 1),
                "only the first vehicle may be the ego",
            ));
        }
        let mut w = World::new(net, config, vehicles).map_err(|m| err("vehicles", m))?;
        w.time = self.time;
        w.steps = self.sim_steps;
        Ok(w)
    }

    /// The state of a world, with the given scenario record and extra config keys.
    pub fn from_world(
        world: &World,
        seed: Option<u64>,
        scenario: ScenarioInfo,
        extra_config: Map<String, Value>,
    ) -> Self {
        let mut config = env_config_to_highway_env(&world.config);
        config.extend(extra_config);
        Self {
            seed,
            highway_env_version: None,
            config: Value::Object(config),
            scenario,
            roles: world
                .vehicles
                .iter()
                .map(|v| v.role.name().to_string())
                .collect(),
            time: world.time,
            sim_steps: world.steps,
            vehicles: world
                .vehicles
                .iter()
                .enumerate()
                .map(|(i, v)| vehicle_to_json(&world.net, i, v, true))
                .collect(),
        }
    }
}
