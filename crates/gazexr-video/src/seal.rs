//! Every datagram of the video link, both ways, sealed: authenticated and
//! encrypted with ChaCha20-Poly1305 under a key derived from the gaze key
//! (`robot.gaze_key_file`), with a replay window, so that a stranger can
//! neither inject a frame or a keyframe request nor read the cameras.
//! Nothing here touches a socket or a clock.
//!
//! # A datagram
//!
//! ```text
//! 0..4    magic "GZXV"
//! 4       format version (1)
//! 5       mode: 1 sealed, 0 open (no key, loopback only)
//! 6..14   the sender's session id (u64, little-endian), random per start
//! 14..22  the sender's datagram counter in that session (u64, LE)
//! 22..    the body: ciphertext when sealed, plain when open
//! last 16 the Poly1305 tag over the header (as associated data) and body
//! ```
//!
//! # Keys and nonces
//!
//! HKDF-SHA256 turns the gaze key's bytes into one key per direction and
//! per sender session: `info = "gazexr video v1 " + direction + session id`.
//! The nonce is the 64-bit counter, which starts at 0 in every session, so a
//! restarted sender (counter back at 0) never reuses a nonce under the same
//! key: its new random session id gives it a new key. The gaze link's own
//! HMAC tags use the same key bytes under another construction and context,
//! so neither can be passed off as the other.
//!
//! Why ChaCha20-Poly1305 rather than AES-GCM: it is fast and constant-time in
//! plain software on any CPU (robot PCs and ARM boards without AES
//! instructions), one 1200-byte datagram costs a few microseconds, and its
//! misuse margins are the same as GCM's for a counter nonce.
//!
//! # Replay and restarts
//!
//! The receiving end ([`Opener`]) keeps, for the sender's current session, a
//! sliding window of the last [`REPLAY_WINDOW`] counters (as IPsec and
//! WireGuard do): a counter seen before, or older than the window, is
//! dropped and counted as replayed. A datagram of another session is taken
//! only when its tag checks out under that session's key; the new session
//! then replaces the old one (its window starts afresh) and the old id is
//! remembered among the last [`RETIRED_SESSIONS`], whose datagrams count as
//! replayed from then on, so a recording of an earlier session cannot take
//! the link back. What it cannot stop: a recording of a session older than
//! that, or any earlier one replayed to a receiver that restarted since,
//! is taken (once per datagram); its frames carry their old capture stamps.
//!
//! # Without a key
//!
//! Without a key a datagram goes open (mode 0): framed, counted and
//! replay-windowed the same way, but neither authenticated nor encrypted.
//! The transport allows that only on loopback (both ends on one machine, or
//! a tunnel's local end); an end with a key refuses open datagrams and an
//! end without one refuses sealed ones ("mismatched": the two ends disagree
//! on the key).

use std::collections::VecDeque;

use chacha20poly1305::aead::AeadInPlace;
use chacha20poly1305::{ChaCha20Poly1305, Key, KeyInit, Nonce, Tag};
use hkdf::Hkdf;
use sha2::Sha256;

/// First bytes of every datagram.
pub const MAGIC: [u8; 4] = *b"GZXV";
/// This format's version (byte 4).
pub const FORMAT_VERSION: u8 = 1;
/// Bytes of the header before the body.
pub const HEADER_BYTES: usize = 22;
/// Bytes of the Poly1305 tag after a sealed body.
pub const TAG_BYTES: usize = 16;
/// What sealing adds to a body (header and tag); open datagrams are
/// `TAG_BYTES` shorter, but the framing budgets for the sealed size.
pub const SEAL_OVERHEAD_BYTES: usize = HEADER_BYTES + TAG_BYTES;
/// Counters remembered behind the newest one (a power of two of bits).
pub const REPLAY_WINDOW: u64 = 1024;
/// Earlier sender sessions whose datagrams are refused.
pub const RETIRED_SESSIONS: usize = 16;
/// Fewer key bytes than this is a password, not a key (as the gaze link's).
pub const MIN_KEY_BYTES: usize = 16;

