//! The paper's "bubble" workspace mapping (`docs/controller.md` §2, paper Sect. II, Eqs. 1-6, algorithm
//! steps 1-7).
//!
//! The haptic workspace `mo` is placed in the world `s` as the frame `so`, which only moves and
//! yaws about world Z. Inside a vertical cylinder of radius `R_V` about `mo`'s Z axis (the
//! "bubble") the stylus tip `mi` commands the TCP target `si` in position (Eq. 1); outside it,
//! `so` itself moves at a rate growing with the distance beyond the wall (Eq. 3), and a twist of
//! the stylus about Z beyond a dead band yaws `so` (Eqs. 5-6). The camera `c` rides with `so`
//! (Eq. 2), so what the operator sees turns with what they command.
//!
//! Frames (`docs/controller.md` §1): `mo` has X toward the operator (out of the screen), Y to the operator's
//! right, Z up. Every length is in metres, every angle in radians, every time in seconds.
//!
//! Departures from the paper, each recorded in `docs/controller.md` §2:
//! - Eq. 5 prints `beta = atan2(r31, ...)`; with ZYX angles `r31 = -sin(beta)`, so the minus
//!   is restored here ([`stylus_angles`]).
//! - Eq. 6 integrates `R_so` to first order (`I + S dt`), which drifts off SO(3); a yaw angle
//!   is kept instead and `R_so = Rz(yaw_so)` is exact.
//! - Eq. 4 omits the `w_so x (R_so K_S p_mi)` term of the target velocity; it is included.
//! - Engagement re-anchors `so` and captures an orientation offset `R_off` so that engaging
//!   never makes the robot jump (`R_off = I` is the paper exactly).

use core::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use tandem_hal::config::{InvalidConfig, finite, in_range, non_negative, positive};
use tandem_hal::types::wrap_angle;

/// Below this a direction is treated as undefined (dimensionless, on unit-length quantities).
const DIRECTION_EPS: f64 = 1e-9;

/// Where the camera sits relative to the placed haptic workspace `so`: the transform `T_c^so`
/// built from a position and a point it looks at (`docs/controller.md` §2 step 6).
///
/// The camera frame is optical (Z along the optical axis, X right in the image, Y down in the
/// image, as in `tandem_hal::camera`), and its X axis is kept horizontal so the image is never
/// rolled: "right is right on the screen" (`docs/controller.md` §1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct CameraPlacement {
    /// Position of the camera origin in `so`, m (default `(3, 0, 5)`: behind the operator's
    /// side of the workspace and above it).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub position: [f64; 3],
    /// The point the optical axis passes through, in `so`, m (default the `so` origin).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub look_at: [f64; 3],
}

impl Default for CameraPlacement {
    fn default() -> Self {
        CameraPlacement {
            position: [3.0, 0.0, 5.0],
            look_at: [0.0; 3],
        }
    }
}

impl CameraPlacement {
    /// A placement from a camera position and a look-at point, both in `so`, m.
    pub const fn new(position: [f64; 3], look_at: [f64; 3]) -> Self {
        CameraPlacement { position, look_at }
    }

    /// The camera frame in `so`, `T_c^so` (m): Z from `position` toward `look_at`,
    /// X = normalize(Z x world up) (horizontal, to the right in the image), Y = Z x X (down in
    /// the image).
    ///
    /// With the default placement X is `(0, 1, 0)`, which is `mo`'s Y: moving the stylus to the
    /// operator's right moves the target to the right of the image.
    ///
    /// # Errors
    /// [`InvalidConfig`] (key `position` or `look_at`) for non-finite values, for
    /// `position == look_at`, and for a camera looking straight up or down (X undefined).
    pub fn to_isometry(&self) -> Result<Isometry3<f64>, InvalidConfig> {
        finite("position", &self.position)?;
        finite("look_at", &self.look_at)?;
        let position = Vector3::from(self.position);
        let axis = Vector3::from(self.look_at) - position;
        let distance = axis.norm();
        if distance <= DIRECTION_EPS {
            return Err(InvalidConfig::new(
                "look_at",
                "must differ from the camera position",
            ));
        }
        let z = axis / distance;
        let x = z.cross(&Vector3::z());
        let x_norm = x.norm();
        // |Z x up| = sin of the angle to the vertical: the image's horizontal is undefined when
        // the camera looks straight up or down.
        if x_norm <= 1e-6 {
            return Err(InvalidConfig::new(
                "look_at",
                "the camera must not look straight up or down (image X would be undefined)",
            ));
        }
        let x = x / x_norm;
        let y = z.cross(&x);
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        Ok(Isometry3::from_parts(
            Translation3::from(position),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ))
    }
}

