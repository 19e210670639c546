//! Arms described by URDF in the controller's configuration: the model the hard loop gets, and
//! every description mistake stopping start-up with the configuration key, the URDF file, the
//! joint or link and the value.

use std::path::{Path, PathBuf};

use hal::kinematics::ArmModel;
use hal::robot::{LoadOptions, RobotDescription};
use rt_controller::config::Config;

fn sim_text() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/sim.toml"))
        .expect("config/sim.toml")
}

fn fixture(name: &str) -> PathBuf {
    Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../hal/tests/fixtures"
    ))
    .join(name)
}

/// A fresh folder for one test's files.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vservo-config-urdf-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch folder");
    d
}

/// The shipped configuration with arm A's `model = "vs068"` replaced by `arm_a`.
fn with_arm_a(arm_a: &str) -> String {
    let text = sim_text();
    assert!(text.contains("model = \"vs068\"\n"));
    text.replacen("model = \"vs068\"\n", arm_a, 1)
}

/// Writes `config` and `urdf` (as `arm.urdf`) into a scratch folder; parses the config from
/// there.
fn parse_in(name: &str, config: &str, urdf: Option<&str>) -> (PathBuf, Result<Config, String>) {
    let d = scratch(name);
    if let Some(u) = urdf {
        std::fs::write(d.join("arm.urdf"), u).expect("write urdf");
    }
    let file = d.join("cell.toml");
    std::fs::write(&file, config).expect("write config");
    let r = Config::load(&file).map_err(|e| e.to_string());
    (d, r)
}

fn assert_names(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "{p:?} missing from: {msg}");
    }
}

/// A 6-joint arm with one joint's type or axis replaced; `extra` adds elements.
fn six_joint_urdf(joint3_type: &str, extra: &str) -> String {
    let mut s = String::from("<robot name=\"six\">\n");
    for i in 0..=6 {
        s += &format!("  <link name=\"l{i}\"/>\n");
    }
    for i in 1..=6 {
        let kind = if i == 3 { joint3_type } else { "revolute" };
        let axis = if i % 2 == 0 { "0 1 0" } else { "0 0 1" };
        s += &format!(
            "  <joint name=\"j{i}\" type=\"{kind}\"><parent link=\"l{}\"/><child link=\"l{i}\"/>\
             <origin xyz=\"0 0 0.2\"/><axis xyz=\"{axis}\"/>\
             <limit lower=\"-2\" upper=\"2\" velocity=\"3\" effort=\"10\"/></joint>\n",
            i - 1
        );
    }
    s += extra;
    s + "</robot>\n"
}

#[test]
fn the_shipped_cell_uses_the_shipped_urdf_with_the_tool_plate() {
    let c = Config::parse(&sim_text(), "config/sim.toml").expect("valid");
    let shipped = ArmModel::vs068();
    for a in 0..2 {
        // The configuration narrows the velocity limits to its own (limits.joint_velocity_rad_s).
        assert_eq!(c.arm_model(a).chain().fk(&[0.3; 6]), shipped.fk(&[0.3; 6]));
        assert_eq!(
            c.arm_model(a).limits().pos_min_rad,
            shipped.limits().pos_min_rad
        );
        assert_eq!(
            c.arm_model(a).limits().vel_max_rad_s,
            c.limits.joint_velocity_rad_s
        );
        assert_eq!(c.params().arm_models[a], *c.arm_model(a));
    }
}

#[test]
fn a_urdf_arm_is_read_relative_to_the_config_and_gets_its_files_limits() {
    let ur5e = std::fs::read_to_string(fixture("ur5e.urdf")).expect("fixture");
    let config = with_arm_a(
        "urdf = \"arm.urdf\"\nbase_link = \"base\"\ntip_link = \"tool0\"\n\
         tool = { pos_mm = [0.0, 0.0, 120.0], rot_deg = [0.0, 0.0, 0.0] }\n",
    );
    let (d, r) = parse_in("ur5e", &config, Some(&ur5e));
    let c = r.expect("valid");
    let opts = LoadOptions {
        tool: nalgebra::Isometry3::translation(0.0, 0.0, 0.120),
        ..LoadOptions::default()
    };
    let want = RobotDescription::from_file(&d.join("arm.urdf"), "base", "tool0", &opts)
        .expect("ur5e")
        .chain::<6>()
        .expect("six joints");
    let q = [0.1, -1.2, 1.4, -0.3, 0.8, 0.2];
    let got = c.arm_model(0).fk(&q);
    let want_t = want.fk(&q);
    assert!((got.translation.vector - want_t.translation.vector).norm() < 1e-15);
    // The file's position limits hold (+-2 pi), the velocity is the config's own.
    let l = c.arm_model(0).limits();
    assert!((l.pos_max_rad[0] - std::f64::consts::TAU).abs() < 1e-15);
    assert_eq!(l.vel_max_rad_s, c.limits.joint_velocity_rad_s);
    // Arm B stays the built-in VS-068.
    assert_eq!(c.arm_model(1).fk(&q), ArmModel::vs068().fk(&q));
}

#[test]
fn a_prismatic_joint_on_the_chain_stops_start_up() {
    let config = with_arm_a("urdf = \"arm.urdf\"\nbase_link = \"l0\"\ntip_link = \"l6\"\n");
    let (_, r) = parse_in("prismatic", &config, Some(&six_joint_urdf("prismatic", "")));
    let e = r.expect_err("refused");
    assert_names(
        &e,
        &[
            "cell.toml",
            "key `arms[0].urdf`",
            "arm.urdf",
            "'j3'",
            "prismatic",
        ],
    );
}

