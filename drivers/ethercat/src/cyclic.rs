//! The base's cyclic logic without I/O: fed each cycle with the working counter and each
//! drive's inputs (CsvTxPdo), it produces each drive's outputs (CsvRxPdo) for the next frame.
//!
//! - 4.2 / 4.3: one [`DriveSequencer`] per drive walks it to the base's goal (fault reset as
//!   one rising edge, the enable sequence, quick stop, disable).
//! - 6: the commanded twist, ramped within the acceleration limits, becomes wheel speeds by
//!   [`WheelLayout::wheel_speeds`](tandem_hal::WheelLayout::wheel_speeds) and increments/s by
//!   [`Scaling`](tandem_cia402::Scaling); the measured wheel speeds (0x606C) become the
//!   measured twist by the pseudo-inverse; odometry integrates the encoders' travel between
//!   frames (0x6064 deltas, unwrapped across the 32-bit counter) the same way, on the
//!   injected clock.
//! - 2.7: the working counter must be 3 per drive (the LRW reads +1 and writes +2). Any other
//!   value means a SubDevice is gone or out of OP: the base quick-stops at once (the next
//!   frame carries the quick-stop controlword to every drive still there) and refuses motion
//!   until `enable`.
//! - A drive whose statusword reports fault holds the base: the command drops to zero, the
//!   other drives stay enabled at zero speed, and the faulted one is left in fault until
//!   `enable`, whose fault reset is one rising edge of bit 7 per attempt.

use tandem_cia402::{CsvRxPdo, CsvTxPdo, DriveSequencer, DriveState, Goal};
use tandem_drivetrain::motion::{integrate_odometry, ramp_twist};
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::{
    BaseLimits, BaseState, DriveFault, DriveStatus, MonoTime, Pose2, Twist2, WheelState, Wheels,
};

use crate::config::Settings;
use crate::error::EthercatError;

/// Working-counter increment per drive in one LRW of its inputs and outputs (ETG.1000.4,
/// `docs/protocols/ethercat.md` §3.1).
pub const WKC_PER_DRIVE: u16 = 3;
/// The longest interval odometry integrates over: a longer gap is a stall, not motion.
const MAX_INTEGRATION_STEP: f64 = 0.2;
/// Fault resets `enable` waits for before it reports a fault that does not reset.
const MAX_FAULT_RESETS: u32 = 3;
/// The error code reported for a fault statusword before 0x603F has been read.
pub const GENERIC_ERROR: u16 = 0x1000;

/// What the base is asked to be.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BaseGoal {
    Disabled,
    Enabled,
    QuickStop,
}

/// Counters of the cyclic exchange.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CycleStats {
    /// Exchanges run.
    pub cycles: u64,
    /// Exchanges whose working counter was wrong (or whose frame did not come back).
    pub working_counter_errors: u64,
    /// Quick stops the base started on its own (working counter).
    pub automatic_quick_stops: u64,
    /// Drive faults seen (rising edges of the fault bit).
    pub drive_faults: u64,
}

#[derive(Clone, Debug)]
struct Drive {
    sequencer: DriveSequencer,
    statusword: Option<u16>,
    /// Unwrapped position, increments.
    position: i64,
    last_raw_position: Option<i32>,
    velocity: i32,
    fault_code: Option<u16>,
    fault_seen: bool,
    resets_at_enable: u32,
    outputs: CsvRxPdo,
}

impl Drive {
    fn faulted(&self) -> bool {
        self.statusword
            .and_then(DriveState::from_statusword)
            .is_some_and(DriveState::is_fault)
    }

    fn operating(&self) -> bool {
        self.statusword.and_then(DriveState::from_statusword) == Some(DriveState::OperationEnabled)
    }
}

/// The cyclic logic of the base (see the module documentation).
#[derive(Clone, Debug)]
pub struct Cyclic {
    s: Settings,
    drives: Vec<Drive>,
    goal: BaseGoal,
    held: bool,
    command: Twist2,
    setpoint: Twist2,
    measured: Twist2,
    odometry: Pose2,
    last_cycle: Option<MonoTime>,
    working_counter: Option<(u16, u16)>,
    stats: CycleStats,
}

