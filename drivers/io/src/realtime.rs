//! Real-time settings for the control thread and the drivers' I/O threads: the `[runtime]`
//! section of a rig file ([`RealtimeConfig`]) and the calls that apply it ([`apply`]).
//!
//! Linux only. Each setting is a request: what the kernel refuses is returned as a
//! [`RealtimeWarning`] that names what is missing and what to do, and the run goes on without
//! it (on the normal scheduler, unpinned, unlocked). Nothing here panics or fails the run.
//!
//! | key | what it does | refused when | what to do |
//! |---|---|---|---|
//! | `priority` (1-99) | the control thread runs `SCHED_FIFO` at this priority: it preempts every normal thread as soon as its cycle is due | the process has neither `CAP_SYS_NICE` nor an `RLIMIT_RTPRIO` soft limit of at least the priority (`ulimit -r`); or, with either, the control group gives real-time threads no run time (`cpu.rt_runtime_us` 0, as in many containers) | `setcap cap_sys_nice+ep` on the binary, or a line `<user> - rtprio 99` in a file of `/etc/security/limits.d/` (then log in again); in a container, give it a real-time budget |
//! | `io_priority` (1-99) | every [`Worker`](crate::Worker) thread started afterwards (each driver's I/O loop) runs `SCHED_FIFO` at this priority; usually below `priority`, so that the control cycle preempts the I/O | as `priority` | as `priority` |
//! | `cpu` | the control thread is pinned to this CPU (`sched_setaffinity`); best on a CPU kept free of other work (`isolcpus=`, a cpuset) | the CPU is not online, or not in the process's cpuset (`taskset`, a container's `--cpuset-cpus`) | choose a CPU of `/sys/devices/system/cpu/online` the process may use |
//! | `io_cpus` | the I/O threads may run on these CPUs only | as `cpu`, per CPU (the others are kept) | as `cpu` |
//! | `lock_memory` | `mlockall(MCL_CURRENT \| MCL_FUTURE)`: no page of the process is swapped out or faulted in lazily during the run | without `CAP_IPC_LOCK`, when the process's memory exceeds `RLIMIT_MEMLOCK` (`ulimit -l`), and any later allocation beyond it fails | `setcap cap_ipc_lock+ep` on the binary, or `<user> - memlock unlimited` in `/etc/security/limits.d/` |
//!
//! Unset, nothing changes: the threads stay on the normal scheduler (`SCHED_OTHER`) wherever the
//! kernel puts them. `priority` and `io_priority` are `SCHED_FIFO` priorities, not nice values:
//! a `SCHED_FIFO` thread that never blocks starves every normal thread of its CPU (the kernel's
//! `sched_rt_runtime_us` throttle leaves them 5 %), so the loops here always wait between
//! cycles.
//!
//! Threads inherit their creator's scheduling, so the I/O policy is explicit: once
//! [`set_io_thread_policy`] (or [`apply`]) has run, a [`Worker`](crate::Worker) thread without
//! `io_priority` goes back to the normal scheduler even when spawned from a `SCHED_FIFO` control
//! thread, and one without `io_cpus` gets the CPUs its caller had when the policy was set, not the
//! control thread's `cpu`. Before that call, a worker thread changes nothing.
//!
//! [`apply`] installs the I/O policy before it changes the calling thread, so call it on the
//! control thread before the drivers are spawned (their threads apply the policy first thing),
//! and print its warnings.

use core::fmt;
use std::io::Read;

use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
use nix::sys::resource::{Resource, getrlimit};
use nix::unistd::Pid;
use parking_lot::Mutex;
use serde::Deserialize;

use tandem_hal::config::InvalidConfig;

/// The `SCHED_FIFO` priorities Linux accepts.
pub const PRIORITIES: core::ops::RangeInclusive<u8> = 1..=99;

/// The highest CPU number a `cpu_set_t` holds (CPU_SETSIZE is 1024).
const MAX_CPU: u64 = 1023;

