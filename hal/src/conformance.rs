//! Conformance checks for the device traits, written once and run against every backend.
//!
//! Each check drives a [`Cell`] over some [`CellBus`] through the [`DriveGroup`] and
//! [`ForceTorqueSensor`] views, exactly as the controller does, and reports the first
//! violated contract. A backend's test suite calls them on a freshly started cell whose
//! drives are disabled, away from their position limits, with the F/T sensor unloaded and
//! error-free. Tests only: these checks allocate to describe failures.
//!
//! # Example
//! ```ignore
//! let mut cell = hal::cell::Cell::new(my_backend);
//! hal::conformance::drive_group(&mut cell, ArmId::A).unwrap();
//! ```

use crate::cell::{ArmId, Cell};
use crate::{Camera, CellBus, DriveGroup, Error, ErrorKind, ForceTorqueSensor, PowerRequest};
use ipc_types::{DriveState, NUM_JOINTS};

/// A violated contract: what was checked and what was seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub check: &'static str,
    pub detail: String,
}

impl core::fmt::Display for Failure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "conformance check `{}` failed: {}",
            self.check, self.detail
        )
    }
}

impl std::error::Error for Failure {}

fn fail<T>(check: &'static str, detail: String) -> Result<T, Failure> {
    Err(Failure { check, detail })
}

/// Cycles within which a power request must take effect.
pub const POWER_CYCLES: usize = 10;

fn cycle<B: CellBus>(cell: &mut Cell<B>, stamp_ns: &mut u64) -> Result<(), Failure> {
    *stamp_ns += 1_000_000;
    cell.exchange(*stamp_ns).map_err(|e| Failure {
        check: "exchange",
        detail: format!("{e:?} (kind {:?})", e.kind()),
    })
}

fn state_after<B: CellBus>(
    cell: &mut Cell<B>,
    arm: ArmId,
    want: DriveState,
    stamp_ns: &mut u64,
) -> Result<(), Failure> {
    for _ in 0..POWER_CYCLES {
        cycle(cell, stamp_ns)?;
        let fb = cell.arm(arm).feedback().map_err(|e| Failure {
            check: "feedback",
            detail: format!("{e:?}"),
        })?;
        if fb.state == want {
            return Ok(());
        }
    }
    let got = cell.arm(arm).group_state();
    fail(
        "power state",
        format!("wanted {want:?} within {POWER_CYCLES} cycles, still {got:?}"),
    )
}

