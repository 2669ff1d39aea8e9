//! A mock rosbridge server with a simulated stylus: for tests and for running the driver
//! without ROS (`docs/protocols/haptics.md` §2.3, "For CI").
//!
//! It listens on `127.0.0.1`, port 0 (the system picks), speaks the ops a topic server needs
//! (`advertise`, `unadvertise`, `subscribe`, `unsubscribe`, `publish`), answers a `publish` on
//! a topic not advertised with an error `status` as rosbridge does, and records what clients
//! did. It publishes the stylus's pose (a `PoseStamped` in the ROS frame, metres), its twist
//! if a twist topic is set, and a button event whenever the buttons change, to the clients
//! that subscribed.
//!
//! Time: the stylus moves on the mock's injected clock. Poses are published either when
//! [`publish_due`](MockRosbridge::publish_due) is called (one per `1 / rate_hz` of clock time
//! passed: deterministic, what tests use with a `ManualClock`) or, with `auto_publish`, on a
//! real-time interval of `1 / rate_hz` (for a demo against a `MonotonicClock`).

use core::net::SocketAddr;
use core::time::Duration;
use std::collections::{HashSet, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use futures_util::{SinkExt, StreamExt};
use nalgebra::{UnitQuaternion, Vector3};
use parking_lot::{Condvar, Mutex};
use tandem_hal::{Clock, MonoTime};
use tokio::sync::{Notify, mpsc};
use tokio_tungstenite::tungstenite::Message;

use tandem_haptics::rosbridge::protocol::{
    self, Header, Id, OmniButtonEvent, OmniFeedback, Op, Pose, PoseStamped, Quaternion, Time,
    Twist, TwistStamped,
};
use tandem_haptics::rosbridge::{DEFAULT_BUTTON_TOPIC, DEFAULT_POSE_TOPIC};

/// Configuration of [`MockRosbridge`].
#[derive(Clone, Debug, PartialEq)]
pub struct MockRosbridgeConfig {
    /// The pose topic it serves (default `/phantom/pose`).
    pub pose_topic: String,
    /// The button topic it serves (default `/phantom/button`).
    pub button_topic: String,
    /// A `TwistStamped` topic it serves, or empty for none (default).
    pub twist_topic: String,
    /// The `frame_id` of its poses (default `/map`, the ROS 2 node's default).
    pub frame_id: String,
    /// Poses per second of clock time, Hz (default 100).
    pub rate_hz: f64,
    /// Publish on a real-time interval instead of on [`MockRosbridge::publish_due`]
    /// (default false).
    pub auto_publish: bool,
    /// How many entries each history of [`MockRecord`] keeps, the newest (default
    /// [`MAX_RECORDED_FORCES`]; at least 1): a long run does not grow without bound.
    pub history: usize,
    /// The most connections open at once (default 8); one beyond is closed at once and
    /// counted in [`MockRecord::refused_connections`].
    pub max_connections: u64,
}

impl Default for MockRosbridgeConfig {
    fn default() -> Self {
        MockRosbridgeConfig {
            pose_topic: DEFAULT_POSE_TOPIC.to_string(),
            button_topic: DEFAULT_BUTTON_TOPIC.to_string(),
            twist_topic: String::new(),
            frame_id: "/map".to_string(),
            rate_hz: 100.0,
            auto_publish: false,
            history: MAX_RECORDED_FORCES,
            max_connections: 8,
        }
    }
}

/// The simulated stylus, in the ROS node's frame (X right, Y into the screen, Z up for the
/// ROS 2 `omni_common` node).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StylusState {
    /// Tip position when the state is set, m.
    pub position: Vector3<f64>,
    /// Tip velocity, m/s: the tip moves in a straight line from `position` at this rate.
    pub velocity: Vector3<f64>,
    /// Tip orientation.
    pub orientation: UnitQuaternion<f64>,
    /// The grey button is held.
    pub grey: bool,
    /// The white button is held.
    pub white: bool,
}

