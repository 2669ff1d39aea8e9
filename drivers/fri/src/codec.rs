//! The FRI 1.x datagrams (`docs/protocols/fri.md` §1): pure, little-endian, no allocation.
//!
//! Two fixed-size datagrams travel over UDP (`docs/protocols/fri.md` §1.6): the KRC sends a [`MsrData`]
//! (measurement, [`MSR_SIZE`] = 916 bytes, id [`MSR_DATAGRAM_ID`] = 0x2006) every cycle and the
//! remote answers each with one [`CmdData`] (command, [`CMD_SIZE`] = 376 bytes, id
//! [`CMD_DATAGRAM_ID`] = 0x1005). Every field is little-endian, floats are IEEE-754 single
//! precision and there is no implicit padding (`docs/protocols/fri.md` §1.2), so the codec reads and writes
//! the fields in table order.
//!
//! [`MsrData::decode`] and [`CmdData::decode`] refuse a datagram of the wrong length, the wrong
//! id or a header whose packet size disagrees with its length ([`FriDecodeError`]); they never
//! refuse an enum value (each enum has an `Unknown` variant). Encoding cannot fail: the output
//! is a fixed-size array and the header is written as given ([`Header::msr`] and
//! [`Header::cmd`] fill the right size and id).
//!
//! Sequence counters are `u16` and wrap after 65535 to 0 (`docs/protocols/fri.md` §1.2). The codec only
//! carries them: incrementing (`wrapping_add(1)`) and comparing them modulo 2^16 is the
//! caller's job.
//!
//! Frames: Cartesian poses are 3x4 row-major homogeneous frames without the last row
//! (`[r11 r12 r13 px r21 r22 r23 py r31 r32 r33 pz]`, metres) in the base and tool frames set by
//! KRL `$stiffness.base/.tool`; Cartesian force/torque vectors are in the task frame
//! (`$STIFFNESS.TASKFRAME`) in the order `[Fx Fy Fz Tz Ty Tx]` (`docs/protocols/fri.md` §1.5).

use serde::{Serialize, Serializer, ser::SerializeStruct};

/// Number of joints of the LWR, the length of every joint vector (`docs/protocols/fri.md` §1.3, `LBR_MNJ`).
pub const LBR_MNJ: usize = 7;
/// Length of each KRL exchange array (`docs/protocols/fri.md` §1.3, `FRI_USER_SIZE`).
pub const FRI_USER_SIZE: usize = 16;
/// Datagram id of the measurement datagram, KRC to remote (`docs/protocols/fri.md` §1.3).
pub const MSR_DATAGRAM_ID: u16 = 0x2006;
/// Datagram id of the command datagram, remote to KRC (`docs/protocols/fri.md` §1.3).
pub const CMD_DATAGRAM_ID: u16 = 0x1005;
/// Size of the measurement datagram, bytes (`docs/protocols/fri.md` §1.3, `FRI_MSR_DATA_SIZE`).
pub const MSR_SIZE: usize = 916;
/// Size of the command datagram, bytes (`docs/protocols/fri.md` §1.3, `FRI_CMD_DATA_SIZE`).
pub const CMD_SIZE: usize = 376;
/// The remote's default UDP port (`docs/protocols/fri.md` §1.3 and §2.1; the KRC is configured with the real
/// one, so this is a default, not a law).
pub const DEFAULT_PORT: u16 = 49938;

// Both sizes fit the u16 `packetSize` field of the header.
const MSR_SIZE_U16: u16 = 916;
const CMD_SIZE_U16: u16 = 376;
const _: () = assert!(MSR_SIZE_U16 as usize == MSR_SIZE && CMD_SIZE_U16 as usize == CMD_SIZE);

// ---------------------------------------------------------------------------------------------
// Header and KRL data
// ---------------------------------------------------------------------------------------------

/// The datagram header, 8 bytes at offset 0 of both datagrams (`docs/protocols/fri.md` §1.5 `tFriHeader`).
///
/// The counters wrap after 65535 to 0; the codec neither increments nor checks them.
/// `Default` is all zeros (not a valid header: use [`Header::msr`] or [`Header::cmd`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
pub struct Header {
    /// The sender's sequence counter, +1 (wrapping) every datagram.
    pub send_seq: u16,
    /// The `send_seq` of the last datagram received from the peer (the remote mirrors the
    /// KRC's counter here, `docs/protocols/fri.md` §2.2).
    pub refl_seq: u16,
    /// The datagram's size, bytes (916 for MSR, 376 for CMD).
    pub packet_size: u16,
    /// The datagram id ([`MSR_DATAGRAM_ID`] or [`CMD_DATAGRAM_ID`]).
    pub datagram_id: u16,
}

impl Header {
    /// A measurement header: the given counters, size [`MSR_SIZE`], id [`MSR_DATAGRAM_ID`].
    pub const fn msr(send_seq: u16, refl_seq: u16) -> Header {
        Header {
            send_seq,
            refl_seq,
            packet_size: MSR_SIZE_U16,
            datagram_id: MSR_DATAGRAM_ID,
        }
    }

