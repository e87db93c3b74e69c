//! A controlboard client, talking to a `controlBoard_nws_yarp` server as
//! YARP's `remote_controlboard` does: RPC on `<remote>/rpc:i` (axes, axis
//! names, limits, control modes), streamed commands on
//! `<remote>/command:i` (velocity moves of a joint group), encoders from
//! `<remote>/state:o` (a vector of positions, stamped).
//!
//! [`EyeLink`] adds what a robot link needs on top: find the eye joints by
//! name, switch them to velocity mode and back, notice a lost or stale link,
//! stop commanding, and reconnect with back-off.
//!
//! Angles in degrees and velocities in degrees per second, as YARP's.

use std::net::IpAddr;
use std::time::{Duration, Instant};

use super::bottle::{self, vocab, vocab_to_string, Value};
use super::envelope::Stamp;
use super::name::NameServer;
use super::port::{open_connection, open_streaming, InputPort};
use super::wire::Connection;
use super::{error_chain, Result, YarpError};

pub(crate) const VOCAB_GET: u32 = vocab("get");
pub(crate) const VOCAB_SET: u32 = vocab("set");
pub const VOCAB_IS: u32 = vocab("is");
pub const VOCAB_OK: u32 = vocab("ok");
pub(crate) const VOCAB_FAILED: u32 = vocab("fail");
pub(crate) const VOCAB_AXES: u32 = vocab("axes");
pub(crate) const VOCAB_INFO_NAME: u32 = vocab("name");
pub(crate) const VOCAB_LIMITS: u32 = vocab("llim");
pub(crate) const VOCAB_ICONTROLMODE: u32 = vocab("icmd");
pub(crate) const VOCAB_CM_CONTROL_MODE: u32 = vocab("cmod");
pub const VOCAB_CM_CONTROL_MODES: u32 = vocab("cmds");
pub(crate) const VOCAB_CM_VELOCITY: u32 = vocab("vel");
pub const VOCAB_CM_POSITION: u32 = vocab("pos");
pub(crate) const VOCAB_VELOCITY_MOVE_GROUP: u32 = vocab("vmog");
/// IPositionControl's `positionMove` and `setRefSpeed` over RPC.
pub(crate) const VOCAB_POSITION_MOVE: u32 = vocab("pos");
pub(crate) const VOCAB_REF_SPEED: u32 = vocab("vel");

/// A joint name that means "this robot has no such joint".
pub(crate) const ABSENT_JOINT: &str = "none";

/// Most axes we accept from a controlboard.
const MAX_AXES: i64 = 256;

/// The eye joints, in this order everywhere: tilt, version, vergence.
pub const EYE_JOINTS: usize = 3;
/// The neck joints, in this order everywhere: pitch, roll, yaw.
pub const NECK_JOINTS: usize = 3;

/// Where the controlboard is and what we call ourselves.
#[derive(Debug, Clone)]
pub struct ControlBoardConfig {
    /// The server's prefix, e.g. `/icub/head`.
    pub remote: String,
    /// Our ports' prefix, e.g. `/gazexr/head`.
    pub local: String,
    /// Axis names of tilt, version and vergence (`none`: absent).
    pub joint_names: [String; EYE_JOINTS],
    /// Axis names of the neck's pitch, roll and yaw (`none`: absent), driven
    /// with the eyes; `None`: the neck is not driven.
    pub neck_names: Option<[String; NECK_JOINTS]>,
    /// Address our input ports listen on.
    pub listen_host: IpAddr,
    /// Timeout for connecting and for each RPC.
    pub timeout: Duration,
    /// Read the encoders only: never change a control mode, never command
    /// (a viewer beside a controller that runs elsewhere).
    pub observe_only: bool,
    /// Where the eye axes' modes found are kept while they are driven
    /// ([`crate::modes_record`]); `None`: not kept (lost on a kill).
    pub modes_file: Option<std::path::PathBuf>,
    /// Where the eyes go in position mode at the first connection and at
    /// exit ([`EyeLink::home`]); `None`: left where they are.
    pub home: Option<Homing>,
}

/// The eyes' home and how they get there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homing {
    /// Tilt, version, vergence (degrees), within the joints' limits.
    pub target_deg: EyeTriple,
    /// The position controller's reference speed.
    pub speed_deg_s: f64,
    /// How long the eyes may take to get there.
    pub timeout: Duration,
    /// How near counts as there.
    pub tolerance_deg: f64,
}

/// How a homing went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HomeOutcome {
    Arrived {
        took: Duration,
    },
    /// Not there within the timeout: left where they were, the largest error.
    NotThere {
        off_deg: f64,
    },
}

impl Default for ControlBoardConfig {
    fn default() -> Self {
        ControlBoardConfig {
            remote: "/icub/head".into(),
            local: "/gazexr/head".into(),
            joint_names: ["eyes_tilt".into(), "eyes_vers".into(), "eyes_verg".into()],
            neck_names: None,
            listen_host: IpAddr::from([127, 0, 0, 1]),
            timeout: Duration::from_secs(2),
            home: None,
            observe_only: false,
            modes_file: None,
        }
    }
}

/// One encoder reading off `state:o`.
#[derive(Debug, Clone, PartialEq)]
pub struct Encoders {
    /// The server's stamp (its clock), when it sent one.
    pub stamp: Option<Stamp>,
    /// All axes, degrees.
    pub positions_deg: Vec<f64>,
}

