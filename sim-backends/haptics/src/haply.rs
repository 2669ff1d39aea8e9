//! [`HaplyServiceEmulator`]: a stand-in for the Inverse Service's simulation channel on
//! `127.0.0.1:0`, for tests and demos without the vendor daemon.

use core::time::Duration;
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::Arc;
use std::thread::JoinHandle;

use futures_util::{SinkExt, StreamExt};
use parking_lot::{Condvar, Mutex};
use tandem_hal::InvalidConfig;
use tandem_hal::config as check;

/// kg: the simulated cursor's largest mass; a desktop device's moving parts weigh grams to a few
/// kilograms.
const MAX_CURSOR_MASS: f64 = 100.0;
use tokio::sync::{mpsc, oneshot};
use tokio_tungstenite::tungstenite::Message;

use tandem_hal::ErrorKind;
use tandem_haptics::haply::messages::{
    self, Basis, Inverse3Config, Inverse3Entry, Inverse3State, Inverse3Status, ServiceFrame, Vec3,
};

/// One emulated Inverse3.
#[derive(Clone, Debug, PartialEq)]
pub struct EmulatedInverse3 {
    /// Its `device_id`, for example `"049D"`.
    pub device_id: String,
    /// Where its cursor starts, m, service frame (+X right, +Y forward, +Z up).
    pub position: [f64; 3],
}

/// How the emulator behaves.
#[derive(Clone, Debug, PartialEq)]
pub struct HaplyEmulatorConfig {
    /// The Inverse3s listed, in order. Default one, `"049D"` at `(0, -0.12, 0.15)` m.
    pub devices: Vec<EmulatedInverse3>,
    /// The highest rate of state frames, Hz (wall time): a frame answers each client message,
    /// at the next deadline of a grid of `1 / rate_hz` (`docs/protocols/haptics.md` §1.3).
    /// Default 1000.
    pub rate_hz: f64,
    /// The simulated cursor's mass, kg. Default 0.2.
    pub mass_kg: f64,
    /// The simulated cursor's viscous damping, N·s/m. Default 2.0.
    pub damping: f64,
    /// The emulated device's largest force, N: a longer commanded force is scaled down to it
    /// (direction kept) and counted in [`EmulatorStats::forces_clamped`]. Default 10.0, above
    /// the driver's default `max_force` of 5 N.
    pub max_force: f64,
}

impl Default for HaplyEmulatorConfig {
    fn default() -> Self {
        HaplyEmulatorConfig {
            devices: vec![EmulatedInverse3 {
                device_id: "049D".to_string(),
                position: [0.0, -0.12, 0.15],
            }],
            rate_hz: 1000.0,
            mass_kg: 0.2,
            damping: 2.0,
            max_force: 10.0,
        }
    }
}

impl HaplyEmulatorConfig {
    /// Checks the values.
    ///
    /// # Errors
    /// The first invalid key.
    pub fn validate(&self) -> Result<(), InvalidConfig> {
        use tandem_hal::config::bounds as b;
        const CURSOR: &str = "an emulated Inverse3 cursor";
        check::positive_at_most("rate_hz", self.rate_hz, b::RATE_HZ, "Hz", CURSOR)?;
        check::positive_at_most("mass_kg", self.mass_kg, MAX_CURSOR_MASS, "kg", CURSOR)?;
        check::non_negative_at_most("damping", self.damping, b::DAMPING, "N s/m", CURSOR)?;
        check::positive_at_most("max_force", self.max_force, b::HAPTIC_FORCE, "N", CURSOR)?;
        for d in &self.devices {
            check::each_within(
                "devices.position",
                &d.position,
                b::HAPTIC_WORKSPACE,
                "m",
                CURSOR,
            )?;
        }
        Ok(())
    }
}

/// The simulated cursor of one emulated Inverse3, service frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EmulatedCursor {
    /// Position, m.
    pub position: Vec3,
    /// Velocity, m/s.
    pub velocity: Vec3,
    /// The force applied on the latest tick, N.
    pub force: Vec3,
    /// The newest force commanded by a client (after clamping), N: what the device would
    /// render until told otherwise.
    pub commanded: Vec3,
}

/// Counters of the emulator.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    /// Connections accepted.
    pub connections: u64,
    /// Frames sent (inventory, state and injected raw frames).
    pub frames_sent: u64,
    /// Client messages received (text or binary).
    pub messages_received: u64,
    /// Client messages that were not valid client JSON (counted, ignored, still answered).
    pub malformed_received: u64,
    /// `set_cursor_force` commands applied.
    pub forces_applied: u64,
    /// Commands for a device the emulator does not have (ignored).
    pub unknown_device: u64,
    /// Messages that carried a `session` part.
    pub session_messages: u64,
    /// `set_cursor_force` commands longer than `max_force`, applied scaled down to it.
    pub forces_clamped: u64,
    /// `set_cursor_force` commands with a non-finite component (refused; the previous
    /// command stays, and the message counts as malformed too).
    pub forces_refused: u64,
    /// Whether a client is connected now.
    pub connected: bool,
}

