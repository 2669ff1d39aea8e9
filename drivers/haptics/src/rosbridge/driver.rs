//! The driver: a WebSocket to rosbridge on its own thread, as a [`HapticDevice`].

use core::time::Duration;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;

use futures_util::{SinkExt, StreamExt};
use nalgebra::Vector3;
use parking_lot::{Condvar, Mutex};
use tandem_hal::{
    Buttons, Clock, ErrorType, HapticDevice, HapticInfo, HapticSample, MonoTime, MonotonicClock,
};
use tokio::sync::Notify;
use tokio_tungstenite::tungstenite::Message;

use super::config::RosbridgeOmniConfig;
use super::error::{CloseCause, RosbridgeError};
use super::protocol;
use super::session::{RosbridgeStats, Session};

/// The model name [`HapticInfo::model`] reports.
pub const MODEL: &str = "Phantom Omni / Geomagic Touch (rosbridge)";

/// How long the I/O thread spends at most on the goodbye (zero force, unsubscribe) when the
/// driver is dropped, so that a server that stopped reading cannot hold the drop up.
const CLOSING_TIMEOUT: Duration = Duration::from_secs(1);

/// At most this many frames are read in a row before the I/O task sends the force that is
/// due and checks its freshness, so a flood of incoming frames cannot starve the force stream.
pub const FRAMES_PER_TURN: u32 = 64;

/// The newest force not yet sent, in the ROS frame, and when the last one went out.
#[derive(Debug, Default)]
struct ForceSlot {
    pending: Option<Vector3<f64>>,
    last_sent: Option<MonoTime>,
    /// When `set_force` last queued a force.
    set_at: Option<MonoTime>,
    /// Whether the zero force of an expiry is owed or sent (until the next `set_force`).
    expired: bool,
}

impl ForceSlot {
    /// Whether `set_force` has not renewed the force within `timeout` before `now`
    /// (`docs/protocols/haptics.md` §4.6, "Force freshness").
    fn stale(&self, now: MonoTime, timeout: Duration) -> bool {
        self.set_at
            .is_some_and(|t| now.saturating_duration_since(t) > timeout)
    }

    fn due(&self, now: MonoTime, period: Duration) -> bool {
        self.pending.is_some()
            && self
                .last_sent
                .is_none_or(|t| now.saturating_duration_since(t) >= period)
    }
}

struct Shared<C> {
    clock: C,
    session: Mutex<Session>,
    /// Signalled whenever the session changes (a frame, the link opening or closing).
    changed: Condvar,
    force: Mutex<ForceSlot>,
    force_period: Duration,
    command_timeout: Duration,
    /// Wakes the I/O task: a force is due, or the driver is stopping.
    wake: Notify,
    stop: AtomicBool,
}

/// The Phantom Omni / Geomagic Touch through its ROS driver over rosbridge v2, as a
/// [`HapticDevice`] in `mo` (see the [module docs](super) for the link's limits).
///
/// [`connect`](RosbridgeOmni::connect) starts a thread with a current-thread tokio runtime
/// that owns the WebSocket: it advertises the force topic, subscribes to the pose and button
/// topics, stamps every frame with the injected clock on receipt and publishes the newest
/// force at most `force_rate_hz` times a second. [`sample`](HapticDevice::sample) and
/// [`set_force`](HapticDevice::set_force) only take a lock and copy: they never wait for the
/// network. Dropping the driver sends a zero force, unsubscribes, unadvertises and closes.
///
/// The driver does not reconnect by itself: a lost link is `Disconnected` (the supervisor
/// holds the system on it) until [`reconnect`](RosbridgeOmni::reconnect) opens a new one.
pub struct RosbridgeOmni<C: Clock + 'static = MonotonicClock> {
    shared: Arc<Shared<C>>,
    thread: Option<JoinHandle<()>>,
    info: HapticInfo,
    config: RosbridgeOmniConfig,
}

