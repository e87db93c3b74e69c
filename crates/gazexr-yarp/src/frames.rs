//! Frame transforms over YARP (DESIGN §10): a client of YARP's stock
//! `frameTransformServer`, as `yarp-device-openxrheadset` feeds it.
//!
//! The server is two thrift services on two RPC ports, the
//! `FrameTransformStorageSetRPC` (`setTransformsRPC`, one call with every
//! pose of a VR frame) and the `FrameTransformStorageGetRPC`
//! (`getTransformsRPC`, everything the storage holds). Their messages are
//! Bottle-shaped and written by YARP's `WireWriter`:
//!
//! - a call is a list of the method name (a string: thrift tags of more
//!   than four letters and no `_` go as one string) and its arguments;
//! - a list argument is `LIST`, its count, then each item in full (never a
//!   specialised list, even where all items share a type);
//! - a `bool` goes as the vocab `[ok]` or `[fail]`;
//! - a transform (`yarp::math::FrameTransform`, its own serialisation) is a
//!   list of 11: parent (`src_frame_id`, string), child (`dst_frame_id`,
//!   string), timestamp (float64), static (int8, 1 or 0), translation x y
//!   z (float64, metres), rotation x y z w (float64: w last on the wire).
//!
//! The replies: `setTransformsRPC` answers `([ok])`; `getTransformsRPC`
//! answers `([ok] (T1 T2 ...))`, the struct `return_getAllTransforms`.
//! YARP 3.5.1 writes the same; the IDL keeps its `bool` returns up to
//! 3.10, and 3.11 made them a `yReturnValue` (an untagged int64), which
//! this client refuses as malformed.
//!
//! YARP 3.5.0's storage never drops a transform (its expiry thread is
//! never started): a frame that goes away must be deleted
//! ([`TransformSetter::delete`]). From 3.5.1 on it drops a dynamic
//! transform stamped more than 0.2 s before its own clock.
//!
//! Every call reconnects where the server went away (restarted, or never
//! up): a stale connection is found before the call (its end read) or by
//! the call failing, and then the call is tried once more on a fresh one
//! (both calls may repeat: a transform set twice is the same transform).

use std::net::TcpStream;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use super::bottle::{self, vocab, Value, TAG_FLOAT64, TAG_INT8, TAG_LIST, TAG_STRING};
use super::name::NameServer;
use super::wire::Connection;
use super::{error_chain, Limits, Result, YarpError};

/// YARP 3.5.0's `frameTransformServer` Set port (`fts_yarp_only.xml`'s
/// `ftSet_server_port`). YARP 3.5.1 and later name it
/// [`SET_PORT_YARP_3_5_1`] instead.
pub const SET_PORT_YARP_3_5_0: &str = "/frameTransformSet/serverRPC";
/// YARP 3.5.0's Get port (`ftGet_server_port`); see [`GET_PORT_YARP_3_5_1`].
pub const GET_PORT_YARP_3_5_0: &str = "/frameTransformGet/serverRPC";
/// The Set port from YARP 3.5.1 on: `/frameTransformServer` (the NWS's
/// default prefix) + `/frameTransformSet_nws_yarp` (its device name) +
/// `/thrift`, with `ft_server_prefix` empty as the stock XML has it.
pub const SET_PORT_YARP_3_5_1: &str = "/frameTransformServer/frameTransformSet_nws_yarp/thrift";
/// The Get port from YARP 3.5.1 on (as [`SET_PORT_YARP_3_5_1`]).
pub const GET_PORT_YARP_3_5_1: &str = "/frameTransformServer/frameTransformGet_nws_yarp/thrift";

/// Where the frame transform server is and what we call ourselves.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameServerConfig {
    /// The server's Set RPC port.
    pub set_port: String,
    /// The server's Get RPC port.
    pub get_port: String,
    /// Our name in the connections' headers, e.g. `/gazexr/frames` (no
    /// port is registered under it).
    pub local: String,
    /// Each call's deadline: connecting, and the server's answer.
    pub timeout: Duration,
}

