//! The arm model the hard loop and the simulator use: forward kinematics, geometric Jacobian,
//! joint limits, a damped-least-squares inverse kinematics for start-up, pose conventions and
//! the cell's reference poses.
//!
//! # Geometry
//! [`ArmModel`] is a [`Chain<6>`](crate::robot::Chain) built from a URDF
//! ([`crate::robot`]). The shipped arm, [`ArmModel::vs068`], is DENSO's VS-068 as written in
//! `hal/robots/vs068.urdf` (base link `base_link`, tip link `flange`) with the cell's tool
//! plate, [`CELL_TOOL_Z_M`] = 5 mm along the flange's z axis: the frame this project servos and
//! calls "the flange" sits 0.085 m beyond J5, as it always has, while the file holds DENSO's
//! 0.080 m. The simulator builds its arms from the same model, so simulation and control
//! cannot disagree. Its zero configuration is the "candle": every link vertical, flange up. In
//! the arm's base frame (z up, x forward at J1 = 0), with the file's numbers:
//!
//! | joint | axis (own frame) | origin in the previous link frame, m |
//! |-------|------------------|--------------------------------------|
//! | J1    | z                | (0, 0, 0)                            |
//! | J2    | y                | (0.030, 0, 0.395)  shoulder offset, base to J2 |
//! | J3    | y                | (0, 0, 0.340)  upper arm             |
//! | J4    | z                | (-0.020, 0, 0)  elbow offset         |
//! | J5    | y                | (0, 0, 0.340)  forearm to wrist      |
//! | J6    | z                | (0, 0, 0)                            |
//! | flange| -                | (0, 0, 0.080) DENSO's, + 0.005 tool plate |
//!
//! Positive J2/J3/J5 tilt the links forward (about +y), so a flange pointing down at the table
//! in front of the arm has J2, J3, J5 > 0. The wrist is spherical (J4, J5, J6 axes meet).
//! [`handcoded`] keeps the constants this model replaced, as the reference it is tested and
//! benchmarked against.
//!
//! # Frames and conventions
//! [`ArmModel::fk`] returns the flange frame in the *mounting parent* frame: the arm's base
//! frame for [`ArmModel::vs068`], another frame (the cell) after [`ArmModel::with_mounting`].
//! Poses ([`ipc_types::Pose`]) use fixed-axis angles `R = Rz(rz) * Ry(ry) * Rx(rx)`. The
//! reference orientation of this project, (180, 0, -180) deg, sits on the ±pi wrap of `rx` and
//! `rz`: take pose differences with [`pose_delta`], never by plain subtraction.
//!
//! # Real-time use
//! [`ArmModel::fk`], [`ArmModel::pose`], [`ArmModel::jacobian`] and [`ArmModel::limits`] use
//! fixed-size nalgebra types only: no allocation, no locks, no panics. Building a model (from a
//! URDF, or [`ArmModel::vs068`] the first time) allocates: do it at start-up. [`ArmModel::ik`]
//! loops a bounded number of times and allocates nothing, but is meant for start-up.
//!
//! # Example
//! ```
//! use hal::kinematics::ArmModel;
//! let arm = ArmModel::vs068();
//! let q = [0.0, 0.5, 1.6, 0.0, 1.04, 0.0];
//! let flange = arm.fk(&q);
//! let j = arm.jacobian(&q);
//! assert!(flange.translation.vector.norm() < 1.2);
//! assert!(j.determinant().abs() > 1e-6);
//! ```

use core::f64::consts::PI;
use std::sync::OnceLock;

use ipc_types::{NUM_JOINTS, POSE_DIM, Pose};
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector6};

use crate::robot::{Chain, LoadOptions, RobotDescription, UrdfError, VS068_URDF};

/// Joint vector of one arm, rad.
pub type Joints = [f64; NUM_JOINTS];

/// The cell's tool plate between DENSO's flange face and the servoed frame, along the
/// flange's z axis, m.
pub const CELL_TOOL_Z_M: f64 = 0.005;

/// The repository path [`ArmModel::vs068`] reads its URDF from (embedded at build time).
pub const VS068_URDF_PATH: &str = "hal/robots/vs068.urdf";

