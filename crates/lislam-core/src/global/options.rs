//! The loop-closure options: one struct for the backend, its defaults set in one
//! place and documented with what each was measured against.

use crate::graph::OptimizerOptions;
use crate::loop_search::LoopSearchOptions;
use crate::pose::Pose2;
use serde::{Deserialize, Serialize};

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
    /// it is re-entering (the "less often, in a wide window"). The checks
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
    /// Least branch-and-bound score (mean dilated map value under the points) for a candidate.
    /// Default 0.35, with `min_quality` 0.95 behind it. Measured with the wider loop window,
    /// 0.35 against 0.4 over nine seeds of synthetic odometry (`lislam bench datasets --seeds 3
    /// --config C` with `[synthetic_odometry] seed` 1, 4 and 7): loop-closure ATE summed over
    /// the 11 logs with a reference 3.018 / 2.558 / 3.008 m (mean of each three) against 3.107
    /// / 2.669 / 3.040 m, Acapulco 0.191 / 0.205 / 0.191 against 0.222 / 0.233 / 0.247 m, the
    /// infinite corridor over seeds 7-9 1.218 against 1.175 m, no other log worse by more than
    /// 6 mm on average, loop precision 0.987 against 0.988 over 10 % more edges, the Intel
    /// relations alike (0.018-0.021 m, 0.51-0.53 deg over the nine seeds against 0.019-0.021 m,
    /// 0.51-0.54 deg), the README's 10-lap walk 0.397 against 0.393 m; Intel took 13.5-14.0 s
    /// against 12.2 s (`lislam map --synthetic-odometry`, back to back), Acapulco's first 300
    /// scans 0.7 % more instructions. At 0.35 `search_known_points` still pays on the logs (all
    /// points: 2.984 / 2.681 m over seeds 1-3 / 4-6, Acapulco 0.251 / 0.270 m), although in the
    /// toy of the unit test `small_submaps_are_searched_with_the_points_they_can_explain` the
    /// all-points search, with fewer edges, now holds the trajectory as well. At 0.3
    /// (2026-12-24, a finished submap's searches spread over 10 nodes, the same nine
    /// seeds): summed 2.643 / 2.419 / 3.343 m against 2.629 / 2.463 / 2.764 m, Acapulco
    /// level with the frontend at last (nine-seed mean 0.166 m, worst 0.210, against
    /// 0.184 / 0.266 m; the frontend 0.158 m) on 60 % more loop edges, but the infinite
    /// corridor's seed 8 2.927 against 1.174 m, the campus's seed 3 0.632 against 0.500
    /// m, the Intel relations 0.020-0.021 m on seeds 1-3 against 0.020: not taken.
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
    /// A submap's loop candidates need only this share of the median score its own
    /// nodes reach at their own poses in it (scored as a candidate is, over the points
    /// on cells it observed), where that is below `min_score` (0: always `min_score`).
    /// A right match scores what the submap holds of the scan: the own nodes' median is
    /// 0.39 on Acapulco's hall (0.34-0.45 for most of its submaps), where `min_score` refused
    /// most right matches, against 0.79 on Intel and Belgioioso (0.39 Edmonton, 0.50
    /// fhw, 0.53 the infinite corridor, 0.56-0.57 ACES and the campus). `lislam map`
    /// prints the mean of the kept submaps' medians (`LoopStats::own_score_mean`).
    ///
    /// Default 0.8 (2026-12-24). `lislam bench datasets --seeds 3`, seeds 4 and 7 by
    /// `[synthetic_odometry] seed`: loop-closure ATE summed over the 11 logs 2.615 /
    /// 2.423 / 2.765 m over seeds 1-3 / 4-6 / 7-9 against 2.629 / 2.463 / 2.764 m
    /// without; Acapulco's nine-seed mean 0.172 m (worst 0.212) against 0.184 m
    /// (0.266; the frontend alone 0.158 / 0.229 m) on 59-87 loop edges a run against
    /// 31-55, loop precision 0.99-1.00 as before, the revisits' median 0.036-0.040
    /// against 0.037-0.046 m; it acts on Acapulco, Edmonton, fhw, the campus and Orebro
    /// (each within 1.3 cm on every seed but Acapulco's and the campus's, 8.4 cm at
    /// most), the other six logs and the Intel relations the same to the millimetre.
    /// 0.7: 2.634 / 2.420 / 2.765 m, Acapulco 0.228 m on seed 1 on 106
    /// loop edges: no better.
    pub own_score_share: f32,
    /// Least frontend match quality (inlier fraction) after refinement for a loop
    /// edge. Default 0.95: on the Intel log nine in ten right loop matches scored 0.97
    /// or more, while wrong ones went down to 0.85; with `min_score` 0.4 the two-lap
    /// test of this module took an edge 2 m off, to the parallel side of its block, at
    /// 0.936, and 0.95 keeps it out. Loop-closure ATE summed over the bench's 11 logs
    /// with a reference (30-node submaps): 2.59 m at 0.93, 2.63 m at 0.95 (Acapulco
    /// 0.29 -> 0.32 m). A submap judged by its own nodes' score asks less (see
    /// `low_score_min_quality`).
    pub min_quality: f32,
    /// The least refined quality (as `min_quality`) of a loop candidate in a submap
    /// that judges candidates by its own nodes' score (see `own_score_share`), where
    /// that is below `min_quality`. What makes a hall's right matches score low, a
    /// submap holding little of the scan, lowers their inlier fraction too: on
    /// Acapulco (seed 1, each candidate judged against the corrected poses by a build
    /// that printed them, not kept) 178 of the 179 candidates that refined to
    /// 0.85-0.95 were right to 0.3 m and 3 deg, and `min_quality` refused them all.
    ///
    /// Default 0.9 (2026-12-24). `lislam bench datasets --seeds 3`, seeds 4 and 7 by
    /// `[synthetic_odometry] seed`: loop-closure ATE summed over the 11 logs 2.606 /
    /// 2.396 / 2.746 m over seeds 1-3 / 4-6 / 7-9 against 2.616 / 2.422 / 2.765 m at
    /// 0.95 (both summed from the reports' rounded figures); Acapulco's nine-seed mean
    /// 0.157 m (worst 0.182) against 0.172 m (0.212; the frontend alone 0.158 /
    /// 0.229 m) on 130-146 loop edges a run against 59-87, loop precision 0.998
    /// against 0.997; it acts where `own_score_share` does (Acapulco, Edmonton, fhw,
    /// the campus, Orebro; each other within 5 mm on the mean), the other six logs
    /// (ACES and Seattle with one submap each so judged) and the Intel relations the
    /// same to the millimetre. 0.85: 2.609 / 2.401 m over
    /// seeds 1-3 / 4-6. In every submap instead (`min_quality` itself), the infinite
    /// corridor, whose submaps are judged by `min_score`, takes wrong edges along its
    /// length: at 0.92 summed 2.555 / 2.518 / 3.439 m (its seed 8 3.18 m against
    /// 1.17 m), at 0.9 2.551 / 4.527 / 5.221 m (seeds 5 and 9 7.02 and 6.74 m).
    pub low_score_min_quality: f32,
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
    /// In a hall the check refuses right matches: all 76 Acapulco candidates it
    /// refused (seed 1) were right to 0.3 m and 3 deg (`lislam bench datasets`, its
    /// "Refused loop candidates" line; Intel 164 of 177; with the ambiguity asked
    /// after this check, as now, 82 of 82 and 187 of 221), with a median of 0.19 of
    /// their judged points hit from behind (a build that printed them). At 0.3 in the
    /// submaps judged by their own nodes' score (see `low_score_min_quality`; a build
    /// that had it, not kept): Acapulco 0.157 / 0.141 m over seeds 1-3 / 4-6 against
    /// 0.160 / 0.144 m, but the Freiburg campus 0.543 / 0.423 against 0.380 / 0.382 m
    /// (its seed 2 0.798 against 0.428 m); summed 2.765 / 2.418 against 2.606 / 2.396 m.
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
    /// Default 0.9. Asked last (see [`Refusal`](super::Refusal)), it refuses mostly
    /// right matches (seed 1: Intel 106 of 123 right, the infinite corridor 139 of
    /// 178, Acapulco 6 of 7), yet taking them does not pay: 0.95 sums the loop-closure
    /// ATE over the 11 logs, seeds 1-3, to 2.619 m and no check (1.0) to 2.606 m
    /// against 2.605 m (`lislam bench datasets --seeds 3`; the campus 0.363 and 0.416
    /// against 0.381 m, the corridor 1.031 and 0.954 against 1.011 m), the Intel
    /// relations alike (0.019-0.021 m, 0.50-0.53 deg) on 5-10 % more loop edges.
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
    /// An untied submap trimmed after a trimmed one (`trim_after_trimmed`) has no host, and its
    /// nodes stay in the graph; this many submaps later they leave it all the same, hanging
    /// from the kept submap that covers most of it, where they are then: the wait lets the
    /// submaps after it, to which frontend edges tie its nodes, close their loops and be
    /// optimised first. 0: never. Default 3, measured on the README's simulated walk (`lislam
    /// map`, ATE against the truth): 10 / 40 / 80 laps with 510 / 540 / 585 nodes in the graph
    /// against 720 / 1155 / 1590 with 0 (about 1 node a lap against 11), ATE 0.393 / 0.444 /
    /// 0.455 m against 0.409 / 0.46 / 0.47 m, 80 laps 40.4 MB peak against 42.5 MB; over
    /// simulator seeds 1-3 of the 10 laps (`lislam sim --seed`), ATE 0.393 / 0.448 / 0.538 m
    /// against 0.409 / 0.492 / 0.451 m (mean 0.460 against 0.451 m), with 1 0.438 / 0.575 /
    /// 0.488 m and 10 0.410 / 0.529 / 0.507 m. Hanging them at once (a build that had it, not
    /// kept) cost the corridor of `the_untied_submap_after_a_trimmed_pass_is_trimmed_too` 0.264
    /// against 0.239 m worst; after 3 submaps, 0.193 m (0.231 m with 0).
    pub hang_untied_after: usize,
    /// A submap kept when finished is checked for trimming again after each of the next this
    /// many optimisations, unless submaps were trimmed against it (their nodes may hang from
    /// it): at its finish the graph has not yet been optimised with the loop edges of its own
    /// nodes, and a submap drawn while the frontend slid (along a featureless corridor, say) is
    /// where the frontend put it, off the kept submaps it maps again. 0: only when finished.
    /// Default 3. Measured on the README's simulated walk with 60-node submaps, together with
    /// the coverage by every older kept submap (see `trim_coverage`): 40 laps kept 11 submaps,
    /// 38 MB, ATE 0.66 m, against 17, 43 MB, 0.64 m before both (with this 0, the wider
    /// coverage alone: 19, 46 MB, 0.64 m; the recheck alone, in a build that had it without the
    /// wider coverage: 14, 41 MB, 0.68 m); 10 laps 8 kept, 23 MB, ATE 0.58 m either way;
    /// `lislam bench datasets`, loop-closure ATE summed over the 11 logs with a reference,
    /// 4.111 -> 4.076 m.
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
    /// A newly finished submap's searches for older nodes are spread over this many
    /// of the nodes that follow, nearest first, each made from the node's estimate
    /// at that time, and the optimisation waits for them (at most this many nodes
    /// past its due time), so that the submap's loop edges go in together as when
    /// they are made at once (0: all as the submap finishes). At most one less than
    /// the nodes between two submaps' ends (half `submap_nodes`) is used, so that the
    /// queue empties before the next submap adds to it. Made at once they are the slowest
    /// scan of a run, and its cost grows with the older nodes near the submap (up to
    /// `max_searches_per_submap`): on the whole of Intel 144-203 ms and up to 257
    /// searches in one scan, against a mean of 7 ms and a 10 Hz sensor's 100 ms.
    /// Default 10: the slowest Intel scan 41-49 ms, at most 32 searches in one (`lislam
    /// map ../shared/data/intel/intel.gfs.log --synthetic-odometry`, which prints
    /// both; `--config` to change this), and the loop-closure ATE summed over the
    /// bench's 11 logs 2.629 / 2.463 / 2.764 m over seeds 1-3 / 4-6 / 7-9 against
    /// 2.643 / 2.468 / 2.810 m at once (`lislam bench datasets --seeds 3`, seeds 4 and
    /// 7 by `[synthetic_odometry] seed`), Acapulco's nine-seed mean 0.196 -> 0.184 m,
    /// every other log within 2 mm; Intel's relations over the nine seeds 0.0196 m /
    /// 0.521 deg against 0.0194 m / 0.523 deg (seed 1 0.0200 against 0.0185 m). At
    /// once (0) was the default until 2026-12-24. Builds that had them, not kept:
    /// spread over 15 without the optimisation waiting, Acapulco came to 0.172 m but
    /// the infinite corridor's seed 8 to 5.05 m (1.16 m at once): its optimisations
    /// ran on half a submap's loop edges; over 15 with the wait, 15 being the interval
    /// itself (now 14 is used), the same.
    pub spread_submap_searches: usize,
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
    /// A node is searched for loops (in the submaps near it, and by the submaps
    /// finished after it) only when the frontend moved it at least this far (m) or
    /// turned it at least this much (rad) from the last node so searched. The nodes
    /// follow the scans of a fast sensor (a 10 Hz log makes a node every 6 cm), the
    /// benchmark logs keep about a scan a metre, and a search a few centimetres from
    /// the last one in the same submap finds the same place: the searches, most of
    /// a 10 Hz run's cost, follow the path instead. `[0.0, 0.0]` searches every node.
    /// Default `[0.3, 0.07]` (three times the node filter's distance, twice its
    /// angle), measured against `[0.0, 0.0]` (`lislam map LOG --config C`, `lislam
    /// eval consistency`, `lislam bench datasets --seeds 3`): exp1 4,230 -> 2,160
    /// searches and 21.7 -> 16.0 G instructions (`valgrind --tool=callgrind`), 59-63x
    /// -> 82x real time, exp2 66-69x -> 88x, their revisits' median 0.0113 -> 0.0115
    /// m and 0.0123 -> 0.0128 m (the frontend alone 0.0146 and 0.0163 m); the
    /// README's 10-lap simulated walk 19,420 -> 11,682 searches, ATE 0.393 -> 0.422 m
    /// (four other values from [0.2, 0.07] to [0.3, 0.15] gave 0.399 to 0.489 m, and
    /// on the mines' logs an angle of 0.1 rad or more fewer loop edges and medians up
    /// to 0.0133 m);
    /// the benchmark logs, a scan a metre, search all but 0 to 3 of their nodes, and
    /// the loop-closure ATE summed over the 11 came to 2.614 / 2.390 / 2.740 m over
    /// seeds 1-3 / 4-6 / 7-9 against 2.606 / 2.396 / 2.746 m, Intel's relations the
    /// same to 0.3 mm and 0.006 deg.
    pub search_min_motion: [f64; 2],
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
    /// [`GlobalSlam::finish`](super::GlobalSlam::finish)). Each pass redraws the map from the
    /// optimised poses and matches every node in the graph against it again from its pose, by
    /// the frontend's refinement alone. A match of at least `min_quality`, within
    /// `consistency_distance` and `consistency_angle` of the pose, becomes an edge from the
    /// map's frame with the information of a loop edge (weak along a corridor); the graph is
    /// optimised with them and they are dropped. A submap of 30 scans is a narrow view to track
    /// against; the map of the whole run holds every scan, and the frontend's and submaps'
    /// edges keep a poor match from pulling a node out of line. 0 turns it off. Default 2
    /// since 2026-12-24 (3 before): measured again with every check of today's loop closure
    /// (`lislam bench datasets --seeds 3 [--config C]`, seeds 1, 4, 7, against 3), the
    /// loop-closure ATE summed over the 11 logs 2.615 / 2.391 / 2.740 m against 2.614 /
    /// 2.390 / 2.740 m, every log within 1 mm, RPE the same; the Intel relations over nine
    /// seeds 0.01960 m / 0.5222 deg against 0.01959 m / 0.5215 deg; the revisits' median
    /// of exp1 0.0116 against 0.0115 m, of exp2 0.0128 either way; exp1 13.39 -> 12.51 G
    /// instructions (`valgrind --tool=callgrind`): the third pass moved nodes by 1-3 mm on
    /// average and the result by nothing measurable. One pass, measured the same way on the
    /// ninth session of 2026-12-24 against two: 2.617 / 2.393 / 2.741 against 2.615 / 2.391 /
    /// 2.740 m, the Intel relations 0.01977 m / 0.5239 deg against 0.01960 m / 0.5222 deg,
    /// RPE the same on 94 of 99 runs, but the revisits' median worse on 63 of the 111
    /// loop-closure runs and better on 7 (0.12 mm on average; exp1 0.0116 -> 0.0118 m, exp2
    /// 0.0128 -> 0.0132 m, the demo bag 0.0014 -> 0.0019 m); exp1 10.60 -> 9.75 G
    /// instructions, 0.92 -> 0.85 s at the quickest of eight alternating runs: short of
    /// 100x real time at that hour either way, so not taken. As first measured (when the default
    /// became 3), `lislam bench datasets` (synthetic odometry): the Intel relations 0.0437 m
    /// / 1.005 deg without, 0.0429 / 0.986 with 1 pass, 0.0413 / 0.980 with 3, 0.0409 / 0.980
    /// with 5 (0.0408 with 10); loop-closure ATE summed over the 11 logs 2.628 -> 2.609 m
    /// (Acapulco 0.293 -> 0.281, Intel 0.089 -> 0.086), RPE against the corrected poses within
    /// 1 mm on every log (all with the beams traced through the map; drawn from the hits alone,
    /// as now, 3 passes give the Intel relations 0.0408 m and Acapulco 0.283 m, the sum again
    /// 2.609 m). It costs what drawing the map (from the hits alone) and matching every node
    /// do, once a pass: Acapulco 9.4 -> 10.8 s run back to back, exp1 1.95 -> 2.44 s, the 10 Hz
    /// demo.bag 5.3 -> 8.0 G instructions (callgrind; 8.9 G with the beams traced too);
    /// matching from the finest two levels only instead of all four took Acapulco's gain away
    /// (ATE 0.292 m). Setting each node at its match instead of through edges did better on the
    /// Intel relations (0.0394 m with 5 passes) but worse between consecutive scans elsewhere:
    /// RPE on Acapulco 0.058 -> 0.064 m, ACES 0.033 -> 0.038 m, where a node matched alone in a
    /// map with a doubled wall goes to one copy. The map a node is matched in holds its own scan
    /// and its neighbours', which keeps the match where the node is: matched instead, in the
    /// first two passes, against the map of the other half of the run (blocks of 150 nodes,
    /// alternating; the last pass as now; a build that had it, not kept, 2026-12-24, `bench
    /// datasets --seeds 3`), loop closure summed 2.324 / 2.962 / 2.643 -> 2.328 / 2.819 / 2.596 m
    /// over seeds 1 / 2 / 3 (Acapulco 0.226 / 0.165 / 0.181 -> 0.189 / 0.138 / 0.179 m, its
    /// revisit median 0.0436 -> 0.0388 m on seed 1), but RPE equal or 1-3 mm worse on every log
    /// and the Intel relations 0.0185 -> 0.0192 m (seed 1): what it gains is global shape, and
    /// the relations and RPE are local.
    pub final_passes: usize,
    /// The branch-and-bound search.
    pub search: LoopSearchOptions,
    /// The optimiser.
    pub optimizer: OptimizerOptions,
}

