//! The servo laws, one trait, selectable per run ([`ipc_types::ServoLaw`]).
//!
//! Every law turns what it knows into a task-space *target* `r*` per arm and a gain per twist
//! component; the controller then tracks `r*` with the current pose every cycle:
//! `x_dot = gain * (r* - r)`, `q_dot = DLS(J) x_dot`. Expressing all three laws as a target
//! lets one safety stage (the task-space box) bound them all:
//! - [`CnnLaw`], paper eq. 2 with latency compensation: a correction with `delta` and the
//!   image's capture time sets `r* = r(t_image) + delta`; `gain = lambda`. With
//!   [`CnnTarget::Mean`] the target is the mean of every such estimate since the servo start
//!   instead of the newest alone (the target does not move while the arms servo to it).
//! - [`PbvsLaw`], seed 002: staged pose targets (goal + per-stage offset), each with its own
//!   P gain and stopping tolerance; at the last stage's tolerance the law stops.
//! - [`IbvsLaw`], seed 003: a point feature (the projection of the flange origin in a fixed
//!   pinhole camera), `v = J_img^+ * Kp * (s* - s)`, expressed as the target
//!   `r* = r + J_img^+ * (Kp / k) * (s* - s)` tracked with gain `k = max(Kp)`, which is the
//!   same velocity.

use ipc_types::{MAX_ARMS, POSE_DIM};
use nalgebra::{Isometry3, Matrix2, Matrix2x6, Point3, Vector2, Vector3, Vector6};

use crate::config::{CameraParams, CnnTarget, Params, PbvsStageParams};
use crate::kinematics::{
    PoseVec, clamp_box, coord_add, coord_delta, pose_error, rotate_pose, select_axes,
};

/// Most PBVS stages a config may give.
pub const MAX_STAGES: usize = 4;

/// Shapes a raw target the way the controller will track it: the held axes replaced by the
/// reference, the rest clamped into the task-space box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetShape {
    pub reference: PoseVec,
    pub half: PoseVec,
    pub mask: u8,
}

impl TargetShape {
    /// The shaped target and whether the box clamped it.
    pub fn apply(&self, target: &PoseVec) -> (PoseVec, bool) {
        let selected = select_axes(target, &self.reference, self.mask);
        clamp_box(&selected, &self.reference, &self.half)
    }
}

/// What a law sees of one arm in one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmView {
    /// Current flange pose in the base frame.
    pub pose: PoseVec,
    pub shape: TargetShape,
    /// The camera frame's pose seen from this arm's base frame (`T_cam_base`).
    pub camera_from_base: Isometry3<f64>,
    /// Newest feature observation of this arm, px (IBVS).
    pub feature_px: Option<[f64; 2]>,
}

/// A law's decision for one arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// Raw target `r*` (before shaping).
    pub target: PoseVec,
    /// Gain per twist component, 1/s (0: do not move that component).
    pub gain: f64,
    /// The law has reached its goal and stopped.
    pub settled: bool,
}

/// One servo law.
pub trait Law {
    /// Clears per-run state; called when servoing starts.
    fn reset(&mut self);
    /// The target and gain of `arm` this cycle.
    fn update(&mut self, arm: usize, view: &ArmView) -> LawOutput;
}

/// Paper eq. 2 with latency compensation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CnnLaw {
    lambda: f64,
    mode: CnnTarget,
    targets: [Option<PoseVec>; MAX_ARMS],
    /// [`CnnTarget::Mean`]: per arm, the first estimate, the sum of every estimate's offset from
    /// it (angles wrapped, so that a mean near +-pi stays right) and their count.
    first: [Option<PoseVec>; MAX_ARMS],
    offset_sum: [PoseVec; MAX_ARMS],
    count: [u32; MAX_ARMS],
    /// Per arm: the newest estimate lay outside the task-space box and was clamped to it.
    clamped: [bool; MAX_ARMS],
}

impl CnnLaw {
    pub fn new(lambda: f64, mode: CnnTarget) -> Self {
        Self {
            lambda,
            mode,
            targets: [None; MAX_ARMS],
            first: [None; MAX_ARMS],
            offset_sum: [[0.0; POSE_DIM]; MAX_ARMS],
            count: [0; MAX_ARMS],
            clamped: [false; MAX_ARMS],
        }
    }

