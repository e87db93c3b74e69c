//! The robot's face (DESIGN §9), so far its eyelid: `face.*`.

use serde::{Deserialize, Serialize};

use super::{field_error, positive_at_most, within, yarp_port, ConfigError};
use gazexr_core::face::expressions::{Emotion, ExpressionParams, Part, Rule};
use gazexr_core::face::eyelid::{EyelidParams, EyelidRange};
use gazexr_core::face::Signal;

/// What drives the robot's eyelid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EyelidsKind {
    /// Nothing: the eyelid is left alone.
    None,
    /// A face controlboard's eyelid axis (iCub's `/icub/face`).
    Board,
    /// A servo face's string port (`S<value>`).
    Raw,
}

/// Where the brows and mouth go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExpressionsKind {
    /// Nowhere.
    None,
    /// The iCub emotion interface: `set <leb|reb|mou> <code>`.
    Icub,
    /// ergoCub's emotions: `setEmotion <name>` for the whole face.
    Ergocub,
}

/// How the face board's eyelid axis is driven.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EyelidMode {
    /// `v = gain·(ref − encoder)`, streamed every tick.
    Velocity,
    /// A `positionMove` at the reference speed when the reference changes.
    Position,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaceConfig {
    pub eyelids: EyelidsKind,
    /// The face board's prefix (`<robot>/face`).
    pub board: String,
    /// The eyelid axis on it: its name, or its index (`"0"`).
    pub eyelid_axis: String,
    pub eyelid_mode: EyelidMode,
    /// Open and fully closed on the board, used where it reports no limits.
    pub eyelid_range_deg: [f64; 2],
    /// The fraction of the closed end never passed (the iCub eyelid motor
    /// faults at its limit).
    pub eyelid_margin: f64,
    pub eyelid_gain: f64,
    pub eyelid_max_velocity_deg_s: f64,
    /// Position mode's reference speed.
    pub eyelid_ref_speed_deg_s: f64,
    /// A servo face's eyelid port, and its open and closed values.
    pub raw_port: String,
    pub raw_open: i32,
    pub raw_close: i32,
    /// A change in closedness below this is tracker noise.
    pub dead_band: f64,
    /// How fast the closedness may change, per second.
    pub max_rate_per_s: f64,
    /// Without valid face data for this long the eyelid opens.
    pub timeout_s: f64,
    pub expressions: ExpressionsKind,
    /// The iCub emotion interface's RPC port.
    pub emotions_port: String,
    /// ergoCub's emotions RPC port.
    pub ergocub_port: String,
    /// Which signal shows which expression on which part, in priority
    /// order per part; `null`: the anchor's (brows `sur` above wide 0.2;
    /// mouth `sur` above jaw open or O-shape, then `hap` above smile, then
    /// `sad`, each 0.2).
    pub expression_rules: Option<Vec<RuleConfig>>,
    /// A rule showing holds until its signal falls this far below its threshold.
    pub expression_hysteresis: f64,
    /// ergoCub's name for each iCub expression code (`neu`, `hap`, ...).
    pub ergocub_names: std::collections::BTreeMap<String, String>,
}

/// One expression rule: `part` (`leb`, `reb`, `mou`) shows `emotion`
/// (`neu hap sad sur ang evi shy cun`) while `signal` is above `threshold`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuleConfig {
    pub part: String,
    pub signal: String,
    pub threshold: f64,
    pub emotion: String,
}

