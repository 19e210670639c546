//! The message contract between the vservo processes.
//!
//! Every type here crosses a process boundary through iceoryx2 shared memory, so each one is
//! `#[repr(C)]`, made of fixed-size fields only, carries an explicit iceoryx2 type name, and has a
//! compile-time size assertion: a layout change that is not also a [`SCHEMA_VERSION`] bump fails
//! the build instead of corrupting a peer's memory.
//!
//! Enumerations travel as plain integers (`u8`/`u32` codes) and are decoded with `from_code`,
//! because a foreign process can write any bit pattern into shared memory and a Rust `enum` with
//! an invalid discriminant is undefined behaviour.
//!
//! Units are in the field names (`_m`, `_rad`, `_rad_s`, `_n`, `_nm`, `_ns`). Stamps are
//! nanoseconds of `CLOCK_MONOTONIC` in real time, or of the simulated clock in lockstep runs.
//!
//! # Features
//! - `node` (off by default): pulls in iceoryx2 and adds [`node`], the one place that opens the
//!   services with the QoS in [`services`], so that no two processes can disagree on them.
//!
//! # Example
//! ```
//! use ipc_types::{RobotState, SCHEMA_VERSION};
//! let state = RobotState::new(7, 1_000_000);
//! assert_eq!(state.schema_version, SCHEMA_VERSION);
//! assert_eq!(state.seq, 7);
//! ```
#![no_std]
#![cfg_attr(not(test), deny(clippy::unwrap_used))]

#[cfg(feature = "node")]
extern crate std;

pub mod bus;
pub mod histogram;
pub mod image;
pub mod services;

#[cfg(feature = "node")]
pub mod node;

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// Version of this message contract. Bump it with every change of any type's layout or meaning
/// (2: [`ImageFeatures`] added; 3: the arm count in [`RobotState`] and in the sim bus's
/// [`bus::BusOutputs`] / [`bus::BusInputs`], [`RejectReason::Unsupported`]).
/// Each service carries it as the attribute [`services::SCHEMA_ATTRIBUTE`]; a peer with another
/// version is refused at service open.
pub const SCHEMA_VERSION: u32 = 3;

/// Most arms a cell may have: every per-arm array of the contract has this many slots, of which
/// the first `arm_count` (the controller's configuration, 1..=`MAX_ARMS`) are in use; the others
/// stay zero.
pub const MAX_ARMS: usize = 2;
/// Arms the CNN law's model estimates from one image (the DEFINET cell's two): a
/// [`PoseCorrection`] is meaningful only for a cell of this many arms.
pub const CNN_ARMS: usize = 2;
/// Joints per arm.
pub const NUM_JOINTS: usize = 6;
/// Components of a pose or twist: x, y, z, rx, ry, rz.
pub const POSE_DIM: usize = 6;

/// A Cartesian pose: position in metres and orientation as fixed-axis angles in radians,
/// `R = Rz(rz) * Ry(ry) * Rx(rx)` (the paper's `(rx, ry, rz)` convention).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::Pose")]
pub struct Pose {
    pub pos_m: [f64; 3],
    pub rot_rad: [f64; 3],
}

impl Pose {
    /// The pose as `[x, y, z, rx, ry, rz]`.
    pub fn to_array(&self) -> [f64; POSE_DIM] {
        let [x, y, z] = self.pos_m;
        let [rx, ry, rz] = self.rot_rad;
        [x, y, z, rx, ry, rz]
    }

