use std::net::UdpSocket;
use std::time::{Duration, Instant};

use gazexr_core::stereo::Eye;

use super::*;
use crate::seal::{Direction, Opener, Sealer, VideoKey};
use crate::wire::tests::frame;
use crate::wire::{
    parse, Control, Fragments, Message, ReassemblerConfig, ReceiverReport, RepairRequest,
    WireConfig,
};

fn key() -> VideoKey {
    VideoKey::from_gaze_key_bytes(b"a gaze key of thirty-two bytes!!").expect("long enough")
}

fn loopback() -> SocketAddr {
    "127.0.0.1:0".parse().expect("an address")
}

/// Polls both ends until `done` or two seconds (a loaded machine is slow,
/// but loopback is not that slow).
fn pump(
    sender: &mut VideoSender,
    receiver: &mut VideoReceiver,
    mut done: impl FnMut(&mut VideoSender, &mut VideoReceiver) -> bool,
) -> bool {
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        sender.poll(Duration::ZERO).expect("sender polls");
        receiver
            .poll(Duration::from_millis(2))
            .expect("receiver polls");
        if done(sender, receiver) {
            return true;
        }
    }
    false
}

/// Keyframes of both cameras at once (the spacing has a test of its own).
fn unspaced() -> SenderConfig {
    SenderConfig {
        keyframe_spacing: Duration::ZERO,
        ..SenderConfig::default()
    }
}

/// Clears a new viewer's wish for a keyframe of each camera (the tests say
/// which frames are keyframes).
fn take_keyframe_wishes(sender: &mut VideoSender) {
    for eye in Eye::BOTH {
        sender.take_keyframe_request(eye);
    }
}

/// Sends the test frame of `camera` number `seq`.
fn send(sender: &mut VideoSender, camera: Eye, seq: u32, keyframe: bool, len: usize) {
    sender
        .send_frame(&frame(camera, seq, keyframe, len))
        .expect("sends");
}

/// Polls until the receiver hands out a frame of `camera`.
fn delivers(sender: &mut VideoSender, receiver: &mut VideoReceiver, camera: Eye) -> bool {
    pump(sender, receiver, |_, r| r.take_frame(camera).is_some())
}

/// A sender and a receiver that said hello to it.
fn pair(key: Option<VideoKey>, receiver_config: ReceiverConfig) -> (VideoSender, VideoReceiver) {
    let mut sender = VideoSender::bind(loopback(), key.clone(), unspaced()).expect("binds");
    let robot = sender.local_addr().expect("bound");
    let mut receiver = VideoReceiver::connect(robot, key, receiver_config).expect("connects");
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .viewer()
        .is_some()));
    assert_eq!(sender.viewer(), Some(receiver.local_addr().expect("bound")));
    (sender, receiver)
}

#[test]
fn frames_reach_the_viewer_that_said_hello_both_cameras() {
    let (mut sender, mut receiver) = pair(Some(key()), ReceiverConfig::default());
    // A new viewer: each camera's next frame should be a keyframe.
    assert!(sender.take_keyframe_request(Eye::Left));
    assert!(sender.take_keyframe_request(Eye::Right));
    let left = frame(Eye::Left, 0, true, 30_000);
    let right = frame(Eye::Right, 0, true, 20_000);
    let outcome = sender.send_frame(&left).expect("sends");
    assert_eq!(
        outcome,
        SendOutcome::Sent {
            datagrams: Fragments::new(&left, &WireConfig::default())
                .expect("fits")
                .fragment_count() as usize
        }
    );
    sender.send_frame(&right).expect("sends");
    let mut got = [None, None];
    assert!(pump(&mut sender, &mut receiver, |_, r| {
        for (i, eye) in Eye::BOTH.into_iter().enumerate() {
            if let Some(f) = r.take_frame(eye) {
                got[i] = Some(f);
            }
        }
        got.iter().all(Option::is_some)
    }));
    let [Some(l), Some(r)] = got else {
        unreachable!("both came")
    };
    assert_eq!((l.frame, r.frame), (left, right));
    // The fastest delivery maps the stamps: the first frame's age is zero.
    assert!((l.captured_local_unix_s - l.arrived_unix_s).abs() < 1e-6);
    let stats = receiver.stats();
    assert_eq!(stats.cameras[0].taken, 1);
    assert_eq!(stats.seal.forged + stats.seal.replayed, 0);
    assert!(stats.datagrams >= 45);
}

