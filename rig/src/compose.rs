//! The composition root: a [`RigConfig`] in, the four devices connected behind their traits
//! and bound to the controller's [`Runtime`] out ([`Rig`]).
//!
//! Real drivers share one [`WallClock`]. The simulated devices of the rig live on one
//! [`SimWorld`]: in a real-time run it is stepped to the wall clock before every cycle; in a
//! lockstep run (every device simulated) its manual clock *is* the runtime's clock, and each
//! cycle makes one period pass at once.

use core::sync::atomic::{AtomicBool, Ordering};
use core::time::Duration;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};

use tandem_ardrone::ArDrone;
use tandem_canopen::{BusError, CanBus, CanOpenBase, CanOpenBaseHandle, SocketCanBus, UdpBus};
use tandem_controller::runtime::{Devices, OperatorPanel, Runtime};
use tandem_controller::supervisor::Link;
use tandem_ethercat::{EthercatBase, SyncMode, Transport};
use tandem_fri::FriRemote;
use tandem_hal::config::InvalidConfig;
use tandem_hal::{
    Clock, FlightState, FlyingCamera, HapticDevice, JointArm, LinkMode, ManualClock, MonoTime,
    OmniBase, Twist2,
};
use tandem_haptics::falcon::Falcon;
use tandem_haptics::haply::Haply;
use tandem_haptics::rosbridge::RosbridgeOmni;
use tandem_sim::SimWorld;

use crate::devices::{DeviceError, RigArm, RigBase, RigDrone, RigHaptic, WallClock};
use crate::pace::sleep_until;
use crate::{ArmBackend, BaseBackend, DroneBackend, HapticBackend, RigConfig};

/// The runtime of a rig: the controller bound to the rig's devices.
pub type RigRuntime = Runtime<RigHaptic, RigBase, RigArm, RigDrone, RigClock>;

/// The runtime's clock: the wall clock, or the simulated world's manual clock in lockstep.
#[derive(Clone, Debug)]
pub enum RigClock {
    /// Real time (the clock the drivers share).
    Wall(WallClock),
    /// Simulated time, advanced by the world (lockstep).
    Manual(ManualClock),
}

impl Clock for RigClock {
    fn now(&self) -> MonoTime {
        match self {
            RigClock::Wall(c) => c.now(),
            RigClock::Manual(c) => c.now(),
        }
    }
}

/// How to connect a rig.
#[derive(Debug, Default)]
#[non_exhaustive]
pub struct ConnectOptions {
    /// The EtherCAT transport to use instead of the raw socket on `[base.ethercat] interface`
    /// (an in-process emulated chain).
    pub ethercat_transport: Option<Transport>,
    /// Run on the simulated world's manual clock, as fast as possible (every device must be
    /// simulated).
    pub lockstep: bool,
    /// The drivers' clock (default: a new one).
    pub clock: Option<WallClock>,
}

/// What one device is, for people: printed when the rig connects.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct DeviceIdentity {
    /// The link: `haptic`, `base`, `arm` or `drone`.
    pub link: &'static str,
    /// The backend, as written in the rig file.
    pub backend: &'static str,
    /// What was found: the device, its address, its firmware or drives.
    pub description: String,
}

/// A rig that could not be built, connected or made ready.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RigError {
    /// The configuration cannot be used.
    #[error("invalid configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// `--lockstep` with a device that is not simulated.
    #[error("lockstep needs every device simulated, but the {link} uses `{backend}`")]
    NotSimulated {
        /// The link.
        link: &'static str,
        /// Its backend.
        backend: &'static str,
    },
    /// A device did not connect.
    #[error("{link} ({backend}): {what}: {source}")]
    Connect {
        /// The link.
        link: &'static str,
        /// Its backend.
        backend: &'static str,
        /// What was tried, with the address or path.
        what: String,
        /// The driver's error.
        #[source]
        source: Box<DeviceError>,
    },
    /// A device connected but did not become ready in time.
    #[error("{link} ({backend}) not ready after {waited:.1?}: {problem}; {hint}")]
    NotReady {
        /// The link.
        link: &'static str,
        /// Its backend.
        backend: &'static str,
        /// How long the rig waited.
        waited: Duration,
        /// The last thing seen wrong (the driver's error, or the state it was in).
        problem: String,
        /// What to check.
        hint: String,
    },
    /// The wait was interrupted (Ctrl-C).
    #[error("interrupted while waiting for the {link}")]
    Interrupted {
        /// The link waited for.
        link: &'static str,
    },
    /// The controller refused to start (the base did not enable).
    #[error("{0}")]
    Start(#[from] tandem_controller::runtime::DeviceCallError),
}