/// `[runtime]` of a rig file: the real-time settings of the control thread and of the drivers'
/// I/O threads. Every key is optional; the default changes nothing.
#[derive(Clone, Debug, PartialEq, Eq, Default, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// `SCHED_FIFO` priority (1 to 99) of the control thread; `None`: the normal scheduler.
    pub priority: Option<u8>,
    /// `SCHED_FIFO` priority (1 to 99) of the drivers' I/O threads ([`Worker`](crate::Worker));
    /// `None`: the normal scheduler.
    pub io_priority: Option<u8>,
    /// The CPU the control thread is pinned to; `None`: not pinned.
    pub cpu: Option<usize>,
    /// The CPUs the I/O threads may run on; empty: not pinned.
    pub io_cpus: Vec<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` before the run.
    pub lock_memory: bool,
}

impl RealtimeConfig {
    /// Checks the priorities (1 to 99) and the CPUs (online on this machine, from
    /// `/sys/devices/system/cpu/online`; not checked when that cannot be read).
    ///
    /// # Errors
    /// The first bad value, naming its key (`priority`, `io_priority`, `cpu`, `io_cpus`).
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        self.validate_for(online_cpus().as_ref())
    }

    /// [`validate`](Self::validate) against a given set of online CPUs.
    fn validate_for(&self, online: Option<&CpuSet>) -> Result<(), InvalidConfig> {
        for (key, priority) in [
            ("priority", self.priority),
            ("io_priority", self.io_priority),
        ] {
            if let Some(p) = priority.filter(|p| !PRIORITIES.contains(p)) {
                return Err(InvalidConfig::new(
                    key,
                    format_args!("SCHED_FIFO priorities are 1 to 99, not {p}"),
                ));
            }
        }
        let Some(online) = online else {
            for cpu in self.cpu.iter().chain(&self.io_cpus) {
                tandem_hal::config::count_at_most(
                    if self.cpu == Some(*cpu) {
                        "cpu"
                    } else {
                        "io_cpus"
                    },
                    *cpu as u64,
                    MAX_CPU,
                    "a CPU number (CPU_SETSIZE)",
                )?;
            }
            return Ok(());
        };
        let is_online = |cpu: usize| online.is_set(cpu).unwrap_or(false);
        if let Some(cpu) = self.cpu.filter(|&cpu| !is_online(cpu)) {
            return Err(InvalidConfig::new(
                "cpu",
                format_args!("CPU {cpu} is not online (online: {})", CpuList(online)),
            ));
        }
        if let Some(cpu) = self.io_cpus.iter().copied().find(|&cpu| !is_online(cpu)) {
            return Err(InvalidConfig::new(
                "io_cpus",
                format_args!("CPU {cpu} is not online (online: {})", CpuList(online)),
            ));
        }
        Ok(())
    }
}

/// Which setting a [`RealtimeWarning`] is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Setting {
    /// `priority`: `SCHED_FIFO` at this priority for the control (calling) thread.
    Priority(u8),
    /// `io_priority`: `SCHED_FIFO` at this priority for an I/O thread.
    IoPriority(u8),
    /// An I/O thread without `io_priority` going back to the normal scheduler from the
    /// real-time policy it inherited.
    IoNormalScheduler,
    /// `cpu`: pinning the control (calling) thread to this CPU.
    Cpu(usize),
    /// One CPU of `io_cpus`, left out of the I/O threads' set.
    IoCpu(usize),
    /// Pinning an I/O thread to the `io_cpus` (or back to its caller's CPUs).
    IoCpus,
    /// `lock_memory`.
    LockMemory,
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Setting::Priority(p) => {
                write!(f, "`priority = {p}` (SCHED_FIFO for the control thread)")
            }
            Setting::IoPriority(p) => {
                write!(f, "`io_priority = {p}` (SCHED_FIFO for the I/O threads)")
            }
            Setting::IoNormalScheduler => f.write_str(
                "the normal scheduler for an I/O thread (no `io_priority`; it inherited a \
                 real-time policy)",
            ),
            Setting::Cpu(cpu) => write!(f, "`cpu = {cpu}` (the control thread's CPU)"),
            Setting::IoCpu(cpu) => write!(f, "CPU {cpu} of `io_cpus`"),
            Setting::IoCpus => f.write_str("`io_cpus` (the I/O threads' CPUs)"),
            Setting::LockMemory => f.write_str("`lock_memory = true` (mlockall)"),
        }
    }
}

/// A resource limit's soft value, as read when the setting was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Limit {
    /// This value.
    Value(u64),
    /// `unlimited`.
    Unlimited,
    /// `getrlimit` failed.
    Unknown,
}

impl Limit {
    fn read(resource: Resource) -> Limit {
        match getrlimit(resource) {
            Ok((soft, _)) if soft == libc::RLIM_INFINITY => Limit::Unlimited,
            Ok((soft, _)) => Limit::Value(soft),
            Err(_) => Limit::Unknown,
        }
    }

    /// Whether the limit allows `value`; `None` when unknown.
    fn allows(self, value: u64) -> Option<bool> {
        match self {
            Limit::Value(limit) => Some(value <= limit),
            Limit::Unlimited => Some(true),
            Limit::Unknown => None,
        }
    }
}

impl fmt::Display for Limit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Limit::Value(v) => write!(f, "{v}"),
            Limit::Unlimited => f.write_str("unlimited"),
            Limit::Unknown => f.write_str("unreadable"),
        }
    }
}

/// Why the kernel refused a setting.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// The priority is not 1 to 99.
    PriorityRange,
    /// `EPERM` for `SCHED_FIFO`: the process lacks `CAP_SYS_NICE` and its `RLIMIT_RTPRIO`
    /// soft limit (`rtprio`) is below the priority.
    NoRealtimePermission {
        /// `RLIMIT_RTPRIO` (soft) when refused.
        rtprio: Limit,
    },
    /// `EPERM` for `SCHED_FIFO` although `CAP_SYS_NICE` or `RLIMIT_RTPRIO` allows it: the
    /// control group has no real-time run time (`cpu.rt_runtime_us`), as in many containers,
    /// or a security module refuses.
    NoRealtimeRuntime {
        /// `RLIMIT_RTPRIO` (soft) when refused.
        rtprio: Limit,
        /// Whether the thread had `CAP_SYS_NICE` (`None`: unknown).
        cap_sys_nice: Option<bool>,
    },
    /// The CPU is not one the thread can run on: not online, or outside the process's cpuset.
    /// (The `Display` lists the CPUs online when it is written.)
    CpuUnavailable,
    /// `mlockall` `EPERM`: the process lacks `CAP_IPC_LOCK` and `RLIMIT_MEMLOCK` is 0.
    NoMemlockPermission {
        /// `RLIMIT_MEMLOCK` (soft, bytes) when refused.
        memlock: Limit,
    },
    /// `mlockall` `ENOMEM`: the process's memory exceeds `RLIMIT_MEMLOCK` and it lacks
    /// `CAP_IPC_LOCK`.
    MemlockLimit {
        /// `RLIMIT_MEMLOCK` (soft, bytes) when refused.
        memlock: Limit,
    },
    /// Any other error of the call.
    Os,
}

/// A real-time setting that could not be applied, and why: what is missing (`CAP_SYS_NICE`,
/// `RLIMIT_RTPRIO` and its value, `CAP_IPC_LOCK` / `RLIMIT_MEMLOCK`, a CPU the process may not
/// use) and what to do. Its `Display` is one line for the user.
///
/// Plain data (`Copy`, no allocation), so an I/O thread can record one at its start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{setting} not applied: {} ({})", Explain(*.setting, *.refusal), std::io::Error::from_raw_os_error(*.errno))]
pub struct RealtimeWarning {
    /// The setting refused.
    pub setting: Setting,
    /// Why.
    pub refusal: Refusal,
    /// The call's `errno` (`EINVAL` for a priority or a CPU refused before any call).
    pub errno: i32,
}

impl RealtimeWarning {
    fn new(setting: Setting, refusal: Refusal, errno: i32) -> Self {
        RealtimeWarning {
            setting,
            refusal,
            errno,
        }
    }
}

/// The reason and the remedy of a warning, for its `Display`.
struct Explain(Setting, Refusal);

impl fmt::Display for Explain {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let priority = match self.0 {
            Setting::Priority(p) | Setting::IoPriority(p) => p,
            _ => 99,
        };
        match self.1 {
            Refusal::PriorityRange => f.write_str("SCHED_FIFO priorities are 1 to 99"),
            Refusal::NoRealtimePermission { rtprio } => write!(
                f,
                "the process lacks CAP_SYS_NICE and its RLIMIT_RTPRIO is {rtprio} (`ulimit -r`); \
                 run `setcap cap_sys_nice+ep` on the binary, or allow `<user> - rtprio {priority}` \
                 in a file of /etc/security/limits.d/ and log in again"
            ),
            Refusal::NoRealtimeRuntime {
                rtprio,
                cap_sys_nice,
            } => {
                let cap = match cap_sys_nice {
                    Some(true) => "has CAP_SYS_NICE",
                    Some(false) => "lacks CAP_SYS_NICE",
                    None => "may lack CAP_SYS_NICE",
                };
                write!(
                    f,
                    "the process {cap} and its RLIMIT_RTPRIO is {rtprio}, yet the kernel refused: \
                     its control group has no real-time run time (cpu.rt_runtime_us is 0, as in \
                     many containers) or a security module forbids it; give the cgroup a \
                     real-time budget or run outside the container"
                )
            }
            Refusal::CpuUnavailable => {
                f.write_str("the CPU is not one this process can run on (")?;
                match online_cpus() {
                    Some(online) => write!(f, "online: {}", CpuList(&online))?,
                    None => f.write_str("online CPUs unknown")?,
                }
                f.write_str(
                    "; taskset or a container's cpuset may allow fewer); choose another \
                     in /sys/devices/system/cpu/online",
                )
            }
            Refusal::NoMemlockPermission { memlock } => write!(
                f,
                "the process lacks CAP_IPC_LOCK and its RLIMIT_MEMLOCK is {memlock} (`ulimit -l`); \
                 run `setcap cap_ipc_lock+ep` on the binary, or allow `<user> - memlock \
                 unlimited` in a file of /etc/security/limits.d/ and log in again"
            ),
            Refusal::MemlockLimit { memlock } => write!(
                f,
                "the process's memory exceeds its RLIMIT_MEMLOCK of {memlock} bytes (`ulimit -l`) \
                 and it lacks CAP_IPC_LOCK; run `setcap cap_ipc_lock+ep` on the binary, or allow \
                 `<user> - memlock unlimited` in a file of /etc/security/limits.d/"
            ),
            Refusal::Os => f.write_str("the kernel refused it"),
        }
    }
}

/// A CPU set written as a list (`0-3,6`).
struct CpuList<'a>(&'a CpuSet);

impl fmt::Display for CpuList<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut run: Option<(usize, usize)> = None;
        let mut first = true;
        let mut flush = |f: &mut fmt::Formatter<'_>, (a, b): (usize, usize)| {
            let sep = if first { "" } else { "," };
            first = false;
            if a == b {
                write!(f, "{sep}{a}")
            } else {
                write!(f, "{sep}{a}-{b}")
            }
        };
        for cpu in (0..CpuSet::count()).filter(|&c| self.0.is_set(c).unwrap_or(false)) {
            run = match run {
                Some((a, b)) if b + 1 == cpu => Some((a, cpu)),
                Some(done) => {
                    flush(f, done)?;
                    Some((cpu, cpu))
                }
                None => Some((cpu, cpu)),
            };
        }
        match run {
            Some(done) => flush(f, done),
            None => f.write_str("none"),
        }
    }
}

/// Parses a kernel CPU list (`0-3,6`).
fn parse_cpu_list(text: &str) -> Option<CpuSet> {
    let mut set = CpuSet::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        let (a, b) = match part.split_once('-') {
            Some((a, b)) => (a.trim().parse().ok()?, b.trim().parse().ok()?),
            None => {
                let cpu = part.trim().parse().ok()?;
                (cpu, cpu)
            }
        };
        for cpu in a..=b {
            set.set(cpu).ok()?;
        }
    }
    Some(set)
}

/// The online CPUs, from `/sys/devices/system/cpu/online`.
fn online_cpus() -> Option<CpuSet> {
    parse_cpu_list(&std::fs::read_to_string("/sys/devices/system/cpu/online").ok()?)
}

/// Linux capability numbers (`linux/capability.h`).
const CAP_SYS_NICE: u32 = 23;

/// Whether the calling thread has capability `bit` in its effective set (`CapEff` of
/// `/proc/thread-self/status`); `None` when that cannot be read. No allocation.
fn has_capability(bit: u32) -> Option<bool> {
    let mut buf = [0u8; 4096];
    let mut file = std::fs::File::open("/proc/thread-self/status").ok()?;
    let mut len = 0;
    while let Some(free) = buf.get_mut(len..).filter(|free| !free.is_empty()) {
        match file.read(free) {
            Ok(0) | Err(_) => break,
            Ok(n) => len += n,
        }
    }
    capability_in_status(buf.get(..len)?, bit)
}

/// `bit` of `CapEff` in the text of a `status` file.
fn capability_in_status(status: &[u8], bit: u32) -> Option<bool> {
    let line = status
        .split(|&b| b == b'\n')
        .find_map(|line| line.strip_prefix(b"CapEff:"))?;
    let hex = core::str::from_utf8(line).ok()?.trim();
    let mask = u64::from_str_radix(hex, 16).ok()?;
    Some(mask >> bit & 1 == 1)
}

/// What an `EPERM` for `SCHED_FIFO` at `priority` means, given the limit and the capability.
fn fifo_refusal(priority: u8, rtprio: Limit, cap_sys_nice: Option<bool>) -> Refusal {
    let limit_allows = rtprio.allows(u64::from(priority));
    if cap_sys_nice == Some(true) || limit_allows == Some(true) {
        Refusal::NoRealtimeRuntime {
            rtprio,
            cap_sys_nice,
        }
    } else {
        Refusal::NoRealtimePermission { rtprio }
    }
}

/// The scheduling calls nix does not wrap, on the calling thread.
#[allow(unsafe_code)]
mod sys {
    /// `pthread_setschedparam` of the calling thread; the error number on failure.
    pub(super) fn set_scheduler(policy: libc::c_int, priority: libc::c_int) -> Result<(), i32> {
        // SAFETY: `sched_param` is plain integers, for which all-zero is a valid value.
        let mut param: libc::sched_param = unsafe { core::mem::zeroed() };
        param.sched_priority = priority;
        // SAFETY: `pthread_self` has no preconditions and names the live calling thread;
        // `param` is a valid `sched_param` that outlives the call, which only reads it.
        let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) };
        if rc == 0 { Ok(()) } else { Err(rc) }
    }

    /// `pthread_getschedparam` of the calling thread: its policy and priority.
    pub(super) fn scheduler() -> Result<(libc::c_int, libc::c_int), i32> {
        let mut policy: libc::c_int = 0;
        // SAFETY: as in `set_scheduler`.
        let mut param: libc::sched_param = unsafe { core::mem::zeroed() };
        // SAFETY: `pthread_self` names the live calling thread; both pointers are to valid,
        // writable locals that outlive the call.
        let rc =
            unsafe { libc::pthread_getschedparam(libc::pthread_self(), &mut policy, &mut param) };
        if rc == 0 {
            Ok((policy, param.sched_priority))
        } else {
            Err(rc)
        }
    }
}

/// The calling thread's `SCHED_FIFO` priority; `None` when it runs another policy (or its
/// policy cannot be read).
pub fn current_thread_fifo_priority() -> Option<u8> {
    match sys::scheduler() {
        Ok((libc::SCHED_FIFO, priority)) => u8::try_from(priority).ok(),
        _ => None,
    }
}

/// `SCHED_FIFO` at `priority` for the calling thread. No allocation.
fn set_fifo(priority: u8, setting: Setting) -> Result<(), RealtimeWarning> {
    if !PRIORITIES.contains(&priority) {
        return Err(RealtimeWarning::new(
            setting,
            Refusal::PriorityRange,
            libc::EINVAL,
        ));
    }
    sys::set_scheduler(libc::SCHED_FIFO, libc::c_int::from(priority)).map_err(|errno| {
        let refusal = if errno == libc::EPERM {
            fifo_refusal(
                priority,
                Limit::read(Resource::RLIMIT_RTPRIO),
                has_capability(CAP_SYS_NICE),
            )
        } else {
            Refusal::Os
        };
        RealtimeWarning::new(setting, refusal, errno)
    })
}

/// The calling thread (tid 0) on `set`. No allocation.
fn set_affinity(set: &CpuSet, setting: Setting) -> Result<(), RealtimeWarning> {
    sched_setaffinity(Pid::from_raw(0), set).map_err(|errno| {
        let errno = errno as i32;
        let refusal = if errno == libc::EINVAL {
            Refusal::CpuUnavailable
        } else {
            Refusal::Os
        };
        RealtimeWarning::new(setting, refusal, errno)
    })
}

/// Applies `priority` (`SCHED_FIFO`) and `cpu` (pinning) to the calling thread; `None` leaves
/// that part as it is. Returns what was refused, one warning per setting; never fails.
pub fn apply_to_current_thread(priority: Option<u8>, cpu: Option<usize>) -> Vec<RealtimeWarning> {
    let mut warnings = Vec::new();
    if let Some(cpu) = cpu {
        let online = online_cpus();
        let mut set = CpuSet::new();
        let result = match set.set(cpu) {
            Ok(()) if online.is_none_or(|online| online.is_set(cpu).unwrap_or(false)) => {
                set_affinity(&set, Setting::Cpu(cpu))
            }
            _ => Err(RealtimeWarning::new(
                Setting::Cpu(cpu),
                Refusal::CpuUnavailable,
                libc::EINVAL,
            )),
        };
        warnings.extend(result.err());
    }
    if let Some(priority) = priority {
        warnings.extend(set_fifo(priority, Setting::Priority(priority)).err());
    }
    warnings
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`: every page of the process, and every page it maps
/// later, stays in memory.
///
/// # Errors
/// The refusal: `CAP_IPC_LOCK` missing and `RLIMIT_MEMLOCK` too small for the process (with
/// the limit's value).
pub fn lock_memory() -> Result<(), RealtimeWarning> {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).map_err(|errno| {
        let errno = errno as i32;
        let memlock = Limit::read(Resource::RLIMIT_MEMLOCK);
        let refusal = match errno {
            libc::EPERM => Refusal::NoMemlockPermission { memlock },
            libc::ENOMEM => Refusal::MemlockLimit { memlock },
            _ => Refusal::Os,
        };
        RealtimeWarning::new(Setting::LockMemory, refusal, errno)
    })
}

