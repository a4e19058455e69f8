//! `lislam sensor`: the SCIP 2.0 emulator.

use anyhow::{Context, Result};
use clap::{Subcommand, ValueEnum};
use lislam_io::{LogReader, ReaderOptions};
use lislam_sensors::emulator::{
    serve_tcp, Boot, Emulator, Faults, ScanFeed, SensorProfile, ServeOptions,
};
use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::Arc;

/// Emulated models.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModelArg {
    /// URG-04LX-UG01 (steps 44..725 of 1024, 20-5600 mm, 10 Hz).
    Urg04lx,
    /// UTM-30LX (steps 0..1080 of 1440, 0.1-30 m, 40 Hz).
    Utm30lx,
    /// UST-10LX (steps 0..1080 of 1440, 0.02-30 m, 40 Hz).
    Ust10lx,
}

/// `lislam sensor` subcommands.
#[derive(Debug, Subcommand)]
pub enum SensorCommand {
    /// Identify a sensor: VV/PP (model, firmware, serial, geometry).
    Info {
        /// The sensor.
        #[command(flatten)]
        sensor: crate::live_cmd::SensorAddr,
    },
    /// Serve SCIP 2.0 like a real unit, over TCP (an Ethernet unit) or a
    /// pseudo-terminal (a USB unit), playing back a log's scans at the log's pace, or
    /// the simulator, in a loop.
    Emulate(EmulateArgs),
}

/// Arguments of `lislam sensor emulate`.
#[derive(Debug, clap::Args)]
pub struct EmulateArgs {
    /// Address to listen on (port 10940 is the Ethernet units' default).
    #[arg(long, default_value = "127.0.0.1:10940")]
    tcp: String,
    /// Serve on a pseudo-terminal instead of TCP, as a USB unit on /dev/ttyACM0: its
    /// device (/dev/pts/N) is printed, and linked from LINK if given.
    #[arg(long, num_args = 0..=1, default_missing_value = "", value_name = "LINK")]
    pty: Option<PathBuf>,
    /// The log whose scans to serve (its beam count must match the model).
    #[arg(
        long,
        conflicts_with = "scenario",
        required_unless_present = "scenario"
    )]
    log: Option<PathBuf>,
    /// Serve a simulated scenario instead of a log, with the model's sensor.
    #[arg(long, value_enum)]
    scenario: Option<crate::sim_cmd::ScenarioArg>,
    /// Seed of the simulated scenario.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Length of the `room` scenario (minutes).
    #[arg(long, default_value_t = 1.0)]
    minutes: f64,
    /// The model whose VV/PP to report.
    #[arg(long, value_enum, default_value = "urg04lx")]
    model: ModelArg,
    /// The protocol the unit speaks when powered on.
    #[arg(long, value_enum, default_value = "scip2")]
    boot: BootArg,
    /// Sensor milliseconds per host millisecond: above 1, an hour of scanning in less
    /// than an hour (the unit's clock runs as fast).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// The unit's time since power-on when a client connects (s): its 24-bit
    /// millisecond clock wraps at 16777.216 s.
    #[arg(long, default_value_t = 0.0)]
    uptime: f64,
    /// Stop after serving this many TCP connections (default: serve forever).
    #[arg(long)]
    connections: Option<usize>,
    /// Fault injection: corrupt the checksum of every n-th streamed scan.
    #[arg(long, default_value_t = 0)]
    bad_checksum_every: u32,
    /// Fault injection: drop each connection after this many streamed scans.
    #[arg(long, default_value_t = 0)]
    drop_after: u32,
    /// Fault injection: fall silent after this many streamed scans (connection open).
    #[arg(long, default_value_t = 0)]
    stall_after: u32,
}

/// Power-on protocols.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BootArg {
    /// SCIP 2.0.
    Scip2,
    /// SCIP 1.1, switched to 2.0 by `SCIP2.0` (URG-04LX firmware 3.x as shipped).
    #[value(name = "scip1.1")]
    Scip11,
    /// SCIP 1.1 only (URG-04LX firmware before 3.0).
    #[value(name = "scip1.1-only")]
    Scip11Only,
}

