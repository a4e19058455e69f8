//! Cell traversal along a beam (Amanatides & Woo, 1987).

use crate::grid::{CellIndex, MapLimits};
use crate::pose::Point2;

/// Calls `visit` for every cell the segment from `from` to `to` passes through, in
/// order, stopping `stop_before` metres short of `to`. Returns the number of cells
/// visited. Cost is linear in the segment's length in cells.
pub fn for_each_cell_on_segment(
    limits: &MapLimits,
    from: Point2,
    to: Point2,
    stop_before: f64,
    mut visit: impl FnMut(CellIndex),
) -> usize {
    let dx = to.x - from.x;
    let dy = to.y - from.y;
    let len = dx.hypot(dy);
    let travel = len - stop_before;
    if travel.is_nan() || travel <= 0.0 || !len.is_finite() {
        return 0;
    }
    let res = limits.resolution();
    let (ux, uy) = (dx / len, dy / len);
    let mut c = limits.cell_of(from);
    let step_x: i32 = if ux > 0.0 { 1 } else { -1 };
    let step_y: i32 = if uy > 0.0 { 1 } else { -1 };
    // Distance along the ray to the next vertical / horizontal cell border.
    let corner = limits.cell_corner(c);
    let next_x = if ux > 0.0 { corner.x + res } else { corner.x };
    let next_y = if uy > 0.0 { corner.y + res } else { corner.y };
    let mut t_max_x = if ux != 0.0 {
        (next_x - from.x) / ux
    } else {
        f64::INFINITY
    };
    let mut t_max_y = if uy != 0.0 {
        (next_y - from.y) / uy
    } else {
        f64::INFINITY
    };
    let t_dx = if ux != 0.0 {
        res / ux.abs()
    } else {
        f64::INFINITY
    };
    let t_dy = if uy != 0.0 {
        res / uy.abs()
    } else {
        f64::INFINITY
    };
    let mut n = 0;
    let mut t = 0.0;
    // Bounded by the number of cell borders the segment can cross.
    let max_steps = (2.0 * travel / res) as usize + 4;
    while t < travel && n < max_steps {
        visit(c);
        n += 1;
        if t_max_x < t_max_y {
            t = t_max_x;
            t_max_x += t_dx;
            c.x += step_x;
        } else {
            t = t_max_y;
            t_max_y += t_dy;
            c.y += step_y;
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_aligned_ray_visits_each_cell_once() {
        let l = MapLimits::new(0.1).unwrap();
        let mut cells = Vec::new();
        let n = for_each_cell_on_segment(
            &l,
            Point2::new(0.05, 0.05),
            Point2::new(1.05, 0.05),
            0.0,
            |c| cells.push(c),
        );
        // The end point's cell is included.
        assert_eq!(n, 11);
        for (i, c) in cells.iter().enumerate() {
            assert_eq!(*c, CellIndex::new(i as i32, 0));
        }
    }

    #[test]
    fn diagonal_ray_is_connected_and_stops_early() {
        let l = MapLimits::new(0.04).unwrap();
        let mut cells = Vec::new();
        let to = Point2::new(-1.0, 0.7);
        for_each_cell_on_segment(&l, Point2::new(0.01, 0.01), to, 0.08, |c| cells.push(c));
        for w in cells.windows(2) {
            let d = (w[0].x - w[1].x).abs() + (w[0].y - w[1].y).abs();
            assert_eq!(d, 1, "4-connected");
        }
        let last = l.cell_center(*cells.last().unwrap());
        let remaining = last.distance(to);
        assert!(remaining > 0.08 - 0.04 && remaining < 0.08 + 0.06);
        assert_eq!(cells[0], CellIndex::new(0, 0));
    }

    #[test]
    fn degenerate_segments_visit_nothing() {
        let l = MapLimits::new(0.04).unwrap();
        let p = Point2::new(1.0, 1.0);
        assert_eq!(for_each_cell_on_segment(&l, p, p, 0.0, |_| {}), 0);
        let q = Point2::new(f64::NAN, 1.0);
        assert_eq!(for_each_cell_on_segment(&l, p, q, 0.0, |_| {}), 0);
        assert_eq!(
            for_each_cell_on_segment(&l, p, Point2::new(1.05, 1.0), 0.1, |_| {}),
            0
        );
    }
}
