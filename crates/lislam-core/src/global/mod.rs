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

use crate::graph::{CompactGraph, Edge, GraphError, OptimizeReport, PoseGraph};
use crate::grid::ProbabilityGrid;
use crate::loop_search::{BranchAndBound, LoopSearchOptions, PrecomputedGrids};
use crate::matcher::{MatchPyramid, ScanMatcher};
use crate::pose::{Point2, Pose2};
use crate::record::Record;
use crate::scan::LaserScan;
use crate::slam::{
    wide_search, Placement, RelocalizationOptions, ScanOutcome, ScanStatus, Slam, SlamError,
    SlamOptions, Submap,
};
use crate::stamp::Stamp;
use nalgebra::{Matrix2, Matrix3};
use serde::Serialize;
use std::collections::VecDeque;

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

mod background;
mod finish;
mod loops;
mod options;
mod trimming;

pub use options::{LoopClosureOptions, OdometryEdgeOptions};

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
    /// The most of them one scan made (a node's own and the finished submaps' it
    /// took on, see [`LoopClosureOptions::spread_submap_searches`]): what sets the
    /// slowest scan.
    pub most_searches_in_a_scan: usize,
    /// Loop edges accepted.
    pub loops: usize,
    /// Candidates the refinement check rejected. Each refused candidate is counted once,
    /// under the first check it failed (in the order of [`Refusal`]).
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
    /// Kept submaps whose loop candidates need less than `min_score`, their own nodes
    /// scoring low in them (see [`LoopClosureOptions::own_score_share`]), and refine
    /// to `low_score_min_quality` only.
    pub judged_by_own_score: usize,
    /// Kept submaps whose own nodes were scored in them (see
    /// [`LoopClosureOptions::own_score_share`]).
    pub own_scored: usize,
    /// The median scores of those submaps' own nodes, summed, in thousandths (see
    /// [`Self::own_score_mean`]).
    pub own_score_milli_sum: usize,
    /// Passes of the final refinement run (see [`LoopClosureOptions::final_passes`]).
    pub final_passes: usize,
    /// Nodes the last pass of the final refinement matched well enough to pull
    /// towards their match.
    pub final_refined: usize,
}

impl LoopStats {
    /// The mean over the kept submaps of the median score their own nodes reach in
    /// them (see [`LoopClosureOptions::own_score_share`]); none when none was scored.
    pub fn own_score_mean(&self) -> Option<f64> {
        (self.own_scored > 0)
            .then(|| self.own_score_milli_sum as f64 / (1000.0 * self.own_scored as f64))
    }
}

/// Which check refused a loop candidate (see [`RefusedCandidate`]). The checks run in
/// the order refinement, seen from behind, implausible, ambiguous, and a candidate is
/// refused by the first it fails: the ambiguity check (the search's second descent)
/// costs the most, about as much as a third of the search, and most candidates that
/// are ambiguous fail the refinement too (exp1, 1,404 refused: the ambiguity check
/// refused 967 when it was asked first (as until 8e9b041), 8 asked last, the
/// refinement 352 and 1,270;
/// the same loop edges, 21.7 against 25.0 G instructions, `valgrind --tool=callgrind
/// lislam map exp1.dat`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Its refinement fell below the submap's least quality (see
    /// [`LoopClosureOptions::min_quality`]), or moved it too far.
    Refinement,
    /// Too many of its points hit the submap's surfaces from behind (see
    /// [`LoopClosureOptions::max_seen_from_behind`]).
    SeenFromBehind,
    /// It moved the node further than the frontend can have drifted (see
    /// [`LoopClosureOptions::max_drift`]).
    Implausible,
    /// Another place nearby scored almost as well (see
    /// [`LoopClosureOptions::max_ambiguity`]).
    Ambiguous,
}

/// A loop candidate a check refused, for evaluation against ground truth as a
/// [`LoopEdge`] is: which check, and where the search put the node.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefusedCandidate {
    /// The check.
    pub refusal: Refusal,
    /// The node searched.
    pub node: usize,
    /// The submap's node nearest where the search put it.
    pub near: usize,
    /// The node's pose relative to `near` as the search put it (refined, past the
    /// refinement), as [`LoopEdge::near_from_node`].
    pub near_from_node: Pose2,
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
    /// Whether an older node found by a finished submap's search, not the newest
    /// searched in the submaps near it: the two kinds interleave (see
    /// [`LoopClosureOptions::spread_submap_searches`]), each in its own order of nodes.
    older: bool,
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
    /// The least score of a loop candidate in it (see
    /// [`LoopClosureOptions::own_score_share`]).
    min_score: f32,
    /// The least refined quality of a loop candidate in it (see
    /// [`LoopClosureOptions::low_score_min_quality`]).
    min_quality: f32,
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

