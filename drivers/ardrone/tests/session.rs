//! The protocol session without sockets: navdata packets in (made with the navdata encoder),
//! AT datagrams out (read back with the AT parser), on hand-set times.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use tandem_ardrone::at::{self, AtCommand, Datagram, PcmdFlags, control_mode};
use tandem_ardrone::navdata::{self, ControlState, Demo, DroneStateFlags, Navdata};
use tandem_ardrone::{ArDroneConfig, LinkPhase, Session};
use tandem_hal::{DroneVelocity, ErrorKind, FlightState, MonoTime};

const TICK: Duration = Duration::from_millis(30);

fn t(ms: u64) -> MonoTime {
    MonoTime::default() + Duration::from_millis(ms)
}

/// Owned copies of the commands of one datagram.
#[derive(Clone, Debug, PartialEq)]
enum Sent {
    Ref {
        takeoff: bool,
        emergency: bool,
    },
    Pcmd {
        flags: i32,
        roll: f32,
        pitch: f32,
        gaz: f32,
        yaw: f32,
    },
    Config {
        key: String,
        value: String,
    },
    ConfigIds {
        session: String,
        profile: String,
        application: String,
    },
    ComWdg,
    Ctrl {
        mode: i32,
    },
    Other(String),
}

fn sent(datagram: &Datagram) -> Vec<(u32, Sent)> {
    at::parse(datagram.as_bytes())
        .map(|c| {
            let (seq, command) = c.unwrap();
            let owned = match command {
                AtCommand::Ref { takeoff, emergency } => Sent::Ref { takeoff, emergency },
                AtCommand::Pcmd {
                    flags,
                    roll,
                    pitch,
                    gaz,
                    yaw,
                } => Sent::Pcmd {
                    flags: flags.0,
                    roll,
                    pitch,
                    gaz,
                    yaw,
                },
                AtCommand::Config { key, value } => Sent::Config {
                    key: key.to_string(),
                    value: value.to_string(),
                },
                AtCommand::ConfigIds {
                    session,
                    profile,
                    application,
                } => Sent::ConfigIds {
                    session: session.to_string(),
                    profile: profile.to_string(),
                    application: application.to_string(),
                },
                AtCommand::ComWdg => Sent::ComWdg,
                AtCommand::Ctrl { mode, .. } => Sent::Ctrl { mode },
                other => Sent::Other(other.name().to_string()),
            };
            (seq, owned)
        })
        .collect()
}

fn packet(sequence: u32, state: DroneStateFlags, demo: Option<Demo>) -> Vec<u8> {
    let navdata = Navdata {
        state,
        sequence,
        demo,
        ..Navdata::default()
    };
    let mut out = vec![0; navdata::NAVDATA_MAX_SIZE];
    let len = navdata::encode(&navdata, &mut out).unwrap();
    out.truncate(len);
    out
}

fn demo(control_state: ControlState) -> Demo {
    Demo {
        control_state,
        battery_percent: 80,
        altitude_mm: 1000,
        ..Demo::default()
    }
}

/// A session fed by a scripted drone: `feed` sends navdata with increasing sequence numbers.
struct Bench {
    session: Session,
    now_ms: u64,
    seq: u32,
    datagram: Datagram,
}

impl Bench {
    fn new() -> Self {
        Self::with(ArDroneConfig::default())
    }

    fn with(config: ArDroneConfig) -> Self {
        Bench {
            session: Session::new(&config, t(0)).unwrap(),
            now_ms: 0,
            seq: 0,
            datagram: Datagram::new(),
        }
    }

    fn now(&self) -> MonoTime {
        t(self.now_ms)
    }

    fn feed(&mut self, state: DroneStateFlags, demo: Option<Demo>) -> bool {
        self.seq += 1;
        let p = packet(self.seq, state, demo);
        let now = self.now();
        self.session.handle_navdata(&p, now).unwrap()
    }

    /// Advances to the next tick and returns what was sent then.
    fn tick(&mut self) -> Vec<(u32, Sent)> {
        self.now_ms += TICK.as_millis() as u64;
        let now = self.now();
        assert!(self.session.poll_transmit(now, &mut self.datagram));
        sent(&self.datagram)
    }

