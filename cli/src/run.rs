//! `tandem run`: the whole system on the rig file's devices, real, emulated or simulated.
// The status display, the key reader and the run's own timing read the wall clock; the
// controller's cycle does not (it runs on the rig's clock).
#![allow(clippy::disallowed_methods)]

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Read, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::{Context, bail};
use serde_json::json;
use tandem_controller::runtime::OperatorPanel;
use tandem_controller::supervisor::{FaultCause, Mode};
use tandem_hal::{Clock, MonoTime};
use tandem_rig::estop::{EStopPoller, EStopStatus, EStopWatch};
use tandem_rig::{ConnectOptions, Rig, RigConfig, RigRuntime, SafeStopOptions};
use tandem_rig_emulator::{EmulateOptions, EmulatedLink, EmulatedRig};
use tandem_study::report::CsvRecorder;

use crate::args::{run_seconds, seconds_in, timeout_seconds};
use crate::drone::interrupt_flag;
use crate::out::{errln, outln};
use crate::term::RawTerminal;

/// `tandem run` arguments.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Rig configuration (default: the embedded rig, every device simulated).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Stop (safely) after this many seconds.
    #[arg(long, value_name = "SECONDS", value_parser = run_seconds)]
    duration: Option<Duration>,
    /// How long start-up waits for every device to be healthy, s.
    #[arg(long, default_value = "10", value_name = "SECONDS", value_parser = timeout_seconds)]
    connect_timeout: Duration,
    /// No status line.
    #[arg(long)]
    quiet: bool,
    /// One JSON object per second on standard output instead of the status line (and the final
    /// report as JSON).
    #[arg(long)]
    json_status: bool,
    /// Record every control cycle to a CSV file (the columns of `tandem sim --record`; the
    /// sphere's and the index's are empty).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Every device simulated: run on the simulated clock as fast as possible (needs
    /// `--duration`).
    #[arg(long, requires = "duration")]
    lockstep: bool,
    /// Land the drone after the safe stop's hover (default: on for a real drone).
    #[arg(long, overrides_with = "no_land_on_exit")]
    land_on_exit: bool,
    /// Leave the drone hovering after the safe stop.
    #[arg(long)]
    no_land_on_exit: bool,
    /// Start an emulator, in this process, for every device whose backend is not `sim` (or only
    /// for those listed: `--emulate=arm,drone`) and run the real drivers against them on
    /// loopback: the AR.Drone on UDP/TCP, the KRC on UDP, the EtherCAT chain in process (or on
    /// `--ecat-iface`), CANopen over UDP, the Falcon on a pseudo-terminal, the Haply service on a
    /// WebSocket.
    #[arg(long, value_name = "LINKS", num_args = 0..=1, default_missing_value = "all", require_equals = true)]
    emulate: Option<String>,
    /// With `--emulate`: serve the emulated EtherCAT drives on this raw interface (one end of a
    /// veth pair; `[base.ethercat] interface` names the other) instead of in process.
    #[arg(long, value_name = "IFACE", requires = "emulate")]
    ecat_iface: Option<String>,
    /// With `--emulate`: the FRI cycle the emulated KRC opens with, ms (1 to 100; a longer
    /// cycle tolerates a loaded machine).
    #[arg(long, default_value_t = 1, value_name = "MS", requires = "emulate")]
    fri_cycle_ms: u32,
    /// With `--emulate`: stop one emulator abruptly after this many seconds (`arm:3`), to see
    /// the supervisor fault and the rest of the rig stop safely.
    #[arg(long, value_name = "LINK:SECONDS", requires = "emulate", value_parser = kill_spec)]
    kill_emulator: Option<(EmulatedLink, Duration)>,
    /// Log level of the driver and controller messages on standard error (`RUST_LOG`
    /// overrides it).
    #[arg(long, default_value = "info", value_name = "LEVEL")]
    log_level: String,
    /// Also write the log to this file.
    #[arg(long, value_name = "FILE")]
    log_file: Option<PathBuf>,
}

