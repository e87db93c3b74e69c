//! The gaze link's optional authentication (`robot.gaze_key_file`): with a
//! key shared by both ends, every gaze message carries a counter and an
//! HMAC-SHA256 tag over the message's bytes and that counter; the receiver
//! takes only messages whose tag checks out and whose counter is above
//! every counter it took before (no replay).
//!
//! YARP itself authenticates nothing: without a key, anyone who can reach
//! the gaze port can steer the eyes (within their limits).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hmac::{Hmac, Mac};
use sha2::Sha256;

type HmacSha256 = Hmac<Sha256>;

/// Fewer bytes than this is a password, not a key.
pub(crate) const MIN_KEY_BYTES: usize = 16;

/// A key file larger than this is not a key file.
pub(crate) const MAX_KEY_FILE_BYTES: u64 = 4096;

/// Bytes of a tag (SHA-256's output).
pub(crate) const TAG_BYTES: usize = 32;

/// Sets the tag apart from any other use of the same key.
const CONTEXT: &[u8] = b"gazexr gaze message v1\0";

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("cannot read the gaze key file {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "the gaze key file {} holds {bytes} bytes; a key needs at least {MIN_KEY_BYTES} \
         (make one with `head -c 32 /dev/urandom | base64 > {}`)",
        path.display(),
        path.display()
    )]
    TooShort { path: PathBuf, bytes: usize },
    #[error(
        "the gaze key file {} holds {bytes} bytes: not a key (at most {MAX_KEY_FILE_BYTES})",
        path.display()
    )]
    TooLong { path: PathBuf, bytes: u64 },
}

/// The shared key; [`std::fmt::Debug`] never shows it.
#[derive(Clone)]
pub struct GazeKey {
    key: Vec<u8>,
}

impl std::fmt::Debug for GazeKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GazeKey({} bytes)", self.key.len())
    }
}

impl GazeKey {
    /// The key is the file's bytes, less white space at either end (a
    /// trailing newline from `base64` or an editor is not part of it).
    pub fn load(path: &Path) -> Result<Self, KeyError> {
        let read = |source| KeyError::Read {
            path: path.to_owned(),
            source,
        };
        let size = std::fs::metadata(path).map_err(read)?.len();
        if size > MAX_KEY_FILE_BYTES {
            return Err(KeyError::TooLong {
                path: path.to_owned(),
                bytes: size,
            });
        }
        let bytes = std::fs::read(path).map_err(read)?;
        warn_if_readable_by_others(path);
        Self::from_bytes(bytes.trim_ascii()).map_err(|bytes| KeyError::TooShort {
            path: path.to_owned(),
            bytes,
        })
    }

    /// The key at `path`, if one is configured.
    pub fn load_optional(path: Option<&Path>) -> Result<Option<Self>, KeyError> {
        path.map(Self::load).transpose()
    }

    /// The key's bytes, for the other links that share it (the video's
    /// keys are derived from them).
    pub(crate) fn bytes(&self) -> &[u8] {
        &self.key
    }

    /// The key, or its length where it is too short.
    pub fn from_bytes(key: &[u8]) -> Result<Self, usize> {
        if key.len() < MIN_KEY_BYTES {
            return Err(key.len());
        }
        Ok(Self { key: key.to_vec() })
    }

    /// HMAC over the context, the counter, the sender's port name (so that
    /// one viewer's messages cannot be passed off as another's) and the body.
    fn mac(&self, counter: i64, sender: &str, body: &[u8]) -> HmacSha256 {
        // Any key length is valid for HMAC; this cannot fail.
        let mut mac = <HmacSha256 as Mac>::new_from_slice(&self.key)
            .unwrap_or_else(|_| unreachable!("HMAC takes keys of any length"));
        mac.update(CONTEXT);
        mac.update(&counter.to_le_bytes());
        mac.update(&(sender.len() as u64).to_le_bytes());
        mac.update(sender.as_bytes());
        mac.update(body);
        mac
    }

    /// The tag of `body` sent by port `sender` with `counter`.
    pub fn tag(&self, counter: i64, sender: &str, body: &[u8]) -> [u8; TAG_BYTES] {
        self.mac(counter, sender, body)
            .finalize()
            .into_bytes()
            .into()
    }

    /// Whether `tag` is that of `body` sent by `sender` with `counter`
    /// (compared in constant time).
    pub(crate) fn verify(&self, counter: i64, sender: &str, body: &[u8], tag: &[u8]) -> bool {
        self.mac(counter, sender, body).verify_slice(tag).is_ok()
    }
}

#[cfg(unix)]
fn warn_if_readable_by_others(path: &Path) {
    use std::os::unix::fs::PermissionsExt;
    if let Ok(meta) = std::fs::metadata(path) {
        if meta.permissions().mode() & 0o077 != 0 {
            log::warn!(
                "the gaze key file {} can be read by other users (chmod 600 it)",
                path.display()
            );
        }
    }
}

