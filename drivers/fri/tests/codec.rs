//! The FRI 1.x datagram codec against the layout of `docs/protocols/fri.md` §1.6 (absolute offsets), the
//! enums and flags of 1.4, and the mirroring rule of 2.3.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use core::f32::consts::PI;

use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use tandem_fri::codec::*;
use tandem_hal::{Error as _, ErrorKind};

/// The byte-order probe of `docs/protocols/fri.md` §1.2: pi as an f32 (0x40490FDB), little-endian.
const PI_BYTES: [u8; 4] = [0xDB, 0x0F, 0x49, 0x40];

// ---------------------------------------------------------------------------------------------
// The spec's tables, re-typed here independently of the codec
// ---------------------------------------------------------------------------------------------

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    U16,
    U32,
    I32,
    F32,
}

use Kind::*;

/// `docs/protocols/fri.md` §1.6, `tFriMsrData`: (offset, field, element kind, element count).
const MSR_TABLE: &[(usize, &str, Kind, usize)] = &[
    (0, "head.sendSeqCount", U16, 1),
    (2, "head.reflSeqCount", U16, 1),
    (4, "head.packetSize", U16, 1),
    (6, "head.datagramId", U16, 1),
    (8, "krl.realData", F32, 16),
    (72, "krl.intData", I32, 16),
    (136, "krl.boolData", U16, 1),
    (138, "krl.fill", U16, 1),
    (140, "intf.timestamp", F32, 1),
    (144, "intf.state", U16, 1),
    (146, "intf.quality", U16, 1),
    (148, "intf.desiredMsrSampleTime", F32, 1),
    (152, "intf.desiredCmdSampleTime", F32, 1),
    (156, "intf.safetyLimits", F32, 1),
    (160, "intf.stat.answerRate", F32, 1),
    (164, "intf.stat.latency", F32, 1),
    (168, "intf.stat.jitter", F32, 1),
    (172, "intf.stat.missRate", F32, 1),
    (176, "intf.stat.missCounter", U32, 1),
    (180, "robot.power", U16, 1),
    (182, "robot.control", U16, 1),
    (184, "robot.error", U16, 1),
    (186, "robot.warning", U16, 1),
    (188, "robot.temperature", F32, 7),
    (216, "data.msrJntPos", F32, 7),
    (244, "data.msrCartPos", F32, 12),
    (292, "data.cmdJntPos", F32, 7),
    (320, "data.cmdJntPosFriOffset", F32, 7),
    (348, "data.cmdCartPos", F32, 12),
    (396, "data.cmdCartPosFriOffset", F32, 12),
    (444, "data.msrJntTrq", F32, 7),
    (472, "data.estExtJntTrq", F32, 7),
    (500, "data.estExtTcpFT", F32, 6),
    (524, "data.jacobian", F32, 42),
    (692, "data.massMatrix", F32, 49),
    (888, "data.gravity", F32, 7),
];

/// `docs/protocols/fri.md` §1.6, `tFriCmdData`.
const CMD_TABLE: &[(usize, &str, Kind, usize)] = &[
    (0, "head.sendSeqCount", U16, 1),
    (2, "head.reflSeqCount", U16, 1),
    (4, "head.packetSize", U16, 1),
    (6, "head.datagramId", U16, 1),
    (8, "krl.realData", F32, 16),
    (72, "krl.intData", I32, 16),
    (136, "krl.boolData", U16, 1),
    (138, "krl.fill", U16, 1),
    (140, "cmd.cmdFlags", U32, 1),
    (144, "cmd.jntPos", F32, 7),
    (172, "cmd.cartPos", F32, 12),
    (220, "cmd.addJntTrq", F32, 7),
    (248, "cmd.addTcpFT", F32, 6),
    (272, "cmd.jntStiffness", F32, 7),
    (300, "cmd.jntDamping", F32, 7),
    (328, "cmd.cartStiffness", F32, 6),
    (352, "cmd.cartDamping", F32, 6),
];

fn width(kind: Kind) -> usize {
    if kind == U16 { 2 } else { 4 }
}

#[test]
fn the_tables_tile_the_datagrams() {
    for (table, size) in [(MSR_TABLE, MSR_SIZE), (CMD_TABLE, CMD_SIZE)] {
        let mut next = 0;
        for &(off, name, kind, count) in table {
            assert_eq!(off, next, "{name}");
            next = off + width(kind) * count;
        }
        assert_eq!(next, size);
    }
}

// Recognisable values: each element's value encodes its own absolute offset, so a field
// written anywhere but at its spec offset shows up as wrong bytes there.
fn f(off: usize) -> f32 {
    off as f32 + 0.25
}
fn i(off: usize) -> i32 {
    -(off as i32) - 1_000_000
}
fn u32v(off: usize) -> u32 {
    0xA500_0000 | off as u32
}
fn u16v(off: usize) -> u16 {
    0x4000 | off as u16
}
fn fs<const N: usize>(off: usize) -> [f32; N] {
    core::array::from_fn(|k| f(off + 4 * k))
}

/// The expected bytes of one element of the golden datagrams.
fn expected(name: &str, kind: Kind, off: usize) -> Vec<u8> {
    match (name, kind) {
        ("head.packetSize", _) | ("head.datagramId", _) => unreachable!("checked apart"),
        ("krl.fill", _) => vec![0, 0],
        ("intf.state", _) => 2_u16.to_le_bytes().to_vec(),
        ("intf.quality", _) => 3_u16.to_le_bytes().to_vec(),
        ("robot.control", _) => 3_u16.to_le_bytes().to_vec(),
        ("cmd.cmdFlags", _) => 0x3535_u32.to_le_bytes().to_vec(),
        (_, U16) => u16v(off).to_le_bytes().to_vec(),
        (_, U32) => u32v(off).to_le_bytes().to_vec(),
        (_, I32) => i(off).to_le_bytes().to_vec(),
        (_, F32) => f(off).to_le_bytes().to_vec(),
    }
}

fn golden_krl() -> KrlData {
    KrlData {
        real: fs(8),
        int: core::array::from_fn(|k| i(72 + 4 * k)),
        bools: u16v(136),
    }
}

