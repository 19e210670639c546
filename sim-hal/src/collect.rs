//! Training data per the paper's Algorithm 1, from the simulated cloth and camera.
//!
//! # Procedure
//! One *episode* is one pass of Algorithm 1's outer loop:
//! 1. a flat cloth (fresh, seeded per episode); both pads press down at a random pose `r_0`
//!    each, uniform in the task space (±5 mm in x and y, ±5 deg about z around
//!    [`crate::PAD_A_REF_CELL_M`] / [`crate::PAD_B_REF_CELL_M`]), settle, capture `I_0`;
//! 2. `moves_per_press` times: move both pads (smoothly, at once) to new random poses `r_j` in the
//!    task space, settle, capture `I_j`, and form the pair (target `I_j`, current `I_{j-1}`,
//!    label `r_j - r_{j-1}` per arm);
//! 3. optionally ([`CollectConfig::fine_moves`]) a few more moves and captures near `r_0`, the
//!    last exactly at it: near-zero labels against the flat `I_0` with the cloth as a return
//!    leaves it, which is what the servo loop sees as it converges;
//! 4. back to `r_0`, lift. The return's leftover wrinkle height is recorded in the summary; the
//!    next episode starts from a fresh flat cloth, so that every episode depends on its index
//!    alone and the data do not depend on the thread count.
//!
//! The pads move kinematically; arms are not simulated here. What the controller would see is
//! computed from the pad poses: each flange sits [`PAD_THICKNESS_M`] above its pad centre with
//! the reference orientation turned by the pad's rotation about z ([`flange_in_cell`], the
//! inverse of how the world places the pads), expressed in its arm's base frame
//! ([`crate::base_in_cell`]); the wrench is rotated into the F/T sensor frame as the world's F/T
//! model does. Labels are [`hal::kinematics::pose_delta`] of those base-frame poses, so they are
//! directly the controller's `r* - r`; only x, y and rz are non-zero.
//!
//! # Output (`DIR`)
//! - `labels.json`: `{"meta": {...}, "pairs": [...]}`; each pair has `index`, `episode`, `step`,
//!   `pose_current`, `pose_target` (2 x 6 each, arm A then B: flange `[x, y, z, rx, ry, rz]` in
//!   the arm's base frame, m and rad), `wrench_current`, `wrench_target` (2 x 6:
//!   `[fx, fy, fz, tx, ty, tz]` on the tool in its sensor frame, N and N m, true: no bias, no
//!   noise), `label` (2 x 6, `pose_target - pose_current`, angles wrapped), the same three in the
//!   cell frame at the pad centre (`pad_current_cell`, `pad_target_cell`, `wrench_current_cell`,
//!   `wrench_target_cell`, `label_cell`), `slip_current`, `slip_target` (2 x 3: how each pad's
//!   stuck patch has slipped since the press, `[shift_x_m, shift_y_m, turn_rad]` in the pad
//!   frame, [`crate::cloth::PadSlip`]), and `max_height_current_m`, `max_height_target_m`.
//! - With `--cloth-state`: `cloth_target.f32`, `cloth_current.f32`, every particle of each
//!   pair's two captures as `[x_m, y_m, z_m, u_px, v_px]` (little-endian f32; cell frame; `(u, v)`
//!   in the stored image), described by `meta.cloth_state`.
//! - `target.u8`, `current.u8`: the images, `pairs` records of `side * side` bytes each (row-major
//!   Mono8, `side` = 128 by default), record `i` belonging to pair `i`. Each is the centred
//!   square crop of the 640 x 480 render, box-downsampled, with the ROI mask applied (masked
//!   pixels are 0).
//! - `roi_mask.u8`: the mask at `side * side` (255 = kept, 0 = masked): the paper's fixed mask,
//!   covering both end-effectors anywhere in the task space and the lower band.
//! - `gallery/`: `flat.png`, `compressed.png`, `stretched.png`, `roi_mask.png` at 640 x 480.
//! - `README.md`: this format, for whoever opens the folder.
//!
//! From Python, one standard-library call per file:
//! `json.load(open("labels.json"))`, `open("target.u8", "rb").read()`.

use crate::camera::{Camera, CameraParams, TASK_HALF_WIDTH_M};
use crate::cloth::{Cloth, ClothParams, PadPose};
use crate::world::World;
use crate::{PAD_A_REF_CELL_M, PAD_B_REF_CELL_M, PAD_THICKNESS_M, base_in_cell, pad_ref_cell_m};
use hal::cell::ArmId;
use hal::kinematics::{self, reference};
use ipc_types::Pose;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::mpsc;

/// Half-width of the task space about z, rad (5 deg).
pub const TASK_HALF_ANGLE_RAD: f64 = 5.0 * std::f64::consts::PI / 180.0;
/// Format tag written into `labels.json`.
pub const FORMAT: &str = "vservo-collect-v1";
/// Height of a lifted pad, m.
const LIFT_M: f64 = 0.03;

