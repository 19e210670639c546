//! The cell calibration: between each arm's frames, in which the controller reports poses and
//! wrenches and expects corrections, and the table (cell) frame, in which the simulator's data
//! collector records pad poses, pad forces and labels, and so in which the network was trained.
//!
//! A real cell has the same calibration (each robot base and the camera in one table frame);
//! here its defaults are the simulated cell's ([`CellCalibration::sim_default`], checked
//! against `sim_hal` in the tests).
//!
//! Conventions, as in `sim_hal::collect`: a pad pose is `[x, y, 0, 0, 0, rz]` in the cell frame,
//! with `x, y` the centre of the pad's contact disc and `rz` its rotation about the vertical
//! relative to the arm's reference orientation; a pad wrench is what cloth and table exert on
//! the pad, `[fx, fy, fz, 0, 0, tz]`, cell frame, about the contact centre.

use ipc_types::{Pose, Wrench};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// One arm's calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmCalibration {
    /// The arm's base frame in the cell frame.
    pub base_in_cell: Isometry3<f64>,
    /// Flange to the pad's contact centre, along the flange z axis, m.
    pub pad_offset_m: f64,
    /// The flange orientation at the reference pose, base frame; pad `rz` is relative to it.
    pub reference_rot_rad: [f64; 3],
}

/// Both arms' calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellCalibration {
    pub arms: [ArmCalibration; 2],
}

fn rotation(rot_rad: &[f64; 3]) -> UnitQuaternion<f64> {
    // R = Rz(rz) * Ry(ry) * Rx(rx), ipc_types::Pose's convention.
    UnitQuaternion::from_euler_angles(rot_rad[0], rot_rad[1], rot_rad[2])
}

