//! What the YARP tests share: finding the network that `.ci/yarp.sh start`
//! runs, and reading the fake head back with YARP's own `yarp rpc` tool.

use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::Mutex;

use gazexr_yarp::name::NameServer;

/// One test at a time on the shared network (one restarts the head):
/// every test of a binary that drives the head holds it.
pub static NETWORK: Mutex<()> = Mutex::new(());

/// The YARP network of `.ci/yarp.sh start` is up, or why not.
pub fn ready() -> Result<(), String> {
    let up = std::env::var_os("GAZEXR_YARP_RUN").is_some()
        && std::env::var_os("YARP_CONFIG_HOME").is_some();
    if up {
        Ok(())
    } else {
        Err(
            "no YARP network: run `.ci/yarp.sh install && .ci/yarp.sh start` \
             and `source /tmp/gazexr-yarp/env` first"
                .to_owned(),
        )
    }
}

/// The name server, or `None` (after saying why, see [`crate::require`])
/// when no YARP network was started for the tests.
pub fn network(test: &str) -> Option<NameServer> {
    crate::require(test, ready())?;
    Some(NameServer::from_yarp_config().expect("name server from YARP_CONFIG_HOME/yarp.conf"))
}

/// Run `yarp rpc PORT` with one command; return its reply text.
pub fn yarp_rpc(port: &str, command: &str) -> String {
    try_yarp_rpc(port, command)
        .unwrap_or_else(|text| panic!("no response from yarp rpc {port} {command:?}: {text:?}"))
}

