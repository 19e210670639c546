//! The fabric's slip under the pads: the pad pose that puts the slipped fabric back where the
//! target image has it, and how far that is from the target pose.

use ipc_types::MAX_ARMS;
use sim_hal::world::World;

use crate::criterion::{TOL_DEG, TOL_MM};

/// A pose on the table, cell frame.
pub type Planar = nalgebra::Isometry2<f64>;

/// Distance of two poses on the table: x-y mm, |rz| deg.
pub fn planar_distance(a: &Planar, b: &Planar) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1e3,
        d.rotation.angle().abs().to_degrees(),
    )
}

/// `b`'s offset in `a`'s frame: `[dx mm, dy mm, drz deg]`.
pub fn planar_offset(a: &Planar, b: &Planar) -> [f64; 3] {
    let d = a.inverse() * b;
    [
        d.translation.vector.x * 1e3,
        d.translation.vector.y * 1e3,
        d.rotation.angle().to_degrees(),
    ]
}

/// Each pad's pose on the table and its patch's slip.
pub fn pads_and_slips(world: &World) -> [(Planar, Planar); MAX_ARMS] {
    core::array::from_fn(|i| {
        let p = &world.pads()[i];
        let s = world.contact().pad_slip(i);
        (
            Planar::new(
                nalgebra::Vector2::new(p.pos_cell_m[0], p.pos_cell_m[1]),
                p.rz_rad,
            ),
            Planar::new(s.shift_m.into(), s.turn_rad),
        )
    })
}

/// Per arm, a distance in mm and one in deg.
pub type PerArmMmDeg = ([f64; MAX_ARMS], [f64; MAX_ARMS]);

/// Whether some arm's distance is beyond the tolerance ([`TOL_MM`], [`TOL_DEG`]).
pub fn beyond_tolerance((mm, deg): &PerArmMmDeg) -> bool {
    mm.iter().any(|v| *v > TOL_MM) || deg.iter().any(|v| *v > TOL_DEG)
}

/// Per arm, from the pads and slips at the target and now: how far the slip moved the pad pose
/// that puts the fabric back where the target's lay (its distance from the target pose, mm and
/// deg), and the present pad's distance from that fabric-consistent pose.
pub fn slip_shift(
    at_target: &[(Planar, Planar); MAX_ARMS],
    now: &[(Planar, Planar); MAX_ARMS],
) -> (PerArmMmDeg, PerArmMmDeg) {
    let mut shift = ([0.0; 2], [0.0; 2]);
    let mut fabric_error = ([0.0; 2], [0.0; 2]);
    for (i, ((pad_t, slip_t), (pad_n, slip_n))) in at_target.iter().zip(now).enumerate() {
        // The pad pose whose patch lies where the target's patch lay.
        let fabric_pose = pad_t * slip_t * slip_n.inverse();
        (shift.0[i], shift.1[i]) = planar_distance(&fabric_pose, pad_t);
        (fabric_error.0[i], fabric_error.1[i]) = planar_distance(pad_n, &fabric_pose);
    }
    (shift, fabric_error)
}

/// Each pad's [`planar_offset`] from its pose at the target.
pub fn offsets(
    at_target: &[(Planar, Planar); MAX_ARMS],
    now: &[(Planar, Planar); MAX_ARMS],
) -> [[f64; 3]; MAX_ARMS] {
    core::array::from_fn(|i| planar_offset(&at_target[i].0, &now[i].0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fabric_consistent_pose_undoes_the_slip() {
        // The target pad at (-0.09, 0) yawed 0.2 rad, no slip then; since then the patch
        // turned by -0.01 rad and shifted 1 mm along the pad's x.
        let pad_t = Planar::new(nalgebra::Vector2::new(-0.09, 0.0), 0.2);
        let slip = Planar::new(nalgebra::Vector2::new(0.001, 0.0), -0.01);
        let fabric_pose = pad_t * Planar::identity() * slip.inverse();
        // That pad pose puts the slipped patch exactly where the target's patch was.
        let (mm, deg) = planar_distance(&(fabric_pose * slip), &pad_t);
        assert!(mm < 1e-12 && deg < 1e-12, "{mm} mm {deg} deg");
        let (mm, deg) = planar_distance(&fabric_pose, &pad_t);
        assert!((deg - 0.01f64.to_degrees()).abs() < 1e-12, "{deg}");
        assert!((mm - 1.0).abs() < 0.01, "{mm}");
    }
}
