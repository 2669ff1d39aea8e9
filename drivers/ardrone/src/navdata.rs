//! The navdata codec of UDP port 5554 (`docs/protocols/ardrone.md` §3): pure, no I/O, no allocation.
//!
//! A packet is a 16-byte header (magic [`NAVDATA_HEADER`], the drone's state bits, a sequence
//! number, the vision flag; section 3.2) followed by options, each `u16 tag, u16 size` where the
//! size counts the 4-byte option header, packed and unaligned, and always ending with the
//! checksum option (tag [`CHECKSUM_TAG`], 8 bytes): the wrapping `u32` sum of every byte before
//! it. All integers and floats are little-endian.
//!
//! [`decode`] verifies the framing and the checksum, then decodes the options it knows into a
//! [`Navdata`] (a plain `Copy` value: decoding never allocates); unknown tags, and tag 27 in a
//! layout it does not know, are skipped by their size and counted. [`encode`] writes a
//! [`Navdata`] back (the emulator's side), [`options`] walks the raw options of a packet and
//! [`checksum`] is the sum itself. Every value keeps the unit it has on the wire (millidegrees,
//! millimetres, mm/s ...), named in the field; conversions are left to the driver.
//!
//! ```
//! use tandem_ardrone::navdata::{decode, DroneStateFlags};
//!
//! // The bootstrap packet a fresh drone sends (`docs/protocols/ardrone.md` §3.1, fixture
//! // `bootstrap_navdata_forum4546.bin`): header, state, sequence 1, no vision, checksum.
//! let packet = [
//!     0x88, 0x77, 0x66, 0x55, 0x10, 0x0c, 0x80, 0x4f, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00,
//!     0x00, 0x00, 0xff, 0xff, 0x08, 0x00, 0xa6, 0x02, 0x00, 0x00,
//! ];
//! let navdata = decode(&packet).unwrap();
//! assert_eq!(navdata.state.bits(), 0x4F80_0C10);
//! assert!(navdata.state.contains(DroneStateFlags::NAVDATA_BOOTSTRAP));
//! assert_eq!(navdata.sequence, 1);
//! assert_eq!(navdata.checksum, 678);
//! assert_eq!(navdata.option_count, 0);
//! assert!(navdata.demo.is_none());
//! ```

use serde::Serialize;
use serde::ser::{SerializeSeq, SerializeStruct};

/// The navdata magic, first `u32` of every packet (`docs/protocols/ardrone.md` §3.2). [`decode`] also accepts
/// [`NAVDATA_HEADER_ALT`]; [`encode`] always writes this one.
pub const NAVDATA_HEADER: u32 = 0x5566_7788;
/// The other magic node-ar-drone accepts (`docs/protocols/ardrone.md` §3.2).
pub const NAVDATA_HEADER_ALT: u32 = 0x5566_7789;
/// Largest navdata packet, bytes (SDK `NAVDATA_MAX_SIZE`, `docs/protocols/ardrone.md` §3.2).
pub const NAVDATA_MAX_SIZE: usize = 4096;
/// Tag of the checksum option, always the last option (`docs/protocols/ardrone.md` §3.2).
pub const CHECKSUM_TAG: u16 = 0xFFFF;
/// Bytes of the packet header: magic, state, sequence, vision flag (`docs/protocols/ardrone.md` §3.2).
pub const HEADER_LEN: usize = 16;
/// Bytes of the checksum option, its 4-byte option header included (`docs/protocols/ardrone.md` §3.2).
pub const CHECKSUM_LEN: usize = 8;
/// Bytes of every option header: `u16 tag, u16 size` (`docs/protocols/ardrone.md` §3.2).
pub const OPTION_HEADER_LEN: usize = 4;

/// The option tags of `navdata_keys.h` (`docs/protocols/ardrone.md` §3.4). Those without a decoder in this module
/// are skipped by [`decode`] and counted in [`Navdata::skipped_options`].
pub mod tag {
    /// `navdata_demo_t`, 148 bytes: [`super::Demo`].
    pub const DEMO: u16 = 0;
    /// Drone time, 8 bytes: [`super::DroneTime`].
    pub const TIME: u16 = 1;
    /// Raw sensor words, 52 bytes: [`super::RawMeasures`].
    pub const RAW_MEASURES: u16 = 2;
    /// Calibrated sensors, 46 bytes: [`super::PhysMeasures`].
    pub const PHYS_MEASURES: u16 = 3;
    /// Gyro offsets, 16 bytes: [`super::GyrosOffsets`].
    pub const GYROS_OFFSETS: u16 = 4;
    /// Accelerometer euler angles, 12 bytes: [`super::EulerAngles`].
    pub const EULER_ANGLES: u16 = 5;
    /// Control references, 88 bytes (not decoded).
    pub const REFERENCES: u16 = 6;
    /// Trims, 16 bytes (not decoded).
    pub const TRIMS: u16 = 7;
    /// Radio-control references, 24 bytes (not decoded).
    pub const RC_REFERENCES: u16 = 8;
    /// Motor commands, 76 bytes: [`super::Pwm`].
    pub const PWM: u16 = 9;
    /// Altitude estimator, 56 bytes: [`super::Altitude`].
    pub const ALTITUDE: u16 = 10;
    /// Vision raw, 16 bytes (not decoded).
    pub const VISION_RAW: u16 = 11;
    /// Optical flow, 44 bytes (not decoded).
    pub const VISION_OF: u16 = 12;
    /// Vision state, 92 bytes (not decoded).
    pub const VISION: u16 = 13;
    /// Vision timings, 108 bytes (not decoded).
    pub const VISION_PERF: u16 = 14;
    /// Trackers, 364 bytes (not decoded).
    pub const TRACKERS_SEND: u16 = 15;
    /// Tag detection, 328 bytes (not decoded).
    pub const VISION_DETECT: u16 = 16;
    /// Watchdog, 8 bytes: [`super::Watchdog`].
    pub const WATCHDOG: u16 = 17;
    /// ADC data frame, 40 bytes (not decoded).
    pub const ADC_DATA_FRAME: u16 = 18;
    /// Video stream statistics, 65 bytes (not decoded).
    pub const VIDEO_STREAM: u16 = 19;
    /// Games counters, 12 bytes (not decoded).
    pub const GAMES: u16 = 20;
    /// Barometer words, 18 bytes: [`super::PressureRaw`].
    pub const PRESSURE_RAW: u16 = 21;
    /// Magnetometer, 75 bytes: [`super::Magneto`].
    pub const MAGNETO: u16 = 22;
    /// Wind estimator, 56 bytes: [`super::WindSpeed`].
    pub const WIND_SPEED: u16 = 23;
    /// Barometric Kalman filter, 72 bytes: [`super::KalmanPressure`].
    pub const KALMAN_PRESSURE: u16 = 24;
    /// HD video stream state, 32 bytes (not decoded).
    pub const HDVIDEO_STREAM: u16 = 25;
    /// Wi-Fi link, 8 bytes: [`super::Wifi`].
    pub const WIFI: u16 = 26;
    /// GPS (zimmu_3000 on old firmware), 216 or 480 bytes: [`super::Gps`].
    pub const GPS: u16 = 27;
    /// The checksum option ([`super::CHECKSUM_TAG`]).
    pub const CHECKSUM: u16 = super::CHECKSUM_TAG;
}

