//! Test-only helpers shared by the tandem crates' tests.
//!
//! [`CountingAllocator`] proves a code path allocation-free: install it as the test binary's
//! global allocator, then wrap the path in [`counted`]:
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: tandem_test_support::CountingAllocator = tandem_test_support::CountingAllocator;
//!
//! let (_, allocations) = tandem_test_support::counted(|| teleop.step(&inputs, 1e-3));
//! assert_eq!(allocations, 0);
//! ```
//!
//! Only allocations made on the thread running `counted` are counted, so the other tests of the
//! binary, running in parallel, do not disturb the count.
//!
//! [`netns`] (Linux) sets up a throwaway network namespace with a veth pair for tests that put an
//! emulator behind a real interface. [`timing`] has the percentile and deadline helpers of the
//! wall-clock benchmarks.
// A global allocator is unsafe to implement; this crate is only ever a dev-dependency.
#![allow(unsafe_code)]

#[cfg(target_os = "linux")]
pub mod netns;
pub mod timing;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

/// The system allocator, counting allocations and reallocations made inside [`counted`].
#[derive(Clone, Copy, Debug, Default)]
pub struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to the system allocator; the counting touches only
// an atomic and a const-initialised thread-local, neither of which allocates.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn count() {
    // `try_with`: the thread-local may already be gone while a thread shuts down.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

/// Runs `f` and returns its result with the number of heap allocations it made on this thread
/// (zero unless [`CountingAllocator`] is the global allocator).
pub fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let result = f();
    COUNTING.with(|c| c.set(false));
    (result, ALLOCATIONS.load(Ordering::Relaxed) - before)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[global_allocator]
    static GLOBAL: CountingAllocator = CountingAllocator;

    #[test]
    fn counts_allocations_on_this_thread_only() {
        let (v, n) = counted(|| vec![1u8; 64]);
        assert_eq!((v.len(), n), (64, 1));
        let (_, n) = counted(|| 2 + 2);
        assert_eq!(n, 0);
        // Another thread allocating while this one counts is not counted.
        let start = std::sync::Arc::new(std::sync::Barrier::new(2));
        let done = std::sync::Arc::new(std::sync::Barrier::new(2));
        let worker = {
            let (start, done) = (start.clone(), done.clone());
            std::thread::spawn(move || {
                start.wait();
                for _ in 0..100 {
                    std::hint::black_box(vec![0u8; 8]);
                }
                done.wait();
            })
        };
        let (_, n) = counted(|| {
            start.wait();
            done.wait();
        });
        assert_eq!(n, 0);
        worker.join().unwrap();
    }
}
