//! The per-scan pipeline: preprocess, predict, register, update.

use crate::grid::{CellIndex, GridError, GridOptions, ProbabilityGrid};
use crate::loop_search::{
    Ambiguity, BranchAndBound, LoopSearchOptions, PrecomputedGrids, SearchWindow,
};
use crate::matcher::{AcrossSurfaces, MatchPyramid, MatcherOptions, Prediction, ScanMatcher};
use crate::pose::{Point2, Pose2};
use crate::scan::{far_range, LaserScan, PreprocessOptions, Preprocessor};
use crate::stamp::Stamp;
use crate::update::{MapUpdater, UpdaterOptions};
use serde::{Deserialize, Serialize};

/// Options of the motion prediction that seeds the matcher.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionOptions {
    /// Predict from the log's odometry when scans carry it. Default true.
    pub use_odometry: bool,
    /// Without odometry, extrapolate the last motion (constant velocity), scaled by the
    /// ratio of the scan intervals (at most 2x), when scans are at most this far apart
    /// (s). Sparser scans (benchmark logs keep one per metre of travel, seconds apart)
    /// or unusable stamps predict no motion and leave it to the matcher's search:
    /// measured on the Radish logs, extrapolating over such gaps does worse. Default 1.
    pub max_gap: f64,
    /// When odometry predicts the pose, a search candidate must beat the refinement
    /// from that prediction by this much more quality per metre it jumps (see
    /// [`crate::matcher::Prediction::margin_per_m`]); a constant-velocity guess gets no
    /// such trust. Default 0.1, chosen over every log of `lislam bench datasets` at
    /// once (ATE summed over the 11 logs with a reference, frontend and loop closure,
    /// `lislam bench datasets --config C` with `[slam.motion] odometry_margin_per_m`:
    /// 71.1 m with 0, 37.0 m with 0.05, 16.5 m with 0.1, 37.5 m with 0.2; Intel
    /// relations 0.891 -> 0.096 m): in-place turns of the Intel log had been matched
    /// 0.4 m off where odometry was right. Measured again with synthetic odometry
    /// instead of the logs' own (their reference), with 30-node submaps and loop
    /// `min_score` 0.4: 7.68 / 2.63 m (frontend / loop closure) with 0.1, 8.05 /
    /// 3.85 m with 0.05. A turn counts as if at 1 m. Counting a radian as 3 m instead
    /// (a scan's points a few metres off move that far; a build that had it, not
    /// kept), since on Orebro (seed 2) scan 213 took the whole map's place 9 deg off
    /// the odometry at quality 0.69 over the submap's 0.60 (printed by a build that
    /// had it, not kept): over seeds 1-6 of
    /// `lislam bench datasets --seeds 3`, Orebro with loop closure 0.226 against
    /// 0.301 m and the frontend summed over the 11 logs 7.56 against 9.78 m, but loop
    /// closure summed 5.74 against 4.62 m (Edmonton 0.476 against 0.295, the campus
    /// 0.485 against 0.391, the infinite corridor 3.72 against 2.79 m). Measured again
    /// with loop `min_score` 0.35 and the wider loop window: Orebro seed 3 0.466 ->
    /// 0.100 m, but over seeds 4-6 loop closure summed 4.213 against 2.558 m (Orebro
    /// 0.221 both, Edmonton 0.518 against 0.267, the infinite corridor 2.390 against
    /// 0.881 m).
    pub odometry_margin_per_m: f32,
    /// Weight per point of the pull of the refinement from an odometry prediction
    /// towards it (see [`crate::matcher::Prediction::prior_weight`]): along a
    /// corridor, where the scan leaves the pose open, odometry holds it; a
    /// constant-velocity guess gets no pull (on Intel without odometry, 0.5 towards it
    /// took the relations from 0.351 to 0.687 m). Default 0.5: over the 11 logs with a
    /// reference, frontend and loop closure, ATE summed 16.6 m with 0, 9.1 m with 0.5,
    /// 11.5 m with 1, 12.4 m with 2 (`lislam bench datasets --config C` with
    /// `[slam.motion] odometry_prior_weight`; loop search then at `min_score` 0.55,
    /// `min_quality` 0.9), and RPE fell on nearly every log (Intel relations with loop
    /// closure 0.053 -> 0.050 m). Those runs fed the corrected logs' own odometry,
    /// which is their reference; measured again with synthetic odometry (the bench's
    /// default since; 30-node submaps, loop `min_score` 0.4), frontend / loop-closure
    /// ATE summed: 7.68 / 2.63 m with 0.5, 14.1 / 7.11 m with 0.
    pub odometry_prior_weight: f64,
    /// When odometry predicts the pose and the refinement from it fits (quality at
    /// least `odometry_fits_at`), a search candidate replaces that refinement only
    /// if its quality reaches this (see [`crate::matcher::Prediction::jump_floor`]);
    /// 0: no floor. A constant-velocity guess gets none. Where odometry's pose fits,
    /// a scan that fits no better than middling anywhere (new ground, people, glass,
    /// a turn on the spot) is better left there than moved to the least poor place
    /// the search finds: on Orebro (synthetic odometry, seed 2), scan 213's search
    /// found candidates at quality 0.63 in the submap and 0.72 in the whole map, 5
    /// and 9 deg off the odometry, and the run ended 10.8 deg turned there (ATE
    /// 0.637 m; 0.098 m with a floor of 0.85). Mapped without loop closure (seed 1),
    /// 10 of the 11 candidates on the Freiburg campus that a floor of 0.85 refuses
    /// and that jump more than 5 cm or 0.5 deg were farther from the corrected poses
    /// than the refinement they would have replaced (candidates and qualities
    /// printed by a build that had them, not kept).
    ///
    /// Default 0 (off). Measured with `lislam bench datasets --seeds 3` from seeds
    /// 1, 4 and 7 (`[synthetic_odometry] seed`), ATE summed over the 11 logs with a
    /// reference, mean over each three seeds, loop closure (with loop `min_score`
    /// 0.45, the default then) / frontend: without the floor 4.96 / 8.15, 4.70 /
    /// 13.24 and 5.05 / 10.87 m; with 0.85 (and
    /// `odometry_fits_at` 0.6) 2.91 / 7.91, 3.11 / 6.33 and 10.43 / 8.67 m. The
    /// frontend alone is better with it (mean of the nine seeds 10.75 -> 7.63 m,
    /// better on seven of them), loop closure is not (4.90 -> 5.48 m: on seeds 7-9
    /// the infinite corridor, the campus and Orebro came out at 7.33, 1.21 and 0.50
    /// m against 2.93, 0.46 and 0.28). Around 0.85 on seeds 1-3 loop closure swings
    /// on the logs that fail: 5.32 m at 0.8, 6.54 m at 0.9. Measured again with loop
    /// `min_score` 0.35 and the wider loop window, seeds 1-3 / 4-6: loop closure
    /// 4.085 / 2.385 m against 3.018 / 2.558 m, the frontend 7.668 / 6.793 against
    /// 7.779 / 11.782 m; Orebro with loop closure 0.089 / 0.218 against 0.383 / 0.221
    /// m (seeds 2 and 3 mended, seed 6 still 0.431 m), but the infinite corridor's
    /// seed 1 4.834 against 0.885 m. What the floor refused there (printed by a
    /// build that had it, not kept) were small jumps: on the corridor's seed 1 two,
    /// 6 mm / 0.4 deg at scan 156 and 6 cm / 0.9 deg at scan 619; on Orebro's seeds
    /// 2, 3 and 6 jumps of 1 mm to 0.14 m and 0.02 to 1.9 deg (scan 213 on seeds 2
    /// and 6, scans 8 and 36 on seed 3). Held only for jumps beyond 0.1 m or 2 deg, it
    /// refused nothing on the corridor (0.885 m) and left Orebro at 0.485 / 0.175 /
    /// 0.449 m on seeds 2 / 3 / 6. So its gains and losses on these logs come from
    /// small differences that grow, not from the large jumps it is meant for.
    /// Orebro's turned tail is mended instead by letting the pose graph undo the
    /// jump (see [`SubmapOptions::restart_after_jump`]).
    pub odometry_jump_floor: f32,
    /// See `odometry_jump_floor`. Default 0.6. With the floor held wherever the
    /// refinement was accepted (0.45), seeds 1-3 gave 3.13 / 7.20 m and seeds 4-6
    /// 5.66 / 6.43 m, fhw failing at 5.02 m in one (seed 5: in a turn on the spot,
    /// scans 55 to 63 fitted at 0.39 to 0.75 wherever they were put and two
    /// candidates at 0.75 were refused where the refinement fitted at 0.49 and
    /// 0.55, as printed by a build that had them, not kept); with 0.7, 3.02 / 7.67
    /// and 3.42 / 8.15 m.
    pub odometry_fits_at: f32,
    /// When odometry predicts the pose and too few of a scan's matched points fall on
    /// observed cells for a match (see
    /// [`crate::matcher::MatcherOptions::min_known_points`]), merge it at the
    /// prediction: the robot has driven onto ground the map has not seen, and a map
    /// that never takes such a scan can never match the next one either (on the
    /// Freiburg campus with synthetic odometry and loop closure, scans 921 to 1116
    /// were rejected one after another with 0 to 3 of 200 points on observed cells).
    /// A scan rejected for a poor fit among observed cells is still left out.
    pub map_new_ground_by_odometry: bool,
    /// ... and so is a scan whose match puts fewer than this share of its points on
    /// observed cells, however well those few fit. Default 0.25.
    pub new_ground_below: f64,
    /// Without odometry, a sensor whose scans come this close together (s, its mean
    /// scan period) has its constant-velocity guess trusted as odometry is for how the
    /// match treats the map near the last scan drawn (the gradient across surfaces of
    /// [`crate::matcher::MatcherOptions::across_surfaces_within`] and
    /// `across_all_surfaces_within`), and for that only: not for the margin, the pull
    /// or the floor. Over 25 ms a walker's or a hand's motion barely changes; over the
    /// paper's 100 ms it does (trusted at 10 Hz, the 22 s hand-held walk came out worse
    /// on all five simulator seeds, frontend 0.025 against 0.017 m). Default 0.05 (20
    /// Hz and faster). Without it a UTM-30LX at 40 Hz carried at 0.5 m/s along a
    /// corridor with a door every 8 m walked 27.7 m of 57 m; see
    /// [`SubmapOptions::draw_period`] for the figures with both.
    pub constant_velocity_trusted_below: f64,
}

