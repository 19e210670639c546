//! The iceoryx2 endpoint on a helper thread, with lock-free hand-offs to the hard loop.
//!
//! Why: iceoryx2 0.10 heap-allocates one `Arc` per loaned sample (its
//! `ChunkMutSharedState::new`), and `send`/`receive` may map new shared memory when a peer
//! (re)connects (docs/design.md section 3). Neither belongs in the hard loop. Here the loop only
//! writes and reads [`Mailbox`]es (triple buffers: wait-free, no allocation, no lock, no
//! syscall), and a helper thread owns [`ControllerIpc`] and moves the messages:
//! - state and status: loop -> mailbox -> helper -> publish (latest value; the helper polls at
//!   twice the control rate, so state reaches subscribers within half a period);
//! - corrections and IBVS features: subscriber -> helper -> mailbox -> loop (latest value, as
//!   the services are);
//! - operator commands: the helper takes one request, hands it to the loop and waits (off the
//!   hard loop) for the controller's reply, then responds; a loop that does not answer in
//!   [`COMMAND_TIMEOUT`] gets the request answered `NotReady`.

use std::cell::UnsafeCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ipc_types::{
    CommandReply, ControllerStatus, ImageFeatures, OperatorCommand, PoseCorrection, RejectReason,
    RobotState,
};

use crate::controller::{CycleInputs, CycleOutputs, FeatureObservation};
use crate::ipc::ControllerIpc;
use crate::runner::MessageIo;

/// How long the helper waits for the loop to answer a command.
pub const COMMAND_TIMEOUT: Duration = Duration::from_millis(200);

const NEW: u8 = 0b100;

/// A single-producer single-consumer latest-value slot (triple buffer). Writes never wait;
/// a read returns the newest value written since the last read, if any.
#[derive(Debug)]
pub struct Mailbox<T: Copy> {
    bufs: [UnsafeCell<T>; 3],
    /// Index of the middle buffer (bits 0-1) and whether it holds an unread value (bit 2).
    state: AtomicU8,
}

// SAFETY: the writer only touches its own buffer index, the reader only its own; the indices
// are exchanged through `state` with acquire/release ordering, so no buffer is ever accessed
// by both sides at once. `T: Send` moves values between threads.
unsafe impl<T: Copy + Send> Sync for Mailbox<T> {}

/// The writing end of a [`Mailbox`].
#[derive(Debug)]
pub struct MailboxWriter<T: Copy> {
    mailbox: Arc<Mailbox<T>>,
    index: u8,
}

/// The reading end of a [`Mailbox`].
#[derive(Debug)]
pub struct MailboxReader<T: Copy> {
    mailbox: Arc<Mailbox<T>>,
    index: u8,
}

/// A mailbox, split into its two ends (allocates once, here).
pub fn mailbox<T: Copy + Send>(init: T) -> (MailboxWriter<T>, MailboxReader<T>) {
    let m = Arc::new(Mailbox {
        bufs: [
            UnsafeCell::new(init),
            UnsafeCell::new(init),
            UnsafeCell::new(init),
        ],
        state: AtomicU8::new(1),
    });
    (
        MailboxWriter {
            mailbox: Arc::clone(&m),
            index: 0,
        },
        MailboxReader {
            mailbox: m,
            index: 2,
        },
    )
}

impl<T: Copy + Send> MailboxWriter<T> {
    /// Publishes `value`, replacing an unread older one.
    pub fn write(&mut self, value: T) {
        // SAFETY: `index` is owned by the writer (see the Sync impl).
        unsafe { *self.mailbox.bufs[self.index as usize].get() = value };
        let prev = self.mailbox.state.swap(self.index | NEW, Ordering::AcqRel);
        self.index = prev & 0b11;
    }
}

impl<T: Copy + Send> MailboxReader<T> {
    /// The newest unread value.
    pub fn read(&mut self) -> Option<T> {
        if self.mailbox.state.load(Ordering::Acquire) & NEW == 0 {
            return None;
        }
        let prev = self.mailbox.state.swap(self.index, Ordering::AcqRel);
        self.index = prev & 0b11;
        // SAFETY: `index` is now owned by the reader (see the Sync impl).
        Some(unsafe { *self.mailbox.bufs[self.index as usize].get() })
    }
}

/// The loop's side: a [`MessageIo`] over mailboxes to the helper thread.
#[derive(Debug)]
pub struct ThreadedIpc {
    state: MailboxWriter<RobotState>,
    status: MailboxWriter<ControllerStatus>,
    corrections: MailboxReader<PoseCorrection>,
    features: MailboxReader<ImageFeatures>,
    commands: MailboxReader<(u64, OperatorCommand)>,
    replies: MailboxWriter<(u64, CommandReply)>,
    /// The helper's token and the sequence number of the command this cycle carries.
    pending_reply: Option<(u64, u64)>,
    stop: Arc<AtomicBool>,
    helper: Option<JoinHandle<u64>>,
}

