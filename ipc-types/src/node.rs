//! Opening the vservo services with the contract's QoS and schema check (feature `node`).
//!
//! Every process goes through these functions, so a service's buffer sizes, history and port
//! limits come from [`crate::services`] and nowhere else. Each service records the creator's
//! [`SCHEMA_VERSION`] as the attribute [`SCHEMA_ATTRIBUTE`]; opening one created by a peer of
//! another version fails with [`OpenError::SchemaMismatch`], which names both versions.
//!
//! A process group is one iceoryx2 `global.prefix`: tests give each test its own prefix so
//! parallel tests never share services.

use crate::services::{PubSubSpec, ReqResSpec, SCHEMA_ATTRIBUTE};
use crate::{FrameHeader, SCHEMA_VERSION};
use core::fmt;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::port_factory::{publish_subscribe, request_response};
use std::string::{String, ToString};

/// The iceoryx2 service variant every vservo process uses: inter-process, single-threaded ports.
pub type Svc = ipc::Service;
/// A publish-subscribe service of fixed-size messages.
pub type PubSub<T> = publish_subscribe::PortFactory<Svc, T, ()>;
/// The camera frame service: `[u8]` pixels behind a [`FrameHeader`].
pub type FrameService = publish_subscribe::PortFactory<Svc, [u8], FrameHeader>;
/// A request-response service.
pub type ReqRes<Req, Res> = request_response::PortFactory<Svc, Req, (), Res, ()>;

/// Why a node or service could not be opened.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum OpenError {
    /// The service exists and was created by a peer that speaks another schema version.
    SchemaMismatch {
        service: &'static str,
        ours: u32,
        theirs: String,
    },
    /// A name (node, service, prefix) is not valid for iceoryx2.
    InvalidName { what: &'static str, value: String },
    /// iceoryx2 refused; `detail` is its error.
    Iceoryx {
        service: &'static str,
        step: &'static str,
        detail: String,
    },
}

impl fmt::Display for OpenError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::SchemaMismatch {
                service,
                ours,
                theirs,
            } => write!(
                f,
                "service '{service}' was created by a peer with schema version {theirs}, \
                 this process speaks schema version {ours}: rebuild both processes from the same source"
            ),
            Self::InvalidName { what, value } => write!(f, "invalid {what} '{value}' for iceoryx2"),
            Self::Iceoryx {
                service,
                step,
                detail,
            } => {
                write!(f, "service '{service}': {step} failed: {detail}")
            }
        }
    }
}

impl std::error::Error for OpenError {}

fn iceoryx_err(
    service: &'static str,
    step: &'static str,
) -> impl FnOnce(&dyn fmt::Debug) -> OpenError {
    move |e| OpenError::Iceoryx {
        service,
        step,
        detail: std::format!("{e:?}"),
    }
}

/// The iceoryx2 configuration of a process group: the default config with `prefix` as its
/// `global.prefix` (`None` keeps iceoryx2's default prefix).
///
/// # Errors
/// [`OpenError::InvalidName`] when `prefix` is not a valid file name.
pub fn config(prefix: Option<&str>) -> Result<Config, OpenError> {
    let mut config = Config::global_config().clone();
    if let Some(prefix) = prefix {
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|_| OpenError::InvalidName {
                what: "prefix",
                value: prefix.to_string(),
            })?;
    }
    Ok(config)
}

/// Creates a node named `name` in the process group of `config`, after removing the resources
/// of dead nodes (a peer killed with SIGKILL leaves its ports behind until someone does).
///
/// # Errors
/// [`OpenError::InvalidName`] or [`OpenError::Iceoryx`].
pub fn create_node(name: &str, config: &Config) -> Result<Node<Svc>, OpenError> {
    let node_name = NodeName::new(name).map_err(|_| OpenError::InvalidName {
        what: "node name",
        value: name.to_string(),
    })?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(config)
        // The processes install their own SIGINT/SIGTERM handling.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| iceoryx_err("<node>", "node creation")(&e))?;
    cleanup_dead_nodes(config);
    Ok(node)
}