/// A log's scans (mm) with their stamps (ms from the first), served at the log's pace.
struct LogFeed {
    scans: Arc<Vec<(i64, Vec<u32>)>>,
    k: usize,
}

impl ScanFeed for LogFeed {
    fn next_scan(&mut self) -> Option<Vec<u32>> {
        let s = self.scans.get(self.k % self.scans.len().max(1))?.1.clone();
        self.k += 1;
        Some(s)
    }

    fn gap_ms(&self) -> Option<u32> {
        // `k` scans served: the next is `k % n`. Wrapping to the first again (or before
        // any): a turn of the mirror.
        let next = self.k % self.scans.len().max(1);
        if next == 0 {
            return None;
        }
        let gap = self.scans.get(next)?.0 - self.scans.get(next - 1)?.0;
        u32::try_from(gap).ok()
    }
}

/// The simulator, run as scans are asked for (an hour at 40 Hz does not fit in
/// memory at once), restarted when it runs dry.
struct SimFeed {
    scenario: lislam_sim::Scenario,
    seed: u64,
    sim: lislam_sim::Simulator,
}

impl ScanFeed for SimFeed {
    fn next_scan(&mut self) -> Option<Vec<u32>> {
        let s = match self.sim.next() {
            Some(s) => s,
            None => {
                self.sim = lislam_sim::Simulator::new(self.scenario.clone(), self.seed, None);
                self.sim.next()?
            }
        };
        Some(to_mm(&s.scan.ranges))
    }
}

fn to_mm(ranges: &[f32]) -> Vec<u32> {
    ranges
        .iter()
        .map(|m| {
            if m.is_finite() && *m > 0.0 {
                (f64::from(*m) * 1000.0).round().min(262_143.0) as u32
            } else {
                0
            }
        })
        .collect()
}

/// Either feed, chosen at run time.
enum Feed {
    Log(LogFeed),
    Sim(Box<SimFeed>),
}

impl ScanFeed for Feed {
    fn next_scan(&mut self) -> Option<Vec<u32>> {
        match self {
            Self::Log(f) => f.next_scan(),
            Self::Sim(f) => f.next_scan(),
        }
    }
    fn gap_ms(&self) -> Option<u32> {
        match self {
            Self::Log(f) => f.gap_ms(),
            Self::Sim(f) => f.gap_ms(),
        }
    }
}

/// Runs `lislam sensor`.
pub fn run(cmd: &SensorCommand) -> Result<()> {
    match cmd {
        SensorCommand::Info { sensor } => crate::live_cmd::run_info(sensor),
        SensorCommand::Emulate(a) => emulate(a),
    }
}

