//! `tandem base jog`: bring-up of the base by hand. A small twist while a key is held, a quick
//! stop as soon as it is released, and whenever the command ends: an error, a signal (SIGINT,
//! SIGTERM, SIGHUP) or a closed terminal ends in the base's quick stop ([`SafeStop`]).
// A hand-driven tool: it reads the wall clock and paces itself with sleeps; the drivers never do.
#![allow(clippy::disallowed_methods)]

use std::io::{IsTerminal, Read};
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tandem_canopen::{CanOpenBase, CanOpenBaseConfig, SocketCanBus, UdpBus};
use tandem_hal::{MonotonicClock, OmniBase, Twist2};
use tandem_sim::{SimBaseConfig, SimWorld};

use crate::args::{run_seconds, timeout_seconds};
use crate::drone::interrupt_flag;
use crate::out::{errln, outln};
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
    /// CiA 402 drives on a UDP-encapsulated CAN bus at this address (`tandem canopen emulate`);
    /// only datagrams from it are heard.
    #[arg(long, value_name = "ADDR:PORT")]
    udp_peer: Option<SocketAddr>,
    /// The local address of the UDP bus (default: the loopback for a peer on the loopback,
    /// else the unspecified address of the peer's family, port 0).
    #[arg(long, value_name = "ADDR:PORT", requires = "udp_peer")]
    bind: Option<SocketAddr>,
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
    #[arg(long, default_value = "0.12", value_name = "SECONDS", value_parser = timeout_seconds)]
    hold: Duration,
    /// How long the first press of a key holds before repeats are expected, s.
    #[arg(long, default_value = "0.6", value_name = "SECONDS", value_parser = timeout_seconds)]
    first_hold: Duration,
    /// Stop after this many seconds.
    #[arg(long = "for", value_name = "SECONDS", value_parser = run_seconds)]
    run_for: Option<Duration>,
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

/// The local address of the UDP bus to `peer`: `bind` when given, else the loopback for a peer
/// on the loopback (nothing else can reach it), else the unspecified address of its family.
fn udp_local(peer: SocketAddr, bind: Option<SocketAddr>) -> SocketAddr {
    if let Some(bind) = bind {
        return bind;
    }
    let ip = match peer.ip() {
        IpAddr::V4(ip) if ip.is_loopback() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(ip) if ip.is_loopback() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        IpAddr::V4(_) => IpAddr::V4(Ipv4Addr::UNSPECIFIED),
        IpAddr::V6(_) => IpAddr::V6(Ipv6Addr::UNSPECIFIED),
    };
    SocketAddr::new(ip, 0)
}

fn jog(args: &JogArgs) -> anyhow::Result<()> {
    positive(args.speed, "--speed")?;
    positive(args.turn, "--turn")?;
    let hold = args.hold;
    let first_hold = args.first_hold;
    let limit = args.run_for;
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
            errln!(
                "wheel {}: {:#06x} `{}` serial {:#x}",
                d.index,
                d.address,
                d.name,
                d.serial
            );
        }
        errln!(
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
        // Only the peer is heard: peer learning stays off.
        let bus = UdpBus::with_peers(udp_local(peer, args.bind), &[peer])?;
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
    errln!("simulated base (no hardware)");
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
    outln!(
        "final pose: x {:.3} m, y {:.3} m, theta {:.3} rad",
        pose.x,
        pose.y,
        pose.theta
    )?;
    Ok(())
}

/// How long the safe stop keeps running the base's I/O for the quick stop to reach the drives
/// and the base to come to rest.
const STOP_PATIENCE: Duration = Duration::from_secs(2);

/// The base while the jog runs: dropped in any way (an error through `?`, the end of the
/// loop), it quick-stops the base and keeps its I/O running until the base reports rest in
/// quick stop or [`STOP_PATIENCE`] has passed, so the quick stop reaches the drives before the
/// command exits.
struct SafeStop<'a, B: OmniBase, T: FnMut(&mut B) -> anyhow::Result<()>> {
    base: &'a mut B,
    tick: T,
    /// Whether the jog enabled the base.
    engaged: bool,
}

