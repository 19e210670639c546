//! Closed-loop tests of the controller against an exact CiA 402 plant: convergence, one test
//! per safety stage (each also run with its stage switched off, to show that the test would
//! catch the stage's removal), the state machine, PBVS staging and IBVS convergence.

use core::f64::consts::PI;

use hal::kinematics::reference;
use ipc_types::{
    CommandKind, ControllerMode, MAX_ARMS, Pose, RejectReason, ServoLaw, axis, fault, safety,
};

use crate::config::Params;
use crate::controller::HoldReason;
use crate::kinematics::{PoseVec, coord_add, coord_delta};
use crate::testkit::*;

const Z: PoseVec = [0.0; 6];

fn mm_deg(x_mm: f64, y_mm: f64, rz_deg: f64) -> PoseVec {
    [x_mm * 1e-3, y_mm * 1e-3, 0.0, 0.0, 0.0, rz_deg.to_radians()]
}

fn default_params() -> Params {
    params_with(|t| t)
}

/// Per-cycle checks every closed-loop test makes: commanded velocities within their limits
/// and finite.
struct Watch {
    max_ratio: f64,
    bits: u32,
    max_acc: f64,
    prev: [[f64; 6]; MAX_ARMS],
    modes: Vec<u8>,
}

impl Watch {
    fn new() -> Self {
        Self {
            max_ratio: 0.0,
            bits: 0,
            max_acc: 0.0,
            prev: [[0.0; 6]; MAX_ARMS],
            modes: Vec::new(),
        }
    }

    fn see(&mut self, r: &TestRunner) {
        let p = r.controller.params();
        let out = r.controller.outputs();
        self.bits |= out.status.safety_bits;
        if self.modes.last() != Some(&out.status.mode) {
            self.modes.push(out.status.mode);
        }
        for a in 0..MAX_ARMS {
            for j in 0..6 {
                let v = out.qd_cmd[a][j];
                assert!(v.is_finite(), "non-finite command {v}");
                self.max_ratio = self.max_ratio.max(v.abs() / p.qd_max[j]);
                let acc = (v - self.prev[a][j]).abs() / (p.period_ns as f64 * 1e-9);
                self.max_acc = self.max_acc.max(acc / p.qdd_max[j]);
            }
            self.prev[a] = out.qd_cmd[a];
        }
    }

    fn assert_within_limits(&self) {
        assert!(
            self.max_ratio <= 1.0 + 1e-9,
            "velocity at {:.3} of its limit",
            self.max_ratio
        );
    }
}

fn pose_err(r: &TestRunner, a: usize) -> (f64, f64) {
    let goal = r.hook.goal[a];
    let d = coord_delta(&r.controller.pose(a), &goal);
    let pos = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let rot = (d[3] * d[3] + d[4] * d[4] + d[5] * d[5]).sqrt();
    (pos * 1e3, rot.to_degrees())
}

#[test]
fn perfect_corrections_bring_both_arms_to_r_star_from_anywhere_in_the_task_space() {
    // Starts and goals at the corners and the centre of the +-5 mm / +-5 deg box.
    let corners = [
        mm_deg(-4.9, -4.9, -4.9),
        mm_deg(4.9, 4.9, 4.9),
        mm_deg(4.9, -4.9, 0.0),
        mm_deg(0.0, 0.0, 0.0),
        mm_deg(-4.9, 4.9, 4.9),
    ];
    for (i, start) in corners.iter().enumerate() {
        let goal_a = corners[(i + 1) % corners.len()];
        let goal_b = corners[(i + 2) % corners.len()];
        let mut r = runner(default_params(), [*start, goal_a], [goal_a, goal_b]);
        arm_and_servo(&mut r, ServoLaw::Cnn, None);
        let mut w = Watch::new();
        // 7 s at lambda = 1: e^-7 of 10 mm is 0.009 mm.
        run_cycles(&mut r, 7_000, |r| w.see(r));
        w.assert_within_limits();
        assert_eq!(r.controller.mode(), ControllerMode::Servoing);
        for a in 0..MAX_ARMS {
            let (pos_mm, rot_deg) = pose_err(&r, a);
            assert!(pos_mm < 0.05, "start {i} arm {a}: {pos_mm} mm");
            assert!(rot_deg < 0.05, "start {i} arm {a}: {rot_deg} deg");
        }
    }
}

#[test]
fn held_axes_are_regulated_back_to_the_reference() {
    // Start 2 mm high: z is not servoed, so the hold gain must bring it back.
    let start = [0.0, 0.0, 0.002, 0.0, 0.0, 0.0];
    let mut r = runner(default_params(), [start, start], [Z, Z]);
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    run_cycles(&mut r, 7_000, |_| {});
    for a in 0..MAX_ARMS {
        let d = coord_delta(&reference::POSES[a].to_array(), &r.controller.pose(a));
        assert!(d[2].abs() < 5e-5, "arm {a} z off by {} m", d[2]);
    }
}