/// One step of [`Rig::safe_stop`] and how it went.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct StopStep {
    /// What the step does.
    pub step: &'static str,
    /// Whether it did it.
    pub ok: bool,
    /// What happened, for people.
    pub outcome: String,
}

/// How [`Rig::safe_stop`] treats the drone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafeStopOptions {
    /// Land the drone after it has hovered (otherwise it is left hovering).
    pub land: bool,
    /// How long the base may take to ramp down before it is quick-stopped anyway, s.
    pub base_ramp_timeout: Duration,
    /// How long the arm's controller may take to return to monitor mode.
    pub arm_timeout: Duration,
    /// How long the drone may take to land.
    pub land_timeout: Duration,
}

impl Default for SafeStopOptions {
    fn default() -> Self {
        SafeStopOptions {
            land: true,
            base_ramp_timeout: Duration::from_secs(3),
            arm_timeout: Duration::from_secs(2),
            land_timeout: Duration::from_secs(15),
        }
    }
}

/// A base below this planar speed (m/s) and yaw rate (rad/s) counts as stopped.
const STOPPED_SPEED: f64 = 0.005;

/// How often the waits of start-up and safe stop look at the devices.
const POLL: Duration = Duration::from_millis(10);

/// The CANopen master on `bus` (as opened, on `on`), on its pump thread.
fn start_canopen<B: CanBus + Send + 'static>(
    bus: Result<B, BusError>,
    on: String,
    wall: WallClock,
    config: &tandem_canopen::CanOpenBaseConfig,
) -> Result<CanOpenBaseHandle<B, WallClock>, RigError> {
    let error = |what: String| {
        move |source: DeviceError| RigError::Connect {
            link: "base",
            backend: "canopen",
            what,
            source: Box::new(source),
        }
    };
    let bus = bus
        .map_err(DeviceError::from)
        .map_err(error(format!("opening the bus on {on}")))?;
    CanOpenBase::connect(bus, wall, config)
        .and_then(|b| b.spawn(Duration::from_millis(1)))
        .map_err(DeviceError::from)
        .map_err(error(format!("starting the CANopen master on {on}")))
}

/// The whole system: the devices of a rig file, connected, bound to the controller.
///
/// ```no_run
/// use tandem_controller::runtime::OperatorPanel;
/// use tandem_rig::{ConnectOptions, Rig, RigConfig};
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let config = RigConfig::load("rig.toml".as_ref())?;
/// let mut rig = Rig::connect(&config, ConnectOptions::default())?;
/// rig.wait_ready(std::time::Duration::from_secs(10), &Default::default())?;
/// let panel = OperatorPanel::new();
/// rig.run(&panel, Some(5_000), |_runtime| {}); // five seconds at 1 kHz
/// for step in rig.safe_stop(&Default::default()) {
///     println!("{}: {}", step.step, step.outcome);
/// }
/// # Ok(())
/// # }
/// ```
pub struct Rig {
    runtime: RigRuntime,
    world: Option<SimWorld>,
    wall: WallClock,
    lockstep: bool,
    identities: [DeviceIdentity; 4],
    hints: [String; 4],
    fri_local: Option<SocketAddr>,
    real_drone: bool,
}

impl core::fmt::Debug for Rig {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Rig")
            .field("identities", &self.identities)
            .field("lockstep", &self.lockstep)
            .finish_non_exhaustive()
    }
}

