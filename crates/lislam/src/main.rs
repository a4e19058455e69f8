//! `lislam`: 2D laser SLAM with lateral-inhibition map updates, from the terminal.

/// `println!` that ignores a closed stdout (`lislam map ... | head`) instead of
/// panicking.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// `print!` that ignores a closed stdout.
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
    }};
}

mod bench_cmd;
mod config;
mod eval_cmd;
mod experiment;
mod live_cmd;
mod map_cmd;
mod sensor_cmd;
mod sim_cmd;
mod view_cmd;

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
    /// Simulate the hand-carried room-to-corridor walk, map it live and compare with
    /// the ground truth (no files needed).
    Demo(sim_cmd::DemoArgs),
    /// Build a map from a laser log (CARMEN, BreezySLAM .dat, ROS 1 bag).
    Map(map_cmd::MapArgs),
    /// Map live from a Hokuyo over TCP (SCIP 2.0).
    Live(live_cmd::LiveArgs),
    /// Simulate a laser log with ground truth (built-in worlds or a map_server map).
    Sim(sim_cmd::SimArgs),
    /// Reproduce the paper's three experiments with both updaters and print the table.
    Paper(sim_cmd::PaperArgs),
    /// Hokuyo sensors: a SCIP 2.0 emulator for testing clients.
    #[command(subcommand)]
    Sensor(sensor_cmd::SensorCommand),
    /// Evaluate a trajectory.
    #[command(subcommand)]
    Eval(eval_cmd::EvalCommand),
    /// Browse a finished run's map and trajectory in the browser.
    View(view_cmd::ViewArgs),
    /// Benchmarks: every log in ../shared/data with and without loop closure.
    #[command(subcommand)]
    Bench(bench_cmd::BenchCommand),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("LISLAM_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal: a log redirected to a file stays plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => sim_cmd::run_demo(&args),
        Command::Map(args) => map_cmd::run(&args),
        Command::Live(args) => live_cmd::run_live(&args),
        Command::Sim(args) => sim_cmd::run_sim(&args),
        Command::Paper(args) => sim_cmd::run_paper(&args),
        Command::Sensor(cmd) => sensor_cmd::run(&cmd),
        Command::Eval(cmd) => eval_cmd::run(&cmd),
        Command::Bench(cmd) => bench_cmd::run(&cmd),
        Command::View(args) => view_cmd::run_view(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