    /// A command header: the given counters, size [`CMD_SIZE`], id [`CMD_DATAGRAM_ID`].
    pub const fn cmd(send_seq: u16, refl_seq: u16) -> Header {
        Header {
            send_seq,
            refl_seq,
            packet_size: CMD_SIZE_U16,
            datagram_id: CMD_DATAGRAM_ID,
        }
    }
}

/// The KRL exchange arrays, 132 bytes at offset 8 of both datagrams (`docs/protocols/fri.md` §1.5
/// `tFriKrlData`). In the measurement they are KRL's `$FRI_TO_REA/INT/BOOL`, in the command
/// `$FRI_FRM_REA/INT/BOOL`; KRL index = array index + 1. The 2-byte pad after `bools` is not
/// kept: it is written as 0 and ignored on decode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct KrlData {
    /// `realData`: 16 KRL reals, unitless (application-defined).
    pub real: [f32; FRI_USER_SIZE],
    /// `intData`: 16 KRL integers, unitless (application-defined).
    pub int: [i32; FRI_USER_SIZE],
    /// `boolData`: 16 KRL booleans, bit i = array index i (see [`KrlData::bool`]).
    pub bools: u16,
}

impl KrlData {
    /// KRL boolean `i` (0-based, bit `i` of `bools`); false for `i >= 16`.
    pub fn bool(&self, i: usize) -> bool {
        u32::try_from(i)
            .ok()
            .and_then(|bit| 1_u16.checked_shl(bit))
            .is_some_and(|mask| self.bools & mask != 0)
    }

    /// Sets (`on`) or clears KRL boolean `i` (0-based); does nothing for `i >= 16`.
    pub fn set_bool(&mut self, i: usize, on: bool) {
        let Some(mask) = u32::try_from(i).ok().and_then(|bit| 1_u16.checked_shl(bit)) else {
            return;
        };
        if on {
            self.bools |= mask;
        } else {
            self.bools &= !mask;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Enums
// ---------------------------------------------------------------------------------------------

/// The interface state `intf.state` (`docs/protocols/fri.md` §1.4 `FRI_STATE`), a `u16` on the wire.
/// `Unknown` holds every other value as sent, including `INVALID` (-1, sent as 0xFFFF); from
/// [`FriState::from_raw`] it never holds 0, 1 or 2.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FriState {
    /// 0: no active interface (KRC-internal).
    #[default]
    Off,
    /// 1: monitor mode: data flows, commands are not executed (the remote must mirror,
    /// `docs/protocols/fri.md` §2.3).
    Monitor,
    /// 2: command mode: the KRC executes the commands.
    Command,
    /// Any other value, as sent.
    Unknown(u16),
}

impl FriState {
    /// The state of a wire value.
    pub const fn from_raw(raw: u16) -> Self {
        match raw {
            0 => Self::Off,
            1 => Self::Monitor,
            2 => Self::Command,
            other => Self::Unknown(other),
        }
    }

    /// The wire value.
    pub const fn raw(self) -> u16 {
        match self {
            Self::Off => 0,
            Self::Monitor => 1,
            Self::Command => 2,
            Self::Unknown(other) => other,
        }
    }

    /// The snake_case name (`"off"`, `"monitor"`, `"command"`, `"unknown"`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Off => "off",
            Self::Monitor => "monitor",
            Self::Command => "command",
            Self::Unknown(_) => "unknown",
        }
    }
}

/// The link quality `intf.quality` as rated by the KRC over the last 100 datagrams
/// (`docs/protocols/fri.md` §1.4 `FRI_QUALITY`, 2.5), a `u16` on the wire. The levels are ordered
/// (`Unacceptable < Bad < Ok < Perfect`) but `Unknown` has no place in that order, so the enum
/// is not `PartialOrd`: compare with [`FriQuality::level`] or [`FriQuality::at_least`].
/// `Unknown` holds every other value as sent, including `INVALID` (-1, sent as 0xFFFF); from
/// [`FriQuality::from_raw`] it never holds 0 to 3.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FriQuality {
    /// 0: commanding not allowed.
    #[default]
    Unacceptable,
    /// 1: bad.
    Bad,
    /// 2: ok (KUKA's sample remote treats `>= Ok` as good).
    Ok,
    /// 3: perfect (KRL scripts commonly wait for it before `friStart`).
    Perfect,
    /// Any other value, as sent.
    Unknown(u16),
}

impl FriQuality {
    /// The quality of a wire value.
    pub const fn from_raw(raw: u16) -> Self {
        match raw {
            0 => Self::Unacceptable,
            1 => Self::Bad,
            2 => Self::Ok,
            3 => Self::Perfect,
            other => Self::Unknown(other),
        }
    }

    /// The wire value.
    pub const fn raw(self) -> u16 {
        match self {
            Self::Unacceptable => 0,
            Self::Bad => 1,
            Self::Ok => 2,
            Self::Perfect => 3,
            Self::Unknown(other) => other,
        }
    }