impl Default for StylusState {
    fn default() -> Self {
        StylusState {
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            orientation: UnitQuaternion::identity(),
            grey: false,
            white: false,
        }
    }
}

/// A subscription a client made.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MockSubscription {
    /// Its id, if given.
    pub id: Option<Id>,
    /// The topic.
    pub topic: String,
    /// The type asked for, if given.
    pub msg_type: Option<String>,
    /// The throttle asked for, ms.
    pub throttle_rate: Option<u32>,
    /// The queue length asked for.
    pub queue_length: Option<u32>,
}

/// A force a client published (an `OmniFeedback`, in the ROS frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecordedForce {
    /// When it arrived, on the mock's clock.
    pub at: MonoTime,
    /// The force, N.
    pub force: Vector3<f64>,
    /// The lock position field, m.
    pub position: Vector3<f64>,
}

/// What clients did and what the mock sent.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MockRecord {
    /// Connections accepted in all.
    pub connections: u64,
    /// Connections open now.
    pub open_connections: u64,
    /// Connections closed at once because `max_connections` were open.
    pub refused_connections: u64,
    /// `(topic, type)` of the newest `advertise`s (at most `history`), in order.
    pub advertised: VecDeque<(String, String)>,
    /// The newest topics unadvertised (at most `history`), in order.
    pub unadvertised: VecDeque<String>,
    /// The newest `subscribe`s (at most `history`), in order.
    pub subscriptions: VecDeque<MockSubscription>,
    /// The newest topics unsubscribed (at most `history`), in order.
    pub unsubscribed: VecDeque<String>,
    /// The newest forces published on an advertised topic (at most `history`), in order.
    pub forces: VecDeque<RecordedForce>,
    /// Forces received in all (also those the history no longer holds).
    pub forces_received: u64,
    /// `publish`es on topics the client had not advertised (answered with an error status).
    pub unadvertised_publishes: u64,
    /// Client frames that are not rosbridge ops, or a `publish` whose message is not an
    /// `OmniFeedback`.
    pub malformed: u64,
    /// Ops the mock does not handle.
    pub unknown_ops: u64,
    /// Pose messages published (to every subscribed client).
    pub poses_published: u64,
    /// Button events published.
    pub buttons_published: u64,
}

impl MockRecord {
    /// Whether some client subscribed to `topic`.
    pub fn subscribed(&self, topic: &str) -> bool {
        self.subscriptions.iter().any(|s| s.topic == topic)
    }

    /// The newest force recorded, N.
    pub fn last_force(&self) -> Option<Vector3<f64>> {
        self.forces.back().map(|f| f.force)
    }
}

/// The default of [`MockRosbridgeConfig::history`]: a minute of forces at 1 kHz.
pub const MAX_RECORDED_FORCES: usize = 60_000;

/// Appends `item` to a history of at most `cap` entries, dropping the oldest.
fn push_ring<T>(ring: &mut VecDeque<T>, item: T, cap: usize) {
    while ring.len() >= cap.max(1) {
        ring.pop_front();
    }
    ring.push_back(item);
}

/// An error starting the mock.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MockError {
    /// Binding, the runtime or the thread failed.
    #[error("mock rosbridge: {operation} failed")]
    Io {
        /// What the mock was doing.
        operation: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

enum Outgoing {
    Publish { topic: String, text: String },
    Raw(String),
    Drop,
}

struct Schedule {
    stylus: StylusState,
    /// When the stylus state was set.
    since: MonoTime,
    next_due: Option<MonoTime>,
    /// The buttons last published, if any.
    buttons_sent: Option<(bool, bool)>,
}

struct MockShared<C> {
    clock: C,
    config: MockRosbridgeConfig,
    period: Duration,
    schedule: Mutex<Schedule>,
    record: Mutex<MockRecord>,
    changed: Condvar,
    clients: Mutex<Vec<mpsc::UnboundedSender<Outgoing>>>,
    stop: AtomicBool,
    wake: Notify,
}

/// The most poses one [`MockRosbridge::publish_due`] sends, so a long clock jump does not
/// flood the clients.
pub const MAX_POSES_PER_CALL: u32 = 1000;

/// A mock rosbridge server with a simulated stylus (see the module docs).
pub struct MockRosbridge<C: Clock + 'static> {
    shared: Arc<MockShared<C>>,
    address: SocketAddr,
    thread: Option<JoinHandle<()>>,
}