/// The unspecified address of `peer`'s family, port 0: where a client socket binds.
fn any_local(peer: SocketAddr) -> SocketAddr {
    let ip = match peer.ip() {
        IpAddr::V4(v4) if v4.is_loopback() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        IpAddr::V6(_) => IpAddr::V6(Ipv6Addr::UNSPECIFIED),
    };
    SocketAddr::new(ip, 0)
}

impl Rig {
    /// Builds every device of `config` on its backend and binds them to the controller. Real
    /// drivers are connected (sockets bound, sessions started) but not yet waited for: call
    /// [`Rig::wait_ready`].
    ///
    /// # Errors
    /// [`RigError::Connect`] naming the first device that failed and what was tried;
    /// [`RigError::Config`]; [`RigError::NotSimulated`] for a lockstep rig with real devices.
    pub fn connect(config: &RigConfig, mut options: ConnectOptions) -> Result<Rig, RigError> {
        config.validate()?;
        let wall = options.clock.take().unwrap_or_default();
        let backends = [
            ("haptic", config.haptic.backend.as_str()),
            ("base", config.base.backend.as_str()),
            ("arm", config.arm.backend.as_str()),
            ("drone", config.drone.backend.as_str()),
        ];
        if options.lockstep
            && let Some(&(link, backend)) = backends.iter().find(|(_, b)| *b != "sim")
        {
            return Err(RigError::NotSimulated { link, backend });
        }
        let mut world = backends
            .iter()
            .any(|(_, b)| *b == "sim")
            .then(|| SimWorld::new(config.rig.seed));
        let seed = config.rig.seed;
        let connect_error = |link: &'static str, backend: &'static str, what: String| {
            move |source: DeviceError| RigError::Connect {
                link,
                backend,
                what,
                source: Box::new(source),
            }
        };

        let (haptic, haptic_id, haptic_hint) = match config.haptic.backend {
            HapticBackend::Sim => {
                let w = world.as_mut().ok_or(RigError::NotSimulated {
                    link: "haptic",
                    backend: "sim",
                })?;
                let h = w
                    .add_configured_haptic(&config.haptic.sim)
                    .map_err(|e| e.within("haptic.sim"))?;
                (
                    RigHaptic::Sim(h),
                    format!("simulated stylus (seed {seed})"),
                    String::new(),
                )
            }
            HapticBackend::Falcon => {
                let c = &config.haptic.falcon;
                let what = format!(
                    "connecting the Falcon on {} with firmware {}",
                    c.port,
                    c.firmware.display()
                );
                let falcon = Falcon::connect(c, wall)
                    .and_then(Falcon::spawn)
                    .map_err(DeviceError::from)
                    .map_err(connect_error("haptic", "falcon", what))?;
                (
                    RigHaptic::Falcon(falcon),
                    format!("Novint Falcon on {}", c.port),
                    format!(
                        "is the Falcon powered and on {} (`tandem haptic list`)?",
                        c.port
                    ),
                )
            }
            HapticBackend::Haply => {
                let c = &config.haptic.haply;
                let what = format!("connecting to the Haply service at {}", c.url);
                let haply = Haply::connect(c.clone(), wall)
                    .map_err(DeviceError::from)
                    .map_err(connect_error("haptic", "haply", what))?;
                let id = format!("Haply Inverse3 {} at {}", haply.device_id(), c.url);
                (
                    RigHaptic::Haply(haply),
                    id,
                    format!(
                        "is the Haply service running at {} with the device on?",
                        c.url
                    ),
                )
            }
            HapticBackend::Rosbridge => {
                let c = &config.haptic.rosbridge;
                let what = format!("connecting to rosbridge at {}", c.url);
                let omni = RosbridgeOmni::connect(c, wall)
                    .map_err(DeviceError::from)
                    .map_err(connect_error("haptic", "rosbridge", what))?;
                (
                    RigHaptic::Rosbridge(omni),
                    format!("Phantom Omni through rosbridge at {}", c.url),
                    format!(
                        "are rosbridge ({}) and the Omni's ROS driver publishing?",
                        c.url
                    ),
                )
            }
        };

        let (base, base_id, base_hint) = match config.base.backend {
            BaseBackend::Sim => {
                let w = world.as_mut().ok_or(RigError::NotSimulated {
                    link: "base",
                    backend: "sim",
                })?;
                let b = w
                    .add_base(&config.base.sim)
                    .map_err(|e| e.within("base.sim"))?;
                (
                    RigBase::Sim(b),
                    format!("simulated omni base (seed {seed})"),
                    String::new(),
                )
            }
            BaseBackend::Ethercat => {
                let c = &config.base.ethercat;
                let (transport, on) = match options.ethercat_transport.take() {
                    Some(t) => (t, "an in-process chain".to_string()),
                    None => (
                        Transport::Interface(c.interface.clone()),
                        format!("interface {}", c.interface),
                    ),
                };
                let what = format!("bringing {} CiA 402 drives to OP on {on}", c.drives.len());
                let base = EthercatBase::connect(transport, wall, c)
                    .map_err(DeviceError::from)
                    .map_err(connect_error("base", "ethercat", what.clone()))?;
                let drives: Vec<String> = base
                    .drives()
                    .iter()
                    .map(|d| format!("{:#06x} `{}`", d.address, d.name))
                    .collect();
                let sync = match base.sync_mode() {
                    SyncMode::DcSync0 => "DC SYNC0",
                    _ => "free run",
                };
                let id = format!(
                    "EtherCAT on {on}: {} ({sync}, {} s cycle)",
                    drives.join(", "),
                    c.cycle_period
                );
                let handle = base
                    .spawn()
                    .map_err(DeviceError::from)
                    .map_err(connect_error("base", "ethercat", what))?;
                (
                    RigBase::Ethercat(handle),
                    id,
                    format!(
                        "are the drives powered, enabled by their STO input and free of faults (`tandem ecat scan {}`)?",
                        c.interface
                    ),
                )
            }
            BaseBackend::Canopen => {
                let c = &config.base.canopen;
                match c.udp_peer {
                    Some(peer) => (
                        RigBase::CanOpenUdp(start_canopen(
                            UdpBus::with_peers(any_local(peer), &[peer]),
                            format!("UDP peer {peer}"),
                            wall,
                            c,
                        )?),
                        format!("CANopen over UDP to {peer}: nodes {:?}", c.nodes),
                        format!(
                            "is the UDP bus at {peer} up and are nodes {:?} on it (`tandem canopen scan --udp-peer {peer}`)?",
                            c.nodes
                        ),
                    ),
                    None => (
                        RigBase::CanOpen(start_canopen(
                            SocketCanBus::open(&c.interface),
                            format!("SocketCAN interface {}", c.interface),
                            wall,
                            c,
                        )?),
                        format!("CANopen on {}: nodes {:?}", c.interface, c.nodes),
                        format!(
                            "is {} up at the drives' bit rate (`ip -details link show {}`) and are nodes {:?} powered?",
                            c.interface, c.interface, c.nodes
                        ),
                    ),
                }
            }
        };

        let mut fri_local = None;
        let (arm, arm_id, arm_hint) = match config.arm.backend {
            ArmBackend::Sim => {
                let w = world.as_mut().ok_or(RigError::NotSimulated {
                    link: "arm",
                    backend: "sim",
                })?;
                let a = w
                    .add_lwr(&config.arm.sim)
                    .map_err(|e| e.within("arm.sim"))?;
                (
                    RigArm::Sim(a),
                    format!("simulated LWR 4+ (seed {seed})"),
                    String::new(),
                )
            }
            ArmBackend::Fri => {
                let c = &config.arm.fri;
                let what = format!("binding the FRI remote on {}:{}", c.bind, c.port);
                let remote = FriRemote::connect(c, wall)
                    .and_then(FriRemote::spawn)
                    .map_err(DeviceError::from)
                    .map_err(connect_error("arm", "fri", what))?;
                let local = remote.local_addr();
                fri_local = Some(local);
                (
                    RigArm::Fri(remote),
                    format!(
                        "FRI remote on {local}, KRC at {}{}",
                        c.krc_address,
                        if c.krc_port == 0 {
                            String::new()
                        } else {
                            format!(":{}", c.krc_port)
                        }
                    ),
                    format!(
                        "is the KRL program running friOpen and answering tandem's handshake ($FRI_FRM_INT[16] = 10 asks for friStart), with the drives on, and is UDP port {} open from {}?",
                        local.port(),
                        c.krc_address
                    ),
                )
            }
        };

        let real_drone = config.drone.backend != DroneBackend::Sim;
        let (drone, drone_id, drone_hint) = match config.drone.backend {
            DroneBackend::Sim => {
                let w = world.as_mut().ok_or(RigError::NotSimulated {
                    link: "drone",
                    backend: "sim",
                })?;
                let d = w
                    .add_drone(&config.drone.sim)
                    .map_err(|e| e.within("drone.sim"))?;
                (
                    RigDrone::Sim(d),
                    format!("simulated camera drone (seed {seed})"),
                    String::new(),
                )
            }
            DroneBackend::Ardrone => {
                let c = &config.drone.ardrone;
                let what = format!("opening the AR.Drone link to {}", c.address);
                let drone = ArDrone::connect(c, wall)
                    .and_then(ArDrone::spawn)
                    .map_err(DeviceError::from)
                    .map_err(connect_error("drone", "ardrone", what))?;
                (
                    RigDrone::ArDrone(drone),
                    format!(
                        "AR.Drone 2.0 at {} (AT {}, navdata {})",
                        c.address, c.at_port, c.navdata_port
                    ),
                    format!(
                        "is the drone on and this host on its Wi-Fi, with navdata from {}:{} reaching us?",
                        c.address, c.navdata_port
                    ),
                )
            }
        };

        let clock = match (&world, options.lockstep) {
            (Some(w), true) => RigClock::Manual(w.clock().clone()),
            _ => RigClock::Wall(wall),
        };
        let devices = Devices {
            haptic,
            base,
            arm,
            drone,
        };
        let runtime =
            Runtime::new(config.controller, devices, clock).map_err(|e| e.within("controller"))?;
        let identities = [
            (backends[0], haptic_id),
            (backends[1], base_id),
            (backends[2], arm_id),
            (backends[3], drone_id),
        ]
        .map(|((link, backend), description)| DeviceIdentity {
            link,
            backend,
            description,
        });
        Ok(Rig {
            runtime,
            world,
            wall,
            lockstep: options.lockstep,
            identities,
            hints: [haptic_hint, base_hint, arm_hint, drone_hint],
            fri_local,
            real_drone,
        })
    }

