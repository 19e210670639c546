//! One 640 x 480 frame of a wrinkled cloth with both pads, noise included.

use criterion::{Criterion, criterion_group, criterion_main};
use sim_hal::camera::{Camera, CameraParams};
use sim_hal::cloth::{Cloth, ClothParams, PadPose};
use sim_hal::{PAD_A_REF_CELL_M, PAD_B_REF_CELL_M};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let mut cloth = Cloth::new(ClothParams::default(), 1).expect("default params are valid");
    let d = 0.004;
    let p = [
        PadPose::pressing_at([PAD_A_REF_CELL_M[0] + d, PAD_A_REF_CELL_M[1]], 0.0),
        PadPose::pressing_at([PAD_B_REF_CELL_M[0] - d, PAD_B_REF_CELL_M[1]], 0.0),
    ];
    for _ in 0..600 {
        cloth.step(0.001, &p);
    }
    let mut cam = Camera::new(CameraParams::default()).expect("default params are valid");
    let mut img = vec![0u8; cam.pixel_count()];
    let mut frame = 0u64;
    c.bench_function("camera_render_640x480", |b| {
        b.iter(|| {
            frame += 1;
            cam.render(&cloth, &p, frame, &mut img);
            black_box(img[1000])
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
