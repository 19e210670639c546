//! The joint-space stages of the safety pipeline, and the fault log.
//!
//! Order inside one cycle, per arm (the task-space stages, non-finite rejection, the box and
//! the condition-number scale, run in [`crate::controller`] before these):
//! 1. [`scale_to_velocity_limits`]: one uniform scale for all joints, keeping the direction
//!    (MoveIt Servo).
//! 2. [`guard_joint_limits`]: one uniform scale so that every joint moving toward a position
//!    limit can still stop, at the braking deceleration, before `limit - margin`.
//! 3. [`RateLimiter`]: acceleration and jerk limited per joint (libfranka's rate limiting),
//!    followed by a final per-joint clamp that no earlier stage can undo: the velocity limit,
//!    and no step past the hard position limit within one cycle.
//!
//! Each stage reports whether it acted, which becomes a bit of [`ipc_types::safety`].

use ipc_types::NUM_JOINTS;

/// Per-joint vector.
pub type Joints = [f64; NUM_JOINTS];

/// Scales `qd` uniformly so that no joint exceeds `qd_max`. Returns true when it scaled.
pub fn scale_to_velocity_limits(qd: &mut Joints, qd_max: &Joints) -> bool {
    let mut s = 1.0f64;
    for j in 0..NUM_JOINTS {
        let a = qd[j].abs();
        if a > qd_max[j] {
            s = s.min(qd_max[j] / a);
        }
    }
    if s < 1.0 {
        for v in qd.iter_mut() {
            *v *= s;
        }
        true
    } else {
        false
    }
}

/// Scales `qd` uniformly so that every joint moving toward a position limit can stop before
/// `limit - margin` decelerating at `a_brake`, and none moves at all toward a limit it is
/// already within `margin` of. Returns true when it scaled.
pub fn guard_joint_limits(
    q: &Joints,
    qd: &mut Joints,
    limits: &[[f64; 2]; NUM_JOINTS],
    margin: f64,
    a_brake: &Joints,
    dt: f64,
) -> bool {
    let mut s = 1.0f64;
    for j in 0..NUM_JOINTS {
        let v = qd[j];
        let dist = if v > 0.0 {
            limits[j][1] - margin - q[j]
        } else if v < 0.0 {
            q[j] - (limits[j][0] + margin)
        } else {
            continue;
        };
        // Speed from which a stop within `dist` is possible, less one cycle of travel.
        let allowed = if dist <= 0.0 {
            0.0
        } else {
            let b = a_brake[j];
            // v^2 / (2b) + v*dt <= dist  =>  v <= -b*dt + sqrt((b*dt)^2 + 2*b*dist)
            (-b * dt + ((b * dt).powi(2) + 2.0 * b * dist).sqrt()).max(0.0)
        };
        if v.abs() > allowed {
            s = s.min(allowed / v.abs());
        }
    }
    if s < 1.0 {
        for v in qd.iter_mut() {
            *v *= s;
        }
        true
    } else {
        false
    }
}

/// What the rate limiter did in one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RateFlags {
    pub accel_limited: bool,
    pub jerk_limited: bool,
    /// The final clamp (velocity or hard position limit) acted.
    pub clamped: bool,
}

/// Per-joint acceleration and jerk limiting of a commanded velocity, with its state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimiter {
    qd: Joints,
    qdd: Joints,
}

impl Default for RateLimiter {
    fn default() -> Self {
        Self::new()
    }
}

impl RateLimiter {
    /// At rest.
    pub const fn new() -> Self {
        Self {
            qd: [0.0; NUM_JOINTS],
            qdd: [0.0; NUM_JOINTS],
        }
    }

    /// Restarts at rest (drives disabled or faulted).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// The last output velocity.
    pub fn velocity(&self) -> &Joints {
        &self.qd
    }

    /// The last output acceleration.
    pub fn acceleration(&self) -> &Joints {
        &self.qdd
    }

    /// True when the last output is at rest (every joint below `eps` rad/s).
    pub fn at_rest(&self, eps: f64) -> bool {
        self.qd.iter().all(|v| v.abs() <= eps)
    }

