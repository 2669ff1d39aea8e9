//! The CSV process data of `docs/protocols/cia402.md` §1.5: golden bytes, round trips, short buffers,
//! the mapping entries, and the unit scaling.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::f64::consts::TAU;

use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use tandem_cia402::{CsvRxPdo, CsvTxPdo, PdoError, Scaling};
use tandem_hal::{Error as _, ErrorKind};

#[test]
fn rx_golden_bytes() {
    let pdo = CsvRxPdo {
        controlword: 0x000F,
        target_velocity: 0x1234_5678,
    };
    let mut out = [0u8; CsvRxPdo::LEN];
    pdo.encode(&mut out).unwrap();
    assert_eq!(out, [0x0F, 0x00, 0x78, 0x56, 0x34, 0x12]);
    assert_eq!(CsvRxPdo::decode(&out).unwrap(), pdo);

    let pdo = CsvRxPdo {
        controlword: 0x0080,
        target_velocity: -2,
    };
    pdo.encode(&mut out).unwrap();
    assert_eq!(out, [0x80, 0x00, 0xFE, 0xFF, 0xFF, 0xFF]);
}

#[test]
fn tx_golden_bytes() {
    let pdo = CsvTxPdo {
        statusword: 0x1637,
        position_actual: -1_000_000, // 0xFFF0BDC0
        velocity_actual: 0x0102_0304,
    };
    let mut out = [0u8; CsvTxPdo::LEN];
    pdo.encode(&mut out).unwrap();
    assert_eq!(
        out,
        [0x37, 0x16, 0xC0, 0xBD, 0xF0, 0xFF, 0x04, 0x03, 0x02, 0x01]
    );
    assert_eq!(CsvTxPdo::decode(&out).unwrap(), pdo);
}

#[test]
fn lengths_and_mappings() {
    assert_eq!(CsvRxPdo::LEN, 6);
    assert_eq!(CsvTxPdo::LEN, 10);
    assert_eq!(CsvRxPdo::MAPPING, [0x6040_0010, 0x60FF_0020]);
    assert_eq!(CsvTxPdo::MAPPING, [0x6041_0010, 0x6064_0020, 0x606C_0020]);
    // The mapped bit lengths add up to the encoded length.
    let bits = |mapping: &[u32]| -> usize { mapping.iter().map(|e| (e & 0xFF) as usize).sum() };
    assert_eq!(bits(&CsvRxPdo::MAPPING), 8 * CsvRxPdo::LEN);
    assert_eq!(bits(&CsvTxPdo::MAPPING), 8 * CsvTxPdo::LEN);
}

#[test]
fn short_buffers_are_rejected() {
    let full = [0xAAu8; 16];
    for len in 0..CsvRxPdo::LEN {
        let error = CsvRxPdo::decode(&full[..len]).unwrap_err();
        assert_eq!(error, PdoError::TooShort { needed: 6, len });
        let mut out = [0x55u8; 16];
        let error = CsvRxPdo::default().encode(&mut out[..len]).unwrap_err();
        assert_eq!(error, PdoError::TooShort { needed: 6, len });
        assert!(
            out.iter().all(|&b| b == 0x55),
            "a failed encode writes nothing"
        );
    }
    for len in 0..CsvTxPdo::LEN {
        let error = CsvTxPdo::decode(&full[..len]).unwrap_err();
        assert_eq!(error, PdoError::TooShort { needed: 10, len });
        let mut out = [0x55u8; 16];
        let error = CsvTxPdo::default().encode(&mut out[..len]).unwrap_err();
        assert_eq!(error, PdoError::TooShort { needed: 10, len });
        assert!(out.iter().all(|&b| b == 0x55));
    }
    let error = PdoError::TooShort { needed: 10, len: 8 };
    assert_eq!(error.kind(), ErrorKind::Protocol);
    assert_eq!(
        error.to_string(),
        "the pdo needs 10 bytes, the buffer has 8"
    );
}

#[test]
fn longer_buffers_use_the_head_only() {
    let pdo = CsvRxPdo {
        controlword: 0x0006,
        target_velocity: 100,
    };
    let mut out = [0xEEu8; 8]; // a CAN frame of 8 bytes
    pdo.encode(&mut out).unwrap();
    assert_eq!(out[6..], [0xEE, 0xEE]);
    assert_eq!(CsvRxPdo::decode(&out).unwrap(), pdo);
    let mut out = [0xEEu8; 12];
    let pdo = CsvTxPdo {
        statusword: 0x0231,
        position_actual: 7,
        velocity_actual: -7,
    };
    pdo.encode(&mut out).unwrap();
    assert_eq!(out[10..], [0xEE, 0xEE]);
    assert_eq!(CsvTxPdo::decode(&out).unwrap(), pdo);
}

