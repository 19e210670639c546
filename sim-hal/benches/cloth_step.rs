//! One control period (1 ms) of the cloth, pressed and wrinkled, as the world steps it.
//!
//! The cloth substeps at 500 Hz, so one call in two runs a substep: the figure is the mean cost
//! per control period, which is what a lockstep world pays per cycle.

use criterion::{Criterion, criterion_group, criterion_main};
use sim_hal::cloth::{Cloth, ClothParams, PadPose};
use sim_hal::{PAD_A_REF_CELL_M, PAD_B_REF_CELL_M};
use std::hint::black_box;

fn pads(inward_m: f64) -> [PadPose; 2] {
    [
        PadPose::pressing_at([PAD_A_REF_CELL_M[0] + inward_m, PAD_A_REF_CELL_M[1]], 0.0),
        PadPose::pressing_at([PAD_B_REF_CELL_M[0] - inward_m, PAD_B_REF_CELL_M[1]], 0.0),
    ]
}

fn bench(c: &mut Criterion) {
    let mut cloth = Cloth::new(ClothParams::default(), 1).expect("default params are valid");
    for k in 0..600 {
        cloth.step(0.001, &pads(0.004 * (k.min(400) as f64 / 400.0)));
    }
    let p = pads(0.004);
    c.bench_function("cloth_control_period_1ms", |b| {
        b.iter(|| {
            cloth.step(black_box(0.001), &p);
            black_box(cloth.pad_force_cell(0))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
