//! How sure δ_opt is: the sampling distribution of δ_opt at every grid δ, from
//! pseudo-experiments made of the job's own realizations, and the Neyman confidence set
//! it gives for the observed δ_opt.
//!
//! **Leave germs out.** With common random numbers, realization j of every δ is drawn
//! from germ j (the same G_b germs scaled by each δ). A pseudo-experiment is the spectrum
//! of realization j at a grid δ_i; it is identified by the job's own likelihood against
//! the samples of every δ *with germ j removed from all of them* — left in at a δ_k near
//! δ_i, realization j of δ_k would be a near-copy of the pseudo-experiment inside the
//! samples it is compared with. A job with m experiments is calibrated with groups of m
//! germs left out together (m consecutive germs of δ_i's sample, in index order), whose
//! log-likelihoods add, so that its pseudo-experiments carry as much information as the
//! real ones. Over the groups this gives, for each δ_i, counts of δ_opt over the grid (a
//! row of the confusion matrix), their mean, sd and the fraction on the grid's edge.
//!
//! **Two ways to leave out.** [`Method::Refit`] rebuilds every density without the group
//! (exact, a PCA per group and δ). [`Method::KeepBasis`] keeps each δ's basis and drops
//! the group's own kernels from the KDEs (the bandwidth of n kernels kept): one PCA per δ,
//! a few seconds for 10 δ × 300. The integration tests compare the two confusion matrices
//! on the same simulations (a permutation test of homogeneity per row); the analysis uses
//! KeepBasis.
//!
//! **Neyman set.** At level 1 − α, the acceptance region A_i of δ_i is the smallest set of
//! grid values that holds at least 1 − α of row i (largest counts first, ties by nearness
//! to δ_i, then the smaller δ); the confidence set of an observed δ_opt is
//! {δ_i : δ_opt ∈ A_i}. Its coverage over the pseudo-experiments themselves is reported
//! beside it: at least the level by construction for each row with pseudo-experiments, and
//! above it by the granularity of the counts.

use serde::{Deserialize, Serialize};

use super::density::GridLikelihood;
use super::density::{DeltaDensity, Likelihood, densities};
use super::error::AnalysisError;
pub use super::likelihood::{LikelihoodSettings, argmax};
use crate::random::GMatrix;

/// How a group of germs is left out of the densities.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "CalibrationMethod")]
pub enum Method {
    /// Keep each δ's basis, drop the group's kernels. The basis was fitted *with* the
    /// left-out germs, so a pseudo-experiment looks in-sample at its own δ: its
    /// calibration is over-confident (docs/method.md §6.1).
    KeepBasis,
    /// Rebuild each δ's density without the group (a PCA per group and δ).
    Refit,
    /// Split the germs into folds; every density (basis, KDE, regression) is fitted
    /// without one fold, and the pseudo-experiments are drawn from that fold alone:
    /// no germ of a pseudo-experiment ever entered the densities it is judged by.
    #[default]
    CrossFit,
}

/// How the acceptance region of a grid δ is chosen from its row of the confusion matrix.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "CalibrationOrdering")]
pub enum Ordering {
    /// The central interval of the row: the α/2 tails of δ_opt cut off on each side. A
    /// belt whose quantiles increase with δ gives confidence sets that are intervals.
    #[default]
    Central,
    /// The largest counts first (ties by nearness to the row's δ): the smallest region,
    /// which may leave holes.
    HighestCounts,
}

/// How the m germs of a pseudo-experiment are chosen among the germs left out.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
#[schemars(rename = "CalibrationGroups")]
pub enum Groups {
    /// Random m-subsets (a ChaCha8 stream of the job's sampling seed): many more
    /// pseudo-experiments than n_s/m when m > 1.
    #[default]
    Random,
    /// Consecutive runs of m germs, in index order: n_s/m pseudo-experiments per δ.
    Consecutive,
}

/// One row of the confusion matrix: where δ_opt falls when the truth is `delta`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRow {
    /// δ_i, the grid δ taken as the truth.
    pub delta: f64,
    /// Pseudo-experiments (groups of germs) at this δ.
    pub n: usize,
    /// How many of them gave each grid δ as δ_opt (one count per grid δ).
    pub counts: Vec<usize>,
    /// Mean of their δ_opt.
    pub mean: f64,
    /// Standard deviation (1/(n − 1)) of their δ_opt; NaN-free: 0 when n < 2.
    pub sd: f64,
    /// Fraction of them whose δ_opt is the first or last grid δ.
    pub edge_fraction: f64,
    /// The acceptance region A_i at the job's level (grid δ, increasing).
    pub acceptance: Vec<f64>,
    /// Distinct germs behind the row's pseudo-experiments (0 when read from a result
    /// written before the field).
    #[serde(default)]
    pub germs: usize,
    /// The continuous δ̂ of the same pseudo-experiments (absent before the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_hat: Option<ContinuousRow>,
}

/// Where the continuous δ̂ falls when the truth is a row's δ.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContinuousRow {
    /// Mean of the δ̂.
    pub mean: f64,
    /// Standard deviation (1/(n − 1)); 0 when n < 2.
    pub sd: f64,
    /// Root mean square error about the row's δ.
    pub rmse: f64,
    /// The central belt at the level: at most ⌊n α/2⌋ pseudo-experiments below `lo`,
    /// as many above `hi`.
    pub lo: f64,
    /// The upper end of the belt (see `lo`).
    pub hi: f64,
}

/// The Neyman confidence set of the observed δ_opt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceSet {
    /// The level 1 − α of the set.
    pub level: f64,
    /// {δ_i : observed δ_opt ∈ A_i}, increasing.
    pub deltas: Vec<f64>,
    /// [min, max] of `deltas` (None when the set is empty).
    pub interval: Option<[f64; 2]>,
    /// Fraction of the pseudo-experiments whose own set contains their true δ.
    pub coverage: f64,
    /// Pseudo-experiments behind the calibration, in all.
    pub pseudo_experiments: usize,
    /// Germs left out together per pseudo-experiment (the job's number of experiments).
    pub group_size: usize,
    /// How the germs were left out.
    pub method: Method,
    /// How the acceptance regions were chosen (`highest_counts` when read from a result
    /// written before the field).
    #[serde(default = "Ordering::before_the_field")]
    pub ordering: Ordering,
    /// Folds of the cross-fit (None for the other methods).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub folds: Option<usize>,
    /// Whether `deltas` are consecutive grid values; when not, `note` says which are
    /// missing and why the set has holes.
    #[serde(default = "yes")]
    pub contiguous: bool,
    /// Which values inside the set's range are left out, and why (None when contiguous).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The set of δ whose interpolated belt holds the observed continuous δ̂, as its
    /// [min, max] (absent when the calibration has no continuous δ̂, or the set is empty).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_hat_interval: Option<[f64; 2]>,
    /// Fraction of the pseudo-experiments whose continuous δ̂ lies inside their own row's
    /// belt [lo, hi] (at least the level by construction).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta_hat_coverage: Option<f64>,
}

