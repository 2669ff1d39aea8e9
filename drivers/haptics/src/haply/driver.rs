//! [`Haply`]: an Inverse3 through the Inverse Service's WebSocket, as a `HapticDevice`.

use core::time::Duration;
use std::sync::Arc;
use std::thread::JoinHandle;

use futures_util::{SinkExt, StreamExt};
use parking_lot::{Condvar, Mutex};
use tandem_hal::haptic::check_force;
use tandem_hal::{
    Buttons, Clock, ErrorType, HapticDevice, HapticInfo, HapticSample, Isometry3, MonoTime,
    Translation3, UnitQuaternion, Vector3,
};
use tokio::sync::Notify;
use tokio_tungstenite::tungstenite::Message;

use super::config::{AxisMap, HaplyConfig};
use super::error::{HaplyError, LinkEnd};
use super::messages::{self, ClientMessage, FrameError, ServiceFrame, Vec3};

/// Counters of the link, cumulative over reconnections.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HaplyStats {
    /// WebSocket connections opened.
    pub connections: u64,
    /// Messages received from the service (text or binary, valid or not).
    pub frames_received: u64,
    /// Frames that carried a state for the selected device.
    pub state_frames: u64,
    /// Text frames that were not JSON or had a field of the wrong type (dropped).
    pub malformed: u64,
    /// Frames that were JSON but not state frames, and binary frames (dropped).
    pub unknown: u64,
    /// State frames without the selected device or its cursor position (dropped).
    pub missing_device: u64,
    /// `set_cursor_force` messages sent.
    pub commands_sent: u64,
    /// Times `command_timeout` passed on the injected clock without a `set_force`; the force
    /// sent is zero from then until the next `set_force`.
    pub force_timeouts: u64,
    /// Whether the force is held at zero now for want of a fresh `set_force`.
    pub force_expired: bool,
    /// The stamp of the newest state, on the injected clock.
    pub latest_stamp: Option<MonoTime>,
    /// Whether the WebSocket is open now.
    pub link_up: bool,
}

#[derive(Debug)]
struct LinkState {
    stats: HaplyStats,
    latest: Option<HapticSample>,
    /// The force to send each tick, N, service frame.
    force_device: Vec3,
    /// When `set_force` last stored a force, on the injected clock.
    force_set_at: Option<MonoTime>,
    ended: Option<LinkEnd>,
}

#[derive(Debug)]
struct Shared {
    state: Mutex<LinkState>,
    changed: Condvar,
}

impl Shared {
    fn update<R>(&self, f: impl FnOnce(&mut LinkState) -> R) -> R {
        let r = f(&mut self.state.lock());
        self.changed.notify_all();
        r
    }
}

/// A cloneable view of a [`Haply`] link's counters (see [`Haply::monitor`]).
#[derive(Clone, Debug)]
pub struct HaplyMonitor {
    shared: Arc<Shared>,
}

impl HaplyMonitor {
    /// The link's counters.
    pub fn stats(&self) -> HaplyStats {
        self.shared.state.lock().stats
    }

    /// Blocks until `done(stats)` holds; returns `false` if nothing changed for `idle`
    /// (wall time). For tests and tools, never for the control cycle.
    pub fn wait_until(&self, idle: Duration, mut done: impl FnMut(&HaplyStats) -> bool) -> bool {
        tandem_io::wait::wait_until(&self.shared.state, &self.shared.changed, idle, |state| {
            done(&state.stats)
        })
    }

    /// Blocks until a state stamped at or after `t` (injected clock) arrived, or the link
    /// ended; see [`wait_until`](HaplyMonitor::wait_until).
    pub fn wait_for_state_at(&self, t: MonoTime, idle: Duration) -> bool {
        self.wait_until(idle, |s| {
            s.latest_stamp.is_some_and(|l| l >= t) || !s.link_up
        })
    }
}

/// What `connect` learnt from the inventory frame.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Inventory {
    device_id: String,
    devices: Vec<String>,
    session_id: Option<u64>,
}

/// Converts service-frame measurements into `mo` (`docs/controller.md` §1).
#[derive(Clone, Copy, Debug)]
struct Converter {
    axes: AxisMap,
    origin: Vector3<f64>,
}

