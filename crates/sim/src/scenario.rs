//! The paper's traffic scenario (Sec. II): the ego on the south approach, circulating
//! traffic from the west, interacting traffic on the ring upstream of the south entry and
//! two exiting vehicles on the east approach — sampled from an explicit seed (ChaCha20).
//! Every choice the paper leaves open is a field of [`ScenarioConfig`], defaults as in
//! `docs/reference-scenario.md` (the Python reference: `tools/reference/scenario.py`).

use crate::math::{floored_mod, norm, sub};
use crate::road::{LaneIndex, RoadNetwork, RouteLane};
use crate::state::ScenarioInfo;
use crate::vehicle::{speed_to_index, Control, Driver, IdmParams, Role, Vehicle};
use crate::world::{EnvConfig, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha20Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Traffic density levels of the paper's evaluation (Sec. V-B), by interacting-vehicle count.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Density {
    /// N_interact ∈ {0, 1, 2}.
    Low,
    /// N_interact = 3.
    Medium,
    /// N_interact = 4.
    High,
}

impl Density {
    pub const ALL: [Density; 3] = [Density::Low, Density::Medium, Density::High];

    /// The density an interacting-vehicle count belongs to.
    pub fn of_n_interact(n: usize) -> Density {
        match n {
            0..=2 => Density::Low,
            3 => Density::Medium,
            _ => Density::High,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Density::Low => "low",
            Density::Medium => "medium",
            Density::High => "high",
        }
    }

    /// The interacting-vehicle counts of this level (drawn uniformly).
    pub fn n_interact_choices(self) -> &'static [usize] {
        match self {
            Density::Low => &[0, 1, 2],
            Density::Medium => &[3],
            Density::High => &[4],
        }
    }
}

impl std::str::FromStr for Density {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "low" => Ok(Density::Low),
            "medium" => Ok(Density::Medium),
            "high" => Ok(Density::High),
            other => Err(format!(
                "unknown density {other:?}: expected low, medium or high"
            )),
        }
    }
}

/// `[from, to, id]` lane as configured.
pub type LaneSpec = (String, String, usize);

/// Most interacting vehicles a scenario may ask for (each is placed by up to
/// `spawn_max_tries` draws, so the bound keeps a reset from taking unbounded time).
pub const MAX_INTERACT: usize = 64;
/// Most placement draws per vehicle.
pub const MAX_SPAWN_TRIES: usize = 10_000;
/// One lap of the outer ring lane (radius 24 m) [m]: the farthest upstream an interacting
/// vehicle can start.
pub const RING_LAP: f64 = 150.0;

/// The named scenarios (`docs/scenario.md`): `calibrated`, the paper's regime recovered
/// from its own Table I (`uwdt scenario calibrate`), and `tight`, the scenario uwdt was
/// first built with, in which ring traffic reaches the merge exactly when a fast ego does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScenarioName {
    Calibrated,
    Tight,
}

impl ScenarioName {
    pub const ALL: [ScenarioName; 2] = [ScenarioName::Calibrated, ScenarioName::Tight];
    pub const NAMES: [&'static str; 2] = ["calibrated", "tight"];

    pub fn name(self) -> &'static str {
        match self {
            ScenarioName::Calibrated => "calibrated",
            ScenarioName::Tight => "tight",
        }
    }

    /// The scenario's every parameter.
    pub fn config(self) -> ScenarioConfig {
        match self {
            ScenarioName::Calibrated => ScenarioConfig::calibrated(),
            ScenarioName::Tight => ScenarioConfig::tight(),
        }
    }
}

impl std::fmt::Display for ScenarioName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ScenarioName {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "calibrated" => Ok(ScenarioName::Calibrated),
            "tight" => Ok(ScenarioName::Tight),
            other => Err(format!(
                "unknown scenario {other:?}: expected calibrated or tight"
            )),
        }
    }
}

/// Every parameter of the scenario; [`ScenarioName`] gives the two named ones. Read from
/// a file with [`ScenarioConfig::from_table`], which understands `name`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Environment timing and reward.
    pub env: EnvConfig,
    pub ego_lane: LaneSpec,
    /// Ego start, metres along `ego_lane` (125 m: 2.5 m before the approach's sine part).
    pub ego_longitudinal: f64,
    pub ego_speed: f64,
    pub ego_destination: String,
    pub ego_target_speeds: Vec<f64>,
    /// Background speed ~ N(mean, std²) [m/s].
    pub bg_speed_mean: f64,
    pub bg_speed_std: f64,
    /// Gaussian noise on every background longitudinal position [m].
    pub bg_longitudinal_std: f64,
    /// Range of the IDM exponent DELTA drawn per vehicle.
    pub idm_delta_range: [f64; 2],
    /// N_circ ~ U{lo..=hi}.
    pub n_circ_range: [usize; 2],
    pub circ_lane: LaneSpec,
    /// Nominal longitudinal of circulating slot k (cycled).
    pub circ_longitudinals: Vec<f64>,
    pub circ_destinations: Vec<String>,
    /// N_interact ~ U{lo..=hi} (the mixed training distribution).
    pub n_interact_range: [usize; 2],
    /// Arc length upstream of the south entry, U[lo, hi] [m].
    pub interact_upstream_range: [f64; 2],
    /// Ring lanes an interacting vehicle is placed on, one drawn uniformly per try (0 the
    /// inner lane, 1 the outer). Written only when it is not both lanes, the one choice
    /// there was before the key existed, so earlier files and stage hashes stand.
    #[serde(
        default = "both_ring_lanes",
        skip_serializing_if = "is_both_ring_lanes"
    )]
    pub interact_lanes: Vec<u8>,
    pub interact_destinations: Vec<String>,
    /// Ring nodes in driving order and the entry node the interacting traffic approaches.
    pub ring_nodes: Vec<String>,
    pub entry_node: String,
    /// Minimum centre distance of a new interacting vehicle to those already placed [m].
    pub spawn_min_distance: f64,
    pub spawn_max_tries: usize,
    pub exit_lane: LaneSpec,
    pub exit_longitudinals: Vec<f64>,
    pub exit_destination: String,
    /// Fix N_circ instead of sampling it.
    pub force_n_circ: Option<usize>,
    /// Fix N_interact instead of sampling it.
    pub force_n_interact: Option<usize>,
}

