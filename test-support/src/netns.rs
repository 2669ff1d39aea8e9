//! A throwaway network namespace holding one end of a veth pair, for tests that put an emulator
//! behind a real network interface (`docs/protocols/ethercat.md` §3.7 (2)).
//!
//! [`VethNamespace::create`] runs, as root (or with `CAP_SYS_ADMIN` + `CAP_NET_ADMIN`):
//!
//! ```text
//! ip netns add tandem-<tag>-<pid>-<n>
//! ip link add tm<pid>-<n> type veth peer name ts<pid>-<n>     # pid and n in hex
//! ip link set ts<pid>-<n> netns tandem-<tag>-<pid>-<n>
//! sysctl -w net.ipv6.conf.<iface>.disable_ipv6=1               # both ends, best effort
//! ip link set tm<pid>-<n> up
//! ip -n tandem-<tag>-<pid>-<n> link set lo up
//! ip -n tandem-<tag>-<pid>-<n> link set ts<pid>-<n> up
//! ip [-n …] -o link show dev <iface>                           # until both ends are "state UP"
//! ```
//!
//! The master end (`tm…`) stays in the caller's namespace; the device end (`ts…`) lives in the
//! new one, where [`VethNamespace::spawn_inside`] runs code (an emulator opening its socket).
//! Drop deletes the namespace, which destroys the device end and with it the pair, and then
//! deletes the master end in case it outlived that.
//!
//! Decisions:
//!
//! * Names are unique per process (pid) and per call (a counter), so parallel tests and parallel
//!   test binaries never collide. Interface names must stay under 16 bytes (IFNAMSIZ): `tm`, the
//!   pid in hex (at most 6 digits), `-`, the counter in hex modulo 0x10000 make at most 13. A
//!   name left over by a crashed run ("File exists") is skipped by taking the next counter.
//! * `create` returns only once both ends report operational state UP: until the kernel's
//!   link-watch worker has activated an end, frames sent on it are dropped without an error.
//! * IPv6 is disabled on both ends before they come up, so the kernel sends no router
//!   solicitations or MLD reports: less foreign traffic for a raw socket to filter. Failure to do
//!   so (no IPv6 in the kernel) is ignored.
//! * Everything goes through the `ip` and `sysctl` tools (iproute2, procps) rather than netlink
//!   code: the commands are the ones the spec documents, and a failure message can show the
//!   exact command and its stderr.
//! * **Cross-talk in the caller's namespace.** An `AF_PACKET` socket hears every interface of its
//!   namespace between `socket()` and `bind()`, so a socket opened on a master end can receive a
//!   frame that another test just sent on *its* master end (seen under parallel load).
//!   ethercrab 0.7.1's `tx_rx_task` treats such a frame as fatal (`Error::ReceiveFrame`, the task
//!   ends, every later PDU times out). Tests that open raw sockets on master ends therefore hold
//!   [`serial`] for their whole run, which takes a process-wide mutex and a machine-wide `flock`.
//! * "Operation not permitted" / "Permission denied" become [`NetnsError::Forbidden`], so a test
//!   can tell "this machine does not let us" from "this is broken"; [`veth_or_loud`] turns the
//!   former into a skip with one line naming the reason, or a failure under
//!   `TANDEM_REQUIRE_NETNS=1`.

use std::fs::File;
use std::io::{self, Write as _};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError, mpsc};
use std::thread::JoinHandle;

use nix::fcntl::{Flock, FlockArg};
use nix::sched::{CloneFlags, setns};
use thiserror::Error;

/// Environment variable that makes a missing privilege or kernel feature a test failure instead
/// of a skip. CI sets it to `1`, so the privileged tests are proven there.
pub const REQUIRE_ENV: &str = "TANDEM_REQUIRE_NETNS";

/// Where `ip netns add` leaves the namespace handles.
const NETNS_DIR: &str = "/var/run/netns";

/// Polls of a veth end's operational state before giving up (each poll runs `ip`, about a
/// millisecond; the kernel normally needs far less than one).
const UP_POLLS: u32 = 5_000;