    /// Plays a well-behaved drone (ACK on every CONFIG, cleared by CTRL 5) until ready.
    fn handshake(&mut self, state: DroneStateFlags, demo: Demo) {
        let mut ack = false;
        for _ in 0..200 {
            if self.session.phase() == LinkPhase::Ready {
                return;
            }
            let flags = state.without(DroneStateFlags::COMMAND_ACK);
            self.feed(
                if ack {
                    flags.with(DroneStateFlags::COMMAND_ACK)
                } else {
                    flags
                },
                Some(demo),
            );
            for (_, command) in self.tick() {
                match command {
                    Sent::Config { .. } => ack = true,
                    Sent::Ctrl {
                        mode: control_mode::ACK,
                    } => ack = false,
                    _ => {}
                }
            }
        }
        panic!("never ready: {:?}", self.session.stats());
    }

    fn hovering() -> Self {
        let mut b = Bench::new();
        b.handshake(DroneStateFlags::NAVDATA_DEMO, demo(ControlState::Landed));
        b.session.takeoff(b.now()).unwrap();
        b.feed(DroneStateFlags::FLY, Some(demo(ControlState::Hovering)));
        b
    }

    fn pcmd(&mut self) -> Sent {
        self.feed(DroneStateFlags::FLY, Some(demo(ControlState::Flying)));
        self.tick()
            .into_iter()
            .map(|(_, c)| c)
            .find(|c| matches!(c, Sent::Pcmd { .. }))
            .unwrap()
    }
}

#[test]
fn the_first_datagram_starts_at_sequence_one_with_ref_and_hover() {
    let mut session = Session::new(&ArDroneConfig::default(), t(0)).unwrap();
    let mut datagram = Datagram::new();
    assert!(session.poll_transmit(t(0), &mut datagram));
    assert_eq!(
        datagram.as_bytes(),
        b"AT*REF=1,290717696\rAT*PCMD=2,0,0,0,0,0\r"
    );
    // Not again before the period is over; then the sequence goes on.
    assert!(!session.poll_transmit(t(29), &mut datagram));
    assert!(session.poll_transmit(t(30), &mut datagram));
    assert_eq!(
        datagram.as_bytes(),
        b"AT*REF=3,290717696\rAT*PCMD=4,0,0,0,0,0\r"
    );
    assert_eq!(session.stats().at_datagrams, 2);
    assert_eq!(session.stats().at_commands, 4);
}

#[test]
fn a_stalled_caller_gets_one_datagram_not_a_burst() {
    let mut session = Session::new(&ArDroneConfig::default(), t(0)).unwrap();
    let mut datagram = Datagram::new();
    assert!(session.poll_transmit(t(0), &mut datagram));
    assert!(session.poll_transmit(t(500), &mut datagram));
    assert!(!session.poll_transmit(t(501), &mut datagram));
    assert!(session.poll_transmit(t(530), &mut datagram));
}

#[test]
fn the_wakeup_repeats_until_navdata_flows() {
    let mut b = Bench::new();
    assert!(b.session.poll_wakeup(t(0)));
    assert!(!b.session.poll_wakeup(t(100)));
    assert!(b.session.poll_wakeup(t(200)));
    assert_eq!(b.session.phase(), LinkPhase::Connecting);
    let err = b.session.state(t(200)).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Disconnected);
    b.now_ms = 210;
    b.feed(
        DroneStateFlags::NAVDATA_BOOTSTRAP.with(DroneStateFlags::NAVDATA_DEMO),
        None,
    );
    assert_eq!(b.session.phase(), LinkPhase::Configuring);
    assert!(!b.session.poll_wakeup(t(400)));
    assert_eq!(b.session.stats().wakeups, 2);
    assert_eq!(b.session.stats().bootstrap_packets, 1);
}

