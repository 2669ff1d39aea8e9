//! The devices of a rig behind the `hal` traits, whatever their backends: one enum per device
//! kind, one error type across every backend ([`DeviceError`]), and the traffic counters each
//! link keeps ([`LinkTraffic`]).
//!
//! Every variant forwards to its backend without allocating; an error keeps its backend's
//! own type, so the runtime can log its full message and still reduce it to its
//! [`tandem_hal::ErrorKind`].

use tandem_ardrone::{ArDroneError, ArDroneHandle};
use tandem_canopen::{CanOpenBaseHandle, CanOpenError, SocketCanBus, UdpBus};
use tandem_ethercat::{EthercatBaseHandle, EthercatError};
use tandem_fri::{FriError, FriRemoteHandle};
use tandem_hal::{
    ArmState, BaseLimits, BaseState, CameraLimits, DroneState, DroneVelocity, ErrorKind, ErrorType,
    FlyingCamera, HapticDevice, HapticInfo, HapticSample, JointArm, JointLimits, MonotonicClock,
    OmniBase, Twist2, Vector3,
};
use tandem_haptics::falcon::{FalconError, FalconHandle};
use tandem_haptics::haply::{Haply, HaplyError};
use tandem_haptics::rosbridge::{RosbridgeError, RosbridgeOmni};
use tandem_sim::{SimDrone, SimError, SimHaptic, SimLwr, SimOmniBase};

/// The clock every real driver of a rig shares (one epoch, so that their timestamps compare).
pub type WallClock = MonotonicClock;

