//! The controller's full loop body against sim-hal's `LockstepCell` (the simulated world
//! stepping in process, one control period per bus exchange):
//! - zero heap allocations over 100,000 cycles after start-up, IPC publish included;
//! - with a perfect correction (the simulator's true pose error), both arms reach r* from
//!   anywhere in the task space to within 0.05 mm and 0.05 deg.

use hal::alloc_count::allocations_during;
use hal::cell::ArmId;
use hal::kinematics::{IkOptions, reference};
use ipc_types::{
    CommandKind, ControllerMode, MAX_ARMS, OperatorCommand, POSE_DIM, Pose, PoseCorrection,
    ServoLaw,
};
use rt_controller::config::{Config, Params};
use rt_controller::controller::{Controller, CycleInputs};
use rt_controller::hal_io::HalCell;
use rt_controller::kinematics::{PoseVec, coord_add, coord_delta};
use rt_controller::runner::{CellIo, CycleHook, MessageIo, NoMessages, Runner, SimClock};
use sim_hal::contact::SpringContact;
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

#[global_allocator]
static ALLOC: hal::alloc_count::Counting = hal::alloc_count::Counting;

// ---- fixtures ----

fn params() -> Params {
    Config::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/sim.toml"
    )))
    .expect("shipped config valid")
    .params()
}

type Sim<C> = HalCell<LockstepCell<C>>;

/// Perfect corrections from the world's ground truth: every `every` cycles, the true pose
/// error `goal - r_true(t_image)` of an image `latency` cycles old. Fixed-size state.
struct Oracle {
    goal: [PoseVec; MAX_ARMS],
    every: u64,
    latency: usize,
    ring: [[PoseVec; MAX_ARMS]; 64],
    stamps: [u64; 64],
    n: usize,
    seq: u64,
}

impl Oracle {
    fn new(goal: [PoseVec; MAX_ARMS]) -> Self {
        Self {
            goal,
            every: 16,
            latency: 30,
            ring: [[[0.0; POSE_DIM]; MAX_ARMS]; 64],
            stamps: [0; 64],
            n: 0,
            seq: 0,
        }
    }
}

impl<C: sim_hal::contact::ContactModel> CycleHook<Sim<C>> for Oracle {
    fn before_step(&mut self, cycle: u64, now_ns: u64, cell: &Sim<C>, inputs: &mut CycleInputs) {
        let world = cell.cell.bus().world();
        let slot = self.n % 64;
        for arm in ArmId::ALL {
            self.ring[slot][arm.index()] = world.flange_pose_base(arm).to_array();
        }
        self.stamps[slot] = now_ns;
        self.n += 1;
        if !cycle.is_multiple_of(self.every) || self.n <= self.latency {
            return;
        }
        let old = (self.n - 1 - self.latency) % 64;
        self.seq += 1;
        let mut c = PoseCorrection::new(self.seq);
        c.valid = 1;
        c.image_stamp_ns = self.stamps[old];
        c.publish_stamp_ns = now_ns;
        for a in 0..MAX_ARMS {
            c.delta[a] = coord_delta(&self.ring[old][a], &self.goal[a]);
        }
        inputs.correction = Some(c);
    }
}

fn q_at(a: usize, offset: &PoseVec) -> [f64; 6] {
    let model = hal::kinematics::ArmModel::vs068();
    let pose = Pose::from_array(coord_add(&reference::POSES[a].to_array(), offset));
    model
        .ik_pose(
            &pose,
            &reference::ik_seed(&reference::POSES[a]),
            &IkOptions::default(),
        )
        .expect("reachable start")
}

fn world_at<C: sim_hal::contact::ContactModel>(
    p: &Params,
    start: [PoseVec; MAX_ARMS],
    build: impl Fn(WorldConfig) -> World<C>,
) -> LockstepCell<C> {
    let cfg = WorldConfig {
        period_ns: p.period_ns,
        seed: 7,
        initial_q_rad: Some([q_at(0, &start[0]), q_at(1, &start[1])]),
        ..WorldConfig::default()
    };
    LockstepCell::new(build(cfg))
}

