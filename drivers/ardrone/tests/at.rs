//! The AT-command codec against the spec's golden strings (`docs/protocols/ardrone.md` §2), round trips,
//! packing rules, and hostile input.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use proptest::prelude::*;
use tandem_ardrone::at::{
    AtCommand, AtEncodeError, AtParseError, Datagram, MAX_DATAGRAM, PcmdFlags, REF_BASE,
    control_mode, float_bits, float_from_bits, parse,
};

fn encoded(seq: u32, command: &AtCommand<'_>) -> String {
    let mut d = Datagram::new();
    d.push(seq, command).unwrap();
    String::from_utf8(d.as_bytes().to_vec()).unwrap()
}

fn pcmd(flags: PcmdFlags, roll: f32, pitch: f32, gaz: f32, yaw: f32) -> AtCommand<'static> {
    AtCommand::Pcmd {
        flags,
        roll,
        pitch,
        gaz,
        yaw,
    }
}

#[test]
fn floats_are_sent_as_the_int32_of_their_bits() {
    // Section 2.4's table.
    for (value, bits) in [
        (0.0_f32, 0),
        (0.1, 1036831949),
        (0.25, 1048576000),
        (0.5, 1056964608),
        (1.0, 1065353216),
        (-0.8, -1085485875),
        (-0.1, -1110651699),
        (0.3, 1050253722),
        (-0.5, -1090519040),
        (-1.0, -1082130432),
    ] {
        assert_eq!(float_bits(value), bits, "{value}");
        assert_eq!(float_from_bits(bits).to_bits(), value.to_bits());
    }
}

#[test]
fn ref_always_carries_the_base_bits() {
    // Section 2.3: land/idle, take off, emergency toggle.
    assert_eq!(REF_BASE, 290717696);
    let r = |takeoff, emergency| AtCommand::Ref { takeoff, emergency };
    assert_eq!(encoded(1, &r(false, false)), "AT*REF=1,290717696\r");
    assert_eq!(encoded(2, &r(true, false)), "AT*REF=2,290718208\r");
    assert_eq!(encoded(3, &r(false, true)), "AT*REF=3,290717952\r");
}

#[test]
fn every_command_is_encoded_as_the_sdk_formats_it() {
    assert_eq!(
        encoded(7, &pcmd(PcmdFlags::HOVER, 0.0, 0.0, 0.0, 0.0)),
        "AT*PCMD=7,0,0,0,0,0\r"
    );
    assert_eq!(
        encoded(8, &pcmd(PcmdFlags::PROGRESSIVE, 0.0, -0.8, 0.0, 0.0)),
        "AT*PCMD=8,1,0,-1085485875,0,0\r"
    );
    assert_eq!(
        encoded(
            9,
            &pcmd(
                PcmdFlags::PROGRESSIVE.with(PcmdFlags::COMBINED_YAW),
                0.1,
                -0.1,
                0.5,
                -1.0
            )
        ),
        "AT*PCMD=9,3,1036831949,-1110651699,1056964608,-1082130432\r"
    );
    assert_eq!(
        encoded(
            10,
            &AtCommand::PcmdMag {
                flags: PcmdFlags::PROGRESSIVE.with(PcmdFlags::MAGNETO),
                roll: 0.0,
                pitch: 0.0,
                gaz: 0.25,
                yaw: 0.0,
                psi: -0.5,
                psi_accuracy: 0.1,
            }
        ),
        "AT*PCMD_MAG=10,5,0,0,1048576000,0,-1090519040,1036831949\r"
    );
    assert_eq!(encoded(11, &AtCommand::Ftrim), "AT*FTRIM=11\r");
    assert_eq!(
        encoded(12, &AtCommand::Calib { device: 0 }),
        "AT*CALIB=12,0\r"
    );
    assert_eq!(
        encoded(
            13,
            &AtCommand::Config {
                key: "general:navdata_demo",
                value: "TRUE"
            }
        ),
        "AT*CONFIG=13,\"general:navdata_demo\",\"TRUE\"\r"
    );
    assert_eq!(
        encoded(
            14,
            &AtCommand::ConfigIds {
                session: "ad1efdac",
                profile: "992f7f4f",
                application: "510acf97"
            }
        ),
        "AT*CONFIG_IDS=14,\"ad1efdac\",\"992f7f4f\",\"510acf97\"\r"
    );
    assert_eq!(encoded(15, &AtCommand::ComWdg), "AT*COMWDG=15\r");
    assert_eq!(
        encoded(
            16,
            &AtCommand::Ctrl {
                mode: control_mode::ACK,
                argument: 0
            }
        ),
        "AT*CTRL=16,5,0\r"
    );
    assert_eq!(
        encoded(
            17,
            &AtCommand::Other {
                name: "MISC",
                arguments: "2,20,2000,3000"
            }
        ),
        "AT*MISC=17,2,20,2000,3000\r"
    );
    assert_eq!(
        encoded(
            18,
            &AtCommand::Other {
                name: "PMODE",
                arguments: "2"
            }
        ),
        "AT*PMODE=18,2\r"
    );
}

