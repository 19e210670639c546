//! The controller's iceoryx2 endpoint: every port it owns, opened once at start-up.
//!
//! After [`ControllerIpc::open`] nothing here allocates: state and status are written straight
//! into loaned shared-memory samples, corrections are copied out of the newest sample (a
//! `PoseCorrection` is 152 bytes), and commands are answered in place.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use ipc_types::node::{self, OpenError, Svc};
use ipc_types::services::{CONTROLLER_COMMAND, CONTROLLER_STATUS, POSE_CORRECTION, ROBOT_STATE};
use ipc_types::{CommandReply, ControllerStatus, OperatorCommand, PoseCorrection, RobotState};

/// Name of the controller's iceoryx2 node.
pub const NODE_NAME: &str = "vservo-rt-controller";

/// A failure of a cyclic IPC operation. `Copy`, so it can be counted in the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IpcError {
    #[error("loaning a {0} sample failed")]
    Loan(&'static str),
    #[error("sending a {0} sample failed")]
    Send(&'static str),
    #[error("receiving from {0} failed")]
    Receive(&'static str),
}

/// Every port of the controller process.
#[derive(Debug)]
pub struct ControllerIpc {
    // Port factories outlive their ports; kept so the services stay open.
    _state_service: PortFactory<Svc, RobotState, ()>,
    _status_service: PortFactory<Svc, ControllerStatus, ()>,
    _correction_service: PortFactory<Svc, PoseCorrection, ()>,
    state: Publisher<Svc, RobotState, ()>,
    status: Publisher<Svc, ControllerStatus, ()>,
    corrections: Subscriber<Svc, PoseCorrection, ()>,
    commands: Server<Svc, OperatorCommand, (), CommandReply, ()>,
    node: Node<Svc>,
}

impl ControllerIpc {
    /// Opens every service of the controller in the process group `prefix` (`None`: iceoryx2's
    /// default) and creates its ports. Removes the resources of dead peers first.
    ///
    /// # Errors
    /// [`OpenError::SchemaMismatch`] when a peer of another schema version created a service;
    /// [`OpenError::Iceoryx`] for any other refusal.
    pub fn open(prefix: Option<&str>) -> Result<Self, OpenError> {
        let config = node::config(prefix)?;
        let node = node::create_node(NODE_NAME, &config)?;
        let state_service = node::open_pubsub::<RobotState>(&node, &ROBOT_STATE)?;
        let status_service = node::open_pubsub::<ControllerStatus>(&node, &CONTROLLER_STATUS)?;
        let correction_service = node::open_pubsub::<PoseCorrection>(&node, &POSE_CORRECTION)?;
        let command_service =
            node::open_reqres::<OperatorCommand, CommandReply>(&node, &CONTROLLER_COMMAND)?;
        let port_err = |service: &'static str| {
            move |e: &dyn core::fmt::Debug| OpenError::Iceoryx {
                service,
                step: "port creation",
                detail: format!("{e:?}"),
            }
        };
        let state = state_service
            .publisher_builder()
            .create()
            .map_err(|e| port_err(ROBOT_STATE.name)(&e))?;
        let status = status_service
            .publisher_builder()
            .create()
            .map_err(|e| port_err(CONTROLLER_STATUS.name)(&e))?;
        let corrections = correction_service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| port_err(POSE_CORRECTION.name)(&e))?;
        let commands = command_service
            .server_builder()
            .create()
            .map_err(|e| port_err(CONTROLLER_COMMAND.name)(&e))?;
        Ok(Self {
            _state_service: state_service,
            _status_service: status_service,
            _correction_service: correction_service,
            state,
            status,
            corrections,
            commands,
            node,
        })
    }

    /// The node, for start-up and shutdown housekeeping outside the loop.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// Publishes `state` by writing it into a loaned shared-memory sample.
    ///
    /// # Errors
    /// [`IpcError::Loan`] or [`IpcError::Send`].
    pub fn publish_state(&self, state: &RobotState) -> Result<(), IpcError> {
        let sample = self
            .state
            .loan_uninit()
            .map_err(|_| IpcError::Loan("RobotState"))?;
        sample
            .write_payload(*state)
            .send()
            .map(|_| ())
            .map_err(|_| IpcError::Send("RobotState"))
    }

    /// Publishes `status`.
    ///
    /// # Errors
    /// [`IpcError::Loan`] or [`IpcError::Send`].
    pub fn publish_status(&self, status: &ControllerStatus) -> Result<(), IpcError> {
        let sample = self
            .status
            .loan_uninit()
            .map_err(|_| IpcError::Loan("ControllerStatus"))?;
        sample
            .write_payload(*status)
            .send()
            .map(|_| ())
            .map_err(|_| IpcError::Send("ControllerStatus"))
    }

    /// Drains the correction subscriber and returns the newest correction, if any arrived.
    /// Never assumes one sample per event: everything pending is read, the last one wins.
    ///
    /// # Errors
    /// [`IpcError::Receive`].
    pub fn newest_correction(&self) -> Result<Option<PoseCorrection>, IpcError> {
        let mut newest = None;
        // Bounded: the subscriber buffer holds at most POSE_CORRECTION.subscriber_max_buffer_size
        // samples plus what publishers deliver while we drain.
        for _ in 0..8 {
            match self.corrections.receive() {
                Ok(Some(sample)) => newest = Some(*sample.payload()),
                Ok(None) => break,
                Err(_) => return Err(IpcError::Receive("PoseCorrection")),
            }
        }
        Ok(newest)
    }

    /// Answers every pending operator command with `handle`. Returns how many were handled.
    ///
    /// # Errors
    /// [`IpcError::Receive`] or [`IpcError::Send`].
    pub fn serve_commands(
        &self,
        mut handle: impl FnMut(&OperatorCommand) -> CommandReply,
    ) -> Result<usize, IpcError> {
        let mut handled = 0;
        for _ in 0..4 {
            match self.commands.receive() {
                Ok(Some(request)) => {
                    let reply = handle(request.payload());
                    request
                        .send_copy(reply)
                        .map_err(|_| IpcError::Send("CommandReply"))?;
                    handled += 1;
                }
                Ok(None) => break,
                Err(_) => return Err(IpcError::Receive("OperatorCommand")),
            }
        }
        Ok(handled)
    }
}
