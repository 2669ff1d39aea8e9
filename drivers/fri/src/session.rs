//! The remote session without I/O: one measurement datagram in, its answer out
//! (`docs/protocols/fri.md` §2). [`FriRemote`](crate::FriRemote) adds the socket.
//!
//! The rules, by spec section:
//! - 2.2: every measurement is answered exactly once, at once, with `reflSeqCount` = its
//!   `sendSeqCount` and our own counter +1 (u16, wrapping); a repeated measurement is not
//!   answered again.
//! - 2.3: outside command mode, or with the drives off, the answer mirrors the KRC's own
//!   setpoint `cmdJntPos + cmdJntPosFriOffset` (and the Cartesian one), so that switching to
//!   command mode does not jump ("FRI interpolation error" otherwise).
//! - 1.4: the command flags follow the KRC's control mode while in monitor mode and stay fixed
//!   outside it ("cmdFlags changed during cmd mode").
//! - 2.3, 5: targets are executed only in command mode with the drives on and the quality at
//!   least OK, approached at no more than the joint speed limits per cycle ("excessive
//!   commanded joint speed").
//!
//! What the session does not take on trust (section 2.6): the cycle the step is computed over
//! is the configured one, or the KRC's `desiredCmdSampleTime` when that is a shorter positive
//! number; a mirrored setpoint that is not finite or lies outside the joint limits is never
//! sent back: the answer holds the last good position instead (and none is sent before a
//! good one is known); with `krc_port = 0` the first valid measurement's source port is
//! pinned.

use core::net::SocketAddr;
use core::time::Duration;

use serde::Serialize;
use tandem_hal::{ArmLink, ArmState, JointLimits, LinkMode, LinkQuality, MonoTime};

use crate::codec::{
    CMD_SIZE, CmdData, CmdFlags, FriControl, FriDecodeError, FriQuality, FriState, Header,
    IntfStatistics, KrlData, MsrData, RobotCommand,
};
use crate::config::FriRemoteConfig;
use crate::error::FriError;

/// Counters since the remote started.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[non_exhaustive]
pub struct RemoteStats {
    /// Measurements received and answered.
    pub measurements: u64,
    /// Measurements repeated (the same `sendSeqCount` as the last): not answered twice.
    pub repeated: u64,
    /// Measurements the KRC sent that never arrived (gaps in its `sendSeqCount`).
    pub lost: u64,
    /// Datagrams dropped as malformed (size, id, packet size).
    pub malformed: u64,
    /// Datagrams dropped for coming from another address than the KRC's.
    pub foreign: u64,
    /// Answers the operating system refused to send.
    pub send_errors: u64,
    /// Answers that carried a target of ours (not the mirror).
    pub commanded: u64,
    /// Answers whose step toward the target was cut to the joint speed limits.
    pub speed_limited: u64,
    /// Measurements whose setpoint (`cmdJntPos + cmdJntPosFriOffset`) was not finite or
    /// outside the joint limits: the answer held the last good position instead, or was not
    /// sent when there was none yet.
    pub bad_setpoints: u64,
}

/// The FRI interface state as tandem's link mode.
pub fn link_mode(state: FriState) -> LinkMode {
    match state {
        FriState::Monitor => LinkMode::Monitor,
        FriState::Command => LinkMode::Command,
        _ => LinkMode::Off,
    }
}

/// The KRC's quality rating as tandem's link quality (an unknown value is the worst).
pub fn link_quality(quality: FriQuality) -> LinkQuality {
    match quality {
        FriQuality::Perfect => LinkQuality::Perfect,
        FriQuality::Ok => LinkQuality::Ok,
        FriQuality::Bad => LinkQuality::Bad,
        _ => LinkQuality::Unacceptable,
    }
}

fn widen<const N: usize>(values: [f32; N]) -> [f64; N] {
    values.map(f64::from)
}

fn narrow<const N: usize>(values: &[f64; N]) -> [f32; N] {
    values.map(|v| v as f32)
}

