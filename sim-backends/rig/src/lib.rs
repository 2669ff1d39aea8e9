#![doc = include_str!("../README.md")]
#![deny(missing_docs)]

mod arm;
mod base;
mod drone;
mod haptic;
mod report;
pub mod wire;

use core::time::Duration;
use std::net::SocketAddr;
use std::sync::Arc;

use parking_lot::{Condvar, Mutex};
use tandem_hal::{Clock as _, MonotonicClock};
use tandem_io::Worker;
use tandem_rig::{ArmBackend, BaseBackend, DroneBackend, HapticBackend, RigConfig};

pub use report::{
    ArmReport, BaseReport, DriveReport, DroneReport, EmulatorReport, HapticReport, WorldView,
};
pub use tandem_fri::handshake::{
    KRL_ACK_COMMAND, KRL_ACK_INDEX, KRL_ACK_MONITOR, KRL_REQUEST_COMMAND, KRL_REQUEST_INDEX,
    KRL_REQUEST_MONITOR,
};

/// How [`EmulatedRig::start`] emulates.
#[derive(Clone, Debug)]
pub struct EmulateOptions {
    /// EtherCAT only: serve the emulated drives on this raw network interface (the emulator's
    /// end of a veth pair; needs CAP_NET_RAW) instead of in process. The driver's
    /// `[base.ethercat] interface` is left as the rig file names it (the pair's other end).
    /// Default `None`: in process, through [`EmulatedRig::take_ethercat_transport`].
    pub ecat_iface: Option<String>,
    /// The seed of the emulators' simulated worlds (default 1).
    pub seed: u64,
    /// The cycle the emulated KRC's KRL program opens FRI with (`friOpen`), 1 to 100 ms
    /// (default 1 ms). A longer cycle tolerates a loaded machine: the KRC falls back to
    /// monitor mode when answers come later than one cycle too often.
    pub fri_cycle: Duration,
    /// The clock every emulator runs on (default: a new one). Give the emulators the drivers'
    /// clock (`tandem_rig::ConnectOptions::clock`) and the times of [`EmulatedRig::wire_marks`]
    /// compare with the controller's: a `MonotonicClock` counts from its own epoch, so two
    /// clocks made apart do not.
    pub clock: Option<MonotonicClock>,
    /// How much a drive's target velocity must step in one frame to count in
    /// [`WireMarks::ethercat_targets`], increments/s (default 0: any change;
    /// [`tandem_ethercat_emulator::EmulatedChain::set_target_change_threshold`]).
    pub ethercat_target_threshold: u32,
    /// How far a joint of an FRI command must move from the previous command's to count in
    /// [`WireMarks::fri_commands`], rad (default 0: any difference;
    /// [`tandem_krc_emulator::KrcEmulator::set_command_change_threshold`]).
    pub fri_command_threshold: f64,
}

impl Default for EmulateOptions {
    fn default() -> Self {
        EmulateOptions {
            ecat_iface: None,
            seed: 1,
            fri_cycle: Duration::from_millis(1),
            clock: None,
            ethercat_target_threshold: 0,
            fri_command_threshold: 0.0,
        }
    }
}

/// One device of the rig.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum EmulatedLink {
    /// `[haptic]`.
    Haptic,
    /// `[base]`.
    Base,
    /// `[arm]`.
    Arm,
    /// `[drone]`.
    Drone,
}

impl EmulatedLink {
    /// The rig file's section name (`"haptic"`, `"base"`, `"arm"`, `"drone"`).
    pub const fn as_str(self) -> &'static str {
        match self {
            EmulatedLink::Haptic => "haptic",
            EmulatedLink::Base => "base",
            EmulatedLink::Arm => "arm",
            EmulatedLink::Drone => "drone",
        }
    }
}

impl core::fmt::Display for EmulatedLink {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// An emulator that could not be started.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EmulateError {
    /// The emulator of `link` failed to start.
    #[error("emulating the {link} ({backend}): {what}")]
    Start {
        /// The device.
        link: EmulatedLink,
        /// Its backend as the rig file names it.
        backend: &'static str,
        /// What failed.
        what: String,
        /// Why.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
    /// The rig names a backend this crate has no emulator for.
    #[error("emulating the {link}: the `{backend}` backend has no emulator")]
    Unsupported {
        /// The device.
        link: EmulatedLink,
        /// The backend.
        backend: String,
    },
}

impl EmulateError {
    fn start(
        link: EmulatedLink,
        backend: &'static str,
        what: impl Into<String>,
    ) -> impl FnOnce(Box<dyn std::error::Error + Send + Sync + 'static>) -> EmulateError {
        let what = what.into();
        move |source| EmulateError::Start {
            link,
            backend,
            what,
            source,
        }
    }

