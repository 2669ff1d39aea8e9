#![doc = include_str!("../README.md")]
#![deny(missing_docs)]
//!
//! # The rig file
//!
//! Unknown keys are rejected; every error names the file and the dotted key
//! (`base.sim.max_linear_speed`), with the line and column where the file has them. The default
//! rig, simulated devices everywhere, is embedded in the binary ([`DEFAULT_RIG`]) and printed by
//! `tandem config print-default`.

mod compose;
pub mod devices;
pub mod estop;
pub mod pace;

pub use compose::{
    ConnectOptions, DeviceIdentity, Rig, RigClock, RigError, RigRuntime, SafeStopOptions, StopStep,
};

use std::path::{Path, PathBuf};

use serde::Deserialize;
use tandem_controller::config::ControllerConfig;
use tandem_controller::teleop::{DeviceLimits, Teleop};
use tandem_hal::JointLimits;

use tandem_sim::{
    InvalidConfig, SimBaseConfig, SimDrone, SimDroneConfig, SimHaptic, SimHapticConfig, SimLwr,
    SimLwrConfig, SimOmniBase, SimWorld,
};
use tandem_study::{StudyConfig, StudyRigConfig};

/// The default rig configuration, as embedded in the binary.
pub const DEFAULT_RIG: &str = include_str!("../../config/default-rig.toml");

/// The name the embedded default is reported under.
pub const DEFAULT_RIG_NAME: &str = "<embedded default rig>";

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{}: cannot read the configuration", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// The file is not valid TOML, has an unknown key, or a value of the wrong type.
    #[error("{}{}: {}", path.display(), location(*line, *column, key), message)]
    Parse {
        /// The file.
        path: PathBuf,
        /// The dotted key at fault (empty when the error is in the TOML syntax itself).
        key: String,
        /// 1-based line, where known.
        line: Option<usize>,
        /// 1-based column, where known.
        column: Option<usize>,
        /// What is wrong.
        message: String,
    },
    /// A value has the right type but cannot be used.
    #[error("{}: `{key}`: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The dotted key at fault.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

fn location(line: Option<usize>, column: Option<usize>, key: &str) -> String {
    let mut out = String::new();
    if let Some(line) = line {
        out.push_str(&format!(":{line}"));
        if let Some(column) = column {
            out.push_str(&format!(":{column}"));
        }
    }
    if !key.is_empty() {
        out.push_str(&format!(": `{key}`"));
    }
    out
}

impl ConfigError {
    /// The dotted key at fault, if the error is about one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Parse { key, .. } | ConfigError::Invalid { key, .. }
                if !key.is_empty() =>
            {
                Some(key)
            }
            _ => None,
        }
    }
}

/// Rig-wide settings (`[rig]`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct RigSection {
    /// A name for people and logs.
    pub name: String,
    /// The seed of every simulated device's noise (default 1).
    pub seed: u64,
}

impl Default for RigSection {
    fn default() -> Self {
        RigSection {
            name: "bmm1-sim".to_string(),
            seed: 1,
        }
    }
}

/// The backends a haptic device can use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum HapticBackend {
    /// [`SimHaptic`], configured by `[haptic.sim]`.
    #[default]
    Sim,
    /// A Novint Falcon on its serial port ([`tandem_haptics::falcon::Falcon`]), configured by
    /// `[haptic.falcon]`.
    Falcon,
    /// A Haply Inverse3 through its local service ([`tandem_haptics::haply::Haply`]),
    /// configured by `[haptic.haply]`.
    Haply,
    /// A Phantom Omni / Geomagic Touch through its ROS driver and rosbridge
    /// ([`tandem_haptics::rosbridge::RosbridgeOmni`]), configured by `[haptic.rosbridge]`.
    Rosbridge,
}

impl HapticBackend {
    /// The name as written in the rig file (`sim`).
    pub const fn as_str(self) -> &'static str {
        match self {
            HapticBackend::Sim => "sim",
            HapticBackend::Falcon => "falcon",
            HapticBackend::Haply => "haply",
            HapticBackend::Rosbridge => "rosbridge",
        }
    }
}

/// The backends a base can use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum BaseBackend {
    /// [`SimOmniBase`], configured by `[base.sim]`.
    #[default]
    Sim,
    /// CiA 402 drives on CANopen ([`tandem_canopen::CanOpenBase`]), configured by
    /// `[base.canopen]`.
    Canopen,
    /// CiA 402 drives on EtherCAT ([`tandem_ethercat::EthercatBase`]), configured by
    /// `[base.ethercat]`.
    Ethercat,
}

