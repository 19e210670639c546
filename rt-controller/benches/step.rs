//! One control step for both arms: feedback checks, FK and Jacobian (the arm's URDF chain,
//! hal::kinematics), pose history, latency-compensated correction, CNN law, target shaping,
//! DLS (6x6 SVD), the condition-number test, the joint-space safety stages and the
//! state/status messages; with still feedback, then with both arms moving. Then one arm's FK,
//! Jacobian and DLS three ways: warm-started Jacobi SVD (as in the loop), Jacobi from a cold
//! start (the bound when the last cycle says nothing), and the nalgebra SVD with a Cholesky
//! solve (the fallback and the reference). Last, FK and Jacobian alone from the URDF chain and
//! from the hand-coded constants it replaced (`hal::kinematics::handcoded`). And the step of a
//! one-arm cell (`config/sim-one-arm.toml`) servoing with PBVS, beside the two-arm PBVS step.
//!
//! `cargo bench -p rt-controller --bench step`. The goal is under 5 us here.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use hal::kinematics::{ArmModel, IkOptions, handcoded, reference};
use ipc_types::{CommandKind, DriveState, MAX_ARMS, OperatorCommand, PoseCorrection, ServoLaw};
use nalgebra::Vector6;
use rt_controller::config::Config;
use rt_controller::controller::{ArmInputs, Controller, CycleInputs};
use rt_controller::kinematics::{DlsParams, SvdWarmStart, dls_solve, dls_solve_reference};

fn setup() -> (Controller, CycleInputs, u64) {
    setup_with("sim.toml", ServoLaw::Cnn)
}

/// The controller of `config/NAME`, armed and servoing with `law` (PBVS: to a goal 3 mm and
/// 1 deg from the reference, which still feedback never reaches).
fn setup_with(name: &str, law: ServoLaw) -> (Controller, CycleInputs, u64) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config")
        .join(name);
    let config = Config::load(&path).expect("config");
    let p = config.params();
    let model = ArmModel::vs068();
    let mut inputs = CycleInputs {
        hal_ok: true,
        ..CycleInputs::default()
    };
    for a in 0..MAX_ARMS {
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
    // Commands take the loop's one path (the cycle's inputs); the F/T sensors deliver a new
    // sample every cycle, as on the cell (the CNN law is refused until both have).
    let cycle = |c: &mut Controller, inputs: &mut CycleInputs, t: &mut u64| {
        *t += p.period_ns;
        new_samples(inputs);
        c.step(inputs, *t).reply
    };
    cycle(&mut c, &mut inputs, &mut t);
    inputs.command = Some(OperatorCommand::new(CommandKind::Arm, 1));
    let armed = cycle(&mut c, &mut inputs, &mut t).expect("a reply to Arm");
    assert_eq!(armed.accepted, 1, "{armed:?}");
    inputs.command = None;
    for _ in 0..5 {
        cycle(&mut c, &mut inputs, &mut t);
    }
    let mut servo = OperatorCommand::new(CommandKind::Servo, 2);
    servo.law = law as u8;
    if law == ServoLaw::Pbvs {
        servo.goal = reference::POSES.map(|p| {
            let mut g = p;
            g.pos_m[0] += 0.003;
            g.rot_rad[2] += 1f64.to_radians();
            g
        });
    }
    inputs.command = Some(servo);
    let reply = cycle(&mut c, &mut inputs, &mut t).expect("a reply to Servo");
    assert_eq!(reply.accepted, 1, "{reply:?}");
    inputs.command = None;
    (c, inputs, t)
}

