//! The calibration of δ_opt, tested as statistical claims (docs: README "What to
//! expect from the method"; `shared::stats::calibration`).
//!
//! Every test here works on one set of simulations, made once: the axial–torsional
//! model at Δt = 1e-3 s, the seed's grid 0.01 … 0.10, 200 realizations per δ (sampling
//! seed 1). Fresh experiments come from the experiment stream, which no simulation
//! uses. Each test states its false-alarm rate and has a control that shows it can
//! reject. All seeds are fixed, so each verdict is reproducible.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

use shared::identification::{NumericsRecord, RealizationOutput, Task, analyze, run_tasks};
use shared::job::{Experiment, JobSpec, Likelihood, PreparedJob};
use shared::model::realization::Record;
use shared::protocol::{TaskOutput, WireOutput};
use shared::random::sg_plus::Dispersion;
use shared::stats::calibration::{
    DeltaSamples, LikelihoodSettings, Method, argmax, pseudo_optima, summarize,
};
use shared::stats::channels::Channel;
use shared::stats::density::{DeltaDensity, densities};
use shared::stats::kde::Bandwidth;
use shared::stats::likelihood::optimum;

/// Realizations per δ of the shared simulations.
const N: usize = 200;

struct Sims {
    job: PreparedJob,
    grid: Vec<f64>,
    samples: Vec<Vec<RealizationOutput>>,
    deterministic: (RealizationOutput, Record),
}

impl Sims {
    fn spectra(&self) -> Vec<Vec<Vec<f64>>> {
        self.samples
            .iter()
            .map(|s| s.iter().map(|o| o.spectrum.clone()).collect())
            .collect()
    }
}

fn sims() -> &'static Sims {
    static SIMS: OnceLock<Sims> = OnceLock::new();
    SIMS.get_or_init(|| {
        let spec = JobSpec::from_json(&format!(
            r#"{{"name": "calibration-tests",
                "model": {{"preset": "axial-torsional", "params": {{"dt": 0.001}}}},
                "experiment": {{"synthetic": {{"delta": 0.06, "seed": 2024}}}},
                "sampling": {{"seed": 1, "min_realizations": {N}, "max_realizations": {N}}}}}"#
        ))
        .expect("valid spec");
        let job = spec.prepare().expect("valid");
        let mut tasks = vec![Task::Deterministic];
        for d in 0..job.deltas.len() {
            tasks.extend((0..N as u64).map(|index| Task::Sample {
                delta_index: d,
                index,
            }));
        }
        // Made once per build and shared by this file's tests, which nextest runs as
        // processes of their own; outputs in the wire form (exact f64 bytes).
        let made: Vec<TaskOutput> = drillid_tests::made_once(
            Path::new(env!("CARGO_TARGET_TMPDIR")),
            "calibration-sims",
            || {
                tasks
                    .iter()
                    .zip(run_tasks(&job, &tasks, 2))
                    .map(|(&task, r)| {
                        let (output, record) = r.expect("simulates");
                        TaskOutput {
                            task,
                            output: WireOutput::from_output(&output),
                            record: (task == Task::Deterministic).then_some(record),
                        }
                    })
                    .collect()
            },
        );
        assert_eq!(
            made.iter().map(|o| o.task).collect::<Vec<_>>(),
            tasks,
            "the simulations of these tasks"
        );
        let mut outs = made.into_iter().map(|o| (o.output.to_output(), o.record));
        let (det, record) = outs.next().expect("deterministic");
        let deterministic = (det, record.expect("the deterministic record"));
        let samples: Vec<Vec<RealizationOutput>> = (0..job.deltas.len())
            .map(|_| outs.by_ref().take(N).map(|o| o.0).collect())
            .collect();
        assert!(
            samples.iter().flatten().all(|o| o.failure.is_none()),
            "every realization finishes"
        );
        Sims {
            grid: job.deltas.iter().map(|d| d.value()).collect(),
            job,
            samples,
            deterministic,
        }
    })
}

/// The spectra of synthetic experiments at `delta` from germs `germs` of the
/// experiment stream of `seed`.
fn fresh_experiments(
    job: &PreparedJob,
    delta: f64,
    seed: u64,
    germs: std::ops::Range<u64>,
) -> Vec<Vec<f64>> {
    let mut j = job.clone();
    j.experiments = germs
        .map(|germ| Experiment::Synthetic {
            delta: Some(Dispersion::new(delta).expect("valid")),
            seed,
            germ,
        })
        .collect();
    let tasks: Vec<Task> = (0..j.experiments.len())
        .map(|index| Task::Experiment { index })
        .collect();
    run_tasks(&j, &tasks, 2)
        .into_iter()
        .map(|r| r.expect("simulates").0.spectrum)
        .collect()
}

fn settings() -> LikelihoodSettings {
    LikelihoodSettings {
        likelihood: Likelihood::Seed,
        eps: 1e-4,
        n_red: None,
        bandwidth: Bandwidth::Silverman,
        summary: Default::default(),
        channels: Vec::new(),
    }
}

