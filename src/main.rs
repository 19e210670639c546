//! `vservo`: the launcher of the vservo visual-servoing stack.
//!
//! Argument parsing and wiring only: each subcommand lives in its own module under `src/cli/`,
//! and what a subcommand computes lives in the library crates (`vservo-eval` for the servo
//! benchmark and the demo's report).

mod cli;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "vservo",
    version,
    about = "Visual servoing of a dual-arm fabric cell"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The main job: run the real processes together (see `vservo demo --help`).
    Demo(cli::demo::Args),
    /// Training data per the paper's Algorithm 1, from the simulated cell.
    Collect(cli::collect::Args),
    /// Latency benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The operator's commands to running processes: status, arm, servo, stop, ...
    Ctl(cli::ctl::Args),
    /// An arm's URDF chain: forward kinematics, Jacobian, and a configuration's arms checked.
    #[command(subcommand)]
    Robot(cli::robot::Command),
    /// EtherCAT: a vendor's ESI file read into a drive's configuration section, a line scanned.
    #[command(subcommand)]
    Ethercat(cli::ethercat::Command),
    /// Internal: the peer process of `bench ipc`.
    #[command(hide = true)]
    IpcPeer(cli::bench_ipc::PeerArgs),
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Cross-process ping-pong latency: iceoryx2 against a Unix domain socket.
    Ipc(cli::bench_ipc::Args),
    /// Per-frame CNN latency: tract against onnxruntime on the same model files.
    Infer(cli::bench_infer::Args),
    /// Seeded closed-loop episodes in lockstep: the shipped model, the oracle and no-F/T.
    Servo(cli::bench_servo::Args),
    /// The hard loop's wake-up latency against a timing probe's, sim-world beside both.
    Loop(cli::bench_loop::Args),
    /// A frame's way from the camera to the drive, stage by stage, on the real processes.
    Latency(cli::bench_latency::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Demo(args) => cli::demo::run(args),
        Command::Collect(args) => cli::collect::run(args),
        Command::Bench(BenchCommand::Ipc(args)) => cli::bench_ipc::run(args),
        Command::Bench(BenchCommand::Infer(args)) => cli::bench_infer::run(args),
        Command::Bench(BenchCommand::Servo(args)) => cli::bench_servo::run(args),
        Command::Bench(BenchCommand::Loop(args)) => cli::bench_loop::run(args),
        Command::Bench(BenchCommand::Latency(args)) => cli::bench_latency::run(args),
        Command::Robot(cmd) => cli::robot::run(cmd),
        Command::Ethercat(cmd) => cli::ethercat::run(cmd),
        Command::Ctl(args) => cli::ctl::run(args),
        Command::IpcPeer(args) => cli::bench_ipc::peer(args),
    }
}
