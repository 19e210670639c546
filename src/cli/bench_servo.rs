//! `vservo bench servo`: seeded closed-loop episodes in lockstep, deterministic and faster than
//! real time, for the shipped model and two baselines on the same episodes.
//!
//! One process holds the whole loop: the simulated world (`sim_hal`, stepped one control period
//! per bus exchange through `LockstepCell`), the controller (`rt_controller`'s `Controller` and
//! `Runner` on a simulated clock, the shipped `config/sim.toml`), the camera renderer and the
//! model (tract). A frame is rendered at every 60 fps tick of simulated time; its correction
//! reaches the controller [`LATENCY_NS`] of simulated time later, the modelled inference and
//! transport latency, so that a run is bit-identical for the same seed whatever the host does.
//! The real inference time is measured and reported beside the results.
//!
//! Methods, on the same episodes:
//! - `cnn`: the shipped model (images and force/torque);
//! - `oracle`: the simulator's true pose error at the image's capture time, same latency:
//!   what the controller does with perfect perception;
//! - `no_ft`: the model trained without force/torque input (the paper's Fig. 10 ablation).
//!
//! An episode: arm, capture the target on the flat cloth at the reference pose, perturb with a
//! PBVS move inside the task space (scenario), hold, then servo. A move that slipped the fabric
//! under a pad beyond the tolerance is drawn again from the start of the episode by default
//! ([`SlippedPerturbation`]; the report counts those). It succeeds when both arms are
//! within 0.5 mm and 0.5 deg of the target and the cloth's highest point is under 1 mm, held
//! for 0.5 s, within 7 s of simulated time.
//!
//! Beside that pose criterion each episode records what the fabric's slip under the pads did to
//! it: the pad pose that would put the slipped fabric back where the target image has it, its
//! distance from the target, and the final error against it. Where a slip moved that pose beyond
//! the tolerance, a method that sees only the fabric cannot succeed; the report counts those
//! episodes and gives the success rate over the others.
//!
//! `--record DIR` also writes what each model method's own servo runs passed through as a
//! training set (`vservo-collect-v1`, labels from the simulator's truth): the states the network
//! meets in closed loop, which Algorithm 1's random moves need not cover (DAgger's idea).

use crate::report::images;
use anyhow::{Context, bail};
use clap::{Args as ClapArgs, ValueEnum};
use hal::cell::ArmId;
use hal::kinematics::pose_delta;
use ipc_types::{
    CommandKind, ControllerMode, NUM_ARMS, OperatorCommand, Pose, PoseCorrection, ServoLaw,
};
use perception::model::{Definet, LoadOptions};
use perception::preprocess::Frame;
use rt_controller::config::Config;
use rt_controller::controller::{Controller, CycleInputs};
use rt_controller::hal_io::HalCell;
use rt_controller::runner::{CycleHook, NoMessages, RunLimits, Runner, SimClock};
use serde::Serialize;
use sim_hal::camera::{Camera, CameraParams};
use sim_hal::collect::{Capture, DatasetWriter, StoredImage};
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

/// Side of the `--record` images, px: the collector's default, the shipped model's input.
const STORED_SIDE_PX: usize = 128;
const CONTROLLER_CONFIG: &str = include_str!("../../config/sim.toml");
const SHIPPED_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/definet-small");
const NO_FT_MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/definet-small-noft");

/// Image capture to correction at the controller, simulated.
pub const LATENCY_NS: u64 = 12_000_000;
const FRAME_PERIOD_NS: u64 = 1_000_000_000 / 60;
pub const TOL_MM: f64 = 0.5;
pub const TOL_DEG: f64 = 0.5;
pub const TOL_HEIGHT_MM: f64 = 1.0;
pub const HOLD_S: f64 = 0.5;
pub const WINDOW_S: f64 = 7.0;
/// "Near the target" for the network-error column: within 1 mm and 1 deg (twice the tolerance).
const NEAR_MM: f64 = 1.0;
const NEAR_DEG: f64 = 1.0;
/// The end of the window over which the settled network error is split into bias and jitter, s.
const SETTLED_S: f64 = 2.0;
/// Longest perturbation move, simulated seconds.
const PERTURB_S: f64 = 10.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Scenario {
    /// Each arm displaced uniformly in +-4 mm, +-4 mm, +-4 deg.
    Random,
    /// The pads pushed toward each other along the line joining them: a wrinkle across it.
    VerticalWrinkle,
    /// Toward each other and sheared in opposite directions: a diagonal wrinkle.
    DiagonalWrinkle,
}

/// What an episode does when its perturbation move slipped the fabric under a pad beyond the
/// tolerance (the fabric-consistent pose of an arm over [`TOL_MM`] or [`TOL_DEG`] from its
/// target when the servo would start).
///
/// Such a move is a different task from the one the benchmark poses: the fabric no longer
/// lies on the pads as it did when the target image was taken, so no pad pose gives both the
/// target image and the target pose, and a method that sees only the fabric (the paper's pads
/// are masked out of the image) cannot meet the pose criterion. The paper assumes that the
/// first wrinkle can be flattened by the pads ("it is assumed that the flattening of the fabric
/// part from the first given wrinkle is always controllable", section III-C), and an
/// experimenter whose manual perturbation tore the fabric off a pad would do it again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SlippedPerturbation {
    /// Start the episode again (same world seed) with the next draw of its perturbation stream,
    /// at most [`MAX_PERTURBATION_DRAWS`] draws; the report counts the episodes redrawn.
    Redraw,
    /// Servo from the slipped start anyway; the pose criterion cannot be met there by a method
    /// that restores the fabric (the protocol before this option, kept for comparison).
    Keep,
}

/// Draws of one episode's perturbation under [`SlippedPerturbation::Redraw`]; when all of them
/// slip, the episode servos from the last one (and counts in `slipped_in_perturbation`).
pub const MAX_PERTURBATION_DRAWS: u32 = 8;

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
    /// [`RECORD_AT_S`], labelled with the true pose differences (DAgger-style data).
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Also write, per model-method episode, every frame's network output beside the truth
    /// (`frames` in the JSON): what a choice of the CNN law's target is judged on.
    #[arg(long)]
    pub frames: bool,
}

/// Servo times (s from the servo start) at which `--record` captures the closed loop's state:
/// the perturbed start, the approach, and the settled end where the network's bias shows.
pub const RECORD_AT_S: [f64; 9] = [0.0, 0.25, 0.5, 1.0, 1.5, 2.5, 4.0, 5.5, WINDOW_S];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Method {
    Cnn,
    Oracle,
    NoFt,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Self::Cnn => "cnn",
            Self::Oracle => "oracle",
            Self::NoFt => "no_ft",
        }
    }
}

