//! The simulated camera drone, with flight states named like the AR.Drone's.

use std::sync::Arc;

use nalgebra::Vector3;
use parking_lot::Mutex;
use serde::Deserialize;
use tandem_hal::{
    CameraLimits, DroneState, DroneVelocity, ErrorType, FlightState, FlyingCamera, Isometry3,
    MonoTime, types::wrap_angle,
};

use crate::config::{InvalidConfig, finite, in_range, non_negative};
use crate::error::SimError;
use crate::noise::Noise;
use crate::world::{Model, SimLink, SimWorld, seconds_between};

const DEVICE: &str = "sim drone";
const GRAVITY: f64 = 9.81;

/// Configuration of [`SimDrone`] (TOML section `[drone.sim]`). Limits default to the
/// AR.Drone 2.0's configuration defaults where it has them (`docs/protocols/ardrone.md` §2.6).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct SimDroneConfig {
    /// Largest horizontal speed command, m/s (default 2.0).
    pub max_horizontal_speed: f64,
    /// Largest vertical speed command, m/s (default 0.7, `control:control_vz_max`).
    pub max_vertical_speed: f64,
    /// Largest yaw rate command, rad/s (default 1.745, `control:control_yaw`).
    pub max_yaw_rate: f64,
    /// Time constant of the horizontal velocity response, s (default 0.3).
    pub velocity_time_constant: f64,
    /// Time constant of the vertical velocity response, s (default 0.2).
    pub vertical_time_constant: f64,
    /// Time constant of the yaw-rate response, s (default 0.15).
    pub yaw_time_constant: f64,
    /// Altitude reached by take-off, m (default 1.0).
    pub takeoff_altitude: f64,
    /// Climb rate during take-off, m/s (default 0.5; at most `max_vertical_speed`).
    pub takeoff_climb_rate: f64,
    /// Descent rate while landing, m/s (default 0.4; at most `max_vertical_speed`).
    pub landing_descent_rate: f64,
    /// Lowest altitude held in flight, m (default 0.2).
    pub min_altitude: f64,
    /// Highest altitude, m (default 8.0; the real drone's `control:altitude_max` must be set
    /// as high for the default camera placement 5 m up).
    pub max_altitude: f64,
    /// Downward pitch of the camera's optical axis from the body's forward axis, rad (default
    /// atan(5/3) = 1.0304, so the default camera placement of `docs/controller.md` §2, 3 m behind and 5 m
    /// above the workspace origin, looks at it with a level drone).
    pub camera_pitch: f64,
    /// Camera position in the body frame, m (default 0.1 m forward).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub camera_offset: [f64; 3],
    /// True starting pose `[x, y, yaw]` on the ground in the world frame `s`, m and rad
    /// (default the origin). The drone's `odom` frame is this pose.
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub initial_pose: [f64; 3],
    /// Starting battery charge, 0 to 1 (default 1.0).
    pub battery_initial: f64,
    /// Battery drain while the motors run, charge per s (default 1/720: 12 minutes).
    pub battery_drain_flying: f64,
    /// Battery drain on the ground, charge per s (default 1/7200).
    pub battery_drain_landed: f64,
    /// Charge at or below which the drone reports low battery, refuses take-off and lands by
    /// itself (default 0.15).
    pub battery_low_threshold: f64,
    /// White noise on the reported position, m (default 0).
    pub position_noise: f64,
    /// White noise on the reported yaw, rad (default 0).
    pub yaw_noise: f64,
    /// Random-walk drift of the dead-reckoned horizontal position while airborne, m/sqrt(s)
    /// (default 0).
    pub position_drift: f64,
    /// Random-walk drift of the estimated yaw while airborne, rad/sqrt(s) (default 0).
    pub yaw_drift: f64,
    /// How long a velocity command stands without a new `set_velocity` or `hover`, s
    /// (default 0.3, the AR.Drone driver's own hover timeout): past it the drone hovers, as a
    /// drone whose link or controller went quiet must.
    pub command_timeout: f64,
}

