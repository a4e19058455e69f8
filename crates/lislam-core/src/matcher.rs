//! Scan-to-map matching: the localization step.
//!
//! As in Hector SLAM (Kohlbrecher et al. 2011), the pose minimises
//! `sum_i (1 - M(T(xi) p_i))^2`, where `M` is the map bilinearly interpolated, by
//! Gauss-Newton steps (with Levenberg-Marquardt damping) from coarse to fine over a map
//! pyramid. Coarser levels hold the maximum of the finer cells they cover, so a one-cell
//! lateral-inhibition wall is still a wall 2, 4, 8 times wider, which widens the basin of
//! convergence. When the result is poor (a fast turn the prediction missed), a
//! correlative search over a window around the prediction seeds a second refinement.

use crate::grid::{
    floor_i32, CellIndex, MapLimits, ProbabilityGrid, QuadCursor, QuadReader, TiledGrid,
    ZeroUnknown, FREE_BELOW, TILE_SIZE,
};
use crate::pose::{normalize_angle, Point2, Pose2};
use crate::scan::far_range;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Options of [`ScanMatcher`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatcherOptions {
    /// Pyramid levels, finest included (each coarser level doubles the cell size).
    /// Default 4: 4, 8, 16 and 32 cm for the default grid.
    pub levels: u32,
    /// Gauss-Newton iterations per level at most. Default 12. 20 (measured on
    /// 2026-12-24 with `lislam bench datasets --seeds 3 --config C`): loop-closure ATE
    /// summed over the 11 logs 3.729 / 4.050 m over seeds 1-3 / 4-6 against 2.614 /
    /// 2.390 m (the Freiburg campus's seed 3 2.27 m, the infinite corridor's seed 6
    /// 3.83 m), the Intel relations alike (0.019-0.021 m, 0.52-0.53 deg). 10, for
    /// the time (measured the same way on the eighth session of 2026-12-24): 3.974 /
    /// 4.901 m against 2.615 / 2.391 m (Orebro 0.720 m on seed 1, the infinite corridor
    /// 4.182 m on seed 2).
    pub max_iterations: u32,
    /// Stop iterating a level when a step moves less than this (m, and rad scaled by
    /// 1 m). Default 1e-4. Most levels stop at `max_iterations` instead (on exp1 with
    /// loop closure, 2026-12-24: 78 % of 11,920 level runs, with about 6 steps taken
    /// and 6 refused each; the kinks of the bilinear interpolation at cell edges make
    /// the steps go back and forth), so 1e-3 changes nothing (16.05 -> 16.11 G
    /// instructions, `valgrind --tool=callgrind`). Stopping once a step lowers the cost
    /// by less than 0.1 % of it (a build that had it, not kept) saved 11 % (14.22 G)
    /// but moved every run: `lislam bench datasets --seeds 3`, loop-closure ATE summed
    /// over the 11 logs 3.160 / 2.594 m over seeds 1-3 / 4-6 against 2.614 / 2.390 m
    /// (Orebro 0.721 and 0.731 m on seeds 1 and 2, the corridor 1.638 m on seed 1),
    /// the Intel relations' rotation 0.51-0.53 deg either way.
    pub convergence: f64,
    /// Run the correlative search when the quality after refinement is below this.
    /// Default 0.95: a refinement from a prediction a metre off can slide along a
    /// corridor into a wrong minimum that still scores 0.8-0.9 (measured on the Intel
    /// log), while a good match of a 10 Hz scan scores 0.99.
    pub search_below_quality: f32,
    /// Largest half-width of the search window in x and y (m). Default 1.2: logs
    /// recorded for SLAM benchmarks keep a scan every metre or so of travel.
    pub search_linear_window: f64,
    /// The linear window is `search_max_speed` times the time since the previous scan,
    /// within [0.3 m, `search_linear_window`] (m/s). Default 3: a brisk walk, with
    /// margin, so that a 10 Hz sensor searches +-0.3 m, not +-1.2 m.
    pub search_max_speed: f64,
    /// The angular window is this rate times the time since the previous scan, within
    /// [0.4 rad, `search_angular_window`] (rad/s). Default 6.
    pub search_max_turn_rate: f64,
    /// Largest half-width of the search window in heading (rad). Default 0.8 (46 deg): 1 rad/s
    /// of unpredicted turn at 10 Hz eight times over, and the half-radian turns between
    /// the scans of benchmark logs.
    pub search_angular_window: f64,
    /// Pyramid level the search scores on. Default 3 (32 cm cells).
    pub search_level: u32,
    /// At most this many points are scored per search candidate. Default 200.
    pub search_points: usize,
    /// The best this many search candidates (at least a cell apart) are refined.
    /// Default 16: along a corridor the coarse scores of many offsets nearly tie, and
    /// with 6 the right one was often missed (Intel log: RPE 0.20 m with 6, 0.09 m
    /// with 16, 0.10 m with 32).
    pub search_candidates: usize,
    /// A scan whose quality stays below this is not merged into the map. Default 0.45.
    pub min_quality: f32,
    /// At least this many points must land in observed cells for the quality to mean
    /// anything; fewer and the scan is rejected. Default 20.
    pub min_known_points: usize,
    /// A scan predicted by odometry within this distance of the last scan drawn into
    /// the map (m, plus the turn in rad as if at 1 m) is refined with the map
    /// gradient at each sparse point (its neighbours in the scan three cells or more
    /// away) taken across the point's surface only, as point-to-line ICP does; 0:
    /// never. Where a wall is seen at a glancing angle its hits lie a beam's spacing
    /// apart and are drawn as separate blobs; a scan from nearly the same pose lands
    /// each beam next to its own blob, and the whole gradient pulls the pose back to
    /// where the last scan was drawn. Walking down a corridor with a sensor that
    /// scans every centimetre, little but that pull says how far it went. Scans a
    /// metre apart (the benchmark logs) land nowhere near their own blobs and are
    /// refined as before; a fast scanner's smaller steps are taken across every
    /// surface (see `across_all_surfaces_within`). Default 0.3, about the coarsest
    /// level's cell. Measured on a simulated
    /// 60 m corridor with a door every 8 m (UTM-30LX at 40 Hz, 0.5 m/s, wheel
    /// odometry; the test `a_fast_scanner_walks_the_length_of_a_corridor`): 56.9 m
    /// of the 57 m walked (ATE 5.5 mm) against 20.3 m (ATE 12.1 m) with 0. Over nine
    /// seeds of `lislam bench datasets --seeds 3` (seeds 1, 4, 7), loop-closure ATE
    /// summed over the 11 logs 4.52 m against 4.58 m on average (the frontend 9.67
    /// against 10.75 m, lower on all nine), the Intel relations 0.0443 against 0.0452 m.
    /// Without odometry nothing holds the pose along a wall once its gradient there is
    /// gone: on Intel without odometry (the frontend alone, the test
    /// `intel_without_odometry_scores_below_the_corrected_poses`) the relations went
    /// from 0.051 to 0.852 m with it, so a constant-velocity guess is refined whole.
    pub across_surfaces_within: f64,
    /// A scan that odometry predicts farther than `across_surfaces_within` from the
    /// last scan drawn is refined with the map gradient across its surface at every
    /// point that has one, dense or sparse; false: with the whole gradient. A map is
    /// built up as the sensor goes, so a wall beside it has been hit by more scans
    /// behind it than ahead, and the gradient along the wall pulls each point back
    /// towards where the wall is best known. In a simulated building (40 x 30 m, a
    /// 180-beam 180 deg scanner, a scan per metre, wheel odometry; the test
    /// `a_scan_per_metre_falls_short_of_a_building_loop_unless_across_surfaces`),
    /// scans matched from their true pose against a map drawn at the true poses came
    /// to rest 2-3 mm behind it (median of 237; a probe built for the purpose, not
    /// kept), and the frontend's run came out
    /// 0.19 % short of the 231 m walked (ATE 0.044 m); with this, 0.04 % (ATE 0.033
    /// m), and loop closure 0.017-0.020 m against 0.032-0.050 m over three seeds of
    /// the simulator. Default false: real data decides, and on the benchmark logs it
    /// is no better with loop closure. Over nine seeds (`lislam bench datasets
    /// --seeds 3`, seeds 1, 4, 7), loop-closure ATE summed over the 11 logs 4.58 m
    /// against 4.52 m on average (ACES 0.100 against 0.131 m, Intel 0.060 against
    /// 0.076 m and Orebro 0.241 against 0.348 m, but Edmonton 0.350 against 0.295,
    /// fhw 0.233 against 0.192 and the campus 0.521 against 0.391 m); the frontend
    /// 7.94 m against 9.67 m, most of it the infinite corridor (4.22 against 6.62 m).
    /// The gradient along a wall is not only bias: where a wall ends it says where
    /// the sensor is. Kept out of that (no projection within 0.1 m of the end of a
    /// point's surface in the scan), Freiburg 101 came back to 0.044 m, but loop
    /// closure failed outright on three of the nine seeds (ACES 2.4 m, Intel 1.9 m,
    /// the campus 4.7 m; sum 5.13 m). Sparse points near the last scan drawn, and
    /// scans without odometry, are as `across_surfaces_within` says: dense points
    /// there keep their whole gradient (with it at every point a fast scanner
    /// walked 56.0 m of the 57 m corridor against 56.9 m), and without odometry the
    /// pull along walls is what holds the pose (Intel without odometry: 0.069 m
    /// against 0.031 m on the relations).
    pub across_surfaces_everywhere: bool,
    /// A scan that odometry predicts within this distance of the last scan drawn
    /// (m, plus the turn in rad as if at 1 m), a fast scanner's step (times the scans
    /// between two drawn, see `SubmapOptions::draw_period`; a fast scanner's
    /// constant-velocity guess counts as odometry's, see
    /// `MotionOptions::constant_velocity_trusted_below`), is refined with
    /// the map gradient across its surface at every point that has one, dense or
    /// sparse, and without the sparse points that have none; 0: never. Along a
    /// corridor the dense points of the walls beside the sensor pull a scan back to
    /// the last one drawn as the sparse ones do, and a sparse point with no surface
    /// to take the gradient across can only fall into its own blob of the last
    /// scan. Default 0.05: a UTM-30LX's step at 2 m/s, below every step of the
    /// benchmark logs (Intel's smallest is 0.06). Measured (the simulated corridors
    /// of the tests `a_fast_scanner_walks_a_corridor_without_doors` and
    /// `a_fast_scanner_walks_a_corridor_with_fewer_doors`, a UTM-30LX at 40 Hz
    /// walked at 0.5 m/s with wheel odometry): without a door, 55.7 m of the 57 m
    /// walked (ATE 0.48 m) against 28.0 m (ATE 9.3 m) with 0, loop closure 55.8 m
    /// against 28.5 m; with doors 6-14 m apart, 95.5 m of 97 m (ATE 0.41 m) against
    /// 83.1 m (3.75 m), loop closure 95.6 m against 84.2 m. Either part alone does
    /// not do it (builds not kept): the dense points taken across with the sparse ones without a
    /// surface kept, 29.3 m of the 57 m; the sparse ones left out with the dense
    /// kept whole, 26.1 m. Over the whole of `across_surfaces_within` (0.3, nine
    /// Intel scans in 910 of the benchmark's) it cost the Intel relations 1 mm over
    /// nine seeds (0.0223 against 0.0214 m, two seeds at 0.0233 and 0.0234 m), the
    /// loop-closure ATE summed over the 11 logs 4.64 against 4.66 m (0.3 here gives
    /// those runs); at 0.05 every trajectory of
    /// those nine seeds is as it was. The 10 Hz logs with wheel odometry and no
    /// reference move (exp1 and exp2: up to 0.61 m on the frontend, 0.19 m with loop
    /// closure), and exp1's frontend costs 6 % more (4.42 -> 4.69 G instructions,
    /// callgrind). With a constant-velocity guess too (a build not kept), the 60 m
    /// corridor with a door every 8 m walked without odometry came out 56.9 m of 57
    /// m against 27.7 m, but the 22 s hand-held walk (10 Hz, no odometry), the
    /// paper's use, worse on all five simulator seeds (frontend 0.025 m on average
    /// against 0.017 m): only odometry earns it.
    pub across_all_surfaces_within: f64,
    /// On each level coarser than the finest, the refinement that tracks the sensor
    /// (the frontend's match from its prediction, [`ScanMatcher::match_scan`]) uses only
    /// the points at least this fraction of the level's cell from the last one kept
    /// (scan order), their sums scaled back to the weight of the points they stand for;
    /// 0: every point on every level. The finest level, which decides the pose, always
    /// takes every point. A coarse cell holds the maximum of the finer ones it covers,
    /// so neighbouring points a centimetre or two apart fall in the same cell there and
    /// cost much more than they tell. Default 0: the frontend's coarse levels are its
    /// basin, and the many points smooth their bilinear kinks. At 0.5 (half a cell, the
    /// finest level's `PreprocessOptions::min_point_spacing`), measured on 2026-12-24
    /// (`lislam bench datasets --seeds 3 [--config C]`, seeds 1, 4, 7) with
    /// [`Self::candidate_coarse_point_spacing`] 0: exp1 with loop closure 16.05 -> 13.59 G
    /// instructions (`valgrind --tool=callgrind lislam map
    /// ../shared/data/breezyslam-mines/exp1.dat`), the Intel relations 0.018-0.019 m on
    /// eight of nine seeds against 0.020 m; but the loop-closure ATE summed over the 11
    /// logs 3.261 / 2.405 / 2.626 m over seeds 1-3 / 4-6 / 7-9 against 2.614 / 2.390 /
    /// 2.740 m (the infinite corridor 3.14 m on seed 2, Orebro 0.67 and 0.61 m on seeds
    /// 3 and 5), and the frontend alone lost its way where it had not (fhw 6.9 m on one
    /// seed of nine against at most 0.38 m, ACES 1.9 m against 0.86 m, Intel 0.38 m
    /// against 0.12 m). Each kept point weighted by the points passed over after it
    /// (the scan's dense parts keeping their weight; a build that had it, not kept)
    /// was worse: summed 2.585 / 2.892 / 8.08 m (the corridor 14.7 m on seed 9), the
    /// frontend on the campus 6.4 m on one seed.
    pub coarse_point_spacing: f64,
    /// [`Self::coarse_point_spacing`] for refining a search's candidate
    /// ([`ScanMatcher::refine_candidate`]: a loop candidate from the branch and bound, a
    /// relocalisation's), which starts within a cell or two of its answer: the coarse
    /// levels' basin is not what finds it. Default 0 (every point). At 0.5, measured
    /// (2026-12-24, `lislam bench datasets --seeds 3 [--config C]`, seeds 1, 4, 7): loop-closure ATE
    /// summed over the 11 logs 2.570 / 2.392 / 2.728 m over seeds 1-3 / 4-6 / 7-9 against
    /// 2.614 / 2.390 / 2.740 m, every log's nine-seed mean within 5 mm but the
    /// corridor's (1.028 -> 1.006 m; Acapulco 0.157 -> 0.161 m), the Intel relations
    /// 0.0194 against 0.0197 m, 0.521 deg either way; exp1 15.77 -> 15.29 G instructions
    /// (`valgrind --tool=callgrind lislam map ../shared/data/breezyslam-mines/exp1.dat`),
    /// the first 3,000 scans of the emulated full Intel log 92.15 -> 91.50 G; but
    /// Acapulco's revisits' median 0.0364 -> 0.0379 m (`lislam eval consistency`; the
    /// test `acapulco_closes_the_loops_its_hall_scores_low`), and Intel without odometry
    /// (the frontend alone, the test `intel_without_odometry_scores_below_the_corrected_poses`)
    /// 0.031 -> 0.417 m on the relations, a relocalisation's candidate refined to a
    /// wrong place: not worth 3 % of exp1. The same for the final passes'
    /// refinement of every node (a build that had it, not kept) summed 2.568 / 2.393 /
    /// 2.729 m, every log's nine-seed mean within 5 mm but the corridor's (1.028 ->
    /// 1.006 m), exp1 14.57 G; but a simulated corridor's worst scan (the test
    /// `untied_trimmed_submaps_leave_the_graph_a_few_submaps_later`) 0.214 -> 0.245 m
    /// and 0.289 -> 0.341 m: along a corridor the final passes' coarse levels hold what
    /// little the map says.
    pub candidate_coarse_point_spacing: f64,
}

impl Default for MatcherOptions {
    fn default() -> Self {
        Self {
            levels: 4,
            max_iterations: 12,
            convergence: 1e-4,
            search_below_quality: 0.95,
            search_linear_window: 1.2,
            search_angular_window: 0.8,
            search_max_speed: 3.0,
            search_max_turn_rate: 6.0,
            search_level: 3,
            search_points: 200,
            search_candidates: 16,
            min_quality: 0.45,
            min_known_points: 20,
            across_surfaces_within: 0.3,
            across_surfaces_everywhere: false,
            across_all_surfaces_within: 0.05,
            coarse_point_spacing: 0.0,
            candidate_coarse_point_spacing: 0.0,
        }
    }
}

/// Coarse copies of the map for multi-resolution matching, kept up to date with only
/// the cells that changed.
#[derive(Debug, Clone)]
pub struct MatchPyramid {
    /// Level `k` (index `k - 1`) has cells `2^k` times larger than the map's.
    levels: Vec<(MapLimits, TiledGrid<f32>)>,
    keys: Vec<u64>,
    next: Vec<u64>,
}

impl MatchPyramid {
    /// An empty pyramid with `levels` levels in total (the map itself is level 0).
    pub fn new(base: &MapLimits, levels: u32) -> Self {
        Self {
            levels: (1..levels.max(1))
                .map(|k| (base.coarser(k), TiledGrid::new(0.0)))
                .collect(),
            keys: Vec::new(),
            next: Vec::new(),
        }
    }

    /// The pyramid of a map drawn at once, `levels` levels in total (see
    /// [`Self::rebuild`]).
    pub fn built(grid: &ProbabilityGrid, levels: u32) -> Self {
        let mut pyramid = Self::new(grid.limits(), levels);
        pyramid.rebuild(grid);
        pyramid
    }

    /// Bytes held by the coarse levels' cells.
    pub fn memory_bytes(&self) -> usize {
        self.levels.iter().map(|(_, g)| g.memory_bytes()).sum()
    }

    /// Number of levels including the map itself.
    pub fn level_count(&self) -> u32 {
        self.levels.len() as u32 + 1
    }

    /// Recomputes every coarse cell from `grid`: a pyramid for a map drawn at once
    /// (such as the final map redrawn from optimised poses). A tile at a time, so that
    /// it needs no more than one tile's worth of scratch.
    pub fn rebuild(&mut self, grid: &ProbabilityGrid) {
        let mut cells = Vec::new();
        for (t, _) in grid.tiles() {
            let o = TiledGrid::<f32>::tile_origin(t);
            cells.clear();
            // One cell per 2x2 block: `refresh` recomputes the block's parent.
            for y in (0..TILE_SIZE).step_by(2) {
                for x in (0..TILE_SIZE).step_by(2) {
                    cells.push(CellIndex::new(o.x + x, o.y + y));
                }
            }
            self.refresh(grid, &cells);
        }
    }

    /// Recomputes the coarse cells above the `changed` map cells.
    pub fn refresh(&mut self, grid: &ProbabilityGrid, changed: &[CellIndex]) {
        // Changed cells come beam by beam, a cell near the sensor once per beam that
        // crosses it and neighbours along a beam often under one parent: a small table
        // of keys just seen drops most repeats. It leaves so few (Acapulco: 3 % of the
        // first level's keys, 7 % above) that recomputing those costs less than
        // sorting the keys to drop them; a parent computed twice gets the same value,
        // since each level is complete before the next is computed from it.
        // Empty slots are `None`: every u64 is some cell's key (cell (-1, -1)'s is
        // u64::MAX).
        let mut seen = [None; 64];
        self.keys.clear();
        for c in changed {
            push_new(&mut seen, &mut self.keys, c.parent().key());
        }
        // No level above holds more keys than the first: room for that in the other
        // list too, so that no scan grows either once a scan as large came before
        // (the two swap roles, and which keys reach the levels above varies).
        self.next.clear();
        self.next.reserve(self.keys.len());
        for level in 0..self.levels.len() {
            // The table is for the keys pushed next, one level up.
            seen = [None; 64];
            self.next.clear();
            for &k in &self.keys {
                let p = CellIndex::from_key(k);
                let c0 = CellIndex::new(p.x * 2, p.y * 2);
                let q = if level == 0 {
                    grid.get_quad_or_zero(c0)
                } else {
                    self.levels[level - 1].1.get_quad(c0)
                };
                let v = q[0].max(q[1]).max(q[2]).max(q[3]);
                // A coarse cell that keeps its value leaves the levels above as they
                // are (a free cell seen again, an unknown one seen free): its parent
                // is recomputed only if another child changed.
                let cell = self.levels[level].1.get_mut(p);
                if *cell != v {
                    *cell = v;
                    push_new(&mut seen, &mut self.next, p.parent().key());
                }
            }
            std::mem::swap(&mut self.keys, &mut self.next);
        }
    }

    fn level<'a>(&'a self, grid: &'a ProbabilityGrid, k: u32) -> Level<'a> {
        match k.checked_sub(1).and_then(|i| self.levels.get(i as usize)) {
            Some((l, g)) => Level::Coarse(*l, g),
            None => Level::Fine(*grid.limits(), grid),
        }
    }
}

/// Pushes `key` unless `seen`, a table of the keys pushed last (one per slot), holds it
/// (see [`MatchPyramid::refresh`]).
#[inline]
fn push_new(seen: &mut [Option<u64>; 64], keys: &mut Vec<u64>, key: u64) {
    let slot = (key ^ (key >> 29)).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 58;
    if let Some(s) = seen.get_mut(slot as usize) {
        if *s == Some(key) {
            return;
        }
        *s = Some(key);
    }
    keys.push(key);
}

#[derive(Clone, Copy)]
enum Level<'a> {
    Fine(MapLimits, &'a ProbabilityGrid),
    Coarse(MapLimits, &'a TiledGrid<f32>),
}

impl Level<'_> {
    fn limits(&self) -> &MapLimits {
        match self {
            Level::Fine(l, _) | Level::Coarse(l, _) => l,
        }
    }

    #[inline]
    fn quad(&self, c: CellIndex) -> [f32; 4] {
        match self {
            Level::Fine(_, g) => g.get_quad_or_zero(c),
            Level::Coarse(_, g) => g.get_quad(c),
        }
    }

    /// The values of the `width` x `height` cells from `lo` (see
    /// [`TiledGrid::copy_window`]), unknown cells as 0 as everywhere in matching.
    fn copy_window(&self, lo: CellIndex, width: usize, height: usize, out: &mut Vec<f32>) {
        match self {
            Level::Fine(_, g) => g.copy_window_or_zero(lo, width, height, out),
            Level::Coarse(_, g) => g.copy_window(lo, width, height, out),
        }
    }
}

/// The outcome of matching one scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchResult {
    /// The matched pose `world_from_robot`.
    pub pose: Pose2,
    /// Fraction of the points landing in observed cells that lie on mapped structure
    /// (0..1).
    pub quality: f32,
    /// Points that landed in observed cells.
    pub known_points: usize,
    /// Whether the correlative search ran.
    pub searched: bool,
    /// Whether the result is good enough to merge the scan into the map.
    pub accepted: bool,
}