fn golden_msr() -> MsrData {
    MsrData {
        head: Header {
            send_seq: u16v(0),
            refl_seq: u16v(2),
            ..Header::msr(0, 0)
        },
        krl: golden_krl(),
        intf: IntfState {
            timestamp: f(140),
            state: FriState::Command,
            quality: FriQuality::Perfect,
            desired_msr_sample_time: f(148),
            desired_cmd_sample_time: f(152),
            safety_limits: f(156),
            stat: IntfStatistics {
                answer_rate: f(160),
                latency: f(164),
                jitter: f(168),
                miss_rate: f(172),
                miss_counter: u32v(176),
            },
        },
        robot: RobotState {
            power: u16v(180),
            control: FriControl::JointImpedance,
            error: u16v(184),
            warning: u16v(186),
            temperature: fs(188),
        },
        data: RobotData {
            msr_jnt_pos: fs(216),
            msr_cart_pos: fs(244),
            cmd_jnt_pos: fs(292),
            cmd_jnt_pos_fri_offset: fs(320),
            cmd_cart_pos: fs(348),
            cmd_cart_pos_fri_offset: fs(396),
            msr_jnt_trq: fs(444),
            est_ext_jnt_trq: fs(472),
            est_ext_tcp_ft: fs(500),
            jacobian: fs(524),
            mass_matrix: fs(692),
            gravity: fs(888),
        },
    }
}

fn golden_cmd() -> CmdData {
    CmdData {
        head: Header {
            send_seq: u16v(0),
            refl_seq: u16v(2),
            ..Header::cmd(0, 0)
        },
        krl: golden_krl(),
        cmd: RobotCommand {
            flags: CmdFlags(0x3535),
            jnt_pos: fs(144),
            cart_pos: fs(172),
            add_jnt_trq: fs(220),
            add_tcp_ft: fs(248),
            jnt_stiffness: fs(272),
            jnt_damping: fs(300),
            cart_stiffness: fs(328),
            cart_damping: fs(352),
        },
    }
}

fn encode_msr(msr: &MsrData) -> [u8; MSR_SIZE] {
    let mut out = [0xEE; MSR_SIZE];
    msr.encode(&mut out);
    out
}

fn encode_cmd(cmd: &CmdData) -> [u8; CMD_SIZE] {
    let mut out = [0xEE; CMD_SIZE];
    cmd.encode(&mut out);
    out
}

