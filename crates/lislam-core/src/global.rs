//! Global SLAM: the frontend's submaps tied together by a pose graph with loop closures.
//!
//! The frontend ([`Slam`] with submaps) gives locally consistent poses; every scan that
//! passes its motion filter becomes a node, chained to the previous node by the
//! frontend's relative pose. A submap is held in the graph by its first node (its frame
//! is that node's frontend pose). Each new node is searched, by branch and bound
//! ([`crate::loop_search`]), in the finished submaps near its estimate, and every newly
//! finished submap is searched for the older nodes near it; a match that scores well
//! and survives the frontend's refinement becomes a robust loop edge. The graph is
//! optimised every few nodes; the map handed out at the end is redrawn from the
//! optimised node poses with the same map updater, so it keeps the lateral inhibition's
//! thin walls.

use crate::graph::{CompactGraph, Edge, GraphError, OptimizeReport, OptimizerOptions, PoseGraph};
use crate::grid::{CellIndex, ProbabilityGrid, TiledGrid, TILE_SIZE};
use crate::loop_search::{
    Ambiguity, BranchAndBound, LoopSearchOptions, PrecomputedGrids, SearchWindow,
};
use crate::matcher::{MatchPyramid, ScanMatcher};
use crate::pose::{Point2, Pose2};
use crate::record::Record;
use crate::scan::LaserScan;
use crate::slam::{
    wide_search, Placement, RelocalizationOptions, ScanOutcome, ScanStatus, Slam, SlamError,
    SlamOptions, Submap,
};
use crate::stamp::Stamp;
use crate::update::{MapUpdater, UpdaterOptions};
use nalgebra::{Matrix2, Matrix3};
use serde::{Deserialize, Serialize};

/// The information of a loop edge: `loop_sigma` in the directions the match pins
/// down, weakened in a direction the map barely constrains (along a corridor) by the
/// ratio of the matching Hessian's eigenvalues, so that a corridor match corrects the
/// pose across the corridor without dragging it along. `hessian` is in the submap's
/// frame; the edge's translation error is in the matched pose's frame (heading
/// `theta`).
pub fn degeneracy_aware_information(
    hessian: &Matrix3<f64>,
    theta: f64,
    sigma: [f64; 3],
) -> Matrix3<f64> {
    let block = Matrix2::new(
        hessian[(0, 0)],
        hessian[(0, 1)],
        hessian[(1, 0)],
        hessian[(1, 1)],
    );
    let mut info = Matrix3::zeros();
    info[(2, 2)] = 1.0 / (sigma[2] * sigma[2]);
    let eigen = block.symmetric_eigen();
    let largest = eigen.eigenvalues.max();
    let (s, c) = theta.sin_cos();
    let to_pose = Matrix2::new(c, s, -s, c);
    let st = 1.0 / (sigma[0] * sigma[1]);
    for k in 0..2 {
        let ratio = if largest > 0.0 && largest.is_finite() {
            (eigen.eigenvalues[k] / largest).clamp(1e-4, 1.0)
        } else {
            1.0
        };
        let v = to_pose * eigen.eigenvectors.column(k);
        let outer = v * v.transpose() * (ratio * st);
        for r in 0..2 {
            for q in 0..2 {
                info[(r, q)] += outer[(r, q)];
            }
        }
    }
    info
}

