//! The driver: the bring-up over `serialport` and the [`Session`] on the port, as a
//! [`HapticDevice`].

use core::time::Duration;
use std::io::{ErrorKind as IoErrorKind, Read, Write};
use std::path::Path;
use std::sync::Arc;

use parking_lot::Mutex;
use serialport::{ClearBuffer, DataBits, FlowControl, Parity, SerialPort, StopBits, TTYPort};
use tandem_hal::{
    Clock, ErrorType, HapticDevice, HapticInfo, HapticSample, MonotonicClock, Vector3,
};
use tandem_io::{StopSignal, Worker};

use super::codec::{GripButtons, Leds};
use super::config::FalconConfig;
use super::error::{BringUpStep, FalconError};
use super::session::{FalconStats, Session};

/// The handshake the host sends (`docs/protocols/haptics.md` §1.2, step 6).
pub const HANDSHAKE: [u8; 3] = [0x0A, 0x43, 0x0D];
/// The Falcon's answer to [`HANDSHAKE`] (the FTDI status bytes of the libusb path are stripped
/// by `ftdi_sio`).
pub const HANDSHAKE_REPLY: [u8; 4] = [0x0A, 0x44, 0x2C, 0x0D];
/// The firmware-mode request, answered by the same byte (step 8).
pub const FIRMWARE_MODE: u8 = 0x41;
/// The firmware is written in chunks of this many bytes, each echoed (step 9).
pub const FIRMWARE_CHUNK: usize = 62;
/// Baud rate of the handshake (step 3).
pub const HANDSHAKE_BAUD: u32 = 9600;
/// Baud rate of the firmware upload: the FTD2XX path's 140000; `ftdi_sio` picks divisor 0x15
/// (≈142857 baud), as the libusb path does (step 7).
pub const FIRMWARE_BAUD: u32 = 140_000;
/// Baud rate of normal mode: divisor 2 of the FTDI's 3 MHz (step 10).
pub const NORMAL_BAUD: u32 = 1_500_000;

/// How the bring-up went.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BringUpReport {
    /// Whether the modem lines (RTS, DTR) could be set: true on the FTDI; a pseudo-terminal
    /// has none.
    pub modem_lines: bool,
    /// Whether the FTDI latency timer was set through sysfs (`latency_timer` of the
    /// `ttyUSB*`); false on ports without one.
    pub latency_timer: bool,
    /// Handshake attempts made in the successful load.
    pub handshake_attempts: u32,
    /// Firmware loads tried (1 when the first succeeded).
    pub firmware_attempts: u32,
    /// Firmware bytes uploaded.
    pub firmware_bytes: usize,
    /// Normal-mode packets sent until the first valid answer.
    pub normal_mode_attempts: u32,
}

/// The port with its path and a receive buffer.
struct Link {
    port: TTYPort,
    path: String,
    rx: [u8; 256],
}

impl Link {
    fn port_error(&self, operation: &'static str) -> impl FnOnce(serialport::Error) -> FalconError {
        let path = self.path.clone();
        move |source| FalconError::Port {
            operation,
            path,
            source,
        }
    }

    fn io_error(&self, step: BringUpStep) -> impl FnOnce(std::io::Error) -> FalconError {
        let path = self.path.clone();
        move |source| FalconError::Io { step, path, source }
    }

    /// Reads what arrives within `timeout`: `Ok(0)` when nothing did.
    fn read_some(&mut self, timeout: Duration) -> Result<usize, IoErrorKind> {
        if self.port.set_timeout(timeout).is_err() {
            return Err(IoErrorKind::Other);
        }
        loop {
            match self.port.read(&mut self.rx) {
                // A tty read of 0 bytes is end of file: the other side hung up.
                Ok(0) => return Err(IoErrorKind::UnexpectedEof),
                Ok(n) => return Ok(n),
                Err(e) if e.kind() == IoErrorKind::Interrupted => {}
                Err(e) if matches!(e.kind(), IoErrorKind::TimedOut | IoErrorKind::WouldBlock) => {
                    return Ok(0);
                }
                Err(e) => return Err(e.kind()),
            }
        }
    }

    fn received(&self, n: usize) -> &[u8] {
        self.rx.get(..n).unwrap_or(&[])
    }

