//! Whole-body kinematics of the mobile manipulator (`docs/controller.md` §4): a holonomic base
//! `(x, y, theta)`, a fixed mount, the KUKA LWR 4+ (7 joints, standard Denavit-Hartenberg) and
//! a tool, 10 degrees of freedom in all.
//!
//! Frames (`docs/controller.md` §1): `s` the world, `b` the base (on the floor, Z up), `0` the arm base,
//! `7` the arm flange, `r` the TCP. The joint vector of the whole body is
//! `q = [x, y, theta, q1, .., q7]` (m, m, rad, rad ..); `x`, `y`, `theta` are the pose of `b` in
//! `s`.
//!
//! Forward kinematics and Jacobians work on rotation matrices and fixed-size nalgebra types
//! internally, so a call never allocates; results are handed out as [`Isometry3`] and
//! [`SMatrix`].
//!
//! Omni-wheel kinematics (wheel speeds from the base twist and odometry back) are shared with
//! the base drivers and live in [`tandem_hal::wheels`]; they are re-exported here.

use nalgebra::{Isometry3, Matrix3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use tandem_hal::Twist2;
use tandem_hal::config::InvalidConfig;

use crate::transform::TransformConfig;

/// Omni-wheel kinematics of the base, shared with the base drivers (`docs/controller.md` §4, "Wheel
/// kinematics"): `r * phi_dot_i = d_i . (v + w x p_i)` in the base frame `b`, odometry by the
/// pseudo-inverse. BMM1's layout is not published; the default is three wheels at 120 degrees,
/// [`WheelLayout::three_wheel`].
pub use tandem_hal::wheels::{Wheel, WheelLayout};

/// Joints of the arm (the KUKA LWR 4+: A1, A2, E1, A3, A4, A5, A6).
pub const ARM_DOF: usize = 7;
/// Degrees of freedom of the holonomic base: `x`, `y` (m) and `theta` (rad) in the world `s`.
pub const BASE_DOF: usize = 3;
/// Degrees of freedom of the whole body, `BASE_DOF + ARM_DOF`.
pub const WHOLE_BODY_DOF: usize = BASE_DOF + ARM_DOF;

/// Standard Denavit-Hartenberg parameters of a 7-joint arm: link `i` is
/// `T_i^{i-1} = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)` with `theta_i` the joint angle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DhParameters {
    /// Offsets along the previous Z axis, m.
    pub d: [f64; ARM_DOF],
    /// Link lengths along the new X axis, m.
    pub a: [f64; ARM_DOF],
    /// Twists about the new X axis, rad.
    pub alpha: [f64; ARM_DOF],
}

/// The KUKA LWR 4+ (`docs/controller.md` §4): `d = (0.3105, 0, 0.40, 0, 0.39, 0, 0.078)` m, `a = 0`,
/// `alpha = (pi/2, -pi/2, -pi/2, pi/2, pi/2, -pi/2, 0)`. At the zero configuration the arm
/// stands straight up and the flange is 1.1785 m above the arm base.
pub const LWR4_DH: DhParameters = {
    use core::f64::consts::FRAC_PI_2;
    DhParameters {
        d: [0.3105, 0.0, 0.40, 0.0, 0.39, 0.0, 0.078],
        a: [0.0; ARM_DOF],
        alpha: [
            FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, 0.0,
        ],
    }
};

/// One link's constants, with the cosine and sine of `alpha` computed once.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Link {
    d: f64,
    a: f64,
    cos_alpha: f64,
    sin_alpha: f64,
}

/// A pose as a rotation matrix and a translation, the form the kinematics compute in (cheaper
/// to compose than quaternions, and the columns are the axes the Jacobian needs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Frame {
    pub(crate) rotation: Matrix3<f64>,
    pub(crate) translation: Vector3<f64>,
}

impl Frame {
    const IDENTITY: Frame = Frame {
        rotation: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        translation: Vector3::new(0.0, 0.0, 0.0),
    };

    fn from_isometry(iso: &Isometry3<f64>) -> Frame {
        Frame {
            rotation: iso.rotation.to_rotation_matrix().into_inner(),
            translation: iso.translation.vector,
        }
    }

    pub(crate) fn to_isometry(self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.translation),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(self.rotation)),
        )
    }

    /// `self * other`.
    fn then(&self, other: &Frame) -> Frame {
        Frame {
            rotation: self.rotation * other.rotation,
            translation: self.translation + self.rotation * other.translation,
        }
    }

    /// `self * T_i(theta)` for one DH link.
    fn then_link(&self, link: &Link, theta: f64) -> Frame {
        let (st, ct) = theta.sin_cos();
        let (ca, sa) = (link.cos_alpha, link.sin_alpha);
        // Rz(theta) Rx(alpha) written out, and Rz(theta) (a, 0, d).
        let local = Matrix3::new(ct, -st * ca, st * sa, st, ct * ca, -ct * sa, 0.0, sa, ca);
        Frame {
            rotation: self.rotation * local,
            translation: self.translation
                + self.rotation * Vector3::new(link.a * ct, link.a * st, link.d),
        }
    }
}