impl Default for SimDroneConfig {
    fn default() -> Self {
        SimDroneConfig {
            max_horizontal_speed: 2.0,
            max_vertical_speed: 0.7,
            max_yaw_rate: 1.745,
            velocity_time_constant: 0.3,
            vertical_time_constant: 0.2,
            yaw_time_constant: 0.15,
            takeoff_altitude: 1.0,
            takeoff_climb_rate: 0.5,
            landing_descent_rate: 0.4,
            min_altitude: 0.2,
            max_altitude: 8.0,
            camera_pitch: 1.0304,
            camera_offset: [0.1, 0.0, 0.0],
            initial_pose: [0.0; 3],
            battery_initial: 1.0,
            battery_drain_flying: 1.0 / 720.0,
            battery_drain_landed: 1.0 / 7200.0,
            battery_low_threshold: 0.15,
            position_noise: 0.0,
            yaw_noise: 0.0,
            position_drift: 0.0,
            yaw_drift: 0.0,
            command_timeout: 0.3,
        }
    }
}

impl SimDroneConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming the key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{
            bounds as b, each_within, non_negative_at_most as nn, positive_at_most as pos,
        };
        const DRONE: &str = "a camera drone";
        const MODEL: &str = "a simulated drone's response";
        tandem_hal::config::camera_limits(&self.limits())?;
        pos(
            "velocity_time_constant",
            self.velocity_time_constant,
            b::TIME_CONSTANT,
            "s",
            MODEL,
        )?;
        pos(
            "vertical_time_constant",
            self.vertical_time_constant,
            b::TIME_CONSTANT,
            "s",
            MODEL,
        )?;
        pos(
            "yaw_time_constant",
            self.yaw_time_constant,
            b::TIME_CONSTANT,
            "s",
            MODEL,
        )?;
        pos("max_altitude", self.max_altitude, b::ALTITUDE, "m", DRONE)?;
        nn("min_altitude", self.min_altitude, b::ALTITUDE, "m", DRONE)?;
        let [x, y, yaw] = self.initial_pose;
        each_within(
            "initial_pose",
            &[x, y],
            b::PLACEMENT,
            "m",
            "a world position",
        )?;
        each_within("initial_pose", &[yaw], b::ANGLE, "rad", "a heading")?;
        each_within(
            "camera_offset",
            &self.camera_offset,
            b::MOUNT_OFFSET,
            "m",
            "a camera mount",
        )?;
        nn(
            "battery_drain_flying",
            self.battery_drain_flying,
            b::DRAIN,
            "charge/s",
            DRONE,
        )?;
        nn(
            "battery_drain_landed",
            self.battery_drain_landed,
            b::DRAIN,
            "charge/s",
            DRONE,
        )?;
        nn("position_noise", self.position_noise, b::NOISE, "m", MODEL)?;
        nn("yaw_noise", self.yaw_noise, b::NOISE, "rad", MODEL)?;
        nn(
            "position_drift",
            self.position_drift,
            b::NOISE,
            "m/sqrt(s)",
            MODEL,
        )?;
        nn("yaw_drift", self.yaw_drift, b::NOISE, "rad/sqrt(s)", MODEL)?;
        in_range(
            "takeoff_altitude",
            self.takeoff_altitude,
            self.min_altitude.max(1e-3),
            self.max_altitude,
        )?;
        in_range(
            "takeoff_climb_rate",
            self.takeoff_climb_rate,
            1e-3,
            self.max_vertical_speed,
        )?;
        in_range(
            "landing_descent_rate",
            self.landing_descent_rate,
            1e-3,
            self.max_vertical_speed,
        )?;
        in_range(
            "camera_pitch",
            self.camera_pitch,
            -core::f64::consts::FRAC_PI_2,
            core::f64::consts::FRAC_PI_2,
        )?;
        finite("camera_offset", &self.camera_offset)?;
        finite("initial_pose", &self.initial_pose)?;
        in_range("battery_initial", self.battery_initial, 0.0, 1.0)?;
        non_negative("battery_drain_flying", self.battery_drain_flying)?;
        non_negative("battery_drain_landed", self.battery_drain_landed)?;
        in_range(
            "battery_low_threshold",
            self.battery_low_threshold,
            0.0,
            1.0,
        )?;
        non_negative("position_noise", self.position_noise)?;
        non_negative("yaw_noise", self.yaw_noise)?;
        non_negative("position_drift", self.position_drift)?;
        non_negative("yaw_drift", self.yaw_drift)?;
        in_range("command_timeout", self.command_timeout, 1e-3, 60.0)
    }

    /// The command limits the simulated drone enforces.
    pub fn limits(&self) -> CameraLimits {
        CameraLimits {
            max_horizontal_speed: self.max_horizontal_speed,
            max_vertical_speed: self.max_vertical_speed,
            max_yaw_rate: self.max_yaw_rate,
        }
    }

    /// The camera frame `c` in the body frame `d`: optical axis forward, pitched down by
    /// `camera_pitch`, image X to the body's right.
    pub fn camera_mount(&self) -> Isometry3<f64> {
        tandem_hal::camera::pitched_camera_mount(self.camera_pitch, self.camera_offset)
    }
}

