//! `[base] backend = "ethercat" | "canopen"`: emulated CiA 402 drives, one per wheel, and the
//! base's ground truth from their wheels' travel.

use core::time::Duration;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use parking_lot::Mutex;
use tandem_canopen::{CanOpenBaseConfig, UdpBus};
use tandem_canopen_emulator::{DriveEmulatorConfig, UdpDrives};
use tandem_cia402::DriveState;
use tandem_drivetrain::DriveTrain;
use tandem_drivetrain::motion::advance_odometry;
use tandem_ethercat::{EthercatBaseConfig, Transport};
use tandem_ethercat_emulator::{
    CsvDriveConfig, EmulatedChain, InProcessLink, RawEthernet, RawLinkError, serve_raw,
};
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::{Clock as _, Pose2};
use tandem_io::{DeadlineWait, StopSignal, Worker};

use crate::report::{BaseReport, DriveReport};
use crate::{EmulateError, EmulatedLink, Shared, boxed};

/// How often the EtherCAT line's wheels are sampled for the ground truth.
const TRUTH_PERIOD: Duration = Duration::from_millis(5);

/// How often the CANopen loop publishes the drives' report and the ground truth (their wheels
/// are integrated at every pump, so the report is exact whatever the period).
const CANOPEN_REPORT: Duration = Duration::from_millis(2);

/// The shortest `pdu_timeout` set for the in-process line, s: the pump thread shares two
/// cores with everything else, and ethercrab's 30 ms default is tight for that.
const IN_PROCESS_PDU_TIMEOUT: f64 = 0.1;

/// How long the raw front-end blocks on a receive before it looks at its stop flag.
const RAW_READ_TIMEOUT: Duration = Duration::from_millis(10);

/// The base's pose from the emulated wheels' travel: the drive train's inverse kinematics
/// (least squares over the wheels) and the odometry of `tandem_drivetrain::motion`, on the
/// emulator's own unrounded wheel positions.
#[derive(Debug)]
pub(crate) struct BaseTruth {
    train: DriveTrain,
    last: Option<[f64; MAX_WHEELS]>,
    pose: Pose2,
}

impl BaseTruth {
    fn new(train: DriveTrain) -> Self {
        BaseTruth {
            train,
            last: None,
            pose: Pose2::IDENTITY,
        }
    }

    /// Wheel `i`'s speed, rad/s, from its drive's increments/s.
    fn wheel_speed(&self, i: usize, counts_per_s: f64) -> f64 {
        counts_per_s * core::f64::consts::TAU / self.train.scaling.counts_per_wheel_rev
            * self.train.signs.get(i).copied().unwrap_or(1.0)
    }

    /// Moves the pose by the travel since the last positions (increments, per drive).
    fn update(&mut self, positions: impl Iterator<Item = f64>) -> Pose2 {
        let mut now = [0.0; MAX_WHEELS];
        let mut n = 0;
        for (slot, p) in now.iter_mut().zip(positions) {
            *slot = p;
            n += 1;
        }
        if let Some(last) = self.last {
            let mut travel = [0.0; MAX_WHEELS];
            for (i, ((t, p), l)) in travel.iter_mut().zip(&now).zip(&last).enumerate().take(n) {
                *t = self.wheel_speed(i, p - l);
            }
            if travel.iter().any(|&t| t != 0.0) {
                let moved = self
                    .train
                    .layout
                    .twist_from_wheel_speeds(travel.get(..n).unwrap_or(&[]));
                self.pose = advance_odometry(self.pose, moved);
            }
        }
        self.last = Some(now);
        self.pose
    }
}

fn drive_report(
    state: DriveState,
    statusword: u16,
    error_code: u16,
    wheel_speed: f64,
) -> DriveReport {
    DriveReport {
        state: state.as_str(),
        switched_on: statusword & 0x0002 != 0,
        quick_stopped: state == DriveState::QuickStopActive,
        fault: state.is_fault(),
        error_code,
        wheel_speed,
    }
}

