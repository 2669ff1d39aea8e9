//! The FRI 1.x datagram codec against the layout of kuka_fri.md 1.6.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use tandem_fri::codec::*;

#[test]
fn default_datagrams_round_trip() {
    let msr = MsrData::default();
    let mut out = [0_u8; MSR_SIZE];
    msr.encode(&mut out);
    assert_eq!(MsrData::decode(&out).unwrap(), msr);
    let cmd = CmdData::default();
    let mut out = [0_u8; CMD_SIZE];
    cmd.encode(&mut out);
    assert_eq!(CmdData::decode(&out).unwrap(), cmd);
}

#[test]
fn last_fields_end_the_datagrams() {
    let mut msr = MsrData::default();
    msr.data.msr_jnt_pos[0] = core::f32::consts::PI;
    msr.data.gravity[6] = core::f32::consts::PI;
    let mut out = [0_u8; MSR_SIZE];
    msr.encode(&mut out);
    assert_eq!(out[216..220], [0xDB, 0x0F, 0x49, 0x40]);
    assert_eq!(out[912..916], [0xDB, 0x0F, 0x49, 0x40]);
    let mut cmd = CmdData::default();
    cmd.cmd.flags = CmdFlags::JOINT_IMPEDANCE;
    cmd.cmd.cart_damping[5] = core::f32::consts::PI;
    let mut out = [0_u8; CMD_SIZE];
    cmd.encode(&mut out);
    assert_eq!(out[140..144], [0x35, 0, 0, 0]);
    assert_eq!(out[372..376], [0xDB, 0x0F, 0x49, 0x40]);
}
