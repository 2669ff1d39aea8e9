//! The master side: `DriveSequencer` against `DriveStateMachine` in a loop, from every state,
//! with faults, quick stops and jumps, and against random statuswords
//! (`docs/protocols/cia402.md` §1.1, §1.2 "Enable sequence").
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use tandem_cia402::{Controlword, DriveSequencer, DriveState, DriveStateMachine, Goal};

/// The only words the sequencer may send: the command table of 4.1.
const SPEC_WORDS: [u16; 6] = [0x0000, 0x0002, 0x0006, 0x0007, 0x000F, 0x0080];

/// The most cycles any start needs: fault reaction active, fault, switch on disabled, ready
/// to switch on, switched on; plus one for a fault reset that must wait for bit 7 to drop.
const BOUND: usize = 6;

/// One cycle: the master reads the drive's statusword and answers; the drive applies the
/// answer. Checks the invariants that hold every cycle.
fn cycle(drive: &mut DriveStateMachine, master: &mut DriveSequencer, sent: &mut Vec<u16>) {
    let statusword = drive.statusword();
    let word = master.next(statusword).bits();
    let seen = DriveState::from_statusword(statusword);
    assert_eq!(master.state(), seen);
    assert!(SPEC_WORDS.contains(&word), "sent {word:#06x}");
    if word == 0x000F {
        assert!(
            matches!(
                seen,
                Some(DriveState::SwitchedOn | DriveState::OperationEnabled)
            ),
            "0x000F sent in {seen:?}"
        );
    }
    drive.apply(word);
    sent.push(word);
}

/// Rising edges of bit 7 in `sent`, counting from a previous word with bit 7 clear.
fn rising_edges(sent: &[u16]) -> usize {
    let mut previous = false;
    let mut edges = 0;
    for word in sent {
        let level = word & 0x0080 != 0;
        edges += usize::from(level && !previous);
        previous = level;
    }
    edges
}

/// Run until the drive is operation enabled (and the master has seen it), at most `bound`
/// cycles; return the words sent.
fn enable(drive: &mut DriveStateMachine, master: &mut DriveSequencer, bound: usize) -> Vec<u16> {
    master.set_goal(Goal::OperationEnabled);
    let mut sent = Vec::new();
    while !(drive.operation_enabled() && master.enabled()) {
        assert!(
            sent.len() < bound,
            "not enabled after {bound} cycles from {:?}: sent {sent:x?}",
            drive.state()
        );
        cycle(drive, master, &mut sent);
    }
    sent
}

#[test]
fn reaches_operation_enabled_from_every_state() {
    // (start, the exact words of the enable sequence (4.2) until the master has seen
    // operation enabled; the last 0x000F is the one it sends on seeing it).
    let expected: [(DriveState, &[u16]); 8] = [
        (
            DriveState::NotReadyToSwitchOn,
            &[0x00, 0x06, 0x07, 0x0F, 0x0F],
        ),
        (DriveState::SwitchOnDisabled, &[0x06, 0x07, 0x0F, 0x0F]),
        (DriveState::ReadyToSwitchOn, &[0x07, 0x0F, 0x0F]),
        (DriveState::SwitchedOn, &[0x0F, 0x0F]),
        (DriveState::OperationEnabled, &[0x0F]),
        (DriveState::QuickStopActive, &[0x00, 0x06, 0x07, 0x0F, 0x0F]),
        (
            DriveState::FaultReactionActive,
            &[0x00, 0x80, 0x06, 0x07, 0x0F, 0x0F],
        ),
        (DriveState::Fault, &[0x80, 0x06, 0x07, 0x0F, 0x0F]),
    ];
    for (start, words) in expected {
        let mut drive = DriveStateMachine::in_state(start);
        let mut master = DriveSequencer::new();
        let sent = enable(&mut drive, &mut master, BOUND);
        assert_eq!(sent, words, "from {start:?}");
        assert_eq!(master.fault_resets(), u32::from(start.is_fault()));
        assert_eq!(rising_edges(&sent), usize::from(start.is_fault()));
        assert_eq!(drive.error_code(), 0);
        assert!(master.at_goal());
    }
}

#[test]
fn a_new_sequencer_is_switched_off() {
    let master = DriveSequencer::new();
    assert_eq!(master.goal(), Goal::SwitchedOff);
    assert_eq!(master.state(), None);
    assert!(!master.enabled());
    assert_eq!(master.fault_resets(), 0);
    assert_eq!(master.last_controlword(), Controlword::DISABLE_VOLTAGE);
    assert_eq!(Goal::default(), Goal::SwitchedOff);
}

