//! The in-process front-end of the emulator (`docs/protocols/ethercat.md` §3.7 (1)): a thread takes the
//! frames ethercrab wants to send from its `PduTx`, runs them through an [`EmulatedChain`] at
//! the injected clock's time and hands the replies to its `PduRx`. No socket, no root.
//!
//! The thread parks between bursts; ethercrab's TX waker unparks it (park/unpark keep a token,
//! so a wake between the last empty poll and the park is not lost). It ends when ethercrab
//! asks the sender to exit (`PduTx::should_exit`, after `MainDevice::release_all`) or when
//! the link is stopped or dropped.

use std::io;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Wake, Waker};
use std::thread::{self, JoinHandle, Thread};

use ethercrab::{PduRx, PduTx};
use parking_lot::Mutex;
use tandem_hal::Clock;

use super::chain::EmulatedChain;

/// The largest Ethernet frame the pump copies, bytes (jumbo frames are cut and then fail to
/// parse, which the chain counts as malformed).
const FRAME_BUF: usize = 9216;

struct Unparker(Thread);

impl Wake for Unparker {
    fn wake(self: Arc<Self>) {
        self.0.unpark();
    }

    fn wake_by_ref(self: &Arc<Self>) {
        self.0.unpark();
    }
}

/// The in-process front-end: a thread that takes frames from ethercrab's PduTx, runs them
/// through the chain, hands the replies to PduRx (`docs/protocols/ethercat.md` §3.7 (1)). Dropping it
/// stops and joins the thread.
#[derive(Debug)]
pub struct InProcessLink {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl InProcessLink {
    /// Starts the pump thread ("ecsim-pump"). `clock` gives the `now` of every frame.
    ///
    /// # Errors
    /// The thread could not be spawned.
    pub fn spawn<C: Clock + 'static>(
        tx: PduTx<'static>,
        rx: PduRx<'static>,
        chain: Arc<Mutex<EmulatedChain>>,
        clock: C,
    ) -> io::Result<InProcessLink> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = thread::Builder::new()
            .name("ecsim-pump".to_owned())
            .spawn(move || pump(tx, rx, &chain, &clock, &flag))?;
        Ok(InProcessLink {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            // A panic in the pump has already been reported on its thread.
            let _ = t.join();
        }
    }
}

impl Drop for InProcessLink {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn pump<C: Clock>(
    mut tx: PduTx<'static>,
    mut rx: PduRx<'static>,
    chain: &Mutex<EmulatedChain>,
    clock: &C,
    stop: &AtomicBool,
) {
    let waker = Waker::from(Arc::new(Unparker(thread::current())));
    let mut buf = vec![0u8; FRAME_BUF];
    loop {
        if stop.load(Ordering::Acquire) || tx.should_exit() {
            break;
        }
        tx.replace_waker(&waker);
        while let Some(frame) = tx.next_sendable_frame() {
            let mut reply = None;
            let sent = frame.send_blocking(|bytes| {
                let n = bytes.len().min(buf.len());
                if let (Some(dst), Some(src)) = (buf.get_mut(..n), bytes.get(..n)) {
                    dst.copy_from_slice(src);
                    if chain.lock().process(dst, clock.now()) {
                        reply = Some(n);
                    }
                }
                Ok(bytes.len())
            });
            // The frame must be marked sent before its reply is taken.
            if let (Ok(_), Some(n)) = (sent, reply)
                && let Some(frame) = buf.get(..n)
            {
                // A reply ethercrab no longer waits for (timed out) is dropped by it.
                let _ = rx.receive_frame(frame);
            }
        }
        if stop.load(Ordering::Acquire) {
            break;
        }
        thread::park();
    }
}
