//! End-to-end tests of the `lislam` binary on the real logs in `../shared/data`.
//!
//! In CI (`CI=true`) the data must be there; elsewhere the tests skip with a message
//! when it is absent. Thresholds are measured values with a small margin (see the
//! README's accuracy table for the commands that reproduce them).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{data_dir, lislam, number_after, number_before, temp_dir};

fn map(log: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "map",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "-q",
    ];
    args.extend_from_slice(extra);
    let (ok, stdout, stderr) = lislam(&args);
    assert!(ok, "lislam map failed: {stderr}");
    stdout
}

/// `lislam eval SUB --trajectory T FLAG PATH`: (success, stdout, stderr).
fn eval(sub: &str, trajectory: &Path, flag: &str, path: &Path) -> (bool, String, String) {
    lislam(&[
        "eval",
        sub,
        "--trajectory",
        trajectory.to_str().unwrap(),
        flag,
        path.to_str().unwrap(),
    ])
}

/// `lislam eval reference` of a trajectory against a reference (log or TUM): its report.
fn eval_reference(trajectory: &Path, reference: &Path) -> String {
    let (ok, rep, err) = eval("reference", trajectory, "--reference", reference);
    assert!(ok, "{err}");
    rep
}

/// `lislam map` of `log` with synthetic odometry and the configuration `toml`, written
/// to `dir/NAME.toml`, into `dir/NAME`: that folder.
fn map_synthetic_with(log: &Path, dir: &Path, name: &str, toml: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let config = dir.join(format!("{name}.toml"));
    std::fs::write(&config, toml).unwrap();
    let out = dir.join(name);
    map(
        log,
        &out,
        &["--synthetic-odometry", "--config", config.to_str().unwrap()],
    );
    out
}

/// [`map_synthetic_with`], then the ATE (RMSE, m) of its trajectory against the
/// log's corrected poses.
fn ate_synthetic_with(log: &Path, dir: &Path, name: &str, toml: &str) -> f64 {
    let out = map_synthetic_with(log, dir, name, toml);
    let rep = eval_reference(&out.join("trajectory.tum"), log);
    number_after(&rep, "RMSE")
}

/// `lislam bench datasets` on Seattle alone into `dir`, with `extra` arguments: stdout.
fn bench_seattle(d: &Path, dir: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "bench",
        "datasets",
        "--data",
        d.to_str().unwrap(),
        "--only",
        "seattle",
        "-o",
        dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let (ok, out, err) = lislam(&args);
    assert!(ok, "{err}");
    out
}

#[test]
fn maps_exp1_with_odometry_and_writes_every_output() {
    let Some(d) = data_dir() else { return };
    let out = temp_dir("exp1");
    let log = d.join("breezyslam-mines/exp1.dat");
    let s = map(&log, &out, &[]);
    assert!(s.contains("756 scans"), "{s}");
    assert_eq!(number_after(&s, "rejected"), 0.0, "{s}");
    // map_server files.
    let pgm = std::fs::read(out.join("map.pgm")).unwrap();
    assert!(pgm.starts_with(b"P5\n"));
    let yaml = std::fs::read_to_string(out.join("map.yaml")).unwrap();
    for key in [
        "image: map.pgm",
        "resolution: 0.04",
        "origin: [",
        "negate: 0",
        "occupied_thresh",
        "free_thresh",
    ] {
        assert!(yaml.contains(key), "{key} missing from {yaml}");
    }
    assert!(std::fs::read(out.join("map.png"))
        .unwrap()
        .starts_with(b"\x89PNG"));
    // One TUM line per scan, with the log's own stamps.
    let tum = std::fs::read_to_string(out.join("trajectory.tum")).unwrap();
    let lines: Vec<&str> = tum.lines().collect();
    assert_eq!(lines.len(), 756);
    assert!(lines[0].starts_with("212.387282 "), "{}", lines[0]);
    assert!(lines.iter().all(|l| l.split(' ').count() == 8));
    // The configuration used can be fed back in.
    let cfg = out.join("config.toml");
    let again = temp_dir("exp1-again");
    let s2 = map(&log, &again, &["--config", cfg.to_str().unwrap()]);
    assert!(s2.contains("756 scans"));
    assert_eq!(
        std::fs::read_to_string(again.join("trajectory.tum")).unwrap(),
        tum,
        "same configuration, same trajectory"
    );
}

#[test]
fn exp1_without_odometry_agrees_with_odometry_run() {
    let Some(d) = data_dir() else { return };
    let log = d.join("breezyslam-mines/exp1.dat");
    let a = temp_dir("exp1-odom");
    let b = temp_dir("exp1-noodom");
    // The frontend alone, both times (loop closure is the default).
    map(&log, &a, &["--no-loop-closure"]);
    let s = map(&log, &b, &["--no-odometry", "--no-loop-closure"]);
    assert_eq!(number_after(&s, "rejected"), 0.0, "{s}");
    let rep = eval_reference(&b.join("trajectory.tum"), &a.join("trajectory.tum"));
    // Measured: RPE 0.0068 m, ATE RMSE 0.096 m (the two runs differ mostly in a slow
    // heading drift, there being no loop closure).
    assert!(number_after(&rep, "pairs):") < 0.01, "{rep}");
    assert!(number_after(&rep, "RMSE") < 0.13, "{rep}");
}

