use super::*;
use proptest::prelude::*;

/// A frame's metadata with every field set to something recognisable.
pub(crate) fn meta(camera: Eye, frame_seq: u32, keyframe: bool) -> FrameMeta {
    FrameMeta {
        camera,
        frame_seq,
        capture_stamp_unix_s: 1_765_000_000.125 + f64::from(frame_seq) / 30.0,
        eyes: JointAngles {
            tilt_deg: -3.5,
            version_deg: 12.25,
            vergence_deg: 4.0,
        },
        neck: Some(NeckAngles {
            pitch_deg: 1.5,
            roll_deg: -0.5,
            yaw_deg: 20.0,
        }),
        keyframe,
        source_width_px: 1024,
        source_height_px: 768,
        coded_width_px: 640,
        coded_height_px: 480,
        fovea_centre_px: [512.5, 300.25],
        fovea_radius_px: 96.0,
        layout: gazexr_core::FoveaLayout::Separable,
    }
}

/// A payload whose every byte says which frame and where (so a byte put in
/// the wrong place or the wrong frame shows).
pub(crate) fn payload(camera: Eye, frame_seq: u32, len: usize) -> Vec<u8> {
    let salt = frame_seq.wrapping_mul(2_654_435_761) ^ u32::from(camera == Eye::Right) << 7;
    (0..len)
        .map(|i| (i as u32).wrapping_mul(31).wrapping_add(salt >> 3) as u8)
        .collect()
}

pub(crate) fn frame(camera: Eye, frame_seq: u32, keyframe: bool, len: usize) -> Frame {
    Frame {
        meta: meta(camera, frame_seq, keyframe),
        payload: payload(camera, frame_seq, len),
    }
}

fn bodies(frame: &Frame) -> Vec<Vec<u8>> {
    Fragments::new(frame, &WireConfig::default())
        .expect("fits")
        .collect()
}

fn fragment(body: &[u8]) -> FragmentView<'_> {
    match parse(body) {
        Ok(Message::Fragment(f)) => f,
        other => panic!("not a fragment: {other:?}"),
    }
}

/// Pushes every body at `now_s`; the outcomes in order.
fn push_all(r: &mut Reassembler, bodies: &[Vec<u8>], now_s: f64) -> Vec<Pushed> {
    bodies
        .iter()
        .map(|b| r.push(1, &fragment(b), now_s))
        .collect()
}

fn frames_out(outcomes: Vec<Pushed>) -> Vec<Frame> {
    outcomes
        .into_iter()
        .filter_map(|p| match p {
            Pushed::Frame(f) => Some(f),
            _ => None,
        })
        .collect()
}

/// Shuffles with a seed (Fisher-Yates over a xorshift).
fn shuffle<T>(items: &mut [T], mut seed: u64) {
    for i in (1..items.len()).rev() {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        items.swap(i, (seed % (i as u64 + 1)) as usize);
    }
}

proptest! {
    #[test]
    fn any_frame_comes_back_whole_from_its_fragments_in_any_order(
        len in prop_oneof![0usize..3000, 0usize..200_000],
        seq in 0u32..1000,
        right in any::<bool>(),
        seed in 1u64..u64::MAX,
        max_datagram_bytes in prop_oneof![Just(1200usize), 512usize..9000],
    ) {
        let camera = if right { Eye::Right } else { Eye::Left };
        let sent = frame(camera, seq, true, len);
        let config = WireConfig { max_datagram_bytes, ..WireConfig::default() };
        let mut bodies: Vec<_> = Fragments::new(&sent, &config).expect("fits").collect();
        for b in &bodies {
            prop_assert!(b.len() + crate::seal::SEAL_OVERHEAD_BYTES <= max_datagram_bytes);
        }
        shuffle(&mut bodies, seed);
        let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
        let outcomes = push_all(&mut r, &bodies, 0.0);
        // Only the last fragment in completes the frame.
        let (last, rest) = outcomes.split_last().expect("one fragment at least");
        prop_assert!(rest.iter().all(|p| *p == Pushed::Incomplete));
        prop_assert_eq!(last, &Pushed::Frame(sent));
        prop_assert_eq!(r.frames_in_assembly(), 0);
    }

    #[test]
    fn random_bytes_never_panic_and_never_make_a_frame(
        bytes in proptest::collection::vec(any::<u8>(), 0..2000),
    ) {
        let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
        if let Ok(Message::Fragment(f)) = parse(&bytes) {
            prop_assert!(!matches!(r.push(1, &f, 0.0), Pushed::Frame(_)) || f.count == 1);
        }
    }
}

#[test]
fn the_fragment_count_is_the_fewest_that_hold_the_payload() {
    let config = WireConfig::default();
    let (first, other) = config.chunk_bytes().expect("valid");
    assert_eq!(first + META_BYTES, other);
    assert_eq!(
        other + FRAGMENT_HEADER_BYTES + crate::seal::SEAL_OVERHEAD_BYTES,
        1200
    );
    for (len, count) in [
        (0, 1),
        (first, 1),
        (first + 1, 2),
        (first + other, 2),
        (first + other + 1, 3),
        (100_000, 1 + (100_000 - first).div_ceil(other)),
    ] {
        let f = frame(Eye::Left, 0, true, len);
        let fragments = Fragments::new(&f, &config).expect("fits");
        assert_eq!(fragments.fragment_count() as usize, count, "{len} bytes");
        let carried: usize = fragments.map(|b| fragment(&b).data.len()).sum();
        assert_eq!(carried, len);
    }
}