/// Where a scan is expected, and how far that expectation is to be trusted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// The predicted `world_from_robot`.
    pub pose: Pose2,
    /// Time since the previous scan (s), which bounds how far the search looks; `None`
    /// searches the largest windows.
    pub interval: Option<f64>,
    /// A search candidate replaces the refinement from the prediction only if its
    /// quality is higher by 0.02 plus this per metre (and per radian, as if at 1 m) it
    /// lies from that refinement: how much a trusted prediction (odometry) outweighs a
    /// half-built map, which often scores a wrong offset about as well as the right one.
    pub margin_per_m: f32,
    /// Weight, per point, of a pull of the refinement towards the prediction (matching
    /// cost per m^2 and per rad^2). Along a direction the map does not pin down (a
    /// featureless corridor) the matching cost is flat and the refinement drifts on
    /// noise; the pull holds it at the prediction there, while wherever the map does
    /// constrain the pose the points outweigh it. Search candidates are refined
    /// without it: they are the alternatives to the prediction, and pulled back they
    /// would merge into it. 0: none.
    pub prior_weight: f64,
    /// When the refinement from the prediction fits (its quality reaches
    /// `fits_at`), a search candidate replaces it only if its quality reaches this
    /// too: where the predicted pose fits, a jump away from it must fit well, not
    /// just better than a middling fit. Where the predicted pose fits poorly, the
    /// search is free. 0: no floor.
    pub jump_floor: f32,
    /// See `jump_floor`.
    pub fits_at: f32,
    /// Which points are refined with the map gradient across their surfaces only (see
    /// [`MatcherOptions::across_surfaces_within`] and
    /// [`MatcherOptions::across_surfaces_everywhere`]).
    pub across_surfaces: AcrossSurfaces,
}

