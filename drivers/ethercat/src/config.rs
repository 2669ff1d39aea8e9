//! The configuration of [`EthercatBase`](crate::EthercatBase) (TOML section
//! `[base.ethercat]` of a rig file).

use core::time::Duration;

use serde::Deserialize;
use tandem_cia402::Scaling;
use tandem_drivetrain::DriveTrainSpec;
use tandem_hal::BaseLimits;
use tandem_hal::config::{InvalidConfig, positive};
use tandem_hal::wheels::WheelLayout;

/// Elmo Motion Control's EtherCAT vendor id (`docs/protocols/ethercat.md` §3.4).
pub const ELMO_VENDOR_ID: u32 = 0x0000_009A;
/// The Elmo Gold product code the default configuration expects.
pub const ELMO_GOLD_PRODUCT: u32 = 0x0003_0924;

/// The identity one wheel's SubDevice must have (SII words 0x0008..0x000F), checked at start-up
/// before anything is written to it.
#[derive(Clone, Debug, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpectedDrive {
    /// Vendor id (default Elmo, 0x9A).
    #[serde(default = "default_vendor")]
    pub vendor_id: u32,
    /// Product code (default Elmo Gold, 0x00030924).
    #[serde(default = "default_product")]
    pub product_code: u32,
    /// Revision, when it must match (default: any).
    #[serde(default)]
    pub revision: Option<u32>,
    /// Serial number, when it must match (default: any; set it to pin each wheel to its drive).
    #[serde(default)]
    pub serial: Option<u32>,
}

fn default_vendor() -> u32 {
    ELMO_VENDOR_ID
}

fn default_product() -> u32 {
    ELMO_GOLD_PRODUCT
}

impl Default for ExpectedDrive {
    fn default() -> Self {
        ExpectedDrive {
            vendor_id: ELMO_VENDOR_ID,
            product_code: ELMO_GOLD_PRODUCT,
            revision: None,
            serial: None,
        }
    }
}

impl ExpectedDrive {
    /// Whether a SubDevice with this identity is the drive expected.
    pub fn matches(&self, vendor_id: u32, product_code: u32, revision: u32, serial: u32) -> bool {
        self.vendor_id == vendor_id
            && self.product_code == product_code
            && self.revision.is_none_or(|r| r == revision)
            && self.serial.is_none_or(|s| s == serial)
    }
}

/// How the drives' cycles are tied to the master's (`docs/protocols/ethercat.md` §2.4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SyncMode {
    /// DC SYNC0 when every drive supports it (enhanced DC sync in its 0x0008), free run
    /// otherwise. The default.
    #[default]
    Auto,
    /// Distributed-clock SYNC0 at the cycle period: every drive samples and applies its
    /// process data on the same pulse, and the master sends `sync0_shift` after it. Start-up
    /// fails when a drive cannot.
    DcSync0,
    /// Free run (SM-synchronous): each drive cycles when its outputs arrive. Some drives refuse
    /// OP in the cyclic synchronous modes without SYNC0 (AL status code 0x0030).
    FreeRun,
}

impl SyncMode {
    /// The name the rig file uses (`auto`, `dc-sync0`, `free-run`).
    pub fn name(self) -> &'static str {
        match self {
            SyncMode::Auto => "auto",
            SyncMode::DcSync0 => "dc-sync0",
            SyncMode::FreeRun => "free-run",
        }
    }
}

impl core::fmt::Display for SyncMode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// One wheel given explicitly, in the base frame (`wheels`).
pub use tandem_hal::Wheel as WheelConfig;

