//! The `tcp` carrier: connection handshake, message index, port commands,
//! acknowledgements and replies, on a plain TCP socket.
//!
//! Layout (all integers 32-bit little-endian):
//! - header: `'Y' 'A' n 'R' 'P'` with `n = 7777 + 3 (+128 when the sender
//!   wants acknowledgements)`, then the sender's port name (length with its
//!   NUL, bytes, NUL); the receiver answers `'Y' 'A' port 'R' 'P'`.
//! - each message: `'Y' 'A' 10 'R' 'P'`, ten bytes `[blocks, 1, 0xFF * 8]`,
//!   one length per block, a reply length (0), then the blocks. The first
//!   block is the port command: `[len] '~' ch 0 1`, followed for `ch = 0`
//!   by a NUL-terminated text (`"d <envelope>"` for data with an envelope).
//! - the receiver acknowledges with `'Y' 'A' len 'R' 'P'` plus `len` bytes;
//!   a reply (RPC) is a Bottle sent before that acknowledgement.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use super::bottle::{self, Source, Value};
use super::{Limits, Result, YarpError};

const TCP_SPECIFIER: i32 = 3;
const ACK_FLAG: i32 = 128;
const MAGIC_BASE: i32 = 7777;
const INDEX_LEN: i32 = 10;
/// YARP caps sender names at 1000 bytes.
const MAX_NAME_BYTES: usize = 1000;

/// `'Y' 'A' n 'R' 'P'`.
pub fn yarp_number(n: i32) -> [u8; 8] {
    let b = n.to_le_bytes();
    [b'Y', b'A', b[0], b[1], b[2], b[3], b'R', b'P']
}

/// The number inside `'Y' 'A' n 'R' 'P'`, if the bytes have that shape.
pub(crate) fn parse_yarp_number(h: &[u8; 8]) -> Option<i32> {
    if &h[0..2] == b"YA" && &h[6..8] == b"RP" {
        Some(i32::from_le_bytes([h[2], h[3], h[4], h[5]]))
    } else {
        None
    }
}

/// What the first block of a message asks for.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// User data follows (`d`); `D` is data whose sender wants no reply.
    Data { reply_wanted: bool },
    /// An administrative Bottle follows (`a`).
    Admin,
    /// Another port command (`q`, `*`, `/port`, `!/port`, ...).
    Other(String),
}

/// One message off the wire, its command parsed and its payload kept.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub command: Command,
    /// The envelope text (e.g. a Stamp `"seq time"`), when sent.
    pub envelope: Option<String>,
    /// What follows the command: the data's bytes.
    pub payload: Vec<u8>,
}

/// The 8-byte command header and optional text of a data message.
/// The index that starts a message on the tcp carrier, announcing blocks
/// of `lengths` bytes (and no reply block). Public so that tests and fuzz
/// seeds can announce lengths that were never sent.
pub fn message_index(lengths: &[i32]) -> Vec<u8> {
    let mut out = yarp_number(INDEX_LEN).to_vec();
    out.push(lengths.len() as u8);
    out.push(1);
    out.extend_from_slice(&[0xFF; 8]);
    for n in lengths {
        out.extend_from_slice(&n.to_le_bytes());
    }
    out.extend_from_slice(&0i32.to_le_bytes());
    out
}

/// One message made of `blocks` (command block first), as sent.
pub fn frame_message(blocks: &[&[u8]]) -> Vec<u8> {
    let lengths: Vec<i32> = blocks.iter().map(|b| b.len() as i32).collect();
    let mut out = message_index(&lengths);
    out.reserve(blocks.iter().map(|b| b.len()).sum());
    for b in blocks {
        out.extend_from_slice(b);
    }
    out
}

pub fn data_command(envelope: Option<&str>, reply_wanted: bool) -> Vec<u8> {
    let ch = if reply_wanted { b'd' } else { b'D' };
    match envelope {
        None => command_header(0, ch).to_vec(),
        Some(env) => {
            let text = format!("{} {env}", ch as char);
            let mut out = command_header((text.len() + 1) as i32, 0).to_vec();
            out.extend_from_slice(text.as_bytes());
            out.push(0);
            out
        }
    }
}

/// The command block for a text port command such as `q` or `/port`.
pub(crate) fn text_command(text: &str) -> Vec<u8> {
    let mut out = command_header((text.len() + 1) as i32, 0).to_vec();
    out.extend_from_slice(text.as_bytes());
    out.push(0);
    out
}

fn command_header(len: i32, ch: u8) -> [u8; 8] {
    let l = len.to_le_bytes();
    [l[0], l[1], l[2], l[3], b'~', ch, 0, 1]
}

