//! The operator's face (DESIGN §9): the few signals gazexr drives the
//! robot's face with, the one table that maps each OpenXR face tracker's
//! weights onto them ([`TABLE`]), the eyelid's law ([`eyelid`]) and the
//! choice of expressions ([`expressions`]). Pure: no clock, no I/O.

pub mod expressions;
pub mod eyelid;

use super::stereo::{Eye, Stereo};

/// A face signal, each in [0, 1] (1: fully so).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Signal {
    /// How open an eye is (per eye).
    Openness,
    /// An eye opened wide, the upper lid raised (per eye).
    Wide,
    /// An eye squeezed, the lids tightened (per eye).
    Squeeze,
    BrowRaise,
    BrowLower,
    JawOpen,
    Smile,
    Sad,
    /// Lips rounded or pushed out.
    OShape,
}

impl Signal {
    pub const ALL: [Signal; 9] = [
        Signal::Openness,
        Signal::Wide,
        Signal::Squeeze,
        Signal::BrowRaise,
        Signal::BrowLower,
        Signal::JawOpen,
        Signal::Smile,
        Signal::Sad,
        Signal::OShape,
    ];

    /// Whether the signal is one per eye.
    pub fn per_eye(self) -> bool {
        matches!(self, Signal::Openness | Signal::Wide | Signal::Squeeze)
    }

    /// Its name in configs and traces.
    pub fn name(self) -> &'static str {
        match self {
            Signal::Openness => "openness",
            Signal::Wide => "wide",
            Signal::Squeeze => "squeeze",
            Signal::BrowRaise => "brow_raise",
            Signal::BrowLower => "brow_lower",
            Signal::JawOpen => "jaw_open",
            Signal::Smile => "smile",
            Signal::Sad => "sad",
            Signal::OShape => "o_shape",
        }
    }

    pub fn from_name(name: &str) -> Option<Signal> {
        Signal::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// One frame's face signals. A signal the tracker lacks is `None`, not 0.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FaceSignals {
    /// The per-eye signals, by [`Signal::per_eye`] order: openness, wide, squeeze.
    pub eyes: [Stereo<Option<f64>>; 3],
    /// The others, by [`Signal::ALL`] order from [`Signal::BrowRaise`].
    pub face: [Option<f64>; 6],
}

impl FaceSignals {
    /// Where `signal` (of `eye` for a per-eye one) is kept; `None` for a
    /// per-eye signal without an eye, or a face signal with one.
    fn slot(&mut self, signal: Signal, eye: Option<Eye>) -> Option<&mut Option<f64>> {
        let at = Signal::ALL.iter().position(|s| *s == signal)?;
        match (signal.per_eye(), eye) {
            (true, Some(eye)) => Some(&mut self.eyes[at][eye]),
            (false, None) => Some(&mut self.face[at - 3]),
            _ => None,
        }
    }

    /// Signal `signal` (of `eye` for a per-eye one): `None` where the
    /// tracker lacks it.
    pub fn get(&self, signal: Signal, eye: Option<Eye>) -> Option<f64> {
        // A copy of a few numbers, so that one rule finds the slot.
        let mut copy = *self;
        copy.slot(signal, eye).and_then(|v| *v)
    }

    /// The signal over both eyes where it is per eye (`combine` of the two
    /// present), or the signal itself.
    pub fn either(&self, signal: Signal, combine: fn(f64, f64) -> f64) -> Option<f64> {
        if !signal.per_eye() {
            return self.get(signal, None);
        }
        match (
            self.get(signal, Some(Eye::Left)),
            self.get(signal, Some(Eye::Right)),
        ) {
            (Some(l), Some(r)) => Some(combine(l, r)),
            (one, other) => one.or(other),
        }
    }

    /// Sets a signal, keeping the larger where a value is there already
    /// (several weights feed one signal: the strongest shows).
    fn raise(&mut self, signal: Signal, eye: Option<Eye>, value: f64) {
        if let Some(slot) = self.slot(signal, eye) {
            *slot = Some(slot.map_or(value, |v| v.max(value)));
        }
    }

