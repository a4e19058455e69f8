//! The browser view from the command line: `--view` on `map` and `live`, and
//! `lislam view DIR` for a finished run.

use crate::eval_cmd::{load_map_grid, read_tum};
use anyhow::{Context, Result};
use clap::Args;
use lislam_core::{Point2, Pose2, ProbabilityGrid, ScanOutcome};
use lislam_viewer::protocol::Status;
use lislam_viewer::{Command, ViewOptions, Viewer};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The address `--view` binds when given without one.
pub const DEFAULT_VIEW: &str = "127.0.0.1:8080";

/// Parses `--view`'s address; a bare port means 127.0.0.1.
pub fn parse_addr(s: &str) -> Result<SocketAddr> {
    if let Ok(port) = s.parse::<u16>() {
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    s.parse()
        .with_context(|| format!("--view {s:?} is not an address like 127.0.0.1:8080"))
}

/// A viewer attached to a mapping loop.
pub struct LiveView {
    viewer: Viewer,
    started: Instant,
    status: Status,
    rate_window: (Instant, usize),
    points: Vec<Point2>,
    last_pose: Option<Pose2>,
}

impl LiveView {
    /// Starts the server and prints where it is.
    pub fn start(addr: &str, source: &str, can_pause: bool) -> Result<Self> {
        let addr = parse_addr(addr)?;
        let viewer = Viewer::start(ViewOptions {
            addr,
            title: source.to_string(),
            ..ViewOptions::default()
        })?;
        if !viewer.addr().ip().is_loopback() {
            eprintln!(
                "note: the viewer listens on {} and is reachable from other machines; the page is read-only except for its save and pause buttons",
                viewer.addr()
            );
        }
        eprintln!("viewer: {}", viewer.url());
        Ok(Self {
            viewer,
            started: Instant::now(),
            status: Status {
                source: source.to_string(),
                can_pause,
                ..Status::default()
            },
            rate_window: (Instant::now(), 0),
            points: Vec::new(),
            last_pose: None,
        })
    }

    /// After each scan: the map cells it changed, its points (robot frame) and outcome.
    pub fn scan(
        &mut self,
        map: &ProbabilityGrid,
        changed: &[lislam_core::CellIndex],
        points: &[Point2],
        outcome: &ScanOutcome,
        dropped: usize,
    ) {
        self.status.scans += 1;
        self.status.quality = outcome.quality;
        self.status.dropped = dropped;
        self.status.elapsed = self.started.elapsed().as_secs_f64();
        let (t0, n0) = self.rate_window;
        let dt = t0.elapsed().as_secs_f64();
        if dt >= 1.0 {
            self.status.rate = (self.status.scans - n0) as f64 / dt;
            self.rate_window = (Instant::now(), self.status.scans);
        }
        self.last_pose = Some(outcome.pose);
        self.points.clear();
        self.points
            .extend(points.iter().map(|p| outcome.pose.transform(*p)));
        self.viewer.map_changed(changed);
        self.viewer.push_trajectory(outcome.pose);
        self.viewer
            .set_pose(outcome.pose, &self.points, self.status.clone());
        self.viewer.flush(map, false);
    }

    /// The whole map and trajectory changed (loop closure).
    pub fn replace(&mut self, map: &ProbabilityGrid, trajectory: impl IntoIterator<Item = Pose2>) {
        self.viewer.replace_trajectory(trajectory);
        self.viewer.replace_map(map);
    }

    /// A button pressed since the last call.
    pub fn command(&self) -> Option<Command> {
        self.viewer.poll_command()
    }

    /// Shows the pause state.
    pub fn set_paused(&mut self, map: &ProbabilityGrid, paused: bool) {
        self.status.paused = paused;
        self.viewer.set_pose(
            self.viewer_pose(),
            &self.points.clone(),
            self.status.clone(),
        );
        self.viewer.flush(map, true);
    }

    fn viewer_pose(&self) -> Pose2 {
        self.last_pose.unwrap_or(Pose2::IDENTITY)
    }

    /// The run has ended: show the final map and keep serving until Ctrl-C, answering
    /// the save button with `save`.
    pub fn finish_and_serve(
        &mut self,
        map: &ProbabilityGrid,
        stop: &AtomicBool,
        mut save: impl FnMut() -> Result<()>,
    ) -> Result<()> {
        self.status.finished = true;
        self.status.elapsed = self.started.elapsed().as_secs_f64();
        self.viewer.set_pose(
            self.viewer_pose(),
            &self.points.clone(),
            self.status.clone(),
        );
        self.viewer.replace_map(map);
        eprintln!(
            "viewer: the final map is at {}; Ctrl-C to quit",
            self.viewer.url()
        );
        while !stop.load(Ordering::Relaxed) {
            if self.viewer.poll_command() == Some(Command::Save) {
                save()?;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(())
    }
}

/// Arguments of `lislam view`.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// A run's output folder (map.yaml + map.pgm, trajectory.tum).
    pub dir: PathBuf,
    /// Where to serve the page.
    #[arg(long, default_value = DEFAULT_VIEW)]
    pub view: String,
}

/// Runs `lislam view`: serves a finished map and trajectory until Ctrl-C.
pub fn run_view(args: &ViewArgs) -> Result<()> {
    let yaml = args.dir.join("map.yaml");
    let map = load_map_grid(&yaml)
        .with_context(|| format!("cannot load the map of {}", args.dir.display()))?;
    let tum = args.dir.join("trajectory.tum");
    let trajectory: Vec<Pose2> = if tum.is_file() {
        read_tum(&tum)?.poses
    } else {
        eprintln!("note: {} not found; showing the map alone", tum.display());
        Vec::new()
    };
    let stop = std::sync::Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed));
    }
    let mut view = LiveView::start(&args.view, &args.dir.display().to_string(), false)?;
    view.last_pose = trajectory.last().copied();
    view.status.scans = trajectory.len();
    view.replace(&map, trajectory.iter().copied());
    view.finish_and_serve(&map, &stop, || {
        eprintln!("note: lislam view shows a finished run; its files are already saved");
        Ok(())
    })
}
