//! The robot's one eyelid following the operator's (DESIGN §9): closedness
//! `1 − min(openness)`, a dead band against tracker noise, a rate limit,
//! open after `timeout_s` without valid data, and a reference that never
//! passes the safety margin below the motor's limit (the iCub eyelid motor
//! faults at its limit: 0.9 × the board's maximum).

/// The eyelid's law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyelidParams {
    /// A change in closedness smaller than this is tracker noise: the lid stays.
    pub dead_band: f64,
    /// How fast the closedness may change, per second (10: a whole blink in 0.1 s).
    pub max_rate_per_s: f64,
    /// Without valid face data for this long the eyelid opens.
    pub timeout_s: f64,
}

impl Default for EyelidParams {
    fn default() -> Self {
        Self {
            dead_band: 0.05,
            max_rate_per_s: 10.0,
            timeout_s: 0.5,
        }
    }
}

/// Where the eyelid joint is open and how far it may close, in the
/// board's units: `open` (the board's minimum), `max` (its maximum), the
/// reference never beyond `margin·max` (the anchor's 0.9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EyelidRange {
    pub open: f64,
    pub max: f64,
    pub margin: f64,
}

impl EyelidRange {
    /// The iCub face board's default: open 0, closed 90 (degrees), margin 0.9.
    pub const ICUB: Self = Self {
        open: 0.0,
        max: 90.0,
        margin: 0.9,
    };

    /// The most closed reference allowed.
    pub fn closed_limit(&self) -> f64 {
        self.margin * self.max
    }

    /// The joint reference for `closed` (0 open, 1 closed; clamped):
    /// `open + closed·(margin·max − open)`.
    pub fn reference(&self, closed: f64) -> f64 {
        let c = if closed.is_nan() {
            0.0
        } else {
            closed.clamp(0.0, 1.0)
        };
        let (lo, hi) = self.bounds();
        // Clamped: rounding must not put a closed lid a hair past the margin.
        (self.open + c * (self.closed_limit() - self.open)).clamp(lo, hi)
    }

    /// Open and the closed limit, in increasing order.
    fn bounds(&self) -> (f64, f64) {
        let (a, b) = (self.open, self.closed_limit());
        (a.min(b), a.max(b))
    }

    /// Whether `value` lies between open and the closed limit.
    pub fn holds(&self, value: f64) -> bool {
        let (lo, hi) = self.bounds();
        (lo..=hi).contains(&value)
    }

    /// The velocity that takes the eyelid from `encoder` to `reference`
    /// (`gain·(reference − encoder)`, within ±`max_velocity`), never further
    /// past the closed limit or the open end (zero toward either once there).
    pub fn velocity(&self, reference: f64, encoder: f64, gain: f64, max_velocity: f64) -> f64 {
        if !(reference.is_finite() && encoder.is_finite()) {
            return 0.0;
        }
        let v = (gain * (reference - encoder)).clamp(-max_velocity, max_velocity);
        let toward_closed = (self.closed_limit() - self.open).signum();
        let closing = v * toward_closed > 0.0;
        let past_closed = (encoder - self.closed_limit()) * toward_closed >= 0.0;
        let past_open = (encoder - self.open) * toward_closed <= 0.0;
        if (closing && past_closed) || (!closing && v != 0.0 && past_open) {
            0.0
        } else {
            v
        }
    }
}

/// The robot's eyelid closedness over time: where it is asked to be now.
#[derive(Debug, Clone, PartialEq)]
pub struct Eyelid {
    params: EyelidParams,
    /// The closedness asked now, in [0, 1].
    closed: f64,
    /// Where the dead band let the lid settle: changes are measured from it.
    settled: f64,
    last_t_s: Option<f64>,
    /// When the last valid face data was sampled.
    valid_s: Option<f64>,
}

impl Eyelid {
    /// Open, with no face data yet.
    pub fn new(params: EyelidParams) -> Self {
        Self {
            params,
            closed: 0.0,
            settled: 0.0,
            last_t_s: None,
            valid_s: None,
        }
    }

    /// The closedness asked now (0 open, 1 closed).
    pub fn closed(&self) -> f64 {
        self.closed
    }

    /// One step at `t_s`: `closed` is the operator's closedness sampled at
    /// `sampled_s` (`None`: no valid data this step). Returns the
    /// closedness asked now, in [0, 1] whatever comes in.
    pub fn step(&mut self, t_s: f64, sample: Option<(f64, f64)>) -> f64 {
        let dt = match self.last_t_s {
            Some(last) if t_s.is_finite() && t_s > last => t_s - last,
            _ => 0.0,
        };
        if t_s.is_finite() {
            self.last_t_s = Some(self.last_t_s.map_or(t_s, |l| l.max(t_s)));
        }
        let fresh = sample.filter(|(s, c)| s.is_finite() && !c.is_nan());
        if let Some((sampled_s, _)) = fresh {
            // A sample dated after now is taken as now's: a glitched stamp
            // must not hold off the timeout.
            let sampled_s = if t_s.is_finite() {
                sampled_s.min(t_s)
            } else {
                sampled_s
            };
            self.valid_s = Some(self.valid_s.map_or(sampled_s, |v| v.max(sampled_s)));
        }
        let lost = self
            .valid_s
            // A NaN age (a NaN time) counts as lost.
            .is_none_or(|v| {
                matches!(
                    (t_s - v).partial_cmp(&self.params.timeout_s),
                    None | Some(std::cmp::Ordering::Greater)
                )
            });
        let wanted = match (fresh, lost) {
            (_, true) => 0.0,
            (Some((_, c)), false) => c.clamp(0.0, 1.0),
            (None, false) => self.settled,
        };
        // Fully open and fully closed are always reached; between them a
        // change inside the dead band is noise.
        let target = if (wanted - self.settled).abs() >= self.params.dead_band
            || wanted == 0.0
            || wanted == 1.0
        {
            wanted
        } else {
            self.settled
        };
        self.settled = target;
        let step = self.params.max_rate_per_s.max(0.0) * dt;
        self.closed = (self.closed + (target - self.closed).clamp(-step, step)).clamp(0.0, 1.0);
        self.closed
    }
}

/// The operator's closedness from both eyes' openness: `1 − min` of the
/// eyes that report one (a NaN counts as none); `None` without either.
pub fn closedness(openness: [Option<f64>; 2]) -> Option<f64> {
    openness
        .into_iter()
        .flatten()
        .filter(|o| !o.is_nan())
        .map(|o| o.clamp(0.0, 1.0))
        .reduce(f64::min)
        .map(|o| 1.0 - o)
}

/// A servo face's eyelid (`face.eyelids = "raw"`): the value for
/// closedness `closed`, `round((1 − closed)·(open − close) + close)`.
pub fn raw_value(closed: f64, open: i32, close: i32) -> i32 {
    let c = if closed.is_nan() {
        0.0
    } else {
        closed.clamp(0.0, 1.0)
    };
    // In f64: `open − close` of two i32s may not fit one.
    ((1.0 - c) * (f64::from(open) - f64::from(close)) + f64::from(close)).round() as i32
}
