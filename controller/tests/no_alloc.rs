//! `Teleop::step`, and a whole runtime cycle on simulated devices, perform no heap allocation:
//! counted by a global allocator that counts on the measuring thread only. The cycles cover every
//! branch the step takes: engaging, position and rate modes, camera yaw, drone take-off and
//! tracking, a watchdog fault, the reset, and the emergency stop.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, unsafe_code)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use common::Rig;
use tandem_controller::supervisor::Mode;
use tandem_hal::Vector3;
use tandem_sim::SimLink;

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCATIONS.load(Ordering::Relaxed) - before)
}

#[test]
fn the_control_cycle_does_not_allocate() {
    let mut rig = Rig::new(21);
    rig.run(100);
    let mut modes = Vec::new();
    // Each phase: stylus setting, cycles. Settings are made outside the counted region (the
    // test's own mutex is not the controller's).
    let phases: [(Vector3<f64>, f64, bool, usize); 5] = [
        (Vector3::new(0.01, 0.0, 0.0), 0.0, true, 500),
        (Vector3::new(-0.07, 0.02, 0.0), 0.0, true, 2000),
        (Vector3::new(0.0, 0.0, 0.01), 0.6, true, 2000),
        (Vector3::new(0.0, 0.0, 0.0), 0.0, false, 200),
        (Vector3::new(0.0, 0.0, 0.0), 0.0, true, 200),
    ];
    let mut total = 0;
    for (position, yaw, deadman, n) in phases {
        rig.hold(|s| {
            s.position = position;
            s.rpy = [0.0, 0.0, yaw];
            s.deadman = deadman;
        });
        let (mode, allocations) = counted(|| {
            let mut mode = Mode::Disengaged;
            for _ in 0..n {
                mode = rig.cycle().mode;
            }
            mode
        });
        total += allocations;
        modes.push(mode);
    }
    assert_eq!(
        modes,
        [
            Mode::Engaged,
            Mode::Engaged,
            Mode::Engaged,
            Mode::Disengaged,
            Mode::Engaged
        ]
    );

    // A watchdog fault, the emergency stop and the reset.
    rig.base.set_link(SimLink {
        frozen: true,
        ..SimLink::default()
    });
    let (mode, allocations) = counted(|| {
        let mut mode = Mode::Engaged;
        for _ in 0..100 {
            mode = rig.cycle().mode;
        }
        mode
    });
    assert_eq!(mode, Mode::Fault);
    total += allocations;
    rig.base.set_link(SimLink::default());
    let (modes_stop, allocations) = counted(|| {
        let stop = rig.cycle_with(true, false).mode;
        let held = rig.cycle_with(true, false).mode;
        let reset = rig.cycle_with(false, true).mode;
        [stop, held, reset]
    });
    assert_eq!(modes_stop, [Mode::EStop, Mode::EStop, Mode::Disengaged]);
    total += allocations;
    assert_eq!(total, 0, "the control cycle allocated {total} times");
}
