//! The `nimbus` command line: one binary over the core crates (only this crate depends on clap).

mod export;
mod plugins;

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
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(Command::Plugins(a)) => plugins::run(a),
        Some(Command::Export(a)) => export::run(*a),
        None => Err(nimbus_core::Error::new("no command given").with_help("run `nimbus --help`")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{e}");
            ExitCode::FAILURE
        }
    }
}