    /// The snake_case name (`"unacceptable"`, `"bad"`, `"ok"`, `"perfect"`, `"unknown"`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Unacceptable => "unacceptable",
            Self::Bad => "bad",
            Self::Ok => "ok",
            Self::Perfect => "perfect",
            Self::Unknown(_) => "unknown",
        }
    }

    /// The level, 0 (unacceptable) to 3 (perfect); `None` for `Unknown`.
    pub const fn level(self) -> Option<u8> {
        match self {
            Self::Unacceptable => Some(0),
            Self::Bad => Some(1),
            Self::Ok => Some(2),
            Self::Perfect => Some(3),
            Self::Unknown(_) => None,
        }
    }

    /// Whether this is a known level at or above `min`'s; false if either is `Unknown`.
    pub const fn at_least(self, min: FriQuality) -> bool {
        match (self.level(), min.level()) {
            (Some(level), Some(min)) => level >= min,
            _ => false,
        }
    }

    /// Whether the KRC allows commanding at this quality: `Bad`, `Ok` or `Perfect`
    /// (`docs/protocols/fri.md` §1.4, the header's comment). A driver wanting margin uses
    /// `at_least(FriQuality::Ok)` as KUKA's sample remote does.
    pub const fn allows_commanding(self) -> bool {
        self.at_least(Self::Bad)
    }
}

/// The active control strategy `robot.control` (`docs/protocols/fri.md` §1.4 `FRI_CTRL`), a `u16` on the
/// wire; KRL `$stiffness.strategy` is 10 times the value. `Unknown` holds every other value as
/// sent; from [`FriControl::from_raw`] it never holds 0 to 3.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FriControl {
    /// 0: another strategy.
    #[default]
    Other,
    /// 1: joint position control (only `jnt_pos` is used).
    Position,
    /// 2: Cartesian impedance (Cartesian pose, stiffness and damping, added TCP force/torque).
    CartesianImpedance,
    /// 3: joint impedance (joint positions, stiffness, damping, added joint torque).
    JointImpedance,
    /// Any other value, as sent.
    Unknown(u16),
}

impl FriControl {
    /// The strategy of a wire value.
    pub const fn from_raw(raw: u16) -> Self {
        match raw {
            0 => Self::Other,
            1 => Self::Position,
            2 => Self::CartesianImpedance,
            3 => Self::JointImpedance,
            other => Self::Unknown(other),
        }
    }

    /// The wire value.
    pub const fn raw(self) -> u16 {
        match self {
            Self::Other => 0,
            Self::Position => 1,
            Self::CartesianImpedance => 2,
            Self::JointImpedance => 3,
            Self::Unknown(other) => other,
        }
    }

    /// The snake_case name (`"other"`, `"position"`, `"cartesian_impedance"`,
    /// `"joint_impedance"`, `"unknown"`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Other => "other",
            Self::Position => "position",
            Self::CartesianImpedance => "cartesian_impedance",
            Self::JointImpedance => "joint_impedance",
            Self::Unknown(_) => "unknown",
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Command flags
// ---------------------------------------------------------------------------------------------

/// The command flags `cmd.cmdFlags` (`docs/protocols/fri.md` §1.4): which fields of [`RobotCommand`] the
/// KRC reads. The KRC refuses a change of flags in command mode, so set them in monitor mode.
/// Bits without a name (0x2 and 0x200 were velocity flags, never supported) are kept as sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct CmdFlags(pub u32);

/// Names of the flag bits, by bit number (`docs/protocols/fri.md` §1.4); `""` for bits without a name.
const FLAG_NAMES: [&str; 14] = [
    "jnt_pos",
    "",
    "jnt_trq",
    "",
    "jnt_stiff",
    "jnt_damp",
    "",
    "",
    "cart_pos",
    "",
    "tcp_ft",
    "",
    "cart_stiff",
    "cart_damp",
];

impl CmdFlags {
    /// 0x0001 `FRI_CMD_JNTPOS`: `jnt_pos` is valid.
    pub const JNT_POS: CmdFlags = CmdFlags(0x0001);
    /// 0x0004 `FRI_CMD_JNTTRQ`: `add_jnt_trq` is valid.
    pub const JNT_TRQ: CmdFlags = CmdFlags(0x0004);
    /// 0x0010 `FRI_CMD_JNTSTIFF`: `jnt_stiffness` is valid.
    pub const JNT_STIFF: CmdFlags = CmdFlags(0x0010);
    /// 0x0020 `FRI_CMD_JNTDAMP`: `jnt_damping` is valid.
    pub const JNT_DAMP: CmdFlags = CmdFlags(0x0020);
    /// 0x0100 `FRI_CMD_CARTPOS`: `cart_pos` is valid.
    pub const CART_POS: CmdFlags = CmdFlags(0x0100);
    /// 0x0400 `FRI_CMD_TCPFT`: `add_tcp_ft` is valid.
    pub const TCP_FT: CmdFlags = CmdFlags(0x0400);
    /// 0x1000 `FRI_CMD_CARTSTIFF`: `cart_stiffness` is valid.
    pub const CART_STIFF: CmdFlags = CmdFlags(0x1000);
    /// 0x2000 `FRI_CMD_CARTDAMP`: `cart_damping` is valid.
    pub const CART_DAMP: CmdFlags = CmdFlags(0x2000);
    /// The flags of joint position control (`docs/protocols/fri.md` §1.4, typical sets).
    pub const POSITION: CmdFlags = Self::JNT_POS;
    /// The flags of joint impedance control.
    pub const JOINT_IMPEDANCE: CmdFlags =
        CmdFlags(Self::JNT_POS.0 | Self::JNT_TRQ.0 | Self::JNT_STIFF.0 | Self::JNT_DAMP.0);
    /// The flags of Cartesian impedance control.
    pub const CARTESIAN_IMPEDANCE: CmdFlags =
        CmdFlags(Self::CART_POS.0 | Self::TCP_FT.0 | Self::CART_STIFF.0 | Self::CART_DAMP.0);