/// Options of loop closure and the pose graph.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopClosureOptions {
    /// Run global SLAM; false maps with the frontend's single map, as the paper does
    /// (`--no-loop-closure`). Default true, on what each does where users map: with
    /// odometry, `lislam bench datasets --seeds 3` ATE summed over the 11 logs with a
    /// reference 3.46 m against the single map's 7.78 m on average (better on 7 logs,
    /// worse on Acapulco, 0.222 against 0.143 m, and Orebro); hand-held without
    /// odometry, the README's 10-lap walk of a room and a featureless corridor 0.41 m
    /// against 3.38 m. Without odometry on the sparse benchmark logs (a scan a metre
    /// apart) both are poor and swing with the matcher's settings (`--odometry none`:
    /// 198.7 m against 175.9 m summed; 146 against 153 m some versions ago). On the
    /// simulated 22 s walk (`lislam sim`, then `lislam map` and `lislam eval
    /// reference`) loop closure tracks closer too: RMSE 0.016 m against 0.020 m
    /// (0.045 against 0.022 m some versions ago).
    pub enabled: bool,
    /// Nodes per submap. Default 30, with `search_known_points` and
    /// `trim_after_trimmed`: `lislam bench datasets` (the corrected logs with
    /// synthetic odometry, see the README), loop-closure ATE summed over the 11 logs
    /// with a reference, 2.63 m against 4.08 m with 60 (the previous default), the
    /// Intel relations 0.044 against 0.054 m; on the README's simulated hand-held
    /// walk, 10 and 40 laps kept 17 and 27 submaps (ATE 0.49 and 0.48 m, 43 MB at
    /// 40, 41 MB with `max_search_grids`) against 8 and 11 with 60 (0.58 and 0.66 m,
    /// 38 MB). Without those two options,
    /// 30 against 60: 3.88 against 4.08 m, better on every log but Acapulco (1.44
    /// against 0.16 m: no loop edge at all, every one of its 3,029 searches below
    /// `min_score`, a 30-scan submap of that hall holding too little of what a scan
    /// sees), and the 10-lap walk kept 42 submaps. Measured before both, with
    /// `min_score` 0.4: 2.63 m with 30, 4.00 m with 60; with `min_score` 0.45 and no
    /// whole-map fallback: 10.4 / 3.97 / 6.33 / 3.08 / 10.2 / 17.2 m with 20 / 30 /
    /// 40 / 50 / 60 / 120, a few logs swinging from setting to setting, the Freiburg
    /// campus 0.29 m at 30 and 5.97 m at 60. On the walk, before the recheck and the
    /// wider coverage of `recheck_optimizations`, 10 and 40 laps kept 57 and 218
    /// submaps (59 and 231 MB) with 30 nodes, 22 and 124 (34 and 157 MB) with 40, and
    /// 8 and 17 (23 and 42 MB) with 60. Measured again at loop `min_score` 0.35 with
    /// 40: summed over seeds 1-3 / 4-6 3.070 / 3.025 m against 3.018 / 2.558 m
    /// (Acapulco, mean of three seeds, 0.221 / 0.351 m against 0.191 / 0.205 m);
    /// not taken.
    pub submap_nodes: usize,
    /// A node is searched in a submap whose centre is within this distance of it (m).
    /// Default 15, as Cartographer's `max_constraint_distance`. Measured from the
    /// nearest of the submap's nodes as well (a submap of sparse scans along a
    /// corridor is tens of metres long): 2.3 times the searches (Acapulco with loop
    /// closure 14.3 -> 16.9 s, run back to back) for 2 more Edmonton loops, ATE
    /// summed over the bench 3.381 -> 3.371 m, and the 10-lap simulated walk 0.587 ->
    /// 0.654 m; not taken.
    pub max_distance: f64,
    /// Half-width of the search window in x and y around the estimate (m). Default 4.
    pub linear_window: f64,
    /// Half-width of the search window in heading (rad). Default 0.3 (17 deg).
    pub angular_window: f64,
    /// Every this many nodes, a node is searched in a window that grows with the
    /// path travelled since the last loop edge (`wide_per_m` of it, at most
    /// `wide_window`), when that is wider than `linear_window`, in the submaps whose
    /// centre is within `max_distance` plus the extra width: the longer the run goes
    /// without a loop edge, the farther its estimate may have drifted from the place
    /// it is re-entering (the issue's "less often, in a wide window"). The checks
    /// are those of every candidate, the drift bound of `max_drift` included. 0:
    /// never.
    ///
    /// Default 2. On the infinite corridor (`lislam bench datasets --seeds 3`,
    /// synthetic odometry seeds 1-9, from `[synthetic_odometry] seed` 1, 4 and 7),
    /// the second pass down the main corridor came back metres to the side of the
    /// first and the 4 m window never reached it (seed 6: ATE 5.321 m, the main
    /// corridor twice in the map). Loop-closure ATE of the corridor, mean over seeds
    /// 1-3 / 4-6 / 7-9: without, 1.438 / 4.112 / 2.924 m; every fifth node, 0.990 /
    /// 1.810 / 2.920 m (seeds 5 and 9 still 3.533 and 6.673 m); every second node,
    /// 1.019 / 0.925 / 1.175 m (at worst 1.374 m, seed 9). Summed over the 11 logs,
    /// mean of each three seeds: 3.463 / 5.881 / 4.783 m without, 3.016 / 3.577 /
    /// 4.779 m with every fifth, 3.107 / 2.669 / 3.040 m with every second. The
    /// window grows beyond 4 m only after 80 m without a loop edge, so that only the
    /// corridor and the Freiburg campus changed: the campus 0.496 / 0.451 / 0.294 m
    /// without, 0.558 / 0.427 / 0.300 m with every second node (seed 3 0.498 ->
    /// 0.628 m). The Intel relations and the README's 10-lap walk came out the same;
    /// run alone, the campus took 27.6-28.8 s against 27.9-29.7 s with every fifth
    /// node, the corridor 15.6 against 14.3 s.
    /// A wider window for every node (`linear_window` 8, with the reach left at
    /// `max_distance`) had not joined the corridor's passes (an earlier version, seed
    /// 3: 4.88 against 5.03 m).
    pub wide_every: usize,
    /// See `wide_every` (m of half-width per m of path). Default 0.05: half the
    /// drift `max_drift` allows a candidate per metre of path between the submap and
    /// the node, so that a match at the edge of the window into a submap made before
    /// the stretch without loop edges still passes that check.
    pub wide_per_m: f64,
    /// See `wide_every`: the widest half-width (m). Default 10, as the
    /// relocalisation's window; at most 20 m (every fifth node), the corridor's mean
    /// over seeds 4-6 was 3.178 m against 1.810 m, over 7-9 2.950 m against 2.920 m.
    pub wide_window: f64,
    /// Least branch-and-bound score (mean dilated map value under the points) for a
    /// candidate. Default 0.35, with `min_quality` 0.95 behind it. Measured with the
    /// wider loop window, 0.35 against 0.4 over nine seeds of synthetic odometry
    /// (`lislam bench datasets --seeds 3 --config C` with `[synthetic_odometry] seed`
    /// 1, 4 and 7): loop-closure ATE summed over the 11 logs with a reference 3.018 /
    /// 2.558 / 3.008 m (mean of each three) against 3.107 / 2.669 / 3.040 m, Acapulco
    /// 0.191 / 0.205 / 0.191 against 0.222 / 0.233 / 0.247 m, the infinite corridor
    /// over seeds 7-9 1.218 against 1.175 m, no other log worse by more than 6 mm on
    /// average, loop precision 0.987 against 0.988 over 10 % more edges, the Intel
    /// relations alike (0.018-0.021 m, 0.51-0.53 deg over the nine seeds against
    /// 0.019-0.021 m, 0.51-0.54 deg), the README's 10-lap walk 0.397 against 0.393 m;
    /// Intel took 13.5-14.0 s against 12.2 s (`lislam map --synthetic-odometry`, back
    /// to back), Acapulco's first 300 scans 0.7 % more instructions. At 0.35 `search_known_points` still pays on the logs (all points: 2.984 /
    /// 2.681 m over seeds 1-3 / 4-6, Acapulco 0.251 / 0.270 m), although in the toy of
    /// the unit test `small_submaps_are_searched_with_the_points_they_can_explain`
    /// the all-points search, with fewer edges, now holds the trajectory as well.
    ///
    /// Measured before, 0.45 against 0.4 (before the wider loop window):
    /// 4.96 / 4.70 / 5.05 m at 0.45 and 4.80 / 4.14 / 4.81 m at 0.4 over the same
    /// seeds, lower on seven of the nine; Acapulco, whose searches in a hall of
    /// 30-scan submaps seldom reach 0.45 (6 loop edges from 2,746 searches, seed 1),
    /// 0.521 -> 0.303 m on average (worst 0.828 -> 0.497 m), the infinite corridor
    /// 2.71 -> 2.60 m, every other log within 3 cm on average, the Intel relations
    /// 0.0448 -> 0.0452 m on average; the 10-lap walk without odometry 0.465 ->
    /// 0.486 m, with the same 15 submaps kept (7.1 MB). With one seed: 4.11 m at
    /// 0.45, 4.00 m at 0.4 with the other defaults, but at 0.4 the laps unit test of
    /// this module kept 33 of 192 new nodes in the graph (it passes since the wider
    /// trimming of `recheck_optimizations`); with 30-node submaps 0.45 -> 0.4 was
    /// 3.97 -> 2.85 m (Acapulco finds no loop at 0.45). At 0.45 with `min_quality`
    /// 0.9 the two-lap test of this module took a loop edge 2 m off, to the parallel
    /// side of its block (score 0.46, refined quality 0.91): `min_quality` 0.95 keeps
    /// such edges out.
    pub min_score: f32,
    /// Least frontend match quality (inlier fraction) after refinement for a loop
    /// edge. Default 0.95: on the Intel log nine in ten right loop matches scored 0.97
    /// or more, while wrong ones went down to 0.85; with `min_score` 0.4 the two-lap
    /// test of this module took an edge 2 m off, to the parallel side of its block, at
    /// 0.936, and 0.95 keeps it out. Loop-closure ATE summed over the bench's 11 logs
    /// with a reference (30-node submaps): 2.59 m at 0.93, 2.63 m at 0.95 (Acapulco
    /// 0.29 -> 0.32 m).
    pub min_quality: f32,
    /// A candidate is refused when more than this share of the points its submap can
    /// judge hit a surface from behind (see [`crate::matcher::seen_from_behind`]): a
    /// scan from the far side of a wall, laid on the face the submap saw, a wall's
    /// thickness off, while its other points fall where the submap saw nothing and so
    /// cannot count against it. Above 1: never. Default 0.1. Measured: twin rooms
    /// 3.6 m apart on the simulator (the integration test `twin_rooms_do_not_make_a_loop`),
    /// of the loop edges taken with it off (printed by a build that had it, not kept,
    /// and judged against the truth), the 129 more than 0.1 m
    /// off the truth had a median of 0.35 of their judged points hit from behind, the
    /// 126 within 0.03 m 0.015; 0.1 refuses 120 of the former and 3 of the latter, and
    /// the loop-closure ATE goes from 0.086 to 0.027 m (frontend: 0.021 m); 0.05
    /// refuses 11 of the right ones. On the benchmark logs (`lislam bench datasets
    /// --seeds 3`, and with `[synthetic_odometry] seed = 4` for seeds 4-6), against
    /// the check off: the Intel relations 0.0195 against 0.0212 m on average over the
    /// six seeds, lower on each, 0.52 deg either way; loop precision on Intel 0.99
    /// against 0.98; ATE summed over the 11 logs lower on four seeds of six, mean 4.64
    /// against 4.62 m (the campus, seed 2, 0.47 -> 0.77 m; two other changes measured
    /// with it, not kept, moved that run to 0.78-0.81 m too). 0.05: the three sums
    /// of seeds 1-3 add up to 12.0 m against 10.2 m (the campus, seed 3, 2.01 m).
    pub max_seen_from_behind: f64,
    /// How far before and beyond a point its beam is looked along for free space (m)
    /// by `max_seen_from_behind`. Default 0.12: three 4 cm cells, past a wall's face
    /// in a lateral-inhibition map, short of the free space behind most walls
    /// between rooms (measured on the twin rooms: 0.06 separates right edges from wrong
    /// ones worse, 0.2 and 0.3 no better).
    pub behind_probe: f64,
    /// A candidate is ambiguous, and refused, when a pose at least
    /// `ambiguity_distance` away scores at least `max_ambiguity` times as well: along a
    /// corridor or between two alike doors a single scan cannot tell where it is.
    /// Default 0.9.
    pub max_ambiguity: f32,
    /// See `max_ambiguity` (m). Default 0.5.
    pub ambiguity_distance: f64,
    /// A candidate is implausible, and refused, when it moves the node by more than
    /// `max_drift` times the path length between the submap and the node, plus 0.5 m
    /// (m per m). Default 0.1: the frontend's drift on the benchmark logs stays well
    /// below 10 % of the distance travelled.
    pub max_drift: f64,
    /// ... or turns it by more than this times the path length, plus 0.1 rad (rad per
    /// m). Default 0.05.
    pub max_heading_drift: f64,
    /// Two candidates confirm each other when the corrections of the graph they imply
    /// move a node to within this distance of each other (m). Default 0.3.
    pub consistency_distance: f64,
    /// ... and within this angle (rad). Default 0.05.
    pub consistency_angle: f64,
    /// A finished submap is trimmed (its grids dropped and never searched, the scans of
    /// the nodes only it held left out of the final map, and past
    /// `keep_nodes_of_passes` those nodes taken out of the pose graph) when loop
    /// edges from `trim_min_loops` of its nodes tie it to a kept submap and at least
    /// this share of its occupied cells fall on observed cells of the kept submaps,
    /// those it is tied to and every other one finished more than `min_travel_gap`
    /// of path before it began: that place is mapped already. This bounds memory,
    /// search and optimisation time by the area mapped, not by the time spent in it.
    /// Default 0.9; above 1, never trim.
    pub trim_coverage: f64,
    /// See `trim_coverage`. Default 2.
    pub trim_min_loops: usize,
    /// A finished submap no loop edge ties to a kept one may be trimmed all the same,
    /// as covered by the kept submaps finished more than `min_travel_gap` of path
    /// before it (see `trim_coverage`), when the submap before it was trimmed and
    /// its nodes left the graph (its host had been passed more than
    /// `keep_nodes_of_passes` times): an area mapped over and over, where the
    /// stretch of a pass whose loop matches are refused as ambiguous (a featureless
    /// corridor) goes with the tied stretch before it, and memory would otherwise
    /// grow. On a first pass nothing before it was trimmed, so nothing unverified
    /// is. It has no host: its own nodes stay in the graph until `hang_untied_after`
    /// submaps later (on the README's walk, with loop candidates checked for points
    /// hit from behind, the graph grew by about 11 nodes a lap while they stayed for
    /// good, 1590 nodes after 80 laps). Default true: on the
    /// README's walk with 30-node submaps, 10 laps kept 17 submaps (ATE 0.49 m)
    /// against 41 without it (0.41 m); after any trimmed submap instead (a build
    /// that had it, not kept), 13 (0.48 m), but then 40 laps scored 0.87 m and
    /// Acapulco 0.82 m against 0.29 m (`lislam bench datasets`, loop closure). The
    /// benchmark logs are never passed that often: their figures are the same
    /// either way. It costs accuracy where it acts: the walk's 10-lap ATE 0.41 ->
    /// 0.49 m, and in the unit test of a room and a corridor the worst scan 0.33 ->
    /// 0.36 m off; bounded memory over the hour is the point.
    pub trim_after_trimmed: bool,
    /// A finished submap no loop edge ties to a kept one is trimmed all the same
    /// when at least `trim_coverage` of its occupied cells fall, at the graph's
    /// estimate, on observed cells of at least this many kept submaps finished more
    /// than `min_travel_gap` of path before it: that place has been kept that often
    /// already. A featureless corridor walked lap after lap, whose loop matches are
    /// refused as ambiguous, otherwise keeps a submap or two each pass whenever the
    /// one before was not trimmed (`trim_after_trimmed`). It hangs from the kept
    /// submap covering most of it, and past `keep_nodes_of_passes` its nodes leave
    /// the graph. 0: never. Default 3, measured on the README's simulated walk: 80
    /// laps (89 min) kept 17 submaps (9.1 MB held, 47 MB peak, 930 of 25,559 nodes in
    /// the graph, ATE 0.49 m) against 54 with 0 (20.6 MB, 69 MB, 2175 nodes, 0.48 m),
    /// 40 laps 16 against 18. It costs accuracy where it acts: in the unit test of a
    /// room and a corridor with odometry 2 % long, the worst scan is 0.27 m off
    /// against 0.22 m (0.80 against 0.36 m before loop candidates were checked for
    /// points hit from behind, `max_seen_from_behind`).
    pub untied_trim_depth: usize,
    /// An untied submap trimmed after a trimmed one (`trim_after_trimmed`) has no
    /// host, and its nodes stay in the graph; this many submaps later they leave it
    /// all the same, hanging from the kept submap that covers most of it, where they
    /// are then: the wait lets the submaps after it, to which frontend edges tie its
    /// nodes, close their loops and be optimised first. 0: never. Default 3, measured on the
    /// README's simulated walk (`lislam map`, ATE against the truth): 10 / 40 / 80
    /// laps with 510 / 540 / 585 nodes in the graph against 720 / 1155 / 1590 with 0
    /// (about 1 node a lap against 11), ATE 0.393 / 0.444 / 0.455 m against 0.409 /
    /// 0.46 / 0.47 m, 80 laps 40.4 MB peak against 42.5 MB; over simulator seeds 1-3
    /// of the 10 laps (`lislam sim --seed`), ATE 0.393 / 0.448 / 0.538 m against 0.409
    /// / 0.492 / 0.451 m (mean 0.460 against 0.451 m), with 1 0.438 / 0.575 / 0.488 m
    /// and 10 0.410 / 0.529 / 0.507 m. Hanging them at once (a build that had it, not
    /// kept) cost the corridor of `the_untied_submap_after_a_trimmed_pass_is_trimmed_too`
    /// 0.264 against 0.239 m worst; after 3 submaps, 0.193 m (0.231 m with 0).
    pub hang_untied_after: usize,
    /// A submap kept when finished is checked for trimming again after each of the
    /// next this many optimisations, unless submaps were trimmed against it (their
    /// nodes may hang from it): at its finish the graph has not yet been optimised
    /// with the loop edges of its own nodes, and a submap drawn while the frontend
    /// slid (along a featureless corridor, say) is where the frontend put it, off the
    /// kept submaps it maps again. 0: only when finished. Default 3. Measured on the
    /// README's simulated walk with 60-node submaps, together with the coverage by
    /// every older kept submap (see `trim_coverage`): 40 laps kept 11 submaps, 38 MB, ATE 0.66 m,
    /// against 17, 43 MB, 0.64 m before both (with this 0, the wider coverage alone:
    /// 19, 46 MB, 0.64 m; the recheck alone, in a build that had it without the wider
    /// coverage: 14, 41 MB, 0.68 m); 10 laps 8 kept, 23 MB, ATE 0.58
    /// m either way; `lislam bench datasets`, loop-closure ATE summed over the 11
    /// logs with a reference, 4.111 -> 4.076 m.
    pub recheck_optimizations: usize,
    /// The nodes of the first this many submaps trimmed as covered by one kept submap
    /// stay in the pose graph (their scans still leave the map); those of later
    /// passes leave it, hanging from the kept submap from then on. Default 2: the loop
    /// edges of the first passes over a place help hold the graph together, while an
    /// hour in one place makes dozens of passes. Measured (`--config` with
    /// `[loop_closure] keep_nodes_of_passes`), `lislam bench datasets` with loop
    /// closure, 2 against 1: fhw 0.197 against 0.207 m, infinite corridor 1.317
    /// against 1.371 m, the other logs within 0.001 m; 10 laps of the simulated walk
    /// go the other way (ATE 0.639 m with 1, 0.705 m with 2, 0.680 m with 4).
    pub keep_nodes_of_passes: usize,
    /// A new node is searched in at most this many finished submaps, the nearest
    /// (0: all within `max_distance`), so that the cost of a node does not grow with
    /// the submaps kept. Default 6. (4, with `max_searches_per_submap` 150, was as
    /// accurate on the bench, 2.628 -> 2.625 m of loop-closure ATE summed with 30-node
    /// submaps, and faster, Acapulco 91x -> 97x real time; but with fewer loop edges
    /// tying a pass to the kept submaps, fewer passes are trimmed: 10 laps of the
    /// README's walk kept 12 submaps, 29 MB, against 8, 23 MB.)
    pub max_searches_per_node: usize,
    /// A newly finished submap is searched for at most this many older nodes, the
    /// nearest (0: all within `max_distance`): in a place visited for an hour, every
    /// pass need not be searched again. Default 300.
    pub max_searches_per_submap: usize,
    /// Nodes less than this far along the path (m) from a submap's own nodes are not
    /// searched in it: the frontend already ties them. In metres travelled, not in
    /// nodes, so that it means the same at 10 Hz and in benchmark logs that keep a
    /// scan per metre. Default 5: Edmonton returns along its own path about 20 m on
    /// (61 nodes), which the 60 nodes the gap used to be never searched (0 loop
    /// edges; now 5, ATE 0.731 -> 0.667 m); `lislam bench datasets`, loop-closure
    /// ATE summed over the 11 logs with a reference, 3.444 -> 3.381 m; the 10-lap
    /// simulated walk of the README, ATE 0.705 -> 0.587 m, 23 MB both. (With
    /// `max_distance` also from the submap's nodes, 5 / 10 / 20 m gave 3.371 / 3.362
    /// / 3.371 m on the bench and 0.654 / 0.804 / 0.878 m on the walk.)
    pub min_travel_gap: f64,
    /// Of the (node, submap) pairs near enough, one in this many is searched (by node
    /// and submap index, so deterministic and spread over both). Default 2: on the
    /// Intel log 1 gave 0.110 m on the relations metric at 97x real time, 2 gave
    /// 0.122 m at 194x, 3 gave 0.131 m (Cartographer samples 0.3 of its nodes).
    pub sample_every: usize,
    /// Optimise on a thread of its own while mapping goes on (live mapping); the
    /// result lands a few scans later. Default false: offline runs optimise in line,
    /// so that they are reproducible.
    pub background: bool,
    /// Optimise after this many new nodes when loop edges were added. Default 20.
    pub optimize_every: usize,
    /// Standard deviations of the frontend's relative pose between consecutive nodes
    /// (x, y in m, heading in rad). Default (0.05, 0.05, 0.01).
    pub frontend_sigma: [f64; 3],
    /// The frontend edge into a node whose scan restarted the submaps (a jump to the
    /// whole map's answer, see [`crate::slam::SubmapOptions::restart_after_jump`]) has
    /// this many times `frontend_sigma`, under the robust loss, and the node gets its
    /// odometry edge with the odometry edges off too: the frontend was not sure of
    /// the jump, and the odometry and the loop edges decide. A bridge over such a
    /// node, when the nodes about it leave the graph, is held as loosely. Default 10;
    /// 1 holds it as firmly as any.
    pub restart_edge_sigma_factor: f64,
    /// Odometry edges between consecutive nodes, where both scans carry odometry.
    /// Default off (see [`OdometryEdgeOptions`] for why and what they measured).
    pub odometry: OdometryEdgeOptions,
    /// Standard deviations of a node's pose in its submap as the frontend put it.
    /// Default (0.05, 0.05, 0.01).
    pub submap_sigma: [f64; 3],
    /// Standard deviations of a loop edge (before the degeneracy weighting). Default
    /// (0.02, 0.02, 0.005): tighter than the frontend's, measured better on Intel
    /// (0.131 against 0.156 m), ACES and Seattle than (0.05, 0.05, 0.01).
    pub loop_sigma: [f64; 3],
    /// When the frontend has lost the sensor and searches its own map wide (see
    /// [`crate::slam::RelocalizationOptions`]), this many kept finished submaps, the
    /// nearest the estimate within the relocalisation window plus `max_distance`,
    /// are searched too, with the same window, checks and every heading: the
    /// frontend's active submap holds the last few metres only, so a sensor carried
    /// back into a place mapped earlier is found in the submap that holds it (Hess et
    /// al. 2016 search a wide window for the same reason). 0: the frontend's map only.
    /// Default 6, as `max_searches_per_node`. Only without odometry: with it the
    /// robot was not carried, odometry says where it went, and on the Freiburg campus
    /// (`lislam bench datasets`) a wide search after three rejected scans put one
    /// 2 m off the corrected pose (quality 0.97, a look-alike facade; odometry had it
    /// 0.6 m off), loop-closure ATE 0.244 -> 0.773 m.
    pub relocalization_submaps: usize,
    /// Search a node in a submap with only the points of its scan that land on the
    /// submap's observed cells at the estimate: a point beyond what the submap saw
    /// says nothing for or against the match, and scoring it 0 sinks every search in
    /// a submap smaller than what the sensor sees (a hall, a long-range laser). The
    /// refinement that follows judges the match over all points, on observed cells,
    /// as the frontend does. Default true: with 30-node submaps, `lislam bench
    /// datasets` loop-closure ATE summed 2.63 m against 3.88 m without it (Acapulco
    /// 0.29 against 1.44 m, 12 loop edges against none; the Intel relations 0.044
    /// against 0.040 m); with 60-node submaps 4.31 against 4.08 m (the infinite
    /// corridor 1.47 against 1.18 m). At `min_score` 0.35 with the wider loop window,
    /// summed over seeds 1-3 / 4-6 (mean of each three): 3.018 / 2.558 m with it,
    /// 2.984 / 2.681 m without; Acapulco 0.191 / 0.205 against 0.251 / 0.270 m.
    pub search_known_points: bool,
    /// At most this many kept submaps keep their max-grids built, the most recently
    /// searched; the others build theirs again when next searched. The max-grids
    /// are a function of the frozen submap alone, so the result does not change,
    /// only the memory (they are most of a submap's) and the time to rebuild (a
    /// relocalisation search builds a dropped one for that search only). 0: all
    /// kept. Default 16, measured with `lislam map --synthetic-odometry
    /// --loop-closure` and `/usr/bin/time`, the same trajectories bit for bit: peak
    /// memory on Acapulco 943 -> 646 MB (the kept submaps holding 747 -> 408 MB, 35
    /// max-grids built again), on the Freiburg campus 2.37 -> 1.63 GB (49), on
    /// Intel 166 -> 128 MB (90), where rebuilding took 3.7 % of the run's samples
    /// against 1.2 % for the first builds (`perf record`); at 24, Acapulco held 484 MB,
    /// at 12, 381 MB with Intel rebuilding 417. The submap's matching pyramid, which
    /// only a search's refinement reads and which is as much a function of its grid,
    /// is dropped and built again with them: Acapulco 590 -> 518 MB peak (the kept
    /// holding 379 -> 309 MB), the campus 1.17 -> 0.94 GB, Intel 123 -> 107 MB, the
    /// same trajectories bit for bit.
    pub max_search_grids: usize,
    /// Passes of the final refinement at the end of the run (see
    /// [`GlobalSlam::finish`]). Each pass redraws the map from the optimised poses
    /// and matches every node in the graph against it again from its pose, by the
    /// frontend's refinement alone. A match of at least `min_quality`, within
    /// `consistency_distance` and `consistency_angle` of the pose, becomes an edge
    /// from the map's frame with the information of a loop edge (weak along a
    /// corridor); the graph is optimised with them and they are dropped. A submap of
    /// 30 scans is a narrow view to track against; the map of the whole run holds
    /// every scan, and the frontend's and submaps' edges keep a poor match from
    /// pulling a node out of line. 0 turns it off. Default 3, measured with
    /// `lislam bench datasets` (synthetic odometry): the Intel relations 0.0437 m /
    /// 1.005 deg without, 0.0429 / 0.986 with 1 pass, 0.0413 / 0.980 with 3, 0.0409 /
    /// 0.980 with 5 (0.0408 with 10); loop-closure ATE summed over the 11 logs 2.628
    /// -> 2.609 m (Acapulco 0.293 -> 0.281, Intel 0.089 -> 0.086), RPE against the
    /// corrected poses within 1 mm on every log (all with the beams traced through
    /// the map; drawn from the hits alone, as now, 3 passes give the Intel relations
    /// 0.0408 m and Acapulco 0.283 m, the sum again 2.609 m). It costs what drawing the map (from
    /// the hits alone) and matching every node do, once a pass: Acapulco 9.4 -> 10.8
    /// s run back to back, exp1 1.95 -> 2.44 s, the 10 Hz demo.bag 5.3 -> 8.0 G instructions
    /// (callgrind; 8.9 G with the beams traced too); matching from the finest two
    /// levels only instead of all four took Acapulco's gain away (ATE 0.292 m). Setting
    /// each node at its match instead of through edges did better on the Intel
    /// relations (0.0394 m with 5 passes) but worse between consecutive scans
    /// elsewhere: RPE on Acapulco 0.058 -> 0.064 m, ACES 0.033 -> 0.038 m, where a
    /// node matched alone in a map with a doubled wall goes to one copy.
    pub final_passes: usize,
    /// The branch-and-bound search.
    pub search: LoopSearchOptions,
    /// The optimiser.
    pub optimizer: OptimizerOptions,
}

impl Default for LoopClosureOptions {
    fn default() -> Self {
        Self {
            enabled: true,
            submap_nodes: 30,
            max_distance: 15.0,
            linear_window: 4.0,
            angular_window: 0.3,
            wide_every: 2,
            wide_per_m: 0.05,
            wide_window: 10.0,
            min_score: 0.35,
            min_quality: 0.95,
            max_seen_from_behind: 0.1,
            behind_probe: 0.12,
            max_ambiguity: 0.9,
            max_drift: 0.1,
            max_heading_drift: 0.05,
            consistency_distance: 0.3,
            consistency_angle: 0.05,
            trim_coverage: 0.9,
            trim_min_loops: 2,
            trim_after_trimmed: true,
            hang_untied_after: 3,
            untied_trim_depth: 3,
            recheck_optimizations: 3,
            keep_nodes_of_passes: 2,
            max_searches_per_node: 6,
            max_searches_per_submap: 300,
            ambiguity_distance: 0.5,
            min_travel_gap: 5.0,
            optimize_every: 20,
            background: false,
            sample_every: 2,
            frontend_sigma: [0.05, 0.05, 0.01],
            restart_edge_sigma_factor: 10.0,
            odometry: OdometryEdgeOptions::default(),
            submap_sigma: [0.05, 0.05, 0.01],
            loop_sigma: [0.02, 0.02, 0.005],
            relocalization_submaps: 6,
            search_known_points: true,
            max_search_grids: 16,
            final_passes: 3,
            search: LoopSearchOptions::default(),
            optimizer: OptimizerOptions::default(),
        }
    }
}

impl LoopClosureOptions {
    /// The half-width (m) of the window node `node` is searched in, `since_loop` m of
    /// path after the last loop edge (see [`Self::wide_every`]).
    fn node_window(&self, node: usize, since_loop: f64) -> f64 {
        if self.wide_every > 0 && node.is_multiple_of(self.wide_every) {
            let wide = (self.wide_per_m * since_loop).min(self.wide_window);
            self.linear_window.max(wide)
        } else {
            self.linear_window
        }
    }
}