#[test]
fn latency_compensation_keeps_a_late_correction_from_overshooting() {
    // 100 ms old images every 16 ms. Without compensation r* = r(now) + delta would be
    // r(now) + (goal - r(then)): an overshoot of everything moved in 100 ms.
    let mut p = default_params();
    p.stale_ns = 200_000_000;
    let start = mm_deg(-4.0, 0.0, 0.0);
    let goal = mm_deg(4.0, 0.0, 0.0);
    let mut r = runner(p, [start, start], [goal, goal]);
    r.hook.latency_cycles = 100;
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut worst = f64::NEG_INFINITY;
    run_cycles(&mut r, 6_000, |r| {
        let d = coord_delta(&r.hook.goal[0], &r.controller.pose(0));
        worst = worst.max(d[0]);
    });
    assert!(worst < 1e-5, "overshoot {} mm", worst * 1e3);
    assert!(pose_err(&r, 0).0 < 0.05);
}

// ---- safety stages: each test runs with the stage, then shows the check fails without it ----

/// Servoing toward 2 mm, 1 mm, 1 deg on perfect corrections for 0.5 s with `disabled` stages
/// off, then the next correction's delta replaced by `bad`.
fn servo_then_bad_correction(disabled: u32, bad: [[f64; 6]; MAX_ARMS]) -> (Watch, TestRunner) {
    let goal = mm_deg(2.0, 1.0, 1.0);
    let mut r = runner(default_params(), [Z, Z], [goal, goal]);
    r.controller.disabled_stages = disabled;
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    run_cycles(&mut r, 500, |r| w.see(r));
    r.hook.override_delta = Some(bad);
    (w, r)
}

fn nan_correction(disabled: u32) -> (Watch, TestRunner) {
    let mut bad = [[0.0; 6]; MAX_ARMS];
    bad[0][0] = f64::NAN;
    bad[1][5] = f64::INFINITY;
    let (mut w, mut r) = servo_then_bad_correction(disabled, bad);
    // Up to the next correction (every 16 cycles): the NaN one.
    run_cycles(&mut r, 16, |r| w.see(r));
    (w, r)
}

#[test]
fn safety_nan_correction_is_rejected() {
    let finite_targets = |r: &TestRunner| {
        (0..MAX_ARMS).all(|a| {
            r.controller
                .laws()
                .cnn
                .target(a)
                .is_some_and(|t| t.iter().all(|v| v.is_finite()))
        })
    };
    let (mut w, mut r) = nan_correction(0);
    assert!(w.bits & safety::NON_FINITE_REJECTED != 0);
    assert_eq!(r.controller.corrections_rejected(), 1);
    assert!(finite_targets(&r));
    run_cycles(&mut r, 6_500, |r| w.see(r));
    w.assert_within_limits();
    for a in 0..MAX_ARMS {
        assert!(
            pose_err(&r, a).0 < 0.05,
            "kept servoing on the good corrections"
        );
    }
    let (_, r) = nan_correction(safety::NON_FINITE_REJECTED);
    assert!(!finite_targets(&r), "without the stage a NaN reaches r*");
}

fn outside_box(disabled: u32) -> TestRunner {
    let mut r = runner(default_params(), [Z, Z], [Z, Z]);
    r.controller.disabled_stages = disabled;
    // The perception claims the goal is 40 mm and 20 deg away.
    r.hook.goal =
        [0, 1].map(|a| coord_add(&reference::POSES[a].to_array(), &mm_deg(40.0, -40.0, 20.0)));
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    run_cycles(&mut r, 6_000, |r| w.see(r));
    w.assert_within_limits();
    if disabled == 0 {
        assert!(w.bits & safety::TARGET_CLAMPED != 0);
    }
    r
}

#[test]
fn safety_correction_outside_the_box_is_clamped() {
    let inside = |r: &TestRunner| {
        (0..MAX_ARMS).all(|a| {
            let d = coord_delta(&reference::POSES[a].to_array(), &r.controller.pose(a));
            d[0].abs() <= 0.005 + 1e-6
                && d[1].abs() <= 0.005 + 1e-6
                && d[5].abs() <= 5f64.to_radians() + 1e-6
        })
    };
    let r = outside_box(0);
    assert!(inside(&r), "arms stay in the box");
    // Pushed to the box's corner.
    let d = coord_delta(&reference::POSES[0].to_array(), &r.controller.pose(0));
    assert!(
        (d[0] - 0.005).abs() < 5e-5 && (d[1] + 0.005).abs() < 5e-5,
        "{d:?}"
    );
    assert!(
        !inside(&outside_box(safety::TARGET_CLAMPED)),
        "without the stage the arms leave the box"
    );
}

/// The mean target (shipped `gains.cnn_target`) after one correction 1 m and 90 deg away among
/// perfect ones: the final pose error of arm 0, mm and deg.
fn one_wild_correction(disabled: u32) -> (f64, f64) {
    let wild = [[1.0, 0.0, 0.0, 0.0, 0.0, PI / 2.0]; MAX_ARMS];
    let (mut w, mut r) = servo_then_bad_correction(disabled, wild);
    run_cycles(&mut r, 6_000, |r| w.see(r));
    w.assert_within_limits();
    if disabled == 0 {
        assert!(
            w.bits & safety::TARGET_CLAMPED != 0,
            "the clamp is reported"
        );
    }
    pose_err(&r, 0)
}

