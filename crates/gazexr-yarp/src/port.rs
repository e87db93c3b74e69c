//! Ports: a registered input port that other YARP ports connect to and
//! stream into, and a helper to open an outgoing connection by name.
//!
//! An [`InputPort`] listens on a TCP socket, registers itself with the name
//! server, and runs one thread per incoming connection (named for the
//! port). Each received message goes to a bounded queue that keeps the
//! newest; a connection that sends something malformed is dropped, its
//! reason logged and kept in [`InputPort::drop_reasons`], and the port goes
//! on serving the others.
//!
//! Against peers that do not play by the rules: a connection that ends
//! gives back its slot and descriptors at once; one that has not sent a
//! whole message within 2 s of connecting is cut off; with every slot
//! taken, the connection silent longest (at least 1 s) makes way for a new
//! one; a failing `accept` backs off (up to 1 s) instead of spinning.

use std::collections::VecDeque;
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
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
    /// Which connection brought it (see [`InputPort::is_connected`]).
    pub connection: u64,
    /// Where that connection came from (names are the sender's say; the
    /// address is the one thing it cannot choose freely).
    pub peer_ip: Option<IpAddr>,
    /// When that connection was accepted.
    pub connected: Instant,
}

const MAX_DROP_REASONS: usize = 32;
/// Most messages waiting for the reader; when full, the oldest goes (a
/// reader that stalls must not let a peer grow our memory: 32 camera
/// images of 1024x768 are 75 MB, and the newest message is the one wanted).
const MAX_QUEUED: usize = 32;
/// Most connections served at once.
const MAX_CONNECTIONS: usize = 32;
/// A new connection must send its header and one whole message within this
/// (a deadline, not a per-read timeout: a peer that drips bytes is cut off too).
const FIRST_MESSAGE_DEADLINE: Duration = Duration::from_secs(2);
/// With every slot taken, a connection silent for this long makes way for a new one.
const IDLE_EVICT_AFTER: Duration = Duration::from_secs(1);
/// How often the accept loop looks for new connections and expired deadlines.
const POLL: Duration = Duration::from_millis(20);
/// Longest wait after a failed `accept` (out of descriptors, ...); it doubles up to this.
const MAX_ACCEPT_BACKOFF: Duration = Duration::from_secs(1);

/// One served connection, as the accept loop sees it.
struct Slot {
    id: u64,
    /// A handle on its socket, to cut it off; dropped with the slot.
    stream: TcpStream,
    /// Until its first whole message; `None` after it.
    deadline: Option<Instant>,
    last_message: Instant,
    /// Sent a whole message (a patient port's slots have no deadline to say so).
    spoke: bool,
    /// Cut off by the accept loop (its thread has yet to end).
    cut_off: bool,
}

/// Answers a remote procedure call: the command Bottle in, the reply out.
pub type RpcHandler = Arc<dyn Fn(&[Value]) -> Vec<Value> + Send + Sync>;

/// What a port answers: every call (an RPC port), or only the data
/// messages that want a reply (an answering data port); neither by default.
#[derive(Default)]
struct Handlers {
    rpc: Option<RpcHandler>,
    answer: Option<RpcHandler>,
    admin: Option<RpcHandler>,
}

impl Handlers {
    fn rpc(handler: RpcHandler) -> Self {
        Self {
            rpc: Some(handler),
            ..Self::default()
        }
    }

    fn answering(answer: RpcHandler) -> Self {
        Self {
            answer: Some(answer),
            ..Self::default()
        }
    }

    fn admin(admin: RpcHandler) -> Self {
        Self {
            admin: Some(admin),
            ..Self::default()
        }
    }
}