/// What every [`Worker`](crate::Worker) thread applies to itself at its start.
#[derive(Clone, Copy, Debug)]
struct IoPolicy {
    /// `SCHED_FIFO` at this priority; `None`: the normal scheduler.
    priority: Option<u8>,
    /// The CPUs; `None`: leave the affinity as inherited.
    cpus: Option<CpuSet>,
}

/// The installed I/O policy and the warnings of the threads that applied it.
struct IoState {
    policy: Option<IoPolicy>,
    warnings: Vec<RealtimeWarning>,
}

/// At most this many distinct warnings are kept (identical ones are recorded once), so that
/// recording one never allocates.
const IO_WARNINGS: usize = 32;

static IO: Mutex<IoState> = Mutex::new(IoState {
    policy: None,
    warnings: Vec::new(),
});

impl IoState {
    /// Records `warning` once, within the capacity reserved beforehand: no allocation.
    fn record(&mut self, warning: RealtimeWarning) {
        if self.warnings.len() < self.warnings.capacity() && !self.warnings.contains(&warning) {
            self.warnings.push(warning);
        }
    }
}

/// Sets the policy that every [`Worker`](crate::Worker) thread spawned afterwards applies to
/// itself before its body: `SCHED_FIFO` at `priority` (`None`: the normal scheduler, even if
/// the spawning thread is real-time) and the CPUs `cpus` (empty: the CPUs the calling thread
/// may run on now). Process-wide; a later call replaces it. What is refused, here (a CPU not
/// online) or in a thread, is collected for [`take_io_warnings`].
pub fn set_io_thread_policy(priority: Option<u8>, cpus: &[usize]) {
    let mut refused = Vec::new();
    let cpus = if cpus.is_empty() {
        sched_getaffinity(Pid::from_raw(0)).ok()
    } else {
        let online = online_cpus();
        let mut set = CpuSet::new();
        let mut any = false;
        for &cpu in cpus {
            let usable = online.is_none_or(|online| online.is_set(cpu).unwrap_or(false));
            if usable && set.set(cpu).is_ok() {
                any = true;
            } else {
                refused.push(RealtimeWarning::new(
                    Setting::IoCpu(cpu),
                    Refusal::CpuUnavailable,
                    libc::EINVAL,
                ));
            }
        }
        // None usable: not pinned (the warnings say why).
        any.then_some(set)
    };
    let mut state = IO.lock();
    let spare = IO_WARNINGS.saturating_sub(state.warnings.len());
    state.warnings.reserve(spare);
    state.policy = Some(IoPolicy { priority, cpus });
    for warning in refused {
        state.record(warning);
    }
}

