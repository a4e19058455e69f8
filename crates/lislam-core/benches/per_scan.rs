//! Per-scan cost of the pipeline (matcher + lateral-inhibition update) on a URG-04LX
//! scan of a box room, in a small map and in one that also spans 2 km: the cost must be the same.
//!
//! `cargo bench -p lislam-core` (real data: `cargo run --release -- map
//! ../shared/data/breezyslam-mines/exp1.dat` prints the throughput of a whole log).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion};
use lislam_core::{LaserScan, Pose2, SlamOptions};

#[path = "../tests/support/mod.rs"]
mod support;
use std::hint::black_box;
use support::urg_box_scan as urg_scan;

/// Matcher + lateral-inhibition update, the per-scan path, run
/// on components so that the map can be given a 2 km extent first
/// (`lislam_core::Slam::process` is the same sequence).
fn bench(c: &mut Criterion) {
    use lislam_core::grid::CellIndex;
    use lislam_core::matcher::{MatchPyramid, Prediction};
    use lislam_core::update::MapUpdater;
    use lislam_core::{Preprocessor, ProbabilityGrid, ScanMatcher};
    let o = SlamOptions::default();
    let scans: Vec<LaserScan> = (0..50)
        .map(|k| urg_scan(Pose2::new(0.01 * k as f64, 0.0, 0.02 * k as f64), k))
        .collect();
    let mut group = c.benchmark_group("per_scan");
    for (name, far) in [("small_map", false), ("map_spanning_2km", true)] {
        let mut grid = ProbabilityGrid::new(&o.grid).unwrap_or_else(|e| panic!("{e}"));
        if far {
            // Cells 2 km away in both directions: the tile directory spans 4 km.
            for c in [
                CellIndex::new(50_000, 50_000),
                CellIndex::new(-50_000, -50_000),
            ] {
                grid.set(c, 1.0);
            }
        }
        let mut pyramid = MatchPyramid::new(grid.limits(), o.matcher.levels);
        let mut updater = MapUpdater::new(&o.updater);
        let mut matcher = ScanMatcher::new(o.matcher, updater.evidence_threshold());
        let mut pre = Preprocessor::new(o.preprocess);
        let mut hits = Vec::new();
        let mut changed = Vec::new();
        let mut pose = Pose2::IDENTITY;
        let mut step = |k: usize, pose: &mut Pose2| {
            let points = pre.process(&scans[k]);
            // No odometry here: the previous pose is only a starting point.
            let prediction = Prediction::starting_at(*pose, Some(0.1));
            let m = matcher.match_scan(&grid, &pyramid, points, &prediction);
            *pose = m.pose;
            hits.clear();
            hits.extend(points.iter().map(|p| pose.transform(*p)));
            updater.insert(&mut grid, pose.translation(), &hits);
            grid.take_changed(&mut changed);
            pyramid.refresh(&grid, &changed);
            m.quality
        };
        for k in 0..scans.len() {
            step(k, &mut pose);
        }
        let mut k = 0usize;
        group.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % scans.len();
                black_box(step(k, &mut pose))
            })
        });
    }
    group.finish();
}

// The macro generates undocumented items.
#[allow(missing_docs)]
mod group {
    use super::*;
    criterion_group!(benches, bench);
}
use group::benches;
criterion_main!(benches);
