//! Replay of traces recorded from highway-env (`golden/SCHEMA.md`) and their comparison
//! with this simulator: every vehicle after every decision step and every frame, the
//! step's reward, flags and info, and the stored occupancy grids.

use crate::npy;
use crate::observation::{GridConfig, OccupancyGrid};
use crate::road::RoadNetwork;
use crate::state::{
    lane_from_json, lane_to_json, vehicle_to_json, LaneJson, StateError, StateJson, VehicleJson,
};
use crate::vehicle::MetaAction;
use crate::world::{RewardTerms, World};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A vehicle's state after one frame, as simulated here.
type FrameState = (f64, f64, f64, f64, bool, LaneJson);

/// One frame row: `[x, y, heading, speed, crashed, lane_from, lane_to, lane_id]`.
#[derive(Clone, Debug, Deserialize)]
pub struct FrameRow(
    pub f64,
    pub f64,
    pub f64,
    pub f64,
    pub u8,
    pub String,
    pub String,
    pub i64,
);

#[derive(Clone, Debug, Deserialize)]
pub struct StepInfoJson {
    pub crashed: bool,
    pub arrived: bool,
    pub on_exit_lane: bool,
    pub speed: f64,
    pub lane_index: LaneJson,
    #[serde(default)]
    pub rewards: Option<RewardTerms>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct StepJson {
    pub step: usize,
    pub action: usize,
    pub reward: f64,
    pub raw_reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    pub info: StepInfoJson,
    pub time: f64,
    pub sim_steps: u64,
    pub vehicles: Vec<VehicleJson>,
    #[serde(default)]
    pub frames: Vec<Vec<FrameRow>>,
}

/// A recorded trace.
#[derive(Clone, Debug, Deserialize)]
pub struct TraceJson {
    pub schema_version: u32,
    pub name: String,
    #[serde(default)]
    pub seed: Option<u64>,
    #[serde(default)]
    pub policy: Option<String>,
    pub applied_actions: Vec<usize>,
    pub n_steps: usize,
    pub terminated: bool,
    pub truncated: bool,
    pub initial_state: StateJson,
    #[serde(default)]
    pub grid_file: Option<String>,
    #[serde(default)]
    pub grid_steps: Vec<usize>,
    pub steps: Vec<StepJson>,
}

/// Why a trace could not be checked (as opposed to a mismatch, which is a result). The
/// cause is part of the message, not a `source`, so an error chain prints it once.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    #[error("{path}: {error}")]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{path}: not a trace in schema 1: {error}")]
    Json {
        path: PathBuf,
        error: serde_json::Error,
    },
    #[error("{path}: initial_state.{error}")]
    State { path: PathBuf, error: StateError },
    #[error("{path}: {error}")]
    Npy { path: PathBuf, error: npy::NpyError },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// Tolerances of the comparison (the issue's: 1e-6 on continuous values and grid cells).
#[derive(Clone, Copy, Debug)]
pub struct Tolerance {
    pub position: f64,
    pub heading: f64,
    pub speed: f64,
    pub grid: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            position: 1e-6,
            heading: 1e-6,
            speed: 1e-6,
            grid: 1e-6,
        }
    }
}

/// Outcome of comparing one trace.
#[derive(Clone, Debug, Default)]
pub struct TraceReport {
    pub name: String,
    pub steps: usize,
    pub frames: usize,
    pub grids: usize,
    pub vehicles: usize,
    pub max_position_dev: f64,
    pub max_heading_dev: f64,
    pub max_speed_dev: f64,
    pub max_grid_dev: f64,
    /// Grid cells that differ only because a point lies on a cell edge (within 1e-9 m),
    /// where one unit in the last place decides the side; not counted as mismatches.
    pub grid_edge_ties: usize,
    /// Every mismatch found, in order, in words (the first is the one to read).
    pub mismatches: Vec<String>,
}

impl TraceReport {
    pub fn ok(&self) -> bool {
        self.mismatches.is_empty()
    }
}

struct Checker<'a> {
    tol: Tolerance,
    report: &'a mut TraceReport,
}

const MAX_MISMATCHES: usize = 50;

