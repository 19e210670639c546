//! The camera: a pinhole above the table, the projected checker, and the paper's ROI mask.
//!
//! # Model
//! - A pinhole camera at [`CameraParams::pos_cell_m`] looking straight down. Image columns grow
//!   with cell +x and image rows grow with cell -y, so the image shows the table as the cell
//!   frame's viewer sees it (near edge at the bottom). 640 x 480 Mono8 at 60 fps of simulated
//!   time by default, with a focal length that puts the cloth plus about 2.5 cm of margin on the
//!   480 rows.
//! - A projector at another pose ([`CameraParams::projector_pos_cell_m`], offset and tilted)
//!   projects a checker whose squares are [`CameraParams::checker_m`] on the flat table. A point
//!   of the cloth at height z takes the parity of the table point its projector ray would hit,
//!   so heights shift and bend the pattern as in the paper's Fig. 4.
//! - Per pixel: the cloth mesh is rasterised with a depth buffer; each vertex's checker
//!   coordinates (its projector ray's table point) and Lambertian factor (from the
//!   area-weighted vertex normal) are interpolated to the pixel; the brightness is Lambertian
//!   (`albedo * (ambient + direct * lit * max(0, n . l))`, `l` toward the projector, `lit` 1 on
//!   bright squares and `projector_dark` on dark ones). The table shows outside the cloth,
//!   darker, under the same pattern. Pads are drawn as dark discs at the height of their top.
//!   Then seeded sensor noise and 8-bit quantisation.
//! - The ROI mask of the paper: 0 on the end-effectors and on a lower band of rows, 255 elsewhere.
//!   [`Camera::roi_mask`] covers the pads at given poses; [`Camera::roi_mask_task_space`] is the
//!   paper's fixed mask that covers both pads anywhere in the task space.
//!
//! Not modelled: shadows of the cloth in the projector light, lens distortion, blur.
//!
//! # Cost and determinism
//! [`Camera::render`] allocates only on the first frame, or when the mesh size changes, and
//! is bit-identical for the same cloth state, pads and `frame_index`.
//!
//! # Example
//! ```
//! use sim_hal::camera::{Camera, CameraParams};
//! use sim_hal::cloth::{Cloth, ClothParams, PadPose};
//! let mut camera = Camera::new(CameraParams::default()).expect("default params are valid");
//! let cloth = Cloth::new(ClothParams::default(), 1).expect("default params are valid");
//! let pads = [PadPose::pressing_at(sim_hal::PAD_A_REF_CELL_M, 0.0),
//!             PadPose::pressing_at(sim_hal::PAD_B_REF_CELL_M, 0.0)];
//! let mut image = vec![0u8; camera.pixel_count()];
//! camera.render(&cloth, &pads, 0, &mut image);
//! let (u, v) = camera.project([0.0, 0.0, 0.0]);
//! assert!((u - 320.0).abs() < 1.0 && (v - 240.0).abs() < 1.0);
//! ```

use crate::cloth::{Cloth, PadPose};
use crate::{CLOTH_SIZE_M, PAD_A_REF_CELL_M, PAD_B_REF_CELL_M, PAD_RADIUS_M};
use ipc_types::image::{BoxMode, box_reduce};

/// Half-width of the task space in x and y around each pad's reference, m.
pub const TASK_HALF_WIDTH_M: f64 = 0.005;

