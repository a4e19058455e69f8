//! `lislam bench datasets`: every log in a data folder mapped with and without loop
//! closure, with speed and accuracy in one table beside the published figures.

use crate::config::{RunConfig, SyntheticOdometry};
use crate::eval_cmd::{read_scan_points, read_tum};
use crate::map_cmd::{
    map_log, read_log_reference, JudgedLoopEdge, LogReference, Replay, RAW_POSES_REVISITS,
};
use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use lislam_core::global::Refusal;
use lislam_io::consistency::{revisit_consistency, ConsistencyOptions};
use lislam_io::metrics::{
    parse_relations, reference_metric, relation_errors, relations_metric, relations_metric_with,
    Relation, RelativeErrors, SamePose, ScoredRelations, Trajectory,
};
use lislam_io::relation_check::{check_relations, CheckedRelations, RelationCheckOptions};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Map every log in the data folder with and without loop closure; print one table
    /// and write it, with every map as PNG, to the output folder.
    Datasets(DatasetsArgs),
}

/// Arguments of `lislam bench datasets`.
#[derive(Debug, Args)]
pub struct DatasetsArgs {
    /// The data folder (each log's folder may hold a `.relations` file).
    #[arg(long, default_value = "../shared/data")]
    pub data: PathBuf,
    /// Output folder: one subfolder per log and mode, and `report.md`.
    #[arg(short, long, default_value = "out/bench")]
    pub output: PathBuf,
    /// Only logs whose file name contains this.
    #[arg(long)]
    pub only: Option<String>,
    /// A TOML configuration applied to every run.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The odometry each log is mapped with (`[synthetic_odometry]` in `--config` sets
    /// the noise and seed of synthetic odometry).
    #[arg(long, value_enum, default_value_t = OdometryArg::Auto)]
    pub odometry: OdometryArg,
    /// Map each log given synthetic odometry this many times, with the seeds from
    /// `[synthetic_odometry] seed` (default 1) up, and report each run and, per log,
    /// mode and seed, the mean and worst: a run's figures can swing with the noise
    /// drawn (see the README), and one seed is one draw.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100))]
    pub seeds: u64,
}

/// Which odometry `lislam bench datasets` maps a log with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OdometryArg {
    /// The log's own, except where every scan's odometry is its reference pose (the
    /// corrected logs: Intel, ACES, Radish): there, synthetic odometry (as
    /// `lislam map --synthetic-odometry`), since a run fed the reference follows it.
    Auto,
    /// The log's own, even where it is the reference.
    Log,
    /// Synthetic odometry from the reference poses, for every log that has them.
    Synthetic,
    /// None: constant-velocity prediction.
    None,
}

/// What the bench's odometry column says of a run.
fn odometry_label(config: &RunConfig) -> &'static str {
    if !config.slam.motion.use_odometry {
        "none"
    } else if config.synthetic_odometry.is_some() {
        "synthetic"
    } else {
        "log"
    }
}

/// How far apart (s) a scan's stamp and a reference pose's may be to pair them: the
/// trajectories written and the references read carry the log's own stamps.
const PAIRING_TOLERANCE: f64 = 0.01;

/// Published relations-metric figures (translational error, m, mean +- std), for the
/// benchmark logs they exist for, by the start of the log's name: Kuemmerle et al.
/// (2009, Table I: scan matching, RBPF with 50 particles, graph mapping) and Hess et
/// al. (2016, Table I: Cartographer). MIT CSAIL's and Freiburg 79's are the figures
/// issue 5 sets as targets (their logs are not in ../shared; a data folder that holds
/// them gets them beside its rows).
const PUBLISHED: &[(&str, &str)] = &[
    (
        "intel",
        "SM 0.220+-0.296, RBPF 0.070+-0.083, GM 0.031+-0.026 (Kuemmerle 2009); Cartographer 0.0229+-0.0239",
    ),
    (
        "aces",
        "SM 0.173+-0.614, RBPF 0.060+-0.049, GM 0.044+-0.044 (Kuemmerle 2009); Cartographer 0.0375+-0.0426",
    ),
    ("mit-csail", "GM 0.004 (Kuemmerle 2009); Cartographer 0.0319"),
    ("csail", "GM 0.004 (Kuemmerle 2009); Cartographer 0.0319"),
    ("fr079", "Cartographer 0.0452"),
];

/// What a log's file name ends with: CARMEN text (`.log`, and `.clf`, the CARMEN log
/// file of the Freiburg SLAM benchmark's downloads), plain or gzip, BreezySLAM `.dat`,
/// ROS 1 `.bag`.
const LOG_ENDINGS: [&str; 6] = [".log", ".log.gz", ".clf", ".clf.gz", ".dat", ".bag"];