impl BaseBackend {
    /// The name as written in the rig file (`sim`).
    pub const fn as_str(self) -> &'static str {
        match self {
            BaseBackend::Sim => "sim",
            BaseBackend::Canopen => "canopen",
            BaseBackend::Ethercat => "ethercat",
        }
    }
}

/// The backends an arm can use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum ArmBackend {
    /// [`SimLwr`], configured by `[arm.sim]`.
    #[default]
    Sim,
    /// A KUKA LWR 4+ on FRI ([`tandem_fri::FriRemote`]), configured by `[arm.fri]`.
    Fri,
}

impl ArmBackend {
    /// The name as written in the rig file (`sim`).
    pub const fn as_str(self) -> &'static str {
        match self {
            ArmBackend::Sim => "sim",
            ArmBackend::Fri => "fri",
        }
    }
}

/// The backends a drone can use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum DroneBackend {
    /// [`SimDrone`], configured by `[drone.sim]`.
    #[default]
    Sim,
    /// A Parrot AR.Drone 2.0 ([`tandem_ardrone::ArDrone`]), configured by `[drone.ardrone]`.
    Ardrone,
}

impl DroneBackend {
    /// The name as written in the rig file (`sim`).
    pub const fn as_str(self) -> &'static str {
        match self {
            DroneBackend::Sim => "sim",
            DroneBackend::Ardrone => "ardrone",
        }
    }
}

/// `[haptic]`: the backend, and each backend's parameters in its own table, so that switching
/// a device between simulation and hardware is one key.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct HapticSection {
    /// Which backend (default `sim`).
    pub backend: HapticBackend,
    /// `[haptic.sim]`.
    pub sim: SimHapticConfig,
    /// `[haptic.falcon]`: the port, the firmware file, the mounting in `mo`, the timeouts.
    pub falcon: tandem_haptics::falcon::FalconConfig,
    /// `[haptic.haply]`: the service's URL, the device, the axes into `mo`, the timeouts.
    pub haply: tandem_haptics::haply::HaplyConfig,
    /// `[haptic.rosbridge]`: the server's URL, the topics, the transform into `mo`, the rates.
    pub rosbridge: tandem_haptics::rosbridge::RosbridgeOmniConfig,
}

/// `[base]`.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct BaseSection {
    /// Which backend (default `sim`).
    pub backend: BaseBackend,
    /// `[base.sim]`.
    pub sim: SimBaseConfig,
    /// `[base.canopen]`: the drives' node ids, the wheel layout and scaling, the bus timing and
    /// the limits.
    pub canopen: tandem_canopen::CanOpenBaseConfig,
    /// `[base.ethercat]`: the interface, the drives expected in chain order, the wheel layout
    /// and scaling, the cycle and the limits.
    pub ethercat: tandem_ethercat::EthercatBaseConfig,
}

/// `[arm]`.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct ArmSection {
    /// Which backend (default `sim`).
    pub backend: ArmBackend,
    /// `[arm.sim]`.
    pub sim: SimLwrConfig,
    /// `[arm.fri]`: the FRI remote's port, the KRC's address and the command parameters (also
    /// what `tandem fri monitor|hold` use with `--config`).
    pub fri: tandem_fri::FriRemoteConfig,
}

/// `[drone]`.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct DroneSection {
    /// Which backend (default `sim`).
    pub backend: DroneBackend,
    /// `[drone.sim]`.
    pub sim: SimDroneConfig,
    /// `[drone.ardrone]`: the real drone's address, ports and limits (also what `tandem drone`
    /// connects to with `--config`).
    pub ardrone: tandem_ardrone::ArDroneConfig,
}

/// A whole rig: every device and the rig-wide settings. Every section is optional and
/// defaults to the simulated rig.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct RigConfig {
    /// `[rig]`.
    pub rig: RigSection,
    /// `[haptic]`.
    pub haptic: HapticSection,
    /// `[base]`.
    pub base: BaseSection,
    /// `[arm]`.
    pub arm: ArmSection,
    /// `[drone]`.
    pub drone: DroneSection,
    /// `[controller]`: mapping, feedback, kinematics, CLIK, tracking, supervisor.
    pub controller: ControllerConfig,
    /// `[study]`: the virtual user study that `tandem sim` runs.
    pub study: StudyConfig,
    /// `[runtime]`: real-time scheduling, CPU pinning and memory locking of `tandem run`.
    pub runtime: tandem_io::RealtimeConfig,
    /// `[estop]`: the hardware E-stop of `tandem run` (none by default).
    pub estop: estop::EStopConfig,
}

