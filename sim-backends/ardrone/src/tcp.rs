//! The TCP clients of the video and control ports: non-blocking, each with its own queue of
//! bytes still to write, so a slow client never blocks `pump` (it is dropped instead).

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::fd::{AsFd, BorrowedFd};

/// One connected client.
#[derive(Debug)]
pub(crate) struct Client {
    stream: TcpStream,
    peer: SocketAddr,
    /// Bytes queued; `out[sent..]` are still to be written.
    out: Vec<u8>,
    sent: usize,
}

/// Clients of one port.
#[derive(Debug)]
pub(crate) struct Clients {
    listener: TcpListener,
    clients: Vec<Client>,
    /// Most clients served at once; more are refused (closed at once).
    max_clients: usize,
    /// Most bytes queued for one client before it counts as too slow and is dropped.
    max_backlog: usize,
    /// Room reserved in a new client's queue.
    capacity: usize,
}

impl Clients {
    pub(crate) fn new(
        listener: TcpListener,
        max_clients: usize,
        max_backlog: usize,
        capacity: usize,
    ) -> Self {
        Clients {
            listener,
            clients: Vec::with_capacity(max_clients),
            max_clients,
            max_backlog,
            capacity,
        }
    }

    /// The address the listener is bound to.
    pub(crate) fn local_addr(&self) -> io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// The listener, for a wait to watch for connections.
    pub(crate) fn listener_fd(&self) -> BorrowedFd<'_> {
        self.listener.as_fd()
    }

    /// Whether no client is connected.
    pub(crate) fn is_empty(&self) -> bool {
        self.clients.is_empty()
    }

    /// Whether some client has bytes still to write.
    pub(crate) fn has_backlog(&self) -> bool {
        self.clients.iter().any(|c| c.sent < c.out.len())
    }

    /// Accepts every pending connection; returns how many were accepted.
    ///
    /// # Errors
    /// A failure of the listener itself (not of one connection).
    pub(crate) fn accept(&mut self) -> io::Result<u64> {
        let mut accepted = 0;
        loop {
            match self.listener.accept() {
                Ok((stream, peer)) => {
                    if self.clients.len() >= self.max_clients {
                        // Refused: dropping the stream closes it.
                        continue;
                    }
                    if stream.set_nonblocking(true).is_err() {
                        continue;
                    }
                    // Frames and dumps are written whole; Nagle would only delay them.
                    let _ = stream.set_nodelay(true);
                    self.clients.push(Client {
                        stream,
                        peer,
                        out: Vec::with_capacity(self.capacity),
                        sent: 0,
                    });
                    accepted += 1;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(accepted),
                Err(e) if one_connection(&e) => {}
                // Out of descriptors or memory: leave the connection pending, try next pump.
                Err(e) if exhausted(&e) => return Ok(accepted),
                Err(e) => return Err(e),
            }
        }
    }

    /// Queues `bytes` for every client; returns to how many.
    pub(crate) fn broadcast(&mut self, bytes: &[u8]) -> u64 {
        for client in &mut self.clients {
            client.out.extend_from_slice(bytes);
        }
        self.clients.len() as u64
    }

    /// Queues what `write` appends for every client; returns to how many.
    pub(crate) fn broadcast_with(&mut self, mut write: impl FnMut(&mut Vec<u8>)) -> u64 {
        for client in &mut self.clients {
            write(&mut client.out);
        }
        self.clients.len() as u64
    }

    /// Reads and discards what clients sent, writes what the sockets take, and drops the
    /// clients that closed, failed or fell too far behind. Returns how many were dropped.
    pub(crate) fn service(&mut self) -> u64 {
        let before = self.clients.len();
        let max_backlog = self.max_backlog;
        self.clients
            .retain_mut(|client| client.service(max_backlog));
        (before - self.clients.len()) as u64
    }

    /// The connected clients' addresses.
    pub(crate) fn peers(&self) -> impl Iterator<Item = SocketAddr> + '_ {
        self.clients.iter().map(|c| c.peer)
    }
}

impl Client {
    /// `false` when the client must be dropped.
    fn service(&mut self, max_backlog: usize) -> bool {
        let mut scratch = [0u8; 256];
        loop {
            match self.stream.read(&mut scratch) {
                Ok(0) => return false,
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => return false,
            }
        }
        while let Some(pending) = self.out.get(self.sent..).filter(|p| !p.is_empty()) {
            match self.stream.write(pending) {
                Ok(0) => return false,
                Ok(n) => self.sent += n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => return false,
            }
        }
        if self.sent >= self.out.len() {
            self.out.clear();
            self.sent = 0;
        } else if self.sent > self.out.len() / 2 {
            // Keep the queue from creeping: move the unwritten tail to the front.
            self.out.drain(..self.sent);
            self.sent = 0;
        }
        self.out.len() - self.sent <= max_backlog
    }
}

/// Errors of `accept` that concern one connection, not the listener.
fn one_connection(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::Interrupted
            | io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::ConnectionRefused
            | io::ErrorKind::TimedOut
    )
}

/// Errors of `accept` that pass: out of memory, or (Linux errno) ENFILE, EMFILE, ENOBUFS.
fn exhausted(e: &io::Error) -> bool {
    e.kind() == io::ErrorKind::OutOfMemory
        || e.raw_os_error()
            .is_some_and(|code| matches!(code, 23 | 24 | 105))
}
