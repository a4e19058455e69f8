//! Loop closure: nodes searched in the finished submaps near them by branch and bound,
//! candidates checked (refinement, ambiguity, walls hit from behind, the drift the
//! frontend can have had) and confirmed by a second node into robust loop edges.

use crate::graph::Edge;
use crate::grid::ProbabilityGrid;
use crate::loop_search::{Ambiguity, SearchWindow};
use crate::pose::{Point2, Pose2};

use super::{
    degeneracy_aware_information, GlobalError, GlobalSlam, LoopEdge, Node, Pending, Refusal,
    RefusedCandidate, SubmapRecord,
};
use crate::record::Record;

impl GlobalSlam {
    /// Of the `(submap, node)` pairs, those to search (see [`Self::loop_guess`]) with
    /// their guesses, the nearest first, at most `cap` of them (0: all).
    pub(super) fn nearest(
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
    pub(super) fn loop_guess(&self, sid: usize, node: usize, reach: f64) -> Option<(f64, Pose2)> {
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

    /// Searches `node` in submap `sid` around `guess` (`submap_from_node`, from
    /// [`Self::nearest`]); adds a loop edge when the match passes.
    pub(super) fn try_loop(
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
        let points = search_points(
            o.search_known_points,
            &frozen.submap.grid,
            &seen.points,
            guess,
            &mut self.search_buffer,
        );
        // The runner-up (the second descent, a third of the search) is asked for last,
        // after the cheaper checks of the best pose.
        let Some(found) = self.bnb.best(
            grids,
            points,
            guess,
            window,
            frozen.min_score,
            Some(ambiguity),
        ) else {
            return Ok(());
        };
        // A refused candidate is kept for judging only while loop edges are.
        let (nodes, refused, keep) = (&self.nodes, &mut self.refused, self.record_loop_edges);
        let mut refuse = |refusal: Refusal, pose: Pose2| {
            if keep {
                let (near, near_from_node) = nearest_own(nodes, record, pose);
                refused.push(RefusedCandidate {
                    refusal,
                    node,
                    near,
                    near_from_node,
                });
            }
        };
        let (pose, quality, known) =
            self.frontend
                .refine_in(&frozen.submap, &seen.points, found.pose);
        let moved = pose.translation().distance(found.pose.translation());
        let min_known = self.frontend.options().matcher.min_known_points;
        if quality < frozen.min_quality || known < min_known || moved > 0.3 {
            self.stats.rejected += 1;
            refuse(Refusal::Refinement, pose);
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
            refuse(Refusal::SeenFromBehind, pose);
            return Ok(());
        }
        let measurement = record.origin_local.between(pose);
        let (from, to) = (record.vertex, n.vertex);
        let hessian = self.frontend.hessian_in(&frozen.submap, &seen.points, pose);
        let information = degeneracy_aware_information(&hessian, pose.theta, o.loop_sigma);
        let edge = Edge::with_information(from, to, measurement, information, true)
            .unwrap_or_else(|| Edge::with_sigma(from, to, measurement, o.loop_sigma, true));
        let (near, near_from_node) = nearest_own(&self.nodes, record, pose);
        let found = LoopEdge {
            from: record.origin_node,
            to: node,
            measurement,
            near,
            near_from_node,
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
            refuse(Refusal::Implausible, pose);
            return Ok(());
        }
        if self.bnb.runner_up(grids).is_some() {
            self.stats.ambiguous += 1;
            refuse(Refusal::Ambiguous, pose);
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
            // Unspread, a finished submap's searches run in one block and every
            // candidate is of one kind, as measured before spreading existed.
            older: self.options.searches_spread() > 0 && node + 1 < self.nodes.len(),
        })
    }

    /// A candidate becomes an edge only when another candidate from a different node
    /// of the same revisit implies the same correction of the graph: a wrong match from
    /// aliasing is rarely repeated with the same offset, a right one always is.
    pub(super) fn confirm(&mut self, mut candidate: Pending) -> Result<(), GlobalError> {
        let o = self.options;
        let window = 2 * o.submap_nodes.max(1);
        let node = candidate.found.to;
        let near = |p: &Pending| p.found.to + window >= node && node + window >= p.found.to;
        // Each kind of candidate comes in its own order of nodes (the newest; a
        // finished submap's older ones, nearest first): one drops only the candidates
        // of its own kind it has passed, so that the two kinds interleaving lose
        // nothing the other could still confirm.
        let older = candidate.older;
        self.pending.retain(|p| p.older != older || near(p));
        let at = candidate.at;
        let agrees = |p: &Pending| {
            let (a, b) = (candidate.correction, p.correction);
            let apart = p.found.to.abs_diff(node) >= 2;
            let d = a.transform(at).distance(b.transform(at));
            let dt = crate::pose::normalize_angle(a.theta - b.theta).abs();
            near(p) && apart && d <= o.consistency_distance && dt <= o.consistency_angle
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

    pub(super) fn add_loop(
        &mut self,
        edge: Edge,
        found: LoopEdge,
        sid: usize,
    ) -> Result<(), GlobalError> {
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
}

/// The points of a scan (robot frame) a loop search scores at `pose` in `grid`: with
/// `known_only` ([`super::LoopClosureOptions::search_known_points`]) those that land on cells
/// it observed, gathered in `buffer`, else all of them.
pub(super) fn search_points<'a>(
    known_only: bool,
    grid: &ProbabilityGrid,
    points: &'a [Point2],
    pose: Pose2,
    buffer: &'a mut Vec<Point2>,
) -> &'a [Point2] {
    if !known_only {
        return points;
    }
    buffer.clear();
    let submap_from_robot = pose.transformer();
    buffer.extend(
        points
            .iter()
            .filter(|p| grid.get(grid.limits().cell_of(submap_from_robot(**p))) >= 0.0)
            .copied(),
    );
    buffer
}

/// The node of `record`'s submap nearest `pose` (the submap's frame), and `pose`
/// relative to it: where a match is judged from (see [`LoopEdge::near_from_node`]).
fn nearest_own(nodes: &Record<Node>, record: &SubmapRecord, pose: Pose2) -> (usize, Pose2) {
    let (k, local) = (record.first_node..=record.last_node)
        .filter_map(|k| Some((k, nodes.get(k)?.local)))
        .min_by(|a, b| {
            let d = |p: &Pose2| p.translation().distance(pose.translation());
            d(&a.1).total_cmp(&d(&b.1))
        })
        .unwrap_or((record.origin_node, record.origin_local));
    (k, local.between(pose))
}
