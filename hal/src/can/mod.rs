//! CAN: the force/torque sensors on a CAN bus beside the drives' fieldbus.
//!
//! The mission's cell reads its wrist force/torque sensors over CAN (ATI's CAN interface,
//! docs/design.md section 8) while the drives stay on EtherCAT or the sim bus: twelve CiA 402
//! drives at 1 kHz do not fit one 1 Mbit/s CAN bus (about 40 frames a millisecond), two
//! sensors do (six frames, about two thirds of the bus). This module holds that wire protocol
//! and its master side without any I/O:
//!
//! - [`Frame`], a classic CAN data frame with an 11-bit identifier, and [`CanTransport`], what
//!   the master needs of a CAN socket (the real one is [`socket::SocketCan`], feature
//!   `socketcan`; `sim_hal::can` gives an in-memory bus with simulated sensors);
//! - [`ati`], the sensor's frames: a request `0x02` on the sensor's base id is answered by
//!   `base + 5` (Fx, Tx, Fy, Ty) and `base + 6` (Fz, Tz, status, sample counter), all int16
//!   little-endian, wrenches in counts ([`ati::Scaling`]);
//! - [`CanFt`], a [`CellBus`] over any other bus that replaces the F/T half of its inputs with
//!   the CAN sensors' readings: it sends both requests, runs the inner exchange while the
//!   sensors answer, then collects the four replies within a deadline.
//!
//! # Errors
//! A CAN problem costs the readings of the sensors it touched, for that cycle only, never the
//! drives' feedback: the exchange still succeeds, with each failed sensor's previous reading
//! (same sample counter, which the controller's F/T supervision faults on when it lasts) and
//! the other sensor's new one, and the problem is counted and kept
//! as a [`CanFtError`] naming the arm and base id ([`CanFt::last_error`]): a sensor that does
//! not answer within the deadline is [`ErrorKind::Timeout`], a reply of the wrong length
//! [`ErrorKind::Protocol`]. Errors of the inner bus are returned as they are. Frames of other
//! identifiers on the bus are ignored and counted.

#[cfg(feature = "socketcan")]
pub mod socket;

use std::time::Duration;

use ipc_types::MAX_ARMS;
use ipc_types::bus::{BusInputs, BusOutputs, FtInput};

use crate::{CellBus, Error, ErrorKind, monotonic_ns};

/// Reply-collection marks of one sensor.
const REPLY_A: u8 = 0b01;
const REPLY_B: u8 = 0b10;
const REPLIES_BOTH: u8 = REPLY_A | REPLY_B;
const REPLY_BAD: u8 = 0x80;

/// Frames an exchange drops at most before it sends its requests.
const MAX_DRAIN: usize = 64;

/// Largest 11-bit identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A classic CAN data frame with a standard (11-bit) identifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

impl Frame {
    /// A frame with identifier `id` and payload `data`; `None` when the id does not fit 11
    /// bits or the payload is over 8 bytes.
    pub fn new(id: u16, data: &[u8]) -> Option<Self> {
        if id > MAX_STANDARD_ID || data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Self {
            id,
            len: data.len() as u8,
            data: d,
        })
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The payload (0 to 8 bytes).
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }
}

/// What the master needs of a CAN interface.
///
/// # Contract
/// `send` queues one frame without waiting for the bus (a full transmit queue is an error of
/// kind [`ErrorKind::Timeout`]); `recv` returns the next received frame, or `Ok(None)` when
/// none arrived within `timeout`. Neither allocates.
pub trait CanTransport {
    type Error: Error + std::error::Error + Send + Sync + 'static;

    fn send(&mut self, frame: &Frame) -> Result<(), Self::Error>;

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, Self::Error>;
}

/// ATI's CAN protocol for its F/T sensors (docs/design.md section 8).
pub mod ati {
    use ipc_types::Wrench;

    use super::Frame;

