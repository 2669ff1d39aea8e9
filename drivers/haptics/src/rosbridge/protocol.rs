//! The rosbridge v2 protocol and the ROS messages the Omni / Touch drivers speak: pure serde
//! types, no I/O (`docs/protocols/haptics.md` §2.1, §2.2).
//!
//! Every rosbridge message is one JSON object in a WebSocket text frame, with a string `"op"`
//! (`docs/protocols/haptics.md` §2.2, `ROSBRIDGE_PROTOCOL.md`). [`Op`] covers the ops a topic client and a topic
//! server exchange; [`decode`] turns a text frame into an [`Op`] and names what was wrong with
//! a malformed one ([`ProtocolError`]) so that the caller can count it and carry on.
//! [`FragmentAssembler`] joins `fragment` ops back into the message they split.
//!
//! The message types ([`PoseStamped`], [`TwistStamped`], [`Twist`], [`OmniButtonEvent`],
//! [`OmniFeedback`]) mirror the ROS definitions field for field; unknown fields are ignored
//! (ROS 1 headers carry `seq`, the UFRJ button message carries `*_clicked`), and a header stamp
//! is read in either the ROS 2 (`sec`, `nanosec`) or the ROS 1 (`secs`, `nsecs`) spelling.
//! Units are the ROS ones: metres, radians, m/s, rad/s, newtons.

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// An `id` of a rosbridge op: the protocol allows a string or an integer (`docs/protocols/haptics.md` §2.2).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Id {
    /// A textual id, for example `"pose1"`.
    Text(String),
    /// A numeric id.
    Number(i64),
}

impl From<&str> for Id {
    fn from(s: &str) -> Self {
        Id::Text(s.to_string())
    }
}

/// One rosbridge v2 operation (`docs/protocols/haptics.md` §2.2 "Main ops"), in either direction: the server
/// delivers subscribed messages with the same `publish` op a client publishes with.
///
/// Optional fields that are `None` are left out of the JSON, so the encoding of the spec's
/// examples is byte for byte what the spec shows (floats aside: serde writes `0.0`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Op {
    /// Announce that this side will publish `topic` with messages of `msg_type`; must come
    /// before the first `publish` on the topic.
    Advertise {
        /// Ties related messages together.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<Id>,
        /// The topic, for example `/phantom/force_feedback`.
        topic: String,
        /// The ROS message type, `pkg/msg/Type` (ROS 2) or `pkg/Type` (ROS 1).
        #[serde(rename = "type")]
        msg_type: String,
    },
    /// Withdraw an advertisement.
    Unadvertise {
        /// Ties related messages together.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<Id>,
        /// The topic.
        topic: String,
    },
    /// A message on `topic`: from a client, published into ROS; from the server, a message of
    /// a subscription.
    Publish {
        /// Ties related messages together.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<Id>,
        /// The topic.
        topic: String,
        /// The message, as JSON (decode it with the type the topic carries).
        msg: Value,
    },
    /// Ask the server for the messages of `topic`.
    Subscribe {
        /// The subscription's id (the spec asks for one per subscription).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<Id>,
        /// The topic.
        topic: String,
        /// The expected ROS message type, if given.
        #[serde(rename = "type", default, skip_serializing_if = "Option::is_none")]
        msg_type: Option<String>,
        /// The least time between two messages delivered, ms (default 0: every message).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        throttle_rate: Option<u32>,
        /// How many messages the server keeps when the client is slow (default 0 in the
        /// server: unbounded; 1 keeps only the newest).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        queue_length: Option<u32>,
        /// The largest message the server sends whole; longer ones arrive as `fragment`s.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        fragment_size: Option<u32>,
        /// `none`, `png`, `cbor` or `cbor-raw`; this crate speaks only `none` (JSON).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        compression: Option<String>,
    },
    /// Cancel a subscription.
    Unsubscribe {
        /// The subscription's id.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<Id>,
        /// The topic.
        topic: String,
    },
    /// A log line from the server (experimental in the protocol): errors such as an unknown
    /// message type arrive this way.
    Status {
        /// The op this status refers to, if any.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        id: Option<Id>,
        /// `info`, `warning`, `error` or `none`.
        level: String,
        /// The text.
        msg: String,
    },
    /// One piece of a message too long for the subscription's `fragment_size`.
    Fragment {
        /// Which message the piece belongs to.
        id: Id,
        /// This piece of the message's JSON text.
        data: String,
        /// The piece's index, from 0.
        num: u32,
        /// How many pieces the message has.
        total: u32,
    },
}