    /// Writes a whole packet; `Err` only when the link is gone.
    fn send(&mut self, bytes: &[u8], timeout: Duration) -> Result<bool, IoErrorKind> {
        if self.port.set_timeout(timeout).is_err() {
            return Err(IoErrorKind::Other);
        }
        match self.port.write_all(bytes) {
            Ok(()) => Ok(true),
            Err(e) if matches!(e.kind(), IoErrorKind::TimedOut | IoErrorKind::WouldBlock) => {
                Ok(false)
            }
            Err(e) if e.kind() == IoErrorKind::Interrupted => Ok(false),
            Err(e) => Err(e.kind()),
        }
    }

    /// Reads until `done` holds for the bytes collected (at most 64) or a read times out.
    fn read_until(
        &mut self,
        timeout: Duration,
        step: BringUpStep,
        done: impl Fn(&[u8]) -> bool,
    ) -> Result<(bool, Vec<u8>), FalconError> {
        let mut got = Vec::with_capacity(16);
        while got.len() < 64 {
            let n = self.read_some(timeout).map_err(|kind| FalconError::Io {
                step,
                path: self.path.clone(),
                source: kind.into(),
            })?;
            if n == 0 {
                break;
            }
            got.extend_from_slice(self.received(n));
            if done(&got) {
                return Ok((true, got));
            }
        }
        Ok((false, got))
    }

    fn write_step(
        &mut self,
        bytes: &[u8],
        timeout: Duration,
        step: BringUpStep,
    ) -> Result<(), FalconError> {
        self.port
            .set_timeout(timeout)
            .map_err(self.port_error("set the timeout"))?;
        self.port.write_all(bytes).map_err(self.io_error(step))
    }
}

fn tail(bytes: &[u8]) -> Vec<u8> {
    bytes
        .get(bytes.len().saturating_sub(8)..)
        .unwrap_or(&[])
        .to_vec()
}

/// Sets the FTDI latency timer through sysfs, best effort (`docs/protocols/haptics.md` §1.2, option (b)).
fn set_latency_timer(path: &str, ms: u8) -> bool {
    let Ok(real) = std::fs::canonicalize(path) else {
        return false;
    };
    let Some(name) = real.file_name() else {
        return false;
    };
    let sysfs = Path::new("/sys/bus/usb-serial/devices")
        .join(name)
        .join("latency_timer");
    std::fs::write(sysfs, format!("{ms}\n")).is_ok()
}