// ---------------------------------------------------------------------------------------------
// State bits and control state
// ---------------------------------------------------------------------------------------------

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

// ---------------------------------------------------------------------------------------------
// Options
// ---------------------------------------------------------------------------------------------

/// Tag 0, 148 bytes: `navdata_demo_t` (`docs/protocols/ardrone.md` §3.5), the option of demo mode. Units as on the
/// wire, named in the field. Angles are the drone's attitude estimate; velocities are the
/// estimate in the drone's body axes (`docs/protocols/ardrone.md` §3.5 "body frame estimate").
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Demo {
    /// Major state: `ctrl_state >> 16`.
    pub control_state: ControlState,
    /// Minor state: `ctrl_state & 0xFFFF` (FLYING_OK, HOVERING_YAW ... by major state; each
    /// enum starts at 0, `docs/protocols/ardrone.md` §3.5).
    pub minor_state: u16,
    /// Battery charge, percent (`vbat_flying_percentage`; the SDK comment's "mV" is wrong).
    pub battery_percent: u32,
    /// Pitch, millidegrees (`theta`).
    pub theta_mdeg: f32,
    /// Roll, millidegrees (`phi`).
    pub phi_mdeg: f32,
    /// Yaw, millidegrees, about ±180000 (`psi`).
    pub psi_mdeg: f32,
    /// Altitude above ground, millimetres (the SDK comment's "cm" is wrong).
    pub altitude_mm: i32,
    /// Velocity along the body x axis, mm/s.
    pub vx_mm_s: f32,
    /// Velocity along the body y axis, mm/s.
    pub vy_mm_s: f32,
    /// Velocity along the body z axis, mm/s.
    pub vz_mm_s: f32,
    /// Frame counter (unused by the firmware).
    pub num_frames: u32,
    /// Deprecated: detection camera rotation, row-major 3x3.
    pub detection_camera_rot: [f32; 9],
    /// Deprecated: detection camera translation.
    pub detection_camera_trans: [f32; 3],
    /// Deprecated: detection tag index.
    pub detection_tag_index: u32,
    /// Type of tag searched in detection.
    pub detection_camera_type: u32,
    /// Deprecated: drone camera rotation, row-major 3x3.
    pub drone_camera_rot: [f32; 9],
    /// Deprecated: drone camera translation.
    pub drone_camera_trans: [f32; 3],
}

/// Tag 1, 8 bytes: the drone's clock word (`docs/protocols/ardrone.md` §3.6): top 11 bits seconds, low 21 bits
/// microseconds, counted from the drone's boot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct DroneTime(pub u32);

impl DroneTime {
    /// Whole seconds: the top 11 bits.
    pub const fn seconds(self) -> u32 {
        self.0 >> 21
    }

    /// Microseconds: the low 21 bits. They may exceed 10^6 (the fw 2.4.8 GPS capture holds
    /// 1 s + 1409591 µs, which node-ar-drone and clj-drone both read as 2.409591 s).
    pub const fn microseconds(self) -> u32 {
        self.0 & 0x1F_FFFF
    }

    /// The time in seconds since the drone's boot.
    pub fn as_secs_f64(self) -> f64 {
        f64::from(self.seconds()) + f64::from(self.microseconds()) * 1e-6
    }

    /// The clock word of `seconds` (modulo 2048) and `microseconds` (modulo 2^21).
    pub const fn from_parts(seconds: u32, microseconds: u32) -> Self {
        Self(((seconds & 0x7FF) << 21) | (microseconds & 0x1F_FFFF))
    }
}

/// Tag 2, 52 bytes: raw sensor words, `navdata_raw_measures_t` (`docs/protocols/ardrone.md` §3.6). ADC counts
/// unless stated.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RawMeasures {
    /// Accelerometers x, y, z, raw ADC counts (sensor axes).
    pub raw_accs: [u16; 3],
    /// Gyrometers x, y, z, raw ADC counts (sensor axes).
    pub raw_gyros: [i16; 3],
    /// Gyrometers x, y at 110 deg/s range, raw counts.
    pub raw_gyros_110: [i16; 2],
    /// Battery voltage, millivolts.
    pub vbat_raw_mv: u32,
    /// Ultrasound echo start, raw.
    pub us_debut_echo: u16,
    /// Ultrasound echo end, raw.
    pub us_fin_echo: u16,
    /// Ultrasound echo association, raw.
    pub us_association_echo: u16,
    /// Ultrasound echo distance, raw.
    pub us_distance_echo: u16,
    /// Ultrasound curve time, raw.
    pub us_courbe_temps: u16,
    /// Ultrasound curve value, raw.
    pub us_courbe_valeur: u16,
    /// Ultrasound curve reference, raw.
    pub us_courbe_ref: u16,
    /// Ultrasound echo-init flag.
    pub flag_echo_ini: u16,
    /// Number of ultrasound echoes.
    pub nb_echo: u16,
    /// Sum of ultrasound echoes, raw.
    pub sum_echo: u32,
    /// Ultrasound altitude, millimetres (`alt_temp_raw`).
    pub alt_temp_raw_mm: i32,
    /// Ultrasound gradient, raw.
    pub gradient: i16,
}

/// Tag 3, 46 bytes: calibrated sensors, `navdata_phys_measures_t` (`docs/protocols/ardrone.md` §3.4,
/// `navdata_common.h`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PhysMeasures {
    /// Accelerometer temperature, °C as reported.
    pub accs_temp: f32,
    /// Gyrometer temperature, raw.
    pub gyro_temp: u16,
    /// Accelerations x, y, z, milli-g (sensor axes).
    pub phys_accs_mg: [f32; 3],
    /// Angular rates x, y, z, deg/s (sensor axes).
    pub phys_gyros_deg_s: [f32; 3],
    /// 3.3 V rail, raw ADC (`alim3V3`).
    pub alim_3v3: u32,
    /// Epson gyro reference, raw ADC.
    pub vref_epson: u32,
    /// IDG gyro reference, raw ADC.
    pub vref_idg: u32,
}

/// Tag 4, 16 bytes: gyro offsets x, y, z, deg/s (sensor axes; `navdata_gyros_offsets_t`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GyrosOffsets {
    /// Offsets x, y, z, deg/s.
    pub offset_g: [f32; 3],
}

/// Tag 5, 12 bytes: attitude from the accelerometers alone (`navdata_euler_angles_t`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EulerAngles {
    /// Pitch, millidegrees (`theta_a`).
    pub theta_a_mdeg: f32,
    /// Roll, millidegrees (`phi_a`).
    pub phi_a_mdeg: f32,
}

