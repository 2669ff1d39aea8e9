//! The controlword 0x6040, the statusword 0x6041, the drive states they encode and the modes of
//! operation 0x6060 (`docs/protocols/cia402.md` §1.1 to 4.3).

use core::fmt;

/// A state of the CiA 402 power state machine (`docs/protocols/cia402.md` §1.2), as the statusword
/// reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum DriveState {
    /// Initialising, low-level power on; left automatically (transition 1).
    NotReadyToSwitchOn,
    /// Initialised, the power section is off; waits for Shutdown (transition 2).
    SwitchOnDisabled,
    /// Ready, the power section may be switched on; waits for Switch on (3).
    ReadyToSwitchOn,
    /// The power section is on, the drive function is disabled; waits for Enable operation (4).
    SwitchedOn,
    /// The drive follows its targets.
    OperationEnabled,
    /// The quick stop function runs (transition 11); left by Enable operation (16) or Disable
    /// voltage (12).
    QuickStopActive,
    /// A fault was detected and the drive reacts to it (13); left automatically (14).
    FaultReactionActive,
    /// Faulted, the power section is off; left by a fault reset (15, rising edge of bit 7).
    Fault,
}

impl DriveState {
    /// Every state, in the order of the spec's table (4.2).
    pub const ALL: [DriveState; 8] = [
        DriveState::NotReadyToSwitchOn,
        DriveState::SwitchOnDisabled,
        DriveState::ReadyToSwitchOn,
        DriveState::SwitchedOn,
        DriveState::OperationEnabled,
        DriveState::QuickStopActive,
        DriveState::FaultReactionActive,
        DriveState::Fault,
    ];

    /// The state a statusword encodes, by the masks of `docs/protocols/cia402.md` §1.2 (0x004F for the
    /// states that do not look at bit 5, 0x006F for the others); `None` for a pattern the
    /// spec does not define (e.g. switch-on disabled together with ready to switch on).
    pub fn from_statusword(sw: u16) -> Option<DriveState> {
        // The eight (mask, value) pairs are disjoint: each pattern of bits 0-3, 5 and 6 matches
        // at most one, so the order of the checks does not matter.
        DriveState::ALL
            .into_iter()
            .find(|state| sw & state.mask() == state.statusword_bits())
    }

    /// The statusword mask that identifies this state (4.2): 0x004F or 0x006F.
    pub const fn mask(self) -> u16 {
        match self {
            DriveState::NotReadyToSwitchOn
            | DriveState::SwitchOnDisabled
            | DriveState::FaultReactionActive
            | DriveState::Fault => 0x004F,
            DriveState::ReadyToSwitchOn
            | DriveState::SwitchedOn
            | DriveState::OperationEnabled
            | DriveState::QuickStopActive => 0x006F,
        }
    }

    /// The canonical statusword of this state, the "value" column of 4.2 (every don't-care
    /// bit clear): 0x0000, 0x0040, 0x0021, 0x0023, 0x0027, 0x0007, 0x000F, 0x0008.
    pub const fn statusword_bits(self) -> u16 {
        match self {
            DriveState::NotReadyToSwitchOn => 0x0000,
            DriveState::SwitchOnDisabled => 0x0040,
            DriveState::ReadyToSwitchOn => 0x0021,
            DriveState::SwitchedOn => 0x0023,
            DriveState::OperationEnabled => 0x0027,
            DriveState::QuickStopActive => 0x0007,
            DriveState::FaultReactionActive => 0x000F,
            DriveState::Fault => 0x0008,
        }
    }

    /// The state's name as the spec writes it, lowercase ("operation enabled").
    pub const fn as_str(self) -> &'static str {
        match self {
            DriveState::NotReadyToSwitchOn => "not ready to switch on",
            DriveState::SwitchOnDisabled => "switch on disabled",
            DriveState::ReadyToSwitchOn => "ready to switch on",
            DriveState::SwitchedOn => "switched on",
            DriveState::OperationEnabled => "operation enabled",
            DriveState::QuickStopActive => "quick stop active",
            DriveState::FaultReactionActive => "fault reaction active",
            DriveState::Fault => "fault",
        }
    }

    /// Whether this is one of the two fault states (fault reaction active, fault).
    pub const fn is_fault(self) -> bool {
        matches!(self, DriveState::FaultReactionActive | DriveState::Fault)
    }
}

