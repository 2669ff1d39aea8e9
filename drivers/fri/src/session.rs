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
                let dt = f64::from(msr.intf.desired_msr_sample_time) * f64::from(gap);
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
        self.answer(&msr);
        self.answer.encode(out);
        self.stats.measurements += 1;
        self.last = Some(msr);
        self.last_at = Some(now);
        Ok(true)
    }

    /// Builds the answer to `msr` in `self.answer`.
    fn answer(&mut self, msr: &MsrData) {
        self.send_seq = self.send_seq.wrapping_add(1);
        let state = msr.intf.state;
        let commanding = state == FriState::Command && msr.robot.powered();
        if state != FriState::Command {
            // Section 1.4: flags may change in monitor mode only.
            self.flags = CmdFlags::for_control(msr.robot.control);
        }
        let mirror = msr.commanded_joint_positions();
        let jnt_pos = match (commanding, self.target) {
            (true, Some(target)) if link_quality(msr.intf.quality) >= LinkQuality::Ok => {
                self.stats.commanded += 1;
                let from = self.sent.unwrap_or(mirror);
                self.step_toward(from, &target, f64::from(msr.intf.desired_cmd_sample_time))
            }
            // In command mode without a target (or with a poor link): hold what was sent.
            (true, _) => self.sent.unwrap_or(mirror),
            // Section 2.3: mirror the KRC; a target from before does not survive the switch.
            (false, _) => {
                self.target = None;
                mirror
            }
        };
        self.sent = if commanding { Some(jnt_pos) } else { None };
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

    /// Counts an answer the transport failed to send.
    pub fn count_send_error(&mut self) {
        self.stats.send_errors += 1;
    }
}