/// The network's error against the simulator's truth, x-y mm and rz deg; all `None` for the
/// oracle. Per episode, and as medians over episodes in a [`MethodReport`].
#[derive(Debug, Clone, Copy, Default, Serialize)]
struct NetworkError {
    /// Mean |network output - true r* - r| over the frames it saw.
    perception_error_mm: Option<f64>,
    perception_error_deg: Option<f64>,
    /// The same over the frames where the arm was within [`NEAR_MM`] and [`NEAR_DEG`] of its
    /// target: the error that decides where the loop settles.
    perception_error_near_mm: Option<f64>,
    perception_error_near_deg: Option<f64>,
    /// Over the last [`SETTLED_S`] of the window, the worst arm's error split into its mean
    /// (bias: what averaging corrections cannot remove) and its standard deviation over frames
    /// (jitter: what it can).
    settled_bias_mm: Option<f64>,
    settled_bias_deg: Option<f64>,
    settled_jitter_mm: Option<f64>,
    settled_jitter_deg: Option<f64>,
}

impl NetworkError {
    /// Field by field, the median over the episodes that have a value.
    fn median(all: &[NetworkError]) -> NetworkError {
        let m = |f: fn(&NetworkError) -> Option<f64>| {
            let mut v: Vec<f64> = all.iter().filter_map(f).collect();
            (!v.is_empty()).then(|| quantile(&mut v, 0.5))
        };
        NetworkError {
            perception_error_mm: m(|e| e.perception_error_mm),
            perception_error_deg: m(|e| e.perception_error_deg),
            perception_error_near_mm: m(|e| e.perception_error_near_mm),
            perception_error_near_deg: m(|e| e.perception_error_near_deg),
            settled_bias_mm: m(|e| e.settled_bias_mm),
            settled_bias_deg: m(|e| e.settled_bias_deg),
            settled_jitter_mm: m(|e| e.settled_jitter_mm),
            settled_jitter_deg: m(|e| e.settled_jitter_deg),
        }
    }
}

/// An episode's outcome and the inference times measured in it, ns.
type EpisodeRun = (Episode, Vec<u64>);

/// One episode's outcome.
#[derive(Debug, Clone, Serialize)]
struct Episode {
    seed: u64,
    /// The perturbation move servoed from, per arm in the cell frame: `[dx mm, dy mm, drz deg]`,
    /// and its draw of the episode's stream (0 = the first; more when earlier draws slipped, see
    /// [`SlippedPerturbation`]). The same for every method: it runs before the method does.
    perturbation: [[f64; 3]; 2],
    perturbation_draw: u32,
    /// After the perturbation, at the servo start.
    initial_error_mm: [f64; 2],
    initial_error_deg: [f64; 2],
    initial_max_height_mm: f64,
    /// Per arm, the pad's signed offset from its target pose on the table at the servo start and
    /// at the end of the window: `[dx mm, dy mm, drz deg]` of the pad in the target pad's frame.
    /// The distances above lose the direction; these show whether an arm stops short of its
    /// target or overshoots it.
    initial_offset: [[f64; 3]; 2],
    final_offset: [[f64; 3]; 2],
    /// FNV-1a of every joint position of both arms, every 10 ms of the servo phase: two runs
    /// with the same seed give the same digest exactly when their trajectories are identical.
    trajectory_fnv: String,
    converged: bool,
    time_to_converge_s: Option<f64>,
    /// The same criterion with each arm's pose judged against its fabric-consistent pose (see
    /// `slip_shift_mm`) instead of its target pose: the fabric back where the target image has
    /// it and flat, the paper's task. Without a slip the two criteria are the same.
    fabric_converged: bool,
    fabric_time_to_converge_s: Option<f64>,
    /// Per arm: translation error in x-y (mm) and rz error (deg) at the end of the window.
    final_error_mm: [f64; 2],
    final_error_deg: [f64; 2],
    max_height_mm: f64,
    /// Per arm, how far the fabric slipped under the pad (`sim_hal::cloth::PadSlip`) moved
    /// the pad pose that puts the fabric back as the target image shows it, away from the
    /// target pose: x-y mm and rz deg at the end of the window. A method that sees only the
    /// fabric (pads masked in the image, force/torque) aims there, not at the target.
    slip_shift_mm: [f64; 2],
    slip_shift_deg: [f64; 2],
    /// The same shift at the servo start: what the perturbation move's slip did. A method that
    /// sees only the fabric cannot reach the target pose from an episode whose start shift is
    /// beyond the tolerance; a shift that grows from here to the end was the servo run's own.
    start_slip_shift_mm: [f64; 2],
    start_slip_shift_deg: [f64; 2],
    /// Per arm, the final pad pose's distance from that fabric-consistent pose, mm and deg:
    /// how well the method put the fabric back, whatever the slip.
    fabric_error_mm: [f64; 2],
    fabric_error_deg: [f64; 2],
    /// The network's error against the truth in this episode.
    #[serde(flatten)]
    network: NetworkError,
    /// Mean SSD between target and current image over the last [`HOLD_S`] of the window.
    final_ssd: f64,
    /// SSD between target and current image, one per frame from the servo start.
    ssd: Vec<f64>,
    /// With `--frames`, for the model methods: per frame and arm, `[t s, arm (0 = A), true dx mm,
    /// dy mm, drz deg, network dx mm, dy mm, drz deg]`, the flange's `r* - r` in the arm's base
    /// frame; t is the capture time from the first camera tick of the servo run (within one
    /// frame period of the servo command).
    #[serde(skip_serializing_if = "Option::is_none")]
    frames: Option<Vec<[f64; 8]>>,
    /// With `--record`: the target capture, then the captures at [`RECORD_AT_S`].
    #[serde(skip)]
    captures: Vec<Capture>,
}

#[derive(Debug, Serialize)]
pub(crate) struct Quantiles {
    pub median: f64,
    pub p95: f64,
}

#[derive(Debug, Serialize)]
struct Median {
    median: Option<f64>,
}

#[derive(Debug, Serialize)]
struct MethodReport {
    success_rate: f64,
    success_ci95: [f64; 2],
    /// The rate of `fabric_converged` episodes, and its 95% interval: how often the method put
    /// the fabric back as the target image shows it and flat, whether or not the pad had to end
    /// off its target pose to do so.
    fabric_success_rate: f64,
    fabric_success_ci95: [f64; 2],
    final_error_mm: Quantiles,
    final_error_deg: Quantiles,
    max_height_mm: Quantiles,
    time_to_converge_s: Median,
    inference_ms: Option<Quantiles>,
    final_ssd: Quantiles,
    /// Episodes whose final image is farther from the target image (higher final SSD) than
    /// the oracle's final image in the same episode, when the oracle ran: where the method
    /// settled away from a pose whose image matches the target better, its perception, not
    /// the fabric, decided where it stopped.
    final_ssd_above_oracle: Option<usize>,
    /// Final error of each arm against the fabric-consistent pose (see [`Episode`]).
    fabric_error_mm: Quantiles,
    fabric_error_deg: Quantiles,
    /// Episodes where the slip moved some arm's fabric-consistent pose beyond the tolerance:
    /// restoring the fabric cannot meet the pose criterion there.
    slipped_beyond_tolerance: usize,
    /// Of those, the episodes whose perturbation move had already slipped beyond the tolerance
    /// when the servo started (the same episodes for every method: the perturbation runs before
    /// the method does). `1 - slipped_in_perturbation / episodes` bounds the success rate of any
    /// method that restores the fabric.
    slipped_in_perturbation: usize,
    /// Episodes whose first perturbation draw slipped beyond the tolerance and was drawn again
    /// (`--slipped-perturbation redraw`; 0 under `keep`).
    perturbations_redrawn: usize,
    /// Success over the other episodes, and its 95% interval.
    success_rate_without_slip: Option<f64>,
    success_ci95_without_slip: [f64; 2],
    /// Medians over the episodes of their network errors.
    #[serde(flatten)]
    network: NetworkError,
    episodes: Vec<Episode>,
}

