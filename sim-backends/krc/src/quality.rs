//! The statistics window and the quality rating (this project's model, see
//! [`QualityModel`], `docs/protocols/fri.md` §2.5).
//!
//! The window is a span of time, not a count of datagrams: at 1 ms a window of 100 datagrams
//! lasts 100 ms, and three late answers in it (one stall of the remote's machine) would
//! already be 3 %. Its sums are kept as measurements are rated and leave the span, so rating
//! costs the same whatever the span holds.

use core::time::Duration;

use tandem_fri::codec::{FriQuality, IntfStatistics};
use tandem_hal::MonoTime;

use super::config::{MIN_CYCLE, QualityModel};

/// Relative slack on the latency thresholds, so that a latency of exactly one cycle (the
/// lockstep case) compares as one cycle.
const LATENCY_SLACK: f64 = 1e-9;

/// Slots beyond the measurements the longest window holds at the shortest cycle: the ones
/// still waiting for their deadline.
const SPARE_SLOTS: usize = 4;

/// One measurement sent, and what became of it.
#[derive(Clone, Copy, Debug)]
struct Slot {
    /// Its header's sendSeqCount.
    seq: u16,
    sent: MonoTime,
    /// When the next measurement is due: an answer arriving later is late.
    deadline: MonoTime,
    /// The first command reflecting it was credited on time.
    on_time: bool,
    /// Latency of the first command reflecting it, ns (`None`: no answer yet).
    latency_ns: Option<u64>,
    /// Its deadline has passed (it counts in the sums).
    rated: bool,
}

impl Slot {
    fn missed(&self) -> bool {
        !self.on_time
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

/// When a command arrived, as far as the KRC can tell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Arrival {
    /// When the KRC read it (or its injected arrival): the time it is stamped with.
    pub(super) read: MonoTime,
    /// The earliest it can have arrived: the last time the KRC had found its socket empty
    /// (plus the injected latency). An emulator that wakes late for a datagram learns only
    /// that it came in between; the remote is given the benefit of the doubt.
    pub(super) earliest: MonoTime,
}

/// Sums over the rated measurements in the span.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    rated: u64,
    missed: u64,
    answered: u64,
    latency_ns: u128,
    latency_sq_ns: u128,
}

impl Sums {
    fn add(&mut self, slot: &Slot) {
        self.rated += 1;
        self.missed += u64::from(slot.missed());
        if let Some(l) = slot.latency_ns {
            self.add_latency(l);
        }
    }

    fn add_latency(&mut self, l: u64) {
        self.answered += 1;
        self.latency_ns += u128::from(l);
        self.latency_sq_ns += u128::from(l) * u128::from(l);
    }

    fn remove(&mut self, slot: &Slot) {
        self.rated = self.rated.saturating_sub(1);
        self.missed = self.missed.saturating_sub(u64::from(slot.missed()));
        if let Some(l) = slot.latency_ns {
            self.answered = self.answered.saturating_sub(1);
            self.latency_ns = self.latency_ns.saturating_sub(u128::from(l));
            self.latency_sq_ns = self
                .latency_sq_ns
                .saturating_sub(u128::from(l) * u128::from(l));
        }
    }
}

/// The measurements of a session rated over the last `window` seconds (and the newest,
/// still waiting), their statistics and the quality.
#[derive(Debug)]
pub(super) struct Window {
    model: QualityModel,
    /// Ring of slots, oldest at `head`, allocated once.
    slots: Vec<Slot>,
    head: usize,
    len: usize,
    sums: Sums,
    miss_counter: u32,
    cycle: Duration,
    opened: MonoTime,
    stats: IntfStatistics,
    quality: FriQuality,
}

impl Window {
    /// An empty window (allocates its ring once, for the longest window at the shortest
    /// cycle).
    pub(super) fn new(model: &QualityModel) -> Self {
        let capacity = (model.window / MIN_CYCLE).ceil().max(1.0) as usize + SPARE_SLOTS;
        let blank = Slot {
            seq: 0,
            sent: MonoTime::ZERO,
            deadline: MonoTime::ZERO,
            on_time: false,
            latency_ns: None,
            rated: false,
        };
        Window {
            model: model.clone(),
            slots: vec![blank; capacity],
            head: 0,
            len: 0,
            sums: Sums::default(),
            miss_counter: 0,
            cycle: Duration::from_millis(1),
            opened: MonoTime::ZERO,
            stats: IntfStatistics::default(),
            quality: FriQuality::Unacceptable,
        }
    }

    fn capacity(&self) -> usize {
        self.slots.len()
    }

    /// The span rated: the configured window, at least one cycle.
    fn span(&self) -> Duration {
        Duration::from_secs_f64(self.model.window).max(self.cycle)
    }

    /// Forgets every measurement: a new session of `cycle` opened at `now` (`friOpen`).
    pub(super) fn reset(&mut self, cycle: Duration, now: MonoTime) {
        self.head = 0;
        self.len = 0;
        self.sums = Sums::default();
        self.miss_counter = 0;
        self.cycle = cycle.max(Duration::from_micros(1));
        self.opened = now;
        self.evaluate(now);
    }

