//! The pure control step and the state machine, split from all I/O.
//!
//! [`Controller::step`] takes one cycle's [`CycleInputs`] (HAL feedback of both arms, the
//! newest correction if one arrived, an operator command if one came) and the cycle's time,
//! and returns [`CycleOutputs`] (joint velocity commands, power requests, the command reply,
//! the state and status to publish). It never reads a clock, allocates, locks or blocks; every
//! loop in it has a fixed bound.
//!
//! # One cycle, per arm
//! feedback checks -> forward kinematics and Jacobian (`hal::kinematics`) -> pose history ->
//! newest correction (latency-compensated) -> mode update -> law -> target shaping (held axes,
//! task-space box) -> twist -> damped least squares -> condition-number scale -> velocity
//! scale -> joint-limit guard -> acceleration/jerk limiter -> F/T check.
//!
//! # State machine
//! ```text
//!   Idle --Arm--> Enabled --Servo{law}--> Servoing --Stop--> Holding --Servo--> Servoing
//!    ^               |                      |  ^ stale/fresh   |
//!    +----Disarm-----+----------------------|--+----Disarm-----+
//!   any --fault--> Fault --Reset--> Idle;  any --Shutdown--> rest, disable, exit
//! ```
//!
//! Arm is refused ([`RejectReason::NotReady`]) while a drive reports Fault: after a Reset the
//! drives leave Fault only once the fault-reset edge has reached them and their statusword
//! has come back, and arming before that would only trip the fault again. Reset is also
//! accepted in Idle while a drive reports Fault (a restarted controller finds the drives its
//! predecessor's watchdog tripped), so that the operator can clear them without a fault of
//! the controller's own.

use hal::kinematics::{ArmModel, isometry_to_pose};
use hal::{FtReading, JointFeedback, PowerRequest};
use ipc_types::{
    CNN_ARMS, CommandKind, CommandReply, ControllerMode, ControllerStatus, DriveState, MAX_ARMS,
    NUM_JOINTS, OperatorCommand, POSE_DIM, PoseCorrection, RejectReason, RobotState,
    SCHEMA_VERSION, ServoLaw, Wrench, fault, safety,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector6};

use crate::config::Params;
use crate::history::{HISTORY_CAPACITY, PoseHistory};
use crate::kinematics::{
    DlsParams, PoseVec, SvdWarmStart, condition_number, condition_scale, dls_solve, pose_error,
};
use crate::laws::{ArmView, Laws, TargetShape, project_from_base};
use crate::safety::{
    FaultLog, FaultRecord, RateLimiter, guard_joint_limits, scale_to_velocity_limits,
};

/// Feedback of one arm for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmInputs {
    pub joints: JointFeedback,
    pub ft: FtReading,
}

impl Default for ArmInputs {
    fn default() -> Self {
        Self {
            joints: JointFeedback {
                q_rad: [0.0; NUM_JOINTS],
                qd_rad_s: [0.0; NUM_JOINTS],
                state: DriveState::Disabled,
                stamp_ns: 0,
            },
            ft: FtReading {
                wrench: Wrench::default(),
                status: 0,
                sample_counter: 0,
                stamp_ns: 0,
            },
        }
    }
}

/// A point feature per arm (IBVS): the flange origin's image, px.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureObservation {
    /// Capture time of the image the features come from.
    pub stamp_ns: u64,
    pub points_px: [[f64; 2]; MAX_ARMS],
    /// Per arm: its feature was found in this image.
    pub found: [bool; MAX_ARMS],
}

impl FeatureObservation {
    /// Perception's features of one frame. The controller takes it only when the features of
    /// every arm it drives were found (IBVS servos every arm on one image; an arm whose
    /// feature was not found leaves the last observation to go stale, so the arms hold).
    pub fn from_message(f: &ipc_types::ImageFeatures) -> Self {
        Self {
            stamp_ns: f.image_stamp_ns,
            points_px: f.points_px,
            found: f.found.map(|v| v != 0),
        }
    }
}

/// Everything one step consumes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleInputs {
    pub arms: [ArmInputs; MAX_ARMS],
    /// False when this cycle's bus exchange failed (the feedback is then the last good one).
    pub hal_ok: bool,
    /// The newest correction, if one arrived since the last cycle.
    pub correction: Option<PoseCorrection>,
    /// The newest feature observation, if one arrived.
    pub features: Option<FeatureObservation>,
    /// An operator command, if one came: the only way a command reaches the controller (its
    /// reply is [`CycleOutputs::reply`]).
    pub command: Option<OperatorCommand>,
    /// Deadline misses in a row up to this cycle (0 when the cycle started on time).
    pub consecutive_overruns: u32,
}

