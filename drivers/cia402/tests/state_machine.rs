//! The drive side: every transition of `docs/protocols/cia402.md` §1.2 on `DriveStateMachine`, the
//! fault path, the statusword and the error code.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::collections::BTreeSet;

use tandem_cia402::{DriveState, DriveStateMachine, Statusword};

use DriveState::{
    Fault, FaultReactionActive, NotReadyToSwitchOn, OperationEnabled, QuickStopActive,
    ReadyToSwitchOn, SwitchOnDisabled, SwitchedOn,
};

/// The canonical words of the command table (4.1).
const DISABLE_VOLTAGE: u16 = 0x0000;
const QUICK_STOP: u16 = 0x0002;
const SHUTDOWN: u16 = 0x0006;
const SWITCH_ON: u16 = 0x0007;
const ENABLE_OPERATION: u16 = 0x000F;
const FAULT_RESET: u16 = 0x0080;

/// Other words the table reads as the same command: its `x` bits (bits 7, 3, 2, 1, 0 columns).
fn equivalents(word: u16) -> &'static [u16] {
    match word {
        DISABLE_VOLTAGE => &[0x0000, 0x0001, 0x0004, 0x0005, 0x0008, 0x000C, 0x000D],
        QUICK_STOP => &[0x0002, 0x0003, 0x000A, 0x000B],
        SHUTDOWN => &[0x0006, 0x000E],
        SWITCH_ON => &[0x0007],
        ENABLE_OPERATION => &[0x000F],
        FAULT_RESET => &[0x0080, 0x0086, 0x0087, 0x008F, 0x0082],
        _ => unreachable!(),
    }
}

/// Bits no transition looks at: operation-mode specific 4-6 and 9, halt 8, reserved 10,
/// manufacturer 11-15.
const DONT_CARE: [u16; 5] = [0x0000, 0x0070, 0x0100, 0x0200, 0xFF70];

/// (from, controlword, to, the spec's transition number or None when the command is not one of
/// that state's: the state must not change).
const TABLE: &[(DriveState, u16, DriveState, Option<u8>)] = &[
    (
        NotReadyToSwitchOn,
        DISABLE_VOLTAGE,
        SwitchOnDisabled,
        Some(1),
    ),
    (NotReadyToSwitchOn, QUICK_STOP, SwitchOnDisabled, Some(1)),
    (NotReadyToSwitchOn, SHUTDOWN, SwitchOnDisabled, Some(1)),
    (NotReadyToSwitchOn, SWITCH_ON, SwitchOnDisabled, Some(1)),
    (
        NotReadyToSwitchOn,
        ENABLE_OPERATION,
        SwitchOnDisabled,
        Some(1),
    ),
    (NotReadyToSwitchOn, FAULT_RESET, SwitchOnDisabled, Some(1)),
    (SwitchOnDisabled, DISABLE_VOLTAGE, SwitchOnDisabled, None),
    (SwitchOnDisabled, QUICK_STOP, SwitchOnDisabled, None),
    (SwitchOnDisabled, SHUTDOWN, ReadyToSwitchOn, Some(2)),
    (SwitchOnDisabled, SWITCH_ON, SwitchOnDisabled, None),
    (SwitchOnDisabled, ENABLE_OPERATION, SwitchOnDisabled, None),
    (SwitchOnDisabled, FAULT_RESET, SwitchOnDisabled, None),
    (ReadyToSwitchOn, DISABLE_VOLTAGE, SwitchOnDisabled, Some(7)),
    (ReadyToSwitchOn, QUICK_STOP, SwitchOnDisabled, Some(7)),
    (ReadyToSwitchOn, SHUTDOWN, ReadyToSwitchOn, None),
    (ReadyToSwitchOn, SWITCH_ON, SwitchedOn, Some(3)),
    (ReadyToSwitchOn, ENABLE_OPERATION, OperationEnabled, Some(3)), // 3 + 4
    (ReadyToSwitchOn, FAULT_RESET, ReadyToSwitchOn, None),
    (SwitchedOn, DISABLE_VOLTAGE, SwitchOnDisabled, Some(10)),
    (SwitchedOn, QUICK_STOP, SwitchOnDisabled, Some(10)),
    (SwitchedOn, SHUTDOWN, ReadyToSwitchOn, Some(6)),
    (SwitchedOn, SWITCH_ON, SwitchedOn, None),
    (SwitchedOn, ENABLE_OPERATION, OperationEnabled, Some(4)),
    (SwitchedOn, FAULT_RESET, SwitchedOn, None),
    (OperationEnabled, DISABLE_VOLTAGE, SwitchOnDisabled, Some(9)),
    (OperationEnabled, QUICK_STOP, QuickStopActive, Some(11)),
    (OperationEnabled, SHUTDOWN, ReadyToSwitchOn, Some(8)),
    (OperationEnabled, SWITCH_ON, SwitchedOn, Some(5)),
    (OperationEnabled, ENABLE_OPERATION, OperationEnabled, None),
    (OperationEnabled, FAULT_RESET, OperationEnabled, None),
    (QuickStopActive, DISABLE_VOLTAGE, SwitchOnDisabled, Some(12)),
    (QuickStopActive, QUICK_STOP, QuickStopActive, None),
    (QuickStopActive, SHUTDOWN, QuickStopActive, None),
    (QuickStopActive, SWITCH_ON, QuickStopActive, None),
    (
        QuickStopActive,
        ENABLE_OPERATION,
        OperationEnabled,
        Some(16),
    ),
    (QuickStopActive, FAULT_RESET, QuickStopActive, None),
    (FaultReactionActive, DISABLE_VOLTAGE, Fault, Some(14)),
    (FaultReactionActive, QUICK_STOP, Fault, Some(14)),
    (FaultReactionActive, SHUTDOWN, Fault, Some(14)),
    (FaultReactionActive, SWITCH_ON, Fault, Some(14)),
    (FaultReactionActive, ENABLE_OPERATION, Fault, Some(14)),
    (FaultReactionActive, FAULT_RESET, Fault, Some(14)),
    (Fault, DISABLE_VOLTAGE, Fault, None),
    (Fault, QUICK_STOP, Fault, None),
    (Fault, SHUTDOWN, Fault, None),
    (Fault, SWITCH_ON, Fault, None),
    (Fault, ENABLE_OPERATION, Fault, None),
    (Fault, FAULT_RESET, SwitchOnDisabled, Some(15)), // a rising edge: in_state saw bit 7 clear
];

