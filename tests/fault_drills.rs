//! Fault drills on the real processes: `sim-world`, `rt-controller` and `perception` as separate
//! processes over iceoryx2, the test as operator (and, where said, as perception).

mod common;

use common::cell::Seat;
use common::{Proc, unique_prefix};
use hal::kinematics::pose_delta;
use ipc_types::{CommandKind, ControllerMode, Pose, PoseCorrection, ServoLaw};
use std::time::Duration;

const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/sim.toml");
const UP: Duration = Duration::from_secs(30);

/// One drill at a time: each runs a real-time world and controller, and two of them at once
/// would share two cores with everything else.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn qd_limits() -> [f64; 6] {
    rt_controller::config::Config::load(std::path::Path::new(CONFIG))
        .unwrap()
        .params()
        .qd_max
}

fn world(prefix: &str) -> Proc {
    Proc::spawn("sim-world", &["--prefix", prefix, "--seed", "3"])
}

fn controller(prefix: &str) -> Proc {
    Proc::spawn("rt-controller", &["--config", CONFIG, "--prefix", prefix])
}

/// World and controller up, controller armed with its drives enabled.
fn armed_cell(prefix: &str) -> (Seat, Proc, Proc) {
    let mut seat = Seat::open(prefix);
    let w = world(prefix);
    assert!(
        seat.wait(UP, |s| s.truth.is_some()),
        "no truth from sim-world"
    );
    let c = controller(prefix);
    assert!(
        seat.wait(UP, |s| s.status.is_some()),
        "no status from rt-controller"
    );
    let r = seat
        .controller(CommandKind::Arm, ServoLaw::Cnn, [Pose::default(); 2])
        .expect("arm answered");
    assert_eq!(r.accepted, 1, "{r:?}");
    assert!(seat.wait(UP, |s| s.mode() == Some(ControllerMode::Enabled)));
    (seat, w, c)
}

fn offset(p: &Pose, dx_mm: f64, dy_mm: f64, drz_deg: f64) -> Pose {
    let mut q = *p;
    q.pos_m[0] += dx_mm * 1e-3;
    q.pos_m[1] += dy_mm * 1e-3;
    q.rot_rad[2] += drz_deg.to_radians();
    q
}

#[test]
fn a_killed_controller_leaves_the_arms_stopped_by_the_drive_watchdog_and_restarts_idle() {
    let _one = serial();
    let prefix = unique_prefix("ctlkill");
    let (mut seat, _w, ctl) = armed_cell(&prefix);
    let start = seat.truth.unwrap().flange_pose_base;
    let goal = [
        offset(&start[0], 4.0, 0.0, 0.0),
        offset(&start[1], 0.0, -4.0, 0.0),
    ];
    assert!(seat.controller_until_accepted(CommandKind::Servo, ServoLaw::Pbvs, goal, UP));
    // Moving: the arms left their start.
    assert!(
        seat.wait(UP, |s| s.truth.is_some_and(|t| pose_delta(
            &start[0],
            &t.flange_pose_base[0]
        )[0]
        .abs()
            > 0.3e-3)),
        "arm A never moved toward its goal"
    );
    ctl.kill();
    // The drives' watchdog (100 cycles) stops them.
    seat.assert_arms_stopped_without_controller();
    let b = seat.truth.unwrap();
    // The arms did not reach the goal: they stopped where the controller left them.
    assert!(pose_delta(&b.flange_pose_base[0], &goal[0])[0].abs() > 0.1e-3);

    let cycles_before = seat.status.unwrap().cycles;
    let _ctl2 = controller(&prefix);
    seat.assert_restarted_idle(cycles_before, UP);
    // The drives latched their watchdog fault; the operator clears it and arms again.
    seat.assert_latched_drive_faults_cleared_by_reset(UP);
    assert!(
        seat.wait(UP, |s| s.mode() == Some(ControllerMode::Enabled)),
        "after a reset the restarted controller could not enable the drives"
    );
}

