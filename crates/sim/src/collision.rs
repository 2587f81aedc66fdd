//! Rectangle collision test with separating axes and a one-frame look-ahead
//! (highway-env's `are_polygons_intersecting`).

use crate::math::Vec2;

/// Vehicle footprint length and width [m].
pub const LENGTH: f64 = 5.0;
pub const WIDTH: f64 = 2.0;

/// Corner points of a `LENGTH × WIDTH` rectangle at a pose, closed (first point repeated).
pub fn polygon(position: Vec2, heading: f64) -> [Vec2; 5] {
    let (c, s) = (heading.cos(), heading.sin());
    let pts = [
        [-LENGTH / 2.0, -WIDTH / 2.0],
        [-LENGTH / 2.0, WIDTH / 2.0],
        [LENGTH / 2.0, WIDTH / 2.0],
        [LENGTH / 2.0, -WIDTH / 2.0],
    ];
    let mut out = [[0.0; 2]; 5];
    for (o, p) in out.iter_mut().zip(pts) {
        *o = [
            (c * p[0] + -s * p[1]) + position[0],
            (s * p[0] + c * p[1]) + position[1],
        ];
    }
    out[4] = out[0];
    out
}

fn project(poly: &[Vec2; 5], axis: Vec2) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for p in poly {
        let x = p[0] * axis[0] + p[1] * axis[1];
        if x < lo {
            lo = x;
        }
        if x > hi {
            hi = x;
        }
    }
    (lo, hi)
}

/// Distance between intervals; negative when they overlap.
fn interval_distance(min_a: f64, max_a: f64, min_b: f64, max_b: f64) -> f64 {
    if min_a < min_b {
        min_b - max_a
    } else {
        min_a - max_b
    }
}

fn centre(poly: &[Vec2; 5]) -> Vec2 {
    let mut s = [0.0, 0.0];
    for p in &poly[..4] {
        s[0] += p[0];
        s[1] += p[1];
    }
    [s[0] / 4.0, s[1] / 4.0]
}

/// Result of a polygon test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// The rectangles overlap now.
    pub intersecting: bool,
    /// They overlap after moving by their displacements.
    pub will_intersect: bool,
    /// Minimum translation vector pushing `a` out of `b` (when `will_intersect`).
    pub translation: Option<Vec2>,
}

/// Separating-axis test of polygons `a` and `b` with displacements over the next frame.
pub fn polygons_intersecting(a: &[Vec2; 5], b: &[Vec2; 5], disp_a: Vec2, disp_b: Vec2) -> Contact {
    let mut intersecting = true;
    let mut will_intersect = true;
    let mut min_distance = f64::INFINITY;
    let mut axis_best: Option<Vec2> = None;
    let rel = [disp_a[0] - disp_b[0], disp_a[1] - disp_b[1]];
    'outer: for poly in [a, b] {
        for k in 0..4 {
            let (p1, p2) = (poly[k], poly[k + 1]);
            let mut normal = [-p2[1] + p1[1], p2[0] - p1[0]];
            let n = (normal[0] * normal[0] + normal[1] * normal[1]).sqrt();
            normal = [normal[0] / n, normal[1] / n];
            let (mut min_a, mut max_a) = project(a, normal);
            let (min_b, max_b) = project(b, normal);
            if interval_distance(min_a, max_a, min_b, max_b) > 0.0 {
                intersecting = false;
            }
            let vp = normal[0] * rel[0] + normal[1] * rel[1];
            if vp < 0.0 {
                min_a += vp;
            } else {
                max_a += vp;
            }
            let distance = interval_distance(min_a, max_a, min_b, max_b);
            if distance > 0.0 {
                will_intersect = false;
            }
            if !intersecting && !will_intersect {
                break 'outer;
            }
            if distance.abs() < min_distance {
                min_distance = distance.abs();
                let (ca, cb) = (centre(a), centre(b));
                let d = [ca[0] - cb[0], ca[1] - cb[1]];
                axis_best = Some(if d[0] * normal[0] + d[1] * normal[1] > 0.0 {
                    normal
                } else {
                    [-normal[0], -normal[1]]
                });
            }
        }
    }
    let translation = if will_intersect {
        axis_best.map(|ax| [min_distance * ax[0], min_distance * ax[1]])
    } else {
        None
    };
    Contact {
        intersecting,
        will_intersect,
        translation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlapping_squares_intersect() {
        let a = polygon([0.0, 0.0], 0.0);
        let b = polygon([1.0, 0.0], 0.0);
        let c = polygons_intersecting(&a, &b, [0.0; 2], [0.0; 2]);
        assert!(c.intersecting && c.will_intersect);
        let far = polygon([20.0, 0.0], 0.0);
        let c = polygons_intersecting(&a, &far, [0.0; 2], [0.0; 2]);
        assert!(!c.intersecting && !c.will_intersect && c.translation.is_none());
    }
}
