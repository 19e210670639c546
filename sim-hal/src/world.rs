//! The simulated cell: one or two arms ([`WorldConfig::arms`]) of six [`SimDrive`]s each, an
//! F/T sensor per flange, and the fabric, stepped exactly one control period at a time.
//!
//! A one-arm world is arm A alone: arm B's slot has no drives that move, no pad on the
//! fabric, no sensor reading and no image; its inputs stay zero and the bus inputs say one
//! arm. Outputs that name another arm count are not applied (counted as refused).
//!
//! # One step
//! [`World::step`] takes the controller's outputs of this cycle (or `None` when none arrived;
//! a repeated `seq` counts as none), then
//! 1. steps every drive (CiA 402, velocity lag, limits, watchdog);
//! 2. computes each flange pose from the *true* joint positions and from it the pad pose
//!    (contact disc [`PAD_THICKNESS_M`] along the flange z axis; pressing while the disc is
//!    within [`PAD_CONTACT_M`] of the table);
//! 3. steps the fabric ([`ContactModel`]) by one period with those pads;
//! 4. samples each F/T sensor with the fabric's force on its pad, moved into the sensor
//!    frame (the flange frame) and taken about the sensor origin;
//! 5. advances the simulated clock by the period.
//!
//! [`World::sample`] then fills the controller's [`BusInputs`]. Everything is deterministic:
//! the same seed and the same output sequence give bit-identical inputs and states.
//!
//! # Ground truth
//! The true joint positions and flange poses (base and cell frame), the true wrench, the pads
//! and the fabric are all readable: a test can feed the controller the true pose error
//! ([`World::pose_error_base`]) as an oracle, and data collection takes its labels here.
//!
//! # Camera clock
//! Frames are due at `start_time_ns + k * 1e9 / camera_fps` ns of simulated time. A renderer (never the hard
//! loop) polls [`World::take_camera_tick`] after each step and renders the world's state
//! when it returns a tick.

use crate::cloth::{Cloth, ClothParamError, ClothParams, PadPose};
use crate::contact::{ContactModel, SpringContact};
use crate::drive::{DriveParams, SimDrive};
use crate::ft::{FtParams, SimFtSensor};
use crate::{PAD_CONTACT_M, PAD_THICKNESS_M, base_in_cell};
use hal::cell::ArmId;
use hal::kinematics::{self, ArmModel, IkError, IkOptions, JointLimits, Joints, reference};
use ipc_types::bus::{BusInputs, BusOutputs};
use ipc_types::{MAX_ARMS, NUM_JOINTS, POSE_DIM, Pose, SCHEMA_VERSION};
use nalgebra::{Isometry3, Vector3};

/// Configuration of a [`World`].
#[derive(Debug, Clone, PartialEq)]
pub struct WorldConfig {
    /// Control period: the simulated time one step advances, ns.
    pub period_ns: u64,
    /// Seeds the fabric and the sensor noise.
    pub seed: u64,
    /// Missed cycles each drive tolerates before its watchdog faults it.
    pub watchdog_cycles: u32,
    /// Velocity-loop time constant of every drive, s.
    pub drive_lag_tau_s: f64,
    /// Encoder counts per joint revolution.
    pub counts_per_rev: u32,
    /// F/T sensor parameters (both sensors).
    pub ft: FtParams,
    /// Camera frame rate, frames per second of simulated time.
    pub camera_fps: u32,
    /// Arms of the cell, 1..=[`MAX_ARMS`]: arm A, then arm B.
    pub arms: usize,
    /// Initial joint positions (A, B); `None` puts every arm at its reference pose (pads
    /// down on the flat cloth). The rows of arms the cell does not have are not read.
    pub initial_q_rad: Option<[Joints; MAX_ARMS]>,
    /// Simulated time at construction, ns: every stamp the world produces (bus inputs,
    /// camera ticks) is `start_time_ns + elapsed`. 0 in lockstep; a real-time world process
    /// sets it to its `CLOCK_MONOTONIC` reading at start, so that its stamps share the
    /// controller's clock.
    pub start_time_ns: u64,
}

