//! `vservo ctl`: the operator's command line over the controller's and perception's command
//! services and the controller's published status and state.
//!
//! Every command waits for its reply; a refusal prints why (the mode, the latched faults by
//! name, which arm's drives report Fault) and exits non-zero. `vservo demo` drives the
//! processes through the same [`Operator`](super::operator::Operator).

use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::{Args as ClapArgs, Subcommand, ValueEnum};
use iceoryx2::prelude::Node;
use ipc_types::node::{self, Svc};
use ipc_types::services::{CONTROLLER_STATUS, ROBOT_STATE};
use ipc_types::{
    CommandKind, CommandReply, ControllerMode, ControllerStatus, DriveState, OperatorCommand, Pose,
    RobotState, ServoLaw, fault,
};

use super::operator::{Operator, To, command, fault_names, refusal, servo};

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// The iceoryx2 process group of the processes (`--prefix` they were started with).
    #[arg(long, global = true)]
    pub prefix: Option<String>,
    #[command(subcommand)]
    pub command: Cmd,
}

#[derive(Debug, Subcommand)]
pub enum Cmd {
    /// Mode, law, latched faults and their cause, drive states, wrenches, correction age,
    /// overruns; perception's liveness.
    Status {
        /// Print it again once a second until Ctrl-C.
        #[arg(long)]
        watch: bool,
        /// One JSON object (per refresh with --watch).
        #[arg(long)]
        json: bool,
    },
    /// Enable the drives and hold position (idle -> enabled).
    Arm,
    /// Disable the drives (enabled or holding -> idle).
    Disarm,
    /// Clear a latched fault (fault -> idle; in idle, a drive's latched fault).
    Reset,
    /// Perception: the next camera frame becomes the servo target.
    CaptureTarget,
    /// Start servoing with a law (enabled or holding -> servoing).
    Servo {
        #[arg(long, value_enum)]
        law: Law,
        /// PBVS/IBVS goal of arm A in its base frame: x,y,z mm then rx,ry,rz deg.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        goal_a: Option<Vec<f64>>,
        /// PBVS/IBVS goal of arm B in its base frame (a two-arm cell): x,y,z mm then rx,ry,rz deg.
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        goal_b: Option<Vec<f64>>,
    },
    /// Bring the arms to rest and hold (servoing -> holding): a smooth stop.
    Stop,
    /// Stop the controller process after bringing the arms to rest.
    Shutdown,
}

/// A servo law on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Law {
    Cnn,
    Pbvs,
    Ibvs,
}

impl From<Law> for ServoLaw {
    fn from(l: Law) -> Self {
        match l {
            Law::Cnn => ServoLaw::Cnn,
            Law::Pbvs => ServoLaw::Pbvs,
            Law::Ibvs => ServoLaw::Ibvs,
        }
    }
}

/// How long `status` waits for the controller's first status and state.
const STATUS_TIMEOUT: Duration = Duration::from_secs(3);

/// The controller's published status and newest robot state.
struct Watch {
    status: node::Subscriber<ControllerStatus>,
    states: node::Subscriber<RobotState>,
    last_status: Option<ControllerStatus>,
    last_state: Option<RobotState>,
    _services: (node::PubSub<ControllerStatus>, node::PubSub<RobotState>),
}

impl Watch {
    fn open(n: &Node<Svc>) -> anyhow::Result<Self> {
        let status = node::open_pubsub::<ControllerStatus>(n, &CONTROLLER_STATUS)?;
        let states = node::open_pubsub::<RobotState>(n, &ROBOT_STATE)?;
        Ok(Self {
            status: node::subscriber(&status, &CONTROLLER_STATUS, 1)?,
            states: node::subscriber(&states, &ROBOT_STATE, 1)?,
            last_status: None,
            last_state: None,
            _services: (status, states),
        })
    }

    fn poll(&mut self) -> anyhow::Result<()> {
        if let Some(s) = node::newest(&self.status, 64)? {
            self.last_status = Some(s);
        }
        if let Some(s) = node::newest(&self.states, 4096)? {
            self.last_state = Some(s);
        }
        Ok(())
    }