/// Attempts at finding unused names before giving up.
const NAME_ATTEMPTS: u32 = 16;

static COUNTER: AtomicU32 = AtomicU32::new(0);

/// Why a namespace could not be set up.
#[derive(Debug, Error)]
pub enum NetnsError {
    /// The kernel refused or lacks the feature: not root / no CAP_SYS_ADMIN + CAP_NET_ADMIN, a
    /// sandbox that forbids namespaces, no veth module, or a read-only `/run`.
    #[error(
        "`{command}` was refused (needs root, or CAP_SYS_ADMIN and CAP_NET_ADMIN, the veth module \
         and a writable /run): {stderr}"
    )]
    Forbidden {
        /// The command line that failed.
        command: String,
        /// What it printed on stderr.
        stderr: String,
    },
    /// A command ran and failed for another reason.
    #[error("`{command}` failed ({status}): {stderr}")]
    Command {
        /// The command line that failed.
        command: String,
        /// Its exit status, as text.
        status: String,
        /// What it printed on stderr.
        stderr: String,
    },
    /// A tool (`ip`, `sysctl`) could not be started, e.g. iproute2 is not installed.
    #[error("could not run `{command}`: {source}")]
    Spawn {
        /// The command line.
        command: String,
        /// The OS error.
        source: io::Error,
    },
    /// A veth end never reported operational state UP.
    #[error("{iface} did not come up after {polls} polls of `ip link show`")]
    NotUp {
        /// The interface.
        iface: String,
        /// How many times it was asked.
        polls: u32,
    },
    /// No unused interface name was found after several attempts.
    #[error("no free veth name after {attempts} attempts (last: `{command}`: {stderr})")]
    NamesExhausted {
        /// How many names were tried.
        attempts: u32,
        /// The last command that failed.
        command: String,
        /// Its stderr.
        stderr: String,
    },
}

impl NetnsError {
    /// Whether the failure means "this machine does not allow or support it" (not root, no
    /// `ip`), as opposed to a bug.
    pub fn is_unavailable(&self) -> bool {
        match self {
            NetnsError::Forbidden { .. } => true,
            // Not installed, or not runnable by this user.
            NetnsError::Spawn { source, .. } => matches!(
                source.kind(),
                io::ErrorKind::NotFound | io::ErrorKind::PermissionDenied
            ),
            NetnsError::Command { .. }
            | NetnsError::NotUp { .. }
            | NetnsError::NamesExhausted { .. } => false,
        }
    }
}

/// A network namespace holding the device end of a veth pair whose master end stays in the
/// caller's namespace. Drop deletes both.
#[derive(Debug)]
pub struct VethNamespace {
    namespace: String,
    master: String,
    device: String,
}

impl VethNamespace {
    /// Creates the namespace and the pair, both ends up (module docs). `tag` (letters, digits,
    /// `-`, `_`; others are replaced by `_`, at most 16 kept) goes into the namespace name to
    /// tell tests apart.
    pub fn create(tag: &str) -> Result<VethNamespace, NetnsError> {
        let tag: String = tag
            .chars()
            .take(16)
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let pid = std::process::id();
        let mut last = None;
        for _ in 0..NAME_ATTEMPTS {
            let n = COUNTER.fetch_add(1, Ordering::Relaxed) % 0x1_0000;
            let candidate = VethNamespace {
                namespace: format!("tandem-{tag}-{pid}-{n}"),
                master: format!("tm{pid:x}-{n:x}"),
                device: format!("ts{pid:x}-{n:x}"),
            };
            match candidate.set_up() {
                Ok(()) => return Ok(candidate),
                // Drop of `candidate` removes whatever part was made.
                Err(NetnsError::Command {
                    command, stderr, ..
                }) if stderr.contains("File exists") => last = Some((command, stderr)),
                Err(e) => return Err(e),
            }
        }
        let (command, stderr) = last.unwrap_or_default();
        Err(NetnsError::NamesExhausted {
            attempts: NAME_ATTEMPTS,
            command,
            stderr,
        })
    }

