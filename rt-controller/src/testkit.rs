//! Test fixtures: an in-memory CiA 402 cell that integrates commanded velocities exactly,
//! a perfect-correction source, and a harness around [`Runner`].

use std::sync::atomic::AtomicBool;

use hal::cia402::{self, Device};
use hal::kinematics::{ArmModel, IkOptions, reference};
use hal::{CellBus, ErrorKind};
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::{
    CommandKind, MAX_ARMS, NUM_JOINTS, OperatorCommand, POSE_DIM, Pose, PoseCorrection,
    SCHEMA_VERSION, ServoLaw, Wrench,
};

use crate::config::{Config, Params};
use crate::controller::{Controller, CycleInputs, FeatureObservation};
use crate::hal_io::HalCell;
use crate::kinematics::{PoseVec, coord_add, coord_delta};
use crate::runner::{CycleHook, NoMessages, RunLimits, Runner, SimClock};

/// The shipped config text.
pub fn sim_text() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/sim.toml"))
        .expect("config/sim.toml")
}

/// Params of the shipped config after `edit` on its text.
pub fn params_with(edit: impl Fn(String) -> String) -> Params {
    Config::parse(&edit(sim_text()), "test.toml")
        .expect("valid test config")
        .params()
}

/// Joint positions putting arm `a` at `reference + offset`.
pub fn q_at(a: usize, offset: &PoseVec) -> [f64; NUM_JOINTS] {
    let model = ArmModel::vs068();
    let r = reference::POSES[a].to_array();
    let pose = Pose::from_array(coord_add(&r, offset));
    model
        .ik_pose(
            &pose,
            &reference::ik_seed(&reference::POSES[a]),
            &IkOptions::default(),
        )
        .expect("reachable start")
}

/// An exact plant: drives follow CiA 402, positions integrate the target velocity.
#[derive(Debug)]
pub struct PlantBus {
    pub devices: [[Device; NUM_JOINTS]; MAX_ARMS],
    pub q: [[f64; NUM_JOINTS]; MAX_ARMS],
    pub qd: [[f64; NUM_JOINTS]; MAX_ARMS],
    pub period_ns: u64,
    pub t_ns: u64,
    pub wrench: [Wrench; MAX_ARMS],
    pub counter: u32,
    /// Sensors whose sample counter moves (false: a sensor that never delivers a sample).
    pub ft_live: [bool; MAX_ARMS],
}

impl PlantBus {
    pub fn new(q0: [[f64; NUM_JOINTS]; MAX_ARMS], period_ns: u64) -> Self {
        let mut d = Device::new();
        d.boot();
        Self {
            devices: [[d; NUM_JOINTS]; MAX_ARMS],
            q: q0,
            qd: [[0.0; NUM_JOINTS]; MAX_ARMS],
            period_ns,
            t_ns: 0,
            wrench: [Wrench::default(); MAX_ARMS],
            counter: 0,
            ft_live: [true; MAX_ARMS],
        }
    }
}

impl CellBus for PlantBus {
    type Error = ErrorKind;
    fn exchange(&mut self, o: &BusOutputs, i: &mut BusInputs) -> Result<(), ErrorKind> {
        let dt = self.period_ns as f64 * 1e-9;
        self.t_ns = o.stamp_ns;
        self.counter = self.counter.wrapping_add(1);
        for a in 0..MAX_ARMS {
            for j in 0..NUM_JOINTS {
                let dev = &mut self.devices[a][j];
                dev.apply(o.drives[a][j].controlword);
                let v = if dev.state() == cia402::State::OperationEnabled {
                    o.drives[a][j].target_velocity_rad_s
                } else {
                    0.0
                };
                self.q[a][j] += v * dt;
                self.qd[a][j] = v;
                i.drives[a][j].statusword = dev.statusword();
                i.drives[a][j].position_rad = self.q[a][j];
                i.drives[a][j].velocity_rad_s = v;
            }
            i.ft[a].wrench = self.wrench[a];
            if self.ft_live[a] {
                i.ft[a].sample_counter = self.counter;
            }
        }
        i.schema_version = SCHEMA_VERSION;
        i.applied_seq = o.seq;
        i.stamp_ns = o.stamp_ns;
        Ok(())
    }
}

/// Capacity of the true-pose ring of [`PerfectCorrections`].
const TRUTH: usize = 256;

