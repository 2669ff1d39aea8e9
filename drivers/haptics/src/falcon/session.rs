//! The Falcon's protocol logic without I/O: what to send next, what a received packet means,
//! and the newest sample in `mo`. The driver feeds it bytes and the clock's time.

use core::time::Duration;

use tandem_hal::haptic::check_force;
use tandem_hal::{Buttons, HapticInfo, HapticSample, Isometry3, MonoTime, Vector3};

use super::codec::{FalconCommand, FalconStatus, GripButtons, Leds, PacketReader};
use super::config::FalconConfig;
use super::error::FalconError;
use super::kinematics::{self, WORKSPACE_CENTER};

/// The Falcon's nominal workspace half extents in `mo`, m: a ±4 cm cube about the centre is
/// reachable (CHAI3D's `m_workspaceRadius` is 0.04 m; H3D quotes a 4-inch cube).
pub const WORKSPACE_HALF_EXTENT: f64 = 0.04;
/// The servo rate the driver aims at, Hz: one packet per millisecond (`docs/protocols/haptics.md` §1.2,
/// "Update rate": no documented number, the 1 ms FTDI latency timer bounds it).
pub const RATE_HZ: f64 = 1000.0;

/// Counters of the session.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FalconStats {
    /// Command packets sent.
    pub sent: u64,
    /// Commands sent again because no answer came within `resend_after`.
    pub resent: u64,
    /// Writes that failed or were cut short.
    pub send_errors: u64,
    /// Valid packets received.
    pub received: u64,
    /// Candidate packets refused (bad framing or nibble).
    pub malformed: u64,
    /// Bytes dropped while resynchronising.
    pub skipped_bytes: u64,
    /// Packets whose encoder angles had no kinematic solution.
    pub kinematics_errors: u64,
    /// Times `command_timeout` passed on the injected clock without a `set_force`; the motor
    /// commands are zero from then until the next `set_force`.
    pub force_timeouts: u64,
}

/// The protocol state of one Falcon.
#[derive(Clone, Debug)]
pub struct Session {
    config: FalconConfig,
    device_in_mo: Isometry3<f64>,
    reader: PacketReader<FalconStatus>,
    status: Option<FalconStatus>,
    started: MonoTime,
    last_rx: Option<MonoTime>,
    last_tx: Option<MonoTime>,
    awaiting: bool,
    /// Newest tip position, device frame, m.
    position: Option<Vector3<f64>>,
    /// Filtered tip velocity, device frame, m/s.
    velocity: Vector3<f64>,
    /// The force to render, `mo`, N.
    force: Vector3<f64>,
    /// When `set_force` last stored a force.
    force_at: Option<MonoTime>,
    /// Whether the force was zeroed for want of a fresh `set_force`.
    force_expired: bool,
    leds: Leds,
    homing: bool,
    link_lost: Option<std::io::ErrorKind>,
    stats: FalconStats,
}