fn yes() -> bool {
    true
}

impl Ordering {
    fn before_the_field() -> Ordering {
        Ordering::HighestCounts
    }
}

/// What the calibration needs of one δ: its samples in index order, their germs and
/// their G_b (which the learned-summary likelihood is trained on).
pub struct DeltaSamples<'a> {
    /// The δ's records (spectra, with channel features for the learned summary), in
    /// index order.
    pub spectra: &'a [Vec<f64>],
    /// Realization indices of `spectra`, strictly increasing.
    pub germs: &'a [u64],
    /// G_b of each sample (empty when the likelihood does not need them).
    pub gs: &'a [GMatrix],
}

/// The groups of germs of δ_i used as pseudo-experiments: consecutive runs of `m` of its
/// sample, at most `cap` of them.
fn groups(germs: &[u64], m: usize, cap: usize) -> Vec<std::ops::Range<usize>> {
    (0..germs.len() / m)
        .take(cap)
        .map(|g| g * m..(g + 1) * m)
        .collect()
}

/// Positions in `germs` (sorted) of the germs `left_out`, sorted.
fn positions(germs: &[u64], left_out: &[u64]) -> Vec<usize> {
    let mut p: Vec<usize> = left_out
        .iter()
        .filter_map(|g| germs.binary_search(g).ok())
        .collect();
    p.sort_unstable();
    p
}

/// δ_opt (grid index) of every pseudo-experiment of every δ_i: `result[i]` lists them.
///
/// `dens` are the densities of the whole samples (used by KeepBasis; Refit rebuilds its
/// own with `settings`). `cap_per_delta` bounds the groups of each δ. On every core the
/// machine has ([`available_threads`]); see [`pseudo_optima_in_threads`].
pub fn pseudo_optima(
    deltas: &[f64],
    samples: &[DeltaSamples],
    dens: &[DeltaDensity],
    m: usize,
    cap_per_delta: usize,
    method: Method,
    settings: LikelihoodSettings,
) -> Result<Vec<Vec<usize>>, AnalysisError> {
    pseudo_optima_in_threads(
        deltas,
        samples,
        dens,
        m,
        cap_per_delta,
        method,
        settings,
        available_threads(),
    )
}

/// [`pseudo_optima`] on up to `threads` threads. Each pseudo-experiment (δ_i, group) is
/// one piece of work whose sums are made in the same order whoever runs it, and the
/// answers are gathered in (δ_i, group) order: the same bytes for any `threads`.
#[allow(clippy::too_many_arguments)]
pub fn pseudo_optima_in_threads(
    deltas: &[f64],
    samples: &[DeltaSamples],
    dens: &[DeltaDensity],
    m: usize,
    cap_per_delta: usize,
    method: Method,
    settings: LikelihoodSettings,
    threads: usize,
) -> Result<Vec<Vec<usize>>, AnalysisError> {
    let n_delta = deltas.len();
    if m == 0 {
        return Err(AnalysisError::InvalidParameter(
            "the calibration needs groups of at least one germ".into(),
        ));
    }
    // (i, group) of every pseudo-experiment, δ_i by δ_i: the order of the answers.
    let units: Vec<(usize, std::ops::Range<usize>)> = samples
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            groups(s.germs, m, cap_per_delta)
                .into_iter()
                .map(move |g| (i, g))
        })
        .collect();
    let answers = match method {
        Method::CrossFit => {
            return Err(AnalysisError::InvalidParameter(
                "the cross-fit calibration is `cross_fit`, not `pseudo_optima`".into(),
            ));
        }
        Method::KeepBasis => {
            // coords[k * n_delta + i]: the coordinates of δ_i's spectra in δ_k's
            // density, row-major.
            let coords: Vec<Vec<f64>> = in_threads(n_delta * n_delta, threads, &|u| {
                let (d, s) = (&dens[u / n_delta], &samples[u % n_delta]);
                let n = d.n_components();
                let mut c = vec![0.0; n * s.spectra.len()];
                for (j, w) in s.spectra.iter().enumerate() {
                    d.coords_into(w, &mut c[j * n..(j + 1) * n])?;
                }
                Ok(c)
            })?;
            in_threads(units.len(), threads, &|u| {
                let (i, g) = &units[u];
                let left_out = &samples[*i].germs[g.clone()];
                let l: Vec<f64> = dens
                    .iter()
                    .enumerate()
                    .map(|(k, d)| {
                        let n = d.n_components();
                        let excluded = positions(samples[k].germs, left_out);
                        let c = &coords[k * n_delta + i];
                        g.clone()
                            .map(|j| d.log10_without(&c[j * n..(j + 1) * n], &excluded))
                            .sum()
                    })
                    .collect();
                Ok(argmax(&l))
            })?
        }
        Method::Refit => in_threads(units.len(), threads, &|u| {
            let (i, g) = &units[u];
            let s = &samples[*i];
            let left_out = &s.germs[g.clone()];
            let kept: Vec<Vec<Vec<f64>>> = samples
                .iter()
                .map(|sk| {
                    sk.spectra
                        .iter()
                        .zip(sk.germs)
                        .filter(|(_, germ)| !left_out.contains(germ))
                        .map(|(w, _)| w.clone())
                        .collect()
                })
                .collect();
            let refs: Vec<&[Vec<f64>]> = kept.iter().map(Vec::as_slice).collect();
            let refit = densities(
                deltas,
                &refs,
                settings.likelihood,
                settings.eps,
                settings.n_red,
                settings.bandwidth,
            )?;
            let experiments = &s.spectra[g.clone()];
            let l: Vec<f64> = refit
                .iter()
                .map(|d| Ok(d.analysis(experiments)?.log_likelihood))
                .collect::<Result<_, AnalysisError>>()?;
            Ok(argmax(&l))
        })?,
    };
    let mut out = vec![Vec::new(); n_delta];
    for ((i, _), a) in units.iter().zip(answers) {
        out[*i].push(a);
    }
    Ok(out)
}

/// The acceptance region of row `i` (grid indices, increasing) at `level`.
pub fn acceptance(deltas: &[f64], i: usize, counts: &[usize], level: f64) -> Vec<usize> {
    let n: usize = counts.iter().sum();
    if n == 0 {
        // No pseudo-experiment: nothing is excluded.
        return (0..deltas.len()).collect();
    }
    let mut order: Vec<usize> = (0..deltas.len()).collect();
    order.sort_by(|&a, &b| {
        let (da, db) = ((deltas[a] - deltas[i]).abs(), (deltas[b] - deltas[i]).abs());
        // Distances equal but for rounding (0.06 − 0.04 vs 0.04 − 0.02) are a tie.
        let nearer = if (da - db).abs() <= 1e-9 * da.max(db) {
            std::cmp::Ordering::Equal
        } else {
            da.total_cmp(&db)
        };
        counts[b].cmp(&counts[a]).then(nearer).then(a.cmp(&b))
    });
    let need = level * n as f64;
    let mut held = 0usize;
    let mut region = Vec::new();
    for c in order {
        if held as f64 >= need {
            break;
        }
        held += counts[c];
        region.push(c);
    }
    region.sort_unstable();
    region
}

