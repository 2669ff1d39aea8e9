//! Absolute-deadline ticks on tokio's clock for the WebSocket emulators' periodic output.

use core::time::Duration;

/// The ticks of an emulator's periodic output (Haply state frames, `docs/protocols/haptics.md`
/// §1.3; rosbridge poses with `auto_publish`, §2.3): a grid of absolute
/// deadlines `start + k * period` on tokio's clock, the first at once. A tick taken late (no
/// client message was owed, or the thread stalled) fires at once, and the next is the grid's
/// next deadline after it: periods missed whole are skipped, never made up in a burst, and the
/// grid never moves. tokio's own `Interval` does not do this: it makes up ticks missed by
/// less than 5 ms (a burst of up to five frames at 1 kHz) and restarts late ones from the
/// present with `Delay`. The timer wheel under `sleep_until` has a resolution of 1 ms, so a
/// frame may leave up to that long after its deadline; the rate is exact all the same.
#[derive(Debug)]
pub(crate) struct FrameTicks {
    next: tokio::time::Instant,
    period: Duration,
}

impl FrameTicks {
    pub(crate) fn new(period: Duration) -> Self {
        FrameTicks {
            next: tokio::time::Instant::now(),
            period: period.max(Duration::from_nanos(1)),
        }
    }

    /// Waits for the next deadline and returns it. Cancel-safe: the grid moves only once
    /// the deadline has come.
    pub(crate) async fn tick(&mut self) -> tokio::time::Instant {
        tokio::time::sleep_until(self.next).await;
        let due = self.next;
        let now = tokio::time::Instant::now();
        let period_ns = self.period.as_nanos().max(1);
        let missed = (now.saturating_duration_since(due).as_nanos() / period_ns) + 1;
        let step = u32::try_from(missed).unwrap_or(u32::MAX);
        self.next = due + self.period.saturating_mul(step);
        due
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::indexing_slicing)]
mod tests {
    use super::*;
    use tokio::time::{Instant, advance};

    const PERIOD: Duration = Duration::from_millis(1);

    /// The period of the grid from `start` that `at` lies in.
    fn slot(start: Instant, at: Instant) -> u128 {
        (at - start).as_nanos() / PERIOD.as_nanos()
    }

    #[tokio::test(start_paused = true)]
    async fn frame_ticks_keep_their_grid_when_frames_go_late() {
        let start = Instant::now();
        let mut tick = FrameTicks::new(PERIOD);
        let mut fired = Vec::new();
        // One second of paused time: each frame takes 0.3 ms to send, and every 100th the
        // thread stalls for 2.5 ms (the periods it covers are skipped, not sent in a burst).
        while Instant::now() - start < Duration::from_secs(1) {
            let due = tick.tick().await;
            assert_eq!(
                (due - start).as_nanos() % PERIOD.as_nanos(),
                0,
                "off the grid"
            );
            fired.push((slot(start, due), slot(start, Instant::now())));
            let work = if fired.len() % 100 == 0 { 2_500 } else { 300 };
            advance(Duration::from_micros(work)).await;
        }
        // Never two frames in one period, never a frame for a period already past.
        assert!(
            fired.windows(2).all(|w| w[1].1 > w[0].1),
            "a burst: {fired:?}"
        );
        // Deadlines 0 to 1000 ms: each stall (10 of them) covers two or three (the wheel wakes
        // up to 1 ms late), sent as one; every other deadline has its frame.
        assert!(
            (1001 - 20..=1001 - 10).contains(&fired.len()),
            "{}",
            fired.len()
        );
        // No drift: the last frame is the grid's 1000th period.
        assert_eq!(fired.last().unwrap().0, 1000);
    }

    #[tokio::test(start_paused = true)]
    async fn a_tick_owed_nothing_for_a_while_fires_once_then_resumes_the_grid() {
        let start = Instant::now();
        let mut tick = FrameTicks::new(PERIOD);
        assert_eq!(tick.tick().await, start);
        // No client message for 10.4 ms, so no tick was taken: the next frame goes at once,
        // the one after at the grid's 11 ms.
        advance(Duration::from_micros(10_400)).await;
        assert_eq!(tick.tick().await, start + PERIOD);
        assert_eq!(Instant::now() - start, Duration::from_micros(10_400));
        assert_eq!(tick.tick().await, start + 11 * PERIOD);
        assert_eq!(slot(start, Instant::now()), 11);
    }
}
