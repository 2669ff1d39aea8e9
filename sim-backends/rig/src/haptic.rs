//! `[haptic] backend = "falcon" | "haply" | "rosbridge"`: the haptic emulators, which run on
//! threads of their own.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use tandem_hal::{Buttons, MonotonicClock};
use tandem_haptics::falcon::FalconConfig;
use tandem_haptics::haply::HaplyConfig;
use tandem_haptics::rosbridge::RosbridgeOmniConfig;
use tandem_haptics_emulator::falcon::{EmulatorPhase, FalconEmulator, FalconEmulatorConfig};
use tandem_haptics_emulator::haply::{EmulatedInverse3, HaplyEmulatorConfig, HaplyServiceEmulator};
use tandem_haptics_emulator::rosbridge::{MockRosbridge, MockRosbridgeConfig, StylusState};

use crate::report::HapticReport;
use crate::{EmulateError, EmulatedLink, boxed};

/// Size of the firmware blob the emulated Falcon expects, bytes.
const FIRMWARE_LEN: u32 = 1024;

/// Numbers the firmware files of the rigs started by this process.
static FIRMWARE_FILES: AtomicU64 = AtomicU64::new(0);

/// The firmware blob written for the driver, removed when dropped.
#[derive(Debug)]
pub(crate) struct FirmwareFile(PathBuf);