    /// Moves the output toward `qd_des` within `qdd_max` and `qddd_max`, then clamps it to
    /// `qd_max` and so that no joint passes its hard position limit within one cycle.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        qd_des: &Joints,
        q: &Joints,
        limits: &[[f64; 2]; NUM_JOINTS],
        qd_max: &Joints,
        qdd_max: &Joints,
        qddd_max: &Joints,
        dt: f64,
    ) -> (Joints, RateFlags) {
        let mut flags = RateFlags::default();
        let mut out = [0.0; NUM_JOINTS];
        for j in 0..NUM_JOINTS {
            let dv = qd_des[j] - self.qd[j];
            let amax = qdd_max[j];
            let jmax = qddd_max[j];
            let mut a = dv / dt;
            // To arrive without overshoot the acceleration must be able to ramp back to zero
            // within the remaining velocity gap. Ramping down from `a` in steps of `jerk*dt`
            // adds about a^2/(2 jerk) + a dt/2 of velocity, so a^2 + jerk dt a <= 2 jerk |dv|.
            let jdt = jmax * dt;
            let a_stop = 0.5 * (-jdt + (jdt * jdt + 8.0 * jmax * dv.abs()).sqrt());
            let a_des = a;
            if a > amax || a < -amax {
                flags.accel_limited = true;
            }
            a = a.clamp(-amax, amax);
            if dv >= 0.0 {
                a = a.min(a_stop);
            } else {
                a = a.max(-a_stop);
            }
            let lo = self.qdd[j] - jmax * dt;
            let hi = self.qdd[j] + jmax * dt;
            if a < lo || a > hi {
                if a_des.abs() > 1e-12 || self.qdd[j].abs() > jmax * dt {
                    flags.jerk_limited = true;
                }
                a = a.clamp(lo, hi);
            }
            a = a.clamp(-amax, amax);
            let mut v = self.qd[j] + a * dt;
            // Final clamps: the velocity limit, and never past the hard position limit.
            let vmax_hi = ((limits[j][1] - q[j]) / dt).max(0.0);
            let vmax_lo = ((limits[j][0] - q[j]) / dt).min(0.0);
            let vc = v.clamp(-qd_max[j], qd_max[j]).clamp(vmax_lo, vmax_hi);
            if vc != v {
                flags.clamped = true;
                v = vc;
                a = (v - self.qd[j]) / dt;
            }
            out[j] = v;
            self.qdd[j] = a;
            self.qd[j] = v;
        }
        (out, flags)
    }
}

/// One recorded fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultRecord {
    /// Controller time of the cycle that raised it.
    pub stamp_ns: u64,
    /// The [`ipc_types::fault`] bit.
    pub cause: u32,
    /// Arm index, or `u8::MAX` for the whole controller.
    pub arm: u8,
    /// Joint index, or `u8::MAX`.
    pub joint: u8,
    /// The offending value (force in N, overruns in a row, ...), NaN if none.
    pub value: f64,
}

/// Capacity of the fault log.
pub const FAULT_LOG_CAPACITY: usize = 32;

/// A fixed-capacity log of faults: the first [`FAULT_LOG_CAPACITY`] since start-up are kept
/// (the first fault is the one that explains the rest), later ones only counted.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultLog {
    entries: heapless::Vec<FaultRecord, FAULT_LOG_CAPACITY>,
    dropped: u64,
}

impl Default for FaultLog {
    fn default() -> Self {
        Self::new()
    }
}

impl FaultLog {
    pub const fn new() -> Self {
        Self {
            entries: heapless::Vec::new(),
            dropped: 0,
        }
    }

    /// Records `r`, or counts it when full.
    pub fn push(&mut self, r: FaultRecord) {
        if self.entries.push(r).is_err() {
            self.dropped += 1;
        }
    }

    /// The recorded faults, oldest first.
    pub fn entries(&self) -> &[FaultRecord] {
        &self.entries
    }

