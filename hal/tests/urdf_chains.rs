//! The URDF chain against an independent forward kinematics, on the shipped VS-068 and on
//! public URDFs of other 6-DOF arms (fixtures under `tests/fixtures/`, each naming its source).
//!
//! The independent FK (`independent_fk/`, shared with the `vservo robot` test) shares nothing with `hal::robot` but the XML reader: it reads the
//! joints by name straight from the file, builds plain 4x4 matrices from `xyz`, `rpy`
//! (written out as `Rz * Ry * Rx`) and Rodrigues' formula, and takes the tip in the base frame
//! as `inv(root_T_base) * root_T_tip`, walking each link up to the root; so it also checks how
//! the chain folds fixed joints, climbs to a base beside the tip's branch, and normalises axes.

use std::collections::HashMap;

use hal::kinematics::{ArmModel, handcoded, isometry_to_pose, pose_to_isometry};
use hal::robot::{Chain, ContinuousLimit, LoadOptions, RobotDescription, VS068_URDF};
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod independent_fk;
use independent_fk::{errors, independent_fk};

struct Case {
    name: &'static str,
    urdf: String,
    base: &'static str,
    tip: &'static str,
    continuous: Vec<ContinuousLimit<'static>>,
}

fn fixture(file: &str) -> String {
    let path = format!("{}/tests/fixtures/{file}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn case(name: &'static str, urdf: String, base: &'static str, tip: &'static str) -> Case {
    Case {
        name,
        urdf,
        base,
        tip,
        continuous: Vec::new(),
    }
}

/// The 6-joint chains under test: the shipped VS-068 and four other vendors' arms, some from
/// more than one base or tip, and the made-up oblique arm.
fn six_joint_cases() -> Vec<Case> {
    let ur5e = fixture("ur5e.urdf");
    // UR's description makes wrist 3 continuous when its yaml has no position limits.
    let ur5e_continuous = ur5e.replace(
        "name=\"wrist_3_joint\" type=\"revolute\"",
        "name=\"wrist_3_joint\" type=\"continuous\"",
    );
    assert_ne!(ur5e, ur5e_continuous);
    vec![
        case("vs068", VS068_URDF.to_owned(), "base_link", "flange"),
        // UR's `base` (the controller's base frame) hangs off base_link beside the arm.
        case("ur5e base-tool0", ur5e.clone(), "base", "tool0"),
        case("ur5e world-flange", ur5e.clone(), "world", "flange"),
        case("ur5e base_link-ft_frame", ur5e, "base_link", "ft_frame"),
        Case {
            continuous: vec![ContinuousLimit {
                joint: "wrist_3_joint",
                lower_rad: -10.0,
                upper_rad: 10.0,
            }],
            ..case("ur5e continuous wrist 3", ur5e_continuous, "base", "tool0")
        },
        case(
            "abb irb1200",
            fixture("abb_irb1200_5_90.urdf"),
            "base",
            "tool0",
        ),
        case(
            "kuka kr6r900sixx",
            fixture("kuka_kr6r900sixx.urdf"),
            "base_link",
            "tool0",
        ),
        case(
            "panda first six",
            fixture("panda.urdf"),
            "world",
            "panda_link6",
        ),
        Case {
            continuous: vec![ContinuousLimit {
                joint: "j3",
                lower_rad: -7.0,
                upper_rad: 7.0,
            }],
            ..case("oblique6", fixture("oblique6.urdf"), "world", "tcp")
        },
    ]
}

fn load(c: &Case) -> RobotDescription {
    let opts = LoadOptions {
        continuous_limits: &c.continuous,
        ..LoadOptions::default()
    };
    RobotDescription::from_urdf(&c.urdf, c.name, c.base, c.tip, &opts)
        .unwrap_or_else(|e| panic!("{}: {e}", c.name))
}

fn random_q<const N: usize>(rng: &mut ChaCha8Rng, chain: &Chain<N>) -> [f64; N] {
    core::array::from_fn(|i| {
        let l = chain.limits()[i];
        rng.random_range(l.lower_rad..=l.upper_rad)
    })
}

fn check_against_independent<const N: usize>(c: &Case, samples: usize, seed: u64) -> (f64, f64) {
    let d = load(c);
    let chain = d.chain::<N>().unwrap_or_else(|e| panic!("{}: {e}", c.name));
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut worst_p, mut worst_r) = (0.0f64, 0.0f64);
    for _ in 0..samples {
        let q = random_q(&mut rng, &chain);
        let by_name: HashMap<String, f64> = d
            .joints()
            .iter()
            .zip(q)
            .map(|(j, v)| (j.name().to_owned(), v))
            .collect();
        let indep = independent_fk(&c.urdf, c.base, c.tip, &by_name);
        let (dp, dr) = errors(&chain.fk(&q), &indep);
        assert!(
            dp < 1e-9 && dr < 1e-9,
            "{}: {dp} m, {dr} rad at {q:?}",
            c.name
        );
        worst_p = worst_p.max(dp);
        worst_r = worst_r.max(dr);
    }
    (worst_p, worst_r)
}

