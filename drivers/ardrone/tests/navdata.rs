//! The navdata codec against the spec's fixtures and expected values (`docs/protocols/ardrone.md` §3, §5.2), the
//! spec's error cases, golden encodings, round trips and hostile input.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use proptest::prelude::*;
use tandem_ardrone::navdata::{
    Altitude, CHECKSUM_TAG, ControlState, Demo, DroneStateFlags, DroneTime, EulerAngles, Gps,
    GpsChannel, GpsFix, GpsFw247, GyrosOffsets, KalmanPressure, Magneto, NAVDATA_HEADER,
    NAVDATA_MAX_SIZE, Navdata, NavdataEncodeError, NavdataError, PhysMeasures, PressureRaw, Pwm,
    RawMeasures, Watchdog, Wifi, WindSpeed, checksum, decode, encode, encoded_len, options,
};

macro_rules! fixture {
    ($name:literal) => {
        include_bytes!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/",
            $name
        ))
        .as_slice()
    };
}

/// node-ar-drone HEAD, full navdata, GPS of fw 2.4.8 (`docs/protocols/ardrone.md` §5.2).
const HEAD: &[u8] = fixture!("node-ar-drone_navdata.bin");
/// node-ar-drone 2cef874, GPS of fw 2.4.7 (480 bytes).
const FW247: &[u8] = fixture!("node-ar-drone_navdata_fw247_2cef874.bin");
/// node-ar-drone 86005e8 = go-ardrone's decoder fixture, tag 27 a 12-byte zimmu_3000 block.
const ORIG: &[u8] = fixture!("node-ar-drone_navdata_orig_86005e8.bin");
/// A bootstrap packet (Parrot forum topic 4546).
const BOOTSTRAP: &[u8] = fixture!("bootstrap_navdata_forum4546.bin");
/// Ours: header + demo + vision_detect spliced from HEAD, like a default demo-mode packet.
const DEMO500: &[u8] = fixture!("derived_demo_mode_500B.bin");

const ALL: [(&str, &[u8]); 5] = [
    ("head", HEAD),
    ("fw247", FW247),
    ("orig", ORIG),
    ("bootstrap", BOOTSTRAP),
    ("demo500", DEMO500),
];

/// Writes the checksum of `packet[..len - 8]` into its last 4 bytes.
fn fix_checksum(packet: &mut [u8]) {
    let len = packet.len();
    let sum = checksum(&packet[..len - 8]);
    packet[len - 4..].copy_from_slice(&sum.to_le_bytes());
}

/// A packet of the given options (tag, data without the option header), checksum appended.
fn packet(state: u32, sequence: u32, options: &[(u16, &[u8])]) -> Vec<u8> {
    let mut p = Vec::new();
    p.extend_from_slice(&NAVDATA_HEADER.to_le_bytes());
    p.extend_from_slice(&state.to_le_bytes());
    p.extend_from_slice(&sequence.to_le_bytes());
    p.extend_from_slice(&1_u32.to_le_bytes());
    for (tag, data) in options {
        p.extend_from_slice(&tag.to_le_bytes());
        p.extend_from_slice(&u16::try_from(data.len() + 4).unwrap().to_le_bytes());
        p.extend_from_slice(data);
    }
    p.extend_from_slice(&CHECKSUM_TAG.to_le_bytes());
    p.extend_from_slice(&8_u16.to_le_bytes());
    p.extend_from_slice(&[0; 4]);
    fix_checksum(&mut p);
    p
}

