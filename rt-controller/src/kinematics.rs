//! Task-space helpers of the hard loop: pose error, axis selection, the task-space box,
//! damped least squares and condition-number velocity scaling.
//!
//! Forward kinematics and the geometric Jacobian come from [`hal::kinematics::ArmModel`].
//! Everything here is fixed-size (`Matrix6`, `Vector6`, arrays): no allocation, no panics,
//! every loop has a fixed bound, and a failure is reported, not unwrapped.
//!
//! # Units
//! A condition number mixes metres and radians unless the Jacobian is normalised first
//! (docs/design.md section 6): the translational rows are divided by a characteristic length `L`
//! (twists likewise), so that 1 rad/s of rotation weighs as much as `L` m/s of translation.
//! Damping and the condition number both refer to this normalised Jacobian.
//!
//! # Singular values
//! The damping schedule and the condition number need the smallest and largest singular value
//! of the normalised Jacobian `Jn` every cycle. They come from a one-sided (Hestenes) Jacobi
//! SVD, `Jn V = B` with `V` orthogonal and the columns of `B` orthogonal, their norms the
//! singular values. It starts from the previous cycle's `V` ([`SvdWarmStart`], one per arm):
//! the Jacobian moves little in one period, so one sweep confirms an unchanged Jacobian and
//! two to four finish one a cycle along (the tests: a path through the wrist and elbow
//! singularities at 1e-4 rad a cycle), against four to seven from the identity. On the 2-core
//! VM of the README, nalgebra's bidiagonal SVD takes about 1.7 us; a whole solve here about
//! 0.25 us for an unchanged Jacobian and 0.7 to 0.9 us for a moving one or a cold start, the
//! rotating sweeps being most of it (`benches/step.rs`). The same `B`, `V` give the damped solve
//! (`q_dot = V (S^2 + k^2 I)^-1 B^T x`), so no normal matrix is formed.
//!
//! The sweeps end when a whole sweep finds every column pair orthogonal to within
//! `JACOBI_TOL` (`|b_i . b_j| <= tol |b_i| |b_j|`). Then the Gram matrix `B^T B` is
//! `D^1/2 (I + E) D^1/2` with `D` its diagonal and `|E_ij| <= tol`, `||E|| <= 5 tol`, so
//! (Ostrowski) each sorted column norm is within a relative `2.5 tol` (`2.5e-13`) of the true
//! singular value, up to a warm start's departure from orthogonality (kept below `4e-15`, a
//! relative `2e-15`) and the rounding of forming `B` (an absolute `~1e-15 sigma_max`; the
//! tests see at most `5e-16 sigma_max` against nalgebra). The estimate therefore
//! cannot under-damp near a singularity by more than that. Should the sweeps not finish
//! within their bound, the step falls back to nalgebra's SVD and a Cholesky solve
//! ([`dls_solve_reference`]), which the tests also compare against.

pub use hal::kinematics::coord_delta;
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

/// Reference SVD's iteration bound: the 6x6 Golub-Kahan iteration converges in far fewer.
const SVD_MAX_ITER: usize = 200;

/// Jacobi sweeps at most (each 15 column pairs, about 0.3 us when every pair rotates). The
/// tests see at most 7 from the identity (the last one only confirms) and 5 from a start one
/// joint step of 2 mrad on every joint away; past the bound the nalgebra SVD takes over.
const JACOBI_MAX_SWEEPS: u32 = 12;

/// Relative orthogonality at which a column pair is left alone: far above the rounding of a
/// 6-term dot product (`6 eps ~ 1.3e-15`), far below what the damping or the condition
/// number can tell apart.
const JACOBI_TOL: f64 = 1e-13;

/// The 15 column pairs of a sweep in five rounds of three disjoint pairs (round-robin), so
/// that the three rotations of a round do not wait for each other.
const PAIRS: [(usize, usize); 15] = [
    (0, 1),
    (2, 5),
    (3, 4),
    (0, 2),
    (1, 3),
    (4, 5),
    (0, 3),
    (2, 4),
    (1, 5),
    (0, 4),
    (3, 5),
    (1, 2),
    (0, 5),
    (1, 4),
    (2, 3),
];