#[test]
fn safety_one_wild_correction_does_not_poison_the_mean_target() {
    // About 400 corrections: clamped to the box edge first, the wild one shifts the mean by
    // (5 mm - 2 mm) / 400; unclamped, by 1 m / 400.
    let (mm, deg) = one_wild_correction(0);
    assert!(mm < 0.05 && deg < 0.05, "{mm} mm, {deg} deg from the goal");
    let (mm, _) = one_wild_correction(safety::TARGET_CLAMPED);
    assert!(
        mm > 1.0,
        "without the stage the mean keeps the wild estimate: {mm} mm"
    );
}

fn slow_params() -> Params {
    params_with(|t| {
        t.replace(
            "joint_velocity_rad_s = [1.0, 1.0, 1.0, 1.5, 1.5, 2.0]",
            "joint_velocity_rad_s = [0.004, 0.004, 0.004, 0.004, 0.004, 0.004]",
        )
        .replace("lambda = 1.0", "lambda = 5.0")
    })
}

/// Largest distance of arm 0's path from the straight line start -> goal, m.
fn path_deviation(disabled: u32) -> (f64, Watch) {
    let start = mm_deg(-4.0, -4.0, 0.0);
    let goal = mm_deg(4.0, 2.0, 0.0);
    let mut r = runner(slow_params(), [start, start], [goal, goal]);
    r.controller.disabled_stages = disabled;
    let s = coord_add(&reference::POSES[0].to_array(), &start);
    let g = r.hook.goal[0];
    let dir = [g[0] - s[0], g[1] - s[1]];
    let n = (dir[0] * dir[0] + dir[1] * dir[1]).sqrt();
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    let mut dev = 0.0f64;
    run_cycles(&mut r, 8_000, |r| {
        w.see(r);
        let p = r.controller.pose(0);
        let v = [p[0] - s[0], p[1] - s[1]];
        dev = dev.max((v[0] * dir[1] - v[1] * dir[0]).abs() / n);
    });
    (dev, w)
}

#[test]
fn safety_velocity_over_the_limit_is_scaled_keeping_the_direction() {
    let (dev, w) = path_deviation(0);
    w.assert_within_limits();
    assert!(w.bits & safety::VELOCITY_SCALED != 0);
    assert!(w.max_ratio > 0.99, "the limit was reached");
    assert!(dev < 1e-4, "straight path: {} mm off", dev * 1e3);
    // Without the uniform scale the final per-joint clamp still bounds the speed, but bends
    // the path.
    let (dev_off, _) = path_deviation(safety::VELOCITY_SCALED);
    assert!(
        dev_off > 3.0 * dev.max(1e-5),
        "{} mm vs {} mm",
        dev_off * 1e3,
        dev * 1e3
    );
}

fn step_correction(disabled: u32) -> Watch {
    // Arms at rest, then a 5 mm step: the law asks for 5 mm/s at once.
    let mut p = default_params();
    p.lambda = 10.0;
    let mut r = runner(p, [Z, Z], [mm_deg(5.0, 0.0, 0.0), mm_deg(0.0, -5.0, 0.0)]);
    r.controller.disabled_stages = disabled;
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    run_cycles(&mut r, 2_000, |r| w.see(r));
    w
}

#[test]
fn safety_acceleration_and_jerk_are_limited() {
    let w = step_correction(0);
    w.assert_within_limits();
    assert!(w.bits & safety::ACCEL_LIMITED != 0 || w.bits & safety::JERK_LIMITED != 0);
    assert!(
        w.max_acc <= 1.0 + 1e-9,
        "acceleration at {:.2} of its limit",
        w.max_acc
    );
    let off = step_correction(safety::ACCEL_LIMITED);
    assert!(
        off.max_acc > 1.0,
        "without the stage: {:.2} of the limit",
        off.max_acc
    );
}

fn near_limit(disabled: u32) -> (f64, f64, TestRunner) {
    // J1 of arm A gets an upper limit 1.5 deg above its start; the correction needs +0.8 deg.
    let q0 = q_at(0, &Z);
    let hi = q0[0].to_degrees() + 1.5;
    let text_edit = move |t: String| {
        t.replacen(
            "model = \"vs068\"\n",
            &format!(
                "model = \"vs068\"\njoint_limits_deg = [[-170.0, {hi}], [-100.0, 135.0], [-120.0, 152.0], [-270.0, 270.0], [-120.0, 120.0], [-360.0, 360.0]]\n"
            ),
            1,
        )
        .replace("joint_margin_deg = 2.0", "joint_margin_deg = 1.0")
    };
    let p = params_with(text_edit);
    let mut r = runner(p, [Z, Z], [mm_deg(-5.0, -5.0, 0.0), Z]);
    r.controller.disabled_stages = disabled;
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    let mut q_max = f64::NEG_INFINITY;
    run_cycles(&mut r, 5_000, |r| {
        w.see(r);
        q_max = q_max.max(r.cell.cell.bus().q[0][0]);
    });
    w.assert_within_limits();
    if disabled == 0 {
        assert!(w.bits & safety::JOINT_LIMIT_HALT != 0);
    }
    (q_max, hi.to_radians(), r)
}

