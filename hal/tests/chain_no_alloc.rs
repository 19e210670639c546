//! Proof for the hard-loop rule "no allocation after start-up" for the URDF chain: a counting
//! global allocator around many calls of everything a controller cycle would call on it.
//! The description is read (and allocates) before counting starts.
//!
//! Only the measuring thread counts (`hal::alloc_count`): the test harness's own threads
//! allocate at moments that load decides.

use std::hint::black_box;

use hal::alloc_count::allocations_during;
use hal::robot::{LoadOptions, RobotDescription, VS068_URDF};

#[global_allocator]
static GLOBAL: hal::alloc_count::Counting = hal::alloc_count::Counting;

/// Allocations made by `f` on this thread, and its result.
fn count<R>(f: impl FnOnce() -> R) -> (u64, R) {
    let mut r = None;
    let n = allocations_during(|| r = Some(f()));
    (n, r.expect("f ran"))
}

#[test]
fn chain_calls_do_not_allocate() {
    let d = RobotDescription::from_urdf(
        VS068_URDF,
        "vs068.urdf",
        "base_link",
        "flange",
        &LoadOptions::default(),
    )
    .expect("vs068");
    let chain = d
        .chain::<6>()
        .expect("6")
        .with_mounting(nalgebra::Isometry3::translation(0.1, 0.2, 0.3));

    // The counter works: one deliberate allocation is seen.
    let (n, v) = count(|| black_box(Vec::<u8>::with_capacity(16)));
    drop(v);
    assert_eq!(n, 1, "the counting allocator must see a Vec's allocation");

    let (n, acc) = count(|| {
        let mut acc = 0.0;
        for k in 0..20_000u32 {
            let s = f64::from(k) * 1e-4;
            let q = black_box([s.sin(), 0.5 + 0.1 * s.cos(), 1.6, s, 1.0, -s]);
            let q = chain.clamp(&q);
            let t = chain.fk(&q);
            let (t2, j) = chain.fk_and_jacobian(&q);
            let j2 = chain.jacobian(&q);
            let pose = chain.pose(&q);
            acc += t.translation.x + t2.translation.y + j[(0, 1)] + j2[(5, 5)] + pose.rot_rad[2];
            acc += f64::from(u8::from(chain.contains(&q)));
        }
        acc
    });
    assert!(acc.is_finite());
    assert_eq!(n, 0, "chain calls allocated {n} times in 20000 cycles");
}
