//! Hardware traits of the vservo controller.
//!
//! The controller talks to its cell in one cyclic exchange per control period, the way an
//! EtherCAT master or a CANopen master with SYNC does: outputs staged during the cycle are
//! written and the newest inputs read by one [`CellBus::exchange`] call. The process image
//! of that exchange is [`ipc_types::bus::BusOutputs`] / [`ipc_types::bus::BusInputs`] (CiA 402
//! drive objects and F/T readings in SI units), so every backend (the sim bus, EtherCAT via
//! SOEM, CANopen over SocketCAN) fills the same shapes and the controller cannot tell them
//! apart except by its configuration.
//!
//! On top of the bus sit the device traits the controller logic consumes: [`DriveGroup`]
//! (one arm's joints), [`ForceTorqueSensor`] and [`Camera`].
//!
//! # Contracts common to every trait here
//! - Methods MUST NOT block for longer than the documented bound, and MUST NOT allocate after
//!   construction: they run inside the hard loop.
//! - Units are SI: rad, rad/s, m, N, N·m. Stamps are nanoseconds of the bus clock (the
//!   controller's `CLOCK_MONOTONIC`, or simulated time in lockstep).
//! - An error carries context and maps to a small [`ErrorKind`] through [`Error::kind`].
//!
//! # Features
//! - `ethercat`: EtherCAT master backend via SOEM (GPL-2.0-only: a binary built with it and
//!   distributed is GPL-2.0).
//! - `socketcan`: [`can::socket::SocketCan`], the CAN transport over Linux SocketCAN (the F/T
//!   sensors on CAN, [`can::CanFt`]).
//! - `sim-bus`: `sim_bus::SimBusClient`, the [`CellBus`] to the simulated world process
//!   over iceoryx2.
//!
//! # Modules
//! - [`alloc_count`]: the counting allocator of the no-allocation tests.
//! - [`kinematics`]: VS-068 forward kinematics, geometric Jacobian, limits, IK, reference poses.
//! - [`robot`]: arms described by URDF: the chain between two links, read at start-up, and its
//!   fixed-size, allocation-free forward kinematics and geometric Jacobian.
//! - [`cia402`]: sans-I/O CiA 402 power state machine, master and device side.
//! - [`cell`]: [`cell::Cell`], the process image over any [`CellBus`], with per-arm views that
//!   implement [`DriveGroup`] and [`ForceTorqueSensor`].
//! - [`conformance`]: the trait contracts as checks, run against every backend's tests.
//! - [`can`]: the F/T sensors on CAN (ATI's protocol) beside any drive bus, [`can::CanFt`].
//! - [`canopen`]: CiA 301 object dictionary types (PDO mapping, data types) and sans-I/O
//!   SDO client and server, transport-agnostic (CoE or CAN).
//! - [`ethercat`]: the cell's EtherCAT slaves and their PDOs, the CoE mailbox framing; with feature `ethercat` the
//!   SOEM master, [`ethercat::master::EthercatBus`].
#![cfg_attr(not(test), deny(clippy::unwrap_used))]

pub mod alloc_count;
pub mod can;
pub mod canopen;
pub mod cell;
pub mod cia402;
pub mod conformance;
pub mod ethercat;
pub mod kinematics;
pub mod robot;
#[cfg(feature = "sim-bus")]
pub mod sim_bus;

use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::{DriveState, NUM_JOINTS, Wrench};

/// The bus clock: `CLOCK_MONOTONIC` in nanoseconds, the clock every stamp of the HAL and of
/// the processes is in (see the crate docs). Does not block or allocate.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Coarse classification of every HAL error, for the controller's decisions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// No answer within the cycle's budget (lost frame, peer not running).
    Timeout,
    /// The peer or device is gone (socket closed, interface down, process died).
    Disconnected,
    /// The peer answered something that violates the protocol (working counter, bad frame).
    Protocol,
    /// The device reports a fault.
    DeviceFault,
    /// An argument was out of range or not finite.
    InvalidInput,
    /// Anything else.
    Other,
}

/// An error of a HAL implementation.
pub trait Error: core::fmt::Debug {
    /// The kind of this error.
    fn kind(&self) -> ErrorKind;
}

/// A transport that cannot fail (an in-memory test bus).
impl Error for core::convert::Infallible {
    fn kind(&self) -> ErrorKind {
        match *self {}
    }
}

impl Error for ErrorKind {
    fn kind(&self) -> ErrorKind {
        *self
    }
}

/// One cyclic exchange with the cell: write every output, read every input.
///
/// # Contract
/// - `exchange` MUST return within one control period; when the peer does not answer in
///   time it returns an error of kind [`ErrorKind::Timeout`] and leaves `inputs` unchanged.
/// - `inputs.stamp_ns` is the bus-clock time the inputs were sampled; `inputs.applied_seq`
///   is the `seq` of the newest outputs the cell had applied when it sampled them.
/// - Outputs become effective at the cell no earlier than the call and no later than one
///   period after it. A cell that stops receiving outputs MUST stop its drives (watchdog).
pub trait CellBus {
    type Error: Error;