#[test]
fn commands_are_packed_whole_and_never_split() {
    let mut d = Datagram::new();
    let command = AtCommand::Config {
        key: "control:altitude_max",
        value: "5000",
    };
    let one = encoded(1, &command).len();
    let mut seq = 1;
    loop {
        match d.push(seq, &command) {
            Ok(()) => seq += 1,
            Err(AtEncodeError::DatagramFull {
                needed, remaining, ..
            }) => {
                assert!(needed > remaining);
                break;
            }
            Err(other) => panic!("{other}"),
        }
    }
    assert!(d.len() <= MAX_DATAGRAM);
    assert!(
        MAX_DATAGRAM - d.len() < one + 2,
        "{} left",
        MAX_DATAGRAM - d.len()
    );
    // Every packed command parses back, in order, and the datagram ends on a terminator.
    assert_eq!(d.as_bytes().last(), Some(&b'\r'));
    let parsed: Vec<_> = parse(d.as_bytes()).map(Result::unwrap).collect();
    assert_eq!(parsed.len() as u32, seq - 1);
    for (i, (s, c)) in parsed.iter().enumerate() {
        assert_eq!(*s, i as u32 + 1);
        assert_eq!(*c, command);
    }
    // The refused command left nothing behind.
    let before = d.len();
    assert!(d.push(seq, &command).is_err());
    assert_eq!(d.len(), before);
    d.clear();
    assert!(d.is_empty());
    d.push(seq, &command).unwrap();
}

#[test]
fn unencodable_commands_are_refused() {
    let mut d = Datagram::new();
    let bad = [
        AtCommand::Config {
            key: "general:ardrone_name",
            value: "my \"drone\"",
        },
        AtCommand::Config {
            key: "a\rb",
            value: "1",
        },
        AtCommand::ConfigIds {
            session: "0000\n0000",
            profile: "00000000",
            application: "00000000",
        },
    ];
    for c in bad {
        assert!(
            matches!(d.push(1, &c), Err(AtEncodeError::UnencodableString { .. })),
            "{c:?}"
        );
    }
    assert!(matches!(
        d.push(1, &pcmd(PcmdFlags::PROGRESSIVE, f32::NAN, 0.0, 0.0, 0.0)),
        Err(AtEncodeError::NotFinite { command: "PCMD" })
    ));
    for (name, arguments) in [("", "1"), ("misc", "1"), ("MISC", "1\r")] {
        assert_eq!(
            d.push(1, &AtCommand::Other { name, arguments }),
            Err(AtEncodeError::BadRaw)
        );
    }
    assert!(d.is_empty());
}

#[test]
fn peers_variants_parse() {
    // node-ar-drone: CTRL with two arguments, CALIB with the device; a client that ends lines
    // with \r\n leaves a \n before the next command.
    let datagram = b"AT*CTRL=5,5,0\r\nAT*CALIB=6,0\rAT*FTRIM=7\rAT*CTRL=8,4\r";
    let parsed: Vec<_> = parse(datagram).collect();
    assert_eq!(
        parsed,
        vec![
            Ok((
                5,
                AtCommand::Ctrl {
                    mode: 5,
                    argument: 0
                }
            )),
            Ok((6, AtCommand::Calib { device: 0 })),
            Ok((7, AtCommand::Ftrim)),
            Ok((
                8,
                AtCommand::Ctrl {
                    mode: 4,
                    argument: 0
                }
            )),
        ]
    );
    // Bare REF bits from node-ar-drone (no base): take-off still reads as take-off.
    assert_eq!(
        parse(b"AT*REF=1,512\r").next(),
        Some(Ok((
            1,
            AtCommand::Ref {
                takeoff: true,
                emergency: false
            }
        )))
    );
    // A value with a comma inside its quotes (control:flight_anim).
    assert_eq!(
        parse(b"AT*CONFIG=3,\"control:flight_anim\",\"3,2\"\r").next(),
        Some(Ok((
            3,
            AtCommand::Config {
                key: "control:flight_anim",
                value: "3,2"
            }
        )))
    );
}

