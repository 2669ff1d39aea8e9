//! Statusword decoding by the masks of `docs/protocols/cia402.md` §1.2, the controlword commands of
//! 4.1, the modes of 4.3 and the objects and mapping entries of 4.4 and 4.5.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use proptest::prelude::*;
use tandem_cia402::{Command, Controlword, DriveState, ModeOfOperation, Statusword, objects};

/// The spec's table (4.2): state, mask, value.
const PATTERNS: [(DriveState, u16, u16); 8] = [
    (DriveState::NotReadyToSwitchOn, 0x004F, 0x0000),
    (DriveState::SwitchOnDisabled, 0x004F, 0x0040),
    (DriveState::ReadyToSwitchOn, 0x006F, 0x0021),
    (DriveState::SwitchedOn, 0x006F, 0x0023),
    (DriveState::OperationEnabled, 0x006F, 0x0027),
    (DriveState::QuickStopActive, 0x006F, 0x0007),
    (DriveState::FaultReactionActive, 0x004F, 0x000F),
    (DriveState::Fault, 0x004F, 0x0008),
];

#[test]
fn canonical_patterns_decode() {
    for (state, mask, value) in PATTERNS {
        assert_eq!(state.statusword_bits(), value, "{state:?}");
        assert_eq!(state.mask(), mask, "{state:?}");
        assert_eq!(DriveState::from_statusword(value), Some(state));
        assert_eq!(Statusword(value).state(), Some(state));
    }
}

#[test]
fn typical_drive_statuswords_decode() {
    // Values real drives report, with voltage enabled, remote, target reached set.
    for (word, state) in [
        (0x0250, DriveState::SwitchOnDisabled),
        (0x0231, DriveState::ReadyToSwitchOn),
        (0x0233, DriveState::SwitchedOn),
        (0x1637, DriveState::OperationEnabled),
        (0x0617, DriveState::QuickStopActive),
        (0x0218, DriveState::Fault),
        (0x021F, DriveState::FaultReactionActive),
    ] {
        assert_eq!(
            DriveState::from_statusword(word),
            Some(state),
            "{word:#06x}"
        );
    }
}

#[test]
fn undefined_patterns_give_none() {
    for word in [
        0x0001, // ready to switch on without bit 5
        0x0002, 0x0004, 0x0003, 0x0041, // switch on disabled with ready to switch on
        0x0048, // fault with switch on disabled
        0x0061, 0x0067, 0x0025, 0x002B, 0x0009, 0x000E,
    ] {
        assert_eq!(DriveState::from_statusword(word), None, "{word:#06x}");
        assert_eq!(Statusword(word).state(), None);
    }
}

#[test]
fn every_word_decodes_by_the_masks() {
    // Exhaustive: a word decodes to a state exactly when it matches that state's row, and no
    // word matches two rows.
    let mut defined = 0u32;
    for word in 0..=u16::MAX {
        let matching: Vec<DriveState> = PATTERNS
            .iter()
            .filter(|(_, mask, value)| word & mask == *value)
            .map(|(state, _, _)| *state)
            .collect();
        assert!(matching.len() <= 1, "{word:#06x} matches {matching:?}");
        assert_eq!(DriveState::from_statusword(word), matching.first().copied());
        defined += u32::from(!matching.is_empty());
    }
    // Per 128 patterns of bits 0-6, with bit 4 free: 4 states x 4 (bits 4, 5 free) + 4 states
    // x 2 (bit 4 free) = 24; times 512 for bits 7-15.
    assert_eq!(defined, 24 * 512);
}

fn dont_care_case() -> impl Strategy<Value = (usize, u16)> {
    (0..PATTERNS.len(), any::<u16>())
}

