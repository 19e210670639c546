//! A method's episodes, run in parallel: the servo benchmark's work, without its CLI.

use anyhow::Context;
use perception::model::LoadOptions;
use perception::node::{Node, NodeConfig};
use rt_controller::config::Config;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::episode::{self, Episode, Settings};
use crate::lockstep::Perceiver;

/// A method of the benchmark.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Method {
    /// The perception core with the model in this folder (`cnn`, `no_ft`).
    Model { name: &'static str, dir: PathBuf },
    /// The simulator's truth.
    Oracle,
}

impl Method {
    /// The method's name in reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Model { name, .. } => name,
            Self::Oracle => "oracle",
        }
    }

    /// A fresh perceiver for this method: the model loaded into a perception core.
    ///
    /// # Errors
    /// When the model cannot be loaded.
    pub fn perceiver(&self) -> anyhow::Result<Perceiver> {
        Ok(match self {
            Self::Model { dir, .. } => {
                let camera = sim_hal::camera::CameraParams::default();
                let node = Node::load(
                    dir,
                    &LoadOptions::default(),
                    NodeConfig::default(),
                    camera.width_px * camera.height_px,
                )
                .with_context(|| format!("loading {}", dir.display()))?;
                Perceiver::Node(Box::new(node))
            }
            Self::Oracle => Perceiver::Oracle,
        })
    }
}

/// The seed of episode `i` of a run with `seed`.
pub fn episode_seed(seed: u64, i: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(i as u64)
}

/// Runs `episodes` episodes of `method` from `seed` on `jobs` threads. Episodes are
/// independent and each is deterministic in its seed, so the results (in seed order) do not
/// depend on `jobs`. `progress` is called after each episode with its index. Returns the
/// episodes and the wall time of every perception call, ns.
///
/// # Errors
/// The first episode's failure (the others stop after their current episode).
pub fn run_method(
    config: &Config,
    settings: &Settings,
    method: &Method,
    seed: u64,
    episodes: usize,
    jobs: usize,
    progress: &(dyn Fn(usize, &Episode) + Sync),
) -> anyhow::Result<(Vec<Episode>, Vec<u64>)> {
    type Slot = Option<(Episode, Vec<u64>)>;
    let next = AtomicUsize::new(0);
    let slots: Mutex<Vec<Slot>> = Mutex::new((0..episodes).map(|_| None).collect());
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let jobs = jobs.clamp(1, episodes.max(1));
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                // One perceiver per worker, handed from episode to episode.
                let mut perceiver = None;
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= episodes || failure.lock().is_ok_and(|f| f.is_some()) {
                        return;
                    }
                    let mut run = || -> anyhow::Result<(Episode, Vec<u64>)> {
                        let p = match perceiver.take() {
                            Some(p) => p,
                            None => method.perceiver()?,
                        };
                        let mut ns = Vec::new();
                        let (e, p) =
                            episode::run(config, settings, episode_seed(seed, i), p, &mut ns)?;
                        perceiver = Some(p);
                        Ok((e, ns))
                    };
                    match run() {
                        Ok((e, ns)) => {
                            progress(i, &e);
                            if let Ok(mut s) = slots.lock() {
                                s[i] = Some((e, ns));
                            }
                        }
                        Err(e) => {
                            if let Ok(mut f) = failure.lock() {
                                f.get_or_insert(e);
                            }
                            return;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().ok().flatten() {
        return Err(e);
    }
    let mut out = Vec::with_capacity(episodes);
    let mut inference_ns = Vec::new();
    for slot in slots
        .into_inner()
        .map_err(|_| anyhow::anyhow!("an episode worker panicked"))?
    {
        let (e, mut ns) = slot.context("an episode worker stopped without a result")?;
        out.push(e);
        inference_ns.append(&mut ns);
    }
    Ok((out, inference_ns))
}