#[test]
fn before_any_hello_nothing_is_sent() {
    let mut sender =
        VideoSender::bind(loopback(), Some(key()), SenderConfig::default()).expect("binds");
    let f = frame(Eye::Left, 0, true, 100);
    assert_eq!(
        sender.send_frame(&f).expect("no error"),
        SendOutcome::NoViewer
    );
    assert_eq!(sender.stats().frames_without_viewer, 1);
    assert_eq!(sender.stats().datagrams_sent, 0);
}

/// The viewer's end without repair: a loss waits for a keyframe.
fn keyframe_only() -> ReceiverConfig {
    ReceiverConfig {
        reassembly: ReassemblerConfig::keyframe_only(),
        ..ReceiverConfig::default()
    }
}

#[test]
fn without_repair_a_lost_frame_brings_a_keyframe_request_to_the_sender() {
    let (mut sender, mut receiver) = pair(Some(key()), keyframe_only());
    take_keyframe_wishes(&mut sender);
    send(&mut sender, Eye::Left, 0, true, 3000);
    assert!(delivers(&mut sender, &mut receiver, Eye::Left));
    assert!(!receiver.needs_keyframe(Eye::Left));
    // Frame 1 is lost on the way; 2 comes.
    send(&mut sender, Eye::Left, 2, false, 3000);
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .take_keyframe_request(Eye::Left)));
    assert!(receiver.needs_keyframe(Eye::Left));
    assert_eq!(receiver.take_frame(Eye::Left), None);
    let stats = receiver.stats().cameras[0];
    assert_eq!(stats.assembly.lost, 1);
    assert_eq!(stats.assembly.held_for_keyframe, 1);
    assert!(stats.keyframe_requests_sent >= 1);
    // The keyframe answers it: shown, and no more requests.
    send(&mut sender, Eye::Left, 3, true, 3000);
    assert!(delivers(&mut sender, &mut receiver, Eye::Left));
    assert!(!receiver.needs_keyframe(Eye::Left));
}

#[test]
fn frames_not_taken_wait_in_order_and_past_the_bound_the_oldest_go() {
    let (mut sender, mut receiver) = pair(Some(key()), ReceiverConfig::default());
    let sent = MAX_FRAMES_WAITING as u32 + 2;
    for seq in 0..sent {
        send(&mut sender, Eye::Right, seq, true, 2000);
    }
    assert!(pump(&mut sender, &mut receiver, |_, r| r.stats().cameras
        [1]
    .assembly
    .completed
        == u64::from(sent)));
    let taken: Vec<u32> = std::iter::from_fn(|| receiver.take_frame(Eye::Right))
        .map(|f| f.frame.meta.frame_seq)
        .collect();
    assert_eq!(taken, (2..sent).collect::<Vec<_>>());
    assert_eq!(receiver.stats().cameras[1].skipped, 2);
}

#[test]
fn a_repair_for_a_frame_the_sender_never_sent_brings_a_keyframe() {
    let (mut sender, mut receiver) = pair(Some(key()), ReceiverConfig::default());
    take_keyframe_wishes(&mut sender);
    send(&mut sender, Eye::Left, 0, true, 3000);
    // Frame 1 never left (cut short at the robot, say); 2 did.
    send(&mut sender, Eye::Left, 2, false, 3000);
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .take_keyframe_request(Eye::Left)));
    let stats = sender.stats();
    assert!(stats.repair_requests >= 1);
    assert!(stats.repairs_gone >= 1);
    assert_eq!(stats.fragments_resent, 0);
    assert!(!sender.take_keyframe_request(Eye::Right));
}

/// What crossed a 2 ms path losing 5 % each way.
struct LossyRun {
    sender: VideoSender,
    receiver: VideoReceiver,
    proxy: crate::proxy::ProxyCounts,
}

