//! The rosbridge Omni driver: golden rosbridge v2 messages, the session without I/O, and the
//! driver against the mock rosbridge server over loopback, driven by a manual clock.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use nalgebra::{UnitQuaternion, Vector3};
use serde_json::json;
use tandem_hal::contract::{self, HapticOptions};
use tandem_hal::{Clock, Error as _, ErrorKind, HapticDevice, ManualClock, MonoTime};
use tandem_haptics::rosbridge::protocol::{
    self, AnyTwist, Id, OmniButtonEvent, OmniFeedback, Op, PoseStamped, ProtocolError, Time,
};
use tandem_haptics::rosbridge::{
    CloseCause, RosbridgeError, RosbridgeOmni, RosbridgeOmniConfig, Session,
};
use tandem_haptics_emulator::rosbridge::{MockRosbridge, MockRosbridgeConfig, StylusState};

/// A guard against a hung test, never a synchronisation: waits end as soon as their
/// condition holds.
const IDLE: Duration = Duration::from_secs(20);
const STEP: Duration = Duration::from_millis(10);

// --- Golden messages ---------------------------------------------------------------------

#[test]
fn spec_examples_encode_byte_for_byte() {
    // `docs/protocols/haptics.md` §2.2 "Examples for this suite".
    let advertise = Op::Advertise {
        id: None,
        topic: "/phantom/force_feedback".into(),
        msg_type: "omni_msgs/msg/OmniFeedback".into(),
    };
    assert_eq!(
        advertise.to_json(),
        r#"{"op":"advertise","topic":"/phantom/force_feedback","type":"omni_msgs/msg/OmniFeedback"}"#
    );
    let subscribe = Op::Subscribe {
        id: Some(Id::from("pose1")),
        topic: "/phantom/pose".into(),
        msg_type: Some("geometry_msgs/msg/PoseStamped".into()),
        throttle_rate: None,
        queue_length: Some(1),
        fragment_size: None,
        compression: None,
    };
    assert_eq!(
        subscribe.to_json(),
        r#"{"op":"subscribe","id":"pose1","topic":"/phantom/pose","type":"geometry_msgs/msg/PoseStamped","queue_length":1}"#
    );
    let feedback = OmniFeedback {
        force: protocol::Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.5,
        },
        position: protocol::Vector3::default(),
    };
    // serde writes floats with a decimal point; the spec's `0` and our `0.0` are the same JSON
    // number to rosbridge.
    assert_eq!(
        Op::publish("/phantom/force_feedback", &feedback)
            .unwrap()
            .to_json(),
        r#"{"op":"publish","topic":"/phantom/force_feedback","msg":{"force":{"x":0.0,"y":0.0,"z":0.5},"position":{"x":0.0,"y":0.0,"z":0.0}}}"#
    );
}