#[test]
fn safety_joint_near_its_limit_halts_before_it() {
    let (q_max, hi, r) = near_limit(0);
    assert!(
        q_max <= hi - 1f64.to_radians() + 1e-4,
        "J1 reached {q_max}, limit {hi}"
    );
    assert_eq!(r.controller.fault_bits(), 0);
    // Without the guard only the final one-cycle clamp stops the joint: it reaches the hard
    // limit itself.
    let (q_max_off, hi, _) = near_limit(safety::JOINT_LIMIT_HALT | safety::ACCEL_LIMITED);
    assert!(
        q_max_off > hi - 1f64.to_radians() + 1e-4,
        "{q_max_off} vs {hi}"
    );
}

fn force_over_limit(disabled: u32) -> (Watch, TestRunner) {
    let goal = mm_deg(5.0, 5.0, 5.0);
    let mut r = runner(
        default_params(),
        [mm_deg(-5.0, -5.0, -5.0), Z],
        [goal, goal],
    );
    r.controller.disabled_stages = disabled;
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    run_cycles(&mut r, 1_000, |r| w.see(r));
    r.cell.cell.bus_mut().wrench[0].force_n = [0.0, 0.0, -75.0];
    run_cycles(&mut r, 1_000, |r| w.see(r));
    (w, r)
}

#[test]
fn safety_force_over_its_limit_faults_and_stops_smoothly() {
    let (w, r) = force_over_limit(0);
    w.assert_within_limits();
    assert!(
        w.max_acc <= 1.0 + 1e-9,
        "smooth stop: {:.2} of the acceleration limit",
        w.max_acc
    );
    assert_eq!(r.controller.mode(), ControllerMode::Fault);
    assert!(r.controller.fault_bits() & fault::FORCE_LIMIT != 0);
    let log = r.controller.fault_log().entries();
    assert_eq!(log[0].cause, fault::FORCE_LIMIT);
    assert_eq!(log[0].arm, 0);
    assert!((log[0].value - 75.0).abs() < 1e-9);
    assert!(
        r.cell.cell.bus().qd.iter().flatten().all(|v| *v == 0.0),
        "arms at rest"
    );
    // Reset needs the load gone; with it gone the controller goes back to idle.
    let (_, mut r2) = (0, r);
    r2.cell.cell.bus_mut().wrench[0].force_n = [0.0; 3];
    let reply = r2
        .controller
        .handle_command(&command(CommandKind::Reset, ServoLaw::Cnn));
    assert_eq!(reply.accepted, 1);
    run_cycles(&mut r2, 10, |_| {});
    assert_eq!(r2.controller.mode(), ControllerMode::Idle);
    let (_, r) = force_over_limit(safety::FORCE_LIMIT);
    assert_ne!(
        r.controller.mode(),
        ControllerMode::Fault,
        "without the stage nothing stops"
    );
}

fn stale(disabled: u32) -> (Watch, TestRunner, bool) {
    let start = mm_deg(-5.0, -5.0, -5.0);
    let goal = mm_deg(5.0, 5.0, 5.0);
    let mut r = runner(default_params(), [start, start], [goal, goal]);
    r.controller.disabled_stages = disabled;
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    run_cycles(&mut r, 300, |r| w.see(r));
    // Perception goes silent for 1 s: after 100 ms (+ latency) the arms halt.
    r.hook.enabled = false;
    run_cycles(&mut r, 1_000, |r| w.see(r));
    let halted = r
        .cell
        .cell
        .bus()
        .qd
        .iter()
        .flatten()
        .all(|v| v.abs() < 1e-6);
    (w, r, halted)
}

#[test]
fn safety_stale_correction_halts_smoothly_and_fresh_resumes() {
    let (mut w, mut r, halted) = stale(0);
    assert!(halted, "arms at rest after a stale correction");
    assert_eq!(r.controller.mode(), ControllerMode::Holding);
    assert_eq!(r.controller.hold_reason(), HoldReason::Stale);
    assert!(w.bits & safety::STALE_CORRECTION != 0);
    assert!(w.max_acc <= 1.0 + 1e-9, "smooth halt");
    r.hook.enabled = true;
    run_cycles(&mut r, 8_000, |r| w.see(r));
    w.assert_within_limits();
    assert_eq!(r.controller.mode(), ControllerMode::Servoing, "resumed");
    for a in 0..MAX_ARMS {
        assert!(pose_err(&r, a).0 < 0.05);
    }
    let (_, _, halted_off) = stale(safety::STALE_CORRECTION);
    assert!(
        !halted_off,
        "without the stage the arms keep moving on an old correction"
    );
}

fn overruns(disabled_overrun_fault: bool) -> (Watch, TestRunner) {
    let goal = mm_deg(5.0, 5.0, 5.0);
    let mut p = default_params();
    if disabled_overrun_fault {
        p.max_consecutive_overruns = u32::MAX;
    }
    let mut r = runner(p, [mm_deg(-5.0, -5.0, -5.0), Z], [goal, goal]);
    arm_and_servo(&mut r, ServoLaw::Cnn, None);
    let mut w = Watch::new();
    run_cycles(&mut r, 1_000, |r| w.see(r));
    // Every cycle now takes 1.5 periods.
    r.clock.compute_ns = 1_500_000;
    run_cycles(&mut r, 1_000, |r| w.see(r));
    (w, r)
}

