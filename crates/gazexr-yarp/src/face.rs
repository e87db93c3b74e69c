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
    /// `wait` for it to get there, and puts back the mode found.
    pub fn open_and_release(&mut self, open_deg: f64, wait: Duration) -> Result<()> {
        if self.velocity {
            let _ = self.client.velocity_move(&[self.axis], &[0.0]);
        }
        self.client.set_control_mode(self.axis, VOCAB_CM_POSITION)?;
        self.client.set_ref_speed(self.axis, self.ref_speed_deg_s)?;
        self.client.position_move(self.axis, open_deg)?;
        let until = Instant::now() + wait;
        while Instant::now() < until {
            if self
                .encoder()
                .is_some_and(|(deg, _)| (deg - open_deg).abs() < 1.0)
            {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        if self.found_mode != VOCAB_CM_POSITION {
            self.client.set_control_mode(self.axis, self.found_mode)?;
        }
        Ok(())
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
