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

/// The shipped config's parameters and a controller on them (its camera model).
fn shipped() -> (rt_controller::config::Params, Controller) {
    let config = Config::parse(include_str!("../config/sim.toml"), "config/sim.toml")
        .expect("the shipped config parses");
    let params = config.params();
    (params, Controller::new(params))
}

#[test]
fn the_shipped_camera_and_mountings_project_each_flange_where_the_simulated_camera_sees_it() {
    let (params, controller) = shipped();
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

#[test]
fn perception_finds_each_pad_in_a_rendered_frame_where_the_config_projects_its_flange() {
    use perception::features::{FeatureParams, PadDetector};
    use perception::preprocess::Frame;
    use sim_hal::world::{World, WorldConfig};

    let (params, controller) = shipped();
    let mut world = World::new(WorldConfig::default()).expect("world");
    // Let the pressed cloth settle under the pads.
    for _ in 0..200 {
        world.step(None);
    }
    let mut camera = Camera::new(CameraParams::default()).expect("camera");
    let mut frame = vec![0u8; camera.pixel_count()];
    camera.render(world.contact(), world.pads(), 0, &mut frame);
    let found = PadDetector::new(FeatureParams::default()).detect(&Frame::new(640, 480, &frame));
    for arm in ArmId::ALL {
        let f = found[arm.index()].unwrap_or_else(|| panic!("arm {arm:?}'s pad not found"));
        let p = world.flange_pose_base(arm).pos_m;
        let ours = project_from_base(&params.camera, controller.camera_from_base(arm.index()), &p)
            .expect("in front of the camera");
        let d = (f.point_px[0] - ours[0]).hypot(f.point_px[1] - ours[1]);
        assert!(
            d < 0.3,
            "arm {arm:?}: found at {:?} px ({} px area), the config projects the flange at {ours:?}",
            f.point_px,
            f.area_px
        );
    }
}
