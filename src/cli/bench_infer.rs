//! `vservo bench infer`: per-frame latency of the shipped model with tract, against onnxruntime.
//!
//! Times, on the same model files and thread count:
//! - tract per frame, target cached: a model-size Mono8 frame -> ROI mask and normalisation ->
//!   `encoder.onnx` -> `head.onnx` with the cached target features (what the perception process runs);
//! - the same from a 640x480 camera frame (adds crop and area resize);
//! - tract on `full.onnx` (both branches every frame), for comparison;
//! - onnxruntime (PyPI, from `.venv`) on the same per-frame work and the full graph, run as a
//!   subprocess (`training/ort_bench.py`) in the same invocation: the reference;
//! - in a build with the `onnxruntime` feature, perception's second runtime (onnxruntime's
//!   library in this process, through `ort`) on exactly tract's work: `onnxruntime_in_process`.
//!
//! `--profile` adds where the time goes: tract's per-operator times of the encoder and the head
//! (`perception::runtime::tract::profile`) beside onnxruntime's own profiler's (the
//! `--profile` of `training/ort_bench.py`), per operator kind.
//!
//! Both runtimes always run on the same thread count: once on 1 thread, and again on `--threads`
//! when it is more (tract's multithreaded matrix products are perception's `multithread`
//! feature, which the launcher enables; the perception process itself runs on 1 thread by default).
//!
//! `--json FILE` writes `{"threads", "tract": {"per_frame", "per_frame_camera", "full"},
//! "onnxruntime": {"per_frame", "full"}, "ratio_p50", "runs": [...]}` with `p50_ms`, `p99_ms`,
//! `mean_ms`, `n` each: the top level is the `--threads` run, `runs` holds every thread count
//! (same shape); `ratio_p50` is tract / onnxruntime per-frame p50 (the headline), and
//! `ratio_p50_in_process` tract / the in-process onnxruntime runtime.

use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::Args as ClapArgs;
use perception::model::{Definet, LoadOptions};
use perception::preprocess::Frame;
use perception::runtime::Runtime;
use serde_json::{Value, json};

/// Budget of one frame at 60 fps.
const FRAME_BUDGET_MS: f64 = 1000.0 / 60.0;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Model folder (encoder.onnx, head.onnx, full.onnx).
    #[arg(long, default_value = "models/definet-small")]
    pub model: PathBuf,
    /// Threads for both runtimes (each also runs on 1 thread when this is more).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Timed frames per configuration.
    #[arg(long, default_value_t = 1000)]
    pub iters: usize,
    /// Untimed frames before timing.
    #[arg(long, default_value_t = 100)]
    pub warmup: usize,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Python with onnxruntime (set up by training/train.sh).
    #[arg(long, default_value = ".venv/bin/python")]
    pub python: PathBuf,
    /// Skip the onnxruntime side.
    #[arg(long)]
    pub no_ort: bool,
    /// onnxruntime's shared library for the in-process runtime (default: as perception looks
    /// for it, the wheel in `.venv` among others).
    #[arg(long)]
    pub onnxruntime_library: Option<PathBuf>,
    /// Also time each operator kind: tract's per-node times and onnxruntime's profiler.
    #[arg(long)]
    pub profile: bool,
}

fn stats(mut ns: Vec<u64>) -> Value {
    ns.sort_unstable();
    let n = ns.len();
    let pct = |p: f64| ns[((p / 100.0) * (n - 1) as f64).round() as usize] as f64 / 1e6;
    let mean = ns.iter().sum::<u64>() as f64 / n as f64 / 1e6;
    json!({"p50_ms": pct(50.0), "p99_ms": pct(99.0), "mean_ms": mean, "n": n})
}

fn time<F: FnMut() -> anyhow::Result<()>>(
    warmup: usize,
    iters: usize,
    mut f: F,
) -> anyhow::Result<Value> {
    for _ in 0..warmup {
        f()?;
    }
    let mut ns = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = Instant::now();
        f()?;
        ns.push(t.elapsed().as_nanos() as u64);
    }
    Ok(stats(ns))
}

/// A deterministic pseudo-random Mono8 image (content does not change a CNN's latency).
fn noise(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..w * h)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 24) as u8
        })
        .collect()
}

