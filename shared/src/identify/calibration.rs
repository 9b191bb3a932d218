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

use super::density::{DeltaDensity, Likelihood, densities};
use super::error::AnalysisError;
use super::kde::Bandwidth;

/// How a group of germs is left out of the densities.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Keep each δ's basis, drop the group's kernels.
    #[default]
    KeepBasis,
    /// Rebuild each δ's density without the group.
    Refit,
}

/// One row of the confusion matrix: where δ_opt falls when the truth is `delta`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRow {
    pub delta: f64,
    /// Pseudo-experiments (groups of germs) at this δ.
    pub n: usize,
    /// How many of them gave each grid δ as δ_opt (one count per grid δ).
    pub counts: Vec<usize>,
    /// Mean and standard deviation (1/(n − 1)) of their δ_opt; NaN-free: 0 when n < 2.
    pub mean: f64,
    pub sd: f64,
    /// Fraction of them whose δ_opt is the first or last grid δ.
    pub edge_fraction: f64,
    /// The acceptance region A_i at the job's level (grid δ, increasing).
    pub acceptance: Vec<f64>,
}

/// The Neyman confidence set of the observed δ_opt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfidenceSet {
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
    pub method: Method,
}

/// What the calibration needs of one δ: its samples in index order and their germs.
pub struct DeltaSamples<'a> {
    pub spectra: &'a [Vec<f64>],
    /// Realization indices of `spectra`, strictly increasing.
    pub germs: &'a [u64],
}

/// The likelihood settings, for [`Method::Refit`].
#[derive(Clone, Copy, Debug)]
pub struct LikelihoodSettings {
    pub likelihood: Likelihood,
    pub eps: f64,
    pub n_red: Option<usize>,
    pub bandwidth: Bandwidth,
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

/// Argmax with ties to the smaller δ (as the analysis's optimum).
pub fn argmax(l: &[f64]) -> usize {
    let mut best = 0;
    for (k, &v) in l.iter().enumerate().skip(1) {
        if v > l[best] {
            best = k;
        }
    }
    best
}

/// δ_opt (grid index) of every pseudo-experiment of every δ_i: `result[i]` lists them.
///
/// `dens` are the densities of the whole samples (used by KeepBasis; Refit rebuilds its
/// own with `settings`). `cap_per_delta` bounds the groups of each δ.
pub fn pseudo_optima(
    deltas: &[f64],
    samples: &[DeltaSamples],
    dens: &[DeltaDensity],
    m: usize,
    cap_per_delta: usize,
    method: Method,
    settings: LikelihoodSettings,
) -> Result<Vec<Vec<usize>>, AnalysisError> {
    let n_delta = deltas.len();
    if m == 0 {
        return Err(AnalysisError::InvalidParameter(
            "the calibration needs groups of at least one germ".into(),
        ));
    }
    match method {
        Method::KeepBasis => {
            // coords[k][i]: the coordinates of δ_i's spectra in δ_k's density, row-major.
            let mut coords: Vec<Vec<Vec<f64>>> = Vec::with_capacity(n_delta);
            for d in dens {
                let n = d.n_components();
                let mut per_i = Vec::with_capacity(n_delta);
                for s in samples {
                    let mut c = vec![0.0; n * s.spectra.len()];
                    for (j, w) in s.spectra.iter().enumerate() {
                        d.coords_into(w, &mut c[j * n..(j + 1) * n])?;
                    }
                    per_i.push(c);
                }
                coords.push(per_i);
            }
            let mut out = Vec::with_capacity(n_delta);
            let mut l = vec![0.0; n_delta];
            for (i, s) in samples.iter().enumerate() {
                let mut opts = Vec::new();
                for g in groups(s.germs, m, cap_per_delta) {
                    let left_out = &s.germs[g.clone()];
                    for (k, d) in dens.iter().enumerate() {
                        let n = d.n_components();
                        let excluded = positions(samples[k].germs, left_out);
                        l[k] = g
                            .clone()
                            .map(|j| d.log10_without(&coords[k][i][j * n..(j + 1) * n], &excluded))
                            .sum();
                    }
                    opts.push(argmax(&l));
                }
                out.push(opts);
            }
            Ok(out)
        }
        Method::Refit => {
            let mut out = Vec::with_capacity(n_delta);
            let mut l = vec![0.0; n_delta];
            for s in samples {
                let mut opts = Vec::new();
                for g in groups(s.germs, m, cap_per_delta) {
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
                    for (k, d) in refit.iter().enumerate() {
                        l[k] = d.analysis(experiments)?.log_likelihood;
                    }
                    opts.push(argmax(&l));
                }
                out.push(opts);
            }
            Ok(out)
        }
    }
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
/// (grid index `observed`), from the δ_opt of every pseudo-experiment.
pub fn summarize(
    deltas: &[f64],
    optima: &[Vec<usize>],
    observed: usize,
    level: f64,
    group_size: usize,
    method: Method,
) -> (Vec<CalibrationRow>, ConfidenceSet) {
    let n_delta = deltas.len();
    let last = n_delta - 1;
    let mut rows = Vec::with_capacity(n_delta);
    let mut covered = 0usize;
    let mut total = 0usize;
    let mut set = Vec::new();
    for (i, opts) in optima.iter().enumerate() {
        let mut counts = vec![0usize; n_delta];
        for &o in opts {
            counts[o] += 1;
        }
        let n = opts.len();
        let mean = if n > 0 {
            opts.iter().map(|&o| deltas[o]).sum::<f64>() / n as f64
        } else {
            0.0
        };
        let sd = if n > 1 {
            (opts
                .iter()
                .map(|&o| (deltas[o] - mean).powi(2))
                .sum::<f64>()
                / (n - 1) as f64)
                .sqrt()
        } else {
            0.0
        };
        let edge = opts
            .iter()
            .filter(|&&o| n_delta > 1 && (o == 0 || o == last))
            .count();
        let region = acceptance(deltas, i, &counts, level);
        covered += region.iter().map(|&c| counts[c]).sum::<usize>();
        total += n;
        if region.contains(&observed) {
            set.push(deltas[i]);
        }
        rows.push(CalibrationRow {
            delta: deltas[i],
            n,
            counts,
            mean,
            sd,
            edge_fraction: if n > 0 { edge as f64 / n as f64 } else { 0.0 },
            acceptance: region.iter().map(|&c| deltas[c]).collect(),
        });
    }
    let interval = match (set.first(), set.last()) {
        (Some(&a), Some(&b)) => Some([a, b]),
        _ => None,
    };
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
            group_size,
            method,
        },
    )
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
}
