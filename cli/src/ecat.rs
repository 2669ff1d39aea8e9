//! `tandem ecat`: list the SubDevices of an EtherCAT line, or emulate CiA 402 CSV drives on a
//! network interface.
// The emulator runs on the wall clock here; the libraries never read it.
#![allow(clippy::disallowed_methods)]

use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tandem_cli::sdo_value::{ObjectAddress, SdoCommand, hex, show_read};
use tandem_ethercat::{
    EthercatBaseConfig, SubDeviceInfo, Transport, scan, sdo_download, sdo_upload,
};
use tandem_ethercat_emulator::{CsvDriveConfig, EmulatedChain, RawEthernet, serve_raw_idle};
use tandem_hal::{Clock, MonotonicClock};

use crate::args::run_seconds;
use crate::drone::interrupt_flag;
use crate::out::{errln, outln};

/// The longest `--timeout-ms`: a minute, ms.
const MAX_TIMEOUT_MS: u64 = 60_000;

/// How long the emulator blocks in one receive, so that it sees Ctrl-C promptly.
const RECEIVE_TIMEOUT: Duration = Duration::from_millis(50);

/// How often the emulated drives' time moves on without frames (SM watchdog, wheels).
const IDLE_TICK: Duration = Duration::from_millis(1);

/// `tandem ecat` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum EcatCommand {
    /// Discover the line: each SubDevice's position, address, identity, name, state (the
    /// scan leaves them in PRE-OP) and the SM watchdog its registers hold. Needs root or
    /// CAP_NET_RAW.
    Scan {
        /// The network interface of the EtherCAT line.
        #[arg(long, value_name = "IFACE")]
        iface: String,
        /// How long each frame may take to come back, ms, 1..=60000 (ethercrab's default 30;
        /// more for a slow or emulated line).
        #[arg(long, default_value_t = 30, value_name = "MS",
              value_parser = clap::value_parser!(u64).range(1..=MAX_TIMEOUT_MS))]
        timeout_ms: u64,
        /// Static DC drift-compensation frames during discovery.
        #[arg(long, default_value_t = 100, value_name = "N")]
        dc_iterations: u32,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Read or write one object of one SubDevice by CoE SDO, after discovering the line (it is
    /// left in PRE-OP, where drives take their configuration): `tandem ecat sdo write --iface
    /// IF 0x6085 --type u32 4000000`. Writes are 1, 2 or 4 bytes (ethercrab writes expedited
    /// transfers only). Needs root or CAP_NET_RAW.
    #[command(subcommand)]
    Sdo(SdoCommand<SdoTarget>),
    /// Answer as a chain of emulated CiA 402 CSV drives on a network interface (one end of a
    /// veth pair, the master on the other), until Ctrl-C. Needs root or CAP_NET_RAW.
    Emulate {
        /// The network interface to answer on.
        #[arg(long, value_name = "IFACE")]
        iface: String,
        /// How many drives.
        #[arg(long, default_value_t = 3, value_name = "N")]
        drives: usize,
        /// Vendor id of every drive (default Elmo).
        #[arg(long, default_value = "0x9a", value_parser = parse_u32, value_name = "ID")]
        vendor_id: u32,
        /// Product code of every drive (default Elmo Gold).
        #[arg(long, default_value = "0x30924", value_parser = parse_u32, value_name = "CODE")]
        product_code: u32,
        /// The drives advertise no distributed clock (the master runs them free).
        #[arg(long, conflicts_with = "sync0_required")]
        no_dc: bool,
        /// The drives refuse OP unless DC SYNC0 is configured (AL status code 0x0030), as many
        /// real servo drives do in the cyclic synchronous modes.
        #[arg(long)]
        sync0_required: bool,
        /// Stop after this many seconds.
        #[arg(long = "for", value_name = "SECONDS", value_parser = run_seconds)]
        run_for: Option<Duration>,
    },
}

/// Which object of which SubDevice.
#[derive(Debug, clap::Args)]
pub struct SdoTarget {
    /// The network interface of the EtherCAT line.
    #[arg(long, value_name = "IFACE")]
    iface: String,
    /// The SubDevice's position in the chain, from 0 (as `tandem ecat scan` lists them).
    #[arg(long, default_value_t = 0, value_name = "N")]
    position: usize,
    /// The object: `INDEX[:SUB]`, decimal or 0x-hexadecimal (`0x1018:2`; SUB defaults to 0).
    object: ObjectAddress,
    /// How long each frame may take to come back, ms, 1..=60000.
    #[arg(long, default_value_t = 30, value_name = "MS",
          value_parser = clap::value_parser!(u64).range(1..=MAX_TIMEOUT_MS))]
    timeout_ms: u64,
}