/// One firmware load: `docs/protocols/haptics.md` §1.2 steps 1–10.
fn load_firmware(
    link: &mut Link,
    config: &FalconConfig,
    firmware: &[u8],
) -> Result<BringUpReport, FalconError> {
    let reply = config.reply();
    let mut report = BringUpReport::default();
    // Steps 1–5.
    link.port
        .clear(ClearBuffer::All)
        .map_err(link.port_error("purge"))?;
    report.latency_timer = set_latency_timer(&link.path, 16);
    link.port
        .set_baud_rate(HANDSHAKE_BAUD)
        .map_err(link.port_error("set 9600 baud"))?;
    link.port
        .set_data_bits(DataBits::Eight)
        .and_then(|()| link.port.set_parity(Parity::None))
        .and_then(|()| link.port.set_stop_bits(StopBits::One))
        .and_then(|()| link.port.set_flow_control(FlowControl::None))
        .map_err(link.port_error("set 8N1 without flow control"))?;
    // A pseudo-terminal has no modem lines: they are best effort, and reported.
    report.modem_lines = link.port.write_request_to_send(false).is_ok()
        && link.port.write_data_terminal_ready(false).is_ok()
        && link.port.write_data_terminal_ready(true).is_ok();

    // Step 6.
    let mut last = Vec::new();
    let mut answered = false;
    for attempt in 1..=config.handshake_attempts {
        report.handshake_attempts = attempt;
        link.port
            .clear(ClearBuffer::Input)
            .map_err(link.port_error("purge"))?;
        link.write_step(&HANDSHAKE, reply, BringUpStep::Handshake)?;
        let (ok, got) = link.read_until(reply, BringUpStep::Handshake, |b| {
            b.windows(HANDSHAKE_REPLY.len())
                .any(|w| w == HANDSHAKE_REPLY)
        })?;
        if ok {
            answered = true;
            break;
        }
        last = got;
    }
    if !answered {
        return Err(FalconError::NoAnswer {
            step: BringUpStep::Handshake,
            attempts: config.handshake_attempts,
            last: tail(&last),
        });
    }

    // Steps 7–8.
    if report.modem_lines {
        report.modem_lines = link.port.write_data_terminal_ready(false).is_ok();
    }
    link.port
        .set_baud_rate(FIRMWARE_BAUD)
        .map_err(link.port_error("set the firmware baud rate"))?;
    link.port
        .clear(ClearBuffer::Input)
        .map_err(link.port_error("purge"))?;
    link.write_step(&[FIRMWARE_MODE], reply, BringUpStep::FirmwareMode)?;
    let (ok, got) = link.read_until(reply, BringUpStep::FirmwareMode, |b| {
        b.last() == Some(&FIRMWARE_MODE)
    })?;
    if !ok {
        return Err(FalconError::NoAnswer {
            step: BringUpStep::FirmwareMode,
            attempts: 1,
            last: tail(&got),
        });
    }

    // Step 9.
    for (index, chunk) in firmware.chunks(FIRMWARE_CHUNK).enumerate() {
        let offset = index * FIRMWARE_CHUNK;
        link.write_step(chunk, reply, BringUpStep::FirmwareUpload)?;
        let (ok, echo) = link.read_until(reply, BringUpStep::FirmwareUpload, |b| {
            b.len() >= chunk.len()
        })?;
        if !ok {
            return Err(FalconError::NoAnswer {
                step: BringUpStep::FirmwareUpload,
                attempts: 1,
                last: tail(&echo),
            });
        }
        if config.verify_firmware_echo
            && let Some((i, (sent, got))) = chunk
                .iter()
                .zip(&echo)
                .enumerate()
                .find(|(_, (s, g))| s != g)
        {
            return Err(FalconError::FirmwareEcho {
                offset: offset + i,
                sent: *sent,
                got: *got,
            });
        }
    }
    report.firmware_bytes = firmware.len();

    // Step 10.
    report.latency_timer &= set_latency_timer(&link.path, 1);
    link.port
        .set_baud_rate(NORMAL_BAUD)
        .map_err(link.port_error("set the normal-mode baud rate"))?;
    link.port
        .clear(ClearBuffer::All)
        .map_err(link.port_error("purge"))?;
    Ok(report)
}

/// The Novint Falcon on its FTDI serial port (`docs/protocols/haptics.md` §1.2), as a [`HapticDevice`] in `mo`.
///
/// [`connect`](Falcon::connect) runs the bring-up and the firmware upload, blocking (about a second
/// on the real device). After it nothing blocks: [`pump`](Falcon::pump) reads what has
/// arrived and sends the next command when the previous one was answered (the loop is
/// host-driven: one packet out, one back), and the [`HapticDevice`] calls only read and
/// record state. Call `pump` every millisecond, or hand the driver to its own I/O thread with
/// [`spawn`](Falcon::spawn).
pub struct Falcon<C: Clock = MonotonicClock> {
    session: Session,
    clock: C,
    link: Link,
    report: BringUpReport,
}

impl<C: Clock> core::fmt::Debug for Falcon<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Falcon")
            .field("port", &self.link.path)
            .field("homed", &self.session.is_homed())
            .field("stats", &self.session.stats())
            .finish_non_exhaustive()
    }
}