impl<C: Clock + 'static> core::fmt::Debug for RosbridgeOmni<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RosbridgeOmni")
            .field("url", &self.config.url)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl<C: Clock + 'static> RosbridgeOmni<C> {
    /// Connects to the rosbridge server at `config.url`, advertises and subscribes; returns
    /// once the opening messages are sent (not once the first pose arrives: `sample()` says
    /// `Timeout` until then). Blocks for at most `connect_timeout`.
    ///
    /// # Errors
    /// [`RosbridgeError::Config`], [`Io`](RosbridgeError::Io) (thread or runtime),
    /// [`Connect`](RosbridgeError::Connect), [`ConnectTimeout`](RosbridgeError::ConnectTimeout),
    /// [`Closed`](RosbridgeError::Closed) when the server hung up during the opening.
    pub fn connect(config: &RosbridgeOmniConfig, clock: C) -> Result<Self, RosbridgeError> {
        let session = Session::new(config)?;
        let shared = Arc::new(Shared {
            clock,
            session: Mutex::new(session),
            changed: Condvar::new(),
            force: Mutex::new(ForceSlot::default()),
            force_period: config.force_period(),
            command_timeout: config.command_timeout(),
            wake: Notify::new(),
            stop: AtomicBool::new(false),
        });
        let thread = spawn_io(&shared, config)?;
        let [hx, hy, hz] = config.workspace_half_extents;
        Ok(RosbridgeOmni {
            shared,
            thread: Some(thread),
            info: HapticInfo {
                model: MODEL,
                workspace_half_extents: Vector3::new(hx, hy, hz),
                max_force: config.max_force,
                renders_torque: false,
                rate_hz: config.rate_hz,
            },
            config: config.clone(),
        })
    }

    /// Closes the current link, if it is still open (with the goodbye of a drop: zero force,
    /// unsubscribe), and opens a new one as [`connect`](RosbridgeOmni::connect) does. The old
    /// link's pose, buttons and queued force are forgotten, so nothing from before the gap
    /// comes back as fresh; the counters carry on (`reconnects` counts this).
    ///
    /// # Errors
    /// As [`connect`](RosbridgeOmni::connect); the driver then stays disconnected and
    /// `reconnect` may be called again.
    pub fn reconnect(&mut self) -> Result<(), RosbridgeError> {
        self.halt();
        self.shared.stop.store(false, Ordering::Release);
        *self.shared.force.lock() = ForceSlot::default();
        changed(&self.shared, Session::on_reconnecting);
        match spawn_io(&self.shared, &self.config) {
            Ok(thread) => {
                self.thread = Some(thread);
                Ok(())
            }
            Err(e) => {
                changed(&self.shared, |s| s.on_close(CloseCause::EndOfStream));
                Err(e)
            }
        }
    }

    /// Stops the I/O thread and waits for it.
    fn halt(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.shared.wake.notify_one();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }

    /// The counters (frames used, malformed, forces sent, link state).
    pub fn stats(&self) -> RosbridgeStats {
        self.shared.session.lock().stats()
    }

    /// The newest buttons, whatever the pose's freshness.
    pub fn buttons(&self) -> Buttons {
        self.shared.session.lock().buttons()
    }

    /// The server's URL.
    pub fn url(&self) -> &str {
        &self.config.url
    }

    /// Blocks until `done` holds for the counters, or until nothing has changed for `idle`
    /// (real time: this is for tests and bring-up tools waiting on the network, never for a
    /// control cycle). Returns whether `done` held.
    pub fn wait_until(&self, idle: Duration, done: impl FnMut(&RosbridgeStats) -> bool) -> bool {
        self.watch().wait_until(idle, done)
    }

    /// A handle that reads the counters and waits on them while the driver itself is
    /// borrowed elsewhere (a test harness next to the contract suite).
    pub fn watch(&self) -> RosbridgeWatch<C> {
        RosbridgeWatch {
            shared: Arc::clone(&self.shared),
        }
    }

    /// Wakes the I/O task if a queued force may go out now.
    fn flush_if_due(&self, now: MonoTime) {
        if self.shared.force.lock().due(now, self.shared.force_period) {
            self.shared.wake.notify_one();
        }
    }
}

/// Reads a [`RosbridgeOmni`]'s counters from elsewhere (see [`RosbridgeOmni::watch`]).
pub struct RosbridgeWatch<C: Clock + 'static = MonotonicClock> {
    shared: Arc<Shared<C>>,
}

