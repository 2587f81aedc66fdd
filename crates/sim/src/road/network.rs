//! The road network: nodes, roads (directed node pairs), their lanes in graph order, lane
//! assignment, routing and the next-lane rule.

use super::lane::{Geometry, Lane, LineType, Point};
use crate::math::Vec2;
use std::collections::VecDeque;

/// Index of a node in [`RoadNetwork::nodes`].
pub type NodeId = u8;
/// Index of a road (a `from → to` node pair) in graph order.
pub type RoadId = u8;

/// A lane as highway-env names it: `(from, to, id)`, stored as road + lane id on that road.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LaneIndex {
    pub road: RoadId,
    pub id: u8,
}

/// One entry of a planned route: a road and, optionally, the lane id to take on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RouteLane {
    pub road: RoadId,
    pub id: Option<u8>,
}

/// A directed road between two nodes, with its lanes (stored flat in [`RoadNetwork::lanes`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Road {
    pub from: NodeId,
    pub to: NodeId,
    /// Index of the road's lane 0 in the flat lane list.
    pub first_lane: usize,
    pub n_lanes: u8,
}

/// A road network in highway-env's graph iteration order (which decides ties in lane
/// assignment and the painting order of the occupancy grid's road layer).
#[derive(Clone, Debug, PartialEq)]
pub struct RoadNetwork {
    pub nodes: Vec<String>,
    pub roads: Vec<Road>,
    pub lanes: Vec<Lane>,
    /// For each node, its outgoing roads in insertion order.
    outgoing: Vec<Vec<RoadId>>,
    /// Per flat lane: the lanes that continue it and lead into it, with the offset that
    /// maps their longitudinal coordinate into its own (highway-env's connected-lane search).
    connected: Vec<Vec<(LaneIndex, f64)>>,
    ring_center: Vec2,
}

impl RoadNetwork {
    /// An empty network.
    pub fn new() -> Self {
        Self {
            nodes: Vec::new(),
            roads: Vec::new(),
            lanes: Vec::new(),
            outgoing: Vec::new(),
            connected: Vec::new(),
            ring_center: [0.0, 0.0],
        }
    }

    fn node_or_insert(&mut self, name: &str) -> NodeId {
        if let Some(i) = self.node(name) {
            return i;
        }
        self.nodes.push(name.to_string());
        self.outgoing.push(Vec::new());
        (self.nodes.len() - 1) as NodeId
    }

    /// Adds a lane on road `from → to`, keeping highway-env's graph order: roads grouped by
    /// `from` node in order of its first use as a `from`, then by `to` in insertion order,
    /// then lanes in insertion order (Python's nested dicts).
    pub fn add_lane(&mut self, from: &str, to: &str, lane: Lane) {
        let f = self.node_or_insert(from);
        let t = self.node_or_insert(to);
        // Current graph as (from, to, lanes) groups, in order.
        let mut groups: Vec<(NodeId, NodeId, Vec<Lane>)> = self
            .roads
            .iter()
            .map(|r| {
                let lanes = self.lanes[r.first_lane..r.first_lane + r.n_lanes as usize].to_vec();
                (r.from, r.to, lanes)
            })
            .collect();
        if let Some(g) = groups.iter_mut().find(|g| g.0 == f && g.1 == t) {
            g.2.push(lane);
        } else {
            let pos = groups
                .iter()
                .rposition(|g| g.0 == f)
                .map_or(groups.len(), |p| p + 1);
            groups.insert(pos, (f, t, vec![lane]));
        }
        self.roads.clear();
        self.lanes.clear();
        for (from, to, lanes) in groups {
            self.roads.push(Road {
                from,
                to,
                first_lane: self.lanes.len(),
                n_lanes: lanes.len() as u8,
            });
            self.lanes.extend(lanes);
        }
        for o in self.outgoing.iter_mut() {
            o.clear();
        }
        for (i, r) in self.roads.iter().enumerate() {
            self.outgoing[r.from as usize].push(i as RoadId);
        }
        self.connected = self.lane_indices().map(|li| self.connect(li)).collect();
        self.ring_center = self.ring_center();
    }