#[derive(Debug, Serialize)]
struct Report {
    episodes: usize,
    seed: u64,
    scenario: Scenario,
    slipped_perturbation: SlippedPerturbation,
    latency_ms: f64,
    /// The controller configuration's source and its `gains.cnn_target`.
    config: String,
    cnn_target: String,
    methods: std::collections::BTreeMap<&'static str, MethodReport>,
}

/// What the hook does with each frame.
enum Perceiver {
    Model(Box<Definet>),
    Oracle,
}

type Cell = HalCell<LockstepCell>;

/// The camera, perception and bookkeeping, run before every controller step.
struct Loop {
    camera: Camera,
    perceiver: Perceiver,
    frame: Vec<u8>,
    target_frame: Vec<u8>,
    target: [Pose; NUM_ARMS],
    next_frame_ns: u64,
    frame_seq: u64,
    /// Corrections in flight: (due time, correction); at most a few.
    pending: Vec<(u64, PoseCorrection)>,
    seq: u64,
    perceive: bool,
    record_ssd: bool,
    ssd: Vec<f64>,
    inference_ns: Vec<u64>,
    /// Sums of |network - truth| per arm and frame: x-y mm, rz deg, count.
    perception_err: [f64; 3],
    /// The same, over the frames near the target only.
    perception_err_near: [f64; 3],
    /// Network minus truth per arm and frame (capture time; x m, y m, rz rad), arm A then B.
    signed_err: Vec<(u64, [f64; 3])>,
    /// The truth of the same frames (x m, y m, rz rad).
    truth: Vec<[f64; 3]>,
    /// The newest F/T readings the controller read (N, N m, sensor frame), arm A then B.
    wrench: [[f64; 6]; NUM_ARMS],
    error: Option<String>,
}

impl Loop {
    /// A `--record` capture of `world` now, rendered apart from the frames the method sees.
    fn capture(&mut self, world: &World, stored: &StoredImage) -> Capture {
        let mut frame = vec![0; self.frame.len()];
        self.camera
            .render(world.contact(), world.pads(), self.frame_seq, &mut frame);
        Capture::of_world(world, stored.store(&self.camera, &mut frame))
    }

    fn render(&mut self, world: &World) {
        self.camera.render(
            world.contact(),
            world.pads(),
            self.frame_seq,
            &mut self.frame,
        );
    }
}

impl CycleHook<Cell> for Loop {
    fn before_step(&mut self, _cycle: u64, now_ns: u64, cell: &Cell, inputs: &mut CycleInputs) {
        let world = cell.cell.bus().world();
        self.wrench = core::array::from_fn(|a| inputs.arms[a].ft.wrench.to_array());
        if let Some(i) = self.pending.iter().position(|(due, _)| *due <= now_ns) {
            inputs.correction = Some(self.pending.remove(i).1);
        }
        if now_ns < self.next_frame_ns {
            return;
        }
        self.next_frame_ns += FRAME_PERIOD_NS;
        self.frame_seq += 1;
        if !(self.perceive || self.record_ssd) {
            return;
        }
        self.render(world);
        if self.record_ssd {
            self.ssd.push(images::ssd(&self.target_frame, &self.frame));
        }
        if !self.perceive {
            return;
        }
        self.seq += 1;
        let mut c = PoseCorrection::new(self.seq);
        c.image_seq = self.frame_seq;
        c.image_stamp_ns = now_ns;
        c.publish_stamp_ns = now_ns + LATENCY_NS;
        let poses = ArmId::ALL.map(|a| world.flange_pose_base(a));
        match &mut self.perceiver {
            Perceiver::Oracle => {
                for a in ArmId::ALL {
                    c.delta[a.index()] = pose_delta(&poses[a.index()], &self.target[a.index()]);
                }
                c.valid = 1;
            }
            Perceiver::Model(m) => {
                let state = &inputs.arms;
                // What the controller would publish: measured poses and the F/T readings.
                let measured: [Pose; NUM_ARMS] =
                    core::array::from_fn(|a| world.model().pose(&state[a].joints.q_rad));
                let p = measured.map(|m| m.to_array());
                let f = core::array::from_fn(|a| state[a].ft.wrench.to_array());
                let t0 = Instant::now();
                match m.infer(&Frame::new(640, 480, &self.frame), &p, &f) {
                    Ok(out) if out.is_valid() => {
                        // How far the network is from the truth on this very frame: what
                        // separates perception from control when an episode fails.
                        for ((p, g), d) in poses.iter().zip(&self.target).zip(&out.delta) {
                            let t = pose_delta(p, g);
                            self.signed_err
                                .push((now_ns, [d[0] - t[0], d[1] - t[1], d[5] - t[5]]));
                            self.truth.push([t[0], t[1], t[5]]);
                            let mm = (d[0] - t[0]).hypot(d[1] - t[1]) * 1e3;
                            let deg = (d[5] - t[5]).abs().to_degrees();
                            self.perception_err[0] += mm;
                            self.perception_err[1] += deg;
                            self.perception_err[2] += 1.0;
                            if t[0].hypot(t[1]) * 1e3 <= NEAR_MM
                                && t[5].abs().to_degrees() <= NEAR_DEG
                            {
                                self.perception_err_near[0] += mm;
                                self.perception_err_near[1] += deg;
                                self.perception_err_near[2] += 1.0;
                            }
                        }
                        c.delta = out.delta;
                        c.valid = 1;
                    }
                    Ok(_) => {}
                    Err(e) => self.error = Some(e.to_string()),
                }
                self.inference_ns.push(t0.elapsed().as_nanos() as u64);
            }
        }
        self.pending.push((now_ns + LATENCY_NS, c));
    }
}

