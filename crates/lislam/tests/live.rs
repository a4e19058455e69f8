//! `lislam live` against the SCIP emulator: a live run records a log that replays with
//! `lislam map` to the same trajectory; a dropped connection is survived; a missing
//! sensor is a clear error.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lislam_io::Trajectory;
use std::path::{Path, PathBuf};

mod common;
use common::{emulator, emulator_on_pty, emulator_with, lislam, number_after, temp_dir};

/// Runs `lislam live --tcp ADDR -o DIR --max-scans N -q EXTRA...`.
fn live(addr: &str, dir: &Path, scans: usize, extra: &[&str]) -> (bool, String, String) {
    let n = scans.to_string();
    let mut args = vec![
        "live",
        "--tcp",
        addr,
        "-o",
        dir.to_str().unwrap(),
        "--max-scans",
        &n,
        "-q",
    ];
    args.extend_from_slice(extra);
    lislam(&args)
}

fn exp1() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/breezyslam-mines/exp1.dat");
    if d.exists() {
        return Some(d);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true but {} is missing", d.display());
    }
    eprintln!("SKIPPED: {} not found", d.display());
    None
}

#[test]
fn live_recording_replays_to_the_same_trajectory() {
    let Some(log) = exp1() else { return };
    let (mut emu, addr) = emulator(&log, &["--connections", "2"]);
    let d = temp_dir("live");
    let rec = d.join("rec.log");
    // The sensor as `lislam sensor info` sees it.
    let (ok, info, err) = lislam(&["sensor", "info", "--tcp", &addr]);
    assert!(ok, "{err}");
    assert!(
        info.contains("AMIN: 44") && info.contains("682 beams"),
        "{info}"
    );
    let (ok, s, err) = live(
        &addr,
        &d,
        40,
        &[
            "--record",
            rec.to_str().unwrap(),
            "--corrected-log",
            "--pose-graph",
        ],
    );
    let _ = emu.wait();
    assert!(ok, "{err}");
    assert!(s.contains("40 scans") && s.contains("rejected 0"), "{s}");
    // The recording's scans at the live trajectory's poses, one line each.
    let corrected = std::fs::read_to_string(d.join("corrected.log")).unwrap();
    assert_eq!(
        corrected
            .lines()
            .filter(|l| l.starts_with("ROBOTLASER1 "))
            .count(),
        40
    );
    // And the pose graph, its first node the first scan's, held fixed.
    let graph = std::fs::read_to_string(d.join("pose_graph.g2o")).unwrap();
    assert!(
        graph.contains("# vertex 0: node, scan 0 ") && graph.contains("\nFIX 0\n"),
        "{graph}"
    );
    let replay = d.join("replay");
    let (ok, s, err) = lislam(&[
        "map",
        rec.to_str().unwrap(),
        "-o",
        replay.to_str().unwrap(),
        "-q",
    ]);
    assert!(ok && s.contains("40 scans"), "{s}{err}");
    assert_eq!(
        std::fs::read_to_string(d.join("trajectory.tum")).unwrap(),
        std::fs::read_to_string(replay.join("trajectory.tum")).unwrap(),
        "the recording replays to the live trajectory"
    );
    assert_eq!(
        std::fs::read(d.join("map.pgm")).unwrap(),
        std::fs::read(replay.join("map.pgm")).unwrap()
    );
}

#[test]
fn dropped_connections_and_bad_checksums_are_survived() {
    let Some(log) = exp1() else { return };
    let (mut emu, addr) = emulator(
        &log,
        &[
            "--connections",
            "3",
            "--drop-after",
            "15",
            "--bad-checksum-every",
            "5",
        ],
    );
    let d = temp_dir("live-faults");
    let (ok, s, err) = live(&addr, &d, 20, &[]);
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(ok, "{err}");
    assert!(err.contains("reconnecting"), "{err}");
    // Usually one reconnect; two when the close races the last scans in flight.
    assert!(
        s.contains("20 scans") && number_after(&s, "(checksum),") >= 1.0,
        "{s}"
    );
    // Every fifth streamed scan was corrupted and dropped: 3 of the first connection's
    // 15 (12 kept), and at least 1 of those the second needed for the other 8.
    assert!(number_after(&s, "s/s),") >= 4.0, "{s}");
    assert!(d.join("map.pgm").exists());
}