/// What `tandem run` exits with after a run in which a fault latched.
const EXIT_FAULT: u8 = 3;
/// ... after a run whose safe stop did not complete.
const EXIT_STOP_FAILED: u8 = 4;

/// Installs the `tracing` subscriber: standard error, and `--log-file` when given.
fn init_logging(args: &RunArgs) -> anyhow::Result<()> {
    use tracing_subscriber::EnvFilter;
    let filter = match std::env::var("RUST_LOG") {
        Ok(text) if !text.trim().is_empty() => {
            EnvFilter::try_new(&text).map_err(|e| anyhow::anyhow!("RUST_LOG: `{text}`: {e}"))?
        }
        _ => EnvFilter::try_new(&args.log_level)
            .map_err(|e| anyhow::anyhow!("--log-level: `{}`: {e}", args.log_level))?,
    };
    let file = match &args.log_file {
        Some(path) => Some(Arc::new(File::create(path).with_context(|| {
            format!("--log-file: cannot create {}", path.display())
        })?)),
        None => None,
    };
    let writer = move || -> Box<dyn Write> {
        match &file {
            Some(f) => Box::new(Tee(Arc::clone(f))),
            None => Box::new(std::io::stderr()),
        }
    };
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(false)
        .try_init()
        .map_err(|e| anyhow::anyhow!("cannot install the log subscriber: {e}"))
}

/// Writes a log line to standard error and to the log file.
struct Tee(Arc<File>);

impl Write for Tee {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let _ = std::io::stderr().write_all(buf);
        (&*self.0).write_all(buf)?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        (&*self.0).flush()
    }
}

/// The operator's keys, read on their own thread. With a hardware E-stop, `r` resets only
/// once its button is released: a reset while it is held would let one cycle run before the
/// poller latches it again.
fn read_keys(panel: Arc<OperatorPanel>, estop: Option<EStopWatch>) -> anyhow::Result<()> {
    std::thread::Builder::new()
        .name("keys".to_string())
        .spawn(move || {
            let mut byte = [0u8; 1];
            let mut stdin = std::io::stdin().lock();
            while let Ok(1) = stdin.read(&mut byte) {
                match byte[0] {
                    // The E-stop latches: only `r` releases it.
                    b' ' => panel.set_estop(true),
                    b'r' | b'R' => {
                        if estop.as_ref().is_some_and(|e| e.status().pressed) {
                            errln!("\r\x1b[2KE-stop button still pressed (or its port lost): release it, then r\r");
                        } else {
                            panel.set_estop(false);
                            panel.request_reset();
                        }
                    }
                    // q, Ctrl-C and Ctrl-D in raw mode.
                    b'q' | b'Q' | 3 | 4 => {
                        panel.request_stop();
                        break;
                    }
                    _ => {}
                }
            }
        })
        .context("reading the keyboard")?;
    Ok(())
}

/// Cycle-interval statistics without allocation per cycle: a histogram of 10 µs bins up to
/// 50 ms.
struct LoopTiming {
    bins: Vec<u64>,
    count: u64,
    max: Duration,
    last: Option<MonoTime>,
}

const BIN: Duration = Duration::from_micros(10);
const BINS: usize = 5000;

impl LoopTiming {
    fn new() -> Self {
        LoopTiming {
            bins: vec![0; BINS + 1],
            count: 0,
            max: Duration::ZERO,
            last: None,
        }
    }

    fn tick(&mut self, now: MonoTime) {
        if let Some(last) = self.last {
            let interval = now.saturating_duration_since(last);
            let bin = usize::try_from(interval.as_nanos() / BIN.as_nanos())
                .unwrap_or(BINS)
                .min(BINS);
            if let Some(b) = self.bins.get_mut(bin) {
                *b += 1;
            }
            self.count += 1;
            self.max = self.max.max(interval);
        }
        self.last = Some(now);
    }