impl Default for WorldConfig {
    /// 1 kHz control, seed 0, 100 ms watchdog, 10 ms drive lag, 2^20 counts per revolution,
    /// 60 fps camera, two arms at the reference poses.
    fn default() -> Self {
        Self {
            period_ns: 1_000_000,
            seed: 0,
            watchdog_cycles: 100,
            drive_lag_tau_s: 0.010,
            counts_per_rev: 1 << 20,
            ft: FtParams::default(),
            camera_fps: 60,
            arms: MAX_ARMS,
            initial_q_rad: None,
            start_time_ns: 0,
        }
    }
}

/// Why a [`World`] could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// A field of [`WorldConfig`] is out of range.
    #[error("WorldConfig.{field} = {value} is outside {accepted}")]
    Config {
        field: &'static str,
        value: f64,
        accepted: &'static str,
    },
    /// An arm's reference pose has no IK solution (a geometry or reference change broke it).
    #[error("arm {arm:?}: reference pose not reachable: {source}")]
    Reference { arm: ArmId, source: IkError },
    /// The cloth rejected its parameters.
    #[error(transparent)]
    Cloth(#[from] ClothParamError),
}

/// A camera frame that is due: render the world's current state for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CameraTick {
    /// Frame counter from 0.
    pub seq: u64,
    /// Nominal capture time (simulated), ns.
    pub stamp_ns: u64,
}

/// The simulated cell. See the module docs.
#[derive(Debug, Clone)]
pub struct World<C: ContactModel = Cloth> {
    cfg: WorldConfig,
    dt_s: f64,
    model: ArmModel,
    base_in_cell: [Isometry3<f64>; MAX_ARMS],
    reference_q: [Joints; MAX_ARMS],
    drives: [[SimDrive; NUM_JOINTS]; MAX_ARMS],
    ft: [SimFtSensor; MAX_ARMS],
    contact: C,
    pads: [PadPose; MAX_ARMS],
    /// Flange frames from the true joints, refreshed whenever the joints change.
    flange_base: [Isometry3<f64>; MAX_ARMS],
    flange_cell: [Isometry3<f64>; MAX_ARMS],
    true_wrench: [[f64; 6]; MAX_ARMS],
    external_force_cell: [[f64; 3]; MAX_ARMS],
    /// Simulated time since construction, ns.
    elapsed_ns: u64,
    cycle: u64,
    last_seq: Option<u64>,
    /// Outputs not applied because they named another arm count.
    refused_outputs: u64,
    camera_next: u64,
}

impl World<Cloth> {
    /// A world with the full PBD cloth (default [`ClothParams`], seeded by `cfg.seed`).
    ///
    /// # Errors
    /// As [`World::with_contact`], plus [`WorldError::Cloth`].
    pub fn new(cfg: WorldConfig) -> Result<Self, WorldError> {
        let cloth = Cloth::new(ClothParams::default(), cfg.seed)?;
        World::with_contact(cfg, cloth)
    }
}

impl World<SpringContact> {
    /// A world with the cheap [`SpringContact`] fabric stand-in.
    ///
    /// # Errors
    /// As [`World::with_contact`].
    pub fn with_spring_contact(cfg: WorldConfig) -> Result<Self, WorldError> {
        World::with_contact(cfg, SpringContact::default())
    }
}

