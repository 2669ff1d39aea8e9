//! The emulator's navdata rate on the wall clock: full navdata (200 Hz) and demo navdata
//! (15 Hz) as a client on loopback receives them.
//!
//! The emulator runs [`ArDroneEmulator::run`] on its own thread with the monotonic clock. The
//! client does what the driver does: the wake-up on the navdata port, `AT*CONFIG` of
//! `general:navdata_demo` (`FALSE` for full, `TRUE` for demo), then `AT*COMWDG` and a hover
//! PCMD every 30 ms, waiting on absolute deadlines with the navdata socket watched. The
//! intervals between the packets it receives are summarised, after a 0.5 s warm-up. In the
//! same run, the bare deadline loop of the same period (doing nothing) is measured for as long,
//! so that what the machine does to any loop of that period can be told apart from what the
//! emulator adds.
//!
//! Run: `cargo bench -p tandem-ardrone-emulator --bench navdata_rate` (10 s per mode;
//! `ARDRONE_RATE_SECONDS=20` for more; `cargo test --benches` runs 1 s per mode).
#![allow(
    missing_docs,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing
)]
#![allow(clippy::disallowed_methods, clippy::print_stdout)] // A wall-clock benchmark.

use std::net::UdpSocket;
use std::os::fd::AsFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tandem_ardrone::at::{AtCommand, Datagram, PcmdFlags};
use tandem_ardrone_emulator::{ArDroneEmulator, ArDroneEmulatorConfig};
use tandem_hal::{Clock, MonotonicClock};
use tandem_io::DeadlineWait;
use tandem_test_support::timing::{Periods, bare_deadline_loop};

const COMMAND_PERIOD: Duration = Duration::from_millis(30);
const WARM_UP: Duration = Duration::from_millis(500);
const HOVER: AtCommand<'static> = AtCommand::Pcmd {
    flags: PcmdFlags::HOVER,
    roll: 0.0,
    pitch: 0.0,
    gaz: 0.0,
    yaw: 0.0,
};

/// The arrival instants of the navdata packets a client receives over `total` after the
/// warm-up, with `general:navdata_demo` set to `demo`; and the emulator's counters.
fn arrivals(demo: &str, total: Duration) -> (Vec<Instant>, String) {
    let clock = MonotonicClock::new();
    let config = ArDroneEmulatorConfig::default().ephemeral();
    let mut emulator = ArDroneEmulator::bind(&config, clock.now()).unwrap();
    let addresses = emulator.addresses();
    let stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let server = scope.spawn(|| {
            emulator.run(&clock, &stop).unwrap();
            emulator.stats()
        });
        let at = UdpSocket::bind("127.0.0.1:0").unwrap();
        let nav = UdpSocket::bind("127.0.0.1:0").unwrap();
        nav.set_nonblocking(true).unwrap();
        let mut wait = DeadlineWait::new().unwrap();
        let mut seq = 0u32;
        let mut send = |commands: &[AtCommand<'_>]| {
            let mut datagram = Datagram::new();
            for command in commands {
                seq += 1;
                datagram.push(seq, command).unwrap();
            }
            at.send_to(datagram.as_bytes(), addresses.at).unwrap();
        };
        nav.send_to(&1i32.to_le_bytes(), addresses.navdata).unwrap();
        send(&[AtCommand::Config {
            key: "general:navdata_demo",
            value: demo,
        }]);
        let start = clock.now();
        let measure_from = start + WARM_UP;
        let end = measure_from + total;
        let mut next_command = start;
        let mut got = Vec::with_capacity(total.as_millis() as usize / 4);
        let mut buffer = [0u8; 4096];
        while clock.now() < end {
            if clock.now() >= next_command {
                send(&[AtCommand::ComWdg, HOVER]);
                next_command += COMMAND_PERIOD;
            }
            wait.until(&[nav.as_fd()], &clock, next_command.min(end))
                .unwrap();
            while let Ok((len, _)) = nav.recv_from(&mut buffer) {
                // Bootstrap packets (24 bytes) come before the configuration takes.
                if len > 24 && clock.now() >= measure_from {
                    got.push(Instant::now());
                }
            }
        }
        stop.store(true, Ordering::Release);
        let stats = server.join().unwrap();
        (
            got,
            format!(
                "sent {} navdata, {} send errors, {} AT datagrams",
                stats.navdata_sent, stats.navdata_send_errors, stats.at_datagrams
            ),
        )
    })
}

fn main() {
    let seconds = tandem_test_support::timing::bench_seconds("ARDRONE_RATE_SECONDS", 10);
    let total = Duration::from_secs(seconds);
    println!(
        "AR.Drone emulator navdata on loopback, {seconds} s per mode, emulator on its own thread"
    );
    for (name, demo, period) in [
        ("full (200 Hz)", "FALSE", Duration::from_millis(5)),
        ("demo (15 Hz)", "TRUE", Duration::from_nanos(66_666_667)),
    ] {
        let (got, stats) = arrivals(demo, total);
        println!("{name:<14} emulator   {}  ({stats})", Periods::of(&got));
        let bare = bare_deadline_loop(period, total);
        println!("{name:<14} bare loop  {}", Periods::of(&bare));
    }
}