/// What to collect and how.
#[derive(Debug, Clone, PartialEq)]
pub struct CollectConfig {
    /// Pairs to write.
    pub pairs: usize,
    /// Master seed; episode `e` draws everything from `(seed, e)`.
    pub seed: u64,
    /// Worker threads (at least 1); the output does not depend on it.
    pub threads: usize,
    /// Side of the stored images, px.
    pub image_side_px: usize,
    /// Random moves per press (the paper's `max_step_2 - 1` = 4 pairs per press).
    pub moves_per_press: usize,
    /// Moves after the random ones back near `r_0` (uniform within [`CollectConfig::fine_half_width_m`]
    /// and [`CollectConfig::fine_half_angle_rad`] of it, the last one exactly to `r_0`), each
    /// captured: the servo loop's own end game, a cloth that went away and came back, against
    /// the flat `I_0`. 0 (the default) is the paper's Algorithm 1 alone.
    pub fine_moves: usize,
    /// Half-width of the fine moves about `r_0` in x and y, m.
    pub fine_half_width_m: f64,
    /// Half-angle of the fine moves about `r_0` about z, rad.
    pub fine_half_angle_rad: f64,
    /// Also record the cloth's particles at every capture ([`Capture::cloth`]; the data set's
    /// `cloth_target.f32` and `cloth_current.f32`): the simulator's privileged state, for
    /// asking what the image could tell at best, not a model input.
    pub cloth_state: bool,
    /// Simulated control period, s.
    pub control_dt_s: f64,
    /// Settling after pressing down, s.
    pub press_settle_s: f64,
    /// Duration of one move, s.
    pub move_s: f64,
    /// Settling after a move, before the capture, s.
    pub settle_s: f64,
    /// The cloth.
    pub cloth: ClothParams,
    /// The camera.
    pub camera: CameraParams,
}

impl Default for CollectConfig {
    fn default() -> Self {
        Self {
            pairs: 200,
            seed: 1,
            threads: 2,
            image_side_px: 128,
            moves_per_press: 4,
            fine_moves: 0,
            fine_half_width_m: 0.001,
            fine_half_angle_rad: 1.0f64.to_radians(),
            cloth_state: false,
            control_dt_s: 0.001,
            press_settle_s: 0.15,
            move_s: 0.4,
            settle_s: 0.3,
            cloth: ClothParams::default(),
            camera: CameraParams::default(),
        }
    }
}

/// Why a collection failed.
#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A PNG could not be encoded.
    #[error("cannot encode {path}: {source}")]
    Png {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: png::EncodingError,
    },
    /// A configuration value is out of range.
    #[error("collect config `{field}` = {value} is outside {accepted}")]
    Config {
        /// The field of [`CollectConfig`].
        field: &'static str,
        /// The value given.
        value: f64,
        /// The accepted range.
        accepted: &'static str,
    },
    /// The cloth parameters are invalid.
    #[error(transparent)]
    Cloth(#[from] crate::cloth::ClothParamError),
    /// The camera parameters are invalid.
    #[error(transparent)]
    Camera(#[from] crate::camera::CameraParamError),
    /// A worker thread panicked.
    #[error("a collection worker thread panicked")]
    Worker,
}

/// One capture: what Algorithm 1's `capture_data()` returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    /// ROI-masked, downsampled image.
    pub image: Vec<u8>,
    /// Flange poses `[x, y, z, rx, ry, rz]`, each in its arm's base frame, m and rad (A, B):
    /// what the controller's forward kinematics reports.
    pub pose: [[f64; 6]; 2],
    /// True wrench on each tool in its sensor frame `[fx, fy, fz, tx, ty, tz]`, N and N m (A, B):
    /// what a bias-compensated, noise-free F/T sensor reads.
    pub wrench: [[f64; 6]; 2],
    /// Pad poses in the cell frame `[x, y, z, rx, ry, rz]` (z = rx = ry = 0), m and rad.
    pub pad_cell: [[f64; 6]; 2],
    /// Wrench on each pad in the cell frame, at the pad centre (tx = ty = 0).
    pub wrench_cell: [[f64; 6]; 2],
    /// Highest point of the cloth, m.
    pub max_height_m: f64,
    /// How each pad's stuck patch has slipped since the pad went down
    /// ([`crate::cloth::PadSlip`]): `[shift_x_m, shift_y_m, turn_rad]` in the pad frame (A, B).
    pub slip: [[f64; 3]; 2],
    /// With [`CollectConfig::cloth_state`]: each cloth particle (row-major over the grid) as
    /// `[x_m, y_m, z_m, u_px, v_px]`, its cell-frame position and where it projects in the
    /// stored image ([`StoredImage::cloth_state`]); empty otherwise.
    pub cloth: Vec<[f32; 5]>,
}

impl Capture {
    /// A capture of `world`'s current state, `image` its stored image ([`StoredImage`]): the
    /// flange poses from the simulated arms' true joints in their base frames, the true wrench
    /// in each sensor frame, the pads and the cloth, as [`Collector`] records them for
    /// kinematic pads.
    pub fn of_world(world: &World<Cloth>, image: Vec<u8>) -> Self {
        let cloth = world.contact();
        let pads = world.pads();
        Self {
            image,
            pose: ArmId::ALL.map(|a| world.flange_pose_base(a).to_array()),
            wrench: ArmId::ALL.map(|a| world.true_wrench_sensor(a)),
            pad_cell: [0, 1].map(|i| {
                let p = &pads[i];
                [p.pos_cell_m[0], p.pos_cell_m[1], 0.0, 0.0, 0.0, p.rz_rad]
            }),
            wrench_cell: [0, 1].map(|i| {
                let f = cloth.pad_force_cell(i);
                [f[0], f[1], f[2], 0.0, 0.0, cloth.pad_torque_z_nm(i)]
            }),
            max_height_m: cloth.max_height_m(),
            slip: [0, 1].map(|i| slip_of(cloth, i)),
            cloth: Vec::new(),
        }
    }
}

fn slip_of(cloth: &Cloth, pad: usize) -> [f64; 3] {
    let s = cloth.pad_slip(pad);
    [s.shift_m[0], s.shift_m[1], s.turn_rad]
}

