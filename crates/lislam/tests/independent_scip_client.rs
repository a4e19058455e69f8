//! The SCIP 2.0 emulator read by a client lislam did not write: PyPI `hokuyolx`
//! (installed by `.ci/run`) connects over TCP, syncs time, reads VV/PP, takes a GD
//! scan and three MD scans; what it gets must equal what the emulator served, the
//! scans of exp1.dat in order.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::Command;

mod common;
use common::{emulator, emulator_on_pty, temp_dir};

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
    let (mut emu, addr) = emulator(&log, &["--connections", "1"]);
    let port = addr.trim_start_matches("127.0.0.1:").to_string();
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

/// MRPT's separately written Hokuyo driver (CHokuyoURG in `rawlog-grabber`, Debian
/// `mrpt-apps`) records from the emulator over `transport` (TCP, or the emulator's
/// pseudo-terminal standing in for the USB serial port); `rawlog-edit` exports what it
/// recorded, which must be exp1.dat's scans in order (ranges to its 1 mm export
/// precision, error codes as invalid).
fn mrpt_records_the_emulator(transport: &str) {
    let Some(log) = available() else { return };
    if Command::new("rawlog-grabber").arg("-h").output().is_err() {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true but rawlog-grabber is missing (.ci/run installs mrpt-apps)");
        }
        eprintln!("SKIPPED: rawlog-grabber not installed");
        return;
    }
    let d = temp_dir(&format!("mrpt-{transport}"));
    let (mut emu, link) = match transport {
        "tcp" => {
            let (emu, addr) = emulator(&log, &["--connections", "1"]);
            let port = addr.trim_start_matches("127.0.0.1:").to_string();
            (emu, format!("IP_DIR = 127.0.0.1\nPORT_DIR = {port}\n"))
        }
        _ => {
            // The emulator's own pseudo-terminal, as the USB unit's /dev/ttyACM0.
            let tty = d.join("ttyURG");
            let emu = emulator_on_pty(&tty, &["--log", log.to_str().unwrap()]);
            (emu, format!("COM_port_LIN = {}\n", tty.display()))
        }
    };
    let ini = d.join("grab.ini");
    std::fs::write(
        &ini,
        format!(
            "[global]\nrawlog_prefix = {}/dataset\ntime_between_launches = 300\n\
             use_sensory_frames = 0\nGRABBER_PERIOD_MS = 200\n\n[LASER]\ndriver = CHokuyoURG\n\
             process_rate = 90\n{link}sensorLabel = HOKUYO\n\
             pose_x = 0\npose_y = 0\npose_z = 0\npose_yaw = 0\npose_pitch = 0\npose_roll = 0\n",
            d.display()
        ),
    )
    .unwrap();
    // rawlog-grabber runs until a key is pressed: keep its stdin open for 4 s.
    let status = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "sleep 4 | timeout 20 rawlog-grabber {} > {}/grab.log 2>&1",
            ini.display(),
            d.display()
        ))
        .status()
        .unwrap();
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(status.success(), "rawlog-grabber failed");
    let rawlog = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "rawlog"))
        .expect("a .rawlog file");
    // Given by file name: rawlog-edit 2.5 joins an absolute input's folder to the output
    // name without a separator.
    let out = Command::new("rawlog-edit")
        .current_dir(&d)
        .args([
            "--export-2d-scans-txt",
            "-i",
            rawlog.file_name().unwrap().to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let txt = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.to_string_lossy().ends_with("_HOKUYO.txt"))
        .unwrap_or_else(|| {
            panic!(
                "no exported scans: {}",
                String::from_utf8_lossy(&out.stdout)
            )
        });
    let recorded: Vec<Vec<f64>> = std::fs::read_to_string(&txt)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('%'))
        .map(|l| {
            l.split_ascii_whitespace()
                .map(|v| v.parse().unwrap())
                .collect()
        })
        .collect();
    // Measured: about 40 scans over TCP and 13 over the pty in the 4 s.
    assert!(
        recorded.len() >= 5,
        "only {} scans recorded",
        recorded.len()
    );
    let text = std::fs::read_to_string(&log).unwrap();
    let served: Vec<Vec<f64>> = text
        .lines()
        .take(200)
        .map(|l| {
            l.split_ascii_whitespace()
                .skip(24)
                .take(682)
                .map(|v| v.parse().unwrap())
                .collect()
        })
        .collect();
    let agrees = |rec: &[f64], mm: &[f64]| {
        rec.len() == 1 + 2 * 682
            && (0..682).all(|i| {
                let (range, valid) = (rec[1 + i], rec[683 + i] != 0.0);
                if valid {
                    (range - mm[i] / 1000.0).abs() < 6e-4
                } else {
                    !(20.0..=5600.0).contains(&mm[i])
                }
            })
    };
    // The driver may discard a scan or two while it starts streaming (it does, now and
    // then, over the pty): what it records must be served scans, consecutive and in
    // order, from where it began.
    let start = (0..5)
        .find(|j| agrees(&recorded[0], &served[*j]))
        .unwrap_or_else(|| panic!("the first recorded scan is none of the first five served"));
    for (k, rec) in recorded.iter().enumerate() {
        assert!(
            agrees(rec, &served[start + k]),
            "recorded scan {k} is not served scan {}",
            start + k
        );
    }
}

#[test]
fn mrpt_rawlog_grabber_over_tcp() {
    mrpt_records_the_emulator("tcp");
}

#[test]
fn mrpt_rawlog_grabber_over_a_pseudo_terminal() {
    mrpt_records_the_emulator("pty");
}