impl<C: Clock + 'static> core::fmt::Debug for MockRosbridge<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("MockRosbridge")
            .field("address", &self.address)
            .finish_non_exhaustive()
    }
}

impl<C: Clock + 'static> MockRosbridge<C> {
    /// Starts the server on `127.0.0.1`, a port the system picks, on its own thread.
    ///
    /// # Errors
    /// [`MockError::Io`] when the port, the runtime or the thread cannot be had.
    pub fn bind(config: MockRosbridgeConfig, clock: C) -> Result<Self, MockError> {
        let io = |operation| move |source| MockError::Io { operation, source };
        let listener =
            std::net::TcpListener::bind("127.0.0.1:0").map_err(io("bind 127.0.0.1:0"))?;
        listener
            .set_nonblocking(true)
            .map_err(io("make the listener non-blocking"))?;
        let address = listener.local_addr().map_err(io("read the address"))?;
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(io("build the runtime"))?;
        let period = Duration::try_from_secs_f64(1.0 / config.rate_hz.clamp(0.1, 100_000.0))
            .unwrap_or(Duration::from_millis(10));
        let since = clock.now();
        let shared = Arc::new(MockShared {
            clock,
            config,
            period,
            schedule: Mutex::new(Schedule {
                stylus: StylusState::default(),
                since,
                next_due: None,
                buttons_sent: None,
            }),
            record: Mutex::new(MockRecord::default()),
            changed: Condvar::new(),
            clients: Mutex::new(Vec::new()),
            stop: AtomicBool::new(false),
            wake: Notify::new(),
        });
        let thread = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("mock-rosbridge".to_string())
                .spawn(move || runtime.block_on(serve(shared, listener)))
                .map_err(io("start the thread"))?
        };
        Ok(MockRosbridge {
            shared,
            address,
            thread: Some(thread),
        })
    }

    /// The address clients connect to.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// `ws://127.0.0.1:<port>`.
    pub fn url(&self) -> String {
        format!("ws://{}", self.address)
    }

    /// Sets the stylus state from now on (its straight-line motion starts now); a button
    /// change goes out with the next publication.
    pub fn set_stylus(&self, stylus: StylusState) {
        let mut schedule = self.shared.schedule.lock();
        schedule.stylus = stylus;
        schedule.since = self.shared.clock.now();
    }

    /// Publishes every pose due up to the clock's now (the first call publishes one at once),
    /// plus a button event if the buttons changed. Returns the number of poses published so
    /// far.
    pub fn publish_due(&self) -> u64 {
        publish_due(&self.shared, false)
    }

    /// Sends `text` as a text frame to every client as it is (to test malformed input).
    pub fn send_raw(&self, text: &str) {
        broadcast(&self.shared, |_| Outgoing::Raw(text.to_string()));
    }

    /// Drops every connection without a closing handshake, as a crashed server would.
    pub fn drop_connections(&self) {
        let mut clients = self.shared.clients.lock();
        for client in clients.drain(..) {
            let _ = client.send(Outgoing::Drop);
        }
    }

    /// The newest force a client sent, N in the Omni's ROS frame (without copying the record).
    pub fn last_force(&self) -> Option<Vector3<f64>> {
        self.shared.record.lock().last_force()
    }

    /// A copy of the record.
    pub fn record(&self) -> MockRecord {
        self.shared.record.lock().clone()
    }

    /// Blocks until `done` holds for the record, or until nothing has changed for `idle`
    /// (real time). Returns whether `done` held.
    pub fn wait_until(&self, idle: Duration, mut done: impl FnMut(&MockRecord) -> bool) -> bool {
        tandem_io::wait::wait_until(&self.shared.record, &self.shared.changed, idle, |record| {
            done(record)
        })
    }
}

