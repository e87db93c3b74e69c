//! The H.264 codec and the MJPEG baseline, by their pixels and bytes:
//! round trips, keyframes on demand and by period, corrupt input that
//! never panics and a decoder that recovers at the next keyframe, and the
//! baseline coded as libjpeg's defaults (YARP's `mjpeg` carrier).

use gazexr_core::FoveaWarp;
use gazexr_video::codec::{
    contains_idr, CodecError, Decoder, EncodedFrame, Encoder, EncoderSettings,
};
use gazexr_video::mjpeg::{decode_jpeg, encode_jpeg, Chroma, YARP_MJPEG_QUALITY};
use image::{Rgb, RgbImage};

const W: u32 = 160;
const H: u32 = 128;

/// A textured picture moved `shift` px right: smooth shapes and edges.
fn picture(shift: u32) -> RgbImage {
    RgbImage::from_fn(W, H, |x, y| {
        let x = (x + shift) as f32;
        let y = y as f32;
        let r = 128.0 + 100.0 * (x / 9.0).sin() * (y / 13.0).cos();
        let g = if ((x as u32 / 16) + (y as u32 / 16)).is_multiple_of(2) {
            60.0
        } else {
            190.0
        };
        let b = 128.0 + 90.0 * ((x + y) / 21.0).sin();
        Rgb([r as u8, g as u8, b as u8])
    })
}

fn psnr_db(a: &RgbImage, b: &RgbImage) -> f64 {
    assert_eq!(a.dimensions(), b.dimensions());
    let se: f64 = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(p, q)| (*p as f64 - *q as f64).powi(2))
        .sum();
    10.0 * (255.0f64.powi(2) / (se / a.as_raw().len() as f64)).log10()
}

fn settings() -> EncoderSettings {
    EncoderSettings {
        target_bitrate_bps: 2_000_000,
        ..EncoderSettings::default()
    }
}

fn encode_all(encoder: &mut Encoder, frames: u32) -> Vec<EncodedFrame> {
    (0..frames)
        .map(|k| {
            encoder
                .encode(&picture(k * 2), None)
                .unwrap()
                .expect("a frame")
        })
        .collect()
}

#[test]
fn frames_round_trip_and_only_the_first_is_a_keyframe() {
    let mut encoder = Encoder::new(settings()).unwrap();
    let mut decoder = Decoder::new().unwrap();
    let frames = encode_all(&mut encoder, 8);
    assert!(frames[0].keyframe && contains_idr(&frames[0].annex_b));
    for (k, frame) in frames.iter().enumerate() {
        assert_eq!((frame.coded_width_px, frame.coded_height_px), (W, H));
        assert_eq!(frame.keyframe, k == 0, "frame {k}");
        let shown = decoder.decode(&frame.annex_b).unwrap().expect("a picture");
        let psnr = psnr_db(&picture(k as u32 * 2), &shown);
        assert!(psnr > 30.0, "frame {k}: {psnr:.1} dB");
    }
    // The SPS (NAL type 7) says baseline profile (66): no B-frames.
    let sps = frames[0]
        .annex_b
        .windows(5)
        .find(|w| w[..3] == [0, 0, 1] && w[3] & 0x1f == 7)
        .expect("an SPS before the keyframe");
    assert_eq!(sps[4], 66, "profile_idc");
    // Delta frames are much smaller than the keyframe.
    assert!(frames[5].annex_b.len() * 3 < frames[0].annex_b.len());
}

#[test]
fn keyframes_come_on_request_and_by_period() {
    let mut encoder = Encoder::new(settings()).unwrap();
    let mut frames = encode_all(&mut encoder, 3);
    encoder.request_keyframe();
    frames.extend(encode_all(&mut encoder, 2));
    let keys: Vec<bool> = frames.iter().map(|f| f.keyframe).collect();
    assert_eq!(keys, [true, false, false, true, false]);
    assert!(contains_idr(&frames[3].annex_b) && !contains_idr(&frames[4].annex_b));

    let mut periodic = Encoder::new(EncoderSettings {
        intra_period_frames: 4,
        ..settings()
    })
    .unwrap();
    let keys: Vec<usize> = encode_all(&mut periodic, 9)
        .iter()
        .enumerate()
        .filter_map(|(k, f)| f.keyframe.then_some(k))
        .collect();
    assert_eq!(keys, [0, 4, 8]);
}

#[test]
fn a_warp_codes_its_coded_size() {
    let mut encoder = Encoder::new(settings()).unwrap();
    let warp = FoveaWarp::new([W, H], [96, 64], [80.0, 64.0], 16.0);
    let frame = encoder.encode(&picture(0), Some(&warp)).unwrap().unwrap();
    assert_eq!((frame.coded_width_px, frame.coded_height_px), (96, 64));
    let shown = Decoder::new()
        .unwrap()
        .decode(&frame.annex_b)
        .unwrap()
        .unwrap();
    assert_eq!(shown.dimensions(), (96, 64));
    // A camera image that is not the warp's source size is refused.
    let wrong = RgbImage::new(W / 2, H);
    assert!(matches!(
        encoder.encode(&wrong, Some(&warp)),
        Err(CodecError::Foveation(_))
    ));
    assert!(matches!(
        encoder.encode(&RgbImage::new(161, 128), None),
        Err(CodecError::Size(161, 128))
    ));
}

