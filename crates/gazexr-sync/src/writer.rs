//! Slow writes off the threads that must not wait: a [`BackgroundWriter`]
//! is one thread with a bounded queue. The control and display threads
//! hand it lines (a trace, a frame log) and whole files (the view state,
//! the gaze link's counters) and go on at once; a disk that stalls, or a
//! pipe that nobody drains, costs lines (counted), never a tick or a frame.
//!
//! Lines go to the writer's one stream, in order, flushed after each batch
//! so that a run killed at any moment leaves whole lines. Whole files are
//! kept by path, the newest text replacing one not yet written, and written
//! through [`crate::write_whole`].

use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Lines a writer holds before it drops new ones: about 40 s of a
/// 100 Hz trace.
pub const DEFAULT_LINE_CAPACITY: usize = 4096;

/// How long [`BackgroundWriter::finish`] waits for the queued lines: a
/// sink that takes longer (a stalled pipe) loses them, counted, rather
/// than holding the run's end.
pub const FINISH_WITHIN: Duration = Duration::from_secs(3);

/// One thread that writes what it is handed, in order, without making the
/// hand-over wait. See the module's documentation.
pub struct BackgroundWriter {
    shared: Arc<Shared>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl std::fmt::Debug for BackgroundWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.shared.lock();
        f.debug_struct("BackgroundWriter")
            .field("queued_lines", &s.lines.len())
            .field("written", &s.written)
            .field("dropped", &s.dropped)
            .finish()
    }
}

struct Shared {
    state: Mutex<State>,
    /// The thread waits on it for work; callers of `flush` for progress.
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
}

#[derive(Default)]
struct State {
    lines: VecDeque<String>,
    line_capacity: usize,
    files: BTreeMap<PathBuf, String>,
    /// Jobs handed over so far, and done so far: `flush` waits for the one
    /// to reach the other.
    queued: u64,
    done: u64,
    written: u64,
    dropped: u64,
    /// The stream's first error; later lines are dropped.
    error: Option<std::io::Error>,
    closing: bool,
    /// The thread is left to itself: what it has not written is dropped.
    abandoned: bool,
    /// Lines the thread took and is writing.
    in_flight: u64,
}

/// What a writer did with its lines, when it finished.
#[derive(Debug)]
pub struct WriterReport {
    pub written: u64,
    /// Lines dropped because the queue was full (a sink slower than the
    /// lines came) or the stream had failed.
    pub dropped: u64,
    pub error: Option<std::io::Error>,
}