/// Tag 9, 76 bytes: motor commands and the altitude loop, `navdata_pwm_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Pwm {
    /// Motor PWM commands 1-4, 0-255.
    pub motor: [u8; 4],
    /// Saturated motor PWM commands 1-4, 0-255.
    pub sat_motor: [u8; 4],
    /// Gaz feed-forward, PWM units.
    pub gaz_feed_forward: f32,
    /// Gaz of the altitude loop, PWM units.
    pub gaz_altitude: f32,
    /// Altitude integral term.
    pub altitude_integral: f32,
    /// Vertical speed reference, mm/s.
    pub vz_ref_mm_s: f32,
    /// Pitch command, PWM units.
    pub u_pitch: i32,
    /// Roll command, PWM units.
    pub u_roll: i32,
    /// Yaw command, PWM units.
    pub u_yaw: i32,
    /// Yaw integral term.
    pub yaw_u_i: f32,
    /// Planned pitch command, PWM units.
    pub u_pitch_planif: i32,
    /// Planned roll command, PWM units.
    pub u_roll_planif: i32,
    /// Planned yaw command, PWM units.
    pub u_yaw_planif: i32,
    /// Planned gaz command, PWM units.
    pub u_gaz_planif: f32,
    /// Motor currents 1-4, raw ADC.
    pub current_motor: [u16; 4],
    /// Altitude proportional term.
    pub altitude_prop: f32,
    /// Altitude derivative term.
    pub altitude_der: f32,
}

/// Tag 10, 56 bytes: the altitude estimator, `navdata_altitude_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Altitude {
    /// Altitude from the vision/ultrasound fusion, millimetres.
    pub altitude_vision_mm: i32,
    /// Vertical speed, mm/s (up positive).
    pub altitude_vz_mm_s: f32,
    /// Altitude reference, millimetres.
    pub altitude_ref_mm: i32,
    /// Raw ultrasound altitude, millimetres.
    pub altitude_raw_mm: i32,
    /// Observer: vertical acceleration (`obs_accZ`), as sent.
    pub obs_acc_z: f32,
    /// Observer: altitude, as sent.
    pub obs_alt: f32,
    /// Observer state vector, as sent.
    pub obs_x: [f32; 3],
    /// Observer state word.
    pub obs_state: u32,
    /// Estimator bias vector (`est_vb`), as sent.
    pub est_vb: [f32; 2],
    /// Estimator state word.
    pub est_state: u32,
}

/// Tag 17, 8 bytes: the watchdog word (`navdata_watchdog_t`), as sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct Watchdog {
    /// The watchdog counter, as sent.
    pub watchdog: u32,
}

/// Tag 21, 18 bytes: barometer words, `navdata_pressure_raw_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct PressureRaw {
    /// Uncompensated pressure, raw (`up`).
    pub up: i32,
    /// Uncompensated temperature, raw (`ut`).
    pub ut: i16,
    /// Temperature, tenths of °C.
    pub temperature_dc: i32,
    /// Pressure, pascals.
    pub pressure_pa: i32,
}

/// Tag 22, 75 bytes: the magnetometer, `navdata_magneto_t` (`docs/protocols/ardrone.md` §3.6). Sensor axes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Magneto {
    /// Field x, raw counts.
    pub mx: i16,
    /// Field y, raw counts.
    pub my: i16,
    /// Field z, raw counts.
    pub mz: i16,
    /// Field x, y, z, milligauss.
    pub magneto_raw_mg: [f32; 3],
    /// Rectified field x, y, z, milligauss.
    pub magneto_rectified_mg: [f32; 3],
    /// Calibration offset x, y, z, milligauss.
    pub magneto_offset_mg: [f32; 3],
    /// Magnetic heading, unwrapped, as sent (degrees per node-ar-drone's fixture).
    pub heading_unwrapped: f32,
    /// Gyro-integrated heading, unwrapped, as sent.
    pub heading_gyro_unwrapped: f32,
    /// Fused heading, unwrapped, as sent.
    pub heading_fusion_unwrapped: f32,
    /// Calibration done (1) or not (0).
    pub calibration_ok: u8,
    /// Magnetometer state word.
    pub state: u32,
    /// Calibration sphere radius, milligauss.
    pub radius_mg: f32,
    /// Mean calibration error, as sent.
    pub error_mean: f32,
    /// Calibration error variance, as sent.
    pub error_var: f32,
}

/// Tag 23, 56 bytes: the wind estimator, `navdata_wind_speed_t` (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct WindSpeed {
    /// Wind speed, m/s.
    pub wind_speed_m_s: f32,
    /// Wind direction, as sent (degrees in the firmware's world frame).
    pub wind_angle: f32,
    /// Pitch compensation, as sent.
    pub wind_compensation_theta: f32,
    /// Roll compensation, as sent.
    pub wind_compensation_phi: f32,
    /// Estimator state vector, as sent (the first two follow the body velocity, m/s).
    pub state_x: [f32; 6],
    /// Debug values, as sent.
    pub debug: [f32; 3],
}

/// Tag 24, 72 bytes: the barometric Kalman filter, `navdata_kalman_pressure_t`
/// (`navdata_common.h`; `bool_t` is 4 bytes, `docs/protocols/ardrone.md` §3.2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct KalmanPressure {
    /// Pressure offset, pascals.
    pub offset_pressure_pa: f32,
    /// Estimated altitude, as sent.
    pub est_z: f32,
    /// Estimated vertical speed, as sent.
    pub est_zdot: f32,
    /// Estimated PWM bias.
    pub est_bias_pwm: f32,
    /// Estimated pressure bias.
    pub est_biais_pression: f32,
    /// Ultrasound offset.
    pub offset_us: f32,
    /// Ultrasound prediction.
    pub prediction_us: f32,
    /// Altitude covariance.
    pub cov_alt: f32,
    /// PWM covariance.
    pub cov_pwm: f32,
    /// Speed covariance.
    pub cov_vitesse: f32,
    /// Ground effect detected.
    pub effet_sol: bool,
    /// Innovation sum.
    pub somme_inno: f32,
    /// Ultrasound rejected.
    pub flag_rejet_us: bool,
    /// Multisine excitation.
    pub u_multisinus: f32,
    /// Gaz of the altitude loop.
    pub gaz_altitude: f32,
    /// Multisine identification on.
    pub flag_multisinus: bool,
    /// Multisine identification starting.
    pub flag_multisinus_debut: bool,
}

/// Tag 26, 8 bytes: the Wi-Fi link word (`docs/protocols/ardrone.md` §3.6).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Wifi {
    /// The word as a float, as sent; node-ar-drone reports the link quality as `1 - raw`
    /// ([`Wifi::link_quality`]).
    pub raw: f32,
}

impl Wifi {
    /// Link quality, 1 = best (node-ar-drone's reading of the word, `docs/protocols/ardrone.md` §3.6).
    pub fn link_quality(self) -> f32 {
        1.0 - self.raw
    }
}

/// One satellite channel of the GPS option: satellite number and carrier-to-noise ratio.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct GpsChannel {
    /// Satellite (PRN) number.
    pub sat: u8,
    /// Carrier-to-noise density, dB-Hz.
    pub cn0: u8,
}