    /// Request opcode: read one sample (sent on the base id, one byte).
    pub const REQUEST_SAMPLE: u8 = 0x02;
    /// Request opcode: record the current reading as the bias.
    pub const REQUEST_BIAS: u8 = 0x04;
    /// Offset of the first reply (Fx, Tx, Fy, Ty) from the base id.
    pub const REPLY_A_OFFSET: u16 = 5;
    /// Offset of the second reply (Fz, Tz, status, sample counter) from the base id.
    pub const REPLY_B_OFFSET: u16 = 6;
    /// Status bit: any error (the sensor's reading is not to be trusted).
    pub const STATUS_ERROR: u16 = 0x8000;
    /// Status bit: a gauge saturated.
    pub const STATUS_SATURATED: u16 = 0x0001;
    /// Bit of [`ipc_types::bus::FtInput::status`] that [`STATUS_ERROR`] maps to.
    pub const FT_INPUT_ERROR: u32 = 1 << 31;

    /// Counts per SI unit of one sensor (its calibration; int16 on the wire bounds the range
    /// to 32767 counts).
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Scaling {
        /// Counts per newton.
        pub counts_per_force: f64,
        /// Counts per newton metre.
        pub counts_per_torque: f64,
    }

    impl Scaling {
        /// The simulator's sensor: 0.01 N and 0.1 mN m a count, +-327 N and +-3.27 N m.
        pub const SIM: Self = Self {
            counts_per_force: 100.0,
            counts_per_torque: 10_000.0,
        };
    }

    /// One sample as the two reply frames carry it.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub struct Sample {
        /// Fx, Fy, Fz, Tx, Ty, Tz in counts.
        pub counts: [i16; 6],
        pub status: u16,
        pub sample_counter: u16,
    }

    impl Sample {
        /// The sample of `wrench` (SI) in counts, saturating at the int16 range (and setting
        /// [`STATUS_SATURATED`] where it did).
        pub fn from_wrench(wrench: &Wrench, s: &Scaling, status: u16, sample_counter: u16) -> Self {
            let mut counts = [0i16; 6];
            let mut saturated = false;
            let values = wrench.force_n.iter().chain(wrench.torque_nm.iter());
            for (k, v) in values.enumerate() {
                let per = if k < 3 {
                    s.counts_per_force
                } else {
                    s.counts_per_torque
                };
                let c = (v * per).round();
                if c > i16::MAX as f64 || c < i16::MIN as f64 || !c.is_finite() {
                    saturated = true;
                }
                // `as` saturates (NaN to 0).
                counts[k] = c as i16;
            }
            Self {
                counts,
                status: status | if saturated { STATUS_SATURATED } else { 0 },
                sample_counter,
            }
        }

        /// The wrench in SI units.
        pub fn wrench(&self, s: &Scaling) -> Wrench {
            let c = self.counts.map(f64::from);
            Wrench {
                force_n: [c[0], c[1], c[2]].map(|v| v / s.counts_per_force),
                torque_nm: [c[3], c[4], c[5]].map(|v| v / s.counts_per_torque),
            }
        }

        /// The two reply frames of a sensor on `base_id`.
        pub fn encode(&self, base_id: u16) -> [Frame; 2] {
            let [fx, fy, fz, tx, ty, tz] = self.counts;
            let mut a = [0u8; 8];
            for (k, v) in [fx, tx, fy, ty].into_iter().enumerate() {
                a[2 * k..2 * k + 2].copy_from_slice(&v.to_le_bytes());
            }
            let mut b = [0u8; 8];
            b[0..2].copy_from_slice(&fz.to_le_bytes());
            b[2..4].copy_from_slice(&tz.to_le_bytes());
            b[4..6].copy_from_slice(&self.status.to_le_bytes());
            b[6..8].copy_from_slice(&self.sample_counter.to_le_bytes());
            // Base ids are checked to leave room for the offsets (`super::CanFtConfig`).
            let frame = |off: u16, d: &[u8; 8]| {
                Frame::new(base_id + off, d).unwrap_or(Frame {
                    id: 0,
                    len: 0,
                    data: [0; 8],
                })
            };
            [frame(REPLY_A_OFFSET, &a), frame(REPLY_B_OFFSET, &b)]
        }

        /// Fills Fx, Tx, Fy, Ty from the first reply's 8 bytes.
        pub fn decode_a(&mut self, d: &[u8; 8]) {
            let v = |k: usize| i16::from_le_bytes([d[2 * k], d[2 * k + 1]]);
            self.counts[0] = v(0);
            self.counts[3] = v(1);
            self.counts[1] = v(2);
            self.counts[4] = v(3);
        }

        /// Fills Fz, Tz, status and the sample counter from the second reply's 8 bytes.
        pub fn decode_b(&mut self, d: &[u8; 8]) {
            let v = |k: usize| [d[2 * k], d[2 * k + 1]];
            self.counts[2] = i16::from_le_bytes(v(0));
            self.counts[5] = i16::from_le_bytes(v(1));
            self.status = u16::from_le_bytes(v(2));
            self.sample_counter = u16::from_le_bytes(v(3));
        }
    }

    /// The one-byte request frame `opcode` to the sensor on `base_id`.
    pub fn request(base_id: u16, opcode: u8) -> Frame {
        Frame::new(base_id, &[opcode]).unwrap_or(Frame {
            id: 0,
            len: 0,
            data: [0; 8],
        })
    }
}