impl Op {
    /// The op's name as it appears in `"op"`.
    pub fn name(&self) -> &'static str {
        match self {
            Op::Advertise { .. } => "advertise",
            Op::Unadvertise { .. } => "unadvertise",
            Op::Publish { .. } => "publish",
            Op::Subscribe { .. } => "subscribe",
            Op::Unsubscribe { .. } => "unsubscribe",
            Op::Status { .. } => "status",
            Op::Fragment { .. } => "fragment",
        }
    }

    /// The op as one JSON text frame.
    pub fn to_json(&self) -> String {
        // Serialising a tree of strings, numbers and `Value`s cannot fail; an empty object
        // would be counted as malformed by the peer, never mistaken for a command.
        serde_json::to_string(self).unwrap_or_else(|_| String::from("{}"))
    }

    /// A `publish` of `msg` on `topic`.
    pub fn publish<T: Serialize>(topic: &str, msg: &T) -> Result<Op, ProtocolError> {
        let msg = serde_json::to_value(msg).map_err(|e| ProtocolError::Encode {
            reason: e.to_string(),
        })?;
        Ok(Op::Publish {
            id: None,
            topic: topic.to_string(),
            msg,
        })
    }
}

/// The ops of the protocol that this crate does not model (services, actions, logging
/// control, PNG): recognised so that they are counted as "not for us", not as malformed.
pub const OTHER_OPS: [&str; 11] = [
    "call_service",
    "service_response",
    "advertise_service",
    "unadvertise_service",
    "send_action_goal",
    "cancel_action_goal",
    "action_feedback",
    "action_result",
    "advertise_action",
    "set_level",
    "png",
];

/// Why a text frame is not a usable rosbridge op.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ProtocolError {
    /// Not JSON at all.
    #[error("rosbridge: not JSON at line {line}, column {column}")]
    NotJson {
        /// Where the parser stopped.
        line: usize,
        /// Where the parser stopped.
        column: usize,
    },
    /// JSON, but not an object with a string `"op"`.
    #[error("rosbridge: a message must be an object with a string \"op\"")]
    NoOp,
    /// A real rosbridge op this crate does not handle (`call_service`, actions, ...).
    #[error("rosbridge: op `{op}` is not handled here")]
    Unhandled {
        /// The op.
        op: String,
    },
    /// An op that rosbridge v2 does not define.
    #[error("rosbridge: unknown op `{op}`")]
    UnknownOp {
        /// The op.
        op: String,
    },
    /// A known op whose fields are missing or of the wrong type.
    #[error("rosbridge: bad `{op}`: {reason}")]
    BadFields {
        /// The op.
        op: String,
        /// What serde found.
        reason: String,
    },
    /// A `publish`'s `msg` does not decode as the topic's message type.
    #[error("rosbridge: message on `{topic}` is not a {msg_type}: {reason}")]
    BadMessage {
        /// The topic.
        topic: String,
        /// The type expected.
        msg_type: &'static str,
        /// What serde found.
        reason: String,
    },
    /// A message could not be turned into JSON.
    #[error("rosbridge: cannot encode: {reason}")]
    Encode {
        /// What serde found.
        reason: String,
    },
    /// A fragment does not fit the message being assembled, or the message would be too long.
    #[error("rosbridge: bad fragment {num}/{total}: {reason}")]
    BadFragment {
        /// The piece's index.
        num: u32,
        /// The pieces announced.
        total: u32,
        /// What is wrong.
        reason: &'static str,
    },
}

/// Decodes one text frame into an [`Op`].
///
/// # Errors
/// [`ProtocolError::NotJson`], [`NoOp`](ProtocolError::NoOp),
/// [`Unhandled`](ProtocolError::Unhandled) for the protocol's other ops,
/// [`UnknownOp`](ProtocolError::UnknownOp) or [`BadFields`](ProtocolError::BadFields).
pub fn decode(text: &str) -> Result<Op, ProtocolError> {
    let value: Value = serde_json::from_str(text).map_err(|e| ProtocolError::NotJson {
        line: e.line(),
        column: e.column(),
    })?;
    let op = value
        .get("op")
        .and_then(Value::as_str)
        .ok_or(ProtocolError::NoOp)?;
    match op {
        "advertise" | "unadvertise" | "publish" | "subscribe" | "unsubscribe" | "status"
        | "fragment" => {}
        other if OTHER_OPS.contains(&other) => {
            return Err(ProtocolError::Unhandled {
                op: other.to_string(),
            });
        }
        other => {
            return Err(ProtocolError::UnknownOp {
                op: other.to_string(),
            });
        }
    }
    let op = op.to_string();
    serde_json::from_value(value).map_err(|e| ProtocolError::BadFields {
        op,
        reason: e.to_string(),
    })
}