/// Publishes the true pose error `goal - r_true(t_image)` every `every` cycles, with an image
/// `latency_ns` old. Fixed-size state: no allocation per cycle.
#[derive(Debug, Clone)]
pub struct PerfectCorrections {
    pub goal: [PoseVec; MAX_ARMS],
    pub every: u64,
    pub latency_cycles: usize,
    pub enabled: bool,
    /// Replaces the delta of the next correction (NaN tests, out-of-box tests).
    pub override_delta: Option<[[f64; POSE_DIM]; MAX_ARMS]>,
    pub start_after: u64,
    truth: [[PoseVec; MAX_ARMS]; TRUTH],
    stamps: [u64; TRUTH],
    n: usize,
    seq: u64,
    model: ArmModel,
    /// Commands to inject at a cycle.
    pub commands: [Option<(u64, OperatorCommand)>; 4],
    /// Features handed to the controller every cycle while set (IBVS).
    pub features: Option<FeatureObservation>,
}

impl PerfectCorrections {
    pub fn new(goal: [PoseVec; MAX_ARMS]) -> Self {
        Self {
            goal,
            every: 16,
            latency_cycles: 30,
            enabled: true,
            override_delta: None,
            start_after: 0,
            truth: [[[0.0; POSE_DIM]; MAX_ARMS]; TRUTH],
            stamps: [0; TRUTH],
            n: 0,
            seq: 0,
            model: ArmModel::vs068(),
            commands: [None; 4],
            features: None,
        }
    }
}

impl<K> CycleHook<K> for PerfectCorrections {
    fn before_step(&mut self, cycle: u64, now_ns: u64, _cell: &K, inputs: &mut CycleInputs) {
        // The truth at this cycle's sample time is what the controller's feedback says.
        let slot = self.n % TRUTH;
        for a in 0..MAX_ARMS {
            self.truth[slot][a] = self.model.pose(&inputs.arms[a].joints.q_rad).to_array();
        }
        self.stamps[slot] = now_ns;
        self.n += 1;
        if self.features.is_some() {
            inputs.features = self.features;
        }
        for c in self.commands.iter_mut() {
            if let Some((at, cmd)) = c
                && *at == cycle
            {
                inputs.command = Some(*cmd);
                *c = None;
            }
        }
        if !self.enabled || cycle < self.start_after || !cycle.is_multiple_of(self.every) {
            return;
        }
        if self.n <= self.latency_cycles {
            return;
        }
        let old = (self.n - 1 - self.latency_cycles) % TRUTH;
        let mut c = PoseCorrection::new(self.seq + 1);
        self.seq += 1;
        c.valid = 1;
        c.image_stamp_ns = self.stamps[old];
        c.publish_stamp_ns = now_ns;
        for a in 0..MAX_ARMS {
            c.delta[a] = coord_delta(&self.truth[old][a], &self.goal[a]);
        }
        if let Some(d) = self.override_delta.take() {
            c.delta = d;
        }
        inputs.correction = Some(c);
    }
}

/// A runner over the exact plant with perfect corrections.
pub type TestRunner = Runner<SimClock, HalCell<PlantBus>, NoMessages, PerfectCorrections>;

/// A runner with both arms at `reference + start[a]`, correcting toward `reference + goal[a]`.
pub fn runner(p: Params, start: [PoseVec; MAX_ARMS], goal: [PoseVec; MAX_ARMS]) -> TestRunner {
    let q0 = [q_at(0, &start[0]), q_at(1, &start[1])];
    let bus = PlantBus::new(q0, p.period_ns);
    let goals = [0, 1].map(|a| coord_add(&reference::POSES[a].to_array(), &goal[a]));
    let clock = SimClock::at(1_000_000_000);
    let arms = p.arm_count;
    Runner::new(
        Controller::new(p),
        clock,
        HalCell::with_arms(bus, arms),
        NoMessages,
        PerfectCorrections::new(goals),
    )
}

/// An operator command.
pub fn command(kind: CommandKind, law: ServoLaw) -> OperatorCommand {
    let mut c = OperatorCommand::new(kind, 0);
    c.law = law as u8;
    c
}

/// Runs `cycles` cycles, calling `each` after every one.
pub fn run_cycles(r: &mut TestRunner, cycles: u64, mut each: impl FnMut(&TestRunner)) {
    let stop = AtomicBool::new(false);
    let limits = RunLimits {
        max_cycles: 1,
        ..RunLimits::default()
    };
    for _ in 0..cycles {
        r.run(&limits, &stop);
        each(r);
    }
}

/// Arms the drives and starts `law`; runs until servoing (or holding for want of input).
pub fn arm_and_servo(r: &mut TestRunner, law: ServoLaw, goal: Option<[Pose; MAX_ARMS]>) {
    let reply = r.controller.handle_command(&command(CommandKind::Arm, law));
    assert_eq!(reply.accepted, 1, "arm refused: {reply:?}");
    run_cycles(r, 10, |_| {});
    let mut cmd = command(CommandKind::Servo, law);
    if let Some(g) = goal {
        cmd.goal = g;
    }
    let reply = r.controller.handle_command(&cmd);
    assert_eq!(reply.accepted, 1, "servo refused: {reply:?}");
}
