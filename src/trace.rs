//! The trace: JSON lines, one object per control tick (docs/design.md §7).
//!
//! `t_s`, `gaze` and `measured` are the inputs; the rest is what the
//! controller made of them, so a trace is also a replay input. Floats are
//! written and read back bit-exactly (serde_json's `float_roundtrip`).

use std::io::{BufRead, BufWriter, Write};
use std::path::Path;

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

use gazexr_core::{
    DeadZoneState, GazeSample, HeadAngles, JointAngles, JointVelocities, NeckAngles,
    NeckVelocities, Ray, Stereo, TickOutput,
};

/// A gaze ray as the trace writes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RayRecord {
    pub(crate) origin_m: [f64; 3],
    pub direction: [f64; 3],
}

/// What the eye tracker said beyond the rays, per tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerRecord {
    /// `htc`, `fb` or `ext` (the OpenXR extension), or the fallback source's name.
    pub source: String,
    /// Each eye's openness, 0 (closed) to 1, where the tracker reports it.
    #[serde(default)]
    pub openness: Stereo<Option<f64>>,
    /// How long before `t_s` each eye's sample was taken, where the tracker says.
    #[serde(default)]
    pub age_s: Stereo<Option<f64>>,
}

impl TrackerRecord {
    /// The ages with "not said" as 0 (sampled at the tick).
    pub(crate) fn ages_s(&self) -> Stereo<f64> {
        self.age_s
            .map(|_, a| a.filter(|a| a.is_finite() && *a >= 0.0).unwrap_or(0.0))
    }
}

/// One line of a trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "TraceLine", into = "TraceLine")]
pub struct TraceRecord {
    pub t_s: f64,
    pub gaze: Stereo<Option<RayRecord>>,
    /// The operator's head relative to the reference (DESIGN §8), an *in*
    /// field; `None`: at the reference (a trace from before head motion).
    pub head: Option<HeadAngles>,
    /// The head at the gaze sample's own time, which the rays were put
    /// into the world with (*in*; absent: the tick's `head`).
    pub head_at_sample: Option<HeadAngles>,
    /// A non-finite reading is written as `null` (JSON has no NaN) and read
    /// back as NaN, so a trace with one replays (to a zero command).
    pub measured: JointAngles,
    /// The neck's reading at that tick, from a robot with a neck (*in*).
    pub measured_neck: Option<NeckAngles>,
    pub hit_m: Stereo<Option<[f64; 2]>>,
    pub hit_px: Stereo<Option<[f64; 2]>>,
    pub deadzone: Option<Stereo<DeadZoneState>>,
    pub command: Option<JointVelocities>,
    /// The neck's command, from a robot with a neck.
    pub neck_command: Option<NeckVelocities>,
    /// The eye tracker's own facts (an *in* field: replay uses the ages).
    pub tracker: Option<TrackerRecord>,
    /// Encoder readings refused as implausible so far in the run (written once there is one).
    pub implausible_readings: Option<u64>,
    /// The operator's face the source gave this tick (DESIGN §9; *in*).
    pub operator_face: Option<crate::face::OperatorFace>,
    /// The face this tick (DESIGN §9), where this end drives it.
    pub face: Option<crate::face::FaceRecord>,
    /// Extra per-tick facts from the program that wrote the trace
    /// (display and world-lock figures, frame statistics); not read back.
    pub extra: Option<serde_json::Value>,
}

/// A trace line as JSON spells it: the neck's fields sit inside
/// `measured` and `command` (DESIGN §8, `neck_pitch_deg`, ...).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TraceLine {
    t_s: f64,
    gaze: Stereo<Option<RayRecord>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    head: Option<HeadRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    head_at_sample: Option<HeadRecord>,
    measured: MeasuredRecord,
    #[serde(default)]
    hit_m: Stereo<Option<[f64; 2]>>,
    #[serde(default)]
    hit_px: Stereo<Option<[f64; 2]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    deadzone: Option<Stereo<DeadZoneState>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    command: Option<CommandRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tracker: Option<TrackerRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    implausible_readings: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    operator_face: Option<crate::face::OperatorFace>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    face: Option<crate::face::FaceRecord>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    extra: Option<serde_json::Value>,
}