fn wrap(a: f64) -> f64 {
    let t = (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
    t - std::f64::consts::PI
}

/// Yaw of a rotation's x axis about the cell's vertical.
fn yaw_of(r: &UnitQuaternion<f64>) -> f64 {
    let x = r * Vector3::x();
    x.y.atan2(x.x)
}

impl ArmCalibration {
    fn flange_in_cell(&self, flange_base: &Pose) -> Isometry3<f64> {
        let [x, y, z] = flange_base.pos_m;
        self.base_in_cell
            * Isometry3::from_parts(Translation3::new(x, y, z), rotation(&flange_base.rot_rad))
    }

    /// The pad pose the collector would have recorded for this flange pose.
    pub fn pad_pose_cell(&self, flange_base: &Pose) -> [f64; 6] {
        let flange = self.flange_in_cell(flange_base);
        let disc = flange * nalgebra::Point3::new(0.0, 0.0, self.pad_offset_m);
        let reference = self.base_in_cell.rotation * rotation(&self.reference_rot_rad);
        let rz = wrap(yaw_of(&flange.rotation) - yaw_of(&reference));
        [disc.x, disc.y, 0.0, 0.0, 0.0, rz]
    }

    /// The pad wrench the collector would have recorded for this sensor reading.
    pub fn pad_wrench_cell(&self, flange_base: &Pose, sensor: &Wrench) -> [f64; 6] {
        let r = self.flange_in_cell(flange_base).rotation;
        let f_s = Vector3::from(sensor.force_n);
        let t_s = Vector3::from(sensor.torque_nm);
        // The sensor measures about its origin; the pad's contact centre is pad_offset_m out
        // along its z axis: t_pad = t_sensor - r x f.
        let lever = Vector3::new(0.0, 0.0, self.pad_offset_m);
        let f_c = r * f_s;
        let t_c = r * (t_s - lever.cross(&f_s));
        [f_c.x, f_c.y, f_c.z, 0.0, 0.0, t_c.z]
    }

    /// A pad pose difference (cell frame) as the flange pose difference in the base frame:
    /// translations rotated into the base axes, the rotation about the vertical unchanged.
    pub fn delta_to_base(&self, delta_cell: &[f64; 6]) -> [f64; 6] {
        let inv: Rotation3<f64> = self.base_in_cell.rotation.inverse().to_rotation_matrix();
        let d = inv * Vector3::new(delta_cell[0], delta_cell[1], delta_cell[2]);
        let w = inv * Vector3::new(delta_cell[3], delta_cell[4], delta_cell[5]);
        [d.x, d.y, d.z, w.x, w.y, w.z]
    }
}

impl CellCalibration {
    /// The simulated cell of `sim_hal`: bases yawed -90 deg (A) and +90 deg (B), 0.28 m below
    /// the table, flanges pointing down 20 mm above the pad contact centres at
    /// (-0.09, 0) and (0.09, 0) m when at the paper's reference poses.
    pub fn sim_default() -> Self {
        let reference_rot_rad = [std::f64::consts::PI, 0.0, -std::f64::consts::PI];
        let pad_offset_m = 0.020;
        let reference_pos = [[-0.32020, 0.37977, 0.30], [0.27670, 0.36406, 0.30]];
        let pads = [[-0.09, 0.0], [0.09, 0.0]];
        let yaws = [-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2];
        let arms = core::array::from_fn(|a| {
            let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaws[a]);
            let p = reference_pos[a];
            let flange_in_cell = Vector3::new(pads[a][0], pads[a][1], pad_offset_m);
            let t = flange_in_cell - rot * Vector3::new(p[0], p[1], p[2]);
            ArmCalibration {
                base_in_cell: Isometry3::from_parts(Translation3::from(t), rot),
                pad_offset_m,
                reference_rot_rad,
            }
        });
        Self { arms }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hal::cell::ArmId;
    use hal::kinematics::reference;

    #[test]
    fn the_default_is_the_simulated_cell() {
        let cal = CellCalibration::sim_default();
        for arm in ArmId::ALL {
            let a = &cal.arms[arm.index()];
            let sim = sim_hal::base_in_cell(arm);
            assert!(
                (a.base_in_cell.translation.vector - sim.translation.vector).norm() < 1e-4,
                "{arm:?}"
            );
            assert!(a.base_in_cell.rotation.angle_to(&sim.rotation) < 1e-9);
            assert!((a.pad_offset_m - sim_hal::PAD_THICKNESS_M).abs() < 1e-12);
            assert_eq!(reference::POSES[arm.index()].rot_rad, a.reference_rot_rad);
        }
    }

    #[test]
    fn the_reference_flange_is_the_reference_pad() {
        let cal = CellCalibration::sim_default();
        for arm in ArmId::ALL {
            let pad = cal.arms[arm.index()].pad_pose_cell(&reference::POSES[arm.index()]);
            let want = sim_hal::pad_ref_cell_m(arm);
            assert!(
                (pad[0] - want[0]).abs() < 1e-4 && (pad[1] - want[1]).abs() < 1e-4,
                "{pad:?}"
            );
            assert!(pad[2] == 0.0 && pad[5].abs() < 1e-9);
        }
    }

    #[test]
    fn a_world_move_maps_to_the_same_pad_move_the_world_sees() {
        use sim_hal::world::{World, WorldConfig};
        let mut world = World::with_spring_contact(WorldConfig::default()).unwrap();
        let cal = CellCalibration::sim_default();
        for arm in ArmId::ALL {
            let model = *world.model();
            let mut target = reference::POSES[arm.index()];
            target.pos_m[0] += 0.003;
            target.pos_m[1] -= 0.002;
            target.rot_rad[2] += 0.04;
            let q = model
                .ik_pose(
                    &target,
                    &world.reference_q(arm),
                    &hal::kinematics::IkOptions::default(),
                )
                .unwrap();
            world.teleport(arm, &q);
            let seen = world.pads()[arm.index()];
            let ours = cal.arms[arm.index()].pad_pose_cell(&world.flange_pose_base(arm));
            assert!((ours[0] - seen.pos_cell_m[0]).abs() < 1e-4, "{arm:?} x");
            assert!((ours[1] - seen.pos_cell_m[1]).abs() < 1e-4, "{arm:?} y");
            // The cell-frame move, taken back into the base frame, is the base-frame move.
            let reference_pad = cal.arms[arm.index()].pad_pose_cell(&reference::POSES[arm.index()]);
            let d_cell: [f64; 6] = core::array::from_fn(|i| ours[i] - reference_pad[i]);
            let d_base = cal.arms[arm.index()].delta_to_base(&d_cell);
            assert!(
                (d_base[0] - 0.003).abs() < 1e-4 && (d_base[1] + 0.002).abs() < 1e-4,
                "{d_base:?}"
            );
            assert!((d_base[5] - 0.04).abs() < 1e-6, "{d_base:?}");
        }
    }
}