#[test]
fn a_fault_reset_is_a_rising_edge() {
    let fault = DriveState::Fault.statusword_bits();
    let mut master = DriveSequencer::new();
    master.set_goal(Goal::OperationEnabled);
    // A fault that stays: reset, drop bit 7, reset again ...
    let words: Vec<u16> = (0..6).map(|_| master.next(fault).bits()).collect();
    assert_eq!(words, [0x80, 0x00, 0x80, 0x00, 0x80, 0x00]);
    assert_eq!(master.fault_resets(), 3);
    // ... and a fault seen right after a reset word starts with bit 7 clear.
    let mut master = DriveSequencer::new();
    master.set_goal(Goal::OperationEnabled);
    assert_eq!(master.next(fault).bits(), 0x80);
    assert_eq!(master.next(0x0240).bits(), 0x06); // switch on disabled
    assert_eq!(master.next(fault).bits(), 0x80); // last word had bit 7 clear
    assert_eq!(master.fault_resets(), 2);
}

#[test]
fn a_fault_at_every_step_is_recovered() {
    // From every start, run k cycles of the enable sequence (and a few cycles past enabled),
    // then a fault appears; the sequencer resets it once and enables again.
    for start in DriveState::ALL {
        for k in 0..=BOUND + 2 {
            let mut drive = DriveStateMachine::in_state(start);
            let mut master = DriveSequencer::new();
            master.set_goal(Goal::OperationEnabled);
            let mut sent = Vec::new();
            for _ in 0..k {
                cycle(&mut drive, &mut master, &mut sent);
            }
            let resets_before = master.fault_resets();
            let edges_before = rising_edges(&sent);
            drive.inject_fault(0x8611);
            let after = enable(&mut drive, &mut master, BOUND + 1);
            sent.extend_from_slice(&after);
            assert_eq!(
                master.fault_resets(),
                resets_before + 1,
                "start {start:?}, fault after {k} cycles: {sent:x?}"
            );
            assert_eq!(rising_edges(&sent), edges_before + 1);
            assert_eq!(drive.error_code(), 0);
        }
    }
}

#[test]
fn a_fault_while_bit_7_is_high_waits_for_the_edge() {
    // The fault comes back right after the reset (bit 7 still high in the drive): the
    // sequencer drops bit 7 for a cycle and sends a second edge.
    let mut drive = DriveStateMachine::in_state(DriveState::Fault);
    let mut master = DriveSequencer::new();
    master.set_goal(Goal::OperationEnabled);
    let mut sent = Vec::new();
    cycle(&mut drive, &mut master, &mut sent); // 0x80: reset
    assert_eq!(drive.state(), DriveState::SwitchOnDisabled);
    drive.inject_fault(0x4310);
    let after = enable(&mut drive, &mut master, BOUND + 1);
    sent.extend_from_slice(&after);
    assert_eq!(&sent[..3], &[0x80, 0x00, 0x80]);
    assert_eq!(master.fault_resets(), 2);
    assert_eq!(rising_edges(&sent), 2);
}

#[test]
fn a_drive_that_jumps_states_is_followed() {
    // After k cycles the drive is replaced by one in another state (a power cycle, a quick
    // stop or a fault of its own); the sequencer enables it from there.
    for start in DriveState::ALL {
        for jump in DriveState::ALL {
            for k in 0..=BOUND {
                let mut drive = DriveStateMachine::in_state(start);
                let mut master = DriveSequencer::new();
                master.set_goal(Goal::OperationEnabled);
                let mut sent = Vec::new();
                for _ in 0..k {
                    cycle(&mut drive, &mut master, &mut sent);
                }
                let mut drive = DriveStateMachine::in_state(jump);
                enable(&mut drive, &mut master, BOUND + 1);
            }
        }
    }
}

#[test]
fn quick_stop_and_return() {
    let mut drive = DriveStateMachine::new();
    let mut master = DriveSequencer::new();
    enable(&mut drive, &mut master, BOUND);
    master.set_goal(Goal::QuickStop);
    let mut sent = Vec::new();
    for _ in 0..4 {
        cycle(&mut drive, &mut master, &mut sent);
        assert!(drive.quick_stop_active());
    }
    assert_eq!(sent, [0x02, 0x02, 0x02, 0x02]);
    assert!(master.at_goal());
    // Back out through disable voltage (12) and the sequence, never 0x0F in quick stop.
    let back = enable(&mut drive, &mut master, BOUND);
    assert_eq!(back, [0x00, 0x06, 0x07, 0x0F, 0x0F]);
    assert_eq!(master.fault_resets(), 0);
}

#[test]
fn quick_stop_out_of_the_other_states() {
    // Quick stop from ready to switch on and switched on is transitions 7 and 10.
    for start in [DriveState::ReadyToSwitchOn, DriveState::SwitchedOn] {
        let mut drive = DriveStateMachine::in_state(start);
        let mut master = DriveSequencer::new();
        master.set_goal(Goal::QuickStop);
        let mut sent = Vec::new();
        cycle(&mut drive, &mut master, &mut sent);
        assert_eq!(sent, [0x02]);
        assert_eq!(drive.state(), DriveState::SwitchOnDisabled);
    }
}

