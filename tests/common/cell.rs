//! The test's seat in a running cell: it watches the world's truth, the controller's status and
//! state, plays the operator, and can play perception.
#![allow(dead_code)]

use super::{Proc, wait_until};
use iceoryx2::port::client::Client;
use ipc_types::node::{self, PubSub, Publisher, ReqRes, Subscriber, Svc};
use ipc_types::services::{
    CONTROLLER_COMMAND, CONTROLLER_STATUS, PERCEPTION_COMMAND, POSE_CORRECTION, ROBOT_STATE,
    SIM_TRUTH,
};
use ipc_types::{
    CommandKind, CommandReply, ControllerMode, ControllerStatus, DriveState, OperatorCommand, Pose,
    PoseCorrection, RejectReason, RobotState, ServoLaw, SimTruth,
};
use std::time::{Duration, Instant};

type CommandClient = Client<Svc, OperatorCommand, (), CommandReply, ()>;

type Commands = ReqRes<OperatorCommand, CommandReply>;
type Services = (
    PubSub<SimTruth>,
    PubSub<ControllerStatus>,
    PubSub<RobotState>,
    PubSub<PoseCorrection>,
    Commands,
    Commands,
);

pub struct Seat {
    pub truth: Option<SimTruth>,
    pub status: Option<ControllerStatus>,
    pub state: Option<RobotState>,
    truth_rx: Subscriber<SimTruth>,
    status_rx: Subscriber<ControllerStatus>,
    state_rx: Subscriber<RobotState>,
    correction_tx: Publisher<PoseCorrection>,
    controller: CommandClient,
    perception: CommandClient,
    seq: u64,
    _services: Services,
    _node: iceoryx2::prelude::Node<Svc>,
}

/// The shipped configuration `shipped` (text) with seed 003's IBVS gain (0.04 /s, a 25-s time
/// constant) raised to 1 /s, written to a temporary file named after `tag`.
pub fn fast_ibvs_config(shipped: &str, tag: &str) -> std::path::PathBuf {
    assert!(
        shipped.contains("kp = [0.04, 0.04]"),
        "the shipped IBVS gain moved"
    );
    let path = std::env::temp_dir().join(format!("vservo_{tag}_{}.toml", std::process::id()));
    std::fs::write(
        &path,
        shipped.replace("kp = [0.04, 0.04]", "kp = [1.0, 1.0]"),
    )
    .expect("write the test configuration");
    path
}

/// A simulated cell's three processes in `seat`'s process group `prefix`: `sim-world
/// WORLD_ARGS`, and once it publishes its truth `rt-controller --config CONFIG` and `perception
/// run PERCEPTION_ARGS`; returned once the controller's status and state arrive (panics naming
/// what did not come up within `up`).
pub fn start_cell(
    seat: &mut Seat,
    prefix: &str,
    world_args: &[&str],
    config: &str,
    perception_args: &[&str],
    up: Duration,
) -> [Proc; 3] {
    let world = Proc::spawn("sim-world", &[&["--prefix", prefix], world_args].concat());
    assert!(
        seat.wait(up, |s| s.truth.is_some()),
        "no truth from sim-world"
    );
    let controller = Proc::spawn("rt-controller", &["--config", config, "--prefix", prefix]);
    let perception = Proc::spawn(
        "perception",
        &[&["run", "--prefix", prefix], perception_args].concat(),
    );
    assert!(
        seat.wait(up, |s| s.status.is_some() && s.state.is_some()),
        "no status from rt-controller"
    );
    [world, controller, perception]
}