/// Configuration of the EtherCAT omni base: one CiA 402 drive per wheel, the SubDevices in
/// chain order being the wheels in order. Defaults are a plausible BMM1-sized base (its own
/// figures are not published, `docs/protocols/cia402.md` §2) with three Elmo Gold drives.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct EthercatBaseConfig {
    /// Network interface of the EtherCAT line (default "eth0"); the process needs CAP_NET_RAW.
    pub interface: String,
    /// The drives expected, in chain order = wheel order (default three Elmo Gold).
    pub drives: Vec<ExpectedDrive>,
    /// Distance of the evenly spaced wheels from the centre, m (default 0.35), when `wheels`
    /// is empty.
    pub wheel_distance: f64,
    /// Radius of the evenly spaced wheels, m (default 0.1), when `wheels` is empty.
    pub wheel_radius: f64,
    /// An explicit wheel layout, one per drive; replaces the evenly spaced one when not empty.
    pub wheels: Vec<WheelConfig>,
    /// Wheels whose drive counts the other way (empty: none; else one flag per drive).
    pub invert: Vec<bool>,
    /// Encoder increments per motor revolution (default 4096).
    pub encoder_counts_per_rev: f64,
    /// Motor revolutions per wheel revolution (default 20).
    pub gear_ratio: f64,
    /// Process-data cycle period, s (default 0.001), 0.000125..=0.1.
    pub cycle_period: f64,
    /// How long one frame may take to come back, s (default 0.03, ethercrab's default).
    pub pdu_timeout: f64,
    /// How long an AL state change may take, s (default 5).
    pub state_timeout: f64,
    /// How long a drive may take to answer an SDO, s (default 1).
    pub mailbox_timeout: f64,
    /// How long one SII EEPROM access may keep the ESC busy, s (default 0.05). ethercrab's own
    /// 10 ms leaves no room for a stall of the machine running the master (or an emulator)
    /// during discovery; SOEM allows 20 ms; a real ESC needs tens of microseconds per word.
    pub eeprom_timeout: f64,
    /// Static drift-compensation frames sent to the DC reference at start-up (default 10 000,
    /// ethercrab's default; 0 skips them).
    pub dc_sync_iterations: u32,
    /// How the drives' cycles are synchronised (default `auto`).
    pub sync: SyncMode,
    /// With SYNC0: when the master sends its frame, s after the pulse (default 0.0005, half the
    /// default cycle, the largest margin both ways); 0 <= shift < `cycle_period`.
    pub sync0_shift: f64,
    /// With SYNC0: how far ahead of the system time the first pulse is set, s (default 0.1);
    /// 0 < delay <= 4.
    pub dc_start_delay: f64,
    /// Largest planar speed, m/s (default 1.0).
    pub max_linear_speed: f64,
    /// Largest yaw rate, rad/s (default 1.0).
    pub max_angular_speed: f64,
    /// Largest planar acceleration of the commanded ramp, m/s^2 (default 1.0).
    pub max_linear_acceleration: f64,
    /// Largest yaw acceleration of the commanded ramp, rad/s^2 (default 2.0).
    pub max_angular_acceleration: f64,
    /// Deceleration of the wheel rims in a quick stop, m/s^2 (default 2.0), written to each
    /// drive's 0x6085 in increments/s^2.
    pub quick_stop_deceleration: f64,
    /// How long a twist stands without a new `set_twist`, s (default 0.1), 0 < t <= 1: past
    /// it the base ramps to zero at its decelerations and holds until the next one.
    #[serde(default = "tandem_drivetrain::default_command_timeout")]
    pub command_timeout: f64,
    /// Each drive's sync-manager (process-data) watchdog, s (default 0.1): a drive that gets
    /// no outputs for this long leaves OP for SAFE-OP with AL status code 0x001B and stops
    /// its wheel. More than two `cycle_period`s, at most 6.5535 s; set to a whole number of
    /// 100 us watchdog increments (`docs/protocols/ethercat.md` §3.8).
    #[serde(default = "default_sm_watchdog")]
    pub sm_watchdog: f64,
}

fn default_sm_watchdog() -> f64 {
    0.1
}

/// The watchdog divider the bring-up writes to 0x0400: 2498, so that one watchdog increment
/// is (2498 + 2) x 40 ns = 100 us (`docs/protocols/ethercat.md` §3.8).
pub const WATCHDOG_DIVIDER: u16 = 2498;
/// One watchdog increment at [`WATCHDOG_DIVIDER`], s.
pub const WATCHDOG_INCREMENT: f64 = 100e-6;

impl Default for EthercatBaseConfig {
    fn default() -> Self {
        EthercatBaseConfig {
            interface: "eth0".to_string(),
            drives: vec![ExpectedDrive::default(); 3],
            wheel_distance: 0.35,
            wheel_radius: 0.1,
            wheels: Vec::new(),
            invert: Vec::new(),
            encoder_counts_per_rev: 4096.0,
            gear_ratio: 20.0,
            cycle_period: 0.001,
            pdu_timeout: 0.03,
            state_timeout: 5.0,
            mailbox_timeout: 1.0,
            eeprom_timeout: 0.05,
            dc_sync_iterations: 10_000,
            sync: SyncMode::Auto,
            sync0_shift: 0.0005,
            dc_start_delay: 0.1,
            max_linear_speed: 1.0,
            max_angular_speed: 1.0,
            max_linear_acceleration: 1.0,
            max_angular_acceleration: 2.0,
            quick_stop_deceleration: 2.0,
            command_timeout: tandem_drivetrain::default_command_timeout(),
            sm_watchdog: default_sm_watchdog(),
        }
    }
}

/// A validated configuration, in the units the driver works in.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Settings {
    pub drives: Vec<ExpectedDrive>,
    pub layout: WheelLayout,
    pub signs: Vec<f64>,
    pub scaling: Scaling,
    pub cycle_period: Duration,
    pub pdu_timeout: Duration,
    pub state_timeout: Duration,
    pub mailbox_timeout: Duration,
    pub eeprom_timeout: Duration,
    pub dc_sync_iterations: u32,
    pub sync: SyncMode,
    pub sync0_shift: Duration,
    pub dc_start_delay: Duration,
    pub limits: BaseLimits,
    /// 0x6085 per wheel, increments/s^2.
    pub quick_stop_counts: Vec<u32>,
    pub command_timeout: Duration,
    /// 0x0420 per drive: the SM watchdog in increments of [`WATCHDOG_INCREMENT`].
    pub sm_watchdog_increments: u16,
}