/// Log files under `data`, sorted, skipping folders of raw sensor captures.
fn find_logs(data: &Path) -> Result<Vec<PathBuf>> {
    let mut logs = Vec::new();
    let mut dirs = vec![data.to_path_buf()];
    while let Some(d) = dirs.pop() {
        let entries =
            std::fs::read_dir(&d).with_context(|| format!("cannot read {}", d.display()))?;
        for e in entries {
            let p = e
                .with_context(|| format!("cannot read {}", d.display()))?
                .path();
            let name = p
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_string();
            if p.is_dir() {
                dirs.push(p);
            } else if LOG_ENDINGS.iter().any(|x| name.ends_with(x)) {
                logs.push(p);
            }
        }
    }
    logs.sort();
    Ok(logs)
}

/// The `.relations` file beside a log: `NAME.relations` for `NAME.*`, else the only one
/// in the folder.
fn relations_for(log: &Path) -> Option<PathBuf> {
    let dir = log.parent()?;
    let name = log.file_name()?.to_str()?;
    let stem = name.split('.').next()?;
    let direct = dir.join(format!("{stem}.relations"));
    if direct.is_file() {
        return Some(direct);
    }
    let all: Vec<PathBuf> = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "relations"))
        .collect();
    (all.len() == 1).then(|| all[0].clone())
}

/// The offset (s) to subtract from relation stamps so that they meet the trajectory's:
/// 0 when they already do, else the one pairing the most relations, tried from the
/// first relation against each of the first scans (benchmark logs may store stamps
/// relative to the start while relations keep absolute ones).
pub fn guess_time_offset(trajectory: &Trajectory, relations: &[Relation]) -> f64 {
    let count = |offset: f64| relations_metric(trajectory, relations, offset, 0.01).used;
    if count(0.0) > 0 || trajectory.is_empty() {
        return 0.0;
    }
    // Votes for offsets (10 ms bins) pairing a relation's first stamp with a scan.
    let mut votes: std::collections::HashMap<i64, usize> = std::collections::HashMap::new();
    for r in relations.iter().take(100) {
        for s in &trajectory.stamps {
            *votes.entry((r.t1.0 - s.0) / 10_000_000).or_default() += 1;
        }
    }
    let Some((_, bin)) = votes.into_iter().map(|(b, n)| (n, b)).max() else {
        return 0.0;
    };
    // The median of the exact differences in and beside the winning bin.
    let mut exact: Vec<i64> = Vec::new();
    for r in relations.iter().take(100) {
        for s in &trajectory.stamps {
            let d = r.t1.0 - s.0;
            if (d / 10_000_000 - bin).abs() <= 1 {
                exact.push(d);
            }
        }
    }
    exact.sort_unstable();
    let offset = exact.get(exact.len() / 2).map_or(0.0, |d| *d as f64 * 1e-9);
    if count(offset) > 0 {
        offset
    } else {
        0.0
    }
}

struct Row {
    dataset: String,
    mode: &'static str,
    odometry: &'static str,
    /// The synthetic odometry's seed, when more than one is run.
    seed: Option<u64>,
    scans: usize,
    wall: f64,
    realtime: f64,
    relations: Option<String>,
    /// Revisit consistency's median (m, see `lislam_io::consistency`).
    revisits: Option<f64>,
    rpe: Option<f64>,
    ate: Option<f64>,
    loops: Option<usize>,
    /// Loop edges within 0.3 m and 3 deg of the reference, of those with reference
    /// poses at both ends.
    precision: Option<(usize, usize)>,
    /// The loop candidates refused, judged as `precision` judges an edge, by the
    /// check that refused them (in the order of [`REFUSALS`]).
    refused: Option<[(usize, usize); 4]>,
}

/// The checks a loop candidate can fail, in the order they run (a candidate counts
/// under the first it fails, see [`Refusal`]) and the report lists them.
const REFUSALS: [(Refusal, &str); 4] = [
    (Refusal::Refinement, "refinement"),
    (Refusal::SeenFromBehind, "seen from behind"),
    (Refusal::Implausible, "implausible"),
    (Refusal::Ambiguous, "ambiguous"),
];

