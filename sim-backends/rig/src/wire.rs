//! The paper's trial over the wire (`tandem sim --wire`): the real drivers, each on its
//! emulator, run by the controller in real time, with the simulated operator holding the
//! emulated stylus and watching the emulators' ground truth.
//!
//! The haptic device is a Phantom Omni through rosbridge (the only emulated device with a
//! 6-DoF stylus, which the camera's yaw needs); the base is the rig file's bus (EtherCAT, or
//! CANopen when the file says so), the arm FRI, the drone an AR.Drone. The scoring is the
//! study's own ([`TrialScorer`]), so a wire trial and a lockstep trial report the same figures.

use core::sync::atomic::AtomicBool;
use core::time::Duration;

use nalgebra::{Isometry3, Translation3, Vector3};
use serde::Serialize;
use tandem_controller::runtime::OperatorPanel;
use tandem_hal::{Clock as _, MonoTime};
use tandem_rig::{
    ArmBackend, BaseBackend, ConnectOptions, DroneBackend, HapticBackend, Rig, RigConfig, RigError,
    SafeStopOptions, StopStep,
};
use tandem_study::{
    OperatorKind, OperatorSetup, Scenario, ScoredCycle, SimOperator, TrialError, TrialObserver,
    TrialProgress, TrialScorer, TrialSummary, View,
};

use crate::{EmulateError, EmulateOptions, EmulatedRig, EmulatorReport};

/// How a wire trial runs.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct WireOptions {
    /// Serve the emulated EtherCAT drives on this raw interface instead of in process.
    pub ecat_iface: Option<String>,
    /// How long the devices may take to become ready.
    pub connect_timeout: Duration,
    /// The emulated KRC's FRI cycle ([`EmulateOptions::fri_cycle`]).
    pub fri_cycle: Duration,
}

impl Default for WireOptions {
    fn default() -> Self {
        WireOptions {
            ecat_iface: None,
            connect_timeout: Duration::from_secs(20),
            fri_cycle: Duration::from_millis(1),
        }
    }
}

/// One link's traffic and timeliness over a wire trial.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LinkStatistics {
    /// Messages the driver sent (datagrams, frames, packets).
    pub sent: u64,
    /// Messages the driver received and accepted.
    pub received: u64,
    /// Messages received and dropped as malformed.
    pub malformed: u64,
    /// Control cycles in which the link's newest sample was older than half its watchdog
    /// (`[controller.supervisor.watchdog]`): late, though not yet a fault.
    pub late: u64,
    /// The oldest newest sample seen in any cycle, ms.
    pub max_age_ms: f64,
}

/// The four links of a wire trial.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct WireLinks {
    /// The haptic device (rosbridge over a WebSocket).
    pub haptic: LinkStatistics,
    /// The base (EtherCAT or CANopen).
    pub base: LinkStatistics,
    /// The arm (FRI over UDP).
    pub arm: LinkStatistics,
    /// The drone (AT commands and navdata over UDP).
    pub drone: LinkStatistics,
}

/// The result of a wire trial: the study's summary and the links'.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[non_exhaustive]
pub struct WireTrialSummary {
    /// As a lockstep trial reports it.
    pub trial: TrialSummary,
    /// Per link.
    pub links: WireLinks,
    /// The control loop's cycles that started late or were skipped.
    pub late_cycles: u64,
    /// How the rig was stopped.
    pub stop: Vec<StopStep>,
    /// The emulators at the end.
    pub emulators: EmulatorReport,
}

