//! The joypad server against YARP's own `JoypadControlClient` (3.5.0): a
//! small C++ program, built here against the YARP that `.ci/yarp.sh
//! install` put in its venv, opens the client on our server and prints
//! what it reads. It must read the counts, get its streams over `udp` (as
//! the stock client asks), and see a button press and a stick deflection
//! set on the Rust side at the right indices within a few 100 ms.
//!
//! The program waits for the button and axis streams before it reads a
//! stick: the stock client's `getStick` indexes its buffer unchecked, and
//! reads out of bounds before the first stick message has arrived.
//!
//! Needs `source /tmp/gazexr-yarp/env` (the network `.ci/yarp.sh start`
//! runs); without it the test says why and passes, unless `CI` is set.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use gazexr_yarp::joypad::{JoypadLayout, JoypadServer, JoypadServerConfig, JoypadState};
use gazexr_yarp::name::NameServer;
use gazexr_yarp::output::Carrier;

const PREFIX: &str = "/gazexr-test/joypad/server";
const LOCAL: &str = "/gazexr-test/joypad/client";

/// `Some` where found; else skips with the reason, or fails under `CI`
/// (as `gazexr_test_support::require`).
fn require<T>(what: &str, found: Result<T, String>) -> Option<T> {
    match found {
        Ok(v) => Some(v),
        Err(why) if std::env::var_os("CI").is_some() => {
            panic!("{what}: {why} (CI is set, so this is a failure)")
        }
        Err(why) => {
            eprintln!("skipping {what}: {why}");
            None
        }
    }
}

/// The YARP install and network the tests use, or why not.
fn yarp() -> Result<(PathBuf, NameServer), String> {
    let root = std::env::var_os("YARP_ROOT")
        .filter(|_| {
            std::env::var_os("GAZEXR_YARP_RUN").is_some()
                && std::env::var_os("YARP_CONFIG_HOME").is_some()
        })
        .map(PathBuf::from)
        .ok_or("no YARP network: run `.ci/yarp.sh install && .ci/yarp.sh start` and `source /tmp/gazexr-yarp/env` first")?;
    let ns = NameServer::from_yarp_config().map_err(|e| format!("name server: {e}"))?;
    ns.check()
        .map_err(|e| format!("the name server does not answer: {e}"))?;
    Ok((root, ns))
}

