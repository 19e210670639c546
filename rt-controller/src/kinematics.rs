//! Task-space helpers of the hard loop: pose error, axis selection, the task-space box,
//! damped least squares and condition-number velocity scaling.
//!
//! Forward kinematics and the geometric Jacobian come from [`hal::kinematics::ArmModel`].
//! Everything here is fixed-size nalgebra (`Matrix6`, `Vector6`): no allocation, no panics;
//! the SVD is bounded by an iteration limit and a failure is reported, not unwrapped.
//!
//! # Units
//! A condition number mixes metres and radians unless the Jacobian is normalised first
//! (DESIGN.md section 6): the translational rows are divided by a characteristic length `L`
//! (twists likewise), so that 1 rad/s of rotation weighs as much as `L` m/s of translation.
//! Damping and the condition number both refer to this normalised Jacobian.

use hal::kinematics::wrap_angle;
use ipc_types::POSE_DIM;
use nalgebra::{Matrix6, SVD, UnitQuaternion, Vector3, Vector6};

/// A pose or pose-coordinate vector `[x, y, z, rx, ry, rz]` (m, rad).
pub type PoseVec = [f64; POSE_DIM];

/// Settings of [`dls_solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DlsParams {
    /// Characteristic length, m (see the module docs).
    pub char_length_m: f64,
    /// Damping at a zero smallest singular value.
    pub damping_max: f64,
    /// Damping ramps in below this smallest singular value.
    pub sigma_threshold: f64,
}

/// A damped least-squares solution with the numbers that scheduled it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DlsSolution {
    /// Joint velocities, rad/s.
    pub qd: [f64; 6],
    /// Smallest singular value of the normalised Jacobian.
    pub sigma_min: f64,
    /// Condition number of the normalised Jacobian (infinity when singular).
    pub condition: f64,
    /// Damping `k` used.
    pub damping: f64,
}

/// SVD iteration bound: the 6x6 Golub-Kahan iteration converges in far fewer sweeps.
const SVD_MAX_ITER: usize = 200;

/// Scales the translational rows by `1/L`.
fn normalise(j: &Matrix6<f64>, l: f64) -> Matrix6<f64> {
    let mut jn = *j;
    for r in 0..3 {
        for c in 0..6 {
            jn[(r, c)] /= l;
        }
    }
    jn
}

/// Smallest and largest singular value and the condition number of the normalised `j`.
///
/// Returns `None` when the SVD does not converge or `j` is not finite.
pub fn condition_number(j: &Matrix6<f64>, char_length_m: f64) -> Option<f64> {
    let jn = normalise(j, char_length_m);
    if !jn.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = SVD::try_new(jn, false, false, f64::EPSILON, SVD_MAX_ITER)?;
    let (smin, smax) = min_max(&svd.singular_values);
    Some(if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    })
}

fn min_max(s: &Vector6<f64>) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = 0.0f64;
    for v in s.iter() {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    (lo, hi)
}

/// `q_dot = J^T (J J^T + k^2 I)^-1 x_dot` on the normalised Jacobian, with the damping
/// scheduled on the smallest singular value `s`:
/// `k^2 = (1 - (s / s0)^2) * k_max^2` below the threshold `s0`, zero above.
///
/// `twist` is `[vx, vy, vz, wx, wy, wz]` (m/s, rad/s) in the Jacobian's frame.
///
/// Returns `None` when the SVD does not converge or an input is not finite; the caller halts.
pub fn dls_solve(j: &Matrix6<f64>, twist: &Vector6<f64>, p: &DlsParams) -> Option<DlsSolution> {
    let l = p.char_length_m;
    let jn = normalise(j, l);
    if !jn.iter().all(|v| v.is_finite()) || !twist.iter().all(|v| v.is_finite()) {
        return None;
    }
    // Singular values only (no U, V): they schedule the damping and give the condition
    // number; the solve itself is a Cholesky of the damped 6x6 normal matrix.
    let svd = SVD::try_new(jn, false, false, f64::EPSILON, SVD_MAX_ITER)?;
    let (smin, smax) = min_max(&svd.singular_values);
    let k2 = if smin < p.sigma_threshold {
        let r = smin / p.sigma_threshold;
        (1.0 - r * r) * p.damping_max * p.damping_max
    } else {
        0.0
    };
    let mut xn = *twist;
    for r in 0..3 {
        xn[r] /= l;
    }
    let a = jn * jn.transpose() + Matrix6::identity() * k2;
    let chol = a.cholesky()?;
    let qd = jn.transpose() * chol.solve(&xn);
    if !qd.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(DlsSolution {
        qd: [qd[0], qd[1], qd[2], qd[3], qd[4], qd[5]],
        sigma_min: smin,
        condition: if smin > 0.0 {
            smax / smin
        } else {
            f64::INFINITY
        },
        damping: k2.sqrt(),
    })
}