#[test]
fn every_datagram_is_at_most_the_budget_and_all_but_the_last_fill_it() {
    let f = frame(Eye::Right, 3, false, 50_000);
    let bodies = bodies(&f);
    let budget = DEFAULT_MAX_DATAGRAM_BYTES - crate::seal::SEAL_OVERHEAD_BYTES;
    let (last, full) = bodies.split_last().expect("several");
    assert!(full.iter().all(|b| b.len() == budget));
    assert!(last.len() <= budget);
}

#[test]
fn a_frame_over_the_limit_or_a_budget_out_of_range_is_refused() {
    let config = WireConfig {
        max_frame_bytes: 10_000,
        ..WireConfig::default()
    };
    let f = frame(Eye::Left, 0, true, 10_001);
    assert!(matches!(
        Fragments::new(&f, &config),
        Err(WireError::FrameTooLarge {
            bytes: 10_001,
            max_bytes: 10_000
        })
    ));
    assert!(Fragments::new(&frame(Eye::Left, 0, true, 10_000), &config).is_ok());
    for budget in [0, MIN_DATAGRAM_BYTES - 1, MAX_DATAGRAM_BYTES + 1] {
        let config = WireConfig {
            max_datagram_bytes: budget,
            ..WireConfig::default()
        };
        assert_eq!(
            Fragments::new(&f, &config).err(),
            Some(WireError::DatagramBudget(budget))
        );
    }
    // More fragments than an index counts: refused even under the byte limit.
    let config = WireConfig {
        max_datagram_bytes: MIN_DATAGRAM_BYTES,
        max_frame_bytes: usize::MAX,
    };
    let huge = frame(Eye::Left, 0, true, 70_000 * MIN_DATAGRAM_BYTES);
    assert!(matches!(
        Fragments::new(&huge, &config),
        Err(WireError::FrameTooLarge { .. })
    ));
}

#[test]
fn the_metadata_comes_back_exactly_with_or_without_a_neck() {
    for neck in [true, false] {
        let mut sent = frame(Eye::Right, 77, neck, 10);
        if !neck {
            sent.meta.neck = None;
        }
        let bodies = bodies(&sent);
        assert_eq!(bodies.len(), 1);
        let f = fragment(&bodies[0]);
        assert_eq!(f.meta, Some(sent.meta));
        assert_eq!(f.data, &sent.payload[..]);
    }
}

/// The inset layout travels and rebuilds the same warp; an inset whose
/// coded size has no room for its crop, or an unknown layout, is refused.
#[test]
fn the_fovea_layout_travels_and_a_crop_without_room_is_refused() {
    let mut sent = frame(Eye::Left, 9, true, 10);
    // 96 px radius: a 208 px square in a 208 px strip beside a 416 px base.
    sent.meta.layout = gazexr_core::FoveaLayout::Inset;
    sent.meta.coded_width_px = 624;
    sent.meta.coded_height_px = 304;
    let bodies = bodies(&sent);
    let got = fragment(&bodies[0]).meta.unwrap();
    assert_eq!(got, sent.meta);
    let warp = got.warp().unwrap();
    assert_eq!(warp.inset.unwrap().crop_side_px, 208);
    assert_eq!(warp.base_size_px(), [416, 304]);

    sent.meta.coded_width_px = 208;
    let body = super::Fragments::new(&sent, &WireConfig::default())
        .unwrap()
        .next()
        .unwrap();
    assert_eq!(
        parse(&body),
        Err(WireError::Malformed(
            "an inset fovea with no room for its crop in the coded size"
        ))
    );
    let mut body = bodies[0].clone();
    body[FRAGMENT_HEADER_BYTES + META_BYTES - 1] = 7;
    assert_eq!(
        parse(&body),
        Err(WireError::Malformed("no such fovea layout"))
    );
}

#[test]
fn the_metadata_is_in_the_first_fragment_only() {
    let sent = frame(Eye::Left, 5, true, 5000);
    for (i, body) in bodies(&sent).iter().enumerate() {
        assert_eq!(fragment(body).meta.is_some(), i == 0);
    }
}

#[test]
fn two_cameras_interleaved_and_shuffled_both_complete() {
    let left = frame(Eye::Left, 10, true, 9000);
    let right = frame(Eye::Right, 10, true, 7000);
    let mut all: Vec<_> = bodies(&left).into_iter().chain(bodies(&right)).collect();
    shuffle(&mut all, 42);
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    let mut out = frames_out(push_all(&mut r, &all, 0.0));
    out.sort_by_key(|f| f.meta.camera == Eye::Right);
    assert_eq!(out, vec![left, right]);
}

#[test]
fn duplicated_fragments_are_dropped_and_counted() {
    let sent = frame(Eye::Left, 1, true, 6000);
    let once = bodies(&sent);
    let twice: Vec<_> = once.iter().flat_map(|b| [b.clone(), b.clone()]).collect();
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    let outcomes = push_all(&mut r, &twice, 0.0);
    let duplicates = outcomes.iter().filter(|p| **p == Pushed::Duplicate).count();
    // Each fragment's copy before the frame completed is a duplicate; the
    // last fragment's copy comes after, and is late.
    assert_eq!(duplicates, once.len() - 1);
    assert_eq!(outcomes.last(), Some(&Pushed::Late));
    assert_eq!(frames_out(outcomes), vec![sent]);
    let counts = r.counts(Eye::Left);
    assert_eq!((counts.duplicate, counts.late, counts.completed), (5, 1, 1));
}

#[test]
fn frames_missing_from_the_numbers_are_counted_lost() {
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    let missing = [3, 4, 7];
    for seq in (0..10).filter(|s| !missing.contains(s)) {
        push_all(&mut r, &bodies(&frame(Eye::Left, seq, seq == 0, 3000)), 0.0);
    }
    let counts = r.counts(Eye::Left);
    assert_eq!(counts.lost, 3);
    assert_eq!(counts.completed, 7);
    // 0..=2 shown; 5, 6, 8, 9 refer to lost frames: held back.
    assert_eq!(counts.yielded, 3);
    assert_eq!(counts.held_for_keyframe, 4);
    assert!(r.needs_keyframe(Eye::Left));
    assert_eq!(r.last_good_frame_seq(Eye::Left), Some(2));
    // The other camera knows nothing of it.
    assert_eq!(r.counts(Eye::Right), AssemblyCounts::default());
}

