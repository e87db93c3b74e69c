//! The robot's face following the operator's (DESIGN §9): each control
//! tick the operator's openness goes through the eyelid's law
//! ([`gazexr_core::face::eyelid`]) and the face signals through the choice
//! of expressions, in the session; what they ask is handed to threads of
//! their own that drive the face board or the servo face's port and the
//! emotion interface, so a slow or missing face never holds up a tick. At
//! the end the eyelid is opened.
//!
//! The simulated head, `replay` and `sim` run the same laws without those
//! threads ([`FaceDriver::laws_only`]): the simulated eyelid is driven by
//! the session itself, in the robot's own time.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gazexr_core::face::expressions::{Emotion, Expressions, Part};
use gazexr_core::face::eyelid::{closedness, raw_value, Eyelid, EyelidRange};
use gazexr_core::FaceSample;
use gazexr_sync::{error_chain, Latest};
use gazexr_yarp::face::{
    ergocub_emotion, icub_emotion, raw_eyelid, EyelidBoard, EyelidBoardConfig, RawEyelids, RpcPeer,
};
use gazexr_yarp::name::NameServer;
use serde::{Deserialize, Serialize};

use crate::config::{Config, ExpressionsKind, EyelidMode, EyelidsKind, FaceConfig};
use crate::failing::{Failing, Said};

/// What a tick's trace line says of the face.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FaceRecord {
    /// The operator's closedness this tick, where the face data was valid.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub operator_closed: Option<f64>,
    /// The closedness asked of the robot's eyelid.
    pub eyelid_closed: f64,
    /// The eyelid's reference on the board and its newest encoder
    /// reading, where a board drives it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eyelid_reference_deg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eyelid_encoder_deg: Option<f64>,
    /// What the brows and mouth show (`leb`, `reb`, `mou`), where this end
    /// drives the expressions.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expression: Option<[String; 3]>,
}

/// The operator's face as a trace line records it (an *in* field, which
/// `replay` drives the face's laws with again).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorFace {
    /// How long before the tick the face was sampled.
    pub age_s: f64,
    /// Whether the tracker said the face data is valid.
    pub valid: bool,
    /// Each signal the tracker gave, by name (`openness_left`, ...,
    /// `o_shape`: [`gazexr_core::face::NAMED`]).
    pub signals: std::collections::BTreeMap<String, f64>,
}

impl OperatorFace {
    /// `sample` as seen at the tick `t_s`.
    pub fn of(t_s: f64, sample: &FaceSample) -> Self {
        Self {
            age_s: (t_s - sample.sampled_s).max(0.0),
            valid: sample.valid,
            signals: sample
                .signals
                .named()
                .into_iter()
                .map(|(name, value)| (name.to_owned(), value))
                .collect(),
        }
    }

    /// The sample again, at the tick `t_s`; a name that is no signal (a
    /// newer gazexr's) is left out, as is a value that is no number.
    pub fn sample(&self, t_s: f64) -> FaceSample {
        let mut signals = gazexr_core::FaceSignals::default();
        for (name, value) in &self.signals {
            signals.set_named(name, *value);
        }
        let age_s = if self.age_s.is_finite() {
            self.age_s.max(0.0)
        } else {
            0.0
        };
        FaceSample {
            sampled_s: t_s - age_s,
            valid: self.valid,
            signals,
        }
    }
}

/// The face as the session drives it: the laws here, the I/O on threads
/// of their own (the eyelid's, the expressions').
pub struct FaceDriver {
    eyelid: Option<EyelidDriver>,
    expressions: Option<ExpressionDriver>,
}

/// The eyelid's law and its thread.
struct EyelidDriver {
    eyelid: Eyelid,
    out: Arc<Latest<f64>>,
    shared: Arc<Mutex<Shared>>,
    thread: Option<JoinHandle<()>>,
}

/// The expressions' choice and their thread.
struct ExpressionDriver {
    expressions: Expressions,
    out: Arc<Latest<[Emotion; 3]>>,
    thread: Option<JoinHandle<()>>,
    /// Without valid face data for this long, every part goes back to its default.
    timeout_s: f64,
    /// When the last valid face data was sampled.
    valid_s: Option<f64>,
}

