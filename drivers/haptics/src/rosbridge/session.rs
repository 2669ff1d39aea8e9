//! The client's protocol logic without I/O: what to send on connecting, how to read what the
//! server delivers, the newest stylus state in `mo`, and the staleness rules.
//!
//! The driver feeds it text frames stamped on its injected clock; the tests can drive it the
//! same way with no socket at all.

use core::time::Duration;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use tandem_hal::haptic::check_force;
use tandem_hal::{Buttons, HapticSample, MonoTime};

use super::config::RosbridgeOmniConfig;
use super::error::{CloseCause, RosbridgeError};
use super::protocol::{
    self, AnyTwist, FragmentAssembler, Id, OmniButtonEvent, OmniFeedback, Op, PoseStamped,
    ProtocolError,
};

/// Counters of what the client received and sent. Malformed input is counted here and
/// otherwise ignored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RosbridgeStats {
    /// Whether the WebSocket is open.
    pub connected: bool,
    /// Why it closed, once it has.
    pub closed: Option<CloseCause>,
    /// Pose messages used.
    pub poses: u64,
    /// Button messages used.
    pub buttons: u64,
    /// Twist messages used.
    pub twists: u64,
    /// Frames that are not rosbridge ops (not JSON, no `op`, wrong fields, binary frames,
    /// bad fragments) or whose message does not decode as its topic's type.
    pub malformed: u64,
    /// Messages that decoded but carry non-finite values.
    pub bad_values: u64,
    /// Ops rosbridge defines that a topic client does not handle, and ops it does not define.
    pub unknown_ops: u64,
    /// `publish`es on topics not subscribed to, and ops a server does not send to a client.
    pub ignored: u64,
    /// `status` messages of level `error` (an unknown message type, a bad publish, ...).
    pub status_errors: u64,
    /// `status` messages of other levels.
    pub status_other: u64,
    /// Fragments received.
    pub fragments: u64,
    /// Force messages sent.
    pub forces_sent: u64,
    /// Links opened again by [`RosbridgeOmni::reconnect`](super::RosbridgeOmni::reconnect).
    pub reconnects: u64,
    /// Times `command_timeout` passed on the injected clock without a `set_force`; a zero
    /// force was published each time.
    pub force_timeouts: u64,
    /// Whether the force is held at zero now for want of a fresh `set_force`.
    pub force_expired: bool,
    /// Times the I/O thread stopped reading after its budget of frames in a row to send the
    /// force (a flood of incoming frames).
    pub read_budget_spent: u64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Link {
    Connecting,
    Open { since: MonoTime },
    Closed { cause: CloseCause },
}

/// The newest pose, with what differentiating needs.
#[derive(Clone, Copy, Debug)]
struct Received {
    /// Receipt time on the driver's clock: the sample's stamp.
    at: MonoTime,
    /// The ROS header stamp in seconds (0 when unset).
    ros_secs: f64,
    /// Position in the ROS frame, m (scaled).
    position: Vector3<f64>,
    /// Orientation in the ROS frame.
    orientation: UnitQuaternion<f64>,
}

/// The client's state: topics, frames, newest stylus state and counters.
#[derive(Debug)]
pub struct Session {
    pose_topic: String,
    pose_type: String,
    button_topic: String,
    button_type: String,
    twist_topic: Option<String>,
    twist_type: String,
    force_topic: String,
    force_type: String,
    throttle_ms: u32,
    t_mo_ros: Isometry3<f64>,
    r_tip: UnitQuaternion<f64>,
    scale: f64,
    max_force: f64,
    stale_after: Duration,
    disconnect_after: Duration,
    link: Link,
    newest: Option<Received>,
    /// Linear and angular velocity in the ROS frame.
    velocity: Vector3<f64>,
    angular_velocity: Vector3<f64>,
    twist_seen: bool,
    buttons: Buttons,
    stats: RosbridgeStats,
    fragments: FragmentAssembler,
}

/// The id of the pose subscription.
pub const POSE_ID: &str = "tandem_pose";
/// The id of the button subscription.
pub const BUTTON_ID: &str = "tandem_button";
/// The id of the twist subscription.
pub const TWIST_ID: &str = "tandem_twist";
/// The id of the force advertisement.
pub const FORCE_ID: &str = "tandem_force";