/// Parse the command at the start of a message's bytes.
pub fn parse_message(bytes: &[u8]) -> Result<Message> {
    if bytes.len() < 8 {
        return Err(YarpError::malformed(format!(
            "message of {} bytes is shorter than a port command",
            bytes.len()
        )));
    }
    let head = &bytes[..8];
    if head[4] != b'~' {
        return Err(YarpError::malformed("port command lacks its '~' marker"));
    }
    let ch = head[5];
    let rest = &bytes[8..];
    if ch != 0 {
        return Ok(Message {
            command: one_letter_command(ch),
            envelope: None,
            payload: rest.to_vec(),
        });
    }
    let len = i32::from_le_bytes([head[0], head[1], head[2], head[3]]);
    if len < 0 || len as usize > rest.len() {
        return Err(YarpError::malformed(format!(
            "port command text of {len} bytes in a message with {} left",
            rest.len()
        )));
    }
    let text_bytes = &rest[..len as usize];
    let end = text_bytes
        .iter()
        .position(|&b| b == 0)
        .unwrap_or(text_bytes.len());
    let text = String::from_utf8_lossy(&text_bytes[..end]).into_owned();
    let payload = rest[len as usize..].to_vec();
    let (command, envelope) = text_command_of(text);
    Ok(Message {
        command,
        envelope,
        payload,
    })
}

/// The command a header's own letter names (`d`, `D`, `a`, ...).
fn one_letter_command(ch: u8) -> Command {
    match ch {
        b'd' => Command::Data { reply_wanted: true },
        b'D' => Command::Data {
            reply_wanted: false,
        },
        b'a' => Command::Admin,
        c => Command::Other((c as char).to_string()),
    }
}

/// The command a text block names, with the envelope a `d`/`D` carries.
fn text_command_of(text: String) -> (Command, Option<String>) {
    let first = text.as_bytes().first().copied();
    match first {
        Some(b'd') | Some(b'D') => {
            let env = text.get(2..).map(str::trim).filter(|e| !e.is_empty());
            (
                Command::Data {
                    reply_wanted: first == Some(b'd'),
                },
                env.map(str::to_string),
            )
        }
        Some(b'a') if text.len() == 1 => (Command::Admin, None),
        _ => (Command::Other(text), None),
    }
}

/// One `tcp` carrier connection, either end.
pub struct Connection {
    stream: TcpStream,
    peer: String,
    /// Whether the receiver acknowledges each message.
    acks: bool,
    /// The name the other side gave in its header (receiving side).
    pub sender_name: String,
    limits: Limits,
    /// Each of our exchanges (the hello, an RPC call) must end within this
    /// from its start: a deadline, not a per-read timeout, so a peer that
    /// drips bytes cannot stall us. `None` for connections we receive on.
    exchange_timeout: Option<Duration>,
    /// The current exchange's end, while one runs.
    deadline: Option<Instant>,
    /// The read timeout outside exchanges.
    read_timeout: Option<Duration>,
    /// See [`Connection::is_broken`].
    broken: bool,
}

/// Reads off the socket within the connection's deadline: each read may
/// wait only for what is left of it.
struct Deadlined<'a> {
    stream: &'a TcpStream,
    deadline: Option<Instant>,
}

impl Read for Deadlined<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if let Some(deadline) = self.deadline {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::TimedOut,
                    "no complete answer within the deadline",
                ));
            }
            self.stream.set_read_timeout(Some(left))?;
        }
        let mut stream = self.stream;
        stream.read(buf)
    }
}

impl std::fmt::Debug for Connection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Connection")
            .field("peer", &self.peer)
            .field("acks", &self.acks)
            .finish()
    }
}

impl Connection {
    /// Connect to a port at `addr` as `from_name` (our port, or any name
    /// without a leading slash for an anonymous peer), with acknowledgements.
    pub fn connect(
        addr: SocketAddr,
        from_name: &str,
        timeout: Duration,
        limits: Limits,
    ) -> Result<Connection> {
        Self::open(addr, from_name, timeout, limits, true)
    }

    /// Connect for streaming: without acknowledgements (YARP's `fast_tcp`),
    /// so that a peer that hangs cannot hold up the sender; a write that the
    /// socket cannot take within `timeout` fails instead of blocking.
    pub(crate) fn connect_streaming(
        addr: SocketAddr,
        from_name: &str,
        timeout: Duration,
        limits: Limits,
    ) -> Result<Connection> {
        Self::open(addr, from_name, timeout, limits, false)
    }

