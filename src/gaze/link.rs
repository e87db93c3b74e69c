//! The operator's gaze between two gazexr processes over YARP, for long
//! links: a viewer next to the operator sends each control tick's gaze
//! rays, stamped on its clock ([`GazeSender`]); `gazexr robot`, next to the
//! robot, takes them on its gaze port as its gaze source ([`PortGaze`]).
//!
//! A message is the Bottle `"gaze" SEQ TIME (left OX OY OZ DX DY DZ) (right)`
//! with the YARP Stamp envelope `SEQ TIME`: rays in the headset frame h
//! (docs/design.md §1), as in traces; an eye list with its name alone has no
//! sample. `TIME` is the sender's clock in seconds (Unix time, as YARP's).
//! `yarp read /any /gazexr/gaze:i`-style tools can show and write it.
//!
//! Staleness: the receiver maps each stamp onto its own clock with the
//! link's fastest delivery seen so far (the clocks need not agree), so a
//! message that waited in a queue, or that was stamped long before it was
//! sent, is older than `robot.gaze_stale_after_s` and counts as no gaze;
//! so does silence. The controller's own hold-over (`gaze_timeout_s`)
//! then stops the eyes.

use std::net::IpAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use glam::{DQuat, DVec3};

use crate::gaze::auth::{Counter, GazeKey, ReplayGuard};
use crate::gaze::{GazeSource, ShownFrame};
use gazexr_core::clock::ClockMap;
use gazexr_core::{CombinedGaze, Eye, GazeSample, Ray, Stereo};
use gazexr_sync::error_chain;
use gazexr_sync::Latest;
use gazexr_yarp::bottle::{self, Value};
use gazexr_yarp::envelope::Stamp;
use gazexr_yarp::name::NameServer;
use gazexr_yarp::port::{open_connection, InputPort, Received};
use gazexr_yarp::wire::Connection;
use gazexr_yarp::{Limits, YarpError};

/// The first word of every gaze message.
pub(crate) const MESSAGE_TAG: &str = "gaze";

/// The version of the link's protocol this gazexr speaks. Every message
/// says which it speaks, as its second item `(version N)`, and a viewer
/// says it on connecting (`gaze-link N`, answered with the robot's); both
/// ends must speak the same. Version 1 was the protocol before versions:
/// its messages carry none (`"gaze" SEQ TIME ...`).
pub const LINK_VERSION: i64 = 2;

/// The first word of a message's version item.
pub(crate) const VERSION_TAG: &str = "version";

/// The most (viewer, version) pairs a mismatch is said of, each once.
const VERSIONS_SAID_MAX: usize = 16;

/// The first word of a viewer's hello, and of the robot's answer to it.
pub(crate) const HELLO_TAG: &str = "gaze-link";

/// What a payload on the gaze port is, by the version it speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Spoken {
    /// A viewer's hello, `gaze-link N`.
    Hello(i64),
    /// A gaze message of version N (1: one without a version item).
    Message(i64),
    /// Neither: malformed as far as versions go (the decoder says how).
    Unknown,
}

impl Spoken {
    /// Reads only as far as the version: a message of another version may
    /// be shaped otherwise after it.
    pub(crate) fn of(items: &[Value]) -> Spoken {
        let first = items.first().and_then(Value::as_str);
        match (first, items.get(1)) {
            (Some(HELLO_TAG), Some(v)) => v.as_i64().map_or(Spoken::Unknown, Spoken::Hello),
            (Some(MESSAGE_TAG), Some(Value::List(item))) => match item.as_slice() {
                [tag, v] if tag.as_str() == Some(VERSION_TAG) => {
                    v.as_i64().map_or(Spoken::Unknown, Spoken::Message)
                }
                _ => Spoken::Unknown,
            },
            (Some(MESSAGE_TAG), Some(v)) if v.as_i64().is_some() => Spoken::Message(1),
            _ => Spoken::Unknown,
        }
    }

    fn version(self) -> Option<i64> {
        match self {
            Spoken::Hello(v) | Spoken::Message(v) => Some(v),
            Spoken::Unknown => None,
        }
    }
}

/// The one line either end says of a peer that speaks `theirs`: both
/// versions, and which end to update (the older one).
pub(crate) fn version_mismatch(peer: &str, theirs: i64, here: &str) -> String {
    let update = if theirs < LINK_VERSION {
        format!("update {peer}")
    } else {
        format!("update {here}")
    };
    format!(
        "{peer} speaks gaze link version {theirs}, {here} speaks version {LINK_VERSION}: \
         {update} so that both ends run the same gazexr (README, \"The real robot over \
         YARP\"); no gaze passes between them"
    )
}

/// The first word of a message's authentication item.
pub(crate) const AUTH_TAG: &str = "hmac";

/// A message's authentication item, with the bytes its tag covers.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Tagged {
    pub(crate) counter: i64,
    pub(crate) tag: Vec<u8>,
    /// The five items the tag covers, encoded again: the encoding is
    /// canonical, so a sender's bytes come back; one that encodes them
    /// otherwise fails the check (refused, never wrongly taken).
    pub(crate) body: Vec<u8>,
}

impl Tagged {
    fn read(auth: Value, body: &[Value]) -> Result<Self, YarpError> {
        let bad = |what: &str| YarpError::Malformed(format!("gaze message: {what}"));
        let Value::List(auth) = auth else {
            return Err(bad("the sixth item is not the (hmac COUNTER TAG) list"));
        };
        match auth.as_slice() {
            [name, counter, Value::Blob(tag)] if name.as_str() == Some(AUTH_TAG) => Ok(Self {
                counter: counter
                    .as_i64()
                    .ok_or_else(|| bad("the hmac counter is not an integer"))?,
                tag: tag.clone(),
                body: bottle::encode(body),
            }),
            _ => Err(bad("the sixth item is not the (hmac COUNTER TAG) list")),
        }
    }
}

/// One gaze message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GazeMessage {
    pub seq: i64,
    /// When the gaze was sampled, on the sender's clock (seconds).
    pub stamp_s: f64,
    pub gaze: GazeSample,
    /// The operator's head relative to the reference at the same time
    /// (DESIGN §8).
    pub head: HeadItem,
    /// The operator's face (DESIGN §9), where the viewer has one.
    pub face: Option<FaceItem>,
}

/// A gaze message's face: its signals and how old their sample was
/// when the message was stamped. `(face AGE_S NAME VALUE ...)`, the
/// names of [`gazexr_core::face::NAMED`], absent signals left out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaceItem {
    pub age_s: f64,
    pub signals: gazexr_core::FaceSignals,
}

/// The first word of a message's face item.
pub(crate) const FACE_TAG: &str = "face";

impl FaceItem {
    fn to_value(self) -> Value {
        let mut items = vec![Value::str(FACE_TAG), Value::Float64(self.age_s)];
        for (name, v) in self.signals.named() {
            items.push(Value::str(name));
            items.push(Value::Float64(v));
        }
        Value::List(items)
    }

    /// `(face AGE_S NAME VALUE ...)`: a finite age ≥ 0, known names, each
    /// once, finite values (clamped to [0, 1]).
    fn read(item: &Value) -> Result<FaceItem, String> {
        let list = item.as_list().ok_or("the face item is not a list")?;
        let [_, age, pairs @ ..] = list else {
            return Err("the face item has no age".into());
        };
        let age_s = age
            .as_f64()
            .filter(|a| a.is_finite() && *a >= 0.0)
            .ok_or_else(|| format!("face age {age:?} is not a finite number ≥ 0"))?;
        if pairs.len() % 2 != 0 {
            return Err("the face item's names and values do not pair up".into());
        }
        let mut signals = gazexr_core::FaceSignals::default();
        let mut seen = Vec::new();
        for pair in pairs.chunks(2) {
            let name = pair[0]
                .as_str()
                .ok_or_else(|| format!("face signal name {:?} is not a string", pair[0]))?;
            let value = pair[1]
                .as_f64()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("face signal {name} {:?} is not finite", pair[1]))?;
            if seen.contains(&name) {
                return Err(format!("face signal {name} twice"));
            }
            if !signals.set_named(name, value) {
                return Err(format!("no face signal is called {name:?}"));
            }
            seen.push(name);
        }
        Ok(FaceItem { age_s, signals })
    }
}

