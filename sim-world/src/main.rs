//! `sim-world`: the simulated fabric cell (two arms, or arm A alone with `--arms 1`) as its own
//! process, paced by the wall clock.
//!
//! It is the other side of the controller's sim bus: every period it takes the newest
//! `BusOutputs`, steps the world (drives, fabric, F/T sensors) by one period, and publishes
//! the `BusInputs` the devices report. At 60 fps of simulated time it renders the camera on a
//! render thread (never in the stepping loop) straight into a loaned shared-memory frame, and
//! at 100 Hz it publishes the ground truth (`SimTruth`) that only a simulator has.
//!
//! With `--ethercat IFACE` the controller's side is an EtherCAT segment instead: the cell's
//! slaves are emulated (`sim_hal::ethercat`) on a raw socket on IFACE, answering a real
//! master's frames (rt-controller with `hal.backend = "ethercat"`, SOEM), and the world takes
//! the outputs the master wrote and puts its inputs into the slaves' TxPDOs every period.
//!
//! SIGUSR1 toggles a camera freeze (the last frame repeated, header and all): a fault drill.
//!
//! Stamps are `CLOCK_MONOTONIC` nanoseconds read when the inputs are sampled, as a real drive
//! bus and a real camera driver stamp theirs, so the controller's, perception's and the
//! world's stamps share one clock. When the process was descheduled and the pacer skipped
//! periods, the world simulates them at the next tick (up to ten), because a real plant keeps
//! moving while its simulator waits for a CPU; the exit line reports how many.

use anyhow::{Context, bail};
use clap::Parser;
use hal::ethercat::Scaling;
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::node;
use ipc_types::services::{CAMERA_FRAME, SIM_BUS_INPUTS, SIM_BUS_OUTPUTS, SIM_TRUTH};
use ipc_types::{FrameHeader, SimTruth};
use sim_hal::camera::{Camera, CameraParams};
use sim_hal::cloth::{Cloth, PadPose};
use sim_hal::ethercat::socket::RawSocket;
use sim_hal::ethercat::{Segment, SharedSegment, lock, serve};
use sim_hal::pacing::Pacer;
use sim_hal::world::{World, WorldConfig};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    name = "sim-world",
    version,
    about = "The simulated vservo cell, paced in real time"
)]
struct Args {
    /// iceoryx2 prefix of the process group.
    #[arg(long)]
    prefix: Option<String>,
    /// Seed of the fabric and the sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Arms of the cell: 2 (the dual-arm cell) or 1 (arm A alone); match the controller's
    /// `[[arms]]` tables (its outputs are refused otherwise).
    #[arg(long, default_value_t = 2)]
    arms: usize,
    /// Control period of the world, Hz (match the controller's rate).
    #[arg(long, default_value_t = 1000)]
    rate_hz: u32,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration: Option<f64>,
    /// Cycles without outputs before a drive's watchdog faults it.
    #[arg(long, default_value_t = 100)]
    watchdog_cycles: u32,
    /// Serve the cell as an EtherCAT segment on this interface (a raw socket: needs
    /// CAP_NET_RAW) instead of the iceoryx2 sim bus.
    #[arg(long, value_name = "IFACE")]
    ethercat: Option<String>,
}

/// Where the controller's outputs come from and its inputs go.
enum ControllerSide {
    SimBus {
        outputs_rx: node::Subscriber<BusOutputs>,
        inputs_tx: node::Publisher<BusInputs>,
        _services: (node::PubSub<BusOutputs>, node::PubSub<BusInputs>),
    },
    Ethercat {
        segment: SharedSegment,
        server: std::thread::JoinHandle<anyhow::Result<u64>>,
        /// Set when the stepping loop ends: the server stops with it.
        halt: Arc<AtomicBool>,
        epoch: std::time::Instant,
    },
}

/// Starts the EtherCAT segment's frame server on `iface`, at a real-time priority above the
/// stepping loop's when permitted (a real slave answers in hardware).
fn start_ethercat(iface: &str, arms: usize) -> anyhow::Result<ControllerSide> {
    let socket = RawSocket::open(iface)?;
    let halt = Arc::new(AtomicBool::new(false));
    let server_halt = Arc::clone(&halt);
    let segment: SharedSegment = Arc::new(Mutex::new(Segment::cell_of(arms, Scaling::default())));
    let epoch = std::time::Instant::now();
    let shared = Arc::clone(&segment);
    let server = std::thread::Builder::new()
        .name("ethercat".into())
        .spawn(move || {
            let param = libc::sched_param { sched_priority: 75 };
            // SAFETY: a valid sched_param for the calling thread.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
                eprintln!(
                    "sim-world: EtherCAT server without SCHED_FIFO: {}",
                    std::io::Error::last_os_error()
                );
            }
            serve(&socket, &shared, epoch, &server_halt).context("answering EtherCAT frames")
        })
        .context("starting the EtherCAT server thread")?;
    eprintln!(
        "sim-world: EtherCAT segment of {} slaves on {iface}",
        lock(&segment).slaves().len()
    );
    Ok(ControllerSide::Ethercat {
        segment,
        server,
        halt,
        epoch,
    })
}

