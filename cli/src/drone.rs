//! `tandem drone`: bring up an AR.Drone 2.0 (or its emulator) from the command line.
// The CLI waits on the wall clock between polls of the driver's I/O thread; the drivers
// themselves never read it.
#![allow(clippy::disallowed_methods)]

use std::net::IpAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use serde_json::json;
use tandem_ardrone::ArDroneError;
use tandem_ardrone::navdata::{self, DroneStateFlags};
use tandem_ardrone::pave;
use tandem_ardrone::{ArDrone, ArDroneConfig, ArDroneHandle, LinkPhase};
use tandem_ardrone_emulator::{ArDroneEmulator, ArDroneEmulatorConfig};
use tandem_hal::camera::yaw_of;
use tandem_hal::{FlightState, FlyingCamera, MonotonicClock};

use crate::args::timeout_seconds;
use crate::out::{errln, outln};

/// How often the CLI looks at the driver while it waits.
const POLL: Duration = Duration::from_millis(20);

/// `tandem drone` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum DroneCommand {
    /// Run the AR.Drone emulator (a simulated drone speaking the real protocol) until Ctrl-C.
    Emulate(EmulateArgs),
    /// Connect, print the drone's state, and leave it as it was.
    Status {
        #[command(flatten)]
        link: LinkArgs,
        /// Print as JSON.
        #[arg(long)]
        json: bool,
        /// Keep printing, once a second, until Ctrl-C.
        #[arg(long)]
        watch: bool,
    },
    /// Take off, hover for `--for` seconds, then land. Ctrl-C, SIGTERM, a closed terminal or
    /// any error while airborne lands it at once (hover, then land).
    Takeoff {
        #[command(flatten)]
        link: LinkArgs,
        /// Seconds to hover before landing (at most 3600).
        #[arg(long = "for", default_value = "10", value_name = "SECONDS", value_parser = timeout_seconds)]
        hover_for: Duration,
    },
    /// Land, and wait until landed.
    Land {
        #[command(flatten)]
        link: LinkArgs,
    },
    /// Take over a flying drone and hold it hovering for `--for` seconds; it keeps hovering on
    /// its own afterwards until its link watchdog lands it. Ctrl-C, SIGTERM, a closed terminal
    /// or an error meanwhile lands it (hover, then land).
    Hover {
        #[command(flatten)]
        link: LinkArgs,
        /// Seconds to hold (at most 3600).
        #[arg(long = "for", default_value = "10", value_name = "SECONDS", value_parser = timeout_seconds)]
        hover_for: Duration,
    },
    /// Cut the motors (the emergency toggle); `--reset` leaves the emergency state.
    Emergency {
        #[command(flatten)]
        link: LinkArgs,
        /// Leave emergency instead of entering it.
        #[arg(long)]
        reset: bool,
    },
    /// Read or write the drone's configuration.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Decode a navdata packet or a PaVE video capture to JSON (the format is detected from
    /// the first bytes).
    Decode {
        /// The file.
        file: PathBuf,
        /// Print compact JSON on one line.
        #[arg(long)]
        compact: bool,
    },
}

/// `tandem drone config` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum ConfigCommand {
    /// Print the configuration dump of the control port (TCP 5559), or one key of it.
    Get {
        #[command(flatten)]
        link: LinkArgs,
        /// One key, `section:name` (default: every key).
        key: Option<String>,
        /// Print as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Set one key (with the multiconfiguration ids when it needs them) and wait for the ACK.
    Set {
        #[command(flatten)]
        link: LinkArgs,
        /// The key, `section:name`.
        key: String,
        /// The value, as the drone writes it (`TRUE`, `3000`, `0.2094`).
        value: String,
    },
}