/// Everything one step produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleOutputs {
    /// Joint velocity commands, after the whole safety pipeline.
    pub qd_cmd: [[f64; NUM_JOINTS]; MAX_ARMS],
    /// Power requests to stage this cycle (edges only).
    pub power: [Option<PowerRequest>; MAX_ARMS],
    /// Reply to [`CycleInputs::command`].
    pub reply: Option<CommandReply>,
    pub state: RobotState,
    /// Status; the loop runner fills overruns and the latency summaries.
    pub status: ControllerStatus,
    /// The controller finished a shutdown: arms at rest, drives disabled.
    pub shutdown_complete: bool,
}

/// Why servoing is paused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    /// The operator said Stop (or a law settled).
    Operator,
    /// No fresh correction (or feature); resumes by itself when one comes.
    Stale,
    /// Shutdown in progress.
    Shutdown,
}

/// Velocity below which an arm counts as at rest, rad/s.
const REST_EPS: f64 = 1e-4;
/// A faulted controller disables the drives at rest, or after this long at the latest.
const FAULT_DISABLE_NS: u64 = 1_000_000_000;
/// Joint tolerance beyond a hard limit before the reading is a fault, rad.
const LIMIT_FAULT_TOL: f64 = 1e-3;

/// The controller: configuration, state machine, laws, safety state.
#[derive(Debug, Clone)]
pub struct Controller {
    p: Params,
    dt: f64,
    dls: DlsParams,
    models: [ArmModel; MAX_ARMS],
    camera_from_base: [Isometry3<f64>; MAX_ARMS],
    mode: ControllerMode,
    hold_reason: HoldReason,
    laws: Laws,
    history: [PoseHistory<HISTORY_CAPACITY>; MAX_ARMS],
    /// Current flange pose per arm (from the last good feedback).
    pose: [PoseVec; MAX_ARMS],
    pose_valid: bool,
    reference: [PoseVec; MAX_ARMS],
    target: [PoseVec; MAX_ARMS],
    limiter: [RateLimiter; MAX_ARMS],
    /// Last cycle's right singular vectors of each arm's Jacobian (start of the next SVD).
    svd_warm: [SvdWarmStart; MAX_ARMS],
    fault_bits: u32,
    fault_log: FaultLog,
    fault_since_ns: u64,
    disabled_after_fault: bool,
    pending_power: [Option<PowerRequest>; MAX_ARMS],
    enable_requested_ns: Option<u64>,
    drives_up: bool,
    /// Arms of which a drive reported Fault in the newest feedback.
    drive_fault: [bool; MAX_ARMS],
    shutdown: bool,
    shutdown_complete: bool,
    consecutive_hal_errors: u32,
    correction_image_ns: Option<u64>,
    correction_seq: u64,
    /// The correction this cycle applied: its image's capture stamp and its publication stamp.
    applied: Option<(u64, u64)>,
    corrections_received: u64,
    corrections_rejected: u64,
    feature_stamp_ns: Option<u64>,
    feature_px: [[f64; 2]; MAX_ARMS],
    ft_last_counter: [u32; MAX_ARMS],
    ft_frozen: [u32; MAX_ARMS],
    ft_alive: [bool; MAX_ARMS],
    cycle: u64,
    now_ns: u64,
    out: CycleOutputs,
    #[cfg(test)]
    pub(crate) disabled_stages: u32,
}

fn iso(p: &ipc_types::Pose) -> Isometry3<f64> {
    let [x, y, z] = p.pos_m;
    let [rx, ry, rz] = p.rot_rad;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(rx, ry, rz),
    )
}