/// The δ_opt (grid index) of every pseudo-experiment, groups of `m` germs, at most `cap`
/// groups per δ.
fn calibrate(
    s: &Sims,
    dens: &[DeltaDensity],
    m: usize,
    cap: usize,
    method: Method,
) -> Vec<Vec<usize>> {
    let spectra = s.spectra();
    let germs = first_germs(&vec![N; s.grid.len()]);
    let samples = first_samples(&spectra, &germs);
    pseudo_optima(&s.grid, &samples, dens, m, cap, method, settings()).expect("calibrates")
}

/// Germs 0 … n[i] − 1 of each grid δ_i.
fn first_germs(n: &[usize]) -> Vec<Vec<u64>> {
    n.iter().map(|&k| (0..k as u64).collect()).collect()
}

/// Each δ's first realizations, those of `germs` (from [`first_germs`]).
fn first_samples<'a>(spectra: &'a [Vec<Vec<f64>>], germs: &'a [Vec<u64>]) -> Vec<DeltaSamples<'a>> {
    spectra
        .iter()
        .zip(germs)
        .map(|(sp, g)| DeltaSamples {
            spectra: &sp[..g.len()],
            germs: g,
            gs: &[],
        })
        .collect()
}

fn seed_densities(s: &Sims) -> Vec<DeltaDensity> {
    let spectra = s.spectra();
    let refs: Vec<&[Vec<f64>]> = spectra.iter().map(|sp| sp.as_slice()).collect();
    densities(
        &s.grid,
        &refs,
        Likelihood::Seed,
        1e-4,
        None,
        Bandwidth::Silverman,
    )
    .expect("densities")
}

/// A deterministic uniform generator for the Monte Carlo p-values (splitmix64).
struct Uniform(u64);