const MODE_OPEN: u8 = 0;
const MODE_SEALED: u8 = 1;
const HKDF_SALT: &[u8] = b"gazexr video v1";

#[derive(Debug, thiserror::Error)]
pub enum SealError {
    #[error("a video key needs at least {MIN_KEY_BYTES} bytes, this one has {0}")]
    KeyTooShort(usize),
    #[error("no random session id from the operating system")]
    Random(#[source] getrandom::Error),
}

/// Which way a datagram goes; each way has keys of its own, so a datagram
/// reflected back to its sender does not open there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Frames, from `gazexr robot` to the viewer.
    RobotToViewer,
    /// Hellos and keyframe requests, from the viewer to `gazexr robot`.
    ViewerToRobot,
}

impl Direction {
    fn label(self) -> &'static [u8] {
        match self {
            Direction::RobotToViewer => b"robot to viewer",
            Direction::ViewerToRobot => b"viewer to robot",
        }
    }
}

/// The link's key material, from the gaze key's bytes; [`std::fmt::Debug`]
/// never shows it.
#[derive(Clone)]
pub struct VideoKey {
    hkdf: Hkdf<Sha256>,
}

impl std::fmt::Debug for VideoKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("VideoKey(..)")
    }
}

impl VideoKey {
    /// The key from the gaze key file's bytes (white space at either end
    /// already trimmed, as `GazeKey::load` does).
    pub fn from_gaze_key_bytes(key: &[u8]) -> Result<Self, SealError> {
        if key.len() < MIN_KEY_BYTES {
            return Err(SealError::KeyTooShort(key.len()));
        }
        Ok(Self {
            hkdf: Hkdf::<Sha256>::new(Some(HKDF_SALT), key),
        })
    }

    /// The cipher of one sender session in one direction.
    fn cipher(&self, direction: Direction, session_id: u64) -> ChaCha20Poly1305 {
        let mut info = Vec::with_capacity(32);
        info.extend_from_slice(b"gazexr video v1 ");
        info.extend_from_slice(direction.label());
        info.extend_from_slice(&session_id.to_le_bytes());
        let mut key = Key::default();
        // 32 bytes is far below HKDF-SHA256's limit (255 × 32): cannot fail.
        self.hkdf
            .expand(&info, &mut key)
            .unwrap_or_else(|_| unreachable!("HKDF gives 32 bytes"));
        ChaCha20Poly1305::new(&key)
    }
}

fn nonce(counter: u64) -> Nonce {
    let mut nonce = Nonce::default();
    nonce[4..].copy_from_slice(&counter.to_le_bytes());
    nonce
}

/// A random session id from the operating system.
pub fn random_session_id() -> Result<u64, SealError> {
    getrandom::u64().map_err(SealError::Random)
}

/// One end's sending side: its session, its counter and (with a key) its
/// cipher.
pub struct Sealer {
    session_id: u64,
    next_counter: u64,
    cipher: Option<ChaCha20Poly1305>,
}

impl std::fmt::Debug for Sealer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sealer")
            .field("session_id", &format_args!("{:016x}", self.session_id))
            .field("next_counter", &self.next_counter)
            .field("sealed", &self.cipher.is_some())
            .finish()
    }
}

impl Sealer {
    /// A new session (random id) in `direction`; `None`: open datagrams.
    pub fn new(key: Option<&VideoKey>, direction: Direction) -> Result<Self, SealError> {
        Ok(Self::with_session_id(key, direction, random_session_id()?))
    }

    /// A session of a given id (tests; a real sender takes [`Sealer::new`]).
    pub fn with_session_id(key: Option<&VideoKey>, direction: Direction, session_id: u64) -> Self {
        Self {
            session_id,
            next_counter: 0,
            cipher: key.map(|k| k.cipher(direction, session_id)),
        }
    }