/// Six columns of six: `m[c][r]`, the layout of nalgebra's `Matrix6` storage.
type Cols = [[f64; 6]; 6];

const IDENTITY: Cols = {
    let mut m = [[0.0; 6]; 6];
    let mut i = 0;
    while i < 6 {
        m[i][i] = 1.0;
        i += 1;
    }
    m
};

/// The right singular vectors of one arm's normalised Jacobian from the last cycle, where the
/// next cycle's Jacobi sweeps start. Any value is safe: it is checked before use, repaired
/// when rounding has made it drift, replaced by the identity when it is not nearly
/// orthonormal; a poor start only costs sweeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SvdWarmStart {
    v: Cols,
}

impl SvdWarmStart {
    /// A cold start (the identity).
    pub const fn new() -> Self {
        Self { v: IDENTITY }
    }

    /// Forgets the last cycle (after a fault or a long pause nothing is lost but sweeps).
    pub fn reset(&mut self) {
        self.v = IDENTITY;
    }
}

impl Default for SvdWarmStart {
    fn default() -> Self {
        Self::new()
    }
}

/// `Jn V = B`: `V` orthogonal, the columns of `B` orthogonal with squared norms `s2`.
struct JacobiSvd {
    b: Cols,
    v: Cols,
    s2: [f64; 6],
    /// Sweeps run, the confirming one included (the tests hold them to a bound).
    #[cfg(test)]
    sweeps: u32,
}

#[inline(always)]
fn dot(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    (a[0] * b[0] + a[1] * b[1]) + (a[2] * b[2] + a[3] * b[3]) + (a[4] * b[4] + a[5] * b[5])
}

/// Columns `i`, `j` of `m` become `c m_i - s m_j` and `s m_i + c m_j`.
#[inline(always)]
fn rotate(m: &mut Cols, i: usize, j: usize, c: f64, s: f64) {
    let (mi, mj) = (m[i], m[j]);
    for k in 0..6 {
        m[i][k] = c * mi[k] - s * mj[k];
        m[j][k] = s * mi[k] + c * mj[k];
    }
}

/// Departure from orthonormality, `max |V^T V - I|`, up to which a warm start is used as it
/// is: a few roundings of a 6-term dot product, a relative `2e-15` on the singular values.
const ORTHO_AS_IS: f64 = 4e-15;

/// Departure up to which one Newton-Schulz step `V (3I - V^T V) / 2` repairs a warm start
/// (it leaves `0.75 e^2`, below rounding): the drift of rotations over many cycles. Beyond,
/// the start is not a last cycle's `V` and the identity replaces it.
const ORTHO_REPAIR: f64 = 1e-8;

/// `v` kept orthonormal to within rounding (see [`ORTHO_AS_IS`], [`ORTHO_REPAIR`]); `false`
/// when it is beyond repair (NaN included) and must not be used.
fn orthonormalise(v: &mut Cols) -> bool {
    if !v.iter().flatten().all(|x| x.is_finite()) {
        return false;
    }
    let mut g = [[0.0; 6]; 6];
    let mut e = 0.0f64;
    for i in 0..6 {
        for k in 0..=i {
            let d = dot(&v[i], &v[k]);
            g[i][k] = d;
            g[k][i] = d;
            e = e.max(if i == k { d - 1.0 } else { d }.abs());
        }
    }
    if e <= ORTHO_AS_IS {
        return true;
    }
    if e > ORTHO_REPAIR {
        return false;
    }
    // V H with H = (3I - G) / 2 = 1.5 I - G / 2 (G symmetric, so g[c] is column c).
    let w = *v;
    for (c, vc) in v.iter_mut().enumerate() {
        for (r, x) in vc.iter_mut().enumerate() {
            let mut acc = 1.5 * w[c][r];
            for (wk, gkc) in w.iter().zip(g[c].iter()) {
                acc -= 0.5 * gkc * wk[r];
            }
            *x = acc;
        }
    }
    true
}

