//! `lislam map`: offline mapping of a laser log.

use crate::config::{RunConfig, SyntheticOdometry};
use crate::view_cmd::LiveView;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use lislam_core::global::{GlobalSlam, GraphVertex, LoopStats, Refusal};
use lislam_core::update::{MapUpdater, Reading};
use lislam_core::{
    CellIndex, LaserScan, Point2, Pose2, ProbabilityGrid, ScanOutcome, ScanStatus, Slam,
    SlamOptions, SlamStats, Stamp, UpdaterKind,
};
use lislam_io::corrected::write_corrected_log;
use lislam_io::export::{
    html_report, png_of_grid, write_atomic, write_g2o, write_map, write_tum, MapFrame,
};
use lislam_io::{LogFormat, LogReader, ReaderOptions};
use lislam_sim::motion::Odometer;
use lislam_viewer::Command;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Intervals between scans longer than this (s) are not counted as log time: a pause
/// or a clock that jumps is not time the mapper had to keep up with.
pub const MAX_LOG_GAP: f64 = 60.0;

/// The log time from the scan stamped `last` (if any) to the next: their interval, or 0
/// when it is not positive or over [`MAX_LOG_GAP`].
fn log_time_between(last: Option<Stamp>, next: Stamp) -> f64 {
    let dt = last.map_or(0.0, |l| next.seconds_since(l));
    if dt > 0.0 && dt <= MAX_LOG_GAP {
        dt
    } else {
        0.0
    }
}

/// Log format names on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum FormatArg {
    /// CARMEN text log (plain or gzip).
    Carmen,
    /// BreezySLAM/CoreSLAM .dat.
    Dat,
    /// ROS 1 bag.
    Bag,
}

/// Map updater names on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum UpdaterArg {
    /// Fujiki & Toda's lateral inhibition (default).
    LateralInhibition,
    /// Classic log-odds occupancy (the paper's baseline).
    LogOdds,
}

/// Readings of the lateral-inhibition equation.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ReadingArg {
    /// (A) filter the map window after adding the blurred hits.
    A,
    /// (B) filter the blurred hits before adding them.
    B,
}

