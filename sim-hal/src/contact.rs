//! What the world asks of the fabric: step it with the pads' poses, read the forces on the pads.
//!
//! [`ContactModel`] is the seam between the world (arms, drives, sensors) and the fabric. The
//! full PBD cloth ([`crate::cloth::Cloth`]) implements it; so does [`SpringContact`], a
//! closed-form stand-in (a few floating-point operations per step) for tests that need
//! arms and sensors but not wrinkles.

use crate::PAD_RADIUS_M;
use crate::cloth::{Cloth, PadPose};

/// The fabric as the world sees it.
///
/// # Contract
/// - `step` advances by `dt_s` with the pads held at `pads` (A, B); it must not allocate and
///   must be deterministic.
/// - Forces are what fabric and table exert *on* pad `i`, cell frame, N (normal force +z);
///   the torque is about the vertical axis through the pad centre, N·m.
pub trait ContactModel {
    fn step(&mut self, dt_s: f64, pads: &[PadPose; 2]);
    fn pad_force_cell(&self, i: usize) -> [f64; 3];
    fn pad_torque_z_nm(&self, i: usize) -> f64;
    /// Height of the highest point of the fabric above the table, m.
    fn max_height_m(&self) -> f64;
}

impl ContactModel for Cloth {
    fn step(&mut self, dt_s: f64, pads: &[PadPose; 2]) {
        Cloth::step(self, dt_s, pads);
    }
    fn pad_force_cell(&self, i: usize) -> [f64; 3] {
        Cloth::pad_force_cell(self, i)
    }
    fn pad_torque_z_nm(&self, i: usize) -> f64 {
        Cloth::pad_torque_z_nm(self, i)
    }
    fn max_height_m(&self) -> f64 {
        Cloth::max_height_m(self)
    }
}

/// Parameters of [`SpringContact`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpringParams {
    /// Normal force of a pressing pad at zero squeeze, N.
    pub preload_n: f64,
    /// Normal stiffness per metre of squeeze, N/m.
    pub normal_n_per_m: f64,
    /// Tangential stiffness of the stuck patch, N/m.
    pub tangential_n_per_m: f64,
    /// Pad-on-table friction coefficient through the fabric (the patch slips above it).
    pub mu: f64,
    /// Stiffness of the fabric between the pads against stretching, N/m.
    pub stretch_n_per_m: f64,
    /// Rotational stiffness of the stuck patch about the pad axis, N·m/rad.
    pub torsion_nm_per_rad: f64,
}

