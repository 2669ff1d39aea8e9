//! The configuration of [`CanOpenBase`](crate::CanOpenBase) (TOML section
//! `[base.canopen]` of a rig file).

use core::time::Duration;

use serde::Deserialize;
use tandem_cia402::Scaling;
use tandem_drivetrain::DriveTrainSpec;
use tandem_hal::BaseLimits;
use tandem_hal::config::{InvalidConfig, positive};
use tandem_hal::wheels::WheelLayout;

use crate::frame::NodeId;

/// One wheel given explicitly, in the base frame (`wheels`).
pub use tandem_hal::Wheel as WheelConfig;

/// Configuration of the CANopen omni base: one CiA 402 drive per wheel. Defaults are a
/// plausible BMM1-sized base (its own figures are not published, `docs/protocols/cia402.md` §2) and
/// CiA 301 practice.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct CanOpenBaseConfig {
    /// The SocketCAN interface of the bus (default `"can0"`), used unless `udp_peer` is set.
    pub interface: String,
    /// A UDP-encapsulated bus instead of SocketCAN: the address of its peer (`tandem canopen
    /// emulate`, or a CAN-to-UDP gateway), for example `"127.0.0.1:15000"` (default none).
    pub udp_peer: Option<std::net::SocketAddr>,
    /// Node ids of the wheel drives, in wheel order (default `[1, 2, 3]`), 1..=127, distinct.
    pub nodes: Vec<u8>,
    /// Distance of the evenly spaced wheels from the centre, m (default 0.35), when `wheels`
    /// is empty.
    pub wheel_distance: f64,
    /// Radius of the evenly spaced wheels, m (default 0.1), when `wheels` is empty.
    pub wheel_radius: f64,
    /// An explicit wheel layout, one per node; replaces the evenly spaced one when not empty.
    pub wheels: Vec<WheelConfig>,
    /// Wheels whose drive counts the other way (empty: none; else one flag per node).
    pub invert: Vec<bool>,
    /// Encoder increments per motor revolution (default 4096).
    pub encoder_counts_per_rev: f64,
    /// Motor revolutions per wheel revolution (default 20).
    pub gear_ratio: f64,
    /// SYNC period: one RPDO per drive, then SYNC, every period, s (default 0.01).
    pub sync_period: f64,
    /// Heartbeat period written to each drive's 0x1017, s, in whole milliseconds 1..=65535
    /// (default 0.05).
    pub heartbeat_period: f64,
    /// Heartbeat silence after which a drive is lost, s (default 0.15); more than
    /// `heartbeat_period`.
    pub heartbeat_timeout: f64,
    /// How long an SDO response may take, s (default 0.1).
    pub sdo_timeout: f64,
    /// Time before a drive whose configuration failed is configured again, s (default 1.0).
    pub retry_delay: f64,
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
    /// The master's own node id, 1..=127 and none of `nodes` (default 127): its heartbeat goes
    /// out on 0x700 + this id and each drive's 0x1016 consumes it.
    #[serde(default = "default_master_node")]
    pub master_node: u8,
    /// Period of the master's heartbeat, s, in whole milliseconds (default 0.02); less than
    /// `consumer_heartbeat_time`.
    #[serde(default = "default_master_heartbeat_period")]
    pub master_heartbeat_period: f64,
    /// The master heartbeat's silence after which each drive quick-stops (0x1016 consumer
    /// heartbeat time with 0x6007 = 3, EMCY 0x8130), s, in whole milliseconds 1..=65535
    /// (default 0.1).
    #[serde(default = "default_consumer_heartbeat_time")]
    pub consumer_heartbeat_time: f64,
    /// The RPDO silence after which each drive quick-stops (RPDO1 event timer 0x1400 sub 5,
    /// EMCY 0x8250; written only to drives that have it), s, in whole milliseconds
    /// 1..=65535 and more than `sync_period` (default 0.1).
    #[serde(default = "default_rpdo_timeout")]
    pub rpdo_timeout: f64,
    /// How long a twist stands without a new `set_twist`, s (default 0.1), 0 < t <= 1: past
    /// it the base ramps to zero at its decelerations and holds until the next one.
    #[serde(default = "tandem_drivetrain::default_command_timeout")]
    pub command_timeout: f64,
}

fn default_master_node() -> u8 {
    127
}

