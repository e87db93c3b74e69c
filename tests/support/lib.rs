//! What gazexr's integration-test binaries share, written once: the
//! skip-or-fail rule for tests that need a peer (GPU, Monado, YARP, Xvfb),
//! temporary folders that go away whatever the outcome, and the YARP test
//! network of `.ci/yarp.sh start`.
//!
//! A library rather than a module: each binary uses what it needs, and
//! nothing here is compiled into one that does not.

pub mod yarp;

use std::path::Path;

use tempfile::TempDir;

/// A peer `what` that a test needs, or the reason it is not there.
///
/// Under CI (env `CI` set) a missing peer fails the test with the reason: a
/// skipped test is a failed one there. Elsewhere it prints
/// `skipping NAME: why` and gives `None`, so the test returns early.
pub fn require<T>(what: &str, found: Result<T, String>) -> Option<T> {
    match found {
        Ok(value) => Some(value),
        Err(why) if std::env::var_os("CI").is_some() => {
            panic!("{what}: {why} (CI is set, so this is a failure)")
        }
        Err(why) => {
            eprintln!("skipping {what}: {why}");
            None
        }
    }
}

/// A fresh folder `gazexr-NAME-…` under the system's temporary folder,
/// removed when the returned guard drops, whether the test passed or not.
/// Its path is absolute and exists for as long as the guard lives.
/// Readable by others, as `create_dir_all` made it (a chroot's runtime
/// may run as another user).
pub fn temp_dir(name: &str) -> TempDir {
    use std::os::unix::fs::PermissionsExt;
    tempfile::Builder::new()
        .prefix(&format!("gazexr-{name}-"))
        .permissions(std::fs::Permissions::from_mode(0o755))
        .tempdir()
        .expect("a temporary folder")
}

/// `path` as a `&str` for a command line (the test's own paths are UTF-8).
pub fn arg(path: &Path) -> &str {
    path.to_str().expect("a UTF-8 path")
}

/// The number right after each `after` in `text`, line by line: a figure of
/// a status line, as each line said it.
pub fn counts_after(text: &str, after: &str) -> Vec<u64> {
    text.lines()
        .filter_map(|l| l.split(after).nth(1))
        .filter_map(|rest| {
            rest.split(|c: char| !c.is_ascii_digit())
                .next()?
                .parse()
                .ok()
        })
        .collect()
}

/// A gaze key file in `dir` (32 bytes, base64, readable by its owner only,
/// as gazexr requires), for tests that seal the video link.
pub fn write_key_file(dir: &Path) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let key = dir.join("gaze.key");
    std::fs::write(&key, "dGhlIHRlc3RzJyBnYXplIGtleSwgdGhpcnR5LXR3byE=\n").expect("key file");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).expect("key mode");
    key
}
