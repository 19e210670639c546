//! A simulated servo drive of one joint in CiA 402 cyclic synchronous velocity mode.
//!
//! Each control period the drive
//! 1. takes the newest [`DriveOutput`] if a fresh one arrived, else counts a missed cycle
//!    (the watchdog: more than [`DriveParams::watchdog_cycles`] missed cycles in a powered
//!    state is a fault, like the EtherCAT SM watchdog of docs/design.md section 7);
//! 2. runs the CiA 402 device state machine on the controlword;
//! 3. moves the joint: in Operation enabled (and mode CSV) its velocity follows the target
//!    through a first-order lag, saturated at the acceleration and velocity limits; in Quick
//!    stop active and Fault reaction active it ramps to rest at the acceleration limit; in
//!    every other state the holding brake keeps it still;
//! 4. faults on a position-limit violation (a joint beyond its limit and still moving
//!    outward), so that after a fault reset the controller can drive the joint back in;
//! 5. reports position quantised like an encoder, and velocity at one count per
//!    millisecond of resolution.
//!
//! All state is `Copy`; a step allocates nothing and is deterministic.

use hal::cia402::{self, Device, State, sw};
use ipc_types::bus::{DriveInput, DriveOutput, MODE_CSV};

/// Error code (0x603F) of a position-limit violation ("reference limit" of CiA 402).
pub const ERR_POSITION_LIMIT: u16 = 0x8612;
/// Error code (0x603F) of a watchdog expiry (no new outputs; CiA 301 "life guard/heartbeat").
pub const ERR_WATCHDOG: u16 = 0x8130;

/// Parameters of one simulated drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    /// Time constant of the velocity loop's first-order lag, s.
    pub lag_tau_s: f64,
    /// Encoder counts per joint revolution.
    pub counts_per_rev: u32,
    /// Missed cycles tolerated before the watchdog faults a powered drive.
    pub watchdog_cycles: u32,
    pub pos_min_rad: f64,
    pub pos_max_rad: f64,
    pub vel_max_rad_s: f64,
    pub acc_max_rad_s2: f64,
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            lag_tau_s: 0.010,
            counts_per_rev: 1 << 20,
            watchdog_cycles: 100,
            pos_min_rad: -core::f64::consts::PI,
            pos_max_rad: core::f64::consts::PI,
            vel_max_rad_s: 3.0,
            acc_max_rad_s2: 15.0,
        }
    }
}

/// One simulated joint drive. See the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimDrive {
    params: DriveParams,
    device: Device,
    last_output: DriveOutput,
    missed_cycles: u32,
    /// True joint position (the ground truth, not quantised), rad.
    q_rad: f64,
    /// True joint velocity, rad/s.
    qd_rad_s: f64,
    saturated: bool,
    target_reached: bool,
}

impl SimDrive {
    /// A drive at `q_rad`, at rest, in Not ready to switch on (it boots on the first step).
    pub fn new(params: DriveParams, q_rad: f64) -> Self {
        Self {
            params,
            device: Device::new(),
            last_output: DriveOutput::default(),
            missed_cycles: 0,
            q_rad,
            qd_rad_s: 0.0,
            saturated: false,
            target_reached: true,
        }
    }

    /// Parameters.
    pub fn params(&self) -> &DriveParams {
        &self.params
    }

    /// True position, rad.
    pub fn q_rad(&self) -> f64 {
        self.q_rad
    }

    /// True velocity, rad/s.
    pub fn qd_rad_s(&self) -> f64 {
        self.qd_rad_s
    }

    /// CiA 402 state.
    pub fn state(&self) -> State {
        self.device.state()
    }

    /// Error code (0x603F) of the latched fault; 0 when none.
    pub fn error_code(&self) -> u16 {
        self.device.error_code()
    }

    /// Puts the joint at `q_rad`, at rest (test and scenario set-up; state machine untouched).
    pub fn teleport(&mut self, q_rad: f64) {
        self.q_rad = q_rad;
        self.qd_rad_s = 0.0;
    }

    /// Makes the drive fault with `error_code` (0x603F), as its own supervision would (fault
    /// injection for tests of the controller's fault handling).
    pub fn inject_fault(&mut self, error_code: u16) {
        self.device.raise_fault(error_code);
    }

