//! EtherCAT: the cell's slaves, their process data objects and the master backend.
//!
//! The cell on EtherCAT is a line of slaves: each arm's six joint drives (CiA 402 in cyclic
//! synchronous velocity, docs/design.md section 7), then one force/torque sensor per arm (ATI
//! Axia80 class). This module holds what both ends of the wire agree on, without any I/O:
//! the slaves' identities, the simulator's PDO mappings ([`DRIVE_RXPDO`], [`DRIVE_TXPDO`],
//! [`FT_TXPDO`]), a drive's mapping as configured ([`profile`]) and the conversion of each
//! PDO between bytes and the SI process image of [`ipc_types::bus`] ([`Scaling`]). The master
//! ([`master::EthercatBus`], feature `ethercat`, SOEM) and the simulator's slave emulator
//! (`sim_hal::ethercat`) both use it. [`esi`] reads a vendor's
//! ESI file (ETG.2000) and renders a real drive's `[hal.ethercat.drive]` configuration section
//! from it: its identity and the PDOs that carry this layout's objects.
//!
//! # Process data
//! Every entry is byte-aligned and little-endian, as on the wire.
//!
//! | PDO | entries (index:sub, type) | bytes |
//! |---|---|---|
//! | drive RxPDO 0x1600 (master to drive) | 0x6040 controlword u16, 0x60FF target velocity i32, 0x6060 mode i8, 8 bits padding | 8 |
//! | drive TxPDO 0x1A00 (drive to master) | 0x6041 statusword u16, 0x6064 position actual i32, 0x606C velocity actual i32, 0x6061 mode display i8, 8 bits padding, 0x603F error code u16 | 14 |
//! | F/T TxPDO 0x1A00 (sensor to master) | 0x6000:1..6 Fx, Fy, Fz, Tx, Ty, Tz counts i32, 0x6010 status u32, 0x6020 sample counter u32 | 32 |
//!
//! Positions are encoder counts, velocities counts per second, wrenches counts (ATI's
//! counts per force and per torque); [`Scaling`] holds the factors.
//!
//! # Other drives
//! The layout above is the simulator's drive and the default. A real drive is described by
//! a [`DriveProfile`] ([`profile`]; the configuration's `[hal.ethercat.drive]`, which
//! [`esi`] makes from a vendor's ESI file): its identity, the PDOs the master writes over
//! CoE in PRE-OP, in any order of the CiA 402 objects, and start-up SDOs. The drives' PDOs
//! are then read and written through its [`DriveCodec`]; the sensors keep [`FT_TXPDO`].

pub mod coe;
pub mod esi;
#[cfg(feature = "ethercat")]
pub mod master;
pub mod profile;
#[cfg(feature = "ethercat")]
pub mod soem;

use profile::slot;
pub use profile::{DriveCodec, DriveProfile};

use ipc_types::Wrench;
use ipc_types::bus::{DriveInput, DriveOutput, FtInput};

/// Vendor id of the simulator's slaves (SII word 0x08). Not a registered ETG vendor id: a real
/// cell configures its drives' and sensors' identities ([`SlaveIdentity`]).
pub const SIM_VENDOR_ID: u32 = 0x00E1_5E60;
/// Product code of the simulator's CiA 402 joint drive.
pub const SIM_DRIVE_PRODUCT: u32 = 0x0402_0068;
/// Product code of the simulator's force/torque sensor.
pub const SIM_FT_PRODUCT: u32 = 0x0000_A080;

/// A slave's identity as its SII gives it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SlaveIdentity {
    pub vendor_id: u32,
    pub product_code: u32,
}

impl SlaveIdentity {
    /// The simulator's joint drive.
    pub const SIM_DRIVE: Self = Self {
        vendor_id: SIM_VENDOR_ID,
        product_code: SIM_DRIVE_PRODUCT,
    };
    /// The simulator's force/torque sensor.
    pub const SIM_FT: Self = Self {
        vendor_id: SIM_VENDOR_ID,
        product_code: SIM_FT_PRODUCT,
    };
}

/// CoE data types of PDO entries (CiA 301 / ETG.1000.6).
pub mod data_type {
    pub const INTEGER8: u8 = 0x02;
    pub const INTEGER32: u8 = 0x04;
    pub const UNSIGNED16: u8 = 0x06;
    pub const UNSIGNED32: u8 = 0x07;
    /// Padding ("gap") entries have index 0.
    pub const PADDING: u8 = 0x00;
}