struct Shared {
    stop: AtomicBool,
    /// For a port that answers calls ([`InputPort::open_rpc`]).
    rpc: Option<RpcHandler>,
    /// For a data port that also answers the messages that want a reply
    /// ([`InputPort::open_answering`]).
    answer: Option<RpcHandler>,
    /// For a port that answers administrative Bottles (`[add] /target`)
    /// itself: an output port ([`InputPort::open_admin`]).
    admin: Option<RpcHandler>,
    /// No first-message deadline, no read timeout: its peers may be silent
    /// for long (an RPC caller, a label writer); idle ones still make way.
    patient: bool,
    /// Messages dropped because the reader was behind.
    dropped: AtomicUsize,
    drop_reasons: Mutex<Vec<String>>,
    /// Connections dropped, for the log's counts.
    drops: gazexr_sync::Throttle,
    slots: Mutex<Vec<Slot>>,
    /// The reader's queue (newest last; the oldest goes when full).
    queue: Mutex<VecDeque<Received>>,
    /// The most bytes of payload the queue holds (`Limits::max_queued_bytes`).
    max_queued_bytes: usize,
    arrived: Condvar,
}

impl Shared {
    fn note_drop(&self, port: &str, reason: String) {
        if let Some(n) = self.drops.note() {
            log::warn!("{port}: dropped a connection ({n} so far): {reason}");
        }
        if let Ok(mut v) = self.drop_reasons.lock() {
            if v.len() >= MAX_DROP_REASONS {
                v.remove(0);
            }
            v.push(reason);
        }
    }

    fn slots(&self) -> std::sync::MutexGuard<'_, Vec<Slot>> {
        self.slots.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn new(handlers: Handlers, patient: bool, max_queued_bytes: usize) -> Shared {
        Shared {
            stop: AtomicBool::new(false),
            patient: patient || handlers.rpc.is_some(),
            rpc: handlers.rpc,
            answer: handlers.answer,
            admin: handlers.admin,
            dropped: AtomicUsize::new(0),
            drop_reasons: Mutex::new(Vec::new()),
            drops: gazexr_sync::Throttle::new(),
            slots: Mutex::new(Vec::new()),
            queue: Mutex::new(VecDeque::with_capacity(MAX_QUEUED)),
            max_queued_bytes,
            arrived: Condvar::new(),
        }
    }

    /// A message for the reader; with the queue full (in messages or in
    /// bytes) old ones are dropped, never the new one: the oldest of the
    /// connection that holds the most, so that a peer flooding the port
    /// pushes out its own messages, not the expected sender's. How many went.
    fn push(&self, message: Received) -> usize {
        let mut queue = self.queue.lock().unwrap_or_else(|p| p.into_inner());
        let mut bytes =
            message.payload.len() + queue.iter().map(|m| m.payload.len()).sum::<usize>();
        let mut dropped = 0;
        while queue.len() >= MAX_QUEUED || (bytes > self.max_queued_bytes && !queue.is_empty()) {
            let Some(i) = heaviest_senders_oldest(&queue, &message) else {
                break;
            };
            let Some(gone) = queue.remove(i) else {
                break;
            };
            bytes -= gone.payload.len();
            dropped += 1;
        }
        queue.push_back(message);
        self.arrived.notify_one();
        dropped
    }

    /// A whole message from connection `id`; whether it was its first.
    fn heard(&self, id: u64) -> bool {
        let mut slots = self.slots();
        let Some(slot) = slots.iter_mut().find(|s| s.id == id) else {
            return false;
        };
        slot.last_message = Instant::now();
        slot.spoke = true;
        slot.deadline.take().is_some()
    }
}

/// Where in `queue` the oldest message of the connection holding the most
/// lies (bytes, and a little per message), counting `incoming` for its own.
fn heaviest_senders_oldest(queue: &VecDeque<Received>, incoming: &Received) -> Option<usize> {
    const PER_MESSAGE: usize = 64;
    let weight = |id: u64| {
        let own = if incoming.connection == id {
            incoming.payload.len() + PER_MESSAGE
        } else {
            0
        };
        own + queue
            .iter()
            .filter(|m| m.connection == id)
            .map(|m| m.payload.len() + PER_MESSAGE)
            .sum::<usize>()
    };
    let heaviest = queue
        .iter()
        .map(|m| m.connection)
        .max_by_key(|&id| weight(id))?;
    queue.iter().position(|m| m.connection == heaviest)
}

