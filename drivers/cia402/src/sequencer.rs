//! The master side of the CiA 402 state machine: walk a drive to a goal, one controlword per
//! cycle (`docs/protocols/cia402.md` §1.2, "Enable sequence").

use crate::words::{Controlword, DriveState};

/// Where [`DriveSequencer`] takes the drive.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
pub enum Goal {
    /// Operation enabled: reset a fault, then Shutdown, Switch on, Enable operation.
    OperationEnabled,
    /// Disabled, ending in switch on disabled: Shutdown out of operation enabled or switched
    /// on, then Disable voltage. A fault is left latched (it is a disabled state already).
    #[default]
    SwitchedOff,
    /// Quick stop: operation enabled goes to quick stop active (transition 11) and stays there;
    /// ready to switch on and switched on go to switch on disabled (7, 10).
    QuickStop,
}

/// Walks a drive to its [`Goal`] one controlword per cycle, from the statusword read in that
/// cycle (`docs/protocols/cia402.md` §1.2 "Enable sequence").
///
/// It only ever sends the words of the spec's command table (4.1): 0x0000, 0x0002, 0x0006,
/// 0x0007, 0x000F and 0x0080. It is stateless apart from the last word sent (for the rising
/// edge of the fault reset), so a drive that jumps states (a fault mid-sequence, a quick stop
/// of its own, a power cycle back to not ready to switch on) is simply followed from the state
/// it reports. Enable operation (0x000F) is only sent when the drive reports switched on or
/// operation enabled; quick stop active is left through Disable voltage (12) and the normal
/// sequence rather than transition 16, which depends on the drive's quick-stop option code.
#[derive(Clone, Debug, Default)]
pub struct DriveSequencer {
    goal: Goal,
    state: Option<DriveState>,
    last: Controlword,
    fault_resets: u32,
}

impl DriveSequencer {
    /// A sequencer with the goal [`Goal::SwitchedOff`], no state seen yet, and a last
    /// controlword of 0x0000.
    pub fn new() -> Self {
        Self::default()
    }

    /// Change the goal; it applies from the next [`next`](Self::next).
    pub fn set_goal(&mut self, goal: Goal) {
        self.goal = goal;
    }

    /// The current goal.
    pub fn goal(&self) -> Goal {
        self.goal
    }

    /// The controlword for this cycle, given the statusword just read.
    ///
    /// Goal [`Goal::OperationEnabled`], by the state the statusword reports:
    /// - fault: 0x0080 (fault reset, counted in [`fault_resets`](Self::fault_resets)), but
    ///   0x0000 first when the previous word had bit 7 set, so that every reset is a rising
    ///   edge (4.1); a fault that stays is reset again every second cycle;
    /// - fault reaction active, not ready to switch on: 0x0000 (wait; bit 7 clear);
    /// - switch on disabled: 0x0006; ready to switch on: 0x0007; switched on and operation
    ///   enabled: 0x000F;
    /// - quick stop active: 0x0000 (transition 12, then the sequence again).
    ///
    /// Goal [`Goal::SwitchedOff`]: 0x0006 in operation enabled and switched on, else 0x0000.
    /// Goal [`Goal::QuickStop`]: 0x0002 in every state.
    ///
    /// A statusword that encodes no state (an undefined pattern) gets 0x0002 under the goals
    /// operation enabled and quick stop (the controlled stop, whatever state the drive is
    /// really in) and 0x0000 under switched off.
    pub fn next(&mut self, statusword: u16) -> Controlword {
        let state = DriveState::from_statusword(statusword);
        self.state = state;
        let word = match self.goal {
            Goal::OperationEnabled => match state {
                Some(DriveState::Fault) => {
                    if self.last.fault_reset() {
                        Controlword::DISABLE_VOLTAGE
                    } else {
                        self.fault_resets = self.fault_resets.saturating_add(1);
                        Controlword::FAULT_RESET
                    }
                }
                Some(
                    DriveState::FaultReactionActive
                    | DriveState::NotReadyToSwitchOn
                    | DriveState::QuickStopActive,
                ) => Controlword::DISABLE_VOLTAGE,
                Some(DriveState::SwitchOnDisabled) => Controlword::SHUTDOWN,
                Some(DriveState::ReadyToSwitchOn) => Controlword::SWITCH_ON,
                Some(DriveState::SwitchedOn | DriveState::OperationEnabled) => {
                    Controlword::ENABLE_OPERATION
                }
                None => Controlword::QUICK_STOP,
            },
            Goal::SwitchedOff => match state {
                Some(DriveState::OperationEnabled | DriveState::SwitchedOn) => {
                    Controlword::SHUTDOWN
                }
                _ => Controlword::DISABLE_VOLTAGE,
            },
            Goal::QuickStop => Controlword::QUICK_STOP,
        };
        self.last = word;
        word
    }

    /// The state decoded from the last statusword given to [`next`](Self::next); `None`
    /// before the first call or when that statusword was an undefined pattern.
    pub fn state(&self) -> Option<DriveState> {
        self.state
    }

    /// The last controlword [`next`](Self::next) returned (0x0000 before the first call).
    pub fn last_controlword(&self) -> Controlword {
        self.last
    }

    /// Whether the last statusword reported operation enabled.
    pub fn enabled(&self) -> bool {
        self.state == Some(DriveState::OperationEnabled)
    }

    /// Whether the last statusword reported the state the goal ends in: operation enabled,
    /// switch on disabled (or fault, which stays latched) for switched off, quick stop active
    /// or switch on disabled for quick stop.
    pub fn at_goal(&self) -> bool {
        matches!(
            (self.goal, self.state),
            (Goal::OperationEnabled, Some(DriveState::OperationEnabled))
                | (
                    Goal::SwitchedOff,
                    Some(DriveState::SwitchOnDisabled | DriveState::Fault)
                )
                | (
                    Goal::QuickStop,
                    Some(DriveState::QuickStopActive | DriveState::SwitchOnDisabled)
                )
        )
    }

    /// How many fault-reset edges (0x0080 after a word with bit 7 clear) were sent, saturating.
    pub fn fault_resets(&self) -> u32 {
        self.fault_resets
    }
}