/// The captures of one episode and its diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Episode index.
    pub index: usize,
    /// `moves_per_press + fine_moves + 1` captures, `I_0` first.
    pub captures: Vec<Capture>,
    /// Highest point of the cloth after the pads went back to `r_0`, m.
    pub returned_max_height_m: f64,
    /// Simulated time of the episode, s.
    pub simulated_s: f64,
}

/// Statistics of a finished collection.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Pairs written.
    pub pairs: usize,
    /// Episodes simulated.
    pub episodes: usize,
    /// Simulated time, s.
    pub simulated_s: f64,
    /// Largest leftover height after returning to `r_0`, over all episodes, m.
    pub worst_returned_height_m: f64,
    /// Mean height of the target images' cloth, m.
    pub mean_max_height_m: f64,
}

fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// Offsets `(dx, dy, drz)` from the reference, per arm.
type Offsets = [[f64; 3]; 2];

fn pad_poses(o: &Offsets, pressing: bool) -> [PadPose; 2] {
    let refs = [PAD_A_REF_CELL_M, PAD_B_REF_CELL_M];
    [0, 1].map(|i| {
        let xy = [refs[i][0] + o[i][0], refs[i][1] + o[i][1]];
        if pressing {
            PadPose::pressing_at(xy, o[i][2])
        } else {
            PadPose::lifted_at(xy, o[i][2], LIFT_M)
        }
    })
}

/// A camera frame as the data set stores it: the paper's fixed ROI mask applied at full size,
/// the centred square crop box-downsampled to `side`, and the stored-size mask applied again
/// (box filtering blurs the mask's edge; the stored mask is the conservative one). Perception's
/// preprocessing computes the same model input from a full frame.
#[derive(Debug, Clone)]
pub struct StoredImage {
    side: usize,
    mask_full: Vec<u8>,
    mask_small: Vec<u8>,
}

impl StoredImage {
    /// The masks of `camera` for images of `side` x `side` (`side` within the frame's shorter side).
    pub fn new(camera: &Camera, side: usize) -> Self {
        let mut mask_full = vec![0u8; camera.pixel_count()];
        camera.roi_mask_task_space(&mut mask_full);
        let mut mask_small = vec![0u8; side * side];
        camera.downsample_square(&mask_full, side, true, &mut mask_small);
        Self {
            side,
            mask_full,
            mask_small,
        }
    }

    /// The fixed ROI mask at the stored size (255 = kept).
    pub fn mask_small(&self) -> &[u8] {
        &self.mask_small
    }

    /// The stored image of `frame` (a full-size render of `camera`); the ROI's pixels of `frame`
    /// are set to 0 on the way.
    pub fn store(&self, camera: &Camera, frame: &mut [u8]) -> Vec<u8> {
        for (p, &m) in frame.iter_mut().zip(&self.mask_full) {
            if m == 0 {
                *p = 0;
            }
        }
        let mut image = vec![0u8; self.side * self.side];
        camera.downsample_square(frame, self.side, false, &mut image);
        for (p, &m) in image.iter_mut().zip(&self.mask_small) {
            if m == 0 {
                *p = 0;
            }
        }
        image
    }

    /// The particles of `cloth` as [`Capture::cloth`] records them: cell-frame position and
    /// the stored image's pixel coordinates `(u, v)` (column, row; pixel centres at
    /// half-integers) of that position as `camera` sees it. Whether a particle is seen is the
    /// reader's to decide from the ROI mask at `(u, v)` (pads and the lower band are masked;
    /// the cloth has no texture, so a flat patch's in-plane motion shows nowhere but at its
    /// outline).
    pub fn cloth_state(&self, camera: &Camera, cloth: &Cloth) -> Vec<[f32; 5]> {
        let p = camera.params();
        let crop = p.width_px.min(p.height_px);
        let (u_off, v_off) = ((p.width_px - crop) / 2, (p.height_px - crop) / 2);
        let scale = self.side as f64 / crop as f64;
        cloth
            .positions_cell_m()
            .iter()
            .map(|q| {
                let (u, v) = camera.project(*q);
                [
                    q[0] as f32,
                    q[1] as f32,
                    q[2] as f32,
                    ((u - u_off as f64) * scale) as f32,
                    ((v - v_off as f64) * scale) as f32,
                ]
            })
            .collect()
    }
}

/// One simulated cell for collecting: cloth, camera and scratch buffers.
#[derive(Debug)]
pub struct Collector {
    cfg: CollectConfig,
    cloth: Cloth,
    camera: Camera,
    frame: Vec<u8>,
    stored: StoredImage,
    /// Control periods simulated so far (an integer, so that sums do not depend on order).
    steps: u64,
}

impl Collector {
    /// A collector for `cfg`.
    ///
    /// # Errors
    /// When the cloth or camera parameters are invalid.
    pub fn new(cfg: CollectConfig) -> Result<Self, CollectError> {
        let camera = Camera::new(cfg.camera.clone())?;
        let cloth = Cloth::new(cfg.cloth.clone(), 0)?;
        let n = camera.pixel_count();
        let side = cfg.image_side_px;
        if side == 0 || side > cfg.camera.width_px.min(cfg.camera.height_px) {
            return Err(CollectError::Config {
                field: "image_side_px",
                value: side as f64,
                accepted: "1..=min(width_px, height_px)",
            });
        }
        Ok(Self {
            frame: vec![0u8; n],
            stored: StoredImage::new(&camera, side),
            cloth,
            camera,
            cfg,
            steps: 0,
        })
    }

    /// The fixed ROI mask at full size (255 = kept).
    pub fn roi_mask_full(&self) -> &[u8] {
        &self.stored.mask_full
    }