/// Which points of a scan keep only the part of the map gradient across their
/// surface (see [`Prediction::across_surfaces`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AcrossSurfaces {
    /// None: every point is refined with the whole gradient.
    Nowhere,
    /// Sparse points only (neighbours in the scan three cells or more away): a scan
    /// predicted near where the last was drawn.
    Sparse,
    /// A scan predicted a small step from where the last was drawn (a fast
    /// scanner's): every point with a surface, and a sparse point with none is left
    /// out of the refinement, since all it can do there is fall into its own blob of
    /// the last scan. A dense point with no surface (a corner, clutter) keeps its
    /// whole gradient.
    Near,
    /// Every point with a surface; a point with none keeps its whole gradient.
    Everywhere,
}

impl Prediction {
    /// A prediction that is only a starting point: no margin, no pull, no floor.
    pub fn starting_at(pose: Pose2, interval: Option<f64>) -> Self {
        Self {
            pose,
            interval,
            margin_per_m: 0.0,
            prior_weight: 0.0,
            jump_floor: 0.0,
            fits_at: 0.0,
            across_surfaces: AcrossSurfaces::Nowhere,
        }
    }

    /// The quality a match `to` must beat to replace one at `from` (see
    /// [`Self::margin_per_m`]), beyond `from`'s quality: `margin_per_m` per metre and
    /// per radian between them.
    pub fn jump_margin(&self, from: Pose2, to: Pose2) -> f32 {
        let d = from.between(to);
        self.margin_per_m * (d.translation().norm() + d.theta.abs()) as f32
    }
}

/// The scan matcher, with reusable buffers.
#[derive(Debug, Clone)]
pub struct ScanMatcher {
    options: MatcherOptions,
    evidence: f32,
    search_points: Vec<Point2>,
    ranges: Vec<f64>,
    candidates: Vec<(f32, Pose2)>,
    /// The search's buffers: per heading, the cell of each point at the window's
    /// centre; the level's cells under the window; the scores of one heading.
    search_cells: Vec<CellIndex>,
    patch: Vec<f32>,
    scores: Vec<f32>,
    /// The surface direction at each point of the scan being matched, or empty (see
    /// [`Prediction::across_surfaces`]).
    tangents: Vec<Point2>,
    /// Which neighbours lie on one surface, asked while the tangents are fitted (see
    /// [`surface_tangents`]).
    surface_memo: Vec<[u8; 2]>,
    /// A coarse level's share of the points and of their tangents (see
    /// [`MatcherOptions::coarse_point_spacing`]).
    thinned_points: Vec<Point2>,
    thinned_tangents: Vec<Point2>,
}

impl ScanMatcher {
    /// A matcher with the given options. A point counts as an inlier when the map within
    /// about one cell of it reaches `evidence` (see
    /// [`crate::update::MapUpdater::evidence_threshold`]).
    pub fn new(options: MatcherOptions, evidence: f32) -> Self {
        Self {
            options,
            evidence,
            search_points: Vec::new(),
            ranges: Vec::new(),
            candidates: Vec::new(),
            search_cells: Vec::new(),
            patch: Vec::new(),
            scores: Vec::new(),
            tangents: Vec::new(),
            surface_memo: Vec::new(),
            thinned_points: Vec::new(),
            thinned_tangents: Vec::new(),
        }
    }

    /// The options in use.
    pub fn options(&self) -> &MatcherOptions {
        &self.options
    }

    /// Matches `points` (robot frame) against the map, starting from the prediction
    /// (see [`Prediction`]).
    pub fn match_scan(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        prediction: &Prediction,
    ) -> MatchResult {
        let o = self.options;
        let guess = prediction.pose;
        let prior = (prediction.prior_weight > 0.0)
            .then_some((guess, prediction.prior_weight * points.len() as f64));
        self.tangents.clear();
        let sparse = SPARSE_CELLS * grid.limits().resolution();
        match prediction.across_surfaces {
            AcrossSurfaces::Nowhere => {}
            which => surface_tangents(
                points,
                sparse,
                which,
                &mut self.tangents,
                &mut self.surface_memo,
            ),
        }
        let spacing = o.coarse_point_spacing;
        let refined = self.refine(grid, pyramid, points, guess, prior, spacing);
        let (mut quality, mut known) = self.quality(grid, pyramid, points, refined);
        let mut pose = refined;
        let mut searched = false;
        if quality < o.search_below_quality {
            searched = true;
            let floor = if quality >= prediction.fits_at {
                prediction.jump_floor
            } else {
                0.0
            };
            self.search(grid, pyramid, points, guess, prediction.interval);
            let seeds = std::mem::take(&mut self.candidates);
            for (_, seed) in &seeds {
                let candidate = self.refine(grid, pyramid, points, *seed, None, spacing);
                let (q2, k2) = self.quality(grid, pyramid, points, candidate);
                // Prefer the refinement from the prediction unless a candidate is
                // clearly better: symmetric places score alike.
                if q2 >= floor && q2 > quality + 0.02 + prediction.jump_margin(refined, candidate) {
                    pose = candidate;
                    quality = q2;
                    known = k2;
                }
            }
            self.candidates = seeds;
        }
        let accepted = quality >= o.min_quality && known >= o.min_known_points && pose.is_finite();
        MatchResult {
            pose,
            quality,
            known_points: known,
            searched,
            accepted,
        }
    }

    /// The quality (see [`MatchResult::quality`]) of a given pose hypothesis, for
    /// diagnostics and tests.
    pub fn quality_at(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        pose: Pose2,
    ) -> f32 {
        self.quality(grid, pyramid, points, pose).0
    }

    /// Refinement from `start` without the search, every point on every level: the
    /// pose, its quality and the number of points on observed cells.
    pub fn refine_only(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        start: Pose2,
    ) -> (Pose2, f32, usize) {
        self.refine_from(grid, pyramid, points, start, 0.0)
    }

    /// [`Self::refine_only`] for a search's candidate, which starts within a cell or
    /// two of its answer (see [`MatcherOptions::candidate_coarse_point_spacing`]).
    pub fn refine_candidate(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        start: Pose2,
    ) -> (Pose2, f32, usize) {
        let spacing = self.options.candidate_coarse_point_spacing;
        self.refine_from(grid, pyramid, points, start, spacing)
    }

    /// Refinement from `start` with the coarse levels' points `coarse_point_spacing`
    /// of a cell apart, no prior, no tangents; the pose, its quality and known points.
    fn refine_from(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        start: Pose2,
        coarse_point_spacing: f64,
    ) -> (Pose2, f32, usize) {
        self.tangents.clear();
        let pose = self.refine(grid, pyramid, points, start, None, coarse_point_spacing);
        let (q, k) = self.quality(grid, pyramid, points, pose);
        (pose, q, k)
    }

    /// The Gauss-Newton Hessian `sum J^T J` of the matching objective at `pose` on the
    /// finest level: how well the map pins each direction of the pose (small along a
    /// featureless corridor).
    pub fn hessian_at(
        &self,
        grid: &ProbabilityGrid,
        points: &[Point2],
        pose: Pose2,
    ) -> Matrix3<f64> {
        normal_equations(Level::Fine(*grid.limits(), grid), points, &[], pose).1
    }

