//! [`CellIo`] over `hal`'s [`Cell`]: one bus exchange per cycle, feedback and F/T read
//! through the per-arm [`DriveGroup`] / [`ForceTorqueSensor`] views, commands and power
//! requests staged through the same views.

use hal::cell::{Cell, CellError};
use hal::{CellBus, DriveGroup, ForceTorqueSensor, PowerRequest};
use ipc_types::MAX_ARMS;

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
    /// The error that began the latest run of failed exchanges (the cause of a HAL fault),
    /// kept as the value itself: the loop neither formats nor allocates for it.
    pub streak_error: Option<CellError<B::Error>>,
    /// The last exchange failed.
    failing: bool,
}

impl<B: CellBus> HalCell<B> {
    /// A cell of [`MAX_ARMS`] arms over `bus`.
    pub fn new(bus: B) -> Self {
        Self::with_arms(bus, MAX_ARMS)
    }

    /// A cell of `arms` arms over `bus` (`hal::cell::Cell::with_arms`: a peer reporting
    /// another count is refused).
    pub fn with_arms(bus: B, arms: usize) -> Self {
        Self {
            cell: Cell::with_arms(bus, arms),
            exchange_errors: 0,
            view_errors: 0,
            streak_error: None,
            failing: false,
        }
    }

    /// Subtracts these calibrated biases from the F/T readings from now on.
    pub fn set_ft_bias(&mut self, bias: &[ipc_types::Wrench; MAX_ARMS]) {
        for (mut v, b) in self.cell.arms().into_iter().zip(bias) {
            v.set_bias(*b);
        }
    }

    /// Records the current F/T readings of every arm as their zero (start-up, arms unloaded).
    ///
    /// # Errors
    /// The view's error when no exchange has brought inputs yet.
    pub fn tare_all(&mut self) -> Result<(), hal::cell::ViewError> {
        let n = self.cell.arm_count();
        for mut v in self.cell.arms().into_iter().take(n) {
            v.tare()?;
        }
        Ok(())
    }
}

impl<B: CellBus> CellIo for HalCell<B> {
    fn exchange(&mut self, now_ns: u64, arms: &mut [ArmInputs; MAX_ARMS]) -> bool {
        let result = self.cell.exchange(now_ns);
        let ok = result.is_ok();
        if let Err(e) = result {
            self.exchange_errors += 1;
            if !self.failing {
                self.streak_error = Some(e);
            }
        }
        self.failing = !ok;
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

#[cfg(test)]
mod tests {
    use super::*;
    use hal::{CellBus, ErrorKind};
    use ipc_types::SCHEMA_VERSION;
    use ipc_types::bus::{BusInputs, BusOutputs};

    /// Answers each exchange with the next scripted result.
    struct Scripted(std::vec::IntoIter<Result<(), ErrorKind>>);

    impl CellBus for Scripted {
        type Error = ErrorKind;
        fn exchange(&mut self, _: &BusOutputs, i: &mut BusInputs) -> Result<(), ErrorKind> {
            i.schema_version = SCHEMA_VERSION;
            self.0.next().unwrap_or(Ok(()))
        }
    }

    #[test]
    fn the_error_that_began_the_latest_failing_run_is_kept() {
        use ErrorKind::{Disconnected, Timeout};
        let script = vec![
            Ok(()),
            Err(Timeout),
            Err(Disconnected),
            Ok(()),
            Err(Disconnected),
            Err(Timeout),
        ];
        let mut cell = HalCell::new(Scripted(script.into_iter()));
        let mut arms = [ArmInputs::default(); MAX_ARMS];
        let oks: Vec<bool> = (0..6).map(|t| cell.exchange(t, &mut arms)).collect();
        assert_eq!(oks, [true, false, false, true, false, false]);
        assert_eq!(cell.exchange_errors, 4);
        // The second run began with Disconnected, whatever followed it.
        let text = cell.streak_error.map(|e| format!("{e:?}"));
        assert_eq!(text.as_deref(), Some("Bus(Disconnected)"));
    }
}