    /// Every signal present, by its name in messages and traces
    /// ([`NAMED`]: `openness_left`, ..., `o_shape`).
    pub fn named(&self) -> Vec<(&'static str, f64)> {
        NAMED
            .iter()
            .filter_map(|&(name, signal, eye)| Some((name, self.get(signal, eye)?)))
            .collect()
    }

    /// Sets the signal of that name (clamped to [0, 1]); whether the name
    /// is one and the value a number.
    pub fn set_named(&mut self, name: &str, value: f64) -> bool {
        let Some(&(_, signal, eye)) = NAMED.iter().find(|(n, _, _)| *n == name) else {
            return false;
        };
        if value.is_nan() {
            return false;
        }
        match self.slot(signal, eye) {
            Some(slot) => {
                *slot = Some(value.clamp(0.0, 1.0));
                true
            }
            None => false,
        }
    }

    /// `self` with every signal `other` has and `self` lacks.
    pub fn or(mut self, other: &FaceSignals) -> FaceSignals {
        for (mine, theirs) in self.eyes.iter_mut().zip(&other.eyes) {
            for eye in Eye::BOTH {
                mine[eye] = mine[eye].or(theirs[eye]);
            }
        }
        for (mine, theirs) in self.face.iter_mut().zip(&other.face) {
            *mine = mine.or(*theirs);
        }
        self
    }
}

/// Each signal's name in messages and traces, per eye where it is per eye.
pub const NAMED: [(&str, Signal, Option<Eye>); 12] = [
    ("openness_left", Signal::Openness, Some(Eye::Left)),
    ("openness_right", Signal::Openness, Some(Eye::Right)),
    ("wide_left", Signal::Wide, Some(Eye::Left)),
    ("wide_right", Signal::Wide, Some(Eye::Right)),
    ("squeeze_left", Signal::Squeeze, Some(Eye::Left)),
    ("squeeze_right", Signal::Squeeze, Some(Eye::Right)),
    ("brow_raise", Signal::BrowRaise, None),
    ("brow_lower", Signal::BrowLower, None),
    ("jaw_open", Signal::JawOpen, None),
    ("smile", Signal::Smile, None),
    ("sad", Signal::Sad, None),
    ("o_shape", Signal::OShape, None),
];

/// Which array of weights a row reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Weights {
    /// `XR_FB_face_tracking2`: `XrFaceExpression2FB`, 70 weights.
    Fb,
    /// `XR_HTC_facial_tracking`, eye expressions (`XrEyeExpressionHTC`, 14).
    HtcEye,
    /// `XR_HTC_facial_tracking`, lip expressions (`XrLipExpressionHTC`, 37).
    HtcLip,
}

/// One row of the table: a tracker's weight, by index and name, feeding a
/// signal (of one eye for a per-eye signal); `inverted`: the signal is
/// `1 − weight` (an eye's openness from its closing).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub weights: Weights,
    pub index: usize,
    pub weight: &'static str,
    pub signal: Signal,
    pub eye: Option<Eye>,
    pub inverted: bool,
}

const fn row(weights: Weights, index: usize, weight: &'static str, signal: Signal) -> Row {
    Row {
        weights,
        index,
        weight,
        signal,
        eye: None,
        inverted: false,
    }
}

const fn eye_row(
    weights: Weights,
    index: usize,
    weight: &'static str,
    signal: Signal,
    eye: Eye,
    inverted: bool,
) -> Row {
    Row {
        weights,
        index,
        weight,
        signal,
        eye: Some(eye),
        inverted,
    }
}

use Eye::{Left, Right};
use Signal::*;
use Weights::{Fb, HtcEye, HtcLip};