impl Controller {
    /// A controller in [`ControllerMode::Idle`] for validated `params` (an arm count outside
    /// 1..=[`MAX_ARMS`], which the configuration refuses, is clamped into it).
    pub fn new(mut params: Params) -> Self {
        params.arm_count = params.arm_count.clamp(1, MAX_ARMS);
        let cam = iso(&params.camera.pose_in_cell).inverse();
        let camera_from_base = params.base_in_cell.map(|b| cam * iso(&b));
        let reference = params.reference;
        Self {
            dt: params.period_ns as f64 * 1e-9,
            dls: DlsParams {
                char_length_m: params.char_length_m,
                damping_max: params.dls_damping_max,
                sigma_threshold: params.dls_sigma_threshold,
            },
            models: params.arm_models,
            camera_from_base,
            mode: ControllerMode::Idle,
            hold_reason: HoldReason::Operator,
            laws: Laws::new(&params),
            history: core::array::from_fn(|_| PoseHistory::new()),
            pose: reference,
            pose_valid: false,
            reference,
            target: reference,
            limiter: [RateLimiter::new(); MAX_ARMS],
            svd_warm: [SvdWarmStart::new(); MAX_ARMS],
            fault_bits: 0,
            fault_log: FaultLog::new(),
            fault_since_ns: 0,
            disabled_after_fault: false,
            pending_power: [None; MAX_ARMS],
            enable_requested_ns: None,
            drives_up: false,
            drive_fault: [false; MAX_ARMS],
            shutdown: false,
            shutdown_complete: false,
            consecutive_hal_errors: 0,
            correction_image_ns: None,
            correction_seq: 0,
            applied: None,
            corrections_received: 0,
            corrections_rejected: 0,
            feature_stamp_ns: None,
            feature_px: [[0.0; 2]; MAX_ARMS],
            ft_last_counter: [0; MAX_ARMS],
            ft_frozen: [0; MAX_ARMS],
            ft_alive: [false; MAX_ARMS],
            cycle: 0,
            now_ns: 0,
            out: CycleOutputs {
                qd_cmd: [[0.0; NUM_JOINTS]; MAX_ARMS],
                power: [None; MAX_ARMS],
                reply: None,
                state: RobotState::new(0, 0),
                status: ControllerStatus::new(0, 0),
                shutdown_complete: false,
            },
            #[cfg(test)]
            disabled_stages: 0,
            p: params,
        }
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.p
    }

    /// Current mode.
    pub fn mode(&self) -> ControllerMode {
        self.mode
    }

    /// Why servoing is paused (meaningful in [`ControllerMode::Holding`]).
    pub fn hold_reason(&self) -> HoldReason {
        self.hold_reason
    }

    /// Latched [`ipc_types::fault`] bits.
    pub fn fault_bits(&self) -> u32 {
        self.fault_bits
    }

    /// The fault log.
    pub fn fault_log(&self) -> &FaultLog {
        &self.fault_log
    }

    /// The laws (targets, stages, desired features).
    pub fn laws(&self) -> &Laws {
        &self.laws
    }

    /// Current flange pose of `arm` as `[x, y, z, rx, ry, rz]`.
    pub fn pose(&self, arm: usize) -> PoseVec {
        self.pose[arm.min(MAX_ARMS - 1)]
    }

    /// The reference pose (task-space box centre) of `arm`.
    pub fn reference(&self, arm: usize) -> PoseVec {
        self.reference[arm.min(MAX_ARMS - 1)]
    }

    /// The shaped target r* of `arm` last cycle.
    pub fn target(&self, arm: usize) -> PoseVec {
        self.target[arm.min(MAX_ARMS - 1)]
    }

    /// Corrections refused (non-finite, too old, unknown schema).
    pub fn corrections_rejected(&self) -> u64 {
        self.corrections_rejected
    }

    /// The kinematic model of `arm`.
    pub fn model(&self, arm: usize) -> &ArmModel {
        &self.models[arm.min(MAX_ARMS - 1)]
    }

    /// The camera frame seen from `arm`'s base.
    pub fn camera_from_base(&self, arm: usize) -> &Isometry3<f64> {
        &self.camera_from_base[arm.min(MAX_ARMS - 1)]
    }

    /// The last outputs.
    pub fn outputs(&self) -> &CycleOutputs {
        &self.out
    }

    fn is_disabled(&self, _stage: u32) -> bool {
        #[cfg(test)]
        {
            self.disabled_stages & _stage != 0
        }
        #[cfg(not(test))]
        {
            false
        }
    }

    fn raise(&mut self, bit: u32, arm: u8, joint: u8, value: f64) {
        if self.fault_bits & bit == 0 {
            self.fault_log.push(FaultRecord {
                stamp_ns: self.now_ns,
                cause: bit,
                arm,
                joint,
                value,
            });
        }
        self.fault_bits |= bit;
        if self.mode != ControllerMode::Fault {
            self.mode = ControllerMode::Fault;
            self.fault_since_ns = self.now_ns;
            self.disabled_after_fault = false;
        }
    }

    fn request_power(&mut self, r: PowerRequest) {
        self.pending_power[..self.p.arm_count].fill(Some(r));
    }

    /// The arms of the cell: the per-arm arrays' slots in use.
    fn arms(&self) -> core::ops::Range<usize> {
        0..self.p.arm_count
    }

    fn any_drive_fault(&self) -> bool {
        self.drive_fault[self.arms()].iter().any(|f| *f)
    }

    /// Handles one operator command and answers it. Power requests it causes go out with the
    /// next step's outputs.
    pub(crate) fn handle_command(&mut self, cmd: &OperatorCommand) -> CommandReply {
        let (accepted, reason) = self.command_inner(cmd);
        let mut r = CommandReply::new(cmd.seq, accepted, self.mode as u8, reason);
        r.fault_bits = self.fault_bits;
        r
    }