impl<C: ContactModel> World<C> {
    /// A world over the fabric model `contact`.
    ///
    /// # Errors
    /// [`WorldError::Config`] for a zero period or frame rate, a lag time constant that is not
    /// positive, zero encoder counts or initial joints outside the limits;
    /// [`WorldError::Reference`] when a reference pose has no IK solution.
    pub fn with_contact(cfg: WorldConfig, contact: C) -> Result<Self, WorldError> {
        let bad = |field, value: f64, accepted| WorldError::Config {
            field,
            value,
            accepted,
        };
        if cfg.period_ns == 0 {
            return Err(bad("period_ns", 0.0, "> 0"));
        }
        if cfg.camera_fps == 0 {
            return Err(bad("camera_fps", 0.0, "> 0"));
        }
        if !(cfg.drive_lag_tau_s.is_finite() && cfg.drive_lag_tau_s > 0.0) {
            return Err(bad("drive_lag_tau_s", cfg.drive_lag_tau_s, "> 0 s"));
        }
        if cfg.counts_per_rev == 0 {
            return Err(bad("counts_per_rev", 0.0, ">= 1"));
        }
        if !(1..=MAX_ARMS).contains(&cfg.arms) {
            return Err(bad("arms", cfg.arms as f64, "1..=2 (ipc_types::MAX_ARMS)"));
        }
        let model = ArmModel::vs068();
        let limits = *model.limits();
        let mut reference_q = [[0.0; NUM_JOINTS]; MAX_ARMS];
        for arm in ArmId::ALL {
            let pose = reference::POSES[arm.index()];
            reference_q[arm.index()] = model
                .ik_pose(&pose, &reference::ik_seed(&pose), &IkOptions::default())
                .map_err(|source| WorldError::Reference { arm, source })?;
        }
        let initial = cfg.initial_q_rad.unwrap_or(reference_q);
        for q in &initial[..cfg.arms] {
            if let Some(j) = (0..NUM_JOINTS)
                .find(|&j| !(q[j] >= limits.pos_min_rad[j] && q[j] <= limits.pos_max_rad[j]))
            {
                return Err(bad(
                    "initial_q_rad",
                    q[j],
                    "the arm's joint position limits (hal/robots/vs068.urdf)",
                ));
            }
        }
        let drives = core::array::from_fn(|a| {
            core::array::from_fn(|j| SimDrive::new(drive_params(&cfg, &limits, j), initial[a][j]))
        });
        let ft = core::array::from_fn(|a| SimFtSensor::new(cfg.ft, sensor_seed(cfg.seed, a)));
        let mut world = Self {
            dt_s: cfg.period_ns as f64 * 1e-9,
            model,
            base_in_cell: [base_in_cell(ArmId::A), base_in_cell(ArmId::B)],
            reference_q,
            drives,
            ft,
            contact,
            pads: [PadPose::lifted_at([0.0; 2], 0.0, 1.0); MAX_ARMS],
            flange_base: [Isometry3::identity(); MAX_ARMS],
            flange_cell: [Isometry3::identity(); MAX_ARMS],
            true_wrench: [[0.0; 6]; MAX_ARMS],
            external_force_cell: [[0.0; 3]; MAX_ARMS],
            elapsed_ns: 0,
            cycle: 0,
            last_seq: None,
            refused_outputs: 0,
            camera_next: 0,
            cfg,
        };
        world.update_pads();
        Ok(world)
    }

    /// Advances one control period with this cycle's `outputs` (`None`: none arrived).
    pub fn step(&mut self, outputs: Option<&BusOutputs>) {
        let mut fresh = outputs.filter(|o| self.last_seq != Some(o.seq));
        if let Some(o) = fresh {
            if usize::from(o.arm_count) == self.cfg.arms {
                self.last_seq = Some(o.seq);
            } else {
                self.refused_outputs += 1;
                fresh = None;
            }
        }
        let n = self.cfg.arms;
        for (a, drives) in self.drives.iter_mut().enumerate().take(n) {
            for (j, d) in drives.iter_mut().enumerate() {
                d.step(fresh.map(|o| &o.drives[a][j]), self.dt_s);
            }
        }
        self.update_pads();
        self.contact.step(self.dt_s, &self.pads);
        for a in 0..n {
            let flange = self.flange_cell[a];
            let f_cell = Vector3::from(self.contact.pad_force_cell(a))
                + Vector3::from(self.external_force_cell[a]);
            let t_cell = Vector3::new(0.0, 0.0, self.contact.pad_torque_z_nm(a));
            let inv = flange.rotation.inverse();
            let f_s = inv * f_cell;
            // The force acts at the contact disc, PAD_THICKNESS_M out along the sensor z.
            let t_s = Vector3::new(0.0, 0.0, PAD_THICKNESS_M).cross(&f_s) + inv * t_cell;
            self.true_wrench[a] = [f_s.x, f_s.y, f_s.z, t_s.x, t_s.y, t_s.z];
            self.ft[a].sample(&self.true_wrench[a]);
        }
        self.elapsed_ns += self.cfg.period_ns;
        self.cycle += 1;
    }