    /// The pose from `[x, y, z, rx, ry, rz]`.
    pub fn from_array(a: [f64; POSE_DIM]) -> Self {
        Self {
            pos_m: [a[0], a[1], a[2]],
            rot_rad: [a[3], a[4], a[5]],
        }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// A force/torque reading, in the frame named where it is used.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::Wrench")]
pub struct Wrench {
    pub force_n: [f64; 3],
    pub torque_nm: [f64; 3],
}

impl Wrench {
    /// The wrench as `[fx, fy, fz, tx, ty, tz]`.
    pub fn to_array(&self) -> [f64; 6] {
        let [fx, fy, fz] = self.force_n;
        let [tx, ty, tz] = self.torque_nm;
        [fx, fy, fz, tx, ty, tz]
    }

    /// The wrench from `[fx, fy, fz, tx, ty, tz]`.
    pub fn from_array(a: [f64; 6]) -> Self {
        Self {
            force_n: [a[0], a[1], a[2]],
            torque_nm: [a[3], a[4], a[5]],
        }
    }
}

/// CiA 402-like power state of a drive group, as the controller sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum DriveState {
    Disabled = 0,
    Enabled = 1,
    Fault = 2,
    QuickStop = 3,
}

impl DriveState {
    /// Decodes a wire code; `None` for a code no version of this contract defines.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0 => Self::Disabled,
            1 => Self::Enabled,
            2 => Self::Fault,
            3 => Self::QuickStop,
            _ => return None,
        })
    }
}

/// The state of one arm in one control cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::ArmState")]
pub struct ArmState {
    /// Measured joint positions.
    pub q_rad: [f64; NUM_JOINTS],
    /// Measured joint velocities.
    pub qd_rad_s: [f64; NUM_JOINTS],
    /// Joint velocities commanded this cycle, after the safety pipeline.
    pub qd_cmd_rad_s: [f64; NUM_JOINTS],
    /// End-effector (flange) pose in this arm's base frame, from forward kinematics.
    pub ee_pose: Pose,
    /// Servo target r* in this arm's base frame (equal to `ee_pose` when not servoing).
    pub target_pose: Pose,
    /// Bias-compensated force/torque in the sensor frame.
    pub wrench: Wrench,
    /// Sensor status word (bit 31: any error).
    pub ft_status: u32,
    /// [`DriveState`] code of the arm's drive group.
    pub drive_state: u8,
    pub _reserved: [u8; 3],
}

/// Published by rt-controller every cycle.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::RobotState")]
pub struct RobotState {
    pub schema_version: u32,
    /// [`ControllerMode`] code.
    pub mode: u8,
    /// Arms the controller drives: `arms[..arm_count]` are meaningful.
    pub arm_count: u8,
    pub _reserved: [u8; 2],
    /// Cycle counter, +1 every cycle (gaps mean skipped cycles).
    pub seq: u64,
    /// Time of the HAL read this state comes from.
    pub stamp_ns: u64,
    pub arms: [ArmState; MAX_ARMS],
}

impl RobotState {
    /// A zeroed state with the current schema version.
    pub fn new(seq: u64, stamp_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            mode: ControllerMode::Idle as u8,
            arm_count: MAX_ARMS as u8,
            _reserved: [0; 2],
            seq,
            stamp_ns,
            arms: [ArmState::default(); MAX_ARMS],
        }
    }
}

/// Bit of [`PoseCorrection::axes_mask`] for each pose component.
pub mod axis {
    pub const X: u8 = 1 << 0;
    pub const Y: u8 = 1 << 1;
    pub const Z: u8 = 1 << 2;
    pub const RX: u8 = 1 << 3;
    pub const RY: u8 = 1 << 4;
    pub const RZ: u8 = 1 << 5;
    /// The paper's servoed axes: x, y and rotation about z.
    pub const PAPER: u8 = X | Y | RZ;
}

/// Published by perception once per processed frame: how far each arm is from its target.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::PoseCorrection")]
pub struct PoseCorrection {
    pub schema_version: u32,
    /// Non-zero when the whole correction may be used. A correction with `valid == 0` is
    /// published so that consumers see perception alive, but must never reach a drive.
    pub valid: u8,
    /// Which components of `delta` are meaningful ([`axis`] bits).
    pub axes_mask: u8,
    pub _reserved: [u8; 2],
    /// Correction counter.
    pub seq: u64,
    /// Sequence number of the camera frame this correction was computed from.
    pub image_seq: u64,
    /// Capture time of that frame: the correction refers to the arm poses at this instant.
    pub image_stamp_ns: u64,
    /// Time of publication.
    pub publish_stamp_ns: u64,
    /// Wall time the inference took.
    pub inference_ns: u64,
    /// Identifies the model that produced this (FNV-1a of the model files).
    pub model_id: u64,
    /// Per arm r* - r, in the arm's base frame: `[dx_m, dy_m, dz_m, drx_rad, dry_rad, drz_rad]`.
    pub delta: [[f64; POSE_DIM]; MAX_ARMS],
}

