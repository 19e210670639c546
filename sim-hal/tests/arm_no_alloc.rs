//! Proof for the hard-loop rule "no allocation after start-up": a counting global allocator
//! around many cycles of everything the controller calls each cycle (cell exchange, views,
//! kinematics), with the lockstep world (spring and cloth fabric) on the other side of the bus.
//!
//! Only the measuring thread counts: the test harness's own thread allocates when it blocks on
//! the test's result (std's channel context), at a moment that load decides.

use hal::alloc_count::allocations_during;
use hal::cell::{ArmId, Cell};
use hal::kinematics::ArmModel;
use hal::{CellBus, DriveGroup, ForceTorqueSensor, PowerRequest};
use nalgebra::Vector6;
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

#[global_allocator]
static GLOBAL: hal::alloc_count::Counting = hal::alloc_count::Counting;

/// One controller-like cycle: read, kinematics, a resolved-rate command, write.
fn cycle<B: CellBus>(cell: &mut Cell<B>, model: &ArmModel, k: u64) -> f64 {
    let mut acc = 0.0;
    for arm in ArmId::ALL {
        let mut view = cell.arm(arm);
        let fb = view.feedback().expect("fb");
        let ft = view.reading().expect("ft");
        let pose = model.pose(&fb.q_rad);
        let j = model.jacobian(&fb.q_rad);
        let twist = Vector6::new(1e-3 * (k as f64 * 1e-3).sin(), 0.0, 0.0, 0.0, 0.0, 0.0);
        let qd = j.lu().solve(&twist).unwrap_or_else(Vector6::zeros);
        view.command_velocity(&core::array::from_fn(|i| qd[i]))
            .expect("stage");
        acc += pose.pos_m[0] + ft.wrench.force_n[2];
    }
    cell.exchange(k * 1_000_000).expect("exchange");
    acc
}

fn count_cycles<B: CellBus>(mut cell: Cell<B>, warmup: u64, measured: u64) -> u64 {
    let model = ArmModel::vs068();
    cell.exchange(0).expect("exchange");
    for arm in ArmId::ALL {
        cell.arm(arm)
            .request_power(PowerRequest::Enable)
            .expect("stage");
        cell.arm(arm).tare().expect("tare");
    }
    let mut sink = 0.0;
    for k in 1..=warmup {
        sink += cycle(&mut cell, &model, k);
    }
    let n = allocations_during(|| {
        for k in warmup + 1..=warmup + measured {
            sink += cycle(&mut cell, &model, k);
        }
    });
    assert!(sink.is_finite());
    n
}

#[test]
fn hard_loop_path_allocates_nothing() {
    let spring = Cell::new(LockstepCell::new(
        World::with_spring_contact(WorldConfig::default()).expect("world"),
    ));
    assert_eq!(count_cycles(spring, 10, 5000), 0, "spring world");
    // The cloth sizes its buffers at construction; pads pressing from the first step on.
    let cloth = Cell::new(LockstepCell::new(
        World::new(WorldConfig::default()).expect("world"),
    ));
    assert_eq!(count_cycles(cloth, 10, 1000), 0, "cloth world");
}