/// The head's angles; a missing one is 0 (as in a scenario's keyframes).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HeadRecord {
    #[serde(default)]
    yaw_deg: f64,
    #[serde(default)]
    pitch_deg: f64,
    #[serde(default)]
    roll_deg: f64,
}

impl HeadRecord {
    fn angles(self) -> HeadAngles {
        HeadAngles {
            yaw_deg: self.yaw_deg,
            pitch_deg: self.pitch_deg,
            roll_deg: self.roll_deg,
        }
    }

    fn of(h: HeadAngles) -> Self {
        Self {
            yaw_deg: h.yaw_deg,
            pitch_deg: h.pitch_deg,
            roll_deg: h.roll_deg,
        }
    }
}

/// `measured`: each eye angle must be there, `null` for a non-finite one;
/// the neck's three come together or not at all.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct MeasuredRecord {
    #[serde(deserialize_with = "present")]
    tilt_deg: Option<f64>,
    #[serde(deserialize_with = "present")]
    version_deg: Option<f64>,
    #[serde(deserialize_with = "present")]
    vergence_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    neck_pitch_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    neck_roll_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    neck_yaw_deg: Option<f64>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CommandRecord {
    tilt_deg_s: f64,
    version_deg_s: f64,
    vergence_deg_s: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    neck_pitch_deg_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    neck_roll_deg_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    neck_yaw_deg_s: Option<f64>,
}

/// A field that must be there, though its value may be `null`.
fn present<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    Option::<f64>::deserialize(d)
}

/// Three optional joints as one: absent when none is there, a missing
/// one NaN (unknown) when the others are.
fn three(values: [Option<f64>; 3]) -> Option<[f64; 3]> {
    values
        .iter()
        .any(Option::is_some)
        .then(|| values.map(|v| v.unwrap_or(f64::NAN)))
}