    /// Which device failed.
    pub fn link(&self) -> EmulatedLink {
        match self {
            EmulateError::Start { link, .. } | EmulateError::Unsupported { link, .. } => *link,
        }
    }
}

/// What the emulator threads publish, under one lock, notified on `changed`, and the clock
/// they all run on.
#[derive(Debug, Default)]
pub(crate) struct Shared {
    pub(crate) board: Mutex<Board>,
    pub(crate) changed: Condvar,
    pub(crate) clock: MonotonicClock,
}

/// The emulators' newest state.
#[derive(Debug, Default)]
pub(crate) struct Board {
    pub(crate) world: WorldView,
    pub(crate) report: EmulatorReport,
    /// Where the FRI remote listens, once known.
    pub(crate) fri_remote: Option<SocketAddr>,
    /// The emulated KRC's [`tandem_krc_emulator::KrcEmulator::command_changes`], after its
    /// last pump.
    pub(crate) fri_commands: Option<tandem_krc_emulator::ChangeLog>,
}

/// When new setpoints reached the emulated devices, on the emulators' clock
/// ([`EmulateOptions::clock`]): latency hooks, read with [`EmulatedRig::wire_marks`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WireMarks {
    /// EtherCAT (in process or raw): the frames that gave at least one emulated drive a new
    /// target velocity 0x60FF, stamped when the frame reached the emulated line
    /// ([`tandem_ethercat_emulator::EmulatedChain::target_changes`]). `None` without an
    /// emulated EtherCAT base.
    pub ethercat_targets: Option<tandem_ethercat_emulator::ChangeLog>,
    /// FRI: the commands whose jntPos differed from the previous one, stamped when the emulated
    /// KRC's thread read them ([`tandem_krc_emulator::KrcEmulator::command_changes`]), as of its
    /// last pump. `None` without an emulated arm, or before its first pump.
    pub fri_commands: Option<tandem_krc_emulator::ChangeLog>,
}

impl Shared {
    /// Updates the board and wakes the waiters.
    pub(crate) fn publish(&self, f: impl FnOnce(&mut Board)) {
        f(&mut self.board.lock());
        self.changed.notify_all();
    }
}

/// The longest [`EmulatedRig::wait_until`] waits without re-checking its condition.
const WAIT_RECHECK: Duration = Duration::from_millis(5);

/// The emulators of every non-`sim` device of a rig, each on its own thread (or the
/// emulator's own), on loopback. Dropping it stops them all.
///
/// See the crate documentation for what each device's emulator does.
pub struct EmulatedRig {
    shared: Arc<Shared>,
    emulated: Vec<EmulatedLink>,
    killed: Vec<EmulatedLink>,
    arm: Option<Worker<Shared>>,
    drone: Option<Worker<Shared>>,
    base: Option<base::BaseEmulator>,
    haptic: Option<haptic::HapticEmulator>,
    /// The haptic report saved when its emulator was stopped.
    haptic_last: Option<HapticReport>,
    ethercat_transport: Option<tandem_ethercat::Transport>,
}

impl core::fmt::Debug for EmulatedRig {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("EmulatedRig")
            .field("emulated", &self.emulated)
            .field("killed", &self.killed)
            .field("ethercat_transport", &self.ethercat_transport.is_some())
            .finish_non_exhaustive()
    }
}

