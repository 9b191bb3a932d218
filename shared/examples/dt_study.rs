//! The time-step study of a preset, so that a user can choose a larger Δt knowingly.
//!
//! **One realization** (the default): one realization (δ, seed, i) simulated at several
//! Δt (in parallel threads), its spectrum (D15: |∫ e^{-iωt} ω_bit dt| on 250 frequencies
//! of [0, 1.5] Hz over the window) compared with the finest by the relative L2
//! difference; each run's cost per step is reported (wall time of its thread, so run it
//! on an otherwise idle machine).
//!
//! `cargo run --release -p shared --example dt_study -- [PRESET] [T_I,T_F] [DT,DT,…]`
//! (defaults: seed, 150,250, 5e-5,1e-4,2e-4,5e-4; δ = 0.06, seed 1, realization 0;
//! the environment variables DELTA, SEED, REALIZATION or the options --delta, --seed,
//! --realization change those).
//!
//! **A whole identification** (`--job JOB.json`): what the identification needs of Δt
//! is not a spectrum equal to 1e-5 but the same L(δ), δ_opt and calibration. The job is
//! identified in this process (as `coordinator local` would) once per Δt of `--steps`,
//! with the same germs, so that the differences are the step's alone; with
//! `--noise-seed S` once more at the largest Δt with sampling seed S, whose differences
//! to the same Δt with the job's seed are the Monte Carlo noise the others are judged
//! against (docs/model.md, "Time step"). Each result is written to `--results DIR` and
//! read back on the next run when its spec is the same, so an interrupted study resumes
//! and the table can be printed again without simulating.
//!
//! `cargo run --release -p shared --example dt_study -- --job examples/seed-dt-study.json
//! --steps 5e-5,1e-4,2e-4,5e-4,1e-3 --noise-seed 2 --threads 2`

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;

use shared::identification::{IdentificationResult, identify};
use shared::job::ExperimentSpec;
use shared::job::JobSpec;
use shared::model::Model;
use shared::model::params::{ModelParams, ParamValue, Preset};
use shared::model::window::Window;
use shared::random::realization_matrix;
use shared::random::sg_plus::Dispersion;
use shared::random::streams::Domain;
use shared::stats::spectrum::SpectrumPlan;

/// One run: its spectrum, µs per step, halvings and fixed-point iterations.
type Run = (Vec<f64>, f64, u64, u64);

/// One realization, or a whole identification, simulated at several Δt.
#[derive(Parser, Debug)]
#[command(name = "dt_study")]
struct Args {
    /// Model preset: axial-torsional or seed (one realization only).
    #[arg(default_value = "seed", value_parser = preset)]
    preset: Preset,
    /// Observation window T_I,T_F in seconds (sampled at 100 Hz); the run ends at T_F
    /// (one realization only).
    #[arg(value_name = "T_I,T_F", default_value = "150,250", value_parser = window)]
    window: (f64, f64),
    /// The time steps Δt, s, comma-separated.
    #[arg(
        value_name = "DT,DT,…",
        default_value = "5e-5,1e-4,2e-4,5e-4",
        value_delimiter = ','
    )]
    steps: Vec<f64>,
    /// The time steps Δt, s, comma-separated (the same as the positional list, for
    /// `--job`, which takes no preset or window).
    #[arg(long = "steps", value_name = "DT,DT,…", value_delimiter = ',')]
    steps_option: Vec<f64>,
    /// Dispersion δ of the realization.
    #[arg(long, env = "DELTA", default_value_t = 0.06)]
    delta: f64,
    /// Sampling seed.
    #[arg(long, env = "SEED", default_value_t = 1)]
    seed: u64,
    /// Realization index i.
    #[arg(long, env = "REALIZATION", default_value_t = 0)]
    realization: u64,
    /// Identify this job (JSON, as for POST /v1/jobs) at every Δt instead.
    #[arg(long, value_name = "JOB.json")]
    job: Option<PathBuf>,
    /// With --job: where each Δt's result is written and read back
    /// (default: target/dt-study/<the job's name>).
    #[arg(long, value_name = "DIR", requires = "job")]
    results: Option<PathBuf>,
    /// With --job: realizations simulated at once.
    #[arg(long, default_value_t = 2, requires = "job")]
    threads: usize,
    /// With --job: identify it once more at the largest Δt with this sampling seed, as the
    /// yardstick of Monte Carlo noise.
    #[arg(long, value_name = "S", requires = "job")]
    noise_seed: Option<u64>,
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
    let args = Args::parse();
    if let Some(job) = &args.job {
        let steps = if args.steps_option.is_empty() {
            vec![5e-5, 1e-4, 2e-4, 5e-4, 1e-3]
        } else {
            args.steps_option.clone()
        };
        return job_study(
            job,
            args.results.as_deref(),
            steps,
            args.threads,
            args.noise_seed,
        );
    }
    let Args {
        preset,
        window: (t_i, t_f),
        mut steps,
        steps_option,
        delta,
        seed,
        realization,
        ..
    } = args;
    if !steps_option.is_empty() {
        steps = steps_option;
    }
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

