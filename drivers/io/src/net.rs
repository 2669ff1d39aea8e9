//! Socket helpers the wire-level emulators share.

use core::time::Duration;
use std::io;
use std::net::UdpSocket;

/// Nothing to read now (a non-blocking socket, or a read timeout that ran out).
pub fn would_block(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

/// Errors of one datagram, not of the socket: an ICMP error of an earlier send (Windows
/// reports it on the next receive) or an interrupted call.
pub fn ignorable(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::Interrupted
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::ConnectionRefused
    )
}

/// Blocks until a datagram waits on `socket` (it is left for the next read) or `wait` has
/// passed (at least `floor`): the wait of an emulator's real-time loop. `ppoll` takes its
/// timeout on the high-resolution timer, so a 1 ms wait lasts about 1 ms; a socket read
/// timeout would be rounded up to the kernel's tick (4 ms here).
pub fn wait_readable(socket: &UdpSocket, wait: Duration, floor: Duration) -> io::Result<()> {
    use nix::poll::{PollFd, PollFlags, ppoll};
    use nix::sys::time::TimeSpec;
    use std::os::fd::AsFd;

    let timeout = TimeSpec::from_duration(wait.max(floor));
    let mut fds = [PollFd::new(socket.as_fd(), PollFlags::POLLIN)];
    match ppoll(&mut fds, Some(timeout), None) {
        Ok(_) | Err(nix::errno::Errno::EINTR) => Ok(()),
        Err(errno) => Err(io::Error::from(errno)),
    }
}
