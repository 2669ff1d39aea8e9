//! The hardware E-stop (`[estop]`): a normally-closed button wired to a modem status line of
//! a serial port (CTS or DSR), polled on its own thread and latched into the
//! [`OperatorPanel`] (`docs/bringup.md` §7.1).
//!
//! The button closes a loop from an output line the port drives (DTR and RTS are asserted on
//! open) to the input line named by `line`. Pressed opens the loop, so the line drops; so does
//! a cut cable, an unplugged adapter or a port that can no longer be read: every one of them
//! counts as pressed. The poller only ever asserts the panel's E-stop, never releases it: the
//! operator resets it (`r` in `tandem run`) once the button is released.
//!
//! The decision ([`EStopInput::poll`]) is separate from the port ([`ModemLines`]), so it is
//! tested on a double; [`SerialLines`] is the real port.

use core::time::Duration;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use parking_lot::{Condvar, Mutex};
use serde::Deserialize;
use serialport::SerialPort as _;
use tandem_controller::runtime::OperatorPanel;
use tandem_hal::config::{InvalidConfig, in_range};
use tandem_hal::{Clock, ErrorKind};
use tandem_io::{Schedule, StopSignal, Worker};

/// The shortest poll period `[estop] poll_period` accepts, s.
pub const MIN_POLL_PERIOD: f64 = 0.001;
/// The longest poll period `[estop] poll_period` accepts, s: beyond it a press would wait
/// longer than a human notices.
pub const MAX_POLL_PERIOD: f64 = 0.05;

/// The modem status line the button is wired to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum ModemLine {
    /// Clear To Send (DB9 pin 8).
    #[default]
    Cts,
    /// Data Set Ready (DB9 pin 6).
    Dsr,
}

impl ModemLine {
    /// The name as written in the rig file (`cts`).
    pub const fn as_str(self) -> &'static str {
        match self {
            ModemLine::Cts => "cts",
            ModemLine::Dsr => "dsr",
        }
    }
}

impl core::fmt::Display for ModemLine {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            ModemLine::Cts => "CTS",
            ModemLine::Dsr => "DSR",
        })
    }
}

/// The level of the line that means pressed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum Level {
    /// Pressed when the line is not asserted: a normally-closed button in the loop, the
    /// fail-safe wiring (a cut wire reads as pressed).
    #[default]
    Low,
    /// Pressed when the line is asserted: a normally-open button (a cut wire reads as
    /// released; only for a button that cannot be wired normally closed).
    High,
}

impl Level {
    /// The name as written in the rig file (`low`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Level::Low => "low",
            Level::High => "high",
        }
    }
}

/// `[estop]`: the hardware E-stop of `tandem run`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
#[non_exhaustive]
pub struct EStopConfig {
    /// The serial device the button is wired to (`/dev/ttyUSB0`); none: no hardware E-stop.
    pub serial: Option<PathBuf>,
    /// The input line the button drives (default CTS).
    pub line: ModemLine,
    /// The line's level that means pressed (default low: a normally-closed button).
    pub pressed_when: Level,
    /// Time between two reads of the line, s (default 0.005, in
    /// [[`MIN_POLL_PERIOD`], [`MAX_POLL_PERIOD`]]).
    pub poll_period: f64,
}

impl Default for EStopConfig {
    fn default() -> Self {
        EStopConfig {
            serial: None,
            line: ModemLine::Cts,
            pressed_when: Level::Low,
            poll_period: 0.005,
        }
    }
}

impl EStopConfig {
    /// Checks every value.
    ///
    /// # Errors
    /// The first [`InvalidConfig`], naming its key (`serial`, `poll_period`).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        if self
            .serial
            .as_ref()
            .is_some_and(|p| p.as_os_str().is_empty())
        {
            return Err(InvalidConfig::new(
                "serial",
                "must name a serial device (leave the key out for no hardware E-stop)",
            ));
        }
        in_range(
            "poll_period",
            self.poll_period,
            MIN_POLL_PERIOD,
            MAX_POLL_PERIOD,
        )
    }

    /// The poll period (a validated configuration's; the default for any other).
    pub fn period(&self) -> Duration {
        match Duration::try_from_secs_f64(self.poll_period) {
            Ok(period) if (MIN_POLL_PERIOD..=MAX_POLL_PERIOD).contains(&self.poll_period) => period,
            _ => Duration::from_millis(5),
        }
    }
}

/// A port whose modem status lines can be read.
pub trait ModemLines {
    /// Why a line could not be read.
    type Error: std::error::Error + Send + Sync + 'static;

    /// Whether `line` is asserted now (true: high, the RS-232 "on" level).
    ///
    /// # Errors
    /// The port cannot report its lines: gone, hung up, or a device without modem lines.
    fn level(&mut self, line: ModemLine) -> Result<bool, Self::Error>;
}

/// A real serial port, opened for its modem lines only (no data is read or written).
#[derive(Debug)]
pub struct SerialLines {
    port: serialport::TTYPort,
}