#[cfg(not(unix))]
fn warn_if_readable_by_others(_path: &Path) {}

/// The highest counter taken from each sender: a message whose counter is
/// not above its sender's is a replay (or older than one taken). Kept in a
/// file across restarts (saved at most once a second, and at the end), so
/// that a recorded session cannot be replayed to a restarted receiver;
/// what arrived after the last save can be, once each. A save only builds
/// the file's text: the process's state-file writer
/// ([`gazexr_sync::state_writer`]) writes it, off the control thread.
#[derive(Debug, Default)]
pub struct ReplayGuard {
    highest: HashMap<String, i64>,
    file: Option<PathBuf>,
    unsaved: bool,
    saved_at: Option<Instant>,
}

/// Most senders remembered (the oldest counter goes first); senders need
/// the key, so only real viewers' names come here.
const MAX_SENDERS: usize = 64;

impl ReplayGuard {
    /// Counters from `file` (if given and readable: a missing file is a
    /// first run), saved back there.
    pub(crate) fn with_file(file: Option<PathBuf>) -> Self {
        let highest = file
            .as_deref()
            .and_then(|f| std::fs::read_to_string(f).ok())
            .map(|text| {
                text.lines()
                    .filter_map(|l| {
                        let (counter, sender) = l.split_once(' ')?;
                        Some((sender.to_owned(), counter.parse().ok()?))
                    })
                    .take(MAX_SENDERS)
                    .collect()
            })
            .unwrap_or_default();
        Self {
            highest,
            file,
            unsaved: false,
            saved_at: None,
        }
    }

    /// The highest counter taken from `sender`, if any.
    pub fn highest(&self, sender: &str) -> Option<i64> {
        self.highest.get(sender).copied()
    }

    /// Whether `counter` is new for `sender` (above its bar); records
    /// nothing, so that a message refused later leaves no trace.
    pub(crate) fn is_new(&self, sender: &str, counter: i64) -> bool {
        self.highest.get(sender).is_none_or(|&h| counter > h)
    }

    /// Whether `counter` is new for `sender`; a new one becomes its bar.
    pub(crate) fn admit(&mut self, sender: &str, counter: i64) -> bool {
        if !self.is_new(sender, counter) {
            return false;
        }
        if self.highest.len() >= MAX_SENDERS && !self.highest.contains_key(sender) {
            if let Some(oldest) = self
                .highest
                .iter()
                .min_by_key(|(_, &c)| c)
                .map(|(s, _)| s.clone())
            {
                self.highest.remove(&oldest);
            }
        }
        self.highest.insert(sender.to_owned(), counter);
        self.unsaved = true;
        true
    }

    /// Saves the counters if any changed and the last save is a second old.
    pub(crate) fn save_if_due(&mut self, now: Instant) {
        if self.unsaved
            && self
                .saved_at
                .is_none_or(|t| now - t >= Duration::from_secs(1))
        {
            self.save();
            self.saved_at = Some(now);
        }
    }

    /// Hands the counters to the state-file writer now, without waiting
    /// for the write (which logs a failure, once a path). Whoever reads the
    /// file next calls `gazexr_sync::state_writer().flush()` first.
    pub(crate) fn save(&mut self) {
        let Some(file) = &self.file else {
            return;
        };
        if !self.unsaved {
            return;
        }
        let text: String = self
            .highest
            .iter()
            .map(|(sender, counter)| format!("{counter} {sender}\n"))
            .collect();
        gazexr_sync::state_writer().whole_file(file.clone(), text);
        self.unsaved = false;
    }
}

impl Drop for ReplayGuard {
    /// Saves, and waits for the write: the writer is the process's, and
    /// nothing waits for it at exit.
    fn drop(&mut self) {
        let handed_over = self.file.is_some() && self.unsaved;
        self.save();
        if handed_over {
            gazexr_sync::state_writer().flush();
        }
    }
}

/// The sender's counters: above every one it sent, and above the
/// microseconds of Unix time now, so that a restarted sender's counters
/// are above those of the run before it (a receiver that kept running
/// still takes them).
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct Counter {
    last: i64,
}

