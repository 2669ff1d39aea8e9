//! `tandem sim`: the virtual user study on the command line.
#![allow(clippy::disallowed_methods)] // The progress bar and `--realtime` read the wall clock.

use std::fs::File;
use std::io::{BufWriter, IsTerminal, Write};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use tandem_rig::RigConfig;
use tandem_rig_emulator::wire::{WireOptions, WireTrialSummary, run_wire_trial};
use tandem_study::report::{CsvRecorder, StudyReport};
use tandem_study::{OperatorKind, Sample, SimRig, TrialObserver};

use crate::out::{out, outln};

/// `tandem sim` arguments.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Rig configuration (default: the embedded default rig).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Seed of the first trial (default: `[rig] seed`); trial `i` uses `seed + i`.
    #[arg(long)]
    seed: Option<u64>,
    /// The simulated operator (default: `[study] operator`).
    #[arg(long, value_name = "novice|expert")]
    operator: Option<OperatorKind>,
    /// Scored seconds per trial (default: `[study] duration`).
    #[arg(
        long,
        value_name = "SECONDS",
        allow_hyphen_values = true,
        value_parser = crate::args::run_seconds
    )]
    duration: Option<Duration>,
    /// Number of trials, on consecutive seeds.
    #[arg(long, default_value_t = 1, value_name = "N")]
    trials: u32,
    /// Print the results as JSON.
    #[arg(long)]
    json: bool,
    /// Record every scored sample to a CSV file.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Pace the simulation to the wall clock instead of running it as fast as possible.
    #[arg(long)]
    realtime: bool,
    /// No progress bar (it is only drawn when standard error is a terminal).
    #[arg(long)]
    quiet: bool,
    /// Run the trial in real time through the real drivers, each on its emulator in this
    /// process (a rosbridge Omni held by the simulated operator, the base on EtherCAT or
    /// CANopen, the arm on FRI, the AR.Drone), scored on the emulators' ground truth; the
    /// report adds each link's traffic.
    #[arg(long, conflicts_with = "realtime")]
    wire: bool,
    /// With `--wire`: serve the emulated EtherCAT drives on this raw interface (one end of a
    /// veth pair; `[base.ethercat] interface` names the other) instead of in process.
    #[arg(long, value_name = "IFACE", requires = "wire")]
    ecat_iface: Option<String>,
    /// With `--wire`: the FRI cycle the emulated KRC opens with, ms (1 to 100; a longer cycle
    /// tolerates a loaded machine).
    #[arg(long, default_value_t = 1, value_name = "MS", requires = "wire")]
    fri_cycle_ms: u32,
    /// Instead of a trial, run N seeded fault schedules on the lockstep rig (schedule `i`
    /// drawn from `--seed` and `i`) and print the first violation with its schedule; the exit
    /// code is non-zero on a violation (`docs/reliability.md`).
    #[arg(long, value_name = "N", conflicts_with_all = ["wire", "realtime", "record"])]
    faults: Option<u64>,
}

/// Runs `tandem sim`.
pub fn run(args: &SimArgs) -> anyhow::Result<()> {
    let mut config = match &args.config {
        Some(path) => RigConfig::load(path)?,
        None => RigConfig::embedded_default()?,
    };
    if let Some(count) = args.faults {
        let seed = args.seed.unwrap_or(config.rig.seed);
        return crate::faults::run(config.study_rig(), count, seed, args.json);
    }
    if let Some(duration) = args.duration {
        config.study.duration = duration.as_secs_f64();
        config
            .study
            .validate()
            .map_err(|e| anyhow::anyhow!("--duration: {}", e.reason))?;
    }
    if args.trials == 0 {
        anyhow::bail!("--trials: must be at least 1");
    }
    config.check_buildable().map_err(|e| {
        let file = args
            .config
            .as_deref()
            .unwrap_or(std::path::Path::new(tandem_rig::DEFAULT_RIG_NAME));
        anyhow::anyhow!("{}: {e}", file.display())
    })?;
    let operator = args.operator.unwrap_or(config.study.operator);
    let first_seed = args.seed.unwrap_or(config.rig.seed);
    let mut recorder = match &args.record {
        Some(path) => Some(CsvRecorder::new(BufWriter::new(
            File::create(path)
                .with_context(|| format!("--record: cannot create {}", path.display()))?,
        ))),
        None => None,
    };
    let show_progress = !args.quiet && std::io::stderr().is_terminal();
    let study_rig = config.study_rig();
    let mut trials = Vec::new();
    let mut wire_results = Vec::new();
    for i in 0..args.trials {
        let seed = first_seed.wrapping_add(u64::from(i));
        if let Some(recorder) = recorder.as_mut() {
            recorder.set_seed(seed);
        }
        let mut observer = Console {
            progress: show_progress
                .then(|| Progress::new(i + 1, args.trials, config.study.duration)),
            pacer: args.realtime.then(Pacer::new),
            recorder: recorder.as_mut(),
            settled_at: 0.0,
        };
        let summary = if args.wire {
            let mut options = WireOptions::default();
            options.ecat_iface.clone_from(&args.ecat_iface);
            options.fri_cycle = crate::run::fri_cycle(args.fri_cycle_ms)?;
            let wired = run_wire_trial(&config, operator, seed, &options, &mut observer)
                .with_context(|| format!("trial {} (seed {seed}) over the wire", i + 1))?;
            let summary = wired.trial.clone();
            wire_results.push(wired);
            summary
        } else {
            SimRig::new(&study_rig, operator, seed)
                .and_then(|mut rig| rig.run_trial(&mut observer))
                .with_context(|| format!("trial {} (seed {seed})", i + 1))?
        };
        if let Some(progress) = observer.progress.as_mut() {
            progress.clear();
        }
        trials.push(summary);
    }
    if let (Some(recorder), Some(path)) = (recorder, &args.record) {
        recorder
            .finish()
            .with_context(|| format!("--record: writing {}", path.display()))?;
    }
    let report = StudyReport::new(operator, trials);
    if args.json {
        let mut value = serde_json::to_value(&report)?;
        if let Some(trials) = value.get_mut("trials").and_then(|t| t.as_array_mut()) {
            for (trial, wired) in trials.iter_mut().zip(&wire_results) {
                if let Some(object) = trial.as_object_mut() {
                    object.insert("links".to_string(), serde_json::to_value(wired.links)?);
                    object.insert("late_cycles".to_string(), wired.late_cycles.into());
                    object.insert(
                        "emulators".to_string(),
                        serde_json::to_value(&wired.emulators)?,
                    );
                }
            }
        }
        outln!("{}", serde_json::to_string_pretty(&value)?)?;
    } else {
        out!("{}", report.to_text())?;
        for (i, wired) in wire_results.iter().enumerate() {
            out!("{}", wire_text(i + 1, wired))?;
        }
    }
    Ok(())
}

