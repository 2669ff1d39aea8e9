//! The simulated position-controlled arm (the KUKA LWR 4+ by default).

use core::f64::consts::{FRAC_PI_2, FRAC_PI_3, FRAC_PI_6};
use std::sync::Arc;

use parking_lot::Mutex;
use serde::Deserialize;
use tandem_hal::{
    ArmLink, ArmState, ErrorType, JointArm, JointLimits, LWR4_LIMITS, LinkMode, LinkQuality,
    MonoTime,
};

use crate::config::{InvalidConfig, in_range, non_negative, positive};
use crate::error::SimError;
use crate::world::{Model, SimLink, SimWorld, seconds_between};

const DEVICE: &str = "sim arm";

/// Configuration of [`SimLwr`] (TOML section `[arm.sim]`).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct SimLwrConfig {
    /// Time constant of the first-order joint tracking, s (default 0.01): how far the measured
    /// position lags the command, as the KRC's interpolation and joint controllers do.
    pub tracking_time_constant: f64,
    /// Stiffness of the joint impedance the reported torques come from, N m/rad (default 1000).
    pub joint_stiffness: f64,
    /// Fraction of the LWR 4+ velocity limits the arm may use, (0, 1] (default 1): the FRI user
    /// may shrink the limits.
    pub velocity_scale: f64,
    /// Starting joint positions, rad (default a bent "ready" pose away from singularities).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub initial_positions: [f64; 7],
}

impl Default for SimLwrConfig {
    fn default() -> Self {
        SimLwrConfig {
            tracking_time_constant: 0.01,
            joint_stiffness: 1000.0,
            velocity_scale: 1.0,
            initial_positions: [0.0, FRAC_PI_6, 0.0, -FRAC_PI_2, 0.0, FRAC_PI_3, 0.0],
        }
    }
}

impl SimLwrConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, non_negative_at_most, positive_at_most};
        non_negative_at_most(
            "tracking_time_constant",
            self.tracking_time_constant,
            b::TIME_CONSTANT,
            "s",
            "a simulated arm's response",
        )?;
        positive_at_most(
            "joint_stiffness",
            self.joint_stiffness,
            b::JOINT_STIFFNESS,
            "N m/rad",
            "an arm joint's impedance",
        )?;
        in_range("velocity_scale", self.velocity_scale, 1e-6, 1.0)?;
        LWR4_LIMITS
            .check_positions(&self.initial_positions)
            .map_err(|e| InvalidConfig::new("initial_positions", e))
    }

    /// The limits the simulated arm enforces: the LWR 4+ limits with the velocity scale.
    pub fn limits(&self) -> JointLimits<7> {
        let mut limits = LWR4_LIMITS;
        for v in &mut limits.max_velocity {
            *v *= self.velocity_scale;
        }
        limits
    }
}

struct ArmModel<const N: usize> {
    limits: JointLimits<N>,
    time_constant: f64,
    stiffness: f64,
    link: SimLink,
    arm_link: ArmLink,
    last: MonoTime,
    position: [f64; N],
    velocity: [f64; N],
    target: [f64; N],
    published: ArmState<N>,
}

impl<const N: usize> ArmModel<N> {
    fn publish(&mut self, now: MonoTime) {
        if self.link.frozen {
            return;
        }
        let mut torque = [0.0; N];
        for (i, t) in torque.iter_mut().enumerate() {
            let err = self.target.get(i).copied().unwrap_or(0.0)
                - self.position.get(i).copied().unwrap_or(0.0);
            let max = self.limits.max_torque.get(i).copied().unwrap_or(0.0);
            *t = (self.stiffness * err).clamp(-max, max);
        }
        self.published = ArmState {
            stamp: now,
            measured: self.position,
            commanded: self.target,
            velocity: self.velocity,
            torque,
            link: self.arm_link,
        };
    }
}

impl<const N: usize> Model for ArmModel<N> {
    fn step_to(&mut self, now: MonoTime) {
        let dt = seconds_between(self.last, now);
        self.last = now;
        if dt > 0.0 {
            // Exact first-order response toward the target, then the per-joint velocity limit
            // on the step, then the position limits.
            let decay = if self.time_constant > 0.0 {
                (-dt / self.time_constant).exp()
            } else {
                0.0
            };
            for i in 0..N {
                let (min, max) = self.limits.bounds(i);
                let vmax = self.limits.max_velocity.get(i).copied().unwrap_or(0.0);
                let (Some(q), Some(v), Some(&target)) = (
                    self.position.get_mut(i),
                    self.velocity.get_mut(i),
                    self.target.get(i),
                ) else {
                    continue;
                };
                let ideal = target + (*q - target) * decay;
                let step = (ideal - *q).clamp(-vmax * dt, vmax * dt);
                let next = (*q + step).clamp(min, max);
                *v = (next - *q) / dt;
                *q = next;
            }
        }
        self.publish(now);
    }
}

