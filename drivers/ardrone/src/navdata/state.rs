//! The header's state bits and the demo option's control state.
use serde::Serialize;
use serde::ser::{SerializeSeq, SerializeStruct};

/// The 32 `ardrone_state` bits of the packet header (`docs/protocols/ardrone.md` §3.3, `config.h`
/// `def_ardrone_state_mask_t`) as named flags.
///
/// Serializes (serde) as `{"bits": <u32>, "set": [<names of the set bits, bit order>]}`, the
/// names being those of [`DroneStateFlags::names`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct DroneStateFlags(pub u32);

/// The snake_case names of the 32 state bits, indexed by bit (`docs/protocols/ardrone.md` §3.3).
const STATE_NAMES: [&str; 32] = [
    "fly",
    "video",
    "vision",
    "control",
    "altitude",
    "user_feedback_start",
    "command_ack",
    "camera",
    "travelling",
    "usb",
    "navdata_demo",
    "navdata_bootstrap",
    "motors",
    "com_lost",
    "software_fault",
    "vbat_low",
    "user_emergency_landing",
    "timer_elapsed",
    "magneto_needs_calib",
    "angles_out_of_range",
    "wind",
    "ultrasound",
    "cutout",
    "pic_version",
    "atcodec_thread_on",
    "navdata_thread_on",
    "video_thread_on",
    "acq_thread_on",
    "ctrl_watchdog",
    "adc_watchdog",
    "com_watchdog",
    "emergency",
];

impl DroneStateFlags {
    /// Bit 0: flying (0: landed).
    pub const FLY: Self = Self(1 << 0);
    /// Bit 1: video enabled.
    pub const VIDEO: Self = Self(1 << 1);
    /// Bit 2: vision enabled.
    pub const VISION: Self = Self(1 << 2);
    /// Bit 3: angular-speed control (0: euler-angle control).
    pub const CONTROL: Self = Self(1 << 3);
    /// Bit 4: altitude control active.
    pub const ALTITUDE: Self = Self(1 << 4);
    /// Bit 5: start button state (user feedback).
    pub const USER_FEEDBACK_START: Self = Self(1 << 5);
    /// Bit 6: a control command (CONFIG) was acknowledged; cleared by `AT*CTRL=5` (section 3.1).
    pub const COMMAND_ACK: Self = Self(1 << 6);
    /// Bit 7: camera ready.
    pub const CAMERA: Self = Self(1 << 7);
    /// Bit 8: travelling enabled.
    pub const TRAVELLING: Self = Self(1 << 8);
    /// Bit 9: USB key ready.
    pub const USB: Self = Self(1 << 9);
    /// Bit 10: only demo navdata is sent (0: all options).
    pub const NAVDATA_DEMO: Self = Self(1 << 10);
    /// Bit 11: bootstrap mode, no navdata option is sent (section 3.1).
    pub const NAVDATA_BOOTSTRAP: Self = Self(1 << 11);
    /// Bit 12: motor problem.
    pub const MOTORS: Self = Self(1 << 12);
    /// Bit 13: communication lost.
    pub const COM_LOST: Self = Self(1 << 13);
    /// Bit 14: software fault, land as soon as possible.
    pub const SOFTWARE_FAULT: Self = Self(1 << 14);
    /// Bit 15: battery too low.
    pub const VBAT_LOW: Self = Self(1 << 15);
    /// Bit 16: user emergency landing on.
    pub const USER_EMERGENCY_LANDING: Self = Self(1 << 16);
    /// Bit 17: timer elapsed.
    pub const TIMER_ELAPSED: Self = Self(1 << 17);
    /// Bit 18: the magnetometer needs a calibration.
    pub const MAGNETO_NEEDS_CALIB: Self = Self(1 << 18);
    /// Bit 19: angles out of range.
    pub const ANGLES_OUT_OF_RANGE: Self = Self(1 << 19);
    /// Bit 20: too much wind.
    pub const WIND: Self = Self(1 << 20);
    /// Bit 21: ultrasonic sensor deaf.
    pub const ULTRASOUND: Self = Self(1 << 21);
    /// Bit 22: cutout system detected.
    pub const CUTOUT: Self = Self(1 << 22);
    /// Bit 23: PIC version number OK.
    pub const PIC_VERSION: Self = Self(1 << 23);
    /// Bit 24: AT codec thread on.
    pub const ATCODEC_THREAD_ON: Self = Self(1 << 24);
    /// Bit 25: navdata thread on.
    pub const NAVDATA_THREAD_ON: Self = Self(1 << 25);
    /// Bit 26: video thread on.
    pub const VIDEO_THREAD_ON: Self = Self(1 << 26);
    /// Bit 27: acquisition thread on.
    pub const ACQ_THREAD_ON: Self = Self(1 << 27);
    /// Bit 28: control loop delayed more than 5 ms.
    pub const CTRL_WATCHDOG: Self = Self(1 << 28);
    /// Bit 29: ADC (uart2) delayed more than 5 ms.
    pub const ADC_WATCHDOG: Self = Self(1 << 29);
    /// Bit 30: communication watchdog problem: send `AT*COMWDG` (section 2.7).
    pub const COM_WATCHDOG: Self = Self(1 << 30);
    /// Bit 31: emergency, motors cut.
    pub const EMERGENCY: Self = Self(1 << 31);

