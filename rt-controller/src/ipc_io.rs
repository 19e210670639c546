//! [`MessageIo`] over the controller's iceoryx2 endpoint ([`ControllerIpc`]): the newest
//! correction in, operator commands answered in place by the controller, state every cycle
//! and status when due out. Loans and copies of fixed-size samples only: no allocation.

use ipc_types::ControllerStatus;

use crate::controller::{Controller, CycleInputs, CycleOutputs, FeatureObservation};
use crate::ipc::ControllerIpc;
use crate::runner::MessageIo;

/// The iceoryx2 endpoint as the loop's message side.
#[derive(Debug)]
pub struct IpcMessages {
    pub ipc: ControllerIpc,
    /// Receive, send or loan failures (each cycle goes on without the message).
    pub errors: u64,
}

impl IpcMessages {
    pub fn new(ipc: ControllerIpc) -> Self {
        Self { ipc, errors: 0 }
    }
}

impl MessageIo for IpcMessages {
    fn receive(&mut self, inputs: &mut CycleInputs, controller: &mut Controller) {
        match self.ipc.newest_correction() {
            Ok(c) => inputs.correction = c,
            Err(_) => self.errors += 1,
        }
        match self.ipc.newest_features() {
            Ok(f) => inputs.features = f.as_ref().and_then(FeatureObservation::from_message),
            Err(_) => self.errors += 1,
        }
        if self
            .ipc
            .serve_commands(|cmd| controller.handle_command(cmd))
            .is_err()
        {
            self.errors += 1;
        }
    }

    fn publish(&mut self, out: &CycleOutputs, status: Option<&ControllerStatus>) {
        if self.ipc.publish_state(&out.state).is_err() {
            self.errors += 1;
        }
        if let Some(s) = status
            && self.ipc.publish_status(s).is_err()
        {
            self.errors += 1;
        }
    }
}