    /// Applies a correction: the estimate `r(t_image) + delta` on the components in
    /// `axes_mask` (the others keep the pose at the image time), shaped by `shape` as the
    /// controller will track it (the held axes set to the reference, the rest clamped into the
    /// task-space box) before it is kept. The target lies in the box, so an estimate outside it is wrong by at
    /// least its distance to the box; clamped first, one wild correction moves the
    /// [`CnnTarget::Mean`] target by at most the box's width over the count instead of
    /// poisoning it for the rest of the run. `None` keeps the estimate raw (the box stage
    /// switched off).
    pub fn on_correction(
        &mut self,
        arm: usize,
        pose_at_image: &PoseVec,
        delta: &[f64; POSE_DIM],
        axes_mask: u8,
        shape: Option<&TargetShape>,
    ) {
        let mut d = [0.0; POSE_DIM];
        for k in 0..POSE_DIM {
            if axes_mask & (1 << k) != 0 {
                d[k] = delta[k];
            }
        }
        if arm >= MAX_ARMS {
            return;
        }
        let raw = coord_add(pose_at_image, &d);
        let (estimate, clamped) = shape.map_or((raw, false), |s| s.apply(&raw));
        self.clamped[arm] = clamped;
        self.targets[arm] = Some(match self.mode {
            CnnTarget::Latest => estimate,
            CnnTarget::Mean => {
                let first = *self.first[arm].get_or_insert(estimate);
                let off = coord_delta(&first, &estimate);
                let sum = &mut self.offset_sum[arm];
                for k in 0..POSE_DIM {
                    sum[k] += off[k];
                }
                self.count[arm] += 1;
                let n = f64::from(self.count[arm]);
                coord_add(&first, &sum.map(|v| v / n))
            }
        });
    }

    /// The current target of `arm`, if a correction set one.
    pub fn target(&self, arm: usize) -> Option<PoseVec> {
        self.targets.get(arm).copied().flatten()
    }

    /// Whether the newest estimate of `arm` lay outside the task-space box.
    pub fn newest_clamped(&self, arm: usize) -> bool {
        self.clamped.get(arm).copied().unwrap_or(false)
    }
}

impl Law for CnnLaw {
    fn reset(&mut self) {
        *self = Self::new(self.lambda, self.mode);
    }

    fn update(&mut self, arm: usize, view: &ArmView) -> LawOutput {
        match self.target(arm) {
            Some(t) => LawOutput {
                target: t,
                gain: self.lambda,
                settled: false,
            },
            // No correction yet: stay where the arm is (held axes still regulated).
            None => LawOutput {
                target: view.pose,
                gain: self.lambda,
                settled: false,
            },
        }
    }
}

/// Staged position-based servoing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PbvsLaw {
    stages: [PbvsStageParams; MAX_STAGES],
    num_stages: usize,
    goal: [Option<PoseVec>; MAX_ARMS],
    stage: [usize; MAX_ARMS],
    settled: [bool; MAX_ARMS],
}

impl PbvsLaw {
    pub fn new(stages: [PbvsStageParams; MAX_STAGES], num_stages: usize) -> Self {
        Self {
            stages,
            num_stages: num_stages.clamp(1, MAX_STAGES),
            goal: [None; MAX_ARMS],
            stage: [0; MAX_ARMS],
            settled: [false; MAX_ARMS],
        }
    }

    /// Sets the goal of both arms and restarts at stage 0.
    pub fn set_goals(&mut self, goals: [PoseVec; MAX_ARMS]) {
        self.goal = goals.map(Some);
        self.stage = [0; MAX_ARMS];
        self.settled = [false; MAX_ARMS];
    }

    /// The stage `arm` is in.
    pub fn stage(&self, arm: usize) -> usize {
        self.stage.get(arm).copied().unwrap_or(0)
    }

    /// True when `arm` reached the last stage's tolerance.
    pub fn settled(&self, arm: usize) -> bool {
        self.settled.get(arm).copied().unwrap_or(false)
    }

    fn stage_target(&self, goal: &PoseVec, stage: usize) -> PoseVec {
        let off = self.stages[stage].offset_m;
        let mut t = *goal;
        for k in 0..3 {
            t[k] += off[k];
        }
        t
    }
}

impl Law for PbvsLaw {
    fn reset(&mut self) {
        self.stage = [0; MAX_ARMS];
        self.settled = [false; MAX_ARMS];
    }