impl Default for MotionOptions {
    fn default() -> Self {
        Self {
            use_odometry: true,
            max_gap: 1.0,
            odometry_margin_per_m: 0.1,
            odometry_prior_weight: 0.5,
            odometry_jump_floor: 0.0,
            odometry_fits_at: 0.6,
            map_new_ground_by_odometry: true,
            new_ground_below: 0.25,
            constant_velocity_trusted_below: 0.05,
        }
    }
}

/// Options of the frontend's submaps (the local maps that loop closure aligns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SubmapOptions {
    /// Nodes (scans that passed the motion filter) per submap; 0 keeps one map for the
    /// whole run, as the paper does. A new submap starts when the newest has half this
    /// many, so that the scan matcher always matches against a map of at least half a
    /// submap (Hess et al. 2016, Sect. IV). Default 0; global SLAM sets its own.
    pub nodes: usize,
    /// A scan is a new node when the sensor moved at least this far since the last node
    /// (m). Default 0.1. At 10 Hz a node is most scans, and the loop searches follow
    /// the nodes (the benchmark logs keep about a scan a metre). Cartographer's 0.2
    /// (its motion filter), measured on 2026-12-24 (`lislam map LOG
    /// --config C`, back to back; `lislam eval consistency`, `eval reference` on the
    /// walk): exp1 62-63x -> 81-82x real time, its revisits' median 0.0113 -> 0.0112
    /// m, exp2 67-70x -> 81-85x, 0.0123 -> 0.0158 m, and the README's 10-lap
    /// hand-held walk ATE 0.393 -> 0.994 m against the truth: not taken.
    pub min_distance: f64,
    /// ... or turned at least this much (rad). Default 0.035 (2 deg).
    pub min_angle: f64,
    /// With submaps, still track against one map of the whole run (the paper's) and
    /// keep the submaps for loop closure only. Default false: the submaps then see
    /// the frontend's own map again and loop closure has nothing to correct (measured:
    /// no change of ATE on any benchmark log), while tracking against submaps of 60
    /// nodes and closing loops took the Intel relations error from 0.88 to 0.17 m.
    /// Re-measured with synthetic odometry (`lislam bench datasets`), loop-closure ATE
    /// summed over the 11 logs with a reference (before the wider trimming of
    /// `LoopClosureOptions::recheck_optimizations`): 4.11 m either way, the whole map
    /// better on Acapulco, Edmonton, fhw, Orebro and Intel, the submap on
    /// Belgioioso and the infinite corridor. Tracked on the whole map only while
    /// odometry predicts (a build that had it, not kept), with the active submap as
    /// the second chance below
    /// `whole_map_fallback_below`, it was 3.19 m with odometry noise seed 1 but 5.18
    /// m with seed 2 (the corridor 2.69 m), against 4.11 and 4.08 m on the submap,
    /// and the featureless-corridor test of the global module went from 0.71 to
    /// 1.08 m: not taken. Measured again with this version's defaults (seeds 1-6 of
    /// `lislam bench datasets --seeds 3`, `--config` with this true): loop closure
    /// came out better than the frontend on Acapulco (0.151 against 0.225 m with
    /// the submaps) and level with it on Orebro (0.141 against 0.301 m), whose
    /// loop-closure failures are the submap tracker's, but ACES 0.376 against 0.133
    /// m, the campus 0.637 against 0.391 m, the infinite corridor 4.80 against 2.79
    /// m and the Intel relations 0.026 against 0.021 m; summed over the 11 logs
    /// 6.99 against 4.62 m. And again with loop `min_score` 0.35 and the wider loop
    /// window, seeds 1-3 / 4-6: loop closure summed 3.578 / 8.360 m against 3.018 /
    /// 2.558 m; Acapulco 0.148 / 0.164 against 0.191 / 0.205 m and Orebro 0.106 /
    /// 0.152 against 0.383 / 0.221 m, each level with the frontend alone, but ACES
    /// 0.325 / 0.421 against 0.128 / 0.134 m, the campus 0.651 / 0.556 against 0.502 /
    /// 0.396 m and the infinite corridor 1.389 / 6.260 against 1.017 / 0.881 m (seed 5
    /// 16.8 m).
    pub match_whole_map: bool,
    /// With submaps (and not `match_whole_map`), a scan whose submap match is rejected
    /// or below this quality is matched against the whole map as well, and the better
    /// result kept; 0 turns it off. Default 0.9: the whole map holds what the sensor
    /// saw more than a submap ago, so the frontend keeps closing the small loops the
    /// paper's single map closes by itself (on Orebro, where the submap alone turned
    /// 8 deg off near the end, after the last loop edge). Measured with `lislam bench
    /// datasets` (synthetic odometry), loop-closure ATE summed over the 11 logs with a
    /// reference: with 60-node submaps, 9.87 m without it (`min_score` 0.4, measured
    /// before `min_quality` went to 0.95 and the search caps came down), 4.00 m with
    /// it and the current defaults but `min_score` 0.4 (4.11 m at 0.45), 3.89 m with
    /// 1.01 (every scan, `min_score` 0.45) but at 45x real time on Acapulco; with
    /// 30-node submaps, otherwise alike, 2.85 -> 2.59 m (Orebro 0.50 -> 0.10 m).
    /// Measured again with the wider loop window (`lislam bench datasets --seeds 3`,
    /// seeds 1-3 and 4-6, `--config` with 0.95): summed 3.107 / 2.669 -> 3.055 /
    /// 3.090 m, Acapulco 0.222 / 0.233 -> 0.183 / 0.202 m and the campus 0.558 /
    /// 0.427 -> 0.384 / 0.329 m, but Orebro 0.378 / 0.228 -> 0.460 / 0.397 m and
    /// Edmonton 0.331 / 0.262 -> 0.393 / 0.425 m: not taken. The whole map's answer
    /// held to the 0.02 more a candidate within one map needs as well as the jump
    /// margin (a build that had it; Acapulco seed 1's scan 156 had jumped 0.45 m back
    /// along its hall at 0.931 against the submap's 0.884): with loop `min_score`
    /// 0.35, Acapulco 0.191 / 0.205 -> 0.154 / 0.169 m over seeds 1-3 / 4-6, loop
    /// closure summed 3.018 / 2.558 -> 3.407 / 3.113 m (the campus's seed 3 0.494 ->
    /// 1.576 m): not taken. The 0.02 asked only of an answer more than 0.2 m (or
    /// 0.3 m) from the submap's while odometry predicts (a build that had it, not
    /// kept, 2026-12-24, `bench datasets --seeds 3`): Acapulco seed 1 0.182 -> 0.157
    /// m, whose scan 156 had jumped 0.44 m at 0.931 against 0.884 (the submap itself
    /// scoring the jumped pose 0.931: only the odometry says no), but the infinite
    /// corridor's seed 1 0.907 -> 4.509 m, every other run the same; asked instead of
    /// an answer more than 0.2 m farther from the odometry's prediction than the
    /// submap's, the same two figures (`--only`, seed 1). Asked instead where the
    /// submap scores the whole map's answer within 0.01 of the whole map's own
    /// quality (the whole map then holds nothing there the submap lacks; a build that
    /// had it, not kept, 2026-12-24, nine seeds of `bench datasets --seeds 3`): loop
    /// closure summed 2.541 / 2.713 / 2.949 m over seeds 1-3 / 4-6 / 7-9 against
    /// 2.606 / 2.396 / 2.746 m; Orebro 0.118 m on average against 0.162 (the frontend
    /// alone 0.146; on seed 9, 0.352 -> 0.170 m, from four flipped decisions each under
    /// 1 cm and 0.2 deg: small differences that grow), fhw 0.183 against 0.187, Acapulco 0.158 against 0.157, but
    /// Edmonton 0.373 against 0.315, ACES 0.136 against 0.126, the campus 0.368
    /// against 0.350 and the infinite corridor 1.139 against 1.028 m; within 0.00
    /// instead of 0.01, seeds 1-3 summed 4.082 m (the corridor's seed 2 5.085 m).
    /// Asked only where both hold (more than 0.2 m from the submap's answer, and the
    /// submap scoring it within 0.01): seeds 1-3 / 4-6 summed 5.854 / 2.480 m, only
    /// Acapulco's seed 1 (0.157 m) and the infinite corridor moving (seeds 1 / 4 / 5
    /// 4.509 / 0.937 / 0.854 against 0.907 / 0.740 / 0.799 m): the corridor's needed
    /// jumps are of the same kind.
    pub whole_map_fallback_below: f32,
    /// The whole map's answer replaces an accepted submap match only if the submap
    /// scores the whole map's place no more than this below its own match; 1 turns
    /// the check off. The whole map is drawn at the frontend's poses, never corrected
    /// by loop closure, so where the sensor comes back it holds the walls twice, a
    /// drift apart, and a scan can fit the older copy best: on Intel (synthetic
    /// odometry seed 8), scan 564, matched at the odometry in the submap at quality
    /// 0.86, took the whole map's place 0.62 m off at 0.97, and the run kept the
    /// jump (the relations 0.033 m against 0.022 m on the other seeds). The submap
    /// holds the last few metres only, drawn consistently, and says whether the
    /// place fits what the sensor just saw. Default 0.05. Redrawn instead from the
    /// optimised node poses after each optimisation, in the frontend's frame as the
    /// newest node has it (a build that had it, not kept; `lislam bench datasets
    /// --seeds 3`, seeds 1-3 and 4-6), loop closure summed 3.630 / 3.399 m against
    /// 3.107 / 2.669 m: Orebro better over seeds 1-3 (0.378 -> 0.225 m), Edmonton
    /// (0.331 / 0.262 -> 0.506 / 0.414 m) and the infinite corridor worse, and the
    /// redraws took Intel's wall time from 13 to 33 s. Judged the other way too, the
    /// whole map's answer taken only if it beats, in the whole map, the refinement
    /// there from the submap's answer by the odometry margin (both qualities then
    /// from one map; a build that had it, not kept, 2026-12-24, `bench datasets
    /// --seeds 3`): loop closure summed 3.378 / 3.375 / 2.774 m over seeds 1 / 2 / 3
    /// against 2.324 / 2.962 / 2.643 m (Acapulco seed 1 0.226 -> 0.228 m, the
    /// campus's seed 1 0.220 -> 1.308 m, Orebro's seeds 2-3 0.177 / 0.119 -> 0.494
    /// / 0.467 m).
    pub whole_map_fallback_max_drop: f32,
    /// A sensor whose scans come faster than this (s) draws only every k-th matched
    /// scan into its maps, k its mean scan period rounded into this (at most 10): a
    /// 40 Hz UTM-30LX every 4th, a 20 Hz unit every 2nd, the paper's 10 Hz URG-04LX
    /// and anything slower every one (a count, not a clock: 10 Hz stamps that jitter
    /// by 40 ms, as the BreezySLAM logs' do, still draw every scan); 0 draws every
    /// scan. Every scan is still matched and placed, and the window of the gradient
    /// across surfaces near the last scan drawn
    /// ([`crate::matcher::MatcherOptions::across_all_surfaces_within`]) grows k-fold.
    /// The lateral-inhibition update's gains are per scan drawn, set at the paper's
    /// 10 Hz, and a map drawn a centimetre apart holds the scan being matched to the
    /// blobs of the one drawn just behind it.
    ///
    /// Default 0.1. Every log of `lislam bench datasets` and the BreezySLAM and CCNY
    /// logs give the same trajectories as with 0. Measured with the simulator's
    /// UTM-30LX at 40 Hz (`lislam sim --sensor utm30lx`, `lislam eval reference`),
    /// frontend / loop closure, against 0 with `constant_velocity_trusted_below` 0:
    /// - Without odometry, a corridor with a door every 8 m walked at 0.5 m/s: 57.0 m
    ///   of 57 m both ways (ATE 10.7 / 7.7 mm) against 27.7 m (ATE 9.6 m); with 0.1
    ///   alone (`constant_velocity_trusted_below` 0) 56.8 / 56.7 m (12.5 / 32.8 mm),
    ///   with the trust alone (this 0) 56.8 m both ways (34.4 / 40.6 mm), each set by
    ///   `--config`. With doors 6-14 m apart neither holds: 127.8 m of 97 m and loop
    ///   closure lost (ATE 14.6 / 21.9 m) against 36.0 / 34.1 m (19.0 / 20.0 m).
    /// - With odometry (`--odometry-drift 0.01`): doors 6-14 m apart, 97.1 / 97.0 m
    ///   of 97 m (ATE 0.045 / 0.021 m) against 95.5 / 95.6 m (0.41 / 0.39 m); no
    ///   door, 57.1 / 56.8 m of 57 m (0.033 / 0.078 m) against 55.7 / 55.8 m (0.48 /
    ///   0.51 m); a door every 8 m, 5.1 / 5.5 mm against 5.9 / 6.9 mm.
    /// - The paper's experiments at 40 Hz (mean ATE over seeds): the trees without
    ///   odometry (1-5) 3.0 / 2.2 mm against 3.5 / 2.1 mm; the hand-held walk (1-3)
    ///   7.4 / 6.0 mm against 8.0 / 5.8 mm without odometry, 6.9 / 6.3 mm against 7.4
    ///   / 5.6 mm with it; the fixed sensor in the room 0.54 mm against 0.53 mm.
    pub draw_period: f64,
    /// With odometry, when the whole map's second chance places a scan more than
    /// `[m, rad]` from where the submap matched it, the active submaps are finished
    /// there and a new one starts at the scan: the frontend's choice between the two
    /// then lies in the one frontend edge into that scan's node, which the pose graph
    /// holds loosely (see `LoopClosureOptions::restart_edge_sigma_factor`) against
    /// the odometry edge beside it, instead of in every later node's edge to a submap
    /// that holds both sides of the jump. `[0, 0]` turns it off. Default 0.1 m, 2 deg.
    /// On Orebro the submap put scan 213 5.4 deg off the odometry and the whole map
    /// 7.5 deg off (seed 3), turning the tail 7-9 deg on five of nine seeds, with no
    /// loop edge to bring it back. Measured with `lislam bench datasets --seeds 3`
    /// (synthetic odometry, seeds 1-3 / 4-6 / 7-9, the last two with
    /// `[synthetic_odometry] seed` in `--config`), loop-closure ATE summed over the 11
    /// logs: 2.654 / 2.468 / 2.832 m against 3.018 / 2.558 / 3.008 m without it;
    /// only Orebro (mean over the nine seeds 0.341 -> 0.161 m, worst 0.601 -> 0.354)
    /// and the Freiburg campus (0.398 -> 0.369 m) moved (every other log's mean and
    /// worst over the nine seeds the same to the millimetre). With a bridge over a
    /// restarted node held as loosely (the version after), 2.643 / 2.468 / 2.810 m,
    /// the campus 0.358 m.
    pub restart_after_jump: [f64; 2],
    /// A jump restarts the submaps only if the prediction (odometry from the last
    /// pose) lies within `[m, rad]` of the whole map's answer: the loose edge rests on
    /// the odometry edge beside it. Default 1 m, 20 deg. On fhw (seed 5) a scan taken
    /// while turning on the spot, 41 deg from its prediction in both maps, split the
    /// run there otherwise (ATE 4.9 against 0.18 m, measured with the odometry edges
    /// on everywhere and no `restart_below`).
    pub restart_within_prediction: [f64; 2],
    /// A jump restarts the submaps only from a submap match below this quality: a
    /// scan the submap placed well is no doubt the graph needs to keep open. Default
    /// 0.7 (Orebro's scan 213: 0.60-0.67 over nine seeds). Without it, jumps from
    /// matches at 0.84-0.90 restarted the submaps on Intel, Acapulco and the infinite
    /// corridor too: loop closure summed over seeds 1-3 / 4-6 2.791 / 2.618 m, and the
    /// Intel relations on seed 1 0.0189 m / 0.522 deg against 0.0185 m / 0.508 deg.
    pub restart_below: f32,
}