/// Acceleration limits of the VS-068, rad/s^2. URDF carries none; these are this project's
/// conservative assumptions (about 60 % of catalogue figures of the class), not vendor data.
pub const VS068_ACC_MAX_RAD_S2: Joints = [15.0, 15.0, 20.0, 25.0, 25.0, 35.0];

const fn deg(d: f64) -> f64 {
    d * PI / 180.0
}

/// Per-joint position, velocity and acceleration limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub pos_min_rad: Joints,
    pub pos_max_rad: Joints,
    /// Symmetric velocity limit, rad/s (infinite where the URDF gives none).
    pub vel_max_rad_s: Joints,
    /// Symmetric acceleration limit, rad/s^2.
    pub acc_max_rad_s2: Joints,
}

impl JointLimits {
    /// The position and velocity limits of `chain` (the URDF's, tightened by configuration)
    /// with the acceleration limits `acc_max_rad_s2`.
    pub fn of_chain(chain: &Chain<NUM_JOINTS>, acc_max_rad_s2: Joints) -> Self {
        let l = chain.limits();
        Self {
            pos_min_rad: core::array::from_fn(|i| l[i].lower_rad),
            pos_max_rad: core::array::from_fn(|i| l[i].upper_rad),
            vel_max_rad_s: core::array::from_fn(|i| l[i].velocity_rad_s.unwrap_or(f64::INFINITY)),
            acc_max_rad_s2,
        }
    }

    /// True when every joint of `q_rad` lies within the position limits (inclusive).
    pub fn contains(&self, q_rad: &Joints) -> bool {
        (0..NUM_JOINTS).all(|i| q_rad[i] >= self.pos_min_rad[i] && q_rad[i] <= self.pos_max_rad[i])
    }

    /// `q_rad` clamped into the position limits.
    pub fn clamp(&self, q_rad: &Joints) -> Joints {
        let mut out = *q_rad;
        for (i, v) in out.iter_mut().enumerate() {
            *v = v.clamp(self.pos_min_rad[i], self.pos_max_rad[i]);
        }
        out
    }
}

/// Options of [`ArmModel::ik`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    /// Iteration bound.
    pub max_iters: u32,
    /// Converged when the position error is below this, m.
    pub tol_pos_m: f64,
    /// Converged when the rotation error (angle) is below this, rad.
    pub tol_rot_rad: f64,
    /// Damping of the least-squares step (in the units of the error vector).
    pub damping: f64,
    /// Largest joint step per iteration (infinity norm), rad.
    pub max_step_rad: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iters: 500,
            tol_pos_m: 1e-9,
            tol_rot_rad: 1e-9,
            damping: 1e-3,
            max_step_rad: 0.2,
        }
    }
}

/// Why [`ArmModel::ik`] found no solution.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The iteration bound was reached; the target may be out of reach or outside the joint
    /// limits, or the seed too far away. Try another seed or check the target.
    #[error(
        "IK did not converge in {iterations} iterations: position error {pos_err_m} m, rotation error {rot_err_rad} rad"
    )]
    NotConverged {
        iterations: u32,
        pos_err_m: f64,
        rot_err_rad: f64,
    },
    /// The target or the seed was not finite.
    #[error("IK input not finite")]
    NonFinite,
}

impl crate::Error for IkError {
    fn kind(&self) -> crate::ErrorKind {
        crate::ErrorKind::InvalidInput
    }
}

/// A 6-joint arm: its chain (from a URDF, tool included), its limits and where its base is
/// mounted. `Copy`, no heap: built at start-up, used in the hard loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmModel {
    chain: Chain<NUM_JOINTS>,
    limits: JointLimits,
}

impl Default for ArmModel {
    fn default() -> Self {
        Self::vs068()
    }
}

