//! Distributed clocks of one emulated ESC (ETG.1000.4 section 9 and the ESC datasheets'
//! "Distributed Clocks" chapter): a local clock that drifts, the receive-time latches the
//! master measures propagation delays with, system time (local time plus offset), the drift
//! compensation that follows the reference clock, and SYNC0.
//!
//! # Registers
//! | address | content | access |
//! |---|---|---|
//! | 0x0900, 0x0904, 0x0908, 0x090C | receive time of ports 0..3 (local, 32 bits), latched by any write to 0x0900 | ro |
//! | 0x0910 | system time (64 bits) as the frame passes; a write is the reference's time, compared and followed | rw |
//! | 0x0918 | receive time of the processing unit (64 bits, local), latched with the ports' | ro |
//! | 0x0920 | system time offset (64 bits): system = local + offset | rw |
//! | 0x0928 | system time delay: propagation delay from the reference clock, ns | rw |
//! | 0x092C | system time difference: bit 31 set when the local copy is smaller than the received time, bits 30..0 the difference, ns | ro |
//! | 0x0930 | speed counter start: a write resets the compensation (rate correction and difference) | rw |
//! | 0x0980 | cyclic unit control | rw |
//! | 0x0981 | activation: bit 0 cyclic operation, bit 1 SYNC0, bit 2 SYNC1 | rw |
//! | 0x098E | SYNC0 status: bit 0 set on an event, cleared by reading | ro |
//! | 0x0990 | start time of cyclic operation (system time, 64 bits) | rw |
//! | 0x09A0 | SYNC0 cycle time, ns | rw |
//!
//! # The line's timing
//! A frame reaches the slave at position k (0-based) of a line of n at `T + k * HOP_NS`
//! through port 0 and, on its way back, at `T + (2 (n - 1) - k) * HOP_NS` through port 1 (the
//! last slave closes the loop), T the time the emulator received it: the delays a master
//! measures from the latched receive times are `HOP_NS` per slave.
//!
//! # Drift compensation
//! Each slave's local clock starts at its own value and runs `drift_ppb` fast or slow. A write
//! of the reference's system time to 0x0910 (the FRMW a master sends with each cycle) gives
//! the difference `own system time - (received + delay)`; the clock steps by a quarter of it
//! and changes its rate by 0.5 ppb per ns of difference, a proportional-integral loop that a
//! real ESC's speed counter approximates. The difference is what 0x092C reports.

/// Time a frame takes from one slave to the next, ns.
pub const HOP_NS: u64 = 120;

/// Register addresses.
pub mod reg {
    pub const RECEIVE_TIME_PORT0: u16 = 0x0900;
    pub const SYSTEM_TIME: u16 = 0x0910;
    pub const RECEIVE_TIME_UNIT: u16 = 0x0918;
    pub const SYSTEM_TIME_OFFSET: u16 = 0x0920;
    pub const SYSTEM_TIME_DELAY: u16 = 0x0928;
    pub const SYSTEM_TIME_DIFF: u16 = 0x092C;
    pub const SPEED_COUNTER_START: u16 = 0x0930;
    pub const CYCLIC_UNIT_CONTROL: u16 = 0x0980;
    pub const ACTIVATION: u16 = 0x0981;
    pub const SYNC0_STATUS: u16 = 0x098E;
    pub const START_TIME: u16 = 0x0990;
    pub const SYNC0_CYCLE: u16 = 0x09A0;
}

/// Activation bits (0x0981).
pub const ACTIVATE_CYCLIC: u8 = 0x01;
pub const ACTIVATE_SYNC0: u8 = 0x02;

/// One slave's clock and SYNC0 unit. See the module docs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DcClock {
    /// `local(t) = anchor_local + (t - anchor_t) * (1e9 + rate_ppb) / 1e9`.
    anchor_t: u64,
    anchor_local: u64,
    /// The clock's own drift.
    drift_ppb: i64,
    /// The compensation's rate correction (its integral term).
    correction_ppb: i64,
    /// The next SYNC0 event in system time, while SYNC0 runs.
    next_sync0: Option<u64>,
    /// SYNC0 events so far.
    pub sync0_events: u64,
    /// The last compensation difference, ns.
    pub last_diff_ns: i64,
}

/// The most one compensation step moves the clock, ns.
const MAX_STEP_NS: i64 = 10_000;
/// The rate correction's bound, ppb (a real ESC's speed counter covers a few hundred ppm).
const MAX_CORRECTION_PPB: i64 = 500_000;

