//! `perception`: the CNN inference process.
//!
//! `perception run` subscribes to camera frames and robot state, matches each frame to the
//! robot state nearest its capture stamp, runs Multimodal DEFINET on it and publishes a
//! `PoseCorrection` stamped with the frame's sequence and capture time. Without `--model` it
//! publishes invalid corrections only (perception alive, nothing to servo on). Target capture
//! is an operator command: the newest frame becomes the target and its features are cached.
//! For IBVS it also publishes each new frame's point features (`ImageFeatures`: each end
//! effector's disc centroid, `perception::features`), with or without a model.

use anyhow::Context;
use clap::{Parser, Subcommand};
use ipc_types::{
    CommandKind, CommandReply, Encoding, ImageFeatures, PoseCorrection, RejectReason, RobotState,
};
use perception::features::{FeatureParams, PadDetector};
use perception::ipc::PerceptionIpc;
use perception::model::{Definet, LoadOptions};
use perception::preprocess::Frame;
use std::collections::VecDeque;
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

/// Writes the target frame as `width u32 LE, height u32 LE, pixels`, then the wrench at its
/// capture (arm A then B, `[fx, fy, fz, tx, ty, tz]`, 12 f64 LE) for a model that takes it.
fn save_target(
    path: &std::path::Path,
    width: usize,
    height: usize,
    pixels: &[u8],
    forces: &[[f64; 6]; 2],
) -> std::io::Result<()> {
    let mut bytes = Vec::with_capacity(8 + pixels.len() + TARGET_FORCES_BYTES);
    bytes.extend_from_slice(&(width as u32).to_le_bytes());
    bytes.extend_from_slice(&(height as u32).to_le_bytes());
    bytes.extend_from_slice(pixels);
    for v in forces.iter().flatten() {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(tmp, path)
}

/// The wrench after the pixels of a target cache.
const TARGET_FORCES_BYTES: usize = 12 * 8;

/// A target read back by [`load_target`].
struct CachedTarget {
    width: usize,
    height: usize,
    pixels: Vec<u8>,
    /// Absent in a cache written before the wrench was kept.
    forces: Option<[[f64; 6]; 2]>,
}

/// Reads a target written by [`save_target`] (or by an older perception, without the wrench).
fn load_target(path: &std::path::Path) -> anyhow::Result<CachedTarget> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("reading the target cache {}", path.display()))?;
    anyhow::ensure!(
        bytes.len() >= 8,
        "{}: {} bytes, expected an 8-byte size header",
        path.display(),
        bytes.len()
    );
    let w = u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as usize;
    let h = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) as usize;
    let px = bytes.len() - 8;
    anyhow::ensure!(
        px == w * h || px == w * h + TARGET_FORCES_BYTES,
        "{}: {px} bytes after the header for a {w}x{h} target, expected {} (pixels) or {} (pixels and the wrench)",
        path.display(),
        w * h,
        w * h + TARGET_FORCES_BYTES
    );
    let forces = (px > w * h).then(|| {
        let mut f = [[0.0; 6]; 2];
        for (i, c) in bytes[8 + w * h..].chunks_exact(8).enumerate() {
            f[i / 6][i % 6] = f64::from_le_bytes(c.try_into().expect("8-byte chunks"));
        }
        f
    });
    Ok(CachedTarget {
        width: w,
        height: h,
        pixels: bytes[8..8 + w * h].to_vec(),
        forces,
    })
}

/// Robot state older than this means the controller is gone.
const CONTROLLER_STALE: Duration = Duration::from_millis(100);
/// States kept to match frames against: 250 ms at 1 kHz.
const HISTORY: usize = 256;
/// A frame whose capture time is further than this from every kept state is not used.
const MATCH_SLACK_NS: u64 = 20_000_000;

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run(args) => run(args),
        Command::Infer(args) => perception::cli_infer::run(args),
    }
}