/// MoveIt Servo's velocity scale for a condition number: 1 up to `decel`, falling linearly
/// to 0 at `halt`, 0 beyond (and for a non-finite number).
pub fn condition_scale(condition: f64, decel: f64, halt: f64) -> f64 {
    if !condition.is_finite() || condition >= halt {
        0.0
    } else if condition <= decel {
        1.0
    } else {
        (halt - condition) / (halt - decel)
    }
}

/// Twist that moves `current` toward `target`: the position difference, then the rotation
/// vector of `R_target * R_current^T` (base frame), matching the geometric Jacobian.
pub fn pose_error(target: &PoseVec, current: &PoseVec) -> Vector6<f64> {
    let rt = UnitQuaternion::from_euler_angles(target[3], target[4], target[5]);
    let rc = UnitQuaternion::from_euler_angles(current[3], current[4], current[5]);
    let w: Vector3<f64> = (rt * rc.inverse()).scaled_axis();
    Vector6::new(
        target[0] - current[0],
        target[1] - current[1],
        target[2] - current[2],
        w.x,
        w.y,
        w.z,
    )
}

/// `pose` with the rotation `w` (rotation vector, base frame) applied: `R' = exp(w) R`.
pub fn rotate_pose(pose: &PoseVec, w: &Vector3<f64>) -> PoseVec {
    let r = UnitQuaternion::from_euler_angles(pose[3], pose[4], pose[5]);
    let r2 = UnitQuaternion::from_scaled_axis(*w) * r;
    let (rx, ry, rz) = r2.euler_angles();
    [pose[0], pose[1], pose[2], rx, ry, rz]
}

/// Component-wise `to - from`, angles wrapped into (-pi, pi].
pub fn coord_delta(from: &PoseVec, to: &PoseVec) -> PoseVec {
    let mut d = [0.0; POSE_DIM];
    for k in 0..POSE_DIM {
        d[k] = to[k] - from[k];
        if k >= 3 {
            d[k] = wrap_angle(d[k]);
        }
    }
    d
}

/// Component-wise `pose + delta`, angles wrapped.
pub fn coord_add(pose: &PoseVec, delta: &PoseVec) -> PoseVec {
    let mut out = [0.0; POSE_DIM];
    for k in 0..POSE_DIM {
        out[k] = pose[k] + delta[k];
        if k >= 3 {
            out[k] = wrap_angle(out[k]);
        }
    }
    out
}

/// Axis selection: the components of `target` whose [`ipc_types::axis`] bit is not in `mask`
/// are replaced by the reference's, so that the held axes are regulated back to it.
pub fn select_axes(target: &PoseVec, reference: &PoseVec, mask: u8) -> PoseVec {
    let mut out = *target;
    for k in 0..POSE_DIM {
        if mask & (1 << k) == 0 {
            out[k] = reference[k];
        }
    }
    out
}