impl PoseCorrection {
    /// An invalid, zeroed correction with the current schema version.
    pub fn new(seq: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            valid: 0,
            axes_mask: axis::PAPER,
            _reserved: [0; 2],
            seq,
            image_seq: 0,
            image_stamp_ns: 0,
            publish_stamp_ns: 0,
            inference_ns: 0,
            model_id: 0,
            delta: [[0.0; POSE_DIM]; MAX_ARMS],
        }
    }
}

/// Published by perception once per processed frame beside the correction: each arm's image
/// point feature for IBVS (seed 003's centroid feature), the centroid of the disc the end
/// effector shows the camera, px (u right, v down, pixel centres at half-integers).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::ImageFeatures")]
pub struct ImageFeatures {
    pub schema_version: u32,
    /// Per arm non-zero when its feature was found in this frame; a feature not found must
    /// never be servoed on.
    pub found: [u8; MAX_ARMS],
    pub _reserved: [u8; 2],
    /// Feature counter.
    pub seq: u64,
    /// Sequence number and capture time of the camera frame the features come from.
    pub image_seq: u64,
    pub image_stamp_ns: u64,
    /// Per arm `[u, v]`, px.
    pub points_px: [[f64; 2]; MAX_ARMS],
    /// Per arm the pixels the feature's blob covers (how much of the disc was seen).
    pub area_px: [u32; MAX_ARMS],
}

impl ImageFeatures {
    /// Features of no arm found, with the current schema version.
    pub fn new(seq: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            found: [0; MAX_ARMS],
            _reserved: [0; 2],
            seq,
            image_seq: 0,
            image_stamp_ns: 0,
            points_px: [[0.0; 2]; MAX_ARMS],
            area_px: [0; MAX_ARMS],
        }
    }

    /// The points of the first `arms` arms when each of them was found and is finite (the
    /// slots beyond them are left as they are).
    pub fn of_arms(&self, arms: usize) -> Option<[[f64; 2]; MAX_ARMS]> {
        let n = arms.min(MAX_ARMS);
        let ok = self.found[..n].iter().all(|f| *f != 0)
            && self.points_px[..n].iter().flatten().all(|v| v.is_finite());
        ok.then_some(self.points_px)
    }
}

/// Pixel encoding of a camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Encoding {
    /// One byte per pixel, 0 = black.
    Mono8 = 1,
}

impl Encoding {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Mono8),
            _ => None,
        }
    }
}

/// User header of a camera frame; the pixels follow as the `[u8]` payload of the sample.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::FrameHeader")]
pub struct FrameHeader {
    pub schema_version: u32,
    pub width: u32,
    pub height: u32,
    /// Bytes per row in the payload (>= width * bytes per pixel).
    pub stride: u32,
    /// [`Encoding`] code.
    pub encoding: u32,
    pub _reserved: u32,
    pub seq: u64,
    /// Mid-exposure capture time.
    pub stamp_ns: u64,
}

impl FrameHeader {
    /// A Mono8 header for a `width` x `height` frame with tight rows.
    pub fn mono8(width: u32, height: u32, seq: u64, stamp_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            width,
            height,
            stride: width,
            encoding: Encoding::Mono8 as u32,
            _reserved: 0,
            seq,
            stamp_ns,
        }
    }

    /// Payload bytes this header describes.
    pub fn payload_len(&self) -> usize {
        self.stride as usize * self.height as usize
    }
}

impl Default for FrameHeader {
    fn default() -> Self {
        Self::mono8(0, 0, 0, 0)
    }
}

/// Mode of the controller's state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ControllerMode {
    /// Drives disabled.
    Idle = 0,
    /// Drives enabled, holding position, no servo law active.
    Enabled = 1,
    /// A servo law drives the arms.
    Servoing = 2,
    /// Servoing was paused (stale input, operator stop): arms brought to rest and held.
    Holding = 3,
    /// A fault stopped the arms; needs a reset.
    Fault = 4,
}