impl Default for SubmapOptions {
    fn default() -> Self {
        Self {
            nodes: 0,
            min_distance: 0.1,
            min_angle: 0.035,
            match_whole_map: false,
            whole_map_fallback_below: 0.9,
            whole_map_fallback_max_drop: 0.05,
            draw_period: 0.1,
            restart_after_jump: [0.1, 2f64.to_radians()],
            restart_within_prediction: [1.0, 20f64.to_radians()],
            restart_below: 0.7,
        }
    }
}

/// Options of relocalisation: finding the sensor again in the map when the matcher
/// has lost it (scans rejected one after another, or without odometry matched
/// poorly: the sensor was carried on while blocked or unplugged, or a jolt moved it
/// beyond the search window).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RelocalizationOptions {
    /// After this many rejected scans in a row, search the map wide; 0 never does.
    /// Default 3: one or two rejections are a passing occlusion the ordinary search
    /// rides out.
    pub after_rejected: usize,
    /// While still lost, search again every this many rejected scans (a wide search
    /// costs up to a second on a building's map). Default 5.
    pub every: usize,
    /// Without odometry, a scan the matcher accepted with a quality below this,
    /// after its search, is searched wide too, and placed where that finds it if it
    /// fits better there: a sensor carried a few metres while blocked is otherwise
    /// matched, poorly, to the nearest look-alike and then maps on from there. 0:
    /// only rejected scans. Default 0.8: against 0.7, on the 11 logs with corrected
    /// poses without odometry (`lislam map LOG --no-odometry`, `lislam eval
    /// reference`), Belgioioso's ATE 16.6 -> 0.18 m (RPE 0.050 -> 0.029 m), Orebro's
    /// RPE 0.51 -> 0.40 m (ATE 9.3 -> 10.4 m), the Intel relations 0.0534 m / 1.22
    /// deg -> 0.0512 m / 1.11 deg (RPE 0.69 -> 0.90 deg), the rest unchanged; at 0.85
    /// no log better, the infinite corridor and Intel worse.
    pub check_below: f32,
    /// Half-width of the window in x and y around the last pose (m); the heading is
    /// searched all round. Default 10.
    pub linear_window: f64,
    /// Least branch-and-bound score (mean dilated map value under the points).
    /// Default 0.5.
    pub min_score: f32,
    /// Least match quality after refinement. Default 0.9: above the matcher's own
    /// floor, since a wide window holds more look-alike places.
    pub min_quality: f32,
    /// Refused when a place at least 1 m away scores this share of the best: the
    /// scan cannot tell them apart. Default 0.9.
    pub max_ambiguity: f32,
    /// The search runs on the map max-pooled to cells `2^level` times larger
    /// (cheaper on a large map). Default 0: one search on the Intel map (20 m
    /// window) cost 13 G instructions at level 0 with 200 points, 5.0 G at level 1,
    /// 2.4 G at level 0 with 100 points (`valgrind --tool=callgrind lislam map
    /// intel.gfs.log`, less the same run without it), and at level 1 the scan that
    /// puts the Intel run without odometry back on track was not found.
    pub level: u32,
    /// The search itself. Default as loop closure's but 100 points (see `level`).
    pub search: LoopSearchOptions,
}