/// Parameters of the workspace mapping (`docs/controller.md` §2; TOML section `[mapping]`).
///
/// The paper gives no values; the defaults are `docs/controller.md` §2's table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct MappingConfig {
    /// The position scaling `K_S` (diagonal, along `mo`'s X, Y, Z), dimensionless (world metres
    /// per haptic metre; default 8, 8, 8).
    #[serde(deserialize_with = "tandem_hal::config::exact_array")]
    pub scale: [f64; 3],
    /// The bubble radius `R_V`: radius of the vertical cylinder about `mo`'s Z axis inside which
    /// the mapping is pure position control, m (default 0.05).
    pub bubble_radius: f64,
    /// The rate gain `k_V`: the speed `so` approaches as the tip goes far beyond the bubble
    /// wall, m/s (default 0.5; Eq. 3).
    pub rate_gain: f64,
    /// The yaw dead band `gamma_B`: stylus yaw about `mo`'s Z below which `so` does not turn,
    /// rad (default 0.35, 20 degrees; Eq. 6).
    pub yaw_deadband: f64,
    /// The yaw rate gain `k_R`: the yaw rate of `so` approached for large stylus yaw, rad/s
    /// (default 0.6; Eq. 6).
    pub yaw_rate_gain: f64,
    /// The pitch guard `beta_B`: no yaw rate while the stylus pitch exceeds it in magnitude,
    /// because the yaw angle is ill-defined near gimbal lock (`docs/controller.md` §2's reading of the
    /// listing's condition on `beta`), rad in `(0, pi/2]`; `None` (the default) turns it off.
    pub pitch_guard: Option<f64>,
    /// Where the camera rides relative to `so` (`T_c^so`, Eq. 2).
    pub camera: CameraPlacement,
}

impl Default for MappingConfig {
    fn default() -> Self {
        MappingConfig {
            scale: [8.0; 3],
            bubble_radius: 0.05,
            rate_gain: 0.5,
            yaw_deadband: 0.35,
            yaw_rate_gain: 0.6,
            pitch_guard: None,
            camera: CameraPlacement::default(),
        }
    }
}

