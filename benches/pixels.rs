//! A camera frame's RGB → RGBA conversion (1024×768, iCub's cameras): the
//! bulk pass the camera's thread makes now (`RgbImage::to_rgba`) against
//! the per-pixel closure the robot thread used to run, kept here as the
//! baseline; the same for a 2048×768 side-by-side frame split into its
//! halves. The robot thread now only clones the `Arc`s. Ends with the
//! ratios, measured in this process, and the conversion's share of a core
//! at two cameras × 30 fps.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use gazexr_yarp::camera::split_side_by_side;
use gazexr_yarp::image::{self, PixelFormat, RgbImage};
use gazexr_yarp::Limits;

const WIDTH_PX: u32 = 1024;
const HEIGHT_PX: u32 = 768;
/// Each camera's frame rate; two cameras.
const FRAMES_PER_S: f64 = 30.0;

/// A camera frame `width_px` wide as the `tcp` transport decodes it.
fn frame(width_px: u32) -> RgbImage {
    let px: Vec<u8> = (0..width_px as usize * HEIGHT_PX as usize * 3)
        .map(|i| (i * 7 % 251) as u8)
        .collect();
    let bytes = image::encode(PixelFormat::Rgb, width_px, HEIGHT_PX, 8, &px);
    image::decode(&bytes, &Limits::default()).expect("a valid frame")
}

/// The baseline: the conversion `YarpRobot::frame_to_camera` made on the
/// robot thread before, one closure call and bounds-checked read a pixel.
fn per_pixel(img: &RgbImage) -> ::image::RgbaImage {
    ::image::RgbaImage::from_fn(img.width_px, img.height_px, |x, y| {
        let p = img.pixel(x, y).unwrap_or([0, 0, 0]);
        ::image::Rgba([p[0], p[1], p[2], 255])
    })
}

fn bulk(img: &RgbImage) -> ::image::RgbaImage {
    img.to_rgba().expect("a consistent frame")
}

/// A side-by-side frame's halves, the old way (on the robot thread).
fn stereo_per_pixel(img: &RgbImage) -> [::image::RgbaImage; 2] {
    let (l, r) = split_side_by_side(img).expect("an even width");
    [per_pixel(&l), per_pixel(&r)]
}

/// The same as the camera's thread makes them now.
fn stereo_bulk(img: &RgbImage) -> [::image::RgbaImage; 2] {
    let (l, r) = split_side_by_side(img).expect("an even width");
    [bulk(&l), bulk(&r)]
}

/// The median time of `f` over `runs` runs.
fn median(runs: usize, f: &mut impl FnMut()) -> Duration {
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed()
        })
        .collect();
    times.sort();
    times[runs / 2]
}

/// The old way's and the new way's median times, seconds, over rounds of
/// 11 runs each, alternating (so that both see the same machine).
fn old_and_new_s(mut old: impl FnMut(), mut new: impl FnMut()) -> (f64, f64) {
    let (mut o, mut n): (Vec<Duration>, Vec<Duration>) = (0..9)
        .map(|_| (median(11, &mut old), median(11, &mut new)))
        .unzip();
    o.sort();
    n.sort();
    (o[4].as_secs_f64(), n[4].as_secs_f64())
}

/// The figures, and the share of a core at `frames_per_s` such frames.
fn report(what: &str, frames_per_s: f64, (old_s, new_s): (f64, f64)) {
    println!(
        "{what}: per-pixel {:.3} ms, bulk {:.3} ms, per-pixel/bulk {:.1}x; at {frames_per_s} \
         frames/s {:.1} % of a core before (robot thread), {:.1} % now (camera threads)",
        old_s * 1e3,
        new_s * 1e3,
        old_s / new_s,
        old_s * frames_per_s * 100.0,
        new_s * frames_per_s * 100.0
    );
}

fn convert(c: &mut Criterion) {
    let img = frame(WIDTH_PX);
    assert_eq!(per_pixel(&img), bulk(&img), "both ways, the same pixels");
    let stereo = frame(2 * WIDTH_PX);
    assert_eq!(stereo_per_pixel(&stereo), stereo_bulk(&stereo));
    let mut g = c.benchmark_group("rgb to rgba 1024x768");
    g.bench_function("per-pixel (old, robot thread)", |b| {
        b.iter(|| per_pixel(black_box(&img)))
    });
    g.bench_function("bulk (new, camera thread)", |b| {
        b.iter(|| bulk(black_box(&img)))
    });
    g.finish();
    let mut g = c.benchmark_group("side-by-side 2048x768 to two rgba halves");
    g.bench_function("split, per-pixel (old, robot thread)", |b| {
        b.iter(|| stereo_per_pixel(black_box(&stereo)))
    });
    g.bench_function("split, bulk (new, camera thread)", |b| {
        b.iter(|| stereo_bulk(black_box(&stereo)))
    });
    g.finish();
    // Two cameras on two ports.
    report(
        "rgb to rgba 1024x768",
        2.0 * FRAMES_PER_S,
        old_and_new_s(
            || drop(black_box(per_pixel(black_box(&img)))),
            || drop(black_box(bulk(black_box(&img)))),
        ),
    );
    // Both on one side-by-side port.
    report(
        "side-by-side 2048x768 into halves",
        FRAMES_PER_S,
        old_and_new_s(
            || drop(black_box(stereo_per_pixel(black_box(&stereo)))),
            || drop(black_box(stereo_bulk(black_box(&stereo)))),
        ),
    );
}

criterion_group!(benches, convert);
criterion_main!(benches);
