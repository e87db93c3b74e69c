//! A small user-space UDP impairment proxy, for tests and the bench on a
//! machine without netem: clients send to its listening address, it sends
//! on to the upstream address (from a socket of its own) and the answers
//! back to the client heard last, each way through an [`Impairment`]:
//! random loss (seeded), a bandwidth cap as a token bucket in front of a
//! bounded queue (over it, the newest packet is dropped, as a router's
//! tail drop), then a one-way delay with jitter.
//!
//! Three threads: one reading each socket, one scheduler that owns the
//! queues and the random numbers and sends when each packet is due.
//! [`ImpairmentProxy::stop`] (or drop) ends them within about 20 ms.

use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering as AtomicOrdering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

/// How often the threads look at the stop flag.
const STOP_CHECK: Duration = Duration::from_millis(20);

/// What one direction of the path does to packets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Impairment {
    /// One-way delay added to every packet.
    pub delay: Duration,
    /// A further delay, uniform in `[0, jitter]`, per packet.
    pub jitter: Duration,
    /// Whether jitter may let a packet overtake an earlier one; false: a
    /// packet waits for the one before (a path of one queue).
    pub reorder: bool,
    /// The chance that a packet is lost, in [0, 1].
    pub loss: f64,
    /// The bottleneck's rate; `None`: no cap.
    pub rate_bits_s: Option<f64>,
    /// Bytes the token bucket holds: a burst this large leaves at once.
    pub burst_bytes: usize,
    /// Bytes the bottleneck's queue holds; a packet that would overfill it
    /// is dropped.
    pub queue_bytes: usize,
    /// The chance that a packet that got through is delivered again
    /// [`Impairment::replay_after`] later: someone on the path replaying
    /// what they saw (or a path that duplicates).
    pub replay: f64,
    pub replay_after: Duration,
}

