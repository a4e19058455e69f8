//! The CLI on bad input: clear errors naming the file, no panics.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::Command;

mod common;
use common::temp_dir;

fn lislam(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lislam"))
        .args(args)
        .output()
        .expect("run lislam");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Writes `content` to `d/name` and returns the path.
fn temp(d: &Path, name: &str, content: &[u8]) -> String {
    let p = d.join(name);
    std::fs::write(&p, content).unwrap();
    p.to_string_lossy().into_owned()
}

#[test]
fn empty_missing_and_foreign_files_fail_clearly() {
    let d = temp_dir("bad");
    let out = d.join("out").to_string_lossy().into_owned();
    for (file, expect) in [
        (temp(&d, "empty.log", b""), "empty"),
        (
            temp(&d, "pic.png", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR"),
            "not a recognised laser log",
        ),
        (
            temp(&d, "odom-only.log", b"ODOM 0 0 0 0 0 0 1 h 1\n"),
            "no usable laser scans",
        ),
        ("/nonexistent/log.gz".to_string(), "/nonexistent/log.gz"),
    ] {
        let (ok, err) = lislam(&["map", &file, "-o", &out, "-q"]);
        assert!(!ok, "{file} should fail");
        assert!(err.contains(expect), "{file}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn bad_configuration_is_reported() {
    let d = temp_dir("bad-config");
    let out = d.join("out").to_string_lossy().into_owned();
    let cfg = temp(&d, "bad.toml", b"[slam.grid]\nresolution = -1.0\n");
    let log = temp(&d, "one.log", b"FLASER 3 1 1 1 0 0 0 0 0 0 1 h 1\n");
    let (ok, err) = lislam(&["map", &log, "--config", &cfg, "-q", "-o", &out]);
    assert!(!ok && err.contains("resolution"), "{err}");
    let cfg = temp(&d, "typo.toml", b"[slam.grid]\nresolutoin = 0.05\n");
    let (ok, err) = lislam(&["map", &log, "--config", &cfg, "-q", "-o", &out]);
    assert!(!ok && err.contains("typo.toml"), "{err}");
}

#[test]
fn bad_trajectory_and_relations_name_the_line() {
    let d = temp_dir("bad-eval");
    let t = temp(&d, "t.tum", b"1.0 0 0 0 0 0 0 1\n2.0 1 0 0\n");
    let r = temp(&d, "r.rel", b"1 2 0 0 0 0 0 0\n");
    let (ok, err) = lislam(&["eval", "relations", "--trajectory", &t, "--relations", &r]);
    assert!(!ok && err.contains("t.tum:2"), "{err}");
}
