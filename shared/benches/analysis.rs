//! Benchmarks of the identification analysis (docs/method.md §1 step 4 and §3):
//!
//! - `spectrum_10000`: one `SpectrumPlan::modulus` on the seed grid (n_t = 10 000 samples at 100 Hz,
//!   band [0, 1.5] Hz, n_ω = 250, FFT length 16 600) — paid once per realization.
//! - `analysis_10x200`: `analyze_delta` for 10 candidate δ, each with 200 spectra of 250 values, then
//!   `optimum` — the whole post-processing of a seed-sized job, which must stay well under 1 s.
//! - `calibration_10x300`: the leave-one-germ-out calibration of the default likelihood
//!   (`shared::stats::calibration`, keep-basis) on 10 δ × 300 spectra — 3 000
//!   pseudo-experiments, each scored against every δ — on one thread.
//! - `cross_fit_seed_10x400_m10`, `cross_fit_learned_summary_10x400_m10`: the default
//!   calibration (10-fold cross-fit, 400 random groups of 10 germs per δ) of a ten-record
//!   job on 10 δ × 400 spectra, on every core.
//! - `cross_fit_threads/seed_10x400_m10/{1,2}`: the same default calibration (the seed's
//!   likelihood) on 1 and on 2 threads. After criterion's estimates it prints, per thread
//!   count, the minimum over the samples of the wall time and of the process's CPU time of
//!   one calibration, their ratio, and whether every thread count gave the same bytes
//!   (docs/performance.md, "The calibration on several cores").
//!
//! The synthetic spectra have a full-rank covariance with eigenvalues decaying like e^{−j/5}, so that
//! ε = 1e-4 keeps about as many components (≈ 45) as the seed's N_red = 40.

// The inputs are made with the platform's functions: they are never stored.
#![allow(clippy::disallowed_methods)]

use std::f64::consts::PI;
use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use shared::job::Likelihood;
use shared::stats::calibration::{
    DeltaSamples, LikelihoodSettings, Method, pseudo_optima_in_threads,
};
use shared::stats::density::densities;
use shared::stats::kde::Bandwidth;
use shared::stats::likelihood::{analyze_delta, optimum};
use shared::stats::spectrum::SpectrumPlan;

/// splitmix64 + Box–Muller: deterministic inputs without extra dependencies.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        (-2.0 * self.uniform().ln()).sqrt() * (2.0 * PI * self.uniform()).cos()
    }
}

const N_W: usize = 250;

/// W = m + δ·(v + Σ_j √λ_j z_j q_j), q_j an orthonormal cosine basis, λ_j = e^{−j/5}.
fn spectrum(delta: f64, rng: &mut Rng) -> Vec<f64> {
    let n = N_W as f64;
    let z: Vec<f64> = (0..N_W)
        .map(|j| (-(j as f64) / 10.0).exp() * rng.normal())
        .collect();
    (0..N_W)
        .map(|k| {
            let mean = 50.0 * (-((k as f64 - 83.0) / 10.0).powi(2)).exp() + 1.0;
            let fluct: f64 = z
                .iter()
                .enumerate()
                .map(|(j, zj)| {
                    let norm = if j == 0 {
                        (1.0 / n).sqrt()
                    } else {
                        (2.0 / n).sqrt()
                    };
                    zj * norm * (PI * j as f64 * (k as f64 + 0.5) / n).cos()
                })
                .sum();
            mean + delta * (3.0 * mean / 50.0 + 20.0 * fluct)
        })
        .collect()
}

fn bench_spectrum(c: &mut Criterion) {
    let plan = SpectrumPlan::new(10_000, 100.0, (0.0, 1.5), 250).expect("seed grid");
    let mut rng = Rng(1);
    let x: Vec<f64> = (0..10_000)
        .map(|j| 5.24 + (2.0 * PI * 0.5 * j as f64 / 100.0).sin() + 0.1 * rng.normal())
        .collect();
    c.bench_function("spectrum_10000", |b| {
        b.iter(|| plan.modulus(black_box(&x)).expect("valid samples"))
    });
}

fn bench_analysis(c: &mut Criterion) {
    let grid: Vec<f64> = (1..=10).map(|i| 0.01 * i as f64).collect();
    let sets: Vec<Vec<Vec<f64>>> = grid
        .iter()
        .map(|&d| (0..200).map(|i| spectrum(d, &mut Rng(1000 + i))).collect())
        .collect();
    let experiment = spectrum(0.06, &mut Rng(u64::MAX / 3));
    c.bench_function("analysis_10x200", |b| {
        b.iter(|| {
            let curve: Vec<_> = grid
                .iter()
                .zip(&sets)
                .map(|(&d, s)| {
                    analyze_delta(d, black_box(s), &experiment, 1e-4, Bandwidth::Silverman)
                        .expect("valid spectra")
                })
                .collect();
            optimum(&curve).expect("valid grid")
        })
    });
}

