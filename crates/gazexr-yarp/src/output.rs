//! Output ports: a registered port that other ports ask (by `yarp
//! connect`, or `Network::connect` in a device) to send its stream to
//! them, over `tcp` or `udp`.
//!
//! The port listens like an input port, but only for administrative
//! Bottles: `[add] CARRIER://TARGET` (or `[add] /TARGET CARRIER`) makes it
//! open a connection to the target, `[del] /TARGET` drops it, `[list]
//! [out]` names them. [`OutputPort::write`] then sends each message to
//! every target; a target that fails is dropped (UDP cannot tell a reader
//! that went away, except by the ICMP refusal its host answers with).
//!
//! The `udp` carrier, as YARP 3.5 speaks it: over a TCP connection to the
//! target, a header `'Y' 'A' 7777 'R' 'P'` and the sender's name (length
//! with its NUL, bytes, NUL); the target answers `'Y' 'A' port 'R' 'P'`,
//! the UDP port it reads on, and the TCP connection closes. Each message
//! (index and blocks, as on `tcp`, without acknowledgements) then goes as
//! datagrams of at most 65499 bytes, each led by eight bytes: the CRC-32
//! of the rest, and the datagram's number within its message from 0 (the
//! reader drops a message whose datagrams do not check).

use std::net::{IpAddr, SocketAddr, TcpStream, UdpSocket};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::bottle::{self, Value};
use super::name::NameServer;
use super::port::{InputPort, RpcHandler};
use super::wire::{data_command, frame_message, parse_yarp_number, yarp_number, Connection};
use super::{error_chain, Limits, Result, YarpError};

/// The `udp` carrier's specifier: its header is `7777 + 0`.
const UDP_HEADER: i32 = 7777;
/// Largest datagram YARP's reader takes (UDP's 65507 less its CRC header),
/// the eight-byte header included.
pub const MAX_DATAGRAM_BYTES: usize = 65_499;
const DATAGRAM_HEADER_BYTES: usize = 8;
/// Most targets one port sends to: every `[add]` past this is refused, so
/// a peer cannot make us hold sockets without bound.
const MAX_TARGETS: usize = 16;
/// Longest target name taken from an `[add]` (YARP caps names at 1000).
const MAX_TARGET_NAME_BYTES: usize = 1000;

/// How a target is reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Carrier {
    Tcp,
    Udp,
}

impl Carrier {
    fn name(self) -> &'static str {
        match self {
            Carrier::Tcp => "tcp",
            Carrier::Udp => "udp",
        }
    }
}

/// One open link to a target.
enum Link {
    /// `fast_tcp`-like streaming: no acknowledgements to wait for.
    Tcp(Connection),
    /// A UDP socket connected to where the reader reads.
    Udp(UdpSocket),
}

struct Target {
    name: String,
    carrier: Carrier,
    link: Link,
}

struct Targets {
    port: String,
    ns: NameServer,
    timeout: Duration,
    list: Mutex<Vec<Target>>,
}

impl Targets {
    fn list(&self) -> std::sync::MutexGuard<'_, Vec<Target>> {
        self.list.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A named output port.
pub struct OutputPort {
    /// Its listening side, answering the administrative Bottles.
    admin: InputPort,
    targets: Arc<Targets>,
}

impl OutputPort {
    /// Open `name`, listening on `host` for connection requests, and
    /// register it; it sends nothing until a target is added.
    pub fn open(ns: &NameServer, name: &str, host: IpAddr, limits: Limits) -> Result<OutputPort> {
        let targets = Arc::new(Targets {
            port: name.to_owned(),
            ns: ns.clone(),
            timeout: ns.timeout,
            list: Mutex::new(Vec::new()),
        });
        let handler_targets = targets.clone();
        let handler: RpcHandler = Arc::new(move |cmd: &[Value]| admin(&handler_targets, cmd));
        // Admin Bottles are small: no caller needs the data limits.
        let admin_limits = Limits {
            max_message_bytes: limits.max_message_bytes.min(64 << 10),
            max_queued_bytes: 64 << 10,
            ..limits
        };
        let admin = InputPort::open_admin(ns, name, host, admin_limits, handler)?;
        Ok(OutputPort { admin, targets })
    }

    pub fn name(&self) -> &str {
        self.admin.name()
    }

    /// The targets sent to now, with their carriers.
    pub fn targets(&self) -> Vec<(String, Carrier)> {
        self.targets
            .list()
            .iter()
            .map(|t| (t.name.clone(), t.carrier))
            .collect()
    }

