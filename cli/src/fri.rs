//! `tandem fri`: bring up a KUKA LWR 4+ on FRI (or emulate its KRC).
// The CLI paces the emulator and its status lines on the wall clock; the drivers never read it.
#![allow(clippy::disallowed_methods)]

use std::io::BufRead;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde_json::json;
use tandem_fri::codec::{FriControl, FriQuality};
use tandem_fri::{FriRemote, FriRemoteConfig, FriRemoteHandle};
use tandem_hal::{Clock, JointArm, LinkMode, LinkQuality, MonotonicClock};
use tandem_krc_emulator::{KrcEmulator, KrcEmulatorConfig};

use crate::drone::interrupt_flag;

/// `tandem fri` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum FriCommand {
    /// Run a KRC emulator with a simulated LWR 4+; KRL's friOpen/friStart/friStop/friClose are
    /// typed on standard input (`open [MS]`, `start`, `stop`, `close`, `power on|off`,
    /// `control position|joint|cartesian`, `status`, `quit`).
    Emulate(EmulateArgs),
    /// A remote that only mirrors: prints the interface state, quality, statistics and joints.
    Monitor {
        #[command(flatten)]
        remote: RemoteArgs,
        /// Print JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// A remote that holds the arm where it is once the KRC is in command mode: the first
    /// bring-up step on a real robot.
    Hold {
        #[command(flatten)]
        remote: RemoteArgs,
    },
}

/// The remote's side.
#[derive(Debug, Clone, clap::Args)]
pub struct RemoteArgs {
    /// A rig file whose `[arm.fri]` section describes the remote.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The local UDP port the KRC sends to (default 49938).
    #[arg(long, value_name = "PORT")]
    port: Option<u16>,
    /// The KRC's address; datagrams from others are ignored (default 192.168.0.20).
    #[arg(long, value_name = "IP")]
    krc: Option<IpAddr>,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long = "for", value_name = "SECONDS")]
    run_for: Option<f64>,
    /// Seconds between status lines.
    #[arg(long, default_value_t = 0.5, value_name = "SECONDS")]
    every: f64,
}

/// `tandem fri emulate` arguments.
#[derive(Debug, clap::Args)]
pub struct EmulateArgs {
    /// The FRI cycle, ms (1 to 100).
    #[arg(long, default_value_t = 1, value_name = "MS")]
    cycle_ms: u32,
    /// The KRC's own UDP port (0: any free port).
    #[arg(long, default_value_t = 49939, value_name = "PORT")]
    port: u16,
    /// The address to bind.
    #[arg(long, default_value = "127.0.0.1", value_name = "IP")]
    bind: IpAddr,
    /// Where the measurements go: the remote's address and port.
    #[arg(long, default_value = "127.0.0.1:49938", value_name = "ADDR:PORT")]
    remote: SocketAddr,
    /// Call friOpen at start.
    #[arg(long)]
    open: bool,
    /// Call friStart as soon as the quality allows it (implies --open).
    #[arg(long)]
    start: bool,
    /// Stop after this many seconds (default: until `quit`, end of input or Ctrl-C).
    #[arg(long = "for", value_name = "SECONDS")]
    run_for: Option<f64>,
}

/// Runs a `tandem fri` subcommand.
pub fn run(command: FriCommand) -> anyhow::Result<()> {
    match command {
        FriCommand::Emulate(args) => emulate(&args),
        FriCommand::Monitor { remote, json } => monitor(&remote, json),
        FriCommand::Hold { remote } => hold(&remote),
    }
}

fn duration(value: Option<f64>, flag: &str) -> anyhow::Result<Option<Duration>> {
    match value {
        None => Ok(None),
        Some(v) if v.is_finite() && v >= 0.0 => Ok(Some(Duration::from_secs_f64(v))),
        Some(v) => bail!("{flag}: `{v}` is not a number of seconds"),
    }
}

/// One line of standard input, as a KRL call.
enum KrlCall {
    Open(Duration),
    Start,
    Stop,
    Close,
    Power(bool),
    Control(FriControl),
    Status,
    Quit,
}

fn parse_call(line: &str, cycle: Duration) -> Result<KrlCall, String> {
    let words: Vec<&str> = line.split_whitespace().collect();
    match words.as_slice() {
        ["open"] => Ok(KrlCall::Open(cycle)),
        ["open", ms] => ms
            .parse::<u64>()
            .map(|ms| KrlCall::Open(Duration::from_millis(ms)))
            .map_err(|_| format!("open: `{ms}` is not a number of milliseconds")),
        ["start"] => Ok(KrlCall::Start),
        ["stop"] => Ok(KrlCall::Stop),
        ["close"] => Ok(KrlCall::Close),
        ["power", "on"] => Ok(KrlCall::Power(true)),
        ["power", "off"] => Ok(KrlCall::Power(false)),
        ["control", "position"] => Ok(KrlCall::Control(FriControl::Position)),
        ["control", "joint"] => Ok(KrlCall::Control(FriControl::JointImpedance)),
        ["control", "cartesian"] => Ok(KrlCall::Control(FriControl::CartesianImpedance)),
        ["status"] => Ok(KrlCall::Status),
        ["quit"] | ["exit"] => Ok(KrlCall::Quit),
        _ => Err(format!(
            "unknown command `{line}`: open [MS], start, stop, close, power on|off, control position|joint|cartesian, status, quit"
        )),
    }
}

