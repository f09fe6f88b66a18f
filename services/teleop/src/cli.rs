//! The command line. One variant per subcommand; each maps to a module of `commands`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

#[derive(Debug, Parser)]
#[command(name = "teleop", version, about = "Blind bilateral tactile telemanipulation: leader and follower sites, digital twin, tools")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the whole system in simulation on loopback (no router, no config file needed).
    Demo(DemoArgs),
    /// Run every service of a site (or of both) in one process, from a config file.
    Up(UpArgs),
    /// Run one service (what a container runs).
    Run(RunArgs),
    /// Print a live table of links and streams, from the sites' monitors.
    Latency(LatencyArgs),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SiteArg {
    Leader,
    Follower,
    All,
}

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seconds between the status lines printed while running.
    #[arg(long, default_value_t = 2.0)]
    pub status_period: f64,
    /// Also publish a synthetic follower scene (arm, hand, trial countdowns, a GP-like mesh
    /// with variance) for the VR page, while no follower service publishes one.
    #[arg(long)]
    pub synthetic_scene: bool,
    /// Address of the VR page, overriding `[leader.vr] listen` (port 0: a free port).
    #[arg(long)]
    pub vr_listen: Option<String>,
}

#[derive(Debug, Args)]
pub struct UpArgs {
    #[arg(long, value_enum)]
    pub site: SiteArg,
    /// Service configuration (TOML); the embedded loopback default when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Stop after this many seconds (default: run until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// The service to run.
    pub service: String,
    #[arg(long, value_enum)]
    pub site: SiteArg,
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long)]
    pub duration: Option<f64>,
}

/// Session options shared by tools that join a running system, as in zenoh's examples.
#[derive(Debug, Clone, Args)]
pub struct SessionArgs {
    /// zenoh json5 configuration file.
    #[arg(long = "zenoh-config")]
    pub zenoh_config: Option<PathBuf>,
    /// "peer" or "client".
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// Endpoints to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(short = 'e', long = "connect")]
    pub connect: Vec<String>,
    /// Endpoints to listen on (repeatable).
    #[arg(short = 'l', long = "listen")]
    pub listen: Vec<String>,
    /// Enable multicast scouting (off by default).
    #[arg(long)]
    pub multicast_scouting: bool,
}

#[derive(Debug, Args)]
pub struct LatencyArgs {
    #[command(flatten)]
    pub session: SessionArgs,
    /// Print one table once statistics arrived, then exit.
    #[arg(long)]
    pub once: bool,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
}

#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Round trip of a 64-byte command through the typed stack vs raw zenoh, side by side.
    Latency(BenchLatencyArgs),
    /// VR bridge: time from a mesh message on the bus to its frame leaving the bridge, and
    /// frame sizes, for 1k / 5k / 20k triangle meshes.
    Vr(BenchVrArgs),
}

#[derive(Debug, Args)]
pub struct BenchVrArgs {
    /// Mesh messages measured per size.
    #[arg(long, default_value_t = 40)]
    pub samples: usize,
    /// Mesh sizes (triangles).
    #[arg(long, value_delimiter = ',', default_value = "1000,5000,20000")]
    pub triangles: Vec<usize>,
    /// Print the figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchLatencyArgs {
    /// Measured round trips per stack.
    #[arg(long, default_value_t = 20_000)]
    pub samples: usize,
    /// Warm-up round trips per stack (not measured).
    #[arg(long, default_value_t = 1_000)]
    pub warmup: usize,
    /// Number of alternating blocks the samples are split into (typed, raw, typed, …).
    #[arg(long, default_value_t = 10)]
    pub blocks: usize,
    /// Print the figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
}