#[test]
fn configuration_waits_for_each_ack_and_clears_it() {
    let mut b = Bench::new();
    b.feed(DroneStateFlags::NAVDATA_BOOTSTRAP, None);
    let first = b.tick();
    assert_eq!(
        first[0].1,
        Sent::Config {
            key: "general:navdata_demo".into(),
            value: "TRUE".into()
        }
    );
    // No ACK yet: nothing more is configured.
    b.feed(DroneStateFlags::NAVDATA_BOOTSTRAP, None);
    assert!(
        b.tick()
            .iter()
            .all(|(_, c)| !matches!(c, Sent::Config { .. }))
    );
    // ACK: CTRL 5, and again while the bit stays.
    b.feed(DroneStateFlags::COMMAND_ACK, None);
    assert!(b.tick().iter().any(|(_, c)| *c == Sent::Ctrl { mode: 5 }));
    b.feed(DroneStateFlags::COMMAND_ACK, None);
    assert!(b.tick().iter().any(|(_, c)| *c == Sent::Ctrl { mode: 5 }));
    // Cleared: the next key.
    b.feed(DroneStateFlags::NAVDATA_DEMO, None);
    let next = b.tick();
    assert_eq!(
        next[0].1,
        Sent::Config {
            key: "control:altitude_max".into(),
            value: "10000".into()
        }
    );
    assert_eq!(b.session.stats().configs_acked, 1);
}

#[test]
fn keyed_configuration_goes_right_after_its_ids() {
    let mut b = Bench::new();
    let mut seen = Vec::new();
    let mut ack = false;
    for _ in 0..100 {
        let flags = if ack {
            DroneStateFlags::COMMAND_ACK
        } else {
            DroneStateFlags::NAVDATA_DEMO
        };
        b.feed(flags, Some(demo(ControlState::Landed)));
        let commands = b.tick();
        for pair in commands.windows(2) {
            if let (
                (seq_ids, Sent::ConfigIds { session, .. }),
                (seq_config, Sent::Config { key, .. }),
            ) = (&pair[0], &pair[1])
            {
                assert_eq!(*seq_config, seq_ids + 1);
                assert_eq!(session, "74616e64");
                seen.push(key.clone());
            }
        }
        for (_, c) in &commands {
            match c {
                Sent::Config { key, .. } => {
                    ack = true;
                    if !tandem_ardrone::session::needs_config_ids(key) {
                        seen.push(format!("plain {key}"));
                    }
                }
                Sent::Ctrl { mode: 5 } => ack = false,
                _ => {}
            }
        }
    }
    assert_eq!(
        seen,
        [
            "plain general:navdata_demo",
            "plain control:altitude_max",
            "custom:session_id",
            "custom:profile_id",
            "custom:application_id",
            "control:euler_angle_max",
            "control:control_vz_max",
            "control:control_yaw",
            "control:outdoor",
        ]
    );
    assert_eq!(b.session.phase(), LinkPhase::Ready);
}

#[test]
fn without_multiconfig_no_ids_are_sent() {
    let mut config = ArDroneConfig::default();
    config.multiconfig = false;
    let mut b = Bench::with(config);
    b.handshake(DroneStateFlags::NAVDATA_DEMO, demo(ControlState::Landed));
    assert_eq!(b.session.stats().configs_acked, 6);
}

#[test]
fn an_unacknowledged_key_is_retried_then_given_up() {
    let mut b = Bench::new();
    let mut configs = 0;
    for _ in 0..80 {
        b.feed(DroneStateFlags::NAVDATA_BOOTSTRAP, None);
        configs += b
            .tick()
            .iter()
            .filter(|(_, c)| matches!(c, Sent::Config { key, .. } if key == "general:navdata_demo"))
            .count();
    }
    assert_eq!(configs, 3, "three attempts");
    assert_eq!(b.session.stats().configs_failed, 1);
    assert_eq!(b.session.last_failed_config(), Some("general:navdata_demo"));
}