/// The [`DriveGroup`] contract: starts disabled; enable within [`POWER_CYCLES`]; a velocity
/// command moves every joint its way; non-finite commands are refused with
/// [`ErrorKind::InvalidInput`]; quick stop brings the joints to rest; disable holds them;
/// feedback stamps increase; fault reset from a non-fault state leaves the drive disabled.
///
/// # Errors
/// The first violated contract.
pub fn drive_group<B: CellBus>(cell: &mut Cell<B>, arm: ArmId) -> Result<(), Failure> {
    let mut t = 0u64;
    cycle(cell, &mut t)?;
    let fb0 = cell.arm(arm).feedback().map_err(|e| Failure {
        check: "feedback",
        detail: format!("{e:?}"),
    })?;
    if fb0.state != DriveState::Disabled {
        return fail("starts disabled", format!("{:?}", fb0.state));
    }
    if !fb0.q_rad.iter().chain(&fb0.qd_rad_s).all(|v| v.is_finite()) {
        return fail("finite feedback", format!("{fb0:?}"));
    }

    let mut bad = [0.0; NUM_JOINTS];
    bad[2] = f64::INFINITY;
    match cell.arm(arm).command_velocity(&bad) {
        Err(e) if e.kind() == ErrorKind::InvalidInput => {}
        other => return fail("non-finite refused", format!("{other:?}")),
    }

    // Commands while disabled must not move anything.
    let _ = cell.arm(arm).command_velocity(&[0.2; NUM_JOINTS]);
    for _ in 0..20 {
        cycle(cell, &mut t)?;
    }
    let fb = cell.arm(arm).feedback().map_err(|e| Failure {
        check: "feedback",
        detail: format!("{e:?}"),
    })?;
    for j in 0..NUM_JOINTS {
        if (fb.q_rad[j] - fb0.q_rad[j]).abs() > 1e-5 {
            return fail(
                "disabled drives do not move",
                format!("joint {j} moved {} rad", fb.q_rad[j] - fb0.q_rad[j]),
            );
        }
    }

    cell.arm(arm)
        .request_power(PowerRequest::Enable)
        .map_err(|e| Failure {
            check: "request enable",
            detail: format!("{e:?}"),
        })?;
    state_after(cell, arm, DriveState::Enabled, &mut t)?;

    let before = cell.arm(arm).feedback().map_err(|e| Failure {
        check: "feedback",
        detail: format!("{e:?}"),
    })?;
    let qd = [0.1, -0.1, 0.1, -0.1, 0.1, -0.1];
    let mut last_stamp = before.stamp_ns;
    for _ in 0..300 {
        cell.arm(arm).command_velocity(&qd).map_err(|e| Failure {
            check: "command",
            detail: format!("{e:?}"),
        })?;
        cycle(cell, &mut t)?;
        let fb = cell.arm(arm).feedback().map_err(|e| Failure {
            check: "feedback",
            detail: format!("{e:?}"),
        })?;
        if fb.stamp_ns <= last_stamp {
            return fail(
                "stamps increase",
                format!("{} after {}", fb.stamp_ns, last_stamp),
            );
        }
        last_stamp = fb.stamp_ns;
    }
    let after = cell.arm(arm).feedback().map_err(|e| Failure {
        check: "feedback",
        detail: format!("{e:?}"),
    })?;
    for (j, &qd_j) in qd.iter().enumerate() {
        let moved = after.q_rad[j] - before.q_rad[j];
        // 0.3 s at 0.1 rad/s is 0.03 rad; allow for a lag of up to 0.1 s.
        if moved * qd_j.signum() < 0.015 || moved.abs() > 0.035 {
            return fail(
                "velocity command moves the joint",
                format!("joint {j} moved {moved} rad for 0.03 rad commanded"),
            );
        }
        if (after.qd_rad_s[j] - qd_j).abs() > 0.01 {
            return fail(
                "velocity feedback tracks the command",
                format!("joint {j}: {} rad/s for {qd_j}", after.qd_rad_s[j]),
            );
        }
    }

    cell.arm(arm)
        .request_power(PowerRequest::QuickStop)
        .map_err(|e| Failure {
            check: "request quick stop",
            detail: format!("{e:?}"),
        })?;
    state_after(cell, arm, DriveState::QuickStop, &mut t)?;
    for _ in 0..300 {
        cycle(cell, &mut t)?;
    }
    let fb = cell.arm(arm).feedback().map_err(|e| Failure {
        check: "feedback",
        detail: format!("{e:?}"),
    })?;
    if fb.qd_rad_s.iter().any(|v| v.abs() > 1e-3) {
        return fail("quick stop comes to rest", format!("{:?}", fb.qd_rad_s));
    }

    cell.arm(arm)
        .request_power(PowerRequest::Disable)
        .map_err(|e| Failure {
            check: "request disable",
            detail: format!("{e:?}"),
        })?;
    state_after(cell, arm, DriveState::Disabled, &mut t)?;
    let held = cell.arm(arm).feedback().map_err(|e| Failure {
        check: "feedback",
        detail: format!("{e:?}"),
    })?;
    for _ in 0..50 {
        cycle(cell, &mut t)?;
    }
    let fb = cell.arm(arm).feedback().map_err(|e| Failure {
        check: "feedback",
        detail: format!("{e:?}"),
    })?;
    for j in 0..NUM_JOINTS {
        if (fb.q_rad[j] - held.q_rad[j]).abs() > 1e-5 {
            return fail(
                "disabled drives hold",
                format!("joint {j} moved {}", fb.q_rad[j] - held.q_rad[j]),
            );
        }
    }

    cell.arm(arm)
        .request_power(PowerRequest::FaultReset)
        .map_err(|e| Failure {
            check: "request fault reset",
            detail: format!("{e:?}"),
        })?;
    state_after(cell, arm, DriveState::Disabled, &mut t)?;
    Ok(())
}