fn default_master_heartbeat_period() -> f64 {
    0.02
}

fn default_consumer_heartbeat_time() -> f64 {
    0.1
}

fn default_rpdo_timeout() -> f64 {
    0.1
}

impl Default for CanOpenBaseConfig {
    fn default() -> Self {
        CanOpenBaseConfig {
            interface: "can0".to_string(),
            udp_peer: None,
            nodes: vec![1, 2, 3],
            wheel_distance: 0.35,
            wheel_radius: 0.1,
            wheels: Vec::new(),
            invert: Vec::new(),
            encoder_counts_per_rev: 4096.0,
            gear_ratio: 20.0,
            sync_period: 0.01,
            heartbeat_period: 0.05,
            heartbeat_timeout: 0.15,
            sdo_timeout: 0.1,
            retry_delay: 1.0,
            max_linear_speed: 1.0,
            max_angular_speed: 1.0,
            max_linear_acceleration: 1.0,
            max_angular_acceleration: 2.0,
            quick_stop_deceleration: 2.0,
            master_node: default_master_node(),
            master_heartbeat_period: default_master_heartbeat_period(),
            consumer_heartbeat_time: default_consumer_heartbeat_time(),
            rpdo_timeout: default_rpdo_timeout(),
            command_timeout: tandem_drivetrain::default_command_timeout(),
        }
    }
}

/// A validated configuration, in the units the master works in.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Settings {
    pub nodes: Vec<NodeId>,
    pub layout: WheelLayout,
    pub signs: Vec<f64>,
    pub scaling: Scaling,
    pub sync_period: Duration,
    pub heartbeat_ms: u16,
    pub heartbeat_timeout: Duration,
    pub sdo_timeout: Duration,
    pub retry_delay: Duration,
    pub limits: BaseLimits,
    /// 0x6085 per wheel, increments/s^2.
    pub quick_stop_counts: Vec<u32>,
    pub master_node: NodeId,
    pub master_heartbeat: Duration,
    pub consumer_heartbeat_ms: u16,
    pub rpdo_timeout_ms: u16,
    /// Past it without a new twist the base ramps to rest (`DriveTrainCore`).
    pub command_timeout: Duration,
}

/// `value` s as whole milliseconds 1..=65535 (the u16 ms of 0x1016, 0x1017 and 0x1400 sub 5).
fn whole_ms(key: &str, value: f64, object: &str) -> Result<u16, InvalidConfig> {
    let d = seconds(key, value)?;
    let ms = d.as_secs_f64() * 1000.0;
    if (ms - ms.round()).abs() > 1e-6 || !(1.0..=65535.0).contains(&ms.round()) {
        return Err(InvalidConfig::new(
            key,
            format!("{object} holds whole milliseconds 1..=65535, got {value} s"),
        ));
    }
    // Checked above: a whole number in 1..=65535.
    Ok(ms.round() as u16)
}

fn seconds(key: &str, value: f64) -> Result<Duration, InvalidConfig> {
    positive(key, value)?;
    Duration::try_from_secs_f64(value)
        .map_err(|e| InvalidConfig::new(key, format!("not a duration: {e}")))
}

