//! One module per subcommand. Each exposes `run(args)`; this module only dispatches.

mod alive;
mod bench_arm;
mod bench_gp;
mod bench_hand;
mod bench_kinematics;
mod bench_latency;
mod bench_leader;
mod bench_recorder;
mod bench_recorder_demo;
mod bench_vr;
mod demo;
mod experiment;
mod gp;
mod latency;
mod percentile;
mod record;
mod replay;
mod report;
mod router;
mod sim;
mod site;
mod up;

use crate::cli::{BenchCommand, Cli, Command};

pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Up(args) => up::run_up(args),
        Command::Run(args) => up::run_one(args),
        Command::Latency(args) => latency::run(args),
        Command::Router(args) => router::run(args),
        Command::Alive(args) => alive::run(args),
        Command::Sim(args) => sim::run(args),
        Command::Gp(cmd) => gp::run(cmd),
        Command::Record(args) => record::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Report(args) => report::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Bench(bench) => match bench {
            BenchCommand::Latency(args) => bench_latency::run(args),
            BenchCommand::Vr(args) => bench_vr::run(args),
            BenchCommand::Gp(args) => bench_gp::run(args),
            BenchCommand::Leader(args) => bench_leader::run(args),
            BenchCommand::Recorder(args) => bench_recorder::run(args),
            BenchCommand::Fk(args) => bench_kinematics::run_fk(args),
            BenchCommand::Ik(args) => bench_kinematics::run_ik(args),
            BenchCommand::Arm(args) => bench_arm::run(args),
            BenchCommand::Hand(args) => bench_hand::run(args),
        },
    }
}