proptest! {
    #![proptest_config(ProptestConfig { rng_seed: proptest::test_runner::RngSeed::Fixed(402), ..ProptestConfig::default() })]

    #[test]
    fn dont_care_bits_do_not_change_the_state((index, noise) in dont_care_case()) {
        let (state, mask, value) = PATTERNS[index];
        let word = value | (noise & !mask);
        prop_assert_eq!(DriveState::from_statusword(word), Some(state));
        prop_assert_eq!(Statusword(word).fault(), state.is_fault());
    }

    #[test]
    fn mapping_entries_round_trip(index in any::<u16>(), sub in any::<u8>(), bits in any::<u8>()) {
        let entry = objects::mapping_entry(index, sub, bits);
        prop_assert_eq!(objects::decode_mapping_entry(entry), (index, sub, bits));
        prop_assert_eq!(entry, (u32::from(index) << 16) | (u32::from(sub) << 8) | u32::from(bits));
    }

    #[test]
    fn modes_round_trip(raw in any::<i8>()) {
        prop_assert_eq!(ModeOfOperation::from_raw(raw).raw(), raw);
        prop_assert_eq!(i8::from(ModeOfOperation::from(raw)), raw);
    }
}

#[test]
fn statusword_accessors_read_their_bit() {
    type Accessor = fn(Statusword) -> bool;
    let accessors: [(u8, Accessor); 13] = [
        (0, Statusword::ready_to_switch_on),
        (1, Statusword::switched_on),
        (2, Statusword::operation_enabled),
        (3, Statusword::fault),
        (4, Statusword::voltage_enabled),
        (5, Statusword::quick_stop_inactive),
        (6, Statusword::switch_on_disabled),
        (7, Statusword::warning),
        (9, Statusword::remote),
        (10, Statusword::target_reached),
        (11, Statusword::internal_limit),
        (12, Statusword::following),
        (13, Statusword::following_error),
    ];
    for (bit, accessor) in accessors {
        for other in 0..16u8 {
            assert_eq!(
                accessor(Statusword(1 << other)),
                other == bit,
                "accessor of bit {bit} on bit {other}"
            );
        }
    }
    assert_eq!(Statusword::VOLTAGE_ENABLED_BIT, 0x0010);
    assert_eq!(Statusword::QUICK_STOP_BIT, 0x0020);
    assert_eq!(Statusword::REMOTE_BIT, 0x0200);
    assert_eq!(Statusword::from(0x1234).bits(), 0x1234);
}

#[test]
fn controlword_constants_are_the_spec_values() {
    assert_eq!(Controlword::SHUTDOWN.bits(), 0x0006);
    assert_eq!(Controlword::SWITCH_ON.bits(), 0x0007);
    assert_eq!(Controlword::ENABLE_OPERATION.bits(), 0x000F);
    assert_eq!(Controlword::DISABLE_VOLTAGE.bits(), 0x0000);
    assert_eq!(Controlword::QUICK_STOP.bits(), 0x0002);
    assert_eq!(Controlword::FAULT_RESET.bits(), 0x0080);
    assert_eq!(Controlword::DISABLE_OPERATION.bits(), 0x0007);
    assert_eq!(Controlword::HALT_BIT, 0x0100);
    assert_eq!(Controlword::from(0x0080), Controlword::FAULT_RESET);
}

#[test]
fn controlword_accessors() {
    let word = Controlword(0x010F | 0x0080);
    assert!(word.switch_on() && word.enable_voltage() && word.enable_operation());
    assert!(word.fault_reset() && word.halt());
    assert!(!word.quick_stop_requested());
    assert!(Controlword::QUICK_STOP.quick_stop_requested());
    assert!(!Controlword::QUICK_STOP.fault_reset());
    assert!(!Controlword::SHUTDOWN.switch_on());
}

#[test]
fn controlword_commands() {
    for (word, command) in [
        (0x0000, Command::DisableVoltage),
        (0x000D, Command::DisableVoltage),
        (0x0002, Command::QuickStop),
        (0x000B, Command::QuickStop),
        (0x0006, Command::Shutdown),
        (0x000E, Command::Shutdown),
        (0x0007, Command::SwitchOn),
        (0x000F, Command::EnableOperation),
        (0x010F, Command::EnableOperation),
        (0x0080, Command::FaultReset),
        (0x008F, Command::FaultReset),
    ] {
        assert_eq!(Controlword(word).command(), command, "{word:#06x}");
    }
}