impl DcClock {
    /// A clock reading `start_local` at bus time 0, running `drift_ppb` fast.
    pub fn new(start_local: u64, drift_ppb: i64) -> Self {
        Self {
            anchor_t: 0,
            anchor_local: start_local,
            drift_ppb,
            correction_ppb: 0,
            next_sync0: None,
            sync0_events: 0,
            last_diff_ns: 0,
        }
    }

    /// The local time at bus time `t`, ns.
    pub fn local(&self, t: u64) -> u64 {
        let dt = i128::from(t) - i128::from(self.anchor_t);
        let rate = 1_000_000_000i128 + i128::from(self.drift_ppb + self.correction_ppb);
        (i128::from(self.anchor_local) + dt * rate / 1_000_000_000) as u64
    }

    /// One compensation step at bus time `t` with difference `diff_ns` (own minus expected).
    pub fn compensate(&mut self, t: u64, diff_ns: i64) {
        let now = self.local(t);
        self.anchor_t = t;
        let step = (diff_ns / 4).clamp(-MAX_STEP_NS, MAX_STEP_NS);
        self.anchor_local = (i128::from(now) - i128::from(step)) as u64;
        self.correction_ppb =
            (self.correction_ppb - diff_ns / 2).clamp(-MAX_CORRECTION_PPB, MAX_CORRECTION_PPB);
        self.last_diff_ns = diff_ns;
    }

    /// Resets the compensation (a write of the speed counter start, 0x0930): the rate
    /// correction and the last difference start again from 0.
    pub fn reset_loop(&mut self, t: u64) {
        let now = self.local(t);
        self.anchor_t = t;
        self.anchor_local = now;
        self.correction_ppb = 0;
        self.last_diff_ns = 0;
    }

    /// Starts SYNC0 at system time `start` (or stops it with `None`).
    pub fn set_sync0(&mut self, start: Option<u64>) {
        self.next_sync0 = start;
    }

    /// Whether SYNC0 runs.
    pub fn sync0_running(&self) -> bool {
        self.next_sync0.is_some()
    }

    /// The SYNC0 events due up to system time `system_now` with cycle `cycle_ns`: how many
    /// fired (each latches the outputs; only the last one's data matter).
    pub fn due_sync0(&mut self, system_now: u64, cycle_ns: u64) -> u64 {
        let Some(next) = self.next_sync0 else {
            return 0;
        };
        if system_now < next || cycle_ns == 0 {
            return 0;
        }
        let n = (system_now - next) / cycle_ns + 1;
        self.next_sync0 = Some(next + n * cycle_ns);
        self.sync0_events += n;
        n
    }
}

/// The 0x092C encoding of a difference: sign bit 31 when negative, magnitude in 30..0.
pub fn diff_register(diff_ns: i64) -> u32 {
    let magnitude = diff_ns.unsigned_abs().min(0x7FFF_FFFF) as u32;
    if diff_ns < 0 {
        magnitude | 0x8000_0000
    } else {
        magnitude
    }
}

/// The difference a 0x092C value encodes, ns.
pub fn diff_from_register(v: u32) -> i64 {
    let m = i64::from(v & 0x7FFF_FFFF);
    if v & 0x8000_0000 != 0 { -m } else { m }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_drifting_clock_follows_the_reference_under_compensation() {
        // The reference runs true from 0; this one starts 3 us off and runs 40 ppm fast.
        let mut c = DcClock::new(3_000, 40_000);
        let mut worst_late = 0i64;
        for k in 1..=3000u64 {
            let t = k * 1_000_000;
            let diff = c.local(t) as i64 - t as i64;
            c.compensate(t, diff);
            if k > 2000 {
                worst_late = worst_late.max(diff.abs());
            }
        }
        assert!(worst_late < 20, "settled within 20 ns: {worst_late}");
        assert!(
            (c.correction_ppb + 40_000).abs() < 1_000,
            "{}",
            c.correction_ppb
        );
    }

    #[test]
    fn sync0_events_come_every_cycle_from_the_start_time() {
        let mut c = DcClock::new(0, 0);
        c.set_sync0(Some(5_000_000));
        assert_eq!(c.due_sync0(4_999_999, 1_000_000), 0);
        assert_eq!(c.due_sync0(5_000_000, 1_000_000), 1);
        assert_eq!(c.due_sync0(5_999_999, 1_000_000), 0);
        assert_eq!(c.due_sync0(8_500_000, 1_000_000), 3);
        assert_eq!(c.sync0_events, 4);
    }

    #[test]
    fn the_difference_register_is_sign_and_magnitude() {
        for d in [0i64, 1, -1, 12_345, -12_345] {
            assert_eq!(diff_from_register(diff_register(d)), d);
        }
        assert_eq!(diff_register(-5), 0x8000_0005);
        assert_eq!(diff_register(i64::MAX), 0x7FFF_FFFF);
    }
}
