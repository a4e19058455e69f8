//! The lateral-inhibition map update of Fujiki & Toda (AICS 2016).
//!
//! Each scan's hits at the matched pose are drawn into a blurred hit map `B_t` (a
//! Gaussian blob per hit, overlapping blobs combined by maximum), then the 3 x 3 filter
//! `L` (centre `center_weight`, eight neighbours `neighbor_weight`; the paper's 1 and
//! -1/20) and a clamp to [0, 1] are applied. The paper's equation did not survive, so both
//! readings of it are implemented (`../shared/docs/method.md`):
//!
//! - [`Reading::FilterMap`] (A): `M_t = clamp01(L * (M_{t-1} + B_t))`
//! - [`Reading::FilterHits`] (B): `M_t = clamp01(M_{t-1} + L * B_t)`
//!
//! Either way the filter is evaluated only on the cells the scan's blobs touch (the
//! "window" of this scan), plus `filter_margin` cells around them: the cost of a scan does
//! not depend on the size of the map, and walls out of view keep their value.
//!
//! Free space: cells the beams cross before reaching a hit are marked observed (unknown
//! becomes 0) and lose `miss_decrement`, so a moved object fades out; the last
//! `miss_margin` metres before a hit are spared so that grazing beams do not erode walls.

use super::ray::SegmentCells;
use crate::grid::{CellIndex, MapLimits, ProbabilityGrid, TiledGrid};
use crate::pose::Point2;
use serde::{Deserialize, Serialize};

/// Which reading of the paper's update equation to apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Reading {
    /// (A) filter the map window after adding the blurred hits.
    FilterMap,
    /// (B) filter the blurred hits, then add them (a Mexican-hat increment).
    FilterHits,
}

/// Options of [`LateralInhibition`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LateralInhibitionOptions {
    /// Reading of the update equation. Default (A), chosen by measurement: see the README.
    pub reading: Reading,
    /// Centre weight of L. Paper: 1.
    pub center_weight: f32,
    /// Weight of each of the eight neighbours in L. Paper: -1/20.
    pub neighbor_weight: f32,
    /// Peak value of a hit's blob in `B_t`. Default 0.3: a one-cell line saturates for any
    /// peak above 0.12 (its gain is 0.9), a wall straddling two cells reaches 3x the peak
    /// (gain 0.75), and a uniform patch of noise 1.5x the peak (gain 0.6), which stays
    /// under 0.5 for peaks up to 0.33.
    pub hit_gain: f32,
    /// Standard deviation of a hit's blob, in cells. Default 0.5: in the simulated
    /// one-hour fixed-sensor run (`lislam paper`), 0.7 let walls thicken from 1.7 to 2.1
    /// cells and the heading wander (std 8.5 mrad at 60 min); 0.5 keeps them at 1.3-1.5
    /// cells with a heading std of 1.4 mrad throughout; 0.4 is thinner still but tracks
    /// the hand-carried walk worse.
    pub blur_sigma: f32,
    /// Blob radius in cells (the blob covers `(2r+1)^2` cells). Default 1.
    pub blur_radius: i32,
    /// Cells around the blobs that the filter also runs over, so noise just outside a
    /// wall's blobs is inhibited too. Default 1.
    pub filter_margin: i32,
    /// Probability removed from a cell each time a beam passes through it. Default 0.02.
    pub miss_decrement: f32,
    /// Length (m) before each hit where beams do not clear cells. Default 0.1.
    /// Infinite, no beam clears anything and only the hits are drawn (the map the
    /// final refinement of loop closure matches in).
    pub miss_margin: f64,
}

impl Default for LateralInhibitionOptions {
    fn default() -> Self {
        Self {
            reading: Reading::FilterMap,
            center_weight: 1.0,
            neighbor_weight: -1.0 / 20.0,
            hit_gain: 0.3,
            blur_sigma: 0.5,
            blur_radius: 1,
            filter_margin: 1,
            miss_decrement: 0.02,
            miss_margin: 0.1,
        }
    }
}

