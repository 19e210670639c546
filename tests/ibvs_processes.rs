//! IBVS (seed 003) on the real processes: `perception` publishes each end effector's image
//! feature (the centroid of its disc in the simulated camera's frames, `ImageFeatures`), and
//! `rt-controller` servos both arms on them to the features it projects from a goal pose
//! through its camera model, the shipped config's (the simulated camera and mountings).

mod common;

use common::cell::{Seat, fast_ibvs_config, offset, planar_mm, start_cell};
use common::unique_prefix;
use ipc_types::{CommandKind, ControllerMode, Pose, ServoLaw};
use std::time::{Duration, Instant};

const UP: Duration = Duration::from_secs(30);

#[test]
fn ibvs_servos_both_arms_on_perceptions_image_features_to_their_goals() {
    // Seed 003's gain (0.04 /s, the shipped one) is a 25-s time constant; 1 /s here.
    let config = fast_ibvs_config(include_str!("../config/sim.toml"), "ibvs");
    let prefix = unique_prefix("ibvs");
    let mut seat = Seat::open(&prefix);
    // No model: perception publishes the features alone (and invalid corrections).
    let _cell = start_cell(
        &mut seat,
        &prefix,
        &["--seed", "4"],
        &config.to_string_lossy(),
        &[],
        UP,
    );
    assert!(seat.controller_until_accepted(
        CommandKind::Arm,
        ServoLaw::Ibvs,
        [Pose::default(); 2],
        UP
    ));
    assert!(seat.wait(UP, |s| s.mode() == Some(ControllerMode::Enabled)));
    // Let the pressed cloth settle.
    std::thread::sleep(Duration::from_millis(500));
    seat.poll();
    let start = seat.truth.expect("truth").flange_pose_base;
    let goal = [offset(&start[0], 3.0, -2.0), offset(&start[1], -2.5, 3.0)];
    assert!(seat.controller_until_accepted(CommandKind::Servo, ServoLaw::Ibvs, goal, UP));

    // Converge: both arms within 0.1 mm of their goals, each flange's image on its desired
    // feature. Whether a feature ever went stale (the controller holds until the next one) is
    // the machine's load, not the law's: it is reported, not asserted.
    let t0 = Instant::now();
    let (mut polls, mut held) = (0u32, 0u32);
    let converged = seat.wait(Duration::from_secs(20), |s| {
        polls += 1;
        held += u32::from(s.mode() == Some(ControllerMode::Holding));
        s.truth
            .is_some_and(|t| (0..2).all(|a| planar_mm(&t.flange_pose_base[a], &goal[a]) < 0.1))
    });
    let converged_after = t0.elapsed().as_secs_f64();
    // Then it settles: seed 003's stopping tolerance is 0.05 px (0.03 mm at the pads), the
    // centroid of a disc of whole pixels errs by some hundredths of a pixel more.
    if converged {
        seat.wait(Duration::from_secs(2), |s| {
            polls += 1;
            held += u32::from(s.mode() == Some(ControllerMode::Holding));
            false
        });
    }
    let t = seat.truth.expect("truth").flange_pose_base;
    let _ = std::fs::remove_file(&config);
    assert!(
        converged,
        "after {:.1} s arm A is {:.3} mm and arm B {:.3} mm from its goal (started {:.3} / {:.3} mm away)",
        t0.elapsed().as_secs_f64(),
        planar_mm(&t[0], &goal[0]),
        planar_mm(&t[1], &goal[1]),
        planar_mm(&start[0], &goal[0]),
        planar_mm(&start[1], &goal[1]),
    );
    eprintln!(
        "IBVS: within 0.1 mm after {converged_after:.2} s; 2 s later arm A {:.3} mm, arm B {:.3} mm from its goal; held (stale features) in {held} of {polls} polls",
        planar_mm(&t[0], &goal[0]),
        planar_mm(&t[1], &goal[1]),
    );
    assert!(
        (0..2).all(|a| planar_mm(&t[a], &goal[a]) < 0.08),
        "settled off the goal: arm A {:.3} mm, arm B {:.3} mm",
        planar_mm(&t[0], &goal[0]),
        planar_mm(&t[1], &goal[1]),
    );
    // Still under the law: servoing, or holding for the next fresh feature.
    assert!(
        matches!(
            seat.mode(),
            Some(ControllerMode::Servoing | ControllerMode::Holding)
        ),
        "{:?}",
        seat.mode()
    );
}
