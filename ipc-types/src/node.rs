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
use core::sync::atomic::{AtomicBool, Ordering};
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
    // iceoryx2 warns on every start that no config file exists; that is the intended setup.
    // IOX2_LOG_LEVEL still overrides.
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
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

/// Set by SIGINT or SIGTERM once [`install_stop_handlers`] has run.
static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_stop_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// Installs the SIGINT and SIGTERM handlers of a vservo process and returns the flag they set:
/// the process's cue to leave its loop, let its ports go and exit (iceoryx2's own signal
/// handling is off in [`create_node`]). Calling it again installs the same handlers.
pub fn install_stop_handlers() -> &'static AtomicBool {
    let handler: extern "C" fn(libc::c_int) = on_stop_signal;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
    }
    &STOP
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
        // The processes install their own SIGINT/SIGTERM handling (`install_stop_handlers`).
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

/// A failure of a cyclic IPC operation. `Copy`, so a loop can count it without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CycleError {
    /// No sample could be loaned (all in flight): `0` is the message type.
    Loan(&'static str),
    /// The sample could not be delivered.
    Send(&'static str),
    /// Receiving failed (a connection to a publisher could not be established).
    Receive(&'static str),
}

impl fmt::Display for CycleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Loan(t) => write!(f, "loaning a {t} sample failed"),
            Self::Send(t) => write!(f, "sending a {t} sample failed"),
            Self::Receive(t) => write!(f, "receiving a {t} sample failed"),
        }
    }
}

impl std::error::Error for CycleError {}

/// The error of a port creation on `service`.
pub fn port_error(service: &'static str, error: &dyn fmt::Debug) -> OpenError {
    iceoryx_err(service, "port creation")(error)
}

/// Creates a publisher on `service`.
///
/// # Errors
/// [`OpenError::Iceoryx`] when the service has no room for another publisher.
pub fn publisher<T>(service: &PubSub<T>, spec: &PubSubSpec) -> Result<Publisher<T>, OpenError>
where
    T: fmt::Debug + ZeroCopySend + 'static,
{
    service
        .publisher_builder()
        .create()
        .map_err(|e| port_error(spec.name, &e))
}

/// Creates a subscriber on `service` holding up to `buffer` samples.
///
/// # Errors
/// [`OpenError::Iceoryx`] when the service has no room for another subscriber or `buffer`
/// exceeds the service's maximum.
pub fn subscriber<T>(
    service: &PubSub<T>,
    spec: &PubSubSpec,
    buffer: usize,
) -> Result<Subscriber<T>, OpenError>
where
    T: fmt::Debug + ZeroCopySend + 'static,
{
    service
        .subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| port_error(spec.name, &e))
}

/// A publisher of fixed-size messages.
pub type Publisher<T> = iceoryx2::port::publisher::Publisher<Svc, T, ()>;
/// A subscriber of fixed-size messages.
pub type Subscriber<T> = iceoryx2::port::subscriber::Subscriber<Svc, T, ()>;
/// The server side of a request-response service.
pub type Server<Req, Res> = iceoryx2::port::server::Server<Svc, Req, (), Res, ()>;

/// Publishes `value` by writing it into a loaned shared-memory sample. Does not allocate.
///
/// # Errors
/// [`CycleError::Loan`] or [`CycleError::Send`].
pub fn publish<T>(publisher: &Publisher<T>, value: &T) -> Result<(), CycleError>
where
    T: Copy + fmt::Debug + ZeroCopySend + 'static,
{
    let name = short_type_name::<T>();
    let sample = publisher
        .loan_uninit()
        .map_err(|_| CycleError::Loan(name))?;
    sample
        .write_payload(*value)
        .send()
        .map(|_| ())
        .map_err(|_| CycleError::Send(name))
}

/// Reads every pending sample, at most `max_drain`, and returns a copy of the newest. Never
/// assumes one sample per wake-up: the last one read wins.
///
/// # Errors
/// [`CycleError::Receive`].
pub fn newest<T>(subscriber: &Subscriber<T>, max_drain: usize) -> Result<Option<T>, CycleError>
where
    T: Copy + fmt::Debug + ZeroCopySend + 'static,
{
    let mut newest = None;
    for _ in 0..max_drain {
        match subscriber.receive() {
            Ok(Some(sample)) => newest = Some(*sample.payload()),
            Ok(None) => break,
            Err(_) => return Err(CycleError::Receive(short_type_name::<T>())),
        }
    }
    Ok(newest)
}

/// Answers up to `max` pending requests with `handle`; returns how many were answered.
///
/// # Errors
/// [`CycleError::Receive`] or [`CycleError::Send`].
pub fn serve<Req, Res>(
    server: &Server<Req, Res>,
    max: usize,
    mut handle: impl FnMut(&Req) -> Res,
) -> Result<usize, CycleError>
where
    Req: fmt::Debug + ZeroCopySend + 'static,
    Res: Copy + fmt::Debug + ZeroCopySend + 'static,
{
    let mut handled = 0;
    for _ in 0..max {
        match server.receive() {
            Ok(Some(request)) => {
                let reply = handle(request.payload());
                request
                    .send_copy(reply)
                    .map_err(|_| CycleError::Send(short_type_name::<Res>()))?;
                handled += 1;
            }
            Ok(None) => break,
            Err(_) => return Err(CycleError::Receive(short_type_name::<Req>())),
        }
    }
    Ok(handled)
}

/// The last path segment of a type's name, without allocating.
fn short_type_name<T: ?Sized>() -> &'static str {
    let full = core::any::type_name::<T>();
    full.rsplit("::").next().unwrap_or(full)
}
