//! `tandem canopen`: find the nodes on a CAN bus, or emulate CiA 402 drives.
// The emulator is paced on the wall clock here; the library never reads it.
#![allow(clippy::disallowed_methods)]

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{Context, bail};
use tandem_canopen::{
    CanBus, NodeId, NodeInfo, SocketCanBus, UdpBus, read_object, scan, write_object,
};
use tandem_canopen_emulator::{DriveEmulatorConfig, UdpDrives};
use tandem_cli::sdo_value::{ObjectAddress, SdoCommand, hex, show_read};
use tandem_hal::{Clock, MonotonicClock};

use crate::args::run_seconds;
use crate::drone::interrupt_flag;
use crate::out::{errln, outln};

/// How often the emulator's loop looks at its stop flag when no deadline wakes it sooner.
const STOP_LOOK: Duration = Duration::from_millis(100);

/// `tandem canopen` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum CanOpenCommand {
    /// Find the nodes on the bus: device type, identity and name of each (SDO reads).
    Scan {
        #[command(flatten)]
        bus: BusArgs,
        /// How long each SDO read waits for its answer, ms.
        #[arg(long, default_value_t = 50, value_name = "MS")]
        timeout_ms: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Read or write one object of one node by SDO (expedited or segmented):
    /// `tandem canopen sdo read --udp-peer ADDR --node 2 0x6061 --type i8`.
    #[command(subcommand)]
    Sdo(SdoCommand<CanSdoTarget>),
    /// Emulate CiA 402 CSV drives on a UDP-encapsulated bus (this kernel has no CAN), until
    /// Ctrl-C; they hear only the masters named by `--peer`, or anyone with `--learn-peers`.
    Emulate {
        /// The UDP address to listen on (port 0: any free port).
        #[arg(long, default_value = "127.0.0.1:0", value_name = "ADDR:PORT")]
        bind: SocketAddr,
        /// Node ids, comma-separated.
        #[arg(long, default_value = "1,2,3", value_name = "LIST")]
        nodes: String,
        /// A master (or another bus member) the drives hear and answer; repeatable. Datagrams
        /// from anyone else are dropped and counted.
        #[arg(long, value_name = "ADDR:PORT")]
        peer: Vec<SocketAddr>,
        /// Hear anyone, and answer every sender of a valid frame from then on.
        #[arg(long)]
        learn_peers: bool,
        /// Stop after this many seconds.
        #[arg(long = "for", value_name = "SECONDS", value_parser = run_seconds)]
        run_for: Option<Duration>,
    },
}

/// Which object of which node, on which bus.
#[derive(Debug, clap::Args)]
pub struct CanSdoTarget {
    #[command(flatten)]
    bus: BusArgs,
    /// The node id, 1 to 127.
    #[arg(long, value_name = "ID", value_parser = clap::value_parser!(u8).range(1..=127))]
    node: u8,
    /// The object: `INDEX[:SUB]`, decimal or 0x-hexadecimal (`0x1018:2`; SUB defaults to 0).
    object: ObjectAddress,
    /// How long the node may take to answer each request, ms.
    #[arg(long, default_value_t = 200, value_name = "MS")]
    timeout_ms: u64,
}

/// Which bus: SocketCAN (`--can IFACE`) or CAN over UDP (`--udp-peer ADDR`).
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// A SocketCAN interface (`can0`).
    #[arg(long, value_name = "IFACE", conflicts_with = "udp_peer")]
    can: Option<String>,
    /// A UDP-encapsulated bus: the peer's address (`tandem canopen emulate` prints it).
    #[arg(long, value_name = "ADDR:PORT")]
    udp_peer: Vec<SocketAddr>,
    /// The local UDP address.
    #[arg(long, default_value = "127.0.0.1:0", value_name = "ADDR:PORT")]
    udp_bind: SocketAddr,
}

/// Runs a `tandem canopen` subcommand.
pub fn run(command: CanOpenCommand) -> anyhow::Result<()> {
    match command {
        CanOpenCommand::Scan {
            bus,
            timeout_ms,
            json,
        } => {
            let timeout = Duration::from_millis(timeout_ms.max(1));
            let clock = MonotonicClock::new();
            let nodes = match (&bus.can, bus.udp_peer.is_empty()) {
                (Some(iface), _) => {
                    let mut can = SocketCanBus::open(iface)?;
                    scan(&mut can, &clock, timeout)?
                }
                (None, false) => {
                    let mut udp = UdpBus::with_peers(bus.udp_bind, &bus.udp_peer)?;
                    scan(&mut udp, &clock, timeout)?
                }
                (None, true) => bail!("which bus? --can IFACE or --udp-peer ADDR:PORT"),
            };
            print_nodes(&nodes, json)
        }
        CanOpenCommand::Sdo(command) => {
            let bus = command.target().bus.clone();
            match (&bus.can, bus.udp_peer.is_empty()) {
                (Some(iface), _) => sdo(&mut SocketCanBus::open(iface)?, &command),
                (None, false) => sdo(
                    &mut UdpBus::with_peers(bus.udp_bind, &bus.udp_peer)?,
                    &command,
                ),
                (None, true) => bail!("which bus? --can IFACE or --udp-peer ADDR:PORT"),
            }
        }
        CanOpenCommand::Emulate {
            bind,
            nodes,
            peer,
            learn_peers,
            run_for,
        } => emulate(bind, &nodes, &peer, learn_peers, run_for),
    }
}

