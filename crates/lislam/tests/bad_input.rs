//! The CLI on bad input: clear errors naming the file, no panics.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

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

fn temp(name: &str, content: &[u8]) -> String {
    let d = std::env::temp_dir().join(format!("lislam-bad-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    std::fs::write(&p, content).unwrap();
    p.to_string_lossy().into_owned()
}

#[test]
fn empty_missing_and_foreign_files_fail_clearly() {
    let out = std::env::temp_dir().join(format!("lislam-bad-out-{}", std::process::id()));
    let out = out.to_string_lossy().into_owned();
    for (file, expect) in [
        (temp("empty.log", b""), "empty"),
        (
            temp("pic.png", b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR"),
            "not a recognised laser log",
        ),
        (
            temp("odom-only.log", b"ODOM 0 0 0 0 0 0 1 h 1\n"),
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
    let cfg = temp("bad.toml", b"[slam.grid]\nresolution = -1.0\n");
    let log = temp("one.log", b"FLASER 3 1 1 1 0 0 0 0 0 0 1 h 1\n");
    let (ok, err) = lislam(&[
        "map",
        &log,
        "--config",
        &cfg,
        "-q",
        "-o",
        "/tmp/lislam-bad-cfg",
    ]);
    assert!(!ok && err.contains("resolution"), "{err}");
    let cfg = temp("typo.toml", b"[slam.grid]\nresolutoin = 0.05\n");
    let (ok, err) = lislam(&[
        "map",
        &log,
        "--config",
        &cfg,
        "-q",
        "-o",
        "/tmp/lislam-bad-cfg",
    ]);
    assert!(!ok && err.contains("typo.toml"), "{err}");
}

#[test]
fn bad_trajectory_and_relations_name_the_line() {
    let t = temp("t.tum", b"1.0 0 0 0 0 0 0 1\n2.0 1 0 0\n");
    let r = temp("r.rel", b"1 2 0 0 0 0 0 0\n");
    let (ok, err) = lislam(&["eval", "relations", "--trajectory", &t, "--relations", &r]);
    assert!(!ok && err.contains("t.tum:2"), "{err}");
}
