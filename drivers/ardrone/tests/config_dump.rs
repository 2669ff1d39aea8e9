//! The control-port configuration dump (`docs/protocols/ardrone.md` §4): the drone's format written and
//! read back, arbitrary chunking, tolerated oddities, limits, and hostile input.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use proptest::prelude::*;
use tandem_ardrone::config_dump::{
    ConfigDump, ConfigDumpError, ConfigDumpReader, DEFAULT_MAX_DUMP, write_config_dump,
};
use tandem_hal::{Error as _, ErrorKind};

/// Keys of the spec (sections 2.5, 2.6, 4) with the drone's default-looking values.
const REALISTIC: &[(&str, &str)] = &[
    ("general:num_version_config", "1"),
    ("general:num_version_mb", "33"),
    ("general:num_version_soft", "2.4.8"),
    ("general:drone_serial", "XXXXXXXXXX"),
    ("general:navdata_demo", "TRUE"),
    ("general:navdata_options", "105971713"),
    ("control:altitude_max", "3000"),
    ("control:altitude_min", "50"),
    ("control:euler_angle_max", "0.2094395"),
    ("control:control_vz_max", "700.0000000"),
    ("control:control_yaw", "1.7453293"),
    ("control:outdoor", "FALSE"),
    ("control:flight_anim", "0,0"),
    ("network:ssid_single_player", "ardrone2_123456"),
    ("video:video_codec", "129"),
    ("video:video_channel", "0"),
    ("custom:application_id", "00000000"),
    (
        "custom:application_desc",
        "Default application configuration",
    ),
    ("custom:profile_id", "00000000"),
    ("custom:session_id", "00000000"),
];

fn written(entries: &[(&str, &str)]) -> Vec<u8> {
    let mut out = Vec::new();
    write_config_dump(entries.iter().copied(), &mut out).unwrap();
    out
}

fn read_whole(bytes: &[u8]) -> ConfigDump {
    let mut reader = ConfigDumpReader::new();
    assert!(reader.push(bytes));
    reader.finish().unwrap()
}

#[test]
fn the_drone_format_is_key_space_equals_space_value_lines_and_a_nul() {
    let out = written(&[
        ("general:navdata_demo", "TRUE"),
        ("control:altitude_max", "3000"),
    ]);
    assert_eq!(
        out,
        b"general:navdata_demo = TRUE\ncontrol:altitude_max = 3000\n\0"
    );
    let mut empty = b"kept".to_vec();
    write_config_dump([], &mut empty).unwrap();
    assert_eq!(empty, b"kept\0");
}

#[test]
fn a_realistic_dump_reads_back_in_order() {
    let dump = read_whole(&written(REALISTIC));
    assert_eq!(dump.len(), REALISTIC.len());
    assert_eq!(dump.malformed_lines(), 0);
    assert_eq!(dump.iter().collect::<Vec<_>>(), REALISTIC);
    assert_eq!(dump.get("general:navdata_demo"), Some("TRUE"));
    assert_eq!(dump.get("control:altitude_max"), Some("3000"));
    assert_eq!(dump.get("control:euler_angle_max"), Some("0.2094395"));
    assert_eq!(dump.get("video:video_codec"), Some("129"));
    assert_eq!(dump.get("custom:session_id"), Some("00000000"));
    assert_eq!(
        dump.get("custom:application_desc"),
        Some("Default application configuration")
    );
    assert_eq!(dump.get("control:missing"), None);
    assert_eq!(
        dump.get("altitude_max"),
        None,
        "the section is part of the key"
    );
    let entry = &dump.entries()[6];
    assert_eq!((entry.section(), entry.name()), ("control", "altitude_max"));
}