    /// The devices, as found.
    pub fn identities(&self) -> &[DeviceIdentity; 4] {
        &self.identities
    }

    /// Where the FRI remote listens, when the arm is on FRI.
    pub fn fri_local_addr(&self) -> Option<SocketAddr> {
        self.fri_local
    }

    /// Whether the drone is a real (or emulated) one rather than simulated.
    pub fn real_drone(&self) -> bool {
        self.real_drone
    }

    /// Whether the rig runs in lockstep on the simulated clock.
    pub fn is_lockstep(&self) -> bool {
        self.lockstep
    }

    /// The controller's runtime.
    pub fn runtime(&self) -> &RigRuntime {
        &self.runtime
    }

    /// The controller's runtime, mutably.
    pub fn runtime_mut(&mut self) -> &mut RigRuntime {
        &mut self.runtime
    }

    /// The world of the simulated devices, if any device is simulated.
    pub fn world(&self) -> Option<&SimWorld> {
        self.world.as_ref()
    }

    /// The drivers' clock.
    pub fn wall_clock(&self) -> &WallClock {
        &self.wall
    }

    /// Lets time pass until `deadline` on the runtime's clock: in real time, sleeps until it
    /// and steps the simulated devices to the wall clock; in lockstep, steps the world to it.
    fn pass_until(
        world: &mut Option<SimWorld>,
        wall: &WallClock,
        lockstep: bool,
        deadline: MonoTime,
    ) {
        if !lockstep {
            sleep_until(wall, deadline);
        }
        if let Some(world) = world.as_mut() {
            let target = if lockstep { deadline } else { wall.now() };
            let dt = target.saturating_duration_since(world.now());
            if !dt.is_zero() {
                world.step(dt);
            }
        }
    }