/// Removes the stale resources of every dead node of the process group; returns how many were
/// removed.
pub fn cleanup_dead_nodes(config: &Config) -> usize {
    let mut removed = 0;
    let _ = Node::<Svc>::list(config, |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

fn service_name(name: &'static str) -> Result<ServiceName, OpenError> {
    ServiceName::new(name).map_err(|_| OpenError::InvalidName {
        what: "service name",
        value: name.to_string(),
    })
}

fn schema_key() -> AttributeKey {
    // The key is a compile-time constant well under iceoryx2's key length.
    AttributeKey::new(SCHEMA_ATTRIBUTE.as_bytes()).unwrap_or_else(|_| unreachable!())
}

fn schema_value(version: u32) -> AttributeValue {
    AttributeValue::new(version.to_string().as_bytes()).unwrap_or_else(|_| unreachable!())
}

fn verifier(version: u32) -> AttributeVerifier {
    AttributeVerifier::new()
        .require(&schema_key(), &schema_value(version))
        .unwrap_or_else(|_| unreachable!())
}

/// The schema version recorded by the creator of the existing service `name`, if any.
fn existing_schema(
    config: &Config,
    name: &'static str,
    pattern: MessagingPattern,
) -> Option<String> {
    let service_name = service_name(name).ok()?;
    let details = Svc::details(&service_name, config, pattern).ok()??;
    let attributes = details.static_details.attributes();
    let key = schema_key();
    attributes
        .key_value(&key, 0)
        .map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned())
        .or_else(|| Some(String::from("<none>")))
}

/// Turns a failed open into [`OpenError::SchemaMismatch`] when the existing service carries
/// another schema version, into [`OpenError::Iceoryx`] otherwise.
fn classify(
    node: &Node<Svc>,
    spec_name: &'static str,
    pattern: MessagingPattern,
    version: u32,
    error: &dyn fmt::Debug,
) -> OpenError {
    match existing_schema(node.config(), spec_name, pattern) {
        Some(theirs) if theirs != version.to_string() => OpenError::SchemaMismatch {
            service: spec_name,
            ours: version,
            theirs,
        },
        _ => iceoryx_err(spec_name, "open or create")(error),
    }
}

/// Opens or creates the publish-subscribe service `spec` for messages of type `T`.
///
/// # Errors
/// [`OpenError::SchemaMismatch`] when the service was created by a peer of another schema
/// version; [`OpenError::Iceoryx`] for any other refusal (incompatible type or QoS).
pub fn open_pubsub<T>(node: &Node<Svc>, spec: &PubSubSpec) -> Result<PubSub<T>, OpenError>
where
    T: fmt::Debug + ZeroCopySend + 'static,
{
    open_pubsub_versioned(node, spec, SCHEMA_VERSION)
}

/// [`open_pubsub`] claiming schema `version`: for tests that play a peer of another version.
///
/// # Errors
/// As [`open_pubsub`].
pub fn open_pubsub_versioned<T>(
    node: &Node<Svc>,
    spec: &PubSubSpec,
    version: u32,
) -> Result<PubSub<T>, OpenError>
where
    T: fmt::Debug + ZeroCopySend + 'static,
{
    node.service_builder(&service_name(spec.name)?)
        .publish_subscribe::<T>()
        .subscriber_max_buffer_size(spec.subscriber_max_buffer_size)
        .history_size(spec.history_size)
        .subscriber_max_borrowed_samples(spec.subscriber_max_borrowed_samples)
        .max_publishers(spec.max_publishers)
        .max_subscribers(spec.max_subscribers)
        .max_nodes(spec.max_nodes)
        .enable_safe_overflow(true)
        .open_or_create_with_attributes(&verifier(version))
        .map_err(|e| {
            classify(
                node,
                spec.name,
                MessagingPattern::PublishSubscribe,
                version,
                &e,
            )
        })
}

/// Opens or creates the camera frame service: `[u8]` payload behind a [`FrameHeader`].
///
/// # Errors
/// As [`open_pubsub`].
pub fn open_frames(node: &Node<Svc>, spec: &PubSubSpec) -> Result<FrameService, OpenError> {
    node.service_builder(&service_name(spec.name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .subscriber_max_buffer_size(spec.subscriber_max_buffer_size)
        .history_size(spec.history_size)
        .subscriber_max_borrowed_samples(spec.subscriber_max_borrowed_samples)
        .max_publishers(spec.max_publishers)
        .max_subscribers(spec.max_subscribers)
        .max_nodes(spec.max_nodes)
        .enable_safe_overflow(true)
        .open_or_create_with_attributes(&verifier(SCHEMA_VERSION))
        .map_err(|e| {
            classify(
                node,
                spec.name,
                MessagingPattern::PublishSubscribe,
                SCHEMA_VERSION,
                &e,
            )
        })
}

/// Opens or creates the request-response service `spec`.
///
/// # Errors
/// As [`open_pubsub`].
pub fn open_reqres<Req, Res>(
    node: &Node<Svc>,
    spec: &ReqResSpec,
) -> Result<ReqRes<Req, Res>, OpenError>
where
    Req: fmt::Debug + ZeroCopySend + 'static,
    Res: fmt::Debug + ZeroCopySend + 'static,
{
    node.service_builder(&service_name(spec.name)?)
        .request_response::<Req, Res>()
        .max_servers(spec.max_servers)
        .max_clients(spec.max_clients)
        .max_active_requests_per_client(spec.max_active_requests_per_client)
        .max_nodes(spec.max_nodes)
        .open_or_create_with_attributes(&verifier(SCHEMA_VERSION))
        .map_err(|e| {
            classify(
                node,
                spec.name,
                MessagingPattern::RequestResponse,
                SCHEMA_VERSION,
                &e,
            )
        })
}
