//! The Inverse Service's simulation-channel JSON (`docs/protocols/haptics.md` §1.3): pure serde types, no I/O.
//!
//! Both directions are JSON text frames on one WebSocket. The service speaks first with a full
//! inventory (`session_id`, `inverse3[]` with `config`, `state`, `status`); afterwards it sends
//! exactly one state update per client message, so the client's replies are the tick
//! (docs.haply.co `inverseSDK/service/realtime/websocket-protocol`). Every vector is in the
//! service's basis (default `XYZ`: +X right, +Y forward, +Z up, docs.haply.co
//! `inverseSDK/service/commons/basis`); positions in m, velocities in m/s, forces in N, joint
//! angles in degrees.
//!
//! Frames from the service are parsed leniently: unknown fields are ignored because the service
//! adds fields between versions (3.0 to 3.5), and other device families (`verse_grip`,
//! `wireless_verse_grip`) are skipped. A frame that is not JSON or has a field of the wrong type
//! is [`FrameError::Malformed`]; a JSON object without an `inverse3` array is
//! [`FrameError::Unknown`]. Callers count both and drop the frame.

use serde::{Deserialize, Serialize};

/// A 3-vector of the service (`vec3`): m, m/s or N depending on the field, service basis.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vec3 {
    /// X component (default basis: right).
    pub x: f64,
    /// Y component (default basis: forward).
    pub y: f64,
    /// Z component (default basis: up).
    pub z: f64,
}

impl Vec3 {
    /// The zero vector.
    pub const ZERO: Vec3 = Vec3 {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    /// A vector from its components.
    pub const fn new(x: f64, y: f64, z: f64) -> Self {
        Vec3 { x, y, z }
    }
}

/// Three joint values of the service (`angles3`): degrees, degrees/s or N·mm by field.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Angles3 {
    /// Joint 0.
    pub a0: f64,
    /// Joint 1.
    pub a1: f64,
    /// Joint 2.
    pub a2: f64,
}

/// A quaternion of the service (`w` scalar part), unit length when the service sends it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quat {
    /// Scalar part.
    pub w: f64,
    /// X of the vector part.
    pub x: f64,
    /// Y of the vector part.
    pub y: f64,
    /// Z of the vector part.
    pub z: f64,
}

/// One frame from the service: the first (inventory, with `config` and `status`) or any later
/// state update (`docs/protocols/haptics.md` §1.3, "Loop semantics").
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ServiceFrame {
    /// The session number the service gave this connection (inventory frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session_id: Option<u64>,
    /// Every Inverse3 the service reports, in the service's order.
    pub inverse3: Vec<Inverse3Entry>,
}

impl ServiceFrame {
    /// The entry of device `device_id`, if the frame carries it.
    pub fn device(&self, device_id: &str) -> Option<&Inverse3Entry> {
        self.inverse3.iter().find(|d| d.device_id == device_id)
    }
}

/// One Inverse3 in a service frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Inverse3Entry {
    /// The device's short id, for example `"049D"`: what commands are addressed to.
    pub device_id: String,
    /// Configuration; the inventory frame carries it, updates usually do not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<Inverse3Config>,
    /// The measured state (every frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<Inverse3State>,
    /// Status flags.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub status: Option<Inverse3Status>,
}

/// The part of an Inverse3's `config` the driver reads; the rest is ignored.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Inverse3Config {
    /// The device type, for example `"inverse3"` or `"minverse"`.
    #[serde(rename = "type", default, skip_serializing_if = "Option::is_none")]
    pub device_type: Option<String>,
    /// `"right"` or `"left"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub handedness: Option<String>,
    /// The serial port the service found it on (for people).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub port: Option<String>,
    /// The axis permutation in use (`basis.permutation`, default `"XYZ"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub basis: Option<Basis>,
}

/// A basis permutation (docs.haply.co `commons/basis`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Basis {
    /// For example `"XYZ"` (identity) or `"X-YZ"`.
    pub permutation: String,
}

/// The measured state of an Inverse3, service basis. Fields absent from a frame are `None`
/// (the service omits fields under partial-update semantics).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Inverse3State {
    /// Cursor (handle tip, centre of the ball) position relative to the device base, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cursor_position: Option<Vec3>,
    /// Cursor velocity, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cursor_velocity: Option<Vec3>,
    /// Joint angles, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angular_position: Option<Angles3>,
    /// Joint rates, degrees/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angular_velocity: Option<Angles3>,
    /// The orientation of the device's body (its base), not of the handle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body_orientation: Option<Quat>,
    /// The force the device renders now, N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub current_cursor_force: Option<Vec3>,
    /// `"idle"`, `"cursor_force"`, ... (3.5 name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control_mode: Option<String>,
    /// The 3.0 name of the control mode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
}

