//! The simulated holonomic base.

use std::sync::Arc;

use parking_lot::Mutex;
use serde::Deserialize;
use tandem_hal::base::MAX_WHEELS;
use tandem_hal::wheels::{Wheel, WheelLayout};
use tandem_hal::{
    BaseLimits, BaseState, DriveFault, DriveStatus, ErrorType, MonoTime, OmniBase, Pose2, Twist2,
    WheelState, Wheels, types::wrap_angle,
};

use crate::config::{InvalidConfig, in_range};
use crate::error::SimError;
use crate::noise::Noise;
use crate::world::{Model, SimLink, SimWorld, seconds_between};

const DEVICE: &str = "sim base";

/// One wheel given explicitly, in the base frame (`[base.sim] wheels`).
pub use tandem_hal::Wheel as WheelConfig;

/// Configuration of [`SimOmniBase`] (TOML section `[base.sim]`). Defaults are a plausible
/// BMM1-sized base; BMM1's own figures are not published.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct SimBaseConfig {
    /// Largest planar speed, m/s (default 1.0).
    pub max_linear_speed: f64,
    /// Largest yaw rate, rad/s (default 1.0).
    pub max_angular_speed: f64,
    /// Largest planar acceleration, m/s^2 (default 1.0).
    pub max_linear_acceleration: f64,
    /// Largest yaw acceleration, rad/s^2 (default 2.0).
    pub max_angular_acceleration: f64,
    /// Planar deceleration of a quick stop or a drive fault, m/s^2 (default 2.0).
    pub quick_stop_deceleration: f64,
    /// Yaw deceleration of a quick stop or a drive fault, rad/s^2 (default 4.0).
    pub quick_stop_angular_deceleration: f64,
    /// Time from `enable()` to operation, s (default 0.02: a CiA 402 drive needs a few cycles).
    pub enable_delay: f64,
    /// Number of evenly spaced wheels when `wheels` is empty (default 3).
    pub wheel_count: usize,
    /// Distance of each evenly spaced wheel from the centre, m (default 0.35).
    pub wheel_distance: f64,
    /// Radius of the evenly spaced wheels, m (default 0.1).
    pub wheel_radius: f64,
    /// An explicit wheel layout; replaces the evenly spaced one when not empty.
    pub wheels: Vec<WheelConfig>,
    /// The true starting pose `[x, y, theta]` in the world frame `s`, m and rad (default the
    /// origin). Odometry starts at zero wherever the base starts.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub initial_pose: [f64; 3],
    /// Odometry position error growth, m per sqrt(m) of wheel travel (default 0: exact).
    pub odometry_position_noise: f64,
    /// Odometry heading error growth, rad per sqrt(m) of wheel travel (default 0: exact).
    pub odometry_heading_noise: f64,
    /// The longest a twist holds without a new `set_twist`, s (default 0.1); after it the base
    /// ramps to zero at its acceleration limits and holds there, as a drive's command
    /// watchdog does when its master goes away.
    pub command_timeout: f64,
}

impl Default for SimBaseConfig {
    fn default() -> Self {
        SimBaseConfig {
            max_linear_speed: 1.0,
            max_angular_speed: 1.0,
            max_linear_acceleration: 1.0,
            max_angular_acceleration: 2.0,
            quick_stop_deceleration: 2.0,
            quick_stop_angular_deceleration: 4.0,
            enable_delay: 0.02,
            wheel_count: 3,
            wheel_distance: 0.35,
            wheel_radius: 0.1,
            wheels: Vec::new(),
            initial_pose: [0.0; 3],
            odometry_position_noise: 0.0,
            odometry_heading_noise: 0.0,
            command_timeout: 0.1,
        }
    }
}

