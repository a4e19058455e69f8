//! Per-scan cost of the pipeline (matcher + lateral-inhibition update) on a URG-04LX-like
//! scan, in a small map and in one that also spans 2 km: the cost must be the same.
//!
//! `cargo bench -p lislam-core` (real data: `cargo run --release -- map
//! ../shared/data/breezyslam-mines/exp1.dat` prints the throughput of a whole log).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, Criterion};
use lislam_core::{LaserScan, Pose2, ScanGeometry, SlamOptions, Stamp};
use std::hint::black_box;

/// A 682-beam scan of a 6 x 3.5 m room with a few boxes, seen from `pose`.
fn urg_scan(pose: Pose2, k: i64) -> LaserScan {
    let geometry = ScanGeometry {
        angle_min: (44.0 - 384.0) * std::f64::consts::TAU / 1024.0,
        angle_increment: std::f64::consts::TAU / 1024.0,
        beams: 682,
        range_min: 0.02,
        range_max: 5.6,
        robot_from_sensor: Pose2::IDENTITY,
    };
    let boxes = [
        (-3.0, -1.75, 3.0, 1.75, true),
        (1.0, 0.3, 1.6, 0.9, false),
        (-2.0, -1.2, -1.4, -0.8, false),
    ];
    let ranges = (0..682)
        .map(|i| {
            let a = pose.theta + geometry.angle(i);
            let (dx, dy) = (a.cos(), a.sin());
            let mut best = f64::INFINITY;
            for (x0, y0, x1, y1, inside) in boxes {
                // Slab intersection with the box's boundary.
                for (o, d, lo, hi, oo, od, olo, ohi) in [
                    (pose.x, dx, x0, x1, pose.y, dy, y0, y1),
                    (pose.y, dy, y0, y1, pose.x, dx, x0, x1),
                ] {
                    if d.abs() < 1e-12 {
                        continue;
                    }
                    for edge in [lo, hi] {
                        let t = (edge - o) / d;
                        let q = oo + t * od;
                        if t > 0.0 && q >= olo && q <= ohi && t < best {
                            best = t;
                        }
                    }
                }
                let _ = inside;
            }
            best as f32
        })
        .collect();
    LaserScan {
        stamp: Stamp::from_micros(k * 100_000),
        geometry,
        ranges,
        odometry: None,
    }
}

/// Matcher + lateral-inhibition update, the per-scan path, run
/// on components so that the map can be given a 2 km extent first
/// (`lislam_core::Slam::process` is the same sequence).
fn bench(c: &mut Criterion) {
    use lislam_core::grid::CellIndex;
    use lislam_core::matcher::MatchPyramid;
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
            let m = matcher.match_scan(&grid, &pyramid, points, *pose, Some(0.1));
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