/// Byte offset to 1-based line and column.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..offset.min(text.len())).unwrap_or("");
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before.len(), |nl| before.len() - nl - 1)
        + 1;
    (line, column)
}

/// Pulls the offending key out of serde's "unknown field `x`" message, so the reported key is
/// the full path to it.
fn unknown_field(message: &str) -> Option<&str> {
    let rest = message.strip_prefix("unknown field `")?;
    rest.split('`').next()
}

impl RigConfig {
    /// The embedded default rig.
    ///
    /// # Errors
    /// Only if the embedded file is broken (a test guards it).
    pub fn embedded_default() -> Result<Self, ConfigError> {
        Self::parse(DEFAULT_RIG, Path::new(DEFAULT_RIG_NAME))
    }

    /// Reads, parses and validates a configuration file. Relative paths inside it (a haptic
    /// recording) are resolved against the file's folder.
    ///
    /// # Errors
    /// [`ConfigError`] naming the file and the key.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut config = Self::parse(&text, path)?;
        if let (Some(folder), Some(recording)) =
            (path.parent(), &mut config.haptic.sim.input.recording)
            && recording.is_relative()
        {
            *recording = folder.join(&*recording);
        }
        Ok(config)
    }

    /// Parses and validates configuration text; `path` is only used in error messages.
    ///
    /// # Errors
    /// [`ConfigError`] naming `path` and the key.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let parse_error = |key: String, error: &toml::de::Error| {
            let (line, column) = match error.span() {
                Some(span) => {
                    let (l, c) = line_column(text, span.start);
                    (Some(l), Some(c))
                }
                None => (None, None),
            };
            ConfigError::Parse {
                path: path.to_path_buf(),
                key,
                line,
                column,
                message: error.message().trim().to_string(),
            }
        };
        let deserializer =
            toml::Deserializer::parse(text).map_err(|e| parse_error(String::new(), &e))?;
        let config: RigConfig = serde_path_to_error::deserialize(deserializer).map_err(|e| {
            let mut key = e.path().to_string();
            if key == "." {
                key.clear();
            }
            let inner = e.into_inner();
            // serde_path_to_error stops at the table holding the unknown key; name the key.
            if let Some(field) = unknown_field(inner.message())
                && key != field
                && !key.ends_with(&format!(".{field}"))
            {
                key = if key.is_empty() {
                    field.to_string()
                } else {
                    format!("{key}.{field}")
                };
            }
            parse_error(key, &inner)
        })?;
        config.validate().map_err(|e| ConfigError::Invalid {
            path: path.to_path_buf(),
            key: e.key,
            reason: e.reason,
        })?;
        Ok(config)
    }

    /// Checks every value of every section.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], with its full dotted key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        self.haptic
            .sim
            .validate()
            .map_err(|e| e.within("haptic.sim"))?;
        self.haptic
            .falcon
            .validate()
            .map_err(|e| e.within("haptic.falcon"))?;
        self.haptic
            .haply
            .validate()
            .map_err(|e| e.within("haptic.haply"))?;
        self.haptic
            .rosbridge
            .validate()
            .map_err(|e| e.within("haptic.rosbridge"))?;
        self.base.sim.validate().map_err(|e| e.within("base.sim"))?;
        self.base
            .canopen
            .validate()
            .map_err(|e| e.within("base.canopen"))?;
        self.base
            .ethercat
            .validate()
            .map_err(|e| e.within("base.ethercat"))?;
        self.arm.sim.validate().map_err(|e| e.within("arm.sim"))?;
        self.arm.fri.validate().map_err(|e| e.within("arm.fri"))?;
        self.drone
            .sim
            .validate()
            .map_err(|e| e.within("drone.sim"))?;
        self.drone
            .ardrone
            .validate()
            .map_err(|e| e.within("drone.ardrone"))?;
        self.controller
            .validate()
            .map_err(|e| e.within("controller"))?;
        self.study.validate().map_err(|e| e.within("study"))?;
        self.runtime.validate().map_err(|e| e.within("runtime"))?;
        self.estop.validate().map_err(|e| e.within("estop"))?;
        // The posture the CLIK pulls toward must be one the configured arm can take; the
        // controller refuses it too, but only once the devices are connected.
        self.arm_limits()
            .check_positions(&self.controller.clik.rest_posture)
            .map_err(|e| InvalidConfig::new("controller.clik.rest_posture", e))
    }

    /// The joint limits of the configured arm backend (rad, rad/s; the LWR 4+'s positions for
    /// every backend, its speeds scaled by the backend's `velocity_scale`).
    pub fn arm_limits(&self) -> JointLimits<7> {
        match self.arm.backend {
            ArmBackend::Sim => self.arm.sim.limits(),
            ArmBackend::Fri => self.arm.fri.limits(),
        }
    }

    /// Everything `tandem sim` and `tandem run` check before a device moves, without any
    /// hardware: [`RigConfig::validate`], the simulated devices of the `sim` tables
    /// ([`RigConfig::build_sim`]: recordings read, layouts built), the study's simulated rig with
    /// its controller (what `tandem sim` builds for a trial), and the controller on the limits
    /// of the configured devices (what `tandem run` builds once they are connected).
    /// `tandem config check --build` and `tandem sim` run it.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], with its full dotted key.
    pub fn check_buildable(&self) -> Result<(), InvalidConfig> {
        self.validate()?;
        self.build_sim()?;
        tandem_study::SimRig::new(&self.study_rig(), self.study.operator, self.rig.seed).map_err(
            |e| match e {
                tandem_study::TrialError::Config(e) => e,
                other => {
                    InvalidConfig::new("rig", format!("the simulated rig does not start: {other}"))
                }
            },
        )?;
        let limits = DeviceLimits {
            haptic: self.haptic.sim.info(),
            base: self.base.sim.limits(),
            arm: self.arm_limits(),
            camera: self.drone.sim.limits(),
        };
        Teleop::new(self.controller, limits)
            .map(|_| ())
            .map_err(|e| e.within("controller"))
    }

    /// One line per device naming its backend, for `tandem config check`.
    pub fn summary(&self) -> String {
        format!(
            "rig `{}` (seed {}, {} Hz): haptic {}, base {}, arm {}, drone {}",
            self.rig.name,
            self.rig.seed,
            self.controller.rate_hz,
            self.haptic.backend.as_str(),
            self.base.backend.as_str(),
            self.arm.backend.as_str(),
            self.drone.backend.as_str()
        )
    }

    /// The part of this rig a simulated trial of the study uses: every device's `sim` table,
    /// the controller and `[study]`.
    pub fn study_rig(&self) -> StudyRigConfig {
        let mut rig = StudyRigConfig::default();
        rig.haptic = self.haptic.sim.clone();
        rig.base = self.base.sim.clone();
        rig.arm = self.arm.sim.clone();
        rig.drone = self.drone.sim.clone();
        rig.controller = self.controller;
        rig.study = self.study.clone();
        rig
    }

    /// Builds the simulated devices of this rig on one world seeded by `rig.seed`.
    ///
    /// # Errors
    /// [`InvalidConfig`] with the full dotted key (for example an unreadable recording at
    /// `haptic.sim.input.recording`).
    pub fn build_sim(&self) -> Result<SimDevices, InvalidConfig> {
        let mut world = SimWorld::new(self.rig.seed);
        let haptic = world
            .add_configured_haptic(&self.haptic.sim)
            .map_err(|e| e.within("haptic.sim"))?;
        let base = world
            .add_base(&self.base.sim)
            .map_err(|e| e.within("base.sim"))?;
        let arm = world
            .add_lwr(&self.arm.sim)
            .map_err(|e| e.within("arm.sim"))?;
        let drone = world
            .add_drone(&self.drone.sim)
            .map_err(|e| e.within("drone.sim"))?;
        Ok(SimDevices {
            world,
            haptic,
            base,
            arm,
            drone,
        })
    }
}

