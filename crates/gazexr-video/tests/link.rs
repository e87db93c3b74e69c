//! The video link end to end on loopback, through the impairment proxy:
//! a sender coding synthetic frames at 30 fps for 2 s (keyframes when
//! asked), a receiver taking what comes, at 0 % and 5 % loss and under a
//! bandwidth cap. Each shown frame's bytes are checked against what was
//! sent; counts, not speed, are asserted.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use gazexr_core::joints::JointAngles;
use gazexr_core::stereo::Eye;
use gazexr_video::proxy::{Impairment, ImpairmentProxy, ProxyConfig, ProxyCounts};
use gazexr_video::seal::VideoKey;
use gazexr_video::transport::{
    ParityPolicy, ReceiverConfig, ReceiverStats, SendOutcome, SenderConfig, SenderStats,
    VideoReceiver, VideoSender,
};
use gazexr_video::wire::{Frame, FrameMeta};

const FPS: f64 = 30.0;
const RUN: Duration = Duration::from_secs(2);
const KEYFRAME_BYTES: usize = 8000;
const P_FRAME_BYTES: usize = 2500;

fn key() -> VideoKey {
    VideoKey::from_gaze_key_bytes(b"the test's key, thirty-two bytes").expect("long enough")
}

fn unix_now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// Bytes that say which camera and frame they belong to, and where.
fn payload(camera: Eye, frame_seq: u32, keyframe: bool) -> Vec<u8> {
    let len = if keyframe {
        KEYFRAME_BYTES
    } else {
        P_FRAME_BYTES
    };
    let salt = frame_seq.wrapping_mul(0x9e37_79b9) ^ u32::from(camera == Eye::Right);
    (0..len as u32)
        .map(|i| (i.wrapping_mul(131) ^ salt ^ (salt >> 11)) as u8)
        .collect()
}

fn frame(camera: Eye, frame_seq: u32, keyframe: bool) -> Frame {
    Frame {
        meta: FrameMeta {
            camera,
            frame_seq,
            capture_stamp_unix_s: unix_now_s(),
            eyes: JointAngles {
                tilt_deg: f64::from(frame_seq) * 0.1,
                version_deg: -2.0,
                vergence_deg: 5.0,
            },
            neck: None,
            keyframe,
            source_width_px: 1024,
            source_height_px: 768,
            coded_width_px: 1024,
            coded_height_px: 768,
            fovea_centre_px: [512.0, 384.0],
            fovea_radius_px: 80.0,
            layout: gazexr_core::FoveaLayout::Separable,
        },
        payload: payload(camera, frame_seq, keyframe),
    }
}

/// What the sender's thread did.
struct Sent {
    frames: [u64; 2],
    keyframes: [u64; 2],
    stats: SenderStats,
}

/// Codes both cameras at 30 fps for the run, a keyframe whenever asked.
fn run_sender(mut sender: VideoSender, stop: &AtomicBool) -> Sent {
    let start = Instant::now();
    let mut sent = Sent {
        frames: [0; 2],
        keyframes: [0; 2],
        stats: SenderStats::default(),
    };
    let mut seq = 0u32;
    while start.elapsed() < RUN && !stop.load(Ordering::Relaxed) {
        let due = start + Duration::from_secs_f64(f64::from(seq) / FPS);
        while Instant::now() < due {
            let wait = due.saturating_duration_since(Instant::now());
            sender
                .poll(wait.min(Duration::from_millis(5)))
                .expect("sender polls");
        }
        for (i, camera) in Eye::BOTH.into_iter().enumerate() {
            let keyframe = sender.take_keyframe_request(camera);
            let f = frame(camera, seq, keyframe);
            if let SendOutcome::Sent { .. } = sender.send_frame(&f).expect("sends") {
                sent.frames[i] += 1;
                sent.keyframes[i] += u64::from(keyframe);
            }
        }
        seq += 1;
    }
    sent.stats = sender.stats();
    sent
}

/// What the receiver took.
struct Shown {
    frames: [u64; 2],
    /// The longest `arrived − captured` of a shown frame (one clock here).
    max_delay_s: f64,
    max_frames_in_assembly: usize,
    stats: ReceiverStats,
}

