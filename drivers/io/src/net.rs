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
/// passed (at least `floor`), then makes the socket non-blocking again: the wait of an
/// emulator's real-time loop, on a read timeout instead of a sleep.
pub fn wait_readable(socket: &UdpSocket, wait: Duration, floor: Duration) -> io::Result<()> {
    socket.set_nonblocking(false)?;
    let waited = socket
        .set_read_timeout(Some(wait.max(floor)))
        .and_then(|()| {
            let mut probe = [0u8; 1];
            match socket.peek_from(&mut probe) {
                Ok(_) => Ok(()),
                Err(e) if would_block(&e) || ignorable(&e) => Ok(()),
                // Windows reports a datagram larger than the probe this way.
                Err(e) if e.raw_os_error() == Some(10040) => Ok(()),
                Err(e) => Err(e),
            }
        });
    socket.set_nonblocking(true)?;
    waited
}
