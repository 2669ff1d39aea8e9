//! `tandem kin`: forward kinematics, Jacobian and one CLIK velocity solution for joint values
//! given on the command line, as JSON, so an integrator can check a robot's calibration against
//! the KRC's display or a measurement.
//!
//! Joint vectors are either the whole body `x, y, theta, q1..q7` (m, m, rad, rad...; the TCP in
//! the world frame `s` with the base at `(x, y, theta)`) or, in arm-only mode, `q1..q7` (the TCP
//! in the arm's base frame). The mount and tool transforms come from the rig configuration and
//! can be overridden.

use serde::Serialize;
use tandem_controller::TransformConfig;
use tandem_controller::clik::{Clik, ClikConfig, ClikLimits, Pseudoinverse};
use tandem_controller::kinematics::{WHOLE_BODY_DOF, WholeBody, WholeBodyConfig};
use tandem_controller::supervisor::OutputLimits;
use tandem_hal::BaseLimits;

/// Which joints the vector holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Chain {
    /// `x, y, theta, q1..q7`: 10 DoF, TCP in the world frame.
    WholeBody,
    /// `q1..q7`: TCP in the arm's base frame.
    ArmOnly,
}

impl Chain {
    /// The number of joint values expected.
    pub const fn dof(self) -> usize {
        match self {
            Chain::WholeBody => WHOLE_BODY_DOF,
            Chain::ArmOnly => 7,
        }
    }

    /// The frame the results are expressed in.
    pub const fn frame(self) -> &'static str {
        match self {
            Chain::WholeBody => "world (s)",
            Chain::ArmOnly => "arm base",
        }
    }
}

/// Bad `tandem kin` input, naming the flag.
#[derive(Debug, thiserror::Error)]
pub enum KinError {
    /// A list flag did not hold the expected count of numbers.
    #[error("`--{flag}` takes {expected} comma-separated numbers ({what}), got {got}")]
    Count {
        /// The flag.
        flag: &'static str,
        /// How many values it needs.
        expected: usize,
        /// How many were given.
        got: usize,
        /// What the values are.
        what: &'static str,
    },
    /// A value is not a finite number.
    #[error("`--{flag}`: `{value}` is not a finite number")]
    Number {
        /// The flag.
        flag: &'static str,
        /// The text given.
        value: String,
    },
}

/// Parses `a,b,c` into exactly `expected` finite numbers.
pub fn parse_list(
    flag: &'static str,
    text: &str,
    expected: usize,
    what: &'static str,
) -> Result<Vec<f64>, KinError> {
    let values = text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| match s.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(KinError::Number {
                flag,
                value: s.to_string(),
            }),
        })
        .collect::<Result<Vec<_>, _>>()?;
    if values.len() != expected {
        return Err(KinError::Count {
            flag,
            expected,
            got: values.len(),
            what,
        });
    }
    Ok(values)
}

/// A transform from `x,y,z,roll,pitch,yaw` (m, rad).
pub fn parse_transform(flag: &'static str, text: &str) -> Result<TransformConfig, KinError> {
    let v = parse_list(flag, text, 6, "x, y, z in m and roll, pitch, yaw in rad")?;
    match v.as_slice() {
        [x, y, z, roll, pitch, yaw] => {
            Ok(TransformConfig::new([*x, *y, *z], [*roll, *pitch, *yaw]))
        }
        _ => Err(KinError::Count {
            flag,
            expected: 6,
            got: v.len(),
            what: "x, y, z, roll, pitch, yaw",
        }),
    }
}

/// The whole request.
#[derive(Clone, Debug)]
pub struct KinRequest {
    /// Which joints `q` holds.
    pub chain: Chain,
    /// The joint values (m and rad).
    pub q: Vec<f64>,
    /// Mount and tool.
    pub body: WholeBodyConfig,
}

/// A pose as printed: position (m) and rotation matrix rows.
#[derive(Clone, Debug, Serialize)]
pub struct PoseReport {
    /// TCP position (m).
    pub position: [f64; 3],
    /// Rotation matrix of the TCP frame, row-major (`rotation[r][c]`).
    pub rotation: [[f64; 3]; 3],
    /// The same rotation as roll, pitch, yaw (rad, `R = Rz Ry Rx`).
    pub rpy: [f64; 3],
}

/// `tandem kin fk` output.
#[derive(Clone, Debug, Serialize)]
pub struct FkReport {
    /// Which chain.
    pub chain: Chain,
    /// Frame of the results.
    pub frame: &'static str,
    /// The joints as given.
    pub q: Vec<f64>,
    /// The mount transform used (whole body only).
    pub mount: Option<TransformConfig>,
    /// The tool transform used.
    pub tool: TransformConfig,
    /// The TCP.
    pub tcp: PoseReport,
}