#[test]
fn stale_navdata_is_dropped_and_the_watchdog_bit_gets_comwdg() {
    let mut b = Bench::new();
    let now = b.now();
    assert!(
        b.session
            .handle_navdata(&packet(10, DroneStateFlags::default(), None), now)
            .unwrap()
    );
    assert!(
        !b.session
            .handle_navdata(&packet(10, DroneStateFlags::default(), None), now)
            .unwrap()
    );
    assert!(
        !b.session
            .handle_navdata(&packet(9, DroneStateFlags::default(), None), now)
            .unwrap()
    );
    assert_eq!(b.session.stats().navdata_stale, 2);
    // The watchdog bit restarts the numbering: a low sequence is accepted, COMWDG goes first.
    assert!(
        b.session
            .handle_navdata(&packet(1, DroneStateFlags::COM_WATCHDOG, None), now)
            .unwrap()
    );
    let commands = b.tick();
    assert_eq!(commands[0].1, Sent::ComWdg);
    assert_eq!(b.session.stats().comwdg_sent, 1);
    assert!(b.tick().iter().all(|(_, c)| *c != Sent::ComWdg));
}

#[test]
fn malformed_navdata_is_counted_and_changes_nothing() {
    let mut b = Bench::new();
    let mut p = packet(5, DroneStateFlags::FLY, Some(demo(ControlState::Flying)));
    p[20] ^= 0xff;
    assert!(b.session.handle_navdata(&p, t(0)).is_err());
    assert!(b.session.handle_navdata(b"garbage", t(0)).is_err());
    assert_eq!(b.session.stats().navdata_malformed, 2);
    assert_eq!(b.session.phase(), LinkPhase::Connecting);
    assert_eq!(b.session.flight(), FlightState::Init);
}

#[test]
fn silent_navdata_restarts_the_handshake_from_sequence_one() {
    let mut b = Bench::new();
    b.handshake(DroneStateFlags::NAVDATA_DEMO, demo(ControlState::Landed));
    b.now_ms += 600;
    let err = b.session.state(b.now()).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Timeout);
    let commands = b.tick();
    assert_eq!(commands[0].0, 1, "sequence restarted: {commands:?}");
    assert_eq!(b.session.phase(), LinkPhase::Connecting);
    assert_eq!(b.session.stats().reconnects, 1);
    assert!(b.session.poll_wakeup(b.now()));
    // The drone's own numbering is accepted afresh, and the start-up keys go again.
    b.seq = 0;
    b.feed(DroneStateFlags::NAVDATA_BOOTSTRAP, None);
    let commands = b.tick();
    assert!(
        commands
            .iter()
            .any(|(_, c)| matches!(c, Sent::Config { key, .. } if key == "general:navdata_demo"))
    );
}

#[test]
fn velocities_map_to_pcmd_with_the_drone_signs() {
    let mut b = Bench::hovering();
    let now = b.now();
    let command = |b: &mut Bench, v: DroneVelocity| {
        b.session.set_velocity(v, now).unwrap();
        b.pcmd()
    };
    let Sent::Pcmd {
        flags,
        roll,
        pitch,
        gaz,
        yaw,
    } = command(
        &mut b,
        DroneVelocity {
            vx: 0.5,
            ..DroneVelocity::ZERO
        },
    )
    else {
        unreachable!()
    };
    assert_eq!(flags, PcmdFlags::PROGRESSIVE.0);
    assert!(pitch < -0.1, "forward is nose down: {pitch}");
    assert_eq!((roll, gaz, yaw), (0.0, 0.0, 0.0));
    let _ = now;
    let now = b.now();
    b.session
        .set_velocity(
            DroneVelocity {
                vy: 0.5,
                vz: 0.35,
                yaw_rate: 0.8725,
                ..DroneVelocity::ZERO
            },
            now,
        )
        .unwrap();
    let Sent::Pcmd {
        roll,
        pitch,
        gaz,
        yaw,
        ..
    } = b.pcmd()
    else {
        unreachable!()
    };
    assert!(roll < -0.1, "left is a left bank: {roll}");
    // Only what the integral kept from the forward command.
    assert!(pitch.abs() < 0.02, "{pitch}");
    assert!((gaz - 0.5).abs() < 1e-6, "half of control_vz_max: {gaz}");
    assert!(
        (yaw + 0.5).abs() < 1e-6,
        "counter-clockwise is negative: {yaw}"
    );
}