    /// Lets `d` pass (waits of start-up and stop).
    fn pass(&mut self, d: Duration) {
        let deadline = self.runtime.clock().now().saturating_add(d);
        Self::pass_until(&mut self.world, &self.wall, self.lockstep, deadline);
    }

    /// Asks the arm for command mode, enables the base, and waits until every link reports a
    /// fresh state (and the arm executes commands), at most `timeout`.
    ///
    /// # Errors
    /// [`RigError::NotReady`] naming the first device not ready, the last problem seen and what
    /// to check; [`RigError::Interrupted`] when `interrupted` is set; [`RigError::Start`] when
    /// the base refuses to enable.
    pub fn wait_ready(
        &mut self,
        timeout: Duration,
        interrupted: &AtomicBool,
    ) -> Result<(), RigError> {
        self.runtime.devices_mut().arm.request_command_mode();
        let start = self.runtime.clock().now();
        let mut enabled = false;
        loop {
            let waited = self.runtime.clock().now().saturating_duration_since(start);
            let problem = self.first_problem(enabled);
            if !enabled && problem.as_ref().is_none_or(|(link, _)| *link != Link::Base) {
                self.runtime.start()?;
                enabled = true;
                continue;
            }
            let Some((link, problem)) = problem else {
                if enabled {
                    return Ok(());
                }
                continue;
            };
            if interrupted.load(Ordering::Acquire) {
                return Err(RigError::Interrupted {
                    link: link.as_str(),
                });
            }
            if waited >= timeout {
                let i = link.index();
                return Err(RigError::NotReady {
                    link: link.as_str(),
                    backend: self.identities.get(i).map_or("", |d| d.backend),
                    waited,
                    problem,
                    hint: self.hints.get(i).cloned().unwrap_or_default(),
                });
            }
            self.pass(POLL);
        }
    }