impl ControllerMode {
    /// Decodes a wire code.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0 => Self::Idle,
            1 => Self::Enabled,
            2 => Self::Servoing,
            3 => Self::Holding,
            4 => Self::Fault,
            _ => return None,
        })
    }

    /// Lower-case name for logs and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Enabled => "enabled",
            Self::Servoing => "servoing",
            Self::Holding => "holding",
            Self::Fault => "fault",
        }
    }
}

/// Bits of [`ControllerStatus::fault_bits`]: why the controller is in (or went through) fault.
pub mod fault {
    pub const DRIVE_FAULT: u32 = 1 << 0;
    pub const FORCE_LIMIT: u32 = 1 << 1;
    pub const OVERRUNS: u32 = 1 << 2;
    pub const HAL_ERROR: u32 = 1 << 3;
    pub const FT_SENSOR: u32 = 1 << 4;
    pub const NON_FINITE_STATE: u32 = 1 << 5;
    pub const JOINT_LIMIT: u32 = 1 << 6;
}

/// Bits of [`ControllerStatus::safety_bits`]: which safety stages acted in the last cycle.
pub mod safety {
    pub const NON_FINITE_REJECTED: u32 = 1 << 0;
    pub const TARGET_CLAMPED: u32 = 1 << 1;
    pub const VELOCITY_SCALED: u32 = 1 << 2;
    pub const ACCEL_LIMITED: u32 = 1 << 3;
    pub const JERK_LIMITED: u32 = 1 << 4;
    pub const JOINT_LIMIT_HALT: u32 = 1 << 5;
    pub const FORCE_LIMIT: u32 = 1 << 6;
    pub const STALE_CORRECTION: u32 = 1 << 7;
    pub const SINGULARITY_DECEL: u32 = 1 << 8;
    pub const SINGULARITY_HALT: u32 = 1 << 9;
}

/// Percentiles of a latency histogram, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::LatencySummary")]
pub struct LatencySummary {
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub p999_ns: u64,
    pub max_ns: u64,
}

/// Published by rt-controller at a low rate (and on every mode change).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::ControllerStatus")]
pub struct ControllerStatus {
    pub schema_version: u32,
    /// [`ControllerMode`] code.
    pub mode: u8,
    /// [`ServoLaw`] code of the active (or last) law.
    pub law: u8,
    pub _reserved: [u8; 2],
    pub seq: u64,
    pub stamp_ns: u64,
    /// [`fault`] bits latched since the last reset.
    pub fault_bits: u32,
    /// [`safety`] bits of the last cycle.
    pub safety_bits: u32,
    pub cycles: u64,
    pub overruns: u64,
    pub consecutive_overruns: u32,
    pub _reserved2: u32,
    /// Age of the newest accepted correction at the last cycle (`u64::MAX`: none yet).
    pub correction_age_ns: u64,
    /// Sequence number of the newest correction received (valid or not).
    pub correction_seq: u64,
    /// Corrections received since start-up (valid or not).
    pub corrections_received: u64,
    pub wake_latency: LatencySummary,
    pub compute: LatencySummary,
}

impl ControllerStatus {
    /// A zeroed status with the current schema version.
    pub fn new(seq: u64, stamp_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            mode: ControllerMode::Idle as u8,
            law: ServoLaw::Cnn as u8,
            _reserved: [0; 2],
            seq,
            stamp_ns,
            fault_bits: 0,
            safety_bits: 0,
            cycles: 0,
            overruns: 0,
            consecutive_overruns: 0,
            _reserved2: 0,
            correction_age_ns: u64::MAX,
            correction_seq: 0,
            corrections_received: 0,
            wake_latency: LatencySummary::default(),
            compute: LatencySummary::default(),
        }
    }
}

/// Servo law selectable per run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ServoLaw {
    /// Paper eq. 2 on [`PoseCorrection`]s from the CNN.
    Cnn = 0,
    /// Position-based: P-law toward staged pose targets (seed 002).
    Pbvs = 1,
    /// Image-based: image-Jacobian pseudo-inverse on a point feature (seed 003).
    Ibvs = 2,
}