/// What a vertex of the pose graph stands for (see [`GlobalSlam::pose_graph`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GraphVertex {
    /// A node: the pose of a scan (its index among the scans processed, from 0).
    Node {
        /// The scan's index.
        scan: usize,
    },
    /// A submap's frame (its first node's pose when it was made).
    Submap {
        /// The submap's id.
        id: usize,
    },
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
    /// Every loop candidate refused, likewise.
    refused: Vec<RefusedCandidate>,
    record_loop_edges: bool,
    /// The points of a node searched in a submap (see
    /// [`LoopClosureOptions::search_known_points`]).
    search_buffer: Vec<Point2>,
    /// Searches of max-grids so far, to find the least recently used.
    search_clock: u64,
    /// Loop candidates awaiting or given confirmation by another node of the same
    /// revisit: of each kind (see [`Pending::older`]), those within two submaps'
    /// nodes of the last candidate of that kind.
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
    /// Finished submaps' searches for older nodes still to make, `(submap, node)`,
    /// and how many each new node makes (see
    /// [`LoopClosureOptions::spread_submap_searches`]).
    queued: VecDeque<(usize, usize)>,
    queued_per_node: usize,
    nodes_since_optimization: usize,
    loops_since_optimization: usize,
    stats: LoopStats,
    last_report: OptimizeReport,
    /// The path travelled (m) when the last loop edge was added.
    last_loop_path: f64,
    /// The frontend's pose of the last node searched for loops (see
    /// [`LoopClosureOptions::search_min_motion`]).
    last_searched: Option<Pose2>,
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
            refused: Vec::new(),
            record_loop_edges: false,
            search_buffer: Vec::new(),
            search_clock: 0,
            pending: Vec::new(),
            probation: Vec::new(),
            untied: Vec::new(),
            kept: Vec::new(),
            searchable: Vec::new(),
            queued: VecDeque::new(),
            queued_per_node: 0,
            nodes_since_optimization: 0,
            loops_since_optimization: 0,
            stats: LoopStats::default(),
            last_report: OptimizeReport::default(),
            last_odometry: None,
            restarted: Vec::new(),
            last_loop_path: 0.0,
            last_searched: None,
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

    /// Keeps every loop edge accepted from now on, for [`Self::loop_edges`], and
    /// every candidate refused, for [`Self::refused_candidates`]: what judging them
    /// against ground truth needs (`lislam bench datasets`). Off by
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

    /// The loop candidates refused since [`Self::record_loop_edges`] turned recording
    /// on (a search that found no candidate is not one).
    pub fn refused_candidates(&self) -> &[RefusedCandidate] {
        &self.refused
    }

    /// Stamps of the nodes, by node index.
    pub fn node_stamps(&self) -> impl Iterator<Item = Stamp> + '_ {
        // A node's scan is recorded in the same call that adds the node.
        self.nodes
            .iter()
            .map(|n| self.scans.get(n.scan).map_or(Stamp::default(), |s| s.0))
    }

    /// The pose graph as it stands, and what each of its vertices is, by vertex: a node
    /// (the index of its scan among those processed, counting from 0) or a submap's
    /// frame. Removed vertices (trimmed nodes and submaps) are not listed; the graph's
    /// [`PoseGraph::compact`] copy holds the rest with their edges.
    pub fn pose_graph(&self) -> (&PoseGraph, Vec<(usize, GraphVertex)>) {
        let mut labels: Vec<(usize, GraphVertex)> = self
            .nodes
            .iter()
            .filter(|n| n.anchor.is_none() && !self.graph.is_removed(n.vertex))
            .map(|n| (n.vertex, GraphVertex::Node { scan: n.scan }))
            .collect();
        labels.extend(
            self.submaps
                .iter()
                .enumerate()
                .filter_map(|(id, r)| Some((id, r.as_ref()?)))
                .filter(|(_, r)| !self.graph.is_removed(r.vertex))
                .map(|(id, r)| (r.vertex, GraphVertex::Submap { id })),
        );
        labels.sort_by_key(|(v, _)| *v);
        (&self.graph, labels)
    }

    /// Of each node, by node index: which scan it is, counting the scans given to
    /// [`Self::process`] from 0 (for pairing with a reference whose stamps do not
    /// increase).
    pub fn node_scans(&self) -> impl Iterator<Item = usize> + '_ {
        self.nodes.iter().map(|n| n.scan)
    }

    /// Processes one scan; the outcome's pose is the global estimate.
    pub fn process(&mut self, scan: &LaserScan) -> Result<ScanOutcome, GlobalError> {
        let searches_before = self.stats.searches;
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
        // Not while a finished submap's searches are still queued, so that its loop
        // edges go in together, as they do when made at once; but never later than
        // `spread_submap_searches` nodes past the due time, should submaps finish
        // faster than their searches are made (a restart finishes them early).
        let due = self.options.optimize_every;
        let late = due + self.options.searches_spread();
        if self.loops_since_optimization > 0
            && self.nodes_since_optimization >= due
            && (self.queued.is_empty() || self.nodes_since_optimization >= late)
        {
            if self.options.background {
                self.start_background();
            } else {
                self.optimize()?;
            }
        }
        out.pose = self.global_pose(anchor, relative);
        let made = self.stats.searches - searches_before;
        self.stats.most_searches_in_a_scan = self.stats.most_searches_in_a_scan.max(made);
        Ok(out)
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
        let o = self.options;
        // Searched, here and by the submaps finished later, only where it moved on
        // from the last node searched (see `search_min_motion`).
        let [distance, angle] = o.search_min_motion;
        let moved_on = self.last_searched.is_none_or(|l| {
            let d = l.between(local);
            d.translation().norm() >= distance || d.theta.abs() >= angle
        });
        if moved_on {
            self.last_searched = Some(local);
            self.searchable.push(id);
            // Search the new node in the finished submaps nearest it.
            let path = self.nodes.last().map_or(0.0, |n| n.path);
            let window = o.node_window(id, path - self.last_loop_path);
            let pairs = self.kept.iter().map(|sid| (*sid, id));
            let reach = o.max_distance + (window - o.linear_window);
            for (sid, node, guess) in self.nearest(pairs, o.max_searches_per_node, reach) {
                self.try_loop(sid, node, guess, window)?;
            }
        }
        self.search_queued(self.queued_per_node)
    }

    /// Makes up to `count` of the finished submaps' queued searches, each from the
    /// node's estimate now (a node or submap gone or moved out of reach meanwhile is
    /// not searched).
    fn search_queued(&mut self, count: usize) -> Result<(), GlobalError> {
        for _ in 0..count {
            let Some((sid, node)) = self.queued.pop_front() else {
                break;
            };
            let reach = self.options.max_distance;
            if let Some((_, guess)) = self.loop_guess(sid, node, reach) {
                self.try_loop(sid, node, guess, self.options.linear_window)?;
            }
        }
        Ok(())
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

    /// The median score the own nodes of submap `sid` reach at their own poses in it,
    /// scored as a loop candidate is (none when `own_score_share` is 0). Where a submap
    /// holds little of what a scan sees (a hall), a right match scores little too: on
    /// Acapulco its own nodes score 0.40 at the median, against 0.78 on Intel (the mean
    /// over a run's kept submaps, seed 1, as `lislam map` prints it).
    fn own_median_score(
        &mut self,
        sid: usize,
        grid: &ProbabilityGrid,
        grids: &PrecomputedGrids,
    ) -> Option<f32> {
        let o = self.options;
        let record = self.submaps.get(sid)?.as_ref()?;
        if o.own_score_share <= 0.0 {
            return None;
        }
        let here = crate::loop_search::SearchWindow {
            linear: 0.0,
            angular: 0.0,
        };
        let (nodes, bnb, buffer) = (&self.nodes, &mut self.bnb, &mut self.search_buffer);
        let mut scores = Vec::new();
        for node in (record.first_node..=record.last_node).filter_map(|k| nodes.get(k)) {
            let Some(seen) = node.seen.as_deref() else {
                continue;
            };
            let points = loops::search_points(
                o.search_known_points,
                grid,
                &seen.points,
                node.local,
                buffer,
            );
            if let Some(c) = bnb.search(grids, points, node.local, here, 0.0, None) {
                scores.push(c.score);
            }
        }
        if scores.is_empty() {
            return None;
        }
        let mid = scores.len() / 2;
        let (_, median, _) = scores.select_nth_unstable_by(mid, f32::total_cmp);
        Some(*median)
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
        // The least score of a loop candidate in it: `min_score`, or `own_score_share`
        // of what its own nodes score where that is lower.
        let own = self.own_median_score(sid, &submap.grid, &grids);
        let o = &self.options;
        let min_score = own.map_or(o.min_score, |m| o.min_score.min(o.own_score_share * m));
        if let Some(m) = own {
            self.stats.own_scored += 1;
            self.stats.own_score_milli_sum += (1000.0 * m).round() as usize;
        }
        let judged_by_own_score = min_score < o.min_score;
        let min_quality = if judged_by_own_score {
            o.min_quality.min(o.low_score_min_quality)
        } else {
            o.min_quality
        };
        if judged_by_own_score {
            self.stats.judged_by_own_score += 1;
        }
        let Some(Some(record)) = self.submaps.get_mut(sid) else {
            return Ok(());
        };
        self.search_clock += 1;
        let frozen = Frozen {
            submap,
            grids: Some(grids),
            used: self.search_clock,
            centre,
            min_score,
            min_quality,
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
        let near = self.nearest(pairs, cap, reach);
        self.queued
            .extend(near.into_iter().map(|(sid, node, _)| (sid, node)));
        let spread = self.options.searches_spread();
        if spread == 0 {
            return self.search_queued(usize::MAX);
        }
        // What is queued is done within `spread` nodes, whatever else finishes.
        self.queued_per_node = self.queued.len().div_ceil(spread);
        Ok(())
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
mod tests;
