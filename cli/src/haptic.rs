//! `tandem haptic`: find haptic devices, check one live, or emulate one.
// A hand-run tool: it paces itself on the wall clock; the drivers never read it.
#![allow(clippy::disallowed_methods)]

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use tandem_hal::{HapticDevice, MonotonicClock, Vector3};

use crate::args::{hertz_in, run_seconds};
use crate::out::{errln, outln};
use tandem_haptics::falcon::{Falcon, FalconConfig};
use tandem_haptics::haply::{Haply, HaplyConfig};
use tandem_haptics::rosbridge::{RosbridgeOmni, RosbridgeOmniConfig};
use tandem_haptics_emulator::falcon::{FalconEmulator, FalconEmulatorConfig};
use tandem_haptics_emulator::haply::{HaplyEmulatorConfig, HaplyServiceEmulator};
use tandem_haptics_emulator::rosbridge::{MockRosbridge, MockRosbridgeConfig};

use crate::drone::interrupt_flag;

/// The largest test force `check --test-force` renders, N: enough to feel, too little to
/// throw a hand.
const MAX_TEST_FORCE: f64 = 1.0;
/// USB ids of the devices `list` recognises (`docs/protocols/haptics.md` §1.1).
const KNOWN_USB: &[(u16, u16, &str)] = &[
    (0x0403, 0xcb48, "Novint Falcon (falcon:)"),
    (
        0x0301,
        0x2988,
        "Geomagic Touch USB (through its ROS driver: rosbridge:)",
    ),
];

/// `tandem haptic` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum HapticCommand {
    /// List the serial ports (marking the haptic devices it knows) and the `/dev/tandem-*`
    /// names the udev rules made.
    List {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Connect to one device and print its pose and buttons live, in `mo` (m, m/s).
    Check {
        /// `falcon:/dev/ttyUSB0`, `haply:ws://HOST:PORT` or `rosbridge:ws://HOST:PORT`.
        #[arg(long, value_name = "KIND:WHERE")]
        device: String,
        /// A rig file whose `[haptic.falcon]`, `[haptic.haply]` or `[haptic.rosbridge]`
        /// section configures the device (the port or URL of `--device` wins).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
        /// The Falcon's firmware file (overrides `[haptic.falcon] firmware`).
        #[arg(long, value_name = "FILE")]
        firmware: Option<PathBuf>,
        /// Lines per second, 0.1 to 1000 (the force is renewed as often).
        #[arg(long, default_value = "10", value_name = "HZ", value_parser = check_rate)]
        rate: f64,
        /// Stop after this many seconds (default: until Ctrl-C, SIGTERM or a hang-up).
        #[arg(long = "for", value_name = "SECONDS", value_parser = run_seconds)]
        run_for: Option<Duration>,
        /// Render a gentle upward force (+Z of `mo`) of this many newtons, at most 1. Off
        /// unless given.
        #[arg(long, value_name = "N")]
        test_force: Option<f64>,
        /// Print one JSON object per line.
        #[arg(long)]
        json: bool,
    },
    /// Run an emulated device for `check` (or the rig) to connect to, until Ctrl-C.
    Emulate {
        /// Which device.
        #[arg(value_enum)]
        device: EmulatedDevice,
        /// Stop after this many seconds.
        #[arg(long = "for", value_name = "SECONDS", value_parser = run_seconds)]
        run_for: Option<Duration>,
    },
}

/// The devices `tandem haptic emulate` can stand in for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EmulatedDevice {
    /// A Novint Falcon on a pseudo-terminal, with a made-up firmware file to upload.
    Falcon,
    /// A Haply Inverse Service with one Inverse3 on a local WebSocket.
    Haply,
    /// A rosbridge server publishing a Phantom Omni's stylus.
    Rosbridge,
}

/// Runs a `tandem haptic` subcommand.
pub fn run(command: HapticCommand) -> anyhow::Result<()> {
    match command {
        HapticCommand::List { json } => list(json),
        HapticCommand::Check {
            device,
            config,
            firmware,
            rate,
            run_for,
            test_force,
            json,
        } => {
            let force = match test_force {
                None => 0.0,
                Some(f) if f.is_finite() && (0.0..=MAX_TEST_FORCE).contains(&f) => f,
                Some(f) => bail!("--test-force: `{f}` N is not in 0 to {MAX_TEST_FORCE} N"),
            };
            let options = CheckOptions {
                // check_rate bounds the rate to [0.1, 1000] Hz: a period of 1 ms to 10 s.
                period: Duration::from_secs_f64(1.0 / rate),
                limit: run_for,
                force,
                json,
            };
            check(&device, config.as_deref(), firmware, &options)
        }
        HapticCommand::Emulate { device, run_for } => emulate(device, run_for),
    }
}

