//! The simulator, the demo and the paper's experiments, end to end through the binary.
//! Thresholds are measured values with a margin (the README's "Measured" section has the
//! commands).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use lislam_io::Trajectory;
use std::path::PathBuf;

mod common;
use common::{lislam, number_after, number_before, temp_dir};

#[test]
fn demo_maps_the_walk_and_reports_against_truth() {
    let out = temp_dir("demo");
    let (ok, s, err) = lislam(&["demo", "-q", "-o", out.to_str().unwrap()]);
    assert!(ok, "{err}");
    // Measured (seed 1): RMSE 0.022 m, max 0.068 m, thickness 1.31 cells, precision
    // 0.968, recall 0.668, no spurious cells.
    assert!(number_after(&s, "RMSE") < 0.028, "{s}");
    assert!(number_after(&s, "wall thickness") < 1.45, "{s}");
    assert!(number_after(&s, "precision") > 0.94, "{s}");
    assert!(number_after(&s, "recall") > 0.6, "{s}");
    assert!(number_before(&s, " spurious") <= 3.0, "{s}");
    for f in [
        "map.png",
        "map.pgm",
        "map.yaml",
        "trajectory.tum",
        "truth.tum",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
}

#[test]
fn simulated_logs_are_seeded_and_mappable() {
    let a = temp_dir("sim-a");
    let b = temp_dir("sim-b");
    let c = temp_dir("sim-c");
    for (dir, seed) in [(&a, "3"), (&b, "3"), (&c, "4")] {
        let (ok, _, err) = lislam(&[
            "sim",
            "--scenario",
            "walk",
            "--seed",
            seed,
            "-o",
            dir.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
    }
    let read = |d: &std::path::Path| std::fs::read(d.join("scans.log")).unwrap();
    assert_eq!(read(&a), read(&b), "same seed, same log");
    assert_ne!(read(&a), read(&c), "another seed, another log");
    // The log maps, and the metrics commands read the outputs. The frontend alone,
    // whose figure is checked: loop closure, the default, tracks this 22 s walk less
    // closely (RMSE 0.045 m for seed 1; see `live_global_slam_optimises_in_the_background`).
    let m = a.join("map");
    let (ok, s, err) = lislam(&[
        "map",
        a.join("scans.log").to_str().unwrap(),
        "-o",
        m.to_str().unwrap(),
        "-q",
        "--no-loop-closure",
    ]);
    assert!(ok && s.contains("rejected 0"), "{s}{err}");
    // The worst latency a live sensor would have seen: some time, within the run's.
    let slowest = number_after(&s, "slowest scan");
    assert!(
        slowest > 0.0 && slowest <= 1e3 * number_after(&s, "scans in"),
        "{s}"
    );
    let (ok, p, err) = lislam(&[
        "eval",
        "pose",
        "--trajectory",
        m.join("trajectory.tum").to_str().unwrap(),
        "--truth",
        a.join("truth.tum").to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    // Measured (seed 3 and 1 alike): RMSE about 0.02 m.
    assert!(number_after(&p, "RMSE") < 0.035, "{p}");
    let (ok, q, err) = lislam(&[
        "eval",
        "map",
        "--map",
        m.join("map.yaml").to_str().unwrap(),
        "--world",
        a.join("world.yaml").to_str().unwrap(),
        "--truth",
        a.join("truth.tum").to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(number_after(&q, "precision") > 0.9, "{q}");
    assert!(number_after(&q, "wall thickness") < 1.7, "{q}");
}

#[test]
fn the_debug_log_traces_every_scan() {
    let d = temp_dir("trace");
    let (ok, _, err) = lislam(&["sim", "--scenario", "walk", "-o", d.to_str().unwrap()]);
    assert!(ok, "{err}");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_lislam"))
        .args(["map", "-q", "--max-scans", "40", "-o"])
        .arg(d.join("map"))
        .arg(d.join("scans.log"))
        .env("LISLAM_LOG", "lislam=debug")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let scans: Vec<&str> = err.lines().filter(|l| l.contains(" scan line=")).collect();
    assert_eq!(scans.len(), 40, "{err}");
    // Plain text when written to a file, each line naming the log line and the outcome.
    assert!(!err.contains('\u{1b}'), "{err}");
    assert!(scans[0].contains("status=First"), "{}", scans[0]);
    assert!(
        scans[1..]
            .iter()
            .all(|l| l.contains("status=Inserted") && l.contains("quality=")),
        "{err}"
    );
}

#[test]
fn simulates_a_map_server_floor_plan() {
    // The world written by one simulation is a map_server map: simulate inside it.
    let a = temp_dir("plan-src");
    let (ok, _, err) = lislam(&[
        "sim",
        "--scenario",
        "room",
        "--minutes",
        "0.05",
        "-o",
        a.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let b = temp_dir("plan");
    let world = a.join("world.yaml");
    let (ok, s, err) = lislam(&[
        "sim",
        "--world",
        world.to_str().unwrap(),
        "--path=-1.0,0.0;1.5,0.0;1.5,-0.9",
        "--sensor",
        "utm30lx",
        "-o",
        b.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    assert!(s.contains("scans"), "{s}");
    let m = b.join("map");
    let (ok, s, err) = lislam(&[
        "map",
        b.join("scans.log").to_str().unwrap(),
        "-o",
        m.to_str().unwrap(),
        "-q",
    ]);
    assert!(ok && s.contains("rejected 0"), "{s}{err}");
    // The path of a recorded trajectory: the first simulation's truth, walked again
    // through waypoints 0.3 m apart, ends where it ended.
    let c = temp_dir("plan-again");
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        world.to_str().unwrap(),
        "--path-from",
        b.join("truth.tum").to_str().unwrap(),
        "--waypoint-spacing",
        "0.3",
        "-o",
        c.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let end = |dir: &std::path::Path| {
        let p = dir.join("truth.tum");
        let t = Trajectory::parse_tum(&std::fs::read_to_string(&p).unwrap(), &p).unwrap();
        t.poses.last().unwrap().translation()
    };
    let (e0, e1) = (end(&b), end(&c));
    assert!(e0.distance(e1) < 0.3, "{e0:?} against {e1:?}");
    // A trajectory that stays in one place gives no path.
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        world.to_str().unwrap(),
        "--path-from",
        a.join("truth.tum").to_str().unwrap(),
        "-o",
        c.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("moves less than"), "{err}");
    // A path through a wall is refused.
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        world.to_str().unwrap(),
        "--path",
        "0,0;5,0",
        "-o",
        b.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("free space"), "{err}");
}

#[test]
fn bad_simulator_input_is_reported() {
    let d = temp_dir("bad");
    let y = d.join("w.yaml");
    std::fs::write(&y, "image: w.pgm\norigin: [0, 0, 0]\n").unwrap();
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        y.to_str().unwrap(),
        "--path",
        "0,0;1,0",
        "-o",
        d.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("resolution"), "{err}");
    std::fs::write(&y, "image: w.png\nresolution: 0.05\norigin: [0, 0, 0]\n").unwrap();
    std::fs::write(d.join("w.png"), b"\x89PNG\r\n\x1a\n").unwrap();
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        y.to_str().unwrap(),
        "--path",
        "0,0;1,0",
        "-o",
        d.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("PGM"), "{err}");
    let s = d.join("s.toml");
    std::fs::write(&s, "range_max = -1.0\n").unwrap();
    let (ok, _, err) = lislam(&[
        "sim",
        "--sensor-config",
        s.to_str().unwrap(),
        "-o",
        d.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("range_max"), "{err}");
    std::fs::write(&s, "rnage_max = 4.0\n").unwrap();
    let (ok, _, err) = lislam(&[
        "sim",
        "--sensor-config",
        s.to_str().unwrap(),
        "-o",
        d.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("unknown sensor parameter"), "{err}");
}

/// One row of `lislam paper`'s table: (x std, y std, theta mean, theta std, thickness,
/// precision, spurious).
fn row(table: &str, experiment: &str, updater: &str) -> Vec<f64> {
    let line = table
        .lines()
        .find(|l| l.starts_with(experiment) && l.contains(updater))
        .unwrap_or_else(|| panic!("no row {experiment} {updater} in {table}"));
    let rest = &line[line.find(updater).unwrap() + updater.len()..];
    let t: Vec<&str> = rest.split_ascii_whitespace().collect();
    let f = |s: &str| s.parse::<f64>().unwrap();
    // x: mean +- std, y: mean +- std, theta: mean +- std, thick, prec, recall, spur
    vec![
        f(t[2]),
        f(t[5]),
        f(t[6]),
        f(t[8]),
        f(t[9]),
        f(t[10]),
        f(t[12]),
    ]
}

#[test]
fn short_paper_experiments_favour_lateral_inhibition() {
    let out = temp_dir("paper");
    let (ok, table, err) = lislam(&[
        "paper",
        "--minutes",
        "0.5",
        "-q",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    // Experiment 1, 30 s, seed 1. Measured with lateral inhibition: theta std 1.6e-3,
    // thickness 1.29; log-odds thickness 2.95 and 205 spurious cells.
    let li = row(&table, "1 fixed", "lateral-inhibition");
    let lo = row(&table, "1 fixed", "log-odds");
    assert!(li[3] < 2.0e-3, "{table}");
    assert!(li[4] < 1.45 && li[4] < lo[4], "{table}");
    assert!(li[6] < lo[6], "{table}");
    // Experiment 2: measured thickness 1.31 (LI) vs 2.69 (log-odds).
    let li = row(&table, "2 room", "lateral-inhibition");
    let lo = row(&table, "2 room", "log-odds");
    assert!(li[4] < 1.45 && li[4] < lo[4], "{table}");
    // Experiment 3: measured x std 4.3e-3, y std 5.4e-3 m (the paper: 2.5e-3, 6.2e-3).
    let li = row(&table, "3 trees", "lateral-inhibition");
    assert!(li[0] < 5e-3 && li[1] < 6.2e-3, "{table}");
    for f in ["table.txt", "fig4-maps.png", "fig-over-time.svg"] {
        assert!(out.join(f).exists(), "{f}");
    }
}

/// A map_server floor plan of a corridor 3 m wide and `length` m long from x = 1 m,
/// with a door 1 m wide and 0.5 m deep at each of `doors` (north side?, x), at 5 cm
/// cells (written by hand: P5).
fn corridor_world(dir: &std::path::Path, length: f64, doors: &[(bool, f64)]) -> PathBuf {
    let res = 0.05;
    let (w, h) = (((length + 6.0) / res) as usize, (10.0 / res) as usize);
    let mut cells = vec![0u8; w * h];
    let mut free = |x0: f64, y0: f64, x1: f64, y1: f64| {
        for row in
            ((h as f64 - y1 / res).round() as usize)..((h as f64 - y0 / res).round() as usize)
        {
            for col in ((x0 / res).round() as usize)..((x1 / res).round() as usize) {
                if let Some(c) = cells.get_mut(row * w + col) {
                    *c = 254;
                }
            }
        }
    };
    free(1.0, 3.5, length + 1.0, 6.5);
    for &(north, x) in doors {
        if north {
            free(x, 6.5, x + 1.0, 7.0);
        } else {
            free(x, 3.0, x + 1.0, 3.5);
        }
    }
    write_map_server(dir, "corridor", w, h, &cells, res, [0.0, 0.0])
}

/// Writes `NAME.pgm` (P5, rows from the top) and `NAME.yaml` (map_server) into `dir`,
/// and returns the YAML's path.
fn write_map_server(
    dir: &std::path::Path,
    name: &str,
    w: usize,
    h: usize,
    cells: &[u8],
    resolution: f64,
    origin: [f64; 2],
) -> PathBuf {
    let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
    pgm.extend_from_slice(cells);
    std::fs::write(dir.join(format!("{name}.pgm")), pgm).unwrap();
    let yaml = dir.join(format!("{name}.yaml"));
    let [x, y] = origin;
    std::fs::write(
        &yaml,
        format!(
            "image: {name}.pgm\nresolution: {resolution}\norigin: [{x}, {y}, 0.0]\n\
             negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
        ),
    )
    .unwrap();
    yaml
}

/// Simulates a UTM-30LX (40 Hz) walked at 0.5 m/s along y = 5 m from x = 3 m to `end`
/// in the corridor, maps it both ways (with `extra` options) and returns, per mode,
/// the distance walked as mapped, the distance walked and the ATE.
fn walk_a_corridor(
    name: &str,
    length: f64,
    end: f64,
    doors: &[(bool, f64)],
    extra: &[&str],
) -> Vec<(f64, f64, f64)> {
    let d = temp_dir(name);
    let world = corridor_world(&d, length, doors);
    let path = format!("3,5;{end},5");
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        world.to_str().unwrap(),
        "--path",
        &path,
        "--sensor",
        "utm30lx",
        "--odometry-drift",
        "0.01",
        "-o",
        d.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    // How far along the corridor (x) a trajectory went, first pose to last.
    let along = |p: PathBuf| -> f64 {
        let t = Trajectory::parse_tum(&std::fs::read_to_string(&p).unwrap(), &p).unwrap();
        t.poses.last().unwrap().x - t.poses.first().unwrap().x
    };
    let truth = along(d.join("truth.tum"));
    ["--no-loop-closure", "--loop-closure"]
        .iter()
        .map(|mode| {
            let mut args = vec![*mode];
            args.extend_from_slice(extra);
            let (trajectory, ate, _) = map_against_truth(&d, mode.trim_start_matches('-'), &args);
            (along(trajectory), truth, ate)
        })
        .collect()
}

/// Maps `d/scans.log` with `args` into `d/name` and scores it against `d/truth.tum`
/// (both as `lislam sim` writes them): the trajectory written, its ATE (m) and the
/// run's summary.
fn map_against_truth(d: &std::path::Path, name: &str, args: &[&str]) -> (PathBuf, f64, String) {
    let m = d.join(name);
    let log = d.join("scans.log");
    let mut all = vec![
        "map",
        log.to_str().unwrap(),
        "-o",
        m.to_str().unwrap(),
        "-q",
    ];
    all.extend_from_slice(args);
    let (ok, summary, err) = lislam(&all);
    assert!(ok, "{summary}{err}");
    let trajectory = m.join("trajectory.tum");
    let (ok, s, err) = lislam(&[
        "eval",
        "reference",
        "--trajectory",
        trajectory.to_str().unwrap(),
        "--reference",
        d.join("truth.tum").to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    (trajectory, number_after(&s, "RMSE"), summary)
}

/// A scan every 1.25 cm: far along a corridor the map's walls are blobs a beam's
/// spacing apart, and each scan was pulled back to where the last was drawn. With a
/// door every 8 m, before the gradient across surfaces (`[slam.matcher]
/// across_surfaces_within`) the frontend went 20.3 m of the 57 m (ATE 12.1 m), with
/// loop closure 19.2 m; with it, 56.9 m both ways (ATE 5.9 and 6.9 mm; 5.5 and 7.1 mm
/// with it at sparse points only); drawing every fourth scan (`[slam.submaps]
/// draw_period`), 57.0 m both ways (ATE 5.1 and 5.5 mm).
#[test]
fn a_fast_scanner_walks_the_length_of_a_corridor() {
    for (walked, truth, ate) in walk_a_corridor("corridor", 60.0, 60.0, &doors_every_8_m(), &[]) {
        assert!(
            (walked - truth).abs() < 0.01 * truth,
            "{walked} of {truth} m"
        );
        assert!(ate < 0.05, "ATE {ate} m");
    }
}

/// Seven doors 8 m apart from x = 5 m, on alternate sides.
fn doors_every_8_m() -> Vec<(bool, f64)> {
    (0..7)
        .map(|k| (k % 2 == 0, 5.0 + 8.0 * f64::from(k)))
        .collect()
}

/// The same walk without odometry, as a hand-held scanner is carried. A
/// constant-velocity guess over 25 ms is as good as odometry for how the match treats
/// the map near the last scan drawn (`[slam.motion] constant_velocity_trusted_below`),
/// and a 40 Hz scanner draws every fourth scan (`[slam.submaps] draw_period`). Without
/// either the frontend went 27.7 m of the 57 m (ATE 9.6 m); with the first alone
/// 56.8 m (ATE 34 mm), with the second alone 56.8 m (ATE 12 mm), each turned off by
/// `--config`; with both, 57.0 m both ways (ATE 10.7 and 7.7 mm).
#[test]
fn a_fast_scanner_walks_a_corridor_without_odometry() {
    let doors = doors_every_8_m();
    for (walked, truth, ate) in walk_a_corridor(
        "corridor-no-odometry",
        60.0,
        60.0,
        &doors,
        &["--no-odometry"],
    ) {
        assert!(
            (walked - truth).abs() < 0.01 * truth,
            "{walked} of {truth} m"
        );
        assert!(ate < 0.05, "ATE {ate} m");
    }
}

/// Doors 6-14 m apart, and a longer walk. Before the gradient across surfaces the
/// frontend went 10.8 m of the 97 m (ATE 26.6 m), loop closure 10.7 m; with it at
/// sparse points only, 83.1 m (ATE 3.75 m) and 84.2 m (3.40 m); at every point with a
/// surface, the sparse without one left out, 95.5 m (ATE 0.41 m) and 95.6 m (0.39 m);
/// drawing every fourth scan (`[slam.submaps] draw_period`), the window of that
/// gradient four of the scanner's steps from the last scan drawn, 97.1 and 97.0 m
/// (ATE 0.045 and 0.021 m).
#[test]
fn a_fast_scanner_walks_a_corridor_with_fewer_doors() {
    let doors = [
        (true, 5.0),
        (false, 17.779),
        (true, 25.82),
        (false, 35.416),
        (true, 47.726),
        (false, 53.953),
        (false, 63.415),
        (true, 69.432),
        (true, 81.204),
        (false, 94.766),
    ];
    for (walked, truth, ate) in walk_a_corridor("corridor-far", 104.0, 100.0, &doors, &[]) {
        assert!(
            (walked - truth).abs() < 0.01 * truth && ate < 0.1,
            "{walked} of {truth} m, ATE {ate} m"
        );
    }
}

/// No doors at all: nothing but the odometry says how far along the sensor went,
/// and the map must not hold it back. With the gradient across surfaces at sparse
/// points only the frontend went 28.0 m of the 57 m (ATE 9.3 m), loop closure
/// 28.5 m: the dense points of the walls beside the sensor, and the sparse ones
/// with no surface, pulled each scan back to the last. Since, 55.7 m (ATE 0.48 m)
/// and 55.8 m (0.51 m); drawing every fourth scan (`[slam.submaps] draw_period`),
/// 57.1 and 56.8 m (ATE 0.033 and 0.078 m).
#[test]
fn a_fast_scanner_walks_a_corridor_without_doors() {
    for (walked, truth, ate) in walk_a_corridor("corridor-doorless", 60.0, 60.0, &[], &[]) {
        assert!(
            (walked - truth).abs() < 0.01 * truth && ate < 0.15,
            "{walked} of {truth} m, ATE {ate} m"
        );
    }
}

/// A map_server floor plan of a building 40 x 30 m at 5 cm cells: a corridor 3 m
/// wide round a block of rooms, doors 1 m wide every 6 m into a ring of rooms 2.5 m
/// deep, and alcoves 0.5 m deep every 7 m in the outer wall (written by hand: P5).
/// The origin is offset from whole cells: with walls on the cell borders of the
/// map's 4 cm grid every hit of a face fell into the cell in front of it (ranges
/// are quantised to millimetres) and the map put those faces 1-2 cm towards the
/// sensor.
fn building_world(dir: &std::path::Path) -> PathBuf {
    let (res, w, h) = (0.05, 800usize, 600usize);
    let mut cells = vec![254u8; w * h];
    let mut wall = |x0: f64, y0: f64, x1: f64, y1: f64| {
        for y in ((y0 / res) as usize)..=((y1 / res) as usize) {
            for x in ((x0 / res) as usize)..=((x1 / res) as usize) {
                if let Some(c) = (y < h)
                    .then(|| cells.get_mut((h - 1 - y) * w + x))
                    .flatten()
                {
                    *c = 0;
                }
            }
        }
    };
    let t = 0.1;
    wall(1.5, 1.5, 38.5, 1.5 + t);
    wall(1.5, 28.5 - t, 38.5, 28.5);
    wall(1.5, 1.5, 1.5 + t, 28.5);
    wall(38.5 - t, 1.5, 38.5, 28.5);
    // Walls 5 m long with a 1 m gap after each, along x at y or along y at x.
    let mut run = |horizontal: bool, from: f64, to: f64, at: f64| {
        let mut s = from;
        while s < to {
            let e = (s + 5.0).min(to);
            if horizontal {
                wall(s, at, e, at + t);
            } else {
                wall(at, s, at + t, e);
            }
            s += 6.0;
        }
    };
    run(true, 4.5, 35.5, 4.5);
    run(true, 4.5, 35.5, 25.5);
    run(false, 4.5, 25.6, 4.5);
    run(false, 4.5, 25.6, 35.5);
    run(true, 5.0, 35.0, 7.0);
    run(true, 5.0, 35.0, 23.0);
    run(false, 7.0, 23.0, 7.0);
    run(false, 7.0, 23.0, 33.0);
    for k in 0..5 {
        let x = 5.0 + 7.0 * f64::from(k);
        wall(x, 1.5, x + 0.3, 2.0);
        wall(x, 28.0, x + 0.3, 28.5);
    }
    for k in 0..4 {
        let y = 5.0 + 7.0 * f64::from(k);
        wall(1.5, y, 2.0, y + 0.3);
        wall(38.0, y, 38.5, y + 0.3);
    }
    write_map_server(dir, "building", w, h, &cells, res, [0.013, 0.007])
}

/// The path length of a TUM trajectory (m).
fn path_length(p: &std::path::Path) -> f64 {
    let t = Trajectory::parse_tum(&std::fs::read_to_string(p).unwrap(), p).unwrap();
    t.poses
        .windows(2)
        .map(|w| w[0].translation().distance(w[1].translation()))
        .sum()
}

/// Twice round the building's corridor (231 m) with a scan per metre from a 180-beam
/// 180 deg scanner and wheel odometry, as the benchmark logs were recorded. Refined
/// with the whole map gradient (the default), the frontend falls 0.19 % short of the
/// distance walked: the walls beside the sensor are best known behind it, and their
/// gradient along them pulls each scan back. `[slam.matcher]
/// across_surfaces_everywhere` keeps the length (see its doc for why it is not the
/// default).
#[test]
fn a_scan_per_metre_falls_short_of_a_building_loop_unless_across_surfaces() {
    let d = temp_dir("building");
    let world = building_world(&d);
    let sensor = d.join("sick.toml");
    std::fs::write(
        &sensor,
        "beams = 181\nangle_min = -1.5707963267948966\nangle_increment = 0.017453292519943295\n\
         range_min = 0.1\nrange_max = 30.0\nrate_hz = 0.5\nsigma_near = 0.01\n\
         sigma_relative = 0.0017\nquantization = 0.001\nweak_echo = 0.01\nmixed_pixel = 0.5\n",
    )
    .unwrap();
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        world.to_str().unwrap(),
        "--path",
        "3,3;37,3;37,27;3,27;3,3;37,3;37,27;3,27;3,3",
        "--sensor",
        "utm30lx",
        "--sensor-config",
        sensor.to_str().unwrap(),
        "--odometry-drift",
        "0.01",
        "-o",
        d.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let truth = path_length(&d.join("truth.tum"));
    let across = d.join("across.toml");
    std::fs::write(
        &across,
        "[slam.matcher]\nacross_surfaces_everywhere = true\n",
    )
    .unwrap();
    let mut runs = Vec::new();
    for (name, config) in [("whole", None), ("across", Some(&across))] {
        let mut args = vec!["--no-loop-closure"];
        if let Some(c) = config {
            args.extend(["--config", c.to_str().unwrap()]);
        }
        let (trajectory, ate, _) = map_against_truth(&d, name, &args);
        runs.push((path_length(&trajectory) / truth, ate));
    }
    // Measured: the whole gradient 0.99805 of the length, ATE 0.0437 m; across
    // surfaces 0.99961, ATE 0.0334 m.
    let [(whole, whole_ate), (across, across_ate)] = runs[..] else {
        panic!("{runs:?}")
    };
    assert!(1.0 - whole > 0.0015, "{runs:?}");
    assert!(
        (1.0 - across).abs() < 0.001 && across_ate < 0.04,
        "{runs:?}"
    );
    assert!(across_ate < whole_ate, "{runs:?}");
}

/// Two rooms alike to the last box, side by side (3.6 m apart, within the loop
/// search's 4 m window), their doors onto one corridor: a map_server plan at 5 cm.
fn twin_rooms_world(dir: &std::path::Path) -> PathBuf {
    let (res, w, h) = (0.05, 180usize, 120usize);
    let mut cells = vec![0u8; w * h];
    let mut set = |x0: f64, y0: f64, x1: f64, y1: f64, v: u8| {
        let (c0, c1) = ((x0 / res).round() as usize, (x1 / res).round() as usize);
        let (r0, r1) = ((y0 / res).round() as usize, (y1 / res).round() as usize);
        for row in r0..r1 {
            for col in c0..c1 {
                if let Some(c) = cells.get_mut((h - 1 - row) * w + col) {
                    *c = v;
                }
            }
        }
    };
    set(0.5, 3.6, 7.5, 5.4, 254);
    for ox in [0.0, 3.6] {
        set(0.5 + ox, 0.5, 3.9 + ox, 3.5, 254);
        set(1.7 + ox, 3.5, 2.7 + ox, 3.6, 254);
        set(1.9 + ox, 1.8, 2.5 + ox, 2.2, 0);
        set(0.6 + ox, 0.6, 0.8 + ox, 1.0, 0);
        set(3.5 + ox, 2.0, 3.8 + ox, 2.3, 0);
    }
    write_map_server(dir, "twins", w, h, &cells, res, [0.0, 0.0])
}

/// Round one room, along the corridor and round its twin, with wheel odometry and
/// hand-held: the twin's scans fit the first room's submaps with the dividing wall's
/// far face laid on its near one, 0.2 m off, and every other point where those
/// submaps saw nothing; the check for points that hit a surface from behind
/// (`[loop_closure] max_seen_from_behind`) refuses those matches. Measured, seed 1:
/// ATE 0.026 m with odometry and 0.025 m without (0.027 m with odometry when a
/// finished submap's searches were made at once; the frontend alone 0.021 / 0.023
/// m), against 0.086 / 0.085 m without the check; seeds 2-5 0.023-0.046 m against
/// 0.077-0.093 m.
#[test]
fn twin_rooms_do_not_make_a_loop() {
    let d = temp_dir("twins");
    let world = twin_rooms_world(&d);
    let path = "1.2,1.2;3.3,1.2;3.3,2.9;1.2,2.9;1.2,1.6;2.2,3.0;2.2,4.5;5.8,4.5;5.8,3.0;\
                4.8,2.9;4.8,1.2;6.9,1.2;6.9,2.9;5.4,2.9";
    let (ok, _, err) = lislam(&[
        "sim",
        "--world",
        world.to_str().unwrap(),
        "--path",
        path,
        "--odometry-drift",
        "0.01",
        "-o",
        d.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    for (name, odometry) in [("odometry", &[][..]), ("hand-held", &["--no-odometry"][..])] {
        let (_, ate, s) = map_against_truth(&d, name, odometry);
        // "... by refinement, N seen from behind, ...": the check refused candidates.
        assert!(number_after(&s, "by refinement,") > 0.0, "{s}");
        assert!(ate < 0.04, "{name}: ATE {ate} m\n{s}");
    }
}