    fn open(
        addr: SocketAddr,
        from_name: &str,
        timeout: Duration,
        limits: Limits,
        acks: bool,
    ) -> Result<Connection> {
        let peer = addr.to_string();
        let stream =
            TcpStream::connect_timeout(&addr, timeout).map_err(|e| YarpError::io(&peer, e))?;
        stream.set_nodelay(true).ok();
        stream
            .set_read_timeout(Some(timeout))
            .map_err(|e| YarpError::io(&peer, e))?;
        stream
            .set_write_timeout(Some(timeout))
            .map_err(|e| YarpError::io(&peer, e))?;
        let mut c = Connection {
            stream,
            peer,
            acks,
            sender_name: String::new(),
            limits,
            exchange_timeout: Some(timeout),
            deadline: None,
            read_timeout: Some(timeout),
            broken: false,
        };
        c.begin_exchange();
        c.write_all(&hello_bytes(acks, from_name))?;
        let mut reply = [0u8; 8];
        c.read_exact(&mut reply)?;
        if parse_yarp_number(&reply).is_none() {
            return Err(YarpError::malformed(format!(
                "{} answered the tcp header with {:?}",
                c.peer, reply
            )));
        }
        c.end_exchange()?;
        Ok(c)
    }

    /// Take over an accepted socket whose peer starts a `tcp` connection:
    /// read its header and answer it.
    pub(crate) fn accept(stream: TcpStream, limits: Limits) -> Result<Connection> {
        let peer = stream
            .peer_addr()
            .map(|a| a.to_string())
            .unwrap_or_else(|_| "unknown peer".into());
        stream.set_nodelay(true).ok();
        let local_port = stream.local_addr().map(|a| a.port()).unwrap_or(0);
        let mut c = Connection {
            stream,
            peer,
            acks: false,
            sender_name: String::new(),
            limits,
            // The accepting port runs its own deadline on the connection.
            exchange_timeout: None,
            deadline: None,
            read_timeout: None,
            broken: false,
        };
        let hello = read_hello(&mut c.reader(), &c.peer);
        let hello = c.keep(hello)?;
        c.acks = hello.acks;
        c.sender_name = hello.sender_name;
        c.write_all(&yarp_number(local_port as i32))?;
        Ok(c)
    }

    pub fn peer(&self) -> &str {
        &self.peer
    }

    pub fn set_read_timeout(&mut self, t: Option<Duration>) -> Result<()> {
        self.read_timeout = t;
        self.stream
            .set_read_timeout(t)
            .map_err(|e| YarpError::io(&self.peer, e))
    }

    /// Starts an exchange that must end within the connection's exchange timeout.
    fn begin_exchange(&mut self) {
        self.deadline = self.exchange_timeout.map(|t| Instant::now() + t);
    }

    /// Ends the exchange: the socket's own read timeout again.
    fn end_exchange(&mut self) -> Result<()> {
        if self.deadline.take().is_some() {
            self.stream
                .set_read_timeout(self.read_timeout)
                .map_err(|e| YarpError::io(&self.peer, e))?;
        }
        Ok(())
    }