    /// The interval under which `q` of the cycles fell (upper edge of its bin).
    fn quantile(&self, q: f64) -> Duration {
        if self.count == 0 {
            return Duration::ZERO;
        }
        let wanted = (q * self.count as f64).ceil() as u64;
        let mut seen = 0;
        for (i, n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= wanted {
                return BIN * u32::try_from(i + 1).unwrap_or(u32::MAX);
            }
        }
        self.max
    }
}

/// New samples seen per link, for the rates of the status line: a sample is new when its
/// stamp (the cycle's time less the link's age) is later than the last one seen.
struct LinkRates {
    newest: [Option<MonoTime>; 4],
    fresh: [u64; 4],
    window_start: MonoTime,
    rates: [f64; 4],
}

impl LinkRates {
    fn new(now: MonoTime) -> Self {
        LinkRates {
            newest: [None; 4],
            fresh: [0; 4],
            window_start: now,
            rates: [0.0; 4],
        }
    }

    /// `cycle` is the time of the cycle whose `ages` these are.
    fn observe(&mut self, ages: &[Duration; 4], cycle: MonoTime) {
        for ((newest, fresh), age) in self.newest.iter_mut().zip(&mut self.fresh).zip(ages) {
            let stamp = MonoTime::from_nanos(
                cycle
                    .as_nanos()
                    .saturating_sub(u64::try_from(age.as_nanos()).unwrap_or(u64::MAX)),
            );
            if newest.is_none_or(|n| stamp > n) {
                *fresh += 1;
                *newest = Some(stamp);
            }
        }
        let window = cycle.saturating_duration_since(self.window_start);
        if window >= Duration::from_secs(1) {
            for (rate, fresh) in self.rates.iter_mut().zip(self.fresh.iter_mut()) {
                *rate = *fresh as f64 / window.as_secs_f64();
                *fresh = 0;
            }
            self.window_start = cycle;
        }
    }
}

/// The links in the order of every per-link array.
const LINKS: [&str; 4] = ["haptic", "base", "arm", "drone"];

/// One link's part of a status report.
#[derive(Clone, Copy, Default)]
struct LinkStatus {
    name: &'static str,
    age: Duration,
    rate_hz: f64,
    traffic: tandem_rig::devices::LinkTraffic,
}

impl LinkStatus {
    fn json(&self) -> serde_json::Value {
        json!({
            "age_ms": self.age.as_secs_f64() * 1e3,
            "rate_hz": self.rate_hz,
            "sent": self.traffic.sent,
            "received": self.traffic.received,
            "malformed": self.traffic.malformed,
        })
    }

    fn text(&self) -> String {
        format!(
            "{} {:.0} ms {:.0} Hz",
            self.name,
            self.age.as_secs_f64() * 1e3,
            self.rate_hz
        )
    }
}

/// One status report, copied out of the control cycle.
#[derive(Clone, Copy)]
struct Status {
    t: f64,
    mode: Mode,
    fault: Option<FaultCause>,
    links: [LinkStatus; 4],
    p99: Duration,
    max: Duration,
    late: u64,
    skipped: u64,
    force: f64,
    base_speed: f64,
    drone: Result<tandem_hal::FlightState, tandem_hal::ErrorKind>,
    /// The panel's E-stop is latched (a key or the button).
    estop: bool,
    /// The hardware E-stop's last reading, when one is configured.
    button: Option<EStopStatus>,
}

/// A hardware E-stop's last reading, in words.
fn button(status: &EStopStatus) -> &'static str {
    if status.lost {
        "lost"
    } else if status.pressed {
        "pressed"
    } else {
        "released"
    }
}

/// Text on standard error without a newline (the status line); never panics.
fn err_text(text: &str) {
    let mut stderr = std::io::stderr().lock();
    let _ = stderr.write_all(text.as_bytes());
    let _ = stderr.flush();
}

