//! A pure rig for the core: CiA 402 state machines and wheel models stand in for the drives,
//! one exchange per millisecond on a manual time.
#![allow(
    dead_code,
    clippy::unwrap_used,
    clippy::indexing_slicing,
    clippy::needless_range_loop
)]

use core::time::Duration;

use tandem_cia402::{DriveStateMachine, WheelModel};
use tandem_drivetrain::{
    DriveCommand, DriveFeedback, DriveInput, DriveTrain, DriveTrainCore, DriveTrainSpec,
};
use tandem_hal::{BaseLimits, MonoTime};

pub const PERIOD: Duration = Duration::from_millis(1);
/// The emulated drives' own acceleration toward the target, increments/s^2.
pub const DRIVE_ACCELERATION: f64 = 5.0e6;

pub fn train() -> DriveTrain {
    DriveTrainSpec {
        drives_key: "drives",
        drives: 3,
        wheel_distance: 0.35,
        wheel_radius: 0.1,
        wheels: &[],
        invert: &[],
        encoder_counts_per_rev: 4096.0,
        gear_ratio: 20.0,
        limits: BaseLimits {
            max_linear_speed: 1.0,
            max_angular_speed: 1.0,
            max_linear_acceleration: 1.0,
            max_angular_acceleration: 2.0,
        },
        quick_stop_deceleration: 2.0,
        command_timeout: 0.1,
    }
    .build()
    .unwrap()
}

pub struct Rig {
    pub core: DriveTrainCore,
    pub drives: Vec<DriveStateMachine>,
    pub wheels: Vec<WheelModel>,
    pub commands: [DriveCommand; 3],
    /// 0x6085 per drive, increments/s^2.
    pub quick_stop: Vec<u32>,
    pub now: MonoTime,
    /// Drives that are offline this cycle.
    pub offline: [bool; 3],
    /// Drives whose fault comes back after every reset, with the code.
    pub persistent_fault: [Option<u16>; 3],
    /// Whether a controller streams the base's commanded twist every cycle, as the
    /// controller thread does; `false` is a controller that stalled.
    pub streaming: bool,
}

impl Rig {
    pub fn new() -> Self {
        let train = train();
        let quick_stop = train.quick_stop_counts.clone();
        Rig {
            core: DriveTrainCore::new(train, PERIOD),
            drives: vec![DriveStateMachine::new(); 3],
            wheels: vec![WheelModel::new(); 3],
            commands: [DriveCommand::default(); 3],
            quick_stop,
            now: MonoTime::ZERO,
            offline: [false; 3],
            persistent_fault: [None; 3],
            streaming: true,
        }
    }

    /// One exchange: every drive takes the command of the previous cycle, moves its wheel
    /// for one period, and reports; then the core runs. Returns the new faults.
    pub fn cycle(&mut self) -> u32 {
        let dt = PERIOD.as_secs_f64();
        let mut inputs = [DriveInput::Offline; 3];
        for i in 0..3 {
            if self.offline[i] {
                continue;
            }
            let command = self.commands[i];
            let drive = &mut self.drives[i];
            drive.apply(command.controlword);
            if let Some(code) = self.persistent_fault[i]
                && !drive.state().is_fault()
            {
                drive.inject_fault(code);
            }
            if drive.operation_enabled() {
                let target = f64::from(command.target_velocity);
                self.wheels[i].step(dt, target, DRIVE_ACCELERATION);
            } else {
                // Every state but operation enabled brakes at 0x6085 (`cia402.md` §1.6).
                self.wheels[i].step(dt, 0.0, f64::from(self.quick_stop[i]));
            }
            inputs[i] = DriveInput::Fresh(DriveFeedback {
                statusword: drive.statusword(),
                position: self.wheels[i].position_counts(),
                velocity: self.wheels[i].velocity_counts(),
                error_code: Some(drive.error_code()),
            });
        }
        self.now = self.now.saturating_add(PERIOD);
        if self.streaming {
            // What a live controller sends between two bus cycles; a refusal is its to see.
            let _ = self.core.set_twist(self.core.state().commanded);
        }
        let sent = self.commands;
        let new = self.core.cycle(self.now, &inputs, &mut self.commands);
        // An offline drive is sent nothing: it keeps what it had.
        for i in 0..3 {
            if self.offline[i] {
                self.commands[i] = sent[i];
            }
        }
        new
    }

    pub fn run(&mut self, cycles: usize) {
        for _ in 0..cycles {
            self.cycle();
        }
    }

    pub fn enabled(mut self) -> Self {
        self.run(3);
        self.core.enable().unwrap();
        self.run(10);
        assert!(self.core.enabled(), "{:?}", self.core.drive_status());
        self
    }
}