/// The simulated devices of a rig, on their world.
#[derive(Debug)]
#[non_exhaustive]
pub struct SimDevices {
    /// The world stepping them.
    pub world: SimWorld,
    /// The haptic device.
    pub haptic: SimHaptic,
    /// The base.
    pub base: SimOmniBase,
    /// The arm.
    pub arm: SimLwr,
    /// The drone.
    pub drone: SimDrone,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_matches_the_code_defaults() {
        let parsed = RigConfig::embedded_default().unwrap();
        assert_eq!(parsed, RigConfig::default());
    }

    #[test]
    fn line_column_counts_from_one() {
        assert_eq!(line_column("ab\ncd", 0), (1, 1));
        assert_eq!(line_column("ab\ncd", 4), (2, 2));
        assert_eq!(line_column("ab", 99), (1, 3));
    }

    fn err(text: &str) -> ConfigError {
        RigConfig::parse(text, Path::new("rig.toml")).unwrap_err()
    }

    #[test]
    fn unknown_keys_are_named_with_their_full_path() {
        let e = err("[base.sim]\nmax_linear_speed = 1.0\nmax_speed = 2.0\n");
        assert_eq!(e.key(), Some("base.sim.max_speed"), "{e}");
        let text = e.to_string();
        assert!(
            text.starts_with("rig.toml:3:1: `base.sim.max_speed`: unknown field `max_speed`"),
            "{text}"
        );
        let e = err("[bsae]\n");
        assert_eq!(e.key(), Some("bsae"), "{e}");
        let e = err("[haptic.sim.input]\nsource = \"still\"\nloop = true\n");
        assert_eq!(e.key(), Some("haptic.sim.input.loop"), "{e}");
    }

