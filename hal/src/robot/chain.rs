//! The fixed-size serial chain built from a [`RobotDescription`](super::RobotDescription):
//! forward kinematics and the geometric Jacobian for the hard loop.
//!
//! # Representation
//! Each joint is a constant origin isometry (its frame in the previous joint's frame, fixed
//! joints folded in) followed by a rotation about its unit axis, in the joint's own frame:
//! `T(q) = M * O_1 * R(a_1, q_1) * ... * O_N * R(a_N, q_N) * E`, with `M` the mounting and `E`
//! the tip offset. This is the URDF's (and KDL's) own form, not a product of exponentials:
//! the stored numbers are the file's numbers, one to one, so a chain can be audited against
//! its URDF by eye, and the Jacobian's columns (each axis and its origin in the base frame) fall
//! out of the same walk. Screw axes would need the zero-configuration transform of every
//! joint, derived at start-up, and cost the same per cycle.
//!
//! # Contract
//! - Units: rad for joints, m for positions; poses are in the *mounting parent* frame (the
//!   base link's frame for an identity mounting, see [`Chain::with_mounting`]).
//! - [`Chain::fk`], [`Chain::fk_and_jacobian`], [`Chain::jacobian`] and [`Chain::pose`] use
//!   fixed-size nalgebra types only: no allocation, no locks, no panics. A non-finite joint
//!   value gives a non-finite result; nothing checks for it on this path.
//! - The Jacobian is `6 x N`: rows 0..3 the linear velocity of the tip origin, rows 3..6 the
//!   angular velocity of the tip, both in the parent frame, per rad/s of each joint.

use ipc_types::Pose;
use nalgebra::{Isometry3, SMatrix, Unit, UnitQuaternion, Vector3, Vector6};

use crate::kinematics::isometry_to_pose;

/// Position, velocity and effort limits of one joint: the URDF's, possibly tightened by
/// configuration ([`RobotDescription::tighten`](super::RobotDescription::tighten)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimit {
    /// Lowest position, rad.
    pub lower_rad: f64,
    /// Highest position, rad.
    pub upper_rad: f64,
    /// Symmetric velocity limit, rad/s, where the file or the configuration gives one.
    pub velocity_rad_s: Option<f64>,
    /// Symmetric effort limit, N·m, where the file gives one (some vendors' files write 0
    /// for "not published").
    pub effort_nm: Option<f64>,
}

impl JointLimit {
    /// True when `q_rad` lies within the position limits (inclusive).
    pub fn contains(&self, q_rad: f64) -> bool {
        q_rad >= self.lower_rad && q_rad <= self.upper_rad
    }
}

/// A serial chain of `N` revolute joints from a base link to a tip frame.
///
/// Built once at start-up by [`RobotDescription::chain`](super::RobotDescription::chain);
/// `Copy`, no heap. `N` is the joint count the caller's types are sized for (6 for the cell's
/// arms); a description with another count is refused when the chain is built, so nothing on
/// the hard-loop path checks a length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Chain<const N: usize> {
    mounting: Isometry3<f64>,
    origins: [Isometry3<f64>; N],
    axes: [Unit<Vector3<f64>>; N],
    tip: Isometry3<f64>,
    limits: [JointLimit; N],
}

impl<const N: usize> Chain<N> {
    /// The chain of the given joints. Only the description builds chains: it guarantees unit
    /// axes and ordered limits.
    pub(super) fn from_parts(
        origins: [Isometry3<f64>; N],
        axes: [Unit<Vector3<f64>>; N],
        tip: Isometry3<f64>,
        limits: [JointLimit; N],
    ) -> Self {
        Self {
            mounting: Isometry3::identity(),
            origins,
            axes,
            tip,
            limits,
        }
    }

    /// The same chain with its base link at `base_in_parent`: [`Self::fk`] and
    /// [`Self::jacobian`] are then expressed in that parent frame (for example the cell).
    pub fn with_mounting(mut self, base_in_parent: Isometry3<f64>) -> Self {
        self.mounting = base_in_parent;
        self
    }

    /// The base link's pose in the parent frame.
    pub fn mounting(&self) -> &Isometry3<f64> {
        &self.mounting
    }

    /// Joint `i`'s frame at zero position in the previous joint's frame (the base link's frame
    /// for joint 0), fixed joints folded in.
    pub fn joint_origin(&self, i: usize) -> Option<&Isometry3<f64>> {
        self.origins.get(i)
    }

    /// Joint `i`'s unit axis in its own frame.
    pub fn joint_axis(&self, i: usize) -> Option<&Unit<Vector3<f64>>> {
        self.axes.get(i)
    }

    /// The tip frame in the last joint's frame (fixed joints after it and the tool folded in).
    pub fn tip_offset(&self) -> &Isometry3<f64> {
        &self.tip
    }

    /// Per-joint limits, in chain order.
    pub fn limits(&self) -> &[JointLimit; N] {
        &self.limits
    }

