//! The fabric: a square cloth on the table, pressed by two soft pads.
//!
//! # Model
//! Position-based dynamics (XPBD for the stretch terms) on a regular grid of particles
//! (`cells_per_side + 1` squared, default 41 x 41 over [`CLOTH_SIZE_M`]):
//! - stretch constraints on the grid edges and, softer, on both diagonals of every cell (shear);
//! - bending constraints on every three consecutive particles of a grid row or column. They act on
//!   height only (`z_i - (z_{i-1} + z_{i+1}) / 2`), so they resist curvature but never in-plane
//!   compression: compression must go somewhere, and with bending far softer than stretch it goes
//!   out of plane, which is how the cloth buckles into wrinkles;
//! - gravity, and the table at `z = 0` with static and kinetic friction for particles in contact.
//!   The table surface carries a seeded roughness of a few micrometres per particle. That is the
//!   "tiny out-of-plane perturbation" buckling needs: a perfectly flat sheet on a perfectly flat
//!   table has no out-of-plane direction to buckle into, and an initial perturbation would be
//!   flattened by gravity before the pads ever move;
//! - two pads, kinematic inputs each step ([`PadPose`]). When a pad goes down, the particles under
//!   its disc (radius [`PAD_RADIUS_M`]) stick to it and follow its translation and rotation about
//!   z. While the tangential load (force, and torque about the pad axis) stays under
//!   `pad_mu_static * normal force` the patch sticks; above it the patch slips against the pad
//!   until the load is back at `pad_mu_kinetic * normal force`.
//!
//! The cloth steps at its own rate (`substep_hz`, default 500 Hz) inside [`Cloth::step`], which
//! takes any `dt_s` (one 1 kHz control period, typically) and runs as many fixed substeps as the
//! accumulated time allows, so the result does not depend on how the caller slices time beyond
//! the substep grid.
//!
//! # Frames and units
//! Everything is in the cell frame of the crate root (metres, radians, newtons). Pad forces are
//! what the cloth and the table exert *on the pad*: the normal force is +z (the table pushes the
//! pad up), the tangential force points where the stretched cloth pulls.
//!
//! # Determinism and cost
//! Same seed and same inputs give a bit-identical state: every loop runs in a fixed order and
//! nothing depends on addresses, threads or the clock. All buffers are sized in [`Cloth::new`];
//! stepping never allocates.
//!
//! # Example
//! ```
//! use sim_hal::cloth::{Cloth, ClothParams, PadPose};
//! let mut cloth = Cloth::new(ClothParams::default(), 7).expect("default params are valid");
//! let pads = [PadPose::pressing_at(sim_hal::PAD_A_REF_CELL_M, 0.0),
//!             PadPose::pressing_at(sim_hal::PAD_B_REF_CELL_M, 0.0)];
//! for _ in 0..100 {
//!     cloth.step(0.001, &pads);
//! }
//! assert!(cloth.max_height_m() < 0.001);
//! ```

use crate::{CLOTH_SIZE_M, PAD_RADIUS_M};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The pose of one pad, given to the cloth as a kinematic input each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadPose {
    /// Centre of the pad's contact disc in the cell frame, m. While `pressing`, a negative z is
    /// the pad's squeeze into the table (it adds `pad_stiffness_n_per_m * -z` to the normal force);
    /// the cloth under the pad is held on the table either way.
    pub pos_cell_m: [f64; 3],
    /// Rotation of the pad about the vertical axis, rad.
    pub rz_rad: f64,
    /// True while the pad is down on the cloth.
    pub pressing: bool,
}

impl PadPose {
    /// A pad down on the cloth at `xy_m` with rotation `rz_rad`.
    pub fn pressing_at(xy_m: [f64; 2], rz_rad: f64) -> Self {
        Self {
            pos_cell_m: [xy_m[0], xy_m[1], 0.0],
            rz_rad,
            pressing: true,
        }
    }

    /// A pad lifted `height_m` above the table at `xy_m`.
    pub fn lifted_at(xy_m: [f64; 2], rz_rad: f64, height_m: f64) -> Self {
        Self {
            pos_cell_m: [xy_m[0], xy_m[1], height_m],
            rz_rad,
            pressing: false,
        }
    }
}