impl Converter {
    fn sample(&self, stamp: MonoTime, position: Vec3, velocity: Vec3) -> HapticSample {
        let p = Vector3::new(position.x, position.y, position.z) - self.origin;
        let v = Vector3::new(velocity.x, velocity.y, velocity.z);
        HapticSample {
            stamp,
            // The Inverse3 alone senses no handle orientation (a VerseGrip would): identity.
            pose: Isometry3::from_parts(
                Translation3::from(self.axes.to_mo(p)),
                UnitQuaternion::identity(),
            ),
            velocity: self.axes.to_mo(v),
            angular_velocity: Vector3::zeros(),
            buttons: Buttons::NONE,
        }
    }
}

/// A Haply Inverse3 driven through the Inverse Service's simulation WebSocket
/// (`docs/protocols/haptics.md` §1.3).
///
/// A dedicated thread runs a current-thread tokio runtime that owns the socket. Each frame
/// from the service is stamped on the injected clock, converted into `mo` and stored; the
/// thread answers every frame with `set_cursor_force` carrying the newest force, which is
/// what keeps the service ticking ("one state update per message", `docs/protocols/haptics.md` §1.3).
/// [`sample`](HapticDevice::sample) and [`set_force`](HapticDevice::set_force) only touch
/// that shared memory: they never block on I/O and do not allocate.
///
/// Disconnection: a closed or failed socket gives `Disconnected` from the next `sample()`;
/// no state for `disconnect_after` on the injected clock gives `Disconnected`, and for
/// `stale_after` `Timeout`. The driver does not reconnect by itself (the supervisor holds
/// the system on `Disconnected`); call [`reconnect`](Haply::reconnect), which reads a fresh
/// inventory, selects the device again and restarts with a zero force.
pub struct Haply<C: Clock + 'static> {
    config: HaplyConfig,
    clock: Arc<C>,
    converter: Converter,
    shared: Arc<Shared>,
    shutdown: Arc<Notify>,
    thread: Option<JoinHandle<()>>,
    inventory: Inventory,
}

impl<C: Clock + 'static> core::fmt::Debug for Haply<C> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Haply")
            .field("url", &self.config.url)
            .field("device_id", &self.inventory.device_id)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl<C: Clock + 'static> Haply<C> {
    /// Validates `config`, opens the WebSocket, waits for the inventory (at most
    /// `connect_timeout`, wall time), selects the Inverse3 and starts the tick loop with a
    /// zero force.
    ///
    /// # Errors
    /// [`HaplyError::Config`], [`HaplyError::Connect`], [`HaplyError::NoInventory`],
    /// [`HaplyError::DeviceNotFound`] or [`HaplyError::Thread`].
    pub fn connect(config: HaplyConfig, clock: C) -> Result<Self, HaplyError> {
        config.validate()?;
        let converter = Converter {
            axes: config.axis_map()?,
            origin: Vector3::from(config.origin),
        };
        let shared = Arc::new(Shared {
            state: Mutex::new(LinkState {
                stats: HaplyStats::default(),
                latest: None,
                force_device: Vec3::ZERO,
                force_set_at: None,
                ended: None,
            }),
            changed: Condvar::new(),
        });
        let clock = Arc::new(clock);
        let shutdown = Arc::new(Notify::new());
        let (thread, inventory) = spawn_link(&config, converter, &clock, &shared, &shutdown)?;
        Ok(Haply {
            config,
            clock,
            converter,
            shared,
            shutdown,
            thread: Some(thread),
            inventory,
        })
    }

    /// Stops the current link (if any) and connects again as [`connect`](Haply::connect)
    /// does; the force restarts at zero so a stale command never comes back.
    ///
    /// # Errors
    /// As [`connect`](Haply::connect); the driver stays disconnected on error.
    pub fn reconnect(&mut self) -> Result<(), HaplyError> {
        self.stop();
        self.shared.update(|s| {
            s.latest = None;
            s.force_device = Vec3::ZERO;
            s.force_set_at = None;
            s.stats.force_expired = false;
            s.ended = None;
        });
        self.shutdown = Arc::new(Notify::new());
        match spawn_link(
            &self.config,
            self.converter,
            &self.clock,
            &self.shared,
            &self.shutdown,
        ) {
            Ok((thread, inventory)) => {
                self.thread = Some(thread);
                self.inventory = inventory;
                Ok(())
            }
            Err(e) => {
                self.shared.update(|s| s.ended = Some(LinkEnd::Failed));
                Err(e)
            }
        }
    }

    /// The `device_id` of the Inverse3 driven.
    pub fn device_id(&self) -> &str {
        &self.inventory.device_id
    }

    /// The Inverse3 ids of the inventory read at (re)connection, in the service's order.
    pub fn devices(&self) -> &[String] {
        &self.inventory.devices
    }

    /// The service's `session_id` for this connection, if it sent one.
    pub fn session_id(&self) -> Option<u64> {
        self.inventory.session_id
    }

    /// The validated configuration.
    pub fn config(&self) -> &HaplyConfig {
        &self.config
    }

    /// The link's counters.
    pub fn stats(&self) -> HaplyStats {
        self.monitor().stats()
    }

    /// A handle that watches the link from another place (a test harness, a status page)
    /// while the device itself is borrowed by the controller.
    pub fn monitor(&self) -> HaplyMonitor {
        HaplyMonitor {
            shared: Arc::clone(&self.shared),
        }
    }

    /// See [`HaplyMonitor::wait_until`].
    pub fn wait_until(&self, idle: Duration, done: impl FnMut(&HaplyStats) -> bool) -> bool {
        self.monitor().wait_until(idle, done)
    }

    /// See [`HaplyMonitor::wait_for_state_at`].
    pub fn wait_for_state_at(&self, t: MonoTime, idle: Duration) -> bool {
        self.monitor().wait_for_state_at(t, idle)
    }

    fn stop(&mut self) {
        self.shutdown.notify_one();
        if let Some(thread) = self.thread.take() {
            // A panic of the I/O thread has already ended the link; nothing to add here.
            let _ = thread.join();
        }
    }
}