fn emulator_status(krc: &KrcEmulator) -> String {
    let s = krc.statistics();
    format!(
        "state {} quality {} answer rate {:.3} latency {:.2} ms jitter {:.2} ms miss rate {:.3} misses {}",
        krc.state().as_str(),
        krc.quality().as_str(),
        s.answer_rate,
        f64::from(s.latency) * 1e3,
        f64::from(s.jitter) * 1e3,
        s.miss_rate,
        s.miss_counter
    )
}

fn emulate(args: &EmulateArgs) -> anyhow::Result<()> {
    if !(1..=100).contains(&args.cycle_ms) {
        bail!("--cycle-ms: {} is outside FRI's 1 to 100 ms", args.cycle_ms);
    }
    let cycle = Duration::from_millis(u64::from(args.cycle_ms));
    let limit = duration(args.run_for, "--for")?;
    let mut config = KrcEmulatorConfig::default();
    config.bind = args.bind;
    config.port = args.port;
    config.remote = args.remote;
    config.cycle = cycle.as_secs_f64();
    let clock = MonotonicClock::new();
    let mut krc = KrcEmulator::bind(&config, clock.now()).context("starting the KRC emulator")?;
    eprintln!(
        "KRC emulator on {} (UDP), measurements to {} every {} ms; type open, start, stop, close, status, quit",
        krc.local_addr(),
        args.remote,
        args.cycle_ms
    );
    let (calls, inbox) = mpsc::channel::<String>();
    std::thread::Builder::new()
        .name("stdin".to_string())
        .spawn(move || {
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                if calls.send(line).is_err() {
                    break;
                }
            }
        })
        .context("reading standard input")?;
    if args.open || args.start {
        let state = krc.fri_open(cycle, clock.now())?;
        eprintln!("friOpen: {}", state.as_str());
    }
    let mut start_pending = args.start;
    let interrupted = interrupt_flag();
    let began = Instant::now();
    let mut last_events = krc.events().len();
    loop {
        if interrupted.load(Ordering::Acquire) || limit.is_some_and(|l| began.elapsed() >= l) {
            break;
        }
        let now = clock.now();
        krc.pump(now).context("running the KRC emulator")?;
        if start_pending
            && krc.quality().at_least(FriQuality::Ok)
            && let Ok(state) = krc.fri_start(now)
        {
            eprintln!("friStart: {}", state.as_str());
            start_pending = false;
        }
        while let Ok(line) = inbox.try_recv() {
            let line = line.trim();
            if line.is_empty() {
                continue;
            }
            let now = clock.now();
            let outcome = match parse_call(line, cycle) {
                Ok(KrlCall::Open(c)) => krc
                    .fri_open(c, now)
                    .map(|s| format!("friOpen: {}", s.as_str())),
                Ok(KrlCall::Start) => krc
                    .fri_start(now)
                    .map(|s| format!("friStart: {}", s.as_str())),
                Ok(KrlCall::Stop) => krc.fri_stop().map(|s| format!("friStop: {}", s.as_str())),
                Ok(KrlCall::Close) => krc.fri_close().map(|s| format!("friClose: {}", s.as_str())),
                Ok(KrlCall::Power(on)) => {
                    krc.set_power(on);
                    Ok(format!("drives {}", if on { "on" } else { "off" }))
                }
                Ok(KrlCall::Control(control)) => krc
                    .set_control(control)
                    .map(|()| format!("control {}", control.as_str())),
                Ok(KrlCall::Status) => Ok(emulator_status(&krc)),
                Ok(KrlCall::Quit) => return Ok(()),
                Err(message) => {
                    println!("{message}");
                    continue;
                }
            };
            match outcome {
                Ok(text) => println!("{text}"),
                Err(error) => println!("error: {error}"),
            }
        }
        let events = krc.events();
        for event in events.iter().skip(last_events.min(events.len())) {
            println!("{event}");
        }
        last_events = events.len();
        // Wake up for the remote's answers as they arrive, not only for the next send: the
        // KRC stamps an answer when it reads it.
        let wait = krc
            .next_deadline()
            .saturating_duration_since(clock.now())
            .min(Duration::from_millis(5));
        if !wait.is_zero() {
            krc.wait_for_datagram(wait)
                .context("waiting for the remote")?;
        }
    }
    eprintln!("{}", emulator_status(&krc));
    Ok(())
}

