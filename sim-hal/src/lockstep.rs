//! The simulated cell as an in-process [`CellBus`]: every exchange applies the outputs and
//! advances the world by exactly one control period.
//!
//! This is the deterministic clock of the simulator: no threads, no wall clock, no I/O, so
//! the same seed and command sequence give bit-identical runs, and a controller under test
//! cannot tell it from a real bus except by its configuration.

use crate::cloth::Cloth;
use crate::contact::ContactModel;
use crate::world::World;
use hal::{CellBus, ErrorKind};
use ipc_types::SCHEMA_VERSION;
use ipc_types::bus::{BusInputs, BusOutputs};

/// A [`World`] behind the [`CellBus`] trait. See the module docs.
#[derive(Debug, Clone)]
pub struct LockstepCell<C: ContactModel = Cloth> {
    world: World<C>,
    lose_next: u32,
}

impl<C: ContactModel> LockstepCell<C> {
    /// Wraps `world`.
    pub fn new(world: World<C>) -> Self {
        Self {
            world,
            lose_next: 0,
        }
    }

    /// The world (ground truth, camera clock).
    pub fn world(&self) -> &World<C> {
        &self.world
    }

    /// The world, mutably (scenario set-up, rendering hooks).
    pub fn world_mut(&mut self) -> &mut World<C> {
        &mut self.world
    }

    /// Advances one period with no outputs arriving, as if the controller missed its cycle
    /// (the drives' watchdogs count it).
    pub fn skip_cycle(&mut self) {
        self.world.step(None);
    }

    /// Makes the next `n` exchanges lose their frame: the world advances without the
    /// outputs (the drives count missed cycles) and the exchange fails with
    /// [`ErrorKind::Timeout`], leaving the inputs unchanged, as a real bus does on a lost frame.
    pub fn lose_next_exchanges(&mut self, n: u32) {
        self.lose_next = n;
    }

    /// Gives the world back.
    pub fn into_world(self) -> World<C> {
        self.world
    }
}

impl<C: ContactModel> CellBus for LockstepCell<C> {
    type Error = ErrorKind;

    /// # Errors
    /// [`ErrorKind::Protocol`] for outputs of another schema version (nothing is applied, the
    /// world does not advance).
    fn exchange(&mut self, outputs: &BusOutputs, inputs: &mut BusInputs) -> Result<(), ErrorKind> {
        if outputs.schema_version != SCHEMA_VERSION {
            return Err(ErrorKind::Protocol);
        }
        if self.lose_next > 0 {
            self.lose_next -= 1;
            self.world.step(None);
            return Err(ErrorKind::Timeout);
        }
        self.world.step(Some(outputs));
        self.world.sample(inputs);
        Ok(())
    }
}
