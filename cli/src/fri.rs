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
use tandem_fri::codec::{FriControl, FriQuality, FriState};
use tandem_fri::handshake::{
    KRL_ACK_COMMAND, KRL_ACK_INDEX, KRL_ACK_MONITOR, KRL_REQUEST_INDEX, KRL_REQUEST_MONITOR,
};
use tandem_fri::{FriError, FriRemote, FriRemoteConfig, FriRemoteHandle};
use tandem_hal::{Clock, JointArm, LinkMode, LinkQuality, MonotonicClock};
use tandem_krc_emulator::{KrcEmulator, KrcEmulatorConfig, KrcEventKind};

use crate::args::{run_seconds, seconds_in};
use crate::drone::interrupt_flag;
use crate::out::{errln, outln};

/// How long the safe stop of `tandem fri hold` waits for the KRL program to take the arm back
/// (`friStop`): a few hundred cycles of the longest FRI cycle.
const SAFE_STOP_TIMEOUT: Duration = Duration::from_secs(2);

/// The interval between status lines: 0.01 to 3600 s.
fn status_interval(text: &str) -> Result<Duration, String> {
    seconds_in(text, 0.01, 3_600.0)
}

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
    #[arg(long = "for", value_name = "SECONDS", value_parser = run_seconds)]
    run_for: Option<Duration>,
    /// Seconds between status lines (0.01 to 3600).
    #[arg(long, default_value = "0.5", value_name = "SECONDS", value_parser = status_interval)]
    every: Duration,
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
    #[arg(long = "for", value_name = "SECONDS", value_parser = run_seconds)]
    run_for: Option<Duration>,
}

/// Runs a `tandem fri` subcommand.
pub fn run(command: FriCommand) -> anyhow::Result<()> {
    match command {
        FriCommand::Emulate(args) => emulate(&args),
        FriCommand::Monitor { remote, json } => monitor(&remote, json),
        FriCommand::Hold { remote } => hold(&remote),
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
    let d = krc.stats().drops;
    format!(
        "state {} quality {} answer rate {:.3} latency {:.2} ms jitter {:.2} ms miss rate {:.3} misses {}; dropped: wrong size {} wrong id {} wrong packet size {} late {} foreign {} while off {}",
        krc.state().as_str(),
        krc.quality().as_str(),
        s.answer_rate,
        f64::from(s.latency) * 1e3,
        f64::from(s.jitter) * 1e3,
        s.miss_rate,
        s.miss_counter,
        d.wrong_size,
        d.wrong_id,
        d.wrong_packet_size,
        d.late,
        d.foreign,
        d.while_off
    )
}

fn emulate(args: &EmulateArgs) -> anyhow::Result<()> {
    if !(1..=100).contains(&args.cycle_ms) {
        bail!("--cycle-ms: {} is outside FRI's 1 to 100 ms", args.cycle_ms);
    }
    let cycle = Duration::from_millis(u64::from(args.cycle_ms));
    let limit = args.run_for;
    let mut config = KrcEmulatorConfig::default();
    config.bind = args.bind;
    config.port = args.port;
    config.remote = args.remote;
    config.cycle = cycle.as_secs_f64();
    let clock = MonotonicClock::new();
    let mut krc = KrcEmulator::bind(&config, clock.now()).context("starting the KRC emulator")?;
    errln!(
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
        errln!("friOpen: {}", state.as_str());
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
            errln!("friStart: {}", state.as_str());
            start_pending = false;
        }
        if let Some(text) = krl_handshake(&mut krc) {
            outln!("{text}")?;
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
                    outln!("{message}")?;
                    continue;
                }
            };
            match outcome {
                Ok(text) => outln!("{text}")?,
                Err(error) => outln!("error: {error}")?,
            }
        }
        let events = krc.events();
        for event in events.iter().skip(last_events.min(events.len())) {
            // The first drop of each cause goes to stderr too, as a KRC's message window
            // shows it (`docs/protocols/fri.md` §2.7).
            if matches!(event.kind, KrcEventKind::Dropped { .. }) {
                errln!("{event}");
            }
            outln!("{event}")?;
        }
        last_events = events.len();
        // Wake up for the remote's answers as they arrive, not only for the next send: the
        // KRC stamps an answer when it reads it.
        // On an absolute deadline, so that a late wake does not stretch the FRI cycle; at
        // most 5 ms ahead, to read standard input.
        let deadline = krc.next_deadline().min(now + Duration::from_millis(5));
        krc.wait_for_datagram(&clock, deadline)
            .context("waiting for the remote")?;
    }
    errln!("{}", emulator_status(&krc));
    Ok(())
}

