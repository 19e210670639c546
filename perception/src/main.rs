//! `perception`: the CNN inference process.

use anyhow::Context;
use clap::{Parser, Subcommand};
use ipc_types::{CommandKind, CommandReply, Encoding, PoseCorrection, RejectReason, RobotState};
use perception::ipc::PerceptionIpc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(
    name = "perception",
    version,
    about = "vservo perception: Multimodal DEFINET inference"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Serve: frames and robot state in, pose corrections out.
    Run(RunArgs),
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// iceoryx2 prefix of the process group.
    #[arg(long)]
    prefix: Option<String>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Robot state older than this means the controller is gone.
const CONTROLLER_STALE: Duration = Duration::from_millis(100);

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run(args) => run(args),
    }
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let handler: extern "C" fn(libc::c_int) = on_signal;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
    }
    let ipc = PerceptionIpc::open(args.prefix.as_deref()).context("perception: opening IPC")?;
    eprintln!(
        "perception: services open, schema version {}",
        ipc_types::SCHEMA_VERSION
    );
    let start = Instant::now();
    let end = args.duration.map(|d| start + Duration::from_secs_f64(d));
    let mut latest_state: Option<RobotState> = None;
    let mut last_state_at: Option<Instant> = None;
    let mut controller_alive = false;
    let mut seq = 0u64;
    let mut rejected_frames = 0u64;

    while !STOP.load(Ordering::Relaxed) && end.is_none_or(|e| Instant::now() < e) {
        if ipc.drain_states(|s| latest_state = Some(*s))? > 0 {
            last_state_at = Some(Instant::now());
            if !controller_alive {
                eprintln!("perception: robot state arriving");
                controller_alive = true;
            }
        }
        if controller_alive && last_state_at.is_some_and(|t| t.elapsed() > CONTROLLER_STALE) {
            eprintln!("perception: no robot state for {CONTROLLER_STALE:?}: controller stale");
            controller_alive = false;
        }
        ipc.serve_commands(|cmd| match CommandKind::from_code(cmd.kind) {
            Some(CommandKind::Ping) => CommandReply::new(cmd.seq, true, 0, RejectReason::None),
            Some(_) => CommandReply::new(cmd.seq, false, 0, RejectReason::NotReady),
            None => CommandReply::new(cmd.seq, false, 0, RejectReason::UnknownCode),
        })?;
        let processed = ipc.with_newest_frame(|header, pixels| {
            let well_formed = Encoding::from_code(header.encoding) == Some(Encoding::Mono8)
                && header.payload_len() == pixels.len();
            if !well_formed {
                return None;
            }
            let state = latest_state.filter(|_| controller_alive)?;
            let mut c = PoseCorrection::new(seq);
            c.image_seq = header.seq;
            c.image_stamp_ns = header.stamp_ns;
            c.publish_stamp_ns = state.stamp_ns;
            // No model loaded yet: a correction that shows perception alive, never valid.
            c.valid = 0;
            Some(c)
        })?;
        match processed {
            Some(Some(c)) => {
                ipc.publish_correction(&c)?;
                seq += 1;
            }
            Some(None) => rejected_frames += 1,
            None => {}
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    eprintln!("perception: stopped after {seq} corrections, {rejected_frames} frames not used");
    Ok(())
}