#[test]
fn the_velocity_loop_tilts_harder_while_the_drone_lags() {
    let mut b = Bench::hovering();
    let v = DroneVelocity {
        vx: 1.0,
        ..DroneVelocity::ZERO
    };
    let now = b.now();
    b.session.set_velocity(v, now).unwrap();
    // At rest (navdata says 0 m/s): feed-forward plus the P term.
    let Sent::Pcmd { pitch: lagging, .. } = b.pcmd() else {
        unreachable!()
    };
    // At speed: feed-forward alone (the integral has barely started).
    let moving = Demo {
        vx_mm_s: 1000.0,
        ..demo(ControlState::Flying)
    };
    let now = b.now();
    b.session.set_velocity(v, now).unwrap();
    b.feed(DroneStateFlags::FLY, Some(moving));
    b.feed(DroneStateFlags::FLY, Some(moving));
    let at_speed = b
        .tick()
        .into_iter()
        .find_map(|(_, c)| match c {
            Sent::Pcmd { pitch, .. } => Some(pitch),
            _ => None,
        })
        .unwrap();
    let feed_forward = ((1.0f64 / 9.81).atan() / 0.2094) as f32;
    assert!(lagging < at_speed, "{lagging} vs {at_speed}");
    assert!(
        (at_speed + feed_forward).abs() < 0.05,
        "{at_speed} vs -{feed_forward}"
    );
}

#[test]
fn hover_zero_velocity_silence_and_the_ground_all_send_the_hover_flag() {
    let mut b = Bench::hovering();
    let now = b.now();
    b.session
        .set_velocity(
            DroneVelocity {
                vx: 0.3,
                ..DroneVelocity::ZERO
            },
            now,
        )
        .unwrap();
    assert!(matches!(b.pcmd(), Sent::Pcmd { flags: 1, .. }));
    // 300 ms without a new command: hover.
    for _ in 0..10 {
        b.pcmd();
    }
    assert!(matches!(b.pcmd(), Sent::Pcmd { flags: 0, .. }));
    let now = b.now();
    b.session.set_velocity(DroneVelocity::ZERO, now).unwrap();
    assert!(matches!(b.pcmd(), Sent::Pcmd { flags: 0, .. }));
    // On the ground, a velocity is accepted and ignored.
    let mut ground = Bench::new();
    ground.handshake(DroneStateFlags::NAVDATA_DEMO, demo(ControlState::Landed));
    let now = ground.now();
    ground
        .session
        .set_velocity(
            DroneVelocity {
                vx: 0.3,
                ..DroneVelocity::ZERO
            },
            now,
        )
        .unwrap();
    ground.feed(DroneStateFlags::default(), Some(demo(ControlState::Landed)));
    assert!(
        ground
            .tick()
            .iter()
            .any(|(_, c)| matches!(c, Sent::Pcmd { flags: 0, .. }))
    );
}

#[test]
fn limits_are_checked_before_anything_is_sent() {
    let mut b = Bench::hovering();
    let now = b.now();
    let too_fast = DroneVelocity {
        vx: 10.0,
        ..DroneVelocity::ZERO
    };
    let err = b.session.set_velocity(too_fast, now).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::LimitExceeded);
    let nan = DroneVelocity {
        vz: f64::NAN,
        ..DroneVelocity::ZERO
    };
    let err = b.session.set_velocity(nan, now).unwrap_err();
    assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Rejected);
    // The tilt model bounds the horizontal limit: g tan(0.2094) / 1.0 = 2.08 m/s > 2.0.
    assert_eq!(b.session.limits().max_horizontal_speed, 2.0);
}

fn emergency_bits(commands: &[(u32, Sent)]) -> bool {
    commands
        .iter()
        .find_map(|(_, c)| match c {
            Sent::Ref { emergency, .. } => Some(*emergency),
            _ => None,
        })
        .unwrap()
}

