//! The perception process's iceoryx2 endpoint: every port it owns, opened once at start-up.

use iceoryx2::prelude::Node;
use ipc_types::node::{
    self, CycleError, FrameService, OpenError, PubSub, Publisher, ReqRes, Server, Subscriber, Svc,
};
use ipc_types::services::{
    CAMERA_FRAME, IMAGE_FEATURES, PERCEPTION_COMMAND, POSE_CORRECTION, ROBOT_STATE,
    ROBOT_STATE_MAX_BUFFER,
};
use ipc_types::{
    CommandReply, FrameHeader, ImageFeatures, OperatorCommand, PoseCorrection, RobotState,
};

/// Name of the perception process's iceoryx2 node.
pub const NODE_NAME: &str = "vservo-perception";

/// The services perception's ports belong to, kept open as long as the ports.
type Services = (
    FrameService,
    PubSub<RobotState>,
    PubSub<PoseCorrection>,
    PubSub<ImageFeatures>,
    ReqRes<OperatorCommand, CommandReply>,
);

/// Every port of the perception process.
#[derive(Debug)]
pub struct PerceptionIpc {
    frames: iceoryx2::port::subscriber::Subscriber<Svc, [u8], FrameHeader>,
    states: Subscriber<RobotState>,
    corrections: Publisher<PoseCorrection>,
    features: Publisher<ImageFeatures>,
    commands: Server<OperatorCommand, CommandReply>,
    _services: Services,
    _node: Node<Svc>,
}

impl PerceptionIpc {
    /// Opens every service of perception in the process group `prefix` and creates its ports.
    ///
    /// # Errors
    /// [`OpenError::SchemaMismatch`] when a peer of another schema version created a service;
    /// [`OpenError::Iceoryx`] for any other refusal.
    pub fn open(prefix: Option<&str>) -> Result<Self, OpenError> {
        let config = node::config(prefix)?;
        let node = node::create_node(NODE_NAME, &config)?;
        let frame_service = node::open_frames(&node, &CAMERA_FRAME)?;
        let state_service = node::open_pubsub::<RobotState>(&node, &ROBOT_STATE)?;
        let correction_service = node::open_pubsub::<PoseCorrection>(&node, &POSE_CORRECTION)?;
        let feature_service = node::open_pubsub::<ImageFeatures>(&node, &IMAGE_FEATURES)?;
        let command_service =
            node::open_reqres::<OperatorCommand, CommandReply>(&node, &PERCEPTION_COMMAND)?;
        let frames = frame_service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| node::port_error(CAMERA_FRAME.name, &e))?;
        let commands = command_service
            .server_builder()
            .create()
            .map_err(|e| node::port_error(PERCEPTION_COMMAND.name, &e))?;
        Ok(Self {
            frames,
            // A deep buffer: every state since the last poll goes into the pose history.
            states: node::subscriber(&state_service, &ROBOT_STATE, ROBOT_STATE_MAX_BUFFER)?,
            corrections: node::publisher(&correction_service, &POSE_CORRECTION)?,
            features: node::publisher(&feature_service, &IMAGE_FEATURES)?,
            commands,
            _services: (
                frame_service,
                state_service,
                correction_service,
                feature_service,
                command_service,
            ),
            _node: node,
        })
    }

    /// Hands every pending robot state, oldest first, to `sink`; returns how many.
    ///
    /// # Errors
    /// [`CycleError::Receive`].
    pub fn drain_states(&self, mut sink: impl FnMut(&RobotState)) -> Result<usize, CycleError> {
        let mut n = 0;
        for _ in 0..2 * ROBOT_STATE_MAX_BUFFER {
            match self.states.receive() {
                Ok(Some(sample)) => {
                    sink(sample.payload());
                    n += 1;
                }
                Ok(None) => break,
                Err(_) => return Err(CycleError::Receive("RobotState")),
            }
        }
        Ok(n)
    }

    /// The newest pending camera frame, still in shared memory (`None` when none is pending).
    /// The subscriber's buffer holds one sample, so it is the newest the camera published.
    /// The caller may keep it (the frame it processed last) while it asks for the next: the
    /// service lets a subscriber borrow two samples at once
    /// (`CAMERA_FRAME.subscriber_max_borrowed_samples`), and a kept sample is released when
    /// it is dropped.
    ///
    /// # Errors
    /// [`CycleError::Receive`].
    pub fn newest_frame(&self) -> Result<Option<SharedFrame>, CycleError> {
        match self.frames.receive() {
            Ok(sample) => Ok(sample.map(SharedFrame)),
            Err(_) => Err(CycleError::Receive("camera frame")),
        }
    }

    /// Publishes a correction.
    ///
    /// # Errors
    /// [`CycleError::Loan`] or [`CycleError::Send`].
    pub fn publish_correction(&self, correction: &PoseCorrection) -> Result<(), CycleError> {
        node::publish(&self.corrections, correction)
    }

    /// Publishes the IBVS features of a frame.
    ///
    /// # Errors
    /// [`CycleError::Loan`] or [`CycleError::Send`].
    pub fn publish_features(&self, features: &ImageFeatures) -> Result<(), CycleError> {
        node::publish(&self.features, features)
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

/// A camera frame in the camera's shared memory, read in place; released when dropped.
#[derive(Debug)]
pub struct SharedFrame(iceoryx2::sample::Sample<Svc, [u8], FrameHeader>);

impl SharedFrame {
    /// Its header.
    pub fn header(&self) -> &FrameHeader {
        self.0.user_header()
    }

    /// Its pixels.
    pub fn pixels(&self) -> &[u8] {
        self.0.payload()
    }
}
