//! The controller's side of the cell: the process image, one bus exchange per cycle, and the
//! per-arm device views the control logic consumes.
//!
//! [`Cell`] owns a [`CellBus`] backend and the process image ([`BusOutputs`], [`BusInputs`]).
//! Each control cycle the controller
//! 1. reads feedback and F/T through the views of the last exchange ([`Cell::arm`]),
//! 2. stages velocity commands and power requests through the same views,
//! 3. calls [`Cell::exchange`] once: the CiA 402 master of every joint turns the staged power
//!    request and that joint's last statusword into the next controlword, the outputs are
//!    written and the new inputs read.
//!
//! Nothing here allocates after [`Cell::new`], locks, blocks (beyond what the bus backend's
//! own contract allows) or panics.
//!
//! # Example
//! ```
//! use hal::cell::{ArmId, Cell};
//! use hal::cia402::Device;
//! use hal::{CellBus, DriveGroup, ErrorKind, PowerRequest};
//! use ipc_types::DriveState;
//! use ipc_types::bus::{BusInputs, BusOutputs};
//!
//! /// A bus whose drives run the CiA 402 device side and nothing else.
//! struct Drives([[Device; 6]; 2]);
//! impl CellBus for Drives {
//!     type Error = ErrorKind;
//!     fn exchange(&mut self, o: &BusOutputs, i: &mut BusInputs) -> Result<(), ErrorKind> {
//!         for (a, arm) in self.0.iter_mut().enumerate() {
//!             for (j, d) in arm.iter_mut().enumerate() {
//!                 d.boot();
//!                 d.apply(o.drives[a][j].controlword);
//!                 i.drives[a][j].statusword = d.statusword();
//!             }
//!         }
//!         i.applied_seq = o.seq;
//!         Ok(())
//!     }
//! }
//!
//! let mut cell = Cell::new(Drives([[Device::new(); 6]; 2]));
//! cell.arm(ArmId::A).request_power(PowerRequest::Enable)?;
//! for t_ns in 0..5 {
//!     cell.exchange(t_ns)?;
//!     let fb = cell.arm(ArmId::A).feedback()?;
//!     cell.arm(ArmId::A).command_velocity(&[0.0; 6])?;
//!     let _ = fb.q_rad;
//! }
//! assert_eq!(cell.arm(ArmId::A).group_state(), DriveState::Enabled);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use crate::cia402::{self, Master};
use crate::{
    CellBus, DriveGroup, Error, ErrorKind, ForceTorqueSensor, FtReading, JointFeedback,
    PowerRequest,
};
use ipc_types::bus::{BusInputs, BusOutputs, DriveOutput, MODE_CSV};
use ipc_types::{DriveState, MAX_ARMS, NUM_JOINTS, SCHEMA_VERSION, Wrench};

/// One of the two arms of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmId {
    A = 0,
    B = 1,
}

impl ArmId {
    /// Both arms, in index order.
    pub const ALL: [ArmId; MAX_ARMS] = [ArmId::A, ArmId::B];

    /// Index into per-arm arrays of the process image.
    pub const fn index(self) -> usize {
        self as usize
    }
}

/// Error of [`Cell::exchange`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CellError<E: core::fmt::Debug> {
    /// The bus backend failed; the inputs of the previous exchange are kept.
    #[error("bus exchange failed: {0:?}")]
    Bus(E),
    /// The peer answered with another message schema; the inputs are discarded. Rebuild
    /// the peer (world process, backend) from the same `ipc-types` version.
    #[error("peer schema version {received}, this build has {expected}")]
    Schema { expected: u32, received: u32 },
    /// The peer has another number of arms than the controller drives; the inputs are
    /// discarded. Configure both for the same cell (`sim-world --arms`, the line's layout).
    #[error("the cell reports {received} arms, the controller drives {expected}")]
    ArmCount { expected: u8, received: u8 },
}

impl<E: Error> Error for CellError<E> {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Bus(e) => e.kind(),
            Self::Schema { .. } | Self::ArmCount { .. } => ErrorKind::Protocol,
        }
    }
}

/// Error of the per-arm views.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ViewError {
    /// A velocity command was not finite; nothing was staged.
    #[error("velocity command of joint {joint} is not finite")]
    NonFinite { joint: u8 },
    /// No exchange has brought inputs yet: call [`Cell::exchange`] first.
    #[error("no inputs yet: no bus exchange has succeeded")]
    NoInputs,
}

impl Error for ViewError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::NonFinite { .. } => ErrorKind::InvalidInput,
            Self::NoInputs => ErrorKind::Timeout,
        }
    }
}