    /// True when every joint of `q_rad` lies within its position limits (inclusive).
    pub fn contains(&self, q_rad: &[f64; N]) -> bool {
        self.limits.iter().zip(q_rad).all(|(l, q)| l.contains(*q))
    }

    /// `q_rad` clamped into the position limits.
    pub fn clamp(&self, q_rad: &[f64; N]) -> [f64; N] {
        let mut out = *q_rad;
        for (v, l) in out.iter_mut().zip(&self.limits) {
            *v = v.clamp(l.lower_rad, l.upper_rad);
        }
        out
    }

    /// Tip frame in the parent frame at joint positions `q_rad`.
    pub fn fk(&self, q_rad: &[f64; N]) -> Isometry3<f64> {
        let mut t = self.mounting;
        for ((origin, axis), q) in self.origins.iter().zip(&self.axes).zip(q_rad) {
            t *= origin;
            t *= UnitQuaternion::from_axis_angle(axis, *q);
        }
        t * self.tip
    }

    /// Tip pose in the parent frame: position and the fixed-axis angles of
    /// [`crate::kinematics`] (`R = Rz(rz) * Ry(ry) * Rx(rx)`, each in (-pi, pi]).
    pub fn pose(&self, q_rad: &[f64; N]) -> Pose {
        isometry_to_pose(&self.fk(q_rad))
    }

    /// Geometric Jacobian at `q_rad` (see the module docs for rows and frames).
    pub fn jacobian(&self, q_rad: &[f64; N]) -> SMatrix<f64, 6, N> {
        self.fk_and_jacobian(q_rad).1
    }

    /// [`fk`](Self::fk) and [`jacobian`](Self::jacobian) from one walk down the chain (the hard
    /// loop needs both every cycle); bit-identical to calling the two.
    pub fn fk_and_jacobian(&self, q_rad: &[f64; N]) -> (Isometry3<f64>, SMatrix<f64, 6, N>) {
        let mut axes = [Vector3::zeros(); N];
        let mut origins = [Vector3::zeros(); N];
        let mut t = self.mounting;
        for i in 0..N {
            t *= self.origins[i];
            // The axis and its point in the parent frame, before the joint's own rotation
            // (which leaves both unchanged anyway).
            axes[i] = t.rotation * self.axes[i].into_inner();
            origins[i] = t.translation.vector;
            t *= UnitQuaternion::from_axis_angle(&self.axes[i], q_rad[i]);
        }
        let tip = t * self.tip;
        let p_e = tip.translation.vector;
        let mut j = SMatrix::<f64, 6, N>::zeros();
        for i in 0..N {
            let v = axes[i].cross(&(p_e - origins[i]));
            let col = Vector6::new(v.x, v.y, v.z, axes[i].x, axes[i].y, axes[i].z);
            j.set_column(i, &col);
        }
        (tip, j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn two_link() -> Chain<2> {
        let lim = JointLimit {
            lower_rad: -1.0,
            upper_rad: 2.0,
            velocity_rad_s: Some(1.0),
            effort_nm: None,
        };
        Chain::from_parts(
            [Isometry3::identity(), Isometry3::translation(0.0, 0.0, 0.5)],
            [Vector3::z_axis(), Vector3::y_axis()],
            Isometry3::translation(0.0, 0.0, 0.25),
            [lim, lim],
        )
    }

    #[test]
    fn planar_two_link_by_hand() {
        let c = two_link();
        // J2 at +pi/2 about y tips the 0.25 m link from +z to +x.
        let t = c.fk(&[0.0, core::f64::consts::FRAC_PI_2]);
        let p = t.translation.vector;
        assert!((p - Vector3::new(0.25, 0.0, 0.5)).norm() < 1e-15, "{p}");
        // J1 at +pi/2 about z then swings +x to +y.
        let t = c.fk(&[core::f64::consts::FRAC_PI_2, core::f64::consts::FRAC_PI_2]);
        let p = t.translation.vector;
        assert!((p - Vector3::new(0.0, 0.25, 0.5)).norm() < 1e-15, "{p}");
        let j = c.jacobian(&[0.0, 0.0]);
        // Straight up: J1 moves nothing linearly; J2 (about y) moves the tip along +x at 0.25.
        assert!((j.column(0) - Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)).norm() < 1e-15);
        assert!((j.column(1) - Vector6::new(0.25, 0.0, 0.0, 0.0, 1.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn mounting_is_applied_first() {
        let m = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3),
        );
        let c = two_link();
        let q = [0.4, -0.7];
        let mounted = c.with_mounting(m);
        let a = mounted.fk(&q);
        let b = m * c.fk(&q);
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-15);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-15);
        let (t, j) = mounted.fk_and_jacobian(&q);
        assert_eq!(t, mounted.fk(&q));
        assert_eq!(j, mounted.jacobian(&q));
    }

    #[test]
    fn limits_contain_and_clamp() {
        let c = two_link();
        assert!(c.contains(&[0.0, 2.0]));
        assert!(!c.contains(&[-1.5, 0.0]));
        assert_eq!(c.clamp(&[-1.5, 3.0]), [-1.0, 2.0]);
    }
}