fn ort(args: &Args, threads: usize, profile: bool) -> anyhow::Result<Value> {
    let script = PathBuf::from("training/ort_bench.py");
    if !args.python.exists() || !script.exists() {
        bail!(
            "{} or {} not found: run from the repository root after training/train.sh set up .venv, or pass --no-ort",
            args.python.display(),
            script.display()
        );
    }
    let out = Command::new(&args.python)
        .arg(&script)
        .arg("--model")
        .arg(&args.model)
        .args(["--threads", &threads.to_string()])
        .args(["--iters", &args.iters.to_string()])
        .args(["--warmup", &args.warmup.to_string()])
        .args(profile.then_some("--profile"))
        .env("OMP_NUM_THREADS", threads.to_string())
        .output()
        .with_context(|| format!("running {}", args.python.display()))?;
    if !out.status.success() {
        bail!(
            "training/ort_bench.py failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    serde_json::from_slice(&out.stdout).context("training/ort_bench.py printed no JSON")
}

/// One runtime of perception on the per-frame work, from the camera frame, and the full graph:
/// `{"per_frame", "per_frame_camera", "full"}`, and the model's id.
fn perception_runtime(
    args: &Args,
    threads: usize,
    runtime: Runtime,
) -> anyhow::Result<(Value, u64)> {
    let mut net = Definet::load(
        &args.model,
        &LoadOptions {
            full: true,
            threads,
            runtime,
            onnxruntime_library: args.onnxruntime_library.clone(),
        },
    )
    .with_context(|| format!("--model {} on {runtime}", args.model.display()))?;
    let [_, _, h, w] = net.spec().image.shape;
    let p = net.spec().preprocess.clone();
    let target = noise(w, h, 1);
    let current = noise(w, h, 2);
    let camera = noise(p.source_width, p.source_height, 3);
    let poses = net.spec().poses.reference;
    let forces = [[0.0, 0.0, -5.0, 0.0, 0.0, 0.0]; 2];
    net.set_target_with_forces(&Frame::new(w, h, &target), &forces)?;
    let frame = Frame::new(w, h, &current);
    let cam = Frame::new(p.source_width, p.source_height, &camera);
    let per_frame = time(args.warmup, args.iters, || {
        net.infer(&frame, &poses, &forces)?;
        Ok(())
    })?;
    let per_frame_camera = time(args.warmup, args.iters, || {
        net.infer(&cam, &poses, &forces)?;
        Ok(())
    })?;
    let full = if net.has_full() {
        time(args.warmup, args.iters, || {
            net.infer_full(&frame, &poses, &forces)?;
            Ok(())
        })?
    } else {
        Value::Null
    };
    Ok((
        json!({"per_frame": per_frame, "per_frame_camera": per_frame_camera, "full": full}),
        net.model_id(),
    ))
}

fn ratio(a: &Value, b: &Value) -> Value {
    match (
        a["per_frame"]["p50_ms"].as_f64(),
        b["per_frame"]["p50_ms"].as_f64(),
    ) {
        (Some(t), Some(o)) if o > 0.0 => json!(t / o),
        _ => Value::Null,
    }
}

/// Every runtime at one thread count: `{"threads", "tract": {...}, "onnxruntime": {...},
/// "onnxruntime_in_process": {...}, "ratio_p50", "ratio_p50_in_process"}`, and the id of the
/// model that tract ran.
fn at_threads(args: &Args, threads: usize) -> anyhow::Result<(Value, u64)> {
    let (tract, id) = perception_runtime(args, threads, Runtime::Tract)?;
    let in_process = if Runtime::Onnxruntime.is_built() && !args.no_ort {
        perception_runtime(args, threads, Runtime::Onnxruntime)?.0
    } else {
        Value::Null
    };
    let ort = if args.no_ort {
        Value::Null
    } else {
        ort(args, threads, args.profile && threads == 1)?
    };
    let report = json!({
        "threads": threads,
        "ratio_p50": ratio(&tract, &ort),
        "ratio_p50_in_process": ratio(&tract, &in_process),
        "tract": tract,
        "onnxruntime": ort,
        "onnxruntime_in_process": in_process,
    });
    Ok((report, id))
}

/// tract's per-operator profile, `[{"graph", "op", "nodes", "mean_us"}]`.
fn tract_profile(args: &Args) -> anyhow::Result<Value> {
    let ops = perception::runtime::tract::profile(&args.model, args.iters)
        .with_context(|| format!("profiling --model {}", args.model.display()))?;
    Ok(ops
        .iter()
        .map(|o| json!({"graph": o.graph, "op": o.op, "nodes": o.nodes, "mean_us": o.mean_us}))
        .collect())
}

fn print_profile(name: &str, ops: &Value) {
    let Some(ops) = ops.as_array() else {
        return;
    };
    let total: f64 = ops.iter().filter_map(|o| o["mean_us"].as_f64()).sum();
    println!("{name}: {total:.0} us per run of encoder + head, by operator");
    for o in ops.iter().take(12) {
        let us = o["mean_us"].as_f64().unwrap_or(0.0);
        println!(
            "  {:<8} {:<28} {:>3} nodes {:>9.1} us {:>5.1} %",
            o["graph"].as_str().unwrap_or(""),
            o["op"].as_str().unwrap_or(""),
            o["nodes"],
            us,
            100.0 * us / total.max(1e-9)
        );
    }
}

fn print_table(r: &Value) {
    println!(
        "{:<44} {:>9} {:>9} {:>9}",
        format!("{} thread(s)", r["threads"]),
        "p50 ms",
        "p99 ms",
        "mean ms"
    );
    let rows = [
        ("tract per frame (target cached)", &r["tract"]["per_frame"]),
        (
            "tract per frame from 640x480 (crop+resize)",
            &r["tract"]["per_frame_camera"],
        ),
        ("tract full graph", &r["tract"]["full"]),
        (
            "onnxruntime per frame (target cached)",
            &r["onnxruntime"]["per_frame"],
        ),
        ("onnxruntime full graph", &r["onnxruntime"]["full"]),
        (
            "onnxruntime in process, per frame",
            &r["onnxruntime_in_process"]["per_frame"],
        ),
        (
            "onnxruntime in process, from 640x480",
            &r["onnxruntime_in_process"]["per_frame_camera"],
        ),
        (
            "onnxruntime in process, full graph",
            &r["onnxruntime_in_process"]["full"],
        ),
    ];
    for (name, v) in rows {
        if let (Some(a), Some(b), Some(c)) = (
            v["p50_ms"].as_f64(),
            v["p99_ms"].as_f64(),
            v["mean_ms"].as_f64(),
        ) {
            println!("{name:<44} {a:>9.3} {b:>9.3} {c:>9.3}");
        }
    }
    if let Some(x) = r["ratio_p50"].as_f64() {
        println!("tract / onnxruntime per-frame p50: {x:.2}");
    }
    if let Some(x) = r["ratio_p50_in_process"].as_f64() {
        println!("tract / onnxruntime in process per-frame p50: {x:.2}");
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.iters == 0 {
        bail!("--iters is 0, expected at least 1");
    }
    if args.threads == 0 {
        bail!("--threads is 0, expected at least 1");
    }
    if args.threads > 1 && !perception::MULTITHREAD {
        bail!(
            "--threads {}: this build of perception is single-threaded (its `multithread` feature is off); pass --threads 1",
            args.threads
        );
    }
    // Both runtimes on the same thread count, always at 1 and at --threads when it is more.
    let (first, id) = at_threads(&args, 1)?;
    let model_id = format!("{id:#018x}");
    let mut runs = vec![first];
    if args.threads > 1 {
        runs.push(at_threads(&args, args.threads)?.0);
    }
    let main = runs.last().cloned().unwrap_or(Value::Null);
    let profile = if args.profile {
        json!({"tract": tract_profile(&args)?, "onnxruntime": runs[0]["onnxruntime"]["ops"]})
    } else {
        Value::Null
    };
    let report = json!({
        "model": args.model.display().to_string(),
        "model_id": model_id,
        "threads": main["threads"],
        "tract": main["tract"],
        "onnxruntime": main["onnxruntime"],
        "onnxruntime_in_process": main["onnxruntime_in_process"],
        "onnxruntime_library": perception::onnxruntime_loaded().map(|(p, _)| p.display().to_string()),
        "ratio_p50": main["ratio_p50"],
        "ratio_p50_in_process": main["ratio_p50_in_process"],
        "runs": runs,
        "profile": profile,
    });
    println!(
        "model {} ({}), {} frames after {} warm-up, each runtime on the same thread count",
        args.model.display(),
        model_id,
        args.iters,
        args.warmup
    );
    for r in &runs {
        print_table(r);
    }
    if let Some(p99) = runs[0]["tract"]["per_frame"]["p99_ms"].as_f64() {
        let verdict = if p99 < FRAME_BUDGET_MS {
            "within"
        } else {
            "OVER"
        };
        println!(
            "tract per-frame p99 on 1 thread {p99:.3} ms: {verdict} the 60 fps budget of {FRAME_BUDGET_MS:.1} ms"
        );
    }
    if args.profile {
        print_profile("tract, 1 thread", &report["profile"]["tract"]);
        print_profile("onnxruntime, 1 thread", &report["profile"]["onnxruntime"]);
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("--json {}", path.display()))?;
    }
    Ok(())
}