/// Options of the odometry edges: each node tied to the one before by the odometry
/// between their scans (as Cartographer's optimisation problem weighs odometry with
/// `odometry_translation_weight` and `odometry_rotation_weight`), with noise growing with the distance and the turn
/// between them, under the robust loss, so that a wheel slip or an odometry reset
/// costs linearly. Only where both scans carry odometry and the frontend uses it
/// ([`crate::slam::MotionOptions::use_odometry`]).
///
/// Off by default. The frontend's match already starts from the odometry and is
/// pulled towards it ([`crate::slam::MotionOptions::odometry_prior_weight`]), so its
/// edge holds most of what the odometry knows, and an odometry edge counts that
/// again. Measured with `lislam bench datasets --seeds 3` (synthetic odometry, seeds
/// 1-3 and, with `[synthetic_odometry] seed = 4` in `--config`, 4-6), loop-closure
/// ATE summed over the 11 logs, mean of each three, off against on with these
/// defaults: 3.463 / 5.881 m against 3.471 / 5.802 m, lower on 8 and 9 of the 11
/// logs (Edmonton 0.331 -> 0.322 and 0.262 -> 0.251 m), higher on the Freiburg campus
/// (0.496 -> 0.518 m, seeds 1-3) and Orebro (0.378 -> 0.380, 0.228 -> 0.229 m); but
/// the Intel relations 0.019-0.020 m against 0.020-0.021 m (0.51-0.53 deg either
/// way), and the README's 10 laps of a room and a corridor with wheel odometry
/// (`lislam sim ... --odometry-drift 0.01`) 0.2455 m against 0.2502 m. With a floor
/// of (0.01, 0.01, 0.005), tighter than the frontend's edge over a short step, the
/// Intel relations went to 0.029-0.030 m (the synthetic odometry's 2 % a step then
/// outweighing the scans) and the sum over seeds 1-3 to 3.480 m (3.449 m without the
/// robust loss). Worth turning on where the odometry is better than the scans over
/// a stretch and the frontend's pull towards it is weak.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryEdgeOptions {
    /// Add them. Default false.
    pub enabled: bool,
    /// Translation noise per metre travelled (standard deviation, m/m). Default 0.05.
    pub per_metre: f64,
    /// Heading noise per radian turned (rad/rad). Default 0.05.
    pub per_radian: f64,
    /// Heading noise per metre travelled (rad/m). Default 0.02.
    pub heading_per_metre: f64,
    /// Floor of the standard deviations (x, y in m, heading in rad): never tighter
    /// than the frontend's edge over the same step. Default (0.05, 0.05, 0.01), as
    /// [`LoopClosureOptions::frontend_sigma`].
    pub floor: [f64; 3],
}

impl Default for OdometryEdgeOptions {
    fn default() -> Self {
        Self {
            enabled: false,
            per_metre: 0.05,
            per_radian: 0.05,
            heading_per_metre: 0.02,
            floor: [0.05, 0.05, 0.01],
        }
    }
}

impl OdometryEdgeOptions {
    /// Standard deviations of an odometry step: `per_metre` of its length in x and
    /// y, `per_radian` of its turn plus `heading_per_metre` of its length in heading,
    /// none below `floor`.
    fn sigma(&self, step: Pose2) -> [f64; 3] {
        let d = step.translation().norm();
        let [x, y, heading] = self.floor;
        [
            x.max(self.per_metre * d),
            y.max(self.per_metre * d),
            heading.max(self.per_radian * step.theta.abs() + self.heading_per_metre * d),
        ]
    }
}

/// Errors of global SLAM.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GlobalError {
    /// The frontend could not be built.
    #[error(transparent)]
    Slam(#[from] SlamError),
    /// The pose graph rejected an edge or could not be solved.
    #[error(transparent)]
    Graph(#[from] GraphError),
}

/// Running totals of the backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct LoopStats {
    /// Nodes in the graph.
    pub nodes: usize,
    /// Submaps finished.
    pub submaps: usize,
    /// Branch-and-bound searches run.
    pub searches: usize,
    /// Loop edges accepted.
    pub loops: usize,
    /// Candidates the refinement check rejected.
    pub rejected: usize,
    /// Candidates refused because another place fit nearly as well.
    pub ambiguous: usize,
    /// Candidates refused because the correction they imply exceeds the drift the
    /// frontend can have had.
    pub implausible: usize,
    /// Candidates refused because too many of their points hit a surface of the
    /// submap from behind (see [`LoopClosureOptions::max_seen_from_behind`]).
    pub seen_from_behind: usize,
    /// Candidates that passed every check of their own, awaiting or given confirmation.
    pub candidates: usize,
    /// Optimisations run.
    pub optimizations: usize,
    /// Finished submaps trimmed as covering a place mapped already.
    pub trimmed: usize,
    /// Nodes taken out of the pose graph (only trimmed submaps held them): each now
    /// hangs from the kept submap that covers its place.
    pub removed: usize,
    /// Kept submaps searched wide for a lost sensor (see
    /// [`LoopClosureOptions::relocalization_submaps`]).
    pub relocalization_searches: usize,
    /// Bytes the kept finished submaps hold (their grids, matching pyramids and
    /// max-grids): what grows with the area mapped, and what trimming bounds. After
    /// [`GlobalSlam::finish`], which drops them, what they held when mapping ended.
    pub submap_bytes: usize,
    /// Max-grids built again after being dropped (see
    /// [`LoopClosureOptions::max_search_grids`]).
    pub grid_rebuilds: usize,
    /// Passes of the final refinement run (see [`LoopClosureOptions::final_passes`]).
    pub final_passes: usize,
    /// Nodes the last pass of the final refinement matched well enough to pull
    /// towards their match.
    pub final_refined: usize,
}

/// A loop edge as found, for evaluation against ground truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopEdge {
    /// The first node of the submap matched in.
    pub from: usize,
    /// The node matched.
    pub to: usize,
    /// The pose of `to` in the submap's frame (the frontend pose of `from`), as
    /// measured.
    pub measurement: Pose2,
    /// The submap's node nearest where the match puts `to`.
    pub near: usize,
    /// The pose of `to` relative to `near` as the match implies, through the
    /// submap's frame as the frontend drew it. Judged against ground truth, this is
    /// the edge without the submap's own drift between `from` and the place matched:
    /// a submap of 60 nodes can turn a degree from its first node to its last, which
    /// is 0.17 m ten metres on.
    pub near_from_node: Pose2,
    /// Branch-and-bound score.
    pub score: f32,
    /// Refined match quality.
    pub quality: f32,
}

/// A loop candidate waiting for confirmation.
#[derive(Debug, Clone, Copy)]
struct Pending {
    edge: Edge,
    found: LoopEdge,
    /// `world_from_world`: the graph's estimate of the node moved to where the match
    /// puts it.
    correction: Pose2,
    /// The node's estimated position when found.
    at: Point2,
    /// Whether it is in the graph.
    added: bool,
    /// The submap the node was matched in.
    submap: usize,
}

#[derive(Debug, Clone)]
struct Node {
    /// Its vertex in the pose graph.
    vertex: usize,
    /// Once taken out of the graph: the vertex it hangs from and `vertex_from_node`.
    anchor: Option<(usize, Pose2)>,
    /// Its index among the scans processed (its stamp is the scan's).
    scan: usize,
    local: Pose2,
    /// Path length travelled by the frontend up to this node (m).
    path: f64,
    /// What it saw, while a kept or active submap holds it; dropped when its submaps
    /// are trimmed. Boxed, so that a node without it (most of them, over an hour in
    /// one area) is 96 bytes of the run's record, not 136.
    seen: Option<Box<Seen>>,
}

impl Node {
    /// Its points in the robot's frame, none once dropped.
    fn points(&self) -> &[Point2] {
        self.seen.as_deref().map_or(&[], |s| &s.points)
    }
}

/// A node's scan as loop search and drawing the map need it.
#[derive(Debug, Clone)]
struct Seen {
    /// The points, in the robot's frame.
    points: Vec<Point2>,
    /// `robot_from_sensor`'s translation: where its beams start.
    sensor: Point2,
}

#[derive(Debug)]
struct Frozen {
    submap: Submap,
    /// Its max-grids, while built (see [`LoopClosureOptions::max_search_grids`]).
    /// The submap's matching pyramid, which only a search's refinement reads, is
    /// built exactly while they are.
    grids: Option<PrecomputedGrids>,
    /// When its max-grids were last searched (a count of searches).
    used: u64,
    centre: Point2,
}

impl Frozen {
    /// Builds the max-grids and the pyramid if dropped: the bytes this added.
    fn build_search(&mut self, options: &LoopSearchOptions) -> usize {
        if self.grids.is_some() {
            return 0;
        }
        let before = self.memory_bytes();
        self.grids = PrecomputedGrids::for_search(&self.submap.grid, options);
        self.submap.pyramid.rebuild(&self.submap.grid);
        self.memory_bytes().saturating_sub(before)
    }

    /// Drops the max-grids and the pyramid, both a function of the grid alone: the
    /// bytes this freed.
    fn drop_search(&mut self) -> usize {
        let before = self.memory_bytes();
        self.grids = None;
        self.submap.pyramid =
            MatchPyramid::new(self.submap.grid.limits(), self.submap.pyramid.level_count());
        before.saturating_sub(self.memory_bytes())
    }

    /// Bytes held by its grids (see [`LoopStats::submap_bytes`]).
    fn memory_bytes(&self) -> usize {
        self.submap.grid.memory_bytes()
            + self.submap.pyramid.memory_bytes()
            + self
                .grids
                .as_ref()
                .map_or(0, PrecomputedGrids::memory_bytes)
    }
}

/// How a finished submap found redundant (see [`GlobalSlam::redundant`]) is trimmed.
#[derive(Debug, Clone, Copy)]
struct Trim {
    /// The kept submap to hang it from: named when no loop edge ties it to one (see
    /// [`LoopClosureOptions::untied_trim_depth`]); `None`, the one its loop edges tie
    /// it to most, if any.
    host: Option<usize>,
    /// The kept submap covering most of it, when no loop edge ties it to one.
    cover: Option<usize>,
}

#[derive(Debug)]
struct SubmapRecord {
    /// The submap's vertex in the pose graph.
    vertex: usize,
    /// Its first node.
    origin_node: usize,
    origin_local: Pose2,
    first_node: usize,
    last_node: usize,
    /// Its grids, while kept. Boxed: every submap made stays in the record, and a
    /// trimmed one, without them, is then 104 bytes, not 408.
    frozen: Option<Box<Frozen>>,
    /// Loop edges from this submap's nodes, per kept submap they reach.
    ties: Vec<(usize, usize)>,
    /// Trimmed when finished (see [`LoopClosureOptions::trim_coverage`]).
    trimmed: bool,
    /// Submaps trimmed as covered by this one.
    hosted: usize,
}

impl SubmapRecord {
    /// `world_from_grid`: the submap grid's frame in the graph's.
    fn world_from_grid(&self, graph: &PoseGraph) -> Option<Pose2> {
        Some(graph.pose(self.vertex)? * self.origin_local.inverse())
    }
}

/// Global SLAM over a [`Slam`] frontend with submaps.
#[derive(Debug)]
pub struct GlobalSlam {
    frontend: Slam,
    options: LoopClosureOptions,
    graph: PoseGraph,
    /// Every node made, in the run's record (see [`crate::record`]).
    nodes: Record<Node>,
    submaps: Vec<Option<SubmapRecord>>,
    bnb: BranchAndBound,
    /// The wide search for a lost sensor, with the frontend's relocalisation options.
    relocalizer: BranchAndBound,
    /// Every scan: its stamp, the node it hangs from and `node_from_robot`, or its
    /// frontend pose before the first node.
    scans: Record<(Stamp, Option<usize>, Pose2)>,
    /// Every loop edge found, while [`Self::record_loop_edges`] asks for them.
    loop_edges: Vec<LoopEdge>,
    record_loop_edges: bool,
    /// The points of a node searched in a submap (see
    /// [`LoopClosureOptions::search_known_points`]).
    search_buffer: Vec<Point2>,
    /// Searches of max-grids so far, to find the least recently used.
    search_clock: u64,
    pending: Vec<Pending>,
    /// Submaps kept when finished, with the optimisations left in which to check
    /// them again (see [`LoopClosureOptions::recheck_optimizations`]).
    probation: Vec<(usize, usize)>,
    /// Untied submaps trimmed with their nodes left in the graph, and the kept
    /// submap covering most of each (see [`LoopClosureOptions::hang_untied_after`]).
    untied: Vec<(usize, usize)>,
    /// The submaps kept (finished, frozen and not trimmed), in order: what the
    /// per-node work walks, so that its cost follows what is kept, not every submap
    /// ever made.
    kept: Vec<usize>,
    /// The nodes whose points are still held (those of trimmed submaps are dropped),
    /// in order, pruned when a submap is finished: the nodes a finished submap is
    /// searched for.
    searchable: Vec<usize>,
    nodes_since_optimization: usize,
    loops_since_optimization: usize,
    stats: LoopStats,
    last_report: OptimizeReport,
    /// The path travelled (m) when the last loop edge was added.
    last_loop_path: f64,
    /// The newest node's vertex and its scan's odometry, for the next odometry edge.
    last_odometry: Option<(usize, Pose2)>,
    /// The nodes whose scans restarted the submaps, ascending: a frontend edge over
    /// one of them, the edge into it or a bridge across it, is held loosely (see
    /// [`LoopClosureOptions::restart_edge_sigma_factor`]). A few a run.
    restarted: Vec<usize>,
    /// A background optimisation and the number of vertices the graph had when it
    /// started.
    job: Option<(BackgroundJob, usize)>,
}

type BackgroundJob = std::thread::JoinHandle<Result<(CompactGraph, OptimizeReport), GraphError>>;

impl GlobalSlam {
    /// Global SLAM with the given frontend and loop-closure options; the frontend's
    /// submap size is taken from `options.submap_nodes`.
    pub fn new(
        mut frontend: SlamOptions,
        options: LoopClosureOptions,
    ) -> Result<Self, GlobalError> {
        frontend.submaps.nodes = options.submap_nodes.max(2);
        let relocalizer = BranchAndBound::new(frontend.relocalization.search);
        Ok(Self {
            frontend: Slam::new(frontend)?,
            options,
            graph: PoseGraph::new(),
            nodes: Record::new(),
            submaps: Vec::new(),
            bnb: BranchAndBound::new(options.search),
            relocalizer,
            scans: Record::new(),
            loop_edges: Vec::new(),
            record_loop_edges: false,
            search_buffer: Vec::new(),
            search_clock: 0,
            pending: Vec::new(),
            probation: Vec::new(),
            untied: Vec::new(),
            kept: Vec::new(),
            searchable: Vec::new(),
            nodes_since_optimization: 0,
            loops_since_optimization: 0,
            stats: LoopStats::default(),
            last_report: OptimizeReport::default(),
            last_odometry: None,
            restarted: Vec::new(),
            last_loop_path: 0.0,
            job: None,
        })
    }

    /// The frontend.
    pub fn frontend(&self) -> &Slam {
        &self.frontend
    }

    /// Backend totals.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// What the last optimisation did.
    pub fn last_optimization(&self) -> &OptimizeReport {
        &self.last_report
    }

    /// Keeps every loop edge accepted from now on, for [`Self::loop_edges`]: what
    /// judging them against ground truth needs (`lislam bench datasets`). Off by
    /// default, because the list grows with every loop closed for as long as the run
    /// lasts: 80 bytes an edge, 2.6 MB of the 23.7 MB peak heap after 40 laps of the
    /// README's hour-long walk (heaptrack), where the graph itself holds the edges
    /// of the nodes still in it and drops those of the nodes it trims.
    pub fn record_loop_edges(&mut self, on: bool) {
        self.record_loop_edges = on;
    }

    /// The loop edges accepted since [`Self::record_loop_edges`] turned recording on.
    pub fn loop_edges(&self) -> &[LoopEdge] {
        &self.loop_edges
    }

