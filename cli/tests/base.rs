//! `tandem base jog` on the simulated base, with keys fed on a pipe.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::io::Write;
use std::process::{Command, Stdio};

fn jog(keys: &[u8], extra: &[&str]) -> (String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["base", "jog", "--for", "10"])
        .args(extra)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(keys).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    (
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn final_pose(stdout: &str) -> (f64, f64, f64) {
    let numbers: Vec<f64> = stdout
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    (numbers[0], numbers[1], numbers[2])
}

#[test]
fn a_held_key_moves_the_base_and_its_release_stops_it() {
    // One press, held for the first-hold time, then released (end of input).
    let (stdout, stderr) = jog(b"w", &["--first-hold", "1.0"]);
    assert!(stderr.contains("moving w"), "{stderr}");
    assert!(stderr.contains("quick stop"), "{stderr}");
    let (x, y, theta) = final_pose(&stdout);
    // 0.1 m/s for most of a second: a lower bound only (the clock is the wall's).
    assert!(x > 0.03, "{stdout}");
    assert!(y.abs() < 0.01 && theta.abs() < 0.01, "{stdout}");
}

#[test]
fn the_keys_map_to_their_directions() {
    let (stdout, _) = jog(b"d", &["--first-hold", "1.0"]);
    let (x, y, _) = final_pose(&stdout);
    assert!(y < -0.03 && x.abs() < 0.01, "right moves to -y: {stdout}");
    let (stdout, _) = jog(b"q", &["--first-hold", "1.0"]);
    let (_, _, theta) = final_pose(&stdout);
    assert!(theta > 0.05, "q turns counter-clockwise: {stdout}");
    // x quits at once, without moving.
    let (stdout, stderr) = jog(b"x", &[]);
    assert!(!stderr.contains("moving"), "{stderr}");
    assert!(final_pose(&stdout).0.abs() < 1e-9);
}

#[test]
fn bad_durations_and_a_bind_without_a_peer_are_refused() {
    for args in [
        &["--hold", "0"][..],
        &["--first-hold=-1"],
        &["--for", "1e300"],
        &["--bind", "127.0.0.1:0"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
            .args(["base", "jog"])
            .args(args)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("range") || stderr.contains("--udp-peer"),
            "{args:?}: {stderr}"
        );
    }
}

/// What the in-test drives saw, per node 1..=3.
#[derive(Debug, Default)]
struct Seen {
    /// The wheel's speed, increments/s.
    velocity: [f64; 3],
    /// An RPDO1 controlword "enable operation" (0x000F) arrived.
    enabled: [bool; 3],
    /// An RPDO1 controlword "quick stop" (0x0002) arrived after operation was enabled: the
    /// master's own quick stop, not the drive's reaction to a lost master.
    quick_stop: [bool; 3],
}

/// Three emulated drives (nodes 1..=3) on an in-memory bus bridged to a loopback UDP socket,
/// paced by the wall clock on their own thread until `stop`; the socket answers whoever talks
/// to it (the jog binds a free port).
fn emulated_drives() -> (
    std::net::SocketAddr,
    std::sync::Arc<std::sync::Mutex<Seen>>,
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<()>,
) {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    use tandem_canopen::{CanBus, MemBus, UdpBus};
    use tandem_canopen_emulator::{CanOpenDriveEmulator, DriveEmulatorConfig};
    use tandem_hal::{Clock, MonoTime, MonotonicClock};

    let mut udp = UdpBus::bind("127.0.0.1:0".parse().unwrap()).unwrap();
    udp.learn_peers(true);
    let address = udp.local_addr().unwrap();
    let seen = Arc::new(Mutex::new(Seen::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let (seen_in, stop_in) = (Arc::clone(&seen), Arc::clone(&stop));
    let thread = std::thread::spawn(move || {
        let hub = MemBus::new();
        let mut bridge = hub.endpoint();
        let mut drives: Vec<_> = (1..=3)
            .map(|n| {
                CanOpenDriveEmulator::bind(hub.endpoint(), DriveEmulatorConfig::new(n)).unwrap()
            })
            .collect();
        let clock = MonotonicClock::new();
        let mut wait = tandem_io::DeadlineWait::new().unwrap();
        // The stop flag is looked at on this grid when neither a frame nor a drive's deadline
        // wakes the loop sooner.
        let look = std::time::Duration::from_millis(2);
        let mut next_look = clock.now();
        while !stop_in.load(Ordering::Acquire) {
            while let Some(frame) = udp.try_recv().unwrap() {
                if (0x201..=0x203).contains(&frame.id()) && frame.len() >= 2 {
                    let wheel = usize::from(frame.id() - 0x201);
                    let cw = u16::from_le_bytes([frame.data()[0], frame.data()[1]]);
                    let mut seen = seen_in.lock().unwrap();
                    if cw & 0x008F == 0x000F {
                        seen.enabled[wheel] = true;
                    }
                    if cw & 0x0086 == 0x0002 && seen.enabled[wheel] {
                        seen.quick_stop[wheel] = true;
                    }
                }
                bridge.send(&frame).unwrap();
            }
            let now = clock.now();
            for d in &mut drives {
                d.step(now).unwrap();
            }
            while let Some(frame) = bridge.try_recv().unwrap() {
                let _ = udp.send(&frame);
            }
            {
                let mut seen = seen_in.lock().unwrap();
                for (v, d) in seen.velocity.iter_mut().zip(&drives) {
                    *v = d.node().velocity();
                }
            }
            while next_look <= now {
                next_look += look;
            }
            let deadline = drives
                .iter()
                .filter_map(|d| d.node().next_deadline())
                .fold(next_look, MonoTime::min);
            udp.wait_until(&mut wait, &clock, deadline).unwrap();
        }
    });
    (address, seen, stop, thread)
}

/// Waits for `done` on what the drives saw, up to `limit` of wall time.
#[allow(clippy::disallowed_methods)] // A bound on the wait, not a timing assertion.
fn wait_for(
    seen: &std::sync::Mutex<Seen>,
    limit: std::time::Duration,
    done: impl Fn(&Seen) -> bool,
) -> bool {
    let began = std::time::Instant::now();
    loop {
        if done(&seen.lock().unwrap()) {
            return true;
        }
        if began.elapsed() > limit {
            return false;
        }
        std::thread::yield_now();
    }
}

#[test]
fn sigterm_mid_motion_quick_stops_the_canopen_drives() {
    use std::sync::atomic::Ordering;
    use std::time::Duration;
    let (address, seen, stop, thread) = emulated_drives();
    // The drives' own watch on the master far away: only the jog's safe stop can stop them
    // in the time this test waits.
    let config = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("jog-sigterm.toml");
    std::fs::write(
        &config,
        "[base.canopen]\nconsumer_heartbeat_time = 30.0\nrpdo_timeout = 30.0\n",
    )
    .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["base", "jog", "--for", "120", "--first-hold", "100"])
        .args(["--udp-peer", &address.to_string()])
        .arg("--config")
        .arg(&config)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut keys = child.stdin.take().unwrap();
    keys.write_all(b"w").unwrap();
    let moving = wait_for(&seen, Duration::from_secs(60), |s| {
        s.velocity.iter().any(|v| v.abs() > 100.0)
    });
    if !moving {
        let _ = child.kill();
        let out = child.wait_with_output().unwrap();
        panic!("never moved: {}", String::from_utf8_lossy(&out.stderr));
    }
    nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(i32::try_from(child.id()).unwrap()),
        nix::sys::signal::Signal::SIGTERM,
    )
    .unwrap();
    let out = child.wait_with_output().unwrap();
    drop(keys);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("quick stop"), "{stderr}");
    let stopped = wait_for(&seen, Duration::from_secs(20), |s| {
        s.velocity.iter().all(|v| *v == 0.0)
    });
    stop.store(true, Ordering::Release);
    thread.join().unwrap();
    let seen = seen.lock().unwrap();
    assert_eq!(seen.quick_stop, [true; 3], "{seen:?}\n{stderr}");
    assert!(stopped, "{seen:?}");
}