impl<C: Clock + 'static> Drop for MockRosbridge<C> {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.shared.wake.notify_one();
        self.drop_connections();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn note<C>(shared: &MockShared<C>, f: impl FnOnce(&mut MockRecord)) {
    f(&mut shared.record.lock());
    shared.changed.notify_all();
}

fn broadcast<C>(
    shared: &MockShared<C>,
    make: impl Fn(&mpsc::UnboundedSender<Outgoing>) -> Outgoing,
) {
    shared
        .clients
        .lock()
        .retain(|client| client.send(make(client)).is_ok());
}

fn stamp(t: MonoTime) -> Time {
    Time::from_secs_f64(t.as_secs_f64())
}

/// Publishes the poses due on the clock (one per `1 / rate_hz` since the last), and the buttons
/// if they changed. With `skip_missed` (the real-time ticks of `auto_publish`) only the latest
/// due pose goes out, as a publisher on a timer does after a stall: the periods missed whole
/// are skipped, and the grid of stamps is kept.
fn publish_due<C: Clock>(shared: &MockShared<C>, skip_missed: bool) -> u64 {
    let now = shared.clock.now();
    let config = &shared.config;
    let mut messages: Vec<(String, String)> = Vec::new();
    let mut poses = 0;
    let mut buttons = 0;
    {
        let mut schedule = shared.schedule.lock();
        let mut due = schedule.next_due.unwrap_or(now);
        if skip_missed && due <= now {
            let period_ns = shared.period.as_nanos().max(1);
            let missed = now.saturating_duration_since(due).as_nanos() / period_ns;
            due += shared
                .period
                .saturating_mul(u32::try_from(missed).unwrap_or(u32::MAX));
        }
        let mut sent = 0;
        while due <= now && sent < MAX_POSES_PER_CALL {
            let s = schedule.stylus;
            let dt = due.saturating_duration_since(schedule.since).as_secs_f64();
            let position = s.position + s.velocity * dt;
            let q = s.orientation.quaternion();
            let header = Header {
                stamp: stamp(due),
                frame_id: config.frame_id.clone(),
            };
            let pose = PoseStamped {
                header: header.clone(),
                pose: Pose {
                    position: protocol::Vector3::from_na(&position),
                    orientation: Quaternion {
                        x: q.i,
                        y: q.j,
                        z: q.k,
                        w: q.w,
                    },
                },
            };
            if let Ok(op) = Op::publish(&config.pose_topic, &pose) {
                messages.push((config.pose_topic.clone(), op.to_json()));
                poses += 1;
            }
            if !config.twist_topic.is_empty() {
                let twist = TwistStamped {
                    header,
                    twist: Twist {
                        linear: protocol::Vector3::from_na(&s.velocity),
                        angular: protocol::Vector3::default(),
                    },
                };
                if let Ok(op) = Op::publish(&config.twist_topic, &twist) {
                    messages.push((config.twist_topic.clone(), op.to_json()));
                }
            }
            due += shared.period;
            sent += 1;
        }
        if sent == MAX_POSES_PER_CALL && due <= now {
            // Skip what could not be sent rather than fall ever further behind.
            due = now + shared.period;
        }
        schedule.next_due = Some(due);
        let pressed = (schedule.stylus.grey, schedule.stylus.white);
        if schedule.buttons_sent != Some(pressed) {
            let event = OmniButtonEvent {
                grey_button: i32::from(pressed.0),
                white_button: i32::from(pressed.1),
            };
            if let Ok(op) = Op::publish(&config.button_topic, &event) {
                messages.push((config.button_topic.clone(), op.to_json()));
                schedule.buttons_sent = Some(pressed);
                buttons += 1;
            }
        }
    }
    for (topic, text) in messages {
        broadcast(shared, |_| Outgoing::Publish {
            topic: topic.clone(),
            text: text.clone(),
        });
    }
    let mut record = shared.record.lock();
    record.poses_published += poses;
    record.buttons_published += buttons;
    let total = record.poses_published;
    drop(record);
    shared.changed.notify_all();
    total
}