/// Decodes a `publish`'s `msg` as `T`.
///
/// # Errors
/// [`ProtocolError::BadMessage`] naming the topic and type.
pub fn decode_msg<T: serde::de::DeserializeOwned>(
    topic: &str,
    msg_type: &'static str,
    msg: Value,
) -> Result<T, ProtocolError> {
    serde_json::from_value(msg).map_err(|e| ProtocolError::BadMessage {
        topic: topic.to_string(),
        msg_type,
        reason: e.to_string(),
    })
}

/// The most pieces a fragmented message may have.
pub const MAX_FRAGMENTS: u32 = 1024;
/// The longest message reassembled from fragments, bytes.
pub const MAX_FRAGMENTED_LEN: usize = 4 << 20;

/// Joins `fragment` ops into the message they split (`docs/protocols/haptics.md` §2.2, `fragment`).
///
/// One message is assembled at a time, as the server sends the pieces of a message in a row; a
/// piece of another message, a repeated or out-of-range index, or a total beyond
/// [`MAX_FRAGMENTS`] / [`MAX_FRAGMENTED_LEN`] drops what was gathered and is reported.
#[derive(Debug, Default)]
pub struct FragmentAssembler {
    id: Option<Id>,
    parts: Vec<Option<String>>,
    len: usize,
}

impl FragmentAssembler {
    /// An assembler with nothing gathered.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one piece; returns the whole message's text once its last piece is in.
    ///
    /// # Errors
    /// [`ProtocolError::BadFragment`]; what was gathered is dropped.
    pub fn push(
        &mut self,
        id: Id,
        data: String,
        num: u32,
        total: u32,
    ) -> Result<Option<String>, ProtocolError> {
        let bad = |reason| ProtocolError::BadFragment { num, total, reason };
        if total == 0 || total > MAX_FRAGMENTS {
            self.reset();
            return Err(bad("total out of range"));
        }
        if num >= total {
            self.reset();
            return Err(bad("index beyond total"));
        }
        if self.id.as_ref() != Some(&id) || self.parts.len() != total as usize {
            if self.id.is_some() {
                // A new message started before the last one finished: the old one is lost.
                self.reset();
                if num != 0 {
                    return Err(bad("piece of a message whose start was lost"));
                }
            }
            self.id = Some(id);
            self.parts = vec![None; total as usize];
        }
        self.len = self.len.saturating_add(data.len());
        if self.len > MAX_FRAGMENTED_LEN {
            self.reset();
            return Err(bad("message too long"));
        }
        match self.parts.get_mut(num as usize) {
            Some(slot @ None) => *slot = Some(data),
            _ => {
                self.reset();
                return Err(bad("repeated piece"));
            }
        }
        if self.parts.iter().all(Option::is_some) {
            let whole: String = self.parts.iter().flatten().map(String::as_str).collect();
            self.reset();
            Ok(Some(whole))
        } else {
            Ok(None)
        }
    }

    fn reset(&mut self) {
        self.id = None;
        self.parts.clear();
        self.len = 0;
    }
}

/// A ROS time stamp: whole seconds and nanoseconds (ROS 2 `builtin_interfaces/Time`; the ROS 1
/// spelling `secs` / `nsecs` is accepted on input).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    #[serde(alias = "secs")]
    pub sec: i64,
    /// Nanoseconds within the second.
    #[serde(alias = "nsecs")]
    pub nanosec: u32,
}

impl Time {
    /// The stamp in seconds.
    pub fn as_secs_f64(&self) -> f64 {
        self.sec as f64 + f64::from(self.nanosec) * 1e-9
    }

    /// Whether the stamp is unset (rosbridge fills a missing header with "now", a publisher
    /// that never sets it sends zero).
    pub fn is_zero(&self) -> bool {
        self.sec == 0 && self.nanosec == 0
    }

    /// A stamp `secs` seconds after the ROS epoch (negative and non-finite give zero).
    pub fn from_secs_f64(secs: f64) -> Time {
        if !(secs.is_finite() && secs > 0.0) {
            return Time::default();
        }
        let whole = secs.floor();
        let nanos = ((secs - whole) * 1e9).round().clamp(0.0, 999_999_999.0);
        Time {
            sec: whole as i64,
            nanosec: nanos as u32,
        }
    }
}

