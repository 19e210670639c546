//! The controller's TOML configuration, validated entirely before any drive is enabled.
//!
//! [`Config::load`] reads a file, [`Config::parse`] a string. Both reject, with an error that
//! names the file, the key path, the value and what was expected:
//! - an unknown key (every table is `deny_unknown_fields`),
//! - a missing required field or a value of the wrong type,
//! - a value out of its accepted range,
//! - an inconsistent pair (a decelerate threshold not below the halt threshold, a stale
//!   timeout longer than the pose history covers, a HAL backend without its settings section).
//!
//! The file is in human units (mm, deg, ms); [`Config::params`] turns a validated config into
//! [`Params`], the SI, fixed-size form the hard loop consumes.
//!
//! # Example
//! ```
//! let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/sim.toml"))?;
//! let config = rt_controller::config::Config::parse(&text, "config/sim.toml")?;
//! assert_eq!(config.rate_hz, 1000);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use ipc_types::{CNN_ARMS, MAX_ARMS, NUM_JOINTS, POSE_DIM, ServoLaw, axis};
use serde::Deserialize;

use crate::history::HISTORY_CAPACITY;
use hal::kinematics::{ArmModel, CELL_TOOL_Z_M, VS068_ACC_MAX_RAD_S2};
use hal::robot::{ContinuousLimit, LoadOptions, RobotDescription, UrdfError};

/// A configuration mistake, with everything a person needs to fix it.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, unknown key, missing field or wrong type.
    #[error("{file}: key `{path}`: {message}")]
    Parse {
        file: String,
        /// Dotted key path (`limits.force_n`, `arms[1].name`); `.` for the document root.
        path: String,
        message: String,
    },
    /// A value outside its accepted range.
    #[error("{file}: key `{path}` = {value}: out of range, expected {expected}")]
    OutOfRange {
        file: String,
        path: String,
        value: String,
        expected: String,
    },
    /// Two values that cannot hold together.
    #[error("{file}: key `{path}` = {value} is inconsistent with {other}: {expected}")]
    Inconsistent {
        file: String,
        path: String,
        value: String,
        /// The other key and its value.
        other: String,
        expected: String,
    },
    /// An arm's URDF could not give the chain the configuration asks for, or the
    /// configuration widens one of its limits.
    #[error("{file}: key `{path}`: {source}")]
    Robot {
        file: String,
        path: String,
        #[source]
        source: Box<UrdfError>,
    },
}

fn default_rate_hz() -> u32 {
    1000
}
fn default_law() -> LawName {
    LawName::Cnn
}
fn default_active_axes() -> Vec<AxisName> {
    vec![AxisName::X, AxisName::Y, AxisName::Rz]
}

/// The whole configuration file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Control rate, 125..=4000 Hz.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: u32,
    /// Law used when a run does not name one (`rt-controller --servo`).
    #[serde(default = "default_law")]
    pub default_law: LawName,
    /// Servoed axes; the others are held at the reference pose. Default x, y, rz.
    #[serde(default = "default_active_axes")]
    pub active_axes: Vec<AxisName>,
    /// Exactly two arms, A then B.
    pub arms: Vec<ArmConfig>,
    #[serde(default)]
    pub gains: Gains,
    pub limits: Limits,
    #[serde(default)]
    pub task_space: TaskSpace,
    #[serde(default)]
    pub timeouts: Timeouts,
    #[serde(default)]
    pub singularity: Singularity,
    #[serde(default)]
    pub dls: Dls,
    #[serde(default)]
    pub camera: CameraConfig,
    #[serde(default)]
    pub rt: RtConfig,
    pub hal: HalConfig,
    /// The arms' models, built from their descriptions by [`Config::parse`].
    #[serde(skip)]
    models: Vec<ArmModel>,
}

/// A servo law by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LawName {
    Cnn,
    Pbvs,
    Ibvs,
}

impl From<LawName> for ServoLaw {
    fn from(l: LawName) -> Self {
        match l {
            LawName::Cnn => ServoLaw::Cnn,
            LawName::Pbvs => ServoLaw::Pbvs,
            LawName::Ibvs => ServoLaw::Ibvs,
        }
    }
}

/// A pose component by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AxisName {
    X,
    Y,
    Z,
    Rx,
    Ry,
    Rz,
}

impl AxisName {
    /// The [`ipc_types::axis`] bit.
    pub fn bit(self) -> u8 {
        match self {
            AxisName::X => axis::X,
            AxisName::Y => axis::Y,
            AxisName::Z => axis::Z,
            AxisName::Rx => axis::RX,
            AxisName::Ry => axis::RY,
            AxisName::Rz => axis::RZ,
        }
    }
}

/// A pose in human units: mm and fixed-axis degrees `R = Rz * Ry * Rx`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseMmDeg {
    pub pos_mm: [f64; 3],
    pub rot_deg: [f64; 3],
}

/// Kinematic models an arm may name.
pub const BUILTIN_MODELS: [&str; 1] = ["vs068"];

/// One arm.
///
/// Its kinematics come either from a built-in `model` (`"vs068"`: `hal/robots/vs068.urdf`,
/// base link `base_link`, tip link `flange`, embedded) or from a URDF file: `urdf`,
/// `base_link` and `tip_link`. The URDF's joint limits hold; `joint_limits_deg` and the
/// `limits` section may narrow them, never widen them.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    pub name: String,
    /// A built-in model, one of [`BUILTIN_MODELS`]; absent when `urdf` is given.
    #[serde(default)]
    pub model: Option<String>,
    /// The arm's URDF, relative to the configuration file's folder (or absolute).
    #[serde(default)]
    pub urdf: Option<PathBuf>,
    /// The URDF link the chain starts at: the arm's base frame.
    #[serde(default)]
    pub base_link: Option<String>,
    /// The URDF link the chain ends at (before `tool`).
    #[serde(default)]
    pub tip_link: Option<String>,
    /// The servoed frame in the tip link's frame. Default: the cell's 5 mm tool plate
    /// (`hal::kinematics::CELL_TOOL_Z_M`) on the built-in VS-068, none on a URDF arm.
    #[serde(default)]
    pub tool: Option<PoseMmDeg>,
    /// Position limits of the chain's continuous joints (which URDF leaves unbounded), deg,
    /// `[min, max]` by URDF joint name; every continuous joint on the chain needs one.
    #[serde(default)]
    pub continuous_limits_deg: BTreeMap<String, [f64; 2]>,
    /// Joint limits in deg, `[min, max]` per joint in chain order; default: the model's.
    /// They may narrow the model's limits, never widen them.
    #[serde(default)]
    pub joint_limits_deg: Option<[[f64; 2]; NUM_JOINTS]>,
    /// The arm's base frame in the cell frame (camera and world live there).
    #[serde(default = "identity_pose")]
    pub base_in_cell: PoseMmDeg,
    /// Centre of the task-space box, in the arm's base frame. Absent: the cell's reference
    /// pose of this arm, `hal::kinematics::reference::POSES` (what the simulator is built on).
    #[serde(default)]
    pub reference_pose: Option<PoseMmDeg>,
    /// The F/T sensor's unloaded reading, `[fx, fy, fz]` N and `[tx, ty, tz]` N m, sensor
    /// frame: calibrated with the tool off the table and subtracted from every reading (the
    /// pads press from the first cycle on, so the controller cannot tare at start-up).
    #[serde(default)]
    pub ft_bias: FtBias,
}

/// A calibrated F/T bias.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FtBias {
    pub force_n: [f64; 3],
    pub torque_nm: [f64; 3],
}

fn identity_pose() -> PoseMmDeg {
    PoseMmDeg {
        pos_mm: [0.0; 3],
        rot_deg: [0.0; 3],
    }
}

/// How the CNN law makes its target from the corrections (`gains.cnn_target`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CnnTarget {
    /// Paper eq. 2: each correction sets `r* = r(t_image) + delta`.
    #[default]
    Latest,
    /// The mean of every correction's `r(t_image) + delta` since the servo start: the target
    /// is static, so each correction is one more estimate of it, and an estimate biased by
    /// where the arm stands (near the target, the fabric's memory) is averaged with the others.
    Mean,
}

/// Servo gains.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Gains {
    /// Paper eq. 2 gain on the servoed axes, 1/s.
    pub lambda: f64,
    /// How the CNN law's target follows the corrections.
    pub cnn_target: CnnTarget,
    /// Gain regulating the held axes back to the reference, 1/s.
    pub hold: f64,
    pub pbvs: PbvsGains,
    pub ibvs: IbvsGains,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            lambda: 1.0,
            cnn_target: CnnTarget::Latest,
            hold: 1.0,
            pbvs: PbvsGains::default(),
            ibvs: IbvsGains::default(),
        }
    }
}

/// One PBVS stage (seed 002: pre-grasp then grasp, each with its own gain).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PbvsStage {
    /// P gain, 1/s.
    pub gain: f64,
    /// The stage is reached when the position error is below this, mm.
    pub tolerance_mm: f64,
    /// ... and the rotation error below this, deg.
    pub tolerance_deg: f64,
    /// Stage target = goal + this offset (base frame), mm.
    #[serde(default)]
    pub offset_mm: [f64; 3],
}

/// PBVS stages, at most [`crate::laws::MAX_STAGES`].
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PbvsGains {
    pub stages: Vec<PbvsStage>,
}

impl Default for PbvsGains {
    fn default() -> Self {
        Self {
            stages: vec![
                PbvsStage {
                    gain: 0.3,
                    tolerance_mm: 1.0,
                    tolerance_deg: 1.0,
                    offset_mm: [0.0; 3],
                },
                PbvsStage {
                    gain: 0.8,
                    tolerance_mm: 0.02,
                    tolerance_deg: 0.02,
                    offset_mm: [0.0; 3],
                },
            ],
        }
    }
}

/// IBVS gain (seed 003).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IbvsGains {
    /// Diagonal gain on the (u, v) pixel error, 1/s.
    pub kp: [f64; 2],
    /// Feature error below which the law stops, px.
    pub tolerance_px: f64,
}

impl Default for IbvsGains {
    fn default() -> Self {
        Self {
            kp: [0.04, 0.04],
            tolerance_px: 0.05,
        }
    }
}