impl Cyclic {
    /// The logic for a configuration, with no drive seen yet and the base disabled.
    ///
    /// # Errors
    /// [`EthercatError::Config`] for a bad configuration.
    pub fn from_config(config: &crate::EthercatBaseConfig) -> Result<Self, EthercatError> {
        Ok(Cyclic::new(config.settings()?))
    }

    pub(crate) fn new(s: Settings) -> Self {
        let drives = s
            .drives
            .iter()
            .map(|_| Drive {
                sequencer: DriveSequencer::new(),
                statusword: None,
                position: 0,
                last_raw_position: None,
                velocity: 0,
                fault_code: None,
                fault_seen: false,
                resets_at_enable: 0,
                outputs: CsvRxPdo::default(),
            })
            .collect();
        Cyclic {
            s,
            drives,
            goal: BaseGoal::Disabled,
            held: false,
            command: Twist2::ZERO,
            setpoint: Twist2::ZERO,
            measured: Twist2::ZERO,
            odometry: Pose2::IDENTITY,
            last_cycle: None,
            working_counter: None,
            stats: CycleStats::default(),
        }
    }

    /// The working counter one exchange must return.
    pub fn expected_working_counter(&self) -> u16 {
        u16::try_from(self.drives.len())
            .unwrap_or(u16::MAX)
            .saturating_mul(WKC_PER_DRIVE)
    }

    /// Takes the result of one exchange at `now`: its working counter (`None` when the frame
    /// did not come back) and each drive's inputs (`None` where they did not decode). Then
    /// computes every drive's outputs for the next frame. Returns the wheels whose fault bit
    /// rose in this cycle, as a bit set (bit i = wheel i), so the caller can read their 0x603F.
    pub fn exchange(
        &mut self,
        now: MonoTime,
        working_counter: Option<u16>,
        inputs: &[Option<CsvTxPdo>],
    ) -> u32 {
        self.stats.cycles += 1;
        let dt = self.last_cycle.map_or(0.0, |last| {
            now.saturating_duration_since(last)
                .as_secs_f64()
                .min(MAX_INTEGRATION_STEP)
        });
        self.last_cycle = Some(now);

        let expected = self.expected_working_counter();
        let got = working_counter.unwrap_or(0);
        let mut travel = [0i64; MAX_WHEELS];
        if got == expected {
            self.working_counter = None;
            for ((d, input), turned) in self.drives.iter_mut().zip(inputs).zip(&mut travel) {
                if let Some(pdo) = input {
                    d.statusword = Some(pdo.statusword);
                    let delta = d
                        .last_raw_position
                        .map_or(0, |last| i64::from(pdo.position_actual.wrapping_sub(last)));
                    d.position += delta;
                    *turned = delta;
                    d.last_raw_position = Some(pdo.position_actual);
                    d.velocity = pdo.velocity_actual;
                }
            }
        } else {
            self.stats.working_counter_errors += 1;
            if self.working_counter.is_none() && self.goal != BaseGoal::Disabled {
                self.stats.automatic_quick_stops += 1;
            }
            self.working_counter = Some((got, expected));
            // A lost SubDevice: stop everything that still listens, now.
            if self.goal != BaseGoal::Disabled {
                self.goal = BaseGoal::QuickStop;
            }
            self.command = Twist2::ZERO;
            self.setpoint = Twist2::ZERO;
        }

        let mut new_faults = 0u32;
        for (i, d) in self.drives.iter_mut().enumerate() {
            let faulted = d.faulted();
            if faulted && !d.fault_seen {
                new_faults |= 1 << i;
                self.stats.drive_faults += 1;
            }
            if !faulted {
                d.fault_code = None;
            }
            d.fault_seen = faulted;
        }
        if new_faults != 0 {
            self.held = true;
            self.command = Twist2::ZERO;
        }

        self.measure();
        if dt > 0.0 {
            // Odometry from the encoders' travel (0x6064 deltas), not the sampled speeds: what
            // the wheels turned between two frames, whatever their speed did in between
            // (`docs/protocols/cia402.md` §2, implementation notes).
            let mut speeds = [0.0; MAX_WHEELS];
            for ((speed, counts), sign) in speeds.iter_mut().zip(travel).zip(&self.s.signs) {
                *speed = self.s.scaling.counts_to_rad(counts) * sign / dt;
            }
            let n = self.drives.len();
            let mean = self
                .s
                .layout
                .twist_from_wheel_speeds(speeds.get(..n).unwrap_or(&[]));
            self.odometry = integrate_odometry(self.odometry, mean, dt);
        }
        self.plan(dt);
        new_faults
    }