/// Forward kinematics and the geometric Jacobian of a 7-joint arm with standard DH parameters.
/// Every pose is in the arm base frame `0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmKinematics {
    dh: DhParameters,
    links: [Link; ARM_DOF],
}

impl ArmKinematics {
    /// The kinematics of an arm with these DH parameters (m, rad).
    pub fn new(dh: DhParameters) -> Self {
        let mut links = [Link {
            d: 0.0,
            a: 0.0,
            cos_alpha: 1.0,
            sin_alpha: 0.0,
        }; ARM_DOF];
        for (link, ((&d, &a), &alpha)) in
            links.iter_mut().zip(dh.d.iter().zip(&dh.a).zip(&dh.alpha))
        {
            let (sin_alpha, cos_alpha) = alpha.sin_cos();
            *link = Link {
                d,
                a,
                cos_alpha,
                sin_alpha,
            };
        }
        ArmKinematics { dh, links }
    }

    /// The KUKA LWR 4+ ([`LWR4_DH`]).
    pub fn lwr4() -> Self {
        ArmKinematics::new(LWR4_DH)
    }

    /// The DH parameters (m, rad).
    pub fn dh(&self) -> &DhParameters {
        &self.dh
    }

    /// The frames `0..=7` as rotation matrices (frame 0 is the identity).
    fn chain(&self, q: &[f64; ARM_DOF]) -> [Frame; ARM_DOF + 1] {
        let mut frames = [Frame::IDENTITY; ARM_DOF + 1];
        let mut current = Frame::IDENTITY;
        for (slot, (link, &theta)) in frames.iter_mut().skip(1).zip(self.links.iter().zip(q)) {
            current = current.then_link(link, theta);
            *slot = current;
        }
        frames
    }

    /// The flange pose `T_7^0` at joint angles `q` (rad), in the arm base frame.
    pub fn forward(&self, q: &[f64; ARM_DOF]) -> Isometry3<f64> {
        self.forward_frame(q).to_isometry()
    }

    pub(crate) fn forward_frame(&self, q: &[f64; ARM_DOF]) -> Frame {
        self.links
            .iter()
            .zip(q)
            .fold(Frame::IDENTITY, |f, (link, &theta)| {
                f.then_link(link, theta)
            })
    }

    /// The poses of frames `0` (the arm base, identity) to `7` (the flange) at joint angles `q`
    /// (rad), in the arm base frame; joint `i` (1-based) turns about the Z axis of frame `i-1`.
    pub fn frames(&self, q: &[f64; ARM_DOF]) -> [Isometry3<f64>; ARM_DOF + 1] {
        let mut out = [Isometry3::identity(); ARM_DOF + 1];
        for (slot, frame) in out.iter_mut().zip(self.chain(q)) {
            *slot = frame.to_isometry();
        }
        out
    }

    /// The TCP pose `T_7^0 * tool` and the geometric Jacobian at the TCP point, both in the arm
    /// base frame; `tool` is the TCP in the flange frame. Rows are `[v (m/s); w (rad/s)]` per
    /// joint rate (rad/s): column `i` is `[z_{i-1} x (p - p_{i-1}); z_{i-1}]`.
    pub fn jacobian(
        &self,
        q: &[f64; ARM_DOF],
        tool: &Isometry3<f64>,
    ) -> (Isometry3<f64>, SMatrix<f64, 6, ARM_DOF>) {
        let (tcp, jac) = self.jacobian_frame(q, &Frame::from_isometry(tool));
        (tcp.to_isometry(), jac)
    }

    pub(crate) fn jacobian_frame(
        &self,
        q: &[f64; ARM_DOF],
        tool: &Frame,
    ) -> (Frame, SMatrix<f64, 6, ARM_DOF>) {
        let frames = self.chain(q);
        let flange = frames.last().copied().unwrap_or(Frame::IDENTITY);
        let tcp = flange.then(tool);
        let mut jac = SMatrix::<f64, 6, ARM_DOF>::zeros();
        for (mut column, frame) in jac.column_iter_mut().zip(&frames) {
            let z = frame.rotation.column(2).into_owned();
            let linear = z.cross(&(tcp.translation - frame.translation));
            for (slot, value) in column.iter_mut().zip(linear.iter().chain(z.iter())) {
                *slot = *value;
            }
        }
        (tcp, jac)
    }
}