impl<C: Clock + 'static> core::fmt::Debug for RosbridgeWatch<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RosbridgeWatch")
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl<C: Clock + 'static> RosbridgeWatch<C> {
    /// The counters.
    pub fn stats(&self) -> RosbridgeStats {
        self.shared.session.lock().stats()
    }

    /// As [`RosbridgeOmni::wait_until`].
    pub fn wait_until(
        &self,
        idle: Duration,
        mut done: impl FnMut(&RosbridgeStats) -> bool,
    ) -> bool {
        tandem_io::wait::wait_until(
            &self.shared.session,
            &self.shared.changed,
            idle,
            |session| done(&session.stats()),
        )
    }
}

impl<C: Clock + 'static> Drop for RosbridgeOmni<C> {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Starts the I/O thread on its own current-thread runtime and waits until the link is open
/// and the opening ops are sent (or it failed, at most `connect_timeout`).
fn spawn_io<C: Clock + 'static>(
    shared: &Arc<Shared<C>>,
    config: &RosbridgeOmniConfig,
) -> Result<JoinHandle<()>, RosbridgeError> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|source| RosbridgeError::Io {
            operation: "build the rosbridge I/O runtime",
            source,
        })?;
    let (ready_tx, ready_rx) = mpsc::channel();
    let thread = {
        let shared = Arc::clone(shared);
        let url = config.url.clone();
        let timeout = config.connect_timeout();
        std::thread::Builder::new()
            .name("rosbridge-omni".to_string())
            .spawn(move || {
                runtime.block_on(io_task(&shared, url, timeout, ready_tx));
            })
            .map_err(|source| RosbridgeError::Io {
                operation: "start the rosbridge I/O thread",
                source,
            })?
    };
    let ready = ready_rx.recv().unwrap_or(Err(RosbridgeError::Closed {
        cause: CloseCause::EndOfStream,
    }));
    match ready {
        Ok(()) => Ok(thread),
        Err(e) => {
            let _ = thread.join();
            Err(e)
        }
    }
}

impl<C: Clock + 'static> ErrorType for RosbridgeOmni<C> {
    type Error = RosbridgeError;
}

impl<C: Clock + 'static> HapticDevice for RosbridgeOmni<C> {
    /// The newest pose in `mo`, stamped with its receipt time on the injected clock.
    /// Allocation-free; also lets a queued force out once its turn has come.
    fn sample(&mut self) -> Result<HapticSample, RosbridgeError> {
        let now = self.shared.clock.now();
        self.flush_if_due(now);
        self.shared.session.lock().sample(now)
    }

    /// Queues `force` (in `mo`, N), replacing a force not yet sent; it goes out as an
    /// `OmniFeedback` in the ROS frame.
    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), RosbridgeError> {
        let ros = {
            let mut session = self.shared.session.lock();
            let ros = session.force_to_ros(force)?;
            session.set_force_expired(false);
            ros
        };
        let now = self.shared.clock.now();
        {
            let mut slot = self.shared.force.lock();
            slot.pending = Some(ros);
            slot.set_at = Some(now);
            slot.expired = false;
        }
        self.flush_if_due(now);
        Ok(())
    }

    fn info(&self) -> HapticInfo {
        self.info
    }
}

fn changed<C>(shared: &Shared<C>, f: impl FnOnce(&mut Session)) {
    f(&mut shared.session.lock());
    shared.changed.notify_all();
}

/// The force to publish now, in the ROS frame: zero once when `set_force` stopped renewing
/// it for `command_timeout` (whatever the rate limit: the node would hold the old one
/// forever), else the queued force if it is due.
fn take_due_force<C: Clock>(shared: &Shared<C>) -> Option<Vector3<f64>> {
    let now = shared.clock.now();
    let mut slot = shared.force.lock();
    if slot.stale(now, shared.command_timeout) {
        if slot.expired {
            return None;
        }
        slot.expired = true;
        slot.pending = None;
        slot.last_sent = Some(now);
        drop(slot);
        changed(shared, |s| s.set_force_expired(true));
        return Some(Vector3::zeros());
    }
    if slot.due(now, shared.force_period) {
        slot.last_sent = Some(now);
        slot.pending.take()
    } else {
        None
    }
}

/// Publishes the force [`take_due_force`] gives, if any; `Err` when the socket failed.
async fn send_due_force<C: Clock, S>(shared: &Shared<C>, sink: &mut S) -> Result<(), ()>
where
    S: futures_util::Sink<Message> + Unpin,
{
    if let Some(force) = take_due_force(shared) {
        let op = shared.session.lock().force_op_ros(force);
        if sink.send(Message::text(op.to_json())).await.is_err() {
            changed(shared, |s| s.on_close(CloseCause::WriteFailed));
            return Err(());
        }
        changed(shared, Session::count_force_sent);
    }
    Ok(())
}