/// The base's emulator.
pub(crate) enum BaseEmulator {
    /// EtherCAT drives on a line that ethercrab reaches in process or on a raw interface;
    /// the tracker samples the wheels.
    Ethercat {
        chain: Arc<Mutex<EmulatedChain>>,
        truth: Arc<Mutex<BaseTruth>>,
        bus: String,
        tracker: Option<Worker<Shared>>,
        raw: Option<RawServer>,
        /// The raw front-end's error, once it has stopped by itself.
        error: Option<String>,
    },
    /// CANopen drives on their thread.
    Canopen { worker: Option<Worker<Shared>> },
}

/// The raw front-end's thread.
pub(crate) struct RawServer {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<(), RawLinkError>>>,
}

impl RawServer {
    fn stop(&mut self) -> Option<String> {
        self.stop.store(true, Ordering::Release);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(Err(e))) => Some(e.to_string()),
            Some(Err(_)) => Some("the raw front-end panicked".to_string()),
            _ => None,
        }
    }
}

impl Drop for RawServer {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

impl BaseEmulator {
    /// The live report (EtherCAT); `None` where the thread publishes it (CANopen).
    pub(crate) fn report(&self) -> Option<BaseReport> {
        match self {
            BaseEmulator::Ethercat {
                chain,
                truth,
                bus,
                error,
                ..
            } => {
                let chain = chain.lock();
                let truth = truth.lock();
                let stats = chain.stats();
                let drives = (0..chain.len())
                    .filter_map(|i| chain.drive(i).map(|d| (i, d)))
                    .map(|(i, d)| {
                        drive_report(
                            d.state(),
                            d.statusword(),
                            d.error_code(),
                            truth.wheel_speed(i, d.velocity()),
                        )
                    })
                    .collect();
                Some(BaseReport {
                    bus: bus.clone(),
                    frames_received: stats.frames,
                    frames_sent: stats.replies,
                    drives,
                    error: error.clone(),
                    killed: false,
                })
            }
            BaseEmulator::Canopen { .. } => None,
        }
    }

    /// The EtherCAT line's target velocity changes (`None` for CANopen).
    pub(crate) fn target_changes(&self) -> Option<tandem_ethercat_emulator::ChangeLog> {
        match self {
            BaseEmulator::Ethercat { chain, .. } => Some(*chain.lock().target_changes()),
            BaseEmulator::Canopen { .. } => None,
        }
    }

    pub(crate) fn kill(&mut self) {
        match self {
            BaseEmulator::Ethercat {
                chain, raw, error, ..
            } => {
                // The in-process pump belongs to the driver: cut the line instead.
                chain.lock().disconnect_from(0);
                if let Some(mut r) = raw.take() {
                    *error = r.stop().or(error.take());
                }
            }
            BaseEmulator::Canopen { worker } => {
                if let Some(mut w) = worker.take() {
                    w.stop();
                }
            }
        }
    }