/// Arguments of `lislam map`.
#[derive(Debug, Args)]
pub struct MapArgs {
    /// The laser log.
    pub log: PathBuf,
    /// Output folder (created if needed).
    #[arg(short, long, default_value = "out/map")]
    pub output: PathBuf,
    /// A TOML configuration (as written to config.toml by a previous run); command-line
    /// options override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Force the log format instead of recognising it.
    #[arg(long, value_enum)]
    pub format: Option<FormatArg>,
    /// Bag topic with the scans (when a bag has several).
    #[arg(long)]
    pub topic: Option<String>,
    /// Ignore the log's odometry; predict with constant velocity.
    #[arg(long, conflicts_with = "synthetic_odometry")]
    pub no_odometry: bool,
    /// Replace the log's odometry with odometry integrated from its reference poses
    /// with seeded noise (by default 2 % per step, 0.57 deg/m of heading drift;
    /// `[synthetic_odometry]` in `--config` sets them). For corrected logs, whose
    /// odometry is their reference.
    #[arg(long)]
    pub synthetic_odometry: bool,
    /// Map updater.
    #[arg(long, value_enum)]
    pub updater: Option<UpdaterArg>,
    /// Reading of the lateral-inhibition update equation.
    #[arg(long, value_enum)]
    pub reading: Option<ReadingArg>,
    /// Cell size in metres (default 0.04).
    #[arg(long)]
    pub resolution: Option<f64>,
    /// Field of view of CARMEN FLASER scans in degrees (default 180).
    #[arg(long)]
    pub fov: Option<f64>,
    /// Global SLAM (the default): submaps, branch-and-bound loop closure and a pose
    /// graph; the map is redrawn from the optimised poses. Given, it overrides a
    /// `--config` that turns loop closure off.
    #[arg(long, conflicts_with = "no_loop_closure")]
    pub loop_closure: bool,
    /// The frontend only: the paper's system, one lateral-inhibition map (see the
    /// README for when each does better).
    #[arg(long)]
    pub no_loop_closure: bool,
    /// Watch the map grow in the browser (default address 127.0.0.1:8080; another
    /// address, e.g. 0.0.0.0:8080, is reachable from other machines). The page keeps
    /// showing the final map until Ctrl-C.
    #[arg(long, num_args = 0..=1, default_missing_value = crate::view_cmd::DEFAULT_VIEW, value_name = "ADDR")]
    pub view: Option<String>,
    /// Replay at the log's own pace (with --view), scaled by --speed.
    #[arg(long)]
    pub realtime: bool,
    /// Replay speed for --realtime (2 = twice as fast as recorded).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Also write a self-contained HTML page (map, trajectory, summary) for sharing.
    #[arg(long, value_name = "FILE")]
    pub html: Option<PathBuf>,
    /// Also write DIR/corrected.log: the log's scans again, each at its pose in the
    /// trajectory written, as CARMEN ROBOTLASER1 lines (the SLAM benchmark's
    /// metricEvaluator and other CARMEN tools read a result in this form)
    #[arg(long)]
    pub corrected_log: bool,
    /// Also write DIR/pose_graph.g2o: the pose graph at the end (nodes, submap frames,
    /// frontend, submap and loop edges with their information) in g2o's text format,
    /// for g2o's or MRPT's viewers and optimisers (loop closure only)
    #[arg(long)]
    pub pose_graph: bool,
    /// Process at most this many scans.
    #[arg(long)]
    pub max_scans: Option<usize>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

impl MapArgs {
    fn config(&self) -> Result<RunConfig> {
        let mut c = match &self.config {
            Some(p) => RunConfig::load(p)?,
            None => RunConfig::default(),
        };
        if let Some(f) = self.format {
            c.reader.format = Some(match f {
                FormatArg::Carmen => LogFormat::Carmen,
                FormatArg::Dat => LogFormat::Dat,
                FormatArg::Bag => LogFormat::Bag,
            });
        }
        if let Some(t) = &self.topic {
            c.reader.topic = Some(t.clone());
        }
        if self.no_odometry {
            c.slam.motion.use_odometry = false;
            c.synthetic_odometry = None;
        }
        if self.synthetic_odometry && c.synthetic_odometry.is_none() {
            c.synthetic_odometry = Some(SyntheticOdometry::default());
        }
        if let Some(u) = self.updater {
            c.slam.updater.kind = match u {
                UpdaterArg::LateralInhibition => UpdaterKind::LateralInhibition,
                UpdaterArg::LogOdds => UpdaterKind::LogOdds,
            };
        }
        if let Some(r) = self.reading {
            c.slam.updater.lateral_inhibition.reading = match r {
                ReadingArg::A => Reading::FilterMap,
                ReadingArg::B => Reading::FilterHits,
            };
        }
        if let Some(r) = self.resolution {
            c.slam.grid.resolution = r;
        }
        if let Some(f) = self.fov {
            c.reader.carmen.fov_deg = f;
        }
        if self.loop_closure {
            c.loop_closure.enabled = true;
        }
        if self.no_loop_closure {
            c.loop_closure.enabled = false;
        }
        Ok(c)
    }
}

/// What the terminal says of a scan the wide search placed (see
/// [`lislam_core::RelocalizationOptions`]).
pub(crate) fn found_again(o: &ScanOutcome) -> String {
    format!(
        "found again by the wide search (quality {:.2}), at x {:.2} m, y {:.2} m, heading {:.1} deg",
        o.quality,
        o.pose.x,
        o.pose.y,
        o.pose.theta.to_degrees()
    )
}

/// The summary line of the wide searches (relocalisation), if any ran: for `lislam map`
/// and `lislam live` alike.
pub(crate) fn wide_searches(st: &SlamStats, loops: Option<&LoopStats>) -> Option<String> {
    (st.relocalization_searches > 0).then(|| {
        let submaps = loops
            .map(|l| format!(" (and {} of kept submaps)", l.relocalization_searches))
            .unwrap_or_default();
        format!(
            "wide searches (lost, or matched poorly): {}{submaps}, scans found again by them: {}",
            st.relocalization_searches, st.relocalized
        )
    })
}

/// What a mapping run produced.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// Scans processed.
    pub scans: usize,
    /// Wall-clock seconds, from the first scan read to the final map and trajectory
    /// (not writing them).
    pub wall: f64,
    /// Of `wall`, the seconds after the last scan: the final optimisation and
    /// refinement with loop closure, and drawing the final map.
    pub finish: f64,
    /// Seconds of log covered: consecutive scans' intervals, those over
    /// [`MAX_LOG_GAP`] left out.
    pub log_seconds: f64,
    /// Pipeline totals.
    pub stats: lislam_core::SlamStats,
    /// Mean match quality of matched scans.
    pub mean_quality: f64,
    /// The longest one scan took in the pipeline (s) and the log line it started on:
    /// the latency a live sensor would see at worst (a submap finished, an
    /// optimisation), which the mean hides.
    pub slowest: Option<(f64, usize)>,
    /// Whether Ctrl-C stopped the run early.
    pub interrupted: bool,
    /// Backend totals, with loop closure.
    pub loops: Option<LoopStats>,
    /// Loop edges accepted, each as seen from the submap's node nearest the match
    /// (for judging against a reference); empty unless [`Replay::judge_loops`].
    pub loop_edges: Vec<JudgedLoopEdge>,
    /// Loop candidates refused, each with the check that refused it, seen as
    /// `loop_edges` are; empty unless [`Replay::judge_loops`].
    pub refused: Vec<(Refusal, JudgedLoopEdge)>,
    /// The final map and trajectory, when any scan was processed.
    pub result: Option<(ProbabilityGrid, Vec<(Stamp, Pose2)>)>,
}

/// A loop edge between two scans of the run, for judging against a reference: the
/// matched scan's pose relative to the submap's scan nearest the match, as the edge
/// implies (see [`lislam_core::global::LoopEdge::near_from_node`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JudgedLoopEdge {
    /// The submap's scan: its index among the scans read (from 0).
    pub near: usize,
    /// The matched scan, likewise.
    pub node: usize,
    /// `near_from_node` as the edge measures it.
    pub measurement: Pose2,
}

/// A log whose every scan's odometry is its pose fields holds either its reference (a
/// corrected log) or its raw odometry twice (a raw CARMEN log writes the odometry in
/// both): the fields cannot tell them apart, the scans can. Poses whose revisit
/// consistency (the median, m, `lislam_io::consistency`) is this or more are taken as
/// raw odometry: `lislam bench datasets` gives the run the log's odometry and judges
/// nothing against them.
/// Measured with `lislam eval consistency --trajectory T --log LOG`: the 11 corrected
/// logs of ../shared score 0.007 (Seattle) to 0.049 m (Edmonton); each of them dead
/// reckoned with 1 % noise a step in translation and rotation and 0.002 rad/m of
/// heading drift (kinder than any wheel odometry) 0.094 (Intel) to 0.150 m (ACES).
pub const RAW_POSES_REVISITS: f64 = 0.07;

/// Whether a scan's odometry is its reference pose, the robot's or the laser's: the
/// corrected logs (Intel, ACES, Radish) carry their corrected poses in both fields.
pub fn odometry_is_reference(scan: &LaserScan, reference: Option<Pose2>) -> bool {
    let close = |a: Pose2, b: Pose2| {
        let d = a.between(b);
        d.x.abs() < 1e-6 && d.y.abs() < 1e-6 && d.theta.abs() < 1e-6
    };
    match (scan.odometry, reference) {
        (Some(o), Some(r)) => close(o, r) || close(o, r * scan.geometry.robot_from_sensor),
        _ => false,
    }
}