fn check_golden(bytes: &[u8], table: &[(usize, &str, Kind, usize)]) {
    for &(off, name, kind, count) in table {
        if name == "head.packetSize" || name == "head.datagramId" {
            continue;
        }
        for k in 0..count {
            let at = off + width(kind) * k;
            assert_eq!(
                bytes[at..at + width(kind)],
                expected(name, kind, at)[..],
                "{name}[{k}] at {at}"
            );
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Golden bytes
// ---------------------------------------------------------------------------------------------

#[test]
fn msr_golden_bytes_sit_at_the_spec_offsets() {
    let bytes = encode_msr(&golden_msr());
    check_golden(&bytes, MSR_TABLE);
    // The header: packet size 916 = 0x0394, id 0x2006.
    assert_eq!(
        bytes[0..8],
        [0x00, 0x40, 0x02, 0x40, 0x94, 0x03, 0x06, 0x20]
    );
    // Spot checks written out by hand (`docs/protocols/fri.md` §1.6).
    assert_eq!(bytes[216..220], 216.25_f32.to_le_bytes()); // msrJntPos[0]
    assert_eq!(bytes[524..528], 524.25_f32.to_le_bytes()); // jacobian[0]
    assert_eq!(bytes[688..692], 688.25_f32.to_le_bytes()); // jacobian[41]
    assert_eq!(bytes[884..888], 884.25_f32.to_le_bytes()); // massMatrix[48]
    assert_eq!(bytes[912..916], 912.25_f32.to_le_bytes()); // gravity[6]
    assert_eq!(bytes[144..148], [0x02, 0x00, 0x03, 0x00]); // state CMD, quality PERFECT
    assert_eq!(bytes[182..184], [0x03, 0x00]); // control JNT_IMP
    assert_eq!(bytes[176..180], [0xB0, 0x00, 0x00, 0xA5]); // missCounter
}

#[test]
fn cmd_golden_bytes_sit_at_the_spec_offsets() {
    let bytes = encode_cmd(&golden_cmd());
    check_golden(&bytes, CMD_TABLE);
    // The header: packet size 376 = 0x0178, id 0x1005.
    assert_eq!(
        bytes[0..8],
        [0x00, 0x40, 0x02, 0x40, 0x78, 0x01, 0x05, 0x10]
    );
    assert_eq!(bytes[140..144], [0x35, 0x35, 0x00, 0x00]); // cmdFlags
    assert_eq!(bytes[144..148], 144.25_f32.to_le_bytes()); // jntPos[0]
    assert_eq!(bytes[372..376], 372.25_f32.to_le_bytes()); // cartDamping[5]
}

#[test]
fn byte_order_probe_pi_is_db_0f_49_40() {
    assert_eq!(PI.to_bits(), 0x4049_0FDB);
    let mut msr = MsrData::default();
    msr.intf.timestamp = PI;
    msr.data.gravity[6] = PI;
    let bytes = encode_msr(&msr);
    assert_eq!(bytes[140..144], PI_BYTES);
    assert_eq!(bytes[912..916], PI_BYTES);
    let mut cmd = CmdData::default();
    cmd.cmd.cart_damping[5] = PI;
    assert_eq!(encode_cmd(&cmd)[372..376], PI_BYTES);
}

#[test]
fn encode_overwrites_every_byte_and_writes_the_pad_as_zero() {
    // Encoding the same datagram into buffers pre-filled differently gives the same bytes.
    let msr = golden_msr();
    let mut a = [0x00; MSR_SIZE];
    let mut b = [0xFF; MSR_SIZE];
    msr.encode(&mut a);
    msr.encode(&mut b);
    assert_eq!(a, b);
    assert_eq!(a[138..140], [0, 0]);
    let cmd = golden_cmd();
    let mut a = [0x00; CMD_SIZE];
    let mut b = [0xFF; CMD_SIZE];
    cmd.encode(&mut a);
    cmd.encode(&mut b);
    assert_eq!(a, b);
    assert_eq!(a[138..140], [0, 0]);
}

// ---------------------------------------------------------------------------------------------
// Decoding hand-written bytes
// ---------------------------------------------------------------------------------------------

fn put(bytes: &mut [u8], off: usize, value: &[u8]) {
    bytes[off..off + value.len()].copy_from_slice(value);
}

#[test]
fn decodes_a_hand_written_measurement() {
    let mut b = vec![0_u8; 916];
    put(&mut b, 0, &[0xFF, 0xFF]); // sendSeqCount 65535
    put(&mut b, 2, &[0x07, 0x00]);
    put(&mut b, 4, &[0x94, 0x03]); // 916
    put(&mut b, 6, &[0x06, 0x20]); // 0x2006
    put(&mut b, 8, &PI_BYTES); // realData[0]
    put(&mut b, 72 + 15 * 4, &(-2_i32).to_le_bytes()); // intData[15]
    put(&mut b, 136, &[0b0000_0101, 0x80]); // bools 0, 2 and 15
    put(&mut b, 138, &[0xAB, 0xCD]); // a non-zero pad is ignored
    put(&mut b, 140, &12.5_f32.to_le_bytes());
    put(&mut b, 144, &[0x01, 0x00]); // MON
    put(&mut b, 146, &[0xFF, 0xFF]); // INVALID = -1
    put(&mut b, 152, &0.002_f32.to_le_bytes());
    put(&mut b, 164, &0.0005_f32.to_le_bytes());
    put(&mut b, 176, &[0x2A, 0, 0, 0]);
    put(&mut b, 180, &[0x7F, 0x00]);
    put(&mut b, 182, &[0x02, 0x00]); // CART_IMP
    put(&mut b, 184, &[0x00, 0x01]);
    put(&mut b, 188 + 6 * 4, &35.0_f32.to_le_bytes());
    put(&mut b, 216 + 3 * 4, &(-1.5_f32).to_le_bytes());
    put(&mut b, 244 + 11 * 4, &0.75_f32.to_le_bytes()); // pz
    put(&mut b, 292, &0.1_f32.to_le_bytes());
    put(&mut b, 320, &0.01_f32.to_le_bytes());
    put(&mut b, 500 + 5 * 4, &(-3.0_f32).to_le_bytes()); // Tx
    put(&mut b, 524 + 41 * 4, &7.0_f32.to_le_bytes());
    put(&mut b, 692 + 48 * 4, &9.0_f32.to_le_bytes());
    put(&mut b, 888 + 6 * 4, &PI_BYTES);

    let m = MsrData::decode(&b).unwrap();
    assert_eq!(m.head.send_seq, 65535);
    assert_eq!(m.head.refl_seq, 7);
    assert_eq!(
        m.head,
        Header {
            send_seq: 65535,
            refl_seq: 7,
            ..Header::msr(0, 0)
        }
    );
    assert_eq!(m.krl.real[0], PI);
    assert_eq!(m.krl.int[15], -2);
    assert!(m.krl.bool(0) && !m.krl.bool(1) && m.krl.bool(2) && m.krl.bool(15));
    assert_eq!(m.intf.timestamp, 12.5);
    assert_eq!(m.intf.state, FriState::Monitor);
    assert_eq!(m.intf.quality, FriQuality::Unknown(0xFFFF));
    assert_eq!(m.intf.desired_cmd_sample_time, 0.002);
    assert_eq!(m.intf.stat.latency, 0.0005);
    assert_eq!(m.intf.stat.miss_counter, 42);
    assert!(m.robot.powered());
    assert_eq!(m.robot.power, 0x7F);
    assert_eq!(m.robot.control, FriControl::CartesianImpedance);
    assert_eq!(m.robot.error, 0x0100);
    assert_eq!(m.robot.temperature[6], 35.0);
    assert_eq!(m.data.msr_jnt_pos, [0.0, 0.0, 0.0, -1.5, 0.0, 0.0, 0.0]);
    assert_eq!(m.data.msr_cart_pos[11], 0.75);
    assert_eq!(m.data.est_ext_tcp_ft[5], -3.0);
    assert_eq!(m.data.jacobian[41], 7.0);
    assert_eq!(m.data.mass_matrix[48], 9.0);
    assert_eq!(m.data.gravity[6], PI);
    assert_eq!(m.commanded_joint_positions()[0], 0.1_f32 + 0.01_f32);

    // Re-encoded: identical except the pad, which becomes 0.
    let mut again = encode_msr(&m);
    assert_eq!(again[138..140], [0, 0]);
    put(&mut again, 138, &[0xAB, 0xCD]);
    assert_eq!(again[..], b[..]);
}

#[test]
fn decodes_a_hand_written_command() {
    let mut b = vec![0_u8; 376];
    put(&mut b, 0, &[0x00, 0x00]);
    put(&mut b, 2, &[0xFF, 0xFF]);
    put(&mut b, 4, &[0x78, 0x01]); // 376
    put(&mut b, 6, &[0x05, 0x10]); // 0x1005
    put(&mut b, 140, &[0x01, 0x00, 0x00, 0x00]); // JNTPOS
    put(&mut b, 144 + 6 * 4, &PI_BYTES); // jntPos[6]
    put(&mut b, 172 + 3 * 4, &0.5_f32.to_le_bytes()); // cartPos px
    put(&mut b, 220, &1.0_f32.to_le_bytes());
    put(&mut b, 248 + 2 * 4, &(-9.81_f32).to_le_bytes());
    put(&mut b, 272, &2000.0_f32.to_le_bytes());
    put(&mut b, 300 + 6 * 4, &0.7_f32.to_le_bytes());
    put(&mut b, 328 + 5 * 4, &150.0_f32.to_le_bytes());
    put(&mut b, 352 + 5 * 4, &0.2_f32.to_le_bytes());

    let c = CmdData::decode(&b).unwrap();
    assert_eq!(c.head, Header::cmd(0, 65535));
    assert_eq!(c.cmd.flags, CmdFlags::POSITION);
    assert_eq!(c.cmd.jnt_pos[6], PI);
    assert_eq!(c.cmd.cart_pos[3], 0.5);
    assert_eq!(c.cmd.add_jnt_trq[0], 1.0);
    assert_eq!(c.cmd.add_tcp_ft[2], -9.81);
    assert_eq!(c.cmd.jnt_stiffness[0], 2000.0);
    assert_eq!(c.cmd.jnt_damping[6], 0.7);
    assert_eq!(c.cmd.cart_stiffness[5], 150.0);
    assert_eq!(c.cmd.cart_damping[5], 0.2);
    assert_eq!(encode_cmd(&c)[..], b[..]);
}

#[test]
fn golden_datagrams_round_trip() {
    let msr = golden_msr();
    assert_eq!(MsrData::decode(&encode_msr(&msr)).unwrap(), msr);
    let cmd = golden_cmd();
    assert_eq!(CmdData::decode(&encode_cmd(&cmd)).unwrap(), cmd);
}

// ---------------------------------------------------------------------------------------------
// Refusals
// ---------------------------------------------------------------------------------------------

#[test]
fn wrong_lengths_are_refused_with_the_lengths() {
    let msr = encode_msr(&golden_msr());
    assert_eq!(
        MsrData::decode(&msr[..915]),
        Err(FriDecodeError::WrongSize {
            len: 915,
            expected: 916
        })
    );
    let mut long = msr.to_vec();
    long.push(0);
    assert_eq!(
        MsrData::decode(&long),
        Err(FriDecodeError::WrongSize {
            len: 917,
            expected: 916
        })
    );
    assert_eq!(
        MsrData::decode(&[]),
        Err(FriDecodeError::WrongSize {
            len: 0,
            expected: 916
        })
    );
    // A command handed to the measurement decoder and back: the length tells first.
    let cmd = encode_cmd(&golden_cmd());
    assert_eq!(
        MsrData::decode(&cmd),
        Err(FriDecodeError::WrongSize {
            len: 376,
            expected: 916
        })
    );
    assert_eq!(
        CmdData::decode(&msr),
        Err(FriDecodeError::WrongSize {
            len: 916,
            expected: 376
        })
    );
}

#[test]
fn wrong_ids_and_sizes_are_refused() {
    let mut msr = golden_msr();
    msr.head.datagram_id = CMD_DATAGRAM_ID;
    assert_eq!(
        MsrData::decode(&encode_msr(&msr)),
        Err(FriDecodeError::WrongId {
            found: 0x1005,
            expected: 0x2006
        })
    );
    // Both wrong: the id is reported (checked first).
    msr.head = Header {
        packet_size: 376,
        ..Header::cmd(1, 2)
    };
    assert_eq!(
        MsrData::decode(&encode_msr(&msr)),
        Err(FriDecodeError::WrongId {
            found: 0x1005,
            expected: 0x2006
        })
    );
    msr.head = Header {
        packet_size: 376,
        ..Header::msr(1, 2)
    };
    assert_eq!(
        MsrData::decode(&encode_msr(&msr)),
        Err(FriDecodeError::PacketSizeMismatch {
            field: 376,
            len: 916
        })
    );
    let mut cmd = golden_cmd();
    cmd.head.datagram_id = 0x1004;
    assert_eq!(
        CmdData::decode(&encode_cmd(&cmd)),
        Err(FriDecodeError::WrongId {
            found: 0x1004,
            expected: 0x1005
        })
    );
    cmd.head = Header {
        packet_size: 0,
        ..Header::cmd(1, 2)
    };
    assert_eq!(
        CmdData::decode(&encode_cmd(&cmd)),
        Err(FriDecodeError::PacketSizeMismatch { field: 0, len: 376 })
    );
}

#[test]
fn errors_are_protocol_errors_with_their_values_in_the_message() {
    let errors = [
        FriDecodeError::WrongSize {
            len: 915,
            expected: 916,
        },
        FriDecodeError::WrongId {
            found: 0x1005,
            expected: 0x2006,
        },
        FriDecodeError::PacketSizeMismatch {
            field: 376,
            len: 916,
        },
    ];
    for e in errors {
        assert_eq!(e.kind(), ErrorKind::Protocol);
    }
    assert_eq!(
        errors[0].to_string(),
        "fri datagram of 915 bytes, expected 916"
    );
    assert_eq!(
        errors[1].to_string(),
        "fri datagram id 0x1005, expected 0x2006"
    );
    assert_eq!(
        errors[2].to_string(),
        "fri header says 376 bytes, the datagram has 916"
    );
}

#[test]
fn peek_id_reads_offset_6() {
    assert_eq!(peek_id(&encode_msr(&golden_msr())), Some(MSR_DATAGRAM_ID));
    assert_eq!(peek_id(&encode_cmd(&golden_cmd())), Some(CMD_DATAGRAM_ID));
    assert_eq!(peek_id(&[0, 0, 0, 0, 0, 0, 0x34, 0x12]), Some(0x1234));
    assert_eq!(peek_id(&[0, 0, 0, 0, 0, 0, 0x34]), None);
    assert_eq!(peek_id(&[]), None);
}

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

#[test]
fn header_constructors_fill_size_and_id() {
    assert_eq!(
        Header::msr(3, 4),
        Header {
            send_seq: 3,
            refl_seq: 4,
            packet_size: 916,
            datagram_id: 0x2006
        }
    );
    assert_eq!(
        Header::cmd(5, 6),
        Header {
            send_seq: 5,
            refl_seq: 6,
            packet_size: 376,
            datagram_id: 0x1005
        }
    );
    assert_eq!(MsrData::default().head, Header::msr(0, 0));
    assert_eq!(CmdData::default().head, Header::cmd(0, 0));
    assert_eq!(DEFAULT_PORT, 49938);
    assert_eq!((LBR_MNJ, FRI_USER_SIZE), (7, 16));
}

#[test]
fn sequence_counters_wrap_in_the_callers_hands() {
    // The codec carries 65535 as is; the next counter is the caller's wrapping_add (1.2).
    let last = Header::cmd(u16::MAX, u16::MAX);
    let next = Header::cmd(last.send_seq.wrapping_add(1), 0);
    let bytes = encode_cmd(&CmdData {
        head: last,
        ..CmdData::default()
    });
    assert_eq!(bytes[0..4], [0xFF; 4]);
    assert_eq!(CmdData::decode(&bytes).unwrap().head, last);
    assert_eq!(next.send_seq, 0);
}

#[test]
fn the_mirror_helper_adds_the_fri_offset() {
    let mut msr = MsrData::default();
    // Exactly representable, so the sums are exact.
    msr.data.cmd_jnt_pos = [0.5, -0.25, 1.0, -1.0, 0.75, 1.5, -2.5];
    msr.data.cmd_jnt_pos_fri_offset = [0.125, 0.25, -0.5, 0.0, 0.25, -0.5, 2.5];
    msr.data.msr_jnt_pos = [9.0; 7]; // not used: the mirror is the commanded value (2.3)
    assert_eq!(
        msr.commanded_joint_positions(),
        [0.625, 0.0, 0.5, -1.0, 1.0, 1.0, 0.0]
    );
}

#[test]
fn krl_bools_are_bits() {
    let mut krl = KrlData::default();
    krl.set_bool(0, true);
    krl.set_bool(15, true);
    krl.set_bool(16, true); // ignored
    krl.set_bool(usize::MAX, true); // ignored
    assert_eq!(krl.bools, 0x8001);
    assert!(krl.bool(0) && krl.bool(15));
    assert!(!krl.bool(1) && !krl.bool(16) && !krl.bool(usize::MAX));
    krl.set_bool(0, false);
    assert_eq!(krl.bools, 0x8000);
    for k in 0..16 {
        let mut one = KrlData::default();
        one.set_bool(k, true);
        assert_eq!(one.bools, 1 << k);
        assert!((0..16).all(|j| one.bool(j) == (j == k)));
    }
}

#[test]
fn enums_map_every_raw_value_and_back() {
    for raw in 0..=u16::MAX {
        assert_eq!(FriState::from_raw(raw).raw(), raw);
        assert_eq!(FriQuality::from_raw(raw).raw(), raw);
        assert_eq!(FriControl::from_raw(raw).raw(), raw);
    }
    assert_eq!(FriState::from_raw(0), FriState::Off);
    assert_eq!(FriState::from_raw(1), FriState::Monitor);
    assert_eq!(FriState::from_raw(2), FriState::Command);
    assert_eq!(FriState::from_raw(3), FriState::Unknown(3));
    assert_eq!(FriState::from_raw(0xFFFF).as_str(), "unknown");
    assert_eq!(FriQuality::from_raw(0), FriQuality::Unacceptable);
    assert_eq!(FriQuality::from_raw(3), FriQuality::Perfect);
    assert_eq!(FriQuality::from_raw(4), FriQuality::Unknown(4));
    assert_eq!(FriControl::from_raw(1), FriControl::Position);
    assert_eq!(FriControl::from_raw(2), FriControl::CartesianImpedance);
    assert_eq!(FriControl::from_raw(3), FriControl::JointImpedance);
    assert_eq!(FriControl::from_raw(4), FriControl::Unknown(4));
    let names: Vec<_> = [0, 1, 2, 3]
        .map(|r| FriControl::from_raw(r).as_str())
        .into();
    assert_eq!(
        names,
        [
            "other",
            "position",
            "cartesian_impedance",
            "joint_impedance"
        ]
    );
    let names: Vec<_> = [0, 1, 2, 3]
        .map(|r| FriQuality::from_raw(r).as_str())
        .into();
    assert_eq!(names, ["unacceptable", "bad", "ok", "perfect"]);
    let names: Vec<_> = [0, 1, 2].map(|r| FriState::from_raw(r).as_str()).into();
    assert_eq!(names, ["off", "monitor", "command"]);
}

#[test]
fn quality_is_ordered_and_unknown_is_never_enough() {
    use FriQuality::*;
    let levels = [Unacceptable, Bad, Ok, Perfect];
    for (a, qa) in levels.iter().enumerate() {
        assert_eq!(qa.level(), Some(a as u8));
        for (b, qb) in levels.iter().enumerate() {
            assert_eq!(qa.at_least(*qb), a >= b, "{qa:?} >= {qb:?}");
        }
        assert!(!qa.at_least(Unknown(7)));
        assert!(!Unknown(7).at_least(*qa));
    }
    assert_eq!(Unknown(0xFFFF).level(), None);
    assert_eq!(
        levels.map(FriQuality::allows_commanding),
        [false, true, true, true]
    );
    assert!(!Unknown(0xFFFF).allows_commanding());
}

#[test]
fn cmd_flags_have_the_spec_bits_and_names() {
    assert_eq!(
        [
            CmdFlags::JNT_POS,
            CmdFlags::JNT_TRQ,
            CmdFlags::JNT_STIFF,
            CmdFlags::JNT_DAMP,
            CmdFlags::CART_POS,
            CmdFlags::TCP_FT,
            CmdFlags::CART_STIFF,
            CmdFlags::CART_DAMP,
        ]
        .map(CmdFlags::bits),
        [0x1, 0x4, 0x10, 0x20, 0x100, 0x400, 0x1000, 0x2000]
    );
    assert_eq!(CmdFlags::POSITION.bits(), 0x0001);
    assert_eq!(CmdFlags::JOINT_IMPEDANCE.bits(), 0x0035);
    assert_eq!(CmdFlags::CARTESIAN_IMPEDANCE.bits(), 0x3500);
    let all = CmdFlags::JOINT_IMPEDANCE.with(CmdFlags::CARTESIAN_IMPEDANCE);
    assert_eq!(
        all.names().collect::<Vec<_>>(),
        [
            "jnt_pos",
            "jnt_trq",
            "jnt_stiff",
            "jnt_damp",
            "cart_pos",
            "tcp_ft",
            "cart_stiff",
            "cart_damp"
        ]
    );
    // Unnamed bits (the old velocity flags, anything above) keep their bits but have no name.
    let odd = CmdFlags(0x0002 | 0x0200 | 0x8000_0000 | 0x0001);
    assert_eq!(odd.names().collect::<Vec<_>>(), ["jnt_pos"]);
    assert_eq!(CmdFlags(0).names().count(), 0);
    assert!(all.contains(CmdFlags::JOINT_IMPEDANCE));
    assert!(all.contains(CmdFlags(0)));
    assert!(!CmdFlags::POSITION.contains(CmdFlags::JOINT_IMPEDANCE));
    assert_eq!(
        CmdFlags::for_control(FriControl::Position),
        CmdFlags::POSITION
    );
    assert_eq!(
        CmdFlags::for_control(FriControl::JointImpedance),
        CmdFlags::JOINT_IMPEDANCE
    );
    assert_eq!(
        CmdFlags::for_control(FriControl::CartesianImpedance),
        CmdFlags::CARTESIAN_IMPEDANCE
    );
    assert_eq!(CmdFlags::for_control(FriControl::Other), CmdFlags(0));
    assert_eq!(CmdFlags::for_control(FriControl::Unknown(9)), CmdFlags(0));
}

#[test]
fn json_names_enums_and_flags() {
    let v = serde_json::to_value(golden_msr()).unwrap();
    assert_eq!(v["head"]["datagram_id"], 0x2006);
    assert_eq!(v["intf"]["state"], "command");
    assert_eq!(v["intf"]["quality"], "perfect");
    assert_eq!(v["robot"]["control"], "joint_impedance");
    assert_eq!(v["data"]["jacobian"].as_array().unwrap().len(), 42);
    assert_eq!(v["data"]["mass_matrix"].as_array().unwrap().len(), 49);
    assert_eq!(v["data"]["mass_matrix"][48], 884.25);
    let mut msr = MsrData::default();
    msr.intf.state = FriState::from_raw(0xFFFF);
    let v = serde_json::to_value(msr).unwrap();
    assert_eq!(v["intf"]["state"], serde_json::json!({ "unknown": 65535 }));
    let v = serde_json::to_value(golden_cmd()).unwrap();
    assert_eq!(
        v["cmd"]["flags"],
        serde_json::json!({ "bits": 0x3535, "set": ["jnt_pos", "jnt_trq", "jnt_stiff", "jnt_damp", "cart_pos", "tcp_ft", "cart_stiff", "cart_damp"] })
    );
}

// ---------------------------------------------------------------------------------------------
// Properties
// ---------------------------------------------------------------------------------------------

/// Every field's bits, in table order, written out here independently of the codec (the
/// structs' `PartialEq` cannot compare NaNs).
fn msr_words(m: &MsrData) -> Vec<u32> {
    let mut w = vec![
        m.head.send_seq.into(),
        m.head.refl_seq.into(),
        m.head.packet_size.into(),
        m.head.datagram_id.into(),
    ];
    krl_words(&m.krl, &mut w);
    let i = &m.intf;
    w.extend([
        i.timestamp.to_bits(),
        i.state.raw().into(),
        i.quality.raw().into(),
        i.desired_msr_sample_time.to_bits(),
        i.desired_cmd_sample_time.to_bits(),
        i.safety_limits.to_bits(),
        i.stat.answer_rate.to_bits(),
        i.stat.latency.to_bits(),
        i.stat.jitter.to_bits(),
        i.stat.miss_rate.to_bits(),
        i.stat.miss_counter,
    ]);
    let r = &m.robot;
    w.extend([
        u32::from(r.power),
        r.control.raw().into(),
        r.error.into(),
        r.warning.into(),
    ]);
    let d = &m.data;
    for part in [
        &r.temperature[..],
        &d.msr_jnt_pos,
        &d.msr_cart_pos,
        &d.cmd_jnt_pos,
        &d.cmd_jnt_pos_fri_offset,
        &d.cmd_cart_pos,
        &d.cmd_cart_pos_fri_offset,
        &d.msr_jnt_trq,
        &d.est_ext_jnt_trq,
        &d.est_ext_tcp_ft,
        &d.jacobian,
        &d.mass_matrix,
        &d.gravity,
    ] {
        w.extend(part.iter().map(|x| x.to_bits()));
    }
    w
}

fn cmd_words(c: &CmdData) -> Vec<u32> {
    let mut w = vec![
        c.head.send_seq.into(),
        c.head.refl_seq.into(),
        c.head.packet_size.into(),
        c.head.datagram_id.into(),
    ];
    krl_words(&c.krl, &mut w);
    let k = &c.cmd;
    w.push(k.flags.bits());
    for part in [
        &k.jnt_pos[..],
        &k.cart_pos,
        &k.add_jnt_trq,
        &k.add_tcp_ft,
        &k.jnt_stiffness,
        &k.jnt_damping,
        &k.cart_stiffness,
        &k.cart_damping,
    ] {
        w.extend(part.iter().map(|x| x.to_bits()));
    }
    w
}

fn krl_words(k: &KrlData, w: &mut Vec<u32>) {
    w.extend(k.real.iter().map(|x| x.to_bits()));
    w.extend(k.int.iter().map(|&x| x as u32));
    w.push(k.bools.into());
}

/// Any float, weighted towards the awkward ones: quiet and signalling NaNs with payloads,
/// negative zero, infinities, subnormals.
fn float() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => any::<u32>().prop_map(f32::from_bits),
        1 => (0_u32..0x0080_0000, any::<bool>()).prop_map(|(payload, sign)| {
            // exponent all ones, mantissa non-zero: a NaN with this payload
            f32::from_bits(0x7F80_0000 | payload.max(1) | if sign { 0x8000_0000 } else { 0 })
        }),
        1 => prop::sample::select(vec![0.0, -0.0, f32::INFINITY, f32::NEG_INFINITY,
            f32::MIN_POSITIVE / 2.0, f32::MAX, f32::MIN, PI]),
    ]
}

fn floats<const N: usize>() -> impl Strategy<Value = [f32; N]> {
    prop::collection::vec(float(), N).prop_map(|v| v.try_into().unwrap())
}

prop_compose! {
    fn krl()(real in floats::<16>(), int in any::<[i32; 16]>(), bools in any::<u16>()) -> KrlData {
        KrlData { real, int, bools }
    }
}

prop_compose! {
    fn intf()(
        t in floats::<10>(),
        state in any::<u16>(),
        quality in any::<u16>(),
        miss_counter in any::<u32>(),
    ) -> IntfState {
        IntfState {
            timestamp: t[0],
            // Enums through from_raw: the canonical variant of each wire value.
            state: FriState::from_raw(state),
            quality: FriQuality::from_raw(quality),
            desired_msr_sample_time: t[1],
            desired_cmd_sample_time: t[2],
            safety_limits: t[3],
            stat: IntfStatistics {
                answer_rate: t[4],
                latency: t[5],
                jitter: t[6],
                miss_rate: t[7],
                miss_counter,
            },
        }
    }
}

prop_compose! {
    fn robot()(
        power in any::<u16>(),
        control in any::<u16>(),
        error in any::<u16>(),
        warning in any::<u16>(),
        temperature in floats::<7>(),
    ) -> RobotState {
        RobotState { power, control: FriControl::from_raw(control), error, warning, temperature }
    }
}

prop_compose! {
    fn data()(
        a in (floats::<7>(), floats::<12>(), floats::<7>(), floats::<7>()),
        b in (floats::<12>(), floats::<12>(), floats::<7>(), floats::<7>()),
        c in (floats::<6>(), floats::<42>(), floats::<49>(), floats::<7>()),
    ) -> RobotData {
        RobotData {
            msr_jnt_pos: a.0,
            msr_cart_pos: a.1,
            cmd_jnt_pos: a.2,
            cmd_jnt_pos_fri_offset: a.3,
            cmd_cart_pos: b.0,
            cmd_cart_pos_fri_offset: b.1,
            msr_jnt_trq: b.2,
            est_ext_jnt_trq: b.3,
            est_ext_tcp_ft: c.0,
            jacobian: c.1,
            mass_matrix: c.2,
            gravity: c.3,
        }
    }
}

prop_compose! {
    fn msr()(seq in any::<(u16, u16)>(), krl in krl(), intf in intf(), robot in robot(), data in data())
        -> MsrData {
        MsrData { head: Header::msr(seq.0, seq.1), krl, intf, robot, data }
    }
}

prop_compose! {
    fn cmd()(
        seq in any::<(u16, u16)>(),
        krl in krl(),
        flags in any::<u32>(),
        a in (floats::<7>(), floats::<12>(), floats::<7>(), floats::<6>()),
        b in (floats::<7>(), floats::<7>(), floats::<6>(), floats::<6>()),
    ) -> CmdData {
        CmdData {
            head: Header::cmd(seq.0, seq.1),
            krl,
            cmd: RobotCommand {
                flags: CmdFlags(flags),
                jnt_pos: a.0,
                cart_pos: a.1,
                add_jnt_trq: a.2,
                add_tcp_ft: a.3,
                jnt_stiffness: b.0,
                jnt_damping: b.1,
                cart_stiffness: b.2,
                cart_damping: b.3,
            },
        }
    }
}

/// The refusal the spec's checks give, in the documented order: length, id, header size.
fn expected_error(bytes: &[u8], size: usize, id: u16) -> Option<FriDecodeError> {
    if bytes.len() != size {
        return Some(FriDecodeError::WrongSize {
            len: bytes.len(),
            expected: size,
        });
    }
    let found = u16::from_le_bytes([bytes[6], bytes[7]]);
    if found != id {
        return Some(FriDecodeError::WrongId {
            found,
            expected: id,
        });
    }
    let field = u16::from_le_bytes([bytes[4], bytes[5]]);
    if usize::from(field) != size {
        return Some(FriDecodeError::PacketSizeMismatch { field, len: size });
    }
    None
}

/// A valid datagram's bytes: random everywhere but the header's size and id, pad 0.
fn valid_bytes(size: usize, id: u16) -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec(any::<u8>(), size).prop_map(move |mut b| {
        b[4..6].copy_from_slice(&(size as u16).to_le_bytes());
        b[6..8].copy_from_slice(&id.to_le_bytes());
        b[138..140].fill(0);
        b
    })
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 512,
        rng_seed: RngSeed::Fixed(0x0F21_2006),
        ..ProptestConfig::default()
    })]

    #[test]
    fn msr_values_round_trip_bit_for_bit(m in msr()) {
        let back = MsrData::decode(&encode_msr(&m)).unwrap();
        prop_assert_eq!(msr_words(&back), msr_words(&m));
        prop_assert_eq!(msr_words(&m).len(), 4 + 33 + 11 + 4 + 7 + 175);
    }

    #[test]
    fn cmd_values_round_trip_bit_for_bit(c in cmd()) {
        let back = CmdData::decode(&encode_cmd(&c)).unwrap();
        prop_assert_eq!(cmd_words(&back), cmd_words(&c));
        prop_assert_eq!(cmd_words(&c).len(), 4 + 33 + 1 + 58);
    }

    #[test]
    fn msr_bytes_round_trip(bytes in valid_bytes(MSR_SIZE, MSR_DATAGRAM_ID)) {
        let m = MsrData::decode(&bytes).unwrap();
        prop_assert_eq!(&encode_msr(&m)[..], &bytes[..]);
    }

    #[test]
    fn cmd_bytes_round_trip(bytes in valid_bytes(CMD_SIZE, CMD_DATAGRAM_ID)) {
        let c = CmdData::decode(&bytes).unwrap();
        prop_assert_eq!(&encode_cmd(&c)[..], &bytes[..]);
    }

    #[test]
    fn a_non_zero_pad_is_read_past_and_written_as_zero(
        bytes in valid_bytes(MSR_SIZE, MSR_DATAGRAM_ID),
        pad in 1..=u16::MAX,
    ) {
        let mut with_pad = bytes.clone();
        with_pad[138..140].copy_from_slice(&pad.to_le_bytes());
        let m = MsrData::decode(&with_pad).unwrap();
        prop_assert_eq!(&encode_msr(&m)[..], &bytes[..]);
        let mut cmd = bytes[..CMD_SIZE].to_vec();
        cmd[4..8].copy_from_slice(&[0x78, 0x01, 0x05, 0x10]);
        let plain = CmdData::decode(&cmd).unwrap();
        cmd[138..140].copy_from_slice(&pad.to_le_bytes());
        prop_assert_eq!(cmd_words(&CmdData::decode(&cmd).unwrap()), cmd_words(&plain));
    }

    #[test]
    fn random_bytes_give_typed_errors_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..1200)) {
        prop_assert_eq!(MsrData::decode(&bytes).err(), expected_error(&bytes, MSR_SIZE, MSR_DATAGRAM_ID));
        prop_assert_eq!(CmdData::decode(&bytes).err(), expected_error(&bytes, CMD_SIZE, CMD_DATAGRAM_ID));
    }

    #[test]
    fn random_bytes_of_the_right_length_decode_or_refuse_by_header(
        mut msr in prop::collection::vec(any::<u8>(), MSR_SIZE),
        mut cmd in prop::collection::vec(any::<u8>(), CMD_SIZE),
        right_id in any::<bool>(),
        right_size in any::<bool>(),
    ) {
        if right_id {
            msr[6..8].copy_from_slice(&MSR_DATAGRAM_ID.to_le_bytes());
            cmd[6..8].copy_from_slice(&CMD_DATAGRAM_ID.to_le_bytes());
        }
        if right_size {
            msr[4..6].copy_from_slice(&916_u16.to_le_bytes());
            cmd[4..6].copy_from_slice(&376_u16.to_le_bytes());
        }
        let want_m = expected_error(&msr, MSR_SIZE, MSR_DATAGRAM_ID);
        let want_c = expected_error(&cmd, CMD_SIZE, CMD_DATAGRAM_ID);
        prop_assert_eq!(want_m.is_none(), right_id && right_size);
        prop_assert_eq!(MsrData::decode(&msr).err(), want_m);
        prop_assert_eq!(CmdData::decode(&cmd).err(), want_c);
    }

    #[test]
    fn truncated_and_oversized_datagrams_are_refused(
        m in msr(),
        c in cmd(),
        cut in 0..CMD_SIZE,
        extra in prop::collection::vec(any::<u8>(), 1..64),
    ) {
        let msr = encode_msr(&m);
        let cmd = encode_cmd(&c);
        for (bytes, size, decode) in [
            (&msr[..], MSR_SIZE, (|b: &[u8]| MsrData::decode(b).err()) as fn(&[u8]) -> _),
            (&cmd[..], CMD_SIZE, |b: &[u8]| CmdData::decode(b).err()),
        ] {
            let short = size - 1 - cut;
            prop_assert_eq!(
                decode(&bytes[..short]),
                Some(FriDecodeError::WrongSize { len: short, expected: size })
            );
            let long = [bytes, &extra].concat();
            prop_assert_eq!(
                decode(&long),
                Some(FriDecodeError::WrongSize { len: size + extra.len(), expected: size })
            );
        }
    }

    #[test]
    fn wrong_ids_are_refused(m in msr(), c in cmd(), id in any::<u16>()) {
        let mut m = m;
        m.head.datagram_id = id;
        let mut c = c;
        c.head.datagram_id = id;
        let got_m = MsrData::decode(&encode_msr(&m));
        let got_c = CmdData::decode(&encode_cmd(&c));
        if id == MSR_DATAGRAM_ID {
            prop_assert!(got_m.is_ok());
        } else {
            prop_assert_eq!(got_m, Err(FriDecodeError::WrongId { found: id, expected: MSR_DATAGRAM_ID }));
        }
        if id == CMD_DATAGRAM_ID {
            prop_assert!(got_c.is_ok());
        } else {
            prop_assert_eq!(got_c, Err(FriDecodeError::WrongId { found: id, expected: CMD_DATAGRAM_ID }));
        }
    }

    #[test]
    fn wrong_packet_sizes_are_refused(m in msr(), c in cmd(), field in any::<u16>()) {
        let mut m = m;
        m.head.packet_size = field;
        let mut c = c;
        c.head.packet_size = field;
        let got_m = MsrData::decode(&encode_msr(&m));
        let got_c = CmdData::decode(&encode_cmd(&c));
        if field == 916 {
            prop_assert!(got_m.is_ok());
        } else {
            prop_assert_eq!(got_m, Err(FriDecodeError::PacketSizeMismatch { field, len: 916 }));
        }
        if field == 376 {
            prop_assert!(got_c.is_ok());
        } else {
            prop_assert_eq!(got_c, Err(FriDecodeError::PacketSizeMismatch { field, len: 376 }));
        }
    }

    #[test]
    fn the_mirror_is_the_sum_for_any_values(m in msr()) {
        let q = m.commanded_joint_positions();
        prop_assert_eq!(q.len(), LBR_MNJ);
        for ((q, a), b) in q.iter().zip(m.data.cmd_jnt_pos).zip(m.data.cmd_jnt_pos_fri_offset) {
            let sum = a + b;
            prop_assert!(q.to_bits() == sum.to_bits() || (q.is_nan() && sum.is_nan()));
        }
    }

    #[test]
    fn krl_bools_match_the_bits(bools in any::<u16>(), i in 0_usize..40, on in any::<bool>()) {
        let mut krl = KrlData { bools, ..KrlData::default() };
        prop_assert_eq!(krl.bool(i), i < 16 && bools & (1 << i) != 0);
        krl.set_bool(i, on);
        for j in 0..16 {
            let want = if j == i { on } else { bools & (1 << j) != 0 };
            prop_assert_eq!(krl.bool(j), want);
        }
    }
}