/// The scalar parameters a step reads, copied out so the step can mutate the model.
#[derive(Clone, Copy)]
struct Dynamics {
    velocity_time_constant: f64,
    vertical_time_constant: f64,
    yaw_time_constant: f64,
    takeoff_altitude: f64,
    takeoff_climb_rate: f64,
    landing_descent_rate: f64,
    min_altitude: f64,
    max_altitude: f64,
}

impl Dynamics {
    fn of(c: &SimDroneConfig) -> Self {
        Dynamics {
            velocity_time_constant: c.velocity_time_constant,
            vertical_time_constant: c.vertical_time_constant,
            yaw_time_constant: c.yaw_time_constant,
            takeoff_altitude: c.takeoff_altitude,
            takeoff_climb_rate: c.takeoff_climb_rate,
            landing_descent_rate: c.landing_descent_rate,
            min_altitude: c.min_altitude,
            max_altitude: c.max_altitude,
        }
    }
}

fn first_order(value: f64, target: f64, dt: f64, tau: f64) -> f64 {
    target + (value - target) * (-dt / tau).exp()
}

struct DroneModel {
    config: SimDroneConfig,
    limits: CameraLimits,
    camera_mount: Isometry3<f64>,
    noise: Noise,
    link: SimLink,
    last: MonoTime,
    flight: FlightState,
    /// True position in the world frame `s`, m.
    position: Vector3<f64>,
    /// True yaw in `s`, rad.
    yaw: f64,
    /// True velocity in the heading frame, m/s.
    velocity: Vector3<f64>,
    /// True yaw rate, rad/s.
    yaw_rate: f64,
    command: DroneVelocity,
    /// When `command` was last renewed.
    commanded_at: MonoTime,
    battery: f64,
    clear_requested: bool,
    /// Dead-reckoned position in `odom`, m.
    estimate: Vector3<f64>,
    /// Estimated yaw in `odom`, rad.
    estimate_yaw: f64,
    published: DroneState,
}

impl DroneModel {
    fn check_link(&self) -> Result<(), SimError> {
        self.link.check(DEVICE)
    }

    fn battery_low(&self) -> bool {
        self.battery <= self.config.battery_low_threshold
    }

    fn publish(&mut self, now: MonoTime) {
        if self.link.frozen {
            return;
        }
        let noisy = Vector3::new(
            self.estimate.x + self.noise.gaussian(self.config.position_noise),
            self.estimate.y + self.noise.gaussian(self.config.position_noise),
            self.estimate.z + self.noise.gaussian(self.config.position_noise),
        );
        let yaw = wrap_angle(self.estimate_yaw + self.noise.gaussian(self.config.yaw_noise));
        self.published = DroneState {
            stamp: now,
            flight: self.flight,
            battery: self.battery,
            battery_low: self.battery_low(),
            pose: Isometry3::new(noisy, Vector3::z() * yaw),
            velocity: self.velocity,
            yaw_rate: self.yaw_rate,
            camera_mount: self.camera_mount,
        };
    }