    /// Records the 0x603F error code read from a faulted drive.
    pub fn set_fault_code(&mut self, wheel: usize, code: u16) {
        if let Some(d) = self.drives.get_mut(wheel) {
            d.fault_code = Some(code);
        }
    }

    /// The outputs for `wheel` computed by the last [`exchange`](Self::exchange).
    pub fn outputs(&self, wheel: usize) -> Option<CsvRxPdo> {
        self.drives.get(wheel).map(|d| d.outputs)
    }

    fn measure(&mut self) {
        let mut speeds = [0.0; MAX_WHEELS];
        for ((speed, d), sign) in speeds.iter_mut().zip(&self.drives).zip(&self.s.signs) {
            *speed = self.s.scaling.counts_s_to_rad_s(d.velocity) * sign;
        }
        self.measured = self
            .s
            .layout
            .twist_from_wheel_speeds(speeds.get(..self.drives.len()).unwrap_or(&[]));
    }

    fn enabled(&self) -> bool {
        self.goal == BaseGoal::Enabled
            && !self.held
            && self.working_counter.is_none()
            && self.drives.iter().all(Drive::operating)
    }

    fn plan(&mut self, dt: f64) {
        if self.goal == BaseGoal::Enabled && !self.held && !self.enabled() {
            // A drive dropped out of operation: no motion until it is back.
            self.command = Twist2::ZERO;
        }
        let motion = self.goal == BaseGoal::Enabled && !self.held;
        self.setpoint = if motion {
            ramp_twist(self.setpoint, self.command, &self.s.limits, dt)
        } else {
            Twist2::ZERO
        };
        let mut speeds = [0.0; MAX_WHEELS];
        self.s.layout.wheel_speeds(&self.setpoint, &mut speeds);
        for ((d, speed), sign) in self.drives.iter_mut().zip(speeds).zip(&self.s.signs) {
            let goal = match self.goal {
                BaseGoal::Disabled => Goal::SwitchedOff,
                BaseGoal::QuickStop => Goal::QuickStop,
                BaseGoal::Enabled if self.held && !d.operating() => Goal::SwitchedOff,
                BaseGoal::Enabled => Goal::OperationEnabled,
            };
            d.sequencer.set_goal(goal);
            let controlword = d.statusword.map_or(0, |sw| d.sequencer.next(sw).bits());
            let target_velocity = if d.sequencer.enabled() && motion {
                self.s.scaling.rad_s_to_counts(speed * sign)
            } else {
                0
            };
            d.outputs = CsvRxPdo {
                controlword,
                target_velocity,
            };
        }
    }

    /// Queues a twist (base frame, m/s and rad/s).
    ///
    /// # Errors
    /// [`EthercatError::Command`] beyond the limits or not finite; [`EthercatError::NotReady`]
    /// for a non-zero twist while the base is not enabled.
    pub fn set_twist(&mut self, twist: Twist2) -> Result<(), EthercatError> {
        self.s.limits.check(&twist)?;
        if twist == Twist2::ZERO {
            self.command = Twist2::ZERO;
            return Ok(());
        }
        if self.working_counter.is_some() {
            return Err(EthercatError::NotReady {
                command: "set_twist",
                reason: "the working counter is wrong: a SubDevice is lost",
            });
        }
        let reason = match self.goal {
            BaseGoal::Disabled => Some("the base is disabled"),
            BaseGoal::QuickStop => Some("a quick stop is active until enable"),
            BaseGoal::Enabled if self.held => Some("a drive fault holds the base until enable"),
            BaseGoal::Enabled if !self.enabled() => Some("the drives are not in operation yet"),
            BaseGoal::Enabled => None,
        };
        if let Some(reason) = reason {
            return Err(EthercatError::NotReady {
                command: "set_twist",
                reason,
            });
        }
        self.command = twist;
        Ok(())
    }