#[test]
fn scaling() {
    let scaling = Scaling {
        counts_per_wheel_rev: 4096.0 * 50.0,
    };
    assert_eq!(Scaling::from_gear(4096.0, 50.0), scaling);
    assert_eq!(scaling.rad_s_to_counts(TAU), 204_800);
    assert_eq!(scaling.rad_s_to_counts(-TAU / 2.0), -102_400);
    assert_eq!(scaling.rad_s_to_counts(0.0), 0);
    // Rounded to the nearest increment: 0.6 and 0.4 increments/s.
    assert_eq!(scaling.rad_s_to_counts(0.6 * TAU / 204_800.0), 1);
    assert_eq!(scaling.rad_s_to_counts(0.4 * TAU / 204_800.0), 0);
    // Saturating, NaN to 0.
    assert_eq!(scaling.rad_s_to_counts(1e12), i32::MAX);
    assert_eq!(scaling.rad_s_to_counts(-1e12), i32::MIN);
    assert_eq!(scaling.rad_s_to_counts(f64::INFINITY), i32::MAX);
    assert_eq!(scaling.rad_s_to_counts(f64::NEG_INFINITY), i32::MIN);
    assert_eq!(scaling.rad_s_to_counts(f64::NAN), 0);
    assert!((scaling.counts_to_rad(204_800) - TAU).abs() < 1e-12);
    assert!((scaling.counts_to_rad(-102_400) + TAU / 2.0).abs() < 1e-12);
    // Past the i32 wrap, as an unwrapped i64.
    let far = i64::from(i32::MAX) + 204_800;
    assert!(
        (scaling.counts_to_rad(far) - scaling.counts_to_rad(i64::from(i32::MAX)) - TAU).abs()
            < 1e-6
    );
    assert!((scaling.counts_s_to_rad_s(-204_800) + TAU).abs() < 1e-12);
}

fn rx() -> impl Strategy<Value = CsvRxPdo> {
    (any::<u16>(), any::<i32>()).prop_map(|(controlword, target_velocity)| CsvRxPdo {
        controlword,
        target_velocity,
    })
}

fn tx() -> impl Strategy<Value = CsvTxPdo> {
    (any::<u16>(), any::<i32>(), any::<i32>()).prop_map(
        |(statusword, position_actual, velocity_actual)| CsvTxPdo {
            statusword,
            position_actual,
            velocity_actual,
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 512,
        rng_seed: RngSeed::Fixed(0x60FF),
        ..ProptestConfig::default()
    })]

    #[test]
    fn rx_round_trips(pdo in rx()) {
        let mut out = [0u8; CsvRxPdo::LEN];
        pdo.encode(&mut out).unwrap();
        prop_assert_eq!(CsvRxPdo::decode(&out).unwrap(), pdo);
        prop_assert_eq!(&out[..2], &pdo.controlword.to_le_bytes());
        prop_assert_eq!(&out[2..], &pdo.target_velocity.to_le_bytes());
    }

    #[test]
    fn tx_round_trips(pdo in tx()) {
        let mut out = [0u8; CsvTxPdo::LEN];
        pdo.encode(&mut out).unwrap();
        prop_assert_eq!(CsvTxPdo::decode(&out).unwrap(), pdo);
        prop_assert_eq!(&out[2..6], &pdo.position_actual.to_le_bytes());
        prop_assert_eq!(&out[6..], &pdo.velocity_actual.to_le_bytes());
    }

    #[test]
    fn decode_then_encode_is_the_identity(bytes in any::<[u8; 10]>()) {
        let mut out = [0u8; 10];
        CsvTxPdo::decode(&bytes).unwrap().encode(&mut out).unwrap();
        prop_assert_eq!(out, bytes);
        let mut out = [0u8; 6];
        CsvRxPdo::decode(&bytes).unwrap().encode(&mut out).unwrap();
        prop_assert_eq!(&out[..], &bytes[..6]);
    }

    #[test]
    fn velocity_scaling_round_trips(counts in any::<i32>(), cpr in 1.0f64..1e7) {
        let scaling = Scaling { counts_per_wheel_rev: cpr };
        prop_assert_eq!(scaling.rad_s_to_counts(scaling.counts_s_to_rad_s(counts)), counts);
    }
}