/// 40 frames of five fragments (at 5 % loss one in four loses one), one
/// every 15 ms, from a sender set by `parity` through a proxy seeded with
/// `seed`: each frame arrives, in order, byte for byte.
fn through_a_lossy_path(parity: ParityPolicy, seed: u64) -> LossyRun {
    use crate::proxy::{Impairment, ImpairmentProxy, ProxyConfig};
    let config = SenderConfig {
        parity,
        ..unspaced()
    };
    let mut sender = VideoSender::bind(loopback(), Some(key()), config).expect("binds");
    let path = Impairment {
        delay: Duration::from_millis(2),
        loss: 0.05,
        ..Impairment::default()
    };
    let proxy = ImpairmentProxy::start(
        loopback(),
        sender.local_addr().expect("bound"),
        ProxyConfig::symmetric(path, seed),
    )
    .expect("proxy");
    let mut receiver =
        VideoReceiver::connect(proxy.listen_addr(), Some(key()), ReceiverConfig::default())
            .expect("connects");
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .viewer()
        .is_some()));
    take_keyframe_wishes(&mut sender);
    let frames = 40u32;
    let mut taken = Vec::new();
    for seq in 0..frames {
        send(&mut sender, Eye::Left, seq, seq == 0, 5500);
        let next = Instant::now() + Duration::from_millis(15);
        while Instant::now() < next {
            sender.poll(Duration::ZERO).expect("sender polls");
            receiver
                .poll(Duration::from_millis(1))
                .expect("receiver polls");
            taken.extend(std::iter::from_fn(|| receiver.take_frame(Eye::Left)));
        }
    }
    assert!(pump(&mut sender, &mut receiver, |_, r| {
        taken.extend(std::iter::from_fn(|| r.take_frame(Eye::Left)));
        taken.len() == frames as usize
    }));
    for (f, seq) in taken.iter().zip(0..) {
        assert_eq!(f.frame, frame(Eye::Left, seq, seq == 0, 5500));
    }
    let proxy = proxy.stop();
    assert!(proxy.to_client.lost > 0, "{proxy:?}");
    LossyRun {
        sender,
        receiver,
        proxy,
    }
}

#[test]
fn through_a_lossy_path_repairs_bring_every_frame_in_order() {
    // Repairs alone (parity would rebuild most losses first).
    let mut run = through_a_lossy_path(ParityPolicy::Off, 7);
    let stats = run.receiver.stats().cameras[0];
    assert!(stats.assembly.repaired > 0);
    assert_eq!(stats.assembly.lost, 0);
    assert!(run.sender.stats().fragments_resent >= stats.assembly.repaired);
    assert!(!run.sender.take_keyframe_request(Eye::Left));
}

/// One end of the link played by a bare socket and the sealer of its
/// direction: the robot a receiver dials, or a viewer a sender hears.
struct FakeEnd {
    socket: UdpSocket,
    sealer: Sealer,
}

impl FakeEnd {
    fn new(direction: Direction) -> Self {
        let socket = UdpSocket::bind(loopback()).expect("binds");
        socket
            .set_read_timeout(Some(Duration::from_secs(2)))
            .expect("timeout");
        Self {
            socket,
            sealer: Sealer::with_session_id(Some(&key()), direction, 42),
        }
    }

    fn seal(&mut self, body: &[u8]) -> Vec<u8> {
        let mut datagram = Vec::new();
        self.sealer.seal_into(body, &mut datagram);
        datagram
    }

    /// The robot's datagrams of a one-fragment keyframe.
    fn datagrams(&mut self, seq: u32) -> Vec<u8> {
        let f = frame(Eye::Left, seq, true, 500);
        let body = Fragments::new(&f, &WireConfig::default())
            .expect("fits")
            .next()
            .expect("one fragment");
        self.seal(&body)
    }

    /// The viewer's control message, to `robot`.
    fn say(&mut self, control: Control, robot: SocketAddr) {
        let mut body = Vec::new();
        control.encode_into(&mut body);
        let datagram = self.seal(&body);
        self.socket.send_to(&datagram, robot).expect("sends");
    }
}