/// The GPS option common to both firmware layouts: the whole 216-byte option of fw 2.4.8, the
/// first 212 bytes after the option header of the 480-byte option of fw 2.4.7 (`docs/protocols/ardrone.md` §3.6;
/// the 2.4.7 capture holds the same values at the same offsets). Positions are WGS-84.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GpsFix {
    /// Latitude, degrees (north positive).
    pub latitude_deg: f64,
    /// Longitude, degrees (east positive).
    pub longitude_deg: f64,
    /// Elevation, metres.
    pub elevation_m: f64,
    /// Horizontal dilution of precision.
    pub hdop: f64,
    /// Data-available word (a bit set, as sent).
    pub data_available: i32,
    /// Home (zero) position validated.
    pub zero_validated: i32,
    /// Waypoint validated.
    pub wpt_validated: i32,
    /// Home latitude, degrees.
    pub lat0_deg: f64,
    /// Home longitude, degrees.
    pub lon0_deg: f64,
    /// Fused latitude, degrees.
    pub lat_fuse_deg: f64,
    /// Fused longitude, degrees.
    pub lon_fuse_deg: f64,
    /// GPS state word.
    pub gps_state: u32,
    /// Trajectory x, as sent.
    pub x_traj: f32,
    /// Reference x, as sent.
    pub x_ref: f32,
    /// Trajectory y, as sent.
    pub y_traj: f32,
    /// Reference y, as sent.
    pub y_ref: f32,
    /// Position loop: pitch proportional term.
    pub theta_p: f32,
    /// Position loop: roll proportional term.
    pub phi_p: f32,
    /// Position loop: pitch integral term.
    pub theta_i: f32,
    /// Position loop: roll integral term.
    pub phi_i: f32,
    /// Position loop: pitch derivative term.
    pub theta_d: f32,
    /// Position loop: roll derivative term.
    pub phi_d: f32,
    /// Vertical dilution of precision.
    pub vdop: f64,
    /// Position dilution of precision.
    pub pdop: f64,
    /// Ground speed, m/s.
    pub speed_m_s: f32,
    /// Drone time of the last GPS frame (the [`DroneTime`] word).
    pub last_frame_timestamp: DroneTime,
    /// Course over ground, degrees.
    pub degree: f32,
    /// Magnetic course, degrees.
    pub degree_mag: f32,
    /// Estimated horizontal position error, metres.
    pub ehpe_m: f32,
    /// Estimated vertical position error, metres.
    pub ehve_m: f32,
    /// Mean carrier-to-noise density, dB-Hz.
    pub c_n0: f32,
    /// Satellites used.
    pub nb_satellites: u32,
    /// The 12 receiver channels.
    pub channels: [GpsChannel; 12],
    /// GPS accessory plugged (1) or not (0).
    pub gps_plugged: i32,
    /// Ephemeris status word.
    pub ephemeris_status: u32,
    /// Trajectory speed x, as sent.
    pub vx_traj: f32,
    /// Trajectory speed y, as sent.
    pub vy_traj: f32,
    /// GPS firmware status word.
    pub firmware_status: u32,
}

/// The 480-byte GPS option of fw 2.4.7 (`docs/protocols/ardrone.md` §3.4): [`GpsFix`], then receiver fields at
/// the offsets of paparazzi's `at_com.h`, as clj-drone decodes the node-ar-drone 2cef874
/// capture (`node-ar-drone_navdata_fw247_2cef874.bin`). The bytes between the named fields are
/// not decoded and encode as zeros. Offsets below are from the start of the option's data
/// (after its 4-byte header).
///
/// That capture holds `nn e3 nn e3` words every 16 bytes (data offsets 12 + 16k) over some
/// fields (the high half of `longitude_deg`, `hdop`, `last_frame_timestamp` ...): values there
/// are what the drone sent, not plausible readings.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GpsFw247 {
    /// Data offsets 0..212: the fields shared with fw 2.4.8.
    pub fix: GpsFix,
    /// Offset 304: receiver time of week, seconds.
    pub gps_time_s: f64,
    /// Offset 312: GPS week number.
    pub week: u16,
    /// Offset 314: fix type, as sent.
    pub gps_fix: u8,
    /// Offset 315: satellites used by the receiver.
    pub num_satellites: u8,
    /// Offset 340: velocity north, east, down, m/s (NED).
    pub ned_velocity_m_s: [f64; 3],
    /// Offset 364: speed accuracy, as sent.
    pub speed_accuracy: f32,
    /// Offset 368: time accuracy, as sent.
    pub time_accuracy: f32,
    /// Offset 444: receiver temperature, as sent.
    pub temperature: f32,
    /// Offset 448: receiver pressure, as sent.
    pub pressure: f32,
}

/// Tag 27, the GPS option (Flight Recorder accessory), in the layout its size tells
/// (`docs/protocols/ardrone.md` §3.4, §3.6). Serializes with a `"layout"` field (`"fw248"`/`"fw247"`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "layout", rename_all = "snake_case")]
pub enum Gps {
    /// 216 bytes, fw 2.4.8.
    Fw248(GpsFix),
    /// 480 bytes, fw 2.4.7.
    Fw247(GpsFw247),
}

impl Gps {
    /// The fields both layouts share.
    pub fn fix(&self) -> &GpsFix {
        match self {
            Gps::Fw248(fix) => fix,
            Gps::Fw247(gps) => &gps.fix,
        }
    }
}

/// One decoded navdata packet (`docs/protocols/ardrone.md` §3.2). Options not present are `None`. Decoding never
/// allocates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Navdata {
    /// The `ardrone_state` bits (`docs/protocols/ardrone.md` §3.3).
    pub state: DroneStateFlags,
    /// Packet sequence number (`docs/protocols/ardrone.md` §3.1: accept only increasing numbers).
    pub sequence: u32,
    /// The vision flag word is not 0.
    pub vision_defined: bool,
    /// Tag 0.
    pub demo: Option<Demo>,
    /// Tag 1.
    pub time: Option<DroneTime>,
    /// Tag 2.
    pub raw_measures: Option<RawMeasures>,
    /// Tag 3.
    pub phys_measures: Option<PhysMeasures>,
    /// Tag 4.
    pub gyros_offsets: Option<GyrosOffsets>,
    /// Tag 5.
    pub euler_angles: Option<EulerAngles>,
    /// Tag 9.
    pub pwm: Option<Pwm>,
    /// Tag 10.
    pub altitude: Option<Altitude>,
    /// Tag 17.
    pub watchdog: Option<Watchdog>,
    /// Tag 21.
    pub pressure_raw: Option<PressureRaw>,
    /// Tag 22.
    pub magneto: Option<Magneto>,
    /// Tag 23.
    pub wind_speed: Option<WindSpeed>,
    /// Tag 24.
    pub kalman_pressure: Option<KalmanPressure>,
    /// Tag 26.
    pub wifi: Option<Wifi>,
    /// Tag 27, both firmware layouts.
    pub gps: Option<Gps>,
    /// Options seen, the checksum excluded. Filled by [`decode`], ignored by [`encode`].
    pub option_count: u16,
    /// Options skipped by their size: unknown tag, or tag 27 in an unknown layout. Filled by
    /// [`decode`], ignored by [`encode`].
    pub skipped_options: u16,
    /// The verified checksum. Filled by [`decode`], ignored by [`encode`].
    pub checksum: u32,
}

