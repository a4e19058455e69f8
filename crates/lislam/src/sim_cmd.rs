//! `lislam sim`, `lislam demo` and `lislam paper`: simulated runs with ground truth.

use crate::experiment::{self, updater_name, Checkpoint, RunResult};
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use lislam_core::{CellIndex, Point2, Pose2, ProbabilityGrid, SlamOptions, UpdaterKind};
use lislam_io::export::{
    map_yaml, pgm_bytes, png_rgb_bytes, write_atomic, write_map, write_tum, ExportOptions,
    MapRaster,
};
use lislam_io::log::carmen::robotlaser1_line;
use lislam_sim::motion::{MotionScript, OdometryNoise, Step};
use lislam_sim::{scenario, Scenario, SensorModel, Simulator, World};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Built-in scenarios.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ScenarioArg {
    /// Experiment 1: fixed sensor in the furnished room.
    Room,
    /// Experiment 2: hand-carried from the room through a door into a corridor.
    Walk,
    /// Experiment 3: three trees in wind, a 360 deg turn by hand.
    Trees,
}

/// Sensor presets.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum SensorArg {
    /// Hokuyo URG-04LX (682 beams, 240 deg, 5.6 m, 10 Hz).
    Urg04lx,
    /// Hokuyo UTM-30LX (1081 beams, 270 deg, 30 m, 40 Hz).
    Utm30lx,
}

/// Arguments of `lislam sim`.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Built-in scenario (ignored with --world).
    #[arg(long, value_enum, default_value = "walk")]
    pub scenario: ScenarioArg,
    /// Simulate your own floor plan: a ROS map_server map (map.yaml next to its PGM).
    #[arg(long)]
    pub world: Option<PathBuf>,
    /// With --world: waypoints "x,y;x,y;..." in metres; the sensor starts at the first,
    /// facing the second, and turns towards each in turn.
    #[arg(long, conflicts_with = "path_from")]
    pub path: Option<String>,
    /// With --world: follow a recorded trajectory instead (TUM, as `lislam map` writes
    /// it, or a log whose scans carry their poses), through its positions
    /// `--waypoint-spacing` apart.
    #[arg(long)]
    pub path_from: Option<PathBuf>,
    /// Distance (m) between the waypoints taken from --path-from.
    #[arg(long, default_value_t = 0.8)]
    pub waypoint_spacing: f64,
    /// Walking speed along --path (m/s).
    #[arg(long, default_value_t = 0.5)]
    pub speed: f64,
    /// Turn rate at --path waypoints (rad/s).
    #[arg(long, default_value_t = 1.0)]
    pub turn_rate: f64,
    /// Sensor preset.
    #[arg(long, value_enum, default_value = "urg04lx")]
    pub sensor: SensorArg,
    /// A TOML file overriding sensor parameters (the fields of the preset).
    #[arg(long)]
    pub sensor_config: Option<PathBuf>,
    /// Minutes for the fixed-sensor room scenario.
    #[arg(long, default_value_t = 1.0)]
    pub minutes: f64,
    /// Wind speed for the trees scenario (m/s).
    #[arg(long, default_value_t = 0.8)]
    pub wind: f64,
    /// Add wheel odometry with this heading drift (rad per metre).
    #[arg(long)]
    pub odometry_drift: Option<f64>,
    /// Random seed: the same seed gives the same log.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder.
    #[arg(short, long, default_value = "out/sim")]
    pub output: PathBuf,
}

/// The built-in scenario `s`.
pub fn builtin_scenario(s: ScenarioArg, minutes: f64, wind: f64, seed: u64) -> Scenario {
    match s {
        ScenarioArg::Room => scenario::experiment_fixed(minutes),
        ScenarioArg::Walk => scenario::experiment_walk(),
        ScenarioArg::Trees => scenario::experiment_trees(wind, seed),
    }
}

/// The positions of the trajectory in `file` (TUM or a log with poses), the first,
/// then each at least `spacing` m from the one before, and the last, as `--path`
/// waypoints.
fn waypoints_from(file: &Path, spacing: f64) -> Result<Vec<Point2>> {
    anyhow::ensure!(
        spacing.is_finite() && spacing > 0.0,
        "--waypoint-spacing must be positive, got {spacing}"
    );
    let trajectory = crate::eval_cmd::read_reference(file)
        .with_context(|| format!("cannot read --path-from {}", file.display()))?;
    let mut points: Vec<Point2> = Vec::new();
    for p in &trajectory.poses {
        let q = p.translation();
        if points.last().is_none_or(|l| l.distance(q) >= spacing) {
            points.push(q);
        }
    }
    // The end, where the thinning stopped short of it.
    if let (Some(end), Some(last)) = (trajectory.poses.last(), points.last()) {
        if points.len() >= 2 && last.distance(end.translation()) > 1e-3 {
            points.push(end.translation());
        }
    }
    anyhow::ensure!(
        points.len() >= 2,
        "--path-from {}: the trajectory moves less than --waypoint-spacing ({spacing} m)",
        file.display()
    );
    Ok(points)
}