impl Default for RelocalizationOptions {
    fn default() -> Self {
        Self {
            after_rejected: 3,
            every: 5,
            check_below: 0.8,
            linear_window: 10.0,
            min_score: 0.5,
            min_quality: 0.9,
            max_ambiguity: 0.9,
            level: 0,
            search: LoopSearchOptions {
                max_points: 100,
                ..LoopSearchOptions::default()
            },
        }
    }
}

/// All options of the pipeline, one struct per component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SlamOptions {
    /// The map grid.
    pub grid: GridOptions,
    /// Turning scans into points.
    pub preprocess: PreprocessOptions,
    /// Motion prediction.
    pub motion: MotionOptions,
    /// Scan-to-map matching.
    pub matcher: MatcherOptions,
    /// The map update.
    pub updater: UpdaterOptions,
    /// Local submaps (for global SLAM) or one map.
    pub submaps: SubmapOptions,
    /// Finding the sensor again when it is lost.
    pub relocalization: RelocalizationOptions,
}

/// Errors building the pipeline.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SlamError {
    /// The grid options are invalid.
    #[error(transparent)]
    Grid(#[from] GridError),
}

/// What happened to one scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScanStatus {
    /// The first scan: it starts the map.
    First,
    /// Matched and merged into the map.
    Inserted,
    /// The matcher could not match it: not merged; the pose is the prediction.
    Rejected,
    /// Too few valid readings to do anything with; the pose is the prediction.
    Empty,
}

/// The result of processing one scan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanOutcome {
    /// The scan's stamp.
    pub stamp: Stamp,
    /// Estimated `world_from_robot`.
    pub pose: Pose2,
    /// Match quality (see [`crate::matcher::MatchResult::quality`]); 1 for the first scan.
    pub quality: f32,
    /// Whether the matcher fell back to its correlative search.
    pub searched: bool,
    /// What was done with the scan.
    pub status: ScanStatus,
    /// Points used after preprocessing.
    pub points: usize,
    /// Of those, the points that landed on observed cells at the matched pose: a
    /// quality computed from a handful of them means little, and such a scan is
    /// rejected (see [`crate::matcher::MatcherOptions::min_known_points`]).
    pub known_points: usize,
    /// Whether the scan passed the motion filter (see [`SubmapOptions`]): a node of the
    /// pose graph. The first inserted scan is always one.
    pub node: bool,
    /// Whether the scan was placed by relocalisation's wide search (see
    /// [`RelocalizationOptions`]): the matcher had lost the sensor or matched it
    /// poorly.
    pub relocalized: bool,
    /// Whether the scan was merged at the odometry prediction, unmatched: too few of
    /// its points fell on observed cells (see
    /// [`MotionOptions::map_new_ground_by_odometry`]).
    pub by_odometry: bool,
    /// Whether the scan was drawn into the map: every first and inserted scan but a
    /// fast sensor's between the ones drawn (see [`SubmapOptions::draw_period`]).
    pub drawn: bool,
    /// Whether a jump to the whole map's answer finished the active submaps at this
    /// scan, which starts new ones (see [`SubmapOptions::restart_after_jump`]): its
    /// node's frontend edge is a choice the frontend could not be sure of.
    pub restarted: bool,
}

/// Where a wide search placed a scan: `world_from_robot` in the frontend's frame, the
/// match quality and the points on observed cells.
pub type Placement = (Pose2, f32, usize);

/// Running totals of a mapping run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SlamStats {
    /// Scans processed.
    pub scans: usize,
    /// Scans merged into the map (the first included).
    pub inserted: usize,
    /// Scans matched and placed but not drawn, a fast sensor's between the ones
    /// drawn (see [`SubmapOptions::draw_period`]); not counted in `inserted`.
    pub not_drawn: usize,
    /// Scans the matcher rejected.
    pub rejected: usize,
    /// Scans with too few valid readings.
    pub empty: usize,
    /// Scans for which the correlative search ran.
    pub searched: usize,
    /// Scans whose submap match was replaced by a better one on the whole map.
    pub fallbacks: usize,
    /// Whole-map answers that would have replaced an accepted submap match but fit
    /// the submap too poorly (see [`SubmapOptions::whole_map_fallback_max_drop`]).
    pub fallbacks_refused: usize,
    /// Wide searches run (see [`RelocalizationOptions`]).
    pub relocalization_searches: usize,
    /// Scans placed by a wide search (the sensor found again).
    pub relocalized: usize,
    /// Scans merged at the odometry prediction, unmatched, onto ground the map had not
    /// observed (see [`MotionOptions::map_new_ground_by_odometry`]); counted in
    /// `inserted` too.
    pub by_odometry: usize,
    /// Jumps to the whole map's answer that restarted the submaps (see
    /// [`SubmapOptions::restart_after_jump`]); counted in `fallbacks` too.
    pub restarts: usize,
}

/// A local map the frontend matches against and inserts into.
#[derive(Debug, Clone)]
pub struct Submap {
    /// Sequence number, from 0.
    pub id: usize,
    /// `local_from_submap`: the frontend pose of the first node inserted; `None` until
    /// then.
    pub origin: Option<Pose2>,
    /// The map, in the frontend's (local) frame.
    pub grid: ProbabilityGrid,
    /// Its coarse levels for matching.
    pub pyramid: MatchPyramid,
    /// Nodes inserted.
    pub nodes: usize,
    /// Scans inserted.
    pub scans: usize,
}

impl Submap {
    fn new(id: usize, options: &SlamOptions) -> Result<Self, SlamError> {
        let grid = ProbabilityGrid::new(&options.grid)?;
        let pyramid = MatchPyramid::new(grid.limits(), options.matcher.levels);
        Ok(Self {
            id,
            origin: None,
            grid,
            pyramid,
            nodes: 0,
            scans: 0,
        })
    }
}

#[derive(Debug, Clone, Copy)]
struct Motion {
    pose: Pose2,
    stamp: Stamp,
    odometry: Option<Pose2>,
}

/// The SLAM pipeline of Fujiki & Toda: each scan is matched against the map built so far
/// and then merged into it with the configured updater.
#[derive(Debug, Clone)]
pub struct Slam {
    options: SlamOptions,
    /// Active maps, oldest (the matching target) first: one, or with submaps two.
    active: Vec<Submap>,
    /// Submaps finished and not yet taken.
    finished: Vec<Submap>,
    /// With submaps and `match_whole_map`: the map of the whole run, tracked against.
    whole: Option<Submap>,
    next_id: usize,
    /// Pose of the last node.
    last_node: Option<Pose2>,
    /// Pose of the last scan drawn into the map.
    last_drawn: Option<Pose2>,
    /// Scans matched and placed since the last one drawn.
    since_drawn: usize,
    /// The mean interval between scans (s; a running average) and the intervals it
    /// has seen, for `SubmapOptions::draw_period` and
    /// `MotionOptions::constant_velocity_trusted_below`.
    period: Option<(f64, usize)>,
    /// The submaps the last inserted scan went into (id, origin).
    inserted_into: [Option<(usize, Pose2)>; 2],
    preprocessor: Preprocessor,
    matcher: ScanMatcher,
    updater: MapUpdater,
    last: Option<Motion>,
    /// Motion over the last interval and its length (s), for constant velocity.
    velocity: Option<(Pose2, f64)>,
    hits: Vec<Point2>,
    changed: Vec<CellIndex>,
    stats: SlamStats,
    /// Scans rejected in a row since the last one merged.
    lost: usize,
    /// The relocalisation search, built the first time the sensor is lost.
    relocalizer: Option<BranchAndBound>,
}