impl FaceConfig {
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        within("face.dead_band", self.dead_band, 0.0, 0.5)?;
        positive_at_most("face.max_rate_per_s", self.max_rate_per_s, 1000.0)?;
        positive_at_most("face.timeout_s", self.timeout_s, 60.0)?;
        for (field, port) in [
            ("face.board", &self.board),
            ("face.raw_port", &self.raw_port),
            ("face.emotions_port", &self.emotions_port),
            ("face.ergocub_port", &self.ergocub_port),
        ] {
            yarp_port(field, port)?;
        }
        self.validate_eyelid()?;
        self.validate_expressions()
    }

    /// The eyelid's law, range and drive, and the servo face's values.
    fn validate_eyelid(&self) -> Result<(), ConfigError> {
        // At the motor's limit it faults (icub-main #669): some margin always.
        positive_at_most("face.eyelid_margin", self.eyelid_margin, 0.95)?;
        positive_at_most("face.eyelid_gain", self.eyelid_gain, 100.0)?;
        // With ~30 ms from reading to command, 200°/s overshoots 6° at most.
        positive_at_most(
            "face.eyelid_max_velocity_deg_s",
            self.eyelid_max_velocity_deg_s,
            200.0,
        )?;
        positive_at_most(
            "face.eyelid_ref_speed_deg_s",
            self.eyelid_ref_speed_deg_s,
            1000.0,
        )?;
        for (field, v) in [
            ("face.raw_open", self.raw_open),
            ("face.raw_close", self.raw_close),
        ] {
            within(field, f64::from(v), -10_000.0, 10_000.0)?;
        }
        let [open, closed] = self.eyelid_range_deg;
        within("face.eyelid_range_deg[0]", open, 0.0, 360.0)?;
        within("face.eyelid_range_deg[1]", closed, 0.0, 360.0)?;
        if self.eyelid_range(None).is_err() {
            return Err(field_error(
                "face.eyelid_range_deg",
                &format!(
                    "must be [open, closed] with 0 <= open < {}·closed (the margin below the closed end)",
                    self.eyelid_margin
                ),
            ));
        }
        if self.eyelid_axis.trim().is_empty() {
            return Err(field_error(
                "face.eyelid_axis",
                "must name an axis or give its index",
            ));
        }
        Ok(())
    }

    /// The rules, the hysteresis and ergoCub's names.
    fn validate_expressions(&self) -> Result<(), ConfigError> {
        within(
            "face.expression_hysteresis",
            self.expression_hysteresis,
            0.0,
            0.5,
        )?;
        self.expression_params()?;
        for code in self.ergocub_names.keys() {
            if Emotion::from_code(code).is_none() {
                return Err(field_error(
                    &format!("face.ergocub_names.{code}"),
                    "is not an expression code (neu hap sad sur ang evi shy cun)",
                ));
            }
        }
        Ok(())
    }

    /// The expressions' rules, checked: each part, signal and emotion one
    /// of theirs, each threshold in [0, 1].
    pub fn expression_params(&self) -> Result<ExpressionParams, ConfigError> {
        let mut params = ExpressionParams {
            hysteresis: self.expression_hysteresis,
            ..ExpressionParams::default()
        };
        let Some(rules) = &self.expression_rules else {
            if params
                .rules
                .iter()
                .any(|r| r.threshold <= params.hysteresis)
            {
                return Err(field_error(
                    "face.expression_hysteresis",
                    "must be below every rule's threshold (0.2 by default), else a rule never lets go",
                ));
            }
            return Ok(params);
        };
        params.rules.clear();
        for (i, r) in rules.iter().enumerate() {
            let field = |name: &str| format!("face.expression_rules[{i}].{name}");
            let part = Part::ALL
                .into_iter()
                .find(|p| p.code() == r.part)
                .ok_or_else(|| field_error(&field("part"), "must be leb, reb or mou"))?;
            let signal = Signal::from_name(&r.signal).ok_or_else(|| {
                field_error(
                    &field("signal"),
                    "must be openness, wide, squeeze, brow_raise, brow_lower, jaw_open, smile, sad or o_shape",
                )
            })?;
            let emotion = Emotion::from_code(&r.emotion).ok_or_else(|| {
                field_error(
                    &field("emotion"),
                    "must be neu, hap, sad, sur, ang, evi, shy or cun",
                )
            })?;
            within(&field("threshold"), r.threshold, 0.0, 1.0)?;
            if r.threshold <= self.expression_hysteresis {
                return Err(field_error(
                    &field("threshold"),
                    "must be above face.expression_hysteresis (else the rule never lets go)",
                ));
            }
            params.rules.push(Rule {
                part,
                signal,
                threshold: r.threshold,
                emotion,
            });
        }
        Ok(params)
    }

    /// The eyelid's law.
    pub fn eyelid_params(&self) -> EyelidParams {
        EyelidParams {
            dead_band: self.dead_band,
            max_rate_per_s: self.max_rate_per_s,
            timeout_s: self.timeout_s,
        }
    }

    /// The board's range from `limits` where it reports them, else the
    /// config's; the margin on the closed end. The contract's reference
    /// `open + c·(margin·max − open)` keeps the margin only for
    /// `0 ≤ open < margin·max`: a board whose limits break that is refused,
    /// naming them.
    pub fn eyelid_range(&self, limits: Option<(f64, f64)>) -> Result<EyelidRange, String> {
        let (open, max) = limits.unwrap_or((self.eyelid_range_deg[0], self.eyelid_range_deg[1]));
        let range = EyelidRange {
            open,
            max,
            margin: self.eyelid_margin,
        };
        if open >= 0.0 && range.closed_limit() > open {
            Ok(range)
        } else {
            Err(format!(
                "its eyelid limits [{open}, {max}] leave no margin below the closed end \
                 (gazexr needs 0 <= open < {}·max): set face.eyelid_range_deg to what the board takes",
                self.eyelid_margin
            ))
        }
    }
}