    /// Fills `inputs` with what the cell's devices report after the last step.
    pub fn sample(&self, inputs: &mut BusInputs) {
        inputs.schema_version = SCHEMA_VERSION;
        inputs.arm_count = self.cfg.arms as u8;
        inputs.applied_seq = self.last_seq.unwrap_or(0);
        inputs.stamp_ns = self.time_ns();
        for a in 0..self.cfg.arms {
            for j in 0..NUM_JOINTS {
                inputs.drives[a][j] = self.drives[a][j].input();
            }
            inputs.ft[a] = self.ft[a].last();
        }
    }

    fn update_pads(&mut self) {
        for arm in ArmId::ALL {
            let a = arm.index();
            if a >= self.cfg.arms {
                // No arm here: its pad hangs far above the cloth and never touches it.
                self.pads[a] = PadPose::lifted_at([0.0; 2], 0.0, 1.0);
                continue;
            }
            self.flange_base[a] = self.model.fk(&self.true_q(arm));
            self.flange_cell[a] = self.base_in_cell[a] * self.flange_base[a];
            let flange = self.flange_cell[a];
            let disc = flange * nalgebra::Point3::new(0.0, 0.0, PAD_THICKNESS_M);
            let x_axis = flange.rotation * Vector3::x();
            let rz_rad = x_axis.y.atan2(x_axis.x);
            self.pads[arm.index()] = PadPose {
                pos_cell_m: [disc.x, disc.y, disc.z],
                rz_rad,
                pressing: disc.z <= PAD_CONTACT_M,
            };
        }
    }

    /// Returns the camera frame that is due, if any, and marks it taken. If several came due
    /// (the caller stepped many periods without polling), returns the newest and skips the rest.
    pub fn take_camera_tick(&mut self) -> Option<CameraTick> {
        if !self.camera_due() {
            return None;
        }
        let fps = u128::from(self.cfg.camera_fps);
        // Newest frame k with k * 1e9 / fps <= now.
        let k = (u128::from(self.elapsed_ns) * fps / 1_000_000_000) as u64;
        self.camera_next = k + 1;
        Some(CameraTick {
            seq: k,
            stamp_ns: self.cfg.start_time_ns + self.frame_elapsed_ns(k),
        })
    }

    /// True when a camera frame is due at the current simulated time.
    pub fn camera_due(&self) -> bool {
        self.elapsed_ns >= self.frame_elapsed_ns(self.camera_next)
    }

    fn frame_elapsed_ns(&self, k: u64) -> u64 {
        (u128::from(k) * 1_000_000_000 / u128::from(self.cfg.camera_fps)) as u64
    }

    /// Simulated time, ns (`start_time_ns` + elapsed).
    pub fn time_ns(&self) -> u64 {
        self.cfg.start_time_ns + self.elapsed_ns
    }

    /// Steps taken.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// Arms of the cell (arm A first).
    pub fn arm_count(&self) -> usize {
        self.cfg.arms
    }