impl ServoLaw {
    /// Decodes a wire code.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0 => Self::Cnn,
            1 => Self::Pbvs,
            2 => Self::Ibvs,
            _ => return None,
        })
    }
}

/// What an operator asks of a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandKind {
    /// Report state, change nothing.
    Ping = 0,
    /// Enable the drives and hold position (idle -> enabled).
    Arm = 1,
    /// Disable the drives (enabled/holding -> idle).
    Disarm = 2,
    /// Perception: the next frame becomes the servo target.
    CaptureTarget = 3,
    /// Start servoing with [`OperatorCommand::law`] (enabled/holding -> servoing).
    Servo = 4,
    /// Bring the arms to rest and hold (servoing -> holding).
    Stop = 5,
    /// Clear a fault (fault -> idle).
    Reset = 6,
    /// Stop the process after bringing the arms to rest.
    Shutdown = 7,
}

impl CommandKind {
    /// Decodes a wire code.
    pub fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => Self::Ping,
            1 => Self::Arm,
            2 => Self::Disarm,
            3 => Self::CaptureTarget,
            4 => Self::Servo,
            5 => Self::Stop,
            6 => Self::Reset,
            7 => Self::Shutdown,
            _ => return None,
        })
    }
}

/// Request of the operator command service.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::OperatorCommand")]
pub struct OperatorCommand {
    pub schema_version: u32,
    /// [`CommandKind`] code.
    pub kind: u32,
    /// [`ServoLaw`] code for [`CommandKind::Servo`].
    pub law: u8,
    pub _reserved: [u8; 7],
    pub seq: u64,
    /// PBVS goal pose per arm, in the arm's base frame (used by `Servo` with `Pbvs`).
    pub goal: [Pose; MAX_ARMS],
}

impl OperatorCommand {
    /// A command of `kind` with the current schema version.
    pub fn new(kind: CommandKind, seq: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            kind: kind as u32,
            law: ServoLaw::Cnn as u8,
            _reserved: [0; 7],
            seq,
            goal: [Pose::default(); MAX_ARMS],
        }
    }
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RejectReason {
    None = 0,
    /// The command does not apply in the current mode.
    WrongMode = 1,
    /// An unknown command or law code.
    UnknownCode = 2,
    /// The message was built with another schema version.
    SchemaMismatch = 3,
    /// A goal outside the configured task space or not finite.
    BadArgument = 4,
    /// The process cannot do this now (no target captured, no frames yet, a drive reports
    /// Fault: reset it first).
    NotReady = 5,
    /// The command cannot run on this cell at all (the CNN law on a cell whose arm count is
    /// not its model's).
    Unsupported = 6,
}

/// Response of the operator command service.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::CommandReply")]
pub struct CommandReply {
    pub schema_version: u32,
    pub accepted: u8,
    /// [`ControllerMode`] code after the command (perception reports 0).
    pub mode: u8,
    pub _reserved: [u8; 2],
    /// [`RejectReason`] code.
    pub reason: u32,
    pub _reserved2: u32,
    /// Sequence number of the command this answers.
    pub seq: u64,
    /// [`fault`] bits at the time of the reply.
    pub fault_bits: u32,
    pub _reserved3: u32,
}

impl CommandReply {
    /// A reply to command `seq`.
    pub fn new(seq: u64, accepted: bool, mode: u8, reason: RejectReason) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            accepted: accepted as u8,
            mode,
            _reserved: [0; 2],
            reason: reason as u32,
            _reserved2: 0,
            seq,
            fault_bits: 0,
            _reserved3: 0,
        }
    }
}

/// Published by the simulated world only: the ground truth that no real cell has, for the
/// demo's report, the oracle baseline and the benchmarks. Never read by the controller.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::SimTruth")]
pub struct SimTruth {
    pub schema_version: u32,
    pub _reserved: u32,
    pub seq: u64,
    /// Simulated time of this truth (the bus clock).
    pub stamp_ns: u64,
    /// True flange pose of each arm in its base frame (from the true, unquantised joints).
    pub flange_pose_base: [Pose; MAX_ARMS],
    /// Highest point of the fabric above the table.
    pub max_height_m: f64,
    /// Force of the fabric on each pad, cell frame.
    pub pad_force_cell_n: [[f64; 3]; MAX_ARMS],
}