impl<B: OmniBase, T: FnMut(&mut B) -> anyhow::Result<()>> SafeStop<'_, B, T> {
    fn tick(&mut self) -> anyhow::Result<()> {
        (self.tick)(self.base)
    }

    /// The quick stop, then the I/O that carries it until the base is at rest: the quick
    /// stop's outcome and the I/O's.
    fn halt(&mut self) -> (Result<(), B::Error>, anyhow::Result<()>) {
        self.engaged = false;
        let stopped = self.base.quick_stop();
        let began = Instant::now();
        let mut io = Ok(());
        while began.elapsed() < STOP_PATIENCE {
            if let Err(e) = self.tick() {
                io = Err(e);
                break;
            }
            let at_rest = self.base.state().is_ok_and(|s| {
                s.drive.quick_stop && s.twist.linear_speed() < 1e-3 && s.twist.wz.abs() < 1e-3
            });
            if at_rest {
                break;
            }
            std::thread::sleep(PERIOD);
        }
        errln!("quick stop\r");
        (stopped, io)
    }

    /// The safe stop on the normal way out, with its first error.
    fn stop(&mut self) -> anyhow::Result<()>
    where
        B::Error: Send + Sync + 'static,
    {
        if !self.engaged {
            return Ok(());
        }
        let (stopped, io) = self.halt();
        stopped.map_err(anyhow::Error::from)?;
        io
    }
}

impl<B: OmniBase, T: FnMut(&mut B) -> anyhow::Result<()>> Drop for SafeStop<'_, B, T> {
    fn drop(&mut self) {
        if self.engaged {
            // On the way out through an error: that error is the one reported.
            let _ = self.halt();
        }
    }
}

/// The jog loop on any base; `tick` runs the base's I/O (or the simulation) each period. The
/// base ends quick-stopped however the loop ends ([`SafeStop`]).
fn drive<B: OmniBase>(
    base: &mut B,
    args: &JogArgs,
    hold: Duration,
    first_hold: Duration,
    limit: Option<Duration>,
    tick: impl FnMut(&mut B) -> anyhow::Result<()>,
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
    errln!("w/s forward/back, a/d left/right, q/e turn, space stops, x quits\r");
    let interrupted = interrupt_flag();
    let began = Instant::now();
    let mut base = SafeStop {
        base,
        tick,
        engaged: false,
    };
    // The key held, since when it was first pressed, and its last event.
    let mut held: Option<(u8, Instant, Instant)> = None;
    let mut moving = false;
    let mut input_closed = false;
    while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l) {
        base.tick()?;
        loop {
            match inbox.try_recv() {
                Ok(b'x' | b'X' | 3) => return base.stop(),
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
                    if !input_closed && tty {
                        // A closed terminal releases the key at once.
                        held = None;
                    }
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
                let state = base.base.state().map_err(anyhow::Error::from)?;
                if !state.drive.enabled {
                    base.engaged = true;
                    base.base.enable().map_err(anyhow::Error::from)?;
                } else if let Some(twist) = key_twist(key, args.speed, args.turn) {
                    base.engaged = true;
                    base.base
                        .set_twist_clamped(twist)
                        .map_err(anyhow::Error::from)?;
                    if !moving {
                        errln!("moving {}\r", char::from(key));
                    }
                    moving = true;
                }
            }
            None if moving => {
                base.base.quick_stop().map_err(anyhow::Error::from)?;
                errln!("released: quick stop\r");
                moving = false;
            }
            None if input_closed => break,
            None => {}
        }
        std::thread::sleep(PERIOD);
    }
    base.stop()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_udp_bus_binds_the_loopback_for_a_loopback_peer_else_the_peers_family() {
        let local = |peer: &str, bind: Option<&str>| {
            udp_local(peer.parse().unwrap(), bind.map(|b| b.parse().unwrap())).to_string()
        };
        assert_eq!(local("127.0.0.1:15000", None), "127.0.0.1:0");
        assert_eq!(local("[::1]:15000", None), "[::1]:0");
        assert_eq!(local("192.168.1.20:15000", None), "0.0.0.0:0");
        assert_eq!(local("[fd00::20]:15000", None), "[::]:0");
        assert_eq!(
            local("192.168.1.20:15000", Some("192.168.1.2:0")),
            "192.168.1.2:0"
        );
    }
}