#[test]
fn safety_consecutive_overruns_stop_the_arms() {
    let (w, r) = overruns(false);
    w.assert_within_limits();
    assert_eq!(r.controller.mode(), ControllerMode::Fault);
    assert!(r.controller.fault_bits() & fault::OVERRUNS != 0);
    assert!(r.stats.overruns >= 10);
    assert_eq!(r.controller.fault_log().entries()[0].value, 10.0);
    assert!(
        r.cell.cell.bus().qd.iter().flatten().all(|v| *v == 0.0),
        "arms at rest"
    );
    let (_, r) = overruns(true);
    assert_ne!(r.controller.mode(), ControllerMode::Fault);
}

#[test]
fn singularity_scaling_decelerates_toward_and_frees_away() {
    use crate::kinematics::{SvdWarmStart, condition_number, condition_scale};
    let p = default_params();
    let model = hal::kinematics::ArmModel::vs068();
    // Wrist pitch toward zero approaches the J4/J6 alignment.
    let mut q = q_at(0, &Z);
    let c0 = condition_number(&model.jacobian(&q), p.char_length_m, &SvdWarmStart::new())
        .expect("finite");
    assert!(c0 < p.cond_decel, "reference pose well conditioned ({c0})");
    let mut seen_decel = false;
    while q[4] > 0.0 {
        q[4] -= 0.001;
        let c = condition_number(&model.jacobian(&q), p.char_length_m, &SvdWarmStart::new())
            .expect("finite");
        let s = condition_scale(c, p.cond_decel, p.cond_halt);
        seen_decel |= s > 0.0 && s < 1.0;
        if s == 0.0 {
            break;
        }
    }
    assert!(
        seen_decel && q[4] > 0.0,
        "decelerate zone before halt at q5 = {}",
        q[4]
    );
}

// ---- state machine ----

#[test]
fn state_machine_follows_the_operator() {
    let mut r = runner(default_params(), [Z, Z], [Z, Z]);
    let c = |k| command(k, ServoLaw::Cnn);
    let ctl = |r: &mut TestRunner, k| r.controller.handle_command(&c(k));
    assert_eq!(
        ctl(&mut r, CommandKind::Servo).accepted,
        0,
        "servo from idle"
    );
    assert_eq!(
        ctl(&mut r, CommandKind::Reset).accepted,
        0,
        "reset without fault"
    );
    assert_eq!(ctl(&mut r, CommandKind::Ping).accepted, 1);
    assert_eq!(
        ctl(&mut r, CommandKind::CaptureTarget).accepted,
        0,
        "perception's command"
    );
    let mut bad = c(CommandKind::Arm);
    bad.schema_version += 1;
    assert_eq!(
        r.controller.handle_command(&bad).reason,
        RejectReason::SchemaMismatch as u32
    );
    let mut unknown = c(CommandKind::Arm);
    unknown.kind = 99;
    assert_eq!(
        r.controller.handle_command(&unknown).reason,
        RejectReason::UnknownCode as u32
    );
    run_cycles(&mut r, 3, |_| {});
    assert_eq!(
        ctl(&mut r, CommandKind::Arm).mode,
        ControllerMode::Enabled as u8
    );
    // Servo before the drives report enabled: not ready.
    assert_eq!(
        ctl(&mut r, CommandKind::Servo).reason,
        RejectReason::NotReady as u32
    );
    run_cycles(&mut r, 10, |_| {});
    assert!(
        r.cell
            .cell
            .inputs()
            .drives
            .iter()
            .flatten()
            .all(|d| d.statusword & 0x6F == 0x27)
    );
    let reply = ctl(&mut r, CommandKind::Servo);
    assert_eq!(reply.accepted, 1);
    run_cycles(&mut r, 300, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Servoing);
    assert_eq!(
        ctl(&mut r, CommandKind::Disarm).accepted,
        0,
        "disarm while servoing"
    );
    assert_eq!(
        ctl(&mut r, CommandKind::Stop).mode,
        ControllerMode::Holding as u8
    );
    run_cycles(&mut r, 300, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Holding);
    assert_eq!(r.controller.hold_reason(), HoldReason::Operator);
    assert_eq!(
        ctl(&mut r, CommandKind::Servo).mode,
        ControllerMode::Servoing as u8
    );
    assert_eq!(ctl(&mut r, CommandKind::Stop).accepted, 1);
    assert_eq!(
        ctl(&mut r, CommandKind::Disarm).mode,
        ControllerMode::Idle as u8
    );
    run_cycles(&mut r, 5, |_| {});
    assert!(
        r.cell
            .cell
            .inputs()
            .drives
            .iter()
            .flatten()
            .all(|d| d.statusword & 0x4F == 0x40)
    );
    // Shutdown: rest, disable, done.
    assert_eq!(ctl(&mut r, CommandKind::Arm).accepted, 1);
    run_cycles(&mut r, 10, |_| {});
    assert_eq!(ctl(&mut r, CommandKind::Shutdown).accepted, 1);
    run_cycles(&mut r, 5, |_| {});
    assert!(r.controller.outputs().shutdown_complete);
    assert_eq!(
        ctl(&mut r, CommandKind::Arm).accepted,
        0,
        "nothing after shutdown"
    );
}