#[test]
fn spec_examples_decode() {
    let op = protocol::decode(
        r#"{"op":"publish","topic":"/phantom/force_feedback","msg":{"force":{"x":0,"y":0,"z":0.5},"position":{"x":0,"y":0,"z":0}}}"#,
    )
    .unwrap();
    let Op::Publish { topic, msg, .. } = op else {
        panic!("not a publish: {op:?}");
    };
    let feedback: OmniFeedback = protocol::decode_msg(&topic, "OmniFeedback", msg).unwrap();
    assert_eq!(feedback.force.z, 0.5);
    let op = protocol::decode(
        r#"{"op":"subscribe","id":"pose1","topic":"/phantom/pose","type":"geometry_msgs/msg/PoseStamped","queue_length":1}"#,
    )
    .unwrap();
    assert!(matches!(
        op,
        Op::Subscribe {
            queue_length: Some(1),
            ..
        }
    ));
    let op =
        protocol::decode(r#"{"op":"status","level":"error","msg":"no type omni_msgs","id":7}"#)
            .unwrap();
    assert_eq!(
        op,
        Op::Status {
            id: Some(Id::Number(7)),
            level: "error".into(),
            msg: "no type omni_msgs".into()
        }
    );
}

#[test]
fn the_driver_opens_with_advertise_and_subscribes() {
    let session = Session::new(&RosbridgeOmniConfig::default()).unwrap();
    let opening: Vec<String> = session.opening().iter().map(Op::to_json).collect();
    assert_eq!(
        opening,
        [
            r#"{"op":"advertise","id":"tandem_force","topic":"/phantom/force_feedback","type":"omni_msgs/msg/OmniFeedback"}"#,
            r#"{"op":"subscribe","id":"tandem_pose","topic":"/phantom/pose","type":"geometry_msgs/msg/PoseStamped","throttle_rate":10,"queue_length":1}"#,
            r#"{"op":"subscribe","id":"tandem_button","topic":"/phantom/button","type":"omni_msgs/msg/OmniButtonEvent","queue_length":10}"#,
        ]
    );
    let closing: Vec<String> = session.closing().iter().map(Op::to_json).collect();
    assert_eq!(
        closing,
        [
            r#"{"op":"publish","topic":"/phantom/force_feedback","msg":{"force":{"x":0.0,"y":0.0,"z":0.0},"position":{"x":0.0,"y":0.0,"z":0.0}}}"#,
            r#"{"op":"unsubscribe","id":"tandem_pose","topic":"/phantom/pose"}"#,
            r#"{"op":"unsubscribe","id":"tandem_button","topic":"/phantom/button"}"#,
            r#"{"op":"unadvertise","id":"tandem_force","topic":"/phantom/force_feedback"}"#,
        ]
    );
}

#[test]
fn ros_messages_decode_in_ros2_and_ros1_spellings() {
    let ros2 = json!({
        "header": {"stamp": {"sec": 12, "nanosec": 500_000_000}, "frame_id": "/map"},
        "pose": {"position": {"x": 0.01, "y": 0.02, "z": 0.03},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
    });
    let pose: PoseStamped = protocol::decode_msg("/phantom/pose", "PoseStamped", ros2).unwrap();
    assert_eq!(
        pose.header.stamp,
        Time {
            sec: 12,
            nanosec: 500_000_000
        }
    );
    assert_eq!(pose.pose.position.y, 0.02);
    let ros1 = json!({
        "header": {"seq": 4, "stamp": {"secs": 3, "nsecs": 7}, "frame_id": "base"},
        "pose": {"position": {"x": 1, "y": 2, "z": 3},
                 "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}
    });
    let pose: PoseStamped = protocol::decode_msg("omni1_pose", "PoseStamped", ros1).unwrap();
    assert_eq!(pose.header.stamp, Time { sec: 3, nanosec: 7 });
    // The UFRJ node's button message carries extra fields.
    let button: OmniButtonEvent = protocol::decode_msg(
        "omni/button_state",
        "OmniButtonEvent",
        json!({"grey_button": 1, "white_button": 0, "grey_button_clicked": true}),
    )
    .unwrap();
    assert_eq!(button.grey_button, 1);
    let bare: AnyTwist = protocol::decode_msg(
        "omni/twist",
        "Twist",
        json!({"linear": {"x": 1, "y": 0, "z": 0}, "angular": {"x": 0, "y": 0, "z": 2}}),
    )
    .unwrap();
    assert_eq!(bare.twist().angular.z, 2.0);
    // NaN arrives as null in rosbridge's JSON mode: not a pose.
    let nan = json!({"pose": {"position": {"x": null, "y": 0, "z": 0},
                               "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}});
    assert!(matches!(
        protocol::decode_msg::<PoseStamped>("/phantom/pose", "PoseStamped", nan),
        Err(ProtocolError::BadMessage { .. })
    ));
}

#[test]
fn malformed_frames_are_named() {
    type Check = fn(&ProtocolError) -> bool;
    let cases: [(&str, Check); 6] = [
        ("{not json", |e| matches!(e, ProtocolError::NotJson { .. })),
        ("[1,2]", |e| matches!(e, ProtocolError::NoOp)),
        (r#"{"op":5}"#, |e| matches!(e, ProtocolError::NoOp)),
        (
            r#"{"op":"teleport"}"#,
            |e| matches!(e, ProtocolError::UnknownOp { op } if op == "teleport"),
        ),
        (r#"{"op":"call_service","service":"/x"}"#, |e| {
            matches!(e, ProtocolError::Unhandled { .. })
        }),
        (
            r#"{"op":"publish","msg":{}}"#,
            |e| matches!(e, ProtocolError::BadFields { op, .. } if op == "publish"),
        ),
    ];
    for (text, expected) in cases {
        let e = protocol::decode(text).unwrap_err();
        assert!(expected(&e), "{text}: {e:?}");
    }
}

// --- The session, no I/O -----------------------------------------------------------------

fn pose_frame(topic: &str, secs: f64, p: [f64; 3]) -> String {
    json!({"op": "publish", "topic": topic, "msg": {
        "header": {"stamp": Time::from_secs_f64(secs), "frame_id": "/map"},
        "pose": {"position": {"x": p[0], "y": p[1], "z": p[2]},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}})
    .to_string()
}

#[test]
fn session_puts_the_ros_pose_into_mo_and_forces_back() {
    let mut s = Session::new(&RosbridgeOmniConfig::default()).unwrap();
    let t0 = MonoTime::from_secs_f64(1.0);
    s.on_open(t0);
    assert_eq!(s.sample(t0).unwrap_err().kind(), ErrorKind::Timeout);
    // ROS frame: X right, Y into the screen, Z up.
    s.on_text(&pose_frame("/phantom/pose", 100.0, [0.01, 0.02, 0.03]), t0);
    s.on_text(
        &pose_frame("/phantom/pose", 100.01, [0.02, 0.02, 0.03]),
        t0 + STEP,
    );
    let sample = s.sample(t0 + STEP).unwrap();
    // mo: X toward the operator (= -Y_ros), Y right (= X_ros), Z up.
    let p = sample.pose.translation.vector;
    assert!((p - Vector3::new(-0.02, 0.02, 0.03)).norm() < 1e-12, "{p}");
    // 1 cm to the right in 10 ms of ROS time: 1 m/s along mo Y.
    assert!(
        (sample.velocity - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-9,
        "{}",
        sample.velocity
    );
    assert_eq!(sample.stamp, t0 + STEP);
    // A push toward the operator is -Y in the ROS frame.
    let f = s.force_to_ros(Vector3::new(1.0, 0.0, 0.0)).unwrap();
    assert!((f - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12, "{f}");
    assert_eq!(
        s.force_to_ros(Vector3::new(0.0, 0.0, 4.0))
            .unwrap_err()
            .kind(),
        ErrorKind::LimitExceeded
    );
    assert_eq!(
        s.force_to_ros(Vector3::new(f64::NAN, 0.0, 0.0))
            .unwrap_err()
            .kind(),
        ErrorKind::Rejected
    );
}

#[test]
fn session_counts_and_ignores_malformed_input() {
    let mut s = Session::new(&RosbridgeOmniConfig::default()).unwrap();
    let t = MonoTime::from_secs_f64(1.0);
    s.on_open(t);
    s.on_text(&pose_frame("/phantom/pose", 1.0, [0.0, 0.0, 0.0]), t);
    let good = s.sample(t).unwrap();
    for bad in [
        "",
        "{",
        "null",
        r#"{"op":"publish","topic":"/phantom/pose","msg":{"pose":7}}"#,
        r#"{"op":"publish","topic":"/phantom/button","msg":{"grey_button":"yes"}}"#,
        r#"{"op":"fragment","id":"f","data":"x","num":4,"total":2}"#,
    ] {
        s.on_text(bad, t);
    }
    s.on_binary();
    s.on_text(r#"{"op":"launch_missiles"}"#, t);
    s.on_text(r#"{"op":"publish","topic":"/other","msg":{}}"#, t);
    s.on_text(
        r#"{"op":"status","level":"error","msg":"Unable to load the manifest for package omni_msgs"}"#,
        t,
    );
    let stats = s.stats();
    assert_eq!(stats.malformed, 7, "{stats:?}");
    assert_eq!(stats.unknown_ops, 1);
    assert_eq!(stats.ignored, 1);
    assert_eq!(stats.status_errors, 1);
    assert_eq!(stats.poses, 1);
    assert_eq!(s.sample(t).unwrap(), good);
}

#[test]
fn session_reassembles_fragmented_poses() {
    let mut s = Session::new(&RosbridgeOmniConfig::default()).unwrap();
    let t = MonoTime::from_secs_f64(1.0);
    s.on_open(t);
    let whole = pose_frame("/phantom/pose", 1.0, [0.0, 0.05, 0.0]);
    let (a, b) = whole.split_at(whole.len() / 2);
    for (num, data) in [(1, b), (0, a)] {
        let fragment = json!({"op": "fragment", "id": "p7", "data": data, "num": num, "total": 2});
        s.on_text(&fragment.to_string(), t);
    }
    assert_eq!(s.stats().fragments, 2);
    assert_eq!(s.stats().poses, 1);
    let x = s.sample(t).unwrap().pose.translation.vector.x;
    assert!((x + 0.05).abs() < 1e-12);
}

// --- Configuration -----------------------------------------------------------------------

#[test]
fn config_reads_from_toml_and_names_bad_keys() {
    #[derive(serde::Deserialize)]
    struct Rig {
        haptic: Haptic,
    }
    #[derive(serde::Deserialize)]
    struct Haptic {
        rosbridge: RosbridgeOmniConfig,
    }
    let rig: Rig = toml::from_str(
        r#"
        [haptic.rosbridge]
        url = "ws://omni-pc:9090"
        pose_topic = "/omni1/pose"
        max_force = 2.0
        [haptic.rosbridge.transform]
        translation = [0.0, 0.0, -0.05]
        "#,
    )
    .unwrap();
    let c = rig.haptic.rosbridge;
    assert_eq!(c.url, "ws://omni-pc:9090");
    assert_eq!(c.pose_topic, "/omni1/pose");
    assert_eq!(c.button_topic, "/phantom/button");
    assert_eq!(c.transform.rpy, [0.0, 0.0, core::f64::consts::FRAC_PI_2]);
    c.validate().unwrap();
    assert!(toml::from_str::<RosbridgeOmniConfig>("urll = \"ws://x\"").is_err());
    let bad = |f: fn(&mut RosbridgeOmniConfig)| {
        let mut c = RosbridgeOmniConfig::default();
        f(&mut c);
        c.validate().unwrap_err().key
    };
    assert_eq!(bad(|c| c.url = "http://x".into()), "url");
    assert_eq!(bad(|c| c.max_force = 5.0), "max_force");
    assert_eq!(bad(|c| c.disconnect_after = 0.01), "disconnect_after");
    assert_eq!(bad(|c| c.transform.rpy[0] = f64::NAN), "transform.rpy");
    assert_eq!(bad(|c| c.force_type = "OmniFeedback".into()), "force_type");
}

// --- The driver against the mock ---------------------------------------------------------

struct Rig {
    clock: ManualClock,
    mock: MockRosbridge<ManualClock>,
    omni: RosbridgeOmni<ManualClock>,
    config: RosbridgeOmniConfig,
}

fn rig_with(mock_config: MockRosbridgeConfig, tweak: impl FnOnce(&mut RosbridgeOmniConfig)) -> Rig {
    let clock = ManualClock::starting_at(MonoTime::from_secs_f64(1.0));
    let mock = MockRosbridge::bind(mock_config, clock.clone()).unwrap();
    let mut config = RosbridgeOmniConfig::for_url(mock.url());
    tweak(&mut config);
    let omni = RosbridgeOmni::connect(&config, clock.clone()).unwrap();
    let (pose, button) = (config.pose_topic.clone(), config.button_topic.clone());
    assert!(mock.wait_until(IDLE, |r| r.subscribed(&pose)
        && r.subscribed(&button)
        && !r.advertised.is_empty()));
    Rig {
        clock,
        mock,
        omni,
        config,
    }
}

fn rig() -> Rig {
    rig_with(MockRosbridgeConfig::default(), |_| {})
}

impl Rig {
    /// Moves time on, lets the mock publish what is due, and waits until the driver has it.
    fn step(&self, dt: Duration) {
        self.clock.advance(dt);
        let published = self.mock.publish_due();
        assert!(
            self.omni.wait_until(IDLE, |s| s.poses >= published),
            "driver got {:?} of {published} poses",
            self.omni.stats()
        );
    }
}

#[test]
fn subscriptions_use_the_configured_topics_and_samples_are_in_mo() {
    let mock_config = MockRosbridgeConfig {
        pose_topic: "/omni1/pose".into(),
        button_topic: "/omni1/button".into(),
        ..MockRosbridgeConfig::default()
    };
    let rig = rig_with(mock_config, |c| {
        c.pose_topic = "/omni1/pose".into();
        c.button_topic = "/omni1/button".into();
        c.force_topic = "/omni1/force_feedback".into();
        c.force_type = "phantom_omni/OmniFeedback".into();
    });
    let record = rig.mock.record();
    assert_eq!(
        record.advertised,
        [(
            "/omni1/force_feedback".to_string(),
            "phantom_omni/OmniFeedback".to_string()
        )]
    );
    let topics: Vec<_> = record
        .subscriptions
        .iter()
        .map(|s| (s.topic.as_str(), s.msg_type.as_deref()))
        .collect();
    assert_eq!(
        topics,
        [
            ("/omni1/pose", Some("geometry_msgs/msg/PoseStamped")),
            ("/omni1/button", Some("omni_msgs/msg/OmniButtonEvent"))
        ]
    );
    assert_eq!(record.subscriptions[0].throttle_rate, Some(10));

    // The stylus 2 cm right, 3 cm into the screen, 1 cm up, moving up at 0.1 m/s, grey held.
    rig.mock.set_stylus(StylusState {
        position: Vector3::new(0.02, 0.03, 0.01),
        velocity: Vector3::new(0.0, 0.0, 0.1),
        orientation: UnitQuaternion::identity(),
        grey: true,
        white: false,
    });
    rig.step(Duration::ZERO);
    assert!(rig.omni.wait_until(IDLE, |s| s.buttons >= 1));
    rig.step(STEP);
    let mut omni = rig.omni;
    let sample = omni.sample().unwrap();
    let p = sample.pose.translation.vector;
    // In mo: X toward the operator = -3 cm, Y right = 2 cm, Z up = 1 cm + 1 mm.
    assert!((p - Vector3::new(-0.03, 0.02, 0.011)).norm() < 1e-9, "{p}");
    assert!(
        (sample.velocity - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-9,
        "{}",
        sample.velocity
    );
    assert_eq!(sample.stamp, rig.clock.now());
    assert!(sample.buttons.primary && !sample.buttons.secondary && !sample.buttons.docked);
    assert_eq!(rig.mock.record().unadvertised_publishes, 0);
}

#[test]
fn forces_are_published_in_the_ros_frame() {
    let rig = rig();
    rig.step(Duration::ZERO);
    let mut omni = rig.omni;
    // Toward the operator and up, in mo.
    omni.set_force(Vector3::new(1.0, 0.0, 0.5)).unwrap();
    assert!(rig.mock.wait_until(IDLE, |r| !r.forces.is_empty()));
    let f = rig.mock.record().last_force().unwrap();
    // ROS frame: -Y (out of the screen) and +Z.
    assert!((f - Vector3::new(0.0, -1.0, 0.5)).norm() < 1e-12, "{f}");

    // Within one force period the newest force waits; it goes out once its turn comes.
    omni.set_force(Vector3::new(0.0, 2.0, 0.0)).unwrap();
    omni.set_force(Vector3::new(0.0, -2.0, 0.0)).unwrap();
    rig.clock.advance(STEP);
    omni.sample().unwrap();
    assert!(rig.mock.wait_until(IDLE, |r| r.forces.len() >= 2));
    let record = rig.mock.record();
    assert_eq!(record.forces.len(), 2, "{:?}", record.forces);
    let f = record.last_force().unwrap();
    assert!((f - Vector3::new(-2.0, 0.0, 0.0)).norm() < 1e-12, "{f}");

    // A refused force leaves the queued one alone.
    assert_eq!(
        omni.set_force(Vector3::new(0.0, 0.0, 9.0))
            .unwrap_err()
            .kind(),
        ErrorKind::LimitExceeded
    );
    assert!(omni.wait_until(IDLE, |s| s.forces_sent >= 2));
    assert_eq!(rig.mock.record().unadvertised_publishes, 0);

    // Dropping the driver leaves the ROS node with no force, and cleans up.
    drop(omni);
    assert!(
        rig.mock.wait_until(IDLE, |r| r.unadvertised.len() == 1
            && r.open_connections == 0),
        "{:?}",
        rig.mock.record()
    );
    let record = rig.mock.record();
    assert_eq!(record.last_force(), Some(Vector3::zeros()));
    assert_eq!(record.unsubscribed, ["/phantom/pose", "/phantom/button"]);
}

#[test]
fn velocity_comes_from_a_twist_topic_when_configured() {
    let mock_config = MockRosbridgeConfig {
        twist_topic: "/omni/twist".into(),
        ..MockRosbridgeConfig::default()
    };
    let rig = rig_with(mock_config, |c| c.twist_topic = "/omni/twist".into());
    assert!(rig.mock.wait_until(IDLE, |r| r.subscribed("/omni/twist")));
    rig.mock.set_stylus(StylusState {
        velocity: Vector3::new(0.5, 0.0, 0.0),
        ..StylusState::default()
    });
    rig.step(Duration::ZERO);
    assert!(rig.omni.wait_until(IDLE, |s| s.twists >= 1));
    let mut omni = rig.omni;
    let v = omni.sample().unwrap().velocity;
    // 0.5 m/s to the right in ROS is +Y in mo.
    assert!((v - Vector3::new(0.0, 0.5, 0.0)).norm() < 1e-12, "{v}");
}

#[test]
fn malformed_frames_from_the_server_are_counted_and_ignored() {
    let rig = rig();
    rig.step(Duration::ZERO);
    let mut omni = rig.omni;
    let before = omni.sample().unwrap();
    for bad in [
        "not json",
        r#"{"no":"op"}"#,
        r#"{"op":"publish","topic":"/phantom/pose","msg":{"pose":{"position":{"x":"a"}}}}"#,
        r#"{"op":"publish","topic":"/phantom/pose","msg":{"pose":{"position":{"x":null,"y":0,"z":0},"orientation":{"x":0,"y":0,"z":0,"w":1}}}}"#,
        r#"{"op":"publish","topic":"/phantom/button","msg":[]}"#,
    ] {
        rig.mock.send_raw(bad);
    }
    rig.mock
        .send_raw(r#"{"op":"warp","topic":"/phantom/pose"}"#);
    assert!(omni.wait_until(IDLE, |s| s.malformed >= 5 && s.unknown_ops >= 1));
    let stats = omni.stats();
    assert_eq!((stats.malformed, stats.unknown_ops), (5, 1), "{stats:?}");
    assert!(stats.connected);
    assert_eq!(omni.sample().unwrap(), before);
    // Good data after the bad is used.
    rig.clock.advance(STEP);
    let n = rig.mock.publish_due();
    assert!(omni.wait_until(IDLE, |s| s.poses >= n));
    assert!(omni.sample().unwrap().stamp > before.stamp);
}

#[test]
fn stale_data_times_out_then_disconnects_on_the_clock() {
    let rig = rig();
    rig.step(Duration::ZERO);
    let mut omni = rig.omni;
    let stale = Duration::from_secs_f64(rig.config.stale_after);
    let gone = Duration::from_secs_f64(rig.config.disconnect_after);
    rig.clock.advance(stale);
    omni.sample().unwrap();
    rig.clock.advance(Duration::from_millis(1));
    let e = omni.sample().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
    assert!(matches!(e, RosbridgeError::Stale { .. }));
    rig.clock.advance(gone - stale);
    let e = omni.sample().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    assert!(matches!(e, RosbridgeError::Silent { .. }));
    // Poses resuming on the open socket make samples good again.
    let n = rig.mock.publish_due();
    assert!(omni.wait_until(IDLE, |s| s.poses >= n));
    omni.sample().unwrap();
}

#[test]
fn no_pose_at_all_is_a_timeout_then_disconnected() {
    let rig = rig();
    let mut omni = rig.omni;
    assert!(matches!(
        omni.sample().unwrap_err(),
        RosbridgeError::NoPose { .. }
    ));
    rig.clock
        .advance(Duration::from_secs_f64(rig.config.disconnect_after) + STEP);
    assert_eq!(omni.sample().unwrap_err().kind(), ErrorKind::Disconnected);
}

#[test]
fn a_dropped_connection_is_disconnected_within_a_bounded_clock_time() {
    let rig = rig();
    rig.step(Duration::ZERO);
    let mut omni = rig.omni;
    omni.sample().unwrap();
    rig.mock.drop_connections();
    // Whether or not the close has reached the driver yet, the clock bounds it.
    let bound = Duration::from_secs_f64(rig.config.disconnect_after) + STEP;
    let mut waited = Duration::ZERO;
    loop {
        match omni.sample() {
            Err(e) if e.kind() == ErrorKind::Disconnected => break,
            Ok(_) => {}
            Err(e) => assert_eq!(e.kind(), ErrorKind::Timeout, "{e}"),
        }
        assert!(waited <= bound, "still not disconnected after {waited:?}");
        rig.clock.advance(STEP);
        waited += STEP;
    }
    // And once the driver has seen the close, at once, with no time passing.
    assert!(omni.wait_until(IDLE, |s| s.closed.is_some()));
    let stats = omni.stats();
    assert!(!stats.connected);
    assert!(
        matches!(
            stats.closed,
            Some(CloseCause::EndOfStream | CloseCause::ReadFailed)
        ),
        "{stats:?}"
    );
    let e = omni.sample().unwrap_err();
    assert!(matches!(e, RosbridgeError::Closed { .. }), "{e}");
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    // Forces are still checked, and queued harmlessly.
    omni.set_force(Vector3::zeros()).unwrap();
}

#[test]
fn reconnect_opens_a_new_link_and_forgets_the_old_one() {
    let rig = rig();
    rig.mock.set_stylus(StylusState {
        grey: true,
        ..StylusState::default()
    });
    rig.step(Duration::ZERO);
    assert!(rig.omni.wait_until(IDLE, |s| s.buttons >= 1));
    let Rig {
        clock,
        mock,
        mut omni,
        config,
    } = rig;
    let before = omni.sample().unwrap();
    assert!(before.buttons.primary);
    omni.set_force(Vector3::new(0.0, 0.0, 0.5)).unwrap();
    mock.drop_connections();
    assert!(omni.wait_until(IDLE, |s| s.closed.is_some()));
    assert_eq!(omni.sample().unwrap_err().kind(), ErrorKind::Disconnected);
    // The old link is gone: every force recorded from here on came over the new one.
    let forces_before = mock.record().forces.len();
    // A force queued while the link is down must never go out on the new link.
    omni.set_force(Vector3::new(0.0, 0.0, 0.7)).unwrap();

    omni.reconnect().unwrap();
    let (pose, button) = (config.pose_topic.clone(), config.button_topic.clone());
    assert!(mock.wait_until(IDLE, |r| r.connections == 2
        && r.subscriptions.iter().filter(|s| s.topic == pose).count() == 2
        && r.subscriptions.iter().filter(|s| s.topic == button).count() == 2));
    let stats = omni.stats();
    assert!(stats.connected && stats.closed.is_none(), "{stats:?}");
    assert_eq!(stats.reconnects, 1);
    // Nothing from the old link: no pose yet, so a timeout, not the old sample; and, the
    // force period long past, this sample() would let a queued force out: there must be none.
    clock.advance(Duration::from_secs(1));
    let e = omni.sample().unwrap_err();
    assert!(matches!(e, RosbridgeError::NoPose { .. }), "{e}");
    assert_eq!(omni.buttons(), tandem_hal::Buttons::NONE);

    mock.set_stylus(StylusState::default());
    let published = mock.publish_due();
    assert!(omni.wait_until(IDLE, |s| s.poses >= published));
    let after = omni.sample().unwrap();
    assert!(after.stamp > before.stamp);
    omni.set_force(Vector3::new(0.0, 0.0, 0.2)).unwrap();
    assert!(mock.wait_until(IDLE, |r| r.forces.len() > forces_before));
    // Sent in order on one socket: a stale 0.7 N would come before the 0.2 N.
    for recorded in mock.record().forces.iter().skip(forces_before) {
        assert!((recorded.force.norm() - 0.2).abs() < 1e-9, "{recorded:?}");
    }

    // Reconnecting to a server that is gone fails, and leaves the driver disconnected.
    drop(mock);
    let e = omni.reconnect().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    assert_eq!(omni.sample().unwrap_err().kind(), ErrorKind::Disconnected);
}

#[test]
fn connect_to_nothing_is_disconnected() {
    let port = {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        listener.local_addr().unwrap().port()
    };
    let config = RosbridgeOmniConfig::for_url(format!("ws://127.0.0.1:{port}"));
    let e = RosbridgeOmni::connect(&config, ManualClock::new()).unwrap_err();
    assert!(matches!(e, RosbridgeError::Connect { .. }), "{e}");
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    let bad = RosbridgeOmniConfig::for_url("localhost:9090");
    let e = RosbridgeOmni::connect(&bad, ManualClock::new()).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Rejected);
}

#[test]
fn the_driver_passes_the_hal_contract() {
    let rig = rig();
    rig.step(Duration::ZERO);
    let Rig {
        clock, mock, omni, ..
    } = rig;
    let watch = omni.watch();
    let mut omni = omni;
    let mut harness = |dt: Duration| {
        clock.advance(dt);
        let published = mock.publish_due();
        assert!(watch.wait_until(IDLE, |s| s.poses >= published));
    };
    // One pose per 10 ms step: the link's rate, not the device's 1 kHz.
    let options = HapticOptions {
        step: STEP,
        ..HapticOptions::default()
    };
    let report = contract::haptic_device(&mut omni, &mut harness, &options).unwrap();
    assert!(report.checks >= 5, "{report:?}");
    let info = omni.info();
    assert_eq!(info.max_force, 3.3);
    assert!(!info.renders_torque);
    assert_eq!(info.rate_hz, 100.0);
    // The contract's forces reached the mock, the last a zero: at most one force goes out
    // per force period, so the last may wait for the next period's sample.
    harness(STEP);
    omni.sample().unwrap();
    assert!(
        mock.wait_until(IDLE, |r| r.last_force() == Some(Vector3::zeros())
            && r.forces.len() >= 2)
    );
}

// --- Force freshness, a flood, the mock's bounds ------------------------------------------

#[test]
fn a_force_not_renewed_within_command_timeout_is_followed_by_one_zero_and_a_fresh_one_resumes() {
    let rig = rig();
    rig.step(Duration::ZERO);
    let mut omni = rig.omni;
    assert_eq!(rig.config.command_timeout, 0.05);
    omni.set_force(Vector3::new(1.0, 0.0, 0.0)).unwrap();
    assert!(rig.mock.wait_until(IDLE, |r| r.forces.len() == 1));
    // Exactly the timeout is still fresh.
    rig.clock.advance(Duration::from_millis(50));
    assert_eq!(omni.stats().force_timeouts, 0);
    // Past it, with nobody calling the driver, its I/O thread publishes a zero force.
    rig.clock.advance(Duration::from_millis(1));
    assert!(rig.mock.wait_until(IDLE, |r| r.forces.len() == 2));
    assert_eq!(rig.mock.last_force(), Some(Vector3::zeros()));
    assert!(omni.wait_until(IDLE, |s| s.force_timeouts == 1));
    assert!(omni.stats().force_expired);
    // A fresh force resumes (once the force period allows).
    rig.clock.advance(STEP);
    omni.set_force(Vector3::new(1.0, 0.0, 0.0)).unwrap();
    assert!(rig.mock.wait_until(IDLE, |r| r.forces.len() == 3));
    let record = rig.mock.record();
    let forces: Vec<_> = record.forces.iter().map(|f| f.force).collect();
    let sent = Vector3::new(0.0, -1.0, 0.0);
    assert!((forces[0] - sent).norm() < 1e-12, "{forces:?}");
    assert_eq!(forces[1], Vector3::zeros(), "{forces:?}");
    assert!((forces[2] - sent).norm() < 1e-12, "{forces:?}");
    let stats = omni.stats();
    assert!(!stats.force_expired);
    assert_eq!(
        (stats.force_timeouts, stats.forces_sent),
        (1, 3),
        "{stats:?}"
    );
}

#[test]
fn a_flood_of_frames_is_read_in_bounded_turns_and_the_force_still_goes_out() {
    let rig = rig();
    rig.step(Duration::ZERO);
    let mut omni = rig.omni;
    for _ in 0..5000 {
        rig.mock.send_raw("flood");
    }
    omni.set_force(Vector3::new(0.0, 0.0, 1.0)).unwrap();
    assert!(rig.mock.wait_until(IDLE, |r| !r.forces.is_empty()));
    assert!(omni.wait_until(IDLE, |s| s.malformed >= 5000));
    let stats = omni.stats();
    assert!(stats.read_budget_spent >= 1, "{stats:?}");
    assert!(stats.connected);
}

#[test]
fn command_timeout_is_a_checked_key() {
    for (bad, ok) in [(0.0, false), (1.5, false), (-0.1, false), (0.2, true)] {
        let mut c = RosbridgeOmniConfig::default();
        c.command_timeout = bad;
        match c.validate() {
            Ok(()) => assert!(ok, "{bad}"),
            Err(e) => assert!(!ok && e.key == "command_timeout", "{bad}: {e}"),
        }
    }
}

#[test]
fn the_mock_keeps_a_bounded_history() {
    let mock_config = MockRosbridgeConfig {
        history: 3,
        ..MockRosbridgeConfig::default()
    };
    let rig = rig_with(mock_config, |c| c.force_rate_hz = 1000.0);
    let mut omni = rig.omni;
    for i in 1..=10u32 {
        rig.clock.advance(STEP);
        omni.set_force(Vector3::new(0.0, 0.0, f64::from(i) * 0.1))
            .unwrap();
        assert!(
            rig.mock
                .wait_until(IDLE, |r| r.forces_received == u64::from(i))
        );
    }
    let record = rig.mock.record();
    assert_eq!(record.forces.len(), 3);
    let z: Vec<_> = record.forces.iter().map(|f| f.force.z).collect();
    assert!(
        (z[2] - 1.0).abs() < 1e-12 && (z[0] - 0.8).abs() < 1e-12,
        "{z:?}"
    );
}

#[test]
fn the_mock_refuses_connections_beyond_its_limit() {
    let mock_config = MockRosbridgeConfig {
        max_connections: 1,
        ..MockRosbridgeConfig::default()
    };
    let rig = rig_with(mock_config, |_| {});
    // A second client is closed at once: its connect fails or its link ends.
    let second = RosbridgeOmni::connect(&rig.config, rig.clock.clone());
    assert!(rig.mock.wait_until(IDLE, |r| r.refused_connections == 1));
    if let Ok(second) = second {
        assert!(second.wait_until(IDLE, |s| !s.connected));
    }
    let record = rig.mock.record();
    assert_eq!((record.connections, record.open_connections), (1, 1));
    // The first keeps working.
    rig.step(STEP);
    drop(rig.omni);
    assert!(rig.mock.wait_until(IDLE, |r| r.open_connections == 0));
    let third = RosbridgeOmni::connect(&rig.config, rig.clock.clone()).unwrap();
    assert!(rig.mock.wait_until(IDLE, |r| r.open_connections == 1));
    drop(third);
}
