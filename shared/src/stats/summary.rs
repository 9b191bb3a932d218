//! The likelihood of learned summaries (`analysis.likelihood = "learned_summary"`,
//! docs/method.md §6.4 and §7).
//!
//! Why: a bit-speed record is one draw of the three numbers of G_b seen through the
//! drill string, and every realization of a job knows its own G_b. So instead of a
//! density of the whole spectrum (250 numbers, most of them noise about δ), learn what
//! the spectrum says about G_b and compare only that:
//!
//! 1. **Features**: the log spectrum ln W (positive, its spread closer to normal), reduced
//!    by one PCA of the pooled realizations of every δ to its first P standardized scores;
//!    and when the records carry channels besides ω_bit (`super::channels`: the window
//!    mean and sd of ROP, TOB, WOB), those features standardized over the pooled
//!    realizations. A record is then one vector: its spectrum, followed by its channel
//!    features.
//! 2. **Regression**: ridge regression of (G₁₁, G₁₂, G₂₂) on those scores (intercept not
//!    penalized), fitted on the job's realizations of every δ together: Ĝ = f(W).
//! 3. **Per-δ density**: at each grid δ, a Gaussian N(μ_δ, Σ_δ) of the predicted triple Ĝ
//!    over that δ's realizations (a synthetic likelihood); an experiment's log-likelihood
//!    is log10 N(Ĝ_exp; μ_δ, Σ_δ), and several records add.
//!
//! The spectrum reveals G₁₂ (the regression's R² is 0.7–0.8 on the axial–torsional
//! preset) and hardly G₁₁ or G₂₂; the Gaussian of the triple then weighs each by what the
//! regression recovers, and the per-δ spread of Ĝ₁₂ (about R·δ/√3) is what identifies δ.
//! With records that determine G_b exactly the predicted triple is G_b itself and the
//! likelihood is the Gaussian approximation of the Wishart law, whose information is the
//! floor's (`super::floor`).
//!
//! The density lives on the principal directions of the predicted triples with some
//! spread (all three when the records inform each entry; fewer when they determine an
//! entry not at all, or two as multiples of one number). The per-k terms of a result are
//! those of the whitened coordinates (Σ_δ = L Lᵀ, z = L⁻¹(Ĝ − μ_δ)): log10 of
//! N(z_j; 0, 1)/L_jj, so they add up to L(δ) as the KDE likelihoods' terms do. A rotation
//! changes every δ's L by the same constant, so it moves neither δ_opt nor δ̂.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::channels::{Channel, Moments};
use super::density::{DeltaAnalysis, GridLikelihood, check_spectra};
use super::error::AnalysisError;
use super::pca::Pca;
use crate::math;
use crate::random::GMatrix;

/// The settings of the learned-summary likelihood (a job's `analysis.summary`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SummarySettings {
    /// P, the standardized scores of the log spectrum the regression sees (at most the
    /// number of positive eigenvalues of the pooled covariance).
    #[schemars(range(min = 1))]
    pub components: usize,
    /// The ridge penalty λ on the coefficients of the (unit-variance) scores.
    #[schemars(range(min = 0.0))]
    pub ridge: f64,
}

impl Default for SummarySettings {
    fn default() -> Self {
        SummarySettings {
            components: 40,
            ridge: 1.0,
        }
    }
}

/// What the fitted regression says of itself, for the result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SummaryReport {
    /// P actually used.
    pub components: usize,
    /// The channel features the regression saw besides the scores (mean and sd of each
    /// channel of the experiments); none with ω_bit alone.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub channels: Vec<Channel>,
    /// The ridge penalty λ used.
    pub ridge: f64,
    /// In-sample R² of Ĝ₁₁, Ĝ₁₂, Ĝ₂₂ over the realizations of every δ.
    pub r2: [f64; 3],
    /// Realizations the regression was fitted on.
    pub n: usize,
}

/// A Gaussian of the predicted triple at one δ, over its `d` active entries (packed
/// first; see [`SummaryModel`]).
#[derive(Clone, Debug)]
struct Gaussian {
    d: usize,
    mean: [f64; 3],
    /// The lower Cholesky factor L of the covariance, row-major.
    chol: [[f64; 3]; 3],
    n_s: usize,
}