/// Where the cell's sensors sit on the CAN bus and how to read them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanFtConfig {
    /// Arms, each with its sensor, 1..=[`MAX_ARMS`]: the first `arms` slots of `base_ids`
    /// and `scaling` are used, the others never read.
    pub arms: usize,
    /// Base identifier of each arm's sensor.
    pub base_ids: [u16; MAX_ARMS],
    pub scaling: [ati::Scaling; MAX_ARMS],
    /// How long after the inner exchange the replies may take.
    pub receive_timeout: Duration,
}

impl CanFtConfig {
    /// The sensors' base identifiers (the first `arms` slots).
    pub fn bases(&self) -> &[u16] {
        &self.base_ids[..self.arms.min(MAX_ARMS)]
    }

    /// The identifiers the master waits for: each sensor's two replies (a socket's receive
    /// filter).
    pub fn reply_ids(&self) -> Vec<u16> {
        self.bases()
            .iter()
            .flat_map(|b| {
                [
                    b.saturating_add(ati::REPLY_A_OFFSET),
                    b.saturating_add(ati::REPLY_B_OFFSET),
                ]
            })
            .collect()
    }

    /// Checks the identifiers: each base id and its two reply ids fit 11 bits, and no id of
    /// one sensor is an id of the other.
    ///
    /// # Errors
    /// A sentence naming the arm, the id and what was expected.
    pub fn check(&self) -> Result<(), String> {
        if !(1..=MAX_ARMS).contains(&self.arms) {
            return Err(format!("{} arms, expected 1..={MAX_ARMS}", self.arms));
        }
        for (a, b) in self.bases().iter().enumerate() {
            if *b == 0 || *b + ati::REPLY_B_OFFSET > MAX_STANDARD_ID {
                return Err(format!(
                    "arm {a}: base id {b:#05x} expected within 0x001..={:#05x} (replies on base + 5 and + 6 must fit 11 bits)",
                    MAX_STANDARD_ID - ati::REPLY_B_OFFSET
                ));
            }
        }
        for a in 0..self.arms {
            for b in a + 1..self.arms {
                let (x, y) = (self.base_ids[a], self.base_ids[b]);
                if x.abs_diff(y) <= ati::REPLY_B_OFFSET {
                    return Err(format!(
                        "arms {a} and {b}: base ids {x:#05x} and {y:#05x} overlap (each sensor uses base, base + 5 and base + 6; expected them at least 7 apart)"
                    ));
                }
            }
        }
        for (a, s) in self.scaling.iter().enumerate().take(self.arms) {
            let ok = |v: f64| v.is_finite() && v > 0.0;
            if !ok(s.counts_per_force) || !ok(s.counts_per_torque) {
                return Err(format!(
                    "arm {a}: counts per force {} and per torque {} expected finite and above 0",
                    s.counts_per_force, s.counts_per_torque
                ));
            }
        }
        Ok(())
    }
}

