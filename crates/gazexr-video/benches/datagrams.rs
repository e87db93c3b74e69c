//! What the link costs a CPU per 1200-byte datagram: sealing (ChaCha20-
//! Poly1305) and opening one, and a whole 100 kB frame cut up and sealed,
//! or opened and put back together, per datagram. The open (no key) rows
//! are the framing alone. Per element = per datagram.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use gazexr_core::stereo::Eye;
use gazexr_video::seal::{Direction, Opener, Sealer, VideoKey, SEAL_OVERHEAD_BYTES};
use gazexr_video::wire::{
    parse, Fragments, Frame, FrameMeta, Message, Pushed, Reassembler, ReassemblerConfig,
    WireConfig, DEFAULT_MAX_DATAGRAM_BYTES,
};

const FRAME_BYTES: usize = 100_000;

fn key() -> VideoKey {
    VideoKey::from_gaze_key_bytes(b"the bench's key of thirty-two b.").expect("long enough")
}

fn frame(frame_seq: u32) -> Frame {
    Frame {
        meta: FrameMeta {
            camera: Eye::Left,
            frame_seq,
            capture_stamp_unix_s: 1_765_000_000.0,
            eyes: Default::default(),
            neck: None,
            keyframe: true,
            source_width_px: 1024,
            source_height_px: 768,
            coded_width_px: 1024,
            coded_height_px: 768,
            fovea_centre_px: [512.0, 384.0],
            fovea_radius_px: 80.0,
            layout: gazexr_core::FoveaLayout::Separable,
        },
        payload: (0..FRAME_BYTES).map(|i| (i * 7) as u8).collect(),
    }
}

/// A frame's datagrams, sealed (or open without a key).
fn datagrams(key: Option<&VideoKey>, f: &Frame) -> Vec<Vec<u8>> {
    let mut sealer = Sealer::with_session_id(key, Direction::RobotToViewer, 1);
    Fragments::new(f, &WireConfig::default())
        .expect("fits")
        .map(|body| {
            let mut d = Vec::new();
            sealer.seal_into(&body, &mut d);
            d
        })
        .collect()
}

fn one_datagram(c: &mut Criterion) {
    let mut group = c.benchmark_group("one 1200-byte datagram");
    group.throughput(Throughput::Elements(1));
    let body = vec![0x5a; DEFAULT_MAX_DATAGRAM_BYTES - SEAL_OVERHEAD_BYTES];
    let mut sealer = Sealer::with_session_id(Some(&key()), Direction::RobotToViewer, 1);
    let mut datagram = Vec::with_capacity(2048);
    group.bench_function("seal", |b| {
        b.iter(|| {
            sealer.seal_into(black_box(&body), &mut datagram);
            black_box(datagram.len())
        })
    });
    // Fresh counters for each open: a batch of sealed datagrams and a new
    // opener (the window refuses a counter twice).
    let mut scratch = Vec::with_capacity(2048);
    group.bench_function("open", |b| {
        b.iter_batched(
            || {
                let mut d = Vec::new();
                sealer.seal_into(&body, &mut d);
                (Opener::new(Some(key()), Direction::RobotToViewer), d)
            },
            |(mut opener, d)| opener.open(&d, &mut scratch).map(|o| o.body.len()).ok(),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

fn whole_frame(c: &mut Criterion) {
    let f = frame(0);
    let count = u64::from(
        Fragments::new(&f, &WireConfig::default())
            .expect("fits")
            .fragment_count(),
    );
    let mut group = c.benchmark_group("a 100 kB frame, per datagram");
    group.throughput(Throughput::Elements(count));
    for (name, key) in [("sealed", Some(key())), ("open", None)] {
        let mut sealer = Sealer::with_session_id(key.as_ref(), Direction::RobotToViewer, 1);
        let (mut body, mut datagram) = (Vec::new(), Vec::new());
        group.bench_function(format!("cut up and seal ({name})"), |b| {
            b.iter(|| {
                let mut fragments =
                    Fragments::new(black_box(&f), &WireConfig::default()).expect("fits");
                let mut bytes = 0;
                while fragments.next_into(&mut body) {
                    sealer.seal_into(&body, &mut datagram);
                    bytes += datagram.len();
                }
                bytes
            })
        });
        let sealed = datagrams(key.as_ref(), &f);
        let mut scratch = Vec::new();
        group.bench_function(format!("open and put together ({name})"), |b| {
            b.iter_batched(
                || {
                    (
                        Opener::new(key.clone(), Direction::RobotToViewer),
                        Reassembler::new(ReassemblerConfig::default()),
                    )
                },
                |(mut opener, mut reassembler)| {
                    let mut frames = 0;
                    for d in &sealed {
                        let Ok(opened) = opener.open(d, &mut scratch) else {
                            continue;
                        };
                        let session = opened.session_id;
                        if let Ok(Message::Fragment(fragment)) = parse(opened.body) {
                            if let Pushed::Frame(_) = reassembler.push(session, &fragment, 0.0) {
                                frames += 1;
                            }
                        }
                    }
                    assert_eq!(frames, 1);
                },
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(20)
}

criterion_group! {
    name = benches;
    config = config();
    targets = one_datagram, whole_frame
}
criterion_main!(benches);