impl Default for SpringParams {
    fn default() -> Self {
        Self {
            preload_n: 5.0,
            normal_n_per_m: 2500.0,
            tangential_n_per_m: 2000.0,
            mu: 0.6,
            stretch_n_per_m: 1000.0,
            torsion_nm_per_rad: 0.05,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct SpringPad {
    pressing: bool,
    anchor_m: [f64; 2],
    anchor_rz_rad: f64,
    force_n: [f64; 3],
    torque_z_nm: f64,
}

/// A closed-form stand-in for the cloth: each pressing pad sticks to its touch-down point
/// through a tangential spring capped by Coulomb friction (the anchor slides when the cap is
/// reached), the fabric between two pressing pads resists stretching beyond their distance at
/// the moment both were down, and compression shows as a tent of the slack length (a crude
/// `max_height_m`, no real buckling).
#[derive(Debug, Clone, PartialEq)]
pub struct SpringContact {
    params: SpringParams,
    pads: [SpringPad; 2],
    rest_distance_m: Option<f64>,
    max_height_m: f64,
}

impl Default for SpringContact {
    fn default() -> Self {
        Self::new(SpringParams::default())
    }
}

impl SpringContact {
    /// A flat fabric with both pads lifted.
    pub fn new(params: SpringParams) -> Self {
        Self {
            params,
            pads: [SpringPad::default(); 2],
            rest_distance_m: None,
            max_height_m: 0.0,
        }
    }
}

impl ContactModel for SpringContact {
    fn step(&mut self, _dt_s: f64, pads: &[PadPose; 2]) {
        let p = self.params;
        for (s, pose) in self.pads.iter_mut().zip(pads) {
            let xy = [pose.pos_cell_m[0], pose.pos_cell_m[1]];
            if !pose.pressing {
                *s = SpringPad::default();
                continue;
            }
            if !s.pressing {
                s.pressing = true;
                s.anchor_m = xy;
                s.anchor_rz_rad = pose.rz_rad;
            }
            let normal = p.preload_n + p.normal_n_per_m * (-pose.pos_cell_m[2]).max(0.0);
            let cap = p.mu * normal;
            let mut f = [
                -p.tangential_n_per_m * (xy[0] - s.anchor_m[0]),
                -p.tangential_n_per_m * (xy[1] - s.anchor_m[1]),
            ];
            let mag = f[0].hypot(f[1]);
            if mag > cap {
                // Slip: move the anchor so that the spring carries exactly the friction cap.
                let scale = cap / mag;
                f = [f[0] * scale, f[1] * scale];
                s.anchor_m = [
                    xy[0] + f[0] / p.tangential_n_per_m,
                    xy[1] + f[1] / p.tangential_n_per_m,
                ];
            }
            let mut tz = -p.torsion_nm_per_rad * (pose.rz_rad - s.anchor_rz_rad);
            let tz_cap = cap * PAD_RADIUS_M * 2.0 / 3.0;
            if tz.abs() > tz_cap {
                tz = tz.signum() * tz_cap;
                s.anchor_rz_rad = pose.rz_rad + tz / p.torsion_nm_per_rad;
            }
            s.force_n = [f[0], f[1], normal];
            s.torque_z_nm = tz;
        }
        self.max_height_m = 0.0;
        if self.pads[0].pressing && self.pads[1].pressing {
            let d = [
                pads[1].pos_cell_m[0] - pads[0].pos_cell_m[0],
                pads[1].pos_cell_m[1] - pads[0].pos_cell_m[1],
            ];
            let dist = d[0].hypot(d[1]);
            let rest = *self.rest_distance_m.get_or_insert(dist);
            if dist > rest && dist > 0.0 {
                let t = p.stretch_n_per_m * (dist - rest);
                let u = [d[0] / dist, d[1] / dist];
                // Stretched fabric pulls each pad toward the other.
                self.pads[0].force_n[0] += t * u[0];
                self.pads[0].force_n[1] += t * u[1];
                self.pads[1].force_n[0] -= t * u[0];
                self.pads[1].force_n[1] -= t * u[1];
            } else if dist < rest {
                // The slack forms a tent: two straight halves of length rest/2 over dist/2.
                self.max_height_m = 0.5 * (rest * rest - dist * dist).sqrt();
            }
        } else {
            self.rest_distance_m = None;
        }
    }

    fn pad_force_cell(&self, i: usize) -> [f64; 3] {
        self.pads.get(i).map_or([0.0; 3], |p| p.force_n)
    }

    fn pad_torque_z_nm(&self, i: usize) -> f64 {
        self.pads.get(i).map_or(0.0, |p| p.torque_z_nm)
    }

    fn max_height_m(&self) -> f64 {
        self.max_height_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pads(ax: f64, bx: f64) -> [PadPose; 2] {
        [
            PadPose::pressing_at([ax, 0.0], 0.0),
            PadPose::pressing_at([bx, 0.0], 0.0),
        ]
    }

    #[test]
    fn stretching_raises_tension_monotonically() {
        let mut c = SpringContact::default();
        c.step(1e-3, &pads(-0.09, 0.09));
        let mut last = 0.0;
        for k in 1..=10 {
            let s = k as f64 * 0.0005;
            c.step(1e-3, &pads(-0.09 - s, 0.09 + s));
            let pull = c.pad_force_cell(0)[0];
            assert!(pull > last, "{k}: {pull} <= {last}");
            last = pull;
        }
    }

    #[test]
    fn compression_raises_a_tent_and_return_flattens() {
        let mut c = SpringContact::default();
        c.step(1e-3, &pads(-0.09, 0.09));
        c.step(1e-3, &pads(-0.0875, 0.0875));
        assert!(c.max_height_m() > 0.003);
        c.step(1e-3, &pads(-0.09, 0.09));
        assert!(c.max_height_m() < 1e-9);
    }

    #[test]
    fn friction_caps_the_tangential_force() {
        let p = SpringParams::default();
        let mut c = SpringContact::new(p);
        let lifted = PadPose::lifted_at([0.5, 0.5], 0.0, 0.1);
        c.step(1e-3, &[PadPose::pressing_at([0.0, 0.0], 0.0), lifted]);
        c.step(1e-3, &[PadPose::pressing_at([0.05, 0.0], 0.0), lifted]);
        let f = c.pad_force_cell(0);
        assert!((f[0] + p.mu * p.preload_n).abs() < 1e-12);
        assert_eq!(c.pad_force_cell(1), [0.0; 3]);
        assert_eq!(f[2], p.preload_n);
    }
}