#[test]
fn the_emergency_toggle_is_held_until_navdata_confirms_it() {
    let mut b = Bench::hovering();
    let now = b.now();
    b.session.emergency(now).unwrap();
    b.feed(DroneStateFlags::FLY, Some(demo(ControlState::Hovering)));
    assert!(emergency_bits(&b.tick()));
    b.feed(DroneStateFlags::FLY, Some(demo(ControlState::Hovering)));
    assert!(emergency_bits(&b.tick()), "held while unconfirmed");
    b.feed(DroneStateFlags::EMERGENCY, Some(demo(ControlState::Landed)));
    assert_eq!(b.session.flight(), FlightState::Emergency);
    assert!(!emergency_bits(&b.tick()), "dropped once confirmed");
    assert!(!emergency_bits(&b.tick()));
    let now = b.now();
    assert_eq!(
        tandem_hal::Error::kind(&b.session.takeoff(now).unwrap_err()),
        ErrorKind::Rejected
    );
    assert_eq!(
        tandem_hal::Error::kind(&b.session.land(now).unwrap_err()),
        ErrorKind::Rejected
    );
    // Reset: the bit goes up while bit 31 shows, and down as soon as it clears.
    b.session.clear_emergency(now).unwrap();
    b.feed(DroneStateFlags::EMERGENCY, Some(demo(ControlState::Landed)));
    assert!(emergency_bits(&b.tick()));
    b.feed(DroneStateFlags::EMERGENCY, Some(demo(ControlState::Landed)));
    assert!(emergency_bits(&b.tick()));
    b.feed(DroneStateFlags::default(), Some(demo(ControlState::Landed)));
    assert!(!emergency_bits(&b.tick()));
    assert_eq!(b.session.flight(), FlightState::Landed);
    assert!(b.session.takeoff(b.now()).is_ok());
}

#[test]
fn an_unconfirmed_toggle_is_raised_again_as_a_new_edge() {
    let mut b = Bench::hovering();
    let now = b.now();
    b.session.emergency(now).unwrap();
    let mut bits = Vec::new();
    for _ in 0..40 {
        b.feed(DroneStateFlags::FLY, Some(demo(ControlState::Hovering)));
        bits.push(emergency_bits(&b.tick()));
    }
    let falls = bits.windows(2).filter(|w| w[0] && !w[1]).count();
    assert_eq!(falls, 1, "{bits:?}");
    assert!(bits.last().copied().unwrap(), "raised again: {bits:?}");
}

#[test]
fn takeoff_is_level_and_dropped_when_the_drone_lands_by_itself() {
    let mut b = Bench::new();
    b.handshake(DroneStateFlags::NAVDATA_DEMO, demo(ControlState::Landed));
    let takeoff_bit = |commands: &[(u32, Sent)]| {
        commands
            .iter()
            .find_map(|(_, c)| match c {
                Sent::Ref { takeoff, .. } => Some(*takeoff),
                _ => None,
            })
            .unwrap()
    };
    b.session.takeoff(b.now()).unwrap();
    assert!(b.session.takeoff(b.now()).is_err(), "already requested");
    b.feed(DroneStateFlags::default(), Some(demo(ControlState::Landed)));
    assert!(takeoff_bit(&b.tick()));
    b.feed(DroneStateFlags::FLY, Some(demo(ControlState::TakingOff)));
    assert!(takeoff_bit(&b.tick()));
    b.feed(DroneStateFlags::FLY, Some(demo(ControlState::Hovering)));
    assert!(takeoff_bit(&b.tick()));
    // Low battery: it lands by itself; the driver must not send it up again.
    b.feed(DroneStateFlags::VBAT_LOW, Some(demo(ControlState::Landing)));
    b.feed(DroneStateFlags::VBAT_LOW, Some(demo(ControlState::Landed)));
    assert!(!takeoff_bit(&b.tick()));
    let err = b.session.takeoff(b.now()).unwrap_err();
    assert!(err.to_string().contains("battery"), "{err}");
}

