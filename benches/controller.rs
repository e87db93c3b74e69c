//! One controller tick (both eyes' hits, dead zones, velocity law and
//! saturation), against the 10 ms control period.

use criterion::{criterion_group, criterion_main, Criterion};
use gazexr::config::Config;
use gazexr_core::Controller;
use std::hint::black_box;

fn tick(c: &mut Criterion) {
    let config = Config::default();
    let mut controller = Controller::new(config.control_params(), config.rig());
    let (gaze, measured) = gazexr::frontends::bench::tick_inputs();
    let mut t_s = 0.0;
    c.bench_function("controller tick", |b| {
        b.iter(|| {
            t_s += 0.01;
            black_box(controller.tick(black_box(t_s), black_box(&gaze), black_box(&measured)))
        })
    });
}

criterion_group!(benches, tick);
criterion_main!(benches);
