//! The robot's face following the operator's (DESIGN §9), so far its
//! eyelid: each control tick the operator's openness goes through the
//! eyelid's law ([`gazexr_core::face::eyelid`]) in the session, and the
//! closedness it asks is handed to a thread of its own that drives the
//! face board or the servo face's port, so a slow or missing face never
//! holds up a tick. At the end the eyelid is opened.

use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use gazexr_core::face::eyelid::{closedness, raw_command, Eyelid, EyelidRange};
use gazexr_core::FaceSample;
use gazexr_sync::{error_chain, Latest};
use gazexr_yarp::face::{EyelidBoard, EyelidBoardConfig, RawEyelids};
use gazexr_yarp::name::NameServer;
use serde::{Deserialize, Serialize};

use crate::config::{Config, EyelidMode, EyelidsKind, FaceConfig};

/// What a tick's trace line says of the face.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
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
}

/// The eyelid as the session drives it: the law here, the I/O on a thread.
pub struct FaceDriver {
    eyelid: Eyelid,
    out: Arc<Latest<f64>>,
    shared: Arc<Mutex<Shared>>,
    thread: Option<JoinHandle<()>>,
}

/// What the face thread reports back.
#[derive(Debug, Clone, Copy, Default)]
struct Shared {
    range: Option<EyelidRange>,
    encoder_deg: Option<f64>,
}

/// How long the end waits for the eyelid to open.
const OPEN_WAIT: Duration = Duration::from_secs(1);
/// The face thread's longest wait for a closedness: with none, the last
/// one is sent again (a board's velocity watchdog stops a silent axis).
const RESEND_AFTER: Duration = Duration::from_millis(40);
/// How long the face thread waits before trying a missing face again.
const RETRY_AFTER: Duration = Duration::from_secs(2);

impl FaceDriver {
    /// The eyelid of `config.face` on the YARP network at `ns`, named under
    /// `local` (e.g. `/gazexr/robot`); `None` where `face.eyelids` is `none`.
    pub fn open(config: &Config, ns: &NameServer, local: &str) -> Option<FaceDriver> {
        let face = config.face.clone();
        let end: Box<dyn EyelidEnd> = match face.eyelids {
            EyelidsKind::None => return None,
            EyelidsKind::Board => Box::new(BoardEnd::new(&face, ns.clone(), local)),
            EyelidsKind::Raw => Box::new(RawEnd::new(&face, ns.clone(), local)),
        };
        let out = Latest::shared(1);
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (thread_out, thread_shared) = (out.clone(), shared.clone());
        let thread = std::thread::Builder::new()
            .name("face".into())
            .spawn(move || run(end, &thread_out, &thread_shared))
            .map_err(|e| log::error!("face: cannot start its thread ({e}); the eyelid stays"))
            .ok();
        Some(FaceDriver {
            eyelid: Eyelid::new(face.eyelid_params()),
            out,
            shared,
            thread,
        })
    }

    /// One tick at `t_s` with the operator's face `sample`: what the trace
    /// records of it.
    pub fn tick(&mut self, t_s: f64, sample: Option<FaceSample>) -> FaceRecord {
        let operator = sample.filter(|s| s.valid).and_then(|s| {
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
        }
    }

    /// Opens the eyelid and ends the thread.
    pub fn finish(mut self) {
        self.out.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FaceDriver {
    fn drop(&mut self) {
        self.out.close();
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
    let mut failing: Option<String> = None;
    let mut retry_at = Instant::now();
    while !out.is_closed() {
        if let Some(c) = out.drain_wait(RESEND_AFTER).pop() {
            closed = c;
        }
        if Instant::now() < retry_at {
            continue;
        }
        match end.drive(closed, shared) {
            Ok(()) => {
                if failing.take().is_some() {
                    log::info!("face: {} driven again", end.name());
                }
            }
            Err(why) => {
                if failing.as_deref() != Some(why.as_str()) {
                    log::error!(
                        "face: {}: {why}; the eyelid is not driven (the eyes go on); \
                         trying again every {} s",
                        end.name(),
                        RETRY_AFTER.as_secs()
                    );
                }
                failing = Some(why);
                retry_at = Instant::now() + RETRY_AFTER;
            }
        }
    }
    end.finish();
}

/// A face board's eyelid axis, connected on first use.
struct BoardEnd {
    face: FaceConfig,
    ns: NameServer,
    cfg: EyelidBoardConfig,
    board: Option<(EyelidBoard, EyelidRange)>,
}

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
        }
    }

    fn connect(&mut self) -> Result<(), String> {
        if self.board.is_some() {
            return Ok(());
        }
        let mut board = EyelidBoard::connect(&self.ns, &self.cfg).map_err(|e| error_chain(&e))?;
        let limits = board.limits().map_err(|e| error_chain(&e))?;
        let range = self.face.eyelid_range(limits);
        log::info!(
            "face: {} axis {} drives the eyelid in {} mode, open {} to closed {:.1} ({} × {})",
            self.cfg.remote,
            board.axis(),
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
        self.board = Some((board, range));
        Ok(())
    }
}

impl EyelidEnd for BoardEnd {
    fn drive(&mut self, closed: f64, shared: &Mutex<Shared>) -> Result<(), String> {
        self.connect()?;
        let Some((board, range)) = self.board.as_mut() else {
            return Ok(());
        };
        let reference = range.reference(closed);
        let encoder = board.encoder().map(|(deg, _)| deg);
        if let Ok(mut s) = shared.lock() {
            s.range = Some(*range);
            s.encoder_deg = encoder;
        }
        let sent = if self.cfg.velocity {
            // No reading yet: nothing to close the loop on.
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

    fn finish(&mut self) {
        if let Some((board, range)) = self.board.as_mut() {
            match board.open_and_release(range.open, OPEN_WAIT) {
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
        let command = raw_command(closed, self.face.raw_open, self.face.raw_close);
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
