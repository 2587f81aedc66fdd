//! Lane geometry: straight, sinusoidal and circular lanes, with highway-env's local frames.

use crate::math::{dot, norm, sub, wrap_to_pi, Vec2};
use std::f64::consts::FRAC_PI_2;

/// Length of a vehicle as the lanes know it (used by `on_lane`, `after_end`).
pub const VEHICLE_LENGTH: f64 = 5.0;

/// Kind of painted line on one side of a lane (highway-env's `LineType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LineType {
    None = 0,
    Striped = 1,
    Continuous = 2,
    ContinuousLine = 3,
}

impl LineType {
    /// From highway-env's integer code.
    pub fn from_code(code: i64) -> Option<Self> {
        match code {
            0 => Some(Self::None),
            1 => Some(Self::Striped),
            2 => Some(Self::Continuous),
            3 => Some(Self::ContinuousLine),
            _ => None,
        }
    }
}

/// A straight segment from `start` to `end`.
#[derive(Clone, Debug, PartialEq)]
pub struct Straight {
    pub start: Vec2,
    pub end: Vec2,
    pub heading: f64,
    pub direction: Vec2,
    pub direction_lateral: Vec2,
}

impl Straight {
    pub fn new(start: Vec2, end: Vec2) -> (Self, f64) {
        let d = sub(end, start);
        let length = norm(d);
        let direction = [d[0] / length, d[1] / length];
        let s = Self {
            start,
            end,
            heading: d[1].atan2(d[0]),
            direction,
            direction_lateral: [-direction[1], direction[0]],
        };
        (s, length)
    }

    #[inline]
    fn position(&self, s: f64, r: f64) -> Vec2 {
        [
            self.start[0] + s * self.direction[0] + r * self.direction_lateral[0],
            self.start[1] + s * self.direction[1] + r * self.direction_lateral[1],
        ]
    }

    #[inline]
    fn local(&self, p: Vec2) -> (f64, f64) {
        let d = sub(p, self.start);
        (dot(d, self.direction), dot(d, self.direction_lateral))
    }
}

/// A query position with its polar coordinates about a centre, computed once and shared
/// by every circular lane around that centre (an `atan2` and a `sqrt` saved per lane).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point {
    pub p: Vec2,
    pub center: Vec2,
    pub angle: f64,
    pub dist: f64,
}

impl Point {
    pub fn new(p: Vec2, center: Vec2) -> Self {
        let d = sub(p, center);
        Self {
            p,
            center,
            angle: d[1].atan2(d[0]),
            dist: norm(d),
        }
    }
}

/// The geometry of a lane's centre line.
#[derive(Clone, Debug, PartialEq)]
pub enum Geometry {
    Straight(Straight),
    /// A straight segment with a lateral offset `amplitude * sin(pulsation * s + phase)`.
    Sine {
        line: Straight,
        amplitude: f64,
        pulsation: f64,
        phase: f64,
    },
    /// An arc of a circle; `direction` is +1 clockwise, -1 counter-clockwise (highway-env's sign).
    Circular {
        center: Vec2,
        radius: f64,
        start_phase: f64,
        end_phase: f64,
        direction: f64,
    },
}

/// One lane of the road network.
#[derive(Clone, Debug, PartialEq)]
pub struct Lane {
    pub geometry: Geometry,
    pub width: f64,
    /// Longitudinal extent. For a sine lane this is the length of the underlying straight
    /// segment (highway-env's convention), not the arc length.
    pub length: f64,
    pub line_types: [LineType; 2],
    pub forbidden: bool,
    pub speed_limit: f64,
}

impl Lane {
    pub fn straight(start: Vec2, end: Vec2, line_types: [LineType; 2]) -> Self {
        let (line, length) = Straight::new(start, end);
        Self::with(Geometry::Straight(line), length, line_types)
    }

    pub fn sine(
        start: Vec2,
        end: Vec2,
        amplitude: f64,
        pulsation: f64,
        phase: f64,
        line_types: [LineType; 2],
    ) -> Self {
        let (line, length) = Straight::new(start, end);
        let g = Geometry::Sine {
            line,
            amplitude,
            pulsation,
            phase,
        };
        Self::with(g, length, line_types)
    }

    pub fn circular(
        center: Vec2,
        radius: f64,
        start_phase: f64,
        end_phase: f64,
        clockwise: bool,
        line_types: [LineType; 2],
    ) -> Self {
        let direction = if clockwise { 1.0 } else { -1.0 };
        let length = radius * (end_phase - start_phase) * direction;
        let g = Geometry::Circular {
            center,
            radius,
            start_phase,
            end_phase,
            direction,
        };
        Self::with(g, length, line_types)
    }

    fn with(geometry: Geometry, length: f64, line_types: [LineType; 2]) -> Self {
        Self {
            geometry,
            width: 4.0,
            length,
            line_types,
            forbidden: false,
            speed_limit: 20.0,
        }
    }