/// The warnings recorded since the last call: the CPUs [`set_io_thread_policy`] left out and
/// what I/O threads were refused (each distinct warning once).
pub fn take_io_warnings() -> Vec<RealtimeWarning> {
    let mut state = IO.lock();
    core::mem::replace(&mut state.warnings, Vec::with_capacity(IO_WARNINGS))
}

/// Applies the installed I/O policy to the calling thread, if one is installed; called by
/// [`Worker::spawn`](crate::Worker::spawn) on the new thread before its body. No allocation.
pub(crate) fn apply_io_policy() {
    let Some(policy) = IO.lock().policy else {
        return;
    };
    // The CPUs first, so that a thread spawned by a pinned real-time thread leaves that CPU
    // before it can preempt anything there.
    let pinned = policy
        .cpus
        .and_then(|set| set_affinity(&set, Setting::IoCpus).err());
    let scheduled = match policy.priority {
        Some(priority) => set_fifo(priority, Setting::IoPriority(priority)).err(),
        None => match sys::scheduler() {
            Ok((policy, _)) if policy == libc::SCHED_FIFO || policy == libc::SCHED_RR => {
                sys::set_scheduler(libc::SCHED_OTHER, 0).err().map(|errno| {
                    RealtimeWarning::new(Setting::IoNormalScheduler, Refusal::Os, errno)
                })
            }
            _ => None,
        },
    };
    if pinned.is_some() || scheduled.is_some() {
        let mut state = IO.lock();
        for warning in [pinned, scheduled].into_iter().flatten() {
            state.record(warning);
        }
    }
}

