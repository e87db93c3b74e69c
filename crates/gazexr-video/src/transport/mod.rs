//! The video link over UDP: [`VideoSender`] next to the robot, bound to a
//! port, and [`VideoReceiver`] at the viewer, which dials out to it. The
//! viewer says hello every second (and asks for keyframes); the sender
//! sends its frames to the source address of the newest authentic
//! datagram, so NAT and routed networks work with only the robot's port
//! reachable. Every datagram is sealed ([`crate::seal`]); frames are cut
//! and put back together by [`crate::wire`].
//!
//! Nothing queues without bound: a frame that cannot be sent (the socket's
//! buffer or the pace's wait full) is cut short, not kept; a lost datagram
//! is asked for again and sent again from the sender's last frames, within
//! a budget; the receiver keeps a few complete frames per camera in order
//! until taken.
//! Both ends are plain structs for one thread each: the sender's thread
//! calls [`VideoSender::send_frame`] and, between frames,
//! [`VideoSender::poll`]; the receiver's thread calls
//! [`VideoReceiver::poll`] in a loop and hands frames on.
//!
//! # Without a key
//!
//! Without a key (no `robot.gaze_key_file`) the link runs open, and only
//! on loopback: the sender refuses to bind to another address and the
//! receiver to dial one ([`TransportError::KeyRequired`]); an open sender
//! takes control datagrams from loopback sources only. Loopback is one
//! machine, or the local end of an ssh or VPN tunnel that does its own
//! encryption (README, safety).
//!
//! # What the seal cannot stop
//!
//! An attacker on the path who holds back the viewer's hello and sends it
//! on from an address of their own first gets the frames sent there until
//! the viewer's next hello (a second); they stay sealed.

mod receiver;
mod sender;

pub use receiver::{
    CameraStats, ReceivedFrame, ReceiverConfig, ReceiverStats, VideoReceiver, MAX_FRAMES_WAITING,
};
pub use sender::{
    default_pace_bits_s, parity_group_for_loss, ParityPolicy, SendOutcome, SenderConfig,
    SenderStats, VideoSender, PACE_OVER_TARGET, PARITY_MAX_LOSS, PARITY_MIN_LOSS,
};

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crate::seal::SealError;
use crate::wire::WireError;

/// Datagrams taken in one poll at most, so a flood cannot keep a poll from
/// returning.
const MAX_DATAGRAMS_PER_POLL: usize = 4096;
/// Receive buffer: the largest UDP datagram.
const RECEIVE_BUFFER_BYTES: usize = 65_536;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error(
        "the video link on {addr} needs a key (robot.gaze_key_file): without one it runs \
         on loopback only"
    )]
    KeyRequired { addr: SocketAddr },
    #[error("cannot bind the video link's socket to {addr}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: io::Error,
    },
    #[error("cannot send to {to}")]
    Send {
        to: SocketAddr,
        #[source]
        source: io::Error,
    },
    #[error("the video link's socket failed")]
    Socket(#[source] io::Error),
    #[error(transparent)]
    Seal(#[from] SealError),
    #[error(transparent)]
    Wire(#[from] WireError),
}

/// A nonblocking UDP socket and its receive buffer.
#[derive(Debug)]
struct Socket {
    udp: UdpSocket,
    buffer: Vec<u8>,
}

impl Socket {
    fn bind(addr: SocketAddr) -> Result<Self, TransportError> {
        let bind = |source| TransportError::Bind { addr, source };
        let udp = UdpSocket::bind(addr).map_err(bind)?;
        udp.set_nonblocking(true).map_err(bind)?;
        Ok(Self {
            udp,
            buffer: vec![0; RECEIVE_BUFFER_BYTES],
        })
    }

    fn local_addr(&self) -> Result<SocketAddr, TransportError> {
        self.udp.local_addr().map_err(TransportError::Socket)
    }

    /// Calls `on` with each datagram waiting, after waiting up to `wait`
    /// for the first; returns how many came.
    fn receive(
        &mut self,
        wait: Duration,
        mut on: impl FnMut(&[u8], SocketAddr),
    ) -> Result<usize, TransportError> {
        let mut wait = Some(wait).filter(|w| !w.is_zero());
        let mut received = 0;
        while received < MAX_DATAGRAMS_PER_POLL {
            match self.receive_one(wait.take()) {
                Ok(Some((len, from))) => {
                    received += 1;
                    on(&self.buffer[..len], from);
                }
                Ok(None) => break,
                Err(e) => return Err(TransportError::Socket(e)),
            }
        }
        Ok(received)
    }

    /// One datagram's length and source, waiting up to `wait` if none is
    /// there; `None` when none came.
    fn receive_one(&mut self, wait: Option<Duration>) -> io::Result<Option<(usize, SocketAddr)>> {
        match self.udp.recv_from(&mut self.buffer) {
            Ok(got) => return Ok(Some(got)),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
            Err(e) if is_transient(&e) => return Ok(None),
            Err(e) => return Err(e),
        }
        let Some(wait) = wait else {
            return Ok(None);
        };
        // Blocking for the wait only, so that draining never blocks.
        self.udp.set_nonblocking(false)?;
        self.udp.set_read_timeout(Some(wait))?;
        let got = self.udp.recv_from(&mut self.buffer);
        self.udp.set_nonblocking(true)?;
        match got {
            Ok(got) => Ok(Some(got)),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                Ok(None)
            }
            Err(e) if is_transient(&e) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// Sends one datagram; `Ok(false)` when the socket's buffer is full.
    fn send(&self, datagram: &[u8], to: SocketAddr) -> io::Result<bool> {
        match self.udp.send_to(datagram, to) {
            Ok(_) => Ok(true),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(false),
            Err(e) => Err(e),
        }
    }
}

/// An error a UDP socket reports for an earlier datagram (an ICMP answer
/// on some systems) or a signal: the socket itself is fine.
fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::Interrupted
    )
}

/// Bytes over the last whole second, as bits per second.
#[derive(Debug, Clone, Copy)]
struct RateMeter {
    since: Instant,
    bytes: u64,
    bits_s: f64,
}

impl RateMeter {
    fn new(now: Instant) -> Self {
        Self {
            since: now,
            bytes: 0,
            bits_s: 0.0,
        }
    }

    fn add(&mut self, bytes: usize) {
        self.bytes += bytes as u64;
    }

    /// Closes the second when it is over; true then.
    fn roll(&mut self, now: Instant) -> bool {
        let elapsed_s = now.duration_since(self.since).as_secs_f64();
        if elapsed_s < 1.0 {
            return false;
        }
        self.bits_s = self.bytes as f64 * 8.0 / elapsed_s;
        self.bytes = 0;
        self.since = now;
        true
    }
}

/// Seconds since the Unix epoch on this machine's clock.
fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

#[cfg(test)]
mod tests;
