//! Observations of the world from the ego: highway-env's `OccupancyGrid` (the paper's
//! 4 × 50 × 41 state) and, as an option, its `Kinematics` table. Computed only on request,
//! so planners can step worlds without paying for them.

use crate::math::{norm, sub};
use crate::road::{Geometry, RoadNetwork};
use crate::world::World;
use serde::{Deserialize, Serialize};

/// What the grid needs of a vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub position: [f64; 2],
    pub heading: f64,
    pub speed: f64,
}

impl Pose {
    pub fn of(v: &crate::vehicle::Vehicle) -> Self {
        Self {
            position: v.position,
            heading: v.heading,
            speed: v.speed,
        }
    }

    /// `speed * (cos h, sin h)`, as [`crate::vehicle::Vehicle::velocity`].
    pub fn velocity(&self) -> [f64; 2] {
        [
            self.speed * self.heading.cos(),
            self.speed * self.heading.sin(),
        ]
    }
}

/// Which observation to compute.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObservationKind {
    /// The paper's occupancy grid.
    #[default]
    Grid,
    /// highway-env's `Kinematics` (stock roundabout-v0 observation).
    Kinematics,
    /// Nothing.
    None,
}

impl ObservationKind {
    /// The shape of this kind's observation (highway-env's): `[4, 50, 41]` for the paper's
    /// grid, `[5, 5]` for Kinematics, `[0]` for none.
    pub fn shape(self) -> Vec<usize> {
        match self {
            ObservationKind::Grid => OccupancyGrid::new(GridConfig::default()).shape().to_vec(),
            ObservationKind::Kinematics => vec![KinematicsConfig::default().vehicles_count, 5],
            ObservationKind::None => vec![0],
        }
    }
}

/// An observation tensor, row-major with its shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl Observation {
    /// Computes the observation of a world.
    pub fn of(kind: ObservationKind, world: &World) -> Self {
        match kind {
            ObservationKind::Grid => {
                let g = OccupancyGrid::new(GridConfig::default());
                Self {
                    shape: g.shape().to_vec(),
                    data: g.observe(world),
                }
            }
            ObservationKind::Kinematics => {
                let k = KinematicsConfig::default();
                Self {
                    shape: vec![k.vehicles_count, 5],
                    data: k.observe(world),
                }
            }
            ObservationKind::None => Self {
                shape: vec![0],
                data: Vec::new(),
            },
        }
    }
}

/// Occupancy-grid settings. Defaults are the paper's (`OBSERVATIONS["grid"]` in
/// `tools/reference/scenario.py`): features `[presence, vx, vy, on_road]`, x in [-50, 50),
/// y in [-41, 41), 2 m cells, velocities mapped from [-80, 80] m/s to [-1, 1], clipped,
/// world-axis aligned, relative to the ego.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GridConfig {
    /// `[[x_min, x_max], [y_min, y_max]]` relative to the ego [m].
    pub grid_size: [[f64; 2]; 2],
    /// Cell size `[dx, dy]` [m].
    pub grid_step: [f64; 2],
    /// Range mapped to [-1, 1] for vx and vy [m/s].
    pub velocity_range: [f64; 2],
    /// Clip every value to [-1, 1].
    pub clip: bool,
    /// Lanes are painted ± this distance around the ego's projection [m].
    pub lane_perception_distance: f64,
}

impl Default for GridConfig {
    fn default() -> Self {
        Self {
            grid_size: [[-50.0, 50.0], [-41.0, 41.0]],
            grid_step: [2.0, 2.0],
            velocity_range: [-80.0, 80.0],
            clip: true,
            lane_perception_distance: 100.0,
        }
    }
}

/// The occupancy-grid observer: tensor `(4, nx, ny)`, axis 1 = world x, axis 2 = world y.
#[derive(Clone, Debug)]
pub struct OccupancyGrid {
    pub config: GridConfig,
    nx: usize,
    ny: usize,
}

/// Number of feature layers: presence, vx, vy, on_road.
pub const GRID_FEATURES: usize = 4;

impl OccupancyGrid {
    pub fn new(config: GridConfig) -> Self {
        let nx = ((config.grid_size[0][1] - config.grid_size[0][0]) / config.grid_step[0]).floor()
            as usize;
        let ny = ((config.grid_size[1][1] - config.grid_size[1][0]) / config.grid_step[1]).floor()
            as usize;
        Self { config, nx, ny }
    }

    /// `[4, nx, ny]`.
    pub fn shape(&self) -> [usize; 3] {
        [GRID_FEATURES, self.nx, self.ny]
    }