/// The protocol session of one FRI remote (see the module documentation).
#[derive(Debug)]
pub struct Session {
    config: FriRemoteConfig,
    limits: JointLimits<7>,
    stale_after: Duration,
    cycle: f64,
    krc_port: Option<u16>,
    /// The last `jnt_pos` answered, always finite and within the limits.
    good: Option<[f32; 7]>,
    started: MonoTime,
    send_seq: u16,
    last: Option<MsrData>,
    last_at: Option<MonoTime>,
    velocity: [f64; 7],
    flags: CmdFlags,
    target: Option<[f64; 7]>,
    sent: Option<[f32; 7]>,
    krl_out: KrlData,
    answer: CmdData,
    stats: RemoteStats,
}

impl Session {
    /// A session starting at `now`, with no measurement yet.
    ///
    /// # Errors
    /// [`FriError::Config`] naming the first bad key.
    pub fn new(config: &FriRemoteConfig, now: MonoTime) -> Result<Self, FriError> {
        config.validate()?;
        Ok(Session {
            config: config.clone(),
            limits: config.limits(),
            stale_after: config.stale_after(),
            cycle: config.cycle,
            krc_port: (config.krc_port != 0).then_some(config.krc_port),
            good: None,
            started: now,
            send_seq: 0,
            last: None,
            last_at: None,
            velocity: [0.0; 7],
            flags: CmdFlags::POSITION,
            target: None,
            sent: None,
            krl_out: KrlData::default(),
            answer: CmdData::default(),
            stats: RemoteStats::default(),
        })
    }

    /// The configuration the session was made with.
    pub fn config(&self) -> &FriRemoteConfig {
        &self.config
    }

    /// Takes one measurement datagram (already checked to come from the KRC) received at
    /// `now`, and writes its answer into `out`. Returns whether `out` is to be sent (a
    /// repeated measurement is not answered twice). Does not allocate.
    ///
    /// # Errors
    /// The datagram's [`FriDecodeError`]; it is counted and not answered.
    pub fn handle_measurement(
        &mut self,
        datagram: &[u8],
        now: MonoTime,
        out: &mut [u8; CMD_SIZE],
    ) -> Result<bool, FriDecodeError> {
        let msr = match MsrData::decode(datagram) {
            Ok(msr) => msr,
            Err(error) => {
                self.stats.malformed += 1;
                return Err(error);
            }
        };
        if let Some(previous) = &self.last {
            let gap = msr.head.send_seq.wrapping_sub(previous.head.send_seq);
            if gap == 0 {
                self.stats.repeated += 1;
                return Ok(false);
            }
            // A gap of n means n - 1 measurements never arrived; a huge one is a KRC restart.
            if gap < u16::MAX / 2 {
                self.stats.lost += u64::from(gap - 1);
                let dt = self.sample_time(msr.intf.desired_msr_sample_time) * f64::from(gap);
                if dt > 0.0 {
                    for ((v, new), old) in self
                        .velocity
                        .iter_mut()
                        .zip(msr.data.msr_jnt_pos)
                        .zip(previous.data.msr_jnt_pos)
                    {
                        *v = (f64::from(new) - f64::from(old)) / dt;
                    }
                }
            }
        }
        let answered = self.answer(&msr);
        if answered {
            self.answer.encode(out);
            self.stats.measurements += 1;
        }
        self.last = Some(msr);
        self.last_at = Some(now);
        Ok(answered)
    }

    /// The KRC's sample time `reported`, s, as the remote uses it: never longer than the
    /// configured `cycle`, and the configured one when the report is not a positive number.
    fn sample_time(&self, reported: f32) -> f64 {
        let reported = f64::from(reported);
        if reported.is_finite() && reported > 0.0 {
            reported.min(self.cycle)
        } else {
            self.cycle
        }
    }

    /// `q` when it is finite and within the joint limits.
    fn checked(&self, q: [f32; 7]) -> Option<[f32; 7]> {
        self.limits.check_positions(&widen(q)).is_ok().then_some(q)
    }