/// Parameters of the camera, the projector and the scene's looks.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraParams {
    /// Image width, px.
    pub width_px: usize,
    /// Image height, px.
    pub height_px: usize,
    /// Frame rate in simulated time, Hz.
    pub fps: f64,
    /// Optical centre of the camera in the cell frame, m; it looks straight down.
    pub pos_cell_m: [f64; 3],
    /// Focal length, px.
    pub focal_px: f64,
    /// Projector's pinhole in the cell frame, m.
    pub projector_pos_cell_m: [f64; 3],
    /// Edge of a checker square on the flat table, m.
    pub checker_m: f64,
    /// Reflectance of the cloth, 0..1.
    pub cloth_albedo: f64,
    /// Reflectance of the table, 0..1.
    pub table_albedo: f64,
    /// Ambient light, relative to the projector's bright squares.
    pub ambient: f64,
    /// Light of the projector's dark squares, relative to its bright ones.
    pub projector_dark: f64,
    /// Grey level of a white surface fully lit head-on.
    pub white_level: f64,
    /// Grey level of the pads.
    pub pad_level: f64,
    /// Radius of the end-effector disc seen from above, m.
    pub pad_draw_radius_m: f64,
    /// Height of the end-effector's top over the pad's contact disc, m.
    pub pad_top_height_m: f64,
    /// Standard deviation of the sensor noise, grey levels.
    pub noise_std: f64,
    /// Seed of the sensor noise (combined with the frame index).
    pub noise_seed: u64,
    /// Extra radius of the ROI mask around each end-effector, px.
    pub mask_margin_px: f64,
    /// Rows at the bottom of the image masked by the ROI (the paper's lower band), px.
    pub lower_band_px: usize,
}

impl Default for CameraParams {
    fn default() -> Self {
        let height_m = 0.70;
        // The cloth plus 2.5 cm on each side fills the 480 rows.
        let field_m = CLOTH_SIZE_M + 0.05;
        Self {
            width_px: 640,
            height_px: 480,
            fps: 60.0,
            pos_cell_m: [0.0, 0.0, height_m],
            focal_px: height_m * 480.0 / field_m,
            projector_pos_cell_m: [-0.20, 0.45, 0.80],
            checker_m: 0.0125,
            cloth_albedo: 0.85,
            table_albedo: 0.35,
            ambient: 0.12,
            projector_dark: 0.15,
            white_level: 240.0,
            pad_level: 25.0,
            pad_draw_radius_m: PAD_RADIUS_M * 1.25,
            pad_top_height_m: 0.02,
            noise_std: 2.0,
            noise_seed: 0x5eed_cafe,
            mask_margin_px: 6.0,
            lower_band_px: 36,
        }
    }
}

/// A camera parameter outside its accepted range.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("camera parameter `{field}` = {value} is outside {accepted}")]
pub struct CameraParamError {
    /// The field of [`CameraParams`].
    pub field: &'static str,
    /// The value given.
    pub value: f64,
    /// The accepted range, in words.
    pub accepted: &'static str,
}

fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    accepted: &'static str,
) -> Result<(), CameraParamError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(CameraParamError {
            field,
            value,
            accepted,
        })
    }
}

/// SplitMix64: a cheap, well-mixed hash for per-pixel noise.
fn splitmix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// The simulated camera. See the module docs.
#[derive(Debug, Clone)]
pub struct Camera {
    p: CameraParams,
    cx: f64,
    cy: f64,
    /// Brightness of the bare table per pixel (it never changes), 0..255.
    table_shade: Vec<f32>,
    shade: Vec<f32>,
    depth: Vec<f32>,
    /// Per-frame vertex data: pixel coordinates and camera depth.
    screen: Vec<[f64; 3]>,
    normals: Vec<[f64; 3]>,
    /// Per-frame vertex shading inputs: checker coordinates (in squares, offset positive) and
    /// the Lambertian factor toward the projector.
    shading: Vec<[f64; 3]>,
}

