//! A joypad server as YARP 3.5's `JoypadControlServer` shows itself to a
//! stock `JoypadControlClient` (DESIGN §10): under a prefix `N`, the RPC
//! port `N/rpc:i` answering the `IJoypadController` calls, and the stream
//! ports `N/buttons:o`, `N/axis:o`, `N/stick:o`, written at a fixed rate
//! from the latest [`JoypadState`] the app sets.
//!
//! The calls (all words vocabs):
//! - `[ijpc] [get] KIND [cnt]` with KIND one of `butn axis stck trbl tuch
//!   hat`: `[ok] COUNT` (an int32).
//! - `[ijpc] [get] [sdof] [cnt] STICK`: `[ok] DOF`.
//! - `[ijpc] [get] [butn|axis] [val] I`: `[ok] VALUE` (a float64).
//! - `[ijpc] [get] [stck] [val] [cart|polr] STICK`: `[ok] V...`; polar
//!   is `(r, atan2(y, x))` of a 2-DoF stick, as the OpenXR headset device
//!   gives it (the joypad this server stands in for).
//! - `[ijpc] [get] [sdof] [val] STICK`: `[ok] DOF` (the stock server reads
//!   STICK one word later than its client sends it; both places are taken).
//!
//! Anything else, or an index out of range, gets `[fail]` (the stock
//! server sends an empty Bottle there; its client reads both as failure).
//!
//! The client opens `LOCAL/buttons:i` and friends for each kind whose count
//! is not zero and asks `Network::connect(N/buttons:o, LOCAL/buttons:i,
//! "udp")`: the output ports serve YARP's `udp` carrier
//! ([`crate::output`]), and `tcp` for anyone who asks for it.
//!
//! On the stream ports each message is a `yarp::sig::Vector`: the tag of
//! a Bottle list of float64 (`256 | 10`), the count, then the values
//! (little-endian), as a Bottle reader reads a homogeneous list. The
//! client reads a port's vector whole, so each holds every value of its
//! kind: all buttons, all axes, the sticks' DoFs one stick after another.

use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::bottle::{vocab, Value};
use super::name::NameServer;
use super::output::{Carrier, OutputPort};
use super::port::{InputPort, RpcHandler};
use super::{Limits, YarpError};

/// The prefix the walking-teleoperation apps connect to.
pub const DEFAULT_PREFIX: &str = "/joypadDevice/Oculus";
/// `JoypadControlServer`'s own period.
pub const DEFAULT_PERIOD: Duration = Duration::from_millis(10);

const VOCAB_IJOYPADCTRL: u32 = vocab("ijpc");
const VOCAB_GET: u32 = vocab("get");
const VOCAB_COUNT: u32 = vocab("cnt");
const VOCAB_VALUE: u32 = vocab("val");
const VOCAB_OK: u32 = vocab("ok");
const VOCAB_FAILED: u32 = vocab("fail");
const VOCAB_BUTTON: u32 = vocab("butn");
const VOCAB_AXIS: u32 = vocab("axis");
const VOCAB_STICK: u32 = vocab("stck");
const VOCAB_STICKDOF: u32 = vocab("sdof");
const VOCAB_TRACKBALL: u32 = vocab("trbl");
const VOCAB_TOUCH: u32 = vocab("tuch");
const VOCAB_HAT: u32 = vocab("hat");
const VOCAB_CARTESIAN: u32 = vocab("cart");
const VOCAB_POLAR: u32 = vocab("polr");

/// The `yarp::sig::Vector` tag: a Bottle list (256) of float64 (2 + 8).
const VECTOR_OF_FLOAT64_TAG: i32 = 256 | 10;

/// Most inputs of one kind (a headset, two hands and every Vive tracker
/// role together have far fewer): bounds what a layout makes us send.
pub const MAX_INPUTS: usize = 1024;