    /// Writes `outputs`, then fills `inputs` with the newest inputs.
    ///
    /// # Errors
    /// [`ErrorKind::Timeout`] when no fresh inputs came in time, [`ErrorKind::Disconnected`]
    /// when the peer is gone, [`ErrorKind::Protocol`] for malformed exchanges.
    fn exchange(&mut self, outputs: &BusOutputs, inputs: &mut BusInputs)
    -> Result<(), Self::Error>;
}

impl<T: CellBus + ?Sized> CellBus for &mut T {
    type Error = T::Error;
    fn exchange(
        &mut self,
        outputs: &BusOutputs,
        inputs: &mut BusInputs,
    ) -> Result<(), Self::Error> {
        T::exchange(self, outputs, inputs)
    }
}

/// A power request to a drive group, CiA 402 semantics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PowerRequest {
    /// Shutdown -> switch on -> enable operation.
    Enable,
    /// Disable voltage.
    Disable,
    /// Decelerate on the drive's quick-stop ramp, then hold.
    QuickStop,
    /// Rising edge of controlword bit 7.
    FaultReset,
}

/// Joint feedback of one arm, sampled at `stamp_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointFeedback {
    pub q_rad: [f64; NUM_JOINTS],
    pub qd_rad_s: [f64; NUM_JOINTS],
    pub state: DriveState,
    pub stamp_ns: u64,
}

/// The drives of one arm.
///
/// # Contract
/// - Commands are staged and take effect at the next bus exchange; reads return what the last
///   exchange brought. Nothing here blocks.
/// - `command_velocity` is ignored by the drives unless the group is [`DriveState::Enabled`].
/// - Velocities are at the joint (after any gear ratio), in rad/s.
pub trait DriveGroup {
    type Error: Error;

    /// Stages joint velocity targets.
    ///
    /// # Errors
    /// [`ErrorKind::InvalidInput`] for a non-finite value; nothing is staged then.
    fn command_velocity(&mut self, qd_rad_s: &[f64; NUM_JOINTS]) -> Result<(), Self::Error>;

    /// Stages a power request; the state follows over the next cycles.
    fn request_power(&mut self, request: PowerRequest) -> Result<(), Self::Error>;

    /// Feedback from the last exchange.
    fn feedback(&mut self) -> Result<JointFeedback, Self::Error>;
}

impl<T: DriveGroup + ?Sized> DriveGroup for &mut T {
    type Error = T::Error;
    fn command_velocity(&mut self, qd_rad_s: &[f64; NUM_JOINTS]) -> Result<(), Self::Error> {
        T::command_velocity(self, qd_rad_s)
    }
    fn request_power(&mut self, request: PowerRequest) -> Result<(), Self::Error> {
        T::request_power(self, request)
    }
    fn feedback(&mut self) -> Result<JointFeedback, Self::Error> {
        T::feedback(self)
    }
}

/// A force/torque reading, bias removed, in the sensor frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtReading {
    pub wrench: Wrench,
    /// Device status word; bit 31 = any error, bit 0 = saturated.
    pub status: u32,
    /// Increments with every new sample; unchanged means stale.
    pub sample_counter: u32,
    pub stamp_ns: u64,
}

/// A 6-axis force/torque sensor.
///
/// # Contract
/// - Readings come from the last exchange; nothing here blocks.
/// - `tare` records the current reading as the bias subtracted from later readings.
pub trait ForceTorqueSensor {
    type Error: Error;

    /// The last reading, bias removed.
    fn reading(&mut self) -> Result<FtReading, Self::Error>;

    /// Makes the current reading the zero.
    fn tare(&mut self) -> Result<(), Self::Error>;
}

impl<T: ForceTorqueSensor + ?Sized> ForceTorqueSensor for &mut T {
    type Error = T::Error;
    fn reading(&mut self) -> Result<FtReading, Self::Error> {
        T::reading(self)
    }
    fn tare(&mut self) -> Result<(), Self::Error> {
        T::tare(self)
    }
}

/// Metadata of a captured frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameMeta {
    pub width: u32,
    pub height: u32,
    pub seq: u64,
    /// Mid-exposure capture time, bus clock.
    pub stamp_ns: u64,
}

/// A camera. Never used inside the hard loop.
///
/// # Contract
/// - `try_frame` copies the newest frame not yet returned into `buf` (Mono8, tight rows) and
///   returns its metadata, or `None` when there is no new frame. It does not block.
pub trait Camera {
    type Error: Error;

    /// # Errors
    /// [`ErrorKind::InvalidInput`] when `buf` is smaller than a frame.
    fn try_frame(&mut self, buf: &mut [u8]) -> Result<Option<FrameMeta>, Self::Error>;
}

impl<T: Camera + ?Sized> Camera for &mut T {
    type Error = T::Error;
    fn try_frame(&mut self, buf: &mut [u8]) -> Result<Option<FrameMeta>, Self::Error> {
        T::try_frame(self, buf)
    }
}
