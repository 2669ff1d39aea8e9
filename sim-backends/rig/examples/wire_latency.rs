//! The wire rig's latency and jitter (`docs/performance.md`, "The wire rig: latency and
//! jitter"): the real drivers (rosbridge Omni, EtherCAT base in process, FRI arm, AR.Drone) on
//! their in-process emulators, the controller running as `tandem run --emulate` runs it.
//!
//! ```text
//! cargo run --release -p tandem-rig-emulator --example wire_latency -- --steps 200
//! ```
//!
//! A simulated hand holds the emulated stylus with the deadman pressed, at rest inside the
//! bubble; the controller engages. Then, `--steps` times: once the base's drives and the arm's
//! KRC have seen no new setpoint for `--quiet-ms`, the stylus steps out of the bubble (rate
//! control: the base moves, the arm follows the target), stays there `--out-ms`, and comes back.
//! For each step out:
//! - t_read: the start of the first control cycle whose haptic sample shows the stepped pose
//!   (`Runtime::last_cycle_start`, the cycle's own clock reading before it reads the devices);
//! - t_ecat: the first EtherCAT frame at or after t_read that gave an emulated drive a new
//!   target velocity (`EmulatedChain::target_changes`, stamped by the in-process line);
//! - t_fri: the first FRI command at or after t_read with new joint positions
//!   (`KrcEmulator::command_changes`, stamped by the emulated KRC's thread when it read it).
//!
//! Every timestamp is on one `MonotonicClock`, given to the emulators
//! (`EmulateOptions::clock`) and to the drivers and the controller (`ConnectOptions::clock`).
//!
//! Jitter: the intervals between control cycle starts during the steps, next to a bare loop
//! measured first in the same process, on the same (control) thread with the same priority,
//! the drivers running: the same period, the same absolute-deadline sleep
//! (`tandem_rig::pace::sleep_until`, `clock_nanosleep` TIMER_ABSTIME), the same deadline
//! arithmetic as `Runtime::run`, doing nothing.
//!
//! With `[runtime]` priorities (SCHED_FIFO 80 for the control thread, 70 for the drivers' I/O
//! threads, memory locked) unless `--no-rt`; the emulators are started first and stay on the
//! normal scheduler, as under `tandem run --emulate`. Prints a table, then one JSON line.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing,
    clippy::print_stdout,
    clippy::print_stderr
)]

use core::sync::atomic::AtomicBool;
use core::time::Duration;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use tandem_controller::runtime::OperatorPanel;
use tandem_controller::supervisor::Mode;
use tandem_controller::teleop::BaseCommand;
use tandem_hal::{Buttons, Clock as _, MonoTime, MonotonicClock};
use tandem_rig::{
    ArmBackend, BaseBackend, ConnectOptions, DroneBackend, HapticBackend, Rig, RigConfig,
    RigRuntime, SafeStopOptions,
};
use tandem_rig_emulator::{EmulateOptions, EmulatedRig, WireMarks};

struct Args {
    steps: usize,
    bare_seconds: f64,
    rest: f64,
    out: f64,
    quiet: Duration,
    out_hold: Duration,
    settle_timeout: Duration,
    realtime: bool,
    ecat_threshold: u32,
    fri_threshold: f64,
}

fn parse_args() -> Args {
    let mut args = Args {
        steps: 200,
        bare_seconds: 20.0,
        rest: 0.04,
        out: 0.06,
        quiet: Duration::from_millis(150),
        out_hold: Duration::from_millis(300),
        settle_timeout: Duration::from_secs(10),
        realtime: true,
        ecat_threshold: 20,
        fri_threshold: 2e-4,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || -> f64 {
            it.next()
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| panic!("{flag} needs a number"))
        };
        match flag.as_str() {
            "--steps" => args.steps = value() as usize,
            "--bare-seconds" => args.bare_seconds = value(),
            "--rest" => args.rest = value(),
            "--out" => args.out = value(),
            "--quiet-ms" => args.quiet = Duration::from_secs_f64(value() / 1e3),
            "--out-ms" => args.out_hold = Duration::from_secs_f64(value() / 1e3),
            "--settle-timeout" => args.settle_timeout = Duration::from_secs_f64(value()),
            "--no-rt" => args.realtime = false,
            "--ecat-threshold" => args.ecat_threshold = value() as u32,
            "--fri-threshold" => args.fri_threshold = value(),
            other => panic!(
                "unknown flag {other} (--steps N, --bare-seconds S, --rest M, --out M, --quiet-ms MS, --out-ms MS, --settle-timeout S, --ecat-threshold COUNTS_PER_S, --fri-threshold RAD, --no-rt)"
            ),
        }
    }
    args
}