impl Seat {
    pub fn open(prefix: &str) -> Self {
        let config = node::config(Some(prefix)).unwrap();
        let n = node::create_node("test-seat", &config).unwrap();
        let truth = node::open_pubsub::<SimTruth>(&n, &SIM_TRUTH).unwrap();
        let status = node::open_pubsub::<ControllerStatus>(&n, &CONTROLLER_STATUS).unwrap();
        let state = node::open_pubsub::<RobotState>(&n, &ROBOT_STATE).unwrap();
        let correction = node::open_pubsub::<PoseCorrection>(&n, &POSE_CORRECTION).unwrap();
        let c =
            node::open_reqres::<OperatorCommand, CommandReply>(&n, &CONTROLLER_COMMAND).unwrap();
        let p =
            node::open_reqres::<OperatorCommand, CommandReply>(&n, &PERCEPTION_COMMAND).unwrap();
        Self {
            truth: None,
            status: None,
            state: None,
            truth_rx: node::subscriber(&truth, &SIM_TRUTH, 1).unwrap(),
            status_rx: node::subscriber(&status, &CONTROLLER_STATUS, 1).unwrap(),
            state_rx: node::subscriber(
                &state,
                &ROBOT_STATE,
                ipc_types::services::ROBOT_STATE_MAX_BUFFER,
            )
            .unwrap(),
            correction_tx: node::publisher(&correction, &POSE_CORRECTION).unwrap(),
            controller: c.client_builder().create().unwrap(),
            perception: p.client_builder().create().unwrap(),
            seq: 0,
            _services: (truth, status, state, correction, c, p),
            _node: n,
        }
    }

    /// Reads everything pending; `on_state` sees every robot state.
    pub fn poll_with(&mut self, mut on_state: impl FnMut(&RobotState)) {
        if let Some(t) = node::newest(&self.truth_rx, 4).unwrap() {
            self.truth = Some(t);
        }
        if let Some(s) = node::newest(&self.status_rx, 4).unwrap() {
            self.status = Some(s);
        }
        while let Some(s) = self.state_rx.receive().unwrap() {
            on_state(s.payload());
            self.state = Some(*s.payload());
        }
    }

    /// After the controller died: the world still publishes and neither arm's flange moves
    /// more than 1 um in 0.5 s, once the drives' watchdog has had a generous second.
    pub fn assert_arms_stopped_without_controller(&mut self) {
        std::thread::sleep(Duration::from_secs(1));
        self.poll();
        let a = self.truth.expect("truth from sim-world");
        std::thread::sleep(Duration::from_millis(500));
        self.poll();
        let b = self.truth.expect("truth from sim-world");
        assert!(b.stamp_ns > a.stamp_ns, "the world stopped publishing");
        for arm in 0..a.flange_pose_base.len() {
            let d = hal::kinematics::pose_delta(&a.flange_pose_base[arm], &b.flange_pose_base[arm]);
            let moved_um = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() * 1e6;
            assert!(
                moved_um < 1.0,
                "arm {arm} still moving {moved_um} um per 0.5 s after the controller died"
            );
        }
    }

    /// A restarted controller (its cycle count below `cycles_before`) reports status and
    /// comes up idle.
    pub fn assert_restarted_idle(&mut self, cycles_before: u64, timeout: Duration) {
        assert!(
            self.wait(timeout, |s| s
                .status
                .is_some_and(|st| st.cycles < cycles_before && st.cycles > 10)),
            "no status from the restarted controller"
        );
        assert_eq!(
            self.mode(),
            Some(ControllerMode::Idle),
            "a restarted controller must come up idle"
        );
    }