/// The rows of the confusion matrix and the confidence set of the observed optimum
/// (grid index `observed`), from the δ_opt of every pseudo-experiment, with the
/// regions of [`acceptance`] (largest counts first) and no continuous δ̂.
pub fn summarize(
    deltas: &[f64],
    optima: &[Vec<usize>],
    observed: usize,
    level: f64,
    group_size: usize,
    method: Method,
) -> (Vec<CalibrationRow>, ConfidenceSet) {
    summarize_pseudo(
        deltas,
        &on_the_grid(deltas, optima),
        &Observed {
            index: observed,
            delta_hat: None,
        },
        SetSettings {
            level,
            ordering: Ordering::HighestCounts,
        },
        Provenance {
            group_size,
            method,
            folds: None,
            germs: optima.iter().map(|r| r.len() * group_size).collect(),
        },
    )
}

/// The answers of methods that give a grid δ_opt only (keep-basis, refit): δ̂ is the
/// grid value itself.
pub fn on_the_grid(deltas: &[f64], optima: &[Vec<usize>]) -> Vec<Vec<Pseudo>> {
    optima
        .iter()
        .map(|r| {
            r.iter()
                .map(|&index| Pseudo {
                    index,
                    delta_hat: deltas[index],
                })
                .collect()
        })
        .collect()
}

/// One pseudo-experiment's answer: the grid δ_opt (its index) and the continuous δ̂
/// ([`super::likelihood::refine`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pseudo {
    /// The grid index of δ_opt.
    pub index: usize,
    /// The continuous δ̂.
    pub delta_hat: f64,
}

/// The observed experiments' answer, as [`Pseudo`]; `delta_hat` None: no continuous set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observed {
    /// The grid index of the observed δ_opt.
    pub index: usize,
    /// The observed continuous δ̂.
    pub delta_hat: Option<f64>,
}

/// The level of the set and the order of its acceptance regions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetSettings {
    /// The level 1 − α.
    pub level: f64,
    /// How the acceptance regions are chosen.
    pub ordering: Ordering,
}

/// What stands behind the rows, for the result to say.
#[derive(Clone, Debug, PartialEq)]
pub struct Provenance {
    /// m, the germs left out together per pseudo-experiment.
    pub group_size: usize,
    /// How they were left out.
    pub method: Method,
    /// Folds of the cross-fit (None for the other methods).
    pub folds: Option<usize>,
    /// Distinct germs behind each row.
    pub germs: Vec<usize>,
}

/// What `"likelihood": "auto"` chose (`crate::identification::choose_likelihood`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LikelihoodChoice {
    /// The likelihood of the analysis and of its calibration.
    pub chosen: Likelihood,
    /// Every candidate judged on the first `selection_folds` folds, in the order tried.
    pub candidates: Vec<Candidate>,
    /// Folds K of the cross-fit: the choice saw the germs of folds 0 … selection_folds − 1,
    /// the calibration's pseudo-experiments come from the others.
    pub folds: usize,
    /// ⌊K/2⌋, the folds whose germs the choice saw.
    pub selection_folds: usize,
}

/// One likelihood as `auto` judged it, on the selection half of the germs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    /// The likelihood judged.
    pub likelihood: Likelihood,
    /// The mean number of grid δ in a pseudo-experiment's confidence set.
    pub mean_set_size: f64,
    /// The coverage its calibration claimed on that half.
    pub coverage: f64,
    /// The pseudo-experiments of that half it was judged on.
    pub pseudo_experiments: usize,
}

/// The mean size of the confidence set a pseudo-experiment gets (the number of grid δ
/// whose acceptance region holds its δ_opt), over every pseudo-experiment of `pseudo`:
/// what `auto` minimizes.
pub fn mean_set_size(deltas: &[f64], rows: &[CalibrationRow], pseudo: &[Vec<Pseudo>]) -> f64 {
    let accepted: Vec<Vec<bool>> = rows
        .iter()
        .map(|r| deltas.iter().map(|d| r.acceptance.contains(d)).collect())
        .collect();
    let (mut sum, mut n) = (0usize, 0usize);
    for p in pseudo.iter().flatten() {
        sum += accepted.iter().filter(|a| a[p.index]).count();
        n += 1;
    }
    if n == 0 { 0.0 } else { sum as f64 / n as f64 }
}

/// The acceptance region of a row under `ordering` (grid indices, increasing).
pub fn region(
    deltas: &[f64],
    i: usize,
    counts: &[usize],
    level: f64,
    ordering: Ordering,
) -> Vec<usize> {
    match ordering {
        Ordering::HighestCounts => acceptance(deltas, i, counts, level),
        Ordering::Central => central_acceptance(counts, level),
    }
}

/// The central acceptance region of a row: the grid values left once at most
/// ⌊n (1 − level)/2⌋ pseudo-experiments are cut off from each end. It holds at least
/// the level of the row, and it is an interval of the grid.
pub fn central_acceptance(counts: &[usize], level: f64) -> Vec<usize> {
    let n: usize = counts.iter().sum();
    if n == 0 {
        return (0..counts.len()).collect();
    }
    let tail = tail_count(n, level);
    let (mut a, mut below) = (0, 0);
    while a + 1 < counts.len() && below + counts[a] <= tail {
        below += counts[a];
        a += 1;
    }
    let (mut b, mut above) = (counts.len() - 1, 0);
    while b > a && above + counts[b] <= tail {
        above += counts[b];
        b -= 1;
    }
    (a..=b).collect()
}

/// How many of n pseudo-experiments each tail of a central region may leave out.
fn tail_count(n: usize, level: f64) -> usize {
    // The small slack keeps 0.05 · 200 = 10 from rounding down to 9.
    ((1.0 - level) / 2.0 * n as f64 + 1e-9).floor() as usize
}

