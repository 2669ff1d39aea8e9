//! The hal contract suite against every simulated device, with and without noise.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use core::time::Duration;

use tandem_hal::contract::{self, ArmOptions, BaseOptions, CameraOptions, HapticOptions};
use tandem_sim::{
    HapticInput, SimBaseConfig, SimDroneConfig, SimHapticConfig, SimLwrConfig, SimWorld,
};

fn world() -> SimWorld {
    SimWorld::new(42)
}

#[test]
fn sim_haptic_passes_the_contract() {
    let mut world = world();
    let mut haptic = world
        .add_haptic(&SimHapticConfig::default(), |t: f64, _: &_| HapticInput {
            position: nalgebra::Vector3::new(0.02 * t.sin(), 0.01 * t, 0.0),
            ..HapticInput::rest()
        })
        .unwrap();
    let report = contract::haptic_device(
        &mut haptic,
        &mut |dt| world.step(dt),
        &HapticOptions::default(),
    )
    .unwrap();
    assert_eq!(report.checks, 6, "{:?}", report.passed);
    assert_eq!(haptic.force(), nalgebra::Vector3::zeros());
}

/// The default base, with its command watchdog (tested in `behaviour.rs`): the contract streams
/// its twists.
fn contract_config() -> SimBaseConfig {
    SimBaseConfig::default()
}

#[test]
fn sim_base_passes_the_contract() {
    let mut world = world();
    let mut base = world.add_base(&contract_config()).unwrap();
    let report =
        contract::omni_base(&mut base, &mut |dt| world.step(dt), &BaseOptions::default()).unwrap();
    assert_eq!(report.checks, 8, "{:?}", report.passed);
}

#[test]
fn sim_base_with_odometry_noise_passes_the_contract() {
    let mut world = world();
    let mut config = contract_config();
    config.odometry_position_noise = 0.01;
    config.odometry_heading_noise = 0.01;
    let mut base = world.add_base(&config).unwrap();
    contract::omni_base(&mut base, &mut |dt| world.step(dt), &BaseOptions::default()).unwrap();
}

#[test]
fn sim_lwr_passes_the_contract() {
    let mut world = world();
    let mut arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
    let report =
        contract::joint_arm(&mut arm, &mut |dt| world.step(dt), &ArmOptions::default()).unwrap();
    assert_eq!(report.checks, 6, "{:?}", report.passed);
}

#[test]
fn sim_lwr_with_shrunk_velocity_limits_passes_the_contract() {
    let mut world = world();
    let mut config = SimLwrConfig::default();
    config.velocity_scale = 0.2;
    config.tracking_time_constant = 0.0;
    let mut arm = world.add_lwr(&config).unwrap();
    contract::joint_arm(&mut arm, &mut |dt| world.step(dt), &ArmOptions::default()).unwrap();
}

#[test]
fn sim_drone_passes_the_contract() {
    let mut world = world();
    let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
    let report = contract::flying_camera(
        &mut drone,
        &mut |dt| world.step(dt),
        &CameraOptions::default(),
    )
    .unwrap();
    assert_eq!(report.checks, 8, "{:?}", report.passed);
}

#[test]
fn sim_drone_with_noise_and_drift_passes_the_contract() {
    let mut world = world();
    let mut config = SimDroneConfig::default();
    config.position_noise = 0.005;
    config.yaw_noise = 0.002;
    config.position_drift = 0.01;
    config.yaw_drift = 0.002;
    config.initial_pose = [2.0, -1.0, 2.5];
    let mut drone = world.add_drone(&config).unwrap();
    contract::flying_camera(
        &mut drone,
        &mut |dt| world.step(dt),
        &CameraOptions::default(),
    )
    .unwrap();
}

#[test]
fn contract_runs_on_coarse_world_steps_too() {
    // A harness stepping 20 ms at a time (sub-stepped by the world) sees the same contract.
    let mut world = world();
    let mut drone = world.add_drone(&SimDroneConfig::default()).unwrap();
    let options = CameraOptions {
        step: Duration::from_millis(20),
        ..CameraOptions::default()
    };
    contract::flying_camera(&mut drone, &mut |dt| world.step(dt), &options).unwrap();
}

// The suite has teeth: devices that break the contract in one way each are caught by the
// check that names that way.

mod broken {
    use super::*;
    use tandem_hal::{
        BaseLimits, BaseState, DroneState, DroneVelocity, ErrorType, FlyingCamera, HapticDevice,
        HapticInfo, HapticSample, OmniBase, Twist2, Vector3,
    };
    use tandem_sim::{SimDrone, SimError, SimHaptic, SimOmniBase};

