//! A Falcon on a pseudo-terminal, for tests and demos: the driver opens its path like the
//! real `ttyUSB*`.
//!
//! It speaks the bring-up of `docs/protocols/haptics.md` §1.2 (handshake, firmware mode, the upload echoed byte
//! by byte and compared with the blob it was given), then answers each host packet with one
//! status packet. Its physics is a point mass on a spring (the operator's hand holding the
//! grip at an anchor) moved by the force the motor commands render (`F = J⁻ᵀ τ`, τ from
//! [`torques_from_motor`](tandem_haptics::falcon::kinematics::torques_from_motor)). Time advances one fixed
//! step per host packet, never by the wall clock, so a run depends only on the packets it
//! receives. Homing: after `homing_packets` packets with the homing bit, the axes report
//! homed and the encoders turn absolute; before, they are offset by `unhomed_offset`.
//!
//! A pseudo-terminal has no modem lines and no baud rate, so the DTR reset cannot reach the
//! emulator: a handshake (`0x0A 0x43 0x0D`) outside the upload resets it instead.

use std::io::{ErrorKind as IoErrorKind, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use core::time::Duration;

use parking_lot::{Condvar, Mutex};
use serialport::{SerialPort, TTYPort};
use tandem_hal::Vector3;

use tandem_haptics::falcon::codec::{FalconCommand, FalconStatus, GripButtons, Leds, PacketReader};
use tandem_haptics::falcon::kinematics::{self, WORKSPACE_CENTER};
use tandem_haptics::falcon::{FIRMWARE_MODE, HANDSHAKE, HANDSHAKE_REPLY};

/// How long the emulator's thread waits on the port before it looks at its stop flag; a
/// failsafe for shutdown, not a pace.
const POLL: Duration = Duration::from_millis(5);

/// The emulated Falcon's parameters.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct FalconEmulatorConfig {
    /// The firmware blob the emulator expects; the upload ends after this many bytes.
    pub firmware: Vec<u8>,
    /// The simulated time per host packet, s (default 0.001).
    pub dt: f64,
    /// The moving mass at the tip, kg (default 0.15).
    pub mass: f64,
    /// The hand's spring toward the anchor, N/m (default 150).
    pub stiffness: f64,
    /// The hand's damping, N·s/m (default 3).
    pub damping: f64,
    /// Where the hand holds the grip, device frame, m (default the workspace centre).
    pub anchor: Vector3<f64>,
    /// Packets in homing mode until all axes are homed (default 30; axis i homes after
    /// `(i + 1)/3` of them).
    pub homing_packets: u32,
    /// The encoder offset before homing, counts (default `[400, -300, 200]`).
    pub unhomed_offset: [i16; 3],
}

impl FalconEmulatorConfig {
    /// The defaults, expecting `firmware`.
    pub fn new(firmware: Vec<u8>) -> Self {
        FalconEmulatorConfig {
            firmware,
            dt: 0.001,
            mass: 0.15,
            stiffness: 150.0,
            damping: 3.0,
            anchor: WORKSPACE_CENTER,
            homing_packets: 30,
            unhomed_offset: [400, -300, 200],
        }
    }
}

/// Where the emulated device is in its bring-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EmulatorPhase {
    /// Waiting for the handshake.
    Boot,
    /// Handshake answered; waiting for `'A'`.
    Handshaken,
    /// Receiving (and echoing) the firmware.
    Firmware,
    /// Running the firmware: answering packets.
    Normal,
}

/// A snapshot of the emulated device.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatorState {
    /// The bring-up phase.
    pub phase: EmulatorPhase,
    /// Handshakes answered.
    pub handshakes: u32,
    /// Firmware bytes received in the current upload.
    pub firmware_received: usize,
    /// Whether the last complete upload matched the expected blob.
    pub firmware_ok: bool,
    /// Host packets answered.
    pub packets: u64,
    /// Host packets refused (framing, nibbles).
    pub malformed: u64,
    /// Bytes dropped while resynchronising.
    pub skipped_bytes: u64,
    /// Whether all axes are homed.
    pub homed: bool,
    /// The LEDs of the newest host packet.
    pub leds: Leds,
    /// The homing bit of the newest host packet.
    pub homing: bool,
    /// The motor commands of the newest host packet.
    pub motor: [i16; 3],
    /// The tip position, device frame, m.
    pub tip: Vector3<f64>,
    /// The tip velocity, device frame, m/s.
    pub velocity: Vector3<f64>,
}