    fn reader(&self) -> Deadlined<'_> {
        Deadlined {
            stream: &self.stream,
            deadline: self.deadline,
        }
    }

    /// A handle to shut the socket down from another thread.
    pub fn try_clone_stream(&self) -> Result<TcpStream> {
        self.stream
            .try_clone()
            .map_err(|e| YarpError::io(&self.peer, e))
    }

    /// Whether a read or write failed on this connection: a message may
    /// have gone half-written or an answer half-read, so nothing more is
    /// sent or read on it (the next message would be misframed).
    pub fn is_broken(&self) -> bool {
        self.broken
    }

    fn fail_if_broken(&self) -> Result<()> {
        if self.broken {
            return Err(YarpError::io(
                &self.peer,
                std::io::Error::new(
                    std::io::ErrorKind::BrokenPipe,
                    "the connection failed earlier",
                ),
            ));
        }
        Ok(())
    }

    /// Marks the connection broken when `r` is an error.
    fn keep<T>(&mut self, r: Result<T>) -> Result<T> {
        if r.is_err() {
            self.broken = true;
        }
        r
    }

    fn write_all(&mut self, b: &[u8]) -> Result<()> {
        self.fail_if_broken()?;
        let r = self
            .stream
            .write_all(b)
            .map_err(|e| YarpError::io(&self.peer, e));
        self.keep(r)
    }

    fn read_exact(&mut self, b: &mut [u8]) -> Result<()> {
        self.fail_if_broken()?;
        let r = self
            .reader()
            .read_exact(b)
            .map_err(|e| YarpError::io(&self.peer, e));
        self.keep(r)
    }

    /// Send one message made of `blocks` (command block first).
    pub(crate) fn send_blocks(&mut self, blocks: &[&[u8]]) -> Result<()> {
        self.write_all(&frame_message(blocks))
    }

    /// Send one message already framed ([`frame_message`]), and take its
    /// acknowledgement where the receiver gives them.
    pub(crate) fn send_framed(&mut self, framed: &[u8]) -> Result<()> {
        self.write_all(framed)?;
        self.expect_ack()
    }

    /// Read the receiver's acknowledgement of the last message.
    pub(crate) fn expect_ack(&mut self) -> Result<()> {
        if !self.acks {
            return Ok(());
        }
        let mut h = [0u8; 8];
        self.read_exact(&mut h)?;
        let n = parse_yarp_number(&h)
            .ok_or_else(|| YarpError::malformed(format!("bad acknowledgement {h:?}")))?;
        self.skip_ack_payload(n)
    }

    /// Discards the `n` bytes an acknowledgement carries.
    fn skip_ack_payload(&mut self, n: i32) -> Result<()> {
        if n < 0 || n as usize > self.limits.max_message_bytes {
            return Err(YarpError::malformed(format!(
                "acknowledgement announces {n} bytes"
            )));
        }
        // Discard what the acknowledgement carries, in small pieces.
        let mut left = n as usize;
        let mut buf = [0u8; 256];
        while left > 0 {
            let k = left.min(buf.len());
            self.read_exact(&mut buf[..k])?;
            left -= k;
        }
        Ok(())
    }

    /// Send data (a Bottle or other payload) that expects no reply.
    pub fn send_data(&mut self, envelope: Option<&str>, payload: &[u8]) -> Result<()> {
        let cmd = data_command(envelope, false);
        self.send_blocks(&[&cmd, payload])?;
        self.expect_ack()
    }

    /// A call to a peer that may take it as plain data: `None` where the
    /// peer only acknowledged it (a data port that answers no calls), else
    /// its reply; all within `timeout`, whatever the connection's own.
    pub fn call_or_ack(
        &mut self,
        command: &[Value],
        timeout: Duration,
    ) -> Result<Option<Vec<Value>>> {
        self.call_encoded_or_ack(&bottle::encode(command), timeout)
    }

    /// [`Connection::call_or_ack`] with a command already encoded: for
    /// messages whose bytes must be exactly a YARP writer's (a thrift
    /// call's lists are never specialised, where a Bottle's would be).
    pub(crate) fn call_encoded_or_ack(
        &mut self,
        body: &[u8],
        timeout: Duration,
    ) -> Result<Option<Vec<Value>>> {
        self.fail_if_broken()?;
        self.deadline = Some(Instant::now() + timeout);
        let reply = self.call_or_ack_within(body);
        let reply = self.keep(reply);
        self.end_exchange()?;
        reply
    }

    fn call_or_ack_within(&mut self, body: &[u8]) -> Result<Option<Vec<Value>>> {
        self.send_blocks(&[&data_command(None, true), body])?;
        let mut first = [0u8; 8];
        self.read_exact(&mut first)?;
        // No Bottle starts as an acknowledgement does (`YA....RP`: no type code).
        if let (true, Some(n)) = (self.acks, parse_yarp_number(&first)) {
            self.skip_ack_payload(n)?;
            return Ok(None);
        }
        let limits = self.limits;
        let reply = {
            let mut reader = self.reader();
            let chained = (&first[..]).chain(&mut reader);
            let mut src = Source::from_reader(chained, limits.max_message_bytes);
            bottle::decode_from(&mut src, &limits)?
        };
        self.expect_ack()?;
        Ok(Some(reply))
    }

    /// A remote procedure call: send a Bottle, read the reply Bottle.
    pub fn rpc(&mut self, command: &[Value]) -> Result<Vec<Value>> {
        self.call(&data_command(None, true), command)
    }

    /// Send `command` behind the command block `cmd`, read the reply Bottle.
    fn call(&mut self, cmd: &[u8], command: &[Value]) -> Result<Vec<Value>> {
        self.fail_if_broken()?;
        self.begin_exchange();
        let reply = self.call_within(cmd, command);
        let reply = self.keep(reply);
        self.end_exchange()?;
        reply
    }

    fn call_within(&mut self, cmd: &[u8], command: &[Value]) -> Result<Vec<Value>> {
        let body = bottle::encode(command);
        self.send_blocks(&[cmd, &body])?;
        let limits = self.limits;
        let reply = {
            let mut reader = self.reader();
            let mut src = Source::from_reader(&mut reader, limits.max_message_bytes);
            bottle::decode_from(&mut src, &limits)?
        };
        self.expect_ack()?;
        Ok(reply)
    }

    /// A call whose answer is text lines ending in `*** end of message`,
    /// as the name server answers Bottles.
    pub(crate) fn rpc_text(&mut self, command: &[Value]) -> Result<String> {
        self.fail_if_broken()?;
        self.begin_exchange();
        let reply = self.rpc_text_within(command);
        let reply = self.keep(reply);
        self.end_exchange()?;
        reply
    }

    fn rpc_text_within(&mut self, command: &[Value]) -> Result<String> {
        let cmd = data_command(None, true);
        let body = bottle::encode(command);
        self.send_blocks(&[&cmd, &body])?;
        let text = read_text_reply(&mut self.reader(), &self.peer)?;
        self.expect_ack()?;
        Ok(text)
    }

    /// Administrative Bottle (`a` command) with its reply, e.g. `(add /x)`.
    pub(crate) fn admin(&mut self, command: &[Value]) -> Result<Vec<Value>> {
        self.call(&command_header(0, b'a'), command)
    }

    /// Receive one message (receiving side); acknowledges it when the
    /// sender asked for acknowledgements.
    pub fn recv(&mut self) -> Result<Message> {
        let bytes = self.recv_raw()?;
        parse_message(&bytes)
    }

    /// Receive one message that wants a reply: acknowledged only by
    /// [`Connection::reply`], which must follow.
    pub(crate) fn recv_for_reply(&mut self) -> Result<Message> {
        let bytes = self.recv_unacked()?;
        parse_message(&bytes)
    }

    /// Answer the message just received: the reply Bottle, then the
    /// acknowledgement where the sender asked for them (YARP's order).
    pub(crate) fn reply(&mut self, reply: &[Value]) -> Result<()> {
        self.write_all(&bottle::encode(reply))?;
        self.ack()
    }

    /// Acknowledge the message just received, where the sender asked for it.
    pub(crate) fn ack(&mut self) -> Result<()> {
        if self.acks {
            self.write_all(&yarp_number(0))?;
        }
        Ok(())
    }

    /// Receive one message's bytes, all blocks concatenated.
    pub(crate) fn recv_raw(&mut self) -> Result<Vec<u8>> {
        let bytes = self.recv_unacked()?;
        self.ack()?;
        Ok(bytes)
    }

    /// One message off the socket ([`read_message_bytes`], the code the
    /// fuzz target `wire_stream` runs), unacknowledged. Any error breaks
    /// the connection: what follows a bad index cannot be framed.
    fn recv_unacked(&mut self) -> Result<Vec<u8>> {
        self.fail_if_broken()?;
        let r = read_message_bytes(&mut self.reader(), &self.peer, &self.limits);
        self.keep(r)
    }

    /// Say goodbye (`q`) so the other side closes its end cleanly.
    pub fn close(mut self) {
        let cmd = text_command("q");
        if self.send_blocks(&[&cmd]).is_ok() {
            let _ = self.expect_ack();
        }
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }
}