impl Gaussian {
    fn fit(points: &[[f64; 3]], d: usize) -> Result<Gaussian, AnalysisError> {
        let n = points.len();
        if n < 4 {
            return Err(AnalysisError::TooFewSamples { n });
        }
        let mut mean = [0.0; 3];
        for p in points {
            for j in 0..d {
                mean[j] += p[j];
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut cov = [[0.0; 3]; 3];
        for p in points {
            for a in 0..d {
                for b in 0..d {
                    cov[a][b] += (p[a] - mean[a]) * (p[b] - mean[b]);
                }
            }
        }
        let trace: f64 = (0..d).map(|a| cov[a][a]).sum::<f64>() / (n - 1) as f64;
        if trace.is_nan() || trace <= 0.0 {
            return Err(AnalysisError::ZeroVariance {
                what: "the predicted summaries of a delta".into(),
            });
        }
        // A jitter of 1e-12 of the total variance keeps two entries predicted as exact
        // multiples of each other from making Σ singular.
        let mut m = DMatrix::<f64>::zeros(d, d);
        for a in 0..d {
            for b in 0..d {
                m[(a, b)] = cov[a][b] / (n - 1) as f64;
            }
            m[(a, a)] += 1e-12 * trace;
        }
        let l = nalgebra::Cholesky::new(m)
            .ok_or(AnalysisError::ZeroVariance {
                what: "the covariance of the predicted summaries of a delta".into(),
            })?
            .l();
        let mut chol = [[0.0; 3]; 3];
        for a in 0..d {
            for b in 0..=a {
                chol[a][b] = l[(a, b)];
            }
        }
        Ok(Gaussian {
            d,
            mean,
            chol,
            n_s: n,
        })
    }

    /// log10 N(z_j; 0, 1)/L_jj for the whitened components of x (forward substitution);
    /// 0 beyond the d active entries.
    fn log10_terms(&self, x: &[f64; 3]) -> [f64; 3] {
        let mut z = [0.0; 3];
        let mut out = [0.0; 3];
        let half_ln_2pi = 0.5 * math::ln(2.0 * std::f64::consts::PI);
        for a in 0..self.d {
            let mut r = x[a] - self.mean[a];
            for (l, zb) in self.chol[a][..a].iter().zip(&z[..a]) {
                r -= l * zb;
            }
            z[a] = r / self.chol[a][a];
            out[a] = (-0.5 * z[a] * z[a] - math::ln(self.chol[a][a]) - half_ln_2pi)
                / std::f64::consts::LN_10;
        }
        out
    }
}

/// The fitted learned-summary likelihood of a grid.
#[derive(Clone, Debug)]
pub struct SummaryModel {
    deltas: Vec<f64>,
    basis: Pca,
    /// The pooled (mean, sd) of each channel feature trailing a record's spectrum, which
    /// standardize it (sd 1 for a feature that does not vary).
    feature_scale: Vec<(f64, f64)>,
    /// 3 × (1 + P + F): intercept first, then one coefficient per score, then one per
    /// channel feature.
    coef: Vec<[f64; 3]>,
    /// The directions of the predicted triple with some spread over the realizations
    /// (unit vectors, decreasing spread): where the records do not determine an entry, or
    /// determine two as multiples of one number, the predictions lie on a plane or a line,
    /// and a Gaussian across it would be a spike of rounding errors whose width moves
    /// with δ. Every δ's density lives on these directions.
    directions: Vec<[f64; 3]>,
    per_delta: Vec<Gaussian>,
    report: SummaryReport,
}

/// ln W, with W floored at 1e-300 of its largest value so that an exact zero (a
/// spectrum bin that vanishes) stays finite.
fn log_spectrum(w: &[f64], out: &mut [f64]) {
    let top = w.iter().fold(0.0_f64, |a, &b| a.max(b.abs()));
    let floor = (top * 1e-300).max(f64::MIN_POSITIVE);
    for (o, &x) in out.iter_mut().zip(w) {
        *o = math::ln(x.abs().max(floor));
    }
}

impl SummaryModel {
    /// Fit on the realizations of every δ: `records[d]` and `gs[d]` are δ_d's samples and
    /// their G_b, in index order; each record is a spectrum followed by the features of
    /// `channels` (mean and sd of each, [`super::channels::Channels::features_into`]).
    ///
    /// Errors: those of [`check_spectra`] and of the PCA; `LengthMismatch` when a δ's
    /// G_b do not match its spectra; `InvalidParameter` for P = 0 or a negative ridge;
    /// `TooFewSamples` for a δ of fewer than 4 realizations.
    pub fn fit(
        deltas: &[f64],
        records: &[&[Vec<f64>]],
        gs: &[&[GMatrix]],
        settings: SummarySettings,
        channels: &[Channel],
    ) -> Result<SummaryModel, AnalysisError> {
        if settings.components == 0 || !(settings.ridge >= 0.0 && settings.ridge.is_finite()) {
            return Err(AnalysisError::InvalidParameter(format!(
                "learned summary: components must be >= 1 and ridge >= 0 (got {}, {})",
                settings.components, settings.ridge
            )));
        }
        let n_f = 2 * channels.len();
        for (s, g) in records.iter().zip(gs) {
            check_spectra(s, "spectra")?;
            if s.len() != g.len() {
                return Err(AnalysisError::LengthMismatch {
                    expected: s.len(),
                    got: g.len(),
                });
            }
        }
        let n_record = records.first().and_then(|s| s.first()).map_or(0, Vec::len);
        if n_record <= n_f {
            return Err(AnalysisError::InvalidParameter(format!(
                "learned summary: records of {n_record} values cannot hold a spectrum and \
                 {n_f} channel features"
            )));
        }
        let n_w = n_record - n_f;
        let mut logs: Vec<Vec<f64>> = Vec::new();
        for s in records {
            for w in s.iter() {
                let mut l = vec![0.0; n_w];
                log_spectrum(&w[..n_w], &mut l);
                logs.push(l);
            }
        }
        let feature_scale = feature_scale(records, n_w, n_f);
        let mut basis = Pca::fit(&logs, 0.0)?;
        // Components of rounding size (λ below 1e-12 of the first) would enter the
        // regression as standardized noise of unit variance, for it to fit.
        let top = basis.eigenvalues.first().copied().unwrap_or(0.0);
        let resolved = basis.eigenvalues[..basis.n_positive]
            .iter()
            .take_while(|&&l| l > 1e-12 * top)
            .count();
        basis.n_red = settings.components.min(resolved).max(1);
        let p = basis.n_red;
        // The design: [1, y_1 … y_P, z_1 … z_F] per realization, every δ in grid order.
        let n = logs.len();
        let mut x = DMatrix::<f64>::zeros(n, 1 + p + n_f);
        let mut y = DMatrix::<f64>::zeros(n, 3);
        let mut scores = vec![0.0; p];
        let mut r = 0;
        for (g, recs) in gs.iter().zip(records) {
            for (gm, rec) in g.iter().zip(recs.iter()) {
                basis.scores_into(&logs[r], &mut scores)?;
                x[(r, 0)] = 1.0;
                for (k, &s) in scores.iter().enumerate() {
                    x[(r, k + 1)] = s;
                }
                for (j, (&v, &(mean, sd))) in rec[n_w..].iter().zip(&feature_scale).enumerate() {
                    x[(r, 1 + p + j)] = (v - mean) / sd;
                }
                y[(r, 0)] = gm.g11;
                y[(r, 1)] = gm.g12;
                y[(r, 2)] = gm.g22;
                r += 1;
            }
        }
        let mut normal = x.transpose() * &x;
        for k in 1..=p + n_f {
            normal[(k, k)] += settings.ridge;
        }
        let rhs = x.transpose() * &y;
        let beta = nalgebra::Cholesky::new(normal)
            .ok_or(AnalysisError::ZeroVariance {
                what: "the scores of the learned summary".into(),
            })?
            .solve(&rhs);
        let coef: Vec<[f64; 3]> = (0..=p + n_f)
            .map(|k| [beta[(k, 0)], beta[(k, 1)], beta[(k, 2)]])
            .collect();
        let fitted = &x * &beta;
        let mut r2 = [0.0; 3];
        for (j, r2j) in r2.iter_mut().enumerate() {
            let mean = y.column(j).sum() / n as f64;
            let tot: f64 = y.column(j).iter().map(|v| (v - mean).powi(2)).sum();
            let res: f64 = (0..n).map(|i| (y[(i, j)] - fitted[(i, j)]).powi(2)).sum();
            *r2j = if tot > 0.0 { 1.0 - res / tot } else { 0.0 };
        }
        let directions = spread_directions(&fitted)?;
        let mut per_delta = Vec::with_capacity(deltas.len());
        let mut start = 0;
        for s in records {
            let points: Vec<[f64; 3]> = (start..start + s.len())
                .map(|i| {
                    project(
                        &directions,
                        &[fitted[(i, 0)], fitted[(i, 1)], fitted[(i, 2)]],
                    )
                })
                .collect();
            start += s.len();
            per_delta.push(Gaussian::fit(&points, directions.len())?);
        }
        Ok(SummaryModel {
            deltas: deltas.to_vec(),
            basis,
            feature_scale,
            coef,
            directions,
            per_delta,
            report: SummaryReport {
                components: p,
                channels: channels.to_vec(),
                ridge: settings.ridge,
                r2,
                n,
            },
        })
    }

    /// What the fitted regression says of itself.
    pub fn report(&self) -> &SummaryReport {
        &self.report
    }

    /// Ĝ = (Ĝ₁₁, Ĝ₁₂, Ĝ₂₂) of a record (its spectrum, then its channel features).
    pub fn predict(&self, record: &[f64]) -> Result<[f64; 3], AnalysisError> {
        let n_w = self.basis.dim();
        if record.len() != n_w + self.feature_scale.len() {
            return Err(AnalysisError::LengthMismatch {
                expected: n_w + self.feature_scale.len(),
                got: record.len(),
            });
        }
        if let Some(k) = record.iter().position(|x| !x.is_finite()) {
            return Err(AnalysisError::NonFinite {
                what: format!("experiment[{k}]"),
            });
        }
        let mut l = vec![0.0; n_w];
        log_spectrum(&record[..n_w], &mut l);
        let mut scores = vec![0.0; self.basis.n_red];
        self.basis.scores_into(&l, &mut scores)?;
        let z = record[n_w..]
            .iter()
            .zip(&self.feature_scale)
            .map(|(&v, &(mean, sd))| (v - mean) / sd);
        let mut out = self.coef[0];
        for (c, s) in self.coef[1..].iter().zip(scores.iter().copied().chain(z)) {
            for j in 0..3 {
                out[j] += c[j] * s;
            }
        }
        Ok(out)
    }

    /// The analysis of the experiments at grid δ `d`, as the KDE likelihoods give it:
    /// n_red = 3 (the whitened triple), the Cholesky pivots L_jj² as `eigenvalues`, the
    /// predicted triple of the first experiment as `y_exp`.
    pub fn analysis(
        &self,
        d: usize,
        experiments: &[Vec<f64>],
    ) -> Result<DeltaAnalysis, AnalysisError> {
        if experiments.is_empty() {
            return Err(AnalysisError::InvalidParameter("no experiment".into()));
        }
        let g = &self.per_delta[d];
        let mut per_experiment = Vec::with_capacity(experiments.len());
        let mut y_exp = Vec::new();
        let dim = self.directions.len();
        let mut terms = vec![0.0; dim];
        for (e, w) in experiments.iter().enumerate() {
            let x = self.predict(w)?;
            let t = g.log10_terms(&project(&self.directions, &x));
            for (a, b) in terms.iter_mut().zip(&t) {
                *a += b;
            }
            per_experiment.push(t[..dim].iter().sum());
            if e == 0 {
                y_exp = x.to_vec();
            }
        }
        Ok(DeltaAnalysis {
            delta: self.deltas[d],
            n_s: g.n_s,
            n_red: dim,
            residual: 1.0 - self.report.r2[1],
            eigenvalues: (0..dim).map(|j| g.chol[j][j] * g.chol[j][j]).collect(),
            y_exp,
            log_likelihood: terms.iter().sum(),
            log10_terms: terms,
            experiments_log_likelihood: per_experiment,
        })
    }
}

impl GridLikelihood for SummaryModel {
    fn n_delta(&self) -> usize {
        self.deltas.len()
    }

    fn log10_record(&self, spectrum: &[f64], out: &mut [f64]) -> Result<(), AnalysisError> {
        let x = project(&self.directions, &self.predict(spectrum)?);
        for (o, g) in out.iter_mut().zip(&self.per_delta) {
            *o = g.log10_terms(&x).iter().sum();
        }
        Ok(())
    }
}

/// The pooled (mean, sd) of the `n_f` features after the first `n_w` values of every
/// record; a feature with no spread gets sd 1 (it then only shifts the intercept).
fn feature_scale(records: &[&[Vec<f64>]], n_w: usize, n_f: usize) -> Vec<(f64, f64)> {
    (0..n_f)
        .map(|j| {
            let values: Vec<f64> = records
                .iter()
                .flat_map(|s| s.iter().map(|r| r[n_w + j]))
                .collect();
            let m = Moments::of(&values);
            (m.mean, if m.sd > 0.0 { m.sd } else { 1.0 })
        })
        .collect()
}

/// The coordinates of a triple along `directions` (the rest 0).
fn project(directions: &[[f64; 3]], x: &[f64; 3]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (o, v) in out.iter_mut().zip(directions) {
        *o = v[0] * x[0] + v[1] * x[1] + v[2] * x[2];
    }
    out
}

/// The principal directions of the predicted triples (rows of `fitted`) whose variance
/// exceeds 1e-9 of the largest, each with its largest-magnitude component positive.
fn spread_directions(fitted: &DMatrix<f64>) -> Result<Vec<[f64; 3]>, AnalysisError> {
    let n = fitted.nrows();
    let mut mean = [0.0; 3];
    for (j, m) in mean.iter_mut().enumerate() {
        *m = fitted.column(j).sum() / n as f64;
    }
    let mut cov = DMatrix::<f64>::zeros(3, 3);
    for i in 0..n {
        for a in 0..3 {
            for b in 0..3 {
                cov[(a, b)] += (fitted[(i, a)] - mean[a]) * (fitted[(i, b)] - mean[b]);
            }
        }
    }
    let eig = nalgebra::SymmetricEigen::try_new(cov, f64::EPSILON, 1000)
        .ok_or(AnalysisError::EigenFailed { dim: 3 })?;
    let mut order: Vec<usize> = (0..3).collect();
    order.sort_by(|&a, &b| {
        eig.eigenvalues[b]
            .total_cmp(&eig.eigenvalues[a])
            .then(a.cmp(&b))
    });
    let top = eig.eigenvalues[order[0]];
    if top.is_nan() || top <= 0.0 {
        return Err(AnalysisError::ZeroVariance {
            what: "the learned summary: the records predict none of G_b".into(),
        });
    }
    Ok(order
        .into_iter()
        .filter(|&k| eig.eigenvalues[k] > 1e-9 * top)
        .map(|k| {
            let v = eig.eigenvectors.column(k);
            let big = (0..3)
                .max_by(|&a, &b| v[a].abs().total_cmp(&v[b].abs()).then(b.cmp(&a)))
                .unwrap_or(0);
            let sign = if v[big] < 0.0 { -1.0 } else { 1.0 };
            [sign * v[0], sign * v[1], sign * v[2]]
        })
        .collect())
}

#[cfg(test)]
// Test data may use the platform's functions: never stored.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::random::sg_plus::{Dispersion, Germs};
    use crate::random::streams::{Domain, stream};
    use nalgebra::DVector;

    const GRID: [f64; 10] = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09, 0.10];