/// Runs `lislam bench datasets`.
pub fn run(cmd: &BenchCommand) -> Result<()> {
    let BenchCommand::Datasets(args) = cmd;
    let base = match &args.config {
        Some(p) => RunConfig::load(p)?,
        None => RunConfig::default(),
    };
    let logs = find_logs(&args.data)?;
    anyhow::ensure!(
        !logs.is_empty(),
        "no logs (.log, .log.gz, .dat, .bag) under {}",
        args.data.display()
    );
    let stop = AtomicBool::new(false);
    let mut rows = Vec::new();
    // Per log with relations: (dataset, relations checked against its scans, refused,
    // the scans' own answer on the ones scored, all and not refused).
    let mut checks: Vec<(String, usize, usize, [RelativeErrors; 2])> = Vec::new();
    // Per log with reference poses: (dataset, the revisit consistency of those poses).
    let mut reference_revisits: Vec<(String, f64)> = Vec::new();
    // Per log whose pose fields are its raw odometry: (dataset, their revisit
    // consistency, see `RAW_POSES_REVISITS`).
    let mut raw_poses: Vec<(String, f64)> = Vec::new();
    for log in &logs {
        let name = log
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("log")
            .to_string();
        if args
            .only
            .as_ref()
            .is_some_and(|o| !name.contains(o.as_str()))
        {
            continue;
        }
        let dataset = name.split('.').next().unwrap_or(&name).to_string();
        // One pass over the log for its reference poses and the odometry check.
        let LogReference {
            poses,
            odometry_is_reference,
        } = read_log_reference(log, &base.reader)
            .with_context(|| format!("cannot read {}", log.display()))?;
        let mut reference = Some(poses).filter(|t| t.len() >= 2);
        // The log's scans, once: for the relations check and revisit consistency.
        let scans = read_scan_points(log, &base.reader)?;
        let scan_points: Vec<&[lislam_core::Point2]> =
            scans.iter().map(|(_, p)| p.as_slice()).collect();
        let scan_stamps: Vec<lislam_core::Stamp> = scans.iter().map(|(s, _)| *s).collect();
        let revisits = |t: &Trajectory| {
            let (poses, _) = t.poses_at(&scan_stamps, PAIRING_TOLERANCE);
            revisit_consistency(&scan_points, &poses, &ConsistencyOptions::default())
                .map(|c| c.median)
        };
        let mut odometry_is_reference = odometry_is_reference;
        match reference.as_ref().and_then(revisits) {
            Some(m) if odometry_is_reference && m >= RAW_POSES_REVISITS => {
                raw_poses.push((dataset.clone(), m));
                reference = None;
                odometry_is_reference = false;
            }
            Some(m) => reference_revisits.push((dataset.clone(), m)),
            None => {}
        }
        // The reference's pose of each scan, once per log: what every run's loop
        // edges are judged against.
        let reference_at_scans = reference
            .as_ref()
            .map(|r| r.poses_at(&scan_stamps, PAIRING_TOLERANCE).0);
        let relations = match relations_for(log) {
            Some(p) => {
                let text = std::fs::read_to_string(&p)
                    .with_context(|| format!("cannot read {}", p.display()))?;
                Some(parse_relations(&text, &p)?)
            }
            None => None,
        };
        // The relations checked against the log's scans, once per log: the check does
        // not depend on the run (`relation_check`), only on the clock of the stamps,
        // which every run's trajectory shares with the log.
        let mut checked: Option<CheckedRelations> = None;
        // `[synthetic_odometry]` of `--config` sets the noise and seed; whether a log
        // gets synthetic odometry is `--odometry`'s to say.
        let mut log_config = base.clone();
        log_config.synthetic_odometry = None;
        match args.odometry {
            OdometryArg::Log => {}
            OdometryArg::None => log_config.slam.motion.use_odometry = false,
            OdometryArg::Synthetic | OdometryArg::Auto => {
                let synthesise = reference.is_some()
                    && (args.odometry == OdometryArg::Synthetic || odometry_is_reference);
                if synthesise {
                    log_config.synthetic_odometry =
                        Some(base.synthetic_odometry.unwrap_or_default());
                }
            }
        }
        // The seeds to run: `--seeds` of them with synthetic odometry; a log mapped
        // with its own odometry or none is run once, there being no noise to draw.
        let seeds: Vec<Option<u64>> = match log_config.synthetic_odometry {
            Some(s) if args.seeds > 1 => (0..args.seeds)
                .map(|k| Some(s.seed.wrapping_add(k)))
                .collect(),
            _ => vec![None],
        };
        let runs = seeds
            .iter()
            .flat_map(|seed| [("frontend", false), ("loop closure", true)].map(|m| (*seed, m)));
        for (seed, (mode, enabled)) in runs {
            let mut config = log_config.clone();
            config.loop_closure.enabled = enabled;
            let folder = if enabled { "loop-closure" } else { "frontend" };
            let (folder, label) = match seed {
                Some(k) => {
                    if let Some(s) = config.synthetic_odometry.as_mut() {
                        s.seed = k;
                    }
                    (format!("{folder}-seed{k}"), format!("{mode}, seed {k}"))
                }
                None => (folder.to_string(), mode.to_string()),
            };
            let out = args.output.join(&dataset).join(folder);
            eprintln!("{dataset}: {label} ...");
            let s = map_log(
                log,
                &out,
                &config,
                None,
                false,
                &stop,
                &mut Replay {
                    judge_loops: true,
                    ..Replay::default()
                },
            )
            .with_context(|| format!("mapping {} failed", log.display()))?;
            let trajectory = read_tum(&out.join("trajectory.tum"))?;
            // Scored once for the metric, the relations the scans do not refuse and,
            // on the first run, the scans' own answer.
            let scored = relations.as_ref().map(|r| {
                let offset = guess_time_offset(&trajectory, r);
                let scored = relation_errors(&trajectory, r, offset, 0.01, SamePose::LeaveOut);
                (offset, scored)
            });
            if let (Some(r), Some((offset, scored)), None) = (&relations, &scored, &checked) {
                let c = check_relations(r, &scans, *offset, 0.01, &RelationCheckOptions::default());
                // The scans' own answer on the relations the table scores, all and
                // those they do not refuse (the same for every run of the log: its
                // stamps are the log's).
                let own = |s: &ScoredRelations| c.refit_errors(r, s).summary();
                let refits = [own(scored), own(&scored.retain(|k| !c.refuses(k)))];
                checks.push((dataset.clone(), c.fits.len(), c.refused(), refits));
                checked = Some(c);
            }
            let relations_text =
                relations
                    .as_ref()
                    .zip(scored.as_ref())
                    .map(|(r, (offset, scored))| {
                        let offset = *offset;
                        let m = scored.summary();
                        let mut text = format!(
                            "{:.3}+-{:.3} m, {:.2}+-{:.2} deg ({})",
                            m.translation.mean,
                            m.translation.std,
                            m.rotation_deg.mean,
                            m.rotation_deg.std,
                            m.used
                        );
                        // The figure with the relations through shared poses beside it, so
                        // that the table still shows what every earlier run reported.
                        if m.shared_pose > 0 {
                            let with = relations_metric_with(
                                &trajectory,
                                r,
                                offset,
                                0.01,
                                SamePose::ScoreShared,
                            );
                            text += &format!(
                                "; {} with shared poses: {:.3} m, {:.2} deg",
                                with.used, with.translation.mean, with.rotation_deg.mean
                            );
                        }
                        // And on the relations the scans do not refuse.
                        if let Some(c) = checked.as_ref().filter(|c| c.refused() > 0) {
                            let kept = scored.retain(|k| !c.refuses(k)).summary();
                            text += &format!(
                                "; {} the scans do not refuse: {:.3} m, {:.2} deg",
                                kept.used, kept.translation.mean, kept.rotation_deg.mean
                            );
                        }
                        text
                    });
            let reference_report = reference
                .as_ref()
                .and_then(|r| reference_metric(&trajectory, r, PAIRING_TOLERANCE, 1).ok());
            rows.push(Row {
                dataset: dataset.clone(),
                mode,
                odometry: odometry_label(&config),
                seed,
                scans: s.scans,
                wall: s.wall,
                realtime: if s.log_seconds > 0.0 {
                    s.log_seconds / s.wall.max(1e-9)
                } else {
                    0.0
                },
                relations: relations_text,
                revisits: revisits(&trajectory),
                rpe: reference_report.map(|r| r.rpe.translation.mean),
                ate: reference_report.map(|r| r.ate_rmse),
                loops: s.loops.map(|l| l.loops),
                precision: reference_at_scans
                    .as_deref()
                    .filter(|_| enabled)
                    .map(|r| loop_precision(&s.loop_edges, r)),
                refused: reference_at_scans
                    .as_deref()
                    .filter(|_| enabled)
                    .map(|r| refused_precision(&s.refused, r)),
            });
        }
    }
    let noise = base.synthetic_odometry.unwrap_or_default();
    let synthesised = rows.iter().any(|r| r.odometry == "synthetic");
    let report = table(
        &rows,
        synthesised.then_some(&noise),
        &checks,
        &reference_revisits,
        &raw_poses,
    );
    outln!("{report}");
    std::fs::create_dir_all(&args.output)
        .with_context(|| format!("cannot create {}", args.output.display()))?;
    let path = args.output.join("report.md");
    std::fs::write(&path, &report).with_context(|| format!("cannot write {}", path.display()))?;
    outln!(
        "wrote {} and a map.png per run under {}",
        path.display(),
        args.output.display()
    );
    Ok(())
}