impl Default for FrameServerConfig {
    /// YARP 3.5.0's port names (the YARP the project builds); see
    /// [`FrameServerConfig::yarp_3_5_1`] for 3.5.1 and later.
    fn default() -> Self {
        FrameServerConfig {
            set_port: SET_PORT_YARP_3_5_0.to_owned(),
            get_port: GET_PORT_YARP_3_5_0.to_owned(),
            local: "/gazexr/frames".to_owned(),
            timeout: Duration::from_millis(500),
        }
    }
}

impl FrameServerConfig {
    /// The port names of YARP 3.5.1 and later's stock server.
    pub fn yarp_3_5_1() -> Self {
        FrameServerConfig {
            set_port: SET_PORT_YARP_3_5_1.to_owned(),
            get_port: GET_PORT_YARP_3_5_1.to_owned(),
            ..FrameServerConfig::default()
        }
    }
}

/// After a failed connection, the next attempt waits this long: a client
/// called every VR frame must not ask the name server 90 times a second
/// while the server is down.
pub const RECONNECT_AFTER: Duration = Duration::from_millis(500);

/// Items in one transform on the wire (2 names, stamp, flag, 3 + 4 numbers).
const TRANSFORM_ITEMS: usize = 11;

/// One transform: the pose of frame `child` in frame `parent`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTransform {
    /// The reference frame (YARP's `src_frame_id`).
    pub parent: String,
    /// The frame whose pose this is (YARP's `dst_frame_id`).
    pub child: String,
    /// A static transform never expires in the server's storage.
    pub is_static: bool,
    /// When the pose holds, Unix time (YARP's `Time::now()` on an
    /// unsimulated clock): the server compares it with its own clock.
    pub stamp_unix_s: f64,
    /// The child's origin in the parent, metres.
    pub translation_m: [f64; 3],
    /// The child's orientation in the parent, a unit quaternion (w, x, y, z).
    pub rotation_wxyz: [f64; 4],
}

impl FrameTransform {
    /// The identity from `parent` to `child` at `stamp_unix_s`.
    pub fn identity(parent: &str, child: &str, stamp_unix_s: f64) -> Self {
        FrameTransform {
            parent: parent.to_owned(),
            child: child.to_owned(),
            is_static: false,
            stamp_unix_s,
            translation_m: [0.0; 3],
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
        }
    }
}

/// Now, as Unix time in seconds (the stamp the server expects).
pub fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// What a frames reply may make us read: far more than an avatar's few
/// hundred frames (a transform is about 130 bytes and its names), far
/// less than an image port's 64 MiB.
pub fn frames_limits(base: Limits) -> Limits {
    Limits {
        max_message_bytes: base.max_message_bytes.min(4 << 20),
        max_list_items: base.max_list_items.min(1 << 17),
        max_depth: base.max_depth.min(4),
        ..base
    }
}

// ---------------------------------------------------------------- encoding

fn put_i32(out: &mut Vec<u8>, x: i32) {
    out.extend_from_slice(&x.to_le_bytes());
}

fn put_list_header(out: &mut Vec<u8>, items: usize) {
    put_i32(out, TAG_LIST);
    put_i32(out, items as i32);
}

fn put_string(out: &mut Vec<u8>, s: &str) {
    // 3.5's writers send a string's bytes without the C terminator.
    put_i32(out, TAG_STRING);
    put_i32(out, s.len() as i32);
    out.extend_from_slice(s.as_bytes());
}

fn put_f64(out: &mut Vec<u8>, x: f64) {
    put_i32(out, TAG_FLOAT64);
    out.extend_from_slice(&x.to_le_bytes());
}

/// One transform as `yarp::math::FrameTransform::write` lays it out.
fn put_transform(out: &mut Vec<u8>, t: &FrameTransform) {
    put_list_header(out, TRANSFORM_ITEMS);
    put_string(out, &t.parent);
    put_string(out, &t.child);
    put_f64(out, t.stamp_unix_s);
    put_i32(out, TAG_INT8);
    out.push(u8::from(t.is_static));
    for x in t.translation_m {
        put_f64(out, x);
    }
    let [w, x, y, z] = t.rotation_wxyz;
    for q in [x, y, z, w] {
        put_f64(out, q);
    }
}