/// Uniform in [-1, 1) from a SplitMix64 stream.
fn unit(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

/// The perturbation of each arm in the cell frame: (dx mm, dy mm, drz deg); the episode's first
/// draw ([`perturbation_draw`] 0).
pub fn perturbation(scenario: Scenario, seed: u64) -> [[f64; 3]; 2] {
    perturbation_draw(scenario, seed, 0)
}

/// Draw `draw` of the episode's seeded perturbation stream: draw 0 is [`perturbation`], each
/// later one the next values of the same stream.
pub fn perturbation_draw(scenario: Scenario, seed: u64, draw: u32) -> [[f64; 3]; 2] {
    let mut s = seed ^ 0x005e_ed0f_5e12;
    let mut next = || match scenario {
        Scenario::Random => {
            core::array::from_fn(|_| [4.0 * unit(&mut s), 4.0 * unit(&mut s), 4.0 * unit(&mut s)])
        }
        Scenario::VerticalWrinkle => {
            let push = 3.0 + unit(&mut s).abs();
            [[push, 0.0, 0.0], [-push, 0.0, 0.0]]
        }
        Scenario::DiagonalWrinkle => {
            let push = 3.0 + unit(&mut s).abs();
            let shear = 2.5 + unit(&mut s).abs();
            [[push, shear, 2.0], [-push, -shear, -2.0]]
        }
    };
    let mut moves = next();
    for _ in 0..draw {
        moves = next();
    }
    moves
}

/// The goals of a perturbation: `moves` are pad moves on the table (cell frame: dx mm, dy mm,
/// drz deg), taken into each arm's base frame through its mounting (the bases are yawed, their
/// z stays vertical, so rz carries over).
pub fn perturbed_goals(
    target: &[Pose; NUM_ARMS],
    moves: &[[f64; 3]; NUM_ARMS],
) -> [Pose; NUM_ARMS] {
    let mut goal = *target;
    for arm in ArmId::ALL {
        let [dx, dy, drz] = moves[arm.index()];
        let d: nalgebra::Vector3<f64> = sim_hal::base_in_cell(arm).rotation.inverse()
            * nalgebra::Vector3::new(dx * 1e-3, dy * 1e-3, 0.0);
        let g = &mut goal[arm.index()];
        g.pos_m[0] += d.x;
        g.pos_m[1] += d.y;
        g.rot_rad[2] += drz.to_radians();
    }
    goal
}

fn command(kind: CommandKind, law: ServoLaw, goal: [Pose; NUM_ARMS]) -> OperatorCommand {
    let mut c = OperatorCommand::new(kind, 0);
    c.law = law as u8;
    c.goal = goal;
    c
}

fn run_cycles(r: &mut Runner<SimClock, Cell, NoMessages, Loop>, cycles: u64) {
    let stop = AtomicBool::new(false);
    r.run(
        &RunLimits {
            max_cycles: cycles,
            ..RunLimits::default()
        },
        &stop,
    );
}

fn errors(world: &World, target: &[Pose; NUM_ARMS]) -> ([f64; 2], [f64; 2]) {
    let mut mm = [0.0; 2];
    let mut deg = [0.0; 2];
    for a in ArmId::ALL {
        let d = pose_delta(&world.flange_pose_base(a), &target[a.index()]);
        mm[a.index()] = (d[0] * d[0] + d[1] * d[1]).sqrt() * 1e3;
        deg[a.index()] = d[5].abs().to_degrees();
    }
    (mm, deg)
}

/// A pose on the table, cell frame.
type Planar = nalgebra::Isometry2<f64>;

/// Distance of two poses on the table: x-y mm, |rz| deg.
fn planar_distance(a: &Planar, b: &Planar) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1e3,
        d.rotation.angle().abs().to_degrees(),
    )
}

/// `b`'s offset in `a`'s frame: `[dx mm, dy mm, drz deg]`.
fn planar_offset(a: &Planar, b: &Planar) -> [f64; 3] {
    let d = a.inverse() * b;
    [
        d.translation.vector.x * 1e3,
        d.translation.vector.y * 1e3,
        d.rotation.angle().to_degrees(),
    ]
}

/// Each pad's pose on the table and its patch's slip.
fn pads_and_slips(world: &World) -> [(Planar, Planar); NUM_ARMS] {
    core::array::from_fn(|i| {
        let p = &world.pads()[i];
        let s = world.contact().pad_slip(i);
        (
            Planar::new(
                nalgebra::Vector2::new(p.pos_cell_m[0], p.pos_cell_m[1]),
                p.rz_rad,
            ),
            Planar::new(s.shift_m.into(), s.turn_rad),
        )
    })
}

/// Per arm, a distance in mm and one in deg.
type PerArmMmDeg = ([f64; NUM_ARMS], [f64; NUM_ARMS]);

/// Whether some arm's distance is beyond the tolerance ([`TOL_MM`], [`TOL_DEG`]).
fn beyond_tolerance((mm, deg): &PerArmMmDeg) -> bool {
    mm.iter().any(|v| *v > TOL_MM) || deg.iter().any(|v| *v > TOL_DEG)
}

/// Per arm, from the pads and slips at the target and now: how far the slip moved the pad pose
/// that puts the fabric back where the target's lay (its distance from the target pose, mm and
/// deg), and the present pad's distance from that fabric-consistent pose.
fn slip_shift(
    at_target: &[(Planar, Planar); NUM_ARMS],
    now: &[(Planar, Planar); NUM_ARMS],
) -> (PerArmMmDeg, PerArmMmDeg) {
    let mut shift = ([0.0; 2], [0.0; 2]);
    let mut fabric_error = ([0.0; 2], [0.0; 2]);
    for (i, ((pad_t, slip_t), (pad_n, slip_n))) in at_target.iter().zip(now).enumerate() {
        // The pad pose whose patch lies where the target's patch lay.
        let fabric_pose = pad_t * slip_t * slip_n.inverse();
        (shift.0[i], shift.1[i]) = planar_distance(&fabric_pose, pad_t);
        (fabric_error.0[i], fabric_error.1[i]) = planar_distance(pad_n, &fabric_pose);
    }
    (shift, fabric_error)
}

/// Writes `--record`'s captures of `episodes` (taken out of them) into `dir`, one data-set
/// episode per servo episode.
fn write_record(
    dir: &std::path::Path,
    args: &Args,
    episodes: &mut [Episode],
) -> anyhow::Result<()> {
    let camera = CameraParams::default();
    let stored = StoredImage::new(&Camera::new(camera.clone())?, STORED_SIDE_PX);
    let mut w = DatasetWriter::create(dir, &stored)?;
    for (i, e) in episodes.iter_mut().enumerate() {
        let captures = std::mem::take(&mut e.captures);
        w.write_episode(
            &sim_hal::collect::Episode {
                index: i,
                captures,
                returned_max_height_m: 0.0,
                simulated_s: WINDOW_S,
            },
            usize::MAX,
        )?;
    }
    let record_at = RECORD_AT_S.map(|t| format!("{t}")).join(",");
    let meta = format!(
        "\"source\":\"vservo bench servo --record: per episode the flat target capture, then the closed loop's state at record_at_s of the servo run\",\"seed\":{},\"scenario\":\"{:?}\",\"record_at_s\":[{record_at}]",
        args.seed, args.scenario
    );
    let pairs = w.finish(&camera, &meta)?;
    eprintln!("bench servo: recorded {pairs} pairs into {}", dir.display());
    Ok(())
}

/// Each pad's [`planar_offset`] from its pose at the target.
fn offsets(
    at_target: &[(Planar, Planar); NUM_ARMS],
    now: &[(Planar, Planar); NUM_ARMS],
) -> [[f64; 3]; NUM_ARMS] {
    core::array::from_fn(|i| planar_offset(&at_target[i].0, &now[i].0))
}