#[test]
fn a_correction_far_outside_the_task_space_is_clamped_and_the_arms_stay_in_the_box() {
    let _one = serial();
    let prefix = unique_prefix("farcorr");
    let (mut seat, _w, _c) = armed_cell(&prefix);
    let reference = seat.truth.unwrap().flange_pose_base;
    assert!(seat.controller_until_accepted(
        CommandKind::Servo,
        ServoLaw::Cnn,
        [Pose::default(); 2],
        UP
    ));
    let limits = qd_limits();
    let mut seq = 0u64;
    let mut worst = [0.0f64; 3];
    let mut over_limit = 0.0f64;
    let mut clamped_seen = false;
    // The test plays a broken perception: 50 mm and 30 deg away, every frame, for 4 s.
    for _ in 0..240 {
        seat.poll();
        if let Some(state) = seat.state {
            seq += 1;
            let mut c = PoseCorrection::new(seq);
            c.valid = 1;
            c.image_stamp_ns = state.stamp_ns;
            c.publish_stamp_ns = state.stamp_ns;
            for d in &mut c.delta {
                *d = [0.05, -0.05, 0.0, 0.0, 0.0, 30f64.to_radians()];
            }
            seat.publish_correction(&c);
        }
        clamped_seen |= seat
            .status
            .is_some_and(|s| s.safety_bits & ipc_types::safety::TARGET_CLAMPED != 0);
        seat.watch_for(Duration::from_millis(16), |s, truth| {
            for arm in &s.arms {
                for (j, v) in arm.qd_cmd_rad_s.iter().enumerate() {
                    over_limit = over_limit.max(v.abs() / limits[j]);
                }
            }
            if let Some(t) = truth {
                for (r, p) in reference.iter().zip(&t.flange_pose_base) {
                    let d = pose_delta(r, p);
                    worst[0] = worst[0].max(d[0].abs() * 1e3);
                    worst[1] = worst[1].max(d[1].abs() * 1e3);
                    worst[2] = worst[2].max(d[5].abs().to_degrees());
                }
            }
        });
    }
    assert!(
        over_limit <= 1.0 + 1e-9,
        "a joint velocity command reached {over_limit} of its limit"
    );
    assert!(
        worst[0] <= 5.05 && worst[1] <= 5.05 && worst[2] <= 5.05,
        "left the box: {worst:?} (mm, mm, deg)"
    );
    // It did go to the edge of the box, so the correction was used, clamped, not ignored.
    assert!(
        worst[0] > 3.0 && worst[1] > 3.0 && worst[2] > 3.0,
        "never approached the box edge: {worst:?}"
    );
    assert!(clamped_seen, "the status never reported TARGET_CLAMPED");
}

/// The model perception runs in the drills: the shipped one, or the plumbing model until it exists.
fn model_dir() -> String {
    let root = env!("CARGO_MANIFEST_DIR");
    ["models/definet-small", "models/definet-small-synthetic"]
        .iter()
        .map(|m| format!("{root}/{m}"))
        .find(|d| std::path::Path::new(d).join("encoder.onnx").exists())
        .expect("a model folder under models/")
}

fn perception(prefix: &str, cache: &std::path::Path) -> Proc {
    Proc::spawn(
        "perception",
        &[
            "run",
            "--prefix",
            prefix,
            "--model",
            &model_dir(),
            "--target-cache",
            &cache.to_string_lossy(),
        ],
    )
}

