//! `rt-controller`: the hard-loop controller process.
//!
//! ```text
//! rt-controller --config config/sim.toml [--duration SECONDS] [--json FILE] [--prefix NAME]
//! ```
//!
//! Start-up order: load and validate the whole configuration (nothing moves on a bad one),
//! open the F/T sensors' CAN interface if `[hal.can_ft]` asks for it, every iceoryx2 port and
//! the HAL backend, then apply the real-time settings
//! (`mlockall` after the shared memory is mapped), then run the loop. At exit it prints the
//! loop summary and, with `--json`, writes it.

use anyhow::{Context, bail};
use clap::Parser;
use hal::CellBus;
use hal::sim_bus::{SimBusClient, SyncMode};
use rt_controller::config::{BackendName, Config, SimMode};
use rt_controller::controller::Controller;
use rt_controller::hal_io::HalCell;
use rt_controller::ipc_thread::ThreadedIpc;
use rt_controller::runner::{self, MonotonicClock, NoHook, RunLimits, Runner};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(name = "rt-controller", version, about = "vservo hard-loop controller")]
struct Args {
    /// Controller configuration (TOML); `config/sim.toml` serves the simulated cell.
    #[arg(long)]
    config: PathBuf,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM or a Shutdown command).
    #[arg(long)]
    duration: Option<f64>,
    /// Write the exit summary as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// iceoryx2 prefix of the process group (tests give each test its own).
    #[arg(long)]
    prefix: Option<String>,
    /// Run the loop's timing alone instead of the controller: the configuration's rate and
    /// real-time settings, the same clock and deadlines, an empty cycle; no IPC, no cell. Its
    /// summary (`--json`) is the machine's wake-up latency the controller's compares with
    /// (`vservo bench loop`).
    #[arg(long)]
    probe: bool,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if let Some(d) = args.duration
        && !(d > 0.0 && d.is_finite())
    {
        bail!("--duration: {d} is not a duration; expected seconds > 0");
    }
    // Everything is checked before any port opens or any drive is enabled.
    let config = Config::load(&args.config)?;
    let period_ns = config.params().period_ns;
    if args.probe {
        return probe(&args, &config);
    }
    // The F/T sensors' CAN interface opens first: on a machine without it, nothing else starts.
    let can = can::open(&args, &config)?;
    let stop = ipc_types::node::install_stop_handlers();

    // The endpoint lives on a helper thread: iceoryx2 0.10 allocates per loaned sample, and
    // the hard loop only touches wait-free mailboxes (rt_controller::ipc_thread).
    let ipc = ThreadedIpc::start(
        args.prefix.clone(),
        Duration::from_nanos((period_ns / 2).max(1)),
    )
    .context("rt-controller: opening IPC")?;
    match config.hal.backend {
        BackendName::Sim => {
            let sim = config
                .hal
                .sim
                .as_ref()
                .context("hal.sim is required with backend = \"sim\"")?;
            let (mode, wait) = match sim.mode {
                // The world process runs on its own wall clock: take the newest inputs each
                // cycle. A simulator shares the machine with everything else, so it may go
                // silent for a while; hal.sim.lost_after_ms without new inputs and the cell
                // counts as lost.
                SimMode::Bus => (
                    SyncMode::Latest,
                    Duration::from_secs_f64(sim.lost_after_ms * 1e-3),
                ),
                // The world process steps once per outputs: wait for the answer.
                SimMode::Lockstep => (SyncMode::Lockstep, Duration::from_nanos(period_ns)),
            };
            let iox = ipc_types::node::config(args.prefix.as_deref())?;
            let bus = SimBusClient::open(&iox, "vservo-rt-controller-bus", mode, wait)
                .context("rt-controller: opening the sim bus")?;
            run_with(&args, &config, ipc, stop, bus, can, |bus| {
                format!(
                    "longest sim-bus silence {:.1} ms, budget {:.1} ms",
                    bus.longest_silence().as_secs_f64() * 1e3,
                    wait.as_secs_f64() * 1e3
                )
            })
        }
        #[cfg(feature = "ethercat")]
        BackendName::Ethercat => {
            let e = config
                .hal
                .ethercat
                .as_ref()
                .context("hal.ethercat is required with backend = \"ethercat\"")?;
            let arms = config.params().arm_count;
            let bus = ethercat::open(e, arms, config.hal.can_ft.is_some(), config.rate_hz)
                .with_context(|| {
                    format!(
                        "rt-controller: {}: bringing the EtherCAT segment on {:?} to OP",
                        args.config.display(),
                        e.interface
                    )
                })?;
            eprintln!(
                "rt-controller: EtherCAT on {:?}: {} slaves in OP, working counter {}",
                e.interface,
                bus.layout().slave_count(),
                bus.expected_wkc()
            );
            run_with(&args, &config, ipc, stop, bus, can, |bus| {
                match bus.dc_sync() {
                    Some(dc) => format!("EtherCAT; {dc}"),
                    None => "EtherCAT, no distributed clocks".to_owned(),
                }
            })
        }
        #[cfg(not(feature = "ethercat"))]
        BackendName::Ethercat => bail!(
            "{}: hal.backend = \"ethercat\" needs an rt-controller built with the `ethercat` feature (SOEM; cmake and libclang-dev): cargo build --release -p rt-controller --features ethercat",
            args.config.display()
        ),
        BackendName::Canopen => bail!(
            "{}: hal.backend = \"canopen\" (drives over CANopen) is not built; expected \"sim\" or \"ethercat\" (the F/T sensors on CAN beside either: [hal.can_ft])",
            args.config.display()
        ),
    }
}

