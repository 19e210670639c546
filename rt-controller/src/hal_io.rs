//! [`CellIo`] over `hal`'s [`Cell`]: one bus exchange per cycle, feedback and F/T read
//! through the per-arm [`DriveGroup`] / [`ForceTorqueSensor`] views, commands and power
//! requests staged through the same views.

use hal::cell::Cell;
use hal::{CellBus, DriveGroup, ForceTorqueSensor, PowerRequest};
use ipc_types::NUM_ARMS;

use crate::controller::{ArmInputs, CycleOutputs};
use crate::runner::CellIo;

/// A `hal` cell as the loop's cell side.
#[derive(Debug)]
pub struct HalCell<B: CellBus> {
    pub cell: Cell<B>,
    /// Exchanges that failed.
    pub exchange_errors: u64,
    /// View calls that failed (non-finite command refused, no inputs yet).
    pub view_errors: u64,
}

impl<B: CellBus> HalCell<B> {
    pub fn new(bus: B) -> Self {
        Self {
            cell: Cell::new(bus),
            exchange_errors: 0,
            view_errors: 0,
        }
    }

    /// Subtracts these calibrated biases from the F/T readings from now on.
    pub fn set_ft_bias(&mut self, bias: &[ipc_types::Wrench; NUM_ARMS]) {
        for (mut v, b) in self.cell.arms().into_iter().zip(bias) {
            v.set_bias(*b);
        }
    }

    /// Records the current F/T readings of both arms as their zero (start-up, arms unloaded).
    ///
    /// # Errors
    /// The view's error when no exchange has brought inputs yet.
    pub fn tare_all(&mut self) -> Result<(), hal::cell::ViewError> {
        for mut v in self.cell.arms() {
            v.tare()?;
        }
        Ok(())
    }
}

impl<B: CellBus> CellIo for HalCell<B> {
    fn exchange(&mut self, now_ns: u64, arms: &mut [ArmInputs; NUM_ARMS]) -> bool {
        let ok = self.cell.exchange(now_ns).is_ok();
        if !ok {
            self.exchange_errors += 1;
        }
        let mut errors = 0;
        for (i, mut v) in self.cell.arms().into_iter().enumerate() {
            match v.feedback() {
                Ok(fb) => arms[i].joints = fb,
                Err(_) => errors += 1,
            }
            match v.reading() {
                Ok(ft) => arms[i].ft = ft,
                Err(_) => errors += 1,
            }
        }
        self.view_errors += errors;
        ok
    }

    fn write(&mut self, out: &CycleOutputs) {
        let mut errors = 0;
        for (i, mut v) in self.cell.arms().into_iter().enumerate() {
            if v.command_velocity(&out.qd_cmd[i]).is_err() {
                errors += 1;
                // Never leave a stale non-zero command staged.
                if v.command_velocity(&[0.0; ipc_types::NUM_JOINTS]).is_err() {
                    errors += 1;
                }
            }
            if let Some(p) = out.power[i] {
                if v.request_power(p).is_err() {
                    errors += 1;
                }
                if p != PowerRequest::Enable && v.command_velocity(&[0.0; 6]).is_err() {
                    errors += 1;
                }
            }
        }
        self.view_errors += errors;
    }
}
