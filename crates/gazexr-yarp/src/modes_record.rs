//! The control modes found on the eye axes, kept in a small file while
//! gazexr drives them in velocity mode, and removed once they are put
//! back. A run that was killed leaves the file behind; the next run that
//! finds the axes still in velocity mode takes the modes from the file, so
//! that at its exit the eyes go back to the modes found before the kill
//! (not to velocity, which is all it would find itself).
//!
//! The file is text:
//!
//! ```text
//! gazexr eye modes v1
//! head /icub/head
//! name_server 10.0.0.2:10000
//! axis 3 pos
//! axis 4 pos
//! ```

use std::path::{Path, PathBuf};

use super::bottle::{vocab, vocab_to_string};

const FIRST_LINE: &str = "gazexr eye modes v1";

/// Where the record of `head` goes by default (see
/// [`gazexr_sync::state_file`]).
pub fn default_path(head: &str) -> Option<PathBuf> {
    gazexr_sync::state_file("eye-modes", &[head], "txt")
}

/// The modes recorded for `head` as reached through `name_server`
/// (`host:port`), if the file is there, whole and for them: a head of the
/// same name on another YARP network (a simulator's) is another head.
pub fn read(path: &Path, head: &str, name_server: &str) -> Option<Vec<(usize, u32)>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    if lines.next() != Some(FIRST_LINE)
        || lines.next() != Some(&format!("head {head}"))
        || lines.next() != Some(&format!("name_server {name_server}"))
    {
        return None;
    }
    let modes: Option<Vec<(usize, u32)>> = lines
        .map(|line| {
            let mut words = line.split_whitespace();
            let (Some("axis"), Some(axis), Some(mode), None) =
                (words.next(), words.next(), words.next(), words.next())
            else {
                return None;
            };
            let mode = (mode.len() <= 4 && mode.is_ascii()).then(|| vocab(mode))?;
            Some((axis.parse().ok()?, mode))
        })
        .collect();
    modes.filter(|m| !m.is_empty())
}

/// Records `modes` for `head` as reached through `name_server`, whole or
/// not at all.
pub fn write(
    path: &Path,
    head: &str,
    name_server: &str,
    modes: &[(usize, u32)],
) -> std::io::Result<()> {
    let mut text = format!("{FIRST_LINE}\nhead {head}\nname_server {name_server}\n");
    for &(axis, mode) in modes {
        text.push_str(&format!("axis {axis} {}\n", vocab_to_string(mode)));
    }
    gazexr_sync::write_whole(path, &text)
}

/// Removes the record (the modes are back).
pub fn remove(path: &Path) {
    if let Err(e) = std::fs::remove_file(path) {
        if e.kind() != std::io::ErrorKind::NotFound {
            log::warn!("cannot remove {}: {e}", path.display());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_belong_to_one_head() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state/gazexr/eye-modes-icub-head.txt");
        let modes = [(3, vocab("pos")), (4, vocab("pos")), (5, vocab("idl"))];
        let ns = "10.0.0.2:10000";
        write(&path, "/icub/head", ns, &modes).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "gazexr eye modes v1\nhead /icub/head\nname_server 10.0.0.2:10000\n\
             axis 3 pos\naxis 4 pos\naxis 5 idl\n"
        );
        assert_eq!(read(&path, "/icub/head", ns).unwrap(), modes);
        assert_eq!(read(&path, "/other/head", ns), None);
        assert_eq!(read(&path, "/icub/head", "127.0.0.1:10000"), None);
        let head = "gazexr eye modes v1\nhead /icub/head\nname_server 10.0.0.2:10000\n";
        for broken in [
            head.to_owned(),
            format!("{head}axis three pos\n"),
            format!("{head}axis 3 position\n"),
            "gazexr eye modes v1\nhead /icub/head\naxis 3 pos\n".to_owned(),
        ] {
            std::fs::write(&path, &broken).unwrap();
            assert_eq!(read(&path, "/icub/head", ns), None, "{broken:?}");
        }
        remove(&path);
        assert!(!path.exists());
        remove(&path); // already gone: quiet
    }

    #[test]
    fn the_default_place_is_named_for_the_head() {
        let p = default_path("/icub/head").unwrap();
        assert!(p.ends_with("gazexr/eye-modes-icub-head.txt"), "{p:?}");
    }
}