/// What a gaze message says of the head.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum HeadItem {
    /// No head item: the head at the reference (a sender that knows no head).
    #[default]
    AtReference,
    /// `(head)`: the sender has no valid pose now; the neck stays still.
    Unknown,
    /// `(head X Y Z W)`: the head's rotation relative to the reference.
    Pose(DQuat),
}

impl HeadItem {
    /// From a viewer's head: `None` is unknown.
    pub(crate) fn from_pose(head: Option<DQuat>) -> Self {
        head.map_or(Self::Unknown, Self::Pose)
    }

    /// The head relative to the reference; `None` when unknown.
    pub(crate) fn relative(&self) -> Option<DQuat> {
        match self {
            Self::AtReference => Some(DQuat::IDENTITY),
            Self::Unknown => None,
            Self::Pose(q) => Some(*q),
        }
    }
}

/// The first word of a message's head item.
pub(crate) const HEAD_TAG: &str = "head";

impl GazeMessage {
    /// The five items of every message, and the head's where it has one.
    fn body(&self) -> Vec<Value> {
        let eye = |e: Eye| {
            let mut items = vec![Value::str(e.name())];
            if let Some(r) = self.gaze[e] {
                items.extend(
                    r.origin
                        .to_array()
                        .into_iter()
                        .chain(r.direction.to_array())
                        .map(Value::Float64),
                );
            }
            Value::List(items)
        };
        let mut items = vec![
            Value::str(MESSAGE_TAG),
            Value::List(vec![Value::str(VERSION_TAG), Value::Int64(LINK_VERSION)]),
            Value::Int64(self.seq),
            Value::Float64(self.stamp_s),
            eye(Eye::Left),
            eye(Eye::Right),
        ];
        let mut head = vec![Value::str(HEAD_TAG)];
        match self.head {
            HeadItem::AtReference => {}
            HeadItem::Unknown => items.push(Value::List(head)),
            HeadItem::Pose(q) => {
                head.extend(q.to_array().into_iter().map(Value::Float64));
                items.push(Value::List(head));
            }
        }
        if let Some(face) = self.face {
            items.push(face.to_value());
        }
        items
    }

    fn envelope(&self) -> String {
        Stamp {
            seq: self.seq,
            time_s: self.stamp_s,
        }
        .to_text()
    }

    /// The envelope text and the Bottle payload.
    pub fn encode(&self) -> (String, Vec<u8>) {
        (self.envelope(), bottle::encode(&self.body()))
    }

    /// As [`encode`](Self::encode), with a sixth item `(AUTH_TAG COUNTER
    /// TAG)`: the HMAC-SHA256 tag (a Blob) over the counter, the sending
    /// port's name `sender` and the five items' bytes.
    pub fn encode_tagged(&self, key: &GazeKey, counter: i64, sender: &str) -> (String, Vec<u8>) {
        let mut items = self.body();
        let tag = key.tag(counter, sender, &bottle::encode(&items));
        items.push(Value::List(vec![
            Value::str(AUTH_TAG),
            Value::Int64(counter),
            Value::Blob(tag.to_vec()),
        ]));
        (self.envelope(), bottle::encode(&items))
    }

    /// Reads a payload, ignoring any tag; anything but exactly the shape
    /// above is an error that says what is wrong.
    pub fn decode(payload: &[u8], limits: &Limits) -> Result<GazeMessage, YarpError> {
        Self::decode_tagged(payload, limits).map(|(m, _)| m)
    }

    /// Reads a payload and its tag, if it has one.
    pub(crate) fn decode_tagged(
        payload: &[u8],
        limits: &Limits,
    ) -> Result<(GazeMessage, Option<Tagged>), YarpError> {
        Self::from_bottle(bottle_of(payload, limits)?)
    }

    /// [`Self::decode_tagged`] from the payload's Bottle, decoded once.
    fn from_bottle(mut items: Vec<Value>) -> Result<(GazeMessage, Option<Tagged>), YarpError> {
        // A tag is the last item, after the body's six to eight.
        let is_auth = |v: &Value| {
            v.as_list().and_then(|l| l.first()).and_then(Value::as_str) == Some(AUTH_TAG)
        };
        let tagged = match items.len() {
            7..=9 if items.last().is_some_and(is_auth) => items
                .pop()
                .map(|auth| Tagged::read(auth, &items))
                .transpose()?,
            _ => None,
        };
        let message = Self::from_items(&items)?;
        Ok((message, tagged))
    }

    fn from_items(items: &[Value]) -> Result<GazeMessage, YarpError> {
        let bad = |what: String| YarpError::Malformed(format!("gaze message: {what}"));
        match Spoken::of(items) {
            Spoken::Message(LINK_VERSION) => {}
            Spoken::Message(v) => {
                return Err(bad(format!(
                    "speaks gaze link version {v}, this gazexr {LINK_VERSION}"
                )))
            }
            _ => {
                return Err(bad(format!(
                    "does not start with \"{MESSAGE_TAG}\" ({VERSION_TAG} {LINK_VERSION})"
                )))
            }
        }
        let (body, more) = items.split_at(items.len().min(6));
        let [tag, _version, seq, stamp, left, right] = body else {
            return Err(bad(format!(
                "{} items, expected 6, then the head and the face items, then a tag",
                items.len()
            )));
        };
        let (head, face) = read_extras(more, items.len()).map_err(bad)?;
        if tag.as_str() != Some(MESSAGE_TAG) {
            return Err(bad(format!("starts with {tag:?}, not \"{MESSAGE_TAG}\"")));
        }
        let seq = seq
            .as_i64()
            .ok_or_else(|| bad(format!("sequence {seq:?} is not an integer")))?;
        let stamp_s = stamp
            .as_f64()
            .filter(|t| t.is_finite())
            .ok_or_else(|| bad(format!("time {stamp:?} is not a finite number")))?;
        Ok(GazeMessage {
            seq,
            stamp_s,
            gaze: Stereo::new(
                read_eye(Eye::Left, left).map_err(bad)?,
                read_eye(Eye::Right, right).map_err(bad)?,
            ),
            head,
            face,
        })
    }
}

/// A payload's one Bottle, nothing after it.
fn bottle_of(payload: &[u8], limits: &Limits) -> Result<Vec<Value>, YarpError> {
    let (items, used) = bottle::decode(payload, limits)?;
    if used != payload.len() {
        return Err(YarpError::Malformed(format!(
            "gaze message: {} bytes after the Bottle",
            payload.len() - used
        )));
    }
    Ok(items)
}

/// The items after the six (of `count` in all): `(head ...)`, then
/// `(face ...)`, each at most once.
fn read_extras(more: &[Value], count: usize) -> Result<(HeadItem, Option<FaceItem>), String> {
    let (head, face) = match more {
        [] => (None, None),
        [h] if tag_of(h) == Some(HEAD_TAG) => (Some(h), None),
        [f] if tag_of(f) == Some(FACE_TAG) => (None, Some(f)),
        [h, f] if tag_of(h) == Some(HEAD_TAG) && tag_of(f) == Some(FACE_TAG) => (Some(h), Some(f)),
        _ => {
            return Err(format!(
                "{count} items, expected 6, then the head and the face items, then a tag"
            ))
        }
    };
    let head = match head {
        None => HeadItem::AtReference,
        Some(h) => read_head(h)?,
    };
    Ok((head, face.map(FaceItem::read).transpose()?))
}

/// The first word of a list item.
fn tag_of(v: &Value) -> Option<&str> {
    v.as_list()?.first()?.as_str()
}

/// `(EYE)`, or `(EYE OX OY OZ DX DY DZ)` with six finite numbers and a
/// non-zero direction.
fn read_eye(e: Eye, v: &Value) -> Result<Option<Ray>, String> {
    let list = v
        .as_list()
        .ok_or_else(|| format!("{} is not a list", e.name()))?;
    if list.first().and_then(Value::as_str) != Some(e.name()) {
        return Err(format!("expected the {} eye's list", e.name()));
    }
    match list.len() {
        1 => Ok(None),
        7 => {
            let mut x = [0.0; 6];
            for (k, item) in list[1..].iter().enumerate() {
                x[k] = item
                    .as_f64()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| format!("{} value {k} {item:?} is not finite", e.name()))?;
            }
            let direction = DVec3::new(x[3], x[4], x[5]);
            if direction.length_squared() == 0.0 {
                return Err(format!("{} direction is zero", e.name()));
            }
            Ok(Some(Ray::new(DVec3::new(x[0], x[1], x[2]), direction)))
        }
        n => Err(format!(
            "{} has {} numbers, expected 0 or 6",
            e.name(),
            n - 1
        )),
    }
}

