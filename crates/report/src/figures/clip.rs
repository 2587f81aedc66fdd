//! Clipping to a horizontal slab `lo <= y <= hi`, for panels with a fixed
//! y range (plotters would clamp outside points onto the border instead).

/// Splits a polyline into the pieces inside `lo <= y <= hi`, with exact
/// crossing points at the borders.
pub(super) fn clip_polyline(pts: &[(f64, f64)], lo: f64, hi: f64) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    for w in pts.windows(2) {
        let ((xa, ya), (xb, yb)) = (w[0], w[1]);
        // Parametric range t in [t0, t1] of the segment inside the slab.
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let dy = yb - ya;
        if dy == 0.0 {
            if ya < lo || ya > hi {
                continue;
            }
        } else {
            let (ta, tb) = ((lo - ya) / dy, (hi - ya) / dy);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
            if t0 > t1 {
                continue;
            }
        }
        let at = |t: f64| (xa + t * (xb - xa), (ya + t * dy).clamp(lo, hi));
        let (a, b) = (at(t0), at(t1));
        match out.last_mut() {
            // Continue the current piece when this segment starts where it ended.
            Some(piece) if t0 == 0.0 && piece.last() == Some(&a) => piece.push(b),
            _ => out.push(vec![a, b]),
        }
    }
    out
}

/// Clips a polygon to the horizontal slab `lo <= y <= hi`
/// (Sutherland–Hodgman against its two edges).
pub(super) fn clip_polygon(poly: &[(f64, f64)], lo: f64, hi: f64) -> Vec<(f64, f64)> {
    fn half(poly: &[(f64, f64)], edge: f64, keep_above: bool) -> Vec<(f64, f64)> {
        let inside = |p: &(f64, f64)| if keep_above { p.1 >= edge } else { p.1 <= edge };
        let cross = |a: (f64, f64), b: (f64, f64)| {
            let t = (edge - a.1) / (b.1 - a.1);
            (a.0 + t * (b.0 - a.0), edge)
        };
        let mut out = Vec::with_capacity(poly.len() + 4);
        for (i, &b) in poly.iter().enumerate() {
            let a = poly[(i + poly.len() - 1) % poly.len()];
            match (inside(&a), inside(&b)) {
                (true, true) => out.push(b),
                (true, false) => out.push(cross(a, b)),
                (false, true) => {
                    out.push(cross(a, b));
                    out.push(b);
                }
                (false, false) => {}
            }
        }
        out
    }
    if poly.is_empty() {
        return Vec::new();
    }
    let above = half(poly, lo, true);
    if above.is_empty() {
        return above;
    }
    half(&above, hi, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clipping_keeps_the_inside_exactly() {
        // A tent 0 -> 2 -> 0 clipped to y <= 1 leaves two rising/falling pieces.
        let pieces = clip_polyline(&[(0.0, 0.0), (1.0, 2.0), (2.0, 0.0)], -1.0, 1.0);
        assert_eq!(
            pieces,
            vec![vec![(0.0, 0.0), (0.5, 1.0)], vec![(1.5, 1.0), (2.0, 0.0)]]
        );
        let pieces = clip_polyline(&[(0.0, 0.0), (1.0, 0.5), (2.0, 0.2)], 0.0, 1.0);
        assert_eq!(pieces, vec![vec![(0.0, 0.0), (1.0, 0.5), (2.0, 0.2)]]);
        assert!(clip_polyline(&[(0.0, 5.0), (1.0, 6.0)], 0.0, 1.0).is_empty());
        // A square 0..2 clipped to 0.5..1.5 in y.
        let sq = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)];
        let c = clip_polygon(&sq, 0.5, 1.5);
        assert!(c.iter().all(|p| (0.5..=1.5).contains(&p.1)));
        assert_eq!(c.len(), 4);
        assert!(clip_polygon(&sq, 3.0, 4.0).is_empty());
    }
}
