//! Cell traversal along a beam (Amanatides & Woo, 1987).

use crate::grid::{CellIndex, MapLimits};
use crate::pose::Point2;

/// The cells a segment passes through, in order (Amanatides & Woo's traversal): an
/// iterator, so that a consumer can take a run of cells in one tile with one lookup
/// ([`crate::grid::ProbabilityGrid::update_cells`]).
#[derive(Debug, Clone)]
pub struct SegmentCells {
    c: CellIndex,
    step_x: i32,
    step_y: i32,
    /// Distance along the ray to the next vertical / horizontal cell border.
    t_max_x: f64,
    t_max_y: f64,
    /// Distance along the ray between two vertical / horizontal borders.
    t_dx: f64,
    t_dy: f64,
    /// Distance along the ray at which the current cell was entered.
    t: f64,
    /// Where the walk stops: the segment's length less the part spared.
    travel: f64,
    n: usize,
    /// Bound on the cells visited: the cell borders the segment can cross.
    max_steps: usize,
}

impl SegmentCells {
    /// The cells from `from` towards `to`, stopping `stop_before` metres short of `to`;
    /// none for a segment that is degenerate, not finite or shorter than `stop_before`.
    pub fn new(limits: &MapLimits, from: Point2, to: Point2, stop_before: f64) -> Self {
        let dx = to.x - from.x;
        let dy = to.y - from.y;
        let len = dx.hypot(dy);
        let travel = len - stop_before;
        let c = limits.cell_of(from);
        if travel.is_nan() || travel <= 0.0 || !len.is_finite() {
            return Self {
                c,
                step_x: 0,
                step_y: 0,
                t_max_x: 0.0,
                t_max_y: 0.0,
                t_dx: 0.0,
                t_dy: 0.0,
                t: 0.0,
                travel: 0.0,
                n: 0,
                max_steps: 0,
            };
        }
        let res = limits.resolution();
        let (ux, uy) = (dx / len, dy / len);
        let step_x: i32 = if ux > 0.0 { 1 } else { -1 };
        let step_y: i32 = if uy > 0.0 { 1 } else { -1 };
        let corner = limits.cell_corner(c);
        let next_x = if ux > 0.0 { corner.x + res } else { corner.x };
        let next_y = if uy > 0.0 { corner.y + res } else { corner.y };
        let along = |next: f64, start: f64, u: f64| {
            if u != 0.0 {
                (next - start) / u
            } else {
                f64::INFINITY
            }
        };
        let across = |u: f64| {
            if u != 0.0 {
                res / u.abs()
            } else {
                f64::INFINITY
            }
        };
        Self {
            c,
            step_x,
            step_y,
            t_max_x: along(next_x, from.x, ux),
            t_max_y: along(next_y, from.y, uy),
            t_dx: across(ux),
            t_dy: across(uy),
            t: 0.0,
            travel,
            n: 0,
            max_steps: (2.0 * travel / res) as usize + 4,
        }
    }
}

impl Iterator for SegmentCells {
    type Item = CellIndex;

    #[inline]
    fn next(&mut self) -> Option<CellIndex> {
        if self.t >= self.travel || self.n >= self.max_steps {
            return None;
        }
        let c = self.c;
        self.n += 1;
        if self.t_max_x < self.t_max_y {
            self.t = self.t_max_x;
            self.t_max_x += self.t_dx;
            self.c.x += self.step_x;
        } else {
            self.t = self.t_max_y;
            self.t_max_y += self.t_dy;
            self.c.y += self.step_y;
        }
        Some(c)
    }
}

/// Calls `visit` for every cell the segment from `from` to `to` passes through, in
/// order, stopping `stop_before` metres short of `to` (see [`SegmentCells`]). Returns
/// the number of cells visited. Cost is linear in the segment's length in cells.
pub fn for_each_cell_on_segment(
    limits: &MapLimits,
    from: Point2,
    to: Point2,
    stop_before: f64,
    mut visit: impl FnMut(CellIndex),
) -> usize {
    let mut n = 0;
    for c in SegmentCells::new(limits, from, to, stop_before) {
        visit(c);
        n += 1;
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