/// The runner of one episode's closed loop.
type EpisodeRunner = Runner<SimClock, Cell, NoMessages, Loop>;

/// An episode's loop, armed, with the target captured on the flat cloth at the reference pose.
struct Armed {
    r: EpisodeRunner,
    target: [Pose; NUM_ARMS],
    at_target: [(Planar, Planar); NUM_ARMS],
    /// `--record`'s store and its captures so far (the target's).
    stored: Option<StoredImage>,
    captures: Vec<Capture>,
}

/// Builds the world of episode `seed`, arms the controller, lets the cloth settle and captures
/// the target: the part of an episode before its perturbation.
fn arm_and_capture(
    config: &Config,
    seed: u64,
    perceiver: Perceiver,
    record: bool,
) -> anyhow::Result<Armed> {
    let params = config.params();
    let world = World::new(WorldConfig {
        period_ns: params.period_ns,
        seed,
        ..WorldConfig::default()
    })?;
    let hook = Loop {
        camera: Camera::new(CameraParams::default())?,
        perceiver,
        frame: vec![0; 640 * 480],
        target_frame: vec![0; 640 * 480],
        target: [Pose::default(); NUM_ARMS],
        next_frame_ns: 0,
        frame_seq: 0,
        pending: Vec::with_capacity(8),
        seq: 0,
        perceive: false,
        record_ssd: false,
        ssd: Vec::new(),
        inference_ns: Vec::new(),
        perception_err: [0.0; 3],
        perception_err_near: [0.0; 3],
        signed_err: Vec::new(),
        truth: Vec::new(),
        wrench: [[0.0; 6]; NUM_ARMS],
        error: None,
    };
    let mut cell = HalCell::new(LockstepCell::new(world));
    cell.set_ft_bias(&params.ft_bias);
    let mut r = Runner::new(
        Controller::new(params),
        SimClock::at(1_000_000),
        cell,
        NoMessages,
        hook,
    );
    let zero = [Pose::default(); NUM_ARMS];
    run_cycles(&mut r, 2);
    r.controller
        .handle_command(&command(CommandKind::Arm, ServoLaw::Cnn, zero));
    // Enable (the drives take a few cycles per CiA 402 step), then let the cloth settle.
    run_cycles(&mut r, 1_000);
    if r.controller.mode() != ControllerMode::Enabled {
        bail!(
            "episode {seed}: the controller is {:?} after arming, expected Enabled",
            r.controller.mode()
        );
    }

    // The target: the flat cloth at the reference pose.
    let world = r.cell.cell.bus().world();
    let target = ArmId::ALL.map(|a| world.flange_pose_base(a));
    r.hook.target = target;
    let at_target = pads_and_slips(world);
    r.hook.render(r.cell.cell.bus().world());
    r.hook.target_frame.copy_from_slice(&r.hook.frame);
    let stored = record.then(|| StoredImage::new(&r.hook.camera, STORED_SIDE_PX));
    let mut captures = Vec::new();
    if let Some(st) = &stored {
        let mut frame = r.hook.target_frame.clone();
        let image = st.store(&r.hook.camera, &mut frame);
        captures.push(Capture::of_world(r.cell.cell.bus().world(), image));
    }
    if let Perceiver::Model(m) = &mut r.hook.perceiver {
        m.set_target_with_forces(&Frame::new(640, 480, &r.hook.target_frame), &r.hook.wrench)?;
    }
    Ok(Armed {
        r,
        target,
        at_target,
        stored,
        captures,
    })
}

/// Moves the pads by `moves` (cell frame: dx mm, dy mm, drz deg) with PBVS, until both arms
/// settle or [`PERTURB_S`], then stops and holds 0.3 s.
fn perturb(
    r: &mut EpisodeRunner,
    target: &[Pose; NUM_ARMS],
    moves: &[[f64; 3]; NUM_ARMS],
    seed: u64,
) -> anyhow::Result<()> {
    let goal = perturbed_goals(target, moves);
    let reply = r
        .controller
        .handle_command(&command(CommandKind::Servo, ServoLaw::Pbvs, goal));
    if reply.accepted == 0 {
        bail!(
            "episode {seed}: the perturbation goal was refused (reason {})",
            reply.reason
        );
    }
    // Until both arms settle at their goals (PBVS's last stage), at most PERTURB_S.
    let mut t = 0;
    while t < (PERTURB_S * 1e3) as u64
        && !(0..NUM_ARMS).all(|a| r.controller.laws().pbvs.settled(a))
    {
        run_cycles(r, 100);
        t += 100;
    }
    r.controller.handle_command(&command(
        CommandKind::Stop,
        ServoLaw::Cnn,
        [Pose::default(); NUM_ARMS],
    ));
    run_cycles(r, 300);
    Ok(())
}