#[test]
fn after_a_loss_frames_wait_for_a_keyframe() {
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    let shown = |r: &mut Reassembler, seq, key| {
        let out = frames_out(push_all(
            r,
            &bodies(&frame(Eye::Right, seq, key, 2000)),
            0.0,
        ));
        out.len() == 1
    };
    // The first frame shown must be a keyframe too.
    assert!(r.needs_keyframe(Eye::Right));
    assert!(!shown(&mut r, 0, false));
    assert!(shown(&mut r, 1, true));
    assert!(!r.needs_keyframe(Eye::Right));
    assert!(shown(&mut r, 2, false));
    // 3 lost.
    assert!(!shown(&mut r, 4, false));
    assert!(r.needs_keyframe(Eye::Right));
    assert!(!shown(&mut r, 5, false));
    assert!(shown(&mut r, 6, true));
    assert!(shown(&mut r, 7, false));
    assert_eq!(r.last_good_frame_seq(Eye::Right), Some(7));
}

#[test]
fn without_holding_back_frames_after_a_loss_are_shown() {
    let mut r = Reassembler::new(ReassemblerConfig {
        hold_until_keyframe: false,
        ..ReassemblerConfig::keyframe_only()
    });
    for seq in [0, 1, 5] {
        let out = frames_out(push_all(
            &mut r,
            &bodies(&frame(Eye::Left, seq, false, 100)),
            0.0,
        ));
        assert_eq!(out.len(), 1, "frame {seq}");
    }
    assert_eq!(r.counts(Eye::Left).lost, 3);
}

#[test]
fn the_newest_frame_wins_and_an_older_ones_fragments_are_late() {
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    let older = bodies(&frame(Eye::Left, 4, true, 5000));
    let newer = frame(Eye::Left, 5, true, 5000);
    // Half of 4, then all of 5, then the rest of 4.
    let (first_half, second_half) = older.split_at(older.len() / 2);
    push_all(&mut r, first_half, 0.0);
    assert_eq!(r.frames_in_assembly(), 1);
    assert_eq!(
        frames_out(push_all(&mut r, &bodies(&newer), 0.0)),
        vec![newer]
    );
    assert_eq!(r.frames_in_assembly(), 0);
    let late = push_all(&mut r, second_half, 0.0);
    assert!(late.iter().all(|p| *p == Pushed::Late));
    let counts = r.counts(Eye::Left);
    assert_eq!(counts.late, second_half.len() as u64);
    assert_eq!((counts.abandoned, counts.lost, counts.completed), (1, 1, 1));
    // 5 was a keyframe: nothing to wait for.
    assert!(!r.needs_keyframe(Eye::Left));
    // A whole frame older than the newest is late too.
    let stale = push_all(&mut r, &bodies(&frame(Eye::Left, 3, true, 100)), 0.0);
    assert_eq!(stale, vec![Pushed::Late]);
}

#[test]
fn a_frame_with_no_new_fragment_for_the_timeout_is_given_up() {
    let config = ReassemblerConfig::keyframe_only();
    let mut r = Reassembler::new(config);
    let b = bodies(&frame(Eye::Left, 0, true, 5000));
    push_all(&mut r, &b[..2], 1.0);
    // Still arriving slowly: kept while fragments keep coming.
    push_all(&mut r, &b[2..3], 1.0 + 0.9 * config.assembly_timeout_s);
    r.expire(1.0 + 1.5 * config.assembly_timeout_s);
    assert_eq!(r.frames_in_assembly(), 1);
    r.expire(1.0 + 2.0 * config.assembly_timeout_s);
    assert_eq!(r.frames_in_assembly(), 0);
    let counts = r.counts(Eye::Left);
    assert_eq!((counts.abandoned, counts.lost), (1, 1));
    assert!(r.needs_keyframe(Eye::Left));
    // Its last fragments, when they come, are late.
    assert!(push_all(&mut r, &b[3..], 9.0)
        .iter()
        .all(|p| *p == Pushed::Late));
}

#[test]
fn a_new_frame_with_no_room_gives_up_the_oldest() {
    let config = ReassemblerConfig::keyframe_only();
    let mut r = Reassembler::new(config);
    let n = config.max_frames_in_assembly as u32;
    for seq in 0..=n {
        // The first fragment only: each stays incomplete.
        let b = bodies(&frame(Eye::Left, seq, true, 3000));
        push_all(&mut r, &b[..1], 0.0);
    }
    assert_eq!(r.frames_in_assembly(), config.max_frames_in_assembly);
    let counts = r.counts(Eye::Left);
    assert_eq!((counts.abandoned, counts.lost), (1, 1));
    // A fragment older than every frame in assembly has no room: late.
    let b = bodies(&frame(Eye::Left, 0, true, 3000));
    assert_eq!(push_all(&mut r, &b[1..2], 0.0), vec![Pushed::Late]);
}

#[test]
fn memory_stays_bounded_under_a_flood_of_garbage_and_half_frames() {
    for base in [
        ReassemblerConfig::keyframe_only(),
        ReassemblerConfig::default(),
    ] {
        memory_stays_bounded(ReassemblerConfig {
            max_frame_bytes: 1 << 20,
            ..base
        });
    }
}