impl Uniform {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Pearson's X² of observed counts against cell probabilities.
fn pearson(observed: &[usize], p: &[f64]) -> f64 {
    let n: usize = observed.iter().sum();
    observed
        .iter()
        .zip(p)
        .map(|(&o, &p)| (o as f64 - n as f64 * p).powi(2) / (n as f64 * p))
        .sum()
}

/// Goodness of fit of `observed` counts to a calibration row (counts over the grid):
/// the row's cell probabilities with half a pseudo-count per cell (so that a cell the
/// calibration never reached is improbable, not impossible), Pearson's X², and its
/// p-value by 20 000 multinomial draws under those probabilities (exact in the limit,
/// valid for sparse cells where the χ² approximation is not).
fn fit_p_value(observed: &[usize], row: &[usize], seed: u64) -> f64 {
    let total = row.iter().sum::<usize>() as f64 + 0.5 * row.len() as f64;
    let p: Vec<f64> = row.iter().map(|&c| (c as f64 + 0.5) / total).collect();
    let n: usize = observed.iter().sum();
    let x2 = pearson(observed, &p);
    let mut u = Uniform(seed);
    let draws = 20_000;
    let mut at_least = 0;
    let mut counts = vec![0usize; p.len()];
    for _ in 0..draws {
        counts.iter_mut().for_each(|c| *c = 0);
        for _ in 0..n {
            let mut r = u.next();
            let mut k = 0;
            while k + 1 < p.len() && r >= p[k] {
                r -= p[k];
                k += 1;
            }
            counts[k] += 1;
        }
        if pearson(&counts, &p) >= x2 - 1e-12 {
            at_least += 1;
        }
    }
    (at_least + 1) as f64 / (draws + 1) as f64
}

/// Two-sided exact binomial p-value of `k` successes in `n` trials at probability `p`
/// (the sum of the probabilities of outcomes no more likely than `k`).
fn binomial_p_value(k: usize, n: usize, p: f64) -> f64 {
    let ln_fact: Vec<f64> = std::iter::once(0.0)
        .chain((1..=n).scan(0.0, |s, i| {
            *s += (i as f64).ln();
            Some(*s)
        }))
        .collect();
    let pmf = |i: usize| {
        (ln_fact[n] - ln_fact[i] - ln_fact[n - i]
            + i as f64 * p.ln()
            + (n - i) as f64 * (1.0 - p).ln())
        .exp()
    };
    let at = pmf(k);
    (0..=n)
        .map(pmf)
        .filter(|&q| q <= at * (1.0 + 1e-9))
        .sum::<f64>()
        .min(1.0)
}

/// P(X ≤ k) for X ~ Binomial(n, p): the one-sided p-value of "the rate is below p".
fn binomial_lower_tail(k: usize, n: usize, p: f64) -> f64 {
    let mut ln_choose = 0.0; // ln C(n, i), built up from i = 0
    let mut total = 0.0;
    for i in 0..=k {
        if i > 0 {
            ln_choose += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        total += (ln_choose + i as f64 * p.ln() + (n - i) as f64 * (1.0 - p).ln()).exp();
    }
    total.min(1.0)
}

/// Leaving the group's kernels out of each δ's density (the cheap calibration the
/// analysis uses) gives the confusion matrix of refitting every density without the
/// group (exact) within Monte Carlo noise. On the same 300 pseudo-experiments (the first
/// 30 germs of each δ), the rows of the two methods are compared as samples of 30: a
/// permutation test of homogeneity (labels reassigned at random within each row, 20 000
/// times) of Σ_cells (n_keep − n_refit)²/(n_keep + n_refit), false alarm 1 %. Control:
/// the same test rejects refit's rows against keep-basis rows of the truth two grid steps
/// away — the resolution the claim needs.
///
/// Measured beside it, and reported rather than asserted: the two methods are not
/// identical pseudo-experiment by pseudo-experiment — 276 of 300 agree, and a paired
/// test (swaps within pairs) detects the difference (p ≈ 1e-4).
#[test]
fn keeping_the_basis_gives_the_confusion_matrix_of_refitting() {
    let s = sims();
    let dens = seed_densities(s);
    let cap = 30;
    let keep = calibrate(s, &dens, 1, cap, Method::KeepBasis);
    let refit = calibrate(s, &dens, 1, cap, Method::Refit);
    let n_delta = s.grid.len();
    let chi2 = |ca: &[i64], cb: &[i64]| -> f64 {
        ca.iter()
            .zip(cb)
            .filter(|(a, b)| *a + *b > 0)
            .map(|(a, b)| ((a - b) * (a - b)) as f64 / (a + b) as f64)
            .sum()
    };
    let counts = |r: &[usize]| {
        let mut c = vec![0i64; n_delta];
        for &o in r {
            c[o] += 1;
        }
        c
    };
    // Unpaired: pool each pair of rows and deal the pool out again at random.
    let unpaired = |a: &[&Vec<usize>], b: &[&Vec<usize>], seed: u64| {
        let observed: f64 = a
            .iter()
            .zip(b)
            .map(|(ra, rb)| chi2(&counts(ra), &counts(rb)))
            .sum();
        let mut u = Uniform(seed);
        let perms = 20_000;
        let mut at_least = 0;
        for _ in 0..perms {
            let mut x = 0.0;
            for (ra, rb) in a.iter().zip(b) {
                let mut pool: Vec<usize> = ra.iter().chain(rb.iter()).copied().collect();
                for k in (1..pool.len()).rev() {
                    let j = (u.next() * (k + 1) as f64) as usize;
                    pool.swap(k, j.min(k));
                }
                let (pa, pb) = pool.split_at(ra.len());
                x += chi2(&counts(pa), &counts(pb));
            }
            if x >= observed - 1e-12 {
                at_least += 1;
            }
        }
        ((at_least + 1) as f64 / (perms + 1) as f64, observed)
    };
    // Paired: swap the two answers within each pseudo-experiment.
    let paired = |a: &[Vec<usize>], b: &[Vec<usize>], seed: u64| {
        let stat = |swap: &mut dyn FnMut() -> bool| -> f64 {
            a.iter()
                .zip(b)
                .map(|(ra, rb)| {
                    let (mut ca, mut cb) = (vec![0i64; n_delta], vec![0i64; n_delta]);
                    for (&oa, &ob) in ra.iter().zip(rb) {
                        let (oa, ob) = if swap() { (ob, oa) } else { (oa, ob) };
                        ca[oa] += 1;
                        cb[ob] += 1;
                    }
                    chi2(&ca, &cb)
                })
                .sum()
        };
        let observed = stat(&mut || false);
        let mut u = Uniform(seed);
        let perms = 20_000;
        let at_least = (0..perms)
            .filter(|_| stat(&mut || u.next() < 0.5) >= observed - 1e-12)
            .count();
        ((at_least + 1) as f64 / (perms + 1) as f64, observed)
    };
    fn rows(v: &[Vec<usize>], range: std::ops::Range<usize>) -> Vec<&Vec<usize>> {
        v[range].iter().collect()
    }
    let (p, x) = unpaired(&rows(&keep, 0..n_delta), &rows(&refit, 0..n_delta), 42);
    let (p_control, x_control) =
        unpaired(&rows(&keep, 2..n_delta), &rows(&refit, 0..n_delta - 2), 43);
    let (p_paired, x_paired) = paired(&keep, &refit, 44);
    let agree: usize = keep
        .iter()
        .zip(&refit)
        .map(|(a, b)| a.iter().zip(b).filter(|(x, y)| x == y).count())
        .sum();
    eprintln!(
        "keep vs refit, rows as samples: X = {x:.1}, p = {p:.4}; against the truth two steps \
         away: X = {x_control:.1}, p = {p_control:.5}; pair by pair: {agree} of {} agree, \
         X = {x_paired:.1}, p = {p_paired:.5}",
        n_delta * cap
    );
    assert!(
        p > 0.01,
        "keep-basis and refit confusion matrices differ: p = {p}"
    );
    assert!(
        p_control <= 0.01,
        "the control was not rejected: p = {p_control}"
    );
}

/// (a) 30 fresh synthetic experiments at δ = 0.06 (germs 0 … 29 of the experiment
/// stream of seed 7000), each identified by the whole analysis against the shared
/// simulations, give a δ_opt distribution that agrees with the calibration row of
/// 0.06 (goodness of fit, Monte Carlo p-value, false alarm 1 %). Control: the same
/// observations are rejected against the row of δ = 0.02.
#[test]
fn fresh_experiments_follow_their_calibration_row() {
    let s = sims();
    let fresh = fresh_experiments(&s.job, 0.06, 7000, 0..30);
    // The job's own analysis, calibration included, with its first fresh experiment.
    let mut job = s.job.clone();
    // The fresh spectra enter as given spectra: the experiment stream was used above.
    let run = |job: &PreparedJob, e: &[Vec<f64>]| {
        let mut j = job.clone();
        j.experiments = e
            .iter()
            .map(|w| Experiment::Spectrum { values: w.clone() })
            .collect();
        let deterministic = (&s.deterministic.0, &s.deterministic.1);
        analyze(
            &j,
            &s.samples,
            deterministic,
            &BTreeMap::new(),
            NumericsRecord::this_process(),
        )
        .expect("analysis")
    };
    let calibrated = run(&job, &fresh[..1]);
    let rows = calibrated.calibration.expect("calibrated by default");
    let row_06 = &rows[5];
    assert_eq!(row_06.delta, 0.06);
    assert_eq!(row_06.n, N);
    job.spec.analysis.calibration = None;
    let mut observed = vec![0usize; s.grid.len()];
    for w in &fresh {
        let r = run(&job, std::slice::from_ref(w));
        let k = s
            .grid
            .iter()
            .position(|&d| d == r.delta_opt)
            .expect("on the grid");
        observed[k] += 1;
    }
    let p = fit_p_value(&observed, &row_06.counts, 1);
    let p_wrong = fit_p_value(&observed, &rows[1].counts, 2);
    eprintln!(
        "fresh at 0.06: {observed:?}; row 0.06 {:?} (p = {p:.4}); row 0.02 {:?} (p = {p_wrong:.5})",
        row_06.counts, rows[1].counts
    );
    assert!(
        p > 0.01,
        "fresh experiments disagree with the calibration row: p = {p}"
    );
    assert!(
        p_wrong <= 0.01,
        "the wrong row was not rejected: p = {p_wrong}"
    );
}

/// (b) The coverage the calibration reports is the coverage of fresh experiments: 20
/// fresh experiments at each grid δ (200 in all, seeds 8000 + d), each with its
/// confidence set at level 0.9; the number whose set holds their true δ is tested
/// against the reported coverage by a two-sided exact binomial test, and against the
/// level — a confidence set promises at least its level — by a one-sided one (each at a
/// false alarm of 1 %). The reported coverage exceeds the level by the granularity of the
/// counts (a region holds at least 90 % of its row). Control: the sets of a calibration
/// at level 0.5 are rejected by both.
#[test]
fn fresh_experiments_are_covered_as_often_as_the_calibration_says() {
    let s = sims();
    let dens = seed_densities(s);
    let optima = calibrate(s, &dens, 1, usize::MAX, Method::KeepBasis);
    let (_, claimed) = summarize(&s.grid, &optima, 0, 0.9, 1, Method::KeepBasis);
    let per_delta = 20;
    let (mut covered, mut covered_half, mut total) = (0, 0, 0);
    for (d, &delta) in s.grid.iter().enumerate() {
        for w in fresh_experiments(&s.job, delta, 8000 + d as u64, 0..per_delta) {
            let analyses: Vec<_> = dens
                .iter()
                .map(|x| x.analysis(std::slice::from_ref(&w)).unwrap())
                .collect();
            let observed = optimum(&analyses).unwrap().index;
            let (_, set) = summarize(&s.grid, &optima, observed, 0.9, 1, Method::KeepBasis);
            let (_, half) = summarize(&s.grid, &optima, observed, 0.5, 1, Method::KeepBasis);
            covered += usize::from(set.deltas.contains(&delta));
            covered_half += usize::from(half.deltas.contains(&delta));
            total += 1;
        }
    }
    let p = binomial_p_value(covered, total, claimed.coverage);
    let p_control = binomial_p_value(covered_half, total, claimed.coverage);
    let p_level = binomial_lower_tail(covered, total, 0.9);
    let p_level_control = binomial_lower_tail(covered_half, total, 0.9);
    eprintln!(
        "claimed coverage {:.3}; fresh: {covered}/{total} (p = {p:.4}; not below 0.9: \
         p = {p_level:.4}); level-0.5 sets: {covered_half}/{total} (p = {p_control:.2e}; \
         {p_level_control:.2e})",
        claimed.coverage
    );
    assert!(
        p > 0.01,
        "coverage {covered}/{total} against the claimed {}: p = {p}",
        claimed.coverage
    );
    assert!(
        p_level > 0.01,
        "coverage {covered}/{total} below the level 0.9: p = {p_level}"
    );
    assert!(
        p_control <= 0.01 && p_level_control <= 0.01,
        "the control was not rejected: p = {p_control}, {p_level_control}"
    );
}

/// (c) Ten experiments narrow the confidence set: for 8 experiment seeds (9001 … 9008)
/// at δ_exp = 0.06, the set of 10 experiments (germs 0 … 9, calibrated with groups of
/// 10 germs) against the set of one (germ 0, groups of 1), on the same simulations: the
/// median number of grid δ in the set is at least 2× smaller with 10. Control: one
/// experiment calibrated on as few pseudo-experiments as the ten (every 10th germ, 20
/// per δ) is not 2× narrower — the narrowing is information, not coarser counts.
#[test]
fn ten_experiments_give_a_confidence_set_twice_narrower() {
    let s = sims();
    let dens = seed_densities(s);
    let one = calibrate(s, &dens, 1, usize::MAX, Method::KeepBasis);
    let ten = calibrate(s, &dens, 10, usize::MAX, Method::KeepBasis);
    // The control's calibration: one germ left out, germs 0, 10, 20, … only.
    let spectra = s.spectra();
    let sparse: Vec<Vec<usize>> = spectra
        .iter()
        .map(|sp| {
            (0..N / 10)
                .map(|g| {
                    let j = 10 * g;
                    let l: Vec<f64> = dens
                        .iter()
                        .map(|d| {
                            let mut c = vec![0.0; d.n_components()];
                            d.coords_into(&sp[j], &mut c).unwrap();
                            d.log10_without(&c, &[j])
                        })
                        .collect();
                    argmax(&l)
                })
                .collect()
        })
        .collect();
    let size = |optima: &[Vec<usize>], e: &[Vec<f64>], m: usize| {
        let analyses: Vec<_> = dens.iter().map(|x| x.analysis(e).unwrap()).collect();
        let observed = optimum(&analyses).unwrap().index;
        summarize(&s.grid, optima, observed, 0.9, m, Method::KeepBasis)
            .1
            .deltas
            .len()
    };
    let (mut sizes_1, mut sizes_10, mut sizes_sparse) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 9001..9009 {
        let e = fresh_experiments(&s.job, 0.06, seed, 0..10);
        sizes_1.push(size(&one, &e[..1], 1));
        sizes_10.push(size(&ten, &e, 10));
        sizes_sparse.push(size(&sparse, &e[..1], 1));
    }
    let median = |v: &mut Vec<usize>| {
        v.sort_unstable();
        0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2]) as f64
    };
    let (m1, m10, ms) = (
        median(&mut sizes_1),
        median(&mut sizes_10),
        median(&mut sizes_sparse),
    );
    eprintln!(
        "set sizes: one {sizes_1:?} (median {m1}), ten {sizes_10:?} (median {m10}), \
         one on 20 pseudo-experiments per delta {sizes_sparse:?} (median {ms})"
    );
    assert!(
        m1 >= 2.0 * m10,
        "median set size {m1} with one experiment, {m10} with ten"
    );
    assert!(m1 < 2.0 * ms, "the control narrowed too: {m1} vs {ms}");
}