/// Physical and numerical parameters of the cloth.
#[derive(Debug, Clone, PartialEq)]
pub struct ClothParams {
    /// Grid cells along each side; the grid has `(cells_per_side + 1)^2` particles.
    pub cells_per_side: usize,
    /// Edge length of the square cloth, m.
    pub size_m: f64,
    /// Total mass, kg (a 25 cm square of cotton blend is about 10 g).
    pub mass_kg: f64,
    /// Rate of the internal fixed substep, Hz.
    pub substep_hz: f64,
    /// Constraint iterations per substep.
    pub iterations: usize,
    /// Stiffness of one grid edge, N/m (force per metre of elongation). Also the stiffness used to
    /// turn edge strain into the pad forces.
    pub stretch_stiffness_n_per_m: f64,
    /// Stiffness of one diagonal (shear) edge, N/m.
    pub shear_stiffness_n_per_m: f64,
    /// Bending stiffness as a PBD factor in [0, 1] per iteration; keep it well below 1 so that
    /// compression buckles the cloth instead of being resisted in plane.
    pub bend_stiffness: f64,
    /// Velocity damping, 1/s (fraction of velocity removed per second).
    pub damping_per_s: f64,
    /// Gravity, m/s^2 (positive, pointing down).
    pub gravity_m_s2: f64,
    /// Static friction coefficient between cloth and table.
    pub table_mu_static: f64,
    /// Kinetic friction coefficient between cloth and table.
    pub table_mu_kinetic: f64,
    /// Static friction coefficient between pad and cloth.
    pub pad_mu_static: f64,
    /// Kinetic friction coefficient between pad and cloth.
    pub pad_mu_kinetic: f64,
    /// Normal force of a pressing pad at zero squeeze, N.
    pub pad_preload_n: f64,
    /// Extra normal force per metre of squeeze (`-pos_cell_m[2]`), N/m.
    pub pad_stiffness_n_per_m: f64,
    /// Amplitude of the seeded table roughness under each particle, m.
    pub roughness_m: f64,
    /// Amplitude of the seeded smooth waviness of the table (a few long-wave bumps), m.
    pub waviness_m: f64,
    /// Rest kink (height of a particle over the mean of its two grid neighbours) per unit of
    /// in-plane compressive strain beyond `buckle_dead_strain`, in grid spacings. See
    /// `Cloth::update_bend_targets` on why the model needs it.
    pub buckle_gain: f64,
    /// Compressive strain the cloth takes in plane before it is pushed out of plane.
    pub buckle_dead_strain: f64,
}

impl Default for ClothParams {
    fn default() -> Self {
        Self {
            cells_per_side: 40,
            size_m: CLOTH_SIZE_M,
            mass_kg: 0.010,
            substep_hz: 500.0,
            iterations: 6,
            stretch_stiffness_n_per_m: 1000.0,
            shear_stiffness_n_per_m: 400.0,
            bend_stiffness: 0.05,
            damping_per_s: 8.0,
            gravity_m_s2: 9.81,
            table_mu_static: 0.6,
            table_mu_kinetic: 0.4,
            pad_mu_static: 1.0,
            pad_mu_kinetic: 0.8,
            pad_preload_n: 5.0,
            pad_stiffness_n_per_m: 2500.0,
            roughness_m: 20e-6,
            waviness_m: 0.0,
            buckle_gain: 4.0,
            buckle_dead_strain: 0.002,
        }
    }
}

/// A parameter outside its accepted range.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("cloth parameter `{field}` = {value} is outside {accepted}")]
pub struct ClothParamError {
    /// The field of [`ClothParams`].
    pub field: &'static str,
    /// The value given.
    pub value: f64,
    /// The accepted range, in words.
    pub accepted: &'static str,
}

/// One distance constraint.
#[derive(Debug, Clone, Copy)]
struct Edge {
    a: u32,
    b: u32,
    rest_m: f64,
    stiffness_n_per_m: f64,
    /// Share of the correction each end takes, `w / (w_a + w_b + alpha)`: constant between
    /// press and lift, so the solver loop needs no division for it.
    ka: f64,
    kb: f64,
}

/// One bending triple `a - m - b` with its precomputed correction shares.
#[derive(Debug, Clone, Copy)]
struct Bend {
    a: u32,
    m: u32,
    b: u32,
    ka: f64,
    km: f64,
    kb: f64,
}

/// No pad owns the particle.
const FREE: u8 = 0;

/// Contact state of one pad.
#[derive(Debug, Clone)]
struct PadContact {
    /// Particles stuck to this pad.
    attached: Vec<u32>,
    /// Force of cloth and table on the pad, cell frame, N.
    force_n: [f64; 3],
    /// Torque of the cloth on the pad about its vertical axis, N m.
    torque_z_nm: f64,
    /// Whether the pad pressed during the last substep (to see press and lift transitions).
    was_pressing: bool,
    /// How the stuck patch has slipped against the pad since the pad went down.
    slip: PadSlip,
}

/// How the patch stuck to a pad has slipped against the pad since the pad went down: a patch
/// point that was at `a` in the pad frame when the pad pressed is now at `R(turn_rad) a + shift_m`.
///
/// Zero while the load stays under static friction. After a slip the fabric no longer returns
/// to where it was when the pad returns to its pose: the pad pose that puts the fabric back is
/// the old one composed with the inverse slip: where an observer of the fabric alone (a camera
/// that cannot see the pads, a force sensor) would put the pad, were the rest of the fabric
/// back in its old state too.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PadSlip {
    /// Translation in the pad frame, m.
    pub shift_m: [f64; 2],
    /// Rotation about the pad axis, rad.
    pub turn_rad: f64,
}

