//! What the emulators report: the ground truth ([`WorldView`]) and the counters
//! ([`EmulatorReport`]).

use core::fmt;

use serde::Serialize;

/// Ground truth of every emulated device (`None` for a device not emulated).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[non_exhaustive]
pub struct WorldView {
    /// The base in the world frame, from the emulated wheels' travel through the rig's wheel
    /// layout (the base starts at the origin, heading along X, when the emulator starts).
    pub base_pose: Option<tandem_hal::Pose2>,
    /// The emulated KRC's joints (the simulated LWR's true positions), rad.
    pub arm_positions: Option<[f64; 7]>,
    /// The emulated drone's true camera pose `T_c^s`, world frame.
    pub drone_camera: Option<nalgebra::Isometry3<f64>>,
    /// The emulated drone's flight state, as its navdata reports it.
    pub drone_flight: Option<tandem_hal::FlightState>,
}

/// Per-emulator counters and state, one entry per emulated device.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
#[non_exhaustive]
pub struct EmulatorReport {
    /// The haptic device's emulator.
    pub haptic: Option<HapticReport>,
    /// The base's emulated drives.
    pub base: Option<BaseReport>,
    /// The emulated KRC.
    pub arm: Option<ArmReport>,
    /// The emulated AR.Drone.
    pub drone: Option<DroneReport>,
}

/// The haptic emulator.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
#[non_exhaustive]
pub struct HapticReport {
    /// `"falcon"`, `"haply"` or `"rosbridge"`.
    pub device: &'static str,
    /// What the driver sent that the emulator handled: Falcon host packets answered, Haply
    /// client messages, rosbridge force messages.
    pub received: u64,
    /// What the emulator sent: Falcon answers, Haply frames, rosbridge poses.
    pub sent: u64,
    /// Whether a driver is connected (Falcon: firmware running; Haply and rosbridge: a
    /// client open).
    pub connected: bool,
    /// Killed by [`EmulatedRig::kill`](crate::EmulatedRig::kill) (or stopped).
    pub killed: bool,
}

/// One emulated CiA 402 drive.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
#[non_exhaustive]
pub struct DriveReport {
    /// The CiA 402 state's name (`"operation enabled"`, `"quick stop active"`, ...).
    pub state: &'static str,
    /// The statusword's switched-on bit (bit 1).
    pub switched_on: bool,
    /// In quick stop active.
    pub quick_stopped: bool,
    /// In fault or fault reaction active.
    pub fault: bool,
    /// 0x603F.
    pub error_code: u16,
    /// The wheel's speed, rad/s (the drive's own count direction converted by the rig's
    /// `invert`).
    pub wheel_speed: f64,
}

/// The base's emulated drives.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
#[non_exhaustive]
pub struct BaseReport {
    /// `"ethercat"` (in process), `"ethercat raw <iface>"` or `"canopen udp <addr>"`.
    pub bus: String,
    /// EtherCAT: frames the line processed; CANopen: frames received from the master.
    pub frames_received: u64,
    /// EtherCAT: frames answered; CANopen: frames sent to the master.
    pub frames_sent: u64,
    /// Each drive, in wheel order.
    pub drives: Vec<DriveReport>,
    /// Why the emulator stopped by itself, if it did.
    pub error: Option<String>,
    /// Killed by [`EmulatedRig::kill`](crate::EmulatedRig::kill).
    pub killed: bool,
}

/// The emulated KRC.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
#[non_exhaustive]
pub struct ArmReport {
    /// `$FriState`: `"OFF"`, `"MON"` or `"CMD"`.
    pub state: &'static str,
    /// `$FriQuality`: `"unacceptable"`, `"bad"`, `"ok"`, `"perfect"`.
    pub quality: &'static str,
    /// Whether the drives are on.
    pub powered: bool,
    /// Where the measurements go, once the remote is attached.
    pub remote: Option<String>,
    /// Measurements sent.
    pub datagrams_sent: u64,
    /// Commands received (well formed, from the remote).
    pub datagrams_received: u64,
    /// Measurements without an answer in time.
    pub missed: u64,
    /// Whether the remote answered within the last 10 cycles (at least 50 ms).
    pub remote_sending: bool,
    /// `friStart`s granted by the KRL handshake.
    pub starts: u64,
    /// `friStop`s done by the KRL handshake.
    pub stops: u64,
    /// Falls back from CMD to MON forced by the KRC's checks or the quality.
    pub fallbacks: u64,
    /// The KRC's last error event, if any.
    pub last_error: Option<String>,
    /// Why the emulator stopped by itself, if it did.
    pub error: Option<String>,
    /// Killed by [`EmulatedRig::kill`](crate::EmulatedRig::kill).
    pub killed: bool,
}

