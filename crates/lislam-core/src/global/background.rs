//! Optimising in the background: a compact copy of the graph (the nodes still in it)
//! is optimised on a thread of its own while mapping goes on; when it lands, the
//! nodes added meanwhile move with the newest node it knew.

use crate::pose::Pose2;

use super::{BackgroundJob, GlobalError, GlobalSlam};

impl GlobalSlam {
    /// Starts optimising a copy of the graph on a thread of its own, unless one is
    /// running: mapping goes on meanwhile.
    pub(super) fn start_background(&mut self) {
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
    pub(super) fn land_background(&mut self) -> Result<(), GlobalError> {
        if !self.job.as_ref().is_some_and(|(h, _)| h.is_finished()) {
            return Ok(());
        }
        let Some((handle, vertices)) = self.job.take() else {
            return Ok(());
        };
        self.apply_job(handle, vertices)
    }

    pub(super) fn apply_job(
        &mut self,
        handle: BackgroundJob,
        vertices: usize,
    ) -> Result<(), GlobalError> {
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
}