    pub(crate) fn stop(&mut self) {
        match self {
            BaseEmulator::Ethercat {
                chain,
                tracker,
                raw,
                error,
                ..
            } => {
                chain.lock().disconnect_from(0);
                if let Some(mut r) = raw.take() {
                    *error = r.stop().or(error.take());
                }
                if let Some(mut t) = tracker.take() {
                    t.stop();
                }
            }
            BaseEmulator::Canopen { worker } => {
                if let Some(mut w) = worker.take() {
                    w.stop();
                }
            }
        }
    }
}

fn train_error(
    link_backend: &'static str,
) -> impl FnOnce(tandem_hal::InvalidConfig) -> EmulateError {
    move |e| {
        EmulateError::start(EmulatedLink::Base, link_backend, "reading the drive train")(boxed(e))
    }
}

/// The EtherCAT line: in process (the transport is returned) or on `iface`.
pub(crate) fn ethercat(
    config: &mut EthercatBaseConfig,
    iface: Option<&str>,
    target_threshold: u32,
    shared: &Arc<Shared>,
) -> Result<(BaseEmulator, Option<Transport>), EmulateError> {
    let train = tandem_drivetrain::drive_train_spec!(config, "drives", config.drives.len())
        .build()
        .map_err(train_error("ethercat"))?;
    let defaults = CsvDriveConfig::default();
    let drives = config
        .drives
        .iter()
        .zip(1u32..)
        .map(|(expected, serial)| CsvDriveConfig {
            vendor_id: expected.vendor_id,
            product_code: expected.product_code,
            revision: expected.revision.unwrap_or(defaults.revision),
            serial: expected.serial.unwrap_or(serial),
            ..defaults.clone()
        })
        .collect();
    let mut chain = EmulatedChain::new(drives);
    chain.set_target_change_threshold(target_threshold);
    let chain = Arc::new(Mutex::new(chain));
    let truth = Arc::new(Mutex::new(BaseTruth::new(train)));
    let clock = shared.clock;
    let (transport, raw, bus) = match iface {
        None => {
            config.interface = "in-process".to_string();
            config.pdu_timeout = config.pdu_timeout.max(IN_PROCESS_PDU_TIMEOUT);
            let chain = Arc::clone(&chain);
            let transport = Transport::custom(move |tx, rx| {
                InProcessLink::spawn(tx, rx, chain, clock).map(|link| Box::new(link) as _)
            });
            (Some(transport), None, "ethercat".to_string())
        }
        Some(iface) => {
            let mut link = RawEthernet::open(iface, RAW_READ_TIMEOUT).map_err(|e| {
                EmulateError::start(
                    EmulatedLink::Base,
                    "ethercat",
                    format!("opening {iface} for the emulated drives"),
                )(boxed(e))
            })?;
            let stop = Arc::new(AtomicBool::new(false));
            let thread = {
                let stop = Arc::clone(&stop);
                let chain = Arc::clone(&chain);
                std::thread::Builder::new()
                    .name("emu-ecat-raw".to_string())
                    .spawn(move || {
                        serve_raw(&mut link, &stop, |frame| {
                            chain.lock().process(frame, clock.now())
                        })
                        .map(|_| ())
                    })
                    .map_err(|e| {
                        EmulateError::start(
                            EmulatedLink::Base,
                            "ethercat",
                            "starting the raw front-end",
                        )(boxed(e))
                    })?
            };
            let raw = RawServer {
                stop,
                thread: Some(thread),
            };
            (None, Some(raw), format!("ethercat raw {iface}"))
        }
    };
    let tracker = {
        let chain = Arc::clone(&chain);
        let truth = Arc::clone(&truth);
        Worker::spawn("emu-base-truth", Arc::clone(shared), move |shared, stop| {
            track(shared, stop, &chain, &truth);
        })
        .map_err(|e| {
            EmulateError::start(EmulatedLink::Base, "ethercat", "starting its thread")(boxed(e))
        })?
    };
    let emulator = BaseEmulator::Ethercat {
        chain,
        truth,
        bus,
        tracker: Some(tracker),
        raw,
        error: None,
    };
    Ok((emulator, transport))
}

/// Samples the line's wheels into the ground truth until stopped.
fn track(
    shared: &Shared,
    stop: &StopSignal,
    chain: &Mutex<EmulatedChain>,
    truth: &Mutex<BaseTruth>,
) {
    // On a grid of absolute deadlines; the stop request is seen within one period.
    let Ok(mut wait) = DeadlineWait::new() else {
        return;
    };
    let clock = shared.clock;
    let mut next = clock.now();
    loop {
        let pose = {
            let chain = chain.lock();
            let positions = (0..chain.len()).filter_map(|i| chain.drive(i).map(|d| d.position()));
            truth.lock().update(positions)
        };
        shared.publish(|b| b.world.base_pose = Some(pose));
        let now = clock.now();
        while next <= now {
            next += TRUTH_PERIOD;
        }
        if stop.is_stopped() || wait.until(&[], &clock, next).is_err() || stop.is_stopped() {
            return;
        }
    }
}

/// The CANopen drives on a [`MemBus`], bridged to a [`UdpBus`] on loopback.
pub(crate) fn canopen(
    config: &mut CanOpenBaseConfig,
    shared: &Arc<Shared>,
) -> Result<BaseEmulator, EmulateError> {
    let train = tandem_drivetrain::drive_train_spec!(config, "nodes", config.nodes.len())
        .build()
        .map_err(train_error("canopen"))?;
    let bind = SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), 0);
    let udp_error = |what: &'static str| {
        move |e| EmulateError::start(EmulatedLink::Base, "canopen", what)(boxed(e))
    };
    let mut udp = UdpBus::bind(bind).map_err(udp_error("binding the UDP bus"))?;
    // The master binds an ephemeral port only known once it sends; the bus is on the loopback,
    // so only this machine can be learnt.
    udp.learn_peers(true);
    let addr = udp
        .local_addr()
        .map_err(udp_error("reading the UDP bus's address"))?;
    config.udp_peer = Some(addr);
    let drives = UdpDrives::new(
        udp,
        config
            .nodes
            .iter()
            .map(|&node| DriveEmulatorConfig::new(node)),
    )
    .map_err(|e| EmulateError::start(EmulatedLink::Base, "canopen", "the drives")(boxed(e)))?;
    let bus = format!("canopen udp {addr}");
    let truth = BaseTruth::new(train);
    let worker = Worker::spawn("emu-canopen", Arc::clone(shared), move |shared, stop| {
        let mut bench = CanopenBench { drives, truth, bus };
        bench.run(shared, stop);
    })
    .map_err(|e| {
        EmulateError::start(EmulatedLink::Base, "canopen", "starting its thread")(boxed(e))
    })?;
    Ok(BaseEmulator::Canopen {
        worker: Some(worker),
    })
}