/// `(head)`, or `(head X Y Z W)` with four finite numbers (whether they
/// make a rotation is the head gate's to judge: a non-unit one moves no neck).
fn read_head(item: &Value) -> Result<HeadItem, String> {
    let list = item
        .as_list()
        .filter(|l| l.first().and_then(Value::as_str) == Some(HEAD_TAG))
        .ok_or_else(|| format!("the sixth item is not the ({HEAD_TAG} X Y Z W) list"))?;
    let [_, x, y, z, w] = list else {
        return match list.len() {
            1 => Ok(HeadItem::Unknown),
            n => Err(format!("the head has {} numbers, expected 0 or 4", n - 1)),
        };
    };
    let mut q = [0.0; 4];
    for (k, v) in [x, y, z, w].into_iter().enumerate() {
        q[k] = v
            .as_f64()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("head value {k} {v:?} is not finite"))?;
    }
    Ok(HeadItem::Pose(DQuat::from_array(q)))
}

/// Seconds since the Unix epoch (what YARP stamps with).
pub fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// A stamp this far behind the newest one means the sender's clock stepped
/// back (or a new sender), not a reordered message.
const CLOCK_STEP_S: f64 = 1.0;

const CONNECT_TIMEOUT: Duration = Duration::from_millis(500);
const BACKOFF_MIN: Duration = Duration::from_millis(200);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

/// One tick handed to the sender: gaze, head, face, stamp.
type SentTick = (GazeSample, HeadItem, Option<FaceItem>, f64);

/// The viewer's end: sends gaze messages to the controller's gaze port,
/// connecting by name and reconnecting with back-off when the link drops.
///
/// The network work runs in a thread of its own, so that a slow or dead
/// link never holds up the caller (a headset's frame loop): [`send`]
/// only leaves the sample in a one-sample slot, where a newer sample
/// replaces one the thread has not taken yet (latest wins).
///
/// [`send`]: GazeSender::send
pub struct GazeSender {
    slot: std::sync::Arc<Latest<SentTick>>,
    state: std::sync::Arc<std::sync::Mutex<SenderState>>,
}

/// What the sending thread reports.
#[derive(Debug, Clone, Default)]
pub struct SenderState {
    pub connected: bool,
    /// Messages sent so far.
    pub sent: u64,
    /// Samples replaced by a newer one before the thread took them.
    pub(crate) replaced: u64,
    /// Why the link is down (`None` while it is up or never tried).
    pub(crate) down_reason: Option<String>,
    /// The link version the robot's end answered, where it is not this
    /// gazexr's (1: it gave none): nothing is sent to it.
    pub version_mismatch: Option<i64>,
}

impl GazeSender {
    /// A sender to port `target`, calling itself `from`; with `key`, every
    /// message is tagged ([`crate::gaze::auth`]).
    pub fn new(ns: NameServer, target: &str, from: &str, key: Option<GazeKey>) -> Self {
        let slot = Latest::shared(1);
        let state = std::sync::Arc::new(std::sync::Mutex::new(SenderState::default()));
        let mut link = SenderLink {
            ns,
            target: target.to_owned(),
            from: from.to_owned(),
            conn: None,
            seq: 0,
            key,
            counter: Counter::default(),
            backoff: BACKOFF_MIN,
            next_try: Instant::now(),
            state: state.clone(),
            versions_said: std::collections::HashSet::new(),
        };
        let thread_slot = slot.clone();
        let spawned = std::thread::Builder::new()
            .name(format!("gaze-out {target}"))
            .spawn(move || {
                while let Some((gaze, head, face, stamp_s)) = thread_slot.take_wait() {
                    link.send(&gaze, head, face, stamp_s);
                }
            });
        if let Err(e) = spawned {
            log::error!("cannot start the gaze sender thread: {e}");
        }
        Self { slot, state }
    }

    /// What the sending thread reports now.
    pub fn state(&self) -> SenderState {
        self.state.lock().map(|s| s.clone()).unwrap_or_default()
    }

    pub(crate) fn is_connected(&self) -> bool {
        self.state().connected
    }

    /// Hands over the gaze sampled at `stamp_s` (sender's clock, seconds),
    /// saying nothing of the head (the receiver takes it at the reference).
    pub fn send(&self, gaze: &GazeSample, stamp_s: f64) {
        self.send_with_head(gaze, HeadItem::AtReference, stamp_s);
    }

    /// Hands over the gaze and what is known of the head at `stamp_s`.
    pub fn send_with_head(&self, gaze: &GazeSample, head: HeadItem, stamp_s: f64) {
        self.send_tick(gaze, head, None, stamp_s);
    }

    /// Hands over a tick: the gaze, the head and the face at `stamp_s`.
    pub fn send_tick(
        &self,
        gaze: &GazeSample,
        head: HeadItem,
        face: Option<FaceItem>,
        stamp_s: f64,
    ) {
        if self.slot.put((*gaze, head, face, stamp_s)) {
            if let Ok(mut s) = self.state.lock() {
                s.replaced += 1;
            }
        }
    }
}

impl Drop for GazeSender {
    fn drop(&mut self) {
        // The thread ends after what it is sending now; nobody waits for it
        // (a connection attempt to a dead host may take a while).
        self.slot.close();
    }
}

/// The connection, owned by the sending thread.
struct SenderLink {
    ns: NameServer,
    target: String,
    from: String,
    conn: Option<Connection>,
    seq: i64,
    key: Option<GazeKey>,
    counter: Counter,
    backoff: Duration,
    next_try: Instant,
    state: std::sync::Arc<std::sync::Mutex<SenderState>>,
    /// The robot versions a mismatch was said of.
    versions_said: std::collections::HashSet<i64>,
}

/// How long a viewer waits for the robot's answer to its hello.
const HELLO_TIMEOUT: Duration = Duration::from_secs(2);

/// Why a hello did not open the link.
enum HelloRefused {
    /// The robot's end speaks another version (1: it answered none).
    Version(i64),
    /// No answer in time: a link that slow, or a port that is no gazexr robot's.
    Silent,
    /// An answer that is no hello (its text): another program's port.
    Strange(String),
    /// The link failed under it.
    Link(YarpError),
}

impl SenderLink {
    fn update(&self, f: impl FnOnce(&mut SenderState)) {
        if let Ok(mut s) = self.state.lock() {
            f(&mut s);
        }
    }

    fn connect(&mut self) -> Result<Connection, YarpError> {
        let c = open_connection(&self.ns, &self.target, &self.from, CONNECT_TIMEOUT)?;
        c.try_clone_stream()?
            .set_write_timeout(Some(CONNECT_TIMEOUT))
            .map_err(|e| YarpError::Io {
                peer: self.target.clone(),
                source: e,
            })?;
        Ok(c)
    }

    fn send(&mut self, gaze: &GazeSample, head: HeadItem, face: Option<FaceItem>, stamp_s: f64) {
        if self.conn.is_none() && !self.open() {
            return;
        }
        self.seq += 1;
        let message = GazeMessage {
            seq: self.seq,
            stamp_s,
            gaze: *gaze,
            head,
            face,
        };
        let (envelope, payload) = match &self.key {
            Some(key) => message.encode_tagged(key, self.counter.next(unix_now_s()), &self.from),
            None => message.encode(),
        };
        let Some(conn) = self.conn.as_mut() else {
            return;
        };
        match conn.send_data(Some(&envelope), &payload) {
            Ok(()) => self.update(|s| s.sent += 1),
            Err(e) => self.mark_down(format!("sending: {}", error_chain(&e))),
        }
    }

