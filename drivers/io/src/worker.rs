//! A driver's own thread and the handle that owns it ([`Worker`]): the state the thread
//! shares with the handle, the stop request, and the join on drop.
//!
//! Every driver's `spawn()` is one of these: the I/O thread runs a body that loops until
//! asked to stop, the handle reads and writes the shared state (a `Mutex<Session>` and a
//! clock, typically) and is the HAL device.

use std::io;
use std::sync::Arc;
use std::thread::JoinHandle;

use crate::periodic::StopSignal;

/// A named thread running a body over a shared state `S`, until the body returns or is asked
/// to stop.
///
/// The body gets the shared state and the [`StopSignal`]. It must look at the signal at
/// least once per wait, so that a stop takes effect within one wait:
///
/// - a paced loop sleeps on it ([`StopSignal::sleep`]), which a stop wakes at once;
/// - a loop that blocks on a socket or a port checks [`StopSignal::is_stopped`] between
///   receives and bounds each receive with a timeout: a stop does not wake it, so stopping
///   waits out at most one timeout.
///
/// [`stop`](Worker::stop) (and dropping the worker) asks for the stop and joins the thread.
/// A body that panics ends the thread like one that returns: the join reports it through
/// [`panicked`](Worker::panicked), never by panicking in turn.
pub struct Worker<S> {
    shared: Arc<S>,
    stop: Arc<StopSignal>,
    thread: Option<JoinHandle<()>>,
    panicked: bool,
}

impl<S> Worker<S> {
    /// Starts the thread `name`, running `body` on `shared`. The thread first applies the
    /// real-time policy installed by [`set_io_thread_policy`](crate::realtime::set_io_thread_policy)
    /// (`io_priority`, `io_cpus`), if any, recording what is refused for
    /// [`take_io_warnings`](crate::realtime::take_io_warnings). That step allocates nothing,
    /// and nothing runs after it but the body.
    ///
    /// # Errors
    /// The operating system's error when the thread cannot be started.
    pub fn spawn<F>(name: &str, shared: Arc<S>, body: F) -> io::Result<Self>
    where
        S: Send + Sync + 'static,
        F: FnOnce(&S, &StopSignal) + Send + 'static,
    {
        let stop = Arc::new(StopSignal::new());
        let thread = {
            let shared = Arc::clone(&shared);
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name(name.to_string())
                .spawn(move || {
                    crate::realtime::apply_io_policy();
                    body(&shared, &stop)
                })?
        };
        Ok(Worker {
            shared,
            stop,
            thread: Some(thread),
            panicked: false,
        })
    }

    /// The state shared with the thread.
    pub fn shared(&self) -> &S {
        &self.shared
    }

    /// Asks the thread to stop without waiting for it; [`stop`](Worker::stop) then joins.
    pub fn request_stop(&self) {
        self.stop.stop();
    }

    /// Whether the thread has ended: stopped and joined, or its body returned or panicked by
    /// itself.
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Whether the body panicked; known once the thread is joined, `false` before.
    pub fn panicked(&self) -> bool {
        self.panicked
    }

    /// Asks the thread to stop and waits for it to end. Calling it again does nothing.
    pub fn stop(&mut self) {
        self.stop.stop();
        if let Some(thread) = self.thread.take() {
            self.panicked = thread.join().is_err();
        }
    }

    /// Stops the thread and gives the shared state back: the only reference to it unless
    /// the caller kept a clone.
    pub fn into_shared(mut self) -> Arc<S> {
        self.stop();
        Arc::clone(&self.shared)
    }
}

impl<S> Drop for Worker<S> {
    fn drop(&mut self) {
        self.stop();
    }
}