/// Why the helper could not start.
#[derive(Debug, thiserror::Error)]
pub enum IpcThreadError {
    #[error("opening the controller's IPC endpoint: {0}")]
    Open(String),
    #[error("spawning the IPC helper thread: {0}")]
    Spawn(#[from] std::io::Error),
    #[error("the IPC helper thread ended during start-up")]
    Died,
}

impl ThreadedIpc {
    /// Starts the helper thread, which opens [`ControllerIpc`] in `prefix` and polls every
    /// `poll` (half the control period is a good choice). Returns once the endpoint is open.
    ///
    /// # Errors
    /// [`IpcThreadError`] when the endpoint cannot be opened or the thread not started.
    pub fn start(prefix: Option<String>, poll: Duration) -> Result<Self, IpcThreadError> {
        let (state_w, mut state_r) = mailbox(RobotState::new(0, 0));
        let (status_w, mut status_r) = mailbox(ControllerStatus::new(0, 0));
        let (mut corr_w, corr_r) = mailbox(PoseCorrection::new(0));
        let (mut feat_w, feat_r) = mailbox(ImageFeatures::new(0));
        let (mut cmd_w, cmd_r) =
            mailbox((0u64, OperatorCommand::new(ipc_types::CommandKind::Ping, 0)));
        let (reply_w, mut reply_r) =
            mailbox((0u64, CommandReply::new(0, false, 0, RejectReason::None)));
        let stop = Arc::new(AtomicBool::new(false));
        let stop_h = Arc::clone(&stop);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let helper = std::thread::Builder::new()
            .name("rtc-ipc".to_owned())
            .spawn(move || {
                let ipc = match ControllerIpc::open(prefix.as_deref()) {
                    Ok(ipc) => {
                        let _ = ready_tx.send(Ok(()));
                        ipc
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.to_string()));
                        return 0;
                    }
                };
                let mut errors = 0u64;
                let mut token = 0u64;
                while !stop_h.load(Ordering::Relaxed) {
                    if let Some(s) = state_r.read()
                        && ipc.publish_state(&s).is_err()
                    {
                        errors += 1;
                    }
                    if let Some(s) = status_r.read()
                        && ipc.publish_status(&s).is_err()
                    {
                        errors += 1;
                    }
                    match ipc.newest_correction() {
                        Ok(Some(c)) => corr_w.write(c),
                        Ok(None) => {}
                        Err(_) => errors += 1,
                    }
                    match ipc.newest_features() {
                        Ok(Some(f)) => feat_w.write(f),
                        Ok(None) => {}
                        Err(_) => errors += 1,
                    }
                    let served = ipc.serve_commands(|cmd| {
                        token += 1;
                        cmd_w.write((token, *cmd));
                        let t0 = Instant::now();
                        loop {
                            // The reply first: a Shutdown's reply is written in the cycle that
                            // takes it, and the loop may stop right after.
                            if let Some((t, r)) = reply_r.read()
                                && t == token
                            {
                                return r;
                            }
                            if t0.elapsed() >= COMMAND_TIMEOUT || stop_h.load(Ordering::Relaxed) {
                                break;
                            }
                            std::thread::sleep(poll);
                        }
                        CommandReply::new(cmd.seq, false, 0, RejectReason::NotReady)
                    });
                    if served.is_err() {
                        errors += 1;
                    }
                    std::thread::sleep(poll);
                }
                errors
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = helper.join();
                return Err(IpcThreadError::Open(e));
            }
            Err(_) => return Err(IpcThreadError::Died),
        }
        Ok(Self {
            state: state_w,
            status: status_w,
            corrections: corr_r,
            features: feat_r,
            commands: cmd_r,
            replies: reply_w,
            pending_reply: None,
            stop,
            helper: Some(helper),
        })
    }

    /// Stops the helper and returns how many IPC operations failed on it.
    pub fn shutdown(mut self) -> u64 {
        self.stop_helper()
    }

    fn stop_helper(&mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.helper
            .take()
            .map(|h| h.join().unwrap_or(u64::MAX))
            .unwrap_or(0)
    }
}

impl Drop for ThreadedIpc {
    fn drop(&mut self) {
        self.stop_helper();
    }
}

impl MessageIo for ThreadedIpc {
    fn receive(&mut self, inputs: &mut CycleInputs) {
        if let Some(c) = self.corrections.read() {
            inputs.correction = Some(c);
        }
        if let Some(f) = self.features.read() {
            inputs.features = Some(FeatureObservation::from_message(&f));
        }
        if let Some((token, cmd)) = self.commands.read() {
            inputs.command = Some(cmd);
            self.pending_reply = Some((token, cmd.seq));
        }
    }

    fn publish(&mut self, out: &CycleOutputs, status: Option<&ControllerStatus>) {
        if let (Some((token, seq)), Some(reply)) = (self.pending_reply.take(), out.reply)
            && reply.seq == seq
        {
            self.replies.write((token, reply));
        }
        self.state.write(out.state);
        if let Some(s) = status {
            self.status.write(*s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mailbox_delivers_the_newest_value_once() {
        let (mut w, mut r) = mailbox(0u64);
        assert_eq!(r.read(), None);
        w.write(1);
        w.write(2);
        assert_eq!(r.read(), Some(2));
        assert_eq!(r.read(), None);
        w.write(3);
        assert_eq!(r.read(), Some(3));
    }

    #[test]
    fn mailbox_across_threads_never_tears() {
        let (mut w, mut r) = mailbox([0u64; 16]);
        let h = std::thread::spawn(move || {
            for i in 1..=200_000u64 {
                w.write([i; 16]);
            }
        });
        let mut last = 0;
        loop {
            if let Some(v) = r.read() {
                assert!(v.iter().all(|x| *x == v[0]), "torn read {v:?}");
                assert!(v[0] > last, "values go forward");
                last = v[0];
                if last == 200_000 {
                    break;
                }
            }
            if h.is_finished() && last < 200_000 {
                if let Some(v) = r.read() {
                    last = v[0];
                }
                assert_eq!(last, 200_000);
                break;
            }
        }
        h.join().expect("writer");
    }
}
