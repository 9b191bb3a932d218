//! The time-step study of a preset, so that a user can choose a larger Δt knowingly:
//! one realization (δ, seed, i) simulated at several Δt (in parallel threads), its
//! spectrum (D15: |∫ e^{-iωt} ω_bit dt| on 250 frequencies of [0, 1.5] Hz over the
//! window) compared with the finest by the relative L2 difference; each run's cost per
//! step is reported (wall time of its thread, so run it on an otherwise idle machine).
//!
//! `cargo run --release -p shared --example dt_study -- [PRESET] [T_I,T_F] [DT,DT,…]`
//! (defaults: seed, 150,250, 5e-5,1e-4,2e-4,5e-4; δ = 0.06, seed 1, realization 0;
//! the environment variables DELTA, SEED, REALIZATION change those).

use std::collections::BTreeMap;
use std::time::Instant;

use shared::identify::spectrum::SpectrumPlan;
use shared::model::Model;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::realization::{Window, realization_matrix};
use shared::random::sg_plus::Dispersion;
use shared::random::streams::Domain;

/// One run: its spectrum, µs per step, halvings and fixed-point iterations.
type Run = (Vec<f64>, f64, u64, u64);

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let preset = Preset::parse(args.get(1).map_or("seed", String::as_str))?;
    let window: Vec<f64> = args
        .get(2)
        .map_or("150,250", String::as_str)
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let [t_i, t_f] = window[..] else {
        return Err("the window is T_I,T_F".into());
    };
    let mut steps: Vec<f64> = args
        .get(3)
        .map_or("5e-5,1e-4,2e-4,5e-4", String::as_str)
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    steps.sort_by(f64::total_cmp);
    let delta: f64 = env_or("DELTA", 0.06);
    let seed: u64 = env_or("SEED", 1);
    let realization: u64 = env_or("REALIZATION", 0);
    let n_t = ((t_f - t_i) * 100.0).round() as usize;
    let w = Window {
        t_start: t_i,
        t_end: t_f,
        n_t,
    };
    let g = realization_matrix(
        Some(Dispersion::new(delta)?),
        Domain::Simulation,
        seed,
        realization,
    );
    let plan = SpectrumPlan::new(n_t, w.sample_rate(), (0.0, 1.5), 250)?;
    eprintln!(
        "{} preset, delta {delta}, seed {seed}, realization {realization}, window [{t_i}, {t_f}] s",
        preset.name()
    );
    let runs: Vec<Result<Run, String>> = std::thread::scope(|s| {
        let handles: Vec<_> = steps
            .iter()
            .map(|&dt| {
                let (plan, w) = (&plan, &w);
                s.spawn(move || -> Result<_, String> {
                    let mut o = BTreeMap::new();
                    o.insert("dt".to_string(), ParamValue::Number(dt));
                    o.insert("t_end".to_string(), ParamValue::Number(t_f));
                    let p = ModelParams::for_preset(preset, &o).map_err(|e| e.to_string())?;
                    let m = Model::new(preset, p).map_err(|e| e.to_string())?;
                    let started = Instant::now();
                    let sim = m.simulate(g, w).map_err(|e| e.to_string())?;
                    let wall = started.elapsed().as_secs_f64();
                    let spectrum = plan
                        .modulus(&sim.record.omega_bit)
                        .map_err(|e| e.to_string())?;
                    let st = sim.stats;
                    Ok((
                        spectrum,
                        1e6 * wall / st.n_steps as f64,
                        st.n_halvings,
                        st.fixed_point_iterations,
                    ))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err("the run panicked".into())))
            .collect()
    });
    let runs = runs.into_iter().collect::<Result<Vec<_>, _>>()?;
    let finest = &runs[0].0;
    let norm: f64 = finest.iter().map(|v| v * v).sum::<f64>().sqrt();
    println!(
        "{:>10} {:>22} {:>10} {:>10} {:>14}",
        "dt [s]", "rel L2 to the finest", "us/step", "halvings", "fixed-pt/step"
    );
    for (dt, (spectrum, us, halvings, fp)) in steps.iter().zip(&runs) {
        let d: f64 = spectrum
            .iter()
            .zip(finest)
            .map(|(a, b)| (a - b).powi(2))
            .sum::<f64>()
            .sqrt();
        let n_steps = (t_f / dt).round();
        println!(
            "{dt:>10e} {:>22.3e} {us:>10.1} {halvings:>10} {:>14.3}",
            d / norm,
            *fp as f64 / n_steps
        );
    }
    Ok(())
}