#[test]
fn a_missing_link_stops_start_up() {
    let config = with_arm_a("urdf = \"arm.urdf\"\nbase_link = \"l0\"\ntip_link = \"tool0\"\n");
    let (_, r) = parse_in("missing", &config, Some(&six_joint_urdf("revolute", "")));
    let e = r.expect_err("refused");
    assert_names(&e, &["cell.toml", "arm.urdf", "tip link 'tool0'", "l6"]);
}

#[test]
fn a_cycle_stops_start_up() {
    // l0 becomes the child of l6: every link has a parent, following them loops.
    let cycle =
        "  <joint name=\"back\" type=\"fixed\"><parent link=\"l6\"/><child link=\"l0\"/></joint>\n";
    let config = with_arm_a("urdf = \"arm.urdf\"\nbase_link = \"l0\"\ntip_link = \"l6\"\n");
    let (_, r) = parse_in("cycle", &config, Some(&six_joint_urdf("revolute", cycle)));
    let e = r.expect_err("refused");
    assert_names(&e, &["cell.toml", "arm.urdf", "own ancestor"]);
}

#[test]
fn a_continuous_joint_needs_configured_limits() {
    let config = with_arm_a("urdf = \"arm.urdf\"\nbase_link = \"l0\"\ntip_link = \"l6\"\n");
    let urdf = six_joint_urdf("continuous", "");
    let (_, r) = parse_in("continuous", &config, Some(&urdf));
    let e = r.expect_err("refused");
    assert_names(
        &e,
        &[
            "cell.toml",
            "arm.urdf",
            "continuous joint 'j3'",
            "no position limits",
        ],
    );
    // Given, they hold.
    let config = with_arm_a(
        "urdf = \"arm.urdf\"\nbase_link = \"l0\"\ntip_link = \"l6\"\n\
         continuous_limits_deg = { j3 = [-200.0, 200.0] }\n",
    );
    let (_, r) = parse_in("continuous-given", &config, Some(&urdf));
    let c = r.expect("valid");
    assert!((c.arm_model(0).limits().pos_max_rad[2] - 200f64.to_radians()).abs() < 1e-15);
}

#[test]
fn the_config_may_narrow_a_limit_and_never_widen_one() {
    let narrow = "model = \"vs068\"\njoint_limits_deg = [[-150.0, 150.0], [-100.0, 135.0], \
                  [-120.0, 153.0], [-270.0, 270.0], [-120.0, 120.0], [-360.0, 360.0]]\n";
    let c = Config::parse(&with_arm_a(narrow), "cell.toml").expect("narrowing is fine");
    assert!((c.arm_model(0).limits().pos_max_rad[0] - 150f64.to_radians()).abs() < 1e-15);
    assert_eq!(c.joint_limits_deg(0)[0], [-150.0, 150.0]);
    let wide = narrow.replace("[-120.0, 153.0]", "[-120.0, 160.0]");
    let e = Config::parse(&with_arm_a(&wide), "cell.toml")
        .expect_err("widening J3")
        .to_string();
    assert_names(
        &e,
        &[
            "cell.toml",
            "arms[0].joint_limits_deg[2]",
            "hal/robots/vs068.urdf",
            "joint 'joint_3'",
            "upper",
            &format!("{}", 160f64.to_radians()),
            "2.670353755551324",
        ],
    );
    // The velocity limits of the `limits` section are checked against every arm's file.
    let fast = sim_text().replace(
        "joint_velocity_rad_s = [1.0, 1.0, 1.0, 1.5, 1.5, 2.0]",
        "joint_velocity_rad_s = [1.0, 1.0, 1.0, 1.5, 1.5, 8.0]",
    );
    let e = Config::parse(&fast, "cell.toml")
        .expect_err("faster than the file")
        .to_string();
    assert_names(
        &e,
        &[
            "limits.joint_velocity_rad_s[5]",
            "joint 'joint_6'",
            "velocity",
            "8",
            "7",
        ],
    );
}

#[test]
fn model_and_urdf_are_exclusive_and_one_is_needed() {
    let both =
        with_arm_a("model = \"vs068\"\nurdf = \"arm.urdf\"\nbase_link = \"a\"\ntip_link = \"b\"\n");
    let e = Config::parse(&both, "cell.toml")
        .expect_err("both")
        .to_string();
    assert_names(&e, &["arms[0].urdf", "not both"]);
    let neither = with_arm_a("");
    let e = Config::parse(&neither, "cell.toml")
        .expect_err("neither")
        .to_string();
    assert_names(&e, &["arms[0].model", "absent", "urdf"]);
    let no_tip = with_arm_a("urdf = \"arm.urdf\"\nbase_link = \"l0\"\n");
    let e = Config::parse(&no_tip, "cell.toml")
        .expect_err("no tip")
        .to_string();
    assert_names(&e, &["arms[0].tip_link", "absent"]);
    let unreadable = with_arm_a("urdf = \"nowhere.urdf\"\nbase_link = \"l0\"\ntip_link = \"l6\"\n");
    let e = Config::parse(&unreadable, "cell.toml")
        .expect_err("no file")
        .to_string();
    assert_names(&e, &["arms[0].urdf", "nowhere.urdf", "cannot read"]);
}

#[test]
fn a_chain_of_other_than_six_joints_is_refused() {
    let config = with_arm_a("urdf = \"arm.urdf\"\nbase_link = \"l0\"\ntip_link = \"l5\"\n");
    let (_, r) = parse_in("five", &config, Some(&six_joint_urdf("revolute", "")));
    let e = r.expect_err("five joints");
    assert_names(&e, &["arm.urdf", "l5", "j1, j2, j3, j4, j5"]);
}
