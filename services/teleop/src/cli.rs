//! The command line. One variant per subcommand; each maps to a module of `commands`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

#[derive(Debug, Parser)]
#[command(
    name = "teleop",
    version,
    about = "Blind bilateral tactile telemanipulation: leader and follower sites, digital twin, tools"
)]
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
    /// Run a site's zenoh router from its json5 file (zenoh 1.10.2 with the fixed TLS link):
    /// what each site's router container runs, and what a plain host runs.
    Router(RouterArgs),
    /// Exit 0 when the named services (`<site>/<service>`) are alive on the bus (health checks).
    Alive(AliveArgs),
    /// Run the digital twin of the follower site alone (or benchmark it with --bench).
    Sim(SimArgs),
    /// GP shape tools (offline reconstruction from a contacts file).
    #[command(subcommand)]
    Gp(GpCommand),
    /// Record every stream of both sites into MCAP files (one per trial), joining a running system.
    Record(RecordArgs),
    /// Republish a recording on the bus with its original timing.
    Replay(ReplayArgs),
    /// Table I, Table II (two-way ANOVA) and Fig. 4/5 from a trials CSV.
    Report(ReportArgs),
    /// Run a schedule of the paper's trials on the digital twin and write the trials file.
    Experiment(ExperimentArgs),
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
    /// The object configuration of the demo's trial (O1, O2 or O3).
    #[arg(long, default_value = "O1")]
    pub object: teleop_sim::ObjectConfig,
    /// Pace of the demo's trial as a multiple of real time (0: as fast as the physics runs).
    #[arg(long, default_value_t = 1.0)]
    pub trial_speed: f64,
    /// Run no trial: only the two sites.
    #[arg(long)]
    pub no_trial: bool,
    /// Stop the demo when its trial has been scored (default: keep running until Ctrl-C or
    /// `--duration`, so the VR page stays up).
    #[arg(long)]
    pub exit_after_trial: bool,
    /// Who plays the operator in the demo's trial (default: the blind autopilot, the paper's
    /// blind pick-and-place; `scripted` is the sighted reference).
    #[arg(long, value_enum, default_value_t = OperatorArg::Blind)]
    pub operator: OperatorArg,
}

/// The operator of the twin's trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OperatorArg {
    /// The sighted reference: plans from the twin's true start pose (what the twin's arm and
    /// hand achieve with perfect perception).
    Scripted,
    /// The blind autopilot: perceives only through the fingertips, the contact detector and
    /// the GP mesh, as the human does in the paper.
    Blind,
}

impl OperatorArg {
    /// How the output names it.
    #[must_use]
    pub fn describe(self) -> &'static str {
        match self {
            Self::Scripted => "scripted, sighted reference",
            Self::Blind => "blind autopilot",
        }
    }
}

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// `paper` (90 trials: O1/O2/O3 × 5 repetitions × 3 sessions × 2 days), `quick` (one per
    /// configuration), or a list such as `O1*5,O3`.
    #[arg(long, default_value = "quick")]
    pub schedule: String,
    /// Seed of the schedule's order and of every trial's scene.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory (default: `runs/<UTC time>`); the trials file is `trials.csv` in it.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// No progress bar (one line per trial only).
    #[arg(long)]
    pub no_progress: bool,
    /// Who plays the operator (default: the blind autopilot).
    #[arg(long, value_enum, default_value_t = OperatorArg::Blind)]
    pub operator: OperatorArg,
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
pub struct AliveArgs {
    #[command(flatten)]
    pub session: SessionArgs,
    /// Services that must be alive, e.g. leader/monitor follower/arm.
    #[arg(required = true)]
    pub services: Vec<String>,
    /// How long to collect liveliness replies.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
}