    fn triple(g: &GMatrix) -> [f64; 3] {
        [g.g11, g.g12, g.g22]
    }

    /// A "record" that is an exact function of G_b: ln w_k = a_k (G₁₁ − 1) + b_k G₁₂ +
    /// c_k (G₂₂ − 1) + a fixed shape, so that the log spectrum is linear in G and the
    /// regression recovers G_b exactly.
    fn record(g: &GMatrix) -> Vec<f64> {
        (0..30)
            .map(|k| {
                let t = k as f64 / 30.0;
                let shape = 2.0 - (t - 0.4).powi(2);
                (shape
                    + (3.0 * t).sin() * (g.g11 - 1.0)
                    + (1.0 + t) * g.g12
                    + (5.0 * t).cos() * (g.g22 - 1.0))
                    .exp()
            })
            .collect()
    }

    fn g_of(delta: f64, domain: Domain, seed: u64, i: u64) -> GMatrix {
        let mut rng = stream(domain, seed, i);
        Germs::draw(&mut rng).matrix(Dispersion::new(delta).unwrap())
    }

    /// Ridge on exact records recovers G_b (R² ≈ 1), and the likelihood of a record is
    /// the sum of its whitened terms.
    #[test]
    fn exact_records_give_back_their_matrix() {
        let n = 200;
        let gs: Vec<Vec<GMatrix>> = GRID
            .iter()
            .map(|&d| (0..n).map(|i| g_of(d, Domain::Simulation, 1, i)).collect())
            .collect();
        let spectra: Vec<Vec<Vec<f64>>> =
            gs.iter().map(|g| g.iter().map(record).collect()).collect();
        let sp: Vec<&[Vec<f64>]> = spectra.iter().map(Vec::as_slice).collect();
        let gr: Vec<&[GMatrix]> = gs.iter().map(Vec::as_slice).collect();
        let model = SummaryModel::fit(
            &GRID,
            &sp,
            &gr,
            SummarySettings {
                components: 10,
                ridge: 1e-9,
            },
            &[],
        )
        .unwrap();
        assert!(
            model.report().r2.iter().all(|&r| r > 1.0 - 1e-8),
            "{:?}",
            model.report()
        );
        let g = g_of(0.05, Domain::Experiment, 3, 0);
        let p = model.predict(&record(&g)).unwrap();
        for (a, b) in p.iter().zip(triple(&g)) {
            assert!((a - b).abs() < 1e-6, "{p:?} vs {g:?}");
        }
        let mut row = vec![0.0; GRID.len()];
        model.log10_record(&record(&g), &mut row).unwrap();
        let a = model.analysis(4, &[record(&g)]).unwrap();
        assert!((a.log_likelihood - row[4]).abs() < 1e-12);
        assert_eq!((a.delta, a.n_red, a.n_s), (GRID[4], 3, 200));
    }