/// Why the F/T half of an exchange of [`CanFt`] failed.
#[derive(Debug, thiserror::Error)]
pub enum CanFtError<T: std::fmt::Debug> {
    #[error("CAN: {0}")]
    Transport(T),
    #[error(
        "F/T sensor of arm {arm} (CAN base id {base_id:#05x}) did not answer within {timeout_us} us: {missing} missing"
    )]
    Timeout {
        arm: usize,
        base_id: u16,
        timeout_us: u64,
        missing: &'static str,
    },
    #[error("F/T sensor of arm {arm}: frame {id:#05x} has {len} bytes, expected 8")]
    Protocol { arm: usize, id: u16, len: usize },
}

impl<T: Error> Error for CanFtError<T> {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Transport(e) => e.kind(),
            Self::Timeout { .. } => ErrorKind::Timeout,
            Self::Protocol { .. } => ErrorKind::Protocol,
        }
    }
}

/// Counters of a [`CanFt`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFtStats {
    /// Exchanges whose both sensors answered.
    pub complete: u64,
    /// Exchanges in which a sensor's reading failed (its previous one was kept; the other
    /// sensor's, when it came, was taken).
    pub failed: u64,
    /// Frames on the bus that were no reply this master waited for.
    pub foreign_frames: u64,
    /// Frames already queued when an exchange began (late replies), dropped.
    pub stale_frames: u64,
}

/// A [`CellBus`] that reads the F/T sensors over CAN and everything else over `bus`.
#[derive(Debug)]
pub struct CanFt<B, T: CanTransport> {
    bus: B,
    can: T,
    cfg: CanFtConfig,
    /// The wire's 16-bit sample counter of each sensor, extended to the 32 bits of the
    /// process image (the controller watches it for a frozen sensor).
    last_wire_counter: [Option<u16>; MAX_ARMS],
    counter: [u32; MAX_ARMS],
    /// Each sensor's last complete reading, kept through the exchanges it failed.
    last_ft: [FtInput; MAX_ARMS],
    stats: CanFtStats,
    last_error: Option<CanFtError<T::Error>>,
}

impl<B: CellBus, T: CanTransport> CanFt<B, T> {
    /// Reads the sensors of `cfg` on `can` and everything else over `bus`.
    ///
    /// # Errors
    /// [`CanFtConfig::check`]'s sentence.
    pub fn new(bus: B, can: T, cfg: CanFtConfig) -> Result<Self, String> {
        cfg.check()?;
        Ok(Self {
            bus,
            can,
            cfg,
            last_wire_counter: [None; MAX_ARMS],
            counter: [0; MAX_ARMS],
            last_ft: [FtInput::default(); MAX_ARMS],
            stats: CanFtStats::default(),
            last_error: None,
        })
    }

    pub fn stats(&self) -> CanFtStats {
        self.stats
    }

    /// The newest CAN problem (its exchange kept the previous F/T readings).
    pub fn last_error(&self) -> Option<&CanFtError<T::Error>> {
        self.last_error.as_ref()
    }

    pub fn inner(&self) -> &B {
        &self.bus
    }

    /// Asks both sensors to take their current reading as the bias (ATI's request 0x04).
    /// The controller tares in software (`HalCell::tare_all`); this is for commissioning.
    ///
    /// # Errors
    /// The transport's.
    pub fn bias_sensors(&mut self) -> Result<(), T::Error> {
        for &b in self.cfg.bases() {
            self.can.send(&ati::request(b, ati::REQUEST_BIAS))?;
        }
        Ok(())
    }