fn emulate(a: &EmulateArgs) -> Result<()> {
    let profile = match a.model {
        ModelArg::Urg04lx => SensorProfile::urg_04lx(),
        ModelArg::Utm30lx => SensorProfile::utm_30lx(),
        ModelArg::Ust10lx => SensorProfile::ust_10lx(),
    };
    anyhow::ensure!(
        a.speed.is_finite() && a.speed > 0.0,
        "--speed must be positive, not {}",
        a.speed
    );
    anyhow::ensure!(
        a.uptime.is_finite() && (0.0..4e6).contains(&a.uptime),
        "--uptime must be 0 to 4000000 s, not {}",
        a.uptime
    );
    let (make_feed, source): (Box<dyn Fn() -> Feed>, String) = match (&a.log, a.scenario) {
        (_, Some(sc)) => {
            let mut scenario = crate::sim_cmd::builtin_scenario(sc, a.minutes, 0.8, a.seed);
            scenario.sensor = match a.model {
                ModelArg::Urg04lx => lislam_sim::SensorModel::urg_04lx(),
                // The simulator's 270 deg, 1081-beam model stands for both.
                ModelArg::Utm30lx | ModelArg::Ust10lx => lislam_sim::SensorModel::utm_30lx(),
            };
            let source = format!(
                "the simulated scenario {:?} (seed {})",
                scenario.name, a.seed
            );
            let seed = a.seed;
            let make = move || {
                let sim = lislam_sim::Simulator::new(scenario.clone(), seed, None);
                Feed::Sim(Box::new(SimFeed {
                    scenario: scenario.clone(),
                    seed,
                    sim,
                }))
            };
            (Box::new(make), source)
        }
        (Some(log), None) => {
            let mut scans = Vec::new();
            let mut first: Option<i64> = None;
            for r in LogReader::open(log, &ReaderOptions::default())? {
                let r = r?;
                anyhow::ensure!(
                    r.scan.ranges.len() == profile.spec.steps(),
                    "{}:{}: the scan has {} beams; the {} serves {} steps (choose another --model)",
                    log.display(),
                    r.line,
                    r.scan.ranges.len(),
                    profile.model,
                    profile.spec.steps()
                );
                let ns = r.scan.stamp.0;
                let t0 = *first.get_or_insert(ns);
                // Milliseconds from the first scan, rounded once (not gap by gap, which
                // would drift).
                let ms = ((ns - t0) as f64 / 1e6).round() as i64;
                scans.push((ms, to_mm(&r.scan.ranges)));
            }
            anyhow::ensure!(!scans.is_empty(), "{}: no scans", log.display());
            let scans = Arc::new(scans);
            let make = move || {
                Feed::Log(LogFeed {
                    scans: scans.clone(),
                    k: 0,
                })
            };
            (Box::new(make), log.display().to_string())
        }
        (None, None) => anyhow::bail!("give --log or --scenario"),
    };
    let faults = Faults {
        bad_checksum_every: a.bad_checksum_every,
        drop_after: a.drop_after,
        stall_after: a.stall_after,
    };
    let boot = match a.boot {
        BootArg::Scip2 => Boot::Scip20,
        BootArg::Scip11 => Boot::Scip11,
        BootArg::Scip11Only => Boot::Scip11Only,
    };
    let options = ServeOptions {
        speed: a.speed,
        uptime_ms: (a.uptime * 1000.0).round() as u32,
    };
    let make = || Emulator::new(profile.clone(), make_feed(), faults).with_boot(boot);
    let pace = if a.speed == 1.0 {
        String::new()
    } else {
        format!(" at {}x real time", a.speed)
    };
    if let Some(link) = &a.pty {
        return serve_on_pty(link, make(), options, &profile, &source, &pace);
    }
    let listener =
        TcpListener::bind(&a.tcp).with_context(|| format!("cannot listen on {}", a.tcp))?;
    outln!(
        "emulating a {} on {} with {} (looped){pace}",
        profile.model,
        listener
            .local_addr()
            .map_or(a.tcp.clone(), |a| a.to_string()),
        source
    );
    serve_tcp(&listener, a.connections, options, make).context("emulator stopped")
}

#[cfg(unix)]
fn serve_on_pty(
    link: &std::path::Path,
    mut emu: Emulator<Feed>,
    options: ServeOptions,
    profile: &SensorProfile,
    source: &str,
    pace: &str,
) -> Result<()> {
    let pty = lislam_sensors::pty::Pty::open().context("cannot open a pseudo-terminal")?;
    let dev = pty.path().to_path_buf();
    let mut shown = dev.display().to_string();
    if !link.as_os_str().is_empty() {
        // Replace a stale link from an earlier run, never a real file.
        if link.is_symlink() {
            std::fs::remove_file(link)
                .with_context(|| format!("cannot replace {}", link.display()))?;
        }
        std::os::unix::fs::symlink(&dev, link)
            .with_context(|| format!("cannot link {} to {}", link.display(), dev.display()))?;
        shown = format!("{} (linked from {})", dev.display(), link.display());
    }
    outln!(
        "emulating a {} on {} with {} (looped){pace}",
        profile.model,
        shown,
        source
    );
    lislam_sensors::pty::serve_pty(pty, &mut emu, options).context("emulator stopped")
}

#[cfg(not(unix))]
fn serve_on_pty(
    _: &std::path::Path,
    _: Emulator<Feed>,
    _: ServeOptions,
    _: &SensorProfile,
    _: &str,
    _: &str,
) -> Result<()> {
    anyhow::bail!("--pty needs a Unix pseudo-terminal; use --tcp")
}
