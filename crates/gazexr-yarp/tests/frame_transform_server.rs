//! `gazexr_yarp::frames` against YARP 3.5's own `frameTransformServer`
//! (`yarpdev --device frameTransformServer`, started and stopped here) on
//! the network of `.ci/yarp.sh start`: transforms set through
//! `TransformSetter` read back through the server's Get RPC, both with
//! `TransformGetter` and with YARP's own `yarp rpc`; a server killed and
//! started again is reconnected by the next call.
//!
//! Without that network (`source /tmp/gazexr-yarp/env`) the tests skip and
//! say why, except under CI (env `CI` set), where they fail.

use std::io::Write;
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Mutex};
use std::time::{Duration, Instant};

use gazexr_yarp::bottle::Value;
use gazexr_yarp::error_chain;
use gazexr_yarp::frames::{
    encode_set_transforms, unix_now_s, FrameServerConfig, FrameTransform, TransformGetter,
    TransformSetter, GET_PORT_YARP_3_5_0, RECONNECT_AFTER, SET_PORT_YARP_3_5_0,
};
use gazexr_yarp::name::NameServer;
use gazexr_yarp::{wire, Limits};

/// One server at a time: every server opens the Get NWS's fixed
/// streaming port `/frameTransformGet/tf:o`.
static SERVER: Mutex<()> = Mutex::new(());

const TIMEOUT: Duration = Duration::from_secs(2);
/// How long a server may take to open its ports.
const START_LIMIT: Duration = Duration::from_secs(20);

/// A peer `what` that a test needs, or the reason it is not there; as
/// `gazexr_test_support::require` (this crate's tests do not build the
/// app): under CI a missing peer is a failure, elsewhere a skip that says why.
fn require<T>(what: &str, found: Result<T, String>) -> Option<T> {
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

fn on_path(tool: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|p| std::env::split_paths(&p).any(|d| d.join(tool).is_file()))
}

/// The name server of `.ci/yarp.sh start`, or why it is not there.
fn network() -> Result<NameServer, String> {
    if std::env::var_os("GAZEXR_YARP_RUN").is_none()
        || std::env::var_os("YARP_CONFIG_HOME").is_none()
    {
        return Err(
            "no YARP network: run `.ci/yarp.sh install && .ci/yarp.sh start` \
                    and `source /tmp/gazexr-yarp/env` first"
                .into(),
        );
    }
    for tool in ["yarpdev", "yarp"] {
        if !on_path(tool) {
            return Err(format!(
                "`{tool}` is not on PATH (source /tmp/gazexr-yarp/env)"
            ));
        }
    }
    let ns = NameServer::from_yarp_config().map_err(|e| error_chain(&e))?;
    ns.check()
        .map_err(|e| format!("the name server does not answer: {}", error_chain(&e)))?;
    Ok(ns)
}

/// A `yarpdev --device frameTransformServer`, stopped (Ctrl-C, then
/// killed) when dropped, whatever the test's outcome.
struct Server {
    child: Option<Child>,
    log: tempfile::NamedTempFile,
}

impl Server {
    /// Starts the stock server with `args` (port names) and waits until its
    /// Get port answers; or why it did not come up.
    fn start(ns: &NameServer, get_port: &str, args: &[&str]) -> Result<Server, String> {
        let log = tempfile::NamedTempFile::new().map_err(|e| e.to_string())?;
        let out = log.reopen().map_err(|e| e.to_string())?;
        let err = log.reopen().map_err(|e| e.to_string())?;
        let child = Command::new("yarpdev")
            .args(["--device", "frameTransformServer"])
            .args(args)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|e| format!("yarpdev: {e}"))?;
        let mut server = Server {
            child: Some(child),
            log,
        };
        let mut probe = TransformGetter::new(ns, get_port, "/gazexr-test/frames/probe", TIMEOUT);
        let t0 = Instant::now();
        loop {
            if probe.get().is_ok() {
                return Ok(server);
            }
            if let Some(status) = server
                .child
                .as_mut()
                .and_then(|c| c.try_wait().ok().flatten())
            {
                return Err(format!(
                    "yarpdev --device frameTransformServer ended ({status}) before {get_port} \
                     answered (is YARP's frameTransformServer plugin installed?): {}",
                    server.log_tail()
                ));
            }
            if t0.elapsed() > START_LIMIT {
                return Err(format!(
                    "{get_port} did not answer within {START_LIMIT:?}: {}",
                    server.log_tail()
                ));
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(self.log.path()).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(8)..].join("\n")
    }