#[derive(Debug)]
struct EmuState {
    stats: EmulatorStats,
    cursors: Vec<(String, EmulatedCursor)>,
    /// The force commanded for the next tick per cursor (same order), N.
    pending: Vec<Vec3>,
}

#[derive(Debug)]
struct EmuShared {
    state: Mutex<EmuState>,
    changed: Condvar,
}

impl EmuShared {
    fn update<R>(&self, f: impl FnOnce(&mut EmuState) -> R) -> R {
        let r = f(&mut self.state.lock());
        self.changed.notify_all();
        r
    }
}

#[derive(Debug)]
enum Control {
    Drop,
    Pause(oneshot::Sender<u64>),
    Resume,
    Raw(String),
    Stop,
}

/// An emulated Inverse Service: a tokio-tungstenite server on `127.0.0.1:0`, on its own
/// thread with a current-thread runtime.
///
/// It serves one client at a time (the next after a drop). On connect it sends the inventory
/// (`session_id`, `inverse3[]` with `config`, `state`, `status`), then one state frame per
/// client message (`docs/protocols/haptics.md` §1.3), paced to at most `rate_hz`. Each frame steps every
/// cursor by `1/rate_hz` s of simulated time as a mass-damper driven by the force of the
/// latest `set_cursor_force` for it; a force is used for one tick and forgotten, as the
/// service does.
pub struct HaplyServiceEmulator {
    addr: SocketAddr,
    shared: Arc<EmuShared>,
    control: mpsc::UnboundedSender<Control>,
    thread: Option<JoinHandle<()>>,
}