/// What the controller has staged for one arm.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ArmSlot {
    request: PowerRequest,
    qd_cmd_rad_s: [f64; NUM_JOINTS],
    masters: [Master; NUM_JOINTS],
    bias: Wrench,
}

impl ArmSlot {
    const fn new() -> Self {
        Self {
            request: PowerRequest::Disable,
            qd_cmd_rad_s: [0.0; NUM_JOINTS],
            masters: [Master::new(); NUM_JOINTS],
            bias: Wrench {
                force_n: [0.0; 3],
                torque_nm: [0.0; 3],
            },
        }
    }
}

/// The controller's side of the cell over a bus backend `B`. See the module docs.
#[derive(Debug)]
pub struct Cell<B: CellBus> {
    bus: B,
    outputs: BusOutputs,
    inputs: BusInputs,
    arms: [ArmSlot; MAX_ARMS],
    arm_count: usize,
    seq: u64,
    have_inputs: bool,
}

impl<B: CellBus> Cell<B> {
    /// A cell of [`MAX_ARMS`] arms over `bus` with every arm requested disabled and zero bias.
    pub fn new(bus: B) -> Self {
        Self::with_arms(bus, MAX_ARMS)
    }

    /// A cell of `arms` arms (clamped to 1..=[`MAX_ARMS`]) over `bus`: the outputs carry that
    /// count and only those arms' drives are commanded; inputs that report another count are
    /// refused ([`CellError::ArmCount`]).
    pub fn with_arms(bus: B, arms: usize) -> Self {
        let arm_count = arms.clamp(1, MAX_ARMS);
        let mut outputs = BusOutputs::new(0, 0);
        outputs.arm_count = arm_count as u8;
        let mut inputs = BusInputs::new(0, 0);
        inputs.arm_count = arm_count as u8;
        Self {
            bus,
            outputs,
            inputs,
            arms: [ArmSlot::new(); MAX_ARMS],
            arm_count,
            seq: 0,
            have_inputs: false,
        }
    }

    /// The arms of this cell.
    pub fn arm_count(&self) -> usize {
        self.arm_count
    }

    /// Runs the CiA 402 masters, writes the outputs stamped `stamp_ns` (controller clock)
    /// and reads the new inputs: the one bus call of a control cycle.
    ///
    /// # Errors
    /// [`CellError::Bus`] when the backend fails (the previous inputs stay current, so the
    /// views go on reporting them with their old stamp); [`CellError::Schema`] when the
    /// peer's inputs carry another schema version; [`CellError::ArmCount`] when they report
    /// another number of arms.
    pub fn exchange(&mut self, stamp_ns: u64) -> Result<(), CellError<B::Error>> {
        self.seq = self.seq.wrapping_add(1);
        self.outputs.seq = self.seq;
        self.outputs.stamp_ns = stamp_ns;
        for (a, slot) in self.arms.iter_mut().enumerate().take(self.arm_count) {
            let enable = slot.request == PowerRequest::Enable;
            for j in 0..NUM_JOINTS {
                let statusword = self.inputs.drives[a][j].statusword;
                let controlword = slot.masters[j].next_controlword(slot.request, statusword);
                self.outputs.drives[a][j] = DriveOutput {
                    controlword,
                    mode_of_operation: MODE_CSV,
                    _reserved: [0; 5],
                    // Zero unless enabling: a drive that reaches Operation enabled must never
                    // pick up a velocity staged before a disable or a fault.
                    target_velocity_rad_s: if enable { slot.qd_cmd_rad_s[j] } else { 0.0 },
                };
            }
        }
        let mut fresh = self.inputs;
        self.bus
            .exchange(&self.outputs, &mut fresh)
            .map_err(CellError::Bus)?;
        if fresh.schema_version != SCHEMA_VERSION {
            return Err(CellError::Schema {
                expected: SCHEMA_VERSION,
                received: fresh.schema_version,
            });
        }
        if usize::from(fresh.arm_count) != self.arm_count {
            return Err(CellError::ArmCount {
                expected: self.arm_count as u8,
                received: fresh.arm_count,
            });
        }
        self.inputs = fresh;
        self.have_inputs = true;
        Ok(())
    }

