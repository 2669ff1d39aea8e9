//! The hardware E-stop: the `[estop]` section, the pressed/released decision on a double of
//! the port, the poller latching the panel, and the real serial port on a pseudo-terminal
//! (which has no modem lines on Linux, so it must read as pressed).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::path::{Path, PathBuf};

use serialport::SerialPort as _;
use std::sync::Arc;
use std::time::Duration;

use parking_lot::Mutex;
use tandem_controller::runtime::OperatorPanel;
use tandem_hal::{ErrorKind, MonotonicClock};
use tandem_rig::RigConfig;
use tandem_rig::estop::{
    EStopConfig, EStopError, EStopInput, EStopPoller, Level, ModemLine, ModemLines, Reading,
    SerialLines,
};

/// Long enough that running out means the poller stopped reading.
const IDLE: Duration = Duration::from_secs(5);

#[derive(Debug, thiserror::Error)]
#[error("the line cannot be read")]
struct Unreadable;

/// A port whose lines the test sets: `Some(level)` per line, `None` for a failed read.
#[derive(Clone, Default)]
struct Lines(Arc<Mutex<[Option<bool>; 2]>>);

fn index(line: ModemLine) -> usize {
    match line {
        ModemLine::Cts => 0,
        _ => 1,
    }
}

impl Lines {
    fn set(&self, line: ModemLine, level: Option<bool>) {
        self.0.lock()[index(line)] = level;
    }
}

impl ModemLines for Lines {
    type Error = Unreadable;
    fn level(&mut self, line: ModemLine) -> Result<bool, Unreadable> {
        self.0.lock()[index(line)].ok_or(Unreadable)
    }
}

#[test]
fn the_polarity_and_the_line_decide_and_an_unreadable_line_is_pressed() {
    let lines = Lines::default();
    lines.set(ModemLine::Cts, Some(true));
    lines.set(ModemLine::Dsr, Some(false));
    let mut closed = EStopInput::new(lines.clone(), ModemLine::Cts, Level::Low);
    let mut open = EStopInput::new(lines.clone(), ModemLine::Cts, Level::High);
    let mut dsr = EStopInput::new(lines.clone(), ModemLine::Dsr, Level::Low);
    assert_eq!(closed.poll().0, Reading::Released);
    assert_eq!(open.poll().0, Reading::Pressed);
    assert_eq!(dsr.poll().0, Reading::Pressed, "DSR is low");
    lines.set(ModemLine::Cts, Some(false));
    assert_eq!(closed.poll().0, Reading::Pressed);
    assert_eq!(open.poll().0, Reading::Released);
    lines.set(ModemLine::Cts, None);
    for input in [&mut closed, &mut open] {
        let (reading, error) = input.poll();
        assert_eq!(reading, Reading::Lost);
        assert!(reading.stops());
        assert!(error.is_some());
    }
    assert!(!Reading::Released.stops() && Reading::Pressed.stops());
}

#[test]
fn the_poller_latches_the_panel_and_a_lost_port_counts_as_pressed() {
    let lines = Lines::default();
    lines.set(ModemLine::Cts, Some(true));
    let panel = Arc::new(OperatorPanel::new());
    let mut poller = EStopPoller::spawn(
        EStopInput::new(lines.clone(), ModemLine::Cts, Level::Low),
        Duration::from_millis(1),
        Arc::clone(&panel),
        MonotonicClock::new(),
        "double".to_string(),
    )
    .unwrap();
    assert!(poller.wait_for(IDLE, |s| s.polls >= 2));
    assert!(!poller.status().pressed);
    let watch = poller.watch();
    assert!(!panel.estop());

    // Pressed: the loop opens, CTS drops.
    lines.set(ModemLine::Cts, Some(false));
    assert!(poller.wait_for(IDLE, |s| s.pressed));
    assert!(panel.estop());
    // Released: the panel stays latched until the operator resets it.
    lines.set(ModemLine::Cts, Some(true));
    assert!(poller.wait_for(IDLE, |s| !s.pressed));
    let polls = poller.status().polls;
    assert!(poller.wait_for(IDLE, |s| s.polls >= polls + 3));
    assert!(panel.estop(), "releasing the button does not un-latch");
    panel.set_estop(false);
    let polls = poller.status().polls;
    assert!(poller.wait_for(IDLE, |s| s.polls >= polls + 3));
    assert!(!panel.estop(), "a reset with the button released holds");

    // The port lost (a read fails): pressed, and latched again.
    lines.set(ModemLine::Cts, None);
    assert!(poller.wait_for(IDLE, |s| s.lost));
    let status = poller.status();
    assert!(status.pressed && status.lost);
    assert_eq!(status.presses, 2);
    assert_eq!(watch.status().presses, 2);
    assert!(panel.estop());
    poller.stop();
    let polls = poller.status().polls;
    assert!(!poller.wait_for(Duration::from_millis(20), |s| s.polls > polls));
}

fn config(serial: &Path) -> EStopConfig {
    let mut config = EStopConfig::default();
    config.serial = Some(serial.to_path_buf());
    config
}