    /// Polls until a status and a state arrived, or `timeout`.
    fn wait(&mut self, timeout: Duration) -> anyhow::Result<bool> {
        let end = Instant::now() + timeout;
        loop {
            self.poll()?;
            if self.last_status.is_some() && self.last_state.is_some() {
                return Ok(true);
            }
            if Instant::now() >= end {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

fn drive_name(code: u8) -> &'static str {
    match DriveState::from_code(code) {
        Some(DriveState::Disabled) => "disabled",
        Some(DriveState::Enabled) => "enabled",
        Some(DriveState::Fault) => "fault",
        Some(DriveState::QuickStop) => "quick_stop",
        None => "?",
    }
}

fn law_name(code: u8) -> &'static str {
    match ServoLaw::from_code(code) {
        Some(ServoLaw::Cnn) => "cnn",
        Some(ServoLaw::Pbvs) => "pbvs",
        Some(ServoLaw::Ibvs) => "ibvs",
        None => "?",
    }
}

const ARM_NAMES: [&str; 2] = ["A", "B"];

/// The arms `state` reports (its arm count, at most the slots a message has).
fn arm_count(state: &RobotState) -> usize {
    usize::from(state.arm_count).min(ipc_types::MAX_ARMS)
}

/// The arms whose drive group reports Fault in `state`.
fn faulted_arms(state: Option<&RobotState>) -> Vec<&'static str> {
    state.map_or_else(Vec::new, |s| {
        (0..arm_count(s))
            .filter(|&a| s.arms[a].drive_state == DriveState::Fault as u8)
            .map(|a| ARM_NAMES[a])
            .collect()
    })
}

#[derive(Debug, serde::Serialize)]
struct StatusReport {
    mode: &'static str,
    law: &'static str,
    faults: Vec<&'static str>,
    /// One entry per arm of the cell, arm A first.
    drives: Vec<&'static str>,
    wrench_n_nm: Vec<[f64; 6]>,
    correction_age_ms: Option<f64>,
    corrections_received: u64,
    cycles: u64,
    overruns: u64,
    consecutive_overruns: u32,
    perception: &'static str,
}

fn report(st: &ControllerStatus, state: &RobotState, perception_up: bool) -> StatusReport {
    StatusReport {
        mode: ControllerMode::from_code(st.mode).map_or("?", |m| m.name()),
        law: law_name(st.law),
        faults: fault_names(st.fault_bits),
        drives: (0..arm_count(state))
            .map(|a| drive_name(state.arms[a].drive_state))
            .collect(),
        wrench_n_nm: (0..arm_count(state))
            .map(|a| state.arms[a].wrench.to_array())
            .collect(),
        correction_age_ms: (st.correction_age_ns != u64::MAX)
            .then_some(st.correction_age_ns as f64 * 1e-6),
        corrections_received: st.corrections_received,
        cycles: st.cycles,
        overruns: st.overruns,
        consecutive_overruns: st.consecutive_overruns,
        perception: if perception_up {
            "answering"
        } else {
            "not answering"
        },
    }
}

fn print_report(r: &StatusReport, state: &RobotState) {
    println!("mode {}  law {}", r.mode, r.law);
    if r.faults.is_empty() {
        println!("faults: none");
    } else {
        let mut causes = Vec::new();
        for f in &r.faults {
            causes.push(match *f {
                "drive_fault" => {
                    let arms = faulted_arms(Some(state));
                    if arms.is_empty() {
                        "drive_fault (a drive reported Fault)".to_owned()
                    } else {
                        format!("drive_fault (arm {} drives in Fault)", arms.join(", "))
                    }
                }
                "force_limit" => {
                    "force_limit (a wrench beyond limits.force_n / torque_nm)".to_owned()
                }
                "overruns" => "overruns (too many consecutive late cycles)".to_owned(),
                "hal_error" => "hal_error (the cell exchange failed repeatedly)".to_owned(),
                "ft_sensor" => {
                    "ft_sensor (a sensor's sample counter froze or it reported an error)".to_owned()
                }
                "non_finite_state" => "non_finite_state (a non-finite joint reading)".to_owned(),
                "joint_limit" => "joint_limit (a joint read beyond its hard limit)".to_owned(),
                other => other.to_owned(),
            });
        }
        println!(
            "faults: {} (vservo ctl reset clears them)",
            causes.join("; ")
        );
    }
    for ((name, drives), w) in ARM_NAMES.iter().zip(&r.drives).zip(&r.wrench_n_nm) {
        println!(
            "arm {name}: drives {drives}  force [{:.2} {:.2} {:.2}] N  torque [{:.3} {:.3} {:.3}] N m",
            w[0], w[1], w[2], w[3], w[4], w[5]
        );
    }
    match r.correction_age_ms {
        Some(ms) => println!(
            "newest correction {ms:.1} ms old ({} received)",
            r.corrections_received
        ),
        None => println!(
            "no correction accepted yet ({} received)",
            r.corrections_received
        ),
    }
    println!(
        "cycles {}  overruns {} ({} consecutive)  perception {}",
        r.cycles, r.overruns, r.consecutive_overruns, r.perception
    );
}

fn status(n: &Node<Svc>, watch_mode: bool, json: bool, prefix: &str) -> anyhow::Result<()> {
    let mut w = Watch::open(n)?;
    let mut op = Operator::open(n)?;
    let stop = node::install_stop_handlers();
    loop {
        // Only what arrives from now on: a controller that died must not look alive.
        w.last_status = None;
        w.last_state = None;
        if !w.wait(STATUS_TIMEOUT)? {
            bail!(
                "no status from rt-controller within {STATUS_TIMEOUT:?} in process group '{prefix}': is it running (with --prefix {prefix})?"
            );
        }
        let perception_up = op
            .send_within(
                To::Perception,
                command(CommandKind::Ping),
                Duration::from_millis(500),
            )
            .is_ok();
        let (Some(st), Some(state)) = (w.last_status, w.last_state) else {
            continue;
        };
        let r = report(&st, &state, perception_up);
        if json {
            println!("{}", serde_json::to_string(&r)?);
        } else {
            print_report(&r, &state);
        }
        if !watch_mode || stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(());
        }
        let next = Instant::now() + Duration::from_secs(1);
        while Instant::now() < next {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        if !json {
            println!();
        }
    }
}

fn goal(flag: &str, v: &[f64]) -> anyhow::Result<Pose> {
    if v.len() != 6 {
        bail!(
            "{flag}: {} values; expected 6: x,y,z mm then rx,ry,rz deg",
            v.len()
        );
    }
    Ok(Pose {
        pos_m: [v[0] * 1e-3, v[1] * 1e-3, v[2] * 1e-3],
        rot_rad: [v[3].to_radians(), v[4].to_radians(), v[5].to_radians()],
    })
}

/// Sends `cmd`; prints the outcome; a refusal is an error naming why.
fn send(
    n: &Node<Svc>,
    to: To,
    cmd: OperatorCommand,
    kind: CommandKind,
) -> anyhow::Result<CommandReply> {
    let mut op = Operator::open(n)?;
    let reply = op
        .send(to, cmd)
        .with_context(|| format!("is the {to:?} process running in this process group?"))?;
    if reply.accepted == 0 {
        let mut why = refusal(to, kind, &reply);
        if to == To::Controller && reply.fault_bits & fault::DRIVE_FAULT != 0 {
            // Which arm: the newest robot state says.
            let mut w = Watch::open(n)?;
            if w.wait(Duration::from_millis(500)).unwrap_or(false) {
                let arms = faulted_arms(w.last_state.as_ref());
                if !arms.is_empty() {
                    why += &format!(" [drives in Fault: arm {}]", arms.join(", "));
                }
            }
        }
        bail!("{why}");
    }
    let mode = ControllerMode::from_code(reply.mode).map_or("?", |m| m.name());
    match to {
        To::Controller => println!("{kind:?} accepted (mode {mode})"),
        To::Perception => println!("{kind:?} accepted by perception"),
    }
    Ok(reply)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| "(iceoryx2's default)".to_owned());
    let config = node::config(args.prefix.as_deref())?;
    let n = node::create_node("vservo-ctl", &config)?;
    use CommandKind as K;
    match args.command {
        Cmd::Status { watch, json } => status(&n, watch, json, &prefix),
        Cmd::Arm => send(&n, To::Controller, command(K::Arm), K::Arm).map(drop),
        Cmd::Disarm => send(&n, To::Controller, command(K::Disarm), K::Disarm).map(drop),
        Cmd::Reset => send(&n, To::Controller, command(K::Reset), K::Reset).map(drop),
        Cmd::CaptureTarget => send(
            &n,
            To::Perception,
            command(K::CaptureTarget),
            K::CaptureTarget,
        )
        .map(drop),
        Cmd::Stop => send(&n, To::Controller, command(K::Stop), K::Stop).map(drop),
        Cmd::Shutdown => send(&n, To::Controller, command(K::Shutdown), K::Shutdown).map(drop),
        Cmd::Servo {
            law,
            goal_a,
            goal_b,
        } => {
            let goals = match (law, goal_a, goal_b) {
                (Law::Cnn, None, None) => [Pose::default(); 2],
                (Law::Cnn, _, _) => bail!(
                    "--goal-a/--goal-b are for pbvs and ibvs: the CNN law's target is the captured image"
                ),
                (l, a, b) => {
                    // A goal for every arm the cell has, and none for an arm it lacks.
                    let mut w = Watch::open(&n)?;
                    if !w.wait(STATUS_TIMEOUT)? {
                        bail!(
                            "no robot state from rt-controller within {STATUS_TIMEOUT:?} in process group '{prefix}': is it running?"
                        );
                    }
                    let arms = w.last_state.as_ref().map_or(2, arm_count);
                    let name = law_name(ServoLaw::from(l) as u8);
                    match (arms, a, b) {
                        (1, Some(a), None) => [goal("--goal-a", &a)?, Pose::default()],
                        (1, _, _) => bail!(
                            "servo --law {name}: this cell has one arm: give --goal-a alone (x,y,z mm, rx,ry,rz deg, its base frame)"
                        ),
                        (_, Some(a), Some(b)) => [goal("--goal-a", &a)?, goal("--goal-b", &b)?],
                        _ => bail!(
                            "servo --law {name}: give both --goal-a and --goal-b (x,y,z mm, rx,ry,rz deg, each arm's base frame)"
                        ),
                    }
                }
            };
            send(&n, To::Controller, servo(law.into(), goals), K::Servo).map(drop)
        }
    }
}
