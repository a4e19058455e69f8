//! Per-scan diagnosis of matching on a log with reference poses (CARMEN corrected logs):
//! for each scan, the reference motion, the matched error, the quality reached and the
//! quality the reference pose would have had. `cargo run --release -p lislam-io
//! --example diagnose -- LOG [SCANS]`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]
use lislam_core::{Slam, SlamOptions};
use lislam_io::{LogReader, ReaderOptions};
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let n: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(40);
    let mut o = SlamOptions::default();
    o.motion.use_odometry = false;
    let mut slam = Slam::new(o).unwrap();
    let mut prev: Option<(lislam_core::Pose2, lislam_core::Pose2)> = None;
    for (k, r) in LogReader::open(std::path::Path::new(&path), &ReaderOptions::default())
        .unwrap()
        .enumerate()
        .take(n)
    {
        let r = r.unwrap();
        let reference = r.reference.unwrap();
        let truth_here = prev.map(|(est, refp)| est * refp.between(reference));
        let q_truth = truth_here
            .map(|p| slam.quality_at(&r.scan, p))
            .unwrap_or(0.0);
        let pred = slam.predicted(&r.scan);
        let out = slam.process(&r.scan);
        if let (Some((est, refp)), Some(t)) = (prev, truth_here) {
            let e = t.between(out.pose);
            let dref = refp.between(reference);
            let _ = est;
            println!("{k:4} ref d {:.2} {:.2} | err {:+.2} {:+.2} {:+.3} | q {:.2} q_truth {:.2} searched {} pred_err {:.2}",
                dref.translation().norm(), dref.theta, e.x, e.y, e.theta, out.quality, q_truth, out.searched, t.translation().distance(pred.translation()));
        }
        // Track errors relative to our own estimate so they do not accumulate.
        prev = Some((out.pose, reference));
    }
}
