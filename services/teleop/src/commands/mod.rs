//! One module per subcommand. Each exposes `run(args)`; this module only dispatches.

mod bench_gp;
mod bench_latency;
mod bench_vr;
mod demo;
mod gp;
mod latency;
mod site;
mod up;

use crate::cli::{BenchCommand, Cli, Command};

pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Up(args) => up::run_up(args),
        Command::Run(args) => up::run_one(args),
        Command::Latency(args) => latency::run(args),
        Command::Gp(cmd) => gp::run(cmd),
        Command::Bench(bench) => match bench {
            BenchCommand::Latency(args) => bench_latency::run(args),
            BenchCommand::Gp(args) => bench_gp::run(args),
            BenchCommand::Vr(args) => bench_vr::run(args),
        },
    }
}