/// Where the drone is: `[drone.ardrone]` of the rig file given with `--config` (default: the
/// real drone's address and ports), each flag overriding its key.
#[derive(Debug, Clone, clap::Args)]
pub struct LinkArgs {
    /// A rig file whose `[drone.ardrone]` section describes the drone.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// The drone's address (default 192.168.1.1).
    #[arg(long, value_name = "IP")]
    addr: Option<IpAddr>,
    /// The AT-command port (UDP; default 5556).
    #[arg(long, value_name = "PORT")]
    at_port: Option<u16>,
    /// The navdata port (UDP; default 5554).
    #[arg(long, value_name = "PORT")]
    navdata_port: Option<u16>,
    /// The control port (TCP; default 5559), for `config get`.
    #[arg(long, value_name = "PORT")]
    control_port: Option<u16>,
    /// Seconds to wait for the link (and for each step) before giving up (at most 3600).
    #[arg(long, default_value = "5", value_name = "SECONDS", value_parser = timeout_seconds)]
    timeout: Duration,
}

impl LinkArgs {
    /// The driver's configuration: the rig file's `[drone.ardrone]` (or the defaults), then
    /// the flags.
    fn driver_config(&self) -> anyhow::Result<ArDroneConfig> {
        let mut config = match &self.config {
            Some(path) => tandem_rig::RigConfig::load(path)?.drone.ardrone,
            None => ArDroneConfig::default(),
        };
        if let Some(address) = self.addr {
            config.address = address;
        }
        if let Some(port) = self.at_port {
            config.at_port = port;
        }
        if let Some(port) = self.navdata_port {
            config.navdata_port = port;
        }
        if let Some(port) = self.control_port {
            config.control_port = port;
        }
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("[drone.ardrone] {e}"))?;
        Ok(config)
    }
}

/// `tandem drone emulate` arguments.
#[derive(Debug, clap::Args)]
pub struct EmulateArgs {
    /// The address to listen on.
    #[arg(long, default_value = "127.0.0.1", value_name = "IP")]
    bind: IpAddr,
    /// The AT-command port (UDP; 0 = any free port).
    #[arg(long, default_value_t = 5556, value_name = "PORT")]
    at_port: u16,
    /// The navdata port (UDP).
    #[arg(long, default_value_t = 5554, value_name = "PORT")]
    navdata_port: u16,
    /// The video port (TCP).
    #[arg(long, default_value_t = 5555, value_name = "PORT")]
    video_port: u16,
    /// The control port (TCP).
    #[arg(long, default_value_t = 5559, value_name = "PORT")]
    control_port: u16,
    /// A PaVE capture to replay on the video port (default: synthetic frames).
    #[arg(long, value_name = "FILE")]
    video: Option<PathBuf>,
    /// Seed of the simulated drone's noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Runs a `tandem drone` subcommand.
pub fn run(command: DroneCommand) -> anyhow::Result<()> {
    match command {
        DroneCommand::Emulate(args) => emulate(&args),
        DroneCommand::Status { link, json, watch } => status(&link, json, watch),
        DroneCommand::Takeoff { link, hover_for } => takeoff(&link, hover_for),
        DroneCommand::Land { link } => land(&link),
        DroneCommand::Hover { link, hover_for } => hover(&link, hover_for),
        DroneCommand::Emergency { link, reset } => emergency(&link, reset),
        DroneCommand::Config(ConfigCommand::Get { link, key, json }) => {
            config_get(&link, key.as_deref(), json)
        }
        DroneCommand::Config(ConfigCommand::Set { link, key, value }) => {
            config_set(&link, &key, &value)
        }
        DroneCommand::Decode { file, compact } => decode(&file, compact),
    }
}

/// Sets `flag` on SIGINT, SIGTERM and SIGHUP (a closed terminal), once per process; later
/// calls share the first flag.
pub(crate) fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let setter = Arc::clone(&flag);
        // Without a handler Ctrl-C kills the process, and the drone's own watchdog takes over
        // (hover, then land): still safe, so a failure to install is not fatal.
        let _ = ctrlc::set_handler(move || setter.store(true, Ordering::Release));
        flag
    })
    .clone()
}