fn memory_stays_bounded(config: ReassemblerConfig) {
    let mut r = Reassembler::new(config);
    let mut x: u64 = 12345;
    let mut garbage = vec![0u8; 1162];
    for _ in 0..5000 {
        for byte in &mut garbage {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *byte = x as u8;
        }
        // Make some of it look like a fragment or a parity, of random
        // sizes and counts.
        garbage[0] = if x & (1 << 20) == 0 { 1 } else { 5 };
        garbage[1] = (x >> 9) as u8 & 1;
        match parse(&garbage) {
            Ok(Message::Fragment(f)) => {
                r.push(1, &f, 0.0);
            }
            Ok(Message::Parity(p)) => {
                r.push_parity(1, &p, 0.0);
            }
            _ => {}
        }
    }
    // Payload, index bits and spans for the most fragments a frame has,
    // and parity up to the payload (or one datagram's).
    let per_frame = 2 * config.max_frame_bytes + 8192 + 64 + 8 * 65_536 * 2;
    let bound = 2 * config.max_frames_in_assembly * per_frame;
    assert!(r.bytes_in_assembly() <= bound);
    // Half frames of the largest size, ever newer, on both cameras.
    for seq in 0..2000 {
        for camera in Eye::BOTH {
            let f = FragmentView {
                camera,
                frame_seq: seq,
                index: 1,
                count: 1000,
                payload_bytes: config.max_frame_bytes as u32,
                offset: 1000,
                meta: None,
                data: &[7; 1000],
            };
            r.push(1, &f, f64::from(seq) * 0.001);
            r.expire(f64::from(seq) * 0.001);
            let mut asked = Vec::new();
            r.repairs_due(f64::from(seq) * 0.001, &mut asked);
            assert!(asked.len() <= 2 * config.max_frames_in_assembly * 16);
            assert!(r.frames_in_assembly() <= 2 * config.max_frames_in_assembly);
            assert!(r.bytes_in_assembly() <= bound);
        }
    }
    // Over the limit: malformed, nothing kept.
    let mut over = Reassembler::new(config);
    let f = FragmentView {
        camera: Eye::Left,
        frame_seq: 0,
        index: 1,
        count: 2,
        payload_bytes: config.max_frame_bytes as u32 + 1,
        offset: 0,
        meta: None,
        data: &[],
    };
    assert!(matches!(over.push(1, &f, 0.0), Pushed::Malformed(_)));
    assert_eq!(over.bytes_in_assembly(), 0);
    assert_eq!(over.malformed(), 1);
}

#[test]
fn fragments_that_disagree_with_their_frame_are_malformed() {
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    let b = bodies(&frame(Eye::Left, 0, true, 5000));
    push_all(&mut r, &b[..1], 0.0);
    let mut other = fragment(&b[1]);
    other.count += 1;
    assert!(matches!(r.push(1, &other, 0.0), Pushed::Malformed(_)));
    // Overlapping offsets that leave a hole: complete by count, not a frame.
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    let mut fragments: Vec<_> = b.iter().map(|b| fragment(b)).collect();
    fragments[2].offset = fragments[1].offset;
    fragments[2].data = &fragments[2].data[..fragments[1].data.len().min(fragments[2].data.len())];
    let outcomes: Vec<_> = fragments.iter().map(|f| r.push(1, f, 0.0)).collect();
    assert!(matches!(outcomes.last(), Some(Pushed::Malformed(_))));
    assert_eq!(r.counts(Eye::Left).completed, 0);
    assert_eq!(r.frames_in_assembly(), 0);
}

#[test]
fn a_new_sender_session_starts_the_numbers_again() {
    let mut r = Reassembler::new(ReassemblerConfig::keyframe_only());
    for b in bodies(&frame(Eye::Left, 1000, true, 100)) {
        r.push(1, &fragment(&b), 0.0);
    }
    // Half a frame of the old session in assembly when the new one starts.
    let half = bodies(&frame(Eye::Left, 1001, false, 5000));
    r.push(1, &fragment(&half[0]), 0.0);
    let restarted = frame(Eye::Left, 0, true, 100);
    let out = bodies(&restarted)
        .iter()
        .map(|b| r.push(2, &fragment(b), 0.0))
        .collect::<Vec<_>>();
    assert_eq!(frames_out(out), vec![restarted]);
    assert_eq!(r.frames_in_assembly(), 0);
    // A P-frame of the new session before its keyframe would be held.
    let mut r2 = Reassembler::new(ReassemblerConfig::keyframe_only());
    for b in bodies(&frame(Eye::Left, 5, true, 100)) {
        r2.push(1, &fragment(&b), 0.0);
    }
    let p = bodies(&frame(Eye::Left, 0, false, 100));
    assert_eq!(
        r2.push(2, &fragment(&p[0]), 0.0),
        Pushed::HeldForKeyframe { frame_seq: 0 }
    );
}

#[test]
fn control_messages_round_trip() {
    let report = ReceiverReport {
        shown_frames: 1234,
        lost_frames: 5,
        late_fragments: 6,
        forged: 7,
        replayed: 8,
        loss_fraction: 0.05,
        bitrate_bits_s: 3.5e6,
        frame_age_s: [Some(0.042), None],
    };
    for control in [
        Control::Hello(report),
        Control::Hello(ReceiverReport::default()),
        Control::KeyframeRequest {
            camera: Eye::Right,
            last_good_frame_seq: Some(99),
            newest_frame_seq: Some(101),
        },
        Control::KeyframeRequest {
            camera: Eye::Left,
            last_good_frame_seq: None,
            newest_frame_seq: Some(0),
        },
        Control::Repair(RepairRequest {
            camera: Eye::Right,
            frame_seq: 77,
            first_index: 64,
            missing: 0b1010_0001,
        }),
    ] {
        let mut body = Vec::new();
        control.encode_into(&mut body);
        assert_eq!(parse(&body), Ok(Message::Control(control)));
        // Every cut is malformed, and so is a byte more.
        for cut in 0..body.len() {
            assert!(parse(&body[..cut]).is_err(), "{control:?} cut at {cut}");
        }
        body.push(0);
        assert!(parse(&body).is_err());
    }
}