/// Skipped periods simulated at the next tick, at most.
const MAX_CATCH_UP: u64 = 10;

/// Fault injection: while set, the camera repeats its last frame, header and all.
static FROZEN: AtomicBool = AtomicBool::new(false);

extern "C" fn on_freeze(_: libc::c_int) {
    FROZEN.fetch_xor(true, Ordering::SeqCst);
}

/// What the render thread needs for one frame: a copy of the fabric and the pads.
struct RenderJob {
    cloth: Cloth,
    /// The pads of the cell's arms: `pads[..arms]`.
    pads: [PadPose; 2],
    arms: usize,
    seq: u64,
    stamp_ns: u64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if !(125..=4000).contains(&args.rate_hz) {
        bail!("--rate-hz: {} is outside 125..=4000 Hz", args.rate_hz);
    }
    if !(1..=ipc_types::MAX_ARMS).contains(&args.arms) {
        bail!(
            "--arms: {} arms; expected 1 (arm A alone) ..= {} (the dual-arm cell)",
            args.arms,
            ipc_types::MAX_ARMS
        );
    }
    let stop = ipc_types::node::install_stop_handlers();
    let freeze: extern "C" fn(libc::c_int) = on_freeze;
    // SAFETY: the handler only flips an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGUSR1, freeze as libc::sighandler_t);
    }

    let period_ns = 1_000_000_000 / u64::from(args.rate_hz);
    let cfg = WorldConfig {
        period_ns,
        seed: args.seed,
        watchdog_cycles: args.watchdog_cycles,
        arms: args.arms,
        ..WorldConfig::default()
    };
    let mut world = World::new(cfg).context("building the simulated world")?;
    let camera = Camera::new(CameraParams::default()).context("building the simulated camera")?;

    let config = node::config(args.prefix.as_deref())?;
    let n = node::create_node("vservo-sim-world", &config)?;
    let truth_service = node::open_pubsub::<SimTruth>(&n, &SIM_TRUTH)?;
    let truth_tx = node::publisher(&truth_service, &SIM_TRUTH)?;
    let side = match &args.ethercat {
        Some(iface) => start_ethercat(iface, world.arm_count())?,
        None => {
            let outputs_service = node::open_pubsub::<BusOutputs>(&n, &SIM_BUS_OUTPUTS)?;
            let inputs_service = node::open_pubsub::<BusInputs>(&n, &SIM_BUS_INPUTS)?;
            ControllerSide::SimBus {
                outputs_rx: node::subscriber(&outputs_service, &SIM_BUS_OUTPUTS, 1)?,
                inputs_tx: node::publisher(&inputs_service, &SIM_BUS_INPUTS)?,
                _services: (outputs_service, inputs_service),
            }
        }
    };

    // Three fabric copies circulate between the stepping loop and the render thread (which
    // keeps the last one shown, for a frozen camera), so a frame costs a copy of the fabric
    // into an existing buffer, never an allocation, and the frame itself no copy at all.
    let (job_tx, job_rx) = mpsc::sync_channel::<RenderJob>(3);
    let (free_tx, free_rx) = mpsc::sync_channel::<RenderJob>(3);
    for _ in 0..3 {
        let mut job = RenderJob {
            cloth: world.contact().clone(),
            pads: [PadPose::lifted_at([0.0; 2], 0.0, 1.0); 2],
            arms: world.arm_count(),
            seq: 0,
            stamp_ns: 0,
        };
        job.pads[..job.arms].copy_from_slice(world.pads());
        free_tx.send(job).context("seeding the render pool")?;
    }
    let prefix = args.prefix.clone();
    let renderer = std::thread::Builder::new()
        .name("render".into())
        .spawn(move || render_loop(camera, prefix, job_rx, free_tx))
        .context("starting the render thread")?;

    // The plant must keep its pace on a busy machine: real-time priority when permitted,
    // below the controller's (config/sim.toml: 80), and said when not.
    let param = libc::sched_param { sched_priority: 70 };
    // SAFETY: a valid sched_param for the calling thread; the render thread, started above,
    // keeps the normal policy.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        eprintln!("sim-world: stepping thread at SCHED_FIFO priority 70");
    } else {
        eprintln!(
            "sim-world: SCHED_FIFO priority 70 not applied: {} (needs CAP_SYS_NICE or an rtprio limit)",
            std::io::Error::last_os_error()
        );
    }
    let mut pacer = Pacer::new(Duration::from_nanos(period_ns));
    let mut inputs = BusInputs::new(0, 0);
    let mut dropped_frames = 0u64;
    let mut truth_seq = 0u64;
    let mut step_ns_total = 0u64;
    let mut caught_up = 0u64;
    let mut lost = LostSamples::default();
    let truth_every = u64::from((args.rate_hz / 100).max(1));
    let end = args
        .duration
        .map(|d| std::time::Instant::now() + Duration::from_secs_f64(d));
    eprintln!(
        "sim-world: {} arm(s) at {} Hz, seed {}",
        world.arm_count(),
        args.rate_hz,
        args.seed
    );
    let mut said_refused = false;

    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| std::time::Instant::now() < e) {
        let tick = pacer.wait();
        // A world no master can reach is no plant: stop, and say why at exit.
        if let ControllerSide::Ethercat { server, .. } = &side
            && server.is_finished()
        {
            eprintln!("sim-world: the EtherCAT server stopped; stopping the world");
            break;
        }
        let outputs = match &side {
            ControllerSide::SimBus { outputs_rx, .. } => node::newest(outputs_rx, 4)?,
            ControllerSide::Ethercat { segment, epoch, .. } => {
                lock(segment).take_outputs(epoch.elapsed().as_nanos() as u64)
            }
        };
        // The plant does not pause while its simulator is descheduled: periods the pacer had
        // to skip are simulated now, bounded so a starved machine cannot spiral.
        let steps = 1 + tick.skipped.min(MAX_CATCH_UP);
        caught_up += steps - 1;
        let t_step = std::time::Instant::now();
        for _ in 0..steps {
            world.step(outputs.as_ref());
        }
        if !said_refused && world.refused_outputs() > 0 {
            said_refused = true;
            eprintln!(
                "sim-world: the controller's outputs name {} arm(s), this world has {} (--arms): they are not applied",
                outputs.map_or(0, |o| o.arm_count),
                world.arm_count()
            );
        }
        step_ns_total += t_step.elapsed().as_nanos() as u64;
        let stamp_ns = hal::monotonic_ns();
        world.sample(&mut inputs);
        inputs.stamp_ns = stamp_ns;
        match &side {
            // A lost frame, as on a fieldbus: the controller's loss budget judges a run of them.
            ControllerSide::SimBus { inputs_tx, .. } => {
                if let Err(e) = node::publish(inputs_tx, &inputs) {
                    lost.record("sim-bus inputs", e);
                }
            }
            ControllerSide::Ethercat { segment, epoch, .. } => {
                let mut s = lock(segment);
                s.set_inputs(&inputs);
                s.tick(epoch.elapsed().as_nanos() as u64);
            }
        }

        if let Some(tick) = world.take_camera_tick() {
            match free_rx.try_recv() {
                Ok(mut job) => {
                    job.cloth.clone_from(world.contact());
                    job.pads[..job.arms].copy_from_slice(world.pads());
                    job.seq = tick.seq;
                    job.stamp_ns = stamp_ns;
                    if job_tx.send(job).is_err() {
                        bail!("the render thread stopped");
                    }
                }
                Err(_) => dropped_frames += 1,
            }
        }
        if world.cycle() % truth_every == 0 {
            truth_seq += 1;
            let mut truth = SimTruth::new(truth_seq, stamp_ns);
            for &arm in world.arms() {
                let a = arm.index();
                truth.flange_pose_base[a] = world.flange_pose_base(arm);
                truth.pad_force_cell_n[a] = world.contact().pad_force_cell(a);
            }
            truth.max_height_m = world.contact().max_height_m();
            if let Err(e) = node::publish(&truth_tx, &truth) {
                lost.record("truth", e);
            }
        }
    }
    drop(job_tx);
    let rendered = renderer
        .join()
        .map_err(|_| anyhow::anyhow!("the render thread panicked"))??;
    eprintln!(
        "sim-world: stopped at {:.3} s simulated, {} overruns, {} periods skipped ({caught_up} of them caught up), {rendered} frames rendered, {dropped_frames} dropped, mean step {:.0} us",
        world.time_ns() as f64 * 1e-9,
        pacer.overruns(),
        pacer.skipped(),
        step_ns_total as f64 / world.cycle().max(1) as f64 / 1e3
    );
    if lost.count > 0 {
        eprintln!("sim-world: {} samples could not be published", lost.count);
    }
    if let ControllerSide::Ethercat {
        segment,
        server,
        halt,
        ..
    } = side
    {
        halt.store(true, Ordering::Relaxed);
        let answered = server
            .join()
            .map_err(|_| anyhow::anyhow!("the EtherCAT server panicked"))??;
        let st = lock(&segment).stats();
        eprintln!(
            "sim-world: EtherCAT: {answered} frames answered, {} datagrams, {} unsupported, {} SM watchdog expiries",
            st.datagrams, st.unsupported, st.watchdog_expiries
        );
    }
    drop(n);
    Ok(())
}

