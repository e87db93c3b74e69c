//! Envelopes: the per-message metadata a YARP port sends beside its data.
//! gazexr uses the `Stamp` envelope (sequence number, time in seconds on
//! the sender's clock), which travels as its text form `"SEQ TIME"`.

/// A YARP `Stamp`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamp {
    pub seq: i64,
    /// Seconds on the sender's clock (YARP: Unix time unless simulated).
    /// Devices without a clock of their own send 0 (fakeMotionControl does).
    pub time_s: f64,
}

impl Stamp {
    /// Parse an envelope text; `None` when it is not a Stamp.
    pub fn parse(text: &str) -> Option<Stamp> {
        let mut it = text.split_whitespace();
        let seq = it.next()?.parse::<i64>().ok()?;
        let time_s = it.next()?.parse::<f64>().ok()?;
        if it.next().is_some() || !time_s.is_finite() {
            return None;
        }
        Some(Stamp { seq, time_s })
    }

    /// The stamp's time, when the sender gave one (not 0).
    pub fn time(&self) -> Option<f64> {
        (self.time_s > 0.0).then_some(self.time_s)
    }

    /// The envelope text YARP would send for this stamp.
    pub fn to_text(&self) -> String {
        format!("{} {:.6}", self.seq, self.time_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_parse_and_print() {
        let s = Stamp::parse("42 1765560000.123457").unwrap();
        assert_eq!(s.seq, 42);
        assert!((s.time_s - 1765560000.123457).abs() < 1e-6);
        assert_eq!(Stamp::parse(&s.to_text()), Some(s));
        assert_eq!(Stamp::parse(""), None);
        assert_eq!(Stamp::parse("x 1.0"), None);
        assert_eq!(Stamp::parse("1 nan"), None);
        assert_eq!(Stamp::parse("1 2.0 3"), None);
    }
}