    fn set_up(&self) -> Result<(), NetnsError> {
        let (ns, m, d) = (
            self.namespace.as_str(),
            self.master.as_str(),
            self.device.as_str(),
        );
        run("ip", &["netns", "add", ns])?;
        run("ip", &["link", "add", m, "type", "veth", "peer", "name", d])?;
        run("ip", &["link", "set", d, "netns", ns])?;
        // Best effort: a kernel without IPv6 has no such sysctl.
        let _ = run(
            "sysctl",
            &["-q", "-w", &format!("net.ipv6.conf.{m}.disable_ipv6=1")],
        );
        let _ = run(
            "ip",
            &[
                "netns",
                "exec",
                ns,
                "sysctl",
                "-q",
                "-w",
                &format!("net.ipv6.conf.{d}.disable_ipv6=1"),
            ],
        );
        run("ip", &["link", "set", m, "up"])?;
        run("ip", &["-n", ns, "link", "set", "lo", "up"])?;
        run("ip", &["-n", ns, "link", "set", d, "up"])?;
        wait_until_up(None, m)?;
        wait_until_up(Some(ns), d)?;
        Ok(())
    }

    /// The namespace's name (as `ip netns` lists it).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The veth end in the caller's namespace, where a master (ethercrab) opens its socket.
    pub fn master_iface(&self) -> &str {
        &self.master
    }

    /// The veth end inside the namespace, where the emulated devices listen.
    pub fn device_iface(&self) -> &str {
        &self.device
    }

    /// Runs `f` on a new thread that has entered the namespace (setns CLONE_NEWNET), e.g. to
    /// open the emulator's socket there; the socket stays in the namespace. Returns once the
    /// thread is inside, or the error if it could not enter (then `f` never runs).
    pub fn spawn_inside<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> io::Result<JoinHandle<T>> {
        let path = format!("{NETNS_DIR}/{}", self.namespace);
        let (entered_tx, entered_rx) = mpsc::channel::<io::Result<()>>();
        let handle = std::thread::Builder::new()
            .name(format!("netns-{}", self.namespace))
            .spawn(move || {
                let entered = File::open(&path)
                    .and_then(|ns| setns(&ns, CloneFlags::CLONE_NEWNET).map_err(io::Error::from));
                let ok = entered.is_ok();
                let _ = entered_tx.send(entered);
                if !ok {
                    // Only a thread inside the namespace may run `f`, and there is no T to
                    // return: unwind quietly (no panic hook, no message); the caller gets the
                    // error from the channel and joins.
                    std::panic::resume_unwind(Box::new("setns failed"));
                }
                f()
            })?;
        let entered = entered_rx
            .recv()
            .unwrap_or_else(|_| Err(io::Error::other("netns thread ended before setns")));
        if let Err(e) = entered {
            let _ = handle.join();
            return Err(io::Error::new(
                e.kind(),
                format!("entering network namespace {}: {e}", self.namespace),
            ));
        }
        Ok(handle)
    }
}

impl Drop for VethNamespace {
    fn drop(&mut self) {
        // Deleting the namespace destroys the device end and, with it, the master end.
        let _ = run("ip", &["netns", "del", &self.namespace]);
        // The master end outlives that only if the device never moved into the namespace; the
        // usual "Cannot find device" is expected and ignored.
        let _ = run("ip", &["link", "del", &self.master]);
    }
}

/// Waits until `iface` (in namespace `ns`, or the caller's) reports operational state UP.
///
/// Why: whichever veth end comes up first has no carrier at that moment, so the kernel defers
/// activating its transmit queue to the carrier-on event, which the link-watch worker handles
/// asynchronously; until then every frame sent on that end is silently dropped (seen as a flaky
/// first frame). The same worker sets the operational state, so "state UP" means the end can
/// send. The poll re-runs `ip` (a process per poll, yielding in between), bounded by
/// [`UP_POLLS`]; no sleep, no clock.
fn wait_until_up(ns: Option<&str>, iface: &str) -> Result<(), NetnsError> {
    let mut args = Vec::with_capacity(7);
    if let Some(ns) = ns {
        args.extend(["-n", ns]);
    }
    args.extend(["-o", "link", "show", "dev", iface]);
    for _ in 0..UP_POLLS {
        if output("ip", &args)?.contains(" state UP ") {
            return Ok(());
        }
        std::thread::yield_now();
    }
    Err(NetnsError::NotUp {
        iface: iface.to_owned(),
        polls: UP_POLLS,
    })
}