#[test]
fn forged_replayed_and_foreign_datagrams_are_dropped_and_counted() {
    let mut robot = FakeEnd::new(Direction::RobotToViewer);
    let robot_addr = robot.socket.local_addr().expect("bound");
    let mut receiver =
        VideoReceiver::connect(robot_addr, Some(key()), ReceiverConfig::default()).expect("dials");
    // Its hello is sealed for the robot's direction.
    let mut buffer = [0u8; 2048];
    let (len, viewer) = robot.socket.recv_from(&mut buffer).expect("a hello");
    let mut opener = Opener::new(Some(key()), Direction::ViewerToRobot);
    let mut scratch = Vec::new();
    let opened = opener
        .open(&buffer[..len], &mut scratch)
        .expect("authentic");
    assert!(matches!(
        parse(opened.body),
        Ok(Message::Control(Control::Hello(_)))
    ));

    let real = robot.datagrams(0);
    let mut forged = real.clone();
    forged[40] ^= 1;
    let stranger = UdpSocket::bind(loopback()).expect("binds");
    robot.socket.send_to(&forged, viewer).expect("sends");
    stranger.send_to(&real, viewer).expect("sends");
    robot.socket.send_to(&real, viewer).expect("sends");
    robot.socket.send_to(&real, viewer).expect("sends");
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut shown = 0;
    while Instant::now() < deadline {
        receiver.poll(Duration::from_millis(5)).expect("polls");
        shown += usize::from(receiver.take_frame(Eye::Left).is_some());
        let s = receiver.stats();
        if s.seal.replayed + s.seal.forged + s.foreign >= 3 && shown == 1 {
            break;
        }
    }
    let stats = receiver.stats();
    assert_eq!(shown, 1);
    assert_eq!(stats.seal.forged, 1);
    assert_eq!(stats.seal.replayed, 1);
    assert_eq!(stats.foreign, 1);
    assert_eq!(stats.datagrams, 1);
}

#[test]
fn a_restarted_sender_hears_the_viewer_again_and_is_shown() {
    let config = ReceiverConfig {
        hello_interval: Duration::from_millis(200),
        ..ReceiverConfig::default()
    };
    let (mut first, mut receiver) = pair(Some(key()), config);
    let robot = first.local_addr().expect("bound");
    first
        .send_frame(&frame(Eye::Left, 500, true, 2000))
        .expect("sends");
    assert!(pump(&mut first, &mut receiver, |_, r| r
        .take_frame(Eye::Left)
        .is_some()));
    drop(first);
    // The same port, a new session; its frame numbers start again.
    let mut second = VideoSender::bind(robot, Some(key()), SenderConfig::default()).expect("binds");
    assert!(pump(&mut second, &mut receiver, |s, _| s
        .viewer()
        .is_some()));
    assert!(second.take_keyframe_request(Eye::Left));
    second
        .send_frame(&frame(Eye::Left, 0, true, 2000))
        .expect("sends");
    let mut got = None;
    assert!(pump(&mut second, &mut receiver, |_, r| {
        got = r.take_frame(Eye::Left);
        got.is_some()
    }));
    assert_eq!(got.map(|f| f.frame.meta.frame_seq), Some(0));
    assert_eq!(receiver.stats().seal.sessions, 2);
}

#[test]
fn without_a_key_the_link_runs_on_loopback_only() {
    let anywhere: SocketAddr = "0.0.0.0:0".parse().expect("an address");
    assert!(matches!(
        VideoSender::bind(anywhere, None, SenderConfig::default()),
        Err(TransportError::KeyRequired { .. })
    ));
    let remote: SocketAddr = "192.0.2.1:9".parse().expect("an address");
    assert!(matches!(
        VideoReceiver::connect(remote, None, ReceiverConfig::default()),
        Err(TransportError::KeyRequired { .. })
    ));
    assert!(VideoSender::bind(anywhere, Some(key()), SenderConfig::default()).is_ok());
    // On loopback, open both ways.
    let (mut sender, mut receiver) = pair(None, ReceiverConfig::default());
    send(&mut sender, Eye::Left, 0, true, 5000);
    assert!(delivers(&mut sender, &mut receiver, Eye::Left));
}