    fn command_inner(&mut self, cmd: &OperatorCommand) -> (bool, RejectReason) {
        use ControllerMode as M;
        if cmd.schema_version != SCHEMA_VERSION {
            return (false, RejectReason::SchemaMismatch);
        }
        let Some(kind) = CommandKind::from_code(cmd.kind) else {
            return (false, RejectReason::UnknownCode);
        };
        if self.shutdown && kind != CommandKind::Ping {
            return (false, RejectReason::WrongMode);
        }
        match kind {
            CommandKind::Ping => (true, RejectReason::None),
            CommandKind::CaptureTarget => (false, RejectReason::WrongMode),
            CommandKind::Arm => match self.mode {
                M::Idle if self.any_drive_fault() => (false, RejectReason::NotReady),
                M::Idle => {
                    self.mode = M::Enabled;
                    self.request_power(PowerRequest::Enable);
                    self.enable_requested_ns = Some(self.now_ns);
                    self.drives_up = false;
                    (true, RejectReason::None)
                }
                M::Enabled | M::Holding | M::Servoing => (true, RejectReason::None),
                M::Fault => (false, RejectReason::WrongMode),
            },
            CommandKind::Disarm => match self.mode {
                M::Enabled | M::Holding => {
                    self.mode = M::Idle;
                    self.request_power(PowerRequest::Disable);
                    self.enable_requested_ns = None;
                    (true, RejectReason::None)
                }
                M::Idle => (true, RejectReason::None),
                // Disarming moving arms would drop them: stop first.
                M::Servoing | M::Fault => (false, RejectReason::WrongMode),
            },
            CommandKind::Servo => self.start_servo(cmd),
            CommandKind::Stop => {
                if self.mode == M::Servoing {
                    self.mode = M::Holding;
                    self.hold_reason = HoldReason::Operator;
                } else if self.mode == M::Holding {
                    self.hold_reason = HoldReason::Operator;
                }
                (true, RejectReason::None)
            }
            CommandKind::Reset => {
                let idle_faulted_drives = self.mode == M::Idle && self.any_drive_fault();
                if self.mode != M::Fault && !idle_faulted_drives {
                    return (false, RejectReason::WrongMode);
                }
                self.mode = M::Idle;
                self.fault_bits = 0;
                self.consecutive_hal_errors = 0;
                self.enable_requested_ns = None;
                self.drives_up = false;
                self.ft_alive = [false; MAX_ARMS];
                self.ft_frozen = [0; MAX_ARMS];
                self.request_power(PowerRequest::FaultReset);
                (true, RejectReason::None)
            }
            CommandKind::Shutdown => {
                self.shutdown = true;
                if matches!(self.mode, M::Servoing | M::Holding) {
                    self.mode = M::Holding;
                    self.hold_reason = HoldReason::Shutdown;
                }
                (true, RejectReason::None)
            }
        }
    }

    fn start_servo(&mut self, cmd: &OperatorCommand) -> (bool, RejectReason) {
        use ControllerMode as M;
        let Some(law) = ServoLaw::from_code(cmd.law) else {
            return (false, RejectReason::UnknownCode);
        };
        // The network estimates both arms of the DEFINET cell from one image: on a cell of
        // another arm count its corrections mean nothing, whatever the mode.
        if law == ServoLaw::Cnn && self.p.arm_count != CNN_ARMS {
            return (false, RejectReason::Unsupported);
        }
        match self.mode {
            M::Enabled | M::Holding => {}
            M::Servoing if self.laws.active == law => return (true, RejectReason::None),
            _ => return (false, RejectReason::WrongMode),
        }
        if !self.pose_valid || !self.drives_up {
            return (false, RejectReason::NotReady);
        }
        // The network reads both wrists' wrenches: a sensor that has not delivered a sample
        // yet would feed it zeros.
        if law == ServoLaw::Cnn && !self.ft_alive[self.arms()].iter().all(|a| *a) {
            return (false, RejectReason::NotReady);
        }
        let zero = ipc_types::Pose::default();
        let mut goals = self.reference;
        if matches!(law, ServoLaw::Pbvs | ServoLaw::Ibvs) {
            for a in self.arms() {
                let g = cmd.goal[a];
                if !g.is_finite() {
                    return (false, RejectReason::BadArgument);
                }
                if g != zero {
                    let gv = g.to_array();
                    let (_, clamped) = self.shape(a).apply(&gv);
                    if clamped {
                        return (false, RejectReason::BadArgument);
                    }
                    goals[a] = gv;
                }
            }
        }
        match law {
            ServoLaw::Cnn => {}
            ServoLaw::Pbvs => self.laws.pbvs.set_goals(goals),
            ServoLaw::Ibvs => {
                let mut desired = [[0.0; 2]; MAX_ARMS];
                for (a, d) in desired.iter_mut().enumerate().take(self.p.arm_count) {
                    let g = goals[a];
                    match project_from_base(
                        &self.p.camera,
                        &self.camera_from_base[a],
                        &[g[0], g[1], g[2]],
                    ) {
                        Some(px) => *d = px,
                        None => return (false, RejectReason::BadArgument),
                    }
                }
                self.laws.ibvs.set_desired(desired);
            }
        }
        self.laws.start(law);
        self.mode = M::Servoing;
        self.hold_reason = HoldReason::Operator;
        (true, RejectReason::None)
    }