/// Motion and load limits.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    pub joint_velocity_rad_s: [f64; NUM_JOINTS],
    pub joint_acceleration_rad_s2: [f64; NUM_JOINTS],
    pub joint_jerk_rad_s3: [f64; NUM_JOINTS],
    /// Commanded motion stops this far before a joint position limit, deg.
    #[serde(default = "default_joint_margin")]
    pub joint_margin_deg: f64,
    /// Norm of the measured force above which the controller faults, N.
    pub force_n: f64,
    /// Norm of the measured torque above which the controller faults, N·m.
    pub torque_nm: f64,
}

fn default_joint_margin() -> f64 {
    2.0
}

/// Half-widths of the task-space box around each arm's reference pose.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskSpace {
    pub x_mm: f64,
    pub y_mm: f64,
    pub z_mm: f64,
    pub rx_deg: f64,
    pub ry_deg: f64,
    pub rz_deg: f64,
}

impl Default for TaskSpace {
    fn default() -> Self {
        Self {
            x_mm: 5.0,
            y_mm: 5.0,
            z_mm: 0.0,
            rx_deg: 0.0,
            ry_deg: 0.0,
            rz_deg: 5.0,
        }
    }
}

/// Timeouts.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timeouts {
    /// A correction whose image is older than this halts the arms smoothly, ms.
    pub stale_correction_ms: f64,
    /// This many overruns in a row bring the arms to a safe stop (fault).
    pub max_consecutive_overruns: u32,
    /// Drives that are not enabled this long after `Arm` fault, ms.
    pub enable_ms: f64,
    /// A force/torque sample counter frozen this many cycles faults.
    pub ft_stale_cycles: u32,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            stale_correction_ms: 100.0,
            max_consecutive_overruns: 10,
            enable_ms: 2000.0,
            ft_stale_cycles: 100,
        }
    }
}

/// Condition-number velocity scaling (MoveIt Servo's defaults).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Singularity {
    pub decelerate_condition: f64,
    pub halt_condition: f64,
    /// Length that makes the translational rows of J commensurate with the rotational ones
    /// before the condition number is taken, m.
    pub characteristic_length_m: f64,
}

impl Default for Singularity {
    fn default() -> Self {
        Self {
            decelerate_condition: 17.0,
            halt_condition: 30.0,
            characteristic_length_m: 0.3,
        }
    }
}

/// Damped least squares.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Dls {
    /// Damping applied when the smallest singular value reaches zero.
    pub damping_max: f64,
    /// Smallest singular value below which damping ramps in.
    pub sigma_threshold: f64,
}

impl Default for Dls {
    fn default() -> Self {
        Self {
            damping_max: 0.05,
            sigma_threshold: 0.04,
        }
    }
}

/// The pinhole camera of the IBVS law: fixed above the table, pose in the cell frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    pub width_px: u32,
    pub height_px: u32,
    /// Camera frame in the cell frame (z along the optical axis).
    pub pose_in_cell: PoseMmDeg,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            fx_px: 600.0,
            fy_px: 600.0,
            cx_px: 320.0,
            cy_px: 240.0,
            width_px: 640,
            height_px: 480,
            pose_in_cell: PoseMmDeg {
                pos_mm: [0.0, 0.0, 800.0],
                rot_deg: [180.0, 0.0, 0.0],
            },
        }
    }
}

/// Real-time settings of the loop thread.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// SCHED_FIFO priority 1..=99; 0 leaves the default scheduler.
    pub sched_fifo_priority: u32,
    /// CPU to pin the loop to; absent: no pinning.
    pub cpu: Option<u32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` after start-up.
    pub mlockall: bool,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            sched_fifo_priority: 80,
            cpu: None,
            mlockall: true,
        }
    }
}

/// HAL backend by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendName {
    Sim,
    Ethercat,
    Canopen,
}

/// The HAL backend and its settings.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HalConfig {
    pub backend: BackendName,
    #[serde(default)]
    pub sim: Option<SimBackend>,
    #[serde(default)]
    pub ethercat: Option<EthercatBackend>,
    #[serde(default)]
    pub canopen: Option<CanopenBackend>,
    /// The F/T sensors on CAN: when present their readings replace the drive bus's.
    #[serde(default)]
    pub can_ft: Option<CanFtBackend>,
}

/// The two force/torque sensors on a CAN bus (ATI's CAN protocol, `hal::can::CanFt` over
/// SocketCAN; the binary needs the `can` feature), read beside any drive backend.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanFtBackend {
    pub interface: String,
    /// Base identifier of each arm's sensor, one per `[[arms]]` table (each answers on
    /// base + 5 and base + 6); absent: 0x100, 0x110, ... in the arms' order.
    #[serde(default)]
    pub base_ids: Option<Vec<u16>>,
    /// Sensor counts per newton and per newton metre (int16 on the wire).
    #[serde(default = "default_can_counts_per_force")]
    pub counts_per_force: f64,
    #[serde(default = "default_can_counts_per_torque")]
    pub counts_per_torque: f64,
    /// How long an exchange waits for the replies after the drive bus's exchange, us.
    #[serde(default = "default_receive_timeout_us")]
    pub receive_timeout_us: f64,
}

fn default_can_counts_per_force() -> f64 {
    hal::can::ati::Scaling::SIM.counts_per_force
}

fn default_can_counts_per_torque() -> f64 {
    hal::can::ati::Scaling::SIM.counts_per_torque
}

impl CanFtBackend {
    /// The `hal::can` configuration of `arms` sensors (checked by [`Config::validate`]).
    pub fn can_ft_config(&self, arms: usize) -> hal::can::CanFtConfig {
        let mut base_ids = [0u16; MAX_ARMS];
        for (a, b) in base_ids.iter_mut().enumerate().take(arms) {
            *b = match &self.base_ids {
                Some(given) => given.get(a).copied().unwrap_or(0),
                None => 0x100 + 0x10 * a as u16,
            };
        }
        hal::can::CanFtConfig {
            arms,
            base_ids,
            scaling: [hal::can::ati::Scaling {
                counts_per_force: self.counts_per_force,
                counts_per_torque: self.counts_per_torque,
            }; MAX_ARMS],
            receive_timeout: std::time::Duration::from_secs_f64(self.receive_timeout_us * 1e-6),
        }
    }
}

/// The simulated cell, stepped in lockstep inside the controller process.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimBackend {
    /// `lockstep`: the world steps inside this process; `bus`: a separate world process on the
    /// iceoryx2 sim bus.
    pub mode: SimMode,
    /// Seed of the simulated world.
    #[serde(default)]
    pub seed: u64,
    /// Initial joint positions per arm (one row per `[[arms]]` table), deg; absent: the
    /// simulator's home.
    #[serde(default)]
    pub initial_q_deg: Option<Vec<[f64; NUM_JOINTS]>>,
    /// `bus` mode: how long the world process may go without new inputs before the cell
    /// counts as lost (then `max_consecutive_overruns` more cycles and the controller faults),
    /// ms. At least one control period.
    #[serde(default = "default_lost_after_ms")]
    pub lost_after_ms: f64,
}

impl SimBackend {
    /// `initial_q_deg` in radians as the simulator takes it (one row per arm; the rows of
    /// arms the cell does not have are zero and never read).
    pub fn initial_q_rad(&self) -> Option<[[f64; NUM_JOINTS]; MAX_ARMS]> {
        self.initial_q_deg.as_ref().map(|rows| {
            let mut q = [[0.0; NUM_JOINTS]; MAX_ARMS];
            for (o, r) in q.iter_mut().zip(rows) {
                *o = r.map(f64::to_radians);
            }
            q
        })
    }
}

fn default_lost_after_ms() -> f64 {
    20.0
}

/// How the simulated cell runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimMode {
    Lockstep,
    Bus,
}

/// EtherCAT master settings (`hal::ethercat::master`, SOEM; the binary needs the `ethercat`
/// feature). Every field but the interface defaults to the simulator's cell.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatBackend {
    pub interface: String,
    /// Slave positions (1-based, wire order) of each arm's six drives, one row per
    /// `[[arms]]` table; absent: 1..=6, 7..=12, ... in the arms' order.
    #[serde(default)]
    pub drive_positions: Option<Vec<[u16; NUM_JOINTS]>>,
    /// Slave positions of the arms' force/torque sensors, one per arm; absent: after the
    /// drives (13 and 14 for two arms, 7 for one).
    #[serde(default)]
    pub ft_positions: Option<Vec<u16>>,
    /// The drives: identity, PDO mapping and start-up SDOs (`[hal.ethercat.drive]`, as
    /// `vservo ethercat esi` prints it); absent: the simulator's drive and `hal`'s layout.
    #[serde(default)]
    pub drive: Option<EthercatDrive>,
    /// `[vendor id, product code]` every sensor must report; absent: the simulator's.
    #[serde(default)]
    pub ft_identity: Option<[u32; 2]>,
    /// Encoder counts per joint revolution (the drives' position and velocity unit).
    #[serde(default = "default_counts_per_rev")]
    pub counts_per_rev: f64,
    /// Sensor counts per newton and per newton metre.
    #[serde(default = "default_ft_counts")]
    pub ft_counts_per_force: f64,
    #[serde(default = "default_ft_counts")]
    pub ft_counts_per_torque: f64,
    /// How long one exchange waits for its frame, us; less than a control period.
    #[serde(default = "default_receive_timeout_us")]
    pub receive_timeout_us: f64,
    /// How often the master reads the slaves' AL states in the loop and brings a slave that
    /// dropped to SAFE-OP back to OP, ms (`hal::ethercat::master`'s supervision); 0: never.
    #[serde(default = "default_state_check_ms")]
    pub state_check_ms: f64,
    /// Distributed clocks: propagation delays, offsets and SYNC0 at the control rate on every
    /// drive with a clock, before SAFE-OP (a drive in a cyclic synchronous mode refuses
    /// SAFE-OP without SYNC0); the sync error is in the exit summary.
    #[serde(default = "default_true")]
    pub distributed_clocks: bool,
}

fn default_true() -> bool {
    true
}

fn default_state_check_ms() -> f64 {
    100.0
}

fn default_counts_per_rev() -> f64 {
    f64::from(1u32 << 20)
}

fn default_ft_counts() -> f64 {
    1.0e6
}

fn default_receive_timeout_us() -> f64 {
    500.0
}

/// `[hal.ethercat.drive]`: what every drive of the line is and carries
/// (`hal::ethercat::profile`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatDrive {
    pub vendor_id: u32,
    pub product_code: u32,
    /// Accepted revisions `[min, max]`, inclusive; absent: any.
    #[serde(default)]
    pub revision: Option<[u32; 2]>,
    /// The RxPDOs (master to drive) assigned to SM2, in order.
    pub rxpdo: Vec<EthercatPdo>,
    /// The TxPDOs (drive to master) assigned to SM3, in order.
    pub txpdo: Vec<EthercatPdo>,
    /// Written in PRE-OP before the mapping, in order, each read back.
    #[serde(default)]
    pub startup_sdos: Vec<EthercatSdo>,
}

/// One PDO of `[hal.ethercat.drive]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatPdo {
    /// Mapping object (0x1600.. or 0x1A00..).
    pub index: u16,
    /// The device fixes this PDO's mapping: assigned and checked, not written.
    #[serde(default)]
    pub fixed: bool,
    /// `"0xIIII:S:BITS"`, `"0xIIII:S"` (a CiA 402 drive object) or `"pad:BITS"`.
    pub entries: Vec<String>,
}