/// Intervals in 1 us bins up to 100 ms (and the exact maximum); allocated once.
struct Histogram {
    bins: Vec<u64>,
    count: u64,
    max: Duration,
    /// Intervals of two periods or more (a whole period lost).
    missed: u64,
    period: Duration,
}

const BIN_NS: u64 = 1_000;
const BINS: usize = 100_000;

impl Histogram {
    fn new(period: Duration) -> Self {
        Histogram {
            bins: vec![0; BINS + 1],
            count: 0,
            max: Duration::ZERO,
            missed: 0,
            period,
        }
    }

    fn add(&mut self, interval: Duration) {
        let bin = usize::try_from(interval.as_nanos() / u128::from(BIN_NS))
            .unwrap_or(BINS)
            .min(BINS);
        self.bins[bin] += 1;
        self.count += 1;
        self.max = self.max.max(interval);
        if interval >= self.period * 2 {
            self.missed += 1;
        }
    }

    /// The bin's centre under which a share `q` of the intervals fell, us.
    fn quantile_us(&self, q: f64) -> f64 {
        let wanted = ((q * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, n) in self.bins.iter().enumerate() {
            seen += n;
            if seen >= wanted {
                return i as f64 + 0.5;
            }
        }
        self.max.as_secs_f64() * 1e6
    }

    fn json(&self, skipped: u64) -> serde_json::Value {
        serde_json::json!({
            "intervals": self.count,
            "p50_us": self.quantile_us(0.5),
            "p99_us": self.quantile_us(0.99),
            "p999_us": self.quantile_us(0.999),
            "max_us": self.max.as_secs_f64() * 1e6,
            "missed": self.missed,
            "skipped_deadlines": skipped,
        })
    }
}

/// The bare loop: `Runtime::run`'s deadlines and `Rig::run`'s sleep, nothing else.
fn bare_loop(clock: &MonotonicClock, period: Duration, seconds: f64) -> (Histogram, u64) {
    let mut hist = Histogram::new(period);
    let cycles = (seconds / period.as_secs_f64()).round() as u64;
    let start = clock.now();
    let period_ns = period.as_nanos().max(1);
    let mut index: u128 = 0;
    let mut skipped = 0;
    let mut previous: Option<MonoTime> = None;
    for _ in 0..cycles {
        let now = clock.now();
        if let Some(p) = previous {
            hist.add(now.saturating_duration_since(p));
        }
        previous = Some(now);
        index += 1;
        let elapsed = clock.now().saturating_duration_since(start).as_nanos();
        let due = elapsed / period_ns + 1;
        if due > index {
            skipped += u64::try_from(due - index).unwrap_or(u64::MAX);
            index = due;
        }
        let offset = u64::try_from(index * period_ns).unwrap_or(u64::MAX);
        tandem_rig::pace::sleep_until(
            clock,
            MonoTime::from_nanos(start.as_nanos().saturating_add(offset)),
        );
    }
    (hist, skipped)
}

/// p50, p99, max of latencies in us (nearest rank).
fn summary(values: &[f64]) -> (f64, f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    (rank(0.5), rank(0.99), v[v.len() - 1])
}

fn stylus(x: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::identity())
}

const DEADMAN: Buttons = Buttons {
    primary: true,
    secondary: false,
    docked: false,
};

/// Where a step is.
#[derive(Clone, Copy, Debug)]
enum Phase {
    /// Deadman pressed at rest, waiting for the controller to engage.
    Engaging,
    /// At rest, waiting for no new setpoint on either wire for `quiet`.
    Settling { since: MonoTime },
    /// The stylus was put out of the bubble at `at`; waiting for a cycle that reads it.
    Stepped { at: MonoTime },
    /// Read at `read`; waiting for both wires to carry the answer.
    Answering { held: MonoTime, read: MonoTime },
    /// Out of the bubble until `until`, then back to rest.
    Out { until: MonoTime },
    /// After a fault: deadman released and a reset asked for at `since`.
    Recovering { since: MonoTime },
}