    fn update(&mut self, arm: usize, view: &ArmView) -> LawOutput {
        let Some(goal) = self.goal.get(arm).copied().flatten() else {
            return LawOutput {
                target: view.pose,
                gain: 0.0,
                settled: true,
            };
        };
        let arm = arm.min(MAX_ARMS - 1);
        // Advance through every stage already within tolerance (bounded by MAX_STAGES).
        for _ in 0..MAX_STAGES {
            let s = self.stage[arm];
            let (target, _) = view.shape.apply(&self.stage_target(&goal, s));
            let e = pose_error(&target, &view.pose);
            let pos = Vector3::new(e[0], e[1], e[2]).norm();
            let rot = Vector3::new(e[3], e[4], e[5]).norm();
            let st = &self.stages[s];
            let reached = pos <= st.tolerance_m && rot <= st.tolerance_rad;
            if !reached {
                self.settled[arm] = false;
                break;
            }
            if s + 1 < self.num_stages {
                self.stage[arm] = s + 1;
            } else {
                self.settled[arm] = true;
                break;
            }
        }
        let s = self.stage[arm];
        LawOutput {
            target: self.stage_target(&goal, s),
            gain: if self.settled[arm] {
                0.0
            } else {
                self.stages[s].gain
            },
            settled: self.settled[arm],
        }
    }
}

/// Pinhole projection of a point given in the camera frame: `None` behind the camera.
pub fn project(cam: &CameraParams, p_cam: &Vector3<f64>) -> Option<[f64; 2]> {
    if p_cam.z <= 1e-9 || !p_cam.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some([
        cam.fx * p_cam.x / p_cam.z + cam.cx,
        cam.fy * p_cam.y / p_cam.z + cam.cy,
    ])
}

/// Projection of a point given in an arm's base frame.
pub fn project_from_base(
    cam: &CameraParams,
    camera_from_base: &Isometry3<f64>,
    p_base: &[f64; 3],
) -> Option<[f64; 2]> {
    let p = camera_from_base * Point3::new(p_base[0], p_base[1], p_base[2]);
    project(cam, &p.coords)
}

/// Image Jacobian of the flange-origin feature with respect to the flange twist
/// `[v; w]` in the base frame: `s_dot = L * twist`. The point is the flange origin, so the
/// angular columns are zero.
pub fn image_jacobian(
    cam: &CameraParams,
    camera_from_base: &Isometry3<f64>,
    p_base: &[f64; 3],
) -> Option<Matrix2x6<f64>> {
    let p = camera_from_base * Point3::new(p_base[0], p_base[1], p_base[2]);
    let (x, y, z) = (p.x, p.y, p.z);
    if z <= 1e-9 || !(x.is_finite() && y.is_finite() && z.is_finite()) {
        return None;
    }
    // d(u, v)/d(P_cam), then P_cam_dot = R_cb * v.
    let jp = nalgebra::Matrix2x3::new(
        cam.fx / z,
        0.0,
        -cam.fx * x / (z * z),
        0.0,
        cam.fy / z,
        -cam.fy * y / (z * z),
    );
    let r = camera_from_base.rotation.to_rotation_matrix();
    let jv = jp * r.matrix();
    let mut l = Matrix2x6::zeros();
    l.fixed_view_mut::<2, 3>(0, 0).copy_from(&jv);
    Some(l)
}

/// Image-based servoing on one point feature per arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IbvsLaw {
    camera: CameraParams,
    kp: [f64; 2],
    tolerance_px: f64,
    desired_px: [Option<[f64; 2]>; MAX_ARMS],
}

impl IbvsLaw {
    pub fn new(camera: CameraParams, kp: [f64; 2], tolerance_px: f64) -> Self {
        Self {
            camera,
            kp,
            tolerance_px,
            desired_px: [None; MAX_ARMS],
        }
    }

    /// Sets the desired feature `s*` of each arm, px.
    pub fn set_desired(&mut self, desired_px: [[f64; 2]; MAX_ARMS]) {
        self.desired_px = desired_px.map(Some);
    }

    /// The desired feature of `arm`.
    pub fn desired(&self, arm: usize) -> Option<[f64; 2]> {
        self.desired_px.get(arm).copied().flatten()
    }

    /// The camera model.
    pub fn camera(&self) -> &CameraParams {
        &self.camera
    }
}

impl Law for IbvsLaw {
    fn reset(&mut self) {}