#[test]
fn every_transition_of_the_table() {
    for &(from, word, to, number) in TABLE {
        for &equivalent in equivalents(word) {
            for extra in DONT_CARE {
                let controlword = equivalent | extra;
                let mut drive = DriveStateMachine::in_state(from);
                assert_eq!(drive.state(), from);
                let got = drive.apply(controlword);
                assert_eq!(
                    got, to,
                    "{from:?} on {controlword:#06x} (transition {number:?}) went to {got:?}"
                );
                assert_eq!(drive.state(), to);
            }
        }
    }
}

#[test]
fn the_table_is_complete() {
    // Every state meets every command once, and every transition 1-16 but 13 (a fault, not a
    // controlword; see `fault_path_from_every_state`) appears.
    let pairs: BTreeSet<(u8, u16)> = TABLE
        .iter()
        .map(|&(from, word, _, _)| {
            (
                DriveState::ALL.iter().position(|&s| s == from).unwrap() as u8,
                word,
            )
        })
        .collect();
    assert_eq!(pairs.len(), 8 * 6);
    assert_eq!(TABLE.len(), 8 * 6);
    let numbers: BTreeSet<u8> = TABLE.iter().filter_map(|row| row.3).collect();
    let expected: BTreeSet<u8> = (1..=16).filter(|&n| n != 13).collect();
    assert_eq!(numbers, expected);
}

#[test]
fn a_new_drive_boots_into_switch_on_disabled() {
    let mut drive = DriveStateMachine::new();
    assert_eq!(drive.state(), NotReadyToSwitchOn);
    assert_eq!(
        DriveState::from_statusword(drive.statusword()),
        Some(NotReadyToSwitchOn)
    );
    // Transition 1 is automatic: even a shutdown on the first step only boots the drive.
    assert_eq!(drive.apply(SHUTDOWN), SwitchOnDisabled);
    assert_eq!(drive.apply(SHUTDOWN), ReadyToSwitchOn);
    assert_eq!(DriveStateMachine::default().state(), NotReadyToSwitchOn);
}

#[test]
fn the_spec_enable_sequence() {
    let mut drive = DriveStateMachine::new();
    let mut states = Vec::new();
    for word in [DISABLE_VOLTAGE, SHUTDOWN, SWITCH_ON, ENABLE_OPERATION] {
        states.push(drive.apply(word));
    }
    assert_eq!(
        states,
        [
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled
        ]
    );
    assert!(drive.operation_enabled());
    assert!(!drive.quick_stop_active());
}