/// A fresh record: its spectrum, its G_b and the moments of its channels.
type FreshRecord = (
    Vec<f64>,
    shared::random::GMatrix,
    Option<shared::stats::channels::Channels>,
);

/// Fresh records for the coverage tests: 100 per grid δ from the experiment stream of
/// seed 8100 + the grid index (germs 0 … 99), which no realization of the shared
/// simulations uses; made once per build, with their G_b.
fn fresh_pool() -> &'static Vec<Vec<FreshRecord>> {
    static POOL: OnceLock<Vec<Vec<FreshRecord>>> = OnceLock::new();
    POOL.get_or_init(|| {
        let s = sims();
        drillid_tests::made_once(
            Path::new(env!("CARGO_TARGET_TMPDIR")),
            "calibration-fresh-pool",
            || {
                let mut j = s.job.clone();
                j.experiments = s
                    .grid
                    .iter()
                    .enumerate()
                    .flat_map(|(d, &delta)| {
                        (0..FRESH).map(move |germ| Experiment::Synthetic {
                            delta: Some(Dispersion::new(delta).expect("valid")),
                            seed: 8100 + d as u64,
                            germ,
                        })
                    })
                    .collect();
                let tasks: Vec<Task> = (0..j.experiments.len())
                    .map(|index| Task::Experiment { index })
                    .collect();
                let outs: Vec<FreshRecord> = run_tasks(&j, &tasks, 2)
                    .into_iter()
                    .map(|r| {
                        let o = r.expect("simulates").0;
                        (o.spectrum, o.g, o.channels)
                    })
                    .collect();
                outs.chunks(FRESH as usize).map(<[_]>::to_vec).collect()
            },
        )
    })
}