    fn update(&mut self, arm: usize, view: &ArmView) -> LawOutput {
        let hold = LawOutput {
            target: view.pose,
            gain: 0.0,
            settled: false,
        };
        let (Some(s), Some(sd)) = (view.feature_px, self.desired(arm)) else {
            return hold;
        };
        let p = [view.pose[0], view.pose[1], view.pose[2]];
        let Some(mut l) = image_jacobian(&self.camera, &view.camera_from_base, &p) else {
            return hold;
        };
        // Only the servoed axes may move; the pseudo-inverse then spreads the feature error
        // over them alone.
        for k in 0..POSE_DIM {
            if view.shape.mask & (1 << k) == 0 {
                l.set_column(k, &Vector2::zeros());
            }
        }
        let e = Vector2::new(sd[0] - s[0], sd[1] - s[1]);
        if e.norm() <= self.tolerance_px {
            return LawOutput {
                target: view.pose,
                gain: 0.0,
                settled: true,
            };
        }
        let k = self.kp[0].max(self.kp[1]);
        let ek = Vector2::new(e[0] * self.kp[0] / k, e[1] * self.kp[1] / k);
        // L^+ = L^T (L L^T)^-1 for a full-row-rank 2x6 L.
        let llt: Matrix2<f64> = l * l.transpose();
        let Some(inv) = llt.try_inverse() else {
            return hold;
        };
        let step: Vector6<f64> = l.transpose() * (inv * ek);
        if !step.iter().all(|v| v.is_finite()) {
            return hold;
        }
        let mut target = view.pose;
        for i in 0..3 {
            target[i] += step[i];
        }
        let target = rotate_pose(&target, &Vector3::new(step[3], step[4], step[5]));
        LawOutput {
            target,
            gain: k,
            settled: false,
        }
    }
}

/// The three laws, one active at a time; dispatch without `dyn` or allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Laws {
    pub active: ipc_types::ServoLaw,
    pub cnn: CnnLaw,
    pub pbvs: PbvsLaw,
    pub ibvs: IbvsLaw,
}

impl Laws {
    pub fn new(p: &Params) -> Self {
        Self {
            active: ipc_types::ServoLaw::Cnn,
            cnn: CnnLaw::new(p.lambda, p.cnn_target),
            pbvs: PbvsLaw::new(p.pbvs_stages, p.pbvs_num_stages),
            ibvs: IbvsLaw::new(p.camera, p.ibvs_kp, p.ibvs_tolerance_px),
        }
    }

    /// The active law, reset.
    pub fn start(&mut self, law: ipc_types::ServoLaw) {
        self.active = law;
        self.law_mut().reset();
    }

    fn law_mut(&mut self) -> &mut dyn Law {
        match self.active {
            ipc_types::ServoLaw::Cnn => &mut self.cnn,
            ipc_types::ServoLaw::Pbvs => &mut self.pbvs,
            ipc_types::ServoLaw::Ibvs => &mut self.ibvs,
        }
    }

    /// The active law's output for `arm`.
    pub fn update(&mut self, arm: usize, view: &ArmView) -> LawOutput {
        match self.active {
            ipc_types::ServoLaw::Cnn => self.cnn.update(arm, view),
            ipc_types::ServoLaw::Pbvs => self.pbvs.update(arm, view),
            ipc_types::ServoLaw::Ibvs => self.ibvs.update(arm, view),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::coord_delta;
    use core::f64::consts::PI;
    use ipc_types::axis;
    use nalgebra::{Translation3, UnitQuaternion};

    fn camera() -> CameraParams {
        CameraParams {
            fx: 600.0,
            fy: 600.0,
            cx: 320.0,
            cy: 240.0,
            pose_in_cell: ipc_types::Pose {
                pos_m: [0.0, 0.0, 0.8],
                rot_rad: [PI, 0.0, 0.0],
            },
        }
    }

    fn camera_from_base() -> Isometry3<f64> {
        let cam_in_cell = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.8),
            UnitQuaternion::from_euler_angles(PI, 0.0, 0.0),
        );
        cam_in_cell.inverse()
    }

    fn view(pose: PoseVec, mask: u8, half: PoseVec) -> ArmView {
        ArmView {
            pose,
            shape: TargetShape {
                reference: [0.0, 0.0, 0.2, PI, 0.0, -PI],
                half,
                mask,
            },
            camera_from_base: camera_from_base(),
            feature_px: None,
        }
    }