/// The `setTransformsRPC` call with `transforms`, as YARP's thrift client
/// writes it: `(setTransformsRPC (T1 T2 ...))`.
pub fn encode_set_transforms(transforms: &[FrameTransform]) -> Vec<u8> {
    let mut out = Vec::with_capacity(32 + transforms.len() * 160);
    put_list_header(&mut out, 2);
    put_string(&mut out, "setTransformsRPC");
    put_list_header(&mut out, transforms.len());
    for t in transforms {
        put_transform(&mut out, t);
    }
    out
}

/// A call of `method` whose arguments are all strings: `(method A ...)`.
fn encode_string_call(method: &str, args: &[&str]) -> Vec<u8> {
    let mut out = Vec::with_capacity(32 + args.iter().map(|a| a.len() + 8).sum::<usize>());
    put_list_header(&mut out, 1 + args.len());
    put_string(&mut out, method);
    for a in args {
        put_string(&mut out, a);
    }
    out
}

/// The `getTransformsRPC` call: `(getTransformsRPC)`.
pub fn encode_get_transforms() -> Vec<u8> {
    encode_string_call("getTransformsRPC", &[])
}

/// The `deleteTransformRPC` call: `(deleteTransformRPC parent child)`
/// (`*` for either matches every frame).
pub fn encode_delete_transform(parent: &str, child: &str) -> Vec<u8> {
    encode_string_call("deleteTransformRPC", &[parent, child])
}

/// The `clearAllRPC` call: `(clearAllRPC)`.
pub fn encode_clear_all() -> Vec<u8> {
    encode_string_call("clearAllRPC", &[])
}

// ---------------------------------------------------------------- decoding

/// A thrift `bool`: `[ok]` / `[fail]` as the server writes it, or the
/// integer 1 / 0 that YARP's reader takes too.
fn decode_bool(v: &Value, what: &str) -> Result<bool> {
    match v {
        Value::Vocab(x) if *x == vocab("ok") => Ok(true),
        Value::Vocab(x) if *x == vocab("fail") => Ok(false),
        Value::Int32(1) => Ok(true),
        Value::Int32(0) => Ok(false),
        other => Err(YarpError::malformed(format!(
            "{what}: a bool is [ok] or [fail], got {}",
            short_text(std::slice::from_ref(other))
        ))),
    }
}

/// A reply to a call returning `bool` (`setTransformsRPC`, ...): `([ok])`.
pub fn decode_bool_reply(reply: &[Value]) -> Result<bool> {
    match reply {
        [v] => decode_bool(v, "reply"),
        _ => Err(YarpError::malformed(format!(
            "a bool reply is one item, got {} ({})",
            reply.len(),
            short_text(reply)
        ))),
    }
}

fn decode_f64(v: &Value, what: &str, i: usize) -> Result<f64> {
    v.as_f64().ok_or_else(|| {
        YarpError::malformed(format!(
            "transform {i}: {what} is not a number ({})",
            short_text(std::slice::from_ref(v))
        ))
    })
}

/// One transform off the wire: the 11 items of `FrameTransform::write`.
pub fn decode_transform(v: &Value, i: usize) -> Result<FrameTransform> {
    let items = v
        .as_list()
        .ok_or_else(|| YarpError::malformed(format!("transform {i} is not a list")))?;
    let [parent, child, stamp, flag, tx, ty, tz, qx, qy, qz, qw] = items else {
        return Err(YarpError::malformed(format!(
            "transform {i} has {} items, not {TRANSFORM_ITEMS}",
            items.len()
        )));
    };
    let name = |v: &Value, what: &str| {
        v.as_str().map(str::to_owned).ok_or_else(|| {
            YarpError::malformed(format!("transform {i}: its {what} frame is not a string"))
        })
    };
    // YARP reads the flag as static only where it is 1.
    let is_static = match flag.as_i64() {
        Some(x) => x == 1,
        None => {
            return Err(YarpError::malformed(format!(
                "transform {i}: its static flag is not an integer"
            )))
        }
    };
    Ok(FrameTransform {
        parent: name(parent, "parent")?,
        child: name(child, "child")?,
        is_static,
        stamp_unix_s: decode_f64(stamp, "timestamp", i)?,
        translation_m: [
            decode_f64(tx, "x", i)?,
            decode_f64(ty, "y", i)?,
            decode_f64(tz, "z", i)?,
        ],
        rotation_wxyz: [
            decode_f64(qw, "qw", i)?,
            decode_f64(qx, "qx", i)?,
            decode_f64(qy, "qy", i)?,
            decode_f64(qz, "qz", i)?,
        ],
    })
}