    /// Stamps of the nodes, by node index.
    pub fn node_stamps(&self) -> impl Iterator<Item = Stamp> + '_ {
        // A node's scan is recorded in the same call that adds the node.
        self.nodes
            .iter()
            .map(|n| self.scans.get(n.scan).map_or(Stamp::default(), |s| s.0))
    }

    /// Of each node, by node index: which scan it is, counting the scans given to
    /// [`Self::process`] from 0 (for pairing with a reference whose stamps do not
    /// increase).
    pub fn node_scans(&self) -> impl Iterator<Item = usize> + '_ {
        self.nodes.iter().map(|n| n.scan)
    }

    /// Processes one scan; the outcome's pose is the global estimate.
    pub fn process(&mut self, scan: &LaserScan) -> Result<ScanOutcome, GlobalError> {
        // The frontend's frame in the graph's, as the newest node has it.
        let world_from_frontend = self
            .nodes
            .last()
            .and_then(|n| Some(self.node_pose(n)? * n.local.inverse()))
            .unwrap_or(Pose2::IDENTITY);
        let frontend = self.frontend.options();
        let kept = KeptSubmaps {
            submaps: &self.submaps,
            kept: &self.kept,
            graph: &self.graph,
            world_from_frontend,
            reach: self.options.max_distance,
            cap: self.options.relocalization_submaps,
            options: frontend.relocalization,
            search_options: self.options.search,
            min_known: frontend.matcher.min_known_points,
        };
        let (bnb, searches) = (
            &mut self.relocalizer,
            &mut self.stats.relocalization_searches,
        );
        let mut out = self.frontend.process_with(scan, |matcher, points, guess| {
            kept.search(bnb, matcher, points, guess, searches)
        });
        let inserted = matches!(out.status, ScanStatus::First | ScanStatus::Inserted);
        if inserted && out.node {
            self.add_node(scan, out.pose, out.restarted)?;
        }
        let (anchor, relative) = match self.nodes.last() {
            Some(n) => (Some(self.nodes.len() - 1), n.local.between(out.pose)),
            None => (None, out.pose),
        };
        self.scans.push((scan.stamp, anchor, relative));
        for finished in self.frontend.take_finished() {
            self.freeze(finished)?;
        }
        self.land_background()?;
        if self.loops_since_optimization > 0
            && self.nodes_since_optimization >= self.options.optimize_every
        {
            if self.options.background {
                self.start_background();
            } else {
                self.optimize()?;
            }
        }
        out.pose = self.global_pose(anchor, relative);
        Ok(out)
    }

    /// Starts optimising a copy of the graph on a thread of its own, unless one is
    /// running: mapping goes on meanwhile.
    fn start_background(&mut self) {
        if self.job.is_some() {
            return;
        }
        // The nodes still in the graph only: the copy costs what the graph holds, not
        // every node the run has added.
        let mut copy = self.graph.compact();
        let options = self.options.optimizer;
        let vertices = self.graph.len();
        let handle = std::thread::Builder::new()
            .name("lislam-pose-graph".into())
            .spawn(move || copy.graph.optimize(&options).map(|r| (copy, r)));
        match handle {
            Ok(h) => {
                self.job = Some((h, vertices));
                self.nodes_since_optimization = 0;
                self.loops_since_optimization = 0;
            }
            // No thread to be had: optimise here.
            Err(_) => {
                let _ = self.optimize();
            }
        }
    }

    /// Takes a finished background optimisation into the graph: vertices it covered
    /// get their optimised poses, vertices added since move with the newest of them.
    fn land_background(&mut self) -> Result<(), GlobalError> {
        if !self.job.as_ref().is_some_and(|(h, _)| h.is_finished()) {
            return Ok(());
        }
        let Some((handle, vertices)) = self.job.take() else {
            return Ok(());
        };
        self.apply_job(handle, vertices)
    }

    fn apply_job(&mut self, handle: BackgroundJob, vertices: usize) -> Result<(), GlobalError> {
        let (optimized, report) = match handle.join() {
            Ok(r) => r?,
            // The optimiser panicked: keep the current estimates.
            Err(_) => return Ok(()),
        };
        // The correction of the newest node the job knew, for the ones added since.
        let correction = self
            .nodes
            .iter()
            .rev()
            .filter(|n| n.anchor.is_none() && n.vertex < vertices)
            .find_map(|n| {
                let k = optimized.vertices.binary_search(&n.vertex).ok()?;
                Some(optimized.graph.pose(k)? * self.graph.pose(n.vertex)?.inverse())
            })
            .unwrap_or(Pose2::IDENTITY);
        self.graph.take_poses(&optimized);
        for v in vertices..self.graph.len() {
            if let Some(p) = self.graph.pose(v) {
                self.graph.set_pose(v, correction * p);
            }
        }
        self.last_report = report;
        self.stats.optimizations += 1;
        self.recheck();
        Ok(())
    }

    /// Checks the submaps on probation for trimming again, now that the graph has
    /// been optimised (see [`LoopClosureOptions::recheck_optimizations`]).
    fn recheck(&mut self) {
        let mut probation = std::mem::take(&mut self.probation);
        probation.retain_mut(|(sid, left)| {
            let Some(Some(record)) = self.submaps.get(*sid) else {
                return false;
            };
            if record.trimmed || record.hosted > 0 {
                return false;
            }
            let verdict = record
                .frozen
                .as_ref()
                .and_then(|f| self.redundant(*sid, &f.submap.grid));
            if let Some(verdict) = verdict {
                if let Some(Some(record)) = self.submaps.get_mut(*sid) {
                    if let Some(f) = record.frozen.take() {
                        self.stats.submap_bytes =
                            self.stats.submap_bytes.saturating_sub(f.memory_bytes());
                    }
                    self.kept.retain(|k| k != sid);
                }
                self.stats.submaps = self.kept.len();
                self.trim(*sid, verdict);
                return false;
            }
            *left -= 1;
            *left > 0
        });
        self.probation = probation;
    }

    /// Optimises the graph with every loop edge found so far.
    pub fn optimize(&mut self) -> Result<(), GlobalError> {
        self.last_report = self.graph.optimize(&self.options.optimizer)?;
        self.stats.optimizations += 1;
        self.nodes_since_optimization = 0;
        self.loops_since_optimization = 0;
        self.recheck();
        Ok(())
    }

    /// Ends the run: closes loops into the submaps still active, optimises, drops the
    /// submaps' grids, and refines every node against the map of the whole run (see
    /// [`LoopClosureOptions::final_passes`]). The refined poses are not the
    /// graph's optimum, and nothing is left to search, so nothing is to be processed
    /// or optimised after it; [`Self::render`] and [`Self::trajectory`] still work.
    pub fn finish(&mut self) -> Result<(), GlobalError> {
        if let Some((handle, vertices)) = self.job.take() {
            self.apply_job(handle, vertices)?;
        }
        // The active submaps are complete for this run: search older nodes in them.
        let active: Vec<Submap> = self.frontend.active_submaps().to_vec();
        for s in active {
            self.freeze(s)?;
        }
        self.optimize()?;
        // Nothing is searched from here on: the submaps' grids, pyramids and
        // max-grids go before the map of the whole run is drawn for the refinement,
        // so that the end of a run does not hold both (the Freiburg campus with loop
        // closure: 1.27 -> 1.17 GB peak). `LoopStats::submap_bytes` keeps what they
        // held when mapping ended.
        for record in self.submaps.iter_mut().flatten() {
            record.frozen = None;
        }
        for _ in 0..self.options.final_passes {
            if self.refine_final()? == 0 {
                break;
            }
        }
        Ok(())
    }

    /// One pass of the final refinement (see [`LoopClosureOptions::final_passes`]):
    /// the nodes it moved.
    fn refine_final(&mut self) -> Result<usize, GlobalError> {
        // Drawn from the hits alone, no beam traced through free space: matching reads
        // only the cells the points fall on. A quarter less work for the same result
        // (Intel relations 0.0408 against 0.0413 m, Acapulco ATE 0.283 against 0.281).
        let mut hits_only = self.frontend.options().updater;
        hits_only.lateral_inhibition.miss_margin = f64::INFINITY;
        let grid = self.render_with(&hits_only)?;
        let options = self.frontend.options();
        let (levels, min_known) = (options.matcher.levels, options.matcher.min_known_points);
        let pyramid = MatchPyramid::built(&grid, levels);
        let o = self.options;
        let mut found = Vec::new();
        for node in &self.nodes {
            if node.anchor.is_some() || node.points().is_empty() {
                continue;
            }
            let Some(pose) = self.graph.pose(node.vertex) else {
                continue;
            };
            let (refined, quality, known) =
                self.frontend
                    .refine_on(&grid, &pyramid, node.points(), pose);
            let d = pose.between(refined);
            if quality < o.min_quality
                || known < min_known
                || !refined.is_finite()
                || d.translation().norm() >= o.consistency_distance
                || d.theta.abs() >= o.consistency_angle
            {
                continue;
            }
            // Weak along a corridor, as a loop edge is: the map pins only what it
            // constrains.
            let hessian = self.frontend.hessian_on(&grid, node.points(), refined);
            let information = degeneracy_aware_information(&hessian, refined.theta, o.loop_sigma);
            found.push((node.vertex, refined, information));
        }
        if found.is_empty() {
            return Ok(0);
        }
        // The map's frame is the graph's: each match is an edge from a fixed vertex
        // at the origin, there for this optimisation only.
        let map = self.graph.add_node(Pose2::IDENTITY);
        self.graph.set_fixed(map, true);
        for &(vertex, pose, information) in &found {
            if let Some(edge) = Edge::with_information(map, vertex, pose, information, true) {
                self.graph.add_edge(edge)?;
            }
        }
        let report = self.graph.optimize(&o.optimizer);
        self.graph.remove_nodes(&[map]);
        report?;
        self.stats.final_passes += 1;
        self.stats.final_refined = found.len();
        Ok(found.len())
    }

    /// The global pose of every scan: `(stamp, world_from_robot)`.
    pub fn trajectory(&self) -> Vec<(Stamp, Pose2)> {
        self.scans
            .iter()
            .map(|(stamp, anchor, rel)| (*stamp, self.global_pose(*anchor, *rel)))
            .collect()
    }

    /// Redraws the map from the nodes' optimised poses with the frontend's updater.
    pub fn render(&self) -> Result<ProbabilityGrid, GlobalError> {
        self.render_with(&self.frontend.options().updater)
    }

    /// [`Self::render`] with another updater's options.
    fn render_with(&self, updater: &UpdaterOptions) -> Result<ProbabilityGrid, GlobalError> {
        let options = self.frontend.options();
        let mut grid = ProbabilityGrid::new(&options.grid).map_err(SlamError::from)?;
        let mut updater = MapUpdater::new(updater);
        let mut hits = Vec::new();
        let mut changed = Vec::new();
        for node in &self.nodes {
            let (Some(pose), Some(seen)) = (self.node_pose(node), node.seen.as_deref()) else {
                continue;
            };
            hits.clear();
            hits.extend(seen.points.iter().map(|p| pose.transform(*p)));
            updater.insert(&mut grid, pose.transform(seen.sensor), &hits);
            grid.take_changed(&mut changed);
        }
        Ok(grid)
    }

    /// A node's `world_from_robot`: its vertex's, or that of the vertex it hangs from.
    fn node_pose(&self, node: &Node) -> Option<Pose2> {
        match node.anchor {
            Some((v, rel)) => Some(self.graph.pose(v)? * rel),
            None => self.graph.pose(node.vertex),
        }
    }

    fn global_pose(&self, anchor: Option<usize>, relative: Pose2) -> Pose2 {
        match anchor
            .and_then(|n| self.nodes.get(n))
            .and_then(|n| self.node_pose(n))
        {
            Some(g) => g * relative,
            None => relative,
        }
    }

    /// The noise of a frontend edge over `nodes` steps (its sigma grows with their
    /// square root), and whether the robust loss applies: loosely, under it, when the
    /// steps cross a node whose scan restarted the submaps, as the edge into that node
    /// is (see [`LoopClosureOptions::restart_edge_sigma_factor`]).
    fn frontend_noise(&self, crosses_restart: bool, nodes: f64) -> ([f64; 3], bool) {
        let factor = self.options.restart_edge_sigma_factor;
        let loose = crosses_restart && factor > 1.0;
        let scale = nodes.sqrt() * if loose { factor } else { 1.0 };
        (self.options.frontend_sigma.map(|s| s * scale), loose)
    }

    fn add_node(
        &mut self,
        scan: &LaserScan,
        local: Pose2,
        restarted: bool,
    ) -> Result<(), GlobalError> {
        let id = self.nodes.len();
        let estimate = match self.nodes.last() {
            Some(prev) => self.node_pose(prev).unwrap_or(prev.local) * prev.local.between(local),
            None => local,
        };
        let g = self.graph.add_node(estimate);
        if restarted {
            self.restarted.push(id);
        }
        if let Some(prev) = self.nodes.last() {
            let (sigma, robust) = self.frontend_noise(restarted, 1.0);
            self.graph.add_edge(Edge::with_sigma(
                prev.vertex,
                g,
                prev.local.between(local),
                sigma,
                robust,
            ))?;
        } else {
            self.graph.set_fixed(g, true);
        }
        let odo = self.options.odometry;
        // Kept for every node, so that a node whose scan restarted the submaps has
        // its odometry edge, the other side of its loose frontend edge, with the
        // odometry edges off too.
        let odometry = scan
            .odometry
            .filter(|_| self.frontend.options().motion.use_odometry);
        if let (Some((v, before)), Some(now)) = (self.last_odometry, odometry) {
            if !self.graph.is_removed(v) && (odo.enabled || restarted) {
                let step = before.between(now);
                self.graph
                    .add_edge(Edge::with_sigma(v, g, step, odo.sigma(step), true))?;
            }
        }
        self.last_odometry = odometry.map(|p| (g, p));
        self.nodes.push(Node {
            vertex: g,
            anchor: None,
            scan: self.scans.len(),
            local,
            seen: Some(Box::new(Seen {
                points: self.frontend.last_points().to_vec(),
                sensor: scan.geometry.robot_from_sensor.translation(),
            })),
            path: self.nodes.last().map_or(0.0, |p| {
                p.path + p.local.translation().distance(local.translation())
            }),
        });
        for (sid, origin) in self.frontend.inserted_into() {
            if self.submaps.len() <= sid {
                self.submaps.resize_with(sid + 1, || None);
            }
            if self.submaps[sid].is_none() {
                // The submap's frame starts at this node's estimate.
                let vertex = self.graph.add_node(estimate * local.between(origin));
                self.submaps[sid] = Some(SubmapRecord {
                    vertex,
                    origin_node: id,
                    origin_local: origin,
                    first_node: id,
                    last_node: id,
                    frozen: None,
                    ties: Vec::new(),
                    trimmed: false,
                    hosted: 0,
                });
            }
            if let Some(record) = self.submaps[sid].as_mut() {
                record.last_node = id;
                // Cartographer's intra-submap constraint: the node where the frontend
                // put it in the submap. Every node of a submap ties its frame, so one
                // poorly matched node cannot shift it.
                let vertex = record.vertex;
                self.graph.add_edge(Edge::with_sigma(
                    vertex,
                    g,
                    origin.between(local),
                    self.options.submap_sigma,
                    false,
                ))?;
            }
        }
        self.stats.nodes += 1;
        self.nodes_since_optimization += 1;
        self.searchable.push(id);
        // Search the new node in the finished submaps nearest it.
        let o = self.options;
        let path = self.nodes.last().map_or(0.0, |n| n.path);
        let window = o.node_window(id, path - self.last_loop_path);
        let pairs = self.kept.iter().map(|sid| (*sid, id));
        let reach = o.max_distance + (window - o.linear_window);
        for (sid, node, guess) in self.nearest(pairs, o.max_searches_per_node, reach) {
            self.try_loop(sid, node, guess, window)?;
        }
        Ok(())
    }

    /// Of the `(submap, node)` pairs, those to search (see [`Self::loop_guess`]) with
    /// their guesses, the nearest first, at most `cap` of them (0: all).
    fn nearest(
        &self,
        pairs: impl Iterator<Item = (usize, usize)>,
        cap: usize,
        reach: f64,
    ) -> Vec<(usize, usize, Pose2)> {
        let mut near: Vec<(f64, (usize, usize, Pose2))> = pairs
            .filter_map(|(sid, node)| {
                let (d, guess) = self.loop_guess(sid, node, reach)?;
                Some((d, (sid, node, guess)))
            })
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        near.truncate(if cap == 0 { usize::MAX } else { cap });
        near.into_iter().map(|(_, found)| found).collect()
    }

    /// Whether `node` is to be searched in submap `sid` (finished, sampled, not its own
    /// neighbour, within reach): the distance from the submap's centre and the guess,
    /// `submap_from_node`.
    fn loop_guess(&self, sid: usize, node: usize, reach: f64) -> Option<(f64, Pose2)> {
        let o = &self.options;
        let record = self.submaps.get(sid)?.as_ref()?;
        let frozen = record.frozen.as_ref()?;
        if !(node + sid).is_multiple_of(o.sample_every.max(1)) {
            return None;
        }
        let path = |k: usize| self.nodes.get(k).map(|n| n.path);
        let (p, first, last) = (
            path(node)?,
            path(record.first_node)?,
            path(record.last_node)?,
        );
        if p + o.min_travel_gap >= first && p <= last + o.min_travel_gap {
            return None;
        }
        let g_origin = self.graph.pose(record.vertex)?;
        let n = self.nodes.get(node)?;
        if n.points().is_empty() {
            return None;
        }
        let g_node = self.node_pose(n)?;
        let guess = record.origin_local * g_origin.between(g_node);
        let d = guess.translation().distance(frozen.centre);
        (d <= reach).then_some((d, guess))
    }

    /// Builds submap `sid`'s max-grids again if they were dropped, marks them used,
    /// and drops the least recently used beyond the cap.
    fn ensure_grids(&mut self, sid: usize) {
        let o = self.options.search;
        self.search_clock += 1;
        let clock = self.search_clock;
        let Some(Some(SubmapRecord {
            frozen: Some(frozen),
            ..
        })) = self.submaps.get_mut(sid)
        else {
            return;
        };
        frozen.used = clock;
        if frozen.grids.is_some() {
            return;
        }
        self.stats.submap_bytes += frozen.build_search(&o);
        if frozen.grids.is_some() {
            self.stats.grid_rebuilds += 1;
        }
        self.evict_grids(sid);
    }

    /// Drops the max-grids of the least recently searched submaps (never `keep`'s)
    /// while more than [`LoopClosureOptions::max_search_grids`] are built.
    fn evict_grids(&mut self, keep: usize) {
        let cap = self.options.max_search_grids;
        if cap == 0 {
            return;
        }
        loop {
            let built = || {
                self.kept.iter().filter_map(|k| {
                    let f = self.submaps.get(*k)?.as_ref()?.frozen.as_ref()?;
                    f.grids.as_ref().map(|_| (*k, f.used))
                })
            };
            if built().count() <= cap {
                return;
            }
            let Some((k, _)) = built()
                .filter(|(k, _)| *k != keep)
                .min_by_key(|(_, used)| *used)
            else {
                return;
            };
            let freed = self
                .submaps
                .get_mut(k)
                .and_then(|r| r.as_mut()?.frozen.as_deref_mut())
                .map_or(0, Frozen::drop_search);
            self.stats.submap_bytes = self.stats.submap_bytes.saturating_sub(freed);
        }
    }

    fn freeze(&mut self, mut submap: Submap) -> Result<(), GlobalError> {
        let sid = submap.id;
        self.hang_untied(sid);
        let Some(Some(record)) = self.submaps.get_mut(sid) else {
            return Ok(());
        };
        if record.frozen.is_some() || record.trimmed {
            return Ok(());
        }
        let centre = match submap.grid.known_bounds() {
            Some((lo, hi)) => {
                let l = submap.grid.limits();
                let (a, b) = (l.cell_center(lo), l.cell_center(hi));
                Point2::new(0.5 * (a.x + b.x), 0.5 * (a.y + b.y))
            }
            None => record.origin_local.translation(),
        };
        if let Some(verdict) = self.redundant(sid, &submap.grid) {
            self.trim(sid, verdict);
            return Ok(());
        }
        // Kept, it is only read from here: 16-bit cells, and its pyramid and max-grids
        // drawn from them, as they are when built again (see `Frozen::build_search`).
        submap.grid.freeze();
        submap.pyramid.rebuild(&submap.grid);
        let Some(grids) = PrecomputedGrids::for_search(&submap.grid, &self.options.search) else {
            return Ok(());
        };
        let Some(Some(record)) = self.submaps.get_mut(sid) else {
            return Ok(());
        };
        self.search_clock += 1;
        let frozen = Frozen {
            submap,
            grids: Some(grids),
            used: self.search_clock,
            centre,
        };
        self.stats.submap_bytes += frozen.memory_bytes();
        record.frozen = Some(Box::new(frozen));
        self.kept.push(sid);
        self.stats.submaps = self.kept.len();
        self.evict_grids(sid);
        if self.options.recheck_optimizations > 0 {
            self.probation
                .push((sid, self.options.recheck_optimizations));
        }
        // Older nodes that pass through this submap's area, the nearest first.
        let nodes = &self.nodes;
        self.searchable
            .retain(|k| nodes.get(*k).is_some_and(|n| !n.points().is_empty()));
        let pairs = self.searchable.iter().map(|node| (sid, *node));
        let (cap, reach) = (
            self.options.max_searches_per_submap,
            self.options.max_distance,
        );
        for (sid, node, guess) in self.nearest(pairs, cap, reach) {
            self.try_loop(sid, node, guess, self.options.linear_window)?;
        }
        Ok(())
    }

    /// Searches `node` in submap `sid` around `guess` (`submap_from_node`, from
    /// [`Self::nearest`]); adds a loop edge when the match passes.
    fn try_loop(
        &mut self,
        sid: usize,
        node: usize,
        guess: Pose2,
        linear_window: f64,
    ) -> Result<(), GlobalError> {
        let o = self.options;
        self.ensure_grids(sid);
        let (Some(Some(record)), Some(n)) = (self.submaps.get(sid), self.nodes.get(node)) else {
            return Ok(());
        };
        let (Some(frozen), Some(g_origin), Some(g_node)) = (
            &record.frozen,
            self.graph.pose(record.vertex),
            self.node_pose(n),
        ) else {
            return Ok(());
        };
        let (Some(grids), Some(seen)) = (&frozen.grids, n.seen.as_deref()) else {
            return Ok(());
        };
        self.stats.searches += 1;
        let window = SearchWindow {
            linear: linear_window,
            angular: o.angular_window,
        };
        let ambiguity = Ambiguity {
            exclusion: o.ambiguity_distance,
            floor: o.max_ambiguity,
        };
        let points: &[Point2] = if o.search_known_points {
            let g = &frozen.submap.grid;
            self.search_buffer.clear();
            self.search_buffer.extend(
                seen.points
                    .iter()
                    .filter(|p| g.get(g.limits().cell_of(guess.transform(**p))) >= 0.0)
                    .copied(),
            );
            &self.search_buffer
        } else {
            &seen.points
        };
        let Some(found) =
            self.bnb
                .search(grids, points, guess, window, o.min_score, Some(ambiguity))
        else {
            return Ok(());
        };
        if found.runner_up.is_some() {
            self.stats.ambiguous += 1;
            return Ok(());
        }
        let (pose, quality, known) =
            self.frontend
                .refine_in(&frozen.submap, &seen.points, found.pose);
        let moved = pose.translation().distance(found.pose.translation());
        let min_known = self.frontend.options().matcher.min_known_points;
        if quality < o.min_quality || known < min_known || moved > 0.3 {
            self.stats.rejected += 1;
            return Ok(());
        }
        let (behind, judged) = crate::matcher::seen_from_behind(
            &frozen.submap.grid,
            &seen.points,
            seen.sensor,
            pose,
            o.behind_probe,
        );
        if behind as f64 > o.max_seen_from_behind * judged as f64 {
            self.stats.seen_from_behind += 1;
            return Ok(());
        }
        let measurement = record.origin_local.between(pose);
        let (from, to) = (record.vertex, n.vertex);
        let hessian = self.frontend.hessian_in(&frozen.submap, &seen.points, pose);
        let information = degeneracy_aware_information(&hessian, pose.theta, o.loop_sigma);
        let edge = Edge::with_information(from, to, measurement, information, true)
            .unwrap_or_else(|| Edge::with_sigma(from, to, measurement, o.loop_sigma, true));
        let near = (record.first_node..=record.last_node)
            .filter_map(|k| Some((k, self.nodes.get(k)?.local)))
            .min_by(|a, b| {
                let d = |p: &Pose2| p.translation().distance(pose.translation());
                d(&a.1).total_cmp(&d(&b.1))
            })
            .unwrap_or((record.origin_node, record.origin_local));
        let found = LoopEdge {
            from: record.origin_node,
            to: node,
            measurement,
            near: near.0,
            near_from_node: near.1.between(pose),
            score: found.score,
            quality,
        };
        // Where the loop says the node is, against where the graph has it.
        let correction = (g_origin * measurement) * g_node.inverse();
        // A correction larger than the frontend can have drifted over the path
        // between the submap and the node is a match to a look-alike place.
        let path = self
            .nodes
            .get(record.origin_node)
            .map_or(0.0, |o| (n.path - o.path).abs());
        let implied = g_origin * measurement;
        let shift = implied.translation().distance(g_node.translation());
        let turn = crate::pose::normalize_angle(implied.theta - g_node.theta).abs();
        if shift > o.max_drift * path + 0.5 || turn > o.max_heading_drift * path + 0.1 {
            self.stats.implausible += 1;
            return Ok(());
        }
        self.stats.candidates += 1;
        self.confirm(Pending {
            edge,
            found,
            correction,
            at: g_node.translation(),
            added: false,
            submap: sid,
        })
    }

    /// A candidate becomes an edge only when another candidate from a different node
    /// of the same revisit implies the same correction of the graph: a wrong match from
    /// aliasing is rarely repeated with the same offset, a right one always is.
    fn confirm(&mut self, mut candidate: Pending) -> Result<(), GlobalError> {
        let o = self.options;
        let window = 2 * o.submap_nodes.max(1);
        let node = candidate.found.to;
        self.pending
            .retain(|p| p.found.to + window >= node && node + window >= p.found.to);
        let at = candidate.at;
        let agrees = |p: &Pending| {
            let (a, b) = (candidate.correction, p.correction);
            let apart = p.found.to.abs_diff(node) >= 2;
            let d = a.transform(at).distance(b.transform(at));
            let dt = crate::pose::normalize_angle(a.theta - b.theta).abs();
            apart && d <= o.consistency_distance && dt <= o.consistency_angle
        };
        let mut confirmed = false;
        let mut to_add = Vec::new();
        for (k, p) in self.pending.iter().enumerate() {
            if agrees(p) {
                confirmed = true;
                if !p.added {
                    to_add.push(k);
                }
            }
        }
        for k in to_add {
            if let Some(p) = self.pending.get_mut(k) {
                p.added = true;
                let (edge, found, sid) = (p.edge, p.found, p.submap);
                self.add_loop(edge, found, sid)?;
            }
        }
        if confirmed {
            candidate.added = true;
            self.add_loop(candidate.edge, candidate.found, candidate.submap)?;
        }
        self.pending.push(candidate);
        Ok(())
    }

    fn add_loop(&mut self, edge: Edge, found: LoopEdge, sid: usize) -> Result<(), GlobalError> {
        // A candidate waiting for confirmation may name a node trimmed since.
        if self.graph.is_removed(edge.from) || self.graph.is_removed(edge.to) {
            return Ok(());
        }
        self.graph.add_edge(edge)?;
        self.last_loop_path = self.nodes.last().map_or(0.0, |n| n.path);
        if self.record_loop_edges {
            self.loop_edges.push(found);
        }
        self.stats.loops += 1;
        self.loops_since_optimization += 1;
        // The node's own submaps, still being built, are now tied to `sid`. They are
        // the newest: submaps are made in order, and each ends no earlier than the
        // one before, so the walk back stops at the first that ends before the node
        // (its cost that of the submaps in reach, not of every submap made).
        for record in self.submaps.iter_mut().rev().flatten() {
            if record.last_node < found.to {
                break;
            }
            let holds = (record.first_node..=record.last_node).contains(&found.to);
            if holds && record.frozen.is_none() && !record.trimmed {
                match record.ties.iter_mut().find(|(k, _)| *k == sid) {
                    Some((_, n)) => *n += 1,
                    None => record.ties.push((sid, 1)),
                }
            }
        }
        Ok(())
    }

    /// Whether a submap just finished maps nothing that a kept submap it is tied to by
    /// loop edges does not map already: how to trim it, or `None` to keep it.
    fn redundant(&self, sid: usize, grid: &ProbabilityGrid) -> Option<Trim> {
        let o = &self.options;
        let record = self.submaps.get(sid)?.as_ref()?;
        if o.trim_coverage > 1.0 {
            return None;
        }
        let world_from_new = record.world_from_grid(&self.graph)?;
        let occupied: Vec<Point2> = grid
            .tiles()
            .flat_map(|(t, cells)| {
                let origin = TiledGrid::<f32>::tile_origin(t);
                (0..cells.len()).filter_map(move |k| {
                    let (x, y) = (k as i32 % TILE_SIZE, k as i32 / TILE_SIZE);
                    (cells.get(k) >= 0.5).then(|| CellIndex::new(origin.x + x, origin.y + y))
                })
            })
            .map(|c| grid.limits().cell_center(c))
            .collect();
        if occupied.is_empty() {
            return None;
        }
        // The kept submaps to cover it, with `kept_from_new`: those tied to it by
        // enough loop edges and, once it is tied to one (its place in the graph is
        // then the loop edges' as well as the frontend's), every other kept submap
        // finished a few metres of path before it began. Together they must cover
        // it: a lap's submaps begin and end elsewhere than the last lap's, so one
        // alone rarely does.
        let tied_enough = |k: usize| {
            record
                .ties
                .iter()
                .any(|(t, n)| *t == k && *n >= o.trim_min_loops.max(1))
        };
        let first_path = self.nodes.get(record.first_node).map_or(0.0, |n| n.path);
        let cover: Vec<(usize, bool, &ProbabilityGrid, Pose2)> = self
            .kept
            .iter()
            .filter(|k| **k != sid)
            .filter_map(|&k| {
                let kept = self.submaps.get(k)?.as_ref()?;
                let f = kept.frozen.as_ref()?;
                let tied = tied_enough(k);
                let last = self.nodes.get(kept.last_node)?.path;
                if !tied && last + o.min_travel_gap >= first_path {
                    return None;
                }
                let world_from_kept = kept.world_from_grid(&self.graph)?;
                Some((
                    k,
                    tied,
                    &f.submap.grid,
                    world_from_kept.inverse() * world_from_new,
                ))
            })
            .collect();
        let tied = cover.iter().any(|(_, tied, _, _)| *tied);
        // Or, with `trim_after_trimmed`, when the submap before it was trimmed.
        let after_trimmed = o.trim_after_trimmed
            && sid > 0
            && self.submaps.get(sid - 1).is_some_and(|r| {
                // Trimmed with its vertex out of the graph: its host had been passed
                // more than `keep_nodes_of_passes` times.
                r.as_ref()
                    .is_some_and(|r| r.trimmed && self.graph.is_removed(r.vertex))
            });
        let depth = if tied || after_trimmed {
            1
        } else if o.untied_trim_depth > 0 {
            o.untied_trim_depth
        } else {
            return None;
        };
        // Per kept submap, the occupied cells it observes: counted in full only for
        // the host of an untied submap; otherwise the first kept submap observing a
        // cell settles it (the kept submaps of a campus are hundreds).
        let full_count = depth > 1;
        let mut seen = vec![0usize; cover.len()];
        let covered = occupied
            .iter()
            .filter(|p| {
                let mut n = 0;
                for (s, (_, _, g, kept_from_new)) in seen.iter_mut().zip(&cover) {
                    if g.get(g.limits().cell_of(kept_from_new.transform(**p))) >= 0.0 {
                        *s += 1;
                        n += 1;
                        if !full_count {
                            break;
                        }
                    }
                }
                n >= depth
            })
            .count();
        if (covered as f64) < o.trim_coverage * occupied.len() as f64 {
            return None;
        }
        if tied {
            return Some(Trim {
                host: None,
                cover: None,
            });
        }
        let host = seen
            .iter()
            .zip(&cover)
            .max_by_key(|(s, _)| **s)
            .map(|(_, (k, _, _, _))| *k);
        // After a trimmed submap it has no host, as before the depth rule.
        Some(Trim {
            host: host.filter(|_| depth > 1),
            cover: host,
        })
    }

    /// Trims submap `sid`: the scans of the nodes no kept or active submap holds are
    /// dropped from the final map. Once the kept submap most loop edges tie `sid` to
    /// has covered more than [`LoopClosureOptions::keep_nodes_of_passes`] submaps,
    /// `sid`'s vertex and those nodes also leave the pose graph: each (with the scans
    /// hanging from it) hangs from then on from that kept submap, where it is now. A
    /// chain of frontend edges through removed nodes is replaced by one edge between
    /// the nodes either side, its measurement the frontend's and its standard
    /// deviation grown with the square root of the nodes it spans. The graph then
    /// grows with the area mapped, not with the time spent in it. A submap with no
    /// host at all (untied, after a trimmed one) waits for `hang_untied_after`.
    fn trim(&mut self, sid: usize, verdict: Trim) {
        let Some(Some(record)) = self.submaps.get_mut(sid) else {
            return;
        };
        record.trimmed = true;
        let ties = std::mem::take(&mut record.ties);
        self.stats.trimmed += 1;
        // The host: the kept submap most loop edges tie `sid` to, counting this pass
        // (or, untied, the one `redundant` names).
        let host_vertex = verdict
            .host
            .or_else(|| ties.iter().max_by_key(|(_, n)| *n).map(|(k, _)| *k))
            .and_then(|k| self.submaps.get_mut(k)?.as_mut())
            .and_then(|r| {
                r.hosted += 1;
                (r.hosted > self.options.keep_nodes_of_passes).then_some(r.vertex)
            });
        let host = host_vertex.and_then(|v| Some((v, self.graph.pose(v)?)));
        if verdict.host.is_none() && ties.is_empty() && self.options.hang_untied_after > 0 {
            if let Some(cover) = verdict.cover {
                self.untied.push((sid, cover));
            }
        }
        self.leave_graph(sid, host);
    }

    /// Drops the points of `sid`'s nodes no kept or active submap holds and, given
    /// `host` (a vertex and its pose), takes them and `sid`'s vertex out of the graph
    /// to hang from it where they are now.
    fn leave_graph(&mut self, sid: usize, host: Option<(usize, Pose2)>) {
        let Some(Some(record)) = self.submaps.get(sid) else {
            return;
        };
        let (range, submap_vertex) = (record.first_node..=record.last_node, record.vertex);
        let mut removed = if host.is_some() {
            vec![submap_vertex]
        } else {
            Vec::new()
        };
        // The other submaps that can hold its nodes: the neighbours whose nodes reach
        // into its range (submaps are made in order, each starting and ending no
        // earlier than the one before).
        let (before, after) = self.submaps.split_at(sid.min(self.submaps.len()));
        let (start, end) = (*range.start(), *range.end());
        let earlier = before
            .iter()
            .rev()
            .flatten()
            .take_while(|r| r.last_node >= start);
        let later = after
            .iter()
            .skip(1)
            .flatten()
            .take_while(|r| r.first_node <= end);
        let overlapping: Vec<_> = earlier
            .chain(later)
            .filter(|r| !r.trimmed)
            .map(|r| r.first_node..=r.last_node)
            .collect();
        for node in range.clone() {
            let elsewhere = overlapping.iter().any(|r| r.contains(&node));
            if elsewhere {
                continue;
            }
            let pose = self.nodes.get(node).and_then(|n| self.node_pose(n));
            let Some(n) = self.nodes.get_mut(node) else {
                continue;
            };
            n.seen = None;
            if let (Some((v, world_from_host)), Some(pose), None) = (host, pose, n.anchor) {
                n.anchor = Some((v, world_from_host.between(pose)));
                removed.push(n.vertex);
                self.stats.removed += 1;
            }
        }
        self.bridge(range, &removed);
        self.graph.remove_nodes(&removed);
    }

    /// The untied submaps trimmed `hang_untied_after` submaps before `sid` leave the
    /// graph (see [`LoopClosureOptions::hang_untied_after`]).
    fn hang_untied(&mut self, sid: usize) {
        let lag = self.options.hang_untied_after;
        while let Some(&(untied, cover)) = self.untied.first() {
            if untied + lag > sid {
                break;
            }
            self.untied.remove(0);
            let host = self
                .submaps
                .get_mut(cover)
                .and_then(|r| r.as_mut())
                .filter(|r| !r.trimmed)
                .map(|r| {
                    r.hosted += 1;
                    r.vertex
                });
            let host = host
                .filter(|v| !self.graph.is_removed(*v))
                .and_then(|v| Some((v, self.graph.pose(v)?)));
            if host.is_some() {
                self.leave_graph(untied, host);
            }
        }
    }

    /// Frontend edges over each run of nodes of `range` about to leave the graph
    /// (their vertices in `removed`): one edge from the node just before the run (or,
    /// when that one left the graph before, from the vertex it hangs from) to the
    /// first node after it still in the graph, its measurement the frontend's.
    fn bridge(&mut self, range: std::ops::RangeInclusive<usize>, removed: &[usize]) {
        let leaving = |n: &Node| n.anchor.is_some() && removed.contains(&n.vertex);
        let end = (*range.end() + 1).min(self.nodes.len());
        let mut k = *range.start();
        while k < end {
            if !self.nodes.get(k).is_some_and(leaving) {
                k += 1;
                continue;
            }
            let start = k;
            while self.nodes.get(k).is_some_and(leaving) {
                k += 1;
            }
            // From where the node before the run is held: its vertex, or the kept
            // submap it hangs from, where trimming pinned it. Reaching back instead
            // to the last node still in the graph (before a stretch trimmed pass
            // after pass) spans hundreds of nodes of frontend drift with one weak
            // edge: on the README's walk (40 laps) a featureless corridor, whose
            // loop matches are refused, then hung from that edge alone, and the
            // optimiser moved the newest nodes 10 m along it.
            let Some(b) = start.checked_sub(1) else {
                continue;
            };
            // To the first node after it still in the graph. Past the run may lie
            // nodes that left before (a submap rechecked after the one that followed
            // it was trimmed): the edge bridging those hung from this run's last node
            // and leaves with it, so this one must reach past them too, or the graph
            // falls in two.
            let Some(a) = self.nodes.iter_from(k).position(|n| n.anchor.is_none()) else {
                continue;
            };
            let a = a + k;
            let (Some(before), Some(after)) = (self.nodes.get(b), self.nodes.get(a)) else {
                continue;
            };
            let (from, from_before) = before.anchor.unwrap_or((before.vertex, Pose2::IDENTITY));
            if self.graph.is_removed(from) {
                continue;
            }
            // As loose as the loosest edge it stands in for.
            let first = self.restarted.partition_point(|k| *k <= b);
            let over_restart = self.restarted.get(first).is_some_and(|k| *k <= a);
            let (sigma, robust) = self.frontend_noise(over_restart, (a - b) as f64);
            let edge = Edge::with_sigma(
                from,
                after.vertex,
                from_before * before.local.between(after.local),
                sigma,
                robust,
            );
            // Both ends are in the graph: this cannot fail but on bad options, and then
            // the submap and loop edges still hold the nodes.
            let _ = self.graph.add_edge(edge);
        }
    }
}

