//! Exact, fast search of a scan against a finished submap over a wide window: the loop
//! closure detector.
//!
//! Branch and bound over precomputed max-grids, after Hess et al. (2016, Sect. V-B,
//! Cartographer's fast correlative scan matcher). Level `h` holds, for every cell, the
//! maximum of the map over the `2^h x 2^h` cells starting there, so the score of a
//! candidate translation range at level `h` bounds the score of every translation in
//! it: the search returns exactly the best discretised pose an exhaustive search would,
//! after scoring a small fraction of the candidates. Unlike Cartographer, the coarse
//! levels are stored at a stride (one value, the max, per block of cells): a looser
//! bound, still a bound, in a fraction of the memory (see
//! [`LoopSearchOptions::stride_lag`]). Nor is a child scored over all its points when
//! it cannot win: the scores of its ancestors, kept chunk by chunk of the scan, bound
//! what its points left can add, and most children are cut off a few chunks in
//! (`ChunkBounds`), with the same result.
//!
//! The lateral-inhibition map keeps walls about one cell thick, so the finest level is
//! the map dilated by one cell: a point on a wall scores fully within a cell of it,
//! and the refinement that follows (the frontend's Gauss-Newton) recovers the sub-cell
//! pose.

use crate::grid::{CellIndex, MapLimits, ProbabilityGrid, TiledGrid, TILE_SIZE};
use crate::pose::{normalize_angle, Point2, Pose2};
use crate::scan::far_range;
use serde::{Deserialize, Serialize};

/// Points scored between checks of whether a candidate can still beat the floor.
const CHUNK: usize = 16;

/// Options of the loop-closure search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopSearchOptions {
    /// Number of precomputed levels; the coarsest spans `2^(depth-1)` cells. Default 7
    /// (2.56 m at 4 cm), as Cartographer's default.
    pub depth: u32,
    /// At most this many points of a scan are scored. Default 200.
    pub max_points: usize,
    /// Finest angular step (rad); the step is one cell at the scan's far range, but
    /// never finer than this. Default 0.008: half the cost of 0.004 on the Intel log
    /// for the same loops (the refinement recovers the heading).
    pub min_angular_step: f64,
    /// Level `k` of the max-grids is stored one value per square block of cells
    /// `2^(k - stride_lag)` on a side (at least 1), each the max over the union of
    /// the windows of the cells it stands for: still a bound of every translation in a level-`k` candidate,
    /// only looser, so the search stays exact and the leaves (level 0, always at full
    /// resolution) decide. Memory per submap falls from `depth` full-size grids to
    /// about `stride_lag + 4/3`; a value of `depth` or more keeps every level full.
    /// Default 3: on Acapulco with loop closure and 60-node submaps (`lislam map
    /// --loop-closure --synthetic-odometry`, `/usr/bin/time`) peak memory 866 MB
    /// with full levels, 684 MB at 3, 616 MB at 2, 548 MB at 1, 481 MB at 0, at the
    /// same run time; on
    /// Intel 159 / 126 / 114 MB at full / 3 / 2. The looser bounds cost where most
    /// searches find nothing and must be explored to the end: exp1 with loop closure
    /// (2,202 searches, no loop edge) 31.9 G instructions with full levels, 34.0 G
    /// at 3, 38.3 G at 2 (`valgrind --tool=callgrind`). The trajectories were the
    /// same bit for bit at every value.
    pub stride_lag: u32,
}

impl Default for LoopSearchOptions {
    fn default() -> Self {
        Self {
            depth: 7,
            max_points: 200,
            min_angular_step: 0.008,
            stride_lag: 3,
        }
    }
}

/// The max-grids of one finished submap.
#[derive(Debug, Clone)]
pub struct PrecomputedGrids {
    limits: MapLimits,
    /// The map cell stored at (0, 0).
    origin: CellIndex,
    width: i32,
    height: i32,
    /// Level h: max over the `2^h` square starting at each cell, 0..=255, stored at
    /// a stride (see [`MaxGrid`]).
    levels: Vec<MaxGrid>,
}

/// One level of [`PrecomputedGrids`]: value `(X, Y)` is the max of the level over
/// the `2^shift` square of cells from `(X, Y) << shift`.
#[derive(Debug, Clone)]
struct MaxGrid {
    shift: u32,
    /// Values per row.
    width: usize,
    values: Vec<u8>,
}

/// A rotated scan's cells, as `(x, y)` and as `y * row + x` (`linear`, one per
/// cell) in the grids' full-resolution rows `row` cells long (0: the grids are too
/// large for an `i32` index, and `linear` is not to be read): the two forms
/// [`MaxGrid::sum`] reads.
#[derive(Debug, Clone, Copy)]
struct ScanCells<'a> {
    xy: &'a [(i32, i32)],
    linear: &'a [i32],
    row: i32,
}

impl<'a> ScanCells<'a> {
    /// The chunks of [`CHUNK`] cells, in order.
    fn chunks(self) -> impl Iterator<Item = ScanCells<'a>> {
        let row = self.row;
        self.xy
            .chunks(CHUNK)
            .zip(self.linear.chunks(CHUNK))
            .map(move |(xy, linear)| ScanCells { xy, linear, row })
    }
}

impl MaxGrid {
    /// The sum over `cells`, shifted by `offset`, of this level's values (0 outside
    /// the `size` of the grid; `None`: every shifted cell is known to lie inside it):
    /// the hot loop of the search, one slice and one unsigned range test per point (a
    /// negative coordinate wraps to a large one), the test left out where the scan's
    /// box, shifted, lies inside the grid (exp1: 12.51 -> 12.00 G instructions). On a
    /// full-resolution level (shift 0) with no test to make, the cells' linear indices
    /// are read instead: one addition a point, not two and a multiplication (exp1
    /// 12.00 -> 11.72 G).
    #[inline(always)]
    fn sum(&self, cells: ScanCells<'_>, offset: (i32, i32), size: Option<(u32, u32)>) -> u32 {
        match size {
            None if self.shift == 0 && cells.row != 0 => {
                let off = offset.1.wrapping_mul(cells.row).wrapping_add(offset.0);
                self.sum_linear(cells.linear, off)
            }
            None => self.sum_within::<false>(cells.xy, offset, (0, 0)),
            Some(size) => self.sum_within::<true>(cells.xy, offset, size),
        }
    }

    /// The sum of the values at `linear` indices shifted by `off`, every one known to
    /// lie inside the grid (so the index is in range, whatever the wrapping of its
    /// parts); a whole chunk unrolled, as in [`Self::sum_within`].
    #[inline(always)]
    fn sum_linear(&self, linear: &[i32], off: i32) -> u32 {
        let values = self.values.as_slice();
        let at = |l: &i32| {
            values
                .get(l.wrapping_add(off) as u32 as usize)
                .map_or(0, |v| u32::from(*v))
        };
        match <&[i32; CHUNK]>::try_from(linear) {
            Ok(full) => full.iter().map(at).sum(),
            Err(_) => linear.iter().map(at).sum(),
        }
    }

