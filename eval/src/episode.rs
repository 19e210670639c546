//! One seeded episode of the servo benchmark, in lockstep ([`crate::lockstep`]).
//!
//! An episode: arm, capture the target on the flat cloth at the reference pose, perturb with a
//! PBVS move inside the task space ([`crate::perturbation`]), hold, then servo with the CNN law
//! for [`WINDOW_S`]. A move that slipped the fabric under a pad beyond the tolerance is drawn
//! again from the start of the episode by default ([`SlippedPerturbation`]). It succeeds when
//! both arms are within 0.5 mm and 0.5 deg of the target and the cloth's highest point is under
//! 1 mm, held for 0.5 s, within 7 s of simulated time ([`crate::criterion`]).
//!
//! Beside that pose criterion each episode records what the fabric's slip under the pads did to
//! it ([`crate::slip`]): the pad pose that would put the slipped fabric back where the target
//! image has it, its distance from the target, and the final error against it.

use anyhow::bail;
use hal::cell::ArmId;
use ipc_types::{CommandKind, ControllerMode, MAX_ARMS, OperatorCommand, Pose, ServoLaw};
use rt_controller::config::Config;
use rt_controller::controller::Controller;
use rt_controller::hal_io::HalCell;
use rt_controller::runner::{NoMessages, Runner, SimClock};
use serde::Serialize;
use sim_hal::camera::{Camera, CameraParams};
use sim_hal::collect::{Capture, StoredImage};
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

use crate::criterion::{self, HOLD_S, Hold, WINDOW_S};
use crate::lockstep::{LockstepRunner, Perceiver, Perception, command};
use crate::perturbation::{
    MAX_PERTURBATION_DRAWS, PERTURB_S, Scenario, SlippedPerturbation, perturbation_draw,
    perturbed_goals,
};
use crate::slip::{Planar, beyond_tolerance, offsets, pads_and_slips, slip_shift};
use crate::stats::quantile;

/// Side of the `--record` images, px: the collector's default, the shipped model's input.
pub const STORED_SIDE_PX: usize = 128;
/// The end of the window over which the settled network error is split into bias and jitter, s.
pub const SETTLED_S: f64 = 2.0;

/// Servo times (s from the servo start) at which `--record` captures the closed loop's state:
/// the perturbed start, the approach, and the settled end where the network's bias shows.
pub const RECORD_AT_S: [f64; 9] = [0.0, 0.25, 0.5, 1.0, 1.5, 2.5, 4.0, 5.5, WINDOW_S];

/// How the episodes of a run are posed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settings {
    pub scenario: Scenario,
    pub slipped_perturbation: SlippedPerturbation,
    /// Keep every frame's network output beside the truth (`frames` in the JSON).
    pub frames: bool,
    /// Keep the `--record` captures.
    pub record: bool,
}

/// The network's error against the simulator's truth, x-y mm and rz deg; all `None` for the
/// oracle. Per episode, and as medians over episodes in a [`MethodReport`].
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct NetworkError {
    /// Mean |network output - true r* - r| over the frames it saw.
    pub perception_error_mm: Option<f64>,
    pub perception_error_deg: Option<f64>,
    /// The same over the frames where the arm was within [`NEAR_MM`] and [`NEAR_DEG`] of its
    /// target: the error that decides where the loop settles.
    pub perception_error_near_mm: Option<f64>,
    pub perception_error_near_deg: Option<f64>,
    /// Over the last [`SETTLED_S`] of the window, the worst arm's error split into its mean
    /// (bias: what averaging corrections cannot remove) and its standard deviation over frames
    /// (jitter: what it can).
    pub settled_bias_mm: Option<f64>,
    pub settled_bias_deg: Option<f64>,
    pub settled_jitter_mm: Option<f64>,
    pub settled_jitter_deg: Option<f64>,
}