/// The kept finished submaps as relocalisation sees them (see
/// [`LoopClosureOptions::relocalization_submaps`]).
struct KeptSubmaps<'a> {
    submaps: &'a [Option<SubmapRecord>],
    /// Which of them are kept (see [`GlobalSlam::kept`]).
    kept: &'a [usize],
    graph: &'a PoseGraph,
    world_from_frontend: Pose2,
    /// Submaps whose centre is farther than the window plus this from the guess are
    /// not searched (m).
    reach: f64,
    cap: usize,
    options: RelocalizationOptions,
    /// How the loop search builds max-grids, to build dropped ones again.
    search_options: LoopSearchOptions,
    min_known: usize,
}

impl KeptSubmaps<'_> {
    /// The best place of `points` (robot frame) in the kept submaps near `guess`
    /// (`frontend_from_robot`), in the frontend's frame, if one fits clearly.
    fn search(
        &self,
        bnb: &mut BranchAndBound,
        matcher: &mut ScanMatcher,
        points: &[Point2],
        guess: Pose2,
        searches: &mut usize,
    ) -> Option<Placement> {
        let r = self.options;
        let world_guess = self.world_from_frontend * guess;
        let mut near: Vec<(f64, &Frozen, Pose2)> = self
            .kept
            .iter()
            .filter_map(|k| self.submaps.get(*k)?.as_ref())
            .filter_map(|record| {
                let frozen = record.frozen.as_deref()?;
                let world_from_grid = record.world_from_grid(self.graph)?;
                let d = world_from_grid
                    .inverse()
                    .transform(world_guess.translation())
                    .distance(frozen.centre);
                (d <= r.linear_window + self.reach).then_some((d, frozen, world_from_grid))
            })
            .collect();
        near.sort_by(|a, b| a.0.total_cmp(&b.0));
        let frontend_from_world = self.world_from_frontend.inverse();
        let mut best: Option<Placement> = None;
        for (_, frozen, world_from_grid) in near.into_iter().take(self.cap) {
            *searches += 1;
            let around = world_from_grid.inverse() * world_guess;
            // Dropped max-grids and pyramid are built for this search only:
            // relocalisation is rare.
            let (rebuilt, pyramid);
            let submap = &frozen.submap;
            let (grids, map) = match &frozen.grids {
                Some(g) => (g, (&submap.grid, &submap.pyramid)),
                None => {
                    rebuilt = PrecomputedGrids::for_search(&submap.grid, &self.search_options);
                    let Some(g) = &rebuilt else { continue };
                    pyramid = MatchPyramid::built(&submap.grid, submap.pyramid.level_count());
                    (g, (&submap.grid, &pyramid))
                }
            };
            let found = wide_search(&r, self.min_known, bnb, grids, map, matcher, points, around);
            if let Some((pose, quality, known)) = found {
                if best.is_none_or(|b| quality > b.1) {
                    best = Some((frontend_from_world * world_from_grid * pose, quality, known));
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 12 x 8 m floor with an inner block and some furniture, so that places differ.
    fn walls() -> Vec<(Point2, Point2)> {
        let p = Point2::new;
        vec![
            (p(0.0, 0.0), p(12.0, 0.0)),
            (p(12.0, 0.0), p(12.0, 8.0)),
            (p(12.0, 8.0), p(0.0, 8.0)),
            (p(0.0, 8.0), p(0.0, 0.0)),
            (p(3.0, 3.0), p(9.0, 3.0)),
            (p(9.0, 3.0), p(9.0, 5.0)),
            (p(9.0, 5.0), p(3.0, 5.0)),
            (p(3.0, 5.0), p(3.0, 3.0)),
            (p(1.0, 1.0), p(1.6, 1.0)),
            (p(10.5, 6.5), p(11.0, 7.2)),
            (p(6.0, 7.3), p(6.6, 7.3)),
            (p(11.3, 1.5), p(11.3, 2.2)),
        ]
    }

    fn scan_in(w: &[(Point2, Point2)], range_max: f64, pose: Pose2, stamp: Stamp) -> LaserScan {
        crate::test_world::scan_360(w, range_max, pose, stamp)
    }

    /// Two laps around the inner block, optimising every 5 nodes in line or in the
    /// background.
    fn two_laps(background: bool) -> (GlobalSlam, Vec<Pose2>) {
        laps(2, background)
    }

    /// The corners of `n` laps around the inner block, back at the first.
    fn lap_waypoints(n: usize) -> Vec<(f64, f64)> {
        let corners = [(1.5, 1.5), (10.5, 1.5), (10.5, 6.5), (1.5, 6.5)];
        std::iter::repeat_n(corners, n)
            .flatten()
            .chain(corners[..1].iter().copied())
            .collect()
    }

    /// `n` laps around the inner block.
    fn laps(n: usize, background: bool) -> (GlobalSlam, Vec<Pose2>) {
        let laps = lap_waypoints(n);
        let options = LoopClosureOptions {
            submap_nodes: 20,
            // 20 nodes 0.4 m apart.
            min_travel_gap: 8.0,
            sample_every: 1,
            optimize_every: 5,
            background,
            ..LoopClosureOptions::default()
        };
        run(&walls(), 20.0, &path(&laps, 0.4), options, None)
    }

    /// A node whose scan restarted the submaps (a jump to the whole map's answer the
    /// frontend could not be sure of) is tied to the one before loosely, under the
    /// robust loss, and by its odometry although the odometry edges are off; any
    /// other node firmly, by the frontend alone.
    #[test]
    fn a_restarted_node_is_tied_loosely_and_by_its_odometry() {
        let truth = path(&lap_waypoints(1), 0.4);
        let options = LoopClosureOptions::default();
        assert!(!options.odometry.enabled);
        let (mut slam, _) = run(&walls(), 20.0, &truth[..8], options, Some(1.0));
        let into = |slam: &mut GlobalSlam, k: usize, restarted: bool| {
            let mut scan = scan_in(&walls(), 20.0, truth[k], Stamp::from_micros(k as i64));
            scan.odometry = Some(truth[k]);
            slam.add_node(&scan, truth[k], restarted).unwrap();
            let to = slam.nodes.last().map(|n| n.vertex).unwrap();
            let edges: Vec<Edge> = slam
                .graph
                .edges()
                .iter()
                .filter(|e| {
                    e.to == to && !slam.submaps.iter().flatten().any(|s| s.vertex == e.from)
                })
                .copied()
                .collect();
            edges
        };
        let diagonal = |e: &Edge| [0, 1, 2].map(|k| e.sqrt_information[(k, k)]);
        let firm = options.frontend_sigma.map(|s| 1.0 / s);
        let edges = into(&mut slam, 8, false);
        assert_eq!(edges.len(), 1, "{edges:?}");
        assert!(!edges[0].robust && diagonal(&edges[0]) == firm, "{edges:?}");
        let edges = into(&mut slam, 9, true);
        assert_eq!(edges.len(), 2, "{edges:?}");
        let f = options.restart_edge_sigma_factor;
        let loose = firm.map(|u| u / f);
        let frontend = edges.iter().find(|e| diagonal(e) == loose);
        assert!(frontend.is_some_and(|e| e.robust), "{edges:?}");
        let odometry = edges.iter().find(|e| diagonal(e) != loose);
        let step = truth[8].between(truth[9]);
        assert!(
            odometry.is_some_and(|e| e.robust && (e.measurement.x - step.x).abs() < 1e-9),
            "{edges:?}"
        );
    }

    /// On the second lap every node is searched in the first lap's submaps; the loop
    /// edges found must agree with the truth, and the trajectory must stay on it.
    #[test]
    fn closes_loops_on_a_second_lap_and_every_edge_is_right() {
        let (slam, per_scan) = two_laps(false);
        let stats = *slam.stats();
        assert!(stats.loops >= 10, "{stats:?}");
        assert_eq!(slam.loop_edges().len(), stats.loops);
        for (e, err) in loop_errors(&slam, &per_scan) {
            assert!(
                err.translation().norm() < 0.1 && err.theta.abs() < 0.02,
                "{e:?}: {err:?}"
            );
        }
        let worst = worst_error(&slam, &per_scan);
        assert!(worst < 0.1, "worst trajectory error {worst}");
        assert!(slam.render().unwrap().known_bounds().is_some());
        // Seen from the submap's node nearest the match, each edge is as right, and
        // that node is no farther from the match than the submap's first.
        let stamps: Vec<Stamp> = slam.node_stamps().collect();
        let scans: Vec<usize> = slam.node_scans().collect();
        for e in slam.loop_edges() {
            let truth = per_scan[scans[e.near]].between(per_scan[scans[e.to]]);
            let err = truth.between(e.near_from_node);
            assert!(
                err.translation().norm() < 0.1 && err.theta.abs() < 0.02,
                "{e:?}"
            );
            let (near, first) = (e.near_from_node.translation(), e.measurement.translation());
            assert!(near.norm() <= first.norm() + 1e-9, "{e:?}");
            assert_eq!(scans[e.to], (stamps[e.to].0 / 100_000_000) as usize);
        }
    }

    /// The floor with its east wall opened on a featureless corridor 30 m long, and
    /// `laps` laps through the room and 21 m down the corridor and back.
    fn room_and_corridor_laps(laps: usize) -> (Vec<(Point2, Point2)>, Vec<Pose2>) {
        let p = Point2::new;
        let mut world = crate::test_world::floor();
        // The floor's east wall opens at y 2-4 on a corridor 30 m long.
        world.retain(|(a, b)| !(a.x == 10.0 && b.x == 10.0));
        world.extend([
            (p(10.0, 0.0), p(10.0, 2.0)),
            (p(10.0, 4.0), p(10.0, 7.0)),
            (p(10.0, 2.0), p(40.0, 2.0)),
            (p(10.0, 4.0), p(40.0, 4.0)),
            (p(40.0, 2.0), p(40.0, 4.0)),
        ]);
        let lap = [
            (1.0, 1.5),
            (9.0, 1.5),
            (9.0, 3.0),
            (30.0, 3.0),
            (9.0, 3.0),
            // North of the pillar at (3-3.6, 5.5-6.1).
            (9.0, 6.5),
            (1.0, 6.5),
            (1.0, 1.5),
        ];
        let wp: Vec<(f64, f64)> = std::iter::repeat_n(lap, laps).flatten().collect();
        (world, path(&wp, 0.4))
    }

    /// `laps` of [`room_and_corridor_laps`] in 10-node submaps, odometry 2 % long,
    /// the nodes of every pass trimmed against a kept submap leaving the graph
    /// (`keep_nodes_of_passes` 0), with `options` as set: the run's stats, the worst
    /// scan's error (m), and whether the graph is still in one piece.
    fn corridor_run(laps: usize, options: LoopClosureOptions) -> (LoopStats, f64, bool) {
        let (world, truth) = room_and_corridor_laps(laps);
        let options = LoopClosureOptions {
            submap_nodes: 10,
            min_travel_gap: 6.0,
            keep_nodes_of_passes: 0,
            ..options
        };
        let (slam, per_scan) = run(&world, 8.0, &truth, options, Some(1.02));
        let worst = worst_error(&slam, &per_scan);
        (*slam.stats(), worst, connected(&slam.graph))
    }

    /// Without `trim_after_trimmed`, the corridor submaps no loop edge ties are
    /// trimmed once `untied_trim_depth` kept submaps cover them: the corridor has been
    /// kept that often already.
    #[test]
    fn an_untied_submap_kept_often_enough_already_is_trimmed() {
        let kept = |depth: usize| {
            let options = LoopClosureOptions {
                trim_after_trimmed: false,
                untied_trim_depth: depth,
                ..LoopClosureOptions::default()
            };
            let (stats, worst, _) = corridor_run(5, options);
            (stats, worst)
        };
        let (off, w0) = kept(0);
        let (on, w1) = kept(3);
        // Measured: 25 kept (12.6 MB) against 107 (19.2 MB), 194 trimmed against 112;
        // before loop candidates were checked for points hit from behind, 22 (12.0
        // MB) against 105 (18.8 MB; 14.2 against 26.7 MB with f32 cells, 15.1
        // against 40.5 MB while every kept submap held its matching pyramid, which is
        // now dropped with its max-grids), 197 trimmed against 114. The price: the
        // worst scan 0.27 m off against 0.22 m (0.80 against 0.36 m before the
        // check), the corridor's nodes hanging where odometry 2 % long put them, with
        // fewer submaps there to close loops on.
        assert!(
            on.submaps * 3 < off.submaps && 3 * on.submap_bytes < 2 * off.submap_bytes,
            "{on:?} {off:?}"
        );
        assert!(w1 < 0.85 && w0 < 0.37, "worst {w1} m with, {w0} m without");
    }

    /// Laps through a furnished room and down a featureless corridor off it: once a
    /// pass's room submaps are trimmed and their nodes have left the graph, the
    /// corridor submap after them, whose loop matches are ambiguous, goes too with
    /// `trim_after_trimmed`, and is kept without.
    #[test]
    fn the_untied_submap_after_a_trimmed_pass_is_trimmed_too() {
        let trimmed = |on: bool| {
            let options = LoopClosureOptions {
                trim_after_trimmed: on,
                untied_trim_depth: 0,
                ..LoopClosureOptions::default()
            };
            let (stats, worst, _) = corridor_run(4, options);
            (stats, worst)
        };
        let (on, w1) = trimmed(true);
        let (off, w0) = trimmed(false);
        // Measured: 103 trimmed against 88, the kept holding 15.2 against 17.2 MB (in
        // 16-bit cells); the worst scan 0.193 m off against 0.239 m (before the
        // untied submap's nodes left the graph after three submaps,
        // `hang_untied_after`, 93 trimmed, 15.9 MB, 0.231 m; hanging them at once, in
        // a build that had it, not kept, 0.264 m; before loop
        // candidates were checked for points hit from behind: 93 against 90, 16.1
        // against 16.9 MB, 0.368 against 0.464 m in the
        // corridor, where odometry runs 2 % long; 0.355 against 0.395 m with f32
        // cells, when the run without was asserted under 0.42 m: the claim is the
        // comparison). Before trimmed runs were bridged from their hosts (see
        // `bridge`) it was 0.36 against 0.33 m, the price of fewer submaps to close
        // loops on; with the nodes after a trimmed run held where it hangs, the
        // trimming no longer costs the corridor anything.
        assert!(
            on.trimmed > off.trimmed && on.submap_bytes < off.submap_bytes,
            "{on:?} {off:?}"
        );
        assert!(w1 < 0.37 && w1 <= w0, "worst {w1} m with, {w0} m without");
    }

    /// The nodes of an untied submap trimmed after a trimmed pass leave the graph a
    /// few submaps later (`hang_untied_after`), so that the graph stops growing lap
    /// by lap; the corridor, where they hang as they were, pays a little for it.
    #[test]
    fn untied_trimmed_submaps_leave_the_graph_a_few_submaps_later() {
        let graph = |after: usize| {
            let options = LoopClosureOptions {
                untied_trim_depth: 0,
                hang_untied_after: after,
                ..LoopClosureOptions::default()
            };
            let (stats, worst, connected) = corridor_run(5, options);
            assert!(connected, "the graph fell apart");
            (stats, worst)
        };
        let (on, w1) = graph(3);
        let (off, w0) = graph(0);
        let in_graph = |s: &LoopStats| s.nodes - s.removed;
        // Measured: 460 of 1094 nodes in the graph against 570, 87 submaps kept
        // against 100 (132 trimmed against 119: with those nodes gone, the ones
        // after them are trimmed more often); the worst scan 0.275 m off against
        // 0.241 m. With 1, 5, 10 and 20 submaps' wait: 145, 485, 485 and 510 nodes,
        // worst 0.257, 0.323, 0.373 and 0.256 m.
        assert!(
            6 * in_graph(&on) < 5 * in_graph(&off) && on.submaps < off.submaps,
            "{on:?} {off:?}"
        );
        assert!(w1 < 0.3 && w0 < 0.3, "worst {w1} m with, {w0} m without");
    }

    /// Whether every vertex still in the graph is joined to the first by edges.
    fn connected(graph: &PoseGraph) -> bool {
        let mut reached = vec![false; graph.len()];
        let Some(first) = (0..graph.len()).find(|v| !graph.is_removed(*v)) else {
            return true;
        };
        reached[first] = true;
        let mut grew = true;
        while grew {
            grew = false;
            for e in graph.edges() {
                if reached[e.from] != reached[e.to] {
                    (reached[e.from], reached[e.to]) = (true, true);
                    grew = true;
                }
            }
        }
        (0..graph.len()).all(|v| graph.is_removed(v) || reached[v])
    }

    /// `laps` laps of the inner block in 10-node submaps with no loop edge and no
    /// trimming of its own, for the trims a test makes by hand.
    fn untrimmed_laps(laps: usize) -> GlobalSlam {
        let options = LoopClosureOptions {
            submap_nodes: 10,
            min_score: 1.1,
            trim_coverage: 2.0,
            keep_nodes_of_passes: 0,
            final_passes: 0,
            ..LoopClosureOptions::default()
        };
        let (slam, _) = run(
            &walls(),
            20.0,
            &path(&lap_waypoints(laps), 0.4),
            options,
            None,
        );
        slam
    }

    /// A submap kept when finished may be trimmed at a later check, after the two
    /// following it were (see [`LoopClosureOptions::recheck_optimizations`]): the
    /// nodes it shares with the next then leave the graph, and beyond them lie nodes
    /// that left before. The frontend edges must bridge both runs at once, or the
    /// graph falls in two, the later part held by loop edges alone.
    #[test]
    fn trimming_out_of_order_keeps_the_graph_in_one_piece() {
        let mut slam = untrimmed_laps(1);
        let finished = slam.stats().submaps;
        assert!(finished >= 6, "{finished} finished submaps");
        assert!(connected(&slam.graph));
        // Submap 0 hosts; 3 and 4 go, then 2 (whose nodes shared with 3 leave now).
        for sid in [3, 4, 2] {
            slam.trim(
                sid,
                Trim {
                    host: Some(0),
                    cover: None,
                },
            );
        }
        assert!(slam.stats.removed > 0, "{:?}", slam.stats);
        assert!(connected(&slam.graph), "the graph fell in two");
    }

    /// Trims the submaps `sids` in order, each hung from the first submap.
    fn trim_onto_the_first(slam: &mut GlobalSlam, sids: std::ops::RangeInclusive<usize>) {
        for sid in sids {
            let host = Some(0);
            slam.trim(sid, Trim { host, cover: None });
        }
    }

    /// Trimming pass after pass along one stretch: each run of nodes leaving the graph
    /// is bridged from where the node before it hangs (the host), not from the last
    /// node still in the graph before the whole stretch, whose one weak edge would
    /// then span the stretch's drift (on the README's walk the newest nodes, held by
    /// it alone along a corridor, were moved 10 m).
    #[test]
    fn a_trimmed_stretch_is_bridged_from_its_host() {
        let mut slam = untrimmed_laps(2);
        let finished = slam.stats().submaps;
        assert!(finished >= 10, "{finished} finished submaps");
        trim_onto_the_first(&mut slam, 3..=8);
        assert!(slam.stats.removed >= 20, "{:?}", slam.stats);
        assert!(connected(&slam.graph));
        let node_of: std::collections::HashMap<usize, usize> = slam
            .nodes
            .iter()
            .enumerate()
            .map(|(k, n)| (n.vertex, k))
            .collect();
        for e in slam.graph.edges().iter().filter(|e| !e.robust) {
            if let (Some(a), Some(b)) = (node_of.get(&e.from), node_of.get(&e.to)) {
                assert!(a.abs_diff(*b) <= 10, "a frontend edge over nodes {a}..{b}");
            }
        }
    }

    /// A bridge over nodes leaving the graph stands in for the frontend edges along
    /// them: where one of those was held loosely, into a node whose scan restarted the
    /// submaps, so is the bridge, or trimming would hold the jump as firmly as any
    /// step.
    #[test]
    fn a_bridge_over_a_restarted_node_is_as_loose_as_the_edge_into_it() {
        let trimmed = |marked: Option<usize>| {
            let mut slam = untrimmed_laps(2);
            slam.restarted.extend(marked);
            trim_onto_the_first(&mut slam, 3..=8);
            slam
        };
        // In the last submap trimmed, among the nodes it shared with the one before:
        // they leave with it, and the node after them stays in the graph (the next
        // submap holds it), so the bridge over them stays too. (A bridge over nodes
        // of an earlier submap gives way to one from where they hang.)
        let plain = trimmed(None);
        let marked = plain
            .submaps
            .get(8)
            .and_then(|r| r.as_ref())
            .map(|r| r.first_node + 1)
            .unwrap();
        assert!(plain.nodes.get(marked).unwrap().anchor.is_some());
        let loose = trimmed(Some(marked));
        let f = loose.options.restart_edge_sigma_factor;
        let (a, b) = (plain.graph.edges(), loose.graph.edges());
        assert_eq!(a.len(), b.len());
        let node_of = |v: usize| plain.nodes.iter().position(|n| n.vertex == v);
        let mut differ = 0;
        for (p, l) in a.iter().zip(b) {
            assert_eq!((p.from, p.to, p.measurement), (l.from, l.to, l.measurement));
            if p == l {
                continue;
            }
            differ += 1;
            assert!(!p.robust && l.robust, "{p:?} {l:?}");
            let ratio = p.sqrt_information[(0, 0)] / l.sqrt_information[(0, 0)];
            assert!((ratio - f).abs() < 1e-9, "{ratio}");
            assert!(node_of(p.to).is_some_and(|k| k > marked), "{p:?}");
        }
        assert!(differ >= 1);
    }

    /// Submaps of a few nodes hold a fraction of what a 20 m scan sees from a few
    /// metres away: scored over every point, a right match sinks below `min_score`;
    /// over the points on cells the submap observed, it is found.
    #[test]
    fn small_submaps_are_searched_with_the_points_they_can_explain() {
        let wp = lap_waypoints(2);
        let loops = |known: bool| {
            let options = LoopClosureOptions {
                submap_nodes: 4,
                min_travel_gap: 8.0,
                sample_every: 1,
                optimize_every: 5,
                search_known_points: known,
                ..LoopClosureOptions::default()
            };
            let (slam, truth) = run(&walls(), 20.0, &path(&wp, 0.4), options, None);
            (*slam.stats(), worst_error(&slam, &truth))
        };
        let (with, w1) = loops(true);
        let (without, w0) = loops(false);
        // Measured at `min_score` 0.35: 1083 candidates pass their checks against
        // 605, 824 loop edges against 569, worst error 0.0106 against 0.0082 m, and
        // 60 candidates refused as implausible or hit from behind against 97. At 0.4
        // the all-points search also held the trajectory worse (worst 0.0156 against
        // 0.0106 m); at 0.35 it finds enough right matches in this toy to hold it, so
        // what is asserted is what the option is for, finding the matches, with the
        // known points' edges right (on the logs they still pay in accuracy: see
        // `LoopClosureOptions::min_score`). Before candidates were checked for points
        // hit from behind (at 0.4): 2529 edges against 1491, worst 0.014 against
        // 0.023 m.
        let refused = |s: &LoopStats| s.implausible + s.seen_from_behind;
        assert!(
            10 * with.candidates > 15 * without.candidates
                && 10 * with.loops > 13 * without.loops
                && w1 < 0.015
                && refused(&with) < refused(&without),
            "{with:?} {w1} against {without:?} {w0}"
        );
    }

    /// Each node matched again in the map of the whole run: with noisy ranges, the
    /// trajectory is truer at the small scale and the large (measured with the
    /// default 3 passes: 11.0 -> 10.4 mm mean error between scans a pose apart, the
    /// worst scan 63 -> 44 mm; 11.6 -> 11.0 and 64 -> 47 mm before loop candidates
    /// were checked for points hit from behind).
    #[test]
    fn the_final_refinement_brings_the_nodes_closer_to_the_truth() {
        let truth = path(&lap_waypoints(2), 0.4);
        let measure = |final_passes: usize| {
            let options = LoopClosureOptions {
                submap_nodes: 20,
                min_travel_gap: 8.0,
                final_passes,
                ..LoopClosureOptions::default()
            };
            let (slam, per_scan) = run_noisy(&walls(), 20.0, &truth, options, None, 0.05);
            let poses: Vec<Pose2> = slam.trajectory().iter().map(|(_, p)| *p).collect();
            // Between scans one pose (three scans) apart, and anchored at the first.
            let steps: Vec<f64> = (3..poses.len())
                .map(|k| {
                    let est = poses[k - 3].between(poses[k]);
                    let t = per_scan[k - 3].between(per_scan[k]);
                    t.between(est).translation().norm()
                })
                .collect();
            let step = steps.iter().sum::<f64>() / steps.len() as f64;
            (step, worst_error(&slam, &per_scan), *slam.stats())
        };
        let (step0, worst0, stats0) = measure(0);
        let passes = LoopClosureOptions::default().final_passes;
        let (step, worst, stats) = measure(passes);
        assert_eq!(stats0.final_passes, 0);
        assert_eq!(stats.final_passes, passes);
        assert!(stats.final_refined > 0, "{stats:?}");
        assert!(step < step0, "{step} against {step0}");
        assert!(worst < worst0, "{worst} against {worst0}");
    }

    /// Going round the same floor again and again, submaps of places mapped already are
    /// trimmed and their nodes leave the pose graph: what is kept, searched and
    /// optimised grows with the area, not the time, and the trajectory stays on the
    /// truth. Measured: 2 laps keep 6 submaps (13 trimmed), 4 laps keep 6 (32 trimmed);
    /// the graph has 154 nodes and 813 edges after 2 laps (186 nodes made) and the same
    /// after 4 (378 made; 165 and 785, 176 and 851 before loop candidates were checked
    /// for points hit from behind): the nodes of `keep_nodes_of_passes` passes per
    /// kept submap stay, later ones leave. Without trimming 4 laps keep 38 submaps.
    #[test]
    fn laps_in_one_area_keep_the_submaps_bounded() {
        let (two, truth_two) = laps(2, false);
        let (four, truth_four) = laps(4, false);
        let (a, b) = (*two.stats(), *four.stats());
        assert!(b.nodes > 2 * a.nodes, "{a:?} {b:?}");
        assert!(
            b.trimmed > a.trimmed && b.submaps <= a.submaps + 1,
            "{a:?} {b:?}"
        );
        let kept = |s: &GlobalSlam| s.nodes.iter().filter(|n| !n.points().is_empty()).count();
        let (g2, g4) = (&two.graph, &four.graph);
        assert!(
            b.removed > a.removed && b.removed > b.nodes / 2,
            "{a:?} {b:?}"
        );
        // Two more laps made 192 nodes; the graph took none of them and no edges.
        let made = b.nodes - a.nodes;
        assert!(
            g4.active_count() <= g2.active_count() + made / 10
                && g4.edge_count() <= g2.edge_count() + made / 2,
            "graph: {} nodes, {} edges after two laps; {}, {} after four",
            g2.active_count(),
            g2.edge_count(),
            g4.active_count(),
            g4.edge_count()
        );
        assert!(
            kept(&four) <= kept(&two) + 20,
            "{} vs {}",
            kept(&four),
            kept(&two)
        );
        assert!(worst_error(&two, &truth_two) < 0.1);
        assert!(
            worst_error(&four, &truth_four) < 0.1,
            "{}",
            worst_error(&four, &truth_four)
        );
        // Without trimming every lap's submaps stay.
        let untrimmed = LoopClosureOptions {
            trim_coverage: 2.0,
            ..four.options
        };
        let (all, _) = run(
            &walls(),
            20.0,
            &path(&lap_waypoints(4), 0.4),
            untrimmed,
            None,
        );
        assert_eq!(all.stats().trimmed, 0);
        assert!(
            all.stats().submaps > 2 * b.submaps,
            "{:?} {b:?}",
            all.stats()
        );
        // The bytes reported are those the kept submaps hold (checked by `run_noisy`
        // before it finishes), and trimming is what keeps them down.
        assert!(
            b.submap_bytes > 0 && all.stats().submap_bytes > 2 * b.submap_bytes,
            "{} against {}",
            b.submap_bytes,
            all.stats().submap_bytes
        );
    }

    /// Runs global SLAM over `truth` (three scans per pose) in `world`; returns it and
    /// the truth of every scan.
    fn run(
        world: &[(Point2, Point2)],
        range: f64,
        truth: &[Pose2],
        options: LoopClosureOptions,
        odometry_scale: Option<f64>,
    ) -> (GlobalSlam, Vec<Pose2>) {
        run_noisy(world, range, truth, options, odometry_scale, 0.0)
    }

    /// As [`run`], each range off by up to `noise` m (uniform, seeded).
    fn run_noisy(
        world: &[(Point2, Point2)],
        range: f64,
        truth: &[Pose2],
        options: LoopClosureOptions,
        odometry_scale: Option<f64>,
        noise: f32,
    ) -> (GlobalSlam, Vec<Pose2>) {
        let mut slam = GlobalSlam::new(SlamOptions::default(), options).unwrap();
        // The tests judge every loop edge against the truth.
        slam.record_loop_edges(true);
        let mut per_scan = Vec::new();
        // xorshift64: the same noise on every run.
        let mut state = 0x2545_f491_4f6c_dd1d_u64;
        let mut uniform = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        for (k, p) in truth.iter().enumerate() {
            for r in 0..3 {
                let stamp = Stamp::from_micros((k * 3 + r) as i64 * 100_000);
                let mut scan = scan_in(world, range, *p, stamp);
                for v in scan.ranges.iter_mut().filter(|v| v.is_finite()) {
                    *v += noise * uniform();
                }
                // Wheel odometry that overestimates distance by the given factor.
                scan.odometry = odometry_scale.map(|f| Pose2::new(p.x * f, p.y * f, p.theta));
                slam.process(&scan).unwrap();
                per_scan.push(*p);
            }
        }
        // The bytes reported are those the kept submaps hold, until the end of the
        // run drops them.
        let held = |s: &GlobalSlam| -> usize {
            s.submaps
                .iter()
                .flatten()
                .filter_map(|r| r.frozen.as_deref())
                .map(Frozen::memory_bytes)
                .sum()
        };
        assert_eq!(slam.stats().submap_bytes, held(&slam));
        slam.finish().unwrap();
        assert_eq!(held(&slam), 0);
        (slam, per_scan)
    }

    /// Straight segments through `waypoints` in steps of about `step` m, turning on
    /// the spot (15 deg a step) at each waypoint.
    fn path(waypoints: &[(f64, f64)], step: f64) -> Vec<Pose2> {
        let mut out: Vec<Pose2> = Vec::new();
        for w in waypoints.windows(2) {
            let (a, b) = (w[0], w[1]);
            let heading = (b.1 - a.1).atan2(b.0 - a.0);
            if let Some(last) = out.last().copied() {
                let turn = crate::pose::normalize_angle(heading - last.theta);
                let n = (turn.abs() / 0.26).ceil() as i32;
                for t in 1..=n {
                    out.push(Pose2::new(
                        a.0,
                        a.1,
                        last.theta + turn * f64::from(t) / f64::from(n),
                    ));
                }
            }
            let n = ((b.0 - a.0).hypot(b.1 - a.1) / step).ceil() as i32;
            for s in 0..n {
                let t = f64::from(s) / f64::from(n);
                out.push(Pose2::new(
                    a.0 + t * (b.0 - a.0),
                    a.1 + t * (b.1 - a.1),
                    heading,
                ));
            }
        }
        out
    }

    /// Every loop edge with its error against the truth (`per_scan`: the truth of
    /// each scan, 100 ms apart, as [`run`] makes them).
    fn loop_errors(slam: &GlobalSlam, per_scan: &[Pose2]) -> Vec<(LoopEdge, Pose2)> {
        let stamps: Vec<Stamp> = slam.node_stamps().collect();
        let truth_of = |s: Stamp| per_scan[(s.0 / 100_000_000) as usize];
        slam.loop_edges()
            .iter()
            .map(|e| {
                let expected = truth_of(stamps[e.from]).between(truth_of(stamps[e.to]));
                (*e, expected.between(e.measurement))
            })
            .collect()
    }

    fn worst_error(slam: &GlobalSlam, truth: &[Pose2]) -> f64 {
        let first = truth[0];
        slam.trajectory()
            .iter()
            .zip(truth)
            .map(|((_, p), t)| (first * *p).translation().distance(t.translation()))
            .fold(0.0, f64::max)
    }

    /// Each node is tied to the one before by the odometry between their scans, with
    /// the robust loss and noise that grows with the step; not when the odometry is
    /// not to be used.
    #[test]
    fn odometry_ties_each_node_to_the_one_before() {
        let truth = path(&lap_waypoints(1), 0.4);
        let options = LoopClosureOptions {
            submap_nodes: 20,
            min_travel_gap: 8.0,
            sample_every: 1,
            odometry: OdometryEdgeOptions {
                enabled: true,
                ..OdometryEdgeOptions::default()
            },
            ..LoopClosureOptions::default()
        };
        let odometry_edges = |slam: &GlobalSlam| -> Vec<(usize, usize, Edge)> {
            let nodes: Vec<&Node> = slam.nodes.iter().collect();
            slam.graph
                .edges()
                .iter()
                .filter_map(|e| {
                    let k = nodes
                        .windows(2)
                        .position(|w| e.robust && w[0].vertex == e.from && w[1].vertex == e.to)?;
                    Some((nodes[k].scan, nodes[k + 1].scan, *e))
                })
                .collect()
        };
        // Exact odometry (three scans per pose, the truth of each in `per_scan`).
        let (slam, per_scan) = run(&walls(), 20.0, &truth, options, Some(1.0));
        let edges = odometry_edges(&slam);
        // Nodes trimmed out of the graph take their edges with them.
        let nodes: Vec<&Node> = slam.nodes.iter().collect();
        let in_graph = nodes
            .windows(2)
            .filter(|w| w[0].anchor.is_none() && w[1].anchor.is_none())
            .count();
        assert!(in_graph > 50, "{in_graph}");
        assert_eq!(edges.len(), in_graph);
        for (a, b, e) in &edges {
            let step = per_scan[*a].between(per_scan[*b]);
            let d = step.between(e.measurement);
            assert!(
                d.translation().norm() < 1e-9 && d.theta.abs() < 1e-9,
                "{d:?}"
            );
            let sigma = options.odometry.sigma(step);
            for (k, s) in sigma.iter().enumerate() {
                assert!((e.sqrt_information[(k, k)] * s - 1.0).abs() < 1e-9);
            }
        }
        let off = LoopClosureOptions {
            odometry: OdometryEdgeOptions {
                enabled: false,
                ..options.odometry
            },
            ..options
        };
        let (without, _) = run(&walls(), 20.0, &truth, off, Some(1.0));
        assert!(odometry_edges(&without).is_empty());
        // The frontend told to ignore the odometry: so is the graph.
        let mut frontend = SlamOptions::default();
        frontend.motion.use_odometry = false;
        let mut ignoring = GlobalSlam::new(frontend, options).unwrap();
        for (k, p) in truth.iter().take(40).enumerate() {
            let mut scan = scan_in(&walls(), 20.0, *p, Stamp::from_micros(k as i64 * 300_000));
            scan.odometry = Some(*p);
            ignoring.process(&scan).unwrap();
        }
        assert!(ignoring.nodes.len() > 10);
        assert!(odometry_edges(&ignoring).is_empty());
    }

    /// Every `wide_every`-th node's window grows with the path since the last loop
    /// edge, up to `wide_window`, never below `linear_window`; the others' and, with
    /// `wide_every` 0, every node's is `linear_window`.
    #[test]
    fn the_window_widens_with_the_path_since_the_last_loop() {
        let o = LoopClosureOptions {
            linear_window: 4.0,
            wide_every: 5,
            wide_per_m: 0.05,
            wide_window: 10.0,
            ..LoopClosureOptions::default()
        };
        assert_eq!(o.node_window(10, 0.0), 4.0);
        assert_eq!(o.node_window(10, 40.0), 4.0);
        assert!((o.node_window(10, 120.0) - 6.0).abs() < 1e-12);
        assert_eq!(o.node_window(10, 1000.0), 10.0);
        assert_eq!(o.node_window(11, 1000.0), 4.0);
        let never = LoopClosureOptions { wide_every: 0, ..o };
        assert_eq!(never.node_window(10, 1000.0), 4.0);
    }

    /// The odometry's noise: the floor when standing still, growing with the distance
    /// travelled and the angle turned.
    #[test]
    fn odometry_noise_grows_with_the_step() {
        let o = OdometryEdgeOptions::default();
        assert_eq!(o.sigma(Pose2::IDENTITY), o.floor);
        let metre = o.sigma(Pose2::new(1.0, 0.0, 0.0));
        assert_eq!(metre, [o.per_metre, o.per_metre, o.heading_per_metre]);
        let turn = o.sigma(Pose2::new(0.0, 0.0, -1.0));
        assert_eq!(turn, [o.floor[0], o.floor[1], o.per_radian]);
        let both = o.sigma(Pose2::new(2.0, 0.0, 1.0));
        assert!(both[2] > metre[2] && both[2] > turn[2] && both[0] > metre[0]);
    }

    /// Two identical furnished rooms off one corridor: scans in the second room match
    /// the first room perfectly, 8 m away, and a search window wide enough to reach
    /// it is given on purpose. No such loop may be accepted.
    #[test]
    fn two_alike_rooms_do_not_make_a_loop() {
        let p = Point2::new;
        let mut world = vec![
            (p(0.0, 5.5), p(13.0, 5.5)),
            (p(0.0, 5.5), p(0.0, 0.0)),
            (p(13.0, 5.5), p(13.0, 0.0)),
        ];
        for dx in [0.0, 8.0] {
            let q = |x: f64, y: f64| p(x + dx, y);
            world.extend([
                (q(0.0, 0.0), q(5.0, 0.0)),
                (q(5.0, 0.0), q(5.0, 4.0)),
                (q(5.0, 4.0), q(3.0, 4.0)),
                (q(2.0, 4.0), q(0.0, 4.0)),
                (q(0.0, 4.0), q(0.0, 0.0)),
                (q(1.0, 1.0), q(1.6, 1.0)),
                (q(1.6, 1.0), q(1.6, 1.4)),
                (q(3.8, 2.6), q(4.3, 3.3)),
            ]);
        }
        world.push((p(5.0, 0.0), p(8.0, 0.0)));
        let truth = path(
            &[
                (1.0, 2.5),
                (4.0, 2.5),
                (4.0, 1.0),
                (2.5, 0.6),
                (2.5, 4.75),
                (10.5, 4.75),
                (10.5, 2.5),
                (12.0, 2.5),
                (12.0, 1.0),
                (10.5, 0.6),
                (9.0, 2.5),
            ],
            0.25,
        );
        let options = LoopClosureOptions {
            submap_nodes: 20,
            // 20 nodes 0.25 m apart.
            min_travel_gap: 5.0,
            sample_every: 1,
            linear_window: 10.0,
            ..LoopClosureOptions::default()
        };
        let (slam, per_scan) = run(&world, 20.0, &truth, options, None);
        let nodes = slam.node_stamps().count();
        assert!(nodes > 60, "{nodes} nodes");
        for (e, err) in loop_errors(&slam, &per_scan) {
            assert!(
                err.translation().norm() < 0.3,
                "a loop into the other room: {e:?}"
            );
        }
        let worst = worst_error(&slam, &per_scan);
        assert!(worst < 0.2, "worst error {worst}: {:?}", slam.stats());
    }

    /// A featureless corridor, 40 m, seen with an 8 m sensor, driven to the end and
    /// back with wheel odometry: a scan cannot tell where along it it is; loop closure
    /// must refuse such matches and leave the path no worse than the frontend's.
    #[test]
    fn a_featureless_corridor_is_refused_as_ambiguous() {
        let p = Point2::new;
        let world = vec![
            (p(0.0, 0.0), p(40.0, 0.0)),
            (p(0.0, 2.0), p(40.0, 2.0)),
            (p(0.0, 0.0), p(0.0, 2.0)),
            (p(40.0, 0.0), p(40.0, 2.0)),
        ];
        let truth = path(&[(1.0, 1.0), (39.0, 1.0), (1.0, 1.0)], 0.3);
        let options = LoopClosureOptions {
            submap_nodes: 20,
            // 20 nodes 0.3 m apart.
            min_travel_gap: 6.0,
            sample_every: 1,
            ..LoopClosureOptions::default()
        };
        // Without odometry no scan matcher can tell how far it went; with odometry
        // 2 % long the frontend follows it along the corridor.
        let (slam, per_scan) = run(&world, 8.0, &truth, options, Some(1.02));
        let (frontend, _) = run(
            &world,
            8.0,
            &truth,
            LoopClosureOptions {
                min_score: 1.1,
                ..options
            },
            Some(1.02),
        );
        let (with, without) = (
            worst_error(&slam, &per_scan),
            worst_error(&frontend, &per_scan),
        );
        assert!(
            with <= without + 0.05,
            "loop closure made it worse: {with} vs {without}"
        );
        // The frontend itself loses its place in this corridor (measured: tens of
        // metres off, matching the end wall against the one it saw), and loops then
        // agree with its own map, not with the truth; what the checks guarantee is
        // that corridor matches are refused as ambiguous and that closing loops does
        // not make the path worse than the frontend's.
        eprintln!("worst error with loop closure {with:.2} m, frontend {without:.2} m");
        assert!(slam.stats().ambiguous > 0, "{:?}", slam.stats());
    }

    /// Round most of a floor with a 6 m sensor, then carried (ten seconds with no
    /// scans) back to the start and turned round, a place only a finished submap
    /// holds: the errors of the scans from there on (m, against the truth), the
    /// run, and the kept submaps with max-grids built when mapping ended.
    fn carried_to_the_start(
        frontend: SlamOptions,
        options: LoopClosureOptions,
    ) -> (GlobalSlam, Vec<f64>, usize) {
        let before = path(
            &[(1.0, 1.5), (9.5, 1.5), (9.5, 5.0), (8.5, 6.0), (5.0, 6.0)],
            0.4,
        );
        let after = path(&[(1.5, 1.5), (6.0, 1.5)], 0.4);
        let mut slam = GlobalSlam::new(frontend, options).unwrap();
        let walls = crate::test_world::floor();
        let map_from_world = before[0].inverse();
        let mut t = 0;
        let mut errors = Vec::new();
        for (leg, poses) in [before, after].iter().enumerate() {
            if leg == 1 {
                t += 10_000_000;
            }
            for p in poses {
                for _ in 0..3 {
                    t += 100_000;
                    let scan = scan_in(&walls, 6.0, *p, Stamp::from_micros(t));
                    let out = slam.process(&scan).unwrap();
                    if leg == 1 {
                        let truth = (map_from_world * *p).translation();
                        errors.push(truth.distance(out.pose.translation()));
                    }
                }
            }
        }
        let built = built_max_grids(&slam);
        slam.finish().unwrap();
        (slam, errors, built)
    }

    /// Kept submaps with their max-grids built (before the end of the run drops them).
    fn built_max_grids(slam: &GlobalSlam) -> usize {
        slam.submaps
            .iter()
            .flatten()
            .filter_map(|r| r.frozen.as_ref())
            .filter(|f| f.grids.is_some())
            .count()
    }

    /// The frontend without its whole-map fallback, which holds the start too: its
    /// own map is then the active submaps, the last few metres.
    fn submaps_only() -> SlamOptions {
        let mut o = SlamOptions::default();
        o.submaps.whole_map_fallback_below = 0.0;
        o
    }

    fn relocalization_options() -> LoopClosureOptions {
        LoopClosureOptions {
            submap_nodes: 20,
            // 20 nodes 0.4 m apart.
            min_travel_gap: 8.0,
            sample_every: 1,
            ..LoopClosureOptions::default()
        }
    }

    /// The first scan after the jump matches poorly where the sensor was (measured:
    /// quality 0.53, 6 m off) and the frontend's own wide search finds nothing in
    /// the active submap; the search of the kept submaps places it where it is, and
    /// the loop edges of the scans after it agree.
    #[test]
    fn a_lost_sensor_is_found_again_in_a_finished_submap() {
        let (slam, errors, _) = carried_to_the_start(submaps_only(), relocalization_options());
        assert!(errors.iter().all(|e| *e < 0.05), "{errors:.2?}");
        let (front, back) = (slam.frontend().stats(), slam.stats());
        assert_eq!(front.relocalized, 1, "{front:?}");
        assert!(
            back.relocalization_searches > 0 && back.loops > 0,
            "{back:?}"
        );
        // Loops closed, but no list of them kept, unless asked for.
        assert!(slam.loop_edges().is_empty());
    }

    /// With the max-grids of all but one submap dropped, every search builds the ones
    /// it needs again (relocalisation for that search only): the same run, pose for
    /// pose, in less memory.
    #[test]
    fn dropped_max_grids_are_built_again_with_the_same_result() {
        let (all, errors_all, _) = carried_to_the_start(submaps_only(), relocalization_options());
        let one = LoopClosureOptions {
            max_search_grids: 1,
            ..relocalization_options()
        };
        let (few, errors_few, built) = carried_to_the_start(submaps_only(), one);
        assert_eq!(errors_all, errors_few);
        assert_eq!(all.trajectory(), few.trajectory());
        let (a, b) = (all.stats(), few.stats());
        assert_eq!((a.loops, a.searches), (b.loops, b.searches));
        assert!(
            b.relocalization_searches > 1 && b.grid_rebuilds > 0,
            "{b:?}"
        );
        assert!(b.submap_bytes < a.submap_bytes, "{b:?} {a:?}");
        assert_eq!(built, 1);
    }

    /// Without it the poor match is merged and the rest of the run is metres off.
    #[test]
    fn without_the_kept_submaps_a_carried_sensor_maps_on_from_a_wrong_place() {
        let options = LoopClosureOptions {
            relocalization_submaps: 0,
            ..relocalization_options()
        };
        let (slam, errors, _) = carried_to_the_start(submaps_only(), options);
        assert!(errors.iter().all(|e| *e > 1.0), "{errors:.2?}");
        assert_eq!(slam.frontend().stats().relocalized, 0);
    }

    /// With its whole-map fallback (the default) the frontend's own wide search finds
    /// it too, in the map of the whole run.
    #[test]
    fn the_whole_map_finds_a_carried_sensor_too() {
        let options = LoopClosureOptions {
            relocalization_submaps: 0,
            ..relocalization_options()
        };
        let (slam, errors, _) = carried_to_the_start(SlamOptions::default(), options);
        assert!(errors.iter().all(|e| *e < 0.05), "{errors:.2?}");
        assert_eq!(slam.frontend().stats().relocalized, 1);
    }

    /// With the optimiser on its own thread, results land while mapping goes on and
    /// the path ends as good as with in-line optimisation.
    #[test]
    fn background_optimisation_lands_while_mapping() {
        let (slam, per_scan) = two_laps(true);
        let stats = *slam.stats();
        assert!(stats.loops >= 10 && stats.optimizations >= 2, "{stats:?}");
        let worst = worst_error(&slam, &per_scan);
        assert!(worst < 0.1, "worst {worst}");
    }

    #[test]
    fn a_corridor_match_constrains_only_across_the_corridor() {
        // Hessian of a corridor along x: strong in y, nothing in x.
        let h = Matrix3::new(1e-3, 0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 50.0);
        let info = degeneracy_aware_information(&h, 0.0, [0.05, 0.05, 0.01]);
        assert!(info[(1, 1)] > 1e3 * info[(0, 0)], "{info}");
        assert!((info[(1, 1)] - 400.0).abs() < 1e-6);
        // Heading pi/2: the corridor direction is the pose's y axis.
        let info =
            degeneracy_aware_information(&h, std::f64::consts::FRAC_PI_2, [0.05, 0.05, 0.01]);
        assert!(info[(0, 0)] > 1e3 * info[(1, 1)], "{info}");
    }
}