impl Drop for FirmwareFile {
    fn drop(&mut self) {
        // Already gone is fine: the temporary folder may have been cleaned.
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The haptic emulator.
pub(crate) enum HapticEmulator {
    /// The Falcon on a pseudo-terminal, its firmware file.
    Falcon {
        /// Dropped first: the terminal closes before the file goes.
        emulator: FalconEmulator,
        _firmware: FirmwareFile,
    },
    /// The Haply Inverse Service.
    Haply(HaplyServiceEmulator),
    /// rosbridge with a Phantom Omni, and how the driver maps its frame into `mo`.
    Rosbridge {
        /// The server.
        mock: MockRosbridge<MonotonicClock>,
        /// The ROS frame in `mo` (`[haptic.rosbridge] transform`).
        t_mo_ros: Isometry3<f64>,
        /// The tip's rotation in the stylus (`tip_rpy`).
        r_tip: UnitQuaternion<f64>,
        /// `position_scale`.
        scale: f64,
    },
}

impl HapticEmulator {
    /// Puts the emulated stylus at `pose` (of `mi` in `mo`, as the driver will report it) with
    /// `buttons` (primary = the grey deadman). Only the rosbridge Omni has a 6-DoF stylus to
    /// hold; false for the others.
    pub(crate) fn hold_stylus(&self, pose: &Isometry3<f64>, buttons: Buttons) -> bool {
        let HapticEmulator::Rosbridge {
            mock,
            t_mo_ros,
            r_tip,
            scale,
        } = self
        else {
            return false;
        };
        // The inverse of the driver's mapping into `mo` (`docs/protocols/haptics.md` §2.1):
        // pose = T_mo_ros * (scale * p, q * r_tip).
        let tip = t_mo_ros.inverse() * pose;
        mock.set_stylus(StylusState {
            position: tip.translation.vector / *scale,
            velocity: Vector3::zeros(),
            orientation: tip.rotation * r_tip.inverse(),
            grey: buttons.primary,
            white: buttons.secondary,
        });
        true
    }

    /// The newest force the driver rendered, N in `mo` (rosbridge only).
    pub(crate) fn rendered_force(&self) -> Option<Vector3<f64>> {
        match self {
            HapticEmulator::Rosbridge { mock, t_mo_ros, .. } => {
                mock.last_force().map(|f| t_mo_ros.rotation * f)
            }
            _ => None,
        }
    }

    pub(crate) fn report(&self) -> HapticReport {
        match self {
            HapticEmulator::Falcon { emulator, .. } => {
                let s = emulator.state();
                HapticReport {
                    device: "falcon",
                    received: s.packets + s.malformed,
                    sent: s.packets,
                    connected: s.phase == EmulatorPhase::Normal,
                    killed: false,
                }
            }
            HapticEmulator::Haply(emulator) => {
                let s = emulator.stats();
                HapticReport {
                    device: "haply",
                    received: s.messages_received,
                    sent: s.frames_sent,
                    connected: s.connected,
                    killed: false,
                }
            }
            HapticEmulator::Rosbridge { mock, .. } => {
                let r = mock.record();
                HapticReport {
                    device: "rosbridge",
                    received: r.forces_received,
                    sent: r.poses_published + r.buttons_published,
                    connected: r.open_connections > 0,
                    killed: false,
                }
            }
        }
    }
}

/// A Falcon on a pseudo-terminal; `falcon.port` and `falcon.firmware` point at it.
pub(crate) fn falcon(falcon: &mut FalconConfig) -> Result<HapticEmulator, EmulateError> {
    // The real firmware is Novint's and never shipped: the emulator takes any blob.
    let blob: Vec<u8> = (0..FIRMWARE_LEN).map(|i| (i * 7 + 3) as u8).collect();
    let n = FIRMWARE_FILES.fetch_add(1, Ordering::Relaxed);
    let path = std::env::temp_dir().join(format!(
        "tandem-rig-emulator-falcon-{}-{n}.bin",
        std::process::id()
    ));
    std::fs::write(&path, &blob).map_err(|e| {
        EmulateError::start(
            EmulatedLink::Haptic,
            "falcon",
            format!("writing the firmware to {}", path.display()),
        )(boxed(e))
    })?;
    let firmware = FirmwareFile(path);
    let emulator = FalconEmulator::bind(FalconEmulatorConfig::new(blob)).map_err(|e| {
        EmulateError::start(EmulatedLink::Haptic, "falcon", "opening a pseudo-terminal")(boxed(e))
    })?;
    falcon.port = emulator.path().to_string();
    falcon.firmware = firmware.0.clone();
    Ok(HapticEmulator::Falcon {
        emulator,
        _firmware: firmware,
    })
}

/// The Haply Inverse Service with the Inverse3 `haply` asks for, its cursor resting at the
/// `mo` origin; `haply.url` points at it.
pub(crate) fn haply(haply: &mut HaplyConfig) -> Result<HapticEmulator, EmulateError> {
    let mut config = HaplyEmulatorConfig::default();
    let device_id = haply
        .device_id
        .clone()
        .or_else(|| config.devices.first().map(|d| d.device_id.clone()))
        .unwrap_or_else(|| "049D".to_string());
    config.devices = vec![EmulatedInverse3 {
        device_id: device_id.clone(),
        position: haply.origin,
    }];
    let emulator = HaplyServiceEmulator::bind(config).map_err(|e| {
        EmulateError::start(EmulatedLink::Haptic, "haply", "starting the service")(boxed(e))
    })?;
    haply.url = emulator.url();
    haply.device_id = Some(device_id);
    haply.device_index = None;
    Ok(HapticEmulator::Haply(emulator))
}

/// A rosbridge server publishing a still Phantom Omni on the topics `rosbridge` names;
/// `rosbridge.url` points at it.
pub(crate) fn rosbridge(
    rosbridge: &mut RosbridgeOmniConfig,
    clock: MonotonicClock,
) -> Result<HapticEmulator, EmulateError> {
    let config = MockRosbridgeConfig {
        pose_topic: rosbridge.pose_topic.clone(),
        button_topic: rosbridge.button_topic.clone(),
        twist_topic: rosbridge.twist_topic.clone(),
        rate_hz: rosbridge.rate_hz,
        auto_publish: true,
        ..MockRosbridgeConfig::default()
    };
    let mock = MockRosbridge::bind(config, clock).map_err(|e| {
        EmulateError::start(EmulatedLink::Haptic, "rosbridge", "starting the server")(boxed(e))
    })?;
    rosbridge.url = mock.url();
    let [roll, pitch, yaw] = rosbridge.tip_rpy;
    Ok(HapticEmulator::Rosbridge {
        mock,
        t_mo_ros: rosbridge.transform.isometry(),
        r_tip: UnitQuaternion::from_euler_angles(roll, pitch, yaw),
        scale: rosbridge.position_scale,
    })
}