/// The reply to `getTransformsRPC`: `([ok] (T1 T2 ...))`; a server that
/// answers `[fail]` is an error.
pub fn decode_get_reply(reply: &[Value]) -> Result<Vec<FrameTransform>> {
    let [ok, list] = reply else {
        return Err(YarpError::malformed(format!(
            "getTransformsRPC's reply is 2 items, got {} ({})",
            reply.len(),
            short_text(reply)
        )));
    };
    if !decode_bool(ok, "getTransformsRPC's return value")? {
        return Err(YarpError::Remote(
            "the frame transform server answered [fail] to getTransformsRPC".into(),
        ));
    }
    let list = list
        .as_list()
        .ok_or_else(|| YarpError::malformed("getTransformsRPC's transforms are not a list"))?;
    list.iter()
        .enumerate()
        .map(|(i, v)| decode_transform(v, i))
        .collect()
}

/// [`decode_get_reply`] from the reply's bytes (a whole Bottle), bounded by
/// `limits`: what the fuzz tests feed.
pub fn decode_get_reply_bytes(bytes: &[u8], limits: &Limits) -> Result<Vec<FrameTransform>> {
    let (items, _) = bottle::decode(bytes, limits)?;
    decode_get_reply(&items)
}

/// At most 80 characters of a reply, for an error message.
fn short_text(items: &[Value]) -> String {
    let mut text = bottle::to_text(items);
    if text.len() > 80 {
        let cut = (0..=80)
            .rev()
            .find(|&i| text.is_char_boundary(i))
            .unwrap_or(0);
        text.truncate(cut);
        text.push('…');
    }
    text
}

// ---------------------------------------------------------------- clients

/// A thrift server's RPC port, connected on demand and reconnected after
/// it goes away (see the module doc).
struct ThriftPort {
    ns: NameServer,
    port: String,
    from: String,
    timeout: Duration,
    conn: Option<(Connection, TcpStream)>,
    /// No connection is tried before this (after one failed), and why it failed.
    backoff: Option<(Instant, String)>,
}

impl ThriftPort {
    fn new(ns: &NameServer, port: &str, from: &str, timeout: Duration) -> Self {
        let mut ns = ns.clone();
        ns.limits = frames_limits(ns.limits);
        Self {
            ns,
            port: port.to_owned(),
            from: from.to_owned(),
            timeout,
            conn: None,
            backoff: None,
        }
    }

    /// Whether the server closed our connection (its end is readable:
    /// a non-blocking peek, nothing consumed; it sends nothing unasked).
    fn peer_gone(watch: &TcpStream) -> bool {
        let mut byte = [0u8; 1];
        if watch.set_nonblocking(true).is_err() {
            return true;
        }
        let gone = match watch.peek(&mut byte) {
            Ok(_) => true, // EOF, or bytes nobody asked for: start afresh
            Err(e) => e.kind() != std::io::ErrorKind::WouldBlock,
        };
        gone || watch.set_nonblocking(false).is_err()
    }

    fn connect(&mut self) -> Result<()> {
        if let Some((until, why)) = &self.backoff {
            let left = until.saturating_duration_since(Instant::now());
            if !left.is_zero() {
                return Err(YarpError::Remote(format!(
                    "{}: not connected ({why}); next try in {} ms",
                    self.port,
                    left.as_millis()
                )));
            }
        }
        let made = super::port::open_connection(&self.ns, &self.port, &self.from, self.timeout)
            .and_then(|c| Ok((c.try_clone_stream()?, c)));
        match made {
            Ok((watch, c)) => {
                self.backoff = None;
                self.conn = Some((c, watch));
                Ok(())
            }
            Err(e) => {
                self.backoff = Some((Instant::now() + RECONNECT_AFTER, error_chain(&e)));
                Err(e)
            }
        }
    }