impl fmt::Display for DriveState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The statusword 0x6041 (`docs/protocols/cia402.md` §1.2), with its bits by name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Statusword(pub u16);

impl Statusword {
    /// Bit 0: ready to switch on.
    pub const READY_TO_SWITCH_ON_BIT: u16 = 1 << 0;
    /// Bit 1: switched on.
    pub const SWITCHED_ON_BIT: u16 = 1 << 1;
    /// Bit 2: operation enabled.
    pub const OPERATION_ENABLED_BIT: u16 = 1 << 2;
    /// Bit 3: fault.
    pub const FAULT_BIT: u16 = 1 << 3;
    /// Bit 4: voltage enabled (the power section has its supply).
    pub const VOLTAGE_ENABLED_BIT: u16 = 1 << 4;
    /// Bit 5: quick stop, **set when no quick stop runs** (the inverted sense of 4.2).
    pub const QUICK_STOP_BIT: u16 = 1 << 5;
    /// Bit 6: switch on disabled.
    pub const SWITCH_ON_DISABLED_BIT: u16 = 1 << 6;
    /// Bit 7: warning.
    pub const WARNING_BIT: u16 = 1 << 7;
    /// Bit 9: remote (the drive takes its controlword from the bus).
    pub const REMOTE_BIT: u16 = 1 << 9;
    /// Bit 10: target reached.
    pub const TARGET_REACHED_BIT: u16 = 1 << 10;
    /// Bit 11: internal limit active.
    pub const INTERNAL_LIMIT_BIT: u16 = 1 << 11;
    /// Bit 12, CSP/CSV/CST: the drive follows the command value.
    pub const FOLLOWING_BIT: u16 = 1 << 12;
    /// Bit 13, CSP: following error.
    pub const FOLLOWING_ERROR_BIT: u16 = 1 << 13;

    /// The raw value.
    pub const fn bits(self) -> u16 {
        self.0
    }

    /// The state it encodes ([`DriveState::from_statusword`]); `None` for an undefined pattern.
    pub fn state(self) -> Option<DriveState> {
        DriveState::from_statusword(self.0)
    }

    const fn bit(self, mask: u16) -> bool {
        self.0 & mask != 0
    }

    /// Bit 0, ready to switch on.
    pub const fn ready_to_switch_on(self) -> bool {
        self.bit(Self::READY_TO_SWITCH_ON_BIT)
    }

    /// Bit 1, switched on.
    pub const fn switched_on(self) -> bool {
        self.bit(Self::SWITCHED_ON_BIT)
    }

    /// Bit 2, operation enabled.
    pub const fn operation_enabled(self) -> bool {
        self.bit(Self::OPERATION_ENABLED_BIT)
    }

    /// Bit 3, fault.
    pub const fn fault(self) -> bool {
        self.bit(Self::FAULT_BIT)
    }

    /// Bit 4, voltage enabled.
    pub const fn voltage_enabled(self) -> bool {
        self.bit(Self::VOLTAGE_ENABLED_BIT)
    }

    /// Bit 5 read the way it means: `true` when **no** quick stop runs (the bit is set).
    pub const fn quick_stop_inactive(self) -> bool {
        self.bit(Self::QUICK_STOP_BIT)
    }

    /// Bit 6, switch on disabled.
    pub const fn switch_on_disabled(self) -> bool {
        self.bit(Self::SWITCH_ON_DISABLED_BIT)
    }

    /// Bit 7, warning.
    pub const fn warning(self) -> bool {
        self.bit(Self::WARNING_BIT)
    }

    /// Bit 9, remote.
    pub const fn remote(self) -> bool {
        self.bit(Self::REMOTE_BIT)
    }

    /// Bit 10, target reached.
    pub const fn target_reached(self) -> bool {
        self.bit(Self::TARGET_REACHED_BIT)
    }