/// Samples that could not be published: counted, the first and every thousandth said.
#[derive(Default)]
struct LostSamples {
    count: u64,
}

impl LostSamples {
    fn record(&mut self, what: &str, e: impl std::fmt::Display) {
        self.count += 1;
        if self.count % 1000 == 1 {
            eprintln!(
                "sim-world: a {what} sample was lost ({} so far): {e}",
                self.count
            );
        }
    }
}

/// Renders each job straight into a loaned frame sample and publishes it.
fn render_loop(
    mut camera: Camera,
    prefix: Option<String>,
    jobs: mpsc::Receiver<RenderJob>,
    free: mpsc::SyncSender<RenderJob>,
) -> anyhow::Result<u64> {
    let config = node::config(prefix.as_deref())?;
    let n = node::create_node("vservo-sim-camera", &config)?;
    let service = node::open_frames(&n, &CAMERA_FRAME)?;
    let (w, h) = (camera.params().width_px, camera.params().height_px);
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(w * h)
        .create()
        .map_err(|e| node::port_error(CAMERA_FRAME.name, &e))?;
    let mut rendered = 0u64;
    let mut failed = LostSamples::default();
    // The job of the last frame published: a frozen camera renders it again (the renderer is
    // deterministic for a state and a frame index), so no frame is ever kept or copied.
    let mut last: Option<RenderJob> = None;
    while let Ok(job) = jobs.recv() {
        let frozen = FROZEN.load(Ordering::Relaxed) && last.is_some();
        let shown = if frozen { last.as_ref() } else { Some(&job) };
        // A camera that cannot deliver a frame drops it; the plant goes on stepping (the
        // stepping loop never waits on this thread).
        if let Some(shown) = shown {
            match render_one(&publisher, &mut camera, shown) {
                Ok(()) => rendered += u64::from(!frozen),
                Err(e) => failed.record("camera frame", e),
            }
        }
        let back = if frozen {
            job
        } else {
            match last.replace(job) {
                Some(previous) => previous,
                None => continue,
            }
        };
        if free.send(back).is_err() {
            break;
        }
    }
    if failed.count > 0 {
        eprintln!(
            "sim-world: {} camera frames could not be published",
            failed.count
        );
    }
    Ok(rendered)
}

/// Renders `job` straight into a loaned sample (no buffer of its own, no copy) and publishes
/// it.
fn render_one(
    publisher: &iceoryx2::port::publisher::Publisher<node::Svc, [u8], FrameHeader>,
    camera: &mut Camera,
    job: &RenderJob,
) -> anyhow::Result<()> {
    let (w, h) = (camera.params().width_px, camera.params().height_px);
    let mut sample = publisher
        .loan_slice_uninit(w * h)
        .map_err(|e| anyhow::anyhow!("loaning a frame: {e:?}"))?;
    *sample.user_header_mut() = FrameHeader::mono8(w as u32, h as u32, job.seq, job.stamp_ns);
    camera.render_uninit(
        &job.cloth,
        &job.pads[..job.arms],
        job.seq,
        sample.payload_mut(),
    );
    // SAFETY: the payload is `w * h` bytes, `Camera::pixel_count`, and `render_uninit` wrote
    // every one of them.
    let sample = unsafe { sample.assume_init() };
    sample
        .send()
        .map_err(|e| anyhow::anyhow!("sending a frame: {e:?}"))?;
    Ok(())
}
