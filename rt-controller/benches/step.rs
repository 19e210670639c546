//! One control step for both arms: feedback checks, FK and Jacobian (hal::kinematics), pose
//! history, latency-compensated correction, CNN law, target shaping, DLS (6x6 SVD), the
//! condition-number test, the joint-space safety stages and the state/status messages.
//!
//! `cargo bench -p rt-controller --bench step`. The goal is under 5 us here.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use hal::kinematics::{ArmModel, IkOptions, reference};
use ipc_types::{CommandKind, DriveState, NUM_ARMS, OperatorCommand, PoseCorrection, ServoLaw};
use nalgebra::Vector6;
use rt_controller::config::Config;
use rt_controller::controller::{ArmInputs, Controller, CycleInputs};
use rt_controller::kinematics::{DlsParams, dls_solve};

fn setup() -> (Controller, CycleInputs, u64) {
    let config = Config::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/sim.toml"
    )))
    .expect("config");
    let p = config.params();
    let model = ArmModel::vs068();
    let mut inputs = CycleInputs {
        hal_ok: true,
        ..CycleInputs::default()
    };
    for a in 0..NUM_ARMS {
        let pose = reference::POSES[a];
        let q = model
            .ik_pose(&pose, &reference::ik_seed(&pose), &IkOptions::default())
            .expect("reference reachable");
        inputs.arms[a] = ArmInputs::default();
        inputs.arms[a].joints.q_rad = q;
        inputs.arms[a].joints.state = DriveState::Enabled;
    }
    let mut c = Controller::new(p);
    let mut t = 1_000_000_000u64;
    c.step(&inputs, t);
    c.handle_command(&OperatorCommand::new(CommandKind::Arm, 1));
    for _ in 0..5 {
        t += p.period_ns;
        c.step(&inputs, t);
    }
    let mut servo = OperatorCommand::new(CommandKind::Servo, 2);
    servo.law = ServoLaw::Cnn as u8;
    assert_eq!(c.handle_command(&servo).accepted, 1);
    (c, inputs, t)
}

fn correction(seq: u64, image_stamp_ns: u64) -> PoseCorrection {
    let mut k = PoseCorrection::new(seq);
    k.valid = 1;
    k.image_stamp_ns = image_stamp_ns;
    k.delta = [
        [0.003, -0.002, 0.0, 0.0, 0.0, 0.02],
        [-0.001, 0.004, 0.0, 0.0, 0.0, -0.03],
    ];
    k
}

fn bench(cr: &mut Criterion) {
    let (mut c, mut inputs, mut t) = setup();
    let period = c.params().period_ns;
    // Keep corrections fresh (one every 16 cycles, 30 ms old), as perception would.
    let mut seq = 0;
    cr.bench_function("step_both_arms_servoing", |b| {
        b.iter(|| {
            t += period;
            seq += 1;
            inputs.correction = if seq % 16 == 0 {
                Some(correction(seq, t - 30 * period))
            } else {
                None
            };
            black_box(c.step(black_box(&inputs), t));
        })
    });
    cr.bench_function("step_both_arms_with_a_correction", |b| {
        b.iter(|| {
            t += period;
            seq += 1;
            inputs.correction = Some(correction(seq, t - 30 * period));
            black_box(c.step(black_box(&inputs), t));
        })
    });
    let model = ArmModel::vs068();
    let q = inputs.arms[0].joints.q_rad;
    let dls = DlsParams {
        char_length_m: 0.3,
        damping_max: 0.05,
        sigma_threshold: 0.04,
    };
    cr.bench_function("fk_jacobian_dls_one_arm", |b| {
        b.iter(|| {
            let pose = model.pose(black_box(&q));
            let j = model.jacobian(black_box(&q));
            let twist = Vector6::new(0.001, 0.002, 0.0, 0.0, 0.0, 0.01);
            black_box((pose, dls_solve(&j, &twist, &dls)))
        })
    });
    assert_eq!(
        c.mode(),
        ipc_types::ControllerMode::Servoing,
        "benchmarked the servo path"
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