#[test]
fn a_drive_that_never_enables_faults() {
    let mut p = default_params();
    // Enabling walks three CiA 402 transitions, one per cycle: a timeout of less than one
    // cycle is a drive that does not come up in time.
    p.enable_timeout_ns = p.period_ns / 2;
    let mut r = runner(p, [Z, Z], [Z, Z]);
    run_cycles(&mut r, 2, |_| {});
    let arm = command(CommandKind::Arm, ServoLaw::Cnn);
    assert_eq!(r.controller.handle_command(&arm).accepted, 1);
    run_cycles(&mut r, 10, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Fault);
    assert!(r.controller.fault_bits() & fault::DRIVE_FAULT != 0);
}

#[test]
fn drives_found_faulted_in_idle_refuse_arm_until_a_reset_clears_them() {
    let mut r = runner(default_params(), [Z, Z], [Z, Z]);
    // Joint 3 of arm B latched a fault before this controller came up (its predecessor's
    // watchdog tripped).
    let dev = &mut r.cell.cell.bus_mut().devices[1][3];
    dev.raise_fault(0x8130);
    dev.finish_fault_reaction();
    run_cycles(&mut r, 2, |_| {});
    // Idle and unpowered, a faulted drive is not the controller's fault: it stays idle...
    assert_eq!(
        r.controller.mode(),
        ControllerMode::Idle,
        "drive fault seen in idle"
    );
    assert_eq!(r.controller.fault_bits(), 0);
    // ...and refuses to arm it, without faulting.
    let arm = command(CommandKind::Arm, ServoLaw::Cnn);
    let reply = r.controller.handle_command(&arm);
    assert_eq!(
        (reply.accepted, reply.reason),
        (0, RejectReason::NotReady as u32)
    );
    run_cycles(&mut r, 5, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Idle);
    // Reset is accepted in idle while a drive reports Fault; the drive leaves Fault once the
    // fault-reset edge reached it, and only then does Arm go through.
    let reset = command(CommandKind::Reset, ServoLaw::Cnn);
    assert_eq!(r.controller.handle_command(&reset).accepted, 1);
    assert_eq!(r.controller.mode(), ControllerMode::Idle);
    run_cycles(&mut r, 5, |_| {});
    assert_ne!(
        r.cell.cell.bus().devices[1][3].state(),
        hal::cia402::State::Fault
    );
    assert_eq!(r.controller.handle_command(&arm).accepted, 1);
    run_cycles(&mut r, 10, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Enabled);
    assert_eq!(r.controller.fault_bits(), 0);
    // Without a faulted drive, Reset in idle has nothing to clear.
    assert_eq!(
        r.controller
            .handle_command(&command(CommandKind::Disarm, ServoLaw::Cnn))
            .accepted,
        1
    );
    run_cycles(&mut r, 2, |_| {});
    let reply = r.controller.handle_command(&reset);
    assert_eq!(
        (reply.accepted, reply.reason),
        (0, RejectReason::WrongMode as u32)
    );
}

#[test]
fn the_cnn_law_waits_for_both_force_torque_sensors_to_deliver() {
    let mut r = runner(default_params(), [Z, Z], [Z, Z]);
    // Arm B's sensor never sends a sample (on CAN: it does not answer).
    r.cell.cell.bus_mut().ft_live[1] = false;
    let arm = command(CommandKind::Arm, ServoLaw::Cnn);
    assert_eq!(r.controller.handle_command(&arm).accepted, 1);
    run_cycles(&mut r, 10, |_| {});
    let servo = command(CommandKind::Servo, ServoLaw::Cnn);
    let reply = r.controller.handle_command(&servo);
    assert_eq!(
        (reply.accepted, reply.reason),
        (0, RejectReason::NotReady as u32),
        "the network must not servo on a wrench it never received"
    );
    // PBVS does not read the wrench: it may run.
    let pbvs = command(CommandKind::Servo, ServoLaw::Pbvs);
    assert_eq!(r.controller.handle_command(&pbvs).accepted, 1);
    assert_eq!(
        r.controller
            .handle_command(&command(CommandKind::Stop, ServoLaw::Pbvs))
            .accepted,
        1
    );
    // Once it delivers, the network may servo.
    r.cell.cell.bus_mut().ft_live[1] = true;
    run_cycles(&mut r, 3, |_| {});
    assert_eq!(r.controller.handle_command(&servo).accepted, 1);
}

#[test]
fn arm_right_after_a_reset_waits_for_the_drives_to_leave_fault() {
    let mut r = runner(default_params(), [Z, Z], [Z, Z]);
    let arm = command(CommandKind::Arm, ServoLaw::Cnn);
    assert_eq!(r.controller.handle_command(&arm).accepted, 1);
    run_cycles(&mut r, 10, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Enabled);
    // A drive faults while powered: a fault of the controller's.
    let dev = &mut r.cell.cell.bus_mut().devices[0][1];
    dev.raise_fault(0x7500);
    dev.finish_fault_reaction();
    run_cycles(&mut r, 5, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Fault);
    // Reset and Arm back to back, before the reset edge went out: Arm is refused, not
    // accepted into a second fault.
    let reset = command(CommandKind::Reset, ServoLaw::Cnn);
    assert_eq!(r.controller.handle_command(&reset).accepted, 1);
    assert_eq!(r.controller.mode(), ControllerMode::Idle);
    let reply = r.controller.handle_command(&arm);
    assert_eq!(
        (reply.accepted, reply.reason),
        (0, RejectReason::NotReady as u32)
    );
    let mut accepted = false;
    for _ in 0..20 {
        run_cycles(&mut r, 1, |_| {});
        if r.controller.handle_command(&arm).accepted == 1 {
            accepted = true;
            break;
        }
    }
    assert!(accepted, "Arm was never accepted after the reset");
    run_cycles(&mut r, 10, |_| {});
    assert_eq!(r.controller.mode(), ControllerMode::Enabled);
    assert_eq!(r.controller.fault_bits(), 0);
}