    /// Kills it as a crash would (SIGKILL: its ports stay registered).
    fn crash(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let Some(mut c) = self.child.take() else {
            return;
        };
        // Ctrl-C first: yarpdev then closes its ports and unregisters them.
        let _ = Command::new("kill")
            .args(["-INT", &c.id().to_string()])
            .status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = c.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = c.kill();
        let _ = c.wait();
    }
}

/// A unit quaternion (w, x, y, z) for `angle_rad` about the unit `axis`.
fn axis_angle(axis: [f64; 3], angle_rad: f64) -> [f64; 4] {
    let (s, c) = (angle_rad / 2.0).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

/// What the avatar publishes in one frame, at `stamp_unix_s`: a head
/// under the root, a hand, and a static child of the head.
fn avatar_frame(stamp_unix_s: f64, yaw_rad: f64) -> Vec<FrameTransform> {
    let s3 = 1.0 / 3f64.sqrt();
    vec![
        FrameTransform {
            parent: "openxr_origin".into(),
            child: "openxr_head".into(),
            is_static: false,
            stamp_unix_s,
            translation_m: [0.0123, 1.6789, -0.3141],
            rotation_wxyz: axis_angle([0.0, 1.0, 0.0], yaw_rad),
        },
        FrameTransform {
            parent: "openxr_origin".into(),
            child: "openxr_left_hand".into(),
            is_static: false,
            stamp_unix_s,
            translation_m: [-0.25, 1.1, -0.4],
            rotation_wxyz: axis_angle([s3, s3, -s3], 0.7),
        },
        FrameTransform {
            parent: "openxr_head".into(),
            child: "gaze_eyes_pose".into(),
            is_static: true,
            stamp_unix_s,
            translation_m: [0.0, 0.0, -0.05],
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
        },
    ]
}

fn sorted(mut v: Vec<FrameTransform>) -> Vec<FrameTransform> {
    v.sort_by(|a, b| (&a.parent, &a.child).cmp(&(&b.parent, &b.child)));
    v
}

// ------------------------------------------------- YARP's own `yarp rpc`

/// `yarp rpc PORT` with one text command; the reply after `Response: `.
fn yarp_rpc(port: &str, command: &str) -> String {
    let mut child = Command::new("yarp")
        .args(["rpc", port])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("yarp rpc");
    let mut stdin = child.stdin.take().expect("its stdin");
    writeln!(stdin, "{command}").expect("writing to yarp rpc");
    drop(stdin);
    // A watchdog: a `yarp rpc` that hangs must not hang the test.
    let pid = child.id();
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watching = done.clone();
    let watchdog = std::thread::spawn(move || {
        let t0 = Instant::now();
        while !watching.load(std::sync::atomic::Ordering::SeqCst) {
            if t0.elapsed() > Duration::from_secs(15) {
                let _ = Command::new("kill")
                    .args(["-KILL", &pid.to_string()])
                    .status();
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    let out = child.wait_with_output().expect("yarp rpc's output");
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    let _ = watchdog.join();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    text.lines()
        .find_map(|l| l.strip_prefix("Response: "))
        .unwrap_or_else(|| panic!("no response from yarp rpc {port} {command:?}: {text:?}"))
        .to_owned()
}

/// A Bottle's text as YARP prints it: words, quoted strings, nested lists.
#[derive(Debug, Clone, PartialEq)]
enum Text {
    Word(String),
    List(Vec<Text>),
}

fn parse_bottle_text(s: &str) -> Vec<Text> {
    fn list(chars: &mut std::iter::Peekable<std::str::Chars<'_>>) -> Vec<Text> {
        let mut items = Vec::new();
        while let Some(&c) = chars.peek() {
            match c {
                ')' => {
                    chars.next();
                    return items;
                }
                '(' => {
                    chars.next();
                    items.push(Text::List(list(chars)));
                }
                '"' => {
                    chars.next();
                    let mut w = String::new();
                    while let Some(c) = chars.next() {
                        match c {
                            '\\' => w.extend(chars.next()),
                            '"' => break,
                            c => w.push(c),
                        }
                    }
                    items.push(Text::Word(w));
                }
                c if c.is_whitespace() => {
                    chars.next();
                }
                _ => {
                    let mut w = String::new();
                    while let Some(&c) = chars.peek() {
                        if c.is_whitespace() || c == '(' || c == ')' {
                            break;
                        }
                        w.push(c);
                        chars.next();
                    }
                    items.push(Text::Word(w));
                }
            }
        }
        items
    }
    list(&mut s.chars().peekable())
}

/// `getTransformsRPC` through `yarp rpc`: `[ok] ((parent child stamp
/// static x y z qx qy qz qw) ...)`.
fn transforms_by_yarp_rpc(port: &str) -> (String, Vec<FrameTransform>) {
    let reply = yarp_rpc(port, "getTransformsRPC");
    let items = parse_bottle_text(&reply);
    let [Text::Word(ok), Text::List(list)] = items.as_slice() else {
        panic!("yarp rpc {port} getTransformsRPC answered {reply:?}");
    };
    assert_eq!(ok, "[ok]", "{reply}");
    let word = |t: &Text| match t {
        Text::Word(w) => w.clone(),
        Text::List(_) => panic!("a list where a word was expected in {reply}"),
    };
    let num = |t: &Text| -> f64 {
        word(t)
            .parse()
            .unwrap_or_else(|_| panic!("not a number: {t:?} in {reply}"))
    };
    let transforms = list
        .iter()
        .map(|t| {
            let Text::List(f) = t else {
                panic!("a transform that is not a list in {reply}");
            };
            assert_eq!(f.len(), 11, "{reply}");
            FrameTransform {
                parent: word(&f[0]),
                child: word(&f[1]),
                stamp_unix_s: num(&f[2]),
                is_static: word(&f[3]) == "1",
                translation_m: [num(&f[4]), num(&f[5]), num(&f[6])],
                rotation_wxyz: [num(&f[10]), num(&f[7]), num(&f[8]), num(&f[9])],
            }
        })
        .collect();
    (reply, transforms)
}

// ---------------------------------------------------------------- tests

/// The stock server on its YARP 3.5.0 names, as a lab starts it: what the
/// setter sends is what its Get RPC gives back, bit for bit through our
/// getter and to the printed digits through `yarp rpc`.
#[test]
fn the_stock_server_holds_what_the_setter_sends() {
    let Some(ns) = require("frame transform server (YARP 3.5)", network()) else {
        return;
    };
    let _one = SERVER.lock().unwrap_or_else(|p| p.into_inner());
    let server = Server::start(
        &ns,
        GET_PORT_YARP_3_5_0,
        &[
            "--name",
            "/gazexr-test/frames/stock",
            "--local_rpc",
            "/gazexr-test/frames/stock/rpc",
        ],
    );
    let Some(_server) = require("frame transform server (YARP 3.5)", server) else {
        return;
    };
    // The default config: YARP 3.5.0's names.
    let cfg = FrameServerConfig {
        local: "/gazexr-test/frames/client".into(),
        timeout: TIMEOUT,
        ..FrameServerConfig::default()
    };
    assert_eq!(
        (cfg.set_port.as_str(), cfg.get_port.as_str()),
        (SET_PORT_YARP_3_5_0, GET_PORT_YARP_3_5_0)
    );
    let mut setter = TransformSetter::from_config(&ns, &cfg);
    let mut getter = TransformGetter::from_config(&ns, &cfg);
    setter.clear_all().expect("clearAllRPC");
    assert_eq!(getter.get().expect("getTransformsRPC"), vec![]);

    let frame = avatar_frame(unix_now_s(), 0.3);
    setter.set(&frame).expect("setTransformsRPC");
    let got = getter.get().expect("getTransformsRPC");
    eprintln!("getTransformsRPC after one frame: {got:#?}");
    // Doubles travel as their 8 bytes: exactly what was sent.
    assert_eq!(sorted(got), sorted(frame.clone()));

    // A frame later: the dynamic poses are replaced, not added.
    let t1 = unix_now_s();
    let next = avatar_frame(t1, -0.2);
    setter.set(&next[..2]).expect("setTransformsRPC");
    let mut want = next[..2].to_vec();
    want.push(frame[2].clone());
    let got = getter.get().expect("getTransformsRPC");
    assert_eq!(sorted(got), sorted(want.clone()));

    // YARP's own tool reads the same through the same Get port; it prints
    // 21 significant digits, so the text parses back to the same doubles.
    let (text, by_yarp) = transforms_by_yarp_rpc(GET_PORT_YARP_3_5_0);
    eprintln!("yarp rpc {GET_PORT_YARP_3_5_0} getTransformsRPC: {text}");
    assert_eq!(sorted(by_yarp), sorted(want));

    // One call a VR frame: the round trip, over 200 calls.
    let t0 = Instant::now();
    for i in 0..200 {
        setter
            .set(&avatar_frame(unix_now_s(), i as f64 * 0.01))
            .expect("setTransformsRPC");
    }
    let per_call = t0.elapsed() / 200;
    eprintln!("setTransformsRPC with 3 transforms: {per_call:?} a call (mean of 200)");
    assert!(
        per_call < Duration::from_millis(11),
        "{per_call:?} a call is slower than 90 Hz"
    );

    setter
        .delete("openxr_head", "gaze_eyes_pose")
        .expect("deleteTransformRPC");
    let left = getter.get().expect("getTransformsRPC");
    assert_eq!(left.len(), 2, "{left:?}");
    assert!(left.iter().all(|t| t.child != "gaze_eyes_pose"));
}

/// The server killed (as a crash: its names stay registered) and started
/// again: calls in between fail at once, and the first call after it is
/// back succeeds on a new connection, with no restart of the client.
#[test]
fn a_restarted_server_is_reconnected_by_the_next_call() {
    let Some(ns) = require("frame transform server (YARP 3.5)", network()) else {
        return;
    };
    let _one = SERVER.lock().unwrap_or_else(|p| p.into_inner());
    const SET: &str = "/gazexr-test/frames/restart/set";
    const GET: &str = "/gazexr-test/frames/restart/get";
    let args = [
        "--name",
        "/gazexr-test/frames/restart",
        "--local_rpc",
        "/gazexr-test/frames/restart/rpc",
        "--ftSet_server_port",
        SET,
        "--ftGet_server_port",
        GET,
    ];
    let Some(mut server) = require(
        "frame transform server (YARP 3.5)",
        Server::start(&ns, GET, &args),
    ) else {
        return;
    };
    let mut setter = TransformSetter::new(&ns, SET, "/gazexr-test/frames/setter", TIMEOUT);
    let mut getter = TransformGetter::new(&ns, GET, "/gazexr-test/frames/getter", TIMEOUT);
    // A second client connected now and silent until after the restart:
    // its connection goes stale unseen.
    let mut quiet = TransformSetter::new(&ns, SET, "/gazexr-test/frames/quiet", TIMEOUT);
    quiet.set(&[]).expect("setTransformsRPC");
    let before = avatar_frame(unix_now_s(), 0.1);
    setter.set(&before).expect("setTransformsRPC");
    assert_eq!(
        sorted(getter.get().expect("getTransformsRPC")),
        sorted(before)
    );

    server.crash();
    let t0 = Instant::now();
    let down = setter.set(&avatar_frame(unix_now_s(), 0.2));
    let failed_in = t0.elapsed();
    let Err(e) = down else {
        panic!("setTransformsRPC succeeded with the server killed");
    };
    eprintln!(
        "with the server killed: {} (in {failed_in:?})",
        error_chain(&e)
    );
    assert!(
        failed_in < TIMEOUT,
        "a call to a dead server took {failed_in:?}"
    );
    assert!(
        getter.get().is_err(),
        "getTransformsRPC with the server killed"
    );

    drop(server);
    let t_restart = Instant::now();
    let _restarted = require(
        "frame transform server (YARP 3.5), again",
        Server::start(&ns, GET, &args),
    )
    .expect("the server starts again");
    eprintln!("the server was back in {:?}", t_restart.elapsed());
    // Past the client's wait between connection attempts (it failed last).
    std::thread::sleep(RECONNECT_AFTER + Duration::from_millis(100));
    let after = avatar_frame(unix_now_s(), 0.3);
    setter
        .set(&after)
        .expect("the first setTransformsRPC after the restart");
    let got = getter
        .get()
        .expect("the first getTransformsRPC after the restart");
    // A new storage: only what was set since.
    assert_eq!(sorted(got), sorted(after.clone()));
    // The client whose connection went stale unseen: its first call works.
    let hand = after[1].clone();
    quiet
        .set(std::slice::from_ref(&hand))
        .expect("the first call on a connection that went stale");
    eprintln!(
        "after the restart: the next calls reconnected (setter, getter, and the quiet \
         client whose connection was stale)"
    );
}

/// Unregisters a name of ours when dropped.
struct Registered<'a> {
    ns: &'a NameServer,
    name: &'static str,
}

impl Drop for Registered<'_> {
    fn drop(&mut self) {
        let _ = self
            .ns
            .command(&[Value::str("unregister"), Value::str(self.name)]);
    }
}

/// A fake Set port whose first connection takes a second call and closes
/// without answering (a server gone mid-call, alive when the call began):
/// the call is made again, once, on a new connection, and succeeds there.
#[test]
fn a_call_whose_connection_dies_under_it_is_made_again_on_a_new_one() {
    let Some(ns) = require("frame transform server (YARP 3.5)", network()) else {
        return;
    };
    const NAME: &str = "/gazexr-test/frames/flaky/set";
    let listener = TcpListener::bind("127.0.0.1:0").expect("a loopback listener");
    let port = listener.local_addr().expect("its address").port();
    ns.command(&[
        Value::str("register"),
        Value::str(NAME),
        Value::str("tcp"),
        Value::str("127.0.0.1"),
        Value::Int32(i32::from(port)),
    ])
    .expect("registering the fake port");
    let _registered = Registered {
        ns: &ns,
        name: NAME,
    };

    // What each connection heard: (connection, message bytes).
    let (heard_tx, heard) = mpsc::channel::<(usize, Vec<u8>)>();
    std::thread::spawn(move || {
        let ok = [
            &256i32.to_le_bytes()[..],
            &1i32.to_le_bytes(),
            &9i32.to_le_bytes(),
            b"ok\0\0",
        ]
        .concat();
        for (n, stream) in listener.incoming().take(2).enumerate() {
            let Ok(mut s) = stream else { return };
            let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
            if wire::read_hello(&mut s, "client").is_err()
                || s.write_all(&wire::yarp_number(i32::from(port))).is_err()
            {
                return;
            }
            for call in 0.. {
                let Ok(bytes) = wire::read_message_bytes(&mut s, "client", &Limits::default())
                else {
                    break;
                };
                let _ = heard_tx.send((n, bytes));
                if n == 0 && call == 1 {
                    let _ = s.shutdown(std::net::Shutdown::Both);
                    break;
                }
                // The reply, then the acknowledgement (YARP's order).
                if s.write_all(&ok).is_err() || s.write_all(&wire::yarp_number(0)).is_err() {
                    break;
                }
            }
        }
    });

    let mut setter = TransformSetter::new(&ns, NAME, "/gazexr-test/frames/setter", TIMEOUT);
    let first = avatar_frame(unix_now_s(), 0.1);
    setter.set(&first).expect("the first call");
    let second = avatar_frame(unix_now_s(), 0.2);
    setter
        .set(&second)
        .expect("the second call, made again on a new connection");
    let mut calls = Vec::new();
    while let Ok(c) = heard.recv_timeout(Duration::from_secs(2)) {
        calls.push(c);
        if calls.len() == 3 {
            break;
        }
    }
    let who: Vec<usize> = calls.iter().map(|(n, _)| *n).collect();
    assert_eq!(who, [0, 0, 1], "connections of the calls heard");
    // The same message twice: the one the dead connection took, then again.
    assert_eq!(calls[1].1, calls[2].1);
    assert!(calls[2].1.ends_with(&encode_set_transforms(&second)));
    eprintln!("a dead connection under a call: made again on a new one, {who:?}");
}