    /// Connects and says hello where it is time to try; whether the link is up.
    fn open(&mut self) -> bool {
        if Instant::now() < self.next_try {
            return false;
        }
        let hello = self
            .connect()
            .map_err(HelloRefused::Link)
            .and_then(|mut c| {
                Self::hello(&mut c)?;
                Ok(c)
            });
        let why = match hello {
            Ok(c) => {
                log::info!("gaze link to {} up", self.target);
                self.conn = Some(c);
                self.backoff = BACKOFF_MIN;
                self.update(|s| {
                    s.connected = true;
                    s.down_reason = None;
                    s.version_mismatch = None;
                });
                return true;
            }
            Err(HelloRefused::Version(theirs)) => {
                self.refuse(theirs);
                return false;
            }
            Err(HelloRefused::Silent) => format!(
                "no answer to this viewer's hello (gaze link version {LINK_VERSION}) within {} s: \
                 the link is that slow, or {} is not a gazexr robot's gaze port",
                HELLO_TIMEOUT.as_secs(),
                self.target
            ),
            Err(HelloRefused::Strange(text)) => format!(
                "{} answered this viewer's hello with {text}: not a gazexr robot's gaze port?",
                self.target
            ),
            Err(HelloRefused::Link(e)) => format!("connecting: {}", error_chain(&e)),
        };
        self.mark_down(why);
        false
    }

    /// Says this end's version and reads the robot's: the link opens only
    /// where they are the same. A gazexr robot from before versions takes
    /// the hello as plain data and only acknowledges it: version 1.
    fn hello(c: &mut Connection) -> Result<(), HelloRefused> {
        let hello = [Value::str(HELLO_TAG), Value::Int64(LINK_VERSION)];
        match c.call_or_ack(&hello, HELLO_TIMEOUT) {
            // Acknowledged as plain data: a gazexr robot from before versions.
            Ok(None) => Err(HelloRefused::Version(1)),
            Ok(Some(reply)) => match Spoken::of(&reply) {
                Spoken::Hello(LINK_VERSION) => Ok(()),
                Spoken::Hello(theirs) => Err(HelloRefused::Version(theirs)),
                _ => Err(HelloRefused::Strange(bottle::to_text(&reply))),
            },
            Err(YarpError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::WouldBlock
                    || source.kind() == std::io::ErrorKind::TimedOut =>
            {
                Err(HelloRefused::Silent)
            }
            Err(e) => Err(HelloRefused::Link(e)),
        }
    }

    /// The robot's end speaks `theirs`: nothing goes to it; said once per
    /// version, tried again now and then (it may be updated meanwhile).
    fn refuse(&mut self, theirs: i64) {
        let reason = version_mismatch(
            &format!("the gazexr robot at {}", self.target),
            theirs,
            "this viewer",
        );
        if self.versions_said.insert(theirs) {
            log::error!("gaze link: {reason}");
        }
        self.update(|s| {
            s.connected = false;
            s.down_reason = Some(reason);
            s.version_mismatch = Some(theirs);
        });
        self.next_try = Instant::now() + BACKOFF_MAX;
    }

    fn mark_down(&mut self, reason: String) {
        let was_up = self.conn.take().is_some();
        let first = self.state.lock().map_or(true, |s| s.down_reason.is_none());
        if was_up || first {
            log::warn!("gaze link to {}: {reason}", self.target);
        }
        self.update(|s| {
            s.connected = false;
            s.down_reason = Some(reason);
        });
        self.next_try = Instant::now() + self.backoff;
        self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
    }
}

/// What [`PortGaze`] has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GazeLinkStats {
    pub messages: u64,
    /// Messages that were not gaze messages (logged, then ignored).
    pub malformed: u64,
    /// Messages older than the newest one taken (ignored).
    pub out_of_order: u64,
    /// Messages from a second viewer while the first one sends (ignored).
    pub other_senders: u64,
    /// With a key: messages without a tag, or whose tag is wrong (ignored).
    pub unauthenticated: u64,
    /// With a key: messages whose counter was not above every one taken
    /// before, a replay (ignored).
    pub replayed: u64,
    /// Hellos and messages of another link version (ignored; said once
    /// per viewer and version).
    pub wrong_version: u64,
    /// Ticks whose newest message was too old: no gaze.
    pub stale_ticks: u64,
    pub fresh_ticks: u64,
}

/// How fresh the gaze was at the last tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Freshness {
    /// No message yet.
    None,
    Fresh,
    Stale,
}

impl Freshness {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Freshness::None => "none",
            Freshness::Fresh => "fresh",
            Freshness::Stale => "stale",
        }
    }
}

#[derive(Debug)]
struct Newest {
    stamp_s: f64,
    local_t_s: f64,
    gaze: GazeSample,
    head: HeadItem,
    face: Option<FaceItem>,
}

/// The controller's end: the gaze port as a [`GazeSource`].
pub(crate) struct PortGaze {
    port: InputPort,
    inbox: Inbox,
    pub(crate) stats: GazeLinkStats,
    pub(crate) freshness: Freshness,
    /// Age of the newest message at the last tick (after the fastest delivery).
    pub(crate) age_s: Option<f64>,
    /// How a message with one ray for both eyes (an older viewer's combined
    /// tracker) is split.
    combined: Option<CombinedGaze>,
}

/// What the gaze port has taken, one received message at a time: the
/// viewer heard now, its clock map, the newest message and, with a key,
/// the counters taken. It knows no socket (the port drains into it).
#[derive(Debug)]
struct Inbox {
    /// The port's name, for the log.
    name: String,
    epoch: Instant,
    /// The port name of the viewer sending now; a new one brings its own clock.
    sender: Option<String>,
    /// When that viewer was last heard (seconds since `epoch`).
    sender_heard_s: Option<f64>,
    clock: ClockMap,
    newest: Option<Newest>,
    stale_after_s: f64,
    limits: Limits,
    /// With `robot.gaze_key_file`: the key and the counters taken.
    auth: Option<(GazeKey, ReplayGuard)>,
    /// Whether a tag without a key here was reported.
    tag_without_key_said: bool,
    /// The viewers and versions a mismatch was said of.
    versions_said: std::collections::HashSet<(String, i64)>,
}

impl PortGaze {
    /// Opens and registers port `name`; times are seconds since `epoch`
    /// (the control loop's clock).
    pub(crate) fn open(
        ns: &NameServer,
        name: &str,
        host: IpAddr,
        stale_after_s: f64,
        epoch: Instant,
    ) -> Result<Self, YarpError> {
        let limits = Limits {
            // A gaze message is about a hundred bytes.
            max_message_bytes: 64 << 10,
            ..Limits::default()
        };
        // A viewer's hello gets this end's version back.
        let answer: gazexr_yarp::port::RpcHandler = std::sync::Arc::new(|_: &[Value]| {
            vec![Value::str(HELLO_TAG), Value::Int64(LINK_VERSION)]
        });
        let port = InputPort::open_answering(ns, name, host, limits, answer)?;
        Ok(Self {
            inbox: Inbox::new(port.name(), epoch, stale_after_s, limits),
            port,
            stats: GazeLinkStats::default(),
            freshness: Freshness::None,
            age_s: None,
            combined: None,
        })
    }

    pub(crate) fn port_name(&self) -> &str {
        self.port.name()
    }

    fn take_messages(&mut self) {
        for r in self.port.drain() {
            self.inbox.take(&r, &mut self.stats);
        }
        self.inbox.save_counters_if_due(Instant::now());
    }
}

impl Inbox {
    fn new(name: &str, epoch: Instant, stale_after_s: f64, limits: Limits) -> Self {
        Self {
            name: name.to_owned(),
            epoch,
            sender: None,
            sender_heard_s: None,
            clock: ClockMap::default(),
            newest: None,
            stale_after_s,
            limits,
            auth: None,
            tag_without_key_said: false,
            versions_said: std::collections::HashSet::new(),
        }
    }

    /// Whether `r`, which speaks `spoken`, is a gaze message of this version; a
    /// hello (answered by the port) or another version is no gaze, and a
    /// mismatch is said once per viewer and version. Anything else goes on
    /// to the decoder, which says what is wrong with it.
    fn speaks_our_version(
        &mut self,
        r: &Received,
        spoken: Spoken,
        stats: &mut GazeLinkStats,
    ) -> bool {
        match spoken.version() {
            Some(LINK_VERSION) => !matches!(spoken, Spoken::Hello(_)),
            Some(theirs) => {
                stats.wrong_version += 1;
                // Said once per viewer and version, for the first few; past
                // them (a peer making up names or versions) at powers of two.
                let said = if self.versions_said.len() < VERSIONS_SAID_MAX {
                    self.versions_said.insert((r.from.clone(), theirs))
                } else {
                    stats.wrong_version.is_power_of_two()
                };
                if said {
                    let peer = format!("the viewer {}", r.from);
                    log::error!(
                        "{}: {}",
                        self.name,
                        version_mismatch(&peer, theirs, "this gazexr robot")
                    );
                }
                false
            }
            None => true,
        }
    }