/// Episode `seed` of the benchmark `args` asks for, `perceiver` closing the loop; `record`:
/// keep the `--record` captures.
fn episode(
    config: &Config,
    args: &Args,
    seed: u64,
    mut perceiver: Perceiver,
    inference_ns: &mut Vec<u64>,
    record: bool,
) -> anyhow::Result<Episode> {
    let params = config.params();
    let zero = [Pose::default(); NUM_ARMS];
    let mut draw = 0;
    // Arm, capture the target, perturb; again from the start with the next draw while the move
    // slipped the fabric beyond the tolerance and the policy says so.
    let (armed, moves, at_start, start_slip) = loop {
        let mut armed = arm_and_capture(config, seed, perceiver, record)?;
        let moves = perturbation_draw(args.scenario, seed, draw);
        perturb(&mut armed.r, &armed.target, &moves, seed)?;
        let at_start = pads_and_slips(armed.r.cell.cell.bus().world());
        let start_slip = slip_shift(&armed.at_target, &at_start).0;
        if args.slipped_perturbation == SlippedPerturbation::Keep
            || !beyond_tolerance(&start_slip)
            || draw + 1 == MAX_PERTURBATION_DRAWS
        {
            break (armed, moves, at_start, start_slip);
        }
        // The next draw's loop gets the same perceiver back (its target is set again there).
        perceiver = armed.r.hook.perceiver;
        draw += 1;
    };
    let Armed {
        mut r,
        target,
        at_target,
        stored,
        mut captures,
    } = armed;
    let world = r.cell.cell.bus().world();
    let (initial_mm, initial_deg) = errors(world, &target);
    let initial_height_mm = world.contact().max_height_m() * 1e3;
    let initial_offset = offsets(&at_target, &at_start);

    // Servo.
    r.hook.perceive = true;
    r.hook.record_ssd = true;
    let first_frame_ns = r.hook.next_frame_ns;
    let reply = r
        .controller
        .handle_command(&command(CommandKind::Servo, ServoLaw::Cnn, zero));
    if reply.accepted == 0 {
        bail!("episode {seed}: servo refused (reason {})", reply.reason);
    }
    let period_s = params.period_ns as f64 * 1e-9;
    let steps = (WINDOW_S / period_s) as u64;
    let check_every = 10;
    let mut within_since: Option<u64> = None;
    let mut converged_at = None;
    let mut fabric_within_since: Option<u64> = None;
    let mut fabric_converged_at = None;
    let mut k = 0;
    let mut digest = perception::model::Fnv::new();
    let mut record_at = RECORD_AT_S.iter().peekable();
    loop {
        if let Some(st) = &stored
            && record_at
                .next_if(|t| k as f64 * period_s >= **t - 1e-9)
                .is_some()
        {
            captures.push(r.hook.capture(r.cell.cell.bus().world(), st));
        }
        if k >= steps {
            break;
        }
        run_cycles(&mut r, check_every);
        k += check_every;
        for a in ArmId::ALL {
            for v in r.cell.cell.bus().world().true_q(a) {
                digest.write(&v.to_le_bytes());
            }
        }
        if let Some(e) = r.hook.error.take() {
            bail!("episode {seed}: inference failed: {e}");
        }
        let world = r.cell.cell.bus().world();
        let flat = world.contact().max_height_m() * 1e3 < TOL_HEIGHT_MM;
        let within = |(mm, deg): ([f64; 2], [f64; 2])| {
            flat && mm.iter().all(|v| *v <= TOL_MM) && deg.iter().all(|v| *v <= TOL_DEG)
        };
        // Servoing goes on to the end of the window: the final error is the error there.
        let hold = |ok: bool, since: &mut Option<u64>, at: &mut Option<f64>| {
            *since = if ok { since.or(Some(k)) } else { None };
            if at.is_none()
                && let Some(s) = *since
                && (k - s) as f64 * period_s >= HOLD_S
            {
                *at = Some(s as f64 * period_s);
            }
        };
        hold(
            within(errors(world, &target)),
            &mut within_since,
            &mut converged_at,
        );
        hold(
            within(slip_shift(&at_target, &pads_and_slips(world)).1),
            &mut fabric_within_since,
            &mut fabric_converged_at,
        );
    }
    let world = r.cell.cell.bus().world();
    let (final_mm, final_deg) = errors(world, &target);
    let at_end = pads_and_slips(world);
    let final_offset = offsets(&at_target, &at_end);
    let (slip_shift, fabric_error) = slip_shift(&at_target, &at_end);
    inference_ns.append(&mut r.hook.inference_ns);
    let settled = settled_error(&r.hook.signed_err, r.hook.next_frame_ns, SETTLED_S);
    let mean = |sum: &[f64; 3], k: usize| (sum[2] > 0.0).then(|| sum[k] / sum[2]);
    let network = NetworkError {
        perception_error_mm: mean(&r.hook.perception_err, 0),
        perception_error_deg: mean(&r.hook.perception_err, 1),
        perception_error_near_mm: mean(&r.hook.perception_err_near, 0),
        perception_error_near_deg: mean(&r.hook.perception_err_near, 1),
        settled_bias_mm: settled.map(|s| s[0]),
        settled_bias_deg: settled.map(|s| s[1]),
        settled_jitter_mm: settled.map(|s| s[2]),
        settled_jitter_deg: settled.map(|s| s[3]),
    };
    Ok(Episode {
        network,
        seed,
        perturbation: moves,
        perturbation_draw: draw,
        initial_error_mm: initial_mm,
        initial_error_deg: initial_deg,
        initial_max_height_mm: initial_height_mm,
        initial_offset,
        final_offset,
        trajectory_fnv: format!("{:016x}", digest.finish()),
        converged: converged_at.is_some(),
        time_to_converge_s: converged_at,
        fabric_converged: fabric_converged_at.is_some(),
        fabric_time_to_converge_s: fabric_converged_at,
        final_error_mm: final_mm,
        final_error_deg: final_deg,
        max_height_mm: world.contact().max_height_m() * 1e3,
        slip_shift_mm: slip_shift.0,
        slip_shift_deg: slip_shift.1,
        start_slip_shift_mm: start_slip.0,
        start_slip_shift_deg: start_slip.1,
        fabric_error_mm: fabric_error.0,
        fabric_error_deg: fabric_error.1,
        final_ssd: {
            let ssd = &r.hook.ssd;
            let last = &ssd[ssd.len().saturating_sub((HOLD_S * 60.0) as usize)..];
            last.iter().sum::<f64>() / last.len().max(1) as f64
        },
        ssd: std::mem::take(&mut r.hook.ssd),
        frames: (args.frames && !r.hook.truth.is_empty())
            .then(|| frame_rows(&r.hook.signed_err, &r.hook.truth, first_frame_ns)),
        captures,
    })
}

/// `--frames` rows from the per-frame errors and truths (arm A, arm B per frame).
fn frame_rows(errs: &[(u64, [f64; 3])], truth: &[[f64; 3]], start_ns: u64) -> Vec<[f64; 8]> {
    errs.iter()
        .zip(truth)
        .enumerate()
        .map(|(i, ((t_ns, e), t))| {
            let net = [t[0] + e[0], t[1] + e[1], t[2] + e[2]];
            [
                t_ns.saturating_sub(start_ns) as f64 * 1e-9,
                (i % NUM_ARMS) as f64,
                t[0] * 1e3,
                t[1] * 1e3,
                t[2].to_degrees(),
                net[0] * 1e3,
                net[1] * 1e3,
                net[2].to_degrees(),
            ]
        })
        .collect()
}

/// `[bias mm, bias deg, jitter mm, jitter deg]` of the worst arm over the frames captured in
/// the last `span_s` before `end_ns`: the mean error's x-y norm and |rz|, and the x-y and rz
/// standard deviations. `errs` alternates arm A, arm B per frame.
fn settled_error(errs: &[(u64, [f64; 3])], end_ns: u64, span_s: f64) -> Option<[f64; 4]> {
    let from = end_ns.saturating_sub((span_s * 1e9) as u64);
    let mut out = [0.0f64; 4];
    let mut any = false;
    for arm in 0..NUM_ARMS {
        let e: Vec<[f64; 3]> = errs
            .iter()
            .skip(arm)
            .step_by(NUM_ARMS)
            .filter(|(t, _)| *t >= from)
            .map(|(_, e)| *e)
            .collect();
        if e.len() < 2 {
            continue;
        }
        any = true;
        let n = e.len() as f64;
        let mean: [f64; 3] = core::array::from_fn(|k| e.iter().map(|v| v[k]).sum::<f64>() / n);
        let var: [f64; 3] = core::array::from_fn(|k| {
            e.iter().map(|v| (v[k] - mean[k]).powi(2)).sum::<f64>() / (n - 1.0)
        });
        out[0] = out[0].max(mean[0].hypot(mean[1]) * 1e3);
        out[1] = out[1].max(mean[2].abs().to_degrees());
        out[2] = out[2].max((var[0] + var[1]).sqrt() * 1e3);
        out[3] = out[3].max(var[2].sqrt().to_degrees());
    }
    any.then_some(out)
}

fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let i = ((values.len() as f64 - 1.0) * q).round() as usize;
    values[i]
}

