//! The browser view end to end: `lislam map --view` during a paced replay, checked by a
//! real headless Chromium (Playwright); `lislam view` of a finished run; `--html`.
//!
//! The browser test needs Debian `chromium` and npm `playwright-core` (installed by
//! `.ci/run`); in CI they must be there, elsewhere the test skips with a message.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

mod common;
use common::{lislam, temp_dir};

fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true")
}

fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if d.is_dir() {
        return Some(d);
    }
    assert!(!in_ci(), "CI=true but {} is missing", d.display());
    eprintln!("SKIPPED: {} not found", d.display());
    None
}

/// Starts lislam with a viewer on a free port; returns the child and the page's URL.
fn spawn_view(args: &[&str]) -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lislam"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let url = loop {
        let line = lines
            .next()
            .expect("lislam exited before printing the viewer's address")
            .unwrap();
        if let Some(u) = line.strip_prefix("viewer: ") {
            break u
                .split_whitespace()
                .next()
                .unwrap()
                .trim_end_matches(';')
                .to_string();
        }
    };
    // Keep draining stderr so that the child never blocks on it.
    std::thread::spawn(move || for _ in lines {});
    (child, url)
}

fn http_get(url: &str) -> String {
    let rest = url.strip_prefix("http://").unwrap();
    let (host, path) = rest.split_once('/').unwrap();
    let mut s = std::net::TcpStream::connect(host).unwrap();
    write!(
        s,
        "GET /{path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}

fn node_modules() -> Option<PathBuf> {
    let dir = std::env::var("LISLAM_NODE_MODULES")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(std::env::var("HOME").unwrap_or_default())
                .join(".cache/lislam-node/node_modules")
        });
    let ok = dir.join("playwright-core").is_dir() && Path::new("/usr/bin/chromium").exists();
    if ok {
        return Some(dir);
    }
    assert!(
        !in_ci(),
        "CI=true but chromium or playwright-core ({}) is missing",
        dir.display()
    );
    eprintln!(
        "SKIPPED: the browser test needs /usr/bin/chromium and playwright-core in {}",
        dir.display()
    );
    None
}

#[test]
fn a_headless_browser_sees_the_map_grow_during_a_replay() {
    let Some(d) = data_dir() else { return };
    let Some(modules) = node_modules() else {
        return;
    };
    let out = temp_dir("view-browser");
    let log = d.join("breezyslam-mines/exp1.dat");
    let (mut child, url) = spawn_view(&[
        "map",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--view",
        "127.0.0.1:0",
        "--realtime",
        "--speed",
        "4",
    ]);
    let page = http_get(&url);
    assert!(
        page.starts_with("HTTP/1.1 200") && page.contains("exp1.dat - lislam"),
        "{page}"
    );
    // No third-party address: the page works offline.
    assert!(
        !page.contains("https://") && !page.contains("cdn"),
        "the page must not load anything from elsewhere"
    );
    let shot = out.join("viewer.png");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/checkers/viewer_check.cjs");
    let result = Command::new("node")
        .arg(&script)
        .arg(&url)
        .arg(&shot)
        .env("NODE_PATH", &modules)
        .output()
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    let text = String::from_utf8_lossy(&result.stdout);
    assert!(
        result.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&result.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["errors"].as_array().unwrap().len(), 0, "{text}");
    // Measured on exp1.dat after ~130 scans: 23 tiles, 1,533 dark pixels at 900 x 700,
    // the pose moved 1.9 (m + rad) over 35 scans.
    assert!(v["later"]["tiles"].as_u64().unwrap() >= 8, "{text}");
    assert!(
        v["pixels"]["dark"].as_u64().unwrap() >= 400,
        "walls are missing: {text}"
    );
    assert!(
        v["pixels"]["light"].as_u64().unwrap() >= 10_000,
        "free space is missing: {text}"
    );
    assert!(
        v["moved"].as_f64().unwrap() > 0.2,
        "the pose did not move: {text}"
    );
    assert!(std::fs::metadata(&shot).unwrap().len() > 10_000);
}

#[test]
fn view_serves_a_finished_run_and_html_exports_one_page() {
    let Some(d) = data_dir() else { return };
    let out = temp_dir("view-finished");
    let report = out.join("report.html");
    let log = d.join("radish-corrected/seattle-corrected.log.gz");
    let (ok, stdout, err) = lislam(&[
        "map",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "-q",
        "--html",
        report.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("report.html"), "{stdout}");
    let html = std::fs::read_to_string(&report).unwrap();
    assert!(
        html.contains("data:image/png;base64,iVBORw0KGgo"),
        "the map is not inline"
    );
    assert!(
        html.contains("<polyline points=\"") && html.contains("241 scans"),
        "trajectory or summary missing"
    );
    assert!(
        !html.contains("src=\"http") && !html.contains("href=\"http"),
        "the page must be self-contained"
    );
    let (mut child, url) = spawn_view(&["view", out.to_str().unwrap(), "--view", "127.0.0.1:0"]);
    let page = http_get(&url);
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        page.starts_with("HTTP/1.1 200") && page.contains("<canvas id=\"map\">"),
        "{page}"
    );
    // A folder without a map is a clear error.
    let (ok, _, err) = lislam(&[
        "view",
        temp_dir("view-empty").to_str().unwrap(),
        "--view",
        "127.0.0.1:0",
    ]);
    assert!(!ok && err.contains("cannot load the map"), "{err}");
}

#[test]
fn a_busy_port_is_a_clear_error() {
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = busy.local_addr().unwrap().to_string();
    let out = temp_dir("view-busy");
    std::fs::write(out.join("map.yaml"), "image: map.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n").unwrap();
    std::fs::write(out.join("map.pgm"), b"P5\n2 2\n255\n\x00\xfe\xfe\xcd").unwrap();
    let (ok, _, err) = lislam(&["view", out.to_str().unwrap(), "--view", &addr]);
    assert!(!ok && err.contains("cannot listen on"), "{err}");
}

#[test]
fn live_mapping_serves_the_view_too() {
    let Some(d) = data_dir() else { return };
    let (mut emulator, addr) = common::emulator(&d.join("breezyslam-mines/exp1.dat"), &[]);
    let out = temp_dir("view-live");
    let (mut child, url) = spawn_view(&[
        "live",
        "--tcp",
        &addr,
        "-o",
        out.to_str().unwrap(),
        "--max-scans",
        "30",
        "-q",
        "--view",
        "127.0.0.1:0",
    ]);
    let page = http_get(&url);
    assert!(
        page.starts_with("HTTP/1.1 200") && page.contains(&format!("{addr} - lislam")),
        "{page}"
    );
    let status = child.wait().unwrap();
    let _ = emulator.kill();
    let _ = emulator.wait();
    assert!(status.success());
    assert!(out.join("map.pgm").is_file());
}