    /// Takes one received message in two steps. The checks change nothing
    /// but the stats: well formed, authentic (its tag), fresh (its counter
    /// above its sender's bar, checked, not recorded) and from the viewer
    /// heard. Only a message that passed them all changes state: its
    /// counter, the sender, the clock map, the newest gaze.
    fn take(&mut self, r: &Received, stats: &mut GazeLinkStats) {
        stats.messages += 1;
        // Decoded once: for the version, then for the message.
        let items = bottle_of(&r.payload, &self.limits);
        let spoken = items.as_ref().map_or(Spoken::Unknown, |i| Spoken::of(i));
        if !self.speaks_our_version(r, spoken, stats) {
            return;
        }
        let Some((m, counter)) = self.decode(r, items, stats) else {
            return;
        };
        // The counter before the sender: both refuse without a change, so
        // the order only says how a replay from a viewer not heard now is
        // counted; as a replay, which is what it is.
        if let (Some((_, guard)), Some(counter)) = (self.auth.as_ref(), counter) {
            if !guard.is_new(&r.from, counter) {
                stats.replayed += 1;
                let what = "its counter is not above the last one taken (a replay)";
                self.say(stats.replayed, &r.from, what);
                return;
            }
        }
        let arrival_s = r
            .received
            .saturating_duration_since(self.epoch)
            .as_secs_f64();
        if !self.hears(&r.from, arrival_s, stats) {
            return;
        }
        // Authentic, fresh and heard. The counter is recorded only now, not
        // at its check: a message refused because another viewer sends
        // leaves no bar behind (nor pushes another sender's bar out of a
        // full guard); its sender's counters rise anyway.
        if let (Some((_, guard)), Some(counter)) = (self.auth.as_mut(), counter) {
            guard.admit(&r.from, counter);
        }
        self.heard(&r.from, arrival_s, m.stamp_s);
        let local_t_s = self.clock.observe(m.stamp_s, arrival_s);
        if self.newest.as_ref().is_some_and(|n| m.stamp_s <= n.stamp_s) {
            stats.out_of_order += 1;
            return;
        }
        self.newest = Some(Newest {
            stamp_s: m.stamp_s,
            local_t_s,
            gaze: m.gaze,
            head: m.head,
            face: m.face,
        });
    }

    fn save_counters_if_due(&mut self, now: Instant) {
        if let Some((_, guard)) = self.auth.as_mut() {
            guard.save_if_due(now);
        }
    }

    /// The message and, with a key, its checked counter; `None` for a
    /// malformed one or, with a key, one not authenticated (counted, and
    /// logged at the 1st, 2nd, 4th, ... so a noisy peer cannot flood the log).
    fn decode(
        &mut self,
        r: &Received,
        items: Result<Vec<Value>, YarpError>,
        stats: &mut GazeLinkStats,
    ) -> Option<(GazeMessage, Option<i64>)> {
        let (message, tagged) = match items.and_then(GazeMessage::from_bottle) {
            Ok(m) => m,
            Err(e) => {
                stats.malformed += 1;
                self.say(stats.malformed, &r.from, &e.to_string());
                return None;
            }
        };
        let Some((key, _)) = self.auth.as_ref() else {
            if tagged.is_some() && !self.tag_without_key_said {
                self.tag_without_key_said = true;
                log::warn!(
                    "{}: gaze messages from {} carry a tag, but robot.gaze_key_file is not set \
                     here: taken without a check",
                    self.name,
                    r.from
                );
            }
            return Some((message, None));
        };
        let why = match &tagged {
            None => "no tag, and a key is set",
            Some(t) if !key.verify(t.counter, &r.from, &t.body, &t.tag) => {
                "wrong tag (another key, or another sender's message)"
            }
            Some(t) => return Some((message, Some(t.counter))),
        };
        stats.unauthenticated += 1;
        self.say(stats.unauthenticated, &r.from, why);
        None
    }

    /// Logs the `count`th ignored message of a kind, at powers of two.
    fn say(&self, count: u64, from: &str, why: &str) {
        if count.is_power_of_two() {
            log::warn!(
                "{}: ignoring a message from {from} ({count} of this kind so far): {why}",
                self.name,
            );
        }
    }

    /// Whether a message from `from` is heard: one viewer at a time, another
    /// only once the current one has been silent for the staleness bound.
    /// Changes nothing but the count of refusals.
    fn hears(&self, from: &str, arrival_s: f64, stats: &mut GazeLinkStats) -> bool {
        let new_sender = self.sender.as_deref() != Some(from);
        let current_active = self
            .sender_heard_s
            .is_some_and(|t| arrival_s - t <= self.stale_after_s);
        if new_sender && current_active {
            stats.other_senders += 1;
            if stats.other_senders == 1 {
                log::warn!(
                    "{}: ignoring gaze from {from} while {} sends",
                    self.name,
                    self.sender.as_deref().unwrap_or("?")
                );
            }
            return false;
        }
        true
    }

    /// `from` was heard at `arrival_s` (a message [`hears`](Self::hears)
    /// took, authentic and fresh). A new viewer, or the same one's clock
    /// stepped back by more than any reordering, starts a clock map of its
    /// own.
    fn heard(&mut self, from: &str, arrival_s: f64, stamp_s: f64) {
        let new_sender = self.sender.as_deref() != Some(from);
        let clock_stepped_back = self
            .newest
            .as_ref()
            .is_some_and(|n| stamp_s < n.stamp_s - CLOCK_STEP_S);
        if new_sender || clock_stepped_back {
            log::info!("{}: gaze from {from}", self.name);
            self.sender = Some(from.to_owned());
            self.clock = ClockMap::default();
            self.newest = None;
        }
        self.sender_heard_s = Some(arrival_s);
    }
}

impl PortGaze {
    /// Splits a message's one ray for both eyes (a combined tracker's, from a
    /// viewer older than docs/design.md §3.1's rule) as the viewer now would.
    pub(crate) fn with_combined(mut self, combined: Option<CombinedGaze>) -> Self {
        self.combined = combined;
        self
    }

    /// Takes only messages tagged with `key` ([`crate::gaze::auth`]); the
    /// counters taken are kept across restarts in `counters_file`.
    pub(crate) fn with_key(mut self, key: Option<GazeKey>, counters_file: Option<PathBuf>) -> Self {
        self.inbox.auth = key.map(|k| (k, ReplayGuard::with_file(counters_file)));
        self
    }
}

impl GazeSource for PortGaze {
    /// How fresh the gaze is, in `gazexr robot`'s trace (`extra.robot`).
    fn trace_extra(&self) -> Option<serde_json::Map<String, serde_json::Value>> {
        let robot = serde_json::json!({"gaze": self.freshness.name(), "gaze_age_s": self.age_s});
        Some(serde_json::Map::from_iter([("robot".to_owned(), robot)]))
    }

    fn link_stats(&self) -> Option<GazeLinkStats> {
        Some(self.stats)
    }

    /// The fresh message's head (at the reference where it carries none);
    /// `None` without fresh gaze, or where the viewer said it has no pose:
    /// the neck stays still.
    fn head_relative(&mut self, t_s: f64) -> Option<DQuat> {
        self.take_messages();
        let newest = self.inbox.newest.as_ref()?;
        (t_s - newest.local_t_s <= self.inbox.stale_after_s)
            .then(|| newest.head.relative())
            .flatten()
    }

    /// The fresh message's face, dated by its age on this end's clock; a
    /// stale message's is no face (lost: the eyelid opens after its timeout).
    fn face(&self, t_s: f64) -> Option<gazexr_core::FaceSample> {
        let newest = self.inbox.newest.as_ref()?;
        let face = newest.face?;
        (t_s - newest.local_t_s <= self.inbox.stale_after_s).then_some(gazexr_core::FaceSample {
            sampled_s: newest.local_t_s - face.age_s,
            valid: true,
            signals: face.signals,
        })
    }

