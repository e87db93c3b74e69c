//! `gazexr robot`'s gaze port against peers that do not play by the rules,
//! on real YARP 3.5: connections that open and close by the thousand, that
//! say hello and then nothing, or drip bytes. What is measured is the
//! process's own: its descriptors (`/proc/PID/fd`) and CPU time
//! (`/proc/PID/stat`), and when a real viewer gets through.

use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use gazexr::gaze::link::{unix_now_s, GazeSender};
use gazexr_test_support::temp_dir;
use gazexr_test_support::yarp::*;
use gazexr_yarp::wire::Connection;
use gazexr_yarp::Limits;

use super::yarp_robot::{gazexr_robot, robot_extra, trace, up_left_gaze, wait_exit};

const GAZE_PORT: &str = "/gazexr/gaze:i";

/// Kills the process when a test ends early (a failed assertion), so the
/// next test does not meet a `gazexr robot` still serving the ports.
struct KillOnDrop(u32);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = std::process::Command::new("kill")
            .args(["-9", &self.0.to_string()])
            .stderr(std::process::Stdio::null())
            .status();
    }
}

fn descriptors(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

/// User plus system CPU time of `pid`, seconds.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // Fields after the command's closing parenthesis; utime and stime are 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// The share of one core `pid` used over `span`.
fn cpu_share(pid: u32, span: Duration) -> f64 {
    let before = cpu_s(pid);
    std::thread::sleep(span);
    (cpu_s(pid) - before) / span.as_secs_f64()
}

/// `gazexr robot` up with its gaze port registered; the port's address.
fn robot_with_gaze_port(
    ns: &gazexr_yarp::name::NameServer,
    dir: &std::path::Path,
    extra_args: &[&str],
) -> (std::process::Child, SocketAddr) {
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let mut args = vec![
        "--exit-after-s",
        "90",
        "--quiet",
        "--trace",
        trace_path.to_str().unwrap(),
    ];
    args.extend_from_slice(extra_args);
    let child = gazexr_robot(&args, &log);
    wait_for_port(ns, GAZE_PORT, Duration::from_secs(15));
    let addr = ns.query(GAZE_PORT).unwrap().socket_addr().unwrap();
    // Let start-up settle (threads, the head link) before counting.
    std::thread::sleep(Duration::from_millis(1500));
    (child, addr)
}

#[test]
fn ten_thousand_connect_and_close_leave_no_descriptor_and_no_spin() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("ten_thousand_connect_and_close_leave_no_descriptor_and_no_spin") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-churn");
    let (mut child, addr) = robot_with_gaze_port(&ns, dir.path(), &[]);
    let _kill = KillOnDrop(child.id());
    let pid = child.id();
    let before = descriptors(pid);
    let refused = (0..10_000)
        .filter(|_| TcpStream::connect_timeout(&addr, Duration::from_secs(2)).is_err())
        .count();
    // Closed connections are released as soon as the threads see EOF:
    // polled, within 2 s.
    let closed = Instant::now();
    let mut after = descriptors(pid);
    while after > before + 2 && closed.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(10));
        after = descriptors(pid);
    }
    let idle = cpu_share(pid, Duration::from_secs(2));
    eprintln!(
        "descriptors {before} before, {after} after 10000 connect/close; CPU {:.1} % of a core",
        idle * 100.0
    );
    let alive = child.try_wait().ok().flatten().is_none();
    eprintln!("{refused} of 10000 connections refused; gazexr robot still running: {alive}");
    assert_eq!(refused, 0, "connections refused");
    assert!(after <= before + 2, "descriptors {before} → {after}");
    assert!(
        idle < 0.15,
        "busy after the churn: {:.0} % of a core",
        idle * 100.0
    );
    interrupt(&child);
    wait_exit(
        &mut child,
        Duration::from_secs(30),
        &dir.path().join("stderr.txt"),
    );
}

