//! The base's cyclic logic without I/O: fed each cycle with the working counter and each
//! drive's inputs (CsvTxPdo), it produces each drive's outputs (CsvRxPdo) for the next frame.
//!
//! The omni base itself (sequencing, ramp, wheel speeds, encoder odometry from 0x6064 deltas,
//! the controlled disable, faults and their resets, the state) is the
//! [`DriveTrainCore`] that the CANopen master runs too (`docs/protocols/cia402.md` §1.2, §2.5).
//! What is EtherCAT's own:
//!
//! - 2.7: the working counter must be 3 per drive (the LRW reads +1 and writes +2). Any other
//!   value means a SubDevice is gone or out of OP: the base quick-stops at once (the next
//!   frame carries the quick-stop controlword to every drive still there) and refuses motion
//!   until `enable`.
//! - The command timeout (`command_timeout`) is the core's; [`CycleStats::stale_commands`]
//!   counts the times it ran out.
//! - The CSV mapping carries no 0x603F: the cycle reports which drives newly faulted, and
//!   the driver reads their code by SDO ([`Session::set_fault_code`]).

use tandem_cia402::{CsvRxPdo, CsvTxPdo};
use tandem_drivetrain::{
    BaseGoal, DriveCommand, DriveFeedback, DriveInput, DriveTrain, DriveTrainCore, Refused,
};
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::{BaseLimits, BaseState, DriveStatus, MonoTime, Twist2};

use crate::config::Settings;
use crate::error::EthercatError;

/// Working-counter increment per drive in one LRW of its inputs and outputs (ETG.1000.4,
/// `docs/protocols/ethercat.md` §3.1).
pub const WKC_PER_DRIVE: u16 = 3;
/// The error code reported for a fault statusword before 0x603F has been read.
pub const GENERIC_ERROR: u16 = tandem_drivetrain::GENERIC_ERROR;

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
    /// Times the command went stale: no `set_twist` within `command_timeout` while enabled,
    /// so the base ramped to zero on its own.
    pub stale_commands: u64,
}

/// The cyclic logic of the base (see the module documentation).
#[derive(Clone, Debug)]
pub struct Session {
    core: DriveTrainCore,
    outputs: [DriveCommand; MAX_WHEELS],
    working_counter: Option<(u16, u16)>,
    stats: CycleStats,
    /// `enable` asked the bus to bring back to OP any drive that left it (an SM watchdog trip).
    recover_op: bool,
}

impl From<Refused> for EthercatError {
    fn from(refused: Refused) -> Self {
        match refused {
            Refused::Command(source) => EthercatError::Command(source),
            Refused::NotReady { command, reason } => EthercatError::NotReady { command, reason },
            Refused::FaultNotReset {
                wheel,
                code,
                attempts,
            } => EthercatError::FaultNotReset {
                wheel,
                code,
                attempts,
            },
            // `Refused` may grow; whatever it adds is a refusal.
            _ => EthercatError::NotReady {
                command: "base",
                reason: "refused",
            },
        }
    }
}

impl Session {
    /// The logic for a configuration, with no drive seen yet and the base disabled.
    ///
    /// # Errors
    /// [`EthercatError::Config`] for a bad configuration.
    pub fn from_config(config: &crate::EthercatBaseConfig) -> Result<Self, EthercatError> {
        Ok(Session::new(config.settings()?))
    }

    pub(crate) fn new(s: Settings) -> Self {
        let train = DriveTrain {
            layout: s.layout,
            signs: s.signs,
            scaling: s.scaling,
            limits: s.limits,
            quick_stop_counts: s.quick_stop_counts,
        };
        Session {
            core: DriveTrainCore::new(train, s.cycle_period)
                .with_command_timeout(s.command_timeout),
            outputs: [DriveCommand::default(); MAX_WHEELS],
            working_counter: None,
            stats: CycleStats::default(),
            recover_op: false,
        }
    }

    /// The working counter one exchange must return.
    pub fn expected_working_counter(&self) -> u16 {
        u16::try_from(self.core.drive_count())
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
        let expected = self.expected_working_counter();
        let got = working_counter.unwrap_or(0);
        let mut samples = [DriveInput::Stale; MAX_WHEELS];
        if got == expected {
            self.working_counter = None;
            for (sample, input) in samples.iter_mut().zip(inputs) {
                if let Some(pdo) = input {
                    *sample = DriveInput::Fresh(DriveFeedback {
                        statusword: pdo.statusword,
                        position: pdo.position_actual,
                        velocity: pdo.velocity_actual,
                        error_code: None,
                    });
                }
            }
        } else {
            self.stats.working_counter_errors += 1;
            let active = self.core.goal() != BaseGoal::Disabled;
            if self.working_counter.is_none() && active {
                self.stats.automatic_quick_stops += 1;
            }
            self.working_counter = Some((got, expected));
            // A lost SubDevice: stop everything that still listens, now. The inputs of this
            // frame are not to be trusted; the drives are commanded from the last good ones.
            if active {
                self.core.quick_stop();
            }
        }
        let n = self.core.drive_count().min(MAX_WHEELS);
        let was_stale = self.core.command_stale();
        let new_faults = self.core.cycle(
            now,
            samples.get(..n).unwrap_or(&[]),
            self.outputs.get_mut(..n).unwrap_or(&mut []),
        );
        self.stats.drive_faults += u64::from(new_faults.count_ones());
        if self.core.command_stale() && !was_stale {
            self.stats.stale_commands += 1;
        }
        new_faults
    }

