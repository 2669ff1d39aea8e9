//! `Teleop::step`, and a whole runtime cycle on simulated devices, perform no heap allocation:
//! counted by a global allocator that counts on the measuring thread only. The cycles cover every
//! branch the step takes: engaging, position and rate modes, camera yaw, drone take-off and
//! tracking, a watchdog fault, the reset, and the emergency stop.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use common::Rig;
use tandem_controller::supervisor::Mode;
use tandem_hal::Vector3;
use tandem_sim::SimLink;
use tandem_test_support::{CountingAllocator, counted};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn the_control_cycle_does_not_allocate() {
    let mut rig = Rig::new(21);
    rig.run(100);
    let mut modes = Vec::new();
    // Each phase: stylus setting, cycles. Settings are made outside the counted region (the
    // test's own mutex is not the controller's).
    let phases: [(Vector3<f64>, f64, bool, usize); 5] = [
        (Vector3::new(0.01, 0.0, 0.0), 0.0, true, 500),
        (Vector3::new(-0.07, 0.02, 0.0), 0.0, true, 2000),
        (Vector3::new(0.0, 0.0, 0.01), 0.6, true, 2000),
        (Vector3::new(0.0, 0.0, 0.0), 0.0, false, 200),
        (Vector3::new(0.0, 0.0, 0.0), 0.0, true, 200),
    ];
    let mut total = 0;
    for (position, yaw, deadman, n) in phases {
        rig.hold(|s| {
            s.position = position;
            s.rpy = [0.0, 0.0, yaw];
            s.deadman = deadman;
        });
        let (mode, allocations) = counted(|| {
            let mut mode = Mode::Disengaged;
            for _ in 0..n {
                mode = rig.cycle().mode;
            }
            mode
        });
        total += allocations;
        modes.push(mode);
    }
    assert_eq!(
        modes,
        [
            Mode::Engaged,
            Mode::Engaged,
            Mode::Engaged,
            Mode::Disengaged,
            Mode::Engaged
        ]
    );

    // A watchdog fault, the emergency stop and the reset.
    rig.base.set_link(SimLink {
        frozen: true,
        ..SimLink::default()
    });
    let (mode, allocations) = counted(|| {
        let mut mode = Mode::Engaged;
        for _ in 0..100 {
            mode = rig.cycle().mode;
        }
        mode
    });
    assert_eq!(mode, Mode::Fault);
    total += allocations;
    rig.base.set_link(SimLink::default());
    let (modes_stop, allocations) = counted(|| {
        let stop = rig.cycle_with(true, false).mode;
        let held = rig.cycle_with(true, false).mode;
        let reset = rig.cycle_with(false, true).mode;
        [stop, held, reset]
    });
    assert_eq!(modes_stop, [Mode::EStop, Mode::EStop, Mode::Disengaged]);
    total += allocations;
    assert_eq!(total, 0, "the control cycle allocated {total} times");
}

#[test]
fn the_mapping_feedback_and_tracking_paths_do_not_allocate() {
    use tandem_controller::feedback::{FeedbackConfig, boundary_force};
    use tandem_controller::mapping::{MappingConfig, WorkspaceMapping};
    use tandem_controller::tracking::{CameraTracker, TrackingConfig};
    use tandem_hal::{
        CameraLimits, DroneState, FlightState, Isometry3, MonoTime, Translation3, UnitQuaternion,
    };

    let mut m = WorkspaceMapping::new(MappingConfig::default()).unwrap();
    let tracker = CameraTracker::new(TrackingConfig::default()).unwrap();
    let feedback = FeedbackConfig::default();
    let t = Isometry3::from_parts(
        Translation3::new(0.07, -0.02, 0.03),
        UnitQuaternion::from_euler_angles(0.1, 0.2, 0.6),
    );
    let v = Vector3::new(0.01, 0.02, 0.0);
    let drone = DroneState {
        stamp: MonoTime::ZERO,
        flight: FlightState::Flying,
        battery: 1.0,
        battery_low: false,
        pose: Isometry3::new(Vector3::new(1.0, 0.0, 3.0), Vector3::z() * 2.0),
        velocity: Vector3::zeros(),
        yaw_rate: 0.0,
        camera_mount: tandem_sim::SimDroneConfig::default().camera_mount(),
    };
    let limits = CameraLimits {
        max_horizontal_speed: 2.0,
        max_vertical_speed: 0.7,
        max_yaw_rate: 1.7,
    };
    let (_, n) = counted(|| {
        for _ in 0..100 {
            m.engage(&t, &Isometry3::identity());
            let out = m.step(&t, &v, &Vector3::zeros(), 0.001);
            let shown = m.map(&t, &v, &Vector3::zeros());
            let f = boundary_force(&feedback, m.config(), &t.translation.vector, &v, 3.3);
            let cmd = tracker.command(
                &drone,
                &out.camera,
                &out.camera_linear_velocity,
                out.camera_yaw_rate,
                &limits,
            );
            std::hint::black_box((out, shown, f, cmd));
        }
    });
    assert_eq!(n, 0);
}
