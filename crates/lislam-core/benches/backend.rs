//! Cost of the loop-closure backend's two kinds of work, apart from the per-scan path:
//! one branch-and-bound loop search of a URG-04LX scan in a finished submap (the 4 m x
//! 17 deg window of `[loop_closure]`'s defaults, once where the scan belongs and once
//! where it matches nowhere, the common case: a round room), and one optimisation of a pose graph of
//! ten laps of a square, 400 nodes, with noisy frontend edges and robust loop edges.
//!
//! `cargo bench -p lislam-core --bench backend` (whole logs: `lislam bench datasets`
//! prints wall time and real-time factor with loop closure).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use lislam_core::graph::{Edge, OptimizerOptions, PoseGraph};
use lislam_core::loop_search::{
    Ambiguity, BranchAndBound, LoopSearchOptions, PrecomputedGrids, SearchWindow,
};
use lislam_core::update::MapUpdater;
use lislam_core::{Point2, Pose2, Preprocessor, ProbabilityGrid, SlamOptions};
use std::hint::black_box;

#[path = "../tests/support/mod.rs"]
mod support;
use support::urg_box_scan;

/// The box room drawn from 30 poses along a path through it, at their true poses: a
/// finished submap as the backend gets it.
fn submap(o: &SlamOptions) -> ProbabilityGrid {
    let mut grid = ProbabilityGrid::new(&o.grid).unwrap();
    let mut updater = MapUpdater::new(&o.updater);
    let mut pre = Preprocessor::new(o.preprocess);
    let mut hits = Vec::new();
    for k in 0..30 {
        let t = f64::from(k) / 29.0;
        let pose = Pose2::new(-2.0 + 3.0 * t, -1.0 + 1.5 * t, 0.5 - t);
        let points = pre.process(&urg_box_scan(pose, i64::from(k)));
        hits.clear();
        hits.extend(points.iter().map(|p| pose.transform(*p)));
        updater.insert(&mut grid, pose.translation(), &hits);
    }
    grid
}

/// A gaussian draw from a seeded generator (xorshift and Box-Muller): the graph's
/// noise is the same on every run.
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }

    fn gauss(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-12), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Ten laps of a 5 m square, 40 nodes a lap, at their dead-reckoned poses: frontend
/// edges with 2 cm / 0.02 rad noise, a robust loop edge every fourth node of every
/// lap after the first to the same place on the first.
fn laps() -> PoseGraph {
    let mut noise = Noise(0x5eed);
    let per_lap = 40;
    let truth: Vec<Pose2> = (0..10 * per_lap)
        .map(|i| {
            let (side, k) = ((i % per_lap) / 10, i % 10);
            let t = f64::from(side as u32) * std::f64::consts::FRAC_PI_2;
            let corner = [(0.0, 0.0), (5.0, 0.0), (5.0, 5.0), (0.0, 5.0)][side];
            let along = 0.5 * k as f64;
            Pose2::new(corner.0 + along * t.cos(), corner.1 + along * t.sin(), t)
        })
        .collect();
    let mut graph = PoseGraph::new();
    let mut dead = Pose2::IDENTITY;
    graph.add_node(dead);
    graph.set_fixed(0, true);
    let mut noisy = |z: Pose2, s: [f64; 3]| {
        Pose2::new(
            z.x + s[0] * noise.gauss(),
            z.y + s[1] * noise.gauss(),
            z.theta + s[2] * noise.gauss(),
        )
    };
    for i in 1..truth.len() {
        let z = noisy(truth[i - 1].between(truth[i]), [0.02, 0.02, 0.02]);
        dead = dead * z;
        graph.add_node(dead);
        let edge = Edge::with_sigma(i - 1, i, z, [0.02, 0.02, 0.02], false);
        graph.add_edge(edge).unwrap();
    }
    for i in (per_lap..truth.len()).step_by(4) {
        let first = i % per_lap;
        let z = noisy(truth[first].between(truth[i]), [0.01, 0.01, 0.005]);
        let edge = Edge::with_sigma(first, i, z, [0.01, 0.01, 0.005], true);
        graph.add_edge(edge).unwrap();
    }
    graph
}

fn bench(c: &mut Criterion) {
    let o = SlamOptions::default();
    let search = LoopSearchOptions::default();
    let grids = PrecomputedGrids::new(&submap(&o), search.depth, search.stride_lag).unwrap();
    let mut pre = Preprocessor::new(o.preprocess);
    let truth = Pose2::new(0.4, -0.3, 2.0);
    let here: Vec<Point2> = pre.process(&urg_box_scan(truth, 0)).to_vec();
    // A round room 5 m across, as many points: it fits nowhere in this one.
    let elsewhere: Vec<Point2> = (0..here.len())
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / here.len() as f64;
            Point2::new(2.5 * a.cos(), 2.5 * a.sin())
        })
        .collect();
    // The estimate 0.6 m and 6 deg off, within the window of `[loop_closure]`'s
    // defaults; its thresholds: a score of 0.35, no other place 0.5 m away at 90 %.
    let center = Pose2::new(truth.x + 0.5, truth.y - 0.35, truth.theta + 0.1);
    let window = SearchWindow {
        linear: 4.0,
        angular: 0.3,
    };
    let ambiguity = Some(Ambiguity {
        exclusion: 0.5,
        floor: 0.9,
    });
    let mut bnb = BranchAndBound::new(search);
    let found = bnb.search(&grids, &here, center, window, 0.35, ambiguity);
    let off = found.map(|f| f.pose.translation().distance(truth.translation()));
    assert!(
        off.is_some_and(|d| d < 0.06),
        "the search must find the scan: {found:?}"
    );
    let nowhere = bnb.search(&grids, &elsewhere, center, window, 0.35, ambiguity);
    assert!(
        nowhere.is_none(),
        "the larger room must fit nowhere: {nowhere:?}"
    );
    let mut group = c.benchmark_group("loop_search");
    for (name, points) in [("found", &here), ("nothing_to_find", &elsewhere)] {
        group.bench_function(name, |b| {
            b.iter(|| black_box(bnb.search(&grids, points, center, window, 0.35, ambiguity)))
        });
    }
    // The first descent alone, as the loop closure makes it before its cheaper checks
    // (the runner-up, the second descent, only for a candidate that passed them).
    group.bench_function("found_best_only", |b| {
        b.iter(|| black_box(bnb.best(&grids, &here, center, window, 0.35, ambiguity)))
    });
    group.finish();

    let graph = laps();
    let options = OptimizerOptions::default();
    let mut group = c.benchmark_group("pose_graph");
    group.bench_function("optimize_400_nodes_10_laps", |b| {
        b.iter_batched_ref(
            || graph.clone(),
            |g| black_box(g.optimize(&options).unwrap()),
            BatchSize::SmallInput,
        )
    });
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