/// What a connecting peer says first: the `tcp` carrier header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Hello {
    /// Whether the sender wants each message acknowledged.
    pub acks: bool,
    /// The port name the sender gave (up to its first NUL).
    pub sender_name: String,
}

/// The header a connecting side sends (module doc).
pub fn hello_bytes(acks: bool, from_name: &str) -> Vec<u8> {
    let flag = if acks { ACK_FLAG } else { 0 };
    let mut hello = yarp_number(MAGIC_BASE + TCP_SPECIFIER + flag).to_vec();
    hello.extend_from_slice(&((from_name.len() + 1) as i32).to_le_bytes());
    hello.extend_from_slice(from_name.as_bytes());
    hello.push(0);
    hello
}

/// Read a connecting peer's header off `r` (any reader, so the fuzz
/// targets run the same code as `Connection::accept`); `peer` names it
/// in errors.
pub fn read_hello(r: &mut impl Read, peer: &str) -> Result<Hello> {
    let mut h = [0u8; 8];
    r.read_exact(&mut h).map_err(|e| YarpError::io(peer, e))?;
    let spec = match parse_yarp_number(&h) {
        Some(n) if n >= MAGIC_BASE => n - MAGIC_BASE,
        _ => {
            return Err(YarpError::malformed(format!(
                "unsupported carrier header {:?} ({:?}); only tcp is accepted",
                h,
                String::from_utf8_lossy(&h)
            )))
        }
    };
    if spec % 16 != TCP_SPECIFIER {
        return Err(YarpError::malformed(format!(
            "carrier specifier {spec} is not tcp"
        )));
    }
    let mut n = [0u8; 4];
    r.read_exact(&mut n).map_err(|e| YarpError::io(peer, e))?;
    let len = i32::from_le_bytes(n);
    if len < 1 || len as usize > MAX_NAME_BYTES {
        return Err(YarpError::malformed(format!(
            "sender name length {len} outside 1..={MAX_NAME_BYTES}"
        )));
    }
    let mut name = vec![0u8; len as usize];
    r.read_exact(&mut name)
        .map_err(|e| YarpError::io(peer, e))?;
    let end = name.iter().position(|&b| b == 0).unwrap_or(name.len());
    Ok(Hello {
        acks: spec & ACK_FLAG != 0,
        sender_name: String::from_utf8_lossy(&name[..end]).into_owned(),
    })
}

