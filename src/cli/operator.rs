//! The operator's side of the command services: send a command, wait for its reply.

use anyhow::{Context, bail};
use iceoryx2::port::client::Client;
use iceoryx2::prelude::Node;
use ipc_types::node::{self, ReqRes, Svc};
use ipc_types::services::{CONTROLLER_COMMAND, PERCEPTION_COMMAND};
use ipc_types::{
    CommandKind, CommandReply, ControllerMode, OperatorCommand, Pose, RejectReason, ServoLaw,
};
use std::time::{Duration, Instant};

/// How long a process may take to answer a command.
const REPLY_TIMEOUT: Duration = Duration::from_secs(3);

type CommandClient = Client<Svc, OperatorCommand, (), CommandReply, ()>;

/// Command clients of the controller and of perception.
pub struct Operator {
    controller: CommandClient,
    perception: CommandClient,
    seq: u64,
    _services: (
        ReqRes<OperatorCommand, CommandReply>,
        ReqRes<OperatorCommand, CommandReply>,
    ),
}

impl std::fmt::Debug for Operator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Operator")
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

/// Which process a command goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum To {
    Controller,
    Perception,
}

fn reason_name(code: u32) -> &'static str {
    match code {
        x if x == RejectReason::WrongMode as u32 => "wrong mode",
        x if x == RejectReason::UnknownCode as u32 => "unknown code",
        x if x == RejectReason::SchemaMismatch as u32 => "schema mismatch",
        x if x == RejectReason::BadArgument as u32 => "bad argument",
        x if x == RejectReason::NotReady as u32 => "not ready",
        _ => "none",
    }
}

impl Operator {
    /// Opens both command services on `node`.
    ///
    /// # Errors
    /// When a service or a client port cannot be created.
    pub fn open(n: &Node<Svc>) -> anyhow::Result<Self> {
        let c = node::open_reqres::<OperatorCommand, CommandReply>(n, &CONTROLLER_COMMAND)?;
        let p = node::open_reqres::<OperatorCommand, CommandReply>(n, &PERCEPTION_COMMAND)?;
        let controller = c
            .client_builder()
            .create()
            .map_err(|e| node::port_error(CONTROLLER_COMMAND.name, &e))?;
        let perception = p
            .client_builder()
            .create()
            .map_err(|e| node::port_error(PERCEPTION_COMMAND.name, &e))?;
        Ok(Self {
            controller,
            perception,
            seq: 0,
            _services: (c, p),
        })
    }

    /// Sends `cmd` (its `seq` is set here) and waits for the reply.
    ///
    /// # Errors
    /// When no reply comes within the timeout.
    pub fn send(&mut self, to: To, mut cmd: OperatorCommand) -> anyhow::Result<CommandReply> {
        self.seq += 1;
        cmd.seq = self.seq;
        let client = match to {
            To::Controller => &self.controller,
            To::Perception => &self.perception,
        };
        let start = Instant::now();
        // The server may not be connected yet right after start-up: resend until answered.
        while start.elapsed() < REPLY_TIMEOUT {
            let pending = client
                .send_copy(cmd)
                .map_err(|e| anyhow::anyhow!("sending a command: {e:?}"))?;
            let resend_at = Instant::now() + Duration::from_millis(200);
            while Instant::now() < resend_at {
                if let Some(reply) = pending
                    .receive()
                    .map_err(|e| anyhow::anyhow!("receiving a reply: {e:?}"))?
                {
                    return Ok(*reply);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        bail!(
            "{to:?} did not answer command {} within {REPLY_TIMEOUT:?}",
            cmd.kind
        )
    }

    /// Sends `kind` and fails unless it is accepted.
    ///
    /// # Errors
    /// When the command is refused or not answered.
    pub fn must(&mut self, to: To, cmd: OperatorCommand) -> anyhow::Result<CommandReply> {
        let reply = self
            .send(to, cmd)
            .with_context(|| format!("{to:?}: command {}", cmd.kind))?;
        if reply.accepted == 0 {
            let kind = CommandKind::from_code(cmd.kind).map_or("?".into(), |k| format!("{k:?}"));
            let mode = ControllerMode::from_code(reply.mode).map_or("?", |m| m.name());
            bail!(
                "{to:?} refused {kind}: {} (mode {mode}, fault bits {:#x})",
                reason_name(reply.reason),
                reply.fault_bits
            );
        }
        Ok(reply)
    }
}

/// A command of `kind`.
pub fn command(kind: CommandKind) -> OperatorCommand {
    OperatorCommand::new(kind, 0)
}

/// A `Servo` command with `law` and, for PBVS, the goal pose of each arm (base frames).
pub fn servo(law: ServoLaw, goal: [Pose; 2]) -> OperatorCommand {
    let mut c = OperatorCommand::new(CommandKind::Servo, 0);
    c.law = law as u8;
    c.goal = goal;
    c
}