    /// Requests operation: clears a quick stop and the hold of a fault, and lets the
    /// sequencers reset faults and enable the drives.
    ///
    /// # Errors
    /// [`EthercatError::WorkingCounter`] while the last exchange's working counter was wrong
    /// (the request stands); [`EthercatError::FaultNotReset`] when a drive stayed in fault
    /// through the resets since the previous `enable`.
    pub fn enable(&mut self) -> Result<(), EthercatError> {
        let mut stuck = None;
        for (wheel, d) in self.drives.iter_mut().enumerate() {
            let resets = d.sequencer.fault_resets();
            let attempts = resets.saturating_sub(d.resets_at_enable);
            if self.goal == BaseGoal::Enabled
                && d.faulted()
                && attempts >= MAX_FAULT_RESETS
                && stuck.is_none()
            {
                stuck = Some(EthercatError::FaultNotReset {
                    wheel,
                    code: d.fault_code.unwrap_or(GENERIC_ERROR),
                    attempts,
                });
            }
            d.resets_at_enable = resets;
        }
        self.goal = BaseGoal::Enabled;
        self.held = false;
        self.command = Twist2::ZERO;
        if let Some((got, expected)) = self.working_counter {
            return Err(EthercatError::WorkingCounter { got, expected });
        }
        stuck.map_or(Ok(()), Err)
    }

    /// Disables the drives (they stop on their own ramps, shutdown then switch-off).
    pub fn disable(&mut self) {
        self.goal = BaseGoal::Disabled;
        self.command = Twist2::ZERO;
    }

    /// Quick stop: every drive brakes at its quick-stop deceleration (0x6085) and the base
    /// refuses motion until the next [`enable`](Self::enable).
    pub fn quick_stop(&mut self) {
        self.goal = BaseGoal::QuickStop;
        self.command = Twist2::ZERO;
        self.setpoint = Twist2::ZERO;
    }

    /// The newest state, stamped with the time of the last exchange.
    ///
    /// # Errors
    /// [`EthercatError::WorkingCounter`] while the last exchange's working counter was wrong.
    pub fn state(&self) -> Result<BaseState, EthercatError> {
        if let Some((got, expected)) = self.working_counter {
            return Err(EthercatError::WorkingCounter { got, expected });
        }
        let mut wheels = Wheels::from_slice(&[WheelState::default(); MAX_WHEELS]);
        for ((slot, d), sign) in wheels
            .as_mut_slice()
            .iter_mut()
            .zip(&self.drives)
            .zip(&self.s.signs)
        {
            *slot = WheelState {
                position: self.s.scaling.counts_to_rad(d.position) * sign,
                velocity: self.s.scaling.counts_s_to_rad_s(d.velocity) * sign,
                torque: 0.0,
                fault_code: d.faulted().then(|| d.fault_code.unwrap_or(GENERIC_ERROR)),
            };
        }
        let wheels = Wheels::from_slice(wheels.as_slice().get(..self.drives.len()).unwrap_or(&[]));
        Ok(BaseState {
            stamp: self.last_cycle.unwrap_or(MonoTime::ZERO),
            odometry: self.odometry,
            twist: self.measured,
            commanded: self.command,
            wheels,
            drive: self.drive_status(),
        })
    }

    /// The drives' state as the HAL reports it.
    pub fn drive_status(&self) -> DriveStatus {
        DriveStatus {
            enabled: self.enabled(),
            quick_stop: self.goal == BaseGoal::QuickStop,
            fault: self
                .drives
                .iter()
                .enumerate()
                .find(|(_, d)| d.faulted())
                .map(|(wheel, d)| DriveFault {
                    wheel,
                    code: d.fault_code.unwrap_or(GENERIC_ERROR),
                }),
        }
    }

    /// The base's limits.
    pub fn limits(&self) -> BaseLimits {
        self.s.limits
    }

    /// The counters.
    pub fn stats(&self) -> CycleStats {
        self.stats
    }

    /// How many drives.
    pub fn drive_count(&self) -> usize {
        self.drives.len()
    }

    /// The last statusword of `wheel`'s drive.
    pub fn statusword(&self, wheel: usize) -> Option<u16> {
        self.drives.get(wheel).and_then(|d| d.statusword)
    }
}
