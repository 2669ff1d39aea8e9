//! The video stream (TCP 5555, `docs/protocols/ardrone.md` §4): PaVE frames off the socket, handed out
//! as H.264 payloads with their headers. No video decoding: feed the payloads to a decoder
//! (the IDR frames carry SPS and PPS first).

use core::net::SocketAddr;
use core::time::Duration;
use std::io::{ErrorKind as IoErrorKind, Read};
use std::net::TcpStream;

use crate::error::ArDroneError;
use crate::pave::{PaveHeader, PaveReader};

/// How long a read may block before [`VideoStream::read_frame`] gives up.
const DEFAULT_READ_TIMEOUT: Duration = Duration::from_secs(2);

/// A connected video stream.
#[derive(Debug)]
pub struct VideoStream {
    stream: TcpStream,
    reader: PaveReader,
    chunk: Box<[u8]>,
    /// Bytes read from the socket that the reader has not taken yet.
    backlog: usize,
    backlog_start: usize,
}

impl VideoStream {
    /// Connects to the drone's video port.
    ///
    /// # Errors
    /// [`ArDroneError::Io`] when the port does not accept the connection within `timeout`.
    pub fn connect(address: SocketAddr, timeout: Duration) -> Result<Self, ArDroneError> {
        let stream = TcpStream::connect_timeout(&address, timeout).map_err(ArDroneError::io(
            format!("connect to the video port {address}"),
        ))?;
        stream
            .set_read_timeout(Some(DEFAULT_READ_TIMEOUT))
            .map_err(ArDroneError::io("set the video socket's timeout"))?;
        Ok(VideoStream {
            stream,
            reader: PaveReader::new(),
            chunk: vec![0; 64 * 1024].into_boxed_slice(),
            backlog: 0,
            backlog_start: 0,
        })
    }

    /// Sets how long one read may block (default 2 s).
    ///
    /// # Errors
    /// [`ArDroneError::Io`] if the socket refuses it.
    pub fn set_read_timeout(&mut self, timeout: Duration) -> Result<(), ArDroneError> {
        self.stream
            .set_read_timeout(Some(timeout))
            .map_err(ArDroneError::io("set the video socket's timeout"))
    }

    /// Reads the next frame: its header, and its H.264 payload copied into `payload`
    /// (replacing what it held). Frames with a bad header are skipped and counted
    /// ([`errors`](VideoStream::errors)); the stream resynchronises on the next `PaVE`.
    ///
    /// # Errors
    /// [`ArDroneError::Io`] when the socket fails or stays silent beyond the read timeout;
    /// `Disconnected` when the drone closes it.
    pub fn read_frame(&mut self, payload: &mut Vec<u8>) -> Result<PaveHeader, ArDroneError> {
        loop {
            match self.reader.next_frame() {
                Some(Ok(frame)) => {
                    payload.clear();
                    payload.extend_from_slice(frame.payload);
                    return Ok(frame.header);
                }
                // A bad header: counted by the reader, which resynchronises.
                Some(Err(_)) => continue,
                None => {}
            }
            self.fill()?;
        }
    }

    /// Moves bytes from the socket into the reader.
    fn fill(&mut self) -> Result<(), ArDroneError> {
        if self.backlog == 0 {
            let n = loop {
                match self.stream.read(&mut self.chunk) {
                    Ok(0) => {
                        return Err(ArDroneError::Io {
                            operation: "read the video stream".to_string(),
                            source: std::io::Error::new(
                                IoErrorKind::UnexpectedEof,
                                "the drone closed the video stream",
                            ),
                        });
                    }
                    Ok(n) => break n,
                    Err(e) if e.kind() == IoErrorKind::Interrupted => {}
                    Err(e) => return Err(ArDroneError::io("read the video stream")(e)),
                }
            };
            self.backlog = n;
            self.backlog_start = 0;
        }
        let end = self.backlog_start + self.backlog;
        let taken = self
            .reader
            .push(self.chunk.get(self.backlog_start..end).unwrap_or(&[]));
        self.backlog -= taken;
        self.backlog_start += taken;
        Ok(())
    }

    /// Frames skipped for a bad header.
    pub fn errors(&self) -> u64 {
        self.reader.errors()
    }

    /// Bytes skipped while resynchronising.
    pub fn skipped_bytes(&self) -> u64 {
        self.reader.skipped_bytes()
    }
}