struct Device {
    config: FalconEmulatorConfig,
    phase: EmulatorPhase,
    history: [u8; 3],
    reader: PacketReader<FalconCommand>,
    handshakes: u32,
    firmware_received: usize,
    firmware_match: bool,
    firmware_ok: bool,
    packets: u64,
    homing_count: u32,
    homed: [bool; 3],
    last: FalconCommand,
    tip: Vector3<f64>,
    velocity: Vector3<f64>,
    buttons: GripButtons,
    silent: bool,
    inject: Vec<u8>,
}

impl Device {
    fn new(config: FalconEmulatorConfig) -> Self {
        let tip = config.anchor;
        Device {
            config,
            phase: EmulatorPhase::Boot,
            history: [0; 3],
            reader: PacketReader::command(),
            handshakes: 0,
            firmware_received: 0,
            firmware_match: true,
            firmware_ok: false,
            packets: 0,
            homing_count: 0,
            homed: [false; 3],
            last: FalconCommand::default(),
            tip,
            velocity: Vector3::zeros(),
            buttons: GripButtons::NONE,
            silent: false,
            inject: Vec::new(),
        }
    }

    fn state(&self) -> EmulatorState {
        let r = self.reader.stats();
        EmulatorState {
            phase: self.phase,
            handshakes: self.handshakes,
            firmware_received: self.firmware_received,
            firmware_ok: self.firmware_ok,
            packets: self.packets,
            malformed: r.malformed,
            skipped_bytes: r.skipped_bytes,
            homed: self.homed.iter().all(|h| *h),
            leds: self.last.leds,
            homing: self.last.homing,
            motor: self.last.motor,
            tip: self.tip,
            velocity: self.velocity,
        }
    }

    /// Handles one received byte, appending any answer to `out`.
    fn on_byte(&mut self, byte: u8, out: &mut Vec<u8>) {
        if self.phase == EmulatorPhase::Firmware {
            out.push(byte);
            let expected = self.config.firmware.get(self.firmware_received).copied();
            self.firmware_match &= expected == Some(byte);
            self.firmware_received += 1;
            if self.firmware_received >= self.config.firmware.len() {
                self.firmware_ok = self.firmware_match;
                self.phase = EmulatorPhase::Normal;
                self.reader.reset();
            }
            return;
        }
        self.history = [self.history[1], self.history[2], byte];
        if self.history == HANDSHAKE {
            // Stands in for the DTR reset: a new bring-up starts over.
            self.phase = EmulatorPhase::Handshaken;
            self.handshakes += 1;
            self.homed = [false; 3];
            self.homing_count = 0;
            self.reader.reset();
            out.extend_from_slice(&HANDSHAKE_REPLY);
            return;
        }
        match self.phase {
            EmulatorPhase::Boot | EmulatorPhase::Firmware => {}
            EmulatorPhase::Handshaken => {
                if byte == FIRMWARE_MODE {
                    self.phase = EmulatorPhase::Firmware;
                    self.firmware_received = 0;
                    self.firmware_match = true;
                    self.firmware_ok = false;
                    out.push(FIRMWARE_MODE);
                }
            }
            EmulatorPhase::Normal => {
                if let Some(command) = self.reader.push(byte) {
                    self.step(command);
                    if !self.silent {
                        out.extend_from_slice(&self.inject);
                        self.inject.clear();
                        out.extend_from_slice(&self.status().encode());
                    }
                }
            }
        }
    }

    fn step(&mut self, command: FalconCommand) {
        self.last = command;
        self.packets += 1;
        if command.homing && !self.homed.iter().all(|h| *h) {
            self.homing_count += 1;
            let n = self.config.homing_packets;
            for (i, h) in self.homed.iter_mut().enumerate() {
                let need = (n * (i as u32 + 1)).div_ceil(3);
                *h |= self.homing_count >= need;
            }
        }
        let tau = kinematics::torques_from_motor(&command.motor);
        let motor_force = kinematics::force_from_torques(&self.tip, &tau).unwrap_or_default();
        let spring = -(self.tip - self.config.anchor) * self.config.stiffness
            - self.velocity * self.config.damping;
        let dt = self.config.dt;
        self.velocity += (motor_force + spring) / self.config.mass * dt;
        let mut next = self.tip + self.velocity * dt;
        // The mechanism's end stops: a box a little larger than the nominal workspace.
        for ((x, v), c) in next
            .iter_mut()
            .zip(self.velocity.iter_mut())
            .zip(WORKSPACE_CENTER.iter())
        {
            let (lo, hi) = (c - 0.045, c + 0.045);
            if *x < lo || *x > hi {
                *x = x.clamp(lo, hi);
                *v = 0.0;
            }
        }
        self.tip = next;
    }