/// The CANopen drives and their bridge, owned by their thread.
struct CanopenBench {
    drives: UdpDrives,
    truth: BaseTruth,
    bus: String,
}

impl CanopenBench {
    /// Pumps the drives at every frame and every deadline of theirs, each on its own grid
    /// (`docs/protocols/canopen.md` §1.4), and publishes the report every [`CANOPEN_REPORT`]
    /// (also the longest the stop request waits).
    fn run(&mut self, shared: &Shared, stop: &StopSignal) {
        let clock = shared.clock;
        let mut report = clock.now();
        while !stop.is_stopped() {
            let now = clock.now();
            if let Err(e) = self.drives.pump(now) {
                self.publish(shared, Some(e.to_string()));
                return;
            }
            if now >= report {
                self.publish(shared, None);
                while report <= now {
                    report += CANOPEN_REPORT;
                }
            }
            if let Err(e) = self.drives.wait(&clock, report) {
                self.publish(shared, Some(e.to_string()));
                return;
            }
        }
    }

    fn publish(&mut self, shared: &Shared, error: Option<String>) {
        let pose = self
            .truth
            .update(self.drives.drives().iter().map(|d| d.node().position()));
        let drives = self
            .drives
            .drives()
            .iter()
            .enumerate()
            .map(|(i, d)| {
                let n = d.node();
                drive_report(
                    n.drive_state(),
                    n.statusword(),
                    n.error_code(),
                    self.truth.wheel_speed(i, n.velocity()),
                )
            })
            .collect();
        let stats = self.drives.udp().stats();
        let report = BaseReport {
            bus: self.bus.clone(),
            frames_received: stats.received,
            frames_sent: stats.sent,
            drives,
            error,
            killed: false,
        };
        shared.publish(|b| {
            b.world.base_pose = Some(pose);
            b.report.base = Some(report);
        });
    }
}