/// The one table from each extension's weights to gazexr's signals
/// (indices are the extensions' enum values). Where several weights feed
/// one signal, the strongest shows. HTC's `MOUTH_POUT` is the O-shape; its
/// ape shape (jaw open, lips closed) and stretchers count as sad.
pub const TABLE: &[Row] = &[
    eye_row(Fb, 12, "EYES_CLOSED_L", Openness, Left, true),
    eye_row(Fb, 13, "EYES_CLOSED_R", Openness, Right, true),
    eye_row(Fb, 59, "UPPER_LID_RAISER_L", Wide, Left, false),
    eye_row(Fb, 60, "UPPER_LID_RAISER_R", Wide, Right, false),
    eye_row(Fb, 28, "LID_TIGHTENER_L", Squeeze, Left, false),
    eye_row(Fb, 29, "LID_TIGHTENER_R", Squeeze, Right, false),
    row(Fb, 22, "INNER_BROW_RAISER_L", BrowRaise),
    row(Fb, 23, "INNER_BROW_RAISER_R", BrowRaise),
    row(Fb, 57, "OUTER_BROW_RAISER_L", BrowRaise),
    row(Fb, 58, "OUTER_BROW_RAISER_R", BrowRaise),
    row(Fb, 0, "BROW_LOWERER_L", BrowLower),
    row(Fb, 1, "BROW_LOWERER_R", BrowLower),
    row(Fb, 24, "JAW_DROP", JawOpen),
    row(Fb, 32, "LIP_CORNER_PULLER_L", Smile),
    row(Fb, 33, "LIP_CORNER_PULLER_R", Smile),
    row(Fb, 30, "LIP_CORNER_DEPRESSOR_L", Sad),
    row(Fb, 31, "LIP_CORNER_DEPRESSOR_R", Sad),
    row(Fb, 34, "LIP_FUNNELER_LB", OShape),
    row(Fb, 35, "LIP_FUNNELER_LT", OShape),
    row(Fb, 36, "LIP_FUNNELER_RB", OShape),
    row(Fb, 37, "LIP_FUNNELER_RT", OShape),
    row(Fb, 40, "LIP_PUCKER_L", OShape),
    row(Fb, 41, "LIP_PUCKER_R", OShape),
    eye_row(HtcEye, 0, "LEFT_BLINK", Openness, Left, true),
    eye_row(HtcEye, 2, "RIGHT_BLINK", Openness, Right, true),
    eye_row(HtcEye, 1, "LEFT_WIDE", Wide, Left, false),
    eye_row(HtcEye, 3, "RIGHT_WIDE", Wide, Right, false),
    eye_row(HtcEye, 4, "LEFT_SQUEEZE", Squeeze, Left, false),
    eye_row(HtcEye, 5, "RIGHT_SQUEEZE", Squeeze, Right, false),
    row(HtcLip, 3, "JAW_OPEN", JawOpen),
    row(HtcLip, 13, "MOUTH_RAISER_LEFT", Smile),
    row(HtcLip, 12, "MOUTH_RAISER_RIGHT", Smile),
    row(HtcLip, 15, "MOUTH_STRETCHER_LEFT", Sad),
    row(HtcLip, 14, "MOUTH_STRETCHER_RIGHT", Sad),
    row(HtcLip, 4, "MOUTH_APE_SHAPE", Sad),
    row(HtcLip, 11, "MOUTH_POUT", OShape),
];

/// The signals in one array of `weights` (each clamped to [0, 1]; a NaN
/// one, or one past the array's end, is absent).
pub fn signals_from(weights: Weights, values: &[f32]) -> FaceSignals {
    let mut signals = FaceSignals::default();
    for r in TABLE.iter().filter(|r| r.weights == weights) {
        let Some(w) = values.get(r.index).map(|&w| f64::from(w)) else {
            continue;
        };
        if w.is_nan() {
            continue;
        }
        let w = w.clamp(0.0, 1.0);
        signals.raise(r.signal, r.eye, if r.inverted { 1.0 - w } else { w });
    }
    signals
}

/// One frame's face: its signals, when the tracker sampled them (the
/// control clock) and whether the tracker said they are valid now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceSample {
    pub sampled_s: f64,
    pub valid: bool,
    pub signals: FaceSignals,
}