    /// Open a connection to the port `target` over `carrier`, as an
    /// `[add]` from outside does.
    pub fn add_target(&self, target: &str, carrier: Carrier) -> Result<()> {
        add(&self.targets, target, carrier)
    }

    /// Send `payload` (a Bottle's or a Vector's bytes) to every target;
    /// one that fails is dropped and its reason logged. How many took it.
    pub fn write(&self, payload: &[u8]) -> usize {
        let command = data_command(None, false);
        let message = frame_message(&[&command, payload]);
        let mut list = self.targets.list();
        list.retain_mut(|t| match send(&mut t.link, &message) {
            Ok(()) => true,
            Err(e) => {
                log::info!(
                    "{}: dropped the connection to {} ({}): {}",
                    self.targets.port,
                    t.name,
                    t.carrier.name(),
                    error_chain(&e)
                );
                false
            }
        });
        list.len()
    }
}

fn send(link: &mut Link, message: &[u8]) -> Result<()> {
    match link {
        Link::Tcp(c) => c.send_framed(message),
        Link::Udp(socket) => {
            for datagram in datagrams(message, MAX_DATAGRAM_BYTES) {
                socket
                    .send(&datagram)
                    .map_err(|e| YarpError::io("udp target", e))?;
            }
            Ok(())
        }
    }
}

/// The answer to one administrative Bottle.
fn admin(targets: &Targets, cmd: &[Value]) -> Vec<Value> {
    let verb = cmd.first().and_then(word);
    let arg = cmd.get(1).and_then(word);
    match (verb.as_deref(), arg) {
        (Some("add"), Some(target)) => {
            let (carrier, name) = split_carrier(&target, cmd.get(2).and_then(word).as_deref());
            let carrier = match carrier {
                Ok(c) => c,
                Err(why) => return vec![Value::Int32(-1), Value::str(&why)],
            };
            match add(targets, name, carrier) {
                Ok(()) => vec![
                    Value::Int32(0),
                    Value::str(&format!(
                        "Added connection from {} to {name} using {}",
                        targets.port,
                        carrier.name()
                    )),
                ],
                Err(e) => vec![Value::Int32(-1), Value::str(&error_chain(&e))],
            }
        }
        (Some("del"), Some(target)) => {
            let (_, name) = split_carrier(&target, None);
            let mut list = targets.list();
            let before = list.len();
            list.retain(|t| t.name != name);
            if list.len() < before {
                vec![
                    Value::Int32(0),
                    Value::str(&format!(
                        "Removed connection from {} to {name}",
                        targets.port
                    )),
                ]
            } else {
                vec![Value::Int32(-1), Value::str("no such connection")]
            }
        }
        (Some("list"), dir) => {
            let list = targets.list();
            match (dir.as_deref(), cmd.get(2).and_then(word)) {
                // One connection's details: `(from ..) (to ..) (carrier ..)`.
                (Some("out"), Some(name)) => list
                    .iter()
                    .find(|t| t.name == name)
                    .map(|t| describe(&targets.port, t))
                    .unwrap_or_default(),
                (Some("out"), None) => list.iter().map(|t| Value::str(&t.name)).collect(),
                // We take no inputs.
                _ => Vec::new(),
            }
        }
        (Some("ver"), _) => vec![
            Value::vocab("ver"),
            Value::Int32(1),
            Value::Int32(2),
            Value::Int32(3),
        ],
        _ => vec![
            Value::vocab("fail"),
            Value::str("this output port answers [add], [del], [list] and [ver]"),
        ],
    }
}

fn describe(port: &str, t: &Target) -> Vec<Value> {
    let pair = |k: &str, v: &str| Value::List(vec![Value::str(k), Value::str(v)]);
    let mut v = vec![
        pair("from", port),
        pair("to", &t.name),
        pair("carrier", t.carrier.name()),
    ];
    if t.carrier == Carrier::Udp {
        v.push(Value::List(vec![
            Value::str("connectionless"),
            Value::Int32(1),
        ]));
    }
    v
}

/// A word of an admin Bottle: a string or a vocab, bounded.
fn word(v: &Value) -> Option<String> {
    let s = match v {
        Value::Vocab(x) => bottle::vocab_to_string(*x),
        other => other.as_str()?.to_owned(),
    };
    (s.len() <= MAX_TARGET_NAME_BYTES).then_some(s)
}

/// `udp://x` (a `Contact` with its carrier, as `Network::connect` sends
/// it), `tcp://x`, `/x` with an optional carrier word: the carrier and the
/// port's name. Carriers other than tcp and udp are refused.
fn split_carrier<'a>(
    target: &'a str,
    carrier_word: Option<&str>,
) -> (std::result::Result<Carrier, String>, &'a str) {
    let (carrier, name) = match target.split_once(":/") {
        Some((c, rest)) if !target.starts_with('/') => (Some(c), rest),
        _ => (carrier_word, target),
    };
    let carrier = match carrier.map(|c| c.split('+').next().unwrap_or(c)) {
        None | Some("tcp") | Some("fast_tcp") => Ok(Carrier::Tcp),
        Some("udp") => Ok(Carrier::Udp),
        Some(other) => Err(format!(
            "carrier {other:?} is not served here; use tcp or udp"
        )),
    };
    (carrier, name)
}