    fn fly(&mut self, dt: f64) {
        let cfg = Dynamics::of(&self.config);
        let tau = cfg.velocity_time_constant;
        match self.flight {
            FlightState::Hovering | FlightState::Flying => {
                // A command nobody renews is not obeyed for ever: hover.
                let cmd = if seconds_between(self.commanded_at, self.last)
                    <= self.config.command_timeout
                {
                    self.command
                } else {
                    DroneVelocity::ZERO
                };
                self.velocity.x = first_order(self.velocity.x, cmd.vx, dt, tau);
                self.velocity.y = first_order(self.velocity.y, cmd.vy, dt, tau);
                self.velocity.z =
                    first_order(self.velocity.z, cmd.vz, dt, cfg.vertical_time_constant);
                self.yaw_rate = first_order(self.yaw_rate, cmd.yaw_rate, dt, cfg.yaw_time_constant);
                self.flight = if cmd.is_zero() {
                    FlightState::Hovering
                } else {
                    FlightState::Flying
                };
            }
            FlightState::TakingOff => {
                self.velocity.x = first_order(self.velocity.x, 0.0, dt, tau);
                self.velocity.y = first_order(self.velocity.y, 0.0, dt, tau);
                self.velocity.z = cfg.takeoff_climb_rate;
                self.yaw_rate = first_order(self.yaw_rate, 0.0, dt, cfg.yaw_time_constant);
            }
            FlightState::Landing => {
                self.velocity.x = first_order(self.velocity.x, 0.0, dt, tau);
                self.velocity.y = first_order(self.velocity.y, 0.0, dt, tau);
                self.velocity.z = -cfg.landing_descent_rate;
                self.yaw_rate = first_order(self.yaw_rate, 0.0, dt, cfg.yaw_time_constant);
            }
            FlightState::Emergency => {
                // Motors cut: a fall, with air drag slowing the horizontal drift.
                if self.position.z > 0.0 {
                    self.velocity.x = first_order(self.velocity.x, 0.0, dt, 0.5);
                    self.velocity.y = first_order(self.velocity.y, 0.0, dt, 0.5);
                    self.velocity.z -= GRAVITY * dt;
                } else {
                    self.velocity = Vector3::zeros();
                }
                self.yaw_rate = 0.0;
            }
            _ => {
                self.velocity = Vector3::zeros();
                self.yaw_rate = 0.0;
            }
        }

        let mid_yaw = self.yaw + 0.5 * self.yaw_rate * dt;
        let (s, c) = mid_yaw.sin_cos();
        let v = self.velocity;
        self.position.x += (v.x * c - v.y * s) * dt;
        self.position.y += (v.x * s + v.y * c) * dt;
        self.position.z += v.z * dt;
        self.yaw = wrap_angle(self.yaw + self.yaw_rate * dt);

        // Altitude bounds and touchdown.
        match self.flight {
            FlightState::TakingOff if self.position.z >= cfg.takeoff_altitude => {
                self.position.z = cfg.takeoff_altitude;
                self.velocity.z = 0.0;
                self.flight = FlightState::Hovering;
            }
            FlightState::Hovering | FlightState::Flying => {
                if self.position.z < cfg.min_altitude {
                    self.position.z = cfg.min_altitude;
                    self.velocity.z = self.velocity.z.max(0.0);
                } else if self.position.z > cfg.max_altitude {
                    self.position.z = cfg.max_altitude;
                    self.velocity.z = self.velocity.z.min(0.0);
                }
            }
            FlightState::Landing if self.position.z <= 0.0 => {
                self.touch_down();
                self.flight = FlightState::Landed;
            }
            FlightState::Emergency if self.position.z <= 0.0 => self.touch_down(),
            _ => {}
        }
        if self.flight == FlightState::Emergency && self.clear_requested && self.position.z <= 0.0 {
            self.clear_requested = false;
            self.flight = FlightState::Landed;
        }

        // Dead reckoning, as the AR.Drone estimates: heading-frame velocity rotated by the
        // estimated yaw, with optional random-walk drift; altitude from the altimeter.
        let airborne = !matches!(self.flight, FlightState::Landed | FlightState::Init);
        let drift = if airborne { dt.sqrt() } else { 0.0 };
        let (s, c) = (self.estimate_yaw + 0.5 * self.yaw_rate * dt).sin_cos();
        self.estimate.x +=
            (v.x * c - v.y * s) * dt + self.noise.gaussian(self.config.position_drift * drift);
        self.estimate.y +=
            (v.x * s + v.y * c) * dt + self.noise.gaussian(self.config.position_drift * drift);
        self.estimate_yaw = wrap_angle(
            self.estimate_yaw
                + self.yaw_rate * dt
                + self.noise.gaussian(self.config.yaw_drift * drift),
        );
        self.estimate.z = self.position.z;

        let running = matches!(
            self.flight,
            FlightState::TakingOff
                | FlightState::Hovering
                | FlightState::Flying
                | FlightState::Landing
        );
        let drain = if running {
            self.config.battery_drain_flying
        } else {
            self.config.battery_drain_landed
        };
        self.battery = (self.battery - drain * dt).max(0.0);
        if self.battery_low()
            && matches!(
                self.flight,
                FlightState::TakingOff | FlightState::Hovering | FlightState::Flying
            )
        {
            self.flight = FlightState::Landing;
            self.command = DroneVelocity::ZERO;
        }
    }