impl NetworkError {
    /// Field by field, the median over the episodes that have a value.
    pub fn median(all: &[NetworkError]) -> NetworkError {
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

/// One episode's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct Episode {
    pub seed: u64,
    /// The perturbation move servoed from, per arm in the cell frame: `[dx mm, dy mm, drz deg]`,
    /// and its draw of the episode's stream (0 = the first; more when earlier draws slipped, see
    /// [`SlippedPerturbation`]). The same for every method: it runs before the method does.
    pub perturbation: [[f64; 3]; 2],
    pub perturbation_draw: u32,
    /// After the perturbation, at the servo start.
    pub initial_error_mm: [f64; 2],
    pub initial_error_deg: [f64; 2],
    pub initial_max_height_mm: f64,
    /// Per arm, the pad's signed offset from its target pose on the table at the servo start and
    /// at the end of the window: `[dx mm, dy mm, drz deg]` of the pad in the target pad's frame.
    /// The distances above lose the direction; these show whether an arm stops short of its
    /// target or overshoots it.
    pub initial_offset: [[f64; 3]; 2],
    pub final_offset: [[f64; 3]; 2],
    /// FNV-1a of every joint position of both arms, every 10 ms of the servo phase: two runs
    /// with the same seed give the same digest exactly when their trajectories are identical.
    pub trajectory_fnv: String,
    pub converged: bool,
    pub time_to_converge_s: Option<f64>,
    /// The same criterion with each arm's pose judged against its fabric-consistent pose (see
    /// `slip_shift_mm`) instead of its target pose: the fabric back where the target image has
    /// it and flat, the paper's task. Without a slip the two criteria are the same.
    pub fabric_converged: bool,
    pub fabric_time_to_converge_s: Option<f64>,
    /// Per arm: translation error in x-y (mm) and rz error (deg) at the end of the window.
    pub final_error_mm: [f64; 2],
    pub final_error_deg: [f64; 2],
    pub max_height_mm: f64,
    /// Per arm, how far the fabric slipped under the pad (`sim_hal::cloth::PadSlip`) moved
    /// the pad pose that puts the fabric back as the target image shows it, away from the
    /// target pose: x-y mm and rz deg at the end of the window. A method that sees only the
    /// fabric (pads masked in the image, force/torque) aims there, not at the target.
    pub slip_shift_mm: [f64; 2],
    pub slip_shift_deg: [f64; 2],
    /// The same shift at the servo start: what the perturbation move's slip did. A method that
    /// sees only the fabric cannot reach the target pose from an episode whose start shift is
    /// beyond the tolerance; a shift that grows from here to the end was the servo run's own.
    pub start_slip_shift_mm: [f64; 2],
    pub start_slip_shift_deg: [f64; 2],
    /// Per arm, the final pad pose's distance from that fabric-consistent pose, mm and deg:
    /// how well the method put the fabric back, whatever the slip.
    pub fabric_error_mm: [f64; 2],
    pub fabric_error_deg: [f64; 2],
    /// The network's error against the truth in this episode.
    #[serde(flatten)]
    pub network: NetworkError,
    /// Mean SSD between target and current image over the last [`HOLD_S`] of the window.
    pub final_ssd: f64,
    /// SSD between target and current image, one per frame from the servo start.
    pub ssd: Vec<f64>,
    /// With `--frames`, for the model methods: per frame and arm, `[t s, arm (0 = A), true dx mm,
    /// dy mm, drz deg, network dx mm, dy mm, drz deg]`, the flange's `r* - r` in the arm's base
    /// frame; t is the capture time from the first camera tick of the servo run (within one
    /// frame period of the servo command).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<Vec<[f64; 8]>>,
    /// With `--record`: the target capture, then the captures at [`RECORD_AT_S`].
    #[serde(skip)]
    pub captures: Vec<Capture>,
}

/// `--frames` rows from the per-frame errors and truths (arm A, arm B per frame).
pub fn frame_rows(errs: &[(u64, [f64; 3])], truth: &[[f64; 3]], start_ns: u64) -> Vec<[f64; 8]> {
    errs.iter()
        .zip(truth)
        .enumerate()
        .map(|(i, ((t_ns, e), t))| {
            let net = [t[0] + e[0], t[1] + e[1], t[2] + e[2]];
            [
                t_ns.saturating_sub(start_ns) as f64 * 1e-9,
                (i % MAX_ARMS) as f64,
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
pub fn settled_error(errs: &[(u64, [f64; 3])], end_ns: u64, span_s: f64) -> Option<[f64; 4]> {
    let from = end_ns.saturating_sub((span_s * 1e9) as u64);
    let mut out = [0.0f64; 4];
    let mut any = false;
    for arm in 0..MAX_ARMS {
        let e: Vec<[f64; 3]> = errs
            .iter()
            .skip(arm)
            .step_by(MAX_ARMS)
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

/// Per arm, the translation error in x-y (mm) and the rz error (deg) of the true flange pose
/// to `target`.
pub fn errors(world: &World, target: &[Pose; MAX_ARMS]) -> ([f64; MAX_ARMS], [f64; MAX_ARMS]) {
    let mut mm = [0.0; MAX_ARMS];
    let mut deg = [0.0; MAX_ARMS];
    for a in ArmId::ALL {
        let e = criterion::servo_error(&world.flange_pose_base(a), &target[a.index()]);
        (mm[a.index()], deg[a.index()]) = criterion::distance(&e);
    }
    (mm, deg)
}

fn controller_command(kind: CommandKind, law: ServoLaw, goal: [Pose; MAX_ARMS]) -> OperatorCommand {
    let mut c = OperatorCommand::new(kind, 0);
    c.law = law as u8;
    c.goal = goal;
    c
}

/// An episode's loop, armed, with the target captured on the flat cloth at the reference pose.
struct Armed {
    r: LockstepRunner,
    at_target: [(Planar, Planar); MAX_ARMS],
    /// `--record`'s store and its captures so far (the target's).
    stored: Option<StoredImage>,
    captures: Vec<Capture>,
}

impl Armed {
    fn world(&self) -> &World {
        self.r.cell.cell.bus().world()
    }
}

/// Builds the world of episode `seed`, arms the controller, lets the cloth settle and captures
/// the target: the part of an episode before its perturbation.
fn arm_and_capture(
    config: &Config,
    seed: u64,
    mut perceiver: Perceiver,
    record: bool,
) -> anyhow::Result<Armed> {
    let params = config.params();
    let world = World::new(WorldConfig {
        period_ns: params.period_ns,
        seed,
        ..WorldConfig::default()
    })?;
    if let Perceiver::Node(n) = &mut perceiver {
        // The clock starts over with the world.
        n.reset();
    }
    let hook = Perception::new(Camera::new(CameraParams::default())?, perceiver);
    let mut cell = HalCell::new(LockstepCell::new(world));
    cell.set_ft_bias(&params.ft_bias);
    let mut r = Runner::new(
        Controller::new(params),
        SimClock::at(1_000_000),
        cell,
        NoMessages,
        hook,
    );
    let zero = [Pose::default(); MAX_ARMS];
    r.run_cycles(2);
    // Enable (the drives take a few cycles per CiA 402 step), then let the cloth settle.
    let reply = command(
        &mut r,
        controller_command(CommandKind::Arm, ServoLaw::Cnn, zero),
        1_000,
    )
    .map_err(|e| anyhow::anyhow!("episode {seed}: arming: {e}"))?;
    if reply.accepted == 0 || r.controller.mode() != ControllerMode::Enabled {
        bail!(
            "episode {seed}: the controller is {:?} after arming (reply reason {}), expected Enabled",
            r.controller.mode(),
            reply.reason
        );
    }

    // The target: the flat cloth at the reference pose, captured by perception as an operator's
    // CaptureTarget would (the frame stamped with the last cycle's time).
    let stamp_ns = r.controller.outputs().state.stamp_ns;
    let world = r.cell.cell.bus().world();
    let at_target = pads_and_slips(world);
    r.hook
        .capture_target(world, stamp_ns)
        .map_err(|e| anyhow::anyhow!("episode {seed}: capturing the target: {e}"))?;
    let stored = record.then(|| StoredImage::new(&r.hook.camera, STORED_SIDE_PX));
    let mut captures = Vec::new();
    if let Some(st) = &stored {
        let mut frame = r.hook.target_frame.clone();
        let image = st.store(&r.hook.camera, &mut frame);
        captures.push(Capture::of_world(r.cell.cell.bus().world(), image));
    }
    Ok(Armed {
        r,
        at_target,
        stored,
        captures,
    })
}

/// Moves the pads by `moves` (cell frame: dx mm, dy mm, drz deg) with PBVS, until both arms
/// settle or [`PERTURB_S`], then stops and holds 0.3 s.
fn perturb(r: &mut LockstepRunner, moves: &[[f64; 3]; MAX_ARMS], seed: u64) -> anyhow::Result<()> {
    let goal = perturbed_goals(&r.hook.target, moves);
    let check_every = 100;
    let reply = command(
        r,
        controller_command(CommandKind::Servo, ServoLaw::Pbvs, goal),
        check_every,
    )
    .map_err(|e| anyhow::anyhow!("episode {seed}: perturbing: {e}"))?;
    if reply.accepted == 0 {
        bail!(
            "episode {seed}: the perturbation goal was refused (reason {})",
            reply.reason
        );
    }
    // Until both arms settle at their goals (PBVS's last stage), at most PERTURB_S.
    let mut t = check_every;
    while t < (PERTURB_S * 1e3) as u64
        && !(0..MAX_ARMS).all(|a| r.controller.laws().pbvs.settled(a))
    {
        r.run_cycles(check_every);
        t += check_every;
    }
    command(
        r,
        controller_command(
            CommandKind::Stop,
            ServoLaw::Cnn,
            [Pose::default(); MAX_ARMS],
        ),
        300,
    )
    .map_err(|e| anyhow::anyhow!("episode {seed}: stopping the perturbation: {e}"))?;
    Ok(())
}

/// Episode `seed` posed by `settings`, `perceiver` closing the loop. Returns the episode and
/// the perceiver (for the next episode), and appends the wall time of every perception call to
/// `inference_ns`.
///
/// # Errors
/// When the world cannot be built, a command is refused, or perception fails.
pub fn run(
    config: &Config,
    settings: &Settings,
    seed: u64,
    mut perceiver: Perceiver,
    inference_ns: &mut Vec<u64>,
) -> anyhow::Result<(Episode, Perceiver)> {
    let params = config.params();
    let zero = [Pose::default(); MAX_ARMS];
    let mut draw = 0;
    // Arm, capture the target, perturb; again from the start with the next draw while the move
    // slipped the fabric beyond the tolerance and the policy says so.
    let (armed, moves, at_start, start_slip) = loop {
        let mut armed = arm_and_capture(config, seed, perceiver, settings.record)?;
        let moves = perturbation_draw(settings.scenario, seed, draw);
        perturb(&mut armed.r, &moves, seed)?;
        let at_start = pads_and_slips(armed.world());
        let start_slip = slip_shift(&armed.at_target, &at_start).0;
        if settings.slipped_perturbation == SlippedPerturbation::Keep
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
        at_target,
        stored,
        mut captures,
    } = armed;
    let target = r.hook.target;
    let world = r.cell.cell.bus().world();
    let (initial_mm, initial_deg) = errors(world, &target);
    let initial_height_mm = world.contact().max_height_m() * 1e3;
    let initial_offset = offsets(&at_target, &at_start);

    // Servo.
    r.hook.perceive = true;
    r.hook.record_ssd = true;
    let first_frame_ns = r.hook.next_frame_ns;
    r.send(controller_command(CommandKind::Servo, ServoLaw::Cnn, zero));
    let period_s = params.period_ns as f64 * 1e-9;
    let steps = (WINDOW_S / period_s) as u64;
    let check_every = 10;
    let mut pose_hold = Hold::default();
    let mut fabric_hold = Hold::default();
    let mut k = 0;
    let mut digest = perception::model::Fnv::new();
    let mut record_at = RECORD_AT_S.iter().peekable();
    loop {
        if let Some(st) = &stored
            && record_at
                .next_if(|t| k as f64 * period_s >= **t - 1e-9)
                .is_some()
        {
            let world = r.cell.cell.bus().world();
            let mut frame = r.hook.render_copy(world);
            captures.push(Capture::of_world(
                world,
                st.store(&r.hook.camera, &mut frame),
            ));
        }
        if k >= steps {
            break;
        }
        r.run_cycles(check_every);
        if k == 0 {
            match r.take_reply() {
                Some(reply) if reply.accepted == 1 => {}
                Some(reply) => bail!("episode {seed}: servo refused (reason {})", reply.reason),
                None => bail!("episode {seed}: no reply to the servo command"),
            }
        }
        k += check_every;
        for a in ArmId::ALL {
            for v in r.cell.cell.bus().world().true_q(a) {
                digest.write(&v.to_le_bytes());
            }
        }
        if let Some(e) = r.hook.error.take() {
            bail!("episode {seed}: perception failed: {e}");
        }
        let world = r.cell.cell.bus().world();
        let height_mm = world.contact().max_height_m() * 1e3;
        // Servoing goes on to the end of the window: the final error is the error there.
        let t_s = k as f64 * period_s;
        let (mm, deg) = errors(world, &target);
        pose_hold.sample(t_s, criterion::all_within(&mm, &deg, height_mm));
        let (fmm, fdeg) = slip_shift(&at_target, &pads_and_slips(world)).1;
        fabric_hold.sample(t_s, criterion::all_within(&fmm, &fdeg, height_mm));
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
    let episode = Episode {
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
        converged: pose_hold.converged_at_s().is_some(),
        time_to_converge_s: pose_hold.converged_at_s(),
        fabric_converged: fabric_hold.converged_at_s().is_some(),
        fabric_time_to_converge_s: fabric_hold.converged_at_s(),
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
        frames: (settings.frames && !r.hook.truth.is_empty())
            .then(|| frame_rows(&r.hook.signed_err, &r.hook.truth, first_frame_ns)),
        captures,
    };
    Ok((episode, r.hook.perceiver))
}