/// One-sided Jacobi SVD of the finite `jn`, started from `warm`. `None` when the sweeps do
/// not converge within [`JACOBI_MAX_SWEEPS`] or a norm is not finite (overflow).
fn jacobi_svd(jn: &Matrix6<f64>, warm: &SvdWarmStart) -> Option<JacobiSvd> {
    let mut v = warm.v;
    if !orthonormalise(&mut v) {
        v = IDENTITY;
    }
    let jc: &Cols = &jn.data.0;
    let mut b = [[0.0; 6]; 6];
    for (bc, vc) in b.iter_mut().zip(v.iter()) {
        for (k, jk) in jc.iter().enumerate() {
            for r in 0..6 {
                bc[r] += jk[r] * vc[k];
            }
        }
    }
    // Squared column norms, recomputed after each rotation (never updated by formula, which
    // would cost a small singular value its accuracy): fresh for the final sweep's test.
    let mut s2 = [0.0; 6];
    for (s, bc) in s2.iter_mut().zip(b.iter()) {
        *s = dot(bc, bc);
    }
    let mut sweeps = 0;
    let mut converged = false;
    while sweeps < JACOBI_MAX_SWEEPS {
        sweeps += 1;
        let mut rotated = false;
        for &(i, j) in PAIRS.iter() {
            let (alpha, beta) = (s2[i], s2[j]);
            let gamma = dot(&b[i], &b[j]);
            // |gamma| <= tol sqrt(alpha beta), squared; also skips zero columns (0 <= 0).
            if gamma * gamma <= JACOBI_TOL * JACOBI_TOL * alpha * beta {
                continue;
            }
            rotated = true;
            // The rotation that zeroes b_i . b_j, the smaller of the two angles.
            let zeta = (beta - alpha) / (2.0 * gamma);
            let (c, s) = if zeta.abs() < 1e4 {
                let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
                let c = 1.0 / (1.0 + t * t).sqrt();
                (c, c * t)
            } else {
                // Small angles (the late sweeps, most warm ones): with u = 1/(2 zeta),
                // |u| <= 5e-5, t = u - u^3 (+ 2u^5) and c = 1/sqrt(1 + t^2) =
                // 1 - t^2/2 + 3t^4/8 (- 5t^6/16), both to below 1e-21: the rotation stays
                // orthogonal to rounding, without a square root or a second division.
                let u = 0.5 / zeta;
                let t = u - u * u * u;
                let t2 = t * t;
                let c = 1.0 - 0.5 * t2 + 0.375 * t2 * t2;
                (c, c * t)
            };
            rotate(&mut b, i, j, c, s);
            rotate(&mut v, i, j, c, s);
            s2[i] = dot(&b[i], &b[i]);
            s2[j] = dot(&b[j], &b[j]);
        }
        if !rotated {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    if !s2.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(JacobiSvd {
        b,
        v,
        s2,
        #[cfg(test)]
        sweeps,
    })
}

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

fn min_max(s: &[f64]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = 0.0f64;
    for v in s.iter() {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    (lo, hi)
}

fn condition_of(smin: f64, smax: f64) -> f64 {
    if smin > 0.0 {
        smax / smin
    } else {
        f64::INFINITY
    }
}

/// `k^2` for the smallest singular value `smin` (see [`dls_solve`]).
fn damping_squared(smin: f64, p: &DlsParams) -> f64 {
    if smin < p.sigma_threshold {
        let r = smin / p.sigma_threshold;
        (1.0 - r * r) * p.damping_max * p.damping_max
    } else {
        0.0
    }
}

/// Smallest and largest singular value of the normalised `j` (Jacobi, started from `warm`,
/// which is not updated: this is for probes beside the cycle's own decomposition).
///
/// Returns `None` when `j` is not finite or neither Jacobi nor the fallback SVD converges.
pub fn singular_value_range(
    j: &Matrix6<f64>,
    char_length_m: f64,
    warm: &SvdWarmStart,
) -> Option<(f64, f64)> {
    let jn = normalise(j, char_length_m);
    if !jn.iter().all(|v| v.is_finite()) {
        return None;
    }
    match jacobi_svd(&jn, warm) {
        Some(d) => {
            let (lo, hi) = min_max(&d.s2);
            Some((lo.sqrt(), hi.sqrt()))
        }
        None => svd_range(&jn),
    }
}

/// Condition number of the normalised `j` (infinity when singular); see
/// [`singular_value_range`].
pub fn condition_number(j: &Matrix6<f64>, char_length_m: f64, warm: &SvdWarmStart) -> Option<f64> {
    let (smin, smax) = singular_value_range(j, char_length_m, warm)?;
    Some(condition_of(smin, smax))
}

/// nalgebra's SVD, singular values only.
fn svd_range(jn: &Matrix6<f64>) -> Option<(f64, f64)> {
    let svd = SVD::try_new(*jn, false, false, f64::EPSILON, SVD_MAX_ITER)?;
    let s = &svd.singular_values;
    Some(min_max(s.as_slice()))
}

/// `q_dot = J^T (J J^T + k^2 I)^-1 x_dot` on the normalised Jacobian, with the damping
/// scheduled on the smallest singular value `s`:
/// `k^2 = (1 - (s / s0)^2) * k_max^2` below the threshold `s0`, zero above.
///
/// `twist` is `[vx, vy, vz, wx, wy, wz]` (m/s, rad/s) in the Jacobian's frame. The
/// decomposition starts from `warm` and leaves this cycle's there (reset on failure); pass a
/// fresh [`SvdWarmStart`] for a one-off solve.
///
/// Returns `None` when an input or the result is not finite or no decomposition converges;
/// the caller halts.
pub fn dls_solve(
    j: &Matrix6<f64>,
    twist: &Vector6<f64>,
    p: &DlsParams,
    warm: &mut SvdWarmStart,
) -> Option<DlsSolution> {
    let l = p.char_length_m;
    let jn = normalise(j, l);
    if !jn.iter().all(|v| v.is_finite()) || !twist.iter().all(|v| v.is_finite()) {
        return None;
    }
    let Some(d) = jacobi_svd(&jn, warm) else {
        warm.reset();
        return dls_solve_reference(j, twist, p);
    };
    let (s2min, s2max) = min_max(&d.s2);
    let (smin, smax) = (s2min.sqrt(), s2max.sqrt());
    let k2 = damping_squared(smin, p);
    let mut xn = [twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]];
    for x in xn.iter_mut().take(3) {
        *x /= l;
    }
    // Jn = U S V^T with B = U S: Jn^T (Jn Jn^T + k^2)^-1 x = V (S^2 + k^2)^-1 B^T x. A zero
    // singular value with zero damping gives 0/0 and is refused below, as the Cholesky
    // factor of a singular normal matrix would be.
    let mut qd = [0.0; 6];
    for i in 0..6 {
        let y = dot(&d.b[i], &xn) / (d.s2[i] + k2);
        for (q, vi) in qd.iter_mut().zip(d.v[i].iter()) {
            *q += vi * y;
        }
    }
    if !qd.iter().all(|v| v.is_finite()) {
        warm.reset();
        return None;
    }
    warm.v = d.v;
    Some(DlsSolution {
        qd,
        sigma_min: smin,
        condition: condition_of(smin, smax),
        damping: k2.sqrt(),
    })
}

/// [`dls_solve`] the way it was first written: nalgebra's SVD for the singular values, then a
/// Cholesky factor of the damped normal matrix. About 2 us a call; the fallback when the
/// Jacobi sweeps do not converge, and the reference the tests hold the fast path to.
///
/// Returns `None` when an input or the result is not finite, or the SVD or the Cholesky
/// factorisation fails.
pub fn dls_solve_reference(
    j: &Matrix6<f64>,
    twist: &Vector6<f64>,
    p: &DlsParams,
) -> Option<DlsSolution> {
    let l = p.char_length_m;
    let jn = normalise(j, l);
    if !jn.iter().all(|v| v.is_finite()) || !twist.iter().all(|v| v.is_finite()) {
        return None;
    }
    let (smin, smax) = svd_range(&jn)?;
    let k2 = damping_squared(smin, p);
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
        condition: condition_of(smin, smax),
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
            let sol = dls_solve(&j, &twist, &params(), &mut SvdWarmStart::new()).expect("solvable");
            assert_eq!(sol.damping, 0.0, "no damping away from singularities");
            let back = j * Vector6::from_row_slice(&sol.qd);
            assert!((back - twist).norm() < 1e-10, "{back:?}");
            assert!(
                sol.condition < 17.0,
                "reference pose condition {}",
                sol.condition
            );
            let c = condition_number(&j, 0.3, &SvdWarmStart::new()).expect("finite");
            assert!((c - sol.condition).abs() < 1e-9);
        }
    }

    #[test]
    fn dls_stays_bounded_at_a_singularity() {
        let model = ArmModel::vs068();
        // Wrist singularity: J5 = 0 aligns J4 and J6.
        let q = [0.0, 0.3, 1.2, 0.0, 0.0, 0.0];
        let j = model.jacobian(&q);
        let twist = Vector6::new(0.0, 0.0, 0.0, 0.1, 0.1, 0.0);
        let sol = dls_solve(&j, &twist, &params(), &mut SvdWarmStart::new()).expect("solvable");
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
        let mut warm = SvdWarmStart::new();
        assert!(dls_solve(&j, &twist, &params(), &mut warm).is_none());
        assert!(dls_solve_reference(&j, &twist, &params()).is_none());
        let mut jb = j;
        jb[(2, 2)] = f64::INFINITY;
        assert!(dls_solve(&jb, &Vector6::zeros(), &params(), &mut warm).is_none());
        assert!(dls_solve_reference(&jb, &Vector6::zeros(), &params()).is_none());
        assert!(condition_number(&jb, 0.3, &warm).is_none());
    }

    /// xorshift64*: deterministic, no dependency.
    struct Rng(u64);
    impl Rng {
        fn unit(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.unit()
        }
    }

    /// J3 at which the forearm (with its elbow offset) lines up with the upper arm.
    fn elbow_stretched() -> f64 {
        hal::kinematics::handcoded::ELBOW_OFFSET_M.atan2(hal::kinematics::handcoded::FOREARM_M)
    }

    /// Random joint vectors within the limits; every third one with the wrist (q5), the
    /// elbow (q3) or both put at or near their singularity.
    fn configurations(n: usize) -> Vec<[f64; 6]> {
        let lim = *hal::kinematics::ArmModel::vs068().limits();
        let near = [0.0, 1e-12, -1e-9, 1e-6, -1e-4, 1e-3, -0.01, 0.03];
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let mut out = Vec::with_capacity(n);
        for i in 0..n {
            let mut q = [0.0; 6];
            for (k, v) in q.iter_mut().enumerate() {
                *v = rng.range(lim.pos_min_rad[k], lim.pos_max_rad[k]);
            }
            let d = near[i / 3 % near.len()];
            match i % 6 {
                1 => q[4] = d,
                3 => q[2] = elbow_stretched() + d,
                5 => {
                    q[4] = d;
                    q[2] = elbow_stretched() - d;
                }
                _ => {}
            }
            out.push(q);
        }
        out
    }

    fn reference_range(j: &Matrix6<f64>, l: f64) -> (f64, f64) {
        let svd = SVD::new(normalise(j, l), false, false);
        min_max(svd.singular_values.as_slice())
    }

    /// Both methods are backward stable: each singular value carries an absolute error of a
    /// few `eps * sigma_max`, so a relative bound holds only for values well above that.
    fn assert_close(what: &str, got: f64, want: f64, smax: f64, q: &[f64; 6]) {
        let tol = 1e-9 * want + 1e-13 * smax;
        assert!(
            (got - want).abs() <= tol,
            "{what} {got:e} vs SVD {want:e} (diff {:e}, tol {tol:e}) at q = {q:?}",
            (got - want).abs()
        );
    }

    #[test]
    fn jacobi_singular_values_match_the_svd_cold_and_warm() {
        let model = ArmModel::vs068();
        let l = 0.3;
        let mut max_cold = 0;
        let mut max_warm = 0;
        let mut nearly_singular = 0;
        for q in configurations(3000) {
            let j = model.jacobian(&q);
            let (rmin, rmax) = reference_range(&j, l);
            if rmin < 1e-6 * rmax {
                nearly_singular += 1;
            }
            let jn = normalise(&j, l);
            let cold = jacobi_svd(&jn, &SvdWarmStart::new()).expect("cold start converges");
            max_cold = max_cold.max(cold.sweeps);
            // Warm: the decomposition a small joint step away, as one cycle earlier.
            let mut q0 = q;
            for v in q0.iter_mut() {
                *v -= 2e-3;
            }
            let w0 = jacobi_svd(&normalise(&model.jacobian(&q0), l), &SvdWarmStart::new())
                .expect("converges");
            let warm = SvdWarmStart { v: w0.v };
            let hot = jacobi_svd(&jn, &warm).expect("warm start converges");
            max_warm = max_warm.max(hot.sweeps);
            for d in [&cold, &hot] {
                let (lo, hi) = min_max(&d.s2);
                assert_close("sigma_min", lo.sqrt(), rmin, rmax, &q);
                assert_close("sigma_max", hi.sqrt(), rmax, rmax, &q);
            }
            let (smin, smax) = singular_value_range(&j, l, &warm).expect("finite");
            let c = condition_number(&j, l, &warm).expect("finite");
            assert_eq!(c, condition_of(smin, smax));
            // Past 1e6 both are far beyond any halt threshold; below, relative 1e-6.
            let cref = condition_of(rmin, rmax);
            if cref < 1e6 {
                assert!(
                    (c - cref).abs() <= 1e-6 * cref,
                    "condition {c} vs {cref} at {q:?}"
                );
            } else {
                assert!(c > 1e5, "condition {c} vs {cref} at {q:?}");
            }
        }
        assert!(
            nearly_singular > 100,
            "{nearly_singular} near-singular cases"
        );
        assert!(max_cold <= 10, "cold start took {max_cold} sweeps");
        assert!(max_warm <= 5, "warm start took {max_warm} sweeps");
    }

    #[test]
    fn damping_and_solution_follow_the_svd_schedule() {
        let model = ArmModel::vs068();
        let p = params();
        let mut rng = Rng(7);
        let mut warm = SvdWarmStart::new();
        let mut damped = 0;
        for q in configurations(3000) {
            let j = model.jacobian(&q);
            let twist = Vector6::from_fn(|_, _| rng.range(-0.1, 0.1));
            let fast = dls_solve(&j, &twist, &p, &mut warm).expect("solvable");
            let slow = dls_solve_reference(&j, &twist, &p).expect("solvable");
            // Never less damping than the SVD schedules, to within round-off.
            assert!(
                fast.damping >= slow.damping - 1e-9,
                "damping {} vs SVD {} at {q:?}",
                fast.damping,
                slow.damping
            );
            assert!((fast.damping - slow.damping).abs() <= 1e-9, "{q:?}");
            if slow.damping > 0.0 {
                damped += 1;
            }
            let a = Vector6::from_row_slice(&fast.qd);
            let b = Vector6::from_row_slice(&slow.qd);
            // Undamped and ill-conditioned, both solves amplify round-off by the condition
            // number; damped, the solution is well defined.
            let scale = if slow.damping > 0.0 {
                1.0
            } else {
                slow.condition
            };
            assert!(
                (a - b).norm() <= 1e-10 * scale * b.norm().max(1e-3),
                "qd {a:?} vs {b:?} at {q:?}"
            );
        }
        assert!(damped > 100, "{damped} damped cases");
    }

    #[test]
    fn a_degenerate_warm_start_costs_sweeps_not_correctness() {
        let model = ArmModel::vs068();
        let q = ref_q(0);
        let j = model.jacobian(&q);
        let twist = Vector6::new(0.01, -0.02, 0.005, 0.03, -0.01, 0.02);
        let want = dls_solve_reference(&j, &twist, &params()).expect("solvable");
        for v in [[[f64::NAN; 6]; 6], [[0.0; 6]; 6], [[1.0; 6]; 6], {
            let mut m = IDENTITY;
            m[0] = [0.6, 0.8, 0.0, 0.0, 0.0, 0.0];
            m[1] = [1.6, 0.0, 2.0, 0.0, 0.0, 0.0];
            m
        }] {
            let mut warm = SvdWarmStart { v };
            let got = dls_solve(&j, &twist, &params(), &mut warm).expect("solvable");
            assert!((got.condition - want.condition).abs() < 1e-9 * want.condition);
            let d = Vector6::from_row_slice(&got.qd) - Vector6::from_row_slice(&want.qd);
            assert!(d.norm() < 1e-12, "{d:?}");
            let mut left = warm.v;
            assert!(orthonormalise(&mut left), "left a usable start");
            assert_eq!(left, warm.v, "left an orthonormal start");
        }
    }

    #[test]
    fn warm_starts_follow_a_path_through_the_wrist_and_elbow_singularities() {
        // As in the loop: one start carried from cycle to cycle, here through q5 = 0 and the
        // stretched elbow, 1e-4 rad a cycle (0.1 rad/s at 1 kHz).
        let model = ArmModel::vs068();
        let p = params();
        let mut warm = SvdWarmStart::new();
        let mut q = [0.2, 0.4, elbow_stretched() + 0.3, 0.5, 0.3, -0.4];
        let twist = Vector6::new(0.02, -0.01, 0.03, 0.1, -0.05, 0.08);
        dls_solve(&model.jacobian(&q), &twist, &p, &mut warm).expect("solvable");
        let mut sweeps_max = 0;
        for k in 0..6000 {
            q[4] -= 1e-4;
            q[2] -= 1e-4;
            q[0] += 3e-5 * (k as f64 * 1e-3).cos();
            let j = model.jacobian(&q);
            let jn = normalise(&j, p.char_length_m);
            sweeps_max = sweeps_max.max(jacobi_svd(&jn, &warm).expect("converges").sweeps);
            let fast = dls_solve(&j, &twist, &p, &mut warm).expect("solvable");
            let slow = dls_solve_reference(&j, &twist, &p).expect("solvable");
            let (_, smax) = reference_range(&j, p.char_length_m);
            assert_close("sigma_min", fast.sigma_min, slow.sigma_min, smax, &q);
            assert!(fast.damping >= slow.damping - 1e-9, "{q:?}");
            let d = Vector6::from_row_slice(&fast.qd) - Vector6::from_row_slice(&slow.qd);
            assert!(d.norm() <= 1e-9 * (1.0 + slow.qd.iter().map(|v| v * v).sum::<f64>().sqrt()));
        }
        assert!(sweeps_max <= 4, "warm path took {sweeps_max} sweeps");
    }

    #[test]
    fn a_sweep_visits_each_pair_once_in_rounds_of_disjoint_pairs() {
        let mut seen = [[0; 6]; 6];
        for round in PAIRS.chunks(3) {
            let mut cols = [0; 6];
            for &(i, j) in round {
                assert!(i < j);
                seen[i][j] += 1;
                cols[i] += 1;
                cols[j] += 1;
            }
            assert_eq!(cols, [1; 6], "round {round:?}");
        }
        for i in 0..6 {
            for j in i + 1..6 {
                assert_eq!(seen[i][j], 1, "pair ({i}, {j})");
            }
        }
    }

    fn departure(v: &Cols) -> f64 {
        let mut e = 0.0f64;
        for i in 0..6 {
            for k in 0..6 {
                let d = dot(&v[i], &v[k]) - if i == k { 1.0 } else { 0.0 };
                e = e.max(d.abs());
            }
        }
        e
    }

    #[test]
    fn a_drifted_warm_start_is_repaired_and_a_wrong_one_dropped() {
        // An orthogonal start (a cold decomposition's V) with drift of 1e-9 put in.
        let model = ArmModel::vs068();
        let jn = normalise(&model.jacobian(&ref_q(1)), 0.3);
        let mut v = jacobi_svd(&jn, &SvdWarmStart::new()).expect("converges").v;
        assert!(departure(&v) <= ORTHO_AS_IS);
        let kept = v;
        assert!(orthonormalise(&mut v));
        assert_eq!(v, kept, "an orthonormal start is used as it is");
        v[2][4] += 1e-9;
        v[5][0] -= 3e-9;
        assert!(departure(&v) > 1e-9);
        assert!(orthonormalise(&mut v));
        assert!(departure(&v) <= ORTHO_AS_IS, "{:e}", departure(&v));
        v[1][1] += 1e-6;
        assert!(!orthonormalise(&mut v), "1e-6 off is not a last cycle's V");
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
