//! A fault schedule: which faults hit which link, from which control cycle to which, drawn
//! from a seed. A schedule is plain data: it serialises to JSON and prints one fault a line,
//! so a violation can be reported with everything needed to run it again.

use core::fmt;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use tandem_controller::supervisor::Link;

/// A fault on what the controller reads from a link; the device itself is untouched.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReadFault {
    /// Every read fails (`ErrorKind::Timeout`), as when a driver's data is stale.
    Drop,
    /// Every read returns the sample of the fault's first cycle again, stamp and all.
    Freeze,
    /// Every read returns the sample of `cycles` control cycles earlier (stamp and all).
    Delay {
        /// How old the sample is, control cycles.
        cycles: u32,
    },
    /// A NaN in the sample.
    NotFinite,
    /// A value far outside physics in the sample (10^6 of the field's unit).
    OutOfRange,
    /// The sample frozen, stamped one hour in the future (a clock jump in the driver).
    FutureStamp,
}

/// A fault of the device or its link, seen by the device and by the controller alike.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceFault {
    /// The link is cut: reads and commands fail, and no command reaches the device.
    LinkLoss,
    /// The device restarts: the base's drives drop out of operation, the arm's controller
    /// drops to monitor mode, the drone cuts its motors (emergency), the haptic device goes
    /// away; each comes back at the clear time in its start-up state.
    Restart,
    /// A wheel drive faults (CiA 402 error code 0x2310, over-current); base only.
    DriveFault,
}

/// What a fault hits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultTarget {
    /// What the controller reads from a link.
    Read {
        /// The link.
        link: Link,
        /// The fault.
        fault: ReadFault,
    },
    /// A device or its link.
    Device {
        /// The link.
        link: Link,
        /// The fault.
        fault: DeviceFault,
    },
    /// The controller stalls: the runtime is not called while the world keeps stepping.
    Stall,
}

/// One fault of a schedule, active in control cycles `[start, clear)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fault {
    /// What it hits.
    pub target: FaultTarget,
    /// The first control cycle it is active in (cycle 0 is the first of the schedule).
    pub start: u64,
    /// The first cycle it is no longer active in.
    pub clear: u64,
}

impl Fault {
    /// Whether the fault is active in `cycle`.
    pub fn active(&self, cycle: u64) -> bool {
        (self.start..self.clear).contains(&cycle)
    }
}

/// The shape of the schedules [`Schedule::generate`] draws; times in control cycles.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// Fewest faults per schedule (default 2).
    pub min_faults: u32,
    /// Most faults per schedule (default 4).
    pub max_faults: u32,
    /// Earliest start of a fault, cycles (default 800: the rig is engaged and the drone
    /// airborne by then).
    pub earliest: u64,
    /// Latest start of a fault, cycles (default 1300).
    pub latest: u64,
    /// Shortest fault, cycles (default 5).
    pub min_duration: u64,
    /// Longest fault, cycles (default 300).
    pub max_duration: u64,
    /// Longest delay of a [`ReadFault::Delay`], cycles (default 60; at most
    /// [`crate::inject::HISTORY`] - 1).
    pub max_delay: u32,
    /// Cycles from the last fault's clear to the operator's reset (default 50).
    pub reset_after: u64,
    /// Cycles from the reset to the operator's new press of the deadman (default 50).
    pub press_after: u64,
    /// Cycles the schedule runs after the press, for the recovery checks (default 500).
    pub recovery: u64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            min_faults: 2,
            max_faults: 4,
            earliest: 800,
            latest: 1300,
            min_duration: 5,
            max_duration: 300,
            max_delay: 60,
            reset_after: 50,
            press_after: 50,
            recovery: 500,
        }
    }
}