async fn serve<C: Clock + 'static>(shared: Arc<MockShared<C>>, listener: std::net::TcpListener) {
    let Ok(listener) = tokio::net::TcpListener::from_std(listener) else {
        return;
    };
    let mut ticker = crate::ticks::FrameTicks::new(shared.period);
    loop {
        if shared.stop.load(Ordering::Acquire) {
            return;
        }
        tokio::select! {
            accepted = listener.accept() => {
                if let Ok((stream, _peer)) = accepted {
                    let full = {
                        let mut record = shared.record.lock();
                        let full = record.open_connections >= shared.config.max_connections;
                        if full {
                            record.refused_connections += 1;
                        }
                        full
                    };
                    if full {
                        shared.changed.notify_all();
                        drop(stream);
                        continue;
                    }
                    let (tx, rx) = mpsc::unbounded_channel();
                    shared.clients.lock().push(tx);
                    note(&shared, |r| {
                        r.connections += 1;
                        r.open_connections += 1;
                    });
                    tokio::spawn(connection(Arc::clone(&shared), stream, rx));
                }
            }
            _ = ticker.tick(), if shared.config.auto_publish => {
                publish_due(&shared, true);
            }
            () = shared.wake.notified() => {}
        }
    }
}

async fn connection<C: Clock + 'static>(
    shared: Arc<MockShared<C>>,
    stream: tokio::net::TcpStream,
    mut outgoing: mpsc::UnboundedReceiver<Outgoing>,
) {
    if let Ok(ws) = tokio_tungstenite::accept_async(stream).await {
        let (mut sink, mut incoming) = ws.split();
        let mut subscribed: HashSet<String> = HashSet::new();
        let mut advertised: HashSet<String> = HashSet::new();
        loop {
            tokio::select! {
                frame = incoming.next() => match frame {
                    Some(Ok(Message::Text(text))) => {
                        let reply = handle_client(&shared, text.as_str(), &mut subscribed, &mut advertised);
                        if let Some(reply) = reply
                            && sink.send(Message::text(reply)).await.is_err()
                        {
                            break;
                        }
                    }
                    Some(Ok(Message::Binary(_))) => note(&shared, |r| r.malformed += 1),
                    Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => {}
                    Some(Ok(Message::Close(_)) | Err(_)) | None => break,
                },
                out = outgoing.recv() => match out {
                    Some(Outgoing::Publish { topic, text }) => {
                        if subscribed.contains(&topic) && sink.send(Message::text(text)).await.is_err() {
                            break;
                        }
                    }
                    Some(Outgoing::Raw(text)) => {
                        if sink.send(Message::text(text)).await.is_err() {
                            break;
                        }
                    }
                    Some(Outgoing::Drop) | None => break,
                },
            }
        }
    }
    note(&shared, |r| {
        r.open_connections = r.open_connections.saturating_sub(1)
    });
}

