//! `rt-controller`: the hard-loop controller process.

use anyhow::Context;
use clap::Parser;
use ipc_types::{
    CommandKind, CommandReply, ControllerMode, ControllerStatus, RejectReason, RobotState,
};
use rt_controller::ipc::ControllerIpc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(name = "rt-controller", version, about = "vservo hard-loop controller")]
struct Args {
    /// Controller configuration (TOML).
    #[arg(long)]
    config: Option<std::path::PathBuf>,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM or a Shutdown command).
    #[arg(long)]
    duration: Option<f64>,
    /// iceoryx2 prefix of the process group (tests give each test its own).
    #[arg(long)]
    prefix: Option<String>,
    /// Loop rate in Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() {
    let handler: extern "C" fn(libc::c_int) = on_signal;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
    }
}

/// A correction older than this means perception is gone or stuck.
const PERCEPTION_STALE: Duration = Duration::from_millis(100);

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    install_signal_handlers();
    let ipc = ControllerIpc::open(args.prefix.as_deref()).context("rt-controller: opening IPC")?;
    eprintln!(
        "rt-controller: services open, schema version {}",
        ipc_types::SCHEMA_VERSION
    );

    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let start = Instant::now();
    let end = args.duration.map(|d| start + Duration::from_secs_f64(d));
    let mut deadline = start;
    let mut seq = 0u64;
    let mut status = ControllerStatus::new(0, 0);
    let mut last_correction: Option<Instant> = None;
    let mut perception_alive = false;
    let mut shutdown = false;

    while !STOP.load(Ordering::Relaxed) && !shutdown && end.is_none_or(|e| Instant::now() < e) {
        deadline += period;
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        } else {
            status.overruns += 1;
            // Skip ahead rather than burst.
            while deadline + period < now {
                deadline += period;
            }
        }
        let stamp_ns = start.elapsed().as_nanos() as u64;
        seq += 1;

        if let Some(c) = ipc.newest_correction()? {
            status.correction_seq = c.seq;
            status.corrections_received += 1;
            last_correction = Some(Instant::now());
            if !perception_alive {
                eprintln!("rt-controller: corrections arriving (seq {})", c.seq);
                perception_alive = true;
            }
        }
        let age = last_correction.map(|t| t.elapsed());
        status.correction_age_ns = age.map_or(u64::MAX, |a| a.as_nanos() as u64);
        if perception_alive && age.is_some_and(|a| a > PERCEPTION_STALE) {
            eprintln!("rt-controller: no correction for {PERCEPTION_STALE:?}: perception stale");
            perception_alive = false;
        }

        ipc.serve_commands(|cmd| {
            let mode = ControllerMode::Idle as u8;
            if cmd.schema_version != ipc_types::SCHEMA_VERSION {
                return CommandReply::new(cmd.seq, false, mode, RejectReason::SchemaMismatch);
            }
            match CommandKind::from_code(cmd.kind) {
                Some(CommandKind::Ping) => {
                    CommandReply::new(cmd.seq, true, mode, RejectReason::None)
                }
                Some(CommandKind::Shutdown) => {
                    shutdown = true;
                    CommandReply::new(cmd.seq, true, mode, RejectReason::None)
                }
                Some(_) => CommandReply::new(cmd.seq, false, mode, RejectReason::NotReady),
                None => CommandReply::new(cmd.seq, false, mode, RejectReason::UnknownCode),
            }
        })?;

        let state = RobotState::new(seq, stamp_ns);
        ipc.publish_state(&state)?;
        if seq % 20 == 0 {
            status.seq = seq / 20;
            status.stamp_ns = stamp_ns;
            status.cycles = seq;
            ipc.publish_status(&status)?;
        }
    }
    eprintln!(
        "rt-controller: stopped after {seq} cycles, {} overruns, {} corrections received",
        status.overruns, status.corrections_received
    );
    Ok(())
}