/// The [`ForceTorqueSensor`] contract: the sample counter advances with every exchange; the
/// status has no error bit; after [`ForceTorqueSensor::tare`] the mean reading over 200
/// samples of an unloaded sensor is within `noise_tol` (N and N·m) of zero.
///
/// # Errors
/// The first violated contract.
pub fn force_torque<B: CellBus>(
    cell: &mut Cell<B>,
    arm: ArmId,
    noise_tol: f64,
) -> Result<(), Failure> {
    let mut t = 0u64;
    cycle(cell, &mut t)?;
    let first = cell.arm(arm).reading().map_err(|e| Failure {
        check: "reading",
        detail: format!("{e:?}"),
    })?;
    if first.status & (1 << 31) != 0 {
        return fail("no error bit", format!("status {:#010x}", first.status));
    }
    // Average a few samples for the bias so that one noisy sample does not become the zero.
    cell.arm(arm).tare().map_err(|e| Failure {
        check: "tare",
        detail: format!("{e:?}"),
    })?;
    let mut sum = [0.0; 6];
    let mut counter = first.sample_counter;
    let n = 200;
    for _ in 0..n {
        cycle(cell, &mut t)?;
        let r = cell.arm(arm).reading().map_err(|e| Failure {
            check: "reading",
            detail: format!("{e:?}"),
        })?;
        if r.sample_counter == counter {
            return fail("sample counter advances", format!("stuck at {counter}"));
        }
        counter = r.sample_counter;
        for (s, v) in sum.iter_mut().zip(r.wrench.to_array()) {
            *s += v;
        }
    }
    for (k, s) in sum.iter().enumerate() {
        let mean = s / n as f64;
        if mean.abs() > noise_tol {
            return fail(
                "tare zeroes an unloaded sensor",
                format!("component {k} mean {mean} > {noise_tol}"),
            );
        }
    }
    Ok(())
}

/// The [`Camera`] contract: a buffer smaller than `frame_len` bytes is refused with
/// [`ErrorKind::InvalidInput`]; after each `advance` (whatever makes the next frame exist:
/// stepping a simulator, waiting on a device) one new frame comes back with a strictly larger
/// `seq` and stamp and `width * height <= frame_len`; asking again before the next `advance`
/// returns `None`. Runs `frames` rounds.
///
/// # Errors
/// The first violated contract.
pub fn camera<C: Camera>(
    cam: &mut C,
    frame_len: usize,
    frames: usize,
    mut advance: impl FnMut(&mut C),
) -> Result<(), Failure> {
    let mut small = vec![0u8; frame_len.saturating_sub(1)];
    advance(cam);
    match cam.try_frame(&mut small) {
        Err(e) if e.kind() == ErrorKind::InvalidInput => {}
        other => return fail("small buffer refused", format!("{other:?}")),
    }
    let mut buf = vec![0u8; frame_len];
    let mut last: Option<crate::FrameMeta> = None;
    for round in 0..frames {
        if round > 0 {
            advance(cam);
        }
        let meta = match cam.try_frame(&mut buf) {
            Ok(Some(m)) => m,
            other => return fail("a frame after advance", format!("round {round}: {other:?}")),
        };
        if (meta.width as usize) * (meta.height as usize) > frame_len {
            return fail("frame fits the buffer", format!("{meta:?} > {frame_len} B"));
        }
        if let Some(prev) = last
            && (meta.seq <= prev.seq || meta.stamp_ns <= prev.stamp_ns)
        {
            return fail("seq and stamp increase", format!("{meta:?} after {prev:?}"));
        }
        match cam.try_frame(&mut buf) {
            Ok(None) => {}
            other => return fail("no frame twice", format!("round {round}: {other:?}")),
        }
        last = Some(meta);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FrameMeta;

    /// A camera that makes one 4 x 3 frame per `tick`.
    #[derive(Debug, Default)]
    struct Fake {
        produced: u64,
        taken: u64,
    }

    impl Camera for Fake {
        type Error = ErrorKind;
        fn try_frame(&mut self, buf: &mut [u8]) -> Result<Option<FrameMeta>, ErrorKind> {
            if buf.len() < 12 {
                return Err(ErrorKind::InvalidInput);
            }
            if self.taken == self.produced {
                return Ok(None);
            }
            self.taken = self.produced;
            buf[..12].fill(7);
            Ok(Some(FrameMeta {
                width: 4,
                height: 3,
                seq: self.produced,
                stamp_ns: self.produced * 16_666_667,
            }))
        }
    }

    #[test]
    fn fake_camera_passes() {
        let mut cam = Fake::default();
        camera(&mut cam, 12, 5, |c| c.produced += 1).expect("conformance");
    }

    #[test]
    fn a_camera_without_new_frames_fails() {
        let mut stuck = Fake::default();
        let err = camera(&mut stuck, 12, 3, |_| {}).expect_err("no frames");
        assert_eq!(err.check, "a frame after advance");
    }
}