impl Status {
    fn drone(&self) -> String {
        match self.drone {
            Ok(flight) => format!("{flight:?}"),
            Err(kind) => format!("error ({})", kind.as_str()),
        }
    }

    fn json(&self) -> serde_json::Value {
        let links: serde_json::Map<String, serde_json::Value> = self
            .links
            .iter()
            .map(|l| (l.name.to_string(), l.json()))
            .collect();
        json!({
            "t": self.t,
            "mode": self.mode.as_str(),
            "fault": self.fault.map(|c| c.to_string()),
            "links": links,
            "loop": {
                "p99_ms": self.p99.as_secs_f64() * 1e3,
                "max_ms": self.max.as_secs_f64() * 1e3,
                "late": self.late,
                "skipped": self.skipped,
            },
            "force_n": self.force,
            "base_speed": self.base_speed,
            "drone": self.drone(),
            "estop": {
                "latched": self.estop,
                "button": self.button.as_ref().map(button),
            },
        })
    }

    fn text(&self) -> String {
        let links: Vec<String> = self.links.iter().map(LinkStatus::text).collect();
        let estop = match (self.estop, &self.button) {
            (latched, Some(b)) => format!(
                " | E-stop {}, button {}",
                if latched { "latched" } else { "off" },
                button(b)
            ),
            (true, None) => " | E-stop latched".to_string(),
            (false, None) => String::new(),
        };
        format!(
            "\r\x1b[2K{:<10} {} | loop p99 {:.2} ms, {} late | force {:.1} N | base {:.2} m/s | drone {}{estop}",
            self.mode.as_str(),
            links.join(" | "),
            self.p99.as_secs_f64() * 1e3,
            self.late + self.skipped,
            self.force,
            self.base_speed,
            self.drone(),
        )
    }
}

/// The newest status, handed from the control thread to the thread that prints it.
#[derive(Default)]
struct StatusSlot {
    newest: Option<Status>,
    done: bool,
}