/// Loop edges that agree with the reference's relative pose of the same two scans
/// (within 0.3 m and 3 deg), of the edges whose scans the reference has: `reference`
/// holds the reference's pose of each scan read, by the scan's index in the log
/// ([`Trajectory::poses_at`], as for every other comparison). Each edge is judged
/// from the submap's scan nearest the match, so that the submap's own drift from its
/// first scan to the place matched is not counted against the edge.
fn loop_precision<'a>(
    edges: impl IntoIterator<Item = &'a JudgedLoopEdge>,
    reference: &[Option<lislam_core::Pose2>],
) -> (usize, usize) {
    let find = |index: usize| reference.get(index).copied().flatten();
    let mut good = 0;
    let mut judged = 0;
    for e in edges {
        let (Some(ra), Some(rb)) = (find(e.near), find(e.node)) else {
            continue;
        };
        judged += 1;
        let err = ra.between(rb).between(e.measurement);
        if err.translation().norm() <= 0.3 && err.theta.abs() <= 3f64.to_radians() {
            good += 1;
        }
    }
    (good, judged)
}

/// The refused loop candidates that agree with the reference, judged as
/// [`loop_precision`] judges an edge, of those the reference has, by the check that
/// refused them (in the order of [`REFUSALS`]): how many right matches each check
/// throws away.
fn refused_precision(
    refused: &[(Refusal, JudgedLoopEdge)],
    reference: &[Option<lislam_core::Pose2>],
) -> [(usize, usize); 4] {
    REFUSALS.map(|(kind, _)| {
        let of_kind = refused.iter().filter(|(r, _)| *r == kind).map(|(_, e)| e);
        loop_precision(of_kind, reference)
    })
}

