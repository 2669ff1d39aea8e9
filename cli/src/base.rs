//! `tandem base jog`: bring-up of the base by hand. A small twist while a key is held, a quick
//! stop as soon as it is released.
// A hand-driven tool: it reads the wall clock and paces itself with sleeps; the drivers never do.
#![allow(clippy::disallowed_methods)]

use std::io::{IsTerminal, Read};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tandem_canopen::{CanOpenBase, CanOpenBaseConfig, SocketCanBus, UdpBus};
use tandem_hal::{MonotonicClock, OmniBase, Twist2};
use tandem_sim::{SimBaseConfig, SimWorld};

use crate::drone::interrupt_flag;
use crate::term::RawTerminal;

/// The jog loop's period.
const PERIOD: Duration = Duration::from_millis(10);

/// `tandem base` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum BaseCommand {
    /// Drive the base by hand: w/s forward/back, a/d left/right, q/e turn, space or release
    /// stops (a quick stop), x quits.
    Jog(JogArgs),
}

/// `tandem base jog` arguments.
#[derive(Debug, clap::Args)]
pub struct JogArgs {
    /// The simulated base (default when no bus is given).
    #[arg(long, conflicts_with_all = ["can", "udp_peer", "ecat"])]
    sim: bool,
    /// CiA 402 drives on EtherCAT on this network interface (root or CAP_NET_RAW; the drives
    /// expected are `[base.ethercat] drives`).
    #[arg(long, value_name = "IFACE", conflicts_with_all = ["can", "udp_peer"])]
    ecat: Option<String>,
    /// CiA 402 drives on this SocketCAN interface.
    #[arg(long, value_name = "IFACE", conflicts_with = "udp_peer")]
    can: Option<String>,
    /// CiA 402 drives on a UDP-encapsulated CAN bus at this address (`tandem canopen emulate`).
    #[arg(long, value_name = "ADDR:PORT")]
    udp_peer: Option<SocketAddr>,
    /// A rig file whose `[base.canopen]`, `[base.ethercat]` (or `[base.sim]`) section describes the base.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The jog speed, m/s.
    #[arg(long, default_value_t = 0.1, value_name = "M/S")]
    speed: f64,
    /// The jog turn rate, rad/s.
    #[arg(long, default_value_t = 0.2, value_name = "RAD/S")]
    turn: f64,
    /// How long after the last key event a key counts as released, s (longer than the
    /// keyboard's repeat interval; the first repeat comes later, so the first press holds for
    /// `--first-hold`).
    #[arg(long, default_value_t = 0.12, value_name = "SECONDS")]
    hold: f64,
    /// How long the first press of a key holds before repeats are expected, s.
    #[arg(long, default_value_t = 0.6, value_name = "SECONDS")]
    first_hold: f64,
    /// Stop after this many seconds.
    #[arg(long = "for", value_name = "SECONDS")]
    run_for: Option<f64>,
}

/// The twist a key asks for, at `speed` and `turn` (base frame: X forward, Y left, yaw
/// counter-clockwise).
fn key_twist(key: u8, speed: f64, turn: f64) -> Option<Twist2> {
    match key.to_ascii_lowercase() {
        b'w' => Some(Twist2::new(speed, 0.0, 0.0)),
        b's' => Some(Twist2::new(-speed, 0.0, 0.0)),
        b'a' => Some(Twist2::new(0.0, speed, 0.0)),
        b'd' => Some(Twist2::new(0.0, -speed, 0.0)),
        b'q' => Some(Twist2::new(0.0, 0.0, turn)),
        b'e' => Some(Twist2::new(0.0, 0.0, -turn)),
        _ => None,
    }
}

/// Runs a `tandem base` subcommand.
pub fn run(command: BaseCommand) -> anyhow::Result<()> {
    match command {
        BaseCommand::Jog(args) => jog(&args),
    }
}

fn positive(value: f64, flag: &str) -> anyhow::Result<f64> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        bail!("{flag}: `{value}` must be a positive number")
    }
}

fn rig(args: &JogArgs) -> anyhow::Result<tandem_rig::RigConfig> {
    match &args.config {
        Some(path) => Ok(tandem_rig::RigConfig::load(path)?),
        None => Ok(tandem_rig::RigConfig::default()),
    }
}

