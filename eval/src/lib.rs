//! Judging vservo's closed loop.
//!
//! The servo benchmark (`vservo bench servo`) and the demo's report (`vservo demo`) are built
//! from these pieces, each a file of one purpose:
//! - [`lockstep`]: the closed loop in one process, in simulated time: the shipped controller
//!   (`rt_controller::runner::Runner`), the shipped perception core
//!   (`perception::node::Node`) fed the controller's published states and the simulated
//!   camera's frames, and a modelled latency between them;
//! - [`episode`]: one seeded episode (arm, capture the target, perturb, servo) and its outcome;
//! - [`perturbation`]: the seeded perturbation moves and what to do with one that slipped;
//! - [`slip`]: the fabric's slip under the pads and the fabric-consistent pose;
//! - [`criterion`]: the success criterion (tolerances, hold, window), shared with the demo;
//! - [`stats`]: quantiles and Wilson intervals;
//! - [`bench`]: a method's episodes in parallel;
//! - [`report`]: the JSON report and its text;
//! - [`record`]: closed-loop captures as a training set;
//! - [`images`], [`plots`], [`recording`]: what a demo run leaves behind (PNG error images, SVG
//!   plots, an MCAP recording).
//!
//! Nothing here re-implements a process: perception's decisions are the core's, the
//! controller's are the controller's.
//!
//! # Example
//! ```no_run
//! use rt_controller::config::Config;
//! use vservo_eval::bench::{Method, run_method};
//! use vservo_eval::episode::Settings;
//! use vservo_eval::perturbation::{Scenario, SlippedPerturbation};
//! let config = Config::parse(include_str!("../../config/sim.toml"), "config/sim.toml")?;
//! let settings = Settings {
//!     scenario: Scenario::Random,
//!     slipped_perturbation: SlippedPerturbation::Redraw,
//!     frames: false,
//!     record: false,
//! };
//! let (episodes, _inference_ns) =
//!     run_method(&config, &settings, &Method::Oracle, 1, 2, 1, &|_, _| {})?;
//! println!("converged: {}", episodes[0].converged);
//! # Ok::<(), anyhow::Error>(())
//! ```

pub mod bench;
pub mod criterion;
pub mod episode;
pub mod images;
pub mod lockstep;
pub mod perturbation;
pub mod plots;
pub mod record;
pub mod recording;
pub mod report;
pub mod slip;
pub mod stats;