#[test]
fn a_keyed_end_and_an_open_end_do_not_talk() {
    let mut sender =
        VideoSender::bind(loopback(), Some(key()), SenderConfig::default()).expect("binds");
    let robot = sender.local_addr().expect("bound");
    let mut receiver =
        VideoReceiver::connect(robot, None, ReceiverConfig::default()).expect("dials");
    let heard = pump(&mut sender, &mut receiver, |s, _| {
        s.stats().seal.mismatched > 0
    });
    assert!(heard);
    assert_eq!(sender.viewer(), None);
}

#[test]
fn a_datagram_budget_out_of_range_is_refused_at_bind() {
    let config = SenderConfig {
        wire: WireConfig {
            max_datagram_bytes: 100,
            ..WireConfig::default()
        },
        ..SenderConfig::default()
    };
    assert!(matches!(
        VideoSender::bind(loopback(), Some(key()), config),
        Err(TransportError::Wire(_))
    ));
}

#[test]
fn a_burst_of_requests_costs_one_keyframe_but_a_lost_one_is_sent_again() {
    let mut sender = VideoSender::bind(loopback(), Some(key()), unspaced()).expect("binds");
    let robot = sender.local_addr().expect("bound");
    let viewer = UdpSocket::bind(loopback()).expect("binds");
    let mut sealer = Sealer::with_session_id(Some(&key()), Direction::ViewerToRobot, 9);
    let mut say = |control: Control, sender: &mut VideoSender| {
        let mut body = Vec::new();
        control.encode_into(&mut body);
        let mut datagram = Vec::new();
        sealer.seal_into(&body, &mut datagram);
        viewer.send_to(&datagram, robot).expect("sends");
        let before = sender.stats().seal.opened;
        let deadline = Instant::now() + Duration::from_secs(2);
        while sender.stats().seal.opened == before && Instant::now() < deadline {
            sender.poll(Duration::from_millis(5)).expect("polls");
        }
    };
    say(Control::Hello(Default::default()), &mut sender);
    assert_eq!(sender.viewer(), viewer.local_addr().ok());
    assert!(sender.take_keyframe_request(Eye::Left));
    assert!(sender.take_keyframe_request(Eye::Right));
    send(&mut sender, Eye::Left, 10, true, 100);
    let request = |newest| Control::KeyframeRequest {
        camera: Eye::Left,
        last_good_frame_seq: None,
        newest_frame_seq: newest,
    };
    // The viewer has not heard of keyframe 10 yet: it is on its way.
    say(request(Some(9)), &mut sender);
    assert!(!sender.take_keyframe_request(Eye::Left));
    // It heard of 10 (given up) and still asks: 10 was lost.
    say(request(Some(10)), &mut sender);
    assert!(sender.take_keyframe_request(Eye::Left));
    assert!(!sender.take_keyframe_request(Eye::Right));
    assert_eq!(sender.stats().keyframe_requests, 2);
}

#[test]
fn the_other_cameras_keyframe_waits_for_the_spacing() {
    let spacing = Duration::from_millis(200);
    let mut sender = VideoSender::bind(
        loopback(),
        Some(key()),
        SenderConfig {
            keyframe_spacing: spacing,
            ..SenderConfig::default()
        },
    )
    .expect("binds");
    let robot = sender.local_addr().expect("bound");
    let mut receiver =
        VideoReceiver::connect(robot, Some(key()), ReceiverConfig::default()).expect("dials");
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .viewer()
        .is_some()));
    // A new viewer wants both; the left's is taken, the right's waits.
    let taken_at = Instant::now();
    assert!(sender.take_keyframe_request(Eye::Left));
    assert!(!sender.take_keyframe_request(Eye::Right));
    // Still wanted: taken once the spacing is over (not before).
    while !sender.take_keyframe_request(Eye::Right) {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(taken_at.elapsed() >= spacing);
    assert!(!sender.take_keyframe_request(Eye::Right));
}