    /// Collects the four replies until `deadline_ns` (monotonic) into `samples`, marking in
    /// `got` what came (bit 0: reply A, bit 1: reply B; [`REPLY_BAD`]: a malformed reply).
    /// Returns the first problem; the arms that are complete are complete either way.
    fn collect(
        &mut self,
        deadline_ns: u64,
        samples: &mut [ati::Sample; MAX_ARMS],
        got: &mut [u8; MAX_ARMS],
    ) -> Result<(), CanFtError<T::Error>> {
        let mut first_bad = None;
        while got.iter().any(|g| *g != REPLIES_BOTH && *g != REPLY_BAD) {
            let left = deadline_ns.saturating_sub(monotonic_ns());
            let frame = if left == 0 {
                None
            } else {
                self.can
                    .recv(Duration::from_nanos(left))
                    .map_err(CanFtError::Transport)?
            };
            let Some(f) = frame else {
                let arm = got
                    .iter()
                    .position(|g| *g != REPLIES_BOTH && *g != REPLY_BAD)
                    .unwrap_or(0);
                return Err(first_bad.unwrap_or(CanFtError::Timeout {
                    arm,
                    base_id: self.cfg.base_ids[arm],
                    timeout_us: self.cfg.receive_timeout.as_micros() as u64,
                    missing: match got[arm] {
                        REPLY_A => "reply base + 6 (Fz, Tz, status, counter)",
                        REPLY_B => "reply base + 5 (Fx, Tx, Fy, Ty)",
                        _ => "both replies",
                    },
                }));
            };
            let mut matched = false;
            for (a, base) in self.cfg.bases().iter().enumerate() {
                let bit = match f.id().wrapping_sub(*base) {
                    ati::REPLY_A_OFFSET => REPLY_A,
                    ati::REPLY_B_OFFSET => REPLY_B,
                    _ => continue,
                };
                matched = true;
                if got[a] == REPLY_BAD {
                    continue;
                }
                let Ok(d) = <&[u8; 8]>::try_from(f.data()) else {
                    got[a] = REPLY_BAD;
                    first_bad.get_or_insert(CanFtError::Protocol {
                        arm: a,
                        id: f.id(),
                        len: f.data().len(),
                    });
                    continue;
                };
                if bit == REPLY_A {
                    samples[a].decode_a(d);
                } else {
                    samples[a].decode_b(d);
                }
                got[a] |= bit;
            }
            if !matched {
                self.stats.foreign_frames += 1;
            }
        }
        first_bad.map_or(Ok(()), Err)
    }

    /// Takes the complete samples of `got` into the readings handed out.
    fn apply(&mut self, samples: &[ati::Sample; MAX_ARMS], got: &[u8; MAX_ARMS]) {
        for a in 0..self.cfg.arms.min(MAX_ARMS) {
            if got[a] != REPLIES_BOTH {
                continue;
            }
            let s = &samples[a];
            let step = match self.last_wire_counter[a] {
                Some(prev) => u32::from(s.sample_counter.wrapping_sub(prev)),
                None => u32::from(s.sample_counter),
            };
            self.last_wire_counter[a] = Some(s.sample_counter);
            self.counter[a] = self.counter[a].wrapping_add(step);
            let mut status = 0u32;
            if s.status & ati::STATUS_ERROR != 0 {
                status |= ati::FT_INPUT_ERROR;
            }
            if s.status & ati::STATUS_SATURATED != 0 {
                status |= 1;
            }
            self.last_ft[a] = FtInput {
                wrench: s.wrench(&self.cfg.scaling[a]),
                status,
                sample_counter: self.counter[a],
            };
        }
    }
}

impl<B: CellBus, T: CanTransport> CellBus for CanFt<B, T> {
    type Error = B::Error;