/// `--rate`: 0.1 to 1000 Hz.
fn check_rate(text: &str) -> Result<f64, String> {
    hertz_in(text, 0.1, 1000.0)
}

#[derive(serde::Serialize)]
struct PortInfo {
    port: String,
    usb: Option<String>,
    product: Option<String>,
    known_as: Option<&'static str>,
}

fn list(json: bool) -> anyhow::Result<()> {
    let mut ports = Vec::new();
    for p in serialport::available_ports().context("listing the serial ports")? {
        let (usb, product, known_as) = match &p.port_type {
            serialport::SerialPortType::UsbPort(u) => (
                Some(format!("{:04x}:{:04x}", u.vid, u.pid)),
                u.product.clone(),
                KNOWN_USB
                    .iter()
                    .find(|(v, d, _)| *v == u.vid && *d == u.pid)
                    .map(|(_, _, name)| *name),
            ),
            _ => (None, None, None),
        };
        ports.push(PortInfo {
            port: p.port_name,
            usb,
            product,
            known_as,
        });
    }
    let mut names = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/dev") {
        for entry in dir.flatten() {
            let name = entry.file_name().to_string_lossy().to_string();
            if name.starts_with("tandem-") {
                let target = std::fs::read_link(entry.path())
                    .map(|t| t.display().to_string())
                    .unwrap_or_default();
                names.push((format!("/dev/{name}"), target));
            }
        }
    }
    names.sort();
    if json {
        let names: Vec<_> = names
            .iter()
            .map(|(n, t)| serde_json::json!({ "name": n, "target": t }))
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({ "ports": ports, "udev_names": names })
            )?
        )?;
        return Ok(());
    }
    if ports.is_empty() {
        outln!("no serial ports")?;
    }
    for p in &ports {
        outln!(
            "{:20} {:10} {:30} {}",
            p.port,
            p.usb.as_deref().unwrap_or("-"),
            p.product.as_deref().unwrap_or(""),
            p.known_as.unwrap_or("")
        )?;
    }
    for (name, target) in &names {
        outln!("{name} -> {target}")?;
    }
    if names.is_empty() {
        outln!("no /dev/tandem-* names: the udev rules are not installed (udev/README.md)")?;
    }
    outln!(
        "WebSocket devices are not probed: check haply:ws://localhost:10001 or rosbridge:ws://localhost:9090"
    )?;
    Ok(())
}

struct CheckOptions {
    period: Duration,
    limit: Option<Duration>,
    force: f64,
    json: bool,
}

fn rig_haptic(path: Option<&std::path::Path>) -> anyhow::Result<tandem_rig::HapticSection> {
    Ok(match path {
        Some(path) => tandem_rig::RigConfig::load(path)?.haptic,
        None => tandem_rig::RigConfig::default().haptic,
    })
}

fn check(
    spec: &str,
    config: Option<&std::path::Path>,
    firmware: Option<PathBuf>,
    options: &CheckOptions,
) -> anyhow::Result<()> {
    let Some((kind, place)) = spec.split_once(':') else {
        bail!("--device `{spec}`: give KIND:WHERE, e.g. falcon:/dev/ttyUSB0");
    };
    let section = rig_haptic(config)?;
    let clock = MonotonicClock::new();
    match kind {
        "falcon" => {
            let mut c: FalconConfig = section.falcon;
            c.port = place.to_string();
            if let Some(f) = firmware {
                c.firmware = f;
            }
            let falcon = Falcon::connect(&c, clock).with_context(|| format!("opening {place}"))?;
            errln!("{:?}", falcon.bring_up_report());
            let mut handle = falcon.spawn()?;
            check_loop(&mut handle, options)
        }
        "haply" => {
            let mut c: HaplyConfig = section.haply;
            c.url = place.to_string();
            let mut haply =
                Haply::connect(c, clock).with_context(|| format!("connecting to {place}"))?;
            errln!("device {} of {:?}", haply.device_id(), haply.devices());
            check_loop(&mut haply, options)
        }
        "rosbridge" => {
            let mut c: RosbridgeOmniConfig = section.rosbridge;
            c.url = place.to_string();
            let mut omni = RosbridgeOmni::connect(&c, clock)
                .with_context(|| format!("connecting to {place}"))?;
            errln!(
                "rosbridge is a teleoperation-rate link: force feedback through it is for guidance, not stiff contact"
            );
            check_loop(&mut omni, options)
        }
        other => bail!("--device: `{other}` is not falcon, haply or rosbridge"),
    }
}