impl<S: core::fmt::Debug> core::fmt::Debug for Worker<S> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let name = self
            .thread
            .as_ref()
            .and_then(|thread| thread.thread().name());
        f.debug_struct("Worker")
            .field("thread", &name)
            .field("shared", &self.shared)
            .field("stop_requested", &self.stop.is_stopped())
            .field("finished", &self.is_finished())
            .field("panicked", &self.panicked)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use core::time::Duration;
    use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
    use std::sync::mpsc;

    /// Long enough that a body still asleep when the test ends means a lost wake-up.
    const FOREVER: Duration = Duration::from_secs(3600);

    #[derive(Debug, Default)]
    struct Counter {
        rounds: AtomicU32,
        ended: AtomicBool,
    }

    #[test]
    fn the_body_sees_the_stop_and_shares_the_state() {
        let (started_tx, started) = mpsc::channel();
        let mut worker = Worker::spawn(
            "worker-test",
            Arc::new(Counter::default()),
            move |shared: &Counter, stop: &StopSignal| {
                shared.rounds.fetch_add(1, Ordering::SeqCst);
                let _ = started_tx.send(());
                while !stop.sleep(FOREVER) {}
                shared.ended.store(true, Ordering::SeqCst);
            },
        )
        .unwrap();
        started.recv().unwrap();
        assert_eq!(worker.shared().rounds.load(Ordering::SeqCst), 1);
        assert!(!worker.is_finished());
        worker.stop();
        assert!(worker.shared().ended.load(Ordering::SeqCst));
        assert!(worker.is_finished());
        assert!(!worker.panicked());
        // Idempotent.
        worker.stop();
        assert!(worker.is_finished());
    }

    #[test]
    fn a_socket_style_loop_sees_the_stop_between_waits() {
        let (rounds_tx, rounds) = mpsc::sync_channel(0);
        let mut worker = Worker::spawn(
            "worker-test",
            Arc::new(()),
            move |(): &(), stop: &StopSignal| {
                while !stop.is_stopped() {
                    // Stands for a bounded receive: the test releases each one.
                    let _ = rounds_tx.send(());
                }
            },
        )
        .unwrap();
        rounds.recv().unwrap();
        worker.request_stop();
        // The channel closes only when the body returns, and it returns only on the stop.
        while rounds.recv().is_ok() {}
        worker.stop();
        assert!(worker.is_finished());
        assert!(!worker.panicked());
    }

    #[test]
    fn dropping_the_worker_stops_and_joins_it() {
        let shared = Arc::new(Counter::default());
        let worker = Worker::spawn(
            "worker-test",
            Arc::clone(&shared),
            |shared: &Counter, stop: &StopSignal| {
                while !stop.sleep(FOREVER) {}
                shared.ended.store(true, Ordering::SeqCst);
            },
        )
        .unwrap();
        drop(worker);
        assert!(shared.ended.load(Ordering::SeqCst));
        // The thread's clone is gone with the thread.
        assert_eq!(Arc::strong_count(&shared), 1);
    }

    #[test]
    fn a_body_that_returns_early_is_reported_finished() {
        let (go_tx, go) = mpsc::channel::<()>();
        let mut worker = Worker::spawn(
            "worker-test",
            Arc::new(()),
            move |(): &(), _stop: &StopSignal| {
                let _ = go.recv();
            },
        )
        .unwrap();
        assert!(!worker.is_finished());
        go_tx.send(()).unwrap();
        // No stop was asked for: only the body's own end can make this loop terminate.
        while !worker.is_finished() {
            std::thread::yield_now();
        }
        worker.stop();
        assert!(worker.is_finished());
        assert!(!worker.panicked());
    }

    #[test]
    fn a_panicking_body_does_not_make_the_drop_panic() {
        let (go_tx, go) = mpsc::channel::<()>();
        let mut worker = Worker::spawn(
            "worker-test",
            Arc::new(()),
            move |(): &(), _stop: &StopSignal| {
                let _ = go.recv();
                panic!("the body fails");
            },
        )
        .unwrap();
        go_tx.send(()).unwrap();
        while !worker.is_finished() {
            std::thread::yield_now();
        }
        worker.stop();
        assert!(worker.panicked());
        drop(worker);

        let dropped = Worker::spawn("worker-test", Arc::new(()), |(): &(), _: &StopSignal| {
            panic!("the body fails");
        })
        .unwrap();
        drop(dropped);
    }

    #[test]
    fn into_shared_gives_the_state_back_once_stopped() {
        let worker = Worker::spawn(
            "worker-test",
            Arc::new(Counter::default()),
            |shared: &Counter, stop: &StopSignal| {
                while !stop.sleep(FOREVER) {}
                shared.rounds.fetch_add(1, Ordering::SeqCst);
            },
        )
        .unwrap();
        let shared = Arc::into_inner(worker.into_shared()).unwrap();
        assert_eq!(shared.rounds.load(Ordering::SeqCst), 1);
    }
}