impl SimBaseConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{
            bounds as b, each_within, non_negative_at_most as nn, positive_at_most as pos,
        };
        const BASE: &str = "an omni base";
        tandem_hal::config::base_limits(&self.limits(), self.quick_stop_deceleration)?;
        pos(
            "quick_stop_angular_deceleration",
            self.quick_stop_angular_deceleration,
            b::BASE_ANGULAR_ACCELERATION,
            "rad/s^2",
            BASE,
        )?;
        nn(
            "enable_delay",
            self.enable_delay,
            b::TIMEOUT,
            "s",
            "a drive's enable",
        )?;
        tandem_hal::config::wheel_geometry(self.wheel_distance, self.wheel_radius, &self.wheels)?;
        let [x, y, theta] = self.initial_pose;
        each_within(
            "initial_pose",
            &[x, y],
            b::PLACEMENT,
            "m",
            "a world position",
        )?;
        each_within("initial_pose", &[theta], b::ANGLE, "rad", "a heading")?;
        nn(
            "odometry_position_noise",
            self.odometry_position_noise,
            b::NOISE,
            "m/sqrt(m)",
            "simulated odometry",
        )?;
        nn(
            "odometry_heading_noise",
            self.odometry_heading_noise,
            b::NOISE,
            "rad/sqrt(m)",
            "simulated odometry",
        )?;
        in_range("command_timeout", self.command_timeout, 1e-3, 60.0)?;
        self.layout().map(|_| ())
    }

    /// The wheel layout this configuration describes.
    ///
    /// # Errors
    /// [`InvalidConfig`] at `wheels` (or `wheel_count`) when the layout is unusable.
    pub fn layout(&self) -> Result<WheelLayout, InvalidConfig> {
        if self.wheels.is_empty() {
            WheelLayout::symmetric(self.wheel_count, self.wheel_distance, self.wheel_radius)
                .map_err(|e| InvalidConfig::new("wheel_count", e))
        } else {
            let mut wheels = [Wheel::default(); MAX_WHEELS];
            if self.wheels.len() > MAX_WHEELS {
                return Err(InvalidConfig::new(
                    "wheels",
                    format!(
                        "at most {MAX_WHEELS} wheels are supported, got {}",
                        self.wheels.len()
                    ),
                ));
            }
            for (slot, w) in wheels.iter_mut().zip(&self.wheels) {
                *slot = *w;
            }
            WheelLayout::new(wheels.get(..self.wheels.len()).unwrap_or(&[]))
                .map_err(|e| InvalidConfig::new("wheels", e))
        }
    }

    /// The limits the simulated base reports.
    pub fn limits(&self) -> BaseLimits {
        BaseLimits {
            max_linear_speed: self.max_linear_speed,
            max_angular_speed: self.max_angular_speed,
            max_linear_acceleration: self.max_linear_acceleration,
            max_angular_acceleration: self.max_angular_acceleration,
        }
    }
}

struct BaseModel {
    limits: BaseLimits,
    quick_stop_deceleration: f64,
    quick_stop_angular_deceleration: f64,
    enable_delay: f64,
    layout: WheelLayout,
    position_noise: f64,
    heading_noise: f64,
    noise: Noise,
    link: SimLink,
    last: MonoTime,
    command_timeout: f64,
    /// When the last twist was accepted.
    commanded_at: MonoTime,
    true_pose: Pose2,
    twist: Twist2,
    command: Twist2,
    odometry: Pose2,
    wheels: [WheelState; MAX_WHEELS],
    enabled: bool,
    enabling_since: Option<MonoTime>,
    quick_stop: bool,
    fault: Option<DriveFault>,
    published: BaseState,
}

/// Integrates a planar pose by a body twist held over `dt` (midpoint heading).
fn integrate(pose: &Pose2, twist: &Twist2, dt: f64) -> Pose2 {
    let mid = pose.theta + 0.5 * twist.wz * dt;
    let (s, c) = mid.sin_cos();
    Pose2::new(
        pose.x + (twist.vx * c - twist.vy * s) * dt,
        pose.y + (twist.vx * s + twist.vy * c) * dt,
        pose.theta + twist.wz * dt,
    )
}

impl BaseModel {
    fn status(&self) -> DriveStatus {
        DriveStatus {
            enabled: self.enabled,
            quick_stop: self.quick_stop,
            fault: self.fault,
        }
    }