/// The job at one Δt and sampling seed: its result, computed or read back.
struct Identified {
    dt: f64,
    seed: u64,
    result: IdentificationResult,
}

/// `--job`: the job identified at every Δt (and the noise replica), then the table.
fn job_study(
    job: &Path,
    results: Option<&Path>,
    mut steps: Vec<f64>,
    threads: usize,
    noise_seed: Option<u64>,
) -> Result<(), Box<dyn std::error::Error>> {
    let text =
        std::fs::read_to_string(job).map_err(|e| format!("reading {}: {e}", job.display()))?;
    let spec = JobSpec::from_json(&text).map_err(|e| format!("{}: {e}", job.display()))?;
    if let Some(&bad) = steps.iter().find(|dt| !(dt.is_finite() && **dt > 0.0)) {
        return Err(format!(
            "--steps: a time step must be a positive number of seconds, got {bad}"
        )
        .into());
    }
    steps.sort_by(f64::total_cmp);
    steps.dedup();
    let dir = results.map_or_else(
        || PathBuf::from("target/dt-study").join(&spec.name),
        Path::to_path_buf,
    );
    std::fs::create_dir_all(&dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let mut runs = Vec::new();
    for &dt in &steps {
        runs.push(identified(&spec, dt, spec.sampling.seed, &dir, threads)?);
    }
    let largest = *steps.last().expect("at least one step");
    let noise = match noise_seed {
        Some(s) if s == spec.sampling.seed => {
            return Err(format!("--noise-seed {s} is the job's own sampling seed").into());
        }
        Some(s) => Some(identified(&spec, largest, s, &dir, threads)?),
        None => None,
    };
    print_table(&spec, &runs, noise.as_ref());
    Ok(())
}

/// The spec at step `dt` with sampling seed `seed`.
fn at_step(spec: &JobSpec, dt: f64, seed: u64) -> JobSpec {
    let mut s = spec.clone();
    s.model
        .params
        .insert("dt".to_string(), ParamValue::Number(dt));
    s.sampling.seed = seed;
    s
}

fn identified(
    spec: &JobSpec,
    dt: f64,
    seed: u64,
    dir: &Path,
    threads: usize,
) -> Result<Identified, Box<dyn std::error::Error>> {
    let spec = at_step(spec, dt, seed);
    let path = dir.join(format!("result-dt{dt:e}-seed{seed}.json"));
    if let Ok(bytes) = std::fs::read(&path) {
        let result: IdentificationResult = serde_json::from_slice(&bytes)
            .map_err(|e| format!("{}: not a result ({e}); remove it", path.display()))?;
        if result.spec != spec {
            return Err(format!(
                "{} holds the result of another spec; remove it or give another --results",
                path.display()
            )
            .into());
        }
        eprintln!("Δt {dt:e}, seed {seed}: read {}", path.display());
        return Ok(Identified { dt, seed, result });
    }
    eprintln!("Δt {dt:e}, seed {seed}: identifying with {threads} threads");
    let started = Instant::now();
    let result = identify(&spec, threads, &mut |p| {
        eprintln!(
            "  {} realizations, {:.0} s",
            p.realizations_done,
            started.elapsed().as_secs_f64()
        )
    })?;
    eprintln!(
        "Δt {dt:e}, seed {seed}: {:.0} s of wall time",
        started.elapsed().as_secs_f64()
    );
    std::fs::write(&path, serde_json::to_vec(&result)?)
        .map_err(|e| format!("writing {}: {e}", path.display()))?;
    Ok(Identified { dt, seed, result })
}

/// |L_a(δ) − L_b(δ)| (log10) per grid δ.
fn l_differences(a: &IdentificationResult, b: &IdentificationResult) -> Vec<f64> {
    a.curve
        .iter()
        .zip(&b.curve)
        .map(|(p, q)| (p.log_likelihood - q.log_likelihood).abs())
        .collect()
}

/// max over δ of |L_a(δ) − L_b(δ)|.
fn max_l_difference(a: &IdentificationResult, b: &IdentificationResult) -> f64 {
    l_differences(a, b).into_iter().fold(0.0, f64::max)
}

/// Relative L2 difference of two spectra.
fn relative_l2(a: &[f64], b: &[f64]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
    let n: f64 = b.iter().map(|y| y * y).sum::<f64>();
    (d / n).sqrt()
}

/// The calibration row whose true δ is the first synthetic experiment's, if on the grid.
fn truth_row(r: &IdentificationResult) -> Option<&shared::stats::calibration::CalibrationRow> {
    let truth = r.spec.experiment.entries().iter().find_map(|e| match e {
        ExperimentSpec::Synthetic { delta, .. } => Some(*delta),
        _ => None,
    })?;
    r.calibration
        .as_ref()?
        .iter()
        .find(|row| (row.delta - truth).abs() < 1e-12)
}

/// What one run shows: L(δ), δ_opt, the set, the coverage, the truth's calibration row.
struct Shown {
    curve: String,
    n_red: String,
    set: String,
    coverage: Option<(f64, usize)>,
    row: Option<(f64, f64, usize)>,
    fixed_point: f64,
}

fn shown(r: &IdentificationResult) -> Shown {
    let curve = r
        .curve
        .iter()
        .map(|p| format!("{:.3}", p.log_likelihood))
        .collect::<Vec<_>>()
        .join(" / ");
    let n_red = r
        .curve
        .iter()
        .map(|p| p.n_red.to_string())
        .collect::<Vec<_>>()
        .join(" / ");
    let set = match &r.confidence_set {
        Some(c) => format!("{:?}", c.deltas),
        None => "—".into(),
    };
    let coverage = r
        .confidence_set
        .as_ref()
        .map(|c| (c.coverage, c.pseudo_experiments));
    let row = truth_row(r).map(|row| (row.mean, row.sd, row.n));
    let (steps, fp) = r.deltas.iter().fold((0u64, 0u64), |(s, f), d| {
        (
            s + d.solver.n_steps + d.solver.n_halvings,
            f + d.solver.fixed_point_iterations,
        )
    });
    Shown {
        curve,
        n_red,
        set,
        coverage,
        row,
        fixed_point: fp as f64 / steps.max(1) as f64,
    }
}

/// The table (Markdown), then the Monte Carlo noise and the verdict per Δt.
fn print_table(spec: &JobSpec, runs: &[Identified], noise: Option<&Identified>) {
    let finest = &runs[0];
    let grid = spec
        .deltas
        .grid()
        .iter()
        .map(|d| format!("{d}"))
        .collect::<Vec<_>>()
        .join(" / ");
    let truth = truth_row(&finest.result).map(|r| r.delta);
    println!(
        "{} ({} δ × {}–{} realizations, window {:?} s); Δt compared with the finest, {:e} s, on the same germs\n",
        spec.name,
        spec.deltas.grid().len(),
        spec.sampling.min_realizations,
        spec.sampling.max_realizations,
        spec.analysis.t_window,
        finest.dt,
    );
    println!(
        "| Δt [s] | seed | log10 L(δ) at δ = {grid} | largest change of L | N_red | δ_opt | {:.0} % set | coverage | δ_opt when the truth is {}: mean ± sd | experiment's spectrum, rel. L2 | fixed-point iterations a step |",
        100.0
            * finest
                .result
                .confidence_set
                .as_ref()
                .map_or(0.9, |c| c.level),
        truth.map_or("—".into(), |t| t.to_string()),
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let line = |run: &Identified, against: &Identified| {
        let s = shown(&run.result);
        println!(
            "| {:e} | {} | {} | {:.3} | {} | {} | {} | {} | {} | {:.1e} | {:.3} |",
            run.dt,
            run.seed,
            s.curve,
            max_l_difference(&run.result, &against.result),
            s.n_red,
            run.result.delta_opt,
            s.set,
            s.coverage.map_or("—".into(), |(c, _)| format!("{c:.3}")),
            s.row
                .map_or("—".into(), |(m, sd, _)| format!("{m:.4} ± {sd:.4}")),
            relative_l2(
                &run.result.experiment_spectrum,
                &against.result.experiment_spectrum
            ),
            s.fixed_point,
        );
    };
    for run in runs {
        line(run, finest);
    }
    let Some(noise) = noise else {
        println!("\n(no --noise-seed: no Monte Carlo yardstick, no verdict)");
        return;
    };
    let same = runs.last().expect("at least one step");
    line(noise, same);
    // The yardsticks: L(δ) of an independent sample of the same size, and the standard
    // errors of the calibration's summaries on the finest run's own numbers.
    let l_noise = l_differences(&noise.result, &same.result);
    let f = shown(&finest.result);
    let coverage_se = f
        .coverage
        .map(|(c, n)| (c * (1.0 - c) / n.max(1) as f64).sqrt());
    let mean_se = f.row.map(|(_, sd, n)| sd / (n.max(1) as f64).sqrt());
    println!(
        "\nMonte Carlo noise: an independent sample (seed {}) moves L(δ) by {} at Δt = {:e} (δ_opt {} against {}); \
         the finest run's coverage has a standard error of {}, the mean δ_opt at the truth {}.",
        noise.seed,
        l_noise
            .iter()
            .map(|d| format!("{d:.3}"))
            .collect::<Vec<_>>()
            .join(" / "),
        noise.dt,
        noise.result.delta_opt,
        same.result.delta_opt,
        coverage_se.map_or("—".into(), |s| format!("{s:.3}")),
        mean_se.map_or("—".into(), |s| format!("{s:.4}")),
    );
    let mut chosen = None;
    for run in runs {
        let s = shown(&run.result);
        let mut moved = Vec::new();
        let dl = l_differences(&run.result, &finest.result);
        for ((p, d), n) in run.result.curve.iter().zip(&dl).zip(&l_noise) {
            if d > n {
                moved.push(format!("L({}) by {d:.3} > {n:.3}", p.delta));
            }
        }
        if run.result.delta_opt != finest.result.delta_opt {
            moved.push(format!(
                "δ_opt {} ≠ {}",
                run.result.delta_opt, finest.result.delta_opt
            ));
        }
        if let (Some((c, _)), Some((c0, _)), Some(se)) = (s.coverage, f.coverage, coverage_se)
            && (c - c0).abs() > 2.0 * se
        {
            moved.push(format!("coverage by {:.3} > 2 se", (c - c0).abs()));
        }
        if let (Some((m, _, _)), Some((m0, _, _)), Some(se)) = (s.row, f.row, mean_se)
            && (m - m0).abs() > 2.0 * se
        {
            moved.push(format!("mean δ_opt by {:.4} > 2 se", (m - m0).abs()));
        }
        if moved.is_empty() {
            println!("Δt = {:e}: within the noise", run.dt);
            if chosen.is_none_or(|c: f64| c < run.dt) {
                chosen = Some(run.dt);
            }
        } else {
            println!("Δt = {:e}: moved — {}", run.dt, moved.join("; "));
            break;
        }
    }
    if let Some(dt) = chosen {
        println!(
            "The largest Δt that, with every finer one, changes nothing beyond the noise: {dt:e} s"
        );
    }
}