#[test]
fn values_keep_inner_equals_and_spaces_and_lose_the_outer_ones() {
    let dump = ConfigDump::parse(
        b"custom:application_desc =  My app = best  \n\
          control:flight_anim=3,2\n\
          \t  network:owner_mac   =   00:11:22:33:44:55\n\
          general:empty =\n\
          video:bitrate = 1000\t\n",
    );
    assert_eq!(dump.malformed_lines(), 0);
    assert_eq!(
        dump.iter().collect::<Vec<_>>(),
        [
            ("custom:application_desc", "My app = best"),
            ("control:flight_anim", "3,2"),
            ("network:owner_mac", "00:11:22:33:44:55"),
            ("general:empty", ""),
            ("video:bitrate", "1000"),
        ]
    );
}

#[test]
fn crlf_and_blank_lines_are_tolerated() {
    let dump =
        read_whole(b"general:navdata_demo = TRUE\r\n\r\n\ncontrol:altitude_max = 3000\r\n\0");
    assert_eq!(dump.malformed_lines(), 0);
    assert_eq!(
        dump.iter().collect::<Vec<_>>(),
        [
            ("general:navdata_demo", "TRUE"),
            ("control:altitude_max", "3000")
        ]
    );
}

#[test]
fn a_last_line_without_newline_is_read() {
    let dump = read_whole(b"a:b = 1\nvideo:video_codec = 129\0");
    assert_eq!(dump.get("video:video_codec"), Some("129"));
    assert_eq!(dump.len(), 2);
}

#[test]
fn malformed_lines_are_counted_and_skipped() {
    let dump = ConfigDump::parse(
        b"no equals sign\n\
          nocolon = 1\n\
          :name = 1\n\
          section: = 1\n\
          = 1\n\
          bad\xff:utf8 = 1\n\
          control:altitude_max = 3000\n",
    );
    assert_eq!(dump.malformed_lines(), 6);
    assert_eq!(dump.len(), 1);
    assert_eq!(dump.get("control:altitude_max"), Some("3000"));
}

#[test]
fn a_repeated_key_reads_as_its_last_value() {
    let dump = ConfigDump::parse(b"control:outdoor = FALSE\ncontrol:outdoor = TRUE\n");
    assert_eq!(dump.len(), 2);
    assert_eq!(dump.get("control:outdoor"), Some("TRUE"));
}

#[test]
fn the_reader_waits_for_the_nul_and_ignores_what_follows() {
    let mut reader = ConfigDumpReader::new();
    assert!(!reader.push(b"control:altitude_max = 30"));
    assert!(!reader.is_done());
    assert!(!reader.push(b"00\n"));
    assert!(reader.push(b"\0general:navdata_demo = TRUE\n"));
    assert!(reader.push(b"more"));
    assert_eq!(reader.received(), 28);
    let dump = reader.finish().unwrap();
    assert_eq!(
        dump.iter().collect::<Vec<_>>(),
        [("control:altitude_max", "3000")]
    );
}

#[test]
fn an_unterminated_dump_is_an_error() {
    let mut reader = ConfigDumpReader::new();
    assert!(!reader.push(b"control:altitude_max = 3000\n"));
    let err = reader.finish().unwrap_err();
    assert_eq!(err, ConfigDumpError::Unterminated { received: 28 });
    assert_eq!(err.kind(), ErrorKind::Disconnected);
}

#[test]
fn a_dump_past_the_limit_is_an_error() {
    let mut reader = ConfigDumpReader::with_limit(10);
    assert!(!reader.push(b"a:b = 1\n"));
    assert!(!reader.push(b"ab"), "exactly at the limit");
    assert!(reader.push(b"c"), "one byte over: stop reading");
    assert!(reader.push(b"\0"));
    let err = reader.finish().unwrap_err();
    assert_eq!(err, ConfigDumpError::TooLarge { limit: 10 });
    assert_eq!(err.kind(), ErrorKind::Protocol);

    let mut at_limit = ConfigDumpReader::with_limit(10);
    assert!(at_limit.push(b"a:b = 123\n\0"));
    assert_eq!(at_limit.finish().unwrap().get("a:b"), Some("123"));

    let mut default = ConfigDumpReader::new();
    assert!(!default.push(&vec![b'x'; DEFAULT_MAX_DUMP]));
    assert!(default.push(b"x"));
}

