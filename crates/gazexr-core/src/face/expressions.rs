//! The iCub face's brows and mouth from the operator's (DESIGN §9): per
//! part, rules in priority order (a signal above a threshold shows an
//! emotion), the part's default otherwise, with hysteresis so that a
//! weight hovering at a threshold does not flicker the LEDs. Only changes
//! come out; when to send them again (a reconnection) is the caller's.

use super::{FaceSignals, Signal};

/// A part of the iCub face the emotion interface sets (`set <part> <code>`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Part {
    LeftBrow,
    RightBrow,
    Mouth,
}

impl Part {
    pub const ALL: [Part; 3] = [Part::LeftBrow, Part::RightBrow, Part::Mouth];

    /// The interface's name for it.
    pub fn code(self) -> &'static str {
        match self {
            Part::LeftBrow => "leb",
            Part::RightBrow => "reb",
            Part::Mouth => "mou",
        }
    }
}

/// The iCub emotion interface's expressions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Emotion {
    Neutral,
    Happy,
    Sad,
    Surprised,
    Angry,
    Evil,
    Shy,
    Cunning,
}

impl Emotion {
    pub const ALL: [Emotion; 8] = [
        Emotion::Neutral,
        Emotion::Happy,
        Emotion::Sad,
        Emotion::Surprised,
        Emotion::Angry,
        Emotion::Evil,
        Emotion::Shy,
        Emotion::Cunning,
    ];

    /// The interface's three-letter code.
    pub fn code(self) -> &'static str {
        match self {
            Emotion::Neutral => "neu",
            Emotion::Happy => "hap",
            Emotion::Sad => "sad",
            Emotion::Surprised => "sur",
            Emotion::Angry => "ang",
            Emotion::Evil => "evi",
            Emotion::Shy => "shy",
            Emotion::Cunning => "cun",
        }
    }

    pub fn from_code(code: &str) -> Option<Emotion> {
        Emotion::ALL.into_iter().find(|e| e.code() == code)
    }
}

/// A part shows `emotion` while `signal` (the stronger eye's, for a
/// per-eye one) is above `threshold`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rule {
    pub part: Part,
    pub signal: Signal,
    pub threshold: f64,
    pub emotion: Emotion,
}

/// The rules (in priority order within each part), each part's default,
/// and the hysteresis: a rule showing now holds until its signal falls
/// `hysteresis` below its threshold; a new one must pass its threshold.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpressionParams {
    pub rules: Vec<Rule>,
    pub default: Emotion,
    pub hysteresis: f64,
}

impl Default for ExpressionParams {
    /// The anchor's (walking-teleoperation's SRanipal module): brows
    /// surprised above wide 0.2; the mouth surprised when open or rounded,
    /// then happy when smiling, then sad, each above 0.2.
    fn default() -> Self {
        let rule = |part, signal, emotion| Rule {
            part,
            signal,
            threshold: 0.2,
            emotion,
        };
        Self {
            rules: vec![
                rule(Part::LeftBrow, Signal::Wide, Emotion::Surprised),
                rule(Part::RightBrow, Signal::Wide, Emotion::Surprised),
                rule(Part::Mouth, Signal::JawOpen, Emotion::Surprised),
                rule(Part::Mouth, Signal::OShape, Emotion::Surprised),
                rule(Part::Mouth, Signal::Smile, Emotion::Happy),
                rule(Part::Mouth, Signal::Sad, Emotion::Sad),
            ],
            default: Emotion::Neutral,
            hysteresis: 0.05,
        }
    }
}

/// What each part shows, and which rule made it (`None`: the default).
#[derive(Debug, Clone, PartialEq)]
pub struct Expressions {
    params: ExpressionParams,
    shown: [(Emotion, Option<usize>); 3],
}

impl Expressions {
    /// Every part at its default.
    pub fn new(params: ExpressionParams) -> Self {
        let default = params.default;
        Self {
            params,
            shown: [(default, None); 3],
        }
    }

    /// What `part` shows now.
    pub fn shown(&self, part: Part) -> Emotion {
        self.shown[part as usize].0
    }

    /// Every part and what it shows (to send again after a reconnection).
    pub fn all(&self) -> [(Part, Emotion); 3] {
        Part::ALL.map(|p| (p, self.shown(p)))
    }

    /// Takes one frame's signals; the parts whose expression changed.
    pub fn update(&mut self, signals: &FaceSignals) -> Vec<(Part, Emotion)> {
        let mut changed = Vec::new();
        for part in Part::ALL {
            let (emotion, by) = self.choose(part, signals);
            let slot = &mut self.shown[part as usize];
            if slot.0 != emotion {
                changed.push((part, emotion));
            }
            *slot = (emotion, by);
        }
        changed
    }

    /// The first rule of `part` whose signal passes its threshold (lowered
    /// by the hysteresis for the rule showing now), else the default.
    fn choose(&self, part: Part, signals: &FaceSignals) -> (Emotion, Option<usize>) {
        let showing = self.shown[part as usize].1;
        let p = &self.params;
        p.rules
            .iter()
            .enumerate()
            .filter(|(_, r)| r.part == part)
            .find(|(i, r)| {
                let bar = if showing == Some(*i) {
                    r.threshold - p.hysteresis
                } else {
                    r.threshold
                };
                signals.either(r.signal, f64::max).is_some_and(|v| v > bar)
            })
            .map_or((p.default, None), |(i, r)| (r.emotion, Some(i)))
    }
}