/// One start-up SDO of `[hal.ethercat.drive]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EthercatSdo {
    /// `"0xIIII:S"`.
    pub object: String,
    /// `i8`, `u8`, `i16`, `u16`, `i32`, `u32`, `i64` or `u64`.
    #[serde(rename = "type")]
    pub type_name: String,
    pub value: i64,
}

impl EthercatDrive {
    /// The drive profile, every value checked; errors name the key (`file`'s).
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] naming the key, its value and what was expected.
    pub fn profile(&self, file: &str) -> Result<hal::ethercat::DriveProfile, ConfigError> {
        use hal::canopen::od::PdoMapping;
        use hal::ethercat::profile::{
            ConfiguredPdo, DriveProfile, StartupSdo, parse_entry, parse_object,
        };
        let key = "hal.ethercat.drive";
        let bad = |path: String, value: String, expected: String| ConfigError::OutOfRange {
            file: file.to_owned(),
            path,
            value,
            expected,
        };
        let revisions = match self.revision {
            Some([lo, hi]) if lo > hi => {
                return Err(bad(
                    format!("{key}.revision"),
                    format!("[{lo:#x}, {hi:#x}]"),
                    "[min, max] with min <= max".to_owned(),
                ));
            }
            Some([lo, hi]) => (lo, hi),
            None => (0, u32::MAX),
        };
        let pdos = |name: &str, list: &[EthercatPdo]| -> Result<Vec<ConfiguredPdo>, ConfigError> {
            if list.is_empty() || list.len() > hal::canopen::od::MAX_ASSIGNED {
                return Err(bad(
                    format!("{key}.{name}"),
                    format!("{} PDOs", list.len()),
                    format!("1..={} PDOs", hal::canopen::od::MAX_ASSIGNED),
                ));
            }
            let mut out = Vec::new();
            for (k, p) in list.iter().enumerate() {
                let mut mapping = PdoMapping::default();
                for (n, text) in p.entries.iter().enumerate() {
                    let path = format!("{key}.{name}[{k}].entries[{n}]");
                    let e = parse_entry(text)
                        .map_err(|e| bad(path.clone(), format!("{text:?}"), e.to_string()))?;
                    mapping
                        .push(e)
                        .map_err(|e| bad(path, format!("{text:?}"), e.to_string()))?;
                }
                out.push(ConfiguredPdo {
                    index: p.index,
                    fixed: p.fixed,
                    mapping,
                });
            }
            Ok(out)
        };
        let mut startup = Vec::new();
        for (k, w) in self.startup_sdos.iter().enumerate() {
            let path = format!("{key}.startup_sdos[{k}]");
            let object = parse_object(&w.object).map_err(|e| {
                bad(
                    format!("{path}.object"),
                    format!("{:?}", w.object),
                    e.to_string(),
                )
            })?;
            let sdo = StartupSdo::typed(object, &w.type_name, i128::from(w.value))
                .map_err(|e| bad(path, format!("{} {}", w.type_name, w.value), e.to_string()))?;
            startup.push(sdo);
        }
        let profile = DriveProfile {
            identity: hal::ethercat::SlaveIdentity {
                vendor_id: self.vendor_id,
                product_code: self.product_code,
            },
            revisions,
            rxpdos: pdos("rxpdo", &self.rxpdo)?,
            txpdos: pdos("txpdo", &self.txpdo)?,
            startup,
        };
        profile.codec().map_err(|e| {
            bad(
                format!("{key}.rxpdo / {key}.txpdo"),
                "the mapping".to_owned(),
                format!("a mapping of the controller's CiA 402 objects: {e}"),
            )
        })?;
        Ok(profile)
    }
}

impl EthercatBackend {
    /// The drive profile of the line (`[hal.ethercat.drive]`, or the simulator's).
    ///
    /// # Errors
    /// As [`EthercatDrive::profile`].
    pub fn drive_profile(&self, file: &str) -> Result<hal::ethercat::DriveProfile, ConfigError> {
        match &self.drive {
            Some(d) => d.profile(file),
            None => Ok(hal::ethercat::DriveProfile::sim()),
        }
    }

    /// The drive positions of `arms` arms, defaults filled in (the slots of arms beyond
    /// `arms` stay 0).
    pub fn drive_positions(&self, arms: usize) -> [[u16; NUM_JOINTS]; MAX_ARMS] {
        let mut p = [[0u16; NUM_JOINTS]; MAX_ARMS];
        for (a, arm) in p.iter_mut().enumerate().take(arms) {
            for (j, v) in arm.iter_mut().enumerate() {
                *v = match &self.drive_positions {
                    Some(given) => given.get(a).map_or(0, |row| row[j]),
                    None => (a * NUM_JOINTS + j + 1) as u16,
                };
            }
        }
        p
    }

    /// The sensor positions of `arms` arms, defaults filled in.
    pub fn ft_positions(&self, arms: usize) -> [u16; MAX_ARMS] {
        let n = (arms * NUM_JOINTS) as u16;
        let mut p = [0u16; MAX_ARMS];
        for (a, v) in p.iter_mut().enumerate().take(arms) {
            *v = match &self.ft_positions {
                Some(given) => given.get(a).copied().unwrap_or(0),
                None => n + 1 + a as u16,
            };
        }
        p
    }
}

/// CANopen master settings (implemented by a later issue).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanopenBackend {
    pub interface: String,
    #[serde(default)]
    pub node_ids: Option<Vec<[u8; NUM_JOINTS]>>,
    #[serde(default)]
    pub ft_base_ids: Option<Vec<u16>>,
}

/// Names of the joints' and pose components in key paths.
const POSE_KEYS: [&str; POSE_DIM] = ["x_mm", "y_mm", "z_mm", "rx_deg", "ry_deg", "rz_deg"];

struct Checker<'a> {
    file: &'a str,
}

impl Checker<'_> {
    fn range(&self, path: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
        if v.is_finite() && v >= lo && v <= hi {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange {
                file: self.file.to_owned(),
                path: path.to_owned(),
                value: fmt_f64(v),
                expected: format!("{lo}..={hi}{unit}"),
            })
        }
    }

    /// `lo < v <= hi`.
    fn positive(&self, path: &str, v: f64, hi: f64, unit: &str) -> Result<(), ConfigError> {
        if v.is_finite() && v > 0.0 && v <= hi {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange {
                file: self.file.to_owned(),
                path: path.to_owned(),
                value: fmt_f64(v),
                expected: format!("a value > 0 and <= {hi}{unit}"),
            })
        }
    }

    fn finite(&self, path: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange {
                file: self.file.to_owned(),
                path: path.to_owned(),
                value: fmt_f64(v),
                expected: "a finite number".to_owned(),
            })
        }
    }

    fn inconsistent(
        &self,
        path: &str,
        value: impl fmt::Display,
        other: impl fmt::Display,
        expected: &str,
    ) -> ConfigError {
        ConfigError::Inconsistent {
            file: self.file.to_owned(),
            path: path.to_owned(),
            value: value.to_string(),
            other: other.to_string(),
            expected: expected.to_owned(),
        }
    }
}

fn fmt_f64(v: f64) -> String {
    format!("{v}")
}