    /// The fixed ROI mask at the stored size (255 = kept).
    pub fn roi_mask_small(&self) -> &[u8] {
        &self.stored.mask_small
    }

    /// The camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The cloth.
    pub fn cloth(&self) -> &Cloth {
        &self.cloth
    }

    /// The last full-size frame rendered.
    pub fn last_frame(&self) -> &[u8] {
        &self.frame
    }

    fn hold(&mut self, o: &Offsets, pressing: bool, seconds: f64) {
        let pads = pad_poses(o, pressing);
        let n = (seconds / self.cfg.control_dt_s).round() as usize;
        for _ in 0..n {
            self.cloth.step(self.cfg.control_dt_s, &pads);
        }
        self.steps += n as u64;
    }

    /// Moves the pads from `from` to `to` along a smoothstep in `move_s`, then settles.
    fn move_pads(&mut self, from: &Offsets, to: &Offsets, settle_s: f64) {
        let n = (self.cfg.move_s / self.cfg.control_dt_s).round().max(1.0) as usize;
        for k in 1..=n {
            let t = k as f64 / n as f64;
            let s = t * t * (3.0 - 2.0 * t);
            let o = [0, 1].map(|i| [0, 1, 2].map(|a| from[i][a] + s * (to[i][a] - from[i][a])));
            self.cloth.step(self.cfg.control_dt_s, &pad_poses(&o, true));
        }
        self.steps += n as u64;
        self.hold(to, true, settle_s);
    }

    /// Renders the current state at full size into [`Collector::last_frame`].
    pub fn render(&mut self, o: &Offsets, pressing: bool, frame_index: u64) {
        let pads = pad_poses(o, pressing);
        self.camera
            .render(&self.cloth, &pads, frame_index, &mut self.frame);
    }

    fn capture(&mut self, o: &Offsets, frame_index: u64) -> Capture {
        self.render(o, true, frame_index);
        let image = self.stored.store(&self.camera, &mut self.frame);
        let refs = [PAD_A_REF_CELL_M, PAD_B_REF_CELL_M];
        let pad_cell = [0, 1].map(|i| {
            [
                refs[i][0] + o[i][0],
                refs[i][1] + o[i][1],
                0.0,
                0.0,
                0.0,
                o[i][2],
            ]
        });
        let wrench_cell = [0, 1].map(|i| {
            let f = self.cloth.pad_force_cell(i);
            [f[0], f[1], f[2], 0.0, 0.0, self.cloth.pad_torque_z_nm(i)]
        });
        let mut pose = [[0.0; 6]; 2];
        let mut wrench = [[0.0; 6]; 2];
        for (i, arm) in ArmId::ALL.into_iter().enumerate() {
            let flange = flange_in_cell(arm, &o[i]);
            pose[i] =
                kinematics::isometry_to_pose(&(base_in_cell(arm).inverse() * flange)).to_array();
            // As the world's F/T model does: rotate into the sensor frame; the force acts at the
            // contact disc, PAD_THICKNESS_M out along the sensor z axis.
            let inv = flange.rotation.inverse();
            let w = wrench_cell[i];
            let f_s = inv * Vector3::new(w[0], w[1], w[2]);
            let t_s = Vector3::new(0.0, 0.0, PAD_THICKNESS_M).cross(&f_s)
                + inv * Vector3::new(w[3], w[4], w[5]);
            wrench[i] = [f_s.x, f_s.y, f_s.z, t_s.x, t_s.y, t_s.z];
        }
        let cloth = if self.cfg.cloth_state {
            self.stored.cloth_state(&self.camera, &self.cloth)
        } else {
            Vec::new()
        };
        Capture {
            image,
            pose,
            wrench,
            pad_cell,
            wrench_cell,
            max_height_m: self.cloth.max_height_m(),
            slip: [0, 1].map(|i| slip_of(&self.cloth, i)),
            cloth,
        }
    }

    /// Runs episode `index` of Algorithm 1's outer loop (see the module docs).
    ///
    /// # Errors
    /// When the cloth parameters are invalid.
    pub fn episode(&mut self, index: usize) -> Result<Episode, CollectError> {
        let key = splitmix64(self.cfg.seed ^ splitmix64(index as u64 + 1));
        let mut rng = ChaCha8Rng::seed_from_u64(key);
        self.cloth = Cloth::new(self.cfg.cloth.clone(), splitmix64(key))?;
        let draw = |rng: &mut ChaCha8Rng| -> Offsets {
            [0, 1].map(|_| {
                [
                    rng.random_range(-TASK_HALF_WIDTH_M..=TASK_HALF_WIDTH_M),
                    rng.random_range(-TASK_HALF_WIDTH_M..=TASK_HALF_WIDTH_M),
                    rng.random_range(-TASK_HALF_ANGLE_RAD..=TASK_HALF_ANGLE_RAD),
                ]
            })
        };
        let start = self.steps;
        let r0 = draw(&mut rng);
        // Press down at r_0: lifted there first, so the cloth is flat when the pads touch.
        self.hold(&r0, false, 0.01);
        self.hold(&r0, true, self.cfg.press_settle_s);
        let frame_base = index as u64 * 64;
        let mut captures = Vec::with_capacity(self.cfg.moves_per_press + 1);
        captures.push(self.capture(&r0, frame_base));
        let mut last = r0;
        for j in 1..=self.cfg.moves_per_press {
            let next = draw(&mut rng);
            self.move_pads(&last, &next, self.cfg.settle_s);
            captures.push(self.capture(&next, frame_base + j as u64));
            last = next;
        }
        let (w, a) = (self.cfg.fine_half_width_m, self.cfg.fine_half_angle_rad);
        for k in 1..=self.cfg.fine_moves {
            let next = if k == self.cfg.fine_moves {
                r0
            } else {
                let near = |c: f64, h: f64, lim: f64, rng: &mut ChaCha8Rng| {
                    (c + rng.random_range(-h..=h)).clamp(-lim, lim)
                };
                [0, 1].map(|i| {
                    [
                        near(r0[i][0], w, TASK_HALF_WIDTH_M, &mut rng),
                        near(r0[i][1], w, TASK_HALF_WIDTH_M, &mut rng),
                        near(r0[i][2], a, TASK_HALF_ANGLE_RAD, &mut rng),
                    ]
                })
            };
            self.move_pads(&last, &next, self.cfg.settle_s);
            let j = self.cfg.moves_per_press + k;
            captures.push(self.capture(&next, frame_base + j as u64));
            last = next;
        }
        self.move_pads(&last, &r0, self.cfg.settle_s);
        let returned_max_height_m = self.cloth.max_height_m();
        self.hold(&r0, false, 0.01);
        Ok(Episode {
            index,
            captures,
            returned_max_height_m,
            simulated_s: (self.steps - start) as f64 * self.cfg.control_dt_s,
        })
    }