    /// Multi-resolution Gauss-Newton/LM from `start`, coarsest level first, pulled
    /// towards `prior` if given (see [`Self::refine_level`]).
    fn refine(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        start: Pose2,
        prior: Option<(Pose2, f64)>,
        coarse_point_spacing: f64,
    ) -> Pose2 {
        let levels = pyramid.level_count().min(self.options.levels.max(1));
        let mut pose = start;
        // The tangents of these points, if the match set them (see `match_scan`).
        let tangents = if self.tangents.len() == points.len() {
            &self.tangents[..]
        } else {
            &[]
        };
        for k in (0..levels).rev() {
            let level = pyramid.level(grid, k);
            let spacing = coarse_point_spacing * level.limits().resolution();
            if k == 0 || spacing <= 0.0 {
                pose = self.refine_level(level, points, tangents, pose, prior, 1.0);
                continue;
            }
            let used = thin(
                points,
                tangents,
                spacing,
                &mut self.thinned_points,
                &mut self.thinned_tangents,
            );
            let weight = used as f64 / self.thinned_points.len().max(1) as f64;
            pose = self.refine_level(
                level,
                &self.thinned_points,
                &self.thinned_tangents,
                pose,
                prior,
                weight,
            );
        }
        pose
    }

    /// Levenberg-Marquardt on one level, with `prior` (`(pose, weight)`) added to the
    /// cost as `weight * |pose - prior|^2`; the points' terms count `point_weight`
    /// times (the points a thinned level's stand for).
    fn refine_level(
        &self,
        level: Level<'_>,
        points: &[Point2],
        tangents: &[Point2],
        start: Pose2,
        prior: Option<(Pose2, f64)>,
        point_weight: f64,
    ) -> Pose2 {
        let o = &self.options;
        let mut pose = start;
        // The points' normal equations plus the prior's (identity Jacobian).
        let linearise = |pose: Pose2| {
            let (mut c, mut h, mut g) = normal_equations(level, points, tangents, pose);
            if point_weight != 1.0 {
                c *= point_weight;
                h *= point_weight;
                g *= point_weight;
            }
            if let Some((a, w)) = prior {
                let d = [
                    a.x - pose.x,
                    a.y - pose.y,
                    normalize_angle(a.theta - pose.theta),
                ];
                for i in 0..3 {
                    h[(i, i)] += w;
                    g[i] += w * d[i];
                    c += w * d[i] * d[i];
                }
            }
            (c, h, g)
        };
        let (mut cost, mut h, mut g) = linearise(pose);
        let mut lambda = 1e-3;
        for _ in 0..o.max_iterations {
            let mut damped = h;
            for i in 0..3 {
                damped[(i, i)] += lambda * h[(i, i)].max(1e-9) + 1e-9;
            }
            let Some(step) = damped.lu().solve(&g) else {
                break;
            };
            if !step.iter().all(|v| v.is_finite()) {
                break;
            }
            let candidate = Pose2::new(pose.x + step[0], pose.y + step[1], pose.theta + step[2]);
            let (c2, h2, g2) = linearise(candidate);
            if c2 < cost {
                pose = candidate;
                cost = c2;
                h = h2;
                g = g2;
                lambda = (lambda * 0.3).max(1e-6);
                if step[0].hypot(step[1]) + step[2].abs() < o.convergence {
                    break;
                }
            } else {
                lambda *= 10.0;
                if lambda > 1e4 {
                    break;
                }
            }
        }
        pose
    }

    /// Fraction of points landing in observed cells that lie on mapped structure.
    fn quality(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        pose: Pose2,
    ) -> (f32, usize) {
        let thr = self.evidence;
        let coarse = pyramid.level(grid, 1.min(pyramid.level_count() - 1));
        let limits = *grid.limits();
        let mut inliers = 0usize;
        let mut known = 0usize;
        for p in points {
            let w = pose.transform(*p);
            let (u, v) = coarse.limits().to_grid(w);
            let q = coarse.quad(CellIndex::new(floor_i32(u), floor_i32(v)));
            if q[0].max(q[1]).max(q[2]).max(q[3]) >= thr {
                inliers += 1;
                known += 1;
            } else if grid.get(limits.cell_of(w)) >= 0.0 {
                known += 1;
            }
        }
        if known == 0 {
            return (0.0, 0);
        }
        (inliers as f32 / known as f32, known)
    }

    /// Exhaustive correlative search around `center` on a coarse level; leaves the
    /// best-scoring poses, at least one step apart, in `self.candidates`.
    fn search(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        center: Pose2,
        interval: Option<f64>,
    ) {
        let o = self.options;
        let level = pyramid.level(grid, o.search_level.min(pyramid.level_count() - 1));
        let res = level.limits().resolution();
        // Subsample evenly.
        self.search_points.clear();
        let stride = points.len().div_ceil(o.search_points.max(1)).max(1);
        self.search_points
            .extend(points.iter().step_by(stride).copied());
        // Angular step: a cell at the typical far range.
        let far = far_range(&self.search_points, &mut self.ranges)
            .unwrap_or(1.0)
            .max(0.5);
        let dtheta = (res / far).clamp(0.005, 0.05);
        let (linear, angular) = match interval.filter(|dt| *dt > 0.0 && dt.is_finite()) {
            Some(dt) => (
                (o.search_max_speed * dt)
                    .clamp(0.3_f64.min(o.search_linear_window), o.search_linear_window),
                (o.search_max_turn_rate * dt).clamp(
                    0.4_f64.min(o.search_angular_window),
                    o.search_angular_window,
                ),
            ),
            None => (o.search_linear_window, o.search_angular_window),
        };
        let na = (angular / dtheta).ceil() as i32;
        let nl = (linear / res).ceil() as i32;
        let k = o.search_candidates.max(1);
        self.candidates.clear();
        // The translations step by one cell of the level, so a point's cell under
        // offset (ix, iy) is its cell at the centre plus (ix, iy): per heading the
        // points are placed once, and every offset reads a dense copy of the cells
        // under the window instead of looking each cell up in the tiles.
        let n = self.search_points.len();
        if n == 0 {
            return;
        }
        let limits = *level.limits();
        self.search_cells.clear();
        let mut lo = CellIndex::new(i32::MAX, i32::MAX);
        let mut hi = CellIndex::new(i32::MIN, i32::MIN);
        for ia in -na..=na {
            let theta = normalize_angle(center.theta + f64::from(ia) * dtheta);
            let at = Pose2::new(center.x, center.y, theta);
            for p in &self.search_points {
                let c = limits.cell_of(at.transform(*p));
                lo = CellIndex::new(lo.x.min(c.x), lo.y.min(c.y));
                hi = CellIndex::new(hi.x.max(c.x), hi.y.max(c.y));
                self.search_cells.push(c);
            }
        }
        let lo = CellIndex::new(lo.x.saturating_sub(nl), lo.y.saturating_sub(nl));
        let width = (i64::from(hi.x) + i64::from(nl) - i64::from(lo.x) + 1).max(0) as usize;
        let height = (i64::from(hi.y) + i64::from(nl) - i64::from(lo.y) + 1).max(0) as usize;
        level.copy_window(lo, width, height, &mut self.patch);
        let side = (2 * nl + 1) as usize;
        for (h, cells) in self.search_cells.chunks_exact(n).enumerate() {
            let ia = h as i32 - na;
            let theta = normalize_angle(center.theta + f64::from(ia) * dtheta);
            // The scores of all offsets of this heading, a point at a time: each
            // point adds a side x side block of the patch (summed in point order, as
            // a candidate's score would be).
            self.scores.clear();
            self.scores.resize(side * side, 0.0);
            for c in cells {
                // The block's lower-left cell, offset (-nl, -nl), in patch coordinates.
                let bx = (c.x - nl - lo.x) as usize;
                let by = (c.y - nl - lo.y) as usize;
                for (r, acc) in self.scores.chunks_exact_mut(side).enumerate() {
                    let start = (by + r) * width + bx;
                    if let Some(src) = self.patch.get(start..start + side) {
                        for (a, v) in acc.iter_mut().zip(src) {
                            *a += *v;
                        }
                    }
                }
            }
            for (i, score) in self.scores.iter().enumerate() {
                let ix = (i % side) as i32 - nl;
                let iy = (i / side) as i32 - nl;
                let tx = center.x + f64::from(ix) * res;
                let ty = center.y + f64::from(iy) * res;
                // Prefer candidates near the prediction on ties.
                let score = score - 1e-3 * (ix.abs() + iy.abs() + ia.abs()) as f32;
                let worst = self.candidates.last().map_or(f32::MIN, |c| c.0);
                if self.candidates.len() < k || score > worst {
                    let cand = Pose2::new(tx, ty, theta);
                    let near = |q: &Pose2| {
                        (q.x - tx).abs() <= res * 1.01
                            && (q.y - ty).abs() <= res * 1.01
                            && normalize_angle(q.theta - theta).abs() <= dtheta * 1.01
                    };
                    match self.candidates.iter().position(|(_, q)| near(q)) {
                        Some(j) => {
                            if let Some(c) = self.candidates.get_mut(j) {
                                if score > c.0 {
                                    *c = (score, cand);
                                }
                            }
                        }
                        None => {
                            if self.candidates.len() >= k {
                                self.candidates.pop();
                            }
                            self.candidates.push((score, cand));
                        }
                    }
                    self.candidates.sort_by(|a, b| b.0.total_cmp(&a.0));
                }
            }
        }
    }
}

