//! Scalar helpers with highway-env's exact floating-point semantics.

use std::f64::consts::PI;

/// A 2-D vector `[x, y]` in the world frame (x east, y south).
pub type Vec2 = [f64; 2];

/// `((x + pi) mod 2pi) - pi` with a floored modulo, as Python/numpy compute it.
#[inline]
pub fn wrap_to_pi(x: f64) -> f64 {
    floored_mod(x + PI, 2.0 * PI) - PI
}

/// Python's `a % b` for floats (the result takes the sign of `b`).
#[inline]
pub fn floored_mod(a: f64, b: f64) -> f64 {
    // fmod(a, b) is exactly a when |a| < |b|: skip the (software) fmod in the common case
    let m = if a.abs() < b.abs() { a } else { a % b };
    if m != 0.0 && ((m < 0.0) != (b < 0.0)) {
        m + b
    } else {
        m
    }
}

/// highway-env's `not_zero`: `x` if `|x| > 0.01`, else `±0.01` keeping the sign (0 → +0.01).
#[inline]
pub fn not_zero(x: f64) -> f64 {
    const EPS: f64 = 1e-2;
    if x.abs() > EPS {
        x
    } else if x >= 0.0 {
        EPS
    } else {
        -EPS
    }
}

/// `np.clip(x, lo, hi)` for scalars.
#[inline]
pub fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

/// Euclidean norm as numpy's `linalg.norm` computes it for a 2-vector.
#[inline]
pub fn norm(v: Vec2) -> f64 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

#[inline]
pub fn sub(a: Vec2, b: Vec2) -> Vec2 {
    [a[0] - b[0], a[1] - b[1]]
}

#[inline]
pub fn dot(a: Vec2, b: Vec2) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floored_mod_matches_python() {
        assert_eq!(floored_mod(-1.0, 3.0), 2.0);
        assert_eq!(floored_mod(5.5, 2.0), 1.5);
        assert_eq!(floored_mod(-0.25, 1.0), 0.75);
    }

    #[test]
    fn not_zero_keeps_sign() {
        assert_eq!(not_zero(0.0), 0.01);
        assert_eq!(not_zero(-0.005), -0.01);
        assert_eq!(not_zero(3.0), 3.0);
    }
}