    /// One call of the encoded `body`; its reply Bottle.
    fn call(&mut self, body: &[u8]) -> Result<Vec<Value>> {
        if self.conn.as_ref().is_some_and(|(_, w)| Self::peer_gone(w)) {
            self.conn = None;
        }
        let reused = self.conn.is_some();
        match self.call_once(body) {
            // The server went away since the last call without our seeing
            // it: once more on a fresh connection.
            Err(e) if reused && self.conn.is_none() && is_connection_loss(&e) => {
                log::debug!("{}: reconnecting after {}", self.port, error_chain(&e));
                self.call_once(body)
            }
            r => r,
        }
    }

    fn call_once(&mut self, body: &[u8]) -> Result<Vec<Value>> {
        if self.conn.is_none() {
            self.connect()?;
        }
        let Some((c, _)) = self.conn.as_mut() else {
            return Err(YarpError::Remote(format!("{}: not connected", self.port)));
        };
        let reply = c.call_encoded_or_ack(body, self.timeout);
        // A failed exchange leaves the stream unframed: never reuse it.
        if c.is_broken() {
            self.conn = None;
        }
        reply?.ok_or_else(|| {
            YarpError::Remote(format!(
                "{} took the call as plain data and answered nothing \
                 (not a frame transform server's RPC port?)",
                self.port
            ))
        })
    }
}

/// A failure that a fresh connection may not have: the peer closed or
/// reset it (not a timeout, not a bad reply).
fn is_connection_loss(e: &YarpError) -> bool {
    use std::io::ErrorKind::*;
    matches!(e, YarpError::Io { source, .. }
        if matches!(source.kind(), UnexpectedEof | ConnectionReset | ConnectionAborted | BrokenPipe | NotConnected))
}

/// Sends each VR frame's transforms to a `frameTransformServer`'s Set
/// port (`setTransformsRPC`, one call a frame).
///
/// Each call blocks until the server answers, up to the timeout: call it
/// off the frame loop. While the server is down a call fails at once,
/// trying to connect at most every [`RECONNECT_AFTER`].
pub struct TransformSetter {
    rpc: ThriftPort,
}

impl TransformSetter {
    /// A client of the Set port `server_port` ([`SET_PORT_YARP_3_5_0`] for
    /// YARP 3.5.0, [`SET_PORT_YARP_3_5_1`] from 3.5.1 on), calling as `from`
    /// (a name in our connection's header; no port is registered), each
    /// call answered within `timeout`. Nothing is connected before the
    /// first call.
    pub fn new(ns: &NameServer, server_port: &str, from: &str, timeout: Duration) -> Self {
        Self {
            rpc: ThriftPort::new(ns, server_port, from, timeout),
        }
    }

    /// A client of `cfg`'s Set port.
    pub fn from_config(ns: &NameServer, cfg: &FrameServerConfig) -> Self {
        Self::new(ns, &cfg.set_port, &cfg.local, cfg.timeout)
    }

    pub fn port(&self) -> &str {
        &self.rpc.port
    }

    /// Whether a connection is open now (it may still turn out stale).
    pub fn is_connected(&self) -> bool {
        self.rpc.conn.is_some()
    }

    fn call_bool(&mut self, body: &[u8], method: &str) -> Result<()> {
        let reply = self.rpc.call(body)?;
        if decode_bool_reply(&reply)? {
            Ok(())
        } else {
            Err(YarpError::Remote(format!(
                "{} answered [fail] to {method}",
                self.rpc.port
            )))
        }
    }

    /// Sets `transforms` (each replaces the one of the same parent and
    /// child); the server must answer `[ok]`.
    pub fn set(&mut self, transforms: &[FrameTransform]) -> Result<()> {
        self.call_bool(&encode_set_transforms(transforms), "setTransformsRPC")
    }

    /// Deletes the transform `parent` → `child` (`*` for any).
    pub fn delete(&mut self, parent: &str, child: &str) -> Result<()> {
        self.call_bool(
            &encode_delete_transform(parent, child),
            "deleteTransformRPC",
        )
    }

    /// Deletes every transform the server holds, static ones too.
    pub fn clear_all(&mut self) -> Result<()> {
        self.call_bool(&encode_clear_all(), "clearAllRPC")
    }
}

