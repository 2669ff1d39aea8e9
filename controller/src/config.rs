//! The controller's whole configuration, as the `[controller]` section of a rig file.

use serde::{Deserialize, Serialize};
use tandem_hal::config::{InvalidConfig, in_range};

use crate::clik::ClikConfig;
use crate::feedback::FeedbackConfig;
use crate::kinematics::WholeBodyConfig;
use crate::mapping::MappingConfig;
use crate::supervisor::SupervisorConfig;
use crate::tracking::TrackingConfig;

/// Hz: the control rate's ceiling; the cycle's work takes tens of microseconds.
pub(crate) const MAX_RATE_HZ: f64 = 10_000.0;
/// Stylus-to-workspace scale `K_S`: 1 mm of stylus to 1 m of reach is beyond any use.
pub(crate) const MAX_MAPPING_SCALE: f64 = 1000.0;
/// m: the bubble's radius `R_V` (a desk device's whole workspace is well below it).
pub(crate) const MAX_BUBBLE_RADIUS: f64 = 2.0;
/// A pseudoinverse's threshold or damping: a Jacobian's singular values are arm lengths (m per
/// rad) and ones, so above 10 every direction is removed or swamped.
pub(crate) const MAX_SINGULAR_VALUE: f64 = 10.0;
/// s: a link's watchdog (a link silent this long is gone).
pub(crate) const MAX_WATCHDOG: f64 = 10.0;

/// Every parameter of the controller. Each section has the defaults of `docs/controller.md` (the
/// paper gives none; the table in `docs/controller.md` §2 says why each value was chosen).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct ControllerConfig {
    /// Control rate (Hz): the rate of [`crate::teleop::Teleop::step`] and of the runtime.
    pub rate_hz: f64,
    /// The workspace mapping (paper Eqs. 1-6).
    pub mapping: MappingConfig,
    /// Force feedback at the bubble's boundary.
    pub feedback: FeedbackConfig,
    /// The whole body: arm mount on the base and tool on the flange.
    pub body: WholeBodyConfig,
    /// The closed-loop inverse kinematics (paper Eq. 7).
    pub clik: ClikConfig,
    /// The drone's tracking of the camera target.
    pub tracking: TrackingConfig,
    /// Watchdogs, output caps and stop behaviour.
    pub supervisor: SupervisorConfig,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig {
            rate_hz: 1000.0,
            mapping: MappingConfig::default(),
            feedback: FeedbackConfig::default(),
            body: WholeBodyConfig::default(),
            clik: ClikConfig::default(),
            tracking: TrackingConfig::default(),
            supervisor: SupervisorConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// Validates every section; the error's key is the dotted path inside this struct, such as
    /// `mapping.bubble_radius`.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        in_range("rate_hz", self.rate_hz, 1.0, MAX_RATE_HZ)?;
        self.mapping.validate().map_err(|e| e.within("mapping"))?;
        self.feedback.validate().map_err(|e| e.within("feedback"))?;
        self.body.validate().map_err(|e| e.within("body"))?;
        self.clik.validate().map_err(|e| e.within("clik"))?;
        self.tracking.validate().map_err(|e| e.within("tracking"))?;
        self.supervisor
            .validate()
            .map_err(|e| e.within("supervisor"))
    }

    /// The control period (s).
    pub fn period(&self) -> f64 {
        1.0 / self.rate_hz
    }
}