/// Why a wire trial did not complete.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WireTrialError {
    /// An emulator did not start.
    #[error(transparent)]
    Emulate(#[from] EmulateError),
    /// The rig did not connect or become ready.
    #[error(transparent)]
    Rig(#[from] RigError),
    /// The configuration cannot be used.
    #[error("invalid configuration: {0}")]
    Config(#[from] tandem_hal::config::InvalidConfig),
    /// The trial did not settle or faulted.
    #[error("{error} (emulators: {emulators})")]
    Trial {
        /// What went wrong.
        #[source]
        error: TrialError,
        /// The emulators at the end.
        emulators: Box<EmulatorReport>,
    },
}

/// The rig file with every device on the backend the wire trial emulates.
fn wire_config(config: &RigConfig, seed: u64) -> RigConfig {
    let mut wire = config.clone();
    wire.rig.seed = seed;
    wire.haptic.backend = HapticBackend::Rosbridge;
    if wire.base.backend != BaseBackend::Canopen {
        wire.base.backend = BaseBackend::Ethercat;
    }
    wire.arm.backend = ArmBackend::Fri;
    wire.drone.backend = DroneBackend::Ardrone;
    wire
}

/// Runs one trial of `kind` with `seed` over the wire; see the module documentation.
///
/// # Errors
/// [`WireTrialError`]: an emulator or a driver that did not start, or the trial's own
/// [`TrialError`].
pub fn run_wire_trial(
    config: &RigConfig,
    kind: OperatorKind,
    seed: u64,
    options: &WireOptions,
    observer: &mut impl TrialObserver,
) -> Result<WireTrialSummary, WireTrialError> {
    let mut wire = wire_config(config, seed);
    // One clock for the emulators and the drivers, so that their times compare.
    let clock = tandem_hal::MonotonicClock::new();
    let mut emulated = EmulatedRig::start(
        &mut wire,
        &EmulateOptions {
            ecat_iface: options.ecat_iface.clone(),
            seed,
            fri_cycle: options.fri_cycle,
            clock: Some(clock),
            ..EmulateOptions::default()
        },
    )?;
    let mut connect = ConnectOptions::default();
    connect.ethercat_transport = emulated.take_ethercat_transport();
    connect.clock = Some(clock);
    let mut rig = Rig::connect(&wire, connect)?;
    if let Some(remote) = rig.fri_local_addr() {
        emulated.attach_fri_remote(remote);
    }

    let mapping = &wire.controller.mapping;
    let setup = OperatorSetup {
        camera_in_workspace: mapping
            .camera
            .to_isometry()
            .map_err(|e| e.within("controller.mapping.camera"))?,
        scale: Vector3::from(mapping.scale),
        workspace_half_extents: Vector3::from(wire.haptic.rosbridge.workspace_half_extents),
        yaw_deadband: mapping.yaw_deadband,
    };
    let operator = SimOperator::new(wire.study.profile(kind), &setup, seed)
        .map_err(|e| e.within(&format!("study.{}", kind.as_str())))?
        .into_handle();
    let mut scenario =
        Scenario::new(&wire.study.scenario, seed).map_err(|e| e.within("study.scenario"))?;
    rig.wait_ready(options.connect_timeout, &AtomicBool::new(false))?;

    let period = Duration::from_secs_f64(wire.controller.period());
    let mut scorer = TrialScorer::new(&wire.study, kind, seed, period);
    let watchdog = wire.controller.supervisor.watchdog;
    let late_after = [watchdog.haptic, watchdog.base, watchdog.arm, watchdog.drone]
        .map(|limit| Duration::from_secs_f64(limit / 2.0));
    let mut late = [0_u64; 4];
    let mut max_age = [Duration::ZERO; 4];
    let mut outcome: Option<Result<TrialSummary, TrialError>> = None;
    let mut previous: Option<MonoTime> = None;
    let panel = OperatorPanel::new();
    rig.run(&panel, None, |runtime| {
        let Some(outputs) = runtime.last_outputs().copied() else {
            return;
        };
        let now = runtime.clock().now();
        let dt = previous.map_or(0.0, |p| now.saturating_duration_since(p).as_secs_f64());
        previous = Some(now);
        for (((age, limit), count), max) in outputs
            .diagnostics
            .ages
            .iter()
            .zip(&late_after)
            .zip(&mut late)
            .zip(&mut max_age)
        {
            *count += u64::from(age > limit);
            *max = (*max).max(*age);
        }
        let truth = emulated.world_view();
        let mut q = [0.0; 10];
        if let Some(pose) = truth.base_pose
            && let Some(base) = q.get_mut(..3)
        {
            base.copy_from_slice(&[pose.x, pose.y, pose.theta]);
        }
        if let (Some(arm), Some(joints)) = (truth.arm_positions, q.get_mut(3..)) {
            joints.copy_from_slice(&arm);
        }
        let tcp = runtime.teleop().body().tcp(&q).translation.vector;
        if scorer.scoring() {
            scenario.step(dt);
        }
        let view = View {
            camera: truth.drone_camera.unwrap_or_else(Isometry3::identity),
            tcp,
            sphere: scenario.sphere(),
        };
        let t = now.as_secs_f64();
        let force = emulated.rendered_force().unwrap_or_else(Vector3::zeros);
        let input = operator.with(|o| {
            o.observe(t, &view);
            o.input(t, &force)
        });
        emulated.hold_stylus(
            &Isometry3::from_parts(Translation3::from(input.position), input.orientation),
            input.buttons,
        );
        let cycle = ScoredCycle {
            mode: outputs.mode,
            mapping: outputs.diagnostics.mapping,
            fault: outputs.diagnostics.fault,
            view,
            base: truth.base_pose.unwrap_or_default(),
        };
        match scorer.observe(&cycle, &operator, observer) {
            Ok(TrialProgress::Done(summary)) => {
                outcome = Some(Ok(summary));
                panel.request_stop();
            }
            Ok(_) => {}
            Err(error) => {
                outcome = Some(Err(error));
                panel.request_stop();
            }
        }
    });
    let stop = rig.safe_stop(&SafeStopOptions::default());
    let stats = *rig.runtime().stats();
    let traffic = {
        let d = rig.runtime().devices();
        [
            d.haptic.traffic(),
            d.base.traffic(),
            d.arm.traffic(),
            d.drone.traffic(),
        ]
    };
    drop(rig);
    let emulators = emulated.stop();
    let trial = match outcome {
        Some(Ok(summary)) => summary,
        Some(Err(error)) => {
            return Err(WireTrialError::Trial {
                error,
                emulators: Box::new(emulators),
            });
        }
        // `run` only returns once the scorer has an outcome.
        None => {
            return Err(WireTrialError::Trial {
                error: TrialError::Fault {
                    time: 0.0,
                    cause: None,
                },
                emulators: Box::new(emulators),
            });
        }
    };
    let [haptic, base, arm, drone] = [0, 1, 2, 3].map(|i| {
        let t = traffic.get(i).copied().unwrap_or_default();
        LinkStatistics {
            sent: t.sent,
            received: t.received,
            malformed: t.malformed,
            late: late.get(i).copied().unwrap_or_default(),
            max_age_ms: max_age.get(i).map_or(0.0, |a| a.as_secs_f64() * 1e3),
        }
    });
    Ok(WireTrialSummary {
        trial,
        links: WireLinks {
            haptic,
            base,
            arm,
            drone,
        },
        late_cycles: stats.late_cycles + stats.skipped_deadlines,
        stop,
        emulators,
    })
}
