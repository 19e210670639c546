//! The controller's iceoryx2 endpoint: every port it owns, opened once at start-up.
//!
//! After [`ControllerIpc::open`] nothing here allocates: state and status are written straight
//! into loaned shared-memory samples, corrections and IBVS features are copied out of the
//! newest sample (a `PoseCorrection` is 152 bytes, `ImageFeatures` 72), and commands are
//! answered in place.

use iceoryx2::prelude::Node;
use ipc_types::node::{
    self, CycleError, OpenError, PubSub, Publisher, ReqRes, Server, Subscriber, Svc,
};
use ipc_types::services::{
    CONTROLLER_COMMAND, CONTROLLER_STATUS, IMAGE_FEATURES, POSE_CORRECTION, ROBOT_STATE,
};
use ipc_types::{
    CommandReply, ControllerStatus, ImageFeatures, OperatorCommand, PoseCorrection, RobotState,
};

/// Name of the controller's iceoryx2 node.
pub const NODE_NAME: &str = "vservo-rt-controller";

/// The services the controller's ports belong to.
type Services = (
    PubSub<RobotState>,
    PubSub<ControllerStatus>,
    PubSub<PoseCorrection>,
    PubSub<ImageFeatures>,
    ReqRes<OperatorCommand, CommandReply>,
);

/// Every port of the controller process.
#[derive(Debug)]
pub struct ControllerIpc {
    state: Publisher<RobotState>,
    status: Publisher<ControllerStatus>,
    corrections: Subscriber<PoseCorrection>,
    features: Subscriber<ImageFeatures>,
    commands: Server<OperatorCommand, CommandReply>,
    // Services outlive their ports; kept so they stay open.
    _services: Services,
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
        let feature_service = node::open_pubsub::<ImageFeatures>(&node, &IMAGE_FEATURES)?;
        let command_service =
            node::open_reqres::<OperatorCommand, CommandReply>(&node, &CONTROLLER_COMMAND)?;
        let commands = command_service
            .server_builder()
            .create()
            .map_err(|e| node::port_error(CONTROLLER_COMMAND.name, &e))?;
        Ok(Self {
            state: node::publisher(&state_service, &ROBOT_STATE)?,
            status: node::publisher(&status_service, &CONTROLLER_STATUS)?,
            corrections: node::subscriber(&correction_service, &POSE_CORRECTION, 1)?,
            features: node::subscriber(&feature_service, &IMAGE_FEATURES, 1)?,
            commands,
            _services: (
                state_service,
                status_service,
                correction_service,
                feature_service,
                command_service,
            ),
            node,
        })
    }

    /// The node, for housekeeping outside the loop.
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// Publishes the cycle's state.
    ///
    /// # Errors
    /// [`CycleError::Loan`] or [`CycleError::Send`].
    pub fn publish_state(&self, state: &RobotState) -> Result<(), CycleError> {
        node::publish(&self.state, state)
    }

    /// Publishes `status`.
    ///
    /// # Errors
    /// [`CycleError::Loan`] or [`CycleError::Send`].
    pub fn publish_status(&self, status: &ControllerStatus) -> Result<(), CycleError> {
        node::publish(&self.status, status)
    }

    /// The newest correction received since the last call, if any.
    ///
    /// # Errors
    /// [`CycleError::Receive`].
    pub fn newest_correction(&self) -> Result<Option<PoseCorrection>, CycleError> {
        node::newest(&self.corrections, 8)
    }

    /// The newest IBVS features received since the last call, if any.
    ///
    /// # Errors
    /// [`CycleError::Receive`].
    pub fn newest_features(&self) -> Result<Option<ImageFeatures>, CycleError> {
        node::newest(&self.features, 8)
    }

    /// Answers every pending operator command (at most 4 per call) with `handle`.
    ///
    /// # Errors
    /// [`CycleError::Receive`] or [`CycleError::Send`].
    pub fn serve_commands(
        &self,
        handle: impl FnMut(&OperatorCommand) -> CommandReply,
    ) -> Result<usize, CycleError> {
        node::serve(&self.commands, 4, handle)
    }
}
