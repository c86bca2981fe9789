//! A global allocator that counts the allocations a thread makes while it asks to be counted:
//! the zero-allocation tests of the agent's and the coordinator's loops declare it as their
//! binary's allocator (`#[global_allocator] static GLOBAL: CountingAllocator =
//! CountingAllocator;`) and count what a tick or a period allocates.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// The system allocator, counting.
pub struct CountingAllocator;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

/// Count (or stop counting) the allocations of the calling thread.
pub fn count_on_this_thread(on: bool) {
    COUNTING.with(|c| c.set(on));
}

/// The allocations counted since the last [`reset`].
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Start the count again from zero.
pub fn reset() {
    ALLOCATIONS.store(0, Ordering::Relaxed);
}

/// The allocations each of `calls` calls of `call` makes on this thread (given the call's
/// number): the probe that measures what a library allocates per send beside the loop that
/// sends. `Err` says the count is not a whole number per call.
pub fn per_call(calls: u64, mut call: impl FnMut(u64)) -> Result<u64, String> {
    let before = allocations();
    count_on_this_thread(true);
    for number in 0..calls {
        call(number);
    }
    count_on_this_thread(false);
    let counted = allocations() - before;
    if !counted.is_multiple_of(calls) {
        return Err(format!(
            "allocations per call are not a whole number: {counted} in {calls}"
        ));
    }
    Ok(counted / calls.max(1))
}

fn note_allocation() {
    if COUNTING.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: every call is passed on to the system allocator unchanged; only a counter is added.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}
