//! `tandem drone`, run as a user runs it: `decode` on the captures, and every bring-up command
//! against `tandem drone emulate` in another process, over loopback in real time.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

use common::{Lines, Running};

fn tandem(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(args)
        .output()
        .expect("run tandem")
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../drivers/ardrone/tests/fixtures/{name}"))
}

fn json_of(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn decode_prints_a_navdata_capture_as_json() {
    let path = fixture("node-ar-drone_navdata.bin");
    let v = json_of(&tandem(&["drone", "decode", path.to_str().unwrap()]));
    assert_eq!(v["format"], "navdata");
    assert_eq!(v["bytes"], 2120);
    assert_eq!(v["navdata"]["sequence"], 300711);
    assert_eq!(v["navdata"]["checksum"], 46179);
    assert_eq!(v["navdata"]["demo"]["battery_percent"], 50);
    assert_eq!(v["options"].as_array().unwrap().len(), 28);
    assert_eq!(v["options"][22]["tag"], 22);
    let flags: Vec<&str> = v["flags"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert!(
        flags.contains(&"command_ack") && flags.contains(&"com_watchdog"),
        "{flags:?}"
    );
    assert!(!flags.contains(&"fly"));
}

#[test]
fn decode_prints_a_pave_capture_as_json() {
    let path = fixture("python-ardrone_ardrone2_video_example.capture");
    let v = json_of(&tandem(&[
        "drone",
        "decode",
        "--compact",
        path.to_str().unwrap(),
    ]));
    assert_eq!(v["format"], "pave");
    assert_eq!(v["frames"], 56);
    assert_eq!(v["frame_types"]["idr"], 4);
    assert_eq!(v["frame_types"]["p"], 52);
    assert_eq!(v["trailing_bytes"], 1);
    assert_eq!(v["headers"][0]["header"]["frame_number"], 190195);
}

#[test]
fn decode_refuses_what_it_cannot_read_and_says_why() {
    let dir = std::env::temp_dir().join(format!("tandem-drone-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let junk = dir.join("junk.bin");
    std::fs::write(&junk, b"hello world").unwrap();
    let out = tandem(&["drone", "decode", junk.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("neither navdata") && err.contains("68 65 6c 6c"),
        "{err}"
    );
    // A navdata packet with a bad checksum: the error names it.
    let mut bad = std::fs::read(fixture("node-ar-drone_navdata.bin")).unwrap();
    bad[23] = bad[23].wrapping_add(1);
    let bad_path = dir.join("bad.bin");
    std::fs::write(&bad_path, &bad).unwrap();
    let out = tandem(&["drone", "decode", bad_path.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr).to_lowercase();
    assert!(err.contains("checksum"), "{err}");
    let out = tandem(&["drone", "decode", dir.join("missing.bin").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.bin"));
}

/// `tandem drone emulate` on ephemeral ports; killed when dropped.
struct Emulator {
    child: std::process::Child,
    ports: [String; 3],
    /// Kept so that the emulator's stderr has a reader for as long as it runs.
    _stderr: Lines,
}

impl Emulator {
    fn start() -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
            .args([
                "drone",
                "emulate",
                "--at-port",
                "0",
                "--navdata-port",
                "0",
                "--video-port",
                "0",
                "--control-port",
                "0",
            ])
            .stderr(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()
            .unwrap();
        let mut stderr = Lines::of(child.stderr.take().unwrap());
        let line = stderr.next_line().expect("the emulator's first line");
        // "AR.Drone emulator: AT 127.0.0.1:P (UDP), navdata 127.0.0.1:P (UDP), video ..., control 127.0.0.1:P (TCP)"
        let port_after = |name: &str| {
            let rest = &line[line
                .find(&format!("{name} 127.0.0.1:"))
                .unwrap_or_else(|| panic!("{line}"))
                + name.len()
                + 11..];
            rest.chars()
                .take_while(char::is_ascii_digit)
                .collect::<String>()
        };
        let ports = [
            port_after("AT"),
            port_after("navdata"),
            port_after("control"),
        ];
        Emulator {
            child,
            ports,
            _stderr: stderr,
        }
    }

    fn run(&self, args: &[&str]) -> Output {
        tandem(&self.args(args))
    }

    fn args<'a>(&'a self, args: &[&'a str]) -> Vec<&'a str> {
        let mut all: Vec<&str> = vec!["drone"];
        all.extend_from_slice(args);
        all.extend_from_slice(&[
            "--addr",
            "127.0.0.1",
            "--at-port",
            &self.ports[0],
            "--navdata-port",
            &self.ports[1],
            "--control-port",
            &self.ports[2],
        ]);
        all
    }

    /// `tandem drone ARGS` in the background, and its stderr's lines.
    fn spawn(&self, args: &[&str]) -> (Running, Lines) {
        let mut child = Running::spawn(
            common::tandem()
                .args(self.args(args))
                .stdout(Stdio::null())
                .stderr(Stdio::piped()),
        );
        let stderr = child.stderr();
        (child, stderr)
    }

    fn flight(&self) -> String {
        let status: serde_json::Value =
            serde_json::from_str(&ok(&self.run(&["status", "--json"]))).unwrap();
        status["state"]["flight"].as_str().unwrap().to_string()
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "stdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

#[test]
fn bring_up_commands_work_against_the_emulator() {
    let emulator = Emulator::start();

    let status: serde_json::Value =
        serde_json::from_str(&ok(&emulator.run(&["status", "--json"]))).unwrap();
    assert_eq!(status["link"], "ready");
    assert_eq!(status["state"]["flight"], "landed");
    assert!(status["state"]["battery"].as_f64().unwrap() > 0.5);
    let text = ok(&emulator.run(&["status"]));
    assert!(text.contains("flight    landed"), "{text}");

    assert_eq!(
        ok(&emulator.run(&["config", "get", "control:altitude_max"])).trim(),
        "10000"
    );
    let all = ok(&emulator.run(&["config", "get", "--json"]));
    let all: serde_json::Value = serde_json::from_str(&all).unwrap();
    assert_eq!(all["general:navdata_demo"], "TRUE");
    let set = ok(&emulator.run(&["config", "set", "video:video_codec", "131"]));
    assert!(set.contains("acknowledged"), "{set}");
    assert_eq!(
        ok(&emulator.run(&["config", "get", "video:video_codec"])).trim(),
        "131"
    );
    let missing = emulator.run(&["config", "get", "no:such_key"]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no:such_key"));

    let flight = emulator.run(&["takeoff", "--for", "0.5"]);
    ok(&flight);
    let log = String::from_utf8_lossy(&flight.stderr);
    assert!(log.contains("hovering") && log.contains("landed"), "{log}");
    ok(&emulator.run(&["land"]));

    assert!(ok(&emulator.run(&["emergency"])).contains("motors cut"));
    let status: serde_json::Value =
        serde_json::from_str(&ok(&emulator.run(&["status", "--json"]))).unwrap();
    assert_eq!(status["state"]["flight"], "emergency");
    let refused = emulator.run(&["takeoff", "--for", "0.5"]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("emergency"));
    assert!(ok(&emulator.run(&["emergency", "--reset"])).contains("cleared"));
}

#[test]
fn status_without_a_drone_says_what_it_tried() {
    // A port nothing listens on: wake-ups go unanswered.
    let silent = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = silent.local_addr().unwrap().port().to_string();
    let out = tandem(&[
        "drone",
        "status",
        "--addr",
        "127.0.0.1",
        "--navdata-port",
        &port,
        "--timeout",
        "0.5",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no navdata from 127.0.0.1") && err.contains("wake-ups sent"),
        "{err}"
    );
}

#[test]
fn a_bad_rig_file_names_the_key() {
    let dir = std::env::temp_dir().join(format!("tandem-drone-rig-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, "[drone.ardrone]\ncommand_period = 0.2\n").unwrap();
    let out = tandem(&["drone", "status", "--config", rig.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("command_period"), "{err}");
}

#[test]
fn decode_into_a_closed_pipe_fails_cleanly_without_a_panic() {
    // `tandem drone decode FILE | head` with head already gone: stdout is a pipe with no reader.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let path = fixture("node-ar-drone_navdata.bin");
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["drone", "decode", path.to_str().unwrap()])
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.code(), Some(74), "{err}");
    assert!(err.contains("standard output"), "{err}");
}

#[test]
fn duration_flags_outside_their_range_are_refused_before_connecting() {
    for bad in ["-1", "nan", "1e300", "0"] {
        let flag = format!("--for={bad}");
        let out = tandem(&["drone", "takeoff", "--addr", "127.0.0.1", &flag]);
        assert_eq!(out.status.code(), Some(2), "--for {bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains("--for"), "{err}");
        let flag = format!("--timeout={bad}");
        let out = tandem(&["drone", "status", &flag]);
        assert_eq!(out.status.code(), Some(2), "--timeout {bad}");
    }
}

fn signal(pid: u32, signal: nix::sys::signal::Signal) {
    let pid = nix::unistd::Pid::from_raw(i32::try_from(pid).unwrap());
    nix::sys::signal::kill(pid, signal).unwrap();
}

#[test]
fn sigterm_while_hovering_hovers_then_lands() {
    let emulator = Emulator::start();
    let (mut child, mut stderr) = emulator.spawn(&["takeoff", "--for", "3600"]);
    stderr.until("hovering");
    child.signal(nix::sys::signal::Signal::SIGTERM);
    let log = stderr.until("landed");
    assert!(log.contains("landing"), "{log}");
    assert_eq!(child.wait(), Some(0), "{}", stderr.seen());
    assert_eq!(emulator.flight(), "landed");
}

#[test]
fn a_closed_terminal_while_hovering_lands_the_drone() {
    let emulator = Emulator::start();
    let (mut flying, mut stderr) = emulator.spawn(&["takeoff", "--for", "3600"]);
    stderr.until("hovering");
    // Its terminal goes away: stderr loses its reader (the pipe closes at the next line the
    // reading thread can no longer hand over), and SIGHUP arrives.
    drop(stderr);
    flying.signal(nix::sys::signal::Signal::SIGHUP);
    // An exit code, not death by the signal: the safe stop ran.
    assert!(flying.wait().is_some(), "killed by the signal");
    assert_eq!(emulator.flight(), "landed");
}

#[test]
fn sigint_while_holding_a_hover_lands_the_drone() {
    let emulator = Emulator::start();
    // A flying drone, left hovering by a client that died. (`hover` connects with REF bit 9
    // clear, as every new session does, so the drone may already be descending when it takes
    // over; what this shows is that SIGINT runs `hover`'s safe stop to the end.)
    let (flying, mut stderr) = emulator.spawn(&["takeoff", "--for", "3600"]);
    stderr.until("hovering");
    drop(flying);
    let (mut hover, mut stderr) = emulator.spawn(&["hover", "--for", "3600"]);
    stderr.until("holding hover");
    hover.signal(nix::sys::signal::Signal::SIGINT);
    stderr.until("landed");
    assert_eq!(hover.wait(), Some(0), "{}", stderr.seen());
    assert_eq!(emulator.flight(), "landed");
}

#[test]
fn a_lost_link_while_hovering_is_an_error_that_still_lands_the_drone() {
    let emulator = Emulator::start();
    let (mut flying, mut stderr) = emulator.spawn(&["takeoff", "--for", "3600"]);
    stderr.until("hovering");
    // The drone goes silent (its process stopped): the flying command's link goes stale, for
    // as long as it takes, whatever the machine's load. The drone answers again once the safe
    // stop has begun, and takes the landing sent meanwhile.
    signal(emulator.child.id(), nix::sys::signal::Signal::SIGSTOP);
    let mut log = stderr.until("landing");
    signal(emulator.child.id(), nix::sys::signal::Signal::SIGCONT);
    log.push_str(&stderr.until("landed"));
    let rest = stderr.rest().join("\n");
    let code = flying.wait();
    assert_ne!(code, Some(0), "{log}{rest}");
    assert!(rest.contains("link to the flying drone"), "{log}{rest}");
    assert_eq!(emulator.flight(), "landed");
}