/// The configuration of the whole body: where the arm sits on the base and where the TCP sits
/// on the flange.
///
/// In TOML (section `[kinematics]` or wherever the caller puts it):
/// `mount = { translation = [0.0, 0.0, 0.55] }`, `tool = { translation = [0.0, 0.0, 0.1] }`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct WholeBodyConfig {
    /// The arm base frame `0` in the base frame `b` (m, rad). The default, 0.55 m straight up,
    /// is a placeholder: BMM1's mount is not published, so measure your robot.
    pub mount: TransformConfig,
    /// The TCP `r` in the flange frame `7` (m, rad); the identity by default (TCP at the
    /// flange).
    pub tool: TransformConfig,
}

impl Default for WholeBodyConfig {
    fn default() -> Self {
        WholeBodyConfig {
            mount: TransformConfig::new([0.0, 0.0, 0.55], [0.0; 3]),
            tool: TransformConfig::IDENTITY,
        }
    }
}

impl WholeBodyConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// [`InvalidConfig`] with the key relative to this struct, e.g. `mount.translation`.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        self.mount.validate().map_err(|e| e.within("mount"))?;
        self.tool.validate().map_err(|e| e.within("tool"))
    }
}

/// The whole body: base `(x, y, theta)` on the floor, the mount, the arm and the tool.
///
/// `q = [x, y, theta, q1..q7]`: the base pose in the world `s` (m, m, rad) and the arm joints
/// (rad). The base frame in the world is `Trans(x, y, 0) Rz(theta)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WholeBody {
    arm: ArmKinematics,
    mount: Isometry3<f64>,
    tool: Isometry3<f64>,
    mount_frame: Frame,
    tool_frame: Frame,
}

impl WholeBody {
    /// A whole body from the arm, the mount `T_0^b` (arm base in base frame) and the tool
    /// `T_r^7` (TCP in flange frame).
    pub fn new(arm: ArmKinematics, mount: Isometry3<f64>, tool: Isometry3<f64>) -> Self {
        WholeBody {
            arm,
            mount,
            tool,
            mount_frame: Frame::from_isometry(&mount),
            tool_frame: Frame::from_isometry(&tool),
        }
    }

    /// The LWR 4+ on the base, with the mount and tool of `config` (validate it first).
    pub fn from_config(config: &WholeBodyConfig) -> Self {
        WholeBody::new(
            ArmKinematics::lwr4(),
            config.mount.to_isometry(),
            config.tool.to_isometry(),
        )
    }

    /// The arm's kinematics.
    pub fn arm(&self) -> &ArmKinematics {
        &self.arm
    }

    /// The arm base `0` in the base frame `b` (m).
    pub fn mount(&self) -> &Isometry3<f64> {
        &self.mount
    }

    /// The TCP `r` in the flange frame `7` (m).
    pub fn tool(&self) -> &Isometry3<f64> {
        &self.tool
    }

