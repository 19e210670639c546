//! The controller process around a cell: real-time setup, the loop on the monotonic clock,
//! the exit summary. The binary and the lockstep example call [`run`] with their cell.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use ipc_types::{CommandKind, ControllerStatus, OperatorCommand, ServoLaw};

use crate::config::Config;
use crate::controller::{Controller, CycleInputs, CycleOutputs};
use crate::ipc_thread::{IpcThreadError, ThreadedIpc};
use crate::runner::{
    CellIo, CycleHook, MessageIo, MonotonicClock, NoMessages, RunLimits, RunSummary, Runner,
    apply_rt, prefault_stack,
};

/// How to run.
#[derive(Debug, Clone, Default)]
pub struct Options {
    /// Stop after this long; `None`: until `stop` or a Shutdown command.
    pub duration: Option<Duration>,
    /// Write the exit summary as JSON here.
    pub json: Option<PathBuf>,
    /// Open the iceoryx2 endpoint (on its helper thread) in this prefix; `None`: no IPC.
    pub ipc_prefix: Option<Option<String>>,
    /// Arm the drives and start this law right away (demos, timing runs).
    pub autostart: Option<ServoLaw>,
}

/// Why a run could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error(transparent)]
    Ipc(#[from] IpcThreadError),
    #[error("writing the summary to {path}: {source}")]
    Json {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// The message side of a run: the IPC helper, or nothing.
#[derive(Debug)]
pub enum Messages {
    Ipc(ThreadedIpc),
    None(NoMessages),
}

impl MessageIo for Messages {
    fn receive(&mut self, inputs: &mut CycleInputs) {
        match self {
            Messages::Ipc(m) => m.receive(inputs),
            Messages::None(m) => m.receive(inputs),
        }
    }
    fn publish(&mut self, out: &CycleOutputs, status: Option<&ControllerStatus>) {
        match self {
            Messages::Ipc(m) => m.publish(out, status),
            Messages::None(m) => m.publish(out, status),
        }
    }
}

/// Sends Arm at the first cycle and Servo{law} once the drives report enabled.
#[derive(Debug, Clone, Copy)]
pub struct AutoStart {
    law: Option<ServoLaw>,
    armed: bool,
    servo_sent: bool,
}

impl<K> CycleHook<K> for AutoStart {
    fn before_step(&mut self, _cycle: u64, _now_ns: u64, _cell: &K, inputs: &mut CycleInputs) {
        let Some(law) = self.law else { return };
        // An operator's command this cycle goes first; ours waits for the next.
        if inputs.command.is_some() {
            return;
        }
        if !self.armed {
            inputs.command = Some(OperatorCommand::new(CommandKind::Arm, 1));
            self.armed = true;
        } else if !self.servo_sent
            && inputs
                .arms
                .iter()
                .all(|a| a.joints.state == ipc_types::DriveState::Enabled)
        {
            let mut c = OperatorCommand::new(CommandKind::Servo, 2);
            c.law = law as u8;
            inputs.command = Some(c);
            self.servo_sent = true;
        }
    }
}

/// Runs the controller on `cell` under `config` until the duration, `stop` or a shutdown.
/// Prints the real-time setup (one line per setting not applied) and the summary to stderr.
///
/// # Errors
/// [`AppError`] when IPC cannot be opened or the JSON not written.
pub fn run<K: CellIo>(
    config: &Config,
    cell: K,
    opts: &Options,
    stop: &AtomicBool,
) -> Result<RunSummary, AppError> {
    let p = config.params();
    let messages = match &opts.ipc_prefix {
        Some(prefix) => Messages::Ipc(ThreadedIpc::start(
            prefix.clone(),
            Duration::from_nanos(p.period_ns / 2),
        )?),
        None => Messages::None(NoMessages),
    };
    // Every port exists now: lock memory, then go real-time.
    let rt = apply_rt(&config.rt);
    for line in &rt.applied {
        eprintln!("rt-controller: {line}");
    }
    for line in &rt.not_applied {
        eprintln!("rt-controller: {line}");
    }
    prefault_stack();
    let hook = AutoStart {
        law: opts.autostart,
        armed: false,
        servo_sent: false,
    };
    let mut runner = Runner::new(Controller::new(p), MonotonicClock, cell, messages, hook);
    let limits = RunLimits {
        max_cycles: u64::MAX,
        max_duration_ns: opts
            .duration
            .map_or(u64::MAX, |d| d.as_nanos().min(u64::MAX as u128) as u64),
        status_every: (p.rate_hz / 10).max(1) as u64,
    };
    eprintln!(
        "rt-controller: running at {} Hz{}",
        p.rate_hz,
        opts.duration
            .map(|d| format!(" for {:.1} s", d.as_secs_f64()))
            .unwrap_or_default()
    );
    runner.run(&limits, stop);
    let summary = runner.summary();
    eprint!("{}", summary.to_text());
    if let Some(path) = &opts.json {
        let text = summary.to_json().map_err(|e| AppError::Json {
            path: path.display().to_string(),
            source: std::io::Error::other(e),
        })?;
        std::fs::write(path, text).map_err(|source| AppError::Json {
            path: path.display().to_string(),
            source,
        })?;
    }
    Ok(summary)
}
