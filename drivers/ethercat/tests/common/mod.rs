//! What the driver's integration tests share: the generous test configuration and the checks
//! that the base and the emulated wheels follow a commanded twist.
#![allow(dead_code, clippy::unwrap_used, clippy::panic)]

use tandem_ethercat::EthercatBaseConfig;
use tandem_ethercat_emulator::EmulatedChain;
use tandem_hal::{BaseState, Twist2};

/// The default configuration on `interface`, with timeouts generous enough for the shared,
/// stalling test machines (a reply later than the PDU timeout is fatal to ethercrab's raw-socket
/// task) and a short DC start-up.
pub fn test_config(interface: &str, pdu_timeout: f64) -> EthercatBaseConfig {
    let mut config = EthercatBaseConfig::default();
    config.interface = interface.to_string();
    config.pdu_timeout = pdu_timeout;
    config.state_timeout = 10.0;
    config.mailbox_timeout = 2.0;
    config.dc_sync_iterations = 50;
    config
}

/// The measured twist is the commanded one (the ramp and the drives' acceleration are done).
pub fn assert_twist_reached(state: &BaseState, twist: Twist2) {
    let t = state.twist;
    assert!((t.vx - twist.vx).abs() < 2e-3, "{twist:?} -> {t:?}");
    assert!((t.vy - twist.vy).abs() < 2e-3, "{twist:?} -> {t:?}");
    assert!((t.wz - twist.wz).abs() < 5e-3, "{twist:?} -> {t:?}");
}

/// Every emulated drive turns at the target velocity it was sent.
pub fn assert_wheels_follow(chain: &EmulatedChain) {
    for i in 0..chain.len() {
        let d = chain.drive(i).unwrap();
        assert!(
            (d.velocity() - f64::from(d.target_velocity())).abs() < 1.0,
            "drive {i}: {} vs {}",
            d.velocity(),
            d.target_velocity()
        );
    }
}
