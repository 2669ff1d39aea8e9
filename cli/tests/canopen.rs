//! `tandem canopen`, run as a user runs it: `emulate` in one process, `scan` in another, over
//! the UDP-encapsulated bus on loopback.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

mod common;

use std::process::Stdio;

use common::{Lines, Running, tandem};

/// `tandem canopen emulate ARGS` in its own process (killed when the guard drops), and the UDP
/// address it prints.
fn emulator(args: &[&str]) -> ((Running, Lines), String) {
    let mut emulator = Running::spawn(
        tandem()
            .args(["canopen", "emulate", "--for", "30", "--learn-peers"])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let mut stderr = emulator.stderr();
    let line = stderr.next_line().expect("the emulator's first line");
    let at = line.find("UDP ").unwrap_or_else(|| panic!("{line}")) + 4;
    let address: String = line[at..]
        .chars()
        .take_while(|c| !c.is_whitespace())
        .collect();
    ((emulator, stderr), address)
}

#[test]
fn scan_finds_the_emulated_drives() {
    let (emulator, address) = emulator(&["--nodes", "2,7"]);
    let out = tandem()
        .args(["canopen", "scan", "--udp-peer", &address, "--json"])
        .output()
        .unwrap();
    drop(emulator);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let nodes: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ids: Vec<u64> = nodes
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n["node"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, [2, 7]);
    assert_eq!(nodes[0]["device_type"].as_u64().unwrap() & 0xffff, 402);
    assert_eq!(nodes[1]["identity"][3], 7);
}

#[test]
fn sdo_read_and_write_reach_one_emulated_node() {
    let (emulator, address) = emulator(&["--nodes", "2,7"]);
    let sdo = |op: &str, rest: &[&str]| {
        tandem()
            .args([
                "canopen",
                "sdo",
                op,
                "--udp-peer",
                &address,
                "--timeout-ms",
                "2000",
            ])
            .args(rest)
            .output()
            .unwrap()
    };
    let ok = |out: std::process::Output| {
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    let serial = ok(sdo("read", &["--node", "7", "0x1018:4", "--type", "u32"]));
    let name = ok(sdo("read", &["--node", "2", "0x1008", "--type", "string"]));
    ok(sdo(
        "write",
        &["--node", "7", "0x6085", "--type", "u32", "0x1234"],
    ));
    let back = ok(sdo(
        "read",
        &["--node", "7", "0x6085", "--type", "u32", "--json"],
    ));
    let missing = sdo("read", &["--node", "2", "0x2345:1"]);
    drop(emulator);
    assert_eq!(serial.trim(), "0x1018:04 = 7 (0x00000007)");
    assert_eq!(name.trim(), "0x1008:00 = tandem CiA 402 drive emulator");
    let back: serde_json::Value = serde_json::from_str(&back).unwrap();
    assert_eq!(back["node"], 7);
    assert_eq!(back["raw"], "34 12 00 00");
    assert!(!missing.status.success());
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(
        stderr.contains("0x2345:01") && stderr.contains("node 2"),
        "{stderr}"
    );
}

#[test]
fn the_errors_say_what_is_missing() {
    let out = tandem().args(["canopen", "scan"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--can IFACE or --udp-peer"));
    // This kernel has no CAN: the error says so instead of hanging.
    let out = tandem()
        .args(["canopen", "scan", "--can", "vcan0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("vcan0"));
    let out = tandem()
        .args(["canopen", "emulate", "--nodes", "1,200", "--for", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("200"));
    // Whom to answer must be said.
    let out = tandem()
        .args(["canopen", "emulate", "--for", "1"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--peer"));
    let out = tandem()
        .args(["canopen", "emulate", "--learn-peers", "--for", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("range"));
}

/// An SDO upload request for `index` to node 2, in the 11-byte UDP framing.
fn upload_request(index: u16) -> [u8; 11] {
    let [lo, hi] = index.to_le_bytes();
    [0x02, 0x06, 8, 0x40, lo, hi, 0, 0, 0, 0, 0]
}

#[test]
fn the_emulator_hears_only_its_peers_and_counts_strangers() {
    use std::net::UdpSocket;
    use std::time::Duration;
    let master = UdpSocket::bind("127.0.0.1:0").unwrap();
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let peer = master.local_addr().unwrap().to_string();
    let mut emulator = Running::spawn(
        tandem()
            .args(["canopen", "emulate", "--for", "30", "--nodes", "2"])
            .args(["--peer", &peer])
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    );
    let mut stderr = emulator.stderr();
    let line = stderr.next_line().expect("the emulator's first line");
    let at = line.find("UDP ").unwrap_or_else(|| panic!("{line}")) + 4;
    let address: String = line[at..]
        .chars()
        .take_while(|c| !c.is_whitespace())
        .collect();
    // The stranger asks first, for the name; then the master, for the device type. Heard,
    // the stranger's question would be answered first (to the peer).
    stranger.send_to(&upload_request(0x1008), &address).unwrap();
    master.send_to(&upload_request(0x1000), &address).unwrap();
    master
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    // The first SDO response (boot-up and heartbeats may come before it).
    let mut answer = [0u8; 16];
    loop {
        let (len, _) = master.recv_from(&mut answer).unwrap();
        assert_eq!(len, 11);
        if u16::from_le_bytes([answer[0], answer[1]]) == 0x582 {
            break;
        }
    }
    assert_eq!(&answer[4..6], &[0x00, 0x10], "{:02x?}", &answer[..11]);
    emulator.signal(nix::sys::signal::Signal::SIGTERM);
    let rest = stderr.rest().join("\n");
    assert_eq!(emulator.wait(), Some(0), "{rest}");
    assert!(rest.contains(" 1 from strangers dropped"), "{rest}");
    stranger.set_nonblocking(true).unwrap();
    assert!(
        stranger.recv_from(&mut answer).is_err(),
        "nothing to the stranger"
    );
}