/// The direction of the surface at each point of a scan that `which` takes across
/// its surface (robot frame, unit length), zero at the others: the principal
/// direction of the point and its neighbours on the same surface (each step shorter
/// than [`SAME_SURFACE`] times the range), out to [`TANGENT_SPAN`] (or
/// [`SAME_SURFACE`] times its range) either side or [`TANGENT_NEIGHBOURS`] points, when
/// they lie along a line (see [`principal_direction`]). A point is sparse when its
/// neighbours in the scan are all `sparse` or farther away. [`AcrossSurfaces::Sparse`]
/// takes only sparse points across (a dense point's wall is drawn solid); the others
/// every point. A point with no such line (a corner, clutter) gets zero and keeps its
/// whole gradient, but with [`AcrossSurfaces::Near`] a sparse one gets [`LEFT_OUT`].
fn surface_tangents(
    points: &[Point2],
    sparse: f64,
    which: AcrossSurfaces,
    out: &mut Vec<Point2>,
    memo: &mut Vec<[u8; 2]>,
) {
    out.clear();
    let same = |a: Point2, b: Point2| a.distance(b) <= SAME_SURFACE * a.x.hypot(a.y);
    // Whether point k and the point before (`[0]`) or after (`[1]`) lie on one surface,
    // as `same` judges from k: 0 not asked yet, 1 no, 2 yes. The points around k ask
    // it again and again, two hypotenuses each time: asked once (`memo` in
    // `ScanMatcher`), exp1 with loop closure 10.79 -> 10.68 G instructions, the hypot
    // calls' 133 -> 76 M of them.
    memo.clear();
    memo.resize(points.len(), [0; 2]);
    let mut same_as = |k: usize, side: usize, b: Point2| -> bool {
        match (memo.get_mut(k).and_then(|m| m.get_mut(side)), points.get(k)) {
            (Some(m), Some(a)) => {
                if *m == 0 {
                    *m = 1 + u8::from(same(*a, b));
                }
                *m == 2
            }
            _ => false,
        }
    };
    let none = Point2::new(0.0, 0.0);
    for (i, p) in points.iter().enumerate() {
        let before = i.checked_sub(1).and_then(|k| points.get(k));
        let is_sparse = [before, points.get(i + 1)]
            .into_iter()
            .flatten()
            .all(|q| p.distance(*q) >= sparse);
        if which == AcrossSurfaces::Nowhere || (which == AcrossSurfaces::Sparse && !is_sparse) {
            out.push(none);
            continue;
        }
        // Far off, a glancing wall's points are metres apart: the span grows with range.
        let span = TANGENT_SPAN.max(SAME_SURFACE * p.x.hypot(p.y));
        // From point `a` to its neighbour on `side` (0 before, 1 after).
        let mut reaches = |a: usize, side: usize| {
            let b = if side == 0 {
                a.checked_sub(1)
            } else {
                Some(a + 1)
            };
            b.and_then(|b| points.get(b))
                .is_some_and(|&b| same_as(a, side, b) && p.distance(b) <= span)
        };
        let mut lo = i;
        while lo > 0 && i - lo < TANGENT_NEIGHBOURS && reaches(lo, 0) {
            lo -= 1;
        }
        let mut hi = i;
        while hi - i < TANGENT_NEIGHBOURS && reaches(hi, 1) {
            hi += 1;
        }
        let window = points.get(lo..=hi).unwrap_or(&[]);
        let direction =
            principal_direction(window).unwrap_or(if which == AcrossSurfaces::Near && is_sparse {
                LEFT_OUT
            } else {
                none
            });
        out.push(direction);
    }
}

