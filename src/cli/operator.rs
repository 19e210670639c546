//! The operator's side of the command services: send a command, wait for its reply.

use anyhow::{Context, bail};
use iceoryx2::port::client::Client;
use iceoryx2::prelude::Node;
use ipc_types::node::{self, ReqRes, Svc};
use ipc_types::services::{CONTROLLER_COMMAND, PERCEPTION_COMMAND};
use ipc_types::{
    CNN_ARMS, CommandKind, CommandReply, ControllerMode, OperatorCommand, Pose, RejectReason,
    ServoLaw, fault,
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
        x if x == RejectReason::Unsupported as u32 => "not supported on this cell",
        _ => "none",
    }
}

/// The names of the [`fault`] bits set in `bits`.
pub fn fault_names(bits: u32) -> Vec<&'static str> {
    [
        (fault::DRIVE_FAULT, "drive_fault"),
        (fault::FORCE_LIMIT, "force_limit"),
        (fault::OVERRUNS, "overruns"),
        (fault::HAL_ERROR, "hal_error"),
        (fault::FT_SENSOR, "ft_sensor"),
        (fault::NON_FINITE_STATE, "non_finite_state"),
        (fault::JOINT_LIMIT, "joint_limit"),
    ]
    .iter()
    .filter(|(b, _)| bits & b != 0)
    .map(|(_, n)| *n)
    .collect()
}

/// What a refusal of `kind` by `to` means for the person who sent it, and what to do.
pub fn refusal(to: To, kind: CommandKind, reply: &CommandReply) -> String {
    use CommandKind as K;
    use ControllerMode as M;
    let mode = ControllerMode::from_code(reply.mode);
    let mode_name = mode.map_or("?", |m| m.name());
    let why = match (to, reply.reason, kind, mode) {
        (_, r, _, _) if r == RejectReason::SchemaMismatch as u32 => {
            "the process was built from another vservo version: rebuild both from the same source"
                .to_owned()
        }
        (_, r, _, _) if r == RejectReason::UnknownCode as u32 => {
            "the process does not know this command or law (another vservo version?)".to_owned()
        }
        (_, r, _, _) if r == RejectReason::Unsupported as u32 => format!(
            "the CNN law's model (DEFINET) estimates {CNN_ARMS} arms from one image and this cell has another arm count: servo it with pbvs or ibvs"
        ),
        (To::Perception, r, K::CaptureTarget, _) if r == RejectReason::NotReady as u32 => {
            "perception is not ready: no model loaded (perception run --model DIR), no camera frame yet, or no robot state for the frame's wrench".to_owned()
        }
        (To::Perception, _, _, _) => {
            "perception answers only ping and capture-target; the others go to the controller"
                .to_owned()
        }
        (_, r, K::Arm, Some(M::Idle)) if r == RejectReason::NotReady as u32 => {
            "a drive reports Fault: reset it first (vservo ctl reset)".to_owned()
        }
        (_, r, K::Servo, _) if r == RejectReason::NotReady as u32 => {
            "not ready: the drives are not enabled yet, the arm pose is not known, or (CNN) a force/torque sensor has not delivered a sample; try again in a moment".to_owned()
        }
        (_, r, K::Servo, _) if r == RejectReason::BadArgument as u32 => {
            "a goal pose is not finite or lies outside the configured task space".to_owned()
        }
        (_, _, _, Some(M::Fault)) => format!(
            "the controller is in fault ({}): reset it first (vservo ctl reset)",
            fault_names(reply.fault_bits).join(", ")
        ),
        (_, _, K::Servo, Some(M::Idle)) => "the drives are disabled: arm first (vservo ctl arm)".to_owned(),
        (_, _, K::Servo, Some(M::Servoing)) => {
            "another law is servoing: stop it first (vservo ctl stop)".to_owned()
        }
        (_, _, K::Disarm, Some(M::Servoing)) => {
            "disarming moving arms would drop them: stop first (vservo ctl stop)".to_owned()
        }
        (_, _, K::Reset, _) => format!("nothing to reset in mode {mode_name}: no fault is latched"),
        (_, _, K::CaptureTarget, _) => {
            "capture-target goes to perception, not the controller".to_owned()
        }
        _ => format!("{} in mode {mode_name}", reason_name(reply.reason)),
    };
    match to {
        // Perception has no mode: its replies carry 0.
        To::Perception => format!("{to:?} refused {kind:?}: {why}"),
        To::Controller => format!("{to:?} refused {kind:?} (mode {mode_name}): {why}"),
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
    pub fn send(&mut self, to: To, cmd: OperatorCommand) -> anyhow::Result<CommandReply> {
        self.send_within(to, cmd, REPLY_TIMEOUT)
    }

    /// [`Self::send`] with its own reply timeout.
    ///
    /// # Errors
    /// When no reply comes within `timeout`.
    pub fn send_within(
        &mut self,
        to: To,
        mut cmd: OperatorCommand,
        timeout: Duration,
    ) -> anyhow::Result<CommandReply> {
        self.seq += 1;
        cmd.seq = self.seq;
        let client = match to {
            To::Controller => &self.controller,
            To::Perception => &self.perception,
        };
        let start = Instant::now();
        // The server may not be connected yet right after start-up: resend until answered. A
        // busy process may also answer the first send late, and refuse the resend of a command
        // it already took (a second Shutdown): every send stays pending, and the oldest reply
        // wins, as the process answers in order.
        let mut pending = Vec::new();
        while start.elapsed() < timeout {
            pending.push(
                client
                    .send_copy(cmd)
                    .map_err(|e| anyhow::anyhow!("sending a command: {e:?}"))?,
            );
            let resend_at = Instant::now() + Duration::from_millis(200).min(timeout);
            while Instant::now() < resend_at {
                for p in &pending {
                    if let Some(reply) = p
                        .receive()
                        .map_err(|e| anyhow::anyhow!("receiving a reply: {e:?}"))?
                    {
                        return Ok(*reply);
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        bail!(
            "{to:?} did not answer command {} within {timeout:?}",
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
            match CommandKind::from_code(cmd.kind) {
                Some(kind) => bail!("{}", refusal(to, kind, &reply)),
                None => bail!("{to:?} refused command code {}", cmd.kind),
            }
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
