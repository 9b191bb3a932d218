//! Cost of one time step of the `seed` preset: 0.2 s at Δt = 5e-5 s
//! (4 000 steps, all explicit forces on, fixed point of §3.6), on one core; divide the
//! reported time by 4 000 for µs/step. The first 0.2 s are the dearest stretch of a
//! realization: the D9 transient needs 1.34 fixed-point iterations a step over the first
//! second, against 1.005 averaged over 0–250 s, so this is an upper bound of the cost
//! per step.
//! Building the model (modes, bases, Gauss data) is outside the loop: `seed_model_build`.

use criterion::{Criterion, criterion_group, criterion_main};
use std::collections::BTreeMap;
use std::hint::black_box;

use shared::model::Model;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::realization::Window;
use shared::random::GMatrix;

fn seed_steps(c: &mut Criterion) {
    let mut o = BTreeMap::new();
    o.insert("t_end".to_string(), ParamValue::Number(0.2));
    let p = ModelParams::for_preset(Preset::Seed, &o).expect("valid parameters");
    let m = Model::new(Preset::Seed, p.clone()).expect("model builds");
    let window = Window {
        t_start: 0.0,
        t_end: 0.2,
        n_t: 20,
    };
    c.bench_function("seed_model_build", |b| {
        b.iter(|| black_box(Model::new(Preset::Seed, p.clone()).expect("model builds")));
    });
    let mut group = c.benchmark_group("seed_4000_steps");
    group.sample_size(10);
    group.bench_function("dt=5e-5", |b| {
        b.iter(|| black_box(m.simulate(GMatrix::IDENTITY, &window).expect("simulates")))
    });
    group.finish();
}

criterion_group!(benches, seed_steps);
criterion_main!(benches);
