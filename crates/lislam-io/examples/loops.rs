//! Loop-closure diagnosis on a log with reference poses: runs global SLAM and compares
//! every accepted loop edge with the reference's relative pose of the same two scans,
//! then the final trajectory with the reference. `cargo run --release -p lislam-io
//! --example loops -- LOG [key=value ...]` where keys are loop-closure options
//! (submap_nodes, min_score, min_quality, linear_window, angular_window, min_node_gap).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]
use lislam_core::global::{GlobalSlam, LoopClosureOptions};
use lislam_core::{Pose2, SlamOptions};
use lislam_io::{LogReader, ReaderOptions};
use std::collections::HashMap;
fn main() {
    let mut args = std::env::args().skip(1);
    let path = args.next().unwrap();
    let mut lc = LoopClosureOptions::default();
    for kv in args {
        let (k, v) = kv.split_once('=').unwrap();
        match k {
            "submap_nodes" => lc.submap_nodes = v.parse().unwrap(),
            "min_score" => lc.min_score = v.parse().unwrap(),
            "min_quality" => lc.min_quality = v.parse().unwrap(),
            "linear_window" => lc.linear_window = v.parse().unwrap(),
            "angular_window" => lc.angular_window = v.parse().unwrap(),
            "min_node_gap" => lc.min_node_gap = v.parse().unwrap(),
            "max_distance" => lc.max_distance = v.parse().unwrap(),
            "loop_sigma_t" => {
                lc.loop_sigma[0] = v.parse().unwrap();
                lc.loop_sigma[1] = lc.loop_sigma[0];
            }
            "loop_sigma_r" => lc.loop_sigma[2] = v.parse().unwrap(),
            "front_sigma_t" => {
                lc.frontend_sigma[0] = v.parse().unwrap();
                lc.frontend_sigma[1] = lc.frontend_sigma[0];
            }
            "front_sigma_r" => lc.frontend_sigma[2] = v.parse().unwrap(),
            "max_ambiguity" => lc.max_ambiguity = v.parse().unwrap(),
            "ambiguity_distance" => lc.ambiguity_distance = v.parse().unwrap(),
            "sample_every" => lc.sample_every = v.parse().unwrap(),
            "min_angular_step" => lc.search.min_angular_step = v.parse().unwrap(),
            "huber" => lc.optimizer.huber = v.parse().unwrap(),
            _ => panic!("unknown key {k}"),
        }
    }
    let mut o = SlamOptions::default();
    o.motion.use_odometry = false;
    let mut g = GlobalSlam::new(o, lc).unwrap();
    let mut reference: HashMap<i64, Pose2> = HashMap::new();
    let t0 = std::time::Instant::now();
    for r in LogReader::open(std::path::Path::new(&path), &ReaderOptions::default()).unwrap() {
        let r = r.unwrap();
        if let Some(p) = r.reference {
            reference.insert(r.scan.stamp.0, p);
        }
        g.process(&r.scan).unwrap();
    }
    g.finish().unwrap();
    let wall = t0.elapsed().as_secs_f64();
    let stamps: Vec<i64> = g.node_stamps().map(|s| s.0).collect();
    let mut good = 0;
    let mut bad = 0;
    for e in g.loop_edges() {
        let (Some(a), Some(b)) = (reference.get(&stamps[e.from]), reference.get(&stamps[e.to]))
        else {
            continue;
        };
        let truth = a.between(*b);
        let err = truth.between(e.measurement);
        let et = err.translation().norm();
        println!(
            "edge {} -> {} good={} score {:.3} quality {:.3}",
            e.from,
            e.to,
            et < 0.3 && err.theta.abs() < 0.05,
            e.score,
            e.quality
        );
        if et < 0.3 && err.theta.abs() < 0.05 {
            good += 1
        } else {
            bad += 1;
            println!(
                "wrong loop {} -> {}: err {:.2} m ({:+.2} {:+.2}) {:.3} rad, score {:.2} quality {:.2} ref dist {:.1}",
                e.from, e.to, et, err.x, err.y, err.theta, e.score, e.quality, truth.translation().norm()
            );
        }
    }
    let traj = g.trajectory();
    let mut sum = 0.0;
    let mut n = 0;
    for w in traj.windows(2) {
        let (Some(a), Some(b)) = (reference.get(&w[0].0 .0), reference.get(&w[1].0 .0)) else {
            continue;
        };
        let e = a.between(*b).between(w[0].1.between(w[1].1));
        sum += e.translation().norm();
        n += 1;
    }
    let pairs: Vec<(Pose2, Pose2)> = traj
        .iter()
        .filter_map(|(t, p)| reference.get(&t.0).map(|r| (*p, *r)))
        .collect();
    let align = lislam_io::metrics::align_2d(&pairs);
    let ate = (pairs
        .iter()
        .map(|(e, r)| (align * *e).translation().distance(r.translation()).powi(2))
        .sum::<f64>()
        / pairs.len().max(1) as f64)
        .sqrt();
    println!(
        "ATE {ate:.3} m; last optimisation {:?}",
        g.last_optimization()
    );
    println!("{:?}", g.stats());
    println!(
        "loops: {good} good, {bad} wrong (precision {:.3}); RPE {:.4} m over {n}; {wall:.1} s",
        good as f64 / (good + bad).max(1) as f64,
        sum / n.max(1) as f64
    );
}