    /// Builds the answer to `msr` in `self.answer`; whether there is one to send (not while
    /// the KRC's setpoint is bad and no good position is known yet).
    fn answer(&mut self, msr: &MsrData) -> bool {
        let state = msr.intf.state;
        let commanding = state == FriState::Command && msr.robot.powered();
        if state != FriState::Command {
            // Section 1.4: flags may change in monitor mode only.
            self.flags = CmdFlags::for_control(msr.robot.control);
        }
        // Section 2.6: a setpoint that could not be the arm's is never echoed; the last good
        // answer is held in its place.
        let mirror = match self.checked(msr.commanded_joint_positions()) {
            Some(mirror) => Some(mirror),
            None => {
                self.stats.bad_setpoints += 1;
                self.good
            }
        };
        let jnt_pos = if commanding {
            let Some(from) = self.sent.or(mirror) else {
                return false;
            };
            match self.target {
                Some(target) if link_quality(msr.intf.quality) >= LinkQuality::Ok => {
                    self.stats.commanded += 1;
                    let dt = self.sample_time(msr.intf.desired_cmd_sample_time);
                    self.step_toward(from, &target, dt)
                }
                // Without a target (or with a poor link): hold what was sent.
                _ => from,
            }
        } else {
            // Section 2.3: mirror the KRC; a target from before does not survive the switch.
            self.target = None;
            self.sent = None;
            let Some(mirror) = mirror else {
                return false;
            };
            mirror
        };
        self.sent = if commanding { Some(jnt_pos) } else { None };
        self.good = Some(jnt_pos);
        self.send_seq = self.send_seq.wrapping_add(1);
        // The Cartesian setpoint is always the KRC's own: tandem commands joints only, and a
        // Cartesian-impedance KRC needs `cartPos` initialised (section 5, "cmd.cartPos not
        // properly initialized").
        let cart_pos = msr.data.cmd_cart_pos;
        let c = &self.config;
        self.answer = CmdData {
            head: Header::cmd(self.send_seq, msr.head.send_seq),
            krl: self.krl_out,
            cmd: RobotCommand {
                flags: self.flags,
                jnt_pos,
                cart_pos,
                add_jnt_trq: [0.0; 7],
                add_tcp_ft: [0.0; 6],
                jnt_stiffness: narrow(&c.joint_stiffness),
                jnt_damping: narrow(&c.joint_damping),
                cart_stiffness: narrow(&c.cartesian_stiffness),
                cart_damping: narrow(&c.cartesian_damping),
            },
        };
        true
    }

    /// One cycle's step from `from` toward `target`, each joint at most `max_velocity * dt`
    /// (the whole step scaled, so the arm moves on a straight line in joint space).
    fn step_toward(&mut self, from: [f32; 7], target: &[f64; 7], dt: f64) -> [f32; 7] {
        let from = widen(from);
        let mut scale: f64 = 1.0;
        for ((t, f), max) in target.iter().zip(&from).zip(&self.limits.max_velocity) {
            let step = (t - f).abs();
            let allowed = max * dt.max(0.0);
            if step > allowed {
                scale = scale.min(allowed / step);
            }
        }
        if scale < 1.0 {
            self.stats.speed_limited += 1;
        }
        let mut next = [0.0; 7];
        for ((n, t), f) in next.iter_mut().zip(target).zip(&from) {
            *n = f + (t - f) * scale;
        }
        narrow(&next)
    }

    fn link_error(&self, now: MonoTime) -> Option<FriError> {
        match self.last_at {
            None => Some(FriError::NotConnected {
                krc: self.config.krc_address,
                waited: now.saturating_duration_since(self.started),
            }),
            Some(t) => {
                let silent = now.saturating_duration_since(t);
                (silent > self.stale_after).then_some(FriError::Stale {
                    silent,
                    limit: self.stale_after,
                })
            }
        }
    }

    /// The link as the newest measurement reports it (off before the first, and when stale).
    pub fn link(&self, now: MonoTime) -> ArmLink {
        match (&self.last, self.link_error(now)) {
            (Some(msr), None) => ArmLink {
                mode: link_mode(msr.intf.state),
                quality: link_quality(msr.intf.quality),
                powered: msr.robot.powered(),
            },
            _ => ArmLink::default(),
        }
    }