    /// The first link that is not ready, and why.
    fn first_problem(&mut self, base_enabled: bool) -> Option<(Link, String)> {
        let d = self.runtime.devices_mut();
        if let Err(e) = d.haptic.sample() {
            return Some((Link::Haptic, e.to_string()));
        }
        match d.base.state() {
            Err(e) => return Some((Link::Base, e.to_string())),
            Ok(s) if base_enabled && !s.drive.enabled => {
                return Some((
                    Link::Base,
                    match s.drive.fault {
                        Some(f) => format!("the drives did not enable: fault {f:?}"),
                        None => "the drives are not enabled yet".to_string(),
                    },
                ));
            }
            Ok(_) => {}
        }
        match d.arm.state() {
            Err(e) => return Some((Link::Arm, e.to_string())),
            Ok(s) if s.link.mode != LinkMode::Command || !s.link.powered => {
                return Some((
                    Link::Arm,
                    format!(
                        "the arm's controller is in {:?} mode (quality {:?}, drives {}), not executing commands",
                        s.link.mode,
                        s.link.quality,
                        if s.link.powered { "on" } else { "off" }
                    ),
                ));
            }
            Ok(_) => {}
        }
        if let Err(e) = d.drone.state() {
            return Some((Link::Drone, e.to_string()));
        }
        None
    }