impl MappingConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming its key relative to this section (for example
    /// `bubble_radius` or `camera.look_at`).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use crate::config::{MAX_BUBBLE_RADIUS, MAX_MAPPING_SCALE};
        use tandem_hal::config::{
            bounds as b, each_positive_at_most, each_within, non_negative_at_most, positive_at_most,
        };
        each_positive_at_most(
            "scale",
            &self.scale,
            MAX_MAPPING_SCALE,
            "",
            "the mapping's K_S",
        )?;
        positive_at_most(
            "bubble_radius",
            self.bubble_radius,
            MAX_BUBBLE_RADIUS,
            "m",
            "R_V",
        )?;
        non_negative_at_most(
            "rate_gain",
            self.rate_gain,
            b::BASE_SPEED,
            "m/s",
            "k_V (Eq. 3)",
        )?;
        non_negative_at_most(
            "yaw_rate_gain",
            self.yaw_rate_gain,
            b::DRONE_YAW_RATE,
            "rad/s",
            "k_R (Eq. 6)",
        )?;
        each_within(
            "camera.position",
            &self.camera.position,
            b::PLACEMENT,
            "m",
            "a camera placement in so",
        )?;
        each_within(
            "camera.look_at",
            &self.camera.look_at,
            b::PLACEMENT,
            "m",
            "a camera placement in so",
        )?;
        in_range(
            "yaw_deadband",
            self.yaw_deadband,
            0.0,
            core::f64::consts::PI,
        )?;
        non_negative("yaw_rate_gain", self.yaw_rate_gain)?;
        if let Some(guard) = self.pitch_guard {
            positive("pitch_guard", guard)?;
            in_range("pitch_guard", guard, 0.0, FRAC_PI_2)?;
        }
        self.camera
            .to_isometry()
            .map(|_| ())
            .map_err(|e| e.within("camera"))
    }

    /// `K_S` as a vector (along `mo`'s X, Y, Z), dimensionless.
    fn scale_vector(&self) -> Vector3<f64> {
        Vector3::from(self.scale)
    }
}

/// Which zone of the bubble the tip is in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MappingMode {
    /// Inside the bubble (`D_V <= R_V`): pure position control, `so` holds still.
    Position,
    /// Beyond the bubble wall (`D_V > R_V`): `so` moves at the rate of Eq. 3.
    Rate,
}

impl MappingMode {
    /// A short name, as logged and printed (`position`, `rate`).
    pub const fn as_str(self) -> &'static str {
        match self {
            MappingMode::Position => "position",
            MappingMode::Rate => "rate",
        }
    }
}

/// What one evaluation of the mapping produces. Poses are in the world `s` (m), velocities in
/// `s` (m/s, rad/s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MappingOutput {
    /// The TCP target `T_si^s` (Eq. 1): `p_si = p_so + R_so K_S p_mi`, `R_si = R_so R_mi R_off`.
    pub target: Isometry3<f64>,
    /// The target's linear velocity in `s`, m/s (Eq. 4 including the term the paper omits):
    /// `v_so + R_so K_S v_mi + w_so x (R_so K_S p_mi)`.
    pub target_linear_velocity: Vector3<f64>,
    /// The target's angular velocity in `s`, rad/s: `w_so + R_so w_mi`.
    pub target_angular_velocity: Vector3<f64>,
    /// The placed workspace `T_so^s` (m); it only translates and yaws about world Z.
    pub so: Isometry3<f64>,
    /// Linear velocity of `so`'s origin in `s`, m/s (Eq. 3; zero inside the bubble).
    pub so_linear_velocity: Vector3<f64>,
    /// Yaw rate of `so` about world Z, rad/s, counter-clockwise positive (Eq. 6).
    pub so_yaw_rate: f64,
    /// The camera pose `T_c^s = T_so^s T_c^so` (Eq. 2), optical frame, m.
    pub camera: Isometry3<f64>,
    /// Velocity of the camera origin in `s` due to `so`'s motion, m/s:
    /// `v_so + w_so x (R_so p_c^so)`.
    pub camera_linear_velocity: Vector3<f64>,
    /// Yaw rate of the camera about world Z, rad/s (the same as `so`'s).
    pub camera_yaw_rate: f64,
    /// The bubble zone the tip is in.
    pub mode: MappingMode,
    /// Whether the stylus yaw is beyond the dead band (and not guarded), so `so` turns.
    pub yawing: bool,
    /// The tip's distance `D_V` from `mo`'s Z axis, m (step 1).
    pub radial_distance: f64,
    /// The stylus yaw `gamma` about `mo`'s Z (ZYX, Eq. 5), rad.
    pub stylus_yaw: f64,
    /// The stylus pitch `beta` (ZYX, Eq. 5 with the minus restored), rad.
    pub stylus_pitch: f64,
}