    /// The raw 32 bits.
    pub const fn bits(self) -> u32 {
        self.0
    }

    /// Whether every bit of `other` is set.
    pub const fn contains(self, other: CmdFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// These bits and those of `other`.
    #[must_use]
    pub const fn with(self, other: CmdFlags) -> CmdFlags {
        CmdFlags(self.0 | other.0)
    }

    /// The typical flag set of a control strategy: [`CmdFlags::POSITION`],
    /// [`CmdFlags::JOINT_IMPEDANCE`] or [`CmdFlags::CARTESIAN_IMPEDANCE`]; no flag for
    /// `Other` and `Unknown`.
    pub const fn for_control(control: FriControl) -> CmdFlags {
        match control {
            FriControl::Position => Self::POSITION,
            FriControl::JointImpedance => Self::JOINT_IMPEDANCE,
            FriControl::CartesianImpedance => Self::CARTESIAN_IMPEDANCE,
            FriControl::Other | FriControl::Unknown(_) => CmdFlags(0),
        }
    }

    /// The snake_case names of the set named bits, in bit order (`"jnt_pos"`, `"jnt_trq"`,
    /// `"jnt_stiff"`, `"jnt_damp"`, `"cart_pos"`, `"tcp_ft"`, `"cart_stiff"`, `"cart_damp"`).
    /// Bits without a name are left out (they stay in [`CmdFlags::bits`]).
    pub fn names(self) -> impl Iterator<Item = &'static str> {
        FLAG_NAMES
            .iter()
            .enumerate()
            .filter(move |&(bit, name)| !name.is_empty() && self.0 & (1_u32 << bit) != 0)
            .map(|(_, &name)| name)
    }
}

/// The set names, serialized as a sequence without collecting them.
struct FlagNames(CmdFlags);

impl Serialize for FlagNames {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_seq(self.0.names())
    }
}

/// As `{"bits": 4149, "set": ["jnt_pos", ...]}`.
impl Serialize for CmdFlags {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut s = serializer.serialize_struct("CmdFlags", 2)?;
        s.serialize_field("bits", &self.0)?;
        s.serialize_field("set", &FlagNames(*self))?;
        s.end()
    }
}

// ---------------------------------------------------------------------------------------------
// Measurement parts
// ---------------------------------------------------------------------------------------------

/// The link statistics, averaged by the KRC over the last 100 datagrams (`docs/protocols/fri.md` §1.5
/// `tFriIntfStatistics`, 20 bytes at offset 160 of the measurement).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct IntfStatistics {
    /// `answerRate`: fraction of datagrams answered, unitless (about 1 when healthy).
    pub answer_rate: f32,
    /// `latency`: seconds.
    pub latency: f32,
    /// `jitter`: seconds.
    pub jitter: f32,
    /// `missRate`: average fraction of missing answers, unitless.
    pub miss_rate: f32,
    /// `missCounter`: missing answers since the interface opened, count.
    pub miss_counter: u32,
}

/// The interface state (`docs/protocols/fri.md` §1.5 `tFriIntfState`, 40 bytes at offset 140 of the
/// measurement).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct IntfState {
    /// `timestamp`: the KRC's system time, seconds (an f32: it loses resolution over hours).
    pub timestamp: f32,
    /// `state`: monitor or command mode.
    pub state: FriState,
    /// `quality`: the link's rating.
    pub quality: FriQuality,
    /// `desiredMsrSampleTime`: configured period of the measurements, seconds.
    pub desired_msr_sample_time: f32,
    /// `desiredCmdSampleTime`: configured period of the commands, seconds (remotes use it as
    /// their dt).
    pub desired_cmd_sample_time: f32,
    /// `safetyLimits`: the configured safety limits (unit not given by the open sources).
    pub safety_limits: f32,
    /// `stat`: the link statistics.
    pub stat: IntfStatistics,
}

