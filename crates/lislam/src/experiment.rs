//! Running a simulated scenario through the mapper and measuring it against the truth.

use indicatif::ProgressBar;
use lislam_core::{Pose2, Slam, SlamOptions, Stamp, UpdaterKind};
use lislam_sim::motion::OdometryNoise;
use lislam_sim::{MapQuality, PoseErrors, Scenario, Simulator};

/// Measurements at one moment of a run.
#[derive(Debug, Clone, Copy)]
pub struct Checkpoint {
    /// Minutes into the run.
    pub minutes: f64,
    /// Pose error over the run so far.
    pub pose: PoseErrors,
    /// Map quality at that moment.
    pub map: MapQuality,
}

/// The outcome of one simulated run.
pub struct RunResult {
    /// The pipeline, holding the final map.
    pub slam: Slam,
    /// Estimated poses (map frame) and stamps.
    pub estimate: Vec<(Stamp, Pose2)>,
    /// True poses (world frame).
    pub truth: Vec<(Stamp, Pose2)>,
    /// Measurements at the requested checkpoints and at the end.
    pub checkpoints: Vec<Checkpoint>,
    /// Wall-clock seconds spent mapping (simulation excluded).
    pub mapping_seconds: f64,
}

/// Occupied threshold used for map quality (map_server's `occupied_thresh`).
pub const OCCUPIED: f32 = 0.65;

/// Simulates `scenario` with `seed` and maps it with `options`; measures at each of
/// `checkpoints` (minutes) and at the end.
pub fn run(
    scenario: &Scenario,
    seed: u64,
    odometry: Option<OdometryNoise>,
    options: SlamOptions,
    checkpoints: &[f64],
    bar: &ProgressBar,
) -> anyhow::Result<RunResult> {
    let mut slam = Slam::new(options)?;
    let sim = Simulator::new(scenario.clone(), seed, odometry);
    let rate = scenario.sensor.rate_hz;
    bar.set_length(sim.len());
    let mut estimate = Vec::new();
    let mut truth = Vec::new();
    let mut est_poses = Vec::new();
    let mut true_poses = Vec::new();
    let mut out = Vec::new();
    let mut next = 0usize;
    let mut mapping = 0.0;
    for (k, s) in sim.enumerate() {
        let t0 = std::time::Instant::now();
        let o = slam.process(&s.scan);
        mapping += t0.elapsed().as_secs_f64();
        estimate.push((o.stamp, o.pose));
        truth.push((o.stamp, s.truth));
        est_poses.push(o.pose);
        true_poses.push(s.truth);
        let minutes = (k + 1) as f64 / rate / 60.0;
        while next < checkpoints.len() && minutes >= checkpoints[next] - 1e-9 {
            out.push(measure(
                &slam,
                &est_poses,
                &true_poses,
                scenario,
                checkpoints[next],
            ));
            next += 1;
        }
        if k % 32 == 0 {
            bar.set_position(k as u64);
            bar.set_message(format!(
                "x {:+.2} y {:+.2} th {:+.2}  q {:.2}",
                o.pose.x, o.pose.y, o.pose.theta, o.quality
            ));
        }
    }
    let minutes = true_poses.len() as f64 / rate / 60.0;
    if out
        .last()
        .is_none_or(|c| (c.minutes - minutes).abs() > 1e-6)
    {
        out.push(measure(&slam, &est_poses, &true_poses, scenario, minutes));
    }
    bar.finish_and_clear();
    Ok(RunResult {
        slam,
        estimate,
        truth,
        checkpoints: out,
        mapping_seconds: mapping,
    })
}

fn measure(
    slam: &Slam,
    est: &[Pose2],
    truth: &[Pose2],
    scenario: &Scenario,
    minutes: f64,
) -> Checkpoint {
    let world_from_map = truth.first().copied().unwrap_or(Pose2::IDENTITY);
    Checkpoint {
        minutes,
        pose: PoseErrors::compute(est, truth),
        map: MapQuality::compute(slam.map(), world_from_map, &scenario.world, OCCUPIED),
    }
}

/// The name of an updater for tables.
pub fn updater_name(k: UpdaterKind) -> &'static str {
    match k {
        UpdaterKind::LateralInhibition => "lateral-inhibition",
        UpdaterKind::LogOdds => "log-odds",
    }
}