/// Holds a device while `check` renders its test force; dropping it, on every way out of the
/// loop (an error, a signal, a closed terminal or pipe, a panic), commands zero force and
/// samples once more so that a driver which sends on `sample()` sends it. The driver's own
/// drop then closes the link with a zero force too.
struct ZeroForceOnDrop<'a, D: HapticDevice> {
    device: &'a mut D,
}

impl<D: HapticDevice> Drop for ZeroForceOnDrop<'_, D> {
    fn drop(&mut self) {
        let _ = self.device.set_force(Vector3::zeros());
        let _ = self.device.sample();
    }
}

fn check_loop<D>(device: &mut D, options: &CheckOptions) -> anyhow::Result<()>
where
    D: HapticDevice,
    D::Error: std::error::Error + Send + Sync + 'static,
{
    let info = device.info();
    errln!(
        "{}: max force {} N, workspace half extents {:?} m, {} Hz{}",
        info.model,
        info.max_force,
        info.workspace_half_extents.as_slice(),
        info.rate_hz,
        if options.force > 0.0 {
            format!("; rendering {} N upward", options.force)
        } else {
            String::new()
        }
    );
    // SIGINT, SIGTERM and SIGHUP (a closed terminal) all set it.
    let interrupted = interrupt_flag();
    let guard = ZeroForceOnDrop { device };
    let began = Instant::now();
    let mut next = began;
    while !interrupted.load(Ordering::Acquire) && options.limit.is_none_or(|l| began.elapsed() < l)
    {
        if let Err(e) = guard
            .device
            .set_force(Vector3::new(0.0, 0.0, options.force))
        {
            errln!("set_force: {e}");
        }
        match guard.device.sample() {
            Ok(s) => {
                let p = s.pose.translation.vector;
                if options.json {
                    outln!(
                        "{}",
                        serde_json::json!({
                            "t": s.stamp.as_secs_f64(),
                            "position": [p.x, p.y, p.z],
                            "velocity": [s.velocity.x, s.velocity.y, s.velocity.z],
                            "primary": s.buttons.primary,
                            "secondary": s.buttons.secondary,
                        })
                    )?;
                } else {
                    outln!(
                        "t {:9.3} s  x {:+.4}  y {:+.4}  z {:+.4} m  v {:+.3} {:+.3} {:+.3} m/s  buttons {}{}",
                        s.stamp.as_secs_f64(),
                        p.x,
                        p.y,
                        p.z,
                        s.velocity.x,
                        s.velocity.y,
                        s.velocity.z,
                        if s.buttons.primary { "P" } else { "-" },
                        if s.buttons.secondary { "S" } else { "-" },
                    )?;
                }
            }
            Err(e) => {
                let kind = tandem_hal::Error::kind(&e);
                errln!("sample: {e} ({kind})");
                if kind == tandem_hal::ErrorKind::Disconnected {
                    return Err(anyhow::Error::new(e).context("the device is gone"));
                }
            }
        }
        next += options.period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    drop(guard);
    Ok(())
}

fn emulate(device: EmulatedDevice, limit: Option<Duration>) -> anyhow::Result<()> {
    let interrupted = interrupt_flag();
    let began = Instant::now();
    let wait = || {
        while !interrupted.load(Ordering::Acquire) && limit.is_none_or(|l| began.elapsed() < l) {
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    match device {
        EmulatedDevice::Falcon => {
            // The real firmware is Novint's and never shipped: the emulator takes any blob.
            let firmware: Vec<u8> = (0..1024u32).map(|i| (i * 7 + 3) as u8).collect();
            let path =
                std::env::temp_dir().join(format!("tandem-falcon-{}.bin", std::process::id()));
            std::fs::write(&path, &firmware)
                .with_context(|| format!("writing {}", path.display()))?;
            let emulator = FalconEmulator::bind(FalconEmulatorConfig::new(firmware))?;
            errln!(
                "Falcon emulator on {} (tandem haptic check --device falcon:{} --firmware {})",
                emulator.path(),
                emulator.path(),
                path.display()
            );
            wait();
            drop(emulator);
            let _ = std::fs::remove_file(&path);
        }
        EmulatedDevice::Haply => {
            let emulator = HaplyServiceEmulator::bind(HaplyEmulatorConfig::default())?;
            errln!(
                "Haply service emulator on {} (tandem haptic check --device haply:{})",
                emulator.url(),
                emulator.url()
            );
            wait();
        }
        EmulatedDevice::Rosbridge => {
            let config = MockRosbridgeConfig {
                auto_publish: true,
                ..MockRosbridgeConfig::default()
            };
            let mock = MockRosbridge::bind(config, MonotonicClock::new())?;
            errln!(
                "rosbridge emulator on {} (tandem haptic check --device rosbridge:{})",
                mock.url(),
                mock.url()
            );
            wait();
        }
    }
    Ok(())
}