/// Runs a tool, mapping a refusal to [`NetnsError::Forbidden`].
fn run(program: &str, args: &[&str]) -> Result<(), NetnsError> {
    output(program, args).map(drop)
}

/// Runs a tool and returns its stdout, mapping a refusal to [`NetnsError::Forbidden`].
fn output(program: &str, args: &[&str]) -> Result<String, NetnsError> {
    let command = format!("{program} {}", args.join(" "));
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|source| NetnsError::Spawn {
            command: command.clone(),
            source,
        })?;
    if out.status.success() {
        return Ok(String::from_utf8_lossy(&out.stdout).into_owned());
    }
    let stderr = String::from_utf8_lossy(&out.stderr).trim().to_owned();
    if is_refusal(&stderr) {
        return Err(NetnsError::Forbidden { command, stderr });
    }
    Err(NetnsError::Command {
        command,
        status: out.status.to_string(),
        stderr,
    })
}

/// Whether a tool's stderr says the machine does not allow or support the set-up, as opposed to
/// a bug: no privilege, no veth driver in the kernel ("Unknown device type", "Operation not
/// supported"), or a read-only `/run` where `ip netns` keeps its handles.
fn is_refusal(stderr: &str) -> bool {
    const REFUSALS: [&str; 5] = [
        "Operation not permitted",
        "Permission denied",
        "Read-only file system",
        "Unknown device type",
        "Operation not supported",
    ];
    REFUSALS.iter().any(|r| stderr.contains(r))
}

static SERIAL: Mutex<()> = Mutex::new(());

/// Lock file shared by all test processes of the machine (`flock`, released when the holder
/// exits, however it exits).
const SERIAL_LOCK_FILE: &str = "/run/lock/tandem-netns-serial.lock";

/// Held while a test uses raw sockets on master ends; see [`serial`].
#[derive(Debug)]
pub struct SerialGuard {
    // Field order = drop order: the machine-wide lock goes before the process-wide one.
    _machine: Option<Flock<File>>,
    _process: MutexGuard<'static, ()>,
}

/// Serialises the tests that open raw sockets on master ends (module docs, on cross-talk):
/// hold the guard for the whole test. One test at a time per process (a mutex) and per machine
/// (an exclusive `flock` on `/run/lock/tandem-netns-serial.lock`, so parallel test processes
/// such as nextest's are covered too). If the lock file cannot be opened or locked, only the
/// process-wide part holds. A test that panicked while holding it does not poison it for the
/// others.
pub fn serial() -> SerialGuard {
    let process = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
    let machine = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(SERIAL_LOCK_FILE)
        .ok()
        .and_then(|f| Flock::lock(f, FlockArg::LockExclusive).ok());
    SerialGuard {
        _machine: machine,
        _process: process,
    }
}

/// For tests: the namespace, or `None` when this machine does not allow or support it (not root,
/// no `ip`, no veth module, a read-only `/run`), after one line on stderr saying which test did
/// not run and why; the caller returns early. With `TANDEM_REQUIRE_NETNS=1` (as CI runs) that
/// is a panic instead, so a CI machine that lost the privilege fails rather than passing
/// quietly. Any other failure panics regardless: it is a bug, not a missing privilege.
#[allow(clippy::panic)]
pub fn veth_or_loud(tag: &str) -> Option<VethNamespace> {
    match VethNamespace::create(tag) {
        Ok(ns) => Some(ns),
        Err(e) if e.is_unavailable() => {
            skip_or_fail(tag, &e.to_string());
            None
        }
        Err(e) => panic!("setting up a veth namespace for {tag} failed: {e}"),
    }
}

/// Whether `TANDEM_REQUIRE_NETNS=1` is set (privileged tests must run, not skip).
pub fn required() -> bool {
    std::env::var(REQUIRE_ENV).is_ok_and(|v| v == "1")
}

