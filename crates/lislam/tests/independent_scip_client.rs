//! The SCIP 2.0 emulator read by a client lislam did not write: PyPI `hokuyolx`
//! (installed by `.ci/run`) connects over TCP, syncs time, reads VV/PP, takes a GD
//! scan and three MD scans; what it gets must equal what the emulator served, the
//! scans of exp1.dat in order.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};

fn available() -> Option<std::path::PathBuf> {
    let data = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/breezyslam-mines/exp1.dat");
    let ci = std::env::var("CI").is_ok_and(|v| v == "true");
    let hokuyolx = Command::new("python3")
        .args(["-c", "import hokuyolx"])
        .status()
        .is_ok_and(|s| s.success());
    match (data.exists(), hokuyolx) {
        (true, true) => Some(data),
        _ if ci => panic!("CI=true but exp1.dat or python3's hokuyolx is missing"),
        _ => {
            eprintln!("SKIPPED: needs ../shared/data and python3 with hokuyolx");
            None
        }
    }
}

#[test]
fn hokuyolx_reads_what_the_emulator_serves() {
    let Some(log) = available() else { return };
    let mut emu = Command::new(env!("CARGO_BIN_EXE_lislam"))
        .args([
            "sensor",
            "emulate",
            "--tcp",
            "127.0.0.1:0",
            "--connections",
            "1",
            "--log",
            log.to_str().unwrap(),
        ])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(emu.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let port = first
        .split_ascii_whitespace()
        .find_map(|t| t.strip_prefix("127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {first:?}"))
        .to_string();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/checkers/hokuyolx_client.py");
    let out = Command::new("timeout")
        .args(["60", "python3", script.to_str().unwrap(), &port, "3"])
        .output()
        .unwrap();
    let _ = emu.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = String::from_utf8(out.stdout).unwrap();
    // The log's own millimetre values, scan by scan.
    let text = std::fs::read_to_string(&log).unwrap();
    let scans: Vec<String> = text
        .lines()
        .take(4)
        .map(|l| {
            let v: Vec<&str> = l.split_ascii_whitespace().skip(24).take(682).collect();
            format!("[{}]", v.join(", "))
        })
        .collect();
    assert!(json.contains(r#""PROT": "SCIP 2.0""#), "{json}");
    assert!(
        json.contains(r#""AMIN": 44"#) && json.contains(r#""AMAX": 725"#),
        "{json}"
    );
    assert!(
        json.contains(&format!(r#""single": {}"#, scans[0])),
        "GD scan differs"
    );
    let streamed = format!(r#""streamed": [{}, {}, {}]"#, scans[1], scans[2], scans[3]);
    assert!(json.contains(&streamed), "MD scans differ");
}