/// What the face thread reports back.
#[derive(Debug, Clone, Copy, Default)]
struct Shared {
    range: Option<EyelidRange>,
    encoder_deg: Option<f64>,
}

/// The face thread's longest wait for a closedness: with none, the last
/// one is sent again (a board's velocity watchdog stops a silent axis).
const RESEND_AFTER: Duration = Duration::from_millis(40);
/// How long the face thread waits before trying a missing face again.
const RETRY_AFTER: Duration = Duration::from_secs(2);

impl FaceDriver {
    /// The face of `config.face` on the YARP network at `ns`, named under
    /// `local` (e.g. `/gazexr/robot`); `None` where it drives neither the
    /// eyelid nor the expressions.
    pub fn open(config: &Config, ns: &NameServer, local: &str) -> Option<FaceDriver> {
        let face = &config.face;
        let eyelid = EyelidDriver::open(face, ns, local);
        let expressions = ExpressionDriver::open(face, ns, local);
        (eyelid.is_some() || expressions.is_some()).then_some(FaceDriver {
            eyelid,
            expressions,
        })
    }

    /// The eyelid's law and the choice of expressions of `config.face`,
    /// driving nothing: for the simulated head (whose eyelid the session
    /// drives with [`FaceRecord::eyelid_closed`]), `replay` and `sim`.
    /// Deterministic: the same ticks give the same records.
    pub fn laws_only(config: &Config) -> FaceDriver {
        let face = &config.face;
        FaceDriver {
            eyelid: Some(EyelidDriver::with_end(face, None)),
            expressions: Some(ExpressionDriver::with_end(face, None)),
        }
    }

    /// One tick at `t_s` with the operator's face `sample`: what the trace
    /// records of it.
    pub fn tick(&mut self, t_s: f64, sample: Option<FaceSample>) -> FaceRecord {
        let valid = sample.filter(|s| s.valid);
        let mut record = match &mut self.eyelid {
            Some(e) => e.tick(t_s, valid),
            None => FaceRecord::default(),
        };
        if let Some(x) = &mut self.expressions {
            record.expression = Some(x.tick(t_s, valid));
        }
        record
    }

    /// Tells the threads to end: the eyelid's opens the eyelid. Returns at
    /// once, so the robot can be stopped meanwhile; [`Self::finish`] (or
    /// dropping) waits for them.
    pub fn close(&self) {
        if let Some(e) = &self.eyelid {
            e.out.close();
        }
        if let Some(x) = &self.expressions {
            x.out.close();
        }
    }

    /// Opens the eyelid, leaves the expressions as they are, and waits for
    /// the threads to end (as dropping does).
    pub fn finish(self) {
        drop(self);
    }
}

impl EyelidDriver {
    fn open(face: &FaceConfig, ns: &NameServer, local: &str) -> Option<EyelidDriver> {
        let end: Box<dyn EyelidEnd> = match face.eyelids {
            EyelidsKind::None => return None,
            EyelidsKind::Board => Box::new(BoardEnd::new(face, ns.clone(), local)),
            EyelidsKind::Raw => Box::new(RawEnd::new(face, ns.clone(), local)),
        };
        Some(Self::with_end(face, Some(end)))
    }

    /// The law, and with an `end` the thread that drives it.
    fn with_end(face: &FaceConfig, end: Option<Box<dyn EyelidEnd>>) -> EyelidDriver {
        let out = Latest::shared(1);
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (thread_out, thread_shared) = (out.clone(), shared.clone());
        let thread = end.and_then(|end| {
            std::thread::Builder::new()
                .name("face".into())
                .spawn(move || run(end, &thread_out, &thread_shared))
                .map_err(|e| log::error!("face: cannot start its thread ({e}); the eyelid stays"))
                .ok()
        });
        EyelidDriver {
            eyelid: Eyelid::new(face.eyelid_params()),
            out,
            shared,
            thread,
        }
    }

    fn tick(&mut self, t_s: f64, sample: Option<FaceSample>) -> FaceRecord {
        let operator = sample.and_then(|s| {
            let openness = s.signals.eyes[0];
            closedness([openness.left, openness.right]).map(|c| (s.sampled_s, c))
        });
        let closed = self.eyelid.step(t_s, operator);
        self.out.put(closed);
        let shared = self.shared.lock().map(|s| *s).unwrap_or_default();
        FaceRecord {
            operator_closed: operator.map(|(_, c)| c),
            eyelid_closed: closed,
            eyelid_reference_deg: shared.range.map(|r| r.reference(closed)),
            eyelid_encoder_deg: shared.encoder_deg,
            expression: None,
        }
    }
}

