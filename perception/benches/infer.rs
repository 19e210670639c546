//! Criterion benches of one perception frame with tract: preprocessing of a 640x480 frame, the
//! per-frame path with the target cached (encoder + head) and the full graph.
//!
//! `cargo bench -p perception --bench infer` (set `VSERVO_MODEL` to pick a model folder; defaults to
//! `models/definet-small`, else the first committed model). The comparison with onnxruntime is
//! `vservo bench infer`.

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use perception::model::{Definet, LoadOptions};
use perception::preprocess::{Frame, Preprocessor};

fn model_dir() -> PathBuf {
    if let Ok(p) = std::env::var("VSERVO_MODEL") {
        return p.into();
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models");
    let preferred = root.join("definet-small");
    if preferred.join("encoder.onnx").exists() {
        return preferred;
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&root)
        .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    dirs.retain(|d| d.join("encoder.onnx").exists());
    dirs.sort();
    dirs.into_iter().next().unwrap_or(preferred)
}

fn bench(c: &mut Criterion) {
    let dir = model_dir();
    let mut net = match Definet::load(
        &dir,
        &LoadOptions {
            full: true,
            threads: 1,
            ..LoadOptions::default()
        },
    ) {
        Ok(n) => n,
        Err(e) => {
            eprintln!("skipping: {e}");
            return;
        }
    };
    let [_, _, h, w] = net.spec().image.shape;
    let p = net.spec().preprocess.clone();
    let img: Vec<u8> = (0..w * h).map(|i| (i * 37 % 251) as u8).collect();
    let cam: Vec<u8> = (0..p.source_width * p.source_height)
        .map(|i| (i * 13 % 253) as u8)
        .collect();
    let poses = net.spec().poses.reference;
    let forces = [[0.0; 6]; 2];
    // The shipped model takes the wrench at the target's capture too (spec target_ft).
    net.set_target_with_forces(&Frame::new(w, h, &img), &forces)
        .expect("target");
    let mut pre = Preprocessor::new(&p, &net.spec().image, net.spec().roi_mask());
    let mut out = vec![0f32; w * h];
    let camf = Frame::new(p.source_width, p.source_height, &cam);
    c.bench_function("preprocess 640x480 -> model", |b| {
        b.iter(|| pre.run(black_box(&camf), &mut out).expect("frame"))
    });
    let f = Frame::new(w, h, &img);
    c.bench_function("tract per frame (target cached)", |b| {
        b.iter(|| net.infer(black_box(&f), &poses, &forces).expect("infer"))
    });
    c.bench_function("tract full graph", |b| {
        b.iter(|| {
            net.infer_full(black_box(&f), &poses, &forces)
                .expect("infer")
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