    /// Advances one period of `dt_s`; `output` is `Some` when fresh outputs arrived this cycle.
    pub fn step(&mut self, output: Option<&DriveOutput>, dt_s: f64) {
        self.device.boot();
        match output {
            Some(o) => {
                self.last_output = *o;
                self.missed_cycles = 0;
                self.device.apply(o.controlword);
            }
            None => self.missed_cycles = self.missed_cycles.saturating_add(1),
        }
        if self.missed_cycles > self.params.watchdog_cycles && self.device.state().is_powered() {
            self.device.raise_fault(ERR_WATCHDOG);
        }

        let p = &self.params;
        let dv_max = p.acc_max_rad_s2 * dt_s;
        let v = self.qd_rad_s;
        self.saturated = false;
        let (v_next, v_goal) = match self.device.state() {
            State::OperationEnabled if self.last_output.mode_of_operation == MODE_CSV => {
                let raw = self.last_output.target_velocity_rad_s;
                let target = if raw.is_finite() { raw } else { 0.0 };
                let goal = target.clamp(-p.vel_max_rad_s, p.vel_max_rad_s);
                self.saturated = goal != target;
                let alpha = 1.0 - (-dt_s / p.lag_tau_s).exp();
                let v_lag = v + (goal - v) * alpha;
                if (v_lag - v).abs() > dv_max {
                    self.saturated = true;
                }
                (v_lag, goal)
            }
            // Operation enabled in another mode: hold (this drive implements CSV only).
            State::OperationEnabled | State::QuickStopActive | State::FaultReactionActive => {
                (0.0, 0.0)
            }
            _ => {
                // Power stage off: the holding brake stops the joint at once.
                self.qd_rad_s = 0.0;
                (0.0, 0.0)
            }
        };
        let dv = (v_next - self.qd_rad_s).clamp(-dv_max, dv_max);
        let v_new = (self.qd_rad_s + dv).clamp(-p.vel_max_rad_s, p.vel_max_rad_s);
        // Semi-implicit Euler: position from the new velocity.
        self.q_rad += v_new * dt_s;
        self.qd_rad_s = v_new;
        self.target_reached = (v_new - v_goal).abs() < 1e-3;

        if self.device.state() == State::FaultReactionActive && self.qd_rad_s == 0.0 {
            self.device.finish_fault_reaction();
        }
        let outward = (self.q_rad > p.pos_max_rad && self.qd_rad_s > 0.0)
            || (self.q_rad < p.pos_min_rad && self.qd_rad_s < 0.0);
        if outward && self.device.state().is_powered() {
            self.device.raise_fault(ERR_POSITION_LIMIT);
        }
    }

    /// The drive's TxPDO after the last step.
    pub fn input(&self) -> DriveInput {
        let p = &self.params;
        let rad_per_count = 2.0 * core::f64::consts::PI / f64::from(p.counts_per_rev);
        let counts = (self.q_rad / rad_per_count).round();
        // One count per millisecond: the resolution of a velocity measured over 1 ms.
        let vel_res = rad_per_count / 1e-3;
        let mut statusword = self.device.statusword();
        if self.target_reached {
            statusword |= sw::TARGET_REACHED;
        }
        if self.saturated {
            statusword |= sw::INTERNAL_LIMIT;
        }
        DriveInput {
            statusword,
            mode_display: self.last_output.mode_of_operation,
            _reserved: 0,
            error_code: self.device.error_code(),
            _reserved2: 0,
            position_rad: counts * rad_per_count,
            velocity_rad_s: (self.qd_rad_s / vel_res).round() * vel_res,
        }
    }