fn add(targets: &Targets, name: &str, carrier: Carrier) -> Result<()> {
    if !name.starts_with('/') || name.len() > MAX_TARGET_NAME_BYTES {
        return Err(YarpError::Remote(format!("{name:?} is not a port name")));
    }
    {
        let mut list = targets.list();
        // A new connection replaces an old one to the same port, as YARP's
        // ports do (a reader that reconnects must not get two copies).
        list.retain(|t| t.name != name);
        if list.len() >= MAX_TARGETS {
            return Err(YarpError::Remote(format!(
                "{} already sends to {MAX_TARGETS} ports",
                targets.port
            )));
        }
    }
    let contact = targets.ns.query(name)?;
    let addr = contact.socket_addr()?;
    let link = match carrier {
        Carrier::Tcp => Link::Tcp(Connection::connect_streaming(
            addr,
            &targets.port,
            targets.timeout,
            targets.ns.limits,
        )?),
        Carrier::Udp => Link::Udp(udp_connect(addr, &targets.port, targets.timeout)?),
    };
    let mut list = targets.list();
    list.retain(|t| t.name != name);
    if list.len() >= MAX_TARGETS {
        return Err(YarpError::Remote(format!(
            "{} already sends to {MAX_TARGETS} ports",
            targets.port
        )));
    }
    log::info!(
        "{}: sending to {name} over {}",
        targets.port,
        carrier.name()
    );
    list.push(Target {
        name: name.to_owned(),
        carrier,
        link,
    });
    Ok(())
}

/// The `udp` carrier's handshake with the port at `addr` (its TCP
/// address), as `from_name`: a UDP socket connected to where it reads.
pub fn udp_connect(addr: SocketAddr, from_name: &str, timeout: Duration) -> Result<UdpSocket> {
    use std::io::{Read, Write};
    let peer = addr.to_string();
    let io = |e| YarpError::io(&peer, e);
    let mut stream = TcpStream::connect_timeout(&addr, timeout).map_err(io)?;
    stream.set_read_timeout(Some(timeout)).map_err(io)?;
    stream.set_write_timeout(Some(timeout)).map_err(io)?;
    stream.write_all(&udp_hello(from_name)).map_err(io)?;
    let mut reply = [0u8; 8];
    stream.read_exact(&mut reply).map_err(io)?;
    let port = parse_yarp_number(&reply)
        .and_then(|p| u16::try_from(p).ok())
        .filter(|&p| p != 0)
        .ok_or_else(|| {
            YarpError::malformed(format!("{peer} answered the udp header with {reply:?}"))
        })?;
    let local = stream.local_addr().map_err(io)?;
    // The reader's UDP socket sits on the host we reached it on.
    let socket = UdpSocket::bind(SocketAddr::new(local.ip(), 0)).map_err(io)?;
    socket
        .connect(SocketAddr::new(addr.ip(), port))
        .map_err(io)?;
    socket.set_write_timeout(Some(timeout)).map_err(io)?;
    // The TCP connection has done its part; the reader closes it too.
    let _ = stream.shutdown(std::net::Shutdown::Both);
    Ok(socket)
}

/// The header that opens a `udp` connection, sent over TCP.
pub fn udp_hello(from_name: &str) -> Vec<u8> {
    let name = from_name.as_bytes();
    let mut out = yarp_number(UDP_HEADER).to_vec();
    out.extend_from_slice(&((name.len() + 1) as i32).to_le_bytes());
    out.extend_from_slice(name);
    out.push(0);
    out
}

/// One message (index and blocks) as the datagrams that carry it, each at
/// most `max_bytes` long with its CRC header.
pub fn datagrams(message: &[u8], max_bytes: usize) -> Vec<Vec<u8>> {
    let room = max_bytes.saturating_sub(DATAGRAM_HEADER_BYTES).max(1);
    message
        .chunks(room)
        .enumerate()
        .map(|(i, chunk)| {
            let mut d = Vec::with_capacity(chunk.len() + DATAGRAM_HEADER_BYTES);
            d.extend_from_slice(&crc32(chunk).to_le_bytes());
            d.extend_from_slice(&(i as i32).to_le_bytes());
            d.extend_from_slice(chunk);
            d
        })
        .collect()
}