impl ArmModel {
    /// The cell's arm: DENSO's VS-068 from [`VS068_URDF_PATH`] (embedded), base link
    /// `base_link`, tip link `flange`, with the cell's [`CELL_TOOL_Z_M`] tool plate; identity
    /// mounting, so [`Self::fk`] is the flange in the arm's base frame. Read once per process.
    pub fn vs068() -> Self {
        static VS068: OnceLock<ArmModel> = OnceLock::new();
        *VS068.get_or_init(|| {
            // The embedded file is checked by this module's tests: it cannot fail at run time.
            let opts = LoadOptions {
                tool: Isometry3::translation(0.0, 0.0, CELL_TOOL_Z_M),
                ..LoadOptions::default()
            };
            vs068_description(&opts)
                .and_then(|d| Self::from_description(&d, VS068_ACC_MAX_RAD_S2))
                .unwrap_or_else(|e| panic!("{e}"))
        })
    }

    /// The arm of a URDF `description` (limits as tightened there), with acceleration limits
    /// `acc_max_rad_s2`; identity mounting.
    ///
    /// # Errors
    /// [`UrdfError::JointCount`] when the chain does not have six moving joints.
    pub fn from_description(
        description: &RobotDescription,
        acc_max_rad_s2: Joints,
    ) -> Result<Self, UrdfError> {
        Ok(Self::from_chain(description.chain()?, acc_max_rad_s2))
    }

    /// The arm of `chain` with acceleration limits `acc_max_rad_s2`.
    pub fn from_chain(chain: Chain<NUM_JOINTS>, acc_max_rad_s2: Joints) -> Self {
        Self {
            limits: JointLimits::of_chain(&chain, acc_max_rad_s2),
            chain,
        }
    }

    /// The same arm with its base at `base_in_parent`: [`Self::fk`] and [`Self::jacobian`]
    /// are then expressed in that parent frame (for example the cell frame).
    pub fn with_mounting(self, base_in_parent: Isometry3<f64>) -> Self {
        Self {
            chain: self.chain.with_mounting(base_in_parent),
            limits: self.limits,
        }
    }

    /// The base's pose in the parent frame.
    pub fn mounting(&self) -> &Isometry3<f64> {
        self.chain.mounting()
    }

    /// The chain the model evaluates.
    pub fn chain(&self) -> &Chain<NUM_JOINTS> {
        &self.chain
    }

    /// Joint limits.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// Flange frame in the parent frame at joint positions `q_rad`.
    pub fn fk(&self, q_rad: &Joints) -> Isometry3<f64> {
        self.chain.fk(q_rad)
    }

    /// Flange pose in the parent frame, fixed-axis angles in (-pi, pi].
    pub fn pose(&self, q_rad: &Joints) -> Pose {
        isometry_to_pose(&self.fk(q_rad))
    }

    /// Geometric Jacobian at `q_rad`: rows 0..3 the linear velocity of the flange origin,
    /// rows 3..6 the angular velocity of the flange, both in the parent frame, per rad/s of
    /// each joint.
    pub fn jacobian(&self, q_rad: &Joints) -> Matrix6<f64> {
        self.chain.jacobian(q_rad)
    }

    /// [`fk`](Self::fk) and [`jacobian`](Self::jacobian) from one walk down the chain (the
    /// hard loop needs both every cycle); bit-identical to calling the two.
    pub fn fk_and_jacobian(&self, q_rad: &Joints) -> (Isometry3<f64>, Matrix6<f64>) {
        self.chain.fk_and_jacobian(q_rad)
    }

