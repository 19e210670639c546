//! `perception`: the CNN inference process.
//!
//! `perception run` is a thin iceoryx2 driver around the perception core
//! (`perception::node::Node`): it drains robot states into the core, serves operator commands
//! through it, hands it the newest camera frame in place in shared memory, and publishes the
//! `PoseCorrection` and IBVS `ImageFeatures` the core returns. What perception decides (stamp
//! matching, target capture, what is valid) lives in the core, which the lockstep benchmark
//! runs too. Without `--model` only invalid corrections go out (perception alive, nothing to
//! servo on). `--target-cache` keeps the captured target across restarts
//! (`perception::target_cache`).

use anyhow::Context;
use clap::{Parser, Subcommand};
use ipc_types::histogram::Histogram;
use ipc_types::{CommandKind, CommandReply, RejectReason};
use perception::ipc::PerceptionIpc;
use perception::model::{Definet, LoadOptions};
use perception::node::{Liveness, Node, NodeConfig};
use perception::target_cache;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

#[derive(Debug, Parser)]
#[command(
    name = "perception",
    version,
    about = "vservo perception: Multimodal DEFINET inference"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Serve: frames and robot state in, pose corrections out.
    Run(RunArgs),
    /// One inference from PNG files, printed as JSON.
    Infer(perception::cli_infer::Args),
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Model folder (encoder.onnx, head.onnx). Without it, only invalid corrections go out.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Threads of the network's runtime.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// The network's runtime: `tract` (the default) or `onnxruntime` (a build with the
    /// `onnxruntime` feature, and onnxruntime's shared library).
    #[arg(long, default_value = "tract")]
    runtime: perception::runtime::Runtime,
    /// onnxruntime's shared library (`libonnxruntime.so.1.x`); without it VSERVO_ONNXRUNTIME,
    /// ORT_DYLIB_PATH, the wheel in `.venv`, then the system's library.
    #[arg(long)]
    onnxruntime_library: Option<PathBuf>,
    /// iceoryx2 prefix of the process group.
    #[arg(long)]
    prefix: Option<String>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Keep the captured target here (raw Mono8 with its size), and load it at start-up, so a
    /// restarted perception goes on servoing to the same target.
    #[arg(long)]
    target_cache: Option<PathBuf>,
    /// Write the exit summary as JSON: counts, and per valid correction the time of each stage
    /// from the frame's capture to the correction's publication.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// `CLOCK_MONOTONIC`, ns: the clock of every stamp (the camera's capture, the controller's
/// cycles).
fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Per valid correction, where its time went on the way from the camera to the controller.
#[derive(Debug, Default)]
struct Stages {
    /// The frame's capture stamp to perception taking it.
    camera_to_perception: Histogram,
    /// The image reduced to the network's input (and the state loaded).
    preprocess: Histogram,
    /// The encoder and the head.
    inference: Histogram,
    /// The inference's end to the correction published.
    publish: Histogram,
    /// The frame's capture to the correction published.
    capture_to_publish: Histogram,
}

#[derive(Debug, serde::Serialize)]
struct StagesUs {
    camera_to_perception: LatencyUs,
    preprocess: LatencyUs,
    inference: LatencyUs,
    publish: LatencyUs,
    capture_to_publish: LatencyUs,
}

/// Quantiles in microseconds.
#[derive(Debug, serde::Serialize)]
struct LatencyUs {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
}

impl From<&Histogram> for LatencyUs {
    fn from(h: &Histogram) -> Self {
        let s = h.summary();
        Self {
            p50: s.p50_ns as f64 / 1e3,
            p99: s.p99_ns as f64 / 1e3,
            p999: s.p999_ns as f64 / 1e3,
            max: s.max_ns as f64 / 1e3,
        }
    }
}

#[derive(Debug, serde::Serialize)]
struct Summary {
    /// The network's runtime (`null` without a model).
    runtime: Option<&'static str>,
    corrections: u64,
    invalid: u64,
    rejected_frames: u64,
    unused_frames: u64,
    /// Valid corrections the stages were measured on.
    timed: u64,
    stages_us: StagesUs,
}

/// The process's idle wait when no frame is pending.
const IDLE: Duration = Duration::from_micros(500);

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run(args) => run(args),
        Command::Infer(args) => perception::cli_infer::run(args),
    }
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let stop = ipc_types::node::install_stop_handlers();
    let model = match &args.model {
        Some(dir) => {
            let options = LoadOptions {
                threads: args.threads,
                runtime: args.runtime,
                onnxruntime_library: args.onnxruntime_library.clone(),
                ..LoadOptions::default()
            };
            let m = Definet::load(dir, &options)
                .with_context(|| format!("perception: loading the model in {}", dir.display()))?;
            eprintln!(
                "perception: model {} (id {:016x}) loaded on {}, {} thread(s)",
                dir.display(),
                m.model_id(),
                m.runtime(),
                args.threads
            );
            if let Some((lib, info)) = perception::onnxruntime_loaded() {
                eprintln!("perception: onnxruntime from {} ({info})", lib.display());
            }
            Some(m)
        }
        None => {
            eprintln!("perception: no --model: publishing invalid corrections only");
            None
        }
    };
    let mut node = Node::new(
        model,
        NodeConfig::default(),
        ipc_types::services::MAX_FRAME_BYTES,
    );
    if let (Some(m), Some(path)) = (node.model(), &args.target_cache)
        && path.exists()
    {
        let t = target_cache::load(path)?;
        let forces = match t.forces {
            Some(f) => f,
            None if m.needs_target_forces() => anyhow::bail!(
                "{}: the target was kept without the wrench at its capture, and the model {} takes it: capture the target again",
                path.display(),
                m.dir().display()
            ),
            None => [[0.0; 6]; 2],
        };
        node.set_target(t.width, t.height, &t.pixels, &forces)
            .with_context(|| format!("setting the target from {}", path.display()))?;
        eprintln!("perception: target restored from {}", path.display());
    }
    let ipc = PerceptionIpc::open(args.prefix.as_deref()).context("perception: opening IPC")?;
    eprintln!(
        "perception: services open, schema version {}",
        ipc_types::SCHEMA_VERSION
    );
    let start = Instant::now();
    let now_ns = || start.elapsed().as_nanos() as u64;
    let mut stages = Stages::default();
    // The newest frame the core took, kept in shared memory until the next one is taken.
    let mut held: Option<perception::ipc::SharedFrame> = None;
    let end = args.duration.map(|d| start + Duration::from_secs_f64(d));
    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| Instant::now() < e) {
        let t = now_ns();
        let mut arrived = None;
        ipc.drain_states(|s| arrived = node.on_state(s, t).or(arrived))?;
        match arrived.or(node.poll(now_ns())) {
            Some(Liveness::Arrived) => eprintln!("perception: robot state arriving"),
            Some(Liveness::Stale) => eprintln!(
                "perception: no robot state for {} ms: controller stale",
                NodeConfig::default().controller_stale_ns / 1_000_000
            ),
            None => {}
        }
        let newest = held.as_ref().map(|f| (f.header(), f.pixels()));
        ipc.serve_commands(|cmd| match node.on_command(cmd, newest) {
            Ok(reply) => {
                if reply.accepted == 1
                    && CommandKind::from_code(cmd.kind) == Some(CommandKind::CaptureTarget)
                {
                    eprintln!("perception: target captured");
                    if let (Some(path), Some(t)) = (&args.target_cache, node.target())
                        && let Err(e) =
                            target_cache::save(path, t.width, t.height, t.pixels, t.forces)
                    {
                        eprintln!("perception: target captured, but not kept: {e}");
                    }
                }
                reply
            }
            Err(e) => {
                eprintln!("perception: target capture failed: {e}");
                CommandReply::new(cmd.seq, false, 0, RejectReason::BadArgument)
            }
        })?;
        let mut taken = (0u64, 0u64);
        let processed = match ipc.newest_frame()? {
            Some(frame) => {
                taken = (frame.header().stamp_ns, monotonic_ns());
                let r = node.on_frame(frame.header(), frame.pixels());
                // The frame the core took is kept (in shared memory) for the features and a
                // capture; a repeated or refused one is released at once.
                let h = frame.header();
                if node.newest_frame() == Some((h.seq, h.stamp_ns)) {
                    held = Some(frame);
                }
                Some(r)
            }
            None => None,
        };
        match processed {
            Some(Ok(Some(mut c))) => {
                let inferred = monotonic_ns();
                c.publish_stamp_ns = inferred;
                ipc.publish_correction(&c)?;
                if c.valid != 0
                    && let Some(m) = node.model()
                {
                    let published = monotonic_ns();
                    let t = m.last_timing();
                    let (capture, took) = taken;
                    stages
                        .camera_to_perception
                        .record(took.saturating_sub(capture));
                    stages.preprocess.record(t.preprocess_ns);
                    stages.inference.record(t.network_ns);
                    stages.publish.record(published.saturating_sub(inferred));
                    stages
                        .capture_to_publish
                        .record(published.saturating_sub(capture));
                }
            }
            Some(Ok(None)) => {}
            Some(Err(e)) => {
                let n = node.stats().rejected_frames;
                if n.is_power_of_two() {
                    eprintln!("perception: frame {n} rejected: {e}");
                }
            }
            None => std::thread::sleep(IDLE),
        }
        // The IBVS features of a new frame, after its correction is out (they need no robot
        // state and no model), on the kept sample, in place.
        if let Some(f) = held
            .as_ref()
            .and_then(|fr| node.features(fr.header(), fr.pixels()))
        {
            ipc.publish_features(&f)?;
        }
    }
    let s = node.stats();
    eprintln!(
        "perception: stopped after {} corrections ({} invalid), {} frames rejected, {} repeated or without a matching robot state; IBVS features of {} frames, arm A found in {}, arm B in {}",
        s.corrections,
        s.invalid,
        s.rejected_frames,
        s.unused_frames,
        s.feature_frames,
        s.features_found[0],
        s.features_found[1]
    );
    if let Some(path) = &args.json {
        let summary = Summary {
            runtime: node.model().map(|m| m.runtime().name()),
            corrections: s.corrections,
            invalid: s.invalid,
            rejected_frames: s.rejected_frames,
            unused_frames: s.unused_frames,
            timed: stages.capture_to_publish.count(),
            stages_us: StagesUs {
                camera_to_perception: (&stages.camera_to_perception).into(),
                preprocess: (&stages.preprocess).into(),
                inference: (&stages.inference).into(),
                publish: (&stages.publish).into(),
                capture_to_publish: (&stages.capture_to_publish).into(),
            },
        };
        std::fs::write(path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
