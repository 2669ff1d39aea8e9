//! The drive side of the CiA 402 state machine, for emulators: the transitions a drive makes
//! on the controlword it receives (`docs/protocols/cia402.md` §1.1 and §1.2).

use crate::words::{Command, Controlword, DriveState, Statusword};

/// The CiA 402 power state machine a drive runs (`docs/protocols/cia402.md` §1.2), transitions 1 to 16:
///
/// | # | From | Command | To |
/// |---|------|---------|----|
/// | 1 | not ready to switch on | automatic (the first [`apply`](Self::apply)) | switch on disabled |
/// | 2 | switch on disabled | shutdown | ready to switch on |
/// | 3 | ready to switch on | switch on | switched on |
/// | 3 + 4 | ready to switch on | enable operation | operation enabled |
/// | 4 | switched on | enable operation | operation enabled |
/// | 5 | operation enabled | disable operation | switched on |
/// | 6 | switched on | shutdown | ready to switch on |
/// | 7 | ready to switch on | disable voltage, quick stop | switch on disabled |
/// | 8 | operation enabled | shutdown | ready to switch on |
/// | 9 | operation enabled | disable voltage | switch on disabled |
/// | 10 | switched on | disable voltage, quick stop | switch on disabled |
/// | 11 | operation enabled | quick stop | quick stop active |
/// | 12 | quick stop active | disable voltage | switch on disabled |
/// | 13 | any | [`inject_fault`](Self::inject_fault) | fault reaction active |
/// | 14 | fault reaction active | automatic (the next `apply`) | fault |
/// | 15 | fault | fault reset, rising edge of bit 7 | switch on disabled |
/// | 16 | quick stop active | enable operation | operation enabled |
///
/// Any other command leaves the state as it is; so does a controlword with bit 7 set outside
/// fault (the table gives every other command with bit 7 clear). Quick stop active stays until
/// it is commanded out (the quick-stop option codes 5 to 8 behaviour, where 16 is allowed).
#[derive(Clone, Debug)]
pub struct DriveStateMachine {
    state: DriveState,
    /// Bit 7 of the last controlword received, for the rising edge of the fault reset.
    fault_reset_level: bool,
    error_code: u16,
}

impl Default for DriveStateMachine {
    fn default() -> Self {
        Self::new()
    }
}

impl DriveStateMachine {
    /// The error code [`in_state`](Self::in_state) gives a fault state: 0x1000, generic error
    /// (CiA 301 emergency codes).
    pub const GENERIC_ERROR: u16 = 0x1000;

    /// A drive just powered on: not ready to switch on, going to switch on disabled on the first
    /// [`apply`](Self::apply) (transition 1).
    pub fn new() -> Self {
        Self::in_state(DriveState::NotReadyToSwitchOn)
    }

    /// A drive already in `state` that last saw bit 7 clear; a fault state carries
    /// [`GENERIC_ERROR`](Self::GENERIC_ERROR). For tests and for emulators that skip the boot.
    pub fn in_state(state: DriveState) -> Self {
        DriveStateMachine {
            state,
            fault_reset_level: false,
            error_code: if state.is_fault() {
                Self::GENERIC_ERROR
            } else {
                0
            },
        }
    }

