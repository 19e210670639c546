//! The whole chain on the real cloth: arms servoed through the cell views move the pads, the
//! cloth reacts, and the F/T sensors (tared, noisy, in their own frames) read it.

use hal::cell::{ArmId, Cell};
use hal::kinematics::ArmModel;
use hal::{DriveGroup, ForceTorqueSensor, PowerRequest};
use ipc_types::NUM_JOINTS;
use nalgebra::{Isometry3, Translation3, Vector3, Vector6};
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

type ClothCell = Cell<LockstepCell>;

/// Servoes every arm toward its cell-frame flange goal for `cycles` periods (resolved rate on
/// the measured joints, gain 20/s) and returns the mean tared force of each sensor over the
/// last 50 cycles, rotated into the cell frame.
fn servo(
    cell: &mut ClothCell,
    goals_cell: &[Isometry3<f64>; 2],
    cycles: u64,
    t_ns: &mut u64,
) -> [Vector3<f64>; 2] {
    let model = ArmModel::vs068();
    let mut sum = [Vector3::zeros(); 2];
    for c in 0..cycles {
        for arm in ArmId::ALL {
            let base = sim_hal::base_in_cell(arm);
            let goal = base.inverse() * goals_cell[arm.index()];
            let fb = cell.arm(arm).feedback().expect("fb");
            let cur = model.fk(&fb.q_rad);
            let dp = goal.translation.vector - cur.translation.vector;
            let dr = (goal.rotation * cur.rotation.inverse()).scaled_axis();
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z) * 20.0;
            let qd = model.jacobian(&fb.q_rad).lu().solve(&e).expect("solve");
            let qd: [f64; NUM_JOINTS] = core::array::from_fn(|j| qd[j]);
            cell.arm(arm).command_velocity(&qd).expect("stage");
        }
        *t_ns += 1_000_000;
        cell.exchange(*t_ns).expect("exchange");
        if c + 50 >= cycles {
            for arm in ArmId::ALL {
                let r = cell.arm(arm).reading().expect("reading");
                let flange = cell.bus().world().flange_in_cell(arm);
                sum[arm.index()] += flange.rotation * Vector3::from(r.wrench.force_n);
            }
        }
    }
    sum.map(|s| s / 50.0)
}

fn shifted(start: &Isometry3<f64>, dx: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(start.translation.vector + Vector3::new(dx, 0.0, 0.0)),
        start.rotation,
    )
}

#[test]
fn pulling_the_pads_apart_raises_the_measured_tension_monotonically() {
    let mut cell = Cell::new(LockstepCell::new(
        World::new(WorldConfig::default()).expect("world"),
    ));
    let mut t = 0;
    cell.exchange(t).expect("exchange");
    for arm in ArmId::ALL {
        cell.arm(arm)
            .request_power(PowerRequest::Enable)
            .expect("stage");
    }
    let start = [ArmId::A, ArmId::B].map(|a| cell.bus().world().flange_in_cell(a));
    // Let the cloth settle under the pads, then zero the sensors.
    servo(&mut cell, &start, 300, &mut t);
    for arm in ArmId::ALL {
        cell.arm(arm).tare().expect("tare");
    }
    let mut last = 0.0;
    for step_mm in 1..=4 {
        let d = step_mm as f64 * 1e-3;
        // A moves to -x, B to +x: each pad is pulled back toward the other.
        let goals = [shifted(&start[0], -d), shifted(&start[1], d)];
        let f = servo(&mut cell, &goals, 400, &mut t);
        let tension = 0.5 * (f[0].x - f[1].x);
        println!("stretch {step_mm} mm: tension {tension:.3} N");
        assert!(
            tension > last,
            "{step_mm} mm: tension {tension} N after {last} N (A {:?}, B {:?})",
            f[0],
            f[1]
        );
        last = tension;
    }
    assert!(last > 0.5, "4 mm of stretch reads {last} N");
}

#[test]
fn pushing_the_pads_together_buckles_the_cloth_and_returning_flattens_it() {
    let mut cell = Cell::new(LockstepCell::new(
        World::new(WorldConfig::default()).expect("world"),
    ));
    let mut t = 0;
    cell.exchange(t).expect("exchange");
    for arm in ArmId::ALL {
        cell.arm(arm)
            .request_power(PowerRequest::Enable)
            .expect("stage");
    }
    let start = [ArmId::A, ArmId::B].map(|a| cell.bus().world().flange_in_cell(a));
    servo(&mut cell, &start, 200, &mut t);
    let flat = cell.bus().world().contact().max_height_m();
    assert!(flat < 1e-3, "flat cloth {flat} m");
    // 2.5 mm each: 5 mm of compression between the pads.
    let goals = [shifted(&start[0], 0.0025), shifted(&start[1], -0.0025)];
    servo(&mut cell, &goals, 1000, &mut t);
    let wrinkled = cell.bus().world().contact().max_height_m();
    println!("flat {flat:.5} m, compressed 5 mm: {wrinkled:.5} m");
    assert!(wrinkled > 2e-3, "compressed cloth only {wrinkled} m high");
    servo(&mut cell, &start, 1500, &mut t);
    let back = cell.bus().world().contact().max_height_m();
    println!("returned: {back:.5} m");
    assert!(back < 1e-3, "returned cloth still {back} m high");
}