impl Camera {
    /// A camera with its table image precomputed.
    ///
    /// # Errors
    /// [`CameraParamError`] when a parameter is outside its range.
    pub fn new(p: CameraParams) -> Result<Self, CameraParamError> {
        check(
            "width_px",
            p.width_px as f64,
            (16..=8192).contains(&p.width_px),
            "16..=8192",
        )?;
        check(
            "height_px",
            p.height_px as f64,
            (16..=8192).contains(&p.height_px),
            "16..=8192",
        )?;
        check("fps", p.fps, p.fps > 0.0, "> 0")?;
        check("focal_px", p.focal_px, p.focal_px > 0.0, "> 0")?;
        check(
            "pos_cell_m[2]",
            p.pos_cell_m[2],
            p.pos_cell_m[2] > 0.1,
            "> 0.1 (above the cloth)",
        )?;
        check(
            "projector_pos_cell_m[2]",
            p.projector_pos_cell_m[2],
            p.projector_pos_cell_m[2] > 0.1,
            "> 0.1 (above the cloth)",
        )?;
        check("checker_m", p.checker_m, p.checker_m > 0.0, "> 0")?;
        check("noise_std", p.noise_std, p.noise_std >= 0.0, ">= 0")?;
        check(
            "lower_band_px",
            p.lower_band_px as f64,
            p.lower_band_px < p.height_px,
            "< height_px",
        )?;
        let n = p.width_px * p.height_px;
        let mut cam = Self {
            cx: 0.5 * p.width_px as f64,
            cy: 0.5 * p.height_px as f64,
            table_shade: vec![0.0; n],
            shade: vec![0.0; n],
            depth: vec![f32::INFINITY; n],
            screen: Vec::new(),
            normals: Vec::new(),
            shading: Vec::new(),
            p,
        };
        for v in 0..cam.p.height_px {
            for u in 0..cam.p.width_px {
                let q = cam.table_point(u as f64 + 0.5, v as f64 + 0.5);
                cam.table_shade[v * cam.p.width_px + u] =
                    cam.brightness(q, [0.0, 0.0, 1.0], cam.p.table_albedo);
            }
        }
        Ok(cam)
    }

    /// The parameters.
    pub fn params(&self) -> &CameraParams {
        &self.p
    }

    /// Pixels per image (`width_px * height_px`), the length `render` and the masks expect.
    pub fn pixel_count(&self) -> usize {
        self.p.width_px * self.p.height_px
    }

    /// Time between frames, s.
    pub fn frame_period_s(&self) -> f64 {
        1.0 / self.p.fps
    }

    /// Pixel coordinates `(u, v)` of a point in the cell frame (u right, v down, pixel centres at
    /// half-integers). Points at or above the camera give non-finite values.
    pub fn project(&self, point_cell_m: [f64; 3]) -> (f64, f64) {
        let c = self.p.pos_cell_m;
        let depth = c[2] - point_cell_m[2];
        let s = self.p.focal_px / depth;
        (
            self.cx + s * (point_cell_m[0] - c[0]),
            self.cy - s * (point_cell_m[1] - c[1]),
        )
    }

    /// The table point (z = 0) seen at pixel coordinates `(u, v)`.
    fn table_point(&self, u: f64, v: f64) -> [f64; 3] {
        let c = self.p.pos_cell_m;
        let s = c[2] / self.p.focal_px;
        [c[0] + (u - self.cx) * s, c[1] - (v - self.cy) * s, 0.0]
    }

