//! `vservo demo`: the main job, one closed-loop episode of the real processes in real time.
//!
//! It starts `sim-world`, `rt-controller` and `perception` as separate processes in their own
//! iceoryx2 process group, then plays the operator:
//! 1. arm the controller (drives enabled, holding the reference pose on the flat cloth);
//! 2. capture the target: perception caches the features of the current (flat) image;
//! 3. perturb: a PBVS move of each arm inside its task space (`--scenario`, the same seeded
//!    moves as `vservo bench servo`), which drags the pressed cloth into wrinkles or tension;
//! 4. servo with the CNN law until both arms are within tolerance of the target pose and the
//!    cloth is flat, held for `--hold` seconds, or until `--timeout` (with `--full-window`,
//!    always until `--timeout`, the benchmark's way).
//!
//! It prints progress once a second and writes a report folder: `trajectories.svg` (x, y, rz
//! error of each arm over time, the paper's Fig. 7), `ssd.svg` (SSD between target and current
//! image, Fig. 8e), `target.png`, `error_initial.png` and `error_final.png` (|target - current|,
//! Fig. 8c/8d), `summary.json`, and `recording.mcap` (every message of the run and the world's
//! ground truth; Foxglove opens it).
//! The ground truth comes from the world's `SimTruth`, which the controller never reads.
//!
//! With `--backend ethercat` the drives and sensors are on an EtherCAT line instead of the
//! shared-memory bus: the demo makes a network namespace with a veth pair (root and iproute2's
//! `ip` needed; it says in one line why it cannot otherwise), `sim-world --ethercat` emulates
//! the cell's fourteen slaves on one end and `rt-controller` (built with `--features ethercat`)
//! is the SOEM master on the other, both inside the namespace; perception and the demo stay
//! outside (iceoryx2's shared memory is not a network resource). `summary.json` names the
//! backend.

use crate::cli::operator::{Operator, To, command, servo};
use anyhow::{Context, bail};
use clap::Args as ClapArgs;
use ipc_types::node::{self, Svc};
use ipc_types::services::{
    CAMERA_FRAME, CONTROLLER_STATUS, IMAGE_FEATURES, POSE_CORRECTION, ROBOT_STATE, SIM_TRUTH,
};
use ipc_types::{
    CommandKind, ControllerMode, ControllerStatus, FrameHeader, ImageFeatures, Pose,
    PoseCorrection, RobotState, ServoLaw, SimTruth,
};
use serde::Serialize;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use vservo_eval::criterion::{self, HOLD_S, Hold, WINDOW_S, servo_error};
use vservo_eval::perturbation::{self, Scenario};
use vservo_eval::recording::Recorder;
use vservo_eval::stats::{Quantiles, quantiles};
use vservo_eval::{images, plots};

use super::procs::{Managed, bin_dir, binary, model_dir};
use super::{SHIPPED_CONFIG, SHIPPED_MODEL};
use sim_hal::ethercat::netns::{MASTER_IF, SLAVE_IF, VethNetns};

/// Where a process that died has left its output.
const REPORT_LOGS: &str = "its log is in the report folder";

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Seed of the world and of the perturbation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How the cell is perturbed before servoing.
    #[arg(long, value_enum, default_value_t = Scenario::Random)]
    pub scenario: Scenario,
    /// Report folder.
    #[arg(long, default_value = "demo-report")]
    pub out: PathBuf,
    /// Servo time limit, seconds (the paper's Fig. 6 window).
    #[arg(long, default_value_t = WINDOW_S)]
    pub timeout: f64,
    /// Converged means within tolerance for this long, seconds.
    #[arg(long, default_value_t = HOLD_S)]
    pub hold: f64,
    /// Servo for the whole `--timeout` even once converged, as `vservo bench servo` does, so
    /// that the final errors are those at the end of the window and compare with the
    /// benchmark's episode of the same seed (`bench servo --seed 0`: episode i has seed i).
    #[arg(long)]
    pub full_window: bool,
    /// Model folder (default: the shipped model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Directory of the sim-world, rt-controller and perception binaries (default: beside this one).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// The drive bus: the simulator's shared-memory bus, or EtherCAT frames on a veth pair
    /// (needs root; rt-controller built with `--features ethercat`).
    #[arg(long, value_enum, default_value_t = Backend::Sim)]
    pub backend: Backend,
}