impl LoopClosureOptions {
    /// The nodes a finished submap's searches are spread over: at most one less than
    /// the nodes between two submaps' ends (see [`Self::spread_submap_searches`]).
    pub fn searches_spread(&self) -> usize {
        self.spread_submap_searches
            .min((self.submap_nodes / 2).saturating_sub(1))
    }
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
            own_score_share: 0.8,
            min_quality: 0.95,
            low_score_min_quality: 0.9,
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
            spread_submap_searches: 10,
            ambiguity_distance: 0.5,
            min_travel_gap: 5.0,
            optimize_every: 20,
            background: false,
            sample_every: 2,
            search_min_motion: [0.3, 0.07],
            frontend_sigma: [0.05, 0.05, 0.01],
            restart_edge_sigma_factor: 10.0,
            odometry: OdometryEdgeOptions::default(),
            submap_sigma: [0.05, 0.05, 0.01],
            loop_sigma: [0.02, 0.02, 0.005],
            relocalization_submaps: 6,
            search_known_points: true,
            max_search_grids: 16,
            final_passes: 2,
            search: LoopSearchOptions::default(),
            optimizer: OptimizerOptions::default(),
        }
    }
}

impl LoopClosureOptions {
    /// The half-width (m) of the window node `node` is searched in, `since_loop` m of
    /// path after the last loop edge (see [`Self::wide_every`]).
    pub(super) fn node_window(&self, node: usize, since_loop: f64) -> f64 {
        if self.wide_every > 0 && node.is_multiple_of(self.wide_every) {
            let wide = (self.wide_per_m * since_loop).min(self.wide_window);
            self.linear_window.max(wide)
        } else {
            self.linear_window
        }
    }
}

/// Options of the odometry edges: each node tied to the one before by the odometry between
/// their scans (as Cartographer's optimisation problem weighs odometry with
/// `odometry_translation_weight` and `odometry_rotation_weight`), with noise growing with the
/// distance and the turn between them, under the robust loss, so that a wheel slip or an
/// odometry reset costs linearly. Only where both scans carry odometry and the frontend uses it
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
    pub(super) fn sigma(&self, step: Pose2) -> [f64; 3] {
        let d = step.translation().norm();
        let [x, y, heading] = self.floor;
        [
            x.max(self.per_metre * d),
            y.max(self.per_metre * d),
            heading.max(self.per_radian * step.theta.abs() + self.heading_per_metre * d),
        ]
    }
}
