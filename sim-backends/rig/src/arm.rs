//! `[arm] backend = "fri"`: a KRC emulator on loopback with the KRL program of the robot
//! controller (`friOpen`, power on, tandem's handshake on the KRL integers,
//! `docs/protocols/fri.md` §2.4).

use core::time::Duration;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;

use tandem_fri::FriRemoteConfig;
use tandem_fri::codec::{FriQuality, FriState};
use tandem_hal::{Clock as _, MonoTime, MonotonicClock};
use tandem_io::{StopSignal, Worker};
use tandem_krc_emulator::{KrcEmulator, KrcEmulatorConfig};
use tandem_sim::SimLwrConfig;

use crate::report::ArmReport;
use crate::{EmulateError, EmulatedLink, Shared, boxed};

use tandem_fri::handshake::{
    KRL_ACK_COMMAND, KRL_ACK_INDEX, KRL_ACK_MONITOR, KRL_REQUEST_COMMAND, KRL_REQUEST_INDEX,
    KRL_REQUEST_MONITOR,
};

/// The longest wait between two pumps (the emulator's own housekeeping is 20 ms).
const MAX_WAIT: Duration = Duration::from_millis(20);

/// Where measurements go before the remote is attached: never used (the KRC stays OFF and
/// sends nothing until then), but the configuration needs a port.
const PLACEHOLDER_REMOTE: SocketAddr = SocketAddr::new(
    IpAddr::V4(Ipv4Addr::LOCALHOST),
    tandem_fri::codec::DEFAULT_PORT,
);

const LOOPBACK: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);

/// Binds the KRC, rewrites `fri` to reach it and starts its thread.
pub(crate) fn start(
    fri: &mut FriRemoteConfig,
    arm: &SimLwrConfig,
    seed: u64,
    cycle: Duration,
    command_threshold: f64,
    shared: &Arc<Shared>,
) -> Result<Worker<Shared>, EmulateError> {
    let mut config = KrcEmulatorConfig::default().ephemeral();
    config.bind = LOOPBACK;
    config.remote = PLACEHOLDER_REMOTE;
    config.arm = arm.clone();
    config.seed = seed;
    config.cycle = cycle.as_secs_f64();
    let cycle = config.cycle_duration();
    let clock = shared.clock;
    let mut krc = KrcEmulator::bind(&config, clock.now()).map_err(|e| {
        EmulateError::start(EmulatedLink::Arm, "fri", "binding the KRC emulator")(boxed(e))
    })?;
    krc.set_command_change_threshold(command_threshold);
    fri.bind = LOOPBACK;
    fri.port = 0;
    fri.krc_address = LOOPBACK;
    fri.krc_port = krc.local_addr().port();
    // The remote's step limit spans one configured cycle (`docs/protocols/fri.md` §2.6).
    fri.cycle = config.cycle;
    Worker::spawn("emu-krc", Arc::clone(shared), move |shared, stop| {
        run(shared, stop, krc, clock, cycle);
    })
    .map_err(|e| EmulateError::start(EmulatedLink::Arm, "fri", "starting its thread")(boxed(e)))
}

/// The KRL program: `friOpen` once the remote is known, then the handshake.
#[derive(Debug)]
struct KrlProgram {
    cycle: Duration,
    opened: bool,
    /// `cmd_received` at the last refused `friStart`: retried only on a newer command.
    tried_at: Option<u64>,
    starts: u64,
    stops: u64,
}

impl KrlProgram {
    fn step(&mut self, krc: &mut KrcEmulator, now: MonoTime) {
        if !self.opened {
            krc.set_power(true);
            // The cycle was validated by `bind`; a refusal shows in the events.
            let _ = krc.fri_open(self.cycle, now);
            self.opened = true;
        }
        let request = krc
            .krl_from_remote()
            .int
            .get(KRL_REQUEST_INDEX)
            .copied()
            .unwrap_or(0);
        match (request, krc.state()) {
            (KRL_REQUEST_COMMAND, FriState::Monitor) => {
                let received = krc.stats().cmd_received;
                if krc.powered()
                    && krc.quality().at_least(FriQuality::Ok)
                    && self.tried_at != Some(received)
                {
                    if krc.fri_start(now).is_ok() {
                        self.starts += 1;
                        self.tried_at = None;
                    } else {
                        self.tried_at = Some(received);
                    }
                }
            }
            (KRL_REQUEST_MONITOR, FriState::Command) if krc.fri_stop().is_ok() => {
                self.stops += 1;
            }
            _ => {}
        }
        let ack = match krc.state() {
            FriState::Command => KRL_ACK_COMMAND,
            FriState::Monitor => KRL_ACK_MONITOR,
            _ => 0,
        };
        if let Some(slot) = krc.krl_to_remote().int.get_mut(KRL_ACK_INDEX) {
            *slot = ack;
        }
    }
}

fn state_name(state: FriState) -> &'static str {
    match state {
        FriState::Off => "OFF",
        FriState::Monitor => "MON",
        FriState::Command => "CMD",
        FriState::Unknown(_) => "?",
    }
}

fn run(
    shared: &Shared,
    stop: &StopSignal,
    mut krc: KrcEmulator,
    clock: MonotonicClock,
    cycle: Duration,
) {
    let mut program = KrlProgram {
        cycle,
        opened: false,
        tried_at: None,
        starts: 0,
        stops: 0,
    };
    let silence = cycle.saturating_mul(10).max(Duration::from_millis(50));
    let mut remote: Option<SocketAddr> = None;
    let mut last_received = 0;
    let mut last_heard: Option<MonoTime> = None;
    let mut error = None;
    while !stop.is_stopped() {
        let attached = shared.board.lock().fri_remote;
        if attached.is_some() && attached != remote {
            remote = attached;
            if let Some(r) = remote {
                krc.set_remote(r);
            }
        }
        let now = clock.now();
        if let Err(e) = krc.pump(now) {
            error = Some(e.to_string());
        }
        if remote.is_some() && error.is_none() {
            program.step(&mut krc, now);
        }
        let stats = krc.stats();
        if stats.cmd_received != last_received {
            last_received = stats.cmd_received;
            last_heard = Some(now);
        }
        let sending = last_heard.is_some_and(|t| now.saturating_duration_since(t) <= silence);
        let report = ArmReport {
            state: state_name(krc.state()),
            quality: krc.quality().as_str(),
            powered: krc.powered(),
            remote: remote.map(|r| r.to_string()),
            datagrams_sent: stats.msr_sent,
            datagrams_received: stats.cmd_received,
            missed: stats.cmd_missed,
            remote_sending: sending,
            starts: program.starts,
            stops: program.stops,
            fallbacks: stats.fallbacks_to_monitor,
            last_error: krc.last_error().map(ToString::to_string),
            error: error.clone(),
            killed: false,
        };
        let positions = krc.arm().true_positions();
        let commands = *krc.command_changes();
        shared.publish(|b| {
            b.world.arm_positions = Some(positions);
            b.fri_commands = Some(commands);
            b.report.arm = Some(report);
        });
        if error.is_some() {
            return;
        }
        // An absolute deadline: a datagram wakes the thread at once, a late wake shortens
        // the wait instead of stretching the FRI cycle.
        let deadline = krc.next_deadline().min(now + MAX_WAIT);
        if let Err(e) = krc.wait_for_datagram(&clock, deadline) {
            let message = e.to_string();
            shared.publish(|b| {
                if let Some(r) = &mut b.report.arm {
                    r.error = Some(message);
                }
            });
            return;
        }
    }
}