#[test]
fn bad_commands_are_typed_errors_and_do_not_hide_good_ones() {
    let datagram = b"AT*PCMD=1,1,0,0\rHELLO\rAT*COMWDG=x\rAT*REF=4,290717696\rAT*CONFIG=5,key,\"v\"\rAT*REF=6,2";
    let parsed: Vec<_> = parse(datagram).collect();
    assert!(matches!(
        parsed[0],
        Err(AtParseError::ArgumentCount {
            found: 3,
            expected: 5,
            ..
        })
    ));
    assert!(matches!(parsed[1], Err(AtParseError::NotAt { .. })));
    assert!(matches!(parsed[2], Err(AtParseError::BadSequence { .. })));
    assert!(matches!(parsed[3], Ok((4, AtCommand::Ref { .. }))));
    assert!(matches!(
        parsed[4],
        Err(AtParseError::BadArgument { position: 1, .. })
    ));
    assert_eq!(parsed[5], Err(AtParseError::Unterminated));
    assert_eq!(parsed.len(), 6);
    let long = vec![b'A'; MAX_DATAGRAM + 1];
    assert_eq!(
        parse(&long).collect::<Vec<_>>(),
        vec![Err(AtParseError::TooLong {
            len: MAX_DATAGRAM + 1
        })]
    );
    assert_eq!(parse(b"").count(), 0);
    assert_eq!(
        parse(&[0xff, 0xfe, b'\r']).next(),
        Some(Err(AtParseError::NotText))
    );
    assert_eq!(
        tandem_hal::Error::kind(&AtParseError::NotText),
        tandem_hal::ErrorKind::Protocol
    );
}

fn any_command() -> impl Strategy<Value = (u32, AtCommand<'static>)> {
    let float = any::<f32>().prop_filter("finite", |v| v.is_finite());
    let text = prop::sample::select(vec![
        "general:navdata_demo",
        "TRUE",
        "control:altitude_max",
        "5000",
        "00000000",
        "3,2",
        "",
    ]);
    let command = prop_oneof![
        (any::<bool>(), any::<bool>())
            .prop_map(|(takeoff, emergency)| AtCommand::Ref { takeoff, emergency }),
        (
            0..8i32,
            float.clone(),
            float.clone(),
            float.clone(),
            float.clone()
        )
            .prop_map(|(f, roll, pitch, gaz, yaw)| AtCommand::Pcmd {
                flags: PcmdFlags(f),
                roll,
                pitch,
                gaz,
                yaw
            }),
        (
            0..8i32,
            [float.clone(), float.clone(), float.clone()],
            [float.clone(), float.clone(), float]
        )
            .prop_map(|(f, [roll, pitch, gaz], [yaw, psi, psi_accuracy])| {
                AtCommand::PcmdMag {
                    flags: PcmdFlags(f),
                    roll,
                    pitch,
                    gaz,
                    yaw,
                    psi,
                    psi_accuracy,
                }
            }),
        Just(AtCommand::Ftrim),
        Just(AtCommand::ComWdg),
        any::<i32>().prop_map(|device| AtCommand::Calib { device }),
        (any::<i32>(), any::<i32>())
            .prop_map(|(mode, argument)| AtCommand::Ctrl { mode, argument }),
        (text.clone(), text.clone()).prop_map(|(key, value)| AtCommand::Config { key, value }),
        (text.clone(), text.clone(), text).prop_map(|(session, profile, application)| {
            AtCommand::ConfigIds {
                session,
                profile,
                application,
            }
        }),
    ];
    (any::<u32>(), command)
}

proptest! {
    #[test]
    fn what_is_packed_parses_back_bit_for_bit(commands in prop::collection::vec(any_command(), 1..40)) {
        let mut d = Datagram::new();
        let mut packed = Vec::new();
        for (seq, c) in &commands {
            if d.push(*seq, c).is_ok() {
                packed.push((*seq, *c));
            }
        }
        let parsed: Vec<_> = parse(d.as_bytes()).collect::<Result<_, _>>().unwrap();
        prop_assert_eq!(parsed.len(), packed.len());
        for ((s, c), (ps, pc)) in packed.iter().zip(&parsed) {
            prop_assert_eq!(s, ps);
            // Floats compare by bits (so -0.0 stays -0.0).
            prop_assert_eq!(format!("{c:?}"), format!("{pc:?}"));
        }
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1200)) {
        for result in parse(&bytes) {
            let _ = result.map_err(|e| e.to_string());
        }
    }

    #[test]
    fn truncated_and_mutated_datagrams_give_typed_errors(
        commands in prop::collection::vec(any_command(), 1..10),
        cut in any::<prop::sample::Index>(),
        flip in any::<prop::sample::Index>(),
        byte in any::<u8>(),
    ) {
        let mut d = Datagram::new();
        for (seq, c) in &commands {
            let _ = d.push(*seq, c);
        }
        let bytes = d.as_bytes().to_vec();
        let truncated = &bytes[..cut.index(bytes.len())];
        let results: Vec<_> = parse(truncated).collect();
        if !truncated.is_empty() && truncated.last() != Some(&b'\r') {
            prop_assert_eq!(results.last(), Some(&Err(AtParseError::Unterminated)));
        }
        let mut mutated = bytes.clone();
        let i = flip.index(mutated.len());
        mutated[i] = byte;
        for result in parse(&mutated) {
            let _ = result.map_err(|e| e.to_string());
        }
    }
}