fn bench_calibration(c: &mut Criterion) {
    let grid: Vec<f64> = (1..=10).map(|i| 0.01 * i as f64).collect();
    // Realization i draws the same germs at every δ (common random numbers).
    let sets: Vec<Vec<Vec<f64>>> = grid
        .iter()
        .map(|&d| (0..300).map(|i| spectrum(d, &mut Rng(1000 + i))).collect())
        .collect();
    let germs: Vec<u64> = (0..300).collect();
    let settings = LikelihoodSettings {
        likelihood: Likelihood::Seed,
        eps: 1e-4,
        n_red: None,
        bandwidth: Bandwidth::Silverman,
        summary: Default::default(),
        channels: Vec::new(),
    };
    c.bench_function("calibration_10x300", |b| {
        b.iter(|| {
            let refs: Vec<&[Vec<f64>]> = sets.iter().map(Vec::as_slice).collect();
            let dens = densities(
                &grid,
                &refs,
                Likelihood::Seed,
                1e-4,
                None,
                Bandwidth::Silverman,
            )
            .expect("valid spectra");
            let samples: Vec<DeltaSamples> = refs
                .iter()
                .map(|s| DeltaSamples {
                    spectra: s,
                    germs: &germs,
                    gs: &[],
                })
                .collect();
            pseudo_optima_in_threads(
                &grid,
                &samples,
                &dens,
                1,
                usize::MAX,
                Method::KeepBasis,
                settings.clone(),
                1,
            )
            .expect("calibrates")
        })
    });
}

/// The default calibration of a 10-record job: the 10-fold cross-fit of the seed's
/// likelihood and of the learned summary on 10 δ × 400 spectra, 400 random groups of 10
/// germs per δ (4 000 pseudo-experiments), on every core the machine has.
fn bench_cross_fit(c: &mut Criterion) {
    use shared::random::GMatrix;
    use shared::stats::calibration::{CrossFitSettings, FittedLikelihood, Groups, cross_fit};
    use shared::stats::grid::GridModel;
    use shared::stats::likelihood::LikelihoodSettings;
    let grid: Vec<f64> = (1..=10).map(|i| 0.01 * i as f64).collect();
    let sets: Vec<Vec<Vec<f64>>> = grid
        .iter()
        .map(|&d| (0..400).map(|i| spectrum(d, &mut Rng(1000 + i))).collect())
        .collect();
    // G_b of the learned summary: any matrices the spectra do not determine will do for
    // the cost.
    let gs: Vec<GMatrix> = (0..400)
        .map(|i| {
            let mut r = Rng(77 + i);
            GMatrix {
                g11: 1.0 + 0.05 * r.normal(),
                g12: 0.03 * r.normal(),
                g22: 1.0 + 0.05 * r.normal(),
            }
        })
        .collect();
    let germs: Vec<u64> = (0..400).collect();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    for (name, likelihood) in [
        ("cross_fit_seed_10x400_m10", Likelihood::Seed),
        (
            "cross_fit_learned_summary_10x400_m10",
            Likelihood::LearnedSummary,
        ),
    ] {
        let settings = LikelihoodSettings {
            likelihood,
            eps: 1e-4,
            n_red: None,
            bandwidth: Bandwidth::Silverman,
            summary: Default::default(),
            channels: Vec::new(),
        };
        c.bench_function(name, |b| {
            b.iter(|| {
                let samples: Vec<DeltaSamples> = sets
                    .iter()
                    .map(|s| DeltaSamples {
                        spectra: s,
                        germs: &germs,
                        gs: &gs,
                    })
                    .collect();
                let fit = |kept: &[DeltaSamples]| -> Result<FittedLikelihood, _> {
                    Ok(Box::new(GridModel::fit(&grid, kept, &settings)?) as FittedLikelihood)
                };
                cross_fit(
                    &grid,
                    &samples,
                    10,
                    &CrossFitSettings {
                        from_fold: 0,
                        folds: 10,
                        groups: Groups::Random,
                        per_delta: None,
                        seed: 1,
                        threads,
                    },
                    &fit,
                )
                .expect("calibrates")
            })
        });
    }
}

/// Wall and CPU seconds of the calibrations one thread count ran, and the bytes of its
/// answers.
#[derive(Default)]
struct Timings {
    wall: Vec<f64>,
    cpu: Vec<f64>,
    bytes: Option<Vec<u8>>,
}

/// The CPU time (user + system) of this process and all its threads so far, from
/// /proc/self/stat (in USER_HZ = 100 ticks a second); None off Linux.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The fields after the command name, which is in parentheses and may hold spaces.
    let after = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = after.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of proc(5); `after` starts at field 3.
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// The bytes of a cross-fit's answers: every pseudo-experiment's grid index and the bits
/// of its δ̂, row by row in order, then the germs of each row.
fn answer_bytes(pseudo: &[Vec<shared::stats::calibration::Pseudo>], germs: &[usize]) -> Vec<u8> {
    let mut out = Vec::new();
    for row in pseudo {
        out.extend((row.len() as u64).to_le_bytes());
        for p in row {
            out.extend((p.index as u64).to_le_bytes());
            out.extend(p.delta_hat.to_bits().to_le_bytes());
        }
    }
    for g in germs {
        out.extend((*g as u64).to_le_bytes());
    }
    out
}