fn run_receiver(mut receiver: VideoReceiver, stop: &AtomicBool) -> Shown {
    let mut shown = Shown {
        frames: [0; 2],
        max_delay_s: 0.0,
        max_frames_in_assembly: 0,
        stats: ReceiverStats::default(),
    };
    let mut newest: [Option<u32>; 2] = [None; 2];
    while !stop.load(Ordering::Relaxed) {
        receiver
            .poll(Duration::from_millis(2))
            .expect("receiver polls");
        shown.max_frames_in_assembly = shown
            .max_frames_in_assembly
            .max(receiver.frames_in_assembly());
        for (i, camera) in Eye::BOTH.into_iter().enumerate() {
            let Some(got) = receiver.take_frame(camera) else {
                continue;
            };
            let meta = got.frame.meta;
            assert_eq!(meta.camera, camera);
            // In order: never an older frame after a newer one.
            assert!(newest[i].is_none_or(|n| meta.frame_seq > n));
            newest[i] = Some(meta.frame_seq);
            assert_eq!(
                got.frame.payload,
                payload(camera, meta.frame_seq, meta.keyframe),
                "frame {} of {camera:?}",
                meta.frame_seq
            );
            assert_eq!(meta.eyes.tilt_deg, f64::from(meta.frame_seq) * 0.1);
            shown.frames[i] += 1;
            shown.max_delay_s = shown
                .max_delay_s
                .max(got.arrived_unix_s - meta.capture_stamp_unix_s);
        }
    }
    shown.stats = receiver.stats();
    shown
}

struct Outcome {
    sent: Sent,
    shown: Shown,
    proxy: ProxyCounts,
}

/// Sender, proxy (frames through `to_client`, hellos and requests through
/// `to_upstream`) and receiver, each on a thread, for the run.
fn run(config: ProxyConfig) -> Outcome {
    let loopback: SocketAddr = "127.0.0.1:0".parse().expect("an address");
    // Both cameras' keyframes at once: this sender marks a frame a
    // keyframe only when asked, so a spaced request would hold back the
    // right camera's first frame (a real encoder's first frame is one).
    // No parity: these runs count repairs (parity has its own tests).
    let unspaced = SenderConfig {
        keyframe_spacing: Duration::ZERO,
        parity: ParityPolicy::Off,
        ..SenderConfig::default()
    };
    let sender = VideoSender::bind(loopback, Some(key()), unspaced).expect("binds");
    let robot = sender.local_addr().expect("bound");
    let proxy = ImpairmentProxy::start(loopback, robot, config).expect("proxy starts");
    let receiver =
        VideoReceiver::connect(proxy.listen_addr(), Some(key()), ReceiverConfig::default())
            .expect("dials");
    let stop = Arc::new(AtomicBool::new(false));
    let receiving = {
        let stop = stop.clone();
        std::thread::spawn(move || run_receiver(receiver, &stop))
    };
    let sent = run_sender(sender, &AtomicBool::new(false));
    // What is still on its way arrives (the proxy's delay is short).
    std::thread::sleep(Duration::from_millis(200));
    stop.store(true, Ordering::Relaxed);
    let shown = receiving.join().expect("the receiver finishes");
    Outcome {
        sent,
        shown,
        proxy: proxy.stop(),
    }
}

fn path(loss: f64, rate_bits_s: Option<f64>, queue_bytes: usize) -> Impairment {
    Impairment {
        delay: Duration::from_millis(10),
        jitter: Duration::from_millis(2),
        loss,
        rate_bits_s,
        queue_bytes,
        ..Impairment::default()
    }
}

fn print(name: &str, o: &Outcome) {
    let s = &o.shown.stats;
    eprintln!(
        "{name}: sent {:?} (keyframes {:?}), shown {:?}, lost {:?}, requests heard {}, \
         datagrams {}, loss {:.3}, max delay {:.3} s, repair requests heard {} (gone {}), \
         fragments sent again {}, proxy {:?}",
        o.sent.frames,
        o.sent.keyframes,
        o.shown.frames,
        s.cameras.map(|c| c.assembly.lost),
        o.sent.stats.keyframe_requests,
        s.datagrams,
        s.loss_fraction,
        o.shown.max_delay_s,
        o.sent.stats.repair_requests,
        o.sent.stats.repairs_gone,
        o.sent.stats.fragments_resent,
        o.proxy.to_client
    );
}