/// The motion along `--path` waypoints ("x,y;x,y;..."), checked to stay in `world`'s
/// free space (see [`waypoint_script`]).
pub(crate) fn path_script(
    world: &World,
    path: &str,
    speed: f64,
    rate: f64,
) -> Result<MotionScript> {
    let mut pts = Vec::new();
    for (i, p) in path.split(';').filter(|s| !s.trim().is_empty()).enumerate() {
        let (x, y) = p
            .split_once(',')
            .with_context(|| format!("--path point {}: expected x,y, found {p:?}", i + 1))?;
        let x: f64 = x
            .trim()
            .parse()
            .with_context(|| format!("--path point {}: bad x {x:?}", i + 1))?;
        let y: f64 = y
            .trim()
            .parse()
            .with_context(|| format!("--path point {}: bad y {y:?}", i + 1))?;
        pts.push(Point2::new(x, y));
    }
    waypoint_script(world, &pts, speed, rate)
}

/// The motion through `pts`: the sensor starts at the first, facing the second, turns
/// towards each in turn at `rate` and walks to it at `speed`; refused where a leg
/// leaves `world`'s free space.
fn waypoint_script(world: &World, pts: &[Point2], speed: f64, rate: f64) -> Result<MotionScript> {
    anyhow::ensure!(pts.len() >= 2, "--path needs at least two points");
    let heading = |a: Point2, b: Point2| (b.y - a.y).atan2(b.x - a.x);
    let mut steps = Vec::new();
    let mut th = heading(pts[0], pts[1]);
    for w in pts.windows(2) {
        let h = heading(w[0], w[1]);
        let turn = lislam_core::normalize_angle(h - th);
        if turn.abs() > 1e-9 {
            steps.push(Step::Turn { angle: turn, rate });
        }
        th = h;
        steps.push(Step::Move {
            x: w[1].x,
            y: w[1].y,
            speed,
        });
        // The path must stay in free space.
        for k in 0..=20 {
            let f = f64::from(k) / 20.0;
            let q = Point2::new(
                w[0].x + f * (w[1].x - w[0].x),
                w[0].y + f * (w[1].y - w[0].y),
            );
            anyhow::ensure!(
                world.is_free(q, 0.1),
                "--path leaves the free space of the world near ({:.2}, {:.2})",
                q.x,
                q.y
            );
        }
    }
    Ok(MotionScript {
        start: Pose2::new(pts[0].x, pts[0].y, heading(pts[0], pts[1])),
        steps,
        jitter: None,
    })
}

/// Rasterises the world's static surfaces (the ground-truth occupancy image).
fn truth_grid(world: &World, resolution: f64, extent: (Point2, Point2)) -> Result<ProbabilityGrid> {
    let mut g = ProbabilityGrid::new(&lislam_core::GridOptions { resolution })?;
    let l = *g.limits();
    let (lo, hi) = (l.cell_of(extent.0), l.cell_of(extent.1));
    for y in lo.y..=hi.y {
        for x in lo.x..=hi.x {
            let c = CellIndex::new(x, y);
            let d = world.distance_to_surface(l.cell_center(c));
            g.set(
                c,
                if d <= 0.5 * resolution * std::f64::consts::SQRT_2 {
                    1.0
                } else {
                    0.0
                },
            );
        }
    }
    Ok(g)
}