impl ScenarioConfig {
    /// `tight`: the scenario uwdt was first built with, every value as
    /// `tools/reference/scenario.py` and `docs/reference-scenario.md` give it.
    pub fn tight() -> Self {
        let s = |x: &str| x.to_string();
        let dests = vec![s("exr"), s("nxr"), s("wxr")];
        Self {
            env: EnvConfig::default(),
            ego_lane: (s("ser"), s("ses"), 0),
            ego_longitudinal: 125.0,
            ego_speed: 8.0,
            ego_destination: s("nxs"),
            ego_target_speeds: vec![0.0, 8.0, 16.0],
            bg_speed_mean: 16.0,
            bg_speed_std: 0.1,
            bg_longitudinal_std: 1.0,
            idm_delta_range: [3.5, 4.5],
            n_circ_range: [0, 2],
            circ_lane: (s("wer"), s("wes"), 0),
            circ_longitudinals: vec![115.0, 90.0],
            circ_destinations: dests.clone(),
            n_interact_range: [0, 4],
            interact_upstream_range: [8.0, 48.0],
            interact_lanes: both_ring_lanes(),
            interact_destinations: dests,
            ring_nodes: ["se", "ex", "ee", "nx", "ne", "wx", "we", "sx"]
                .map(s)
                .to_vec(),
            entry_node: s("se"),
            spawn_min_distance: 8.0,
            spawn_max_tries: 100,
            exit_lane: (s("eer"), s("ees"), 0),
            exit_longitudinals: vec![50.0, 0.0],
            exit_destination: s("exr"),
            force_n_circ: None,
            force_n_interact: None,
        }
    }

    /// `calibrated`: `tight` with the choices the paper leaves open set to the values
    /// that fit its Table I best on the scripted stand-ins of its BC (`idle`) and DT
    /// (`faster`) — `uwdt scenario calibrate`, `docs/results/calibration/` and
    /// `docs/scenario.md`. Never fitted on a learner.
    pub fn calibrated() -> Self {
        let mut c = Self::tight();
        c.interact_upstream_range = CALIBRATED.window;
        c.interact_lanes = CALIBRATED.lanes.to_vec();
        c.env.speed_reward = CALIBRATED.speed_reward;
        c.env.arrival_roads = CALIBRATED
            .arrival_roads
            .iter()
            .map(|[a, b]| [a.to_string(), b.to_string()])
            .collect();
        c
    }

    /// The named scenario this configuration is, if it is one exactly.
    pub fn name(&self) -> Option<ScenarioName> {
        ScenarioName::ALL.into_iter().find(|n| n.config() == *self)
    }

    /// A scenario read from a table (a TOML file's or a JSON object's). A table with a
    /// `name` key (`"calibrated"` or `"tight"`) is read over that scenario: the keys it
    /// gives replace the named scenario's, nested `[env]` keys one by one. Without `name`,
    /// `base` is the scenario it is read over, if given; with neither, the table must give
    /// every key (as files written before scenarios had names do). The error names the
    /// field.
    pub fn from_table(
        table: serde_json::Value,
        base: Option<ScenarioName>,
    ) -> Result<Self, ScenarioError> {
        let serde_json::Value::Object(mut keys) = table else {
            return Err(bad("(top level)", "expected a table of scenario keys"));
        };
        let named = match keys.remove("name") {
            None => None,
            Some(serde_json::Value::String(n)) => {
                Some(n.parse::<ScenarioName>().map_err(|e| bad("name", e))?)
            }
            Some(other) => {
                return Err(bad(
                    "name",
                    format!("expected \"calibrated\" or \"tight\", got {other}"),
                ))
            }
        };
        if let (Some(n), Some(b)) = (named, base) {
            if n != b {
                return Err(bad(
                    "name",
                    format!("the table names {n} but the scenario asked for is {b}: give one"),
                ));
            }
        }
        let value = match named.or(base) {
            Some(n) => {
                let mut merged = serde_json::to_value(n.config()).expect("a scenario serialises");
                overlay(&mut merged, serde_json::Value::Object(keys));
                merged
            }
            None => serde_json::Value::Object(keys),
        };
        serde_path_to_error::deserialize::<_, ScenarioConfig>(value).map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner().to_string();
            let hint = if named.or(base).is_none() && inner.starts_with("missing field") {
                ": a table without `name` must give every key; start it with \
                 `name = \"calibrated\"` or `name = \"tight\"` to give only the keys that differ"
            } else {
                ""
            };
            bad(
                if path == "." { "(top level)" } else { &path },
                format!("{inner}{hint}"),
            )
        })
    }
}