/// The direction along which `points` lie, if they do: end to end at least
/// [`TANGENT_MIN_LENGTH`] apart, and spread across their principal direction by no
/// more than [`TANGENT_THINNESS`] of their spread along it.
fn principal_direction(points: &[Point2]) -> Option<Point2> {
    let (first, last) = (points.first()?, points.last()?);
    if first.distance(*last) < TANGENT_MIN_LENGTH {
        return None;
    }
    let n = points.len() as f64;
    let (mx, my) = points
        .iter()
        .fold((0.0, 0.0), |(x, y), p| (x + p.x / n, y + p.y / n));
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (dx, dy) = (p.x - mx, p.y - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    // The eigenvalues of the scatter matrix [[sxx, sxy], [sxy, syy]].
    let half_trace = 0.5 * (sxx + syy);
    let root = (0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy).sqrt();
    let (major, minor) = (half_trace + root, (half_trace - root).max(0.0));
    if minor > TANGENT_THINNESS * TANGENT_THINNESS * major {
        return None;
    }
    let (vx, vy) = if sxy.abs() > 1e-12 {
        (major - syy, sxy)
    } else if sxx >= syy {
        (1.0, 0.0)
    } else {
        (0.0, 1.0)
    };
    let norm = vx.hypot(vy);
    (norm > 0.0).then(|| Point2::new(vx / norm, vy / norm))
}

/// A point is sparse (see [`surface_tangents`]) when its neighbours in the scan are
/// at least this many cells away. 3, measured with 1.5 too (a build not kept): on
/// the simulated 104 m corridor of the test
/// `a_fast_scanner_walks_a_corridor_with_fewer_doors` (before
/// [`MatcherOptions::across_all_surfaces_within`]), 83.1 m of the 97 m
/// walked with 3 and 93.9 m with 1.5 (10.8 m with neither); but over six seeds of
/// the benchmark logs, loop-closure ATE summed 4.79 and 4.01 m (mean of each three)
/// with 3, 5.13 and 4.49 m with 1.5, against 4.80 and 4.14 m with neither.
const SPARSE_CELLS: f64 = 3.0;
/// The tangent of a point left out of the refinement (see [`surface_tangents`]).
const LEFT_OUT: Point2 = Point2::new(f64::NAN, f64::NAN);
/// Neighbouring points of a scan farther apart than this times their range are taken
/// to lie on different surfaces. 0.25: a wall seen at 76 deg from its normal by a 1
/// deg scanner (the benchmark logs' SICK) is still one surface.
const SAME_SURFACE: f64 = 0.25;
/// How far either side of a point its surface's direction is fitted (m), or
/// [`SAME_SURFACE`] times its range if more.
const TANGENT_SPAN: f64 = 0.3;
/// ... over at most this many neighbours either side.
const TANGENT_NEIGHBOURS: usize = 8;
/// The least length of a fitted stretch, end to end (m).
const TANGENT_MIN_LENGTH: f64 = 0.1;
/// The most spread across a fitted line, as a fraction of the spread along it.
const TANGENT_THINNESS: f64 = 0.15;

/// Of a scan's points at `pose` (`grid_from_robot`; `sensor` is the sensor's origin in
/// the robot frame), how many hit a surface of `grid` from behind, and how many the
/// map can judge: `(behind, judged)`.
///
/// A point hits from behind when the map holds free space `probe` beyond it along its
/// beam and none `probe` before it: the map saw that surface from its other side. A
/// wall seen from one room is a face of hits with free space in front; a scan from
/// the room behind that wall, matched against it, lays the wall's far face onto the
/// near one, a wall's thickness off, and every other point of that scan falls on
/// cells the map never saw, so the match scores as well as a right one. A point is
/// judged when its cell is observed or the cell beyond it is free.
pub fn seen_from_behind(
    grid: &ProbabilityGrid,
    points: &[Point2],
    sensor: Point2,
    pose: Pose2,
    probe: f64,
) -> (usize, usize) {
    let limits = grid.limits();
    let value = |p: Point2| grid.get(limits.cell_of(p));
    let free = |p: Point2| (0.0..FREE_BELOW).contains(&value(p));
    let origin = pose.transform(sensor);
    let (mut behind, mut judged) = (0, 0);
    for p in points.iter().map(|p| pose.transform(*p)) {
        let (dx, dy) = (p.x - origin.x, p.y - origin.y);
        let range = dx.hypot(dy);
        if !range.is_finite() || range <= 1e-9 {
            continue;
        }
        let (ux, uy) = (probe * dx / range, probe * dy / range);
        let beyond = free(Point2::new(p.x + ux, p.y + uy));
        if value(p) < 0.0 && !beyond {
            continue;
        }
        judged += 1;
        if beyond && !free(Point2::new(p.x - ux, p.y - uy)) {
            behind += 1;
        }
    }
    (behind, judged)
}

/// Cost, Gauss-Newton Hessian approximation and gradient of the Hector objective at
/// `pose` (Kohlbrecher et al. 2011, eqs. 7-13). With `tangents` (one per point, see
/// [`surface_tangents`]; empty for none) a point's map gradient keeps only its part
/// across the point's surface.
fn normal_equations(
    level: Level<'_>,
    points: &[Point2],
    tangents: &[Point2],
    pose: Pose2,
) -> (f64, Matrix3<f64>, Vector3<f64>) {
    // One loop per storage, so that the hot loop reads its cells without a branch
    // on how they are held.
    match level {
        Level::Fine(l, g) => match g.zero_unknown() {
            ZeroUnknown::Exact(r) => normal_equations_on(&l, &r, points, tangents, pose),
            ZeroUnknown::Coded(r) => normal_equations_on(&l, &r, points, tangents, pose),
        },
        Level::Coarse(l, g) => normal_equations_on(&l, g, points, tangents, pose),
    }
}

/// The points of `points` (scan order) at least `spacing` from the last one kept, the
/// first kept, into `out`; their tangents into `out_tangents` when `tangents` has one
/// per point (else it is left empty, as `normal_equations` takes it). Points whose
/// tangent marks them left out (NaN) are passed over. Returns how many points were not
/// left out: the ones those kept stand for.
fn thin(
    points: &[Point2],
    tangents: &[Point2],
    spacing: f64,
    out: &mut Vec<Point2>,
    out_tangents: &mut Vec<Point2>,
) -> usize {
    out.clear();
    out_tangents.clear();
    let with_tangents = tangents.len() == points.len();
    let s2 = spacing * spacing;
    let mut used = 0;
    for (i, p) in points.iter().enumerate() {
        let tangent = tangents.get(i).filter(|_| with_tangents);
        if tangent.is_some_and(|t| t.x.is_nan()) {
            continue;
        }
        used += 1;
        if out
            .last()
            .is_some_and(|l| (p.x - l.x).powi(2) + (p.y - l.y).powi(2) < s2)
        {
            continue;
        }
        out.push(*p);
        if let Some(t) = tangent {
            out_tangents.push(*t);
        }
    }
    used
}

/// Bilinear value and gradient (per metre) at a world point of the grid `grid`, whose
/// cells `limits` gives.
#[inline(always)]
fn sample<R: QuadReader>(
    limits: &MapLimits,
    grid: &mut QuadCursor<'_, R>,
    p: Point2,
) -> (f32, f32, f32) {
    let (u, v) = limits.to_grid(p);
    let c = CellIndex::new(floor_i32(u), floor_i32(v));
    let (a, b) = ((u - f64::from(c.x)) as f32, (v - f64::from(c.y)) as f32);
    let q = grid.quad(c);
    let m = (1.0 - b) * ((1.0 - a) * q[0] + a * q[1]) + b * ((1.0 - a) * q[2] + a * q[3]);
    let du = (1.0 - b) * (q[1] - q[0]) + b * (q[3] - q[2]);
    let dv = (1.0 - a) * (q[2] - q[0]) + a * (q[3] - q[1]);
    let s = limits.cells_per_metre() as f32;
    (m, du * s, dv * s)
}

/// [`normal_equations`] on one level's grid.
fn normal_equations_on(
    limits: &MapLimits,
    grid: &impl QuadReader,
    points: &[Point2],
    tangents: &[Point2],
    pose: Pose2,
) -> (f64, Matrix3<f64>, Vector3<f64>) {
    let (s, c) = pose.theta.sin_cos();
    let mut sums = NormalSums::default();
    let mut cursor = QuadCursor::new(grid);
    // The points with a tangent, then any without, in scan order: two loops without a
    // per-point lookup of the tangent.
    let (with, without) = points.split_at(tangents.len().min(points.len()));
    for (p, t) in with.iter().zip(tangents) {
        if t.x.is_nan() {
            continue;
        }
        sums.add(limits, &mut cursor, (s, c), pose, *p, Some(*t));
    }
    for p in without {
        sums.add(limits, &mut cursor, (s, c), pose, *p, None);
    }
    let (h, g) = (sums.h, sums.g);
    let hm = Matrix3::new(h[0], h[1], h[2], h[1], h[3], h[4], h[2], h[4], h[5]);
    (sums.cost, hm, Vector3::new(g[0], g[1], g[2]))
}

/// The running sums of [`normal_equations_on`]: the cost, the upper triangle of
/// `J^T J` and `J^T r`.
#[derive(Debug, Default)]
struct NormalSums {
    cost: f64,
    h: [f64; 6],
    g: [f64; 3],
}

impl NormalSums {
    /// Adds the term of robot-frame point `p` at `pose` (`sin_cos` its heading's),
    /// its gradient taken across `tangent` if given.
    #[inline(always)]
    fn add<R: QuadReader>(
        &mut self,
        limits: &MapLimits,
        cursor: &mut QuadCursor<'_, R>,
        (s, c): (f64, f64),
        pose: Pose2,
        p: Point2,
        tangent: Option<Point2>,
    ) {
        let w = Point2::new(c * p.x - s * p.y + pose.x, s * p.x + c * p.y + pose.y);
        let (m, dx, dy) = sample(limits, cursor, w);
        let r = f64::from(1.0 - m);
        self.cost += r * r;
        let (mut dx, mut dy) = (f64::from(dx), f64::from(dy));
        if let Some(t) = tangent {
            // The tangent in the world frame; the gradient less its part along it.
            let (tx, ty) = (c * t.x - s * t.y, s * t.x + c * t.y);
            let along = dx * tx + dy * ty;
            dx -= along * tx;
            dy -= along * ty;
        }
        if dx == 0.0 && dy == 0.0 {
            return;
        }
        let jt = dx * (-s * p.x - c * p.y) + dy * (c * p.x - s * p.y);
        let j = [dx, dy, jt];
        let h = &mut self.h;
        h[0] += j[0] * j[0];
        h[1] += j[0] * j[1];
        h[2] += j[0] * j[2];
        h[3] += j[1] * j[1];
        h[4] += j[1] * j[2];
        h[5] += j[2] * j[2];
        let g = &mut self.g;
        g[0] += j[0] * r;
        g[1] += j[1] * r;
        g[2] += j[2] * r;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::GridOptions;
    use crate::update::{LateralInhibition, LateralInhibitionOptions};

    /// A room 6 x 3.5 m with two boxes, as range data seen from `pose`.
    fn room_points(pose: Pose2) -> Vec<Point2> {
        let segs = [
            (Point2::new(-3.0, -1.75), Point2::new(3.0, -1.75)),
            (Point2::new(3.0, -1.75), Point2::new(3.0, 1.75)),
            (Point2::new(3.0, 1.75), Point2::new(-3.0, 1.75)),
            (Point2::new(-3.0, 1.75), Point2::new(-3.0, -1.75)),
            (Point2::new(1.0, 0.5), Point2::new(1.5, 0.5)),
            (Point2::new(1.5, 0.5), Point2::new(1.5, 1.0)),
            (Point2::new(-1.5, -1.0), Point2::new(-1.0, -0.6)),
        ];
        points_of(&segs, pose)
    }

    /// A corridor 1.8 m wide, far longer than the 5.6 m range, off the cell borders.
    const CORRIDOR: [(Point2, Point2); 2] = [
        (Point2::new(-30.0, -0.91), Point2::new(30.0, -0.91)),
        (Point2::new(-30.0, 0.89), Point2::new(30.0, 0.89)),
    ];

    /// Range data of the segments seen from `pose` by a URG-04LX (682 beams, 5.6 m).
    fn points_of(segs: &[(Point2, Point2)], pose: Pose2) -> Vec<Point2> {
        scan_of(segs, pose, (682, -2.09, 0.006136), 5.6)
    }

    /// Range data of the segments seen from `pose` by a sensor of `beams` (count, first
    /// angle, step in rad) and range `range_max` (m).
    fn scan_of(
        segs: &[(Point2, Point2)],
        pose: Pose2,
        beams: (u32, f64, f64),
        range_max: f64,
    ) -> Vec<Point2> {
        let mut pts = Vec::new();
        for i in 0..beams.0 {
            let a = beams.1 + f64::from(i) * beams.2;
            let dir = Point2::new((pose.theta + a).cos(), (pose.theta + a).sin());
            let mut best = f64::INFINITY;
            for &(p, q) in segs {
                // Ray-segment intersection.
                let e = Point2::new(q.x - p.x, q.y - p.y);
                let den = dir.x * e.y - dir.y * e.x;
                if den.abs() < 1e-12 {
                    continue;
                }
                let w = Point2::new(p.x - pose.x, p.y - pose.y);
                let t = (w.x * e.y - w.y * e.x) / den;
                let u = (w.x * dir.y - w.y * dir.x) / den;
                if t > 0.0 && (0.0..=1.0).contains(&u) && t < best {
                    best = t;
                }
            }
            if best < range_max {
                pts.push(Point2::new(best * a.cos(), best * a.sin()));
            }
        }
        pts
    }

    /// Room A, x in [-3, -0.1], and room B, x in [0.1, 3], with a 0.2 m wall between.
    fn room(a: bool) -> Vec<(Point2, Point2)> {
        let (x0, x1) = if a { (-3.0, -0.1) } else { (0.1, 3.0) };
        let p = Point2::new;
        vec![
            (p(x0, -1.51), p(x1, -1.51)),
            (p(x1, -1.51), p(x1, 1.49)),
            (p(x1, 1.49), p(x0, 1.49)),
            (p(x0, 1.49), p(x0, -1.51)),
        ]
    }

    #[test]
    fn a_wall_seen_from_its_other_side_is_hit_from_behind() {
        let seen_from_a = Pose2::new(-1.5, 0.0, 0.3);
        let (grid, _) = map_from(&[(seen_from_a, points_of(&room(true), seen_from_a))]);
        let share = |(behind, judged): (usize, usize)| behind as f64 / judged.max(1) as f64;
        let probe = 0.12;
        // Room A's own scans, at their place, see its walls from the front.
        let again = Pose2::new(-1.2, 0.3, -0.5);
        let a = seen_from_behind(
            &grid,
            &points_of(&room(true), again),
            Point2::new(0.0, 0.0),
            again,
            probe,
        );
        assert!(a.1 > 300 && share(a) < 0.02, "{a:?}");
        // From room B, at its true place, its wall onto A falls behind A's face,
        // where the map saw nothing: no point hits anything from behind.
        let in_b = Pose2::new(1.5, 0.0, std::f64::consts::PI);
        let scan_b = points_of(&room(false), in_b);
        let right = seen_from_behind(&grid, &scan_b, Point2::new(0.0, 0.0), in_b, probe);
        assert_eq!(right.0, 0, "{right:?}");
        // Laid 0.2 m towards A, that wall is A's face, hit from behind.
        let off = Pose2::new(1.3, 0.0, std::f64::consts::PI);
        let wrong = seen_from_behind(&grid, &scan_b, Point2::new(0.0, 0.0), off, probe);
        assert!(wrong.1 > 50 && share(wrong) > 0.8, "{wrong:?}");
    }

    fn build_map() -> (ProbabilityGrid, MatchPyramid) {
        map_of(&room_points(Pose2::IDENTITY))
    }

    fn map_of(pts: &[Point2]) -> (ProbabilityGrid, MatchPyramid) {
        map_from(&[(Pose2::IDENTITY, pts.to_vec())])
    }

    /// A lateral-inhibition map of scans (`world_from_robot`, points), each drawn 20 times.
    fn map_from(scans: &[(Pose2, Vec<Point2>)]) -> (ProbabilityGrid, MatchPyramid) {
        let mut grid = ProbabilityGrid::new(&GridOptions::default()).unwrap();
        let mut pyr = MatchPyramid::new(grid.limits(), 4);
        let mut li = LateralInhibition::new(LateralInhibitionOptions::default());
        let mut changed = Vec::new();
        for (pose, pts) in scans {
            let hits: Vec<Point2> = pts.iter().map(|p| pose.transform(*p)).collect();
            for _ in 0..20 {
                li.insert(&mut grid, pose.translation(), &hits);
                grid.take_changed(&mut changed);
                pyr.refresh(&grid, &changed);
            }
        }
        (grid, pyr)
    }

    /// Matches the room seen from each of `truths` from the origin with `options`:
    /// each is accepted and lands on its truth, and without the correlative search
    /// when `unsearched` says so.
    fn assert_recovers(options: MatcherOptions, truths: &[Pose2], unsearched: bool) {
        let (grid, pyr) = build_map();
        let mut m = ScanMatcher::new(options, 0.05);
        for truth in truths {
            let pts = room_points(*truth);
            let r = m.match_scan(
                &grid,
                &pyr,
                &pts,
                &Prediction::starting_at(Pose2::IDENTITY, None),
            );
            assert!(r.accepted, "{truth:?}: {r:?}");
            assert!(!(unsearched && r.searched), "{truth:?}: {r:?}");
            assert!(
                (r.pose.x - truth.x).abs() < 0.02
                    && (r.pose.y - truth.y).abs() < 0.02
                    && (r.pose.theta - truth.theta).abs() < 0.01,
                "{truth:?} -> {r:?}"
            );
        }
    }

    #[test]
    fn recovers_known_offsets_and_rotations() {
        let truths = [
            Pose2::new(0.1, -0.05, 0.03),
            Pose2::new(-0.15, 0.1, -0.08),
            Pose2::new(0.3, 0.2, 0.0),
            Pose2::new(0.0, 0.0, 0.2),
        ];
        assert_recovers(MatcherOptions::default(), &truths, false);
    }

    #[test]
    fn thinning_keeps_points_a_spacing_apart_and_counts_those_they_stand_for() {
        let pts = room_points(Pose2::new(0.3, -0.2, 0.4));
        let spacing = 0.16;
        let (mut out, mut out_t) = (Vec::new(), Vec::new());
        let used = thin(&pts, &[], spacing, &mut out, &mut out_t);
        assert_eq!(used, pts.len());
        assert!(out_t.is_empty());
        assert_eq!(out.first(), pts.first());
        assert!(out.len() < pts.len() / 3, "{} of {}", out.len(), pts.len());
        // Each point passed over lies within the spacing of the last one kept before
        // it; each kept one at least the spacing from the one kept before it.
        let mut k = 0;
        for p in &pts {
            if out.get(k + 1) == Some(p) {
                assert!(p.distance(out[k]) >= spacing);
                k += 1;
            } else if out[k] != *p {
                assert!(p.distance(out[k]) < spacing);
            }
        }
        assert_eq!(k + 1, out.len());
        // Points whose tangent leaves them out are neither kept nor counted, and the
        // tangents stay beside their points.
        let tangents: Vec<Point2> = (0..pts.len())
            .map(|i| {
                if i % 2 == 0 {
                    Point2::new(f64::NAN, 0.0)
                } else {
                    Point2::new(i as f64, 0.0)
                }
            })
            .collect();
        let used = thin(&pts, &tangents, spacing, &mut out, &mut out_t);
        assert_eq!(used, pts.len() / 2);
        assert_eq!(out.len(), out_t.len());
        for (p, t) in out.iter().zip(&out_t) {
            assert_eq!(pts[t.x as usize], *p);
        }
    }

    #[test]
    fn thinned_coarse_levels_recover_known_offsets() {
        let options = MatcherOptions {
            coarse_point_spacing: 0.5,
            ..MatcherOptions::default()
        };
        let truths = [
            Pose2::new(0.1, -0.05, 0.03),
            Pose2::new(-0.15, 0.1, -0.08),
            Pose2::new(0.3, 0.2, 0.0),
        ];
        assert_recovers(options, &truths, true);
    }

    #[test]
    fn a_candidate_refined_with_fewer_coarse_points_lands_where_every_point_does() {
        let (grid, pyr) = build_map();
        let options = MatcherOptions {
            candidate_coarse_point_spacing: 0.5,
            ..MatcherOptions::default()
        };
        let mut m = ScanMatcher::new(options, 0.05);
        let truth = Pose2::new(0.12, -0.07, 0.05);
        let pts = room_points(truth);
        // A branch and bound's answer: a cell or two and a few steps of heading off.
        let start = Pose2::new(0.2, -0.1, 0.04);
        let (every, q0, _) = m.refine_only(&grid, &pyr, &pts, start);
        let (fewer, q1, _) = m.refine_candidate(&grid, &pyr, &pts, start);
        for (pose, q) in [(every, q0), (fewer, q1)] {
            assert!(q > 0.95, "{pose:?} {q}");
            assert!(
                pose.translation().distance(truth.translation()) < 0.01,
                "{pose:?}"
            );
            assert!((pose.theta - truth.theta).abs() < 0.005, "{pose:?}");
        }
    }

    #[test]
    fn search_recovers_a_fast_turn_that_refinement_alone_misses() {
        let (grid, pyr) = build_map();
        let truth = Pose2::new(0.2, -0.1, 0.45);
        let pts = room_points(truth);
        // With only the two finest levels the basin of refinement is a few cells wide.
        let two_levels = MatcherOptions {
            levels: 2,
            ..Default::default()
        };
        let no_search = MatcherOptions {
            search_below_quality: 0.0,
            ..two_levels
        };
        let r = ScanMatcher::new(no_search, 0.05).match_scan(
            &grid,
            &pyr,
            &pts,
            &Prediction::starting_at(Pose2::IDENTITY, None),
        );
        assert!(
            (r.pose.theta - truth.theta).abs() > 0.05,
            "refinement alone: {r:?}"
        );
        let mut m = ScanMatcher::new(two_levels, 0.05);
        let r = m.match_scan(
            &grid,
            &pyr,
            &pts,
            &Prediction::starting_at(Pose2::IDENTITY, None),
        );
        assert!(r.searched && r.accepted, "{r:?}");
        assert!((r.pose.theta - truth.theta).abs() < 0.01, "{r:?}");
        assert!(
            r.pose.translation().distance(truth.translation()) < 0.03,
            "{r:?}"
        );
    }

    /// A scan that fits two poses in part, `at_prediction` tenths of its points seen
    /// from the prediction (the identity) and the rest from a pose turned 0.45 rad.
    fn split_scan(at_prediction: usize) -> (Vec<Point2>, Pose2) {
        let turned = Pose2::new(0.2, -0.1, 0.45);
        let (a, b) = (room_points(Pose2::IDENTITY), room_points(turned));
        let pts = (0..a.len().min(b.len()))
            .map(|i| if i % 10 < at_prediction { a[i] } else { b[i] })
            .collect();
        (pts, turned)
    }

    /// Where the predicted pose fits, the search's better but middling candidate must
    /// reach the floor to replace it; where it fits poorly, the floor does not hold
    /// the search back; and a zero floor (no odometry) changes nothing.
    #[test]
    fn a_poor_jump_needs_the_floor_only_where_the_prediction_fits() {
        let (grid, pyr) = build_map();
        // Two levels: refinement alone stays near the prediction (see the fast-turn test).
        let options = MatcherOptions {
            levels: 2,
            ..Default::default()
        };
        let mut m = ScanMatcher::new(options, 0.05);
        let at = |floor: f32| Prediction {
            jump_floor: floor,
            fits_at: 0.6,
            ..Prediction::starting_at(Pose2::IDENTITY, Some(0.1))
        };
        let near = |r: &MatchResult, p: Pose2| {
            r.pose.translation().distance(p.translation()) < 0.05
                && (r.pose.theta - p.theta).abs() < 0.02
        };
        // Four tenths at the prediction: its refinement is accepted (measured: quality
        // 0.68), and the turned pose, which explains more points (0.81), is the jump
        // a zero floor takes and a floor of 0.85 refuses.
        let (pts, turned) = split_scan(4);
        let free = m.match_scan(&grid, &pyr, &pts, &at(0.0));
        let held = m.match_scan(&grid, &pyr, &pts, &at(0.85));
        assert!(
            free.searched && near(&free, turned) && free.quality < 0.85,
            "{free:?}"
        );
        assert!(
            held.accepted && near(&held, Pose2::IDENTITY) && held.quality >= 0.6,
            "{held:?}"
        );
        // Three tenths at the prediction: its refinement is accepted but does not
        // fit (measured: quality 0.51 against 0.6), and even a floor above the
        // turned pose's quality (0.92) lets the search go there.
        let (pts, turned) = split_scan(2);
        let r = m.match_scan(&grid, &pyr, &pts, &at(0.99));
        assert!(r.accepted && near(&r, turned) && r.quality < 0.99, "{r:?}");
    }

    #[test]
    fn search_scores_are_the_sums_of_the_cells_the_points_fall_in() {
        // The search reads a dense copy of the window; each candidate's score must
        // still be the plain sum over its points of the cell each one lands in (less
        // the tie-break), with candidates on both sides of the map's edge.
        let (grid, pyr) = build_map();
        let pts = room_points(Pose2::new(0.4, -0.3, 0.2));
        let mut m = ScanMatcher::new(MatcherOptions::default(), 0.05);
        for center in [Pose2::IDENTITY, Pose2::new(2.9, 1.6, -0.4)] {
            m.search(&grid, &pyr, &pts, center, Some(0.1));
            assert_eq!(m.candidates.len(), m.options.search_candidates);
            let level = pyr.level(&grid, m.options.search_level);
            let res = level.limits().resolution();
            for (score, pose) in &m.candidates {
                let sum: f32 = m
                    .search_points
                    .iter()
                    .map(|p| {
                        let c = level.limits().cell_of(pose.transform(*p));
                        level.quad(c)[0]
                    })
                    .sum();
                let steps = ((pose.x - center.x) / res).round().abs()
                    + ((pose.y - center.y) / res).round().abs();
                assert!(
                    (score - sum).abs() <= 1e-3 * (steps as f32 + 40.0) + 1e-3,
                    "{pose:?}: {score} against {sum}"
                );
            }
        }
    }

    #[test]
    fn rejects_a_scan_of_somewhere_else() {
        let (grid, pyr) = build_map();
        let mut m = ScanMatcher::new(MatcherOptions::default(), 0.05);
        // A round room of radius 1.2 m, unlike the rectangular one.
        let pts: Vec<Point2> = (0..300)
            .map(|i| {
                let a = f64::from(i) * std::f64::consts::TAU / 300.0;
                Point2::new(1.2 * a.cos(), 1.2 * a.sin())
            })
            .collect();
        let r = m.match_scan(
            &grid,
            &pyr,
            &pts,
            &Prediction::starting_at(Pose2::IDENTITY, None),
        );
        assert!(!r.accepted, "{r:?}");
    }

    /// Along a corridor the points say little, and the pull holds the prediction;
    /// across it and in heading they outweigh the pull and reach the truth.
    #[test]
    fn the_prior_holds_only_what_the_map_leaves_open() {
        // Mapped from 25 places along it, so that its walls run far beyond any scan.
        let scans: Vec<(Pose2, Vec<Point2>)> = (-12..=12)
            .map(|k| {
                let pose = Pose2::new(f64::from(k) * 0.5, 0.0, 0.0);
                (pose, points_of(&CORRIDOR, pose))
            })
            .collect();
        let (grid, pyr) = map_from(&scans);
        let mut m = ScanMatcher::new(MatcherOptions::default(), 0.05);
        let truth = Pose2::new(0.3, 0.06, 0.03);
        let pts = points_of(&CORRIDOR, truth);
        let predicted = Pose2::new(0.25, 0.0, 0.0);
        let n = pts.len() as f64;
        let mut refined = |weight: f64| {
            let prior = (weight > 0.0).then_some((predicted, weight * n));
            m.refine(&grid, &pyr, &pts, predicted, prior, 0.0)
        };
        let (free, pulled, held) = (refined(0.0), refined(1.0), refined(1e4));
        let slide = |p: Pose2| (p.x - predicted.x).abs();
        // Measured: the refinement slides 2.7 cm along with no pull, 1.4 cm with 1 per
        // point, and not at all with a pull that outweighs the points, which then holds
        // every direction.
        assert!(
            slide(pulled) < 0.7 * slide(free) && slide(held) < 1e-3,
            "{free:?} {pulled:?} {held:?}"
        );
        assert!(held.y.abs() < 0.005 && held.theta.abs() < 0.001, "{held:?}");
        // Across the corridor and in heading the points win, pull or not.
        for weight in [0.0, 0.5, 1.0] {
            let prediction = Prediction {
                prior_weight: weight,
                ..Prediction::starting_at(predicted, Some(0.1))
            };
            let r = m.match_scan(&grid, &pyr, &pts, &prediction);
            assert!(r.accepted, "{weight}: {r:?}");
            assert!(
                (r.pose.y - truth.y).abs() < 0.015 && (r.pose.theta - truth.theta).abs() < 0.005,
                "{weight}: {r:?}"
            );
        }
    }

    /// A UTM-30LX (40 Hz) walked 1 m down a corridor at 0.5 m/s, each scan predicted
    /// by exact odometry, matched, and drawn where it was matched. Far along the
    /// corridor the walls are a row of blobs a beam's spacing apart; each scan lands
    /// each far beam next to its own blob of the scan before, and with the whole
    /// gradient the pose is pulled back to it, scan after scan. Without doors
    /// nothing but odometry says how far the sensor went: taken across the walls'
    /// surfaces, the points leave it to the prior.
    #[test]
    fn sparse_hits_drawn_as_blobs_do_not_hold_a_walking_scanner_back() {
        // 3 m wide, a door 1 m wide and 0.5 m deep every 8 m, off the cell borders.
        let (s, n) = (-1.51, 1.49);
        let mut walls = Vec::new();
        for side in [s, n] {
            let out = if side < 0.0 { side - 0.5 } else { side + 0.5 };
            let mut x = -20.0;
            for k in 0..10 {
                let door = -16.0 + 8.0 * f64::from(k) + if side < 0.0 { 4.0 } else { 0.0 };
                walls.push((Point2::new(x, side), Point2::new(door, side)));
                walls.push((Point2::new(door, side), Point2::new(door, out)));
                walls.push((Point2::new(door, out), Point2::new(door + 1.0, out)));
                walls.push((Point2::new(door + 1.0, out), Point2::new(door + 1.0, side)));
                x = door + 1.0;
            }
            walls.push((Point2::new(x, side), Point2::new(80.0, side)));
        }
        let utm = (1081, -2.356_194, 0.004_363_3);
        let step = 0.0125;
        let walk = |walls: &[(Point2, Point2)], across: bool| {
            let mut grid = ProbabilityGrid::new(&GridOptions::default()).unwrap();
            let mut pyr = MatchPyramid::new(grid.limits(), 4);
            let mut li = LateralInhibition::new(LateralInhibitionOptions::default());
            let mut m = ScanMatcher::new(MatcherOptions::default(), 0.05);
            let mut changed = Vec::new();
            let mut estimate = Pose2::IDENTITY;
            for k in 0..=80 {
                let truth = Pose2::new(step * f64::from(k), 0.0, 0.0);
                let pts = scan_of(walls, truth, utm, 30.0);
                if k > 0 {
                    let guess = estimate * Pose2::new(step, 0.0, 0.0);
                    let prediction = Prediction {
                        pose: guess,
                        interval: Some(0.025),
                        margin_per_m: 0.1,
                        prior_weight: 0.5,
                        jump_floor: 0.0,
                        fits_at: 0.6,
                        across_surfaces: if across {
                            AcrossSurfaces::Near
                        } else {
                            AcrossSurfaces::Nowhere
                        },
                    };
                    let r = m.match_scan(&grid, &pyr, &pts, &prediction);
                    assert!(r.accepted, "{k}: {r:?}");
                    estimate = r.pose;
                }
                let hits: Vec<Point2> = pts.iter().map(|p| estimate.transform(*p)).collect();
                li.insert(&mut grid, estimate.translation(), &hits);
                grid.take_changed(&mut changed);
                pyr.refresh(&grid, &changed);
            }
            estimate.x
        };
        let (across, whole) = (walk(&walls, true), walk(&walls, false));
        let doorless = [
            (Point2::new(-20.0, s), Point2::new(80.0, s)),
            (Point2::new(-20.0, n), Point2::new(80.0, n)),
        ];
        let (across_doorless, whole_doorless) = (walk(&doorless, true), walk(&doorless, false));
        // Measured: 0.981 m of the metre across surfaces, 0.809 m with the whole
        // gradient; without doors 1.0005 m and 0.0007 m (and 0.0027 m when only the
        // sparse points were taken across, the dense ones keeping their whole
        // gradient, and the sparse without a surface too).
        assert!(across > 0.96 && whole < 0.9, "{across} {whole}");
        assert!(
            (across_doorless - 1.0).abs() < 0.01 && whole_doorless < 0.1,
            "{across_doorless} {whole_doorless}"
        );
    }

    /// Points along a line get its direction, sparse or dense (but dense ones only
    /// where every point is taken across); a corner gets none, and a point alone none
    /// or, near the last scan drawn, the mark that leaves it out.
    #[test]
    fn points_on_a_line_get_its_direction() {
        use AcrossSurfaces::{Everywhere, Near, Sparse};
        let along = Point2::new(2.0 / 5f64.sqrt(), 1.0 / 5f64.sqrt());
        let zero = Point2::new(0.0, 0.0);
        let (mut t, mut memo) = (Vec::new(), Vec::new());
        for (step, which, directed) in [
            (0.1, Sparse, true),
            (0.1, Near, true),
            (0.1, Everywhere, true),
            (0.01, Sparse, false),
            (0.01, Near, true),
            (0.01, Everywhere, true),
        ] {
            let line: Vec<Point2> = (0..30)
                .map(|k| Point2::new(2.0 + 2.0 * step * f64::from(k), 1.0 + step * f64::from(k)))
                .collect();
            surface_tangents(&line, 0.12, which, &mut t, &mut memo);
            assert_eq!(t.len(), line.len());
            for d in &t {
                let cross = d.x * along.y - d.y * along.x;
                let ok = if directed {
                    cross.abs() < 1e-9 && d.x.hypot(d.y) > 0.999
                } else {
                    *d == zero
                };
                assert!(ok, "{step} {which:?}: {d:?}");
            }
        }
        // A corner: the points either side of it lie along no one line.
        let corner = [
            Point2::new(3.0, -0.6),
            Point2::new(3.0, -0.4),
            Point2::new(3.0, -0.2),
            Point2::new(3.0, 0.0),
            Point2::new(2.8, 0.0),
            Point2::new(2.6, 0.0),
            Point2::new(2.4, 0.0),
        ];
        for which in [Sparse, Everywhere] {
            surface_tangents(&corner, 0.12, which, &mut t, &mut memo);
            assert_eq!(t.get(3), Some(&zero), "{which:?}: {t:?}");
        }
        // Its points are 0.2 m apart: sparse, and left out near the last scan drawn.
        surface_tangents(&corner, 0.12, Near, &mut t, &mut memo);
        assert!(t.get(3).is_some_and(|d| d.x.is_nan()), "{t:?}");
        surface_tangents(&corner, 0.3, Near, &mut t, &mut memo);
        assert_eq!(t.get(3), Some(&zero), "{t:?}");
        for which in [Sparse, Everywhere] {
            surface_tangents(&[Point2::new(4.0, 0.0)], 0.12, which, &mut t, &mut memo);
            assert_eq!(t, vec![zero], "{which:?}");
        }
        surface_tangents(&[Point2::new(4.0, 0.0)], 0.12, Near, &mut t, &mut memo);
        assert!(t.iter().all(|d| d.x.is_nan()), "{t:?}");
    }

    /// A pyramid built at once from a finished map is the one kept up to date while
    /// it was drawn, cell for cell on every level.
    #[test]
    fn a_rebuilt_pyramid_is_the_refreshed_one() {
        let (grid, refreshed) = map_from(&[
            (Pose2::IDENTITY, room_points(Pose2::IDENTITY)),
            (Pose2::new(1.3, -0.4, 0.3), room_points(Pose2::IDENTITY)),
        ]);
        let mut rebuilt = MatchPyramid::new(grid.limits(), 4);
        rebuilt.rebuild(&grid);
        assert_eq!(rebuilt.level_count(), refreshed.level_count());
        let mut compared = 0;
        for ((_, a), (_, b)) in refreshed.levels.iter().zip(&rebuilt.levels) {
            for (one, other) in [(a, b), (b, a)] {
                for (t, cells) in one.tiles() {
                    let o = TiledGrid::<f32>::tile_origin(t);
                    for (i, v) in cells.iter().enumerate() {
                        let c = CellIndex::new(
                            o.x + (i as i32 % TILE_SIZE),
                            o.y + (i as i32 / TILE_SIZE),
                        );
                        assert_eq!(*v, other.get(c), "{c:?}");
                        compared += usize::from(*v > 0.0);
                    }
                }
            }
        }
        // Measured: 828 occupied coarse cells compared (each twice).
        assert!(compared > 400, "{compared}");
    }

    /// Kept up to date scan by scan (each scan's changed cells come with repeats, a
    /// cell once per beam that crosses it), every coarse cell of every level is the
    /// maximum of its four children, and every child with evidence has its parent
    /// written.
    #[test]
    fn every_refreshed_coarse_cell_is_the_max_of_its_children() {
        let (grid, pyramid) = map_from(&[
            (Pose2::IDENTITY, room_points(Pose2::IDENTITY)),
            (Pose2::new(0.4, 0.2, 0.1), room_points(Pose2::IDENTITY)),
            (Pose2::new(-0.7, 0.3, -0.2), room_points(Pose2::IDENTITY)),
        ]);
        let mut checked = 0;
        for k in 1..pyramid.level_count() {
            let (fine, coarse) = (pyramid.level(&grid, k - 1), pyramid.level(&grid, k));
            for cy in -80..80 {
                for cx in -80..80 {
                    let q = fine.quad(CellIndex::new(2 * cx, 2 * cy));
                    let expect = q[0].max(q[1]).max(q[2]).max(q[3]);
                    assert_eq!(
                        coarse.quad(CellIndex::new(cx, cy))[0],
                        expect,
                        "{k} {cx} {cy}"
                    );
                    checked += usize::from(expect > 0.0);
                }
            }
        }
        // Measured: 548 coarse cells with evidence over the three levels.
        assert!(checked > 400, "{checked}");
    }

    /// Cell (-1, -1), whose key is u64::MAX, is refreshed on every level like any
    /// other.
    #[test]
    fn the_cell_below_left_of_the_origin_is_refreshed() {
        let mut grid = ProbabilityGrid::new(&crate::grid::GridOptions::default()).unwrap();
        let mut pyramid = MatchPyramid::new(grid.limits(), 4);
        grid.set(CellIndex::new(-2, -2), 0.9);
        let mut changed = Vec::new();
        grid.take_changed(&mut changed);
        pyramid.refresh(&grid, &changed);
        for k in 1..pyramid.level_count() {
            let v = pyramid.level(&grid, k).quad(CellIndex::new(-1, -1))[0];
            assert_eq!(v, 0.9, "level {k}");
        }
    }

    #[test]
    fn pyramid_levels_are_max_of_children() {
        let (grid, pyr) = build_map();
        for k in 1..4u32 {
            let lvl = pyr.level(&grid, k);
            let prev = pyr.level(&grid, k - 1);
            for (cx, cy) in [(0, 0), (10, 5), (-12, 3), (37, -21), (18, 10)] {
                let c = CellIndex::new(cx, cy);
                let q = prev.quad(CellIndex::new(cx * 2, cy * 2));
                let expect = q[0].max(q[1]).max(q[2]).max(q[3]);
                assert_eq!(lvl.quad(c)[0], expect);
            }
        }
    }
}