#[test]
fn a_viewer_gets_through_while_a_hundred_silent_connections_are_held() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_viewer_gets_through_while_a_hundred_silent_connections_are_held")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-silent");
    let (mut child, addr) = robot_with_gaze_port(&ns, dir.path(), &[]);
    let _kill = KillOnDrop(child.id());
    // A peer that drips one byte every 300 ms: per-read timeouts never fire.
    let mut drip = TcpStream::connect(addr).expect("connect");
    let dripped = std::thread::spawn(move || {
        let t0 = Instant::now();
        // A valid tcp hello (carrier number 7777 + 3, name length, name),
        // then zeros: too slow to finish within the 2 s deadline.
        let mut bytes = gazexr_yarp::wire::yarp_number(7777 + 3).to_vec();
        bytes.extend_from_slice(&6i32.to_le_bytes());
        bytes.extend_from_slice(b"/drip\0");
        bytes.resize(200, 0);
        for b in bytes {
            if std::io::Write::write_all(&mut drip, &[b]).is_err() {
                return Some(t0.elapsed());
            }
            std::thread::sleep(Duration::from_millis(300));
        }
        None
    });
    // 100 peers that send a valid tcp hello and then nothing, kept open;
    // the later ones may be refused or cut off, which is what should happen.
    let silent: Vec<Connection> = (0..100)
        .filter_map(|i| {
            Connection::connect(
                addr,
                &format!("/hostile/{i}"),
                Duration::from_secs(2),
                Limits::default(),
            )
            .ok()
        })
        .collect();
    eprintln!("{} silent connections said hello", silent.len());
    // The real viewer.
    let sender = GazeSender::new(ns.clone(), GAZE_PORT, "/gazexr/test/gaze:o", None);
    let t0 = Instant::now();
    let gaze = up_left_gaze();
    let admitted = loop {
        sender.send(&gaze, unix_now_s());
        if sender.state().connected {
            break t0.elapsed();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the viewer was never admitted: {:?}",
            sender.state()
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    for _ in 0..200 {
        sender.send(&gaze, unix_now_s());
        std::thread::sleep(Duration::from_millis(10));
    }
    let cut_off = dripped.join().unwrap();
    eprintln!(
        "viewer admitted after {} ms; the drip cut off after {cut_off:?}",
        admitted.as_millis()
    );
    assert!(
        admitted < Duration::from_secs(3),
        "admitted after {admitted:?}"
    );
    let cut_off = cut_off.expect("the drip-fed connection was never cut off");
    assert!(
        cut_off < Duration::from_secs(5),
        "drip cut off after {cut_off:?}"
    );
    drop(silent);
    interrupt(&child);
    let log = dir.path().join("stderr.txt");
    wait_exit(&mut child, Duration::from_secs(30), &log);
    let fresh = trace(&dir.path().join("trace.jsonl"))
        .iter()
        .filter(|r| robot_extra(r)["gaze"] == "fresh")
        .count();
    assert!(fresh > 100, "{fresh} ticks with the viewer's gaze");
}

/// SIGKILL mid-motion: the trace holds every line written before the kill
/// (at most the last one cut), and `replay` takes it; the next start takes
/// the eyes again.
#[test]
fn a_sigkill_mid_motion_loses_no_trace_line_and_the_next_start_drives_the_eyes() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(_ns) = network("a_sigkill_mid_motion_loses_no_trace_line") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-kill");
    let dir = dir.path();
    let scenario = super::yarp_robot::scenario(dir, 30.0);
    let gaze = format!("scenario:{}", scenario.display());
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let mut child = gazexr_robot(
        &[
            "--gaze",
            &gaze,
            "--exit-after-s",
            "30",
            "--quiet",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    let _kill_child = KillOnDrop(child.id());
    std::thread::sleep(Duration::from_secs(4));
    child.kill().expect("SIGKILL gazexr robot");
    let _ = child.wait();
    assert_eye_modes("vel", "the eye axes after the kill");
    let text = std::fs::read_to_string(&trace_path).unwrap();
    let whole = text.matches('\n').count();
    let moving = text
        .lines()
        .take(whole)
        .filter_map(|l| gazexr::trace::TraceRecord::parse_line(l, 0).ok())
        .filter(|r| r.command.is_some_and(|c| c.version_deg_s != 0.0))
        .count();
    eprintln!("killed after 4 s: {whole} whole lines, {moving} with the eyes moving");
    assert!(whole > 300, "{whole} lines in 4 s");
    assert!(moving > 50, "the eyes were not moving when killed");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_gazexr"))
        .args(["replay", trace_path.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "replay: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let replayed = String::from_utf8_lossy(&out.stdout).lines().count();
    assert_eq!(replayed, whole, "replay kept every whole line");
    // The next start: the head left in velocity mode is taken again and moved.
    let (trace2, log2) = (dir.join("trace2.jsonl"), dir.join("stderr2.txt"));
    let mut again = gazexr_robot(
        &[
            "--gaze",
            &gaze,
            "--exit-after-s",
            "3",
            "--quiet",
            "--trace",
            trace2.to_str().unwrap(),
        ],
        &log2,
    );
    let _kill_again = KillOnDrop(again.id());
    wait_exit(&mut again, Duration::from_secs(30), &log2);
    let sent = trace(&trace2)
        .iter()
        .filter(|r| robot_extra(r)["sent"] == true)
        .count();
    assert!(sent > 100, "{sent} ticks commanded after the restart");
    // ... and at its exit the modes from before the kill (position) go back,
    // taken from the record the killed run left.
    let said = std::fs::read_to_string(&log2).unwrap();
    assert!(
        said.contains("did not put the eye axes' modes back"),
        "{said}"
    );
    assert_eye_modes("pos", "the modes found before the kill put back");
    reset_head_modes();
}

/// A process that connects to gazexr's state input naming itself the
/// head's `state:o` and streams `eyes_tilt = 30°` (beyond the 20° limit)
/// while the real head streams too: gazexr, with no gaze, must not move
/// the real eyes (read back with `yarp rpc`), and says that two
/// connections claim the head's name.
#[test]
fn an_encoder_impostor_moves_nothing() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("an_encoder_impostor_moves_nothing") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-impostor");
    let dir = dir.path();
    let (trace_path, log) = (dir.join("trace.jsonl"), dir.join("stderr.txt"));
    let mut child = gazexr_robot(
        &[
            "--exit-after-s",
            "30",
            "--quiet",
            "--trace",
            trace_path.to_str().unwrap(),
        ],
        &log,
    );
    let _kill_child = KillOnDrop(child.id());
    let state_in = "/gazexr/robot/head/state:i";
    wait_for_port(&ns, state_in, Duration::from_secs(15));
    std::thread::sleep(Duration::from_millis(1000));
    let before = yarp_encoders();
    let addr = ns.query(state_in).unwrap().socket_addr().unwrap();
    let mut impostor = Connection::connect(
        addr,
        "/icub/head/state:o",
        Duration::from_secs(2),
        Limits::default(),
    )
    .expect("the impostor connects");
    let mut fake = before.clone();
    fake[3] = 30.0;
    let payload = gazexr_yarp::bottle::encode(
        &fake
            .iter()
            .map(|v| gazexr_yarp::bottle::Value::Float64(*v))
            .collect::<Vec<_>>(),
    );
    let t0 = Instant::now();
    let mut sent = 0;
    while t0.elapsed() < Duration::from_secs(3) {
        // gazexr believes neither claimant, lets the head's link go and
        // reconnects on a new port, which cuts the impostor off.
        if impostor.send_data(None, &payload).is_err() {
            break;
        }
        sent += 1;
        std::thread::sleep(Duration::from_millis(10));
    }
    let after = yarp_encoders();
    drop(impostor);
    interrupt(&child);
    wait_exit(&mut child, Duration::from_secs(30), &log);
    let moved: Vec<f64> = (3..6).map(|j| (after[j] - before[j]).abs()).collect();
    let records = trace(&trace_path);
    let moving = records
        .iter()
        .filter(|r| r.command.is_some_and(|c| c.tilt_deg_s != 0.0))
        .count();
    let stderr = std::fs::read_to_string(&log).unwrap_or_default();
    let cut_after = t0.elapsed();
    eprintln!(
        "impostor: {sent} messages, cut off after {cut_after:?}; eyes moved {moved:?} deg; \
         {moving} ticks commanded tilt"
    );
    assert!(
        moved.iter().all(|m| *m < 0.5),
        "the eyes moved: {before:?} -> {after:?}"
    );
    assert_eq!(moving, 0, "ticks that commanded the tilt");
    for line in stderr
        .lines()
        .filter(|l| l.contains("claim") || l.contains("link"))
    {
        eprintln!("  gazexr robot: {line}");
    }
    // Said: a second connection claimed the head's name while the head's was open.
    assert!(
        stderr.contains("a second connection claims to be /icub/head/state:o"),
        "{stderr}"
    );
    reset_head_modes();
}

/// A port listening on all interfaces registers an address peers can use
/// (this machine's on the way to the name server), not `0.0.0.0`.
#[test]
fn a_port_on_all_interfaces_registers_a_reachable_address() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("a_port_on_all_interfaces_registers_a_reachable_address") else {
        return;
    };
    let any: std::net::IpAddr = std::net::Ipv4Addr::UNSPECIFIED.into();
    let name = "/gazexr/test/anyhost:i";
    let port = gazexr_yarp::port::InputPort::open(&ns, name, any, Limits::default()).unwrap();
    let contact = ns.query(name).unwrap();
    eprintln!("registered as {}:{}", contact.host, contact.port);
    assert_ne!(contact.host, "0.0.0.0");
    let addr = contact.socket_addr().unwrap();
    assert!(TcpStream::connect_timeout(&addr, Duration::from_secs(2)).is_ok());
    drop(port);
}

/// A fake name server that accepts and then `answer`s on each connection.
fn fake_name_server(answer: fn(TcpStream)) -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            std::thread::spawn(move || answer(stream));
        }
    });
    port
}

