//! Proof for the hard-loop rule "no allocation after start-up" for the URDF chain: a counting
//! global allocator around many calls of everything a controller cycle would call on it.
//! The description is read (and allocates) before counting starts.
//!
//! Only the measuring thread counts (the pattern of sim-hal's `arm_no_alloc` test): the test
//! harness's own threads allocate at moments that load decides.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell as StdCell;
use std::hint::black_box;

use hal::robot::{LoadOptions, RobotDescription, VS068_URDF};

struct Counting;

thread_local! {
    static COUNT_ON: StdCell<bool> = const { StdCell::new(false) };
    static COUNT: StdCell<u64> = const { StdCell::new(0) };
}

fn note() {
    // `try_with`: the allocator may run during thread teardown.
    let _ = COUNT_ON.try_with(|on| {
        if on.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards to the system allocator unchanged; the bookkeeping touches only
// const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on this thread.
fn count<R>(f: impl FnOnce() -> R) -> (u64, R) {
    COUNT.with(|c| c.set(0));
    COUNT_ON.with(|on| on.set(true));
    let r = f();
    COUNT_ON.with(|on| on.set(false));
    (COUNT.with(StdCell::get), r)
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
