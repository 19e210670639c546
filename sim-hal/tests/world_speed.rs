//! How much faster than real time the lockstep world steps (1 kHz control), printed, never
//! asserted: speed belongs to benchmarks, and this machine is shared. Run with
//! `cargo test -p sim-hal --release --test world_speed -- --ignored --nocapture`.

use std::time::Instant;

use hal::cell::{ArmId, Cell};
use hal::{DriveGroup, PowerRequest};
use sim_hal::contact::ContactModel;
use sim_hal::lockstep::LockstepCell;
use sim_hal::world::{World, WorldConfig};

fn rate<C: ContactModel>(world: World<C>, cycles: u64) -> f64 {
    let mut cell = Cell::new(LockstepCell::new(world));
    for arm in ArmId::ALL {
        cell.arm(arm)
            .request_power(PowerRequest::Enable)
            .expect("stage");
    }
    let start = Instant::now();
    for k in 0..cycles {
        for arm in ArmId::ALL {
            let v = 0.02 * (k as f64 * 1e-3).sin();
            cell.arm(arm).command_velocity(&[v; 6]).expect("stage");
        }
        cell.exchange(k * 1_000_000).expect("exchange");
    }
    let wall = start.elapsed().as_secs_f64();
    cycles as f64 * 1e-3 / wall
}

#[test]
#[ignore = "prints a speed; run on demand"]
fn lockstep_world_speed() {
    let spring = rate(
        World::with_spring_contact(WorldConfig::default()).expect("world"),
        20_000,
    );
    let cloth = rate(World::new(WorldConfig::default()).expect("world"), 5_000);
    println!(
        "lockstep world, 1 kHz control, no rendering: spring {spring:.0}x, cloth {cloth:.1}x real time"
    );
}