/// The drive bus of a demo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    Sim,
    Ethercat,
}

/// The controller's configuration for `backend`: the shipped one, with the EtherCAT master on
/// the veth pair's master end for `ethercat`.
fn controller_config(backend: Backend) -> String {
    match backend {
        Backend::Sim => SHIPPED_CONFIG.to_owned(),
        Backend::Ethercat => {
            SHIPPED_CONFIG.replace("backend = \"sim\"", "backend = \"ethercat\"")
                + &format!("\n[hal.ethercat]\ninterface = \"{MASTER_IF}\"\n")
        }
    }
}

/// Every subscription of the demo, with the newest value of each.
struct Watch {
    truth: node::Subscriber<SimTruth>,
    status: node::Subscriber<ControllerStatus>,
    states: node::Subscriber<RobotState>,
    corrections: node::Subscriber<PoseCorrection>,
    features: node::Subscriber<ImageFeatures>,
    frames: iceoryx2::port::subscriber::Subscriber<Svc, [u8], FrameHeader>,
    last_truth: Option<SimTruth>,
    last_status: Option<ControllerStatus>,
    last_correction: Option<PoseCorrection>,
    frame: Vec<u8>,
    frame_header: Option<FrameHeader>,
    recorder: Recorder,
    last_recorded_frame_ns: u64,
    _services: WatchServices,
}

/// The services the demo's subscriptions belong to.
type WatchServices = (
    node::PubSub<SimTruth>,
    node::PubSub<ControllerStatus>,
    node::PubSub<RobotState>,
    node::PubSub<PoseCorrection>,
    node::PubSub<ImageFeatures>,
    node::FrameService,
);

impl Watch {
    fn open(n: &iceoryx2::prelude::Node<Svc>, recorder: Recorder) -> anyhow::Result<Self> {
        let truth = node::open_pubsub::<SimTruth>(n, &SIM_TRUTH)?;
        let status = node::open_pubsub::<ControllerStatus>(n, &CONTROLLER_STATUS)?;
        let states = node::open_pubsub::<RobotState>(n, &ROBOT_STATE)?;
        let corrections = node::open_pubsub::<PoseCorrection>(n, &POSE_CORRECTION)?;
        let features = node::open_pubsub::<ImageFeatures>(n, &IMAGE_FEATURES)?;
        let frames = node::open_frames(n, &CAMERA_FRAME)?;
        Ok(Self {
            truth: node::subscriber(&truth, &SIM_TRUTH, 1)?,
            status: node::subscriber(&status, &CONTROLLER_STATUS, 1)?,
            states: node::subscriber(
                &states,
                &ROBOT_STATE,
                ipc_types::services::ROBOT_STATE_MAX_BUFFER,
            )?,
            corrections: node::subscriber(&corrections, &POSE_CORRECTION, 1)?,
            features: node::subscriber(&features, &IMAGE_FEATURES, 1)?,
            frames: frames
                .subscriber_builder()
                .buffer_size(1)
                .create()
                .map_err(|e| node::port_error(CAMERA_FRAME.name, &e))?,
            last_truth: None,
            last_status: None,
            last_correction: None,
            frame: Vec::new(),
            frame_header: None,
            recorder,
            last_recorded_frame_ns: 0,
            _services: (truth, status, states, corrections, features, frames),
        })
    }