/// The part of tandem's KRL program (`docs/protocols/fri.md` §2.4) the emulator runs by itself:
/// a remote's request for monitor mode is a `friStop`, and the acknowledgement follows the
/// state. Command mode stays the operator's call (`start`, `--start`). What was done, if
/// anything.
fn krl_handshake(krc: &mut KrcEmulator) -> Option<String> {
    let request = krc.krl_from_remote().int.get(KRL_REQUEST_INDEX).copied();
    let done = if request == Some(KRL_REQUEST_MONITOR) && krc.state() == FriState::Command {
        krc.fri_stop().ok().map(|s| {
            format!(
                "friStop: {} (the remote asked for monitor mode)",
                s.as_str()
            )
        })
    } else {
        None
    };
    let ack = match krc.state() {
        FriState::Command => KRL_ACK_COMMAND,
        FriState::Monitor => KRL_ACK_MONITOR,
        _ => 0,
    };
    if let Some(slot) = krc.krl_to_remote().int.get_mut(KRL_ACK_INDEX) {
        *slot = ack;
    }
    done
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
        let remote = FriRemote::connect(&config, MonotonicClock::new())?.spawn()?;
        errln!(
            "FRI remote on {}, waiting for the KRC at {} (KRL: friOpen)",
            remote.local_addr(),
            config.krc_address
        );
        Ok((remote, self.run_for, self.every))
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

fn print_line(report: &serde_json::Value) -> anyhow::Result<()> {
    let link = &report["link"];
    if link.is_null() {
        outln!("{}", report["error"].as_str().unwrap_or("no link"))?;
        return Ok(());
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
    outln!(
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
    )?;
    Ok(())
}

/// Runs `each` every `every` until Ctrl-C (or SIGTERM, SIGHUP) or `limit`, or its first
/// error.
fn every_tick(
    limit: Option<Duration>,
    every: Duration,
    mut each: impl FnMut() -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let interrupted = interrupt_flag();
    let began = Instant::now();
    while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l) {
        each()?;
        std::thread::sleep(every);
    }
    Ok(())
}

fn monitor(args: &RemoteArgs, json: bool) -> anyhow::Result<()> {
    interrupt_flag();
    let (mut remote, limit, every) = args.start()?;
    every_tick(limit, every, || {
        let report = status_json(&mut remote);
        if json {
            outln!("{report}")?;
            Ok(())
        } else {
            print_line(&report)
        }
    })?;
    let stats = remote.stats();
    errln!(
        "{} measurements answered, {} lost, {} malformed, {} foreign, {} bad setpoints held over",
        stats.measurements,
        stats.lost,
        stats.malformed,
        stats.foreign,
        stats.bad_setpoints
    );
    Ok(())
}

/// The remote of `tandem fri hold`, which takes the arm's safe stop with it: when dropped
/// (the run's end, an error, a signal, a closed terminal, a panic), it holds the position the
/// remote last sent and asks the KRL program for monitor mode (`docs/protocols/fri.md` §2.4),
/// waiting up to [`SAFE_STOP_TIMEOUT`] for the KRC to take the arm back; then the remote's
/// I/O thread stops.
struct SafeStop {
    remote: FriRemoteHandle,
}

impl Drop for SafeStop {
    fn drop(&mut self) {
        // The target stays the held position: the answers keep holding while the KRL
        // program switches over.
        self.remote.with(|s| {
            if let Some(slot) = s.krl_out().int.get_mut(KRL_REQUEST_INDEX) {
                *slot = KRL_REQUEST_MONITOR;
            }
        });
        let began = Instant::now();
        loop {
            match self.remote.state() {
                Ok(state) if state.link.mode != LinkMode::Command => {
                    errln!(
                        "safe stop: the KRC is in {:?} mode and holds the arm itself",
                        state.link.mode
                    );
                    return;
                }
                Ok(_) => {}
                Err(FriError::NotConnected { .. }) => {
                    errln!("safe stop: the KRC never connected, nothing to stop");
                    return;
                }
                Err(error) => {
                    errln!("safe stop: no state after asking for monitor mode: {error}");
                    return;
                }
            }
            if began.elapsed() >= SAFE_STOP_TIMEOUT {
                errln!(
                    "safe stop: still in command mode after {:.1} s; the arm was held until the remote stopped, and the KRC falls back to monitor mode without answers",
                    SAFE_STOP_TIMEOUT.as_secs_f64()
                );
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
}

fn hold(args: &RemoteArgs) -> anyhow::Result<()> {
    // Before the remote starts, so that no signal finds the arm held without its safe stop.
    let interrupted = interrupt_flag();
    let (remote, limit, every) = args.start()?;
    let mut guard = SafeStop { remote };
    let remote = &mut guard.remote;
    let limits = remote.limits();
    let mut held: Option<[f64; 7]> = None;
    let mut last_mode = None;
    let mut refused_target = false;
    let began = Instant::now();
    let mut next_line = Instant::now();
    // Renew the target every millisecond or so: cheap, and a fresh target after every
    // reconnect.
    while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l) {
        match remote.state() {
            Ok(state) => {
                let commanding = state.link.mode == LinkMode::Command
                    && state.link.powered
                    && state.link.quality >= LinkQuality::Ok;
                if !commanding {
                    held = None;
                } else if held.is_none() {
                    // A measurement that is not finite or outside the limits is no place to
                    // hold; the remote holds what it last sent until a good one comes.
                    match limits.check_positions(&state.measured) {
                        Ok(()) => {
                            held = Some(state.measured);
                            refused_target = false;
                        }
                        Err(error) if !refused_target => {
                            errln!(
                                "not holding at the measured position ({error}): waiting for the next"
                            );
                            refused_target = true;
                        }
                        Err(_) => {}
                    }
                }
                if let Some(target) = held {
                    match remote.command_positions(target) {
                        Ok(()) => {}
                        // The KRC left command mode since the state was read.
                        Err(FriError::NotCommanding { .. }) => held = None,
                        Err(error) => {
                            return Err(error).context("holding the arm");
                        }
                    }
                }
                let holding = held.is_some();
                if last_mode != Some((state.link.mode, holding)) {
                    last_mode = Some((state.link.mode, holding));
                    errln!(
                        "link {:?}{}",
                        state.link.mode,
                        if holding {
                            ": holding the arm where it is"
                        } else {
                            ": mirroring the KRC"
                        }
                    );
                }
            }
            Err(error) if held.is_some() => {
                return Err(error).context("lost the KRC while holding the arm");
            }
            // Before the KRC is in command mode, waiting for it is the job.
            Err(_) => {}
        }
        if Instant::now() >= next_line {
            print_line(&status_json(remote))?;
            next_line += every;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(())
}