/// A new F/T sample on both arms (the counter moves; the wrench stays).
fn new_samples(inputs: &mut CycleInputs) {
    for a in &mut inputs.arms {
        a.ft.sample_counter = a.ft.sample_counter.wrapping_add(1);
        a.ft.stamp_ns += 1_000_000;
    }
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
            new_samples(&mut inputs);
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
            new_samples(&mut inputs);
            inputs.correction = Some(correction(seq, t - 30 * period));
            black_box(c.step(black_box(&inputs), t));
        })
    });
    // The feedback above never moves, so every decomposition starts from an exact warm start.
    // Here both arms sweep through joint space at up to 0.5 rad/s per joint (5e-4 rad a
    // cycle), so the warm start is one cycle old, as on a moving arm.
    let q0 = inputs.arms.map(|a| a.joints.q_rad);
    let path: Vec<[[f64; 6]; MAX_ARMS]> = (0..1000)
        .map(|k| {
            let phase = 2.0 * std::f64::consts::PI * k as f64 / 1000.0;
            q0.map(|q| {
                let mut q = q;
                for (j, v) in q.iter_mut().enumerate() {
                    *v += 0.08 * (phase + j as f64).sin();
                }
                q
            })
        })
        .collect();
    let mut k = 0;
    cr.bench_function("step_both_arms_moving", |b| {
        b.iter(|| {
            t += period;
            seq += 1;
            new_samples(&mut inputs);
            k = (k + 1) % path.len();
            for (arm, q) in inputs.arms.iter_mut().zip(path[k].iter()) {
                arm.joints.q_rad = *q;
            }
            inputs.correction = if seq % 16 == 0 {
                Some(correction(seq, t - 30 * period))
            } else {
                None
            };
            black_box(c.step(black_box(&inputs), t));
        })
    });
    inputs
        .arms
        .iter_mut()
        .zip(q0.iter())
        .for_each(|(a, q)| a.joints.q_rad = *q);
    let model = ArmModel::vs068();
    let q = inputs.arms[0].joints.q_rad;
    let dls = DlsParams {
        char_length_m: 0.3,
        damping_max: 0.05,
        sigma_threshold: 0.04,
    };
    let twist = Vector6::new(0.001, 0.002, 0.0, 0.0, 0.0, 0.01);
    let mut warm = SvdWarmStart::new();
    cr.bench_function("fk_jacobian_dls_one_arm", |b| {
        b.iter(|| {
            let pose = model.pose(black_box(&q));
            let j = model.jacobian(black_box(&q));
            black_box((pose, dls_solve(&j, &twist, &dls, &mut warm)))
        })
    });
    cr.bench_function("fk_jacobian_dls_one_arm_cold", |b| {
        b.iter(|| {
            let pose = model.pose(black_box(&q));
            let j = model.jacobian(black_box(&q));
            black_box((pose, dls_solve(&j, &twist, &dls, &mut SvdWarmStart::new())))
        })
    });
    cr.bench_function("fk_jacobian_dls_one_arm_reference", |b| {
        b.iter(|| {
            let pose = model.pose(black_box(&q));
            let j = model.jacobian(black_box(&q));
            black_box((pose, dls_solve_reference(&j, &twist, &dls)))
        })
    });
    cr.bench_function("fk_jacobian_one_arm_urdf_chain", |b| {
        b.iter(|| black_box(model.fk_and_jacobian(black_box(&q))))
    });
    cr.bench_function("fk_jacobian_one_arm_handcoded", |b| {
        b.iter(|| black_box(handcoded::fk_and_jacobian(black_box(&q))))
    });
    // PBVS, two arms and one: the step sized by the configuration's arm count.
    for (name, file) in [
        ("step_both_arms_pbvs", "sim.toml"),
        ("step_one_arm_pbvs", "sim-one-arm.toml"),
    ] {
        let (mut c, mut inputs, mut t) = setup_with(file, ServoLaw::Pbvs);
        cr.bench_function(name, |b| {
            b.iter(|| {
                t += period;
                new_samples(&mut inputs);
                black_box(c.step(black_box(&inputs), t));
            })
        });
        if !std::env::args().any(|a| a == "--test") {
            assert_eq!(c.mode(), ipc_types::ControllerMode::Servoing, "{name}");
        }
    }
    // A measurement runs each step millions of times with corrections arriving: the loop must
    // still be servoing at the end, or the figures were of another path. Criterion's test mode
    // (`-- --test`, the suite's one pass of every bench) runs each closure once, too few cycles
    // for the law to get going after the moving arms' first jump: there the check says nothing.
    if !std::env::args().any(|a| a == "--test") {
        assert_eq!(
            c.mode(),
            ipc_types::ControllerMode::Servoing,
            "benchmarked the servo path"
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