impl BackgroundWriter {
    /// A writer thread named `name`, writing lines to `stream` (none: only
    /// whole files), holding at most `line_capacity` lines.
    pub fn spawn(
        name: &str,
        stream: Option<Box<dyn Write + Send>>,
        line_capacity: usize,
    ) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                line_capacity: line_capacity.max(1),
                ..State::default()
            }),
            changed: Condvar::new(),
        });
        let theirs = shared.clone();
        let thread = std::thread::Builder::new()
            .name(format!("writer {name}"))
            .spawn(move || run(&theirs, stream))?;
        Ok(Self {
            shared,
            thread: Mutex::new(Some(thread)),
        })
    }

    /// Hands over one line (without its newline); `false` when it was
    /// dropped: the queue is full, or the stream failed.
    pub fn line(&self, line: String) -> bool {
        let mut s = self.shared.lock();
        if s.closing || s.error.is_some() || s.lines.len() >= s.line_capacity {
            s.dropped += 1;
            return false;
        }
        s.lines.push_back(line);
        s.queued += 1;
        drop(s);
        self.shared.changed.notify_all();
        true
    }

    /// Hands over `text` to be written whole to `path`; a text for the same
    /// path not yet written is replaced (only the newest matters).
    pub fn whole_file(&self, path: PathBuf, text: String) {
        let mut s = self.shared.lock();
        if s.files.insert(path, text).is_none() {
            s.queued += 1;
        }
        drop(s);
        self.shared.changed.notify_all();
    }

    /// Waits until everything handed over before this call is written.
    pub fn flush(&self) {
        self.flush_within(Duration::MAX);
    }

    /// [`Self::flush`], waiting at most `within` (a disk that hangs must not
    /// hold the process's end); whether everything was written.
    pub fn flush_within(&self, within: Duration) -> bool {
        let deadline = Instant::now().checked_add(within);
        let mut s = self.shared.lock();
        let target = s.queued;
        while s.done < target && !s.abandoned {
            let wait = match deadline {
                None => Duration::from_secs(3600),
                Some(d) => match d.checked_duration_since(Instant::now()) {
                    Some(left) if !left.is_zero() => left,
                    _ => return false,
                },
            };
            s = self
                .shared
                .changed
                .wait_timeout(s, wait)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        s.done >= target
    }

    /// Whether the stream failed (its later lines are dropped).
    pub fn failed(&self) -> bool {
        self.shared.lock().error.is_some()
    }

    /// Lines written so far.
    pub fn written(&self) -> u64 {
        self.shared.lock().written
    }

    /// Lines dropped so far.
    pub fn dropped(&self) -> u64 {
        self.shared.lock().dropped
    }

    /// Writes what is queued, within [`FINISH_WITHIN`], stops the thread
    /// and reports.
    pub fn finish(self) -> WriterReport {
        self.close(FINISH_WITHIN);
        let mut s = self.shared.lock();
        WriterReport {
            written: s.written,
            dropped: s.dropped,
            error: s.error.take(),
        }
    }

    /// Waits up to `within` for the queue to be written; then stops the
    /// thread, or, if it is stuck in a write, leaves it and counts what it
    /// had not written as dropped.
    fn close(&self, within: Duration) {
        let deadline = Instant::now() + within;
        let mut s = self.shared.lock();
        if s.closing {
            return;
        }
        let target = s.queued;
        while s.done < target {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            s = self
                .shared
                .changed
                .wait_timeout(s, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        s.closing = true;
        let stuck = s.done < target;
        if stuck {
            s.abandoned = true;
            s.dropped += s.lines.len() as u64 + s.in_flight;
            s.lines.clear();
        }
        drop(s);
        self.shared.changed.notify_all();
        let thread = self.thread.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let (Some(t), false) = (thread, stuck) {
            let _ = t.join();
        }
    }
}

impl Drop for BackgroundWriter {
    fn drop(&mut self) {
        self.close(FINISH_WITHIN);
    }
}

/// The process's writer for small state files (the view state, the gaze
/// link's counters), started on first use. It has no stream.
pub fn state_writer() -> &'static BackgroundWriter {
    static WRITER: OnceLock<BackgroundWriter> = OnceLock::new();
    WRITER.get_or_init(|| {
        // Without a thread the files are written by `flush`'s caller:
        // never, so a failure to spawn is loud.
        BackgroundWriter::spawn("state files", None, 1)
            .unwrap_or_else(|e| panic!("cannot start the state-file writer thread: {e}"))
    })
}

fn run(shared: &Shared, mut stream: Option<Box<dyn Write + Send>>) {
    let mut failed_files: BTreeMap<PathBuf, ()> = BTreeMap::new();
    loop {
        let (lines, files) = {
            let mut s = shared.lock();
            while s.lines.is_empty() && s.files.is_empty() && !s.closing {
                s = shared.changed.wait(s).unwrap_or_else(|p| p.into_inner());
            }
            if s.lines.is_empty() && s.files.is_empty() {
                return;
            }
            s.in_flight = s.lines.len() as u64;
            (std::mem::take(&mut s.lines), std::mem::take(&mut s.files))
        };
        let (count, jobs) = (lines.len() as u64, (lines.len() + files.len()) as u64);
        let result = match stream.as_mut() {
            Some(w) if count > 0 => write_lines(w.as_mut(), &lines),
            _ => Ok(()),
        };
        for (path, text) in files {
            match crate::write_whole(&path, &text) {
                Ok(()) => {
                    failed_files.remove(&path);
                }
                // Said once a path until it works again.
                Err(e) => {
                    if failed_files.insert(path.clone(), ()).is_none() {
                        log::warn!("cannot write {}: {e}", path.display());
                    }
                }
            }
        }
        let mut s = shared.lock();
        if s.abandoned {
            // Counted as dropped when it was left; the report is out.
            return;
        }
        s.in_flight = 0;
        match result {
            // Without a stream (it failed before) the lines went nowhere.
            Ok(()) if stream.is_none() => s.dropped += count,
            Ok(()) => s.written += count,
            Err(e) => {
                s.dropped += count;
                s.error.get_or_insert(e);
                stream = None;
            }
        }
        s.done += jobs;
        drop(s);
        shared.changed.notify_all();
    }
}

fn write_lines(w: &mut dyn Write, lines: &VecDeque<String>) -> std::io::Result<()> {
    for line in lines {
        w.write_all(line.as_bytes())?;
        w.write_all(b"\n")?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    /// A sink that takes a byte only while `open` is set.
    struct Gate {
        open: Arc<AtomicBool>,
        out: Arc<Mutex<Vec<u8>>>,
    }

    impl Write for Gate {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            while !self.open.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(1));
            }
            self.out.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_stalled_sink_never_makes_the_hand_over_wait_and_drops_past_capacity() {
        let open = Arc::new(AtomicBool::new(false));
        let out = Arc::new(Mutex::new(Vec::new()));
        let gate = Gate {
            open: open.clone(),
            out: out.clone(),
        };
        let w = BackgroundWriter::spawn("test", Some(Box::new(gate)), 8).unwrap();
        let t0 = Instant::now();
        let taken = (0..100).filter(|i| w.line(format!("line {i}"))).count();
        let handed_s = t0.elapsed().as_secs_f64();
        assert!(handed_s < 0.5, "hand-over took {handed_s} s");
        // The first line may already be with the stalled sink; 8 wait.
        assert!((8..=9).contains(&taken), "{taken} taken");
        open.store(true, Ordering::SeqCst);
        let report = w.finish();
        assert_eq!(report.written, taken as u64);
        assert_eq!(report.dropped, 100 - taken as u64);
        let text = String::from_utf8(out.lock().unwrap().clone()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), taken);
        assert_eq!(lines[0], "line 0", "in order, from the first");
    }

    /// A sink that never takes its lines does not hold the end: they are
    /// dropped, counted, after the deadline.
    #[test]
    fn finishing_on_a_stuck_sink_gives_up_after_its_deadline() {
        let open = Arc::new(AtomicBool::new(false));
        let gate = Gate {
            open: open.clone(),
            out: Arc::new(Mutex::new(Vec::new())),
        };
        let w = BackgroundWriter::spawn("stuck", Some(Box::new(gate)), 8).unwrap();
        for i in 0..5 {
            w.line(format!("line {i}"));
        }
        let t0 = Instant::now();
        w.close(Duration::from_millis(200));
        let waited_s = t0.elapsed().as_secs_f64();
        assert!((0.15..1.0).contains(&waited_s), "waited {waited_s} s");
        let s = w.shared.lock();
        assert_eq!(s.written, 0);
        assert!(s.dropped >= 4, "{} dropped", s.dropped);
        drop(s);
        open.store(true, Ordering::SeqCst);
    }

    #[test]
    fn whole_files_keep_the_newest_text_and_flush_waits_for_them() {
        let dir = std::env::temp_dir().join(format!("gazexr-writer-{}", std::process::id()));
        let path = dir.join("state.txt");
        let w = BackgroundWriter::spawn("files", None, 1).unwrap();
        for i in 0..50 {
            w.whole_file(path.clone(), format!("v{i}"));
        }
        w.flush();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "v49");
        drop(w);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn a_failed_stream_keeps_its_first_error_and_drops_the_rest() {
        struct Broken;
        impl Write for Broken {
            fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
                Err(std::io::Error::other("disk full"))
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let w = BackgroundWriter::spawn("broken", Some(Box::new(Broken)), 16).unwrap();
        assert!(w.line("a".into()));
        w.flush();
        assert!(w.failed());
        assert!(!w.line("b".into()));
        let report = w.finish();
        assert_eq!(report.written, 0);
        assert_eq!(report.dropped, 2);
        assert_eq!(report.error.unwrap().to_string(), "disk full");
    }
}