impl Navdata {
    /// This navdata with `option_count`, `skipped_options` and `checksum` set to what
    /// [`decode`] gives for its [`encode`]ing, so that `decode(encoded) == Ok(n.normalised())`.
    #[must_use]
    pub fn normalised(&self) -> Navdata {
        let mut buffer = [0_u8; NAVDATA_MAX_SIZE];
        let mut out = *self;
        out.option_count = self.present_options();
        out.skipped_options = 0;
        out.checksum = match encode(self, &mut buffer) {
            Ok(len) => buffer
                .get(..len.saturating_sub(CHECKSUM_LEN))
                .map_or(0, checksum),
            Err(_) => 0,
        };
        out
    }

    /// How many options [`encode`] writes, the checksum excluded.
    pub fn present_options(&self) -> u16 {
        let present = [
            self.demo.is_some(),
            self.time.is_some(),
            self.raw_measures.is_some(),
            self.phys_measures.is_some(),
            self.gyros_offsets.is_some(),
            self.euler_angles.is_some(),
            self.pwm.is_some(),
            self.altitude.is_some(),
            self.watchdog.is_some(),
            self.pressure_raw.is_some(),
            self.magneto.is_some(),
            self.wind_speed.is_some(),
            self.kalman_pressure.is_some(),
            self.wifi.is_some(),
            self.gps.is_some(),
        ];
        present.iter().map(|&p| u16::from(p)).sum()
    }
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// Why a packet cannot be decoded (`docs/protocols/ardrone.md` §3.2). Every variant carries the values that
/// explain it; offsets are from the start of the packet.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum NavdataError {
    /// Shorter than the 16-byte header.
    #[error("navdata packet of {len} bytes is shorter than its 16-byte header")]
    TooShort {
        /// Packet length, bytes.
        len: usize,
    },
    /// Longer than [`NAVDATA_MAX_SIZE`].
    #[error("navdata packet of {len} bytes is longer than the 4096 the drone sends")]
    TooLong {
        /// Packet length, bytes.
        len: usize,
    },
    /// The first word is neither [`NAVDATA_HEADER`] nor [`NAVDATA_HEADER_ALT`].
    #[error("navdata header is {found:#010x}, expected 0x55667788")]
    BadHeader {
        /// The word found.
        found: u32,
    },
    /// Fewer than 4 bytes remain where an option header should start.
    #[error("navdata option header at offset {offset} is cut off by the packet end at {len}")]
    OptionHeaderTruncated {
        /// Where the option would start.
        offset: usize,
        /// Packet length, bytes.
        len: usize,
    },
    /// An option's size is below its own 4-byte header (0 included: the SDK stops there).
    #[error("navdata option {tag} at offset {offset} has size {size}, below its 4-byte header")]
    OptionTooSmall {
        /// The option's tag.
        tag: u16,
        /// Its size field, bytes.
        size: u16,
        /// Its offset.
        offset: usize,
    },
    /// An option's size runs past the end of the packet.
    #[error(
        "navdata option {tag} at offset {offset} of size {size} runs past the packet end at {len}"
    )]
    OptionOverrun {
        /// The option's tag.
        tag: u16,
        /// Its size field, bytes.
        size: u16,
        /// Its offset.
        offset: usize,
        /// Packet length, bytes.
        len: usize,
    },
    /// The options end with the packet without a checksum option.
    #[error("navdata packet has no checksum option")]
    MissingChecksum,
    /// Bytes follow the checksum option (it is always last).
    #[error("navdata checksum option at offset {offset} is not the last, the packet ends at {len}")]
    ChecksumNotLast {
        /// The checksum option's offset.
        offset: usize,
        /// Packet length, bytes.
        len: usize,
    },
    /// The checksum in the packet is not the sum of the bytes before it.
    #[error("navdata checksum is {expected} in the packet, the bytes sum to {computed}")]
    BadChecksum {
        /// The value in the packet's checksum option.
        expected: u32,
        /// The wrapping sum of the bytes before the checksum option.
        computed: u32,
    },
    /// A known option is shorter than its layout (the checksum option included: 8 bytes).
    #[error("navdata option {tag} has size {size}, its layout needs {needed}")]
    OptionLayout {
        /// The option's tag.
        tag: u16,
        /// Its size field, bytes.
        size: u16,
        /// Bytes its layout needs, option header included.
        needed: u16,
    },
}

impl tandem_hal::Error for NavdataError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Protocol
    }
}

/// Why a [`Navdata`] cannot be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum NavdataEncodeError {
    /// The output buffer is too small for the packet.
    #[error("navdata packet needs {needed} bytes, the buffer has {available}")]
    BufferTooSmall {
        /// The packet's length, bytes.
        needed: usize,
        /// The buffer's length, bytes.
        available: usize,
    },
}

impl tandem_hal::Error for NavdataEncodeError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Rejected
    }
}

// ---------------------------------------------------------------------------------------------
// Raw walking
// ---------------------------------------------------------------------------------------------

/// The wrapping `u32` sum of `bytes` (`docs/protocols/ardrone.md` §3.2, `ardrone_navdata_compute_cks`); a packet's
/// checksum is that of its bytes before the checksum option.
pub fn checksum(bytes: &[u8]) -> u32 {
    // Sum in u64 chunks of u8 (no overflow for any chunk below 2^56 bytes), then wrap: the
    // wrapping u32 sum is the low 32 bits of the exact sum.
    let sum: u64 = bytes.iter().map(|&b| u64::from(b)).sum();
    sum as u32
}

/// One option of a packet, as [`options`] yields it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawOption<'a> {
    /// The option's tag (see [`tag`]).
    pub tag: u16,
    /// Its offset from the start of the packet, bytes.
    pub offset: usize,
    /// Its bytes, the 4-byte option header included (so `bytes.len()` is its size field).
    pub bytes: &'a [u8],
}

impl<'a> RawOption<'a> {
    /// The size field: option header included, bytes.
    pub fn size(&self) -> usize {
        self.bytes.len()
    }

    /// The bytes after the 4-byte option header.
    pub fn data(&self) -> &'a [u8] {
        self.bytes.get(OPTION_HEADER_LEN..).unwrap_or(&[])
    }
}

/// The options of a verified packet, in packet order, the checksum option excluded; from
/// [`options`].
#[derive(Clone, Debug)]
pub struct Options<'a> {
    packet: &'a [u8],
    /// Offset of the next option.
    pos: usize,
    /// Offset of the checksum option.
    end: usize,
    checksum: u32,
}

impl<'a> Options<'a> {
    /// The packet's state bits.
    pub fn state(&self) -> DroneStateFlags {
        DroneStateFlags(read_u32(self.packet, 4))
    }

    /// The packet's sequence number.
    pub fn sequence(&self) -> u32 {
        read_u32(self.packet, 8)
    }

    /// The packet's vision flag word.
    pub fn vision_flag(&self) -> u32 {
        read_u32(self.packet, 12)
    }

    /// The packet's (verified) checksum.
    pub fn checksum(&self) -> u32 {
        self.checksum
    }

    /// Offset of the checksum option: the length summed by the checksum.
    pub fn checksum_offset(&self) -> usize {
        self.end
    }
}