    /// Joint positions that put the flange at `target` (parent frame), by damped least
    /// squares from `seed_rad`, clamped to the position limits every iteration.
    ///
    /// Bounded by `opts.max_iters`; allocates nothing. Meant for start-up, not the hard loop.
    ///
    /// # Errors
    /// [`IkError::NonFinite`] for a non-finite target or seed; [`IkError::NotConverged`] when
    /// the tolerances are not met within the iteration bound.
    pub fn ik(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &Joints,
        opts: &IkOptions,
    ) -> Result<Joints, IkError> {
        let finite = target.translation.vector.iter().all(|v| v.is_finite())
            && target.rotation.coords.iter().all(|v| v.is_finite())
            && seed_rad.iter().all(|v| v.is_finite());
        if !finite {
            return Err(IkError::NonFinite);
        }
        let mut q = self.limits.clamp(seed_rad);
        let damping2 = opts.damping * opts.damping;
        let mut pos_err_m = f64::INFINITY;
        let mut rot_err_rad = f64::INFINITY;
        for _ in 0..opts.max_iters {
            let e = ik_error(target, &self.fk(&q));
            pos_err_m = e.fixed_rows::<3>(0).norm();
            rot_err_rad = e.fixed_rows::<3>(3).norm();
            if pos_err_m < opts.tol_pos_m && rot_err_rad < opts.tol_rot_rad {
                return Ok(q);
            }
            let j = self.jacobian(&q);
            let a = j * j.transpose() + Matrix6::identity() * damping2;
            // A is symmetric positive definite for any damping > 0, so Cholesky only fails on
            // non-finite numbers; stop then instead of looping on garbage.
            let Some(chol) = a.cholesky() else { break };
            let mut dq = j.transpose() * chol.solve(&e);
            let step = dq.amax();
            if step > opts.max_step_rad {
                dq *= opts.max_step_rad / step;
            }
            for (i, qi) in q.iter_mut().enumerate() {
                *qi += dq[i];
            }
            q = self.limits.clamp(&q);
        }
        Err(IkError::NotConverged {
            iterations: opts.max_iters,
            pos_err_m,
            rot_err_rad,
        })
    }

    /// [`Self::ik`] for a [`Pose`] target.
    ///
    /// # Errors
    /// As [`Self::ik`].
    pub fn ik_pose(
        &self,
        target: &Pose,
        seed_rad: &Joints,
        opts: &IkOptions,
    ) -> Result<Joints, IkError> {
        self.ik(&pose_to_isometry(target), seed_rad, opts)
    }
}

/// The description of the shipped VS-068 ([`VS068_URDF_PATH`], embedded), from `base_link` to
/// `flange`, with the caller's tool and options (the cell's arm: a [`CELL_TOOL_Z_M`] tool).
///
/// # Errors
/// As [`RobotDescription::from_urdf`]: never for the embedded file and no options (this
/// module's tests), a [`UrdfError`] for options that name what the arm does not have.
pub fn vs068_description(opts: &LoadOptions<'_>) -> Result<RobotDescription, UrdfError> {
    RobotDescription::from_urdf(VS068_URDF, VS068_URDF_PATH, "base_link", "flange", opts)
}

/// Error twist from `current` to `target`: position difference, then the rotation vector of
/// `R_target * R_current^T`, both in the parent frame.
fn ik_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// The pose of an isometry: position and fixed-axis angles `R = Rz * Ry * Rx`.
pub fn isometry_to_pose(iso: &Isometry3<f64>) -> Pose {
    let (rx, ry, rz) = iso.rotation.euler_angles();
    let p = iso.translation.vector;
    Pose {
        pos_m: [p.x, p.y, p.z],
        rot_rad: [rx, ry, rz],
    }
}

/// The isometry of a pose (fixed-axis angles `R = Rz * Ry * Rx`).
pub fn pose_to_isometry(pose: &Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.pos_m;
    let [rx, ry, rz] = pose.rot_rad;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(rx, ry, rz),
    )
}

/// `angle_rad` wrapped into (-pi, pi].
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let mut a = angle_rad % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    } else if a <= -PI {
        a += 2.0 * PI;
    }
    a
}

/// Component-wise `to - from` as `[dx, dy, dz, drx, dry, drz]` with each angle difference
/// wrapped into (-pi, pi], so that poses on either side of the ±pi wrap compare correctly: the
/// one pose difference of the project (the controller's laws, the simulator's labels and the
/// benchmark's errors all take it).
///
/// This is the difference of the pose *coordinates* the paper servoes (its `r* - r`), not a
/// rotation vector; near the reference orientation (rx = ±pi, ry = 0) small `drz` is a small
/// rotation about the base z axis.
pub fn coord_delta(from: &[f64; POSE_DIM], to: &[f64; POSE_DIM]) -> [f64; POSE_DIM] {
    let mut d = [0.0; POSE_DIM];
    for i in 0..POSE_DIM {
        d[i] = to[i] - from[i];
        if i >= 3 {
            d[i] = wrap_angle(d[i]);
        }
    }
    d
}