/// A log's reference poses, read in one pass with whether its odometry is them.
#[derive(Debug, Clone, Default)]
pub struct LogReference {
    /// The reference pose of each scan that has one, with its stamp.
    pub poses: lislam_io::metrics::Trajectory,
    /// Whether every scan has odometry and it is the scan's reference pose (see
    /// [`odometry_is_reference`]); false for a log without scans.
    pub odometry_is_reference: bool,
}

/// Reads `log`'s reference poses and checks its odometry against them (one pass).
pub fn read_log_reference(log: &Path, options: &ReaderOptions) -> Result<LogReference> {
    let mut out = LogReference {
        odometry_is_reference: true,
        ..LogReference::default()
    };
    let mut any = false;
    for item in LogReader::open(log, options)? {
        let r = item.with_context(|| format!("cannot read {}", log.display()))?;
        out.odometry_is_reference &= odometry_is_reference(&r.scan, r.reference);
        if let Some(p) = r.reference {
            out.poses.stamps.push(r.scan.stamp);
            out.poses.poses.push(p);
        }
        any = true;
    }
    out.odometry_is_reference &= any;
    Ok(out)
}

/// The frontend alone or global SLAM over it.
pub(crate) enum Mapper {
    /// The frontend alone, with every scan's `(stamp, pose)` so far: its trajectory,
    /// which global SLAM keeps itself (see [`GlobalSlam::trajectory`]).
    Frontend(Box<Slam>, Vec<(Stamp, Pose2)>),
    Global(Box<GlobalSlam>, Box<GlobalView>),
}

/// What a viewer shows of global SLAM: the map last redrawn from the optimised poses,
/// with every scan since drawn into it at its pose in the graph's frame. The
/// frontend's own map is in the frontend's frame, which each optimisation leaves
/// behind, and redrawing the whole map for every scan would cost a final map each
/// time: so the view grows scan by scan between optimisations and is replaced when one
/// lands. Filled only while a viewer asks for it.
pub(crate) struct GlobalView {
    grid: ProbabilityGrid,
    updater: MapUpdater,
    hits: Vec<Point2>,
    changed: Vec<CellIndex>,
}

impl GlobalView {
    fn new(options: &SlamOptions) -> Result<Self> {
        Ok(Self {
            grid: ProbabilityGrid::new(&options.grid).context("invalid grid options")?,
            updater: MapUpdater::new(&options.updater),
            hits: Vec::new(),
            changed: Vec::new(),
        })
    }

    /// Draws the scan whose points (robot frame) and outcome are given, if the
    /// frontend drew it, at the pose the outcome gives it.
    fn draw(&mut self, scan: &LaserScan, points: &[Point2], outcome: &ScanOutcome) {
        self.changed.clear();
        if !outcome.drawn {
            return;
        }
        let pose = outcome.pose;
        self.hits.clear();
        self.hits.extend(points.iter().map(|p| pose.transform(*p)));
        let origin = pose.transform(scan.geometry.robot_from_sensor.translation());
        self.updater.insert(&mut self.grid, origin, &self.hits);
        self.grid.take_changed(&mut self.changed);
    }

    /// Starts again from a map redrawn from the optimised poses.
    fn replace(&mut self, grid: ProbabilityGrid) {
        self.grid = grid;
        // The redrawing's own changes are the whole map, which the viewer is sent
        // anyway.
        self.grid.take_changed(&mut self.changed);
        self.changed.clear();
    }
}

impl Mapper {
    pub(crate) fn new(config: &RunConfig) -> Result<Self> {
        Ok(if config.loop_closure.enabled {
            Mapper::Global(
                Box::new(
                    GlobalSlam::new(config.slam, config.loop_closure)
                        .context("invalid SLAM configuration")?,
                ),
                Box::new(GlobalView::new(&config.slam)?),
            )
        } else {
            Mapper::Frontend(
                Box::new(Slam::new(config.slam).context("invalid SLAM configuration")?),
                Vec::new(),
            )
        })
    }

    pub(crate) fn process(&mut self, scan: &LaserScan) -> Result<ScanOutcome> {
        match self {
            Mapper::Frontend(s, trajectory) => {
                let o = s.process(scan);
                trajectory.push((o.stamp, o.pose));
                Ok(o)
            }
            Mapper::Global(g, _) => g.process(scan).context("pose graph failure"),
        }
    }

    /// What a viewer shows after `scan`, processed with `outcome`: the map, the cells
    /// the scan changed and its points (robot frame). With global SLAM the map is
    /// [`GlobalView`]'s, drawn in the graph's frame, where the outcome's pose is.
    pub(crate) fn view_scan(
        &mut self,
        scan: &LaserScan,
        outcome: &ScanOutcome,
    ) -> (&ProbabilityGrid, &[CellIndex], &[Point2]) {
        match self {
            Mapper::Frontend(s, _) => (s.map(), s.last_changed(), s.last_points()),
            Mapper::Global(g, view) => {
                let points = g.frontend().last_points();
                view.draw(scan, points, outcome);
                (&view.grid, &view.changed, points)
            }
        }
    }

    /// The map a viewer shows now (see [`Self::view_scan`]).
    pub(crate) fn view_map(&self) -> &ProbabilityGrid {
        match self {
            Mapper::Frontend(s, _) => s.map(),
            Mapper::Global(_, view) => &view.grid,
        }
    }

    /// After an optimisation landed: the map redrawn from the optimised poses and the
    /// optimised trajectory, for the viewer, whose map then grows from this one.
    pub(crate) fn view_redrawn(&mut self) -> Result<(&ProbabilityGrid, Vec<(Stamp, Pose2)>)> {
        let (map, t) = self.snapshot()?;
        Ok(match self {
            Mapper::Frontend(s, _) => (s.map(), t),
            Mapper::Global(_, view) => {
                view.replace(map);
                (&view.grid, t)
            }
        })
    }