    /// One line per device with its state, after [`Rig::wait_ready`].
    pub fn state_lines(&mut self) -> [String; 4] {
        let d = self.runtime.devices_mut();
        let haptic = match d.haptic.sample() {
            Ok(s) => format!(
                "stylus at ({:.3}, {:.3}, {:.3}) m, deadman {}",
                s.pose.translation.vector.x,
                s.pose.translation.vector.y,
                s.pose.translation.vector.z,
                if s.buttons.primary {
                    "pressed"
                } else {
                    "released"
                }
            ),
            Err(e) => format!("error: {e}"),
        };
        let base = match d.base.state() {
            Ok(s) => format!(
                "{} wheels, drives {}{}, odometry ({:.3} m, {:.3} m, {:.1} deg)",
                s.wheels.len(),
                if s.drive.enabled {
                    "enabled"
                } else {
                    "disabled"
                },
                match s.drive.fault {
                    Some(f) => format!(", fault {f:?}"),
                    None => String::new(),
                },
                s.odometry.x,
                s.odometry.y,
                s.odometry.theta.to_degrees()
            ),
            Err(e) => format!("error: {e}"),
        };
        let arm = match d.arm.state() {
            Ok(s) => format!(
                "{:?} mode, quality {:?}, joints [{}] deg",
                s.link.mode,
                s.link.quality,
                s.measured
                    .iter()
                    .map(|q| format!("{:.1}", q.to_degrees()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            Err(e) => format!("error: {e}"),
        };
        let drone = match d.drone.state() {
            Ok(s) => format!(
                "{:?}, battery {:.0}%{}",
                s.flight,
                100.0 * s.battery,
                if s.battery_low { " (low)" } else { "" }
            ),
            Err(e) => format!("error: {e}"),
        };
        [haptic, base, arm, drone]
    }

    /// Runs the controller at `[controller] rate_hz` until `panel` asks to stop or
    /// `max_cycles` have run, calling `observe` after every cycle. Then every device holds
    /// ([`Runtime::hold_all`]); call [`Rig::safe_stop`] next.
    pub fn run(
        &mut self,
        panel: &OperatorPanel,
        max_cycles: Option<u64>,
        observe: impl FnMut(&mut RigRuntime),
    ) {
        let Rig {
            runtime,
            world,
            wall,
            lockstep,
            ..
        } = self;
        let lockstep = *lockstep;
        let mut pacer = |deadline: MonoTime| Self::pass_until(world, wall, lockstep, deadline);
        runtime.run_observed(&mut pacer, panel, max_cycles, observe);
    }

    /// Brings every device to rest, in this order, each step reported: the controller lets
    /// go (zero force, zero twist, hover); the base ramps to zero and quick-stops; the arm's
    /// controller takes the arm back (monitor mode); the drone hovers, then lands (when
    /// `options.land`). The links close when the rig is dropped.
    pub fn safe_stop(&mut self, options: &SafeStopOptions) -> Vec<StopStep> {
        let mut steps = Vec::new();
        self.runtime.hold_all();
        steps.push(StopStep {
            step: "disengage",
            ok: true,
            outcome: "zero force, zero twist, hover sent".to_string(),
        });
        steps.push(self.stop_base(options.base_ramp_timeout));
        steps.push(self.stop_arm(options.arm_timeout));
        steps.push(self.stop_drone(options.land, options.land_timeout));
        steps
    }

    fn stop_base(&mut self, timeout: Duration) -> StopStep {
        let start = self.runtime.clock().now();
        let mut last_speed = f64::NAN;
        let mut problem = None;
        loop {
            let d = self.runtime.devices_mut();
            let _ = d.base.set_twist(Twist2::ZERO);
            match d.base.state() {
                Ok(s) => {
                    last_speed = s.twist.vx.hypot(s.twist.vy);
                    if last_speed < STOPPED_SPEED && s.twist.wz.abs() < STOPPED_SPEED {
                        break;
                    }
                }
                Err(e) => {
                    problem = Some(e.to_string());
                    break;
                }
            }
            if self.runtime.clock().now().saturating_duration_since(start) >= timeout {
                break;
            }
            self.pass(POLL);
        }
        let ramp = self.runtime.clock().now().saturating_duration_since(start);
        let quick = self.runtime.devices_mut().base.quick_stop();
        match (problem, quick) {
            (None, Ok(())) => StopStep {
                step: "base",
                ok: true,
                outcome: format!(
                    "ramped to {last_speed:.3} m/s in {:.2} s, quick stop sent",
                    ramp.as_secs_f64()
                ),
            },
            (Some(p), Ok(())) => StopStep {
                step: "base",
                ok: false,
                outcome: format!("no state while ramping down ({p}); quick stop sent"),
            },
            (p, Err(e)) => StopStep {
                step: "base",
                ok: false,
                outcome: format!(
                    "quick stop refused: {e}{}",
                    p.map(|p| format!(" (while ramping: {p})"))
                        .unwrap_or_default()
                ),
            },
        }
    }

    fn stop_arm(&mut self, timeout: Duration) -> StopStep {
        let arm = &mut self.runtime.devices_mut().arm;
        if matches!(arm, RigArm::Sim(_)) {
            return StopStep {
                step: "arm",
                ok: true,
                outcome: "holds its last position".to_string(),
            };
        }
        arm.request_monitor_mode();
        let start = self.runtime.clock().now();
        loop {
            match self.runtime.devices_mut().arm.state() {
                Ok(s) if s.link.mode != LinkMode::Command => {
                    return StopStep {
                        step: "arm",
                        ok: true,
                        outcome: format!("held, the controller is back in {:?} mode", s.link.mode),
                    };
                }
                Ok(_) => {}
                Err(e) => {
                    return StopStep {
                        step: "arm",
                        ok: false,
                        outcome: format!("no state after asking for monitor mode: {e}"),
                    };
                }
            }
            if self.runtime.clock().now().saturating_duration_since(start) >= timeout {
                return StopStep {
                    step: "arm",
                    ok: false,
                    outcome: format!(
                        "still in command mode after {:.1} s (the remote mirrors the KRC's setpoint, so the arm holds)",
                        timeout.as_secs_f64()
                    ),
                };
            }
            self.pass(POLL);
        }
    }

    fn stop_drone(&mut self, land: bool, timeout: Duration) -> StopStep {
        let flight = match self.runtime.devices_mut().drone.state() {
            Ok(s) => s.flight,
            Err(e) => {
                return StopStep {
                    step: "drone",
                    ok: false,
                    outcome: format!("no state: {e} (its own watchdog hovers, then lands)"),
                };
            }
        };
        if !flight.is_airborne() {
            return StopStep {
                step: "drone",
                ok: true,
                outcome: format!("on the ground ({flight:?})"),
            };
        }
        let _ = self.runtime.devices_mut().drone.hover();
        if !land {
            return StopStep {
                step: "drone",
                ok: true,
                outcome: "hovering (not landed: --no-land-on-exit)".to_string(),
            };
        }
        if let Err(e) = self.runtime.devices_mut().drone.land() {
            return StopStep {
                step: "drone",
                ok: false,
                outcome: format!("land refused: {e}"),
            };
        }
        let start = self.runtime.clock().now();
        loop {
            match self.runtime.devices_mut().drone.state() {
                Ok(s) if s.flight == FlightState::Landed => {
                    return StopStep {
                        step: "drone",
                        ok: true,
                        outcome: format!(
                            "hovered, then landed in {:.1} s",
                            self.runtime
                                .clock()
                                .now()
                                .saturating_duration_since(start)
                                .as_secs_f64()
                        ),
                    };
                }
                Ok(_) => {}
                Err(e) => {
                    return StopStep {
                        step: "drone",
                        ok: false,
                        outcome: format!("lost while landing: {e}"),
                    };
                }
            }
            if self.runtime.clock().now().saturating_duration_since(start) >= timeout {
                return StopStep {
                    step: "drone",
                    ok: false,
                    outcome: format!("not landed after {:.0} s", timeout.as_secs_f64()),
                };
            }
            self.pass(POLL);
        }
    }
}