impl<C: Clock + 'static> Drop for Haply<C> {
    fn drop(&mut self) {
        self.stop();
    }
}

impl<C: Clock + 'static> ErrorType for Haply<C> {
    type Error = HaplyError;
}

impl<C: Clock + 'static> HapticDevice for Haply<C> {
    fn sample(&mut self) -> Result<HapticSample, HaplyError> {
        let now = self.clock.now();
        let state = self.shared.state.lock();
        if let Some(end) = state.ended {
            return Err(HaplyError::LinkEnded { end });
        }
        let limit = self.config.disconnect_after();
        let Some(sample) = state.latest else {
            return Err(HaplyError::Silent {
                silent_for: Duration::ZERO,
                limit,
            });
        };
        let age = now.saturating_duration_since(sample.stamp);
        if age > limit {
            return Err(HaplyError::Silent {
                silent_for: age,
                limit,
            });
        }
        let stale = self.config.stale_after();
        if age > stale {
            return Err(HaplyError::Stale { age, limit: stale });
        }
        Ok(sample)
    }

    fn set_force(&mut self, force: Vector3<f64>) -> Result<(), HaplyError> {
        check_force(&force, self.config.max_force)?;
        let f = self.converter.axes.to_device(force);
        let now = self.clock.now();
        let mut state = self.shared.state.lock();
        state.force_device = Vec3::new(f.x, f.y, f.z);
        state.force_set_at = Some(now);
        state.stats.force_expired = false;
        Ok(())
    }

    fn info(&self) -> HapticInfo {
        self.config.info()
    }
}

/// Starts the I/O thread and waits for its inventory report.
fn spawn_link<C: Clock + 'static>(
    config: &HaplyConfig,
    converter: Converter,
    clock: &Arc<C>,
    shared: &Arc<Shared>,
    shutdown: &Arc<Notify>,
) -> Result<(JoinHandle<()>, Inventory), HaplyError> {
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
    let link = Link {
        config: config.clone(),
        converter,
        clock: Arc::clone(clock),
        shared: Arc::clone(shared),
        shutdown: Arc::clone(shutdown),
    };
    let thread = std::thread::Builder::new()
        .name("haply-ws".into())
        .spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build();
            match runtime {
                Ok(rt) => rt.block_on(link.run(ready_tx)),
                Err(e) => {
                    let _ = ready_tx.send(Err(HaplyError::Thread(e)));
                }
            }
        })
        .map_err(HaplyError::Thread)?;
    // The thread always reports: its connect phase is bounded by connect_timeout.
    let report = ready_rx.recv().unwrap_or_else(|_| {
        Err(HaplyError::LinkEnded {
            end: LinkEnd::Failed,
        })
    });
    match report {
        Ok(inventory) => Ok((thread, inventory)),
        Err(e) => {
            let _ = thread.join();
            Err(e)
        }
    }
}