    /// Bit 11, internal limit active.
    pub const fn internal_limit(self) -> bool {
        self.bit(Self::INTERNAL_LIMIT_BIT)
    }

    /// Bit 12 in the cyclic synchronous modes: the drive follows the command value.
    pub const fn following(self) -> bool {
        self.bit(Self::FOLLOWING_BIT)
    }

    /// Bit 13 in CSP: following error.
    pub const fn following_error(self) -> bool {
        self.bit(Self::FOLLOWING_ERROR_BIT)
    }
}

impl From<u16> for Statusword {
    fn from(bits: u16) -> Self {
        Statusword(bits)
    }
}

/// A device-control command, what the state machine reads from bits 0-3 and 7 of the
/// controlword (the command table of `docs/protocols/cia402.md` §1.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Command {
    /// `0 x x 0 x`: disable voltage (transitions 7, 9, 10, 12).
    DisableVoltage,
    /// `0 x 0 1 x`: quick stop (7, 10, 11).
    QuickStop,
    /// `0 x 1 1 0`: shutdown (2, 6, 8).
    Shutdown,
    /// `0 0 1 1 1`: switch on (3), which is also disable operation (5).
    SwitchOn,
    /// `0 1 1 1 1`: enable operation (4, 16), switch on + enable operation from ready to
    /// switch on (3 + 4).
    EnableOperation,
    /// Bit 7 set: fault reset; it acts on the rising edge only (15).
    FaultReset,
}

/// The controlword 0x6040 (`docs/protocols/cia402.md` §1.1), with the commands by name.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct Controlword(pub u16);

impl Controlword {
    /// Shutdown, 0x0006 (transitions 2, 6, 8).
    pub const SHUTDOWN: Self = Controlword(0x0006);
    /// Switch on, 0x0007 (transition 3).
    pub const SWITCH_ON: Self = Controlword(0x0007);
    /// Enable operation, 0x000F (transitions 4, 16; 3 + 4 from ready to switch on).
    pub const ENABLE_OPERATION: Self = Controlword(0x000F);
    /// Disable voltage, 0x0000 (transitions 7, 9, 10, 12).
    pub const DISABLE_VOLTAGE: Self = Controlword(0x0000);
    /// Quick stop, 0x0002 (transitions 7, 10, 11).
    pub const QUICK_STOP: Self = Controlword(0x0002);
    /// Fault reset, 0x0080 (transition 15, on the rising edge of bit 7).
    pub const FAULT_RESET: Self = Controlword(0x0080);
    /// Disable operation, 0x0007 (transition 5), the same word as [`Self::SWITCH_ON`].
    pub const DISABLE_OPERATION: Self = Controlword(0x0007);

    /// Bit 0: switch on.
    pub const SWITCH_ON_BIT: u16 = 1 << 0;
    /// Bit 1: enable voltage.
    pub const ENABLE_VOLTAGE_BIT: u16 = 1 << 1;
    /// Bit 2: quick stop, **clear to quick stop** (4.1).
    pub const QUICK_STOP_BIT: u16 = 1 << 2;
    /// Bit 3: enable operation.
    pub const ENABLE_OPERATION_BIT: u16 = 1 << 3;
    /// Bit 7: fault reset (rising edge).
    pub const FAULT_RESET_BIT: u16 = 1 << 7;
    /// Bit 8: halt.
    pub const HALT_BIT: u16 = 1 << 8;

    /// The raw value.
    pub const fn bits(self) -> u16 {
        self.0
    }

    const fn bit(self, mask: u16) -> bool {
        self.0 & mask != 0
    }

    /// Bit 0, switch on.
    pub const fn switch_on(self) -> bool {
        self.bit(Self::SWITCH_ON_BIT)
    }

    /// Bit 1, enable voltage.
    pub const fn enable_voltage(self) -> bool {
        self.bit(Self::ENABLE_VOLTAGE_BIT)
    }

    /// Bit 2 read the way it means: `true` when a quick stop is asked for (the bit is clear).
    pub const fn quick_stop_requested(self) -> bool {
        !self.bit(Self::QUICK_STOP_BIT)
    }

