//! The `nimbus` command line: one binary over the core crates (only this crate depends on clap).

mod bench;

/// Most automaton steps `simulate` and `export` take: far beyond any real run (10^9 steps of an
/// 8³ grid take hours), so a typo like 1e19 is refused instead of running for ever.
const MAX_CLI_STEPS: u64 = 1_000_000_000;

mod check;
mod export;
mod plugins;
mod render;
mod sim_args;
mod simulate;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "nimbus", version, about = "Simulate, light and render dynamic clouds (Fan et al. 2014)")]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// List every registered plug-in with its parameters.
    Plugins(plugins::Args),
    /// Write the density of chosen automaton steps as .vol / .npy volumes.
    Export(Box<export::Args>),
    /// Benchmarks: the paper's tables, time against error (`nimbus bench list`).
    Bench(bench::Args),
    /// Run the cellular automaton alone and report cloud coverage per step.
    Simulate(simulate::Args),
    /// Render a scene script (or the embedded default scene) to image files.
    Render(render::Args),
    /// Compile and validate a scene script and print its plan, without rendering.
    Check(check::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Plugins(a)) => plugins::run(a),
        Some(Command::Export(a)) => export::run(*a),
        Some(Command::Bench(a)) => bench::run(a),
        Some(Command::Simulate(a)) => simulate::run(a),
        Some(Command::Render(a)) => render::run(a),
        Some(Command::Check(a)) => check::run(a),
        // `nimbus` alone renders the embedded default scene.
        None => render::run(render::Args::default()),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{e}");
            ExitCode::FAILURE
        }
    }
}