/// Errors of the joypad server.
#[derive(Debug, thiserror::Error)]
pub enum JoypadError {
    /// A state whose shape is not the layout's.
    #[error("joypad state has {got} {what} where the layout has {expected}")]
    Shape {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A layout with more inputs than [`MAX_INPUTS`], or a 0-DoF stick.
    #[error("joypad layout: {0}")]
    Layout(String),
    #[error(transparent)]
    Yarp(#[from] YarpError),
}

/// How many inputs of each kind the joypad has, fixed at creation.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct JoypadLayout {
    pub buttons: usize,
    pub axes: usize,
    /// Each stick's degrees of freedom (2 for a thumbstick).
    pub stick_dofs: Vec<usize>,
}

impl JoypadLayout {
    fn check(&self) -> Result<(), JoypadError> {
        let dofs: usize = self.stick_dofs.iter().sum();
        if self.buttons > MAX_INPUTS || self.axes > MAX_INPUTS || dofs > MAX_INPUTS {
            return Err(JoypadError::Layout(format!(
                "more than {MAX_INPUTS} inputs of one kind"
            )));
        }
        if self.stick_dofs.contains(&0) {
            return Err(JoypadError::Layout("a stick with no DoF".into()));
        }
        Ok(())
    }

    /// A state of this shape at rest (everything zero).
    pub fn rest(&self) -> JoypadState {
        JoypadState {
            buttons: vec![0.0; self.buttons],
            axes: vec![0.0; self.axes],
            sticks: self.stick_dofs.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// Whether `state` has this shape, or which part does not.
    pub fn fits(&self, state: &JoypadState) -> Result<(), JoypadError> {
        let shape = |what, expected, got| {
            if expected == got {
                Ok(())
            } else {
                Err(JoypadError::Shape {
                    what,
                    expected,
                    got,
                })
            }
        };
        shape("buttons", self.buttons, state.buttons.len())?;
        shape("axes", self.axes, state.axes.len())?;
        shape("sticks", self.stick_dofs.len(), state.sticks.len())?;
        for (&dofs, stick) in self.stick_dofs.iter().zip(&state.sticks) {
            shape("stick DoFs", dofs, stick.len())?;
        }
        Ok(())
    }
}

/// The joypad's inputs now: buttons 0 or 1, axes in [-1, 1] (triggers in
/// [0, 1]), each stick's DoFs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JoypadState {
    pub buttons: Vec<f64>,
    pub axes: Vec<f64>,
    pub sticks: Vec<Vec<f64>>,
}

/// Where and how the server runs.
#[derive(Debug, Clone)]
pub struct JoypadServerConfig {
    /// The ports' prefix, `N` (default [`DEFAULT_PREFIX`]).
    pub prefix: String,
    pub listen_host: IpAddr,
    /// How often the stream ports are written.
    pub period: Duration,
}

impl Default for JoypadServerConfig {
    fn default() -> Self {
        Self {
            prefix: DEFAULT_PREFIX.to_owned(),
            listen_host: IpAddr::from([127, 0, 0, 1]),
            period: DEFAULT_PERIOD,
        }
    }
}

/// The running server: its ports stay open until it drops.
pub struct JoypadServer {
    layout: JoypadLayout,
    streams: Arc<Streams>,
    state: Arc<Mutex<JoypadState>>,
    stop: Arc<AtomicBool>,
    writer: Option<JoinHandle<()>>,
    _rpc: InputPort,
}

/// The stream ports, one per kind the layout has.
struct Streams {
    buttons: Option<OutputPort>,
    axes: Option<OutputPort>,
    sticks: Option<OutputPort>,
}

impl JoypadServer {
    /// Opens `N/rpc:i` and the stream ports of the kinds the layout has
    /// (as the stock server opens only those whose count is not zero), and
    /// starts writing the rest state at the configured rate.
    pub fn open(
        ns: &NameServer,
        cfg: &JoypadServerConfig,
        layout: JoypadLayout,
    ) -> Result<JoypadServer, JoypadError> {
        layout.check()?;
        let state = Arc::new(Mutex::new(layout.rest()));
        let limits = Limits::default();
        let open_stream = |kind: &str, count: usize| -> Result<Option<OutputPort>, YarpError> {
            if count == 0 {
                return Ok(None);
            }
            let name = format!("{}/{kind}:o", cfg.prefix);
            OutputPort::open(ns, &name, cfg.listen_host, limits).map(Some)
        };
        let streams = Arc::new(Streams {
            buttons: open_stream("buttons", layout.buttons)?,
            axes: open_stream("axis", layout.axes)?,
            sticks: open_stream("stick", layout.stick_dofs.len())?,
        });
        let (rpc_layout, rpc_state) = (layout.clone(), state.clone());
        let handler: RpcHandler = Arc::new(move |cmd: &[Value]| {
            let state = rpc_state.lock().unwrap_or_else(|p| p.into_inner()).clone();
            respond(&rpc_layout, &state, cmd)
        });
        // RPC callers send small Bottles.
        let rpc_limits = Limits {
            max_message_bytes: 64 << 10,
            max_queued_bytes: 64 << 10,
            ..limits
        };
        let rpc = InputPort::open_rpc(
            ns,
            &format!("{}/rpc:i", cfg.prefix),
            cfg.listen_host,
            rpc_limits,
            handler,
        )?;
        let stop = Arc::new(AtomicBool::new(false));
        let (thread_state, thread_stop, period) = (state.clone(), stop.clone(), cfg.period);
        let thread_streams = streams.clone();
        let writer = std::thread::Builder::new()
            .name(format!("yarp-joypad {}", cfg.prefix))
            .spawn(move || write_loop(&thread_streams, &thread_state, &thread_stop, period))
            .map_err(|e| YarpError::io(&cfg.prefix, e))?;
        Ok(JoypadServer {
            layout,
            streams,
            state,
            stop,
            writer: Some(writer),
            _rpc: rpc,
        })
    }