    /// World position of local coordinates (longitudinal `s`, lateral `r`).
    #[inline]
    pub fn position(&self, s: f64, r: f64) -> Vec2 {
        match &self.geometry {
            Geometry::Straight(l) => l.position(s, r),
            Geometry::Sine {
                line,
                amplitude,
                pulsation,
                phase,
            } => line.position(s, r + amplitude * (pulsation * s + phase).sin()),
            Geometry::Circular {
                center,
                radius,
                start_phase,
                direction,
                ..
            } => {
                let phi = direction * s / radius + start_phase;
                let k = radius - r * direction;
                [center[0] + k * phi.cos(), center[1] + k * phi.sin()]
            }
        }
    }

    /// Lane heading at longitudinal coordinate `s`.
    #[inline]
    pub fn heading_at(&self, s: f64) -> f64 {
        match &self.geometry {
            Geometry::Straight(l) => l.heading,
            Geometry::Sine {
                line,
                amplitude,
                pulsation,
                phase,
            } => line.heading + (amplitude * pulsation * (pulsation * s + phase).cos()).atan(),
            Geometry::Circular {
                radius,
                start_phase,
                direction,
                ..
            } => {
                let phi = direction * s / radius + start_phase;
                phi + FRAC_PI_2 * direction
            }
        }
    }

    /// Local coordinates `(s, r)` of a world position.
    #[inline]
    pub fn local_coordinates(&self, p: Vec2) -> (f64, f64) {
        match &self.geometry {
            Geometry::Straight(l) => l.local(p),
            Geometry::Sine {
                line,
                amplitude,
                pulsation,
                phase,
            } => {
                let (s, r) = line.local(p);
                (s, r - amplitude * (pulsation * s + phase).sin())
            }
            Geometry::Circular { center, .. } => {
                let d = sub(p, *center);
                self.circular_local(d[1].atan2(d[0]), norm(d))
            }
        }
    }

    /// Local coordinates of a [`Point`] (uses its polar form on circular lanes about the
    /// same centre; identical results to [`Self::local_coordinates`]).
    #[inline]
    pub fn local_at(&self, q: &Point) -> (f64, f64) {
        match &self.geometry {
            Geometry::Circular { center, .. } if *center == q.center => {
                self.circular_local(q.angle, q.dist)
            }
            _ => self.local_coordinates(q.p),
        }
    }

    /// Circular local coordinates from the polar angle and radius of the query point relative
    /// to the centre (lets callers share one `atan2` between concentric lanes).
    #[inline]
    pub(crate) fn circular_local(&self, polar: f64, dist: f64) -> (f64, f64) {
        match &self.geometry {
            Geometry::Circular {
                radius,
                start_phase,
                direction,
                ..
            } => {
                let phi = start_phase + wrap_to_pi(polar - start_phase);
                (
                    direction * (phi - start_phase) * radius,
                    direction * (radius - dist),
                )
            }
            _ => unreachable!("circular_local on a non-circular lane"),
        }
    }

    /// `|r| + max(s - L, 0) + max(-s, 0)`.
    #[inline]
    pub fn distance_from_local(&self, s: f64, r: f64) -> f64 {
        r.abs() + py_max0(s - self.length) + py_max0(0.0 - s)
    }

    /// L1 distance from a position to the lane.
    pub fn distance(&self, p: Vec2) -> f64 {
        let (s, r) = self.local_coordinates(p);
        self.distance_from_local(s, r)
    }

    /// Distance plus the absolute heading difference (weight 1), as used for lane assignment.
    #[inline]
    pub fn distance_with_heading(&self, p: Vec2, heading: f64) -> f64 {
        let (s, r) = self.local_coordinates(p);
        self.distance_with_heading_local(s, r, heading)
    }

    #[inline]
    pub(crate) fn distance_with_heading_local(&self, s: f64, r: f64, heading: f64) -> f64 {
        let angle = wrap_to_pi(heading - self.heading_at(s)).abs();
        self.distance_from_local(s, r) + 1.0 * angle
    }

    /// Is the position on the lane (lateral within half the width plus `margin`)?
    #[inline]
    pub fn on_lane_local(&self, s: f64, r: f64, margin: f64) -> bool {
        r.abs() <= self.width / 2.0 + margin
            && -VEHICLE_LENGTH <= s
            && s < self.length + VEHICLE_LENGTH
    }

    pub fn on_lane(&self, p: Vec2, margin: f64) -> bool {
        let (s, r) = self.local_coordinates(p);
        self.on_lane_local(s, r, margin)
    }

    /// Can a vehicle at `p` change into this lane?
    pub fn is_reachable_from(&self, p: Vec2) -> bool {
        if self.forbidden {
            return false;
        }
        let (s, r) = self.local_coordinates(p);
        r.abs() <= 2.0 * self.width && 0.0 <= s && s < self.length + VEHICLE_LENGTH
    }

    /// Is `p` within half a vehicle length of the lane's end (or past it)?
    pub fn after_end(&self, p: Vec2) -> bool {
        let (s, _) = self.local_coordinates(p);
        s > self.length - VEHICLE_LENGTH / 2.0
    }
}

/// Python's `max(x, 0)`.
#[inline]
fn py_max0(x: f64) -> f64 {
    if 0.0 > x {
        0.0
    } else {
        x
    }
}
