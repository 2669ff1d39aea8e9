//! Waiting for input until an absolute deadline: the wait of every emulator's and driver's
//! real-time loop.
//!
//! A loop that computes "how long until the next deadline" and hands that to a relative wait
//! is late by however long it was preempted between the two; and a socket read timeout
//! (`SO_RCVTIMEO`) is rounded up to the kernel's tick, 4 ms on these machines, so a 0.9 ms wait
//! lasts 8 ms. [`DeadlineWait`] arms a `timerfd` with `TFD_TIMER_ABSTIME` on `CLOCK_MONOTONIC`
//! at the deadline and polls it together with the loop's sockets (`ppoll`, high-resolution
//! timers): the loop wakes when input arrives or when the deadline comes, whichever is first,
//! and a preemption before the call only shortens the wait.
//!
//! Deadlines are on the caller's [`Clock`]. The clock is read once, next to `CLOCK_MONOTONIC`,
//! to map the deadline onto the kernel's time line; both advance together (the monotonic clock
//! of this project is `CLOCK_MONOTONIC` with an epoch), so the mapping holds for the whole wait.

use core::time::Duration;
use std::io;
use std::os::fd::{AsFd, BorrowedFd};

use nix::poll::{PollFd, PollFlags, ppoll};
use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};
use nix::time::clock_gettime;

use tandem_hal::{Clock, MonoTime};

/// How many inputs one wait can watch (the emulators watch at most four sockets).
pub const MAX_INPUTS: usize = 7;

/// Why a [`DeadlineWait`] returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Woke {
    /// At least one input is readable (or has an error or hang-up waiting to be read).
    Input,
    /// The deadline came (or had passed) with no input waiting.
    Deadline,
    /// A signal interrupted the wait: the caller re-checks its stop flag and its deadline.
    Interrupted,
}

/// A reusable absolute-deadline wait (one `timerfd`, created once; no allocation per wait).
#[derive(Debug)]
pub struct DeadlineWait {
    timer: TimerFd,
}

impl DeadlineWait {
    /// Creates the timer.
    ///
    /// # Errors
    /// The `timerfd_create` error (out of file descriptors, say).
    pub fn new() -> io::Result<Self> {
        let timer = TimerFd::new(
            ClockId::CLOCK_MONOTONIC,
            TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC,
        )
        .map_err(io::Error::from)?;
        Ok(DeadlineWait { timer })
    }

    /// Blocks until one of `inputs` is readable or `deadline` on `clock` comes. A deadline that
    /// has passed still looks at the inputs once, without blocking. Readable inputs are left for
    /// the caller to read.
    ///
    /// # Errors
    /// More than [`MAX_INPUTS`] inputs (`InvalidInput`), or the `timerfd_settime`/`ppoll`
    /// error.
    pub fn until(
        &mut self,
        inputs: &[BorrowedFd<'_>],
        clock: &dyn Clock,
        deadline: MonoTime,
    ) -> io::Result<Woke> {
        let now = clock.now();
        let kernel_now = kernel_now()?;
        let left = deadline.saturating_duration_since(now);
        self.wait(inputs, kernel_now, left)
    }

    /// Blocks until one of `inputs` is readable or `wait` has passed since the call, the end
    /// being fixed on `CLOCK_MONOTONIC` at once (a zero `wait` only looks).
    ///
    /// # Errors
    /// As [`until`](Self::until).
    pub fn for_at_most(&mut self, inputs: &[BorrowedFd<'_>], wait: Duration) -> io::Result<Woke> {
        let kernel_now = kernel_now()?;
        self.wait(inputs, kernel_now, wait)
    }

    /// Waits for `inputs` until `kernel_now + left` on `CLOCK_MONOTONIC`.
    fn wait(
        &mut self,
        inputs: &[BorrowedFd<'_>],
        kernel_now: TimeSpec,
        left: Duration,
    ) -> io::Result<Woke> {
        let n = inputs.len();
        if n > MAX_INPUTS {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("a deadline wait watches at most {MAX_INPUTS} inputs, not {n}"),
            ));
        }
        if !left.is_zero() {
            self.timer
                .set(
                    Expiration::OneShot(kernel_now + TimeSpec::from_duration(left)),
                    TimerSetTimeFlags::TFD_TIMER_ABSTIME,
                )
                .map_err(io::Error::from)?;
        }
        let timer = self.timer.as_fd();
        let mut fds: [PollFd<'_>; MAX_INPUTS + 1] = core::array::from_fn(|i| match inputs.get(i) {
            Some(fd) => PollFd::new(*fd, PollFlags::POLLIN),
            None => PollFd::new(timer, PollFlags::POLLIN),
        });
        let watched = fds.get_mut(..=n).unwrap_or_default();
        // A passed deadline polls without blocking; otherwise the armed timer ends the wait.
        let timeout = left
            .is_zero()
            .then(|| TimeSpec::from_duration(Duration::ZERO));
        poll_once(watched, n, timeout)
    }
}