    /// Reads everything pending; records it. Returns whether a new frame arrived.
    fn poll(&mut self) -> anyhow::Result<bool> {
        if let Some(t) = node::newest(&self.truth, 4)? {
            self.recorder.truth(&t)?;
            self.last_truth = Some(t);
        }
        if let Some(s) = node::newest(&self.status, 4)? {
            self.recorder.status(&s)?;
            self.last_status = Some(s);
        }
        if let Some(c) = node::newest(&self.corrections, 4)? {
            self.recorder.correction(&c)?;
            self.last_correction = Some(c);
        }
        if let Some(f) = node::newest(&self.features, 4)? {
            self.recorder.features(&f)?;
        }
        while let Some(s) = self
            .states
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving robot state: {e:?}"))?
        {
            self.recorder.robot_state(s.payload())?;
        }
        let mut new_frame = false;
        while let Some(f) = self
            .frames
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving a frame: {e:?}"))?
        {
            let h = *f.user_header();
            self.frame.clear();
            self.frame.extend_from_slice(f.payload());
            self.frame_header = Some(h);
            new_frame = true;
        }
        if new_frame && let Some(h) = self.frame_header {
            // Frames at 5 Hz keep the recording small; every other message is recorded.
            if h.stamp_ns >= self.last_recorded_frame_ns + 200_000_000 {
                self.recorder.image(&h, &self.frame)?;
                self.last_recorded_frame_ns = h.stamp_ns;
            }
        }
        Ok(new_frame)
    }

    fn mode(&self) -> Option<ControllerMode> {
        self.last_status
            .and_then(|s| ControllerMode::from_code(s.mode))
    }
}

#[derive(Debug, Serialize)]
struct ArmSummary {
    initial_error: [f64; 3],
    final_error: [f64; 3],
    /// The perturbation: the pad's move on the table, `[dx mm, dy mm, drz deg]`, cell frame.
    pad_move_cell: [f64; 3],
}

#[derive(Debug, Serialize)]
struct Summary {
    seed: u64,
    /// The drive bus: `sim` (shared memory) or `ethercat` (frames on a veth pair).
    backend: Backend,
    converged: bool,
    time_to_converge_s: Option<f64>,
    servo_time_s: f64,
    /// Whether servoing went on to the timeout after converging (`--full-window`).
    full_window: bool,
    /// Of `servo_time_s`, the time the controller reported Holding: its corrections were stale
    /// (older than `timeouts.stale_correction_ms` from their image) or refused, so the arms held.
    /// Near the whole window when perception is starved of CPU.
    holding_s: f64,
    /// Over the servo phase's valid corrections the demo saw: perception's inference time, and
    /// each correction's age when perception published it (image capture to publication, on
    /// the bus clock), against the controller's `timeouts.stale_correction_ms`.
    inference_ms: Quantiles,
    correction_age_ms: Quantiles,
    error_units: &'static str,
    arms: [ArmSummary; 2],
    max_height_mm_initial: f64,
    max_height_mm_final: f64,
    ssd_initial: f64,
    ssd_final: f64,
    corrections_received: u64,
    controller_overruns: u64,
    fault_bits: u32,
    model: String,
}

/// Waits, polling every millisecond, until `cond` holds.
fn wait_for(
    watch: &mut Watch,
    procs: &mut [&mut Managed],
    timeout: Duration,
    what: &str,
    mut cond: impl FnMut(&Watch) -> bool,
) -> anyhow::Result<()> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        watch.poll()?;
        if cond(watch) {
            return Ok(());
        }
        for p in procs.iter_mut() {
            p.check_alive().context(REPORT_LOGS)?;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    bail!("timed out after {timeout:?} waiting for {what}")
}

/// Lets the cell settle for `d` while recording and watching the processes.
fn settle(watch: &mut Watch, procs: &mut [&mut Managed], d: Duration) -> anyhow::Result<()> {
    let until = Instant::now() + d;
    wait_for(watch, procs, d + Duration::from_secs(1), "settling", |_| {
        Instant::now() >= until
    })
}