impl Session {
    /// A session for `config`, not connected.
    ///
    /// # Errors
    /// [`RosbridgeError::Config`] for a bad configuration.
    pub fn new(config: &RosbridgeOmniConfig) -> Result<Self, RosbridgeError> {
        config.validate()?;
        let [roll, pitch, yaw] = config.tip_rpy;
        Ok(Session {
            pose_topic: config.pose_topic.clone(),
            pose_type: config.pose_type.clone(),
            button_topic: config.button_topic.clone(),
            button_type: config.button_type.clone(),
            twist_topic: (!config.twist_topic.is_empty()).then(|| config.twist_topic.clone()),
            twist_type: config.twist_type.clone(),
            force_topic: config.force_topic.clone(),
            force_type: config.force_type.clone(),
            throttle_ms: config.throttle_ms(),
            t_mo_ros: config.transform.isometry(),
            r_tip: UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            scale: config.position_scale,
            max_force: config.max_force,
            stale_after: config.stale_after(),
            disconnect_after: config.disconnect_after(),
            link: Link::Connecting,
            newest: None,
            velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
            twist_seen: false,
            buttons: Buttons::NONE,
            stats: RosbridgeStats::default(),
            fragments: FragmentAssembler::new(),
        })
    }

    /// What to send once the WebSocket is open: advertise the force topic, subscribe to the
    /// pose (throttled to `rate_hz`, newest only), the buttons (every event) and the twist if
    /// configured (`docs/protocols/haptics.md` §2.2).
    pub fn opening(&self) -> Vec<Op> {
        let mut ops = vec![
            Op::Advertise {
                id: Some(Id::from(FORCE_ID)),
                topic: self.force_topic.clone(),
                msg_type: self.force_type.clone(),
            },
            Op::Subscribe {
                id: Some(Id::from(POSE_ID)),
                topic: self.pose_topic.clone(),
                msg_type: Some(self.pose_type.clone()),
                throttle_rate: Some(self.throttle_ms),
                queue_length: Some(1),
                fragment_size: None,
                compression: None,
            },
            // Button events come on change only: a throttle could drop a release.
            Op::Subscribe {
                id: Some(Id::from(BUTTON_ID)),
                topic: self.button_topic.clone(),
                msg_type: Some(self.button_type.clone()),
                throttle_rate: None,
                queue_length: Some(10),
                fragment_size: None,
                compression: None,
            },
        ];
        if let Some(topic) = &self.twist_topic {
            ops.push(Op::Subscribe {
                id: Some(Id::from(TWIST_ID)),
                topic: topic.clone(),
                msg_type: Some(self.twist_type.clone()),
                throttle_rate: Some(self.throttle_ms),
                queue_length: Some(1),
                fragment_size: None,
                compression: None,
            });
        }
        ops
    }

    /// What to send before closing: a zero force (the ROS node holds the last force it got
    /// forever), then unsubscribe and unadvertise.
    pub fn closing(&self) -> Vec<Op> {
        let mut ops = vec![self.force_op_ros(Vector3::zeros())];
        for (id, topic) in [
            (POSE_ID, Some(&self.pose_topic)),
            (BUTTON_ID, Some(&self.button_topic)),
            (TWIST_ID, self.twist_topic.as_ref()),
        ] {
            if let Some(topic) = topic {
                ops.push(Op::Unsubscribe {
                    id: Some(Id::from(id)),
                    topic: topic.clone(),
                });
            }
        }
        ops.push(Op::Unadvertise {
            id: Some(Id::from(FORCE_ID)),
            topic: self.force_topic.clone(),
        });
        ops
    }

    /// A new link is about to be opened: what the old one said about the stylus is forgotten
    /// (a pose from before the gap must not come back as fresh, nor a button held), the
    /// counters stay.
    pub fn on_reconnecting(&mut self) {
        self.link = Link::Connecting;
        self.newest = None;
        self.velocity = Vector3::zeros();
        self.angular_velocity = Vector3::zeros();
        self.twist_seen = false;
        self.buttons = Buttons::NONE;
        self.fragments = FragmentAssembler::new();
        self.stats.connected = false;
        self.stats.closed = None;
        self.stats.reconnects += 1;
    }

    /// The WebSocket opened at `now`.
    pub fn on_open(&mut self, now: MonoTime) {
        self.link = Link::Open { since: now };
        self.stats.connected = true;
    }