/// Reports a privileged test that cannot run here: one line on stderr, or, when
/// [`required`], a panic naming the test and the reason.
#[allow(clippy::panic)]
pub fn skip_or_fail(tag: &str, reason: &str) {
    let line = format!(
        "SKIPPED {tag}: needs root with network namespaces and veth ({reason}); \
         {REQUIRE_ENV}=1 makes this a failure"
    );
    if required() {
        panic!("{line}");
    }
    // Straight to the process's stderr: the test harness captures `eprintln!` of a passing
    // test, and this must be seen.
    let _ = writeln!(io::stderr(), "{line}");
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    /// Whether `ip [args] link show <iface>` finds the interface, run from the calling thread's
    /// namespace (a child process inherits the namespace of the thread that forks it).
    fn link_exists(ns: Option<&str>, iface: &str) -> bool {
        let mut cmd = Command::new("ip");
        if let Some(ns) = ns {
            cmd.args(["-n", ns]);
        }
        cmd.args(["link", "show", iface])
            .output()
            .unwrap()
            .status
            .success()
    }

    fn netns_exists(name: &str) -> bool {
        std::path::Path::new(&format!("{NETNS_DIR}/{name}")).exists()
    }

    #[test]
    fn creates_a_namespace_with_a_veth_pair_and_drop_removes_both() {
        let Some(ns) = veth_or_loud("unit") else {
            return;
        };
        let (name, master, device) = (
            ns.namespace().to_owned(),
            ns.master_iface().to_owned(),
            ns.device_iface().to_owned(),
        );
        assert!(name.starts_with("tandem-unit-"), "{name}");
        assert!(master.len() < 16 && device.len() < 16, "{master} {device}");
        assert!(netns_exists(&name));
        // The master end is here, the device end only inside the namespace.
        assert!(link_exists(None, &master));
        assert!(!link_exists(None, &device));
        assert!(link_exists(Some(&name), &device));

        // A thread that entered the namespace sees the device end and not the master end.
        let (m, d) = (master.clone(), device.clone());
        let seen = ns
            .spawn_inside(move || (link_exists(None, &m), link_exists(None, &d)))
            .unwrap()
            .join()
            .unwrap();
        assert_eq!(seen, (false, true));

        drop(ns);
        assert!(!netns_exists(&name));
        assert!(!link_exists(None, &master));
    }

    #[test]
    fn two_namespaces_get_different_names() {
        let (Some(a), Some(b)) = (veth_or_loud("unit2"), veth_or_loud("unit2")) else {
            return;
        };
        assert_ne!(a.namespace(), b.namespace());
        assert_ne!(a.master_iface(), b.master_iface());
        assert_ne!(a.device_iface(), b.device_iface());
    }

    #[test]
    fn refusals_are_unavailable_and_other_failures_are_not() {
        let forbidden = NetnsError::Forbidden {
            command: "ip netns add x".into(),
            stderr: "mount --make-shared /run/netns failed: Operation not permitted".into(),
        };
        assert!(forbidden.is_unavailable());
        assert!(forbidden.to_string().contains("ip netns add x"));
        let missing = NetnsError::Spawn {
            command: "ip netns add x".into(),
            source: io::Error::from(io::ErrorKind::NotFound),
        };
        assert!(missing.is_unavailable());
        let broken = NetnsError::Command {
            command: "ip link add".into(),
            status: "exit status: 2".into(),
            stderr: "RTNETLINK answers: Invalid argument".into(),
        };
        assert!(!broken.is_unavailable());
        for refusal in [
            "mount --make-shared /run/netns failed: Read-only file system",
            "Error: Unknown device type.",
            "RTNETLINK answers: Operation not supported",
        ] {
            assert!(is_refusal(refusal), "{refusal}");
        }
        assert!(!is_refusal("RTNETLINK answers: File exists"));
        // A tool that does not exist maps to Spawn/NotFound.
        let err = run("tandem-no-such-tool", &[]).unwrap_err();
        assert!(err.is_unavailable(), "{err}");
    }
}
