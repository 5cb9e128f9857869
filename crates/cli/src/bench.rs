//! `nimbus bench AREA`: the benchmarks of nimbus-bench, with the options every one shares.

use nimbus_bench::{Area, BenchOptions};
use nimbus_core::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// What to benchmark: automaton, density, phase, light, render, path, scenes (Table 2),
    /// pareto (time against error), or `list`.
    area: String,
    /// Short run: fewer configurations and repetitions.
    #[arg(long)]
    quick: bool,
    /// Long run: every configuration and knob, more repetitions.
    #[arg(long)]
    full: bool,
    /// Threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Folder for the CSV, JSON and PNG results.
    #[arg(long, default_value = "bench-out")]
    out: PathBuf,
    /// Seed of the benchmark scenes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Grid sizes for `scenes`, e.g. `64,128x128x64` (default: Table 2's five).
    #[arg(long)]
    grids: Option<String>,
    /// Light model for `scenes` (default: mfs, the paper's method, like for like with its
    /// Table 2; scenes themselves default to escape).
    #[arg(long)]
    light: Option<String>,
    /// A parameter of that light model, KEY=VALUE (repeatable), e.g. sky=none.
    #[arg(long = "light-param")]
    light_param: Vec<String>,
    /// Benchmark a debug build anyway (its figures are meaningless).
    #[arg(long)]
    allow_debug: bool,
}

pub fn run(args: Args) -> Result<()> {
    if args.area == "list" {
        for a in Area::ALL {
            println!("  {:<10} {}", a.name(), a.doc());
        }
        return Ok(());
    }
    let area = Area::parse(&args.area)?;
    let command =
        std::iter::once("nimbus".to_string()).chain(std::env::args().skip(1)).collect::<Vec<_>>().join(" ");
    let mut light_params = nimbus_core::Params::new();
    for kv in &args.light_param {
        light_params.parse_kv(kv)?;
    }
    let opts = BenchOptions {
        quick: args.quick,
        full: args.full,
        threads: args.threads,
        out: args.out,
        allow_debug: args.allow_debug,
        seed: args.seed,
        grids: args.grids.as_deref().map(nimbus_bench::scenes::parse_grids).transpose()?,
        light: args.light,
        light_params,
        command,
    };
    nimbus_bench::run(area, &opts)
}