/// Runs `lislam sim`.
pub fn run_sim(a: &SimArgs) -> Result<()> {
    let mut sc = builtin_scenario(a.scenario, a.minutes, a.wind, a.seed);
    let mut sensor = match a.sensor {
        SensorArg::Urg04lx => SensorModel::urg_04lx(),
        SensorArg::Utm30lx => SensorModel::utm_30lx(),
    };
    if let Some(p) = &a.sensor_config {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
        // Fields not given keep the preset's values.
        let mut table: toml::Table = toml::from_str(&toml::to_string(&sensor)?)?;
        let over: toml::Table = toml::from_str(&text)
            .with_context(|| format!("invalid sensor configuration {}", p.display()))?;
        for (k, v) in over {
            anyhow::ensure!(
                table.contains_key(&k),
                "{}: unknown sensor parameter {k:?}",
                p.display()
            );
            table.insert(k, v);
        }
        sensor = toml::Value::Table(table)
            .try_into()
            .with_context(|| format!("invalid sensor configuration {}", p.display()))?;
    }
    sensor.validate()?;
    sc.sensor = sensor;
    if let Some(w) = &a.world {
        let world = lislam_sim::mapfile::load_map_world(w)?;
        sc.motion = match (&a.path, &a.path_from) {
            (Some(p), _) => path_script(&world, p, a.speed, a.turn_rate)?,
            (None, Some(t)) => {
                let pts = waypoints_from(t, a.waypoint_spacing)?;
                waypoint_script(&world, &pts, a.speed, a.turn_rate)?
            }
            (None, None) => anyhow::bail!(
                "--world needs --path (waypoints in the map's free space) or --path-from"
            ),
        };
        sc.world = world;
        sc.name = format!("map {}", w.display());
    }
    sc.motion.validate()?;
    let odometry = a.odometry_drift.map(|drift| OdometryNoise {
        drift,
        ..Default::default()
    });
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("cannot create {}", a.output.display()))?;
    let mut log = String::new();
    if odometry.is_none() {
        log.push_str("PARAM lislam_odometry none nohost 0\n");
    }
    let mut truth = Vec::new();
    let (mut lo, mut hi) = (
        Point2::new(f64::MAX, f64::MAX),
        Point2::new(f64::MIN, f64::MIN),
    );
    let sim = Simulator::new(sc.clone(), a.seed, odometry);
    let n = sim.len();
    for s in sim {
        log.push_str(&robotlaser1_line(&s.scan, s.scan.odometry));
        log.push('\n');
        truth.push((s.scan.stamp, s.truth));
        for (i, r) in s.scan.ranges.iter().enumerate() {
            if *r > 0.0 {
                let ang = s.truth.theta + s.scan.geometry.angle(i);
                let p = Point2::new(
                    s.truth.x + f64::from(*r) * ang.cos(),
                    s.truth.y + f64::from(*r) * ang.sin(),
                );
                lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
        }
    }
    write_atomic(&a.output.join("scans.log"), log.as_bytes())?;
    write_tum(&a.output.join("truth.tum"), &truth)?;
    anyhow::ensure!(
        lo.x <= hi.x,
        "the sensor saw nothing: no world within range"
    );
    let g = truth_grid(
        &sc.world,
        0.02,
        (
            Point2::new(lo.x - 0.2, lo.y - 0.2),
            Point2::new(hi.x + 0.2, hi.y + 0.2),
        ),
    )?;
    let e = ExportOptions::default();
    let r = MapRaster::from_grid(&g, 0)?;
    let f = r.frame;
    write_atomic(
        &a.output.join("world.pgm"),
        &pgm_bytes(f.width, f.height, &r.trinary(&e)),
    )?;
    write_atomic(
        &a.output.join("world.yaml"),
        map_yaml("world.pgm", &f, &e).as_bytes(),
    )?;
    let png = png_rgb_bytes(f.width, f.height, &r.rgb()).map_err(anyhow::Error::msg)?;
    write_atomic(&a.output.join("world.png"), &png)?;
    outln!(
        "{}: {} scans ({:.1} s at {} Hz), seed {}{}",
        sc.name,
        n,
        n as f64 / sc.sensor.rate_hz,
        sc.sensor.rate_hz,
        a.seed,
        if odometry.is_some() {
            ", with wheel odometry"
        } else {
            ", no odometry"
        }
    );
    outln!(
        "wrote {0}/scans.log (CARMEN; map it with `lislam map {0}/scans.log`), truth.tum, world.pgm/yaml/png",
        a.output.display()
    );
    Ok(())
}