    /// The view of one arm: its drives ([`DriveGroup`]) and its F/T sensor
    /// ([`ForceTorqueSensor`]).
    pub fn arm(&mut self, arm: ArmId) -> ArmView<'_> {
        ArmView {
            slot: &mut self.arms[arm.index()],
            inputs: &self.inputs,
            arm: arm.index(),
            have_inputs: self.have_inputs,
        }
    }

    /// Views of every slot at once, A then B (the slots beyond [`Cell::arm_count`] report
    /// zeros and their commands go nowhere).
    pub fn arms(&mut self) -> [ArmView<'_>; MAX_ARMS] {
        let (inputs, have_inputs) = (&self.inputs, self.have_inputs);
        let mut arm = 0;
        self.arms.each_mut().map(|slot| {
            arm += 1;
            ArmView {
                slot,
                inputs,
                arm: arm - 1,
                have_inputs,
            }
        })
    }

    /// The inputs of the last successful exchange.
    pub fn inputs(&self) -> &BusInputs {
        &self.inputs
    }

    /// The outputs written by the last exchange.
    pub fn outputs(&self) -> &BusOutputs {
        &self.outputs
    }

    /// True once an exchange has succeeded.
    pub fn has_inputs(&self) -> bool {
        self.have_inputs
    }

    /// The bus backend.
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus backend, mutably (for the simulator's ground truth in tests).
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// Gives the backend back.
    pub fn into_bus(self) -> B {
        self.bus
    }
}

/// One arm of a [`Cell`]: implements [`DriveGroup`] and [`ForceTorqueSensor`].
#[derive(Debug)]
pub struct ArmView<'a> {
    slot: &'a mut ArmSlot,
    inputs: &'a BusInputs,
    arm: usize,
    have_inputs: bool,
}

impl ArmView<'_> {
    /// The power request staged for this arm.
    pub fn power_request(&self) -> PowerRequest {
        self.slot.request
    }

    /// The bias [`ForceTorqueSensor::tare`] recorded (raw sensor frame).
    pub fn bias(&self) -> Wrench {
        self.slot.bias
    }

    /// Sets the bias subtracted from every reading to a calibrated one (the sensor's unloaded
    /// reading, raw sensor frame), for cells where the tool is loaded from the start.
    pub fn set_bias(&mut self, bias: Wrench) {
        self.slot.bias = bias;
    }

    /// Combined power state of the arm's drives: `Fault` if any joint faults, `Enabled` only if
    /// every joint is enabled, `QuickStop` if any joint is quick-stopping, else `Disabled`.
    pub fn group_state(&self) -> DriveState {
        let mut all_enabled = true;
        let mut any_quick_stop = false;
        for d in &self.inputs.drives[self.arm] {
            match cia402::decode(d.statusword) {
                DriveState::Fault => return DriveState::Fault,
                DriveState::Enabled => {}
                DriveState::QuickStop => {
                    any_quick_stop = true;
                    all_enabled = false;
                }
                DriveState::Disabled => all_enabled = false,
            }
        }
        if all_enabled {
            DriveState::Enabled
        } else if any_quick_stop {
            DriveState::QuickStop
        } else {
            DriveState::Disabled
        }
    }

    /// Error codes (0x603F) of the arm's joints from the last exchange.
    pub fn error_codes(&self) -> [u16; NUM_JOINTS] {
        core::array::from_fn(|j| self.inputs.drives[self.arm][j].error_code)
    }
}

impl DriveGroup for ArmView<'_> {
    type Error = ViewError;

    fn command_velocity(&mut self, qd_rad_s: &[f64; NUM_JOINTS]) -> Result<(), ViewError> {
        if let Some(joint) = qd_rad_s.iter().position(|v| !v.is_finite()) {
            return Err(ViewError::NonFinite { joint: joint as u8 });
        }
        self.slot.qd_cmd_rad_s = *qd_rad_s;
        Ok(())
    }

    fn request_power(&mut self, request: PowerRequest) -> Result<(), ViewError> {
        if request != PowerRequest::Enable {
            self.slot.qd_cmd_rad_s = [0.0; NUM_JOINTS];
        }
        self.slot.request = request;
        Ok(())
    }

    fn feedback(&mut self) -> Result<JointFeedback, ViewError> {
        if !self.have_inputs {
            return Err(ViewError::NoInputs);
        }
        let drives = &self.inputs.drives[self.arm];
        Ok(JointFeedback {
            q_rad: core::array::from_fn(|j| drives[j].position_rad),
            qd_rad_s: core::array::from_fn(|j| drives[j].velocity_rad_s),
            state: self.group_state(),
            stamp_ns: self.inputs.stamp_ns,
        })
    }
}

