//! `vservo bench servo`: seeded closed-loop episodes in lockstep, deterministic and faster than
//! real time, for the shipped model and two baselines on the same episodes.
//!
//! The episodes run the shipped pieces in one process (`vservo_eval::lockstep`): the
//! controller's `Runner`/`Controller` on a simulated clock over the simulated world, the
//! perception core (`perception::node::Node`) on the simulated camera's frames and the
//! controller's published states, a modelled latency between them. This file parses the
//! arguments and wires them to `vservo_eval`; the episodes, their statistics and the report are
//! there.
//!
//! Methods, on the same episodes:
//! - `cnn`: the shipped model (images and force/torque);
//! - `oracle`: the simulator's true pose error at the image's capture time, same latency:
//!   what the controller does with perfect perception;
//! - `no_ft`: the model trained without force/torque input (the paper's Fig. 10 ablation).

use super::{SHIPPED_CONFIG, SHIPPED_MODEL};
use anyhow::{Context, bail};
use clap::Args as ClapArgs;
use rt_controller::config::Config;
use std::path::PathBuf;
use std::time::Instant;
use vservo_eval::bench::{Method, run_method};
use vservo_eval::episode::{Episode, Settings};
use vservo_eval::lockstep::LATENCY_NS;
use vservo_eval::perturbation::{Scenario, SlippedPerturbation};
use vservo_eval::record::write_record;
use vservo_eval::report::{Report, summarise};

const NO_FT_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/definet-small-noft");

#[derive(Debug, ClapArgs)]
pub struct Args {
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = Scenario::Random)]
    pub scenario: Scenario,
    /// What to do with a perturbation move that slipped the fabric under a pad beyond the
    /// tolerance before the servo started: draw it again, or servo from it anyway.
    #[arg(long, value_enum, default_value_t = SlippedPerturbation::Redraw)]
    pub slipped_perturbation: SlippedPerturbation,
    /// Methods to run (default: all three).
    #[arg(long, value_delimiter = ',', default_values_t = ["cnn".to_string(), "oracle".to_string(), "no_ft".to_string()])]
    pub methods: Vec<String>,
    /// Shipped model folder.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Model trained without force/torque.
    #[arg(long)]
    pub no_ft_model: Option<PathBuf>,
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Controller configuration (default: the shipped `config/sim.toml`, embedded); its
    /// `[hal]` section is not used, the episodes run in lockstep.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Episodes run at once (each on its own thread; results do not depend on it). With more
    /// than one, the reported inference times include the contention between them.
    #[arg(long, default_value_t = std::thread::available_parallelism().map_or(1, |n| n.get()))]
    pub jobs: usize,
    /// Also write each model method's closed-loop captures as training data, one
    /// `vservo-collect-v1` folder per method (`DIR/cnn`, `DIR/no_ft`): per episode the flat
    /// target capture, then the states the method's own servo run passed through at
    /// `vservo_eval::episode::RECORD_AT_S`, labelled with the true pose differences (DAgger-style data).
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Also write, per model-method episode, every frame's network output beside the truth
    /// (`frames` in the JSON): what a choice of the CNN law's target is judged on.
    #[arg(long)]
    pub frames: bool,
}

fn log_episode(method: &str, i: usize, n: usize, e: &Episode) {
    eprintln!(
        "bench servo: {method} episode {}/{n}: {} (from A {:.2} mm {:.2} deg, B {:.2} mm {:.2} deg, cloth {:.2} mm; final A {:.2} mm {:.2} deg, B {:.2} mm {:.2} deg, cloth {:.2} mm)",
        i + 1,
        if e.converged {
            "converged"
        } else {
            "not converged"
        },
        e.initial_error_mm[0],
        e.initial_error_deg[0],
        e.initial_error_mm[1],
        e.initial_error_deg[1],
        e.initial_max_height_mm,
        e.final_error_mm[0],
        e.final_error_deg[0],
        e.final_error_mm[1],
        e.final_error_deg[1],
        e.max_height_mm
    );
}

/// Runs the benchmark.
///
/// # Errors
/// When a model cannot be loaded or an episode cannot be set up.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.episodes == 0 {
        bail!("--episodes: 0; expected at least 1");
    }
    let config = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("--config: reading {}", path.display()))?;
            Config::parse(&text, &path.display().to_string())?
        }
        None => Config::parse(SHIPPED_CONFIG, "config/sim.toml (embedded)")?,
    };
    let mut methods = Vec::new();
    for m in &args.methods {
        methods.push(match m.as_str() {
            "cnn" => Method::Model {
                name: "cnn",
                dir: args.model.clone().unwrap_or_else(|| SHIPPED_MODEL.into()),
            },
            "oracle" => Method::Oracle,
            "no_ft" => Method::Model {
                name: "no_ft",
                dir: args
                    .no_ft_model
                    .clone()
                    .unwrap_or_else(|| NO_FT_MODEL.into()),
            },
            other => bail!("--methods: '{other}' is not a method; expected cnn, oracle, no_ft"),
        });
    }
    let mut report = Report {
        episodes: args.episodes,
        seed: args.seed,
        scenario: args.scenario,
        slipped_perturbation: args.slipped_perturbation,
        latency_ms: LATENCY_NS as f64 / 1e6,
        config: args
            .config
            .as_ref()
            .map_or("config/sim.toml (embedded)".into(), |p| {
                p.display().to_string()
            }),
        cnn_target: format!("{:?}", config.params().cnn_target).to_lowercase(),
        methods: Default::default(),
    };
    for method in methods {
        if let Method::Model { dir, name } = &method
            && !dir.join("encoder.onnx").exists()
        {
            eprintln!(
                "bench servo: skipping {name}: no model in {}",
                dir.display()
            );
            continue;
        }
        let name = method.name();
        let settings = Settings {
            scenario: args.scenario,
            slipped_perturbation: args.slipped_perturbation,
            frames: args.frames,
            record: args.record.is_some() && matches!(method, Method::Model { .. }),
        };
        let started = Instant::now();
        let (mut episodes, inference_ns) = run_method(
            &config,
            &settings,
            &method,
            args.seed,
            args.episodes,
            args.jobs,
            &|i, e| log_episode(name, i, args.episodes, e),
        )?;
        eprintln!(
            "bench servo: {name} took {:.0} s of wall time",
            started.elapsed().as_secs_f64()
        );
        if let (Some(root), Method::Model { .. }) = (&args.record, &method) {
            write_record(&root.join(name), args.seed, args.scenario, &mut episodes)?;
        }
        report
            .methods
            .insert(name, summarise(episodes, inference_ns));
    }
    report.compare_with_oracle();
    report.print_text();
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
