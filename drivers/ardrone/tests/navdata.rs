//! The navdata codec against the spec's fixtures (ardrone.md 3, 5.2).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use tandem_ardrone::navdata::{ControlState, decode, encode};

macro_rules! fixture {
    ($name:literal) => {
        include_bytes!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../../shared/fixtures/ardrone/",
            $name
        ))
    };
}

#[test]
fn head_fixture_decodes() {
    let n = decode(fixture!("node-ar-drone_navdata.bin")).unwrap();
    assert_eq!(n.checksum, 46179);
    assert_eq!(n.demo.unwrap().control_state, ControlState::Landed);
    let mut out = [0_u8; 4096];
    let len = encode(&n, &mut out).unwrap();
    assert_eq!(decode(&out[..len]).unwrap(), n.normalised());
}