/// [`yarp_rpc`], or what the tool printed when no reply came.
pub fn try_yarp_rpc(port: &str, command: &str) -> Result<String, String> {
    let mut child = Command::new("yarp")
        .args(["rpc", port])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("the `yarp` tool on PATH (from the env file)");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(format!("{command}\n").as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.lines()
        .find_map(|l| l.strip_prefix("Response: "))
        .map(str::to_string)
        .ok_or(text)
}

/// Send one line to `port` from an output port named `from`, as `yarp
/// write` does (a Bottle of its words), and wait for it to finish.
pub fn yarp_write(from: &str, port: &str, line: &str) {
    let mut child = Command::new("yarp")
        .args(["write", from, port])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the `yarp` tool on PATH (from the env file)");
    let mut stdin = child.stdin.take().unwrap();
    writeln!(stdin, "{line}").unwrap();
    drop(stdin);
    assert!(child.wait().unwrap().success(), "yarp write {port}");
}

/// All six encoder positions, as `yarp rpc` reports them.
pub fn yarp_encoders() -> Vec<f64> {
    let reply = yarp_rpc("/icub/head/rpc:i", "get encs");
    // [is] [encs] (a b c d e f) [tstamp] ...
    let inner = reply
        .split_once('(')
        .and_then(|(_, r)| r.split_once(')'))
        .map(|(l, _)| l)
        .unwrap_or_else(|| panic!("no encoder list in {reply:?}"));
    inner
        .split_whitespace()
        .map(|x| {
            x.parse()
                .unwrap_or_else(|_| panic!("bad number {x:?} in {reply:?}"))
        })
        .collect()
}

/// The control mode of axis `j`, as `yarp rpc` reports it (e.g. "vel").
pub fn yarp_mode(j: usize) -> String {
    let reply = yarp_rpc("/icub/head/rpc:i", &format!("get icmd cmod {j}"));
    // [is] J [mode] ...
    let words: Vec<&str> = reply.split_whitespace().collect();
    words
        .get(2)
        .copied()
        .unwrap_or_default()
        .trim_matches(['[', ']'])
        .to_string()
}

/// Put every joint (the neck's 0-2, the eyes' 3-5) back in position mode at
/// zero, as the head starts: an earlier test may have left them elsewhere,
/// or in velocity mode.
pub fn reset_head_modes() {
    for j in 0..6 {
        yarp_rpc("/icub/head/rpc:i", &format!("set icmd cmod {j} pos"));
        assert_eq!(yarp_mode(j), "pos");
        // fakeMotionControl moves there at once.
        yarp_rpc("/icub/head/rpc:i", &format!("set pos {j} 0.0"));
    }
}

/// Run `.ci/yarp.sh` with `args` (words, e.g. `"stop-camera right"`).
pub fn script(args: &str) {
    let script = std::env::var("GAZEXR_YARP_SCRIPT").expect("GAZEXR_YARP_SCRIPT");
    let st = Command::new("bash")
        .arg(&script)
        .args(args.split_whitespace())
        .status()
        .unwrap();
    assert!(st.success(), "{script} {args} failed");
}

/// The colour fakeFrameGrabber's `grid` pattern has at (x, y) of a w x h
/// image: red grows with x, green with y (blue marks one moving row).
pub fn grid_rg(x: u32, y: u32, w: u32, h: u32) -> (u8, u8) {
    let r = (0.5 + 255.0 * x as f64 / (w - 1) as f64) as u8;
    let g = (0.5 + 255.0 * y as f64 / (h - 1) as f64) as u8;
    (r, g)
}

/// The name server's address, as `yarp.conf` under `YARP_CONFIG_HOME` has it.
pub fn name_server_address() -> (String, u16) {
    let dir = std::env::var("YARP_CONFIG_HOME").expect("YARP_CONFIG_HOME");
    let text = std::fs::read_to_string(format!("{dir}/yarp.conf")).expect("yarp.conf");
    let mut words = text.split_whitespace();
    let host = words.next().expect("host in yarp.conf").to_owned();
    let port = words
        .next()
        .and_then(|p| p.parse().ok())
        .expect("port in yarp.conf");
    (host, port)
}

/// Waits until port `name` takes connections (`limit` at most).
pub fn wait_for_port(ns: &NameServer, name: &str, limit: std::time::Duration) {
    let t0 = std::time::Instant::now();
    while !gazexr::robot::yarp::port_alive(ns, name) {
        assert!(t0.elapsed() < limit, "{name} never took connections");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// The eye joints' (axes 3-5) control mode is `mode`, read by `yarp rpc`.
pub fn assert_eye_modes(mode: &str, why: &str) {
    for j in 3..6 {
        assert_eq!(yarp_mode(j), mode, "axis {j}: {why}");
    }
}

/// Ctrl-C for a child process (SIGINT, as `kill -INT` sends it).
pub fn interrupt(child: &std::process::Child) {
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(sent, "kill -INT {}", child.id());
}

/// `yarp rpcserver PORT` standing in for an emotion interface: it answers
/// each call with the next of `replies` lines; its stdout, what it heard.
pub fn rpc_recorder(port: &str, replies: usize) -> std::process::Child {
    // Line-buffered: killed, it loses nothing it printed.
    let mut child = Command::new("stdbuf")
        .args(["-oL", "yarp", "rpcserver", port])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp rpcserver");
    let answers = "[ok]\n".repeat(replies);
    child
        .stdin
        .as_mut()
        .unwrap()
        .write_all(answers.as_bytes())
        .unwrap();
    child
}

/// The `set` commands an rpcserver heard, as `part code` (vocabs unbracketed).
pub fn sets_heard(child: std::process::Child) -> Vec<String> {
    calls_heard(child)
        .into_iter()
        .filter_map(|m| m.strip_prefix("set ").map(str::to_owned))
        .collect()
}

/// Every call an rpcserver heard, as text (vocabs unbracketed, strings unquoted).
pub fn calls_heard(child: std::process::Child) -> Vec<String> {
    let mut child = child;
    let _ = child.kill();
    let out = child.wait_with_output().expect("rpcserver output");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.strip_prefix("Message: "))
        .map(|m| m.replace(['[', ']', '"'], ""))
        .collect()
}