/// What `calibrated` changes in `tight`: the winner of `uwdt scenario calibrate`
/// (`docs/results/calibration/calibration.json`, checked by a test).
pub struct CalibratedChoices {
    pub window: [f64; 2],
    pub lanes: &'static [u8],
    pub speed_reward: crate::world::SpeedReward,
    pub arrival_roads: &'static [[&'static str; 2]],
}

pub const CALIBRATED: CalibratedChoices = CalibratedChoices {
    window: [36.0, 80.0],
    lanes: &[0, 1],
    speed_reward: crate::world::SpeedReward::SpeedIndex,
    arrival_roads: &[["nxs", "nxr"]],
};

/// `over`'s keys replace `base`'s; tables are merged key by key, anything else replaced.
fn overlay(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => overlay(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// Reads a scenario table with [`ScenarioConfig::from_table`] (no base): for the
/// `scenario` field of study configurations (`#[serde(deserialize_with = …)]`).
pub fn deserialize_named<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<ScenarioConfig, D::Error> {
    let table = serde_json::Value::deserialize(d)?;
    ScenarioConfig::from_table(table, None).map_err(serde::de::Error::custom)
}

/// Writes a scenario with `name` first when it is a named one, so that a printed
/// configuration says which (`#[serde(serialize_with = …)]`).
pub fn serialize_named<S: serde::Serializer>(c: &ScenarioConfig, s: S) -> Result<S::Ok, S::Error> {
    Named(c).serialize(s)
}

/// A scenario as a file shows it: `name = "…"` first when it is a named one.
pub struct Named<'a>(pub &'a ScenarioConfig);

impl Serialize for Named<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        #[derive(Serialize)]
        struct WithName<'a> {
            #[serde(skip_serializing_if = "Option::is_none")]
            name: Option<ScenarioName>,
            #[serde(flatten)]
            config: &'a ScenarioConfig,
        }
        WithName {
            name: self.0.name(),
            config: self.0,
        }
        .serialize(s)
    }
}

/// A problem with a scenario configuration, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("scenario config field `{field}`: {message}")]
pub struct ScenarioError {
    pub field: String,
    pub message: String,
}

fn bad(field: &str, message: impl Into<String>) -> ScenarioError {
    ScenarioError {
        field: field.to_string(),
        message: message.into(),
    }
}

/// A sampled episode start: the world and what was drawn.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub seed: u64,
    pub world: World,
    pub info: ScenarioInfo,
}

impl ScenarioConfig {
    fn lane(
        &self,
        net: &RoadNetwork,
        spec: &LaneSpec,
        field: &str,
    ) -> Result<LaneIndex, ScenarioError> {
        net.lane_index(&spec.0, &spec.1, spec.2).ok_or_else(|| {
            bad(
                field,
                format!(
                    "no lane {:?} -> {:?} id {} in the network",
                    spec.0, spec.1, spec.2
                ),
            )
        })
    }

    fn node(&self, net: &RoadNetwork, name: &str, field: &str) -> Result<u8, ScenarioError> {
        net.node(name)
            .ok_or_else(|| bad(field, format!("no node {name:?} in the network")))
    }

