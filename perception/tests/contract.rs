//! Start-up contract check, frame-size rejection and non-finite handling, on the tiny fixtures that
//! `training/make_test_models.py` builds (see its docs for what each computes).

use std::path::PathBuf;

use perception::model::{Definet, Invalid, LoadOptions, ModelError};
use perception::preprocess::Frame;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn load(name: &str) -> Result<Definet, ModelError> {
    Definet::load(fixture(name), &LoadOptions::default())
}

const ONES: [[f64; 6]; 2] = [[1.0; 6]; 2];

#[test]
fn wrong_shape_is_refused_naming_input_and_shapes() {
    let err = load("wrong_shape").expect_err("a [1, 12] poses input must be refused");
    match &err {
        ModelError::Shape(s) => {
            assert_eq!(s.kind, "input");
            assert_eq!(s.name, "poses");
            assert_eq!(s.expected, vec![1, 2, 6]);
            assert!(s.actual.contains("[1, 12]"), "{}", s.actual);
        }
        other => panic!("expected a shape error, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(
        msg.contains("head.onnx") && msg.contains("`poses`"),
        "{msg}"
    );
    assert!(
        msg.contains("[1, 2, 6]") && msg.contains("[1, 12]"),
        "{msg}"
    );
}

#[test]
fn missing_folder_names_the_file() {
    let err = load("does_not_exist").expect_err("no such model");
    assert!(matches!(err, ModelError::Load { .. }), "{err:?}");
    assert!(err.to_string().contains("encoder.onnx"), "{err}");
}

#[test]
fn conforming_model_runs_and_is_valid() {
    let mut net = load("sqrt").expect("sqrt fixture fits the contract");
    assert_ne!(net.model_id(), 0);
    let tgt = vec![10u8; 8 * 8];
    let frame = Frame::new(8, 8, &tgt);
    assert!(matches!(
        net.infer(&frame, &ONES, &ONES),
        Err(ModelError::NoTarget)
    ));
    net.set_target(&frame).expect("model-size target");
    // Same image: features cancel; delta = sqrt(poses) * output std (2).
    let poses = [
        [4.0, 1.0, 0.0, 0.25, 0.0, 1.0],
        [9.0, 0.0, 1.0, 0.0, 0.0, 0.0],
    ];
    let c = net.infer(&frame, &poses, &ONES).expect("runs");
    assert!(c.is_valid());
    assert!((c.delta[0][0] - 4.0).abs() < 1e-6, "{:?}", c.delta);
    assert!((c.delta[0][3] - 1.0).abs() < 1e-6, "{:?}", c.delta);
    assert!((c.delta[1][0] - 6.0).abs() < 1e-6, "{:?}", c.delta);
    // A camera-size frame (32x24) goes through crop and resize: a constant image stays constant.
    let cam = vec![10u8; 32 * 24];
    let c2 = net
        .infer(&Frame::new(32, 24, &cam), &poses, &ONES)
        .expect("camera-size frame");
    for a in 0..2 {
        for k in 0..6 {
            assert!((c2.delta[a][k] - c.delta[a][k]).abs() < 1e-5);
        }
    }
}

#[test]
fn target_features_are_cached_and_roi_applies() {
    let mut net = load("sqrt").expect("fixture");
    let mut tgt = vec![0u8; 64];
    net.set_target(&Frame::new(8, 8, &tgt)).expect("target");
    // Brighten only the masked top row: the ROI hides it, so the output does not move.
    tgt[..8].fill(255);
    let zero = [[0.0; 6]; 2];
    let c = net
        .infer(&Frame::new(8, 8, &tgt), &zero, &ONES)
        .expect("runs");
    assert!(c.is_valid());
    assert!(
        c.delta.iter().flatten().all(|v| v.abs() < 1e-6),
        "{:?}",
        c.delta
    );
    // Brighten an unmasked pixel: features differ (weights 1 and -0.5: their sum is 0.5 * mean).
    tgt[8 * 4] = 255;
    let c = net
        .infer(&Frame::new(8, 8, &tgt), &zero, &ONES)
        .expect("runs");
    let want = 0.5 / 64.0 * 2.0; // u8 255 -> 1.0 with mean 0, std 1; output std 2
    assert!(
        (c.delta[0][0] - want).abs() < 1e-4,
        "{} vs {want}",
        c.delta[0][0]
    );
}

#[test]
fn wrong_size_frame_is_rejected_and_not_fed() {
    let mut net = load("sqrt").expect("fixture");
    let px = vec![10u8; 64];
    net.set_target(&Frame::new(8, 8, &px)).expect("target");
    let before = net.infer(&Frame::new(8, 8, &px), &ONES, &ONES).expect("ok");
    let odd = vec![200u8; 9 * 7];
    let err = net
        .infer(&Frame::new(9, 7, &odd), &ONES, &ONES)
        .expect_err("9x7 is neither size");
    let msg = err.to_string();
    assert!(matches!(err, ModelError::FrameSize(_)), "{err:?}");
    assert!(
        msg.contains("9x7") && msg.contains("32x24") && msg.contains("8x8"),
        "{msg}"
    );
    // A wrong-size target is refused too and the old target stays.
    assert!(net.set_target(&Frame::new(9, 7, &odd)).is_err());
    assert!(net.has_target());
    // A truncated buffer of the right size is refused.
    assert!(net.infer(&Frame::new(32, 24, &odd), &ONES, &ONES).is_err());
    let after = net.infer(&Frame::new(8, 8, &px), &ONES, &ONES).expect("ok");
    assert_eq!(before, after);
}

#[test]
fn non_finite_output_is_never_valid() {
    let mut net = load("sqrt").expect("fixture");
    let px = vec![10u8; 64];
    let f = Frame::new(8, 8, &px);
    net.set_target(&f).expect("target");
    let mut poses = ONES;
    poses[1][2] = -1.0; // sqrt(-1) = NaN inside the network
    let c = net.infer(&f, &poses, &ONES).expect("runs");
    assert!(!c.is_valid());
    assert_eq!(c.invalid, Some(Invalid::NonFiniteOutput));
    assert!(c.raw[1][2].is_nan());
    assert_eq!(c.delta, [[0.0; 6]; 2]);
}

#[test]
fn non_finite_input_is_never_valid() {
    let mut net = load("sqrt").expect("fixture");
    let px = vec![10u8; 64];
    let f = Frame::new(8, 8, &px);
    net.set_target(&f).expect("target");
    let mut forces = ONES;
    forces[0][4] = f64::NAN;
    let c = net.infer(&f, &ONES, &forces).expect("runs");
    assert_eq!(c.invalid, Some(Invalid::NonFiniteInput));
    let mut poses = ONES;
    poses[0][0] = f64::INFINITY;
    let c = net.infer(&f, &poses, &ONES).expect("runs");
    assert_eq!(c.invalid, Some(Invalid::NonFiniteInput));
    // And the next good frame is valid again.
    assert!(net.infer(&f, &ONES, &ONES).expect("runs").is_valid());
}

#[test]
fn target_wrench_reaches_its_slots_and_is_required() {
    let mut net = load("target_ft").expect("target_ft fixture fits the contract");
    assert!(net.needs_target_forces());
    let px = vec![10u8; 64];
    let f = Frame::new(8, 8, &px);
    // Without the target's wrench the model cannot run: refused, naming the call to use.
    let err = net
        .set_target(&f)
        .expect_err("a target_ft model needs the target wrench");
    assert!(
        matches!(err, ModelError::NeedsTargetForces { .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("set_target_with_forces"), "{err}");
    assert!(!net.has_target());
    let target: [[f64; 6]; 2] = [
        [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        [7.0, 8.0, 9.0, 10.0, 11.0, 12.0],
    ];
    net.set_target_with_forces(&f, &target).expect("target");
    let current: [[f64; 6]; 2] = [[0.5; 6], [-1.0; 6]];
    let c = net.infer(&f, &ONES, &current).expect("runs");
    assert!(c.is_valid());
    for a in 0..2 {
        for k in 0..6 {
            // (target - current) normalised (mean 0, std 1), times the output std 2.
            let want = (target[a][k] - current[a][k]) * 2.0;
            assert!(
                (c.delta[a][k] - want).abs() < 1e-5,
                "arm {a} k {k}: {:?}",
                c.delta
            );
        }
    }
    // A non-finite target wrench is refused and the previous target stays.
    let mut bad = target;
    bad[1][3] = f64::NAN;
    let err = net
        .set_target_with_forces(&f, &bad)
        .expect_err("NaN wrench");
    assert!(
        matches!(err, ModelError::NonFiniteTargetForces { .. }),
        "{err:?}"
    );
    assert_eq!(net.infer(&f, &ONES, &current).expect("runs"), c);
}

#[test]
fn a_model_without_target_wrench_ignores_it() {
    let mut a = load("sqrt").expect("fixture");
    let mut b = load("sqrt").expect("fixture");
    assert!(!a.needs_target_forces());
    let px = vec![10u8; 64];
    let f = Frame::new(8, 8, &px);
    a.set_target(&f).expect("target");
    b.set_target_with_forces(&f, &[[f64::NAN; 6]; 2])
        .expect("the wrench is not an input of this model");
    assert_eq!(
        a.infer(&f, &ONES, &ONES).expect("runs"),
        b.infer(&f, &ONES, &ONES).expect("runs")
    );
}