    fn shape(&self, arm: usize) -> TargetShape {
        TargetShape {
            reference: self.reference[arm],
            half: self.p.box_half,
            mask: self.p.axes_mask,
        }
    }

    /// Applies a correction with latency compensation. Returns the safety bits it set.
    fn accept_correction(&mut self, c: &PoseCorrection) -> u32 {
        // A correction estimates the DEFINET cell's arms: meaningless on another cell.
        if c.schema_version != SCHEMA_VERSION || c.valid == 0 || self.p.arm_count != CNN_ARMS {
            return 0;
        }
        // Older or repeated images are dropped by their capture stamp, not by `seq`: a
        // restarted perception counts from zero again and must still be heard.
        if self
            .correction_image_ns
            .is_some_and(|t| c.image_stamp_ns <= t)
        {
            return 0;
        }
        let finite = c.delta.iter().flatten().all(|v| v.is_finite());
        if !finite && !self.is_disabled(safety::NON_FINITE_REJECTED) {
            self.corrections_rejected += 1;
            return safety::NON_FINITE_REJECTED;
        }
        let age = self.now_ns.saturating_sub(c.image_stamp_ns);
        if age > self.p.stale_ns {
            self.corrections_rejected += 1;
            return safety::STALE_CORRECTION;
        }
        let mut at_image = [[0.0; POSE_DIM]; MAX_ARMS];
        for (a, slot) in at_image.iter_mut().enumerate() {
            match self.history[a].at(c.image_stamp_ns, self.p.period_ns) {
                Ok(p) => *slot = p,
                Err(_) => {
                    self.corrections_rejected += 1;
                    return safety::STALE_CORRECTION;
                }
            }
        }
        let mask = c.axes_mask & self.p.axes_mask;
        let boxed = !self.is_disabled(safety::TARGET_CLAMPED);
        for (a, r) in at_image.iter().enumerate() {
            let shape = boxed.then(|| self.shape(a));
            self.laws
                .cnn
                .on_correction(a, r, &c.delta[a], mask, shape.as_ref());
        }
        self.correction_image_ns = Some(c.image_stamp_ns);
        self.correction_seq = c.seq;
        self.applied = Some((c.image_stamp_ns, c.publish_stamp_ns));
        0
    }

    /// The correction the last step applied, if it applied one: `(image capture stamp,
    /// publication stamp)`, ns (for the frame-to-correction latency the runner records).
    pub fn applied_correction(&self) -> Option<(u64, u64)> {
        self.applied
    }

    fn input_fresh(&self) -> bool {
        let stamp = match self.laws.active {
            ServoLaw::Cnn => self.correction_image_ns,
            ServoLaw::Ibvs => self.feature_stamp_ns,
            ServoLaw::Pbvs => return true,
        };
        match stamp {
            Some(s) => self.now_ns.saturating_sub(s) <= self.p.stale_ns,
            None => false,
        }
    }