    fn touch_down(&mut self) {
        self.position.z = 0.0;
        self.velocity = Vector3::zeros();
        self.yaw_rate = 0.0;
        self.command = DroneVelocity::ZERO;
    }

    fn refuse(&self, command: &'static str) -> SimError {
        SimError::NotReady {
            device: DEVICE,
            command,
            state: match self.flight {
                FlightState::Emergency => "in emergency",
                FlightState::Landed if self.battery_low() => "the battery is low",
                FlightState::Landed => "landed",
                FlightState::TakingOff => "taking off",
                FlightState::Landing => "landing",
                FlightState::Hovering | FlightState::Flying => "airborne",
                _ => "initialising",
            },
        }
    }
}

impl Model for DroneModel {
    fn step_to(&mut self, now: MonoTime) {
        let dt = seconds_between(self.last, now);
        self.last = now;
        if dt > 0.0 {
            self.fly(dt);
        }
        self.publish(now);
    }
}

/// A simulated camera drone: first-order velocity, vertical and yaw-rate dynamics in the
/// heading frame; take-off, hover, flying, landing and emergency states named like the
/// AR.Drone's (auto-landing at low battery, a fall when the motors are cut); battery drain;
/// a dead-reckoned pose estimate with optional noise and drift; a fixed pitched camera.
///
/// The body stays level: attitude changes needed to accelerate are not modelled.
#[derive(Clone)]
pub struct SimDrone {
    model: Arc<Mutex<DroneModel>>,
}

impl core::fmt::Debug for SimDrone {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SimDrone")
            .field("true_pose", &self.true_pose())
            .finish()
    }
}

