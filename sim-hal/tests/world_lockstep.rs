//! The simulated cell through the controller's own interfaces: `hal::cell::Cell` over
//! `LockstepCell`, the trait conformance checks, determinism, watchdog, and an oracle
//! closed loop on the true pose error.

use hal::cell::{ArmId, Cell};
use hal::kinematics::{self, ArmModel, reference};
use hal::{CellBus, DriveGroup, ErrorKind, ForceTorqueSensor, PowerRequest};
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::{DriveState, NUM_JOINTS};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use sim_hal::contact::{ContactModel, SpringContact};
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

fn spring_cell(cfg: WorldConfig) -> Cell<LockstepCell<SpringContact>> {
    Cell::new(LockstepCell::new(
        World::with_spring_contact(cfg).expect("world"),
    ))
}

fn enable_all<C: ContactModel>(cell: &mut Cell<LockstepCell<C>>, t_ns: &mut u64) {
    for arm in ArmId::ALL {
        cell.arm(arm)
            .request_power(PowerRequest::Enable)
            .expect("stage");
    }
    for _ in 0..5 {
        *t_ns += 1_000_000;
        cell.exchange(*t_ns).expect("exchange");
    }
    for arm in ArmId::ALL {
        assert_eq!(
            cell.arm(arm).feedback().expect("fb").state,
            DriveState::Enabled
        );
    }
}

#[test]
fn conformance_drive_group_spring_world() {
    for arm in ArmId::ALL {
        let mut cell = spring_cell(WorldConfig::default());
        hal::conformance::drive_group(&mut cell, arm).expect("drive group conformance");
    }
}

#[test]
fn conformance_force_torque_spring_world() {
    for arm in ArmId::ALL {
        let mut cell = spring_cell(WorldConfig::default());
        // One noisy sample becomes the bias: allow 4 sigma of the default 0.05 N noise.
        hal::conformance::force_torque(&mut cell, arm, 0.2).expect("F/T conformance");
    }
}

#[test]
fn conformance_drive_group_cloth_world() {
    let mut cell = Cell::new(LockstepCell::new(
        World::new(WorldConfig::default()).expect("world"),
    ));
    hal::conformance::drive_group(&mut cell, ArmId::B).expect("drive group conformance");
}

/// A fixed but non-trivial command sequence: enable, then a different sinusoid per joint.
fn command(cell: &mut Cell<impl CellBus>, k: u64) {
    for arm in ArmId::ALL {
        let mut view = cell.arm(arm);
        view.request_power(PowerRequest::Enable).expect("stage");
        let t = k as f64 * 1e-3;
        let qd: [f64; NUM_JOINTS] =
            core::array::from_fn(|j| 0.05 * (t * (1.0 + j as f64) + arm.index() as f64).sin());
        view.command_velocity(&qd).expect("stage");
    }
}

fn run_trace<C: ContactModel>(world: World<C>, cycles: u64) -> (Vec<BusInputs>, World<C>) {
    let mut cell = Cell::new(LockstepCell::new(world));
    let mut trace = Vec::with_capacity(cycles as usize);
    for k in 0..cycles {
        command(&mut cell, k);
        cell.exchange(k * 1_000_000).expect("exchange");
        trace.push(*cell.inputs());
    }
    (trace, cell.into_bus().into_world())
}

fn bits(trace: &[BusInputs]) -> Vec<u64> {
    let mut out = Vec::new();
    for i in trace {
        out.push(i.stamp_ns);
        out.push(i.applied_seq);
        for arm in &i.drives {
            for d in arm {
                out.push(u64::from(d.statusword));
                out.push(d.position_rad.to_bits());
                out.push(d.velocity_rad_s.to_bits());
            }
        }
        for ft in &i.ft {
            out.extend(ft.wrench.to_array().map(f64::to_bits));
            out.push(u64::from(ft.status));
            out.push(u64::from(ft.sample_counter));
        }
    }
    out
}

