//! The robot's eyelid over YARP (DESIGN §9): the eyelid axis of a face
//! controlboard (iCub's `/icub/face`, as `remote_controlboard` reaches it),
//! in velocity or position mode, and a servo face's string port
//! (`/icub/face/raw/in`, one-string Bottles `S<value>`).

use std::net::IpAddr;
use std::time::{Duration, Instant};

use super::bottle::{self, vocab_to_string, Value};
use super::controlboard::{
    ControlBoardClient, ControlBoardConfig, VOCAB_CM_POSITION, VOCAB_CM_VELOCITY,
};
use super::name::NameServer;
use super::port::open_streaming;
use super::wire::Connection;
use super::{Result, YarpError};

/// Where the face board is and how its eyelid is driven.
#[derive(Debug, Clone)]
pub struct EyelidBoardConfig {
    /// The board's prefix, e.g. `/icub/face`.
    pub remote: String,
    /// Our ports' prefix, e.g. `/gazexr/face`.
    pub local: String,
    /// The eyelid axis: its name, or its index.
    pub axis: String,
    /// Velocity mode (else position mode).
    pub velocity: bool,
    /// Position mode's reference speed, and the speed of the opening at the end.
    pub ref_speed_deg_s: f64,
    pub listen_host: IpAddr,
    pub timeout: Duration,
}

/// The face board's eyelid axis, in the mode asked; its mode found is put
/// back by [`EyelidBoard::open_and_release`].
pub struct EyelidBoard {
    client: ControlBoardClient,
    axis: usize,
    found_mode: u32,
    velocity: bool,
    ref_speed_deg_s: f64,
    /// The last position asked in position mode.
    asked_deg: Option<f64>,
}

/// A position reference that moved less than this is not sent again.
const POSITION_STEP_DEG: f64 = 0.25;

impl EyelidBoard {
    /// Connects, finds the axis, and switches it to the mode asked: an
    /// error that says which of these failed (a missing board, no such
    /// axis, a board that refuses the mode).
    pub fn connect(ns: &NameServer, cfg: &EyelidBoardConfig) -> Result<Self> {
        let board = ControlBoardConfig {
            remote: cfg.remote.clone(),
            local: cfg.local.clone(),
            listen_host: cfg.listen_host,
            timeout: cfg.timeout,
            ..ControlBoardConfig::default()
        };
        let mut client = ControlBoardClient::connect(ns, &board)?;
        let axes = client.axis_names().len();
        let axis = match cfg.axis.trim().parse::<usize>() {
            Ok(j) if j < axes => j,
            Ok(j) => {
                return Err(YarpError::Remote(format!(
                    "{} has {axes} axes, no axis {j} for the eyelid",
                    cfg.remote
                )))
            }
            Err(_) => client.find_axis(&cfg.axis)?.ok_or_else(|| {
                YarpError::Remote(format!(
                    "{} has no axis named {:?} (its axes: {:?})",
                    cfg.remote,
                    cfg.axis,
                    client.axis_names()
                ))
            })?,
        };
        let found_mode = client.control_mode(axis)?;
        let mode = if cfg.velocity {
            VOCAB_CM_VELOCITY
        } else {
            VOCAB_CM_POSITION
        };
        client.set_control_mode(axis, mode).map_err(|e| {
            YarpError::Remote(format!(
                "{} refuses [{}] mode on the eyelid axis {axis}: {e}",
                cfg.remote,
                vocab_to_string(mode)
            ))
        })?;
        if !cfg.velocity {
            client.set_ref_speed(axis, cfg.ref_speed_deg_s)?;
        }
        Ok(Self {
            client,
            axis,
            found_mode,
            velocity: cfg.velocity,
            ref_speed_deg_s: cfg.ref_speed_deg_s,
            asked_deg: None,
        })
    }

    pub fn axis(&self) -> usize {
        self.axis
    }

