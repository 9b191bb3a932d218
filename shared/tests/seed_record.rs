//! The seed preset's record against a reference made before the cost of a step was
//! cut (docs/performance.md, "Where a seed step's time goes"): a change to how the
//! explicit forces are computed must leave what the identification observes — ω_bit
//! and its spectrum (docs/method.md §1.4) — within the time-step study's tolerances
//! (docs/model.md §3.6: the spectrum moves by 3.1e-6 between Δt = 5e-5 and 2e-4).
//!
//! The reference `tests/data/seed_record.json` was written by this test, with
//! `DRILLID_WRITE_SEED_RECORD=1`, on the code of commit 1db5903 (the file records the
//! commit): a random realization (δ = 0.06, seed 1, i = 0) of `seed` at Δt = 5e-5 over
//! 0–4 s, ω_bit sampled at 100 Hz on [1, 4) s, and its spectrum on 250 frequencies of
//! [0, 1.5] Hz.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use shared::model::Model;
use shared::model::newmark::SolverStats;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::window::Window;
use shared::random::realization_matrix;
use shared::random::sg_plus::Dispersion;
use shared::random::streams::Domain;
use shared::stats::spectrum::SpectrumPlan;

#[derive(Serialize, Deserialize)]
struct Reference {
    /// The commit whose code wrote the file.
    commit: String,
    delta: f64,
    seed: u64,
    realization: u64,
    dt: f64,
    window: Window,
    omega_bit: Vec<f64>,
    spectrum: Vec<f64>,
    stats: SolverStats,
}

const DELTA: f64 = 0.06;
const SEED: u64 = 1;
const REALIZATION: u64 = 0;
const DT: f64 = 5e-5;
const WINDOW: Window = Window {
    t_start: 1.0,
    t_end: 4.0,
    n_t: 300,
};

fn path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/seed_record.json")
}

fn run() -> (Vec<f64>, Vec<f64>, SolverStats) {
    let mut o = BTreeMap::new();
    o.insert("t_end".to_string(), ParamValue::Number(WINDOW.t_end));
    o.insert("dt".to_string(), ParamValue::Number(DT));
    let p = ModelParams::for_preset(Preset::Seed, &o).unwrap();
    let m = Model::new(Preset::Seed, p).unwrap();
    let g = realization_matrix(
        Some(Dispersion::new(DELTA).unwrap()),
        Domain::Simulation,
        SEED,
        REALIZATION,
    );
    let sim = m.simulate(g, &WINDOW).unwrap();
    let spectrum = SpectrumPlan::new(WINDOW.n_t, WINDOW.sample_rate(), (0.0, 1.5), 250)
        .unwrap()
        .modulus(&sim.record.omega_bit)
        .unwrap();
    (sim.record.omega_bit, spectrum, sim.stats)
}

fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    (d / b.iter().map(|y| y * y).sum::<f64>()).sqrt()
}

/// ω_bit and its spectrum equal the reference of commit 1db5903 within the time-step
/// study's tolerances: spectrum relative L2 ≤ 1e-6 (a third of the 3.1e-6 that Δt =
/// 2e-4 moves it by) and every ω_bit sample within 1e-6 of max |ω_bit|.
#[test]
fn seed_record_matches_the_reference() {
    let (omega, spectrum, stats) = run();
    if std::env::var_os("DRILLID_WRITE_SEED_RECORD").is_some() {
        let r = Reference {
            commit: std::env::var("DRILLID_SEED_RECORD_COMMIT").expect("name the commit"),
            delta: DELTA,
            seed: SEED,
            realization: REALIZATION,
            dt: DT,
            window: WINDOW,
            omega_bit: omega,
            spectrum,
            stats,
        };
        std::fs::create_dir_all(path().parent().unwrap()).unwrap();
        std::fs::write(path(), serde_json::to_string_pretty(&r).unwrap()).unwrap();
        return;
    }
    let r: Reference = serde_json::from_str(&std::fs::read_to_string(path()).unwrap()).unwrap();
    assert_eq!(
        (r.delta, r.seed, r.realization, r.dt, r.window),
        (DELTA, SEED, REALIZATION, DT, WINDOW)
    );
    assert_eq!(omega.len(), r.omega_bit.len());
    let scale = r.omega_bit.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let max_diff = omega
        .iter()
        .zip(&r.omega_bit)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    let spec = rel_l2(&spectrum, &r.spectrum);
    eprintln!(
        "against {}: max |d omega_bit| {:e} of {scale:e} rad/s, spectrum rel L2 {spec:e}; \
         fixed-point iterations {} (reference {}) over {} steps",
        r.commit,
        max_diff,
        stats.fixed_point_iterations,
        r.stats.fixed_point_iterations,
        stats.n_steps
    );
    assert!(max_diff <= 1e-6 * scale, "omega_bit moved by {max_diff}");
    assert!(spec <= 1e-6, "spectrum moved by {spec}");
    assert_eq!(stats.n_steps, r.stats.n_steps);
    assert_eq!(stats.fixed_point_failures, 0);
}