#[test]
fn radish_logs_without_odometry_track_the_corrected_poses() {
    let Some(d) = data_dir() else { return };
    // The frontend alone. Measured RPE (consecutive scans, about 1 m apart): edmonton
    // 0.059 m, fhw 0.070 m, belgioioso 0.050 m (its stamps are unusable: paired by
    // index). With loop closure (`lislam bench datasets --odometry none`): 0.050,
    // 0.068 and 0.031 m.
    for (name, max_rpe) in [("edmonton", 0.07), ("fhw", 0.085), ("belgioioso", 0.06)] {
        let log = d.join(format!("radish-corrected/{name}-corrected.log.gz"));
        let out = temp_dir(name);
        map(&log, &out, &["--no-odometry", "--no-loop-closure"]);
        let rep = eval_reference(&out.join("trajectory.tum"), &log);
        let rpe = number_after(&rep, "pairs):");
        assert!(rpe < max_rpe, "{name}: {rep}");
    }
}

/// The corrected poses of the Intel log as a TUM file in `dir`, the second half of the
/// trajectory turned by `bend_deg` about its first pose (a loop closed a little wrong;
/// 0: as they are).
fn intel_corrected_tum(d: &Path, dir: &Path, bend_deg: f64) -> PathBuf {
    let text = std::fs::read_to_string(d.join("intel/intel.gfs.log")).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| l.starts_with("FLASER")).collect();
    let half = lines.len() / 2;
    let mut about = (0.0, 0.0);
    let mut tum = String::new();
    for (i, l) in lines.iter().enumerate() {
        let t: Vec<&str> = l.split_ascii_whitespace().collect();
        let n: usize = t[1].parse().unwrap();
        let (mut x, mut y, mut th): (f64, f64, f64) = (
            t[n + 2].parse().unwrap(),
            t[n + 3].parse().unwrap(),
            t[n + 4].parse().unwrap(),
        );
        if i == half {
            about = (x, y);
        }
        if i >= half {
            let (s, c) = bend_deg.to_radians().sin_cos();
            let (dx, dy) = (x - about.0, y - about.1);
            (x, y) = (about.0 + c * dx - s * dy, about.1 + s * dx + c * dy);
            th += bend_deg.to_radians();
        }
        tum += &format!(
            "{} {x} {y} 0 0 0 {} {}\n",
            t[n + 8],
            (th / 2.0).sin(),
            (th / 2.0).cos()
        );
    }
    let p = dir.join(format!("corrected-bent-{bend_deg}.tum"));
    std::fs::write(&p, tum).unwrap();
    p
}

#[test]
fn revisit_consistency_sees_a_loop_closed_a_degree_wrong() {
    let Some(d) = data_dir() else { return };
    let dir = temp_dir("intel-revisits");
    let log = d.join("intel/intel.gfs.log");
    // (median, share within 0.05 m) of the log's scans placed by `trajectory`.
    let score = |trajectory: &Path| -> (f64, f64) {
        let (ok, out, err) = eval("consistency", trajectory, "--log", &log);
        assert!(ok && out.contains("Scans placed: 910 of 910"), "{out}{err}");
        (
            number_after(&out, "median"),
            number_before(&out, " within 0.05 m"),
        )
    };
    // Measured: the corrected poses 0.0091 m, 89.3 % within 0.05 m, the same read from
    // the log's own pose fields; their second half turned by 1 deg about its first
    // pose 0.0123 m and 84.1 % (0.5 deg: 0.0116 m, 85.1 %).
    let corrected = score(&intel_corrected_tum(&d, &dir, 0.0));
    assert_eq!(score(&log), corrected);
    let bent = score(&intel_corrected_tum(&d, &dir, 1.0));
    assert!(
        (corrected.0 - 0.0091).abs() < 0.0005 && corrected.1 > 0.88,
        "{corrected:?}"
    );
    assert!(
        bent.0 > corrected.0 + 0.002 && bent.1 < corrected.1 - 0.03,
        "{bent:?} against {corrected:?}"
    );
}

#[test]
fn intel_relations_metric_of_the_corrected_poses() {
    let Some(d) = data_dir() else { return };
    // The corrected poses of the log itself, as a TUM file, score 0.036 m / 0.68 deg on
    // the 107 relations clear of the 28 poses that stand for two stamps, 0.056 m /
    // 1.13 deg with the 11 through those poses, and 0.103 m / 1.91 deg when the 28
    // relations on one pose are counted too. Published for GMapping (RBPF) on the
    // whole log: 0.031 +- 0.026 m (graph mapping) and 0.070 +- 0.083 m (RBPF).
    let dir = temp_dir("intel-ref");
    let p = intel_corrected_tum(&d, &dir, 0.0);
    let (t, r) = intel_relations(&p, &d);
    assert!(
        (t - 0.0362).abs() < 0.001 && (r - 0.678).abs() < 0.01,
        "{t} {r}"
    );
    let (t, r) = intel_relations_counted(&p, &d, Counted::WithShared);
    assert!(
        (t - 0.0557).abs() < 0.001 && (r - 1.132).abs() < 0.01,
        "{t} {r}"
    );
    let (t, r) = intel_relations_counted(&p, &d, Counted::All);
    assert!(
        (t - 0.1033).abs() < 0.001 && (r - 1.906).abs() < 0.01,
        "{t} {r}"
    );
    // On the 98 of the 107 that the scans do not refuse: 0.0360 m / 0.446 deg. The
    // nine refused hold the corrected poses' five largest rotational errors (3.6 to
    // 5.2 deg); on their sixth (3.1 deg, line 1594) the scans take the relation's side.
    let (t, r) = intel_relations_counted(&p, &d, Counted::NotRefused);
    assert!(
        (t - 0.0360).abs() < 0.001 && (r - 0.446).abs() < 0.01,
        "{t} {r}"
    );
    // Without the offset no relation matches, and the error says what to do.
    let (ok, _, err) = eval(
        "relations",
        &p,
        "--relations",
        &d.join("intel/intel.relations"),
    );
    assert!(!ok && err.contains("--time-offset"), "{err}");
}

