//! Cost of one time step of the `seed` preset: 0.19 s at Δt = 5e-5 s
//! (3 800 steps, all explicit forces on, fixed point of §3.6), on one core; divide the
//! reported time by 3 800 for µs/step. The first 0.2 s are the dearest stretch of a
//! realization: the D9 transient needs 1.34 fixed-point iterations a step over the first
//! second, against 1.005 averaged over 0–250 s, so this is an upper bound of the cost
//! per step.
//! Building the model (modes, bases, Gauss data) is outside the loop: `seed_model_build`.
//!
//! Before criterion's own measurements it prints three numbers, each the minimum of
//! several repetitions (the other core may be busy): the µs of one step, the µs of the
//! step's dense work alone — the expansion Φü and the projection Φᵀf of both bending
//! planes, 322 × 79 each, with the model's own matrices and kernels
//! (`forces::dense`) — and their ratio (docs/performance.md).

// The inputs are made with the platform's functions: they are never stored.
#![allow(clippy::disallowed_methods)]

use criterion::{Criterion, criterion_group, criterion_main};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

use shared::model::Model;
use shared::model::forces::dense;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::window::Window;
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
    print_step_and_dense_work(&m, &window);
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

/// The minimum over `reps` repetitions of the mean time of one call of `f` over `n`.
fn min_time(reps: usize, n: usize, mut f: impl FnMut()) -> f64 {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..n {
                f();
            }
            t.elapsed().as_secs_f64() / n as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// µs per seed step, µs of its dense work, and the ratio (see the module doc).
fn print_step_and_dense_work(m: &Model, window: &Window) {
    let mut steps = 0;
    let run = min_time(7, 1, || {
        let sim = m.simulate(GMatrix::IDENTITY, window).expect("simulates");
        steps = sim.stats.n_steps;
        black_box(sim);
    });
    let step_us = 1e6 * run / steps as f64;
    let f = m.forces.as_ref().expect("seed has explicit forces");
    let rows = f.y.shapes.nrows();
    let n = f.y.modes.len();
    let q: Vec<f64> = (0..n).map(|j| (j as f64 * 0.37).sin() * 1e-3).collect();
    let force: Vec<f64> = (0..rows).map(|r| (r as f64 * 0.11).cos() * 1e2).collect();
    let (mut u, mut w, mut out, mut out_z) =
        (vec![0.0; rows], vec![0.0; rows], vec![0.0; n], vec![0.0; n]);
    // As a step does it (forces/mod.rs): both planes in one pass over the y plane's
    // matrix, which the z plane mirrors.
    let dense_s = min_time(50, 2000, || {
        u.fill(0.0);
        w.fill(0.0);
        dense::gemv2_add([&mut u, &mut w], f.y.shapes.as_slice(), [black_box(&q), &q]);
        out.fill(0.0);
        out_z.fill(0.0);
        dense::project2_add(
            [&mut out, &mut out_z],
            &f.y.shapes_t,
            [black_box(&force), &force],
        );
        black_box((&u, &w, &out, &out_z));
    });
    let dense_us = 1e6 * dense_s;
    println!(
        "seed step: {step_us:.2} us/step ({steps} steps, min of 7 runs); dense work \
         (expansion + projection of both planes, {rows} x {n}): {dense_us:.2} us; \
         ratio {:.2}",
        step_us / dense_us
    );
}

criterion_group!(benches, seed_steps);
criterion_main!(benches);