impl<C: Clock> Falcon<C> {
    /// Reads the firmware, opens the port, runs the bring-up (`docs/protocols/haptics.md` §1.2 steps 1–10,
    /// the whole load tried up to `firmware_attempts` times) and waits for the first valid
    /// normal-mode packet. Blocks meanwhile; each wait is at most `reply_timeout` real time.
    ///
    /// # Errors
    /// [`FalconError::Config`]; [`FalconError::FirmwareMissing`] naming the path (checked
    /// first); [`FalconError::Open`] when the port cannot be opened; [`FalconError::NoAnswer`],
    /// [`FalconError::FirmwareEcho`], [`FalconError::Io`] or [`FalconError::Port`] from the
    /// last load tried.
    pub fn connect(config: &FalconConfig, clock: C) -> Result<Self, FalconError> {
        config.validate()?;
        let firmware =
            std::fs::read(&config.firmware).map_err(|source| FalconError::FirmwareMissing {
                path: config.firmware.clone(),
                source,
            })?;
        if firmware.is_empty() {
            return Err(FalconError::FirmwareEmpty {
                path: config.firmware.clone(),
            });
        }
        let port = serialport::new(&config.port, HANDSHAKE_BAUD)
            .timeout(config.reply())
            .open_native()
            .map_err(|source| FalconError::Open {
                path: config.port.clone(),
                source,
            })?;
        let mut link = Link {
            port,
            path: config.port.clone(),
            rx: [0; 256],
        };
        let mut attempt = 0;
        let mut report = loop {
            attempt += 1;
            match load_firmware(&mut link, config, &firmware) {
                Ok(report) => break report,
                Err(e) if attempt >= config.firmware_attempts => return Err(e),
                Err(_) => {}
            }
        };
        report.firmware_attempts = attempt;
        let session = Session::new(config, clock.now())?;
        let mut falcon = Falcon {
            session,
            clock,
            link,
            report,
        };
        // libnifalcon's `isFirmwareLoaded`: I/O until a valid packet arrives.
        let reply = config.reply();
        for attempt in 1..=config.handshake_attempts {
            falcon.report.normal_mode_attempts = attempt;
            if falcon.exchange(reply) {
                return Ok(falcon);
            }
            if let Some(kind) = falcon.session.link_lost() {
                return Err(FalconError::Io {
                    step: BringUpStep::NormalMode,
                    path: config.port.clone(),
                    source: kind.into(),
                });
            }
        }
        Err(FalconError::NoAnswer {
            step: BringUpStep::NormalMode,
            attempts: config.handshake_attempts,
            last: Vec::new(),
        })
    }

    /// Reads every byte that has arrived and, when due, sends the next command. Never blocks;
    /// does not allocate. A port error latches [`FalconError::LinkLost`].
    ///
    /// Returns how many valid packets arrived.
    pub fn pump(&mut self) -> usize {
        if self.session.link_lost().is_some() {
            return 0;
        }
        let count = self.receive(Duration::ZERO, false);
        let now = self.clock.now();
        if self.session.link_lost().is_none() && self.session.should_send(now) {
            self.send(now, Duration::ZERO);
        }
        count
    }

    /// Sends the next command now and waits up to `wait` (real time, per read) for its
    /// answer: one host-driven cycle, for an I/O loop or a test. Returns whether a valid
    /// packet arrived.
    pub fn exchange(&mut self, wait: Duration) -> bool {
        if self.session.link_lost().is_some() {
            return false;
        }
        let now = self.clock.now();
        self.send(now, wait);
        self.receive(wait, true) > 0
    }

    fn send(&mut self, now: tandem_hal::MonoTime, timeout: Duration) {
        let packet = self.session.next_packet(now);
        match self.link.send(&packet, timeout) {
            Ok(true) => {}
            Ok(false) => self.session.count_send_error(),
            Err(kind) => self.session.lose_link(kind),
        }
    }

    /// Reads with `timeout` per read until nothing more arrives (or, with `until_packet`, a
    /// packet arrived).
    fn receive(&mut self, timeout: Duration, until_packet: bool) -> usize {
        let mut count = 0;
        // Bounded: a device streaming garbage cannot keep the caller here.
        for _ in 0..64 {
            match self.link.read_some(timeout) {
                Ok(0) => break,
                Ok(n) => {
                    let now = self.clock.now();
                    count += self.session.receive(self.link.received(n), now);
                    if until_packet && count > 0 {
                        break;
                    }
                }
                Err(kind) => {
                    self.session.lose_link(kind);
                    break;
                }
            }
        }
        count
    }

    /// How the bring-up went.
    pub fn bring_up_report(&self) -> BringUpReport {
        self.report
    }

    /// The protocol session (newest status, counters).
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The counters.
    pub fn stats(&self) -> FalconStats {
        self.session.stats()
    }

    /// Whether all three axes are homed.
    pub fn is_homed(&self) -> bool {
        self.session.is_homed()
    }

    /// The grip's buttons in the newest packet (all four; the sample carries two).
    pub fn grip_buttons(&self) -> GripButtons {
        self.session.grip_buttons()
    }

    /// Sets the LEDs (shown when `status_leds` is off).
    pub fn set_leds(&mut self, leds: Leds) {
        self.session.set_leds(leds);
    }

    /// Turns homing mode on or off (it turns off by itself once homed).
    pub fn set_homing(&mut self, on: bool) {
        self.session.set_homing(on);
    }