/// Builds the client program against YARP at `root`, into `dir`.
fn build_client(root: &Path, dir: &Path) -> Result<PathBuf, String> {
    let source = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/joypad_client.cpp");
    let exe = dir.join("joypad_client");
    let lib = root.join("lib");
    let out = Command::new("c++")
        .args(["-std=c++17", "-O1", "-o"])
        .arg(&exe)
        .arg(&source)
        .arg(format!("-I{}", root.join("include").display()))
        .arg(format!("-L{}", lib.display()))
        .args(["-lYARP_dev", "-lYARP_sig", "-lYARP_os", "-lYARP_init"])
        .arg(format!("-Wl,-rpath,{}", lib.display()))
        .output()
        .map_err(|e| format!("no C++ compiler (`c++`): {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "building {} failed: {}",
            source.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(exe)
}

/// Stops a child however the test ends, so that its ports unregister:
/// its stdin closed (the client program ends so), then Ctrl-C (as `yarp
/// read` wants it), then killed.
struct Killed(Child);

impl Killed {
    fn ended_within(&mut self, limit: Duration) -> bool {
        let until = Instant::now() + limit;
        while Instant::now() < until {
            if let Ok(Some(_)) = self.0.try_wait() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        false
    }
}

impl Drop for Killed {
    fn drop(&mut self) {
        drop(self.0.stdin.take());
        if self.ended_within(Duration::from_millis(1500)) {
            return;
        }
        let _ = Command::new("kill")
            .args(["-INT", &self.0.id().to_string()])
            .status();
        if self.ended_within(Duration::from_millis(1500)) {
            return;
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The numbers of a `values b.. | a.. | s..` line.
fn parse_values(line: &str) -> Option<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    let rest = line.strip_prefix("values")?;
    let mut parts = rest.split('|').map(|p| {
        p.split_whitespace()
            .map(|x| x.parse::<f64>().unwrap_or(f64::NAN))
            .collect::<Vec<f64>>()
    });
    Some((parts.next()?, parts.next()?, parts.next()?))
}

fn close(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6)
}

#[test]
fn the_stock_joypad_client_reads_counts_and_values_over_udp() {
    let Some((root, ns)) = require("the stock JoypadControlClient test", yarp()) else {
        return;
    };
    let dir = tempfile::tempdir().expect("a temporary folder");
    let Some(exe) = require(
        "the stock JoypadControlClient test",
        build_client(&root, dir.path()),
    ) else {
        return;
    };

    let layout = JoypadLayout {
        buttons: 4,
        axes: 3,
        stick_dofs: vec![2, 2],
    };
    let cfg = JoypadServerConfig {
        prefix: PREFIX.to_owned(),
        ..JoypadServerConfig::default()
    };
    let server = JoypadServer::open(&ns, &cfg, layout.clone()).expect("the joypad server opens");

    let stderr_path = dir.path().join("client.stderr");
    let stderr = std::fs::File::create(&stderr_path).expect("a file for the client's log");
    let mut child = Killed(
        Command::new(&exe)
            .args([LOCAL, PREFIX, "30"])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("the client runs"),
    );
    let stdout = child.0.stdout.take().expect("its stdout");
    let (tx, lines) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let log = || std::fs::read_to_string(&stderr_path).unwrap_or_default();
    // The next line that `want` takes, within `limit`.
    let wait_for = |limit: Duration, want: &dyn Fn(&str) -> bool| -> Option<(String, Instant)> {
        let until = Instant::now() + limit;
        loop {
            let left = until.checked_duration_since(Instant::now())?;
            let line = lines.recv_timeout(left).ok()?;
            if want(&line) {
                return Some((line, Instant::now()));
            }
        }
    };

    let (counts, _) = wait_for(Duration::from_secs(20), &|l: &str| {
        l.starts_with("counts") || l.ends_with("failed") || l == "no-interface"
    })
    .unwrap_or_else(|| panic!("the client printed no counts; its log:\n{}", log()));
    eprintln!("client: {counts}");
    assert_eq!(
        counts,
        "counts ok=1 buttons=4 axes=3 sticks=2 dofs=2,2 hats=0 trackballs=0 touch=0",
        "its log:\n{}",
        log()
    );

    // The streams flow: the rest state arrives whole.
    let rest = |l: &str| {
        parse_values(l).is_some_and(|(b, a, s)| {
            close(&b, &[0.0; 4]) && close(&a, &[0.0; 3]) && close(&s, &[0.0; 4])
        })
    };
    let (line, _) = wait_for(Duration::from_secs(5), &rest)
        .unwrap_or_else(|| panic!("no rest state reached the client; its log:\n{}", log()));
    eprintln!("client at rest: {line}");

    let mut targets = server.stream_targets();
    targets.sort();
    eprintln!("stream connections: {targets:?}");
    let expected: Vec<(String, String, Carrier)> = ["axis", "buttons", "stick"]
        .iter()
        .map(|k| {
            (
                format!("{PREFIX}/{k}:o"),
                format!("{LOCAL}/{k}:i"),
                Carrier::Udp,
            )
        })
        .collect();
    assert_eq!(targets, expected);

    // A press of button 2, axis 1 at -0.25, stick 1 deflected.
    let pressed = JoypadState {
        buttons: vec![0.0, 0.0, 1.0, 0.0],
        axes: vec![0.0, -0.25, 0.0],
        sticks: vec![vec![0.0, 0.0], vec![0.5, -0.75]],
    };
    server
        .set_state(pressed)
        .expect("a state of the layout's shape");
    let set_at = Instant::now();
    let seen = |l: &str| {
        parse_values(l).is_some_and(|(b, a, s)| {
            close(&b, &[0.0, 0.0, 1.0, 0.0])
                && close(&a, &[0.0, -0.25, 0.0])
                && close(&s, &[0.0, 0.0, 0.5, -0.75])
        })
    };
    let (line, at) = wait_for(Duration::from_secs(2), &seen).unwrap_or_else(|| {
        panic!(
            "the press and the deflection did not reach the client; its log:\n{}",
            log()
        )
    });
    let latency_ms = at.duration_since(set_at).as_secs_f64() * 1e3;
    eprintln!("client after the press ({latency_ms:.0} ms): {line}");
    assert!(
        latency_ms < 500.0,
        "the press took {latency_ms:.0} ms to reach the client"
    );

    // A client that closes is dropped: its host refuses the datagrams.
    drop(child);
    let until = Instant::now() + Duration::from_secs(3);
    while !server.stream_targets().is_empty() && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(
        server.stream_targets(),
        [],
        "targets left after the client quit"
    );

    // A shape the layout does not have is refused, and changes nothing.
    assert!(server
        .set_state(JoypadState {
            buttons: vec![1.0],
            ..JoypadState::default()
        })
        .is_err());
}

/// `yarp connect SERVER/buttons:o READER tcp` (YARP's tool asks over the
/// `text_ack` carrier) and `yarp read`: the tcp path, and the Vector as a
/// Bottle reader prints it.
#[test]
fn yarp_connect_and_yarp_read_take_the_buttons_over_tcp() {
    let Some((_, ns)) = require("the yarp read joypad test", yarp()) else {
        return;
    };
    let prefix = "/gazexr-test/joypad/server-tcp";
    let reader_name = "/gazexr-test/joypad/reader";
    let cfg = JoypadServerConfig {
        prefix: prefix.to_owned(),
        ..JoypadServerConfig::default()
    };
    let layout = JoypadLayout {
        buttons: 3,
        axes: 0,
        stick_dofs: vec![],
    };
    let server = JoypadServer::open(&ns, &cfg, layout).expect("the joypad server opens");
    let mut reader = Killed(
        Command::new("yarp")
            .args(["read", reader_name])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the `yarp` tool"),
    );
    let stdout = reader.0.stdout.take().expect("its stdout");
    let (tx, lines) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    // The reader is up once the name server knows it.
    let until = Instant::now() + Duration::from_secs(10);
    while ns.query(reader_name).is_err() {
        assert!(Instant::now() < until, "yarp read never registered");
        std::thread::sleep(Duration::from_millis(50));
    }
    // YARP registers a port's name before it listens: the first tries may
    // find no one there.
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        let connected = Command::new("yarp")
            .args([
                "connect",
                &format!("{prefix}/buttons:o"),
                reader_name,
                "tcp",
            ])
            .output()
            .expect("yarp connect runs");
        if connected.status.success() {
            break;
        }
        assert!(
            Instant::now() < until,
            "yarp connect: {}",
            String::from_utf8_lossy(&connected.stderr)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        server.stream_targets(),
        [(
            format!("{prefix}/buttons:o"),
            reader_name.to_owned(),
            Carrier::Tcp
        )]
    );
    server
        .set_state(JoypadState {
            buttons: vec![0.0, 1.0, 0.0],
            ..JoypadState::default()
        })
        .expect("a state of the layout's shape");
    let until = Instant::now() + Duration::from_secs(3);
    loop {
        let left = until
            .checked_duration_since(Instant::now())
            .expect("yarp read printed no pressed button");
        let line = lines
            .recv_timeout(left)
            .expect("yarp read printed no pressed button");
        let values: Vec<f64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .collect();
        if values == [0.0, 1.0, 0.0] {
            eprintln!("yarp read: {line}");
            break;
        }
    }
}
