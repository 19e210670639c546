//! A one-arm cell on the real processes (`config/sim-one-arm.toml`, `sim-world --arms 1`):
//! the operator's tool arms it and servos arm A with PBVS (seed 002) and then IBVS (seed 003,
//! on perception's image feature of the one disc in the frames) to goals near its reference;
//! the CNN law, whose model estimates two arms, is refused with its reason; arm B's slots of
//! every message stay empty.

mod common;

use common::cell::{Seat, fast_ibvs_config, offset, planar_mm, start_cell};
use common::{ctl, text, unique_prefix};
use ipc_types::{ControllerMode, Pose};
use std::time::{Duration, Instant};

const UP: Duration = Duration::from_secs(30);

/// `ctl ARGS` must succeed (retried while the controller is not ready yet, up to `UP`).
fn ctl_ok(prefix: &str, args: &[&str]) {
    let end = Instant::now() + UP;
    loop {
        let o = ctl(prefix, args);
        if o.status.success() {
            return;
        }
        assert!(
            Instant::now() < end && text(&o).contains("not ready"),
            "vservo ctl {args:?}: {}",
            text(&o)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `p` moved by (dx, dy) mm, as `ctl`'s goal argument: x,y,z mm then rx,ry,rz deg.
fn goal_arg(p: &Pose, dx_mm: f64, dy_mm: f64) -> (Pose, String) {
    let g = offset(p, dx_mm, dy_mm);
    let v = [
        g.pos_m[0] * 1e3,
        g.pos_m[1] * 1e3,
        g.pos_m[2] * 1e3,
        g.rot_rad[0].to_degrees(),
        g.rot_rad[1].to_degrees(),
        g.rot_rad[2].to_degrees(),
    ];
    let s = v.map(|x| format!("{x:.9}")).join(",");
    (g, s)
}

/// Waits until arm A's true flange is within `tol_mm` of `goal`; the time it took.
fn converge(seat: &mut Seat, goal: &Pose, tol_mm: f64, within: Duration) -> Option<f64> {
    let t0 = Instant::now();
    seat.wait(within, |s| {
        s.truth
            .is_some_and(|t| planar_mm(&t.flange_pose_base[0], goal) < tol_mm)
    })
    .then(|| t0.elapsed().as_secs_f64())
}

#[test]
fn a_one_arm_cell_servos_with_pbvs_and_ibvs_and_refuses_the_cnn_law() {
    // Seed 003's IBVS gain (0.04 /s, the shipped one) is a 25-s time constant; 1 /s here.
    let config = fast_ibvs_config(include_str!("../config/sim-one-arm.toml"), "one_arm");
    let prefix = unique_prefix("one_arm");
    let mut seat = Seat::open(&prefix);
    // No model: perception publishes the features alone.
    let _cell = start_cell(
        &mut seat,
        &prefix,
        &["--seed", "4", "--arms", "1"],
        &config.to_string_lossy(),
        &[],
        UP,
    );
    let _ = std::fs::remove_file(&config);
    assert_eq!(seat.state.expect("state").arm_count, 1);

    // The CNN law does not run here, in any mode, and the operator is told why.
    let o = ctl(&prefix, &["servo", "--law", "cnn"]);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("estimates 2 arms from one image")
            && text(&o).contains("servo it with pbvs or ibvs"),
        "{}",
        text(&o)
    );

    ctl_ok(&prefix, &["arm"]);
    assert!(seat.wait(UP, |s| s.mode() == Some(ControllerMode::Enabled)));
    let status = ctl(&prefix, &["status", "--json"]);
    assert!(status.status.success(), "{}", text(&status));
    let report: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status --json");
    assert_eq!(report["drives"], serde_json::json!(["enabled"]), "{report}");
    // Let the pressed cloth settle.
    std::thread::sleep(Duration::from_millis(500));
    seat.poll();
    let start = seat.truth.expect("truth").flange_pose_base[0];

    // PBVS: a goal for arm A alone; a goal for an arm the cell lacks is refused.
    let (goal, arg) = goal_arg(&start, 3.0, -2.0);
    let o = ctl(
        &prefix,
        &["servo", "--law", "pbvs", "--goal-a", &arg, "--goal-b", &arg],
    );
    assert!(
        !o.status.success() && text(&o).contains("this cell has one arm"),
        "{}",
        text(&o)
    );
    ctl_ok(&prefix, &["servo", "--law", "pbvs", "--goal-a", &arg]);
    let pbvs_s = converge(&mut seat, &goal, 0.05, Duration::from_secs(20));
    let t = seat.truth.expect("truth").flange_pose_base[0];
    assert!(
        pbvs_s.is_some(),
        "PBVS: arm A is {:.3} mm from its goal (started {:.3} mm away)",
        planar_mm(&t, &goal),
        planar_mm(&start, &goal)
    );
    ctl_ok(&prefix, &["stop"]);
    assert!(seat.wait(UP, |s| s.mode() == Some(ControllerMode::Holding)));

    // IBVS from there, on perception's feature of arm A's disc.
    seat.poll();
    let from = seat.truth.expect("truth").flange_pose_base[0];
    let (goal, arg) = goal_arg(&from, -2.5, 3.0);
    ctl_ok(&prefix, &["servo", "--law", "ibvs", "--goal-a", &arg]);
    let ibvs_s = converge(&mut seat, &goal, 0.1, Duration::from_secs(20));
    let t = seat.truth.expect("truth").flange_pose_base[0];
    assert!(
        ibvs_s.is_some(),
        "IBVS: arm A is {:.3} mm from its goal (started {:.3} mm away)",
        planar_mm(&t, &goal),
        planar_mm(&from, &goal)
    );
    // Then it settles (seed 003's 0.05 px tolerance is 0.03 mm at the pad).
    seat.wait(Duration::from_secs(2), |_| false);
    let t = seat.truth.expect("truth");
    let state = seat.state.expect("state");
    eprintln!(
        "one arm: PBVS within 0.05 mm after {:.2} s, IBVS within 0.1 mm after {:.2} s, 2 s later {:.3} mm from its goal",
        pbvs_s.unwrap_or(f64::NAN),
        ibvs_s.unwrap_or(f64::NAN),
        planar_mm(&t.flange_pose_base[0], &goal)
    );
    assert!(
        planar_mm(&t.flange_pose_base[0], &goal) < 0.08,
        "IBVS settled off the goal: {:.3} mm",
        planar_mm(&t.flange_pose_base[0], &goal)
    );
    // Arm B's slots: no arm, no truth, nothing commanded or reported.
    assert_eq!(t.flange_pose_base[1], Pose::default());
    assert_eq!(state.arms[1], ipc_types::ArmState::default());
    assert!(
        matches!(
            seat.mode(),
            Some(ControllerMode::Servoing | ControllerMode::Holding)
        ),
        "{:?}",
        seat.mode()
    );
    ctl_ok(&prefix, &["shutdown"]);
}