#[test]
fn disable() {
    // Out of operation enabled: shutdown (8), then disable voltage (7), then it stays.
    let mut drive = DriveStateMachine::new();
    let mut master = DriveSequencer::new();
    enable(&mut drive, &mut master, BOUND);
    master.set_goal(Goal::SwitchedOff);
    let mut sent = Vec::new();
    let mut states = Vec::new();
    for _ in 0..4 {
        cycle(&mut drive, &mut master, &mut sent);
        states.push(drive.state());
    }
    assert_eq!(sent, [0x06, 0x00, 0x00, 0x00]);
    assert_eq!(
        states,
        [
            DriveState::ReadyToSwitchOn,
            DriveState::SwitchOnDisabled,
            DriveState::SwitchOnDisabled,
            DriveState::SwitchOnDisabled
        ]
    );
    assert!(master.at_goal());
}

#[test]
fn disable_from_every_state() {
    for start in DriveState::ALL {
        let mut drive = DriveStateMachine::in_state(start);
        let mut master = DriveSequencer::new();
        let mut sent = Vec::new();
        for _ in 0..3 {
            cycle(&mut drive, &mut master, &mut sent);
        }
        // A fault stays latched: the goal does not reset it.
        let end = if start.is_fault() {
            DriveState::Fault
        } else {
            DriveState::SwitchOnDisabled
        };
        assert_eq!(drive.state(), end, "from {start:?}: {sent:x?}");
        assert!(
            sent.iter().all(|w| [0x00, 0x06].contains(w)),
            "{start:?}: {sent:x?}"
        );
        assert_eq!(master.fault_resets(), 0);
    }
}

#[test]
fn a_one_cycle_late_statusword_still_enables() {
    // The statusword the master reads is the one of the cycle before (a bus with one cycle
    // of latency); the sequence takes longer but converges, with no 0x000F outside switched
    // on or operation enabled as the master saw it.
    for start in DriveState::ALL {
        let mut drive = DriveStateMachine::in_state(start);
        let mut master = DriveSequencer::new();
        master.set_goal(Goal::OperationEnabled);
        let mut late = drive.statusword();
        let mut cycles = 0;
        while !(drive.operation_enabled() && master.enabled()) {
            assert!(cycles < 3 * BOUND, "from {start:?}");
            let word = master.next(late).bits();
            assert!(SPEC_WORDS.contains(&word));
            late = drive.statusword();
            drive.apply(word);
            cycles += 1;
        }
    }
}

fn goal() -> impl Strategy<Value = Goal> {
    prop_oneof![
        Just(Goal::OperationEnabled),
        Just(Goal::SwitchedOff),
        Just(Goal::QuickStop)
    ]
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 512,
        rng_seed: RngSeed::Fixed(0x0402),
        ..ProptestConfig::default()
    })]

    #[test]
    fn random_statuswords_get_spec_words_only(
        steps in proptest::collection::vec((any::<u16>(), proptest::option::of(goal())), 1..64),
    ) {
        let mut master = DriveSequencer::new();
        let mut previous = 0u16;
        let mut edges = 0u32;
        for (statusword, new_goal) in steps {
            if let Some(new_goal) = new_goal {
                master.set_goal(new_goal);
            }
            let word = master.next(statusword).bits();
            let seen = DriveState::from_statusword(statusword);
            prop_assert_eq!(master.state(), seen);
            prop_assert!(SPEC_WORDS.contains(&word), "sent {:#06x}", word);
            if word == 0x000F {
                prop_assert!(matches!(seen, Some(DriveState::SwitchedOn | DriveState::OperationEnabled)));
                prop_assert_eq!(master.goal(), Goal::OperationEnabled);
            }
            if word == 0x0080 {
                prop_assert_eq!(seen, Some(DriveState::Fault));
                prop_assert_eq!(previous & 0x0080, 0, "bit 7 was already high");
                edges += 1;
            }
            prop_assert_eq!(master.fault_resets(), edges);
            prop_assert_eq!(master.last_controlword().bits(), word);
            previous = word;
        }
    }

    #[test]
    fn random_drive_events_never_stop_the_enable(
        events in proptest::collection::vec((0..8usize, any::<u16>()), 0..8),
    ) {
        // A drive that faults or jumps at random cycles of a run; after the last event the
        // sequencer enables it within the bound.
        let mut drive = DriveStateMachine::new();
        let mut master = DriveSequencer::new();
        master.set_goal(Goal::OperationEnabled);
        let mut sent = Vec::new();
        for (event, code) in events {
            match event {
                0..=3 => drive.inject_fault(code | 1),
                4 => drive = DriveStateMachine::in_state(DriveState::QuickStopActive),
                5 => drive = DriveStateMachine::new(),
                _ => {}
            }
            for _ in 0..(code % 4) {
                cycle(&mut drive, &mut master, &mut sent);
            }
        }
        enable(&mut drive, &mut master, BOUND + 1);
        prop_assert_eq!(drive.error_code(), 0);
    }
}