    /// The Gaussian's terms add up to the log10 density of a 3-variate normal computed
    /// independently (the inverse and determinant of Σ by nalgebra).
    #[test]
    fn whitened_terms_are_the_multivariate_normal() {
        let pts: Vec<[f64; 3]> = (0..50)
            .map(|i| {
                let t = i as f64;
                [
                    (t * 0.37).sin(),
                    0.5 * (t * 0.91).cos() + 0.2 * (t * 0.37).sin(),
                    (t * 1.7).sin() * 0.3,
                ]
            })
            .collect();
        let g = Gaussian::fit(&pts, 3).unwrap();
        let x = [0.1, -0.2, 0.05];
        let mut cov = DMatrix::<f64>::zeros(3, 3);
        for a in 0..3 {
            for b in 0..3 {
                cov[(a, b)] = pts
                    .iter()
                    .map(|p| (p[a] - g.mean[a]) * (p[b] - g.mean[b]))
                    .sum::<f64>()
                    / 49.0;
            }
        }
        let d = DVector::from_iterator(3, (0..3).map(|a| x[a] - g.mean[a]));
        let inv = cov.clone().try_inverse().unwrap();
        let q = (d.transpose() * inv * &d)[(0, 0)];
        let expected =
            (-0.5 * q - 0.5 * cov.determinant().ln() - 1.5 * (2.0 * std::f64::consts::PI).ln())
                / std::f64::consts::LN_10;
        let got: f64 = g.log10_terms(&x).iter().sum();
        assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    }

