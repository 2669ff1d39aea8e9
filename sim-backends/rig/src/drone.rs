//! `[drone] backend = "ardrone"`: an AR.Drone emulator on loopback (four ephemeral ports).

use core::time::Duration;
use std::net::{IpAddr, Ipv4Addr};
use std::sync::Arc;

use tandem_ardrone::ArDroneConfig;
use tandem_ardrone_emulator::{ArDroneEmulator, ArDroneEmulatorConfig};
use tandem_hal::{Clock as _, MonotonicClock};
use tandem_io::{StopSignal, Worker};
use tandem_sim::SimDroneConfig;

use crate::report::{DroneReport, flight_name};
use crate::{EmulateError, EmulatedLink, Shared, boxed};

/// The longest wait between two pumps (the emulator's own housekeeping is 20 ms).
const MAX_WAIT: Duration = Duration::from_millis(20);

/// Binds the drone, rewrites `ardrone` to reach it and starts its thread.
pub(crate) fn start(
    ardrone: &mut ArDroneConfig,
    dynamics: &SimDroneConfig,
    seed: u64,
    shared: &Arc<Shared>,
) -> Result<Worker<Shared>, EmulateError> {
    let mut config = ArDroneEmulatorConfig::default().ephemeral();
    config.bind = IpAddr::V4(Ipv4Addr::LOCALHOST);
    config.drone = dynamics.clone();
    config.tilt_drag = ardrone.tilt_drag;
    config.seed = seed;
    let clock = shared.clock;
    let emulator = ArDroneEmulator::bind(&config, clock.now()).map_err(|e| {
        EmulateError::start(
            EmulatedLink::Drone,
            "ardrone",
            "binding the AR.Drone emulator",
        )(boxed(e))
    })?;
    let a = emulator.addresses();
    ardrone.address = a.at.ip();
    ardrone.at_port = a.at.port();
    ardrone.navdata_port = a.navdata.port();
    ardrone.video_port = a.video.port();
    ardrone.control_port = a.control.port();
    ardrone.bind = IpAddr::V4(Ipv4Addr::LOCALHOST);
    ardrone.local_navdata_port = 0;
    Worker::spawn("emu-ardrone", Arc::clone(shared), move |shared, stop| {
        run(shared, stop, emulator, clock);
    })
    .map_err(|e| {
        EmulateError::start(EmulatedLink::Drone, "ardrone", "starting its thread")(boxed(e))
    })
}

fn run(shared: &Shared, stop: &StopSignal, mut drone: ArDroneEmulator, clock: MonotonicClock) {
    while !stop.is_stopped() {
        let mut error = drone.pump(clock.now()).err().map(|e| e.to_string());
        if error.is_none() {
            // The deadline is fixed before publishing, so the time publishing takes comes off
            // the wait instead of delaying the next navdata packet.
            let deadline = drone.next_deadline().min(clock.now() + MAX_WAIT);
            publish(shared, &drone, None);
            error = drone
                .wait_for_input(&clock, deadline)
                .err()
                .map(|e| e.to_string());
        }
        if error.is_some() {
            publish(shared, &drone, error);
            return;
        }
    }
}

fn publish(shared: &Shared, drone: &ArDroneEmulator, error: Option<String>) {
    let stats = drone.stats();
    let flight = drone.flight();
    let report = DroneReport {
        flight: flight_name(flight),
        at_commands: stats.at_commands,
        navdata_sent: stats.navdata_sent,
        links_lost: stats.links_lost,
        navdata_client: drone.navdata_client().is_some(),
        error,
        killed: false,
    };
    let camera = drone.drone().true_camera_pose();
    shared.publish(|b| {
        b.world.drone_camera = Some(camera);
        b.world.drone_flight = Some(flight);
        b.report.drone = Some(report);
    });
}