#[test]
fn the_decoders_own_need_asks_for_a_keyframe_until_one_comes() {
    let (mut sender, mut receiver) = pair(Some(key()), ReceiverConfig::default());
    take_keyframe_wishes(&mut sender);
    send(&mut sender, Eye::Left, 0, true, 3000);
    assert!(delivers(&mut sender, &mut receiver, Eye::Left));
    // The link lost nothing, so nothing is asked for...
    assert!(!receiver.needs_keyframe(Eye::Left));
    assert!(!pump_briefly(&mut sender, &mut receiver));
    // ...until the decoder says it cannot go on (a frame it never got).
    receiver.request_keyframe(Eye::Left);
    assert!(receiver.needs_keyframe(Eye::Left));
    assert!(receiver.stats().cameras[0].needs_keyframe);
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .take_keyframe_request(Eye::Left)));
    assert!(!sender.take_keyframe_request(Eye::Right));
    // A delta does not answer it; the keyframe does.
    send(&mut sender, Eye::Left, 1, false, 3000);
    assert!(delivers(&mut sender, &mut receiver, Eye::Left));
    assert!(receiver.needs_keyframe(Eye::Left));
    send(&mut sender, Eye::Left, 2, true, 3000);
    assert!(delivers(&mut sender, &mut receiver, Eye::Left));
    assert!(!receiver.needs_keyframe(Eye::Left));
}

/// Polls both ends for 100 ms; whether the sender was asked for a keyframe
/// of the left camera meanwhile.
fn pump_briefly(sender: &mut VideoSender, receiver: &mut VideoReceiver) -> bool {
    let until = Instant::now() + Duration::from_millis(100);
    let mut asked = false;
    while Instant::now() < until {
        sender.poll(Duration::ZERO).expect("sender polls");
        receiver
            .poll(Duration::from_millis(2))
            .expect("receiver polls");
        asked |= sender.take_keyframe_request(Eye::Left);
    }
    asked
}

#[test]
fn repairs_stop_at_the_budget_and_at_the_resend_limit() {
    let mut sender = VideoSender::bind(loopback(), Some(key()), unspaced()).expect("binds");
    let robot = sender.local_addr().expect("bound");
    let mut viewer = FakeEnd::new(Direction::ViewerToRobot);
    viewer.say(Control::Hello(Default::default()), robot);
    let heard = Instant::now() + Duration::from_secs(2);
    while sender.viewer().is_none() && Instant::now() < heard {
        sender.poll(Duration::from_millis(5)).expect("polls");
    }
    assert!(sender.viewer().is_some());
    // One small frame (its bytes earn a little budget) and one of 100 kB.
    send(&mut sender, Eye::Left, 0, true, 1000);
    send(&mut sender, Eye::Left, 1, false, 100_000);
    let ask = |viewer: &mut FakeEnd, frame_seq, first_index, missing| {
        viewer.say(
            Control::Repair(RepairRequest {
                camera: Eye::Left,
                frame_seq,
                first_index,
                missing,
            }),
            robot,
        )
    };
    // The whole of frame 1, twice: more than the budget holds.
    for first in [0, 64] {
        ask(&mut viewer, 1, first, u64::MAX);
        ask(&mut viewer, 1, first, u64::MAX);
    }
    let pump = |sender: &mut VideoSender| {
        let until = Instant::now() + Duration::from_millis(100);
        while Instant::now() < until {
            sender.poll(Duration::from_millis(2)).expect("polls");
        }
    };
    pump(&mut sender);
    let stats = sender.stats();
    let datagram = WireConfig::default().max_datagram_bytes as u64;
    // The budget starts at 32 kB and the frames earned 15 % of ~103 kB.
    assert!(
        stats.fragments_resent * (datagram - 100) <= 32_000 + 16_000,
        "{stats:?}"
    );
    assert!(stats.fragments_resent >= 20, "{stats:?}");
    assert!(stats.repairs_over_budget >= 1, "{stats:?}");
    // Frame 0's one fragment: four times at most, however often asked.
    let before = stats.fragments_resent;
    for _ in 0..6 {
        ask(&mut viewer, 0, 0, 1);
    }
    pump(&mut sender);
    let again = sender.stats().fragments_resent - before;
    assert!(again <= 4, "sent again {again} times");
}