    /// One control cycle at controller time `now_ns`.
    pub fn step(&mut self, inputs: &CycleInputs, now_ns: u64) -> &CycleOutputs {
        self.now_ns = now_ns;
        self.cycle += 1;
        let mut bits = 0u32;
        let n = self.p.arm_count;
        self.out.reply = None;
        self.applied = None;
        for (f, arm) in self.drive_fault.iter_mut().zip(&inputs.arms).take(n) {
            *f = arm.joints.state == DriveState::Fault;
        }
        if let Some(cmd) = &inputs.command {
            let r = self.handle_command(cmd);
            self.out.reply = Some(r);
        }

        // Loop health.
        if inputs.consecutive_overruns >= self.p.max_consecutive_overruns {
            self.raise(
                fault::OVERRUNS,
                u8::MAX,
                u8::MAX,
                inputs.consecutive_overruns as f64,
            );
        }
        if inputs.hal_ok {
            self.consecutive_hal_errors = 0;
        } else {
            self.consecutive_hal_errors += 1;
            if self.consecutive_hal_errors >= self.p.max_consecutive_overruns {
                self.raise(
                    fault::HAL_ERROR,
                    u8::MAX,
                    u8::MAX,
                    self.consecutive_hal_errors as f64,
                );
            }
        }

        // Feedback checks, kinematics, history.
        let mut jac = [nalgebra::Matrix6::<f64>::zeros(); MAX_ARMS];
        let mut all_ok = true;
        for a in 0..n {
            let fb = &inputs.arms[a].joints;
            let finite = fb
                .q_rad
                .iter()
                .chain(fb.qd_rad_s.iter())
                .all(|v| v.is_finite());
            if !finite {
                all_ok = false;
                self.raise(fault::NON_FINITE_STATE, a as u8, u8::MAX, f64::NAN);
                continue;
            }
            for j in 0..NUM_JOINTS {
                let [lo, hi] = self.p.joint_limits[a][j];
                let q = fb.q_rad[j];
                if q < lo - LIMIT_FAULT_TOL || q > hi + LIMIT_FAULT_TOL {
                    self.raise(fault::JOINT_LIMIT, a as u8, j as u8, q);
                }
            }
            let (flange, j) = self.models[a].fk_and_jacobian(&fb.q_rad);
            self.pose[a] = isometry_to_pose(&flange).to_array();
            jac[a] = j;
            self.history[a].push(now_ns, self.pose[a]);
            self.check_ft(a, &inputs.arms[a].ft);
            // A drive that faults while powered by us is a fault of ours. Drives found faulted
            // while idle (a previous controller died and their watchdog tripped) are shown in
            // the state's drive_state and are not: Arm is refused until a Reset clears them,
            // so a restarted controller still comes up idle.
            if fb.state == DriveState::Fault
                && matches!(
                    self.mode,
                    ControllerMode::Enabled | ControllerMode::Servoing | ControllerMode::Holding
                )
            {
                self.raise(fault::DRIVE_FAULT, a as u8, u8::MAX, f64::NAN);
            }
        }
        self.pose_valid |= all_ok;
        self.update_drives(inputs);

        // Newest inputs of the laws.
        if let Some(c) = &inputs.correction {
            self.corrections_received += 1;
            bits |= self.accept_correction(c);
        }
        if let Some(f) = &inputs.features
            && f.found[..n].iter().all(|v| *v)
        {
            let finite = f.points_px[..n].iter().flatten().all(|v| v.is_finite());
            if finite && f.stamp_ns <= now_ns {
                self.feature_stamp_ns = Some(f.stamp_ns);
                self.feature_px = f.points_px;
            } else if !finite {
                bits |= safety::NON_FINITE_REJECTED;
            }
        }

        // Stale input: smooth halt, resume when fresh.
        if self.mode == ControllerMode::Servoing && !self.input_fresh() {
            if !self.is_disabled(safety::STALE_CORRECTION) {
                self.mode = ControllerMode::Holding;
                self.hold_reason = HoldReason::Stale;
            }
        } else if self.mode == ControllerMode::Holding
            && self.hold_reason == HoldReason::Stale
            && self.input_fresh()
        {
            self.mode = ControllerMode::Servoing;
        }
        if self.mode == ControllerMode::Holding && self.hold_reason == HoldReason::Stale {
            bits |= safety::STALE_CORRECTION;
        }

        // Law, DLS, safety, per arm.
        for a in 0..n {
            let fb = inputs.arms[a].joints;
            let mut qd = [0.0; NUM_JOINTS];
            self.target[a] = self.pose[a];
            if self.mode == ControllerMode::Servoing && all_ok {
                qd = self.servo_arm(a, &fb.q_rad, &jac[a], &mut bits);
            }
            bits |= self.limit_arm(a, &fb, &mut qd);
            self.out.qd_cmd[a] = qd;
        }

        self.after_fault_and_shutdown();
        self.publish(inputs, bits);
        &self.out
    }

    fn update_drives(&mut self, inputs: &CycleInputs) {
        use ControllerMode as M;
        let enabled = inputs.arms[self.arms()]
            .iter()
            .all(|a| a.joints.state == DriveState::Enabled);
        if matches!(self.mode, M::Enabled | M::Servoing | M::Holding) {
            if enabled {
                self.drives_up = true;
                self.enable_requested_ns = None;
            } else if self.drives_up {
                // Dropped out of operation enabled on its own.
                self.raise(fault::DRIVE_FAULT, u8::MAX, u8::MAX, f64::NAN);
            } else if let Some(t0) = self.enable_requested_ns
                && self.now_ns.saturating_sub(t0) > self.p.enable_timeout_ns
            {
                self.raise(fault::DRIVE_FAULT, u8::MAX, u8::MAX, f64::NAN);
            }
        }
    }

