//! Who crashed into whom: a per-frame observer of the world that turns the vehicles'
//! `crashed` flags into collision events, so an evaluation can tell an ego that drove into
//! traffic from one that was run into, or that met a wreck two other vehicles had made.
//!
//! highway-env keeps no record of collision partners (both vehicles just become `crashed`),
//! so the partner is inferred: vehicles that became crashed in the same frame and touch
//! (centre distance within two half-diagonals) pair up, closest first; a vehicle that became
//! crashed alone met one that was crashed already (the closest such one).

use crate::collision::{LENGTH, WIDTH};
use crate::math::{norm, sub};
use crate::vehicle::Role;
use crate::world::World;
use serde::{Deserialize, Serialize};

/// Which of the two vehicles was moving into the other at the moment of contact.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Striker {
    /// The first vehicle of the event (for the ego's events: the ego).
    First,
    /// The second vehicle (for the ego's events: the other vehicle ran into the ego).
    Second,
}

/// One collision between two vehicles (indices in simulation order, `a < b` unless `b` was a
/// wreck already).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Collision {
    /// Simulation frame (since reset, 1-based: after `frame` frames).
    pub frame: u64,
    pub a: usize,
    pub b: usize,
    pub role_a: Role,
    pub role_b: Role,
    /// `b` had crashed before this frame (a wreck, or a vehicle already in a collision).
    pub b_was_crashed: bool,
    /// The vehicle whose velocity pointed more towards the other.
    pub striker: Striker,
}

/// The ego's collision, classified for reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EgoCollisionKind {
    /// The ego met a vehicle that had crashed before (a wreck).
    IntoWreck,
    /// The ego moved into a moving vehicle.
    EgoStruck,
    /// A moving vehicle moved into the ego.
    StruckByOther,
}

impl EgoCollisionKind {
    pub const ALL: [EgoCollisionKind; 3] = [
        EgoCollisionKind::IntoWreck,
        EgoCollisionKind::EgoStruck,
        EgoCollisionKind::StruckByOther,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EgoCollisionKind::IntoWreck => "into_wreck",
            EgoCollisionKind::EgoStruck => "ego_struck",
            EgoCollisionKind::StruckByOther => "struck_by_other",
        }
    }
}

/// The ego's collision with its partner and timing.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EgoCollision {
    pub kind: EgoCollisionKind,
    pub partner_role: Role,
    pub frame: u64,
}

/// Watches a world frame by frame ([`IncidentLog::observe`] after every frame, e.g. from
/// [`World::step_observed`]) and records every collision.
#[derive(Clone, Debug, Default)]
pub struct IncidentLog {
    crashed: Vec<bool>,
    pub collisions: Vec<Collision>,
}

fn touching_distance() -> f64 {
    // two half-diagonals plus a frame's impact displacement margin
    (LENGTH * LENGTH + WIDTH * WIDTH).sqrt() + 1.0
}

impl IncidentLog {
    /// A log starting from the world's current flags (vehicles crashed at the start count
    /// as wrecks).
    pub fn new(world: &World) -> Self {
        Self {
            crashed: world.vehicles.iter().map(|v| v.crashed).collect(),
            collisions: Vec::new(),
        }
    }

    /// Records the collisions of the frame just simulated.
    pub fn observe(&mut self, world: &World) {
        let vs = &world.vehicles;
        let new: Vec<usize> = (0..vs.len())
            .filter(|&i| vs[i].crashed && !self.crashed[i])
            .collect();
        if new.is_empty() {
            return;
        }
        let dist = |i: usize, j: usize| norm(sub(vs[i].position, vs[j].position));
        let closing = |i: usize, j: usize| {
            let d = sub(vs[j].position, vs[i].position);
            let n = norm(d).max(1e-9);
            let v = vs[i].velocity();
            (v[0] * d[0] + v[1] * d[1]) / n
        };
        let mut paired = vec![false; new.len()];
        // pairs among the newly crashed, closest first
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for x in 0..new.len() {
            for y in x + 1..new.len() {
                let d = dist(new[x], new[y]);
                if d <= touching_distance() {
                    pairs.push((d, x, y));
                }
            }
        }
        pairs.sort_by(|p, q| p.0.total_cmp(&q.0));
        for (_, x, y) in pairs {
            if paired[x] || paired[y] {
                continue;
            }
            paired[x] = true;
            paired[y] = true;
            let (a, b) = (new[x], new[y]);
            self.push(world, a, b, false, closing(a, b) >= closing(b, a));
        }
        // the rest met a vehicle crashed before
        for (x, &a) in new.iter().enumerate() {
            if paired[x] {
                continue;
            }
            let wreck = (0..vs.len())
                .filter(|&j| j != a && self.crashed[j])
                .min_by(|&i, &j| dist(a, i).total_cmp(&dist(a, j)));
            if let Some(b) = wreck {
                self.push(world, a, b, true, true);
            }
        }
        for &i in &new {
            self.crashed[i] = true;
        }
    }

    fn push(&mut self, world: &World, a: usize, b: usize, b_was_crashed: bool, a_strikes: bool) {
        self.collisions.push(Collision {
            frame: world.steps,
            a,
            b,
            role_a: world.vehicles[a].role,
            role_b: world.vehicles[b].role,
            b_was_crashed,
            striker: if a_strikes {
                Striker::First
            } else {
                Striker::Second
            },
        });
    }

    /// The ego's (vehicle 0's) first collision, if any.
    pub fn ego_collision(&self) -> Option<EgoCollision> {
        self.collisions.iter().find_map(|c| {
            let (ego_first, partner_role) = match (c.a, c.b) {
                (0, _) => (true, c.role_b),
                (_, 0) => (false, c.role_a),
                _ => return None,
            };
            let kind = if ego_first && c.b_was_crashed {
                EgoCollisionKind::IntoWreck
            } else if (c.striker == Striker::First) == ego_first {
                EgoCollisionKind::EgoStruck
            } else {
                EgoCollisionKind::StruckByOther
            };
            Some(EgoCollision {
                kind,
                partner_role,
                frame: c.frame,
            })
        })
    }

    /// Collisions between two background vehicles.
    pub fn background_collisions(&self) -> usize {
        self.collisions
            .iter()
            .filter(|c| c.a != 0 && c.b != 0)
            .count()
    }

    /// Frame of the first collision between background vehicles, if any.
    pub fn first_background_collision(&self) -> Option<u64> {
        self.collisions
            .iter()
            .find(|c| c.a != 0 && c.b != 0)
            .map(|c| c.frame)
    }
}