    /// Clamps twists beyond the limits instead of refusing them.
    struct ClampingBase(SimOmniBase);
    impl ErrorType for ClampingBase {
        type Error = SimError;
    }
    impl OmniBase for ClampingBase {
        fn set_twist(&mut self, t: Twist2) -> Result<(), SimError> {
            let limits = self.0.limits();
            self.0.set_twist(limits.clamp(t))
        }
        fn state(&mut self) -> Result<BaseState, SimError> {
            self.0.state()
        }
        fn enable(&mut self) -> Result<(), SimError> {
            self.0.enable()
        }
        fn disable(&mut self) -> Result<(), SimError> {
            self.0.disable()
        }
        fn quick_stop(&mut self) -> Result<(), SimError> {
            self.0.quick_stop()
        }
        fn limits(&self) -> BaseLimits {
            self.0.limits()
        }
    }

    /// Reports the first sample forever.
    struct StaleHaptic(SimHaptic, Option<HapticSample>);
    impl ErrorType for StaleHaptic {
        type Error = SimError;
    }
    impl HapticDevice for StaleHaptic {
        fn sample(&mut self) -> Result<HapticSample, SimError> {
            let s = self.0.sample()?;
            Ok(*self.1.get_or_insert(s))
        }
        fn set_force(&mut self, f: Vector3<f64>) -> Result<(), SimError> {
            self.0.set_force(f)
        }
        fn info(&self) -> HapticInfo {
            self.0.info()
        }
    }

    /// Flies backwards: a sign error in the velocity mapping.
    struct MirroredDrone(SimDrone);
    impl ErrorType for MirroredDrone {
        type Error = SimError;
    }
    impl FlyingCamera for MirroredDrone {
        fn takeoff(&mut self) -> Result<(), SimError> {
            self.0.takeoff()
        }
        fn land(&mut self) -> Result<(), SimError> {
            self.0.land()
        }
        fn hover(&mut self) -> Result<(), SimError> {
            self.0.hover()
        }
        fn emergency(&mut self) -> Result<(), SimError> {
            self.0.emergency()
        }
        fn clear_emergency(&mut self) -> Result<(), SimError> {
            self.0.clear_emergency()
        }
        fn set_velocity(&mut self, v: DroneVelocity) -> Result<(), SimError> {
            self.0.set_velocity(DroneVelocity { vx: -v.vx, ..v })
        }
        fn state(&mut self) -> Result<DroneState, SimError> {
            self.0.state()
        }
        fn limits(&self) -> tandem_hal::CameraLimits {
            self.0.limits()
        }
    }

    #[test]
    fn a_clamping_base_fails_the_limit_check() {
        let mut world = world();
        let mut base = ClampingBase(world.add_base(&SimBaseConfig::default()).unwrap());
        let failure =
            contract::omni_base(&mut base, &mut |dt| world.step(dt), &BaseOptions::default())
                .unwrap_err();
        assert_eq!(
            failure.check, "base.rejects_twist_beyond_limits",
            "{failure}"
        );
    }

    #[test]
    fn a_stale_haptic_fails_the_stamp_check() {
        let mut world = world();
        let haptic = world
            .add_haptic(
                &SimHapticConfig::default(),
                tandem_sim::Still(HapticInput::rest()),
            )
            .unwrap();
        let mut stale = StaleHaptic(haptic, None);
        let failure = contract::haptic_device(
            &mut stale,
            &mut |dt| world.step(dt),
            &HapticOptions::default(),
        )
        .unwrap_err();
        assert_eq!(
            failure.check,
            "haptic.samples_are_finite_and_stamps_advance"
        );
    }

    #[test]
    fn a_mirrored_drone_fails_the_heading_check() {
        let mut world = world();
        let mut drone = MirroredDrone(world.add_drone(&SimDroneConfig::default()).unwrap());
        let failure = contract::flying_camera(
            &mut drone,
            &mut |dt| world.step(dt),
            &CameraOptions::default(),
        )
        .unwrap_err();
        assert_eq!(
            failure.check, "camera.forward_velocity_moves_along_heading",
            "{failure}"
        );
    }

    #[test]
    fn an_arm_in_monitor_mode_is_reported_not_commandable() {
        let mut world = world();
        let mut arm = world.add_lwr(&SimLwrConfig::default()).unwrap();
        arm.set_arm_link(tandem_hal::ArmLink {
            mode: tandem_hal::LinkMode::Monitor,
            quality: tandem_hal::LinkQuality::Perfect,
            powered: true,
        });
        world.step(Duration::from_millis(1));
        let failure =
            contract::joint_arm(&mut arm, &mut |dt| world.step(dt), &ArmOptions::default())
                .unwrap_err();
        assert_eq!(failure.check, "arm.link_in_command_mode");
    }
}