    /// Checks every field against the network; the error names the first bad one.
    pub fn validate(&self, net: &RoadNetwork) -> Result<(), ScenarioError> {
        self.env
            .check()
            .map_err(|(field, m)| bad(&format!("env.{field}"), m))?;
        self.lane(net, &self.ego_lane, "ego_lane")?;
        self.lane(net, &self.circ_lane, "circ_lane")?;
        self.lane(net, &self.exit_lane, "exit_lane")?;
        self.node(net, &self.ego_destination, "ego_destination")?;
        self.node(net, &self.exit_destination, "exit_destination")?;
        self.node(net, &self.entry_node, "entry_node")?;
        for d in &self.circ_destinations {
            self.node(net, d, "circ_destinations")?;
        }
        for d in &self.interact_destinations {
            self.node(net, d, "interact_destinations")?;
        }
        for w in self.ring_nodes.windows(2) {
            if net.road_by_names(&w[0], &w[1]).is_none() {
                return Err(bad("ring_nodes", format!("no road {} -> {}", w[0], w[1])));
            }
        }
        // a ring closes: interacting vehicles are placed upstream of the entry, round it
        if let (Some(last), Some(first)) = (self.ring_nodes.last(), self.ring_nodes.first()) {
            if net.road_by_names(last, first).is_none() {
                return Err(bad(
                    "ring_nodes",
                    format!("no road {last} -> {first}: the ring must close (its last node leads to its first)"),
                ));
            }
        }
        if !self.ring_nodes.contains(&self.entry_node) {
            return Err(bad("entry_node", "must be one of ring_nodes"));
        }
        if self.circ_destinations.is_empty() {
            return Err(bad("circ_destinations", "must not be empty"));
        }
        if self.interact_destinations.is_empty() {
            return Err(bad("interact_destinations", "must not be empty"));
        }
        if self.circ_longitudinals.is_empty() {
            return Err(bad("circ_longitudinals", "must not be empty"));
        }
        if self.n_circ_range[0] > self.n_circ_range[1] {
            return Err(bad("n_circ_range", "expected [lo, hi] with lo <= hi"));
        }
        if self.n_interact_range[0] > self.n_interact_range[1] {
            return Err(bad("n_interact_range", "expected [lo, hi] with lo <= hi"));
        }
        let [ulo, uhi] = self.interact_upstream_range;
        if !(ulo.is_finite() && uhi.is_finite() && 0.0 <= ulo && ulo < uhi) {
            return Err(bad(
                "interact_upstream_range",
                "expected [lo, hi] with 0 <= lo < hi",
            ));
        }
        let lanes = &self.interact_lanes;
        if lanes.is_empty()
            || lanes.iter().any(|&l| l > 1)
            || lanes
                .iter()
                .enumerate()
                .any(|(i, l)| lanes[..i].contains(l))
        {
            return Err(bad(
                "interact_lanes",
                format!(
                    "expected distinct ring lanes out of [0, 1] (0 inner, 1 outer), got {lanes:?}"
                ),
            ));
        }
        let [dlo, dhi] = self.idm_delta_range;
        if !(dlo.is_finite() && dhi.is_finite() && dlo <= dhi) {
            return Err(bad("idm_delta_range", "expected [lo, hi] with lo <= hi"));
        }
        // physical quantities, each within what is meaningful on this road (a vehicle's
        // speed is at most MAX_SPEED; a lane is at most a few hundred metres long)
        let max_speed = crate::vehicle::MAX_SPEED;
        for (name, x, lo, hi, unit) in [
            ("ego_speed", self.ego_speed, 0.0, max_speed, "m/s"),
            ("bg_speed_mean", self.bg_speed_mean, 0.0, max_speed, "m/s"),
            ("bg_speed_std", self.bg_speed_std, 0.0, 10.0, "m/s"),
            (
                "bg_longitudinal_std",
                self.bg_longitudinal_std,
                0.0,
                20.0,
                "m",
            ),
            (
                "spawn_min_distance",
                self.spawn_min_distance,
                0.0,
                40.0,
                "m",
            ),
        ] {
            if !(lo..=hi).contains(&x) {
                return Err(bad(
                    name,
                    format!("must be in [{lo}, {hi}] {unit}, got {x}"),
                ));
            }
        }
        if !(0.0 < dlo && dhi <= 20.0) {
            return Err(bad(
                "idm_delta_range",
                format!("expected 0 < lo <= hi <= 20 (the IDM exponent; highway-env's is [3.5, 4.5]), got [{dlo}, {dhi}]"),
            ));
        }
        if uhi > RING_LAP {
            return Err(bad(
                "interact_upstream_range",
                format!(
                    "hi must be at most {RING_LAP} m (one lap of the outer ring lane), got {uhi}"
                ),
            ));
        }
        if self.ego_target_speeds.len() < 2
            || self.ego_target_speeds.windows(2).any(|w| !(w[0] < w[1]))
            || self
                .ego_target_speeds
                .iter()
                .any(|v| !(0.0..=max_speed).contains(v))
        {
            return Err(bad(
                "ego_target_speeds",
                format!("needs at least two increasing speeds in [0, {max_speed}] m/s"),
            ));
        }
        // longitudinal positions: on their lanes (a little before or past an end is allowed,
        // as highway-env's make_on_lane allows it)
        let along = |spec: &LaneSpec, field: &str, xs: &[f64]| -> Result<(), ScenarioError> {
            let len = net.lane(self.lane(net, spec, field)?).length;
            for &x in xs {
                if !(-len..=2.0 * len).contains(&x) {
                    return Err(bad(
                        field,
                        format!("{x} m is off its lane (length {len:.1} m): expected -{len:.1} to {:.1}", 2.0 * len),
                    ));
                }
            }
            Ok(())
        };
        along(&self.ego_lane, "ego_longitudinal", &[self.ego_longitudinal])?;
        along(
            &self.circ_lane,
            "circ_longitudinals",
            &self.circ_longitudinals,
        )?;
        along(
            &self.exit_lane,
            "exit_longitudinals",
            &self.exit_longitudinals,
        )?;
        if !(1..=MAX_SPAWN_TRIES).contains(&self.spawn_max_tries) {
            return Err(bad(
                "spawn_max_tries",
                format!("must be in [1, {MAX_SPAWN_TRIES}]"),
            ));
        }
        // the most vehicles of a kind an episode may get: the forced count when there is
        // one, else the top of the drawn range
        let at_most = |forced: Option<usize>,
                       range: [usize; 2],
                       names: [&str; 2],
                       most: usize,
                       what: &str| {
            let (field, n) = match forced {
                Some(n) => (names[0], n),
                None => (names[1], range[1]),
            };
            if n > most {
                return Err(bad(field, format!("at most {most} {what}, got {n}")));
            }
            Ok(())
        };
        // one circulating vehicle per slot of circ_longitudinals: more would stack vehicles
        // on the same spawn points
        at_most(
            self.force_n_circ,
            self.n_circ_range,
            ["force_n_circ", "n_circ_range"],
            self.circ_longitudinals.len(),
            "circulating vehicles (one per entry of circ_longitudinals)",
        )?;
        at_most(
            self.force_n_interact,
            self.n_interact_range,
            ["force_n_interact", "n_interact_range"],
            MAX_INTERACT,
            "interacting vehicles",
        )?;
        // (after the counts, so a count out of range is named as such)
        // room for every interacting vehicle: they stand in single file (two lanes 4 m apart
        // are closer than the spacing), at least spawn_min_distance apart
        let wanted = self.force_n_interact.unwrap_or(self.n_interact_range[1]);
        if self.spawn_min_distance > 0.0 {
            let room = ((uhi - ulo) / self.spawn_min_distance).floor() as usize + 1;
            if wanted > room {
                return Err(bad(
                    "spawn_min_distance",
                    format!(
                        "{} m leaves room for {room} interacting vehicles in `interact_upstream_range` [{ulo}, {uhi}] m, but `{}` asks for up to {wanted}: widen the window, or lower the spacing or the count",
                        self.spawn_min_distance,
                        if self.force_n_interact.is_some() { "force_n_interact" } else { "n_interact_range" }
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The lane and longitudinal `distance` metres upstream of the entry node along ring
    /// lane `lane_id`.
    fn ring_upstream(&self, net: &RoadNetwork, distance: f64, lane_id: u8) -> (LaneIndex, f64) {
        let ring = &self.ring_nodes;
        let n = ring.len();
        let idx = ring
            .iter()
            .position(|x| *x == self.entry_node)
            .expect("validated");
        let mut rem = distance;
        let mut last = None;
        for k in 1..=n {
            // the k-th road upstream of the entry: ring[idx - k] -> ring[idx - k + 1]
            let a = &ring[(idx + 2 * n - k) % n];
            let b = &ring[(idx + 2 * n - k + 1) % n];
            let road = net.road_by_names(a, b).expect("validated ring");
            let li = LaneIndex {
                road,
                id: lane_id.min(net.n_lanes(road) - 1),
            };
            let len = net.lane(li).length;
            if rem <= len {
                return (li, len - rem);
            }
            rem -= len;
            last = Some(li);
        }
        (last.expect("non-empty ring"), 0.0)
    }

    /// Samples one episode start from `seed`. `density` restricts N_interact to that
    /// level's counts (`force_n_interact`, when set, wins over both).
    pub fn sample(
        &self,
        net: &Arc<RoadNetwork>,
        seed: u64,
        density: Option<Density>,
    ) -> Result<Scenario, ScenarioError> {
        self.validate(net)?;
        let mut rng = ChaCha20Rng::seed_from_u64(seed);
        let mut vehicles: Vec<Vehicle> = Vec::new();

        // ego
        let ego_lane = self.lane(net, &self.ego_lane, "ego_lane")?;
        let lane = net.lane(ego_lane);
        let position = lane.position(self.ego_longitudinal, 0.0);
        let heading = lane.heading_at(140.0); // stock roundabout-v0 value (constant on a straight lane)
        let ego_dest = self.node(net, &self.ego_destination, "ego_destination")?;
        let speed_index = speed_to_index(&self.ego_target_speeds, self.ego_speed);
        let mut ego = new_vehicle(
            net,
            Role::Ego,
            position,
            heading,
            self.ego_speed,
            Driver::Ego {
                speed_index,
                target_speeds: self.ego_target_speeds.clone(),
            },
        );
        ego.target_speed = self.ego_target_speeds[speed_index];
        ego.route = net.plan_route(ego.lane_index, ego_dest);
        vehicles.push(ego);

        // counts
        let n_circ = self
            .force_n_circ
            .unwrap_or_else(|| rng.gen_range(self.n_circ_range[0]..=self.n_circ_range[1]));
        let drawn_interact = match density {
            Some(d) => {
                let c = d.n_interact_choices();
                c[rng.gen_range(0..c.len())]
            }
            None => rng.gen_range(self.n_interact_range[0]..=self.n_interact_range[1]),
        };
        let n_interact = self.force_n_interact.unwrap_or(drawn_interact);
        let normal = |rng: &mut ChaCha20Rng| -> f64 { rng.sample(StandardNormal) };
        let bg_speed = |rng: &mut ChaCha20Rng| self.bg_speed_mean + self.bg_speed_std * normal(rng);
        let delta = |rng: &mut ChaCha20Rng| {
            rng.gen_range(self.idm_delta_range[0]..=self.idm_delta_range[1])
        };
        let pick = |rng: &mut ChaCha20Rng, xs: &[String]| xs[rng.gen_range(0..xs.len())].clone();

        // circulating: west approach, entering the ring; every ring road of the route gets
        // the drawn ring lane id
        let circ_lane = self.lane(net, &self.circ_lane, "circ_lane")?;
        let ring_roads: Vec<u8> = self
            .ring_nodes
            .iter()
            .zip(self.ring_nodes.iter().cycle().skip(1))
            .filter_map(|(a, b)| net.road_by_names(a, b))
            .collect();
        let mut circ_ring_lanes = Vec::new();
        for k in 0..n_circ {
            let long = self.circ_longitudinals[k % self.circ_longitudinals.len()]
                + self.bg_longitudinal_std * normal(&mut rng);
            let speed = bg_speed(&mut rng);
            let dest = pick(&mut rng, &self.circ_destinations);
            let ring_lane: u8 = rng.gen_range(0..2);
            let d = delta(&mut rng);
            let mut v = idm_on_lane(net, Role::Circulating, circ_lane, long, speed, d);
            v.route = net
                .plan_route(v.lane_index, net.node(&dest).expect("validated"))
                .into_iter()
                .map(|r| {
                    if ring_roads.contains(&r.road) {
                        RouteLane {
                            road: r.road,
                            id: Some(ring_lane.min(net.n_lanes(r.road) - 1)),
                        }
                    } else {
                        r
                    }
                })
                .collect();
            vehicles.push(v);
            circ_ring_lanes.push(ring_lane);
        }

        // interacting: on the ring upstream of the entry, at least spawn_min_distance from
        // every vehicle already placed
        let mut spawned = 0;
        for _ in 0..n_interact {
            let mut placed = None;
            for _ in 0..self.spawn_max_tries {
                // drawn as a u8, as when the lane was U{0, 1}: the same stream for two lanes
                let k: u8 = rng.gen_range(0..self.interact_lanes.len() as u8);
                let ring_lane = self.interact_lanes[k as usize];
                let d =
                    rng.gen_range(self.interact_upstream_range[0]..self.interact_upstream_range[1]);
                let (li, long) = self.ring_upstream(net, d, ring_lane);
                let long = long + self.bg_longitudinal_std * normal(&mut rng);
                let p = net.lane(li).position(long, 0.0);
                if vehicles
                    .iter()
                    .all(|v| norm(sub(p, v.position)) >= self.spawn_min_distance)
                {
                    placed = Some((li, long));
                    break;
                }
            }
            let Some((li, long)) = placed else { continue };
            let speed = bg_speed(&mut rng);
            let dest = pick(&mut rng, &self.interact_destinations);
            let d = delta(&mut rng);
            let mut v = idm_on_lane(net, Role::Interacting, li, long, speed, d);
            v.route = net.plan_route(v.lane_index, net.node(&dest).expect("validated"));
            vehicles.push(v);
            spawned += 1;
        }

        // exiting: east approach, to the east exit
        let exit_lane = self.lane(net, &self.exit_lane, "exit_lane")?;
        let exit_dest = self.node(net, &self.exit_destination, "exit_destination")?;
        for &long0 in &self.exit_longitudinals {
            let long = long0 + self.bg_longitudinal_std * normal(&mut rng);
            let speed = bg_speed(&mut rng);
            let d = delta(&mut rng);
            let mut v = idm_on_lane(net, Role::Exiting, exit_lane, long, speed, d);
            v.route = net.plan_route(v.lane_index, exit_dest);
            vehicles.push(v);
        }

        let info = ScenarioInfo {
            n_circ,
            n_interact,
            n_interact_spawned: spawned,
            circ_ring_lanes,
            n_vehicles: vehicles.len(),
        };
        let world =
            World::new(Arc::clone(net), self.env.clone(), vehicles).map_err(|m| bad("env", m))?;
        Ok(Scenario { seed, world, info })
    }
}

fn both_ring_lanes() -> Vec<u8> {
    vec![0, 1]
}

fn is_both_ring_lanes(lanes: &[u8]) -> bool {
    lanes == [0, 1]
}

fn new_vehicle(
    net: &RoadNetwork,
    role: Role,
    position: [f64; 2],
    heading: f64,
    speed: f64,
    driver: Driver,
) -> Vehicle {
    let lane_index = net.closest_lane_index(position, heading);
    Vehicle {
        role,
        position,
        heading,
        speed,
        control: Control::default(),
        crashed: false,
        impact: None,
        lane_index,
        target_lane_index: lane_index,
        target_speed: speed,
        route: vec![RouteLane {
            road: lane_index.road,
            id: Some(lane_index.id),
        }],
        driver,
        point: net.point(position),
    }
}

/// An IDM vehicle at `longitudinal` on a lane (highway-env's `make_on_lane`), with the
/// lane-change timer highway-env derives from its position.
fn idm_on_lane(
    net: &RoadNetwork,
    role: Role,
    li: LaneIndex,
    longitudinal: f64,
    speed: f64,
    delta: f64,
) -> Vehicle {
    let lane = net.lane(li);
    let position = lane.position(longitudinal, 0.0);
    let heading = lane.heading_at(longitudinal);
    let params = IdmParams {
        delta,
        ..IdmParams::default()
    };
    let timer = floored_mod(
        (position[0] + position[1]) * std::f64::consts::PI,
        params.lane_change_delay,
    );
    new_vehicle(
        net,
        role,
        position,
        heading,
        speed,
        Driver::Idm {
            params,
            timer,
            enable_lane_change: true,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(cfg: &ScenarioConfig) -> String {
        let net = RoadNetwork::roundabout();
        cfg.validate(&net).unwrap_err().to_string()
    }

    /// Found by the fuzzer (`fuzz/`, target `scenario_toml`): a ring of consecutive roads
    /// that does not close passed validation and panicked when the interacting vehicles
    /// were placed upstream of the entry, round the ring.
    #[test]
    fn a_ring_that_does_not_close_is_refused() {
        let net = Arc::new(RoadNetwork::roundabout());
        let cfg = ScenarioConfig {
            ring_nodes: ["se", "ex", "ee", "nx", "ne"].map(String::from).to_vec(),
            force_n_interact: Some(4),
            ..ScenarioConfig::tight()
        };
        let e = field_of(&cfg);
        assert!(e.contains("ring_nodes") && e.contains("must close"), "{e}");
        assert!(cfg.sample(&net, 7, None).is_err());
    }

    /// Counts that would stack vehicles or make a reset take unbounded time are refused,
    /// naming the field.
    #[test]
    fn vehicle_counts_are_bounded() {
        let net = RoadNetwork::roundabout();
        assert!(ScenarioConfig::tight().validate(&net).is_ok());
        let e = field_of(&ScenarioConfig {
            force_n_circ: Some(100_000),
            ..ScenarioConfig::tight()
        });
        assert!(e.contains("force_n_circ") && e.contains("at most 2"), "{e}");
        let e = field_of(&ScenarioConfig {
            n_circ_range: [0, 3],
            ..ScenarioConfig::tight()
        });
        assert!(e.contains("n_circ_range"), "{e}");
        let e = field_of(&ScenarioConfig {
            force_n_interact: Some(MAX_INTERACT + 1),
            ..ScenarioConfig::tight()
        });
        assert!(e.contains("force_n_interact"), "{e}");
        let e = field_of(&ScenarioConfig {
            spawn_max_tries: usize::MAX,
            ..ScenarioConfig::tight()
        });
        assert!(e.contains("spawn_max_tries"), "{e}");
        // more slots, more circulating vehicles
        let ok = ScenarioConfig {
            circ_longitudinals: vec![115.0, 90.0, 65.0],
            n_circ_range: [0, 3],
            ..ScenarioConfig::tight()
        };
        assert!(ok.validate(&net).is_ok());
    }

    /// A table is read over the scenario it names, `[env]` key by key; without a name it
    /// must give every key, and a legacy full table (no `interact_lanes`) is `tight`.
    #[test]
    fn tables_are_read_over_the_scenario_they_name() {
        let read = |v: serde_json::Value| ScenarioConfig::from_table(v, None);
        let c = read(serde_json::json!({"name": "tight", "env": {"duration": 5.0}})).unwrap();
        let mut want = ScenarioConfig::tight();
        want.env.duration = 5.0;
        assert_eq!(c, want);
        let c = read(serde_json::json!({"name": "calibrated", "interact_lanes": [1]})).unwrap();
        assert_eq!(c.interact_lanes, vec![1]);
        assert_eq!(c.env, ScenarioConfig::calibrated().env);
        assert_eq!(
            read(serde_json::json!({"name": "tight"})).unwrap().name(),
            Some(ScenarioName::Tight)
        );
        // a legacy file: every key but interact_lanes, no name
        let legacy = serde_json::to_value(ScenarioConfig::tight()).unwrap();
        assert!(legacy.get("interact_lanes").is_none());
        assert_eq!(read(legacy).unwrap(), ScenarioConfig::tight());
        let e = read(serde_json::json!({"ego_speed": 3.0}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing field") && e.contains("name = "), "{e}");
        let e = read(serde_json::json!({"name": "loose"}))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`name`") && e.contains("calibrated or tight"),
            "{e}"
        );
        let e = read(serde_json::json!({"name": "tight", "env": {"duration": "long"}}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`env.duration`"), "{e}");
        let e = read(serde_json::json!({"name": "tight", "ego_speeed": 3.0}))
            .unwrap_err()
            .to_string();
        assert!(e.contains("ego_speeed"), "{e}");
        let e = ScenarioConfig::from_table(
            serde_json::json!({"name": "tight"}),
            Some(ScenarioName::Calibrated),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("`name`"), "{e}");
    }

    /// `tight` serialises as the scenario did before `interact_lanes` existed (so every
    /// stage hash made from it stands), and a named scenario prints its name first.
    #[test]
    fn tight_serialises_as_before_and_named_scenarios_say_their_name() {
        let t = serde_json::to_value(ScenarioConfig::tight()).unwrap();
        assert!(t.get("interact_lanes").is_none() && t.get("name").is_none());
        let named = serde_json::to_value(Named(&ScenarioConfig::calibrated())).unwrap();
        assert_eq!(named["name"], "calibrated");
        let back = ScenarioConfig::from_table(named, None).unwrap();
        assert_eq!(back, ScenarioConfig::calibrated());
        let mut custom = ScenarioConfig::tight();
        custom.ego_speed = 9.0;
        assert_eq!(custom.name(), None);
        assert!(serde_json::to_value(Named(&custom))
            .unwrap()
            .get("name")
            .is_none());
        assert_ne!(ScenarioConfig::calibrated(), ScenarioConfig::tight());
    }

    /// Two lanes draw the same stream as the lane draw before `interact_lanes` existed;
    /// one lane puts every interacting vehicle on it.
    #[test]
    fn interacting_lanes_are_drawn_from_the_configured_ones() {
        let net = Arc::new(RoadNetwork::roundabout());
        for lanes in [vec![0u8], vec![1]] {
            let cfg = ScenarioConfig {
                interact_lanes: lanes.clone(),
                force_n_interact: Some(4),
                ..ScenarioConfig::tight()
            };
            for seed in 0..20 {
                let w = cfg.sample(&net, seed, None).unwrap().world;
                for v in w.vehicles.iter().filter(|v| v.role == Role::Interacting) {
                    assert_eq!(v.lane_index.id, lanes[0], "seed {seed}");
                }
            }
        }
        let e = field_of(&ScenarioConfig {
            interact_lanes: vec![1, 1],
            ..ScenarioConfig::tight()
        });
        assert!(e.contains("interact_lanes"), "{e}");
        let e = field_of(&ScenarioConfig {
            interact_lanes: vec![],
            ..ScenarioConfig::tight()
        });
        assert!(e.contains("interact_lanes"), "{e}");
    }

    /// A world state carries its environment settings: both scenarios' (the calibrated
    /// speed term and exit point included) come back as they went out.
    #[test]
    fn states_carry_each_scenarios_environment() {
        use crate::state::{env_config_from_highway_env, env_config_to_highway_env};
        for n in ScenarioName::ALL {
            let env = n.config().env;
            let back = env_config_from_highway_env(&serde_json::Value::Object(
                env_config_to_highway_env(&env),
            ))
            .unwrap();
            assert_eq!(back, env, "{n}");
        }
        // tight's dictionary is the one every recorded state has: no new keys
        let t = env_config_to_highway_env(&ScenarioConfig::tight().env);
        assert!(!t.contains_key("arrival_roads") && !t.contains_key("speed_reward"));
    }

    /// Every float is bounded by what is physically meaningful, not only "finite": each
    /// impossible number is refused naming its field (found by the hardening probe: some
    /// of these panicked while stepping, others ran and printed NaN).
    #[test]
    fn impossible_numbers_are_refused_naming_the_field() {
        let t = ScenarioConfig::tight;
        let mut cases: Vec<(&str, ScenarioConfig)> = vec![
            (
                "bg_longitudinal_std",
                ScenarioConfig {
                    bg_longitudinal_std: 1e308,
                    ..t()
                },
            ),
            (
                "ego_speed",
                ScenarioConfig {
                    ego_speed: f64::INFINITY,
                    ..t()
                },
            ),
            (
                "ego_speed",
                ScenarioConfig {
                    ego_speed: -1.0,
                    ..t()
                },
            ),
            (
                "bg_speed_mean",
                ScenarioConfig {
                    bg_speed_mean: 1e300,
                    ..t()
                },
            ),
            (
                "bg_speed_std",
                ScenarioConfig {
                    bg_speed_std: f64::NAN,
                    ..t()
                },
            ),
            (
                "ego_longitudinal",
                ScenarioConfig {
                    ego_longitudinal: -1e308,
                    ..t()
                },
            ),
            (
                "circ_longitudinals",
                ScenarioConfig {
                    circ_longitudinals: vec![1e9, 90.0],
                    ..t()
                },
            ),
            (
                "exit_longitudinals",
                ScenarioConfig {
                    exit_longitudinals: vec![f64::NAN],
                    ..t()
                },
            ),
            (
                "spawn_min_distance",
                ScenarioConfig {
                    spawn_min_distance: 1e6,
                    ..t()
                },
            ),
            (
                "spawn_min_distance",
                ScenarioConfig {
                    spawn_min_distance: 30.0,
                    ..t()
                },
            ),
            (
                "idm_delta_range",
                ScenarioConfig {
                    idm_delta_range: [0.0, 4.0],
                    ..t()
                },
            ),
            (
                "interact_upstream_range",
                ScenarioConfig {
                    interact_upstream_range: [8.0, 1e9],
                    ..t()
                },
            ),
            (
                "ego_target_speeds",
                ScenarioConfig {
                    ego_target_speeds: vec![0.0, 8.0, 1e300],
                    ..t()
                },
            ),
        ];
        let mut env = t();
        env.env.reward_speed_range = [f64::NAN, 16.0];
        cases.push(("reward_speed_range", env));
        let mut env = t();
        env.env.collision_reward = -1e308;
        cases.push(("collision_reward", env));
        for (field, cfg) in cases {
            let e = field_of(&cfg);
            assert!(e.contains(field), "{field}: {e}");
        }
        for n in ScenarioName::ALL {
            assert!(
                n.config().validate(&RoadNetwork::roundabout()).is_ok(),
                "{n}"
            );
        }
    }
}