    fn check_ft(&mut self, a: usize, ft: &FtReading) {
        let [fx, fy, fz] = ft.wrench.force_n;
        let [tx, ty, tz] = ft.wrench.torque_nm;
        let f = (fx * fx + fy * fy + fz * fz).sqrt();
        let t = (tx * tx + ty * ty + tz * tz).sqrt();
        if !(f.is_finite() && t.is_finite()) || ft.status & (1 << 31) != 0 {
            self.raise(fault::FT_SENSOR, a as u8, u8::MAX, ft.status as f64);
            return;
        }
        if !self.is_disabled(safety::FORCE_LIMIT) {
            if f > self.p.force_max_n {
                self.raise(fault::FORCE_LIMIT, a as u8, u8::MAX, f);
            }
            if t > self.p.torque_max_nm {
                self.raise(fault::FORCE_LIMIT, a as u8, u8::MAX, t);
            }
        }
        // A sensor that has shown a live counter must keep it moving.
        if ft.sample_counter != self.ft_last_counter[a] {
            if self.cycle > 1 {
                self.ft_alive[a] = true;
            }
            self.ft_frozen[a] = 0;
            self.ft_last_counter[a] = ft.sample_counter;
        } else if self.ft_alive[a] {
            self.ft_frozen[a] += 1;
            if self.ft_frozen[a] >= self.p.ft_stale_cycles {
                self.raise(fault::FT_SENSOR, a as u8, u8::MAX, self.ft_frozen[a] as f64);
            }
        }
    }

    /// The law's joint velocity for arm `a`, before the joint-space safety stages.
    fn servo_arm(
        &mut self,
        a: usize,
        q: &[f64; NUM_JOINTS],
        jac: &nalgebra::Matrix6<f64>,
        bits: &mut u32,
    ) -> [f64; NUM_JOINTS] {
        let shape = self.shape(a);
        let view = ArmView {
            pose: self.pose[a],
            shape,
            camera_from_base: self.camera_from_base[a],
            feature_px: self.feature_stamp_ns.map(|_| self.feature_px[a]),
        };
        let out = self.laws.update(a, &view);
        let (target, clamped) = if self.is_disabled(safety::TARGET_CLAMPED) {
            (
                crate::kinematics::select_axes(&out.target, &shape.reference, shape.mask),
                false,
            )
        } else {
            let (t, clamped) = shape.apply(&out.target);
            // The CNN law keeps its estimates inside the box already: report the clamp for as
            // long as its newest estimate lies outside.
            let estimate_clamped =
                self.laws.active == ServoLaw::Cnn && self.laws.cnn.newest_clamped(a);
            (t, clamped || estimate_clamped)
        };
        if clamped {
            *bits |= safety::TARGET_CLAMPED;
        }
        self.target[a] = target;
        let e = pose_error(&target, &self.pose[a]);
        let mut twist = Vector6::zeros();
        for k in 0..POSE_DIM {
            let g = if self.p.axes_mask & (1 << k) != 0 {
                out.gain
            } else {
                self.p.hold_gain
            };
            twist[k] = g * e[k];
        }
        let Some(sol) = dls_solve(jac, &twist, &self.dls, &mut self.svd_warm[a]) else {
            *bits |= safety::SINGULARITY_HALT;
            return [0.0; NUM_JOINTS];
        };
        let mut qd = sol.qd;
        if sol.condition > self.p.cond_decel
            && self.approaching_singularity(a, q, &qd, sol.condition)
        {
            let s = condition_scale(sol.condition, self.p.cond_decel, self.p.cond_halt);
            *bits |= if s <= 0.0 {
                safety::SINGULARITY_HALT
            } else {
                safety::SINGULARITY_DECEL
            };
            for v in qd.iter_mut() {
                *v *= s;
            }
        }
        qd
    }

    /// MoveIt Servo's test: does a small step along `qd` raise the condition number?
    fn approaching_singularity(
        &self,
        a: usize,
        q: &[f64; NUM_JOINTS],
        qd: &[f64; NUM_JOINTS],
        condition: f64,
    ) -> bool {
        let norm = qd.iter().map(|v| v * v).sum::<f64>().sqrt();
        if norm <= f64::MIN_POSITIVE {
            return false;
        }
        let mut q2 = *q;
        for j in 0..NUM_JOINTS {
            q2[j] += qd[j] / norm * 1e-3;
        }
        // Started from this cycle's decomposition, one step away; the arm's own start stays.
        match condition_number(
            &self.models[a].jacobian(&q2),
            self.p.char_length_m,
            &self.svd_warm[a],
        ) {
            Some(c2) => c2 >= condition,
            None => true,
        }
    }