/// Read a text reply up to its `*** end of message` line, as the name
/// server answers, off `r` (any reader: the fuzz targets run it too);
/// `peer` names it in errors. The end line is not part of the text.
pub fn read_text_reply(r: &mut impl Read, peer: &str) -> Result<String> {
    const END: &[u8] = b"*** end of message";
    const MAX_TEXT: usize = 1 << 20;
    let mut text = Vec::new();
    let mut byte = [0u8; 1];
    loop {
        r.read_exact(&mut byte)
            .map_err(|e| YarpError::io(peer, e))?;
        text.push(byte[0]);
        if byte[0] == b'\n' {
            let line_start = text[..text.len() - 1]
                .iter()
                .rposition(|&b| b == b'\n')
                .map_or(0, |i| i + 1);
            if text[line_start..].starts_with(END) {
                text.truncate(line_start);
                break;
            }
        }
        if text.len() > MAX_TEXT {
            return Err(YarpError::TooLarge {
                what: "text reply",
                got: text.len() as u64,
                limit: MAX_TEXT as u64,
            });
        }
    }
    Ok(String::from_utf8_lossy(&text).into_owned())
}

/// Read one message off `r` as a receiving port does
/// ([`Connection::recv`]): its index, one length per block, then the
/// blocks, returned concatenated (the port command first). Any reader, so
/// that the fuzz target `wire_stream` runs this same code; `peer` names
/// the source in errors. Nothing is written back: acknowledging is the
/// connection's.
pub fn read_message_bytes(r: &mut impl Read, peer: &str, limits: &Limits) -> Result<Vec<u8>> {
    let total = read_index(r, peer, limits)?;
    // Grow with what arrives: a lying index costs only what is sent.
    let mut bytes = Vec::new();
    let got = r
        .by_ref()
        .take(total as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| YarpError::io(peer, e))?;
    if got != total {
        return Err(YarpError::io(
            peer,
            std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "message cut short"),
        ));
    }
    Ok(bytes)
}

/// The index that starts a message, read off `r`: the length of all its
/// blocks together, within `limits`.
fn read_index(r: &mut impl Read, peer: &str, limits: &Limits) -> Result<usize> {
    let mut h = [0u8; 8];
    r.read_exact(&mut h).map_err(|e| YarpError::io(peer, e))?;
    match parse_yarp_number(&h) {
        Some(INDEX_LEN) => {}
        Some(n) => {
            return Err(YarpError::malformed(format!(
                "message index of length {n}, expected {INDEX_LEN}"
            )))
        }
        None => return Err(YarpError::malformed(format!("bad message index {h:?}"))),
    }
    let mut idx = [0u8; 10];
    r.read_exact(&mut idx).map_err(|e| YarpError::io(peer, e))?;
    let blocks = idx[0] as usize + idx[1] as usize;
    if blocks > limits.max_blocks {
        return Err(YarpError::TooLarge {
            what: "blocks in a message",
            got: blocks as u64,
            limit: limits.max_blocks as u64,
        });
    }
    let mut total: usize = 0;
    for _ in 0..blocks {
        let mut n = [0u8; 4];
        r.read_exact(&mut n).map_err(|e| YarpError::io(peer, e))?;
        let len = i32::from_le_bytes(n);
        if len < 0 {
            return Err(YarpError::malformed(format!("negative block length {len}")));
        }
        total = total.saturating_add(len as usize);
    }
    if total > limits.max_message_bytes {
        return Err(YarpError::TooLarge {
            what: "message",
            got: total as u64,
            limit: limits.max_message_bytes as u64,
        });
    }
    Ok(total)
}