#[test]
fn dead_reckoning_follows_the_heading() {
    let mut b = Bench::hovering();
    // Heading at the first navdata is odom's X. Turn to 90 degrees counter-clockwise (psi is
    // clockwise: -90000 mdeg), then fly forward at 1 m/s for 1 s.
    let flying = |psi: f32, vx: f32| Demo {
        psi_mdeg: psi,
        vx_mm_s: vx,
        altitude_mm: 2000,
        ..demo(ControlState::Flying)
    };
    b.feed(DroneStateFlags::FLY, Some(flying(-90_000.0, 0.0)));
    let start = b.session.state(b.now()).unwrap().pose.translation.vector;
    for _ in 0..20 {
        b.now_ms += 50;
        b.feed(DroneStateFlags::FLY, Some(flying(-90_000.0, 1000.0)));
    }
    let state = b.session.state(b.now()).unwrap();
    let moved = state.pose.translation.vector - start;
    assert!((moved.y - 1.0).abs() < 0.06, "{moved:?}");
    assert!(moved.x.abs() < 0.01, "{moved:?}");
    assert!((state.pose.translation.z - 2.0).abs() < 1e-9);
    assert!((tandem_hal::camera::yaw_of(&state.pose) - core::f64::consts::FRAC_PI_2).abs() < 1e-6);
    assert!((state.velocity.x - 1.0).abs() < 1e-6);
    assert!((state.battery - 0.8).abs() < 1e-9);
}

#[test]
fn a_bad_configuration_names_its_key() {
    let mut config = ArDroneConfig::default();
    config.session_id = "tandem".into();
    let err = Session::new(&config, t(0)).unwrap_err();
    assert!(err.to_string().contains("session_id"), "{err}");
    let mut config = ArDroneConfig::default();
    config.command_period = 0.08;
    let err = Session::new(&config, t(0)).unwrap_err();
    assert!(err.to_string().contains("command_period"), "{err}");
    let mut b = Bench::new();
    assert!(b.session.queue_config("no_section", "1").is_err());
    assert!(b.session.queue_config("video:x", "a\"b").is_err());
    assert!(b.session.queue_config("video:video_codec", "131").is_ok());
}

#[test]
fn the_config_dump_request_waits_for_a_clear_ack() {
    let mut b = Bench::new();
    b.handshake(DroneStateFlags::NAVDATA_DEMO, demo(ControlState::Landed));
    b.session.request_config_dump();
    b.feed(
        DroneStateFlags::COMMAND_ACK,
        Some(demo(ControlState::Landed)),
    );
    let first = b.tick();
    assert!(first.iter().any(|(_, c)| *c == Sent::Ctrl { mode: 5 }));
    assert!(first.iter().all(|(_, c)| *c != Sent::Ctrl { mode: 4 }));
    b.feed(DroneStateFlags::default(), Some(demo(ControlState::Landed)));
    assert!(b.tick().iter().any(|(_, c)| *c == Sent::Ctrl { mode: 4 }));
    assert!(!b.session.config_dump_pending());
}

#[test]
fn a_stalled_caller_discards_old_navdata_and_reconnects() {
    let mut b = Bench::new();
    b.handshake(DroneStateFlags::NAVDATA_DEMO, demo(ControlState::Landed));
    assert!(!b.session.poll_link(b.now()));
    // The caller comes back 0.6 s later: whatever waits in the socket is too old to trust.
    b.now_ms += 600;
    assert!(b.session.poll_link(b.now()));
    assert_eq!(b.session.phase(), LinkPhase::Connecting);
    assert_eq!(b.session.stats().reconnects, 1);
    // Regular rounds are not a stall.
    b.now_ms += 20;
    assert!(!b.session.poll_link(b.now()));
    assert_eq!(b.session.stats().reconnects, 1);
}