#[test]
fn a_paced_sender_keeps_its_pace_and_its_counters_in_order() {
    let pace_bits_s = 2.0e6;
    let config = SenderConfig {
        pace_bits_s: Some(pace_bits_s),
        ..unspaced()
    };
    let mut sender = VideoSender::bind(loopback(), Some(key()), config).expect("binds");
    let robot = sender.local_addr().expect("bound");
    let mut receiver =
        VideoReceiver::connect(robot, Some(key()), ReceiverConfig::default()).expect("connects");
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .viewer()
        .is_some()));
    take_keyframe_wishes(&mut sender);
    // 30 kB at once: 0.12 s at 2 Mbit/s (the wait holds 0.15 s).
    let started = Instant::now();
    for seq in 0..3 {
        send(&mut sender, Eye::Right, seq, seq == 0, 10_000);
    }
    let mut taken = Vec::new();
    assert!(pump(&mut sender, &mut receiver, |_, r| {
        taken.extend(std::iter::from_fn(|| r.take_frame(Eye::Right)));
        taken.len() == 3
    }));
    let elapsed_s = started.elapsed().as_secs_f64();
    let bytes = sender.stats().bytes_sent as f64;
    // No faster than the pace, less the bucket's start (5 ms, or four
    // datagrams).
    assert!(
        elapsed_s >= (bytes - 4.0 * 1200.0) * 8.0 / pace_bits_s * 0.95,
        "{bytes} bytes in {elapsed_s:.3} s"
    );
    let stats = receiver.stats();
    // Sealed as they left: no counter out of order, nothing seen lost.
    assert_eq!(stats.seal.replayed, 0);
    assert_eq!(stats.cameras[1].assembly.lost, 0);
    assert_eq!(
        taken
            .iter()
            .map(|f| f.frame.meta.frame_seq)
            .collect::<Vec<_>>(),
        (0..3).collect::<Vec<_>>()
    );
    assert_eq!(sender.stats().frames_cut_short, 0);
    // More than the wait holds at once: the rest is cut short, not queued.
    for seq in 3..10 {
        send(&mut sender, Eye::Right, seq, false, 10_000);
    }
    assert!(sender.stats().frames_cut_short >= 1);
}

#[test]
fn through_a_lossy_path_parity_rebuilds_losses_without_a_round_trip() {
    // Five fragments, two groups: two parity datagrams a frame.
    let run = through_a_lossy_path(ParityPolicy::Every(4), 11);
    let stats = run.receiver.stats().cameras[0].assembly;
    let sent = run.sender.stats();
    assert_eq!(sent.parity_sent, 2 * 40, "{sent:?}");
    // Parity did most of the work: fewer requests than fragments rebuilt
    // (without parity every loss is a request).
    assert!(stats.rebuilt > 0, "{stats:?}");
    assert!(stats.repair_requests < stats.rebuilt, "{stats:?}");
    assert_eq!(stats.lost, 0);
    eprintln!(
        "5 % loss: {} datagrams lost, {} fragments rebuilt from parity, {} sent again",
        run.proxy.to_client.lost, stats.rebuilt, sent.fragments_resent
    );
}

impl FakeEnd {
    /// Says hello with a loss of `loss` and waits for the sender to hear it.
    fn report_loss(&mut self, sender: &mut VideoSender, loss: f32) {
        let before = sender.stats().viewer_report;
        let robot = sender.local_addr().expect("bound");
        self.say(
            Control::Hello(ReceiverReport {
                loss_fraction: loss,
                shown_frames: before.map_or(0, |r| r.shown_frames + 1),
                ..Default::default()
            }),
            robot,
        );
        let heard = Instant::now() + Duration::from_secs(2);
        while sender.stats().viewer_report == before && Instant::now() < heard {
            sender.poll(Duration::from_millis(2)).expect("polls");
        }
    }

    /// The parity datagrams (first index, fragments covered) of the next
    /// 20-fragment frame `sender` sends, as this viewer gets them (the
    /// sender unpaced: all at once; the socket's timeout ends the frame).
    fn parity_of_next_frame(
        &mut self,
        opener: &mut Opener,
        sender: &mut VideoSender,
        seq: u32,
    ) -> Vec<(u16, u16)> {
        send(sender, Eye::Left, seq, seq == 0, 22_000);
        let (mut parity, mut fragments) = (Vec::new(), 0);
        let mut buffer = [0u8; 2048];
        let mut scratch = Vec::new();
        while let Ok((len, _)) = self.socket.recv_from(&mut buffer) {
            let opened = opener.open(&buffer[..len], &mut scratch).expect("sealed");
            match parse(opened.body) {
                Ok(Message::Fragment(_)) => fragments += 1,
                Ok(Message::Parity(p)) => parity.push((p.first_index, p.covered)),
                other => panic!("{other:?}"),
            }
        }
        assert_eq!(fragments, 20);
        parity
    }
}