impl core::fmt::Debug for HaplyServiceEmulator {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("HaplyServiceEmulator")
            .field("addr", &self.addr)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl HaplyServiceEmulator {
    /// Binds `127.0.0.1:0` and starts serving.
    ///
    /// # Errors
    /// [`EmulatorError::Config`] or [`EmulatorError::Io`].
    pub fn bind(config: HaplyEmulatorConfig) -> Result<Self, EmulatorError> {
        config.validate()?;
        let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(EmuShared {
            state: Mutex::new(EmuState {
                stats: EmulatorStats::default(),
                cursors: config
                    .devices
                    .iter()
                    .map(|d| {
                        let [x, y, z] = d.position;
                        (
                            d.device_id.clone(),
                            EmulatedCursor {
                                position: Vec3::new(x, y, z),
                                ..EmulatedCursor::default()
                            },
                        )
                    })
                    .collect(),
                pending: vec![Vec3::ZERO; config.devices.len()],
            }),
            changed: Condvar::new(),
        });
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let (control, rx) = mpsc::unbounded_channel();
        let server = Server {
            config,
            shared: Arc::clone(&shared),
            paused: false,
            raw: VecDeque::new(),
        };
        let thread = std::thread::Builder::new()
            .name("haply-emulator".into())
            .spawn(move || runtime.block_on(server.run(listener, rx)))?;
        Ok(HaplyServiceEmulator {
            addr,
            shared,
            control,
            thread: Some(thread),
        })
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL to put in [`HaplyConfig::url`](tandem_haptics::haply::HaplyConfig::url).
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// The counters.
    pub fn stats(&self) -> EmulatorStats {
        self.shared.state.lock().stats
    }

    /// The simulated cursor of `device_id`, service frame.
    pub fn cursor(&self, device_id: &str) -> Option<EmulatedCursor> {
        let state = self.shared.state.lock();
        state
            .cursors
            .iter()
            .find(|(id, _)| id == device_id)
            .map(|(_, c)| *c)
    }

    /// Closes the current connection abruptly (TCP closed without a close frame).
    pub fn drop_connection(&self) {
        let _ = self.control.send(Control::Drop);
    }

    /// Stops answering (the socket stays open); returns `frames_sent` when the pause took
    /// effect, so a test can wait until the client has received every frame sent.
    pub fn pause(&self) -> u64 {
        let (tx, rx) = oneshot::channel();
        if self.control.send(Control::Pause(tx)).is_err() {
            return self.stats().frames_sent;
        }
        rx.blocking_recv()
            .unwrap_or_else(|_| self.stats().frames_sent)
    }

    /// Answers again, starting with the messages that arrived while paused.
    pub fn resume(&self) {
        let _ = self.control.send(Control::Resume);
    }

    /// Sends `text` instead of the next state frame (for malformed-input tests); the cursors
    /// still step.
    pub fn send_raw(&self, text: impl Into<String>) {
        let _ = self.control.send(Control::Raw(text.into()));
    }

    /// Blocks until `done(stats)` holds; `false` if nothing changed for `idle` (wall time).
    pub fn wait_until(&self, idle: Duration, mut done: impl FnMut(&EmulatorStats) -> bool) -> bool {
        tandem_io::wait::wait_until(&self.shared.state, &self.shared.changed, idle, |state| {
            done(&state.stats)
        })
    }
}

impl HaplyServiceEmulator {
    /// Blocks until `done` holds for the cursor of `device_id`; `false` if nothing changed for
    /// `idle` (wall time) or there is no such device.
    pub fn wait_for_cursor(
        &self,
        device_id: &str,
        idle: Duration,
        mut done: impl FnMut(&EmulatedCursor) -> bool,
    ) -> bool {
        tandem_io::wait::wait_until(&self.shared.state, &self.shared.changed, idle, |state| {
            state
                .cursors
                .iter()
                .find(|(id, _)| id == device_id)
                .is_some_and(|(_, c)| done(c))
        })
    }
}

impl Drop for HaplyServiceEmulator {
    fn drop(&mut self) {
        let _ = self.control.send(Control::Stop);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

struct Server {
    config: HaplyEmulatorConfig,
    shared: Arc<EmuShared>,
    paused: bool,
    raw: VecDeque<String>,
}

/// What ended a connection.
enum Ended {
    Client,
    Stop,
}

impl Server {
    async fn run(
        mut self,
        listener: std::net::TcpListener,
        mut rx: mpsc::UnboundedReceiver<Control>,
    ) {
        let Ok(listener) = tokio::net::TcpListener::from_std(listener) else {
            return;
        };
        loop {
            let accepted = tokio::select! {
                c = rx.recv() => match c {
                    None | Some(Control::Stop) => return,
                    Some(c) => { self.control_idle(c); continue; }
                },
                a = listener.accept() => a,
            };
            let Ok((stream, _peer)) = accepted else {
                continue;
            };
            let Ok(ws) = tokio_tungstenite::accept_async(stream).await else {
                continue;
            };
            let session = self.shared.update(|s| {
                s.stats.connections += 1;
                s.stats.connected = true;
                s.stats.connections
            });
            let ended = self.serve(ws, session, &mut rx).await;
            self.shared.update(|s| s.stats.connected = false);
            if matches!(ended, Ended::Stop) {
                return;
            }
        }
    }

    fn control_idle(&mut self, c: Control) {
        match c {
            Control::Pause(ack) => {
                self.paused = true;
                let _ = ack.send(self.shared.state.lock().stats.frames_sent);
            }
            Control::Resume => self.paused = false,
            Control::Raw(text) => self.raw.push_back(text),
            Control::Drop | Control::Stop => {}
        }
    }

    async fn serve(
        &mut self,
        mut ws: tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>,
        session: u64,
        rx: &mut mpsc::UnboundedReceiver<Control>,
    ) -> Ended {
        let inventory = self.frame(Some(session), true);
        if self.send(&mut ws, inventory).await.is_err() {
            return Ended::Client;
        }
        let mut tick =
            crate::ticks::FrameTicks::new(Duration::from_secs_f64(1.0 / self.config.rate_hz));
        let mut owed: u64 = 0;
        loop {
            tokio::select! {
                c = rx.recv() => match c {
                    None | Some(Control::Stop) => return Ended::Stop,
                    Some(Control::Drop) => return Ended::Client,
                    Some(c) => self.control_idle(c),
                },
                m = ws.next() => match m {
                    Some(Ok(Message::Text(text))) => {
                        owed += 1;
                        self.on_message(text.as_str());
                    }
                    Some(Ok(Message::Binary(_))) => {
                        owed += 1;
                        self.shared.update(|s| {
                            s.stats.messages_received += 1;
                            s.stats.malformed_received += 1;
                        });
                    }
                    Some(Ok(_)) => {}
                    Some(Err(_)) | None => return Ended::Client,
                },
                _ = tick.tick(), if owed > 0 && !self.paused => {
                    owed -= 1;
                    self.step();
                    let text = match self.raw.pop_front() {
                        Some(raw) => raw,
                        None => self.frame(None, false),
                    };
                    if self.send(&mut ws, text).await.is_err() {
                        return Ended::Client;
                    }
                }
            }
        }
    }

    async fn send(
        &self,
        ws: &mut tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>,
        text: String,
    ) -> Result<(), ()> {
        ws.send(Message::text(text)).await.map_err(|_| ())?;
        self.shared.update(|s| s.stats.frames_sent += 1);
        Ok(())
    }

    fn on_message(&self, text: &str) {
        let parsed = messages::parse_client_message(text);
        let max_force = self.config.max_force;
        self.shared.update(|s| {
            s.stats.messages_received += 1;
            let Ok(message) = parsed else {
                s.stats.malformed_received += 1;
                return;
            };
            if message.session.is_some() {
                s.stats.session_messages += 1;
            }
            for command in &message.inverse3 {
                let Some(force) = command.commands.set_cursor_force else {
                    continue;
                };
                let index = s
                    .cursors
                    .iter()
                    .position(|(id, _)| *id == command.device_id);
                let Some(i) = index else {
                    s.stats.unknown_device += 1;
                    continue;
                };
                if !finite(force.vector) {
                    s.stats.malformed_received += 1;
                    s.stats.forces_refused += 1;
                    continue;
                }
                let (vector, clamped) = clamp(force.vector, max_force);
                if clamped {
                    s.stats.forces_clamped += 1;
                }
                if let Some(pending) = s.pending.get_mut(i) {
                    *pending = vector;
                    s.stats.forces_applied += 1;
                }
                if let Some((_, cursor)) = s.cursors.get_mut(i) {
                    cursor.commanded = vector;
                }
            }
        });
    }

    /// One tick of simulated time: semi-implicit Euler of `m a = F - b v`; the force is
    /// per-tick and cleared afterwards.
    fn step(&self) {
        let dt = 1.0 / self.config.rate_hz;
        let (m, b) = (self.config.mass_kg, self.config.damping);
        self.shared.update(|s| {
            let EmuState {
                cursors, pending, ..
            } = s;
            for ((_, c), f) in cursors.iter_mut().zip(pending.iter_mut()) {
                c.force = core::mem::take(f);
                let accel = |f: f64, v: f64| (f - b * v) / m;
                c.velocity.x += accel(c.force.x, c.velocity.x) * dt;
                c.velocity.y += accel(c.force.y, c.velocity.y) * dt;
                c.velocity.z += accel(c.force.z, c.velocity.z) * dt;
                c.position.x += c.velocity.x * dt;
                c.position.y += c.velocity.y * dt;
                c.position.z += c.velocity.z * dt;
            }
        });
    }

    /// A state frame (with `config` and `status` when `inventory`), as JSON text.
    fn frame(&self, session_id: Option<u64>, inventory: bool) -> String {
        let state = self.shared.state.lock();
        let frame = ServiceFrame {
            session_id,
            inverse3: state
                .cursors
                .iter()
                .map(|(id, c)| Inverse3Entry {
                    device_id: id.clone(),
                    config: inventory.then(|| Inverse3Config {
                        device_type: Some("inverse3".to_string()),
                        handedness: Some("right".to_string()),
                        port: Some("emulated".to_string()),
                        basis: Some(Basis {
                            permutation: "XYZ".to_string(),
                        }),
                    }),
                    state: Some(Inverse3State {
                        cursor_position: Some(c.position),
                        cursor_velocity: Some(c.velocity),
                        current_cursor_force: Some(c.force),
                        control_mode: Some("cursor_force".to_string()),
                        ..Inverse3State::default()
                    }),
                    status: inventory.then_some(Inverse3Status {
                        calibrated: Some(true),
                        in_use: Some(false),
                        power_supply: Some(true),
                        ready: Some(true),
                        started: Some(true),
                    }),
                })
                .collect(),
        };
        drop(state);
        // These types always serialise (string keys, finite numbers checked on input).
        messages::to_json(&frame).unwrap_or_default()
    }
}

fn finite(v: Vec3) -> bool {
    v.x.is_finite() && v.y.is_finite() && v.z.is_finite()
}

/// `v` scaled down to at most `max` long, direction kept; whether it was. A 1e308 N command
/// would otherwise overflow the cursor's state to infinity and every later frame with it.
fn clamp(v: Vec3, max: f64) -> (Vec3, bool) {
    // Scaled by the largest component first, so that squaring cannot overflow.
    let m = v.x.abs().max(v.y.abs()).max(v.z.abs());
    if m == 0.0 {
        return (v, false);
    }
    let (x, y, z) = (v.x / m, v.y / m, v.z / m);
    let unit_norm = (x * x + y * y + z * z).sqrt();
    if unit_norm <= max / m {
        (v, false)
    } else {
        let k = max / unit_norm;
        (Vec3::new(x * k, y * k, z * k), true)
    }
}

/// An error of [`HaplyServiceEmulator`].
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EmulatorError {
    /// The emulator's configuration is unusable.
    #[error("invalid emulator configuration: {0}")]
    Config(#[from] InvalidConfig),
    /// Binding 127.0.0.1:0 or starting the thread failed.
    #[error("cannot start the Inverse Service emulator")]
    Io(#[from] std::io::Error),
}

impl tandem_hal::Error for EmulatorError {
    fn kind(&self) -> ErrorKind {
        match self {
            EmulatorError::Config(_) => ErrorKind::Rejected,
            EmulatorError::Io(_) => ErrorKind::Disconnected,
        }
    }
}