/// The drives' state (`docs/protocols/fri.md` §1.5 `tFriRobotState`, 36 bytes at offset 180 of the
/// measurement).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RobotState {
    /// `power`: drive power, one bit per drive (all seven on: 0x7F); see
    /// [`RobotState::powered`].
    pub power: u16,
    /// `control`: the active control strategy.
    pub control: FriControl,
    /// `error`: drive error bits (an error powers the drives off).
    pub error: u16,
    /// `warning`: drive warning bits.
    pub warning: u16,
    /// `temperature`: drive temperatures, joints 1 to 7 (unit not given by the open sources).
    pub temperature: [f32; LBR_MNJ],
}

impl RobotState {
    /// Whether the drives are powered (`power != 0`, `docs/protocols/fri.md` §1.5).
    pub const fn powered(&self) -> bool {
        self.power != 0
    }
}

/// Serializes an array longer than serde's 32 as a sequence.
fn serialize_array<S: Serializer, const N: usize>(
    array: &[f32; N],
    serializer: S,
) -> Result<S::Ok, S::Error> {
    serializer.collect_seq(array)
}

/// The measured and commanded robot data (`docs/protocols/fri.md` §1.5 `tFriRobotData`, 700 bytes at
/// offset 216 of the measurement). Joint vectors are joints 1 to 7; frames and Cartesian
/// vectors as in the [module documentation](self).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RobotData {
    /// `msrJntPos`: measured joint positions, rad (`$AXIS_ACT_MSR`).
    pub msr_jnt_pos: [f32; LBR_MNJ],
    /// `msrCartPos`: measured Cartesian pose, 3x4 row-major frame, rotation unitless and
    /// position m (`$POS_ACT_MSR`).
    pub msr_cart_pos: [f32; 12],
    /// `cmdJntPos`: joint positions commanded before FRI, rad (`$AXIS_ACT_CMD`).
    pub cmd_jnt_pos: [f32; LBR_MNJ],
    /// `cmdJntPosFriOffset`: the offset FRI adds to `cmd_jnt_pos`, rad (kernel setpoint =
    /// `cmd_jnt_pos + cmd_jnt_pos_fri_offset`, see [`MsrData::commanded_joint_positions`]).
    pub cmd_jnt_pos_fri_offset: [f32; LBR_MNJ],
    /// `cmdCartPos`: Cartesian pose commanded before FRI, 3x4 row-major frame, m
    /// (`$POS_ACT_CMD`).
    pub cmd_cart_pos: [f32; 12],
    /// `cmdCartPosFriOffset`: the offset FRI adds to `cmd_cart_pos`, 3x4 row-major frame, m.
    pub cmd_cart_pos_fri_offset: [f32; 12],
    /// `msrJntTrq`: measured joint torques, Nm (`$TORQUE_AXIS_ACT`).
    pub msr_jnt_trq: [f32; LBR_MNJ],
    /// `estExtJntTrq`: estimated external joint torques, Nm (`$TORQUE_AXIS_EST`).
    pub est_ext_jnt_trq: [f32; LBR_MNJ],
    /// `estExtTcpFT`: estimated external TCP force/torque, N and Nm, task frame, order
    /// `[Fx Fy Fz Tz Ty Tx]` (`$TORQUE_TCP_EST`).
    pub est_ext_tcp_ft: [f32; 6],
    /// `jacobian`: geometric Jacobian in the task frame, 6x7 row-major
    /// (`J[i][j] = jacobian[i * 7 + j]`), rows `X Y Z RZ RY RX` (m/rad and rad/rad).
    #[serde(serialize_with = "serialize_array")]
    pub jacobian: [f32; 42],
    /// `massMatrix`: joint-space mass matrix, 7x7 row-major (`M[i][j] = mass_matrix[7 * i + j]`),
    /// kg m^2.
    #[serde(serialize_with = "serialize_array")]
    pub mass_matrix: [f32; 49],
    /// `gravity`: per-joint gravity term, joints 1 to 7. KUKA's header says m/s^2 but consumers
    /// use it as gravity torque, Nm (`docs/protocols/fri.md` §1.5).
    pub gravity: [f32; LBR_MNJ],
}

impl Default for RobotData {
    /// All zeros (the arrays are longer than `Default`'s 32).
    fn default() -> Self {
        RobotData {
            msr_jnt_pos: [0.0; LBR_MNJ],
            msr_cart_pos: [0.0; 12],
            cmd_jnt_pos: [0.0; LBR_MNJ],
            cmd_jnt_pos_fri_offset: [0.0; LBR_MNJ],
            cmd_cart_pos: [0.0; 12],
            cmd_cart_pos_fri_offset: [0.0; 12],
            msr_jnt_trq: [0.0; LBR_MNJ],
            est_ext_jnt_trq: [0.0; LBR_MNJ],
            est_ext_tcp_ft: [0.0; 6],
            jacobian: [0.0; 42],
            mass_matrix: [0.0; 49],
            gravity: [0.0; LBR_MNJ],
        }
    }
}