/// [`coord_delta`] of two [`Pose`]s.
pub fn pose_delta(from: &Pose, to: &Pose) -> [f64; POSE_DIM] {
    coord_delta(&from.to_array(), &to.to_array())
}

/// Reference flange poses of the cell, each in its own arm's base frame.
///
/// The paper gives A (-320.20, 379.77, -899.64) mm and B (276.70, 364.06, -888.09) mm, both
/// at (180, 0, -180) deg. Its z values are about 1.2 m below the shoulder (J2 at +0.395 m),
/// and this arm reaches at most 0.68 m from J2 to the wrist centre: the paper's base frame is
/// evidently not the arm's mounting flange, and the z values are not reachable with this
/// geometry. This project keeps the paper's x, y and orientation (flange pointing straight
/// down) and sets z to [`reference::REF_Z_M`] = 0.30 m, chosen for a well-conditioned
/// configuration (elbow bent well away from straight, wrist pitch away from zero; Jacobian
/// condition number about 5 with linear rows scaled by 1/0.5 m). The simulated cell mounts
/// each base so that these poses land on the pads' reference positions.
pub mod reference {
    use super::*;

    /// z of both reference flange poses in their base frames, m (see the module docs).
    pub const REF_Z_M: f64 = 0.30;

    /// The paper's reference orientation, (180, 0, -180) deg.
    pub const REF_ROT_RAD: [f64; 3] = [PI, 0.0, -PI];

    /// Arm A's reference flange pose in its base frame.
    pub const POSE_A: Pose = Pose {
        pos_m: [-0.32020, 0.37977, REF_Z_M],
        rot_rad: REF_ROT_RAD,
    };

    /// Arm B's reference flange pose in its base frame.
    pub const POSE_B: Pose = Pose {
        pos_m: [0.27670, 0.36406, REF_Z_M],
        rot_rad: REF_ROT_RAD,
    };

    /// Both reference poses, indexed by arm.
    pub const POSES: [Pose; 2] = [POSE_A, POSE_B];

    /// Arm A's joints at [`POSE_A`] (elbow up, flange down), rad, to about 0.1 deg:
    /// (130.1, 44.5, 96.7, 0, 38.8, 130.1) deg. Solve with [`ArmModel::ik`] for exact values.
    pub const Q_A_APPROX_RAD: Joints = [
        deg(130.13),
        deg(44.5),
        deg(96.7),
        0.0,
        deg(38.8),
        deg(130.13),
    ];
    /// Arm B's joints at [`POSE_B`], approximately: (52.8, 40.2, 105.6, 0, 34.3, 52.8) deg.
    pub const Q_B_APPROX_RAD: Joints = [
        deg(52.77),
        deg(40.2),
        deg(105.6),
        0.0,
        deg(34.3),
        deg(52.77),
    ];

    /// A seed for [`ArmModel::ik`] near the elbow-up, flange-down solution in front of
    /// the arm, for both reference poses (J1 is refined by the iterations).
    pub fn ik_seed(pose: &Pose) -> Joints {
        let j1 = pose.pos_m[1].atan2(pose.pos_m[0]);
        [j1, 0.3, 1.7, 0.0, 1.1, 0.0]
    }
}

/// The VS-068 as hand-coded constants, before the arm came from its URDF: the reference
/// [`ArmModel`] is tested against (`hal/tests/urdf_chains.rs`) and benchmarked beside
/// (`rt-controller/benches/step.rs`). Its flange length, [`handcoded::WRIST_TO_FLANGE_M`] =
/// 0.085 m, is DENSO's 0.080 m plus the cell's tool plate; nothing in the controller or the
/// simulator uses this module.
pub mod handcoded {
    use super::Joints;
    use ipc_types::NUM_JOINTS;
    use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