// ---- PBVS and IBVS ----

#[test]
fn pbvs_stages_reach_the_goal_with_their_own_gains() {
    let p = params_with(|t| {
        t.replace(
            "active_axes = [\"x\", \"y\", \"rz\"]",
            "active_axes = [\"x\", \"y\", \"z\", \"rx\", \"ry\", \"rz\"]",
        )
        .replace(
            "x_mm = 5.0\ny_mm = 5.0\nz_mm = 0.0\nrx_deg = 0.0\nry_deg = 0.0\nrz_deg = 5.0",
            "x_mm = 40.0\ny_mm = 40.0\nz_mm = 40.0\nrx_deg = 5.0\nry_deg = 5.0\nrz_deg = 5.0",
        )
        .replacen(
            "tolerance_mm = 1.0\ntolerance_deg = 1.0\noffset_mm = [0.0, 0.0, 0.0]",
            "tolerance_mm = 3.0\ntolerance_deg = 1.0\noffset_mm = [0.0, 0.0, 30.0]",
            1,
        )
    });
    let mut r = runner(p, [Z, Z], [Z, Z]);
    r.hook.enabled = false;
    let goal = [0, 1].map(|a| {
        Pose::from_array(coord_add(
            &reference::POSES[a].to_array(),
            &[0.02, -0.01, 0.0, 0.0, 0.0, 0.03],
        ))
    });
    arm_and_servo(&mut r, ServoLaw::Pbvs, Some(goal));
    let mut stages = Vec::new();
    let mut max_z = f64::NEG_INFINITY;
    let mut w = Watch::new();
    run_cycles(&mut r, 30_000, |r| {
        w.see(r);
        let s = r.controller.laws().pbvs.stage(0);
        if stages.last() != Some(&s) {
            stages.push(s);
        }
        max_z = max_z.max(r.controller.pose(0)[2]);
    });
    w.assert_within_limits();
    assert_eq!(stages, vec![0, 1], "pre-position, then the goal");
    assert!(
        max_z > reference::POSES[0].pos_m[2] + 0.025,
        "went through the 30 mm pre-position"
    );
    for a in 0..MAX_ARMS {
        assert!(r.controller.laws().pbvs.settled(a));
        let d = coord_delta(&goal[a].to_array(), &r.controller.pose(a));
        let pos = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        assert!(pos < 0.02e-3 + 1e-9, "arm {a} {} mm", pos * 1e3);
    }
    assert_eq!(r.controller.mode(), ControllerMode::Servoing);
}

#[test]
fn ibvs_converges_on_a_point_feature() {
    let p = params_with(|t| t.replace("kp = [0.04, 0.04]", "kp = [1.5, 1.0]"));
    let mut r = runner(p, [mm_deg(-4.0, 3.0, 0.0), mm_deg(3.0, 3.0, 0.0)], [Z, Z]);
    r.hook.enabled = false;
    let goal_off = mm_deg(3.0, -2.0, 0.0);
    let goal =
        [0, 1].map(|a| Pose::from_array(coord_add(&reference::POSES[a].to_array(), &goal_off)));
    // Features: the true flange origin projected through the configured camera.
    let feed = |r: &mut TestRunner| {
        let mut pts = [[0.0; 2]; MAX_ARMS];
        for a in 0..MAX_ARMS {
            let q = r.cell.cell.bus().q[a];
            let pos = r.controller.model(a).pose(&q).pos_m;
            pts[a] = crate::laws::project_from_base(
                &r.controller.params().camera,
                r.controller.camera_from_base(a),
                &pos,
            )
            .expect("visible");
        }
        pts
    };
    let reply = r
        .controller
        .handle_command(&command(CommandKind::Arm, ServoLaw::Ibvs));
    assert_eq!(reply.accepted, 1);
    run_cycles(&mut r, 10, |_| {});
    let mut cmd = command(CommandKind::Servo, ServoLaw::Ibvs);
    cmd.goal = goal;
    assert_eq!(r.controller.handle_command(&cmd).accepted, 1);
    let desired = [
        r.controller.laws().ibvs.desired(0).expect("set"),
        r.controller.laws().ibvs.desired(1).expect("set"),
    ];
    let mut w = Watch::new();
    let mut last = [f64::INFINITY; MAX_ARMS];
    for i in 0..8_000u64 {
        let pts = feed(&mut r);
        for a in 0..MAX_ARMS {
            let e =
                ((pts[a][0] - desired[a][0]).powi(2) + (pts[a][1] - desired[a][1]).powi(2)).sqrt();
            if i > 100 {
                assert!(
                    e <= last[a] + 1e-6,
                    "feature error grows: {e} after {}",
                    last[a]
                );
            }
            last[a] = e;
        }
        r.hook.features = Some(crate::controller::FeatureObservation {
            stamp_ns: r.clock.now_ns,
            points_px: pts,
            found: [true; MAX_ARMS],
        });
        run_cycles(&mut r, 1, |r| w.see(r));
    }
    w.assert_within_limits();
    for a in 0..MAX_ARMS {
        assert!(last[a] < 0.06, "arm {a}: {} px", last[a]);
        let d = coord_delta(&goal[a].to_array(), &r.controller.pose(a));
        assert!(
            (d[0] * d[0] + d[1] * d[1]).sqrt() < 0.1e-3,
            "arm {a}: {d:?}"
        );
    }
    let _ = (PI, axis::PAPER);
}