/// Fewer points than this and a scan is not used.
const MIN_POINTS: usize = 10;

impl Slam {
    /// A pipeline with an empty map.
    pub fn new(options: SlamOptions) -> Result<Self, SlamError> {
        let first = Submap::new(0, &options)?;
        let updater = MapUpdater::new(&options.updater);
        Ok(Self {
            options,
            whole: if options.submaps.nodes > 0
                && (options.submaps.match_whole_map
                    || options.submaps.whole_map_fallback_below > 0.0)
            {
                Some(Submap::new(usize::MAX, &options)?)
            } else {
                None
            },
            active: vec![first],
            finished: Vec::new(),
            next_id: 1,
            last_node: None,
            last_drawn: None,
            since_drawn: 0,
            period: None,
            inserted_into: [None; 2],
            preprocessor: Preprocessor::new(options.preprocess),
            matcher: ScanMatcher::new(options.matcher, updater.evidence_threshold()),
            updater,
            last: None,
            velocity: None,
            hits: Vec::new(),
            changed: Vec::new(),
            stats: SlamStats::default(),
            lost: 0,
            relocalizer: None,
        })
    }

    /// The options in use.
    pub fn options(&self) -> &SlamOptions {
        &self.options
    }

    /// The map built so far (with submaps: the one the next scan is matched against).
    pub fn map(&self) -> &ProbabilityGrid {
        &self.target().grid
    }

    fn target(&self) -> &Submap {
        // `active` is never empty: a finished submap is only removed once its
        // successor exists.
        self.whole.as_ref().unwrap_or(&self.active[0])
    }

    /// The active submaps, oldest first.
    pub fn active_submaps(&self) -> &[Submap] {
        &self.active
    }

    /// Takes the submaps finished since the last call, oldest first.
    pub fn take_finished(&mut self) -> Vec<Submap> {
        std::mem::take(&mut self.finished)
    }

