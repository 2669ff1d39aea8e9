//! Waiting on shared state that an I/O thread updates, for tests and tools (never for the
//! control cycle).

use core::time::Duration;

use parking_lot::{Condvar, Mutex};

/// How many `idle` periods a wait lasts at most in all.
const BUDGET_IDLES: u32 = 20;

/// Blocks until `done` holds for the guarded state, re-checking on
/// every notification of `changed`. Returns `false` when nothing changed for `idle`, or after
/// 20 `idle`s in all (changes that keep coming without `done` ever holding must not wait
/// forever either). Wall time.
#[allow(clippy::disallowed_methods)] // A wall-clock guard for tests and tools only.
pub fn wait_until<T>(
    state: &Mutex<T>,
    changed: &Condvar,
    idle: Duration,
    mut done: impl FnMut(&T) -> bool,
) -> bool {
    let give_up = std::time::Instant::now() + idle.saturating_mul(BUDGET_IDLES);
    let mut guard = state.lock();
    loop {
        if done(&guard) {
            return true;
        }
        if changed.wait_for(&mut guard, idle).timed_out() || std::time::Instant::now() >= give_up {
            return done(&guard);
        }
    }
}