    /// Number of values in one observation.
    pub fn len(&self) -> usize {
        GRID_FEATURES * self.nx * self.ny
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    #[inline]
    fn cell(&self, rel: [f64; 2]) -> Option<usize> {
        let c = &self.config;
        let i = ((rel[0] - c.grid_size[0][0]) / c.grid_step[0]).floor();
        let j = ((rel[1] - c.grid_size[1][0]) / c.grid_step[1]).floor();
        if i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny {
            Some(i as usize * self.ny + j as usize)
        } else {
            None
        }
    }

    #[inline]
    fn lmap_velocity(&self, v: f64) -> f64 {
        let [lo, hi] = self.config.velocity_range;
        -1.0 + (v - lo) * (1.0 - -1.0) / (hi - lo)
    }

    /// Computes the grid of a world.
    pub fn observe(&self, world: &World) -> Vec<f32> {
        let mut out = vec![0.0f32; self.len()];
        self.observe_into(world, &mut out);
        out
    }

    /// Computes the grid into `out` (length [`Self::len`]).
    pub fn observe_into(&self, world: &World, out: &mut [f32]) {
        self.observe_shifted(world, out, [0.0, 0.0]);
    }

    /// As [`Self::observe_into`], with every ego-relative position moved by `shift` before
    /// it is binned (used to recognise points lying exactly on cell edges).
    pub fn observe_shifted(&self, world: &World, out: &mut [f32], shift: [f64; 2]) {
        self.observe_poses_shifted(&world.net, world.vehicles.iter().map(Pose::of), out, shift);
    }

    /// The grid from vehicle poses alone (the ego first): what a dataset stores to
    /// recompute observations exactly.
    pub fn observe_poses(&self, net: &RoadNetwork, poses: &[Pose], out: &mut [f32]) {
        self.observe_poses_shifted(net, poses.iter().copied(), out, [0.0, 0.0]);
    }

    fn observe_poses_shifted<I>(
        &self,
        net: &RoadNetwork,
        poses: I,
        out: &mut [f32],
        shift: [f64; 2],
    ) where
        I: DoubleEndedIterator<Item = Pose> + Clone,
    {
        assert_eq!(out.len(), self.len(), "occupancy grid buffer length");
        let plane = self.nx * self.ny;
        out.fill(0.0);
        // Painted in reverse list order as highway-env does: the lowest-index vehicle in
        // a cell wins; cells no vehicle touches stay 0 (highway-env's NaN → 0).
        let Some(ego) = poses.clone().next() else {
            return;
        };
        let ev = ego.velocity();
        let value = |x: f64| -> f32 {
            let x = if self.config.clip {
                x.clamp(-1.0, 1.0)
            } else {
                x
            };
            x as f32
        };
        for v in poses.rev() {
            let rel = sub(v.position, ego.position);
            let Some(k) = self.cell([rel[0] + shift[0], rel[1] + shift[1]]) else {
                continue;
            };
            let vel = v.velocity();
            out[k] = value(1.0);
            out[plane + k] = value(self.lmap_velocity(vel[0] - ev[0]));
            out[2 * plane + k] = value(self.lmap_velocity(vel[1] - ev[1]));
        }
        let road = &mut out[3 * plane..];
        self.paint_lanes(net, ego.position, road, shift);
    }

    /// The on_road layer: centre-line waypoints every `min(grid_step)` metres within
    /// ± `lane_perception_distance` of the ego's projection on each lane.
    fn paint_lanes(&self, net: &RoadNetwork, ego: [f64; 2], layer: &mut [f32], shift: [f64; 2]) {
        self.for_each_lane_point(net, ego, |rel| {
            if let Some(k) = self.cell([rel[0] + shift[0], rel[1] + shift[1]]) {
                layer[k] = 1.0;
            }
        });
    }

    /// Calls `f` with the ego-relative position of every waypoint the on_road layer paints.
    fn for_each_lane_point(&self, net: &RoadNetwork, ego: [f64; 2], mut f: impl FnMut([f64; 2])) {
        let c = &self.config;
        let q = net.point(ego);
        let spacing = c.grid_step[0].min(c.grid_step[1]);
        let reach = c.grid_size[0][0]
            .abs()
            .max(c.grid_size[0][1].abs())
            .hypot(c.grid_size[1][0].abs().max(c.grid_size[1][1].abs()));
        for lane in &net.lanes {
            if !lane_may_touch(lane, ego, reach) {
                continue;
            }
            let (origin, _) = lane.local_at(&q);
            // numpy.arange(start, stop, step): n = ceil((stop - start) / step), values
            // start, start + step, then start + i * ((start + step) - start)
            let start = origin - c.lane_perception_distance;
            let stop = origin + c.lane_perception_distance;
            let n = ((stop - start) / spacing).ceil().max(0.0) as usize;
            let delta = (start + spacing) - start;
            if n == 0 {
                continue;
            }
            let w_at = |i: usize| match i {
                0 => start,
                1 => start + spacing,
                _ => start + i as f64 * delta,
            };
            // The clipped waypoints are 0 (if any is <= 0), L (if any is >= L) and those
            // strictly inside; only the inside ones need visiting one by one.
            if w_at(0) <= 0.0 {
                f(sub(lane.position(0.0, 0.0), ego));
            }
            let lo = ((-start / delta).floor() - 1.0).max(0.0) as usize;
            let hi = (((lane.length - start) / delta).ceil() + 2.0).clamp(0.0, n as f64) as usize;
            for i in lo..hi {
                let w = w_at(i);
                if 0.0 < w && w < lane.length {
                    f(sub(lane.position(w, 0.0), ego));
                }
            }
            if w_at(n - 1) >= lane.length {
                f(sub(lane.position(lane.length, 0.0), ego));
            }
        }
    }

    /// For the on_road layer, the cells some waypoint certainly paints and the cells a
    /// waypoint may paint when it lies within `eps` metres of a cell edge (where one unit in
    /// the last place of a coordinate decides the side).
    pub fn road_layer_ties(&self, world: &World, eps: f64) -> (Vec<bool>, Vec<bool>) {
        let plane = self.nx * self.ny;
        let (mut certain, mut possible) = (vec![false; plane], vec![false; plane]);
        let c = &self.config;
        self.for_each_lane_point(&world.net, world.ego().position, |rel| {
            let cands = |x: f64, lo: f64, step: f64| {
                let u = (x - lo) / step;
                let b = u.floor();
                let mut v = vec![b];
                if u - b < eps / step {
                    v.push(b - 1.0);
                }
                if (b + 1.0) - u < eps / step {
                    v.push(b + 1.0);
                }
                v
            };
            let is = cands(rel[0], c.grid_size[0][0], c.grid_step[0]);
            let js = cands(rel[1], c.grid_size[1][0], c.grid_step[1]);
            let inside: Vec<usize> = is
                .iter()
                .flat_map(|&i| js.iter().map(move |&j| (i, j)))
                .filter(|&(i, j)| {
                    i >= 0.0 && j >= 0.0 && (i as usize) < self.nx && (j as usize) < self.ny
                })
                .map(|(i, j)| i as usize * self.ny + j as usize)
                .collect();
            let sure = is.len() == 1 && js.len() == 1;
            for k in inside {
                possible[k] = true;
                certain[k] |= sure;
            }
        });
        (certain, possible)
    }
}

/// Can any point of the lane lie within `reach` of `p`? (Cheap bounding test.)
fn lane_may_touch(lane: &crate::road::Lane, p: [f64; 2], reach: f64) -> bool {
    match &lane.geometry {
        Geometry::Circular { center, radius, .. } => {
            let d = norm(sub(p, *center));
            d - radius <= reach + 1.0
        }
        Geometry::Straight(l) | Geometry::Sine { line: l, .. } => {
            // distance to the segment, padded by the sine amplitude
            let amp = match &lane.geometry {
                Geometry::Sine { amplitude, .. } => amplitude.abs(),
                _ => 0.0,
            };
            let d = sub(p, l.start);
            let s = (d[0] * l.direction[0] + d[1] * l.direction[1]).clamp(0.0, lane.length);
            let q = [
                l.start[0] + s * l.direction[0],
                l.start[1] + s * l.direction[1],
            ];
            norm(sub(p, q)) <= reach + amp + 1.0
        }
    }
}

/// highway-env's `Kinematics` observation with stock roundabout-v0 settings: 5 rows
/// (ego + 4 closest ahead by lane distance) of `[presence, x, y, vx, vy]`, absolute
/// coordinates mapped from x, y ∈ [-100, 100] and vx, vy ∈ [-15, 15] to [-1, 1], clipped.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KinematicsConfig {
    pub vehicles_count: usize,
    pub x_range: [f64; 2],
    pub y_range: [f64; 2],
    pub v_range: [f64; 2],
    pub perception_distance: f64,
}