    /// [`Self::sum`], the range test made or not. Both forms take a whole chunk as an
    /// array, of a length the compiler knows and unrolls (exp1 11.22 -> 11.06 G
    /// instructions; 16 points a chunk cost least: 11.30 G with 8, 11.31 G with 32).
    #[inline(always)]
    fn sum_within<const TEST: bool>(
        &self,
        cells: &[(i32, i32)],
        offset: (i32, i32),
        size: (u32, u32),
    ) -> u32 {
        let ((dx, dy), (w, h)) = (offset, size);
        let (values, shift, width) = (self.values.as_slice(), self.shift, self.width);
        let at = |&(x, y): &(i32, i32)| {
            let (x, y) = ((x + dx) as u32, (y + dy) as u32);
            if !TEST || (x < w && y < h) {
                values
                    .get((y >> shift) as usize * width + (x >> shift) as usize)
                    .map_or(0, |v| u32::from(*v))
            } else {
                0
            }
        };
        match <&[(i32, i32); CHUNK]>::try_from(cells) {
            Ok(full) => full.iter().map(at).sum(),
            Err(_) => cells.iter().map(at).sum(),
        }
    }
}

/// `dst[i] = max(dst[i], src[i])` over the shorter of the two.
fn max_into(dst: &mut [u8], src: &[u8]) {
    let n = dst.len().min(src.len());
    for (d, s) in dst[..n].iter_mut().zip(&src[..n]) {
        *d = (*d).max(*s);
    }
}

impl MaxGrid {
    /// Max-pools a full-resolution level of `w` x `h` cells by `2^shift`.
    fn pooled(full: &[u8], w: usize, h: usize, shift: u32) -> Self {
        if shift == 0 {
            return Self {
                shift,
                width: w,
                values: full.to_vec(),
            };
        }
        let s = 1usize << shift;
        let (pw, ph) = (w.div_ceil(s), h.div_ceil(s));
        let mut values = vec![0u8; pw * ph];
        // The rows of a block row folded into one first (whole rows, vector code),
        // then that row pooled across.
        let mut folded = vec![0u8; w];
        for (dst, rows) in values.chunks_exact_mut(pw).zip(full.chunks(w * s)) {
            folded.fill(0);
            for row in rows.chunks_exact(w) {
                max_into(&mut folded, row);
            }
            for (d, block) in dst.iter_mut().zip(folded.chunks(s)) {
                *d = block.iter().copied().max().unwrap_or(0);
            }
        }
        Self {
            shift,
            width: pw,
            values,
        }
    }
}

impl PrecomputedGrids {
    /// Precomputes `depth` levels over the observed part of `grid`; `None` for an empty
    /// map.
    pub fn new(grid: &ProbabilityGrid, depth: u32, stride_lag: u32) -> Option<Self> {
        Self::coarsened(grid, 0, depth, stride_lag, None)
    }

    /// [`Self::new`] with the depth and stride of `options`: the grids a search with
    /// those options reads.
    pub fn for_search(grid: &ProbabilityGrid, options: &LoopSearchOptions) -> Option<Self> {
        Self::new(grid, options.depth, options.stride_lag)
    }

    /// As [`Self::new`], over the map max-pooled to cells `2^level` times larger (a
    /// wide search then costs about `8^level` times less: a quarter of the
    /// translations, half the headings at each level; the refinement that follows on
    /// the full map recovers the detail), and only over `region` (lower-left and
    /// upper-right corners, world frame) if given, so that the cost follows the
    /// window searched, not the size of the map. `None` when nothing observed lies in
    /// it. Level `k` is stored at a stride of `2^(k - stride_lag)` cells (see
    /// [`LoopSearchOptions::stride_lag`]).
    pub fn coarsened(
        grid: &ProbabilityGrid,
        level: u32,
        depth: u32,
        stride_lag: u32,
        region: Option<(Point2, Point2)>,
    ) -> Option<Self> {
        let level = level.min(8);
        let depth = depth.clamp(1, 12);
        let (mut fine_lo, mut fine_hi) = grid.known_bounds()?;
        if let Some((a, b)) = region {
            let (a, b) = (grid.limits().cell_of(a), grid.limits().cell_of(b));
            fine_lo = CellIndex::new(fine_lo.x.max(a.x), fine_lo.y.max(a.y));
            fine_hi = CellIndex::new(fine_hi.x.min(b.x), fine_hi.y.min(b.y));
            if fine_lo.x > fine_hi.x || fine_lo.y > fine_hi.y {
                return None;
            }
        }
        let coarse = |c: CellIndex| CellIndex::new(c.x >> level, c.y >> level);
        let (lo, hi) = (coarse(fine_lo), coarse(fine_hi));
        // Pad below by the widest window, so that windows starting left of the data
        // still see it, and by the dilation on both sides.
        let pad = (1i32 << (depth - 1)) + 1;
        let origin = CellIndex::new(lo.x - pad, lo.y - pad);
        let width = hi.x - lo.x + 1 + pad + 1;
        let height = hi.y - lo.y + 1 + pad + 1;
        let (w, h) = (width as usize, height as usize);
        // The map's tiles, cell by cell, each positive cell into the coarse cell over
        // it (max, quantised: rounding is monotonic, so the max of the quantised is
        // the quantised max); reading the tiles is several times faster than a
        // lookup per cell, and this runs once per finished submap.
        let mut base = vec![0u8; w * h];
        for (t, cells) in grid.tiles() {
            let first = TiledGrid::<f32>::tile_origin(t);
            for k in 0..cells.len() {
                let v = cells.get(k);
                if v <= 0.0 {
                    continue;
                }
                let (dx, dy) = (k as i32 % TILE_SIZE, k as i32 / TILE_SIZE);
                let x = ((first.x + dx) >> level) - origin.x;
                let y = ((first.y + dy) >> level) - origin.y;
                if (0..width).contains(&x) && (0..height).contains(&y) {
                    let q = (v * 255.0).round() as u8;
                    if let Some(b) = base.get_mut(y as usize * w + x as usize) {
                        *b = (*b).max(q);
                    }
                }
            }
        }
        // Dilate by one cell (3 x 3 max), as a row pass then a column pass.
        // Whole-row shifted maxima, which the compiler turns into vector code.
        let mut rows = base.clone();
        for (src, dst) in base.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
            max_into(dst, src.get(1..).unwrap_or_default());
            max_into(dst.get_mut(1..).unwrap_or_default(), src);
        }
        let mut level0 = vec![0u8; w * h];
        for y in 0..h {
            let (a, b) = (y.saturating_sub(1), (y + 2).min(h));
            for yy in a..b {
                let (src, dst) = (&rows[yy * w..(yy + 1) * w], &mut level0[y * w..(y + 1) * w]);
                for (d, s) in dst.iter_mut().zip(src) {
                    *d = (*d).max(*s);
                }
            }
        }
        // Level k: the max of four level-(k-1) windows offset by half its width (0
        // beyond the grid), computed at full resolution a level at a time and kept
        // pooled to its stride.
        let shift = |k: u32| k.saturating_sub(stride_lag);
        let mut levels = Vec::with_capacity(depth as usize);
        levels.push(MaxGrid::pooled(&level0, w, h, 0));
        let mut prev = level0;
        let mut next = vec![0u8; w * h];
        for k in 1..depth {
            let off = 1usize << (k - 1);
            next.copy_from_slice(&prev);
            for y in 0..h {
                let row = y * w..(y + 1) * w;
                let below = (y + off < h).then(|| (y + off) * w..(y + off + 1) * w);
                let dst = &mut next[row.clone()];
                max_into(dst, prev[row].get(off..).unwrap_or_default());
                if let Some(below) = below {
                    let src = &prev[below];
                    max_into(dst, src);
                    max_into(dst, src.get(off..).unwrap_or_default());
                }
            }
            levels.push(MaxGrid::pooled(&next, w, h, shift(k)));
            std::mem::swap(&mut prev, &mut next);
        }
        Some(Self {
            limits: grid.limits().coarser(level),
            origin,
            width,
            height,
            levels,
        })
    }

    /// Bytes held.
    pub fn memory_bytes(&self) -> usize {
        self.levels.iter().map(|l| l.values.len()).sum()
    }

    /// Number of levels.
    pub fn depth(&self) -> u32 {
        self.levels.len() as u32
    }
}