/// One mapped object of a PDO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoEntry {
    pub index: u16,
    pub subindex: u8,
    pub data_type: u8,
    pub bits: u8,
}

const fn entry(index: u16, subindex: u8, data_type: u8, bits: u8) -> PdoEntry {
    PdoEntry {
        index,
        subindex,
        data_type,
        bits,
    }
}

/// A PDO: its index and entries, in wire order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pdo {
    pub index: u16,
    pub entries: &'static [PdoEntry],
}

impl Pdo {
    /// Bytes on the wire.
    pub const fn bytes(&self) -> usize {
        let mut bits = 0usize;
        let mut k = 0;
        while k < self.entries.len() {
            bits += self.entries[k].bits as usize;
            k += 1;
        }
        bits.div_ceil(8)
    }
}

use data_type::{INTEGER8, INTEGER32, PADDING, UNSIGNED16, UNSIGNED32};

/// The drive's RxPDO (outputs). See the module docs.
pub const DRIVE_RXPDO: Pdo = Pdo {
    index: 0x1600,
    entries: &[
        entry(0x6040, 0, UNSIGNED16, 16),
        entry(0x60FF, 0, INTEGER32, 32),
        entry(0x6060, 0, INTEGER8, 8),
        entry(0x0000, 0, PADDING, 8),
    ],
};

/// The drive's TxPDO (inputs). See the module docs.
pub const DRIVE_TXPDO: Pdo = Pdo {
    index: 0x1A00,
    entries: &[
        entry(0x6041, 0, UNSIGNED16, 16),
        entry(0x6064, 0, INTEGER32, 32),
        entry(0x606C, 0, INTEGER32, 32),
        entry(0x6061, 0, INTEGER8, 8),
        entry(0x0000, 0, PADDING, 8),
        entry(0x603F, 0, UNSIGNED16, 16),
    ],
};

/// The force/torque sensor's TxPDO (inputs). See the module docs.
pub const FT_TXPDO: Pdo = Pdo {
    index: 0x1A00,
    entries: &[
        entry(0x6000, 1, INTEGER32, 32),
        entry(0x6000, 2, INTEGER32, 32),
        entry(0x6000, 3, INTEGER32, 32),
        entry(0x6000, 4, INTEGER32, 32),
        entry(0x6000, 5, INTEGER32, 32),
        entry(0x6000, 6, INTEGER32, 32),
        entry(0x6010, 0, UNSIGNED32, 32),
        entry(0x6020, 0, UNSIGNED32, 32),
    ],
};

/// Output bytes of a drive.
pub const DRIVE_OUTPUT_BYTES: usize = DRIVE_RXPDO.bytes();
/// Input bytes of a drive.
pub const DRIVE_INPUT_BYTES: usize = DRIVE_TXPDO.bytes();
/// Input bytes of a force/torque sensor.
pub const FT_INPUT_BYTES: usize = FT_TXPDO.bytes();

/// Conversion between the PDOs' integer units and SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scaling {
    /// Encoder counts per joint revolution (position and velocity units of the drives).
    pub counts_per_rev: f64,
    /// Sensor counts per newton.
    pub counts_per_force: f64,
    /// Sensor counts per newton metre.
    pub counts_per_torque: f64,
}

impl Default for Scaling {
    /// The simulator's drives (2^20 counts per revolution) and an Axia80's calibration
    /// (1,000,000 counts per N and per N m).
    fn default() -> Self {
        Self {
            counts_per_rev: f64::from(1u32 << 20),
            counts_per_force: 1.0e6,
            counts_per_torque: 1.0e6,
        }
    }
}

/// `x` rounded to the nearest integer, saturated to the i32 range (NaN gives 0).
fn to_i32(x: f64) -> i32 {
    // `as` saturates and maps NaN to 0.
    x.round() as i32
}

/// Writes `bytes` at `at` when the object is mapped and fits in `buf`.
#[inline]
fn put(buf: &mut [u8], at: Option<usize>, bytes: &[u8]) {
    if let Some(dst) = at.and_then(|at| buf.get_mut(at..at + bytes.len())) {
        dst.copy_from_slice(bytes);
    }
}