    /// The driver's clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }
}

impl<C: Clock> ErrorType for Falcon<C> {
    type Error = FalconError;
}

impl<C: Clock> HapticDevice for Falcon<C> {
    fn sample(&mut self) -> Result<HapticSample, FalconError> {
        self.session.sample(self.clock.now())
    }

    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), FalconError> {
        self.session.set_force(force, self.clock.now())
    }

    fn info(&self) -> HapticInfo {
        self.session.info()
    }
}

impl<C: Clock + 'static> Falcon<C> {
    /// Moves the port to its own I/O thread, which runs the host-driven loop (send, wait up
    /// to `resend_after` for the answer, repeat) and stops on a port error or when the
    /// handle is dropped. The handle's [`HapticDevice`] calls lock the session briefly; the
    /// thread never holds the lock while it waits on the port.
    ///
    /// # Errors
    /// [`FalconError::Io`] when the thread cannot be started.
    pub fn spawn(self) -> Result<FalconHandle<C>, FalconError> {
        let Falcon {
            session,
            clock,
            mut link,
            report,
        } = self;
        let wait = session.config().resend();
        let path = link.path.clone();
        let shared = Arc::new(Shared {
            session: Mutex::new(session),
            clock,
        });
        let worker = Worker::spawn("falcon-io", shared, move |shared, stop| {
            io_loop(&mut link, &shared.session, &shared.clock, stop, wait);
        })
        .map_err(|source| FalconError::Io {
            step: BringUpStep::NormalMode,
            path,
            source,
        })?;
        Ok(FalconHandle { worker, report })
    }
}

/// What the I/O thread shares with the handle.
struct Shared<C> {
    session: Mutex<Session>,
    clock: C,
}

fn io_loop<C: Clock>(
    link: &mut Link,
    shared: &Mutex<Session>,
    clock: &C,
    stop: &StopSignal,
    wait: Duration,
) {
    while !stop.is_stopped() {
        // next_packet also expires a force the handle stopped renewing, on this thread, so a
        // stalled controller leaves zero motor commands.
        let packet = shared.lock().next_packet(clock.now());
        match link.send(&packet, wait) {
            Ok(true) => {}
            Ok(false) => shared.lock().count_send_error(),
            Err(kind) => {
                shared.lock().lose_link(kind);
                return;
            }
        }
        for _ in 0..16 {
            match link.read_some(wait) {
                Ok(0) => break,
                Ok(n) => {
                    let arrived = shared.lock().receive(link.received(n), clock.now());
                    if arrived > 0 {
                        break;
                    }
                }
                Err(kind) => {
                    shared.lock().lose_link(kind);
                    return;
                }
            }
        }
    }
    // The Falcon holds its last motor commands: leave it zero ones (best effort).
    let packet = {
        let mut session = shared.lock();
        session.clear_force();
        session.next_packet(clock.now())
    };
    let _ = link.send(&packet, wait);
}

/// A [`Falcon`] on its own I/O thread; the thread stops when the handle is dropped.
pub struct FalconHandle<C: Clock + 'static = MonotonicClock> {
    worker: Worker<Shared<C>>,
    report: BringUpReport,
}

impl<C: Clock + 'static> core::fmt::Debug for FalconHandle<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FalconHandle")
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl<C: Clock + 'static> FalconHandle<C> {
    /// Runs `f` on the session, with the I/O thread held off meanwhile (keep it short).
    pub fn with<R>(&self, f: impl FnOnce(&mut Session) -> R) -> R {
        f(&mut self.worker.shared().session.lock())
    }

    /// The counters.
    pub fn stats(&self) -> FalconStats {
        self.with(|s| s.stats())
    }

    /// How the bring-up went.
    pub fn bring_up_report(&self) -> BringUpReport {
        self.report
    }
}

impl<C: Clock + 'static> ErrorType for FalconHandle<C> {
    type Error = FalconError;
}

impl<C: Clock + 'static> HapticDevice for FalconHandle<C> {
    fn sample(&mut self) -> Result<HapticSample, FalconError> {
        let now = self.worker.shared().clock.now();
        self.with(|s| s.sample(now))
    }

    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), FalconError> {
        let now = self.worker.shared().clock.now();
        self.with(|s| s.set_force(force, now))
    }

    fn info(&self) -> HapticInfo {
        self.with(|s| s.info())
    }
}