impl ForceTorqueSensor for ArmView<'_> {
    type Error = ViewError;

    fn reading(&mut self) -> Result<FtReading, ViewError> {
        if !self.have_inputs {
            return Err(ViewError::NoInputs);
        }
        let ft = &self.inputs.ft[self.arm];
        let raw = ft.wrench.to_array();
        let bias = self.slot.bias.to_array();
        let wrench = Wrench::from_array(core::array::from_fn(|k| raw[k] - bias[k]));
        Ok(FtReading {
            wrench,
            status: ft.status,
            sample_counter: ft.sample_counter,
            stamp_ns: self.inputs.stamp_ns,
        })
    }

    fn tare(&mut self) -> Result<(), ViewError> {
        if !self.have_inputs {
            return Err(ViewError::NoInputs);
        }
        self.slot.bias = self.inputs.ft[self.arm].wrench;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::Device;

    /// A minimal in-memory cell: CiA 402 devices that integrate the target velocity exactly,
    /// and a constant F/T reading. Enough to test the views without the simulator.
    #[derive(Debug)]
    struct EchoBus {
        devices: [[Device; NUM_JOINTS]; MAX_ARMS],
        q: [[f64; NUM_JOINTS]; MAX_ARMS],
        t_ns: u64,
        fail_next: bool,
        wrong_schema: bool,
    }

    impl EchoBus {
        fn new() -> Self {
            let mut d = Device::new();
            d.boot();
            Self {
                devices: [[d; NUM_JOINTS]; MAX_ARMS],
                q: [[0.0; NUM_JOINTS]; MAX_ARMS],
                t_ns: 0,
                fail_next: false,
                wrong_schema: false,
            }
        }
    }

    impl CellBus for EchoBus {
        type Error = ErrorKind;
        fn exchange(&mut self, o: &BusOutputs, i: &mut BusInputs) -> Result<(), ErrorKind> {
            if self.fail_next {
                self.fail_next = false;
                return Err(ErrorKind::Timeout);
            }
            self.t_ns += 1_000_000;
            for a in 0..MAX_ARMS {
                for j in 0..NUM_JOINTS {
                    let dev = &mut self.devices[a][j];
                    dev.apply(o.drives[a][j].controlword);
                    let v = if dev.state() == cia402::State::OperationEnabled {
                        o.drives[a][j].target_velocity_rad_s
                    } else {
                        0.0
                    };
                    self.q[a][j] += v * 1e-3;
                    i.drives[a][j].statusword = dev.statusword();
                    i.drives[a][j].position_rad = self.q[a][j];
                    i.drives[a][j].velocity_rad_s = v;
                }
                i.ft[a].wrench = Wrench::from_array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]);
                i.ft[a].sample_counter = i.ft[a].sample_counter.wrapping_add(1);
            }
            i.applied_seq = o.seq;
            i.stamp_ns = self.t_ns;
            if self.wrong_schema {
                i.schema_version = SCHEMA_VERSION + 1;
            }
            Ok(())
        }
    }

    #[test]
    fn views_need_an_exchange_first() {
        let mut cell = Cell::new(EchoBus::new());
        assert_eq!(cell.arm(ArmId::A).feedback(), Err(ViewError::NoInputs));
        assert_eq!(cell.arm(ArmId::B).reading(), Err(ViewError::NoInputs));
        assert_eq!(cell.arm(ArmId::B).tare(), Err(ViewError::NoInputs));
        cell.exchange(0).expect("exchange");
        assert!(cell.arm(ArmId::A).feedback().is_ok());
    }

    #[test]
    fn a_one_arm_cell_refuses_a_peer_of_two_and_commands_only_its_arm() {
        let mut cell = Cell::with_arms(EchoBus::new(), 1);
        assert_eq!(cell.outputs().arm_count, 1);
        // The echo bus leaves the count its inputs had: here a two-arm peer's.
        let mut wrong = Cell::with_arms(EchoBus::new(), 1);
        wrong.inputs.arm_count = 2;
        assert_eq!(
            wrong.exchange(0),
            Err(CellError::ArmCount {
                expected: 1,
                received: 2
            })
        );
        assert!(!wrong.has_inputs());
        cell.exchange(0).expect("a one-arm peer");
        for mut v in cell.arms() {
            v.request_power(PowerRequest::Enable).expect("request");
        }
        for _ in 0..4 {
            cell.exchange(0).expect("exchange");
        }
        assert_eq!(cell.arm(ArmId::A).group_state(), DriveState::Enabled);
        // Arm B's slot is never commanded: controlword 0, its drives stay disabled.
        assert!(cell.outputs().drives[1].iter().all(|d| d.controlword == 0));
        assert_eq!(cell.arm(ArmId::B).group_state(), DriveState::Disabled);
    }

    #[test]
    fn enable_takes_three_cycles_then_velocity_moves() {
        let mut cell = Cell::new(EchoBus::new());
        cell.exchange(0).expect("exchange");
        cell.arm(ArmId::A)
            .request_power(PowerRequest::Enable)
            .expect("request");
        cell.arm(ArmId::A)
            .command_velocity(&[0.1; 6])
            .expect("command");
        let mut states = [DriveState::Disabled; 4];
        for s in states.iter_mut() {
            cell.exchange(0).expect("exchange");
            *s = cell.arm(ArmId::A).feedback().expect("fb").state;
        }
        assert_eq!(
            states,
            [
                DriveState::Disabled,
                DriveState::Disabled,
                DriveState::Enabled,
                DriveState::Enabled
            ]
        );
        let fb = cell.arm(ArmId::A).feedback().expect("fb");
        assert!(fb.q_rad.iter().all(|&q| q > 0.0));
        // Arm B was never enabled and never moved.
        let fb_b = cell.arm(ArmId::B).feedback().expect("fb");
        assert_eq!(fb_b.state, DriveState::Disabled);
        assert!(fb_b.q_rad.iter().all(|&q| q == 0.0));
        assert_eq!(cell.inputs().applied_seq, cell.outputs().seq);
    }

    #[test]
    fn non_finite_command_is_rejected_and_not_staged() {
        let mut cell = Cell::new(EchoBus::new());
        let mut arm = cell.arm(ArmId::B);
        arm.command_velocity(&[0.2; 6]).expect("command");
        let mut bad = [0.0; 6];
        bad[3] = f64::NAN;
        assert_eq!(
            arm.command_velocity(&bad),
            Err(ViewError::NonFinite { joint: 3 })
        );
        assert_eq!(arm.slot.qd_cmd_rad_s, [0.2; 6]);
        assert_eq!(
            ViewError::NonFinite { joint: 3 }.kind(),
            ErrorKind::InvalidInput
        );
    }

    #[test]
    fn disable_zeroes_staged_velocity() {
        let mut cell = Cell::new(EchoBus::new());
        let mut arm = cell.arm(ArmId::A);
        arm.request_power(PowerRequest::Enable).expect("request");
        arm.command_velocity(&[0.3; 6]).expect("command");
        arm.request_power(PowerRequest::Disable).expect("request");
        cell.exchange(0).expect("exchange");
        assert!(
            cell.outputs().drives[0]
                .iter()
                .all(|d| d.target_velocity_rad_s == 0.0 && d.controlword == 0)
        );
    }

    #[test]
    fn tare_subtracts_bias() {
        let mut cell = Cell::new(EchoBus::new());
        cell.exchange(0).expect("exchange");
        let r = cell.arm(ArmId::A).reading().expect("reading");
        assert_eq!(r.wrench.force_n, [1.0, 2.0, 3.0]);
        cell.arm(ArmId::A).tare().expect("tare");
        cell.exchange(0).expect("exchange");
        let r = cell.arm(ArmId::A).reading().expect("reading");
        assert_eq!(r.wrench.to_array(), [0.0; 6]);
        assert_eq!(r.sample_counter, 2);
        // B keeps its own (zero) bias.
        let rb = cell.arm(ArmId::B).reading().expect("reading");
        assert_eq!(rb.wrench.force_n, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn bus_failure_keeps_previous_inputs() {
        let mut cell = Cell::new(EchoBus::new());
        cell.exchange(0).expect("exchange");
        let stamp = cell.inputs().stamp_ns;
        cell.bus_mut().fail_next = true;
        let err = cell.exchange(0).expect_err("must fail");
        assert_eq!(err.kind(), ErrorKind::Timeout);
        assert_eq!(cell.inputs().stamp_ns, stamp);
        cell.bus_mut().wrong_schema = true;
        let err = cell.exchange(0).expect_err("must fail");
        assert_eq!(err.kind(), ErrorKind::Protocol);
        assert_eq!(cell.inputs().stamp_ns, stamp);
    }

    #[test]
    fn echo_bus_passes_conformance() {
        for arm in ArmId::ALL {
            let mut cell = Cell::new(EchoBus::new());
            crate::conformance::drive_group(&mut cell, arm).expect("drive group");
            let mut cell = Cell::new(EchoBus::new());
            crate::conformance::force_torque(&mut cell, arm, 1e-9).expect("force torque");
        }
    }

    #[test]
    fn both_views_at_once() {
        let mut cell = Cell::new(EchoBus::new());
        cell.exchange(0).expect("exchange");
        let [mut a, mut b] = cell.arms();
        a.request_power(PowerRequest::Enable).expect("request");
        b.request_power(PowerRequest::QuickStop).expect("request");
        assert_eq!(a.power_request(), PowerRequest::Enable);
        assert_eq!(b.power_request(), PowerRequest::QuickStop);
    }
}