    /// Simulated time so far, s.
    pub fn simulated_s(&self) -> f64 {
        self.steps as f64 * self.cfg.control_dt_s
    }
}

/// The flange frame of `arm` in the cell frame when its pad is at offset `o` (dx, dy, drz) from
/// the reference: the reference flange orientation turned by `drz` about the vertical, the
/// flange [`PAD_THICKNESS_M`] above the pad centre (the inverse of the world's pad pose).
pub fn flange_in_cell(arm: ArmId, o: &[f64; 3]) -> Isometry3<f64> {
    let r_ref = base_in_cell(arm).rotation
        * kinematics::pose_to_isometry(&reference::POSES[arm.index()]).rotation;
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), o[2]);
    let pad = pad_ref_cell_m(arm);
    Isometry3::from_parts(
        Translation3::new(pad[0] + o[0], pad[1] + o[1], PAD_THICKNESS_M),
        turn * r_ref,
    )
}

/// A 640 x 480 (camera size) scene for the gallery: the pads at `o`, after settling.
fn gallery_frame(c: &mut Collector, o: &Offsets, frame: u64) -> Vec<u8> {
    c.cloth.reset_flat();
    c.hold(&[[0.0; 3]; 2], false, 0.01);
    c.hold(&[[0.0; 3]; 2], true, c.cfg.press_settle_s);
    c.move_pads(&[[0.0; 3]; 2], o, 0.5);
    c.render(o, true, frame);
    c.frame.clone()
}

/// Writes an 8-bit greyscale PNG.
///
/// # Errors
/// When the file cannot be created or encoded.
pub fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    data: &[u8],
) -> Result<(), CollectError> {
    let io = |source| CollectError::Io {
        path: path.to_path_buf(),
        source,
    };
    let pngerr = |source| CollectError::Png {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::create(path).map_err(io)?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), width as u32, height as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(pngerr)?;
    writer
        .write_image_data(&data[..width * height])
        .map_err(pngerr)?;
    writer.finish().map_err(pngerr)
}