    pub fn layout(&self) -> &JoypadLayout {
        &self.layout
    }

    /// Who each stream port sends to now: (stream port, target, carrier).
    pub fn stream_targets(&self) -> Vec<(String, String, Carrier)> {
        [
            &self.streams.buttons,
            &self.streams.axes,
            &self.streams.sticks,
        ]
        .into_iter()
        .flatten()
        .flat_map(|p| {
            p.targets()
                .into_iter()
                .map(|(target, carrier)| (p.name().to_owned(), target, carrier))
        })
        .collect()
    }

    /// The state the next write sends and the RPC port answers with; one
    /// of another shape than the layout is refused.
    pub fn set_state(&self, state: JoypadState) -> Result<(), JoypadError> {
        self.layout.fits(&state)?;
        *self.state.lock().unwrap_or_else(|p| p.into_inner()) = state;
        Ok(())
    }
}

impl Drop for JoypadServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.writer.take() {
            let _ = t.join();
        }
    }
}

/// Writes every stream at `period` until `stop` (the ports close with the
/// server).
fn write_loop(streams: &Streams, state: &Mutex<JoypadState>, stop: &AtomicBool, period: Duration) {
    let mut next = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        let now_state = state.lock().unwrap_or_else(|p| p.into_inner()).clone();
        if let Some(p) = &streams.buttons {
            p.write(&vector_bytes(&now_state.buttons));
        }
        if let Some(p) = &streams.axes {
            p.write(&vector_bytes(&now_state.axes));
        }
        if let Some(p) = &streams.sticks {
            let dofs: Vec<f64> = now_state.sticks.concat();
            p.write(&vector_bytes(&dofs));
        }
        // A fixed rate, not a fixed pause: a slow write does not drift it,
        // and a long stall does not make it race to catch up.
        next += period;
        let now = Instant::now();
        match next.checked_duration_since(now) {
            Some(wait) => std::thread::sleep(wait),
            None => next = now,
        }
    }
}