// ---- loop timing ----

#[test]
fn overruns_are_counted_and_skipped_not_caught_up() {
    let mut r = runner(default_params(), [Z, Z], [Z, Z]);
    r.clock.wake_delay_ns = 20_000;
    let stop = std::sync::atomic::AtomicBool::new(false);
    let limits = crate::runner::RunLimits {
        max_cycles: 100,
        ..Default::default()
    };
    r.run(&limits, &stop);
    assert_eq!(r.stats.overruns, 0);
    let s = r.stats.wake_latency.summary();
    assert!((19_000..=21_000).contains(&s.p50_ns), "{s:?}");
    // Each cycle now takes 2.5 periods: two deadlines are missed and skipped every cycle.
    r.clock.compute_ns = 2_500_000;
    let t0 = r.clock.now_ns;
    let limits = crate::runner::RunLimits {
        max_cycles: 5,
        ..Default::default()
    };
    r.run(&limits, &stop);
    assert_eq!(r.stats.overruns, 10);
    assert_eq!(r.stats.consecutive_overruns, 5);
    let elapsed = r.clock.now_ns - t0;
    assert!(
        elapsed >= 14_000_000,
        "5 cycles took {elapsed} ns: no burst"
    );
    let compute = r.stats.compute.summary();
    assert!(compute.max_ns >= 2_500_000);
}

#[test]
fn the_exit_summary_has_the_contract_keys() {
    let mut r = runner(default_params(), [Z, Z], [Z, Z]);
    run_cycles(&mut r, 20, |_| {});
    r.cell.cell.bus_mut().wrench[1].torque_nm = [0.0, 0.0, 9.0];
    run_cycles(&mut r, 2, |_| {});
    let json = r.summary().to_json().expect("serialises");
    let v: serde_json::Value = serde_json::from_str(&json).expect("valid JSON");
    for k in [
        "cycles",
        "overruns",
        "faults",
        "wake_latency_us",
        "compute_us",
    ] {
        assert!(v.get(k).is_some(), "{k} missing in {json}");
    }
    for k in ["p50", "p99", "p999", "max"] {
        assert!(v["wake_latency_us"].get(k).is_some() && v["compute_us"].get(k).is_some());
    }
    assert_eq!(v["cycles"], 22);
    assert_eq!(v["faults"][0]["cause"], "force_limit");
    assert_eq!(v["faults"][0]["arm"], 1);
    assert!(r.summary().to_text().contains("force_limit"));
}

#[test]
fn a_one_arm_cell_servos_arm_a_alone_and_refuses_the_cnn_law() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/sim-one-arm.toml"
    ))
    .expect("config/sim-one-arm.toml");
    let p = crate::config::Config::parse(&text, "config/sim-one-arm.toml")
        .expect("valid")
        .params();
    assert_eq!(p.arm_count, 1);
    let mut r = runner(p, [Z, mm_deg(1.0, 1.0, 0.0)], [Z, Z]);
    let q_b = r.cell.cell.bus().q[1];
    // The CNN law is refused before anything else is looked at, in idle as when armed.
    let refuses_cnn = |r: &mut TestRunner| {
        let cnn = r
            .controller
            .handle_command(&command(CommandKind::Servo, ServoLaw::Cnn));
        assert_eq!(
            (cnn.accepted, cnn.reason),
            (0, RejectReason::Unsupported as u32)
        );
    };
    refuses_cnn(&mut r);
    let goal = [
        Pose::from_array(coord_add(
            &reference::POSES[0].to_array(),
            &mm_deg(3.0, -2.0, 1.0),
        )),
        Pose::default(),
    ];
    arm_and_servo(&mut r, ServoLaw::Pbvs, Some(goal));
    refuses_cnn(&mut r);
    let mut w = Watch::new();
    run_cycles(&mut r, 12_000, |r| w.see(r));
    w.assert_within_limits();
    assert!(r.controller.laws().pbvs.settled(0), "PBVS did not settle");
    let d = coord_delta(&goal[0].to_array(), &r.controller.pose(0));
    assert!(
        d[0].hypot(d[1]) < 0.03e-3 && d[5].abs() < 0.03f64.to_radians(),
        "{d:?}"
    );
    // Arm B's slot: never commanded, never moved, nothing published for it.
    let out = r.cell.cell.outputs();
    assert_eq!(out.arm_count, 1);
    assert!(out.drives[1].iter().all(|d| d.controlword == 0));
    assert_eq!(r.cell.cell.bus().q[1], q_b);
    let state = r.controller.outputs().state;
    assert_eq!(state.arm_count, 1);
    assert_eq!(state.arms[1], ipc_types::ArmState::default());
    assert_eq!(r.controller.fault_bits(), 0);
}
