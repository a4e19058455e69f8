//! Trimming: a finished submap whose place the kept submaps cover is dropped; once
//! its host has taken enough such passes its nodes leave the pose graph and hang from
//! the host, and a frontend edge bridges over them, so that memory, search and
//! optimisation follow the area mapped rather than the time spent in it.

use crate::graph::Edge;
use crate::grid::{CellIndex, ProbabilityGrid, TiledGrid, TILE_SIZE};
use crate::pose::{Point2, Pose2};

use super::{GlobalSlam, Node, Trim};

impl GlobalSlam {
    /// Checks the submaps on probation for trimming again, now that the graph has been
    /// optimised (see
    /// [`LoopClosureOptions::recheck_optimizations`](super::LoopClosureOptions::recheck_optimizations)).
    pub(super) fn recheck(&mut self) {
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

    /// Whether a submap just finished maps nothing that a kept submap it is tied to by
    /// loop edges does not map already: how to trim it, or `None` to keep it.
    pub(super) fn redundant(&self, sid: usize, grid: &ProbabilityGrid) -> Option<Trim> {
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
        let cover: Vec<(usize, bool, &ProbabilityGrid, _)> = self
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
                    // kept_from_new, its sine and cosine taken once for every point.
                    (world_from_kept.inverse() * world_from_new).transformer(),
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
                    if g.get(g.limits().cell_of(kept_from_new(**p))) >= 0.0 {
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

    /// Trims submap `sid`: the scans of the nodes no kept or active submap holds are dropped
    /// from the final map. Once the kept submap most loop edges tie `sid` to has covered more
    /// than
    /// [`LoopClosureOptions::keep_nodes_of_passes`](super::LoopClosureOptions::keep_nodes_of_passes)
    /// submaps, `sid`'s vertex and those nodes also leave the pose graph: each (with the scans
    /// hanging from it) hangs from then on from that kept submap, where it is now. A chain of
    /// frontend edges through removed nodes is replaced by one edge between the nodes either
    /// side, its measurement the frontend's and its standard deviation grown with the square
    /// root of the nodes it spans. The graph then grows with the area mapped, not with the time
    /// spent in it. A submap with no host at all (untied, after a trimmed one) waits for
    /// `hang_untied_after`.
    pub(super) fn trim(&mut self, sid: usize, verdict: Trim) {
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
    pub(super) fn leave_graph(&mut self, sid: usize, host: Option<(usize, Pose2)>) {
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

    /// The untied submaps trimmed `hang_untied_after` submaps before `sid` leave the graph (see
    /// [`LoopClosureOptions::hang_untied_after`](super::LoopClosureOptions::hang_untied_after)).
    pub(super) fn hang_untied(&mut self, sid: usize) {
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
    pub(super) fn bridge(&mut self, range: std::ops::RangeInclusive<usize>, removed: &[usize]) {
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
