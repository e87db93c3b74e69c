//! A short time-stamped history of encoder readings, and the joint angles
//! at any moment inside it (docs/design.md §5: a frame's quad is posed from the
//! angles at its capture time).
//!
//! Readings may arrive out of order or twice; they are kept sorted by
//! stamp, a duplicate stamp replaces the older value. A time outside the
//! history is clamped to its nearest end, and counted, so a caller can say
//! how often it had to.

use std::collections::VecDeque;

use super::joints::JointAngles;
use super::neck::NeckAngles;

/// A set of joint angles a history can keep: checked for finiteness and
/// interpolated linearly between two readings.
pub trait JointReading: Copy {
    fn is_finite(&self) -> bool;
    fn lerp(&self, other: &Self, s: f64) -> Self;
}

impl JointReading for JointAngles {
    fn is_finite(&self) -> bool {
        JointAngles::is_finite(self)
    }
    fn lerp(&self, other: &Self, s: f64) -> Self {
        JointAngles::lerp(self, other, s)
    }
}

impl JointReading for NeckAngles {
    fn is_finite(&self) -> bool {
        NeckAngles::is_finite(self)
    }
    fn lerp(&self, other: &Self, s: f64) -> Self {
        NeckAngles::lerp(self, other, s)
    }
}

/// The operator's head (a rotation relative to the reference), for the
/// head at a gaze sample's own time (DESIGN §8): interpolated along the
/// shorter arc.
impl JointReading for glam::DQuat {
    fn is_finite(&self) -> bool {
        glam::DQuat::is_finite(*self)
    }
    fn lerp(&self, other: &Self, s: f64) -> Self {
        self.slerp(*other, s)
    }
}

/// How a lookup was answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lookup {
    /// Between two readings (or on one).
    Interpolated,
    /// Before the oldest reading: the oldest was used.
    ClampedOld,
    /// After the newest reading: the newest was used.
    ClampedNew,
}

/// The eyes' history by default; the neck's is an `EncoderHistory<NeckAngles>`.
#[derive(Debug, Clone)]
pub struct EncoderHistory<A: JointReading = JointAngles> {
    /// (stamp, angles), sorted by stamp, no two stamps equal.
    samples: VecDeque<(f64, A)>,
    span_s: f64,
    clamped_count: u64,
    rejected_count: u64,
}

impl<A: JointReading> EncoderHistory<A> {
    /// Keeps readings up to `span_s` older than the newest one.
    pub fn new(span_s: f64) -> Self {
        Self {
            samples: VecDeque::new(),
            span_s,
            clamped_count: 0,
            rejected_count: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// How many lookups fell outside the history and were clamped.
    pub fn clamped_count(&self) -> u64 {
        self.clamped_count
    }

    /// How many readings were refused (non-finite, or older than the span).
    pub fn rejected_count(&self) -> u64 {
        self.rejected_count
    }

    pub fn newest(&self) -> Option<(f64, A)> {
        self.samples.back().copied()
    }

    pub fn push(&mut self, t_s: f64, angles: A) {
        if !t_s.is_finite() || !angles.is_finite() {
            self.rejected_count += 1;
            return;
        }
        if let Some(&(newest_s, _)) = self.samples.back() {
            if t_s < newest_s - self.span_s {
                self.rejected_count += 1;
                return;
            }
        }
        // Sorted insert; most readings go at the back.
        let index = self.samples.partition_point(|(s, _)| *s < t_s);
        match self.samples.get_mut(index) {
            Some(slot) if slot.0 == t_s => slot.1 = angles,
            _ => self.samples.insert(index, (t_s, angles)),
        }
        let newest_s = self.samples.back().map_or(t_s, |s| s.0);
        while self
            .samples
            .front()
            .is_some_and(|(s, _)| *s < newest_s - self.span_s)
        {
            self.samples.pop_front();
        }
    }

    /// The angles at `t_s`, linearly interpolated; `None` only when empty.
    pub fn at(&mut self, t_s: f64) -> Option<(A, Lookup)> {
        let answer = self.peek(t_s)?;
        if answer.1 != Lookup::Interpolated {
            self.clamped_count += 1;
        }
        Some(answer)
    }

    /// Like [`Self::at`] without counting.
    pub fn peek(&self, t_s: f64) -> Option<(A, Lookup)> {
        let (first_s, first) = *self.samples.front()?;
        let (last_s, last) = *self.samples.back()?;
        if t_s.is_nan() || t_s < first_s {
            return Some((first, Lookup::ClampedOld));
        }
        if t_s > last_s {
            return Some((last, Lookup::ClampedNew));
        }
        let index = self.samples.partition_point(|(s, _)| *s <= t_s);
        if index >= self.samples.len() {
            return Some((last, Lookup::Interpolated));
        }
        let (s1, a1) = self.samples[index];
        let (s0, a0) = self.samples[index - 1];
        let fraction = (t_s - s0) / (s1 - s0);
        Some((a0.lerp(&a1, fraction), Lookup::Interpolated))
    }
}
