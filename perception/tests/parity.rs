//! Each runtime's outputs equal PyTorch's and onnxruntime's within 1e-4, for every committed
//! model; and the two runtimes agree with each other on frames the fixture does not hold.
//!
//! Each `models/<name>/fixture/` holds two images, poses, forces and the outputs that
//! `training/fixture.py` recorded with PyTorch (the checkpoint) and onnxruntime (encoder + head and
//! the full graph) at export time.
//!
//! The onnxruntime runtime (feature `onnxruntime`) needs its shared library
//! (`perception::runtime::onnxruntime_library` says where it is looked for; `scripts/test.sh`
//! installs the wheel into `.venv`). Without it these tests say why and pass, unless
//! `VSERVO_REQUIRE_ONNXRUNTIME=1`, which makes a missing library a failure.

use std::path::{Path, PathBuf};

use perception::cli_infer::read_png_gray;
use perception::model::{Definet, LoadOptions, ModelError};
use perception::preprocess::Frame;
use perception::runtime::Runtime;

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

/// The model in `dir` on `runtime`, or `None` (said why) when onnxruntime's library cannot be
/// had and it is not required.
fn load(dir: &Path, runtime: Runtime) -> Option<Definet> {
    let options = LoadOptions {
        full: true,
        threads: 1,
        runtime,
        ..LoadOptions::default()
    };
    match Definet::load(dir, &options) {
        Ok(n) => Some(n),
        Err(e @ (ModelError::Library { .. } | ModelError::NotBuilt { .. }))
            if std::env::var("VSERVO_REQUIRE_ONNXRUNTIME").as_deref() != Ok("1") =>
        {
            eprintln!(
                "skipping the {runtime} parity check: {e} (VSERVO_REQUIRE_ONNXRUNTIME=1 makes this a failure)"
            );
            None
        }
        Err(e) => panic!("{} on {runtime}: {e}", dir.display()),
    }
}

fn check(dir: &Path, runtime: Runtime) {
    let fx: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("fixture/fixture.json")).expect("fixture.json"),
    )
    .expect("fixture.json parses");
    let Some(mut net) = load(dir, runtime) else {
        return;
    };
    assert_eq!(net.runtime(), runtime);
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
            "{}: {runtime} encoder+head vs {key}: max |diff| {d:e}",
            dir.display()
        );
    }
    assert!(net.has_full(), "{}: full.onnx missing", dir.display());
    let full = net.infer_full(&frame, &poses, &forces).expect("full");
    for key in ["y_torch", "y_ort_full"] {
        let d = max_diff(&full.raw, &rows(&fx, key));
        assert!(
            d < TOL,
            "{}: {runtime} full vs {key}: max |diff| {d:e}",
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
        check(d, Runtime::Tract);
    }
}

#[test]
fn the_onnxruntime_runtime_matches_pytorch_and_onnxruntime() {
    if !Runtime::Onnxruntime.is_built() {
        eprintln!("skipping: perception was built without the `onnxruntime` feature");
        return;
    }
    for d in &models() {
        check(d, Runtime::Onnxruntime);
    }
}

/// A frame of smooth gradients and a seeded speckle: not one the fixture holds.
fn frame(width: usize, height: usize, seed: u64) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..width * height)
        .map(|i| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let (u, v) = (i % width, i / width);
            ((u * 255 / width + v * 128 / height) as u64 / 2 + (x & 63)) as u8
        })
        .collect()
}

#[test]
fn the_runtimes_agree_on_new_frames() {
    if !Runtime::Onnxruntime.is_built() {
        eprintln!("skipping: perception was built without the `onnxruntime` feature");
        return;
    }
    for d in &models() {
        let Some(mut ort) = load(d, Runtime::Onnxruntime) else {
            return;
        };
        let mut tract = load(d, Runtime::Tract).expect("tract always loads");
        let (w, h) = (640, 480);
        let target = frame(w, h, 1);
        let forces = [
            [1.0, -2.0, 30.0, 0.1, -0.2, 0.05],
            [0.5, 1.5, 28.0, -0.1, 0.0, 0.02],
        ];
        for net in [&mut tract, &mut ort] {
            net.set_target_with_forces(&Frame::new(w, h, &target), &forces)
                .expect("target");
        }
        let poses = [
            [0.4, 0.2, 0.3, 3.1, 0.0, 0.1],
            [0.4, -0.2, 0.3, 3.1, 0.0, -0.1],
        ];
        for seed in 2..6 {
            let px = frame(w, h, seed);
            let f = Frame::new(w, h, &px);
            let a = tract.infer(&f, &poses, &forces).expect("tract");
            let b = ort.infer(&f, &poses, &forces).expect("onnxruntime");
            let fa = tract.infer_full(&f, &poses, &forces).expect("tract full");
            let fb = ort
                .infer_full(&f, &poses, &forces)
                .expect("onnxruntime full");
            for (x, y, what) in [
                (&a, &b, "split"),
                (&fa, &fb, "full"),
                (&a, &fb, "split/full"),
            ] {
                let mut m = 0.0f32;
                for (p, q) in x.raw.iter().flatten().zip(y.raw.iter().flatten()) {
                    m = m.max((p - q).abs());
                }
                assert!(
                    f64::from(m) < TOL,
                    "{} frame {seed}, {what}: tract and onnxruntime differ by {m:e}",
                    d.display()
                );
            }
        }
    }
}