impl Checker<'_> {
    fn fail(&mut self, msg: String) {
        if self.report.mismatches.len() < MAX_MISMATCHES {
            self.report.mismatches.push(msg);
        }
    }

    fn position(&mut self, at: &str, ours: [f64; 2], theirs: [f64; 2]) {
        let d = (ours[0] - theirs[0]).abs().max((ours[1] - theirs[1]).abs());
        self.report.max_position_dev = self.report.max_position_dev.max(d);
        if !(d <= self.tol.position) {
            self.fail(format!(
                "{at}: position differs by {d:.3e} m (uwdt {ours:?}, highway-env {theirs:?})"
            ));
        }
    }

    fn heading(&mut self, at: &str, ours: f64, theirs: f64) {
        let d = (ours - theirs).abs();
        self.report.max_heading_dev = self.report.max_heading_dev.max(d);
        if !(d <= self.tol.heading) {
            self.fail(format!(
                "{at}: heading differs by {d:.3e} rad (uwdt {ours}, highway-env {theirs})"
            ));
        }
    }

    fn speed(&mut self, at: &str, what: &str, ours: f64, theirs: f64) {
        let d = (ours - theirs).abs();
        self.report.max_speed_dev = self.report.max_speed_dev.max(d);
        if !(d <= self.tol.speed) {
            self.fail(format!(
                "{at}: {what} differs by {d:.3e} m/s (uwdt {ours}, highway-env {theirs})"
            ));
        }
    }

    fn close(&mut self, at: &str, what: &str, ours: f64, theirs: f64, tol: f64) {
        let d = (ours - theirs).abs();
        if !(d <= tol * theirs.abs().max(1.0)) {
            self.fail(format!(
                "{at}: {what} differs by {d:.3e} (uwdt {ours}, highway-env {theirs})"
            ));
        }
    }

    fn same<T: PartialEq + std::fmt::Debug>(&mut self, at: &str, what: &str, ours: T, theirs: T) {
        if ours != theirs {
            self.fail(format!(
                "{at}: {what} is {ours:?} in uwdt but {theirs:?} in highway-env"
            ));
        }
    }
}