/// How long `gazexr robot` takes to give up on a name server at `port`,
/// and what it says (it is killed after 20 s).
fn robot_against_name_server(dir: &std::path::Path, port: u16) -> (Duration, String) {
    let config = dir.join("config.json");
    std::fs::write(
        &config,
        format!(r#"{{"robot": {{"name_server": {{"host": "127.0.0.1", "port": {port}}}}}}}"#),
    )
    .unwrap();
    let log = dir.join("stderr.txt");
    let t0 = Instant::now();
    let mut child = gazexr_robot(
        &["--config", config.to_str().unwrap(), "--exit-after-s", "30"],
        &log,
    );
    let _kill = KillOnDrop(child.id());
    while child.try_wait().unwrap().is_none() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    (
        t0.elapsed(),
        std::fs::read_to_string(&log).unwrap_or_default(),
    )
}

/// A name server that drips one byte every 300 ms, and one that never
/// answers: `gazexr robot` gives up on each within its 2 s deadline.
#[test]
fn a_slow_or_silent_name_server_is_given_up_on_within_the_deadline() {
    let dir = temp_dir("yarp-hostile-ns");
    let drip = fake_name_server(|mut s| {
        for b in gazexr_yarp::wire::yarp_number(10000)
            .iter()
            .cycle()
            .take(1000)
        {
            if std::io::Write::write_all(&mut s, &[*b]).is_err() {
                return;
            }
            std::thread::sleep(Duration::from_millis(300));
        }
    });
    let silent = fake_name_server(|s| {
        std::thread::sleep(Duration::from_secs(60));
        drop(s);
    });
    for (what, port) in [("dripping", drip), ("silent", silent)] {
        let (took, stderr) = robot_against_name_server(dir.path(), port);
        eprintln!(
            "{what} name server: gazexr robot gave up after {} ms",
            took.as_millis()
        );
        assert!(took < Duration::from_secs(4), "{what}: {took:?}\n{stderr}");
        assert!(stderr.contains("name server"), "{what}: {stderr}");
    }
}

/// Sends `gaze` through `sender` every 10 ms for `span`.
fn send_for(sender: &GazeSender, span: Duration) {
    let t0 = Instant::now();
    while t0.elapsed() < span {
        sender.send(&up_left_gaze(), unix_now_s());
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The numbers `gazexr robot`'s summary line gives before `what`.
fn summary_count(stderr: &str, what: &str) -> u64 {
    let line = stderr
        .lines()
        .find(|l| l.contains("gaze port:"))
        .unwrap_or_else(|| panic!("no gaze port summary in {stderr}"));
    let before = line.split(&format!(" {what}")).next().unwrap_or_default();
    before
        .rsplit(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count before {what:?} in {line}"))
}

#[test]
fn with_a_key_set_untagged_and_replayed_gaze_moves_nothing() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("with_a_key_set_untagged_and_replayed_gaze_moves_nothing") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-key");
    let key_bytes = b"a test key of 32 bytes, not secret";
    std::fs::write(dir.path().join("gaze.key"), key_bytes).unwrap();
    // A relative path: taken from the config file's folder.
    let config = dir.path().join("config.json");
    std::fs::write(&config, r#"{"robot": {"gaze_key_file": "gaze.key"}}"#).unwrap();
    let (mut child, addr) =
        robot_with_gaze_port(&ns, dir.path(), &["--config", config.to_str().unwrap()]);
    let _kill = KillOnDrop(child.id());
    let tilt_version = || {
        let q = yarp_encoders();
        (q[3], q[4])
    };
    let at_start = tilt_version();

    // 1. A viewer without the key, 3 s at 100 Hz.
    let untagged = GazeSender::new(ns.clone(), GAZE_PORT, "/gazexr/test/gaze:o", None);
    send_for(&untagged, Duration::from_secs(3));
    let untagged_sent = untagged.state().sent;
    drop(untagged);
    let after_untagged = tilt_version();

    // 2. One message tagged for the viewer's name, recorded and sent again
    //    150 times under that name.
    let key = gazexr::gaze::auth::GazeKey::from_bytes(key_bytes).unwrap();
    let viewer = "/gazexr/test/gaze:o";
    let message = gazexr::gaze::link::GazeMessage {
        seq: 1,
        stamp_s: unix_now_s(),
        gaze: up_left_gaze(),
        head: gazexr::gaze::link::HeadItem::AtReference,
        face: None,
    };
    let recorded = message.encode_tagged(&key, (unix_now_s() * 1e6) as i64, viewer);
    let replay = |times: usize| {
        let mut replayer =
            Connection::connect(addr, viewer, Duration::from_secs(2), Limits::default())
                .expect("connect");
        for _ in 0..times {
            replayer
                .send_data(Some(&recorded.0), &recorded.1)
                .expect("send");
            std::thread::sleep(Duration::from_millis(10));
        }
    };
    replay(151);
    // A message under another key.
    let other_key =
        gazexr::gaze::auth::GazeKey::from_bytes(b"another key, also 32 bytes long").unwrap();
    let forged = message.encode_tagged(&other_key, i64::MAX - 1, viewer);
    let mut forger = Connection::connect(addr, viewer, Duration::from_secs(2), Limits::default())
        .expect("connect");
    for _ in 0..10 {
        forger.send_data(Some(&forged.0), &forged.1).expect("send");
    }
    drop(forger);
    let after_replay = tilt_version();

    // 3. The viewer with the key.
    std::thread::sleep(Duration::from_millis(300));
    let tagged = GazeSender::new(ns.clone(), GAZE_PORT, viewer, Some(key));
    send_for(&tagged, Duration::from_secs(3));
    let after_tagged = tilt_version();
    drop(tagged);

    interrupt(&child);
    let log = dir.path().join("stderr.txt");
    wait_exit(&mut child, Duration::from_secs(30), &log);
    let stderr = std::fs::read_to_string(&log).unwrap();
    let unauthenticated = summary_count(&stderr, "unauthenticated");
    let replayed = summary_count(&stderr, "replayed");

    // 4. `gazexr robot` restarted: the recording is still a replay.
    std::thread::sleep(Duration::from_millis(1500));
    let again_dir = dir.path().join("again");
    std::fs::create_dir_all(&again_dir).unwrap();
    std::fs::rename(dir.path().join("state"), again_dir.join("state")).unwrap();
    let (mut again, addr_again) =
        robot_with_gaze_port(&ns, &again_dir, &["--config", config.to_str().unwrap()]);
    let _kill_again = KillOnDrop(again.id());
    assert_eq!(addr_again.ip(), addr.ip());
    let before_restart_replay = tilt_version();
    let mut replayer = Connection::connect(
        addr_again,
        viewer,
        Duration::from_secs(2),
        Limits::default(),
    )
    .expect("connect");
    for _ in 0..50 {
        replayer
            .send_data(Some(&recorded.0), &recorded.1)
            .expect("send");
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(replayer);
    let after_restart_replay = tilt_version();
    interrupt(&again);
    let log_again = again_dir.join("stderr.txt");
    wait_exit(&mut again, Duration::from_secs(30), &log_again);
    let stderr_again = std::fs::read_to_string(&log_again).unwrap();
    let replayed_after_restart = summary_count(&stderr_again, "replayed");
    let moved = |a: (f64, f64), b: (f64, f64)| (b.0 - a.0).abs().max((b.1 - a.1).abs());
    eprintln!(
        "untagged: {untagged_sent} sent, eyes moved {:.3} deg; recorded message sent 151 times, \
         another key's 10 times: {unauthenticated} unauthenticated, {replayed} replayed, eyes \
         moved {:.3} deg; tagged viewer: eyes moved {:.2} deg; after a restart, the recording \
         50 times: {replayed_after_restart} replayed, eyes moved {:.3} deg",
        moved(at_start, after_untagged),
        moved(after_untagged, after_replay),
        moved(after_replay, after_tagged),
        moved(before_restart_replay, after_restart_replay),
    );
    assert!(
        untagged_sent > 100,
        "{untagged_sent} untagged messages sent"
    );
    assert_eq!(unauthenticated, untagged_sent + 10, "{stderr}");
    assert!(moved(at_start, after_untagged) < 0.05, "{stderr}");
    assert_eq!(replayed, 150, "{stderr}");
    // The one original message may move the eyes for its 0.1 s of freshness.
    assert!(moved(after_untagged, after_replay) < 1.0, "{stderr}");
    assert!(moved(after_replay, after_tagged) > 1.0, "{stderr}");
    assert_eq!(replayed_after_restart, 50, "{stderr_again}");
    assert!(
        moved(before_restart_replay, after_restart_replay) < 0.05,
        "{stderr_again}"
    );
}

/// `gazexr robot` allowed 48 descriptors, and more connections held open
/// than it has descriptors for: every further `accept` fails (EMFILE). The
/// accept loop backs off instead of retrying at once: the process stays
/// near idle, and a viewer gets through once the connections are gone.
#[test]
fn out_of_descriptors_the_accept_loop_backs_off_instead_of_spinning() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("out_of_descriptors_the_accept_loop_backs_off_instead_of_spinning")
    else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-emfile");
    let log = dir.path().join("stderr.txt");
    let exe = std::env::var("GAZEXR_ROBOT_TEST_EXE")
        .unwrap_or_else(|_| env!("CARGO_BIN_EXE_gazexr").into());
    let mut child = std::process::Command::new("bash")
        .args([
            "-c",
            r#"ulimit -n 48 && exec "$0" robot --exit-after-s 60 --quiet"#,
            &exe,
        ])
        .env("XDG_STATE_HOME", dir.path().join("state"))
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .expect("spawn gazexr robot");
    let _kill = KillOnDrop(child.id());
    let pid = child.id();
    wait_for_port(&ns, GAZE_PORT, Duration::from_secs(15));
    let addr = ns.query(GAZE_PORT).unwrap().socket_addr().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let idle = cpu_share(pid, Duration::from_secs(1));
    let base = descriptors(pid);
    // The first take the free descriptors; the rest wait in the listen
    // backlog, where each accept fails until the first are cut off (2 s).
    let held: Vec<TcpStream> = (0..80)
        .filter_map(|_| TcpStream::connect(addr).ok())
        .collect();
    std::thread::sleep(Duration::from_millis(300));
    let at_limit = descriptors(pid);
    let starved = cpu_share(pid, Duration::from_millis(1500));
    drop(held);
    std::thread::sleep(Duration::from_secs(3));
    let sender = GazeSender::new(ns.clone(), GAZE_PORT, "/gazexr/test/gaze:o", None);
    let t0 = Instant::now();
    while !sender.state().connected && t0.elapsed() < Duration::from_secs(10) {
        sender.send(&up_left_gaze(), unix_now_s());
        std::thread::sleep(Duration::from_millis(10));
    }
    let admitted = sender.state().connected;
    drop(sender);
    interrupt(&child);
    wait_exit(&mut child, Duration::from_secs(30), &log);
    let stderr = std::fs::read_to_string(&log).unwrap();
    eprintln!(
        "descriptors {base} -> {at_limit} of 48 with 80 connections held; CPU {:.1} % of a core \
         idle, {:.1} % while every accept failed; viewer admitted after: {admitted}",
        idle * 100.0,
        starved * 100.0
    );
    assert!(
        at_limit >= 46,
        "{at_limit} descriptors: the limit was not reached"
    );
    assert!(stderr.contains("accept failed"), "{stderr}");
    assert!(
        starved < idle + 0.15,
        "{:.0} % of a core while accept failed ({:.0} % idle)",
        starved * 100.0,
        idle * 100.0
    );
    assert!(admitted, "no viewer got through after the connections went");
}

/// Resident memory of `pid`, bytes.
fn rss_bytes(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb * 1024)
}

/// 300 connections that send garbage, a hello naming a 2 GB name, or a
/// message index announcing blocks of up to 2 GB (then some bytes, then
/// nothing): `gazexr robot` allocates none of it, keeps its descriptors,
/// and a viewer still gets through.
#[test]
fn garbage_and_huge_announced_lengths_cost_no_memory() {
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("garbage_and_huge_announced_lengths_cost_no_memory") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-garbage");
    let (mut child, addr) = robot_with_gaze_port(&ns, dir.path(), &[]);
    let _kill = KillOnDrop(child.id());
    let pid = child.id();
    let (rss_before, fds_before) = (rss_bytes(pid), descriptors(pid));
    let hello = |name_len: i32| {
        let mut b = gazexr_yarp::wire::yarp_number(7777 + 3).to_vec();
        b.extend_from_slice(&name_len.to_le_bytes());
        b
    };
    let mut garbage = 0x9e37_79b9_u32;
    let mut sent_bytes = 0usize;
    for i in 0..300 {
        let bytes: Vec<u8> = match i % 4 {
            0 => (0..1024)
                .map(|_| {
                    garbage ^= garbage << 13;
                    garbage ^= garbage >> 17;
                    garbage ^= garbage << 5;
                    garbage as u8
                })
                .collect(),
            1 => hello(i32::MAX),
            2 => {
                let mut b = hello(6);
                b.extend_from_slice(b"/huge\0");
                b.extend(gazexr_yarp::wire::message_index(&[8, i32::MAX]));
                b
            }
            _ => {
                let mut b = hello(6);
                b.extend_from_slice(b"/huge\0");
                b.extend(gazexr_yarp::wire::message_index(&[8, 60 << 20]));
                b.extend(std::iter::repeat_n(0u8, 64 << 10));
                b
            }
        };
        if let Ok(mut c) = TcpStream::connect(addr) {
            sent_bytes += bytes.len();
            let _ = std::io::Write::write_all(&mut c, &bytes);
        }
    }
    std::thread::sleep(Duration::from_millis(2500));
    let (rss_after, fds_after) = (rss_bytes(pid), descriptors(pid));
    let sender = GazeSender::new(ns.clone(), GAZE_PORT, "/gazexr/test/gaze:o", None);
    let t0 = Instant::now();
    while sender.state().sent < 50 && t0.elapsed() < Duration::from_secs(10) {
        sender.send(&up_left_gaze(), unix_now_s());
        std::thread::sleep(Duration::from_millis(10));
    }
    let sent = sender.state().sent;
    drop(sender);
    interrupt(&child);
    wait_exit(
        &mut child,
        Duration::from_secs(30),
        &dir.path().join("stderr.txt"),
    );
    let grew_mb = (rss_after as f64 - rss_before as f64) / 1e6;
    eprintln!(
        "300 hostile connections ({sent_bytes} bytes sent, up to 2 GB announced): RSS {:.1} -> \
         {:.1} MB ({grew_mb:+.1}), descriptors {fds_before} -> {fds_after}; the viewer then sent \
         {sent} messages",
        rss_before as f64 / 1e6,
        rss_after as f64 / 1e6
    );
    assert!(grew_mb < 16.0, "RSS grew {grew_mb:.1} MB");
    assert!(
        fds_after <= fds_before + 2,
        "descriptors {fds_before} -> {fds_after}"
    );
    assert!(sent >= 50, "the viewer sent {sent} messages");
}

/// A name server in front of the real one: it passes every connection on
/// until `hang` is set, then takes new connections and never answers.
fn hanging_name_server(
    real: SocketAddr,
    hang: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> u16 {
    use std::sync::atomic::Ordering;
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for client in listener.incoming().flatten() {
            if hang.load(Ordering::SeqCst) {
                std::thread::spawn(move || {
                    std::thread::sleep(Duration::from_secs(60));
                    drop(client);
                });
                continue;
            }
            let Ok(server) = TcpStream::connect(real) else {
                continue;
            };
            for (mut from, mut to) in [
                (client.try_clone().unwrap(), server.try_clone().unwrap()),
                (server, client),
            ] {
                std::thread::spawn(move || {
                    let _ = std::io::copy(&mut from, &mut to);
                    let _ = to.shutdown(std::net::Shutdown::Both);
                });
            }
        }
    });
    port
}

/// Ctrl-C while the name server hangs: `gazexr robot` still ends within
/// about 2 s (the stop waits at most 1.5 s for the head, each name at most
/// 0.3 s for the name server to take it back), and the eyes are stopped.
#[test]
fn ctrl_c_while_the_name_server_hangs_ends_within_two_seconds() {
    use std::sync::atomic::{AtomicBool, Ordering};
    let _g = NETWORK.lock().unwrap_or_else(|e| e.into_inner());
    let Some(ns) = network("ctrl_c_while_the_name_server_hangs_ends_within_two_seconds") else {
        return;
    };
    reset_head_modes();
    let dir = temp_dir("yarp-hostile-hung-ns");
    let hang = std::sync::Arc::new(AtomicBool::new(false));
    let (host, port) = name_server_address();
    let real: SocketAddr = format!("{host}:{port}").parse().unwrap();
    let proxy = hanging_name_server(real, hang.clone());
    let config = dir.path().join("config.json");
    std::fs::write(
        &config,
        format!(r#"{{"robot": {{"name_server": {{"host": "127.0.0.1", "port": {proxy}}}}}}}"#),
    )
    .unwrap();
    let (mut child, _) =
        robot_with_gaze_port(&ns, dir.path(), &["--config", config.to_str().unwrap()]);
    let _kill = KillOnDrop(child.id());
    hang.store(true, Ordering::SeqCst);
    std::thread::sleep(Duration::from_millis(200));
    let t0 = Instant::now();
    interrupt(&child);
    let log = dir.path().join("stderr.txt");
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "still running 20 s after Ctrl-C:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = t0.elapsed();
    let stderr = std::fs::read_to_string(&log).unwrap_or_default();
    eprintln!(
        "Ctrl-C with the name server hung: gazexr robot ended after {} ms ({status})",
        took.as_millis()
    );
    assert!(took <= Duration::from_millis(2000), "{took:?}\n{stderr}");
    assert!(status.success(), "{stderr}");
    // The eyes were told to stop, and their modes went back.
    assert_eye_modes("pos", "modes back after Ctrl-C");
}