/// The command (`docs/protocols/fri.md` §1.5 `tFriRobotCommand`, 236 bytes at offset 140 of the command).
/// The KRC reads only the fields whose flag is set in `flags`; joint vectors are joints 1 to
/// 7; frames and Cartesian vectors as in the [module documentation](self).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RobotCommand {
    /// `cmdFlags`: which fields are valid.
    pub flags: CmdFlags,
    /// `jntPos` ([`CmdFlags::JNT_POS`]): joint position setpoints, rad.
    pub jnt_pos: [f32; LBR_MNJ],
    /// `cartPos` ([`CmdFlags::CART_POS`]): Cartesian pose setpoint, 3x4 row-major frame, m.
    pub cart_pos: [f32; 12],
    /// `addJntTrq` ([`CmdFlags::JNT_TRQ`]): joint torques added to the controller's, Nm.
    pub add_jnt_trq: [f32; LBR_MNJ],
    /// `addTcpFT` ([`CmdFlags::TCP_FT`]): TCP force/torque added, N and Nm, task frame, order
    /// `[Fx Fy Fz Tz Ty Tx]`.
    pub add_tcp_ft: [f32; 6],
    /// `jntStiffness` ([`CmdFlags::JNT_STIFF`]): joint stiffness, Nm/rad.
    pub jnt_stiffness: [f32; LBR_MNJ],
    /// `jntDamping` ([`CmdFlags::JNT_DAMP`]): joint damping, normalised (typically 0.7).
    pub jnt_damping: [f32; LBR_MNJ],
    /// `cartStiffness` ([`CmdFlags::CART_STIFF`]): Cartesian stiffness
    /// `[Cx Cy Cz Ca(Rz) Cb(Ry) Cc(Rx)]`, N/m and Nm/rad.
    pub cart_stiffness: [f32; 6],
    /// `cartDamping` ([`CmdFlags::CART_DAMP`]): Cartesian damping, normalised, same order.
    pub cart_damping: [f32; 6],
}

// ---------------------------------------------------------------------------------------------
// Datagrams
// ---------------------------------------------------------------------------------------------

/// The measurement datagram, KRC to remote (`docs/protocols/fri.md` §1.6 `tFriMsrData`, [`MSR_SIZE`] bytes,
/// id [`MSR_DATAGRAM_ID`]). `Default` has the header `Header::msr(0, 0)` and zeros elsewhere.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MsrData {
    /// Offset 0: the header.
    pub head: Header,
    /// Offset 8: KRL's `$FRI_TO_*` arrays.
    pub krl: KrlData,
    /// Offset 140: the interface state.
    pub intf: IntfState,
    /// Offset 180: the drives' state.
    pub robot: RobotState,
    /// Offset 216: the robot data.
    pub data: RobotData,
}

impl Default for MsrData {
    fn default() -> Self {
        MsrData {
            head: Header::msr(0, 0),
            krl: KrlData::default(),
            intf: IntfState::default(),
            robot: RobotState::default(),
            data: RobotData::default(),
        }
    }
}

/// The command datagram, remote to KRC (`docs/protocols/fri.md` §1.6 `tFriCmdData`, [`CMD_SIZE`] bytes, id
/// [`CMD_DATAGRAM_ID`]). `Default` has the header `Header::cmd(0, 0)` and zeros elsewhere.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CmdData {
    /// Offset 0: the header.
    pub head: Header,
    /// Offset 8: KRL's `$FRI_FRM_*` arrays.
    pub krl: KrlData,
    /// Offset 140: the command.
    pub cmd: RobotCommand,
}

impl Default for CmdData {
    fn default() -> Self {
        CmdData {
            head: Header::cmd(0, 0),
            krl: KrlData::default(),
            cmd: RobotCommand::default(),
        }
    }
}

/// Why a datagram was refused (`docs/protocols/fri.md` §1.6: reference receivers reject a wrong length; the
/// id and the header's size are checked too, to catch version mismatches and foreign packets).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FriDecodeError {
    /// The datagram is shorter or longer than its layout.
    #[error("fri datagram of {len} bytes, expected {expected}")]
    WrongSize {
        /// Its length, bytes.
        len: usize,
        /// The layout's size, bytes.
        expected: usize,
    },
    /// The header's datagram id is not the expected one.
    #[error("fri datagram id {found:#06x}, expected {expected:#06x}")]
    WrongId {
        /// The id in the header.
        found: u16,
        /// The expected id.
        expected: u16,
    },
    /// The header's packet size disagrees with the datagram's length.
    #[error("fri header says {field} bytes, the datagram has {len}")]
    PacketSizeMismatch {
        /// The header's `packetSize`, bytes.
        field: u16,
        /// The datagram's length, bytes.
        len: usize,
    },
}

impl tandem_hal::Error for FriDecodeError {
    fn kind(&self) -> tandem_hal::ErrorKind {
        tandem_hal::ErrorKind::Protocol
    }
}

/// The datagram id of a datagram (the `u16` at offset 6, `docs/protocols/fri.md` §1.5), without checking
/// anything else; `None` if it is shorter than the 8-byte header. Lets a receiver tell a
/// measurement from a command before decoding.
pub fn peek_id(bytes: &[u8]) -> Option<u16> {
    let id = bytes.get(6..8)?.first_chunk::<2>()?;
    Some(u16::from_le_bytes(*id))
}