/// The state nearest `stamp_ns` within [`MATCH_SLACK_NS`].
fn state_at(history: &VecDeque<RobotState>, stamp_ns: u64) -> Option<&RobotState> {
    history
        .iter()
        .min_by_key(|s| s.stamp_ns.abs_diff(stamp_ns))
        .filter(|s| s.stamp_ns.abs_diff(stamp_ns) <= MATCH_SLACK_NS)
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let stop = ipc_types::node::install_stop_handlers();
    let mut model = match &args.model {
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
    if let (Some(m), Some(path)) = (model.as_mut(), &args.target_cache)
        && path.exists()
    {
        let t = load_target(path)?;
        let frame = Frame::new(t.width, t.height, &t.pixels);
        match t.forces {
            Some(f) => m.set_target_with_forces(&frame, &f),
            None => m.set_target(&frame),
        }
        .with_context(|| format!("setting the target from {}", path.display()))?;
        eprintln!("perception: target restored from {}", path.display());
    }
    let ipc = PerceptionIpc::open(args.prefix.as_deref()).context("perception: opening IPC")?;
    eprintln!(
        "perception: services open, schema version {}",
        ipc_types::SCHEMA_VERSION
    );
    let start = Instant::now();
    let end = args.duration.map(|d| start + Duration::from_secs_f64(d));
    let mut history: VecDeque<RobotState> = VecDeque::with_capacity(HISTORY);
    let mut last_state_at: Option<Instant> = None;
    let mut controller_alive = false;
    let mut last_frame: Vec<u8> = Vec::with_capacity(ipc_types::services::MAX_FRAME_BYTES);
    let mut last_frame_size = (0usize, 0usize);
    let mut last_frame_stamp: Option<u64> = None;
    let mut seq = 0u64;
    let mut detector = PadDetector::new(FeatureParams::default());
    let mut feature_seq = 0u64;
    let mut features_found = [0u64; 2];
    // The frame taken by this iteration, if any: its sequence number and capture stamp.
    let mut new_frame: Option<(u64, u64)> = None;
    let (mut rejected_frames, mut unused_frames, mut invalid) = (0u64, 0u64, 0u64);

    while !stop.load(Ordering::Relaxed) && end.is_none_or(|e| Instant::now() < e) {
        let received = ipc.drain_states(|s| {
            if history.len() == HISTORY {
                history.pop_front();
            }
            history.push_back(*s);
        })?;
        if received > 0 {
            last_state_at = Some(Instant::now());
            if !controller_alive {
                eprintln!("perception: robot state arriving");
                controller_alive = true;
            }
        }
        if controller_alive && last_state_at.is_some_and(|t| t.elapsed() > CONTROLLER_STALE) {
            eprintln!("perception: no robot state for {CONTROLLER_STALE:?}: controller stale");
            controller_alive = false;
            history.clear();
        }
        ipc.serve_commands(|cmd| match CommandKind::from_code(cmd.kind) {
            Some(CommandKind::Ping) => CommandReply::new(cmd.seq, true, 0, RejectReason::None),
            Some(CommandKind::CaptureTarget) => {
                let Some(m) = model.as_mut() else {
                    return CommandReply::new(cmd.seq, false, 0, RejectReason::NotReady);
                };
                if last_frame.is_empty() {
                    return CommandReply::new(cmd.seq, false, 0, RejectReason::NotReady);
                }
                // The wrench when the target frame was taken: a model may take it beside the
                // current one (spec target_ft); others ignore it.
                // (The newest state when none matches the frame's stamp: the cloth is at rest
                // when a target is captured.)
                let forces = last_frame_stamp
                    .and_then(|t| state_at(&history, t))
                    .or(history.back())
                    .map(|s| s.arms.map(|a| a.wrench.to_array()));
                let forces = match forces {
                    Some(f) => f,
                    // Only a model that takes it needs a robot state to capture a target.
                    None if !m.needs_target_forces() => [[0.0; 6]; 2],
                    None => return CommandReply::new(cmd.seq, false, 0, RejectReason::NotReady),
                };
                let frame = Frame::new(last_frame_size.0, last_frame_size.1, &last_frame);
                match m.set_target_with_forces(&frame, &forces) {
                    Ok(()) => {
                        if let Some(path) = &args.target_cache
                            && let Err(e) = save_target(
                                path,
                                last_frame_size.0,
                                last_frame_size.1,
                                &last_frame,
                                &forces,
                            )
                        {
                            eprintln!(
                                "perception: target captured, but not saved to {}: {e}",
                                path.display()
                            );
                        }
                        eprintln!("perception: target captured");
                        CommandReply::new(cmd.seq, true, 0, RejectReason::None)
                    }
                    Err(e) => {
                        eprintln!("perception: target capture failed: {e}");
                        CommandReply::new(cmd.seq, false, 0, RejectReason::BadArgument)
                    }
                }
            }
            Some(_) => CommandReply::new(cmd.seq, false, 0, RejectReason::WrongMode),
            None => CommandReply::new(cmd.seq, false, 0, RejectReason::UnknownCode),
        })?;

        let processed = ipc.with_newest_frame(|header, pixels| -> anyhow::Result<Option<PoseCorrection>> {
            let well_formed = Encoding::from_code(header.encoding) == Some(Encoding::Mono8)
                && header.stride == header.width
                && header.payload_len() == pixels.len();
            if !well_formed {
                anyhow::bail!(
                    "frame {}: {}x{}, stride {}, encoding {}, {} bytes is not a tight Mono8 frame",
                    header.seq,
                    header.width,
                    header.height,
                    header.stride,
                    header.encoding,
                    pixels.len()
                );
            }
            // A frozen camera repeats its last frame: nothing new to say about it, so the
            // controller's corrections go stale as they should.
            if last_frame_stamp.is_some_and(|t| header.stamp_ns <= t) {
                return Ok(None);
            }
            last_frame_stamp = Some(header.stamp_ns);
            last_frame.clear();
            last_frame.extend_from_slice(pixels);
            last_frame_size = (header.width as usize, header.height as usize);
            new_frame = Some((header.seq, header.stamp_ns));
            let Some(state) = state_at(&history, header.stamp_ns).copied() else {
                return Ok(None);
            };
            let mut c = PoseCorrection::new(seq);
            c.image_seq = header.seq;
            c.image_stamp_ns = header.stamp_ns;
            // The bus clock: the newest robot state's stamp is "now" for the controller.
            c.publish_stamp_ns = history.back().map_or(state.stamp_ns, |s| s.stamp_ns);
            if let Some(m) = model.as_mut().filter(|m| m.has_target()) {
                let t0 = Instant::now();
                // The model was trained on what the controller publishes: each flange pose in
                // its arm's base frame and each F/T reading in its sensor frame.
                let poses = state.arms.map(|a| a.ee_pose.to_array());
                let forces = state.arms.map(|a| a.wrench.to_array());
                let out = m.infer(&Frame::new(last_frame_size.0, last_frame_size.1, pixels), &poses, &forces)?;
                c.inference_ns = t0.elapsed().as_nanos() as u64;
                c.model_id = m.model_id();
                if out.is_valid() {
                    c.delta = out.delta;
                    c.valid = c.delta.iter().flatten().all(|v| v.is_finite()) as u8;
                }
            }
            Ok(Some(c))
        })?;
        match processed {
            Some(Ok(Some(c))) => {
                if c.valid == 0 {
                    invalid += 1;
                }
                ipc.publish_correction(&c)?;
                seq += 1;
            }
            Some(Ok(None)) => unused_frames += 1,
            Some(Err(e)) => {
                rejected_frames += 1;
                if rejected_frames.is_power_of_two() {
                    eprintln!("perception: frame {rejected_frames} rejected: {e}");
                }
            }
            None => std::thread::sleep(Duration::from_micros(500)),
        }
        // The IBVS features of a new frame, after its correction is out (they need no robot
        // state and no model): on the copy of the frame, the shared-memory sample released.
        if let Some((image_seq, image_stamp_ns)) = new_frame.take() {
            let mut f = ImageFeatures::new(feature_seq);
            f.image_seq = image_seq;
            f.image_stamp_ns = image_stamp_ns;
            let frame = Frame::new(last_frame_size.0, last_frame_size.1, &last_frame);
            for (a, x) in detector.detect(&frame).iter().enumerate() {
                if let Some(x) = x {
                    f.found[a] = 1;
                    f.points_px[a] = x.point_px;
                    f.area_px[a] = x.area_px;
                    features_found[a] += 1;
                }
            }
            ipc.publish_features(&f)?;
            feature_seq += 1;
        }
    }
    eprintln!(
        "perception: stopped after {seq} corrections ({invalid} invalid), {rejected_frames} frames rejected, {unused_frames} repeated or without a matching robot state; IBVS features of {feature_seq} frames, arm A found in {}, arm B in {}",
        features_found[0], features_found[1]
    );
    Ok(())
}