    /// Base to J2 height, m.
    pub const BASE_TO_J2_M: f64 = 0.395;
    /// Shoulder offset (J1 axis to J2 axis, horizontal), m.
    pub const SHOULDER_OFFSET_M: f64 = 0.030;
    /// Upper arm (J2 to J3), m.
    pub const UPPER_ARM_M: f64 = 0.340;
    /// Elbow offset (J3 axis to the forearm axis), m.
    pub const ELBOW_OFFSET_M: f64 = 0.020;
    /// Forearm (J3 to the wrist centre along the forearm axis), m.
    pub const FOREARM_M: f64 = 0.340;
    /// Wrist centre to the servoed flange frame, m.
    pub const WRIST_TO_FLANGE_M: f64 = 0.085;

    /// Which axis of its own frame a joint turns about.
    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    enum Axis {
        Y,
        Z,
    }

    /// Axis and origin (in the previous link's frame) of each joint.
    const JOINTS: [(Axis, [f64; 3]); NUM_JOINTS] = [
        (Axis::Z, [0.0, 0.0, 0.0]),
        (Axis::Y, [SHOULDER_OFFSET_M, 0.0, BASE_TO_J2_M]),
        (Axis::Y, [0.0, 0.0, UPPER_ARM_M]),
        (Axis::Z, [-ELBOW_OFFSET_M, 0.0, 0.0]),
        (Axis::Y, [0.0, 0.0, FOREARM_M]),
        (Axis::Z, [0.0, 0.0, 0.0]),
    ];

    fn local_axis(axis: Axis) -> Vector3<f64> {
        match axis {
            Axis::Y => Vector3::y(),
            Axis::Z => Vector3::z(),
        }
    }

    fn joint_rotation(axis: Axis, angle_rad: f64) -> UnitQuaternion<f64> {
        match axis {
            Axis::Y => UnitQuaternion::from_euler_angles(0.0, angle_rad, 0.0),
            Axis::Z => UnitQuaternion::from_euler_angles(0.0, 0.0, angle_rad),
        }
    }

    /// Flange frame in the base frame at `q_rad`.
    pub fn fk(q_rad: &Joints) -> Isometry3<f64> {
        fk_and_jacobian(q_rad).0
    }

    /// Geometric Jacobian in the base frame at `q_rad` (rows as [`super::ArmModel::jacobian`]).
    pub fn jacobian(q_rad: &Joints) -> Matrix6<f64> {
        fk_and_jacobian(q_rad).1
    }