    /// highway-env 1.12's `neighbour_vehicles_connected_lanes` search order: the lane with
    /// the same id (or lane 0) of every road leaving this lane's end node (offset: this
    /// lane's length), then of every road entering its start node (offset: minus that
    /// lane's length), both in graph order.
    fn connect(&self, li: LaneIndex) -> Vec<(LaneIndex, f64)> {
        let road = &self.roads[li.road as usize];
        let pick = |r: RoadId| LaneIndex {
            road: r,
            id: if li.id < self.roads[r as usize].n_lanes {
                li.id
            } else {
                0
            },
        };
        let length = self.lane(li).length;
        let mut out: Vec<(LaneIndex, f64)> = self.outgoing[road.to as usize]
            .iter()
            .map(|&r| (pick(r), length))
            .collect();
        for (r, other) in self.roads.iter().enumerate() {
            if other.to == road.from {
                let prev = pick(r as RoadId);
                out.push((prev, -self.lane(prev).length));
            }
        }
        out
    }

    /// The lanes searched besides `li` itself for neighbours across segment boundaries,
    /// with their longitudinal offsets (see [`RoadNetwork::connect`]).
    pub fn connected_lanes(&self, li: LaneIndex) -> &[(LaneIndex, f64)] {
        &self.connected[self.flat(li)]
    }

    /// Node id of a name.
    pub fn node(&self, name: &str) -> Option<NodeId> {
        self.nodes
            .iter()
            .position(|n| n == name)
            .map(|i| i as NodeId)
    }

    /// Node name of an id.
    pub fn node_name(&self, id: NodeId) -> &str {
        &self.nodes[id as usize]
    }

    /// Road id of `from → to`.
    pub fn road(&self, from: NodeId, to: NodeId) -> Option<RoadId> {
        self.outgoing
            .get(from as usize)?
            .iter()
            .copied()
            .find(|&r| self.roads[r as usize].to == to)
    }

    /// Road id of `from → to` by node names.
    pub fn road_by_names(&self, from: &str, to: &str) -> Option<RoadId> {
        self.road(self.node(from)?, self.node(to)?)
    }

    /// Lane index from highway-env's `(from, to, id)` names, if it exists.
    pub fn lane_index(&self, from: &str, to: &str, id: usize) -> Option<LaneIndex> {
        let road = self.road_by_names(from, to)?;
        (id < self.roads[road as usize].n_lanes as usize)
            .then_some(LaneIndex { road, id: id as u8 })
    }

    /// `(from, to, id)` names of a lane index.
    pub fn lane_names(&self, li: LaneIndex) -> (&str, &str, u8) {
        let r = &self.roads[li.road as usize];
        (self.node_name(r.from), self.node_name(r.to), li.id)
    }

    /// Roads leaving a node, in graph order.
    pub fn outgoing(&self, node: NodeId) -> &[RoadId] {
        &self.outgoing[node as usize]
    }

    /// Number of lanes on a road.
    pub fn n_lanes(&self, road: RoadId) -> u8 {
        self.roads[road as usize].n_lanes
    }

    /// Flat (graph-order) position of a lane.
    #[inline]
    pub fn flat(&self, li: LaneIndex) -> usize {
        self.roads[li.road as usize].first_lane + li.id as usize
    }

    /// The lane geometry of a lane index.
    #[inline]
    pub fn lane(&self, li: LaneIndex) -> &Lane {
        &self.lanes[self.flat(li)]
    }