fn command(kind: CommandKind, law: ServoLaw) -> OperatorCommand {
    let mut c = OperatorCommand::new(kind, 0);
    c.law = law as u8;
    c
}

fn run_for<C: Clock2, K: CellIo, M: MessageIo, H: CycleHook<K>>(
    r: &mut Runner<C, K, M, H>,
    cycles: u64,
) {
    r.run_cycles(cycles);
}

/// The runner's clock bound, spelled once.
trait Clock2: rt_controller::runner::Clock {}
impl<T: rt_controller::runner::Clock> Clock2 for T {}

/// Start-up: tare the F/T sensors with the arms unloaded, arm, servo.
fn start<C: Clock2, K: CellIo, M: MessageIo, H: CycleHook<K>>(
    r: &mut Runner<C, K, M, H>,
    law: ServoLaw,
) {
    run_for(r, 2);
    let reply = r.command(command(CommandKind::Arm, law)).expect("reply");
    assert_eq!(reply.accepted, 1, "{reply:?}");
    run_for(r, 20);
    let reply = r.command(command(CommandKind::Servo, law)).expect("reply");
    assert_eq!(reply.accepted, 1, "{reply:?}");
}

fn mm_deg(x: f64, y: f64, rz: f64) -> PoseVec {
    [x * 1e-3, y * 1e-3, 0.0, 0.0, 0.0, rz.to_radians()]
}

#[test]
fn the_full_loop_body_allocates_nothing_over_100k_cycles() {
    let p = params();
    let prefix = format!("vservo_rtc_alloc_{}_", std::process::id());
    let ipc = rt_controller::ipc_thread::ThreadedIpc::start(
        Some(prefix.clone()),
        std::time::Duration::from_micros(500),
    )
    .expect("IPC helper starts");
    // Someone listening, so that publishing is real.
    let config = ipc_types::node::config(Some(&prefix)).expect("config");
    let listener = ipc_types::node::create_node("alloc-test-listener", &config).expect("node");
    let state_svc = ipc_types::node::open_pubsub::<ipc_types::RobotState>(
        &listener,
        &ipc_types::services::ROBOT_STATE,
    )
    .expect("state service");
    let state_sub =
        ipc_types::node::subscriber(&state_svc, &ipc_types::services::ROBOT_STATE, 1).expect("sub");
    let start_off = [mm_deg(-4.0, 3.0, -2.0), mm_deg(3.0, -4.0, 4.0)];
    let goal_off = [mm_deg(4.0, -4.0, 4.0), mm_deg(-4.0, 4.0, -4.0)];
    let cell = world_at(&p, start_off, |c| World::new(c).expect("world"));
    let mut bus = HalCell::new(cell);
    let mut dummy = [rt_controller::controller::ArmInputs::default(); MAX_ARMS];
    bus.exchange(0, &mut dummy);
    bus.tare_all().expect("inputs after one exchange");
    let goals = [0, 1].map(|a| coord_add(&reference::POSES[a].to_array(), &goal_off[a]));
    let mut r = Runner::new(
        Controller::new(p),
        SimClock::at(1_000_000),
        bus,
        ipc,
        Oracle::new(goals),
    );
    start(&mut r, ServoLaw::Cnn);
    run_for(&mut r, 1_000);
    assert_eq!(r.controller.mode(), ControllerMode::Servoing);
    // The loop thread counts; the IPC helper thread (which publishes, and where iceoryx2 0.10
    // allocates one Arc per loaned sample) does not.
    let n = allocations_during(|| run_for(&mut r, 100_000));
    assert_eq!(n, 0, "allocations in 100,000 cycles of the loop body");
    // The states did reach a subscriber.
    let seen = ipc_types::node::newest(&state_sub, 8)
        .expect("receive")
        .expect("a state");
    assert!(seen.seq > 1_000, "state seq {}", seen.seq);
    assert_eq!(r.controller.mode(), ControllerMode::Servoing);
    assert_eq!(r.controller.fault_bits(), 0);
    assert!(r.stats.cycles >= 101_000);
    let Runner { messages, .. } = r;
    assert_eq!(messages.shutdown(), 0, "IPC worked throughout");
}

