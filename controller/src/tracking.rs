//! Camera tracking: the drone follows the camera pose the mapping asks for (`docs/controller.md` §5).
//!
//! The mapping gives the camera target `T_c^s` (Eq. 2) and its motion. A hovering drone is
//! level, so it can only translate and yaw; its camera's pitch is fixed by the mount `T_c^d`.
//! The tracker therefore finds the drone pose whose camera matches the target's position and
//! the heading of its optical axis, and drives the drone there with a saturated proportional
//! law plus the feed-forward of the target's motion (`so`'s motion, `docs/controller.md` §5).
//!
//! Frames: `s` world; `odom` the drone's odometry frame (its pose estimate is in it), placed in
//! `s` by [`TrackingConfig::drone_origin`]; `d` the drone body; `h` its heading frame (X forward
//! horizontal, Y left, Z up), in which velocity commands are given; `c` the optical camera frame
//! (Z along the optical axis).

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use tandem_hal::camera::yaw_of;
use tandem_hal::config::InvalidConfig;
use tandem_hal::types::wrap_angle;
use tandem_hal::{CameraLimits, DroneState, DroneVelocity};

use crate::transform::TransformConfig;

/// A horizontal projection shorter than this (of a unit axis) has no usable heading.
const HEADING_EPS: f64 = 1e-6;

/// Parameters of the camera tracker (`docs/controller.md` §5; TOML section `[tracking]`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct TrackingConfig {
    /// Proportional gain on the position error, 1/s (default 1.0).
    pub position_gain: f64,
    /// Proportional gain on the yaw error, 1/s (default 1.5).
    pub yaw_gain: f64,
    /// Largest horizontal speed commanded, m/s (default 1.0, below the AR.Drone's 2 m/s); the
    /// drone's own limit also applies.
    pub max_horizontal_speed: f64,
    /// Largest vertical speed commanded, m/s (default 0.7, the AR.Drone's
    /// `control:control_vz_max`); the drone's own limit also applies.
    pub max_vertical_speed: f64,
    /// Largest yaw rate commanded, rad/s (default 1.5, below the AR.Drone's 1.745); the
    /// drone's own limit also applies.
    pub max_yaw_rate: f64,
    /// Whether to add the target's velocity and yaw rate to the proportional law (default true).
    pub feed_forward: bool,
    /// The drone's odometry frame in the world, `T_odom^s` (m, rad; default identity: the
    /// drone started estimating at the world origin, facing world X).
    pub drone_origin: TransformConfig,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        TrackingConfig {
            position_gain: 1.0,
            yaw_gain: 1.5,
            max_horizontal_speed: 1.0,
            max_vertical_speed: 0.7,
            max_yaw_rate: 1.5,
            feed_forward: true,
            drone_origin: TransformConfig::IDENTITY,
        }
    }
}

impl TrackingConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming its key relative to this section (for example
    /// `yaw_gain` or `drone_origin.rpy`).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, non_negative_at_most as nn};
        nn(
            "position_gain",
            self.position_gain,
            b::GAIN,
            "1/s",
            "the drone's tracking",
        )?;
        nn(
            "yaw_gain",
            self.yaw_gain,
            b::GAIN,
            "1/s",
            "the drone's tracking",
        )?;
        tandem_hal::config::camera_limits(&CameraLimits {
            max_horizontal_speed: self.max_horizontal_speed,
            max_vertical_speed: self.max_vertical_speed,
            max_yaw_rate: self.max_yaw_rate,
        })?;
        self.drone_origin
            .validate()
            .map_err(|e| e.within("drone_origin"))
    }
}

/// The camera tracker: turns the camera target into drone velocity commands (`docs/controller.md` §5).
/// Stateless between cycles; allocation-free and panic-free.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraTracker {
    config: TrackingConfig,
    drone_origin: Isometry3<f64>,
}

/// The heading (rad, about world Z) of an axis' horizontal projection, if it has one.
fn heading(axis: &Vector3<f64>) -> Option<f64> {
    let horizontal = axis.x.hypot(axis.y);
    (horizontal.is_finite() && horizontal > HEADING_EPS).then(|| axis.y.atan2(axis.x))
}

fn rz(yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
}

