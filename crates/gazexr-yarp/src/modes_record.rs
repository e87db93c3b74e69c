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
//! axis 3 pos
//! axis 4 pos
//! ```

use std::path::{Path, PathBuf};

use super::bottle::{vocab, vocab_to_string};

const FIRST_LINE: &str = "gazexr eye modes v1";

/// Where `head`'s record goes by default: `$XDG_STATE_HOME/gazexr/`, else
/// `~/.local/state/gazexr/`; the file is named for the head's port.
pub fn default_path(head: &str) -> Option<PathBuf> {
    let state = std::env::var_os("XDG_STATE_HOME")
        .filter(|s| !s.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".local/state")))?;
    let name: String = head
        .trim_matches('/')
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect();
    Some(state.join("gazexr").join(format!("eye-modes-{name}.txt")))
}

/// The modes recorded for `head`, if the file is there, whole and for it.
pub fn read(path: &Path, head: &str) -> Option<Vec<(usize, u32)>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    if lines.next() != Some(FIRST_LINE) || lines.next() != Some(&format!("head {head}")) {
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

/// Records `modes` for `head` (a whole file, or none: written aside, then
/// renamed over the old one).
pub fn write(path: &Path, head: &str, modes: &[(usize, u32)]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut text = format!("{FIRST_LINE}\nhead {head}\n");
    for &(axis, mode) in modes {
        text.push_str(&format!("axis {axis} {}\n", vocab_to_string(mode)));
    }
    let aside = path.with_extension("txt.new");
    std::fs::write(&aside, text)?;
    std::fs::rename(&aside, path)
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
        write(&path, "/icub/head", &modes).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "gazexr eye modes v1\nhead /icub/head\naxis 3 pos\naxis 4 pos\naxis 5 idl\n"
        );
        assert_eq!(read(&path, "/icub/head").unwrap(), modes);
        assert_eq!(read(&path, "/other/head"), None);
        for broken in [
            "gazexr eye modes v1\nhead /icub/head\n",
            "gazexr eye modes v1\nhead /icub/head\naxis three pos\n",
            "gazexr eye modes v1\nhead /icub/head\naxis 3 position\n",
            "something else\nhead /icub/head\naxis 3 pos\n",
        ] {
            std::fs::write(&path, broken).unwrap();
            assert_eq!(read(&path, "/icub/head"), None, "{broken:?}");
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