#[test]
fn a_missing_port_refuses_to_start_naming_the_key_and_the_path() {
    let panel = Arc::new(OperatorPanel::new());
    let error = EStopPoller::open(
        &config(Path::new("/nonexistent/ttyUSB9")),
        Arc::clone(&panel),
        MonotonicClock::new(),
    )
    .unwrap_err();
    assert!(matches!(error, EStopError::Open { .. }), "{error}");
    assert_eq!(error.kind(), ErrorKind::Disconnected);
    let text = error.to_string();
    assert!(text.contains("estop.serial"), "{text}");
    assert!(text.contains("/nonexistent/ttyUSB9"), "{text}");
    // No port configured: no poller, nothing asserted.
    assert!(
        EStopPoller::open(&EStopConfig::default(), panel, MonotonicClock::new())
            .unwrap()
            .is_none()
    );
}

/// A pseudo-terminal pair and the path of its terminal side.
fn pty() -> (serialport::TTYPort, serialport::TTYPort, PathBuf) {
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let path = PathBuf::from(slave.name().unwrap());
    (master, slave, path)
}

#[test]
fn a_pseudo_terminal_has_no_modem_lines_so_it_reads_as_pressed() {
    let (_master, _slave, path) = pty();
    {
        let mut lines = SerialLines::open(&path).unwrap();
        // TIOCMGET on a Linux pty: ENOTTY.
        assert!(lines.level(ModemLine::Cts).is_err());
        assert!(lines.level(ModemLine::Dsr).is_err());
        // The port is opened exclusively: a second opener is refused.
        assert!(SerialLines::open(&path).is_err());
    }
    for pressed_when in [Level::Low, Level::High] {
        let mut input = EStopInput::new(
            SerialLines::open(&path).unwrap(),
            ModemLine::Cts,
            pressed_when,
        );
        assert_eq!(input.poll().0, Reading::Lost, "{pressed_when:?}");
    }
    // At start, a port that cannot report its line refuses the start, naming the line.
    let panel = Arc::new(OperatorPanel::new());
    let error = EStopPoller::open(&config(&path), panel, MonotonicClock::new()).unwrap_err();
    assert!(matches!(error, EStopError::Read { .. }), "{error}");
    let text = error.to_string();
    assert!(
        text.contains("estop.serial") && text.contains("CTS"),
        "{text}"
    );
    assert!(text.contains(&*path.to_string_lossy()), "{text}");
}

#[test]
fn a_pseudo_terminal_whose_other_side_closed_reads_as_lost() {
    let (master, slave, path) = pty();
    let mut input = EStopInput::new(
        SerialLines::open(&path).unwrap(),
        ModemLine::Dsr,
        Level::Low,
    );
    drop(master);
    drop(slave);
    let (reading, error) = input.poll();
    assert_eq!(reading, Reading::Lost);
    // Hung up: EIO, not the ENOTTY of a pty that is still open.
    let error = error.unwrap().to_string();
    assert!(error.contains("I/O error"), "{error}");
}

#[test]
fn the_estop_section_loads_with_defaults_and_names_bad_keys() {
    let rig = RigConfig::parse("", Path::new("rig.toml")).unwrap();
    assert_eq!(rig.estop, EStopConfig::default());
    assert_eq!(rig.estop.serial, None);
    assert_eq!(rig.estop.line, ModemLine::Cts);
    assert_eq!(rig.estop.pressed_when, Level::Low);
    assert_eq!(rig.estop.period(), Duration::from_millis(5));

    let rig = RigConfig::parse(
        "[estop]\nserial = \"/dev/ttyUSB0\"\nline = \"dsr\"\npressed_when = \"high\"\npoll_period = 0.01\n",
        Path::new("rig.toml"),
    )
    .unwrap();
    assert_eq!(rig.estop.serial.as_deref(), Some(Path::new("/dev/ttyUSB0")));
    assert_eq!(rig.estop.line, ModemLine::Dsr);
    assert_eq!(rig.estop.pressed_when, Level::High);
    assert_eq!(rig.estop.period(), Duration::from_millis(10));

    let key = |text: &str| {
        RigConfig::parse(text, Path::new("rig.toml"))
            .unwrap_err()
            .key()
            .map(str::to_string)
    };
    assert_eq!(
        key("[estop]\npoll_period = 0.5\n").as_deref(),
        Some("estop.poll_period")
    );
    assert_eq!(
        key("[estop]\npoll_period = 0\n").as_deref(),
        Some("estop.poll_period")
    );
    assert_eq!(
        key("[estop]\nline = \"rts\"\n").as_deref(),
        Some("estop.line")
    );
    assert_eq!(
        key("[estop]\npressed_when = \"open\"\n").as_deref(),
        Some("estop.pressed_when")
    );
    assert_eq!(
        key("[estop]\nserial = \"\"\n").as_deref(),
        Some("estop.serial")
    );
    assert_eq!(
        key("[estop]\nport = \"/dev/ttyS0\"\n").as_deref(),
        Some("estop.port")
    );
}
