//! Hand-offs between gazexr's threads: a latest-wins mailbox ([`Latest`]),
//! a stop flag that Ctrl-C sets ([`StopFlag`]), slow writes off the hot
//! threads ([`BackgroundWriter`]), and an error's whole chain
//! as one line ([`error_chain`]) for the reasons one thread keeps for
//! another (a link's down reason, a recorder's failure on the HUD).
//!
//! Written once here for every thread that waits on another: the robot's
//! link thread, the gaze sender, the camera receivers, the headset's frame
//! loop. A poisoned lock is taken over (the data is plain values), so a
//! panic on one side never takes the other down with it.

mod writer;

pub use writer::{
    state_writer, BackgroundWriter, WriterReport, DEFAULT_LINE_CAPACITY, FINISH_WITHIN,
};

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// A mailbox that keeps the newest `capacity` values: a value put into a
/// full box pushes the oldest out (latest wins). Taking waits on a condvar
/// until a value comes or the box is closed.
#[derive(Debug)]
pub struct Latest<T> {
    inner: Mutex<Inner<T>>,
    ready: Condvar,
    capacity: usize,
}

#[derive(Debug)]
struct Inner<T> {
    values: VecDeque<T>,
    closed: bool,
    /// Values pushed out by newer ones before anybody took them.
    overwritten: u64,
}

impl<T> Latest<T> {
    /// A one-value slot: each value replaces the one not yet taken.
    pub fn new() -> Self {
        Self::with_capacity(1)
    }

    /// A box of the newest `capacity` values (at least 1).
    pub fn with_capacity(capacity: usize) -> Self {
        Self {
            inner: Mutex::new(Inner {
                values: VecDeque::new(),
                closed: false,
                overwritten: 0,
            }),
            ready: Condvar::new(),
            capacity: capacity.max(1),
        }
    }

    /// A new box, shared (the usual way to hand it to a thread).
    pub fn shared(capacity: usize) -> Arc<Self> {
        Arc::new(Self::with_capacity(capacity))
    }

    fn lock(&self) -> MutexGuard<'_, Inner<T>> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Puts `value` in, pushing the oldest out when full; returns whether
    /// one was pushed out. After [`close`](Self::close) the value is dropped.
    pub fn put(&self, value: T) -> bool {
        let mut inner = self.lock();
        if inner.closed {
            return false;
        }
        let overwritten = inner.values.len() >= self.capacity;
        if overwritten {
            inner.values.pop_front();
            inner.overwritten += 1;
        }
        inner.values.push_back(value);
        drop(inner);
        self.ready.notify_all();
        overwritten
    }

    /// The oldest value kept, without waiting.
    pub fn take(&self) -> Option<T> {
        self.lock().values.pop_front()
    }

    /// Everything kept, oldest first, without waiting.
    pub fn drain(&self) -> Vec<T> {
        self.lock().values.drain(..).collect()
    }

    /// The oldest value kept, waiting for one; `None` once the box is closed
    /// and empty.
    pub fn take_wait(&self) -> Option<T> {
        let mut inner = self.lock();
        loop {
            if let Some(value) = inner.values.pop_front() {
                return Some(value);
            }
            if inner.closed {
                return None;
            }
            inner = self.ready.wait(inner).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// Everything kept, waiting up to `timeout` for the first value; empty
    /// after the timeout or once the box is closed and empty.
    pub fn drain_wait(&self, timeout: Duration) -> Vec<T> {
        let deadline = Instant::now() + timeout;
        let mut inner = self.lock();
        while inner.values.is_empty() && !inner.closed {
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                break;
            };
            inner = self
                .ready
                .wait_timeout(inner, left)
                .map(|(guard, _)| guard)
                .unwrap_or_else(|p| p.into_inner().0);
        }
        inner.values.drain(..).collect()
    }

    /// Closes the box: waiting takers wake, later values are dropped.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }

    /// How many values newer ones pushed out before they were taken.
    pub fn overwritten(&self) -> u64 {
        self.lock().overwritten
    }
}

impl<T> Default for Latest<T> {
    fn default() -> Self {
        Self::new()
    }
}

/// Asks a loop to end cleanly; clones share one flag.
#[derive(Debug, Clone, Default)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn is_requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }

    /// Ctrl-C (and SIGTERM) request a stop instead of killing the process,
    /// so the robot's eyes are stopped and its modes put back.
    pub fn install_signal_handler(&self) -> Result<(), ctrlc::Error> {
        let flag = self.clone();
        ctrlc::set_handler(move || flag.request())
    }
}