/// Handles one client frame; returns a status to send back, if any.
fn handle_client<C: Clock>(
    shared: &MockShared<C>,
    text: &str,
    subscribed: &mut HashSet<String>,
    advertised: &mut HashSet<String>,
) -> Option<String> {
    let now = shared.clock.now();
    let cap = shared.config.history;
    match protocol::decode(text) {
        Ok(Op::Advertise {
            topic, msg_type, ..
        }) => {
            advertised.insert(topic.clone());
            note(shared, |r| {
                push_ring(&mut r.advertised, (topic, msg_type), cap)
            });
            None
        }
        Ok(Op::Unadvertise { topic, .. }) => {
            advertised.remove(&topic);
            note(shared, |r| push_ring(&mut r.unadvertised, topic, cap));
            None
        }
        Ok(Op::Subscribe {
            id,
            topic,
            msg_type,
            throttle_rate,
            queue_length,
            ..
        }) => {
            subscribed.insert(topic.clone());
            note(shared, |r| {
                let subscription = MockSubscription {
                    id,
                    topic,
                    msg_type,
                    throttle_rate,
                    queue_length,
                };
                push_ring(&mut r.subscriptions, subscription, cap);
            });
            None
        }
        Ok(Op::Unsubscribe { topic, .. }) => {
            subscribed.remove(&topic);
            note(shared, |r| push_ring(&mut r.unsubscribed, topic, cap));
            None
        }
        Ok(Op::Publish { topic, msg, .. }) => {
            if !advertised.contains(&topic) {
                note(shared, |r| r.unadvertised_publishes += 1);
                let status = Op::Status {
                    id: None,
                    level: "error".to_string(),
                    msg: format!("publish on {topic}: topic not advertised"),
                };
                return Some(status.to_json());
            }
            match protocol::decode_msg::<OmniFeedback>(&topic, "OmniFeedback", msg) {
                Ok(feedback) => note(shared, |r| {
                    let force = RecordedForce {
                        at: now,
                        force: feedback.force.to_na(),
                        position: feedback.position.to_na(),
                    };
                    push_ring(&mut r.forces, force, cap);
                    r.forces_received += 1;
                }),
                Err(_) => note(shared, |r| r.malformed += 1),
            }
            None
        }
        Ok(_) | Err(protocol::ProtocolError::Unhandled { .. }) => {
            note(shared, |r| r.unknown_ops += 1);
            None
        }
        Err(protocol::ProtocolError::UnknownOp { .. }) => {
            note(shared, |r| r.unknown_ops += 1);
            None
        }
        Err(_) => {
            note(shared, |r| r.malformed += 1);
            None
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use tandem_hal::ManualClock;

    fn mock() -> (Arc<ManualClock>, MockRosbridge<Arc<ManualClock>>) {
        let clock = Arc::new(ManualClock::new());
        let config = MockRosbridgeConfig {
            rate_hz: 100.0,
            ..MockRosbridgeConfig::default()
        };
        let mock = MockRosbridge::bind(config, Arc::clone(&clock)).unwrap();
        (clock, mock)
    }

    #[test]
    fn timer_publishing_skips_the_periods_a_stall_missed_and_keeps_the_grid() {
        let (clock, mock) = mock();
        assert_eq!(publish_due(&mock.shared, true), 1);
        // 35 ms late at 100 Hz: one pose (the one due at 30 ms), not four, and the next is
        // due at 40 ms, on the grid.
        clock.advance(Duration::from_millis(35));
        assert_eq!(publish_due(&mock.shared, true), 2);
        let next = mock.shared.schedule.lock().next_due;
        assert_eq!(next, Some(MonoTime::from_nanos(40_000_000)));
        clock.advance(Duration::from_millis(5));
        assert_eq!(publish_due(&mock.shared, true), 3);
        // 1000 ticks, each a little late: exactly 1000 poses more.
        for _ in 0..1000 {
            clock.advance(Duration::from_millis(10));
            publish_due(&mock.shared, true);
        }
        assert_eq!(mock.record().poses_published, 1003);
    }

    #[test]
    fn manual_publishing_makes_up_every_period_passed() {
        let (clock, mock) = mock();
        assert_eq!(publish_due(&mock.shared, false), 1);
        clock.advance(Duration::from_millis(35));
        // 10, 20 and 30 ms: one per period of clock time, as `publish_due` documents.
        assert_eq!(publish_due(&mock.shared, false), 4);
    }
}