/// The speed of `so` for a tip at distance `d_v` (m) from `mo`'s Z axis, m/s (Eq. 3):
/// `(1 - R_V/D_V) k_V` beyond the bubble wall, 0 inside.
///
/// Zero at the wall and continuous across it; tends to `k_V` as `D_V` grows. Non-finite input
/// gives 0.
pub fn rate_speed(config: &MappingConfig, d_v: f64) -> f64 {
    if d_v.is_finite() && d_v > config.bubble_radius {
        (1.0 - config.bubble_radius / d_v) * config.rate_gain
    } else {
        0.0
    }
}

/// The yaw rate of `so` for a stylus yaw `gamma` and pitch `beta` (rad), rad/s (Eq. 6):
/// `sign(gamma) k_R (1 - gamma_B/|gamma|)` beyond the dead band, 0 inside it, and 0 while the
/// pitch guard (when on) sees `|beta| > beta_B`.
///
/// Zero at `|gamma| = gamma_B` and continuous across it. Non-finite input gives 0.
pub fn yaw_rate(config: &MappingConfig, gamma: f64, beta: f64) -> f64 {
    if !gamma.is_finite() {
        return 0.0;
    }
    if let Some(guard) = config.pitch_guard {
        // NaN pitch is treated as guarded: an undefined attitude must not turn the workspace.
        if beta.is_nan() || beta.abs() > guard {
            return 0.0;
        }
    }
    let magnitude = gamma.abs();
    if magnitude > config.yaw_deadband {
        gamma.signum() * config.yaw_rate_gain * (1.0 - config.yaw_deadband / magnitude)
    } else {
        0.0
    }
}

/// The stylus yaw and pitch `(gamma, beta)` (rad) of a rotation `R = Rz(gamma) Ry(beta) Rx(alpha)`
/// (ZYX): `gamma = atan2(r21, r11)`, `beta = atan2(-r31, sqrt(r11^2 + r21^2))` (Eq. 5; the paper
/// prints `atan2(r31, ...)`, which drops the minus of `r31 = -sin(beta)`).
pub fn stylus_angles(r: &Rotation3<f64>) -> (f64, f64) {
    let m = r.matrix();
    let gamma = m.m21.atan2(m.m11);
    let beta = (-m.m31).atan2(m.m11.hypot(m.m21));
    (gamma, beta)
}

/// The workspace mapping's state and step (`docs/controller.md` §2).
///
/// State: the placed workspace `so` as a position `p_so` in `s` (m) and a yaw `yaw_so` about
/// world Z (rad, wrapped to (-pi, pi]), and the orientation offset `R_off` captured at
/// engagement. The step performs no allocation and cannot panic.
#[derive(Clone, Debug, PartialEq)]
pub struct WorkspaceMapping {
    config: MappingConfig,
    camera_in_so: Isometry3<f64>,
    p_so: Vector3<f64>,
    yaw_so: f64,
    r_off: UnitQuaternion<f64>,
}

/// The quantities of steps 1 and 3 that both [`WorkspaceMapping::step`] and
/// [`WorkspaceMapping::map`] need.
struct Reading {
    /// `p_XY / D_V` (zero when `D_V` is zero), in `mo`.
    direction: Vector3<f64>,
    d_v: f64,
    speed: f64,
    gamma: f64,
    beta: f64,
    yaw_rate: f64,
}