#[test]
fn a_missing_sensor_is_a_clear_error() {
    let d = temp_dir("live-none");
    let (ok, _, err) = lislam(&[
        "live",
        "--tcp",
        "127.0.0.1:1",
        "-o",
        d.to_str().unwrap(),
        "-q",
    ]);
    assert!(
        !ok && err.contains("cannot connect to 127.0.0.1:1") && err.contains("powered"),
        "{err}"
    );
}

#[test]
fn serial_path_through_a_pseudo_terminal() {
    let Some(log) = exp1() else { return };
    let d = temp_dir("live-pty");
    // The emulator's own pseudo-terminal plays the USB port.
    let tty = d.join("ttyURG");
    let mut emu = emulator_on_pty(&tty, &["--log", log.to_str().unwrap()]);
    let (ok, s, err) = lislam(&[
        "live",
        "--device",
        tty.to_str().unwrap(),
        "-o",
        d.to_str().unwrap(),
        "--max-scans",
        "20",
        "-q",
    ]);
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(ok, "{err}");
    assert!(s.contains("20 scans") && s.contains("rejected 0"), "{s}");
    // And a device that is not there says so.
    let (ok, _, err) = lislam(&[
        "live",
        "--device",
        "/dev/ttyNOPE",
        "-o",
        d.to_str().unwrap(),
        "-q",
    ]);
    assert!(!ok && err.contains("no such device"), "{err}");
}

#[test]
fn a_device_without_permission_says_what_to_do() {
    let d = temp_dir("live-perm");
    // A scratch folder is its owner's alone: open it, so that only the device is shut.
    let open = <std::fs::Permissions as std::os::unix::fs::PermissionsExt>::from_mode(0o755);
    std::fs::set_permissions(&*d, open).unwrap();
    let dev = d.join("ttyACM0");
    std::fs::write(&dev, b"").unwrap();
    std::process::Command::new("chmod")
        .args(["000", dev.to_str().unwrap()])
        .status()
        .unwrap();
    // Not in the scratch folder, which only its owner may enter: the run may be nobody's.
    let out = std::env::temp_dir().join(format!("lislam-perm-{}", std::process::id()));
    let bin = env!("CARGO_BIN_EXE_lislam");
    let args = [
        "live",
        "--device",
        dev.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "-q",
    ];
    let root = std::process::Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| o.stdout.starts_with(b"0\n"));
    // Root opens anything: run as nobody to see what a user not in `dialout` sees.
    let run = if root {
        std::process::Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups", bin])
            .args(args)
            .output()
    } else {
        std::process::Command::new(bin).args(args).output()
    };
    let _ = std::fs::remove_dir_all(&out);
    let Ok(run) = run else {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("CI=true but setpriv (util-linux) is missing");
        }
        eprintln!("SKIPPED: cannot drop root without setpriv");
        return;
    };
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        !run.status.success() && err.contains("permission denied") && err.contains("dialout"),
        "{err}"
    );
}