#[test]
fn malformed_fragments_are_refused() {
    let good = bodies(&frame(Eye::Left, 1, true, 3000));
    let with = |body: &[u8], at: usize, value: &[u8]| {
        let mut b = body.to_vec();
        b[at..at + value.len()].copy_from_slice(value);
        b
    };
    let cases = [
        with(&good[0], 1, &[2]),                          // no such camera
        with(&good[1], 6, &3u16.to_le_bytes()),           // index = count
        with(&good[1], 10, &10u32.to_le_bytes()),         // past the payload's end
        with(&good[0], 14, &5u32.to_le_bytes()),          // fragment 0 not at 0
        with(&good[0], 18, &f64::NAN.to_le_bytes()),      // stamp not finite
        with(&good[0], 18 + 32, &[2]),                    // neck flag
        with(&good[0], 18 + 58, &u32::MAX.to_le_bytes()), // image side
        with(&good[0], 0, &[9]),                          // unknown kind
    ];
    for (i, body) in cases.iter().enumerate() {
        assert!(
            matches!(parse(body), Err(WireError::Malformed(_))),
            "case {i}"
        );
    }
    // Fragment 0 cut inside its metadata.
    assert!(parse(&good[0][..FRAGMENT_HEADER_BYTES + 10]).is_err());
}

/// Repair mode's defaults, and pushes at one time.
fn repairing() -> (Reassembler, RepairConfig) {
    let config = ReassemblerConfig::default();
    let repair = config.repair.expect("repair is the default");
    (Reassembler::new(config), repair)
}

fn asked(r: &mut Reassembler, now_s: f64) -> Vec<RepairRequest> {
    let mut out = Vec::new();
    r.repairs_due(now_s, &mut out);
    out
}

#[test]
fn a_hole_is_asked_for_after_a_moment_and_again_each_interval() {
    let (mut r, repair) = repairing();
    let b = bodies(&frame(Eye::Left, 0, true, 5000));
    assert!(b.len() >= 4);
    push_all(&mut r, &b[..1], 1.0);
    push_all(&mut r, &b[2..], 1.0);
    // Not yet: jitter's slack.
    assert!(asked(&mut r, 1.0 + 0.5 * repair.hole_grace_s).is_empty());
    // (A hair over each interval: seconds in floating point.)
    let t = 1.0 + 1.001 * repair.hole_grace_s;
    let requests = asked(&mut r, t);
    assert_eq!(
        requests,
        vec![RepairRequest {
            camera: Eye::Left,
            frame_seq: 0,
            first_index: 0,
            missing: 0b10,
        }]
    );
    assert_eq!(
        requests[0].indices(b.len() as u16).collect::<Vec<_>>(),
        vec![1]
    );
    // Once per interval, not per poll.
    assert!(asked(&mut r, t + 0.5 * repair.ask_again_s).is_empty());
    let again = t + 1.001 * repair.ask_again_s;
    assert_eq!(asked(&mut r, again).len(), 1);
    // The repair completes it.
    let out = frames_out(push_all(&mut r, &b[1..2], again));
    assert_eq!(out.len(), 1);
    let counts = r.counts(Eye::Left);
    assert_eq!(
        (counts.repair_requests, counts.repaired, counts.lost),
        (2, 1, 0)
    );
    assert!(asked(&mut r, t + 1.0).is_empty());
}

#[test]
fn a_missing_tail_is_asked_for_once_quiet_or_at_once_when_a_newer_frame_begins() {
    let (mut r, repair) = repairing();
    let zero = bodies(&frame(Eye::Left, 0, true, 5000));
    let n = zero.len();
    // All but the last two: nothing says they will not come yet.
    push_all(&mut r, &zero[..n - 2], 0.0);
    assert!(asked(&mut r, 0.5 * repair.ask_after_s).is_empty());
    let quiet = asked(&mut r, 1.001 * repair.ask_after_s);
    let wanted: Vec<u16> = quiet.iter().flat_map(|q| q.indices(n as u16)).collect();
    assert_eq!(wanted, vec![n as u16 - 2, n as u16 - 1]);
    assert_eq!(frames_out(push_all(&mut r, &zero[n - 2..], 0.5)).len(), 1);
    // Frame 1 loses its tail too; frame 2's first fragment tells at once.
    let one = bodies(&frame(Eye::Left, 1, false, 5000));
    push_all(&mut r, &one[..n - 1], 1.0);
    assert!(asked(&mut r, 1.0 + 1.001 * repair.hole_grace_s).is_empty());
    let two = bodies(&frame(Eye::Left, 2, false, 5000));
    push_all(&mut r, &two[..1], 1.0);
    let overtaken = asked(&mut r, 1.0 + 1.001 * repair.hole_grace_s);
    assert_eq!(
        overtaken,
        vec![RepairRequest {
            camera: Eye::Left,
            frame_seq: 1,
            first_index: 0,
            missing: 1 << (n - 1),
        }]
    );
}