#[test]
fn same_seed_same_commands_bit_identical_spring() {
    let cfg = WorldConfig {
        seed: 11,
        ..WorldConfig::default()
    };
    let (a, wa) = run_trace(
        World::with_spring_contact(cfg.clone()).expect("world"),
        1500,
    );
    let (b, wb) = run_trace(World::with_spring_contact(cfg).expect("world"), 1500);
    assert_eq!(bits(&a), bits(&b));
    for arm in ArmId::ALL {
        assert_eq!(
            wa.flange_pose_base(arm).to_array().map(f64::to_bits),
            wb.flange_pose_base(arm).to_array().map(f64::to_bits)
        );
    }
    let (c, _) = run_trace(
        World::with_spring_contact(WorldConfig {
            seed: 12,
            ..WorldConfig::default()
        })
        .expect("world"),
        1500,
    );
    assert_ne!(
        bits(&a),
        bits(&c),
        "another seed must change the sensor noise"
    );
}

#[test]
fn same_seed_same_commands_bit_identical_cloth() {
    let cfg = WorldConfig {
        seed: 5,
        ..WorldConfig::default()
    };
    let (a, wa) = run_trace(World::new(cfg.clone()).expect("world"), 300);
    let (b, wb) = run_trace(World::new(cfg).expect("world"), 300);
    assert_eq!(bits(&a), bits(&b));
    let pa: Vec<u64> = wa
        .contact()
        .positions_cell_m()
        .iter()
        .flat_map(|p| p.map(f64::to_bits))
        .collect();
    let pb: Vec<u64> = wb
        .contact()
        .positions_cell_m()
        .iter()
        .flat_map(|p| p.map(f64::to_bits))
        .collect();
    assert_eq!(pa, pb);
}

#[test]
fn watchdog_faults_when_outputs_stop_and_reset_recovers() {
    let cfg = WorldConfig {
        watchdog_cycles: 20,
        ..WorldConfig::default()
    };
    let mut cell = spring_cell(cfg);
    let mut t = 0;
    enable_all(&mut cell, &mut t);
    for _ in 0..20 {
        cell.bus_mut().skip_cycle();
    }
    // Exactly `watchdog_cycles` missed cycles are tolerated.
    let d = cell.bus().world().drive(ArmId::A, 0).expect("drive");
    assert_eq!(d.drive_state(), DriveState::Enabled);
    cell.bus_mut().skip_cycle();
    // The world reached fault; the controller sees it at its next exchange.
    t += 1_000_000;
    cell.exchange(t).expect("exchange");
    for arm in ArmId::ALL {
        let fb = cell.arm(arm).feedback().expect("fb");
        assert_eq!(fb.state, DriveState::Fault);
        assert!(
            cell.arm(arm)
                .error_codes()
                .iter()
                .all(|&c| c == sim_hal::drive::ERR_WATCHDOG)
        );
    }
    for arm in ArmId::ALL {
        cell.arm(arm)
            .request_power(PowerRequest::FaultReset)
            .expect("stage");
    }
    for _ in 0..3 {
        t += 1_000_000;
        cell.exchange(t).expect("exchange");
    }
    for arm in ArmId::ALL {
        assert_eq!(
            cell.arm(arm).feedback().expect("fb").state,
            DriveState::Disabled
        );
    }
    enable_all(&mut cell, &mut t);
}

#[test]
fn lockstep_refuses_foreign_schema() {
    let mut bus = LockstepCell::new(World::with_spring_contact(WorldConfig::default()).expect("w"));
    let mut out = BusOutputs::new(1, 0);
    out.schema_version += 1;
    let mut inputs = BusInputs::new(0, 0);
    assert_eq!(bus.exchange(&out, &mut inputs), Err(ErrorKind::Protocol));
    assert_eq!(bus.world().cycle(), 0);
}