/// Prints status reports on its own thread, so that the control cycle never formats or
/// writes them.
struct StatusPrinter {
    shared: Arc<(parking_lot::Mutex<StatusSlot>, parking_lot::Condvar)>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl StatusPrinter {
    fn spawn(json: bool) -> anyhow::Result<Self> {
        let shared = Arc::new((
            parking_lot::Mutex::new(StatusSlot::default()),
            parking_lot::Condvar::new(),
        ));
        let theirs = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("status".to_string())
            .spawn(move || {
                let (slot, changed) = &*theirs;
                // A closed stdout (`| head`) ends the JSON lines, quietly: the run goes on
                // and stops its devices as usual.
                let mut stdout_open = true;
                loop {
                    let (status, done) = {
                        let mut guard = slot.lock();
                        while guard.newest.is_none() && !guard.done {
                            changed.wait(&mut guard);
                        }
                        (guard.newest.take(), guard.done)
                    };
                    if let Some(status) = status {
                        if json {
                            if stdout_open && outln!("{}", status.json()).is_err() {
                                stdout_open = false;
                            }
                        } else {
                            err_text(&status.text());
                        }
                    }
                    if done {
                        break;
                    }
                }
            })
            .context("starting the status thread")?;
        Ok(StatusPrinter {
            shared,
            thread: Some(thread),
        })
    }

    fn publish(&self, status: Status) {
        let (slot, changed) = &*self.shared;
        slot.lock().newest = Some(status);
        changed.notify_one();
    }

    /// Prints what is pending and ends the thread.
    fn finish(mut self) {
        let (slot, changed) = &*self.shared;
        slot.lock().done = true;
        changed.notify_one();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// What the run saw, for the final report.
#[derive(Default)]
struct RunLog {
    first_fault: Option<(f64, Option<FaultCause>)>,
    estops: u64,
    engagements: u64,
}

/// `--fri-cycle-ms`, checked against FRI's range (`docs/protocols/fri.md` §2.5).
pub(crate) fn fri_cycle(ms: u32) -> anyhow::Result<Duration> {
    if !(1..=100).contains(&ms) {
        bail!("--fri-cycle-ms: {ms} is outside FRI's 1 to 100 ms");
    }
    Ok(Duration::from_millis(u64::from(ms)))
}

/// `--kill-emulator LINK:SECONDS`, the seconds through [`seconds_in`] (at most a run's length).
fn kill_spec(spec: &str) -> Result<(EmulatedLink, Duration), String> {
    let (link, at) = spec
        .split_once(':')
        .ok_or_else(|| format!("`{spec}` is not LINK:SECONDS"))?;
    let link = parse_link(link, "LINK").map_err(|e| e.to_string())?;
    Ok((link, seconds_in(at, 0.0, crate::args::MAX_RUN_SECONDS)?))
}

fn parse_link(name: &str, flag: &str) -> anyhow::Result<EmulatedLink> {
    match name.trim() {
        "haptic" => Ok(EmulatedLink::Haptic),
        "base" => Ok(EmulatedLink::Base),
        "arm" => Ok(EmulatedLink::Arm),
        "drone" => Ok(EmulatedLink::Drone),
        other => bail!("{flag}: unknown device `{other}` (haptic, base, arm or drone)"),
    }
}

/// Starts the emulators `--emulate` asks for and points `config`'s drivers at them.
fn start_emulators(
    config: &mut RigConfig,
    list: &str,
    ecat_iface: Option<&str>,
    fri_cycle: Duration,
    clock: tandem_hal::MonotonicClock,
) -> anyhow::Result<EmulatedRig> {
    let wanted: Vec<EmulatedLink> = if list == "all" {
        vec![
            EmulatedLink::Haptic,
            EmulatedLink::Base,
            EmulatedLink::Arm,
            EmulatedLink::Drone,
        ]
    } else {
        list.split(',')
            .map(|l| parse_link(l, "--emulate"))
            .collect::<anyhow::Result<_>>()?
    };
    // The emulators start for the devices left real in a copy; their rewritten sections are
    // then copied back, so the devices not listed stay as the file says.
    let mut scratch = config.clone();
    if !wanted.contains(&EmulatedLink::Haptic) {
        scratch.haptic.backend = tandem_rig::HapticBackend::Sim;
    }
    if !wanted.contains(&EmulatedLink::Base) {
        scratch.base.backend = tandem_rig::BaseBackend::Sim;
    }
    if !wanted.contains(&EmulatedLink::Arm) {
        scratch.arm.backend = tandem_rig::ArmBackend::Sim;
    }
    if !wanted.contains(&EmulatedLink::Drone) {
        scratch.drone.backend = tandem_rig::DroneBackend::Sim;
    }
    let options = EmulateOptions {
        ecat_iface: ecat_iface.map(str::to_string),
        seed: config.rig.seed,
        fri_cycle,
        clock: Some(clock),
        ..EmulateOptions::default()
    };
    let emulated = EmulatedRig::start(&mut scratch, &options)?;
    for link in emulated.emulated() {
        match link {
            EmulatedLink::Haptic => config.haptic = scratch.haptic.clone(),
            EmulatedLink::Base => config.base = scratch.base.clone(),
            EmulatedLink::Arm => config.arm = scratch.arm.clone(),
            EmulatedLink::Drone => config.drone = scratch.drone.clone(),
        }
    }
    if emulated.emulated().is_empty() {
        tracing::warn!("--emulate: every device is simulated; nothing to emulate");
    }
    Ok(emulated)
}

/// Runs `tandem run`; the exit code says how it ended.
pub fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    init_logging(args)?;
    let mut config = match &args.config {
        Some(path) => RigConfig::load(path)?,
        None => RigConfig::embedded_default()?,
    };
    let kill = args
        .kill_emulator
        .map(|(link, at)| (link, at.as_secs_f64()));
    // One clock for the drivers and the emulators, so that their times compare.
    let clock = tandem_hal::MonotonicClock::new();
    // The hardware E-stop before any device: a port that cannot be used refuses the start
    // with nothing to stop, and a button pressed during start-up is latched already.
    let panel = Arc::new(OperatorPanel::new());
    let estop = EStopPoller::open(&config.estop, Arc::clone(&panel), clock)?;
    let estop_watch = estop.as_ref().map(EStopPoller::watch);
    let mut emulated = match &args.emulate {
        Some(list) => Some(start_emulators(
            &mut config,
            list,
            args.ecat_iface.as_deref(),
            fri_cycle(args.fri_cycle_ms)?,
            clock,
        )?),
        None => None,
    };
    if let (Some((link, _)), Some(e)) = (kill, &emulated)
        && !e.emulated().contains(&link)
    {
        bail!("--kill-emulator: the {link} is not emulated");
    }
    let duration = args.duration;
    let interrupted = interrupt_flag();
    // The I/O policy before the drivers start, so that their I/O threads take it; the control
    // thread's priority and CPU only once they have started, so that no other thread the
    // drivers spawn inherits them.
    let realtime = &config.runtime;
    if realtime.lock_memory
        && let Err(warning) = tandem_io::realtime::lock_memory()
    {
        tracing::warn!("[runtime] {warning}");
    }
    tandem_io::realtime::set_io_thread_policy(realtime.io_priority, &realtime.io_cpus);
    let mut options = ConnectOptions::default();
    options.lockstep = args.lockstep;
    options.clock = Some(clock);
    options.ethercat_transport = emulated
        .as_mut()
        .and_then(EmulatedRig::take_ethercat_transport);
    let mut rig = Rig::connect(&config, options)?;
    if let (Some(e), Some(remote)) = (emulated.as_mut(), rig.fri_local_addr()) {
        e.attach_fri_remote(remote);
    }
    let status_to_terminal = !args.quiet && !args.json_status && std::io::stderr().is_terminal();
    for id in rig.identities() {
        errln!("{:<6} {:<9} {}", id.link, id.backend, id.description);
    }
    if let Some(e) = &estop {
        errln!("{:<6} {:<9} {}", "estop", "serial", e.source());
    }
    if let Err(error) = rig.wait_ready(args.connect_timeout, &interrupted) {
        // Some devices may be up (the base enabled): bring them to rest before giving up.
        errln!("start-up failed; safe stop:");
        for step in rig.safe_stop(&SafeStopOptions::default()) {
            errln!(
                "  {:<9} {} {}",
                step.step,
                if step.ok { "ok  " } else { "FAIL" },
                step.outcome
            );
        }
        return Err(error.into());
    }
    for (id, state) in rig.identities().clone().iter().zip(rig.state_lines()) {
        errln!("{:<6} ready     {state}", id.link);
    }
    if let Some(watch) = &estop_watch {
        errln!(
            "{:<6} ready     button {}",
            "estop",
            button(&watch.status())
        );
    }

    let interactive = std::io::stdin().is_terminal() && !args.lockstep;
    let _raw = interactive.then(RawTerminal::enter);
    // Raw mode: a line ends with CR LF (`errln!` adds the LF).
    let cr = if interactive { "\r" } else { "" };
    if interactive {
        read_keys(Arc::clone(&panel), estop_watch.clone())?;
        errln!(
            "running at {} Hz: deadman = stylus button, space = E-stop (latched), r = reset, q = stop{cr}",
            config.controller.rate_hz
        );
    }
    let mut recorder = match &args.record {
        Some(path) => Some(CsvRecorder::new(BufWriter::new(
            File::create(path)
                .with_context(|| format!("--record: cannot create {}", path.display()))?,
        ))),
        None => None,
    };
    if let Some(r) = recorder.as_mut() {
        r.set_seed(config.rig.seed);
    }
    let drone_origin = config.controller.tracking.drone_origin.to_isometry();
    let start = rig.runtime().clock().now();
    let wall = *rig.wall_clock();
    let mut timing = LoopTiming::new();
    let mut rates = LinkRates::new(rig.runtime().clock().now());
    let mut next_status = start;
    let status_every = if args.json_status {
        Duration::from_secs(1)
    } else {
        Duration::from_millis(200)
    };
    let show_status = (status_to_terminal || args.json_status) && !args.lockstep;
    let max_cycles = duration.map(|d| (d.as_secs_f64() * config.controller.rate_hz).round() as u64);
    let mut log = RunLog::default();
    let mut previous_mode = Mode::Disengaged;
    let panel_ref = Arc::clone(&panel);
    let mut killed = false;
    let status = StatusPrinter::spawn(args.json_status)?;
    // Last, once every other thread is up: none of them inherits the control thread's
    // priority and CPU.
    for warning in tandem_io::realtime::take_io_warnings().into_iter().chain(
        tandem_io::realtime::apply_to_current_thread(realtime.priority, realtime.cpu),
    ) {
        tracing::warn!("[runtime] {warning}");
    }
    rig.run(&panel, max_cycles, |runtime: &mut RigRuntime| {
        if interrupted.load(Ordering::Acquire) {
            panel_ref.request_stop();
        }
        let now = runtime.clock().now();
        timing.tick(wall.now());
        let Some(outputs) = runtime.last_outputs().copied() else {
            return;
        };
        if let Some(cycle) = runtime.last_cycle_start() {
            rates.observe(&outputs.diagnostics.ages, cycle);
        }
        let t = now.saturating_duration_since(start).as_secs_f64();
        if let (Some((link, at)), Some(e)) = (kill, emulated.as_mut())
            && t >= at
            && !killed
        {
            e.kill(link);
            killed = true;
            errln!("\r\x1b[2K{t:8.3} s  killed the {link} emulator{cr}");
        }
        if outputs.mode != previous_mode {
            match outputs.mode {
                Mode::Fault if log.first_fault.is_none() => {
                    log.first_fault = Some((t, outputs.diagnostics.fault));
                }
                Mode::EStop => log.estops += 1,
                Mode::Engaged => log.engagements += 1,
                _ => {}
            }
            if status_to_terminal || !args.quiet {
                let cause = outputs
                    .diagnostics
                    .fault
                    .map(|c| format!(": {c}"))
                    .unwrap_or_default();
                errln!("\r\x1b[2K{t:8.3} s  {}{cause}{cr}", outputs.mode);
            }
            previous_mode = outputs.mode;
        }
        if let Some(r) = recorder.as_mut() {
            let tcp = runtime.teleop().body().tcp(&outputs.diagnostics.q);
            let camera = match runtime.last_inputs().map(|i| i.drone) {
                Some(Ok(s)) => drone_origin * s.pose * s.camera_mount,
                _ => nalgebra::Isometry3::identity(),
            };
            r.cycle(
                t,
                &tcp.translation.vector,
                &camera,
                outputs.mode,
                outputs.diagnostics.mapping.as_ref(),
            );
        }
        if show_status && now >= next_status {
            next_status = now.saturating_add(status_every);
            let stats = *runtime.stats();
            let devices = runtime.devices();
            let traffic = [
                devices.haptic.traffic(),
                devices.base.traffic(),
                devices.arm.traffic(),
                devices.drone.traffic(),
            ];
            let drone = runtime
                .last_inputs()
                .map_or(Err(tandem_hal::ErrorKind::Disconnected), |i| {
                    i.drone.map(|s| s.flight)
                });
            let base_speed = match outputs.base {
                tandem_controller::teleop::BaseCommand::Twist(tw) => tw.vx.hypot(tw.vy),
                tandem_controller::teleop::BaseCommand::QuickStop => 0.0,
            };
            let mut links = [LinkStatus::default(); 4];
            for ((((link, name), age), rate_hz), traffic) in links
                .iter_mut()
                .zip(LINKS)
                .zip(outputs.diagnostics.ages)
                .zip(rates.rates)
                .zip(traffic)
            {
                *link = LinkStatus {
                    name,
                    age,
                    rate_hz,
                    traffic,
                };
            }
            // Formatted and printed on the status thread: the control thread only copies.
            status.publish(Status {
                t,
                mode: outputs.mode,
                fault: outputs.diagnostics.fault,
                links,
                p99: timing.quantile(0.99),
                max: timing.max,
                late: stats.late_cycles,
                skipped: stats.skipped_deadlines,
                force: outputs.force.norm(),
                base_speed,
                drone,
                estop: panel_ref.estop(),
                button: estop_watch.as_ref().map(EStopWatch::status),
            });
        }
    });
    status.finish();
    if status_to_terminal {
        err_text("\r\x1b[2K");
    }
    let ran = rig.runtime().clock().now().saturating_duration_since(start);
    // Landing is the default for every drone: a simulated one lands as a real one would.
    let stop = SafeStopOptions {
        land: !args.no_land_on_exit,
        ..SafeStopOptions::default()
    };
    errln!("safe stop:{cr}");
    let steps = rig.safe_stop(&stop);
    for step in &steps {
        errln!(
            "  {:<9} {} {}{cr}",
            step.step,
            if step.ok { "ok  " } else { "FAIL" },
            step.outcome
        );
    }
    let stats = *rig.runtime().stats();
    let traffic = {
        let d = rig.runtime().devices();
        [
            d.haptic.traffic(),
            d.base.traffic(),
            d.arm.traffic(),
            d.drone.traffic(),
        ]
    };
    let stop_ok = steps.iter().all(|s| s.ok);
    drop(rig);
    let estop_report = estop.map(|mut e| {
        e.stop();
        let status = e.status();
        json!({"source": e.source(), "button": button(&status), "presses": status.presses})
    });
    errln!("  links     ok   closed{cr}");
    let emulators = emulated.map(EmulatedRig::stop);
    if let Some(report) = &emulators
        && !args.json_status
    {
        errln!("emulators at exit:{cr}");
        for line in report.to_string().lines() {
            errln!("  {line}{cr}");
        }
    }
    if let Some(r) = recorder {
        r.finish().context("--record: writing the recording")?;
    }
    let fault = log
        .first_fault
        .map(|(t, cause)| json!({"t": t, "cause": cause.map(|c| c.to_string())}));
    if args.json_status {
        outln!(
            "{}",
            json!({
                "final": true,
                "duration": ran.as_secs_f64(),
                "cycles": stats.cycles,
                "late_cycles": stats.late_cycles,
                "skipped_deadlines": stats.skipped_deadlines,
                "read_errors": stats.read_errors,
                "command_errors": stats.command_errors,
                "engagements": log.engagements,
                "estops": log.estops,
                "fault": fault,
                "traffic": {
                    "haptic": traffic[0], "base": traffic[1], "arm": traffic[2], "drone": traffic[3],
                },
                "stop": steps,
                "emulators": emulators,
                "estop": estop_report,
            })
        )?;
    } else {
        errln!(
            "ran {:.1} s: {} cycles, {} late, {} engagement(s), {} E-stop(s){}{cr}",
            ran.as_secs_f64(),
            stats.cycles,
            stats.late_cycles + stats.skipped_deadlines,
            log.engagements,
            log.estops,
            match log.first_fault {
                Some((t, Some(cause))) => format!(", fault at {t:.3} s: {cause}"),
                Some((t, None)) => format!(", fault at {t:.3} s"),
                None => String::new(),
            }
        );
    }
    Ok(if log.first_fault.is_some() {
        ExitCode::from(EXIT_FAULT)
    } else if !stop_ok {
        ExitCode::from(EXIT_STOP_FAILED)
    } else {
        ExitCode::SUCCESS
    })
}