impl SimTruth {
    /// A zeroed truth with the current schema version.
    pub fn new(seq: u64, stamp_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            _reserved: 0,
            seq,
            stamp_ns,
            flange_pose_base: [Pose::default(); MAX_ARMS],
            max_height_m: 0.0,
            pad_force_cell_n: [[0.0; 3]; MAX_ARMS],
        }
    }
}

/// Fails the build when a type's size changes: bump [`SCHEMA_VERSION`] and the number together.
macro_rules! assert_size {
    ($t:ty, $n:expr) => {
        const _: () = assert!(
            core::mem::size_of::<$t>() == $n,
            "layout changed: bump SCHEMA_VERSION"
        );
    };
}

assert_size!(Pose, 48);
assert_size!(Wrench, 48);
assert_size!(ArmState, 3 * 48 + 3 * 48 + 8);
assert_size!(RobotState, 24 + 2 * 296);
assert_size!(PoseCorrection, 56 + 96);
assert_size!(ImageFeatures, 32 + 32 + 8);
assert_size!(FrameHeader, 40);
assert_size!(LatencySummary, 32);
assert_size!(ControllerStatus, 80 + 64);
assert_size!(OperatorCommand, 24 + 96);
assert_size!(CommandReply, 32);
assert_size!(SimTruth, 24 + 96 + 8 + 48);
assert_size!(bus::DriveOutput, 16);
assert_size!(bus::DriveInput, 24);
assert_size!(bus::FtInput, 56);
assert_size!(bus::BusOutputs, 24 + 192 + 8);
assert_size!(bus::BusInputs, 24 + 288 + 112);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_features_give_points_only_when_each_arm_in_use_was_found_and_finite() {
        let mut f = ImageFeatures::new(1);
        assert_eq!(f.of_arms(2), None);
        f.found = [1, 1];
        f.points_px = [[171.75, 240.0], [468.2, 240.0]];
        assert_eq!(f.of_arms(2), Some(f.points_px));
        f.found[1] = 0;
        assert_eq!(f.of_arms(2), None, "arm B not found");
        assert_eq!(
            f.of_arms(1),
            Some(f.points_px),
            "a one-arm cell has no arm B"
        );
        f.found[1] = 1;
        f.points_px[1][1] = f64::NAN;
        assert!(f.of_arms(1).is_some(), "arm B's slot is not read");
        f.points_px[0][1] = f64::NAN;
        assert_eq!(f.of_arms(1), None, "a NaN point");
    }

    #[test]
    fn codes_round_trip() {
        for m in [
            ControllerMode::Idle,
            ControllerMode::Enabled,
            ControllerMode::Servoing,
            ControllerMode::Holding,
            ControllerMode::Fault,
        ] {
            assert_eq!(ControllerMode::from_code(m as u8), Some(m));
        }
        assert_eq!(ControllerMode::from_code(200), None);
        for k in 0..8 {
            assert_eq!(CommandKind::from_code(k).map(|c| c as u32), Some(k));
        }
        assert_eq!(CommandKind::from_code(8), None);
        for l in 0..3 {
            assert_eq!(ServoLaw::from_code(l).map(|c| c as u8), Some(l));
        }
        for d in 0..4 {
            assert_eq!(DriveState::from_code(d).map(|c| c as u8), Some(d));
        }
        assert_eq!(Encoding::from_code(1), Some(Encoding::Mono8));
        assert_eq!(Encoding::from_code(0), None);
    }

    #[test]
    fn pose_array_round_trip() {
        let a = [1.0, -2.0, 3.5, 0.1, -0.2, 3.0];
        assert_eq!(Pose::from_array(a).to_array(), a);
        let w = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        assert_eq!(Wrench::from_array(w).to_array(), w);
        assert!(!Pose::from_array([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]).is_finite());
    }

    #[test]
    fn frame_payload_len_uses_stride() {
        let mut h = FrameHeader::mono8(640, 480, 1, 2);
        assert_eq!(h.payload_len(), 640 * 480);
        h.stride = 704;
        assert_eq!(h.payload_len(), 704 * 480);
    }
}