/// Fresh records per grid δ in [`fresh_pool`].
const FRESH: u64 = 100;

/// What the fresh experiments of m records gave against a job's calibration.
struct Fresh {
    /// Experiments in all, and how many of them had their truth in the set at 0.9, at
    /// 0.5 (the control), and inside the δ̂ belt at 0.9.
    total: usize,
    covered: usize,
    covered_half: usize,
    covered_belt: usize,
    claimed: f64,
    /// Errors of the grid δ_opt and of δ̂ (answer − truth), experiment by experiment.
    err_grid: Vec<f64>,
    err_hat: Vec<f64>,
    mean_set: f64,
}

/// The shared simulations analysed by `likelihood` with the default calibration
/// (cross-fit, random groups, central regions, level 0.9) for m records, then judged on
/// the fresh pool cut into groups of m records of each grid δ.
fn judge_fresh(likelihood: Likelihood, m: usize) -> Fresh {
    judge_fresh_with(likelihood, Method::CrossFit, m, &[])
}

/// As [`judge_fresh`], with the calibration `method`, and records that carry `channels`
/// besides ω_bit (their features after the spectrum, as the analysis reads them).
fn judge_fresh_with(
    likelihood: Likelihood,
    method: Method,
    m: usize,
    channels: &[Channel],
) -> Fresh {
    use shared::identification::{calibrate, choose_likelihood, likelihood_settings};
    use shared::stats::calibration::{Observed, central_acceptance};
    use shared::stats::grid::GridModel;
    use shared::stats::likelihood::refine;
    let s = sims();
    let pool = fresh_pool();
    let mut job = s.job.clone();
    job.spec.analysis.likelihood = likelihood;
    if let Some(c) = job.spec.analysis.calibration.as_mut() {
        c.method = method;
    }
    job.experiments = vec![Experiment::Spectrum { values: Vec::new() }; m];
    job.channels = channels.to_vec();
    let record = |spectrum: &[f64], c: Option<shared::stats::channels::Channels>| {
        let mut r = spectrum.to_vec();
        if !channels.is_empty() {
            c.expect("channels stored").features_into(channels, &mut r);
        }
        r
    };
    let spectra: Vec<Vec<Vec<f64>>> = s
        .samples
        .iter()
        .map(|v| v.iter().map(|o| record(&o.spectrum, o.channels)).collect())
        .collect();
    let gs: Vec<Vec<shared::random::GMatrix>> = s
        .samples
        .iter()
        .map(|v| v.iter().map(|o| o.g).collect())
        .collect();
    let germs: Vec<u64> = (0..N as u64).collect();
    let samples: Vec<DeltaSamples> = (0..s.grid.len())
        .map(|d| DeltaSamples {
            spectra: &spectra[d],
            germs: &germs,
            gs: &gs[d],
        })
        .collect();
    let choice = choose_likelihood(&job, &s.grid, &samples, m).expect("chooses");
    let mut settings = likelihood_settings(&job);
    if let Some(c) = &choice {
        settings.likelihood = c.chosen;
        eprintln!("auto, m = {m}: {c:?}");
    }
    let model = GridModel::fit(&s.grid, &samples, &settings).expect("fits");
    let observed = Observed {
        index: 0,
        delta_hat: Some(s.grid[0]),
    };
    let (rows, set) = calibrate(
        &job,
        &s.grid,
        &samples,
        &model,
        m,
        observed,
        choice.as_ref(),
    )
    .expect("calibrates");
    let (rows, set) = (rows.expect("rows"), set.expect("set"));
    let mut f = Fresh {
        total: 0,
        covered: 0,
        covered_half: 0,
        covered_belt: 0,
        claimed: set.coverage,
        err_grid: Vec::new(),
        err_hat: Vec::new(),
        mean_set: 0.0,
    };
    let half: Vec<Vec<usize>> = rows
        .iter()
        .map(|r| central_acceptance(&r.counts, 0.5))
        .collect();
    let mut sizes = 0usize;
    for (d, &delta) in s.grid.iter().enumerate() {
        for group in pool[d].chunks_exact(m) {
            let e: Vec<Vec<f64>> = group.iter().map(|(w, _, c)| record(w, *c)).collect();
            let analyses = model.analyses(&e).expect("analyses");
            let opt = optimum(&analyses).expect("optimum").index;
            let l: Vec<f64> = analyses.iter().map(|a| a.log_likelihood).collect();
            let hat = refine(&s.grid, &l);
            f.total += 1;
            f.covered += usize::from(rows[d].acceptance.contains(&s.grid[opt]));
            f.covered_half += usize::from(half[d].contains(&opt));
            if let Some(belt) = rows[d].delta_hat {
                f.covered_belt += usize::from(belt.lo <= hat && hat <= belt.hi);
            }
            f.err_grid.push(s.grid[opt] - delta);
            f.err_hat.push(hat - delta);
            sizes += rows
                .iter()
                .filter(|r| r.acceptance.contains(&s.grid[opt]))
                .count();
        }
    }
    f.mean_set = sizes as f64 / f.total as f64;
    f
}

