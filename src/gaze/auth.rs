//! The gaze link's optional authentication (`robot.gaze_key_file`): with a
//! key shared by both ends, every gaze message carries a counter and an
//! HMAC-SHA256 tag over the message's bytes and that counter; the receiver
//! takes only messages whose tag checks out and whose counter is above
//! every counter it took before (no replay).
//!
//! YARP itself authenticates nothing: without a key, anyone who can reach
//! the gaze port can steer the eyes (within their limits).

use std::path::{Path, PathBuf};

use hmac::{Hmac, Mac};
use sha2::Sha256;

type HmacSha256 = Hmac<Sha256>;

/// Fewer bytes than this is a password, not a key.
pub const MIN_KEY_BYTES: usize = 16;

/// Bytes of a tag (SHA-256's output).
pub const TAG_BYTES: usize = 32;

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
        let bytes = std::fs::read(path).map_err(|source| KeyError::Read {
            path: path.to_owned(),
            source,
        })?;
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

    /// The key, or its length where it is too short.
    pub fn from_bytes(key: &[u8]) -> Result<Self, usize> {
        if key.len() < MIN_KEY_BYTES {
            return Err(key.len());
        }
        Ok(Self { key: key.to_vec() })
    }

    fn mac(&self, counter: i64, body: &[u8]) -> HmacSha256 {
        // Any key length is valid for HMAC; this cannot fail.
        let mut mac = <HmacSha256 as Mac>::new_from_slice(&self.key)
            .unwrap_or_else(|_| unreachable!("HMAC takes keys of any length"));
        mac.update(CONTEXT);
        mac.update(&counter.to_le_bytes());
        mac.update(body);
        mac
    }

    /// The tag of `body` sent with `counter`.
    pub fn tag(&self, counter: i64, body: &[u8]) -> [u8; TAG_BYTES] {
        self.mac(counter, body).finalize().into_bytes().into()
    }

    /// Whether `tag` is `body`'s with `counter` (in constant time).
    pub fn verify(&self, counter: i64, body: &[u8], tag: &[u8]) -> bool {
        self.mac(counter, body).verify_slice(tag).is_ok()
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

/// Takes each counter once, rising: a message whose counter is not above
/// every one taken before is a replay (or older than one taken).
#[derive(Debug, Default, Clone, Copy)]
pub struct ReplayGuard {
    highest: Option<i64>,
}

impl ReplayGuard {
    /// Whether `counter` is new; a new one becomes the bar.
    pub fn admit(&mut self, counter: i64) -> bool {
        if self.highest.is_some_and(|h| counter <= h) {
            return false;
        }
        self.highest = Some(counter);
        true
    }
}

/// The sender's counters: above every one it sent, and above the
/// microseconds of Unix time now, so that a restarted sender's counters
/// are above those of the run before it (a receiver that kept running
/// still takes them).
#[derive(Debug, Default, Clone, Copy)]
pub struct Counter {
    last: i64,
}

impl Counter {
    pub fn next(&mut self, unix_now_s: f64) -> i64 {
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
        data.extend_from_slice(b"what do ya want for nothing?");
        let mut reference = <HmacSha256 as Mac>::new_from_slice(b"Jefe-and-a-longer-key").unwrap();
        reference.update(&data);
        let want: [u8; 32] = reference.finalize().into_bytes().into();
        assert_eq!(k.tag(7, b"what do ya want for nothing?"), want);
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
        let tag = k.tag(41, b"gaze body");
        assert!(k.verify(41, b"gaze body", &tag));
        assert!(!k.verify(42, b"gaze body", &tag));
        assert!(!k.verify(41, b"gaze bodY", &tag));
        assert!(!k.verify(41, b"gaze body", &tag[..31]));
        assert!(!key("0123456789abcdef0124").verify(41, b"gaze body", &tag));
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
        assert_eq!(loaded.tag(1, b"x"), key("0123456789abcdef").tag(1, b"x"));
        assert_eq!(format!("{loaded:?}"), "GazeKey(16 bytes)");
        std::fs::write(&path, "short\n").unwrap();
        let err = GazeKey::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("holds 5 bytes") && err.contains("at least 16"),
            "{err}"
        );
        let err = GazeKey::load(&dir.path().join("missing")).unwrap_err();
        assert!(err.to_string().contains("cannot read"), "{err}");
    }

    #[test]
    fn counters_rise_across_restarts_and_replays_are_refused() {
        let mut first = Counter::default();
        let a = first.next(1000.0);
        let b = first.next(1000.0); // the same microsecond: still above
        assert!(b > a);
        let mut restarted = Counter::default();
        let c = restarted.next(1000.5);
        let mut guard = ReplayGuard::default();
        assert!(guard.admit(a) && guard.admit(b) && guard.admit(c));
        assert!(!guard.admit(c) && !guard.admit(a));
        assert!(Counter::default().next(-5.0) > 0);
    }
}