fn emulate(args: &EmulateArgs) -> anyhow::Result<()> {
    let mut config = ArDroneEmulatorConfig::default();
    config.bind = args.bind;
    config.at_port = args.at_port;
    config.navdata_port = args.navdata_port;
    config.video_port = args.video_port;
    config.control_port = args.control_port;
    config.video = args.video.clone();
    config.seed = args.seed;
    let clock = MonotonicClock::new();
    let mut emulator = ArDroneEmulator::bind(&config, tandem_hal::Clock::now(&clock))
        .context("starting the AR.Drone emulator")?;
    let a = emulator.addresses();
    errln!(
        "AR.Drone emulator: AT {} (UDP), navdata {} (UDP), video {} (TCP), control {} (TCP); Ctrl-C stops it",
        a.at,
        a.navdata,
        a.video,
        a.control
    );
    let stop = interrupt_flag();
    emulator
        .run(&clock, &stop)
        .context("running the AR.Drone emulator")?;
    let stats = emulator.stats();
    errln!("stopped: {stats:?}");
    Ok(())
}

/// A driver on its I/O thread, connected (navdata flowing, start-up configuration sent).
fn connect(link: &LinkArgs) -> anyhow::Result<ArDroneHandle> {
    let timeout = link.timeout;
    let config = link.driver_config()?;
    let drone = ArDrone::connect(&config, MonotonicClock::new())?.spawn()?;
    let ready = wait_until(timeout, || drone.phase() == LinkPhase::Ready);
    if !ready {
        let stats = drone.stats();
        if stats.navdata_accepted == 0 {
            bail!(
                "no navdata from {}:{} within {timeout:?} ({} wake-ups sent, {} malformed and {} foreign datagrams dropped): is the drone on, and this host on its Wi-Fi?",
                config.address,
                config.navdata_port,
                stats.wakeups,
                stats.navdata_malformed,
                stats.navdata_foreign
            );
        }
        let failed = drone.with(|d| d.session().last_failed_config().map(str::to_string));
        bail!(
            "navdata flows but the start-up configuration did not finish within {timeout:?} ({} keys acknowledged, {} given up{})",
            stats.configs_acked,
            stats.configs_failed,
            failed.map(|k| format!(", last `{k}`")).unwrap_or_default()
        );
    }
    Ok(drone)
}

/// Polls `done` until it holds or `timeout` passes (or Ctrl-C); whether it held.
fn wait_until(timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
    let interrupted = interrupt_flag();
    let start = Instant::now();
    loop {
        if done() {
            return true;
        }
        if start.elapsed() >= timeout || interrupted.load(Ordering::Acquire) {
            return false;
        }
        std::thread::sleep(POLL);
    }
}

fn flight(drone: &mut ArDroneHandle) -> Option<FlightState> {
    drone.state().ok().map(|s| s.flight)
}

fn status_json(drone: &mut ArDroneHandle) -> serde_json::Value {
    let state = drone.state();
    let (stats, phase, flags, navdata) = drone.with(|d| {
        (
            d.stats(),
            d.phase(),
            d.session().state_flags(),
            d.navdata().copied(),
        )
    });
    let demo = navdata.and_then(|n| n.demo);
    json!({
        "link": phase.as_str(),
        "state": state.as_ref().ok().map(|s| json!({
            "flight": s.flight.as_str(),
            "battery": s.battery,
            "battery_low": s.battery_low,
            "position_m": [s.pose.translation.x, s.pose.translation.y, s.pose.translation.z],
            "yaw_rad": yaw_of(&s.pose),
            "velocity_m_s": [s.velocity.x, s.velocity.y, s.velocity.z],
            "yaw_rate_rad_s": s.yaw_rate,
        })),
        "error": state.as_ref().err().map(ToString::to_string),
        "flags": flags.names().collect::<Vec<_>>(),
        "demo": demo,
        "stats": stats,
    })
}