fn sdo<B>(bus: &mut B, command: &SdoCommand<CanSdoTarget>) -> anyhow::Result<()>
where
    B: CanBus,
    B::Error: std::error::Error + Send + Sync + 'static,
{
    let clock = MonotonicClock::new();
    match command {
        SdoCommand::Read {
            target,
            value_type,
            json,
        } => {
            let object = target.object;
            let node = NodeId::new(target.node)?;
            let timeout = Duration::from_millis(target.timeout_ms.max(1));
            let bytes = read_object(bus, &clock, node, object.index, object.sub, timeout)?
                .with_context(|| format!("reading {object} of node {}", target.node))?;
            let owner = ("node", u64::from(target.node));
            let shown =
                show_read(owner, object, *value_type, &bytes, *json).map_err(anyhow::Error::msg)?;
            outln!("{shown}")?;
        }
        SdoCommand::Write {
            target,
            value_type,
            value,
        } => {
            let object = target.object;
            let node = NodeId::new(target.node)?;
            let timeout = Duration::from_millis(target.timeout_ms.max(1));
            let bytes = value_type
                .encode(value)
                .map_err(|e| anyhow::anyhow!("VALUE: {e}"))?;
            write_object(bus, &clock, node, object.index, object.sub, &bytes, timeout)?
                .with_context(|| format!("writing {object} of node {}", target.node))?;
            errln!("{object} <- {} ({})", value.trim(), hex(&bytes));
        }
    }
    Ok(())
}

fn print_nodes(nodes: &[NodeInfo], json: bool) -> anyhow::Result<()> {
    if json {
        outln!("{}", serde_json::to_string_pretty(nodes)?)?;
        return Ok(());
    }
    if nodes.is_empty() {
        outln!("no node answered")?;
    }
    for n in nodes {
        outln!(
            "node {:3}  profile {:3}  vendor {:#010x}  product {:#010x}  revision {:#010x}  serial {}  {}",
            n.node,
            n.profile(),
            n.identity[0],
            n.identity[1],
            n.identity[2],
            n.identity[3],
            n.name.as_deref().unwrap_or("")
        )?;
    }
    Ok(())
}

fn parse_nodes(list: &str) -> anyhow::Result<Vec<u8>> {
    let mut nodes = Vec::new();
    for item in list.split(',') {
        let id: u8 = item
            .trim()
            .parse()
            .with_context(|| format!("--nodes: `{item}` is not a node id"))?;
        if !(1..=127).contains(&id) {
            bail!("--nodes: {id} is outside 1 to 127");
        }
        if nodes.contains(&id) {
            bail!("--nodes: {id} twice");
        }
        nodes.push(id);
    }
    Ok(nodes)
}

/// The drives on an in-memory bus, bridged to one UDP socket ([`UdpDrives`]) that hears `peers` (or anyone,
/// learning them, with `learn`).
fn emulate(
    bind: SocketAddr,
    list: &str,
    peers: &[SocketAddr],
    learn: bool,
    limit: Option<Duration>,
) -> anyhow::Result<()> {
    let ids = parse_nodes(list)?;
    if peers.is_empty() && !learn {
        bail!(
            "whom do the drives answer? name the master with --peer ADDR:PORT, or hear anyone with --learn-peers"
        );
    }
    let mut udp = UdpBus::with_peers(bind, peers)?;
    udp.learn_peers(learn);
    let addr = udp.local_addr()?;
    let mut drives = UdpDrives::new(udp, ids.iter().map(|id| DriveEmulatorConfig::new(*id)))?;
    errln!("CiA 402 drives {list} on UDP {addr} (tandem canopen scan --udp-peer {addr})");
    let clock = MonotonicClock::new();
    let interrupted = interrupt_flag();
    let began = clock.now();
    let end = limit.map(|l| began + l);
    // The drives' deadlines pace the loop (`docs/protocols/canopen.md` §1.4); the stop flag is
    // looked at least this often in case Ctrl-C reaches another thread than this one.
    let mut look = began;
    while !interrupted.load(Ordering::Acquire) {
        let now = clock.now();
        if end.is_some_and(|e| now >= e) {
            break;
        }
        drives.pump(now)?;
        while look <= now {
            look += STOP_LOOK;
        }
        drives.wait(&clock, end.map_or(look, |e| e.min(look)))?;
    }
    let stats = drives.udp().stats();
    errln!(
        "stopped: {} frames received, {} sent, {} malformed, {} from strangers dropped",
        stats.received,
        stats.sent,
        stats.malformed,
        stats.foreign
    );
    Ok(())
}
