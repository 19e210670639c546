//! `vservo bench latency`: a camera frame's way to the drive, stage by stage, on the real
//! processes.
//!
//! It starts `sim-world`, `rt-controller` and `perception` (the shipped model on one thread),
//! arms the controller, captures the target and servos with the CNN for `--seconds`, then stops
//! the controller and perception, whose exit summaries carry the stages: perception measures,
//! per valid correction, the frame's capture stamp to its taking the frame, the preprocessing,
//! the network, and the publication; the controller, per applied correction, the publication to
//! the cycle that applied it and the capture to that cycle (the whole way). Every stamp is
//! `CLOCK_MONOTONIC`, the one clock of the three processes.

use super::operator::{Operator, To, command, servo};
use super::procs::{Managed, bin_dir, binary, model_dir, truth_subscriber, wait_for_world};
use super::{SHIPPED_CONFIG, SHIPPED_MODEL};
use anyhow::{Context, bail};
use clap::Parser;
use ipc_types::node;
use ipc_types::{CommandKind, Pose, ServoLaw};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// One camera period at 60 fps, us: the goal for the whole way's p99.
const GOAL_US: f64 = 1e6 / 60.0;

#[derive(Debug, Parser)]
pub struct Args {
    /// Seconds of CNN servoing measured.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Model folder (default: the shipped model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// perception's network threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// perception's network runtime: `tract` (shipped) or `onnxruntime` (binaries built with the
    /// `onnxruntime` feature; its library as perception looks for it, or
    /// `--onnxruntime-library`).
    #[arg(long, default_value = "tract")]
    pub runtime: String,
    /// onnxruntime's shared library, passed to perception.
    #[arg(long)]
    pub onnxruntime_library: Option<PathBuf>,
    /// Directory of the sim-world, rt-controller and perception binaries (default: beside this one).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Write the result as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One stage's quantiles, us.
#[derive(Debug, Clone, Copy, Serialize)]
struct Stage {
    p50_us: f64,
    p99_us: f64,
    max_us: f64,
}

#[derive(Debug, Serialize)]
struct Stages {
    camera_to_perception: Stage,
    preprocessing: Stage,
    inference: Stage,
    publish: Stage,
    controller_pickup: Stage,
    /// The whole way: the frame's capture to the cycle that applied its correction.
    capture_to_applied: Stage,
}

impl Stages {
    fn rows(&self) -> [(&'static str, &Stage); 6] {
        [
            ("camera -> perception", &self.camera_to_perception),
            ("preprocessing", &self.preprocessing),
            ("inference", &self.inference),
            ("publish", &self.publish),
            ("controller pickup", &self.controller_pickup),
            ("capture -> applied", &self.capture_to_applied),
        ]
    }
}

#[derive(Debug, Serialize)]
struct Report {
    seconds: f64,
    model: String,
    threads: usize,
    /// The network's runtime, as perception reported it.
    runtime: String,
    corrections_published: u64,
    corrections_applied: u64,
    stages: Stages,
    goal_p99_us: f64,
    goal_met: bool,
}

fn stage(v: &serde_json::Value, path: &Path) -> anyhow::Result<Stage> {
    let f = |key: &str| {
        v[key]
            .as_f64()
            .with_context(|| format!("{}: no number at {key} in {v}", path.display()))
    };
    Ok(Stage {
        p50_us: f("p50")?,
        p99_us: f("p99")?,
        max_us: f("max")?,
    })
}

fn read_json(path: &Path) -> anyhow::Result<serde_json::Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Repeats `cmd` to `to` until it is accepted, up to `within` (the drives coming up, the first
/// frame and state reaching perception).
fn until_accepted(
    op: &mut Operator,
    to: To,
    cmd: ipc_types::OperatorCommand,
    within: Duration,
    procs: &mut [&mut Managed],
) -> anyhow::Result<()> {
    let start = Instant::now();
    loop {
        match op.must(to, cmd) {
            Ok(_) => return Ok(()),
            Err(e) if start.elapsed() > within => return Err(e),
            Err(_) => {
                for p in procs.iter_mut() {
                    p.check_alive()?;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.seconds > 0.0 && args.seconds.is_finite()) {
        bail!(
            "--seconds: {} is not a duration; expected > 0",
            args.seconds
        );
    }
    let dir = bin_dir(args.bin_dir.as_deref())?;
    let (world_exe, controller_exe, perception_exe) = (
        binary(&dir, "sim-world")?,
        binary(&dir, "rt-controller")?,
        binary(&dir, "perception")?,
    );
    let model = model_dir(args.model.as_deref(), SHIPPED_MODEL)?;
    let pid = std::process::id();
    let work = std::env::temp_dir().join(format!("vservo_bench_latency_{pid}"));
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let config = work.join("controller.toml");
    std::fs::write(&config, SHIPPED_CONFIG)?;
    let (controller_json, perception_json) =
        (work.join("controller.json"), work.join("perception.json"));

    let prefix = format!("vservo_bench_latency_{pid}");
    let n = node::create_node("vservo-bench-latency", &node::config(Some(&prefix))?)?;
    let (_truth_service, truth_rx) = truth_subscriber(&n)?;
    let mut op = Operator::open(&n)?;
    let mut world = Managed::spawn(
        &world_exe,
        &["--prefix", &prefix],
        &work.join("sim-world.log"),
    )?;
    wait_for_world(&mut world, &truth_rx)?;
    let mut controller = Managed::spawn(
        &controller_exe,
        &[
            "--config",
            &config.to_string_lossy(),
            "--prefix",
            &prefix,
            "--json",
            &controller_json.to_string_lossy(),
        ],
        &work.join("rt-controller.log"),
    )?;
    let threads = args.threads.to_string();
    let model_arg = model.to_string_lossy();
    let perception_json_arg = perception_json.to_string_lossy();
    let mut perception_args = vec![
        "run",
        "--prefix",
        &prefix,
        "--model",
        &model_arg,
        "--threads",
        &threads,
        "--runtime",
        &args.runtime,
        "--json",
        &perception_json_arg,
    ];
    let library = args
        .onnxruntime_library
        .as_ref()
        .map(|p| p.to_string_lossy().into_owned());
    if let Some(l) = &library {
        perception_args.extend(["--onnxruntime-library", l.as_str()]);
    }
    let mut perception = Managed::spawn(
        &perception_exe,
        &perception_args,
        &work.join("perception.log"),
    )?;
    let up = Duration::from_secs(30);
    let logs = || format!("the processes' output: {}", work.display());
    {
        let procs = &mut [&mut world, &mut controller, &mut perception];
        until_accepted(
            &mut op,
            To::Controller,
            command(CommandKind::Arm),
            up,
            procs,
        )
        .with_context(logs)?;
        // The drives enable and the pressed cloth settles before the target is taken.
        std::thread::sleep(Duration::from_millis(1500));
        until_accepted(
            &mut op,
            To::Perception,
            command(CommandKind::CaptureTarget),
            up,
            procs,
        )
        .with_context(logs)?;
        until_accepted(
            &mut op,
            To::Controller,
            servo(ServoLaw::Cnn, [Pose::default(); 2]),
            up,
            procs,
        )
        .with_context(logs)?;
    }
    eprintln!(
        "vservo bench latency: servoing with the CNN for {} s",
        args.seconds
    );
    let end = Instant::now() + Duration::from_secs_f64(args.seconds);
    while Instant::now() < end {
        for p in [&mut world, &mut controller, &mut perception] {
            p.check_alive().with_context(logs)?;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    perception
        .stop(Duration::from_secs(10))
        .with_context(logs)?;
    controller
        .stop(Duration::from_secs(10))
        .with_context(logs)?;
    drop(world);

    let p = read_json(&perception_json)?;
    let c = read_json(&controller_json)?;
    let s = &p["stages_us"];
    let stages = Stages {
        camera_to_perception: stage(&s["camera_to_perception"], &perception_json)?,
        preprocessing: stage(&s["preprocess"], &perception_json)?,
        inference: stage(&s["inference"], &perception_json)?,
        publish: stage(&s["publish"], &perception_json)?,
        controller_pickup: stage(&c["correction_pickup_us"], &controller_json)?,
        capture_to_applied: stage(&c["correction_latency_us"], &controller_json)?,
    };
    let whole = stages.capture_to_applied;
    let applied = c["corrections_applied"].as_u64().unwrap_or(0);
    if applied == 0 {
        bail!(
            "the controller applied no correction in {} s ({})",
            args.seconds,
            logs()
        );
    }
    let report = Report {
        seconds: args.seconds,
        model: model.display().to_string(),
        threads: args.threads,
        runtime: p["runtime"].as_str().unwrap_or("none").to_string(),
        corrections_published: p["timed"].as_u64().unwrap_or(0),
        corrections_applied: applied,
        stages,
        goal_p99_us: GOAL_US,
        goal_met: whole.p99_us < GOAL_US,
    };
    println!(
        "{} corrections published, {} applied in {} s; network on {}, {} thread(s)",
        report.corrections_published,
        report.corrections_applied,
        args.seconds,
        report.runtime,
        args.threads
    );
    println!("stage                       p50 ms    p99 ms    max ms");
    for (name, st) in report.stages.rows() {
        println!(
            "{name:<24} {:>9.3} {:>9.3} {:>9.3}",
            st.p50_us / 1e3,
            st.p99_us / 1e3,
            st.max_us / 1e3
        );
    }
    println!(
        "goal: capture -> applied p99 under one camera period ({:.1} ms): {}",
        GOAL_US / 1e3,
        if report.goal_met { "met" } else { "not met" }
    );
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let _ = std::fs::remove_dir_all(&work);
    Ok(())
}
