//! The closed loop in one process, in simulated time: the shipped controller, the shipped
//! perception core, and the simulated camera and world, stepped together.
//!
//! [`Perception`] is the [`CycleHook`] that stands in for the two other processes of a real run:
//! - the camera: at every 60 fps tick of simulated time it renders the world into a
//!   [`FrameHeader`] + Mono8 payload, exactly what `sim-world` publishes on `camera/image`;
//! - the perception process: after each controller step it hands the state the controller
//!   published ([`CycleOutputs::state`]) to the perception core ([`perception::node::Node`]), and
//!   the frame of this tick to the core's `on_frame`, which matches it to the state at its
//!   capture time, runs the model and returns the correction;
//! - the transport: the correction reaches the controller's inputs [`LATENCY_NS`] of simulated
//!   time after the frame's capture (the modelled inference and IPC latency), so that a run is
//!   bit-identical for the same seed whatever the host does. The real inference time is
//!   measured and reported beside the results.
//!
//! Operator commands take the controller's one command path ([`CycleInputs::command`], the
//! reply in [`CycleOutputs::reply`]): [`command`] queues one for the next cycle.
//!
//! The oracle ([`Perceiver::Oracle`]) replaces the core by the simulator's true pose error at the
//! frame's capture time, with the same latency: what the controller does with perfect perception.

use hal::cell::ArmId;
use hal::kinematics::pose_delta;
use ipc_types::{
    CommandKind, CommandReply, FrameHeader, MAX_ARMS, OperatorCommand, Pose, PoseCorrection,
};
use perception::node::Node;
use rt_controller::controller::{CycleInputs, CycleOutputs};
use rt_controller::hal_io::HalCell;
use rt_controller::runner::{CycleHook, NoMessages, Runner, SimClock};
use sim_hal::camera::Camera;
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::World;
use std::time::Instant;

use crate::images;

/// Image capture to correction at the controller, simulated.
pub const LATENCY_NS: u64 = 12_000_000;
/// The camera's period: 60 fps.
pub const FRAME_PERIOD_NS: u64 = 1_000_000_000 / 60;
/// "Near the target" for the network-error column: within 1 mm and 1 deg (twice the tolerance).
pub const NEAR_MM: f64 = 1.0;
pub const NEAR_DEG: f64 = 1.0;

/// The cell the controller runs on in lockstep.
pub type Cell = HalCell<LockstepCell>;
/// A lockstep run: the controller's runner on a simulated clock with [`Perception`] as its hook.
pub type LockstepRunner = Runner<SimClock, Cell, NoMessages, Perception>;

/// What closes the loop.
#[derive(Debug)]
pub enum Perceiver {
    /// The shipped perception core with its model.
    Node(Box<Node>),
    /// The simulator's truth.
    Oracle,
}

/// The camera, perception and bookkeeping of a lockstep run (see the module docs).
#[derive(Debug)]
pub struct Perception {
    pub camera: Camera,
    pub perceiver: Perceiver,
    /// The newest rendered frame and its header.
    frame: Vec<u8>,
    header: FrameHeader,
    /// A frame rendered before this cycle's step, to be perceived after it.
    frame_due: bool,
    /// The true flange poses at the frame's capture (base frames).
    truth_at_frame: [Pose; MAX_ARMS],
    pub target_frame: Vec<u8>,
    /// The true flange poses at the target's capture.
    pub target: [Pose; MAX_ARMS],
    pub next_frame_ns: u64,
    frame_seq: u64,
    /// Corrections in flight: (due time, correction); at most a few.
    pending: Vec<(u64, PoseCorrection)>,
    oracle_seq: u64,
    /// Perceive the frames (servo phase); otherwise they are only counted.
    pub perceive: bool,
    /// Record the SSD of each frame to the target frame.
    pub record_ssd: bool,
    pub ssd: Vec<f64>,
    /// Wall time of each perception call, ns.
    pub inference_ns: Vec<u64>,
    /// Sums of |network - truth| per arm and frame: x-y mm, rz deg, count.
    pub perception_err: [f64; 3],
    /// The same, over the frames near the target only.
    pub perception_err_near: [f64; 3],
    /// Network minus truth per arm and frame (capture time; x m, y m, rz rad), arm A then B.
    pub signed_err: Vec<(u64, [f64; 3])>,
    /// The truth of the same frames (x m, y m, rz rad).
    pub truth: Vec<[f64; 3]>,
    /// The first perception failure, if any.
    pub error: Option<String>,
}

impl Perception {
    /// A hook with `perceiver`, the camera `camera` and nothing in flight.
    pub fn new(camera: Camera, perceiver: Perceiver) -> Self {
        let pixels = camera.pixel_count();
        Self {
            camera,
            perceiver,
            frame: vec![0; pixels],
            header: FrameHeader::default(),
            frame_due: false,
            truth_at_frame: [Pose::default(); MAX_ARMS],
            target_frame: vec![0; pixels],
            target: [Pose::default(); MAX_ARMS],
            next_frame_ns: 0,
            frame_seq: 0,
            pending: Vec::with_capacity(8),
            oracle_seq: 0,
            perceive: false,
            record_ssd: false,
            ssd: Vec::new(),
            inference_ns: Vec::new(),
            perception_err: [0.0; 3],
            perception_err_near: [0.0; 3],
            signed_err: Vec::new(),
            truth: Vec::new(),
            error: None,
        }
    }

    /// The newest rendered frame (Mono8, the camera's size).
    pub fn frame(&self) -> &[u8] {
        &self.frame
    }