async fn io_task<C: Clock>(
    shared: &Shared<C>,
    url: String,
    timeout: Duration,
    ready: mpsc::Sender<Result<(), RosbridgeError>>,
) {
    let ws =
        match tokio::time::timeout(timeout, tokio_tungstenite::connect_async(url.as_str())).await {
            Ok(Ok((ws, _response))) => ws,
            Ok(Err(source)) => {
                let _ = ready.send(Err(RosbridgeError::Connect {
                    url,
                    source: Box::new(source),
                }));
                return;
            }
            Err(_) => {
                let _ = ready.send(Err(RosbridgeError::ConnectTimeout {
                    url,
                    waited: timeout,
                }));
                return;
            }
        };
    let (mut sink, mut stream) = ws.split();
    let opening = {
        let mut session = shared.session.lock();
        session.on_open(shared.clock.now());
        session.opening()
    };
    for op in opening {
        if sink.send(Message::text(op.to_json())).await.is_err() {
            changed(shared, |s| s.on_close(CloseCause::WriteFailed));
            let _ = ready.send(Err(RosbridgeError::Closed {
                cause: CloseCause::WriteFailed,
            }));
            return;
        }
    }
    shared.changed.notify_all();
    let _ = ready.send(Ok(()));

    // The freshness check must run even when the controller (which wakes this task) stalls:
    // a wall-time tick that reads the injected clock.
    let mut watchdog = tokio::time::interval(
        (shared.command_timeout / 5).clamp(Duration::from_millis(1), Duration::from_millis(10)),
    );
    watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut frames_in_a_row: u32 = 0;
    loop {
        if frames_in_a_row >= FRAMES_PER_TURN {
            frames_in_a_row = 0;
            changed(shared, Session::count_read_budget_spent);
            if send_due_force(shared, &mut sink).await.is_err() {
                return;
            }
        }
        tokio::select! {
            frame = stream.next() => {
                let cause = match frame {
                    Some(Ok(Message::Text(text))) => {
                        frames_in_a_row += 1;
                        // Parse outside the lock: sample() must not wait for JSON.
                        let decoded = protocol::decode(text.as_str());
                        let now = shared.clock.now();
                        changed(shared, |s| s.on_decoded(decoded, now));
                        continue;
                    }
                    Some(Ok(Message::Binary(_))) => {
                        frames_in_a_row += 1;
                        changed(shared, Session::on_binary);
                        continue;
                    }
                    // Pings are answered by tungstenite itself.
                    Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => {
                        frames_in_a_row += 1;
                        continue;
                    }
                    Some(Ok(Message::Close(frame))) => CloseCause::ClosedByServer {
                        code: frame.map(|f| u16::from(f.code)),
                    },
                    Some(Err(_)) => CloseCause::ReadFailed,
                    None => CloseCause::EndOfStream,
                };
                changed(shared, |s| s.on_close(cause));
                return;
            }
            () = shared.wake.notified() => {
                frames_in_a_row = 0;
                if shared.stop.load(Ordering::Acquire) {
                    break;
                }
                if send_due_force(shared, &mut sink).await.is_err() {
                    return;
                }
            }
            _ = watchdog.tick() => {
                frames_in_a_row = 0;
                if send_due_force(shared, &mut sink).await.is_err() {
                    return;
                }
            }
        }
    }

    // Stopping: leave the ROS node with no force applied (it holds the last one forever),
    // then close with the handshake: keep reading until the server's close, so that no unread
    // byte makes the kernel reset the connection and drop the goodbye before the server reads
    // it.
    let closing = shared.session.lock().closing();
    let goodbye = async {
        for op in closing {
            if sink.send(Message::text(op.to_json())).await.is_err() {
                return;
            }
        }
        let _ = sink.close().await;
        while let Some(Ok(_)) = stream.next().await {}
    };
    let _ = tokio::time::timeout(CLOSING_TIMEOUT, goodbye).await;
    changed(shared, |s| s.on_close(CloseCause::Shutdown));
}