/// A `yarp::sig::Vector`'s bytes on the wire.
pub fn vector_bytes(values: &[f64]) -> Vec<u8> {
    let mut out = Vec::with_capacity(8 + 8 * values.len());
    out.extend_from_slice(&VECTOR_OF_FLOAT64_TAG.to_le_bytes());
    out.extend_from_slice(&(values.len() as i32).to_le_bytes());
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// The answer to one `IJoypadController` call.
pub fn respond(layout: &JoypadLayout, state: &JoypadState, cmd: &[Value]) -> Vec<Value> {
    answer(layout, state, cmd).unwrap_or_else(|| vec![Value::Vocab(VOCAB_FAILED)])
}

fn answer(layout: &JoypadLayout, state: &JoypadState, cmd: &[Value]) -> Option<Vec<Value>> {
    let vocab_at = |i: usize| match cmd.get(i) {
        Some(Value::Vocab(v)) => Some(*v),
        _ => None,
    };
    let index_at = |i: usize| match cmd.get(i) {
        Some(Value::Int32(n)) => usize::try_from(*n).ok(),
        _ => None,
    };
    if vocab_at(0)? != VOCAB_IJOYPADCTRL || vocab_at(1)? != VOCAB_GET {
        return None;
    }
    let ok = |values: Vec<Value>| {
        let mut v = vec![Value::Vocab(VOCAB_OK)];
        v.extend(values);
        Some(v)
    };
    let count = |n: usize| ok(vec![Value::Int32(n as i32)]);
    let kind = vocab_at(2)?;
    match vocab_at(3)? {
        VOCAB_COUNT => match kind {
            VOCAB_BUTTON => count(layout.buttons),
            VOCAB_AXIS => count(layout.axes),
            VOCAB_STICK => count(layout.stick_dofs.len()),
            VOCAB_TRACKBALL | VOCAB_TOUCH | VOCAB_HAT => count(0),
            VOCAB_STICKDOF => count(*layout.stick_dofs.get(index_at(4)?)?),
            _ => None,
        },
        VOCAB_VALUE => match kind {
            VOCAB_BUTTON => ok(vec![Value::Float64(*state.buttons.get(index_at(4)?)?)]),
            VOCAB_AXIS => ok(vec![Value::Float64(*state.axes.get(index_at(4)?)?)]),
            VOCAB_STICK => {
                let stick = state.sticks.get(index_at(5)?)?;
                let values = match vocab_at(4)? {
                    VOCAB_CARTESIAN => stick.clone(),
                    VOCAB_POLAR => match stick.as_slice() {
                        &[x, y] => vec![x.hypot(y), y.atan2(x)],
                        _ => return None,
                    },
                    _ => return None,
                };
                ok(values.into_iter().map(Value::Float64).collect())
            }
            VOCAB_STICKDOF => {
                let stick = index_at(5).or_else(|| index_at(4))?;
                count(*layout.stick_dofs.get(stick)?)
            }
            _ => None,
        },
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bottle::{decode, encode};

    fn layout() -> JoypadLayout {
        JoypadLayout {
            buttons: 3,
            axes: 2,
            stick_dofs: vec![2, 2],
        }
    }

    fn state() -> JoypadState {
        JoypadState {
            buttons: vec![0.0, 1.0, 0.0],
            axes: vec![0.25, -1.0],
            sticks: vec![vec![0.0, 0.0], vec![0.6, -0.8]],
        }
    }

    fn v(s: &str) -> Value {
        Value::vocab(s)
    }

    fn call(cmd: &[Value]) -> Vec<Value> {
        respond(&layout(), &state(), cmd)
    }

    #[test]
    fn counts_are_ok_and_an_int32() {
        let cnt = |kind| call(&[v("ijpc"), v("get"), v(kind), v("cnt")]);
        assert_eq!(cnt("butn"), [v("ok"), Value::Int32(3)]);
        assert_eq!(cnt("axis"), [v("ok"), Value::Int32(2)]);
        assert_eq!(cnt("stck"), [v("ok"), Value::Int32(2)]);
        for none in ["trbl", "tuch", "hat"] {
            assert_eq!(cnt(none), [v("ok"), Value::Int32(0)]);
        }
        assert_eq!(cnt("what"), [v("fail")]);
    }

    #[test]
    fn stick_dofs_answer_the_clients_form_and_the_servers() {
        // What JoypadControlClient::getRawStickDoF sends.
        let client = [v("ijpc"), v("get"), v("sdof"), v("cnt"), Value::Int32(1)];
        assert_eq!(call(&client), [v("ok"), Value::Int32(2)]);
        let past = [v("ijpc"), v("get"), v("sdof"), v("cnt"), Value::Int32(2)];
        assert_eq!(call(&past), [v("fail")]);
        let at4 = [v("ijpc"), v("get"), v("sdof"), v("val"), Value::Int32(0)];
        assert_eq!(call(&at4), [v("ok"), Value::Int32(2)]);
        let at5 = [
            v("ijpc"),
            v("get"),
            v("sdof"),
            v("val"),
            v("cart"),
            Value::Int32(0),
        ];
        assert_eq!(call(&at5), [v("ok"), Value::Int32(2)]);
    }

    #[test]
    fn values_are_ok_and_float64s() {
        let val = |kind, i| call(&[v("ijpc"), v("get"), v(kind), v("val"), Value::Int32(i)]);
        assert_eq!(val("butn", 1), [v("ok"), Value::Float64(1.0)]);
        assert_eq!(val("axis", 0), [v("ok"), Value::Float64(0.25)]);
        assert_eq!(val("butn", 3), [v("fail")]);
        assert_eq!(val("axis", -1), [v("fail")]);
        let stick = |mode, i| {
            call(&[
                v("ijpc"),
                v("get"),
                v("stck"),
                v("val"),
                v(mode),
                Value::Int32(i),
            ])
        };
        assert_eq!(
            stick("cart", 1),
            [v("ok"), Value::Float64(0.6), Value::Float64(-0.8)]
        );
        let polar = stick("polr", 1);
        let (r, a) = (polar[1].as_f64().unwrap(), polar[2].as_f64().unwrap());
        assert!((r - 1.0).abs() < 1e-12);
        // The angle from +x toward +y, as the OpenXR headset device answers.
        assert!((a - (-0.8f64).atan2(0.6)).abs() < 1e-12);
        assert_eq!(stick("cart", 2), [v("fail")]);
    }

    #[test]
    fn malformed_calls_fail_without_panicking() {
        assert_eq!(call(&[]), [v("fail")]);
        assert_eq!(call(&[v("ijpc")]), [v("fail")]);
        assert_eq!(
            call(&[v("ijpc"), v("set"), v("butn"), v("cnt")]),
            [v("fail")]
        );
        assert_eq!(
            call(&[Value::str("ijpc"), v("get"), v("butn"), v("cnt")]),
            [v("fail")]
        );
        assert_eq!(
            call(&[v("ijpc"), v("get"), v("butn"), v("val"), Value::str("0")]),
            [v("fail")]
        );
    }

    /// The reply's bytes, worked out by hand from the Bottle wire format:
    /// a list of 2 mixed items, the vocab `ok`, the int32 3.
    #[test]
    fn a_count_reply_is_the_bottle_worked_out_by_hand() {
        let reply = encode(&call(&[v("ijpc"), v("get"), v("butn"), v("cnt")]));
        let mut expected = Vec::new();
        expected.extend_from_slice(&256i32.to_le_bytes()); // a list, mixed
        expected.extend_from_slice(&2i32.to_le_bytes());
        expected.extend_from_slice(&9i32.to_le_bytes()); // vocab
        expected.extend_from_slice(&(u32::from(b'o') | u32::from(b'k') << 8).to_le_bytes());
        expected.extend_from_slice(&1i32.to_le_bytes()); // int32
        expected.extend_from_slice(&3i32.to_le_bytes());
        assert_eq!(reply, expected);
    }

    #[test]
    fn a_vector_is_a_bottle_list_of_float64() {
        let bytes = vector_bytes(&[1.0, -0.5]);
        assert_eq!(&bytes[..4], &266i32.to_le_bytes());
        assert_eq!(&bytes[4..8], &2i32.to_le_bytes());
        assert_eq!(&bytes[8..16], &1.0f64.to_le_bytes());
        // A Bottle reader takes it as a list of two floats.
        let (items, _) = decode(&bytes, &Limits::default()).unwrap();
        assert_eq!(items, [Value::Float64(1.0), Value::Float64(-0.5)]);
    }

    #[test]
    fn a_state_of_another_shape_is_refused() {
        let l = layout();
        assert!(l.fits(&state()).is_ok());
        assert!(l.fits(&l.rest()).is_ok());
        let mut s = state();
        s.sticks[0].push(0.0);
        let e = l.fits(&s).unwrap_err();
        assert_eq!(
            e.to_string(),
            "joypad state has 3 stick DoFs where the layout has 2"
        );
        let bad = JoypadLayout {
            stick_dofs: vec![0],
            ..JoypadLayout::default()
        };
        assert!(bad.check().is_err());
    }
}