/// Median and p95 of `values` (NaN, null in JSON, when there are none).
pub(crate) fn quantiles(mut values: Vec<f64>) -> Quantiles {
    Quantiles {
        median: quantile(&mut values, 0.5),
        p95: quantile(&mut values, 0.95),
    }
}

/// Wilson score interval for `k` successes out of `n`, 95%.
fn wilson(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (k, n, z) = (k as f64, n as f64, 1.959_964);
    let p = k / n;
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / (1.0 + z * z / n);
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}

fn summarise(episodes: Vec<Episode>, inference_ns: Vec<u64>) -> MethodReport {
    let n = episodes.len();
    let k = episodes.iter().filter(|e| e.converged).count();
    let k_fabric = episodes.iter().filter(|e| e.fabric_converged).count();
    let mm = episodes.iter().flat_map(|e| e.final_error_mm).collect();
    let deg = episodes.iter().flat_map(|e| e.final_error_deg).collect();
    let height = episodes.iter().map(|e| e.max_height_mm).collect();
    let mut times: Vec<f64> = episodes
        .iter()
        .filter_map(|e| e.time_to_converge_s)
        .collect();
    let inference_ms = (!inference_ns.is_empty())
        .then(|| quantiles(inference_ns.iter().map(|v| *v as f64 / 1e6).collect()));
    let network = NetworkError::median(&episodes.iter().map(|e| e.network).collect::<Vec<_>>());
    let slipped = |e: &Episode| beyond_tolerance(&(e.slip_shift_mm, e.slip_shift_deg));
    let n_slip = episodes.iter().filter(|e| slipped(e)).count();
    let n_slip_start = episodes
        .iter()
        .filter(|e| beyond_tolerance(&(e.start_slip_shift_mm, e.start_slip_shift_deg)))
        .count();
    let k_rest = episodes
        .iter()
        .filter(|e| !slipped(e) && e.converged)
        .count();
    MethodReport {
        fabric_error_mm: quantiles(episodes.iter().flat_map(|e| e.fabric_error_mm).collect()),
        fabric_error_deg: quantiles(episodes.iter().flat_map(|e| e.fabric_error_deg).collect()),
        slipped_beyond_tolerance: n_slip,
        slipped_in_perturbation: n_slip_start,
        perturbations_redrawn: episodes.iter().filter(|e| e.perturbation_draw > 0).count(),
        success_rate_without_slip: (n > n_slip).then(|| k_rest as f64 / (n - n_slip) as f64),
        success_ci95_without_slip: wilson(k_rest, n - n_slip),
        network,
        success_rate: k as f64 / n.max(1) as f64,
        success_ci95: wilson(k, n),
        fabric_success_rate: k_fabric as f64 / n.max(1) as f64,
        fabric_success_ci95: wilson(k_fabric, n),
        final_error_mm: quantiles(mm),
        final_error_deg: quantiles(deg),
        max_height_mm: quantiles(height),
        final_ssd: quantiles(episodes.iter().map(|e| e.final_ssd).collect()),
        final_ssd_above_oracle: None,
        time_to_converge_s: Median {
            median: (!times.is_empty()).then(|| quantile(&mut times, 0.5)),
        },
        inference_ms,
        episodes,
    }
}

