//! `vservo bench loop`: the hard loop's wake-up latency beside the machine's own.
//!
//! With `sim-world` running, as it runs beside the controller, first `rt-controller --probe`
//! (the loop's clock, deadlines and real-time settings from the same configuration, an empty
//! cycle) and then the controller itself against the world, each for `--seconds`, as real
//! processes; `--rounds` alternates the two. The ratio of the controller's wake-up quantiles to
//! the probe's says how much of the loop's lateness is its own and its neighbours' rather than
//! the machine's.

use super::SHIPPED_CONFIG;
use super::procs::{Managed, bin_dir, binary, truth_subscriber, wait_for_world};
use anyhow::{Context, bail};
use clap::Parser;
use ipc_types::node;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Debug, Parser)]
pub struct Args {
    /// Seconds of each run (probe, then controller).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Probe and controller runs, alternating; the summary is each quantile's median.
    #[arg(long, default_value_t = 1)]
    pub rounds: u32,
    /// Controller configuration (default: the shipped `config/sim.toml`, embedded).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Directory of the sim-world and rt-controller binaries (default: beside this one).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
    /// Write the result as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One run's wake-up latency (us) and cycle counts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Timing {
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub overruns: u64,
    pub cycles: u64,
}

#[derive(Debug, Clone, Serialize)]
struct Round {
    probe: Timing,
    controller: Timing,
    ratio_p99: f64,
    ratio_max: f64,
}

#[derive(Debug, Clone, Serialize)]
struct Report {
    seconds: f64,
    config: String,
    probe: Timing,
    controller: Timing,
    ratio_p99: f64,
    ratio_max: f64,
    rounds: Vec<Round>,
}

/// The wake-up figures of a summary `rt-controller --json` wrote (probe or controller).
fn timing(path: &Path) -> anyhow::Result<Timing> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let w = &v["wake_latency_us"];
    let f = |x: &serde_json::Value, key: &str| {
        x[key]
            .as_f64()
            .with_context(|| format!("{}: no number at {key}", path.display()))
    };
    let n = |key: &str| {
        v[key]
            .as_u64()
            .with_context(|| format!("{}: no count at {key}", path.display()))
    };
    Ok(Timing {
        p50_us: f(w, "p50")?,
        p99_us: f(w, "p99")?,
        p999_us: f(w, "p999")?,
        max_us: f(w, "max")?,
        overruns: n("overruns")?,
        cycles: n("cycles")?,
    })
}

/// Runs `rt-controller ARGS --json OUT` to its end; its log goes to `log`.
fn run_controller(exe: &Path, args: &[&str], out: &Path, log: &Path) -> anyhow::Result<Timing> {
    let out_arg = out.to_string_lossy();
    let mut p = Managed::spawn(exe, &[args, &["--json", &out_arg]].concat(), log)?;
    p.wait()
        .with_context(|| format!("rt-controller {args:?}; its output: {}", log.display()))?;
    timing(out)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Each field's median over `runs`.
fn median_timing(runs: &[Timing]) -> Timing {
    let m = |f: fn(&Timing) -> f64| median(runs.iter().map(f).collect());
    Timing {
        p50_us: m(|t| t.p50_us),
        p99_us: m(|t| t.p99_us),
        p999_us: m(|t| t.p999_us),
        max_us: m(|t| t.max_us),
        overruns: m(|t| t.overruns as f64).round() as u64,
        cycles: m(|t| t.cycles as f64).round() as u64,
    }
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { f64::NAN }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.seconds > 0.0 && args.seconds.is_finite()) {
        bail!(
            "--seconds: {} is not a duration; expected > 0",
            args.seconds
        );
    }
    if args.rounds == 0 {
        bail!("--rounds: 0; expected at least 1");
    }
    let dir = bin_dir(args.bin_dir.as_deref())?;
    let world_exe = binary(&dir, "sim-world")?;
    let controller_exe = binary(&dir, "rt-controller")?;
    let pid = std::process::id();
    let work = std::env::temp_dir().join(format!("vservo_bench_loop_{pid}"));
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let (config_path, config_name) = match &args.config {
        Some(p) => (p.clone(), p.display().to_string()),
        None => {
            let p = work.join("controller.toml");
            std::fs::write(&p, SHIPPED_CONFIG)?;
            (p, "config/sim.toml (embedded)".to_owned())
        }
    };
    // Fail before anything starts on a configuration the controller would refuse.
    rt_controller::config::Config::load(&config_path)?;
    let config_arg = config_path.to_string_lossy().into_owned();

    let prefix = format!("vservo_bench_loop_{pid}");
    let n = node::create_node("vservo-bench-loop", &node::config(Some(&prefix))?)?;
    let (_truth_service, truth_rx) = truth_subscriber(&n)?;
    let world_seconds = f64::from(args.rounds) * 2.0 * args.seconds + 60.0;
    let mut world = Managed::spawn(
        &world_exe,
        &[
            "--prefix",
            &prefix,
            "--duration",
            &world_seconds.to_string(),
        ],
        &work.join("sim-world.log"),
    )?;
    wait_for_world(&mut world, &truth_rx).with_context(|| {
        format!(
            "sim-world's output: {}",
            work.join("sim-world.log").display()
        )
    })?;
    let secs = args.seconds.to_string();
    let mut rounds = Vec::new();
    for r in 0..args.rounds {
        eprintln!(
            "vservo bench loop: round {} of {}: probe {secs} s, then the controller {secs} s, sim-world beside both",
            r + 1,
            args.rounds
        );
        let probe = run_controller(
            &controller_exe,
            &["--config", &config_arg, "--probe", "--duration", &secs],
            &work.join(format!("probe_{r}.json")),
            &work.join(format!("probe_{r}.log")),
        )?;
        let controller = run_controller(
            &controller_exe,
            &[
                "--config",
                &config_arg,
                "--prefix",
                &prefix,
                "--duration",
                &secs,
            ],
            &work.join(format!("controller_{r}.json")),
            &work.join(format!("controller_{r}.log")),
        )?;
        rounds.push(Round {
            probe,
            controller,
            ratio_p99: ratio(controller.p99_us, probe.p99_us),
            ratio_max: ratio(controller.max_us, probe.max_us),
        });
    }
    drop(world);
    let probe = median_timing(&rounds.iter().map(|r| r.probe).collect::<Vec<_>>());
    let controller = median_timing(&rounds.iter().map(|r| r.controller).collect::<Vec<_>>());
    let report = Report {
        seconds: args.seconds,
        config: config_name,
        probe,
        controller,
        ratio_p99: ratio(controller.p99_us, probe.p99_us),
        ratio_max: ratio(controller.max_us, probe.max_us),
        rounds,
    };
    println!("wake-up latency, us (median of {} rounds)", args.rounds);
    println!("            p50       p99     p99.9       max  overruns / cycles");
    for (name, t) in [("probe", &report.probe), ("controller", &report.controller)] {
        println!(
            "{name:<10} {:>7.1} {:>9.1} {:>9.1} {:>9.1}  {} / {}",
            t.p50_us, t.p99_us, t.p999_us, t.max_us, t.overruns, t.cycles
        );
    }
    println!(
        "controller / probe: p99 {:.2}x, max {:.2}x",
        report.ratio_p99, report.ratio_max
    );
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let _ = std::fs::remove_dir_all(&work);
    Ok(())
}
