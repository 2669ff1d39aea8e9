//! `[haptic] backend = "falcon" | "haply" | "rosbridge"`: the haptic emulators, which run on
//! threads of their own.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use tandem_hal::MonotonicClock;
use tandem_haptics::falcon::FalconConfig;
use tandem_haptics::haply::HaplyConfig;
use tandem_haptics::rosbridge::RosbridgeOmniConfig;
use tandem_haptics_emulator::falcon::{EmulatorPhase, FalconEmulator, FalconEmulatorConfig};
use tandem_haptics_emulator::haply::{EmulatedInverse3, HaplyEmulatorConfig, HaplyServiceEmulator};
use tandem_haptics_emulator::rosbridge::{MockRosbridge, MockRosbridgeConfig};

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
    /// rosbridge with a Phantom Omni.
    Rosbridge(MockRosbridge<MonotonicClock>),
}

impl HapticEmulator {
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
            HapticEmulator::Rosbridge(mock) => {
                let r = mock.record();
                HapticReport {
                    device: "rosbridge",
                    received: r.forces.len() as u64,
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
) -> Result<HapticEmulator, EmulateError> {
    let config = MockRosbridgeConfig {
        pose_topic: rosbridge.pose_topic.clone(),
        button_topic: rosbridge.button_topic.clone(),
        twist_topic: rosbridge.twist_topic.clone(),
        rate_hz: rosbridge.rate_hz,
        auto_publish: true,
        ..MockRosbridgeConfig::default()
    };
    let mock = MockRosbridge::bind(config, MonotonicClock::new()).map_err(|e| {
        EmulateError::start(EmulatedLink::Haptic, "rosbridge", "starting the server")(boxed(e))
    })?;
    rosbridge.url = mock.url();
    Ok(HapticEmulator::Rosbridge(mock))
}