    #[test]
    fn cnn_sets_the_target_from_the_pose_at_image_time() {
        let mut law = CnnLaw::new(1.0, CnnTarget::Latest);
        let v = view([0.001, 0.0, 0.2, PI, 0.0, -PI], axis::PAPER, [0.005; 6]);
        assert_eq!(law.update(0, &v).target, v.pose, "no correction: stay");
        let then = [0.0, 0.0, 0.2, PI, 0.0, -PI];
        law.on_correction(
            0,
            &then,
            &[0.002, -0.001, 0.5, 0.1, 0.1, 0.01],
            axis::PAPER,
            None,
        );
        let out = law.update(0, &v);
        let d = coord_delta(&then, &out.target);
        assert!((d[0] - 0.002).abs() < 1e-15 && (d[1] + 0.001).abs() < 1e-15);
        assert_eq!(d[2], 0.0, "z not in the mask");
        assert!((d[5] - 0.01).abs() < 1e-12);
        assert_eq!(out.gain, 1.0);
    }

    #[test]
    fn cnn_mean_target_averages_the_estimates_across_the_angle_wrap_and_resets() {
        let mut latest = CnnLaw::new(1.0, CnnTarget::Latest);
        let mut mean = CnnLaw::new(1.0, CnnTarget::Mean);
        let v = view(
            [0.0, 0.0, 0.2, PI, 0.0, PI - 0.001],
            axis::PAPER,
            [0.005; 6],
        );
        // Three estimates of one target: rz 0.002 rad either side of +-pi, and x 1, 2, 6 mm.
        let at = [0.0, 0.0, 0.2, PI, 0.0, PI - 0.001];
        for (dx, drz) in [(0.001, 0.0), (0.002, 0.002), (0.006, 0.004)] {
            latest.on_correction(0, &at, &[dx, 0.0, 0.0, 0.0, 0.0, drz], axis::PAPER, None);
            mean.on_correction(0, &at, &[dx, 0.0, 0.0, 0.0, 0.0, drz], axis::PAPER, None);
        }
        let l = latest.update(0, &v).target;
        assert!(
            (l[0] - 0.006).abs() < 1e-15,
            "latest: the newest estimate, {l:?}"
        );
        let m = mean.update(0, &v).target;
        assert!((m[0] - 0.003).abs() < 1e-15, "mean of 1, 2, 6 mm: {m:?}");
        // Mean rz: at + 0.002 = pi + 0.001, wrapped to -pi + 0.001; a naive mean of the wrapped
        // values (pi - 0.001, -pi + 0.001, -pi + 0.003) would land near -pi / 3.
        let want = -PI + 0.001;
        assert!((m[5] - want).abs() < 1e-12, "rz {} vs {want}", m[5]);
        assert_eq!(mean.update(1, &v).target, v.pose, "arm B had no correction");
        mean.reset();
        assert_eq!(mean.update(0, &v).target, v.pose, "a new run starts afresh");
        mean.on_correction(0, &at, &[0.004, 0.0, 0.0, 0.0, 0.0, 0.0], axis::PAPER, None);
        let m = mean.update(0, &v).target;
        assert!((m[0] - 0.004).abs() < 1e-15, "{m:?}");
    }

    #[test]
    fn cnn_estimates_are_clamped_into_the_box_before_they_are_averaged() {
        let v = view([0.0, 0.0, 0.2, PI, 0.0, -PI], axis::PAPER, [0.005; 6]);
        let at = v.shape.reference;
        let run = |shape: Option<&TargetShape>| {
            let mut mean = CnnLaw::new(1.0, CnnTarget::Mean);
            let mut clamped = Vec::new();
            // A broken frame among good ones: 1 m away in x.
            for dx in [0.001, 0.002, 1.0, 0.003] {
                mean.on_correction(0, &at, &[dx, 0.0, 0.0, 0.0, 0.0, 0.0], axis::PAPER, shape);
                clamped.push(mean.newest_clamped(0));
            }
            (mean.update(0, &v).target[0], clamped)
        };
        let (x, clamped) = run(Some(&v.shape));
        assert!(
            (x - 0.00275).abs() < 1e-15,
            "mean of 1, 2, 5 (the box edge), 3 mm: {x}"
        );
        assert_eq!(clamped, [false, false, true, false]);
        let (x, clamped) = run(None);
        assert!(
            (x - 0.2515).abs() < 1e-12,
            "unshaped, the wild one dominates: {x}"
        );
        assert_eq!(clamped, [false; 4]);
    }

