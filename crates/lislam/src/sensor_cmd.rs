//! `lislam sensor`: the SCIP 2.0 emulator.

use anyhow::{Context, Result};
use clap::{Subcommand, ValueEnum};
use lislam_io::{LogReader, ReaderOptions};
use lislam_sensors::emulator::{serve_tcp, Emulator, Faults, SensorProfile};
use std::net::TcpListener;
use std::path::PathBuf;

/// Emulated models.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ModelArg {
    /// URG-04LX-UG01 (steps 44..725 of 1024, 20-5600 mm, 10 Hz).
    Urg04lx,
    /// UTM-30LX (steps 0..1080 of 1440, 0.1-30 m, 40 Hz).
    Utm30lx,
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
    /// Serve SCIP 2.0 like a real unit over TCP, playing back a log's scans in a loop.
    Emulate {
        /// Address to listen on (port 10940 is the Ethernet units' default).
        #[arg(long, default_value = "127.0.0.1:10940")]
        tcp: String,
        /// The log whose scans to serve (its beam count must match the model).
        #[arg(
            long,
            conflicts_with = "scenario",
            required_unless_present = "scenario"
        )]
        log: Option<PathBuf>,
        /// Serve a simulated scenario instead of a log (seed 1, the model's sensor).
        #[arg(long, value_enum)]
        scenario: Option<crate::sim_cmd::ScenarioArg>,
        /// Seed of the simulated scenario.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The model whose VV/PP to report.
        #[arg(long, value_enum, default_value = "urg04lx")]
        model: ModelArg,
        /// Stop after serving this many connections (default: serve forever).
        #[arg(long)]
        connections: Option<usize>,
        /// Fault injection: corrupt the checksum of every n-th streamed scan.
        #[arg(long, default_value_t = 0)]
        bad_checksum_every: u32,
        /// Fault injection: drop each connection after this many streamed scans.
        #[arg(long, default_value_t = 0)]
        drop_after: u32,
    },
}

/// Runs `lislam sensor`.
pub fn run(cmd: &SensorCommand) -> Result<()> {
    match cmd {
        SensorCommand::Info { sensor } => crate::live_cmd::run_info(sensor)?,
        SensorCommand::Emulate {
            tcp,
            log,
            scenario,
            seed,
            model,
            connections,
            bad_checksum_every,
            drop_after,
        } => {
            let profile = match model {
                ModelArg::Urg04lx => SensorProfile::urg_04lx(),
                ModelArg::Utm30lx => SensorProfile::utm_30lx(),
            };
            let to_mm = |ranges: &[f32]| -> Vec<u32> {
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
            };
            let mut scans: Vec<Vec<u32>> = Vec::new();
            let source = match (log, scenario) {
                (_, Some(sc)) => {
                    let mut sc = crate::sim_cmd::builtin_scenario(*sc, 1.0, 0.8, *seed);
                    sc.sensor = match model {
                        ModelArg::Urg04lx => lislam_sim::SensorModel::urg_04lx(),
                        ModelArg::Utm30lx => lislam_sim::SensorModel::utm_30lx(),
                    };
                    let name = sc.name.clone();
                    for s in lislam_sim::Simulator::new(sc, *seed, None) {
                        scans.push(to_mm(&s.scan.ranges));
                    }
                    format!("the simulated scenario {name:?} (seed {seed})")
                }
                (Some(l), None) => l.display().to_string(),
                (None, None) => anyhow::bail!("give --log or --scenario"),
            };
            let from_log = log.as_deref().filter(|_| scenario.is_none());
            for r in from_log
                .map(|l| LogReader::open(l, &ReaderOptions::default()))
                .transpose()?
                .into_iter()
                .flatten()
            {
                let r = r?;
                let log = from_log.unwrap_or(std::path::Path::new(""));
                anyhow::ensure!(
                    r.scan.ranges.len() == profile.steps(),
                    "{}:{}: the scan has {} beams; the {} serves {} steps (choose another --model)",
                    log.display(),
                    r.line,
                    r.scan.ranges.len(),
                    profile.model,
                    profile.steps()
                );
                scans.push(to_mm(&r.scan.ranges));
            }
            let listener =
                TcpListener::bind(tcp).with_context(|| format!("cannot listen on {tcp}"))?;
            outln!(
                "emulating a {} on {} with {} scans of {} (looped)",
                profile.model,
                listener.local_addr().map_or(tcp.clone(), |a| a.to_string()),
                scans.len(),
                source
            );
            let faults = Faults {
                bad_checksum_every: *bad_checksum_every,
                drop_after: *drop_after,
            };
            serve_tcp(&listener, *connections, || {
                let scans = scans.clone();
                let mut k = 0usize;
                let feed = move || {
                    let s = scans.get(k % scans.len().max(1)).cloned();
                    k += 1;
                    s
                };
                Emulator::new(profile.clone(), feed, faults)
            })
            .context("emulator stopped")?;
        }
    }
    Ok(())
}
