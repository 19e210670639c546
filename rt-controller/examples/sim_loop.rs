//! The controller's loop on the monotonic clock against the simulated cell stepping in
//! process (sim-hal's `LockstepCell`): the timing run of issue 4.
//!
//! `cargo run --release -p rt-controller --example sim_loop -- --config config/sim.toml
//! --duration 10 --json out.json`
//!
//! The world (drives, F/T, fabric) steps inside the bus exchange, so "compute" includes the
//! simulator's step; `--contact spring` swaps the PBD cloth for the cheap spring stand-in.
//! Lives here, not in the binary, because rt-controller links no simulator.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use ipc_types::{MAX_ARMS, ServoLaw};
use rt_controller::app::{self, Options};
use rt_controller::config::Config;
use rt_controller::controller::ArmInputs;
use rt_controller::hal_io::HalCell;
use rt_controller::runner::CellIo;
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

#[derive(Debug, Parser)]
struct Args {
    #[arg(long)]
    config: PathBuf,
    #[arg(long)]
    duration: Option<f64>,
    #[arg(long)]
    json: Option<PathBuf>,
    /// "cloth" (PBD, default) or "spring".
    #[arg(long, default_value = "cloth")]
    contact: String,
    /// Open the iceoryx2 endpoint in this prefix.
    #[arg(long)]
    prefix: Option<String>,
}

fn run<C: sim_hal::contact::ContactModel>(
    config: &Config,
    world: World<C>,
    opts: &Options,
) -> anyhow::Result<()> {
    let arms = world.arm_count();
    let mut cell = HalCell::with_arms(LockstepCell::new(world), arms);
    let mut scratch = [ArmInputs::default(); MAX_ARMS];
    cell.exchange(0, &mut scratch);
    cell.tare_all().context("taring the F/T sensors")?;
    let stop = AtomicBool::new(false);
    app::run(config, cell, opts, &stop)?;
    Ok(())
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let config = Config::load(&args.config)?;
    let p = config.params();
    let sim = config
        .hal
        .sim
        .as_ref()
        .context("the example needs a [hal.sim] section")?;
    let wc = WorldConfig {
        period_ns: p.period_ns,
        seed: sim.seed,
        arms: p.arm_count,
        initial_q_rad: sim.initial_q_rad(),
        ..WorldConfig::default()
    };
    let opts = Options {
        duration: args.duration.map(Duration::from_secs_f64),
        json: args.json,
        ipc_prefix: args.prefix.map(Some),
        autostart: Some(ServoLaw::from(config.default_law)),
    };
    match args.contact.as_str() {
        "spring" => run(&config, World::with_spring_contact(wc)?, &opts),
        _ => run(&config, World::new(wc)?, &opts),
    }
}