fn jog(args: &JogArgs) -> anyhow::Result<()> {
    positive(args.speed, "--speed")?;
    positive(args.turn, "--turn")?;
    let hold = Duration::from_secs_f64(positive(args.hold, "--hold")?);
    let first_hold = Duration::from_secs_f64(positive(args.first_hold, "--first-hold")?);
    let limit = args.run_for.map(|s| Duration::from_secs_f64(s.max(0.0)));
    let rig = rig(args)?;
    let clock = MonotonicClock::new();
    if let Some(iface) = &args.ecat {
        let mut config = rig.base.ethercat.clone();
        config.interface.clone_from(iface);
        let base = tandem_ethercat::EthercatBase::connect(
            tandem_ethercat::Transport::Interface(iface.clone()),
            clock,
            &config,
        )?;
        for d in base.drives() {
            eprintln!(
                "wheel {}: {:#06x} `{}` serial {:#x}",
                d.index, d.address, d.name, d.serial
            );
        }
        eprintln!(
            "in OP, {} at {} s",
            match base.sync_mode() {
                tandem_ethercat::SyncMode::DcSync0 => "DC SYNC0",
                _ => "free run",
            },
            config.cycle_period
        );
        let mut base = base.spawn()?;
        return drive(&mut base, args, hold, first_hold, limit, |_| Ok(()));
    }
    if let Some(iface) = &args.can {
        let bus = SocketCanBus::open(iface)?;
        let mut base = CanOpenBase::connect(bus, clock, &rig.base.canopen)?;
        return drive(&mut base, args, hold, first_hold, limit, |b| {
            b.pump().map_err(anyhow::Error::from)
        });
    }
    if let Some(peer) = args.udp_peer {
        let bus = UdpBus::with_peers("0.0.0.0:0".parse()?, &[peer])?;
        let config: CanOpenBaseConfig = rig.base.canopen.clone();
        let mut base = CanOpenBase::connect(bus, clock, &config)?;
        return drive(&mut base, args, hold, first_hold, limit, |b| {
            b.pump().map_err(anyhow::Error::from)
        });
    }
    let sim_config: SimBaseConfig = rig.base.sim.clone();
    let mut world = SimWorld::new(rig.rig.seed);
    let base = world
        .add_base(&sim_config)
        .map_err(|e| anyhow::anyhow!("[base.sim] {e}"))?;
    let mut last = Instant::now();
    eprintln!("simulated base (no hardware)");
    drive(
        &mut base.clone(),
        args,
        hold,
        first_hold,
        limit,
        move |_| {
            let now = Instant::now();
            world.step(now - last);
            last = now;
            Ok(())
        },
    )?;
    let pose = base.true_pose();
    println!(
        "final pose: x {:.3} m, y {:.3} m, theta {:.3} rad",
        pose.x, pose.y, pose.theta
    );
    Ok(())
}

/// The jog loop on any base; `tick` runs the base's I/O (or the simulation) each period.
fn drive<B: OmniBase>(
    base: &mut B,
    args: &JogArgs,
    hold: Duration,
    first_hold: Duration,
    limit: Option<Duration>,
    mut tick: impl FnMut(&mut B) -> anyhow::Result<()>,
) -> anyhow::Result<()>
where
    B::Error: Send + Sync + 'static,
{
    let tty = std::io::stdin().is_terminal();
    let _raw = tty.then(RawTerminal::enter);
    let (keys, inbox) = mpsc::channel::<u8>();
    std::thread::Builder::new()
        .name("keys".to_string())
        .spawn(move || {
            let mut byte = [0u8; 1];
            let mut stdin = std::io::stdin().lock();
            while let Ok(1) = stdin.read(&mut byte) {
                if keys.send(byte[0]).is_err() {
                    break;
                }
            }
        })
        .context("reading the keyboard")?;
    eprint!("w/s forward/back, a/d left/right, q/e turn, space stops, x quits\r\n");
    let interrupted = interrupt_flag();
    let began = Instant::now();
    // The key held, since when it was first pressed, and its last event.
    let mut held: Option<(u8, Instant, Instant)> = None;
    let mut moving = false;
    let mut input_closed = false;
    while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l) {
        tick(base)?;
        loop {
            match inbox.try_recv() {
                Ok(b'x' | b'X' | 3) => return stop(base, moving),
                Ok(b' ') => held = None,
                Ok(key) if key_twist(key, 1.0, 1.0).is_some() => {
                    let now = Instant::now();
                    held = match held {
                        Some((k, first, _)) if k == key => Some((k, first, now)),
                        _ => Some((key, now, now)),
                    };
                }
                Ok(_) => {}
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => {
                    input_closed = true;
                    break;
                }
            }
        }
        // Released: no event within the hold time (the first press waits for the repeats).
        if let Some((_, first, last)) = held {
            let patience = if last == first { first_hold } else { hold };
            if last.elapsed() > patience {
                held = None;
            }
        }
        match held {
            Some((key, ..)) => {
                let state = base.state().map_err(anyhow::Error::from)?;
                if !state.drive.enabled {
                    base.enable().map_err(anyhow::Error::from)?;
                } else if let Some(twist) = key_twist(key, args.speed, args.turn) {
                    base.set_twist_clamped(twist).map_err(anyhow::Error::from)?;
                    if !moving {
                        eprint!("moving {}\r\n", char::from(key));
                    }
                    moving = true;
                }
            }
            None if moving => {
                base.quick_stop().map_err(anyhow::Error::from)?;
                eprint!("released: quick stop\r\n");
                moving = false;
            }
            None if input_closed => break,
            None => {}
        }
        std::thread::sleep(PERIOD);
    }
    stop(base, moving)
}

fn stop<B: OmniBase>(base: &mut B, moving: bool) -> anyhow::Result<()>
where
    B::Error: Send + Sync + 'static,
{
    if moving {
        base.quick_stop().map_err(anyhow::Error::from)?;
        eprint!("quick stop\r\n");
    }
    Ok(())
}
