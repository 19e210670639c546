//! The success criterion, one for every run that judges a servo: `vservo bench servo` and
//! `vservo demo`.
//!
//! An arm is within tolerance when its pose error in the servoed axes is within [`TOL_MM`] in the
//! table plane (the planar distance, not a per-axis box) and [`TOL_DEG`] about z; a run has
//! converged when both arms are within tolerance and the cloth's highest point is under
//! [`TOL_HEIGHT_MM`], held for [`HOLD_S`], inside a window of [`WINDOW_S`].

use hal::kinematics::pose_delta;
use ipc_types::Pose;

/// Planar distance tolerance, mm.
pub const TOL_MM: f64 = 0.5;
/// Rotation tolerance about z, deg.
pub const TOL_DEG: f64 = 0.5;
/// The cloth counts as flat under this height, mm.
pub const TOL_HEIGHT_MM: f64 = 1.0;
/// Converged means within tolerance for this long, s.
pub const HOLD_S: f64 = 0.5;
/// The servo window, s (the paper's Fig. 6).
pub const WINDOW_S: f64 = 7.0;

/// Per-arm error to the target in the servoed axes: x, y in mm, rz in deg.
pub fn servo_error(current: &Pose, target: &Pose) -> [f64; 3] {
    let d = pose_delta(current, target);
    [d[0] * 1e3, d[1] * 1e3, d[5].to_degrees()]
}

/// Planar distance (mm) and |rz| (deg) of an error from [`servo_error`].
pub fn distance(e: &[f64; 3]) -> (f64, f64) {
    (e[0].hypot(e[1]), e[2].abs())
}

/// Whether a planar distance `mm` and a rotation `deg` are within the tolerance.
pub fn within(mm: f64, deg: f64) -> bool {
    mm <= TOL_MM && deg <= TOL_DEG
}

/// Whether every arm is within the tolerance and the cloth is flat.
pub fn all_within(mm: &[f64], deg: &[f64], max_height_mm: f64) -> bool {
    max_height_mm < TOL_HEIGHT_MM && mm.iter().zip(deg).all(|(m, d)| within(*m, *d))
}

/// Tracks "within tolerance, held for a hold time" ([`HOLD_S`] by default) over a run's samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hold {
    hold_s: f64,
    since_s: Option<f64>,
    converged_at_s: Option<f64>,
}

impl Default for Hold {
    fn default() -> Self {
        Self::new(HOLD_S)
    }
}

impl Hold {
    /// Converged once within tolerance for `hold_s`.
    pub fn new(hold_s: f64) -> Self {
        Self {
            hold_s,
            since_s: None,
            converged_at_s: None,
        }
    }

    /// One sample at `t_s` (from the servo start): whether the run is within tolerance now.
    pub fn sample(&mut self, t_s: f64, ok: bool) {
        self.since_s = if ok { self.since_s.or(Some(t_s)) } else { None };
        if self.converged_at_s.is_none()
            && let Some(s) = self.since_s
            && t_s - s >= self.hold_s - 1e-9
        {
            self.converged_at_s = Some(s);
        }
    }

    /// When the hold that made the run converge began, s.
    pub fn converged_at_s(&self) -> Option<f64> {
        self.converged_at_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_tolerance_is_a_disc_not_a_box() {
        // 0.4 mm in x and y each: inside a 0.5 mm box, 0.57 mm away.
        let (mm, deg) = distance(&[0.4, 0.4, 0.1]);
        assert!(!within(mm, deg));
        let (mm, deg) = distance(&[0.3, 0.3, -0.4]);
        assert!(within(mm, deg));
        assert!(
            !all_within(&[0.1, 0.1], &[0.1, 0.1], 1.5),
            "the cloth is not flat"
        );
    }

    #[test]
    fn converged_after_holding_for_the_hold_time() {
        let mut h = Hold::default();
        let dt = 0.01;
        for k in 0..200 {
            let t = k as f64 * dt;
            // Within from 0.2 s, out at 0.5 s, within again from 0.6 s on.
            h.sample(t, t >= 0.2 - 1e-9 && !(0.5 - 1e-9..0.6 - 1e-9).contains(&t));
        }
        assert_eq!(h.converged_at_s().map(|t| (t * 100.0).round()), Some(60.0));
    }
}