fn bar(quiet: bool, label: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::with_draw_target(Some(1), ProgressDrawTarget::stderr_with_hz(10));
    b.set_style(
        ProgressStyle::with_template(&format!(
            "{label} {{spinner}} {{wide_bar}} {{pos}}/{{len}} {{msg}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b
}

/// A coarse picture of the map for the terminal: `#` occupied, `.` free, ` ` unknown.
pub fn ascii_map(grid: &ProbabilityGrid, max_width: usize) -> String {
    let Some((lo, hi)) = grid.known_bounds() else {
        return String::new();
    };
    let w = (hi.x - lo.x + 1) as usize;
    let step = w.div_ceil(max_width).max(1);
    let ystep = step * 2; // terminal cells are about twice as tall as wide
    let mut s = String::new();
    let mut y = hi.y;
    while y >= lo.y {
        let mut line = String::new();
        let mut x = lo.x;
        while x <= hi.x {
            let mut occ = false;
            let mut known = false;
            for dy in 0..ystep as i32 {
                for dx in 0..step as i32 {
                    let v = grid.get(CellIndex::new(x + dx, y - dy));
                    known |= v >= 0.0;
                    occ |= v >= experiment::OCCUPIED;
                }
            }
            line.push(if occ {
                '#'
            } else if known {
                '.'
            } else {
                ' '
            });
            x += step as i32;
        }
        let _ = writeln!(s, "{}", line.trim_end());
        y -= ystep as i32;
    }
    s
}

/// Arguments of `lislam demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(short, long, default_value = "out/demo")]
    pub output: PathBuf,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No progress bar or map preview.
    #[arg(long, short)]
    pub quiet: bool,
}

/// Runs `lislam demo`: the hand-carried walk from the room into the corridor.
pub fn run_demo(a: &DemoArgs) -> Result<()> {
    let sc = scenario::experiment_walk();
    outln!(
        "Simulating a Hokuyo URG-04LX carried by hand from a furnished 6.0 x 3.5 m room through a door into a corridor ({:.0} s at 10 Hz, seed {}), mapping it live with lateral inhibition.",
        sc.motion.duration(),
        a.seed
    );
    let b = bar(a.quiet, "mapping");
    let r = experiment::run(&sc, a.seed, None, SlamOptions::default(), &[], &b)?;
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("cannot create {}", a.output.display()))?;
    write_map(&a.output, r.slam.map(), &ExportOptions::default())?;
    write_tum(&a.output.join("trajectory.tum"), &r.estimate)?;
    write_tum(&a.output.join("truth.tum"), &r.truth)?;
    if !a.quiet {
        outln!("{}", ascii_map(r.slam.map(), 100));
    }
    let c = r.checkpoints.last().copied().context("no scans")?;
    let n = r.estimate.len();
    outln!(
        "{} scans mapped in {:.2} s ({:.0} scans/s, {:.0}x real time)",
        n,
        r.mapping_seconds,
        n as f64 / r.mapping_seconds.max(1e-9),
        n as f64 / 10.0 / r.mapping_seconds.max(1e-9)
    );
    outln!(
        "pose error against ground truth: x {} m, y {} m, theta {} rad; RMSE {:.3} m, max {:.3} m",
        c.pose.x,
        c.pose.y,
        c.pose.theta,
        c.pose.rmse,
        c.pose.max
    );
    outln!(
        "map against ground truth: wall thickness {:.2} cells, precision {:.3}, recall {:.3}, {} spurious cells",
        c.map.wall_thickness, c.map.precision, c.map.recall, c.map.spurious
    );
    outln!(
        "wrote {0}/map.png, map.pgm, map.yaml, trajectory.tum, truth.tum",
        a.output.display()
    );
    Ok(())
}

/// Arguments of `lislam paper`.
#[derive(Debug, Args)]
pub struct PaperArgs {
    /// Length of experiment 1 (fixed sensor) in minutes; the paper ran 60.
    #[arg(long, default_value_t = 60.0)]
    pub minutes: f64,
    /// Wind speed in experiment 3 (m/s; the paper had under 1).
    #[arg(long, default_value_t = 0.8)]
    pub wind: f64,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder for the maps and plots.
    #[arg(short, long, default_value = "out/paper")]
    pub output: PathBuf,
    /// Run only these experiments (e.g. `1,3`).
    #[arg(long, value_delimiter = ',', default_values_t = [1u8, 2, 3])]
    pub experiments: Vec<u8>,
    /// A TOML configuration (as `lislam map` writes to config.toml) for the pipeline;
    /// the updater is still set to each of the two in turn.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// No progress bars.
    #[arg(long, short)]
    pub quiet: bool,
}

struct Row {
    experiment: String,
    updater: UpdaterKind,
    result: RunResult,
}

const PAPER: [(&str, &str); 3] = [
    (
        "x, y 0 +- 0 (within 3 cm); theta -3.3e-4 +- 1.4e-3 rad",
        "walls stay thin",
    ),
    ("real time, walls do not thicken", ""),
    (
        "x -2.0e-4 +- 2.5e-3 m, y 3.0e-4 +- 6.2e-3 m",
        "no deformation",
    ),
];

/// Runs `lislam paper`.
pub fn run_paper(a: &PaperArgs) -> Result<()> {
    anyhow::ensure!(
        a.minutes > 0.0 && a.minutes <= 600.0,
        "--minutes must be in (0, 600]"
    );
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("cannot create {}", a.output.display()))?;
    let exps = [
        (
            scenario::experiment_fixed(a.minutes),
            vec![1.0, 10.0, 30.0, 60.0],
        ),
        (scenario::experiment_walk(), vec![]),
        (scenario::experiment_trees(a.wind, a.seed), vec![]),
    ];
    let base = match &a.config {
        Some(p) => crate::config::RunConfig::load(p)?.slam,
        None => SlamOptions::default(),
    };
    let mut rows = Vec::new();
    for (i, (sc, checkpoints)) in exps.iter().enumerate() {
        if !a.experiments.contains(&(i as u8 + 1)) {
            continue;
        }
        let cps: Vec<f64> = checkpoints
            .iter()
            .copied()
            .filter(|m| *m < a.minutes)
            .collect();
        for kind in [UpdaterKind::LateralInhibition, UpdaterKind::LogOdds] {
            let mut o = base;
            o.updater.kind = kind;
            let b = bar(a.quiet, &format!("{} / {}", sc.name, updater_name(kind)));
            let started = std::time::Instant::now();
            let result = experiment::run(sc, a.seed, None, o, &cps, &b)?;
            tracing::info!(
                "{} / {}: {} scans, {:.1} s in all, {:.1} s mapping, {} searches",
                sc.name,
                updater_name(kind),
                result.estimate.len(),
                started.elapsed().as_secs_f64(),
                result.mapping_seconds,
                result.slam.stats().searched
            );
            rows.push(Row {
                experiment: sc.name.clone(),
                updater: kind,
                result,
            });
        }
    }
    let mut t = String::new();
    let _ = writeln!(
        t,
        "{:<22} {:<18} {:>20} {:>20} {:>20} {:>6} {:>6} {:>6} {:>5}",
        "experiment", "updater", "x m", "y m", "theta rad", "thick", "prec", "recall", "spur"
    );
    for r in &rows {
        for c in &r.result.checkpoints {
            let label = if r.result.checkpoints.len() > 1 {
                format!("{} @{:.0}min", r.experiment, c.minutes)
            } else {
                r.experiment.clone()
            };
            let _ = writeln!(
                t,
                "{:<22} {:<18} {:>20} {:>20} {:>20} {:>6.2} {:>6.3} {:>6.3} {:>5}",
                label,
                updater_name(r.updater),
                c.pose.x.to_string(),
                c.pose.y.to_string(),
                c.pose.theta.to_string(),
                c.map.wall_thickness,
                c.map.precision,
                c.map.recall,
                c.map.spurious
            );
        }
    }
    let _ = writeln!(t, "\nThe paper (Fujiki & Toda 2016), lateral inhibition:");
    for (i, (p, m)) in PAPER.iter().enumerate() {
        let _ = writeln!(
            t,
            "  experiment {}: {p}{}{m}",
            i + 1,
            if m.is_empty() { "" } else { "; " }
        );
    }
    out!("{t}");
    write_atomic(&a.output.join("table.txt"), t.as_bytes())?;
    // Fig. 4 a/b: the fixed-sensor maps side by side.
    if let [li, lo, ..] = rows
        .as_slice()
        .get(..2)
        .filter(|_| a.experiments.contains(&1))
        .unwrap_or(&[])
    {
        side_by_side(
            &a.output.join("fig4-maps.png"),
            lo.result.slam.map(),
            li.result.slam.map(),
        )?;
        let svg = plot_svg(&li.result.checkpoints, &lo.result.checkpoints);
        write_atomic(&a.output.join("fig-over-time.svg"), svg.as_bytes())?;
    }
    for r in &rows {
        let dir = a.output.join(format!(
            "exp{}-{}",
            r.experiment.chars().next().unwrap_or('x'),
            updater_name(r.updater)
        ));
        std::fs::create_dir_all(&dir)?;
        write_map(&dir, r.result.slam.map(), &ExportOptions::default())?;
        write_tum(&dir.join("trajectory.tum"), &r.result.estimate)?;
        write_tum(&dir.join("truth.tum"), &r.result.truth)?;
    }
    outln!(
        "wrote {0}/table.txt, fig4-maps.png (left: log-odds, right: lateral inhibition), fig-over-time.svg, and each run's map and trajectories",
        a.output.display()
    );
    Ok(())
}

