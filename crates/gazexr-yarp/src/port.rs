//! Ports: a registered input port that other YARP ports connect to and
//! stream into, and a helper to open an outgoing connection by name.
//!
//! An [`InputPort`] listens on a TCP socket, registers itself with the name
//! server, and runs one thread per incoming connection (named for the
//! port). Each received message goes to a channel; a connection that sends
//! something malformed is dropped, its reason logged and kept in
//! [`InputPort::drop_reasons`], and the port goes on serving the others.

use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::bottle::{self, Value};
use super::name::NameServer;
use super::wire::{Command, Connection};
use super::{error_chain, Limits, Result, YarpError};

/// One message received on an input port.
#[derive(Debug, Clone)]
pub struct Received {
    /// The sender's port name.
    pub from: String,
    pub envelope: Option<String>,
    pub payload: Vec<u8>,
    /// When it was read off the socket.
    pub received: Instant,
}

const MAX_DROP_REASONS: usize = 32;
/// Most messages waiting for the reader; more are dropped (a reader that
/// stalls must not let a peer grow our memory: 32 camera images of
/// 1024x768 are 75 MB).
const MAX_QUEUED: usize = 32;
/// Most connections served at once; more are refused.
const MAX_CONNECTIONS: usize = 32;

struct Shared {
    stop: AtomicBool,
    connections: AtomicUsize,
    /// Messages dropped because the reader was behind.
    dropped: AtomicUsize,
    drop_reasons: Mutex<Vec<String>>,
    streams: Mutex<Vec<TcpStream>>,
}

impl Shared {
    fn note_drop(&self, port: &str, reason: String) {
        log::warn!("{port}: dropped a connection: {reason}");
        if let Ok(mut v) = self.drop_reasons.lock() {
            if v.len() >= MAX_DROP_REASONS {
                v.remove(0);
            }
            v.push(reason);
        }
    }
}

/// A named input port.
pub struct InputPort {
    name: String,
    addr: SocketAddr,
    ns: NameServer,
    rx: Receiver<Received>,
    shared: Arc<Shared>,
    accept_thread: Option<JoinHandle<()>>,
}

impl InputPort {
    /// Open `name`, listening on `host` (e.g. `127.0.0.1`), and register it.
    pub fn open(ns: &NameServer, name: &str, host: IpAddr, limits: Limits) -> Result<InputPort> {
        let listener =
            TcpListener::bind((host, 0)).map_err(|e| YarpError::io(format!("{host}:0"), e))?;
        let addr = listener
            .local_addr()
            .map_err(|e| YarpError::io(format!("{host}:0"), e))?;
        ns.register(name, &host.to_string(), addr.port(), "tcp")?;
        let (tx, rx) = mpsc::sync_channel(MAX_QUEUED);
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            connections: AtomicUsize::new(0),
            dropped: AtomicUsize::new(0),
            drop_reasons: Mutex::new(Vec::new()),
            streams: Mutex::new(Vec::new()),
        });
        let thread_shared = shared.clone();
        let port_name = name.to_string();
        let accept_thread = std::thread::Builder::new()
            .name(format!("yarp-accept {name}"))
            .spawn(move || accept_loop(listener, port_name, tx, thread_shared, limits))
            .map_err(|e| YarpError::io(name, e))?;
        Ok(InputPort {
            name: name.to_string(),
            addr,
            ns: ns.clone(),
            rx,
            shared,
            accept_thread: Some(accept_thread),
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Ask the output port `source` to connect to this port (what
    /// `yarp connect SOURCE THIS` does).
    pub(crate) fn connect_from(&self, source: &str) -> Result<()> {
        connect_ports(&self.ns, source, &self.name)
    }

    /// The next message, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<Received> {
        match self.rx.recv_timeout(timeout) {
            Ok(m) => Some(m),
            Err(RecvTimeoutError::Timeout) | Err(RecvTimeoutError::Disconnected) => None,
        }
    }

    /// Every message already waiting.
    pub fn drain(&self) -> Vec<Received> {
        self.rx.try_iter().collect()
    }

    /// Why recent connections were dropped (newest last).
    pub fn drop_reasons(&self) -> Vec<String> {
        self.shared
            .drop_reasons
            .lock()
            .map(|v| v.clone())
            .unwrap_or_default()
    }
}

impl Drop for InputPort {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Ok(streams) = self.shared.streams.lock() {
            for s in streams.iter() {
                let _ = s.shutdown(std::net::Shutdown::Both);
            }
        }
        // Wake the accept loop.
        let _ = TcpStream::connect_timeout(&self.addr, Duration::from_millis(200));
        if let Some(t) = self.accept_thread.take() {
            let _ = t.join();
        }
        if let Err(e) = self.ns.unregister(&self.name) {
            log::warn!("{}: could not unregister: {}", self.name, error_chain(&e));
        }
    }
}