    pub fn session_id(&self) -> u64 {
        self.session_id
    }

    /// Whether datagrams are sealed (a key was given).
    pub fn is_sealed(&self) -> bool {
        self.cipher.is_some()
    }

    /// The datagram of `body` into `datagram` (cleared first), with this
    /// session's next counter.
    pub fn seal_into(&mut self, body: &[u8], datagram: &mut Vec<u8>) {
        let counter = self.next_counter;
        self.next_counter += 1;
        datagram.clear();
        datagram.extend_from_slice(&MAGIC);
        datagram.push(FORMAT_VERSION);
        datagram.push(if self.cipher.is_some() {
            MODE_SEALED
        } else {
            MODE_OPEN
        });
        datagram.extend_from_slice(&self.session_id.to_le_bytes());
        datagram.extend_from_slice(&counter.to_le_bytes());
        datagram.extend_from_slice(body);
        if let Some(cipher) = &self.cipher {
            let (header, body) = datagram.split_at_mut(HEADER_BYTES);
            // Fails only past ChaCha20's 256 GiB per message: a body is a datagram.
            let tag = cipher
                .encrypt_in_place_detached(&nonce(counter), header, body)
                .unwrap_or_else(|_| unreachable!("a datagram is far below ChaCha20's limit"));
            datagram.extend_from_slice(&tag);
        }
    }
}

/// Why a datagram was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Too short, or not this format (magic, version, mode).
    Malformed,
    /// Open at an end with a key, or sealed at an end without one.
    Mismatched,
    /// Its tag does not check out: altered, or not made with the key.
    Forged,
    /// Its counter was taken before or is older than the window, or its
    /// session was replaced.
    Replayed,
}

/// Datagrams an [`Opener`] took and dropped, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct OpenCounts {
    pub opened: u64,
    pub malformed: u64,
    pub mismatched: u64,
    pub forged: u64,
    pub replayed: u64,
    /// Sender sessions taken (the first one, then each restart).
    pub sessions: u64,
}

/// A datagram that opened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Opened<'a> {
    pub session_id: u64,
    pub counter: u64,
    /// Whether this datagram started a new sender session (the first, or
    /// a restart): whatever was kept of the earlier one is stale.
    pub new_session: bool,
    pub body: &'a [u8],
}

/// The last [`REPLAY_WINDOW`] counters of a session, as bits of a ring.
#[derive(Debug, Clone, Default)]
pub struct ReplayWindow {
    newest: Option<u64>,
    bits: [u64; (REPLAY_WINDOW / 64) as usize],
}

impl ReplayWindow {
    fn bit(counter: u64) -> (usize, u64) {
        let slot = counter % REPLAY_WINDOW;
        ((slot / 64) as usize, 1 << (slot % 64))
    }

    /// Whether `counter` would be new; records nothing.
    pub fn is_new(&self, counter: u64) -> bool {
        let Some(newest) = self.newest else {
            return true;
        };
        if counter > newest {
            return true;
        }
        if newest - counter >= REPLAY_WINDOW {
            return false;
        }
        let (word, mask) = Self::bit(counter);
        self.bits[word] & mask == 0
    }

    /// Records `counter` (checked new with [`ReplayWindow::is_new`]).
    pub fn record(&mut self, counter: u64) {
        match self.newest {
            Some(newest) if counter <= newest => {}
            Some(newest) if counter - newest < REPLAY_WINDOW => {
                // The counters skipped over leave the window's far end.
                for skipped in newest + 1..counter {
                    let (word, mask) = Self::bit(skipped);
                    self.bits[word] &= !mask;
                }
                self.newest = Some(counter);
            }
            _ => {
                self.bits = Default::default();
                self.newest = Some(counter);
            }
        }
        let (word, mask) = Self::bit(counter);
        self.bits[word] |= mask;
    }
}

/// The sender session an [`Opener`] takes now.
struct PeerSession {
    id: u64,
    cipher: Option<ChaCha20Poly1305>,
    window: ReplayWindow,
}

