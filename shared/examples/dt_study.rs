//! The time-step study of a preset, so that a user can choose a larger Δt knowingly:
//! one realization (δ, seed, i) simulated at several Δt (in parallel threads), its
//! spectrum (D15: |∫ e^{-iωt} ω_bit dt| on 250 frequencies of [0, 1.5] Hz over the
//! window) compared with the finest by the relative L2 difference; each run's cost per
//! step is reported (wall time of its thread, so run it on an otherwise idle machine).
//!
//! `cargo run --release -p shared --example dt_study -- [PRESET] [T_I,T_F] [DT,DT,…]`
//! (defaults: seed, 150,250, 5e-5,1e-4,2e-4,5e-4; δ = 0.06, seed 1, realization 0;
//! the environment variables DELTA, SEED, REALIZATION or the options --delta, --seed,
//! --realization change those).

use std::collections::BTreeMap;
use std::time::Instant;

use clap::Parser;

use shared::identify::spectrum::SpectrumPlan;
use shared::model::Model;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::realization::Window;
use shared::random::realization_matrix;
use shared::random::sg_plus::Dispersion;
use shared::random::streams::Domain;

/// One run: its spectrum, µs per step, halvings and fixed-point iterations.
type Run = (Vec<f64>, f64, u64, u64);

/// One realization simulated at several Δt, its spectrum compared with the finest.
#[derive(Parser, Debug)]
#[command(name = "dt_study")]
struct Args {
    /// Model preset: axial-torsional or seed.
    #[arg(default_value = "seed", value_parser = preset)]
    preset: Preset,
    /// Observation window T_I,T_F in seconds (sampled at 100 Hz); the run ends at T_F.
    #[arg(value_name = "T_I,T_F", default_value = "150,250", value_parser = window)]
    window: (f64, f64),
    /// The time steps Δt, s, comma-separated.
    #[arg(
        value_name = "DT,DT,…",
        default_value = "5e-5,1e-4,2e-4,5e-4",
        value_delimiter = ','
    )]
    steps: Vec<f64>,
    /// Dispersion δ of the realization.
    #[arg(long, env = "DELTA", default_value_t = 0.06)]
    delta: f64,
    /// Sampling seed.
    #[arg(long, env = "SEED", default_value_t = 1)]
    seed: u64,
    /// Realization index i.
    #[arg(long, env = "REALIZATION", default_value_t = 0)]
    realization: u64,
}

fn preset(text: &str) -> Result<Preset, String> {
    Preset::parse(text).map_err(|e| e.to_string())
}

fn window(text: &str) -> Result<(f64, f64), String> {
    let expected = || format!("expected T_I,T_F in seconds with T_I < T_F, got '{text}'");
    let (a, b) = text.split_once(',').ok_or_else(expected)?;
    match (a.trim().parse::<f64>(), b.trim().parse::<f64>()) {
        (Ok(t_i), Ok(t_f)) if t_i.is_finite() && t_f.is_finite() && t_i < t_f => Ok((t_i, t_f)),
        _ => Err(expected()),
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let Args {
        preset,
        window: (t_i, t_f),
        mut steps,
        delta,
        seed,
        realization,
    } = Args::parse();
    if steps.is_empty() {
        return Err("no time step given".into());
    }
    steps.sort_by(f64::total_cmp);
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