/// A search window around a pose estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchWindow {
    /// Half-width in x and y (m).
    pub linear: f64,
    /// Half-width in heading (rad).
    pub angular: f64,
}

/// The best pose the search found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopCandidate {
    /// `submap_from_robot` (in the submap grid's frame).
    pub pose: Pose2,
    /// Mean over the points of the (dilated) map value they land on, 0..1.
    pub score: f32,
    /// The score of a pose at least `exclusion` away from `pose` (any heading) that
    /// reaches `floor` times `score`, if there is one (the first the search meets, not
    /// necessarily the best): a second place that fits nearly as well (the next door
    /// along a corridor) makes the match ambiguous.
    pub runner_up: Option<f32>,
}

/// How the search judges ambiguity (see [`LoopCandidate::runner_up`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ambiguity {
    /// Distance from the best pose beyond which another pose counts as a different
    /// place (m).
    pub exclusion: f64,
    /// Fraction of the best score a different place must reach to be reported.
    pub floor: f32,
}

/// What a branch-and-bound descent looks for.
#[derive(Debug, Clone, Copy)]
struct Goal {
    /// Half-width of the window (cells): offsets beyond it are not poses to try.
    nl: i32,
    /// A square (centre dx, dy and half-width, in cells) whose leaves do not count.
    exclude: Option<(i32, i32, i32)>,
    /// Stop at the first leaf above the floor (enough to know that one exists).
    first: bool,
}

#[derive(Debug, Clone, Copy)]
struct Candidate {
    rotation: usize,
    dx: i32,
    dy: i32,
    score: u32,
    /// Which of its level's slots in [`ChunkBounds`] holds its bounds (a child's; a
    /// candidate of the coarsest level has none stored).
    slot: usize,
}

/// Bounds, per chunk of [`CHUNK`] points, of the leaves under the candidates on the
/// path of a descent. A leaf under a candidate scores, at each point, no more than the
/// candidate's max-grid value there, so over a chunk no more than the candidate's sum
/// over it, and no more than the least such sum of any candidate on the path. A child
/// whose points scored so far, plus these bounds of the chunks left, cannot beat the
/// floor holds no leaf that can, and is cut off, usually a few chunks in: sharper than
/// 255 a point left, and as cheap.
#[derive(Debug, Clone, Default)]
struct ChunkBounds {
    /// Chunks per candidate.
    chunks: usize,
    /// The coarsest level.
    top: usize,
    /// For level `l` and slot `s` (the four children of the candidate being expanded
    /// at `l + 1`; slot 0 of the coarsest level is the coarsest candidate being
    /// expanded), `chunks` bounds from `(l * 4 + s) * chunks`.
    sums: Vec<u32>,
}

impl ChunkBounds {
    /// Room for `n` points a candidate and levels `0..=top`.
    fn reset(&mut self, n: usize, top: usize) {
        self.chunks = n.div_ceil(CHUNK);
        self.top = top;
        self.sums.clear();
        self.sums.resize((top + 1) * 4 * self.chunks, 0);
    }

    /// Where the bounds of `slot` at `level` start.
    fn start(&self, level: usize, slot: usize) -> usize {
        (level * 4 + slot) * self.chunks
    }
}

/// The branch-and-bound searcher, with reusable buffers.
#[derive(Debug, Clone, Default)]
pub struct BranchAndBound {
    options: LoopSearchOptions,
    points: Vec<Point2>,
    ranges: Vec<f64>,
    /// Discretised scans: `count` cells per rotation.
    cells: Vec<(i32, i32)>,
    /// The same cells as `y * row + x` (see [`ScanCells`]).
    linear: Vec<i32>,
    /// The same cells on the coarsest level, shifted by the window's half-width:
    /// `((y - nl) >> s) * w + ((x - nl) >> s)` for that level's stride `2^s` and row
    /// length `w`; empty where that level is not stored at a stride or not indexed
    /// (see [`Self::score_coarsest`]).
    coarsest: Vec<i32>,
    /// The rows' length for `linear`, 0 where it is not to be read.
    row: i32,
    /// Each rotation's box of cells: lowest and highest x, lowest and highest y.
    boxes: Vec<[i32; 4]>,
    angles: Vec<f64>,
    /// The candidates of the coarsest level.
    initial: Vec<Candidate>,
    /// The per-chunk bounds of a descent's path, kept between searches for their room.
    bounds: ChunkBounds,
    /// What [`Self::runner_up`] needs of the last [`Self::best`] that found something.
    last: Option<Last>,
}

/// The last search's best pose and what its second descent reads: the coarsest
/// candidates in `initial`, scored down to the floor the ambiguity share allows.
#[derive(Debug, Clone, Copy)]
struct Last {
    /// The address of the grids searched, only compared: the second descent must read
    /// the same ones.
    grids: usize,
    best: Candidate,
    nl: i32,
    ambiguity: Ambiguity,
}