/// Reads everything a `frameTransformServer` holds from its Get port
/// (`getTransformsRPC`): for tests and a lab's diagnostics.
pub struct TransformGetter {
    rpc: ThriftPort,
}

impl TransformGetter {
    /// A client of the Get port `server_port` ([`GET_PORT_YARP_3_5_0`],
    /// [`GET_PORT_YARP_3_5_1`]); otherwise as [`TransformSetter::new`].
    pub fn new(ns: &NameServer, server_port: &str, from: &str, timeout: Duration) -> Self {
        Self {
            rpc: ThriftPort::new(ns, server_port, from, timeout),
        }
    }

    /// A client of `cfg`'s Get port.
    pub fn from_config(ns: &NameServer, cfg: &FrameServerConfig) -> Self {
        Self::new(ns, &cfg.get_port, &cfg.local, cfg.timeout)
    }

    pub fn port(&self) -> &str {
        &self.rpc.port
    }

    /// Every transform the server holds, in its order.
    pub fn get(&mut self) -> Result<Vec<FrameTransform>> {
        decode_get_reply(&self.rpc.call(&encode_get_transforms())?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le32(x: i32) -> [u8; 4] {
        x.to_le_bytes()
    }

    /// Bytes of `parts` laid end to end.
    fn cat(parts: &[&[u8]]) -> Vec<u8> {
        parts.concat()
    }

    fn head() -> FrameTransform {
        FrameTransform {
            parent: "openxr_origin".into(),
            child: "openxr_head".into(),
            is_static: false,
            stamp_unix_s: 1_766_266_000.25,
            translation_m: [0.1, 1.6, -0.25],
            rotation_wxyz: [0.5, -0.5, 0.5, 0.5],
        }
    }

    /// What YARP's `FrameTransform::write` gives for `head()`, written out
    /// from its code, tag by tag.
    fn head_bytes() -> Vec<u8> {
        let f = |x: f64| cat(&[&le32(10), &x.to_le_bytes()]);
        cat(&[
            &le32(256),
            &le32(11),
            &le32(4),
            &le32(13),
            b"openxr_origin",
            &le32(4),
            &le32(11),
            b"openxr_head",
            &f(1_766_266_000.25),
            &le32(32),
            &[0u8],
            &f(0.1),
            &f(1.6),
            &f(-0.25),
            // x y z, then w
            &f(-0.5),
            &f(0.5),
            &f(0.5),
            &f(0.5),
        ])
    }

    #[test]
    fn set_transforms_is_the_thrift_clients_message_byte_for_byte() {
        let mut hand = FrameTransform::identity("openxr_origin", "openxr_left_hand", 2.0);
        hand.is_static = true;
        let got = encode_set_transforms(&[head(), hand]);
        let f = |x: f64| cat(&[&le32(10), &x.to_le_bytes()]);
        let hand_bytes = cat(&[
            &le32(256),
            &le32(11),
            &le32(4),
            &le32(13),
            b"openxr_origin",
            &le32(4),
            &le32(16),
            b"openxr_left_hand",
            &f(2.0),
            &le32(32),
            &[1u8],
            &f(0.0),
            &f(0.0),
            &f(0.0),
            &f(0.0),
            &f(0.0),
            &f(0.0),
            &f(1.0),
        ]);
        let want = cat(&[
            &le32(256),
            &le32(2),
            &le32(4),
            &le32(16),
            b"setTransformsRPC",
            &le32(256),
            &le32(2),
            &head_bytes(),
            &hand_bytes,
        ]);
        assert_eq!(got, want);
        // And a Bottle reader sees the same structure.
        let (items, used) = bottle::decode(&got, &Limits::default()).unwrap();
        assert_eq!(used, got.len());
        assert_eq!(items[0], Value::str("setTransformsRPC"));
        let list = items[1].as_list().unwrap();
        assert_eq!(decode_transform(&list[0], 0).unwrap(), head());
        assert!(decode_transform(&list[1], 1).unwrap().is_static);
    }

    #[test]
    fn an_empty_frame_is_an_empty_list_not_a_missing_one() {
        let want = cat(&[
            &le32(256),
            &le32(2),
            &le32(4),
            &le32(16),
            b"setTransformsRPC",
            &le32(256),
            &le32(0),
        ]);
        assert_eq!(encode_set_transforms(&[]), want);
    }

    #[test]
    fn the_other_calls_are_unspecialised_lists_of_strings() {
        // A Bottle of strings only would be specialised (tag 260); YARP's
        // WireWriter tags each string.
        assert_eq!(
            encode_get_transforms(),
            cat(&[
                &le32(256),
                &le32(1),
                &le32(4),
                &le32(16),
                b"getTransformsRPC"
            ])
        );
        assert_eq!(
            encode_clear_all(),
            cat(&[&le32(256), &le32(1), &le32(4), &le32(11), b"clearAllRPC"])
        );
        assert_eq!(
            encode_delete_transform("a", "*"),
            cat(&[
                &le32(256),
                &le32(3),
                &le32(4),
                &le32(18),
                b"deleteTransformRPC",
                &le32(4),
                &le32(1),
                b"a",
                &le32(4),
                &le32(1),
                b"*",
            ])
        );
    }

    #[test]
    fn a_get_reply_as_the_server_writes_it_decodes() {
        // ([ok] (T)) from return_getAllTransforms::write.
        let reply = cat(&[
            &le32(256),
            &le32(2),
            &le32(9),
            &vocab("ok").to_le_bytes(),
            &le32(256),
            &le32(1),
            &head_bytes(),
        ]);
        let got = decode_get_reply_bytes(&reply, &Limits::default()).unwrap();
        assert_eq!(got, vec![head()]);
        // ([ok] ()) with nothing stored.
        let empty = cat(&[
            &le32(256),
            &le32(2),
            &le32(9),
            &vocab("ok").to_le_bytes(),
            &le32(256),
            &le32(0),
        ]);
        assert!(decode_get_reply_bytes(&empty, &Limits::default())
            .unwrap()
            .is_empty());
    }

    #[test]
    fn set_replies_say_ok_or_fail() {
        assert!(decode_bool_reply(&[Value::vocab("ok")]).unwrap());
        assert!(!decode_bool_reply(&[Value::vocab("fail")]).unwrap());
        assert!(decode_bool_reply(&[Value::Int32(1)]).unwrap());
        assert!(decode_bool_reply(&[]).is_err());
        assert!(decode_bool_reply(&[Value::vocab("ok"), Value::vocab("ok")]).is_err());
        assert!(decode_bool_reply(&[Value::str("ok")]).is_err());
        // YARP 3.11's yReturnValue (an int64 with no tag) does not pass.
        assert!(decode_bool_reply(&[Value::Int64(0)]).is_err());
    }

    #[test]
    fn malformed_get_replies_are_errors_that_say_what() {
        let t = || decode_transform(&Value::List(vec![]), 0);
        assert!(t().unwrap_err().to_string().contains("0 items"));
        let ok = Value::vocab("ok");
        let err = |reply: Vec<Value>| decode_get_reply(&reply).unwrap_err().to_string();
        assert!(err(vec![]).contains("2 items"));
        assert!(err(vec![ok.clone(), Value::Int32(3)]).contains("not a list"));
        assert!(matches!(
            decode_get_reply(&[Value::vocab("fail"), Value::List(vec![])]),
            Err(YarpError::Remote(_))
        ));
        // One item of the wrong type in a transform.
        let (items, _) = bottle::decode(
            &cat(&[&le32(256), &le32(1), &head_bytes()]),
            &Limits::default(),
        )
        .unwrap();
        let mut fields = items[0].as_list().unwrap().to_vec();
        fields[4] = Value::str("x");
        let e = err(vec![
            ok.clone(),
            Value::List(vec![Value::List(fields.clone())]),
        ]);
        assert!(e.contains("transform 0: x is not a number"), "{e}");
        fields[0] = Value::Float64(1.0);
        let e = err(vec![
            ok.clone(),
            Value::List(vec![Value::List(fields.clone())]),
        ]);
        assert!(e.contains("parent frame is not a string"), "{e}");
        fields[0] = Value::str("a");
        fields[3] = Value::Float64(1.0);
        let e = err(vec![ok, Value::List(vec![Value::List(fields)])]);
        assert!(e.contains("static flag"), "{e}");
    }

    #[test]
    fn truncated_and_lying_replies_are_refused_before_allocation() {
        let reply = cat(&[
            &le32(256),
            &le32(2),
            &le32(9),
            &vocab("ok").to_le_bytes(),
            &le32(256),
            &le32(1),
            &head_bytes(),
        ]);
        let limits = frames_limits(Limits::default());
        for cut in 0..reply.len() {
            assert!(decode_get_reply_bytes(&reply[..cut], &limits).is_err());
        }
        // A list that claims two billion transforms.
        let mut lying = reply.clone();
        lying[20..24].copy_from_slice(&le32(i32::MAX));
        assert!(decode_get_reply_bytes(&lying, &limits).is_err());
        // A name that claims more bytes than the message has.
        let mut long_name = reply;
        long_name[36..40].copy_from_slice(&le32(1 << 30));
        assert!(decode_get_reply_bytes(&long_name, &limits).is_err());
    }

    #[test]
    fn the_frames_limits_only_tighten() {
        let l = frames_limits(Limits::default());
        assert_eq!(l.max_message_bytes, 4 << 20);
        assert_eq!(l.max_depth, 4);
        let tiny = Limits {
            max_message_bytes: 100,
            ..Limits::default()
        };
        assert_eq!(frames_limits(tiny).max_message_bytes, 100);
    }

    #[test]
    fn the_newer_port_names_are_the_nws_defaults() {
        assert_eq!(
            SET_PORT_YARP_3_5_1,
            format!(
                "/frameTransformServer/{}/thrift",
                "frameTransformSet_nws_yarp"
            )
        );
        assert_eq!(
            GET_PORT_YARP_3_5_1,
            format!(
                "/frameTransformServer/{}/thrift",
                "frameTransformGet_nws_yarp"
            )
        );
    }

    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        fn reply_prefix() -> Vec<u8> {
            cat(&[
                &le32(256),
                &le32(2),
                &le32(9),
                &vocab("ok").to_le_bytes(),
                &le32(256),
                &le32(1),
            ])
        }

        proptest! {
            #[test]
            fn decoding_random_bytes_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
                let _ = decode_get_reply_bytes(&bytes, &frames_limits(Limits::default()));
            }

            /// Random bytes after a valid start, and a valid reply with
            /// a few bytes flipped: deeper into the transform decoder.
            #[test]
            fn decoding_damaged_replies_never_panics(
                tail in proptest::collection::vec(any::<u8>(), 0..256),
                flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
            ) {
                let limits = frames_limits(Limits::default());
                let mut a = reply_prefix();
                a.extend_from_slice(&tail);
                let _ = decode_get_reply_bytes(&a, &limits);
                let mut b = reply_prefix();
                b.extend_from_slice(&head_bytes());
                let n = b.len();
                for (at, x) in flips {
                    b[at % n] ^= x;
                }
                let _ = decode_get_reply_bytes(&b, &limits);
            }

            #[test]
            fn any_transform_survives_the_round_trip(
                parent in "[a-z_]{0,24}", child in "[a-z_]{1,24}",
                is_static in any::<bool>(), stamp in any::<f64>(),
                t in proptest::array::uniform3(-10.0f64..10.0),
                q in proptest::array::uniform4(-1.0f64..1.0),
            ) {
                let sent = FrameTransform {
                    parent, child, is_static, stamp_unix_s: stamp,
                    translation_m: t, rotation_wxyz: q,
                };
                let body = encode_set_transforms(std::slice::from_ref(&sent));
                let (items, _) = bottle::decode(&body, &Limits::default()).unwrap();
                let list = items[1].as_list().unwrap();
                let got = decode_transform(&list[0], 0).unwrap();
                // Bit for bit (NaN stamps included).
                prop_assert_eq!(got.stamp_unix_s.to_bits(), sent.stamp_unix_s.to_bits());
                prop_assert_eq!(got.parent, sent.parent);
                prop_assert_eq!(got.child, sent.child);
                prop_assert_eq!(got.is_static, sent.is_static);
                prop_assert_eq!(got.translation_m, sent.translation_m);
                prop_assert_eq!(got.rotation_wxyz, sent.rotation_wxyz);
            }
        }
    }
}
