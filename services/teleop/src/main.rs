//! # teleop: the one binary of the blind-teleoperation system
//!
//! Parses the command line, sets up logging, and wires services; the logic lives in the
//! library crates. Every subcommand is a module of [`commands`].

mod cli;
mod commands;
mod config;
mod runtime;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = cli::Cli::parse();
    runtime::init_tracing();
    match commands::dispatch(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