/// A named input port.
pub struct InputPort {
    name: String,
    addr: SocketAddr,
    ns: NameServer,
    shared: Arc<Shared>,
    accept_thread: Option<JoinHandle<()>>,
}

impl InputPort {
    /// Open `name`, listening on `host` (e.g. `127.0.0.1`), and register it.
    pub fn open(ns: &NameServer, name: &str, host: IpAddr, limits: Limits) -> Result<InputPort> {
        Self::open_with(ns, name, host, limits, Handlers::default(), false)
    }

    /// A port whose writers may connect long before their first message
    /// and stay silent between messages (labels, written when they change):
    /// no first-message deadline; with every slot taken the connection
    /// silent longest makes way.
    pub fn open_patient(
        ns: &NameServer,
        name: &str,
        host: IpAddr,
        limits: Limits,
    ) -> Result<InputPort> {
        Self::open_with(ns, name, host, limits, Handlers::default(), true)
    }

    /// A port that answers each call (`yarp rpc NAME`, a thrift client)
    /// with `handler`'s reply. Its connections have no first-message
    /// deadline (an interactive `yarp rpc` waits for its user); with every
    /// slot taken the one silent longest still makes way.
    pub fn open_rpc(
        ns: &NameServer,
        name: &str,
        host: IpAddr,
        limits: Limits,
        handler: RpcHandler,
    ) -> Result<InputPort> {
        Self::open_with(ns, name, host, limits, Handlers::rpc(handler), true)
    }

    /// A data port (its messages are read from the queue, with the
    /// first-message deadline of [`Self::open`]) that also answers each
    /// message wanting a reply with `answer`'s reply, such as a protocol's
    /// hello; such a message is queued too.
    pub fn open_answering(
        ns: &NameServer,
        name: &str,
        host: IpAddr,
        limits: Limits,
        answer: RpcHandler,
    ) -> Result<InputPort> {
        Self::open_with(ns, name, host, limits, Handlers::answering(answer), false)
    }

    /// A port that takes no data but answers the administrative Bottles
    /// sent to it (`yarp connect`'s `[add] /target`, `[list] [out]`) with
    /// `admin`'s reply: the listening side of an output port.
    pub(crate) fn open_admin(
        ns: &NameServer,
        name: &str,
        host: IpAddr,
        limits: Limits,
        admin: RpcHandler,
    ) -> Result<InputPort> {
        Self::open_with(ns, name, host, limits, Handlers::admin(admin), false)
    }