    /// The controller-side power state this drive reports.
    pub fn drive_state(&self) -> ipc_types::DriveState {
        cia402::decode(self.device.statusword())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::cia402::cw;
    use ipc_types::DriveState;

    const DT: f64 = 1e-3;

    fn out(controlword: u16, v: f64) -> DriveOutput {
        DriveOutput {
            controlword,
            mode_of_operation: MODE_CSV,
            _reserved: [0; 5],
            target_velocity_rad_s: v,
        }
    }

    fn enabled(params: DriveParams) -> SimDrive {
        let mut d = SimDrive::new(params, 0.0);
        for c in [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION] {
            d.step(Some(&out(c, 0.0)), DT);
        }
        assert_eq!(d.state(), State::OperationEnabled);
        d
    }

    #[test]
    fn first_order_lag_reaches_target() {
        let mut d = enabled(DriveParams::default());
        let o = out(cw::ENABLE_OPERATION, 0.1);
        // One time constant: about 63 % (0.1 rad/s / 10 ms stays under the acceleration limit).
        for _ in 0..10 {
            d.step(Some(&o), DT);
        }
        let frac = d.qd_rad_s() / 0.1;
        assert!((frac - 0.632).abs() < 0.03, "{frac}");
        assert!(d.input().statusword & sw::INTERNAL_LIMIT == 0);
        for _ in 0..200 {
            d.step(Some(&o), DT);
        }
        assert!((d.qd_rad_s() - 0.1).abs() < 1e-6);
        assert!(d.input().statusword & sw::TARGET_REACHED != 0);
    }

    #[test]
    fn saturates_velocity_and_acceleration() {
        let p = DriveParams::default();
        let mut d = enabled(p);
        let o = out(cw::ENABLE_OPERATION, 100.0);
        let mut prev = 0.0;
        for _ in 0..300 {
            d.step(Some(&o), DT);
            let v = d.qd_rad_s();
            assert!(v - prev <= p.acc_max_rad_s2 * DT + 1e-12);
            assert!(v <= p.vel_max_rad_s);
            prev = v;
        }
        assert_eq!(d.state(), State::OperationEnabled);
        assert!((d.qd_rad_s() - p.vel_max_rad_s).abs() < 1e-4);
        assert!(d.input().statusword & sw::INTERNAL_LIMIT != 0);
    }

    #[test]
    fn ignores_commands_unless_enabled() {
        let mut d = SimDrive::new(DriveParams::default(), 0.3);
        for _ in 0..100 {
            d.step(Some(&out(cw::SHUTDOWN, 1.0)), DT);
        }
        assert_eq!(d.q_rad(), 0.3);
        assert_eq!(d.drive_state(), DriveState::Disabled);
    }

    #[test]
    fn encoder_quantises_position() {
        let p = DriveParams::default();
        let mut d = SimDrive::new(p, 0.123_456_789);
        d.step(None, DT);
        let res = 2.0 * core::f64::consts::PI / f64::from(p.counts_per_rev);
        let pos = d.input().position_rad;
        assert!((pos - 0.123_456_789).abs() <= res / 2.0 + 1e-15);
        assert!((pos / res - (pos / res).round()).abs() < 1e-6);
    }

    #[test]
    fn watchdog_faults_a_powered_drive() {
        let p = DriveParams {
            watchdog_cycles: 5,
            ..DriveParams::default()
        };
        let mut d = enabled(p);
        for _ in 0..50 {
            d.step(Some(&out(cw::ENABLE_OPERATION, 0.5)), DT);
        }
        for _ in 0..5 {
            d.step(None, DT);
            assert_eq!(d.state(), State::OperationEnabled);
        }
        d.step(None, DT);
        assert_eq!(d.error_code(), ERR_WATCHDOG);
        // The fault reaction brakes and ends in Fault even with no master.
        for _ in 0..200 {
            d.step(None, DT);
        }
        assert_eq!(d.state(), State::Fault);
        assert_eq!(d.qd_rad_s(), 0.0);
        assert_eq!(d.drive_state(), DriveState::Fault);
    }

    #[test]
    fn watchdog_spares_an_unpowered_drive() {
        let p = DriveParams {
            watchdog_cycles: 5,
            ..DriveParams::default()
        };
        let mut d = SimDrive::new(p, 0.0);
        for _ in 0..100 {
            d.step(None, DT);
        }
        assert_eq!(d.state(), State::SwitchOnDisabled);
    }

    #[test]
    fn position_limit_faults_then_allows_backing_out() {
        let p = DriveParams {
            pos_max_rad: 0.01,
            ..DriveParams::default()
        };
        let mut d = enabled(p);
        let mut steps = 0;
        while d.drive_state() != DriveState::Fault && steps < 1000 {
            d.step(Some(&out(cw::ENABLE_OPERATION, 0.5)), DT);
            steps += 1;
        }
        assert_eq!(d.error_code(), ERR_POSITION_LIMIT);
        for _ in 0..100 {
            d.step(Some(&out(0, 0.0)), DT);
        }
        assert_eq!(d.state(), State::Fault);
        d.step(Some(&out(cw::FAULT_RESET_BIT, 0.0)), DT);
        assert_eq!(d.state(), State::SwitchOnDisabled);
        for c in [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION] {
            d.step(Some(&out(c, -0.2)), DT);
        }
        for _ in 0..200 {
            d.step(Some(&out(cw::ENABLE_OPERATION, -0.2)), DT);
        }
        assert_eq!(d.state(), State::OperationEnabled);
        assert!(d.q_rad() < 0.01);
    }

    #[test]
    fn quick_stop_ramps_to_rest() {
        let p = DriveParams::default();
        let mut d = enabled(p);
        for _ in 0..500 {
            d.step(Some(&out(cw::ENABLE_OPERATION, 2.0)), DT);
        }
        let v0 = d.qd_rad_s();
        d.step(Some(&out(cw::QUICK_STOP, 2.0)), DT);
        assert_eq!(d.drive_state(), DriveState::QuickStop);
        assert!(d.qd_rad_s() >= v0 - p.acc_max_rad_s2 * DT - 1e-12);
        for _ in 0..300 {
            d.step(Some(&out(cw::QUICK_STOP, 2.0)), DT);
        }
        assert_eq!(d.qd_rad_s(), 0.0);
        assert_eq!(d.state(), State::QuickStopActive);
    }
}
