//! The configuration of an emulated drive: the node id and the values its objects take at boot.

use tandem_canopen::frame::NodeId;
use tandem_hal::InvalidConfig;

/// Increments/s^2: the largest acceleration limit, a 24-bit encoder's wheel at 60 000 rev/s^2.
const MAX_ACCELERATION: f64 = 1e12;

/// Configuration of an emulated drive.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct DriveEmulatorConfig {
    /// Node id, 1..=127.
    pub node: u8,
    /// 0x1008 device name (default "tandem CiA 402 drive emulator").
    pub device_name: String,
    /// 0x1009 hardware version (default "emulated").
    pub hardware_version: String,
    /// 0x100A software version (default the crate version).
    pub software_version: String,
    /// 0x1018 sub 1..4: vendor id, product code, revision, serial number (default an
    /// unassigned vendor 0x0000_0000, product 0x402, revision 1, serial = node id).
    pub identity: [u32; 4],
    /// 0x1017 heartbeat period at boot, ms (default 0: off until the master sets it).
    pub heartbeat_ms: u16,
    /// The wheel's acceleration limit while following the target, increments/s^2 (default
    /// 2 000 000).
    pub max_acceleration: f64,
    /// 0x6085 quick-stop deceleration at boot, increments/s^2 (default 4 000 000).
    pub quick_stop_deceleration: u32,
    /// 0x6080 max motor speed: the target velocity is clamped to it, increments/s (default
    /// 10 000 000).
    pub max_speed: u32,
}

impl DriveEmulatorConfig {
    /// The defaults for node `node`.
    pub fn new(node: u8) -> Self {
        DriveEmulatorConfig {
            node,
            device_name: "tandem CiA 402 drive emulator".to_string(),
            hardware_version: "emulated".to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            identity: [0, 0x402, 1, u32::from(node)],
            heartbeat_ms: 0,
            max_acceleration: 2_000_000.0,
            quick_stop_deceleration: 4_000_000,
            max_speed: 10_000_000,
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<NodeId, InvalidConfig> {
        let node = NodeId::new(self.node).map_err(|e| InvalidConfig::new("node", e.to_string()))?;
        tandem_hal::config::positive_at_most(
            "max_acceleration",
            self.max_acceleration,
            MAX_ACCELERATION,
            "increments/s^2",
            "an emulated CiA 402 drive",
        )?;
        if self.quick_stop_deceleration == 0 {
            return Err(InvalidConfig::new(
                "quick_stop_deceleration",
                "must be positive",
            ));
        }
        if self.max_speed == 0 || self.max_speed > i32::MAX as u32 {
            return Err(InvalidConfig::new(
                "max_speed",
                format!("must lie in 1..={}", i32::MAX),
            ));
        }
        Ok(node)
    }
}