/// The cloth simulation. See the module docs.
#[derive(Debug, Clone)]
pub struct Cloth {
    params: ClothParams,
    /// Particles per side.
    side: usize,
    substep_s: f64,
    accum_s: f64,
    particle_mass_kg: f64,
    pos: Vec<[f64; 3]>,
    prev: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
    rest: Vec<[f64; 3]>,
    inv_mass: Vec<f64>,
    /// Table height under each particle (the seeded roughness), m.
    floor_m: Vec<f64>,
    /// How far the table pushed each particle up this substep, m (the normal "impulse" for
    /// friction).
    table_push_m: Vec<f64>,
    /// Rest kink of each bending triple this substep, m.
    bend_target_m: Vec<f64>,
    /// Seeded factor on the buckling push of each particle.
    buckle_bias: Vec<f64>,
    /// 0 = free, 1 = stuck to pad A, 2 = stuck to pad B.
    owner: Vec<u8>,
    /// Position of each stuck particle in its pad's frame (x, y), m.
    anchor_m: Vec<[f64; 2]>,
    edges: Vec<Edge>,
    /// Grid-edge count; `edges[..grid_edges]` are the boundary edges used for pad forces.
    grid_edges: usize,
    bends: Vec<Bend>,
    triangles: Vec<[u32; 3]>,
    pads: [PadContact; 2],
    /// The masses changed since the constraint weights were computed.
    weights_dirty: bool,
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    accepted: &'static str,
) -> Result<(), ClothParamError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(ClothParamError {
            field,
            value,
            accepted,
        })
    }
}