impl Config {
    /// Reads and validates `path`.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, the key, the value and what was expected.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            file: file.clone(),
            source,
        })?;
        Self::parse(&text, &file)
    }

    /// Parses and validates `text`; `file` names it in errors.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file, the key, the value and what was expected.
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let de = toml::Deserializer::parse(text).map_err(|e| ConfigError::Parse {
            file: file.to_owned(),
            path: ".".to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let mut config: Config = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            ConfigError::Parse {
                file: file.to_owned(),
                path,
                message: e.into_inner().to_string().trim_end().to_owned(),
            }
        })?;
        config.validate(file)?;
        config.models = config.arm_models(file)?;
        Ok(config)
    }

    /// Checks every range and every pair.
    ///
    /// # Errors
    /// The first mistake found, as a [`ConfigError`].
    pub fn validate(&self, file: &str) -> Result<(), ConfigError> {
        let c = Checker { file };
        if !(125..=4000).contains(&self.rate_hz) {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "rate_hz".to_owned(),
                value: self.rate_hz.to_string(),
                expected: "125..=4000 Hz".to_owned(),
            });
        }
        if self.active_axes.is_empty() {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "active_axes".to_owned(),
                value: "[]".to_owned(),
                expected: "at least one of \"x\", \"y\", \"z\", \"rx\", \"ry\", \"rz\"".to_owned(),
            });
        }
        if self.arms.is_empty() || self.arms.len() > MAX_ARMS {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "arms".to_owned(),
                value: format!("{} [[arms]] tables", self.arms.len()),
                expected: format!("1..={MAX_ARMS} (the build's most arms; arm A first)"),
            });
        }
        for (i, arm) in self.arms.iter().enumerate() {
            self.validate_arm(&c, i, arm)?;
        }
        for (i, arm) in self.arms.iter().enumerate() {
            if let Some(first) = self.arms[..i].iter().position(|o| o.name == arm.name) {
                return Err(c.inconsistent(
                    &format!("arms[{i}].name"),
                    format!("{:?}", arm.name),
                    format!("arms[{first}].name = {:?}", self.arms[first].name),
                    "arm names must differ",
                ));
            }
        }
        if self.default_law == LawName::Cnn && self.arms.len() != CNN_ARMS {
            return Err(c.inconsistent(
                "default_law",
                "\"cnn\"".to_owned(),
                format!("{} [[arms]] tables", self.arms.len()),
                &format!(
                    "the CNN law's model (DEFINET) estimates {CNN_ARMS} arms from one image; \
                     a cell of another arm count servos with \"pbvs\" or \"ibvs\""
                ),
            ));
        }

        let g = &self.gains;
        c.positive("gains.lambda", g.lambda, 20.0, " 1/s")?;
        c.positive("gains.hold", g.hold, 20.0, " 1/s")?;
        if g.pbvs.stages.is_empty() || g.pbvs.stages.len() > crate::laws::MAX_STAGES {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "gains.pbvs.stages".to_owned(),
                value: format!("{} stages", g.pbvs.stages.len()),
                expected: format!("1..={} stages", crate::laws::MAX_STAGES),
            });
        }
        for (i, s) in g.pbvs.stages.iter().enumerate() {
            c.positive(
                &format!("gains.pbvs.stages[{i}].gain"),
                s.gain,
                20.0,
                " 1/s",
            )?;
            c.positive(
                &format!("gains.pbvs.stages[{i}].tolerance_mm"),
                s.tolerance_mm,
                1000.0,
                " mm",
            )?;
            c.positive(
                &format!("gains.pbvs.stages[{i}].tolerance_deg"),
                s.tolerance_deg,
                180.0,
                " deg",
            )?;
            for (k, v) in s.offset_mm.iter().enumerate() {
                c.range(
                    &format!("gains.pbvs.stages[{i}].offset_mm[{k}]"),
                    *v,
                    -1000.0,
                    1000.0,
                    " mm",
                )?;
            }
        }
        for k in 0..2 {
            c.positive(&format!("gains.ibvs.kp[{k}]"), g.ibvs.kp[k], 20.0, " 1/s")?;
        }
        c.positive("gains.ibvs.tolerance_px", g.ibvs.tolerance_px, 100.0, " px")?;

        let l = &self.limits;
        for j in 0..NUM_JOINTS {
            c.positive(
                &format!("limits.joint_velocity_rad_s[{j}]"),
                l.joint_velocity_rad_s[j],
                10.0,
                " rad/s",
            )?;
            c.positive(
                &format!("limits.joint_acceleration_rad_s2[{j}]"),
                l.joint_acceleration_rad_s2[j],
                200.0,
                " rad/s^2",
            )?;
            c.positive(
                &format!("limits.joint_jerk_rad_s3[{j}]"),
                l.joint_jerk_rad_s3[j],
                1.0e5,
                " rad/s^3",
            )?;
        }
        c.range(
            "limits.joint_margin_deg",
            l.joint_margin_deg,
            0.0,
            30.0,
            " deg",
        )?;
        c.positive("limits.force_n", l.force_n, 2000.0, " N")?;
        c.positive("limits.torque_nm", l.torque_nm, 500.0, " N·m")?;

        let t = &self.task_space;
        let half = [t.x_mm, t.y_mm, t.z_mm, t.rx_deg, t.ry_deg, t.rz_deg];
        let half_max = [100.0, 100.0, 100.0, 45.0, 45.0, 45.0];
        for k in 0..POSE_DIM {
            let unit = if k < 3 { " mm" } else { " deg" };
            c.range(
                &format!("task_space.{}", POSE_KEYS[k]),
                half[k],
                0.0,
                half_max[k],
                unit,
            )?;
        }
        let mask = self.axes_mask();
        for (k, a) in [
            AxisName::X,
            AxisName::Y,
            AxisName::Z,
            AxisName::Rx,
            AxisName::Ry,
            AxisName::Rz,
        ]
        .iter()
        .enumerate()
        {
            if mask & a.bit() != 0 && half[k] <= 0.0 {
                return Err(c.inconsistent(
                    &format!("task_space.{}", POSE_KEYS[k]),
                    fmt_f64(half[k]),
                    format!("active_axes containing {a:?}"),
                    "a servoed axis needs a task-space half-width > 0",
                ));
            }
        }

        let tm = &self.timeouts;
        c.positive(
            "timeouts.stale_correction_ms",
            tm.stale_correction_ms,
            1000.0,
            " ms",
        )?;
        let covered_ms = HISTORY_CAPACITY as f64 * 1000.0 / self.rate_hz as f64;
        if tm.stale_correction_ms > covered_ms {
            return Err(c.inconsistent(
                "timeouts.stale_correction_ms",
                fmt_f64(tm.stale_correction_ms),
                format!("rate_hz = {}", self.rate_hz),
                &format!(
                    "the pose history holds {HISTORY_CAPACITY} cycles = {covered_ms} ms at this rate; \
                     lower the timeout or the rate"
                ),
            ));
        }
        if !(1..=1000).contains(&tm.max_consecutive_overruns) {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "timeouts.max_consecutive_overruns".to_owned(),
                value: tm.max_consecutive_overruns.to_string(),
                expected: "1..=1000".to_owned(),
            });
        }
        c.positive("timeouts.enable_ms", tm.enable_ms, 60_000.0, " ms")?;
        if !(2..=100_000).contains(&tm.ft_stale_cycles) {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "timeouts.ft_stale_cycles".to_owned(),
                value: tm.ft_stale_cycles.to_string(),
                expected: "2..=100000".to_owned(),
            });
        }

        let s = &self.singularity;
        c.range(
            "singularity.decelerate_condition",
            s.decelerate_condition,
            1.0,
            1.0e6,
            "",
        )?;
        c.range(
            "singularity.halt_condition",
            s.halt_condition,
            1.0,
            1.0e6,
            "",
        )?;
        if s.decelerate_condition >= s.halt_condition {
            return Err(c.inconsistent(
                "singularity.decelerate_condition",
                fmt_f64(s.decelerate_condition),
                format!("singularity.halt_condition = {}", s.halt_condition),
                "the decelerate threshold must be below the halt threshold",
            ));
        }
        c.positive(
            "singularity.characteristic_length_m",
            s.characteristic_length_m,
            10.0,
            " m",
        )?;
        c.range("dls.damping_max", self.dls.damping_max, 0.0, 1.0, "")?;
        c.positive("dls.sigma_threshold", self.dls.sigma_threshold, 1.0, "")?;

        let cam = &self.camera;
        c.positive("camera.fx_px", cam.fx_px, 1.0e5, " px")?;
        c.positive("camera.fy_px", cam.fy_px, 1.0e5, " px")?;
        if cam.width_px == 0 || cam.width_px > 16384 {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "camera.width_px".to_owned(),
                value: cam.width_px.to_string(),
                expected: "1..=16384 px".to_owned(),
            });
        }
        if cam.height_px == 0 || cam.height_px > 16384 {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "camera.height_px".to_owned(),
                value: cam.height_px.to_string(),
                expected: "1..=16384 px".to_owned(),
            });
        }
        c.range("camera.cx_px", cam.cx_px, 0.0, cam.width_px as f64, " px")?;
        c.range("camera.cy_px", cam.cy_px, 0.0, cam.height_px as f64, " px")?;
        self.validate_pose(&c, "camera.pose_in_cell", &cam.pose_in_cell)?;

        if self.rt.sched_fifo_priority > 99 {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "rt.sched_fifo_priority".to_owned(),
                value: self.rt.sched_fifo_priority.to_string(),
                expected: "0 (off) or 1..=99".to_owned(),
            });
        }
        if let Some(cpu) = self.rt.cpu
            && cpu >= libc::CPU_SETSIZE as u32
        {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "rt.cpu".to_owned(),
                value: cpu.to_string(),
                expected: format!("0..{}", libc::CPU_SETSIZE),
            });
        }

        let h = &self.hal;
        let (name, present) = match h.backend {
            BackendName::Sim => ("sim", h.sim.is_some()),
            BackendName::Ethercat => ("ethercat", h.ethercat.is_some()),
            BackendName::Canopen => ("canopen", h.canopen.is_some()),
        };
        if !present {
            return Err(c.inconsistent(
                "hal.backend",
                format!("{name:?}"),
                format!("a missing [hal.{name}] table"),
                &format!("backend {name:?} needs its [hal.{name}] settings"),
            ));
        }
        if let Some(sim) = &h.sim {
            c.positive("hal.sim.lost_after_ms", sim.lost_after_ms, 1000.0, " ms")?;
            let period_ms = 1e3 / f64::from(self.rate_hz);
            if sim.lost_after_ms < period_ms {
                return Err(c.inconsistent(
                    "hal.sim.lost_after_ms",
                    fmt_f64(sim.lost_after_ms),
                    format!("a control period of {} ms", fmt_f64(period_ms)),
                    "at least one control period: the world publishes once per period",
                ));
            }
        }
        // The arms' descriptions after every range check of their own and of `limits`.
        let models = self.arm_models(file)?;
        if let Some(sim) = &h.sim
            && let Some(q0) = &sim.initial_q_deg
        {
            self.per_arm(&c, "hal.sim.initial_q_deg", q0.len())?;
            for (a, q) in q0.iter().enumerate() {
                for (j, v) in q.iter().enumerate() {
                    let lim = models[a].limits();
                    let (lo, hi) = (
                        lim.pos_min_rad[j].to_degrees(),
                        lim.pos_max_rad[j].to_degrees(),
                    );
                    c.range(
                        &format!("hal.sim.initial_q_deg[{a}][{j}]"),
                        *v,
                        lo,
                        hi,
                        " deg (the joint's limits)",
                    )?;
                }
            }
        }
        if let Some(e) = &h.ethercat {
            self.validate_ethercat(&c, e)?;
        }
        if let Some(e) = &h.can_ft {
            self.validate_can_ft(&c, e)?;
            if let Some(ec) = &h.ethercat
                && let Some(p) = &ec.ft_positions
            {
                return Err(c.inconsistent(
                    "hal.ethercat.ft_positions",
                    format!("{p:?}"),
                    format!("[hal.can_ft] interface = {:?}", e.interface),
                    "no sensor positions on the EtherCAT line when the sensors are read over CAN",
                ));
            }
        }
        if let Some(e) = &h.canopen
            && e.interface.is_empty()
        {
            return Err(ConfigError::OutOfRange {
                file: file.to_owned(),
                path: "hal.canopen.interface".to_owned(),
                value: "\"\"".to_owned(),
                expected: "a CAN interface name".to_owned(),
            });
        }
        Ok(())
    }

    fn validate_ethercat(&self, c: &Checker<'_>, e: &EthercatBackend) -> Result<(), ConfigError> {
        if e.interface.is_empty() {
            return Err(ConfigError::OutOfRange {
                file: c.file.to_owned(),
                path: "hal.ethercat.interface".to_owned(),
                value: "\"\"".to_owned(),
                expected: "a network interface name".to_owned(),
            });
        }
        let arms = self.arms.len();
        if let Some(d) = &e.drive_positions {
            self.per_arm(c, "hal.ethercat.drive_positions", d.len())?;
        }
        if let Some(f) = &e.ft_positions {
            self.per_arm(c, "hal.ethercat.ft_positions", f.len())?;
        }
        let n = arms * NUM_JOINTS + arms;
        let mut seen = vec![None::<String>; n + 1];
        let drives = e.drive_positions(arms);
        let named = drives
            .iter()
            .take(arms)
            .enumerate()
            .flat_map(|(a, arm)| {
                arm.iter()
                    .enumerate()
                    .map(move |(j, p)| (format!("hal.ethercat.drive_positions[{a}][{j}]"), *p))
            })
            .chain(
                e.ft_positions(arms)
                    .into_iter()
                    .take(arms)
                    .enumerate()
                    .map(|(a, p)| (format!("hal.ethercat.ft_positions[{a}]"), p)),
            );
        for (path, p) in named {
            let i = usize::from(p);
            if i == 0 || i > n {
                return Err(ConfigError::OutOfRange {
                    file: c.file.to_owned(),
                    path,
                    value: p.to_string(),
                    expected: format!("a slave position in 1..={n}"),
                });
            }
            if let Some(first) = &seen[i] {
                return Err(c.inconsistent(
                    &path,
                    p.to_string(),
                    format!("{first} = {p}"),
                    "every device on its own slave position",
                ));
            }
            seen[i] = Some(path);
        }
        e.drive_profile(c.file)?;
        c.positive(
            "hal.ethercat.counts_per_rev",
            e.counts_per_rev,
            1e12,
            " counts",
        )?;
        c.positive(
            "hal.ethercat.ft_counts_per_force",
            e.ft_counts_per_force,
            1e12,
            " counts/N",
        )?;
        c.positive(
            "hal.ethercat.ft_counts_per_torque",
            e.ft_counts_per_torque,
            1e12,
            " counts/N m",
        )?;
        let period_us = 1e6 / f64::from(self.rate_hz);
        c.positive(
            "hal.ethercat.receive_timeout_us",
            e.receive_timeout_us,
            period_us,
            " us (one control period)",
        )?;
        c.range(
            "hal.ethercat.state_check_ms",
            e.state_check_ms,
            0.0,
            10_000.0,
            " ms (0: no supervision)",
        )?;
        Ok(())
    }

    fn validate_can_ft(&self, c: &Checker<'_>, e: &CanFtBackend) -> Result<(), ConfigError> {
        if e.interface.is_empty() {
            return Err(ConfigError::OutOfRange {
                file: c.file.to_owned(),
                path: "hal.can_ft.interface".to_owned(),
                value: "\"\"".to_owned(),
                expected: "a CAN interface name".to_owned(),
            });
        }
        c.positive(
            "hal.can_ft.counts_per_force",
            e.counts_per_force,
            1e6,
            " counts/N",
        )?;
        c.positive(
            "hal.can_ft.counts_per_torque",
            e.counts_per_torque,
            1e8,
            " counts/N m",
        )?;
        let period_us = 1e6 / f64::from(self.rate_hz);
        c.positive(
            "hal.can_ft.receive_timeout_us",
            e.receive_timeout_us,
            period_us,
            " us (one control period)",
        )?;
        let arms = self.arms.len();
        if let Some(b) = &e.base_ids {
            self.per_arm(c, "hal.can_ft.base_ids", b.len())?;
        }
        let cfg = e.can_ft_config(arms);
        cfg.check().map_err(|why| ConfigError::OutOfRange {
            file: c.file.to_owned(),
            path: "hal.can_ft.base_ids".to_owned(),
            value: format!(
                "[{}]",
                cfg.base_ids[..arms]
                    .iter()
                    .map(|b| format!("{b:#05x}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            expected: why,
        })
    }

    /// A per-arm list must have one entry per `[[arms]]` table.
    fn per_arm(&self, c: &Checker<'_>, path: &str, len: usize) -> Result<(), ConfigError> {
        if len == self.arms.len() {
            return Ok(());
        }
        Err(c.inconsistent(
            path,
            format!("{len} entries"),
            format!("{} [[arms]] tables", self.arms.len()),
            "one entry per arm, in the arms' order",
        ))
    }

    fn validate_pose(&self, c: &Checker<'_>, path: &str, p: &PoseMmDeg) -> Result<(), ConfigError> {
        for k in 0..3 {
            c.range(
                &format!("{path}.pos_mm[{k}]"),
                p.pos_mm[k],
                -1.0e4,
                1.0e4,
                " mm",
            )?;
            c.range(
                &format!("{path}.rot_deg[{k}]"),
                p.rot_deg[k],
                -360.0,
                360.0,
                " deg",
            )?;
        }
        Ok(())
    }

    fn validate_arm(&self, c: &Checker<'_>, i: usize, arm: &ArmConfig) -> Result<(), ConfigError> {
        let p = format!("arms[{i}]");
        if arm.name.is_empty() {
            return Err(ConfigError::OutOfRange {
                file: c.file.to_owned(),
                path: format!("{p}.name"),
                value: "\"\"".to_owned(),
                expected: "a non-empty name".to_owned(),
            });
        }
        match (&arm.model, &arm.urdf) {
            (Some(m), None) => {
                if !BUILTIN_MODELS.contains(&m.as_str()) {
                    return Err(ConfigError::OutOfRange {
                        file: c.file.to_owned(),
                        path: format!("{p}.model"),
                        value: format!("{m:?}"),
                        expected: format!("one of {BUILTIN_MODELS:?}, or `urdf` instead"),
                    });
                }
                for (key, v) in [("base_link", &arm.base_link), ("tip_link", &arm.tip_link)] {
                    if let Some(v) = v {
                        return Err(c.inconsistent(
                            &format!("{p}.{key}"),
                            format!("{v:?}"),
                            format!("{p}.model = {m:?}"),
                            "a built-in model has its own links: give `urdf` instead of `model` to choose them",
                        ));
                    }
                }
            }
            (None, Some(u)) => {
                for (key, v) in [("base_link", &arm.base_link), ("tip_link", &arm.tip_link)] {
                    if v.as_deref().is_none_or(str::is_empty) {
                        return Err(ConfigError::OutOfRange {
                            file: c.file.to_owned(),
                            path: format!("{p}.{key}"),
                            value: "absent".to_owned(),
                            expected: format!("a link of {} (the arm's URDF)", u.display()),
                        });
                    }
                }
            }
            (Some(m), Some(u)) => {
                return Err(c.inconsistent(
                    &format!("{p}.urdf"),
                    format!("{:?}", u.display().to_string()),
                    format!("{p}.model = {m:?}"),
                    "give either a built-in `model` or a `urdf`, not both",
                ));
            }
            (None, None) => {
                return Err(ConfigError::OutOfRange {
                    file: c.file.to_owned(),
                    path: format!("{p}.model"),
                    value: "absent".to_owned(),
                    expected: format!(
                        "one of {BUILTIN_MODELS:?}, or `urdf`, `base_link` and `tip_link`"
                    ),
                });
            }
        }
        if let Some(t) = &arm.tool {
            self.validate_pose(c, &format!("{p}.tool"), t)?;
        }
        for (joint, [lo, hi]) in &arm.continuous_limits_deg {
            c.finite(&format!("{p}.continuous_limits_deg.{joint}[0]"), *lo)?;
            c.finite(&format!("{p}.continuous_limits_deg.{joint}[1]"), *hi)?;
        }
        if let Some(lims) = &arm.joint_limits_deg {
            for (j, [lo, hi]) in lims.iter().enumerate() {
                c.finite(&format!("{p}.joint_limits_deg[{j}][0]"), *lo)?;
                c.finite(&format!("{p}.joint_limits_deg[{j}][1]"), *hi)?;
                if lo >= hi {
                    return Err(c.inconsistent(
                        &format!("{p}.joint_limits_deg[{j}][0]"),
                        fmt_f64(*lo),
                        format!("{p}.joint_limits_deg[{j}][1] = {hi}"),
                        "the lower limit must be below the upper limit",
                    ));
                }
                let margin = self.limits.joint_margin_deg;
                if hi - lo <= 2.0 * margin {
                    return Err(c.inconsistent(
                        &format!("{p}.joint_limits_deg[{j}]"),
                        format!("[{lo}, {hi}]"),
                        format!("limits.joint_margin_deg = {margin}"),
                        "the range must be wider than twice the margin",
                    ));
                }
            }
        }
        self.validate_pose(c, &format!("{p}.base_in_cell"), &arm.base_in_cell)?;
        for (k, v) in arm.ft_bias.force_n.iter().enumerate() {
            c.finite(&format!("{p}.ft_bias.force_n[{k}]"), *v)?;
        }
        for (k, v) in arm.ft_bias.torque_nm.iter().enumerate() {
            c.finite(&format!("{p}.ft_bias.torque_nm[{k}]"), *v)?;
        }
        if let Some(r) = &arm.reference_pose {
            self.validate_pose(c, &format!("{p}.reference_pose"), r)?;
        }
        Ok(())
    }

    /// The active-axes bit mask ([`ipc_types::axis`]).
    pub fn axes_mask(&self) -> u8 {
        self.active_axes.iter().fold(0, |m, a| m | a.bit())
    }

    /// The joint limits of arm `a` in deg: its model's, as narrowed by the configuration.
    pub fn joint_limits_deg(&self, a: usize) -> [[f64; 2]; NUM_JOINTS] {
        let lim = self.models[a].limits();
        core::array::from_fn(|j| {
            [
                lim.pos_min_rad[j].to_degrees(),
                lim.pos_max_rad[j].to_degrees(),
            ]
        })
    }

    /// Arm `a`'s kinematic model (URDF chain, tool, limits as configured).
    pub fn arm_model(&self, a: usize) -> &ArmModel {
        &self.models[a]
    }

    /// Builds every arm's model from its description: reads the URDF (or the built-in
    /// model's), appends the tool, applies the continuous joints' limits, narrows the joint
    /// limits to `joint_limits_deg` and the velocity limits to `limits.joint_velocity_rad_s`.
    ///
    /// # Errors
    /// [`ConfigError::Robot`] naming the configuration key and, through the URDF reader's
    /// error, the URDF file, the joint or link, the value and what was expected: a file that
    /// does not read, a missing link, a loop, a prismatic joint on the chain, a continuous
    /// joint without limits, a chain of other than six joints, or a limit the configuration
    /// widens (both values named).
    pub fn arm_models(&self, file: &str) -> Result<Vec<ArmModel>, ConfigError> {
        let folder = Path::new(file).parent().unwrap_or(Path::new(""));
        self.arms
            .iter()
            .enumerate()
            .map(|(i, arm)| self.arm_model_of(file, folder, i, arm))
            .collect()
    }

    fn arm_model_of(
        &self,
        file: &str,
        folder: &Path,
        i: usize,
        arm: &ArmConfig,
    ) -> Result<ArmModel, ConfigError> {
        let p = format!("arms[{i}]");
        let robot = |path: String| {
            let file = file.to_owned();
            move |source| ConfigError::Robot {
                file,
                path,
                source: Box::new(source),
            }
        };
        let continuous: Vec<ContinuousLimit<'_>> = arm
            .continuous_limits_deg
            .iter()
            .map(|(joint, [lo, hi])| ContinuousLimit {
                joint,
                lower_rad: lo.to_radians(),
                upper_rad: hi.to_radians(),
            })
            .collect();
        let tool = match &arm.tool {
            Some(t) => hal::kinematics::pose_to_isometry(&pose_from_mm_deg(t)),
            None if arm.urdf.is_none() => nalgebra::Isometry3::translation(0.0, 0.0, CELL_TOOL_Z_M),
            None => nalgebra::Isometry3::identity(),
        };
        let opts = LoadOptions {
            tool,
            continuous_limits: &continuous,
        };
        let (mut desc, acc, key) = match &arm.urdf {
            None => (
                hal::kinematics::vs068_description(&opts).map_err(robot(format!("{p}.model")))?,
                VS068_ACC_MAX_RAD_S2,
                "model",
            ),
            Some(u) => {
                let path = if u.is_absolute() {
                    u.clone()
                } else {
                    folder.join(u)
                };
                let base = arm.base_link.as_deref().unwrap_or_default();
                let tip = arm.tip_link.as_deref().unwrap_or_default();
                (
                    RobotDescription::from_file(&path, base, tip, &opts)
                        .map_err(robot(format!("{p}.urdf")))?,
                    // URDF carries no acceleration limits: the controller's own.
                    self.limits.joint_acceleration_rad_s2,
                    "urdf",
                )
            }
        };
        let joints: Vec<(String, f64, f64)> = desc
            .joints()
            .iter()
            .map(|j| {
                (
                    j.name().to_owned(),
                    j.limit().lower_rad,
                    j.limit().upper_rad,
                )
            })
            .collect();
        // A chain of another joint count: its own message names the file, links and joints.
        desc.chain::<NUM_JOINTS>()
            .map_err(robot(format!("{p}.{key}")))?;
        for (j, (name, file_lo, file_hi)) in joints.iter().enumerate() {
            let (mut lo, mut hi) = (*file_lo, *file_hi);
            let mut key = format!("{p}.urdf");
            if let Some(l) = &arm.joint_limits_deg {
                // Degrees written from the file's own radians round back to within an ulp
                // or two: that is not a widening.
                let [dlo, dhi] = l[j].map(f64::to_radians);
                lo = if (dlo - file_lo).abs() < 1e-9 {
                    *file_lo
                } else {
                    dlo
                };
                hi = if (dhi - file_hi).abs() < 1e-9 {
                    *file_hi
                } else {
                    dhi
                };
                key = format!("{p}.joint_limits_deg[{j}]");
            }
            let v = self.limits.joint_velocity_rad_s[j];
            let velocity = match desc.joints()[j].limit().velocity_rad_s {
                Some(file_v) if v > file_v => {
                    return Err(robot(format!("limits.joint_velocity_rad_s[{j}]"))(
                        UrdfError::Widened {
                            file: desc.file().to_owned(),
                            joint: name.clone(),
                            bound: "velocity",
                            current: file_v,
                            requested: v,
                        },
                    ));
                }
                _ => Some(v),
            };
            desc.tighten(name, lo, hi, velocity).map_err(robot(key))?;
        }
        ArmModel::from_description(&desc, acc).map_err(robot(format!("{p}.{key}")))
    }

    /// The joint position limits of arm `a`, `[min, max]` rad per joint.
    pub fn joint_limits_rad(&self, a: usize) -> [[f64; 2]; NUM_JOINTS] {
        self.joint_limits_deg(a)
            .map(|[lo, hi]| [lo.to_radians(), hi.to_radians()])
    }

    /// The SI, fixed-size parameters of the hard loop.
    pub fn params(&self) -> Params {
        let l = &self.limits;
        let t = &self.task_space;
        let mut pbvs = [PbvsStageParams::default(); crate::laws::MAX_STAGES];
        for (o, s) in pbvs.iter_mut().zip(self.gains.pbvs.stages.iter()) {
            *o = PbvsStageParams {
                gain: s.gain,
                tolerance_m: s.tolerance_mm * 1e-3,
                tolerance_rad: s.tolerance_deg.to_radians(),
                offset_m: s.offset_mm.map(|v| v * 1e-3),
            };
        }
        // The slots of arms the cell does not have repeat arm A's (never read).
        let arm = |a: usize| if a < self.arms.len() { a } else { 0 };
        let reference = core::array::from_fn(|a| match &self.arms[arm(a)].reference_pose {
            Some(p) => pose_from_mm_deg(p).to_array(),
            None => hal::kinematics::reference::POSES[a].to_array(),
        });
        Params {
            arm_count: self.arms.len(),
            rate_hz: self.rate_hz,
            period_ns: 1_000_000_000 / self.rate_hz as u64,
            axes_mask: self.axes_mask(),
            lambda: self.gains.lambda,
            cnn_target: self.gains.cnn_target,
            hold_gain: self.gains.hold,
            pbvs_stages: pbvs,
            pbvs_num_stages: self.gains.pbvs.stages.len().min(crate::laws::MAX_STAGES),
            ibvs_kp: self.gains.ibvs.kp,
            ibvs_tolerance_px: self.gains.ibvs.tolerance_px,
            qd_max: l.joint_velocity_rad_s,
            qdd_max: l.joint_acceleration_rad_s2,
            qddd_max: l.joint_jerk_rad_s3,
            joint_margin_rad: l.joint_margin_deg.to_radians(),
            joint_limits: core::array::from_fn(|a| self.joint_limits_rad(arm(a))),
            arm_models: core::array::from_fn(|a| self.models[arm(a)]),
            force_max_n: l.force_n,
            torque_max_nm: l.torque_nm,
            box_half: [
                t.x_mm * 1e-3,
                t.y_mm * 1e-3,
                t.z_mm * 1e-3,
                t.rx_deg.to_radians(),
                t.ry_deg.to_radians(),
                t.rz_deg.to_radians(),
            ],
            reference,
            stale_ns: (self.timeouts.stale_correction_ms * 1e6) as u64,
            max_consecutive_overruns: self.timeouts.max_consecutive_overruns,
            enable_timeout_ns: (self.timeouts.enable_ms * 1e6) as u64,
            ft_stale_cycles: self.timeouts.ft_stale_cycles,
            cond_decel: self.singularity.decelerate_condition,
            cond_halt: self.singularity.halt_condition,
            char_length_m: self.singularity.characteristic_length_m,
            dls_damping_max: self.dls.damping_max,
            dls_sigma_threshold: self.dls.sigma_threshold,
            camera: CameraParams {
                fx: self.camera.fx_px,
                fy: self.camera.fy_px,
                cx: self.camera.cx_px,
                cy: self.camera.cy_px,
                pose_in_cell: pose_from_mm_deg(&self.camera.pose_in_cell),
            },
            base_in_cell: core::array::from_fn(|a| {
                pose_from_mm_deg(&self.arms[arm(a)].base_in_cell)
            }),
            ft_bias: core::array::from_fn(|a| ipc_types::Wrench {
                force_n: self.arms[arm(a)].ft_bias.force_n,
                torque_nm: self.arms[arm(a)].ft_bias.torque_nm,
            }),
        }
    }
}

/// A [`PoseMmDeg`] in SI units.
pub fn pose_from_mm_deg(p: &PoseMmDeg) -> ipc_types::Pose {
    ipc_types::Pose {
        pos_m: p.pos_mm.map(|v| v * 1e-3),
        rot_rad: p.rot_deg.map(f64::to_radians),
    }
}

/// One PBVS stage in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PbvsStageParams {
    pub gain: f64,
    pub tolerance_m: f64,
    pub tolerance_rad: f64,
    pub offset_m: [f64; 3],
}

/// The pinhole camera in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraParams {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub pose_in_cell: ipc_types::Pose,
}