/// One end's receiving side: checks, opens and de-duplicates the other
/// end's datagrams, and counts what it drops.
pub struct Opener {
    direction: Direction,
    key: Option<VideoKey>,
    current: Option<PeerSession>,
    retired: VecDeque<u64>,
    counts: OpenCounts,
}

impl std::fmt::Debug for Opener {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Opener")
            .field("direction", &self.direction)
            .field("sealed", &self.key.is_some())
            .field("session", &self.current.as_ref().map(|s| s.id))
            .field("counts", &self.counts)
            .finish()
    }
}

impl Opener {
    /// Opens datagrams going `direction`; `None`: takes open datagrams only.
    pub fn new(key: Option<VideoKey>, direction: Direction) -> Self {
        Self {
            direction,
            key,
            current: None,
            retired: VecDeque::new(),
            counts: OpenCounts::default(),
        }
    }

    pub fn counts(&self) -> OpenCounts {
        self.counts
    }

    /// The sender session taken now.
    pub fn session_id(&self) -> Option<u64> {
        self.current.as_ref().map(|s| s.id)
    }

    /// The body of `datagram`, opened into `scratch`; or why it was dropped
    /// (and counted).
    pub fn open<'s>(
        &mut self,
        datagram: &[u8],
        scratch: &'s mut Vec<u8>,
    ) -> Result<Opened<'s>, Rejection> {
        let result = self.open_uncounted(datagram, scratch);
        match result {
            Ok(_) => self.counts.opened += 1,
            Err(Rejection::Malformed) => self.counts.malformed += 1,
            Err(Rejection::Mismatched) => self.counts.mismatched += 1,
            Err(Rejection::Forged) => self.counts.forged += 1,
            Err(Rejection::Replayed) => self.counts.replayed += 1,
        }
        let (session_id, counter, new_session) = result?;
        if new_session {
            self.counts.sessions += 1;
        }
        Ok(Opened {
            session_id,
            counter,
            new_session,
            body: scratch,
        })
    }

    fn open_uncounted(
        &mut self,
        datagram: &[u8],
        scratch: &mut Vec<u8>,
    ) -> Result<(u64, u64, bool), Rejection> {
        let header = Header::parse(datagram)?;
        if header.sealed != self.key.is_some() {
            return Err(Rejection::Mismatched);
        }
        let tag_bytes = if header.sealed { TAG_BYTES } else { 0 };
        if datagram.len() < HEADER_BYTES + tag_bytes {
            return Err(Rejection::Malformed);
        }
        let (head, rest) = datagram.split_at(HEADER_BYTES);
        let (body, tag) = rest.split_at(rest.len() - tag_bytes);
        scratch.clear();
        scratch.extend_from_slice(body);

        let current = self.current.as_ref().filter(|s| s.id == header.session_id);
        if let Some(session) = current {
            if !session.window.is_new(header.counter) {
                return Err(Rejection::Replayed);
            }
            open_body(session.cipher.as_ref(), head, scratch, tag, header.counter)?;
            if let Some(session) = self.current.as_mut() {
                session.window.record(header.counter);
            }
            return Ok((header.session_id, header.counter, false));
        }
        if self.retired.contains(&header.session_id) {
            return Err(Rejection::Replayed);
        }
        let cipher = self
            .key
            .as_ref()
            .map(|k| k.cipher(self.direction, header.session_id));
        open_body(cipher.as_ref(), head, scratch, tag, header.counter)?;
        self.take_session(header.session_id, cipher, header.counter);
        Ok((header.session_id, header.counter, true))
    }

    /// A new sender session replaces the current one, which is retired.
    fn take_session(&mut self, id: u64, cipher: Option<ChaCha20Poly1305>, counter: u64) {
        if let Some(old) = self.current.take() {
            if self.retired.len() == RETIRED_SESSIONS {
                self.retired.pop_front();
            }
            self.retired.push_back(old.id);
        }
        let mut window = ReplayWindow::default();
        window.record(counter);
        self.current = Some(PeerSession { id, cipher, window });
    }
}