fn tags(packet: &[u8]) -> Vec<(u16, usize, usize)> {
    options(packet)
        .unwrap()
        .map(|o| (o.tag, o.offset, o.size()))
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Fixtures: framing, header, state
// ---------------------------------------------------------------------------------------------

#[test]
fn every_fixture_decodes_with_its_checksum() {
    for (name, bytes, cks) in [
        ("head", HEAD, 46179),
        ("fw247", FW247, 57639),
        ("orig", ORIG, 36358),
        ("bootstrap", BOOTSTRAP, 678),
        ("demo500", DEMO500, 7694),
    ] {
        let n = decode(bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(n.checksum, cks, "{name}");
        assert_eq!(checksum(&bytes[..bytes.len() - 8]), cks, "{name}");
        assert_eq!(options(bytes).unwrap().checksum(), cks, "{name}");
    }
    assert_eq!(
        [
            HEAD.len(),
            FW247.len(),
            ORIG.len(),
            BOOTSTRAP.len(),
            DEMO500.len()
        ],
        [2120, 2384, 1916, 24, 500]
    );
}

#[test]
fn full_fixtures_share_header_state_sequence_and_demo() {
    let head = decode(HEAD).unwrap();
    for bytes in [FW247, ORIG, DEMO500] {
        let n = decode(bytes).unwrap();
        assert_eq!(n.state, head.state);
        assert_eq!(n.sequence, 300_711);
        assert!(n.vision_defined);
        assert_eq!(n.demo, head.demo);
    }
    assert_eq!(head.sequence, 300_711);
    assert!(head.vision_defined);
    let o = options(HEAD).unwrap();
    assert_eq!(o.vision_flag(), 1);
    assert_eq!(o.sequence(), 300_711);
    assert_eq!(o.checksum_offset(), 2112);
}

#[test]
fn head_state_bits_are_named() {
    let state = decode(HEAD).unwrap().state;
    // go-ardrone's decoder_test: State 1333788880.
    assert_eq!(state.bits(), 0x4F80_00D0);
    assert_eq!(state.bits(), 1_333_788_880);
    for set in [
        DroneStateFlags::ALTITUDE,
        DroneStateFlags::COMMAND_ACK,
        DroneStateFlags::CAMERA,
        DroneStateFlags::PIC_VERSION,
        DroneStateFlags::ATCODEC_THREAD_ON,
        DroneStateFlags::NAVDATA_THREAD_ON,
        DroneStateFlags::VIDEO_THREAD_ON,
        DroneStateFlags::ACQ_THREAD_ON,
        DroneStateFlags::COM_WATCHDOG,
    ] {
        assert!(state.contains(set), "{set:?}");
    }
    for clear in [
        DroneStateFlags::FLY,
        DroneStateFlags::NAVDATA_DEMO,
        DroneStateFlags::NAVDATA_BOOTSTRAP,
        DroneStateFlags::USER_EMERGENCY_LANDING,
        DroneStateFlags::EMERGENCY,
        DroneStateFlags::VBAT_LOW,
        DroneStateFlags::COM_LOST,
        DroneStateFlags::MOTORS,
        DroneStateFlags::VIDEO,
        DroneStateFlags::CTRL_WATCHDOG,
    ] {
        assert!(!state.contains(clear), "{clear:?}");
    }
    assert_eq!(
        state.names().collect::<Vec<_>>(),
        [
            "altitude",
            "command_ack",
            "camera",
            "pic_version",
            "atcodec_thread_on",
            "navdata_thread_on",
            "video_thread_on",
            "acq_thread_on",
            "com_watchdog"
        ]
    );
}

#[test]
fn head_option_list_matches_the_spec() {
    // `docs/protocols/ardrone.md` §5.2, tag@offset:size.
    let expected: Vec<(u16, usize, usize)> = [
        (0, 16, 148),
        (1, 164, 8),
        (2, 172, 52),
        (3, 224, 46),
        (4, 270, 16),
        (5, 286, 12),
        (6, 298, 88),
        (7, 386, 16),
        (8, 402, 24),
        (9, 426, 76),
        (10, 502, 56),
        (11, 558, 16),
        (12, 574, 44),
        (13, 618, 92),
        (14, 710, 108),
        (15, 818, 364),
        (16, 1182, 328),
        (17, 1510, 8),
        (18, 1518, 40),
        (19, 1558, 65),
        (20, 1623, 12),
        (21, 1635, 18),
        (22, 1653, 75),
        (23, 1728, 56),
        (24, 1784, 72),
        (25, 1856, 32),
        (26, 1888, 8),
        (27, 1896, 216),
    ]
    .into();
    assert_eq!(tags(HEAD), expected);
    let raw = options(HEAD).unwrap().last().unwrap();
    assert_eq!(raw.bytes, &HEAD[1896..2112]);
    assert_eq!(raw.data().len(), 212);

    // The older captures differ only in tag 27.
    let mut fw247 = expected.clone();
    fw247[27].2 = 480;
    assert_eq!(tags(FW247), fw247);
    let mut orig = expected;
    orig[27].2 = 12;
    assert_eq!(tags(ORIG), orig);
}

#[test]
fn option_counts() {
    // 13 tags without a decoder: 6 7 8 11 12 13 14 15 16 18 19 20 25.
    let head = decode(HEAD).unwrap();
    assert_eq!((head.option_count, head.skipped_options), (28, 13));
    assert_eq!(head.present_options(), 15);
    let fw247 = decode(FW247).unwrap();
    assert_eq!((fw247.option_count, fw247.skipped_options), (28, 13));
    // The 12-byte zimmu_3000 tag 27 is skipped as an unknown layout.
    let orig = decode(ORIG).unwrap();
    assert_eq!((orig.option_count, orig.skipped_options), (28, 14));
    assert_eq!(orig.gps, None);
    let demo = decode(DEMO500).unwrap();
    assert_eq!((demo.option_count, demo.skipped_options), (2, 1));
    assert_eq!(tags(DEMO500), [(0, 16, 148), (16, 164, 328)]);
}

#[test]
fn bootstrap_packet() {
    let n = decode(BOOTSTRAP).unwrap();
    assert_eq!(n.state.bits(), 0x4F80_0C10);
    assert!(n.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
    assert!(n.state.contains(DroneStateFlags::NAVDATA_DEMO));
    assert!(n.state.contains(DroneStateFlags::COM_WATCHDOG));
    assert!(!n.state.contains(DroneStateFlags::COMMAND_ACK));
    assert_eq!(n.sequence, 1);
    assert!(!n.vision_defined);
    assert_eq!(n.checksum, 678);
    assert_eq!((n.option_count, n.skipped_options), (0, 0));
    assert_eq!(
        n,
        Navdata {
            state: DroneStateFlags(0x4F80_0C10),
            sequence: 1,
            checksum: 678,
            ..Navdata::default()
        }
    );
    assert_eq!(options(BOOTSTRAP).unwrap().count(), 0);
}

// ---------------------------------------------------------------------------------------------
// Fixtures: option values (`docs/protocols/ardrone.md` §5.2, node-ar-drone's test-parseNavdata.js)
// ---------------------------------------------------------------------------------------------

#[test]
fn demo_values() {
    let d = decode(HEAD).unwrap().demo.unwrap();
    assert_eq!(d.control_state, ControlState::Landed);
    assert_eq!(d.minor_state, 0); // FLYING_OK
    assert_eq!(d.battery_percent, 50);
    assert_eq!(d.theta_mdeg, 2974.0);
    assert_eq!(d.phi_mdeg, 550.0);
    assert_eq!(d.psi_mdeg, 1933.0);
    assert_eq!(d.altitude_mm, 0);
    assert_eq!(f64::from(d.vx_mm_s), 0.0585307739675045);
    assert_eq!(f64::from(d.vy_mm_s), -0.8817979097366333);
    assert_eq!(d.vz_mm_s, 0.0);
    assert_eq!(decode(DEMO500).unwrap().demo, Some(d));
}

#[test]
fn time_values() {
    let t = decode(HEAD).unwrap().time.unwrap();
    assert_eq!(t, DroneTime(0x2D4E_F0B5));
    assert_eq!((t.seconds(), t.microseconds()), (362, 979_125));
    assert_eq!(t.as_secs_f64(), 362.979125);
    assert_eq!(DroneTime::from_parts(362, 979_125), t);
}

#[test]
fn raw_and_phys_measures() {
    let n = decode(HEAD).unwrap();
    let r = n.raw_measures.unwrap();
    assert_eq!(r.raw_accs, [2040, 2036, 2528]);
    assert_eq!(r.raw_gyros, [-23, 15, 0]);
    assert_eq!(r.raw_gyros_110, [0, 0]);
    assert_eq!(r.vbat_raw_mv, 11686);
    assert_eq!(r.us_association_echo, 3758);
    assert_eq!(r.us_courbe_temps, 21423);
    assert_eq!(r.us_courbe_ref, 120);
    assert_eq!((r.flag_echo_ini, r.nb_echo, r.sum_echo), (1, 1, 3_539_193));
    assert_eq!(r.alt_temp_raw_mm, 243);

    let p = n.phys_measures.unwrap();
    assert_eq!(f64::from(p.accs_temp), 45.309303283691406);
    assert_eq!(p.gyro_temp, 55738);
    assert_eq!(
        p.phys_accs_mg.map(f64::from),
        [80.2970962524414, -33.318603515625, -942.5283203125]
    );
    assert_eq!(
        p.phys_gyros_deg_s.map(f64::from),
        [
            -0.11236488074064255,
            0.06872134655714035,
            0.06200997903943062
        ]
    );
    assert_eq!(
        n.gyros_offsets.unwrap().offset_g.map(f64::from),
        [-0.5329172611236572, 0.1788240224123001, 0.0]
    );
    assert_eq!(
        n.euler_angles.unwrap(),
        EulerAngles {
            theta_a_mdeg: 4866.0,
            phi_a_mdeg: 2024.0
        }
    );
    let pwm = n.pwm.unwrap();
    assert_eq!(pwm.motor, [0; 4]);
    assert_eq!(pwm.sat_motor, [255; 4]);
    assert_eq!(
        pwm,
        Pwm {
            sat_motor: [255; 4],
            ..Pwm::default()
        }
    );
    assert_eq!(n.watchdog, Some(Watchdog { watchdog: 4822 }));
}

#[test]
fn altitude_pressure_magneto_wind_wifi() {
    let n = decode(HEAD).unwrap();
    let a = n.altitude.unwrap();
    assert_eq!(a.altitude_vision_mm, 243);
    assert_eq!(a.altitude_vz_mm_s, 0.0);
    assert_eq!(a.altitude_ref_mm, 0);
    assert_eq!(a.altitude_raw_mm, 243);

    assert_eq!(
        n.pressure_raw.unwrap(),
        PressureRaw {
            up: 39148,
            ut: 32556,
            temperature_dc: 435,
            pressure_pa: 101_586
        }
    );

    let m = n.magneto.unwrap();
    assert_eq!((m.mx, m.my, m.mz), (30, -56, 80));
    assert_eq!(
        m.magneto_raw_mg.map(f64::from),
        [189.0, -100.8984375, -278.4375]
    );
    assert_eq!(
        m.magneto_rectified_mg.map(f64::from),
        [145.08058166503906, -84.93736267089844, -287.18157958984375]
    );
    assert_eq!(
        m.magneto_offset_mg.map(f64::from),
        [29.21237564086914, -13.282999038696289, 0.0]
    );
    assert_eq!(m.heading_unwrapped, 0.0);
    assert_eq!(f64::from(m.heading_gyro_unwrapped), 0.00041322660399600863);
    assert_eq!(f64::from(m.heading_fusion_unwrapped), 1.933355689048767);
    assert_eq!((m.calibration_ok, m.state), (1, 2));
    assert_eq!(f64::from(m.radius_mg), 387.31146240234375);
    assert_eq!(f64::from(m.error_mean), -211.51361083984375);
    assert_eq!(f64::from(m.error_var), 79.3671875);

    let w = n.wind_speed.unwrap();
    assert_eq!(
        (
            w.wind_speed_m_s,
            w.wind_angle,
            w.wind_compensation_theta,
            w.wind_compensation_phi
        ),
        (0.0, 0.0, 0.0, 0.0)
    );
    assert_eq!(
        w.state_x.map(f64::from),
        [
            0.05845191329717636,
            -0.8817280530929565,
            0.0,
            0.0,
            305.5962829589844,
            -236.80516052246094
        ]
    );
    assert_eq!(w.debug, [0.0; 3]);

    let k = n.kalman_pressure.unwrap();
    assert_eq!(k.offset_pressure_pa, 101_580.0);
    assert_eq!(f64::from(k.cov_alt), 0.0005193915567360818);
    assert_eq!(f64::from(k.cov_pwm), 0.6806257367134094);
    assert_eq!(f64::from(k.cov_vitesse), 0.025059189647436142);
    assert!(k.effet_sol);
    assert!(!k.flag_rejet_us);

    let wifi = n.wifi.unwrap();
    assert_eq!(wifi, Wifi { raw: 0.0 });
    assert_eq!(wifi.link_quality(), 1.0);
}

#[test]
fn gps_fw248() {
    let gps = decode(HEAD).unwrap().gps.unwrap();
    let Gps::Fw248(g) = gps else {
        panic!("{gps:?}")
    };
    assert_eq!(gps.fix(), &g);
    assert_eq!(g.latitude_deg, 34.0905016);
    assert_eq!(g.longitude_deg, -118.2766877);
    assert_eq!(g.elevation_m, 122.64);
    assert_eq!(g.hdop, 1.0);
    assert_eq!((g.data_available, g.zero_validated), (7, 1));
    assert_eq!(g.lat_fuse_deg, 34.0904833);
    assert_eq!(g.lon_fuse_deg, -118.2766982);
    assert_eq!(g.gps_state, 1);
    assert_eq!(f64::from(g.speed_m_s), 0.10000000149011612);
    // node-ar-drone: 2409.591 ms = 1 s + 1409591 us.
    assert_eq!(
        (
            g.last_frame_timestamp.seconds(),
            g.last_frame_timestamp.microseconds()
        ),
        (1, 1_409_591)
    );
    assert!((g.last_frame_timestamp.as_secs_f64() - 2.409591).abs() < 1e-12);
    assert_eq!(f64::from(g.degree), 141.00999450683594);
    assert_eq!(f64::from(g.ehpe_m), 8.260000228881836);
    assert_eq!(f64::from(g.ehve_m), 0.429999977350235);
    assert_eq!(g.c_n0, 28.0);
    assert_eq!(g.nb_satellites, 9);
    let channels: Vec<(u8, u8)> = g.channels.iter().map(|c| (c.sat, c.cn0)).collect();
    assert_eq!(
        channels,
        [
            (10, 26),
            (5, 21),
            (8, 27),
            (3, 17),
            (13, 18),
            (7, 32),
            (9, 23),
            (27, 9),
            (19, 19),
            (28, 29),
            (30, 26),
            (138, 0)
        ]
    );
    assert_eq!(
        (g.gps_plugged, g.ephemeris_status, g.firmware_status),
        (1, 73, 1)
    );
}

#[test]
fn gps_fw247() {
    // The 2.4.7 capture's values per clj-drone's decoder of the same file; the capture carries
    // `nn e3 nn e3` words every 16 bytes (data offsets 12 + 16k) over some fields, longitude
    // and hdop among them, so only the fields clear of them are asserted.
    let gps = decode(FW247).unwrap().gps.unwrap();
    let Gps::Fw247(g) = gps else {
        panic!("{gps:?}")
    };
    let f = gps.fix();
    assert_eq!(f.latitude_deg, 34.0903478);
    assert_eq!(f.elevation_m, 130.39);
    assert_eq!(f.data_available, 1);
    assert_eq!(f.lat0_deg, 34.090359093568644);
    assert_eq!(f.lon0_deg, -118.276604);
    assert_eq!(f.lat_fuse_deg, 34.09035909403431);
    assert_eq!(f.lon_fuse_deg, -118.276604);
    assert_eq!(f.pdop, 0.0);
    assert_eq!(f64::from(f.speed_m_s), 0.4399999976158142);
    assert_eq!(f64::from(f.degree), 170.16000366210938);
    assert_eq!(f.degree_mag, 0.0);
    assert_eq!(
        f.channels[..2],
        [
            GpsChannel { sat: 22, cn0: 36 },
            GpsChannel { sat: 15, cn0: 17 }
        ]
    );
    assert_eq!(f.channels[4], GpsChannel { sat: 18, cn0: 27 });
    assert_eq!(f.gps_plugged, 1);
    assert_eq!(
        (g.gps_time_s, g.week, g.gps_fix, g.num_satellites),
        (0.0, 0, 0, 0)
    );
    // Same region as the 2.4.8 capture.
    let head = *decode(HEAD).unwrap().gps.unwrap().fix();
    assert!((f.lat0_deg - head.latitude_deg).abs() < 0.001);
    assert!((f.lon0_deg - head.longitude_deg).abs() < 0.001);
}

#[test]
fn serializes_to_json() {
    let v = serde_json::to_value(decode(HEAD).unwrap()).unwrap();
    assert_eq!(v["state"]["bits"], 0x4F80_00D0_u32);
    assert_eq!(v["state"]["set"][1], "command_ack");
    assert_eq!(v["state"]["set"].as_array().unwrap().len(), 9);
    assert_eq!(v["demo"]["control_state"], "landed");
    assert_eq!(v["demo"]["battery_percent"], 50);
    assert_eq!(v["gps"]["layout"], "fw248");
    assert_eq!(v["gps"]["latitude_deg"], 34.0905016);
    assert_eq!(v["time"], 0x2D4E_F0B5_u32);
    assert_eq!(v["checksum"], 46179);
    let v = serde_json::to_value(decode(FW247).unwrap()).unwrap();
    assert_eq!(v["gps"]["layout"], "fw247");
    assert_eq!(v["gps"]["fix"]["latitude_deg"], 34.0903478);
    let v = serde_json::to_value(ControlState::Unknown(12)).unwrap();
    assert_eq!(v["unknown"], 12);
}

// ---------------------------------------------------------------------------------------------
// Error cases (`docs/protocols/ardrone.md` §3.2, §5.2)
// ---------------------------------------------------------------------------------------------

#[test]
fn bad_header() {
    let mut p = HEAD.to_vec();
    p[..4].copy_from_slice(&[1, 2, 3, 4]);
    assert_eq!(
        decode(&p),
        Err(NavdataError::BadHeader { found: 0x0403_0201 })
    );
    assert_eq!(
        decode(&[1, 2, 3, 4]),
        Err(NavdataError::TooShort { len: 4 })
    );
}

#[test]
fn alternative_header_is_accepted() {
    let mut p = HEAD.to_vec();
    p[0] = 0x89;
    fix_checksum(&mut p);
    let n = decode(&p).unwrap();
    assert_eq!(n.checksum, 46180);
    assert_eq!(n.demo, decode(HEAD).unwrap().demo);
}

#[test]
fn a_changed_byte_is_a_bad_checksum() {
    // node-ar-drone: byte 23 incremented. `expected` is the packet's value, `computed` the sum.
    let mut p = HEAD.to_vec();
    p[23] += 1;
    assert_eq!(
        decode(&p),
        Err(NavdataError::BadChecksum {
            expected: 46179,
            computed: 46180
        })
    );
    // go-ardrone's data[20]++ on the same file as ORIG: its message "expected: 36359, got:
    // 36358" calls the sum "expected"; here the packet's value is `expected`.
    let mut p = ORIG.to_vec();
    p[20] += 1;
    assert_eq!(
        decode(&p),
        Err(NavdataError::BadChecksum {
            expected: 36358,
            computed: 36359
        })
    );
    assert!(options(&p).is_err());
}

#[test]
fn cut_off_checksum_is_an_error() {
    // node-ar-drone's "no infinite loop when checksum is cut off".
    for bytes in [HEAD, FW247, ORIG, DEMO500] {
        let cut = &bytes[..bytes.len() - 8];
        assert_eq!(decode(cut), Err(NavdataError::MissingChecksum));
    }
    assert_eq!(decode(&BOOTSTRAP[..16]), Err(NavdataError::MissingChecksum));
    assert_eq!(
        decode(&HEAD[..HEAD.len() - 1]),
        Err(NavdataError::OptionOverrun {
            tag: CHECKSUM_TAG,
            size: 8,
            offset: 2112,
            len: 2119
        })
    );
    assert_eq!(
        decode(&HEAD[..2114]),
        Err(NavdataError::OptionHeaderTruncated {
            offset: 2112,
            len: 2114
        })
    );
}

#[test]
fn size_zero_and_overrunning_options() {
    for size in 0..4_u16 {
        let mut p = HEAD.to_vec();
        p[1653 + 2..1653 + 4].copy_from_slice(&size.to_le_bytes()); // magneto
        fix_checksum(&mut p);
        assert_eq!(
            decode(&p),
            Err(NavdataError::OptionTooSmall {
                tag: 22,
                size,
                offset: 1653
            })
        );
    }
    let mut p = HEAD.to_vec();
    p[18..20].copy_from_slice(&3000_u16.to_le_bytes());
    fix_checksum(&mut p);
    assert_eq!(
        decode(&p),
        Err(NavdataError::OptionOverrun {
            tag: 0,
            size: 3000,
            offset: 16,
            len: 2120
        })
    );
}

#[test]
fn checksum_option_must_be_last_and_8_bytes() {
    let mut p = BOOTSTRAP.to_vec();
    p.extend_from_slice(&[0xff, 0xff, 0x08, 0x00, 0, 0, 0, 0]);
    assert_eq!(
        decode(&p),
        Err(NavdataError::ChecksumNotLast {
            offset: 16,
            len: 32
        })
    );
    let mut p = BOOTSTRAP[..16].to_vec();
    p.extend_from_slice(&[0xff, 0xff, 0x0c, 0x00, 0, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(
        decode(&p),
        Err(NavdataError::OptionLayout {
            tag: CHECKSUM_TAG,
            size: 12,
            needed: 8
        })
    );
}

#[test]
fn known_option_too_short_for_its_layout() {
    let p = packet(0, 2, &[(0, &[0; 20])]);
    assert_eq!(
        decode(&p),
        Err(NavdataError::OptionLayout {
            tag: 0,
            size: 24,
            needed: 148
        })
    );
    let p = packet(0, 2, &[(1, &[])]);
    assert_eq!(
        decode(&p),
        Err(NavdataError::OptionLayout {
            tag: 1,
            size: 4,
            needed: 8
        })
    );
}

#[test]
fn longer_known_options_decode_their_prefix_and_unknown_tags_are_skipped() {
    let time = DroneTime::from_parts(7, 250_000);
    let mut data = time.0.to_le_bytes().to_vec();
    data.extend_from_slice(&[0xAA; 5]); // appended by a newer firmware
    let p = packet(
        0,
        3,
        &[
            (28, &[1, 2, 3]),
            (1, &data),
            (29, &[]),
            (27, &[0; 8]),
            (0x1234, &[9; 33]),
        ],
    );
    let n = decode(&p).unwrap();
    assert_eq!(n.time, Some(time));
    assert_eq!(n.gps, None);
    assert_eq!((n.option_count, n.skipped_options), (5, 4));
    assert_eq!(tags(&p)[2], (29, 36, 4));
}

#[test]
fn repeated_tags_keep_the_last() {
    let p = packet(
        0,
        3,
        &[(17, &5_u32.to_le_bytes()), (17, &6_u32.to_le_bytes())],
    );
    assert_eq!(decode(&p).unwrap().watchdog, Some(Watchdog { watchdog: 6 }));
}

#[test]
fn length_limits() {
    let mut p = vec![0; NAVDATA_MAX_SIZE + 1];
    p[..4].copy_from_slice(&NAVDATA_HEADER.to_le_bytes());
    assert_eq!(decode(&p), Err(NavdataError::TooLong { len: 4097 }));
    assert_eq!(decode(&[]), Err(NavdataError::TooShort { len: 0 }));
    assert_eq!(decode(&HEAD[..15]), Err(NavdataError::TooShort { len: 15 }));
}

#[test]
fn error_kinds_and_messages() {
    use tandem_hal::{Error, ErrorKind};
    let e = NavdataError::BadChecksum {
        expected: 1,
        computed: 2,
    };
    assert_eq!(e.kind(), ErrorKind::Protocol);
    assert_eq!(
        e.to_string(),
        "navdata checksum is 1 in the packet, the bytes sum to 2"
    );
    assert_eq!(
        NavdataError::BadHeader { found: 0x0403_0201 }.to_string(),
        "navdata header is 0x04030201, expected 0x55667788"
    );
    let e = NavdataEncodeError::BufferTooSmall {
        needed: 24,
        available: 3,
    };
    assert_eq!(e.kind(), ErrorKind::Rejected);
}

// ---------------------------------------------------------------------------------------------
// Encoding
// ---------------------------------------------------------------------------------------------

#[test]
fn encodes_the_bootstrap_packet_byte_for_byte() {
    let n = Navdata {
        state: DroneStateFlags(0x4F80_0C10),
        sequence: 1,
        // Ignored by encode.
        option_count: 9,
        skipped_options: 9,
        checksum: 9,
        ..Navdata::default()
    };
    let mut out = [0xEE; 64];
    assert_eq!(encode(&n, &mut out), Ok(24));
    assert_eq!(&out[..24], BOOTSTRAP);
    assert_eq!(out[24], 0xEE);
    assert_eq!(encoded_len(&n), 24);
}

#[test]
fn encodes_every_decoded_option_as_captured() {
    // Re-encoding HEAD gives the captured bytes of every option that has a decoder.
    let n = decode(HEAD).unwrap();
    let mut out = [0; NAVDATA_MAX_SIZE];
    let len = encode(&n, &mut out).unwrap();
    assert_eq!(len, encoded_len(&n));
    let ours: Vec<_> = options(&out[..len])
        .unwrap()
        .map(|o| (o.tag, o.bytes.to_vec()))
        .collect();
    let theirs: Vec<_> = options(HEAD)
        .unwrap()
        .filter(|o| ours.iter().any(|(t, _)| *t == o.tag))
        .map(|o| (o.tag, o.bytes.to_vec()))
        .collect();
    assert_eq!(ours.len(), 15);
    assert_eq!(ours, theirs);
    assert_eq!(&out[..16], &HEAD[..16]);
}

#[test]
fn encode_decode_round_trips_the_fixtures() {
    for (name, bytes) in ALL {
        let n = decode(bytes).unwrap();
        let mut out = [0; NAVDATA_MAX_SIZE];
        let len = encode(&n, &mut out).unwrap();
        let back = decode(&out[..len]).unwrap();
        assert_eq!(back, n.normalised(), "{name}");
        assert_eq!(back.option_count, n.present_options(), "{name}");
        assert_eq!(back.skipped_options, 0, "{name}");
    }
    // The demo option alone, as the emulator sends it in demo mode.
    let demo = Navdata {
        demo: decode(HEAD).unwrap().demo,
        ..Navdata::default()
    };
    let mut out = [0; 256];
    let len = encode(&demo, &mut out).unwrap();
    assert_eq!(len, 16 + 148 + 8);
    assert_eq!(&out[16..164], &HEAD[16..164]);
}

#[test]
fn encode_needs_room() {
    let n = decode(HEAD).unwrap();
    let needed = encoded_len(&n);
    let mut out = vec![0; needed];
    for available in [0, 23, needed - 1] {
        assert_eq!(
            encode(&n, &mut out[..available]),
            Err(NavdataEncodeError::BufferTooSmall { needed, available })
        );
    }
    assert_eq!(encode(&n, &mut out), Ok(needed));
}

#[test]
fn state_flag_helpers() {
    let mut s = DroneStateFlags::default();
    s.set(DroneStateFlags::FLY, true);
    s.set(DroneStateFlags::EMERGENCY, true);
    assert_eq!(s.bits(), 0x8000_0001);
    assert!(s.contains(DroneStateFlags::FLY.with(DroneStateFlags::EMERGENCY)));
    assert!(!s.contains(DroneStateFlags::FLY.with(DroneStateFlags::VIDEO)));
    s.set(DroneStateFlags::FLY, false);
    assert_eq!(s, DroneStateFlags::EMERGENCY);
    assert_eq!(
        s.with(DroneStateFlags::VIDEO)
            .without(DroneStateFlags::EMERGENCY),
        DroneStateFlags::VIDEO
    );
    let all = DroneStateFlags(u32::MAX);
    let names: Vec<_> = all.names().collect();
    assert_eq!(names.len(), 32);
    assert_eq!(names[6], "command_ack");
    assert_eq!(names[11], "navdata_bootstrap");
    assert_eq!(names[30], "com_watchdog");
    for (bit, name) in names.iter().enumerate() {
        assert_eq!(
            DroneStateFlags::from_name(name),
            Some(DroneStateFlags(1 << bit))
        );
    }
    assert_eq!(DroneStateFlags::from_name("nope"), None);
    assert_eq!(DroneStateFlags::COMMAND_ACK.bits(), 1 << 6);
    assert_eq!(DroneStateFlags::NAVDATA_DEMO.bits(), 1 << 10);
    assert_eq!(DroneStateFlags::COM_LOST.bits(), 1 << 13);
    assert_eq!(DroneStateFlags::VBAT_LOW.bits(), 1 << 15);
}

#[test]
fn control_states() {
    let names = [
        "default",
        "init",
        "landed",
        "flying",
        "hovering",
        "test",
        "taking_off",
        "goto_fix",
        "landing",
        "looping",
    ];
    for raw in 0..=20_u16 {
        let s = ControlState::from_raw(raw);
        assert_eq!(s.raw(), raw);
        match names.get(usize::from(raw)) {
            Some(name) => assert_eq!(s.as_str(), *name),
            None => assert_eq!(s, ControlState::Unknown(raw)),
        }
    }
    assert_eq!(ControlState::default(), ControlState::Default);
    assert_eq!(ControlState::from_raw(6), ControlState::TakingOff);
}

// ---------------------------------------------------------------------------------------------
// Hostile input and round trips
// ---------------------------------------------------------------------------------------------

#[test]
fn every_truncation_of_every_fixture_is_an_error() {
    for (name, bytes) in ALL {
        for len in 0..bytes.len() {
            assert!(decode(&bytes[..len]).is_err(), "{name} cut at {len}");
            assert!(options(&bytes[..len]).is_err(), "{name} cut at {len}");
        }
    }
}

#[test]
fn every_single_bit_flip_of_the_head_fixture_is_caught() {
    // A flipped bit changes the sum (below the checksum) or the stored checksum, or breaks the
    // framing: never a silent decode.
    for at in 0..HEAD.len() {
        for bit in [0x01, 0x80] {
            let mut p = HEAD.to_vec();
            p[at] ^= bit;
            assert!(decode(&p).is_err(), "byte {at} bit {bit:#x}");
        }
    }
}

/// A small deterministic value source to build arbitrary `Navdata` with finite floats.
struct Gen(u64);

impl Gen {
    fn next(&mut self) -> u64 {
        // splitmix64
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

trait Fill {
    fn fill(g: &mut Gen) -> Self;
}

macro_rules! fill_int {
    ($($t:ty),*) => {$(
        impl Fill for $t {
            fn fill(g: &mut Gen) -> Self {
                g.next() as $t
            }
        }
    )*};
}
fill_int!(u8, u16, i16, u32, i32);

impl Fill for bool {
    fn fill(g: &mut Gen) -> Self {
        g.next() & 1 == 1
    }
}

impl Fill for f32 {
    fn fill(g: &mut Gen) -> Self {
        let v = f32::from_bits(g.next() as u32);
        if v.is_finite() { v } else { -0.0 }
    }
}

impl Fill for f64 {
    fn fill(g: &mut Gen) -> Self {
        let v = f64::from_bits(g.next());
        if v.is_finite() { v } else { f64::MIN_POSITIVE }
    }
}

impl<T: Fill, const N: usize> Fill for [T; N] {
    fn fill(g: &mut Gen) -> Self {
        std::array::from_fn(|_| T::fill(g))
    }
}

impl<T: Fill> Fill for Option<T> {
    fn fill(g: &mut Gen) -> Self {
        if bool::fill(g) {
            Some(T::fill(g))
        } else {
            None
        }
    }
}

macro_rules! fill_struct {
    ($($name:ident { $($field:ident),* $(,)? })*) => {$(
        impl Fill for $name {
            fn fill(g: &mut Gen) -> Self {
                $name { $($field: Fill::fill(g)),* }
            }
        }
    )*};
}

impl Fill for ControlState {
    fn fill(g: &mut Gen) -> Self {
        ControlState::from_raw(u16::fill(g) % 12)
    }
}

impl Fill for DroneTime {
    fn fill(g: &mut Gen) -> Self {
        DroneTime(u32::fill(g))
    }
}

impl Fill for DroneStateFlags {
    fn fill(g: &mut Gen) -> Self {
        DroneStateFlags(u32::fill(g))
    }
}

impl Fill for Gps {
    fn fill(g: &mut Gen) -> Self {
        if bool::fill(g) {
            Gps::Fw248(GpsFix::fill(g))
        } else {
            Gps::Fw247(GpsFw247::fill(g))
        }
    }
}

fill_struct! {
    Demo {
        control_state, minor_state, battery_percent, theta_mdeg, phi_mdeg, psi_mdeg,
        altitude_mm, vx_mm_s, vy_mm_s, vz_mm_s, num_frames, detection_camera_rot,
        detection_camera_trans, detection_tag_index, detection_camera_type, drone_camera_rot,
        drone_camera_trans,
    }
    RawMeasures {
        raw_accs, raw_gyros, raw_gyros_110, vbat_raw_mv, us_debut_echo, us_fin_echo,
        us_association_echo, us_distance_echo, us_courbe_temps, us_courbe_valeur,
        us_courbe_ref, flag_echo_ini, nb_echo, sum_echo, alt_temp_raw_mm, gradient,
    }
    PhysMeasures {
        accs_temp, gyro_temp, phys_accs_mg, phys_gyros_deg_s, alim_3v3, vref_epson, vref_idg,
    }
    GyrosOffsets { offset_g }
    EulerAngles { theta_a_mdeg, phi_a_mdeg }
    Pwm {
        motor, sat_motor, gaz_feed_forward, gaz_altitude, altitude_integral, vz_ref_mm_s,
        u_pitch, u_roll, u_yaw, yaw_u_i, u_pitch_planif, u_roll_planif, u_yaw_planif,
        u_gaz_planif, current_motor, altitude_prop, altitude_der,
    }
    Altitude {
        altitude_vision_mm, altitude_vz_mm_s, altitude_ref_mm, altitude_raw_mm, obs_acc_z,
        obs_alt, obs_x, obs_state, est_vb, est_state,
    }
    Watchdog { watchdog }
    PressureRaw { up, ut, temperature_dc, pressure_pa }
    Magneto {
        mx, my, mz, magneto_raw_mg, magneto_rectified_mg, magneto_offset_mg,
        heading_unwrapped, heading_gyro_unwrapped, heading_fusion_unwrapped, calibration_ok,
        state, radius_mg, error_mean, error_var,
    }
    WindSpeed {
        wind_speed_m_s, wind_angle, wind_compensation_theta, wind_compensation_phi, state_x,
        debug,
    }
    KalmanPressure {
        offset_pressure_pa, est_z, est_zdot, est_bias_pwm, est_biais_pression, offset_us,
        prediction_us, cov_alt, cov_pwm, cov_vitesse, effet_sol, somme_inno, flag_rejet_us,
        u_multisinus, gaz_altitude, flag_multisinus, flag_multisinus_debut,
    }
    Wifi { raw }
    GpsChannel { sat, cn0 }
    GpsFix {
        latitude_deg, longitude_deg, elevation_m, hdop, data_available, zero_validated,
        wpt_validated, lat0_deg, lon0_deg, lat_fuse_deg, lon_fuse_deg, gps_state, x_traj,
        x_ref, y_traj, y_ref, theta_p, phi_p, theta_i, phi_i, theta_d, phi_d, vdop, pdop,
        speed_m_s, last_frame_timestamp, degree, degree_mag, ehpe_m, ehve_m, c_n0,
        nb_satellites, channels, gps_plugged, ephemeris_status, vx_traj, vy_traj,
        firmware_status,
    }
    GpsFw247 {
        fix, gps_time_s, week, gps_fix, num_satellites, ned_velocity_m_s, speed_accuracy,
        time_accuracy, temperature, pressure,
    }
    Navdata {
        state, sequence, vision_defined, demo, time, raw_measures, phys_measures,
        gyros_offsets, euler_angles, pwm, altitude, watchdog, pressure_raw, magneto,
        wind_speed, kalman_pressure, wifi, gps, option_count, skipped_options, checksum,
    }
}

/// Decoding must give a value or a typed error; a value must re-encode to a packet that
/// decodes to the same bits.
fn decode_is_total(bytes: &[u8]) {
    if let Ok(n) = decode(bytes) {
        let mut a = [0; NAVDATA_MAX_SIZE];
        let mut b = [0; NAVDATA_MAX_SIZE];
        let la = encode(&n, &mut a).unwrap();
        let lb = encode(&decode(&a[..la]).unwrap(), &mut b).unwrap();
        assert_eq!(a[..la], b[..lb]);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_navdata_round_trips(seed in any::<u64>()) {
        let n = Navdata::fill(&mut Gen(seed));
        let mut out = [0; NAVDATA_MAX_SIZE];
        let len = encode(&n, &mut out).unwrap();
        prop_assert_eq!(len, encoded_len(&n));
        let back = decode(&out[..len]).unwrap();
        prop_assert_eq!(back, n.normalised());
        // The counters are decode's, whatever the input held.
        prop_assert_eq!(back.option_count, n.present_options());
        prop_assert_eq!(back.skipped_options, 0);
        prop_assert_eq!(back.checksum, checksum(&out[..len - 8]));
    }

    #[test]
    fn non_finite_floats_round_trip_bit_for_bit(bits in any::<u32>(), wide in any::<u64>()) {
        let n = Navdata {
            demo: Some(Demo { theta_mdeg: f32::from_bits(bits), ..Demo::default() }),
            gps: Some(Gps::Fw248(GpsFix { latitude_deg: f64::from_bits(wide), ..GpsFix::default() })),
            ..Navdata::default()
        };
        let mut out = [0; NAVDATA_MAX_SIZE];
        let len = encode(&n, &mut out).unwrap();
        let back = decode(&out[..len]).unwrap();
        prop_assert_eq!(back.demo.unwrap().theta_mdeg.to_bits(), bits);
        prop_assert_eq!(back.gps.unwrap().fix().latitude_deg.to_bits(), wide);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
        decode_is_total(&bytes);
        let _ = options(&bytes).map(Iterator::count);
    }

    #[test]
    fn random_bytes_behind_a_valid_header_never_panic(
        body in proptest::collection::vec(any::<u8>(), 0..600),
        fix in any::<bool>(),
    ) {
        let mut p = BOOTSTRAP[..16].to_vec();
        p.extend_from_slice(&body);
        if fix && p.len() >= 24 {
            fix_checksum(&mut p);
        }
        decode_is_total(&p);
    }

    #[test]
    fn single_byte_mutations_are_caught(which in 0..5_usize, at in any::<prop::sample::Index>(), value in any::<u8>()) {
        let original = ALL[which].1;
        let mut p = original.to_vec();
        let at = at.index(p.len());
        p[at] = value;
        let result = decode(&p);
        if value == original[at] {
            prop_assert!(result.is_ok());
        } else {
            prop_assert!(result.is_err());
        }
    }

    #[test]
    fn mutations_with_a_recomputed_checksum_never_panic(
        which in 0..5_usize,
        edits in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        let mut p = ALL[which].1.to_vec();
        let body = p.len() - 8;
        for (at, value) in edits {
            p[at.index(body)] = value;
        }
        fix_checksum(&mut p);
        decode_is_total(&p);
        let _ = options(&p).map(Iterator::count);
    }
}