impl Cloth {
    /// A flat cloth centred on the cell origin, its sides along x and y.
    ///
    /// `seed` draws the table roughness (the buckling perturbation).
    ///
    /// # Errors
    /// [`ClothParamError`] when a parameter is outside its range.
    pub fn new(params: ClothParams, seed: u64) -> Result<Self, ClothParamError> {
        let p = &params;
        let cells = p.cells_per_side as f64;
        check(
            "cells_per_side",
            cells,
            (2..=200).contains(&p.cells_per_side),
            "2..=200",
        )?;
        check("size_m", p.size_m, p.size_m > 0.0, "> 0")?;
        check("mass_kg", p.mass_kg, p.mass_kg > 0.0, "> 0")?;
        check("substep_hz", p.substep_hz, p.substep_hz >= 10.0, ">= 10")?;
        check(
            "iterations",
            p.iterations as f64,
            (1..=100).contains(&p.iterations),
            "1..=100",
        )?;
        check(
            "stretch_stiffness_n_per_m",
            p.stretch_stiffness_n_per_m,
            p.stretch_stiffness_n_per_m > 0.0,
            "> 0",
        )?;
        check(
            "shear_stiffness_n_per_m",
            p.shear_stiffness_n_per_m,
            p.shear_stiffness_n_per_m > 0.0,
            "> 0",
        )?;
        check(
            "bend_stiffness",
            p.bend_stiffness,
            (0.0..=1.0).contains(&p.bend_stiffness),
            "[0, 1]",
        )?;
        check(
            "damping_per_s",
            p.damping_per_s,
            p.damping_per_s >= 0.0,
            ">= 0",
        )?;
        check(
            "gravity_m_s2",
            p.gravity_m_s2,
            p.gravity_m_s2 >= 0.0,
            ">= 0",
        )?;
        for (field, v) in [
            ("table_mu_static", p.table_mu_static),
            ("table_mu_kinetic", p.table_mu_kinetic),
            ("pad_mu_static", p.pad_mu_static),
            ("pad_mu_kinetic", p.pad_mu_kinetic),
            ("pad_preload_n", p.pad_preload_n),
            ("pad_stiffness_n_per_m", p.pad_stiffness_n_per_m),
            ("roughness_m", p.roughness_m),
            ("waviness_m", p.waviness_m),
            ("buckle_gain", p.buckle_gain),
            ("buckle_dead_strain", p.buckle_dead_strain),
        ] {
            check(field, v, v >= 0.0, ">= 0")?;
        }

        let side = p.cells_per_side + 1;
        let n = side * side;
        let h = p.size_m / cells;
        let idx = |r: usize, c: usize| (r * side + c) as u32;

        let mut rest = Vec::with_capacity(n);
        for r in 0..side {
            for c in 0..side {
                rest.push([
                    -0.5 * p.size_m + c as f64 * h,
                    -0.5 * p.size_m + r as f64 * h,
                    0.0,
                ]);
            }
        }

        // Constraints come in colour groups whose members share no particle (even then odd
        // columns, rows, ...). Gauss-Seidel stays Gauss-Seidel, but consecutive projections no
        // longer wait on each other's stores, which roughly doubles the solver's speed.
        let mut edges = Vec::new();
        let stretch = p.stretch_stiffness_n_per_m;
        for parity in 0..2 {
            for r in 0..side {
                for c in (parity..side - 1).step_by(2) {
                    edges.push((idx(r, c), idx(r, c + 1), h, stretch));
                }
            }
        }
        for parity in 0..2 {
            for r in (parity..side - 1).step_by(2) {
                for c in 0..side {
                    edges.push((idx(r, c), idx(r + 1, c), h, stretch));
                }
            }
        }
        let grid_edges = edges.len();
        let diag = h * std::f64::consts::SQRT_2;
        let shear = p.shear_stiffness_n_per_m;
        for anti in [false, true] {
            for parity in 0..2 {
                for r in (parity..side - 1).step_by(2) {
                    for c in 0..side - 1 {
                        if anti {
                            edges.push((idx(r, c + 1), idx(r + 1, c), diag, shear));
                        } else {
                            edges.push((idx(r, c), idx(r + 1, c + 1), diag, shear));
                        }
                    }
                }
            }
        }
        let edges = edges
            .into_iter()
            .map(|(a, b, rest_m, stiffness_n_per_m)| Edge {
                a,
                b,
                rest_m,
                stiffness_n_per_m,
                ka: 0.0,
                kb: 0.0,
            })
            .collect();

        let mut bends = Vec::new();
        for phase in 0..3 {
            for r in 0..side {
                for c in (1 + phase..side - 1).step_by(3) {
                    bends.push((idx(r, c - 1), idx(r, c), idx(r, c + 1)));
                }
            }
        }
        for phase in 0..3 {
            for r in (1 + phase..side - 1).step_by(3) {
                for c in 0..side {
                    bends.push((idx(r - 1, c), idx(r, c), idx(r + 1, c)));
                }
            }
        }
        let bends: Vec<Bend> = bends
            .into_iter()
            .map(|(a, m, b)| Bend {
                a,
                m,
                b,
                ka: 0.0,
                km: 0.0,
                kb: 0.0,
            })
            .collect();

        // Alternate the split diagonal so that the mesh has no preferred direction.
        let mut triangles = Vec::with_capacity(2 * (side - 1) * (side - 1));
        for r in 0..side - 1 {
            for c in 0..side - 1 {
                let (a, b, cc, d) = (idx(r, c), idx(r, c + 1), idx(r + 1, c + 1), idx(r + 1, c));
                if (r + c) % 2 == 0 {
                    triangles.push([a, b, cc]);
                    triangles.push([a, cc, d]);
                } else {
                    triangles.push([a, b, d]);
                    triangles.push([b, cc, d]);
                }
            }
        }

        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // A few plane waves of 4 to 12 cm wavelength in random directions, scaled to [0, 1].
        let waves: Vec<[f64; 3]> = (0..6)
            .map(|_| {
                let lambda_m = 0.04 + 0.08 * rng.random::<f64>();
                let dir = std::f64::consts::TAU * rng.random::<f64>();
                let k = std::f64::consts::TAU / lambda_m;
                [
                    k * dir.cos(),
                    k * dir.sin(),
                    std::f64::consts::TAU * rng.random::<f64>(),
                ]
            })
            .collect();
        let wave_at = |q: &[f64; 3]| -> f64 {
            let s: f64 = waves
                .iter()
                .map(|w| (w[0] * q[0] + w[1] * q[1] + w[2]).sin())
                .sum();
            0.5 + 0.5 * s / waves.len() as f64
        };
        let floor_m = rest
            .iter()
            .map(|q| p.waviness_m * wave_at(q) + p.roughness_m * rng.random::<f64>())
            .collect::<Vec<_>>();
        // The same kind of smooth field, in [0.5, 1.5], decides where compression buckles first.
        let waves: Vec<[f64; 3]> = (0..6)
            .map(|_| {
                let lambda_m = 0.04 + 0.08 * rng.random::<f64>();
                let dir = std::f64::consts::TAU * rng.random::<f64>();
                let k = std::f64::consts::TAU / lambda_m;
                [
                    k * dir.cos(),
                    k * dir.sin(),
                    std::f64::consts::TAU * rng.random::<f64>(),
                ]
            })
            .collect();
        let buckle_bias = rest
            .iter()
            .map(|q| {
                let s: f64 = waves
                    .iter()
                    .map(|w| (w[0] * q[0] + w[1] * q[1] + w[2]).sin())
                    .sum();
                1.0 + s / waves.len() as f64
            })
            .collect::<Vec<_>>();

        let pad = PadContact {
            attached: Vec::with_capacity(n),
            force_n: [0.0; 3],
            torque_z_nm: 0.0,
            was_pressing: false,
            slip: PadSlip::default(),
        };
        let mut cloth = Self {
            substep_s: 1.0 / p.substep_hz,
            particle_mass_kg: p.mass_kg / n as f64,
            side,
            accum_s: 0.0,
            pos: rest.clone(),
            prev: rest.clone(),
            vel: vec![[0.0; 3]; n],
            rest,
            inv_mass: vec![0.0; n],
            floor_m,
            table_push_m: vec![0.0; n],
            bend_target_m: vec![0.0; bends.len()],
            buckle_bias,
            owner: vec![FREE; n],
            anchor_m: vec![[0.0; 2]; n],
            edges,
            grid_edges,
            bends,
            triangles,
            pads: [pad.clone(), pad],
            weights_dirty: true,
            params,
        };
        cloth.reset_flat();
        Ok(cloth)
    }

