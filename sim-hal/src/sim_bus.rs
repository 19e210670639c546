//! The world's end of the sim bus: serves a [`World`] to `hal::sim_bus::SimBusClient` over
//! iceoryx2.
//!
//! Two ways to drive it, matching the client's `SyncMode`:
//! - [`SimBusServer::serve_lockstep`]: step the world once for every new [`BusOutputs`]
//!   (by `seq`), then publish its inputs. Cross-process and still deterministic.
//! - [`SimBusServer::serve_tick`]: step the world once with whatever outputs are newest (or
//!   none: the drives' watchdogs count the missed cycle) and publish; call it once per
//!   [`crate::pacing::Pacer`] tick for real time, or let [`SimBusServer::run_realtime`] do so.

use crate::contact::ContactModel;
use crate::pacing::Pacer;
use crate::world::World;
use iceoryx2::port::update_connections::UpdateConnections;
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::node::{self, CycleError, OpenError, Publisher, Subscriber, Svc};
use ipc_types::{SCHEMA_VERSION, services};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Samples drained per poll (the service keeps one).
const MAX_DRAIN: usize = 8;

/// The world's end of the sim bus. See the module docs.
pub struct SimBusServer {
    // Ports first: they must drop before the node.
    publisher: Publisher<BusInputs>,
    subscriber: Subscriber<BusOutputs>,
    _node: iceoryx2::node::Node<Svc>,
    last_seq: Option<u64>,
    inputs: BusInputs,
    rejected: u64,
}

impl core::fmt::Debug for SimBusServer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimBusServer")
            .field("last_seq", &self.last_seq)
            .field("rejected", &self.rejected)
            .finish_non_exhaustive()
    }
}

impl SimBusServer {
    /// Opens the sim-bus services in the process group of `config` as node `node_name`.
    ///
    /// # Errors
    /// [`OpenError`] when the node, a service or a port cannot be created, including a
    /// schema mismatch with a running controller.
    pub fn open(config: &iceoryx2::config::Config, node_name: &str) -> Result<Self, OpenError> {
        let n = node::create_node(node_name, config)?;
        let outputs = node::open_pubsub::<BusOutputs>(&n, &services::SIM_BUS_OUTPUTS)?;
        let inputs = node::open_pubsub::<BusInputs>(&n, &services::SIM_BUS_INPUTS)?;
        let publisher = node::publisher(&inputs, &services::SIM_BUS_INPUTS)?;
        let subscriber = node::subscriber(&outputs, &services::SIM_BUS_OUTPUTS, 1)?;
        Ok(Self {
            publisher,
            subscriber,
            _node: n,
            last_seq: None,
            inputs: BusInputs::new(0, 0),
            rejected: 0,
        })
    }

    /// Outputs samples refused for another schema version so far.
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    fn newest_outputs(&mut self) -> Result<Option<BusOutputs>, CycleError> {
        let o = node::newest(&self.subscriber, MAX_DRAIN)?;
        Ok(match o {
            Some(o) if o.schema_version != SCHEMA_VERSION => {
                self.rejected += 1;
                None
            }
            other => other,
        })
    }

    /// If new outputs arrived, steps `world` once with them and publishes the inputs;
    /// returns whether it stepped. Does not block.
    ///
    /// # Errors
    /// [`CycleError`] when receiving or publishing fails.
    pub fn serve_lockstep<C: ContactModel>(
        &mut self,
        world: &mut World<C>,
    ) -> Result<bool, CycleError> {
        let Some(o) = self.newest_outputs()? else {
            // A controller that subscribed late gets the last inputs from the history only
            // when the publisher looks for new connections.
            let _ = self.publisher.update_connections();
            return Ok(false);
        };
        if self.last_seq == Some(o.seq) {
            return Ok(false);
        }
        self.last_seq = Some(o.seq);
        world.step(Some(&o));
        world.sample(&mut self.inputs);
        node::publish(&self.publisher, &self.inputs)?;
        Ok(true)
    }

    /// Steps `world` once with the newest outputs (none if nothing new arrived) and publishes
    /// the inputs: one real-time tick.
    ///
    /// # Errors
    /// [`CycleError`] when receiving or publishing fails.
    pub fn serve_tick<C: ContactModel>(&mut self, world: &mut World<C>) -> Result<(), CycleError> {
        let o = self.newest_outputs()?;
        world.step(o.as_ref());
        world.sample(&mut self.inputs);
        node::publish(&self.publisher, &self.inputs)
    }

    /// Runs `world` in real time until `stop` is set: one [`Self::serve_tick`] per control
    /// period, paced to absolute wall-clock deadlines, then `after_step` (the camera hook:
    /// poll [`World::take_camera_tick`], render, publish; it runs between steps, never inside
    /// the controller's loop, and its time counts against the period).
    ///
    /// Deadlines missed because a step or the hook ran long are skipped, not caught up: the
    /// world then lags wall time by `skipped` periods, reported in the result.
    ///
    /// # Errors
    /// [`CycleError`] when receiving or publishing fails; the world stays as it was after the
    /// last completed step.
    pub fn run_realtime<C: ContactModel>(
        &mut self,
        world: &mut World<C>,
        stop: &AtomicBool,
        mut after_step: impl FnMut(&mut World<C>),
    ) -> Result<RealTimeStats, CycleError> {
        let mut pacer = Pacer::new(Duration::from_nanos(world.config().period_ns));
        let mut ticks = 0;
        while !stop.load(Ordering::Relaxed) {
            pacer.wait();
            self.serve_tick(world)?;
            after_step(world);
            ticks += 1;
        }
        Ok(RealTimeStats {
            ticks,
            overruns: pacer.overruns(),
            skipped: pacer.skipped(),
        })
    }
}

/// What a [`SimBusServer::run_realtime`] run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealTimeStats {
    /// World steps taken.
    pub ticks: u64,
    /// Deadlines that had passed when the loop came to wait for them.
    pub overruns: u64,
    /// Periods skipped (simulated time lags wall time by this many periods).
    pub skipped: u64,
}