    /// Faults that did not fit.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Name of a [`ipc_types::fault`] bit, for logs and JSON.
pub fn fault_name(bit: u32) -> &'static str {
    use ipc_types::fault::*;
    match bit {
        DRIVE_FAULT => "drive_fault",
        FORCE_LIMIT => "force_limit",
        OVERRUNS => "overruns",
        HAL_ERROR => "hal_error",
        FT_SENSOR => "ft_sensor",
        NON_FINITE_STATE => "non_finite_state",
        JOINT_LIMIT => "joint_limit",
        _ => "unknown",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: [[f64; 2]; 6] = [[-3.0, 3.0]; 6];

    #[test]
    fn velocity_scale_keeps_direction() {
        let mut qd = [2.0, -1.0, 0.5, 0.0, 0.0, 0.0];
        assert!(scale_to_velocity_limits(&mut qd, &[1.0; 6]));
        assert_eq!(qd, [1.0, -0.5, 0.25, 0.0, 0.0, 0.0]);
        let mut small = [0.5; 6];
        assert!(!scale_to_velocity_limits(&mut small, &[1.0; 6]));
    }

    #[test]
    fn joint_guard_allows_a_stop_before_the_margin() {
        let b = [2.0; 6];
        let mut qd = [1.0, 0.1, 0.0, 0.0, 0.0, 0.0];
        // Joint 0 is 0.1 rad before limit-margin: allowed ~ sqrt(2*2*0.1) = 0.63.
        let q = [2.8, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(guard_joint_limits(&q, &mut qd, &LIM, 0.1, &b, 1e-3));
        assert!(qd[0] < 0.64 && qd[0] > 0.6, "{qd:?}");
        assert!((qd[1] / qd[0] - 0.1).abs() < 1e-12, "direction kept");
        // Within the margin: no motion toward the limit, motion away allowed.
        let q = [2.95, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mut toward = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(guard_joint_limits(&q, &mut toward, &LIM, 0.1, &b, 1e-3));
        assert_eq!(toward[0], 0.0);
        let mut away = [-0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(!guard_joint_limits(&q, &mut away, &LIM, 0.1, &b, 1e-3));
    }

    #[test]
    fn rate_limiter_respects_accel_and_jerk_and_arrives_without_overshoot() {
        let mut r = RateLimiter::new();
        let dt = 1e-3;
        let (amax, jmax) = (5.0, 200.0);
        let target = [1.0, -0.5, 0.0, 0.0, 0.0, 0.0];
        let mut prev_v = [0.0; 6];
        let mut prev_a = [0.0; 6];
        for _ in 0..2000 {
            let (v, _) = r.step(
                &target, &[0.0; 6], &LIM, &[2.0; 6], &[amax; 6], &[jmax; 6], dt,
            );
            for j in 0..6 {
                let a = (v[j] - prev_v[j]) / dt;
                assert!(a.abs() <= amax + 1e-9, "accel {a}");
                assert!(((a - prev_a[j]) / dt).abs() <= jmax + 1e-6, "jerk");
                assert!(v[j].abs() <= target[j].abs() + 1e-12, "overshoot {}", v[j]);
                prev_a[j] = a;
            }
            prev_v = v;
        }
        assert!((prev_v[0] - 1.0).abs() < 1e-9 && (prev_v[1] + 0.5).abs() < 1e-9);
    }

    #[test]
    fn rate_limiter_never_passes_the_velocity_or_position_limit() {
        let mut r = RateLimiter::new();
        let q = [2.9995, 0.0, 0.0, 0.0, 0.0, 0.0];
        let (v, f) = r.step(&[5.0; 6], &q, &LIM, &[1.0; 6], &[1e6; 6], &[1e9; 6], 1e-3);
        assert!(f.clamped);
        assert!(v[0] <= 0.5 + 1e-12, "{}", v[0]);
        assert!(v[1..].iter().all(|x| *x <= 1.0));
    }

    #[test]
    fn fault_log_keeps_the_first_faults() {
        let mut log = FaultLog::new();
        for i in 0..40 {
            log.push(FaultRecord {
                stamp_ns: i,
                cause: ipc_types::fault::FORCE_LIMIT,
                arm: 0,
                joint: u8::MAX,
                value: 1.0,
            });
        }
        assert_eq!(log.entries().len(), FAULT_LOG_CAPACITY);
        assert_eq!(log.entries()[0].stamp_ns, 0);
        assert_eq!(log.dropped(), 8);
        assert_eq!(fault_name(ipc_types::fault::OVERRUNS), "overruns");
    }
}