/// Loads a trace file.
pub fn load_trace(path: &Path) -> Result<TraceJson, TraceError> {
    let text = uwdt_store::read_to_string(path).map_err(|error| TraceError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    parse_trace(&text, path)
}

/// Parses and checks a trace's text (`path` names it in errors).
pub fn parse_trace(text: &str, path: &Path) -> Result<TraceJson, TraceError> {
    let t: TraceJson = serde_json::from_str(text).map_err(|error| TraceError::Json {
        path: path.to_path_buf(),
        error,
    })?;
    let invalid = |message: String| TraceError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    if t.schema_version != 1 {
        return Err(invalid(format!(
            "schema_version {} is not supported (expected 1)",
            t.schema_version
        )));
    }
    if t.steps.len() != t.applied_actions.len() || t.steps.len() != t.n_steps {
        return Err(invalid(format!(
            "inconsistent lengths: n_steps = {}, {} applied_actions, {} steps",
            t.n_steps,
            t.applied_actions.len(),
            t.steps.len()
        )));
    }
    for (k, s) in t.steps.iter().enumerate() {
        if s.action != t.applied_actions[k] {
            return Err(invalid(format!(
                "steps[{k}].action = {} but applied_actions[{k}] = {}",
                s.action, t.applied_actions[k]
            )));
        }
        if MetaAction::from_id(s.action).is_none() {
            return Err(invalid(format!(
                "steps[{k}].action = {} is not an action id 0..=4",
                s.action
            )));
        }
        if s.vehicles.len() != t.initial_state.vehicles.len() {
            return Err(invalid(format!(
                "steps[{k}] has {} vehicles, the initial state {}",
                s.vehicles.len(),
                t.initial_state.vehicles.len()
            )));
        }
    }
    Ok(t)
}

/// The world of a trace's initial state.
pub fn initial_world(
    t: &TraceJson,
    path: &Path,
    net: &Arc<RoadNetwork>,
) -> Result<World, TraceError> {
    t.initial_state
        .to_world(Arc::clone(net))
        .map_err(|error| TraceError::State {
            path: path.to_path_buf(),
            error,
        })
}

/// Grids with every ego-relative position moved by ±1e-9 m along each axis before binning.
fn edge_variants(grid: &OccupancyGrid, world: &World) -> Vec<Vec<f32>> {
    const EPS: f64 = 1e-9;
    [[EPS, 0.0], [-EPS, 0.0], [0.0, EPS], [0.0, -EPS]]
        .iter()
        .map(|&d| {
            let mut out = vec![0.0; grid.len()];
            grid.observe_shifted(world, &mut out, d);
            out
        })
        .collect()
}

/// Replays a trace file and compares everything it recorded. A mismatch is reported in
/// the result; an unreadable or malformed trace is an error.
pub fn check_trace(
    path: &Path,
    net: &Arc<RoadNetwork>,
    tol: Tolerance,
) -> Result<TraceReport, TraceError> {
    let t = load_trace(path)?;
    let mut world = initial_world(&t, path, net)?;
    let grids = match &t.grid_file {
        Some(g) if !t.grid_steps.is_empty() => {
            let gpath = path.with_file_name(g);
            let a = npy::read(&gpath).map_err(|error| TraceError::Npy {
                path: gpath.clone(),
                error,
            })?;
            let grid = OccupancyGrid::new(GridConfig::default());
            let expect: Vec<usize> = [t.grid_steps.len()]
                .into_iter()
                .chain(grid.shape())
                .collect();
            if a.shape != expect {
                return Err(TraceError::Invalid {
                    path: gpath,
                    message: format!(
                        "grid array has shape {:?}, expected {:?} for grid_steps {:?}",
                        a.shape, expect, t.grid_steps
                    ),
                });
            }
            Some((grid, a))
        }
        _ => None,
    };
    let mut report = TraceReport {
        name: t.name.clone(),
        vehicles: world.vehicles.len(),
        ..Default::default()
    };
    let mut ck = Checker {
        tol,
        report: &mut report,
    };
    let check_grid = |ck: &mut Checker, world: &World, step: usize| {
        if let Some((grid, a)) = &grids {
            if let Some(k) = t.grid_steps.iter().position(|&s| s == step) {
                let ours = grid.observe(world);
                let n = grid.len();
                let theirs = &a.data[k * n..(k + 1) * n];
                let [_, nx, ny] = grid.shape();
                // Cell assignment is a floor of a position: a difference of one unit in the
                // last place of a coordinate can move a point lying on a cell edge. Such
                // ties are recognised by re-binning every point moved by ±1e-9 m.
                let mut variants: Option<Vec<Vec<f32>>> = None;
                let mut road_ties: Option<(Vec<bool>, Vec<bool>)> = None;
                let plane = nx * ny;
                let mut first: Option<String> = None;
                for (idx, (o, e)) in ours.iter().zip(theirs).enumerate() {
                    let mut d = (o - e).abs() as f64;
                    if !(d <= ck.tol.grid) {
                        let tie = if idx >= 3 * plane {
                            // on_road: each waypoint independently on either side of an edge
                            let (certain, possible) =
                                road_ties.get_or_insert_with(|| grid.road_layer_ties(world, 1e-9));
                            let k = idx - 3 * plane;
                            if *e == 1.0 {
                                possible[k]
                            } else {
                                *e == 0.0 && !certain[k]
                            }
                        } else {
                            let vs = variants.get_or_insert_with(|| edge_variants(grid, world));
                            vs.iter()
                                .any(|v| ((v[idx] - e).abs() as f64) <= ck.tol.grid)
                        };
                        if tie {
                            ck.report.grid_edge_ties += 1;
                            d = 0.0;
                        }
                    }
                    ck.report.max_grid_dev = ck.report.max_grid_dev.max(d);
                    if !(d <= ck.tol.grid) && first.is_none() {
                        let (f, rem) = (idx / (nx * ny), idx % (nx * ny));
                        first = Some(format!(
                            "grid after step {step}: feature {} cell ({}, {}) is {o} in uwdt but {e} in highway-env",
                            ["presence", "vx", "vy", "on_road"][f],
                            rem / ny,
                            rem % ny
                        ));
                    }
                }
                if let Some(m) = first {
                    ck.fail(m);
                }
                ck.report.grids += 1;
            }
        }
    };
    check_grid(&mut ck, &world, 0);
    let roles: Vec<String> = world
        .vehicles
        .iter()
        .map(|v| v.role.name().to_string())
        .collect();
    for (k, s) in t.steps.iter().enumerate() {
        let action = MetaAction::from_id(s.action).expect("validated");
        let mut frames: Vec<Vec<FrameState>> = Vec::new();
        let r = world.step_observed(action, |w| {
            frames.push(
                w.vehicles
                    .iter()
                    .map(|v| {
                        (
                            v.position[0],
                            v.position[1],
                            v.heading,
                            v.speed,
                            v.crashed,
                            lane_to_json(&w.net, v.lane_index),
                        )
                    })
                    .collect(),
            );
        });
        let at = format!("step {} ({})", s.step, action.name());
        for (f, (ours, theirs)) in frames.iter().zip(&s.frames).enumerate() {
            for (i, (o, e)) in ours.iter().zip(theirs).enumerate() {
                let at = format!("{at}, frame {}, vehicle {i} ({})", f + 1, roles[i]);
                ck.position(&at, [o.0, o.1], [e.0, e.1]);
                ck.heading(&at, o.2, e.2);
                ck.speed(&at, "speed", o.3, e.3);
                ck.same(&at, "crashed", o.4, e.4 != 0);
                ck.same(&at, "lane", &o.5, &(e.5.clone(), e.6.clone(), Some(e.7)));
            }
            ck.report.frames += 1;
        }
        if !s.frames.is_empty() && s.frames.len() != frames.len() {
            ck.fail(format!(
                "{at}: {} frames simulated, {} recorded",
                frames.len(),
                s.frames.len()
            ));
        }
        ck.same(&at, "reward", r.reward, s.reward);
        ck.same(&at, "raw reward", r.raw_reward, s.raw_reward);
        ck.same(&at, "terminated", r.terminated, s.terminated);
        ck.same(&at, "truncated", r.truncated, s.truncated);
        ck.same(&at, "info.crashed", r.info.crashed, s.info.crashed);
        ck.same(&at, "info.arrived", r.info.arrived, s.info.arrived);
        ck.same(
            &at,
            "info.on_exit_lane",
            r.info.on_exit_lane,
            s.info.on_exit_lane,
        );
        ck.speed(&at, "info.speed", r.info.speed, s.info.speed);
        ck.same(
            &at,
            "info.lane_index",
            lane_to_json(&world.net, r.info.lane_index),
            s.info.lane_index.clone(),
        );
        if let Some(terms) = &s.info.rewards {
            ck.same(&at, "info.rewards", &r.info.rewards, terms);
        }
        ck.same(&at, "time", world.time, s.time);
        ck.same(&at, "sim_steps", world.steps, s.sim_steps);
        for (i, e) in s.vehicles.iter().enumerate() {
            let o = vehicle_to_json(&world.net, i, &world.vehicles[i], false);
            let at = format!("{at}, vehicle {i} ({})", roles[i]);
            ck.position(&at, o.position, e.position);
            ck.heading(&at, o.heading, e.heading);
            ck.speed(&at, "speed", o.speed, e.speed);
            ck.speed(&at, "target_speed", o.target_speed, e.target_speed);
            ck.same(&at, "crashed", o.crashed, e.crashed);
            ck.same(&at, "lane_index", &o.lane_index, &e.lane_index);
            ck.same(
                &at,
                "target_lane_index",
                &o.target_lane_index,
                &e.target_lane_index,
            );
            ck.same(&at, "route", &o.route, &e.route);
            ck.same(&at, "speed_index", o.speed_index, e.speed_index);
            if let (Some(a), Some(b)) = (o.timer, e.timer) {
                ck.close(&at, "timer", a, b, 1e-9);
            }
            // The steering law divides by the speed: below 1 m/s it amplifies last-place
            // differences without moving the vehicle, so it is compared only above that.
            if e.speed.abs() >= 1.0 {
                ck.close(&at, "steering", o.action.steering, e.action.steering, 1e-6);
            }
            ck.close(
                &at,
                "acceleration",
                o.action.acceleration,
                e.action.acceleration,
                1e-6,
            );
            // lane_index must be a real lane of the network (guards the JSON side)
            if lane_from_json(&world.net, &e.lane_index, "lane_index").is_err() {
                ck.fail(format!(
                    "{at}: recorded lane_index {:?} is not a lane of the network",
                    e.lane_index
                ));
            }
        }
        ck.report.steps += 1;
        check_grid(&mut ck, &world, s.step);
        let done = r.terminated || r.truncated;
        if done && k + 1 < t.steps.len() {
            ck.fail(format!(
                "{at}: the episode ended in uwdt but highway-env went on for {} more steps",
                t.steps.len() - k - 1
            ));
            break;
        }
        if !done && k + 1 == t.steps.len() && (t.terminated || t.truncated) {
            ck.fail(format!(
                "{at}: highway-env ended the episode here but uwdt did not"
            ));
        }
    }
    Ok(report)
}