#[test]
fn a_frame_complete_before_an_older_one_waits_and_both_come_out_in_order() {
    let (mut r, _) = repairing();
    push_all(&mut r, &bodies(&frame(Eye::Right, 0, true, 100)), 0.0);
    let one = bodies(&frame(Eye::Right, 1, false, 3000));
    push_all(&mut r, &one[1..], 0.0);
    let two = frame(Eye::Right, 2, false, 3000);
    let pushed = push_all(&mut r, &bodies(&two), 0.0);
    assert_eq!(pushed.last(), Some(&Pushed::Waiting { frame_seq: 2 }));
    assert!(r.take_released().is_none());
    let pushed = push_all(&mut r, &one[..1], 0.01);
    assert_eq!(frames_out(pushed), vec![frame(Eye::Right, 1, false, 3000)]);
    assert_eq!(r.take_released(), Some(two));
    assert!(r.take_released().is_none());
    assert!(!r.needs_keyframe(Eye::Right));
    assert_eq!(r.counts(Eye::Right).lost, 0);
}

#[test]
fn a_frame_missing_from_the_numbers_is_asked_for_whole() {
    let (mut r, repair) = repairing();
    push_all(&mut r, &bodies(&frame(Eye::Left, 0, true, 100)), 0.0);
    let two = frame(Eye::Left, 2, false, 100);
    push_all(&mut r, &bodies(&two), 0.0);
    let requests = asked(&mut r, 1.001 * repair.hole_grace_s);
    assert_eq!(
        requests,
        vec![RepairRequest {
            camera: Eye::Left,
            frame_seq: 1,
            first_index: 0,
            missing: u64::MAX,
        }]
    );
    // The sender takes the bits its frame has.
    assert_eq!(requests[0].indices(3).collect::<Vec<_>>(), vec![0, 1, 2]);
    let one = frame(Eye::Left, 1, false, 2500);
    assert_eq!(frames_out(push_all(&mut r, &bodies(&one), 0.02)), vec![one]);
    assert_eq!(r.take_released(), Some(two));
}

/// Left frame 0 (a keyframe) out, 1 missing its first fragment, 2 complete
/// behind it, all at time 0; frame 1's bodies.
fn hole_at_one(r: &mut Reassembler) -> Vec<Vec<u8>> {
    push_all(r, &bodies(&frame(Eye::Left, 0, true, 100)), 0.0);
    let one = bodies(&frame(Eye::Left, 1, false, 3000));
    push_all(r, &one[1..], 0.0);
    let pushed = push_all(r, &bodies(&frame(Eye::Left, 2, false, 100)), 0.0);
    assert_eq!(pushed.last(), Some(&Pushed::Waiting { frame_seq: 2 }));
    one
}

#[test]
fn a_frame_not_repaired_by_the_deadline_is_lost_and_a_keyframe_ends_the_wait() {
    let (mut r, repair) = repairing();
    let one = hole_at_one(&mut r);
    r.expire(0.5 * repair.deadline_s);
    assert!(!r.needs_keyframe(Eye::Left));
    r.expire(1.01 * repair.deadline_s);
    assert!(r.needs_keyframe(Eye::Left));
    let counts = r.counts(Eye::Left);
    // 1 lost; 2 came but leans on it.
    assert_eq!(
        (counts.lost, counts.abandoned, counts.held_for_keyframe),
        (1, 1, 1)
    );
    assert!(r.take_released().is_none());
    // Its repair, late now, is dropped.
    assert_eq!(push_all(&mut r, &one[..1], 0.2), vec![Pushed::Late]);
    let key = frame(Eye::Left, 3, true, 100);
    assert_eq!(frames_out(push_all(&mut r, &bodies(&key), 0.2)), vec![key]);
    assert!(!r.needs_keyframe(Eye::Left));
}

#[test]
fn a_keyframe_overtakes_the_frames_that_wait_for_a_repair() {
    let (mut r, _) = repairing();
    hole_at_one(&mut r);
    let key = frame(Eye::Left, 3, true, 2000);
    assert_eq!(frames_out(push_all(&mut r, &bodies(&key), 0.01)), vec![key]);
    assert!(r.take_released().is_none());
    assert!(!r.needs_keyframe(Eye::Left));
    assert_eq!(r.frames_in_assembly(), 0);
    let counts = r.counts(Eye::Left);
    assert_eq!((counts.lost, counts.held_for_keyframe), (1, 1));
    assert!(asked(&mut r, 1.0).is_empty());
}

#[test]
fn a_repair_request_names_only_fragments_below_the_count() {
    let request = RepairRequest {
        camera: Eye::Left,
        frame_seq: 9,
        first_index: 64,
        missing: 1 | 1 << 5 | 1 << 63,
    };
    assert_eq!(request.indices(200).collect::<Vec<_>>(), vec![64, 69, 127]);
    assert_eq!(request.indices(70).collect::<Vec<_>>(), vec![64, 69]);
    let near_the_top = RepairRequest {
        first_index: u16::MAX - 1,
        missing: u64::MAX,
        ..request
    };
    assert_eq!(
        near_the_top.indices(u16::MAX).collect::<Vec<_>>(),
        vec![u16::MAX - 1]
    );
}

#[test]
fn a_frame_with_more_than_64_fragments_is_asked_for_in_words_of_64() {
    let (mut r, repair) = repairing();
    let b = bodies(&frame(Eye::Left, 0, true, 100_000));
    assert!(b.len() > 64 && b.len() <= 128);
    // All but fragments 3 and 70.
    for (i, body) in b.iter().enumerate() {
        if i != 3 && i != 70 {
            r.push(1, &fragment(body), 0.0);
        }
    }
    let requests = asked(&mut r, 1.001 * repair.ask_after_s);
    let count = b.len() as u16;
    let wanted: Vec<u16> = requests.iter().flat_map(|q| q.indices(count)).collect();
    assert_eq!(wanted, vec![3, 70]);
}