impl SdoTarget {
    fn config(&self) -> EthercatBaseConfig {
        let mut config = EthercatBaseConfig::default();
        config.interface.clone_from(&self.iface);
        config.dc_sync_iterations = 0;
        config.pdu_timeout = Duration::from_millis(self.timeout_ms).as_secs_f64();
        config
    }
}

fn sdo(command: SdoCommand<SdoTarget>) -> anyhow::Result<()> {
    let clock = MonotonicClock::new();
    match command {
        SdoCommand::Read {
            target,
            value_type,
            json,
        } => {
            let object = target.object;
            let bytes = sdo_upload(
                Transport::Interface(target.iface.clone()),
                &clock,
                &target.config(),
                target.position,
                object.index,
                object.sub,
            )
            .with_context(|| {
                format!(
                    "reading {object} of SubDevice {} on {}",
                    target.position, target.iface
                )
            })?;
            let owner = ("position", target.position as u64);
            let shown =
                show_read(owner, object, value_type, &bytes, json).map_err(anyhow::Error::msg)?;
            outln!("{shown}")?;
            Ok(())
        }
        SdoCommand::Write {
            target,
            value_type,
            value,
        } => {
            let object = target.object;
            let bytes = value_type
                .encode(&value)
                .map_err(|e| anyhow::anyhow!("VALUE: {e}"))?;
            sdo_download(
                Transport::Interface(target.iface.clone()),
                &clock,
                &target.config(),
                target.position,
                object.index,
                object.sub,
                &bytes,
            )
            .with_context(|| {
                format!(
                    "writing {object} of SubDevice {} on {}",
                    target.position, target.iface
                )
            })?;
            errln!("{object} <- {} ({})", value.trim(), hex(&bytes));
            Ok(())
        }
    }
}

/// What the emulated drives are.
struct EmulatedDrives {
    count: usize,
    vendor_id: u32,
    product_code: u32,
    dc: bool,
    sync0_required: bool,
}

/// A u32 in decimal or 0x-hexadecimal.
fn parse_u32(text: &str) -> Result<u32, String> {
    let parsed = match text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
        Some(hex) => u32::from_str_radix(hex, 16),
        None => text.parse(),
    };
    parsed.map_err(|e| format!("`{text}` is not a u32: {e}"))
}

/// Runs a `tandem ecat` subcommand.
pub fn run(command: EcatCommand) -> anyhow::Result<()> {
    match command {
        EcatCommand::Scan {
            iface,
            timeout_ms,
            dc_iterations,
            json,
        } => {
            let mut config = EthercatBaseConfig::default();
            config.interface.clone_from(&iface);
            config.dc_sync_iterations = dc_iterations;
            config.pdu_timeout = Duration::from_millis(timeout_ms).as_secs_f64();
            let clock = MonotonicClock::new();
            let found = scan(Transport::Interface(iface.clone()), &clock, &config)
                .with_context(|| format!("scanning {iface}"))?;
            print_subdevices(&iface, &LinkState::of(&iface), &found, json)
        }
        EcatCommand::Sdo(command) => sdo(command),
        EcatCommand::Emulate {
            iface,
            drives,
            vendor_id,
            product_code,
            no_dc,
            sync0_required,
            run_for,
        } => emulate(
            &iface,
            &EmulatedDrives {
                count: drives,
                vendor_id,
                product_code,
                dc: !no_dc,
                sync0_required,
            },
            run_for,
        ),
    }
}

/// The link of the scanned interface as the kernel reports it (`/sys/class/net/IFACE`), so
/// that an empty answer tells a cable or link problem from a line without SubDevices.
#[derive(Debug, serde::Serialize)]
struct LinkState {
    /// RFC 2863 operational state: "up", "down", "lowerlayerdown", "unknown" ...
    operstate: String,
    /// Whether the physical layer has a carrier; `None` where the kernel does not say (the
    /// interface is administratively down).
    carrier: Option<bool>,
}

impl LinkState {
    fn of(iface: &str) -> LinkState {
        let read = |file: &str| {
            std::fs::read_to_string(format!("/sys/class/net/{iface}/{file}"))
                .ok()
                .map(|s| s.trim().to_owned())
        };
        LinkState {
            operstate: read("operstate").unwrap_or_else(|| "unknown".to_owned()),
            carrier: read("carrier").and_then(|c| match c.as_str() {
                "1" => Some(true),
                "0" => Some(false),
                _ => None,
            }),
        }
    }
}