#[test]
fn auto_parity_follows_the_loss_the_viewer_reports() {
    assert_eq!(parity_group_for_loss(0.0), None);
    assert_eq!(parity_group_for_loss(f64::NAN), None);
    assert_eq!(parity_group_for_loss(0.001), None);
    assert_eq!(parity_group_for_loss(0.01), Some(16));
    assert_eq!(parity_group_for_loss(0.05), Some(4));
    assert_eq!(parity_group_for_loss(0.15), Some(4));
    // An overfull path: more bytes would be more losses.
    assert_eq!(parity_group_for_loss(0.5), None);

    let mut sender = VideoSender::bind(loopback(), Some(key()), unspaced()).expect("binds");
    let mut viewer = FakeEnd::new(Direction::ViewerToRobot);
    viewer
        .socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut opener = Opener::new(Some(key()), Direction::RobotToViewer);
    viewer.report_loss(&mut sender, 0.0);
    take_keyframe_wishes(&mut sender);
    let parity = viewer.parity_of_next_frame(&mut opener, &mut sender, 0);
    assert_eq!(parity, vec![]);
    // 5 %: a parity after every 4 fragments.
    viewer.report_loss(&mut sender, 0.05);
    let parity = viewer.parity_of_next_frame(&mut opener, &mut sender, 1);
    assert_eq!(parity, vec![(0, 4), (4, 4), (8, 4), (12, 4), (16, 4)]);
    assert_eq!(sender.stats().parity_group, Some(4));
    // The loss gone, the estimate halves each report: 2.5 %, 1.25 %, ...
    viewer.report_loss(&mut sender, 0.0);
    let parity = viewer.parity_of_next_frame(&mut opener, &mut sender, 2);
    assert_eq!(parity, vec![(0, 8), (8, 8), (16, 4)]);
    for _ in 0..4 {
        viewer.report_loss(&mut sender, 0.0);
    }
    let parity = viewer.parity_of_next_frame(&mut opener, &mut sender, 3);
    assert_eq!(parity, vec![]);
    assert_eq!(sender.stats().parity_group, None);
}

/// Parity never costs a fragment: in a pace's wait that holds the frame
/// but not a parity after each of its fragments, parity is left out and
/// the frame goes whole.
#[test]
fn parity_gives_way_to_its_frame_in_the_paces_wait() {
    let config = SenderConfig {
        // 2 Mbit/s with 150 ms of wait: 37.5 kB.
        pace_bits_s: Some(2.0e6),
        parity: ParityPolicy::Every(1),
        ..unspaced()
    };
    let mut sender = VideoSender::bind(loopback(), Some(key()), config).expect("binds");
    let robot = sender.local_addr().expect("bound");
    let mut receiver =
        VideoReceiver::connect(robot, Some(key()), ReceiverConfig::default()).expect("connects");
    assert!(pump(&mut sender, &mut receiver, |s, _| s
        .viewer()
        .is_some()));
    take_keyframe_wishes(&mut sender);
    // 30 kB: 26 fragments, and as many parity bodies would be 31 kB more.
    send(&mut sender, Eye::Left, 0, true, 30_000);
    let stats = sender.stats();
    assert_eq!(stats.frames_cut_short, 0, "{stats:?}");
    assert!(stats.parity_sent > 0 && stats.parity_sent < 26, "{stats:?}");
    let mut taken = None;
    assert!(pump(&mut sender, &mut receiver, |_, r| {
        taken = taken.take().or_else(|| r.take_frame(Eye::Left));
        taken.is_some()
    }));
    assert_eq!(
        taken.map(|f| f.frame),
        Some(frame(Eye::Left, 0, true, 30_000))
    );
}