/// Runs the loop over `bus`, or, with `[hal.can_ft]`, over `bus` with the F/T sensors read
/// on CAN (`hal::can::CanFt`).
fn run_with<B: CellBus>(
    args: &Args,
    config: &Config,
    ipc: ThreadedIpc,
    stop: &'static AtomicBool,
    bus: B,
    can: Option<can::Link>,
    describe: impl Fn(&B) -> String,
) -> anyhow::Result<()> {
    match can {
        #[cfg(feature = "can")]
        Some((socket, cfg)) => {
            let bus = hal::can::CanFt::new(bus, socket, cfg).map_err(anyhow::Error::msg)?;
            run(args, config, ipc, stop, bus, |b| {
                let s = b.stats();
                let last = b
                    .last_error()
                    .map_or(String::new(), |e| format!(", the latest: {e}"));
                format!(
                    "{}; F/T over CAN: {} complete exchanges, {} with a sensor missing{last}",
                    describe(b.inner()),
                    s.complete,
                    s.failed
                )
            })
        }
        #[cfg(not(feature = "can"))]
        Some(never) => match never {},
        None => run(args, config, ipc, stop, bus, describe),
    }
}

/// Applies the real-time settings and runs the loop over `bus` until stopped; `describe`
/// adds the backend's own figures to the shutdown line.
fn run<B: CellBus>(
    args: &Args,
    config: &Config,
    ipc: ThreadedIpc,
    stop: &'static AtomicBool,
    bus: B,
    describe: impl Fn(&B) -> String,
) -> anyhow::Result<()> {
    let params = config.params();
    eprintln!(
        "rt-controller: {} at {} Hz, schema version {}",
        args.config.display(),
        config.rate_hz,
        ipc_types::SCHEMA_VERSION
    );
    let rt = runner::apply_rt(&config.rt);
    for line in &rt.applied {
        eprintln!("rt-controller: real-time: {line}");
    }
    for line in &rt.not_applied {
        eprintln!("rt-controller: real-time: {line}");
    }
    runner::prefault_stack();

    let limits = RunLimits {
        max_duration_ns: args.duration.map_or(u64::MAX, |d| (d * 1e9) as u64),
        status_every: (config.rate_hz / 50).max(1) as u64,
        ..RunLimits::default()
    };
    let mut cell = HalCell::with_arms(bus, params.arm_count);
    cell.set_ft_bias(&params.ft_bias);
    let mut runner = Runner::new(Controller::new(params), MonotonicClock, cell, ipc, NoHook);
    runner.run(&limits, stop);

    let summary = runner.summary();
    eprint!("rt-controller: {}", summary.to_text());
    let Runner { cell, messages, .. } = runner;
    eprintln!(
        "rt-controller: {} HAL exchange errors ({}), {} IPC errors",
        cell.exchange_errors,
        describe(cell.cell.bus()),
        messages.shutdown()
    );
    if let Some(e) = &cell.streak_error {
        eprintln!("rt-controller: the latest run of failed HAL exchanges began with {e:?}");
    }
    if let Some(path) = &args.json {
        std::fs::write(path, summary.to_json()? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// `--probe`: the loop's pacing with an empty cycle, under the configuration's real-time
/// settings, until `--duration` or a signal.
fn probe(args: &Args, config: &Config) -> anyhow::Result<()> {
    let stop = ipc_types::node::install_stop_handlers();
    eprintln!(
        "rt-controller: timing probe at {} Hz ({})",
        config.rate_hz,
        args.config.display()
    );
    let rt = runner::apply_rt(&config.rt);
    for line in rt.applied.iter().chain(&rt.not_applied) {
        eprintln!("rt-controller: real-time: {line}");
    }
    runner::prefault_stack();
    let limits = RunLimits {
        max_duration_ns: args.duration.map_or(u64::MAX, |d| (d * 1e9) as u64),
        ..RunLimits::default()
    };
    let stats = runner::probe(
        &mut MonotonicClock,
        config.params().period_ns,
        &limits,
        stop,
    );
    let summary = runner::ProbeSummary::from(&stats);
    let w = &summary.wake_latency_us;
    eprintln!(
        "rt-controller: probe: cycles {}, overruns {}\nwake-up latency: p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us",
        summary.cycles, summary.overruns, w.p50, w.p99, w.p999, w.max
    );
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// The EtherCAT backend from its configuration.
#[cfg(feature = "ethercat")]
mod ethercat {
    use hal::ethercat::master::{EthercatBus, EthercatError, Layout, MasterConfig};
    use hal::ethercat::{Scaling, SlaveIdentity};
    use rt_controller::config::EthercatBackend;
    use std::time::Duration;

    fn identity(v: Option<[u32; 2]>, default: SlaveIdentity) -> SlaveIdentity {
        v.map_or(default, |[vendor_id, product_code]| SlaveIdentity {
            vendor_id,
            product_code,
        })
    }

    /// With `ft_on_can` the sensors are not on the line (`[hal.can_ft]` reads them).
    pub fn open(
        e: &EthercatBackend,
        arms: usize,
        ft_on_can: bool,
        rate_hz: u32,
    ) -> Result<EthercatBus, EthercatError> {
        // Validated with the configuration; a failure here is the same message again.
        let drive = e
            .drive_profile("the configuration")
            .map_err(|err| EthercatError::Profile(err.to_string()))?;
        EthercatBus::open(MasterConfig {
            interface: e.interface.clone(),
            layout: Layout {
                arms,
                drive_positions: e.drive_positions(arms),
                ft_positions: (!ft_on_can).then(|| e.ft_positions(arms)),
                ft_identity: identity(e.ft_identity, SlaveIdentity::SIM_FT),
            },
            drive,
            scaling: Scaling {
                counts_per_rev: e.counts_per_rev,
                counts_per_force: e.ft_counts_per_force,
                counts_per_torque: e.ft_counts_per_torque,
            },
            receive_timeout: Duration::from_secs_f64(e.receive_timeout_us * 1e-6),
            state_timeout: Duration::from_secs(5),
            state_check_interval: Duration::from_secs_f64(e.state_check_ms * 1e-3),
            distributed_clocks: e.distributed_clocks,
            cycle: Duration::from_secs_f64(1.0 / f64::from(rate_hz)),
        })
    }
}

/// The F/T sensors' CAN link from `[hal.can_ft]`.
mod can {
    use super::Args;
    use rt_controller::config::Config;

    #[cfg(feature = "can")]
    pub type Link = (hal::can::socket::SocketCan, hal::can::CanFtConfig);
    #[cfg(not(feature = "can"))]
    pub type Link = std::convert::Infallible;

    /// Opens the CAN interface of `[hal.can_ft]`, if the configuration has one.
    #[cfg(feature = "can")]
    pub fn open(args: &Args, config: &Config) -> anyhow::Result<Option<Link>> {
        use anyhow::Context;
        let Some(e) = &config.hal.can_ft else {
            return Ok(None);
        };
        let cfg = e.can_ft_config(config.params().arm_count);
        let socket = hal::can::socket::SocketCan::open(&e.interface, &cfg.reply_ids())
            .with_context(|| {
                format!(
                    "rt-controller: {}: [hal.can_ft] opening the F/T sensors' CAN interface",
                    args.config.display()
                )
            })?;
        eprintln!(
            "rt-controller: F/T sensors on CAN {:?}, base ids {:#05x?}",
            e.interface,
            cfg.bases()
        );
        Ok(Some((socket, cfg)))
    }

    #[cfg(not(feature = "can"))]
    pub fn open(args: &Args, config: &Config) -> anyhow::Result<Option<Link>> {
        if config.hal.can_ft.is_some() {
            anyhow::bail!(
                "{}: [hal.can_ft] needs an rt-controller built with the `can` feature (SocketCAN): cargo build --release -p rt-controller --features can",
                args.config.display()
            );
        }
        Ok(None)
    }
}