    /// The submaps (id, `local_from_submap`) the last inserted scan went into.
    pub fn inserted_into(&self) -> impl Iterator<Item = (usize, Pose2)> + '_ {
        self.inserted_into.iter().flatten().copied()
    }

    /// The cells of [`Slam::map`] the last inserted scan changed, for a viewer (with
    /// submaps, the whole run's map's; before 2026-12-24 the newest submap's, which
    /// missed a cell that submap already held as free while the whole map faded it).
    pub fn last_changed(&self) -> &[CellIndex] {
        &self.changed
    }

    /// The points (robot frame) of the last scan processed.
    pub fn last_points(&self) -> &[Point2] {
        self.preprocessor.points()
    }

    /// The matching Hessian of `points` in a submap at `pose` (see
    /// [`ScanMatcher::hessian_at`]).
    pub fn hessian_in(
        &self,
        submap: &Submap,
        points: &[Point2],
        pose: Pose2,
    ) -> nalgebra::Matrix3<f64> {
        self.hessian_on(&submap.grid, points, pose)
    }

    /// As [`Self::hessian_in`], on any map.
    pub fn hessian_on(
        &self,
        grid: &ProbabilityGrid,
        points: &[Point2],
        pose: Pose2,
    ) -> nalgebra::Matrix3<f64> {
        self.matcher.hessian_at(grid, points, pose)
    }

    /// Match `points` (robot frame) against a submap from `guess` (`submap grid from
    /// robot`) by the frontend's refinement only, no search: a loop candidate's
    /// refinement (see [`ScanMatcher::refine_candidate`]).
    pub fn refine_in(
        &mut self,
        submap: &Submap,
        points: &[Point2],
        guess: Pose2,
    ) -> (Pose2, f32, usize) {
        self.matcher
            .refine_candidate(&submap.grid, &submap.pyramid, points, guess)
    }

    /// As [`Self::refine_in`], against any map with its pyramid (`guess` is
    /// `grid_from_robot`).
    pub fn refine_on(
        &mut self,
        grid: &ProbabilityGrid,
        pyramid: &MatchPyramid,
        points: &[Point2],
        guess: Pose2,
    ) -> (Pose2, f32, usize) {
        self.matcher.refine_only(grid, pyramid, points, guess)
    }

    /// Running totals.
    pub fn stats(&self) -> &SlamStats {
        &self.stats
    }

    /// Match quality of `scan` at a pose hypothesis `world_from_robot` against the
    /// current map, without changing anything (diagnostics).
    pub fn quality_at(&mut self, scan: &LaserScan, pose: Pose2) -> f32 {
        let points = self.preprocessor.process(scan);
        let t = self.whole.as_ref().unwrap_or(&self.active[0]);
        self.matcher.quality_at(&t.grid, &t.pyramid, points, pose)
    }

    /// The pose prediction for the next scan (diagnostics).
    pub fn predicted(&self, scan: &LaserScan) -> Pose2 {
        let odometry = scan.odometry.filter(|_| self.options.motion.use_odometry);
        self.predict(scan.stamp, odometry)
    }

    /// Processes one scan: preprocess, predict, register, update.
    pub fn process(&mut self, scan: &LaserScan) -> ScanOutcome {
        self.process_with(scan, |_, _, _| None)
    }

    /// As [`Self::process`], with a search beyond the frontend's own map for when it
    /// has lost the sensor: when the wide search of [`RelocalizationOptions`] runs
    /// and odometry did not predict the scan, `elsewhere(matcher, points, guess)` is
    /// asked too (points in the robot frame,
    /// `guess` the prediction, both in the frontend's frame) and may answer a pose in
    /// the frontend's frame with its quality and known points. The best of the two
    /// places the scan, if better than the match. Global SLAM searches its finished
    /// submaps this way: the active submap holds only the last few metres.
    pub fn process_with<F>(&mut self, scan: &LaserScan, mut elsewhere: F) -> ScanOutcome
    where
        F: FnMut(&mut ScanMatcher, &[Point2], Pose2) -> Option<Placement>,
    {
        self.stats.scans += 1;
        let dt = self.last.map(|l| scan.stamp.seconds_since(l.stamp));
        if let Some(dt) = dt.filter(|dt| *dt > 0.0 && *dt <= self.options.motion.max_gap) {
            // The mean of the first ten intervals, then a running mean over about ten:
            // one early or late stamp moves it little.
            let (p, n) = self.period.unwrap_or((0.0, 0));
            let w = 1.0 / (n + 1).min(10) as f64;
            self.period = Some((p + w * (dt - p), n + 1));
        }
        let draw_every = self.draw_every();
        let period = self.scan_period();
        let odometry = scan.odometry.filter(|_| self.options.motion.use_odometry);
        let guess = self.predict(scan.stamp, odometry);
        let due_to_relocalize = self.due_to_relocalize();
        let points = self.preprocessor.process(scan);
        let n = points.len();
        let mut outcome = ScanOutcome {
            stamp: scan.stamp,
            pose: guess,
            quality: 0.0,
            searched: false,
            status: ScanStatus::Empty,
            points: n,
            known_points: 0,
            node: false,
            relocalized: false,
            by_odometry: false,
            drawn: false,
            restarted: false,
        };
        // Set when the whole map's answer jumps from the submap's (see
        // `SubmapOptions::restart_after_jump`).
        let mut restart = false;
        if n < MIN_POINTS {
            self.stats.empty += 1;
        } else if self.last.is_none() {
            outcome.status = ScanStatus::First;
            outcome.quality = 1.0;
        } else {
            let interval = self.last.map(|l| scan.stamp.seconds_since(l.stamp));
            let odometry_predicts =
                odometry.is_some() && self.last.is_some_and(|l| l.odometry.is_some());
            let mo = self.options.motion;
            // Only odometry earns the margin, the pull and the floor: a
            // constant-velocity guess is a starting point.
            let mut prediction = if odometry_predicts {
                Prediction {
                    pose: guess,
                    interval,
                    margin_per_m: mo.odometry_margin_per_m,
                    prior_weight: mo.odometry_prior_weight,
                    jump_floor: mo.odometry_jump_floor,
                    fits_at: mo.odometry_fits_at,
                    across_surfaces: AcrossSurfaces::Nowhere,
                }
            } else {
                Prediction::starting_at(guess, interval)
            };
            // Near where the last scan was drawn, its blobs pull; farther on, the walls
            // best known behind (see `MatcherOptions::across_surfaces_within`,
            // `across_all_surfaces_within` and `across_surfaces_everywhere`). Only
            // odometry says where the sensor went meanwhile, or a constant-velocity
            // guess over a fast sensor's short interval
            // (`MotionOptions::constant_velocity_trusted_below`).
            let knows_motion =
                odometry_predicts || period.is_some_and(|p| p < mo.constant_velocity_trusted_below);
            let mopts = self.options.matcher;
            let step = self.last_drawn.map(|at| {
                let d = at.between(guess);
                d.translation().norm() + d.theta.abs()
            });
            prediction.across_surfaces = match step {
                _ if !knows_motion => AcrossSurfaces::Nowhere,
                Some(s) if s < mopts.across_all_surfaces_within * draw_every as f64 => {
                    AcrossSurfaces::Near
                }
                Some(s) if s < mopts.across_surfaces_within => AcrossSurfaces::Sparse,
                _ if mopts.across_surfaces_everywhere => AcrossSurfaces::Everywhere,
                _ => AcrossSurfaces::Nowhere,
            };
            let always = self.options.submaps.match_whole_map;
            let t = if always {
                self.whole.as_ref().unwrap_or(&self.active[0])
            } else {
                &self.active[0]
            };
            let mut m = self
                .matcher
                .match_scan(&t.grid, &t.pyramid, points, &prediction);
            // A submap match that failed or came out poor gets a second chance on the
            // whole map (same frame: both are drawn at the frontend's poses). Away
            // from an accepted submap match, the whole map's must be better by the
            // margin odometry earns, as a search candidate must within one map. On
            // Intel with a hit gain of 0.30001 instead of 0.3, scan 761's whole-map
            // search found a place 1.2 m and 25 deg off the odometry at quality 0.70,
            // against the submap's 0.59 at the odometry, and took it: ATE 1.83 m, and
            // 0.090 m with the margin (`lislam map --synthetic-odometry`). Without
            // odometry the margin is 0 and nothing changes.
            let fallback = self.options.submaps.whole_map_fallback_below;
            if let (false, Some(w)) = (always, self.whole.as_ref()) {
                if !m.accepted || m.quality < fallback {
                    let m2 = self
                        .matcher
                        .match_scan(&w.grid, &w.pyramid, points, &prediction);
                    let margin = prediction.jump_margin(m.pose, m2.pose);
                    if m2.accepted && (!m.accepted || m2.quality > m.quality + margin) {
                        let max_drop = self.options.submaps.whole_map_fallback_max_drop;
                        let contradicted = m.accepted && max_drop < 1.0 && {
                            let there = self
                                .matcher
                                .quality_at(&t.grid, &t.pyramid, points, m2.pose);
                            there < m.quality - max_drop
                        };
                        if contradicted {
                            self.stats.fallbacks_refused += 1;
                        } else {
                            let [far, turned] = self.options.submaps.restart_after_jump;
                            let [near, near_turn] = self.options.submaps.restart_within_prediction;
                            let jump = m.pose.between(m2.pose);
                            let from_prediction = prediction.pose.between(m2.pose);
                            restart = odometry_predicts
                                && m.accepted
                                && m.quality < self.options.submaps.restart_below
                                && (far > 0.0 || turned > 0.0)
                                && (jump.translation().norm() > far || jump.theta.abs() > turned)
                                && from_prediction.translation().norm() < near
                                && from_prediction.theta.abs() < near_turn;
                            m = m2;
                            self.stats.fallbacks += 1;
                        }
                    }
                }
            }
            outcome.searched = m.searched;
            outcome.quality = m.quality;
            outcome.known_points = m.known_points;
            if m.searched {
                self.stats.searched += 1;
            }
            // With odometry a poor match is clutter more often than a sensor carried
            // off, and odometry says where the robot went: only rejections count.
            let poor = m.accepted
                && m.searched
                && !odometry_predicts
                && m.quality < self.options.relocalization.check_below;
            // With odometry, a scan whose match leaves most of its points off the
            // observed map sees ground the map has not: the fit rests on a few
            // points, and odometry says better where it is.
            let few_known = m.known_points < self.options.matcher.min_known_points
                || (m.known_points as f64) < mo.new_ground_below * n as f64;
            let new_ground = odometry_predicts && mo.map_new_ground_by_odometry && few_known;
            if new_ground {
                m.accepted = false;
            }
            if (!m.accepted && due_to_relocalize && !new_ground) || poor {
                let target = self.whole.as_ref().unwrap_or(&self.active[0]);
                let found = relocalize(
                    &self.options,
                    target,
                    &mut self.matcher,
                    &mut self.relocalizer,
                    &mut self.stats,
                    points,
                    guess,
                );
                // Beyond its own map only without odometry: with it the robot was not
                // carried off, odometry says where it went, and a wide search of a
                // campus of look-alike facades finds a look-alike.
                let other = if odometry_predicts {
                    None
                } else {
                    elsewhere(&mut self.matcher, points, guess)
                };
                let best = match (found, other) {
                    (Some(a), Some(b)) => Some(if b.1 > a.1 { b } else { a }),
                    (a, b) => a.or(b),
                };
                let better = best.filter(|f| !m.accepted || f.1 > m.quality);
                if let Some((pose, quality, known)) = better {
                    m.pose = pose;
                    m.quality = quality;
                    m.accepted = true;
                    outcome.known_points = known;
                    outcome.quality = quality;
                    outcome.relocalized = true;
                    self.stats.relocalized += 1;
                }
            }
            if m.accepted {
                outcome.pose = m.pose;
                outcome.status = ScanStatus::Inserted;
                self.lost = 0;
            } else if new_ground {
                outcome.status = ScanStatus::Inserted;
                outcome.by_odometry = true;
                self.stats.by_odometry += 1;
                self.lost = 0;
            } else {
                outcome.status = ScanStatus::Rejected;
                self.stats.rejected += 1;
                self.lost += 1;
            }
        }
        let placed = matches!(outcome.status, ScanStatus::First | ScanStatus::Inserted);
        // The first scan is always drawn: it starts the map.
        if outcome.status == ScanStatus::Inserted && self.since_drawn + 1 < draw_every {
            // A fast sensor's scan between the ones drawn: matched and placed only.
            self.since_drawn += 1;
            self.stats.not_drawn += 1;
            self.changed.clear();
        } else if placed {
            self.since_drawn = 0;
            outcome.drawn = true;
            self.stats.inserted += 1;
            let pose = outcome.pose;
            self.last_drawn = Some(pose);
            self.hits.clear();
            self.hits.extend(points.iter().map(|p| pose.transform(*p)));
            let origin = pose.transform(scan.geometry.robot_from_sensor.translation());
            let o = self.options.submaps;
            outcome.node = self.last_node.is_none_or(|l| {
                let d = l.between(pose);
                d.translation().norm() >= o.min_distance || d.theta.abs() >= o.min_angle
            });
            // A jump restarts the submaps at this scan: it is drawn into new ones
            // only, and is a node, their origin.
            if restart && outcome.status == ScanStatus::Inserted && o.nodes > 0 {
                if let Ok(fresh) = Submap::new(self.next_id, &self.options) {
                    self.next_id += 1;
                    self.finished.append(&mut self.active);
                    self.active.push(fresh);
                    outcome.node = true;
                    outcome.restarted = true;
                    self.stats.restarts += 1;
                }
            }
            if outcome.node {
                self.last_node = Some(pose);
            }
            self.inserted_into = [None; 2];
            // Into the active submaps and the whole run's map at once: what does
            // not depend on a grid's cells (the blobs, their window, the beams'
            // cells) is worked out once for all three.
            let grids = self.active.iter_mut().map(|s| &mut s.grid);
            let whole = self.whole.as_mut().map(|w| &mut w.grid);
            self.updater
                .insert_into(grids.chain(whole), origin, &self.hits);
            for (k, submap) in self.active.iter_mut().enumerate() {
                submap.grid.take_changed(&mut self.changed);
                submap.pyramid.refresh(&submap.grid, &self.changed);
                // A submap's frame is its first node's pose, so that the pose graph
                // can hold it as that node.
                if outcome.node && submap.origin.is_none() {
                    submap.origin = Some(pose);
                }
                submap.scans += 1;
                submap.nodes += usize::from(outcome.node);
                if let (Some(slot), Some(origin)) = (self.inserted_into.get_mut(k), submap.origin) {
                    *slot = Some((submap.id, origin));
                }
            }
            // The whole run's map last, so that the changes kept for a viewer
            // (`last_changed`) are those of the map it is shown (`map`).
            if let Some(whole) = self.whole.as_mut() {
                whole.grid.take_changed(&mut self.changed);
                whole.pyramid.refresh(&whole.grid, &self.changed);
            }
            self.roll_submaps();
        }
        // A rejected scan's pose is only the prediction: extrapolating the last
        // velocity from it again and again would, once lost, run off at that speed for
        // ever (a lost hand-held walk ended 8 km away). Odometry still predicts.
        if outcome.status == ScanStatus::Rejected {
            self.velocity = None;
        }
        self.remember(outcome.pose, scan.stamp, odometry, outcome.status);
        // The jump to the place found is no motion to extrapolate.
        if outcome.relocalized {
            self.velocity = None;
        }
        outcome
    }

    /// The mean interval between scans (s), once five intervals have shown it.
    fn scan_period(&self) -> Option<f64> {
        self.period.filter(|(_, n)| *n >= 5).map(|(p, _)| p)
    }

    /// Every how many matched scans one is drawn (see `SubmapOptions::draw_period`):
    /// the draw period over the mean scan period, rounded, 1 to 10 (a log whose stamps
    /// creep by microseconds still draws every tenth scan).
    fn draw_every(&self) -> usize {
        let every = self.options.submaps.draw_period;
        match self.scan_period() {
            Some(p) if every > 0.0 && p > 0.0 => ((every / p).round() as usize).clamp(1, 10),
            _ => 1,
        }
    }

    /// Whether the scan being matched, if rejected too, makes the sensor lost enough
    /// for a wide search (see [`RelocalizationOptions`]).
    fn due_to_relocalize(&self) -> bool {
        let r = &self.options.relocalization;
        let rejected = self.lost + 1;
        r.after_rejected > 0
            && rejected >= r.after_rejected
            && (rejected - r.after_rejected).is_multiple_of(r.every.max(1))
    }

    /// With submaps: finishes the oldest when full and starts a new one when the newest
    /// is half full.
    fn roll_submaps(&mut self) {
        let k = self.options.submaps.nodes;
        if k == 0 {
            return;
        }
        if self.active.len() >= 2 && self.active[0].nodes >= k {
            let done = self.active.remove(0);
            self.finished.push(done);
        }
        let newest_half_full = self.active.last().is_some_and(|s| s.nodes >= k.div_ceil(2));
        if newest_half_full && self.active.len() < 2 {
            // The options were validated by the first submap.
            if let Ok(s) = Submap::new(self.next_id, &self.options) {
                self.next_id += 1;
                self.active.push(s);
            }
        }
    }

    fn predict(&self, stamp: Stamp, odometry: Option<Pose2>) -> Pose2 {
        let Some(last) = self.last else {
            return Pose2::IDENTITY;
        };
        if let (Some(now), Some(before)) = (odometry, last.odometry) {
            return last.pose * before.between(now);
        }
        match self.velocity {
            Some((delta, dt_prev)) => {
                let dt = stamp.seconds_since(last.stamp);
                let max_gap = self.options.motion.max_gap;
                let ratio = if dt > 0.0 && dt_prev > 0.0 && dt <= max_gap && dt_prev <= max_gap {
                    (dt / dt_prev).min(2.0)
                } else {
                    0.0
                };
                let t = delta.log();
                last.pose * Pose2::exp([t[0] * ratio, t[1] * ratio, t[2] * ratio])
            }
            None => last.pose,
        }
    }

    fn remember(&mut self, pose: Pose2, stamp: Stamp, odometry: Option<Pose2>, status: ScanStatus) {
        if let Some(last) = self.last {
            let dt = stamp.seconds_since(last.stamp);
            if status == ScanStatus::Inserted {
                self.velocity = Some((last.pose.between(pose), dt));
            }
        }
        self.last = Some(Motion {
            pose,
            stamp,
            odometry,
        });
    }
}