/// A seeded fault schedule and the operator's actions around it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Schedule {
    /// The seed it was drawn from (also the seed of the rig, the operator and the scenario).
    pub seed: u64,
    /// The faults, by start.
    pub faults: Vec<Fault>,
    /// The cycle in which the operator requests a reset (every fault has cleared).
    pub reset: u64,
    /// The cycle from which the operator holds the deadman again.
    pub press: u64,
    /// Cycles in the schedule.
    pub cycles: u64,
}

const LINKS: [Link; 4] = Link::ALL;

impl Schedule {
    /// Draws a schedule from `seed` (ChaCha8, the same on every platform).
    pub fn generate(seed: u64, config: &ScheduleConfig) -> Schedule {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(config.min_faults..=config.max_faults.max(config.min_faults));
        let mut faults = Vec::with_capacity(n as usize);
        for _ in 0..n {
            let link = LINKS
                .get(rng.random_range(0..LINKS.len()))
                .copied()
                .unwrap_or(Link::Base);
            let target = match rng.random_range(0..10u32) {
                0..=5 => FaultTarget::Read {
                    link,
                    fault: match rng.random_range(0..6u32) {
                        0 => ReadFault::Drop,
                        1 => ReadFault::Freeze,
                        2 => ReadFault::Delay {
                            cycles: rng.random_range(1..=config.max_delay.max(1)),
                        },
                        3 => ReadFault::NotFinite,
                        4 => ReadFault::OutOfRange,
                        _ => ReadFault::FutureStamp,
                    },
                },
                6..=8 => FaultTarget::Device {
                    link,
                    fault: match rng.random_range(0..3u32) {
                        0 => DeviceFault::LinkLoss,
                        1 => DeviceFault::Restart,
                        _ if link == Link::Base => DeviceFault::DriveFault,
                        _ => DeviceFault::LinkLoss,
                    },
                },
                _ => FaultTarget::Stall,
            };
            let start = rng.random_range(config.earliest..=config.latest.max(config.earliest));
            let duration = rng
                .random_range(config.min_duration..=config.max_duration.max(config.min_duration));
            faults.push(Fault {
                target,
                start,
                clear: start + duration,
            });
        }
        faults.sort_by_key(|f| (f.start, f.clear));
        let last_clear = faults
            .iter()
            .map(|f| f.clear)
            .max()
            .unwrap_or(config.latest);
        let reset = last_clear + config.reset_after;
        let press = reset + config.press_after;
        Schedule {
            seed,
            faults,
            reset,
            press,
            cycles: press + config.recovery,
        }
    }

    /// The schedule as one line of JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Whether the controller is stalled in `cycle`.
    pub fn stalled(&self, cycle: u64) -> bool {
        self.faults
            .iter()
            .any(|f| f.target == FaultTarget::Stall && f.active(cycle))
    }
}

impl fmt::Display for FaultTarget {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FaultTarget::Read { link, fault } => write!(f, "{link} read {fault:?}"),
            FaultTarget::Device { link, fault } => write!(f, "{link} device {fault:?}"),
            FaultTarget::Stall => f.write_str("controller stall"),
        }
    }
}

impl fmt::Display for Schedule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "schedule seed {} ({} cycles; reset at cycle {}, deadman pressed again at {})",
            self.seed, self.cycles, self.reset, self.press
        )?;
        for fault in &self.faults {
            writeln!(
                f,
                "  cycles {:>5}..{:<5} {}",
                fault.start, fault.clear, fault.target
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_seed_gives_one_schedule_and_it_round_trips_through_json() {
        let config = ScheduleConfig::default();
        let a = Schedule::generate(7, &config);
        assert_eq!(a, Schedule::generate(7, &config));
        assert_ne!(a, Schedule::generate(8, &config));
        let back: Schedule = serde_json::from_str(&a.to_json()).unwrap();
        assert_eq!(a, back);
        assert!(a.faults.len() >= 2 && a.faults.len() <= 4);
        for fault in &a.faults {
            assert!(fault.start >= config.earliest && fault.clear < a.reset);
        }
        assert!(a.to_string().contains("schedule seed 7"));
    }
}