#[derive(Debug, Args)]
pub struct RouterArgs {
    /// The router's zenoh json5 file (e.g. deploy/leader/zenoh/router.json5).
    #[arg(long)]
    pub config: PathBuf,
    /// Replace the file's listen endpoints (repeatable).
    #[arg(short = 'l', long = "listen")]
    pub listen: Vec<String>,
    /// Replace the file's connect endpoints (repeatable), e.g. tls/leader.example.org:7448.
    #[arg(short = 'e', long = "connect")]
    pub connect: Vec<String>,
    /// Stop after this many seconds (default: run until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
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
    /// GP shape estimator update times per stage (N = 100/300/1000, grids 32³/48³/64³).
    Gp(BenchGpArgs),
    /// The leader's device loop on the VirtuoseAPI library (1 kHz cycle times, missed
    /// cycles) and the finger-force pipeline latency from a synthetic follower to the glove.
    Leader(BenchLeaderArgs),
    /// The recorder under a synthetic full-system load: CPU of the control services with and
    /// without it, its own CPU, and whether the recordings miss any message.
    Recorder(BenchRecorderArgs),
    /// Forward kinematics of the UR5 + Allegro assembly (every link, tip and taxel frame),
    /// the hand frame's Jacobian and the collision distances, per call.
    Fk(BenchFkArgs),
    /// Warm-started arm IK per solve on seeded 500 Hz target streams (the 5 cm circle at
    /// 0.1 m/s, teleoperation-like lines and arcs), collision terms on and off.
    Ik(BenchIkArgs),
    /// Arm path on the twin: latency from a leader pose command to the servoJ target leaving
    /// the UR5 driver (through arm control's IK and safety), p50/p99.
    Arm(BenchArmArgs),
    /// Tactile path on the twin: latency from a taxel reading at the twin's XELA emulation to
    /// the per-finger force message on the leader's bus, p50/p99, beside the driver alone.
    Hand(BenchHandArgs),
}

#[derive(Debug, Args)]
pub struct BenchHandArgs {
    /// Seconds of streaming per run (simulated time runs at real time).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// XELA frame rate of the twin's fingertips (Hz).
    #[arg(long, default_value_t = 100.0)]
    pub rate: f64,
    /// Repetitions of the whole measurement.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
}

#[derive(Debug, Args)]
pub struct BenchArmArgs {
    /// Seconds of streaming per run (simulated time runs at real time).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Leader command rate (Hz).
    #[arg(long, default_value_t = 500.0)]
    pub rate: f64,
    /// Repetitions of the whole measurement.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Loopback address of the twin's controller emulation (standard UR ports).
    #[arg(long, default_value = "127.0.0.91")]
    pub address: String,
    /// Emulate an e-series controller (500 Hz) instead of a CB3 (125 Hz).
    #[arg(long)]
    pub e_series: bool,
}