    /// Bit 3, enable operation.
    pub const fn enable_operation(self) -> bool {
        self.bit(Self::ENABLE_OPERATION_BIT)
    }

    /// Bit 7, fault reset (the level; the drive acts on its rising edge).
    pub const fn fault_reset(self) -> bool {
        self.bit(Self::FAULT_RESET_BIT)
    }

    /// Bit 8, halt.
    pub const fn halt(self) -> bool {
        self.bit(Self::HALT_BIT)
    }

    /// The command of bits 0-3 and 7 (4.1). Every value is some command: bit 7 set reads as
    /// [`Command::FaultReset`] whatever the other bits (the table gives every other command
    /// with bit 7 clear), and the low bits decode as the table's `x` columns allow.
    pub const fn command(self) -> Command {
        if self.fault_reset() {
            Command::FaultReset
        } else if !self.enable_voltage() {
            Command::DisableVoltage
        } else if self.quick_stop_requested() {
            Command::QuickStop
        } else if !self.switch_on() {
            Command::Shutdown
        } else if !self.enable_operation() {
            Command::SwitchOn
        } else {
            Command::EnableOperation
        }
    }
}

impl From<u16> for Controlword {
    fn from(bits: u16) -> Self {
        Controlword(bits)
    }
}

/// A mode of operation, object 0x6060 / 0x6061 (i8; `docs/protocols/cia402.md` §1.3).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
pub enum ModeOfOperation {
    /// 1, profile position (PP).
    ProfilePosition,
    /// 2, velocity (VL, frequency converter).
    Velocity,
    /// 3, profile velocity (PV).
    ProfileVelocity,
    /// 4, profile torque (TQ).
    ProfileTorque,
    /// 6, homing (HM).
    Homing,
    /// 7, interpolated position (IP).
    InterpolatedPosition,
    /// 8, cyclic synchronous position (CSP).
    CyclicSynchronousPosition,
    /// 9, cyclic synchronous velocity (CSV), what the omni base runs.
    #[default]
    CyclicSynchronousVelocity,
    /// 10, cyclic synchronous torque (CST).
    CyclicSynchronousTorque,
    /// Any other value: 0 (no mode), 5, 11 and up, negative (manufacturer specific).
    /// [`ModeOfOperation::from_raw`] never builds it for a value named above.
    Other(i8),
}

impl ModeOfOperation {
    /// The mode of a raw 0x6060 / 0x6061 value.
    pub const fn from_raw(raw: i8) -> Self {
        match raw {
            1 => ModeOfOperation::ProfilePosition,
            2 => ModeOfOperation::Velocity,
            3 => ModeOfOperation::ProfileVelocity,
            4 => ModeOfOperation::ProfileTorque,
            6 => ModeOfOperation::Homing,
            7 => ModeOfOperation::InterpolatedPosition,
            8 => ModeOfOperation::CyclicSynchronousPosition,
            9 => ModeOfOperation::CyclicSynchronousVelocity,
            10 => ModeOfOperation::CyclicSynchronousTorque,
            other => ModeOfOperation::Other(other),
        }
    }

    /// The raw 0x6060 value.
    pub const fn raw(self) -> i8 {
        match self {
            ModeOfOperation::ProfilePosition => 1,
            ModeOfOperation::Velocity => 2,
            ModeOfOperation::ProfileVelocity => 3,
            ModeOfOperation::ProfileTorque => 4,
            ModeOfOperation::Homing => 6,
            ModeOfOperation::InterpolatedPosition => 7,
            ModeOfOperation::CyclicSynchronousPosition => 8,
            ModeOfOperation::CyclicSynchronousVelocity => 9,
            ModeOfOperation::CyclicSynchronousTorque => 10,
            ModeOfOperation::Other(raw) => raw,
        }
    }
}

impl From<i8> for ModeOfOperation {
    fn from(raw: i8) -> Self {
        ModeOfOperation::from_raw(raw)
    }
}

impl From<ModeOfOperation> for i8 {
    fn from(mode: ModeOfOperation) -> Self {
        mode.raw()
    }
}
