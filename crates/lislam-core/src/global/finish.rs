//! The end of a run: the last loops, the final optimisation, the refinement of every
//! node against the map of the whole run, and the trajectory and map handed out.

use crate::graph::Edge;
use crate::grid::ProbabilityGrid;
use crate::matcher::MatchPyramid;
use crate::pose::Pose2;
use crate::slam::{SlamError, Submap};
use crate::stamp::Stamp;
use crate::update::{MapUpdater, UpdaterOptions};

use super::{degeneracy_aware_information, GlobalError, GlobalSlam};

impl GlobalSlam {
    /// Ends the run: closes loops into the submaps still active, optimises, drops the submaps'
    /// grids, and refines every node against the map of the whole run (see
    /// [`LoopClosureOptions::final_passes`](super::LoopClosureOptions::final_passes)). The
    /// refined poses are not the graph's optimum, and nothing is left to search, so nothing is
    /// to be processed or optimised after it; [`Self::render`] and [`Self::trajectory`] still
    /// work.
    pub fn finish(&mut self) -> Result<(), GlobalError> {
        if let Some((handle, vertices)) = self.job.take() {
            self.apply_job(handle, vertices)?;
        }
        // The active submaps are complete for this run: search older nodes in them.
        let active: Vec<Submap> = self.frontend.active_submaps().to_vec();
        for s in active {
            self.freeze(s)?;
        }
        self.search_queued(usize::MAX)?;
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

    /// One pass of the final refinement (see
    /// [`LoopClosureOptions::final_passes`](super::LoopClosureOptions::final_passes)): the
    /// nodes it moved.
    pub(super) fn refine_final(&mut self) -> Result<usize, GlobalError> {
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
    pub(super) fn render_with(
        &self,
        updater: &UpdaterOptions,
    ) -> Result<ProbabilityGrid, GlobalError> {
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
}