/// The validated configuration in the hard loop's units (SI, fixed-size).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    /// Arms of the cell, 1..=[`MAX_ARMS`]: the per-arm arrays' first `arm_count` slots are the
    /// arms', the others are never read.
    pub arm_count: usize,
    pub rate_hz: u32,
    pub period_ns: u64,
    pub axes_mask: u8,
    pub lambda: f64,
    pub cnn_target: CnnTarget,
    pub hold_gain: f64,
    pub pbvs_stages: [PbvsStageParams; crate::laws::MAX_STAGES],
    pub pbvs_num_stages: usize,
    pub ibvs_kp: [f64; 2],
    pub ibvs_tolerance_px: f64,
    pub qd_max: [f64; NUM_JOINTS],
    pub qdd_max: [f64; NUM_JOINTS],
    pub qddd_max: [f64; NUM_JOINTS],
    pub joint_margin_rad: f64,
    /// Joint position limits per arm, `[min, max]` rad.
    pub joint_limits: [[[f64; 2]; NUM_JOINTS]; MAX_ARMS],
    /// Each arm's kinematics (in its base frame) with its limits as configured.
    pub arm_models: [ArmModel; MAX_ARMS],
    pub force_max_n: f64,
    pub torque_max_nm: f64,
    /// Task-space half-widths `[m, m, m, rad, rad, rad]`.
    pub box_half: [f64; POSE_DIM],
    /// Reference pose per arm as `[x, y, z, rx, ry, rz]`.
    pub reference: [[f64; POSE_DIM]; MAX_ARMS],
    pub stale_ns: u64,
    pub max_consecutive_overruns: u32,
    pub enable_timeout_ns: u64,
    pub ft_stale_cycles: u32,
    pub cond_decel: f64,
    pub cond_halt: f64,
    pub char_length_m: f64,
    pub dls_damping_max: f64,
    pub dls_sigma_threshold: f64,
    pub camera: CameraParams,
    pub base_in_cell: [ipc_types::Pose; MAX_ARMS],
    /// Calibrated F/T bias per arm, sensor frame.
    pub ft_bias: [ipc_types::Wrench; MAX_ARMS],
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim_text() -> String {
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/sim.toml"))
            .expect("config/sim.toml")
    }

    fn err_of(text: &str) -> String {
        Config::parse(text, "test.toml")
            .expect_err("the config must be refused")
            .to_string()
    }

    #[test]
    fn shipped_config_is_valid() {
        let c = Config::parse(&sim_text(), "config/sim.toml").expect("valid");
        assert_eq!(c.rate_hz, 1000);
        assert_eq!(c.axes_mask(), axis::PAPER);
        let p = c.params();
        assert_eq!(p.period_ns, 1_000_000);
        assert_eq!(p.stale_ns, 100_000_000);
        assert_eq!(p.cond_decel, 17.0);
        assert_eq!(p.cond_halt, 30.0);
        assert!((p.box_half[0] - 0.005).abs() < 1e-12);
        assert!((p.box_half[5] - 5f64.to_radians()).abs() < 1e-12);
        assert_eq!(c.hal.backend, BackendName::Sim);
    }

    fn one_arm_text() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/sim-one-arm.toml"
        ))
        .expect("config/sim-one-arm.toml")
    }

    #[test]
    fn the_one_arm_config_is_valid_and_sizes_the_loop_to_one_arm() {
        let c = Config::parse(&one_arm_text(), "config/sim-one-arm.toml").expect("valid");
        let p = c.params();
        assert_eq!(p.arm_count, 1);
        assert_eq!(c.default_law, LawName::Pbvs);
        // The unused slot repeats arm A's values (never read).
        assert_eq!(p.joint_limits[1], p.joint_limits[0]);
        let two = Config::parse(&sim_text(), "config/sim.toml").expect("valid");
        assert_eq!(two.params().arm_count, 2);
        assert_eq!(p.reference[0], two.params().reference[0]);
    }

    #[test]
    fn arm_counts_outside_the_builds_range_and_the_cnn_law_on_one_arm_are_refused() {
        let e = err_of(&one_arm_text().replace("default_law = \"pbvs\"", "default_law = \"cnn\""));
        assert!(
            e.contains("key `default_law` = \"cnn\" is inconsistent with 1 [[arms]] tables")
                && e.contains("estimates 2 arms from one image"),
            "{e}"
        );
        let one = one_arm_text();
        let arm_a = &one[one.find("[[arms]]\nname").unwrap()..one.find("[gains]").unwrap()];
        let three = sim_text().replace(
            "[gains]",
            &format!("{}[gains]", arm_a.replace("\"A\"", "\"C\"")),
        );
        let e = err_of(&three);
        assert!(
            e.contains("key `arms` = 3 [[arms]] tables") && e.contains("1..=2"),
            "{e}"
        );
        let none: String = one_arm_text().replace(arm_a, "");
        let e = err_of(&none);
        assert!(e.contains("arms"), "{e}");
        let e = err_of(&sim_text().replace("name = \"B\"", "name = \"A\""));
        assert!(
            e.contains("arms[1].name") && e.contains("arms[0].name = \"A\""),
            "{e}"
        );
        // A per-arm list has one entry per arm.
        let e = err_of(&one_arm_text().replace(
            "lost_after_ms = 60.0",
            "lost_after_ms = 60.0\ninitial_q_deg = [[0.0, 0.0, 90.0, 0.0, 90.0, 0.0], [0.0, 0.0, 90.0, 0.0, 90.0, 0.0]]",
        ));
        assert!(
            e.contains("hal.sim.initial_q_deg` = 2 entries is inconsistent with 1 [[arms]] tables"),
            "{e}"
        );
    }

    #[test]
    fn unknown_key_is_named_with_its_path() {
        let text = sim_text().replace("[limits]\n", "[limits]\nforce_max = 3.0\n");
        let e = err_of(&text);
        assert!(e.starts_with("test.toml: key `limits"), "{e}");
        assert!(e.contains("unknown field `force_max`"), "{e}");
        assert!(e.contains("force_n"), "lists the accepted keys: {e}");
    }

    #[test]
    fn cnn_target_is_latest_when_absent_and_an_unknown_mode_lists_the_accepted() {
        let c = Config::parse(&sim_text(), "config/sim.toml").expect("valid");
        assert_eq!(
            c.params().cnn_target,
            CnnTarget::Mean,
            "the shipped config's"
        );
        let text = sim_text().replace("cnn_target = \"mean\"\n", "");
        assert_ne!(text, sim_text());
        let c = Config::parse(&text, "test.toml").expect("valid");
        assert_eq!(c.params().cnn_target, CnnTarget::Latest, "paper eq. 2");
        let text = sim_text().replace("cnn_target = \"mean\"", "cnn_target = \"median\"");
        let e = err_of(&text);
        assert!(e.starts_with("test.toml: key `gains.cnn_target`"), "{e}");
        assert!(
            e.contains("median") && e.contains("`latest`") && e.contains("`mean`"),
            "{e}"
        );
    }

    #[test]
    fn the_sim_bus_loss_budget_defaults_to_20_ms_and_must_cover_a_period() {
        let shipped = Config::parse(&sim_text(), "config/sim.toml").expect("valid");
        assert_eq!(shipped.hal.sim.as_ref().unwrap().lost_after_ms, 60.0);
        let text = sim_text().replace("lost_after_ms = 60.0\n", "");
        assert_ne!(text, sim_text());
        let c = Config::parse(&text, "test.toml").expect("valid");
        assert_eq!(c.hal.sim.as_ref().unwrap().lost_after_ms, 20.0);
        let e = err_of(&sim_text().replace("lost_after_ms = 60.0", "lost_after_ms = 0.5"));
        assert!(
            e.contains("hal.sim.lost_after_ms") && e.contains("0.5"),
            "{e}"
        );
        assert!(e.contains("control period of 1 ms"), "{e}");
        let e = err_of(&sim_text().replace("lost_after_ms = 60.0", "lost_after_ms = -3.0"));
        assert!(
            e.contains("hal.sim.lost_after_ms") && e.contains("> 0"),
            "{e}"
        );
    }

    #[test]
    fn unknown_nested_key_in_an_arm_names_the_arm() {
        let text = sim_text().replacen("name = \"A\"\n", "name = \"A\"\ncolour = \"red\"\n", 1);
        let e = err_of(&text);
        assert!(e.contains("key `arms[0]"), "{e}");
        assert!(e.contains("unknown field `colour`"), "{e}");
    }

    #[test]
    fn missing_field_is_named() {
        let text = sim_text().replace("\nforce_n = ", "\n# force_n = ");
        let e = err_of(&text);
        assert!(e.starts_with("test.toml: key `limits"), "{e}");
        assert!(e.contains("missing field `force_n`"), "{e}");
    }

    #[test]
    fn a_non_finite_ft_bias_is_named() {
        let text =
            sim_text().replacen("force_n = [0.8, -0.5, 2.3]", "force_n = [0.8, nan, 2.3]", 1);
        let e = err_of(&text);
        assert!(e.contains("arms[0].ft_bias.force_n[1]"), "{e}");
        assert!(e.contains("a finite number"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let text = sim_text().replace("rate_hz = 1000", "rate_hz = \"fast\"");
        let e = err_of(&text);
        assert!(e.contains("key `rate_hz`"), "{e}");
        assert!(e.contains("invalid type"), "{e}");
    }

    #[test]
    fn out_of_range_names_value_and_range() {
        let text = sim_text().replace("rate_hz = 1000", "rate_hz = 5000");
        let e = err_of(&text);
        assert_eq!(
            e,
            "test.toml: key `rate_hz` = 5000: out of range, expected 125..=4000 Hz"
        );
        let text = sim_text().replace("force_n = 60.0", "force_n = -1.0");
        let e = err_of(&text);
        assert_eq!(
            e,
            "test.toml: key `limits.force_n` = -1: out of range, expected a value > 0 and <= 2000 N"
        );
    }

    #[test]
    fn out_of_range_in_an_array_names_the_index() {
        let text = sim_text().replace(
            "joint_velocity_rad_s = [1.0, 1.0, 1.0, 1.5, 1.5, 2.0]",
            "joint_velocity_rad_s = [1.0, 1.0, 1.0, 1.5, 99.0, 2.0]",
        );
        let e = err_of(&text);
        assert!(
            e.contains("key `limits.joint_velocity_rad_s[4]` = 99"),
            "{e}"
        );
        assert!(e.contains("<= 10 rad/s"), "{e}");
    }

    #[test]
    fn inconsistent_singularity_thresholds() {
        let text = sim_text()
            .replace("decelerate_condition = 17.0", "decelerate_condition = 30.0")
            .replace("halt_condition = 30.0", "halt_condition = 17.0");
        let e = err_of(&text);
        assert_eq!(
            e,
            "test.toml: key `singularity.decelerate_condition` = 30 is inconsistent with \
             singularity.halt_condition = 17: the decelerate threshold must be below the halt threshold"
        );
    }

    #[test]
    fn inconsistent_stale_timeout_and_rate() {
        let text = sim_text()
            .replace("stale_correction_ms = 100.0", "stale_correction_ms = 900.0")
            .replace("rate_hz = 1000", "rate_hz = 4000");
        let e = err_of(&text);
        assert!(
            e.contains(
                "key `timeouts.stale_correction_ms` = 900 is inconsistent with rate_hz = 4000"
            ),
            "{e}"
        );
    }

    #[test]
    fn backend_without_its_section() {
        let text = sim_text().replace("backend = \"sim\"", "backend = \"ethercat\"");
        let e = err_of(&text);
        assert!(e.contains("key `hal.backend` = \"ethercat\""), "{e}");
        assert!(e.contains("needs its [hal.ethercat] settings"), "{e}");
    }

    fn ethercat_text(section: &str) -> String {
        sim_text().replace("backend = \"sim\"", "backend = \"ethercat\"")
            + "\n[hal.ethercat]\n"
            + section
    }

    const VENDOR_DRIVE: &str = r#"interface = "ecm0"

[hal.ethercat.drive]
vendor_id = 0x00000002
product_code = 0x1c213052
revision = [0x00100000, 0x0010ffff]
rxpdo = [
  { index = 0x1600, entries = ["0x6060:0", "pad:8", "0x6040:0:16"] },
  { index = 0x1601, fixed = true, entries = ["0x60ff:0:32"] },
]
txpdo = [
  { index = 0x1a00, entries = ["0x6041:0", "0x6064:0", "0x606c:0", "0x6077:0", "0x6061:0", "pad:8", "0x603f:0", "0x60fd:0:32"] },
]
startup_sdos = [
  { object = "0x6060:0", type = "i8", value = 9 },
  { object = "0x6065:0", type = "u32", value = 0x10000 },
]
"#;

    #[test]
    fn a_drive_section_gives_the_profile_the_master_writes() {
        let c = Config::parse(&ethercat_text(VENDOR_DRIVE), "test.toml").expect("valid");
        let p = c
            .hal
            .ethercat
            .as_ref()
            .expect("section")
            .drive_profile("test.toml")
            .expect("profile");
        assert_eq!(p.identity.vendor_id, 2);
        assert_eq!(p.identity.product_code, 0x1c21_3052);
        assert_eq!(p.revisions, (0x0010_0000, 0x0010_ffff));
        assert_eq!(p.rxpdos.len(), 2);
        assert!(p.rxpdos[1].fixed && !p.rxpdos[0].fixed);
        assert_eq!(p.startup[1].data, vec![0, 0, 1, 0]);
        let codec = p.codec().expect("complete");
        assert_eq!((codec.output_bytes, codec.input_bytes), (8, 20));
        assert_eq!(codec.offset(0x6040), Some(2));
        assert_eq!(codec.offset(0x60FF), Some(4));
        // Absent: the simulator's drive.
        let c =
            Config::parse(&ethercat_text("interface = \"ecm0\"\n"), "test.toml").expect("valid");
        let e = c.hal.ethercat.as_ref().expect("section");
        assert_eq!(
            e.drive_profile("x").expect("default"),
            hal::ethercat::DriveProfile::sim()
        );
    }

    #[test]
    fn a_wrong_drive_section_names_the_key_value_and_what_was_expected() {
        let cases = [
            (
                "\"0x6040:0:16\"]",
                "\"0x6040:x:16\"]",
                "hal.ethercat.drive.rxpdo[0].entries[2]` = \"0x6040:x:16\"",
            ),
            (
                "\"0x603f:0\", \"0x60fd",
                "\"0x60fd",
                "lacks 0x603f error code",
            ),
            (
                "type = \"i8\", value = 9",
                "type = \"i8\", value = 900",
                "hal.ethercat.drive.startup_sdos[0]` = i8 900",
            ),
            (
                "object = \"0x6065:0\"",
                "object = \"6065:0\"",
                "hal.ethercat.drive.startup_sdos[1].object` = \"6065:0\"",
            ),
            (
                "0x0010ffff]",
                "0x000fffff]",
                "hal.ethercat.drive.revision` = [0x100000, 0xfffff]",
            ),
            (
                "index = 0x1601",
                "index = 0x1a01",
                "RxPDO 0x1a01 is not a mapping object",
            ),
            ("\"0x6041:0\"", "\"0x6041:0\", \"0x6041:0\"", "mapped twice"),
        ];
        for (from, to, why) in cases {
            assert!(VENDOR_DRIVE.contains(from), "{from}");
            let e = err_of(&ethercat_text(&VENDOR_DRIVE.replacen(from, to, 1)));
            assert!(e.contains(why) && e.contains("test.toml"), "{why}: {e}");
        }
    }

    #[test]
    fn an_ethercat_section_takes_the_simulators_layout_by_default() {
        let c =
            Config::parse(&ethercat_text("interface = \"ecm0\"\n"), "test.toml").expect("valid");
        let e = c.hal.ethercat.as_ref().expect("section");
        assert_eq!(e.drive_positions(2)[1][5], 12);
        assert_eq!(e.ft_positions(2), [13, 14]);
        // A one-arm line: its six drives, then its sensor.
        assert_eq!(e.drive_positions(1), [[1, 2, 3, 4, 5, 6], [0; 6]]);
        assert_eq!(e.ft_positions(1), [7, 0]);
        assert_eq!(e.receive_timeout_us, 500.0);
        assert_eq!(e.state_check_ms, 100.0);
    }

    #[test]
    fn ethercat_positions_and_timeouts_are_checked() {
        let e = err_of(&ethercat_text(
            "interface = \"ecm0\"\nft_positions = [13, 3]\n",
        ));
        assert!(e.contains("hal.ethercat.ft_positions[1]"), "{e}");
        assert!(e.contains("hal.ethercat.drive_positions[0][2] = 3"), "{e}");
        let e = err_of(&ethercat_text(
            "interface = \"ecm0\"\nft_positions = [13, 15]\n",
        ));
        assert!(e.contains("a slave position in 1..=14"), "{e}");
        let e = err_of(&ethercat_text(
            "interface = \"ecm0\"\nreceive_timeout_us = 5000.0\n",
        ));
        assert!(e.contains("hal.ethercat.receive_timeout_us"), "{e}");
        assert!(e.contains("one control period"), "{e}");
        let e = err_of(&ethercat_text(
            "interface = \"ecm0\"\nstate_check_ms = -1.0\n",
        ));
        assert!(
            e.contains("hal.ethercat.state_check_ms") && e.contains("0: no supervision"),
            "{e}"
        );
    }

    #[test]
    fn a_can_ft_section_is_checked_and_defaults_to_the_simulators_sensors() {
        let text = |section: &str| sim_text() + "\n[hal.can_ft]\n" + section;
        let c = Config::parse(&text("interface = \"can0\"\n"), "test.toml").expect("valid");
        let e = c.hal.can_ft.as_ref().expect("section");
        assert_eq!(e.base_ids, None);
        assert_eq!(e.can_ft_config(2).base_ids, [0x100, 0x110]);
        assert_eq!(e.can_ft_config(2).scaling[1], hal::can::ati::Scaling::SIM);
        let e = err_of(&text("interface = \"can0\"\nbase_ids = [256]\n"));
        assert!(
            e.contains("hal.can_ft.base_ids` = 1 entries")
                && e.contains("2 [[arms]] tables")
                && e.contains("one entry per arm"),
            "{e}"
        );
        let e = err_of(&text("interface = \"can0\"\nbase_ids = [256, 260]\n"));
        assert!(
            e.contains("hal.can_ft.base_ids") && e.contains("[0x100, 0x104]"),
            "{e}"
        );
        assert!(e.contains("overlap"), "{e}");
        let e = err_of(&text("interface = \"can0\"\nbase_ids = [256, 2047]\n"));
        assert!(e.contains("arm 1") && e.contains("11 bits"), "{e}");
        let e = err_of(&text("interface = \"\"\n"));
        assert!(e.contains("hal.can_ft.interface"), "{e}");
        let e = err_of(&text("interface = \"can0\"\nreceive_timeout_us = 2000.0\n"));
        assert!(
            e.contains("hal.can_ft.receive_timeout_us") && e.contains("one control period"),
            "{e}"
        );
        let e = err_of(&text("interface = \"can0\"\ncounts_per_force = -1.0\n"));
        assert!(e.contains("hal.can_ft.counts_per_force"), "{e}");
        // The sensors are in one place: on CAN, not also on the EtherCAT line.
        let both = ethercat_text("interface = \"ecm0\"\nft_positions = [13, 14]\n")
            + "\n[hal.can_ft]\ninterface = \"can0\"\n";
        let e = err_of(&both);
        assert!(
            e.contains("hal.ethercat.ft_positions") && e.contains("over CAN"),
            "{e}"
        );
        let drives_only =
            ethercat_text("interface = \"ecm0\"\n") + "\n[hal.can_ft]\ninterface = \"can0\"\n";
        assert!(Config::parse(&drives_only, "test.toml").is_ok());
    }

    #[test]
    fn unknown_model_lists_the_builtins() {
        let text = sim_text().replacen("model = \"vs068\"", "model = \"ur5\"", 1);
        let e = err_of(&text);
        assert!(
            e.contains("key `arms[0].model` = \"ur5\": out of range, expected one of [\"vs068\"]"),
            "{e}"
        );
    }

    #[test]
    fn the_shipped_cnn_config_without_arm_b_is_refused_for_its_law() {
        let text = sim_text();
        let cut = text.rfind("[[arms]]").expect("two arms");
        let end = text[cut..]
            .find("[gains]")
            .map(|e| cut + e)
            .expect("gains after arms");
        let one_arm = format!("{}{}", &text[..cut], &text[end..]);
        let e = err_of(&one_arm);
        assert_eq!(
            e,
            "test.toml: key `default_law` = \"cnn\" is inconsistent with 1 [[arms]] tables: the CNN \
             law's model (DEFINET) estimates 2 arms from one image; a cell of another arm count \
             servos with \"pbvs\" or \"ibvs\""
        );
    }

    #[test]
    fn syntax_error_names_the_line() {
        let e = err_of("rate_hz = = 3\n");
        assert!(
            e.starts_with("test.toml: key `.`: TOML parse error at line 1"),
            "{e}"
        );
    }

    #[test]
    fn servoed_axis_needs_a_box() {
        let text = sim_text().replace("rz_deg = 5.0", "rz_deg = 0.0");
        let e = err_of(&text);
        assert!(
            e.contains(
                "key `task_space.rz_deg` = 0 is inconsistent with active_axes containing Rz"
            ),
            "{e}"
        );
    }
}