    fn status(&self) -> FalconStatus {
        let angles = kinematics::inverse(&self.tip).unwrap_or([0.0; 3]);
        let mut encoder = angles.map(kinematics::angle_to_encoder);
        for ((e, offset), homed) in encoder
            .iter_mut()
            .zip(self.config.unhomed_offset)
            .zip(self.homed)
        {
            if !homed {
                *e = e.wrapping_sub(offset);
            }
        }
        FalconStatus {
            encoder,
            buttons: self.buttons,
            homed: self.homed,
        }
    }
}

/// The emulated Falcon on a pseudo-terminal, answering on its own thread; dropping it (or
/// [`disconnect`](FalconEmulator::disconnect)) closes the terminal, as unplugging the USB
/// cable does.
pub struct FalconEmulator {
    path: String,
    device: Arc<Shared>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl core::fmt::Debug for FalconEmulator {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FalconEmulator")
            .field("path", &self.path)
            .field("state", &self.state())
            .finish_non_exhaustive()
    }
}

impl FalconEmulator {
    /// Opens a pseudo-terminal pair and starts answering on the master side.
    ///
    /// # Errors
    /// A [`serialport::Error`] when no pseudo-terminal can be opened or the thread cannot start.
    pub fn bind(config: FalconEmulatorConfig) -> Result<Self, serialport::Error> {
        let (mut master, slave) = TTYPort::pair()?;
        let path = slave.name().ok_or_else(|| {
            serialport::Error::new(serialport::ErrorKind::NoDevice, "pty has no name")
        })?;
        master.set_timeout(POLL)?;
        let device = Arc::new(Shared {
            device: Mutex::new(Device::new(config)),
            changed: Condvar::new(),
        });
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let device = Arc::clone(&device);
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("falcon-emulator".to_string())
                // The slave stays open in the thread so the master never sees "no reader".
                .spawn(move || serve(&mut master, slave, &device, &stop))?
        };
        Ok(FalconEmulator {
            path,
            device,
            stop,
            thread: Some(thread),
        })
    }

    /// The terminal's path: what the driver's `port` names.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// A snapshot of the device.
    pub fn state(&self) -> EmulatorState {
        self.device.device.lock().state()
    }

    /// Blocks until `done` holds for the device's state (checked after every batch of bytes
    /// it handles); `false` if nothing changed for `idle` (wall time).
    pub fn wait_until(&self, idle: Duration, mut done: impl FnMut(&EmulatorState) -> bool) -> bool {
        tandem_io::wait::wait_until(&self.device.device, &self.device.changed, idle, |d| {
            done(&d.state())
        })
    }

    /// Presses these grip buttons (and releases the others).
    pub fn set_buttons(&self, buttons: GripButtons) {
        self.device.device.lock().buttons = buttons;
    }

    /// Moves the hand's anchor (device frame, m).
    pub fn set_anchor(&self, anchor: Vector3<f64>) {
        self.device.device.lock().config.anchor = anchor;
    }

    /// Stops answering (the device hangs) without closing the terminal.
    pub fn set_silent(&self, silent: bool) {
        self.device.device.lock().silent = silent;
    }

    /// Sends these bytes before the next answer (garbage, for resynchronisation tests).
    pub fn inject(&self, bytes: &[u8]) {
        self.device.device.lock().inject.extend_from_slice(bytes);
    }

    /// Closes the terminal: the driver's next read fails.
    pub fn disconnect(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for FalconEmulator {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The device and the signal of its changes.
struct Shared {
    device: Mutex<Device>,
    changed: Condvar,
}

fn serve(master: &mut TTYPort, slave: TTYPort, shared: &Shared, stop: &AtomicBool) {
    let mut buf = [0u8; 512];
    let mut out = Vec::with_capacity(512);
    while !stop.load(Ordering::Acquire) {
        let n = match master.read(&mut buf) {
            Ok(n) => n,
            Err(e) if matches!(e.kind(), IoErrorKind::TimedOut | IoErrorKind::WouldBlock) => {
                continue;
            }
            Err(e) if e.kind() == IoErrorKind::Interrupted => continue,
            Err(_) => break,
        };
        out.clear();
        {
            let mut device = shared.device.lock();
            for b in buf.get(..n).unwrap_or(&[]) {
                device.on_byte(*b, &mut out);
            }
        }
        shared.changed.notify_all();
        if !out.is_empty() && master.write_all(&out).is_err() {
            break;
        }
    }
    drop(slave);
}