impl std::fmt::Display for LinkState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let carrier = match self.carrier {
            Some(true) => "carrier",
            Some(false) => "no carrier",
            None => "carrier unknown",
        };
        write!(f, "link {}, {carrier}", self.operstate)
    }
}

/// What `tandem ecat scan --json` prints.
#[derive(serde::Serialize)]
struct ScanReport<'a> {
    iface: &'a str,
    link: &'a LinkState,
    subdevices: &'a [SubDeviceInfo],
}

fn print_subdevices(
    iface: &str,
    link: &LinkState,
    found: &[SubDeviceInfo],
    json: bool,
) -> anyhow::Result<()> {
    if json {
        let report = ScanReport {
            iface,
            link,
            subdevices: found,
        };
        outln!("{}", serde_json::to_string_pretty(&report)?)?;
        return Ok(());
    }
    if found.is_empty() {
        outln!("no SubDevice answered on {iface} ({link})")?;
    }
    for d in found {
        outln!(
            "{:2}  address {:#06x}  alias {:#06x}  vendor {:#010x}  product {:#010x}  revision {:#010x}  serial {:#010x}  {:7}  {}{}  {}",
            d.index,
            d.address,
            d.alias,
            d.vendor_id,
            d.product_code,
            d.revision,
            d.serial,
            d.state,
            d.name,
            match (d.dc, d.dc_sync0) {
                (_, true) => "  [DC, SYNC0]",
                (true, false) => "  [DC reference only]",
                (false, false) => "",
            },
            watchdog(d)
        )?;
    }
    Ok(())
}

/// The SM watchdog as a scan line shows it: `SM watchdog 100.0 ms`, with whether the output
/// sync manager triggers it once the master has configured one.
fn watchdog(d: &SubDeviceInfo) -> String {
    let trigger = match d.sm_watchdog_trigger {
        Some(true) => ", triggered by the outputs",
        Some(false) => ", not triggered by the outputs",
        None => "",
    };
    match d.sm_watchdog_ns {
        Some(ns) => format!("SM watchdog {:.1} ms{trigger}", ns as f64 / 1e6),
        None => format!("SM watchdog off{trigger}"),
    }
}

fn emulate(iface: &str, emulated: &EmulatedDrives, limit: Option<Duration>) -> anyhow::Result<()> {
    let &EmulatedDrives {
        count: drives,
        vendor_id,
        product_code,
        dc,
        sync0_required,
    } = emulated;
    if drives == 0 || drives > 64 {
        bail!("--drives: {drives} is outside 1 to 64");
    }
    let configs = (1..=drives)
        .map(|serial| CsvDriveConfig {
            vendor_id,
            product_code,
            serial: u32::try_from(serial).unwrap_or(u32::MAX),
            dc,
            sync0_required,
            ..CsvDriveConfig::default()
        })
        .collect();
    let chain = RefCell::new(EmulatedChain::new(configs));
    let mut link = RawEthernet::open(iface, RECEIVE_TIMEOUT)
        .with_context(|| format!("opening {iface} for the emulated drives"))?;
    errln!(
        "{drives} emulated CiA 402 CSV drives on {iface} (vendor {vendor_id:#x}, product {product_code:#x}, {}); \
         tandem ecat scan --iface <the other end>",
        match (dc, sync0_required) {
            (false, _) => "no DC",
            (true, false) => "DC SYNC0 optional",
            (true, true) => "DC SYNC0 required for OP",
        }
    );
    let stop = Arc::new(AtomicBool::new(false));
    let interrupted = interrupt_flag();
    let watchdog = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || {
            let began = Instant::now();
            while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l)
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            stop.store(true, Ordering::Release);
        })
    };
    let clock = MonotonicClock::new();
    // Between frames the drives' time runs on too, on absolute ticks: a master gone silent
    // trips their SM watchdog within one tick of its expiry (ethercat.md §3.8).
    let stats = serve_raw_idle(
        &mut link,
        &stop,
        &clock,
        IDLE_TICK,
        |frame| chain.borrow_mut().process(frame, clock.now()),
        |now| chain.borrow_mut().advance(now),
    )?;
    let _ = watchdog.join();
    errln!("{stats:?}; chain {:?}", chain.borrow().stats());
    Ok(())
}