#[test]
fn on_a_slow_path_a_tail_still_on_its_way_is_not_asked_for() {
    let (mut r, repair) = repairing();
    // A path that delivers a datagram every 10 ms (1 Mbit/s).
    let spacing_s = 0.010;
    let b = bodies(&frame(Eye::Left, 0, true, 16_000));
    let n = b.len();
    assert!(n >= 12);
    for (i, body) in b[..n - 2].iter().enumerate() {
        r.push(1, &fragment(body), i as f64 * spacing_s);
    }
    let last_s = (n - 3) as f64 * spacing_s;
    // It took longer than the deadline to come this far: not given up.
    assert!(last_s > repair.deadline_s);
    r.expire(last_s + 0.5 * repair.deadline_s);
    assert_eq!(r.frames_in_assembly(), 1);
    // Quiet for the fixed wait, not for a few of this path's spacings.
    assert!(asked(&mut r, last_s + 1.5 * repair.ask_after_s).is_empty());
    let quiet = asked(&mut r, last_s + 3.5 * spacing_s);
    let wanted: Vec<u16> = quiet.iter().flat_map(|q| q.indices(n as u16)).collect();
    assert_eq!(wanted, vec![n as u16 - 2, n as u16 - 1]);
}

#[test]
fn paused_repair_asks_nothing_and_a_newer_frame_gives_up_the_older_at_once() {
    let (mut r, repair) = repairing();
    push_all(&mut r, &bodies(&frame(Eye::Left, 0, true, 100)), 0.0);
    r.pause_repair(true);
    let one = bodies(&frame(Eye::Left, 1, false, 3000));
    push_all(&mut r, &one[1..], 0.0);
    assert!(asked(&mut r, 10.0 * repair.ask_after_s).is_empty());
    // 2 completes: 1 is given up, 2 held for a keyframe (as without repair).
    let pushed = push_all(&mut r, &bodies(&frame(Eye::Left, 2, false, 100)), 0.0);
    assert_eq!(
        pushed.last(),
        Some(&Pushed::HeldForKeyframe { frame_seq: 2 })
    );
    assert!(r.needs_keyframe(Eye::Left));
    assert_eq!(r.counts(Eye::Left).lost, 1);
    assert_eq!(r.frames_in_assembly(), 0);
    // Resumed, a hole is asked for again.
    r.pause_repair(false);
    let four = bodies(&frame(Eye::Left, 4, true, 3000));
    push_all(&mut r, &four[..1], 1.0);
    push_all(&mut r, &four[2..], 1.0);
    assert!(!asked(&mut r, 1.0 + 1.001 * repair.ask_after_s).is_empty());
}

/// The frame's parity bodies, one after every `group` fragments.
fn parities(frame: &Frame, group: u16) -> Vec<Vec<u8>> {
    let fragments = Fragments::new(frame, &WireConfig::default()).expect("fits");
    let count = fragments.fragment_count();
    (0..count)
        .step_by(usize::from(group))
        .map(|first| {
            let mut body = Vec::new();
            assert!(fragments.parity_into(first, group, &mut body));
            body
        })
        .collect()
}

/// Frame 1 of the left camera whole, then its parity with 4 fragments
/// to a group: late, but it tells the reassembler the group's size.
fn teach_a_group_of_4(r: &mut Reassembler) {
    let first = frame(Eye::Left, 1, true, 5000);
    push_all(r, &bodies(&first), 0.0);
    for p in parities(&first, 4) {
        assert_eq!(r.push_parity(1, &parity(&p), 0.0), Pushed::Late);
    }
}

fn parity(body: &[u8]) -> ParityView<'_> {
    match parse(body) {
        Ok(Message::Parity(p)) => p,
        other => panic!("not a parity: {other:?}"),
    }
}

/// Any one fragment of a group lost, fragment 0 (the metadata) and the
/// short last one included, comes back from the group's parity without
/// a request, and the frame is the one sent, byte for byte.
#[test]
fn a_groups_parity_rebuilds_any_one_lost_fragment() {
    for (len, group) in [(10, 1), (1500, 2), (5000, 3), (12_345, 4), (30_000, 16)] {
        let sent = frame(Eye::Right, 1, true, len);
        let bodies = bodies(&sent);
        let parity_bodies = parities(&sent, group);
        for lost in 0..bodies.len() {
            let mut r = Reassembler::new(ReassemblerConfig::default());
            let mut out = Vec::new();
            for (i, body) in bodies.iter().enumerate() {
                if i != lost {
                    out.push(r.push(1, &fragment(body), 0.0));
                }
                if (i + 1) % usize::from(group) == 0 || i + 1 == bodies.len() {
                    let p = &parity_bodies[i / usize::from(group)];
                    out.push(r.push_parity(1, &parity(p), 0.0));
                }
            }
            let frames = frames_out(out);
            assert_eq!(
                frames,
                vec![sent.clone()],
                "{len} bytes, group {group}, lost {lost}"
            );
            let counts = r.counts(Eye::Right);
            assert_eq!((counts.rebuilt, counts.malformed), (1, 0));
        }
    }
}

/// Two lost in a group: the parity waits, and when a repair brings one
/// the other is rebuilt; nothing is asked for a hole before its group's
/// parity could come (the group's size known from the frame before).
#[test]
fn a_parity_short_of_two_waits_for_a_repair_of_one() {
    let mut r = Reassembler::new(ReassemblerConfig::default());
    teach_a_group_of_4(&mut r);
    let sent = frame(Eye::Left, 2, false, 5000);
    let bodies = bodies(&sent);
    assert_eq!(bodies.len(), 5);
    let parity_bodies = parities(&sent, 4);
    r.push(1, &fragment(&bodies[0]), 0.010);
    r.push(1, &fragment(&bodies[3]), 0.010);
    // The hole at 1-2 waits: the group's parity is still to come.
    let mut asked = Vec::new();
    r.repairs_due(0.012, &mut asked);
    assert!(asked.is_empty(), "{asked:?}");
    assert_eq!(
        r.push_parity(1, &parity(&parity_bodies[0]), 0.012),
        Pushed::Incomplete
    );
    r.push(1, &fragment(&bodies[4]), 0.012);
    r.repairs_due(0.014, &mut asked);
    assert_eq!(asked.len(), 1, "{asked:?}");
    assert_eq!((asked[0].first_index, asked[0].missing), (0, 0b110));
    // The repair brings fragment 2; fragment 1 is rebuilt with it.
    match r.push(1, &fragment(&bodies[2]), 0.016) {
        Pushed::Frame(f) => assert_eq!(f, sent),
        other => panic!("{other:?}"),
    }
    assert_eq!(r.counts(Eye::Left).rebuilt, 1);
}