    fn publish(&mut self, now: MonoTime) {
        if self.link.frozen {
            return;
        }
        self.published = BaseState {
            stamp: now,
            odometry: self.odometry,
            twist: self.twist,
            commanded: self.command,
            wheels: Wheels::from_slice(self.wheels.get(..self.layout.len()).unwrap_or(&[])),
            drive: self.status(),
        };
    }

    fn check_link(&self) -> Result<(), SimError> {
        self.link.check(DEVICE)
    }

    fn set_twist(&mut self, twist: Twist2) -> Result<(), SimError> {
        self.check_link()?;
        self.limits
            .check(&twist)
            .map_err(SimError::command(DEVICE))?;
        if !twist.is_zero() {
            if let Some(f) = self.fault {
                return Err(SimError::DriveFault {
                    device: DEVICE,
                    wheel: f.wheel,
                    code: f.code,
                });
            }
            let state = if self.quick_stop {
                Some("quick stop is active")
            } else if !self.enabled {
                Some("the drives are not enabled")
            } else {
                None
            };
            if let Some(state) = state {
                return Err(SimError::NotReady {
                    device: DEVICE,
                    command: "set_twist",
                    state,
                });
            }
        }
        self.command = twist;
        self.commanded_at = self.last;
        if !self.link.frozen {
            self.published.commanded = twist;
        }
        Ok(())
    }
}

impl Model for BaseModel {
    fn step_to(&mut self, now: MonoTime) {
        let dt = seconds_between(self.last, now);
        self.last = now;
        if let Some(since) = self.enabling_since
            && seconds_between(since, now) >= self.enable_delay
        {
            self.enabling_since = None;
            self.enabled = true;
            self.quick_stop = false;
            self.fault = None;
        }
        if dt > 0.0 {
            let stopping = self.quick_stop || self.fault.is_some();
            // A twist nobody repeats is not obeyed for ever: the master may be gone.
            let fresh = seconds_between(self.commanded_at, now) <= self.command_timeout;
            let target = if self.enabled && !stopping && fresh {
                self.command
            } else {
                Twist2::ZERO
            };
            let rates = if stopping {
                BaseLimits {
                    max_linear_acceleration: self.quick_stop_deceleration,
                    max_angular_acceleration: self.quick_stop_angular_deceleration,
                    ..self.limits
                }
            } else {
                self.limits
            };
            let old = self.twist;
            let new = rates.ramp(old, target, dt);
            self.twist = new;
            let mean = Twist2::new(
                0.5 * (old.vx + new.vx),
                0.5 * (old.vy + new.vy),
                0.5 * (old.wz + new.wz),
            );
            self.true_pose = integrate(&self.true_pose, &mean, dt);
            let mut odometry = integrate(&self.odometry, &mean, dt);
            let mut speeds = [0.0; MAX_WHEELS];
            self.layout.wheel_speeds(&mean, &mut speeds);
            let mut travel = 0.0;
            for ((wheel, speed), geometry) in
                self.wheels.iter_mut().zip(speeds).zip(self.layout.wheels())
            {
                wheel.velocity = speed;
                wheel.position += speed * dt;
                travel += (speed * dt * geometry.radius).abs();
            }
            // Odometry error grows with the square root of wheel travel (a random walk per
            // metre), independent of the step size.
            let per_wheel = travel / self.layout.len().max(1) as f64;
            if per_wheel > 0.0 {
                let sd = per_wheel.sqrt();
                odometry.x += self.noise.gaussian(self.position_noise * sd);
                odometry.y += self.noise.gaussian(self.position_noise * sd);
                odometry.theta =
                    wrap_angle(odometry.theta + self.noise.gaussian(self.heading_noise * sd));
            }
            self.odometry = odometry;
        }
        for wheel in self.wheels.iter_mut() {
            wheel.fault_code = None;
        }
        if let Some(f) = self.fault
            && let Some(w) = self.wheels.get_mut(f.wheel)
        {
            w.fault_code = Some(f.code);
        }
        self.publish(now);
    }
}

