//! The emulator's configuration: where it listens, where it sends, the cycle, the arm and the
//! quality model.

use core::time::Duration;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};

use serde::Deserialize;
use tandem_fri::codec::DEFAULT_PORT;

use tandem_hal::config::{InvalidConfig, in_range};
use tandem_sim::SimLwrConfig;

/// The KRC's own UDP port by default (CentroEPiaggio's `friSetup(.., 49939, 49939)`,
/// `docs/protocols/fri.md` §2.1): one above the remote's 49938, so both fit on one loopback host.
pub const KRC_DEFAULT_PORT: u16 = 49939;

/// Shortest FRI cycle, s (`docs/protocols/fri.md` §2.5: "[1 ... 100] ms").
pub const MIN_CYCLE: f64 = 0.001;

/// Longest FRI cycle, s.
pub const MAX_CYCLE: f64 = 0.1;

/// Shortest statistics window, s.
pub const MIN_WINDOW: f64 = 0.01;

/// Longest statistics window, s (the emulator holds one slot per measurement of it at the
/// shortest cycle, allocated at `bind`).
pub const MAX_WINDOW: f64 = 10.0;

/// Cycles: the largest mean latency of the quality levels; a million cycles (17 minutes at
/// 1 kHz) describes a link that is gone.
pub const MAX_LATENCY_CYCLES: f64 = 1e6;

/// Configuration of [`KrcEmulator`](super::KrcEmulator) (TOML, every key optional, unknown
/// keys rejected).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct KrcEmulatorConfig {
    /// Address the KRC's UDP socket binds to (default 127.0.0.1).
    pub bind: IpAddr,
    /// The KRC's own UDP port, where commands arrive (default 49939); 0 picks an ephemeral
    /// port.
    pub port: u16,
    /// Where measurements go, the remote's address (`friSetup`; default 127.0.0.1:49938,
    /// `FRI_DEFAULT_SERVER_PORT`). Commands from any other address are ignored.
    pub remote: SocketAddr,
    /// The FRI cycle a CLI passes to `friOpen`, s, in [0.001, 0.1] (default 0.001): see
    /// [`cycle_duration`](Self::cycle_duration).
    pub cycle: f64,
    /// The simulated LWR 4+ (sub-table `arm`).
    pub arm: SimLwrConfig,
    /// The communication quality model (sub-table `quality`).
    pub quality: QualityModel,
    /// Seed of the injected network faults (and of the simulated world).
    pub seed: u64,
}

impl Default for KrcEmulatorConfig {
    fn default() -> Self {
        KrcEmulatorConfig {
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            port: KRC_DEFAULT_PORT,
            remote: SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), DEFAULT_PORT),
            cycle: MIN_CYCLE,
            arm: SimLwrConfig::default(),
            quality: QualityModel::default(),
            seed: 0,
        }
    }
}

impl KrcEmulatorConfig {
    /// The same configuration with an ephemeral KRC port (0): for tests, which then set
    /// [`remote`](Self::remote) to their own socket's address.
    #[must_use]
    pub fn ephemeral(mut self) -> Self {
        self.port = 0;
        self
    }

    /// [`cycle`](Self::cycle) as a duration (rounded to the microsecond).
    pub fn cycle_duration(&self) -> Duration {
        Duration::from_micros((self.cycle * 1e6).round() as u64)
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key (`arm.*`, `quality.*` for the sub-tables).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        in_range("cycle", self.cycle, MIN_CYCLE, MAX_CYCLE)?;
        self.arm.validate().map_err(|e| e.within("arm"))?;
        self.quality.validate().map_err(|e| e.within("quality"))?;
        if self.remote.port() == 0 {
            return Err(InvalidConfig::new("remote", "needs a port, got 0"));
        }
        if self.port != 0 && self.remote == SocketAddr::new(self.bind, self.port) {
            return Err(InvalidConfig::new(
                "remote",
                format!("{} is the KRC's own address", self.remote),
            ));
        }
        Ok(())
    }
}

/// How the emulator rates the link (`intf.quality`, `docs/protocols/fri.md` §2.5).
///
/// **This project's model, not KUKA's rule** (the real thresholds are not public). The
/// statistics cover the measurements whose answer deadline fell in the last `window` seconds
/// (KUKA's KRC averages over its last 100 datagrams, `docs/protocols/fri.md` §1.5; a span of
/// time keeps the thresholds meaning the same at every cycle). A measurement is *missed* when
/// no command reflecting it can have arrived before the next measurement was due; the miss
/// rate is missed / rated, the latency the mean of (arrival of the answer - sending of the
/// measurement) over the answered ones, an answer on time counted up to its deadline at most.
/// Until `window` has passed since `friOpen`, the measurements the span still lacks count as
/// missed, so the quality climbs UNACCEPTABLE, BAD, OK, PERFECT as good answers fill it, as a
/// KCP shows.
///
/// | level | condition |
/// | --- | --- |
/// | PERFECT | no miss, latency <= `perfect_max_latency` cycles |
/// | OK | miss rate <= `ok_max_miss_rate`, latency <= `ok_max_latency` cycles |
/// | BAD | miss rate <= `bad_max_miss_rate` |
/// | UNACCEPTABLE | otherwise |
///
/// An answer sent at once to a measurement and read at the next cycle has a latency of one
/// cycle: on time, PERFECT. Measurements the KRC itself skipped (its loop woke late) are not
/// rated: the remote cannot have missed them.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct QualityModel {
    /// The span the statistics cover, s, in [0.01, 10] (default 1.0; at least one cycle is
    /// used whatever it says).
    pub window: f64,
    /// Largest mean latency of PERFECT, in cycles (default 1.0).
    pub perfect_max_latency: f64,
    /// Largest mean latency of OK, in cycles (default 2.0).
    pub ok_max_latency: f64,
    /// Largest fraction of the window's measurements missed at OK, in [0, 1] (default 0.02).
    pub ok_max_miss_rate: f64,
    /// Largest fraction of the window's measurements missed at BAD, in [0, 1] (default 0.10).
    pub bad_max_miss_rate: f64,
}

impl Default for QualityModel {
    fn default() -> Self {
        QualityModel {
            window: 1.0,
            perfect_max_latency: 1.0,
            ok_max_latency: 2.0,
            ok_max_miss_rate: 0.02,
            bad_max_miss_rate: 0.10,
        }
    }
}

impl QualityModel {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        in_range("window", self.window, MIN_WINDOW, MAX_WINDOW)?;
        for (key, latency) in [
            ("perfect_max_latency", self.perfect_max_latency),
            ("ok_max_latency", self.ok_max_latency),
        ] {
            tandem_hal::config::positive_at_most(
                key,
                latency,
                MAX_LATENCY_CYCLES,
                "cycles",
                "an emulated KRC's quality model",
            )?;
        }
        if self.ok_max_latency < self.perfect_max_latency {
            return Err(InvalidConfig::new(
                "ok_max_latency",
                format!(
                    "must be at least perfect_max_latency ({}), got {}",
                    self.perfect_max_latency, self.ok_max_latency
                ),
            ));
        }
        in_range("ok_max_miss_rate", self.ok_max_miss_rate, 0.0, 1.0)?;
        in_range("bad_max_miss_rate", self.bad_max_miss_rate, 0.0, 1.0)?;
        if self.bad_max_miss_rate < self.ok_max_miss_rate {
            return Err(InvalidConfig::new(
                "bad_max_miss_rate",
                format!(
                    "must be at least ok_max_miss_rate ({}), got {}",
                    self.ok_max_miss_rate, self.bad_max_miss_rate
                ),
            ));
        }
        Ok(())
    }
}