#[test]
fn unwritable_entries_are_refused_and_leave_the_output_alone() {
    for (key, value) in [
        ("nocolon", "1"),
        (":name", "1"),
        ("section:", "1"),
        ("a=b:c", "1"),
        ("a:b\n", "1"),
        (" a:b", "1"),
        ("a:b", "1\nc:d = 2"),
        ("a:b", "1\r"),
        ("a:b", "1\0"),
    ] {
        let mut out = b"before".to_vec();
        let err = write_config_dump([("ok:key", "1"), (key, value)], &mut out).unwrap_err();
        assert_eq!(
            err,
            ConfigDumpError::Unwritable {
                key: key.to_owned()
            }
        );
        assert_eq!(err.kind(), ErrorKind::Rejected);
        assert_eq!(out, b"before", "{key:?} = {value:?}");
    }
}

#[test]
fn a_dump_is_serialize() {
    // Serialize is derived for the CLI's JSON output (a compile-time check).
    let dump = ConfigDump::parse(b"a:b = 1\nbad\n");
    assert_eq!(dump.entries().len(), 1);
    assert_eq!(dump.malformed_lines(), 1);
    fn is_serialize<T: serde::Serialize>(_: &T) {}
    is_serialize(&dump);
}

fn key_strategy() -> impl Strategy<Value = String> {
    "[a-z_]{1,12}:[a-z0-9_]{1,20}"
}

fn value_strategy() -> impl Strategy<Value = String> {
    // Any text without line breaks or NUL, not starting or ending with whitespace (trimmed).
    prop_oneof![
        Just(String::new()),
        "[^\\s\\x00]([^\\r\\n\\x00]{0,30}[^\\s\\x00])?",
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn written_dumps_read_back_in_any_chunking(
        entries in proptest::collection::vec((key_strategy(), value_strategy()), 0..40),
        sizes in proptest::collection::vec(1..64_usize, 1..20),
    ) {
        let mut bytes = Vec::new();
        write_config_dump(entries.iter().map(|(k, v)| (k.as_str(), v.as_str())), &mut bytes)
            .unwrap();
        let mut reader = ConfigDumpReader::new();
        let mut rest = bytes.as_slice();
        let mut done = false;
        for n in sizes.iter().cycle() {
            let (piece, tail) = rest.split_at((*n).min(rest.len()));
            rest = tail;
            done = reader.push(piece);
            if done || rest.is_empty() {
                break;
            }
        }
        prop_assert!(done);
        prop_assert!(rest.is_empty(), "the NUL is the last byte");
        let dump = reader.finish().unwrap();
        prop_assert_eq!(dump.malformed_lines(), 0);
        let got: Vec<(String, String)> =
            dump.iter().map(|(k, v)| (k.to_owned(), v.to_owned())).collect();
        prop_assert_eq!(got, entries);
    }

    #[test]
    fn random_bytes_never_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..2000),
        sizes in proptest::collection::vec(1..300_usize, 1..10),
        limit in 0..3000_usize,
    ) {
        let dump = ConfigDump::parse(&bytes);
        prop_assert!(dump.len() + dump.malformed_lines() <= bytes.len() + 1);
        let mut reader = ConfigDumpReader::with_limit(limit);
        let mut rest = bytes.as_slice();
        for n in sizes.iter().cycle() {
            if rest.is_empty() || reader.push(&rest[..(*n).min(rest.len())]) {
                break;
            }
            rest = &rest[(*n).min(rest.len())..];
        }
        match reader.finish() {
            Ok(d) => {
                let before_nul = bytes.split(|&b| b == 0).next().unwrap();
                prop_assert!(before_nul.len() <= limit);
                prop_assert_eq!(d, ConfigDump::parse(before_nul));
            }
            Err(ConfigDumpError::TooLarge { .. }) => prop_assert!(bytes.len() > limit),
            Err(ConfigDumpError::Unterminated { received }) => {
                prop_assert!(!bytes.contains(&0));
                prop_assert_eq!(received, bytes.len());
            }
            Err(other) => prop_assert!(false, "{other}"),
        }
    }
}