/// Applies L at `c` to the field `value` (Fujiki & Toda's 3 x 3 lateral inhibition).
#[inline]
pub fn inhibit_at(
    value: impl Fn(CellIndex) -> f32,
    c: CellIndex,
    center: f32,
    neighbor: f32,
) -> f32 {
    let mut v = [0.0; 9];
    for (k, v) in v.iter_mut().enumerate() {
        *v = value(CellIndex::new(
            c.x + (k % 3) as i32 - 1,
            c.y + (k / 3) as i32 - 1,
        ));
    }
    inhibit_3x3(&v, center, neighbor)
}

/// Applies L to a 3 x 3 neighbourhood given row by row from the bottom (as
/// [`TiledGrid::get_3x3`] gives it): the value L gives its centre.
#[inline]
pub fn inhibit_3x3(v: &[f32; 9], center: f32, neighbor: f32) -> f32 {
    let mut ring = 0.0;
    for (k, x) in v.iter().enumerate() {
        if k != 4 {
            ring += x;
        }
    }
    center * v[4] + neighbor * ring
}

/// `B_t` of a cell outside the current scan's window (any value below the blobs' 0).
const OUTSIDE: f32 = -1.0;

/// The lateral-inhibition updater with its reusable per-scan buffers.
#[derive(Debug, Clone)]
pub struct LateralInhibition {
    options: LateralInhibitionOptions,
    /// `B_t` on the cells of `window` (zero outside the scan's blobs), and
    /// [`OUTSIDE`] on every other cell: one lookup both reads a cell and tells whether
    /// it is in the window yet. Reset after every scan.
    blurred: TiledGrid<f32>,
    window: Vec<CellIndex>,
    blob_cells: usize,
    /// The cells that hold the scan's hits, a cell once for a run of hits in it.
    centres: Vec<CellIndex>,
    /// L's value for each cell of `window`, and whether the cell is outside every blob.
    out: Vec<(f32, bool)>,
    /// Per cell of the window, `B_t` over its 3 x 3 neighbourhood (0 outside the
    /// blobs) and whether it is of the margin only: read by the filter of every grid.
    blob_3x3: Vec<([f32; 9], bool)>,
    /// The free cells of the scan's first `traced` beams, beam after beam (see
    /// [`BEAM_CELLS`]).
    beam_cells: Vec<CellIndex>,
    traced: usize,
}

/// At most this many free cells of a scan are kept for the grids after the first
/// (512 KB; exp1 with loop closure, three grids a scan, 10.89 -> 10.73 G instructions
/// with them kept); the beams beyond are traced again for each grid. A URG-04LX scan of
/// the mines' logs has about 17,000; a UTM-30LX's 1,081 beams, 30 m long, up to
/// 810,000.
const BEAM_CELLS: usize = 1 << 16;

impl LateralInhibition {
    /// An updater with the given options.
    pub fn new(options: LateralInhibitionOptions) -> Self {
        Self {
            options,
            blurred: TiledGrid::new(OUTSIDE),
            window: Vec::new(),
            blob_cells: 0,
            centres: Vec::new(),
            out: Vec::new(),
            blob_3x3: Vec::new(),
            beam_cells: Vec::new(),
            traced: 0,
        }
    }

    /// The options in use.
    pub fn options(&self) -> &LateralInhibitionOptions {
        &self.options
    }

    /// Number of cells the filter ran over in the last scan.
    pub fn last_window_cells(&self) -> usize {
        self.window.len()
    }

    /// Inserts one scan: `origin` is the sensor position and `hits` the beam end points,
    /// both in world coordinates, at the matched pose.
    pub fn insert(&mut self, grid: &mut ProbabilityGrid, origin: Point2, hits: &[Point2]) {
        self.insert_into(std::iter::once(grid), origin, hits);
    }

