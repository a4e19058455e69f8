//! `lislam`: 2D laser SLAM with lateral-inhibition map updates, from the terminal.

mod config;
mod eval_cmd;
mod map_cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// 2D laser SLAM after Fujiki & Toda (AICS 2016): scan-to-map matching and a
/// lateral-inhibition map update that keeps walls thin over long runs.
#[derive(Debug, Parser)]
#[command(name = "lislam", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Build a map from a laser log (CARMEN, BreezySLAM .dat, ROS 1 bag).
    Map(map_cmd::MapArgs),
    /// Evaluate a trajectory.
    #[command(subcommand)]
    Eval(eval_cmd::EvalCommand),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("LISLAM_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Map(args) => map_cmd::run(&args),
        Command::Eval(cmd) => eval_cmd::run(&cmd),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