    #[test]
    fn pbvs_stages_advance_on_tolerance_and_stop_at_the_last() {
        let stage = |gain, tol_mm: f64, dz_mm: f64| PbvsStageParams {
            gain,
            tolerance_m: tol_mm * 1e-3,
            tolerance_rad: 1e-3,
            offset_m: [0.0, 0.0, dz_mm * 1e-3],
        };
        let mut stages = [PbvsStageParams::default(); MAX_STAGES];
        stages[0] = stage(0.3, 1.0, 30.0);
        stages[1] = stage(0.8, 0.05, 0.0);
        let mut law = PbvsLaw::new(stages, 2);
        let goal = [0.01, 0.0, 0.2, PI, 0.0, -PI];
        law.set_goals([goal, goal]);
        let all = 0x3f;
        let big = [1.0; 6];
        // Far away: stage 0 toward the pre-position 30 mm above the goal, gain 0.3.
        let out = law.update(0, &view([0.0, 0.0, 0.2, PI, 0.0, -PI], all, big));
        assert_eq!(law.stage(0), 0);
        assert!((out.target[2] - 0.23).abs() < 1e-12 && out.gain == 0.3);
        // Within stage 0's tolerance: stage 1, the goal itself, gain 0.8.
        let out = law.update(0, &view([0.0105, 0.0, 0.2302, PI, 0.0, -PI], all, big));
        assert_eq!(law.stage(0), 1);
        assert!((out.target[2] - 0.2).abs() < 1e-12 && out.gain == 0.8);
        // At the goal: settled, zero gain.
        let out = law.update(0, &view(goal, all, big));
        assert!(out.settled && out.gain == 0.0 && law.settled(0));
        assert_eq!(law.stage(1), 0, "arm B untouched");
    }

    #[test]
    fn image_jacobian_matches_finite_differences() {
        let cam = camera();
        let cfb = camera_from_base();
        let p = [0.03, -0.02, 0.2];
        let l = image_jacobian(&cam, &cfb, &p).expect("in front");
        let h = 1e-7;
        for k in 0..3 {
            let mut pp = p;
            let mut pm = p;
            pp[k] += h;
            pm[k] -= h;
            let a = project_from_base(&cam, &cfb, &pp).expect("visible");
            let b = project_from_base(&cam, &cfb, &pm).expect("visible");
            for r in 0..2 {
                let fd = (a[r] - b[r]) / (2.0 * h);
                assert!(
                    (l[(r, k)] - fd).abs() < 1e-3,
                    "{r},{k}: {} vs {fd}",
                    l[(r, k)]
                );
            }
        }
    }

    #[test]
    fn ibvs_converges_on_a_point_feature_with_a_perfect_plant() {
        // Plant: the flange moves exactly as commanded (x_dot = gain * (r* - r)).
        let cam = camera();
        let cfb = camera_from_base();
        let mut law = IbvsLaw::new(cam, [2.0, 2.0], 0.01);
        let goal = [0.004, -0.003, 0.2];
        let sd = project_from_base(&cam, &cfb, &goal).expect("visible");
        law.set_desired([sd, sd]);
        let mut pose = [0.0, 0.0, 0.2, PI, 0.0, -PI];
        let dt = 1e-3;
        let mut last_err = f64::INFINITY;
        for _ in 0..10_000 {
            let mut v = view(pose, axis::X | axis::Y, [0.005, 0.005, 0.0, 0.0, 0.0, 0.1]);
            let s = project_from_base(&cam, &cfb, &[pose[0], pose[1], pose[2]]).expect("visible");
            v.feature_px = Some(s);
            let err = ((s[0] - sd[0]).powi(2) + (s[1] - sd[1]).powi(2)).sqrt();
            assert!(err <= last_err + 1e-9, "monotone: {err} after {last_err}");
            last_err = err;
            let out = law.update(0, &v);
            if out.settled {
                break;
            }
            for k in 0..2 {
                pose[k] += out.gain * (out.target[k] - pose[k]) * dt;
            }
        }
        assert!(last_err <= 0.01, "feature error {last_err} px");
        assert!((pose[0] - goal[0]).abs() < 1e-5 && (pose[1] - goal[1]).abs() < 1e-5);
    }
}
