//! Service names and quality of service, in the one place every process reads them from.
//!
//! Latest-value streams (state, corrections, frames, status) use a subscriber buffer of 1,
//! history 1 and safe overflow: a slow reader sees the newest sample and never blocks a writer.

/// Attribute key under which every service records the [`crate::SCHEMA_VERSION`] of its creator.
pub const SCHEMA_ATTRIBUTE: &str = "vservo.schema_version";

/// Static description of one publish-subscribe service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PubSubSpec {
    /// Service name, under the process group's iceoryx2 prefix.
    pub name: &'static str,
    /// Samples a subscriber holds before the oldest is overwritten.
    pub subscriber_max_buffer_size: usize,
    /// Samples a late subscriber receives on connect.
    pub history_size: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
    /// Samples a subscriber may borrow at once.
    pub subscriber_max_borrowed_samples: usize,
}

impl PubSubSpec {
    const fn latest(name: &'static str) -> Self {
        Self {
            name,
            subscriber_max_buffer_size: 1,
            history_size: 1,
            max_publishers: 2,
            max_subscribers: 8,
            max_nodes: 12,
            subscriber_max_borrowed_samples: 2,
        }
    }
}

/// Static description of one request-response service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReqResSpec {
    pub name: &'static str,
    pub max_servers: usize,
    pub max_clients: usize,
    pub max_active_requests_per_client: usize,
    pub max_nodes: usize,
}

/// rt-controller -> anyone, every control cycle. Subscribers may ask for a buffer of up to 64
/// states: perception keeps a short history to match each frame to the poses at its capture time.
pub const ROBOT_STATE: PubSubSpec = PubSubSpec {
    subscriber_max_buffer_size: ROBOT_STATE_MAX_BUFFER,
    ..PubSubSpec::latest("vservo/robot_state")
};
/// Largest subscriber buffer of [`ROBOT_STATE`].
pub const ROBOT_STATE_MAX_BUFFER: usize = 64;
/// perception -> rt-controller, once per processed frame.
pub const POSE_CORRECTION: PubSubSpec = PubSubSpec::latest("vservo/pose_correction");
/// perception -> rt-controller, once per processed frame: the IBVS point features.
pub const IMAGE_FEATURES: PubSubSpec = PubSubSpec::latest("vservo/image_features");
/// camera (real or simulated) -> perception: [`crate::FrameHeader`] plus `[u8]` pixels.
pub const CAMERA_FRAME: PubSubSpec = PubSubSpec::latest("vservo/camera_frame");
/// rt-controller -> anyone, at the status rate and on every mode change.
pub const CONTROLLER_STATUS: PubSubSpec = PubSubSpec::latest("vservo/controller_status");
/// rt-controller -> simulated cell, every cycle (the sim bus outputs).
pub const SIM_BUS_OUTPUTS: PubSubSpec = PubSubSpec::latest("vservo/sim_bus/outputs");
/// simulated cell -> rt-controller, every cycle (the sim bus inputs).
pub const SIM_BUS_INPUTS: PubSubSpec = PubSubSpec::latest("vservo/sim_bus/inputs");

/// simulated world -> anyone: ground truth (never read by the controller).
pub const SIM_TRUTH: PubSubSpec = PubSubSpec::latest("vservo/sim/truth");

/// Operator commands to rt-controller.
pub const CONTROLLER_COMMAND: ReqResSpec = ReqResSpec {
    name: "vservo/controller/command",
    max_servers: 1,
    max_clients: 4,
    max_active_requests_per_client: 2,
    max_nodes: 8,
};
/// Operator commands to perception (target capture).
pub const PERCEPTION_COMMAND: ReqResSpec = ReqResSpec {
    name: "vservo/perception/command",
    max_servers: 1,
    max_clients: 4,
    max_active_requests_per_client: 2,
    max_nodes: 8,
};

/// Largest camera frame payload any service instance accepts, in bytes (640 x 480 Mono8).
pub const MAX_FRAME_BYTES: usize = 640 * 480;