    /// The WebSocket closed.
    pub fn on_close(&mut self, cause: CloseCause) {
        if !matches!(self.link, Link::Closed { .. }) {
            self.link = Link::Closed { cause };
            self.stats.connected = false;
            self.stats.closed = Some(cause);
        }
    }

    /// A binary frame: this client speaks JSON only (no CBOR), so it is counted and dropped.
    pub fn on_binary(&mut self) {
        self.stats.malformed += 1;
    }

    /// A text frame received at `now`.
    pub fn on_text(&mut self, text: &str, now: MonoTime) {
        self.on_decoded(protocol::decode(text), now);
    }

    /// A frame decoded by [`protocol::decode`] (outside any lock), received at `now`.
    pub fn on_decoded(&mut self, decoded: Result<Op, ProtocolError>, now: MonoTime) {
        match decoded {
            Ok(Op::Fragment {
                id,
                data,
                num,
                total,
            }) => {
                self.stats.fragments += 1;
                match self.fragments.push(id, data, num, total) {
                    Ok(Some(whole)) => match protocol::decode(&whole) {
                        // A fragment of fragments is not in the protocol.
                        Ok(Op::Fragment { .. }) => self.stats.malformed += 1,
                        other => self.on_decoded(other, now),
                    },
                    Ok(None) => {}
                    Err(_) => self.stats.malformed += 1,
                }
            }
            Ok(Op::Publish { topic, msg, .. }) => self.on_publish(&topic, msg, now),
            Ok(Op::Status { level, .. }) => {
                if level == "error" {
                    self.stats.status_errors += 1;
                } else {
                    self.stats.status_other += 1;
                }
            }
            Ok(_) => self.stats.ignored += 1,
            Err(ProtocolError::Unhandled { .. } | ProtocolError::UnknownOp { .. }) => {
                self.stats.unknown_ops += 1;
            }
            Err(_) => self.stats.malformed += 1,
        }
    }

    fn on_publish(&mut self, topic: &str, msg: serde_json::Value, now: MonoTime) {
        if topic == self.pose_topic {
            match protocol::decode_msg::<PoseStamped>(topic, "PoseStamped", msg) {
                Ok(pose) => self.on_pose(&pose, now),
                Err(_) => self.stats.malformed += 1,
            }
        } else if topic == self.button_topic {
            match protocol::decode_msg::<OmniButtonEvent>(topic, "OmniButtonEvent", msg) {
                Ok(event) => {
                    self.stats.buttons += 1;
                    self.buttons = Buttons {
                        primary: event.grey_button != 0,
                        secondary: event.white_button != 0,
                        docked: false,
                    };
                }
                Err(_) => self.stats.malformed += 1,
            }
        } else if self.twist_topic.as_deref() == Some(topic) {
            match protocol::decode_msg::<AnyTwist>(topic, "Twist", msg) {
                Ok(twist) => {
                    let t = twist.twist();
                    if t.linear.is_finite() && t.angular.is_finite() {
                        self.stats.twists += 1;
                        self.twist_seen = true;
                        self.velocity = t.linear.to_na() * self.scale;
                        self.angular_velocity = t.angular.to_na();
                    } else {
                        self.stats.bad_values += 1;
                    }
                }
                Err(_) => self.stats.malformed += 1,
            }
        } else {
            self.stats.ignored += 1;
        }
    }

    fn on_pose(&mut self, msg: &PoseStamped, now: MonoTime) {
        let p = msg.pose.position;
        let q = msg.pose.orientation;
        let quaternion = nalgebra::Quaternion::new(q.w, q.x, q.y, q.z);
        if !(p.is_finite() && quaternion.coords.iter().all(|c| c.is_finite())) {
            self.stats.bad_values += 1;
            return;
        }
        // An all-zero quaternion is ROS 1's default for an unset orientation: read it as none.
        let orientation = if quaternion.norm() < 1e-9 {
            UnitQuaternion::identity()
        } else {
            UnitQuaternion::from_quaternion(quaternion)
        };
        let received = Received {
            at: now,
            ros_secs: if msg.header.stamp.is_zero() {
                0.0
            } else {
                msg.header.stamp.as_secs_f64()
            },
            position: p.to_na() * self.scale,
            orientation,
        };
        if !self.twist_seen {
            self.differentiate(&received);
        }
        self.newest = Some(received);
        self.stats.poses += 1;
    }