impl EmulatedRig {
    /// Starts an emulator for each device whose backend is not `sim` and rewrites `config`
    /// (addresses, ports, firmware path, interface) so the real drivers reach them.
    ///
    /// # Errors
    /// [`EmulateError`] naming the first device whose emulator could not start (the ones
    /// already started are stopped), or [`EmulateError::Unsupported`].
    pub fn start(config: &mut RigConfig, options: &EmulateOptions) -> Result<Self, EmulateError> {
        let mut rig = EmulatedRig {
            shared: Arc::new(Shared {
                clock: options.clock.unwrap_or_default(),
                ..Shared::default()
            }),
            emulated: Vec::new(),
            killed: Vec::new(),
            arm: None,
            drone: None,
            base: None,
            haptic: None,
            haptic_last: None,
            ethercat_transport: None,
        };
        // On an error `rig` is dropped, which stops what was started.
        match config.haptic.backend {
            HapticBackend::Sim => {}
            HapticBackend::Falcon => {
                rig.haptic = Some(haptic::falcon(&mut config.haptic.falcon)?);
            }
            HapticBackend::Haply => {
                rig.haptic = Some(haptic::haply(&mut config.haptic.haply)?);
            }
            HapticBackend::Rosbridge => {
                rig.haptic = Some(haptic::rosbridge(
                    &mut config.haptic.rosbridge,
                    rig.shared.clock,
                )?);
            }
            other => return Err(unsupported(EmulatedLink::Haptic, other)),
        }
        if rig.haptic.is_some() {
            rig.emulated.push(EmulatedLink::Haptic);
        }
        match config.base.backend {
            BaseBackend::Sim => {}
            BaseBackend::Ethercat => {
                let (emulator, transport) = base::ethercat(
                    &mut config.base.ethercat,
                    options.ecat_iface.as_deref(),
                    options.ethercat_target_threshold,
                    &rig.shared,
                )?;
                rig.base = Some(emulator);
                rig.ethercat_transport = transport;
            }
            BaseBackend::Canopen => {
                rig.base = Some(base::canopen(&mut config.base.canopen, &rig.shared)?);
            }
            other => return Err(unsupported(EmulatedLink::Base, other)),
        }
        if rig.base.is_some() {
            rig.emulated.push(EmulatedLink::Base);
        }
        match config.arm.backend {
            ArmBackend::Sim => {}
            ArmBackend::Fri => {
                rig.arm = Some(arm::start(
                    &mut config.arm.fri,
                    &config.arm.sim,
                    options.seed,
                    options.fri_cycle,
                    options.fri_command_threshold,
                    &rig.shared,
                )?);
                rig.emulated.push(EmulatedLink::Arm);
            }
            other => return Err(unsupported(EmulatedLink::Arm, other)),
        }
        match config.drone.backend {
            DroneBackend::Sim => {}
            DroneBackend::Ardrone => {
                rig.drone = Some(drone::start(
                    &mut config.drone.ardrone,
                    &config.drone.sim,
                    options.seed.wrapping_add(1),
                    &rig.shared,
                )?);
                rig.emulated.push(EmulatedLink::Drone);
            }
            other => return Err(unsupported(EmulatedLink::Drone, other)),
        }
        Ok(rig)
    }

    /// The in-process EtherCAT transport for `tandem_ethercat::EthercatBase::connect` (`Some`
    /// once, when the base is `ethercat` and no `ecat_iface` was given).
    pub fn take_ethercat_transport(&mut self) -> Option<tandem_ethercat::Transport> {
        self.ethercat_transport.take()
    }

    /// Tells the emulated KRC where the FRI remote listens (known once the driver has bound;
    /// the KRC sends first, to this address). An unspecified address (`0.0.0.0`) is taken as
    /// loopback. The emulated KRL program calls `friOpen` once it knows the remote.
    pub fn attach_fri_remote(&mut self, remote: SocketAddr) {
        let remote = if remote.ip().is_unspecified() {
            SocketAddr::new(std::net::Ipv4Addr::LOCALHOST.into(), remote.port())
        } else {
            remote
        };
        self.shared.publish(|b| b.fri_remote = Some(remote));
    }

    /// Puts the emulated stylus at `pose` (of `mi` in `mo`, as the driver reports it) with
    /// `buttons`, for a simulated operator holding it. Only an emulated rosbridge Omni has a
    /// 6-DoF stylus; false otherwise.
    pub fn hold_stylus(
        &self,
        pose: &nalgebra::Isometry3<f64>,
        buttons: tandem_hal::Buttons,
    ) -> bool {
        self.haptic
            .as_ref()
            .is_some_and(|h| h.hold_stylus(pose, buttons))
    }

    /// The newest force the haptic driver sent the emulated stylus, N in `mo` (rosbridge only).
    pub fn rendered_force(&self) -> Option<nalgebra::Vector3<f64>> {
        self.haptic
            .as_ref()
            .and_then(haptic::HapticEmulator::rendered_force)
    }

    /// When new setpoints last reached the emulated EtherCAT drives and KRC (see
    /// [`WireMarks`]). Copies two small fixed rings under the emulators' locks; no allocation.
    pub fn wire_marks(&self) -> WireMarks {
        WireMarks {
            ethercat_targets: self
                .base
                .as_ref()
                .and_then(base::BaseEmulator::target_changes),
            fri_commands: self.shared.board.lock().fri_commands,
        }
    }