impl Session {
    /// A session at `now`, before any packet.
    ///
    /// # Errors
    /// [`FalconError::Config`] for a bad configuration.
    pub fn new(config: &FalconConfig, now: MonoTime) -> Result<Self, FalconError> {
        config.validate()?;
        Ok(Session {
            device_in_mo: config.device_in_mo(),
            config: config.clone(),
            reader: PacketReader::status(),
            status: None,
            started: now,
            last_rx: None,
            last_tx: None,
            awaiting: false,
            position: None,
            velocity: Vector3::zeros(),
            force: Vector3::zeros(),
            force_at: None,
            force_expired: false,
            leds: Leds::OFF,
            homing: config.home_on_start,
            link_lost: None,
            stats: FalconStats::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FalconConfig {
        &self.config
    }

    /// The counters.
    pub fn stats(&self) -> FalconStats {
        let r = self.reader.stats();
        FalconStats {
            received: r.packets,
            malformed: r.malformed,
            skipped_bytes: r.skipped_bytes,
            ..self.stats
        }
    }

    /// The newest valid status packet.
    pub fn status(&self) -> Option<FalconStatus> {
        self.status
    }

    /// Whether all three axes are homed.
    pub fn is_homed(&self) -> bool {
        self.status.is_some_and(|s| s.is_homed())
    }

    /// The grip's buttons in the newest packet.
    pub fn grip_buttons(&self) -> GripButtons {
        self.status.map_or(GripButtons::NONE, |s| s.buttons)
    }

    /// The newest tip position in the device frame, m.
    pub fn device_position(&self) -> Option<Vector3<f64>> {
        self.position
    }

    /// The force queued, `mo`, N (zero once it expired, see [`force_expired`](Self::force_expired)).
    pub fn force(&self) -> Vector3<f64> {
        self.force
    }

    /// Whether the force is held at zero because no `set_force` came for `command_timeout`.
    pub fn force_expired(&self) -> bool {
        self.force_expired
    }

    /// Zeroes the force when no `set_force` came for `command_timeout` before `now`
    /// (`docs/protocols/haptics.md` §4.6, "Force freshness"). The device holds its last motor
    /// commands, so a stalled caller must not leave a force on the grip.
    pub fn expire_force(&mut self, now: MonoTime) {
        let stale = self
            .force_at
            .is_some_and(|t| now.saturating_duration_since(t) > self.config.command_timeout());
        if stale && !self.force_expired {
            self.force = Vector3::zeros();
            self.force_expired = true;
            self.stats.force_timeouts += 1;
        }
    }

    /// Drops the queued force at once (a goodbye before the port is let go).
    pub fn clear_force(&mut self) {
        self.force = Vector3::zeros();
    }

    /// Sets the LEDs (shown when `status_leds` is off).
    pub fn set_leds(&mut self, leds: Leds) {
        self.leds = leds;
    }

    /// Turns homing mode on or off (it also turns off by itself once homed).
    pub fn set_homing(&mut self, on: bool) {
        self.homing = on;
    }

    /// Whether the link failed, with the operating system's error kind.
    pub fn link_lost(&self) -> Option<std::io::ErrorKind> {
        self.link_lost
    }

    /// Records that the port failed: every later `sample()` reports `Disconnected`.
    pub fn lose_link(&mut self, kind: std::io::ErrorKind) {
        if self.link_lost.is_none() {
            self.link_lost = Some(kind);
        }
    }

    /// Counts a failed or partial write.
    pub fn count_send_error(&mut self) {
        self.stats.send_errors += 1;
    }

    /// Forgets a partial packet (after a purge).
    pub fn reset_reader(&mut self) {
        self.reader.reset();
    }

    /// Whether the next command is due: the previous one was answered, or `resend_after`
    /// passed without an answer.
    pub fn should_send(&self, now: MonoTime) -> bool {
        match self.last_tx {
            None => true,
            Some(_) if !self.awaiting => true,
            Some(tx) => now.saturating_duration_since(tx) >= self.config.resend(),
        }
    }

    /// The command for the newest state: motor commands from the queued force (zero until
    /// homed, when `require_homing`), LEDs, homing bit.
    pub fn command(&self) -> FalconCommand {
        let homed = self.is_homed();
        let motor = match self.position {
            Some(p) if homed || !self.config.require_homing => {
                let force_d = self.device_in_mo.rotation.inverse() * self.force;
                kinematics::torques(&p, &force_d)
                    .map(|tau| kinematics::motor_commands(&tau))
                    .unwrap_or([0; 3])
            }
            _ => [0; 3],
        };
        let leds = if self.config.status_leds {
            Leds {
                green: homed,
                blue: false,
                red: !homed,
            }
        } else {
            self.leds
        };
        FalconCommand {
            motor,
            leds,
            homing: self.homing && !homed,
        }
    }

    /// The next packet to send at `now` (zero motor commands once the force expired); marks
    /// it sent.
    pub fn next_packet(&mut self, now: MonoTime) -> [u8; super::codec::PACKET_SIZE] {
        self.expire_force(now);
        if self.awaiting {
            self.stats.resent += 1;
        }
        self.stats.sent += 1;
        self.awaiting = true;
        self.last_tx = Some(now);
        self.command().encode()
    }

    /// Feeds received bytes; returns how many valid packets they completed.
    pub fn receive(&mut self, bytes: &[u8], now: MonoTime) -> usize {
        let mut count = 0;
        for b in bytes {
            if let Some(status) = self.reader.push(*b) {
                self.accept(status, now);
                count += 1;
            }
        }
        count
    }

    fn accept(&mut self, status: FalconStatus, now: MonoTime) {
        self.awaiting = false;
        let was_homed = self.is_homed();
        self.status = Some(status);
        let theta = status.encoder.map(kinematics::encoder_to_angle);
        // Homing moves the encoder zero: the previous position is no guess any more.
        let guess = match self.position {
            Some(p) if was_homed == status.is_homed() => p,
            _ => WORKSPACE_CENTER,
        };
        let position =
            kinematics::forward_from(&theta, &guess).or_else(|_| kinematics::forward(&theta));
        let Ok(position) = position else {
            self.stats.kinematics_errors += 1;
            return;
        };
        if let (Some(previous), Some(last)) = (self.position, self.last_rx) {
            let dt = now.saturating_duration_since(last).as_secs_f64();
            if dt > 0.0 && was_homed == status.is_homed() {
                let raw = (position - previous) / dt;
                let tau = 1.0 / (2.0 * core::f64::consts::PI * self.config.velocity_cutoff_hz);
                let alpha = dt / (dt + tau);
                self.velocity += (raw - self.velocity) * alpha;
            } else if dt > 0.0 {
                self.velocity = Vector3::zeros();
            }
        }
        self.position = Some(position);
        self.last_rx = Some(now);
    }

    /// Queues the force to render at the tip, `mo`, N, set at `now`: it is rendered until
    /// `command_timeout` after `now` unless renewed.
    ///
    /// # Errors
    /// [`FalconError::Command`]: `LimitExceeded` beyond `max_force`, `Rejected` when not
    /// finite; the previous force stays.
    pub fn set_force(&mut self, force: Vector3<f64>, now: MonoTime) -> Result<(), FalconError> {
        check_force(&force, self.config.max_force)?;
        self.force = force;
        self.force_at = Some(now);
        self.force_expired = false;
        Ok(())
    }

    /// The newest sample in `mo`, stamped when its packet arrived.
    ///
    /// # Errors
    /// `Disconnected` ([`FalconError::LinkLost`], [`FalconError::Silent`]) when the port failed
    /// or nothing valid arrived for `disconnect_after`; `Timeout` ([`FalconError::Stale`])
    /// after `stale_after`; `Rejected` ([`FalconError::NotHomed`]) before homing.
    pub fn sample(&self, now: MonoTime) -> Result<HapticSample, FalconError> {
        if let Some(kind) = self.link_lost {
            return Err(FalconError::LinkLost { kind });
        }
        let last = self.last_rx.unwrap_or(self.started);
        let age = now.saturating_duration_since(last);
        if age > self.config.disconnect_after() {
            return Err(FalconError::Silent {
                silent: age,
                limit: self.config.disconnect_after(),
            });
        }
        let (Some(status), Some(position)) = (self.status, self.position) else {
            return Err(FalconError::Stale {
                age,
                limit: self.config.stale_after(),
            });
        };
        if age > self.config.stale_after() {
            return Err(FalconError::Stale {
                age,
                limit: self.config.stale_after(),
            });
        }
        if self.config.require_homing && !status.is_homed() {
            return Err(FalconError::NotHomed {
                homed: status.homed,
            });
        }
        let pose = Isometry3::from_parts(
            (self.device_in_mo * nalgebra::Point3::from(position))
                .coords
                .into(),
            nalgebra::UnitQuaternion::identity(),
        );
        Ok(HapticSample {
            stamp: last,
            pose,
            velocity: self.device_in_mo.rotation * self.velocity,
            angular_velocity: Vector3::zeros(),
            buttons: Buttons {
                primary: status.buttons.contains(GripButtons::CENTER),
                secondary: status.buttons.contains(GripButtons::FORWARD),
                docked: false,
            },
        })
    }

    /// What the device is.
    pub fn info(&self) -> HapticInfo {
        HapticInfo {
            model: "Novint Falcon",
            workspace_half_extents: Vector3::repeat(WORKSPACE_HALF_EXTENT),
            max_force: self.config.max_force,
            renders_torque: false,
            rate_hz: RATE_HZ,
        }
    }

    /// Time since the newest valid packet (or since the start).
    pub fn silence(&self, now: MonoTime) -> Duration {
        now.saturating_duration_since(self.last_rx.unwrap_or(self.started))
    }
}