/// Status flags of an Inverse3.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Inverse3Status {
    /// Calibrated since power-up.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrated: Option<bool>,
    /// Another session drives it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_use: Option<bool>,
    /// Mains power present (forces need it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub power_supply: Option<bool>,
    /// Ready for commands.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ready: Option<bool>,
    /// Started.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started: Option<bool>,
}

/// One message from the client: optional session part (first message only) and per-device
/// commands (`docs/protocols/haptics.md` §1.3: "The client replies with a per-device `set_cursor_force`").
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ClientMessage {
    /// The one-shot session handshake; sent on the first message and stripped afterwards.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session: Option<SessionCommand>,
    /// Commands per Inverse3.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub inverse3: Vec<Inverse3Command>,
}

impl ClientMessage {
    /// The tick message: `set_cursor_force` with `force` (N, service basis) for `device_id`,
    /// plus the session profile when `profile` is given.
    pub fn cursor_force(device_id: &str, force: Vec3, profile: Option<&str>) -> Self {
        ClientMessage {
            session: profile.map(|name| SessionCommand {
                configure: Some(SessionConfigure {
                    profile: Some(Profile {
                        name: name.to_string(),
                    }),
                }),
            }),
            inverse3: vec![Inverse3Command {
                device_id: device_id.to_string(),
                commands: Inverse3Commands {
                    set_cursor_force: Some(SetCursorForce { vector: force }),
                },
            }],
        }
    }
}

/// The `session` part of a client message.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SessionCommand {
    /// `session.configure`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub configure: Option<SessionConfigure>,
}

/// `session.configure`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SessionConfigure {
    /// `session.configure.profile`: names the application in Haply Hub.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub profile: Option<Profile>,
}

/// A session profile.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Profile {
    /// For example `"tandem"`.
    pub name: String,
}

/// Commands for one Inverse3.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Inverse3Command {
    /// The addressed device.
    pub device_id: String,
    /// The per-tick commands.
    pub commands: Inverse3Commands,
}

/// The per-tick commands the driver uses (others exist: `set_cursor_position`,
/// `set_angular_torques`, ...; the service ignores commands it is not sent).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Inverse3Commands {
    /// Cartesian force at the cursor for this tick.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub set_cursor_force: Option<SetCursorForce>,
}

/// `set_cursor_force`: applied once, for one tick; the service returns to idle when they stop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SetCursorForce {
    /// Force at the cursor, N, service basis.
    pub vector: Vec3,
}

/// Why a frame from the service was dropped.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// Not JSON, or a field of the wrong type.
    #[error("malformed service frame: {0}")]
    Malformed(#[source] serde_json::Error),
    /// JSON, but not a state frame (no `inverse3` array).
    #[error("service frame without an `inverse3` array")]
    Unknown,
}

/// Parses one text frame from the service.
///
/// # Errors
/// [`FrameError::Malformed`] or [`FrameError::Unknown`]; the caller counts and drops it.
pub fn parse_service_frame(text: &str) -> Result<ServiceFrame, FrameError> {
    #[derive(Deserialize)]
    struct Probe {
        #[serde(default)]
        session_id: Option<u64>,
        #[serde(default)]
        inverse3: Option<Vec<Inverse3Entry>>,
    }
    let probe: Probe = serde_json::from_str(text).map_err(FrameError::Malformed)?;
    match probe.inverse3 {
        Some(inverse3) => Ok(ServiceFrame {
            session_id: probe.session_id,
            inverse3,
        }),
        None => Err(FrameError::Unknown),
    }
}

/// Parses one text message from a client (the emulator's side).
///
/// # Errors
/// The serde error when the text is not a client message.
pub fn parse_client_message(text: &str) -> Result<ClientMessage, serde_json::Error> {
    serde_json::from_str(text)
}

/// Serialises a message to compact JSON text.
///
/// # Errors
/// Only if serde_json fails, which these types do not cause (no maps with non-string keys).
pub fn to_json<T: Serialize>(message: &T) -> Result<String, serde_json::Error> {
    serde_json::to_string(message)
}