    /// For a restarted controller that found the drives' latched watchdog fault: Arm is
    /// refused while a drive reports Fault (the controller stays idle, no fault of its own),
    /// Reset in idle is accepted, and Arm goes through once the drives have left Fault.
    pub fn assert_latched_drive_faults_cleared_by_reset(&mut self, timeout: Duration) {
        assert!(
            self.wait(timeout, |s| s.state.is_some_and(|st| st
                .arms
                .iter()
                .any(|a| a.drive_state == DriveState::Fault as u8))),
            "the drives did not report their latched watchdog fault to the new controller"
        );
        let refused = self
            .controller(CommandKind::Arm, ServoLaw::Cnn, [Pose::default(); 2])
            .expect("a reply to Arm");
        assert_eq!(
            (refused.accepted, refused.reason),
            (0, RejectReason::NotReady as u32),
            "arming drives that report Fault must be refused"
        );
        self.poll();
        assert_eq!(self.mode(), Some(ControllerMode::Idle));
        assert!(self.controller_until_accepted(
            CommandKind::Reset,
            ServoLaw::Cnn,
            [Pose::default(); 2],
            timeout
        ));
        assert!(
            self.controller_until_accepted(
                CommandKind::Arm,
                ServoLaw::Cnn,
                [Pose::default(); 2],
                timeout
            ),
            "Arm never accepted after the reset"
        );
    }

    pub fn poll(&mut self) {
        self.poll_with(|_| {});
    }

    pub fn mode(&self) -> Option<ControllerMode> {
        self.status.and_then(|s| ControllerMode::from_code(s.mode))
    }

    /// Polls until `cond` holds, up to `timeout`.
    pub fn wait(&mut self, timeout: Duration, mut cond: impl FnMut(&Seat) -> bool) -> bool {
        wait_until(timeout, || {
            self.poll();
            cond(self)
        })
    }

    /// Polls for `d`, handing every robot state to `on_state`.
    pub fn watch_for(
        &mut self,
        d: Duration,
        mut on_state: impl FnMut(&RobotState, &Option<SimTruth>),
    ) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            let truth = self.truth;
            self.poll_with(|s| on_state(s, &truth));
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn send(&mut self, to_perception: bool, mut cmd: OperatorCommand) -> Option<CommandReply> {
        self.seq += 1;
        cmd.seq = self.seq;
        let client = if to_perception {
            &self.perception
        } else {
            &self.controller
        };
        let end = Instant::now() + Duration::from_secs(3);
        while Instant::now() < end {
            let pending = client.send_copy(cmd).unwrap();
            let resend = Instant::now() + Duration::from_millis(200);
            while Instant::now() < resend {
                if let Some(r) = pending.receive().unwrap() {
                    return Some(*r);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        None
    }

    /// Sends a command to the controller; the reply, or `None` when it never answered.
    pub fn controller(
        &mut self,
        kind: CommandKind,
        law: ServoLaw,
        goal: [Pose; 2],
    ) -> Option<CommandReply> {
        let mut c = OperatorCommand::new(kind, 0);
        c.law = law as u8;
        c.goal = goal;
        self.send(false, c)
    }

    pub fn perception(&mut self, kind: CommandKind) -> Option<CommandReply> {
        self.send(true, OperatorCommand::new(kind, 0))
    }

    /// Repeats `kind` to the controller until it is accepted (servo is refused while the
    /// drives come up), up to `timeout`.
    pub fn controller_until_accepted(
        &mut self,
        kind: CommandKind,
        law: ServoLaw,
        goal: [Pose; 2],
        timeout: Duration,
    ) -> bool {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if self
                .controller(kind, law, goal)
                .is_some_and(|r| r.accepted == 1)
            {
                return true;
            }
            self.poll();
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }

    pub fn publish_correction(&mut self, c: &PoseCorrection) {
        node::publish(&self.correction_tx, c).unwrap();
    }
}

/// `p` moved by (`dx_mm`, `dy_mm`) in its base frame's x and y.
pub fn offset(p: &ipc_types::Pose, dx_mm: f64, dy_mm: f64) -> ipc_types::Pose {
    let mut q = *p;
    q.pos_m[0] += dx_mm * 1e-3;
    q.pos_m[1] += dy_mm * 1e-3;
    q
}

/// The distance of `a` from `b` in the x-y plane, mm.
pub fn planar_mm(a: &ipc_types::Pose, b: &ipc_types::Pose) -> f64 {
    let d = hal::kinematics::pose_delta(a, b);
    d[0].hypot(d[1]) * 1e3
}