/// Runs the demo.
///
/// # Errors
/// When a process cannot be started, dies, or refuses a command.
pub fn run(args: Args) -> anyhow::Result<()> {
    for (name, v) in [("--timeout", args.timeout), ("--hold", args.hold)] {
        if !(v > 0.0 && v.is_finite()) {
            bail!("{name}: {v} is not a duration; expected seconds > 0");
        }
    }
    let dir = bin_dir(args.bin_dir.as_deref())?;
    let model = model_dir(args.model.as_deref(), SHIPPED_MODEL)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let netns = match args.backend {
        Backend::Sim => None,
        Backend::Ethercat => Some(VethNetns::create("demo").map_err(|why| {
            anyhow::anyhow!(
                "vservo demo --backend ethercat needs a network namespace with a veth pair, which cannot be made here: {why} (run as root with iproute2)"
            )
        })?),
    };
    let config_path = args.out.join("controller.toml");
    std::fs::write(&config_path, controller_config(args.backend))?;

    let prefix = format!("vservo_demo_{}", std::process::id());
    let config = node::config(Some(&prefix))?;
    let n = node::create_node("vservo-demo", &config)?;
    let recorder = Recorder::create(&args.out.join("recording.mcap"))?;
    let mut watch = Watch::open(&n, recorder)?;
    let mut operator = Operator::open(&n)?;

    let seed = args.seed.to_string();
    let config_arg = config_path.to_string_lossy().into_owned();
    let model_arg = model.to_string_lossy().into_owned();
    // Inside the namespace for EtherCAT, beside the demo otherwise.
    let spawn = |exe: &std::path::Path, a: &[&str], log: &std::path::Path| match &netns {
        Some(ns) => Managed::spawn_in_netns(ns.name(), exe, a, log),
        None => Managed::spawn(exe, a, log),
    };
    let mut world_args = vec!["--prefix", prefix.as_str(), "--seed", seed.as_str()];
    if netns.is_some() {
        world_args.extend(["--ethercat", SLAVE_IF]);
    }
    let mut world = spawn(
        &binary(&dir, "sim-world")?,
        &world_args,
        &args.out.join("sim-world.log"),
    )?;
    // The cell first: a controller that starts against a silent bus faults, as it should.
    wait_for(
        &mut watch,
        &mut [&mut world],
        Duration::from_secs(30),
        "the simulated world",
        |w| w.last_truth.is_some() && w.frame_header.is_some(),
    )?;
    let mut controller = spawn(
        &binary(&dir, "rt-controller")?,
        &[
            "--config",
            &config_arg,
            "--prefix",
            &prefix,
            "--json",
            &args.out.join("controller.json").to_string_lossy(),
        ],
        &args.out.join("rt-controller.log"),
    )?;
    let mut perception = Managed::spawn(
        &binary(&dir, "perception")?,
        &["run", "--prefix", &prefix, "--model", &model_arg],
        &args.out.join("perception.log"),
    )?;
    println!(
        "vservo demo: sim-world, rt-controller and perception started (process group '{prefix}', seed {}, {} bus)",
        args.seed,
        match args.backend {
            Backend::Sim => "the simulator's shared-memory",
            Backend::Ethercat => "an EtherCAT",
        }
    );

    macro_rules! procs {
        () => {
            &mut [&mut world, &mut controller, &mut perception]
        };
    }
    wait_for(
        &mut watch,
        procs!(),
        Duration::from_secs(30),
        "the controller's status",
        |w| w.last_status.is_some(),
    )?;
    operator.must(To::Controller, command(CommandKind::Arm))?;
    // Servo is refused until the drives report enabled: retry until accepted.
    wait_for(
        &mut watch,
        procs!(),
        Duration::from_secs(5),
        "the drives to enable",
        |w| w.mode() == Some(ControllerMode::Enabled),
    )?;
    settle(&mut watch, procs!(), Duration::from_millis(1000))?;

    // 2. Target: the flat cloth at the reference pose.
    operator.must(To::Perception, command(CommandKind::CaptureTarget))?;
    let target_truth = watch.last_truth.context("no truth")?;
    let target_frame = watch.frame.clone();
    let (width, height) = watch
        .frame_header
        .map(|h| (h.width, h.height))
        .context("no frame")?;
    images::write_gray(&args.out.join("target.png"), width, height, &target_frame)?;
    println!(
        "vservo demo: target captured (max cloth height {:.2} mm)",
        target_truth.max_height_m * 1e3
    );

    // 3. Perturb with PBVS to a seeded pose inside the task space, as the benchmark does.
    let perturbation = perturbation::perturbation(args.scenario, args.seed);
    let goals = perturbation::perturbed_goals(&target_truth.flange_pose_base, &perturbation);
    retry_until_accepted(&mut operator, &mut watch, servo(ServoLaw::Pbvs, goals))?;
    println!(
        "vservo demo: moving pad A by ({:+.2} mm, {:+.2} mm, {:+.2} deg), B by ({:+.2} mm, {:+.2} mm, {:+.2} deg)",
        perturbation[0][0],
        perturbation[0][1],
        perturbation[0][2],
        perturbation[1][0],
        perturbation[1][1],
        perturbation[1][2]
    );
    let perturb_result = wait_for(
        &mut watch,
        procs!(),
        Duration::from_secs(15),
        "the perturbation",
        |w| {
            w.last_truth.is_some_and(|t| {
                (0..2).all(|a| {
                    let e = servo_error(&t.flange_pose_base[a], &goals[a]);
                    e[0].abs() < 0.2 && e[1].abs() < 0.2 && e[2].abs() < 0.2
                })
            })
        },
    );
    if let Err(e) = perturb_result {
        println!("vservo demo: perturbation not completed ({e}); servoing from where the arms are");
    }
    operator.must(To::Controller, command(CommandKind::Stop))?;
    settle(&mut watch, procs!(), Duration::from_millis(300))?;
    let initial_truth = watch.last_truth.context("no truth")?;
    let initial_frame = watch.frame.clone();
    let initial_errors: [[f64; 3]; 2] = core::array::from_fn(|a| {
        servo_error(
            &initial_truth.flange_pose_base[a],
            &target_truth.flange_pose_base[a],
        )
    });

    // 4. Servo with the CNN.
    retry_until_accepted(
        &mut operator,
        &mut watch,
        servo(ServoLaw::Cnn, [Pose::default(); 2]),
    )?;
    let servo_start_ns = initial_truth.stamp_ns;
    let t_start = Instant::now();
    let mut traj: [[Vec<(f64, f64)>; 3]; 2] = Default::default();
    let mut ssd_curve: Vec<(f64, f64)> = Vec::new();
    let mut next_print = t_start + Duration::from_secs(1);
    let mut hold = Hold::new(args.hold);
    let mut last_truth_seq = 0;
    let ssd_initial = images::ssd(&target_frame, &initial_frame);
    let mut ssd_now = ssd_initial;
    let mut holding_s = 0.0;
    let mut last_poll = Instant::now();
    let mut last_correction_seq = watch.last_correction.map(|c| c.seq);
    let (mut inference_ms, mut correction_age_ms) = (Vec::new(), Vec::new());
    while t_start.elapsed().as_secs_f64() < args.timeout {
        let new_frame = watch.poll()?;
        let now = Instant::now();
        if watch.mode() == Some(ControllerMode::Holding) {
            holding_s += (now - last_poll).as_secs_f64();
        }
        last_poll = now;
        if let Some(c) = watch.last_correction
            && Some(c.seq) != last_correction_seq
        {
            last_correction_seq = Some(c.seq);
            if c.valid != 0 {
                inference_ms.push(c.inference_ns as f64 * 1e-6);
                correction_age_ms
                    .push(c.publish_stamp_ns.saturating_sub(c.image_stamp_ns) as f64 * 1e-6);
            }
        }
        if new_frame && watch.frame.len() == target_frame.len() {
            ssd_now = images::ssd(&target_frame, &watch.frame);
            if let Some(h) = watch.frame_header {
                ssd_curve.push((
                    h.stamp_ns.saturating_sub(servo_start_ns) as f64 * 1e-9,
                    ssd_now,
                ));
            }
        }
        if let Some(t) = watch.last_truth
            && t.seq != last_truth_seq
        {
            last_truth_seq = t.seq;
            let ts = t.stamp_ns.saturating_sub(servo_start_ns) as f64 * 1e-9;
            let e: [[f64; 3]; 2] = core::array::from_fn(|a| {
                servo_error(&t.flange_pose_base[a], &target_truth.flange_pose_base[a])
            });
            for a in 0..2 {
                for k in 0..3 {
                    traj[a][k].push((ts, e[a][k]));
                }
            }
            let (mm, deg): (Vec<f64>, Vec<f64>) = e.iter().map(criterion::distance).unzip();
            let converged_before = hold.converged_at_s().is_some();
            hold.sample(ts, criterion::all_within(&mm, &deg, t.max_height_m * 1e3));
            if !converged_before && hold.converged_at_s().is_some() && !args.full_window {
                break;
            }
        }
        if Instant::now() >= next_print {
            next_print += Duration::from_secs(1);
            for p in procs!().iter_mut() {
                p.check_alive().context(REPORT_LOGS)?;
            }
            print_progress(
                &watch,
                &target_truth,
                t_start.elapsed().as_secs_f64(),
                ssd_now,
            );
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let servo_time_s = t_start.elapsed().as_secs_f64();
    let final_truth = watch.last_truth.context("no truth")?;
    let final_frame = watch.frame.clone();
    print_progress(&watch, &target_truth, servo_time_s, ssd_now);
    operator.must(To::Controller, command(CommandKind::Stop))?;
    let status = watch.last_status.context("no status")?;

    // The report.
    let final_errors: [[f64; 3]; 2] = core::array::from_fn(|a| {
        servo_error(
            &final_truth.flange_pose_base[a],
            &target_truth.flange_pose_base[a],
        )
    });
    images::write_gray(
        &args.out.join("error_initial.png"),
        width,
        height,
        &images::abs_diff(&target_frame, &initial_frame),
    )?;
    images::write_gray(
        &args.out.join("error_final.png"),
        width,
        height,
        &images::abs_diff(&target_frame, &final_frame),
    )?;
    let axis = ["x error (mm)", "y error (mm)", "rz error (deg)"];
    let panels: Vec<plots::Panel> = (0..3)
        .map(|k| plots::Panel {
            y_label: axis[k].into(),
            series: vec![
                plots::Series {
                    label: "arm A".into(),
                    points: traj[0][k].clone(),
                },
                plots::Series {
                    label: "arm B".into(),
                    points: traj[1][k].clone(),
                },
            ],
        })
        .collect();
    plots::stacked(
        &args.out.join("trajectories.svg"),
        "Error to the target pose while servoing",
        "time (s)",
        &panels,
    )?;
    plots::stacked(
        &args.out.join("ssd.svg"),
        "SSD between target and current image",
        "time (s)",
        &[plots::Panel {
            y_label: "SSD per pixel".into(),
            series: vec![plots::Series {
                label: "SSD".into(),
                points: ssd_curve,
            }],
        }],
    )?;
    let summary = Summary {
        seed: args.seed,
        backend: args.backend,
        converged: hold.converged_at_s().is_some(),
        time_to_converge_s: hold.converged_at_s(),
        servo_time_s,
        full_window: args.full_window,
        holding_s,
        inference_ms: quantiles(inference_ms),
        correction_age_ms: quantiles(correction_age_ms),
        error_units: "[x mm, y mm, rz deg], target minus current, each arm's base frame",
        arms: core::array::from_fn(|a| ArmSummary {
            initial_error: initial_errors[a],
            final_error: final_errors[a],
            pad_move_cell: perturbation[a],
        }),
        max_height_mm_initial: initial_truth.max_height_m * 1e3,
        max_height_mm_final: final_truth.max_height_m * 1e3,
        ssd_initial,
        ssd_final: ssd_now,
        corrections_received: status.corrections_received,
        controller_overruns: status.overruns,
        fault_bits: status.fault_bits,
        model: model.display().to_string(),
    };
    std::fs::write(
        args.out.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )?;
    let _ = operator.send(To::Controller, command(CommandKind::Disarm));
    let _ = operator.send(To::Controller, command(CommandKind::Shutdown));
    drop((world, controller, perception));
    // The namespace goes once the processes inside it have stopped.
    drop(netns);
    watch.recorder.finish()?;
    match hold.converged_at_s() {
        Some(t) if args.full_window => println!(
            "vservo demo: converged after {t:.2} s, servoed to {servo_time_s:.1} s (final errors A {:?}, B {:?}); report in {}",
            final_errors[0].map(|v| (v * 100.0).round() / 100.0),
            final_errors[1].map(|v| (v * 100.0).round() / 100.0),
            args.out.display()
        ),
        Some(t) => println!(
            "vservo demo: converged after {t:.2} s; report in {}",
            args.out.display()
        ),
        None => println!(
            "vservo demo: not converged within {:.1} s (final errors A {:?}, B {:?}); report in {}",
            args.timeout,
            final_errors[0].map(|v| (v * 100.0).round() / 100.0),
            final_errors[1].map(|v| (v * 100.0).round() / 100.0),
            args.out.display()
        ),
    }
    if holding_s >= 0.1 * servo_time_s {
        println!(
            "vservo demo: the controller held the arms for {holding_s:.1} of the {servo_time_s:.1} s (stale or refused corrections; inference median {:.1} ms, correction age at publication median {:.1} / p95 {:.1} ms)",
            summary.inference_ms.median,
            summary.correction_age_ms.median,
            summary.correction_age_ms.p95
        );
    }
    Ok(())
}

/// Sends `cmd` to the controller until it is accepted (a servo command is refused while the
/// drives are still coming up), for up to 5 s.
fn retry_until_accepted(
    operator: &mut Operator,
    watch: &mut Watch,
    cmd: ipc_types::OperatorCommand,
) -> anyhow::Result<()> {
    let start = Instant::now();
    loop {
        match operator.must(To::Controller, cmd) {
            Ok(_) => return Ok(()),
            Err(e) if start.elapsed() > Duration::from_secs(5) => return Err(e),
            Err(_) => {
                watch.poll()?;
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
}

fn print_progress(watch: &Watch, target: &SimTruth, t: f64, ssd: f64) {
    let Some(truth) = watch.last_truth else {
        return;
    };
    let e: [[f64; 3]; 2] = core::array::from_fn(|a| {
        servo_error(&truth.flange_pose_base[a], &target.flange_pose_base[a])
    });
    let mode = watch.mode().map_or("?", |m| m.name());
    let corrections = watch.last_status.map_or(0, |s| s.corrections_received);
    println!(
        "t={t:>4.1}s {mode:<8} A: x {:+6.2} y {:+6.2} mm rz {:+6.2} deg | B: x {:+6.2} y {:+6.2} mm rz {:+6.2} deg | SSD {ssd:7.1} | cloth max {:4.2} mm | corrections {corrections}",
        e[0][0],
        e[0][1],
        e[0][2],
        e[1][0],
        e[1][1],
        e[1][2],
        truth.max_height_m * 1e3
    );
}