/// `tandem kin jac` output.
#[derive(Clone, Debug, Serialize)]
pub struct JacobianReport {
    /// Forward kinematics at the same joints.
    #[serde(flatten)]
    pub fk: FkReport,
    /// The 6xN geometric Jacobian at the TCP, linear rows first, row-major.
    pub jacobian: Vec<Vec<f64>>,
}

/// `tandem kin ik` output.
#[derive(Clone, Debug, Serialize)]
pub struct IkReport {
    /// Forward kinematics at the same joints.
    #[serde(flatten)]
    pub fk: FkReport,
    /// The requested TCP twist `[vx, vy, vz, wx, wy, wz]` (m/s, rad/s) in the results' frame.
    pub twist: [f64; 6],
    /// One joint-velocity solution (m/s and rad/s per joint), within the joint velocity limits.
    pub qdot: Vec<f64>,
    /// Factor applied to keep within the velocity limits (1: none).
    pub velocity_scale: f64,
    /// Rank of the Jacobian after the pseudo-inverse's treatment of small singular values.
    pub rank: usize,
    /// Smallest singular value kept.
    pub smallest_singular_value: f64,
    /// The pseudo-inverse used.
    pub pseudoinverse: Pseudoinverse,
}

fn pose_report(iso: &nalgebra::Isometry3<f64>) -> PoseReport {
    let r = iso.rotation.to_rotation_matrix();
    let m = r.matrix();
    let (roll, pitch, yaw) = iso.rotation.euler_angles();
    let t = iso.translation.vector;
    PoseReport {
        position: [t.x, t.y, t.z],
        rotation: [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
        ],
        rpy: [roll, pitch, yaw],
    }
}

/// The first `N` values of `q` (already checked to hold exactly the chain's count).
fn joints<const N: usize>(q: &[f64]) -> [f64; N] {
    let mut out = [0.0; N];
    for (o, v) in out.iter_mut().zip(q) {
        *o = *v;
    }
    out
}

impl KinRequest {
    fn body(&self) -> WholeBody {
        WholeBody::from_config(&self.body)
    }

    /// Forward kinematics.
    pub fn fk(&self) -> FkReport {
        let body = self.body();
        let tcp = match self.chain {
            Chain::WholeBody => body.tcp(&joints::<WHOLE_BODY_DOF>(&self.q)),
            Chain::ArmOnly => body.arm_tcp(&joints::<7>(&self.q)),
        };
        FkReport {
            chain: self.chain,
            frame: self.chain.frame(),
            q: self.q.clone(),
            mount: (self.chain == Chain::WholeBody).then_some(self.body.mount),
            tool: self.body.tool,
            tcp: pose_report(&tcp),
        }
    }

    /// The Jacobian.
    pub fn jacobian(&self) -> JacobianReport {
        let body = self.body();
        let rows: Vec<Vec<f64>> = match self.chain {
            Chain::WholeBody => {
                let (_, j) = body.jacobian(&joints::<WHOLE_BODY_DOF>(&self.q));
                j.row_iter().map(|r| r.iter().copied().collect()).collect()
            }
            Chain::ArmOnly => {
                let (_, j) = body.arm_jacobian(&joints::<7>(&self.q));
                j.row_iter().map(|r| r.iter().copied().collect()).collect()
            }
        };
        JacobianReport {
            fk: self.fk(),
            jacobian: rows,
        }
    }

    /// One CLIK joint-velocity solution for `twist`, within the LWR 4+ joint velocity limits and
    /// the default base caps.
    pub fn ik(&self, twist: [f64; 6], pseudoinverse: Pseudoinverse) -> IkReport {
        let mut clik_config = ClikConfig::default();
        clik_config.pseudoinverse = pseudoinverse;
        // The base caps the controller applies by default; the device adds none here.
        let caps = OutputLimits::default();
        let limits = ClikLimits::lwr4(BaseLimits {
            max_linear_speed: caps.base_linear_speed,
            max_angular_speed: caps.base_angular_speed,
            max_linear_acceleration: caps.base_linear_acceleration,
            max_angular_acceleration: caps.base_angular_acceleration,
        });
        let clik = Clik::new(clik_config, self.body(), limits);
        let t = nalgebra::Vector6::from_row_slice(&twist);
        let (qdot, scale, rank, sv): (Vec<f64>, f64, usize, f64) = match self.chain {
            Chain::WholeBody => {
                let s = clik.solve_velocity(&joints::<WHOLE_BODY_DOF>(&self.q), &t);
                (
                    s.qdot.to_vec(),
                    s.velocity_scale,
                    s.rank,
                    s.smallest_singular_value,
                )
            }
            Chain::ArmOnly => {
                let (qdot, rank, sv, scale) = clik.solve_arm_velocity(&joints::<7>(&self.q), &t);
                (qdot.to_vec(), scale, rank, sv)
            }
        };
        IkReport {
            fk: self.fk(),
            twist,
            qdot,
            velocity_scale: scale,
            rank,
            smallest_singular_value: sv,
            pseudoinverse,
        }
    }
}
