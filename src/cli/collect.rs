//! `vservo collect`: training data per the paper's Algorithm 1, from the simulated cell.
//!
//! A thin driver around [`sim_hal::collect::collect`]: parses the options, shows a progress bar
//! and prints a summary. The format is documented in `sim_hal::collect` and in the README the
//! command writes into the output folder.

use anyhow::Context;
use clap::Args as ClapArgs;
use indicatif::{ProgressBar, ProgressStyle};
use sim_hal::collect::{CollectConfig, collect};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Number of (target, current) pairs to write.
    #[arg(long, default_value_t = 200)]
    pub pairs: usize,
    /// Master seed; the same seed gives the same files whatever the thread count.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (created if missing; existing files in it are overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Side of the stored square images, px.
    #[arg(long, default_value_t = 128)]
    pub image_side: usize,
    /// Extra captures per press near r_0 (within 1 mm and 1 deg, the last exactly at r_0) after
    /// Algorithm 1's four random moves: near-zero labels in the state a servo run ends in.
    #[arg(long, default_value_t = 0)]
    pub fine_moves: usize,
    /// Also write the cloth's particles at every capture (`cloth_target.f32`,
    /// `cloth_current.f32`): the simulator's privileged state, for probes of what the image can
    /// tell, not a model input.
    #[arg(long)]
    pub cloth_state: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let cfg = CollectConfig {
        pairs: args.pairs,
        seed: args.seed,
        threads: args.threads.max(1),
        image_side_px: args.image_side,
        fine_moves: args.fine_moves,
        cloth_state: args.cloth_state,
        ..CollectConfig::default()
    };
    let bar = ProgressBar::new(args.pairs as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} pairs ({per_sec}, eta {eta})",
        )
        .context("progress bar template")?
        .progress_chars("=> "),
    );
    let start = Instant::now();
    let summary = collect(&cfg, &args.out, &mut |done| bar.set_position(done as u64))
        .with_context(|| format!("collecting into {}", args.out.display()))?;
    bar.finish();
    let wall_s = start.elapsed().as_secs_f64();
    println!(
        "wrote {} pairs ({} episodes) to {} in {:.1} s wall, {:.1} s simulated ({:.1}x real time over {} threads)",
        summary.pairs,
        summary.episodes,
        args.out.display(),
        wall_s,
        summary.simulated_s,
        summary.simulated_s / wall_s,
        cfg.threads,
    );
    println!(
        "mean wrinkle height of the targets {:.2} mm; worst leftover after returning to r_0 {:.2} mm",
        summary.mean_max_height_m * 1e3,
        summary.worst_returned_height_m * 1e3,
    );
    println!("gallery: {}", args.out.join("gallery").display());
    Ok(())
}