impl Default for Impairment {
    /// A perfect path (no delay, no loss, no cap).
    fn default() -> Self {
        Self {
            delay: Duration::ZERO,
            jitter: Duration::ZERO,
            reorder: false,
            loss: 0.0,
            rate_bits_s: None,
            burst_bytes: 3000,
            queue_bytes: 256 * 1024,
            replay: 0.0,
            replay_after: Duration::from_millis(50),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProxyConfig {
    /// Client to upstream (the viewer's hellos, under the video link).
    pub to_upstream: Impairment,
    /// Upstream to client (the frames).
    pub to_client: Impairment,
    /// Seeds the loss and jitter of both directions.
    pub seed: u64,
}

impl ProxyConfig {
    /// The same impairment both ways.
    pub fn symmetric(impairment: Impairment, seed: u64) -> Self {
        Self {
            to_upstream: impairment,
            to_client: impairment,
            seed,
        }
    }
}

/// What happened to one direction's packets.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DirectionCounts {
    pub received: u64,
    pub forwarded: u64,
    pub bytes_forwarded: u64,
    /// Lost at random.
    pub lost: u64,
    /// Dropped at the bottleneck: its queue was full.
    pub dropped_queue_full: u64,
    /// The most bytes the bottleneck's queue held.
    pub max_queued_bytes: usize,
    /// Delivered a second time ([`Impairment::replay`]).
    pub replayed: u64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProxyCounts {
    pub to_upstream: DirectionCounts,
    pub to_client: DirectionCounts,
    /// Answers from upstream before any client was heard, or from another
    /// address than upstream's: dropped.
    pub unroutable: u64,
}

/// A running proxy.
#[derive(Debug)]
pub struct ImpairmentProxy {
    listen_addr: SocketAddr,
    stop: Arc<AtomicBool>,
    counts: Arc<Mutex<ProxyCounts>>,
    threads: Vec<JoinHandle<()>>,
}

impl ImpairmentProxy {
    /// Listens on `listen` (port 0: any) and forwards to `upstream`.
    pub fn start(
        listen: SocketAddr,
        upstream: SocketAddr,
        config: ProxyConfig,
    ) -> io::Result<Self> {
        let client_side = UdpSocket::bind(listen)?;
        let upstream_local = SocketAddr::new(
            if upstream.ip().is_loopback() {
                listen.ip()
            } else {
                unspecified_like(upstream)
            },
            0,
        );
        let upstream_side = UdpSocket::bind(upstream_local)?;
        let listen_addr = client_side.local_addr()?;
        let stop = Arc::new(AtomicBool::new(false));
        let counts = Arc::new(Mutex::new(ProxyCounts::default()));
        let (tx, rx) = mpsc::channel();
        let threads = vec![
            spawn_reader(
                "proxy-client",
                client_side.try_clone()?,
                Way::ToUpstream,
                tx.clone(),
                &stop,
            )?,
            spawn_reader(
                "proxy-upstream",
                upstream_side.try_clone()?,
                Way::ToClient,
                tx,
                &stop,
            )?,
            {
                let scheduler = Scheduler::new(client_side, upstream_side, upstream, config, rx);
                let (stop, counts) = (stop.clone(), counts.clone());
                std::thread::Builder::new()
                    .name("proxy-scheduler".into())
                    .spawn(move || scheduler.run(&stop, &counts))?
            },
        ];
        Ok(Self {
            listen_addr,
            stop,
            counts,
            threads,
        })
    }

    /// Where clients send.
    pub fn listen_addr(&self) -> SocketAddr {
        self.listen_addr
    }

    pub fn counts(&self) -> ProxyCounts {
        *self.counts.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stops the threads; the final counts.
    pub fn stop(mut self) -> ProxyCounts {
        self.stop_threads();
        self.counts()
    }

    fn stop_threads(&mut self) {
        self.stop.store(true, AtomicOrdering::Relaxed);
        for thread in self.threads.drain(..) {
            if thread.join().is_err() {
                log::warn!("an impairment proxy thread panicked");
            }
        }
    }
}

impl Drop for ImpairmentProxy {
    fn drop(&mut self) {
        self.stop_threads();
    }
}

fn unspecified_like(addr: SocketAddr) -> std::net::IpAddr {
    match addr {
        SocketAddr::V4(_) => std::net::Ipv4Addr::UNSPECIFIED.into(),
        SocketAddr::V6(_) => std::net::Ipv6Addr::UNSPECIFIED.into(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Way {
    ToUpstream,
    ToClient,
}

/// A packet as read: which way, from where, its bytes, and when.
struct Arrival {
    way: Way,
    from: SocketAddr,
    bytes: Vec<u8>,
    at: Instant,
}

fn spawn_reader(
    name: &str,
    socket: UdpSocket,
    way: Way,
    tx: Sender<Arrival>,
    stop: &Arc<AtomicBool>,
) -> io::Result<JoinHandle<()>> {
    socket.set_read_timeout(Some(STOP_CHECK))?;
    let stop = stop.clone();
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            let mut buffer = vec![0u8; 65_536];
            while !stop.load(AtomicOrdering::Relaxed) {
                match socket.recv_from(&mut buffer) {
                    Ok((len, from)) => {
                        let bytes = buffer[..len].to_vec();
                        let at = Instant::now();
                        if tx
                            .send(Arrival {
                                way,
                                from,
                                bytes,
                                at,
                            })
                            .is_err()
                        {
                            return;
                        }
                    }
                    Err(e) if is_retry(&e) => {}
                    Err(e) => {
                        log::warn!("impairment proxy: reading stopped: {e}");
                        return;
                    }
                }
            }
        })
}

fn is_retry(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock
            | io::ErrorKind::TimedOut
            | io::ErrorKind::Interrupted
            | io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionReset
    )
}

/// A packet on its way, due at `at` (ordered soonest first).
struct Due {
    at: Instant,
    seq: u64,
    way: Way,
    bytes: Vec<u8>,
}

impl PartialEq for Due {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Due {}

impl PartialOrd for Due {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Due {
    fn cmp(&self, other: &Self) -> Ordering {
        // Reversed: the binary heap's top is the soonest.
        (other.at, other.seq).cmp(&(self.at, self.seq))
    }
}

/// One direction's bottleneck and delay.
struct Lane {
    impairment: Impairment,
    rng: StdRng,
    tokens_bytes: f64,
    refilled: Instant,
    queue: VecDeque<Vec<u8>>,
    queued_bytes: usize,
    last_due: Option<Instant>,
    counts: DirectionCounts,
}

impl Lane {
    fn new(impairment: Impairment, seed: u64, now: Instant) -> Self {
        Self {
            impairment,
            rng: StdRng::seed_from_u64(seed),
            tokens_bytes: impairment.burst_bytes as f64,
            refilled: now,
            queue: VecDeque::new(),
            queued_bytes: 0,
            last_due: None,
            counts: DirectionCounts::default(),
        }
    }

    /// A packet arrives: lost, queued, dropped at a full queue, or on its
    /// way at once (no cap).
    fn admit(&mut self, bytes: Vec<u8>, now: Instant) -> Option<(Instant, Vec<u8>)> {
        self.counts.received += 1;
        if self.rng.random::<f64>() < self.impairment.loss {
            self.counts.lost += 1;
            return None;
        }
        if self.impairment.rate_bits_s.is_none() {
            return Some((self.due_after(now), bytes));
        }
        if self.queued_bytes + bytes.len() > self.impairment.queue_bytes {
            self.counts.dropped_queue_full += 1;
            return None;
        }
        self.queued_bytes += bytes.len();
        self.counts.max_queued_bytes = self.counts.max_queued_bytes.max(self.queued_bytes);
        self.queue.push_back(bytes);
        None
    }

    /// The packets that leave the bottleneck by `now`, each with when it is
    /// due at the far end; and when the next one may leave.
    fn release(&mut self, now: Instant, out: &mut Vec<(Instant, Vec<u8>)>) -> Option<Instant> {
        let rate_bytes_s = self.impairment.rate_bits_s? / 8.0;
        let burst = self.impairment.burst_bytes as f64;
        // A packet's arrival time can be older than the last release: the
        // bucket's clock never runs back.
        let now = now.max(self.refilled);
        let elapsed_s = now.duration_since(self.refilled).as_secs_f64();
        self.tokens_bytes = (self.tokens_bytes + elapsed_s * rate_bytes_s).min(burst);
        self.refilled = now;
        while let Some(front) = self.queue.front() {
            // A packet larger than the bucket leaves once it is full.
            let need = (front.len() as f64).min(burst);
            if self.tokens_bytes < need {
                let wait_s = (need - self.tokens_bytes) / rate_bytes_s.max(1.0);
                return Some(now + Duration::from_secs_f64(wait_s));
            }
            let bytes = self.queue.pop_front()?;
            self.tokens_bytes -= bytes.len() as f64;
            self.queued_bytes -= bytes.len();
            out.push((self.due_after(now), bytes));
        }
        None
    }

    /// When a packet leaving the bottleneck at `now` reaches the far end.
    fn due_after(&mut self, now: Instant) -> Instant {
        let jitter_s = self.impairment.jitter.as_secs_f64() * self.rng.random::<f64>();
        let mut at = now + self.impairment.delay + Duration::from_secs_f64(jitter_s);
        if !self.impairment.reorder {
            at = self.last_due.map_or(at, |last| at.max(last));
        }
        self.last_due = Some(at);
        at
    }
}

/// Owns the sockets for sending, both lanes and the packets on their way.
struct Scheduler {
    client_side: UdpSocket,
    upstream_side: UdpSocket,
    upstream: SocketAddr,
    client: Option<SocketAddr>,
    to_upstream: Lane,
    to_client: Lane,
    on_the_way: BinaryHeap<Due>,
    next_seq: u64,
    unroutable: u64,
    arrivals: Receiver<Arrival>,
}

impl Scheduler {
    fn new(
        client_side: UdpSocket,
        upstream_side: UdpSocket,
        upstream: SocketAddr,
        config: ProxyConfig,
        arrivals: Receiver<Arrival>,
    ) -> Self {
        let now = Instant::now();
        Self {
            client_side,
            upstream_side,
            upstream,
            client: None,
            to_upstream: Lane::new(config.to_upstream, config.seed, now),
            to_client: Lane::new(config.to_client, config.seed ^ 0x5eed, now),
            on_the_way: BinaryHeap::new(),
            next_seq: 0,
            unroutable: 0,
            arrivals,
        }
    }

    fn run(mut self, stop: &AtomicBool, counts: &Mutex<ProxyCounts>) {
        let mut released = Vec::new();
        while !stop.load(AtomicOrdering::Relaxed) {
            let now = Instant::now();
            let mut next = None;
            for way in [Way::ToUpstream, Way::ToClient] {
                let lane = self.lane(way);
                let at = lane.release(now, &mut released);
                next = earliest(next, at);
                for (at, bytes) in released.drain(..) {
                    self.push_due(at, way, bytes);
                }
            }
            self.deliver_due(now);
            next = earliest(next, self.on_the_way.peek().map(|d| d.at));
            let wait = next.map_or(STOP_CHECK, |at| {
                at.saturating_duration_since(Instant::now()).min(STOP_CHECK)
            });
            match self.arrivals.recv_timeout(wait) {
                Ok(arrival) => {
                    self.arrive(arrival);
                    while let Ok(arrival) = self.arrivals.try_recv() {
                        self.arrive(arrival);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            self.publish(counts);
        }
        self.publish(counts);
    }

    fn publish(&self, counts: &Mutex<ProxyCounts>) {
        *counts.lock().unwrap_or_else(|p| p.into_inner()) = self.counts();
    }

    fn lane(&mut self, way: Way) -> &mut Lane {
        match way {
            Way::ToUpstream => &mut self.to_upstream,
            Way::ToClient => &mut self.to_client,
        }
    }

    fn arrive(&mut self, arrival: Arrival) {
        match arrival.way {
            Way::ToUpstream => self.client = Some(arrival.from),
            Way::ToClient if arrival.from != self.upstream || self.client.is_none() => {
                self.unroutable += 1;
                return;
            }
            Way::ToClient => {}
        }
        // As of when the packet came off the socket, not when this thread
        // got to it: a scheduler the machine held up must not turn packets
        // that came spread out into one burst at the bottleneck (tail drops
        // a router would not make). What would have left by then leaves,
        // the packet too if the bucket lets it.
        let (way, at) = (arrival.way, arrival.at);
        let mut released = Vec::new();
        self.lane(way).release(at, &mut released);
        if let Some(due) = self.lane(way).admit(arrival.bytes, at) {
            released.push(due);
        }
        self.lane(way).release(at, &mut released);
        for (due, bytes) in released {
            self.push_due(due, way, bytes);
        }
    }

    fn push_due(&mut self, at: Instant, way: Way, bytes: Vec<u8>) {
        let lane = self.lane(way);
        let replay = lane.impairment.replay;
        if replay > 0.0 && lane.rng.random::<f64>() < replay {
            lane.counts.replayed += 1;
            let again = at + lane.impairment.replay_after;
            self.next_seq += 1;
            self.on_the_way.push(Due {
                at: again,
                seq: self.next_seq,
                way,
                bytes: bytes.clone(),
            });
        }
        self.next_seq += 1;
        self.on_the_way.push(Due {
            at,
            seq: self.next_seq,
            way,
            bytes,
        });
    }

    fn deliver_due(&mut self, now: Instant) {
        while self.on_the_way.peek().is_some_and(|d| d.at <= now) {
            let Some(due) = self.on_the_way.pop() else {
                break;
            };
            let sent = match (due.way, self.client) {
                (Way::ToUpstream, _) => self.upstream_side.send_to(&due.bytes, self.upstream),
                (Way::ToClient, Some(client)) => self.client_side.send_to(&due.bytes, client),
                (Way::ToClient, None) => continue,
            };
            let lane = self.lane(due.way);
            match sent {
                Ok(_) => {
                    lane.counts.forwarded += 1;
                    lane.counts.bytes_forwarded += due.bytes.len() as u64;
                }
                // A full socket buffer or an unreachable peer: the packet
                // is lost, as on a real path.
                Err(_) => lane.counts.lost += 1,
            }
        }
    }

    fn counts(&self) -> ProxyCounts {
        ProxyCounts {
            to_upstream: self.to_upstream.counts,
            to_client: self.to_client.counts,
            unroutable: self.unroutable,
        }
    }
}

fn earliest(a: Option<Instant>, b: Option<Instant>) -> Option<Instant> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lane(impairment: Impairment) -> (Lane, Instant) {
        let now = Instant::now();
        (Lane::new(impairment, 7, now), now)
    }

    #[test]
    fn the_loss_is_the_configured_fraction_and_the_same_for_a_seed() {
        let impairment = Impairment {
            loss: 0.05,
            ..Impairment::default()
        };
        let fates = |seed| {
            let now = Instant::now();
            let mut l = Lane::new(impairment, seed, now);
            (0..20_000)
                .map(|_| l.admit(vec![0; 10], now).is_some())
                .collect::<Vec<_>>()
        };
        let a = fates(1);
        assert_eq!(a, fates(1));
        assert_ne!(a, fates(2));
        let lost = a.iter().filter(|kept| !**kept).count() as f64 / a.len() as f64;
        // 20 000 draws: the standard deviation is 0.15 %.
        assert!((lost - 0.05).abs() < 0.006, "lost {lost}");
    }

    #[test]
    fn the_cap_lets_bytes_through_at_its_rate_and_drops_over_the_queue() {
        let rate_bits_s = 800_000.0; // 100 kB/s
        let (mut l, t0) = lane(Impairment {
            rate_bits_s: Some(rate_bits_s),
            burst_bytes: 1000,
            queue_bytes: 10_000,
            ..Impairment::default()
        });
        // 20 packets of 1000 bytes at once: 10 fit the queue.
        for _ in 0..20 {
            assert!(l.admit(vec![0; 1000], t0).is_none());
        }
        assert_eq!(l.counts.dropped_queue_full, 10);
        assert_eq!(l.counts.max_queued_bytes, 10_000);
        // Released each time the lane says the next may leave (as the
        // scheduler does): the bucket starts full, so one leaves at once,
        // then one per 10 ms (1000 bytes at 100 kB/s).
        let mut out = Vec::new();
        let mut t = t0;
        while let Some(next) = l.release(t, &mut out) {
            assert!(next > t);
            t = next;
        }
        assert_eq!(out.len(), 10);
        assert_eq!(l.queued_bytes, 0);
        for (k, (at, _)) in out.iter().enumerate() {
            let expected_s = 0.010 * k as f64;
            let at_s = at.duration_since(t0).as_secs_f64();
            assert!((at_s - expected_s).abs() < 1e-4, "packet {k} at {at_s} s");
        }
    }

    #[test]
    fn packets_that_came_spread_out_are_not_a_burst_when_the_scheduler_is_late() {
        // 100 kB/s, a bucket and a queue of one 1000-byte packet: packets
        // 10 ms apart just fit; at once, the third would be dropped.
        let cap = Impairment {
            rate_bits_s: Some(800_000.0),
            burst_bytes: 1000,
            queue_bytes: 1000,
            ..Impairment::default()
        };
        let socket = || UdpSocket::bind("127.0.0.1:0").expect("binds");
        let (_tx, rx) = mpsc::channel();
        let upstream = socket();
        let mut scheduler = Scheduler::new(
            socket(),
            socket(),
            upstream.local_addr().expect("bound"),
            ProxyConfig::symmetric(cap, 3),
            rx,
        );
        let t0 = Instant::now();
        // The scheduler gets to them only now, 30 ms after the first came.
        std::thread::sleep(Duration::from_millis(30));
        for k in 0..3 {
            scheduler.arrive(Arrival {
                way: Way::ToUpstream,
                from: upstream.local_addr().expect("bound"),
                bytes: vec![0; 1000],
                at: t0 + Duration::from_millis(10 * k),
            });
        }
        assert_eq!(scheduler.to_upstream.counts.dropped_queue_full, 0);
        // Each left the bottleneck when it would have (no delay here): as
        // it came, the bucket refilled by then.
        let mut left: Vec<Instant> = scheduler.on_the_way.iter().map(|d| d.at).collect();
        left.sort();
        let ms = |k| t0 + Duration::from_millis(k);
        assert_eq!(left, [ms(0), ms(10), ms(20)]);
    }

    #[test]
    fn delay_and_jitter_without_reordering_keep_the_order() {
        let (mut l, t0) = lane(Impairment {
            delay: Duration::from_millis(30),
            jitter: Duration::from_millis(20),
            ..Impairment::default()
        });
        let mut last = t0;
        for i in 0..1000 {
            let now = t0 + Duration::from_micros(100 * i);
            let (at, _) = l.admit(vec![0; 10], now).expect("no loss");
            assert!(at >= now + Duration::from_millis(30));
            assert!(at <= now.max(last) + Duration::from_millis(50));
            assert!(at >= last);
            last = at;
        }
    }

    #[test]
    fn a_replayed_packet_comes_again_after_the_replay_delay() {
        let upstream = UdpSocket::bind("127.0.0.1:0").expect("binds");
        upstream
            .set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        let replay_after = Duration::from_millis(30);
        let proxy = ImpairmentProxy::start(
            "127.0.0.1:0".parse().expect("an address"),
            upstream.local_addr().expect("bound"),
            ProxyConfig::symmetric(
                Impairment {
                    replay: 1.0,
                    replay_after,
                    ..Impairment::default()
                },
                3,
            ),
        )
        .expect("starts");
        let client = UdpSocket::bind("127.0.0.1:0").expect("binds");
        let sent_at = Instant::now();
        client.send_to(b"once", proxy.listen_addr()).expect("sends");
        let mut buffer = [0u8; 16];
        for _ in 0..2 {
            let (len, _) = upstream.recv_from(&mut buffer).expect("through");
            assert_eq!(&buffer[..len], b"once");
        }
        assert!(sent_at.elapsed() >= replay_after);
        let counts = proxy.stop();
        assert_eq!(counts.to_upstream.replayed, 1);
        assert_eq!(counts.to_upstream.received, 1);
    }

    #[test]
    fn packets_go_both_ways_through_a_running_proxy() {
        let upstream = UdpSocket::bind("127.0.0.1:0").expect("binds");
        upstream
            .set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        let delay = Duration::from_millis(40);
        let proxy = ImpairmentProxy::start(
            "127.0.0.1:0".parse().expect("an address"),
            upstream.local_addr().expect("bound"),
            ProxyConfig::symmetric(
                Impairment {
                    delay,
                    ..Impairment::default()
                },
                1,
            ),
        )
        .expect("starts");
        let client = UdpSocket::bind("127.0.0.1:0").expect("binds");
        client
            .set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        let sent_at = Instant::now();
        client.send_to(b"ping", proxy.listen_addr()).expect("sends");
        let mut buffer = [0u8; 16];
        let (len, from) = upstream.recv_from(&mut buffer).expect("through");
        assert_eq!(&buffer[..len], b"ping");
        // The delay is a floor (an upper bound would time the machine).
        assert!(sent_at.elapsed() >= delay);
        upstream.send_to(b"pong", from).expect("answers");
        let (len, _) = client.recv_from(&mut buffer).expect("back");
        assert_eq!(&buffer[..len], b"pong");
        assert!(sent_at.elapsed() >= 2 * delay);
        let counts = proxy.stop();
        assert_eq!(counts.to_upstream.forwarded, 1);
        assert_eq!(counts.to_client.forwarded, 1);
        assert_eq!(counts.to_client.bytes_forwarded, 4);
    }
}
