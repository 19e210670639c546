//! The counting allocator behind every "no allocation after start-up" test of the workspace.
//!
//! A test binary installs it as its global allocator and measures a closure:
//! ```ignore
//! #[global_allocator]
//! static ALLOC: hal::alloc_count::Counting = hal::alloc_count::Counting;
//! let n = hal::alloc_count::allocations_during(|| { /* cycles of the hard loop */ });
//! assert_eq!(n, 0);
//! ```
//! Only the thread that measures counts: a test harness's own threads allocate when they block
//! on results, at moments that load decides. Allocations, zeroed allocations and reallocations
//! count; frees do not. It forwards everything to the system allocator unchanged.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// The counting global allocator (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct Counting;

thread_local! {
    static COUNT_ON: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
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

/// Runs `f` and returns how many allocations this thread made during it (0 when [`Counting`]
/// is not the global allocator).
pub fn allocations_during(f: impl FnOnce()) -> u64 {
    COUNT.with(|c| c.set(0));
    COUNT_ON.with(|on| on.set(true));
    f();
    COUNT_ON.with(|on| on.set(false));
    COUNT.with(|c| c.get())
}