/// Applies `config` for the calling (control) thread: locks the memory (`lock_memory`),
/// installs the I/O threads' policy (`io_priority`, `io_cpus`; see [`set_io_thread_policy`]),
/// then sets `priority` and `cpu` on the calling thread. Returns every warning, those already
/// recorded for I/O threads included; never fails the run.
pub fn apply(config: &RealtimeConfig) -> Vec<RealtimeWarning> {
    let mut warnings = Vec::new();
    if config.lock_memory {
        warnings.extend(lock_memory().err());
    }
    // Before the calling thread is pinned: an empty `io_cpus` means the CPUs it has now.
    set_io_thread_policy(config.io_priority, &config.io_cpus);
    warnings.extend(take_io_warnings());
    warnings.extend(apply_to_current_thread(config.priority, config.cpu));
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    use std::sync::Arc;
    use std::sync::mpsc;

    use crate::{StopSignal, Worker};

    /// The tests that install an I/O policy (process-wide) take turns.
    static POLICY: Mutex<()> = Mutex::new(());

    fn cpus(list: &[usize]) -> CpuSet {
        let mut set = CpuSet::new();
        for &cpu in list {
            set.set(cpu).unwrap();
        }
        set
    }

    fn cpus_of(set: &CpuSet) -> Vec<usize> {
        (0..CpuSet::count())
            .filter(|&c| set.is_set(c).unwrap())
            .collect()
    }

    /// The calling thread's scheduling policy and priority, straight from the kernel.
    fn scheduler_now() -> (libc::c_int, libc::c_int) {
        sys::scheduler().unwrap()
    }

    /// Whether the privileged tests can run: as root, or skipped with one line (a failure with
    /// `TANDEM_REQUIRE_NETNS=1`, as CI runs).
    fn root_or_skip() -> bool {
        use std::os::unix::fs::MetadataExt;
        // `/proc/self` belongs to the process's effective user.
        if std::fs::metadata("/proc/self").is_ok_and(|m| m.uid() == 0) {
            return true;
        }
        let line = "SKIPPED realtime: needs root";
        assert!(
            std::env::var("TANDEM_REQUIRE_NETNS").as_deref() != Ok("1"),
            "{line} (TANDEM_REQUIRE_NETNS=1)"
        );
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "{line}");
        false
    }

    #[test]
    fn the_default_changes_nothing_and_validates() {
        let config = RealtimeConfig::default();
        assert_eq!(config.priority, None);
        assert_eq!(config.io_priority, None);
        assert_eq!(config.cpu, None);
        assert!(config.io_cpus.is_empty());
        assert!(!config.lock_memory);
        config.validate().unwrap();
    }

    #[test]
    fn the_section_parses_with_defaults_and_rejects_unknown_keys() {
        let config: RealtimeConfig =
            toml::from_str("priority = 80\nio_cpus = [1, 2]\nlock_memory = true\n").unwrap();
        assert_eq!(
            config,
            RealtimeConfig {
                priority: Some(80),
                io_priority: None,
                cpu: None,
                io_cpus: vec![1, 2],
                lock_memory: true,
            }
        );
        let err = toml::from_str::<RealtimeConfig>("prio = 80\n").unwrap_err();
        assert!(err.to_string().contains("prio"), "{err}");
    }

    #[test]
    fn validation_names_the_key() {
        let online = cpus(&[0, 1]);
        for (config, key) in [
            (
                RealtimeConfig {
                    priority: Some(0),
                    ..RealtimeConfig::default()
                },
                "priority",
            ),
            (
                RealtimeConfig {
                    priority: Some(100),
                    ..RealtimeConfig::default()
                },
                "priority",
            ),
            (
                RealtimeConfig {
                    io_priority: Some(0),
                    ..RealtimeConfig::default()
                },
                "io_priority",
            ),
            (
                RealtimeConfig {
                    io_priority: Some(255),
                    ..RealtimeConfig::default()
                },
                "io_priority",
            ),
            (
                RealtimeConfig {
                    cpu: Some(2),
                    ..RealtimeConfig::default()
                },
                "cpu",
            ),
            (
                RealtimeConfig {
                    io_cpus: vec![1, 5],
                    ..RealtimeConfig::default()
                },
                "io_cpus",
            ),
        ] {
            let err = config.validate_for(Some(&online)).unwrap_err();
            assert_eq!(err.key, key, "{err}");
        }
        let err = RealtimeConfig {
            cpu: Some(2),
            ..RealtimeConfig::default()
        }
        .validate_for(Some(&online))
        .unwrap_err();
        assert!(err.to_string().contains("online: 0-1"), "{err}");
        RealtimeConfig {
            priority: Some(1),
            io_priority: Some(99),
            cpu: Some(1),
            io_cpus: vec![0, 1],
            lock_memory: true,
        }
        .validate_for(Some(&online))
        .unwrap();
    }

    #[test]
    fn validation_on_this_machine_rejects_a_cpu_beyond_those_online() {
        let err = RealtimeConfig {
            cpu: Some(CpuSet::count() + 1),
            ..RealtimeConfig::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.key, "cpu");
        let err = RealtimeConfig {
            priority: Some(0),
            ..RealtimeConfig::default()
        }
        .validate()
        .unwrap_err();
        assert_eq!(err.key, "priority");
    }

    #[test]
    fn cpu_lists_parse_and_print_as_the_kernel_writes_them() {
        let set = parse_cpu_list("0-3,6,8-9\n").unwrap();
        assert_eq!(cpus_of(&set), [0, 1, 2, 3, 6, 8, 9]);
        assert_eq!(CpuList(&set).to_string(), "0-3,6,8-9");
        assert_eq!(CpuList(&cpus(&[0])).to_string(), "0");
        assert_eq!(CpuList(&CpuSet::new()).to_string(), "none");
        assert!(parse_cpu_list("0-x").is_none());
        assert!(online_cpus().is_some_and(|online| online.is_set(0).unwrap()));
    }

    #[test]
    fn the_capability_is_read_from_cap_eff() {
        let status = b"Name:\tx\nCapInh:\t0000000000000000\nCapEff:\t0000000000800000\n";
        assert_eq!(capability_in_status(status, CAP_SYS_NICE), Some(true));
        assert_eq!(capability_in_status(status, 14), Some(false));
        assert_eq!(capability_in_status(b"Name:\tx\n", CAP_SYS_NICE), None);
        assert!(has_capability(CAP_SYS_NICE).is_some());
    }

    #[test]
    fn an_eperm_says_whether_the_limit_or_the_runtime_is_missing() {
        assert_eq!(
            fifo_refusal(10, Limit::Value(0), Some(false)),
            Refusal::NoRealtimePermission {
                rtprio: Limit::Value(0)
            }
        );
        assert_eq!(
            fifo_refusal(10, Limit::Value(5), None),
            Refusal::NoRealtimePermission {
                rtprio: Limit::Value(5)
            }
        );
        // Allowed by the limit or the capability, refused all the same: the cgroup.
        assert_eq!(
            fifo_refusal(10, Limit::Value(10), Some(false)),
            Refusal::NoRealtimeRuntime {
                rtprio: Limit::Value(10),
                cap_sys_nice: Some(false)
            }
        );
        assert_eq!(
            fifo_refusal(10, Limit::Value(0), Some(true)),
            Refusal::NoRealtimeRuntime {
                rtprio: Limit::Value(0),
                cap_sys_nice: Some(true)
            }
        );
    }

    #[test]
    fn a_warning_is_one_line_naming_what_is_missing_and_the_fix() {
        let line = RealtimeWarning::new(
            Setting::Priority(80),
            Refusal::NoRealtimePermission {
                rtprio: Limit::Value(0),
            },
            libc::EPERM,
        )
        .to_string();
        for needle in [
            "`priority = 80`",
            "CAP_SYS_NICE",
            "RLIMIT_RTPRIO is 0",
            "setcap cap_sys_nice+ep",
            "/etc/security/limits.d",
            "rtprio 80",
        ] {
            assert!(line.contains(needle), "{needle} missing in: {line}");
        }
        assert!(!line.contains('\n'), "{line}");

        let line = RealtimeWarning::new(
            Setting::IoPriority(20),
            Refusal::NoRealtimeRuntime {
                rtprio: Limit::Unlimited,
                cap_sys_nice: Some(true),
            },
            libc::EPERM,
        )
        .to_string();
        assert!(line.contains("`io_priority = 20`"), "{line}");
        assert!(line.contains("cpu.rt_runtime_us"), "{line}");

        let line = RealtimeWarning::new(Setting::Cpu(7), Refusal::CpuUnavailable, libc::EINVAL)
            .to_string();
        assert!(line.contains("`cpu = 7`"), "{line}");
        let online = online_cpus().map(|online| format!("online: {}", CpuList(&online)));
        assert!(
            line.contains(online.as_deref().unwrap_or("online CPUs unknown")),
            "{line}"
        );

        for refusal in [
            Refusal::NoMemlockPermission {
                memlock: Limit::Value(0),
            },
            Refusal::MemlockLimit {
                memlock: Limit::Value(65536),
            },
        ] {
            let line = RealtimeWarning::new(Setting::LockMemory, refusal, libc::EPERM).to_string();
            assert!(line.contains("CAP_IPC_LOCK"), "{line}");
            assert!(line.contains("RLIMIT_MEMLOCK"), "{line}");
            assert!(!line.contains('\n'), "{line}");
        }
    }

    #[test]
    fn an_out_of_range_priority_is_a_warning() {
        let warnings = std::thread::spawn(|| apply_to_current_thread(Some(0), None))
            .join()
            .unwrap();
        assert_eq!(warnings.len(), 1);
        assert_eq!(warnings[0].setting, Setting::Priority(0));
        assert_eq!(warnings[0].refusal, Refusal::PriorityRange);
    }

    #[test]
    fn a_cpu_beyond_those_online_is_a_warning() {
        let beyond =
            online_cpus().map_or(0, |online| cpus_of(&online).last().copied().unwrap_or(0)) + 1;
        for cpu in [beyond, CpuSet::count() + 3] {
            let (warnings, after) = std::thread::spawn(move || {
                let before = sched_getaffinity(Pid::from_raw(0)).unwrap();
                let warnings = apply_to_current_thread(None, Some(cpu));
                (
                    warnings,
                    before == sched_getaffinity(Pid::from_raw(0)).unwrap(),
                )
            })
            .join()
            .unwrap();
            assert_eq!(warnings.len(), 1, "{warnings:?}");
            assert_eq!(warnings[0].setting, Setting::Cpu(cpu));
            assert!(
                matches!(warnings[0].refusal, Refusal::CpuUnavailable),
                "{}",
                warnings[0]
            );
            assert!(after, "the thread's CPUs changed");
        }
    }

    #[test]
    fn fifo_and_a_cpu_apply_to_the_calling_thread() {
        if !root_or_skip() {
            return;
        }
        let (warnings, (policy, priority), set, fifo) = std::thread::spawn(|| {
            let warnings = apply_to_current_thread(Some(10), Some(0));
            let set = sched_getaffinity(Pid::from_raw(0)).unwrap();
            (
                warnings,
                scheduler_now(),
                set,
                current_thread_fifo_priority(),
            )
        })
        .join()
        .unwrap();
        assert!(
            warnings.is_empty(),
            "{}",
            warnings
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join("\n")
        );
        assert_eq!(policy, libc::SCHED_FIFO);
        assert_eq!(priority, 10);
        assert_eq!(fifo, Some(10));
        assert_eq!(cpus_of(&set), [0]);
        // The test's own thread is untouched.
        assert_eq!(current_thread_fifo_priority(), None);
    }

    #[test]
    fn a_worker_runs_its_body_under_the_io_policy() {
        if !root_or_skip() {
            return;
        }
        let _turn = POLICY.lock();
        let _ = take_io_warnings();
        set_io_thread_policy(Some(10), &[0]);
        let (seen_tx, seen) = mpsc::channel();
        let mut worker = Worker::spawn("rt-test", Arc::new(()), move |(): &(), _: &StopSignal| {
            let set = sched_getaffinity(Pid::from_raw(0)).unwrap();
            let _ = seen_tx.send((scheduler_now(), cpus_of(&set)));
        })
        .unwrap();
        let ((policy, priority), set) = seen.recv().unwrap();
        worker.stop();
        // Back to a policy that changes nothing for the other tests' workers.
        set_io_thread_policy(None, &[]);
        let warnings = take_io_warnings();
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!((policy, priority), (libc::SCHED_FIFO, 10));
        assert_eq!(set, [0]);
    }

    #[test]
    fn a_worker_spawned_by_a_realtime_thread_gets_the_normal_scheduler_back() {
        if !root_or_skip() {
            return;
        }
        let _turn = POLICY.lock();
        let _ = take_io_warnings();
        let all = sched_getaffinity(Pid::from_raw(0)).unwrap();
        // The "control thread": the policy is installed first, then it goes real-time and is
        // pinned, and spawns the worker.
        let seen = std::thread::spawn(move || {
            set_io_thread_policy(None, &[]);
            let warnings = apply_to_current_thread(Some(10), Some(0));
            assert!(warnings.is_empty(), "{warnings:?}");
            let (seen_tx, seen) = mpsc::channel();
            let mut worker =
                Worker::spawn("rt-test", Arc::new(()), move |(): &(), _: &StopSignal| {
                    let set = sched_getaffinity(Pid::from_raw(0)).unwrap();
                    let _ = seen_tx.send((scheduler_now(), set));
                })
                .unwrap();
            let seen = seen.recv().unwrap();
            worker.stop();
            seen
        })
        .join()
        .unwrap();
        let warnings = take_io_warnings();
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(seen.0.0, libc::SCHED_OTHER);
        assert_eq!(cpus_of(&seen.1), cpus_of(&all));
    }

    #[test]
    fn io_cpus_not_online_are_collected_as_warnings() {
        let _turn = POLICY.lock();
        let _ = take_io_warnings();
        let beyond = CpuSet::count() + 1;
        set_io_thread_policy(None, &[beyond, beyond]);
        set_io_thread_policy(None, &[]);
        let warnings = take_io_warnings();
        // Recorded once, however often.
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert_eq!(warnings[0].setting, Setting::IoCpu(beyond));
        assert!(
            warnings[0].to_string().contains("io_cpus"),
            "{}",
            warnings[0]
        );
        assert!(take_io_warnings().is_empty());
    }

    #[test]
    fn apply_returns_every_warning_and_never_fails() {
        let _turn = POLICY.lock();
        let _ = take_io_warnings();
        let beyond = CpuSet::count() + 1;
        let warnings = std::thread::spawn(move || {
            apply(&RealtimeConfig {
                priority: Some(0),
                io_cpus: vec![beyond],
                cpu: Some(beyond),
                ..RealtimeConfig::default()
            })
        })
        .join()
        .unwrap();
        set_io_thread_policy(None, &[]);
        let settings: Vec<Setting> = warnings.iter().map(|w| w.setting).collect();
        assert_eq!(
            settings,
            [
                Setting::IoCpu(beyond),
                Setting::Cpu(beyond),
                Setting::Priority(0)
            ]
        );
    }
}