impl SerialLines {
    /// Opens `path` and asserts DTR and RTS, the outputs that feed the button's loop (best
    /// effort: a port that cannot set them reads its input low, which is pressed).
    ///
    /// # Errors
    /// The port's error when it cannot be opened (missing, busy, no permission).
    pub fn open(path: &Path) -> Result<Self, serialport::Error> {
        let mut port = serialport::new(path.to_string_lossy(), 9600)
            .dtr_on_open(true)
            .open_native()?;
        let _ = port.write_request_to_send(true);
        let _ = port.write_data_terminal_ready(true);
        Ok(SerialLines { port })
    }
}

impl ModemLines for SerialLines {
    type Error = serialport::Error;

    fn level(&mut self, line: ModemLine) -> Result<bool, serialport::Error> {
        // TIOCMGET: on Linux a pseudo-terminal has no modem lines and answers ENOTTY, and a
        // tty whose device is gone or hung up answers EIO; both are errors here.
        match line {
            ModemLine::Cts => self.port.read_clear_to_send(),
            ModemLine::Dsr => self.port.read_data_set_ready(),
        }
    }
}

/// What one read of the line means.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reading {
    /// The line is at its released level.
    Released,
    /// The line is at its pressed level.
    Pressed,
    /// The line could not be read: counts as pressed.
    Lost,
}

impl Reading {
    /// Whether this reading stops the rig (pressed or lost).
    pub const fn stops(self) -> bool {
        !matches!(self, Reading::Released)
    }
}

/// The decision: a line and its polarity over a [`ModemLines`].
#[derive(Debug)]
pub struct EStopInput<M> {
    lines: M,
    line: ModemLine,
    pressed_when: Level,
}

impl<M: ModemLines> EStopInput<M> {
    /// Reads `line` of `lines`, pressed at level `pressed_when`.
    pub fn new(lines: M, line: ModemLine, pressed_when: Level) -> Self {
        EStopInput {
            lines,
            line,
            pressed_when,
        }
    }

    /// The line this input reads.
    pub fn line(&self) -> ModemLine {
        self.line
    }

    /// Reads the line once; a read that fails is [`Reading::Lost`], with the error.
    pub fn poll(&mut self) -> (Reading, Option<M::Error>) {
        match self.lines.level(self.line) {
            Ok(high) if high == (self.pressed_when == Level::High) => (Reading::Pressed, None),
            Ok(_) => (Reading::Released, None),
            Err(error) => (Reading::Lost, Some(error)),
        }
    }
}

/// The hardware E-stop could not be started.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EStopError {
    /// The port named by `estop.serial` could not be opened.
    #[error("`estop.serial`: cannot open the E-stop port {}: {source}", path.display())]
    Open {
        /// The port.
        path: PathBuf,
        /// The port's error.
        #[source]
        source: serialport::Error,
    },
    /// The port opened but cannot report the line (a pseudo-terminal, a device without modem
    /// lines).
    #[error(
        "`estop.serial`: cannot read {line} of the E-stop port {}: {source}",
        path.display()
    )]
    Read {
        /// The port.
        path: PathBuf,
        /// The line.
        line: ModemLine,
        /// The port's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// The poller thread could not be started.
    #[error("cannot start the E-stop thread: {0}")]
    Thread(#[source] std::io::Error),
}

impl EStopError {
    /// The kind: `Disconnected` for a port that cannot be opened or read, `Other` for the
    /// thread.
    pub fn kind(&self) -> ErrorKind {
        match self {
            EStopError::Open { .. } | EStopError::Read { .. } => ErrorKind::Disconnected,
            EStopError::Thread(_) => ErrorKind::Other,
        }
    }
}

impl tandem_hal::Error for EStopError {
    fn kind(&self) -> ErrorKind {
        EStopError::kind(self)
    }
}

/// What the poller has seen so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct EStopStatus {
    /// The last reading stops the rig (pressed, or the port lost).
    pub pressed: bool,
    /// The last reading failed: the port is lost.
    pub lost: bool,
    /// Readings taken.
    pub polls: u64,
    /// Times the E-stop went from released to pressed or lost.
    pub presses: u64,
}

/// The status, and the notification of every reading.
#[derive(Debug, Default)]
struct StatusCell {
    status: Mutex<EStopStatus>,
    changed: Condvar,
}

/// A handle on the poller's status for other threads (a key reader, a display); it does not
/// keep the poller running.
#[derive(Clone, Debug)]
pub struct EStopWatch(Arc<StatusCell>);

impl EStopWatch {
    /// What the poller has seen so far.
    pub fn status(&self) -> EStopStatus {
        *self.0.status.lock()
    }
}

/// The state the poller thread shares with its handle.
#[derive(Debug)]
struct Shared {
    panel: Arc<OperatorPanel>,
    cell: Arc<StatusCell>,
}