    /// Records the 0x603F error code read from a faulted drive.
    pub fn set_fault_code(&mut self, wheel: usize, code: u16) {
        self.core.set_error_code(wheel, code);
    }

    /// The outputs for `wheel` computed by the last [`exchange`](Self::exchange).
    pub fn outputs(&self, wheel: usize) -> Option<CsvRxPdo> {
        self.core.command(wheel).map(|c| CsvRxPdo {
            controlword: c.controlword,
            target_velocity: c.target_velocity,
        })
    }

    /// Queues a twist (base frame, m/s and rad/s).
    ///
    /// # Errors
    /// [`EthercatError::Command`] beyond the limits or not finite; [`EthercatError::NotReady`]
    /// for a non-zero twist while the base is not enabled.
    pub fn set_twist(&mut self, twist: Twist2) -> Result<(), EthercatError> {
        self.core.limits().check(&twist)?;
        if twist != Twist2::ZERO && self.working_counter.is_some() {
            return Err(EthercatError::NotReady {
                command: "set_twist",
                reason: "the working counter is wrong: a SubDevice is lost",
            });
        }
        Ok(self.core.set_twist(twist)?)
    }

    /// Requests operation: clears a quick stop and the hold of a fault, and lets the
    /// sequencers reset faults and enable the drives.
    ///
    /// # Errors
    /// [`EthercatError::WorkingCounter`] while the last exchange's working counter was wrong
    /// (the request stands); [`EthercatError::FaultNotReset`] when a drive stayed in fault
    /// through the resets since the previous `enable`.
    pub fn enable(&mut self) -> Result<(), EthercatError> {
        self.recover_op = true;
        let result = self.core.enable();
        if let Some((got, expected)) = self.working_counter {
            return Err(EthercatError::WorkingCounter { got, expected });
        }
        Ok(result?)
    }

    /// Whether `enable` asked for the drives out of OP (an SM watchdog trip leaves a drive in
    /// SAFE-OP with the error bit) to be acknowledged and sent back to OP; cleared by the call.
    /// The bus does it in its next cycle.
    pub fn take_op_recovery(&mut self) -> bool {
        core::mem::take(&mut self.recover_op)
    }

    /// Disables the drives after a controlled stop (the setpoint ramps to zero, a quick stop
    /// holds the wheels, then the drives are switched off), timed from the last exchange.
    pub fn disable(&mut self) {
        let now = self.core.last_cycle().unwrap_or(MonoTime::ZERO);
        self.core.disable(now);
    }

    /// Quick stop: every drive brakes at its quick-stop deceleration (0x6085) and the base
    /// refuses motion until the next [`enable`](Self::enable).
    pub fn quick_stop(&mut self) {
        self.core.quick_stop();
    }

    /// The newest state, stamped with the time of the last exchange.
    ///
    /// # Errors
    /// [`EthercatError::WorkingCounter`] while the last exchange's working counter was wrong.
    pub fn state(&self) -> Result<BaseState, EthercatError> {
        if let Some((got, expected)) = self.working_counter {
            return Err(EthercatError::WorkingCounter { got, expected });
        }
        let mut state = self.core.state();
        state.drive = self.drive_status();
        Ok(state)
    }

    /// The drives' state as the HAL reports it.
    pub fn drive_status(&self) -> DriveStatus {
        let mut status = self.core.drive_status();
        status.enabled &= self.working_counter.is_none();
        status
    }

    /// Whether the command went stale (no `set_twist` within `command_timeout` while
    /// enabled): the base ramped to zero and holds until the next `set_twist`.
    pub fn command_stale(&self) -> bool {
        self.core.command_stale()
    }

    /// The omni-base core (the drives as it sees them, the goal, the setpoint).
    pub fn core(&self) -> &DriveTrainCore {
        &self.core
    }

    /// The base's limits.
    pub fn limits(&self) -> BaseLimits {
        self.core.limits()
    }

    /// The counters.
    pub fn stats(&self) -> CycleStats {
        self.stats
    }

    /// How many drives.
    pub fn drive_count(&self) -> usize {
        self.core.drive_count()
    }

    /// The last statusword of `wheel`'s drive.
    pub fn statusword(&self, wheel: usize) -> Option<u16> {
        self.core.drive(wheel).and_then(|d| d.statusword)
    }
}