#[test]
fn state_names() {
    assert_eq!(DriveState::OperationEnabled.as_str(), "operation enabled");
    assert_eq!(DriveState::Fault.to_string(), "fault");
    let faults: Vec<DriveState> = DriveState::ALL
        .into_iter()
        .filter(|s| s.is_fault())
        .collect();
    assert_eq!(faults, [DriveState::FaultReactionActive, DriveState::Fault]);
    let names: std::collections::BTreeSet<&str> =
        DriveState::ALL.iter().map(|s| s.as_str()).collect();
    assert_eq!(names.len(), 8);
}

#[test]
fn modes_of_operation() {
    for (raw, mode) in [
        (1, ModeOfOperation::ProfilePosition),
        (2, ModeOfOperation::Velocity),
        (3, ModeOfOperation::ProfileVelocity),
        (4, ModeOfOperation::ProfileTorque),
        (6, ModeOfOperation::Homing),
        (7, ModeOfOperation::InterpolatedPosition),
        (8, ModeOfOperation::CyclicSynchronousPosition),
        (9, ModeOfOperation::CyclicSynchronousVelocity),
        (10, ModeOfOperation::CyclicSynchronousTorque),
        (0, ModeOfOperation::Other(0)),
        (5, ModeOfOperation::Other(5)),
        (11, ModeOfOperation::Other(11)),
        (-1, ModeOfOperation::Other(-1)),
    ] {
        assert_eq!(ModeOfOperation::from_raw(raw), mode);
        assert_eq!(mode.raw(), raw);
    }
    assert_eq!(
        ModeOfOperation::default(),
        ModeOfOperation::CyclicSynchronousVelocity
    );
}

#[test]
fn object_indices() {
    use objects::*;
    let expected: [(u16, u16); 24] = [
        (DEVICE_TYPE, 0x1000),
        (ERROR_REGISTER, 0x1001),
        (IDENTITY, 0x1018),
        (SM2_ASSIGN, 0x1C12),
        (SM3_ASSIGN, 0x1C13),
        (RXPDO1_MAPPING, 0x1600),
        (TXPDO1_MAPPING, 0x1A00),
        (RPDO1_COMM, 0x1400),
        (TPDO1_COMM, 0x1800),
        (HEARTBEAT_PRODUCER, 0x1017),
        (ERROR_CODE, 0x603F),
        (CONTROLWORD, 0x6040),
        (STATUSWORD, 0x6041),
        (QUICK_STOP_OPTION, 0x605A),
        (MODES_OF_OPERATION, 0x6060),
        (MODES_OF_OPERATION_DISPLAY, 0x6061),
        (POSITION_ACTUAL, 0x6064),
        (VELOCITY_ACTUAL, 0x606C),
        (TARGET_TORQUE, 0x6071),
        (TORQUE_ACTUAL, 0x6077),
        (TARGET_POSITION, 0x607A),
        (QUICK_STOP_DECELERATION, 0x6085),
        (TARGET_VELOCITY, 0x60FF),
        (SUPPORTED_DRIVE_MODES, 0x6502),
    ];
    for (got, want) in expected {
        assert_eq!(got, want);
    }
    assert_eq!(DEVICE_PROFILE_402, 0x0192);
}

#[test]
fn spec_mapping_entries() {
    use objects::{decode_mapping_entry, mapping_entry};
    for (index, sub, bits, entry) in [
        (0x6040, 0, 16, 0x6040_0010u32),
        (0x60FF, 0, 32, 0x60FF_0020),
        (0x6041, 0, 16, 0x6041_0010),
        (0x6064, 0, 32, 0x6064_0020),
        (0x606C, 0, 32, 0x606C_0020),
        (0x6060, 0, 8, 0x6060_0008),
        (0x603F, 0, 16, 0x603F_0010),
        (0x1018, 4, 32, 0x1018_0420),
    ] {
        assert_eq!(mapping_entry(index, sub, bits), entry);
        assert_eq!(decode_mapping_entry(entry), (index, sub, bits));
    }
    // A const fn: usable in constants.
    const ENTRY: u32 = mapping_entry(0x60FF, 0, 32);
    assert_eq!(ENTRY, 0x60FF_0020);
}