impl<'a> Iterator for Options<'a> {
    type Item = RawOption<'a>;

    fn next(&mut self) -> Option<RawOption<'a>> {
        if self.pos >= self.end {
            return None;
        }
        // The framing was verified by `options`: every header below `end` is whole and its size
        // in range. Stop quietly should that ever not hold.
        let offset = self.pos;
        let tag = u16::from_le_bytes(*self.packet.get(offset..)?.first_chunk::<2>()?);
        let size = u16::from_le_bytes(*self.packet.get(offset + 2..)?.first_chunk::<2>()?);
        let bytes = self.packet.get(offset..offset + usize::from(size))?;
        self.pos = offset + usize::from(size);
        Some(RawOption { tag, offset, bytes })
    }
}

fn read_u32(bytes: &[u8], offset: usize) -> u32 {
    bytes
        .get(offset..)
        .and_then(<[u8]>::first_chunk::<4>)
        .map_or(0, |b| u32::from_le_bytes(*b))
}

/// Verifies a packet's framing (`docs/protocols/ardrone.md` §3.2: length, header, option sizes, the checksum
/// option last) and its checksum, and returns its options but the checksum, for tools that list
/// tags. [`decode`] uses it.
pub fn options(packet: &[u8]) -> Result<Options<'_>, NavdataError> {
    let len = packet.len();
    if len > NAVDATA_MAX_SIZE {
        return Err(NavdataError::TooLong { len });
    }
    let Some(magic) = packet.first_chunk::<4>() else {
        return Err(NavdataError::TooShort { len });
    };
    if len < HEADER_LEN {
        return Err(NavdataError::TooShort { len });
    }
    let found = u32::from_le_bytes(*magic);
    if found != NAVDATA_HEADER && found != NAVDATA_HEADER_ALT {
        return Err(NavdataError::BadHeader { found });
    }
    let mut offset = HEADER_LEN;
    loop {
        if offset == len {
            return Err(NavdataError::MissingChecksum);
        }
        let Some(header) = packet
            .get(offset..)
            .and_then(<[u8]>::first_chunk::<OPTION_HEADER_LEN>)
        else {
            return Err(NavdataError::OptionHeaderTruncated { offset, len });
        };
        let [t0, t1, s0, s1] = *header;
        let tag = u16::from_le_bytes([t0, t1]);
        let size = u16::from_le_bytes([s0, s1]);
        if usize::from(size) < OPTION_HEADER_LEN {
            return Err(NavdataError::OptionTooSmall { tag, size, offset });
        }
        let next = offset + usize::from(size);
        if next > len {
            return Err(NavdataError::OptionOverrun {
                tag,
                size,
                offset,
                len,
            });
        }
        if tag == CHECKSUM_TAG {
            if usize::from(size) != CHECKSUM_LEN {
                return Err(NavdataError::OptionLayout {
                    tag,
                    size,
                    needed: CHECKSUM_LEN as u16,
                });
            }
            if next != len {
                return Err(NavdataError::ChecksumNotLast { offset, len });
            }
            let expected = read_u32(packet, offset + OPTION_HEADER_LEN);
            let computed = packet.get(..offset).map_or(0, checksum);
            if expected != computed {
                return Err(NavdataError::BadChecksum { expected, computed });
            }
            return Ok(Options {
                packet,
                pos: HEADER_LEN,
                end: offset,
                checksum: expected,
            });
        }
        offset = next;
    }
}

// ---------------------------------------------------------------------------------------------
// Little-endian field reading and writing
// ---------------------------------------------------------------------------------------------

/// Reads fields from the front of an option's data.
struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.bytes.split_first_chunk::<N>()?;
        self.bytes = rest;
        Some(*head)
    }

    fn skip(&mut self, n: usize) -> Option<()> {
        self.bytes = self.bytes.get(n..)?;
        Some(())
    }
}

/// Writes fields to the front of a buffer.
struct Writer<'a> {
    out: &'a mut [u8],
}

impl Writer<'_> {
    fn array<const N: usize>(&mut self, bytes: [u8; N]) -> Option<()> {
        let out = core::mem::take(&mut self.out);
        let (head, rest) = out.split_first_chunk_mut::<N>()?;
        *head = bytes;
        self.out = rest;
        Some(())
    }

    fn zeros(&mut self, n: usize) -> Option<()> {
        let out = core::mem::take(&mut self.out);
        let (head, rest) = out.split_at_mut_checked(n)?;
        head.fill(0);
        self.out = rest;
        Some(())
    }
}

/// A value with a fixed little-endian wire form.
trait Wire: Sized {
    fn read(r: &mut Reader<'_>) -> Option<Self>;
    fn write(&self, w: &mut Writer<'_>) -> Option<()>;
}

macro_rules! wire_number {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            fn read(r: &mut Reader<'_>) -> Option<Self> {
                r.array().map(<$t>::from_le_bytes)
            }
            fn write(&self, w: &mut Writer<'_>) -> Option<()> {
                w.array(self.to_le_bytes())
            }
        }
    )*};
}
wire_number!(u8, u16, i16, u32, i32, f32, f64);

/// `bool_t` is a 4-byte word (`docs/protocols/ardrone.md` §3.2); any non-zero word reads as true.
impl Wire for bool {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        u32::read(r).map(|v| v != 0)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        u32::from(*self).write(w)
    }
}

impl<T: Wire + Copy + Default, const N: usize> Wire for [T; N] {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        let mut out = [T::default(); N];
        for slot in &mut out {
            *slot = T::read(r)?;
        }
        Some(out)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        self.iter().try_for_each(|v| v.write(w))
    }
}

impl Wire for ControlState {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        u16::read(r).map(ControlState::from_raw)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        self.raw().write(w)
    }
}

impl Wire for DroneTime {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        u32::read(r).map(DroneTime)
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        self.0.write(w)
    }
}

/// Implements [`Wire`] for a struct whose fields follow each other on the wire in the order
/// listed (struct expressions evaluate their fields in source order). `skip N` stands for N
/// bytes not decoded (written as zeros).
macro_rules! wire_struct {
    ($name:ident { $($item:tt)* }) => {
        impl Wire for $name {
            fn read(r: &mut Reader<'_>) -> Option<Self> {
                wire_struct!(@read r, $name, [] $($item)*)
            }
            fn write(&self, w: &mut Writer<'_>) -> Option<()> {
                wire_struct!(@write self, w, $($item)*);
                Some(())
            }
        }
    };
    (@read $r:ident, $name:ident, [$($done:tt)*]) => {
        Some($name { $($done)* })
    };
    (@read $r:ident, $name:ident, [$($done:tt)*] skip $n:literal) => {
        wire_struct!(@read $r, $name, [$($done)*] skip $n,)
    };
    (@read $r:ident, $name:ident, [$($done:tt)*] $field:ident) => {
        wire_struct!(@read $r, $name, [$($done)*] $field,)
    };
    (@read $r:ident, $name:ident, [$($done:tt)*] skip $n:literal, $($rest:tt)*) => {{
        $r.skip($n)?;
        wire_struct!(@read $r, $name, [$($done)*] $($rest)*)
    }};
    (@read $r:ident, $name:ident, [$($done:tt)*] $field:ident, $($rest:tt)*) => {{
        let $field = Wire::read($r)?;
        wire_struct!(@read $r, $name, [$($done)* $field,] $($rest)*)
    }};
    (@write $s:ident, $w:ident, ) => {};
    (@write $s:ident, $w:ident, skip $n:literal) => {
        wire_struct!(@write $s, $w, skip $n,)
    };
    (@write $s:ident, $w:ident, $field:ident) => {
        wire_struct!(@write $s, $w, $field,)
    };
    (@write $s:ident, $w:ident, skip $n:literal, $($rest:tt)*) => {
        $w.zeros($n)?;
        wire_struct!(@write $s, $w, $($rest)*)
    };
    (@write $s:ident, $w:ident, $field:ident, $($rest:tt)*) => {
        $s.$field.write($w)?;
        wire_struct!(@write $s, $w, $($rest)*)
    };
}