    /// The arms of the cell, A first.
    pub fn arms(&self) -> &'static [ArmId] {
        &ArmId::ALL[..self.cfg.arms]
    }

    /// Outputs not applied because they named another arm count than the world's.
    pub fn refused_outputs(&self) -> u64 {
        self.refused_outputs
    }

    /// The configuration.
    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// The arm model (identity mounting: base frame).
    pub fn model(&self) -> &ArmModel {
        &self.model
    }

    /// True joint positions of `arm`, rad (not quantised).
    pub fn true_q(&self, arm: ArmId) -> Joints {
        core::array::from_fn(|j| self.drives[arm.index()][j].q_rad())
    }

    /// True joint velocities of `arm`, rad/s.
    pub fn true_qd(&self, arm: ArmId) -> Joints {
        core::array::from_fn(|j| self.drives[arm.index()][j].qd_rad_s())
    }

    /// Joint positions of `arm` at its reference pose (IK at construction), rad.
    pub fn reference_q(&self, arm: ArmId) -> Joints {
        self.reference_q[arm.index()]
    }

    /// `arm`'s reference flange pose in its base frame.
    pub fn reference_pose_base(&self, arm: ArmId) -> Pose {
        reference::POSES[arm.index()]
    }

    /// `arm`'s base in the cell frame.
    pub fn base_in_cell(&self, arm: ArmId) -> Isometry3<f64> {
        self.base_in_cell[arm.index()]
    }

    /// True flange frame of `arm` in its base frame.
    pub fn flange_in_base(&self, arm: ArmId) -> Isometry3<f64> {
        self.flange_base[arm.index()]
    }

    /// True flange pose of `arm` in its base frame.
    pub fn flange_pose_base(&self, arm: ArmId) -> Pose {
        kinematics::isometry_to_pose(&self.flange_in_base(arm))
    }

    /// True flange frame of `arm` in the cell frame.
    pub fn flange_in_cell(&self, arm: ArmId) -> Isometry3<f64> {
        self.flange_cell[arm.index()]
    }

    /// True flange pose of `arm` in the cell frame.
    pub fn flange_pose_cell(&self, arm: ArmId) -> Pose {
        kinematics::isometry_to_pose(&self.flange_in_cell(arm))
    }

    /// The oracle: `target - true pose` of `arm` in its base frame, angle components wrapped
    /// ([`kinematics::pose_delta`]), the quantity the CNN estimates.
    pub fn pose_error_base(&self, arm: ArmId, target: &Pose) -> [f64; POSE_DIM] {
        kinematics::pose_delta(&self.flange_pose_base(arm), target)
    }

    /// The pads of the cell's arms as the fabric saw them in the last step (A, then B).
    pub fn pads(&self) -> &[PadPose] {
        &self.pads[..self.cfg.arms]
    }

    /// True wrench on `arm`'s tool in its sensor frame, before bias and noise.
    pub fn true_wrench_sensor(&self, arm: ArmId) -> [f64; 6] {
        self.true_wrench[arm.index()]
    }

    /// The fabric.
    pub fn contact(&self) -> &C {
        &self.contact
    }

    /// The fabric, mutably (scenario set-up, e.g. re-laying the cloth flat).
    pub fn contact_mut(&mut self) -> &mut C {
        &mut self.contact
    }

    /// Drive `joint` of `arm`.
    pub fn drive(&self, arm: ArmId, joint: usize) -> Option<&SimDrive> {
        self.drives[arm.index()].get(joint)
    }

    /// Adds `force_n` (cell frame, N, acting on the pad's contact disc) to what the fabric
    /// exerts on `arm`'s pad from the next step on, until changed: a collision or a person
    /// pushing the tool, for tests of force limits. `[0.0; 3]` removes it.
    pub fn set_external_force_cell(&mut self, arm: ArmId, force_n: [f64; 3]) {
        self.external_force_cell[arm.index()] = force_n;
    }

    /// Makes drive `joint` of `arm` fault with `error_code` (ignored for `joint >= 6`).
    pub fn inject_drive_fault(&mut self, arm: ArmId, joint: usize, error_code: u16) {
        if let Some(d) = self.drives[arm.index()].get_mut(joint) {
            d.inject_fault(error_code);
        }
    }

    /// Puts `arm` at `q_rad`, at rest, without simulating the motion (scenario set-up; the
    /// drives' power states are untouched). The fabric sees the new pads at the next step.
    pub fn teleport(&mut self, arm: ArmId, q_rad: &Joints) {
        for (d, &q) in self.drives[arm.index()].iter_mut().zip(q_rad) {
            d.teleport(q);
        }
        self.update_pads();
    }
}

fn drive_params(cfg: &WorldConfig, lim: &JointLimits, j: usize) -> DriveParams {
    DriveParams {
        lag_tau_s: cfg.drive_lag_tau_s,
        counts_per_rev: cfg.counts_per_rev,
        watchdog_cycles: cfg.watchdog_cycles,
        pos_min_rad: lim.pos_min_rad[j],
        pos_max_rad: lim.pos_max_rad[j],
        vel_max_rad_s: lim.vel_max_rad_s[j],
        acc_max_rad_s2: lim.acc_max_rad_s2[j],
    }
}