    /// All lane indices in graph order.
    pub fn lane_indices(&self) -> impl Iterator<Item = LaneIndex> + '_ {
        self.roads.iter().enumerate().flat_map(|(r, road)| {
            (0..road.n_lanes).map(move |id| LaneIndex {
                road: r as RoadId,
                id,
            })
        })
    }

    /// Centre shared by the circular lanes (the ring), for [`Point`]s.
    pub fn ring_center(&self) -> Vec2 {
        self.lanes
            .iter()
            .find_map(|l| match &l.geometry {
                Geometry::Circular { center, .. } => Some(*center),
                _ => None,
            })
            .unwrap_or([0.0, 0.0])
    }

    /// A query point with its polar coordinates about the ring centre.
    #[inline]
    pub fn point(&self, p: Vec2) -> Point {
        Point::new(p, self.ring_center)
    }

    /// The lane closest to a pose: argmin over all lanes in graph order of
    /// `distance + |heading difference|`, first minimum wins.
    pub fn closest_lane_index(&self, p: Vec2, heading: f64) -> LaneIndex {
        self.closest_lane_at(&self.point(p), heading, None)
    }

    /// [`Self::closest_lane_index`] for a [`Point`], optionally trying `hint` (usually the
    /// previous lane) first so that most lanes are rejected by a cheap lower bound. The
    /// result is the same with or without a hint: ties still go to the first lane in graph
    /// order.
    pub fn closest_lane_at(&self, q: &Point, heading: f64, hint: Option<LaneIndex>) -> LaneIndex {
        let mut best = f64::INFINITY;
        let mut best_flat = usize::MAX;
        if let Some(h) = hint {
            let k = self.flat(h);
            let (s, r) = self.lanes[k].local_at(q);
            best = self.lanes[k].distance_with_heading_local(s, r, heading);
            best_flat = k;
        }
        for (k, lane) in self.lanes.iter().enumerate() {
            if k == best_flat {
                continue;
            }
            // beaten, or tied by an earlier lane
            let loses = |lb: f64| lb > best || (lb == best && k > best_flat);
            // cheap lower bound of the distance for sine lanes (skips a sin)
            let (s, r) = match &lane.geometry {
                Geometry::Sine {
                    line, amplitude, ..
                } => {
                    let d = [q.p[0] - line.start[0], q.p[1] - line.start[1]];
                    let s_line = d[0] * line.direction[0] + d[1] * line.direction[1];
                    let r_line =
                        d[0] * line.direction_lateral[0] + d[1] * line.direction_lateral[1];
                    let lb = (r_line.abs() - amplitude.abs()).max(0.0)
                        + (s_line - lane.length).max(0.0)
                        + (-s_line).max(0.0);
                    if loses(lb) {
                        continue;
                    }
                    lane.local_at(q)
                }
                Geometry::Circular { center, radius, .. } if *center == q.center => {
                    // |r| = |R - dist| needs no angle
                    if loses((radius - q.dist).abs()) {
                        continue;
                    }
                    lane.local_at(q)
                }
                _ => lane.local_at(q),
            };
            // |r| + the longitudinal excess is a lower bound of the distance
            if loses(lane.distance_from_local(s, r)) {
                continue;
            }
            let d = lane.distance_with_heading_local(s, r, heading);
            if d < best || (d == best && k < best_flat) {
                best = d;
                best_flat = k;
            }
        }
        self.index_of_flat(best_flat)
    }

    /// Lane index of a flat position.
    pub fn index_of_flat(&self, flat: usize) -> LaneIndex {
        let r = self
            .roads
            .iter()
            .position(|r| flat >= r.first_lane && flat < r.first_lane + r.n_lanes as usize)
            .expect("flat lane index in range");
        LaneIndex {
            road: r as RoadId,
            id: (flat - self.roads[r].first_lane) as u8,
        }
    }

    /// Shortest path of nodes by breadth-first search, neighbours visited in sorted name
    /// order (highway-env's `shortest_path`). Empty when unreachable.
    pub fn shortest_path(&self, start: NodeId, goal: NodeId) -> Vec<NodeId> {
        let mut queue: VecDeque<(NodeId, Vec<NodeId>)> = VecDeque::new();
        queue.push_back((start, vec![start]));
        while let Some((node, path)) = queue.pop_front() {
            let mut next: Vec<NodeId> = self
                .outgoing(node)
                .iter()
                .map(|&r| self.roads[r as usize].to)
                .filter(|n| !path.contains(n))
                .collect();
            next.sort_by(|a, b| self.node_name(*a).cmp(self.node_name(*b)));
            for n in next {
                let mut p = path.clone();
                p.push(n);
                if n == goal {
                    return p;
                }
                if !self.outgoing(n).is_empty() {
                    queue.push_back((n, p));
                }
            }
        }
        Vec::new()
    }

    /// highway-env's `plan_route_to`: the current lane, then every road of the shortest path
    /// from the current lane's end node to `destination`, with no lane id.
    pub fn plan_route(&self, current: LaneIndex, destination: NodeId) -> Vec<RouteLane> {
        let mut route = vec![RouteLane {
            road: current.road,
            id: Some(current.id),
        }];
        let start = self.roads[current.road as usize].to;
        let path = self.shortest_path(start, destination);
        for w in path.windows(2) {
            if let Some(road) = self.road(w[0], w[1]) {
                route.push(RouteLane { road, id: None });
            }
        }
        route
    }

    /// The lane to follow once `current` ends (highway-env's `next_lane`): pops the route's
    /// head when it is the current road, takes the route's next road if it starts where
    /// `current` ends, otherwise the closest lane among the roads leaving that node.
    pub fn next_lane(&self, current: LaneIndex, route: &mut Vec<RouteLane>, p: Vec2) -> LaneIndex {
        let cur_road = &self.roads[current.road as usize];
        let mut next: Option<(RoadId, Option<u8>)> = None;
        if !route.is_empty() {
            if route[0].road == current.road {
                route.remove(0);
            }
            if let Some(head) = route.first() {
                if self.roads[head.road as usize].from == cur_road.to {
                    next = Some((head.road, head.id));
                }
            }
        }
        let lane = self.lane(current);
        let (s, _) = lane.local_coordinates(p);
        let projected = lane.position(s, 0.0);
        match next {
            Some((road, id)) => LaneIndex {
                road,
                id: self.next_lane_id(current, road, id, projected).0,
            },
            None => {
                let mut best: Option<(RoadId, u8, f64)> = None;
                for &road in self.outgoing(cur_road.to) {
                    let (id, d) = self.next_lane_id(current, road, None, projected);
                    if best.is_none_or(|b| d < b.2) {
                        best = Some((road, id, d));
                    }
                }
                match best {
                    Some((road, id, _)) => LaneIndex { road, id },
                    None => current,
                }
            }
        }
    }

    /// Lane id on `next_road`: the route's id (or the current id) when both roads have the
    /// same lane count, else the closest lane to `projected`. Returns the id and its distance.
    fn next_lane_id(
        &self,
        current: LaneIndex,
        next_road: RoadId,
        route_id: Option<u8>,
        projected: Vec2,
    ) -> (u8, f64) {
        let n_next = self.n_lanes(next_road);
        let id = if self.n_lanes(current.road) == n_next {
            route_id.unwrap_or(current.id)
        } else {
            let mut best = (0u8, f64::INFINITY);
            for id in 0..n_next {
                let d = self
                    .lane(LaneIndex {
                        road: next_road,
                        id,
                    })
                    .distance(projected);
                if d < best.1 {
                    best = (id, d);
                }
            }
            best.0
        };
        let d = self
            .lane(LaneIndex {
                road: next_road,
                id,
            })
            .distance(projected);
        (id, d)
    }

    /// Lanes beside `li` on the same road: id - 1 first, then id + 1.
    pub fn side_lanes(&self, li: LaneIndex) -> impl Iterator<Item = LaneIndex> {
        let n = self.n_lanes(li.road);
        let left = (li.id > 0).then(|| LaneIndex {
            road: li.road,
            id: li.id - 1,
        });
        let right = (li.id + 1 < n).then(|| LaneIndex {
            road: li.road,
            id: li.id + 1,
        });
        left.into_iter().chain(right)
    }

    /// highway-env's `roundabout-v0` network: a two-lane ring (radii 20 and 24 m) and four
    /// single-lane approaches and exits (straight 127.5 m + sine 17 m each).
    pub fn roundabout() -> Self {
        use LineType::{Continuous as C, None as N, Striped as S};
        let mut net = Self::new();
        let center = [0.0, 0.0];
        let radius = 20.0;
        let alpha = 24.0f64;
        let radii = [radius, radius + 4.0];
        let line = [[C, S], [N, C]];
        let arcs: [(&str, &str, f64, f64); 8] = [
            ("se", "ex", 90.0 - alpha, alpha),
            ("ex", "ee", alpha, -alpha),
            ("ee", "nx", -alpha, -90.0 + alpha),
            ("nx", "ne", -90.0 + alpha, -90.0 - alpha),
            ("ne", "wx", -90.0 - alpha, -180.0 + alpha),
            ("wx", "we", -180.0 + alpha, -180.0 - alpha),
            ("we", "sx", 180.0 - alpha, 90.0 + alpha),
            ("sx", "se", 90.0 + alpha, 90.0 - alpha),
        ];
        for lane in 0..2 {
            for (from, to, a0, a1) in arcs {
                net.add_lane(
                    from,
                    to,
                    Lane::circular(
                        center,
                        radii[lane],
                        a0.to_radians(),
                        a1.to_radians(),
                        false,
                        line[lane],
                    ),
                );
            }
        }
        let access = 170.0;
        let dev = 85.0;
        let a = 5.0;
        let delta_st = 0.2 * dev;
        let delta_en = dev - delta_st;
        let w = 2.0 * std::f64::consts::PI / dev;
        let ph_in = -std::f64::consts::FRAC_PI_2;
        let ph_out = -std::f64::consts::FRAC_PI_2 + w * delta_en;
        let h = dev / 2.0;
        // south
        net.add_lane(
            "ser",
            "ses",
            Lane::straight([2.0, access], [2.0, h], [S, C]),
        );
        net.add_lane(
            "ses",
            "se",
            Lane::sine([2.0 + a, h], [2.0 + a, h - delta_st], a, w, ph_in, [C, C]),
        );
        net.add_lane(
            "sx",
            "sxs",
            Lane::sine(
                [-2.0 - a, -h + delta_en],
                [-2.0 - a, h],
                a,
                w,
                ph_out,
                [C, C],
            ),
        );
        net.add_lane(
            "sxs",
            "sxr",
            Lane::straight([-2.0, h], [-2.0, access], [N, C]),
        );
        // east
        net.add_lane(
            "eer",
            "ees",
            Lane::straight([access, -2.0], [h, -2.0], [S, C]),
        );
        net.add_lane(
            "ees",
            "ee",
            Lane::sine([h, -2.0 - a], [h - delta_st, -2.0 - a], a, w, ph_in, [C, C]),
        );
        net.add_lane(
            "ex",
            "exs",
            Lane::sine([-h + delta_en, 2.0 + a], [h, 2.0 + a], a, w, ph_out, [C, C]),
        );
        net.add_lane(
            "exs",
            "exr",
            Lane::straight([h, 2.0], [access, 2.0], [N, C]),
        );
        // north
        net.add_lane(
            "ner",
            "nes",
            Lane::straight([-2.0, -access], [-2.0, -h], [S, C]),
        );
        net.add_lane(
            "nes",
            "ne",
            Lane::sine(
                [-2.0 - a, -h],
                [-2.0 - a, -h + delta_st],
                a,
                w,
                ph_in,
                [C, C],
            ),
        );
        net.add_lane(
            "nx",
            "nxs",
            Lane::sine([2.0 + a, h - delta_en], [2.0 + a, -h], a, w, ph_out, [C, C]),
        );
        net.add_lane(
            "nxs",
            "nxr",
            Lane::straight([2.0, -h], [2.0, -access], [N, C]),
        );
        // west
        net.add_lane(
            "wer",
            "wes",
            Lane::straight([-access, 2.0], [-h, 2.0], [S, C]),
        );
        net.add_lane(
            "wes",
            "we",
            Lane::sine([-h, 2.0 + a], [-h + delta_st, 2.0 + a], a, w, ph_in, [C, C]),
        );
        net.add_lane(
            "wx",
            "wxs",
            Lane::sine(
                [h - delta_en, -2.0 - a],
                [-h, -2.0 - a],
                a,
                w,
                ph_out,
                [C, C],
            ),
        );
        net.add_lane(
            "wxs",
            "wxr",
            Lane::straight([-h, -2.0], [-access, -2.0], [N, C]),
        );
        net
    }
}

impl Default for RoadNetwork {
    fn default() -> Self {
        Self::new()
    }
}