    /// The state, as [`JointArm::state`](tandem_hal::JointArm::state) reports it.
    ///
    /// # Errors
    /// [`FriError::NotConnected`] before the first measurement, [`FriError::Stale`] when they
    /// stopped.
    pub fn state(&self, now: MonoTime) -> Result<ArmState<7>, FriError> {
        if let Some(error) = self.link_error(now) {
            return Err(error);
        }
        let Some(msr) = &self.last else {
            return Err(FriError::NotConnected {
                krc: self.config.krc_address,
                waited: now.saturating_duration_since(self.started),
            });
        };
        Ok(ArmState {
            stamp: self.last_at.unwrap_or(now),
            measured: widen(msr.data.msr_jnt_pos),
            commanded: widen(msr.commanded_joint_positions()),
            velocity: self.velocity,
            torque: widen(msr.data.msr_jnt_trq),
            link: self.link(now),
        })
    }

    /// Sets the joint target, rad, approached from the next answer on.
    ///
    /// # Errors
    /// [`FriError::Command`] outside the limits or not finite; [`FriError::NotCommanding`]
    /// unless the KRC is in command mode with the drives on and the quality at least OK; the
    /// link errors of [`state`](Session::state).
    pub fn command_positions(&mut self, target: [f64; 7], now: MonoTime) -> Result<(), FriError> {
        self.limits
            .check_positions(&target)
            .map_err(FriError::Command)?;
        if let Some(error) = self.link_error(now) {
            return Err(error);
        }
        let link = self.link(now);
        if link.mode != LinkMode::Command || !link.powered || link.quality < LinkQuality::Ok {
            return Err(FriError::NotCommanding {
                mode: link.mode,
                quality: link.quality,
                powered: link.powered,
            });
        }
        self.target = Some(target);
        Ok(())
    }

    /// The limits the remote enforces.
    pub fn limits(&self) -> JointLimits<7> {
        self.limits
    }

    /// The KRL data sent in every answer (`$FRI_FRM_REA/INT/BOOL` on the KRC).
    pub fn krl_out(&mut self) -> &mut KrlData {
        &mut self.krl_out
    }

    /// The KRL data of the newest measurement (`$FRI_TO_REA/INT/BOOL`).
    pub fn krl_in(&self) -> Option<&KrlData> {
        self.last.as_ref().map(|m| &m.krl)
    }

    /// The KRC's interface statistics of the newest measurement (averaged over its last 100
    /// packets, `docs/protocols/fri.md` §1.5).
    pub fn statistics(&self) -> Option<IntfStatistics> {
        self.last.as_ref().map(|m| m.intf.stat)
    }

    /// The newest measurement, whole.
    pub fn measurement(&self) -> Option<&MsrData> {
        self.last.as_ref()
    }

    /// The control mode the KRC reports, and the command flags the answers carry.
    pub fn control(&self) -> Option<(FriControl, CmdFlags)> {
        self.last.as_ref().map(|m| (m.robot.control, self.flags))
    }

    /// The counters.
    pub fn stats(&self) -> RemoteStats {
        self.stats
    }

    /// Counts a datagram dropped by the transport for its source address.
    pub fn count_foreign(&mut self) {
        self.stats.foreign += 1;
    }

    /// Whether a datagram from `from` is the KRC's: the configured address, and the
    /// configured port or, with `krc_port = 0`, the port pinned by
    /// [`pin_krc_port`](Session::pin_krc_port) once one is.
    pub fn is_from_krc(&self, from: SocketAddr) -> bool {
        from.ip() == self.config.krc_address && self.krc_port.is_none_or(|p| p == from.port())
    }

    /// The KRC's source port: the configured one, or the one pinned from the first valid
    /// measurement; `None` while any port of the KRC's address is accepted.
    pub fn krc_port(&self) -> Option<u16> {
        self.krc_port
    }

    /// Pins the KRC's source port to `port` unless one is already set: called by the
    /// transport after the first measurement that decoded, so that no other port of the
    /// KRC's address is answered for the rest of the session.
    pub fn pin_krc_port(&mut self, port: u16) {
        if self.krc_port.is_none() {
            self.krc_port = Some(port);
        }
    }

    /// Counts an answer the transport failed to send.
    pub fn count_send_error(&mut self) {
        self.stats.send_errors += 1;
    }
}
