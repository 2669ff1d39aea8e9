//! Command freshness through the CANopen base: three emulated CiA 402 drives on an in-memory
//! bus, one manual clock. A twist not renewed within `command_timeout` (default 0.1 s) ramps
//! to zero and holds; the next `set_twist` resumes.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::time::Duration;

use tandem_canopen::{CanOpenBase, CanOpenBaseConfig, MemBus, MemEndpoint};
use tandem_canopen_emulator::{CanOpenDriveEmulator, DriveEmulatorConfig};
use tandem_cia402::DriveState;
use tandem_hal::{BaseState, Clock, ManualClock, OmniBase, Twist2};

const STEP: Duration = Duration::from_millis(1);

struct Rig {
    clock: ManualClock,
    base: CanOpenBase<MemEndpoint, ManualClock>,
    drives: Vec<CanOpenDriveEmulator<MemEndpoint>>,
    _hub: MemBus,
    /// The twist a controller streams every millisecond, as the controller thread does;
    /// `None` is a controller that stalled.
    streaming: Option<Twist2>,
}

impl Rig {
    fn new() -> Self {
        let config = CanOpenBaseConfig::default();
        let hub = MemBus::new();
        let clock = ManualClock::new();
        let base = CanOpenBase::connect(hub.endpoint(), clock.clone(), &config).unwrap();
        let drives = config
            .nodes
            .iter()
            .map(|&n| {
                CanOpenDriveEmulator::bind(hub.endpoint(), DriveEmulatorConfig::new(n)).unwrap()
            })
            .collect();
        Rig {
            clock,
            base,
            drives,
            _hub: hub,
            streaming: None,
        }
    }

    fn step(&mut self) {
        self.clock.advance(STEP);
        if let Some(twist) = self.streaming {
            self.base.set_twist(twist).unwrap();
        }
        self.base.pump().unwrap();
        let now = self.clock.now();
        for d in &mut self.drives {
            d.step(now).unwrap();
        }
    }

    fn run(&mut self, d: Duration) {
        for _ in 0..d.as_millis() {
            self.step();
        }
    }

    fn until(&mut self, what: &str, limit: Duration, mut done: impl FnMut(&mut Self) -> bool) {
        let start = self.clock.now();
        while !done(self) {
            assert!(
                self.clock.now() - start <= limit,
                "{what} not within {limit:?}"
            );
            self.step();
        }
    }

    fn state(&mut self) -> BaseState {
        self.base.state().unwrap()
    }

    fn stale(&self) -> bool {
        self.base.session().core().command_stale()
    }

    fn enabled(mut self) -> Self {
        self.until("all drives operational", Duration::from_millis(500), |r| {
            r.base.session().all_operational()
        });
        self.base.enable().unwrap();
        self.until("enabled", Duration::from_millis(200), |r| {
            r.state().drive.enabled
        });
        self
    }
}

#[test]
fn a_twist_not_renewed_ramps_to_rest_and_the_next_resumes() {
    let mut rig = Rig::new().enabled();
    let twist = Twist2::new(0.3, 0.0, 0.0);
    rig.streaming = Some(twist);
    rig.run(Duration::from_millis(800));
    assert!((rig.state().twist.vx - twist.vx).abs() < 1e-3);
    assert!(!rig.stale());

    // The controller stalls: within the timeout (and one 10 ms SYNC cycle) the command goes.
    rig.streaming = None;
    rig.run(Duration::from_millis(90));
    assert!(!rig.stale());
    assert_eq!(rig.state().commanded, twist);
    rig.until("stale", Duration::from_millis(30), |r| r.stale());
    assert_eq!(rig.state().commanded, Twist2::ZERO);

    // Down at the deceleration limit (1 m/s^2 at 10 ms SYNC: 0.01 m/s per cycle), then rest.
    let mut last = rig.state().twist.vx;
    for _ in 0..600 {
        rig.step();
        let vx = rig.state().twist.vx;
        assert!(last - vx <= 0.0105, "{last} -> {vx}");
        last = vx;
    }
    let state = rig.state();
    assert!(state.twist.linear_speed() < 1e-6, "{:?}", state.twist);
    assert!(state.drive.enabled, "{:?}", state.drive);
    for d in &rig.drives {
        assert_eq!(d.node().target_velocity(), 0);
        assert_eq!(d.node().drive_state(), DriveState::OperationEnabled);
    }
    assert!(rig.stale());

    rig.streaming = Some(twist);
    rig.run(Duration::from_millis(800));
    assert!(!rig.stale());
    assert!((rig.state().twist.vx - twist.vx).abs() < 1e-3);
}

#[test]
fn command_timeout_is_a_checked_key_with_a_default() {
    let config: CanOpenBaseConfig = toml::from_str("nodes = [1, 2, 3]").unwrap();
    assert_eq!(config.command_timeout, 0.1);
    for bad in ["0.0", "-1.0", "2.0"] {
        let config: CanOpenBaseConfig =
            toml::from_str(&format!("command_timeout = {bad}")).unwrap();
        let err = config.validate().unwrap_err();
        assert!(err.to_string().contains("command_timeout"), "{bad}: {err}");
    }
}