/// Checks length, id and header size; the checks in that order (`docs/protocols/fri.md` §1.6).
fn check(bytes: &[u8], size: usize, id: u16) -> Result<Header, FriDecodeError> {
    let wrong_size = FriDecodeError::WrongSize {
        len: bytes.len(),
        expected: size,
    };
    if bytes.len() != size {
        return Err(wrong_size);
    }
    let head = Header::read(&mut Reader::new(bytes)).ok_or(wrong_size)?;
    if head.datagram_id != id {
        return Err(FriDecodeError::WrongId {
            found: head.datagram_id,
            expected: id,
        });
    }
    if usize::from(head.packet_size) != size {
        return Err(FriDecodeError::PacketSizeMismatch {
            field: head.packet_size,
            len: bytes.len(),
        });
    }
    Ok(head)
}

impl MsrData {
    /// Reads a measurement datagram.
    ///
    /// # Errors
    /// [`FriDecodeError::WrongSize`] unless `bytes` is exactly [`MSR_SIZE`] long,
    /// [`FriDecodeError::WrongId`] unless the id is [`MSR_DATAGRAM_ID`],
    /// [`FriDecodeError::PacketSizeMismatch`] unless the header's size is [`MSR_SIZE`]
    /// (checked in that order). Enum values never fail: unknown ones decode to `Unknown`.
    pub fn decode(bytes: &[u8]) -> Result<MsrData, FriDecodeError> {
        check(bytes, MSR_SIZE, MSR_DATAGRAM_ID)?;
        let mut r = Reader::new(bytes);
        Self::read(&mut r).ok_or(FriDecodeError::WrongSize {
            len: bytes.len(),
            expected: MSR_SIZE,
        })
    }

    /// Writes the datagram into `out`: the header as given (see [`Header::msr`]), the KRL pad
    /// as 0, every float bit for bit (NaN payloads included).
    pub fn encode(&self, out: &mut [u8; MSR_SIZE]) {
        self.write(&mut Writer { rest: out });
    }

    /// The joint positions the KRC commands, rad: `cmd_jnt_pos + cmd_jnt_pos_fri_offset`.
    /// In monitor mode (or with the drives off) the remote sends these as its `jnt_pos` so
    /// that switching to command mode does not jump (`docs/protocols/fri.md` §2.3, the mirroring rule).
    pub fn commanded_joint_positions(&self) -> [f32; LBR_MNJ] {
        let mut out = self.data.cmd_jnt_pos;
        for (q, offset) in out.iter_mut().zip(self.data.cmd_jnt_pos_fri_offset) {
            *q += offset;
        }
        out
    }
}

impl CmdData {
    /// Reads a command datagram.
    ///
    /// # Errors
    /// [`FriDecodeError::WrongSize`] unless `bytes` is exactly [`CMD_SIZE`] long,
    /// [`FriDecodeError::WrongId`] unless the id is [`CMD_DATAGRAM_ID`],
    /// [`FriDecodeError::PacketSizeMismatch`] unless the header's size is [`CMD_SIZE`]
    /// (checked in that order).
    pub fn decode(bytes: &[u8]) -> Result<CmdData, FriDecodeError> {
        check(bytes, CMD_SIZE, CMD_DATAGRAM_ID)?;
        let mut r = Reader::new(bytes);
        Self::read(&mut r).ok_or(FriDecodeError::WrongSize {
            len: bytes.len(),
            expected: CMD_SIZE,
        })
    }

    /// Writes the datagram into `out`: the header as given (see [`Header::cmd`]), the KRL pad
    /// as 0, every float bit for bit (NaN payloads included).
    pub fn encode(&self, out: &mut [u8; CMD_SIZE]) {
        self.write(&mut Writer { rest: out });
    }
}

// ---------------------------------------------------------------------------------------------
// Field-by-field reading and writing, in table order (`docs/protocols/fri.md` §1.5: no implicit padding)
// ---------------------------------------------------------------------------------------------

/// Consumes bytes from the front.
struct Reader<'a> {
    rest: &'a [u8],
    /// Length of the whole input, bytes (to know the position).
    len: usize,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Reader {
            rest: bytes,
            len: bytes.len(),
        }
    }

    /// Bytes consumed so far.
    fn pos(&self) -> usize {
        self.len - self.rest.len()
    }

    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.rest.split_first_chunk::<N>()?;
        self.rest = rest;
        Some(*head)
    }
}

/// Fills bytes from the front. The buffers are the datagrams' fixed-size arrays and the
/// layouts fill them exactly (the golden tests pin every offset), so a write never runs short;
/// if one did, it would leave the tail untouched rather than panic.
struct Writer<'a> {
    rest: &'a mut [u8],
}

impl Writer<'_> {
    fn put<const N: usize>(&mut self, bytes: [u8; N]) {
        if let Some((head, rest)) = core::mem::take(&mut self.rest).split_first_chunk_mut::<N>() {
            *head = bytes;
            self.rest = rest;
        }
    }
}