/// CRC-32 (the reflected 0xEDB88320 polynomial, as zlib's and YARP's).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    c ^ 0xFFFF_FFFF
}

/// Longest line taken on a text admin connection.
const MAX_TEXT_LINE_BYTES: usize = 4096;

/// Whether the connection on `stream` opens with a text carrier's header
/// (`CONNECT ` or `CONNACK `, the latter wanting acknowledgements), left
/// unread; `None` for any other carrier, to be read as `tcp`.
pub(crate) fn text_header(stream: &TcpStream, within: Duration) -> Result<Option<bool>> {
    let peer = || {
        stream
            .peer_addr()
            .map(|a| a.to_string())
            .unwrap_or_else(|_| "unknown peer".into())
    };
    let until = std::time::Instant::now() + within;
    let mut head = [0u8; 8];
    loop {
        let n = stream
            .peek(&mut head)
            .map_err(|e| YarpError::io(peer(), e))?;
        if n == 0 || n >= head.len() || std::time::Instant::now() >= until {
            break;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(match &head {
        b"CONNACK " => Some(true),
        b"CONNECT " => Some(false),
        _ => None,
    })
}

/// Serves administrative calls on the `text`/`text_ack` carrier: the
/// header and the caller's name on a line, our `Welcome` line; then per
/// call a line `a` and a line with the Bottle's text, answered (with
/// `ack`) by the reply's text and `<ACK>`, each line ending `\r\n`.
pub(crate) fn serve_text_admin(
    stream: TcpStream,
    ack: bool,
    admin: &RpcHandler,
    heard: &dyn Fn(),
) -> Result<()> {
    use std::io::{BufRead, BufReader, Write};
    let peer = stream
        .peer_addr()
        .map(|a| a.to_string())
        .unwrap_or_else(|_| "unknown peer".into());
    let io = |e| YarpError::io(&peer, e);
    let mut out = stream.try_clone().map_err(io)?;
    let mut lines = BufReader::new(stream);
    let mut read_line = || -> Result<Option<String>> {
        let mut buf = Vec::new();
        let n = std::io::Read::take(&mut lines, MAX_TEXT_LINE_BYTES as u64 + 1)
            .read_until(b'\n', &mut buf)
            .map_err(io)?;
        if n == 0 {
            return Ok(None);
        }
        if n > MAX_TEXT_LINE_BYTES {
            return Err(YarpError::TooLarge {
                what: "text admin line",
                got: n as u64,
                limit: MAX_TEXT_LINE_BYTES as u64,
            });
        }
        let text = String::from_utf8_lossy(&buf);
        Ok(Some(text.trim_end_matches(['\r', '\n']).to_owned()))
    };
    let Some(first) = read_line()? else {
        return Ok(());
    };
    // The header's eight bytes lead the caller's name.
    let from = first.get(8..).unwrap_or_default().to_owned();
    out.write_all(format!("Welcome {from}\r\n").as_bytes())
        .map_err(io)?;
    while let Some(command) = read_line()? {
        match command.trim() {
            "a" => {
                let Some(body) = read_line()? else {
                    return Ok(());
                };
                heard();
                let reply = admin(&text_words(&body));
                if ack {
                    let text = format!("{}\r\n<ACK>\r\n", bottle::to_text(&reply));
                    out.write_all(text.as_bytes()).map_err(io)?;
                }
            }
            "q" => return Ok(()),
            // Data or another command: an output port takes none.
            _ => {
                if ack {
                    out.write_all(b"<ACK>\r\n").map_err(io)?;
                }
            }
        }
    }
    Ok(())
}

/// The words of a flat Bottle's text: `[vocab]`, `"string"` (with `\\`
/// escapes), integers, bare words as strings.
fn text_words(text: &str) -> Vec<Value> {
    let mut words = Vec::new();
    let mut chars = text.chars().peekable();
    while let Some(&c) = chars.peek() {
        if c.is_whitespace() {
            chars.next();
            continue;
        }
        if c == '"' {
            chars.next();
            let mut s = String::new();
            while let Some(c) = chars.next() {
                match c {
                    '"' => break,
                    '\\' => s.extend(chars.next()),
                    c => s.push(c),
                }
            }
            words.push(Value::String(s));
            continue;
        }
        let mut w = String::new();
        while let Some(&c) = chars.peek() {
            if c.is_whitespace() {
                break;
            }
            w.push(c);
            chars.next();
        }
        let value = if let Some(v) = w.strip_prefix('[').and_then(|w| w.strip_suffix(']')) {
            Value::vocab(v)
        } else if let Ok(n) = w.parse::<i32>() {
            Value::Int32(n)
        } else {
            Value::String(w)
        };
        words.push(value);
    }
    words
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_admin_words_are_read_as_yarp_writes_them() {
        assert_eq!(
            text_words(r#"[add] "udp://client/b:i""#),
            [Value::vocab("add"), Value::str("udp://client/b:i")]
        );
        assert_eq!(
            text_words("list out /x 3"),
            [
                Value::str("list"),
                Value::str("out"),
                Value::str("/x"),
                Value::Int32(3)
            ]
        );
        assert_eq!(text_words(r#""a\"b""#), [Value::str("a\"b")]);
    }

    fn no_targets() -> Targets {
        Targets {
            port: "/out".into(),
            // Never reached: these calls fail before any lookup.
            ns: NameServer::new("127.0.0.1", 1),
            timeout: Duration::from_millis(100),
            list: Mutex::new(Vec::new()),
        }
    }

    #[test]
    fn admin_calls_that_need_no_peer_are_answered_as_yarp_ports_answer() {
        let t = no_targets();
        let call = |cmd: &[Value]| admin(&t, cmd);
        assert_eq!(call(&[Value::vocab("list"), Value::vocab("out")]), []);
        // No connection: no `carrier` key, as `Network::connect` checks.
        assert_eq!(
            call(&[Value::vocab("list"), Value::vocab("out"), Value::str("/x")]),
            []
        );
        assert_eq!(
            call(&[Value::vocab("del"), Value::str("/x")]),
            [Value::Int32(-1), Value::str("no such connection")]
        );
        let refused = call(&[Value::vocab("add"), Value::str("shmem://x")]);
        assert_eq!(refused[0], Value::Int32(-1));
        let refused = call(&[Value::vocab("add"), Value::str("x")]);
        assert_eq!(refused[0], Value::Int32(-1));
        assert_eq!(
            call(&[Value::vocab("ver")]),
            [
                Value::vocab("ver"),
                Value::Int32(1),
                Value::Int32(2),
                Value::Int32(3)
            ]
        );
        assert_eq!(call(&[Value::vocab("pray")])[0], Value::vocab("fail"));
        assert_eq!(call(&[])[0], Value::vocab("fail"));
    }

    #[test]
    fn crc32_matches_the_standard_check_value() {
        // The CRC-32 of "123456789" is 0xCBF43926 in every reference.
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn a_message_is_split_into_numbered_checked_datagrams() {
        let message: Vec<u8> = (0..25u8).collect();
        let d = datagrams(&message, 18); // 10 bytes of message each
        assert_eq!(d.len(), 3);
        for (i, dg) in d.iter().enumerate() {
            let crc = u32::from_le_bytes(dg[0..4].try_into().unwrap());
            let n = i32::from_le_bytes(dg[4..8].try_into().unwrap());
            assert_eq!(n, i as i32);
            assert_eq!(crc, crc32(&dg[8..]));
        }
        let joined: Vec<u8> = d.iter().flat_map(|dg| dg[8..].to_vec()).collect();
        assert_eq!(joined, message);
        assert_eq!(datagrams(&message, MAX_DATAGRAM_BYTES).len(), 1);
    }

    #[test]
    fn the_udp_header_is_7777_and_the_name_with_its_nul() {
        let h = udp_hello("/a");
        assert_eq!(&h[..8], b"YA\x61\x1e\0\0RP");
        assert_eq!(&h[8..12], &3i32.to_le_bytes());
        assert_eq!(&h[12..], b"/a\0");
    }

    #[test]
    fn targets_name_their_carrier_as_network_connect_does() {
        let (c, n) = split_carrier("udp://client/buttons:i", None);
        assert_eq!((c, n), (Ok(Carrier::Udp), "/client/buttons:i"));
        let (c, n) = split_carrier("/client/x", Some("udp"));
        assert_eq!((c, n), (Ok(Carrier::Udp), "/client/x"));
        let (c, n) = split_carrier("/client/x", None);
        assert_eq!((c, n), (Ok(Carrier::Tcp), "/client/x"));
        let (c, _) = split_carrier("fast_tcp://x", None);
        assert_eq!(c, Ok(Carrier::Tcp));
        let (c, _) = split_carrier("shmem://x", None);
        assert!(c.is_err());
    }
}