impl CameraTracker {
    /// A tracker.
    ///
    /// # Errors
    /// [`InvalidConfig`] from [`TrackingConfig::validate`].
    pub fn new(config: TrackingConfig) -> Result<Self, InvalidConfig> {
        config.validate()?;
        Ok(CameraTracker {
            config,
            drone_origin: config.drone_origin.to_isometry(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackingConfig {
        &self.config
    }

    /// The level drone pose whose camera best matches `camera_target` (`T_c^s`, m), for a
    /// camera mounted at `camera_mount` (`T_c^d`, m): `(p_d in s (m), yaw in s (rad))`.
    ///
    /// The yaw turns the horizontal projection of the mount's optical axis onto that of the
    /// target's (the pitch is the mount's and cannot be commanded); if either optical axis is
    /// vertical, the image X axes are aligned instead. The position puts the camera origin on
    /// the target's: `p_d = p_c - Rz(yaw) p_mount`.
    pub fn desired_drone_pose(
        &self,
        camera_target: &Isometry3<f64>,
        camera_mount: &Isometry3<f64>,
    ) -> (Vector3<f64>, f64) {
        let target_z = camera_target.rotation * Vector3::z();
        let mount_z = camera_mount.rotation * Vector3::z();
        let yaw = match (heading(&target_z), heading(&mount_z)) {
            (Some(target), Some(mount)) => target - mount,
            _ => {
                let target_x = camera_target.rotation * Vector3::x();
                let mount_x = camera_mount.rotation * Vector3::x();
                match (heading(&target_x), heading(&mount_x)) {
                    (Some(target), Some(mount)) => target - mount,
                    _ => 0.0,
                }
            }
        };
        let yaw = wrap_angle(yaw);
        let position = camera_target.translation.vector - rz(yaw) * camera_mount.translation.vector;
        (position, yaw)
    }

    /// The velocity command for `drone` to bring its camera onto `camera_target` (`T_c^s`, m),
    /// in the drone's heading frame `h` (m/s, rad/s).
    ///
    /// `camera_velocity` (m/s, in `s`) and `camera_yaw_rate` (rad/s) are the target's motion
    /// (from the mapping, `so`'s motion), used as feed-forward when
    /// [`TrackingConfig::feed_forward`] is on; the linear feed-forward is carried from the
    /// camera origin to the body origin (`- w x Rz(yaw_d) p_mount`). The law, in `s`:
    /// `v = v_ff + K_p (p_d - p)`, `yaw_rate = w_ff + K_yaw wrap(yaw_d - yaw)`, with the drone's
    /// pose taken from its odometry frame into `s` by [`TrackingConfig::drone_origin`]; `v` is
    /// rotated into the heading frame and saturated (horizontal norm, vertical and yaw rate)
    /// at the smaller of the configured and the drone's `limits`. Non-finite input gives
    /// [`DroneVelocity::ZERO`] (hover), never NaN.
    pub fn command(
        &self,
        drone: &DroneState,
        camera_target: &Isometry3<f64>,
        camera_velocity: &Vector3<f64>,
        camera_yaw_rate: f64,
        limits: &CameraLimits,
    ) -> DroneVelocity {
        let (p_d, yaw_d) = self.desired_drone_pose(camera_target, &drone.camera_mount);
        let pose = self.drone_origin * drone.pose;
        let p = pose.translation.vector;
        let yaw = yaw_of(&pose);

        let (v_ff, w_ff) = if self.config.feed_forward {
            let lever = rz(yaw_d) * drone.camera_mount.translation.vector;
            let w = Vector3::z() * camera_yaw_rate;
            (camera_velocity - w.cross(&lever), camera_yaw_rate)
        } else {
            (Vector3::zeros(), 0.0)
        };
        let v_world = v_ff + self.config.position_gain * (p_d - p);
        let yaw_rate = w_ff + self.config.yaw_gain * wrap_angle(yaw_d - yaw);
        // The heading frame is the body yawed by `yaw` about the vertical.
        let v = rz(yaw).inverse() * v_world;

        let command = DroneVelocity {
            vx: v.x,
            vy: v.y,
            vz: v.z,
            yaw_rate,
        };
        if ![command.vx, command.vy, command.vz, command.yaw_rate]
            .iter()
            .all(|c| c.is_finite())
        {
            return DroneVelocity::ZERO;
        }
        // f64::min ignores NaN, so a NaN device limit leaves the configured one.
        let bound = CameraLimits {
            max_horizontal_speed: self
                .config
                .max_horizontal_speed
                .min(limits.max_horizontal_speed)
                .max(0.0),
            max_vertical_speed: self
                .config
                .max_vertical_speed
                .min(limits.max_vertical_speed)
                .max(0.0),
            max_yaw_rate: self.config.max_yaw_rate.min(limits.max_yaw_rate).max(0.0),
        };
        bound.clamp(command)
    }
}
