//! FRI codec throughput (`docs/protocols/fri.md` §1.6): decoding and encoding the 916-byte measurement and
//! the 376-byte command. At the fastest FRI cycle (1 ms, section 2.5) a remote does one of
//! each per millisecond, so these figures are the codec's share of that budget.
#![allow(missing_docs, clippy::unwrap_used)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tandem_fri::codec::{CMD_SIZE, CmdData, CmdFlags, Header, MSR_SIZE, MsrData};

/// A measurement with non-trivial values everywhere (the values do not change the cost, but
/// zeros could let the optimiser cheat).
fn sample_msr() -> MsrData {
    let mut m = MsrData {
        head: Header::msr(41, 40),
        ..MsrData::default()
    };
    let mut x = 0.125_f32;
    let mut next = || {
        x = x * 1.618 + 0.1;
        x
    };
    m.krl.real = core::array::from_fn(|_| next());
    m.intf.timestamp = next();
    m.intf.desired_cmd_sample_time = 0.002;
    m.robot.power = 0x7F;
    m.data.msr_jnt_pos = core::array::from_fn(|_| next());
    m.data.cmd_jnt_pos = core::array::from_fn(|_| next());
    m.data.jacobian = core::array::from_fn(|_| next());
    m.data.mass_matrix = core::array::from_fn(|_| next());
    m.data.gravity = core::array::from_fn(|_| next());
    m
}

fn sample_cmd(msr: &MsrData) -> CmdData {
    let mut c = CmdData {
        head: Header::cmd(7, msr.head.send_seq),
        ..CmdData::default()
    };
    c.cmd.flags = CmdFlags::JOINT_IMPEDANCE;
    c.cmd.jnt_pos = msr.commanded_joint_positions();
    c.cmd.jnt_stiffness = [1000.0; 7];
    c.cmd.jnt_damping = [0.7; 7];
    c
}

fn codec(c: &mut Criterion) {
    let msr = sample_msr();
    let cmd = sample_cmd(&msr);
    let mut msr_bytes = [0_u8; MSR_SIZE];
    msr.encode(&mut msr_bytes);
    let mut cmd_bytes = [0_u8; CMD_SIZE];
    cmd.encode(&mut cmd_bytes);

    let mut group = c.benchmark_group("fri_codec");
    group.throughput(Throughput::Bytes(MSR_SIZE as u64));
    group.bench_function("decode msr 916 B", |b| {
        b.iter(|| MsrData::decode(black_box(&msr_bytes)).unwrap());
    });
    let mut out = [0_u8; MSR_SIZE];
    group.bench_function("encode msr 916 B", |b| {
        b.iter(|| black_box(&msr).encode(black_box(&mut out)));
    });
    group.throughput(Throughput::Bytes(CMD_SIZE as u64));
    group.bench_function("decode cmd 376 B", |b| {
        b.iter(|| CmdData::decode(black_box(&cmd_bytes)).unwrap());
    });
    let mut out = [0_u8; CMD_SIZE];
    group.bench_function("encode cmd 376 B", |b| {
        b.iter(|| black_box(&cmd).encode(black_box(&mut out)));
    });
    group.finish();
}

criterion_group!(benches, codec);
criterion_main!(benches);