    #[test]
    fn bad_settings_and_inputs_are_named() {
        let s = vec![vec![1.0, 2.0]; 5];
        let g = vec![GMatrix::IDENTITY; 4];
        let e = SummaryModel::fit(&[0.05], &[&s], &[&g], SummarySettings::default(), &[]);
        assert!(
            matches!(e, Err(AnalysisError::LengthMismatch { .. })),
            "{e:?}"
        );
        let e = SummaryModel::fit(
            &[0.05],
            &[&s],
            &[&g],
            SummarySettings {
                components: 0,
                ridge: 1.0,
            },
            &[],
        );
        assert!(
            matches!(e, Err(AnalysisError::InvalidParameter(_))),
            "{e:?}"
        );
    }

    /// Where the floor is known: records that are an exact function of G_b, so that the
    /// learned summary sees all of G_b. On 200 fresh experiments of 10 records at
    /// δ = 0.06 (germs of the experiment stream, never in the fit), the sd of its δ̂
    /// (10 δ × 400 realizations, the grid's parabola) is that of the oracle — the
    /// maximum-likelihood δ of the experiments' own G_b, which reaches the Cramér–Rao
    /// floor — within 15 %: the sd of an sd from 200 draws is about 5 %, and the two are
    /// computed on the same experiments, so 15 % is three of those. Control: records that
    /// show only G₁₂ give an sd at least 1.4× the oracle's (√3 ≈ 1.73 expected). And the
    /// channel path: a spectrum that shows G₁₂ only, with channel features (a mean and an
    /// sd, on the scales of a torque in N m) that are linear in G₁₁ and G₂₂, is back
    /// within 15 % of the oracle.
    #[test]
    fn exact_records_reach_the_oracle_and_g12_alone_does_not() {
        use crate::stats::floor::{floor_all_g, oracle_delta};
        use crate::stats::likelihood::refine;
        let n = 400;
        let gs: Vec<Vec<GMatrix>> = GRID
            .iter()
            .map(|&d| (0..n).map(|i| g_of(d, Domain::Simulation, 11, i)).collect())
            .collect();
        let only_g12 = |g: &GMatrix| {
            record(&GMatrix {
                g11: 1.0,
                g12: g.g12,
                g22: 1.0,
            })
        };
        let with_channels = |g: &GMatrix| {
            let mut r = only_g12(g);
            r.extend([
                3000.0 + 800.0 * (g.g11 - 1.0),
                40.0 + 15.0 * g.g22 - 2.0 * g.g11,
            ]);
            r
        };
        let sd_of = |make: &dyn Fn(&GMatrix) -> Vec<f64>, channels: &[Channel]| -> (f64, f64) {
            let spectra: Vec<Vec<Vec<f64>>> =
                gs.iter().map(|g| g.iter().map(make).collect()).collect();
            let sp: Vec<&[Vec<f64>]> = spectra.iter().map(Vec::as_slice).collect();
            let gr: Vec<&[GMatrix]> = gs.iter().map(Vec::as_slice).collect();
            let model =
                SummaryModel::fit(&GRID, &sp, &gr, SummarySettings::default(), channels).unwrap();
            let (mut hats, mut oracle) = (Vec::new(), Vec::new());
            for e in 0..200u64 {
                let g: Vec<GMatrix> = (0..10)
                    .map(|k| g_of(0.06, Domain::Experiment, 40 + e, k))
                    .collect();
                let mut l = vec![0.0; GRID.len()];
                let mut row = vec![0.0; GRID.len()];
                for x in &g {
                    model.log10_record(&make(x), &mut row).unwrap();
                    l.iter_mut().zip(&row).for_each(|(a, b)| *a += b);
                }
                hats.push(refine(&GRID, &l));
                oracle.push(oracle_delta(&g).unwrap());
            }
            let sd = |v: &[f64]| {
                let m = v.iter().sum::<f64>() / v.len() as f64;
                (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
            };
            (sd(&hats), sd(&oracle))
        };
        let (all, oracle) = sd_of(&record, &[]);
        let (g12, _) = sd_of(&only_g12, &[]);
        let (channels, _) = sd_of(&with_channels, &[Channel::Tob]);
        eprintln!(
            "sd of delta_hat: all of G_b {all:.5}, G12 alone {g12:.5}, G12 + channels \
             {channels:.5}; oracle {oracle:.5}; floor {:.5}",
            floor_all_g(0.06, 10)
        );
        assert!(
            (all / oracle - 1.0).abs() < 0.15,
            "{all} vs the oracle's {oracle}"
        );
        assert!(g12 > 1.4 * oracle, "the control: {g12} vs {oracle}");
        assert!(
            (channels / oracle - 1.0).abs() < 0.15,
            "with channels {channels} vs the oracle's {oracle}"
        );
    }
}
