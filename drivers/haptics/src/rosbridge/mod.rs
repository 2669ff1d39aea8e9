//! The Phantom Omni / Geomagic Touch through its ROS driver, over rosbridge v2.
//!
//! # What
//! [`RosbridgeOmni`] is a [`HapticDevice`](tandem_hal::HapticDevice) for an Omni or Touch that
//! a ROS machine drives (with OpenHaptics, or the open FireWire driver): it connects to that
//! machine's `rosbridge_server` over a WebSocket (`tokio-tungstenite`), subscribes to the
//! stylus pose and button topics, and advertises and publishes the force topic. The suite then
//! needs no proprietary code (`docs/protocols/haptics.md` §1.6, priority 4).
//!
//! Defaults follow the ROS 2 `omni_common` node (`docs/protocols/haptics.md` §2.1): `/phantom/pose`
//! (`geometry_msgs/msg/PoseStamped`, metres), `/phantom/button`
//! (`omni_msgs/msg/OmniButtonEvent`, on change), `/phantom/force_feedback`
//! (`omni_msgs/msg/OmniFeedback`, N). Every name and type is configurable
//! ([`RosbridgeOmniConfig`], `[haptic.rosbridge]`), so the ROS 1 `phantom_omni` (`omni1_*`)
//! and UFRJ `omni_driver` (`omni/*`) nodes work too. `omni_msgs` must be built on the ROS side,
//! or rosbridge answers the advertise with an error status (counted in
//! [`RosbridgeStats::status_errors`]).
//!
//! # Not a force loop: read this before rendering stiff contact
//! **rosbridge is a teleoperation-rate link, not a 1 kHz haptic loop.** Every message is JSON
//! text over TCP, through a Python server, to a ROS topic and on to the device's servo thread:
//! expect tens to a few hundred messages per second each way, milliseconds to tens of
//! milliseconds of latency, and jitter from TCP, Nagle-style batching and the Python GIL
//! (`docs/protocols/haptics.md` §2.2, "Do not close the 1 kHz force loop over rosbridge"). The ROS node renders the
//! newest force it has received at its own ~1 kHz (zero-order hold).
//!
//! What that means for force feedback:
//! - A stiffness closed through this link sees a delay of several samples. A spring that is
//!   stable at 1 kHz (the Omni renders up to ~700 N/m locally, `docs/protocols/haptics.md` §3) becomes active and
//!   oscillates at these rates; keep rendered stiffness low (tens to ~100 N/m), add damping on
//!   the device side, and prefer slowly varying forces (the bubble boundary, guidance, alerts)
//!   over contact rendering.
//! - The ROS 2 node adds its own damping (`-0.001 v`) and nothing else: it has no timeout, so
//!   it **holds the last force forever** if this side goes quiet or the link breaks. This
//!   driver sends a zero force when it is dropped, and its I/O thread publishes one when
//!   `set_force` has not renewed the force for `command_timeout` (0.05 s by default, on the
//!   injected clock, `docs/protocols/haptics.md` §4.6, "Force freshness"), but it cannot after
//!   a crash or a cut cable; keep forces modest and the operator's hand on the stylus.
//! - [`HapticInfo::rate_hz`](tandem_hal::HapticInfo::rate_hz) reports the link rate
//!   (`rate_hz`, default 100 Hz), not the device's 1 kHz servo rate, because that is the rate a
//!   loop through this driver runs at. Poses are subscribed with `throttle_rate = 1000 /
//!   rate_hz` ms and `queue_length = 1` (newest only); forces go out at most `force_rate_hz`
//!   times a second, the newest replacing one not yet sent.
//!
//! # Frames and units
//! The ROS 2 node publishes positions in HD axes re-ordered as X right, Y into the screen, Z up
//! and takes forces in the same axes. `mo` (`docs/controller.md` §1) is X toward the operator, Y right, Z up.
//! The configurable `transform` is `T_mo^ros` (default yaw +90 degrees, no offset): a sample's
//! pose is `T_mo^ros T_ros^tip R_tip`, its velocity `R_mo^ros v_ros`, and a force `f_mo` goes
//! out as `R_mo^ros^T f_mo`. Metres, m/s, rad/s, newtons throughout; `position_scale` converts
//! other pose units. The grey button is [`Buttons::primary`](tandem_hal::Buttons::primary) (the
//! deadman), the white one `secondary`; there is no inkwell state over ROS (`docked` is
//! false), and both read as released until the first button event.
//!
//! Velocity comes from a twist topic if `twist_topic` is set, otherwise it is differentiated
//! from successive poses over their ROS header stamps (measurement times), or over receipt
//! times when the stamps are unset. Angular velocity likewise, from the orientations.
//!
//! # Time, staleness and disconnection
//! Each frame is stamped on receipt with the injected [`Clock`](tandem_hal::Clock); the
//! sample's `stamp` is the newest pose's receipt time. `sample()` never waits and fails with:
//! - `Timeout` ([`RosbridgeError::NoPose`], [`RosbridgeError::Stale`]) when no pose has come
//!   yet or the newest is older than `stale_after` (default 0.1 s);
//! - `Disconnected` ([`RosbridgeError::Closed`]) as soon as the I/O thread sees the socket
//!   close or fail, and ([`RosbridgeError::Silent`]) when no pose has come for
//!   `disconnect_after` (default 1 s) on the injected clock, which bounds the detection of a
//!   half-open TCP connection. Poses that resume on an open socket make samples good again.
//!
//! Reconnection is explicit, as for the Haply: the driver does not retry by itself (the
//! supervisor holds the system on `Disconnected`); [`RosbridgeOmni::reconnect`] closes what is
//! left of the link and opens a new one, forgetting the old pose, buttons and queued force.
//!
//! # Layers
//! - [`protocol`]: rosbridge v2 ops and the ROS messages, serde, pure; malformed frames are
//!   reported as a [`ProtocolError`](protocol::ProtocolError) that the session counts.
//! - [`session`]: what to send, how to read what arrives, the state in `mo`; no I/O.
//! - [`RosbridgeOmni`]: a dedicated thread with a current-thread tokio runtime owning the
//!   WebSocket.
//! - `tandem_haptics_emulator::rosbridge::MockRosbridge` (`sim-backends/haptics`): a mock
//!   server with a simulated stylus, for tests and demos.
//!
//! # Use
//! ```no_run
//! use tandem_hal::{HapticDevice, MonotonicClock, Vector3};
//! use tandem_haptics::rosbridge::{RosbridgeOmni, RosbridgeOmniConfig};
//!
//! let config = RosbridgeOmniConfig::for_url("ws://omni-pc.local:9090");
//! let mut omni = RosbridgeOmni::connect(&config, MonotonicClock::new())?;
//! if let Ok(sample) = omni.sample() {
//!     // A weak spring toward the origin: this link cannot render stiff contact.
//!     omni.set_force_clamped(-50.0 * sample.pose.translation.vector)?;
//! }
//! # Ok::<(), tandem_haptics::rosbridge::RosbridgeError>(())
//! ```

mod config;
mod driver;
mod error;
pub mod protocol;
pub mod session;

pub use config::{
    DEFAULT_BUTTON_TOPIC, DEFAULT_BUTTON_TYPE, DEFAULT_FORCE_TOPIC, DEFAULT_FORCE_TYPE,
    DEFAULT_POSE_TOPIC, DEFAULT_POSE_TYPE, DEFAULT_TWIST_TYPE, DEFAULT_URL, FrameTransform,
    OMNI_MAX_FORCE, RosbridgeOmniConfig,
};
pub use driver::{MODEL, RosbridgeOmni, RosbridgeWatch};
pub use error::{CloseCause, RosbridgeError};
pub use session::{RosbridgeStats, Session};