impl SimWorld {
    /// Adds a simulated drone, landed at its initial pose.
    ///
    /// # Errors
    /// [`InvalidConfig`] naming the first bad key of `config`.
    pub fn add_drone(&mut self, config: &SimDroneConfig) -> Result<SimDrone, InvalidConfig> {
        config.validate()?;
        let now = self.now();
        let [x, y, yaw] = config.initial_pose;
        let mut model = DroneModel {
            config: config.clone(),
            limits: config.limits(),
            camera_mount: config.camera_mount(),
            noise: self.next_noise(),
            link: SimLink::default(),
            last: now,
            flight: FlightState::Landed,
            position: Vector3::new(x, y, 0.0),
            yaw: wrap_angle(yaw),
            velocity: Vector3::zeros(),
            yaw_rate: 0.0,
            command: DroneVelocity::ZERO,
            commanded_at: now,
            battery: config.battery_initial,
            clear_requested: false,
            estimate: Vector3::zeros(),
            estimate_yaw: 0.0,
            published: DroneState {
                stamp: now,
                flight: FlightState::Landed,
                battery: config.battery_initial,
                battery_low: false,
                pose: Isometry3::identity(),
                velocity: Vector3::zeros(),
                yaw_rate: 0.0,
                camera_mount: config.camera_mount(),
            },
        };
        model.publish(now);
        let model = Arc::new(Mutex::new(model));
        self.register(&model);
        Ok(SimDrone { model })
    }
}

impl SimDrone {
    /// The true pose of the body in the world frame `s` (ground truth; level).
    pub fn true_pose(&self) -> Isometry3<f64> {
        let m = self.model.lock();
        Isometry3::new(m.position, Vector3::z() * m.yaw)
    }

    /// The true camera pose `T_c^s` in the world frame (ground truth).
    pub fn true_camera_pose(&self) -> Isometry3<f64> {
        let mount = self.model.lock().camera_mount;
        self.true_pose() * mount
    }

    /// The true velocity in the heading frame, m/s (ground truth).
    pub fn true_velocity(&self) -> Vector3<f64> {
        self.model.lock().velocity
    }

    /// The true yaw rate, rad/s (ground truth).
    pub fn true_yaw_rate(&self) -> f64 {
        self.model.lock().yaw_rate
    }

    /// Sets the battery charge (0 to 1), for testing low-battery behaviour.
    pub fn set_battery(&self, charge: f64) {
        self.model.lock().battery = charge.clamp(0.0, 1.0);
    }

    /// Sets the fault-injection state of the link.
    pub fn set_link(&self, link: SimLink) {
        self.model.lock().link = link;
    }
}

impl ErrorType for SimDrone {
    type Error = SimError;
}

impl FlyingCamera for SimDrone {
    fn takeoff(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        if m.flight != FlightState::Landed || m.battery_low() {
            return Err(m.refuse("takeoff"));
        }
        m.flight = FlightState::TakingOff;
        m.command = DroneVelocity::ZERO;
        Ok(())
    }

    fn land(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        match m.flight {
            FlightState::Emergency => Err(m.refuse("land")),
            FlightState::Landed | FlightState::Landing | FlightState::Init => Ok(()),
            _ => {
                m.flight = FlightState::Landing;
                m.command = DroneVelocity::ZERO;
                Ok(())
            }
        }
    }

    fn hover(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        m.command = DroneVelocity::ZERO;
        m.commanded_at = m.last;
        Ok(())
    }

    fn emergency(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        m.flight = FlightState::Emergency;
        m.command = DroneVelocity::ZERO;
        m.clear_requested = false;
        Ok(())
    }

    fn clear_emergency(&mut self) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        if m.flight == FlightState::Emergency {
            m.clear_requested = true;
        }
        Ok(())
    }

    fn set_velocity(&mut self, velocity: DroneVelocity) -> Result<(), SimError> {
        let mut m = self.model.lock();
        m.check_link()?;
        m.limits
            .check(&velocity)
            .map_err(SimError::command(DEVICE))?;
        if m.flight.is_airborne() {
            m.command = velocity;
            m.commanded_at = m.last;
        }
        Ok(())
    }

    fn state(&mut self) -> Result<DroneState, SimError> {
        let m = self.model.lock();
        m.check_link()?;
        Ok(m.published)
    }

    fn limits(&self) -> CameraLimits {
        self.model.lock().limits
    }
}