/// A simulated position-controlled arm with `N` joints: first-order tracking with a lag,
/// per-joint velocity saturation and position limits, torques from a joint impedance
/// (`k (q_cmd - q)`, saturated), and a link state (command mode and perfect quality unless set
/// otherwise with [`set_arm_link`](SimArm::set_arm_link)).
#[derive(Clone)]
pub struct SimArm<const N: usize> {
    model: Arc<Mutex<ArmModel<N>>>,
}

/// The simulated KUKA LWR 4+.
pub type SimLwr = SimArm<7>;

impl<const N: usize> core::fmt::Debug for SimArm<N> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimArm")
            .field("positions", &self.true_positions())
            .finish()
    }
}

impl SimWorld {
    /// Adds a simulated LWR 4+.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the first bad key of `config`.
    pub fn add_lwr(&mut self, config: &SimLwrConfig) -> Result<SimLwr, InvalidConfig> {
        config.validate()?;
        self.add_arm(
            config.limits(),
            config.initial_positions,
            config.tracking_time_constant,
            config.joint_stiffness,
        )
    }

    /// Adds a simulated arm of `N` joints with the given limits, starting positions (rad),
    /// tracking time constant (s) and joint stiffness (N m/rad).
    ///
    /// # Errors
    /// [`InvalidConfig`] when the starting positions are outside the limits or a parameter is
    /// not positive.
    pub fn add_arm<const N: usize>(
        &mut self,
        limits: JointLimits<N>,
        initial_positions: [f64; N],
        tracking_time_constant: f64,
        joint_stiffness: f64,
    ) -> Result<SimArm<N>, InvalidConfig> {
        non_negative("tracking_time_constant", tracking_time_constant)?;
        positive("joint_stiffness", joint_stiffness)?;
        limits
            .check_positions(&initial_positions)
            .map_err(|e| InvalidConfig::new("initial_positions", e))?;
        let now = self.now();
        let mut model = ArmModel {
            limits,
            time_constant: tracking_time_constant,
            stiffness: joint_stiffness,
            link: SimLink::default(),
            arm_link: ArmLink {
                mode: LinkMode::Command,
                quality: LinkQuality::Perfect,
                powered: true,
            },
            last: now,
            position: initial_positions,
            velocity: [0.0; N],
            target: initial_positions,
            published: ArmState {
                stamp: now,
                measured: initial_positions,
                commanded: initial_positions,
                velocity: [0.0; N],
                torque: [0.0; N],
                link: ArmLink::default(),
            },
        };
        model.publish(now);
        let model = Arc::new(Mutex::new(model));
        self.register(&model);
        Ok(SimArm { model })
    }
}

impl<const N: usize> SimArm<N> {
    /// The true joint positions, rad (ground truth).
    pub fn true_positions(&self) -> [f64; N] {
        self.model.lock().position
    }

    /// Sets the link state the arm reports (for example monitor mode, to test a supervisor).
    /// Outside command mode the arm holds its last target and refuses new ones.
    pub fn set_arm_link(&self, link: ArmLink) {
        self.model.lock().arm_link = link;
    }

    /// Sets the fault-injection state of the link.
    pub fn set_link(&self, link: SimLink) {
        self.model.lock().link = link;
    }
}

impl<const N: usize> ErrorType for SimArm<N> {
    type Error = SimError;
}

fn mode_name(mode: LinkMode) -> &'static str {
    match mode {
        LinkMode::Off => "the link is off",
        LinkMode::Monitor => "the link is in monitor mode",
        _ => "the link is not in command mode",
    }
}

impl<const N: usize> JointArm<N> for SimArm<N> {
    fn state(&mut self) -> Result<ArmState<N>, SimError> {
        let m = self.model.lock();
        m.link.check(DEVICE)?;
        Ok(m.published)
    }

    fn command_positions(&mut self, positions: [f64; N]) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.link.check(DEVICE)?;
        m.limits
            .check_positions(&positions)
            .map_err(SimError::command(DEVICE))?;
        if m.arm_link.mode != LinkMode::Command {
            return Err(SimError::NotReady {
                device: DEVICE,
                command: "command_positions",
                state: mode_name(m.arm_link.mode),
            });
        }
        m.target = positions;
        Ok(())
    }

    fn limits(&self) -> JointLimits<N> {
        self.model.lock().limits
    }
}
