//! The process image of the controller's cyclic exchange with the cell.
//!
//! These are the same objects a CiA 402 drive and an F/T sensor expose over EtherCAT or CANopen
//! PDOs (controlword/statusword, mode, target and actual velocity, actual position, wrench
//! counts and status), already scaled to SI units. The "sim bus" carries them between
//! rt-controller and the simulated world process over iceoryx2; the EtherCAT and CANopen
//! backends of `hal` fill the same shapes from their own frames.

use super::{MAX_ARMS, NUM_JOINTS, SCHEMA_VERSION, Wrench};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

/// CiA 402 mode of operation: cyclic synchronous velocity.
pub const MODE_CSV: i8 = 9;

/// Outputs to one drive (RxPDO).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::bus::DriveOutput")]
pub struct DriveOutput {
    /// CiA 402 controlword (0x6040).
    pub controlword: u16,
    /// Mode of operation (0x6060); [`MODE_CSV`].
    pub mode_of_operation: i8,
    pub _reserved: [u8; 5],
    /// Target velocity (0x60FF) at the joint.
    pub target_velocity_rad_s: f64,
}

/// Inputs from one drive (TxPDO).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::bus::DriveInput")]
pub struct DriveInput {
    /// CiA 402 statusword (0x6041).
    pub statusword: u16,
    /// Mode of operation display (0x6061).
    pub mode_display: i8,
    pub _reserved: u8,
    /// Error code (0x603F); 0 when no fault.
    pub error_code: u16,
    pub _reserved2: u16,
    /// Position actual value (0x6064) at the joint.
    pub position_rad: f64,
    /// Velocity actual value (0x606C) at the joint.
    pub velocity_rad_s: f64,
}

/// Inputs from one force/torque sensor.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::bus::FtInput")]
pub struct FtInput {
    /// Raw wrench in the sensor frame (bias not removed).
    pub wrench: Wrench,
    /// Status word; bit 31 = any error, bit 0 = saturated.
    pub status: u32,
    /// Increments with every new sample; a frozen counter means a stale sensor.
    pub sample_counter: u32,
}

/// One cycle of outputs, controller to cell.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::bus::BusOutputs")]
pub struct BusOutputs {
    pub schema_version: u32,
    /// Arms the controller drives (`drives[..arm_count]`); the cell refuses another count.
    pub arm_count: u8,
    pub _reserved: [u8; 3],
    /// Cycle counter of the controller.
    pub seq: u64,
    /// Controller time of the write.
    pub stamp_ns: u64,
    pub drives: [[DriveOutput; NUM_JOINTS]; MAX_ARMS],
    pub _reserved2: [u8; 8],
}

impl BusOutputs {
    /// All-zero outputs (controlword 0: drives disabled) with the current schema version.
    pub fn new(seq: u64, stamp_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            arm_count: MAX_ARMS as u8,
            _reserved: [0; 3],
            seq,
            stamp_ns,
            drives: [[DriveOutput::default(); NUM_JOINTS]; MAX_ARMS],
            _reserved2: [0; 8],
        }
    }
}

/// One cycle of inputs, cell to controller.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("vservo::bus::BusInputs")]
pub struct BusInputs {
    pub schema_version: u32,
    /// Arms the cell has (`drives[..arm_count]`, `ft[..arm_count]`); the controller refuses
    /// another count.
    pub arm_count: u8,
    pub _reserved: [u8; 3],
    /// `seq` of the last [`BusOutputs`] the cell applied.
    pub applied_seq: u64,
    /// Cell time at which these inputs were sampled.
    pub stamp_ns: u64,
    pub drives: [[DriveInput; NUM_JOINTS]; MAX_ARMS],
    pub ft: [FtInput; MAX_ARMS],
}

impl BusInputs {
    /// All-zero inputs with the current schema version.
    pub fn new(applied_seq: u64, stamp_ns: u64) -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            arm_count: MAX_ARMS as u8,
            _reserved: [0; 3],
            applied_seq,
            stamp_ns,
            drives: [[DriveInput::default(); NUM_JOINTS]; MAX_ARMS],
            ft: [FtInput::default(); MAX_ARMS],
        }
    }
}
