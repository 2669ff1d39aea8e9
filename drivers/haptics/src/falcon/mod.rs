//! The Novint Falcon over its FTDI USB-serial port, as a [`tandem_hal::HapticDevice`] in `mo`
//! (`docs/protocols/haptics.md` §1.2; `docs/controller.md` §1).
//!
//! The Falcon is a 3-DoF delta with three motors, three encoders, three LEDs and a 4-button
//! grip behind an FTDI chip (`0403:cb48`). The protocol is libnifalcon's (BSD), implemented
//! here from the facts in `docs/protocols/haptics.md` §1.2, not from its code.
//!
//! # Layers
//! - [`codec`]: the 16-byte packets both ways, pure; [`PacketReader`] finds packets in a byte
//!   stream, counting and skipping garbage.
//! - [`kinematics`]: Stamper's delta with libnifalcon's geometry, in the device frame:
//!   [`inverse`](kinematics::inverse), [`forward`](kinematics::forward) (Newton),
//!   [`jacobian`](kinematics::jacobian) `∂p/∂θ`, `τ = Jᵀ F`, motor units saturated to `i16`
//!   with the direction kept.
//! - [`Session`]: the logic without I/O (what to send, what a packet means, the sample).
//! - [`Falcon`]: the bring-up and the loop on a `serialport` tty; [`FalconHandle`] runs it on
//!   its own thread.
//! - `tandem_haptics_emulator::falcon::FalconEmulator` (`sim-backends/haptics`): a Falcon on a
//!   pseudo-terminal, for tests.
//!
//! # Bring-up (`docs/protocols/haptics.md` §1.2 steps 1–10)
//! [`Falcon::connect`] reads the firmware file first (a missing one is
//! [`FalconError::FirmwareMissing`] naming the path), then: purge; latency timer 16 ms
//! (sysfs, best effort); 9600 baud 8N1; RTS low, DTR low, DTR high (best effort: a
//! pseudo-terminal has no modem lines); `0x0A 0x43 0x0D` until `0x0A 0x44 0x2C 0x0D`
//! (`handshake_attempts`); DTR low, 140000 baud, `'A'` answered by `'A'`; the firmware in
//! 62-byte chunks, each echo compared (`verify_firmware_echo`); latency 1 ms, 1.5 Mbaud,
//! purge; then packets until the first valid answer. The whole load is tried
//! `firmware_attempts` times. `connect` blocks meanwhile (about a second on the device); each
//! wait is bounded by `reply_timeout` of real time. [`BringUpReport`] tells what happened.
//!
//! **The firmware is not shipped**: it is Novint's, under a non-commercial licence. Point
//! `firmware` at your own copy of `nvent_firmware.bin` (8492 bytes).
//!
//! # Running
//! The loop is host-driven: one command packet out, one status packet back. Call
//! [`Falcon::pump`] every millisecond (never blocks, no allocation: it reads what arrived
//! and sends the next packet once the previous one was answered, or after `resend_after`),
//! or [`Falcon::exchange`] (one round trip, blocking up to a given wait), or hand the driver
//! to its I/O thread with [`Falcon::spawn`].
//!
//! - `sample()` returns the newest packet's state, stamped on the injected clock when it
//!   arrived. `Timeout` ([`FalconError::Stale`]) after `stale_after` (20 ms) without a valid
//!   packet, `Disconnected` after `disconnect_after` (100 ms, [`FalconError::Silent`]) or at
//!   once when the port fails ([`FalconError::LinkLost`]: the USB cable is pulled).
//! - **Homing**: positions are absolute only once all three axes found their index marks.
//!   With `home_on_start` the driver sets the homing bit until then; the user moves the grip
//!   through its range. Before, `sample()` is [`FalconError::NotHomed`] (`Rejected`) when
//!   `require_homing`, and the motors get zero.
//! - **LEDs**: with `status_leds`, red until homed, then green; otherwise
//!   [`Falcon::set_leds`].
//! - **Buttons**: `primary` is the centre button (the deadman), `secondary` the forward one;
//!   all four via [`Falcon::grip_buttons`].
//! - **Force**: `set_force` (mo, N, at most `max_force`, 8 N by default) is turned into the
//!   device frame, then `τ = Jᵀ F` at the newest position and `motor = −10000 τ`, all three
//!   scaled together to fit `i16`. A force not renewed within `command_timeout` (0.05 s by
//!   default, on the injected clock) is zeroed when the next packet is built, since the device
//!   holds its last motor commands (`docs/protocols/haptics.md` §4.6, "Force freshness"); use
//!   [`Falcon::spawn`] so that check runs on an I/O thread the controller cannot stall.
//! - **Velocity**: finite differences of successive positions over their stamps, through a
//!   first-order filter (`velocity_cutoff_hz`).
//!
//! # Frames and axes
//! The device frame `d` is libnifalcon's: `x` to the user's right, `y` up, `z` out of the
//! device toward the user, metres, the tip near `z = 0.11`. `mo` (X toward the operator, Y to
//! the operator's right, Z up) is `X = z`, `Y = x`, `Z = y`, with the origin at `origin`
//! (default `[0, 0, 0.11]`, the workspace centre) and an optional `yaw_deg` for a device
//! turned on the desk ([`FalconConfig::device_in_mo`]). The Falcon senses no orientation: the
//! sample's rotation is the identity. Workspace: ±4 cm about the centre.
//!
//! # Linux setup
//! `ftdi_sio` may not bind `0403:cb48` by itself (`docs/protocols/haptics.md` §1.2, unverified): `echo 0403
//! cb48 > /sys/bus/usb-serial/drivers/ftdi_sio/new_id`. A udev rule giving the tty mode
//! 0666 and a `tandem-falcon` symlink makes the default `port` work; write access to the
//! `latency_timer` sysfs file lets the driver set 1 ms (otherwise the FTDI's default latency
//! timer, typically 16 ms, paces the loop).
//!
//! ```no_run
//! use tandem_hal::{HapticDevice, MonotonicClock, Vector3};
//! use tandem_haptics::falcon::{Falcon, FalconConfig};
//!
//! # fn main() -> Result<(), tandem_haptics::falcon::FalconError> {
//! let config = FalconConfig::new("/dev/tandem-falcon", "/home/me/nvent_firmware.bin");
//! let mut falcon = Falcon::connect(&config, MonotonicClock::new())?.spawn()?;
//! if let Ok(sample) = falcon.sample() {
//!     falcon.set_force(-200.0 * sample.pose.translation.vector)?;
//! }
//! # let _ = Vector3::<f64>::zeros();
//! # Ok(())
//! # }
//! ```
//!
//! # Limits
//! Not tried on a real Falcon: the axis directions of the device frame, the motor sign
//! (libnifalcon's `−τ`) and the pairing of motor `i` with leg azimuth `i` come from
//! libnifalcon and must be checked on the bench. Baud rates on a pseudo-terminal mean
//! nothing; the emulator stands in for the DTR reset by treating a handshake as a reset.

pub mod codec;
mod config;
mod driver;
mod error;
pub mod kinematics;
mod session;

pub use codec::{CodecError, FalconCommand, FalconStatus, GripButtons, Leds, PacketReader};
pub use config::{DEFAULT_FIRMWARE, DEFAULT_PORT, FalconConfig};
pub use driver::{BringUpReport, FIRMWARE_MODE, Falcon, FalconHandle, HANDSHAKE, HANDSHAKE_REPLY};
pub use error::{BringUpStep, FalconError};
pub use session::{FalconStats, RATE_HZ, Session, WORKSPACE_HALF_EXTENT};
