//! The model's time step and modal reduction, judged by what the identification
//! observes: the spectrum of ω_bit (docs/method.md §1.4). These tests need both the
//! model and the spectrum, so they live here, against the public API, rather than
//! inside `model` (which does not import `stats`).

use std::collections::BTreeMap;

use shared::model::Model;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::realization::Simulation;
use shared::model::window::Window;
use shared::random::realization_matrix;
use shared::random::sg_plus::Dispersion;
use shared::random::streams::Domain;
use shared::stats::spectrum::SpectrumPlan;

fn model(overrides: &[(&str, ParamValue)]) -> Model {
    let o: BTreeMap<String, ParamValue> = overrides
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    let p = ModelParams::for_preset(Preset::AxialTorsional, &o).unwrap();
    Model::new(Preset::AxialTorsional, p).unwrap()
}

fn num(v: f64) -> ParamValue {
    ParamValue::Number(v)
}

fn spectrum(sim: &Simulation, w: &Window) -> Vec<f64> {
    SpectrumPlan::new(w.n_t, w.sample_rate(), (0.0, 1.5), 250)
        .unwrap()
        .modulus(&sim.record.omega_bit)
        .unwrap()
}

fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    (d / b.iter().map(|y| y * y).sum::<f64>()).sqrt()
}

/// Spectra at Δt and Δt/2 agree (time convergence). Measured on a random
/// realization (δ = 0.1, seed 1, i = 3): relative L2 difference 5.3e-4 between
/// Δt = 1e-3 and 2.5e-5, 1.1e-6 between 5e-5 and 2.5e-5; asserted with margin.
#[test]
fn spectra_converge_in_the_time_step() {
    let w = Window {
        t_start: 150.0,
        t_end: 250.0,
        n_t: 10_000,
    };
    let g = realization_matrix(
        Some(Dispersion::new(0.1).unwrap()),
        Domain::Simulation,
        1,
        3,
    );
    let run = |dt: f64| spectrum(&model(&[("dt", num(dt))]).simulate(g, &w).unwrap(), &w);
    let coarse = run(1e-3);
    let half = run(5e-4);
    let d = rel_l2(&coarse, &half);
    assert!(d < 2e-3, "dt 1e-3 vs 5e-4: {d}");
    let fine = run(5e-5);
    let finer = run(2.5e-5);
    let d = rel_l2(&fine, &finer);
    assert!(d < 1e-5, "dt 5e-5 vs 2.5e-5: {d}");
}

/// The seed's reduced basis (1 rigid + 3 axial, 4 torsional, the spin imposed)
/// against the unreduced model (every mode: the full FE model). Measured: relative
/// L2 difference of the spectra 1.0e-3 at Δt = 5e-5 (7.3e-3 at Δt = 1e-3, where
/// the unreduced model's high modes are under-resolved); asserted with margin.
#[test]
fn reduced_and_unreduced_models_agree() {
    let w = Window::default();
    let g = realization_matrix(
        Some(Dispersion::new(0.1).unwrap()),
        Domain::Simulation,
        1,
        3,
    );
    let all = ParamValue::Word("all".into());
    let reduced = spectrum(&model(&[]).simulate(g, &w).unwrap(), &w);
    let full_model = model(&[("n_axial_modes", all.clone()), ("n_torsional_modes", all)]);
    assert_eq!(full_model.n_modes(), 161 + 160);
    let full = spectrum(&full_model.simulate(g, &w).unwrap(), &w);
    let d = rel_l2(&reduced, &full);
    assert!(d < 5e-3, "reduced vs unreduced: {d}");
}