impl WorkspaceMapping {
    /// A mapping with `so` at the world origin, unrotated, and `R_off = I`.
    ///
    /// # Errors
    /// [`InvalidConfig`] from [`MappingConfig::validate`].
    pub fn new(config: MappingConfig) -> Result<Self, InvalidConfig> {
        config.validate()?;
        let camera_in_so = config.camera.to_isometry()?;
        Ok(WorkspaceMapping {
            config,
            camera_in_so,
            p_so: Vector3::zeros(),
            yaw_so: 0.0,
            r_off: UnitQuaternion::identity(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &MappingConfig {
        &self.config
    }

    /// The camera in `so`, `T_c^so` (m), built from [`MappingConfig::camera`].
    pub fn camera_in_so(&self) -> &Isometry3<f64> {
        &self.camera_in_so
    }

    /// The placed workspace `T_so^s` (m): a translation and a yaw about world Z.
    pub fn so(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.p_so), self.r_so())
    }

    /// The yaw of `so` about world Z, rad, in (-pi, pi].
    pub fn so_yaw(&self) -> f64 {
        self.yaw_so
    }

    /// The orientation offset `R_off` captured at the last engagement (`R_si = R_so R_mi R_off`).
    pub fn orientation_offset(&self) -> UnitQuaternion<f64> {
        self.r_off
    }

    /// Places `so` at `position` (m, in `s`) with `yaw` (rad, about world Z). Non-finite values
    /// are ignored (the state keeps its previous value).
    pub fn set_so(&mut self, position: Vector3<f64>, yaw: f64) {
        if position.iter().all(|v| v.is_finite()) {
            self.p_so = position;
        }
        if yaw.is_finite() {
            self.yaw_so = wrap_angle(yaw);
        }
    }

    /// Engages (clutches in) without a jump: re-anchors `p_so` so the current tip `T_mi^mo`
    /// maps exactly onto the current TCP position (`p_so = p_tcp - R_so K_S p_mi`) and captures
    /// `R_off = R_mi^T R_so^T R_tcp`, so `R_so R_mi R_off = R_tcp` (`docs/controller.md` §2, engagement).
    /// `so`'s yaw is kept: the camera view does not turn on engagement.
    ///
    /// `tcp` is the current TCP pose `T_r^s` (m). Non-finite input leaves the state unchanged.
    pub fn engage(&mut self, tip: &Isometry3<f64>, tcp: &Isometry3<f64>) {
        let r_so = self.r_so();
        let p_so = tcp.translation.vector
            - r_so
                * self
                    .config
                    .scale_vector()
                    .component_mul(&tip.translation.vector);
        let r_off = tip.rotation.inverse() * r_so.inverse() * tcp.rotation;
        if p_so.iter().all(|v| v.is_finite()) && r_off.coords.iter().all(|v| v.is_finite()) {
            self.p_so = p_so;
            self.r_off = r_off;
        }
    }

    /// One control cycle of the mapping (algorithm steps 1-6) for the tip pose `T_mi^mo` (m),
    /// its velocity `tip_velocity` (in `mo`, m/s), its angular velocity
    /// `tip_angular_velocity` (in `mo`, rad/s), over `dt` seconds.
    ///
    /// Order: the rates of Eqs. 3 and 6 are computed from the tip and the current `so`
    /// (explicit Euler, the rate direction `R_so (p_XY / D_V)` uses the yaw before the update),
    /// `so` is integrated (the yaw exactly, as an angle), and the target, camera and velocities
    /// are then evaluated with the **updated** `so`. A non-positive or non-finite `dt`
    /// integrates nothing; a non-finite increment is discarded so the state never becomes NaN.
    pub fn step(
        &mut self,
        tip: &Isometry3<f64>,
        tip_velocity: &Vector3<f64>,
        tip_angular_velocity: &Vector3<f64>,
        dt: f64,
    ) -> MappingOutput {
        let reading = self.read(tip);
        let so_velocity = self.r_so() * (reading.direction * reading.speed);
        if dt.is_finite() && dt > 0.0 {
            // Eq. 3: p_so += (1 - R_V/D_V) k_V R_so (p_XY / D_V) dt.
            let dp = so_velocity * dt;
            if dp.iter().all(|v| v.is_finite()) {
                self.p_so += dp;
            }
            // Eq. 6 with the exact rotation: R_so = Rz(yaw_so) stays a rotation.
            let dyaw = reading.yaw_rate * dt;
            if dyaw.is_finite() {
                self.yaw_so = wrap_angle(self.yaw_so + dyaw);
            }
        }
        self.output(
            tip,
            tip_velocity,
            tip_angular_velocity,
            &reading,
            so_velocity,
            reading.yaw_rate,
        )
    }

    /// Evaluates the mapping for the tip without integrating `so` (for a disengaged display or a
    /// hold). `so` does not move, so `so_linear_velocity`, `so_yaw_rate` and the camera
    /// velocities are zero and the target velocity is `R_so K_S v_mi`; `mode` and `yawing` still
    /// report where the stylus is (what [`step`](WorkspaceMapping::step) would do).
    pub fn map(
        &self,
        tip: &Isometry3<f64>,
        tip_velocity: &Vector3<f64>,
        tip_angular_velocity: &Vector3<f64>,
    ) -> MappingOutput {
        let reading = self.read(tip);
        self.output(
            tip,
            tip_velocity,
            tip_angular_velocity,
            &reading,
            Vector3::zeros(),
            0.0,
        )
    }

    fn r_so(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_so)
    }

    /// Steps 1 and 3: the tip's distance from the bubble axis and the stylus angles, and the
    /// rates they call for.
    fn read(&self, tip: &Isometry3<f64>) -> Reading {
        let p = tip.translation.vector;
        // Step 1: only the horizontal part counts; the bubble is a vertical cylinder.
        let p_xy = Vector3::new(p.x, p.y, 0.0);
        let d_v = p_xy.norm();
        let direction = if d_v > 0.0 && d_v.is_finite() {
            p_xy / d_v
        } else {
            Vector3::zeros()
        };
        let (gamma, beta) = stylus_angles(&tip.rotation.to_rotation_matrix());
        Reading {
            direction,
            d_v,
            speed: rate_speed(&self.config, d_v),
            gamma,
            beta,
            yaw_rate: yaw_rate(&self.config, gamma, beta),
        }
    }

    /// Steps 5 and 6 with the current `so` (Eqs. 1, 2 and 4).
    fn output(
        &self,
        tip: &Isometry3<f64>,
        tip_velocity: &Vector3<f64>,
        tip_angular_velocity: &Vector3<f64>,
        reading: &Reading,
        so_velocity: Vector3<f64>,
        so_yaw_rate: f64,
    ) -> MappingOutput {
        let r_so = self.r_so();
        let so = Isometry3::from_parts(Translation3::from(self.p_so), r_so);
        let k_s = self.config.scale_vector();
        // Eq. 1: p_si = p_so + R_so K_S p_mi, R_si = R_so R_mi R_off.
        let offset = r_so * k_s.component_mul(&tip.translation.vector);
        let target = Isometry3::from_parts(
            Translation3::from(self.p_so + offset),
            r_so * tip.rotation * self.r_off,
        );
        let w_so = Vector3::z() * so_yaw_rate;
        // Eq. 4 plus the transport term w_so x (R_so K_S p_mi) the paper leaves out.
        let target_linear_velocity =
            so_velocity + r_so * k_s.component_mul(tip_velocity) + w_so.cross(&offset);
        let target_angular_velocity = w_so + r_so * tip_angular_velocity;
        // Eq. 2: T_c^s = T_so^s T_c^so.
        let camera = so * self.camera_in_so;
        let camera_linear_velocity =
            so_velocity + w_so.cross(&(r_so * self.camera_in_so.translation.vector));
        MappingOutput {
            target,
            target_linear_velocity,
            target_angular_velocity,
            so,
            so_linear_velocity: so_velocity,
            so_yaw_rate,
            camera,
            camera_linear_velocity,
            camera_yaw_rate: so_yaw_rate,
            mode: if reading.d_v > self.config.bubble_radius {
                MappingMode::Rate
            } else {
                MappingMode::Position
            },
            yawing: reading.yaw_rate != 0.0,
            radial_distance: reading.d_v,
            stylus_yaw: reading.gamma,
            stylus_pitch: reading.beta,
        }
    }
}