    /// Lays the cloth flat at its initial place, at rest, with both pads released.
    pub fn reset_flat(&mut self) {
        let inv = 1.0 / self.particle_mass_kg;
        for i in 0..self.pos.len() {
            let [x, y, _] = self.rest[i];
            self.pos[i] = [x, y, self.floor_m[i]];
            self.prev[i] = self.pos[i];
            self.vel[i] = [0.0; 3];
            self.inv_mass[i] = inv;
            self.owner[i] = FREE;
            self.table_push_m[i] = 0.0;
        }
        for pad in &mut self.pads {
            pad.attached.clear();
            pad.force_n = [0.0; 3];
            pad.torque_z_nm = 0.0;
            pad.was_pressing = false;
            pad.slip = PadSlip::default();
        }
        self.accum_s = 0.0;
        self.weights_dirty = true;
    }

    /// The parameters this cloth was built with.
    pub fn params(&self) -> &ClothParams {
        &self.params
    }

    /// Particles per side of the grid.
    pub fn particles_per_side(&self) -> usize {
        self.side
    }

    /// Particle positions in the cell frame, m, row-major (row along +y, column along +x).
    pub fn positions_cell_m(&self) -> &[[f64; 3]] {
        &self.pos
    }

    /// Triangles of the render mesh as indices into [`Cloth::positions_cell_m`],
    /// counter-clockwise seen from above in the flat state.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Height of the highest particle above the table, m.
    pub fn max_height_m(&self) -> f64 {
        self.pos.iter().map(|p| p[2]).fold(0.0, f64::max)
    }

    /// Mean position of all particles, m (where the cloth as a whole has been carried).
    pub fn centroid_cell_m(&self) -> [f64; 3] {
        let mut s = [0.0; 3];
        for p in &self.pos {
            for k in 0..3 {
                s[k] += p[k];
            }
        }
        let n = self.pos.len() as f64;
        [s[0] / n, s[1] / n, s[2] / n]
    }

    /// Force that cloth and table exert on pad `i` (0 = A, 1 = B), cell frame, N; zero while the
    /// pad is lifted or for `i > 1`.
    pub fn pad_force_cell(&self, i: usize) -> [f64; 3] {
        self.pads.get(i).map_or([0.0; 3], |p| p.force_n)
    }

    /// Torque of the cloth on pad `i` about the vertical axis through its centre, N m.
    pub fn pad_torque_z_nm(&self, i: usize) -> f64 {
        self.pads.get(i).map_or(0.0, |p| p.torque_z_nm)
    }

    /// How pad `i`'s stuck patch has slipped since the pad went down; zero while lifted.
    pub fn pad_slip(&self, i: usize) -> PadSlip {
        self.pads.get(i).map_or(PadSlip::default(), |p| p.slip)
    }

    /// Number of particles stuck to pad `i`.
    pub fn pad_attached_count(&self, i: usize) -> usize {
        self.pads.get(i).map_or(0, |p| p.attached.len())
    }