    /// Run one cycle on the controlword received: the transition it commands from the current
    /// state (see the table on [`DriveStateMachine`]), or the automatic one (1, 14). Returns
    /// the new state.
    pub fn apply(&mut self, controlword: u16) -> DriveState {
        let word = Controlword(controlword);
        let rising_edge = word.fault_reset() && !self.fault_reset_level;
        self.fault_reset_level = word.fault_reset();
        self.state = match (self.state, word.command()) {
            (DriveState::NotReadyToSwitchOn, _) => DriveState::SwitchOnDisabled, // 1
            (DriveState::FaultReactionActive, _) => DriveState::Fault,           // 14
            (DriveState::Fault, Command::FaultReset) if rising_edge => {
                self.error_code = 0;
                DriveState::SwitchOnDisabled // 15
            }
            (DriveState::Fault, _) => DriveState::Fault,
            // Bit 7 outside fault: no command of the table.
            (state, Command::FaultReset) => state,
            (DriveState::SwitchOnDisabled, Command::Shutdown) => DriveState::ReadyToSwitchOn, // 2
            (DriveState::SwitchOnDisabled, _) => DriveState::SwitchOnDisabled,
            (DriveState::ReadyToSwitchOn, Command::SwitchOn) => DriveState::SwitchedOn, // 3
            (DriveState::ReadyToSwitchOn, Command::EnableOperation) => {
                DriveState::OperationEnabled // 3 + 4
            }
            (DriveState::ReadyToSwitchOn, Command::DisableVoltage | Command::QuickStop) => {
                DriveState::SwitchOnDisabled // 7
            }
            (DriveState::ReadyToSwitchOn, Command::Shutdown) => DriveState::ReadyToSwitchOn,
            (DriveState::SwitchedOn, Command::EnableOperation) => DriveState::OperationEnabled, // 4
            (DriveState::SwitchedOn, Command::Shutdown) => DriveState::ReadyToSwitchOn,         // 6
            (DriveState::SwitchedOn, Command::DisableVoltage | Command::QuickStop) => {
                DriveState::SwitchOnDisabled // 10
            }
            (DriveState::SwitchedOn, Command::SwitchOn) => DriveState::SwitchedOn,
            (DriveState::OperationEnabled, Command::SwitchOn) => DriveState::SwitchedOn, // 5
            (DriveState::OperationEnabled, Command::Shutdown) => DriveState::ReadyToSwitchOn, // 8
            (DriveState::OperationEnabled, Command::DisableVoltage) => {
                DriveState::SwitchOnDisabled // 9
            }
            (DriveState::OperationEnabled, Command::QuickStop) => DriveState::QuickStopActive, // 11
            (DriveState::OperationEnabled, Command::EnableOperation) => {
                DriveState::OperationEnabled
            }
            (DriveState::QuickStopActive, Command::DisableVoltage) => {
                DriveState::SwitchOnDisabled // 12
            }
            (DriveState::QuickStopActive, Command::EnableOperation) => {
                DriveState::OperationEnabled // 16
            }
            (DriveState::QuickStopActive, _) => DriveState::QuickStopActive,
        };
        self.state
    }

    /// A fault appears (transition 13): any state but fault goes to fault reaction active,
    /// then to fault on the next [`apply`](Self::apply) (14). `error_code` is what 0x603F
    /// reads until the fault is reset; a fault while already faulted keeps the first code.
    pub fn inject_fault(&mut self, error_code: u16) {
        if !self.state.is_fault() {
            self.state = DriveState::FaultReactionActive;
            self.error_code = error_code;
        }
    }

    /// The current state.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// The statusword 0x6041 the drive reports: the state's canonical bits (4.2), plus
    /// voltage enabled (bit 4) in ready to switch on, switched on, operation enabled and quick
    /// stop active, remote (bit 9) always (the drive takes its controlword from the bus), and
    /// "drive follows the command value" (bit 12, cyclic synchronous modes) in operation
    /// enabled.
    pub fn statusword(&self) -> u16 {
        let voltage = match self.state {
            DriveState::ReadyToSwitchOn
            | DriveState::SwitchedOn
            | DriveState::OperationEnabled
            | DriveState::QuickStopActive => Statusword::VOLTAGE_ENABLED_BIT,
            _ => 0,
        };
        let following = if self.operation_enabled() {
            Statusword::FOLLOWING_BIT
        } else {
            0
        };
        self.state.statusword_bits() | voltage | Statusword::REMOTE_BIT | following
    }

    /// The error code 0x603F: the code given to [`inject_fault`](Self::inject_fault), 0 when
    /// there is no fault (a fault reset clears it).
    pub fn error_code(&self) -> u16 {
        self.error_code
    }

    /// Whether the drive follows its targets (operation enabled). Otherwise the CSV target
    /// velocity is ignored; in quick stop active the speed ramps to 0.
    pub fn operation_enabled(&self) -> bool {
        self.state == DriveState::OperationEnabled
    }

    /// Whether the quick stop function runs (quick stop active).
    pub fn quick_stop_active(&self) -> bool {
        self.state == DriveState::QuickStopActive
    }
}