impl BranchAndBound {
    /// A searcher with the given options.
    pub fn new(options: LoopSearchOptions) -> Self {
        Self {
            options,
            ..Self::default()
        }
    }

    /// Finds the best pose of `points` (robot frame) in `grids` within `window` of
    /// `center` (`submap_from_robot`), if its score reaches `min_score`, and with
    /// `ambiguity` its runner-up: [`Self::best`] then [`Self::runner_up`].
    pub fn search(
        &mut self,
        grids: &PrecomputedGrids,
        points: &[Point2],
        center: Pose2,
        window: SearchWindow,
        min_score: f32,
        ambiguity: Option<Ambiguity>,
    ) -> Option<LoopCandidate> {
        let best = self.best(grids, points, center, window, min_score, ambiguity)?;
        Some(LoopCandidate {
            runner_up: self.runner_up(grids),
            ..best
        })
    }

    /// [`Self::search`] without the runner-up (`runner_up` is `None`): the first of
    /// its two descents. With `ambiguity`, [`Self::runner_up`] called next on the same
    /// `grids` gives the runner-up [`Self::search`] would have: a caller that has
    /// cheaper checks to make of the best pose first (the loop closure's refinement)
    /// makes the second descent, about a third of the search's cost where most
    /// searches find something, only for the candidates that pass them.
    pub fn best(
        &mut self,
        grids: &PrecomputedGrids,
        points: &[Point2],
        center: Pose2,
        window: SearchWindow,
        min_score: f32,
        ambiguity: Option<Ambiguity>,
    ) -> Option<LoopCandidate> {
        self.last = None;
        let stride = points.len().div_ceil(self.options.max_points.max(1)).max(1);
        self.points.clear();
        self.points.extend(points.iter().step_by(stride).copied());
        let n = self.points.len();
        if n == 0 {
            return None;
        }
        let res = grids.limits.resolution();
        let far = far_range(&self.points, &mut self.ranges)?.max(res);
        let step = (1.0 - res * res / (2.0 * far * far))
            .clamp(-1.0, 1.0)
            .acos()
            .max(self.options.min_angular_step);
        let na = (window.angular.max(0.0) / step).ceil() as i32;
        self.angles.clear();
        self.cells.clear();
        self.linear.clear();
        self.boxes.clear();
        // Linear indices only where every cell of the grids has one.
        let indexed = i32::try_from(i64::from(grids.width) * i64::from(grids.height)).is_ok();
        let row = if indexed { grids.width } else { 0 };
        self.row = row;
        for ia in -na..=na {
            let theta = normalize_angle(center.theta + f64::from(ia) * step);
            self.angles.push(theta);
            let pose = Pose2::new(center.x, center.y, theta);
            let mut b = [i32::MAX, i32::MIN, i32::MAX, i32::MIN];
            for p in &self.points {
                let c = grids.limits.cell_of(pose.transform(*p));
                let (x, y) = (c.x - grids.origin.x, c.y - grids.origin.y);
                b = [b[0].min(x), b[1].max(x), b[2].min(y), b[3].max(y)];
                self.cells.push((x, y));
                self.linear.push(y.wrapping_mul(row).wrapping_add(x));
            }
            self.boxes.push(b);
        }
        let nl = (window.linear.max(0.0) / res).ceil() as i32;
        let top = grids.depth() as usize - 1;
        let width = 1i32 << top;
        self.index_coarsest(grids, top, nl);
        let threshold = (min_score.clamp(0.0, 1.0) * 255.0 * n as f32).ceil() as u32;
        // No descent expands a candidate at or below this: the first's floor is the
        // threshold, the ambiguity descent's a share of a best above it.
        let share = ambiguity.map_or(1.0, |a| a.floor.clamp(0.0, 1.0));
        let never = ((share * threshold as f32) as u32).min(threshold.saturating_sub(1));
        let mut initial = std::mem::take(&mut self.initial);
        initial.clear();
        for rotation in 0..self.angles.len() {
            let mut dy = -nl;
            while dy <= nl {
                let mut dx = -nl;
                while dx <= nl {
                    let score = self.score_coarsest(grids, rotation, (dx, dy), top, nl, never);
                    initial.push(Candidate {
                        rotation,
                        dx,
                        dy,
                        score,
                        slot: 0,
                    });
                    dx += width;
                }
                dy += width;
            }
        }
        // The centre, `center` itself, is one of the leaves, so the best scores at least
        // what it does: starting the floor there instead of at the threshold cuts, from
        // the first, every branch that cannot reach it, and changes nothing else (the
        // best leaf and its ties lie under branches above both floors, met in the same
        // order). It pays where the estimate is already near the place, as on a dense
        // log's revisits: the emulated full Intel log's first 3,000 scans (README, "The
        // branch and bound's floor starts at the estimate's own score") 97.07 -> 92.15 G
        // instructions, exp1 16.05 -> 15.77 G.
        let centre = self.score(grids, na as usize, 0, 0, 0, 0);
        let floor = threshold.saturating_sub(1).max(centre.saturating_sub(1));
        let mut bounds = std::mem::take(&mut self.bounds);
        bounds.reset(n, top);
        let best = self.branch(
            grids,
            &mut bounds,
            &mut initial,
            top,
            floor,
            Goal {
                nl,
                exclude: None,
                first: false,
            },
        );
        self.initial = initial;
        self.bounds = bounds;
        let best = best?;
        let theta = self.angles.get(best.rotation).copied()?;
        self.last = ambiguity.map(|ambiguity| Last {
            grids: std::ptr::from_ref(grids) as usize,
            best,
            nl,
            ambiguity,
        });
        Some(LoopCandidate {
            pose: Pose2::new(
                center.x + f64::from(best.dx) * res,
                center.y + f64::from(best.dy) * res,
                theta,
            ),
            score: best.score as f32 / (255.0 * n as f32),
            runner_up: None,
        })
    }

    /// The runner-up (see [`LoopCandidate::runner_up`]) of the pose the last
    /// [`Self::best`] found in `grids` with an ambiguity given: the second descent,
    /// over the coarsest candidates that search scored. `None` also when that search
    /// found nothing, had no ambiguity, was on other grids (told apart by address, so
    /// ask before the grids searched can change), or was already asked.
    pub fn runner_up(&mut self, grids: &PrecomputedGrids) -> Option<f32> {
        let last = self.last.take()?;
        if last.grids != std::ptr::from_ref(grids) as usize {
            return None;
        }
        let (n, res) = (self.points.len(), grids.limits.resolution());
        let top = grids.depth() as usize - 1;
        let a = last.ambiguity;
        let floor = (a.floor.clamp(0.0, 1.0) * last.best.score as f32) as u32;
        let radius = (a.exclusion / res).ceil() as i32;
        let mut initial = std::mem::take(&mut self.initial);
        let mut bounds = std::mem::take(&mut self.bounds);
        // The second descent sorts the candidates again: a total order, so the first
        // one's sorting changes nothing.
        let found = self.branch(
            grids,
            &mut bounds,
            &mut initial,
            top,
            floor,
            Goal {
                nl: last.nl,
                exclude: Some((last.best.dx, last.best.dy, radius)),
                first: true,
            },
        );
        self.initial = initial;
        self.bounds = bounds;
        found.map(|c| c.score as f32 / (255.0 * n as f32))
    }

