//! A simulated rig for the controller's integration tests: the four `tandem-sim` devices on one
//! world, bound to a `Runtime` on the world's manual clock, with the stylus under test control.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::{Arc, Mutex};
use std::time::Duration;

use tandem_controller::config::ControllerConfig;
use tandem_controller::runtime::{Devices, Runtime};
use tandem_controller::teleop::TeleopOutputs;
use tandem_hal::{Buttons, ManualClock, UnitQuaternion, Vector3};
use tandem_sim::{
    HapticInput, SimBaseConfig, SimDrone, SimDroneConfig, SimHaptic, SimHapticConfig, SimLwr,
    SimLwrConfig, SimOmniBase, SimWorld,
};

/// The runtime type of the test rig.
pub type SimRuntime = Runtime<SimHaptic, SimOmniBase, SimLwr, SimDrone, ManualClock>;

/// The stylus as the test holds it.
#[derive(Clone, Copy, Debug)]
pub struct Stylus {
    /// Tip position in `mo` (m).
    pub position: Vector3<f64>,
    /// Roll, pitch, yaw of the tip in `mo` (rad).
    pub rpy: [f64; 3],
    /// Deadman (primary button).
    pub deadman: bool,
    /// Secondary button.
    pub secondary: bool,
}

impl Default for Stylus {
    fn default() -> Self {
        Stylus {
            position: Vector3::zeros(),
            rpy: [0.0; 3],
            deadman: false,
            secondary: false,
        }
    }
}

pub struct Rig {
    pub world: SimWorld,
    pub runtime: SimRuntime,
    pub stylus: Arc<Mutex<Stylus>>,
    pub haptic: SimHaptic,
    pub base: SimOmniBase,
    pub arm: SimLwr,
    pub drone: SimDrone,
    pub dt: Duration,
}

impl Rig {
    pub fn new(seed: u64) -> Self {
        Self::with_config(seed, ControllerConfig::default())
    }

    pub fn with_config(seed: u64, config: ControllerConfig) -> Self {
        let mut world = SimWorld::new(seed);
        let stylus = Arc::new(Mutex::new(Stylus::default()));
        let source = {
            let stylus = Arc::clone(&stylus);
            move |_t: f64, _f: &Vector3<f64>| {
                let s = *stylus.lock().unwrap();
                let mut input = HapticInput::rest();
                input.position = s.position;
                input.orientation = UnitQuaternion::from_euler_angles(s.rpy[0], s.rpy[1], s.rpy[2]);
                input.buttons = Buttons {
                    primary: s.deadman,
                    secondary: s.secondary,
                    docked: false,
                };
                input
            }
        };
        let haptic = world
            .add_haptic(&SimHapticConfig::default(), source)
            .unwrap();
        let base = world.add_base(&SimBaseConfig::default()).unwrap();
        let arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
        let drone = world.add_drone(&SimDroneConfig::default()).unwrap();
        let devices = Devices {
            haptic: haptic.clone(),
            base: base.clone(),
            arm: arm.clone(),
            drone: drone.clone(),
        };
        let dt = Duration::from_secs_f64(config.period());
        let mut runtime = Runtime::new(config, devices, world.clock().clone()).unwrap();
        runtime.start().unwrap();
        Rig {
            world,
            runtime,
            stylus,
            haptic,
            base,
            arm,
            drone,
            dt,
        }
    }

    /// Sets the stylus.
    pub fn hold(&self, f: impl FnOnce(&mut Stylus)) {
        f(&mut self.stylus.lock().unwrap());
    }

    /// One lockstep cycle: the world advances one period, then the controller runs.
    pub fn cycle(&mut self) -> TeleopOutputs {
        self.cycle_with(false, false)
    }

    pub fn cycle_with(&mut self, estop: bool, reset: bool) -> TeleopOutputs {
        self.world.step(self.dt);
        *self.runtime.cycle(estop, reset)
    }

    /// `n` cycles; returns the last outputs.
    pub fn run(&mut self, n: usize) -> TeleopOutputs {
        let mut last = self.cycle();
        for _ in 1..n {
            last = self.cycle();
        }
        last
    }

    /// Runs disengaged until the base is enabled and every sample is fresh, then presses the
    /// deadman and returns the outputs of the engaging cycle.
    pub fn engage(&mut self) -> TeleopOutputs {
        self.run(100);
        self.hold(|s| s.deadman = true);
        self.cycle()
    }

    /// The TCP the arm and base really have (ground truth of the sim), in `s`.
    pub fn true_tcp(&self) -> tandem_hal::Isometry3<f64> {
        let pose = self.base.true_pose();
        let arm = self.arm.true_positions();
        let mut q = [0.0; 10];
        q[0] = pose.x;
        q[1] = pose.y;
        q[2] = pose.theta;
        q[3..].copy_from_slice(&arm);
        self.runtime.teleop().body().tcp(&q)
    }
}
