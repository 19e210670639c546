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
    /// tract threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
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
                ..LoadOptions::default()
            };
            let m = Definet::load(dir, &options)
                .with_context(|| format!("perception: loading the model in {}", dir.display()))?;
            eprintln!(
                "perception: model {} (id {:016x}) loaded",
                dir.display(),
                m.model_id()
            );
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
        ipc.serve_commands(|cmd| match node.on_command(cmd) {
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
        let processed = ipc.with_newest_frame(|header, pixels| node.on_frame(header, pixels))?;
        match processed {
            Some(Ok(Some(c))) => ipc.publish_correction(&c)?,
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
        // state and no model), on the core's copy: the shared-memory sample is released.
        if let Some(f) = node.features() {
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
    Ok(())
}