impl Wire for GpsChannel {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        let [sat, cn0] = r.array::<2>()?;
        Some(GpsChannel { sat, cn0 })
    }
    fn write(&self, w: &mut Writer<'_>) -> Option<()> {
        w.array([self.sat, self.cn0])
    }
}

// ctrl_state is one u32: minor state in its low half, major in its high half (`docs/protocols/ardrone.md` §3.5).
wire_struct! {
    Demo {
        minor_state, control_state, battery_percent, theta_mdeg, phi_mdeg, psi_mdeg, altitude_mm,
        vx_mm_s, vy_mm_s, vz_mm_s, num_frames, detection_camera_rot, detection_camera_trans,
        detection_tag_index, detection_camera_type, drone_camera_rot, drone_camera_trans,
    }
}
wire_struct! {
    RawMeasures {
        raw_accs, raw_gyros, raw_gyros_110, vbat_raw_mv, us_debut_echo, us_fin_echo,
        us_association_echo, us_distance_echo, us_courbe_temps, us_courbe_valeur, us_courbe_ref,
        flag_echo_ini, nb_echo, sum_echo, alt_temp_raw_mm, gradient,
    }
}
wire_struct! {
    PhysMeasures {
        accs_temp, gyro_temp, phys_accs_mg, phys_gyros_deg_s, alim_3v3, vref_epson, vref_idg,
    }
}
wire_struct! {
    GyrosOffsets {
        offset_g,
    }
}
wire_struct! {
    EulerAngles {
        theta_a_mdeg, phi_a_mdeg,
    }
}
wire_struct! {
    Pwm {
        motor, sat_motor, gaz_feed_forward, gaz_altitude, altitude_integral, vz_ref_mm_s, u_pitch,
        u_roll, u_yaw, yaw_u_i, u_pitch_planif, u_roll_planif, u_yaw_planif, u_gaz_planif,
        current_motor, altitude_prop, altitude_der,
    }
}
wire_struct! {
    Altitude {
        altitude_vision_mm, altitude_vz_mm_s, altitude_ref_mm, altitude_raw_mm, obs_acc_z, obs_alt,
        obs_x, obs_state, est_vb, est_state,
    }
}
wire_struct! {
    Watchdog {
        watchdog,
    }
}
wire_struct! {
    PressureRaw {
        up, ut, temperature_dc, pressure_pa,
    }
}
wire_struct! {
    Magneto {
        mx, my, mz, magneto_raw_mg, magneto_rectified_mg, magneto_offset_mg, heading_unwrapped,
        heading_gyro_unwrapped, heading_fusion_unwrapped, calibration_ok, state, radius_mg,
        error_mean, error_var,
    }
}
wire_struct! {
    WindSpeed {
        wind_speed_m_s, wind_angle, wind_compensation_theta, wind_compensation_phi, state_x, debug,
    }
}
wire_struct! {
    KalmanPressure {
        offset_pressure_pa, est_z, est_zdot, est_bias_pwm, est_biais_pression, offset_us,
        prediction_us, cov_alt, cov_pwm, cov_vitesse, effet_sol, somme_inno, flag_rejet_us,
        u_multisinus, gaz_altitude, flag_multisinus, flag_multisinus_debut,
    }
}
wire_struct! {
    Wifi {
        raw,
    }
}
wire_struct! {
    GpsFix {
        latitude_deg, longitude_deg, elevation_m, hdop, data_available, zero_validated,
        wpt_validated, lat0_deg, lon0_deg, lat_fuse_deg, lon_fuse_deg, gps_state, x_traj, x_ref,
        y_traj, y_ref, theta_p, phi_p, theta_i, phi_i, theta_d, phi_d, vdop, pdop, speed_m_s,
        last_frame_timestamp, degree, degree_mag, ehpe_m, ehve_m, c_n0, nb_satellites, channels,
        gps_plugged, ephemeris_status, vx_traj, vy_traj, firmware_status,
    }
}
// Data offsets (`docs/protocols/ardrone.md` §3.6 for the shared part; paparazzi at_com.h for the rest): fix
// 0..212, 92 unknown, gps_time 304, week 312, gps_fix 314, num_satellites 315, 24 unknown,
// ned velocity 340, accuracies 364 and 368, 72 unknown, temperature 444, pressure 448,
// 24 unknown to 476.
wire_struct! {
    GpsFw247 {
        fix, skip 92, gps_time_s, week, gps_fix, num_satellites, skip 24, ned_velocity_m_s,
        speed_accuracy, time_accuracy, skip 72, temperature, pressure, skip 24,
    }
}

/// An option layout: its tag and its wire size, option header included (`docs/protocols/ardrone.md` §3.4).
trait Layout: Wire {
    const TAG: u16;
    const SIZE: u16;
}

macro_rules! layout {
    ($($t:ty => $tag:expr, $size:literal;)*) => {$(
        impl Layout for $t {
            const TAG: u16 = $tag;
            const SIZE: u16 = $size;
        }
    )*};
}
layout! {
    Demo => tag::DEMO, 148;
    DroneTime => tag::TIME, 8;
    RawMeasures => tag::RAW_MEASURES, 52;
    PhysMeasures => tag::PHYS_MEASURES, 46;
    GyrosOffsets => tag::GYROS_OFFSETS, 16;
    EulerAngles => tag::EULER_ANGLES, 12;
    Pwm => tag::PWM, 76;
    Altitude => tag::ALTITUDE, 56;
    Watchdog => tag::WATCHDOG, 8;
    PressureRaw => tag::PRESSURE_RAW, 18;
    Magneto => tag::MAGNETO, 75;
    WindSpeed => tag::WIND_SPEED, 56;
    KalmanPressure => tag::KALMAN_PRESSURE, 72;
    Wifi => tag::WIFI, 8;
    GpsFix => tag::GPS, 216;
    GpsFw247 => tag::GPS, 480;
}

// ---------------------------------------------------------------------------------------------
// Decode and encode
// ---------------------------------------------------------------------------------------------