    /// The axis's control mode when this connection found it.
    pub fn found_mode(&self) -> u32 {
        self.found_mode
    }

    /// The eyelid axis's limits, where the board reports them.
    pub fn limits(&mut self) -> Result<Option<(f64, f64)>> {
        self.client.joint_limits(self.axis)
    }

    /// The eyelid's newest encoder reading and when it arrived.
    pub fn encoder(&mut self) -> Option<(f64, Instant)> {
        let (encoders, at) = self.client.poll_encoders()?;
        Some((*encoders.positions_deg.get(self.axis)?, at))
    }

    /// In velocity mode, streams `velocity_deg_s`.
    pub fn command_velocity(&mut self, velocity_deg_s: f64) -> Result<()> {
        if !self.velocity || !velocity_deg_s.is_finite() {
            return Ok(());
        }
        self.client.velocity_move(&[self.axis], &[velocity_deg_s])
    }

    /// In position mode, moves to `reference_deg` where it changed by more
    /// than a quarter degree since the last move.
    pub fn command_position(&mut self, reference_deg: f64) -> Result<()> {
        if self.velocity || !reference_deg.is_finite() {
            return Ok(());
        }
        if self
            .asked_deg
            .is_some_and(|a| (a - reference_deg).abs() < POSITION_STEP_DEG)
        {
            return Ok(());
        }
        self.client.position_move(self.axis, reference_deg)?;
        self.asked_deg = Some(reference_deg);
        Ok(())
    }