    /// Grey level (0..255 before noise) of a surface point with unit normal `n`.
    fn brightness(&self, q: [f64; 3], n: [f64; 3], albedo: f64) -> f32 {
        let pr = self.p.projector_pos_cell_m;
        // Where the projector ray through q meets the table decides the checker square.
        let t = pr[2] / (pr[2] - q[2]);
        let tx = pr[0] + (q[0] - pr[0]) * t;
        let ty = pr[1] + (q[1] - pr[1]) * t;
        // Truncation after a large positive offset is floor() for any point within 12 m, without
        // the libm call floor() costs on a baseline x86-64 target.
        let inv = 1.0 / self.p.checker_m;
        let parity = ((tx * inv + 1024.0) as i64 + (ty * inv + 1024.0) as i64) & 1;
        let lit = if parity == 0 {
            1.0
        } else {
            self.p.projector_dark
        };
        let l = [pr[0] - q[0], pr[1] - q[1], pr[2] - q[2]];
        // n need not be unit length: one square root normalises both vectors.
        let norms =
            (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]) * (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
        let cos = ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / norms.sqrt().max(1e-24)).max(0.0);
        (self.p.white_level * albedo * (self.p.ambient + lit * cos)) as f32
    }

    /// Renders one frame of `cloth` with the pads at `pads` (one per arm of the cell) into
    /// `out` (row-major Mono8, [`Camera::pixel_count`] bytes). `frame_index` seeds the sensor noise, so the same state
    /// and index give the same bytes.
    ///
    /// # Panics
    /// If `out` is shorter than [`Camera::pixel_count`].
    pub fn render(&mut self, cloth: &Cloth, pads: &[PadPose], frame_index: u64, out: &mut [u8]) {
        // SAFETY: `MaybeUninit<u8>` has the layout of `u8`, and `render_uninit` only ever writes
        // initialised bytes through the view, so `out` stays initialised.
        let view = unsafe { &mut *(out as *mut [u8] as *mut [core::mem::MaybeUninit<u8>]) };
        self.render_uninit(cloth, pads, frame_index, view);
    }

    /// [`Camera::render`] into memory not yet initialised (a loaned shared-memory sample, so
    /// that the frame is written once, where its reader finds it). Writes every one of the first
    /// [`Camera::pixel_count`] bytes of `out` and returns them, initialised.
    ///
    /// # Panics
    /// If `out` is shorter than [`Camera::pixel_count`].
    pub fn render_uninit<'a>(
        &mut self,
        cloth: &Cloth,
        pads: &[PadPose],
        frame_index: u64,
        out: &'a mut [core::mem::MaybeUninit<u8>],
    ) -> &'a mut [u8] {
        let n = self.pixel_count();
        assert!(
            out.len() >= n,
            "render: out has {} bytes, needs {n}",
            out.len()
        );
        self.shade_frame(cloth, pads);
        let out = &mut out[..n];
        // `shade` has exactly `n` pixels: `finish` puts each index in 0..n once.
        self.finish(frame_index, |i, v| {
            out[i].write(v);
        });
        // SAFETY: `finish` wrote every one of the `n` bytes just above.
        unsafe { &mut *(out as *mut [core::mem::MaybeUninit<u8>] as *mut [u8]) }
    }

    /// The noise-free shade of every pixel for this state.
    fn shade_frame(&mut self, cloth: &Cloth, pads: &[PadPose]) {
        self.shade.copy_from_slice(&self.table_shade);
        self.depth.fill(f32::INFINITY);
        self.raster_cloth(cloth);
        for pad in pads {
            self.draw_pad(pad);
        }
    }

    fn raster_cloth(&mut self, cloth: &Cloth) {
        let pos = cloth.positions_cell_m();
        let tris = cloth.triangles();
        if self.screen.len() != pos.len() {
            // First frame (or a new mesh size): the only allocation of the renderer.
            self.screen.resize(pos.len(), [0.0; 3]);
            self.normals.resize(pos.len(), [0.0; 3]);
            self.shading.resize(pos.len(), [0.0; 3]);
        }
        let cz = self.p.pos_cell_m[2];
        for (s, q) in self.screen.iter_mut().zip(pos) {
            let depth = cz - q[2];
            let k = self.p.focal_px / depth;
            *s = [
                self.cx + k * (q[0] - self.p.pos_cell_m[0]),
                self.cy - k * (q[1] - self.p.pos_cell_m[1]),
                depth,
            ];
        }
        // Area-weighted vertex normals: smooth shading across the coarse mesh.
        self.normals.fill([0.0; 3]);
        for t in tris {
            let (a, b, c) = (pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]);
            let e1 = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let e2 = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let nrm = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            for &i in t {
                let v = &mut self.normals[i as usize];
                *v = [v[0] + nrm[0], v[1] + nrm[1], v[2] + nrm[2]];
            }
        }
        for v in &mut self.normals {
            let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            // Upward-facing normals: the camera and projector only ever see the top side.
            let sign = if v[2] < 0.0 { -1.0 } else { 1.0 };
            *v = if l > 0.0 {
                [sign * v[0] / l, sign * v[1] / l, sign * v[2] / l]
            } else {
                [0.0, 0.0, 1.0]
            };
        }
        // Per vertex: where its projector ray meets the table (in checker squares) and its
        // Lambertian factor. Both are interpolated across each 6 mm triangle (Gouraud shading;
        // the projective map is affine to well under a pixel at that size), which keeps the
        // per-pixel work to a few multiply-adds.
        let pr = self.p.projector_pos_cell_m;
        let inv = 1.0 / self.p.checker_m;
        for ((g, q), n) in self.shading.iter_mut().zip(pos).zip(&self.normals) {
            let t = pr[2] / (pr[2] - q[2]);
            let tx = pr[0] + (q[0] - pr[0]) * t;
            let ty = pr[1] + (q[1] - pr[1]) * t;
            let l = [pr[0] - q[0], pr[1] - q[1], pr[2] - q[2]];
            let ll = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
            let cos = ((n[0] * l[0] + n[1] * l[1] + n[2] * l[2]) / ll).max(0.0);
            *g = [tx * inv + 1024.0, ty * inv + 1024.0, cos];
        }
        let white = self.p.white_level * self.p.cloth_albedo;
        let ambient = self.p.ambient;
        let (w, h) = (self.p.width_px as i64, self.p.height_px as i64);
        for t in tris {
            let (ia, ib, ic) = (t[0] as usize, t[1] as usize, t[2] as usize);
            let (sa, sb, sc) = (self.screen[ia], self.screen[ib], self.screen[ic]);
            let area = (sb[0] - sa[0]) * (sc[1] - sa[1]) - (sb[1] - sa[1]) * (sc[0] - sa[0]);
            if area.abs() < 1e-12 {
                continue;
            }
            let inv_area = 1.0 / area;
            let u0 = (sa[0].min(sb[0]).min(sc[0]).floor() as i64).max(0);
            let u1 = (sa[0].max(sb[0]).max(sc[0]).ceil() as i64).min(w - 1);
            let v0 = (sa[1].min(sb[1]).min(sc[1]).floor() as i64).max(0);
            let v1 = (sa[1].max(sb[1]).max(sc[1]).ceil() as i64).min(h - 1);
            let (ga, gb, gc) = (self.shading[ia], self.shading[ib], self.shading[ic]);
            // Barycentric weights from edge functions (orientation-independent), stepped along
            // each row.
            let dwa = (sb[1] - sc[1]) * inv_area;
            let dwb = (sc[1] - sa[1]) * inv_area;
            for v in v0..=v1 {
                let py = v as f64 + 0.5;
                let px = u0 as f64 + 0.5;
                let mut wa =
                    ((sb[0] - px) * (sc[1] - py) - (sb[1] - py) * (sc[0] - px)) * inv_area - dwa;
                let mut wb =
                    ((sc[0] - px) * (sa[1] - py) - (sc[1] - py) * (sa[0] - px)) * inv_area - dwb;
                for u in u0..=u1 {
                    wa += dwa;
                    wb += dwb;
                    let wc = 1.0 - wa - wb;
                    if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                        continue;
                    }
                    let depth = (wa * sa[2] + wb * sb[2] + wc * sc[2]) as f32;
                    let idx = (v * w + u) as usize;
                    if depth >= self.depth[idx] {
                        continue;
                    }
                    self.depth[idx] = depth;
                    let tu = wa * ga[0] + wb * gb[0] + wc * gc[0];
                    let tv = wa * ga[1] + wb * gb[1] + wc * gc[1];
                    let cos = wa * ga[2] + wb * gb[2] + wc * gc[2];
                    let lit = if ((tu as i64) + (tv as i64)) & 1 == 0 {
                        1.0
                    } else {
                        self.p.projector_dark
                    };
                    self.shade[idx] = (white * (ambient + lit * cos)) as f32;
                }
            }
        }
    }

    /// Centre `(u, v)` and radius of a pad's end-effector disc in the image, px.
    fn pad_disc_px(&self, pad: &PadPose) -> (f64, f64, f64) {
        let top = [
            pad.pos_cell_m[0],
            pad.pos_cell_m[1],
            pad.pos_cell_m[2].max(0.0) + self.p.pad_top_height_m,
        ];
        let (u, v) = self.project(top);
        let r = self.p.focal_px * self.p.pad_draw_radius_m / (self.p.pos_cell_m[2] - top[2]);
        (u, v, r)
    }

    fn draw_pad(&mut self, pad: &PadPose) {
        let (cu, cv, r) = self.pad_disc_px(pad);
        let level = self.p.pad_level as f32;
        let w = self.p.width_px;
        let r2 = r * r;
        let (u0, u1, v0, v1) = self.disc_bounds(cu, cv, r);
        for v in v0..v1 {
            let dv = v as f64 + 0.5 - cv;
            for u in u0..u1 {
                let du = u as f64 + 0.5 - cu;
                if du * du + dv * dv <= r2 {
                    self.shade[v * w + u] = level;
                }
            }
        }
    }

    /// Pixel ranges (half-open) that hold a disc, clipped to the image.
    fn disc_bounds(&self, cu: f64, cv: f64, r: f64) -> (usize, usize, usize, usize) {
        let clip = |x: f64, hi: usize| -> usize { x.max(0.0).min(hi as f64) as usize };
        (
            clip((cu - r).floor(), self.p.width_px),
            clip((cu + r).ceil() + 1.0, self.p.width_px),
            clip((cv - r).floor(), self.p.height_px),
            clip((cv + r).ceil() + 1.0, self.p.height_px),
        )
    }

    /// Each pixel's shade plus the sensor's noise, quantised to 8 bits, handed to `put` with its
    /// index, in order: the frame is written once, wherever `put` puts it.
    #[inline]
    fn finish(&self, frame_index: u64, mut put: impl FnMut(usize, u8)) {
        let base = splitmix64(self.p.noise_seed ^ splitmix64(frame_index));
        // A triangular distribution of two uniforms has variance 1/6.
        let scale = (self.p.noise_std * 6.0_f64.sqrt()) as f32;
        let k = 1.0 / 65536.0;
        // One hash gives the two uniforms of two pixels.
        for (i, s) in self.shade.chunks(2).enumerate() {
            let r = splitmix64(base.wrapping_add(i as u64));
            for (j, &s) in s.iter().enumerate() {
                let bits = r >> (32 * j);
                let u1 = (bits & 0xFFFF) as f32 * k;
                let u2 = ((bits >> 16) & 0xFFFF) as f32 * k;
                // `as u8` saturates, and truncating g + 0.5 rounds: no libm round().
                put(2 * i + j, (s + scale * (u1 + u2 - 1.0) + 0.5) as u8);
            }
        }
    }

    /// Writes the ROI mask for pads at `pads` into `out` (Mono8, [`Camera::pixel_count`] bytes):
    /// 0 on each end-effector disc grown by `mask_margin_px` and on the lower band, 255
    /// elsewhere. It covers every pixel [`Camera::render`] paints as a pad for the same poses.
    ///
    /// # Panics
    /// If `out` is shorter than [`Camera::pixel_count`].
    pub fn roi_mask(&self, pads: &[PadPose], out: &mut [u8]) {
        self.mask_base(out);
        for pad in pads {
            let (u, v, r) = self.pad_disc_px(pad);
            self.mask_disc(u, v, r + self.p.mask_margin_px, out);
        }
    }

    /// The paper's fixed ROI mask: like [`Camera::roi_mask`], with each disc grown to cover its
    /// pad (pressing) anywhere in the task space (±[`TASK_HALF_WIDTH_M`] in x and y around the
    /// reference; the rotation does not change a disc).
    ///
    /// # Panics
    /// If `out` is shorter than [`Camera::pixel_count`].
    pub fn roi_mask_task_space(&self, out: &mut [u8]) {
        self.mask_base(out);
        for reference in [PAD_A_REF_CELL_M, PAD_B_REF_CELL_M] {
            let (u, v, r) = self.pad_disc_px(&PadPose::pressing_at(reference, 0.0));
            let depth = self.p.pos_cell_m[2] - self.p.pad_top_height_m;
            let reach_px = self.p.focal_px * TASK_HALF_WIDTH_M * std::f64::consts::SQRT_2 / depth;
            self.mask_disc(u, v, r + reach_px + self.p.mask_margin_px, out);
        }
    }

    fn mask_base(&self, out: &mut [u8]) {
        let n = self.pixel_count();
        assert!(
            out.len() >= n,
            "roi mask: out has {} bytes, needs {n}",
            out.len()
        );
        let band_start = (self.p.height_px - self.p.lower_band_px) * self.p.width_px;
        out[..band_start].fill(255);
        out[band_start..n].fill(0);
    }

    fn mask_disc(&self, cu: f64, cv: f64, r: f64, out: &mut [u8]) {
        let w = self.p.width_px;
        let r2 = r * r;
        let (u0, u1, v0, v1) = self.disc_bounds(cu, cv, r);
        for v in v0..v1 {
            let dv = v as f64 + 0.5 - cv;
            for u in u0..u1 {
                let du = u as f64 + 0.5 - cu;
                if du * du + dv * dv <= r2 {
                    out[v * w + u] = 0;
                }
            }
        }
    }

    /// Downsamples the centred square crop (side `min(width, height)`) of a full-size image to
    /// `side x side` by box averaging into `out`. With `mask_like`, an output pixel is 0 when
    /// any source pixel of its box is 0 (so a downsampled mask still covers all it covered).
    ///
    /// # Panics
    /// If `src` is shorter than [`Camera::pixel_count`], `out` shorter than `side * side`, or
    /// `side` is 0 or larger than the crop.
    pub fn downsample_square(&self, src: &[u8], side: usize, mask_like: bool, out: &mut [u8]) {
        let (w, h) = (self.p.width_px, self.p.height_px);
        let crop = w.min(h);
        assert!(
            side > 0 && side <= crop,
            "downsample: side {side} not in 1..={crop}"
        );
        assert!(
            src.len() >= w * h && out.len() >= side * side,
            "downsample: buffers too short"
        );
        let mode = if mask_like {
            BoxMode::ZeroWins
        } else {
            BoxMode::Mean
        };
        let square = [(w - crop) / 2, (h - crop) / 2, crop, crop];
        box_reduce(src, w, square, side, side, mode, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_matches_the_table_back_projection() {
        let cam = Camera::new(CameraParams::default()).expect("params");
        let q = cam.table_point(100.5, 50.5);
        let (u, v) = cam.project(q);
        assert!((u - 100.5).abs() < 1e-9 && (v - 50.5).abs() < 1e-9);
        // +x is right, +y is up in the image.
        let (u1, v1) = cam.project([0.01, 0.02, 0.0]);
        assert!(u1 > 320.0 && v1 < 240.0);
    }

    #[test]
    fn the_cloth_fills_most_of_the_rows() {
        let cam = Camera::new(CameraParams::default()).expect("params");
        let (_, top) = cam.project([0.0, CLOTH_SIZE_M / 2.0, 0.0]);
        let (_, bottom) = cam.project([0.0, -CLOTH_SIZE_M / 2.0, 0.0]);
        let rows = bottom - top;
        assert!(rows > 0.75 * 480.0 && rows < 480.0, "{rows}");
    }

    #[test]
    fn rejects_bad_params() {
        let p = CameraParams {
            focal_px: -1.0,
            ..CameraParams::default()
        };
        assert_eq!(Camera::new(p).err().map(|e| e.field), Some("focal_px"));
    }
}