    fn sample(&mut self, t_s: f64, _shown: &Stereo<Option<ShownFrame>>) -> GazeSample {
        self.take_messages();
        let none = Stereo::new(None, None);
        let Some(newest) = &self.inbox.newest else {
            self.freshness = Freshness::None;
            self.age_s = None;
            return none;
        };
        let age_s = t_s - newest.local_t_s;
        self.age_s = Some(age_s);
        if age_s <= self.inbox.stale_after_s {
            self.freshness = Freshness::Fresh;
            self.stats.fresh_ticks += 1;
            self.combined
                .as_ref()
                .map_or(newest.gaze, |c| c.split_if_combined(&newest.gaze))
        } else {
            self.freshness = Freshness::Stale;
            self.stats.stale_ticks += 1;
            none
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message() -> GazeMessage {
        GazeMessage {
            seq: 7,
            stamp_s: 1_765_000_000.25,
            gaze: Stereo::new(
                Some(Ray::new(
                    DVec3::new(-0.032, 0.0, 0.0),
                    DVec3::new(0.1, 0.05, -1.0),
                )),
                None,
            ),
            head: HeadItem::AtReference,
            face: None,
        }
    }

    /// The head travels as a sixth item, before a tag, and is covered by it.
    #[test]
    fn a_message_with_the_head_round_trips_tagged_and_untagged() {
        let l = Limits::default();
        let head = gazexr_core::HeadAngles {
            yaw_deg: 20.0,
            pitch_deg: -5.0,
            roll_deg: 2.0,
        }
        .rotation();
        let m = GazeMessage {
            head: HeadItem::Pose(head),
            ..message()
        };
        let (_, payload) = m.encode();
        let (items, _) = bottle::decode(&payload, &l).unwrap();
        assert_eq!(items.len(), 7);
        assert_eq!(GazeMessage::decode(&payload, &l).unwrap(), m);
        let key = GazeKey::from_bytes(b"0123456789abcdef0123").unwrap();
        let (_, tagged) = m.encode_tagged(&key, 42, "/viewer/gaze:o");
        let (back, tag) = GazeMessage::decode_tagged(&tagged, &l).unwrap();
        assert_eq!(back, m);
        let tag = tag.expect("a tag");
        assert!(key.verify(42, "/viewer/gaze:o", &tag.body, &tag.tag));
        // Another head under the same tag fails.
        let turned = GazeMessage {
            head: HeadItem::Pose(DQuat::IDENTITY),
            ..m
        };
        assert!(!key.verify(42, "/viewer/gaze:o", &turned.encode().1, &tag.tag));
        // A head of three numbers, or NaN, is refused, naming it.
        let mut bad = items.clone();
        bad[6] = Value::List(vec![
            Value::str("head"),
            Value::Float64(1.0),
            Value::Float64(0.0),
            Value::Float64(0.0),
        ]);
        let err = GazeMessage::decode(&bottle::encode(&bad), &l)
            .unwrap_err()
            .to_string();
        assert!(err.contains("head has 3 numbers"), "{err}");
        // `(head)` alone: no pose now.
        let unknown = GazeMessage {
            head: HeadItem::Unknown,
            ..m
        };
        let back = GazeMessage::decode(&unknown.encode().1, &l).unwrap();
        assert_eq!(back.head, HeadItem::Unknown);
        assert_eq!(back.head.relative(), None);
        bad[6] = Value::List(vec![
            Value::str("head"),
            Value::Float64(f64::NAN),
            Value::Float64(0.0),
            Value::Float64(0.0),
            Value::Float64(1.0),
        ]);
        let err = GazeMessage::decode(&bottle::encode(&bad), &l)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not finite"), "{err}");
    }

    /// DESIGN §9 across the link: the face item after the head, covered
    /// by the tag; a bad one is refused, naming what is wrong.
    #[test]
    fn the_face_travels_after_the_head_and_is_checked() {
        let l = Limits::default();
        let mut signals = gazexr_core::FaceSignals::default();
        assert!(signals.set_named("openness_left", 0.25));
        assert!(signals.set_named("openness_right", 0.5));
        assert!(signals.set_named("smile", 2.0)); // clamped
        let m = GazeMessage {
            head: HeadItem::Pose(DQuat::from_rotation_y(0.2)),
            face: Some(FaceItem {
                age_s: 0.015,
                signals,
            }),
            ..message()
        };
        let (_, payload) = m.encode();
        let (items, _) = bottle::decode(&payload, &l).unwrap();
        assert_eq!(
            bottle::to_text(&items[7..]),
            r#"("face" 0.015 "openness_left" 0.25 "openness_right" 0.5 "smile" 1.0)"#
        );
        let back = GazeMessage::decode(&payload, &l).unwrap();
        assert_eq!(back, m);
        assert_eq!(
            back.face
                .unwrap()
                .signals
                .get(gazexr_core::Signal::Smile, None),
            Some(1.0)
        );
        // Without a head, the face alone after the six.
        let no_head = GazeMessage {
            head: HeadItem::AtReference,
            ..m
        };
        assert_eq!(
            GazeMessage::decode(&no_head.encode().1, &l).unwrap(),
            no_head
        );
        // Tagged: another face under the same tag fails.
        let key = GazeKey::from_bytes(b"0123456789abcdef0123").unwrap();
        let (_, tagged) = m.encode_tagged(&key, 9, "/viewer/gaze:o");
        let (_, tag) = GazeMessage::decode_tagged(&tagged, &l).unwrap();
        let tag = tag.expect("a tag");
        assert!(key.verify(9, "/viewer/gaze:o", &tag.body, &tag.tag));
        let other = GazeMessage { face: None, ..m };
        assert!(!key.verify(9, "/viewer/gaze:o", &other.encode().1, &tag.tag));
        let face = |items: Vec<Value>| {
            let mut all = bottle::decode(&no_head.encode().1, &l).unwrap().0;
            all[6] = Value::List([vec![Value::str("face")], items].concat());
            GazeMessage::decode(&bottle::encode(&all), &l)
                .unwrap_err()
                .to_string()
        };
        let f = Value::Float64;
        for (items, want) in [
            (vec![], "no age"),
            (vec![f(-1.0)], "not a finite number"),
            (vec![f(0.0), Value::str("smile")], "do not pair up"),
            (
                vec![f(0.0), Value::str("grin"), f(0.5)],
                "no face signal is called \"grin\"",
            ),
            (vec![f(0.0), Value::str("smile"), f(f64::NAN)], "not finite"),
            (
                vec![
                    f(0.0),
                    Value::str("smile"),
                    f(0.1),
                    Value::str("smile"),
                    f(0.2),
                ],
                "smile twice",
            ),
        ] {
            let err = face(items);
            assert!(err.contains(want), "{err:?} should say {want:?}");
        }
        // The face before the head is out of order.
        let mut swapped = items.clone();
        swapped.swap(6, 7);
        assert!(GazeMessage::decode(&bottle::encode(&swapped), &l).is_err());
    }

    #[test]
    fn messages_round_trip_and_carry_a_yarp_stamp() {
        let m = message();
        let (envelope, payload) = m.encode();
        assert_eq!(
            Stamp::parse(&envelope),
            Some(Stamp {
                seq: 7,
                time_s: 1_765_000_000.25
            })
        );
        assert_eq!(
            GazeMessage::decode(&payload, &Limits::default()).unwrap(),
            m
        );
        // Its text form: the left eye's ray, no sample for the right.
        let (items, _) = bottle::decode(&payload, &Limits::default()).unwrap();
        assert_eq!(
            bottle::to_text(&items),
            r#""gaze" ("version" 2) 7 1765000000.25 ("left" -0.032 0.0 0.0 0.1 0.05 -1.0) ("right")"#
        );
    }

    #[test]
    fn tagged_messages_carry_a_tag_over_their_bytes() {
        let key = GazeKey::from_bytes(b"0123456789abcdef-key").unwrap();
        let m = message();
        let (envelope, payload) = m.encode_tagged(&key, 99, "/viewer/gaze:o");
        assert_eq!(envelope, m.encode().0);
        let l = Limits::default();
        let (decoded, tagged) = GazeMessage::decode_tagged(&payload, &l).unwrap();
        assert_eq!(decoded, m);
        let tagged = tagged.unwrap();
        assert_eq!(tagged.counter, 99);
        // The tag covers exactly the untagged message's bytes.
        assert_eq!(tagged.body, m.encode().1);
        assert!(key.verify(99, "/viewer/gaze:o", &tagged.body, &tagged.tag));
        assert!(!key.verify(99, "/other/gaze:o", &tagged.body, &tagged.tag));
        // A reader without a key takes the message and ignores the tag.
        assert_eq!(GazeMessage::decode(&payload, &l).unwrap(), m);
        // Another stamp under the same tag fails.
        let forged = GazeMessage {
            stamp_s: m.stamp_s + 1.0,
            ..m
        };
        assert!(!key.verify(99, "/viewer/gaze:o", &forged.encode().1, &tagged.tag));
        let (_, untagged) = GazeMessage::decode_tagged(&m.encode().1, &l).unwrap();
        assert_eq!(untagged, None);
        let mut items = bottle::decode(&m.encode().1, &l).unwrap().0;
        items.push(Value::List(vec![Value::str("hmac"), Value::Int32(1)]));
        let err = GazeMessage::decode(&bottle::encode(&items), &l).unwrap_err();
        assert!(err.to_string().contains("(hmac COUNTER TAG)"), "{err}");
    }

    #[test]
    fn bad_messages_say_what_is_wrong() {
        let l = Limits::default();
        let eye = |name: &str, numbers: &[f64]| {
            Value::List(
                std::iter::once(Value::str(name))
                    .chain(numbers.iter().map(|&x| Value::Float64(x)))
                    .collect(),
            )
        };
        let gaze = |tag: &str, t: f64, left: Value, right: Value| {
            vec![
                Value::str(tag),
                Value::List(vec![Value::str("version"), Value::Int32(2)]),
                Value::Int32(1),
                Value::Float64(t),
                left,
                right,
            ]
        };
        let ray = [0.0, 0.0, 0.0, 0.1, 0.0, -1.0];
        for (items, want) in [
            (vec![Value::str("hello")], "does not start with"),
            (
                gaze("look", 1.0, eye("left", &[]), eye("right", &[])),
                "does not start with",
            ),
            (
                gaze("gaze", 1.0, eye("left", &[]), eye("right", &[]))[..5].to_vec(),
                "5 items, expected 6",
            ),
            (
                // Version 1: no version item.
                vec![
                    Value::str("gaze"),
                    Value::Int32(1),
                    Value::Float64(1.0),
                    eye("left", &[]),
                    eye("right", &[]),
                ],
                "speaks gaze link version 1, this gazexr 2",
            ),
            (
                [
                    vec![
                        Value::str("gaze"),
                        Value::List(vec![Value::str("version"), Value::Int32(3)]),
                    ],
                    vec![Value::str("whatever comes next")],
                ]
                .concat(),
                "speaks gaze link version 3, this gazexr 2",
            ),
            (
                gaze("gaze", f64::NAN, eye("left", &[]), eye("right", &[])),
                "time",
            ),
            (
                gaze("gaze", 1.0, eye("right", &[]), eye("left", &[])),
                "left eye's list",
            ),
            (
                gaze("gaze", 1.0, eye("left", &[1.0]), eye("right", &[])),
                "1 numbers",
            ),
            (
                gaze(
                    "gaze",
                    1.0,
                    eye("left", &ray),
                    eye("right", &[0.0, 0.0, 0.0, f64::INFINITY, 0.0, -1.0]),
                ),
                "not finite",
            ),
            (
                gaze("gaze", 1.0, eye("left", &[]), eye("right", &[0.0; 6])),
                "direction is zero",
            ),
        ] {
            let err = GazeMessage::decode(&bottle::encode(&items), &l)
                .unwrap_err()
                .to_string();
            assert!(err.contains(want), "{err:?} should say {want:?}");
        }
        let (_, mut payload) = message().encode();
        payload.push(0);
        assert!(GazeMessage::decode(&payload, &l).is_err());
    }

    const VIEWER: &str = "/viewer/gaze:o";
    const OTHER: &str = "/other/gaze:o";
    const STALE_S: f64 = 0.25;

    fn test_key() -> GazeKey {
        GazeKey::from_bytes(b"0123456789abcdef0123").unwrap()
    }

    /// An inbox taking only messages tagged with [`test_key`], its clock
    /// starting at `epoch`.
    fn keyed_inbox(epoch: Instant) -> Inbox {
        let mut inbox = Inbox::new("/gazexr/gaze:i", epoch, STALE_S, Limits::default());
        inbox.auth = Some((test_key(), ReplayGuard::default()));
        inbox
    }

    /// `payload` from port `from`, over connection `connection` (its own
    /// address), read `at_s` after `epoch`.
    fn received(from: &str, connection: u8, payload: &[u8], epoch: Instant, at_s: f64) -> Received {
        let at = epoch + Duration::from_secs_f64(at_s);
        Received {
            from: from.to_owned(),
            envelope: None,
            payload: payload.to_vec(),
            received: at,
            connection: connection.into(),
            peer_ip: Some(IpAddr::from([10, 0, 0, connection])),
            connected: at,
        }
    }

    /// The bytes of a message stamped `stamp_s`, tagged with [`test_key`]
    /// for port `from` and `counter`.
    fn tagged(stamp_s: f64, counter: i64, from: &str) -> Vec<u8> {
        let m = GazeMessage {
            stamp_s,
            ..message()
        };
        m.encode_tagged(&test_key(), counter, from).1
    }

    /// All a message may change but the stats: the sender and when it was
    /// heard, the clock map, the newest message and the replay guard's
    /// highest counter for each viewer.
    fn state(inbox: &Inbox) -> String {
        let guard = inbox
            .auth
            .as_ref()
            .map(|(_, g)| [VIEWER, OTHER].map(|s| g.highest(s)));
        format!(
            "sender {:?} heard at {:?}, {:?}, newest {:?}, guard {guard:?}",
            inbox.sender, inbox.sender_heard_s, inbox.clock, inbox.newest
        )
    }

    /// #25: a hello, and messages of other link versions (1: none, 3:
    /// one shaped otherwise after its version), change nothing but the
    /// count; each mismatch is said once per viewer and version; a hello
    /// of this version is no malformed message, and the same viewer's
    /// message of this version is then taken.
    #[test]
    fn other_link_versions_change_nothing_and_are_said_once() {
        let epoch = Instant::now();
        let mut inbox = Inbox::new("/gazexr/gaze:i", epoch, STALE_S, Limits::default());
        let mut stats = GazeLinkStats::default();
        let encode = |items: Vec<Value>| bottle::encode(&items);
        let version = |v: i32| Value::List(vec![Value::str("version"), Value::Int32(v)]);
        let (_, ours) = message().encode();
        let mut v1 = bottle::decode(&ours, &Limits::default()).unwrap().0;
        v1.remove(1);
        let v3 = encode(vec![Value::str("gaze"), version(3), Value::str("?")]);
        let hello = |v: i32| encode(vec![Value::str(HELLO_TAG), Value::Int32(v)]);
        let before = state(&inbox);
        for (k, payload) in [encode(v1.clone()), v3.clone(), hello(3), encode(v1), v3]
            .iter()
            .enumerate()
        {
            inbox.take(
                &received(VIEWER, 1, payload, epoch, 0.01 * k as f64),
                &mut stats,
            );
        }
        assert_eq!(state(&inbox), before);
        assert_eq!(stats.wrong_version, 5);
        assert_eq!(stats.malformed, 0);
        assert_eq!(
            inbox.versions_said,
            [(VIEWER.to_owned(), 1), (VIEWER.to_owned(), 3)].into()
        );
        inbox.take(&received(VIEWER, 1, &hello(2), epoch, 0.1), &mut stats);
        assert_eq!((stats.wrong_version, stats.malformed), (5, 0));
        assert_eq!(state(&inbox), before, "a hello carries no gaze");
        inbox.take(&received(VIEWER, 1, &ours, epoch, 0.2), &mut stats);
        assert_eq!(newest_stamp(&inbox), Some(message().stamp_s));
        // The line says both versions and which end to update.
        let said = version_mismatch("the viewer /v", 1, "this gazexr robot");
        assert!(
            said.contains("version 1, this gazexr robot speaks version 2: update the viewer /v"),
            "{said}"
        );
        let said = version_mismatch("the gazexr robot at /g", 3, "this viewer");
        assert!(
            said.contains("version 3, this viewer speaks version 2: update this viewer"),
            "{said}"
        );
    }

    fn newest_stamp(inbox: &Inbox) -> Option<f64> {
        inbox.newest.as_ref().map(|n| n.stamp_s)
    }

    /// The stats after one more message refused as a replay: the refusal
    /// is counted there (the guard's counters do not move; [`state`]).
    fn plus_one_replayed(s: GazeLinkStats) -> GazeLinkStats {
        GazeLinkStats {
            messages: s.messages + 1,
            replayed: s.replayed + 1,
            ..s
        }
    }

    /// Issue 26.5: a recorded authentic message sent again, recorded long
    /// ago or just now, changes nothing: not the sender or when it was
    /// heard, not the clock map or the newest gaze, not the guard's highest
    /// counter. Only `stats.replayed` counts it.
    #[test]
    fn a_replayed_authentic_message_of_any_age_changes_nothing() {
        let epoch = Instant::now();
        let mut inbox = keyed_inbox(epoch);
        let mut stats = GazeLinkStats::default();
        let s0 = message().stamp_s;
        // The viewer's session: a message 5 s ago, then two just now.
        let old = tagged(s0, 1_000, VIEWER);
        let recent = tagged(s0 + 5.0, 6_000, VIEWER);
        let newest = tagged(s0 + 5.01, 6_010, VIEWER);
        for (payload, at_s) in [(&old, 0.002), (&recent, 5.002), (&newest, 5.012)] {
            inbox.take(&received(VIEWER, 1, payload, epoch, at_s), &mut stats);
        }
        assert_eq!(newest_stamp(&inbox), Some(s0 + 5.01));
        assert_eq!((stats.messages, stats.replayed), (3, 0));
        let before = state(&inbox);
        for (payload, age) in [(&old, "5 s"), (&recent, "10 ms"), (&newest, "0 s")] {
            let stats_before = stats;
            inbox.take(&received(VIEWER, 1, payload, epoch, 5.02), &mut stats);
            assert_eq!(
                state(&inbox),
                before,
                "a replay of the message {age} old changed the link's state"
            );
            assert_eq!(stats, plus_one_replayed(stats_before), "{age} old");
        }
        // The viewer's next message is taken as before.
        let next = tagged(s0 + 5.03, 6_020, VIEWER);
        inbox.take(&received(VIEWER, 1, &next, epoch, 5.032), &mut stats);
        assert_eq!(newest_stamp(&inbox), Some(s0 + 5.03));
        assert_eq!(inbox.auth.as_ref().unwrap().1.highest(VIEWER), Some(6_020));
    }

    /// A recorded message replayed over a new connection (another address)
    /// switches no sender and resets nothing, while another viewer sends
    /// or once it paused; and a second viewer's message refused while the
    /// first sends leaves no counter behind.
    #[test]
    fn a_replay_from_another_connection_switches_no_sender() {
        let epoch = Instant::now();
        let mut inbox = keyed_inbox(epoch);
        let mut stats = GazeLinkStats::default();
        let s0 = message().stamp_s;
        // VIEWER sends; then OTHER, once VIEWER has been silent past the bound.
        let recorded = tagged(s0, 1_000, VIEWER);
        inbox.take(&received(VIEWER, 1, &recorded, epoch, 0.0), &mut stats);
        let other = tagged(s0 + 1.0, 2_000, OTHER);
        inbox.take(&received(OTHER, 2, &other, epoch, 1.0), &mut stats);
        assert_eq!(inbox.sender.as_deref(), Some(OTHER));
        assert_eq!(newest_stamp(&inbox), Some(s0 + 1.0));
        // VIEWER's recording from a third address: while OTHER sends, and
        // once OTHER paused past the bound.
        let (before, stats_before) = (state(&inbox), stats);
        for at_s in [1.01, 1.0 + 2.0 * STALE_S] {
            inbox.take(&received(VIEWER, 3, &recorded, epoch, at_s), &mut stats);
            assert_eq!(state(&inbox), before, "replayed at {at_s} s");
        }
        assert_eq!(stats, plus_one_replayed(plus_one_replayed(stats_before)));
        // OTHER is not locked out: its next message is taken.
        let at_s = 1.0 + 2.0 * STALE_S + 0.01;
        let resumed = tagged(s0 + at_s, 2_010, OTHER);
        inbox.take(&received(OTHER, 2, &resumed, epoch, at_s), &mut stats);
        assert_eq!(inbox.sender.as_deref(), Some(OTHER));
        assert_eq!(newest_stamp(&inbox), Some(s0 + at_s));
        // VIEWER's new message while OTHER sends: refused, nothing recorded...
        let fresh = tagged(s0 + at_s, 1_100, VIEWER);
        let (before, stats_before) = (state(&inbox), stats);
        inbox.take(&received(VIEWER, 1, &fresh, epoch, at_s + 0.01), &mut stats);
        assert_eq!(state(&inbox), before);
        assert_eq!(stats.other_senders, stats_before.other_senders + 1);
        // ... so it is still new once OTHER has been silent past the bound.
        inbox.take(&received(VIEWER, 1, &fresh, epoch, at_s + 1.0), &mut stats);
        assert_eq!(inbox.sender.as_deref(), Some(VIEWER));
        assert_eq!(inbox.auth.as_ref().unwrap().1.highest(VIEWER), Some(1_100));
    }

    /// Without a tag, under another key, under another port's name or with
    /// a byte changed, a message changes nothing (counted as
    /// unauthenticated), whether the viewer sends or paused.
    #[test]
    fn an_unauthenticated_message_changes_nothing() {
        let epoch = Instant::now();
        let mut inbox = keyed_inbox(epoch);
        let mut stats = GazeLinkStats::default();
        let s0 = message().stamp_s;
        inbox.take(
            &received(VIEWER, 1, &tagged(s0, 1_000, VIEWER), epoch, 0.0),
            &mut stats,
        );
        let l = Limits::default();
        let authentic = tagged(s0 - 10.0, 5_000, VIEWER);
        let with_item = |k: usize, v: Value| {
            let mut items = bottle::decode(&authentic, &l).unwrap().0;
            items[k] = v;
            bottle::encode(&items)
        };
        let other_key = GazeKey::from_bytes(b"another key, also long enough").unwrap();
        let old = GazeMessage {
            stamp_s: s0 - 10.0,
            ..message()
        };
        let auth = |counter| {
            let tag = bottle::decode(&authentic, &l).unwrap().0[6].clone();
            let Value::List(mut items) = tag else {
                unreachable!()
            };
            items[1] = Value::Int64(counter);
            Value::List(items)
        };
        let cases = [
            ("untagged", VIEWER, old.encode().1),
            (
                "another key",
                VIEWER,
                old.encode_tagged(&other_key, 9_000, VIEWER).1,
            ),
            ("another port's tag", OTHER, authentic.clone()),
            (
                "a changed stamp",
                VIEWER,
                with_item(3, Value::Float64(s0 - 20.0)),
            ),
            ("a changed counter", VIEWER, with_item(6, auth(9_000))),
        ];
        for at_s in [0.01, 1.0] {
            for (what, from, payload) in &cases {
                let (before, stats_before) = (state(&inbox), stats);
                inbox.take(&received(from, 2, payload, epoch, at_s), &mut stats);
                assert_eq!(state(&inbox), before, "{what} at {at_s} s");
                let want = GazeLinkStats {
                    messages: stats_before.messages + 1,
                    unauthenticated: stats_before.unauthenticated + 1,
                    ..stats_before
                };
                assert_eq!(stats, want, "{what} at {at_s} s");
            }
        }
        // The authentic message itself is taken (a new counter, the clock
        // stepped back past a reordering: the clock map starts again).
        inbox.take(&received(VIEWER, 1, &authentic, epoch, 1.0), &mut stats);
        assert_eq!(newest_stamp(&inbox), Some(s0 - 10.0));
    }
}