    /// Backend totals, with loop closure.
    pub(crate) fn loop_stats(&self) -> Option<LoopStats> {
        match self {
            Mapper::Frontend(..) => None,
            Mapper::Global(g, _) => Some(*g.stats()),
        }
    }

    /// Global SLAM's optimisations so far.
    pub(crate) fn optimizations(&self) -> usize {
        match self {
            Mapper::Frontend(..) => 0,
            Mapper::Global(g, _) => g.stats().optimizations,
        }
    }

    /// The current best map and trajectory, without ending the run.
    pub(crate) fn snapshot(&self) -> Result<(ProbabilityGrid, Vec<(Stamp, Pose2)>)> {
        match self {
            Mapper::Frontend(s, trajectory) => Ok((s.map().clone(), trajectory.clone())),
            Mapper::Global(g, _) => {
                Ok((g.render().context("cannot redraw the map")?, g.trajectory()))
            }
        }
    }

    pub(crate) fn stats(&self) -> &SlamStats {
        match self {
            Mapper::Frontend(s, _) => s.stats(),
            Mapper::Global(g, _) => g.frontend().stats(),
        }
    }

    /// Final map and trajectory (global SLAM optimises once more first).
    pub(crate) fn finish(&mut self) -> Result<(ProbabilityGrid, Vec<(Stamp, Pose2)>)> {
        if let Mapper::Global(g, _) = self {
            g.finish().context("final pose graph optimisation failed")?;
        }
        self.snapshot()
    }
}

/// Options of a replay beyond mapping: the browser view and pacing.
#[derive(Default)]
pub struct Replay {
    /// The browser view, if any.
    pub view: Option<LiveView>,
    /// Pace scans by their stamps at this speed.
    pub realtime: Option<f64>,
    /// Keep every loop edge found, for [`RunSummary::loop_edges`] (see
    /// [`GlobalSlam::record_loop_edges`]): what `lislam bench datasets` judges
    /// against the corrected poses. `lislam map` has nothing to judge them against.
    pub judge_loops: bool,
    /// Also write `corrected.log` beside the trajectory (see
    /// [`lislam_io::corrected::write_corrected_log`]), after a run stopped part-way
    /// too, for the scans mapped.
    pub corrected_log: bool,
    /// Also write `pose_graph.g2o` (see [`lislam_io::export::write_g2o`]) when mapping
    /// with loop closure.
    pub pose_graph: bool,
}

