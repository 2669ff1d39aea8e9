//! The remote's configuration (TOML section `[arm.fri]` of a rig file).

use core::net::{IpAddr, Ipv4Addr};
use core::time::Duration;

use serde::Deserialize;
use tandem_hal::config::{InvalidConfig, in_range};
use tandem_hal::{JointLimits, LWR4_LIMITS};

use crate::codec::DEFAULT_PORT;

/// The largest damping the KRC takes: FRI's damping is normalised, 1 is critical
/// (`docs/protocols/fri.md` §1.5).
const MAX_DAMPING: f64 = 1.0;

/// Configuration of [`FriRemote`](crate::FriRemote). The port is FRI's default
/// (`docs/protocols/fri.md` §1.3); the KRC's address has no default in FRI, so set yours.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct FriRemoteConfig {
    /// The local address the remote binds (default 0.0.0.0).
    pub bind: IpAddr,
    /// The local UDP port the KRC sends its measurements to (default 49938,
    /// `FRI_DEFAULT_SERVER_PORT`; it is what KRL's `friSetup` names).
    pub port: u16,
    /// The KRC's address: datagrams from any other are dropped and counted (default
    /// 192.168.0.20; FRI has no standard address).
    pub krc_address: IpAddr,
    /// The KRC's source port, or 0 for any (default 0).
    pub krc_port: u16,
    /// No measurement for this long makes the state stale (`Timeout`), s (default 0.1: a
    /// hundred 1 ms cycles, ten 10 ms ones).
    pub stale_after: f64,
    /// The fraction of the LWR 4+ joint speed limits the remote steps at, at most (default
    /// 0.9: the KRC refuses "excessive commanded joint speed" at the limit itself, section 5).
    pub velocity_scale: f64,
    /// Joint stiffness sent in joint-impedance mode, N m/rad (default 1000 per joint).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub joint_stiffness: [f64; 7],
    /// Joint damping sent in joint-impedance mode, normalised (default 0.7 per joint).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub joint_damping: [f64; 7],
    /// Cartesian stiffness sent in Cartesian-impedance mode, `[Cx Cy Cz N/m, Ca Cb Cc N m/rad]`
    /// (default 2000 N/m and 200 N m/rad).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub cartesian_stiffness: [f64; 6],
    /// Cartesian damping sent in Cartesian-impedance mode, normalised (default 0.7).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub cartesian_damping: [f64; 6],
    /// The longest FRI cycle the remote steps over, s, in [0.001, 0.1] (default 0.01): set
    /// it to the cycle KRL's `friOpen` names. One answer moves each joint at most its speed
    /// limit times this, or times the KRC's `desiredCmdSampleTime` when that is shorter; a
    /// sample time the KRC reports longer, zero, negative or not finite is not trusted
    /// (`docs/protocols/fri.md` §2.6).
    pub cycle: f64,
}

impl Default for FriRemoteConfig {
    fn default() -> Self {
        FriRemoteConfig {
            bind: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            port: DEFAULT_PORT,
            krc_address: IpAddr::V4(Ipv4Addr::new(192, 168, 0, 20)),
            krc_port: 0,
            stale_after: 0.1,
            velocity_scale: 0.9,
            joint_stiffness: [1000.0; 7],
            joint_damping: [0.7; 7],
            cartesian_stiffness: [2000.0, 2000.0, 2000.0, 200.0, 200.0, 200.0],
            cartesian_damping: [0.7; 6],
            cycle: 0.01,
        }
    }
}

impl FriRemoteConfig {
    /// The default configuration for a KRC at `krc_address`.
    pub fn for_krc(krc_address: IpAddr) -> Self {
        FriRemoteConfig {
            krc_address,
            ..FriRemoteConfig::default()
        }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        in_range("stale_after", self.stale_after, 0.002, 10.0)?;
        in_range("velocity_scale", self.velocity_scale, 0.01, 1.0)?;
        use tandem_hal::config::{bounds as b, each_non_negative_at_most as each};
        const IMPEDANCE: &str = "the LWR's impedance control (fri.md §1.5)";
        each(
            "joint_stiffness",
            &self.joint_stiffness,
            b::JOINT_STIFFNESS,
            "N m/rad",
            IMPEDANCE,
        )?;
        each(
            "joint_damping",
            &self.joint_damping,
            MAX_DAMPING,
            "",
            IMPEDANCE,
        )?;
        let [x, y, z, a, bb, c] = self.cartesian_stiffness;
        each(
            "cartesian_stiffness",
            &[x, y, z],
            b::STIFFNESS,
            "N/m",
            IMPEDANCE,
        )?;
        each(
            "cartesian_stiffness",
            &[a, bb, c],
            b::ROTATIONAL_STIFFNESS,
            "N m/rad",
            IMPEDANCE,
        )?;
        each(
            "cartesian_damping",
            &self.cartesian_damping,
            MAX_DAMPING,
            "",
            IMPEDANCE,
        )?;
        in_range("cycle", self.cycle, 0.001, 0.1)?;
        Ok(())
    }

    /// The joint limits the remote enforces: the LWR 4+'s, speeds scaled by
    /// `velocity_scale`.
    pub fn limits(&self) -> JointLimits<7> {
        let mut limits = LWR4_LIMITS;
        for v in &mut limits.max_velocity {
            *v *= self.velocity_scale;
        }
        limits
    }

    pub(crate) fn stale_after(&self) -> Duration {
        Duration::from_micros((self.stale_after.max(0.0) * 1e6).round() as u64)
    }
}