fn kernel_now() -> io::Result<TimeSpec> {
    clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).map_err(io::Error::from)
}

/// One `ppoll` over `fds`, whose last entry (index `n`) is the timer.
fn poll_once(fds: &mut [PollFd<'_>], n: usize, timeout: Option<TimeSpec>) -> io::Result<Woke> {
    match ppoll(fds, timeout, None) {
        Ok(_) => {}
        Err(nix::errno::Errno::EINTR) => return Ok(Woke::Interrupted),
        Err(errno) => return Err(io::Error::from(errno)),
    }
    let ready = PollFlags::POLLIN | PollFlags::POLLERR | PollFlags::POLLHUP;
    let input = fds
        .iter()
        .take(n)
        .any(|fd| fd.revents().is_some_and(|r| r.intersects(ready)));
    Ok(if input { Woke::Input } else { Woke::Deadline })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::disallowed_methods)]
mod tests {
    use super::*;
    use std::net::UdpSocket;
    use tandem_hal::{ManualClock, MonotonicClock};

    fn pair() -> (UdpSocket, UdpSocket) {
        let a = UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = UdpSocket::bind("127.0.0.1:0").unwrap();
        a.connect(b.local_addr().unwrap()).unwrap();
        (a, b)
    }

    #[test]
    fn input_waiting_wakes_at_once_and_is_left_unread() {
        let (a, b) = pair();
        a.send(b"x").unwrap();
        let mut wait = DeadlineWait::new().unwrap();
        let clock = MonotonicClock::new();
        // A deadline an hour away: only the datagram can end this wait.
        let deadline = clock.now() + Duration::from_secs(3600);
        // The datagram may still be on its way through loopback: wait until it is seen.
        let woke = wait.until(&[b.as_fd()], &clock, deadline).unwrap();
        assert_eq!(woke, Woke::Input);
        let mut buf = [0u8; 4];
        assert_eq!(b.recv(&mut buf).unwrap(), 1);
    }

    #[test]
    fn a_passed_deadline_only_looks() {
        let (_a, b) = pair();
        let mut wait = DeadlineWait::new().unwrap();
        let clock = ManualClock::new();
        clock.advance(Duration::from_secs(1));
        let woke = wait.until(&[b.as_fd()], &clock, MonoTime::ZERO).unwrap();
        assert_eq!(woke, Woke::Deadline);
    }

    #[test]
    fn the_deadline_ends_a_wait_with_no_input() {
        let (_a, b) = pair();
        let mut wait = DeadlineWait::new().unwrap();
        let clock = MonotonicClock::new();
        let deadline = clock.now() + Duration::from_millis(2);
        assert_eq!(
            wait.until(&[b.as_fd()], &clock, deadline).unwrap(),
            Woke::Deadline
        );
        // Never early: the timer is absolute on the same time line as the clock.
        assert!(clock.now() >= deadline);
        // The timer re-arms: a second wait also ends at its own deadline.
        let deadline = clock.now() + Duration::from_millis(1);
        assert_eq!(
            wait.for_at_most(&[], Duration::from_millis(1)).unwrap(),
            Woke::Deadline
        );
        assert!(clock.now() >= deadline);
    }

    #[test]
    fn too_many_inputs_is_an_error_not_a_panic() {
        let sockets: Vec<UdpSocket> = (0..=MAX_INPUTS)
            .map(|_| UdpSocket::bind("127.0.0.1:0").unwrap())
            .collect();
        let fds: Vec<BorrowedFd<'_>> = sockets.iter().map(AsFd::as_fd).collect();
        let mut wait = DeadlineWait::new().unwrap();
        let e = wait.for_at_most(&fds, Duration::ZERO).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("at most 7"), "{e}");
    }
}