/// Searches `points` (robot frame) in `target` around `around` with every heading
/// (see [`RelocalizationOptions`]): the pose, its quality and known points if one place
/// fits clearly.
fn relocalize(
    options: &SlamOptions,
    target: &Submap,
    matcher: &mut ScanMatcher,
    relocalizer: &mut Option<BranchAndBound>,
    stats: &mut SlamStats,
    points: &[Point2],
    around: Pose2,
) -> Option<Placement> {
    let r = options.relocalization;
    stats.relocalization_searches += 1;
    // The grids are built afresh from the map as it is (this is the rare path), over
    // the window and the scan's reach around it only (nine in ten of its points; the
    // farthest score nothing beyond it): the cost follows the window, not the map (a
    // campus map is hundreds of metres across).
    let far = far_range(points, &mut Vec::new())?.max(1.0);
    let reach = r.linear_window + far;
    let region = (
        Point2::new(around.x - reach, around.y - reach),
        Point2::new(around.x + reach, around.y + reach),
    );
    let grids = PrecomputedGrids::coarsened(
        &target.grid,
        r.level,
        r.search.depth,
        r.search.stride_lag,
        Some(region),
    )?;
    let bnb = relocalizer.get_or_insert_with(|| BranchAndBound::new(r.search));
    let min_known = options.matcher.min_known_points;
    let map = (&target.grid, &target.pyramid);
    wide_search(&r, min_known, bnb, &grids, map, matcher, points, around)
}

