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
use tandem_hal::{Clock, FlyingCamera, MonoTime};
use tandem_rig::{ConnectOptions, Rig, RigConfig, RigRuntime, SafeStopOptions};
use tandem_study::report::CsvRecorder;

use crate::drone::interrupt_flag;
use crate::term::RawTerminal;

/// `tandem run` arguments.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Rig configuration (default: the embedded rig, every device simulated).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Stop (safely) after this many seconds.
    #[arg(long, value_name = "SECONDS")]
    duration: Option<f64>,
    /// How long start-up waits for every device to be healthy, s.
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    connect_timeout: f64,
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
        Ok(text) if !text.trim().is_empty() => EnvFilter::try_new(&text)
            .map_err(|e| anyhow::anyhow!("RUST_LOG: `{text}`: {e}"))?,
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

/// The operator's keys, read on their own thread.
fn read_keys(panel: Arc<OperatorPanel>) -> anyhow::Result<()> {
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
                        panel.set_estop(false);
                        panel.request_reset();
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

/// New samples seen per link, for the rates of the status line: a link's age going down
/// means a newer sample arrived.
struct LinkRates {
    previous_age: [Duration; 4],
    fresh: [u64; 4],
    window_start: MonoTime,
    rates: [f64; 4],
}

impl LinkRates {
    fn new(now: MonoTime) -> Self {
        LinkRates {
            previous_age: [Duration::MAX; 4],
            fresh: [0; 4],
            window_start: now,
            rates: [0.0; 4],
        }
    }

    fn observe(&mut self, ages: &[Duration; 4], now: MonoTime) {
        for ((previous, fresh), age) in self
            .previous_age
            .iter_mut()
            .zip(self.fresh.iter_mut())
            .zip(ages)
        {
            if *age < *previous {
                *fresh += 1;
            }
            *previous = *age;
        }
        let window = now.saturating_duration_since(self.window_start);
        if window >= Duration::from_secs(1) {
            for (rate, fresh) in self.rates.iter_mut().zip(self.fresh.iter_mut()) {
                *rate = *fresh as f64 / window.as_secs_f64();
                *fresh = 0;
            }
            self.window_start = now;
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

/// Runs `tandem run`; the exit code says how it ended.
pub fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    init_logging(args)?;
    let config = match &args.config {
        Some(path) => RigConfig::load(path)?,
        None => RigConfig::embedded_default()?,
    };
    let duration = match args.duration {
        Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
        Some(s) => bail!("--duration: `{s}` must be a positive number of seconds"),
        None => None,
    };
    if !(args.connect_timeout.is_finite() && args.connect_timeout > 0.0) {
        bail!(
            "--connect-timeout: `{}` must be a positive number of seconds",
            args.connect_timeout
        );
    }
    let interrupted = interrupt_flag();
    // Before the drivers start, so that their I/O threads take the I/O policy.
    for warning in tandem_io::realtime::apply(&config.runtime) {
        tracing::warn!("[runtime] {warning}");
    }
    let mut options = ConnectOptions::default();
    options.lockstep = args.lockstep;
    let mut rig = Rig::connect(&config, options)?;
    let status_to_terminal = !args.quiet && !args.json_status && std::io::stderr().is_terminal();
    for id in rig.identities() {
        eprintln!("{:<6} {:<9} {}", id.link, id.backend, id.description);
    }
    rig.wait_ready(
        Duration::from_secs_f64(args.connect_timeout),
        &interrupted,
    )?;
    for (id, state) in rig.identities().clone().iter().zip(rig.state_lines()) {
        eprintln!("{:<6} ready     {state}", id.link);
    }

    let panel = Arc::new(OperatorPanel::new());
    let interactive = std::io::stdin().is_terminal() && !args.lockstep;
    let _raw = interactive.then(RawTerminal::enter);
    if interactive {
        read_keys(Arc::clone(&panel))?;
        eprint!(
            "running at {} Hz: deadman = stylus button, space = E-stop (latched), r = reset, q = stop\r\n",
            config.controller.rate_hz
        );
    }
    let mut recorder = match &args.record {
        Some(path) => Some(CsvRecorder::new(BufWriter::new(File::create(path).with_context(
            || format!("--record: cannot create {}", path.display()),
        )?))),
        None => None,
    };
    if let Some(r) = recorder.as_mut() {
        r.set_seed(config.rig.seed);
    }
    let drone_origin = config.controller.tracking.drone_origin.to_isometry();
    let start = rig.runtime().clock().now();
    let wall = rig.wall_clock().clone();
    let mut timing = LoopTiming::new();
    let mut rates = LinkRates::new(wall.now());
    let mut next_status = start;
    let status_every = if args.json_status {
        Duration::from_secs(1)
    } else {
        Duration::from_millis(200)
    };
    let show_status = (status_to_terminal || args.json_status) && !args.lockstep;
    let max_cycles =
        duration.map(|d| (d.as_secs_f64() * config.controller.rate_hz).round() as u64);
    let mut log = RunLog::default();
    let mut previous_mode = Mode::Disengaged;
    let line_end = if interactive { "\r\n" } else { "\n" };
    let panel_ref = Arc::clone(&panel);
    rig.run(&panel, max_cycles, |runtime: &mut RigRuntime| {
        if interrupted.load(Ordering::Acquire) {
            panel_ref.request_stop();
        }
        let now = runtime.clock().now();
        timing.tick(wall.now());
        let Some(outputs) = runtime.last_outputs().copied() else {
            return;
        };
        rates.observe(&outputs.diagnostics.ages, wall.now());
        let t = now.saturating_duration_since(start).as_secs_f64();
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
                eprint!("\r\x1b[2K{t:8.3} s  {}{cause}{line_end}", outputs.mode);
            }
            previous_mode = outputs.mode;
        }
        if let Some(r) = recorder.as_mut() {
            let tcp = runtime.teleop().body().tcp(&outputs.diagnostics.q);
            let camera = match runtime.devices_mut().drone.state() {
                Ok(s) => drone_origin * s.pose * s.camera_mount,
                Err(_) => nalgebra::Isometry3::identity(),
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
                .devices_mut()
                .drone
                .state()
                .map(|s| format!("{:?}", s.flight))
                .unwrap_or_else(|e| format!("error: {e}"));
            let base_speed = match outputs.base {
                tandem_controller::teleop::BaseCommand::Twist(tw) => tw.vx.hypot(tw.vy),
                tandem_controller::teleop::BaseCommand::QuickStop => 0.0,
            };
            let ages = outputs.diagnostics.ages;
            if args.json_status {
                let links: serde_json::Map<String, serde_json::Value> = ["haptic", "base", "arm", "drone"]
                    .iter()
                    .enumerate()
                    .map(|(i, name)| {
                        (
                            (*name).to_string(),
                            json!({
                                "age_ms": ages[i].as_secs_f64() * 1e3,
                                "rate_hz": rates.rates[i],
                                "sent": traffic[i].sent,
                                "received": traffic[i].received,
                                "malformed": traffic[i].malformed,
                            }),
                        )
                    })
                    .collect();
                println!(
                    "{}",
                    json!({
                        "t": t,
                        "mode": outputs.mode.as_str(),
                        "fault": outputs.diagnostics.fault.map(|c| c.to_string()),
                        "links": links,
                        "loop": {
                            "p99_ms": timing.quantile(0.99).as_secs_f64() * 1e3,
                            "max_ms": timing.max.as_secs_f64() * 1e3,
                            "late": stats.late_cycles,
                            "skipped": stats.skipped_deadlines,
                        },
                        "force_n": outputs.force.norm(),
                        "base_speed": base_speed,
                        "drone": drone,
                    })
                );
            } else {
                let link = |i: usize, name: &str| {
                    format!(
                        "{name} {:.0} ms {:.0} Hz",
                        ages[i].as_secs_f64() * 1e3,
                        rates.rates[i]
                    )
                };
                eprint!(
                    "\r\x1b[2K{:<10} {} | {} | {} | {} | loop p99 {:.2} ms, {} late | force {:.1} N | base {:.2} m/s | drone {drone}",
                    outputs.mode.as_str(),
                    link(0, "haptic"),
                    link(1, "base"),
                    link(2, "arm"),
                    link(3, "drone"),
                    timing.quantile(0.99).as_secs_f64() * 1e3,
                    stats.late_cycles + stats.skipped_deadlines,
                    outputs.force.norm(),
                    base_speed,
                );
                let _ = std::io::stderr().flush();
            }
        }
    });
    if status_to_terminal {
        eprint!("\r\x1b[2K");
    }
    let ran = rig
        .runtime()
        .clock()
        .now()
        .saturating_duration_since(start);
    let mut stop = SafeStopOptions::default();
    // Landing is the default for every drone: a simulated one lands as a real one would.
    stop.land = !args.no_land_on_exit;
    eprint!("safe stop:{line_end}");
    let steps = rig.safe_stop(&stop);
    for step in &steps {
        eprint!(
            "  {:<9} {} {}{line_end}",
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
    eprint!("  links     ok   closed{line_end}");
    if let Some(r) = recorder {
        r.finish().context("--record: writing the recording")?;
    }
    let fault = log
        .first_fault
        .map(|(t, cause)| json!({"t": t, "cause": cause.map(|c| c.to_string())}));
    if args.json_status {
        println!(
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
            })
        );
    } else {
        eprint!(
            "ran {:.1} s: {} cycles, {} late, {} engagement(s), {} E-stop(s){}{line_end}",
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