    /// Advances the cloth by `dt_s` with the pads held at `pads` (A, B).
    ///
    /// Runs the whole substeps that fit into the time accumulated so far; the remainder carries
    /// over to the next call. Non-finite or negative `dt_s` is ignored.
    pub fn step(&mut self, dt_s: f64, pads: &[PadPose; 2]) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        self.accum_s += dt_s;
        // Tolerate rounding so that 2 x 1 ms makes one 2 ms substep exactly.
        let eps = 1e-9 * self.substep_s;
        while self.accum_s + eps >= self.substep_s {
            self.accum_s -= self.substep_s;
            self.substep(pads);
        }
        if self.accum_s < 0.0 {
            self.accum_s = 0.0;
        }
    }

    fn pad_transform(pad: &PadPose, local: [f64; 2]) -> [f64; 2] {
        let (s, c) = pad.rz_rad.sin_cos();
        [
            pad.pos_cell_m[0] + c * local[0] - s * local[1],
            pad.pos_cell_m[1] + s * local[0] + c * local[1],
        ]
    }

    fn pad_inverse(pad: &PadPose, world: [f64; 2]) -> [f64; 2] {
        let (s, c) = pad.rz_rad.sin_cos();
        let dx = world[0] - pad.pos_cell_m[0];
        let dy = world[1] - pad.pos_cell_m[1];
        [c * dx + s * dy, -s * dx + c * dy]
    }

    fn pad_normal_n(&self, pad: &PadPose) -> f64 {
        self.params.pad_preload_n
            + self.params.pad_stiffness_n_per_m * (-pad.pos_cell_m[2]).max(0.0)
    }

    /// Attaches the particles under a pad that just went down; releases them when it lifts.
    fn update_attachment(&mut self, i: usize, pad: &PadPose) {
        let tag = i as u8 + 1;
        let inv = 1.0 / self.particle_mass_kg;
        if pad.pressing && !self.pads[i].was_pressing {
            self.pads[i].slip = PadSlip::default();
            let r2 = PAD_RADIUS_M * PAD_RADIUS_M;
            for k in 0..self.pos.len() {
                if self.owner[k] != FREE {
                    continue;
                }
                let local = Self::pad_inverse(pad, [self.pos[k][0], self.pos[k][1]]);
                if local[0] * local[0] + local[1] * local[1] <= r2 {
                    self.owner[k] = tag;
                    self.anchor_m[k] = local;
                    self.inv_mass[k] = 0.0;
                    self.pads[i].attached.push(k as u32);
                    self.weights_dirty = true;
                }
            }
        } else if !pad.pressing && self.pads[i].was_pressing {
            for &k in &self.pads[i].attached {
                let k = k as usize;
                self.owner[k] = FREE;
                self.inv_mass[k] = inv;
            }
            self.weights_dirty = true;
            self.pads[i].attached.clear();
            self.pads[i].force_n = [0.0; 3];
            self.pads[i].torque_z_nm = 0.0;
            self.pads[i].slip = PadSlip::default();
        }
        self.pads[i].was_pressing = pad.pressing;
    }

    fn substep(&mut self, pads: &[PadPose; 2]) {
        let dt = self.substep_s;
        for (i, pad) in pads.iter().enumerate() {
            self.update_attachment(i, pad);
        }

        // Predict free particles; move stuck ones with their pads.
        let damp = (1.0 - self.params.damping_per_s * dt).max(0.0);
        let g = self.params.gravity_m_s2;
        for k in 0..self.pos.len() {
            self.prev[k] = self.pos[k];
            self.table_push_m[k] = 0.0;
            let owner = self.owner[k];
            if owner == FREE {
                let v = &mut self.vel[k];
                v[0] *= damp;
                v[1] *= damp;
                v[2] = v[2] * damp - g * dt;
                let p = &mut self.pos[k];
                *p = [p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt];
            } else {
                let pad = &pads[owner as usize - 1];
                let xy = Self::pad_transform(pad, self.anchor_m[k]);
                self.pos[k] = [xy[0], xy[1], self.floor_m[k]];
            }
        }

        if self.weights_dirty {
            self.update_weights();
        }
        self.update_bend_targets();
        for _ in 0..self.params.iterations {
            for e in &self.edges {
                let (a, b) = (e.a as usize, e.b as usize);
                if e.ka == 0.0 && e.kb == 0.0 {
                    continue;
                }
                let pa = self.pos[a];
                let pb = self.pos[b];
                let d = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                if len < 1e-12 {
                    continue;
                }
                let s = (len - e.rest_m) / len;
                let (sa, sb) = (e.ka * s, e.kb * s);
                self.pos[a] = [pa[0] + sa * d[0], pa[1] + sa * d[1], pa[2] + sa * d[2]];
                self.pos[b] = [pb[0] - sb * d[0], pb[1] - sb * d[1], pb[2] - sb * d[2]];
            }
            for (t, kink) in self.bends.iter().zip(&self.bend_target_m) {
                let (a, m, b) = (t.a as usize, t.m as usize, t.b as usize);
                let c = self.pos[m][2] - 0.5 * (self.pos[a][2] + self.pos[b][2]) - kink;
                self.pos[m][2] -= t.km * c;
                self.pos[a][2] += t.ka * c;
                self.pos[b][2] += t.kb * c;
            }
            for k in 0..self.pos.len() {
                let f = self.floor_m[k];
                if self.pos[k][2] < f {
                    self.table_push_m[k] += f - self.pos[k][2];
                    self.pos[k][2] = f;
                }
            }
        }

        // Table friction (Macklin et al. 2014): the tangential step is cancelled while it stays
        // within mu_s times the normal push of this substep, and shortened by mu_k times it
        // otherwise.
        let (mus, muk) = (self.params.table_mu_static, self.params.table_mu_kinetic);
        for k in 0..self.pos.len() {
            let push = self.table_push_m[k];
            if push <= 0.0 || self.owner[k] != FREE {
                continue;
            }
            let dx = self.pos[k][0] - self.prev[k][0];
            let dy = self.pos[k][1] - self.prev[k][1];
            let t = (dx * dx + dy * dy).sqrt();
            if t <= mus * push {
                self.pos[k][0] = self.prev[k][0];
                self.pos[k][1] = self.prev[k][1];
            } else {
                let keep = 1.0 - muk * push / t;
                self.pos[k][0] = self.prev[k][0] + keep * dx;
                self.pos[k][1] = self.prev[k][1] + keep * dy;
            }
        }

        let inv_dt = 1.0 / dt;
        for k in 0..self.pos.len() {
            for a in 0..3 {
                self.vel[k][a] = (self.pos[k][a] - self.prev[k][a]) * inv_dt;
            }
        }

        for (i, pad) in pads.iter().enumerate() {
            self.pad_load_and_slip(i, pad);
        }
    }

    /// Sets the rest kink of every bending triple from the compression of its two edges.
    ///
    /// A few Gauss-Seidel iterations per substep make the PBD sheet far softer in plane than real
    /// fabric: it takes several per cent of compression in plane, and the out-of-plane push that
    /// compression gives through the edge directions is smaller than one substep of gravity until
    /// a wrinkle is already millimetres high, so a tiny perturbation never grows. Real fabric,
    /// stiff in plane and light, buckles at once. This stands in for the missing in-plane
    /// stiffness: compression beyond a small dead band gives the triple an upward rest kink (the
    /// table is below), modulated by a seeded smooth field so that wrinkles start in a
    /// seed-dependent place. The kinks of a compressed band add up to a ridge; as it rises its
    /// edges regain their length, which removes the kink again. Without compression the target
    /// is zero and bending flattens the cloth.
    fn update_bend_targets(&mut self) {
        let gain = self.params.buckle_gain;
        let dead = self.params.buckle_dead_strain;
        let h = self.params.size_m / self.params.cells_per_side as f64;
        for (t, target) in self.bends.iter().zip(self.bend_target_m.iter_mut()) {
            *target = 0.0;
            if gain <= 0.0 {
                continue;
            }
            let (a, m, b) = (t.a as usize, t.m as usize, t.b as usize);
            let len = |i: usize, j: usize| {
                let (p, q) = (self.pos[i], self.pos[j]);
                ((q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)).sqrt()
            };
            let strain = 1.0 - (len(a, m) + len(m, b)) / (2.0 * h);
            if strain > dead {
                *target = gain * (strain - dead) * h * self.buckle_bias[m];
            }
        }
    }

    /// Recomputes the constraints' correction shares after a press or lift changed the masses.
    fn update_weights(&mut self) {
        let inv_dt2 = 1.0 / (self.substep_s * self.substep_s);
        for e in &mut self.edges {
            let (wa, wb) = (self.inv_mass[e.a as usize], self.inv_mass[e.b as usize]);
            // XPBD without the lambda memory: the compliance term keeps the physical stiffness,
            // and with these masses it is nearly rigid per iteration anyway.
            let alpha = inv_dt2 / e.stiffness_n_per_m;
            let w = wa + wb;
            (e.ka, e.kb) = if w > 0.0 {
                (wa / (w + alpha), wb / (w + alpha))
            } else {
                (0.0, 0.0)
            };
        }
        let bend = self.params.bend_stiffness;
        for t in &mut self.bends {
            let (wa, wm, wb) = (
                self.inv_mass[t.a as usize],
                self.inv_mass[t.m as usize],
                self.inv_mass[t.b as usize],
            );
            let w = wm + 0.25 * (wa + wb);
            (t.ka, t.km, t.kb) = if w > 0.0 && bend > 0.0 {
                (0.5 * bend * wa / w, bend * wm / w, 0.5 * bend * wb / w)
            } else {
                (0.0, 0.0, 0.0)
            };
        }
        self.weights_dirty = false;
    }

    /// Sums the pull of the grid edges that leave pad `i`'s patch, then lets the patch slip
    /// where that load exceeds static friction.
    fn pad_load_and_slip(&mut self, i: usize, pad: &PadPose) {
        if !pad.pressing {
            self.pads[i].force_n = [0.0; 3];
            self.pads[i].torque_z_nm = 0.0;
            return;
        }
        let tag = i as u8 + 1;
        let c = pad.pos_cell_m;
        let mut f = [0.0; 3];
        let mut tau = 0.0;
        let mut k_lin = 0.0;
        let mut k_rot = 0.0;
        for e in &self.edges[..self.grid_edges] {
            let (oa, ob) = (self.owner[e.a as usize], self.owner[e.b as usize]);
            let (p, q) = if oa == tag && ob != tag {
                (e.a as usize, e.b as usize)
            } else if ob == tag && oa != tag {
                (e.b as usize, e.a as usize)
            } else {
                continue;
            };
            let pp = self.pos[p];
            let pq = self.pos[q];
            let d = [pq[0] - pp[0], pq[1] - pp[1], pq[2] - pp[2]];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if len < 1e-12 {
                continue;
            }
            let mag = e.stiffness_n_per_m * (len - e.rest_m) / len;
            let fe = [mag * d[0], mag * d[1], mag * d[2]];
            for a in 0..3 {
                f[a] += fe[a];
            }
            let r = [pp[0] - c[0], pp[1] - c[1]];
            tau += r[0] * fe[1] - r[1] * fe[0];
            k_lin += e.stiffness_n_per_m;
            k_rot += e.stiffness_n_per_m * (r[0] * r[0] + r[1] * r[1]);
        }
        let normal = self.pad_normal_n(pad);
        self.pads[i].force_n = [f[0], f[1], f[2] + normal];
        self.pads[i].torque_z_nm = tau;

        // Slip: move the patch (its anchors) along the load until the load would drop to the
        // kinetic limit. Using the summed edge stiffness overestimates the patch stiffness, so
        // each substep slips a bit less than needed and the slip converges over substeps
        // instead of overshooting.
        let ft = (f[0] * f[0] + f[1] * f[1]).sqrt();
        let mut shift = [0.0; 2];
        if ft > self.params.pad_mu_static * normal && k_lin > 0.0 {
            let excess = ft - self.params.pad_mu_kinetic * normal;
            let s = excess / k_lin / ft;
            shift = [s * f[0], s * f[1]];
        }
        // A uniformly pressed disc holds a torque of mu N (2/3) R before it turns.
        let tau_max = self.params.pad_mu_static * normal * (2.0 / 3.0) * PAD_RADIUS_M;
        let mut turn = 0.0;
        if tau.abs() > tau_max && k_rot > 0.0 {
            let tau_kin = self.params.pad_mu_kinetic * normal * (2.0 / 3.0) * PAD_RADIUS_M;
            turn = (tau.abs() - tau_kin) / k_rot * tau.signum();
        }
        if shift == [0.0; 2] && turn == 0.0 {
            return;
        }
        let (s, co) = pad.rz_rad.sin_cos();
        // The shift in the pad frame.
        let local_shift = [co * shift[0] + s * shift[1], -s * shift[0] + co * shift[1]];
        let (st, ct) = turn.sin_cos();
        let slip = &mut self.pads[i].slip;
        let t = slip.shift_m;
        slip.shift_m = [
            ct * t[0] - st * t[1] + local_shift[0],
            st * t[0] + ct * t[1] + local_shift[1],
        ];
        slip.turn_rad += turn;
        for &k in &self.pads[i].attached {
            let a = &mut self.anchor_m[k as usize];
            let rotated = [ct * a[0] - st * a[1], st * a[0] + ct * a[1]];
            *a = [rotated[0] + local_shift[0], rotated[1] + local_shift[1]];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{PAD_A_REF_CELL_M, PAD_B_REF_CELL_M};

    fn pads_at(dxa: f64, dxb: f64) -> [PadPose; 2] {
        [
            PadPose::pressing_at([PAD_A_REF_CELL_M[0] + dxa, PAD_A_REF_CELL_M[1]], 0.0),
            PadPose::pressing_at([PAD_B_REF_CELL_M[0] + dxb, PAD_B_REF_CELL_M[1]], 0.0),
        ]
    }

    #[test]
    fn rejects_bad_params() {
        let p = ClothParams {
            substep_hz: f64::NAN,
            ..ClothParams::default()
        };
        let e = Cloth::new(p, 0).err();
        assert_eq!(e.map(|e| e.field), Some("substep_hz"));
    }

    /// Rotates pad A to `deg` over 1 s and back over 1 s, then holds 0.5 s; returns the slip
    /// record and the measured rotation of the particles that started under the pad.
    fn twist_and_return(deg: f64) -> (PadSlip, f64) {
        let mut cloth = Cloth::new(ClothParams::default(), 1).expect("params");
        let pads = |rz: f64| {
            [
                PadPose::pressing_at(PAD_A_REF_CELL_M, rz),
                PadPose::pressing_at(PAD_B_REF_CELL_M, 0.0),
            ]
        };
        for _ in 0..500 {
            cloth.step(0.001, &pads(0.0));
        }
        let c = PAD_A_REF_CELL_M;
        let under: Vec<(usize, [f64; 2])> = cloth
            .positions_cell_m()
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                let r = [p[0] - c[0], p[1] - c[1]];
                (r[0].hypot(r[1]) < 0.9 * PAD_RADIUS_M).then_some((i, r))
            })
            .collect();
        let th = deg.to_radians();
        for k in 0..2500 {
            let f = if k < 1000 {
                k as f64 / 1000.0
            } else {
                (2000 - k.min(2000)) as f64 / 1000.0
            };
            cloth.step(0.001, &pads(th * f));
        }
        let p = cloth.positions_cell_m();
        let (mut sin, mut cos) = (0.0, 0.0);
        for &(i, r0) in &under {
            let r = [p[i][0] - c[0], p[i][1] - c[1]];
            sin += r0[0] * r[1] - r0[1] * r[0];
            cos += r0[0] * r[0] + r0[1] * r[1];
        }
        (cloth.pad_slip(0), sin.atan2(cos))
    }

    #[test]
    fn a_small_twist_does_not_slip() {
        let (slip, patch) = twist_and_return(2.0);
        assert!(slip.turn_rad.abs() < 1e-9, "{slip:?}");
        assert!(patch.abs() < 1e-6, "the patch came back to {patch} rad");
    }

    #[test]
    fn a_large_twist_slips_and_the_record_says_by_how_much() {
        let (slip, patch) = twist_and_return(4.0);
        // The torque limit (mu N 2/3 R = 0.067 N m) is reached near 2.8 deg of twist.
        let turn = slip.turn_rad.to_degrees();
        assert!((-1.5..-0.2).contains(&turn), "slip {turn} deg");
        // The pad is back at 0: the patch sits where the slip left it.
        assert!(
            (patch - slip.turn_rad).abs() < 1e-3,
            "patch {patch} rad, slip {slip:?}"
        );
    }

    #[test]
    fn pads_grab_their_discs() {
        let mut cloth = Cloth::new(ClothParams::default(), 1).expect("params");
        cloth.step(0.002, &pads_at(0.0, 0.0));
        // A 20 mm disc on a 6.25 mm grid holds about pi * 3.2^2 = 32 particles.
        for i in 0..2 {
            let n = cloth.pad_attached_count(i);
            assert!((25..=45).contains(&n), "pad {i}: {n} particles");
            assert!((cloth.pad_force_cell(i)[2] - 5.0).abs() < 0.1);
        }
    }
}