#[test]
fn maps_the_ccny_bags() {
    let Some(d) = data_dir() else { return };
    let out = temp_dir("demo-bag");
    let s = map(&d.join("ccny-scan-tools-urg04lx/demo.bag"), &out, &[]);
    assert!(s.contains("360 scans"), "{s}");
    assert_eq!(number_after(&s, "rejected"), 0.0, "{s}");
    let tum = std::fs::read_to_string(out.join("trajectory.tum")).unwrap();
    assert!(tum.starts_with("1282836370."), "{}", &tum[..40]);
    let out = temp_dir("sparsifier-bag");
    let s = map(
        &d.join("ccny-scan-tools-urg04lx/demo_sparsifier_v1.2.bag"),
        &out,
        &[],
    );
    assert!(s.contains("123 scans"), "{s}");
}

#[test]
fn corrupt_logs_warn_with_line_numbers_and_keep_the_rest() {
    let Some(d) = data_dir() else { return };
    let text = std::fs::read_to_string(d.join("breezyslam-mines/exp1.dat")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut bad = String::new();
    for (i, l) in lines.iter().take(60).enumerate() {
        match i {
            10 => bad += "garbage line",
            20 => bad += &l.replacen(' ', " nan ", 30),
            _ => bad += l,
        }
        bad.push('\n');
    }
    // A truncated last line, as when the recorder was killed.
    bad += &lines[60][..lines[60].len() / 2];
    let dir = temp_dir("corrupt");
    let log = dir.join("bad.dat");
    std::fs::write(&log, bad).unwrap();
    let out = dir.join("out");
    let (ok, stdout, stderr) = lislam(&[
        "map",
        log.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "-q",
        "--format",
        "dat",
        "--corrected-log",
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("58 scans"), "{stdout}");
    assert!(
        stderr.contains("line 11:") && stderr.contains("line 61:") && stderr.contains("truncated"),
        "{stderr}"
    );
    assert!(out.join("map.pgm").exists());
    // Read again for the corrected log, the log skips the same lines: the 58 scans.
    let corrected = std::fs::read_to_string(out.join("corrected.log")).unwrap();
    let scans = corrected
        .lines()
        .filter(|l| l.starts_with("ROBOTLASER1 "))
        .count();
    assert_eq!(scans, 58);
}

#[test]
fn interrupted_run_still_writes_the_map() {
    let Some(d) = data_dir() else { return };
    let out = temp_dir("interrupt");
    let mut child = Command::new(env!("CARGO_BIN_EXE_lislam"))
        .args([
            "map",
            d.join("radish-corrected/freiburg-campus-corrected.log.gz")
                .to_str()
                .unwrap(),
            "-o",
            out.to_str().unwrap(),
            "-q",
            "--corrected-log",
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let status = child.wait().unwrap();
    let mut stdout = String::new();
    std::io::Read::read_to_string(child.stdout.as_mut().unwrap(), &mut stdout).unwrap();
    assert!(status.success(), "{stdout}");
    assert!(stdout.contains("interrupted after"), "{stdout}");
    let tum = std::fs::read_to_string(out.join("trajectory.tum")).unwrap();
    assert!(tum.lines().count() > 10 && tum.lines().count() < 2008);
    assert!(out.join("map.yaml").exists() && out.join("map.png").exists());
    // The corrected log holds the scans mapped before the interruption.
    let corrected = std::fs::read_to_string(out.join("corrected.log")).unwrap();
    let scans = corrected
        .lines()
        .filter(|l| l.starts_with("ROBOTLASER1 "))
        .count();
    assert_eq!(scans, tum.lines().count());
}

fn intel_relations(trajectory: &Path, d: &Path) -> (f64, f64) {
    intel_relations_counted(trajectory, d, Counted::Clear)
}

/// Which of the Intel subset's relations a figure scores.
#[derive(Clone, Copy)]
enum Counted {
    /// The 107 clear of the 28 poses that stand for two stamps (the default).
    Clear,
    /// The 118 on two poses (`--score-shared-pose`): the default before shared poses.
    WithShared,
    /// All 146, the 28 on one pose too (`--score-same-pose`), as the issue counted.
    All,
    /// The 98 of the 107 that the log's scans do not refuse (`--log`).
    NotRefused,
}

/// The rotational error (deg) of the Intel subset's relations against what each
/// relation's two scans make of it alone (the ICP between them from the relation's
/// pose, `lislam eval relations --log`): on the 107 scored and on the 98 of them the
/// scans do not refuse.
const SCANS_OWN_DEG: [f64; 2] = [0.53837, 0.29968];

/// The Intel relations metric of a trajectory (translation m, rotation deg).
fn intel_relations_counted(trajectory: &Path, d: &Path, counted: Counted) -> (f64, f64) {
    let relations = d.join("intel/intel.relations");
    let mut args = vec![
        "eval",
        "relations",
        "--trajectory",
        trajectory.to_str().unwrap(),
        "--relations",
        relations.to_str().unwrap(),
        "--time-offset",
        "976052857.337",
    ];
    let used = match counted {
        Counted::Clear => 107.0,
        Counted::WithShared => {
            args.push("--score-shared-pose");
            118.0
        }
        Counted::All => {
            args.push("--score-same-pose");
            146.0
        }
        Counted::NotRefused => 107.0,
    };
    let log = d.join("intel/intel.gfs.log");
    if let Counted::NotRefused = counted {
        args.extend(["--log", log.to_str().unwrap()]);
    }
    let (ok, rep, err) = lislam(&args);
    assert!(ok, "{err}");
    assert_eq!(number_after(&rep, "Relations used:"), used, "{rep}");
    assert_eq!(number_after(&rep, "on one pose:"), 28.0, "{rep}");
    assert_eq!(number_after(&rep, "for two stamps:"), 11.0, "{rep}");
    if let Counted::NotRefused = counted {
        // Measured: 118 relations on two scans of the subset, 17 refused, 9 of them
        // among the 107 scored. The check sees no trajectory: every one loses the same.
        assert_eq!(number_after(&rep, ": of"), 118.0, "{rep}");
        assert_eq!(number_after(&rep, "of the log,"), 17.0, "{rep}");
        assert_eq!(number_after(&rep, "On the"), 98.0, "{rep}");
        // The scans' own answer, each pair's ICP from the relation's pose: it sees no
        // trajectory either (measured 0.01717 m / 0.53837 deg on the 107 and 0.01644
        // m / 0.29968 deg on the 98).
        let own = &rep[rep.find("The scans' own answer").unwrap()..];
        assert_eq!(number_after(own, "on the"), 107.0, "{rep}");
        let (m, deg) = (number_after(own, "checked:"), number_after(own, " m,"));
        assert!(
            (m - 0.01717).abs() < 1e-5 && (deg - SCANS_OWN_DEG[0]).abs() < 1e-4,
            "{rep}"
        );
        let deg = number_after(
            &own[own.find("98 not refused:").unwrap()..],
            "Abs rotational error",
        );
        assert!((deg - SCANS_OWN_DEG[1]).abs() < 1e-4, "{rep}");
        let kept = &rep[rep.find("do not refuse:").unwrap()..];
        return (
            number_after(kept, "Abs translational error"),
            number_after(kept, "Abs rotational error"),
        );
    }
    (
        number_after(&rep, "Abs translational error"),
        number_after(&rep, "Abs rotational error"),
    )
}

#[test]
fn intel_with_synthetic_odometry_beats_its_corrected_poses_on_the_relations() {
    let Some(d) = data_dir() else { return };
    let log = d.join("intel/intel.gfs.log");
    let dir = temp_dir("intel-lc");
    // The log's odometry fields are its corrected poses: a run fed them follows the
    // reference it is scored against, and says so.
    let given = dir.join("given");
    let (ok, _, stderr) = lislam(&[
        "map",
        log.to_str().unwrap(),
        "-o",
        given.to_str().unwrap(),
        "-q",
    ]);
    assert!(
        ok && stderr.contains("every scan's odometry is its pose fields"),
        "{stderr}"
    );
    let front = dir.join("frontend");
    let global = dir.join("global");
    map(&log, &front, &["--synthetic-odometry", "--no-loop-closure"]);
    let summary = map(
        &log,
        &global,
        &["--synthetic-odometry", "--loop-closure", "--corrected-log"],
    );
    assert!(summary.contains("loop closure:"), "{summary}");
    let (t0, r0) = intel_relations(&front.join("trajectory.tum"), &d);
    let (t1, r1) = intel_relations(&global.join("trajectory.tum"), &d);
    let r107 = r1;
    // The corrected log scores as the trajectory does (its poses to 1e-6).
    let (tc, rc) = intel_relations(&global.join("corrected.log"), &d);
    assert!(
        (tc - t1).abs() < 1e-5 && (rc - r1).abs() < 1e-3,
        "corrected log {tc} m {rc} deg, trajectory {t1} m {r1} deg"
    );
    // The corrected poses score 0.0362 m / 0.678 deg (the test above). Measured with
    // odometry synthesised from them (2 % per step, 0.57 deg/m of drift, seed 1): the
    // single map 0.0245 m / 0.646 deg, global SLAM 0.0200 m / 0.512 deg (0.0185 m /
    // 0.508 deg with a finished submap's searches made at once, 0.0193 m /
    // 0.514 deg at loop `min_score` 0.4, 0.0213 m / 0.522 deg before loop candidates
    // were checked for points hit from behind), below Cartographer's 0.0229 m on the
    // whole log (its 0.453 deg is not reached). With the 11 relations through shared
    // poses: 0.0453 m / 1.086 deg and 0.041 m / 0.97 deg, against the corrected poses'
    // 0.0557 m / 1.132 deg.
    assert!(t0 < 0.0362 && r0 < 0.678, "single map {t0} m {r0} deg");
    assert!(
        t1 < 0.0200 && r1 < 0.52 && t1 < t0 && r1 < r0,
        "with loop closure {t1} m {r1} deg (single map {t0} m {r0} deg)"
    );
    let (t1, r1) = intel_relations_counted(&global.join("trajectory.tum"), &d, Counted::WithShared);
    assert!(
        t1 < 0.0415 && r1 < 0.99,
        "with shared poses {t1} m {r1} deg"
    );
    // On the 98 relations the log's scans do not refuse (`--log`; the corrected poses
    // 0.0360 m / 0.446 deg): measured 0.0243 m / 0.394 deg for the single map and
    // 0.0178 m / 0.247 deg for global SLAM (0.25 to 0.27 deg over seeds 1-6; 0.0188 m
    // / 0.257 deg at loop `min_score` 0.4), below Cartographer's 0.453 deg on the
    // whole log. Most of the 107's rotational error is in the nine refused: the ICP
    // from the relation's own pose lands within 0.68 deg of this trajectory on each of
    // the six largest.
    let (t0, r0) = intel_relations_counted(&front.join("trajectory.tum"), &d, Counted::NotRefused);
    let (t1, r1) = intel_relations_counted(&global.join("trajectory.tum"), &d, Counted::NotRefused);
    assert!(
        t0 < 0.0360 && r0 < 0.446,
        "single map, not refused: {t0} m {r0} deg"
    );
    assert!(
        t1 < 0.0195 && r1 < 0.27 && r1 < r0,
        "with loop closure, not refused: {t1} m {r1} deg"
    );
    // Each below what the relations' own pairs of scans make of them alone (the ICP
    // from the relation's pose): on the 98, 0.247 against 0.300 deg; on the 107,
    // 0.508 against 0.538 deg, where Cartographer's 0.453 deg is on another set of
    // relations (the whole log's).
    assert!(r1 < SCANS_OWN_DEG[1], "{r1} deg");
    assert!(r107 < SCANS_OWN_DEG[0], "{r107} deg");
    // The redrawn map is exported like the frontend's.
    for f in [
        "map.pgm",
        "map.yaml",
        "map.png",
        "trajectory.tum",
        "config.toml",
    ] {
        assert!(global.join(f).is_file(), "{f}");
    }
    let config = std::fs::read_to_string(global.join("config.toml")).unwrap();
    assert!(
        config.contains("[loop_closure]")
            && config.contains("enabled = true")
            && config.contains("[synthetic_odometry]"),
        "{config}"
    );
}

/// The whole map's second chance must beat the submap's match by the margin odometry
/// earns. With a hit gain of 0.30001 instead of 0.3 (a run's figures swing on less),
/// scan 761 once took a whole-map match 1.2 m and 25 deg off the odometry, at quality
/// 0.70 against the submap's 0.59 at the odometry, and the run ended at ATE 1.83 m.
#[test]
fn intel_keeps_to_the_odometry_where_the_whole_map_is_only_a_little_better() {
    let Some(d) = data_dir() else { return };
    let log = d.join("intel/intel.gfs.log");
    let scratch = temp_dir("intel-hit-gain");
    let out = map_synthetic_with(
        &log,
        &scratch,
        "gain",
        "[slam.updater.lateral_inhibition]\nhit_gain = 0.30001\n",
    );
    let rep = eval_reference(&out.join("trajectory.tum"), &log);
    // Measured: ATE 0.070 m (0.069 m with a finished submap's searches made at once;
    // 0.079 m at the default hit gain; 0.070 m at loop `min_score` 0.4).
    assert!(number_after(&rep, "RMSE") < 0.12, "{rep}");
}

/// The whole map's answer must fit the submap too (`[slam.submaps]
/// whole_map_fallback_max_drop`). With synthetic odometry seed 8, Intel's scan 564,
/// matched at the odometry in the submap at quality 0.86, took a place 0.62 m off on
/// the whole map (quality 0.97, a wall it holds twice after the drift of an earlier
/// pass), and loop closure kept the jump. Run as the case was found, with a finished
/// submap's searches made at once (`spread_submap_searches = 0`, the default until
/// 2026-12-24): spread over 10 nodes (the default now) the two runs score 0.0216 and
/// 0.0300 m, the check's worth still there but no longer past the bound measured here.
#[test]
fn intel_keeps_a_scan_where_the_whole_map_places_it_against_the_submap() {
    let Some(d) = data_dir() else { return };
    let log = d.join("intel/intel.gfs.log");
    let dir = temp_dir("intel-fallback");
    let mut relations = Vec::new();
    for drop in [0.05, 1.0] {
        let toml = format!(
            "[synthetic_odometry]\nseed = 8\n[loop_closure]\nspread_submap_searches = 0\n\
             [slam.submaps]\nwhole_map_fallback_max_drop = {drop}\n"
        );
        let out = map_synthetic_with(&log, &dir, &format!("drop{drop}"), &toml);
        relations.push(intel_relations(&out.join("trajectory.tum"), &d).0);
    }
    // Measured: 0.0212 m with the check, 0.0305 m without it (0.0213 and 0.0318 m at
    // loop `min_score` 0.4).
    assert!(relations[0] < 0.022 && relations[1] > 0.03, "{relations:?}");
}

/// With `odometry_jump_floor`, where odometry's pose fits, a scan that fits no better
/// than middling anywhere stays there. On Orebro with synthetic odometry seed 2, scan
/// 213's search found places at quality 0.63 (submap) and 0.72 (whole map) 5 and 9
/// deg off the odometry, took one, and the run ended 10.8 deg turned there, at ATE
/// 0.637 m (no floor; 0.601 m at loop `min_score` 0.35, and 0.177 m since a jump
/// restarts the submaps, `[slam.submaps] restart_after_jump`, which the graph then
/// undoes: see `orebro_undoes_a_jump_it_could_not_be_sure_of`).
#[test]
fn orebro_keeps_a_scan_that_fits_nowhere_well_at_the_odometry_with_the_jump_floor() {
    let Some(d) = data_dir() else { return };
    let log = d.join("radish-corrected/orebro-corrected.log.gz");
    let dir = temp_dir("orebro-floor");
    let mut ate = Vec::new();
    for floor in [0.0, 0.85] {
        let toml = format!(
            "[synthetic_odometry]\nseed = 2\n[slam.motion]\nodometry_jump_floor = {floor}\n"
        );
        ate.push(ate_synthetic_with(
            &log,
            &dir,
            &format!("floor{floor}"),
            &toml,
        ));
    }
    // Measured: ATE 0.178 m without the floor, 0.098 m with it (0.182 and 0.099 m
    // without `own_score_share`; 0.177 and 0.100 m with a finished submap's searches
    // made at once; 0.601 and 0.106 m
    // before the restart of `restart_after_jump`; 0.637 and 0.098 m at loop
    // `min_score` 0.4).
    assert!(ate[1] < 0.2 && ate[1] < ate[0], "{ate:?}");
}

/// A jump to the whole map's answer restarts the submaps (`[slam.submaps]
/// restart_after_jump`), so that the pose graph can undo it. On Orebro with synthetic
/// odometry seed 3, scan 213 fits nowhere well: the submap put it 5.4 deg off the
/// odometry, the whole map 7.5 deg, and the run kept the whole map's answer; inside
/// two submaps that hold both sides of the jump, every later node repeated it, and
/// the tail came back turned.
#[test]
fn orebro_undoes_a_jump_it_could_not_be_sure_of() {
    let Some(d) = data_dir() else { return };
    let log = d.join("radish-corrected/orebro-corrected.log.gz");
    let dir = temp_dir("orebro-restart");
    let mut ate = Vec::new();
    // The default, then without the restart.
    for extra in ["", "[slam.submaps]\nrestart_after_jump = [0.0, 0.0]\n"] {
        let toml = format!("[synthetic_odometry]\nseed = 3\n{extra}");
        ate.push(ate_synthetic_with(
            &log,
            &dir,
            &format!("restart{}", ate.len()),
            &toml,
        ));
    }
    // Measured: ATE 0.127 m with the restart, 0.466 m without it (0.126 m without
    // `own_score_share`; 0.119 and 0.466 m with a finished submap's searches made at
    // once).
    assert!(ate[0] < 0.2 && ate[1] > 0.4, "{ate:?}");
}

/// Acapulco's hall is one a 30-node submap holds little of: the submaps' own nodes
/// score 0.39 at the median in them (Intel's 0.79), so right loop matches there barely
/// reach `min_score` (0.35), and refine to an inlier fraction of 0.85-0.95 where
/// `min_quality` asks 0.95. Judged by what its own nodes score (`[loop_closure]
/// own_score_share`), a submap takes more of them, and more again at the lower quality
/// such a submap asks (`low_score_min_quality`); loop closure lays the revisits closer
/// together with each.
#[test]
fn acapulco_closes_the_loops_its_hall_scores_low() {
    let Some(d) = data_dir() else { return };
    let log = d.join("radish-corrected/acapulco-corrected.log.gz");
    let dir = temp_dir("acapulco-own-score");
    std::fs::create_dir_all(&dir).unwrap();
    let mut runs = Vec::new();
    let mut owns = Vec::new();
    // The default, then at `min_quality` in every submap, then without the own score.
    for (k, options) in [
        "",
        "low_score_min_quality = 0.95\n",
        "own_score_share = 0.0\n",
    ]
    .into_iter()
    .enumerate()
    {
        let config = dir.join(format!("run{k}.toml"));
        std::fs::write(&config, format!("[loop_closure]\n{options}")).unwrap();
        let out = dir.join(format!("run{k}"));
        let s = map(
            &log,
            &out,
            &["--synthetic-odometry", "--config", config.to_str().unwrap()],
        );
        let edges = number_before(&s, " loop edges");
        let judged = number_before(&s, " judged by their own");
        let label = "their own nodes score";
        let own = s.contains(label).then(|| number_after(&s, label));
        let (ok, rep, err) = eval("consistency", &out.join("trajectory.tum"), "--log", &log);
        assert!(ok, "{err}");
        runs.push((edges, number_after(&rep, "median"), judged));
        owns.push(own);
    }
    // What its submaps' own nodes score in them, printed by `lislam map` (measured:
    // 0.40 on average; Intel's 0.78), and not scored without the option.
    assert!(
        owns[0].is_some_and(|m| m < 0.45) && owns[1] == owns[0] && owns[2].is_none(),
        "{owns:?}"
    );
    // Measured: 146 loop edges, 68 at `min_quality` everywhere and 55 without the own
    // score; the revisits' median 0.0364, 0.0393 and 0.0430 m (the frontend alone
    // 0.0319 m; loop precision 146 of 146, 68 of 68 and 55 of 55 in `lislam bench
    // datasets`); 38, 40 and 0 of the 51 kept submaps judged by their own nodes' score.
    let ((e2, r2, j2), (e1, r1, j1), (e0, r0, j0)) = (runs[0], runs[1], runs[2]);
    assert!(e2 > 1.5 * e1 && r2 < 0.95 * r1, "{runs:?}");
    assert!(e1 > 1.15 * e0 && r1 < 0.95 * r0, "{runs:?}");
    assert!(j2 > 20.0 && j1 > 20.0 && j0 == 0.0, "{runs:?}");
}

/// A node far along a pass since the last loop edge is searched in a wider window
/// (`[loop_closure] wide_every`): on the infinite corridor with synthetic odometry
/// seed 6, the second pass down the main corridor came back metres to the side of
/// the first, beyond the 4 m window, and was never joined to it.
#[test]
fn the_infinite_corridor_joins_a_pass_that_drifted_beyond_the_window() {
    let Some(d) = data_dir() else { return };
    let log = d.join("radish-corrected/infinite-corridor-corrected.log.gz");
    let dir = temp_dir("corridor-wide");
    let mut ate = Vec::new();
    for every in [2, 0] {
        let toml =
            format!("[synthetic_odometry]\nseed = 6\n[loop_closure]\nwide_every = {every}\n");
        ate.push(ate_synthetic_with(
            &log,
            &dir,
            &format!("every{every}"),
            &toml,
        ));
    }
    // Measured: ATE 1.096 m with the wider window, 5.456 m without it (1.091 and
    // 5.362 m with a finished submap's searches made at once; 1.217 and 5.321 m at
    // loop `min_score` 0.4).
    assert!(ate[0] < 1.5 && ate[1] > 4.0, "{ate:?}");
}

#[test]
fn intel_without_odometry_scores_below_the_corrected_poses() {
    let Some(d) = data_dir() else { return };
    let log = d.join("intel/intel.gfs.log");
    let out = temp_dir("intel-no-odometry");
    // The frontend alone. With loop closure this sparse log (a scan per metre or half
    // radian, seconds apart) without odometry scores 0.111 m / 1.04 deg; 0.794 m /
    // 6.37 deg before loop candidates were checked for points hit from behind, when scan
    // 761, after two half-radian turns, was matched wrong on both the submap and the
    // whole map, and the young submap then took the scans after it at that place. The
    // single map matches scan 761 wrong too, but rejects the next three and is
    // found again; how such a run ends swings with the search itself (32 search
    // candidates instead of 16: the frontend 0.039 m, loop closure 1.34 m; 64: 0.705
    // and 6.58 m).
    let summary = map(&log, &out, &["--no-odometry", "--no-loop-closure"]);
    // Measured 0.0307 m / 0.666 deg; the corrected poses score 0.0362 m / 0.678 deg
    // (0.0512 against 0.0557 m, 1.106 against 1.132 deg with the 11 relations through
    // shared poses; the figure for them, 0.10 m / 1.9 deg, counts 28 relations
    // whose stamps fall on one scan). 0.351 m / 2.31 deg before scans matched poorly were searched
    // wide: scan 829, after a corridor (822-828) that the search had slid up to 2 m
    // along, is found where it is (quality 0.91) and the rest of the run joins the
    // map made before; and 1.22 deg when only matches below 0.7 were searched (scan
    // 786, 7 deg off at 0.78, is now turned right).
    let (t, r) = intel_relations(&out.join("trajectory.tum"), &d);
    assert!(t < 0.0362 && r < 0.678, "{t} m {r} deg: {summary}");
    let (t, r) = intel_relations_counted(&out.join("trajectory.tum"), &d, Counted::WithShared);
    assert!(t < 0.0557 && r < 1.132, "{t} m {r} deg: {summary}");
    // Counted as the issue counted the corrected poses (0.1033 m / 1.906 deg, the 28
    // relations on one scan scored too): measured 0.0997 m / 1.886 deg.
    let (t, r) = intel_relations_counted(&out.join("trajectory.tum"), &d, Counted::All);
    assert!(t < 0.1033 && r < 1.906, "{t} m {r} deg");
    assert!(summary.contains("scans found again by them: "), "{summary}");
}

/// `--seeds 2`: each mode twice with the synthetic odometry drawn again, and the
/// runs summed per seed and summarised per log.
#[test]
fn bench_datasets_maps_each_seed_and_summarises_them() {
    let Some(d) = data_dir() else { return };
    let dir = temp_dir("bench-seeds");
    let out = bench_seattle(&d, &dir, &["--seeds", "2"]);
    let ate = |mode: &str, seed: u64| -> f64 {
        let row = out
            .lines()
            .find(|l| {
                l.starts_with("| seattle")
                    && l.contains(&format!("| {mode} | synthetic, seed {seed} |"))
            })
            .unwrap_or_else(|| panic!("no {mode} row of seed {seed}: {out}"));
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        cells[cells.len() - 2].parse().unwrap()
    };
    // Measured: frontend 0.042 and 0.050 m, loop closure 0.045 and 0.040 m. The
    // second seed's odometry is another draw: every run differs.
    let (f1, f2, l1, l2) = (
        ate("frontend", 1),
        ate("frontend", 2),
        ate("loop closure", 1),
        ate("loop closure", 2),
    );
    assert!(f1 != f2 && l1 != l2, "{out}");
    assert!([f1, f2, l1, l2].iter().all(|a| *a < 0.07), "{out}");
    // The summaries, from the unrounded figures: within rounding of the rows'.
    let close = |a: f64, b: f64| (a - b).abs() <= 0.0011;
    let line = out
        .lines()
        .find(|l| l.starts_with("- loop closure: "))
        .unwrap_or_else(|| panic!("no sums: {out}"));
    let sums: Vec<f64> = line
        .trim_start_matches("- loop closure: ")
        .split([',', '(', ')'])
        .filter_map(|v| v.trim().trim_start_matches("mean ").parse().ok())
        .collect();
    assert!(
        sums.len() == 3
            && close(sums[0], l1)
            && close(sums[1], l2)
            && close(sums[2], (l1 + l2) / 2.0),
        "{line}"
    );
    assert!(
        out.contains("summed over the 1 log run with seeds 1-2"),
        "{out}"
    );
    let summary = out
        .lines()
        .find(|l| l.starts_with("| seattle-corrected | frontend | ") && !l.contains("seed"))
        .unwrap_or_else(|| panic!("no summary row: {out}"));
    let cells: Vec<f64> = summary
        .split('|')
        .filter_map(|c| c.trim().parse().ok())
        .collect();
    assert!(
        cells.len() == 2 && close(cells[0], (f1 + f2) / 2.0) && close(cells[1], f1.max(f2)),
        "{summary}"
    );
    for run in [
        "frontend-seed1",
        "frontend-seed2",
        "loop-closure-seed1",
        "loop-closure-seed2",
    ] {
        let folder = dir.join("seattle-corrected").join(run);
        assert!(folder.join("map.png").is_file(), "{run}");
        let config = std::fs::read_to_string(folder.join("config.toml")).unwrap();
        let seed = run.chars().last().unwrap();
        assert!(
            config.contains(&format!("seed = {seed}")),
            "{run}: {config}"
        );
    }
}

/// Seattle's corrected log with its pose fields (pose and odometry alike, as a raw
/// CARMEN log writes them) replaced by dead reckoning from those poses, each step 1 %
/// long and turned 0.002 rad a metre: odometry, not a reference, though the fields
/// look the same.
fn dead_reckoned_seattle(d: &Path, out: &Path) {
    use std::io::Read;
    let mut text = String::new();
    let gz = std::fs::File::open(d.join("radish-corrected/seattle-corrected.log.gz")).unwrap();
    flate2::read::GzDecoder::new(gz)
        .read_to_string(&mut text)
        .unwrap();
    use lislam_core::{normalize_angle, Pose2};
    let mut prev: Option<Pose2> = None;
    let mut est = Pose2::IDENTITY;
    let mut lines = Vec::new();
    for line in text.lines() {
        let mut f: Vec<String> = line.split_whitespace().map(str::to_string).collect();
        if f.first().map(String::as_str) != Some("FLASER") {
            lines.push(line.to_string());
            continue;
        }
        let i = 2 + f[1].parse::<usize>().unwrap();
        let v: Vec<f64> = f[i..i + 3].iter().map(|v| v.parse().unwrap()).collect();
        let pose = Pose2::new(v[0], v[1], v[2]);
        est = match prev {
            None => pose,
            Some(p) => {
                let step = p.between(pose);
                let turn = step.theta + 0.002 * step.translation().norm();
                est * Pose2::new(step.x * 1.01, step.y * 1.01, normalize_angle(turn))
            }
        };
        prev = Some(pose);
        let fields = [est.x, est.y, est.theta];
        for (k, v) in fields.iter().chain(fields.iter()).enumerate() {
            f[i + k] = format!("{v:.6}");
        }
        lines.push(f.join(" "));
    }
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    std::fs::write(out, lines.join("\n") + "\n").unwrap();
}

/// A raw log's pose fields are its odometry, written where a corrected log writes its
/// reference: the bench tells them apart by how well they hold the scans together,
/// maps with them as odometry and judges nothing against them.
#[test]
fn bench_datasets_takes_a_raw_logs_poses_as_its_odometry() {
    let Some(d) = data_dir() else { return };
    let data = temp_dir("bench-raw-data");
    dead_reckoned_seattle(&d, &data.join("seattle/seattle-raw.log"));
    let dir = temp_dir("bench-raw");
    let out = bench_seattle(&data, &dir, &[]);
    let rows: Vec<&str> = out.lines().filter(|l| l.starts_with("| seattle")).collect();
    assert_eq!(rows.len(), 2, "{out}");
    for row in &rows {
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        // The log's odometry; no loop precision, RPE or ATE.
        assert_eq!((cells[3], cells[9]), ("log", "-"), "{row}");
        assert_eq!(
            &cells[cells.len() - 3..cells.len() - 1],
            ["-", "-"],
            "{row}"
        );
    }
    // Measured: the loop closure still closes 122 loops on this odometry.
    let cells: Vec<&str> = rows[1].split('|').map(str::trim).collect();
    assert!(cells[8].parse::<usize>().unwrap() > 80, "{}", rows[1]);
    // The dead-reckoned poses hold the scans together at a revisits' median of
    // 0.1322 m (measured; the corrected poses 0.0071 m).
    let median = number_before(&out, "; a corrected log's are below");
    assert!(median > 0.1, "{out}");
    assert!(!out.contains("The reference poses score"), "{out}");
}

#[test]
fn bench_datasets_prints_both_modes_and_writes_the_maps() {
    let Some(d) = data_dir() else { return };
    let dir = temp_dir("bench");
    let out = bench_seattle(&d, &dir, &[]);
    let rows: Vec<&str> = out.lines().filter(|l| l.starts_with("| seattle")).collect();
    assert_eq!(rows.len(), 2, "{out}");
    assert!(
        rows[0].contains("frontend") && rows[1].contains("loop closure"),
        "{out}"
    );
    // ATE after alignment (the last cell), measured: frontend 0.042 m, global SLAM
    // 0.045 m (0.040 m with 60-node submaps).
    for (row, limit) in rows.iter().zip([0.07, 0.06]) {
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        // Seattle's odometry is its corrected poses: the bench synthesises odometry.
        assert_eq!((cells[3], cells[4]), ("synthetic", "241"), "{row}");
        let ate: f64 = cells[cells.len() - 2].parse().unwrap();
        assert!(ate < limit, "{row}");
        // Revisit consistency, measured: frontend 0.0050 m, loop closure 0.0060 m,
        // both below the corrected poses' 0.0071 m.
        let revisits: f64 = cells[11].parse().unwrap();
        assert!(revisits < 0.0071, "{row}");
    }
    assert!(
        out.contains("The reference poses score: seattle-corrected 0.0071."),
        "{out}"
    );
    // Loop precision against the corrected poses, measured 1.00 (114/114; 94/94 with
    // 60-node submaps); judged from each submap's first scan, as the bench once did,
    // it was 0.88.
    let cells: Vec<&str> = rows[1].split('|').map(str::trim).collect();
    let (share, counts) = cells[9].split_once(' ').unwrap();
    let judged: usize = counts
        .trim_matches(|c| c == '(' || c == ')')
        .split('/')
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(share.parse::<f64>().unwrap() >= 0.97, "{}", rows[1]);
    assert!(judged >= 80, "{}", rows[1]);
    // The refused candidates judged the same way, by the first check each failed
    // (measured: refinement 21/102, seen from behind 8/10, implausible 0/0, ambiguous
    // 17/21).
    let label = "implausible, ambiguous): seattle-corrected ";
    let refused = out
        .split_once(label)
        .map(|(_, rest)| rest.split(['.', '\n']).next().unwrap_or(""))
        .unwrap_or_else(|| panic!("no refused candidates in {out}"));
    let counts: Vec<(usize, usize)> = refused
        .split(", ")
        .filter_map(|c| {
            let (g, n) = c.split_once('/')?;
            Some((g.parse().ok()?, n.parse().ok()?))
        })
        .collect();
    assert!(
        counts.len() == 4 && counts.iter().all(|(g, n)| g <= n) && counts[0].1 > 0,
        "{refused}"
    );
    assert!(std::fs::read_to_string(dir.join("report.md"))
        .unwrap()
        .contains("| seattle"));
    for mode in ["frontend", "loop-closure"] {
        assert!(
            dir.join("seattle-corrected")
                .join(mode)
                .join("map.png")
                .is_file(),
            "{mode}"
        );
    }
}