/// A non-finite number as JSON's `null` (what serde_json writes for NaN anyway).
fn finite_or_none(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl From<TraceLine> for TraceRecord {
    fn from(l: TraceLine) -> Self {
        let m = l.measured;
        let angle = |v: Option<f64>| v.unwrap_or(f64::NAN);
        let measured_neck = three([m.neck_pitch_deg, m.neck_roll_deg, m.neck_yaw_deg]).map(
            |[pitch_deg, roll_deg, yaw_deg]| NeckAngles {
                pitch_deg,
                roll_deg,
                yaw_deg,
            },
        );
        let neck_command = l.command.and_then(|c| {
            three([c.neck_pitch_deg_s, c.neck_roll_deg_s, c.neck_yaw_deg_s]).map(
                |[pitch_deg_s, roll_deg_s, yaw_deg_s]| NeckVelocities {
                    pitch_deg_s,
                    roll_deg_s,
                    yaw_deg_s,
                },
            )
        });
        Self {
            t_s: l.t_s,
            gaze: l.gaze,
            head: l.head.map(HeadRecord::angles),
            head_at_sample: l.head_at_sample.map(HeadRecord::angles),
            measured: JointAngles {
                tilt_deg: angle(m.tilt_deg),
                version_deg: angle(m.version_deg),
                vergence_deg: angle(m.vergence_deg),
            },
            measured_neck,
            hit_m: l.hit_m,
            hit_px: l.hit_px,
            deadzone: l.deadzone,
            command: l.command.map(|c| JointVelocities {
                tilt_deg_s: c.tilt_deg_s,
                version_deg_s: c.version_deg_s,
                vergence_deg_s: c.vergence_deg_s,
            }),
            neck_command,
            tracker: l.tracker,
            implausible_readings: l.implausible_readings,
            operator_face: l.operator_face,
            face: l.face,
            extra: l.extra,
        }
    }
}

impl From<TraceRecord> for TraceLine {
    fn from(r: TraceRecord) -> Self {
        let (m, n) = (r.measured, r.measured_neck);
        let nc = r.neck_command;
        Self {
            t_s: r.t_s,
            gaze: r.gaze,
            head: r.head.map(HeadRecord::of),
            head_at_sample: r.head_at_sample.map(HeadRecord::of),
            measured: MeasuredRecord {
                tilt_deg: finite_or_none(m.tilt_deg),
                version_deg: finite_or_none(m.version_deg),
                vergence_deg: finite_or_none(m.vergence_deg),
                neck_pitch_deg: n.map(|n| n.pitch_deg),
                neck_roll_deg: n.map(|n| n.roll_deg),
                neck_yaw_deg: n.map(|n| n.yaw_deg),
            },
            hit_m: r.hit_m,
            hit_px: r.hit_px,
            deadzone: r.deadzone,
            command: r.command.map(|c| CommandRecord {
                tilt_deg_s: c.tilt_deg_s,
                version_deg_s: c.version_deg_s,
                vergence_deg_s: c.vergence_deg_s,
                neck_pitch_deg_s: nc.map(|v| v.pitch_deg_s),
                neck_roll_deg_s: nc.map(|v| v.roll_deg_s),
                neck_yaw_deg_s: nc.map(|v| v.yaw_deg_s),
            }),
            tracker: r.tracker,
            implausible_readings: r.implausible_readings,
            operator_face: r.operator_face,
            face: r.face,
            extra: r.extra,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    #[error("line {line}: {field}: {message}")]
    Field {
        line: usize,
        field: String,
        message: String,
    },
    #[error("line {line}: not valid JSON: {message}")]
    Syntax { line: usize, message: String },
    #[error("line {line}: cannot read")]
    Read { line: usize, source: std::io::Error },
}

impl RayRecord {
    pub fn from_ray(ray: &Ray) -> Self {
        Self {
            origin_m: ray.origin.to_array(),
            direction: ray.direction.to_array(),
        }
    }

    pub fn to_ray(&self) -> Ray {
        Ray::new(
            DVec3::from_array(self.origin_m),
            DVec3::from_array(self.direction),
        )
    }
}

fn to_pair(p: Option<DVec2>) -> Option<[f64; 2]> {
    p.map(|p| p.to_array())
}

impl TraceRecord {
    /// A record of the inputs only.
    pub fn input(t_s: f64, gaze: &GazeSample, measured: JointAngles) -> Self {
        Self {
            t_s,
            gaze: gaze.map(|_, ray| ray.as_ref().map(RayRecord::from_ray)),
            head: None,
            head_at_sample: None,
            operator_face: None,
            face: None,
            measured,
            measured_neck: None,
            hit_m: Stereo::default(),
            hit_px: Stereo::default(),
            deadzone: None,
            command: None,
            neck_command: None,
            tracker: None,
            implausible_readings: None,
            extra: None,
        }
    }

    pub fn gaze_sample(&self) -> GazeSample {
        self.gaze.map(|_, r| r.as_ref().map(RayRecord::to_ray))
    }

    /// The gaze to run through a controller again: a combined tracker's one
    /// ray, recorded for both eyes, split as the headset now does
    /// (docs/design.md §3.1) when `split` is given.
    pub fn replay_gaze(&self, split: Option<&gazexr_core::CombinedGaze>) -> GazeSample {
        let sample = self.gaze_sample();
        split.map_or(sample, |c| c.split_if_combined(&sample))
    }

    /// How long before `t_s` each eye's sample was taken, as the tracker
    /// said (0 where it did not).
    pub fn sample_ages_s(&self) -> Stereo<f64> {
        self.tracker
            .as_ref()
            .map_or(Stereo::new(0.0, 0.0), TrackerRecord::ages_s)
    }

    /// Fills in what the controller computed.
    pub fn complete(&mut self, out: &TickOutput) {
        self.hit_m = out.hit_m.map(|_, p| to_pair(*p));
        self.hit_px = out.hit_px.map(|_, p| to_pair(*p));
        self.deadzone = Some(out.deadzone);
        self.command = Some(out.command);
    }

    /// Parses one line; `line` (1-based) names it in errors.
    pub fn parse_line(text: &str, line: usize) -> Result<Self, TraceError> {
        let mut de = serde_json::Deserializer::from_str(text);
        let record: Self = serde_path_to_error::deserialize(&mut de).map_err(|e| {
            let field = e.path().to_string();
            let inner = e.into_inner();
            if inner.is_syntax() || inner.is_eof() {
                TraceError::Syntax {
                    line,
                    message: inner.to_string(),
                }
            } else {
                TraceError::Field {
                    line,
                    field: if field == "." { "(line)".into() } else { field },
                    message: inner.to_string(),
                }
            }
        })?;
        de.end().map_err(|e| TraceError::Syntax {
            line,
            message: e.to_string(),
        })?;
        if !record.t_s.is_finite() {
            return Err(TraceError::Field {
                line,
                field: "t_s".into(),
                message: format!("must be finite, got {}", record.t_s),
            });
        }
        Ok(record)
    }

    pub fn to_line(&self) -> String {
        // Plain data of finite numbers; serialising cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// Reads every non-empty line of a trace. A last line without its newline
/// that does not parse was cut by a kill mid-write: it is skipped with a
/// warning; a bad line anywhere else is an error.
pub fn read_trace(mut reader: impl BufRead) -> Result<Vec<TraceRecord>, TraceError> {
    let mut records = Vec::new();
    let mut bytes = Vec::new();
    for line_no in 1.. {
        bytes.clear();
        let read = reader
            .read_until(b'\n', &mut bytes)
            .map_err(|source| TraceError::Read {
                line: line_no,
                source,
            })?;
        if read == 0 {
            break;
        }
        let whole = bytes.ends_with(b"\n");
        let text = match std::str::from_utf8(&bytes) {
            Ok(text) => text,
            // A kill can cut a character in two, too.
            Err(e) if !whole => {
                log::warn!("skipping line {line_no}, cut short at the end of the trace ({e})");
                break;
            }
            Err(e) => {
                return Err(TraceError::Read {
                    line: line_no,
                    source: std::io::Error::new(std::io::ErrorKind::InvalidData, e),
                })
            }
        };
        if text.trim().is_empty() {
            continue;
        }
        match TraceRecord::parse_line(text.trim_end_matches(['\n', '\r']), line_no) {
            Ok(record) => records.push(record),
            Err(e) if !whole => {
                log::warn!("skipping line {line_no}, cut short at the end of the trace ({e})");
                break;
            }
            Err(e) => return Err(e),
        }
    }
    Ok(records)
}

/// A file of JSON lines could not be written.
#[derive(Debug, thiserror::Error)]
pub enum TraceWriteError {
    #[error("cannot create folder {folder}")]
    Folder {
        folder: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot write {name}")]
    Write {
        /// The file's path, or what the writer is ("to standard output").
        name: String,
        #[source]
        source: std::io::Error,
    },
}

/// Where a run writes its JSON lines (a trace, a frame log), written once
/// for every front-end. The first write error is kept and nothing more is
/// written after it, so a full disk never stops the control loop; the caller
/// looks at [`TraceSink::failed`] when it wants to stop, and gets the error
/// from [`TraceSink::finish`].
///
/// Offline runs (`sim`, `replay`) write inline: every line, however slow
/// the disk. Live loops move the sink to a background thread first
/// ([`TraceSink::in_background`]), so that a stalled disk or pipe costs
/// lines, counted and reported at the end, never a control tick or a frame.
pub struct TraceSink {
    name: String,
    out: SinkOut,
}

enum SinkOut {
    Inline {
        writer: Box<dyn Write + Send>,
        lines: u64,
        error: Option<std::io::Error>,
    },
    Background(gazexr_sync::BackgroundWriter),
    /// Only while moving between the two.
    Moving,
}

impl TraceSink {
    /// Creates `path`, and its folder, buffered.
    pub fn create(path: &Path) -> Result<Self, TraceWriteError> {
        if let Some(folder) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(folder).map_err(|source| TraceWriteError::Folder {
                folder: folder.display().to_string(),
                source,
            })?;
        }
        let name = path.display().to_string();
        match std::fs::File::create(path) {
            Ok(file) => Ok(Self::to_writer(name, BufWriter::new(file))),
            Err(source) => Err(TraceWriteError::Write { name, source }),
        }
    }

    /// Lines into `writer`, called `name` in messages.
    pub fn to_writer(name: impl Into<String>, writer: impl Write + Send + 'static) -> Self {
        Self {
            name: name.into(),
            out: SinkOut::Inline {
                writer: Box::new(writer),
                lines: 0,
                error: None,
            },
        }
    }

    /// The same sink written by a thread of its own, holding at most
    /// `capacity` lines not yet written (past that, new lines are dropped
    /// and counted).
    pub(crate) fn in_background(mut self, capacity: usize) -> Result<Self, TraceWriteError> {
        let SinkOut::Inline { writer, error, .. } =
            std::mem::replace(&mut self.out, SinkOut::Moving)
        else {
            return Ok(self);
        };
        if let Some(source) = error {
            return Err(TraceWriteError::Write {
                name: self.name,
                source,
            });
        }
        match gazexr_sync::BackgroundWriter::spawn(&self.name, Some(writer), capacity) {
            Ok(w) => {
                self.out = SinkOut::Background(w);
                Ok(self)
            }
            Err(source) => Err(TraceWriteError::Write {
                name: self.name,
                source,
            }),
        }
    }

    /// The path or name given at creation.
    pub(crate) fn name(&self) -> &str {
        &self.name
    }

    /// One record as a line.
    pub fn write(&mut self, record: &TraceRecord) {
        self.write_line(&record.to_line());
    }

    /// One line as it is (it holds no newline), flushed whole: a run killed
    /// at any moment leaves every line written before, and at most the one
    /// being written cut (which `read_trace` then skips).
    pub(crate) fn write_line(&mut self, line: &str) {
        match &mut self.out {
            SinkOut::Inline {
                writer,
                lines,
                error,
            } => {
                if error.is_some() {
                    return;
                }
                match writeln!(writer, "{line}").and_then(|()| writer.flush()) {
                    Ok(()) => *lines += 1,
                    Err(e) => *error = Some(e),
                }
            }
            SinkOut::Background(w) => {
                w.line(line.to_owned());
            }
            SinkOut::Moving => {}
        }
    }

    /// Whether a write has failed (later lines are dropped).
    pub(crate) fn failed(&self) -> bool {
        match &self.out {
            SinkOut::Inline { error, .. } => error.is_some(),
            SinkOut::Background(w) => w.failed(),
            SinkOut::Moving => false,
        }
    }

    /// Lines written so far.
    pub fn lines(&self) -> u64 {
        match &self.out {
            SinkOut::Inline { lines, .. } => *lines,
            SinkOut::Background(w) => w.written(),
            SinkOut::Moving => 0,
        }
    }

    /// Flushes; the lines written, or the first error. Lines a slow sink
    /// made the background writer drop are said in the log.
    pub fn finish(mut self) -> Result<u64, TraceWriteError> {
        let name = std::mem::take(&mut self.name);
        let (written, error) = match std::mem::replace(&mut self.out, SinkOut::Moving) {
            SinkOut::Inline {
                mut writer,
                lines,
                error,
            } => (lines, error.map_or_else(|| writer.flush().err(), Some)),
            SinkOut::Background(w) => {
                let report = w.finish();
                if report.dropped > 0 && report.error.is_none() {
                    log::warn!(
                        "{name}: {} lines dropped: it took them slower than they came",
                        report.dropped
                    );
                }
                (report.written, report.error)
            }
            SinkOut::Moving => (0, None),
        };
        match error {
            None => Ok(written),
            Some(source) => Err(TraceWriteError::Write { name, source }),
        }
    }
}