/// Decode a `state:o` message payload: a vector of doubles.
pub fn decode_state(payload: &[u8], limits: &super::Limits) -> Result<Vec<f64>> {
    let (items, _) = bottle::decode(payload, limits)?;
    items
        .iter()
        .map(|v| {
            v.as_f64()
                .ok_or_else(|| YarpError::malformed(format!("encoder value {v:?} is not a number")))
        })
        .collect()
}

/// The streamed velocity command for a group of joints, as
/// `remote_controlboard` writes it: a pair of a Bottle head
/// `[vmog] N (j...)` and a vector of N velocities.
pub fn encode_velocity_group(joints: &[usize], velocities_deg_s: &[f64]) -> Vec<u8> {
    let head = vec![
        Value::Vocab(VOCAB_VELOCITY_MOVE_GROUP),
        Value::Int32(joints.len() as i32),
        Value::List(joints.iter().map(|&j| Value::Int32(j as i32)).collect()),
    ];
    let mut out = Vec::new();
    out.extend_from_slice(&bottle::TAG_LIST.to_le_bytes());
    out.extend_from_slice(&2i32.to_le_bytes());
    bottle::encode_into(&head, &mut out);
    // A yarp::sig::Vector: a list of float64 without per-item tags.
    out.extend_from_slice(&(bottle::TAG_LIST | bottle::TAG_FLOAT64).to_le_bytes());
    out.extend_from_slice(&(velocities_deg_s.len() as i32).to_le_bytes());
    for v in velocities_deg_s {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

fn reply_failed(reply: &[Value]) -> bool {
    reply.is_empty()
        || reply
            .iter()
            .any(|v| matches!(v, Value::Vocab(x) if *x == VOCAB_FAILED))
}

/// A connection to one controlboard server.
pub struct ControlBoardClient {
    cfg: ControlBoardConfig,
    rpc: Connection,
    command: Connection,
    state: InputPort,
    axis_names: Vec<String>,
    last: Option<(Encoders, Instant)>,
    limits: super::Limits,
    /// The last port other than the head's that sent to our state port.
    foreign_sender: Option<String>,
    /// Bad state messages, for the log's counts.
    bad_state: gazexr_sync::Throttle,
    /// The connection the head's `state:o` made to our port (the first to
    /// send under its name), and a second one claiming that name while the
    /// first is still open.
    head_connection: Option<u64>,
    claimant: Option<u64>,
    claims: gazexr_sync::Throttle,
    /// The head's state port as the name server registered it, and when
    /// we asked it to connect to us: state comes only by a connection made
    /// since, from that host ([`heads_own_connection`]).
    head_host: HeadHost,
    asked_at: Instant,
    strangers: gazexr_sync::Throttle,
}

/// Largest state message accepted (a state vector of 6 axes is ~60 bytes;
/// this leaves room for a board of hundreds).
const MAX_STATE_BYTES: usize = 64 << 10;

impl ControlBoardClient {
    /// Find the server's ports by name and connect to them.
    pub fn connect(ns: &NameServer, cfg: &ControlBoardConfig) -> Result<Self> {
        let rpc = open_connection(
            ns,
            &format!("{}/rpc:i", cfg.remote),
            &format!("{}/rpc:o", cfg.local),
            cfg.timeout,
        )?;
        // Velocities stream without acknowledgements: a head that hangs
        // must not hold up the control tick, whose staleness check stops
        // the commands.
        let command = open_streaming(
            ns,
            &format!("{}/command:i", cfg.remote),
            &format!("{}/command:o", cfg.local),
            cfg.timeout,
        )?;
        // A state vector is a few hundred bytes: no peer gets to queue
        // camera-sized messages here.
        let state_limits = super::Limits {
            max_message_bytes: MAX_STATE_BYTES,
            ..ns.limits
        };
        let state = InputPort::open(
            ns,
            &format!("{}/state:i", cfg.local),
            cfg.listen_host,
            state_limits,
        )?;
        let head_state = format!("{}/state:o", cfg.remote);
        let head_host = HeadHost::new(ns.query(&head_state)?.socket_addr()?.ip());
        let asked_at = Instant::now();
        state.connect_from(&head_state)?;
        let mut c = ControlBoardClient {
            cfg: cfg.clone(),
            rpc,
            command,
            state,
            axis_names: Vec::new(),
            last: None,
            limits: ns.limits,
            foreign_sender: None,
            bad_state: gazexr_sync::Throttle::new(),
            head_connection: None,
            claimant: None,
            claims: gazexr_sync::Throttle::new(),
            head_host,
            asked_at,
            strangers: gazexr_sync::Throttle::new(),
        };
        let n = c.axes()?;
        let mut names = Vec::with_capacity(n);
        for j in 0..n {
            names.push(c.axis_name(j)?);
        }
        c.axis_names = names;
        Ok(c)
    }

    pub fn config(&self) -> &ControlBoardConfig {
        &self.cfg
    }

    /// One RPC to `rpc:i`.
    pub fn call(&mut self, cmd: &[Value]) -> Result<Vec<Value>> {
        self.rpc.rpc(cmd)
    }

    fn get(&mut self, cmd: &[Value], what: &str) -> Result<Vec<Value>> {
        let reply = self.call(cmd)?;
        if reply_failed(&reply) {
            return Err(YarpError::Remote(format!(
                "{} refused {what}: {}",
                self.cfg.remote,
                bottle::to_text(&reply)
            )));
        }
        Ok(reply)
    }

    /// Number of axes.
    pub fn axes(&mut self) -> Result<usize> {
        let r = self.get(
            &[Value::Vocab(VOCAB_GET), Value::Vocab(VOCAB_AXES)],
            "get axes",
        )?;
        match r.get(2).and_then(Value::as_i64) {
            Some(n) if (0..=MAX_AXES).contains(&n) => Ok(n as usize),
            _ => Err(YarpError::malformed(format!(
                "axes reply {}",
                bottle::to_text(&r)
            ))),
        }
    }

    /// The name of axis `j`.
    pub(crate) fn axis_name(&mut self, j: usize) -> Result<String> {
        let r = self.get(
            &[
                Value::Vocab(VOCAB_GET),
                Value::Vocab(VOCAB_INFO_NAME),
                Value::Int32(j as i32),
            ],
            "get axis name",
        )?;
        r.get(2)
            .and_then(Value::as_str)
            .map(str::to_string)
            .ok_or_else(|| YarpError::malformed(format!("axis name reply {}", bottle::to_text(&r))))
    }

    /// The names of all axes, as read at connection.
    pub fn axis_names(&self) -> &[String] {
        &self.axis_names
    }

    /// The axis index of `name`; `Ok(None)` for the name `none`.
    pub fn find_axis(&self, name: &str) -> Result<Option<usize>> {
        if name == ABSENT_JOINT {
            return Ok(None);
        }
        self.axis_names
            .iter()
            .position(|n| n == name)
            .map(Some)
            .ok_or_else(|| {
                YarpError::Remote(format!(
                    "{} has no axis named {name:?} (it has {:?})",
                    self.cfg.remote, self.axis_names
                ))
            })
    }

    /// Joint limits of axis `j` in degrees; `None` when the device does not
    /// report them.
    pub(crate) fn joint_limits(&mut self, j: usize) -> Result<Option<(f64, f64)>> {
        let r = self.call(&[
            Value::Vocab(VOCAB_GET),
            Value::Vocab(VOCAB_LIMITS),
            Value::Int32(j as i32),
        ])?;
        if reply_failed(&r) {
            return Ok(None);
        }
        match (
            r.get(2).and_then(Value::as_f64),
            r.get(3).and_then(Value::as_f64),
        ) {
            (Some(lo), Some(hi)) if lo.is_finite() && hi.is_finite() && lo <= hi => {
                Ok(Some((lo, hi)))
            }
            (Some(_), Some(_)) => Ok(None),
            _ => Err(YarpError::malformed(format!(
                "limits reply {}",
                bottle::to_text(&r)
            ))),
        }
    }

    /// The control mode of axis `j` (a vocab such as `vel` or `pos`).
    pub(crate) fn control_mode(&mut self, j: usize) -> Result<u32> {
        let r = self.get(
            &[
                Value::Vocab(VOCAB_GET),
                Value::Vocab(VOCAB_ICONTROLMODE),
                Value::Vocab(VOCAB_CM_CONTROL_MODE),
                Value::Int32(j as i32),
            ],
            "get control mode",
        )?;
        // [is] j [mode] ...
        r.get(2).and_then(Value::as_vocab).ok_or_else(|| {
            YarpError::malformed(format!("control mode reply {}", bottle::to_text(&r)))
        })
    }

    /// Set the control mode of axis `j`.
    pub(crate) fn set_control_mode(&mut self, j: usize, mode: u32) -> Result<()> {
        self.get(
            &[
                Value::Vocab(VOCAB_SET),
                Value::Vocab(VOCAB_ICONTROLMODE),
                Value::Vocab(VOCAB_CM_CONTROL_MODE),
                Value::Int32(j as i32),
                Value::Vocab(mode),
            ],
            &format!("control mode [{}] on axis {j}", vocab_to_string(mode)),
        )?;
        Ok(())
    }

    /// Move axis `j` to `deg` in position mode (`positionMove`).
    pub(crate) fn position_move(&mut self, j: usize, deg: f64) -> Result<()> {
        self.get(
            &[
                Value::Vocab(VOCAB_SET),
                Value::Vocab(VOCAB_POSITION_MOVE),
                Value::Int32(j as i32),
                Value::Float64(deg),
            ],
            &format!("a position move of axis {j} to {deg}"),
        )?;
        Ok(())
    }

    /// The position controller's reference speed for axis `j` (`setRefSpeed`).
    pub(crate) fn set_ref_speed(&mut self, j: usize, deg_s: f64) -> Result<()> {
        self.get(
            &[
                Value::Vocab(VOCAB_SET),
                Value::Vocab(VOCAB_REF_SPEED),
                Value::Int32(j as i32),
                Value::Float64(deg_s),
            ],
            &format!("reference speed {deg_s} on axis {j}"),
        )?;
        Ok(())
    }

    /// Stream velocities (deg/s) for the given axes.
    pub(crate) fn velocity_move(
        &mut self,
        joints: &[usize],
        velocities_deg_s: &[f64],
    ) -> Result<()> {
        if joints.len() != velocities_deg_s.len() {
            return Err(YarpError::Remote(
                "joints and velocities differ in length".into(),
            ));
        }
        if joints.is_empty() {
            return Ok(());
        }
        let payload = encode_velocity_group(joints, velocities_deg_s);
        self.command.send_data(None, &payload)
    }

    /// The last port other than the head's own `state:o` that wrote to
    /// our state port (its messages were ignored).
    pub fn foreign_sender(&mut self) -> Option<&str> {
        self.drain_state();
        self.foreign_sender.as_deref()
    }

    /// The newest encoder reading received so far (non-blocking), and when
    /// it arrived on our clock.
    pub(crate) fn poll_encoders(&mut self) -> Option<(Encoders, Instant)> {
        self.drain_state();
        self.last.clone()
    }

    /// Whether a message sent under the head's name came from the head: the
    /// first connection that sent under it, while it is open. With a second
    /// connection claiming the name while the first is open, neither is
    /// believed (no encoders: the commands stop, and the link goes stale
    /// and reconnects) until one of them goes; the log says so.
    fn sent_by_the_head(&mut self, m: &super::port::Received, expected: &str) -> bool {
        let owner = *self.head_connection.get_or_insert(m.connection);
        if owner != m.connection {
            if self.state.is_connected(owner) {
                self.claimant = Some(m.connection);
                if let Some(n) = self.claims.note() {
                    log::warn!(
                        "{}: a second connection claims to be {expected}; while both are open \
                         neither is believed, so the eyes are not commanded ({n} message(s) so far)",
                        self.state.name()
                    );
                }
            } else if self.state.is_connected(m.connection) {
                // The head's connection went away; this open one is its new one.
                self.head_connection = Some(m.connection);
                self.claimant = None;
            }
        }
        if let Some(other) = self.claimant {
            let head = self.head_connection.unwrap_or(owner);
            if self.state.is_connected(other) && self.state.is_connected(head) {
                self.last = None;
                return false;
            }
            self.claimant = None;
        }
        // Only the head's own connection: a claimant that sent and went away
        // before this drain is not believed either.
        self.head_connection == Some(m.connection)
    }

    /// Take in every state message waiting on our port.
    fn drain_state(&mut self) {
        for m in self.state.drain() {
            self.take_state(m);
        }
    }

    fn take_state(&mut self, m: super::port::Received) {
        // Only the head's own state stream counts: anything else connected
        // to our port (a stray `yarp connect`) must not pass for fresh
        // encoders.
        let expected = format!("{}/state:o", self.cfg.remote);
        if m.from != expected {
            if self.foreign_sender.as_deref() != Some(m.from.as_str()) {
                log::warn!(
                    "{}: ignoring state from {:?} (only {expected} is read)",
                    self.state.name(),
                    m.from
                );
                self.foreign_sender = Some(m.from);
            }
            return;
        }
        if let Err(why) = heads_own_connection(&m, &self.head_host, self.asked_at) {
            if let Some(n) = self.strangers.note() {
                log::warn!(
                    "{}: ignoring state that names itself {expected}: {why} ({n} message(s) so far)",
                    self.state.name()
                );
            }
            return;
        }
        if !self.sent_by_the_head(&m, &expected) {
            return;
        }
        match decode_state(&m.payload, &self.limits) {
            Ok(positions_deg) => {
                let stamp = m.envelope.as_deref().and_then(Stamp::parse);
                // Dated by when it came off the socket, not when it is read
                // here: after a stall, a queued reading is as old as it is.
                self.last = Some((
                    Encoders {
                        stamp,
                        positions_deg,
                    },
                    m.received,
                ));
            }
            Err(e) => {
                if let Some(n) = self.bad_state.note() {
                    log::warn!(
                        "{}: ignoring a bad state message ({n} so far): {}",
                        self.state.name(),
                        error_chain(&e)
                    );
                }
            }
        }
    }
}

/// Position mode, reference speed and a move for each of `eyes` (axis,
/// target), then the encoders watched until all are within the tolerance
/// or the timeout passes.
fn home_link(link: &mut Link, eyes: &[(usize, f64)], h: &Homing) -> Result<HomeOutcome> {
    let t0 = Instant::now();
    for &(j, _) in eyes {
        link.cb.set_ref_speed(j, h.speed_deg_s)?;
        link.cb.set_control_mode(j, VOCAB_CM_POSITION)?;
    }
    for &(j, t) in eyes {
        link.cb.position_move(j, t)?;
    }
    let mut off_deg = f64::INFINITY;
    loop {
        if let Some((enc, _)) = link.cb.poll_encoders() {
            off_deg = eyes
                .iter()
                .map(|&(j, t)| {
                    enc.positions_deg
                        .get(j)
                        .map_or(f64::INFINITY, |p| (p - t).abs())
                })
                .fold(0.0, f64::max);
            if off_deg <= h.tolerance_deg {
                return Ok(HomeOutcome::Arrived { took: t0.elapsed() });
            }
        }
        if t0.elapsed() >= h.timeout {
            return Ok(HomeOutcome::NotThere { off_deg });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Whether a state message can have come by the connection the head's
/// `state:o` opened when we asked it to: one accepted since we asked, from
/// the host the name server registered for that port (loopback standing
/// for this machine's own addresses: the head connects to our loopback
/// address from there). Names are the sender's say; the host is not.
pub(crate) fn heads_own_connection(
    m: &super::port::Received,
    head: &HeadHost,
    asked_at: Instant,
) -> std::result::Result<(), String> {
    if m.connected < asked_at {
        return Err("its connection was made before gazexr asked the head to connect".into());
    }
    let Some(peer) = m.peer_ip else {
        return Ok(());
    };
    // An IPv4 peer on a dual-stack socket shows as ::ffff:a.b.c.d.
    let peer = peer.to_canonical();
    if peer == head.ip || (peer.is_loopback() && head.this_machine) {
        Ok(())
    } else {
        Err(format!(
            "it comes from {peer}, the head's port is registered at {}",
            head.ip
        ))
    }
}

/// The host the name server registered for the head's state port, and
/// whether it is this machine (then its connection comes from loopback);
/// found once per connection to the head, not per message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct HeadHost {
    ip: IpAddr,
    this_machine: bool,
}

impl HeadHost {
    pub(crate) fn new(ip: IpAddr) -> Self {
        let ip = ip.to_canonical();
        // An address this machine can bind is one of its own.
        let this_machine = ip.is_loopback() || std::net::UdpSocket::bind((ip, 0)).is_ok();
        HeadHost { ip, this_machine }
    }
}

/// The three eye angles or velocities, in [`EYE_JOINTS`] order.
pub(crate) type EyeTriple = [f64; EYE_JOINTS];

/// Encoder angles of the eye joints (absent joints read 0).
#[derive(Debug, Clone, PartialEq)]
pub struct EyeReading {
    pub stamp: Option<Stamp>,
    pub angles_deg: EyeTriple,
    /// The neck's pitch, roll and yaw where the neck is driven (absent
    /// joints read 0), from the same state vector.
    pub neck_deg: Option<[f64; NECK_JOINTS]>,
    pub received: Instant,
}

/// The state of the link, for callers and logs.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkState {
    Up,
    /// Down since the given reason; next attempt after `retry_in`.
    Down {
        reason: String,
        retry_in: Duration,
    },
}

/// A self-healing link to the eye joints of a controlboard.
pub struct EyeLink {
    ns: NameServer,
    cfg: ControlBoardConfig,
    client: Option<Link>,
    /// Modes found on the eye joints at the first connection, restored on
    /// [`EyeLink::shutdown`].
    saved_modes: Vec<(usize, u32)>,
    /// Encoders older than this mean the link is stale.
    pub stale_after: Duration,
    backoff: Duration,
    next_try: Instant,
    last_reason: String,
    /// How many times the link came up (1 after the first connection).
    pub connections: u32,
    /// The joint limits the device reported (degrees), per eye joint.
    pub device_limits: [Option<(f64, f64)>; EYE_JOINTS],
    /// The same per neck joint, where the neck is driven.
    pub neck_device_limits: [Option<(f64, f64)>; NECK_JOINTS],
    /// Whether a neck axis missing on the board was reported.
    neck_missing_said: bool,
}

struct Link {
    cb: ControlBoardClient,
    joints: [Option<usize>; EYE_JOINTS],
    /// The neck's axes, where the neck is driven.
    neck: [Option<usize>; NECK_JOINTS],
    up_since: Instant,
}

impl Link {
    /// Every axis driven: the eyes', then the neck's.
    fn axes(&self) -> Vec<usize> {
        self.joints
            .iter()
            .chain(&self.neck)
            .flatten()
            .copied()
            .collect()
    }
}

const BACKOFF_MIN: Duration = Duration::from_millis(100);
const BACKOFF_MAX: Duration = Duration::from_secs(2);

impl EyeLink {
    /// A link that connects on first use (and whenever it is down).
    pub fn new(ns: NameServer, cfg: ControlBoardConfig) -> Self {
        EyeLink {
            ns,
            cfg,
            client: None,
            saved_modes: Vec::new(),
            stale_after: Duration::from_millis(500),
            backoff: BACKOFF_MIN,
            next_try: Instant::now(),
            last_reason: "not connected yet".into(),
            connections: 0,
            device_limits: [None; EYE_JOINTS],
            neck_device_limits: [None; NECK_JOINTS],
            neck_missing_said: false,
        }
    }

    /// Which neck joints (pitch, roll, yaw) the link drives: those found on
    /// the board while it is up, else those named (none where the neck is
    /// not driven).
    pub fn neck_present(&self) -> [bool; NECK_JOINTS] {
        match (&self.client, &self.cfg.neck_names) {
            (Some(link), _) => link.neck.map(|j| j.is_some()),
            (None, Some(names)) => std::array::from_fn(|k| names[k] != ABSENT_JOINT),
            (None, None) => [false; NECK_JOINTS],
        }
    }

    /// Whether the neck is driven with the eyes (its names configured).
    pub fn drives_neck(&self) -> bool {
        self.cfg.neck_names.is_some()
    }

    pub fn state(&self) -> LinkState {
        if self.client.is_some() {
            LinkState::Up
        } else {
            LinkState::Down {
                reason: self.last_reason.clone(),
                retry_in: self.next_try.saturating_duration_since(Instant::now()),
            }
        }
    }

    /// Whether this link only reads the encoders.
    pub fn observe_only(&self) -> bool {
        self.cfg.observe_only
    }

    /// Which axes of the controlboard the eye joints are (when up).
    pub fn joints(&self) -> Option<[Option<usize>; EYE_JOINTS]> {
        self.client.as_ref().map(|l| l.joints)
    }

    /// Connect now if down and the back-off allows it; `true` when up.
    pub fn ensure_up(&mut self) -> bool {
        if self.client.is_some() {
            return true;
        }
        let now = Instant::now();
        if now < self.next_try {
            return false;
        }
        match self.open() {
            Ok(link) => {
                log::info!("{}: link up", self.cfg.remote);
                self.client = Some(link);
                self.backoff = BACKOFF_MIN;
                self.connections += 1;
                if self.connections == 1 {
                    self.home_and_say("at start");
                }
                true
            }
            Err(e) => {
                self.mark_down(format!("connecting: {}", error_chain(&e)));
                false
            }
        }
    }

    fn open(&mut self) -> Result<Link> {
        let cb = ControlBoardClient::connect(&self.ns, &self.cfg)?;
        let mut joints = [None; EYE_JOINTS];
        for (k, name) in self.cfg.joint_names.iter().enumerate() {
            joints[k] = cb.find_axis(name)?;
        }
        // The neck is optional: a board without an axis of that name has
        // no such joint (said once), and the eyes still come up.
        let mut neck = [None; NECK_JOINTS];
        if let Some(names) = &self.cfg.neck_names {
            for (k, name) in names.iter().enumerate() {
                neck[k] = match cb.find_axis(name) {
                    Ok(j) => j,
                    Err(e) => {
                        if !self.neck_missing_said {
                            self.neck_missing_said = true;
                            log::warn!("{e}: that neck joint is left out");
                        }
                        None
                    }
                };
            }
        }
        let mut link = Link {
            cb,
            joints,
            neck,
            up_since: Instant::now(),
        };
        self.read_device_limits(&mut link)?;
        if self.cfg.observe_only {
            return Ok(link);
        }
        self.take_over(link)
    }

    /// Reads each driven joint's limits off the device.
    fn read_device_limits(&mut self, link: &mut Link) -> Result<()> {
        for (k, j) in link.joints.iter().enumerate() {
            if let Some(j) = *j {
                self.device_limits[k] = link.cb.joint_limits(j)?;
            }
        }
        for (k, j) in link.neck.iter().enumerate() {
            if let Some(j) = *j {
                self.neck_device_limits[k] = link.cb.joint_limits(j)?;
            }
        }
        Ok(())
    }

    /// Every driven axis into velocity mode (the modes found kept to put
    /// back), checked, and still.
    fn take_over(&mut self, mut link: Link) -> Result<Link> {
        let axes = link.axes();
        let cb = &mut link.cb;
        // The modes as found, kept only once every joint's mode was read: a
        // connection that fails half-way must not leave a partial record
        // that later connections would trust.
        let mut found = Vec::with_capacity(axes.len());
        for &j in &axes {
            found.push((j, cb.control_mode(j)?));
        }
        if self.saved_modes.is_empty() {
            self.saved_modes = self.modes_to_put_back(&found);
        }
        for &(j, mode) in &found {
            if mode != VOCAB_CM_VELOCITY {
                cb.set_control_mode(j, VOCAB_CM_VELOCITY)?;
            }
        }
        for &j in &axes {
            let mode = cb.control_mode(j)?;
            if mode != VOCAB_CM_VELOCITY {
                return Err(YarpError::Remote(format!(
                    "axis {j} stays in mode [{}] after asking for velocity",
                    vocab_to_string(mode)
                )));
            }
        }
        // Whatever the head still carries out from before (a command queued
        // when the link was lost) ends here.
        cb.velocity_move(&axes, &vec![0.0; axes.len()])?;
        Ok(link)
    }

    /// Takes the link down, whatever the reason, with a last zero velocity
    /// first where the link still takes it (best effort: the send is bounded
    /// by the connection's write timeout, and its failure changes nothing).
    fn mark_down(&mut self, reason: String) {
        if let Some(mut link) = self.client.take() {
            // Not on a command connection that failed: the zero would be
            // appended to a half-written message.
            if !self.cfg.observe_only && !link.cb.command.is_broken() {
                let axes = link.axes();
                let _ = link.cb.velocity_move(&axes, &vec![0.0; axes.len()]);
            }
            log::warn!("{}: link down: {reason}", self.cfg.remote);
        }
        self.last_reason = reason;
        self.next_try = Instant::now() + self.backoff;
        self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
    }

    /// Bring the link up if it is down (back-off allowing), take it down if
    /// its encoders went stale (zeroing the eyes if it still can); `true`
    /// when it is up and fresh.
    fn check_fresh(&mut self) -> bool {
        if !self.ensure_up() {
            return false;
        }
        let stale_after = self.stale_after;
        let Some(link) = self.client.as_mut() else {
            return false;
        };
        let fresh_since = match link.cb.poll_encoders() {
            Some((_, at)) => at.max(link.up_since),
            None => link.up_since,
        };
        if fresh_since.elapsed() > stale_after {
            self.mark_down(format!("encoders stale for {:?}", fresh_since.elapsed()));
            return false;
        }
        true
    }

    /// The newest eye reading, or `None` while the link is down (or before
    /// the first reading). A link whose encoders went stale is taken down.
    pub fn read(&mut self) -> Option<EyeReading> {
        if !self.check_fresh() {
            return None;
        }
        let link = self.client.as_mut()?;
        let (enc, at) = link.cb.poll_encoders()?;
        let (joints, neck) = (link.joints, link.neck);
        let mut angles_deg = [0.0; EYE_JOINTS];
        let mut neck_deg = [0.0; NECK_JOINTS];
        let wanted = joints
            .iter()
            .zip(angles_deg.iter_mut())
            .chain(neck.iter().zip(neck_deg.iter_mut()));
        for (j, slot) in wanted {
            if let Some(j) = j {
                match enc.positions_deg.get(*j) {
                    Some(v) => *slot = *v,
                    None => {
                        let n = enc.positions_deg.len();
                        self.mark_down(format!("state has {n} axes, axis {j} missing"));
                        return None;
                    }
                }
            }
        }
        Some(EyeReading {
            stamp: enc.stamp,
            angles_deg,
            neck_deg: self.drives_neck().then_some(neck_deg),
            received: at,
        })
    }

    /// Send eye velocities (deg/s; absent joints are skipped). Returns
    /// `false`, sending nothing, while the link is down or stale, and
    /// always on an observe-only link.
    pub fn command(&mut self, velocities_deg_s: EyeTriple) -> bool {
        self.command_axes(|l| l.joints, velocities_deg_s, "eye")
    }

    /// Send the neck's velocities (deg/s; pitch, roll, yaw; absent joints
    /// are skipped), as [`Self::command`] does; `false` where the neck is
    /// not driven.
    pub fn command_neck(&mut self, velocities_deg_s: [f64; NECK_JOINTS]) -> bool {
        self.drives_neck() && self.command_axes(|l| l.neck, velocities_deg_s, "neck")
    }

    fn command_axes(
        &mut self,
        axes: fn(&Link) -> [Option<usize>; 3],
        velocities_deg_s: [f64; 3],
        what: &str,
    ) -> bool {
        if self.cfg.observe_only || !self.check_fresh() {
            return false;
        }
        let Some(link) = self.client.as_mut() else {
            return false;
        };
        // Not before this connection's first reading: the caller's
        // saturation was computed from angles the robot has not confirmed.
        if link.cb.poll_encoders().is_none() {
            return false;
        }
        let mut joints = Vec::with_capacity(3);
        let mut vels = Vec::with_capacity(3);
        for (k, j) in axes(link).iter().enumerate() {
            if let Some(j) = j {
                joints.push(*j);
                vels.push(velocities_deg_s[k]);
            }
        }
        if joints.is_empty() {
            return true;
        }
        match link.cb.velocity_move(&joints, &vels) {
            Ok(()) => true,
            Err(e) => {
                self.mark_down(format!("sending {what} velocities: {}", error_chain(&e)));
                false
            }
        }
    }

    /// The modes to put back at exit: those `found`, or, where a run before
    /// this one was killed while it drove the eyes (its record is there and
    /// the axes are still in velocity mode), those it had found. Recorded
    /// until they are put back.
    fn modes_to_put_back(&self, found: &[(usize, u32)]) -> Vec<(usize, u32)> {
        let Some(path) = &self.cfg.modes_file else {
            return found.to_vec();
        };
        let remote = &self.cfg.remote;
        let name_server = format!("{}:{}", self.ns.host, self.ns.port);
        let all_velocity = found.iter().all(|&(_, m)| m == VOCAB_CM_VELOCITY);
        if let Some(left) = crate::modes_record::read(path, remote, &name_server) {
            let same_axes = left.iter().map(|m| m.0).eq(found.iter().map(|m| m.0));
            if all_velocity && same_axes {
                let names: Vec<String> = left.iter().map(|&(_, m)| vocab_to_string(m)).collect();
                log::warn!(
                    "{remote}: a gazexr run before this one did not put the eye axes' modes \
                     back ({}); the modes it found, [{}], go back at exit",
                    path.display(),
                    names.join(" ")
                );
                return left;
            }
        }
        if let Err(e) = crate::modes_record::write(path, remote, &name_server, found) {
            log::warn!(
                "{remote}: cannot keep the eye axes' modes in {} ({e}): after a kill, the \
                 next run cannot put them back",
                path.display()
            );
        }
        found.to_vec()
    }

    /// Zero the eye (and neck) velocities and put back the control modes
    /// found at the first connection.
    pub fn shutdown(&mut self) -> Result<()> {
        if self.cfg.observe_only {
            self.client = None;
            return Ok(());
        }
        if self.client.is_none() && !self.saved_modes.is_empty() {
            // Down at the end with modes to put back (after a shutdown or a
            // release there are none): one more try, back-off or not.
            self.next_try = Instant::now();
            if !self.ensure_up() {
                return Err(YarpError::Remote(format!(
                    "{} is unreachable at exit ({}): its eye joints may be left in \
                     velocity mode",
                    self.cfg.remote, self.last_reason
                )));
            }
        }
        self.home_and_say("at exit");
        let Some(link) = self.client.as_mut() else {
            return Ok(());
        };
        let axes = link.axes();
        let mut first_err = link.cb.velocity_move(&axes, &vec![0.0; axes.len()]).err();
        for &(j, mode) in &self.saved_modes {
            if let Err(e) = link.cb.set_control_mode(j, mode) {
                first_err.get_or_insert(e);
            }
        }
        self.client = None;
        match first_err {
            Some(e) => Err(e),
            None => {
                // Done: a second shutdown (on drop) has nothing to put back.
                self.saved_modes.clear();
                if let Some(path) = &self.cfg.modes_file {
                    crate::modes_record::remove(path);
                }
                Ok(())
            }
        }
    }

    /// Zero the eye velocities and let go of the link without putting the
    /// control modes back: for handing the eyes over to another controller
    /// that uses them as they are now.
    pub fn release(&mut self) -> Result<()> {
        // The record stays: the controller taking over finds the axes in
        // velocity mode and the modes from before in it.
        self.saved_modes.clear();
        let Some(link) = self.client.as_mut() else {
            return Ok(());
        };
        let axes = link.axes();
        let result = if self.cfg.observe_only {
            Ok(())
        } else {
            link.cb.velocity_move(&axes, &vec![0.0; axes.len()])
        };
        self.client = None;
        result
    }

    /// Whether the eyes can be homed: homing configured, and this link commands.
    pub fn can_home(&self) -> bool {
        self.cfg.home.is_some() && !self.cfg.observe_only
    }

    /// How long homing may take (its timeout; zero without homing).
    pub fn homing_time(&self) -> Duration {
        match self.cfg.home {
            Some(h) if self.can_home() => h.timeout,
            _ => Duration::ZERO,
        }
    }

    /// Homes the eyes where homing is configured, saying how it went; a
    /// failure is logged, and the link goes on (velocity mode, still).
    pub fn home_and_say(&mut self, when: &str) {
        if !self.can_home() {
            return;
        }
        let remote = self.cfg.remote.clone();
        match self.home() {
            Ok(Some(HomeOutcome::Arrived { took })) => {
                log::info!("{remote}: eyes home {when} after {} ms", took.as_millis())
            }
            Ok(Some(HomeOutcome::NotThere { off_deg })) => log::warn!(
                "{remote}: the eyes did not get home {when} within the timeout \
                 ({off_deg:.2}° off); left where they are"
            ),
            Ok(None) => {}
            Err(e) => log::warn!(
                "{remote}: homing the eyes {when} failed: {}",
                error_chain(&e)
            ),
        }
    }

    /// The eyes to `cfg.home` in position mode at its reference speed,
    /// waiting for the encoders up to its timeout, then velocity mode again,
    /// still, wherever they got to. `None` without homing or a link.
    pub fn home(&mut self) -> Result<Option<HomeOutcome>> {
        let Some(h) = self.cfg.home else {
            return Ok(None);
        };
        let Some(link) = self.client.as_mut() else {
            return Ok(None);
        };
        let eyes: Vec<(usize, f64)> = link
            .joints
            .iter()
            .zip(h.target_deg)
            .filter_map(|(j, t)| j.map(|j| (j, t)))
            .collect();
        // Every axis still first: no command rounds run while homing waits,
        // so a neck (or eye) velocity left standing would run on.
        let axes = link.axes();
        link.cb.velocity_move(&axes, &vec![0.0; axes.len()])?;
        let result = home_link(link, &eyes, &h);
        // Velocity mode and still again, whatever happened.
        let mut back = Ok(());
        for &(j, _) in &eyes {
            if let Err(e) = link.cb.set_control_mode(j, VOCAB_CM_VELOCITY) {
                back = Err(e);
            }
        }
        let still = link.cb.velocity_move(&axes, &vec![0.0; axes.len()]);
        let outcome = result?;
        back?;
        still?;
        Ok(Some(outcome))
    }

    /// Direct access to the controlboard while the link is up.
    pub fn client(&mut self) -> Option<&mut ControlBoardClient> {
        self.client.as_mut().map(|l| &mut l.cb)
    }
}

#[cfg(test)]
mod tests {

    fn state_from(peer: &str, connected: Instant) -> crate::port::Received {
        crate::port::Received {
            from: "/icub/head/state:o".into(),
            envelope: None,
            payload: Vec::new(),
            received: connected,
            connection: 1,
            peer_ip: Some(peer.parse().unwrap()),
            connected,
        }
    }

    #[test]
    fn state_is_the_heads_only_by_a_connection_since_asked_from_its_host() {
        let asked = Instant::now();
        let later = asked + Duration::from_millis(5);
        let head = HeadHost::new("127.0.0.1".parse().unwrap());
        assert!(heads_own_connection(&state_from("127.0.0.1", later), &head, asked).is_ok());
        // Any loopback address is this machine, as the head's is.
        assert!(heads_own_connection(&state_from("127.0.0.2", later), &head, asked).is_ok());
        // The head on another host: a connection from here, or from a third
        // host, is not its own, whatever name it gives.
        let far = HeadHost::new("192.0.2.7".parse().unwrap());
        let why = heads_own_connection(&state_from("127.0.0.1", later), &far, asked).unwrap_err();
        assert!(
            why.contains("127.0.0.1") && why.contains("registered at 192.0.2.7"),
            "{why}"
        );
        assert!(heads_own_connection(&state_from("192.0.2.8", later), &far, asked).is_err());
        assert!(heads_own_connection(&state_from("192.0.2.7", later), &far, asked).is_ok());
        // Connected before gazexr asked: not the connection the head opened.
        let early = asked - Duration::from_millis(5);
        let why = heads_own_connection(&state_from("127.0.0.1", early), &head, asked).unwrap_err();
        assert!(why.contains("before gazexr asked"), "{why}");
    }

    use super::*;
    use crate::Limits;

    #[test]
    fn velocity_group_has_remote_controlboards_layout() {
        let b = encode_velocity_group(&[3, 4], &[1.5, -2.0]);
        let (items, used) = bottle::decode(&b, &Limits::default()).unwrap();
        assert_eq!(used, b.len());
        assert_eq!(
            items,
            vec![
                Value::List(vec![
                    Value::Vocab(VOCAB_VELOCITY_MOVE_GROUP),
                    Value::Int32(2),
                    Value::List(vec![Value::Int32(3), Value::Int32(4)]),
                ]),
                Value::List(vec![Value::Float64(1.5), Value::Float64(-2.0)]),
            ]
        );
    }

    #[test]
    fn state_vectors_decode_and_bad_ones_do_not() {
        let mut b = (bottle::TAG_LIST | bottle::TAG_FLOAT64)
            .to_le_bytes()
            .to_vec();
        b.extend_from_slice(&2i32.to_le_bytes());
        b.extend_from_slice(&1.25f64.to_le_bytes());
        b.extend_from_slice(&(-3.0f64).to_le_bytes());
        assert_eq!(
            decode_state(&b, &Limits::default()).unwrap(),
            vec![1.25, -3.0]
        );
        let strings = bottle::encode(&[Value::str("x")]);
        assert!(decode_state(&strings, &Limits::default()).is_err());
        assert!(decode_state(&b[..b.len() - 1], &Limits::default()).is_err());
    }

    #[test]
    fn failure_vocab_anywhere_means_failure() {
        assert!(reply_failed(&[
            Value::Vocab(VOCAB_IS),
            Value::Vocab(VOCAB_FAILED)
        ]));
        assert!(reply_failed(&[]));
        assert!(!reply_failed(&[
            Value::Vocab(VOCAB_IS),
            Value::Int32(6),
            Value::Vocab(VOCAB_OK)
        ]));
    }
}