/// Maps a whole log; writes outputs into `out`. The map built so far is written even
/// when reading fails part-way or the user interrupts. `replay` adds a viewer and
/// pacing, and keeps the loop edges for judging (`Replay::default()` for none).
pub fn map_log(
    log: &Path,
    out: &Path,
    config: &RunConfig,
    max_scans: Option<usize>,
    progress: bool,
    stop: &AtomicBool,
    replay: &mut Replay,
) -> Result<RunSummary> {
    let mut reader = LogReader::open(log, &config.reader)?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output folder {}", out.display()))?;
    let mut slam = Mapper::new(config)?;
    if let (Mapper::Global(g, _), true) = (&mut slam, replay.judge_loops) {
        g.record_loop_edges(true);
    }
    let (_, total) = reader.progress();
    let bar = if progress {
        let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr_with_hz(10));
        b.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {wide_bar} {bytes}/{total_bytes} {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let started = Instant::now();
    let mut scans = 0usize;
    let mut quality_sum = 0.0f64;
    let mut matched = 0usize;
    // See `log_time_between`: a log whose clock jumps reports no real-time factor
    // rather than one of millions.
    let mut log_seconds = 0.0;
    let mut last_stamp: Option<Stamp> = None;
    let mut failure = None;
    let mut map_failure = None;
    let mut pacing: Option<(Stamp, Instant)> = None;
    let mut seen_optimizations = 0;
    let mut interrupted = false;
    let mut slowest: Option<(f64, usize)> = None;
    let bytes = reader.progress_counter();
    let mut odometer = config
        .synthetic_odometry
        .map(|s| Odometer::new(s.noise, s.seed));
    let mut odometry_is_ref = true;
    for item in reader.by_ref() {
        if stop.load(Ordering::Relaxed) {
            interrupted = true;
            break;
        }
        let mut record = match item {
            Ok(r) => r,
            Err(e) => {
                failure = Some(e);
                break;
            }
        };
        odometry_is_ref &= odometry_is_reference(&record.scan, record.reference);
        if let Some(o) = odometer.as_mut() {
            let Some(reference) = record.reference else {
                map_failure = Some(anyhow::anyhow!(
                    "{}: line {}: synthetic odometry is integrated from the log's reference poses, and this scan has none",
                    log.display(),
                    record.line
                ));
                break;
            };
            record.scan.odometry = Some(o.update(reference));
        }
        if let Some(speed) = replay.realtime {
            pace(&mut pacing, record.scan.stamp, speed);
        }
        if let Some(view) = replay.view.as_mut() {
            let mut paused = false;
            loop {
                match view.command() {
                    Some(Command::Save) => {
                        let (map, t) = slam.snapshot()?;
                        write_outputs(out, config, &map, &t)?;
                        eprintln!("saved the map of {} scans to {}", t.len(), out.display());
                    }
                    Some(Command::TogglePause) => {
                        paused = !paused;
                        view.set_paused(slam.view_map(), paused);
                        if !paused {
                            // Resume at the log's pace from here.
                            pacing = None;
                        }
                    }
                    None if paused && !stop.load(Ordering::Relaxed) => {
                        std::thread::sleep(std::time::Duration::from_millis(30));
                    }
                    None => break,
                }
            }
            if replay.realtime.is_some() && pacing.is_none() {
                pace(
                    &mut pacing,
                    record.scan.stamp,
                    replay.realtime.unwrap_or(1.0),
                );
            }
        }
        let timer = Instant::now();
        let outcome = match slam.process(&record.scan) {
            Ok(o) => o,
            Err(e) => {
                map_failure = Some(e);
                break;
            }
        };
        let took = timer.elapsed().as_secs_f64();
        if slowest.is_none_or(|(t, _)| took > t) {
            slowest = Some((took, record.line));
        }
        tracing::debug!(
            line = record.line,
            status = ?outcome.status,
            quality = outcome.quality,
            searched = outcome.searched,
            relocalized = outcome.relocalized,
            by_odometry = outcome.by_odometry,
            known = outcome.known_points,
            points = outcome.points,
            x = outcome.pose.x,
            y = outcome.pose.y,
            theta = outcome.pose.theta,
            "scan"
        );
        if outcome.relocalized && slam.stats().relocalized <= 3 {
            bar.suspend(|| {
                eprintln!(
                    "note: {}: line {}: scan {}",
                    log.display(),
                    record.line,
                    found_again(&outcome)
                )
            });
        }
        if outcome.status == ScanStatus::Rejected {
            // The first few in full on the terminal; all are counted in the summary.
            if slam.stats().rejected <= 3 {
                bar.suspend(|| {
                    eprintln!(
                        "warning: {}: line {}: scan could not be matched (quality {:.2} from {} of {} points on mapped cells); not merged into the map",
                        log.display(),
                        record.line,
                        outcome.quality,
                        outcome.known_points,
                        outcome.points
                    )
                });
            } else {
                tracing::info!(
                    line = record.line,
                    quality = outcome.quality,
                    known = outcome.known_points,
                    points = outcome.points,
                    "scan not matched"
                );
            }
        }
        if outcome.status == ScanStatus::Inserted && !outcome.by_odometry {
            quality_sum += f64::from(outcome.quality);
            matched += 1;
        }
        if let Some(view) = replay.view.as_mut() {
            let optimizations = slam.optimizations();
            if optimizations != seen_optimizations {
                seen_optimizations = optimizations;
                let (map, t) = slam.view_redrawn()?;
                view.replace(map, t.iter().map(|(_, p)| *p));
            }
            let rejected = slam.stats().rejected;
            let (map, changed, points) = slam.view_scan(&record.scan, &outcome);
            view.scan(map, changed, points, &outcome, rejected);
        }
        log_seconds += log_time_between(last_stamp, outcome.stamp);
        last_stamp = Some(outcome.stamp);
        scans += 1;
        if scans.is_multiple_of(16) {
            bar.set_position(bytes.load(Ordering::Relaxed));
            let s = slam.stats();
            bar.set_message(format!(
                "{} scans, {} rejected, q {:.2}",
                s.scans, s.rejected, outcome.quality
            ));
        }
        if max_scans.is_some_and(|m| scans >= m) {
            break;
        }
    }
    bar.finish_and_clear();
    let mapped = started.elapsed().as_secs_f64();
    let mut wall = mapped;
    let w = reader.warnings();
    if w.count > 0 {
        eprintln!(
            "warning: {}: {} warnings ({} lines skipped, {} scans with non-increasing stamps); first ones:",
            log.display(),
            w.count,
            w.skipped_lines,
            w.non_increasing_stamps
        );
        for x in &w.first {
            eprintln!("  line {}: {}", x.line, x.message);
        }
    }
    let odometry_is_ref = odometry_is_ref && scans > 0;
    if odometry_is_ref && config.slam.motion.use_odometry && config.synthetic_odometry.is_none() {
        eprintln!(
            "note: {}: every scan's odometry is its pose fields: in a corrected log they are its reference, and a run fed them follows them, so scoring it against them measures little (--synthetic-odometry or --no-odometry give an honest run); a raw log writes its odometry there too (`lislam eval consistency --trajectory LOG --log LOG`: a corrected log's poses score below {RAW_POSES_REVISITS} m)",
            log.display()
        );
    }
    let mut finished = None;
    if slam.stats().scans > 0 {
        let (map, trajectory) = slam.finish()?;
        wall = started.elapsed().as_secs_f64();
        write_outputs(out, config, &map, &trajectory)?;
        if replay.corrected_log {
            let path = out.join("corrected.log");
            write_corrected_log(log, &config.reader, &trajectory, &path)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        if replay.pose_graph {
            write_pose_graph(out, &slam, &trajectory)?;
        }
        finished = Some((map, trajectory));
    }
    let final_map = finished;
    if let Some(e) = map_failure {
        return Err(e.context(format!(
            "mapping stopped part-way; the map and trajectory of the {scans} scans before it are in {}",
            out.display()
        )));
    }
    if let Some(e) = failure {
        return Err(anyhow::Error::new(e).context(format!(
            "reading stopped part-way; the map and trajectory of the {} scans before it are in {}",
            scans,
            out.display()
        )));
    }
    let (loop_edges, refused) = match &slam {
        Mapper::Global(g, _) => {
            let nodes: Vec<usize> = g.node_scans().collect();
            let judged = |near: usize, node: usize, measurement: Pose2| {
                Some(JudgedLoopEdge {
                    near: *nodes.get(near)?,
                    node: *nodes.get(node)?,
                    measurement,
                })
            };
            let edges = g.loop_edges().iter();
            let refused = g.refused_candidates().iter();
            (
                edges
                    .filter_map(|e| judged(e.near, e.to, e.near_from_node))
                    .collect(),
                refused
                    .filter_map(|c| Some((c.refusal, judged(c.near, c.node, c.near_from_node)?)))
                    .collect(),
            )
        }
        Mapper::Frontend(..) => (Vec::new(), Vec::new()),
    };
    Ok(RunSummary {
        loop_edges,
        refused,
        result: final_map,
        loops: match &slam {
            Mapper::Global(g, _) => Some(*g.stats()),
            Mapper::Frontend(..) => None,
        },
        scans,
        wall,
        finish: wall - mapped,
        log_seconds,
        stats: *slam.stats(),
        mean_quality: if matched > 0 {
            quality_sum / matched as f64
        } else {
            0.0
        },
        slowest,
        interrupted,
    })
}

/// Writes `out/pose_graph.g2o` (see [`write_g2o`]) from global SLAM's graph, its nodes
/// named by their scans in `trajectory`; the frontend alone has no graph, and says so.
pub(crate) fn write_pose_graph(
    out: &Path,
    slam: &Mapper,
    trajectory: &[(Stamp, Pose2)],
) -> Result<()> {
    match slam {
        Mapper::Global(g, _) => {
            let path = out.join("pose_graph.g2o");
            let (graph, vertices) = g.pose_graph();
            let labels: Vec<(usize, String)> = vertices
                .into_iter()
                .map(|(v, what)| (v, vertex_label(what, trajectory)))
                .collect();
            write_g2o(&path, graph, &labels)
                .with_context(|| format!("cannot write {}", path.display()))
        }
        Mapper::Frontend(..) => {
            eprintln!("note: no pose graph without loop closure: pose_graph.g2o not written");
            Ok(())
        }
    }
}

/// A pose-graph vertex as the g2o file's comment names it: a node by its scan's index
/// and stamp, a submap by its id.
fn vertex_label(what: GraphVertex, trajectory: &[(Stamp, Pose2)]) -> String {
    match what {
        GraphVertex::Node { scan } => match trajectory.get(scan) {
            Some((stamp, _)) => format!("node, scan {scan} (stamp {stamp})"),
            None => format!("node, scan {scan}"),
        },
        GraphVertex::Submap { id } => format!("submap {id}'s frame"),
    }
}

fn write_outputs(
    out: &Path,
    config: &RunConfig,
    map: &ProbabilityGrid,
    trajectory: &[(Stamp, Pose2)],
) -> Result<()> {
    write_map(out, map, &config.export).context("cannot write the map")?;
    write_tum(&out.join("trajectory.tum"), trajectory).context("cannot write the trajectory")?;
    write_atomic(&out.join("config.toml"), config.to_toml()?.as_bytes())
        .context("cannot write config.toml")?;
    Ok(())
}

/// Sleeps until `stamp` is due at `speed` times the log's pace; the first call sets
/// the clock.
fn pace(pacing: &mut Option<(Stamp, Instant)>, stamp: Stamp, speed: f64) {
    let (t0, w0) = *pacing.get_or_insert((stamp, Instant::now()));
    let due = stamp.seconds_since(t0) / speed.max(1e-3);
    if due.is_finite() && due > 0.0 {
        let wait = due - w0.elapsed().as_secs_f64();
        if wait > 0.0 {
            std::thread::sleep(std::time::Duration::from_secs_f64(wait.min(5.0)));
        }
    }
}

/// "merged N" of a run's summary, with the scans placed but not drawn into the map
/// said why: at the odometry pose onto unseen ground, or between the scans drawn of a
/// sensor faster than `[slam.submaps] draw_period`.
pub(crate) fn merged(st: &SlamStats) -> String {
    let mut text = format!("merged {}", st.inserted);
    if st.by_odometry > 0 {
        let _ = write!(
            text,
            " ({} unmatched at the odometry pose, onto ground the map had not seen)",
            st.by_odometry
        );
    }
    if st.not_drawn > 0 {
        let _ = write!(
            text,
            " (and {} more matched, not drawn: the sensor outpaces [slam.submaps] draw_period)",
            st.not_drawn
        );
    }
    text
}

/// Runs `lislam map`.
pub fn run(args: &MapArgs) -> Result<()> {
    let config = args.config()?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // Without a handler Ctrl-C would kill the process before the map is written.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed));
    }
    let source = args
        .log
        .file_name()
        .map_or("log".to_string(), |n| n.to_string_lossy().to_string());
    let mut replay = Replay {
        view: match &args.view {
            Some(addr) => Some(LiveView::start(addr, &source, true)?),
            None => None,
        },
        realtime: args.realtime.then_some(args.speed),
        judge_loops: false,
        corrected_log: args.corrected_log,
        pose_graph: args.pose_graph,
    };
    let s = map_log(
        &args.log,
        &args.output,
        &config,
        args.max_scans,
        !args.quiet && replay.view.is_none(),
        &stop,
        &mut replay,
    )?;
    let st = &s.stats;
    let rate = s.scans as f64 / s.wall.max(1e-9);
    outln!(
        "{}{} scans in {:.2} s ({:.2} s of it after the last scan): {:.0} scans/s, {}{}",
        if s.interrupted {
            "interrupted after "
        } else {
            ""
        },
        s.scans,
        s.wall,
        s.finish,
        rate,
        if s.log_seconds > 0.0 {
            format!(
                "{:.0}x real time ({:.1} s of log)",
                s.log_seconds / s.wall.max(1e-9),
                s.log_seconds
            )
        } else {
            "real-time factor n/a (no step between the log's stamps is between 0 and 60 s)"
                .to_string()
        },
        s.slowest.map_or(String::new(), |(t, line)| format!(
            "; slowest scan {:.1} ms (line {line})",
            1e3 * t
        ))
    );
    outln!(
        "{}, rejected {}, empty {}, coarse searches {}, mean match quality {:.3}",
        merged(st),
        st.rejected,
        st.empty,
        st.searched,
        s.mean_quality
    );
    if let Some(line) = wide_searches(st, s.loops.as_ref()) {
        outln!("{line}");
    }
    if let Some(l) = &s.loops {
        outln!(
            "loop closure: {} nodes ({} left the graph), {} submaps ({} trimmed; the kept hold {:.1} MB, {} max-grids built again; {}{} judged by their own nodes' score), {} searches (at most {} in one scan), {} loop edges ({} candidates refused: {} by refinement, {} seen from behind, {} implausible, {} ambiguous), {} optimisations, {} passes of final refinement ({} nodes matched in the last)",
            l.nodes, l.removed, l.submaps, l.trimmed, l.submap_bytes as f64 / 1e6, l.grid_rebuilds, l.own_score_mean().map_or(String::new(), |m| format!("their own nodes score {m:.2} in them at the median, on average; ")), l.judged_by_own_score, l.searches, l.most_searches_in_a_scan, l.loops, l.rejected + l.ambiguous + l.implausible + l.seen_from_behind, l.rejected, l.seen_from_behind, l.implausible, l.ambiguous, l.optimizations, l.final_passes, l.final_refined
        );
    }
    let mut also = String::new();
    if s.result.is_some() {
        if args.corrected_log {
            also += ", corrected.log";
        }
        if args.pose_graph && s.loops.is_some() {
            also += ", pose_graph.g2o";
        }
    }
    outln!(
        "wrote {}/map.pgm, map.yaml, map.png, trajectory.tum, config.toml{also}",
        args.output.display()
    );
    if let (Some(path), Some((map, trajectory))) = (&args.html, &s.result) {
        let raster = MapFrame::of(map, 2).context("cannot render the map for the report")?;
        let png =
            png_of_grid(map, &raster).map_err(|e| anyhow::anyhow!("cannot encode the map: {e}"))?;
        let summary = vec![
            format!("log: {}", args.log.display()),
            format!("{} scans in {:.2} s ({:.0} scans/s)", s.scans, s.wall, rate),
            format!(
                "{}, rejected {}, mean match quality {:.3}",
                merged(st),
                st.rejected,
                s.mean_quality
            ),
            format!(
                "updater {:?}, cell {} m, loop closure {}",
                config.slam.updater.kind,
                config.slam.grid.resolution,
                if config.loop_closure.enabled {
                    "on"
                } else {
                    "off"
                }
            ),
        ];
        let html = html_report(&source, &raster, &png, trajectory, &summary);
        write_atomic(path, html.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
        outln!("wrote {}", path.display());
    }
    if let (Some(view), Some((map, trajectory))) = (replay.view.as_mut(), &s.result) {
        let out = args.output.clone();
        view.finish_and_serve(map, &stop, || {
            write_outputs(&out, &config, map, trajectory)?;
            eprintln!("saved to {}", out.display());
            Ok(())
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        map: MapArgs,
    }

    /// The summary says where the scans merged but not drawn went.
    #[test]
    fn the_summary_accounts_for_scans_not_drawn() {
        let mut st = SlamStats {
            inserted: 103,
            ..SlamStats::default()
        };
        assert_eq!(merged(&st), "merged 103");
        st.not_drawn = 297;
        st.by_odometry = 2;
        let text = merged(&st);
        assert!(
            text.starts_with("merged 103 (2 unmatched at the odometry pose"),
            "{text}"
        );
        assert!(text.contains("(and 297 more matched, not drawn"), "{text}");
    }

    /// Occupied cells (probability at least 0.65, map_server's threshold) of `grid`.
    fn occupied(grid: &ProbabilityGrid) -> Vec<CellIndex> {
        let mut out = Vec::new();
        for (t, cells) in grid.tiles() {
            let o = lislam_core::grid::TiledGrid::<f32>::tile_origin(t);
            let side = lislam_core::grid::TILE_SIZE;
            for k in 0..cells.len() {
                if cells.get(k) >= 0.65 {
                    let k = k as i32;
                    out.push(CellIndex::new(o.x + k % side, o.y + k / side));
                }
            }
        }
        out
    }

    /// With global SLAM, the viewer's map grows with every merged scan, drawn at the
    /// scan's pose in the graph's frame, and restarts from the map redrawn after an
    /// optimisation: the frontend's own map, which the viewer showed before, holds no
    /// list of changed cells there and lies in the frontend's frame.
    #[test]
    fn the_view_of_global_slam_grows_scan_by_scan_in_the_graphs_frame() {
        let config = RunConfig::default();
        assert!(config.loop_closure.enabled, "loop closure is the default");
        let mut mapper = Mapper::new(&config).unwrap();
        // A lap of the README's walk: the room, the corridor both ways, back through
        // the room (the loop closes there).
        let mut walk = lislam_sim::scenario::experiment_walk();
        walk.motion = crate::sim_cmd::path_script(
            &walk.world,
            "1.2,0;4,0;4,4;4,-4;4,0;1.2,0;-1.5,0;1.2,0",
            0.5,
            1.0,
        )
        .unwrap();
        let sim = lislam_sim::Simulator::new(walk, 1, None);
        let mut scans = 0;
        let mut redrawn = 0;
        let mut last_optimizations = 0;
        for s in sim {
            let o = mapper.process(&s.scan).unwrap();
            scans += 1;
            if mapper.optimizations() != last_optimizations {
                last_optimizations = mapper.optimizations();
                let (map, t) = mapper.view_redrawn().unwrap();
                assert!(!occupied(map).is_empty() && t.len() == scans);
                redrawn += 1;
            }
            let (map, changed, points) = mapper.view_scan(&s.scan, &o);
            assert!(!points.is_empty());
            if o.status == ScanStatus::Inserted && o.drawn {
                assert!(!changed.is_empty(), "scan {scans} changed nothing");
                // Where the scan's points land, at its pose in the graph's frame, the
                // view has seen something.
                let seen = points
                    .iter()
                    .filter(|p| map.get(map.limits().cell_of(o.pose.transform(**p))) >= 0.0)
                    .count();
                assert!(seen * 10 >= points.len() * 9, "{seen} of {}", points.len());
            }
        }
        assert!(redrawn >= 1, "the walk is optimised at least once");
        // The view, drawn scan by scan, and the map redrawn from the final poses
        // agree: their occupied cells coincide within a cell.
        let (final_map, _) = mapper.finish().unwrap();
        let view: std::collections::HashSet<(i32, i32)> = occupied(mapper.view_map())
            .iter()
            .map(|c| (c.x, c.y))
            .collect();
        let walls = occupied(&final_map);
        let near = walls
            .iter()
            .filter(|c| (-1..=1).any(|dx| (-1..=1).any(|dy| view.contains(&(c.x + dx, c.y + dy)))))
            .count();
        // Measured: 919 of 947 (11 redraws); 807 of 947 when the view is never
        // replaced by the redrawn map, its early scans left where the graph had them
        // before it was optimised.
        assert!(near * 10 >= walls.len() * 9, "{near} of {}", walls.len());
    }

    /// A corrected log's odometry is its robot or laser pose; raw odometry, or none, is
    /// not.
    #[test]
    fn odometry_that_is_the_reference_is_recognised() {
        use lislam_core::ScanGeometry;
        let geometry = ScanGeometry {
            angle_min: -1.0,
            angle_increment: 0.01,
            beams: 3,
            range_min: 0.1,
            range_max: 10.0,
            robot_from_sensor: Pose2::new(0.2, 0.0, 0.1),
        };
        let robot = Pose2::new(3.0, -1.0, 2.5);
        let mut scan = LaserScan {
            stamp: Stamp(0),
            geometry,
            ranges: vec![1.0f32; 3],
            odometry: Some(robot),
        };
        assert!(odometry_is_reference(&scan, Some(robot)));
        scan.odometry = Some(robot * geometry.robot_from_sensor);
        assert!(odometry_is_reference(&scan, Some(robot)));
        scan.odometry = Some(robot * Pose2::new(0.0, 1e-3, 0.0));
        assert!(!odometry_is_reference(&scan, Some(robot)));
        assert!(!odometry_is_reference(&scan, None));
        scan.odometry = None;
        assert!(!odometry_is_reference(&scan, Some(robot)));
    }

    /// `--synthetic-odometry` sets the default synthesis; `--no-odometry` clears one a
    /// configuration asked for.
    #[test]
    fn synthetic_odometry_flags() {
        let c = Cli::try_parse_from(["x", "log", "--synthetic-odometry"])
            .unwrap()
            .map
            .config()
            .unwrap();
        assert_eq!(c.synthetic_odometry, Some(SyntheticOdometry::default()));
        assert!(c.slam.motion.use_odometry);
        assert!(
            Cli::try_parse_from(["x", "log", "--synthetic-odometry", "--no-odometry"]).is_err()
        );
    }

    /// The wide-search line: none when no search ran; the kept submaps' share only
    /// with loop closure.
    #[test]
    fn the_wide_search_line_says_what_ran_and_what_it_found() {
        let mut st = SlamStats::default();
        assert_eq!(wide_searches(&st, None), None);
        st.relocalization_searches = 4;
        st.relocalized = 1;
        let single = wide_searches(&st, None).unwrap_or_default();
        assert_eq!(
            single,
            "wide searches (lost, or matched poorly): 4, scans found again by them: 1"
        );
        let loops = LoopStats {
            relocalization_searches: 24,
            ..LoopStats::default()
        };
        let global = wide_searches(&st, Some(&loops)).unwrap_or_default();
        assert!(
            global.contains(": 4 (and 24 of kept submaps), scans found"),
            "{global}"
        );
    }

    /// `--no-loop-closure` wins over a configuration that turns loop closure on, and
    /// cannot be given with `--loop-closure`.
    #[test]
    fn no_loop_closure_overrides_the_configuration() {
        // Removed when dropped, whether the test passes or not.
        let dir = tempfile::Builder::new()
            .prefix("lislam-nlc-")
            .tempdir()
            .unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, "[loop_closure]\nenabled = true\n").unwrap();
        let p = path.to_str().unwrap();
        let config = |extra: &[&str]| {
            let mut argv = vec!["lislam", "log", "--config", p];
            argv.extend_from_slice(extra);
            Cli::try_parse_from(argv).map(|c| c.map.config().unwrap())
        };
        assert!(config(&[]).unwrap().loop_closure.enabled);
        assert!(!config(&["--no-loop-closure"]).unwrap().loop_closure.enabled);
        assert!(config(&["--loop-closure", "--no-loop-closure"]).is_err());
        // Loop closure is the default, and `--loop-closure` overrides a configuration
        // that turns it off.
        let bare = Cli::try_parse_from(["lislam", "log"]).map(|c| c.map.config().unwrap());
        assert!(bare.unwrap().loop_closure.enabled);
        std::fs::write(&path, "[loop_closure]\nenabled = false\n").unwrap();
        assert!(!config(&[]).unwrap().loop_closure.enabled);
        assert!(config(&["--loop-closure"]).unwrap().loop_closure.enabled);
    }

    /// Log time counts the intervals a mapper had to keep up with: not a first scan,
    /// not stamps that stand still or go back, not a jump of the clock.
    #[test]
    fn log_time_leaves_out_jumps_and_stalls() {
        let s = Stamp::from_micros;
        assert_eq!(log_time_between(None, s(5_000_000)), 0.0);
        assert!((log_time_between(Some(s(0)), s(100_000)) - 0.1).abs() < 1e-12);
        assert_eq!(log_time_between(Some(s(100_000)), s(100_000)), 0.0);
        assert_eq!(log_time_between(Some(s(100_000)), s(0)), 0.0);
        // The infinite corridor's stamps leap from -1.8 s to 2^32 ms.
        assert_eq!(
            log_time_between(Some(s(-1_820_000)), s(4_294_970_000_000)),
            0.0
        );
        assert!((log_time_between(Some(s(0)), s(59_900_000)) - 59.9).abs() < 1e-9);
        assert_eq!(log_time_between(Some(s(0)), s(60_100_000)), 0.0);
    }
}