/// The emulated AR.Drone.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
#[non_exhaustive]
pub struct DroneReport {
    /// The flight state (`"landed"`, `"taking off"`, `"hovering"`, `"flying"`, `"landing"`,
    /// `"emergency"`, `"init"`).
    pub flight: &'static str,
    /// AT commands accepted.
    pub at_commands: u64,
    /// Navdata packets sent.
    pub navdata_sent: u64,
    /// Times the link was lost (COM_LOST).
    pub links_lost: u64,
    /// Whether the driver has woken the navdata stream (since start or the last loss).
    pub navdata_client: bool,
    /// Why the emulator stopped by itself, if it did.
    pub error: Option<String>,
    /// Killed by [`EmulatedRig::kill`](crate::EmulatedRig::kill).
    pub killed: bool,
}

/// The name of a flight state, for reports.
pub(crate) fn flight_name(flight: tandem_hal::FlightState) -> &'static str {
    use tandem_hal::FlightState as F;
    match flight {
        F::Init => "init",
        F::Landed => "landed",
        F::TakingOff => "taking off",
        F::Hovering => "hovering",
        F::Flying => "flying",
        F::Landing => "landing",
        F::Emergency => "emergency",
        _ => "unknown",
    }
}

fn killed(k: bool) -> &'static str {
    if k { " (killed)" } else { "" }
}

fn error(e: Option<&String>) -> String {
    e.map(|e| format!(", stopped: {e}")).unwrap_or_default()
}

impl fmt::Display for EmulatorReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.haptic.is_none()
            && self.base.is_none()
            && self.arm.is_none()
            && self.drone.is_none()
        {
            return writeln!(f, "no device emulated");
        }
        if let Some(h) = &self.haptic {
            writeln!(
                f,
                "haptic ({}){}: {} received, {} sent, {}",
                h.device,
                killed(h.killed),
                h.received,
                h.sent,
                if h.connected {
                    "driver connected"
                } else {
                    "no driver"
                }
            )?;
        }
        if let Some(b) = &self.base {
            let drives: Vec<String> = b
                .drives
                .iter()
                .enumerate()
                .map(|(i, d)| format!("{} {} {:.2} rad/s", i + 1, d.state, d.wheel_speed))
                .collect();
            writeln!(
                f,
                "base ({}){}: {} frames in, {} out; drives: {}{}",
                b.bus,
                killed(b.killed),
                b.frames_received,
                b.frames_sent,
                drives.join(", "),
                error(b.error.as_ref())
            )?;
        }
        if let Some(a) = &self.arm {
            writeln!(
                f,
                "arm (KRC){}: {} quality {} drives {}, {} measurements sent, {} commands received ({} missed), remote {}, {} starts {} stops {} fallbacks{}{}",
                killed(a.killed),
                a.state,
                a.quality,
                if a.powered { "on" } else { "off" },
                a.datagrams_sent,
                a.datagrams_received,
                a.missed,
                if a.remote_sending {
                    "sending"
                } else {
                    "silent"
                },
                a.starts,
                a.stops,
                a.fallbacks,
                a.last_error
                    .as_ref()
                    .map(|e| format!(", last KRC error: {e}"))
                    .unwrap_or_default(),
                error(a.error.as_ref())
            )?;
        }
        if let Some(d) = &self.drone {
            writeln!(
                f,
                "drone (AR.Drone){}: {}, {} AT commands, {} navdata sent, {} links lost{}",
                killed(d.killed),
                d.flight,
                d.at_commands,
                d.navdata_sent,
                d.links_lost,
                error(d.error.as_ref())
            )?;
        }
        Ok(())
    }
}
