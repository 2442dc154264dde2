//! End-to-end tests of the serial path (`carpal devsim` on a pty, `carpal serve --device
//! serial:…`). They run on the wall clock, so they are a test binary of their own: cargo runs
//! test binaries one after another, and these never share the CPU with the virtual-clock
//! sessions of `tests/e2e`, which would starve the emulator's 1 kHz loop on a 2-core machine.
//! Within this binary they also run one at a time.
//!
//! The binary counts allocations per thread (as `control/tests/no_alloc.rs` does), so that the
//! tests that drive a `SerialDevice` as the control thread does can check that it neither
//! allocates nor frees, reconnecting included.

#[allow(dead_code)] // the shared harness; these tests use part of it
#[path = "../e2e/app.rs"]
mod app;
mod serial;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Per thread, so that the harness's and the device's other threads do not count.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
}

// SAFETY: every call goes to the system allocator unchanged; counting touches no memory of its
// own but a const thread-local.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // Freeing counts too: it takes the allocator's locks as allocating does.
        count();
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// `f`'s result, and how many times it allocated, reallocated or freed on this thread.
fn allocations_during<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = ALLOCATIONS.with(Cell::get);
    let r = f();
    (r, ALLOCATIONS.with(Cell::get) - before)
}