fn accept_loop(
    listener: TcpListener,
    port: String,
    tx: SyncSender<Received>,
    shared: Arc<Shared>,
    limits: Limits,
) {
    for stream in listener.incoming() {
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        let stream = match stream {
            Ok(s) => s,
            Err(e) => {
                log::warn!("{port}: accept failed: {e}");
                continue;
            }
        };
        if shared.connections.load(Ordering::SeqCst) >= MAX_CONNECTIONS {
            shared.note_drop(
                &port,
                format!("refused a connection: {MAX_CONNECTIONS} are open already"),
            );
            continue;
        }
        if let Ok(clone) = stream.try_clone() {
            if let Ok(mut v) = shared.streams.lock() {
                v.retain(|s| s.peer_addr().is_ok());
                v.push(clone);
            }
        }
        shared.connections.fetch_add(1, Ordering::SeqCst);
        let (tx, conn_shared, port2) = (tx.clone(), shared.clone(), port.clone());
        let spawned = std::thread::Builder::new()
            .name(format!("yarp-in {port}"))
            .spawn(move || {
                if let Err(e) = serve_connection(stream, &tx, &conn_shared, limits) {
                    if !conn_shared.stop.load(Ordering::SeqCst) {
                        conn_shared.note_drop(&port2, error_chain(&e));
                    }
                }
                conn_shared.connections.fetch_sub(1, Ordering::SeqCst);
            });
        if let Err(e) = spawned {
            shared.connections.fetch_sub(1, Ordering::SeqCst);
            log::warn!("{port}: cannot start a connection thread: {e}");
        }
    }
}

/// Serve one incoming connection until it closes or misbehaves.
fn serve_connection(
    stream: TcpStream,
    tx: &SyncSender<Received>,
    shared: &Shared,
    limits: Limits,
) -> Result<()> {
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .map_err(|e| YarpError::io("incoming", e))?;
    let mut c = Connection::accept(stream, limits)?;
    // Streams may pause for long; only the header had to be prompt.
    c.set_read_timeout(None)?;
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        let m = match c.recv() {
            Ok(m) => m,
            Err(YarpError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::UnexpectedEof =>
            {
                return Ok(()); // the sender went away
            }
            Err(e) => return Err(e),
        };
        match m.command {
            Command::Data { .. } => {
                let r = Received {
                    from: c.sender_name.clone(),
                    envelope: m.envelope,
                    payload: m.payload,
                    received: Instant::now(),
                };
                match tx.try_send(r) {
                    Ok(()) => {}
                    Err(TrySendError::Full(_)) => {
                        if shared.dropped.fetch_add(1, Ordering::SeqCst) == 0 {
                            log::warn!(
                                "{}: the reader is behind; dropping messages",
                                c.sender_name
                            );
                        }
                    }
                    Err(TrySendError::Disconnected(_)) => return Ok(()), // the port was closed
                }
            }
            Command::Other(ref t) if t == "q" => return Ok(()),
            Command::Admin | Command::Other(_) => {
                log::debug!(
                    "ignoring port command {:?} from {}",
                    m.command,
                    c.sender_name
                );
            }
        }
    }
}

/// Connect to the port `name` for our own messages, with acknowledgements
/// (RPC, port commands).
pub fn open_connection(
    ns: &NameServer,
    name: &str,
    from: &str,
    timeout: Duration,
) -> Result<Connection> {
    let addr = lookup(ns, name)?;
    Connection::connect(addr, from, timeout, ns.limits)
}

/// Connect to the port `name` to stream into it without acknowledgements
/// (`fast_tcp`): a peer that stops reading cannot stall our sends.
pub(crate) fn open_streaming(
    ns: &NameServer,
    name: &str,
    from: &str,
    timeout: Duration,
) -> Result<Connection> {
    let addr = lookup(ns, name)?;
    Connection::connect_streaming(addr, from, timeout, ns.limits)
}

fn lookup(ns: &NameServer, name: &str) -> Result<std::net::SocketAddr> {
    let contact = ns.query(name)?;
    if contact.carrier != "tcp" && contact.carrier != "fast_tcp" {
        log::debug!(
            "{name} registered with carrier {}; talking tcp to it",
            contact.carrier
        );
    }
    contact.socket_addr()
}

/// Ask port `source` to connect its output to `target` (both by name), as
/// `yarp connect` does: an administrative `[add] TARGET` to the source,
/// answered with `0 "message"` on success.
pub(crate) fn connect_ports(ns: &NameServer, source: &str, target: &str) -> Result<()> {
    admin_call(ns, source, "add", target)
}

fn admin_call(ns: &NameServer, source: &str, verb: &str, target: &str) -> Result<()> {
    let mut c = open_connection(ns, source, "external", ns.timeout)?;
    let reply = c.admin(&[Value::vocab(verb), Value::str(target)])?;
    c.close();
    match reply.first().and_then(Value::as_i64) {
        Some(0) => Ok(()),
        _ => Err(YarpError::Remote(format!(
            "{source} refused [{verb}] {target}: {}",
            bottle::to_text(&reply)
        ))),
    }
}
