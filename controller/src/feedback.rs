//! Force feedback at the bubble wall (`docs/controller.md` §3).
//!
//! Inside the bubble the operator feels nothing; beyond its wall a force pulls the tip back
//! toward `mo`'s Z axis, growing with the penetration, with damping so a released stylus drifts
//! back and stops the base. The force is rendered in the haptic frame `mo` (N): the paper
//! multiplies its law by `R_so^s`, which would render a world-frame vector on the device and
//! make the pull turn as `so` yaws; `docs/controller.md` §3 drops that factor.
//!
//! The orientation boundary (the yaw dead band of Eq. 6) renders no torque: the HAL's
//! [`HapticDevice`](tandem_hal::HapticDevice) has no torque output, and the 3-DoF force devices
//! it targets (Phantom Omni, Falcon) could not render one anyway
//! ([`HapticInfo::renders_torque`](tandem_hal::HapticInfo::renders_torque) is false for them).

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tandem_hal::config::InvalidConfig;

use crate::mapping::MappingConfig;

/// The force law beyond the bubble wall. In TOML:
/// `law = { kind = "spring_damper", stiffness = 200.0, damping = 2.0 }` or
/// `law = { kind = "paper", gain = 1.0, damping = 0.0 }`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
#[non_exhaustive]
pub enum ForceLaw {
    /// `F = -k_f (D_V - R_V) u - k_d v_XY` (`docs/controller.md` §3): a spring on the penetration beyond the
    /// wall along `u = p_XY / D_V`, and a damper on the tip's horizontal velocity `v_XY`.
    SpringDamper {
        /// The spring `k_f`, N/m (default 200).
        stiffness: f64,
        /// The damper `k_d`, N s/m (default 2).
        damping: f64,
    },
    /// The paper's law as printed, without the `R_so` factor:
    /// `F = -(1 - R_V/D_V) K_f (K_S u - K_d du/dt)`, with
    /// `du/dt = (v_XY - u (u . v_XY)) / D_V`.
    ///
    /// Beware the printed sign of the `K_d` term: `du/dt` is tangential to the cylinder (it is
    /// the rate at which the direction `u` turns), so the term `+(1 - R_V/D_V) K_f K_d du/dt`
    /// has no radial component: it does **not** damp radial motion, and tangentially it pushes
    /// *along* the tip's motion (it adds energy). It is implemented as printed for comparison
    /// with the paper; prefer [`ForceLaw::SpringDamper`], or `damping = 0`.
    Paper {
        /// `K_f`, N: the force approached (times `K_S u`) far beyond the wall.
        gain: f64,
        /// `K_d`, s: the weight of `du/dt` against `K_S u`.
        damping: f64,
    },
}

impl Default for ForceLaw {
    fn default() -> Self {
        ForceLaw::SpringDamper {
            stiffness: 200.0,
            damping: 2.0,
        }
    }
}

impl ForceLaw {
    /// Checks every value (keys relative to the law's table: `stiffness`, `damping`, `gain`).
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming its key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::{bounds as b, non_negative_at_most as nn};
        match *self {
            ForceLaw::SpringDamper { stiffness, damping } => {
                nn(
                    "stiffness",
                    stiffness,
                    b::STIFFNESS,
                    "N/m",
                    "a haptic spring",
                )?;
                nn("damping", damping, b::DAMPING, "N s/m", "a haptic damper")
            }
            ForceLaw::Paper { gain, damping } => {
                nn("gain", gain, b::HAPTIC_FORCE, "N", "the paper's force law")?;
                nn(
                    "damping",
                    damping,
                    b::TIME_CONSTANT,
                    "s",
                    "the paper's force law",
                )
            }
        }
    }

    /// A short name, as logged (`spring_damper`, `paper`).
    pub const fn as_str(&self) -> &'static str {
        match self {
            ForceLaw::SpringDamper { .. } => "spring_damper",
            ForceLaw::Paper { .. } => "paper",
        }
    }
}

/// Configuration of the force feedback (`docs/controller.md` §3; TOML section `[feedback]`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct FeedbackConfig {
    /// The force law beyond the bubble wall (default a 200 N/m, 2 N s/m spring-damper).
    pub law: ForceLaw,
    /// The largest force rendered, N (default 3.3, the Phantom Omni's maximum). The device's
    /// own maximum also applies: the smaller of the two caps the force's norm.
    pub max_force: f64,
}

impl Default for FeedbackConfig {
    fn default() -> Self {
        FeedbackConfig {
            law: ForceLaw::default(),
            max_force: 3.3,
        }
    }
}

impl FeedbackConfig {
    /// A configuration from a law and a cap (N).
    pub const fn new(law: ForceLaw, max_force: f64) -> Self {
        FeedbackConfig { law, max_force }
    }

    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming its key relative to this section (for example
    /// `law.stiffness` or `max_force`).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        self.law.validate().map_err(|e| e.within("law"))?;
        tandem_hal::config::positive_at_most(
            "max_force",
            self.max_force,
            tandem_hal::config::bounds::HAPTIC_FORCE,
            "N",
            "a haptic device",
        )
    }
}

/// The force to render at the tip for the bubble wall, in `mo`, N (`docs/controller.md` §3).
///
/// `tip_position` and `tip_velocity` are the tip's in `mo` (m, m/s). Zero inside the bubble
/// (`D_V <= R_V`, with `D_V = |p_XY|` the distance from `mo`'s Z axis). Beyond the wall, with
/// `u = p_XY / D_V`, the force of `feedback.law` (see [`ForceLaw`]); it is horizontal (the wall
/// is a vertical cylinder).
///
/// The result's norm is capped at `min(feedback.max_force, device_max_force)` (direction kept).
/// It is never NaN: non-finite input (or input so large the force overflows), or a cap that
/// is not positive, gives zero. It renders in
/// `mo`, not rotated by `R_so` as the paper prints. No torque is rendered for the yaw boundary
/// (see the module documentation). Allocation-free.
pub fn boundary_force(
    feedback: &FeedbackConfig,
    mapping: &MappingConfig,
    tip_position: &Vector3<f64>,
    tip_velocity: &Vector3<f64>,
    device_max_force: f64,
) -> Vector3<f64> {
    let p_xy = Vector3::new(tip_position.x, tip_position.y, 0.0);
    let v_xy = Vector3::new(tip_velocity.x, tip_velocity.y, 0.0);
    let d_v = p_xy.norm();
    let r_v = mapping.bubble_radius;
    if !(d_v.is_finite() && v_xy.iter().all(|v| v.is_finite())) || d_v <= r_v || d_v <= 0.0 {
        return Vector3::zeros();
    }
    let u = p_xy / d_v;
    let force = match feedback.law {
        ForceLaw::SpringDamper { stiffness, damping } => {
            -stiffness * (d_v - r_v) * u - damping * v_xy
        }
        ForceLaw::Paper { gain, damping } => {
            let du_dt = (v_xy - u * u.dot(&v_xy)) / d_v;
            let k_s_u = Vector3::from(mapping.scale).component_mul(&u);
            -(1.0 - r_v / d_v) * gain * (k_s_u - damping * du_dt)
        }
    };
    // f64::min ignores a NaN operand, so a NaN device maximum leaves the configured cap.
    let cap = feedback.max_force.min(device_max_force);
    let norm = force.norm();
    if !(norm.is_finite() && cap > 0.0) {
        return Vector3::zeros();
    }
    if norm > cap {
        force * (cap / norm)
    } else {
        force
    }
}