    /// The base frame `b` in the world: `Trans(x, y, 0) Rz(theta)`.
    fn base_frame(base: &[f64; BASE_DOF]) -> Frame {
        let [x, y, theta] = *base;
        let (s, c) = theta.sin_cos();
        Frame {
            rotation: Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0),
            translation: Vector3::new(x, y, 0.0),
        }
    }

    pub(crate) fn tcp_frame(&self, q: &[f64; WHOLE_BODY_DOF]) -> Frame {
        let (base, arm) = split(q);
        Self::base_frame(&base)
            .then(&self.mount_frame)
            .then(&self.arm.forward_frame(&arm))
            .then(&self.tool_frame)
    }

    /// The TCP pose `T_r^s` in the world at `q = [x, y, theta, q1..q7]`.
    pub fn tcp(&self, q: &[f64; WHOLE_BODY_DOF]) -> Isometry3<f64> {
        self.tcp_frame(q).to_isometry()
    }

    /// The TCP pose in the world and the geometric Jacobian of the whole body at the TCP point,
    /// in the world frame `s`, rows `[v (m/s); w (rad/s)]`, columns per `q_dot` component
    /// (m/s, m/s, rad/s, then rad/s per arm joint).
    ///
    /// Columns: `x` is `(1, 0, 0 | 0)`, `y` is `(0, 1, 0 | 0)`, `theta` is
    /// `(z x (p - p_b) | z)` with `z` the world vertical and `p_b = (x, y, 0)`, then the arm's
    /// columns rotated into the world.
    pub fn jacobian(
        &self,
        q: &[f64; WHOLE_BODY_DOF],
    ) -> (Isometry3<f64>, SMatrix<f64, 6, WHOLE_BODY_DOF>) {
        let (tcp, jac) = self.jacobian_frame(q);
        (tcp.to_isometry(), jac)
    }

    pub(crate) fn jacobian_frame(
        &self,
        q: &[f64; WHOLE_BODY_DOF],
    ) -> (Frame, SMatrix<f64, 6, WHOLE_BODY_DOF>) {
        let (base, arm) = split(q);
        let arm_base = Self::base_frame(&base).then(&self.mount_frame);
        let (tcp_in_arm, arm_jac) = self.arm.jacobian_frame(&arm, &self.tool_frame);
        let tcp = arm_base.then(&tcp_in_arm);
        let r = arm_base.rotation;
        let mut jac = SMatrix::<f64, 6, WHOLE_BODY_DOF>::zeros();
        // Planar translation of the base moves the TCP one to one and does not rotate it.
        let [x, y, _] = base;
        let d = tcp.translation - Vector3::new(x, y, 0.0);
        let base_columns = SMatrix::<f64, 6, BASE_DOF>::new(
            1.0, 0.0, -d.y, //
            0.0, 1.0, d.x, //
            0.0, 0.0, 0.0, //
            0.0, 0.0, 0.0, //
            0.0, 0.0, 0.0, //
            0.0, 0.0, 1.0,
        );
        jac.fixed_view_mut::<6, BASE_DOF>(0, 0)
            .copy_from(&base_columns);
        // The arm's Jacobian is in frame 0; both blocks rotate into the world with R_0^s.
        jac.fixed_view_mut::<3, ARM_DOF>(0, BASE_DOF)
            .copy_from(&(r * arm_jac.fixed_view::<3, ARM_DOF>(0, 0)));
        jac.fixed_view_mut::<3, ARM_DOF>(3, BASE_DOF)
            .copy_from(&(r * arm_jac.fixed_view::<3, ARM_DOF>(3, 0)));
        (tcp, jac)
    }

    /// The TCP pose in the arm base frame `0` (tool included) at arm joints `q_arm` (rad), for
    /// an arm-only mode with the base standing still.
    pub fn arm_tcp(&self, q_arm: &[f64; ARM_DOF]) -> Isometry3<f64> {
        self.arm
            .forward_frame(q_arm)
            .then(&self.tool_frame)
            .to_isometry()
    }

    /// The TCP pose and the arm's geometric Jacobian at the TCP point, both in the arm base
    /// frame `0` (rows `[v (m/s); w (rad/s)]`), for an arm-only mode.
    pub fn arm_jacobian(
        &self,
        q_arm: &[f64; ARM_DOF],
    ) -> (Isometry3<f64>, SMatrix<f64, 6, ARM_DOF>) {
        let (tcp, jac) = self.arm.jacobian_frame(q_arm, &self.tool_frame);
        (tcp.to_isometry(), jac)
    }

    pub(crate) fn arm_jacobian_frame(
        &self,
        q_arm: &[f64; ARM_DOF],
    ) -> (Frame, SMatrix<f64, 6, ARM_DOF>) {
        self.arm.jacobian_frame(q_arm, &self.tool_frame)
    }
}

/// Splits a whole-body `q` into the base pose `[x, y, theta]` (m, m, rad, world `s`) and the
/// arm joints (rad). Works the same on rates.
pub fn split(q: &[f64; WHOLE_BODY_DOF]) -> ([f64; BASE_DOF], [f64; ARM_DOF]) {
    let [x, y, theta, q1, q2, q3, q4, q5, q6, q7] = *q;
    ([x, y, theta], [q1, q2, q3, q4, q5, q6, q7])
}

/// Joins the base pose `[x, y, theta]` (m, m, rad, world `s`) and the arm joints (rad) into a
/// whole-body `q`. Works the same on rates.
pub fn join(base: [f64; BASE_DOF], arm: [f64; ARM_DOF]) -> [f64; WHOLE_BODY_DOF] {
    let [x, y, theta] = base;
    let [q1, q2, q3, q4, q5, q6, q7] = arm;
    [x, y, theta, q1, q2, q3, q4, q5, q6, q7]
}

/// The base twist in its own frame `b` (what [`tandem_hal::OmniBase`] takes) from the world
/// rates `[x_dot, y_dot, theta_dot]` (m/s, m/s, rad/s) at heading `theta` (rad):
/// `v_b = Rz(theta)^T (x_dot, y_dot)`, `wz = theta_dot`.
pub fn base_twist(theta: f64, base_rates: &[f64; BASE_DOF]) -> Twist2 {
    let [xd, yd, wz] = *base_rates;
    let (s, c) = theta.sin_cos();
    Twist2::new(c * xd + s * yd, -s * xd + c * yd, wz)
}
