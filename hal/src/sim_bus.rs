//! The "sim bus": [`CellBus`] to the simulated world process over iceoryx2 (feature `sim-bus`).
//!
//! The controller publishes its [`BusOutputs`] on [`services::SIM_BUS_OUTPUTS`] and reads the
//! world's [`BusInputs`] from [`services::SIM_BUS_INPUTS`], both latest-value services opened
//! through [`ipc_types::node`] (so QoS and schema check are the contract's). The world side is
//! `sim_hal::sim_bus::SimBusServer`.
//!
//! # Synchronisation
//! - [`SyncMode::Lockstep`]: the world steps once per outputs it receives; `exchange` waits
//!   (bounded) for the inputs that answer *these* outputs (`applied_seq >= outputs.seq`).
//!   Deterministic across processes, as long as both keep up.
//! - [`SyncMode::Latest`]: the world runs on its own wall clock; `exchange` takes the newest
//!   inputs without waiting and keeps the last ones when nothing new came; the budget is how
//!   long the cell may stay silent before it counts as lost.
//!
//! In both modes a missing answer is [`ErrorKind::Timeout`] and leaves `inputs` unchanged.
//! The wait spins on `receive` with `yield_now` and reads `Instant::now()`; give it a budget
//! well under the control period. Ports are created at [`SimBusClient::open`]; `exchange`
//! loans shared memory and copies one struct each way, allocating nothing.

use crate::{CellBus, Error, ErrorKind};
use iceoryx2::port::update_connections::UpdateConnections;
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::node::{self, CycleError, OpenError, Publisher, Subscriber, Svc};
use ipc_types::services;
use std::time::{Duration, Instant};

/// How [`SimBusClient::exchange`] decides that inputs are fresh. See the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SyncMode {
    Lockstep,
    Latest,
}

/// Error of the sim-bus client.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SimBusError {
    /// No fresh inputs within the wait budget: is the world process running?
    #[error("no fresh sim-bus inputs within {waited_ns} ns")]
    Timeout { waited_ns: u64 },
    /// iceoryx2 failed to loan, send or receive.
    #[error("sim-bus IPC failed: {0}")]
    Ipc(CycleError),
}

impl Error for SimBusError {
    fn kind(&self) -> ErrorKind {
        match self {
            Self::Timeout { .. } => ErrorKind::Timeout,
            Self::Ipc(_) => ErrorKind::Disconnected,
        }
    }
}

/// Samples read per `exchange` poll before giving up on draining (the service keeps one).
const MAX_DRAIN: usize = 8;

/// The controller's end of the sim bus. See the module docs.
pub struct SimBusClient {
    // Ports first: they must drop before the node that owns their resources.
    publisher: Publisher<BusOutputs>,
    subscriber: Subscriber<BusInputs>,
    _node: iceoryx2::node::Node<Svc>,
    mode: SyncMode,
    wait: Duration,
    last_stamp_ns: Option<u64>,
    /// When fresh inputs last arrived ([`SyncMode::Latest`]).
    last_fresh_at: Option<Instant>,
    /// The longest wait between two fresh inputs so far ([`SyncMode::Latest`]).
    longest_silence: Duration,
}

impl core::fmt::Debug for SimBusClient {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimBusClient")
            .field("mode", &self.mode)
            .field("wait", &self.wait)
            .field("last_stamp_ns", &self.last_stamp_ns)
            .finish_non_exhaustive()
    }
}

