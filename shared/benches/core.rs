//! Cost of one axial–torsional realization (0–250 s) at the seed's Δt = 5e-5 s and
//! at Δt = 1e-3 s, on one core.

use criterion::{Criterion, criterion_group, criterion_main};
use std::collections::BTreeMap;
use std::hint::black_box;

use shared::model::Model;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::window::Window;
use shared::random::GMatrix;

fn model(dt: f64) -> Model {
    let mut o = BTreeMap::new();
    o.insert("dt".to_string(), ParamValue::Number(dt));
    let p = ModelParams::for_preset(Preset::AxialTorsional, &o).expect("valid parameters");
    Model::new(Preset::AxialTorsional, p).expect("model builds")
}

fn realization(c: &mut Criterion) {
    let g = GMatrix {
        g11: 1.03,
        g12: -0.02,
        g22: 0.97,
    };
    let window = Window::default();
    let mut group = c.benchmark_group("axial_torsional_realization_0_250s");
    group.sample_size(10);
    for dt in [5e-5, 1e-3] {
        let m = model(dt);
        group.bench_function(format!("dt={dt:e}"), |b| {
            b.iter(|| black_box(m.simulate(g, &window).expect("simulates")))
        });
    }
    group.finish();
}

criterion_group!(benches, realization);
criterion_main!(benches);