    /// Velocity from two successive poses: over the ROS stamps when both have one (they are
    /// measurement times; receipt times carry the link's jitter), else over receipt times.
    fn differentiate(&mut self, new: &Received) {
        let Some(old) = self.newest else {
            return;
        };
        let gap = new.at.saturating_duration_since(old.at);
        if gap > self.stale_after {
            // The previous pose is too old for a meaningful difference.
            self.velocity = Vector3::zeros();
            self.angular_velocity = Vector3::zeros();
            return;
        }
        let dt = if old.ros_secs > 0.0 && new.ros_secs > old.ros_secs {
            new.ros_secs - old.ros_secs
        } else {
            gap.as_secs_f64()
        };
        if dt > 0.0 {
            self.velocity = (new.position - old.position) / dt;
            let delta = new.orientation * old.orientation.inverse();
            self.angular_velocity = delta.scaled_axis() / dt;
        }
    }

    /// The newest stylus state in `mo`, if it is fresh at `now`. Allocation-free.
    ///
    /// # Errors
    /// `Closed` / `Silent` (`Disconnected`), `NoPose` / `Stale` (`Timeout`).
    pub fn sample(&self, now: MonoTime) -> Result<HapticSample, RosbridgeError> {
        let since = match self.link {
            Link::Closed { cause } => return Err(RosbridgeError::Closed { cause }),
            Link::Connecting => {
                return Err(RosbridgeError::Closed {
                    cause: CloseCause::EndOfStream,
                });
            }
            Link::Open { since } => since,
        };
        let Some(newest) = self.newest else {
            let waited = now.saturating_duration_since(since);
            return Err(if waited > self.disconnect_after {
                RosbridgeError::Silent {
                    silent: waited,
                    limit: self.disconnect_after,
                }
            } else {
                RosbridgeError::NoPose { waited }
            });
        };
        let age = now.saturating_duration_since(newest.at);
        if age > self.disconnect_after {
            return Err(RosbridgeError::Silent {
                silent: age,
                limit: self.disconnect_after,
            });
        }
        if age > self.stale_after {
            return Err(RosbridgeError::Stale {
                age,
                limit: self.stale_after,
            });
        }
        let tip = Isometry3::from_parts(
            Translation3::from(newest.position),
            newest.orientation * self.r_tip,
        );
        let rotation = self.t_mo_ros.rotation;
        Ok(HapticSample {
            stamp: newest.at,
            pose: self.t_mo_ros * tip,
            velocity: rotation * self.velocity,
            angular_velocity: rotation * self.angular_velocity,
            buttons: self.buttons,
        })
    }

    /// Checks a force in `mo` (N) against the limit and turns it into the ROS frame.
    ///
    /// # Errors
    /// [`RosbridgeError::Command`] (`Rejected` for non-finite, `LimitExceeded` beyond
    /// `max_force`).
    pub fn force_to_ros(&self, force_mo: Vector3<f64>) -> Result<Vector3<f64>, RosbridgeError> {
        check_force(&force_mo, self.max_force).map_err(RosbridgeError::Command)?;
        Ok(self.t_mo_ros.rotation.inverse() * force_mo)
    }

    /// The `publish` of a force already in the ROS frame (N).
    pub fn force_op_ros(&self, force_ros: Vector3<f64>) -> Op {
        let feedback = OmniFeedback {
            force: protocol::Vector3::from_na(&force_ros),
            position: protocol::Vector3::default(),
        };
        Op::publish(&self.force_topic, &feedback).unwrap_or(Op::Publish {
            id: None,
            topic: self.force_topic.clone(),
            msg: serde_json::Value::Null,
        })
    }

    /// Counts a force message sent.
    pub fn count_force_sent(&mut self) {
        self.stats.forces_sent += 1;
    }

    /// Records that the force expired (`true`, counted) or was renewed (`false`).
    pub fn set_force_expired(&mut self, expired: bool) {
        if expired && !self.stats.force_expired {
            self.stats.force_timeouts += 1;
        }
        self.stats.force_expired = expired;
    }

    /// Counts a read budget spent (see [`RosbridgeStats::read_budget_spent`]).
    pub fn count_read_budget_spent(&mut self) {
        self.stats.read_budget_spent += 1;
    }

    /// The counters.
    pub fn stats(&self) -> RosbridgeStats {
        self.stats
    }

    /// The newest buttons (released until the first button event: the node publishes on
    /// change only).
    pub fn buttons(&self) -> Buttons {
        self.buttons
    }
}