/// A simulated holonomic base: velocity and acceleration limited, pose integrated exactly,
/// wheels turned through the configured [`WheelLayout`], odometry with optional noise, and a
/// CiA 402-like drive state (disabled, enabling, enabled, quick stop, fault).
///
/// Reported wheel torques are zero: the simulated base has no dynamics beyond its limits.
#[derive(Clone)]
pub struct SimOmniBase {
    model: Arc<Mutex<BaseModel>>,
}

impl core::fmt::Debug for SimOmniBase {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimOmniBase")
            .field("true_pose", &self.true_pose())
            .finish()
    }
}

impl SimWorld {
    /// Adds a simulated base.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the first bad key of `config`.
    pub fn add_base(&mut self, config: &SimBaseConfig) -> Result<SimOmniBase, InvalidConfig> {
        config.validate()?;
        let layout = config.layout()?;
        let now = self.now();
        let [x, y, theta] = config.initial_pose;
        let mut model = BaseModel {
            limits: config.limits(),
            quick_stop_deceleration: config.quick_stop_deceleration,
            quick_stop_angular_deceleration: config.quick_stop_angular_deceleration,
            enable_delay: config.enable_delay,
            layout,
            position_noise: config.odometry_position_noise,
            heading_noise: config.odometry_heading_noise,
            noise: self.next_noise(),
            link: SimLink::default(),
            last: now,
            command_timeout: config.command_timeout,
            commanded_at: now,
            true_pose: Pose2::new(x, y, theta),
            twist: Twist2::ZERO,
            command: Twist2::ZERO,
            odometry: Pose2::IDENTITY,
            wheels: [WheelState::default(); MAX_WHEELS],
            enabled: false,
            enabling_since: None,
            quick_stop: false,
            fault: None,
            published: BaseState::default(),
        };
        model.publish(now);
        let model = Arc::new(Mutex::new(model));
        self.register(&model);
        Ok(SimOmniBase { model })
    }
}

impl SimOmniBase {
    /// The true pose in the world frame `s` (ground truth, for scoring and tests).
    pub fn true_pose(&self) -> Pose2 {
        self.model.lock().true_pose
    }

    /// The true body twist, base frame (ground truth).
    pub fn true_twist(&self) -> Twist2 {
        self.model.lock().twist
    }

    /// The wheel layout.
    pub fn layout(&self) -> WheelLayout {
        self.model.lock().layout
    }

    /// Injects a drive fault on `wheel` with CiA 402 error `code`: the base brakes at the
    /// quick-stop deceleration and refuses motion until `enable()` resets the fault.
    pub fn inject_fault(&self, wheel: usize, code: u16) {
        let mut m = self.model.lock();
        m.fault = Some(DriveFault { wheel, code });
        m.enabled = false;
        m.enabling_since = None;
        m.command = Twist2::ZERO;
    }

    /// Sets the fault-injection state of the link.
    pub fn set_link(&self, link: SimLink) {
        self.model.lock().link = link;
    }
}

impl ErrorType for SimOmniBase {
    type Error = SimError;
}

impl OmniBase for SimOmniBase {
    fn set_twist(&mut self, twist: Twist2) -> Result<(), SimError> {
        self.model.lock().set_twist(twist)
    }

    fn state(&mut self) -> Result<BaseState, SimError> {
        let m = self.model.lock();
        m.check_link()?;
        Ok(m.published)
    }

    fn enable(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        if !(m.enabled && !m.quick_stop && m.fault.is_none()) && m.enabling_since.is_none() {
            m.enabling_since = Some(m.last);
        }
        Ok(())
    }

    fn disable(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        m.enabled = false;
        m.enabling_since = None;
        m.command = Twist2::ZERO;
        Ok(())
    }

    fn quick_stop(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        m.quick_stop = true;
        m.enabled = false;
        m.enabling_since = None;
        m.command = Twist2::ZERO;
        Ok(())
    }

    fn limits(&self) -> BaseLimits {
        self.model.lock().limits
    }
}