impl SimBusClient {
    /// Opens the sim-bus services in the process group of `config` (see
    /// [`ipc_types::node::config`]) as node `node_name`, waiting up to `wait` per exchange.
    ///
    /// # Errors
    /// [`OpenError`] when the node, a service or a port cannot be created, including a
    /// schema mismatch with a running world process.
    pub fn open(
        config: &iceoryx2::config::Config,
        node_name: &str,
        mode: SyncMode,
        wait: Duration,
    ) -> Result<Self, OpenError> {
        let n = node::create_node(node_name, config)?;
        let outputs = node::open_pubsub::<BusOutputs>(&n, &services::SIM_BUS_OUTPUTS)?;
        let inputs = node::open_pubsub::<BusInputs>(&n, &services::SIM_BUS_INPUTS)?;
        let publisher = node::publisher(&outputs, &services::SIM_BUS_OUTPUTS)?;
        let subscriber = node::subscriber(&inputs, &services::SIM_BUS_INPUTS, 1)?;
        Ok(Self {
            publisher,
            subscriber,
            _node: n,
            mode,
            wait,
            last_stamp_ns: None,
            last_fresh_at: None,
            longest_silence: Duration::ZERO,
        })
    }

    fn fresh(&self, inputs: &BusInputs, outputs: &BusOutputs) -> bool {
        match self.mode {
            SyncMode::Lockstep => inputs.applied_seq >= outputs.seq,
            SyncMode::Latest => self.last_stamp_ns.is_none_or(|s| inputs.stamp_ns > s),
        }
    }
}

impl SimBusClient {
    /// [`SyncMode::Latest`]: the longest the world went without new inputs, from the first
    /// fresh inputs on (zero in lockstep). A silence past the wait budget is a lost cell.
    pub fn longest_silence(&self) -> Duration {
        self.longest_silence
    }

    /// [`SyncMode::Latest`]: a free-running cell, read as a fieldbus is read. The newest inputs
    /// are taken without waiting; a cycle with nothing new keeps the last inputs (the two
    /// clocks drift against each other, so some cycles see no new sample); only when nothing
    /// new has arrived for the whole budget is the cell lost ([`SimBusError::Timeout`]).
    fn exchange_latest(&mut self, inputs: &mut BusInputs) -> Result<(), SimBusError> {
        let now = Instant::now();
        if let Some(sample) = node::newest(&self.subscriber, MAX_DRAIN).map_err(SimBusError::Ipc)?
            && self.last_stamp_ns.is_none_or(|s| sample.stamp_ns > s)
        {
            self.last_stamp_ns = Some(sample.stamp_ns);
            if let Some(t) = self.last_fresh_at {
                self.longest_silence = self.longest_silence.max(now.duration_since(t));
            }
            self.last_fresh_at = Some(now);
            *inputs = sample;
            return Ok(());
        }
        let _ = self.publisher.update_connections();
        match self.last_fresh_at {
            Some(t) if now.duration_since(t) < self.wait => Ok(()),
            Some(t) => Err(SimBusError::Timeout {
                waited_ns: u64::try_from(now.duration_since(t).as_nanos()).unwrap_or(u64::MAX),
            }),
            None => Err(SimBusError::Timeout { waited_ns: 0 }),
        }
    }
}

impl CellBus for SimBusClient {
    type Error = SimBusError;

    fn exchange(
        &mut self,
        outputs: &BusOutputs,
        inputs: &mut BusInputs,
    ) -> Result<(), SimBusError> {
        node::publish(&self.publisher, outputs).map_err(SimBusError::Ipc)?;
        if self.mode == SyncMode::Latest {
            return self.exchange_latest(inputs);
        }
        let start = Instant::now();
        loop {
            if let Some(sample) =
                node::newest(&self.subscriber, MAX_DRAIN).map_err(SimBusError::Ipc)?
                && self.fresh(&sample, outputs)
            {
                self.last_stamp_ns = Some(sample.stamp_ns);
                *inputs = sample;
                return Ok(());
            }
            let waited = start.elapsed();
            if waited >= self.wait {
                return Err(SimBusError::Timeout {
                    waited_ns: u64::try_from(waited.as_nanos()).unwrap_or(u64::MAX),
                });
            }
            // A world that subscribed after our publish gets the outputs from the service's
            // history only when the publisher looks for new connections.
            let _ = self.publisher.update_connections();
            std::thread::yield_now();
        }
    }
}