    fn index(&self, i: usize) -> usize {
        (self.head + i) % self.capacity().max(1)
    }

    /// Rates `slot` (its deadline came); whether it was missed.
    fn rate(&mut self, i: usize) -> bool {
        let Some(slot) = self.slots.get_mut(i) else {
            return false;
        };
        slot.rated = true;
        let slot = *slot;
        self.sums.add(&slot);
        if slot.missed() {
            self.miss_counter = self.miss_counter.saturating_add(1);
        }
        slot.missed()
    }

    /// Drops the oldest slot, rating it first if its deadline had not come; whether that
    /// rating was a miss.
    fn pop_oldest(&mut self) -> bool {
        let Some(old) = self.slots.get(self.head).copied() else {
            return false;
        };
        let missed = if old.rated {
            false
        } else {
            self.rate(self.head)
        };
        self.sums.remove(&old);
        self.head = self.index(1);
        self.len -= 1;
        missed
    }

    /// Records a measurement sent at `sent`, the next one due at `deadline`. Returns how many
    /// measurements were rated missed to make room (normally none).
    pub(super) fn sent(&mut self, seq: u16, sent: MonoTime, deadline: MonoTime) -> u32 {
        let mut missed = 0;
        if self.len == self.capacity() {
            missed += u32::from(self.pop_oldest());
        }
        let i = self.index(self.len);
        if let Some(s) = self.slots.get_mut(i) {
            *s = Slot {
                seq,
                sent,
                deadline,
                on_time: false,
                latency_ns: None,
                rated: false,
            };
            self.len += 1;
        }
        missed
    }

    /// A command reflecting `refl` arrived; with the latency when it answered a measurement
    /// for the first time. It is on time when it can have arrived by the deadline and the
    /// measurement was not rated yet; its latency is counted up to the deadline then (an
    /// answer the KRC found at its deadline was there in time).
    pub(super) fn answer(&mut self, refl: u16, arrival: Arrival) -> (Answer, Option<Duration>) {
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
        if slot.seq != refl || slot.latency_ns.is_some() {
            return (Answer::Stale, None);
        }
        let on_time = !slot.rated && arrival.earliest <= slot.deadline;
        let counted_until = if on_time {
            arrival.read.min(slot.deadline)
        } else {
            arrival.read
        };
        let latency = counted_until.saturating_duration_since(slot.sent);
        let latency_ns = u64::try_from(latency.as_nanos()).unwrap_or(u64::MAX);
        slot.on_time = on_time;
        slot.latency_ns = Some(latency_ns);
        if slot.rated {
            // Rated missed already; the late answer still counts in the latency.
            self.sums.add_latency(latency_ns);
        }
        let kind = if on_time {
            Answer::OnTime
        } else {
            Answer::Late
        };
        (kind, Some(latency))
    }

    /// Rates every measurement whose deadline is at or before `now` and forgets those that
    /// left the span; returns how many were rated missed.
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
            if self.slots.get(i).is_none_or(|s| s.deadline > now) {
                break;
            }
            missed += u32::from(self.rate(i));
        }
        let span = self.span();
        while self.len > 0
            && self
                .slots
                .get(self.head)
                .is_some_and(|s| s.rated && s.deadline + span <= now)
        {
            missed += u32::from(self.pop_oldest());
        }
        missed
    }

    /// Recomputes the statistics and the quality at `now` from the sums (once per pump).
    pub(super) fn evaluate(&mut self, now: MonoTime) {
        let span = self.span();
        let s = self.sums;
        // Until a whole span has passed since `friOpen`, the measurements the span still
        // lacks count as missed (the warm-up of the model).
        let expected = (span.as_secs_f64() / self.cycle.as_secs_f64()).round() as u64;
        let warm_up = if now.saturating_duration_since(self.opened) < span {
            expected.saturating_sub(s.rated)
        } else {
            0
        };
        let missed = s.missed + warm_up;
        let total = (s.rated + warm_up).max(1) as f64;
        let (latency, jitter) = if s.answered == 0 {
            (0.0, 0.0)
        } else {
            let n = s.answered as f64;
            let mean = s.latency_ns as f64 / n;
            let var = (s.latency_sq_ns as f64 / n - mean * mean).max(0.0);
            (mean * 1e-9, var.sqrt() * 1e-9)
        };
        let miss_rate = missed as f64 / total;
        self.stats = IntfStatistics {
            answer_rate: (s.answered as f64 / total) as f32,
            latency: latency as f32,
            jitter: jitter as f32,
            miss_rate: miss_rate as f32,
            miss_counter: self.miss_counter,
        };
        let cycles = latency / self.cycle.as_secs_f64();
        let m = &self.model;
        let within = |limit: f64| cycles <= limit * (1.0 + LATENCY_SLACK);
        let rate_within = |limit: f64| miss_rate <= limit + 1e-12;
        self.quality = if s.answered == 0 {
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
