//! lislam's ROS bag reader against bags written by an independent library (PyPI
//! `rosbags`, installed by `.ci/run`): a simulated walk written as a CARMEN log and as
//! bags (uncompressed, bz2, lz4) must map to the same scans, stamps and trajectory.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::Command;

mod common;
use common::{lislam, number_after, temp_dir};

fn rosbags_available() -> bool {
    let ok = Command::new("python3")
        .args(["-c", "import rosbags.rosbag1"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true but python3 cannot import rosbags (.ci/run installs it)");
        }
        eprintln!("SKIPPED: python3 with the rosbags package is not available");
    }
    ok
}

#[test]
fn bags_written_by_rosbags_map_like_the_carmen_log() {
    if !rosbags_available() {
        return;
    }
    let d = temp_dir("rosbags");
    let (ok, _, err) = lislam(&["sim", "--scenario", "walk", "-o", d.to_str().unwrap()]);
    assert!(ok, "{err}");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/checkers/carmen_to_bag.py");
    let log = d.join("scans.log");
    let reference = d.join("from-log");
    // The frontend alone (the paper's system), whose figure on this walk is the one
    // checked below; loop closure, the default, tracks this short walk less closely
    // (RMSE 0.045 m), and is tested elsewhere.
    let (ok, s, err) = lislam(&[
        "map",
        log.to_str().unwrap(),
        "-o",
        reference.to_str().unwrap(),
        "-q",
        "--no-loop-closure",
    ]);
    assert!(ok && s.contains("223 scans"), "{s}{err}");
    let mut trajectories = Vec::new();
    for compression in ["none", "bz2", "lz4"] {
        let bag = d.join(format!("walk-{compression}.bag"));
        let out = Command::new("python3")
            .args([
                script.to_str().unwrap(),
                log.to_str().unwrap(),
                bag.to_str().unwrap(),
                compression,
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let m = d.join(format!("map-{compression}"));
        let (ok, s, err) = lislam(&[
            "map",
            bag.to_str().unwrap(),
            "-o",
            m.to_str().unwrap(),
            "-q",
            "--no-loop-closure",
        ]);
        assert!(
            ok && s.contains("223 scans") && s.contains("rejected 0"),
            "{compression}: {s}{err}"
        );
        trajectories.push(std::fs::read_to_string(m.join("trajectory.tum")).unwrap());
        // Close to the truth, like the log itself (measured RMSE about 0.02 m).
        let (ok, p, err) = lislam(&[
            "eval",
            "pose",
            "--trajectory",
            m.join("trajectory.tum").to_str().unwrap(),
            "--truth",
            d.join("truth.tum").to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
        assert!(number_after(&p, "RMSE") < 0.035, "{compression}: {p}");
    }
    // Compression changes nothing.
    assert_eq!(trajectories[0], trajectories[1]);
    assert_eq!(trajectories[0], trajectories[2]);
    // Same stamps as the CARMEN log, scan by scan.
    let stamps = |t: &str| {
        t.lines()
            .map(|l| l.split(' ').next().unwrap().to_string())
            .collect::<Vec<_>>()
    };
    let from_log = std::fs::read_to_string(reference.join("trajectory.tum")).unwrap();
    assert_eq!(stamps(&trajectories[0]), stamps(&from_log));
}