fn seconds(key: &str, value: f64) -> Result<Duration, InvalidConfig> {
    positive(key, value)?;
    Duration::try_from_secs_f64(value)
        .map_err(|e| InvalidConfig::new(key, format!("not a duration: {e}")))
}

impl EthercatBaseConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key (`drives`, `wheels`, `cycle_period`, ...).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, non_negative_at_most as nn};
        // The drive train (layout, encoder, gear, limits) first, as a rig file lists it.
        self.drive_train_spec().check_bounds()?;
        for (key, value) in [
            ("pdu_timeout", self.pdu_timeout),
            ("state_timeout", self.state_timeout),
            ("mailbox_timeout", self.mailbox_timeout),
            ("eeprom_timeout", self.eeprom_timeout),
        ] {
            nn(key, value, b::TIMEOUT, "s", "an EtherCAT timing")?;
        }
        tandem_hal::config::count_at_most(
            "dc_sync_iterations",
            u64::from(self.dc_sync_iterations),
            b::ATTEMPTS,
            "DC drift compensation",
        )?;
        self.settings().map(|_| ())
    }

    /// The wheel layout this configuration describes.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `wheels` (or `wheel_radius`) when the layout is unusable, or
    /// `wheels` when it has not one wheel per drive.
    pub fn layout(&self) -> Result<WheelLayout, InvalidConfig> {
        self.drive_train_spec().layout()
    }

    fn drive_train_spec(&self) -> DriveTrainSpec<'_> {
        tandem_drivetrain::drive_train_spec!(self, "drives", self.drives.len())
    }

    pub(crate) fn settings(&self) -> Result<Settings, InvalidConfig> {
        let train = self.drive_train_spec().build()?;
        if self.interface.is_empty() {
            return Err(InvalidConfig::new("interface", "empty: name the NIC"));
        }
        let cycle_period = seconds("cycle_period", self.cycle_period)?;
        if cycle_period < Duration::from_micros(125) || cycle_period > Duration::from_millis(100) {
            return Err(InvalidConfig::new(
                "cycle_period",
                format!("must be 0.000125..=0.1 s, got {}", self.cycle_period),
            ));
        }
        let sync0_shift = Duration::try_from_secs_f64(self.sync0_shift)
            .ok()
            .filter(|shift| *shift < cycle_period)
            .ok_or_else(|| {
                InvalidConfig::new(
                    "sync0_shift",
                    format!(
                        "must be 0 <= shift < cycle_period ({} s), got {}",
                        self.cycle_period, self.sync0_shift
                    ),
                )
            })?;
        let dc_start_delay = seconds("dc_start_delay", self.dc_start_delay)?;
        if dc_start_delay > Duration::from_secs(4) {
            // ethercrab writes it as u32 nanoseconds.
            return Err(InvalidConfig::new(
                "dc_start_delay",
                format!("must be at most 4 s, got {}", self.dc_start_delay),
            ));
        }
        Ok(Settings {
            drives: self.drives.clone(),
            layout: train.layout,
            signs: train.signs,
            scaling: train.scaling,
            cycle_period,
            pdu_timeout: seconds("pdu_timeout", self.pdu_timeout)?,
            state_timeout: seconds("state_timeout", self.state_timeout)?,
            mailbox_timeout: seconds("mailbox_timeout", self.mailbox_timeout)?,
            eeprom_timeout: seconds("eeprom_timeout", self.eeprom_timeout)?,
            dc_sync_iterations: self.dc_sync_iterations,
            sync: self.sync,
            sync0_shift,
            dc_start_delay,
            limits: train.limits,
            quick_stop_counts: train.quick_stop_counts,
            command_timeout: self.drive_train_spec().command_timeout()?,
            sm_watchdog_increments: self.sm_watchdog_increments(cycle_period)?,
        })
    }

    /// `sm_watchdog` as 0x0420 increments, checked against the cycle period.
    fn sm_watchdog_increments(&self, cycle_period: Duration) -> Result<u16, InvalidConfig> {
        let value = self.sm_watchdog;
        positive("sm_watchdog", value)?;
        let increments = (value / WATCHDOG_INCREMENT).round();
        if !(1.0..=f64::from(u16::MAX)).contains(&increments) {
            return Err(InvalidConfig::new(
                "sm_watchdog",
                format!("must be 0.0001..=6.5535 s (0x0420 counts 100 us), got {value}"),
            ));
        }
        if value <= 2.0 * cycle_period.as_secs_f64() {
            return Err(InvalidConfig::new(
                "sm_watchdog",
                format!(
                    "must exceed two cycle periods ({} s), or every late frame trips it, got {value}",
                    2.0 * cycle_period.as_secs_f64()
                ),
            ));
        }
        Ok(increments as u16)
    }
}