/// How long the goodbye (a zero force, the close) may take when the driver stops, wall time:
/// a service that stopped reading cannot hold the drop up.
const GOODBYE_TIMEOUT: Duration = Duration::from_millis(500);

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Leaves the service a zero force (it renders the newest command until told otherwise),
/// then closes with the handshake: reading until the service's close, since closing a socket
/// with unread frames makes the kernel reset the connection and drop the zero force before
/// the service has read it.
async fn goodbye(ws: &mut Ws, device_id: &str) {
    let zero = ClientMessage::cursor_force(device_id, Vec3::ZERO, None);
    if let Ok(text) = messages::to_json(&zero)
        && ws.send(Message::text(text)).await.is_err()
    {
        return;
    }
    let _ = ws.close(None).await;
    while let Some(Ok(_)) = ws.next().await {}
}

/// The I/O side: owns the socket on the runtime thread.
struct Link<C: Clock> {
    config: HaplyConfig,
    converter: Converter,
    clock: Arc<C>,
    shared: Arc<Shared>,
    shutdown: Arc<Notify>,
}

type Ready = std::sync::mpsc::SyncSender<Result<Inventory, HaplyError>>;

impl<C: Clock> Link<C> {
    async fn run(self, ready: Ready) {
        let opened = tokio::select! {
            _ = self.shutdown.notified() => None,
            r = tokio::time::timeout(self.config.connect_timeout(), self.open()) => Some(r),
        };
        let (mut ws, frame) = match opened {
            None => {
                let _ = ready.send(Err(HaplyError::LinkEnded {
                    end: LinkEnd::Stopped,
                }));
                return;
            }
            Some(Err(_elapsed)) => {
                let _ = ready.send(Err(HaplyError::NoInventory {
                    url: self.config.url.clone(),
                    waited: self.config.connect_timeout(),
                }));
                return;
            }
            Some(Ok(Err(e))) => {
                let _ = ready.send(Err(e));
                return;
            }
            Some(Ok(Ok(opened))) => opened,
        };
        let inventory = match self.select(&frame) {
            Ok(inventory) => inventory,
            Err(e) => {
                let _ = ws.close(None).await;
                let _ = ready.send(Err(e));
                return;
            }
        };
        let device_id = inventory.device_id.clone();
        self.store_state(&frame, &device_id);
        self.shared.update(|s| s.stats.link_up = true);
        if ready.send(Ok(inventory)).is_err() {
            return;
        }
        // The first reply carries the one-shot session profile (`docs/protocols/haptics.md` §1.3); every
        // later frame, valid or not, gets the newest force so the service keeps ticking.
        let first = self.reply(&mut ws, &device_id, Some(&self.config.profile_name));
        let end = match first.await {
            Err(end) => end,
            Ok(()) => loop {
                let message = tokio::select! {
                    _ = self.shutdown.notified() => {
                        let _ = tokio::time::timeout(GOODBYE_TIMEOUT, goodbye(&mut ws, &device_id)).await;
                        break LinkEnd::Stopped;
                    }
                    m = ws.next() => m,
                };
                match message {
                    Some(Ok(Message::Text(text))) => self.on_text(text.as_str(), &device_id),
                    Some(Ok(Message::Binary(_))) => self.shared.update(|s| {
                        s.stats.frames_received += 1;
                        s.stats.unknown += 1;
                    }),
                    // tungstenite answers pings itself; they are not ticks.
                    Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => continue,
                    Some(Ok(Message::Close(_))) | None => break LinkEnd::Closed,
                    Some(Err(_)) => break LinkEnd::Failed,
                }
                if let Err(end) = self.reply(&mut ws, &device_id, None).await {
                    break end;
                }
            },
        };
        self.shared.update(|s| {
            s.stats.link_up = false;
            s.ended = Some(end);
        });
    }

    /// Opens the socket and waits for the first state frame (the inventory).
    async fn open(&self) -> Result<(Ws, ServiceFrame), HaplyError> {
        let (mut ws, _response) = tokio_tungstenite::connect_async(self.config.url.as_str())
            .await
            .map_err(|e| HaplyError::Connect {
                url: self.config.url.clone(),
                source: Box::new(e),
            })?;
        self.shared.update(|s| s.stats.connections += 1);
        loop {
            match ws.next().await {
                Some(Ok(Message::Text(text))) => {
                    match messages::parse_service_frame(text.as_str()) {
                        Ok(frame) => {
                            self.shared.update(|s| s.stats.frames_received += 1);
                            return Ok((ws, frame));
                        }
                        Err(e) => self.count_bad(&e),
                    }
                }
                Some(Ok(Message::Binary(_))) => self.shared.update(|s| {
                    s.stats.frames_received += 1;
                    s.stats.unknown += 1;
                }),
                Some(Ok(_)) => {}
                Some(Err(e)) => {
                    return Err(HaplyError::Connect {
                        url: self.config.url.clone(),
                        source: Box::new(e),
                    });
                }
                None => {
                    return Err(HaplyError::LinkEnded {
                        end: LinkEnd::Closed,
                    });
                }
            }
        }
    }