impl RemoteArgs {
    fn remote_config(&self) -> anyhow::Result<FriRemoteConfig> {
        let mut config = match &self.config {
            Some(path) => tandem_rig::RigConfig::load(path)?.arm.fri,
            None => FriRemoteConfig::default(),
        };
        if let Some(port) = self.port {
            config.port = port;
        }
        if let Some(krc) = self.krc {
            config.krc_address = krc;
        }
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("[arm.fri] {e}"))?;
        Ok(config)
    }

    fn start(&self) -> anyhow::Result<(FriRemoteHandle, Option<Duration>, Duration)> {
        let config = self.remote_config()?;
        let limit = duration(self.run_for, "--for")?;
        let every = duration(Some(self.every), "--every")?.unwrap_or(Duration::from_millis(500));
        let remote = FriRemote::connect(&config, MonotonicClock::new())?.spawn()?;
        eprintln!(
            "FRI remote on {}, waiting for the KRC at {} (KRL: friOpen)",
            remote.local_addr(),
            config.krc_address
        );
        Ok((remote, limit, every.max(Duration::from_millis(10))))
    }
}

fn status_json(remote: &mut FriRemoteHandle) -> serde_json::Value {
    let state = remote.state();
    let (statistics, stats, control) = remote.with(|s| (s.statistics(), s.stats(), s.control()));
    json!({
        "link": state.as_ref().ok().map(|s| json!({
            "mode": format!("{:?}", s.link.mode).to_lowercase(),
            "quality": format!("{:?}", s.link.quality).to_lowercase(),
            "powered": s.link.powered,
        })),
        "error": state.as_ref().err().map(ToString::to_string),
        "control": control.map(|(c, flags)| json!({ "mode": c.as_str(), "flags": flags.names().collect::<Vec<_>>() })),
        "statistics": statistics,
        "measured_deg": state.as_ref().ok().map(|s| s.measured.map(f64::to_degrees)),
        "commanded_deg": state.as_ref().ok().map(|s| s.commanded.map(f64::to_degrees)),
        "torque_nm": state.as_ref().ok().map(|s| s.torque),
        "counters": stats,
    })
}

fn print_line(report: &serde_json::Value) {
    let link = &report["link"];
    if link.is_null() {
        println!("{}", report["error"].as_str().unwrap_or("no link"));
        return;
    }
    let joints: Vec<String> = report["measured_deg"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|v| format!("{:7.2}", v.as_f64().unwrap_or(0.0)))
                .collect()
        })
        .unwrap_or_default();
    let s = &report["statistics"];
    println!(
        "{} {} drives {} | answer {:.3} latency {:.2} ms miss {} | q [{}] deg",
        link["mode"].as_str().unwrap_or("?"),
        link["quality"].as_str().unwrap_or("?"),
        if link["powered"].as_bool() == Some(true) {
            "on"
        } else {
            "off"
        },
        s["answer_rate"].as_f64().unwrap_or(0.0),
        s["latency"].as_f64().unwrap_or(0.0) * 1e3,
        s["miss_counter"],
        joints.join(" ")
    );
}

/// Runs `each` every `every` until Ctrl-C or `limit`.
fn every_tick(limit: Option<Duration>, every: Duration, mut each: impl FnMut()) {
    let interrupted = interrupt_flag();
    let began = Instant::now();
    while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l) {
        each();
        std::thread::sleep(every);
    }
}

fn monitor(args: &RemoteArgs, json: bool) -> anyhow::Result<()> {
    let (mut remote, limit, every) = args.start()?;
    every_tick(limit, every, || {
        let report = status_json(&mut remote);
        if json {
            println!("{report}");
        } else {
            print_line(&report);
        }
    });
    let stats = remote.stats();
    eprintln!(
        "{} measurements answered, {} lost, {} malformed, {} foreign",
        stats.measurements, stats.lost, stats.malformed, stats.foreign
    );
    Ok(())
}

fn hold(args: &RemoteArgs) -> anyhow::Result<()> {
    let (mut remote, limit, every) = args.start()?;
    let mut held: Option<[f64; 7]> = None;
    let mut last_mode = None;
    let interrupted = interrupt_flag();
    let began = Instant::now();
    let mut next_line = Instant::now();
    // Renew the target every millisecond or so: cheap, and a fresh target after every
    // reconnect.
    while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l) {
        if let Ok(state) = remote.state() {
            let commanding = state.link.mode == LinkMode::Command
                && state.link.powered
                && state.link.quality >= LinkQuality::Ok;
            if commanding {
                let target = *held.get_or_insert(state.measured);
                if let Err(error) = remote.command_positions(target) {
                    eprintln!("hold refused: {error}");
                }
            } else {
                held = None;
            }
            if last_mode != Some((state.link.mode, commanding)) {
                last_mode = Some((state.link.mode, commanding));
                eprintln!(
                    "link {:?}{}",
                    state.link.mode,
                    if commanding {
                        ": holding the arm where it is"
                    } else {
                        ": mirroring the KRC"
                    }
                );
            }
        }
        if Instant::now() >= next_line {
            print_line(&status_json(&mut remote));
            next_line += every;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}