#[derive(Debug, Args)]
pub struct BenchFkArgs {
    /// Configurations (taken along a seeded continuous path).
    #[arg(long, default_value_t = 20_000)]
    pub samples: usize,
    /// Repetitions of the whole measurement.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Robot description (default: the embedded urdf/ur5_allegro.urdf).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Print the figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchIkArgs {
    /// Warm solves per scenario and mode.
    #[arg(long, default_value_t = 5_000)]
    pub solves: usize,
    /// Blocks the stream is split into, alternating collisions on/off.
    #[arg(long, default_value_t = 5)]
    pub blocks: usize,
    /// Repetitions of the whole measurement.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Seed of the teleoperation-like stream.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Robot description (default: the embedded urdf/ur5_allegro.urdf).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Print the figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchLeaderArgs {
    /// The VirtuoseAPI library (default: the fake of this repository, next to this
    /// executable or built with cargo).
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// Duration of the device-loop run (s).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Force steps measured per configuration of the pipeline benchmark.
    #[arg(long, default_value_t = 40)]
    pub steps: usize,
    /// Print the figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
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

/// Taxel layout of the twin's fingertips.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum TaxelLayoutArg {
    /// Four 3-axis taxels per fingertip, like the paper's MLX90393 sensors.
    Paper,
    /// A 4 x 4 uSkin-like patch per fingertip.
    Uskin,
}

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Object configuration: O1, O2 or O3.
    #[arg(long, default_value = "O1")]
    pub scene: String,
    /// Seed of the scene (start jitter) and of the sensors' noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Step as fast as possible through a scripted grasp and print step time and real-time factor.
    #[arg(long)]
    pub bench: bool,
    /// Benchmark blocks and physics steps per block.
    #[arg(long, default_value_t = 7)]
    pub blocks: usize,
    #[arg(long, default_value_t = 3000)]
    pub steps: usize,
    /// Print the benchmark figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
    /// The UR controller's cycle: 125 (CB3) or 500 (e-series).
    #[arg(long, default_value_t = 125.0)]
    pub cycle_hz: f64,
    #[arg(long, value_enum, default_value_t = TaxelLayoutArg::Paper)]
    pub layout: TaxelLayoutArg,
    /// Run the scripted grasp over and over (a demonstration without any client).
    #[arg(long)]
    pub demo_grasp: bool,
    /// Rate of the ground-truth stream.
    #[arg(long, default_value_t = 50.0)]
    pub ground_truth_hz: f64,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seconds between status lines.
    #[arg(long, default_value_t = 2.0)]
    pub status_period: f64,
    #[command(flatten)]
    pub session: SessionArgs,
}

#[derive(Debug, Subcommand)]
pub enum GpCommand {
    /// Reconstruct the GP mesh of a contacts file (one `x,y,z` per line, metres) into a PLY.
    Reconstruct(GpReconstructArgs),
}