/// Also when the driver is dropped unfinished (a front end that failed):
/// the eyelid is opened and its mode put back before the thread ends.
impl Drop for EyelidDriver {
    fn drop(&mut self) {
        self.out.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl ExpressionDriver {
    fn open(face: &FaceConfig, ns: &NameServer, local: &str) -> Option<ExpressionDriver> {
        let end: Box<dyn EmotionEnd> = match face.expressions {
            ExpressionsKind::None => return None,
            ExpressionsKind::Icub => Box::new(IcubEmotions::new(face, ns.clone(), local)),
            ExpressionsKind::Ergocub => Box::new(ErgocubEmotions::new(face, ns.clone(), local)),
        };
        Some(Self::with_end(face, Some(end)))
    }

    /// The choice, and with an `end` the thread that shows it.
    fn with_end(face: &FaceConfig, end: Option<Box<dyn EmotionEnd>>) -> ExpressionDriver {
        // Checked with the config: its rules are valid here.
        let params = face.expression_params().unwrap_or_default();
        let expressions = Expressions::new(params);
        let out = Latest::shared(1);
        out.put(expressions.all().map(|(_, e)| e));
        let thread_out = out.clone();
        let thread = end.and_then(|end| {
            std::thread::Builder::new()
                .name("face-expressions".into())
                .spawn(move || run_emotions(end, &thread_out))
                .map_err(|e| log::error!("face: cannot start the expressions' thread ({e})"))
                .ok()
        });
        ExpressionDriver {
            expressions,
            out,
            thread,
            timeout_s: face.timeout_s,
            valid_s: None,
        }
    }

    /// Takes the tick's signals at `t_s` (none: the expressions hold, and
    /// go back to the default after the timeout, as the eyelid opens);
    /// what each part shows now.
    fn tick(&mut self, t_s: f64, sample: Option<FaceSample>) -> [String; 3] {
        let changed = match sample {
            Some(s) => {
                self.valid_s = Some(s.sampled_s.min(t_s));
                !self.expressions.update(&s.signals).is_empty()
            }
            None if self.valid_s.is_some_and(|v| t_s - v > self.timeout_s) => {
                self.valid_s = None;
                !self
                    .expressions
                    .update(&gazexr_core::FaceSignals::default())
                    .is_empty()
            }
            None => false,
        };
        if changed {
            self.out.put(self.expressions.all().map(|(_, e)| e));
        }
        self.expressions.all().map(|(_, e)| e.code().to_owned())
    }
}

impl Drop for ExpressionDriver {
    fn drop(&mut self) {
        self.out.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Where the closedness goes: a face board's axis or a servo face's port.
trait EyelidEnd: Send {
    /// Drives the eyelid to `closed`; its encoder where it has one.
    fn drive(&mut self, closed: f64, shared: &Mutex<Shared>) -> Result<(), String>;
    /// Opens the eyelid and lets the face go.
    fn finish(&mut self);
    /// What the face is called in the log.
    fn name(&self) -> String;
}

/// Drives `end` with each closedness until the box closes, then opens the
/// eyelid. A face that fails is said once, and tried again now and then.
fn run(mut end: Box<dyn EyelidEnd>, out: &Latest<f64>, shared: &Mutex<Shared>) {
    let mut closed = 0.0;
    let mut retry = Retry::new("the eyelid is not driven", "driven again");
    while !out.is_closed() {
        if let Some(c) = out.drain_wait(RESEND_AFTER).pop() {
            closed = c;
        }
        if retry.waiting() {
            continue;
        }
        let result = end.drive(closed, shared);
        retry.after(&end.name(), result);
    }
    end.finish();
}

/// A face end's failures, said as [`Failing`] says them, and the next
/// try held off for [`RETRY_AFTER`].
struct Retry {
    /// What a failure means for the face, and what a recovery says.
    failed: &'static str,
    recovered: &'static str,
    failing: Failing,
    retry_at: Instant,
}

impl Retry {
    fn new(failed: &'static str, recovered: &'static str) -> Self {
        Self {
            failed,
            recovered,
            failing: Failing::default(),
            retry_at: Instant::now(),
        }
    }

    /// Whether the next try is still held off.
    fn waiting(&self) -> bool {
        Instant::now() < self.retry_at
    }

    /// Takes a try's result for the end called `name`; whether it failed.
    fn after(&mut self, name: &str, result: Result<(), String>) -> bool {
        let failed = result.is_err();
        match self.failing.after(result) {
            Said::Recovered => log::info!("face: {name} {}", self.recovered),
            Said::Failed { why, failures } => log::error!(
                "face: {name}: {why}; {} (the eyes go on); trying again every {} s \
                 ({failures} failure(s) so far)",
                self.failed,
                RETRY_AFTER.as_secs(),
            ),
            Said::Nothing => {}
        }
        if failed {
            self.retry_at = Instant::now() + RETRY_AFTER;
        }
        failed
    }
}

/// A face board's eyelid axis, connected on first use.
struct BoardEnd {
    face: FaceConfig,
    ns: NameServer,
    cfg: EyelidBoardConfig,
    board: Option<(EyelidBoard, EyelidRange)>,
    /// The axis's mode before gazexr first drove it: what goes back at the end.
    found_mode: Option<u32>,
    /// A stale encoder was said (once per stretch).
    stale_said: bool,
    /// The drive's "driving" line was said (once).
    driving_said: bool,
}

/// An eyelid reading older than this is no reading: velocity mode stops
/// rather than steer by where the lid was (the board's state stream may
/// stall while its command port still works).
const ENCODER_STALE: Duration = Duration::from_millis(100);

impl BoardEnd {
    fn new(face: &FaceConfig, ns: NameServer, local: &str) -> Self {
        let cfg = EyelidBoardConfig {
            remote: face.board.clone(),
            local: format!("{local}/face"),
            axis: face.eyelid_axis.clone(),
            velocity: face.eyelid_mode == EyelidMode::Velocity,
            ref_speed_deg_s: face.eyelid_ref_speed_deg_s,
            listen_host: std::net::IpAddr::from([127, 0, 0, 1]),
            timeout: Duration::from_secs(1),
        };
        Self {
            face: face.clone(),
            ns,
            cfg,
            board: None,
            found_mode: None,
            stale_said: false,
            driving_said: false,
        }
    }

    fn connect(&mut self) -> Result<(), String> {
        if self.board.is_some() {
            return Ok(());
        }
        let mut board = EyelidBoard::connect(&self.ns, &self.cfg).map_err(|e| error_chain(&e))?;
        // Kept from the first connection: a later one finds gazexr's own mode.
        self.found_mode.get_or_insert(board.found_mode());
        let limits = board.limits().map_err(|e| error_chain(&e))?;
        let range = self.face.eyelid_range(limits)?;
        let axis = board.axis();
        self.board = Some((board, range));
        if std::mem::replace(&mut self.driving_said, true) {
            return Ok(());
        }
        log::info!(
            "face: {} axis {} drives the eyelid in {} mode, open {} to closed {:.1} ({} × {})",
            self.cfg.remote,
            axis,
            if self.cfg.velocity {
                "velocity"
            } else {
                "position"
            },
            range.open,
            range.closed_limit(),
            range.margin,
            range.max
        );
        Ok(())
    }

    /// How long the opening at the end may take: the way at the reference
    /// speed, and half a second (at most 5 s).
    fn open_wait(&self, range: &EyelidRange) -> Duration {
        let way_deg = (range.closed_limit() - range.open).abs();
        let s = way_deg / self.face.eyelid_ref_speed_deg_s.max(1.0) + 0.5;
        Duration::from_secs_f64(s.min(5.0))
    }
}

impl EyelidEnd for BoardEnd {
    fn drive(&mut self, closed: f64, shared: &Mutex<Shared>) -> Result<(), String> {
        self.connect()?;
        let Some((board, range)) = self.board.as_mut() else {
            return Ok(());
        };
        let reference = range.reference(closed);
        let reading = board.encoder();
        if let Ok(mut s) = shared.lock() {
            s.range = Some(*range);
            s.encoder_deg = reading.map(|(deg, _)| deg);
        }
        let fresh = reading.filter(|(_, at)| at.elapsed() <= ENCODER_STALE);
        if reading.is_some() && fresh.is_none() && !std::mem::replace(&mut self.stale_said, true) {
            log::warn!(
                "face: {}'s eyelid readings are over {} ms old; the eyelid is held still",
                self.cfg.remote,
                ENCODER_STALE.as_millis()
            );
        }
        if fresh.is_some() {
            self.stale_said = false;
        }
        let encoder = fresh.map(|(deg, _)| deg);
        let sent = if self.cfg.velocity {
            // No fresh reading: nothing to close the loop on.
            let v = encoder.map_or(0.0, |e| {
                range.velocity(
                    reference,
                    e,
                    self.face.eyelid_gain,
                    self.face.eyelid_max_velocity_deg_s,
                )
            });
            board.command_velocity(v)
        } else {
            board.command_position(reference)
        };
        sent.map_err(|e| {
            self.board = None;
            error_chain(&e)
        })
    }

    /// Opens the eyelid and puts its first-found mode back, connecting
    /// once more where the last drive failed.
    fn finish(&mut self) {
        if self.board.is_none() && self.found_mode.is_some() {
            if let Err(why) = self.connect() {
                log::warn!(
                    "face: cannot reach {} to open the eyelid at the end: {why}",
                    self.cfg.remote
                );
            }
        }
        let wait = self.board.as_ref().map(|(_, r)| self.open_wait(r));
        if let (Some((board, range)), Some(wait), Some(mode)) =
            (self.board.as_mut(), wait, self.found_mode)
        {
            match board.open_and_release(range.open, wait, mode) {
                Ok(()) => log::info!("face: the eyelid opened, its mode put back"),
                Err(e) => log::warn!("face: opening the eyelid at the end: {}", error_chain(&e)),
            }
        }
    }

    fn name(&self) -> String {
        format!("face board {}", self.cfg.remote)
    }
}

/// A servo face's eyelid port.
struct RawEnd {
    face: FaceConfig,
    ns: NameServer,
    from: String,
    port: Option<RawEyelids>,
}

impl RawEnd {
    fn new(face: &FaceConfig, ns: NameServer, local: &str) -> Self {
        Self {
            face: face.clone(),
            ns,
            from: format!("{local}/face/raw:o"),
            port: None,
        }
    }

    fn send(&mut self, closed: f64) -> Result<(), String> {
        if self.port.is_none() {
            let port = RawEyelids::connect(
                &self.ns,
                &self.face.raw_port,
                &self.from,
                Duration::from_secs(1),
            )
            .map_err(|e| error_chain(&e))?;
            self.port = Some(port);
        }
        let command = raw_eyelid(raw_value(closed, self.face.raw_open, self.face.raw_close));
        let Some(port) = self.port.as_mut() else {
            return Ok(());
        };
        port.send(&command).map_err(|e| {
            self.port = None;
            error_chain(&e)
        })
    }
}

impl EyelidEnd for RawEnd {
    fn drive(&mut self, closed: f64, _shared: &Mutex<Shared>) -> Result<(), String> {
        self.send(closed)
    }

    fn finish(&mut self) {
        if let Err(e) = self.send(0.0) {
            log::warn!("face: opening the servo eyelid at the end: {e}");
        }
    }

    fn name(&self) -> String {
        format!("servo face port {}", self.face.raw_port)
    }
}

/// How long one call to the emotion interface may take.
const EMOTION_CALL: Duration = Duration::from_secs(1);

/// Where the expressions go: the iCub emotion interface or ergoCub's.
trait EmotionEnd: Send {
    /// Connects where not connected; whether a connection was made now
    /// (every part is then sent again).
    fn connect(&mut self) -> Result<bool, String>;
    /// Whether the peer closed the connection (noticed without a call).
    fn peer_gone(&mut self) -> bool;
    fn disconnect(&mut self);
    /// Shows `shown` (one per part, `leb reb mou`); `sent` is what the
    /// peer shows now (`None`: not known). Sends only what differs.
    fn show(&mut self, shown: [Emotion; 3], sent: &mut [Option<Emotion>; 3]) -> Result<(), String>;
    fn name(&self) -> String;
}

/// Sends each change of the wanted expressions, and every part again
/// after a (re)connection, until the box closes; a peer that fails or
/// hangs is dropped (said once per reason) and tried again every 2 s.
fn run_emotions(mut end: Box<dyn EmotionEnd>, wanted: &Latest<[Emotion; 3]>) {
    let mut shown = [Emotion::Neutral; 3];
    let mut sent: [Option<Emotion>; 3] = [None; 3];
    let mut retry = Retry::new(
        "the expressions are not shown",
        "shows the expressions again",
    );
    while !wanted.is_closed() {
        if let Some(w) = wanted.drain_wait(Duration::from_millis(100)).pop() {
            shown = w;
        }
        if end.peer_gone() {
            end.disconnect();
            sent = [None; 3];
        }
        if retry.waiting() {
            continue;
        }
        let result = end.connect().and_then(|new| {
            if new {
                sent = [None; 3];
            }
            end.show(shown, &mut sent)
        });
        if retry.after(&end.name(), result) {
            end.disconnect();
            sent = [None; 3];
        }
    }
}

/// The iCub emotion interface: `[set] [leb|reb|mou] [code]`, per part.
struct IcubEmotions {
    peer: RpcPeer,
}

impl IcubEmotions {
    fn new(face: &FaceConfig, ns: NameServer, local: &str) -> Self {
        Self {
            peer: RpcPeer::new(
                ns,
                &face.emotions_port,
                &format!("{local}/face/emotions:o"),
                EMOTION_CALL,
            ),
        }
    }
}

impl EmotionEnd for IcubEmotions {
    fn connect(&mut self) -> Result<bool, String> {
        self.peer.connect().map_err(|e| error_chain(&e))
    }
    fn peer_gone(&mut self) -> bool {
        self.peer.peer_gone()
    }
    fn disconnect(&mut self) {
        self.peer.disconnect();
    }
    fn show(&mut self, shown: [Emotion; 3], sent: &mut [Option<Emotion>; 3]) -> Result<(), String> {
        for (k, part) in Part::ALL.into_iter().enumerate() {
            if sent[k] == Some(shown[k]) {
                continue;
            }
            self.peer
                .call_checked(&icub_emotion(part.code(), shown[k].code()))
                .map_err(|e| error_chain(&e))?;
            sent[k] = Some(shown[k]);
        }
        Ok(())
    }
    fn name(&self) -> String {
        format!("emotion interface {}", self.peer.port())
    }
}

/// ergoCub's emotions: one for the whole face, the mouth's unless it is
/// neutral, then the brows'; `setEmotion <name>` by `face.ergocub_names`.
struct ErgocubEmotions {
    peer: RpcPeer,
    names: std::collections::BTreeMap<String, String>,
}

impl ErgocubEmotions {
    fn new(face: &FaceConfig, ns: NameServer, local: &str) -> Self {
        Self {
            peer: RpcPeer::new(
                ns,
                &face.ergocub_port,
                &format!("{local}/face/ergocub:o"),
                EMOTION_CALL,
            ),
            names: face.ergocub_names.clone(),
        }
    }
}

impl EmotionEnd for ErgocubEmotions {
    fn connect(&mut self) -> Result<bool, String> {
        self.peer.connect().map_err(|e| error_chain(&e))
    }
    fn peer_gone(&mut self) -> bool {
        self.peer.peer_gone()
    }
    fn disconnect(&mut self) {
        self.peer.disconnect();
    }
    fn show(&mut self, shown: [Emotion; 3], sent: &mut [Option<Emotion>; 3]) -> Result<(), String> {
        let whole = match shown[2] {
            Emotion::Neutral => shown[0],
            mouth => mouth,
        };
        // One emotion for the face: kept in the mouth's slot.
        if sent[2] == Some(whole) {
            return Ok(());
        }
        let name = self
            .names
            .get(whole.code())
            .cloned()
            .unwrap_or_else(|| "neutral".to_owned());
        self.peer
            .call_checked(&ergocub_emotion(&name))
            .map_err(|e| error_chain(&e))?;
        *sent = [Some(whole); 3];
        Ok(())
    }
    fn name(&self) -> String {
        format!("ergoCub emotions {}", self.peer.port())
    }
}