    fn render(&mut self, world: &World, stamp_ns: u64) {
        self.camera.render(
            world.contact(),
            world.pads(),
            self.frame_seq,
            &mut self.frame,
        );
        let p = self.camera.params();
        self.header = FrameHeader::mono8(
            p.width_px as u32,
            p.height_px as u32,
            self.frame_seq,
            stamp_ns,
        );
        self.truth_at_frame = ArmId::ALL.map(|a| world.flange_pose_base(a));
    }

    /// A frame of `world` rendered apart from the frames the method sees (`--record`).
    pub fn render_copy(&mut self, world: &World) -> Vec<u8> {
        let mut frame = vec![0; self.frame.len()];
        self.camera
            .render(world.contact(), world.pads(), self.frame_seq, &mut frame);
        frame
    }

    /// Captures the target now (`stamp_ns`: the last cycle's time): the world's frame becomes
    /// the target image, the true flange poses the target poses, and the perception core is
    /// given the frame and asked to capture it, as an operator's CaptureTarget does.
    ///
    /// # Errors
    /// When the core refuses the capture (its reason) or its model fails.
    pub fn capture_target(&mut self, world: &World, stamp_ns: u64) -> Result<(), String> {
        // The frame of the last camera tick's sequence number (the renderer's noise seed).
        self.render(world, stamp_ns);
        self.target_frame.copy_from_slice(&self.frame);
        self.target = self.truth_at_frame;
        if let Perceiver::Node(n) = &mut self.perceiver {
            n.on_frame(&self.header, &self.frame)
                .map_err(|e| e.to_string())?;
            let reply = n
                .on_command(
                    &OperatorCommand::new(CommandKind::CaptureTarget, 0),
                    Some((&self.header, &self.frame)),
                )
                .map_err(|e| e.to_string())?;
            if reply.accepted == 0 {
                return Err(format!(
                    "perception refused the target capture (reason {})",
                    reply.reason
                ));
            }
        }
        Ok(())
    }

    /// The network's error against the truth on this frame, for the report.
    fn score(&mut self, now_ns: u64, delta: &[[f64; 6]; MAX_ARMS]) {
        for ((p, g), d) in self.truth_at_frame.iter().zip(&self.target).zip(delta) {
            let t = pose_delta(p, g);
            self.signed_err
                .push((now_ns, [d[0] - t[0], d[1] - t[1], d[5] - t[5]]));
            self.truth.push([t[0], t[1], t[5]]);
            let mm = (d[0] - t[0]).hypot(d[1] - t[1]) * 1e3;
            let deg = (d[5] - t[5]).abs().to_degrees();
            self.perception_err[0] += mm;
            self.perception_err[1] += deg;
            self.perception_err[2] += 1.0;
            if t[0].hypot(t[1]) * 1e3 <= NEAR_MM && t[5].abs().to_degrees() <= NEAR_DEG {
                self.perception_err_near[0] += mm;
                self.perception_err_near[1] += deg;
                self.perception_err_near[2] += 1.0;
            }
        }
    }
}

impl CycleHook<Cell> for Perception {
    fn before_step(&mut self, _cycle: u64, now_ns: u64, cell: &Cell, inputs: &mut CycleInputs) {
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
        self.render(cell.cell.bus().world(), now_ns);
        if self.record_ssd {
            self.ssd.push(images::ssd(&self.target_frame, &self.frame));
        }
        self.frame_due = self.perceive;
    }

    fn after_step(&mut self, _cycle: u64, now_ns: u64, _cell: &Cell, out: &CycleOutputs) {
        if let Perceiver::Node(n) = &mut self.perceiver {
            n.on_state(&out.state, now_ns);
        }
        if !std::mem::take(&mut self.frame_due) {
            return;
        }
        let correction = match &mut self.perceiver {
            Perceiver::Oracle => {
                self.oracle_seq += 1;
                let mut c = PoseCorrection::new(self.oracle_seq);
                c.image_seq = self.header.seq;
                c.image_stamp_ns = self.header.stamp_ns;
                for a in 0..MAX_ARMS {
                    c.delta[a] = pose_delta(&self.truth_at_frame[a], &self.target[a]);
                }
                c.valid = 1;
                Some(c)
            }
            Perceiver::Node(n) => {
                let t0 = Instant::now();
                let r = n.on_frame(&self.header, &self.frame);
                self.inference_ns.push(t0.elapsed().as_nanos() as u64);
                match r {
                    Ok(c) => c,
                    Err(e) => {
                        self.error.get_or_insert(e.to_string());
                        None
                    }
                }
            }
        };
        if let Some(mut c) = correction {
            if c.valid == 1 && matches!(self.perceiver, Perceiver::Node(_)) {
                self.score(self.header.stamp_ns, &c.delta);
            }
            c.publish_stamp_ns = self.header.stamp_ns + LATENCY_NS;
            self.pending.push((c.publish_stamp_ns, c));
        }
    }
}

/// Sends `cmd` and runs `cycles` cycles (at least one); returns the controller's reply.
///
/// # Errors
/// When no reply came (the controller answers every command in the cycle that carries it).
pub fn command(
    r: &mut LockstepRunner,
    cmd: OperatorCommand,
    cycles: u64,
) -> Result<CommandReply, String> {
    r.send(cmd);
    r.run_cycles(cycles.max(1));
    r.take_reply().ok_or_else(|| {
        format!(
            "no reply to command {:?} after {} cycles",
            CommandKind::from_code(cmd.kind),
            cycles.max(1)
        )
    })
}