/// The central belt of one row's continuous δ̂ (see [`ContinuousRow`]).
fn continuous_row(delta: f64, hats: &[f64], level: f64) -> Option<ContinuousRow> {
    let n = hats.len();
    if n == 0 {
        return None;
    }
    let mut sorted = hats.to_vec();
    sorted.sort_by(f64::total_cmp);
    let k = tail_count(n, level).min((n - 1) / 2);
    let mean = hats.iter().sum::<f64>() / n as f64;
    let sd = if n > 1 {
        (hats.iter().map(|h| (h - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    let rmse = (hats.iter().map(|h| (h - delta).powi(2)).sum::<f64>() / n as f64).sqrt();
    Some(ContinuousRow {
        mean,
        sd,
        rmse,
        lo: sorted[k],
        hi: sorted[n - 1 - k],
    })
}

/// The δ whose belt, interpolated linearly between the grid rows, holds `x`: the hull
/// [min, max] of {δ : lo(δ) ≤ x ≤ hi(δ)} (None when empty). On each segment between
/// two rows lo and hi are linear in δ, so the segment's part of the set is one interval,
/// found exactly.
pub fn belt_interval(rows: &[(f64, ContinuousRow)], x: f64) -> Option<[f64; 2]> {
    let accepts = |r: &ContinuousRow| r.lo <= x && x <= r.hi;
    let mut hull: Option<[f64; 2]> = None;
    let mut add = |a: f64, b: f64| {
        hull = Some(match hull {
            None => [a, b],
            Some([lo, hi]) => [lo.min(a), hi.max(b)],
        });
    };
    for (d, r) in rows {
        if accepts(r) {
            add(*d, *d);
        }
    }
    for w in rows.windows(2) {
        let ((d0, r0), (d1, r1)) = (w[0], w[1]);
        // t ∈ [0, 1] with lo(t) ≤ x and hi(t) ≥ x, lo(t) = r0.lo + t (r1.lo − r0.lo).
        let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
        for (a, b, below) in [(r0.lo, r1.lo - r0.lo, true), (r0.hi, r1.hi - r0.hi, false)] {
            // below: a + b t ≤ x; otherwise a + b t ≥ x.
            let (a, b, x) = if below { (a, b, x) } else { (-a, -b, -x) };
            if b == 0.0 {
                if a > x {
                    t1 = -1.0;
                }
            } else if b > 0.0 {
                t1 = t1.min((x - a) / b);
            } else {
                t0 = t0.max((x - a) / b);
            }
        }
        if t0 <= t1 {
            add(d0 + t0 * (d1 - d0), d0 + t1 * (d1 - d0));
        }
    }
    hull
}

/// The rows of the confusion matrix and the confidence sets of the observed answer,
/// from every pseudo-experiment's answer (`pseudo[i]`: those whose truth is δ_i).
pub fn summarize_pseudo(
    deltas: &[f64],
    pseudo: &[Vec<Pseudo>],
    observed: &Observed,
    settings: SetSettings,
    provenance: Provenance,
) -> (Vec<CalibrationRow>, ConfidenceSet) {
    let level = settings.level;
    let n_delta = deltas.len();
    let last = n_delta - 1;
    let mut rows = Vec::with_capacity(n_delta);
    let (mut covered, mut total, mut covered_hat) = (0usize, 0usize, 0usize);
    let mut set = Vec::new();
    let mut set_indices = Vec::new();
    let mut belt = Vec::new();
    for (i, row) in pseudo.iter().enumerate() {
        let mut counts = vec![0usize; n_delta];
        for p in row {
            counts[p.index] += 1;
        }
        let n = row.len();
        let opts: Vec<f64> = row.iter().map(|p| deltas[p.index]).collect();
        let mean = if n > 0 {
            opts.iter().sum::<f64>() / n as f64
        } else {
            0.0
        };
        let sd = if n > 1 {
            (opts.iter().map(|o| (o - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        let edge = row
            .iter()
            .filter(|p| n_delta > 1 && (p.index == 0 || p.index == last))
            .count();
        let reg = region(deltas, i, &counts, level, settings.ordering);
        covered += reg.iter().map(|&c| counts[c]).sum::<usize>();
        total += n;
        if reg.contains(&observed.index) {
            set.push(deltas[i]);
            set_indices.push(i);
        }
        let hats: Vec<f64> = row.iter().map(|p| p.delta_hat).collect();
        let delta_hat = observed
            .delta_hat
            .and_then(|_| continuous_row(deltas[i], &hats, level));
        if let Some(c) = delta_hat {
            covered_hat += hats.iter().filter(|&&h| c.lo <= h && h <= c.hi).count();
            belt.push((deltas[i], c));
        }
        rows.push(CalibrationRow {
            delta: deltas[i],
            n,
            counts,
            mean,
            sd,
            edge_fraction: if n > 0 { edge as f64 / n as f64 } else { 0.0 },
            acceptance: reg.iter().map(|&c| deltas[c]).collect(),
            germs: provenance.germs.get(i).copied().unwrap_or(0),
            delta_hat,
        });
    }
    let interval = match (set.first(), set.last()) {
        (Some(&a), Some(&b)) => Some([a, b]),
        _ => None,
    };
    let contiguous = set_indices.windows(2).all(|w| w[1] == w[0] + 1);
    let note = (!contiguous).then(|| {
        let missing: Vec<String> = (set_indices[0]..=set_indices[set_indices.len() - 1])
            .filter(|i| !set_indices.contains(i))
            .map(|i| format!("{}", deltas[i]))
            .collect();
        format!(
            "not an interval: {} left out inside it, because their acceptance regions do \
             not hold delta_opt = {} while their neighbours' do (the belt is not monotone \
             there, usually Monte Carlo noise of the calibration rows; more realizations \
             or pseudo-experiments smooth it)",
            missing.join(", "),
            deltas[observed.index]
        )
    });
    let delta_hat_interval = observed.delta_hat.and_then(|x| belt_interval(&belt, x));
    (
        rows,
        ConfidenceSet {
            level,
            deltas: set,
            interval,
            coverage: if total > 0 {
                covered as f64 / total as f64
            } else {
                0.0
            },
            pseudo_experiments: total,
            group_size: provenance.group_size,
            method: provenance.method,
            ordering: settings.ordering,
            folds: provenance.folds,
            contiguous,
            note,
            delta_hat_interval,
            delta_hat_coverage: (observed.delta_hat.is_some() && total > 0)
                .then(|| covered_hat as f64 / total as f64),
        },
    )
}

/// The settings of a cross-fit calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CrossFitSettings {
    /// Folds K: germ g belongs to fold g mod K.
    pub folds: usize,
    /// How the m germs of a pseudo-experiment are chosen within a fold.
    pub groups: Groups,
    /// At most this many pseudo-experiments per δ (spread evenly over the folds); None:
    /// every germ when m = 1, every consecutive group, or n_s random subsets.
    pub per_delta: Option<usize>,
    /// The seed of the random subsets' streams (the job's sampling seed).
    pub seed: u64,
    /// Threads of the fits and of the scoring ([`cross_fit`]); the answer does not
    /// depend on it.
    pub threads: usize,
    /// Pseudo-experiments come from folds `from_fold … folds − 1` only (0: every fold).
    /// The likelihood chosen by `auto` on the first half of the folds is calibrated on
    /// the other half (`crate::identification::choose_likelihood`).
    pub from_fold: usize,
}

/// One δ's spectra, germs and G_b kept for a fit ([`kept_samples`]).
pub type KeptSamples = (Vec<Vec<f64>>, Vec<u64>, Vec<GMatrix>);

/// The samples of every δ whose germ passes `keep`, copied out (a fold's fit, or the
/// half of the germs `auto` chooses on); [`DeltaSamples::of_kept`] views them.
pub fn kept_samples(samples: &[DeltaSamples], keep: impl Fn(u64) -> bool) -> Vec<KeptSamples> {
    samples
        .iter()
        .map(|s| {
            let positions: Vec<usize> = (0..s.germs.len()).filter(|&p| keep(s.germs[p])).collect();
            (
                positions.iter().map(|&p| s.spectra[p].clone()).collect(),
                positions.iter().map(|&p| s.germs[p]).collect(),
                positions
                    .iter()
                    .filter_map(|&p| s.gs.get(p).copied())
                    .collect(),
            )
        })
        .collect()
}

impl<'a> DeltaSamples<'a> {
    /// Views of [`kept_samples`].
    pub fn of_kept(kept: &'a [KeptSamples]) -> Vec<DeltaSamples<'a>> {
        kept.iter()
            .map(|(spectra, germs, gs)| DeltaSamples { spectra, germs, gs })
            .collect()
    }
}

/// The likelihood fitted on some samples of every δ: what the cross-fit needs of it.
pub type FittedLikelihood = Box<dyn GridLikelihood + Send + Sync>;

/// The pseudo-experiments of a cross-fit (see [`Method::CrossFit`]): for each fold, the
/// likelihood `fit` on the samples of every δ without the fold's germs, and each δ_i's
/// pseudo-experiments made of m germs of that fold, judged by it. `result[i]` lists the
/// answers of δ_i's pseudo-experiments, fold by fold; the distinct germs of each row
/// come back beside them.
///
/// On `settings.threads` threads, in two kinds of work: the fits of up to `threads`
/// folds at once (one fold's fit each), then the scoring of those folds' records, one
/// (fold, δ_i) at a time, so that the cores stay busy when the folds do not divide among
/// them (the folds `auto` leaves to the calibration, 3 threads over 10 folds). No more
/// than `threads` fits are held at once, as when each thread ran whole folds. Every sum
/// is made inside one piece of work in a fixed order and the answers are gathered in
/// (fold, δ_i) order: the bytes do not depend on the threads.
pub fn cross_fit(
    deltas: &[f64],
    samples: &[DeltaSamples],
    m: usize,
    settings: &CrossFitSettings,
    fit: &(dyn Fn(&[DeltaSamples]) -> Result<FittedLikelihood, AnalysisError> + Sync),
) -> Result<(Vec<Vec<Pseudo>>, Vec<usize>), AnalysisError> {
    let k = settings.folds;
    if m == 0 || k < 2 {
        return Err(AnalysisError::InvalidParameter(format!(
            "a cross-fit needs groups of at least one germ and at least 2 folds (m = {m}, \
             folds = {k})"
        )));
    }
    let n_delta = deltas.len();
    let threads = settings.threads.max(1);
    let mut pseudo = vec![Vec::new(); n_delta];
    let mut germs = vec![0usize; n_delta];
    let folds: Vec<usize> = (settings.from_fold.min(k)..k).collect();
    for batch in folds.chunks(threads) {
        // Each piece of work keeps its own error, so that the one returned is the first
        // a serial run would meet (fold by fold, its fit before its scoring), whatever
        // the batches the threads make.
        let models = in_threads(batch.len(), threads, &|b| {
            let f = batch[b] as u64;
            let kept = kept_samples(samples, |g| g % k as u64 != f);
            Ok(fit(&DeltaSamples::of_kept(&kept)))
        })?;
        let scored = in_threads(batch.len() * n_delta, threads, &|u| {
            let (b, i) = (u / n_delta, u % n_delta);
            Ok(match &models[b] {
                Ok(model) => Some(fold_answers(
                    deltas,
                    &samples[i],
                    &**model,
                    m,
                    settings,
                    i,
                    batch[b],
                )),
                Err(_) => None,
            })
        })?;
        let mut scored = scored.into_iter();
        for model in models {
            model?;
            for (i, answer) in scored.by_ref().take(n_delta).enumerate() {
                let (answers, used) = answer.expect("the fold's fit succeeded")?;
                pseudo[i].extend(answers);
                germs[i] += used;
            }
        }
    }
    Ok((pseudo, germs))
}

/// The answers of δ_i's pseudo-experiments of fold f, judged by `model` (fitted
/// without the fold), and how many distinct germs of the fold they used.
fn fold_answers(
    deltas: &[f64],
    s: &DeltaSamples,
    model: &(dyn GridLikelihood + Send + Sync),
    m: usize,
    settings: &CrossFitSettings,
    i: usize,
    f: usize,
) -> Result<(Vec<Pseudo>, usize), AnalysisError> {
    let (k, n_delta) = (settings.folds as u64, deltas.len());
    let members: Vec<usize> = (0..s.germs.len())
        .filter(|&p| s.germs[p] % k == f as u64)
        .collect();
    let mut rows = vec![0.0; members.len() * n_delta];
    for (r, &p) in members.iter().enumerate() {
        model.log10_record(&s.spectra[p], &mut rows[r * n_delta..(r + 1) * n_delta])?;
    }
    let groups = fold_groups(members.len(), m, settings, s.germs.len(), i, f);
    let mut used = vec![false; members.len()];
    let mut answers = Vec::with_capacity(groups.len());
    let mut l = vec![0.0; n_delta];
    for g in &groups {
        l.iter_mut().for_each(|x| *x = 0.0);
        for &r in g {
            used[r] = true;
            for (x, y) in l.iter_mut().zip(&rows[r * n_delta..(r + 1) * n_delta]) {
                *x += y;
            }
        }
        answers.push(Pseudo {
            index: argmax(&l),
            delta_hat: super::likelihood::refine(deltas, &l),
        });
    }
    Ok((answers, used.iter().filter(|&&u| u).count()))
}

/// The groups of fold f of δ_i (positions among the fold's `members` of them): one germ
/// each when m = 1, consecutive runs, or random m-subsets drawn from a stream of their
/// own (the calibration domain, stream (i, f)), so the answer is a function of the job.
fn fold_groups(
    members: usize,
    m: usize,
    settings: &CrossFitSettings,
    n_s: usize,
    i: usize,
    f: usize,
) -> Vec<Vec<usize>> {
    if members < m {
        return Vec::new();
    }
    let quota = settings
        .per_delta
        .map_or(usize::MAX, |p| p.div_ceil(settings.folds));
    if m == 1 || settings.groups == Groups::Consecutive {
        return (0..members / m)
            .take(quota)
            .map(|g| (g * m..(g + 1) * m).collect())
            .collect();
    }
    let count = quota.min(n_s.div_ceil(settings.folds));
    let mut rng = crate::random::streams::stream(
        crate::random::streams::Domain::Calibration,
        settings.seed,
        ((i as u64) << 32) | f as u64,
    );
    let mut order: Vec<usize> = (0..members).collect();
    (0..count)
        .map(|_| {
            // A partial Fisher–Yates shuffle: the first m of `order` are the subset.
            for a in 0..m {
                let span = (members - a) as u128;
                let b = a + ((rand::Rng::next_u64(&mut rng) as u128 * span) >> 64) as usize;
                order.swap(a, b);
            }
            let mut g = order[..m].to_vec();
            g.sort_unstable();
            g
        })
        .collect()
}

/// The threads the analysis' calibration runs on: every core the machine has (the
/// answer does not depend on it).
pub fn available_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `work(0)`, …, `work(n − 1)` on up to `threads` threads, answers in index order (the
/// first error in index order when any fails): which thread ran a piece of work changes
/// nothing in what it returns.
fn in_threads<T: Send>(
    n: usize,
    threads: usize,
    work: &(dyn Fn(usize) -> Result<T, AnalysisError> + Sync),
) -> Result<Vec<T>, AnalysisError> {
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering as Atomic};
    let next = AtomicUsize::new(0);
    let slots: Vec<Mutex<Option<Result<T, AnalysisError>>>> =
        (0..n).map(|_| Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..threads.clamp(1, n.max(1)) {
            scope.spawn(|| {
                loop {
                    let f = next.fetch_add(1, Atomic::Relaxed);
                    if f >= n {
                        break;
                    }
                    let answer = work(f);
                    *slots[f].lock().unwrap_or_else(|p| p.into_inner()) = Some(answer);
                }
            });
        }
    });
    slots
        .into_iter()
        .map(|m| {
            m.into_inner()
                .unwrap_or_else(|p| p.into_inner())
                .expect("every slot is filled by the scope above")
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: [f64; 5] = [0.02, 0.04, 0.06, 0.08, 0.10];

    /// The acceptance region takes the largest counts first until it holds the level, ties
    /// broken by nearness to the row's δ.
    #[test]
    fn acceptance_holds_the_level_with_the_fewest_cells() {
        // 100 pseudo-experiments: 50 at 0.06, 20 at 0.04, 20 at 0.08, 10 at 0.10.
        let counts = [0, 20, 50, 20, 10];
        assert_eq!(acceptance(&GRID, 2, &counts, 0.5), vec![2]);
        // 0.7 needs one of the tied 20s: 0.04 and 0.08 are equally near 0.06, so the smaller.
        assert_eq!(acceptance(&GRID, 2, &counts, 0.7), vec![1, 2]);
        assert_eq!(acceptance(&GRID, 2, &counts, 0.9), vec![1, 2, 3]);
        // Row of 0.10 with the same counts: of the tied 20s, 0.08 is nearer.
        assert_eq!(acceptance(&GRID, 4, &counts, 0.7), vec![2, 3]);
        assert_eq!(acceptance(&GRID, 2, &[0; 5], 0.9), vec![0, 1, 2, 3, 4]);
    }

    /// The confidence set is the δ_i whose region holds the observed δ_opt; the coverage is
    /// what the regions hold of their own rows.
    #[test]
    fn confidence_set_inverts_the_regions() {
        let optima = vec![
            vec![0, 0, 0, 1], // δ = 0.02
            vec![1, 1, 0, 2], // 0.04
            vec![2, 2, 1, 3], // 0.06
            vec![3, 3, 2, 4], // 0.08
            vec![4, 4, 4, 3], // 0.10
        ];
        let (rows, set) = summarize(&GRID, &optima, 2, 0.75, 1, Method::KeepBasis);
        assert_eq!(rows[2].counts, vec![0, 1, 2, 1, 0]);
        assert_eq!(rows[2].acceptance, vec![0.04, 0.06]);
        assert!((rows[2].mean - 0.06).abs() < 1e-12);
        assert_eq!(rows[0].edge_fraction, 0.75);
        // Row 0.04 holds [1, 2, 1, 0, 0]: 0.02 and 0.06 tie in count and distance, the
        // smaller wins, so 0.06 is not in its region; rows 0.06 and 0.08 accept 0.06.
        assert_eq!(rows[1].acceptance, vec![0.02, 0.04]);
        assert_eq!(set.deltas, vec![0.06, 0.08]);
        assert_eq!(set.interval, Some([0.06, 0.08]));
        // Each region holds 3 of its 4.
        assert!((set.coverage - 0.75).abs() < 1e-12);
        assert_eq!(set.pseudo_experiments, 20);
    }

    #[test]
    fn groups_are_consecutive_runs_of_m() {
        let germs = [0, 1, 3, 4, 5, 7, 8];
        assert_eq!(groups(&germs, 3, 10), vec![0..3, 3..6]);
        assert_eq!(groups(&germs, 1, 2), vec![0..1, 1..2]);
        assert_eq!(positions(&germs, &[7, 1, 2]), vec![1, 5]);
    }

    /// The central region cuts at most ⌊n α/2⌋ from each end, holds the level, and is an
    /// interval even where the largest counts would leave a hole.
    #[test]
    fn central_regions_are_intervals_that_hold_the_level() {
        // 100 pseudo-experiments: 30 at 0.02, 5 at 0.04, 50 at 0.06, 15 at 0.10.
        let counts = [30, 5, 50, 0, 15];
        // α/2 = 0.05 → at most 5 cut from each end: 0.02 (30) cannot go, 0.10 (15) neither.
        assert_eq!(central_acceptance(&counts, 0.9), vec![0, 1, 2, 3, 4]);
        // Highest counts: {0.06, 0.02, 0.10} = 95 ≥ 90, with holes at 0.04 and 0.08.
        assert_eq!(acceptance(&GRID, 2, &counts, 0.9), vec![0, 2, 4]);
        // α/2 = 0.25 → 25 from each end: 0.10 (15) goes, and the 0 at 0.08.
        assert_eq!(central_acceptance(&counts, 0.5), vec![0, 1, 2]);
        assert_eq!(central_acceptance(&[0, 0, 7, 0, 0], 0.9), vec![2]);
        assert_eq!(central_acceptance(&[0; 5], 0.9), vec![0, 1, 2, 3, 4]);
        for (counts, level) in [([3, 9, 1, 4, 8], 0.9), ([1, 1, 1, 1, 96], 0.8)] {
            let r = central_acceptance(&counts, level);
            let held: usize = r.iter().map(|&c| counts[c]).sum();
            let n: usize = counts.iter().sum();
            assert!(held as f64 >= level * n as f64, "{counts:?} {r:?}");
            assert!(r.windows(2).all(|w| w[1] == w[0] + 1));
        }
    }

    /// The interpolated belt: where lo and hi are linear in δ the accepted δ of an
    /// observed x are found exactly (here lo = δ − 0.02, hi = δ + 0.02, so x is accepted
    /// for δ ∈ [x − 0.02, x + 0.02] within the grid).
    #[test]
    fn the_belt_is_inverted_exactly_between_grid_rows() {
        let rows: Vec<(f64, ContinuousRow)> = GRID
            .iter()
            .map(|&d| {
                (
                    d,
                    ContinuousRow {
                        mean: d,
                        sd: 0.01,
                        rmse: 0.01,
                        lo: d - 0.02,
                        hi: d + 0.02,
                    },
                )
            })
            .collect();
        let [a, b] = belt_interval(&rows, 0.05).unwrap();
        assert!(
            (a - 0.03).abs() < 1e-12 && (b - 0.07).abs() < 1e-12,
            "{a} {b}"
        );
        let [a, b] = belt_interval(&rows, 0.013).unwrap();
        assert!(
            (a - 0.02).abs() < 1e-12 && (b - 0.033).abs() < 1e-12,
            "{a} {b}"
        );
        // Below every row's lo: nothing accepts it.
        assert_eq!(belt_interval(&rows, -0.5), None);
    }

    /// Random groups are m distinct members, a pure function of (seed, δ, fold), and
    /// cover the fold's germs.
    #[test]
    fn random_groups_are_reproducible_subsets() {
        let settings = CrossFitSettings {
            from_fold: 0,
            folds: 5,
            groups: Groups::Random,
            per_delta: None,
            seed: 7,
            threads: 1,
        };
        let a = fold_groups(40, 10, &settings, 200, 3, 1);
        assert_eq!(a, fold_groups(40, 10, &settings, 200, 3, 1));
        assert_ne!(a, fold_groups(40, 10, &settings, 200, 3, 2));
        assert_eq!(a.len(), 40);
        for g in &a {
            assert_eq!(g.len(), 10);
            assert!(g.windows(2).all(|w| w[0] < w[1]) && g[9] < 40);
        }
        let mut seen = [false; 40];
        a.iter().flatten().for_each(|&r| seen[r] = true);
        assert!(seen.iter().all(|&s| s));
        // m = 1: one germ each; too few members: none.
        assert_eq!(
            fold_groups(3, 1, &settings, 200, 0, 0),
            vec![vec![0], vec![1], vec![2]]
        );
        assert!(fold_groups(3, 4, &settings, 200, 0, 0).is_empty());
    }

    /// A likelihood that remembers what it was fitted on: the cross-fit never judges a
    /// pseudo-experiment by a fit that saw one of its germs, every germ of a row is used,
    /// and the answer does not depend on the threads.
    #[test]
    fn no_germ_of_a_pseudo_experiment_enters_its_fit() {
        struct Seen(std::collections::BTreeSet<u64>);
        impl GridLikelihood for Seen {
            fn n_delta(&self) -> usize {
                GRID.len()
            }
            fn log10_record(&self, spectrum: &[f64], out: &mut [f64]) -> Result<(), AnalysisError> {
                // The "spectrum" carries its germ; a fit that saw it says so loudly.
                let germ = spectrum[0] as u64;
                assert!(!self.0.contains(&germ), "germ {germ} was in the fit");
                for (k, o) in out.iter_mut().enumerate() {
                    *o = -((spectrum[1] - GRID[k]).powi(2));
                }
                Ok(())
            }
        }
        let germs: Vec<u64> = (0..60).collect();
        let spectra: Vec<Vec<Vec<f64>>> = GRID
            .iter()
            .map(|&d| {
                germs
                    .iter()
                    .map(|&g| vec![g as f64, d + 0.001 * (g % 7) as f64])
                    .collect()
            })
            .collect();
        let samples: Vec<DeltaSamples> = spectra
            .iter()
            .map(|s| DeltaSamples {
                spectra: s,
                germs: &germs,
                gs: &[],
            })
            .collect();
        let fit = |kept: &[DeltaSamples]| -> Result<FittedLikelihood, AnalysisError> {
            Ok(Box::new(Seen(
                kept.iter().flat_map(|s| s.germs.iter().copied()).collect(),
            )))
        };
        let run = |threads| {
            let settings = CrossFitSettings {
                from_fold: 0,
                folds: 6,
                groups: Groups::Random,
                per_delta: None,
                seed: 1,
                threads,
            };
            cross_fit(&GRID, &samples, 3, &settings, &fit).unwrap()
        };
        let (pseudo, used) = run(1);
        assert_eq!((pseudo.clone(), used.clone()), run(2));
        assert_eq!((pseudo.clone(), used.clone()), run(3));
        // Random subsets of each fold need not use every germ of it.
        assert!(used.iter().all(|&u| (50..=60).contains(&u)), "{used:?}");
        for (i, row) in pseudo.iter().enumerate() {
            assert_eq!(row.len(), 60);
            // Each record's answer is its own δ: the argmax is the row's.
            assert!(row.iter().all(|p| p.index == i), "row {i}: {row:?}");
        }
    }

    /// Spectra of a small family like the job's (docs/method.md §3): a peak whose height
    /// moves with δ plus δ-scaled fluctuations on 6 decaying patterns; realization j of
    /// every δ is drawn from germ j (common random numbers), its normals from seed
    /// `base + j`.
    // Test data may use the platform's functions: never stored.
    #[allow(clippy::disallowed_methods)]
    fn family(grid: &[f64], n_s: usize, n_w: usize, base: u64) -> Vec<Vec<Vec<f64>>> {
        use crate::stats::test_rng::TestRng;
        grid.iter()
            .map(|&d| {
                (0..n_s)
                    .map(|j| {
                        let mut rng = TestRng::new(base + j as u64);
                        let z: Vec<f64> = (0..6).map(|_| rng.normal()).collect();
                        (0..n_w)
                            .map(|k| {
                                let x = k as f64 / n_w as f64;
                                let peak = (1.0 + 8.0 * d) * (-((x - 0.4) / 0.1).powi(2)).exp();
                                let fluct: f64 = z
                                    .iter()
                                    .enumerate()
                                    .map(|(p, zp)| {
                                        0.7f64.powi(p as i32)
                                            * zp
                                            * (std::f64::consts::PI * (p + 1) as f64 * x).sin()
                                    })
                                    .sum();
                                2.0 + peak + 3.0 * d * fluct
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect()
    }

    /// The bytes of a calibration: its rows and confidence set as the result stores them
    /// (JSON), after every pseudo-experiment's answer, bit for bit, in order.
    fn calibration_bytes(grid: &[f64], pseudo: &[Vec<Pseudo>], germs: Vec<usize>) -> Vec<u8> {
        let mut out = Vec::new();
        for p in pseudo.iter().flatten() {
            out.extend((p.index as u64).to_le_bytes());
            out.extend(p.delta_hat.to_bits().to_le_bytes());
        }
        let (rows, set) = summarize_pseudo(
            grid,
            pseudo,
            &Observed {
                index: 2,
                delta_hat: Some(0.051),
            },
            SetSettings {
                level: 0.8,
                ordering: Ordering::Central,
            },
            Provenance {
                group_size: 3,
                method: Method::CrossFit,
                folds: Some(5),
                germs,
            },
        );
        out.extend(serde_json::to_vec(&(rows, set)).expect("serializes"));
        out
    }

    /// The job's cross-fit (the seed's likelihood refitted per fold, random groups of 3)
    /// gives the same bytes on 1, 2 and 3 threads, from every fold and from the folds
    /// `auto` leaves it; the bytes do tell runs apart: another seed of the groups, or the
    /// same answers in another order, give other bytes.
    #[test]
    fn the_cross_fit_has_the_same_bytes_on_any_threads() {
        use crate::stats::grid::GridModel;
        use crate::stats::kde::Bandwidth;
        let grid = [0.02, 0.04, 0.06, 0.08, 0.10];
        let spectra = family(&grid, 60, 24, 100);
        let germs: Vec<u64> = (0..60).collect();
        let samples: Vec<DeltaSamples> = spectra
            .iter()
            .map(|s| DeltaSamples {
                spectra: s,
                germs: &germs,
                gs: &[],
            })
            .collect();
        let likelihood = LikelihoodSettings {
            likelihood: Likelihood::Seed,
            eps: 1e-4,
            n_red: None,
            bandwidth: Bandwidth::Silverman,
            summary: Default::default(),
            channels: Vec::new(),
        };
        let fit = |kept: &[DeltaSamples]| -> Result<FittedLikelihood, AnalysisError> {
            Ok(Box::new(GridModel::fit(&grid, kept, &likelihood)?))
        };
        let run = |threads, seed, from_fold| {
            let settings = CrossFitSettings {
                from_fold,
                folds: 5,
                groups: Groups::Random,
                per_delta: None,
                seed,
                threads,
            };
            let (pseudo, germs) = cross_fit(&grid, &samples, 3, &settings, &fit).unwrap();
            (pseudo, germs)
        };
        for from_fold in [0, 2] {
            let (pseudo, germs) = run(1, 7, from_fold);
            assert_eq!(pseudo[0].len(), 60 - 12 * from_fold);
            let one = calibration_bytes(&grid, &pseudo, germs.clone());
            for threads in [2, 3] {
                let (p, g) = run(threads, 7, from_fold);
                assert!(
                    calibration_bytes(&grid, &p, g) == one,
                    "{threads} threads, from fold {from_fold}"
                );
            }
            // Controls: the groups of another seed, and the same answers reversed.
            let (p, g) = run(2, 8, from_fold);
            assert!(calibration_bytes(&grid, &p, g) != one);
            let reversed: Vec<Vec<Pseudo>> = pseudo
                .iter()
                .map(|r| r.iter().rev().copied().collect())
                .collect();
            assert!(calibration_bytes(&grid, &reversed, germs) != one);
        }
    }

    /// Keep-basis and refit give the same δ_opt, in the same order, on 1, 2 and 3
    /// threads; other realizations of the same family give others (the comparison can
    /// fail).
    #[test]
    fn keep_basis_and_refit_do_not_depend_on_the_threads() {
        use crate::stats::kde::Bandwidth;
        let grid = [0.02, 0.04, 0.06, 0.08, 0.10];
        let germs: Vec<u64> = (0..40).collect();
        let settings = LikelihoodSettings {
            likelihood: Likelihood::Seed,
            eps: 1e-4,
            n_red: None,
            bandwidth: Bandwidth::Silverman,
            summary: Default::default(),
            channels: Vec::new(),
        };
        for (method, cap) in [(Method::KeepBasis, usize::MAX), (Method::Refit, 6)] {
            let run = |base, threads| {
                let spectra = family(&grid, 40, 24, base);
                let samples: Vec<DeltaSamples> = spectra
                    .iter()
                    .map(|s| DeltaSamples {
                        spectra: s,
                        germs: &germs,
                        gs: &[],
                    })
                    .collect();
                let refs: Vec<&[Vec<f64>]> = spectra.iter().map(Vec::as_slice).collect();
                let dens = densities(
                    &grid,
                    &refs,
                    Likelihood::Seed,
                    1e-4,
                    None,
                    Bandwidth::Silverman,
                )
                .unwrap();
                pseudo_optima_in_threads(
                    &grid,
                    &samples,
                    &dens,
                    1,
                    cap,
                    method,
                    settings.clone(),
                    threads,
                )
                .unwrap()
            };
            let one = run(100, 1);
            assert_eq!(one.iter().map(Vec::len).sum::<usize>(), 5 * cap.min(40));
            assert_eq!(one, run(100, 2), "{method:?}");
            assert_eq!(one, run(100, 3), "{method:?}");
            assert_ne!(one, run(500, 2), "{method:?}");
        }
    }

    /// A failing fit or record gives the error a serial run meets first (fold by fold,
    /// the fit before the scoring), on any threads.
    #[test]
    fn the_cross_fit_reports_the_first_error_of_a_serial_run() {
        struct Fails(u64);
        impl GridLikelihood for Fails {
            fn n_delta(&self) -> usize {
                GRID.len()
            }
            fn log10_record(&self, spectrum: &[f64], out: &mut [f64]) -> Result<(), AnalysisError> {
                if spectrum[0] as u64 == self.0 {
                    return Err(AnalysisError::InvalidParameter(format!(
                        "record {}",
                        self.0
                    )));
                }
                out.iter_mut().for_each(|o| *o = -spectrum[1]);
                Ok(())
            }
        }
        let germs: Vec<u64> = (0..40).collect();
        let spectra: Vec<Vec<Vec<f64>>> = GRID
            .iter()
            .map(|&d| germs.iter().map(|&g| vec![g as f64, d]).collect())
            .collect();
        let samples: Vec<DeltaSamples> = spectra
            .iter()
            .map(|s| DeltaSamples {
                spectra: s,
                germs: &germs,
                gs: &[],
            })
            .collect();
        // Fold 1 (of 4) cannot be scored at germ 9, fold 2 cannot be fitted.
        let fit = |kept: &[DeltaSamples]| -> Result<FittedLikelihood, AnalysisError> {
            if !kept[0].germs.contains(&2) {
                return Err(AnalysisError::InvalidParameter("fit without fold 2".into()));
            }
            Ok(Box::new(Fails(9)))
        };
        for (from_fold, expected) in [(0, "record 9"), (2, "fit without fold 2")] {
            for threads in [1, 2, 3] {
                let settings = CrossFitSettings {
                    from_fold,
                    folds: 4,
                    groups: Groups::Consecutive,
                    per_delta: None,
                    seed: 1,
                    threads,
                };
                let e = cross_fit(&GRID, &samples, 2, &settings, &fit).unwrap_err();
                assert_eq!(
                    e,
                    AnalysisError::InvalidParameter(expected.into()),
                    "{threads} threads, from fold {from_fold}"
                );
            }
        }
    }
}
