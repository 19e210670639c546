//! tract's outputs equal PyTorch's and onnxruntime's within 1e-4, for every committed model.
//!
//! Each `models/<name>/fixture/` holds two images, poses, forces and the outputs that
//! `training/fixture.py` recorded with PyTorch (the checkpoint) and onnxruntime (encoder + head and
//! the full graph) at export time.

use std::path::{Path, PathBuf};

use perception::cli_infer::read_png_gray;
use perception::model::{Definet, LoadOptions};
use perception::preprocess::Frame;

const TOL: f64 = 1e-4;

fn models() -> Vec<PathBuf> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&root)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.join("fixture/fixture.json").exists())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn rows(v: &serde_json::Value, key: &str) -> [[f64; 6]; 2] {
    rows_from(v, key, 0)
}

/// Six columns of `key` from column `first` on, per arm (a target-wrench model's fixture has
/// the current wrench in columns 0..6 and the target capture's in 6..12).
fn rows_from(v: &serde_json::Value, key: &str, first: usize) -> [[f64; 6]; 2] {
    let mut out = [[0.0; 6]; 2];
    for a in 0..2 {
        for k in 0..6 {
            out[a][k] = v[key][a][first + k].as_f64().unwrap_or_else(|| {
                panic!("fixture field {key}[{a}][{}] is not a number", first + k)
            });
        }
    }
    out
}

fn max_diff(raw: &[[f32; 6]; 2], want: &[[f64; 6]; 2]) -> f64 {
    let mut m = 0.0f64;
    for a in 0..2 {
        for k in 0..6 {
            m = m.max((raw[a][k] as f64 - want[a][k]).abs());
        }
    }
    m
}

fn check(dir: &Path) {
    let fx: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("fixture/fixture.json")).expect("fixture.json"),
    )
    .expect("fixture.json parses");
    let mut net = Definet::load(
        dir,
        &LoadOptions {
            full: true,
            threads: 1,
        },
    )
    .unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let tgt = read_png_gray(&dir.join("fixture/target.png")).expect("target.png");
    let cur = read_png_gray(&dir.join("fixture/current.png")).expect("current.png");
    let poses = rows(&fx, "poses");
    let forces = rows(&fx, "forces");
    let target = Frame::new(tgt.width, tgt.height, &tgt.pixels);
    if net.needs_target_forces() {
        net.set_target_with_forces(&target, &rows_from(&fx, "forces", 6))
            .expect("target with its wrench");
    } else {
        net.set_target(&target).expect("target");
    }
    let frame = Frame::new(cur.width, cur.height, &cur.pixels);
    let split = net.infer(&frame, &poses, &forces).expect("split");
    assert!(split.is_valid());
    for key in ["y_torch", "y_ort_split", "y_ort_full"] {
        let d = max_diff(&split.raw, &rows(&fx, key));
        assert!(
            d < TOL,
            "{}: tract encoder+head vs {key}: max |diff| {d:e}",
            dir.display()
        );
    }
    assert!(net.has_full(), "{}: full.onnx missing", dir.display());
    let full = net.infer_full(&frame, &poses, &forces).expect("full");
    for key in ["y_torch", "y_ort_full"] {
        let d = max_diff(&full.raw, &rows(&fx, key));
        assert!(
            d < TOL,
            "{}: tract full vs {key}: max |diff| {d:e}",
            dir.display()
        );
    }
    // The denormalised output agrees with PyTorch's (SI units: 1e-4 m, 1e-4 rad).
    let want = rows(&fx, "delta_torch");
    for (a, (got, want)) in split.delta.iter().zip(&want).enumerate() {
        for (k, (g, w)) in got.iter().zip(want).enumerate() {
            let d = (g - w).abs();
            assert!(d < TOL, "{}: delta[{a}][{k}] off by {d:e}", dir.display());
        }
    }
    // Running the same frame twice gives the same answer (reused state and tensors).
    assert_eq!(net.infer(&frame, &poses, &forces).expect("again"), split);
}

#[test]
fn tract_matches_pytorch_and_onnxruntime() {
    let dirs = models();
    assert!(!dirs.is_empty(), "no models/*/fixture/fixture.json found");
    for d in &dirs {
        check(d);
    }
}