/// Writes the gallery into `dir` (created if missing): flat, compressed (both pads 5 mm
/// inward, wrinkled), stretched (both 5 mm outward) and the ROI mask, 640 x 480 each.
///
/// # Errors
/// When a file cannot be written or the parameters are invalid.
pub fn write_gallery(cfg: &CollectConfig, dir: &Path) -> Result<(), CollectError> {
    std::fs::create_dir_all(dir).map_err(|source| CollectError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut c = Collector::new(cfg.clone())?;
    c.cloth = Cloth::new(cfg.cloth.clone(), splitmix64(cfg.seed))?;
    let (w, h) = (cfg.camera.width_px, cfg.camera.height_px);
    let d = TASK_HALF_WIDTH_M;
    let scenes: [(&str, Offsets); 3] = [
        ("flat.png", [[0.0; 3]; 2]),
        ("compressed.png", [[d, 0.0, 0.0], [-d, 0.0, 0.0]]),
        ("stretched.png", [[-d, 0.0, 0.0], [d, 0.0, 0.0]]),
    ];
    for (k, (name, o)) in scenes.iter().enumerate() {
        let img = gallery_frame(&mut c, o, k as u64);
        write_png(&dir.join(name), w, h, &img)?;
    }
    write_png(&dir.join("roi_mask.png"), w, h, c.roi_mask_full())
}

const README: &str = include_str!("collect/README.md");

/// Runs the whole collection into `out_dir`: episodes spread over `cfg.threads` threads,
/// `progress(pairs_done)` called from the calling thread as pairs are written, then the
/// gallery. See the module docs for the format.
///
/// # Errors
/// When a file cannot be written, a parameter is invalid, or a worker panicked.
pub fn collect(
    cfg: &CollectConfig,
    out_dir: &Path,
    progress: &mut dyn FnMut(usize),
) -> Result<Summary, CollectError> {
    if cfg.moves_per_press == 0 {
        return Err(CollectError::Config {
            field: "moves_per_press",
            value: 0.0,
            accepted: ">= 1",
        });
    }
    if !(cfg.control_dt_s > 0.0 && cfg.control_dt_s.is_finite()) {
        return Err(CollectError::Config {
            field: "control_dt_s",
            value: cfg.control_dt_s,
            accepted: "> 0",
        });
    }
    let probe = Collector::new(cfg.clone())?;
    if !(cfg.fine_half_width_m >= 0.0 && cfg.fine_half_width_m <= TASK_HALF_WIDTH_M) {
        return Err(CollectError::Config {
            field: "fine_half_width_m",
            value: cfg.fine_half_width_m,
            accepted: "0..=TASK_HALF_WIDTH_M (0.005)",
        });
    }
    if !(cfg.fine_half_angle_rad >= 0.0 && cfg.fine_half_angle_rad <= TASK_HALF_ANGLE_RAD) {
        return Err(CollectError::Config {
            field: "fine_half_angle_rad",
            value: cfg.fine_half_angle_rad,
            accepted: "0..=TASK_HALF_ANGLE_RAD (5 deg)",
        });
    }
    if cfg.moves_per_press + cfg.fine_moves >= 64 {
        return Err(CollectError::Config {
            field: "fine_moves",
            value: cfg.fine_moves as f64,
            accepted: "moves_per_press + fine_moves < 64 (frame numbering)",
        });
    }
    let episodes = cfg.pairs.div_ceil(cfg.moves_per_press + cfg.fine_moves);
    let threads = cfg.threads.clamp(1, episodes.max(1));

    let mut writer = DatasetWriter::create(out_dir, &probe.stored)?;
    let mut worst_return = 0.0f64;
    let mut simulated_s = 0.0;
    let mut next = 0usize;
    let (tx, rx) = mpsc::channel::<Result<Episode, CollectError>>();
    std::thread::scope(|scope| -> Result<(), CollectError> {
        for t in 0..threads {
            let tx = tx.clone();
            let cfg = cfg.clone();
            scope.spawn(move || {
                let mut c = match Collector::new(cfg) {
                    Ok(c) => c,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                let mut e = t;
                while e < episodes {
                    if tx.send(c.episode(e)).is_err() {
                        return;
                    }
                    e += threads;
                }
            });
        }
        drop(tx);
        // Episodes arrive out of order; write them in index order so the files do not depend
        // on scheduling.
        let mut pending: std::collections::BTreeMap<usize, Episode> =
            std::collections::BTreeMap::new();
        for msg in rx.iter() {
            let ep = msg?;
            pending.insert(ep.index, ep);
            while let Some(ep) = pending.remove(&next) {
                worst_return = worst_return.max(ep.returned_max_height_m);
                // Summed in index order, so the total does not depend on scheduling either.
                simulated_s += ep.simulated_s;
                writer.write_episode(&ep, cfg.pairs - writer.pairs())?;
                progress(writer.pairs());
                next += 1;
            }
        }
        Ok(())
    })?;
    if next_missing(writer.pairs(), cfg.pairs) {
        return Err(CollectError::Worker);
    }
    let mean_max_height_m = writer.mean_target_height_m();
    let meta = match serde_json::json!({
        "seed": cfg.seed,
        "moves_per_press": cfg.moves_per_press,
        "fine_moves": cfg.fine_moves,
        "fine_half_width_m": cfg.fine_half_width_m,
        "fine_half_angle_rad": cfg.fine_half_angle_rad,
        "task_half_width_m": TASK_HALF_WIDTH_M,
        "task_half_angle_rad": TASK_HALF_ANGLE_RAD,
        "pad_ref_cell_m": [
            PAD_A_REF_CELL_M[0],
            PAD_A_REF_CELL_M[1],
            PAD_B_REF_CELL_M[0],
            PAD_B_REF_CELL_M[1]
        ],
        "simulated_s": simulated_s,
    }) {
        serde_json::Value::Object(m) => m,
        _ => serde_json::Map::new(),
    };
    let written = writer.finish(&cfg.camera, meta)?;

    write_gallery(cfg, &out_dir.join("gallery"))?;
    Ok(Summary {
        pairs: written,
        episodes,
        simulated_s,
        worst_returned_height_m: worst_return,
        mean_max_height_m,
    })
}

/// Writes episodes of captures as a `vservo-collect-v1` folder (module docs): each episode's
/// consecutive captures become pairs (target `I_j`, current `I_{j-1}`). [`collect`] writes
/// Algorithm 1's episodes with it; `vservo bench servo --record` the captures of closed-loop
/// runs.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    side: usize,
    mask_small: Vec<u8>,
    target_path: PathBuf,
    current_path: PathBuf,
    target: std::io::BufWriter<std::fs::File>,
    current: std::io::BufWriter<std::fs::File>,
    pairs_json: String,
    pairs: usize,
    episodes: usize,
    target_height_sum_m: f64,
    cloth: Option<ClothFiles>,
}

/// `cloth_target.f32` and `cloth_current.f32`, opened with the first pair that has a cloth state.
#[derive(Debug)]
struct ClothFiles {
    particles: usize,
    target_path: PathBuf,
    current_path: PathBuf,
    target: std::io::BufWriter<std::fs::File>,
    current: std::io::BufWriter<std::fs::File>,
}

impl ClothFiles {
    fn create(dir: &Path, particles: usize) -> Result<Self, CollectError> {
        let (target_path, current_path) =
            (dir.join("cloth_target.f32"), dir.join("cloth_current.f32"));
        Ok(Self {
            particles,
            target: create_file(&target_path)?,
            current: create_file(&current_path)?,
            target_path,
            current_path,
        })
    }
}

/// Creates (truncates) `path` for buffered writing.
fn create_file(path: &Path) -> Result<std::io::BufWriter<std::fs::File>, CollectError> {
    Ok(std::io::BufWriter::new(
        std::fs::File::create(path).map_err(io_error(path))?,
    ))
}

/// Writes `particles` as little-endian f32, five per particle.
fn write_cloth(
    out: &mut std::io::BufWriter<std::fs::File>,
    path: &Path,
    particles: &[[f32; 5]],
) -> Result<(), CollectError> {
    for p in particles {
        for v in p {
            out.write_all(&v.to_le_bytes()).map_err(io_error(path))?;
        }
    }
    Ok(())
}

impl DatasetWriter {
    /// Creates `dir` (and its parents) and the image files in it, for images made by `stored`
    /// (its side and ROI mask).
    ///
    /// # Errors
    /// When the folder or a file cannot be created.
    pub fn create(dir: &Path, stored: &StoredImage) -> Result<Self, CollectError> {
        std::fs::create_dir_all(dir).map_err(io_error(dir))?;
        let (target_path, current_path) = (dir.join("target.u8"), dir.join("current.u8"));
        Ok(Self {
            dir: dir.to_path_buf(),
            side: stored.side,
            mask_small: stored.mask_small.clone(),
            target: create_file(&target_path)?,
            current: create_file(&current_path)?,
            target_path,
            current_path,
            pairs_json: String::new(),
            pairs: 0,
            episodes: 0,
            target_height_sum_m: 0.0,
            cloth: None,
        })
    }

    /// Pairs written so far.
    pub fn pairs(&self) -> usize {
        self.pairs
    }

    /// Mean of the target captures' cloth height over the pairs written, m (0 with none).
    pub fn mean_target_height_m(&self) -> f64 {
        if self.pairs > 0 {
            self.target_height_sum_m / self.pairs as f64
        } else {
            0.0
        }
    }

    /// Writes the pairs of `ep`'s consecutive captures, at most `max_pairs` of them; returns how
    /// many it wrote.
    ///
    /// # Errors
    /// When an image file cannot be written, or a capture's image is not `side` x `side`.
    pub fn write_episode(&mut self, ep: &Episode, max_pairs: usize) -> Result<usize, CollectError> {
        let mut n = 0;
        for j in 1..ep.captures.len() {
            if n == max_pairs {
                break;
            }
            let (cur, tgt) = (&ep.captures[j - 1], &ep.captures[j]);
            for c in [cur, tgt] {
                if c.image.len() != self.side * self.side {
                    return Err(CollectError::Config {
                        field: "capture image length",
                        value: c.image.len() as f64,
                        accepted: "image_side_px squared",
                    });
                }
            }
            let particles = cur.cloth.len();
            let expected = self.cloth.as_ref().map_or(0, |c| c.particles);
            if tgt.cloth.len() != particles || (self.pairs > 0 && particles != expected) {
                return Err(CollectError::Config {
                    field: "capture cloth state length",
                    value: tgt.cloth.len().max(particles) as f64,
                    accepted: "the same particle count in every capture (0 without cloth_state)",
                });
            }
            if self.pairs == 0 && particles > 0 {
                self.cloth = Some(ClothFiles::create(&self.dir, particles)?);
            }
            let (tp, cp) = (&self.target_path, &self.current_path);
            self.target.write_all(&tgt.image).map_err(io_error(tp))?;
            self.current.write_all(&cur.image).map_err(io_error(cp))?;
            if let Some(c) = self.cloth.as_mut() {
                write_cloth(&mut c.target, &c.target_path, &tgt.cloth)?;
                write_cloth(&mut c.current, &c.current_path, &cur.cloth)?;
            }
            let label: [[f64; 6]; 2] = [0, 1].map(|i| {
                kinematics::pose_delta(
                    &Pose::from_array(cur.pose[i]),
                    &Pose::from_array(tgt.pose[i]),
                )
            });
            let label_cell: [[f64; 6]; 2] =
                [0, 1].map(|i| [0, 1, 2, 3, 4, 5].map(|k| tgt.pad_cell[i][k] - cur.pad_cell[i][k]));
            self.target_height_sum_m += tgt.max_height_m;
            let record = PairRecord {
                index: self.pairs,
                episode: ep.index,
                step: j,
                pose_current: cur.pose,
                pose_target: tgt.pose,
                wrench_current: cur.wrench,
                wrench_target: tgt.wrench,
                label,
                pad_current_cell: cur.pad_cell,
                pad_target_cell: tgt.pad_cell,
                wrench_current_cell: cur.wrench_cell,
                wrench_target_cell: tgt.wrench_cell,
                label_cell,
                slip_current: cur.slip,
                slip_target: tgt.slip,
                max_height_current_m: cur.max_height_m,
                max_height_target_m: tgt.max_height_m,
            };
            let line = serde_json::to_string(&record).map_err(|e| CollectError::Io {
                path: self.dir.join("labels.json"),
                source: e.into(),
            })?;
            if self.pairs > 0 {
                self.pairs_json.push_str(",\n");
            }
            self.pairs_json.push_str(&line);
            self.pairs += 1;
            n += 1;
        }
        self.episodes += 1;
        Ok(n)
    }

    /// Flushes the images and writes `roi_mask.u8`, `labels.json` and `README.md`; returns the
    /// pairs written. `extra_meta` goes into `labels.json`'s `meta` after the layout keys.
    ///
    /// # Errors
    /// When a file cannot be written.
    pub fn finish(
        mut self,
        camera: &CameraParams,
        extra_meta: serde_json::Map<String, serde_json::Value>,
    ) -> Result<usize, CollectError> {
        self.target.flush().map_err(io_error(&self.target_path))?;
        self.current.flush().map_err(io_error(&self.current_path))?;
        if let Some(c) = self.cloth.as_mut() {
            c.target.flush().map_err(io_error(&c.target_path))?;
            c.current.flush().map_err(io_error(&c.current_path))?;
        }
        let mask_path = self.dir.join("roi_mask.u8");
        std::fs::write(&mask_path, &self.mask_small).map_err(io_error(&mask_path))?;
        let side = self.side;
        let mut meta = match serde_json::json!({
            "format": FORMAT,
            "pairs": self.pairs,
            "episodes": self.episodes,
            "image_side_px": side,
            "image_bytes": side * side,
            "images": {"target": "target.u8", "current": "current.u8", "roi_mask": "roi_mask.u8"},
            "render_width_px": camera.width_px,
            "render_height_px": camera.height_px,
            "crop_px": camera.width_px.min(camera.height_px),
            "pose_layout": "[x_m, y_m, z_m, rx_rad, ry_rad, rz_rad] of each flange in its arm's base frame (R = Rz Ry Rx), arm A then B",
            "wrench_layout": "[fx_n, fy_n, fz_n, tx_nm, ty_nm, tz_nm] on each tool in its F/T sensor frame, true (no bias, no noise)",
            "label": "pose_target - pose_current per arm, angles wrapped to (-pi, pi] (hal::kinematics::pose_delta)",
            "cell_fields": "pad_*_cell, wrench_*_cell, label_cell: pad poses and wrenches in the cell frame at the pad centre",
        }) {
            serde_json::Value::Object(m) => m,
            _ => serde_json::Map::new(),
        };
        if let Some(c) = &self.cloth {
            meta.insert(
                "cloth_state".into(),
                serde_json::json!({
                    "particles": c.particles,
                    "files": {"target": "cloth_target.f32", "current": "cloth_current.f32"},
                    "layout": "per pair, per particle (grid row-major): [x_m, y_m, z_m, u_px, v_px] as little-endian f32; cell frame; (u, v) in the stored image",
                }),
            );
        }
        meta.extend(extra_meta);
        let head = serde_json::to_string(&meta).map_err(|e| CollectError::Io {
            path: self.dir.join("labels.json"),
            source: e.into(),
        })?;
        // The pairs were serialised one by one as they came; the document is assembled here.
        let mut json = format!("{{\"meta\":{head},\n\"pairs\":[\n");
        json.push_str(&self.pairs_json);
        json.push_str("\n]}\n");
        let labels_path = self.dir.join("labels.json");
        std::fs::write(&labels_path, json).map_err(io_error(&labels_path))?;
        let readme_path = self.dir.join("README.md");
        std::fs::write(&readme_path, README).map_err(io_error(&readme_path))?;
        Ok(self.pairs)
    }
}

/// One pair of `labels.json`.
#[derive(Debug, serde::Serialize)]
struct PairRecord {
    index: usize,
    episode: usize,
    step: usize,
    pose_current: [[f64; 6]; 2],
    pose_target: [[f64; 6]; 2],
    wrench_current: [[f64; 6]; 2],
    wrench_target: [[f64; 6]; 2],
    label: [[f64; 6]; 2],
    pad_current_cell: [[f64; 6]; 2],
    pad_target_cell: [[f64; 6]; 2],
    wrench_current_cell: [[f64; 6]; 2],
    wrench_target_cell: [[f64; 6]; 2],
    label_cell: [[f64; 6]; 2],
    slip_current: [[f64; 3]; 2],
    slip_target: [[f64; 3]; 2],
    max_height_current_m: f64,
    max_height_target_m: f64,
}

/// Maps an I/O error on `path` to [`CollectError::Io`].
fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> CollectError {
    let path = path.to_path_buf();
    move |source| CollectError::Io { path, source }
}

fn next_missing(written: usize, wanted: usize) -> bool {
    written < wanted
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_offset_is_the_reference_flange_pose() {
        for arm in ArmId::ALL {
            let f = base_in_cell(arm).inverse() * flange_in_cell(arm, &[0.0; 3]);
            let want = kinematics::pose_to_isometry(&reference::POSES[arm.index()]);
            assert!((f.translation.vector - want.translation.vector).norm() < 1e-12);
            assert!(f.rotation.angle_to(&want.rotation) < 1e-12);
        }
    }

    #[test]
    fn offsets_map_to_base_frame_deltas_the_world_would_see() {
        for arm in ArmId::ALL {
            let o = [0.003, -0.002, 0.04];
            let a = kinematics::isometry_to_pose(
                &(base_in_cell(arm).inverse() * flange_in_cell(arm, &[0.0; 3])),
            );
            let b = kinematics::isometry_to_pose(
                &(base_in_cell(arm).inverse() * flange_in_cell(arm, &o)),
            );
            let d = kinematics::pose_delta(&a, &b);
            // Base frames are only yawed: the translation keeps its length, z and the tilt stay.
            assert!(
                ((d[0] * d[0] + d[1] * d[1]).sqrt() - (o[0] * o[0] + o[1] * o[1]).sqrt()).abs()
                    < 1e-12
            );
            assert!(d[2].abs() < 1e-12 && d[3].abs() < 1e-9 && d[4].abs() < 1e-9);
            assert!((d[5] - o[2]).abs() < 1e-9, "{d:?}");
            // The world reads the pad's rotation off the flange x axis.
            let x = flange_in_cell(arm, &o).rotation * Vector3::x();
            let x0 = flange_in_cell(arm, &[0.0; 3]).rotation * Vector3::x();
            let turn = kinematics::wrap_angle(x.y.atan2(x.x) - x0.y.atan2(x0.x));
            assert!((turn - o[2]).abs() < 1e-12);
        }
    }
}
