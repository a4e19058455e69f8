//! The 6 x 4 m box with a pillar that the core's tests, integration tests and
//! benchmarks scan, traced analytically. One definition, included by path from
//! `tests/support` too, so that it needs nothing from the crate: plain numbers in,
//! a range out.

/// Range from (`x`, `y`) along heading `angle` (rad) to the nearest surface of the
/// box (walls at x = -2.987 and 3.013, y = -1.991 and 2.007: off the cell borders,
/// as real walls are, since a wall exactly on a border is a two-cell plateau that
/// bilinear interpolation cannot resolve to better than half a cell) or its pillar
/// (radius 0.2 at (1, 0.5)). Infinite from outside the box looking away.
pub fn range(x: f64, y: f64, angle: f64) -> f64 {
    let (dx, dy) = (angle.cos(), angle.sin());
    let mut t = f64::INFINITY;
    for (n, d) in [
        (dx, 3.013 - x),
        (-dx, 2.987 + x),
        (dy, 2.007 - y),
        (-dy, 1.991 + y),
    ] {
        if n > 1e-9 {
            t = t.min(d / n);
        }
    }
    let (cx, cy) = (1.0 - x, 0.5 - y);
    let b = cx * dx + cy * dy;
    let disc = b * b - (cx * cx + cy * cy - 0.04);
    if disc > 0.0 && b - disc.sqrt() > 0.0 {
        t = t.min(b - disc.sqrt());
    }
    t
}