/// A piece of the wire layout.
trait Wire: Sized {
    fn read(r: &mut Reader<'_>) -> Option<Self>;
    fn write(&self, w: &mut Writer<'_>);
}

macro_rules! wire_number {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            fn read(r: &mut Reader<'_>) -> Option<Self> {
                r.take().map(<$t>::from_le_bytes)
            }
            fn write(&self, w: &mut Writer<'_>) {
                w.put(self.to_le_bytes());
            }
        }
    )*};
}

// f32::from_le_bytes / to_le_bytes move the bits unchanged, NaN payloads included.
wire_number!(u16, u32, i32, f32);

impl<T: Wire + Copy + Default, const N: usize> Wire for [T; N] {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        let mut out = [T::default(); N];
        for slot in &mut out {
            *slot = T::read(r)?;
        }
        Some(out)
    }
    fn write(&self, w: &mut Writer<'_>) {
        for value in self {
            value.write(w);
        }
    }
}

macro_rules! wire_enum {
    ($($t:ty),*) => {$(
        impl Wire for $t {
            fn read(r: &mut Reader<'_>) -> Option<Self> {
                u16::read(r).map(<$t>::from_raw)
            }
            fn write(&self, w: &mut Writer<'_>) {
                self.raw().write(w);
            }
        }
    )*};
}

wire_enum!(FriState, FriQuality, FriControl);

impl Wire for CmdFlags {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        u32::read(r).map(CmdFlags)
    }
    fn write(&self, w: &mut Writer<'_>) {
        self.0.write(w);
    }
}

/// Implements [`Wire`] for a struct as its fields in order, each with its offset in the
/// struct from the spec's tables (`docs/protocols/fri.md` §1.5 and §1.6). Reading checks every offset, so a
/// layout slip fails every decode (and the tests) instead of shifting fields silently.
macro_rules! wire_struct {
    ($t:ident { $($field:ident @ $off:literal),* $(,)? }) => {
        impl Wire for $t {
            fn read(r: &mut Reader<'_>) -> Option<Self> {
                let base = r.pos();
                Some($t {
                    $($field: {
                        if r.pos() - base != $off {
                            return None;
                        }
                        Wire::read(r)?
                    },)*
                })
            }
            fn write(&self, w: &mut Writer<'_>) {
                $(self.$field.write(w);)*
            }
        }
    };
}

// tFriHeader, 8 bytes.
wire_struct!(Header { send_seq @ 0, refl_seq @ 2, packet_size @ 4, datagram_id @ 6 });

// tFriKrlData, 132 bytes: the pad at 130 is skipped on read and written as 0.
impl Wire for KrlData {
    fn read(r: &mut Reader<'_>) -> Option<Self> {
        let out = KrlData {
            real: Wire::read(r)?,  // 0
            int: Wire::read(r)?,   // 64
            bools: Wire::read(r)?, // 128
        };
        u16::read(r)?; // 130: fill
        Some(out)
    }
    fn write(&self, w: &mut Writer<'_>) {
        self.real.write(w);
        self.int.write(w);
        self.bools.write(w);
        0_u16.write(w);
    }
}

// tFriIntfStatistics, 20 bytes.
wire_struct!(IntfStatistics {
    answer_rate @ 0,
    latency @ 4,
    jitter @ 8,
    miss_rate @ 12,
    miss_counter @ 16,
});

// tFriIntfState, 40 bytes.
wire_struct!(IntfState {
    timestamp @ 0,
    state @ 4,
    quality @ 6,
    desired_msr_sample_time @ 8,
    desired_cmd_sample_time @ 12,
    safety_limits @ 16,
    stat @ 20,
});

// tFriRobotState, 36 bytes.
wire_struct!(RobotState { power @ 0, control @ 2, error @ 4, warning @ 6, temperature @ 8 });

// tFriRobotData, 700 bytes.
wire_struct!(RobotData {
    msr_jnt_pos @ 0,
    msr_cart_pos @ 28,
    cmd_jnt_pos @ 76,
    cmd_jnt_pos_fri_offset @ 104,
    cmd_cart_pos @ 132,
    cmd_cart_pos_fri_offset @ 180,
    msr_jnt_trq @ 228,
    est_ext_jnt_trq @ 256,
    est_ext_tcp_ft @ 284,
    jacobian @ 308,
    mass_matrix @ 476,
    gravity @ 672,
});

// tFriRobotCommand, 236 bytes.
wire_struct!(RobotCommand {
    flags @ 0,
    jnt_pos @ 4,
    cart_pos @ 32,
    add_jnt_trq @ 80,
    add_tcp_ft @ 108,
    jnt_stiffness @ 132,
    jnt_damping @ 160,
    cart_stiffness @ 188,
    cart_damping @ 212,
});

// tFriMsrData, 916 bytes (absolute offsets).
wire_struct!(MsrData { head @ 0, krl @ 8, intf @ 140, robot @ 180, data @ 216 });

// tFriCmdData, 376 bytes (absolute offsets).
wire_struct!(CmdData { head @ 0, krl @ 8, cmd @ 140 });