/// The wide search itself: `points` (robot frame) by branch and bound over `grids`
/// (of `submap`) within the relocalisation window of `around` and every heading, then
/// refined on `submap`; the pose (`submap_from_robot`), quality and known points when
/// one place fits clearly (see [`RelocalizationOptions`]). Global SLAM runs it on its
/// kept submaps too.
#[allow(clippy::too_many_arguments)]
pub fn wide_search(
    r: &RelocalizationOptions,
    min_known: usize,
    bnb: &mut BranchAndBound,
    grids: &PrecomputedGrids,
    (grid, pyramid): (&ProbabilityGrid, &MatchPyramid),
    matcher: &mut ScanMatcher,
    points: &[Point2],
    around: Pose2,
) -> Option<Placement> {
    let window = SearchWindow {
        linear: r.linear_window,
        angular: std::f64::consts::PI,
    };
    let ambiguity = Ambiguity {
        exclusion: 1.0,
        floor: r.max_ambiguity,
    };
    // The runner-up, the costlier check, only for a best pose that refines well.
    let found = bnb.best(grids, points, around, window, r.min_score, Some(ambiguity))?;
    let (pose, quality, known) = matcher.refine_candidate(grid, pyramid, points, found.pose);
    (quality >= r.min_quality && known >= min_known && pose.is_finite())
        .then_some((pose, quality, known))
        .filter(|_| bnb.runner_up(grids).is_none())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::ScanGeometry;

    fn box_scan(pose: Pose2, stamp: Stamp) -> LaserScan {
        // The box of `crate::box_room`, 360 beams.
        let geometry = ScanGeometry {
            angle_min: -std::f64::consts::PI,
            angle_increment: 2.0 * std::f64::consts::PI / 360.0,
            beams: 360,
            range_min: 0.05,
            range_max: 10.0,
            robot_from_sensor: Pose2::IDENTITY,
        };
        let ranges = (0..360)
            .map(|i| crate::box_room::range(pose.x, pose.y, pose.theta + geometry.angle(i)) as f32)
            .collect();
        LaserScan {
            stamp,
            geometry,
            ranges,
            odometry: None,
        }
    }

    #[test]
    fn tracks_a_moving_sensor_without_odometry() {
        let mut slam = Slam::new(SlamOptions::default()).unwrap();
        let mut worst: f64 = 0.0;
        for k in 0..60i32 {
            let t = f64::from(k) * 0.1;
            let truth = Pose2::new(0.02 * f64::from(k), 0.01 * f64::from(k), 0.3 * t.sin());
            let scan = box_scan(truth, Stamp::from_micros(i64::from(k) * 100_000));
            let out = slam.process(&scan);
            assert_ne!(out.status, ScanStatus::Rejected, "scan {k}: {out:?}");
            worst = worst.max(out.pose.translation().distance(truth.translation()));
        }
        assert!(worst < 0.03, "worst error {worst}");
        assert_eq!(slam.stats().inserted, 60);
    }

    /// The cells a viewer is told changed are those that changed in the map it is
    /// shown (the whole run's), not in the newest submap: where a box stood, a
    /// submap begun after it went is free at once, while the whole map fades it.
    #[test]
    fn the_cells_reported_changed_are_the_shown_maps() {
        use crate::grid::{TILE_SIZE, UNKNOWN};
        use crate::test_world::{floor, scan_360};
        let values = |g: &ProbabilityGrid| {
            let mut cells = std::collections::HashMap::new();
            for (t, tile) in g.tiles() {
                for i in 0..tile.len() {
                    let (x, y) = (i as i32 % TILE_SIZE, i as i32 / TILE_SIZE);
                    let c = CellIndex::new(t.x * TILE_SIZE + x, t.y * TILE_SIZE + y);
                    cells.insert(c, tile.get(i).to_bits());
                }
            }
            cells
        };
        let p = Point2::new;
        let with_box: Vec<_> = floor()
            .into_iter()
            .chain([
                (p(1.2, 2.0), p(1.6, 2.0)),
                (p(1.6, 2.0), p(1.6, 2.3)),
                (p(1.6, 2.3), p(1.2, 2.3)),
                (p(1.2, 2.3), p(1.2, 2.0)),
            ])
            .collect();
        // Submaps as global SLAM runs them, which also keeps the whole run's map.
        let mut options = SlamOptions::default();
        options.submaps.nodes = 30;
        let mut slam = Slam::new(options).unwrap();
        let (mut missed, mut told_total) = (0, 0);
        let mut before = values(slam.map());
        // Along the lower half of the floor and back, 3 m of range: the box, seen on
        // the way out, is gone when the sensor comes back.
        for k in 0..300i32 {
            let phase = std::f64::consts::PI * f64::from(k) / 150.0;
            let truth = Pose2::new(5.0 - 3.5 * phase.cos(), 1.4, 0.0);
            let walls = if k < 150 { &with_box } else { &floor() };
            let scan = scan_360(
                walls,
                3.0,
                truth,
                Stamp::from_micros(i64::from(k) * 100_000),
            );
            let out = slam.process(&scan);
            assert_ne!(out.status, ScanStatus::Rejected, "scan {k}: {out:?}");
            let after = values(slam.map());
            let told: std::collections::HashSet<CellIndex> =
                slam.last_changed().iter().copied().collect();
            told_total += told.len();
            for (c, v) in &after {
                if before.get(c).copied().unwrap_or(UNKNOWN.to_bits()) != *v && !told.contains(c) {
                    missed += 1;
                }
            }
            before = after;
        }
        assert!(told_total > 0);
        assert_eq!(missed, 0, "cells changed in the shown map but not reported");
    }

    /// A 40 Hz sensor draws every fourth scan it matches, and still tracks; 10 Hz
    /// stamps that jitter by 40 ms draw every scan (`SubmapOptions::draw_period`).
    #[test]
    fn a_fast_sensor_draws_every_fourth_scan() {
        let run = |stamp_us: &dyn Fn(i64) -> i64, options: SlamOptions| {
            let mut slam = Slam::new(options).unwrap();
            let mut worst: f64 = 0.0;
            let mut drawn = Vec::new();
            for k in 0..120i64 {
                let truth = Pose2::new(0.005 * k as f64, 0.0025 * k as f64, 0.002 * k as f64);
                let out = slam.process(&box_scan(truth, Stamp::from_micros(stamp_us(k))));
                assert!(
                    matches!(out.status, ScanStatus::First | ScanStatus::Inserted),
                    "scan {k}: {out:?}"
                );
                if out.drawn {
                    drawn.push(k);
                }
                worst = worst.max(out.pose.translation().distance(truth.translation()));
            }
            (worst, drawn, *slam.stats())
        };
        let (worst, drawn, stats) = run(&|k| k * 25_000, SlamOptions::default());
        // Measured: 0.0217 m at worst, as with every scan drawn.
        assert!(worst < 0.025, "worst error {worst}");
        // Every scan until five intervals show the period, then every 4th.
        assert_eq!(&drawn[..5], &[0, 1, 2, 3, 4], "{drawn:?}");
        assert!(drawn[4..].windows(2).all(|w| w[1] - w[0] == 4), "{drawn:?}");
        assert_eq!(stats.inserted + stats.not_drawn, 120);
        assert_eq!(stats.inserted, drawn.len());
        // With 0, every scan.
        let mut every = SlamOptions::default();
        every.submaps.draw_period = 0.0;
        let (_, drawn, stats) = run(&|k| k * 25_000, every);
        assert_eq!((drawn.len(), stats.not_drawn), (120, 0));
        // 10 Hz with 60-140 ms intervals, as the BreezySLAM logs have.
        let jitter = |k: i64| k * 100_000 + [0, -40_000, 30_000, 10_000][(k % 4) as usize];
        let (_, drawn, _) = run(&jitter, SlamOptions::default());
        assert_eq!(drawn.len(), 120);
    }

    /// Maps along the floor's lower half, then the sensor is carried 4 m away and
    /// turned 1.3 rad with no scans (blocked, or unplugged): the scans after the gap
    /// (pose errors, oldest first, and the number merged).
    fn carried_away(options: SlamOptions) -> (Vec<f64>, usize) {
        let walls = crate::test_world::floor();
        let mut slam = Slam::new(options).unwrap();
        let mut k = 0i64;
        // The map's frame is the first scan's.
        let map_from_world = Pose2::new(1.0, 1.5, 0.0).inverse();
        let mut scan_at = |slam: &mut Slam, truth: Pose2| {
            k += 1;
            let scan =
                crate::test_world::scan_360(&walls, 12.0, truth, Stamp::from_micros(k * 100_000));
            let out = slam.process(&scan);
            let expected = (map_from_world * truth).translation();
            (out, out.pose.translation().distance(expected))
        };
        for i in 0..80 {
            let truth = Pose2::new(1.0 + 0.1 * f64::from(i), 1.5, 0.02 * f64::from(i));
            let (out, e) = scan_at(&mut slam, truth);
            assert!(
                out.status != ScanStatus::Rejected && e < 0.03,
                "scan {i}: {out:?}, error {e}"
            );
        }
        let before = slam.stats().inserted;
        let errors = (0..20)
            .map(|i| {
                let truth = Pose2::new(5.0 + 0.05 * f64::from(i), 5.0, 2.9);
                scan_at(&mut slam, truth).1
            })
            .collect();
        (errors, slam.stats().inserted - before)
    }

    /// With odometry, the sensor maps 1 m of the floor's lower corridor with a 2.5 m
    /// range, then its scans stop while it drives 5 m on: the first scan after the
    /// gap sees only walls the map has never seen (pose errors after the gap, the
    /// scans merged, and those merged at the odometry pose).
    fn onto_new_ground(options: SlamOptions) -> (Vec<f64>, usize, usize) {
        let walls = crate::test_world::floor();
        let mut slam = Slam::new(options).unwrap();
        let map_from_world = Pose2::new(1.0, 1.5, 0.0).inverse();
        let mut k = 0i64;
        let mut scan_at = |slam: &mut Slam, truth: Pose2| {
            k += 1;
            let mut scan =
                crate::test_world::scan_360(&walls, 2.5, truth, Stamp::from_micros(k * 100_000));
            scan.odometry = Some(truth);
            let out = slam.process(&scan);
            (
                out,
                out.pose
                    .translation()
                    .distance((map_from_world * truth).translation()),
            )
        };
        for i in 0..10 {
            let (out, e) = scan_at(&mut slam, Pose2::new(1.0 + 0.1 * f64::from(i), 1.5, 0.0));
            assert!(
                out.status != ScanStatus::Rejected && e < 0.03,
                "scan {i}: {out:?}"
            );
        }
        let before = slam.stats().inserted;
        let errors: Vec<f64> = (0..10)
            .map(|i| scan_at(&mut slam, Pose2::new(7.0 + 0.1 * f64::from(i), 1.5, 0.0)).1)
            .collect();
        let s = slam.stats();
        (errors, s.inserted - before, s.by_odometry)
    }

    /// The first scan on new ground is merged at the odometry pose, and the ones after
    /// it match the map it started.
    #[test]
    fn odometry_carries_the_map_onto_new_ground() {
        let (errors, merged, by_odometry) = onto_new_ground(SlamOptions::default());
        // Measured: 0.020 m at the gap (the error carried over it), at most 0.046 m
        // after it, against a map of one 2.5 m scan along a corridor.
        assert!(errors.iter().all(|e| *e < 0.05), "{errors:?}");
        assert_eq!((merged, by_odometry), (10, 1));
        // Left out instead, it leaves the map nothing to match the next scans to: two
        // are rejected, and the wide search at the third puts it on the mapped
        // stretch of the corridor, 4.3 m off (measured), where mapping goes on.
        let mut options = SlamOptions::default();
        options.motion.map_new_ground_by_odometry = false;
        let (errors, merged, by_odometry) = onto_new_ground(options);
        assert_eq!((merged, by_odometry), (8, 0), "{errors:?}");
        assert!(errors[2..].iter().all(|e| *e > 4.0), "{errors:?}");
    }

    /// The first scan after the gap matches poorly near the old place (quality 0.57
    /// measured); the wide search puts it where it is.
    #[test]
    fn a_sensor_carried_away_is_found_again() {
        let (errors, merged) = carried_away(SlamOptions::default());
        assert!(errors.iter().all(|e| *e < 0.03), "{errors:?}");
        assert_eq!(merged, errors.len());
    }

    /// With a matcher strict enough to reject the scans after the gap, the sensor is
    /// lost until the wide search runs at the third rejection.
    #[test]
    fn a_lost_sensor_is_found_again_after_rejections() {
        let mut options = SlamOptions::default();
        options.matcher.min_quality = 0.7;
        options.relocalization.check_below = 0.0;
        let (errors, merged) = carried_away(options);
        let after = options.relocalization.after_rejected;
        assert!(errors[after - 1..].iter().all(|e| *e < 0.03), "{errors:?}");
        assert_eq!(merged, errors.len() - (after - 1), "{errors:?}");
    }

    /// Without the wide search the poor first match is merged and mapping goes on
    /// from the wrong place.
    #[test]
    fn without_relocalisation_a_carried_sensor_maps_on_from_a_wrong_place() {
        let mut options = SlamOptions::default();
        options.relocalization.after_rejected = 0;
        options.relocalization.check_below = 0.0;
        let (errors, _) = carried_away(options);
        assert!(errors.iter().all(|e| *e > 1.0), "{errors:?}");
    }

    #[test]
    fn empty_scans_are_reported_not_merged() {
        let mut slam = Slam::new(SlamOptions::default()).unwrap();
        let mut scan = box_scan(Pose2::IDENTITY, Stamp(0));
        scan.ranges.iter_mut().for_each(|r| *r = f32::NAN);
        let out = slam.process(&scan);
        assert_eq!(out.status, ScanStatus::Empty);
        assert!(slam.map().known_bounds().is_none());
    }
}