impl Counter {
    pub(crate) fn next(&mut self, unix_now_s: f64) -> i64 {
        // Saturating float-to-int: a clock before 1970 counts from 0.
        let now_us = (unix_now_s * 1e6) as i64;
        self.last = now_us.max(self.last.saturating_add(1));
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn key(text: &str) -> GazeKey {
        GazeKey::from_bytes(text.as_bytes()).unwrap()
    }

    #[test]
    fn tags_match_an_independent_hmac_sha256() {
        // RFC 4231 test case 2's key and data, with our context and counter
        // in front of the data: the tag is HMAC-SHA256 over exactly that.
        let k = key("Jefe-and-a-longer-key");
        let mut data = CONTEXT.to_vec();
        data.extend_from_slice(&7i64.to_le_bytes());
        data.extend_from_slice(&6u64.to_le_bytes());
        data.extend_from_slice(b"/v/g:o");
        data.extend_from_slice(b"what do ya want for nothing?");
        let mut reference = <HmacSha256 as Mac>::new_from_slice(b"Jefe-and-a-longer-key").unwrap();
        reference.update(&data);
        let want: [u8; 32] = reference.finalize().into_bytes().into();
        assert_eq!(k.tag(7, "/v/g:o", b"what do ya want for nothing?"), want);
        // And the primitive itself, against RFC 4231's published tag.
        let mut rfc = <HmacSha256 as Mac>::new_from_slice(b"Jefe").unwrap();
        rfc.update(b"what do ya want for nothing?");
        let hex: String = rfc
            .finalize()
            .into_bytes()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        assert_eq!(
            hex,
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }

    #[test]
    fn a_changed_byte_counter_or_key_fails() {
        let k = key("0123456789abcdef0123");
        let tag = k.tag(41, "/a", b"gaze body");
        assert!(k.verify(41, "/a", b"gaze body", &tag));
        assert!(!k.verify(42, "/a", b"gaze body", &tag));
        assert!(!k.verify(41, "/b", b"gaze body", &tag));
        assert!(!k.verify(41, "/a", b"gaze bodY", &tag));
        assert!(!k.verify(41, "/a", b"gaze body", &tag[..31]));
        assert!(!key("0123456789abcdef0124").verify(41, "/a", b"gaze body", &tag));
    }

    #[test]
    fn key_files_are_trimmed_and_short_keys_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gaze.key");
        std::fs::File::create(&path)
            .unwrap()
            .write_all(b"  0123456789abcdef\n")
            .unwrap();
        let loaded = GazeKey::load(&path).unwrap();
        assert_eq!(
            loaded.tag(1, "/a", b"x"),
            key("0123456789abcdef").tag(1, "/a", b"x")
        );
        assert_eq!(format!("{loaded:?}"), "GazeKey(16 bytes)");
        std::fs::write(&path, "short\n").unwrap();
        let err = GazeKey::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("holds 5 bytes") && err.contains("at least 16"),
            "{err}"
        );
        let err = GazeKey::load(&dir.path().join("missing")).unwrap_err();
        assert!(err.to_string().contains("cannot read"), "{err}");
        std::fs::write(&path, vec![b'k'; 5000]).unwrap();
        let err = GazeKey::load(&path).unwrap_err().to_string();
        assert!(err.contains("5000 bytes: not a key"), "{err}");
    }

    #[test]
    fn counters_rise_across_restarts_and_replays_are_refused_per_sender() {
        let mut first = Counter::default();
        let a = first.next(1000.0);
        let b = first.next(1000.0); // the same microsecond: still above
        assert!(b > a);
        let mut restarted = Counter::default();
        let c = restarted.next(1000.5);
        let mut guard = ReplayGuard::default();
        // Checking records nothing.
        assert!(guard.is_new("/v", a) && guard.is_new("/v", a));
        assert_eq!(guard.highest("/v"), None);
        assert!(guard.admit("/v", a) && guard.admit("/v", b) && guard.admit("/v", c));
        assert!(!guard.is_new("/v", c) && guard.is_new("/v", c + 1));
        assert_eq!(guard.highest("/v"), Some(c));
        assert!(!guard.admit("/v", c) && !guard.admit("/v", a));
        // Another sender's counters are its own (a clock ahead or behind).
        assert!(guard.admit("/w", a));
        assert!(Counter::default().next(-5.0) > 0);
    }

    #[test]
    fn the_guard_remembers_across_restarts() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("state/gaze-counters.txt");
        let mut guard = ReplayGuard::with_file(Some(file.clone()));
        assert!(guard.admit("/viewer/gaze:o", 500));
        // Handed to the writer at once (the first save is due), written by it.
        guard.save_if_due(Instant::now());
        gazexr_sync::state_writer().flush();
        assert_eq!(
            std::fs::read_to_string(&file).unwrap(),
            "500 /viewer/gaze:o\n"
        );
        assert!(guard.admit("/viewer/gaze:o", 600));
        drop(guard); // saved at the end
        gazexr_sync::state_writer().flush();
        let mut again = ReplayGuard::with_file(Some(file.clone()));
        assert!(
            !again.admit("/viewer/gaze:o", 599),
            "a recorded message replayed"
        );
        assert!(again.admit("/viewer/gaze:o", 601));
        // A file that is not ours is no counters, not a failure.
        std::fs::write(&file, "garbage\n\n12x /a\n").unwrap();
        assert!(ReplayGuard::with_file(Some(file)).admit("/a", 1));
    }
}
