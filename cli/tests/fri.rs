//! `tandem fri`, run as a user runs it: the KRC emulator driven from standard input, and
//! `monitor` and `hold` against it in other processes, over loopback in real time.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::UdpSocket;
use std::process::{Child, ChildStderr, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use tandem_fri::codec::{
    CMD_SIZE, CmdData, FriControl, FriQuality, FriState, Header, MSR_SIZE, MsrData,
};
use tandem_hal::{Clock, LWR4_LIMITS, MonotonicClock};

fn tandem() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
}

/// Kills the child when dropped.
struct Running(Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The first line of `stderr`, and the port after `needle` in it.
fn port_in_first_line(stderr: ChildStderr, needle: &str) -> (String, BufReader<ChildStderr>) {
    let mut reader = BufReader::new(stderr);
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    let at = line
        .find(needle)
        .unwrap_or_else(|| panic!("no `{needle}` in `{line}`"))
        + needle.len();
    let port: String = line[at..]
        .chars()
        .take_while(char::is_ascii_digit)
        .collect();
    (port, reader)
}

/// `tandem fri emulate` at a 2 ms cycle sending to the remote on `port`, calling friOpen and
/// friStart as soon as the quality allows it.
fn emulator_starting_for(port: &str) -> Running {
    emulator_command(port)
        .stdout(Stdio::null())
        .spawn()
        .map(Running)
        .unwrap()
}

fn emulator_command(port: &str) -> Command {
    let mut command = tandem();
    command
        .args([
            "fri",
            "emulate",
            "--port",
            "0",
            "--cycle-ms",
            "2",
            "--remote",
            &format!("127.0.0.1:{port}"),
            "--start",
            "--for",
            "20",
        ])
        .stdin(Stdio::null())
        .stderr(Stdio::null());
    command
}

#[test]
fn the_emulator_takes_krl_calls_on_standard_input() {
    let mut child = tandem()
        .args(["fri", "emulate", "--port", "0", "--remote", "127.0.0.1:9"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    writeln!(stdin, "status\nopen 2\nstart\nbogus\nclose\nquit").unwrap();
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("state off"), "{text}");
    assert!(text.contains("friOpen: monitor"), "{text}");
    // Nobody answers on port 9: the quality is too low to start.
    assert!(text.contains("error:"), "{text}");
    assert!(text.contains("unknown command `bogus`"), "{text}");
    assert!(text.contains("friClose: off"), "{text}");
}

#[test]
fn monitor_and_hold_follow_the_emulated_krc_into_command_mode() {
    // The remote first, on any free port; the KRC emulator is then told where it is.
    let mut monitor = tandem()
        .args([
            "fri",
            "monitor",
            "--port",
            "0",
            "--krc",
            "127.0.0.1",
            "--for",
            "20",
            "--every",
            "0.1",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (port, _stderr) = port_in_first_line(monitor.stderr.take().unwrap(), "remote on 0.0.0.0:");
    let stdout = BufReader::new(monitor.stdout.take().unwrap());
    let _monitor = Running(monitor);
    let _emulator = emulator_starting_for(&port);
    let mut seen = Vec::new();
    for line in stdout.lines() {
        let line = line.unwrap();
        let v: serde_json::Value = serde_json::from_str(&line).unwrap();
        if let Some(mode) = v["link"]["mode"].as_str() {
            seen.push(mode.to_string());
            if mode == "command" {
                assert!(v["measured_deg"].as_array().unwrap().len() == 7);
                assert!(
                    v["statistics"]["answer_rate"].as_f64().unwrap() > 0.9,
                    "{v}"
                );
                return;
            }
        }
    }
    panic!("never saw command mode: {seen:?}");
}

#[test]
fn hold_says_when_it_holds_the_arm() {
    let mut hold = tandem()
        .args([
            "fri",
            "hold",
            "--port",
            "0",
            "--krc",
            "127.0.0.1",
            "--for",
            "20",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (port, stderr) = port_in_first_line(hold.stderr.take().unwrap(), "remote on 0.0.0.0:");
    let _hold = Running(hold);
    let _emulator = emulator_starting_for(&port);
    for line in stderr.lines() {
        let line = line.unwrap();
        if line.contains("holding the arm where it is") {
            return;
        }
    }
    panic!("hold never held");
}

#[test]
fn bad_arguments_are_named() {
    let out = tandem()
        .args(["fri", "emulate", "--cycle-ms", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--cycle-ms"));
    let dir = std::env::temp_dir().join(format!("tandem-fri-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, "[arm.fri]\nvelocity_scale = 2.0\n").unwrap();
    let out = tandem()
        .args([
            "fri",
            "monitor",
            "--config",
            rig.to_str().unwrap(),
            "--for",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("velocity_scale"));
}

/// `tandem fri hold` against an emulated KRC, until it says it holds the arm: the hold (its
/// stdout piped when `stdout` is), its stderr, and the emulator with its stdout.
fn holding(
    stdout: bool,
) -> (
    Running,
    BufReader<ChildStderr>,
    Running,
    BufReader<ChildStdout>,
) {
    let mut hold = tandem()
        .args([
            "fri",
            "hold",
            "--port",
            "0",
            "--krc",
            "127.0.0.1",
            "--for",
            "20",
            "--every",
            "0.05",
        ])
        .stdout(if stdout {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (port, mut stderr) = port_in_first_line(hold.stderr.take().unwrap(), "remote on 0.0.0.0:");
    let mut emulator = emulator_command(&port)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let emulator_out = BufReader::new(emulator.stdout.take().unwrap());
    let hold = Running(hold);
    let emulator = Running(emulator);
    let mut line = String::new();
    loop {
        line.clear();
        assert!(
            stderr.read_line(&mut line).unwrap() > 0,
            "hold ended before it held"
        );
        if line.contains("holding the arm where it is") {
            return (hold, stderr, emulator, emulator_out);
        }
    }
}

/// The rest of `stderr` (the process has ended or is ending).
fn rest(mut stderr: BufReader<ChildStderr>) -> String {
    let mut text = String::new();
    stderr.read_to_string(&mut text).unwrap();
    text
}

/// Whether the emulator reports that the remote's request took it to monitor mode.
fn emulator_stopped_for_the_remote(stdout: BufReader<ChildStdout>) -> bool {
    stdout
        .lines()
        .map_while(Result::ok)
        .any(|l| l.contains("friStop: monitor (the remote asked for monitor mode)"))
}

fn signal(child: &Running, signal: Signal) {
    kill(Pid::from_raw(i32::try_from(child.0.id()).unwrap()), signal).unwrap();
}

#[test]
fn a_signal_while_holding_ends_in_the_safe_stop() {
    for name in [Signal::SIGTERM, Signal::SIGINT, Signal::SIGHUP] {
        let (mut hold, stderr, emulator, emulator_out) = holding(false);
        signal(&hold, name);
        let status = hold.0.wait().unwrap();
        let text = rest(stderr);
        assert!(status.success(), "{name}: {status}: {text}");
        assert!(
            text.contains("safe stop: the KRC is in Monitor mode"),
            "{name}: {text}"
        );
        assert!(emulator_stopped_for_the_remote(emulator_out), "{name}");
        drop(emulator);
    }
}

#[test]
fn a_closed_stdout_while_holding_ends_in_the_safe_stop() {
    let (mut hold, stderr, _emulator, emulator_out) = holding(true);
    // The reader goes away: the next status line cannot be written.
    drop(hold.0.stdout.take());
    let status = hold.0.wait().unwrap();
    let text = rest(stderr);
    assert_eq!(status.code(), Some(74), "{text}");
    assert!(
        text.contains("safe stop: the KRC is in Monitor mode"),
        "{text}"
    );
    assert!(emulator_stopped_for_the_remote(emulator_out));
}

#[test]
fn duration_flags_out_of_range_are_refused() {
    for flag in [
        "--for=0",
        "--for=inf",
        "--for=1e300",
        "--every=0",
        "--every=-1",
    ] {
        let out = tandem()
            .args(["fri", "hold", "--port", "0", flag])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{flag}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("accepted range"), "{flag}: {stderr}");
    }
}

#[test]
fn a_nan_measurement_is_no_hold_target_and_the_hold_takes_the_next_good_one() {
    let mut hold = tandem()
        .args([
            "fri",
            "hold",
            "--port",
            "0",
            "--krc",
            "127.0.0.1",
            "--for",
            "20",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (port, stderr) = port_in_first_line(hold.stderr.take().unwrap(), "remote on 0.0.0.0:");
    let _hold = Running(hold);
    let (lines, said) = mpsc::channel();
    std::thread::spawn(move || {
        for line in stderr.lines().map_while(Result::ok) {
            if lines.send(line).is_err() {
                break;
            }
        }
    });
    // A KRC in command mode from the first measurement, whose msrJntPos starts as NaN.
    let krc = UdpSocket::bind("127.0.0.1:0").unwrap();
    krc.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let remote = format!("127.0.0.1:{port}");
    let mut msr = MsrData::default();
    msr.head = Header::msr(0, 0);
    msr.intf.state = FriState::Command;
    msr.intf.quality = FriQuality::Perfect;
    msr.intf.desired_msr_sample_time = 0.002;
    msr.intf.desired_cmd_sample_time = 0.002;
    msr.robot.power = 0x7f;
    msr.robot.control = FriControl::Position;
    msr.data.cmd_jnt_pos = [0.1, 0.2, 0.3, -0.4, 0.5, 0.6, 0.7];
    msr.data.msr_jnt_pos = msr.data.cmd_jnt_pos;
    msr.data.msr_jnt_pos[2] = f32::NAN;
    let wall = MonotonicClock::new();
    let deadline = wall.now() + Duration::from_secs(15);
    let (mut refused, mut held) = (false, false);
    let mut answers_held = 0;
    while answers_held < 50 {
        assert!(
            wall.now() < deadline,
            "refused the NaN: {refused}, held: {held}"
        );
        msr.head.send_seq = msr.head.send_seq.wrapping_add(1);
        let mut bytes = [0; MSR_SIZE];
        msr.encode(&mut bytes);
        krc.send_to(&bytes, &remote).unwrap();
        let mut answer = [0; CMD_SIZE + 1];
        let (len, _) = krc.recv_from(&mut answer).unwrap();
        let answer = CmdData::decode(&answer[..len]).unwrap();
        // Never a NaN or out-of-limit setpoint on the wire.
        for (j, q) in answer.cmd.jnt_pos.iter().enumerate() {
            let q = f64::from(*q);
            assert!(
                q.is_finite()
                    && q >= LWR4_LIMITS.min_position[j]
                    && q <= LWR4_LIMITS.max_position[j],
                "joint {j}: {q}"
            );
        }
        while let Ok(line) = said.try_recv() {
            if line.contains("not holding at the measured position") {
                refused = true;
                // The next measurement is a good one.
                msr.data.msr_jnt_pos[2] = msr.data.cmd_jnt_pos[2];
            }
            if line.contains("holding the arm where it is") {
                held = true;
            }
        }
        if held {
            assert!(refused, "held before refusing the NaN");
            assert_eq!(answer.cmd.jnt_pos, msr.data.cmd_jnt_pos);
            answers_held += 1;
        }
    }
}

#[test]
fn hold_without_a_krc_ends_saying_there_was_nothing_to_stop() {
    let out = tandem()
        .args([
            "fri",
            "hold",
            "--port",
            "0",
            "--krc",
            "127.0.0.1",
            "--for",
            "0.2",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("safe stop: the KRC never connected"),
        "{stderr}"
    );
}

#[test]
fn the_emulator_counts_refused_datagrams_by_cause_and_says_each_once() {
    let remote = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let stranger = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut child = tandem()
        .args([
            "fri",
            "emulate",
            "--port",
            "0",
            "--open",
            "--remote",
            &remote.local_addr().unwrap().to_string(),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map(Running)
        .unwrap();
    let (port, mut stderr) = port_in_first_line(child.0.stderr.take().unwrap(), "127.0.0.1:");
    let krc: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let mut wrong_id = [0u8; CMD_SIZE];
    wrong_id[4..6].copy_from_slice(&(CMD_SIZE as u16).to_le_bytes());
    wrong_id[6..8].copy_from_slice(&0x2006u16.to_le_bytes());
    remote.send_to(&[0u8; 10], krc).unwrap();
    remote.send_to(&[0u8; 10], krc).unwrap();
    remote.send_to(&wrong_id, krc).unwrap();
    // Sent last: once its line is out, the others have been read.
    stranger.send_to(&[0u8; CMD_SIZE], krc).unwrap();
    let mut said = String::new();
    loop {
        let mut line = String::new();
        assert!(stderr.read_line(&mut line).unwrap() > 0, "{said}");
        said.push_str(&line);
        if line.contains("unknown sender") {
            break;
        }
    }
    let mut stdin = child.0.stdin.take().unwrap();
    writeln!(stdin, "status\nquit").unwrap();
    drop(stdin);
    let mut out = String::new();
    child
        .0
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    assert!(child.0.wait().unwrap().success());
    assert_eq!(
        said.matches("FRI: wrong datagram size").count(),
        1,
        "{said}"
    );
    assert!(
        said.contains("FRI: wrong datagram size (10 bytes, expected 376), dropped"),
        "{said}"
    );
    assert!(
        said.contains("FRI: wrong datagram id (0x2006, expected 0x1005)"),
        "{said}"
    );
    assert!(
        out.contains(
            "dropped: wrong size 2 wrong id 1 wrong packet size 0 late 0 foreign 1 while off 0"
        ),
        "{out}"
    );
}