    /// The joint-space stages; returns their bits. `qd` is the law's velocity (zero when not
    /// servoing) and becomes the command.
    fn limit_arm(&mut self, a: usize, fb: &JointFeedback, qd: &mut [f64; NUM_JOINTS]) -> u32 {
        let mut bits = 0;
        if !qd.iter().all(|v| v.is_finite()) {
            if !self.is_disabled(safety::NON_FINITE_REJECTED) {
                *qd = [0.0; NUM_JOINTS];
            }
            bits |= safety::NON_FINITE_REJECTED;
        }
        if !self.is_disabled(safety::VELOCITY_SCALED)
            && scale_to_velocity_limits(qd, &self.p.qd_max)
        {
            bits |= safety::VELOCITY_SCALED;
        }
        if !self.is_disabled(safety::JOINT_LIMIT_HALT) {
            // Brake at half the acceleration limit: the jerk-limited ramp needs the rest.
            let mut brake = self.p.qdd_max;
            for b in brake.iter_mut() {
                *b *= 0.5;
            }
            if guard_joint_limits(
                &fb.q_rad,
                qd,
                &self.p.joint_limits[a],
                self.p.joint_margin_rad,
                &brake,
                self.dt,
            ) {
                bits |= safety::JOINT_LIMIT_HALT;
            }
        }
        if fb.state != DriveState::Enabled {
            self.limiter[a].reset();
            *qd = [0.0; NUM_JOINTS];
            return bits;
        }
        if self.is_disabled(safety::ACCEL_LIMITED) {
            return bits;
        }
        let (v, f) = self.limiter[a].step(
            qd,
            &fb.q_rad,
            &self.p.joint_limits[a],
            &self.p.qd_max,
            &self.p.qdd_max,
            &self.p.qddd_max,
            self.dt,
        );
        if f.accel_limited {
            bits |= safety::ACCEL_LIMITED;
        }
        if f.jerk_limited {
            bits |= safety::JERK_LIMITED;
        }
        if f.clamped {
            bits |= safety::JOINT_LIMIT_HALT;
        }
        *qd = v;
        bits
    }

    fn after_fault_and_shutdown(&mut self) {
        let at_rest = self.limiter[self.arms()]
            .iter()
            .all(|l| l.at_rest(REST_EPS));
        if self.mode == ControllerMode::Fault && !self.disabled_after_fault {
            let waited = self.now_ns.saturating_sub(self.fault_since_ns) >= FAULT_DISABLE_NS;
            if at_rest || waited {
                self.request_power(PowerRequest::Disable);
                self.disabled_after_fault = true;
                self.drives_up = false;
                self.enable_requested_ns = None;
            }
        }
        if self.shutdown && !self.shutdown_complete && at_rest {
            if self.mode != ControllerMode::Idle && self.mode != ControllerMode::Fault {
                self.mode = ControllerMode::Idle;
            }
            self.request_power(PowerRequest::Disable);
            self.shutdown_complete = true;
        }
    }

    fn publish(&mut self, inputs: &CycleInputs, bits: u32) {
        self.out.power = self.pending_power;
        self.pending_power = [None; MAX_ARMS];
        self.out.shutdown_complete = self.shutdown_complete;
        let st = &mut self.out.state;
        st.schema_version = SCHEMA_VERSION;
        st.mode = self.mode as u8;
        st.arm_count = self.p.arm_count as u8;
        st.seq = self.cycle;
        st.stamp_ns = self.now_ns;
        for a in 0..self.p.arm_count {
            let i = &inputs.arms[a];
            let s = &mut st.arms[a];
            s.q_rad = i.joints.q_rad;
            s.qd_rad_s = i.joints.qd_rad_s;
            s.qd_cmd_rad_s = self.out.qd_cmd[a];
            s.ee_pose = ipc_types::Pose::from_array(self.pose[a]);
            s.target_pose = ipc_types::Pose::from_array(self.target[a]);
            s.wrench = i.ft.wrench;
            s.ft_status = i.ft.status;
            s.drive_state = i.joints.state as u8;
        }
        let s = &mut self.out.status;
        s.schema_version = SCHEMA_VERSION;
        s.mode = self.mode as u8;
        s.law = self.laws.active as u8;
        s.seq = self.cycle;
        s.stamp_ns = self.now_ns;
        s.fault_bits = self.fault_bits;
        s.safety_bits = bits;
        s.cycles = self.cycle;
        s.consecutive_overruns = inputs.consecutive_overruns;
        s.correction_age_ns = match self.correction_image_ns {
            Some(t) => self.now_ns.saturating_sub(t),
            None => u64::MAX,
        };
        s.correction_seq = self.correction_seq;
        s.corrections_received = self.corrections_received;
    }
}