fn side_by_side(path: &Path, left: &ProbabilityGrid, right: &ProbabilityGrid) -> Result<()> {
    let a = MapRaster::from_grid(left, 2)?;
    let b = MapRaster::from_grid(right, 2)?;
    let gap = 8;
    let w = a.frame.width + gap + b.frame.width;
    let h = a.frame.height.max(b.frame.height);
    let mut rgb = vec![255u8; w * h * 3];
    for (img, x0) in [(&a, 0usize), (&b, a.frame.width + gap)] {
        let px = img.rgb();
        for row in 0..img.frame.height {
            for col in 0..img.frame.width {
                let s = (row * img.frame.width + col) * 3;
                let d = (row * w + x0 + col) * 3;
                rgb[d..d + 3].copy_from_slice(&px[s..s + 3]);
            }
        }
    }
    // Scale up 3x so that single cells are visible.
    let k = 3;
    let mut big = vec![0u8; w * k * h * k * 3];
    for y in 0..h * k {
        for x in 0..w * k {
            let s = ((y / k) * w + x / k) * 3;
            let d = (y * w * k + x) * 3;
            big[d..d + 3].copy_from_slice(&rgb[s..s + 3]);
        }
    }
    let png = png_rgb_bytes(w * k, h * k, &big).map_err(anyhow::Error::msg)?;
    write_atomic(path, &png)?;
    Ok(())
}