/// Bounds that hold however the run went: nothing queues.
fn assert_nothing_queues(o: &Outcome) {
    let config = ReceiverConfig::default();
    assert!(o.shown.max_frames_in_assembly <= 2 * config.reassembly.max_frames_in_assembly);
    assert_eq!(o.shown.stats.seal.forged, 0);
    assert_eq!(o.shown.stats.seal.replayed, 0);
    assert!(
        o.sent.stats.viewer_report.is_some(),
        "hellos reached the sender"
    );
}

#[test]
fn a_clean_path_shows_every_frame() {
    let o = run(ProxyConfig::symmetric(path(0.0, None, 1 << 20), 1));
    print("0 %", &o);
    assert_nothing_queues(&o);
    for i in 0..2 {
        assert!(o.sent.frames[i] >= 40, "the sender ran");
        // The first frame is a keyframe (a new viewer); all are shown but
        // any a newer one replaced before the receiver's thread took it.
        assert!(o.sent.keyframes[i] >= 1);
        let skipped = o.shown.stats.cameras[i].skipped;
        assert_eq!(o.shown.frames[i] + skipped, o.sent.frames[i]);
        assert_eq!(o.shown.stats.cameras[i].assembly.lost, 0);
    }
    assert_eq!(o.proxy.to_client.lost, 0);
    // The viewer's hellos carry its counts back to the robot.
    let report = o.sent.stats.viewer_report.expect("a hello");
    assert!(report.shown_frames > 0);
    assert_eq!(report.lost_frames, 0);
}

#[test]
fn at_5_percent_loss_the_picture_keeps_updating() {
    let o = run(ProxyConfig::symmetric(path(0.05, None, 1 << 20), 5));
    print("5 %", &o);
    assert_nothing_queues(&o);
    assert!(o.proxy.to_client.lost > 0);
    assert!(o.sent.stats.fragments_resent > 0, "repairs were sent");
    for i in 0..2 {
        let c = &o.shown.stats.cameras[i];
        assert!(c.assembly.repaired > 0, "camera {i}: nothing repaired");
        // A P-frame is 3 datagrams (86 % arrive whole); a repair brings the
        // missing one back within the frame (59 and 60 of 60 seen). Those
        // dropped untaken count too (a loaded machine's stall, not the
        // link).
        let delivered = o.shown.frames[i] + c.skipped;
        assert_eq!(delivered, c.assembly.yielded);
        assert!(
            delivered * 10 >= o.sent.frames[i] * 9,
            "camera {i}: {delivered} of {}",
            o.sent.frames[i]
        );
    }
}

#[test]
fn under_a_bandwidth_cap_frames_still_come_and_the_delay_stays_bounded() {
    // About 1.6 Mbit/s of frames through a 1 Mbit/s bottleneck whose queue
    // holds 40 kB (0.32 s): the queue fills and drops.
    let rate_bits_s = 1.0e6;
    let queue_bytes = 40_000;
    let o = run(ProxyConfig {
        to_upstream: path(0.0, None, 1 << 20),
        to_client: path(0.0, Some(rate_bits_s), queue_bytes),
        seed: 9,
    });
    print("cap", &o);
    assert_nothing_queues(&o);
    assert!(o.proxy.to_client.dropped_queue_full > 0, "the cap bit");
    assert!(o.proxy.to_client.max_queued_bytes <= queue_bytes);
    // What passed the bottleneck is at most its rate over the run.
    let bits = o.proxy.to_client.bytes_forwarded as f64 * 8.0;
    assert!(bits <= rate_bits_s * (RUN.as_secs_f64() + 0.2) + 8.0 * 3000.0);
    for i in 0..2 {
        assert!(
            o.shown.frames[i] >= 5,
            "camera {i} showed {}",
            o.shown.frames[i]
        );
    }
    // A full queue's wait plus the path's delay, and slack for a loaded
    // machine; a queue that grew would pass a second within the run.
    let queue_s = queue_bytes as f64 * 8.0 / rate_bits_s;
    assert!(
        o.shown.max_delay_s < queue_s + 0.012 + 0.5,
        "max delay {:.3} s",
        o.shown.max_delay_s
    );
}