#[test]
fn fk_agrees_with_independent_fk_on_six_joint_arms() {
    for (k, c) in six_joint_cases().iter().enumerate() {
        let (p, r) = check_against_independent::<6>(c, 1000, 1000 + k as u64);
        println!(
            "{}: worst {p:.1e} m, {r:.1e} rad over 1000 joint vectors",
            c.name
        );
    }
}

#[test]
fn fk_agrees_with_independent_fk_on_the_seven_joint_panda() {
    let c = case("panda", fixture("panda.urdf"), "panda_link0", "panda_link8");
    let (p, r) = check_against_independent::<7>(&c, 1000, 7);
    println!("panda 7: worst {p:.1e} m, {r:.1e} rad");
}

/// The independent FK is not blind: a 1 mm change of one origin in the file shows up.
#[test]
fn independent_fk_sees_a_changed_origin() {
    let c = case("vs068", VS068_URDF.to_owned(), "base_link", "flange");
    let chain = load(&c).chain::<6>().expect("6");
    let moved = VS068_URDF.replace("xyz=\"0 0 0.080\"", "xyz=\"0 0 0.081\"");
    assert_ne!(moved, VS068_URDF);
    let q = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
    let names = [
        "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6",
    ];
    let by_name: HashMap<String, f64> = names.iter().map(|n| n.to_string()).zip(q).collect();
    let (dp, _) = errors(
        &chain.fk(&q),
        &independent_fk(&moved, "base_link", "flange", &by_name),
    );
    assert!((dp - 0.001).abs() < 1e-12, "{dp}");
}

#[test]
fn jacobian_matches_finite_differences() {
    let h = 1e-6;
    for (k, c) in six_joint_cases().iter().enumerate() {
        let chain = load(c).chain::<6>().expect("6");
        let mut rng = ChaCha8Rng::seed_from_u64(2000 + k as u64);
        for _ in 0..100 {
            let q = random_q(&mut rng, &chain);
            let (t, j) = chain.fk_and_jacobian(&q);
            assert_eq!(t, chain.fk(&q));
            assert_eq!(j, chain.jacobian(&q));
            for i in 0..6 {
                let (mut qp, mut qm) = (q, q);
                qp[i] += h;
                qm[i] -= h;
                let (tp, tm) = (chain.fk(&qp), chain.fk(&qm));
                let dv = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                // The rotation log of R(q + h) R(q - h)^T: the angular velocity times 2h.
                let dw = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                for r in 0..3 {
                    assert!(
                        (j[(r, i)] - dv[r]).abs() < 1e-6,
                        "{} lin {r},{i} {q:?}",
                        c.name
                    );
                    assert!(
                        (j[(r + 3, i)] - dw[r]).abs() < 1e-6,
                        "{} ang {r},{i} {q:?}",
                        c.name
                    );
                }
            }
        }
    }
}