/// Small seeded garbage: truncations, bit flips and random bytes.
fn corruptions(good: &[u8]) -> Vec<Vec<u8>> {
    let mut seed = 0x2400_0000_0000_0001u64;
    let mut next = move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    let mut out = vec![Vec::new(), vec![0, 0, 1], vec![0, 0, 0, 1, 0x65]];
    for cut in [5, 17, good.len() / 3, good.len() / 2, good.len() - 1] {
        out.push(good[..cut.min(good.len())].to_vec());
    }
    for _ in 0..40 {
        let mut flipped = good.to_vec();
        for _ in 0..(1 + next() % 8) {
            let at = (next() as usize) % flipped.len();
            flipped[at] ^= 1 << (next() % 8);
        }
        out.push(flipped);
    }
    for _ in 0..20 {
        let n = 16 + (next() % 2000) as usize;
        let mut random: Vec<u8> = (0..n).map(|_| next() as u8).collect();
        // Start codes with an IDR type now and then, so the decoder parses them.
        random[..5].copy_from_slice(&[0, 0, 0, 1, 0x65]);
        out.push(random);
    }
    out
}

#[test]
fn corrupt_input_never_panics_and_the_next_keyframe_recovers() {
    let mut encoder = Encoder::new(settings()).unwrap();
    let frames = encode_all(&mut encoder, 3);
    encoder.request_keyframe();
    let key = encoder.encode(&picture(40), None).unwrap().unwrap();
    assert!(key.keyframe);

    let mut decoder = Decoder::new().unwrap();
    decoder.decode(&frames[0].annex_b).unwrap().unwrap();
    let mut errors = 0;
    for bad in corruptions(&frames[1].annex_b)
        .into_iter()
        .chain(corruptions(&frames[0].annex_b))
    {
        // An error or nothing, either is fine; a panic or an abort is not.
        if decoder.decode(&bad).is_err() {
            errors += 1;
        }
    }
    assert!(errors > 0, "some garbage must be noticed");
    // Whatever state that left, the keyframe shows the right picture.
    let shown = decoder
        .decode(&key.annex_b)
        .unwrap()
        .expect("the keyframe's picture");
    assert!(psnr_db(&picture(40), &shown) > 30.0);
    assert!(!decoder.awaiting_keyframe());
}

#[test]
fn after_a_lost_frame_deltas_wait_for_a_keyframe() {
    let mut encoder = Encoder::new(settings()).unwrap();
    let frames = encode_all(&mut encoder, 4);
    encoder.request_keyframe();
    let key = encoder.encode(&picture(8), None).unwrap().unwrap();

    let mut decoder = Decoder::new().unwrap();
    // Before any keyframe, a delta shows nothing.
    assert!(decoder.awaiting_keyframe());
    assert!(decoder.decode(&frames[1].annex_b).unwrap().is_none());
    decoder.decode(&frames[0].annex_b).unwrap().unwrap();
    // Frame 1 is lost; frames 2 and 3 would be predicted from it.
    decoder.frame_lost();
    assert!(decoder.awaiting_keyframe());
    assert!(decoder.decode(&frames[2].annex_b).unwrap().is_none());
    assert!(decoder.decode(&frames[3].annex_b).unwrap().is_none());
    let shown = decoder
        .decode_rgba(&key.annex_b)
        .unwrap()
        .expect("a picture");
    assert_eq!(shown.dimensions(), (W, H));
    assert!(shown.pixels().all(|p| p.0[3] == 255));
    assert!(!decoder.awaiting_keyframe());
}

/// The JPEG's quantisation tables and sampling factors, from its markers.
fn jpeg_tables_and_sampling(bytes: &[u8]) -> (Vec<[u8; 64]>, Vec<u8>) {
    let mut tables = Vec::new();
    let mut sampling = Vec::new();
    let mut i = 2;
    while i + 4 <= bytes.len() && bytes[i] == 0xff {
        let marker = bytes[i + 1];
        let len = u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]) as usize;
        let body = &bytes[i + 4..i + 2 + len];
        match marker {
            0xdb => {
                for t in body.chunks_exact(65) {
                    tables.push(t[1..].try_into().unwrap());
                }
            }
            0xc0 => {
                let components = body[5] as usize;
                sampling = (0..components).map(|c| body[6 + 3 * c + 1]).collect();
            }
            0xda => break,
            _ => {}
        }
        i += 2 + len;
    }
    (tables, sampling)
}

#[test]
fn the_baseline_codes_as_libjpeg_defaults_at_quality_75() {
    assert_eq!(YARP_MJPEG_QUALITY, 75);
    let img = picture(0);
    let yarp = encode_jpeg(&img, YARP_MJPEG_QUALITY, Chroma::Subsampled420).unwrap();
    let full = encode_jpeg(&img, YARP_MJPEG_QUALITY, Chroma::Full444).unwrap();
    let (tables, sampling) = jpeg_tables_and_sampling(&yarp);
    // libjpeg's rule at 75: scale 50 %, Annex K's luma DC 16 → 8, chroma
    // DC 17 → 9 (zig-zag order, first entry).
    assert_eq!(tables.len(), 2);
    assert_eq!((tables[0][0], tables[1][0]), (8, 9));
    // 4:2:0: luma sampled 2×2, chroma 1×1.
    assert_eq!(sampling, [0x22, 0x11, 0x11]);
    assert_eq!(jpeg_tables_and_sampling(&full).1, [0x11, 0x11, 0x11]);
    assert!(yarp.len() < full.len());
    let shown = decode_jpeg(&yarp).unwrap();
    assert!(psnr_db(&img, &shown) > 28.0);
    assert!(decode_jpeg(&[1, 2, 3]).is_err());
}