/// `std_msgs/Header` (ROS 1's `seq` is ignored).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was measured, on the ROS machine's clock.
    #[serde(default)]
    pub stamp: Time,
    /// The frame the data is expressed in (the ROS 2 Omni node's `reference_frame`,
    /// default `/map`).
    #[serde(default)]
    pub frame_id: String,
}

/// `geometry_msgs/Vector3` (also used for `Point`): metres, m/s, rad/s or newtons by context.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// X component.
    pub x: f64,
    /// Y component.
    pub y: f64,
    /// Z component.
    pub z: f64,
}

impl Vector3 {
    /// As an `nalgebra` vector.
    pub fn to_na(self) -> nalgebra::Vector3<f64> {
        nalgebra::Vector3::new(self.x, self.y, self.z)
    }

    /// From an `nalgebra` vector.
    pub fn from_na(v: &nalgebra::Vector3<f64>) -> Self {
        Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

/// `geometry_msgs/Quaternion`, `(x, y, z, w)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// X component.
    pub x: f64,
    /// Y component.
    pub y: f64,
    /// Z component.
    pub z: f64,
    /// W (scalar) component.
    pub w: f64,
}

impl Default for Quaternion {
    /// The identity (the ROS 2 default).
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/Pose`: position (m) and orientation of a frame in the header's frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseStamped`: the ROS 2 Omni node's `phantom/pose`, in metres with its
/// default `units = mm` (`docs/protocols/haptics.md` §2.1).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    #[serde(default)]
    pub header: Header,
    /// The stylus tip.
    pub pose: Pose,
}

/// `geometry_msgs/Twist`: linear (m/s) and angular (rad/s) velocity (the UFRJ node's
/// `[prefix]/twist`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity, m/s.
    pub linear: Vector3,
    /// Angular velocity, rad/s.
    pub angular: Vector3,
}

/// `geometry_msgs/TwistStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    /// Stamp and frame.
    #[serde(default)]
    pub header: Header,
    /// The velocity.
    pub twist: Twist,
}

/// A twist topic's message: `TwistStamped` or a bare `Twist` (told apart by the `twist` field).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum AnyTwist {
    /// `geometry_msgs/TwistStamped`.
    Stamped(TwistStamped),
    /// `geometry_msgs/Twist`.
    Bare(Twist),
}

impl AnyTwist {
    /// The velocity, whichever form it came in.
    pub fn twist(&self) -> Twist {
        match self {
            AnyTwist::Stamped(t) => t.twist,
            AnyTwist::Bare(t) => *t,
        }
    }
}

/// `omni_msgs/OmniButtonEvent` (ROS 2 `omni_common`; the same fields as ROS 1
/// `phantom_omni/PhantomButtonEvent`): 1 while a button is held, published on change
/// (`docs/protocols/haptics.md` §2.1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct OmniButtonEvent {
    /// The grey (first) stylus button: the deadman.
    pub grey_button: i32,
    /// The white (second) stylus button.
    pub white_button: i32,
}

/// `omni_msgs/OmniFeedback`: the force the ROS node renders at the tip (N, in the node's
/// frame) and a lock target position (m; unused by the ROS 2 node, whose lock code is
/// commented out) (`docs/protocols/haptics.md` §2.1).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OmniFeedback {
    /// Force, N, in the ROS node's frame.
    pub force: Vector3,
    /// Lock target, m (sent as zero).
    pub position: Vector3,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fragments_join_in_any_order() {
        let mut a = FragmentAssembler::new();
        assert_eq!(a.push("m".into(), "{\"op\":".into(), 0, 3), Ok(None));
        assert_eq!(a.push("m".into(), "}".into(), 2, 3), Ok(None));
        assert_eq!(
            a.push("m".into(), "\"status\"".into(), 1, 3),
            Ok(Some("{\"op\":\"status\"}".to_string()))
        );
        assert!(a.push("m".into(), "x".into(), 3, 3).is_err());
        assert!(a.push("m".into(), "x".into(), 0, 0).is_err());
    }

    #[test]
    fn time_round_trips_through_seconds() {
        let t = Time::from_secs_f64(12.25);
        assert_eq!(
            t,
            Time {
                sec: 12,
                nanosec: 250_000_000
            }
        );
        assert!((t.as_secs_f64() - 12.25).abs() < 1e-12);
        assert!(Time::from_secs_f64(f64::NAN).is_zero());
    }
}