/// (d) The confidence set keeps its promise for experiments of one, three and ten
/// records, for the seed's likelihood and the learned summary, and of one and ten for
/// the learned summary with the channels ROP, TOB and WOB and for `auto`: fresh
/// experiments (groups of m of the fresh pool, 100 records per grid δ: 1 000, 330 and
/// 100 experiments) are covered at least at the level 0.9 by the grid set and by the δ̂
/// belt (one-sided exact binomial, false alarm 1 % each). Control: the central sets at
/// level 0.5 of the same calibration are rejected by the same test. The calibration is
/// the default one (cross-fit); keep-basis, the earlier default, is shown to fail at ten
/// records in [`keeping_the_basis_under_covers_ten_records`].
#[test]
fn fresh_experiments_of_one_three_and_ten_records_are_covered_at_the_level() {
    let mut failures = Vec::new();
    let cases: [(Likelihood, &[Channel], &[usize]); 4] = [
        (Likelihood::Seed, &[], &[1, 3, 10]),
        (Likelihood::LearnedSummary, &[], &[1, 3, 10]),
        (Likelihood::LearnedSummary, &Channel::ALL, &[1, 10]),
        (Likelihood::Auto, &[], &[1, 10]),
    ];
    for (likelihood, channels, ms) in cases {
        for &m in ms {
            let f = judge_fresh_with(likelihood, Method::CrossFit, m, channels);
            let likelihood = format!("{likelihood:?} {channels:?}");
            let p = binomial_lower_tail(f.covered, f.total, 0.9);
            let p_belt = binomial_lower_tail(f.covered_belt, f.total, 0.9);
            let p_control = binomial_lower_tail(f.covered_half, f.total, 0.9);
            eprintln!(
                "{likelihood:?}, m = {m}: claimed {:.3}; fresh {}/{} (p = {p:.3}), belt {}/{} \
                 (p = {p_belt:.3}); level-0.5 sets {}/{} (p = {p_control:.1e}); mean set {:.1}",
                f.claimed,
                f.covered,
                f.total,
                f.covered_belt,
                f.total,
                f.covered_half,
                f.total,
                f.mean_set
            );
            if p <= 0.01 || p_belt <= 0.01 {
                failures.push(format!(
                    "{likelihood:?} m = {m}: p = {p}, belt p = {p_belt}"
                ));
            }
            if p_control > 0.01 {
                failures.push(format!("{likelihood:?} m = {m}: control not rejected"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}

/// (e) The continuous δ̂ is at least as accurate as the grid δ_opt on fresh
/// experiments, for one and ten records: the mean of the paired differences of squared
/// errors (δ̂ − δ)² − (δ_opt − δ)² is not above 0 (one-sided z-test on the paired
/// differences, false alarm 1 %). Control: a δ̂ blurred by ±0.02 (alternating, a
/// deterministic noise) is rejected. (A shift would not do: δ̂ of one record is biased
/// low, and moving it up makes it better.)
#[test]
fn the_continuous_delta_hat_is_at_least_as_accurate_as_the_grid_optimum() {
    for m in [1, 10] {
        let f = judge_fresh(Likelihood::LearnedSummary, m);
        let paired = |blur: f64| -> (f64, f64) {
            let d: Vec<f64> = f
                .err_hat
                .iter()
                .zip(&f.err_grid)
                .enumerate()
                .map(|(j, (h, g))| {
                    let noise = if j % 2 == 0 { blur } else { -blur };
                    (h + noise).powi(2) - g * g
                })
                .collect();
            let n = d.len() as f64;
            let mean = d.iter().sum::<f64>() / n;
            let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            (mean, mean / (sd / n.sqrt()))
        };
        let (mean, z) = paired(0.0);
        let (mean_c, z_c) = paired(0.02);
        let rmse = |v: &[f64]| (v.iter().map(|e| e * e).sum::<f64>() / v.len() as f64).sqrt();
        eprintln!(
            "m = {m}: RMSE delta_hat {:.4}, grid delta_opt {:.4} (paired mean {mean:.2e}, z = {z:.2}); \
             control ±0.02: mean {mean_c:.2e}, z = {z_c:.2}",
            rmse(&f.err_hat),
            rmse(&f.err_grid)
        );
        assert!(
            z < 2.326,
            "delta_hat less accurate than the grid optimum: z = {z}"
        );
        assert!(z_c >= 2.326, "the control was not rejected: z = {z_c}");
    }
}

/// (f) The finding behind the default: keeping each δ's basis, fitted with the germs a
/// pseudo-experiment leaves out, makes the pseudo-experiment look in-sample at its own δ,
/// and with ten records its sets cover fresh experiments clearly less than the level
/// (one-sided exact binomial, p ≤ 1 %), where the cross-fit's do not (the test above).
#[test]
fn keeping_the_basis_under_covers_ten_records() {
    let f = judge_fresh_with(Likelihood::Seed, Method::KeepBasis, 10, &[]);
    let p = binomial_lower_tail(f.covered, f.total, 0.9);
    eprintln!(
        "keep-basis, 10 records: claimed {:.3}, fresh {}/{} (p = {p:.2e})",
        f.claimed, f.covered, f.total
    );
    assert!(p <= 0.01, "keep-basis covered {}/{}", f.covered, f.total);
}

/// The shared simulations fitted and calibrated as a job of `m` records with the default
/// calibration (cross-fit, random groups, central regions, level 0.9), grid δ_i on its
/// first `n[i]` realizations: the model, and each row's counts and acceptance region.
fn calibrated_on(
    n: &[usize],
    m: usize,
) -> (
    shared::stats::grid::GridModel,
    Vec<shared::stats::calibration::CalibrationRow>,
) {
    use shared::identification::{calibrate, likelihood_settings};
    use shared::stats::calibration::Observed;
    let s = sims();
    let mut job = s.job.clone();
    job.spec.analysis.likelihood = Likelihood::Seed;
    job.experiments = vec![Experiment::Spectrum { values: Vec::new() }; m];
    let spectra = s.spectra();
    let germs = first_germs(n);
    let samples = first_samples(&spectra, &germs);
    let model = shared::stats::grid::GridModel::fit(&s.grid, &samples, &likelihood_settings(&job))
        .expect("fits");
    let observed = Observed {
        index: 0,
        delta_hat: None,
    };
    let (rows, _) =
        calibrate(&job, &s.grid, &samples, &model, m, observed, None).expect("calibrates");
    (model, rows.expect("rows"))
}

/// (e) Racing (docs/api.md, "Racing") keeps the coverage, for one record and for three.
/// The fresh pool's records (seeds 8100 + d, germs no simulation used), 60 experiments of
/// one record and 20 of three at each grid δ, are each identified twice on the shared
/// simulations with the default calibration (cross-fit, random groups), as a job does:
/// without racing (every δ on its 200 realizations), and with it — every δ first on its
/// 50, that analysis' set at level 0.9 and its calibration rows decide the raced δ
/// (`RacingSpec::decide`, guard 1), which keep their 50 while the others have their 200,
/// fitted and calibrated again. For each m the coverage with racing is tested against the
/// coverage without it by an exact McNemar test on the experiments where the two
/// disagree, and against the level by a one-sided exact binomial test; each at a false
/// alarm of 1 % (the four: ≤ 4 %). Control: racing's sets at level 0.5 are rejected by
/// the same tests. The realizations saved are reported.
#[test]
fn racing_keeps_the_coverage_of_fresh_experiments() {
    use shared::stats::calibration::central_acceptance;
    let s = sims();
    let pool = fresh_pool();
    let n_delta = s.grid.len();
    let first = 50;
    let racing = shared::job::RacingSpec {
        guard: 1,
        raced: None,
    };
    let count = |v: &[bool]| v.iter().filter(|&&c| c).count();
    // McNemar, exact: of the experiments where the two disagree, as many either way.
    let mcnemar = |a: &[bool], b: &[bool]| {
        let only_a = a.iter().zip(b).filter(|(x, y)| **x && !**y).count();
        let only_b = a.iter().zip(b).filter(|(x, y)| !**x && **y).count();
        binomial_p_value(only_a, only_a + only_b, 0.5)
    };
    let mut failures = Vec::new();
    for (m, per_delta) in [(1usize, 60usize), (3, 20)] {
        let (model_full, rows_full) = calibrated_on(&vec![N; n_delta], m);
        let (model_phase, rows_phase) = calibrated_on(&vec![first; n_delta], m);
        let counts: Vec<Vec<usize>> = rows_phase.iter().map(|r| r.counts.clone()).collect();
        let observe = |model: &shared::stats::grid::GridModel, e: &[Vec<f64>]| {
            optimum(&model.analyses(e).expect("analyses"))
                .expect("optimum")
                .index
        };
        let set_of = |rows: &[shared::stats::calibration::CalibrationRow], o: usize| -> Vec<f64> {
            rows.iter()
                .zip(&s.grid)
                .filter(|(r, _)| r.acceptance.contains(&s.grid[o]))
                .map(|(_, &d)| d)
                .collect()
        };
        // The model and rows after each racing decision seen, by the δ raced.
        let mut after: BTreeMap<Vec<usize>, _> = BTreeMap::new();
        let (mut plain, mut raced, mut raced_half) = (Vec::new(), Vec::new(), Vec::new());
        let (mut saved, mut total) = (0usize, 0usize);
        for (d, records) in pool.iter().enumerate() {
            for group in records.chunks_exact(m).take(per_delta) {
                let e: Vec<Vec<f64>> = group.iter().map(|r| r.0.clone()).collect();
                let o = observe(&model_full, &e);
                plain.push(rows_full[d].acceptance.contains(&s.grid[o]));
                // The racing decision, after every δ's first 50.
                let o1 = observe(&model_phase, &e);
                let out = racing.decide(&s.grid, &set_of(&rows_phase, o1), &counts, o1);
                let n: Vec<usize> = s
                    .grid
                    .iter()
                    .map(|g| if out.contains(g) { first } else { N })
                    .collect();
                saved += (N - first) * out.len();
                total += N * n_delta;
                let (model, rows) = after
                    .entry(n.clone())
                    .or_insert_with(|| calibrated_on(&n, m));
                let o = observe(model, &e);
                raced.push(rows[d].acceptance.contains(&s.grid[o]));
                raced_half.push(central_acceptance(&rows[d].counts, 0.5).contains(&o));
            }
        }
        let k = plain.len();
        let p_level = binomial_lower_tail(count(&raced), k, 0.9);
        let p_pair = mcnemar(&raced, &plain);
        let p_level_control = binomial_lower_tail(count(&raced_half), k, 0.9);
        let p_pair_control = mcnemar(&raced_half, &plain);
        eprintln!(
            "racing, {m} record(s): covered {}/{k} with racing (not below 0.9: p = {p_level:.4}), \
             {}/{k} without (McNemar p = {p_pair:.4}); level-0.5 racing sets {}/{k} (p = \
             {p_level_control:.2e}, McNemar {p_pair_control:.2e}); realizations saved {saved} of \
             {total} ({:.1} %), {} distinct raced sets",
            count(&raced),
            count(&plain),
            count(&raced_half),
            100.0 * saved as f64 / total as f64,
            after.len()
        );
        if saved == 0 {
            failures.push(format!("{m} record(s): racing raced nothing"));
        }
        if p_pair <= 0.01 {
            failures.push(format!(
                "{m} record(s): racing changes the coverage: {} against {} of {k}, p = {p_pair}",
                count(&raced),
                count(&plain)
            ));
        }
        if p_level <= 0.01 {
            failures.push(format!(
                "{m} record(s): coverage with racing {}/{k} below the level 0.9: p = {p_level}",
                count(&raced)
            ));
        }
        if p_pair_control > 0.01 || p_level_control > 0.01 {
            failures.push(format!(
                "{m} record(s): a control was not rejected: McNemar p = {p_pair_control}, \
                 level p = {p_level_control}"
            ));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