/// The default calibration of a 10-record job (the seed's likelihood, 10-fold cross-fit,
/// random groups of 10 germs, 10 δ × 400 spectra) on 1 and 2 threads: criterion's
/// estimates, then the minimum wall and CPU time of each and whether their bytes agree.
fn bench_cross_fit_threads(c: &mut Criterion) {
    use shared::stats::calibration::{CrossFitSettings, FittedLikelihood, Groups, cross_fit};
    use shared::stats::grid::GridModel;
    use std::cell::RefCell;
    use std::time::Instant;
    let grid: Vec<f64> = (1..=10).map(|i| 0.01 * i as f64).collect();
    let sets: Vec<Vec<Vec<f64>>> = grid
        .iter()
        .map(|&d| (0..400).map(|i| spectrum(d, &mut Rng(1000 + i))).collect())
        .collect();
    let germs: Vec<u64> = (0..400).collect();
    let settings = LikelihoodSettings {
        likelihood: Likelihood::Seed,
        eps: 1e-4,
        n_red: None,
        bandwidth: Bandwidth::Silverman,
        summary: Default::default(),
        channels: Vec::new(),
    };
    let samples: Vec<DeltaSamples> = sets
        .iter()
        .map(|s| DeltaSamples {
            spectra: s,
            germs: &germs,
            gs: &[],
        })
        .collect();
    let fit = |kept: &[DeltaSamples]| -> Result<FittedLikelihood, _> {
        Ok(Box::new(GridModel::fit(&grid, kept, &settings)?) as FittedLikelihood)
    };
    let thread_counts = [1usize, 2];
    let timings: Vec<RefCell<Timings>> = thread_counts.iter().map(|_| Default::default()).collect();
    let mut group = c.benchmark_group("cross_fit_threads");
    for (&threads, timing) in thread_counts.iter().zip(&timings) {
        group.bench_function(format!("seed_10x400_m10/{threads}"), |b| {
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    let cpu = process_cpu_seconds();
                    let t = Instant::now();
                    let (pseudo, used) = cross_fit(
                        &grid,
                        black_box(&samples),
                        10,
                        &CrossFitSettings {
                            from_fold: 0,
                            folds: 10,
                            groups: Groups::Random,
                            per_delta: None,
                            seed: 1,
                            threads,
                        },
                        &fit,
                    )
                    .expect("calibrates");
                    let wall = t.elapsed();
                    total += wall;
                    let mut timing = timing.borrow_mut();
                    timing.wall.push(wall.as_secs_f64());
                    if let (Some(a), Some(b)) = (cpu, process_cpu_seconds()) {
                        timing.cpu.push(b - a);
                    }
                    let bytes = answer_bytes(&pseudo, &used);
                    match &timing.bytes {
                        None => timing.bytes = Some(bytes),
                        Some(first) => assert_eq!(first, &bytes, "{threads} threads: other bytes"),
                    }
                }
                total
            })
        });
    }
    group.finish();
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let ran: Vec<(usize, Timings)> = thread_counts
        .iter()
        .zip(timings)
        .map(|(&t, r)| (t, r.into_inner()))
        .filter(|(_, r)| !r.wall.is_empty())
        .collect();
    for (threads, r) in &ran {
        println!(
            "cross_fit_threads seed_10x400_m10, {threads} thread(s): wall {:.3} s, CPU {:.2} s \
             (min of {} runs)",
            min(&r.wall),
            min(&r.cpu),
            r.wall.len()
        );
    }
    if let [(_, one), (_, two)] = ran.as_slice() {
        println!(
            "cross_fit_threads seed_10x400_m10: 2 threads / 1 thread = {:.3} (wall), same bytes: {}",
            min(&two.wall) / min(&one.wall),
            if one.bytes == two.bytes { "yes" } else { "NO" }
        );
    }
}

criterion_group!(spectrum_benches, bench_spectrum);
criterion_group! {
    name = calibration_benches;
    // One iteration is a few seconds: criterion's minimum of 10 samples.
    config = Criterion::default()
        .sample_size(10)
        .measurement_time(std::time::Duration::from_secs(60));
    targets = bench_calibration, bench_cross_fit, bench_cross_fit_threads
}
criterion_group! {
    name = analysis_benches;
    // One iteration is ~0.2 s: 30 samples in 10 s keep the run short and within criterion's budget.
    config = Criterion::default()
        .sample_size(30)
        .measurement_time(std::time::Duration::from_secs(10));
    targets = bench_analysis
}
criterion_main!(spectrum_benches, analysis_benches, calibration_benches);