fn table(
    rows: &[Row],
    synthetic: Option<&SyntheticOdometry>,
    checks: &[(String, usize, usize, [RelativeErrors; 2])],
    reference_revisits: &[(String, f64)],
    raw_poses: &[(String, f64)],
) -> String {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "| dataset | mode | odometry | scans | wall s | scans/s | x real time | loop edges | loop precision | relations (trans, rot, used) | revisits median m | RPE vs reference m | ATE vs reference m |"
    );
    let _ = writeln!(
        t,
        "|---|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|"
    );
    let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
    for r in rows {
        let _ = writeln!(
            t,
            "| {} | {} | {} | {} | {:.2} | {:.0} | {} | {} | {} | {} | {} | {} | {} |",
            r.dataset,
            r.mode,
            match r.seed {
                Some(k) => format!("{}, seed {k}", r.odometry),
                None => r.odometry.to_string(),
            },
            r.scans,
            r.wall,
            r.scans as f64 / r.wall.max(1e-9),
            if r.realtime > 0.0 {
                format!("{:.0}", r.realtime)
            } else {
                "-".into()
            },
            r.loops.map_or("-".to_string(), |l| l.to_string()),
            match r.precision {
                Some((g, n)) if n > 0 => format!("{:.2} ({g}/{n})", g as f64 / n as f64),
                _ => "-".to_string(),
            },
            r.relations.as_deref().unwrap_or("-"),
            opt(r.revisits, 4),
            opt(r.rpe, 3),
            opt(r.ate, 3),
        );
    }
    if let Some(noise) = synthetic {
        let seeds = match (
            rows.iter().filter_map(|r| r.seed).min(),
            rows.iter().filter_map(|r| r.seed).max(),
        ) {
            (Some(a), Some(b)) if a < b => format!("{}, seeds {a}-{b}", noise.describe_noise()),
            _ => noise.describe(),
        };
        let _ = writeln!(
            t,
            "\nOdometry \"synthetic\": integrated from the reference poses with seeded noise ({seeds})."
        );
    }
    for (dataset, checked, refused, refits) in checks.iter().filter(|c| c.2 > 0) {
        let o = RelationCheckOptions::default();
        let _ = writeln!(
            t,
            "\nRelations checked against the scans they name ({dataset}): of {checked} on two \
             scans of the log, {refused} are refused by them, the ICP from the relation's own \
             pose laying more than {:.0} % more of the second scan within {} m of the first \
             (`lislam eval relations --log`); \"the scans do not refuse\" scores the others. \
             The scans' own answer (each pair's ICP from the relation's pose, no map, no other \
             scan) scores {:.3} m, {:.2} deg on the {} the table scores and {:.3} m, {:.2} deg \
             on the {} of them not refused: what the two scans alone make of the relations.",
            o.refused_gain * 100.0,
            o.inlier_distance,
            refits[0].translation.mean,
            refits[0].rotation_deg.mean,
            refits[0].used,
            refits[1].translation.mean,
            refits[1].rotation_deg.mean,
            refits[1].used
        );
    }
    if !reference_revisits.is_empty() {
        let o = ConsistencyOptions::default();
        let list: Vec<String> = reference_revisits
            .iter()
            .map(|(d, m)| format!("{d} {m:.4}"))
            .collect();
        let _ = writeln!(
            t,
            "\nRevisits: the median distance (m) of a point to the nearest point of a scan at \
             least {} scans away in the log (another pass over the place), within {} m, from \
             the log's own scans (`lislam eval consistency`); it compares trajectories of one \
             log without a reference. The reference poses score: {}.",
            o.gap,
            o.radius,
            list.join(", ")
        );
    }
    if !raw_poses.is_empty() {
        let list: Vec<String> = raw_poses
            .iter()
            .map(|(d, m)| format!("{d} {m:.4}"))
            .collect();
        let _ = writeln!(
            t,
            "\nRaw odometry: every scan's odometry is its pose fields, and those poses hold \
             the scans together no better than dead reckoning does (revisits' median, m: \
             {}; a corrected log's are below {RAW_POSES_REVISITS}): they are the log's \
             odometry, not a reference. Mapped with them as odometry; no RPE, ATE or loop \
             precision.",
            list.join(", ")
        );
    }
    let refused: Vec<String> = rows
        .iter()
        .filter_map(|r| {
            let counts = r.refused?;
            let seed = r.seed.map_or(String::new(), |k| format!(" seed {k}"));
            let each: Vec<String> = counts.iter().map(|(g, n)| format!("{g}/{n}")).collect();
            Some(format!("{}{seed} {}", r.dataset, each.join(", ")))
        })
        .collect();
    if !refused.is_empty() {
        let kinds: Vec<&str> = REFUSALS.iter().map(|(_, name)| *name).collect();
        let _ = writeln!(
            t,
            "\nRefused loop candidates the reference agrees with, judged as loop precision \
             judges an edge, by the check that refused them, the first each failed ({}): {}.",
            kinds.join(", "),
            refused.join("; ")
        );
    }
    t.push_str(&over_seeds(rows));
    let published: Vec<_> = PUBLISHED
        .iter()
        .filter(|(name, _)| rows.iter().any(|r| r.dataset.starts_with(name)))
        .collect();
    if !published.is_empty() {
        let _ = writeln!(
            t,
            "\nPublished relations-metric figures (translational error, m):"
        );
        for (name, text) in published {
            let _ = writeln!(t, "- {name}: {text}");
        }
    }
    t
}