    /// Flange frame and Jacobian from one walk down the constants.
    pub fn fk_and_jacobian(q_rad: &Joints) -> (Isometry3<f64>, Matrix6<f64>) {
        let mut axes = [Vector3::zeros(); NUM_JOINTS];
        let mut origins = [Vector3::zeros(); NUM_JOINTS];
        let mut t = Isometry3::identity();
        for (i, (axis, origin)) in JOINTS.iter().enumerate() {
            t *= Translation3::new(origin[0], origin[1], origin[2]);
            axes[i] = t.rotation * local_axis(*axis);
            origins[i] = t.translation.vector;
            t *= joint_rotation(*axis, q_rad[i]);
        }
        let flange = t * Translation3::new(0.0, 0.0, WRIST_TO_FLANGE_M);
        let p_e = flange.translation.vector;
        let mut j = Matrix6::zeros();
        for i in 0..NUM_JOINTS {
            let v = axes[i].cross(&(p_e - origins[i]));
            let col = Vector6::new(v.x, v.y, v.z, axes[i].x, axes[i].y, axes[i].z);
            j.set_column(i, &col);
        }
        (flange, j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    /// Deterministic pseudo-random joints within limits (no rand dependency in hal).
    fn lcg_joints(state: &mut u64, lim: &JointLimits) -> Joints {
        let mut q = [0.0; NUM_JOINTS];
        for (i, qi) in q.iter_mut().enumerate() {
            *state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (*state >> 11) as f64 / (1u64 << 53) as f64;
            *qi = lim.pos_min_rad[i] + u * (lim.pos_max_rad[i] - lim.pos_min_rad[i]);
        }
        q
    }

    #[test]
    fn candle_zero_geometry() {
        use handcoded::*;
        let arm = ArmModel::vs068();
        let t = arm.fk(&[0.0; 6]);
        let p = t.translation.vector;
        let z = BASE_TO_J2_M + UPPER_ARM_M + FOREARM_M + WRIST_TO_FLANGE_M;
        assert!((p - Vector3::new(SHOULDER_OFFSET_M - ELBOW_OFFSET_M, 0.0, z)).norm() < 1e-12);
        assert!(t.rotation.angle() < 1e-12);
    }

    #[test]
    fn the_urdf_model_is_the_hand_coded_arm() {
        let arm = ArmModel::vs068();
        let mut s = 3u64;
        for _ in 0..500 {
            let q = lcg_joints(&mut s, arm.limits());
            let (a, ja) = arm.fk_and_jacobian(&q);
            let (b, jb) = handcoded::fk_and_jacobian(&q);
            assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
            assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
            assert!((ja - jb).amax() < 1e-12);
        }
        let l = arm.limits();
        let want_deg = [
            [-170.0, 170.0],
            [-100.0, 135.0],
            [-120.0, 153.0],
            [-270.0, 270.0],
            [-120.0, 120.0],
            [-360.0, 360.0],
        ];
        for (j, [lo, hi]) in want_deg.iter().enumerate() {
            assert!((l.pos_min_rad[j] - deg(*lo)).abs() < 1e-15, "joint {j}");
            assert!((l.pos_max_rad[j] - deg(*hi)).abs() < 1e-15, "joint {j}");
        }
        assert_eq!(l.vel_max_rad_s, [3.0, 3.0, 3.5, 4.5, 4.5, 7.0]);
        assert_eq!(l.acc_max_rad_s2, VS068_ACC_MAX_RAD_S2);
    }

    #[test]
    fn one_walk_gives_exactly_fk_and_the_jacobian() {
        let mut s = 7u64;
        let arm = ArmModel::vs068();
        for _ in 0..50 {
            let q = lcg_joints(&mut s, arm.limits());
            let (flange, j) = arm.fk_and_jacobian(&q);
            assert_eq!(flange, arm.fk(&q));
            assert_eq!(j, arm.jacobian(&q));
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let mounting = Isometry3::from_parts(
            Translation3::new(0.3, -0.2, 0.1),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 2.0),
        );
        for arm in [ArmModel::vs068(), ArmModel::vs068().with_mounting(mounting)] {
            let mut s = 42u64;
            for _ in 0..200 {
                let q = lcg_joints(&mut s, arm.limits());
                let j = arm.jacobian(&q);
                let h = 1e-6;
                for i in 0..NUM_JOINTS {
                    let mut qp = q;
                    let mut qm = q;
                    qp[i] += h;
                    qm[i] -= h;
                    let tp = arm.fk(&qp);
                    let tm = arm.fk(&qm);
                    let dv = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                    let dw = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                    for r in 0..3 {
                        assert!((j[(r, i)] - dv[r]).abs() < 1e-6, "lin {r},{i} at {q:?}");
                        assert!((j[(r + 3, i)] - dw[r]).abs() < 1e-6, "ang {r},{i} at {q:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn pose_round_trips_through_isometry() {
        let arm = ArmModel::vs068();
        let mut s = 7u64;
        for _ in 0..100 {
            let q = lcg_joints(&mut s, arm.limits());
            let t = arm.fk(&q);
            let back = pose_to_isometry(&arm.pose(&q));
            assert!((t.translation.vector - back.translation.vector).norm() < 1e-12);
            assert!((t.rotation * back.rotation.inverse()).angle() < 1e-9);
        }
    }

    #[test]
    fn pose_convention_is_rz_ry_rx() {
        let pose = Pose {
            pos_m: [0.0; 3],
            rot_rad: [0.3, -0.2, 1.1],
        };
        let r = pose_to_isometry(&pose).rotation.to_rotation_matrix();
        let expect = Rotation3::from_axis_angle(&Vector3::z_axis(), 1.1)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), -0.2)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), 0.3);
        assert!((r.matrix() - expect.matrix()).norm() < 1e-12);
    }

    #[test]
    fn ik_round_trip_from_nearby_seeds() {
        let arm = ArmModel::vs068();
        let opts = IkOptions::default();
        let mut s = 99u64;
        let mut solved = 0;
        for _ in 0..100 {
            let q = lcg_joints(&mut s, arm.limits());
            let target = arm.fk(&q);
            let mut seed = q;
            for (i, v) in seed.iter_mut().enumerate() {
                *v += 0.15 * if i % 2 == 0 { 1.0 } else { -1.0 };
            }
            if let Ok(sol) = arm.ik(&target, &seed, &opts) {
                let got = arm.fk(&sol);
                assert!((got.translation.vector - target.translation.vector).norm() < 1e-8);
                assert!((got.rotation * target.rotation.inverse()).angle() < 1e-8);
                assert!(arm.limits().contains(&sol));
                solved += 1;
            }
        }
        // Random configurations include near-singular ones and limit-clamped seeds.
        assert!(solved >= 90, "solved {solved} of 100");
    }

    #[test]
    fn reference_poses_are_reachable_and_well_conditioned() {
        let arm = ArmModel::vs068();
        let approx = [reference::Q_A_APPROX_RAD, reference::Q_B_APPROX_RAD];
        for (pose, approx) in reference::POSES.into_iter().zip(approx) {
            let q = arm
                .ik_pose(&pose, &reference::ik_seed(&pose), &IkOptions::default())
                .expect("reference pose reachable");
            let d = pose_delta(&pose, &arm.pose(&q));
            assert!(d.iter().all(|v| v.abs() < 1e-8), "{d:?}");
            // Flange z axis points straight down.
            let z = arm.fk(&q).rotation * Vector3::z();
            assert!((z + Vector3::z()).norm() < 1e-8);
            // Elbow bent, wrist pitched: away from both singularities.
            assert!(q[4].abs() > 0.5, "{q:?}");
            for i in 0..NUM_JOINTS {
                assert!((q[i] - approx[i]).abs() < 0.005, "joint {i}: {q:?}");
            }
            let svd = arm.jacobian(&q).svd(false, false);
            let smin = svd.singular_values.min();
            assert!(smin > 0.05, "sigma_min {smin} at {q:?}");
        }
    }

    #[test]
    fn ik_rejects_unreachable_and_non_finite() {
        let arm = ArmModel::vs068();
        let paper_a = Pose {
            pos_m: [-0.32020, 0.37977, -0.89964],
            rot_rad: reference::REF_ROT_RAD,
        };
        let err = arm.ik_pose(
            &paper_a,
            &reference::ik_seed(&paper_a),
            &IkOptions::default(),
        );
        assert!(matches!(err, Err(IkError::NotConverged { .. })));
        let mut bad = paper_a;
        bad.pos_m[0] = f64::NAN;
        assert_eq!(
            arm.ik_pose(&bad, &[0.0; 6], &IkOptions::default()),
            Err(IkError::NonFinite)
        );
    }

    #[test]
    fn pose_delta_wraps_angles() {
        let a = Pose {
            pos_m: [0.0; 3],
            rot_rad: [PI - 0.01, 0.0, -PI + 0.02],
        };
        let b = Pose {
            pos_m: [0.001, 0.0, 0.0],
            rot_rad: [-PI + 0.01, 0.0, PI - 0.02],
        };
        let d = pose_delta(&a, &b);
        assert!((d[0] - 0.001).abs() < 1e-15);
        assert!((d[3] - 0.02).abs() < 1e-12);
        assert!((d[5] + 0.04).abs() < 1e-12);
        assert_eq!(wrap_angle(PI), PI);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-15);
        assert!((wrap_angle(7.0) - (7.0 - 2.0 * PI)).abs() < 1e-15);
    }

    #[test]
    fn limits_contain_and_clamp() {
        let lim = *ArmModel::vs068().limits();
        assert!(lim.contains(&[0.0; 6]));
        let q = [10.0, -10.0, 0.0, 0.0, 0.0, 0.0];
        assert!(!lim.contains(&q));
        let c = lim.clamp(&q);
        assert_eq!(c[0], lim.pos_max_rad[0]);
        assert_eq!(c[1], lim.pos_min_rad[1]);
    }
}