/// How long the deadman stays released after a fault.
const RECOVER: Duration = Duration::from_millis(200);

/// What the steps measured, us; allocated once.
struct Steps {
    stylus_to_read: Vec<f64>,
    read_to_ecat: Vec<f64>,
    read_to_fri: Vec<f64>,
    unanswered_ecat: u64,
    unanswered_fri: u64,
    unsettled: u64,
}

fn us(from: MonoTime, to: MonoTime) -> f64 {
    to.saturating_duration_since(from).as_secs_f64() * 1e6
}

/// How long a wire may take to answer before the step counts as unanswered on it.
const ANSWER_TIMEOUT: Duration = Duration::from_millis(500);
/// How long the stepped pose may take to reach a cycle (rosbridge publishes at 100 Hz).
const READ_TIMEOUT: Duration = Duration::from_secs(1);

fn main() {
    let args = parse_args();
    let clock = MonotonicClock::new();
    let mut config = RigConfig::embedded_default().expect("the default rig");
    config.haptic.backend = HapticBackend::Rosbridge;
    config.base.backend = BaseBackend::Ethercat;
    config.base.ethercat.dc_sync_iterations = 1000;
    config.arm.backend = ArmBackend::Fri;
    config.drone.backend = DroneBackend::Ardrone;
    if args.realtime {
        config.runtime.priority = Some(80);
        config.runtime.io_priority = Some(70);
        config.runtime.lock_memory = true;
    }
    let period = Duration::from_secs_f64(config.controller.period());
    let bubble = config.controller.mapping.bubble_radius;
    assert!(
        args.rest < bubble && args.out > bubble,
        "--rest {} must be inside and --out {} outside the bubble ({bubble} m)",
        args.rest,
        args.out
    );

    // The emulators first (normal scheduler), then [runtime], then the drivers (as `tandem run`).
    let options = EmulateOptions {
        clock: Some(clock),
        ethercat_target_threshold: args.ecat_threshold,
        fri_command_threshold: args.fri_threshold,
        ..EmulateOptions::default()
    };
    let mut emulated = EmulatedRig::start(&mut config, &options).expect("the emulators");
    let warnings = tandem_io::realtime::apply(&config.runtime);
    for w in &warnings {
        eprintln!("[runtime] {w}");
    }
    let fifo = tandem_io::realtime::current_thread_fifo_priority();
    let mut connect = ConnectOptions::default();
    connect.clock = Some(clock);
    connect.ethercat_transport = emulated.take_ethercat_transport();
    let mut rig = Rig::connect(&config, connect).expect("the drivers");
    if let Some(remote) = rig.fri_local_addr() {
        emulated.attach_fri_remote(remote);
    }
    for id in rig.identities() {
        eprintln!("{:<6} {:<9} {}", id.link, id.backend, id.description);
    }
    assert!(emulated.hold_stylus(&stylus(args.rest), Buttons::default()));
    rig.wait_ready(Duration::from_secs(30), &AtomicBool::new(false))
        .expect("every device ready");

    eprintln!(
        "bare loop: {} s at {} Hz on the control thread (SCHED_FIFO {:?})",
        args.bare_seconds, config.controller.rate_hz, fifo
    );
    let (bare, bare_skipped) = bare_loop(&clock, period, args.bare_seconds);

    eprintln!(
        "controller: {} steps, stylus {} m -> {} m (bubble {bubble} m)",
        args.steps, args.rest, args.out
    );
    let mut cycles = Histogram::new(period);
    let mut steps = Steps {
        stylus_to_read: Vec::with_capacity(args.steps),
        read_to_ecat: Vec::with_capacity(args.steps),
        read_to_fri: Vec::with_capacity(args.steps),
        unanswered_ecat: 0,
        unanswered_fri: 0,
        unsettled: 0,
    };
    let threshold = 0.5 * (args.rest + args.out);
    let panel = OperatorPanel::new();
    let mut phase = Phase::Engaging;
    let mut previous_start: Option<MonoTime> = None;
    let mut done = 0usize;
    let mut first_engaged: Option<MonoTime> = None;
    let mut faults: Vec<String> = Vec::with_capacity(64);
    let mut previous_arm: Option<[f64; 7]> = None;
    let debug = std::env::var_os("WIRE_LATENCY_DEBUG").is_some();
    let rest = stylus(args.rest);
    let out = stylus(args.out);
    assert!(emulated.hold_stylus(&rest, DEADMAN));
    let stats_before = *rig.runtime().stats();
    rig.run(&panel, None, |runtime: &mut RigRuntime| {
        let Some(start) = runtime.last_cycle_start() else {
            return;
        };
        let Some(outputs) = runtime.last_outputs() else {
            return;
        };
        // Jitter from the first engaged cycle on.
        if first_engaged.is_some()
            && let Some(p) = previous_start
        {
            cycles.add(start.saturating_duration_since(p));
        }
        previous_start = Some(start);
        let arm_step = match (outputs.arm, previous_arm) {
            (Some(a), Some(b)) => a
                .iter()
                .zip(b.iter())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max),
            _ => f64::NAN,
        };
        previous_arm = outputs.arm;
        let now = clock.now();
        // A fault (on this VM: a stall long enough for a watchdog) ends the step: let go,
        // reset, press the deadman again, and go on.
        if outputs.mode == Mode::Fault && !matches!(phase, Phase::Recovering { .. }) {
            faults.push(format!("{:?}", outputs.diagnostics.fault));
            emulated.hold_stylus(&rest, Buttons::default());
            panel.request_reset();
            phase = Phase::Recovering { since: now };
            return;
        }
        let marks: WireMarks = emulated.wire_marks();
        let (Some(ecat), Some(fri)) = (marks.ethercat_targets, marks.fri_commands) else {
            return;
        };
        match phase {
            Phase::Recovering { since } => {
                if now.saturating_duration_since(since) >= RECOVER {
                    if outputs.mode == Mode::Fault {
                        panel.request_reset();
                        phase = Phase::Recovering { since: now };
                    } else {
                        emulated.hold_stylus(&rest, DEADMAN);
                        phase = Phase::Engaging;
                    }
                }
            }
            Phase::Engaging => {
                if outputs.mode == Mode::Engaged {
                    first_engaged = Some(start);
                    phase = Phase::Settling { since: now };
                }
            }
            Phase::Settling { since } => {
                let quiet = |last: Option<MonoTime>| {
                    last.is_none_or(|t| now.saturating_duration_since(t) >= args.quiet)
                };
                let at_rest = matches!(outputs.base, BaseCommand::Twist(_))
                    && quiet(ecat.last())
                    && quiet(fri.last());
                let timed_out = now.saturating_duration_since(since) >= args.settle_timeout;
                if at_rest || timed_out {
                    if debug {
                        eprintln!("stepping: arm step at rest {arm_step:.2e} rad");
                    }
                    if !at_rest && debug {
                        eprintln!(
                            "unsettled: base {:?}, ecat last {:?} ago ({} changes), fri last {:?} ago ({} changes)",
                            outputs.base,
                            ecat.last().map(|t| now.saturating_duration_since(t)),
                            ecat.count(),
                            fri.last().map(|t| now.saturating_duration_since(t)),
                            fri.count()
                        );
                    }
                    steps.unsettled += u64::from(!at_rest);
                    emulated.hold_stylus(&out, DEADMAN);
                    phase = Phase::Stepped { at: clock.now() };
                }
            }
            Phase::Stepped { at } => {
                let seen = outputs
                    .diagnostics
                    .mapping
                    .is_some_and(|m| m.radial_distance > threshold);
                if seen {
                    if debug {
                        eprintln!("read: arm step of the answering cycle {arm_step:.2e} rad");
                    }
                    phase = Phase::Answering {
                        held: at,
                        read: start,
                    };
                } else if now.saturating_duration_since(at) > READ_TIMEOUT {
                    panic!("the stepped stylus pose did not reach the controller in {READ_TIMEOUT:?}");
                }
            }
            Phase::Answering { held, read } => {
                let t_ecat = ecat.first_at_or_after(read);
                let t_fri = fri.first_at_or_after(read);
                let timed_out = now.saturating_duration_since(read) > ANSWER_TIMEOUT;
                if (t_ecat.is_some() && t_fri.is_some()) || timed_out {
                    steps.stylus_to_read.push(us(held, read));
                    match t_ecat {
                        Some(t) => steps.read_to_ecat.push(us(read, t)),
                        None => steps.unanswered_ecat += 1,
                    }
                    match t_fri {
                        Some(t) => steps.read_to_fri.push(us(read, t)),
                        None => steps.unanswered_fri += 1,
                    }
                    done += 1;
                    phase = Phase::Out {
                        until: now + args.out_hold,
                    };
                }
            }
            Phase::Out { until } => {
                if now >= until {
                    emulated.hold_stylus(&rest, DEADMAN);
                    if done >= args.steps {
                        panel.request_stop();
                    }
                    phase = Phase::Settling { since: now };
                }
            }
        }
    });
    let stats = *rig.runtime().stats();
    let _ = rig.safe_stop(&SafeStopOptions::default());
    drop(rig);
    let report = emulated.stop();
    if !faults.is_empty() {
        eprintln!(
            "faults during the run (each ended its step; reset, engaged again): {faults:?}\n{report}"
        );
    }
    let skipped = stats.skipped_deadlines - stats_before.skipped_deadlines;

    let (e50, e99, emax) = summary(&steps.read_to_ecat);
    let (f50, f99, fmax) = summary(&steps.read_to_fri);
    let (s50, s99, smax) = summary(&steps.stylus_to_read);
    println!(
        "wire rig: {done} steps ({} m -> {} m, bubble {bubble} m), control period {:.0} us, control thread SCHED_FIFO {:?}",
        args.rest,
        args.out,
        period.as_secs_f64() * 1e6,
        fifo
    );
    println!("| latency, us | n | p50 | p99 | max | unanswered |\n|---|---|---|---|---|---|");
    println!(
        "| haptic read -> wheel setpoint in an EtherCAT frame | {} | {e50:.0} | {e99:.0} | {emax:.0} | {} |",
        steps.read_to_ecat.len(),
        steps.unanswered_ecat
    );
    println!(
        "| haptic read -> joint command in an FRI datagram | {} | {f50:.0} | {f99:.0} | {fmax:.0} | {} |",
        steps.read_to_fri.len(),
        steps.unanswered_fri
    );
    println!(
        "| (stylus set on the emulated Omni -> haptic read) | {} | {s50:.0} | {s99:.0} | {smax:.0} | |",
        steps.stylus_to_read.len()
    );
    println!(
        "\n| cycle period, us | intervals | p50 | p99 | p99.9 | max | >= 2 periods | skipped deadlines |\n|---|---|---|---|---|---|---|---|"
    );
    for (name, h, sk) in [
        ("bare loop (before, drivers running)", &bare, bare_skipped),
        ("control loop (during the steps)", &cycles, skipped),
    ] {
        println!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.0} | {} | {sk} |",
            h.count,
            h.quantile_us(0.5),
            h.quantile_us(0.99),
            h.quantile_us(0.999),
            h.max.as_secs_f64() * 1e6,
            h.missed
        );
    }
    if !faults.is_empty() {
        println!(
            "\n{} faults (a step that faulted is not counted; reset and engaged again): {faults:?}",
            faults.len()
        );
    }
    if steps.unsettled > 0 {
        println!(
            "\n{} steps started without the wires quiet for {:?} (settle timeout)",
            steps.unsettled, args.quiet
        );
    }
    let lat = |v: &[f64], unanswered: u64| {
        let (p50, p99, max) = summary(v);
        serde_json::json!({"n": v.len(), "p50_us": p50, "p99_us": p99, "max_us": max, "unanswered": unanswered})
    };
    println!(
        "{}",
        serde_json::json!({
            "steps": done,
            "rest_m": args.rest,
            "out_m": args.out,
            "period_us": period.as_secs_f64() * 1e6,
            "fifo_priority": fifo,
            "realtime_warnings": warnings.len(),
            "read_to_ethercat": lat(&steps.read_to_ecat, steps.unanswered_ecat),
            "read_to_fri": lat(&steps.read_to_fri, steps.unanswered_fri),
            "stylus_to_read": lat(&steps.stylus_to_read, 0),
            "unsettled": steps.unsettled,
            "bare_loop": bare.json(bare_skipped),
            "control_loop": cycles.json(skipped),
            "late_cycles": stats.late_cycles,
            "faults": faults,
        })
    );
}
