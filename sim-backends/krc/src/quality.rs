//! The statistics window and the quality rating (this project's model, see
//! [`QualityModel`]).

use core::time::Duration;

use tandem_fri::codec::{FriQuality, IntfStatistics};
use tandem_hal::MonoTime;

use super::config::QualityModel;

/// Relative slack on the latency thresholds, so that a latency of exactly one cycle (the
/// lockstep case) compares as one cycle.
const LATENCY_SLACK: f64 = 1e-9;

/// One measurement sent, and what became of it.
#[derive(Clone, Copy, Debug)]
struct Slot {
    /// Its header's sendSeqCount.
    seq: u16,
    sent: MonoTime,
    /// When the next measurement is due: an answer arriving later is late.
    deadline: MonoTime,
    /// Arrival of the first command reflecting it.
    answer: Option<MonoTime>,
    /// Its deadline has passed (it counts in the statistics).
    rated: bool,
}

impl Slot {
    fn missed(&self) -> bool {
        self.answer.is_none_or(|a| a > self.deadline)
    }
}

/// What an arriving command's reflSeqCount meant.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Answer {
    /// The first answer to a measurement, before the next one was due.
    OnTime,
    /// The first answer to a measurement, after the next one was due.
    Late,
    /// Not the first answer to a measurement still in the window, or to none.
    Stale,
}

/// The last `window + 1` measurements of a session (the newest may still be waiting), their
/// statistics and the quality.
#[derive(Debug)]
pub(super) struct Window {
    model: QualityModel,
    /// Ring of slots, oldest at `head`.
    slots: Vec<Slot>,
    head: usize,
    len: usize,
    miss_counter: u32,
    cycle_ns: f64,
    stats: IntfStatistics,
    quality: FriQuality,
}

impl Window {
    /// An empty window (allocates its ring once).
    pub(super) fn new(model: &QualityModel) -> Self {
        let capacity = model.window as usize + 1;
        Window {
            model: model.clone(),
            slots: Vec::with_capacity(capacity),
            head: 0,
            len: 0,
            miss_counter: 0,
            cycle_ns: 1e6,
            stats: IntfStatistics::default(),
            quality: FriQuality::Unacceptable,
        }
    }

    fn capacity(&self) -> usize {
        self.model.window as usize + 1
    }

    /// Forgets every measurement: a new session of `cycle` (`friOpen`).
    pub(super) fn reset(&mut self, cycle: Duration) {
        self.slots.clear();
        self.head = 0;
        self.len = 0;
        self.miss_counter = 0;
        self.cycle_ns = cycle.as_nanos() as f64;
        self.evaluate();
    }

    fn index(&self, i: usize) -> usize {
        (self.head + i) % self.capacity()
    }

    /// Records a measurement sent at `sent`, the next one due at `deadline`. Returns how many
    /// measurements were rated missed to make room (normally none).
    pub(super) fn sent(&mut self, seq: u16, sent: MonoTime, deadline: MonoTime) -> u32 {
        let slot = Slot {
            seq,
            sent,
            deadline,
            answer: None,
            rated: false,
        };
        let mut missed = 0;
        if self.len == self.capacity() {
            // Evict the oldest; rate it first if its deadline had not come (a cycle change).
            if let Some(old) = self.slots.get(self.head).copied()
                && !old.rated
                && old.missed()
            {
                missed += 1;
                self.miss_counter = self.miss_counter.saturating_add(1);
            }
            if let Some(s) = self.slots.get_mut(self.head) {
                *s = slot;
            }
            self.head = self.index(1);
        } else if self.slots.len() < self.capacity() {
            self.slots.push(slot);
            self.len += 1;
        } else {
            let i = self.index(self.len);
            if let Some(s) = self.slots.get_mut(i) {
                *s = slot;
            }
            self.len += 1;
        }
        missed
    }