/// An error of any device of a rig: the backend's own error, unchanged.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceError {
    /// A simulated device.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A Novint Falcon.
    #[error(transparent)]
    Falcon(#[from] FalconError),
    /// A Haply Inverse3.
    #[error(transparent)]
    Haply(#[from] HaplyError),
    /// A Phantom Omni through rosbridge.
    #[error(transparent)]
    Rosbridge(#[from] RosbridgeError),
    /// The EtherCAT base.
    #[error(transparent)]
    Ethercat(#[from] EthercatError),
    /// The CANopen base.
    #[error(transparent)]
    CanOpen(#[from] CanOpenError),
    /// The CAN bus of the CANopen base, before the master runs on it.
    #[error(transparent)]
    CanBus(#[from] tandem_canopen::BusError),
    /// The FRI arm.
    #[error(transparent)]
    Fri(#[from] FriError),
    /// The AR.Drone.
    #[error(transparent)]
    ArDrone(#[from] ArDroneError),
}

impl tandem_hal::Error for DeviceError {
    fn kind(&self) -> ErrorKind {
        match self {
            DeviceError::Sim(e) => e.kind(),
            DeviceError::Falcon(e) => e.kind(),
            DeviceError::Haply(e) => e.kind(),
            DeviceError::Rosbridge(e) => e.kind(),
            DeviceError::Ethercat(e) => e.kind(),
            DeviceError::CanOpen(e) => e.kind(),
            DeviceError::CanBus(e) => e.kind(),
            DeviceError::Fri(e) => e.kind(),
            DeviceError::ArDrone(e) => e.kind(),
        }
    }
}

/// What a link has carried since it was connected, in the driver's own units of traffic
/// (packets, datagrams, frames or cycles; simulated devices count nothing).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkTraffic {
    /// Messages sent to the device.
    pub sent: u64,
    /// Messages received from it and accepted.
    pub received: u64,
    /// Messages received and dropped as malformed.
    pub malformed: u64,
}

/// Runs `$body` on the backend of whichever variant `$value` holds.
macro_rules! each {
    ($value:expr, $device:ident => $body:expr, [$($variant:path),+ $(,)?]) => {
        match $value {
            $($variant($device) => $body,)+
        }
    };
}

/// The haptic device of a rig.
#[derive(Debug)]
#[non_exhaustive]
pub enum RigHaptic {
    /// Simulated (`backend = "sim"`).
    Sim(SimHaptic),
    /// A Novint Falcon on its serial port, on its I/O thread.
    Falcon(FalconHandle<WallClock>),
    /// A Haply Inverse3 through its service.
    Haply(Haply<WallClock>),
    /// A Phantom Omni through rosbridge.
    Rosbridge(RosbridgeOmni<WallClock>),
}

impl ErrorType for RigHaptic {
    type Error = DeviceError;
}

macro_rules! haptic {
    ($value:expr, $d:ident => $body:expr) => {
        each!($value, $d => $body, [RigHaptic::Sim, RigHaptic::Falcon, RigHaptic::Haply, RigHaptic::Rosbridge])
    };
}

impl HapticDevice for RigHaptic {
    fn sample(&mut self) -> Result<HapticSample, DeviceError> {
        haptic!(self, d => d.sample().map_err(DeviceError::from))
    }

    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), DeviceError> {
        haptic!(self, d => d.set_force(force).map_err(DeviceError::from))
    }

    fn info(&self) -> HapticInfo {
        haptic!(self, d => d.info())
    }
}

impl RigHaptic {
    /// The link's traffic so far.
    pub fn traffic(&self) -> LinkTraffic {
        match self {
            RigHaptic::Sim(_) => LinkTraffic::default(),
            RigHaptic::Falcon(d) => {
                let s = d.stats();
                LinkTraffic {
                    sent: s.sent,
                    received: s.received,
                    malformed: s.malformed,
                }
            }
            RigHaptic::Haply(d) => {
                let s = d.stats();
                LinkTraffic {
                    sent: s.commands_sent,
                    received: s.state_frames,
                    malformed: s.malformed,
                }
            }
            RigHaptic::Rosbridge(d) => {
                let s = d.stats();
                LinkTraffic {
                    sent: s.forces_sent,
                    received: s.poses,
                    malformed: s.malformed,
                }
            }
        }
    }
}

/// The omni base of a rig.
#[derive(Debug)]
#[non_exhaustive]
pub enum RigBase {
    /// Simulated (`backend = "sim"`).
    Sim(SimOmniBase),
    /// CiA 402 drives on EtherCAT, on the cycle thread.
    Ethercat(EthercatBaseHandle),
    /// CiA 402 drives on CANopen over SocketCAN, on the pump thread.
    CanOpen(CanOpenBaseHandle<SocketCanBus, WallClock>),
    /// CiA 402 drives on a UDP-encapsulated CANopen bus, on the pump thread.
    CanOpenUdp(CanOpenBaseHandle<UdpBus, WallClock>),
}

impl ErrorType for RigBase {
    type Error = DeviceError;
}

macro_rules! base {
    ($value:expr, $d:ident => $body:expr) => {
        each!($value, $d => $body, [RigBase::Sim, RigBase::Ethercat, RigBase::CanOpen, RigBase::CanOpenUdp])
    };
}

impl OmniBase for RigBase {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), DeviceError> {
        base!(self, d => d.set_twist(twist).map_err(DeviceError::from))
    }

    fn state(&mut self) -> Result<BaseState, DeviceError> {
        base!(self, d => d.state().map_err(DeviceError::from))
    }

    fn enable(&mut self) -> Result<(), DeviceError> {
        base!(self, d => d.enable().map_err(DeviceError::from))
    }

    fn disable(&mut self) -> Result<(), DeviceError> {
        base!(self, d => d.disable().map_err(DeviceError::from))
    }

    fn quick_stop(&mut self) -> Result<(), DeviceError> {
        base!(self, d => d.quick_stop().map_err(DeviceError::from))
    }

    fn limits(&self) -> BaseLimits {
        base!(self, d => d.limits())
    }
}

impl RigBase {
    /// The link's traffic so far: process-data cycles (EtherCAT: one frame out and back per
    /// cycle) or CAN frames.
    pub fn traffic(&self) -> LinkTraffic {
        match self {
            RigBase::Sim(_) => LinkTraffic::default(),
            RigBase::Ethercat(d) => {
                let s = d.stats();
                LinkTraffic {
                    sent: s.cycles,
                    received: s.cycles.saturating_sub(s.working_counter_errors),
                    malformed: s.working_counter_errors,
                }
            }
            RigBase::CanOpen(d) => canopen_traffic(d.stats()),
            RigBase::CanOpenUdp(d) => canopen_traffic(d.stats()),
        }
    }
}

fn canopen_traffic(s: tandem_canopen::MasterStats) -> LinkTraffic {
    LinkTraffic {
        sent: s.cycles,
        received: s.frames,
        malformed: s.malformed,
    }
}

/// The arm of a rig.
#[derive(Debug)]
#[non_exhaustive]
pub enum RigArm {
    /// Simulated (`backend = "sim"`).
    Sim(SimLwr),
    /// A KUKA LWR 4+ on FRI, on the remote's I/O thread.
    Fri(FriRemoteHandle<WallClock>),
}

impl ErrorType for RigArm {
    type Error = DeviceError;
}

impl JointArm<7> for RigArm {
    fn state(&mut self) -> Result<ArmState<7>, DeviceError> {
        each!(self, d => d.state().map_err(DeviceError::from), [RigArm::Sim, RigArm::Fri])
    }

    fn command_positions(&mut self, positions: [f64; 7]) -> Result<(), DeviceError> {
        each!(self, d => d.command_positions(positions).map_err(DeviceError::from), [RigArm::Sim, RigArm::Fri])
    }

    fn limits(&self) -> JointLimits<7> {
        each!(self, d => d.limits(), [RigArm::Sim, RigArm::Fri])
    }
}

use tandem_fri::handshake::{KRL_REQUEST_COMMAND, KRL_REQUEST_INDEX, KRL_REQUEST_MONITOR};

impl RigArm {
    /// Asks the arm's controller for command mode (FRI: the KRL handshake); a simulated arm
    /// is always commandable.
    pub fn request_command_mode(&mut self) {
        if let RigArm::Fri(d) = self {
            d.with(|s| {
                if let Some(slot) = s.krl_out().int.get_mut(KRL_REQUEST_INDEX) {
                    *slot = KRL_REQUEST_COMMAND;
                }
            });
        }
    }

    /// Asks the arm's controller for monitor mode: it holds the arm itself and stops
    /// executing commands.
    pub fn request_monitor_mode(&mut self) {
        if let RigArm::Fri(d) = self {
            d.with(|s| {
                if let Some(slot) = s.krl_out().int.get_mut(KRL_REQUEST_INDEX) {
                    *slot = KRL_REQUEST_MONITOR;
                }
            });
        }
    }

    /// The link's traffic so far (FRI datagrams).
    pub fn traffic(&self) -> LinkTraffic {
        match self {
            RigArm::Sim(_) => LinkTraffic::default(),
            RigArm::Fri(d) => {
                let s = d.stats();
                LinkTraffic {
                    sent: s.measurements.saturating_sub(s.send_errors),
                    received: s.measurements,
                    malformed: s.malformed,
                }
            }
        }
    }
}

/// The drone of a rig.
#[derive(Debug)]
#[non_exhaustive]
pub enum RigDrone {
    /// Simulated (`backend = "sim"`).
    Sim(SimDrone),
    /// A Parrot AR.Drone 2.0, on its I/O thread.
    ArDrone(ArDroneHandle<WallClock>),
}

impl ErrorType for RigDrone {
    type Error = DeviceError;
}

macro_rules! drone {
    ($value:expr, $d:ident => $body:expr) => {
        each!($value, $d => $body, [RigDrone::Sim, RigDrone::ArDrone])
    };
}

impl FlyingCamera for RigDrone {
    fn takeoff(&mut self) -> Result<(), DeviceError> {
        drone!(self, d => d.takeoff().map_err(DeviceError::from))
    }

    fn land(&mut self) -> Result<(), DeviceError> {
        drone!(self, d => d.land().map_err(DeviceError::from))
    }

    fn hover(&mut self) -> Result<(), DeviceError> {
        drone!(self, d => d.hover().map_err(DeviceError::from))
    }

    fn emergency(&mut self) -> Result<(), DeviceError> {
        drone!(self, d => d.emergency().map_err(DeviceError::from))
    }

    fn clear_emergency(&mut self) -> Result<(), DeviceError> {
        drone!(self, d => d.clear_emergency().map_err(DeviceError::from))
    }

    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), DeviceError> {
        drone!(self, d => d.set_velocity(velocity).map_err(DeviceError::from))
    }

    fn state(&mut self) -> Result<DroneState, DeviceError> {
        drone!(self, d => d.state().map_err(DeviceError::from))
    }

    fn limits(&self) -> CameraLimits {
        drone!(self, d => d.limits())
    }
}

impl RigDrone {
    /// The link's traffic so far (AT datagrams out, navdata in).
    pub fn traffic(&self) -> LinkTraffic {
        match self {
            RigDrone::Sim(_) => LinkTraffic::default(),
            RigDrone::ArDrone(d) => {
                let s = d.stats();
                LinkTraffic {
                    sent: s.at_datagrams,
                    received: s.navdata_accepted,
                    malformed: s.navdata_malformed,
                }
            }
        }
    }
}
