//! Haply Inverse3 through the Inverse Service's WebSocket (`docs/protocols/haptics.md` §1.3, §1.6 item 3).
//!
//! The Inverse3's own serial protocol is not public; Haply's closed *Inverse Service* daemon
//! owns the USB device and serves a documented JSON protocol on a local WebSocket, the
//! *simulation channel* (default [`DEFAULT_URL`], `ws://localhost:10001`). This module speaks
//! that protocol with tokio-tungstenite and presents the device as a
//! [`tandem_hal::HapticDevice`] in the `mo` frame.
//!
//! # Layers
//! - [`messages`]: pure serde types of the JSON: the service's inventory and state frames
//!   ([`messages::ServiceFrame`]) and the client's per-tick `set_cursor_force`
//!   ([`messages::ClientMessage`]). Malformed or unknown frames are a
//!   [`messages::FrameError`]; the driver counts them ([`HaplyStats`]) and drops them.
//! - [`HaplyConfig`]: the `[haptic.haply]` section of a rig file (URL, device selection by
//!   `device_id` or `device_index`, `max_force`, axis mapping, origin, timeouts).
//! - [`Haply`]: the driver. A dedicated thread runs a current-thread tokio runtime that owns
//!   the socket; `sample()` and `set_force()` only read and write shared memory.
//! - `tandem_haptics_emulator::haply::HaplyServiceEmulator` (`sim-backends/haptics`): an
//!   emulated service on `127.0.0.1:0` for tests.
//!
//! # The loop (`docs/protocols/haptics.md` §1.3, "Loop semantics")
//! The service speaks first with an inventory (`session_id`, `inverse3[]` with `config`,
//! `state`, `status`), then sends exactly one state frame per client message. The driver
//! selects its Inverse3 from the inventory, then answers **every** frame (valid or not) with
//! `set_cursor_force` carrying the newest force (zero until the controller sets one); the
//! first answer also carries `session.configure.profile.name`. The tick rate is therefore
//! the round trip of service and driver; the force is at most one tick old. A force that
//! `set_force` has not renewed for `command_timeout` (default 0.05 s, injected clock) is sent
//! as zero from then on (`docs/protocols/haptics.md` §4.6, "Force freshness"): the check runs
//! in that reply, on the I/O thread, so a stalled controller leaves no force on the handle.
//! Dropping the driver sends a zero force before it closes.
//!
//! # Frames and units
//! The service reports the cursor (handle tip, centre of the ball) relative to the device
//! base in its basis, default `XYZ`: +X right, +Y forward (away from the operator), +Z up;
//! metres, m/s, N. `mo` (`docs/controller.md` §1) is X toward the operator, Y to the operator's right,
//! Z up. With the default [`HaplyConfig::axes`] `["-y", "+x", "+z"]`:
//!
//! | `mo` | service |
//! |---|---|
//! | X (toward the operator) | -Y |
//! | Y (operator's right) | +X |
//! | Z (up) | +Z |
//!
//! Positions are taken relative to [`HaplyConfig::origin`] (service frame) before the
//! rotation; velocities are rotated only; forces go the other way (`mo` to service, the
//! transposed rotation). The service's basis must be left at `XYZ` (the driver sends no
//! `basis` command); a different unit mounting is expressed with `axes`. The Inverse3 senses
//! no handle orientation (a VerseGrip would; not read here): the pose's rotation is the
//! identity, the angular velocity zero and no buttons are reported.
//!
//! # Disconnection and staleness (`docs/protocols/haptics.md` §4.6, "Input timeout")
//! - The socket closed or failed: the next `sample()` returns [`HaplyError::LinkEnded`]
//!   (`Disconnected`), at once.
//! - No state for the selected device for `disconnect_after` (default 0.1 s) on the
//!   injected clock: [`HaplyError::Silent`] (`Disconnected`); for `stale_after` (default
//!   0.02 s): [`HaplyError::Stale`] (`Timeout`). Both heal when frames come back.
//! - Reconnection is explicit: after `LinkEnded`, [`Haply::reconnect`] opens a new socket,
//!   reads a fresh inventory, selects the device again and restarts with a zero force, so a
//!   force commanded before the loss is never rendered after it.
//!
//! # Use
//! ```no_run
//! use tandem_hal::{HapticDevice, MonotonicClock, Vector3};
//! use tandem_haptics::haply::{Haply, HaplyConfig};
//!
//! # fn main() -> Result<(), tandem_haptics::haply::HaplyError> {
//! let config = HaplyConfig { device_id: Some("049D".into()), ..HaplyConfig::default() };
//! let mut device = Haply::connect(config, MonotonicClock::new())?;
//! let sample = device.sample()?; // T_mi^mo, metres
//! device.set_force_clamped(-200.0 * sample.pose.translation.vector)?; // N, in mo
//! # Ok(())
//! # }
//! ```
//!
//! # Limits
//! - Only Cartesian force control (`set_cursor_force`); position and joint modes, the
//!   service's navigation (bubble) module, VerseGrip buttons and orientation, HTTP and the
//!   events channel are not used.
//! - `max_force` defaults to a conservative 5 N and the workspace to 0.1 m half extents: the
//!   spec found no Inverse3 ratings (`docs/protocols/haptics.md` §1.3, "Verdict"); set yours.
//! - Connecting waits on wall time (`connect_timeout`), since it paces a socket; every
//!   deadline of a running link is on the injected clock.
//! - The I/O thread allocates per tick (JSON text); the controller's calls do not.

mod config;
mod driver;
mod error;
pub mod messages;

pub use config::{AxisMap, DEFAULT_URL, DeviceAxis, HaplyConfig};
pub use driver::{Haply, HaplyMonitor, HaplyStats};
pub use error::{HaplyError, LinkEnd};
