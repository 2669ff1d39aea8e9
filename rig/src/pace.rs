//! Waiting for a deadline on the drivers' clock with an absolute kernel deadline
//! (`clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`), so that being preempted between
//! computing the wait and sleeping does not make the wake-up late. [`sleep_until`] is the
//! sleep of [`crate::Rig::run`]'s real-time pacer, public so that a bare loop can be measured
//! with the very same wait (`sim-backends/rig/examples/wire_latency.rs`).

use tandem_hal::{Clock, MonoTime, MonotonicClock};

/// Sleeps until `deadline` on `clock`; returns at once when it has passed.
pub fn sleep_until(clock: &MonotonicClock, deadline: MonoTime) {
    use nix::sys::time::TimeSpec;
    use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};

    let now = clock.now();
    let Some(wait) = deadline.checked_duration_since(now) else {
        return;
    };
    if wait.is_zero() {
        return;
    }
    // The tandem clock and CLOCK_MONOTONIC tick together; read both to map the deadline.
    let Ok(kernel_now) = clock_gettime(ClockId::CLOCK_MONOTONIC) else {
        return;
    };
    let target = kernel_now + TimeSpec::from_duration(wait);
    // EINTR (a signal, Ctrl-C): return early; the caller re-checks its deadline and its stop flag.
    let _ = clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &target,
    );
}