/// Decrypts `body` in place and checks its tag (open mode: nothing to do).
fn open_body(
    cipher: Option<&ChaCha20Poly1305>,
    header: &[u8],
    body: &mut [u8],
    tag: &[u8],
    counter: u64,
) -> Result<(), Rejection> {
    let Some(cipher) = cipher else {
        return Ok(());
    };
    cipher
        .decrypt_in_place_detached(&nonce(counter), header, body, Tag::from_slice(tag))
        .map_err(|_| Rejection::Forged)
}

/// The fields of a datagram's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub sealed: bool,
    pub session_id: u64,
    pub counter: u64,
}

impl Header {
    /// The header of `datagram`, if it is one of this format's.
    pub fn parse(datagram: &[u8]) -> Result<Self, Rejection> {
        let head = datagram.get(..HEADER_BYTES).ok_or(Rejection::Malformed)?;
        if head[..4] != MAGIC || head[4] != FORMAT_VERSION {
            return Err(Rejection::Malformed);
        }
        let sealed = match head[5] {
            MODE_SEALED => true,
            MODE_OPEN => false,
            _ => return Err(Rejection::Malformed),
        };
        let u64_at = |at: usize| {
            let mut bytes = [0; 8];
            bytes.copy_from_slice(&head[at..at + 8]);
            u64::from_le_bytes(bytes)
        };
        Ok(Self {
            sealed,
            session_id: u64_at(6),
            counter: u64_at(14),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key() -> VideoKey {
        VideoKey::from_gaze_key_bytes(b"0123456789abcdef0123456789abcdef").expect("long enough")
    }

    fn sealed(sealer: &mut Sealer, body: &[u8]) -> Vec<u8> {
        let mut datagram = Vec::new();
        sealer.seal_into(body, &mut datagram);
        datagram
    }

    fn robot_pair() -> (Sealer, Opener) {
        (
            Sealer::with_session_id(Some(&key()), Direction::RobotToViewer, 7),
            Opener::new(Some(key()), Direction::RobotToViewer),
        )
    }

    #[test]
    fn a_sealed_datagram_opens_to_its_body_and_hides_it() {
        let (mut sealer, mut opener) = robot_pair();
        let body = b"the left camera's frame 12, fragment 3".repeat(20);
        let datagram = sealed(&mut sealer, &body);
        assert_eq!(datagram.len(), body.len() + SEAL_OVERHEAD_BYTES);
        // The body is not there in the clear.
        assert!(!datagram.windows(16).any(|w| w == &body[..16]));
        let mut scratch = Vec::new();
        let opened = opener.open(&datagram, &mut scratch).expect("opens");
        assert_eq!(opened.body, &body[..]);
        assert_eq!((opened.session_id, opened.counter), (7, 0));
        assert!(opened.new_session);
        let again = sealed(&mut sealer, b"next");
        let opened = opener.open(&again, &mut scratch).expect("opens");
        assert_eq!((opened.body, opened.counter), (&b"next"[..], 1));
        assert!(!opened.new_session);
        assert_eq!(opener.counts().opened, 2);
        assert_eq!(opener.counts().sessions, 1);
    }

    #[test]
    fn every_flipped_bit_is_dropped_as_forged_or_malformed() {
        let (mut sealer, _) = robot_pair();
        let datagram = sealed(&mut sealer, b"a keyframe request would be worse");
        let mut scratch = Vec::new();
        for bit in 0..datagram.len() * 8 {
            let mut opener = Opener::new(Some(key()), Direction::RobotToViewer);
            let mut altered = datagram.clone();
            altered[bit / 8] ^= 1 << (bit % 8);
            let rejection = opener.open(&altered, &mut scratch).expect_err("altered");
            // The magic, version and mode bytes make it another format,
            // or (mode 1 to 0) an open datagram, which a keyed end refuses.
            let expected = match bit / 8 {
                0..5 => Rejection::Malformed,
                5 if bit % 8 == 0 => Rejection::Mismatched,
                5 => Rejection::Malformed,
                _ => Rejection::Forged,
            };
            assert_eq!(rejection, expected, "bit {bit}");
            let counts = opener.counts();
            assert_eq!(counts.opened, 0);
            assert_eq!(counts.forged + counts.malformed + counts.mismatched, 1);
        }
    }

    #[test]
    fn another_key_or_the_other_direction_does_not_open() {
        let (mut sealer, _) = robot_pair();
        let datagram = sealed(&mut sealer, b"frame");
        let other_key =
            VideoKey::from_gaze_key_bytes(b"another key of 32 bytes, really!").expect("key");
        let mut scratch = Vec::new();
        let mut stranger = Opener::new(Some(other_key), Direction::RobotToViewer);
        assert_eq!(
            stranger.open(&datagram, &mut scratch),
            Err(Rejection::Forged)
        );
        // Reflected back to the robot, the same bytes do not open there.
        let mut robot = Opener::new(Some(key()), Direction::ViewerToRobot);
        assert_eq!(robot.open(&datagram, &mut scratch), Err(Rejection::Forged));
    }

    #[test]
    fn a_replayed_datagram_is_dropped_and_counted() {
        let (mut sealer, mut opener) = robot_pair();
        let datagrams: Vec<_> = (0..5).map(|i| sealed(&mut sealer, &[i])).collect();
        let mut scratch = Vec::new();
        for d in &datagrams {
            opener.open(d, &mut scratch).expect("fresh");
        }
        for d in &datagrams {
            assert_eq!(opener.open(d, &mut scratch), Err(Rejection::Replayed));
        }
        assert_eq!(opener.counts().replayed, 5);
        assert_eq!(opener.counts().opened, 5);
    }

    #[test]
    fn reordered_datagrams_within_the_window_open_once_each() {
        let (mut sealer, mut opener) = robot_pair();
        let n = REPLAY_WINDOW as usize;
        let datagrams: Vec<_> = (0..n + 10).map(|_| sealed(&mut sealer, b"x")).collect();
        let mut scratch = Vec::new();
        // The newest first, then the others backwards: all within the window
        // but the oldest ten.
        opener
            .open(&datagrams[n + 9], &mut scratch)
            .expect("newest");
        let mut opened = 1;
        for d in datagrams[..n + 9].iter().rev() {
            if opener.open(d, &mut scratch).is_ok() {
                opened += 1;
            }
        }
        // Counters n+9 back to 10 are inside a window of n ending at n+9.
        assert_eq!(opened, n);
        assert_eq!(opener.counts().replayed, 10);
        for d in &datagrams {
            assert!(opener.open(d, &mut scratch).is_err());
        }
    }

    #[test]
    fn window_against_a_set_of_every_counter_seen() {
        // An independent model: a counter is new when it was never seen and
        // is within the window of the highest seen.
        let mut window = ReplayWindow::default();
        let mut seen = std::collections::BTreeSet::new();
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        for _ in 0..20_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let newest = seen.last().copied().unwrap_or(0);
            // Mostly near the newest, sometimes far ahead or far behind.
            let counter = match x % 10 {
                0 => newest + (x >> 8) % 3000,
                1 => newest.saturating_sub((x >> 8) % 3000),
                _ => (newest + (x >> 8) % 40).saturating_sub(20),
            };
            let model_new = !seen.contains(&counter)
                && seen
                    .last()
                    .is_none_or(|&h| counter > h || h - counter < REPLAY_WINDOW);
            assert_eq!(window.is_new(counter), model_new, "counter {counter}");
            if model_new {
                window.record(counter);
                seen.insert(counter);
            }
        }
    }

    #[test]
    fn a_restarted_sender_is_taken_and_its_old_session_refused() {
        let (mut first, mut opener) = robot_pair();
        let mut scratch = Vec::new();
        let old: Vec<_> = (0..3).map(|i| sealed(&mut first, &[i])).collect();
        for d in &old {
            opener.open(d, &mut scratch).expect("first session");
        }
        // Restarted: counter back at 0, a new session id.
        let mut second = Sealer::with_session_id(Some(&key()), Direction::RobotToViewer, 8);
        let d = sealed(&mut second, b"after the restart");
        let opened = opener.open(&d, &mut scratch).expect("new session");
        assert!(opened.new_session);
        assert_eq!(opened.counter, 0);
        assert_eq!(opener.session_id(), Some(8));
        // The old session's datagrams, even one never seen, cannot take it back.
        let unseen_old = sealed(&mut first, b"late");
        assert_eq!(
            opener.open(&unseen_old, &mut scratch),
            Err(Rejection::Replayed)
        );
        assert_eq!(opener.open(&old[0], &mut scratch), Err(Rejection::Replayed));
        assert_eq!(opener.session_id(), Some(8));
        let next = sealed(&mut second, b"still here");
        assert!(opener.open(&next, &mut scratch).is_ok());
        assert_eq!(opener.counts().sessions, 2);
    }

    #[test]
    fn a_forged_new_session_does_not_replace_the_real_one() {
        let (mut sealer, mut opener) = robot_pair();
        let mut scratch = Vec::new();
        opener
            .open(&sealed(&mut sealer, b"real"), &mut scratch)
            .expect("real");
        let mut forged = sealed(&mut sealer, b"real");
        forged[6] ^= 0x40; // another session id, the old tag
        assert_eq!(opener.open(&forged, &mut scratch), Err(Rejection::Forged));
        assert_eq!(opener.session_id(), Some(7));
        assert!(opener
            .open(&sealed(&mut sealer, b"on"), &mut scratch)
            .is_ok());
    }

    #[test]
    fn open_and_sealed_ends_refuse_each_other() {
        let mut open_sealer = Sealer::with_session_id(None, Direction::RobotToViewer, 1);
        let (mut sealer, mut keyed) = robot_pair();
        let mut open = Opener::new(None, Direction::RobotToViewer);
        let mut scratch = Vec::new();
        let plain = sealed(&mut open_sealer, b"plain");
        assert_eq!(plain.len(), HEADER_BYTES + 5);
        assert_eq!(keyed.open(&plain, &mut scratch), Err(Rejection::Mismatched));
        let secret = sealed(&mut sealer, b"secret");
        assert_eq!(open.open(&secret, &mut scratch), Err(Rejection::Mismatched));
        let opened = open.open(&plain, &mut scratch).expect("open end");
        assert_eq!(opened.body, b"plain");
        // Open datagrams are still de-duplicated.
        assert_eq!(open.open(&plain, &mut scratch), Err(Rejection::Replayed));
    }

    #[test]
    fn short_and_foreign_datagrams_are_malformed() {
        let (_, mut opener) = robot_pair();
        let mut scratch = Vec::new();
        for bytes in [&b""[..], b"GZXV", b"GZXV\x01\x01shortheader", &[0u8; 64]] {
            assert_eq!(opener.open(bytes, &mut scratch), Err(Rejection::Malformed));
        }
        // A whole header with the tag cut off.
        let mut header = MAGIC.to_vec();
        header.extend_from_slice(&[FORMAT_VERSION, MODE_SEALED]);
        header.extend_from_slice(&[0; 16]);
        assert_eq!(
            opener.open(&header, &mut scratch),
            Err(Rejection::Malformed)
        );
        assert_eq!(opener.counts().malformed, 5);
    }

    #[test]
    fn a_short_key_is_refused() {
        assert!(matches!(
            VideoKey::from_gaze_key_bytes(b"password"),
            Err(SealError::KeyTooShort(8))
        ));
        assert!(!format!("{:?}", key()).contains("0123"));
    }
}