    /// Sends both sample requests, runs the inner exchange while the sensors answer, then
    /// waits for the replies up to the configured timeout.
    fn exchange(
        &mut self,
        outputs: &BusOutputs,
        inputs: &mut BusInputs,
    ) -> Result<(), Self::Error> {
        // Late replies of an earlier cycle must not pass for this cycle's: drop what is
        // queued (bounded, so that a babbling node cannot hold the loop).
        for _ in 0..MAX_DRAIN {
            match self.can.recv(Duration::ZERO) {
                Ok(Some(_)) => self.stats.stale_frames += 1,
                Ok(None) | Err(_) => break,
            }
        }
        let mut sent = Ok(());
        for &b in self.cfg.bases() {
            sent = sent.and_then(|()| self.can.send(&ati::request(b, ati::REQUEST_SAMPLE)));
        }
        self.bus.exchange(outputs, inputs)?;
        let mut samples = [ati::Sample::default(); MAX_ARMS];
        // The slots of arms the cell does not have count as complete: nothing is awaited.
        let mut got = [REPLIES_BOTH; MAX_ARMS];
        got[..self.cfg.bases().len()].fill(0);
        let result = sent.map_err(CanFtError::Transport).and_then(|()| {
            let deadline = monotonic_ns() + self.cfg.receive_timeout.as_nanos() as u64;
            self.collect(deadline, &mut samples, &mut got)
        });
        self.apply(&samples, &got);
        match result {
            Ok(()) => self.stats.complete += 1,
            Err(e) => {
                self.stats.failed += 1;
                self.last_error = Some(e);
            }
        }
        inputs.ft = self.last_ft;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::Wrench;

    #[test]
    fn a_sample_survives_the_wire() {
        let w = Wrench {
            force_n: [1.23, -4.56, 12.0],
            torque_nm: [0.0123, -0.0456, 0.067],
        };
        let s = ati::Sample::from_wrench(&w, &ati::Scaling::SIM, 0, 65535);
        let [a, b] = s.encode(0x100);
        assert_eq!((a.id(), b.id()), (0x105, 0x106));
        let mut back = ati::Sample::default();
        back.decode_a(a.data().try_into().expect("8 bytes"));
        back.decode_b(b.data().try_into().expect("8 bytes"));
        assert_eq!(back, s);
        let r = back.wrench(&ati::Scaling::SIM);
        for k in 0..3 {
            assert!((r.force_n[k] - w.force_n[k]).abs() <= 0.5 / 100.0);
            assert!((r.torque_nm[k] - w.torque_nm[k]).abs() <= 0.5 / 10_000.0);
        }
        // The layout: Fx, Tx, Fy, Ty in the first frame, little-endian.
        assert_eq!(a.data()[0..2], 123i16.to_le_bytes());
        assert_eq!(a.data()[2..4], 123i16.to_le_bytes());
        assert_eq!(a.data()[4..6], (-456i16).to_le_bytes());
        assert_eq!(b.data()[6..8], [0xFF, 0xFF]);
    }

    #[test]
    fn out_of_range_saturates_and_says_so() {
        let w = Wrench {
            force_n: [1000.0, 0.0, 0.0],
            torque_nm: [0.0; 3],
        };
        let s = ati::Sample::from_wrench(&w, &ati::Scaling::SIM, 0, 0);
        assert_eq!(s.counts[0], i16::MAX);
        assert_ne!(s.status & ati::STATUS_SATURATED, 0);
    }

    #[test]
    fn frames_refuse_what_classic_can_cannot_carry() {
        assert!(Frame::new(0x800, &[]).is_none());
        assert!(Frame::new(0x7FF, &[0; 9]).is_none());
        assert_eq!(Frame::new(0x7FF, &[1, 2]).expect("fits").data(), &[1, 2]);
    }

    #[test]
    fn the_config_check_names_the_bad_id() {
        let mut c = CanFtConfig {
            arms: 2,
            base_ids: [0x100, 0x104],
            scaling: [ati::Scaling::SIM; MAX_ARMS],
            receive_timeout: Duration::from_micros(500),
        };
        let e = c.check().expect_err("overlap");
        assert!(
            e.contains("0x100") && e.contains("0x104") && e.contains("overlap"),
            "{e}"
        );
        c.base_ids = [0x100, 0x7FC];
        let e = c.check().expect_err("too high");
        assert!(e.contains("arm 1") && e.contains("0x7fc"), "{e}");
        c.base_ids = [0x100, 0x110];
        assert!(c.check().is_ok());
        assert_eq!(c.reply_ids(), [0x105, 0x106, 0x115, 0x116]);
        // One arm: arm B's slot is neither checked nor listened for.
        c.arms = 1;
        c.base_ids[1] = 0x100;
        assert!(c.check().is_ok());
        assert_eq!(c.reply_ids(), [0x105, 0x106]);
        c.arms = 0;
        assert!(c.check().expect_err("no arm").contains("0 arms"));
        c.arms = 2;
        c.base_ids[1] = 0x110;
        c.scaling[0].counts_per_force = 0.0;
        assert!(c.check().expect_err("zero").contains("arm 0"));
    }
}