/// Independent noise streams per sensor from one world seed (SplitMix64 finaliser).
fn sensor_seed(seed: u64, arm: usize) -> u64 {
    let mut z = seed ^ (0x9E37_79B9_7F4A_7C15u64.wrapping_mul(arm as u64 + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn starts_at_reference_with_pads_down() {
        let w = World::with_spring_contact(WorldConfig::default()).expect("world");
        for arm in ArmId::ALL {
            let d = kinematics::pose_delta(&w.flange_pose_base(arm), &w.reference_pose_base(arm));
            assert!(d.iter().all(|v| v.abs() < 1e-9), "{d:?}");
            let pad = w.pads()[arm.index()];
            assert!(pad.pressing);
            let r = crate::pad_ref_cell_m(arm);
            assert!((pad.pos_cell_m[0] - r[0]).abs() < 1e-9);
            assert!((pad.pos_cell_m[1] - r[1]).abs() < 1e-9);
            assert!(pad.pos_cell_m[2].abs() < 1e-9);
        }
    }

    #[test]
    fn rejects_bad_config() {
        let cfg = WorldConfig {
            period_ns: 0,
            ..WorldConfig::default()
        };
        assert!(matches!(
            World::with_spring_contact(cfg),
            Err(WorldError::Config {
                field: "period_ns",
                ..
            })
        ));
        let cfg = WorldConfig {
            initial_q_rad: Some([[0.0, 0.0, 3.0, 0.0, 0.0, 0.0]; 2]),
            ..WorldConfig::default()
        };
        assert!(matches!(
            World::with_spring_contact(cfg),
            Err(WorldError::Config {
                field: "initial_q_rad",
                ..
            })
        ));
    }

    #[test]
    fn camera_ticks_at_60_fps_of_simulated_time() {
        let mut w = World::with_spring_contact(WorldConfig::default()).expect("world");
        let mut ticks = Vec::new();
        if let Some(t) = w.take_camera_tick() {
            ticks.push(t);
        }
        for _ in 0..1000 {
            w.step(None);
            if let Some(t) = w.take_camera_tick() {
                ticks.push(t);
            }
        }
        // Frames 0..=60 in the first second, inclusive of both ends.
        assert_eq!(ticks.len(), 61);
        assert_eq!(ticks[1].stamp_ns, 16_666_666);
        assert_eq!(ticks[60].stamp_ns, 1_000_000_000);
        assert!(ticks.windows(2).all(|p| p[1].seq == p[0].seq + 1));
        assert!(!w.camera_due());
    }

    #[test]
    fn stamps_start_at_the_configured_origin() {
        let t0 = 5_000_000_123;
        let cfg = WorldConfig {
            start_time_ns: t0,
            ..WorldConfig::default()
        };
        let mut w = World::with_spring_contact(cfg).expect("world");
        assert_eq!(w.take_camera_tick().map(|t| t.stamp_ns), Some(t0));
        for _ in 0..17 {
            w.step(None);
        }
        let mut inputs = BusInputs::new(0, 0);
        w.sample(&mut inputs);
        assert_eq!(inputs.stamp_ns, t0 + 17_000_000);
        assert_eq!(
            w.take_camera_tick().map(|t| t.stamp_ns),
            Some(t0 + 16_666_666)
        );
    }

    #[test]
    fn pressing_pad_loads_the_sensor_along_its_axis() {
        let mut w = World::with_spring_contact(WorldConfig::default()).expect("world");
        w.step(None);
        for arm in ArmId::ALL {
            let t = w.true_wrench_sensor(arm);
            // Table pushes up (+z cell) = along -z of the downward-pointing sensor.
            assert!(t[2] < -1.0, "{t:?}");
            assert!(t[0].abs() < 1e-9 && t[1].abs() < 1e-9);
        }
    }
}