/// With more than one seed: per mode and seed, the ATE summed over the logs run with
/// every seed; and per log and mode, the mean and worst ATE over the seeds. Empty with
/// one seed.
fn over_seeds(rows: &[Row]) -> String {
    let mut seeds: Vec<u64> = rows.iter().filter_map(|r| r.seed).collect();
    seeds.sort_unstable();
    seeds.dedup();
    if seeds.len() < 2 {
        return String::new();
    }
    let mut t = String::new();
    // The logs with an ATE for every seed in both modes, in table order.
    let mut logs: Vec<&str> = Vec::new();
    for r in rows {
        if !logs.contains(&r.dataset.as_str()) {
            logs.push(&r.dataset);
        }
    }
    let ate = |log: &str, mode: &str, seed: u64| {
        rows.iter()
            .find(|r| r.dataset == log && r.mode == mode && r.seed == Some(seed))
            .and_then(|r| r.ate)
    };
    let modes = ["frontend", "loop closure"];
    logs.retain(|log| {
        modes
            .iter()
            .all(|m| seeds.iter().all(|k| ate(log, m, *k).is_some()))
    });
    if logs.is_empty() {
        return t;
    }
    let _ = writeln!(
        t,
        "\nATE vs reference summed over the {} log{} run with seeds {}-{} (m):",
        logs.len(),
        if logs.len() == 1 { "" } else { "s" },
        seeds[0],
        seeds[seeds.len() - 1]
    );
    for mode in modes {
        let sums: Vec<f64> = seeds
            .iter()
            .map(|k| logs.iter().filter_map(|l| ate(l, mode, *k)).sum())
            .collect();
        let mean = sums.iter().sum::<f64>() / sums.len() as f64;
        let each: Vec<String> = sums.iter().map(|v| format!("{v:.3}")).collect();
        let _ = writeln!(t, "- {mode}: {} (mean {mean:.3})", each.join(", "));
    }
    let _ = writeln!(t, "\n| dataset | mode | ATE mean m | ATE worst m |");
    let _ = writeln!(t, "|---|---|---:|---:|");
    for log in &logs {
        for mode in modes {
            let v: Vec<f64> = seeds.iter().filter_map(|k| ate(log, mode, *k)).collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let worst = v.iter().copied().fold(0.0, f64::max);
            let _ = writeln!(t, "| {log} | {mode} | {mean:.3} | {worst:.3} |");
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use lislam_core::{Pose2, Stamp};

    #[test]
    fn the_benchmarks_clf_logs_are_found_with_their_relations() {
        let d = tempfile::tempdir().unwrap();
        let mk = |name: &str| {
            let p = d.path().join(name);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(&p, "").unwrap();
        };
        for name in [
            "aces/aces.clf",
            "aces/aces.relations",
            "mit/csail.corrected.clf.gz",
            "mit/mit-csail.relations",
            "fr079/fr079.log",
            "fr079/notes.txt",
            "mines/exp1.dat",
        ] {
            mk(name);
        }
        let found: Vec<String> = find_logs(d.path())
            .unwrap()
            .iter()
            .map(|p| p.strip_prefix(d.path()).unwrap().display().to_string())
            .collect();
        assert_eq!(
            found,
            [
                "aces/aces.clf",
                "fr079/fr079.log",
                "mines/exp1.dat",
                "mit/csail.corrected.clf.gz"
            ]
        );
        let rel = |log: &str| {
            relations_for(&d.path().join(log)).map(|p| p.file_name().unwrap().to_owned())
        };
        assert_eq!(rel("aces/aces.clf").unwrap(), "aces.relations");
        // Named otherwise, the folder's only relations file.
        assert_eq!(
            rel("mit/csail.corrected.clf.gz").unwrap(),
            "mit-csail.relations"
        );
        assert_eq!(rel("fr079/fr079.log"), None);
    }

    fn row(dataset: &str, mode: &'static str, seed: Option<u64>, ate: Option<f64>) -> Row {
        Row {
            dataset: dataset.into(),
            mode,
            odometry: "synthetic",
            seed,
            scans: 10,
            wall: 1.0,
            realtime: 0.0,
            relations: None,
            revisits: None,
            rpe: None,
            ate,
            loops: None,
            precision: None,
            refused: None,
        }
    }

    #[test]
    fn the_published_figures_stand_beside_the_logs_they_are_for() {
        let rows = [
            row("csail", "loop closure", None, None),
            row("fr079-complete", "loop closure", None, None),
            row("seattle-corrected", "loop closure", None, None),
        ];
        let t = table(&rows, None, &[], &[], &[]);
        assert!(
            t.contains("- csail: GM 0.004 (Kuemmerle 2009); Cartographer 0.0319"),
            "{t}"
        );
        assert!(t.contains("- fr079: Cartographer 0.0452"), "{t}");
        assert!(!t.contains("- intel:") && !t.contains("- aces:"), "{t}");
    }

    #[test]
    fn the_seeds_are_summed_per_mode_and_summarised_per_log() {
        let mut rows = Vec::new();
        for (seed, a, b) in [(1, 0.1, 2.0), (2, 0.3, 4.0)] {
            for (mode, scale) in [("frontend", 10.0), ("loop closure", 1.0)] {
                rows.push(row("a", mode, Some(seed), Some(a * scale)));
                rows.push(row("b", mode, Some(seed), Some(b * scale)));
            }
        }
        // A log without a reference is left out of the sums.
        rows.push(row("c", "frontend", None, None));
        let t = over_seeds(&rows);
        assert!(
            t.contains("summed over the 2 logs run with seeds 1-2"),
            "{t}"
        );
        assert!(
            t.contains("- frontend: 21.000, 43.000 (mean 32.000)"),
            "{t}"
        );
        assert!(
            t.contains("- loop closure: 2.100, 4.300 (mean 3.200)"),
            "{t}"
        );
        assert!(t.contains("| a | loop closure | 0.200 | 0.300 |"), "{t}");
        assert!(t.contains("| b | frontend | 30.000 | 40.000 |"), "{t}");
        assert!(!t.contains("| c |"), "{t}");
        // One seed: nothing to add to the table.
        let one: Vec<Row> = rows.into_iter().filter(|r| r.seed != Some(2)).collect();
        assert!(over_seeds(&one).is_empty());
    }

    #[test]
    fn the_time_offset_of_relative_stamps_is_found() {
        let mut t = Trajectory::default();
        for k in 0..50 {
            t.stamps.push(Stamp(k * 1_000_000_000 + 337_000_000));
            t.poses.push(Pose2::new(k as f64, 0.0, 0.0));
        }
        let offset = 976_052_857_000_000_000i64;
        let relations: Vec<Relation> = (0..40)
            .map(|k| Relation {
                t1: Stamp(offset + t.stamps[k].0),
                t2: Stamp(offset + t.stamps[k + 1].0),
                delta: Pose2::new(1.0, 0.0, 0.0),
            })
            .collect();
        let found = guess_time_offset(&t, &relations);
        assert!((found - 976_052_857.0).abs() < 1e-3, "{found}");
        assert_eq!(relations_metric(&t, &relations, found, 0.01).used, 40);
    }

    /// A reference of `n` poses along x at 1 m apart, turning 0.01 rad each.
    fn along_x(n: usize, stamps: impl Fn(usize) -> i64) -> Trajectory {
        let mut t = Trajectory::default();
        for k in 0..n {
            t.stamps.push(Stamp(stamps(k)));
            t.poses.push(Pose2::new(k as f64, 0.0, 0.01 * k as f64));
        }
        t
    }

    fn edge(reference: &Trajectory, a: usize, b: usize, off: Pose2) -> JudgedLoopEdge {
        let z = reference.poses[a].between(reference.poses[b]) * off;
        JudgedLoopEdge {
            near: a,
            node: b,
            measurement: z,
        }
    }

    /// The reference's pose of each of `n` scans stamped as the reference is.
    fn at_scans(reference: &Trajectory, n: usize) -> Vec<Option<Pose2>> {
        let last = reference.stamps.len() - 1;
        let stamps: Vec<Stamp> = (0..n).map(|k| reference.stamps[k.min(last)]).collect();
        reference.poses_at(&stamps, PAIRING_TOLERANCE).0
    }

    #[test]
    fn refused_candidates_are_judged_by_the_check_that_refused_them() {
        let reference = along_x(30, |k| k as i64 * 1_000_000_000);
        let right = edge(&reference, 2, 20, Pose2::new(0.1, 0.0, 0.01));
        let wrong = edge(&reference, 3, 25, Pose2::new(0.5, 0.0, 0.0));
        let refused = [
            (Refusal::Refinement, right),
            (Refusal::Refinement, wrong),
            (Refusal::SeenFromBehind, right),
            (Refusal::Ambiguous, wrong),
        ];
        let poses = at_scans(&reference, 30);
        assert_eq!(
            refused_precision(&refused, &poses),
            [(1, 2), (1, 1), (0, 0), (0, 1)]
        );
        let t = table(
            &[Row {
                refused: Some([(1, 2), (1, 1), (0, 0), (0, 1)]),
                ..row("acapulco", "loop closure", Some(1), None)
            }],
            None,
            &[],
            &[],
            &[],
        );
        assert!(
            t.contains("the first each failed (refinement, seen from behind, implausible, ambiguous): acapulco seed 1 1/2, 1/1, 0/0, 0/1."),
            "{t}"
        );
    }

    #[test]
    fn loop_precision_counts_the_edges_the_reference_agrees_with() {
        let reference = along_x(30, |k| k as i64 * 1_000_000_000);
        let edges = [
            edge(&reference, 2, 20, Pose2::IDENTITY),
            edge(&reference, 3, 25, Pose2::new(0.1, -0.1, 0.02)),
            // Off by 0.5 m and by 5 deg: wrong.
            edge(&reference, 4, 26, Pose2::new(0.5, 0.0, 0.0)),
            edge(&reference, 5, 27, Pose2::new(0.0, 0.0, 0.09)),
        ];
        let poses = at_scans(&reference, 30);
        assert_eq!(loop_precision(&edges, &poses), (2, 4));
        // A scan the reference does not have is not judged.
        let mut unknown = edges[0];
        unknown.node = 30;
        assert_eq!(loop_precision(&[unknown], &poses), (0, 0));
        let mut missing = poses.clone();
        missing[20] = None;
        assert_eq!(loop_precision(&edges, &missing), (1, 3));
    }

    #[test]
    fn loop_precision_pairs_by_index_when_the_stamps_do_not_increase() {
        // Stamps running backwards, as in the infinite-corridor log.
        let reference = along_x(30, |k| -(k as i64) * 1_000_000_000);
        let edges = [
            edge(&reference, 2, 20, Pose2::IDENTITY),
            edge(&reference, 4, 26, Pose2::new(0.5, 0.0, 0.0)),
        ];
        assert_eq!(loop_precision(&edges, &at_scans(&reference, 30)), (1, 2));
        // By index only when the reference has a pose for every scan read.
        assert_eq!(loop_precision(&edges, &at_scans(&reference, 31)), (0, 0));
    }
}
