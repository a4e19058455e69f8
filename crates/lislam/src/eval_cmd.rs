//! `lislam eval`: trajectory accuracy.

use anyhow::{Context, Result};
use clap::Subcommand;
use lislam_io::metrics::{parse_relations, reference_metric, relations_metric, Trajectory};
use lislam_io::{LogReader, ReaderOptions};
use std::path::{Path, PathBuf};

/// `lislam eval` subcommands.
#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// The relations metric of Kuemmerle et al. (2009), as Cartographer reports it.
    Relations {
        /// Trajectory in TUM format (as written by `lislam map`).
        #[arg(long)]
        trajectory: PathBuf,
        /// Relations file (`t1 t2 x y z roll pitch yaw`).
        #[arg(long)]
        relations: PathBuf,
        /// Seconds added to the trajectory's stamps to reach the relations' clock (logs
        /// with logger-relative stamps need the log's start time here).
        #[arg(long, default_value_t = 0.0)]
        time_offset: f64,
        /// Largest stamp difference (s) for a pose to stand for a relation's stamp.
        #[arg(long, default_value_t = 0.01)]
        tolerance: f64,
    },
    /// Relative pose error and aligned absolute error against a reference trajectory.
    Reference {
        /// Trajectory in TUM format.
        #[arg(long)]
        trajectory: PathBuf,
        /// Reference: a TUM file, or a log whose scans carry reference poses (the
        /// corrected poses of a CARMEN log).
        #[arg(long)]
        reference: PathBuf,
        /// Largest stamp difference (s) to pair poses.
        #[arg(long, default_value_t = 0.01)]
        tolerance: f64,
        /// Pairs this many poses apart for the relative error.
        #[arg(long, default_value_t = 1)]
        delta: usize,
    },
}

/// Reads a TUM trajectory file.
pub fn read_tum(path: &Path) -> Result<Trajectory> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read trajectory {}", path.display()))?;
    Ok(Trajectory::parse_tum(&text, path)?)
}

/// Reads a reference trajectory from a TUM file or from a log's reference poses.
pub fn read_reference(path: &Path) -> Result<Trajectory> {
    if let Ok(t) = read_tum(path) {
        return Ok(t);
    }
    let reader = LogReader::open(path, &ReaderOptions::default()).with_context(|| {
        format!(
            "{} is neither a TUM trajectory nor a readable log",
            path.display()
        )
    })?;
    let mut t = Trajectory::default();
    for r in reader {
        let r = r?;
        if let Some(p) = r.reference {
            t.stamps.push(r.scan.stamp);
            t.poses.push(p);
        }
    }
    anyhow::ensure!(
        !t.is_empty(),
        "{}: the log carries no reference poses",
        path.display()
    );
    Ok(t)
}

/// Runs `lislam eval`.
pub fn run(cmd: &EvalCommand) -> Result<()> {
    match cmd {
        EvalCommand::Relations {
            trajectory,
            relations,
            time_offset,
            tolerance,
        } => {
            let t = read_tum(trajectory)?;
            let text = std::fs::read_to_string(relations)
                .with_context(|| format!("cannot read relations {}", relations.display()))?;
            let rel = parse_relations(&text, relations)?;
            let m = relations_metric(&t, &rel, *time_offset, *tolerance);
            anyhow::ensure!(
                m.used > 0,
                "no relation has poses at both stamps within {tolerance} s; if the \
                 trajectory's stamps are relative to the log's start, pass --time-offset"
            );
            println!("{}", m.report());
        }
        EvalCommand::Reference {
            trajectory,
            reference,
            tolerance,
            delta,
        } => {
            let t = read_tum(trajectory)?;
            let r = read_reference(reference)?;
            let m = reference_metric(&t, &r, *tolerance, *delta)?;
            println!("{}", m.report());
        }
    }
    Ok(())
}