    /// A command reflecting `refl` arrived at `arrival`; with the latency when it answered a
    /// measurement for the first time.
    pub(super) fn answer(&mut self, refl: u16, arrival: MonoTime) -> (Answer, Option<Duration>) {
        let Some(newest) = self.len.checked_sub(1) else {
            return (Answer::Stale, None);
        };
        let newest_index = self.index(newest);
        let Some(newest_seq) = self.slots.get(newest_index).map(|s| s.seq) else {
            return (Answer::Stale, None);
        };
        // Measurements are numbered consecutively, so the slot is found by its distance from
        // the newest.
        let back = usize::from(newest_seq.wrapping_sub(refl));
        let Some(position) = newest.checked_sub(back) else {
            return (Answer::Stale, None);
        };
        let i = self.index(position);
        let Some(slot) = self.slots.get_mut(i) else {
            return (Answer::Stale, None);
        };
        if slot.seq != refl || slot.answer.is_some() {
            return (Answer::Stale, None);
        }
        slot.answer = Some(arrival);
        let latency = arrival.saturating_duration_since(slot.sent);
        let kind = if arrival <= slot.deadline && !slot.rated {
            Answer::OnTime
        } else {
            Answer::Late
        };
        (kind, Some(latency))
    }

    /// Rates every measurement whose deadline is at or before `now`; returns how many of them
    /// were missed.
    pub(super) fn rate_due(&mut self, now: MonoTime) -> u32 {
        let mut missed = 0;
        // The unrated slots are the newest ones: walk back to the first rated.
        let mut first = self.len;
        while let Some(k) = first.checked_sub(1) {
            if self.slots.get(self.index(k)).is_none_or(|s| s.rated) {
                break;
            }
            first = k;
        }
        for k in first..self.len {
            let i = self.index(k);
            let Some(slot) = self.slots.get_mut(i) else {
                continue;
            };
            if slot.deadline > now {
                break;
            }
            slot.rated = true;
            if slot.missed() {
                missed += 1;
            }
        }
        self.miss_counter = self.miss_counter.saturating_add(missed);
        missed
    }

    /// Recomputes the statistics and the quality from the window (once per pump).
    pub(super) fn evaluate(&mut self) {
        let window = self.model.window as usize;
        let mut rated = 0usize;
        let mut missed = 0usize;
        let mut answered = 0usize;
        let mut sum = 0.0;
        let mut sum_sq = 0.0;
        for k in (0..self.len).rev() {
            if rated == window {
                break;
            }
            let Some(slot) = self.slots.get(self.index(k)) else {
                continue;
            };
            if !slot.rated {
                continue;
            }
            rated += 1;
            if slot.missed() {
                missed += 1;
            }
            if let Some(a) = slot.answer {
                answered += 1;
                let latency = a.saturating_duration_since(slot.sent).as_secs_f64();
                sum += latency;
                sum_sq += latency * latency;
            }
        }
        // Not yet rated since the reset: counted as missed (the warm-up of the model).
        let missed = missed + (window - rated);
        let w = window as f64;
        let (latency, jitter) = if answered == 0 {
            (0.0, 0.0)
        } else {
            let n = answered as f64;
            let mean = sum / n;
            (mean, (sum_sq / n - mean * mean).max(0.0).sqrt())
        };
        let miss_rate = missed as f64 / w;
        self.stats = IntfStatistics {
            answer_rate: (answered as f64 / w) as f32,
            latency: latency as f32,
            jitter: jitter as f32,
            miss_rate: miss_rate as f32,
            miss_counter: self.miss_counter,
        };
        let cycles = latency * 1e9 / self.cycle_ns;
        let m = &self.model;
        let within = |limit: f64| cycles <= limit * (1.0 + LATENCY_SLACK);
        let rate_within = |limit: f64| missed as f64 <= limit * w + 1e-9;
        self.quality = if answered == 0 {
            FriQuality::Unacceptable
        } else if missed == 0 && within(m.perfect_max_latency) {
            FriQuality::Perfect
        } else if rate_within(m.ok_max_miss_rate) && within(m.ok_max_latency) {
            FriQuality::Ok
        } else if rate_within(m.bad_max_miss_rate) {
            FriQuality::Bad
        } else {
            FriQuality::Unacceptable
        };
    }

    /// The statistics of the last [`evaluate`](Self::evaluate).
    pub(super) fn statistics(&self) -> IntfStatistics {
        self.stats
    }

    /// The quality of the last [`evaluate`](Self::evaluate).
    pub(super) fn quality(&self) -> FriQuality {
        self.quality
    }
}