/// Maps the first `scans` scans of the simulated walk live (the emulator serving the
/// simulator, seed 1) with `extra` options; returns the summary and the RMSE (m)
/// against the simulator's truth.
fn live_walk(name: &str, scans: usize, extra: &[&str]) -> (String, f64) {
    let (mut emu, addr) = emulator_with(&["--connections", "1", "--scenario", "walk"]);
    let d = temp_dir(name);
    let (ok, s, err) = live(&addr, &d, scans, extra);
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(ok && s.contains(&format!("{scans} scans")), "{s}{err}");
    let sim = d.join("sim");
    let (ok, _, err) = lislam(&[
        "sim",
        "--scenario",
        "walk",
        "--seed",
        "1",
        "-o",
        sim.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let truth: String = std::fs::read_to_string(sim.join("truth.tum"))
        .unwrap()
        .lines()
        .take(scans)
        .map(|l| format!("{l}\n"))
        .collect();
    let truth_path = d.join("truth.tum");
    std::fs::write(&truth_path, truth).unwrap();
    let (ok, p, err) = lislam(&[
        "eval",
        "pose",
        "--trajectory",
        d.join("trajectory.tum").to_str().unwrap(),
        "--truth",
        truth_path.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let rmse = number_after(&p, "RMSE");
    (s, rmse)
}

#[test]
fn live_mapping_of_the_simulated_walk_tracks_the_truth() {
    // The frontend alone (the paper's system); global SLAM, the default, is the test
    // after the next.
    let (s, rmse) = live_walk("live-sim", 150, &["--no-loop-closure"]);
    assert!(s.contains("rejected 0"), "{s}");
    // Measured: RMSE 0.023 m over the first 150 scans, as mapping the walk from its log.
    assert!(rmse < 0.035, "{rmse}");
}

#[test]
fn polled_and_two_character_acquisition() {
    let Some(log) = exp1() else { return };
    for mode in ["gd", "gs", "ms"] {
        let (mut emu, addr) = emulator(&log, &["--connections", "1"]);
        let d = temp_dir(&format!("live-{mode}"));
        let (ok, s, err) = live(&addr, &d, 15, &["--mode", mode]);
        let _ = emu.kill();
        let _ = emu.wait();
        assert!(ok, "{mode}: {err}");
        assert!(
            s.contains("15 scans") && s.contains("rejected 0"),
            "{mode}: {s}"
        );
    }
}

#[test]
fn live_global_slam_optimises_in_the_background() {
    // Global SLAM is the default.
    let (s, rmse) = live_walk("live-lc", 200, &[]);
    assert!(s.contains("loop closure:"), "{s}");
    // Measured: RMSE 0.0439 m (0.0449 m with a finished submap's searches made at
    // once), as mapping the same 200 scans offline with loop
    // closure (`lislam map --loop-closure --max-scans 200`; the background optimiser
    // itself is tested in lislam-core). The frontend alone scores 0.022 m, and 60-node
    // submaps did 0.023 m: 30-node ones drift 6 cm from the start over these 20 s
    // before any loop can close (after alignment they score better, 0.019 against
    // 0.021 m), the price of the submap size that does best on the benchmark logs.
    assert!(rmse < 0.05, "{rmse}");
}

/// exp1.dat with its stamps rounded to whole milliseconds, SCIP's resolution: the log
/// the emulator can serve exactly.
fn exp1_in_milliseconds(log: &Path, d: &Path) -> PathBuf {
    let text = std::fs::read_to_string(log).unwrap();
    let out: String = text
        .lines()
        .map(|l| {
            let (us, rest) = l.split_once(' ').unwrap();
            let ms = (us.parse::<i64>().unwrap() + 500) / 1000;
            format!("{} {rest}\n", ms * 1000)
        })
        .collect();
    let p = d.join("exp1-ms.dat");
    std::fs::write(&p, out).unwrap();
    p
}

fn tum(path: &Path) -> Trajectory {
    Trajectory::parse_tum(&std::fs::read_to_string(path).unwrap(), path).unwrap()
}

/// Seconds between consecutive stamps.
fn intervals(t: &Trajectory) -> Vec<f64> {
    t.stamps
        .windows(2)
        .map(|w| w[1].seconds_since(w[0]))
        .collect()
}

#[test]
fn live_mapping_equals_offline_mapping_of_the_served_log() {
    let Some(exp1) = exp1() else { return };
    let d = temp_dir("live-equal");
    let log = exp1_in_milliseconds(&exp1, &d);
    let offline = d.join("offline");
    // The frontend alone: live, global SLAM optimises in the background, and its
    // results land a few scans later than an offline run's, which optimises in line.
    let (ok, s, err) = lislam(&[
        "map",
        log.to_str().unwrap(),
        "--no-odometry",
        "--no-loop-closure",
        "-o",
        offline.to_str().unwrap(),
        "-q",
    ]);
    assert!(ok, "{s}{err}");
    // "N scans in ...".
    let scans: usize = s.split_whitespace().next().unwrap().parse().unwrap();
    // Ten times real time: the unit's clock runs as fast, and the scans are stamped by
    // it, so the mapping sees the log's own intervals.
    let (mut emu, addr) = emulator(&log, &["--connections", "1", "--speed", "10"]);
    let online = d.join("live");
    // The mount is where exp1.dat's robot carries its URG (the .dat reader's default).
    let extra = [
        "--clock",
        "sensor",
        "--mount",
        "0.145,0,0",
        "--no-loop-closure",
    ];
    let (ok, s, err) = live(&addr, &online, scans, &extra);
    let _ = emu.wait();
    assert!(ok, "{err}");
    assert!(s.contains(&format!("{scans} scans")), "{s}");
    assert!(s.contains(" 0 dropped"), "{s}");
    // The gaps the log itself has (intervals of two or more turns) are what is missed.
    let gaps: f64 = intervals(&tum(&offline.join("trajectory.tum")))
        .iter()
        .map(|dt| (dt / 0.1).round() - 1.0)
        .filter(|g| *g > 0.0)
        .sum();
    assert_eq!(number_after(&s, "(checksum),"), gaps, "{s}");
    let (a, b) = (
        tum(&online.join("trajectory.tum")),
        tum(&offline.join("trajectory.tum")),
    );
    assert_eq!(a.len(), b.len());
    for (k, (l, o)) in a.poses.iter().zip(&b.poses).enumerate() {
        assert_eq!(l, o, "pose {k} differs");
    }
    for (k, (dl, dof)) in intervals(&a).iter().zip(intervals(&b)).enumerate() {
        assert!((dl - dof).abs() < 1e-6, "interval {}: {dl} vs {dof}", k + 1);
    }
    assert_eq!(
        std::fs::read(online.join("map.pgm")).unwrap(),
        std::fs::read(offline.join("map.pgm")).unwrap(),
        "the live map is the offline map"
    );
}

#[test]
fn a_stalled_sensor_is_reconnected() {
    let Some(log) = exp1() else { return };
    let (mut emu, addr) = emulator(&log, &["--connections", "2", "--stall-after", "8"]);
    let d = temp_dir("live-stall");
    let (ok, s, err) = live(&addr, &d, 12, &[]);
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(ok, "{err}");
    assert!(
        err.contains("no reply") && err.contains("reconnecting"),
        "{err}"
    );
    assert!(s.contains("12 scans") && s.contains("1 reconnects"), "{s}");
}

#[test]
fn units_booted_in_scip_1_1() {
    let Some(log) = exp1() else { return };
    let (mut emu, addr) = emulator(&log, &["--connections", "1", "--boot", "scip1.1"]);
    let d = temp_dir("live-scip11");
    let (ok, s, err) = live(&addr, &d, 5, &[]);
    let _ = emu.wait();
    assert!(ok && s.contains("5 scans"), "{s}{err}");
    let (mut emu, addr) = emulator(&log, &["--connections", "1", "--boot", "scip1.1-only"]);
    let (ok, _, err) = lislam(&["sensor", "info", "--tcp", &addr]);
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(
        !ok && err.contains("only SCIP 1.1") && err.contains("firmware"),
        "{err}"
    );
}

#[test]
fn forty_hertz_for_two_emulated_minutes_across_the_clock_wrap_without_a_lost_scan() {
    // A UTM-30LX in the simulated room at eight times real time (320 scans/s), its
    // 24-bit clock wrapping (at 16777.216 s) seven seconds in.
    let (mut emu, addr) = emulator_with(&[
        "--connections",
        "1",
        "--scenario",
        "room",
        "--minutes",
        "2",
        "--model",
        "utm30lx",
        "--speed",
        "8",
        "--uptime",
        "16770",
    ]);
    let d = temp_dir("live-40hz");
    let (ok, s, err) = live(&addr, &d, 4800, &["--clock", "sensor"]);
    let _ = emu.kill();
    let _ = emu.wait();
    assert!(ok, "{err}");
    assert!(
        s.contains("4800 scans") && s.contains(" 0 dropped") && s.contains(" 0 missed"),
        "{s}"
    );
    assert!(s.contains("rejected 0"), "{s}");
    // Every scan placed, one in four drawn into the map (`[slam.submaps] draw_period`
    // 0.1 s over 25 ms), the first five before the period is known.
    let (drawn, not_drawn) = (number_after(&s, "merged "), number_after(&s, "(and "));
    assert_eq!(drawn + not_drawn, 4800.0, "{s}");
    assert!((drawn - 4800.0 / 4.0).abs() <= 5.0, "{s}");
    // Stamped by the unit's clock, unwrapped: 25 ms apart throughout.
    for (k, dt) in intervals(&tum(&d.join("trajectory.tum")))
        .iter()
        .enumerate()
    {
        assert!((dt - 0.025).abs() < 1.5e-3, "interval {}: {dt} s", k + 1);
    }
}

#[test]
fn a_device_that_is_not_a_urg_is_named() {
    // A server that answers every line like a web server would.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap().to_string();
    std::thread::spawn(move || {
        use std::io::{Read, Write};
        if let Ok((mut s, _)) = listener.accept() {
            let mut buf = [0u8; 256];
            while let Ok(n) = s.read(&mut buf) {
                if n == 0 || s.write_all(b"HTTP/1.1 400 Bad Request\r\n\r\n").is_err() {
                    break;
                }
            }
        }
    });
    let (ok, _, err) = lislam(&["sensor", "info", "--tcp", &addr]);
    assert!(
        !ok && err.contains("handshake failed") && err.contains("SCIP 2.0"),
        "{err}"
    );
}
