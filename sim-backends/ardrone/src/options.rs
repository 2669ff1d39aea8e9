//! The emulator's own configuration (not the drone's: that is [`super::store`]).

use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;

use serde::Deserialize;

use tandem_hal::config::InvalidConfig;

/// 1/s: the tilt-to-speed model's largest drag; 100/s settles it in 10 ms, faster than the
/// drone's own attitude loop.
const MAX_TILT_DRAG: f64 = 100.0;
use tandem_sim::SimDroneConfig;

/// Configuration of [`ArDroneEmulator`](super::ArDroneEmulator): where it listens, the
/// dynamics it flies and its video source. Deserialises (TOML) with unknown keys rejected and
/// every key optional.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct ArDroneEmulatorConfig {
    /// Address every socket binds to (default 127.0.0.1; the real drone is 192.168.1.1).
    pub bind: IpAddr,
    /// UDP port of the AT commands (default 5556, `docs/protocols/ardrone.md` §1); 0 picks an ephemeral port.
    pub at_port: u16,
    /// UDP port of the navdata (default 5554); 0 picks an ephemeral port.
    pub navdata_port: u16,
    /// TCP port of the video stream (default 5555); 0 picks an ephemeral port.
    pub video_port: u16,
    /// TCP port of the control channel, the configuration dump (default 5559); 0 picks an
    /// ephemeral port.
    pub control_port: u16,
    /// The flight dynamics flown (sub-table `drone`). Its `max_altitude` is a
    /// hard ceiling above the drone's own `control:altitude_max`.
    pub drone: SimDroneConfig,
    /// Drag of the tilt-to-speed model, 1/s (default 1.0): a tilt `a` held gives the steady
    /// horizontal speed `g * tan(a) / tilt_drag` (conventions.md, this project's model).
    pub tilt_drag: f64,
    /// Seconds after the link is lost (COM_LOST) before the hovering drone lands by itself
    /// (default 5.0; this project's model, `docs/protocols/ardrone.md` §2.7 infers "hovers, then lands").
    pub lost_link_landing_delay: f64,
    /// A PaVE capture replayed in a loop on the video port at 30 frames per second; `None`
    /// streams synthetic frames (valid PaVE headers around a dummy payload).
    pub video: Option<PathBuf>,
    /// Seed of the simulated world (noise of the dynamics).
    pub seed: u64,
}

impl Default for ArDroneEmulatorConfig {
    fn default() -> Self {
        ArDroneEmulatorConfig {
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            at_port: 5556,
            navdata_port: 5554,
            video_port: 5555,
            control_port: 5559,
            drone: SimDroneConfig::default(),
            tilt_drag: 1.0,
            lost_link_landing_delay: 5.0,
            video: None,
            seed: 0,
        }
    }
}

impl ArDroneEmulatorConfig {
    /// The same configuration with every port 0 (ephemeral): for tests.
    #[must_use]
    pub fn ephemeral(mut self) -> Self {
        self.at_port = 0;
        self.navdata_port = 0;
        self.video_port = 0;
        self.control_port = 0;
        self
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key (`drone.*` for the dynamics).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        self.drone.validate().map_err(|e| e.within("drone"))?;
        use tandem_hal::config::{bounds as b, non_negative_at_most, positive_at_most};
        positive_at_most(
            "tilt_drag",
            self.tilt_drag,
            MAX_TILT_DRAG,
            "1/s",
            "the tilt-to-speed model",
        )?;
        non_negative_at_most(
            "lost_link_landing_delay",
            self.lost_link_landing_delay,
            b::TIMEOUT,
            "s",
            "the drone's lost-link landing",
        )?;
        // AT and navdata are both UDP, video and control both TCP: one port cannot serve two.
        if self.navdata_port != 0 && self.navdata_port == self.at_port {
            return Err(InvalidConfig::new(
                "navdata_port",
                format!("{} is also the at_port", self.navdata_port),
            ));
        }
        if self.control_port != 0 && self.control_port == self.video_port {
            return Err(InvalidConfig::new(
                "control_port",
                format!("{} is also the video_port", self.control_port),
            ));
        }
        if let Some(path) = &self.video
            && path.as_os_str().is_empty()
        {
            return Err(InvalidConfig::new("video", "is an empty path"));
        }
        Ok(())
    }
}