    fn open_with(
        ns: &NameServer,
        name: &str,
        host: IpAddr,
        limits: Limits,
        handlers: Handlers,
        patient: bool,
    ) -> Result<InputPort> {
        let listener =
            TcpListener::bind((host, 0)).map_err(|e| YarpError::io(format!("{host}:0"), e))?;
        let addr = listener
            .local_addr()
            .map_err(|e| YarpError::io(format!("{host}:0"), e))?;
        // Non-blocking, so the loop also runs the deadlines and sees `stop`.
        listener
            .set_nonblocking(true)
            .map_err(|e| YarpError::io(format!("{host}:0"), e))?;
        let advertised = if host.is_unspecified() {
            log::warn!(
                "{name} listens on all interfaces ({host}): anyone who can reach this machine \
                 can connect, and YARP authenticates nothing (README, Safety)"
            );
            ns.local_ip_toward().unwrap_or(host)
        } else {
            host
        };
        ns.register(name, &advertised.to_string(), addr.port(), "tcp")?;
        let shared = Arc::new(Shared::new(handlers, patient, limits.max_queued_bytes));
        let thread_shared = shared.clone();
        let port_name = name.to_string();
        let accept_thread = std::thread::Builder::new()
            .name(format!("yarp-accept {name}"))
            .spawn(move || accept_loop(listener, port_name, thread_shared, limits))
            .map_err(|e| YarpError::io(name, e))?;
        Ok(InputPort {
            name: name.to_string(),
            addr,
            ns: ns.clone(),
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
        let queue = self.shared.queue.lock().unwrap_or_else(|p| p.into_inner());
        let (mut queue, _) = self
            .shared
            .arrived
            .wait_timeout_while(queue, timeout, |q| q.is_empty())
            .unwrap_or_else(|p| p.into_inner());
        queue.pop_front()
    }

    /// Every message already waiting, oldest first.
    pub fn drain(&self) -> Vec<Received> {
        let mut queue = self.shared.queue.lock().unwrap_or_else(|p| p.into_inner());
        queue.drain(..).collect()
    }

    /// Connections served now.
    pub fn connections(&self) -> usize {
        self.shared.slots().len()
    }

    /// Whether connection `id` (a [`Received::connection`]) is still open.
    pub fn is_connected(&self, id: u64) -> bool {
        self.shared.slots().iter().any(|s| s.id == id)
    }

    /// Messages dropped so far because the reader was behind (the oldest go first).
    pub fn dropped(&self) -> usize {
        self.shared.dropped.load(Ordering::SeqCst)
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
        for slot in self.shared.slots().iter() {
            let _ = slot.stream.shutdown(std::net::Shutdown::Both);
        }
        if let Some(t) = self.accept_thread.take() {
            let _ = t.join();
        }
        unregister_within(&self.ns, &self.name, UNREGISTER_WAIT);
    }
}

/// How long closing a port waits for the name server to take its name
/// back: a hung name server must not hold up an exit (Ctrl-C, giving way).
const UNREGISTER_WAIT: Duration = Duration::from_millis(300);

/// Unregisters `name` on a thread of its own, waiting at most `wait`; past
/// that the thread is left to finish or die with the process (the name
/// server drops a dead port's name when asked for it).
fn unregister_within(ns: &NameServer, name: &str, wait: Duration) {
    let (tx, rx) = std::sync::mpsc::channel();
    let (ns, owned) = (ns.clone(), name.to_owned());
    let spawned = std::thread::Builder::new()
        .name(format!("yarp-unregister {name}"))
        .spawn(move || {
            let _ = tx.send(ns.unregister(&owned));
        });
    if spawned.is_err() {
        log::warn!("{name}: could not unregister: no thread for it");
        return;
    }
    match rx.recv_timeout(wait) {
        Ok(Ok(())) => {}
        Ok(Err(e)) => log::warn!("{name}: could not unregister: {}", error_chain(&e)),
        Err(_) => log::warn!(
            "{name}: the name server did not take the name back within {} ms; going on",
            wait.as_millis()
        ),
    }
}

/// Accepts connections until the port closes: each gets a slot and a
/// thread; deadlines and idle evictions are enforced here; a failing
/// `accept` backs off instead of spinning.
fn accept_loop(listener: TcpListener, port: String, shared: Arc<Shared>, limits: Limits) {
    let mut next_id = 0u64;
    let mut backoff = POLL;
    while !shared.stop.load(Ordering::SeqCst) {
        enforce_deadlines(&shared, &port);
        match listener.accept() {
            Ok((stream, _)) => {
                next_id += 1;
                match admit(stream, next_id, &port, &shared, limits) {
                    Ok(()) => backoff = POLL,
                    // Out of descriptors for the slot's handle: as good as a
                    // failed accept, and backed off the same way.
                    Err(e) => {
                        log::warn!(
                            "{port}: accept failed: cannot keep the connection ({e}); \
                             retrying in {} ms",
                            backoff.as_millis()
                        );
                        std::thread::sleep(backoff);
                        backoff = (backoff * 2).min(MAX_ACCEPT_BACKOFF);
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::thread::sleep(POLL),
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => {
                log::warn!(
                    "{port}: accept failed ({e}); retrying in {} ms",
                    backoff.as_millis()
                );
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(MAX_ACCEPT_BACKOFF);
            }
        }
    }
}

/// Cuts off connections past their first-message deadline.
fn enforce_deadlines(shared: &Shared, port: &str) {
    let now = Instant::now();
    let mut late = 0;
    for slot in shared.slots().iter_mut() {
        if !slot.cut_off && slot.deadline.is_some_and(|d| now > d) {
            // Its thread sees the socket end and frees the slot.
            let _ = slot.stream.shutdown(std::net::Shutdown::Both);
            slot.cut_off = true;
            late += 1;
        }
    }
    if late > 0 {
        // Each connection's thread says why as it ends.
        log::debug!("{port}: cut off {late} connection(s) with no message in time");
    }
}

/// With every slot taken, cuts off the connection that has not yet sent a
/// message, else the one silent longest, if silent long enough; whether
/// it made room. (Lock order: slots, then drop reasons; never the other way.)
fn make_room(slots: &mut Vec<Slot>, now: Instant, port: &str, shared: &Shared) -> bool {
    let idlest = slots
        .iter()
        .enumerate()
        .filter(|(_, s)| now.duration_since(s.last_message) >= IDLE_EVICT_AFTER)
        .min_by_key(|(_, s)| (s.spoke, s.last_message))
        .map(|(i, _)| i);
    let Some(i) = idlest else {
        return false;
    };
    let evicted = slots.swap_remove(i);
    let _ = evicted.stream.shutdown(std::net::Shutdown::Both);
    let silent_s = now.duration_since(evicted.last_message).as_secs_f64();
    shared.note_drop(
        port,
        format!(
            "cut off the connection silent longest ({silent_s:.1} s) to make way: \
             {MAX_CONNECTIONS} are open"
        ),
    );
    true
}

/// Gives a new connection a slot (making room by cutting off the idlest
/// if every slot is taken and it has been silent long enough) and a thread;
/// an error where no descriptor is left for the slot's handle.
fn admit(
    stream: TcpStream,
    id: u64,
    port: &str,
    shared: &Arc<Shared>,
    limits: Limits,
) -> std::io::Result<()> {
    let _ = stream.set_nonblocking(false);
    let now = Instant::now();
    {
        let mut slots = shared.slots();
        // Checked under the lock `Drop` sweeps under: no slot is added after the sweep.
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        if slots.len() >= MAX_CONNECTIONS && !make_room(&mut slots, now, port, shared) {
            drop(slots);
            shared.note_drop(
                port,
                format!("refused a connection: {MAX_CONNECTIONS} are open and busy"),
            );
            return Ok(());
        }
        let handle = stream.try_clone()?;
        slots.push(Slot {
            id,
            stream: handle,
            deadline: (!shared.patient).then_some(now + FIRST_MESSAGE_DEADLINE),
            last_message: now,
            spoke: false,
            cut_off: false,
        });
    }
    let (conn_shared, port2) = (shared.clone(), port.to_owned());
    let spawned = std::thread::Builder::new()
        .name(format!("yarp-in {port}"))
        .spawn(move || serve_and_release(stream, id, &conn_shared, &port2, limits));
    if let Err(e) = spawned {
        shared.slots().retain(|s| s.id != id);
        log::warn!("{port}: cannot start a connection thread: {e}");
    }
    Ok(())
}

/// Serves connection `id`, then gives back its slot and says why it ended
/// where it did not end well.
fn serve_and_release(stream: TcpStream, id: u64, shared: &Shared, port: &str, limits: Limits) {
    let result = serve_connection(stream, id, shared, limits);
    // Its descriptor (and the slot's handle) go now.
    let late = {
        let mut slots = shared.slots();
        // Cut off, or failed (its read timed out) past the deadline without
        // a message; one that simply closed after a while is no drop.
        let late = slots.iter().any(|s| {
            s.id == id
                && (s.cut_off
                    || (result.is_err() && s.deadline.is_some_and(|d| Instant::now() >= d)))
        });
        slots.retain(|s| s.id != id);
        late
    };
    if shared.stop.load(Ordering::SeqCst) {
        return;
    }
    // Cut off by the accept loop or by its own read timeout, at the same
    // deadline: one reason either way.
    if late {
        shared.note_drop(
            port,
            format!(
                "cut off a connection: no whole message within {} s of connecting",
                FIRST_MESSAGE_DEADLINE.as_secs()
            ),
        );
    } else if let Err(e) = result {
        shared.note_drop(port, error_chain(&e));
    }
}

/// Serve one incoming connection until it closes, misbehaves or is cut off.
fn serve_connection(stream: TcpStream, id: u64, shared: &Shared, limits: Limits) -> Result<()> {
    let origin = Origin {
        id,
        peer_ip: stream.peer_addr().ok().map(|a| a.ip()),
        connected: Instant::now(),
    };
    // The accept loop enforces the first-message deadline; this only bounds
    // a single stalled read before it.
    stream
        .set_read_timeout(Some(FIRST_MESSAGE_DEADLINE))
        .map_err(|e| YarpError::io("incoming", e))?;
    // Acknowledgements and the hello's answer: a peer that stops reading
    // cannot block this thread for good.
    stream
        .set_write_timeout(Some(FIRST_MESSAGE_DEADLINE))
        .map_err(|e| YarpError::io("incoming", e))?;
    // `Network::connect` asks an output port over the `text_ack` carrier
    // (`CONNACK admin`), `yarp admin rpc` over `tcp`: both are answered.
    // `Network::exists` (and `yarp exists`) probes any port over
    // `text_ack`: a port without administrative calls welcomes it too,
    // answers its `[ver]` and refuses the rest.
    if let Some(ack) = super::output::text_header(&stream, FIRST_MESSAGE_DEADLINE)? {
        // `Network::exists` checks the version (`[ver]`); the rest is refused.
        let refuse: RpcHandler = Arc::new(|call: &[Value]| match call.first() {
            Some(v) if *v == Value::vocab("ver") => vec![
                Value::vocab("ver"),
                Value::Int32(1),
                Value::Int32(2),
                Value::Int32(3),
            ],
            _ => vec![Value::vocab("fail")],
        });
        let admin = shared.admin.as_ref().unwrap_or(&refuse);
        return super::output::serve_text_admin(stream, ack, admin, &|| {
            shared.heard(id);
        });
    }
    let mut c = match Connection::accept(stream, limits) {
        Ok(c) => c,
        // Closed before its hello was whole: YARP's tools probe a port so
        // before they use it (`yarp rpc`, `yarp write`); no drop to report.
        Err(YarpError::Io { source, .. }) if source.kind() == std::io::ErrorKind::UnexpectedEof => {
            return Ok(());
        }
        Err(e) => return Err(e),
    };
    if shared.patient {
        // Callers and writers may sit idle for long between messages.
        c.set_read_timeout(None)?;
    }
    if let Some(handler) = &shared.rpc {
        return serve_calls(&mut c, id, shared, handler, &limits);
    }
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        let m = match c.recv_for_reply() {
            Ok(m) => m,
            Err(YarpError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::UnexpectedEof =>
            {
                return Ok(()); // the sender went away
            }
            Err(e) => return Err(e),
        };
        match (&m.command, &shared.answer, &shared.admin) {
            (Command::Data { reply_wanted: true }, Some(answer), _) => {
                c.reply(&answer_to(answer, &m.payload, &limits))?;
            }
            // An administrative caller waits for its reply.
            (Command::Admin, _, Some(admin)) => {
                shared.heard(origin.id);
                c.reply(&answer_to(admin, &m.payload, &limits))?;
            }
            _ => c.ack()?,
        }
        match m.command {
            Command::Data { .. } => take_data(&mut c, &origin, shared, m)?,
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

/// Answers calls on an RPC port's connection until it closes: each data
/// message goes to the handler, and gets its reply where one is wanted;
/// port commands get only their acknowledgement. A payload that is not a Bottle gets `[fail]` and a
/// reason, and the connection goes on.
fn serve_calls(
    c: &mut Connection,
    id: u64,
    shared: &Shared,
    handler: &RpcHandler,
    limits: &Limits,
) -> Result<()> {
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        let m = match c.recv_for_reply() {
            Ok(m) => m,
            Err(YarpError::Io { source, .. })
                if source.kind() == std::io::ErrorKind::UnexpectedEof =>
            {
                return Ok(());
            }
            Err(e) => return Err(e),
        };
        shared.heard(id);
        match m.command {
            Command::Data { reply_wanted } => {
                let reply = answer_to(handler, &m.payload, limits);
                // A call sent without wanting a reply (`yarp write`) is
                // carried out all the same; only its answer goes unsent.
                if reply_wanted {
                    c.reply(&reply)?;
                } else {
                    c.ack()?;
                }
            }
            Command::Other(ref t) if t == "q" => {
                c.ack()?;
                return Ok(());
            }
            _ => c.ack()?,
        }
    }
}

/// `answer`'s reply to `payload`; `[fail]` and the reason for one that
/// is not a Bottle.
fn answer_to(answer: &RpcHandler, payload: &[u8], limits: &Limits) -> Vec<Value> {
    match bottle::decode(payload, limits) {
        Ok((command, _)) => answer(&command),
        Err(e) => vec![
            Value::vocab("fail"),
            Value::str(&format!("not a Bottle: {e}")),
        ],
    }
}

/// One data message from connection `id` into the reader's queue.
/// Which connection a message came by, and from where.
struct Origin {
    id: u64,
    peer_ip: Option<IpAddr>,
    connected: Instant,
}

fn take_data(
    c: &mut Connection,
    origin: &Origin,
    shared: &Shared,
    m: super::wire::Message,
) -> Result<()> {
    if shared.heard(origin.id) {
        // Streams may pause for long; only the first message had to be prompt.
        c.set_read_timeout(None)?;
    }
    let r = Received {
        from: c.sender_name.clone(),
        envelope: m.envelope,
        payload: m.payload,
        received: Instant::now(),
        connection: origin.id,
        peer_ip: origin.peer_ip,
        connected: origin.connected,
    };
    let dropped = shared.push(r);
    if dropped > 0 && shared.dropped.fetch_add(dropped, Ordering::SeqCst) == 0 {
        log::warn!(
            "{}: the reader is behind; dropping the oldest messages",
            c.sender_name
        );
    }
    Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    fn message(connection: u64, bytes: usize) -> Received {
        Received {
            from: format!("/peer{connection}"),
            envelope: None,
            payload: vec![0; bytes],
            received: Instant::now(),
            connection,
            peer_ip: None,
            connected: Instant::now(),
        }
    }

    /// A flood from one connection pushes out its own messages: the
    /// expected sender's newest stays queued.
    #[test]
    fn a_full_queue_drops_the_floods_messages_not_the_heads() {
        let shared = Shared::new(Handlers::default(), false, usize::MAX);
        shared.push(message(1, 100)); // the head
        for _ in 0..1000 {
            shared.push(message(2, 100)); // the flood
        }
        let queue = shared.queue.lock().unwrap();
        assert_eq!(queue.len(), MAX_QUEUED);
        assert_eq!(queue.iter().filter(|m| m.connection == 1).count(), 1);
        // With the head sending again, its older message is what goes first
        // only once it holds the most.
        drop(queue);
        for _ in 0..40 {
            shared.push(message(1, 100));
        }
        let queue = shared.queue.lock().unwrap();
        let head = queue.iter().filter(|m| m.connection == 1).count();
        assert!(
            (15..=17).contains(&head),
            "the head holds {head} of {MAX_QUEUED}"
        );
    }

    #[test]
    fn the_byte_budget_takes_from_the_heaviest_sender() {
        let shared = Shared::new(Handlers::default(), false, 1000);
        shared.push(message(1, 100));
        shared.push(message(2, 800));
        // 100 + 800 + 300 > 1000: the 800-byte sender's message goes.
        assert_eq!(shared.push(message(1, 300)), 1);
        let queue = shared.queue.lock().unwrap();
        let left: Vec<(u64, usize)> = queue
            .iter()
            .map(|m| (m.connection, m.payload.len()))
            .collect();
        assert_eq!(left, [(1, 100), (1, 300)]);
    }
}