    /// The raw 32 bits.
    pub const fn bits(self) -> u32 {
        self.0
    }

    /// Whether every bit of `flag` is set.
    pub const fn contains(self, flag: Self) -> bool {
        self.0 & flag.0 == flag.0
    }

    /// These bits and those of `flag`.
    #[must_use]
    pub const fn with(self, flag: Self) -> Self {
        Self(self.0 | flag.0)
    }

    /// These bits without those of `flag`.
    #[must_use]
    pub const fn without(self, flag: Self) -> Self {
        Self(self.0 & !flag.0)
    }

    /// Sets (`on`) or clears the bits of `flag`.
    pub fn set(&mut self, flag: Self, on: bool) {
        *self = if on {
            self.with(flag)
        } else {
            self.without(flag)
        };
    }

    /// The snake_case names of the set bits, in bit order (`"fly"`, `"command_ack"`,
    /// `"navdata_bootstrap"`, `"com_watchdog"`, ...; `docs/protocols/ardrone.md` §3.3).
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        STATE_NAMES
            .iter()
            .enumerate()
            .filter(move |&(bit, _)| self.0 & (1_u32 << bit) != 0)
            .map(|(_, &name)| name)
    }

    /// The flag of a name of [`DroneStateFlags::names`], if it is one.
    pub fn from_name(name: &str) -> Option<Self> {
        let bit = STATE_NAMES.iter().position(|&n| n == name)?;
        Some(Self(1_u32 << bit))
    }
}

/// The set names, serialized as a sequence without collecting them.
struct StateNames(DroneStateFlags);

impl Serialize for StateNames {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut seq = serializer.serialize_seq(Some(self.0.0.count_ones() as usize))?;
        for name in self.0.names() {
            seq.serialize_element(name)?;
        }
        seq.end()
    }
}

impl Serialize for DroneStateFlags {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut s = serializer.serialize_struct("DroneStateFlags", 2)?;
        s.serialize_field("bits", &self.0)?;
        s.serialize_field("set", &StateNames(*self))?;
        s.end()
    }
}

/// Major control state: the high 16 bits of the demo option's `ctrl_state` (`docs/protocols/ardrone.md` §3.5,
/// `control_states.h` CTRL_STATES). `Unknown` holds only values above 9 (from
/// [`ControlState::from_raw`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlState {
    /// 0: CTRL_DEFAULT.
    #[default]
    Default,
    /// 1: CTRL_INIT.
    Init,
    /// 2: CTRL_LANDED.
    Landed,
    /// 3: CTRL_FLYING.
    Flying,
    /// 4: CTRL_HOVERING.
    Hovering,
    /// 5: CTRL_TEST.
    Test,
    /// 6: CTRL_TRANS_TAKEOFF.
    TakingOff,
    /// 7: CTRL_TRANS_GOTOFIX.
    GotoFix,
    /// 8: CTRL_TRANS_LANDING.
    Landing,
    /// 9: CTRL_TRANS_LOOPING.
    Looping,
    /// Any other value, as sent.
    Unknown(u16),
}

impl ControlState {
    /// The state of a raw major value (`ctrl_state >> 16`).
    pub fn from_raw(raw: u16) -> Self {
        match raw {
            0 => Self::Default,
            1 => Self::Init,
            2 => Self::Landed,
            3 => Self::Flying,
            4 => Self::Hovering,
            5 => Self::Test,
            6 => Self::TakingOff,
            7 => Self::GotoFix,
            8 => Self::Landing,
            9 => Self::Looping,
            other => Self::Unknown(other),
        }
    }

    /// The raw major value.
    pub fn raw(self) -> u16 {
        match self {
            Self::Default => 0,
            Self::Init => 1,
            Self::Landed => 2,
            Self::Flying => 3,
            Self::Hovering => 4,
            Self::Test => 5,
            Self::TakingOff => 6,
            Self::GotoFix => 7,
            Self::Landing => 8,
            Self::Looping => 9,
            Self::Unknown(other) => other,
        }
    }

    /// The snake_case name (`"landed"`, `"taking_off"`, ..., `"unknown"`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Default => "default",
            Self::Init => "init",
            Self::Landed => "landed",
            Self::Flying => "flying",
            Self::Hovering => "hovering",
            Self::Test => "test",
            Self::TakingOff => "taking_off",
            Self::GotoFix => "goto_fix",
            Self::Landing => "landing",
            Self::Looping => "looping",
            Self::Unknown(_) => "unknown",
        }
    }
}
