//! Wall-clock pacing shared by the loops that run against real time (the
//! preview's control thread, `gazexr robot`): a fixed-period tick schedule
//! and a stop flag that Ctrl-C sets.

use std::time::{Duration, Instant};

pub use gazexr_sync::StopFlag;

/// Ticks at `n · period` after `start`. A tick that comes too late is
/// skipped rather than run in a burst: a late control tick must not be
/// caught up with commands computed from old readings.
#[derive(Debug, Clone)]
pub(crate) struct Ticker {
    start: Instant,
    period_s: f64,
    next_index: u64,
    /// Ticks skipped because the loop fell behind.
    pub(crate) skipped: u64,
}

impl Ticker {
    pub(crate) fn new(start: Instant, period_s: f64) -> Self {
        Self {
            start,
            period_s,
            next_index: 0,
            skipped: 0,
        }
    }

    /// Seconds since `start`.
    pub(crate) fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Sleeps until the next tick is due.
    pub(crate) fn wait(&mut self) {
        let now_s = self.now_s();
        let mut next_s = self.next_index as f64 * self.period_s;
        if next_s + self.period_s < now_s {
            let due = (now_s / self.period_s).floor() as u64;
            self.skipped += due.saturating_sub(self.next_index);
            self.next_index = due;
            next_s = due as f64 * self.period_s;
        }
        self.next_index += 1;
        if next_s > now_s {
            std::thread::sleep(Duration::from_secs_f64(next_s - now_s));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_ticker_skips_instead_of_bursting() {
        let start = Instant::now() - Duration::from_millis(105);
        let mut t = Ticker::new(start, 0.01);
        t.wait(); // due tick 10 runs at once, ticks 0-9 are skipped
        assert_eq!(t.skipped, 10);
        assert_eq!(t.next_index, 11);
    }
}