impl Default for KinematicsConfig {
    fn default() -> Self {
        Self {
            vehicles_count: 5,
            x_range: [-100.0, 100.0],
            y_range: [-100.0, 100.0],
            v_range: [-15.0, 15.0],
            perception_distance: 5.0 * crate::vehicle::MAX_SPEED,
        }
    }
}

impl KinematicsConfig {
    /// Computes the `(vehicles_count, 5)` table, row-major.
    pub fn observe(&self, world: &World) -> Vec<f32> {
        let net = &*world.net;
        let ego = world.ego();
        let lmap = |x: f64, r: [f64; 2]| (-1.0 + (x - r[0]) * 2.0 / (r[1] - r[0])).clamp(-1.0, 1.0);
        let row = |v: &crate::vehicle::Vehicle| {
            let vel = v.velocity();
            [
                1.0,
                lmap(v.position[0], self.x_range),
                lmap(v.position[1], self.y_range),
                lmap(vel[0], self.v_range),
                lmap(vel[1], self.v_range),
            ]
        };
        let mut close: Vec<(f64, &crate::vehicle::Vehicle)> = world.vehicles[1..]
            .iter()
            .filter(|v| norm(sub(v.position, ego.position)) < self.perception_distance)
            .map(|v| (ego.lane_distance_to(net, v), v))
            .filter(|(d, _)| -2.0 * crate::collision::LENGTH < *d)
            .collect();
        close.sort_by(|a, b| a.0.abs().total_cmp(&b.0.abs()));
        close.truncate(self.vehicles_count.saturating_sub(1));
        let mut out = vec![0.0f32; self.vehicles_count * 5];
        let rows = std::iter::once(row(ego)).chain(close.iter().map(|(_, v)| row(v)));
        for (k, r) in rows.enumerate().take(self.vehicles_count) {
            for (j, x) in r.iter().enumerate() {
                out[k * 5 + j] = *x as f32;
            }
        }
        out
    }
}