    /// The scan's cells at `rotation` and the level-`level` max-grid: what a score
    /// reads.
    fn rotated<'a>(
        &'a self,
        grids: &'a PrecomputedGrids,
        rotation: usize,
        level: usize,
    ) -> Option<(ScanCells<'a>, &'a MaxGrid)> {
        let n = self.points.len();
        let span = rotation * n..(rotation + 1) * n;
        Some((
            ScanCells {
                xy: self.cells.get(span.clone())?,
                linear: self.linear.get(span)?,
                row: self.row,
            },
            grids.levels.get(level)?,
        ))
    }

    /// The grid's size for [`MaxGrid::sum`]'s range test of the scan at `rotation`
    /// shifted by (`dx`, `dy`) cells, `None` where its box, shifted, lies inside the
    /// grid and no cell needs the test.
    #[inline]
    fn range_test(
        &self,
        grids: &PrecomputedGrids,
        rotation: usize,
        dx: i32,
        dy: i32,
    ) -> Option<(u32, u32)> {
        let inside = self.boxes.get(rotation).is_some_and(|b| {
            let (x0, x1) = (
                i64::from(b[0]) + i64::from(dx),
                i64::from(b[1]) + i64::from(dx),
            );
            let (y0, y1) = (
                i64::from(b[2]) + i64::from(dy),
                i64::from(b[3]) + i64::from(dy),
            );
            x0 >= 0 && y0 >= 0 && x1 < i64::from(grids.width) && y1 < i64::from(grids.height)
        });
        (!inside).then_some((grids.width as u32, grids.height as u32))
    }

    /// Fills `coarsest` for a search of half-width `nl` cells whose coarsest level is
    /// `top`.
    fn index_coarsest(&mut self, grids: &PrecomputedGrids, top: usize, nl: i32) {
        self.coarsest.clear();
        let Some(g) = grids.levels.get(top) else {
            return;
        };
        let Ok(w) = i32::try_from(g.width) else {
            return;
        };
        if g.shift == 0 || self.row == 0 {
            return;
        }
        let s = g.shift;
        self.coarsest.extend(self.cells.iter().map(|&(x, y)| {
            (y.wrapping_sub(nl) >> s)
                .wrapping_mul(w)
                .wrapping_add(x.wrapping_sub(nl) >> s)
        }));
    }

    /// [`Self::score`] of a coarsest candidate, whose offset is `-nl` plus a multiple
    /// of the level's span `2^top` on each axis (as the search enumerates them): there
    /// `(x + dx) >> s` is `((x - nl) >> s)` plus `(dx + nl) >> s` exactly, for the
    /// span is a multiple of the stride, so where the scan lies inside the grid each
    /// point's value is one addition from `coarsest` away. The same value as
    /// [`Self::score`], checked in `the_descent_finds_the_exhaustive_best`.
    fn score_coarsest(
        &self,
        grids: &PrecomputedGrids,
        rotation: usize,
        (dx, dy): (i32, i32),
        top: usize,
        nl: i32,
        floor: u32,
    ) -> u32 {
        let n = self.points.len();
        let (Some(g), Some(cells)) = (
            grids.levels.get(top),
            self.coarsest.get(rotation * n..(rotation + 1) * n),
        ) else {
            return self.score(grids, rotation, dx, dy, top, floor);
        };
        if self.range_test(grids, rotation, dx, dy).is_some() {
            return self.score(grids, rotation, dx, dy, top, floor);
        }
        let w = g.width as i32;
        let off = ((dy + nl) >> g.shift)
            .wrapping_mul(w)
            .wrapping_add((dx + nl) >> g.shift);
        let sums = cells
            .chunks(CHUNK)
            .map(|chunk| (chunk.len(), g.sum_linear(chunk, off)));
        sum_above(n, floor, sums)
    }

    /// The sum over the scan at `rotation`, shifted by (`dx`, `dy`) cells, of the
    /// level-`level` max-grid (0 outside it) when that exceeds `floor`; otherwise some
    /// value at most `floor`, found as soon as the points left, each worth at most 255,
    /// cannot lift the sum above it (0: the exact sum). A candidate at or below the
    /// floor is never expanded, so its exact score does not matter, and most
    /// candidates of a search are below it.
    fn score(
        &self,
        grids: &PrecomputedGrids,
        rotation: usize,
        dx: i32,
        dy: i32,
        level: usize,
        floor: u32,
    ) -> u32 {
        let n = self.points.len();
        let Some((cells, grid)) = self.rotated(grids, rotation, level) else {
            return 0;
        };
        let size = self.range_test(grids, rotation, dx, dy);
        let sums = cells
            .chunks()
            .map(|chunk| (chunk.xy.len(), grid.sum(chunk, (dx, dy), size)));
        sum_above(n, floor, sums)
    }

    /// [`Self::score`] of a child under a parent whose chunk bounds are `parent` (see
    /// [`ChunkBounds`]); the child's own (its sum over each chunk, or the parent's
    /// bound if lower) go to `out`. The child's score, as [`Self::score`] with floor 0
    /// gives it, when a leaf under it may beat `floor`; otherwise some value at most
    /// `floor`, found as soon as the points scored plus the parent's bounds of the
    /// chunks left cannot exceed it. Cutting such a child changes nothing but the
    /// work: the descent would find nothing above the floor under it, and the children
    /// it keeps have the scores, and so the order, they had.
    fn score_within(
        &self,
        grids: &PrecomputedGrids,
        child: (usize, i32, i32),
        level: usize,
        floor: u32,
        parent: &[u32],
        out: &mut [u32],
    ) -> u32 {
        let (rotation, dx, dy) = child;
        let Some((cells, grid)) = self.rotated(grids, rotation, level) else {
            return 0;
        };
        let size = self.range_test(grids, rotation, dx, dy);
        let mut left: u32 = parent.iter().sum();
        let (mut sum, mut bounded) = (0u32, 0u32);
        for ((chunk, bound), own) in cells.chunks().zip(parent).zip(out.iter_mut()) {
            left -= bound;
            let s = grid.sum(chunk, (dx, dy), size);
            *own = s.min(*bound);
            sum += s;
            bounded += *own;
            if bounded + left <= floor {
                return sum.min(floor);
            }
        }
        sum
    }

    /// The chunk sums (see [`ChunkBounds`]) of the scan at `rotation` shifted by
    /// (`dx`, `dy`) cells on the level-`level` max-grid, into `out`: the bounds of a
    /// coarsest candidate about to be expanded.
    fn chunk_sums(
        &self,
        grids: &PrecomputedGrids,
        candidate: (usize, i32, i32),
        level: usize,
        out: &mut [u32],
    ) {
        let (rotation, dx, dy) = candidate;
        out.fill(0);
        let Some((cells, grid)) = self.rotated(grids, rotation, level) else {
            return;
        };
        let size = self.range_test(grids, rotation, dx, dy);
        for (chunk, own) in cells.chunks().zip(out.iter_mut()) {
            *own = grid.sum(chunk, (dx, dy), size);
        }
    }

    /// Depth-first branch and bound: the best leaf scoring above `floor` (see
    /// [`Goal`]), the bounds of the candidates on the path in `bounds`.
    fn branch(
        &self,
        grids: &PrecomputedGrids,
        bounds: &mut ChunkBounds,
        candidates: &mut [Candidate],
        level: usize,
        mut floor: u32,
        goal: Goal,
    ) -> Option<Candidate> {
        // Only those above the floor are ever looked at (it only rises): most of a
        // search's coarsest candidates are not, and need no sorting.
        let mut above = 0;
        for k in 0..candidates.len() {
            if candidates.get(k).is_some_and(|c| c.score > floor) {
                candidates.swap(above, k);
                above += 1;
            }
        }
        let candidates = candidates.get_mut(..above).unwrap_or_default();
        // Highest first; ties to the candidate nearest the centre, so that the result
        // does not depend on the order of enumeration. The later keys are compared
        // only on a tie (`then_with`; exp1 11.25 -> 11.22 G instructions).
        candidates.sort_unstable_by(|a, b| {
            b.score
                .cmp(&a.score)
                .then_with(|| (a.dx.abs() + a.dy.abs()).cmp(&(b.dx.abs() + b.dy.abs())))
                .then_with(|| a.rotation.cmp(&b.rotation))
                .then_with(|| (a.dy, a.dx).cmp(&(b.dy, b.dx)))
        });
        let mut best = None;
        for c in candidates.iter() {
            if c.score <= floor {
                break;
            }
            if level == 0 {
                let excluded = goal
                    .exclude
                    .is_some_and(|(x, y, r)| (c.dx - x).abs() <= r && (c.dy - y).abs() <= r);
                if excluded {
                    continue;
                }
                return Some(*c);
            }
            // This candidate's bounds: stored when it was scored as a child, or summed
            // now for a coarsest one. The slots of the level below lie before them.
            let chunks = bounds.chunks;
            let coarsest = level == bounds.top;
            let own = bounds.start(level, if coarsest { 0 } else { c.slot });
            let first = bounds.start(level, 0);
            let (below, here) = bounds.sums.split_at_mut(first);
            let parent = here
                .get_mut(own - below.len()..own - below.len() + chunks)
                .unwrap_or_default();
            if coarsest {
                self.chunk_sums(grids, (c.rotation, c.dx, c.dy), level, parent);
            }
            let parent = &*parent;
            // The four children on the stack: this runs millions of times a search.
            let half = 1i32 << (level - 1);
            let mut children = [*c; 4];
            let mut count = 0;
            for (ox, oy) in [(0, 0), (half, 0), (0, half), (half, half)] {
                let (dx, dy) = (c.dx + ox, c.dy + oy);
                if dx > goal.nl || dy > goal.nl {
                    continue;
                }
                let start = ((level - 1) * 4 + count) * chunks;
                let out = below.get_mut(start..start + chunks);
                if let (Some(slot), Some(out)) = (children.get_mut(count), out) {
                    let child = (c.rotation, dx, dy);
                    *slot = Candidate {
                        rotation: c.rotation,
                        dx,
                        dy,
                        score: self.score_within(grids, child, level - 1, floor, parent, out),
                        slot: count,
                    };
                    count += 1;
                }
            }
            let children = children.get_mut(..count).unwrap_or_default();
            if let Some(b) = self.branch(grids, bounds, children, level - 1, floor, goal) {
                if goal.first {
                    return Some(b);
                }
                floor = b.score;
                best = Some(b);
            }
        }
        best
    }

    /// The exhaustive search over the same discretisation, for tests of exactness.
    #[cfg(test)]
    fn brute_force(&self, grids: &PrecomputedGrids, nl: i32) -> (u32, usize) {
        let mut best = (0, 0);
        let mut count = 0;
        for r in 0..self.angles.len() {
            for dy in -nl..=nl {
                for dx in -nl..=nl {
                    count += 1;
                    best = best.max((self.score(grids, r, dx, dy, 0, 0), 0));
                }
            }
        }
        (best.0, count)
    }
}