impl Shared {
    fn record(&self, reading: Reading) {
        let stops = reading.stops();
        // Latched: only the operator's reset releases the panel's E-stop.
        if stops {
            self.panel.set_estop(true);
        }
        {
            let mut status = self.cell.status.lock();
            if stops && !status.pressed {
                status.presses += 1;
            }
            status.pressed = stops;
            status.lost = reading == Reading::Lost;
            status.polls += 1;
        }
        self.cell.changed.notify_all();
    }
}

/// The E-stop poller: a thread reading the line every period, on absolute deadlines of the
/// injected clock, and asserting the panel's E-stop whenever it reads pressed or cannot read.
/// Stopped and joined on drop.
#[derive(Debug)]
pub struct EStopPoller {
    worker: Worker<Shared>,
    source: String,
}

impl EStopPoller {
    /// Opens `config.serial`, reads its line once (a pressed reading asserts the panel's
    /// E-stop before this returns) and starts polling it. `None` when no port is configured.
    ///
    /// # Errors
    /// [`EStopError::Open`] when the port cannot be opened, [`EStopError::Read`] when it
    /// cannot report the line (a button that could never be released), each naming the key
    /// and the path.
    pub fn open<C>(
        config: &EStopConfig,
        panel: Arc<OperatorPanel>,
        clock: C,
    ) -> Result<Option<Self>, EStopError>
    where
        C: Clock + Send + 'static,
    {
        let Some(path) = &config.serial else {
            return Ok(None);
        };
        let lines = SerialLines::open(path).map_err(|source| EStopError::Open {
            path: path.clone(),
            source,
        })?;
        let mut input = EStopInput::new(lines, config.line, config.pressed_when);
        let (reading, error) = input.poll();
        if let Some(source) = error {
            return Err(EStopError::Read {
                path: path.clone(),
                line: config.line,
                source: Box::new(source),
            });
        }
        if reading.stops() {
            panel.set_estop(true);
        }
        let source = format!(
            "{} {} ({})",
            path.display(),
            config.line,
            config.pressed_when.as_str()
        );
        Self::spawn(input, config.period(), panel, clock, source).map(Some)
    }

    /// Starts polling `input` every `period` (real time, deadlines on `clock`); `source` names
    /// it in logs and displays.
    ///
    /// # Errors
    /// [`EStopError::Thread`] when the thread cannot be started.
    pub fn spawn<M, C>(
        input: EStopInput<M>,
        period: Duration,
        panel: Arc<OperatorPanel>,
        clock: C,
        source: String,
    ) -> Result<Self, EStopError>
    where
        M: ModemLines + Send + 'static,
        C: Clock + Send + 'static,
    {
        let shared = Arc::new(Shared {
            panel,
            cell: Arc::new(StatusCell::default()),
        });
        let name = source.clone();
        let worker = Worker::spawn(
            "estop",
            shared,
            move |shared: &Shared, stop: &StopSignal| {
                poll_until_stopped(input, period, &clock, shared, stop, &name);
            },
        )
        .map_err(EStopError::Thread)?;
        Ok(EStopPoller { worker, source })
    }

    /// What the poller has seen.
    pub fn status(&self) -> EStopStatus {
        *self.worker.shared().cell.status.lock()
    }

    /// A handle on the status for other threads.
    pub fn watch(&self) -> EStopWatch {
        EStopWatch(Arc::clone(&self.worker.shared().cell))
    }

    /// The port, line and polarity, for displays (`/dev/ttyUSB0 CTS (low)`).
    pub fn source(&self) -> &str {
        &self.source
    }

    /// Blocks until `done` holds for the status, re-checking at every reading; `false` when no
    /// reading came for `idle` (wall time). For tests and tools, never the control cycle.
    pub fn wait_for(&self, idle: Duration, done: impl FnMut(&EStopStatus) -> bool) -> bool {
        let cell = &self.worker.shared().cell;
        tandem_io::wait::wait_until(&cell.status, &cell.changed, idle, done)
    }

    /// Stops the thread and waits for it.
    pub fn stop(&mut self) {
        self.worker.stop();
    }
}

fn poll_until_stopped<M: ModemLines, C: Clock>(
    mut input: EStopInput<M>,
    period: Duration,
    clock: &C,
    shared: &Shared,
    stop: &StopSignal,
    source: &str,
) {
    let mut schedule = Schedule::new(clock.now(), period);
    let mut previous = Reading::Released;
    loop {
        let (reading, error) = input.poll();
        if reading != previous {
            match (reading, &error) {
                (Reading::Lost, Some(error)) => {
                    tracing::warn!(%source, %error, "E-stop port lost: counts as pressed");
                }
                (Reading::Pressed, _) => tracing::warn!(%source, "E-stop pressed"),
                _ => tracing::info!(%source, "E-stop released (reset to resume)"),
            }
            previous = reading;
        }
        shared.record(reading);
        let pace = schedule.after_cycle(clock.now(), None);
        if stop.sleep(pace.wait) {
            return;
        }
    }
}