    /// Picks the configured Inverse3 from the inventory.
    fn select(&self, frame: &ServiceFrame) -> Result<Inventory, HaplyError> {
        let devices: Vec<String> = frame.inverse3.iter().map(|d| d.device_id.clone()).collect();
        let chosen = match (&self.config.device_id, self.config.device_index) {
            (Some(id), _) => devices.iter().find(|d| d.eq_ignore_ascii_case(id)),
            (None, Some(index)) => devices.get(index),
            (None, None) => devices.first(),
        };
        match chosen {
            Some(id) => Ok(Inventory {
                device_id: id.clone(),
                devices: devices.clone(),
                session_id: frame.session_id,
            }),
            None => Err(HaplyError::DeviceNotFound {
                wanted: match (&self.config.device_id, self.config.device_index) {
                    (Some(id), _) => format!("id {id}"),
                    (None, Some(index)) => format!("index {index}"),
                    (None, None) => "(any)".to_string(),
                },
                available: devices,
            }),
        }
    }

    fn count_bad(&self, e: &FrameError) {
        self.shared.update(|s| {
            s.stats.frames_received += 1;
            match e {
                FrameError::Malformed(_) => s.stats.malformed += 1,
                FrameError::Unknown => s.stats.unknown += 1,
            }
        });
    }

    fn on_text(&self, text: &str, device_id: &str) {
        match messages::parse_service_frame(text) {
            Ok(frame) => {
                self.shared.update(|s| s.stats.frames_received += 1);
                self.store_state(&frame, device_id);
            }
            Err(e) => self.count_bad(&e),
        }
    }

    /// Stamps and stores the selected device's state, converted into `mo`.
    fn store_state(&self, frame: &ServiceFrame, device_id: &str) {
        let stamp = self.clock.now();
        let state = frame.device(device_id).and_then(|d| d.state.as_ref());
        let position = state.and_then(|s| s.cursor_position);
        self.shared.update(|s| match position {
            Some(position) => {
                // A frame without a velocity keeps the cursor still rather than dropping it.
                let velocity = state
                    .and_then(|st| st.cursor_velocity)
                    .unwrap_or(Vec3::ZERO);
                s.latest = Some(self.converter.sample(stamp, position, velocity));
                s.stats.latest_stamp = Some(stamp);
                s.stats.state_frames += 1;
            }
            None => s.stats.missing_device += 1,
        });
    }

    /// The force to send now: the newest one while `set_force` keeps renewing it within
    /// `command_timeout` on the injected clock, else zero (`docs/protocols/haptics.md` §4.6,
    /// "Force freshness"). The check runs here, on the I/O thread, so a stalled controller
    /// thread cannot keep a force on the handle.
    fn fresh_force(&self) -> Vec3 {
        let now = self.clock.now();
        let timeout = self.config.command_timeout();
        let mut state = self.shared.state.lock();
        let stale = state
            .force_set_at
            .is_some_and(|t| now.saturating_duration_since(t) > timeout);
        if stale && !state.stats.force_expired {
            state.force_device = Vec3::ZERO;
            state.stats.force_timeouts += 1;
            state.stats.force_expired = true;
        }
        state.force_device
    }

    /// Sends `set_cursor_force` with the newest force: one reply per frame is the tick.
    async fn reply(
        &self,
        ws: &mut Ws,
        device_id: &str,
        profile: Option<&str>,
    ) -> Result<(), LinkEnd> {
        let force = self.fresh_force();
        let message = ClientMessage::cursor_force(device_id, force, profile);
        let text = messages::to_json(&message).map_err(|_| LinkEnd::Failed)?;
        ws.send(Message::text(text))
            .await
            .map_err(|_| LinkEnd::Failed)?;
        self.shared.update(|s| s.stats.commands_sent += 1);
        Ok(())
    }
}