#[test]
fn fault_path_from_every_state() {
    for from in DriveState::ALL {
        if from.is_fault() {
            continue;
        }
        let mut drive = DriveStateMachine::in_state(from);
        assert_eq!(drive.error_code(), 0);
        drive.inject_fault(0x2310);
        assert_eq!(drive.state(), FaultReactionActive, "13 from {from:?}");
        assert_eq!(drive.error_code(), 0x2310);
        assert_eq!(
            DriveState::from_statusword(drive.statusword()),
            Some(FaultReactionActive)
        );
        // 14 whatever the controlword, even a fault reset edge that arrives too early.
        assert_eq!(drive.apply(FAULT_RESET), Fault);
        assert_eq!(DriveState::from_statusword(drive.statusword()), Some(Fault));
        // Bit 7 was already high: holding it is no rising edge.
        assert_eq!(drive.apply(FAULT_RESET), Fault);
        assert_eq!(drive.apply(ENABLE_OPERATION), Fault);
        assert_eq!(drive.error_code(), 0x2310);
        // 15 on the rising edge.
        assert_eq!(drive.apply(FAULT_RESET), SwitchOnDisabled);
        assert_eq!(drive.error_code(), 0);
    }
}

#[test]
fn fault_reset_acts_on_the_rising_edge_only() {
    let mut drive = DriveStateMachine::in_state(SwitchedOn);
    // Bit 7 high before the fault appears ...
    assert_eq!(drive.apply(FAULT_RESET), SwitchedOn);
    drive.inject_fault(0x5530);
    assert_eq!(drive.apply(FAULT_RESET), Fault);
    for _ in 0..5 {
        assert_eq!(drive.apply(FAULT_RESET), Fault);
    }
    // ... so it takes a cycle with bit 7 clear, then the edge.
    assert_eq!(drive.apply(SHUTDOWN), Fault);
    assert_eq!(drive.apply(FAULT_RESET | SHUTDOWN), SwitchOnDisabled);
}

#[test]
fn a_second_fault_keeps_the_first_code() {
    let mut drive = DriveStateMachine::in_state(OperationEnabled);
    drive.inject_fault(0x7500);
    drive.inject_fault(0x3210);
    assert_eq!(drive.state(), FaultReactionActive);
    assert_eq!(drive.error_code(), 0x7500);
    drive.apply(DISABLE_VOLTAGE);
    drive.inject_fault(0x3210);
    assert_eq!(drive.state(), Fault);
    assert_eq!(drive.error_code(), 0x7500);
}

#[test]
fn in_state_gives_fault_states_a_code() {
    for state in DriveState::ALL {
        let drive = DriveStateMachine::in_state(state);
        let expected = if state.is_fault() {
            DriveStateMachine::GENERIC_ERROR
        } else {
            0
        };
        assert_eq!(drive.error_code(), expected, "{state:?}");
    }
    assert_eq!(DriveStateMachine::GENERIC_ERROR, 0x1000);
}

#[test]
fn quick_stop_and_return() {
    let mut drive = DriveStateMachine::in_state(OperationEnabled);
    assert_eq!(drive.apply(QUICK_STOP), QuickStopActive);
    assert!(drive.quick_stop_active());
    assert!(!drive.operation_enabled());
    let sw = Statusword(drive.statusword());
    assert!(
        !sw.quick_stop_inactive(),
        "bit 5 clear in quick stop active"
    );
    assert_eq!(drive.apply(QUICK_STOP), QuickStopActive);
    assert_eq!(drive.apply(ENABLE_OPERATION), OperationEnabled); // 16
    assert!(Statusword(drive.statusword()).quick_stop_inactive());
}

#[test]
fn statusword_of_every_state() {
    // (state, the full statusword the drive reports): canonical | bit 4 where the power
    // section has its voltage | remote | following in operation enabled.
    let expected = [
        (NotReadyToSwitchOn, 0x0200),
        (SwitchOnDisabled, 0x0240),
        (ReadyToSwitchOn, 0x0231),
        (SwitchedOn, 0x0233),
        (OperationEnabled, 0x1237),
        (QuickStopActive, 0x0217),
        (FaultReactionActive, 0x020F),
        (Fault, 0x0208),
    ];
    for (state, word) in expected {
        let drive = DriveStateMachine::in_state(state);
        assert_eq!(drive.statusword(), word, "{state:?}");
        assert_eq!(DriveState::from_statusword(word), Some(state));
        let sw = Statusword(word);
        assert!(sw.remote());
        assert_eq!(sw.following(), state == OperationEnabled);
        assert_eq!(sw.fault(), state.is_fault());
        assert!(!sw.warning());
    }
}