fn status(link: &LinkArgs, json: bool, watch: bool) -> anyhow::Result<()> {
    let mut drone = connect(link)?;
    let interrupted = interrupt_flag();
    loop {
        let report = status_json(&mut drone);
        if json {
            outln!("{}", serde_json::to_string(&report)?)?;
        } else {
            print_status(&report)?;
        }
        if !watch || interrupted.load(Ordering::Acquire) {
            return Ok(());
        }
        wait_until(Duration::from_secs(1), || false);
        if interrupted.load(Ordering::Acquire) {
            return Ok(());
        }
    }
}

fn print_status(report: &serde_json::Value) -> anyhow::Result<()> {
    let state = &report["state"];
    outln!("link      {}", report["link"].as_str().unwrap_or("?"))?;
    if state.is_null() {
        outln!(
            "state     {}",
            report["error"].as_str().unwrap_or("unknown")
        )?;
    } else {
        outln!("flight    {}", state["flight"].as_str().unwrap_or("?"))?;
        outln!(
            "battery   {:.0} %{}",
            state["battery"].as_f64().unwrap_or(0.0) * 100.0,
            if state["battery_low"].as_bool() == Some(true) {
                " (LOW)"
            } else {
                ""
            }
        )?;
        outln!("position  {} m (odom)", state["position_m"])?;
        outln!(
            "yaw       {:.3} rad",
            state["yaw_rad"].as_f64().unwrap_or(0.0)
        )?;
        outln!("velocity  {} m/s (heading frame)", state["velocity_m_s"])?;
    }
    let flags: Vec<&str> = report["flags"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    outln!("flags     {}", flags.join(" "))?;
    let s = &report["stats"];
    outln!(
        "navdata   {} accepted, {} stale, {} malformed, {} foreign; AT {} datagrams; {} reconnects",
        s["navdata_accepted"],
        s["navdata_stale"],
        s["navdata_malformed"],
        s["navdata_foreign"],
        s["at_datagrams"],
        s["reconnects"]
    )?;
    Ok(())
}

/// How long the safe stop holds the hover before it lands: a few AT periods, so that the
/// hover PCMD is what the drone flies when REF bit 9 drops (`docs/protocols/ardrone.md` §2.3).
const SAFE_STOP_HOVER: Duration = Duration::from_millis(200);
/// The shortest wait for a landing: the drone descends at about 0.5 m/s from up to 10 m.
const LANDING_WAIT: Duration = Duration::from_secs(20);

/// A drone this command has in the air. Dropping it, on every way out of the command (an
/// error, Ctrl-C, SIGTERM, a closed terminal, a panic), makes the safe stop: hover, then land,
/// then wait for the landing. [`land`](Airborne::land) does the same and reports how it went;
/// [`leave_hovering`](Airborne::leave_hovering) is the one way out that does not land.
struct Airborne {
    drone: ArDroneHandle,
    timeout: Duration,
    armed: bool,
}

impl Airborne {
    fn new(drone: ArDroneHandle, timeout: Duration) -> Self {
        Airborne {
            drone,
            timeout,
            armed: true,
        }
    }

    fn drone(&mut self) -> &mut ArDroneHandle {
        &mut self.drone
    }

    fn land(mut self) -> anyhow::Result<()> {
        self.armed = false;
        safe_stop(&mut self.drone, self.timeout)
    }

    fn leave_hovering(mut self) {
        self.armed = false;
    }
}

impl Drop for Airborne {
    fn drop(&mut self) {
        if self.armed
            && let Err(error) = safe_stop(&mut self.drone, self.timeout)
        {
            errln!("safe stop: {error:#}");
        }
    }
}

/// Hover, then land, then wait until landed. Neither Ctrl-C nor a lost link cuts it short: the
/// driver keeps sending the landing while it reconnects, until the wait runs out.
fn safe_stop(drone: &mut ArDroneHandle, timeout: Duration) -> anyhow::Result<()> {
    // A lost link is no reason to skip either: both are recorded and sent once it is back.
    let _ = drone.hover();
    std::thread::sleep(SAFE_STOP_HOVER);
    if let Err(ArDroneError::NotReady { state, .. }) = drone.land() {
        bail!("cannot land: the drone is in {}", state.as_str());
    }
    errln!("landing");
    let start = Instant::now();
    let limit = timeout.max(LANDING_WAIT);
    while start.elapsed() < limit {
        match flight(drone) {
            Some(FlightState::Landed) => {
                errln!("landed");
                return Ok(());
            }
            Some(FlightState::Emergency) => bail!("the drone went into emergency while landing"),
            _ => {}
        }
        std::thread::sleep(POLL);
    }
    bail!(
        "not landed after {limit:?} (flight state {:?})",
        flight(drone)
    )
}

/// Waits `hold`, or until a signal or a lost link; the lost link is the error.
fn hold_or_link_lost(drone: &mut ArDroneHandle, hold: Duration) -> anyhow::Result<()> {
    let mut lost = None;
    wait_until(hold, || match drone.state() {
        Ok(_) => false,
        Err(error) => {
            lost = Some(error);
            true
        }
    });
    match lost {
        Some(error) => Err(error).context("the link to the flying drone"),
        None => Ok(()),
    }
}

fn takeoff(link: &LinkArgs, hold: Duration) -> anyhow::Result<()> {
    let interrupted = interrupt_flag();
    let timeout = link.timeout;
    let mut drone = connect(link)?;
    drone.takeoff().context("take-off")?;
    let mut airborne = Airborne::new(drone, timeout);
    errln!("taking off");
    if !wait_until(timeout.max(Duration::from_secs(10)), || {
        flight(airborne.drone()) == Some(FlightState::Hovering)
    }) {
        let now = flight(airborne.drone());
        if interrupted.load(Ordering::Acquire) {
            return airborne.land();
        }
        bail!("not hovering after take-off (flight state {now:?}); landing");
    }
    errln!("hovering; landing in {hold:?} (Ctrl-C lands now)");
    hold_or_link_lost(airborne.drone(), hold)?;
    airborne.land()
}

fn land(link: &LinkArgs) -> anyhow::Result<()> {
    let mut drone = connect(link)?;
    safe_stop(&mut drone, link.timeout)
}

fn hover(link: &LinkArgs, hold: Duration) -> anyhow::Result<()> {
    let interrupted = interrupt_flag();
    let mut drone = connect(link)?;
    drone.hover().context("hover")?;
    let mut airborne = Airborne::new(drone, link.timeout);
    errln!(
        "holding hover for {hold:?} (flight state {:?}; Ctrl-C lands)",
        flight(airborne.drone())
    );
    hold_or_link_lost(airborne.drone(), hold)?;
    if interrupted.load(Ordering::Acquire) {
        return airborne.land();
    }
    airborne.leave_hovering();
    Ok(())
}

fn emergency(link: &LinkArgs, reset: bool) -> anyhow::Result<()> {
    let timeout = link.timeout;
    let mut drone = connect(link)?;
    let wanted = if reset {
        drone.clear_emergency().context("leaving emergency")?;
        false
    } else {
        drone.emergency().context("emergency")?;
        true
    };
    let confirmed = wait_until(timeout, || {
        drone.with(|d| {
            d.session()
                .state_flags()
                .contains(DroneStateFlags::EMERGENCY)
        }) == wanted
    });
    if !confirmed {
        bail!(
            "the drone did not {} emergency within {timeout:?}",
            if wanted { "enter" } else { "leave" }
        );
    }
    outln!(
        "{}",
        if wanted {
            "emergency: motors cut"
        } else {
            "emergency cleared: landed"
        }
    )?;
    Ok(())
}

fn config_get(link: &LinkArgs, key: Option<&str>, json: bool) -> anyhow::Result<()> {
    let timeout = link.timeout;
    let drone = connect(link)?;
    drone.with(|d| d.start_config_dump())?;
    let mut dump = None;
    wait_until(timeout, || {
        dump = drone.with(|d| d.take_config_dump());
        dump.is_some()
    });
    let dump = dump
        .with_context(|| format!("no configuration dump within {timeout:?}"))?
        .context("reading the configuration dump")?;
    match key {
        Some(key) => {
            let value = dump
                .get(key)
                .with_context(|| format!("the drone has no key `{key}`"))?;
            if json {
                outln!("{}", json!({ key: value }))?;
            } else {
                outln!("{value}")?;
            }
        }
        None if json => {
            let map: serde_json::Map<String, serde_json::Value> = dump
                .iter()
                .map(|(k, v)| (k.to_string(), json!(v)))
                .collect();
            outln!("{}", serde_json::to_string_pretty(&map)?)?;
        }
        None => {
            for (k, v) in dump.iter() {
                outln!("{k} = {v}")?;
            }
        }
    }
    Ok(())
}

fn config_set(link: &LinkArgs, key: &str, value: &str) -> anyhow::Result<()> {
    let timeout = link.timeout;
    let drone = connect(link)?;
    let before = drone.stats();
    drone.with(|d| d.set_config(key, value))?;
    let done = wait_until(timeout, || {
        drone.with(|d| d.session().pending_configs() == 0)
    });
    let after = drone.stats();
    if !done {
        bail!("`{key}` not acknowledged within {timeout:?}");
    }
    if after.configs_failed > before.configs_failed {
        bail!("the drone never acknowledged `{key}` = `{value}`");
    }
    outln!("{key} = {value}: acknowledged")?;
    Ok(())
}

fn decode(file: &PathBuf, compact: bool) -> anyhow::Result<()> {
    let bytes = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    let report = if bytes.starts_with(b"PaVE") {
        decode_pave(&bytes)
    } else if bytes.len() >= 4 && matches!(bytes.get(..4), Some([0x88 | 0x89, 0x77, 0x66, 0x55])) {
        decode_navdata(&bytes).with_context(|| format!("{}: navdata", file.display()))?
    } else {
        let first: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
        bail!(
            "{}: neither navdata (starts 88 77 66 55) nor PaVE video (starts `PaVE`): it starts {}",
            file.display(),
            first.join(" ")
        );
    };
    let text = if compact {
        serde_json::to_string(&report)?
    } else {
        serde_json::to_string_pretty(&report)?
    };
    outln!("{text}")?;
    Ok(())
}

fn decode_navdata(bytes: &[u8]) -> anyhow::Result<serde_json::Value> {
    let decoded = navdata::decode(bytes)?;
    let options: Vec<_> = navdata::options(bytes)?
        .map(|o| json!({ "tag": o.tag, "offset": o.offset, "size": o.bytes.len() }))
        .collect();
    Ok(json!({
        "format": "navdata",
        "bytes": bytes.len(),
        "flags": decoded.state.names().collect::<Vec<_>>(),
        "options": options,
        "navdata": decoded,
    }))
}

fn decode_pave(bytes: &[u8]) -> serde_json::Value {
    let mut walk = pave::frames(bytes);
    let mut frames = Vec::new();
    let mut errors = Vec::new();
    let mut types = std::collections::BTreeMap::<String, usize>::new();
    for frame in walk.by_ref() {
        match frame {
            Ok(frame) => {
                *types
                    .entry(format!("{:?}", frame.header.frame_type).to_lowercase())
                    .or_default() += 1;
                frames.push(json!({
                    "header": frame.header,
                    "payload_bytes": frame.payload.len(),
                }));
            }
            Err(error) => errors.push(error.to_string()),
        }
    }
    json!({
        "format": "pave",
        "bytes": bytes.len(),
        "frames": frames.len(),
        "frame_types": types,
        "skipped_bytes": walk.skipped_bytes(),
        "trailing_bytes": walk.remainder().len(),
        "errors": errors,
        "headers": frames,
    })
}