    /// The clock the emulators run on ([`EmulateOptions::clock`]).
    pub fn clock(&self) -> MonotonicClock {
        self.shared.clock
    }

    /// Which devices are emulated, in the order haptic, base, arm, drone.
    pub fn emulated(&self) -> &[EmulatedLink] {
        &self.emulated
    }

    /// Ground truth of every emulated device, for scoring and viewing (`None` for a device
    /// not emulated; frozen at its last value once killed).
    pub fn world_view(&self) -> WorldView {
        self.shared.board.lock().world
    }

    /// Per-emulator counters and state, for the final report.
    pub fn report(&self) -> EmulatorReport {
        let mut report = self.shared.board.lock().report.clone();
        report.haptic = self
            .haptic
            .as_ref()
            .map(haptic::HapticEmulator::report)
            .or_else(|| self.haptic_last.clone());
        if let Some(base) = &self.base
            && let Some(live) = base.report()
        {
            report.base = Some(live);
        }
        for link in &self.killed {
            match link {
                EmulatedLink::Haptic => report.haptic.iter_mut().for_each(|r| r.killed = true),
                EmulatedLink::Base => report.base.iter_mut().for_each(|r| r.killed = true),
                EmulatedLink::Arm => report.arm.iter_mut().for_each(|r| r.killed = true),
                EmulatedLink::Drone => report.drone.iter_mut().for_each(|r| r.killed = true),
            }
        }
        report
    }

    /// Stops one emulator abruptly (tests: "an emulator killed mid-run"); its link goes
    /// silent: the KRC and the drone close their sockets, the EtherCAT line is cut before the
    /// first drive (no frame comes back), the CANopen drives stop answering, the Falcon's
    /// terminal closes, the Haply service and rosbridge close their servers. Its ground
    /// truth stays at its last value. Killing a device not emulated, or twice, does nothing.
    pub fn kill(&mut self, link: EmulatedLink) {
        if !self.emulated.contains(&link) || self.killed.contains(&link) {
            return;
        }
        match link {
            EmulatedLink::Haptic => {
                if let Some(h) = self.haptic.take() {
                    self.haptic_last = Some(h.report());
                }
            }
            EmulatedLink::Base => {
                if let Some(b) = &mut self.base {
                    b.kill();
                }
            }
            EmulatedLink::Arm => {
                if let Some(mut w) = self.arm.take() {
                    w.stop();
                }
            }
            EmulatedLink::Drone => {
                if let Some(mut w) = self.drone.take() {
                    w.stop();
                }
            }
        }
        self.killed.push(link);
        self.shared.changed.notify_all();
    }

    /// Stops every emulator and returns the final report.
    pub fn stop(mut self) -> EmulatorReport {
        self.shutdown();
        self.report()
    }

    /// Blocks until `done` holds or `timeout` has passed (wall time); `done` is checked again
    /// each time an emulator publishes its state (every FRI cycle, navdata period, CANopen
    /// step, EtherCAT truth sample) and at least every 5 ms. Whether `done` held. For tests
    /// and tools that wait on emulated devices and drivers without sleeping.
    pub fn wait_until(&self, timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
        let clock = MonotonicClock::new();
        let deadline = clock.now() + timeout;
        loop {
            if done() {
                return true;
            }
            let left = deadline.saturating_duration_since(clock.now());
            if left.is_zero() {
                return false;
            }
            let mut board = self.shared.board.lock();
            let _ = self
                .shared
                .changed
                .wait_for(&mut board, left.min(WAIT_RECHECK));
        }
    }

    fn shutdown(&mut self) {
        if let Some(h) = self.haptic.take() {
            self.haptic_last = Some(h.report());
        }
        if let Some(mut w) = self.arm.take() {
            w.stop();
        }
        if let Some(mut w) = self.drone.take() {
            w.stop();
        }
        if let Some(b) = &mut self.base {
            b.stop();
        }
        self.ethercat_transport = None;
    }
}

impl Drop for EmulatedRig {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn unsupported(link: EmulatedLink, backend: impl core::fmt::Debug) -> EmulateError {
    EmulateError::Unsupported {
        link,
        backend: format!("{backend:?}").to_lowercase(),
    }
}

/// A boxed error for [`EmulateError::Start`].
pub(crate) fn boxed(
    e: impl std::error::Error + Send + Sync + 'static,
) -> Box<dyn std::error::Error + Send + Sync + 'static> {
    Box::new(e)
}