fn converge_case<C: sim_hal::contact::ContactModel>(
    start_off: [PoseVec; MAX_ARMS],
    goal_off: [PoseVec; MAX_ARMS],
    build: impl Fn(WorldConfig) -> World<C>,
) -> [(f64, f64); MAX_ARMS] {
    let p = params();
    let cell = world_at(&p, start_off, build);
    let mut bus = HalCell::new(cell);
    let mut dummy = [rt_controller::controller::ArmInputs::default(); MAX_ARMS];
    bus.exchange(0, &mut dummy);
    bus.tare_all().expect("inputs");
    let goals = [0, 1].map(|a| coord_add(&reference::POSES[a].to_array(), &goal_off[a]));
    let mut r = Runner::new(
        Controller::new(p),
        SimClock::at(1_000_000),
        bus,
        NoMessages,
        Oracle::new(goals),
    );
    start(&mut r, ServoLaw::Cnn);
    let mut worst_ratio = 0.0f64;
    for _ in 0..7_000 {
        run_for(&mut r, 1);
        let out = r.controller.outputs();
        for a in 0..MAX_ARMS {
            for j in 0..6 {
                worst_ratio = worst_ratio.max(out.qd_cmd[a][j].abs() / p.qd_max[j]);
            }
        }
    }
    assert!(
        worst_ratio <= 1.0 + 1e-9,
        "velocity at {worst_ratio} of its limit"
    );
    assert_eq!(
        r.controller.mode(),
        ControllerMode::Servoing,
        "faults {:?}",
        r.controller.fault_log().entries()
    );
    let world = r.cell.cell.bus().world();
    [0, 1].map(|a| {
        let d = coord_delta(&world.flange_pose_base(ArmId::ALL[a]).to_array(), &goals[a]);
        let pos = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() * 1e3;
        let rot = (d[3] * d[3] + d[4] * d[4] + d[5] * d[5])
            .sqrt()
            .to_degrees();
        (pos, rot)
    })
}

#[test]
fn perfect_corrections_converge_in_the_simulated_cell() {
    let corners = [
        mm_deg(-4.9, -4.9, -4.9),
        mm_deg(4.9, 4.9, 4.9),
        mm_deg(4.9, -4.9, 0.0),
        mm_deg(-4.9, 4.9, 4.9),
        mm_deg(0.0, 0.0, 0.0),
    ];
    for i in 0..corners.len() {
        let start = [corners[i], corners[(i + 1) % 5]];
        let goal = [corners[(i + 2) % 5], corners[(i + 3) % 5]];
        let errs = converge_case(start, goal, |c| World::new(c).expect("world"));
        for (a, (pos, rot)) in errs.iter().enumerate() {
            assert!(*pos < 0.05, "case {i} arm {a}: {pos} mm");
            assert!(*rot < 0.05, "case {i} arm {a}: {rot} deg");
        }
    }
}

#[test]
fn perfect_corrections_converge_with_the_spring_contact_too() {
    let errs = converge_case(
        [mm_deg(-4.9, 4.9, -4.9), mm_deg(4.9, 4.9, 4.9)],
        [mm_deg(4.9, -4.9, 4.9), mm_deg(-4.9, -4.9, -4.9)],
        |c| World::with_spring_contact(c).expect("world"),
    );
    for (a, (pos, rot)) in errs.iter().enumerate() {
        assert!(*pos < 0.05 && *rot < 0.05, "arm {a}: {pos} mm, {rot} deg");
    }
    let _: Option<SpringContact> = None;
}