    /// Opens the eyelid (a position move to `open_deg`), waits up to
    /// `wait` for a fresh reading there, and puts back `mode` (the one
    /// found before gazexr drove it), whatever the move did.
    pub fn open_and_release(&mut self, open_deg: f64, wait: Duration, mode: u32) -> Result<()> {
        if self.velocity {
            let _ = self.client.velocity_move(&[self.axis], &[0.0]);
        }
        let moved = self
            .client
            .set_control_mode(self.axis, VOCAB_CM_POSITION)
            .and_then(|()| self.client.set_ref_speed(self.axis, self.ref_speed_deg_s))
            .and_then(|()| self.client.position_move(self.axis, open_deg));
        if moved.is_ok() {
            let asked = Instant::now();
            let until = asked + wait;
            while Instant::now() < until {
                if self
                    .encoder()
                    .is_some_and(|(deg, at)| at > asked && (deg - open_deg).abs() < 1.0)
                {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        let restored = if mode != VOCAB_CM_POSITION {
            self.client.set_control_mode(self.axis, mode)
        } else {
            Ok(())
        };
        moved.and(restored)
    }
}

/// A servo face's eyelid port: one-string Bottles, sent on change.
pub struct RawEyelids {
    conn: Connection,
    last: Option<String>,
}

impl RawEyelids {
    /// Connects to `port` as `from`.
    pub fn connect(ns: &NameServer, port: &str, from: &str, timeout: Duration) -> Result<Self> {
        Ok(Self {
            conn: open_streaming(ns, port, from, timeout)?,
            last: None,
        })
    }

    /// Sends `command` (e.g. `S48`) unless it is the one sent last.
    pub fn send(&mut self, command: &str) -> Result<()> {
        if self.last.as_deref() == Some(command) {
            return Ok(());
        }
        let payload = bottle::encode(&[Value::str(command)]);
        self.conn.send_data(None, &payload)?;
        self.last = Some(command.to_owned());
        Ok(())
    }
}

/// A servo face's eyelid command for `value`: the one string `S<value>`.
pub fn raw_eyelid(value: i32) -> String {
    format!("S{value}")
}

/// The iCub emotion interface's call: `[set] [part] [code]` (vocabs, as
/// its RPC port reads them), e.g. `mou`, `hap`.
pub fn icub_emotion(part: &str, code: &str) -> Vec<Value> {
    vec![Value::vocab("set"), Value::vocab(part), Value::vocab(code)]
}

/// ergoCub's emotions call (its thrift service): `setEmotion <name>`.
pub fn ergocub_emotion(name: &str) -> Vec<Value> {
    vec![Value::str("setEmotion"), Value::str(name)]
}

/// Whether a reply says yes: `[ok]`, `ok`, `true` or 1 first.
pub fn reply_ok(reply: &[Value]) -> bool {
    match reply.first() {
        Some(Value::Vocab(v)) => *v == super::bottle::vocab("ok"),
        Some(v) => matches!(v.as_str(), Some("ok" | "true")) || v.as_i64() == Some(1),
        None => false,
    }
}

/// An RPC port called now and then that may go away: connected on
/// demand, its leaving noticed without a call (a closed peer reads as
/// the end of the stream), each call with its own deadline.
pub struct RpcPeer {
    ns: NameServer,
    port: String,
    from: String,
    timeout: Duration,
    conn: Option<(Connection, std::net::TcpStream)>,
}

impl RpcPeer {
    pub fn new(ns: NameServer, port: &str, from: &str, timeout: Duration) -> Self {
        Self {
            ns,
            port: port.to_owned(),
            from: from.to_owned(),
            timeout,
            conn: None,
        }
    }

    pub fn port(&self) -> &str {
        &self.port
    }

    /// Connects where not connected; whether a connection was made now.
    pub fn connect(&mut self) -> Result<bool> {
        if self.conn.is_some() {
            return Ok(false);
        }
        let c = super::port::open_connection(&self.ns, &self.port, &self.from, self.timeout)?;
        let watch = c.try_clone_stream()?;
        self.conn = Some((c, watch));
        Ok(true)
    }

    pub fn disconnect(&mut self) {
        self.conn = None;
    }

    /// Whether the peer closed the connection (a non-blocking peek reads
    /// its end; nothing is consumed).
    pub fn peer_gone(&mut self) -> bool {
        let Some((_, watch)) = &self.conn else {
            return false;
        };
        let mut byte = [0u8; 1];
        let _ = watch.set_nonblocking(true);
        let gone = matches!(watch.peek(&mut byte), Ok(0));
        let _ = watch.set_nonblocking(false);
        gone
    }

    /// One call whose reply must say yes ([`reply_ok`]); another reply is
    /// an error quoting it (at most 80 characters).
    pub fn call_checked(&mut self, command: &[Value]) -> Result<()> {
        let Some((c, _)) = self.conn.as_mut() else {
            return Err(YarpError::Remote(format!("{}: not connected", self.port)));
        };
        let reply = c.call_or_ack(command, self.timeout)?.ok_or_else(|| {
            YarpError::Remote(format!(
                "{} took the call as plain data and answered nothing",
                self.port
            ))
        })?;
        if reply_ok(&reply) {
            return Ok(());
        }
        let mut text = bottle::to_text(&reply);
        if text.len() > 80 {
            let cut = (0..=80)
                .rev()
                .find(|&i| text.is_char_boundary(i))
                .unwrap_or(0);
            text.truncate(cut);
            text.push('…');
        }
        Err(YarpError::Remote(format!(
            "{} answered {text} to {}",
            self.port,
            bottle::to_text(command)
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_face_commands_are_the_devices_own() {
        assert_eq!(raw_eyelid(48), "S48");
        assert_eq!(
            bottle::to_text(&icub_emotion("mou", "hap")),
            "[set] [mou] [hap]"
        );
        assert_eq!(
            bottle::to_text(&ergocub_emotion("happy")),
            r#""setEmotion" "happy""#
        );
        assert!(reply_ok(&[Value::vocab("ok")]));
        assert!(reply_ok(&[Value::str("true")]));
        assert!(reply_ok(&[Value::Int32(1)]));
        assert!(!reply_ok(&[Value::vocab("fail")]));
        assert!(!reply_ok(&[]));
    }
}