fn plot_svg(li: &[Checkpoint], lo: &[Checkpoint]) -> String {
    let (w, h, m) = (640.0, 360.0, 50.0);
    let tmax = li.iter().chain(lo).map(|c| c.minutes).fold(1.0, f64::max);
    let thick_max = li
        .iter()
        .chain(lo)
        .map(|c| c.map.wall_thickness)
        .fold(2.0, f64::max);
    let x = |t: f64| m + (w - 2.0 * m) * t / tmax;
    let y = |v: f64| h - m - (h - 2.0 * m) * v / thick_max;
    let mut s = format!(
        "<svg xmlns='http://www.w3.org/2000/svg' width='{w}' height='{h}' font-family='sans-serif' font-size='12'>\n<rect width='100%' height='100%' fill='white'/>\n<text x='{m}' y='20'>Experiment 1: wall thickness (cells) over time (minutes)</text>\n<line x1='{m}' y1='{}' x2='{}' y2='{}' stroke='black'/>\n<line x1='{m}' y1='{m}' x2='{m}' y2='{}' stroke='black'/>\n",
        h - m, w - m, h - m, h - m
    );
    for (series, colour, name) in [(li, "#c00", "lateral inhibition"), (lo, "#00c", "log-odds")] {
        let pts: Vec<String> = series
            .iter()
            .map(|c| format!("{:.1},{:.1}", x(c.minutes), y(c.map.wall_thickness)))
            .collect();
        let _ = writeln!(
            s,
            "<polyline fill='none' stroke='{colour}' stroke-width='2' points='{}'/>",
            pts.join(" ")
        );
        for c in series {
            let _ = writeln!(
                s,
                "<circle cx='{:.1}' cy='{:.1}' r='3' fill='{colour}'><title>{name} {:.0} min: {:.2} cells, theta {}</title></circle>",
                x(c.minutes),
                y(c.map.wall_thickness),
                c.minutes,
                c.map.wall_thickness,
                c.pose.theta
            );
        }
        let ly = if name.starts_with('l') && name.len() > 10 {
            40.0
        } else {
            56.0
        };
        let _ = writeln!(
            s,
            "<text x='{}' y='{ly}' fill='{colour}'>{name}</text>",
            w - 200.0
        );
    }
    for k in 0..=4 {
        let t = tmax * f64::from(k) / 4.0;
        let _ = writeln!(
            s,
            "<text x='{:.1}' y='{}'>{t:.0}</text>",
            x(t) - 5.0,
            h - m + 16.0
        );
        let v = thick_max * f64::from(k) / 4.0;
        let _ = writeln!(s, "<text x='10' y='{:.1}'>{v:.1}</text>", y(v) + 4.0);
    }
    s.push_str("</svg>\n");
    s
}
