//! The pose graph `lislam map --pose-graph` writes (g2o's text format), read by a reader
//! it did not write: MRPT's `graph-slam` (Debian `mrpt-apps`, installed by `.ci/run`). On
//! Intel with loop closure it must find our vertices and edges, read every edge as the
//! format means it (its error over the whole graph, started from our poses, is the one
//! this test computes from the file), and the edges must agree with the vertices: that
//! error is small, and MRPT's own optimisation (unweighted: MRPT's 2D graphs keep no
//! information matrix) moves no node far from where ours put it. A measurement read with
//! the wrong sign or order would start it metres and radians off (flipping every edge's
//! heading: a mean error per edge of 1.65 against 0.023). MRPT has no robust loss, so
//! that optimisation leaves out the few loop edges ours overruled (a look-alike place
//! matched alike from two nodes, which our Huber loss leaves metres off).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

mod common;
use common::{data_dir, have_checker, lislam, number_after, temp_dir};

/// The fields of each line of `kind` in a g2o file.
fn records<'a>(text: &'a str, kind: &'a str) -> impl Iterator<Item = (&'a str, Vec<f64>)> + 'a {
    text.lines().filter_map(move |l| {
        let t: Vec<&str> = l.split_ascii_whitespace().collect();
        (t.first() == Some(&kind)).then(|| (l, t[1..].iter().map(|v| v.parse().unwrap()).collect()))
    })
}

fn vertices(text: &str) -> BTreeMap<u64, [f64; 3]> {
    records(text, "VERTEX_SE2")
        .map(|(_, v)| (v[0] as u64, [v[1], v[2], v[3]]))
        .collect()
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// Each edge's line and its error at the vertices, as g2o defines it (the measurement
/// against the pose of the second vertex in the first's frame): (line, metres, rad).
fn edge_errors<'a>(text: &'a str, v: &BTreeMap<u64, [f64; 3]>) -> Vec<(&'a str, f64, f64)> {
    records(text, "EDGE_SE2")
        .map(|(line, e)| {
            let (a, b) = (v[&(e[0] as u64)], v[&(e[1] as u64)]);
            let (c, s) = (a[2].cos(), a[2].sin());
            let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
            let (x, y) = (c * dx + s * dy, -s * dx + c * dy);
            (
                line,
                (x - e[2]).hypot(y - e[3]),
                wrap(b[2] - a[2] - e[4]).abs(),
            )
        })
        .collect()
}

#[test]
fn mrpt_reads_our_pose_graph_and_finds_it_consistent() {
    let Some(data) = data_dir() else { return };
    if !have_checker("graph-slam", &["--version"], "Debian mrpt-apps") {
        return;
    }
    let d = temp_dir("pose-graph");
    let out = d.join("run");
    let (ok, s, err) = lislam(&[
        "map",
        data.join("intel/intel.gfs.log").to_str().unwrap(),
        "--synthetic-odometry",
        "--pose-graph",
        "-q",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(s.contains("pose_graph.g2o"), "{s}");
    let ours = out.join("pose_graph.g2o");
    let text = std::fs::read_to_string(&ours).unwrap();
    let header = text.lines().next().unwrap();
    let n = number_after(header, "pose graph:");
    let m = number_after(header, "vertices,");
    let run = |args: &[&str]| {
        let o = Command::new("graph-slam").args(args).output().unwrap();
        let text =
            String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "graph-slam: {text}");
        text
    };
    let info = run(&["--2d", "--info", "-i", ours.to_str().unwrap()]);
    assert_eq!(
        number_after(&info, "Nodes count (in VERTEX2/3 entries) :"),
        n,
        "{info}"
    );
    assert_eq!(
        number_after(&info, "Edge count                         :"),
        m,
        "{info}"
    );
    // Measured: 941 vertices, 3461 edges (942 of them loop edges).
    assert!(n > 900.0 && m > 3000.0, "{header}");
    let ours_v = vertices(&text);
    let errors = edge_errors(&text, &ours_v);
    assert_eq!(errors.len() as f64, m);
    // MRPT's error over every edge, from our poses, is the one the format gives.
    let total: f64 = errors.iter().map(|(_, t, r)| t * t + r * r).sum();
    let first_iteration = |graph: &Path, iters: &str| {
        let out = d.join("mrpt.g2o");
        let (g, o) = (graph.to_str().unwrap(), out.to_str().unwrap());
        let text = run(&[
            "--2d",
            "--levmarq",
            "--no-span",
            "--max-iters",
            iters,
            "-i",
            g,
            "-o",
            o,
        ]);
        let line = text
            .lines()
            .find(|l| l.contains("Iter: 0 "))
            .unwrap()
            .to_string();
        (line, out)
    };
    let (all, _) = first_iteration(&ours, "1");
    let theirs_total = number_after(&all, "total sqr. err:");
    // Measured: 41.0637 against 41.0637 (2.17 of it without the two edges below).
    assert!(
        (theirs_total - total).abs() < 1e-3 * total,
        "{all}; ours {total}"
    );
    // The loop edges our robust loss overruled. Measured: 2 of 3461, each 4.4 m off
    // (none with a finished submap's searches made at once).
    let overruled: Vec<&str> = errors
        .iter()
        .filter(|(_, t, r)| *t > 1.0 || *r > 0.2)
        .map(|(line, ..)| *line)
        .collect();
    assert!(overruled.len() <= 5, "{overruled:?}");
    let kept = d.join("kept.g2o");
    let kept_text: String = text
        .lines()
        .filter(|l| !overruled.contains(l))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&kept, kept_text).unwrap();
    let (first, theirs) = first_iteration(&kept, "100");
    // Measured: a mean error per edge of 0.0250 from our poses (0.0233 with the
    // searches made at once), MRPT's optimum 3.1 cm from ours at the median, 7.7 cm
    // and 0.8 deg at most.
    let per_edge = number_after(&first, "avrg. err per edge:");
    assert!(per_edge < 0.03, "{first}");
    let b = vertices(&std::fs::read_to_string(&theirs).unwrap());
    assert_eq!(ours_v.len(), b.len());
    for (k, p) in &ours_v {
        let q = b[k];
        let turn = wrap(p[2] - q[2]);
        let moved = (p[0] - q[0]).hypot(p[1] - q[1]);
        assert!(
            moved < 0.1 && turn.abs() < 0.02,
            "vertex {k}: ours {p:?}, MRPT's {q:?}"
        );
    }
}
