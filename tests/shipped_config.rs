//! The shipped controller configuration (`config/sim.toml`) describes the simulated cell that
//! the demo, the tests and the benchmarks run: through the config's camera and arm mountings,
//! IBVS's image of each flange is where the simulated camera sees that flange (the centre of
//! the pad disc it draws), so the features perception measures and the desired features the
//! controller projects from a goal pose are the same function of the pose.

use hal::cell::ArmId;
use hal::kinematics::reference;
use rt_controller::config::Config;
use rt_controller::controller::Controller;
use rt_controller::laws::project_from_base;
use sim_hal::camera::{Camera, CameraParams};

#[test]
fn the_shipped_camera_and_mountings_project_each_flange_where_the_simulated_camera_sees_it() {
    let config = Config::parse(include_str!("../config/sim.toml"), "config/sim.toml")
        .expect("the shipped config parses");
    let params = config.params();
    let controller = Controller::new(params);
    let camera = Camera::new(CameraParams::default()).expect("camera");
    let mut worst: f64 = 0.0;
    for arm in ArmId::ALL {
        let r = reference::POSES[arm.index()].pos_m;
        let base_in_cell = sim_hal::base_in_cell(arm);
        // Points over the task space around the reference, and above it.
        for dx in [-0.005, 0.0, 0.005] {
            for dy in [-0.005, 0.0, 0.005] {
                for dz in [0.0, 0.01] {
                    let p_base = [r[0] + dx, r[1] + dy, r[2] + dz];
                    let ours = project_from_base(
                        &params.camera,
                        controller.camera_from_base(arm.index()),
                        &p_base,
                    )
                    .expect("in front of the camera");
                    let p_cell =
                        base_in_cell * nalgebra::Point3::new(p_base[0], p_base[1], p_base[2]);
                    let (u, v) = camera.project([p_cell.x, p_cell.y, p_cell.z]);
                    let d = (ours[0] - u).hypot(ours[1] - v);
                    assert!(
                        d < 0.05,
                        "arm {arm:?} at {p_base:?} (base frame): the config projects {ours:?} px, \
                         the simulated camera {:?} px",
                        (u, v)
                    );
                    worst = worst.max(d);
                }
            }
        }
    }
    assert!(worst.is_finite());
}