#[test]
fn inputs_report_applied_seq_and_simulated_time() {
    let mut cell = spring_cell(WorldConfig::default());
    for k in 1..=10u64 {
        cell.exchange(k * 7).expect("exchange");
        assert_eq!(cell.inputs().applied_seq, cell.outputs().seq);
        assert_eq!(cell.inputs().stamp_ns, k * 1_000_000);
    }
}

/// Position-based servo on the world's true pose (the oracle): both arms reach a target
/// offset by (+3 mm, -2 mm, +2 deg about z) from their reference within 2 s, with the
/// flange staying pointed down. Exercises kinematics, cell views, drives and world together.
#[test]
fn oracle_servo_converges_on_true_pose() {
    let model = ArmModel::vs068();
    let mut cell = spring_cell(WorldConfig::default());
    let mut t = 0;
    enable_all(&mut cell, &mut t);
    let targets: Vec<Isometry3<f64>> = ArmId::ALL
        .iter()
        .map(|arm| {
            let r = kinematics::pose_to_isometry(&reference::POSES[arm.index()]);
            let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2f64.to_radians());
            Isometry3::from_parts(
                Translation3::from(r.translation.vector + Vector3::new(0.003, -0.002, 0.0)),
                yaw * r.rotation,
            )
        })
        .collect();
    let gain = 5.0;
    for _ in 0..2000 {
        for arm in ArmId::ALL {
            let fb = cell.arm(arm).feedback().expect("fb");
            let current = model.fk(&fb.q_rad);
            let target = &targets[arm.index()];
            let dp = target.translation.vector - current.translation.vector;
            let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z) * gain;
            let qd = model
                .jacobian(&fb.q_rad)
                .lu()
                .solve(&e)
                .expect("well-conditioned at reference");
            let qd: [f64; NUM_JOINTS] = core::array::from_fn(|j| qd[j]);
            cell.arm(arm).command_velocity(&qd).expect("stage");
        }
        t += 1_000_000;
        cell.exchange(t).expect("exchange");
    }
    for arm in ArmId::ALL {
        let world = cell.bus().world();
        let target = kinematics::isometry_to_pose(&targets[arm.index()]);
        let err = world.pose_error_base(arm, &target);
        assert!(
            err[0].abs() < 2e-5 && err[1].abs() < 2e-5,
            "{arm:?} {err:?}"
        );
        assert!(err[5].abs() < 1e-4, "{arm:?} {err:?}");
        let down = world.flange_in_cell(arm).rotation * Vector3::z();
        assert!((down + Vector3::z()).norm() < 1e-4);
        // The pad moved with the flange and still presses the cloth.
        assert!(world.pads()[arm.index()].pressing);
    }
}

#[test]
fn tare_then_pull_reads_tension_in_sensor_frame() {
    // Both pads pressing; arm A moves 3 mm away from B along cell -x: the spring fabric pulls
    // pad A toward B (+x cell). Check the sign through the whole chain: contact -> sensor
    // frame -> bias -> noise -> cell view -> tare.
    let model = ArmModel::vs068();
    let mut cell = spring_cell(WorldConfig::default());
    let mut t = 0;
    enable_all(&mut cell, &mut t);
    cell.arm(ArmId::A).tare().expect("tare");
    let base_a = sim_hal::base_in_cell(ArmId::A);
    let start = model.fk(&cell.arm(ArmId::A).feedback().expect("fb").q_rad);
    let goal_cell = base_a * start;
    let goal_cell = Isometry3::from_parts(
        Translation3::from(goal_cell.translation.vector + Vector3::new(-0.003, 0.0, 0.0)),
        goal_cell.rotation,
    );
    let goal = base_a.inverse() * goal_cell;
    for _ in 0..1500 {
        let fb = cell.arm(ArmId::A).feedback().expect("fb");
        let cur = model.fk(&fb.q_rad);
        let dp = goal.translation.vector - cur.translation.vector;
        let dr = (goal.rotation * cur.rotation.inverse()).scaled_axis();
        let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z) * 5.0;
        let qd = model.jacobian(&fb.q_rad).lu().solve(&e).expect("solve");
        cell.arm(ArmId::A)
            .command_velocity(&core::array::from_fn(|j| qd[j]))
            .expect("stage");
        t += 1_000_000;
        cell.exchange(t).expect("exchange");
    }
    let r = cell.arm(ArmId::A).reading().expect("reading");
    let flange = cell.bus().world().flange_in_cell(ArmId::A);
    let f_cell = flange.rotation * Vector3::from(r.wrench.force_n);
    // Toward B: 3 mm of stretch at 1000 N/m (3 N) plus the slipping patch's friction
    // (0.6 x 5 N preload = 3 N).
    assert!(f_cell.x > 4.5 && f_cell.x < 7.5, "{f_cell:?}");
    assert!(f_cell.y.abs() < 0.5, "{f_cell:?}");
}