/// World, controller and perception up; target captured; servoing on the CNN's corrections.
fn servoing_cell(prefix: &str, cache: &std::path::Path) -> (Seat, Proc, Proc, Proc) {
    let (mut seat, w, c) = armed_cell(prefix);
    let p = perception(prefix, cache);
    assert!(
        seat.wait(UP, |s| s
            .status
            .is_some_and(|st| st.corrections_received > 0)),
        "no corrections from perception"
    );
    let deadline = std::time::Instant::now() + UP;
    while seat
        .perception(CommandKind::CaptureTarget)
        .is_none_or(|r| r.accepted == 0)
    {
        assert!(
            std::time::Instant::now() < deadline,
            "perception never captured the target"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(seat.controller_until_accepted(
        CommandKind::Servo,
        ServoLaw::Cnn,
        [Pose::default(); 2],
        UP
    ));
    assert!(
        seat.wait(UP, |s| s.mode() == Some(ControllerMode::Servoing)
            && s.status
                .is_some_and(|st| st.correction_age_ns < 100_000_000)),
        "never servoing on fresh corrections"
    );
    (seat, w, c, p)
}

/// Watches the commanded joint velocities for `d`: the largest fraction of its limit, and the
/// largest magnitude over the last `tail`.
fn watch_commands(seat: &mut Seat, d: Duration, tail: Duration) -> (f64, f64) {
    let limits = qd_limits();
    let mut worst = 0.0f64;
    let mut tail_max = 0.0f64;
    let start = std::time::Instant::now();
    seat.watch_for(d, |s, _| {
        let in_tail = start.elapsed() + tail >= d;
        for arm in &s.arms {
            for (j, v) in arm.qd_cmd_rad_s.iter().enumerate() {
                worst = worst.max(v.abs() / limits[j]);
                if in_tail {
                    tail_max = tail_max.max(v.abs());
                }
            }
        }
    });
    (worst, tail_max)
}

/// After `what` took the corrections away: stale after 100 ms, then a smooth halt, never over a
/// limit, at rest by the end of 1.5 s, holding for the stale reason.
fn assert_stale_halt(seat: &mut Seat, what: &str) {
    let (worst, tail) = watch_commands(
        seat,
        Duration::from_millis(1500),
        Duration::from_millis(300),
    );
    assert!(
        worst <= 1.0 + 1e-9,
        "a joint velocity command reached {worst} of its limit"
    );
    assert!(
        tail < 1e-6,
        "still commanding {tail} rad/s 1.2 s after {what}"
    );
    assert!(
        stale_hold(seat),
        "not holding after {what}: {:?}",
        seat.status
    );
}

fn stale_hold(seat: &Seat) -> bool {
    seat.mode() == Some(ControllerMode::Holding)
        && seat
            .status
            .is_some_and(|s| s.safety_bits & ipc_types::safety::STALE_CORRECTION != 0)
}

#[test]
fn perception_killed_mid_servo_halts_the_arms_smoothly_and_a_restart_resumes() {
    let _one = serial();
    let prefix = unique_prefix("perkill");
    let cache = std::env::temp_dir().join(format!("{prefix}.target"));
    let (mut seat, _w, _c, per) = servoing_cell(&prefix, &cache);
    per.kill();
    assert_stale_halt(&mut seat, "perception died");

    let _per2 = perception(&prefix, &cache);
    assert!(
        seat.wait(UP, |s| s.mode() == Some(ControllerMode::Servoing)
            && s.status
                .is_some_and(|st| st.correction_age_ns < 100_000_000)),
        "servoing did not resume with the restarted perception: {:?}",
        seat.status
    );
    let _ = std::fs::remove_file(&cache);
}

#[test]
fn a_frozen_camera_makes_the_corrections_stale_and_the_arms_hold() {
    let _one = serial();
    let prefix = unique_prefix("freeze");
    let cache = std::env::temp_dir().join(format!("{prefix}.target"));
    let (mut seat, w, _c, _p) = servoing_cell(&prefix, &cache);
    // SIGUSR1 freezes sim-world's camera: the same frame, header and all, from now on.
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(w.child.id() as libc::pid_t, libc::SIGUSR1);
    }
    assert_stale_halt(&mut seat, "the camera froze");
    // Thawed, the corrections are fresh again and servoing resumes.
    // SAFETY: as above.
    unsafe {
        libc::kill(w.child.id() as libc::pid_t, libc::SIGUSR1);
    }
    assert!(
        seat.wait(UP, |s| s.mode() == Some(ControllerMode::Servoing)),
        "servoing did not resume after the camera thawed"
    );
    let _ = std::fs::remove_file(&cache);
}