#[test]
fn a_malformed_parity_is_refused() {
    let sent = frame(Eye::Left, 1, true, 5000);
    let body = &parities(&sent, 4)[0];
    let mut covered_none = body.clone();
    covered_none[8..10].copy_from_slice(&0u16.to_le_bytes());
    let mut past_count = body.clone();
    past_count[8..10].copy_from_slice(&9u16.to_le_bytes());
    let short = body[..PARITY_HEADER_BYTES + META_BYTES].to_vec();
    for (bad, why) in [
        (covered_none, "a parity past the fragment count"),
        (past_count, "a parity past the fragment count"),
        (short, "a parity too short for fragment 0"),
    ] {
        assert_eq!(parse(&bad), Err(WireError::Malformed(why)));
    }
    // One that disagrees with its frame's fragments on the size.
    let mut r = Reassembler::new(ReassemblerConfig::default());
    r.push(1, &fragment(&bodies(&sent)[0]), 0.0);
    let mut other_size = body.clone();
    other_size[12..16].copy_from_slice(&4999u32.to_le_bytes());
    assert_eq!(
        r.push_parity(1, &parity(&other_size), 0.0),
        Pushed::Malformed("fragments of one frame disagree on its size")
    );
}

/// A parity ahead of its group's last fragment (a path that reorders) is
/// kept, and rebuilds the one lost when the others come; a parity for a
/// frame known only by its number opens it; one of another length than
/// the frame's fragments is refused.
#[test]
fn a_parity_early_or_for_an_unheard_frame_still_rebuilds() {
    let sent = frame(Eye::Right, 1, true, 5000);
    let bodies = bodies(&sent);
    let parity_bodies = parities(&sent, 4);
    let mut r = Reassembler::new(ReassemblerConfig::default());
    assert_eq!(
        r.push_parity(1, &parity(&parity_bodies[0]), 0.0),
        Pushed::Incomplete
    );
    r.push(1, &fragment(&bodies[0]), 0.0);
    r.push(1, &fragment(&bodies[2]), 0.0);
    // Fragment 1 lost; 3 completes the group's others: 1 is rebuilt.
    assert_eq!(r.push(1, &fragment(&bodies[3]), 0.0), Pushed::Incomplete);
    assert_eq!(r.counts(Eye::Right).rebuilt, 1);
    match r.push(1, &fragment(&bodies[4]), 0.0) {
        Pushed::Frame(f) => assert_eq!(f, sent),
        other => panic!("{other:?}"),
    }
    // The last group's parity after its frame came whole: not late.
    assert_eq!(
        r.push_parity(1, &parity(&parity_bodies[1]), 0.0),
        Pushed::Late
    );
    let counts = r.counts(Eye::Right);
    assert_eq!((counts.late, counts.parity_unused), (0, 1));

    // Frame 3 is heard of before frame 2 (a number gap): 2's parity of a
    // lone fragment opens its slot and rebuilds it.
    let two = frame(Eye::Right, 2, false, 300);
    let three = frame(Eye::Right, 3, false, 300);
    r.push(1, &fragment(&self::bodies(&three)[0]), 0.01);
    let out = r.push_parity(1, &parity(&parities(&two, 4)[0]), 0.01);
    assert_eq!(out, Pushed::Frame(two));
    assert_eq!(r.take_released(), Some(three));

    // A parity whose XOR is not a fragment's length.
    let four = frame(Eye::Right, 4, false, 5000);
    r.push(1, &fragment(&self::bodies(&four)[1]), 0.02);
    let mut short = parities(&four, 4)[0].clone();
    short.truncate(short.len() - 1);
    assert_eq!(
        r.push_parity(1, &parity(&short), 0.02),
        Pushed::Malformed("a parity of another length than its frame's fragments")
    );
}

/// In a frame's last group (no later fragment to tell of a hole), a
/// parity short of two makes the holes due at once, not once the frame
/// is quiet.
#[test]
fn a_parity_short_of_two_makes_its_holes_due() {
    let mut r = Reassembler::new(ReassemblerConfig::default());
    teach_a_group_of_4(&mut r);
    // Seven fragments with 4 to a group: 4-6 are the last group.
    let sent = frame(Eye::Left, 2, false, 7000);
    let bodies = bodies(&sent);
    assert_eq!(bodies.len(), 7);
    let parity_bodies = parities(&sent, 4);
    for i in [0, 1, 2, 3, 4] {
        r.push(1, &fragment(&bodies[i]), 0.010);
    }
    r.push_parity(1, &parity(&parity_bodies[0]), 0.010);
    // 5 and 6 lost: the last group's parity is kept.
    assert_eq!(
        r.push_parity(1, &parity(&parity_bodies[1]), 0.010),
        Pushed::Incomplete
    );
    let mut asked = Vec::new();
    // Past the hole grace (1 ms), well before quiet (5 ms).
    r.repairs_due(0.012, &mut asked);
    assert_eq!(asked.len(), 1, "{asked:?}");
    assert_eq!((asked[0].first_index, asked[0].missing), (0, 0b110_0000));
}