/// What a receiving port makes of `bytes`: [`read_message_bytes`] over
/// them, then [`parse_message`], as [`Connection::recv`] does less the
/// acknowledgement.
pub fn parse_stream(bytes: &[u8], limits: &Limits) -> Result<Message> {
    let mut r = bytes;
    let body = read_message_bytes(&mut r, "stream", limits)?;
    parse_message(&body)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    #[test]
    fn tcp_header_matches_documented_bytes() {
        // YARP's protocol doc: tcp with acks is Y A 0xE4 0x1E 0 0 R P.
        assert_eq!(
            yarp_number(MAGIC_BASE + TCP_SPECIFIER + ACK_FLAG),
            [b'Y', b'A', 0xE4, 0x1E, 0, 0, b'R', b'P']
        );
        assert_eq!(
            yarp_number(MAGIC_BASE + TCP_SPECIFIER),
            [b'Y', b'A', 0x64, 0x1E, 0, 0, b'R', b'P']
        );
    }

    #[test]
    fn data_command_with_envelope_parses_back() {
        let mut bytes = data_command(Some("7 1700000000.25"), false);
        bytes.extend_from_slice(b"payload");
        let m = parse_message(&bytes).unwrap();
        assert_eq!(
            m.command,
            Command::Data {
                reply_wanted: false
            }
        );
        assert_eq!(m.envelope.as_deref(), Some("7 1700000000.25"));
        assert_eq!(m.payload, b"payload");
        let plain = data_command(None, true);
        assert_eq!(plain, [0, 0, 0, 0, b'~', b'd', 0, 1]);
    }

    #[test]
    fn connect_and_accept_exchange_a_message_over_loopback() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let server = std::thread::spawn(move || {
            let (s, _) = l.accept().unwrap();
            let mut c = Connection::accept(s, Limits::default()).unwrap();
            let name = c.sender_name.clone();
            let m = c.recv().unwrap();
            (name, m)
        });
        let mut c =
            Connection::connect(addr, "/test/out", Duration::from_secs(5), Limits::default())
                .unwrap();
        let body = bottle::encode(&[Value::Float64(1.5)]);
        c.send_data(Some("3 12.5"), &body).unwrap();
        let (name, m) = server.join().unwrap();
        assert_eq!(name, "/test/out");
        assert_eq!(m.envelope.as_deref(), Some("3 12.5"));
        assert_eq!(
            bottle::decode(&m.payload, &Limits::default()).unwrap().0,
            vec![Value::Float64(1.5)]
        );
    }

    #[test]
    fn a_streaming_sender_never_waits_for_a_receiver_that_stops_reading() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let (hung_tx, hung_rx) = std::sync::mpsc::channel();
        let server = std::thread::spawn(move || {
            let (s, _) = l.accept().unwrap();
            let mut c = Connection::accept(s, Limits::default()).unwrap();
            let first = c.recv().unwrap();
            // Hang: read nothing more, acknowledge nothing, keep the socket.
            hung_rx.recv().unwrap();
            (c.acks, first)
        });
        let mut c = Connection::connect_streaming(
            addr,
            "/test/command:o",
            Duration::from_secs(2),
            Limits::default(),
        )
        .unwrap();
        let body = bottle::encode(&[Value::Float64(0.5)]);
        let t0 = std::time::Instant::now();
        for _ in 0..100 {
            c.send_data(None, &body).unwrap();
        }
        let took = t0.elapsed();
        hung_tx.send(()).unwrap();
        let (acks, first) = server.join().unwrap();
        assert!(!acks, "the receiver was asked for acknowledgements");
        assert_eq!(
            bottle::decode(&first.payload, &Limits::default())
                .unwrap()
                .0,
            vec![Value::Float64(0.5)]
        );
        // With acknowledgements each send would wait its 2 s read timeout.
        assert!(took < Duration::from_millis(500), "100 sends took {took:?}");
    }

    #[test]
    fn a_hello_reads_back_and_a_foreign_or_lying_one_is_refused() {
        let mut bytes = hello_bytes(true, "/test/out");
        let h = read_hello(&mut bytes.as_slice(), "peer").unwrap();
        assert_eq!(
            h,
            Hello {
                acks: true,
                sender_name: "/test/out".into()
            }
        );
        assert!(
            !read_hello(&mut hello_bytes(false, "x").as_slice(), "peer")
                .unwrap()
                .acks
        );
        // An HTTP request is not a tcp header.
        assert!(read_hello(&mut &b"GET / HTTP/1.1\r\n"[..], "peer").is_err());
        // A name length beyond YARP's cap, and a name cut short.
        bytes[8..12].copy_from_slice(&100_000i32.to_le_bytes());
        assert!(read_hello(&mut bytes.as_slice(), "peer").is_err());
        let cut = hello_bytes(true, "/test/out");
        assert!(read_hello(&mut &cut[..cut.len() - 1], "peer").is_err());
    }

    #[test]
    fn a_text_reply_ends_at_its_end_line() {
        let reply =
            b"registration name /x ip 127.0.0.1 port 10002 type tcp\n*** end of message\nrest";
        assert_eq!(
            read_text_reply(&mut &reply[..], "peer").unwrap(),
            "registration name /x ip 127.0.0.1 port 10002 type tcp\n"
        );
        assert!(read_text_reply(&mut &b"no end line\n"[..], "peer").is_err());
    }

    #[test]
    fn oversized_and_bogus_indexes_are_rejected() {
        let limits = Limits {
            max_message_bytes: 1000,
            ..Limits::default()
        };
        let mut b = yarp_number(10).to_vec();
        b.extend_from_slice(&[1, 1, 255, 255, 255, 255, 255, 255, 255, 255]);
        b.extend_from_slice(&100_000i32.to_le_bytes());
        b.extend_from_slice(&0i32.to_le_bytes());
        assert!(parse_stream(&b, &limits).is_err());
        let mut b = yarp_number(11).to_vec();
        b.extend_from_slice(&[0; 20]);
        assert!(parse_stream(&b, &limits).is_err());
        assert!(parse_message(&[0, 0, 0, 0, b'x', b'd', 0, 1]).is_err());
        assert!(parse_message(&[50, 0, 0, 0, b'~', 0, 0, 1, b'd']).is_err());
    }

    /// Gives one byte a read, as a socket may.
    struct OneByte<'a>(&'a [u8]);

    impl Read for OneByte<'_> {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.0.len()).min(1);
            buf[..n].copy_from_slice(&self.0[..n]);
            self.0 = &self.0[n..];
            Ok(n)
        }
    }

    #[test]
    fn the_message_reader_reads_a_stream_the_same_in_pieces_or_whole() {
        let body = bottle::encode(&[Value::Float64(2.5)]);
        let mut stream = frame_message(&[&data_command(Some("1 2.5"), false), &body]);
        stream.extend(frame_message(&[&text_command("q")]));
        let limits = Limits::default();
        let mut whole = stream.as_slice();
        let mut pieces = OneByte(&stream);
        for _ in 0..2 {
            let a = read_message_bytes(&mut whole, "peer", &limits).unwrap();
            let b = read_message_bytes(&mut pieces, "peer", &limits).unwrap();
            assert_eq!(a, b);
        }
        assert!(whole.is_empty() && pieces.0.is_empty());
        let m = parse_stream(&stream, &limits).unwrap();
        assert_eq!(m.envelope.as_deref(), Some("1 2.5"));
        assert_eq!(m.payload, body);
    }

    #[test]
    fn the_message_reader_refuses_what_cannot_be_framed() {
        let limits = Limits {
            max_blocks: 4,
            ..Limits::default()
        };
        let read = |b: &[u8]| read_message_bytes(&mut OneByte(b), "peer", &limits);
        // A body shorter than its index says.
        let full = frame_message(&[&text_command("q")]);
        let cut = read(&full[..full.len() - 1]).unwrap_err();
        assert!(
            matches!(&cut, YarpError::Io { source, .. }
                if source.kind() == std::io::ErrorKind::UnexpectedEof),
            "{cut}"
        );
        assert!(matches!(
            read(&message_index(&[1, 2, 3, 4])),
            Err(YarpError::TooLarge { got: 5, .. })
        ));
        assert!(matches!(
            read(&message_index(&[8, -1])),
            Err(YarpError::Malformed(_))
        ));
        let mut index = message_index(&[8]);
        index[2] = 11;
        assert!(matches!(read(&index), Err(YarpError::Malformed(_))));
    }

    #[test]
    fn a_message_that_cannot_be_framed_breaks_the_receiving_connection() {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        let server = std::thread::spawn(move || {
            let (s, _) = l.accept().unwrap();
            let mut c = Connection::accept(s, Limits::default()).unwrap();
            let first = c.recv().map(|_| ());
            (first, c.is_broken())
        });
        let mut c =
            Connection::connect(addr, "/test/out", Duration::from_secs(5), Limits::default())
                .unwrap();
        c.write_all(&message_index(&[-1])).unwrap();
        let (first, broken) = server.join().unwrap();
        assert!(matches!(first, Err(YarpError::Malformed(_))), "{first:?}");
        assert!(broken);
    }
}