/// `target` clamped into `reference ± half` component-wise (angles on the short way).
/// Returns the clamped target and whether anything changed.
pub fn clamp_box(target: &PoseVec, reference: &PoseVec, half: &PoseVec) -> (PoseVec, bool) {
    let d = coord_delta(reference, target);
    let mut clamped = false;
    let mut dc = [0.0; POSE_DIM];
    for k in 0..POSE_DIM {
        // A tolerance of a femtometre keeps round-off on the boundary from counting.
        let lim = half[k] + 1e-15;
        dc[k] = d[k].clamp(-half[k], half[k]);
        if d[k].abs() > lim {
            clamped = true;
        }
    }
    if !clamped {
        return (*target, false);
    }
    (coord_add(reference, &dc), true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;
    use hal::kinematics::{ArmModel, IkOptions, reference};

    fn params() -> DlsParams {
        DlsParams {
            char_length_m: 0.3,
            damping_max: 0.05,
            sigma_threshold: 0.04,
        }
    }

    fn ref_q(arm: usize) -> [f64; 6] {
        let model = ArmModel::vs068();
        let pose = reference::POSES[arm];
        model
            .ik_pose(&pose, &reference::ik_seed(&pose), &IkOptions::default())
            .expect("reference reachable")
    }

    #[test]
    fn dls_inverts_a_well_conditioned_jacobian() {
        let model = ArmModel::vs068();
        for arm in 0..2 {
            let q = ref_q(arm);
            let j = model.jacobian(&q);
            let twist = Vector6::new(0.01, -0.02, 0.005, 0.03, -0.01, 0.02);
            let sol = dls_solve(&j, &twist, &params()).expect("solvable");
            assert_eq!(sol.damping, 0.0, "no damping away from singularities");
            let back = j * Vector6::from_row_slice(&sol.qd);
            assert!((back - twist).norm() < 1e-10, "{back:?}");
            assert!(
                sol.condition < 17.0,
                "reference pose condition {}",
                sol.condition
            );
            assert!(condition_number(&j, 0.3).expect("finite") - sol.condition < 1e-9);
        }
    }

    #[test]
    fn dls_stays_bounded_at_a_singularity() {
        let model = ArmModel::vs068();
        // Wrist singularity: J5 = 0 aligns J4 and J6.
        let q = [0.0, 0.3, 1.2, 0.0, 0.0, 0.0];
        let j = model.jacobian(&q);
        let twist = Vector6::new(0.0, 0.0, 0.0, 0.1, 0.1, 0.0);
        let sol = dls_solve(&j, &twist, &params()).expect("solvable");
        assert!(sol.sigma_min < 1e-9);
        assert!(sol.condition > 1e6);
        assert!((sol.damping - 0.05).abs() < 1e-6);
        let norm: f64 = sol.qd.iter().map(|v| v * v).sum::<f64>().sqrt();
        // |q_dot| <= |x_n| / (2 k) for damped least squares.
        assert!(norm <= twist.norm() / (2.0 * 0.05) + 1e-9, "{norm}");
    }

    #[test]
    fn dls_rejects_non_finite() {
        let j = Matrix6::<f64>::identity();
        let twist = Vector6::new(f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert!(dls_solve(&j, &twist, &params()).is_none());
        let mut jb = j;
        jb[(2, 2)] = f64::INFINITY;
        assert!(dls_solve(&jb, &Vector6::zeros(), &params()).is_none());
        assert!(condition_number(&jb, 0.3).is_none());
    }

    #[test]
    fn condition_scale_follows_moveit() {
        assert_eq!(condition_scale(5.0, 17.0, 30.0), 1.0);
        assert_eq!(condition_scale(17.0, 17.0, 30.0), 1.0);
        assert!((condition_scale(23.5, 17.0, 30.0) - 0.5).abs() < 1e-12);
        assert_eq!(condition_scale(30.0, 17.0, 30.0), 0.0);
        assert_eq!(condition_scale(f64::INFINITY, 17.0, 30.0), 0.0);
        assert_eq!(condition_scale(f64::NAN, 17.0, 30.0), 0.0);
    }

    #[test]
    fn pose_error_is_a_base_frame_rotation_vector() {
        let current = [0.1, 0.2, 0.3, PI, 0.0, -PI];
        let mut target = current;
        target[0] += 0.001;
        target[5] = wrap_angle(target[5] + 0.01);
        let e = pose_error(&target, &current);
        assert!((e[0] - 0.001).abs() < 1e-15);
        assert!(e[3].abs() < 1e-12 && e[4].abs() < 1e-12);
        assert!((e[5] - 0.01).abs() < 1e-12, "{e:?}");
        let back = rotate_pose(&current, &Vector3::new(e[3], e[4], e[5]));
        let d = coord_delta(&target, &back);
        assert!(d[3..].iter().all(|v| v.abs() < 1e-12), "{d:?}");
    }

    #[test]
    fn selection_holds_the_inactive_axes_at_the_reference() {
        let reference = [0.0, 0.0, 0.2, PI, 0.0, -PI];
        let target = [0.003, -0.002, 0.25, 3.0, 0.1, -3.1];
        let s = select_axes(&target, &reference, ipc_types::axis::PAPER);
        assert_eq!(s, [0.003, -0.002, 0.2, PI, 0.0, -3.1]);
    }

    #[test]
    fn box_clamps_across_the_angle_wrap() {
        let reference = [0.0, 0.0, 0.2, PI, 0.0, -PI];
        let half = [0.005, 0.005, 0.0, 0.0, 0.0, 5f64.to_radians()];
        let inside = [0.004, -0.004, 0.2, PI, 0.0, PI - 4f64.to_radians()];
        assert_eq!(clamp_box(&inside, &reference, &half), (inside, false));
        let outside = [0.009, -0.02, 0.2, PI, 0.0, PI - 9f64.to_radians()];
        let (c, changed) = clamp_box(&outside, &reference, &half);
        assert!(changed);
        assert!((c[0] - 0.005).abs() < 1e-15 && (c[1] + 0.005).abs() < 1e-15);
        let drz = coord_delta(&reference, &c)[5];
        assert!((drz + 5f64.to_radians()).abs() < 1e-12, "{drz}");
    }
}