#[test]
fn navdata_beyond_physics_is_malformed_and_leaves_the_estimate_alone() {
    let mut b = Bench::hovering();
    let flying = |vx: f32| Demo {
        vx_mm_s: vx,
        altitude_mm: 2000,
        ..demo(ControlState::Flying)
    };
    b.feed(DroneStateFlags::FLY, Some(flying(500.0)));
    let before = b.session.state(b.now()).unwrap();
    let malformed = b.session.stats().navdata_malformed;
    let bad = [
        Demo {
            vx_mm_s: f32::NAN,
            ..flying(500.0)
        },
        Demo {
            psi_mdeg: f32::INFINITY,
            ..flying(500.0)
        },
        // 1e6 m up, and 1 km/s: the checksum is right, the content cannot be.
        Demo {
            altitude_mm: 1_000_000_000,
            ..flying(500.0)
        },
        flying(1.0e6),
        Demo {
            vz_mm_s: -50_000.0,
            ..flying(500.0)
        },
    ];
    for (i, demo) in bad.into_iter().enumerate() {
        b.now_ms += 50;
        b.seq += 1;
        let p = packet(b.seq, DroneStateFlags::FLY, Some(demo));
        let err = b.session.handle_navdata(&p, b.now()).unwrap_err();
        assert!(
            matches!(err, navdata::NavdataError::Implausible { .. }),
            "{i}: {err}"
        );
        assert_eq!(tandem_hal::Error::kind(&err), ErrorKind::Protocol);
    }
    assert_eq!(b.session.stats().navdata_malformed, malformed + 5);
    let after = b.session.state(b.now()).unwrap();
    assert_eq!(after.pose, before.pose);
    assert_eq!(after.velocity, before.velocity);
    assert_eq!(after.stamp, before.stamp);
    // The bounds themselves are physics, not a cage: a fast but real drone passes.
    b.now_ms += 50;
    assert!(b.feed(
        DroneStateFlags::FLY,
        Some(Demo {
            vz_mm_s: -2000.0,
            psi_mdeg: -179_999.0,
            ..flying(5000.0)
        })
    ));
    let err = navdata::NavdataError::Implausible {
        field: "altitude",
        value: 1e9,
        limit: navdata::MAX_ALTITUDE_MM,
        unit: "mm",
    };
    assert!(err.to_string().contains("altitude"), "{err}");
}

#[test]
fn the_position_estimate_starts_again_after_a_reconnect() {
    let mut b = Bench::hovering();
    let flying = |psi: f32, vx: f32| Demo {
        psi_mdeg: psi,
        vx_mm_s: vx,
        altitude_mm: 2000,
        ..demo(ControlState::Flying)
    };
    for _ in 0..20 {
        b.now_ms += 50;
        b.feed(DroneStateFlags::FLY, Some(flying(30_000.0, 1000.0)));
    }
    let moved = b.session.state(b.now()).unwrap().pose.translation.vector;
    assert!(moved.x > 0.5, "{moved:?}");
    // The link goes silent and comes back: the old track and heading are no longer odom.
    b.now_ms += 600;
    b.tick();
    assert_eq!(b.session.stats().reconnects, 1);
    b.seq = 0;
    b.feed(DroneStateFlags::FLY, Some(flying(-60_000.0, 0.0)));
    let state = b.session.state(b.now()).unwrap();
    let p = state.pose.translation.vector;
    assert_eq!((p.x, p.y), (0.0, 0.0), "{p:?}");
    assert!((p.z - 2.0).abs() < 1e-9);
    assert!(tandem_hal::camera::yaw_of(&state.pose).abs() < 1e-9);
    assert_eq!(state.yaw_rate, 0.0);
}

#[test]
fn a_refused_velocity_command_hovers_instead_of_keeping_the_last() {
    let mut b = Bench::hovering();
    let now = b.now();
    b.session
        .set_velocity(
            DroneVelocity {
                vx: 0.5,
                ..DroneVelocity::ZERO
            },
            now,
        )
        .unwrap();
    assert!(matches!(b.pcmd(), Sent::Pcmd { flags: 1, .. }));
    let now = b.now();
    let nan = DroneVelocity {
        vx: f64::NAN,
        ..DroneVelocity::ZERO
    };
    assert!(b.session.set_velocity(nan, now).is_err());
    assert!(matches!(b.pcmd(), Sent::Pcmd { flags: 0, .. }));
}