fn log_episode(method: Method, i: usize, n: usize, e: &Episode) {
    eprintln!(
        "bench servo: {} episode {}/{n}: {} (from A {:.2} mm {:.2} deg, B {:.2} mm {:.2} deg, cloth {:.2} mm; final A {:.2} mm {:.2} deg, B {:.2} mm {:.2} deg, cloth {:.2} mm)",
        method.name(),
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
        None => Config::parse(CONTROLLER_CONFIG, "config/sim.toml (embedded)")?,
    };
    let mut methods = Vec::new();
    for m in &args.methods {
        methods.push(match m.as_str() {
            "cnn" => Method::Cnn,
            "oracle" => Method::Oracle,
            "no_ft" => Method::NoFt,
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
        let dir = match method {
            Method::Cnn => Some(args.model.clone().unwrap_or_else(|| SHIPPED_MODEL.into())),
            Method::NoFt => Some(
                args.no_ft_model
                    .clone()
                    .unwrap_or_else(|| NO_FT_MODEL.into()),
            ),
            Method::Oracle => None,
        };
        if let Some(d) = &dir
            && !d.join("encoder.onnx").exists()
        {
            eprintln!(
                "bench servo: skipping {}: no model in {}",
                method.name(),
                d.display()
            );
            continue;
        }
        let started = Instant::now();
        // Episodes are independent and each is deterministic in its seed: `--jobs` workers take
        // them in turn and the results are put back in seed order.
        let next = AtomicUsize::new(0);
        let slots: Mutex<Vec<Option<EpisodeRun>>> =
            Mutex::new((0..args.episodes).map(|_| None).collect());
        let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
        let jobs = args.jobs.clamp(1, args.episodes);
        std::thread::scope(|scope| {
            for _ in 0..jobs {
                scope.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= args.episodes || failure.lock().is_ok_and(|f| f.is_some()) {
                            return;
                        }
                        let seed = args.seed.wrapping_mul(1_000_003).wrapping_add(i as u64);
                        let run = || -> anyhow::Result<EpisodeRun> {
                            let perceiver = match &dir {
                                Some(d) => Perceiver::Model(Box::new(
                                    Definet::load(d, &LoadOptions::default())
                                        .with_context(|| format!("loading {}", d.display()))?,
                                )),
                                None => Perceiver::Oracle,
                            };
                            let mut ns = Vec::new();
                            let record = args.record.is_some() && dir.is_some();
                            let e = episode(&config, &args, seed, perceiver, &mut ns, record)?;
                            Ok((e, ns))
                        };
                        match run() {
                            Ok((e, ns)) => {
                                log_episode(method, i, args.episodes, &e);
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
        let mut episodes = Vec::with_capacity(args.episodes);
        let mut inference_ns = Vec::new();
        for slot in slots
            .into_inner()
            .map_err(|_| anyhow::anyhow!("an episode worker panicked"))?
        {
            let (e, mut ns) = slot.context("an episode worker stopped without a result")?;
            episodes.push(e);
            inference_ns.append(&mut ns);
        }
        eprintln!(
            "bench servo: {} took {:.0} s of wall time",
            method.name(),
            started.elapsed().as_secs_f64()
        );
        if let Some(root) = &args.record
            && dir.is_some()
        {
            write_record(&root.join(method.name()), &args, &mut episodes)?;
        }
        report
            .methods
            .insert(method.name(), summarise(episodes, inference_ns));
    }
    let oracle_ssd: Option<Vec<f64>> = report
        .methods
        .get("oracle")
        .map(|m| m.episodes.iter().map(|e| e.final_ssd).collect());
    if let Some(o) = &oracle_ssd {
        for (name, m) in report.methods.iter_mut() {
            if *name != "oracle" {
                m.final_ssd_above_oracle = Some(
                    m.episodes
                        .iter()
                        .zip(o)
                        .filter(|(e, o)| e.final_ssd > **o)
                        .count(),
                );
            }
        }
    }
    println!(
        "| method | success | 95% CI | final mm (median / p95) | final deg (median / p95) | cloth max mm (median / p95) | time to converge s (median) | network error mm / deg (median) | near the target |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (name, m) in &report.methods {
        println!(
            "| {name} | {:.2} | [{:.2}, {:.2}] | {:.3} / {:.3} | {:.3} / {:.3} | {:.2} / {:.2} | {} | {} | {} |",
            m.success_rate,
            m.success_ci95[0],
            m.success_ci95[1],
            m.final_error_mm.median,
            m.final_error_mm.p95,
            m.final_error_deg.median,
            m.final_error_deg.p95,
            m.max_height_mm.median,
            m.max_height_mm.p95,
            m.time_to_converge_s
                .median
                .map_or("-".into(), |t| format!("{t:.2}")),
            match (
                m.network.perception_error_mm,
                m.network.perception_error_deg
            ) {
                (Some(mm), Some(deg)) => format!("{mm:.2} / {deg:.2}"),
                _ => "-".into(),
            },
            match (
                m.network.perception_error_near_mm,
                m.network.perception_error_near_deg
            ) {
                (Some(mm), Some(deg)) => format!("{mm:.2} / {deg:.2}"),
                _ => "-".into(),
            }
        );
    }
    for (name, m) in &report.methods {
        if let (Some(bm), Some(bd), Some(jm), Some(jd)) = (
            m.network.settled_bias_mm,
            m.network.settled_bias_deg,
            m.network.settled_jitter_mm,
            m.network.settled_jitter_deg,
        ) {
            println!(
                "{name}: network error over the last {SETTLED_S} s (worst arm, median over episodes): bias {bm:.3} mm / {bd:.3} deg, jitter (sd over frames) {jm:.3} mm / {jd:.3} deg"
            );
        }
    }
    for (name, m) in &report.methods {
        println!(
            "{name}: {} of {} episodes slipped beyond the tolerance (the fabric-consistent pose of an arm is over {TOL_MM} mm or {TOL_DEG} deg from its target), {} of them in the perturbation move, before the servo started (a method that restores the fabric succeeds in at most {:.2}); success over the others {}; final error against the fabric-consistent pose (median / p95) {:.3} / {:.3} mm, {:.3} / {:.3} deg",
            m.slipped_beyond_tolerance,
            m.episodes.len(),
            m.slipped_in_perturbation,
            1.0 - m.slipped_in_perturbation as f64 / m.episodes.len().max(1) as f64,
            m.success_rate_without_slip.map_or("-".into(), |r| format!(
                "{r:.2} [{:.2}, {:.2}]",
                m.success_ci95_without_slip[0], m.success_ci95_without_slip[1]
            )),
            m.fabric_error_mm.median,
            m.fabric_error_mm.p95,
            m.fabric_error_deg.median,
            m.fabric_error_deg.p95,
        );
    }
    if let Some(m) = report.methods.values().next() {
        // The perturbation runs before the method: its draws are the same for every method.
        let n = m.episodes.len();
        let line = match args.slipped_perturbation {
            SlippedPerturbation::Redraw => format!(
                "in {} of {n} episodes the first move slipped the fabric under a pad beyond the tolerance and was drawn again (--slipped-perturbation redraw): {} draws in all, {} episodes still slipped after {MAX_PERTURBATION_DRAWS}",
                m.perturbations_redrawn,
                m.episodes
                    .iter()
                    .map(|e| e.perturbation_draw as usize + 1)
                    .sum::<usize>(),
                m.slipped_in_perturbation,
            ),
            SlippedPerturbation::Keep => format!(
                "in {} of {n} episodes the move slipped the fabric under a pad beyond the tolerance and the servo started from there (--slipped-perturbation keep)",
                m.slipped_in_perturbation,
            ),
        };
        println!("perturbation: {line}");
    }
    for (name, m) in &report.methods {
        let count = |f: fn(&Episode) -> bool| m.episodes.iter().filter(|e| f(e)).count();
        let fabric = count(|e| e.fabric_converged);
        let both = count(|e| e.converged && e.fabric_converged);
        println!(
            "{name}: the fabric put back where the target image has it and flat (the same criterion against each arm's fabric-consistent pose, the paper's task) in {fabric} of {} episodes: {:.2} [{:.2}, {:.2}]; {} met the pose criterion only, {} the fabric criterion only",
            m.episodes.len(),
            m.fabric_success_rate,
            m.fabric_success_ci95[0],
            m.fabric_success_ci95[1],
            count(|e| e.converged) - both,
            fabric - both,
        );
    }
    for (name, m) in &report.methods {
        println!(
            "{name}: final SSD to the target image (median / p95) {:.1} / {:.1}{}",
            m.final_ssd.median,
            m.final_ssd.p95,
            m.final_ssd_above_oracle.map_or(String::new(), |k| format!(
                "; above the oracle's in {k} of {} episodes",
                m.episodes.len()
            )),
        );
    }
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perturbation_draws_continue_the_episodes_stream() {
        for scenario in [
            Scenario::Random,
            Scenario::VerticalWrinkle,
            Scenario::DiagonalWrinkle,
        ] {
            // Draw 0 is the episode's perturbation as it always was; later draws differ from it
            // and from each other, and are the same every time.
            assert_eq!(perturbation_draw(scenario, 7, 0), perturbation(scenario, 7));
            let draws: Vec<_> = (0..4).map(|d| perturbation_draw(scenario, 7, d)).collect();
            for (i, a) in draws.iter().enumerate() {
                assert_eq!(*a, perturbation_draw(scenario, 7, i as u32));
                for b in &draws[i + 1..] {
                    assert_ne!(a, b, "{scenario:?}");
                }
            }
        }
        // Inside the random scenario's box: 4 mm, 4 mm, 4 deg per arm.
        for d in 0..MAX_PERTURBATION_DRAWS {
            for arm in perturbation_draw(Scenario::Random, 1_000_084, d) {
                assert!(arm.iter().all(|v| v.abs() < 4.0), "{arm:?}");
            }
        }
    }

    #[test]
    fn the_fabric_consistent_pose_undoes_the_slip() {
        // The target pad at (-0.09, 0) yawed 0.2 rad, no slip then; since then the patch
        // turned by -0.01 rad and shifted 1 mm along the pad's x.
        let pad_t = Planar::new(nalgebra::Vector2::new(-0.09, 0.0), 0.2);
        let slip = Planar::new(nalgebra::Vector2::new(0.001, 0.0), -0.01);
        let fabric_pose = pad_t * Planar::identity() * slip.inverse();
        // That pad pose puts the slipped patch exactly where the target's patch was.
        let (mm, deg) = planar_distance(&(fabric_pose * slip), &pad_t);
        assert!(mm < 1e-12 && deg < 1e-12, "{mm} mm {deg} deg");
        let (mm, deg) = planar_distance(&fabric_pose, &pad_t);
        assert!((deg - 0.01f64.to_degrees()).abs() < 1e-12, "{deg}");
        assert!((mm - 1.0).abs() < 0.01, "{mm}");
    }
}