/// `error` and each of its sources, joined by ": " (as the binary prints
/// errors), for logs and the reasons a port or camera keeps.
pub fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(e) = source {
        text.push_str(": ");
        text.push_str(&e.to_string());
        source = e.source();
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_one_value_slot_keeps_the_newest() {
        let slot = Latest::new();
        assert!(!slot.put(1));
        assert!(slot.put(2), "the second value pushes the first out");
        assert_eq!(slot.take(), Some(2));
        assert_eq!(slot.take(), None);
        assert_eq!(slot.overwritten(), 1);
    }

    #[test]
    fn a_box_of_four_keeps_the_newest_four_in_order() {
        let mailbox = Latest::with_capacity(4);
        for i in 0..10 {
            mailbox.put(i);
        }
        assert_eq!(mailbox.drain(), vec![6, 7, 8, 9]);
        assert_eq!(mailbox.overwritten(), 6);
    }

    #[test]
    fn a_waiting_taker_wakes_on_a_value_and_on_close() {
        let slot = Latest::shared(1);
        let taker = {
            let slot = slot.clone();
            std::thread::spawn(move || (slot.take_wait(), slot.take_wait()))
        };
        std::thread::sleep(Duration::from_millis(20));
        slot.put("gaze");
        std::thread::sleep(Duration::from_millis(20));
        slot.close();
        assert_eq!(taker.join().unwrap(), (Some("gaze"), None));
        assert!(!slot.put("late"), "a closed box drops what comes");
        assert_eq!(slot.take(), None);
    }

    #[test]
    fn drain_wait_returns_empty_after_its_timeout() {
        let mailbox: Latest<u8> = Latest::with_capacity(4);
        let start = Instant::now();
        assert!(mailbox.drain_wait(Duration::from_millis(30)).is_empty());
        assert!(start.elapsed() >= Duration::from_millis(30));
    }

    #[test]
    fn clones_of_a_stop_flag_share_it() {
        let flag = StopFlag::new();
        let other = flag.clone();
        assert!(!other.is_requested());
        flag.request();
        assert!(other.is_requested());
    }
}

/// Counts a recurring event and says when to report it: at the 1st, 2nd,
/// 4th, 8th, ... occurrence, so a peer that sends a flood of bad messages
/// fills the log with about 20 lines per million, each with the count.
#[derive(Debug, Default)]
pub struct Throttle {
    count: std::sync::atomic::AtomicU64,
}

impl Throttle {
    pub const fn new() -> Self {
        Self {
            count: std::sync::atomic::AtomicU64::new(0),
        }
    }

    /// One more occurrence; `Some(count so far)` when this one is to be reported.
    pub fn note(&self) -> Option<u64> {
        let n = self.count.fetch_add(1, Ordering::Relaxed) + 1;
        n.is_power_of_two().then_some(n)
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod throttle_tests {
    use super::Throttle;

    #[test]
    fn reports_at_powers_of_two() {
        let t = Throttle::new();
        let reported: Vec<u64> = (0..1000).filter_map(|_| t.note()).collect();
        assert_eq!(reported, [1, 2, 4, 8, 16, 32, 64, 128, 256, 512]);
        assert_eq!(t.count(), 1000);
    }
}

/// Where gazexr keeps what must outlive a run (the eye axes' modes while
/// driven, the gaze link's counters): `$XDG_STATE_HOME/gazexr/NAME`, else
/// `~/.local/state/gazexr/NAME`; `None` without either variable. `NAME` is
/// made of `parts`, each reduced to ASCII letters and digits (a port name
/// such as `/icub/head` becomes `icub-head`).
pub fn state_file(kind: &str, parts: &[&str], extension: &str) -> Option<std::path::PathBuf> {
    let state = std::env::var_os("XDG_STATE_HOME")
        .filter(|s| !s.is_empty())
        .map(std::path::PathBuf::from)
        .or_else(|| {
            std::env::var_os("HOME").map(|h| std::path::Path::new(&h).join(".local/state"))
        })?;
    let mut name = kind.to_owned();
    for part in parts {
        name.push('-');
        name.extend(part.trim_matches('/').chars().map(|c| {
            if c.is_ascii_alphanumeric() {
                c
            } else {
                '-'
            }
        }));
    }
    Some(state.join("gazexr").join(format!("{name}.{extension}")))
}

/// Writes `text` to `path` whole or not at all: aside (a file of this
/// process's own), then renamed over the old file (a kill mid-write leaves
/// the old one).
pub fn write_whole(path: &std::path::Path, text: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut aside = path.as_os_str().to_owned();
    // Per process: a viewer and `gazexr robot` may keep one file.
    aside.push(format!(".{}.new", std::process::id()));
    std::fs::write(&aside, text)?;
    std::fs::rename(&aside, path)
}