#[test]
fn lost_frames_time_out_and_keep_the_old_inputs() {
    let mut cell = spring_cell(WorldConfig::default());
    let mut t = 0;
    enable_all(&mut cell, &mut t);
    let before = *cell.inputs();
    cell.bus_mut().lose_next_exchanges(3);
    for _ in 0..3 {
        t += 1_000_000;
        let e = cell.exchange(t).expect_err("lost frame");
        assert_eq!(hal::Error::kind(&e), ErrorKind::Timeout);
        assert_eq!(*cell.inputs(), before);
    }
    t += 1_000_000;
    cell.exchange(t).expect("frames flow again");
    // The world kept its own time while the frames were lost.
    assert_eq!(cell.inputs().stamp_ns, before.stamp_ns + 4_000_000);
}

#[test]
fn injected_drive_fault_reaches_the_controller() {
    let mut cell = spring_cell(WorldConfig::default());
    let mut t = 0;
    enable_all(&mut cell, &mut t);
    cell.bus_mut()
        .world_mut()
        .inject_drive_fault(ArmId::B, 4, 0x2310);
    t += 1_000_000;
    cell.exchange(t).expect("exchange");
    assert_eq!(
        cell.arm(ArmId::B).feedback().expect("fb").state,
        DriveState::Fault
    );
    assert_eq!(cell.arm(ArmId::B).error_codes()[4], 0x2310);
    assert_eq!(
        cell.arm(ArmId::A).feedback().expect("fb").state,
        DriveState::Enabled
    );
}

#[test]
fn external_force_saturates_the_sensor_and_sets_its_error_bits() {
    let mut cell = spring_cell(WorldConfig::default());
    let mut t = 0;
    enable_all(&mut cell, &mut t);
    cell.bus_mut()
        .world_mut()
        .set_external_force_cell(ArmId::A, [0.0, 0.0, 2000.0]);
    t += 1_000_000;
    cell.exchange(t).expect("exchange");
    let r = cell.arm(ArmId::A).reading().expect("reading");
    assert_eq!(
        r.status,
        sim_hal::ft::STATUS_ERROR | sim_hal::ft::STATUS_SATURATED
    );
    assert_eq!(cell.arm(ArmId::B).reading().expect("reading").status, 0);
    cell.bus_mut()
        .world_mut()
        .set_external_force_cell(ArmId::A, [0.0, 3.0, 0.0]);
    t += 1_000_000;
    cell.exchange(t).expect("exchange");
    cell.arm(ArmId::A).tare().expect("tare");
    cell.bus_mut()
        .world_mut()
        .set_external_force_cell(ArmId::A, [0.0, 0.0, 0.0]);
    t += 1_000_000;
    cell.exchange(t).expect("exchange");
    // The tare was taken with the 3 N push, so removing it reads -3 N along cell y.
    let r = cell.arm(ArmId::A).reading().expect("reading");
    let f = cell.bus().world().flange_in_cell(ArmId::A).rotation * Vector3::from(r.wrench.force_n);
    assert!((f.y + 3.0).abs() < 0.3, "{f:?}");
}