/// The shipped URDF against today's hand-coded constants: the same arm, except that
/// `hal::kinematics` puts the flange 0.085 m from J5 where DENSO's number is 0.080 m.
#[test]
fn vs068_urdf_matches_hand_coded_kinematics_but_for_5_mm_of_flange() {
    let d = RobotDescription::from_urdf(
        VS068_URDF,
        "vs068.urdf",
        "base_link",
        "flange",
        &LoadOptions::default(),
    )
    .expect("vs068");
    let chain = d.chain::<6>().expect("6");
    let lim = *ArmModel::vs068().limits();
    for (i, l) in chain.limits().iter().enumerate() {
        assert!(
            (l.lower_rad - lim.pos_min_rad[i]).abs() < 1e-15,
            "joint {i}"
        );
        assert!(
            (l.upper_rad - lim.pos_max_rad[i]).abs() < 1e-15,
            "joint {i}"
        );
        assert_eq!(l.velocity_rad_s, Some(lim.vel_max_rad_s[i]), "joint {i}");
    }
    let mut rng = ChaCha8Rng::seed_from_u64(68);
    let mut worst = 0.0f64;
    for _ in 0..1000 {
        let q = random_q(&mut rng, &chain);
        let ours = chain.fk(&q);
        let theirs = handcoded::fk(&q);
        assert!(ours.rotation.angle_to(&theirs.rotation) < 1e-12, "{q:?}");
        // The whole difference is 5 mm along the flange's own z axis.
        let flange_z = ours.rotation * Vector3::z();
        let diff = theirs.translation.vector - ours.translation.vector;
        let residual = diff - 0.005 * flange_z;
        assert!(residual.norm() < 1e-12, "{q:?}: {diff} vs {flange_z}");
        worst = worst.max(residual.norm());
        // And the Jacobians differ only by that offset's lever arm.
        let ja = chain.jacobian(&q);
        let jb = handcoded::jacobian(&q);
        for i in 0..6 {
            let w = Vector3::new(ja[(3, i)], ja[(4, i)], ja[(5, i)]);
            let lever = w.cross(&(0.005 * flange_z));
            for r in 0..3 {
                assert!((jb[(r, i)] - ja[(r, i)] - lever[r]).abs() < 1e-12);
                assert!((jb[(r + 3, i)] - ja[(r + 3, i)]).abs() < 1e-12);
            }
        }
        // Same pose convention: the chain's pose round-trips through kinematics' isometry.
        let back = pose_to_isometry(&chain.pose(&q));
        assert!((back.translation.vector - ours.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&ours.rotation) < 1e-9);
        assert_eq!(chain.pose(&q), isometry_to_pose(&ours));
    }
    println!("vs068: residual after the 5 mm flange offset at most {worst:.1e} m");
    // The two tips at zero: the candle, 5 mm apart along the base z axis.
    let z0 = chain.fk(&[0.0; 6]).translation.vector;
    assert!(
        (z0 - Vector3::new(0.010, 0.0, 1.155)).norm() < 1e-12,
        "{z0}"
    );
}

/// A tool appended to the VS-068 moves the tip along the flange frame; 5 mm along z makes the
/// chain equal to today's constants.
#[test]
fn vs068_with_a_5_mm_tool_is_todays_arm() {
    let opts = LoadOptions {
        tool: Isometry3::translation(0.0, 0.0, 0.005),
        ..LoadOptions::default()
    };
    let d = RobotDescription::from_urdf(VS068_URDF, "vs068.urdf", "base_link", "flange", &opts)
        .expect("vs068");
    let chain = d.chain::<6>().expect("6");
    assert_eq!(
        chain,
        *ArmModel::vs068().chain(),
        "the shipped model is this chain"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        let q = random_q(&mut rng, &chain);
        let (a, b) = (chain.fk(&q), handcoded::fk(&q));
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
        let d = chain.jacobian(&q) - handcoded::jacobian(&q);
        assert!(d.amax() < 1e-12, "{d}");
    }
    // The joint axes in their own frames are the constants' y and z axes.
    let axes = [
        Vector3::z(),
        Vector3::y(),
        Vector3::y(),
        Vector3::z(),
        Vector3::y(),
        Vector3::z(),
    ];
    for (i, a) in axes.iter().enumerate() {
        let got = chain.joint_axis(i).expect("axis").into_inner();
        assert!((got - a).norm() < 1e-15, "joint {i}");
    }
    assert!(chain.joint_axis(6).is_none());
}