impl CanOpenBaseConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key (`nodes`, `wheels`, `gear_ratio`,
    /// `sync_period`, `heartbeat_timeout`, ...).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        if self.udp_peer.is_none() && self.interface.trim().is_empty() {
            return Err(InvalidConfig::new(
                "interface",
                "must name a SocketCAN interface (or set `udp_peer`)",
            ));
        }
        if let Some(peer) = self.udp_peer {
            tandem_hal::config::port_nonzero("udp_peer", peer.port())?;
        }
        use tandem_hal::config::{bounds as b, non_negative_at_most as nn};
        // The drive train (layout, encoder, gear, limits) first, as a rig file lists it.
        self.drive_train_spec().check_bounds()?;
        for (key, value) in [
            ("sync_period", self.sync_period),
            ("heartbeat_timeout", self.heartbeat_timeout),
            ("sdo_timeout", self.sdo_timeout),
            ("retry_delay", self.retry_delay),
        ] {
            nn(key, value, b::TIMEOUT, "s", "a CANopen timing")?;
        }
        self.settings().map(|_| ())
    }

    /// The wheel layout this configuration describes.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `wheels` (or `wheel_radius`) when the layout is unusable, or
    /// `wheels` when it has not one wheel per node.
    pub fn layout(&self) -> Result<WheelLayout, InvalidConfig> {
        self.drive_train_spec().layout()
    }

    fn drive_train_spec(&self) -> DriveTrainSpec<'_> {
        tandem_drivetrain::drive_train_spec!(self, "nodes", self.nodes.len())
    }

    pub(crate) fn settings(&self) -> Result<Settings, InvalidConfig> {
        let train = self.drive_train_spec().build()?;
        let mut nodes = Vec::with_capacity(self.nodes.len());
        for (i, &n) in self.nodes.iter().enumerate() {
            let node = NodeId::new(n).map_err(|e| InvalidConfig::new(format!("nodes[{i}]"), e))?;
            if nodes.contains(&node) {
                return Err(InvalidConfig::new(
                    format!("nodes[{i}]"),
                    format!("node {n} is given twice"),
                ));
            }
            nodes.push(node);
        }
        let sync_period = seconds("sync_period", self.sync_period)?;
        if sync_period < Duration::from_millis(1) {
            return Err(InvalidConfig::new(
                "sync_period",
                format!("must be at least 0.001 s, got {}", self.sync_period),
            ));
        }
        let heartbeat = seconds("heartbeat_period", self.heartbeat_period)?;
        let ms = heartbeat.as_secs_f64() * 1000.0;
        if (ms - ms.round()).abs() > 1e-6 || !(1.0..=65535.0).contains(&ms.round()) {
            return Err(InvalidConfig::new(
                "heartbeat_period",
                format!(
                    "0x1017 holds whole milliseconds 1..=65535, got {} s",
                    self.heartbeat_period
                ),
            ));
        }
        let heartbeat_timeout = seconds("heartbeat_timeout", self.heartbeat_timeout)?;
        if heartbeat_timeout <= heartbeat {
            return Err(InvalidConfig::new(
                "heartbeat_timeout",
                format!(
                    "must exceed heartbeat_period ({} s), got {} s",
                    self.heartbeat_period, self.heartbeat_timeout
                ),
            ));
        }
        let sdo_timeout = seconds("sdo_timeout", self.sdo_timeout)?;
        let retry_delay = seconds("retry_delay", self.retry_delay)?;
        let master_node = NodeId::new(self.master_node)
            .map_err(|e| InvalidConfig::new("master_node", e.to_string()))?;
        if nodes.contains(&master_node) {
            return Err(InvalidConfig::new(
                "master_node",
                format!("{} is also a drive's node id", self.master_node),
            ));
        }
        let master_heartbeat_ms = whole_ms(
            "master_heartbeat_period",
            self.master_heartbeat_period,
            "a heartbeat period",
        )?;
        let consumer_heartbeat_ms = whole_ms(
            "consumer_heartbeat_time",
            self.consumer_heartbeat_time,
            "0x1016",
        )?;
        if consumer_heartbeat_ms <= master_heartbeat_ms {
            return Err(InvalidConfig::new(
                "consumer_heartbeat_time",
                format!(
                    "must exceed master_heartbeat_period ({} s), got {} s",
                    self.master_heartbeat_period, self.consumer_heartbeat_time
                ),
            ));
        }
        let rpdo_timeout_ms = whole_ms("rpdo_timeout", self.rpdo_timeout, "0x1400 sub 5")?;
        if Duration::from_millis(u64::from(rpdo_timeout_ms)) <= sync_period {
            return Err(InvalidConfig::new(
                "rpdo_timeout",
                format!(
                    "must exceed sync_period ({} s), got {} s",
                    self.sync_period, self.rpdo_timeout
                ),
            ));
        }
        Ok(Settings {
            nodes,
            layout: train.layout,
            signs: train.signs,
            scaling: train.scaling,
            sync_period,
            // Checked above: a whole number in 1..=65535.
            heartbeat_ms: ms.round() as u16,
            heartbeat_timeout,
            sdo_timeout,
            retry_delay,
            limits: train.limits,
            quick_stop_counts: train.quick_stop_counts,
            master_node,
            master_heartbeat: Duration::from_millis(u64::from(master_heartbeat_ms)),
            consumer_heartbeat_ms,
            rpdo_timeout_ms,
            command_timeout: self.drive_train_spec().command_timeout()?,
        })
    }
}
