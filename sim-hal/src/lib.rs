//! The simulated dual-arm fabric cell: arms, drives, force/torque sensors, cloth and camera.
//!
//! # The cell frame
//! Every simulated part shares one frame, the *cell frame*: origin on the table surface under
//! the centre of the flat cloth, x to the right and y away from the viewer as the camera sees
//! the table, z up. The table is the plane z = 0. Each arm's base frame is a fixed transform
//! in this frame; the controller only ever sees poses in its arm's base frame.
//!
//! # The arms' mountings
//! Both arms stand beside the near (-y) edge of the table on pedestals whose top is
//! [`BASE_Z_CELL_M`] (0.28 m below the table surface), arm A to the left, arm B to the right,
//! each turned so that its base +y axis points across the table toward the cloth: arm A's
//! base is yawed -90 deg, arm B's +90 deg about the cell z axis. At the reference poses
//! ([`hal::kinematics::reference`]: the paper's x, y and orientation, z = 0.30 m in the base
//! frame, because the paper's z = -0.9 m is out of this arm's reach) each flange points
//! straight down with its pad's contact disc on the table at [`PAD_A_REF_CELL_M`] /
//! [`PAD_B_REF_CELL_M`]. See [`base_in_cell`].
//!
//! # Modules
//! - [`drive`]: a CiA 402 servo drive in cyclic synchronous velocity mode (lag, saturation,
//!   encoder, watchdog, limit faults).
//! - [`ft`]: a 6-axis force/torque sensor (bias, noise, saturation, status word).
//! - [`can`]: the F/T sensors on an in-memory CAN bus ([`can::MemoryCan`], ATI's protocol),
//!   the far end of [`hal::can::CanFt`].
//! - [`ethercat`]: the cell as an EtherCAT segment, an emulator of its slaves that answers a
//!   real master (SOEM) on a raw socket.
//! - [`contact`]: the seam between world and fabric ([`contact::ContactModel`]), with a cheap
//!   spring stand-in; [`cloth`] is the full fabric.
//! - [`world`]: arms + drives + sensors + fabric, stepped one control period at a time; the
//!   ground truth for oracles and labels; the camera's frame clock.
//! - [`lockstep`]: [`lockstep::LockstepCell`], the world as an in-process [`hal::CellBus`].
//! - [`pacing`]: wall-clock pacing for the real-time world process.
//! - [`sim_bus`]: [`sim_bus::SimBusServer`], the world served over iceoryx2 to
//!   `hal::sim_bus::SimBusClient` (lockstep or real time).
//!
//! # Example
//! ```
//! use hal::cell::{ArmId, Cell};
//! use hal::{DriveGroup, PowerRequest};
//! use sim_hal::lockstep::LockstepCell;
//! use sim_hal::world::{World, WorldConfig};
//!
//! let world = World::with_spring_contact(WorldConfig::default()).expect("default config");
//! let mut cell = Cell::new(LockstepCell::new(world));
//! cell.arm(ArmId::A).request_power(PowerRequest::Enable).expect("stage");
//! for k in 0..10u64 {
//!     cell.exchange(k * 1_000_000).expect("lockstep never times out");
//! }
//! assert_eq!(cell.arm(ArmId::A).feedback().expect("fed").state, ipc_types::DriveState::Enabled);
//! ```

pub mod camera;
pub mod can;
pub mod cloth;
pub mod collect;
pub mod contact;
pub mod drive;
pub mod ethercat;
pub mod ft;
pub mod lockstep;
pub mod pacing;
pub mod sim_bus;
pub mod world;

use hal::cell::ArmId;
use hal::kinematics::reference;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// Edge length of the square cloth, m.
pub const CLOTH_SIZE_M: f64 = 0.25;
/// Radius of each soft pressing pad, m.
pub const PAD_RADIUS_M: f64 = 0.02;
/// Centre of pad A (arm A's end-effector) in the cell frame at the reference pose, m.
pub const PAD_A_REF_CELL_M: [f64; 2] = [-0.09, 0.0];
/// Centre of pad B (arm B's end-effector) in the cell frame at the reference pose, m.
pub const PAD_B_REF_CELL_M: [f64; 2] = [0.09, 0.0];
/// Flange to the centre of the pad's contact disc, along the flange z axis, m (the soft pad
/// and the F/T sensor stack). At the reference poses the flange is this high above the table.
pub const PAD_THICKNESS_M: f64 = 0.020;
/// A pad presses the cloth while its contact disc is at most this high above the table, m
/// (about the cloth's thickness).
pub const PAD_CONTACT_M: f64 = 0.0005;
/// Yaw of each arm's base frame about the cell z axis, rad (A, B).
pub const BASE_YAW_RAD: [f64; 2] = [-core::f64::consts::FRAC_PI_2, core::f64::consts::FRAC_PI_2];
/// Height of both arms' base frames in the cell frame, m: the reference flange height
/// ([`PAD_THICKNESS_M`]) minus the reference z in the base frame.
pub const BASE_Z_CELL_M: f64 = PAD_THICKNESS_M - reference::REF_Z_M;

/// Reference pad centre of `arm` in the cell frame, m.
pub fn pad_ref_cell_m(arm: ArmId) -> [f64; 2] {
    match arm {
        ArmId::A => PAD_A_REF_CELL_M,
        ArmId::B => PAD_B_REF_CELL_M,
    }
}

/// Pose of `arm`'s base frame in the cell frame (see the crate docs): yawed by
/// [`BASE_YAW_RAD`] and placed so that the flange at the reference pose sits
/// [`PAD_THICKNESS_M`] above the pad's reference centre.
pub fn base_in_cell(arm: ArmId) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), BASE_YAW_RAD[arm.index()]);
    let p = reference::POSES[arm.index()].pos_m;
    let flange_in_base = Vector3::new(p[0], p[1], p[2]);
    let pad = pad_ref_cell_m(arm);
    let flange_in_cell = Vector3::new(pad[0], pad[1], PAD_THICKNESS_M);
    let t = flange_in_cell - rot * flange_in_base;
    Isometry3::from_parts(Translation3::from(t), rot)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::kinematics::{ArmModel, IkOptions};

    #[test]
    fn reference_flanges_land_on_the_pads_pointing_down() {
        for arm in ArmId::ALL {
            let model = ArmModel::vs068();
            let pose = reference::POSES[arm.index()];
            let q = model
                .ik_pose(&pose, &reference::ik_seed(&pose), &IkOptions::default())
                .expect("reachable");
            let in_cell = ArmModel::vs068().with_mounting(base_in_cell(arm)).fk(&q);
            let p = in_cell.translation.vector;
            let pad = pad_ref_cell_m(arm);
            assert!((p - Vector3::new(pad[0], pad[1], PAD_THICKNESS_M)).norm() < 1e-9);
            assert!((in_cell.rotation * Vector3::z() + Vector3::z()).norm() < 1e-9);
            // Bases stand outside the cloth and below the table surface.
            let b = base_in_cell(arm).translation.vector;
            assert!(b.x.abs() > CLOTH_SIZE_M / 2.0 + 0.1 && b.z < 0.0, "{b:?}");
        }
    }
}