    #[test]
    fn wrong_types_and_values_are_named() {
        let e = err("[drone.sim]\nmax_yaw_rate = \"fast\"\n");
        assert_eq!(e.key(), Some("drone.sim.max_yaw_rate"), "{e}");
        assert!(e.to_string().contains("rig.toml:2:"), "{e}");
        let e = err("[arm]\nbackend = \"kuka\"\n");
        assert_eq!(e.key(), Some("arm.backend"), "{e}");
        assert!(e.to_string().contains("unknown variant `kuka`"), "{e}");
        let e = err("[base.sim]\nmax_linear_acceleration = -1.0\n");
        assert!(matches!(e, ConfigError::Invalid { .. }));
        assert_eq!(e.key(), Some("base.sim.max_linear_acceleration"));
        assert_eq!(
            e.to_string(),
            "rig.toml: `base.sim.max_linear_acceleration`: must be a positive number, got -1"
        );
        let e = err("[controller]\nrate_hz = 0\n");
        assert_eq!(e.key(), Some("controller.rate_hz"), "{e}");
        let e = err("[controller.mapping]\nbubble_radius = -0.05\n");
        assert_eq!(e.key(), Some("controller.mapping.bubble_radius"), "{e}");
        let e = err("[controller.clik.pseudoinverse]\nkind = \"damped\"\ndamping = \"x\"\n");
        assert!(
            e.key()
                .is_some_and(|k| k.starts_with("controller.clik.pseudoinverse")),
            "{e}"
        );
        let e = err("[haptic.sim.input]\nsource = \"recording\"\n");
        assert_eq!(e.key(), Some("haptic.sim.input.recording"), "{e}");
        let e = err("[rig\n");
        assert_eq!(e.key(), None);
        assert!(e.to_string().starts_with("rig.toml:1:"), "{e}");
    }

    #[test]
    fn a_rest_posture_outside_the_arm_limits_is_refused_before_any_device_is_built() {
        // Joint 4 (A3) of the LWR 4+ stops at 120 deg, 2.094 rad (`docs/protocols/fri.md` §4.2).
        let text = "[controller.clik]\nrest_posture = [0.0, 0.5, 0.0, 2.5, 0.0, 1.0, 0.0]\n";
        let e = err(text);
        assert_eq!(e.key(), Some("controller.clik.rest_posture"), "{e}");
        let e = err(&format!("[arm]\nbackend = \"fri\"\n{text}"));
        assert_eq!(e.key(), Some("controller.clik.rest_posture"), "{e}");
    }

    #[test]
    fn the_default_rig_is_buildable() {
        RigConfig::default().check_buildable().unwrap();
    }

    #[test]
    fn check_buildable_runs_what_the_sim_builds() {
        // A recording that does not exist is a valid path; only building the devices reads it.
        let mut config = RigConfig::default();
        config.haptic.sim.input.source = tandem_sim::InputSource::Recording;
        config.haptic.sim.input.recording = Some(PathBuf::from("/nonexistent/stylus.csv"));
        let e = config.check_buildable().unwrap_err();
        assert_eq!(e.key, "haptic.sim.input.recording", "{e}");
    }

    #[test]
    fn empty_file_is_the_default_rig() {
        assert_eq!(
            RigConfig::parse("", Path::new("x")).unwrap(),
            RigConfig::default()
        );
    }
}