    /// Inserts one scan into each of `grids` in turn, as [`Self::insert`] into each
    /// would, to the bit: the frontend draws every scan into its active submaps and the
    /// whole run's map. `B_t`, the window it spans and its 3 x 3 neighbourhood at each
    /// cell of the window depend on the hits and the cells' size alone, so they are
    /// drawn and read once for the grids of one resolution, not once a grid (exp1 with
    /// loop closure: 11.72 -> 11.42 G instructions, `valgrind --tool=callgrind`; the
    /// neighbourhoods kept for every grid's filter, 10.97 -> 10.89 G); the free space
    /// and the filter read each grid's own cells.
    pub fn insert_into<'g>(
        &mut self,
        grids: impl IntoIterator<Item = &'g mut ProbabilityGrid>,
        origin: Point2,
        hits: &[Point2],
    ) {
        let mut drawn: Option<MapLimits> = None;
        let mut grids = grids.into_iter().peekable();
        while let Some(grid) = grids.next() {
            let limits = *grid.limits();
            if drawn != Some(limits) {
                if drawn.is_some() {
                    self.clear_blobs();
                }
                // The beams' cells kept only for a next grid of the same cells.
                self.beam_cells.clear();
                self.traced = 0;
                if grids.peek().is_some_and(|g| *g.limits() == limits) {
                    self.trace_beams(&limits, origin, hits);
                }
                self.draw_blobs(&limits, hits);
                drawn = Some(limits);
            }
            self.free_space(grid, &limits, origin, hits);
            self.filter(grid);
        }
        if drawn.is_some() {
            self.clear_blobs();
        }
    }

    /// The free cells of each beam, spared its last `miss_margin` metres, into
    /// `beam_cells`, as many whole beams as [`BEAM_CELLS`] holds (`traced`).
    fn trace_beams(&mut self, limits: &MapLimits, origin: Point2, hits: &[Point2]) {
        for h in hits {
            let beam = SegmentCells::new(limits, origin, *h, self.options.miss_margin);
            let before = self.beam_cells.len();
            self.beam_cells.extend(beam);
            if self.beam_cells.len() > BEAM_CELLS {
                self.beam_cells.truncate(before);
                break;
            }
            self.traced += 1;
        }
    }

    /// Free space along each beam: unknown becomes 0, and a cell loses
    /// `miss_decrement` for each beam through it. The beams traced are read from
    /// `beam_cells`, the rest traced again, in the same order.
    fn free_space(
        &mut self,
        grid: &mut ProbabilityGrid,
        limits: &MapLimits,
        origin: Point2,
        hits: &[Point2],
    ) {
        let o = self.options;
        let update = |v: f32| {
            if v < 0.0 {
                Some(0.0)
            } else if v > 0.0 && o.miss_decrement > 0.0 {
                Some(v - o.miss_decrement)
            } else {
                None
            }
        };
        grid.update_cells(self.beam_cells.iter().copied(), update);
        for h in hits.get(self.traced..).unwrap_or_default() {
            grid.update_cells(SegmentCells::new(limits, origin, *h, o.miss_margin), update);
        }
    }

    /// `B_t` into `blurred`, and the window the filter runs over: the blobs' cells and
    /// the margin around them.
    fn draw_blobs(&mut self, limits: &MapLimits, hits: &[Point2]) {
        let o = self.options;
        // B_t: a blob per hit, combined by maximum.
        self.window.clear();
        let r = o.blur_radius.max(0);
        let inv_two_sigma2 = 1.0 / (2.0 * o.blur_sigma.max(1e-3) * o.blur_sigma.max(1e-3));
        let window = &mut self.window;
        self.centres.clear();
        for h in hits {
            let (gx, gy) = limits.to_grid(*h);
            let centre = CellIndex::new(gx.round() as i32, gy.round() as i32);
            if self.centres.last() != Some(&centre) {
                self.centres.push(centre);
            }
            let lo = CellIndex::new(centre.x - r, centre.y - r);
            self.blurred
                .for_each_in_block_mut(lo, 2 * r + 1, 2 * r + 1, |c, cell| {
                    let ex = (f64::from(c.x) - gx) as f32;
                    let ey = (f64::from(c.y) - gy) as f32;
                    let b = o.hit_gain * (-(ex * ex + ey * ey) * inv_two_sigma2).exp();
                    add_to_window(window, c, cell);
                    if b > *cell {
                        *cell = b;
                    }
                });
        }
        self.blob_cells = window.len();
        // Grow the window by the filter margin (and, for reading B, by the kernel's
        // support, which reaches one cell beyond the blobs). The blobs are the squares
        // of half-width r around the hits' cells, so the grown window is the squares of
        // half-width r + margin around them: one block per cell that holds hits,
        // instead of a ring around every cell of the window.
        let margin = match o.reading {
            Reading::FilterMap => o.filter_margin.max(0),
            Reading::FilterHits => o.filter_margin.max(1),
        };
        if margin > 0 {
            let grown = r + margin;
            for &centre in &self.centres {
                self.blurred.for_each_in_block_mut(
                    CellIndex::new(centre.x - grown, centre.y - grown),
                    2 * grown + 1,
                    2 * grown + 1,
                    |c, cell| add_to_window(window, c, cell),
                );
            }
        }
        self.blob_3x3.clear();
        for &c in &self.window {
            let raw = self.blurred.get_3x3(c);
            // Whether the cell is of the margin only, outside every blob.
            self.blob_3x3.push((raw.map(|v| v.max(0.0)), raw[4] == 0.0));
        }
    }

    /// The filter over the window against `grid`'s cells before this scan, written.
    fn filter(&mut self, grid: &mut ProbabilityGrid) {
        let o = self.options;
        // Evaluate the filter on the window against the old map, then write.
        self.out.clear();
        let (cw, nw) = (o.center_weight, o.neighbor_weight);
        for (&c, &(b, margin_only)) in self.window.iter().zip(&self.blob_3x3) {
            let m = grid.get_3x3_or_zero(c);
            let v = match o.reading {
                Reading::FilterMap => {
                    let mut sum = m;
                    for (s, b) in sum.iter_mut().zip(b) {
                        *s += b;
                    }
                    inhibit_3x3(&sum, cw, nw)
                }
                Reading::FilterHits => m[4] + inhibit_3x3(&b, cw, nw),
            };
            self.out.push((v, margin_only));
        }
        let mut out = self.out.iter();
        grid.update_cells(self.window.iter().copied(), |old| {
            let &(v, margin_only) = out.next()?;
            // A cell of the margin that was unknown and stays at zero is not observed by
            // this scan's hits: leave it unknown.
            if old < 0.0 && v <= 0.0 && margin_only {
                None
            } else {
                Some(v)
            }
        });
    }

    /// `blurred` back to all outside, cell by cell over the window.
    fn clear_blobs(&mut self) {
        self.blurred
            .update_each(self.window.iter().copied(), |_, _| Some(OUTSIDE));
    }
}