/// Decodes a known option's leading layout; firmware may append fields, so a larger size is
/// fine (`docs/protocols/ardrone.md` §3.5), a smaller one an error.
fn read_layout<T: Layout>(option: &RawOption<'_>) -> Result<T, NavdataError> {
    let size = u16::try_from(option.size()).unwrap_or(u16::MAX);
    let error = NavdataError::OptionLayout {
        tag: option.tag,
        size,
        needed: T::SIZE,
    };
    if size < T::SIZE {
        return Err(error);
    }
    T::read(&mut Reader {
        bytes: option.data(),
    })
    .ok_or(error)
}

/// Decodes one datagram (`docs/protocols/ardrone.md` §3.2): header, checksum (verified first), then every option
/// by its tag and size. Known options are decoded from their leading bytes; unknown tags and
/// tag 27 of a size other than 216 or 480 are skipped and counted. Should a tag repeat, the last
/// one wins.
pub fn decode(packet: &[u8]) -> Result<Navdata, NavdataError> {
    let options = options(packet)?;
    let mut navdata = Navdata {
        state: options.state(),
        sequence: options.sequence(),
        vision_defined: options.vision_flag() != 0,
        checksum: options.checksum(),
        ..Navdata::default()
    };
    for option in options {
        navdata.option_count = navdata.option_count.saturating_add(1);
        let skipped = decode_option(&mut navdata, &option)?;
        if skipped {
            navdata.skipped_options = navdata.skipped_options.saturating_add(1);
        }
    }
    Ok(navdata)
}

/// Decodes one option into `navdata`; true when it was skipped.
fn decode_option(navdata: &mut Navdata, option: &RawOption<'_>) -> Result<bool, NavdataError> {
    match option.tag {
        tag::DEMO => navdata.demo = Some(read_layout(option)?),
        tag::TIME => navdata.time = Some(read_layout(option)?),
        tag::RAW_MEASURES => navdata.raw_measures = Some(read_layout(option)?),
        tag::PHYS_MEASURES => navdata.phys_measures = Some(read_layout(option)?),
        tag::GYROS_OFFSETS => navdata.gyros_offsets = Some(read_layout(option)?),
        tag::EULER_ANGLES => navdata.euler_angles = Some(read_layout(option)?),
        tag::PWM => navdata.pwm = Some(read_layout(option)?),
        tag::ALTITUDE => navdata.altitude = Some(read_layout(option)?),
        tag::WATCHDOG => navdata.watchdog = Some(read_layout(option)?),
        tag::PRESSURE_RAW => navdata.pressure_raw = Some(read_layout(option)?),
        tag::MAGNETO => navdata.magneto = Some(read_layout(option)?),
        tag::WIND_SPEED => navdata.wind_speed = Some(read_layout(option)?),
        tag::KALMAN_PRESSURE => navdata.kalman_pressure = Some(read_layout(option)?),
        tag::WIFI => navdata.wifi = Some(read_layout(option)?),
        // Tag 27's layout changed with the firmware (`docs/protocols/ardrone.md` §3.4): only the size tells which,
        // so only the two known sizes are decoded; zimmu_3000 (12 bytes) and others are opaque.
        tag::GPS => match option.size() {
            216 => navdata.gps = Some(Gps::Fw248(read_layout(option)?)),
            480 => navdata.gps = Some(Gps::Fw247(read_layout(option)?)),
            _ => return Ok(true),
        },
        _ => return Ok(true),
    }
    Ok(false)
}

/// Length of the packet [`encode`] writes for `navdata`, bytes.
pub fn encoded_len(navdata: &Navdata) -> usize {
    fn len<T: Layout>(option: &Option<T>) -> usize {
        option.as_ref().map_or(0, |_| usize::from(T::SIZE))
    }
    let gps = match navdata.gps {
        None => 0,
        Some(Gps::Fw248(_)) => usize::from(GpsFix::SIZE),
        Some(Gps::Fw247(_)) => usize::from(GpsFw247::SIZE),
    };
    HEADER_LEN
        + len(&navdata.demo)
        + len(&navdata.time)
        + len(&navdata.raw_measures)
        + len(&navdata.phys_measures)
        + len(&navdata.gyros_offsets)
        + len(&navdata.euler_angles)
        + len(&navdata.pwm)
        + len(&navdata.altitude)
        + len(&navdata.watchdog)
        + len(&navdata.pressure_raw)
        + len(&navdata.magneto)
        + len(&navdata.wind_speed)
        + len(&navdata.kalman_pressure)
        + len(&navdata.wifi)
        + gps
        + CHECKSUM_LEN
}

fn write_layout<T: Layout>(w: &mut Writer<'_>, option: &Option<T>) -> Option<()> {
    if let Some(value) = option {
        T::TAG.write(w)?;
        T::SIZE.write(w)?;
        value.write(w)?;
    }
    Some(())
}

/// Encodes `navdata` into the front of `out` (`docs/protocols/ardrone.md` §3.2): the header with
/// [`NAVDATA_HEADER`] and the vision flag as 1 or 0, every `Some` option in tag order with its
/// layout's size, then the checksum option; returns the length written. `option_count`,
/// `skipped_options` and `checksum` are ignored (decode computes them, see
/// [`Navdata::normalised`]). Floats are written bit for bit (NaN included).
pub fn encode(navdata: &Navdata, out: &mut [u8]) -> Result<usize, NavdataEncodeError> {
    let needed = encoded_len(navdata);
    let too_small = NavdataEncodeError::BufferTooSmall {
        needed,
        available: out.len(),
    };
    let Some((packet, _)) = out.split_at_mut_checked(needed) else {
        return Err(too_small);
    };
    let (body, cks) = packet
        .split_at_mut_checked(needed - CHECKSUM_LEN)
        .ok_or(too_small)?;
    write_body(navdata, &mut Writer { out: body }).ok_or(too_small)?;
    let sum = checksum(body);
    let mut w = Writer { out: cks };
    CHECKSUM_TAG
        .write(&mut w)
        .and_then(|()| (CHECKSUM_LEN as u16).write(&mut w))
        .and_then(|()| sum.write(&mut w))
        .ok_or(too_small)?;
    Ok(needed)
}

fn write_body(n: &Navdata, w: &mut Writer<'_>) -> Option<()> {
    NAVDATA_HEADER.write(w)?;
    n.state.0.write(w)?;
    n.sequence.write(w)?;
    u32::from(n.vision_defined).write(w)?;
    write_layout(w, &n.demo)?;
    write_layout(w, &n.time)?;
    write_layout(w, &n.raw_measures)?;
    write_layout(w, &n.phys_measures)?;
    write_layout(w, &n.gyros_offsets)?;
    write_layout(w, &n.euler_angles)?;
    write_layout(w, &n.pwm)?;
    write_layout(w, &n.altitude)?;
    write_layout(w, &n.watchdog)?;
    write_layout(w, &n.pressure_raw)?;
    write_layout(w, &n.magneto)?;
    write_layout(w, &n.wind_speed)?;
    write_layout(w, &n.kalman_pressure)?;
    write_layout(w, &n.wifi)?;
    match &n.gps {
        None => {}
        Some(Gps::Fw248(fix)) => write_layout(w, &Some(*fix))?,
        Some(Gps::Fw247(gps)) => write_layout(w, &Some(*gps))?,
    }
    Some(())
}
