//! A sender's clock on the receiver's, by the fastest delivery seen (DESIGN
//! §5 and §11; the encoders' and cameras' stamps, the gaze link's, the video
//! link's): over the recent messages, the least `arrival − stamp` is taken
//! as the offset between the clocks, so the two need not agree, and a
//! message's age on arrival is how much longer it took than the fastest
//! one. Pure: times come in as arguments.

use std::collections::VecDeque;

/// Recent deliveries remembered: at 30 fps from two cameras about 8 s, at
/// 100 Hz encoders 5 s, so the map follows a clock that drifts or steps
/// within that.
pub const DEFAULT_CLOCK_SAMPLES: usize = 500;

/// The least `arrival − stamp` over the last `window` observations, kept
/// as a queue of the candidates for the minimum (each observation enters
/// and leaves once: O(1) a frame).
#[derive(Debug, Clone)]
pub struct ClockMap {
    window: usize,
    observed: u64,
    /// (observation number, arrival − stamp), the delays rising.
    candidates: VecDeque<(u64, f64)>,
}

impl Default for ClockMap {
    fn default() -> Self {
        Self::new(DEFAULT_CLOCK_SAMPLES)
    }
}

impl ClockMap {
    /// A map over the last `window` observations (at least one).
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(1),
            observed: 0,
            candidates: VecDeque::new(),
        }
    }

    /// Records a stamp (sender's clock) and its arrival (receiver's);
    /// returns the stamp on the receiver's clock.
    pub fn observe(&mut self, stamp_s: f64, arrival_s: f64) -> f64 {
        let delay_s = arrival_s - stamp_s;
        let n = self.observed;
        self.observed += 1;
        while self.candidates.back().is_some_and(|&(_, d)| d >= delay_s) {
            self.candidates.pop_back();
        }
        self.candidates.push_back((n, delay_s));
        while self
            .candidates
            .front()
            .is_some_and(|&(i, _)| i + (self.window as u64) <= n)
        {
            self.candidates.pop_front();
        }
        self.to_local(stamp_s).unwrap_or(arrival_s)
    }

    /// The receiver's clock less the sender's, once anything was observed.
    pub fn offset_s(&self) -> Option<f64> {
        self.candidates.front().map(|&(_, d)| d)
    }

    /// A sender stamp on the receiver's clock.
    pub fn to_local(&self, stamp_s: f64) -> Option<f64> {
        self.offset_s().map(|offset| stamp_s + offset)
    }

    /// Forgets every observation (a new sender: its own clock).
    pub fn reset(&mut self) {
        self.candidates.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offset_is_the_least_delay_of_the_window_against_a_brute_force() {
        let window = 50;
        let mut map = ClockMap::new(window);
        let mut delays = Vec::new();
        let mut x: u64 = 99;
        for i in 0..2000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            // The receiver's clock 1000 s ahead; 5-80 ms on the way.
            let delay_s = 0.005 + (x % 1000) as f64 * 75e-6;
            let stamp_s = 1_765_000_000.0 + f64::from(i) / 30.0;
            let local = map.observe(stamp_s, stamp_s + 1000.0 + delay_s);
            delays.push(delay_s);
            let recent = &delays[delays.len().saturating_sub(window)..];
            let least = recent.iter().copied().fold(f64::INFINITY, f64::min);
            let offset = map.offset_s().expect("observed");
            assert!((offset - (1000.0 + least)).abs() < 1e-6, "at {i}");
            assert!((local - (stamp_s + offset)).abs() < 1e-6);
        }
    }

    #[test]
    fn a_reset_forgets_the_old_senders_clock() {
        let mut map = ClockMap::default();
        map.observe(100.0, 200.0);
        assert_eq!(map.to_local(101.0), Some(201.0));
        map.reset();
        assert_eq!(map.offset_s(), None);
        assert_eq!(map.observe(5.0, 7.5), 7.5);
    }
}