/// Adds `c`, whose `B_t` is `cell`, to the window (its `B_t` 0 until a blob raises
/// it), once.
#[inline]
fn add_to_window(window: &mut Vec<CellIndex>, c: CellIndex, cell: &mut f32) {
    if *cell == OUTSIDE {
        *cell = 0.0;
        window.push(c);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridOptions;

    fn field(cells: &[(i32, i32)], v: f32) -> impl Fn(CellIndex) -> f32 + '_ {
        move |c| {
            if cells.contains(&(c.x, c.y)) {
                v
            } else {
                0.0
            }
        }
    }

    #[test]
    fn the_block_filter_is_the_cell_filter() {
        let f = |c: CellIndex| 0.1 * c.x as f32 - 0.03 * (c.y * c.y) as f32 + 0.2;
        let (cw, nw) = (1.0, -1.0 / 20.0);
        for (x, y) in [(0, 0), (3, -2), (-7, 11)] {
            let c = CellIndex::new(x, y);
            let mut v = [0.0; 9];
            for (k, v) in v.iter_mut().enumerate() {
                *v = f(CellIndex::new(
                    x + (k % 3) as i32 - 1,
                    y + (k / 3) as i32 - 1,
                ));
            }
            // The same sums in the same order: equal to the bit.
            assert_eq!(inhibit_3x3(&v, cw, nw), inhibit_at(f, c, cw, nw));
            let mut ring = 0.0;
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if dx != 0 || dy != 0 {
                        ring += f(CellIndex::new(x + dx, y + dy));
                    }
                }
            }
            assert_eq!(inhibit_3x3(&v, cw, nw), cw * f(c) + nw * ring);
        }
    }

    #[test]
    fn filter_gains_match_the_paper() {
        let l = LateralInhibitionOptions::default();
        let (cw, nw) = (l.center_weight, l.neighbor_weight);
        // Uniform area: 1 - 8/20 = 0.6.
        let uniform = |_c: CellIndex| 1.0f32;
        assert!((inhibit_at(uniform, CellIndex::new(0, 0), cw, nw) - 0.6).abs() < 1e-6);
        // One-cell line: 1 - 2/20 = 0.9.
        let line: Vec<(i32, i32)> = (-5..=5).map(|x| (x, 0)).collect();
        let f = field(&line, 1.0);
        assert!((inhibit_at(&f, CellIndex::new(0, 0), cw, nw) - 0.9).abs() < 1e-6);
        // Cells beside the line are pushed down: 0 - 3/20.
        assert!((inhibit_at(&f, CellIndex::new(0, 1), cw, nw) + 0.15).abs() < 1e-6);
        // Isolated point: 1.
        let point = [(0, 0)];
        let f = field(&point, 1.0);
        assert!((inhibit_at(&f, CellIndex::new(0, 0), cw, nw) - 1.0).abs() < 1e-6);
    }

    /// A straight wall at `x` observed many times from the origin with jittered hits.
    fn observe_wall_at(x: f64, reading: Reading, frames: usize) -> ProbabilityGrid {
        let mut grid = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        let mut li = LateralInhibition::new(LateralInhibitionOptions {
            reading,
            ..Default::default()
        });
        let mut seed = 12345u64;
        let mut noise = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.02
        };
        let mut hits = Vec::new();
        for _ in 0..frames {
            hits.clear();
            for k in -40..=40 {
                let y = f64::from(k) * 0.02;
                hits.push(Point2::new(x + noise(), y));
            }
            li.insert(&mut grid, Point2::new(0.0, 0.0), &hits);
        }
        grid
    }

    /// The wall on a cell centre (cell 50 spans 2.00..2.04 m).
    fn observe_wall(reading: Reading, frames: usize) -> ProbabilityGrid {
        observe_wall_at(2.02, reading, frames)
    }

    fn wall_width(grid: &ProbabilityGrid) -> usize {
        // Cells above 0.5 across the wall at y = 0.
        (30..70)
            .filter(|x| grid.get(CellIndex::new(*x, 0)) > 0.5)
            .count()
    }

    #[test]
    fn reading_a_keeps_walls_thin_and_saturated() {
        let g = observe_wall(Reading::FilterMap, 300);
        let w = wall_width(&g);
        assert_eq!(w, 1);
        assert!(g.get(CellIndex::new(50, 0)) > 0.9);
        // A wall on a cell border is at most two cells thick.
        let w = wall_width(&observe_wall_at(2.0, Reading::FilterMap, 300));
        assert!(w <= 2, "border wall width {w}");
        // Free space in front of the wall is observed and free.
        assert_eq!(g.get(CellIndex::new(20, 0)), 0.0);
        // Behind the wall nothing was observed.
        assert_eq!(g.get(CellIndex::new(60, 0)), crate::grid::UNKNOWN);
    }

    #[test]
    fn reading_b_thickens_walls() {
        let a = wall_width(&observe_wall(Reading::FilterMap, 300));
        let b = wall_width(&observe_wall(Reading::FilterHits, 300));
        assert!(b > a, "A {a} vs B {b}");
    }

    #[test]
    fn walls_out_of_view_keep_their_value() {
        let mut g = observe_wall(Reading::FilterMap, 100);
        let before = g.get(CellIndex::new(50, 0));
        let mut li = LateralInhibition::new(LateralInhibitionOptions::default());
        // Now observe only a wall far away, many times.
        let hits: Vec<Point2> = (0..50)
            .map(|k| Point2::new(-3.0, f64::from(k) * 0.02))
            .collect();
        for _ in 0..200 {
            li.insert(&mut g, Point2::new(-1.0, 0.0), &hits);
        }
        assert_eq!(g.get(CellIndex::new(50, 0)), before);
    }

    /// Every cell of `a` and `b` over the box both have drawn into, to the bit.
    fn same_cells(a: &ProbabilityGrid, b: &ProbabilityGrid) -> usize {
        let mut known = 0;
        for y in -120..120 {
            for x in -120..120 {
                let c = CellIndex::new(x, y);
                assert_eq!(a.get(c).to_bits(), b.get(c).to_bits(), "cell {c:?}");
                known += usize::from(a.get(c) >= 0.0);
            }
        }
        known
    }

    #[test]
    fn inserting_into_several_grids_is_inserting_into_each() {
        // Grids with different pasts (one holding a wall, one empty, one frozen into
        // 16-bit cells, one with cells of another size), each scan drawn into all of
        // them at once against each on its own with its own updater.
        const { assert!(120 * 60 * 25 > BEAM_CELLS) };
        let options = LateralInhibitionOptions::default();
        let grids = || {
            let mut frozen = observe_wall(Reading::FilterMap, 20);
            frozen.freeze();
            let coarse = GridOptions { resolution: 0.05 };
            [
                observe_wall(Reading::FilterMap, 20),
                ProbabilityGrid::new(&GridOptions::default()).unwrap(),
                frozen,
                ProbabilityGrid::new(&coarse).unwrap(),
            ]
        };
        let (mut together, mut alone) = (grids(), grids());
        let mut shared = LateralInhibition::new(options);
        let mut own: Vec<LateralInhibition> =
            (0..4).map(|_| LateralInhibition::new(options)).collect();
        for k in 0..30 {
            let t = f64::from(k) * 0.21;
            let origin = Point2::new(0.3 * t.cos(), 0.2 * t.sin());
            let hits: Vec<Point2> = (0..120)
                .map(|i| {
                    let a = f64::from(i) * 0.05 + 0.1 * t;
                    // Every fifth scan sees 60 m: more free cells than are kept
                    // for the grids after the first (`BEAM_CELLS`).
                    let far = if k % 5 == 0 { 60.0 } else { 1.5 };
                    let r = far + 0.4 * (3.0 * a).sin();
                    Point2::new(origin.x + r * a.cos(), origin.y + r * a.sin())
                })
                .collect();
            shared.insert_into(together.iter_mut(), origin, &hits);
            for (grid, li) in alone.iter_mut().zip(&mut own) {
                li.insert(grid, origin, &hits);
            }
        }
        for (a, b) in together.iter().zip(&alone) {
            assert!(same_cells(a, b) > 1000);
        }
    }

    #[test]
    fn window_is_local_to_the_scan() {
        let mut g = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        let mut li = LateralInhibition::new(LateralInhibitionOptions::default());
        let hits: Vec<Point2> = (0..100)
            .map(|k| Point2::new(1.0, f64::from(k) * 0.004))
            .collect();
        li.insert(&mut g, Point2::new(0.0, 0.0), &hits);
        let small = li.last_window_cells();
        // Far-away structure in the map does not enlarge the window.
        let far: Vec<Point2> = (0..100)
            .map(|k| Point2::new(500.0, f64::from(k) * 0.04))
            .collect();
        li.insert(&mut g, Point2::new(499.0, 0.0), &far);
        li.insert(&mut g, Point2::new(0.0, 0.0), &hits);
        assert_eq!(li.last_window_cells(), small);
    }
}