/// The sum of a scan's `n` points over their chunks, `sums` giving each chunk's length
/// and sum in order, made lazily: given up as soon as the points left, each worth at
/// most 255, cannot lift it above `floor`, and then some value at most `floor`. The
/// shared bound of [`BranchAndBound::score`] and its coarsest-level form.
#[inline(always)]
fn sum_above(n: usize, floor: u32, sums: impl Iterator<Item = (usize, u32)>) -> u32 {
    let mut sum = 0u32;
    let mut left = n as u32;
    for (len, chunk_sum) in sums {
        left -= len as u32;
        sum += chunk_sum;
        if sum + 255 * left <= floor {
            return sum.min(floor);
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridOptions;

    use crate::test_world::floor as walls;
    use crate::test_world::ray;

    /// Robot-frame points seen from `pose`, 360 beams.
    fn scan(walls: &[(Point2, Point2)], pose: Pose2) -> Vec<Point2> {
        (0..360)
            .filter_map(|i| {
                let a = f64::from(i) * std::f64::consts::TAU / 360.0;
                let r = ray(walls, pose.translation(), pose.theta + a)?;
                (r < 12.0).then(|| Point2::new(r * a.cos(), r * a.sin()))
            })
            .collect()
    }

    fn map_of(walls: &[(Point2, Point2)]) -> ProbabilityGrid {
        let mut g = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        let l = *g.limits();
        for x in -5..260 {
            for y in -5..185 {
                g.set(CellIndex::new(x, y), 0.0);
            }
        }
        for (p, q) in walls {
            let steps = (p.distance(*q) / 0.01).ceil() as i32;
            for s in 0..=steps {
                let t = f64::from(s) / f64::from(steps);
                g.set(
                    l.cell_of(Point2::new(p.x + t * (q.x - p.x), p.y + t * (q.y - p.y))),
                    1.0,
                );
            }
        }
        g
    }

    /// The search from 2 m and 0.3 rad off the truth: the truth and what it found.
    fn search_known_offset(grids: &PrecomputedGrids) -> (Pose2, LoopCandidate) {
        let w = walls();
        let truth = Pose2::new(5.2, 1.4, 0.4);
        let points = scan(&w, truth);
        let guess = Pose2::new(truth.x - 1.7, truth.y + 1.1, truth.theta - 0.3);
        let mut bnb = BranchAndBound::new(LoopSearchOptions::default());
        let window = SearchWindow {
            linear: 2.5,
            angular: 0.5,
        };
        let found = bnb
            .search(grids, &points, guess, window, 0.6, None)
            .unwrap();
        (truth, found)
    }

    #[test]
    fn finds_a_known_offset() {
        let grids = PrecomputedGrids::new(&map_of(&walls()), 7, 2).unwrap();
        let (truth, found) = search_known_offset(&grids);
        assert!(
            found.pose.translation().distance(truth.translation()) < 0.1,
            "{found:?}"
        );
        assert!(
            normalize_angle(found.pose.theta - truth.theta).abs() < 0.02,
            "{found:?}"
        );
        assert!(found.score > 0.9, "{found:?}");
    }

    /// On the map max-pooled to 8 cm cells the search still lands within a coarse
    /// cell or two of the truth, for the refinement to finish.
    #[test]
    fn finds_a_known_offset_on_a_coarsened_map() {
        let grids = PrecomputedGrids::coarsened(&map_of(&walls()), 1, 6, 2, None).unwrap();
        assert!((grids.limits.resolution() - 0.08).abs() < 1e-12);
        let (truth, found) = search_known_offset(&grids);
        assert!(
            found.pose.translation().distance(truth.translation()) < 0.16,
            "{found:?}"
        );
        assert!(
            normalize_angle(found.pose.theta - truth.theta).abs() < 0.03,
            "{found:?}"
        );
    }

    #[test]
    fn the_runner_up_asked_after_the_best_is_the_searchs() {
        let w = walls();
        let grids = PrecomputedGrids::new(&map_of(&w), 7, 3).unwrap();
        let other = PrecomputedGrids::new(&map_of(&w), 7, 3).unwrap();
        let truth = Pose2::new(5.2, 1.4, 0.4);
        let points = scan(&w, truth);
        let guess = Pose2::new(truth.x - 1.7, truth.y + 1.1, truth.theta - 0.3);
        let window = SearchWindow {
            linear: 2.5,
            angular: 0.5,
        };
        let mut bnb = BranchAndBound::new(LoopSearchOptions::default());
        let mut runner_ups = Vec::new();
        for floor in [0.3, 0.99] {
            let ambiguity = Some(Ambiguity {
                exclusion: 0.5,
                floor,
            });
            let both = bnb
                .search(&grids, &points, guess, window, 0.6, ambiguity)
                .unwrap();
            let best = bnb
                .best(&grids, &points, guess, window, 0.6, ambiguity)
                .unwrap();
            assert_eq!(
                (best.pose, best.score, best.runner_up),
                (both.pose, both.score, None)
            );
            assert_eq!(bnb.runner_up(&grids), both.runner_up, "floor {floor}");
            // Asked once only, and only of the grids searched.
            assert_eq!(bnb.runner_up(&grids), None);
            bnb.best(&grids, &points, guess, window, 0.6, ambiguity);
            assert_eq!(bnb.runner_up(&other), None);
            runner_ups.push(both.runner_up);
        }
        // A place a third as good lies somewhere in the window; none nearly as good.
        assert!(
            runner_ups[0].is_some() && runner_ups[1].is_none(),
            "{runner_ups:?}"
        );
        // Without an ambiguity there is nothing to ask.
        bnb.best(&grids, &points, guess, window, 0.6, None);
        assert_eq!(bnb.runner_up(&grids), None);
    }

    #[test]
    fn a_scan_of_another_place_is_rejected() {
        let w = walls();
        let grids = PrecomputedGrids::new(&map_of(&w), 7, 2).unwrap();
        // A round room of radius 3 m seen from its centre: nothing like the floor.
        let points: Vec<Point2> = (0..360)
            .map(|i| {
                let a = f64::from(i) * std::f64::consts::TAU / 360.0;
                Point2::new(3.0 * a.cos(), 3.0 * a.sin())
            })
            .collect();
        let mut bnb = BranchAndBound::new(LoopSearchOptions::default());
        let window = SearchWindow {
            linear: 3.0,
            angular: 0.5,
        };
        let found = bnb.search(
            &grids,
            &points,
            Pose2::new(5.0, 3.5, 0.0),
            window,
            0.6,
            None,
        );
        assert!(found.is_none(), "{found:?}");
    }

    #[test]
    fn the_bound_is_exact_against_exhaustive_search() {
        let w = walls();
        let grids = PrecomputedGrids::new(&map_of(&w), 5, 2).unwrap();
        let points = scan(&w, Pose2::new(4.0, 5.0, -1.0));
        let mut bnb = BranchAndBound::new(LoopSearchOptions {
            depth: 5,
            max_points: 60,
            ..LoopSearchOptions::default()
        });
        let window = SearchWindow {
            linear: 0.6,
            angular: 0.05,
        };
        let center = Pose2::new(4.3, 4.8, -0.97);
        let found = bnb
            .search(&grids, &points, center, window, 0.0, None)
            .unwrap();
        let nl = (0.6f64 / 0.04).ceil() as i32;
        let (best, count) = bnb.brute_force(&grids, nl);
        assert!(count > 10_000);
        let n = bnb.points.len() as f32;
        assert_eq!((found.score * 255.0 * n).round() as u32, best);
    }

    /// Every level equals its definition computed cell by cell from the map: the max
    /// of the (coarsened, quantised) map over the 3 x 3 cells around, then over the
    /// `2^k` square from each cell, then over the `2^shift` block of cells a stored
    /// value stands for.
    #[test]
    fn the_grids_equal_their_definition() {
        let map = map_of(&walls());
        for (level, lag) in [(0, 2), (1, 2), (0, 0)] {
            let g = PrecomputedGrids::coarsened(&map, level, 4, lag, None).unwrap();
            let (w, h) = (g.width, g.height);
            let side = 1i32 << level;
            let base = |x: i32, y: i32| -> u8 {
                let c = CellIndex::new(g.origin.x + x, g.origin.y + y);
                let mut m = 0.0f32;
                for yy in 0..side {
                    for xx in 0..side {
                        let fine = CellIndex::new(c.x * side + xx, c.y * side + yy);
                        m = m.max(map.get_or_zero(fine));
                    }
                }
                (m * 255.0).round() as u8
            };
            let dilated = |x: i32, y: i32| -> u8 {
                let mut m = 0;
                for yy in (y - 1).max(0)..(y + 2).min(h) {
                    for xx in (x - 1).max(0)..(x + 2).min(w) {
                        m = m.max(base(xx, yy));
                    }
                }
                m
            };
            for (k, grid) in g.levels.iter().enumerate() {
                assert_eq!(grid.shift, (k as u32).saturating_sub(lag));
                let span = 1i32 << k;
                let block = 1i32 << grid.shift;
                let (pw, ph) = (grid.width as i32, (h + block - 1) / block);
                assert_eq!(grid.values.len(), (pw * ph) as usize);
                for py in (0..ph).step_by(3) {
                    for px in (0..pw).step_by(3) {
                        let mut m = 0;
                        for y in py * block..((py + 1) * block).min(h) {
                            for x in px * block..((px + 1) * block).min(w) {
                                for yy in y..(y + span).min(h) {
                                    for xx in x..(x + span).min(w) {
                                        m = m.max(dilated(xx, yy));
                                    }
                                }
                            }
                        }
                        assert_eq!(
                            grid.values[(py * pw + px) as usize],
                            m,
                            "level {level}, lag {lag}, k {k}, ({px}, {py})"
                        );
                    }
                }
            }
        }
    }

    /// Stored at a stride, the coarse levels still bound every leaf: the search
    /// returns the exhaustive search's best with the levels full or pooled.
    #[test]
    fn pooled_levels_keep_the_search_exact() {
        let w = walls();
        let map = map_of(&w);
        let points = scan(&w, Pose2::new(6.0, 3.0, 0.7));
        let window = SearchWindow {
            linear: 0.8,
            angular: 0.04,
        };
        let center = Pose2::new(6.4, 2.7, 0.72);
        let mut scores = Vec::new();
        for lag in [0, 1, 2, 6] {
            let grids = PrecomputedGrids::new(&map, 6, lag).unwrap();
            let mut bnb = BranchAndBound::new(LoopSearchOptions {
                depth: 6,
                max_points: 80,
                stride_lag: lag,
                ..LoopSearchOptions::default()
            });
            let found = bnb
                .search(&grids, &points, center, window, 0.0, None)
                .unwrap();
            let nl = (0.8f64 / 0.04).ceil() as i32;
            let (best, _) = bnb.brute_force(&grids, nl);
            let n = bnb.points.len() as f32;
            assert_eq!((found.score * 255.0 * n).round() as u32, best, "lag {lag}");
            scores.push((grids.memory_bytes(), best));
        }
        // The same best at every stride, in less memory the smaller the lag.
        assert!(
            scores
                .windows(2)
                .all(|p| p[0].1 == p[1].1 && p[0].0 < p[1].0),
            "{scores:?}"
        );
    }

    #[test]
    fn an_empty_map_has_no_grids() {
        let g = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        assert!(PrecomputedGrids::new(&g, 7, 2).is_none());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

        /// Wherever the scan is taken and the window centred, the descent (its children
        /// cut part-way by their ancestors' chunk bounds) finds the exhaustive search's
        /// best score, and a threshold just above that best (below a perfect
        /// score) finds nothing.
        #[test]
        fn the_descent_finds_the_exhaustive_best(
            x in 2.0..8.0f64,
            y in 2.0..8.0f64,
            theta in -3.1..3.1f64,
            (ox, oy, ot) in (-0.4..0.4f64, -0.4..0.4f64, -0.04..0.04f64),
            max_points in 20usize..90,
        ) {
            let w = walls();
            let map = map_of(&w);
            let Some(grids) = PrecomputedGrids::new(&map, 4, 2) else {
                return Err(proptest::test_runner::TestCaseError::fail("no grids"));
            };
            let points = scan(&w, Pose2::new(x, y, theta));
            proptest::prop_assume!(points.len() >= 20);
            let mut bnb = BranchAndBound::new(LoopSearchOptions {
                depth: 4,
                max_points,
                ..LoopSearchOptions::default()
            });
            let window = SearchWindow { linear: 0.5, angular: 0.03 };
            let center = Pose2::new(x + ox, y + oy, theta + ot);
            let found = bnb.search(&grids, &points, center, window, 0.0, None);
            let nl = (0.5f64 / 0.04).ceil() as i32;
            let (best, _) = bnb.brute_force(&grids, nl);
            // Where a rotation's box, shifted, lies inside the grid the range test is
            // left out: the same sums as with it, on every level, inside and out (the
            // offsets reach past the window, off the grid's edges).
            let size = (grids.width as u32, grids.height as u32);
            let mut untested = 0;
            for rotation in 0..bnb.angles.len() {
                for (dx, dy) in [(0, 0), (-nl, nl), (3 * nl, -nl), (-40 * nl, 0), (0, 40 * nl)] {
                    let test = bnb.range_test(&grids, rotation, dx, dy);
                    untested += usize::from(test.is_none());
                    for level in 0..grids.levels.len() {
                        let Some((cells, grid)) = bnb.rotated(&grids, rotation, level) else {
                            continue;
                        };
                        proptest::prop_assert_eq!(
                            grid.sum(cells, (dx, dy), test),
                            grid.sum(cells, (dx, dy), Some(size))
                        );
                        // And chunk by chunk, as the search sums (whole chunks read
                        // as unrolled arrays), against the whole scan at once.
                        let chunked: u32 =
                            cells.chunks().map(|c| grid.sum(c, (dx, dy), test)).sum();
                        proptest::prop_assert_eq!(chunked, grid.sum(cells, (dx, dy), Some(size)));
                    }
                }
            }
            proptest::prop_assert!(untested > 0);
            // The coarsest candidates' scores by their shifted indices are the scores.
            let top = grids.levels.len() - 1;
            proptest::prop_assert!(!bnb.coarsest.is_empty());
            let span = 1i32 << top;
            for rotation in 0..bnb.angles.len() {
                for my in -2..4 {
                    for mx in -2..4 {
                        let (dx, dy) = (-nl + mx * span, -nl + my * span);
                        proptest::prop_assert_eq!(
                            bnb.score_coarsest(&grids, rotation, (dx, dy), top, nl, 0),
                            bnb.score(&grids, rotation, dx, dy, top, 0)
                        );
                    }
                }
            }
            let n = bnb.points.len() as f32;
            let score = found.map(|f| (f.score * 255.0 * n).round() as u32);
            proptest::prop_assert_eq!(score, Some(best));
            // A threshold above the best (a perfect score has none: thresholds stop at 1).
            if best < 255 * bnb.points.len() as u32 {
                let above = (best as f32 + 0.5) / (255.0 * n);
                let again = bnb.search(&grids, &points, center, window, above, None);
                proptest::prop_assert!(again.is_none(), "{:?} above {}", again, best);
            }
        }
    }
}