/// The links of a wire trial, for people.
fn wire_text(trial: usize, wired: &WireTrialSummary) -> String {
    let l = &wired.links;
    let mut out = format!(
        "trial {trial} over the wire: {} late control cycles\n  link     sent  received  malformed  late  max age (ms)\n",
        wired.late_cycles
    );
    for (name, s) in [
        ("haptic", l.haptic),
        ("base", l.base),
        ("arm", l.arm),
        ("drone", l.drone),
    ] {
        out.push_str(&format!(
            "  {name:<6} {:>7} {:>9} {:>10} {:>5} {:>13.1}\n",
            s.sent, s.received, s.malformed, s.late, s.max_age_ms
        ));
    }
    out
}

/// Progress, pacing and recording of one trial.
struct Console<'a> {
    progress: Option<Progress>,
    pacer: Option<Pacer>,
    recorder: Option<&'a mut CsvRecorder<BufWriter<File>>>,
    settled_at: f64,
}

impl TrialObserver for Console<'_> {
    fn settling(&mut self, elapsed: f64) {
        self.settled_at = elapsed;
        if let Some(pacer) = self.pacer.as_mut() {
            pacer.wait_until(elapsed);
        }
        if let Some(progress) = self.progress.as_mut() {
            progress.settling(elapsed);
        }
    }

    fn sample(&mut self, sample: &Sample) {
        if let Some(pacer) = self.pacer.as_mut() {
            pacer.wait_until(self.settled_at + sample.time);
        }
        if let Some(recorder) = self.recorder.as_mut() {
            recorder.sample(sample);
        }
        if let Some(progress) = self.progress.as_mut() {
            progress.scored(sample.time);
        }
    }
}

/// Sleeps so that simulated time does not run ahead of the wall clock.
struct Pacer {
    start: Instant,
    checked: f64,
}

impl Pacer {
    fn new() -> Self {
        Pacer {
            start: Instant::now(),
            checked: 0.0,
        }
    }

    fn wait_until(&mut self, sim_time: f64) {
        // Sleeping in 10 ms slices: finer pacing only costs system calls.
        if sim_time - self.checked < 0.01 {
            return;
        }
        self.checked = sim_time;
        let due = self.start + Duration::from_secs_f64(sim_time.max(0.0));
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
    }
}

/// A one-line progress bar on standard error.
struct Progress {
    trial: u32,
    trials: u32,
    duration: f64,
    shown: f64,
}

impl Progress {
    fn new(trial: u32, trials: u32, duration: f64) -> Self {
        Progress {
            trial,
            trials,
            duration,
            shown: f64::NEG_INFINITY,
        }
    }

    fn due(&mut self, t: f64) -> bool {
        if t - self.shown >= 0.5 {
            self.shown = t;
            true
        } else {
            false
        }
    }

    fn settling(&mut self, elapsed: f64) {
        if self.due(elapsed) {
            // A progress line that cannot be drawn is dropped; the trial goes on.
            let _ = write!(
                std::io::stderr().lock(),
                "\r\x1b[2Ktrial {}/{}: settling (camera to its pose) {elapsed:5.1} s",
                self.trial,
                self.trials
            );
            let _ = std::io::stderr().flush();
        }
    }

    fn scored(&mut self, time: f64) {
        if time < self.shown {
            self.shown = f64::NEG_INFINITY;
        }
        if self.due(time) {
            const WIDTH: usize = 30;
            let done = ((time / self.duration).clamp(0.0, 1.0) * WIDTH as f64) as usize;
            let _ = write!(
                std::io::stderr().lock(),
                "\r\x1b[2Ktrial {}/{}: [{}{}] {time:5.1}/{:.1} s",
                self.trial,
                self.trials,
                "#".repeat(done),
                "-".repeat(WIDTH - done),
                self.duration
            );
            let _ = std::io::stderr().flush();
        }
    }

    fn clear(&mut self) {
        let _ = write!(std::io::stderr().lock(), "\r\x1b[2K");
        let _ = std::io::stderr().flush();
    }
}