/// The `N` bytes at `at`, zeros when the object is not mapped or does not fit.
#[inline]
fn get<const N: usize>(buf: &[u8], at: Option<usize>) -> [u8; N] {
    let mut a = [0u8; N];
    if let Some(src) = at.and_then(|at| buf.get(at..at + N)) {
        a.copy_from_slice(src);
    }
    a
}

fn rd_i32(b: &[u8], at: usize) -> i32 {
    i32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn rd_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

impl Scaling {
    fn counts_per_rad(&self) -> f64 {
        self.counts_per_rev / core::f64::consts::TAU
    }

    /// Writes a drive's outputs into its RxPDO image `buf` at the offsets of `codec`
    /// (objects the mapping lacks are not written; padding and other entries are left).
    pub fn encode_drive_output(&self, codec: &DriveCodec, o: &DriveOutput, buf: &mut [u8]) {
        let v = to_i32(o.target_velocity_rad_s * self.counts_per_rad());
        put(
            buf,
            codec.at(slot::CONTROLWORD),
            &o.controlword.to_le_bytes(),
        );
        put(buf, codec.at(slot::TARGET_VELOCITY), &v.to_le_bytes());
        put(
            buf,
            codec.at(slot::MODE),
            &o.mode_of_operation.to_le_bytes(),
        );
    }

    /// Reads a drive's RxPDO image (objects the mapping lacks read as 0).
    pub fn decode_drive_output(&self, codec: &DriveCodec, buf: &[u8]) -> DriveOutput {
        DriveOutput {
            controlword: u16::from_le_bytes(get(buf, codec.at(slot::CONTROLWORD))),
            mode_of_operation: i8::from_le_bytes(get(buf, codec.at(slot::MODE))),
            _reserved: [0; 5],
            target_velocity_rad_s: f64::from(i32::from_le_bytes(get(
                buf,
                codec.at(slot::TARGET_VELOCITY),
            ))) / self.counts_per_rad(),
        }
    }

    /// Writes a drive's inputs into its TxPDO image `buf` at the offsets of `codec`, with
    /// `torque_permille` for 0x6077 where it is mapped (CiA 402: per mille of rated torque).
    pub fn encode_drive_input(
        &self,
        codec: &DriveCodec,
        i: &DriveInput,
        torque_permille: i16,
        buf: &mut [u8],
    ) {
        let cpr = self.counts_per_rad();
        put(buf, codec.at(slot::STATUSWORD), &i.statusword.to_le_bytes());
        put(
            buf,
            codec.at(slot::POSITION),
            &to_i32(i.position_rad * cpr).to_le_bytes(),
        );
        put(
            buf,
            codec.at(slot::VELOCITY),
            &to_i32(i.velocity_rad_s * cpr).to_le_bytes(),
        );
        put(
            buf,
            codec.at(slot::MODE_DISPLAY),
            &i.mode_display.to_le_bytes(),
        );
        put(buf, codec.at(slot::ERROR_CODE), &i.error_code.to_le_bytes());
        put(buf, codec.at(slot::TORQUE), &torque_permille.to_le_bytes());
    }

    /// Reads a drive's TxPDO image (objects the mapping lacks read as 0).
    pub fn decode_drive_input(&self, codec: &DriveCodec, buf: &[u8]) -> DriveInput {
        let cpr = self.counts_per_rad();
        let i32_at = |k| f64::from(i32::from_le_bytes(get(buf, codec.at(k))));
        DriveInput {
            statusword: u16::from_le_bytes(get(buf, codec.at(slot::STATUSWORD))),
            mode_display: i8::from_le_bytes(get(buf, codec.at(slot::MODE_DISPLAY))),
            _reserved: 0,
            error_code: u16::from_le_bytes(get(buf, codec.at(slot::ERROR_CODE))),
            _reserved2: 0,
            position_rad: i32_at(slot::POSITION) / cpr,
            velocity_rad_s: i32_at(slot::VELOCITY) / cpr,
        }
    }

    /// Writes a sensor's inputs as its TxPDO.
    pub fn encode_ft_input(&self, i: &FtInput, buf: &mut [u8; FT_INPUT_BYTES]) {
        for k in 0..3 {
            let f = to_i32(i.wrench.force_n[k] * self.counts_per_force);
            let t = to_i32(i.wrench.torque_nm[k] * self.counts_per_torque);
            buf[4 * k..4 * k + 4].copy_from_slice(&f.to_le_bytes());
            buf[12 + 4 * k..16 + 4 * k].copy_from_slice(&t.to_le_bytes());
        }
        buf[24..28].copy_from_slice(&i.status.to_le_bytes());
        buf[28..32].copy_from_slice(&i.sample_counter.to_le_bytes());
    }

    /// Reads a sensor's TxPDO.
    pub fn decode_ft_input(&self, buf: &[u8; FT_INPUT_BYTES]) -> FtInput {
        let mut w = Wrench {
            force_n: [0.0; 3],
            torque_nm: [0.0; 3],
        };
        for k in 0..3 {
            w.force_n[k] = f64::from(rd_i32(buf, 4 * k)) / self.counts_per_force;
            w.torque_nm[k] = f64::from(rd_i32(buf, 12 + 4 * k)) / self.counts_per_torque;
        }
        FtInput {
            wrench: w,
            status: rd_u32(buf, 24),
            sample_counter: rd_u32(buf, 28),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layout_has_the_documented_sizes() {
        assert_eq!(DRIVE_OUTPUT_BYTES, 8);
        assert_eq!(DRIVE_INPUT_BYTES, 14);
        assert_eq!(FT_INPUT_BYTES, 32);
    }

    #[test]
    fn drive_pdos_round_trip_to_one_count() {
        let s = Scaling::default();
        let count = core::f64::consts::TAU / s.counts_per_rev;
        let o = DriveOutput {
            controlword: 0x000F,
            mode_of_operation: 9,
            _reserved: [0; 5],
            target_velocity_rad_s: -0.123_456,
        };
        let c = DriveCodec::sim();
        let mut b = [0u8; DRIVE_OUTPUT_BYTES];
        s.encode_drive_output(&c, &o, &mut b);
        let back = s.decode_drive_output(&c, &b);
        assert_eq!(back.controlword, 0x000F);
        assert_eq!(back.mode_of_operation, 9);
        assert!((back.target_velocity_rad_s - o.target_velocity_rad_s).abs() <= count);

        let i = DriveInput {
            statusword: 0x0237,
            mode_display: 9,
            _reserved: 0,
            error_code: 0x8612,
            _reserved2: 0,
            position_rad: -2.5,
            velocity_rad_s: 1.75,
        };
        let mut b = [0u8; DRIVE_INPUT_BYTES];
        s.encode_drive_input(&c, &i, 0, &mut b);
        let back = s.decode_drive_input(&c, &b);
        assert_eq!((back.statusword, back.mode_display), (0x0237, 9));
        assert_eq!(back.error_code, 0x8612);
        assert!((back.position_rad - i.position_rad).abs() <= count);
        assert!((back.velocity_rad_s - i.velocity_rad_s).abs() <= count);
        // Little-endian on the wire: the statusword's low byte first.
        assert_eq!(&b[0..2], &[0x37, 0x02]);
    }

    #[test]
    fn ft_pdo_round_trips_to_one_count_and_saturates() {
        let s = Scaling::default();
        let i = FtInput {
            wrench: Wrench {
                force_n: [1.5, -2.25, 30.0],
                torque_nm: [0.01, -0.002, 0.3],
            },
            status: 1 << 31,
            sample_counter: 77,
        };
        let mut b = [0u8; FT_INPUT_BYTES];
        s.encode_ft_input(&i, &mut b);
        let back = s.decode_ft_input(&b);
        for k in 0..3 {
            assert!((back.wrench.force_n[k] - i.wrench.force_n[k]).abs() <= 1e-6);
            assert!((back.wrench.torque_nm[k] - i.wrench.torque_nm[k]).abs() <= 1e-6);
        }
        assert_eq!((back.status, back.sample_counter), (1 << 31, 77));

        let mut huge = i;
        huge.wrench.force_n[0] = 1e9;
        huge.wrench.force_n[1] = f64::NAN;
        s.encode_ft_input(&huge, &mut b);
        assert_eq!(rd_i32(&b, 0), i32::MAX);
        assert_eq!(rd_i32(&b, 4), 0);
    }
}