#[derive(Debug, Args)]
pub struct GpReconstructArgs {
    /// Contacts CSV: one contact per line, `x,y,z` in metres.
    #[arg(long)]
    pub contacts: PathBuf,
    /// Centre of the prior sphere (m).
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub prior_center: String,
    /// Radius of the prior sphere (m).
    #[arg(long, value_name = "RHO", allow_hyphen_values = true)]
    pub prior_radius: f64,
    /// Reconstruction region (m).
    #[arg(long, value_name = "XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX", allow_hyphen_values = true)]
    pub bounds: String,
    /// Samples per axis (at least 2).
    #[arg(long, value_name = "N", allow_hyphen_values = true)]
    pub grid: i64,
    /// Kernel support R (m); default: the diagonal of the bounds.
    #[arg(long, value_name = "R", allow_hyphen_values = true)]
    pub kernel_radius: Option<f64>,
    /// Observation noise variance (normalised kernel).
    #[arg(long, value_name = "S2", default_value_t = 1e-4, allow_hyphen_values = true)]
    pub noise_var: f64,
    /// Output mesh (PLY with per-vertex variance).
    #[arg(long)]
    pub out: PathBuf,
    /// Approximate vertex variance: each 3 cm cube of vertices conditioned on its nearest
    /// contacts only (an upper bound; `teleop bench gp --approx-variance` measures its error
    /// against exact: small at a few hundred contacts, large at 1000).
    #[arg(long)]
    pub approx_variance: bool,
    /// Print one JSON line (vertex and face counts, time of each stage in ms).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct BenchGpArgs {
    /// Contact counts N.
    #[arg(long, value_delimiter = ',', default_values_t = [100, 300, 1000])]
    pub contacts: Vec<usize>,
    /// Grid sizes (samples per axis).
    #[arg(long, value_delimiter = ',', default_values_t = [32, 48, 64])]
    pub grids: Vec<usize>,
    /// Timed updates per row.
    #[arg(long, default_value_t = 15)]
    pub iterations: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also time dense grid sampling (what the narrow band is proven equal to).
    #[arg(long)]
    pub dense: bool,
    /// Also time the approximate vertex variance and print its largest relative error
    /// against the exact variance on the same mesh.
    #[arg(long)]
    pub approx_variance: bool,
    /// The numpy reference script (services/shape/reference/gp_reference.py): run it on the
    /// same contacts at the largest grid and print the ratio.
    #[arg(long)]
    pub reference: Option<PathBuf>,
    /// Runs of the reference per N (its median is used).
    #[arg(long, default_value_t = 3)]
    pub reference_repeat: usize,
    /// Python interpreter for the reference.
    #[arg(long, default_value = "python3")]
    pub python: String,
    /// Print the figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub session: SessionArgs,
    /// The site the recorder counts as (its clock stamps log_time).
    #[arg(long, value_enum, default_value = "follower")]
    pub site: SiteArg,
    /// Service configuration: its `[<site>.recorder]` section, and its bus when no -e/-l is given.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Directory for the MCAP files (default: the config's, else ./recordings).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// One file for the whole run instead of one per trial.
    #[arg(long)]
    pub no_split: bool,
    /// Close a chunk at least this often (ms, ≤ 1000): what a crash can lose.
    #[arg(long)]
    pub flush_interval_ms: Option<u64>,
    /// The robot model to attach (default: urdf/ur5_allegro.urdf if it exists).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Where the messages come from (default: the config's, else `tap`): `tap`, the bus
    /// sessions' batches of their own publications (cheap for the control services), or
    /// `subscription`, every key under `teleop/**` as published (records publishers outside
    /// the system's bus too, at one more send per message).
    #[arg(long, value_enum)]
    pub source: Option<RecordSource>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Write the final per-stream counts (and CPU time) as JSON here.
    #[arg(long)]
    pub stats_json: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The MCAP recording.
    pub file: PathBuf,
    #[command(flatten)]
    pub session: SessionArgs,
    /// Playback speed: 1 is real time, 2 twice as fast.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Seconds to wait after declaring the publishers, before the first message.
    #[arg(long, default_value_t = 0.5)]
    pub lead_in_s: f64,
    /// Replay only keys starting with this (repeatable), e.g. teleop/follower/gp.
    #[arg(long)]
    pub include: Vec<String>,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// One row per trial (schema: services/analysis/TRIALS_CSV.md).
    #[arg(long)]
    pub trials: PathBuf,
    /// Directory for the tables and figures (created if needed).
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct BenchRecorderArgs {
    /// Seconds per measured block.
    #[arg(long, default_value_t = 8.0)]
    pub seconds: f64,
    /// Pairs of blocks (without, with the recorder).
    #[arg(long, default_value_t = 3)]
    pub blocks: usize,
    /// Keep the recordings in this directory.
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Print the figures as one JSON line as well.
    #[arg(long)]
    pub json: bool,
    /// Transmit-queue batches of the load's sessions for the control and state priorities
    /// (default: the bus default; 2 is zenoh's own), to compare what the queue depth drops.
    #[arg(long)]
    pub tx_queue_batches: Option<u8>,
    /// How the sites' sessions meet: `peer` (one process talks straight to the other and to
    /// the recorder, as `teleop demo` does) or `routed` (a `teleop router` per site and every
    /// session a client of its site's router, as the compose deployment runs them).
    #[arg(long, value_enum, default_value = "peer")]
    pub topology: BenchTopology,
    /// What the recorder records: `synthetic` (publishers at the system's rates and stand-ins
    /// for the subscribers, in this process) or `demo` (`teleop demo` itself, a child process,
    /// its trial run by the autopilot: the CPU of its control services, thread by thread,
    /// apart from the digital twin's and the operator's; peer topology only).
    #[arg(long, value_enum, default_value = "synthetic")]
    pub load: BenchLoad,
    /// Where the recorder takes the messages from (`teleop record --source`).
    #[arg(long, value_enum, default_value = "tap")]
    pub source: RecordSource,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RecordSource {
    Tap,
    Subscription,
}

impl RecordSource {
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            RecordSource::Tap => "tap",
            RecordSource::Subscription => "subscription",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchTopology {
    Peer,
    Routed,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BenchLoad {
    Synthetic,
    Demo,
}
