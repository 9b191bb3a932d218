//! The figures of the Monte Carlo study of a result: the seed's figures 3–5 (the
//! convergence of the sampling, L(δ) with δ_opt and its confidence set, the sample at
//! δ_opt and its spectrum envelope) and the per-component terms of L(δ) near δ_opt
//! (figure 7). Apart from [`super`], which lists every figure of a result, because each
//! is a chart of its own made from the sampled part of the result; what they share
//! with the others (the grid's names, the confidence phrase) stays there.

use shared::identification::IdentificationResult;
use shared::stats::calibration::ConfidenceSet;

use super::chart::{Bands, Chart, Series, label};
use super::labels::{confidence_phrase, grid_labels, grid_name, grid_of, same};

/// The seed's figures 3–5: the Monte Carlo, L(δ) and the sample at δ_opt.
pub(super) fn sampling_charts(result: &IdentificationResult) -> Vec<(&'static str, Chart)> {
    let opt = grid_name(&grid_of(result), result.delta_opt);
    vec![
        ("fig3a-convergence", convergence_chart(result)),
        ("fig3b-likelihood", likelihood_chart(result)),
        ("fig4a-realizations", realizations_chart(result, &opt)),
        (
            "fig4b-coefficient-of-variation",
            variation_chart(result, &opt),
        ),
        ("fig5-spectrum-envelope", envelope_chart(result, &opt)),
    ]
}

/// The seed's figure 3a: conv(n_s), one line per grid δ.
fn convergence_chart(result: &IdentificationResult) -> Chart {
    let names = grid_labels(&grid_of(result));
    Chart {
        integer_x: true,
        ordered: true,
        ..Chart::new(
            "Monte Carlo convergence conv(n_s)",
            "n_s",
            "conv(n_s)",
            result
                .deltas
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    let n: Vec<f64> = (1..=r.conv_history.len()).map(|i| i as f64).collect();
                    let name = names
                        .get(i)
                        .cloned()
                        .unwrap_or_else(|| label(r.analysis.delta));
                    Series::new(format!("δ = {name}"), &n, &r.conv_history)
                })
                .collect(),
        )
    }
}

/// The seed's figure 4a: the realizations of ω_bit kept at δ_opt (written `opt`).
fn realizations_chart(result: &IdentificationResult, opt: &str) -> Chart {
    let f = &result.figures;
    Chart::new(
        &format!("Realizations of ω_bit at δ_opt = {opt}"),
        "t (s)",
        "ω_bit (rad/s)",
        f.sample_omega
            .iter()
            .enumerate()
            .map(|(i, w)| Series::new(format!("realization {i}"), &f.time_decimated, w))
            .collect(),
    )
}

/// The seed's figure 4b: the coefficient of variation of ω_bit at δ_opt.
fn variation_chart(result: &IdentificationResult, opt: &str) -> Chart {
    let f = &result.figures;
    Chart::new(
        &format!("Coefficient of variation of ω_bit at δ_opt = {opt}"),
        "t (s)",
        "δ_W(t)",
        vec![Series::new(
            "",
            &f.time_decimated,
            &f.coefficient_of_variation,
        )],
    )
}

/// The seed's figure 5: the spectrum's 90 % envelope at δ_opt, its mean, the
/// deterministic run's and the experiment's.
fn envelope_chart(result: &IdentificationResult, opt: &str) -> Chart {
    let f = &result.figures;
    Chart {
        log_y: true,
        ..Chart::new(
            &format!("Spectrum at δ_opt = {opt}: 90 % envelope"),
            "f (Hz)",
            "|ω̂_bit|",
            vec![
                Series::new("5 % quantile", &result.frequencies_hz, &f.spectrum_q05).dashed(),
                Series::new("95 % quantile", &result.frequencies_hz, &f.spectrum_q95).dashed(),
                Series::new("mean", &result.frequencies_hz, &f.spectrum_mean),
                Series::new(
                    "deterministic",
                    &result.frequencies_hz,
                    &f.deterministic_spectrum,
                ),
                Series::new(
                    "experiment",
                    &result.frequencies_hz,
                    &result.experiment_spectrum,
                ),
            ],
        )
    }
}

/// How far below its maximum the view of L(δ) reaches: 5 times the drop from the
/// maximum to the median point, so that the half of the grid nearest the maximum fills
/// the plot. A floor only when some point lies more than twice as far below (the seed's
/// grid: L(0.01) ≈ −9 600 against −1 094 at δ_opt would flatten the rest to a line).
const VIEW_MEDIAN_DROPS: f64 = 5.0;

/// The floor of a readable view of the values of L(δ), if one is needed.
fn readable_floor(values: &[f64]) -> Option<f64> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.len() < 4 {
        return None;
    }
    v.sort_by(|a, b| b.total_cmp(a));
    let (top, lowest) = (v[0], v[v.len() - 1]);
    let reach = VIEW_MEDIAN_DROPS * (top - v[(v.len() - 1) / 2]);
    (reach > 0.0 && top - lowest > 2.0 * reach).then_some(top - reach)
}

/// The spans of the confidence set's members on the δ axis: each member δ_i covers
/// half the way to its neighbours, and neighbouring members join.
fn set_spans(grid: &[f64], set: &ConfidenceSet) -> Vec<(f64, f64)> {
    let n = grid.len();
    let mut spans: Vec<(f64, f64)> = Vec::new();
    let mut last: Option<usize> = None;
    for (i, &g) in grid.iter().enumerate() {
        if !set.deltas.iter().any(|&m| same(m, g)) {
            continue;
        }
        let half_left = if i > 0 {
            (g - grid[i - 1]) / 2.0
        } else if n > 1 {
            (grid[1] - g) / 2.0
        } else {
            0.0
        };
        let half_right = if i + 1 < n {
            (grid[i + 1] - g) / 2.0
        } else {
            half_left
        };
        let (from, to) = (g - half_left, g + half_right);
        match spans.last_mut() {
            Some(span) if last == Some(i.wrapping_sub(1)) => span.1 = to,
            _ => spans.push((from, to)),
        }
        last = Some(i);
    }
    spans
}

/// The seed's figure 3b: L(δ), with δ_opt, the confidence set, and a floor that keeps
/// the points near the maximum readable.
fn likelihood_chart(result: &IdentificationResult) -> Chart {
    let grid = grid_of(result);
    let values: Vec<f64> = result.curve.iter().map(|p| p.log_likelihood).collect();
    let opt = grid_name(&grid, result.delta_opt);
    Chart {
        markers: true,
        clip_below: readable_floor(&values),
        bands: result.confidence_set.as_ref().map(|set| Bands {
            label: confidence_phrase(set, &grid),
            spans: set_spans(&grid, set),
        }),
        x_line: Some((result.delta_opt, format!("δ_opt = {opt}"))),
        ..Chart::new(
            &format!("Log-likelihood L(δ); δ_opt = {opt}"),
            "δ",
            "L(δ)",
            vec![Series::new("", &grid, &values)],
        )
    }
}

/// `opt` and its two neighbours among 0 … n − 1 (the two nearest on one side at an edge),
/// increasing.
pub(super) fn around(opt: usize, n: usize) -> Vec<usize> {
    let lo = opt.saturating_sub(1).min(n.saturating_sub(3));
    (lo..(lo + 3).min(n)).collect()
}

/// The per-component terms log10 p̂_Yk(y_k^exp) of L(δ) at δ_opt and its two neighbours
/// on the grid (the two nearest on one side at an edge). None without terms to draw.
pub(super) fn likelihood_terms(result: &IdentificationResult) -> Option<Chart> {
    let opt = result
        .deltas
        .iter()
        .position(|d| same(d.analysis.delta, result.delta_opt))?;
    let per_delta: Vec<(f64, f64, &[f64])> = result
        .deltas
        .iter()
        .map(|d| {
            let a = &d.analysis;
            (a.delta, a.log_likelihood, a.log10_terms.as_slice())
        })
        .collect();
    terms_chart(&per_delta, opt)
}

/// The chart of [`likelihood_terms`] from (δ, L(δ), terms) per grid δ and the index of δ_opt.
fn terms_chart(per_delta: &[(f64, f64, &[f64])], opt: usize) -> Option<Chart> {
    let names = grid_labels(&per_delta.iter().map(|p| p.0).collect::<Vec<_>>());
    let series: Vec<Series> = around(opt, per_delta.len())
        .iter()
        .map(|&i| {
            let (_, l, terms) = per_delta[i];
            let k: Vec<f64> = (0..terms.len()).map(|k| k as f64).collect();
            let name = if i == opt { "δ_opt" } else { "δ" };
            let undrawn = terms.iter().filter(|t| !t.is_finite()).count();
            let note = if undrawn > 0 {
                format!(" ({undrawn} not finite, not drawn)")
            } else {
                String::new()
            };
            Series::new(
                format!("{name} = {}: L = {l:.2}{note}", names[i]),
                &k,
                terms,
            )
        })
        .collect();
    if series.iter().all(|s| s.y.iter().all(|y| !y.is_finite())) {
        return None;
    }
    Some(Chart {
        markers: true,
        integer_x: true,
        ..Chart::new(
            "Terms of L(δ) per principal component, at δ_opt and its neighbours",
            "k",
            "log10 p̂_Yk(y_k^exp)",
            series,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::chart::{assert_well_formed, render};

    #[test]
    fn likelihood_terms_at_the_optimum_and_its_neighbours() {
        let terms: Vec<Vec<f64>> = (0..10)
            .map(|i| {
                (0..12)
                    .map(|k| {
                        let d = f64::from(i) - 5.0;
                        -0.4 - 0.05 * f64::from(k) - 0.02 * d * d * (1.0 + 0.1 * f64::from(k))
                    })
                    .collect()
            })
            .collect();
        let mut per_delta: Vec<(f64, f64, &[f64])> = terms
            .iter()
            .enumerate()
            .map(|(i, t)| {
                (
                    f64::from(i as u32 + 1) / 100.0,
                    t.iter().sum(),
                    t.as_slice(),
                )
            })
            .collect();
        let mut with_gap = terms[6].clone();
        with_gap[3] = f64::NEG_INFINITY;
        per_delta[6].2 = &with_gap;
        let c = terms_chart(&per_delta, 5).expect("terms to draw");
        let labels: Vec<&str> = c.series.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels.len(), 3);
        assert!(labels[0].starts_with("δ = 0.05: L = "));
        assert!(labels[1].starts_with("δ_opt = 0.06: L = "));
        assert!(
            labels[2].ends_with("(1 not finite, not drawn)"),
            "{}",
            labels[2]
        );
        let svg = render(&c);
        assert_well_formed(&svg);
        assert_eq!(svg.matches("<circle").count(), 35);
        // Whole k only on the x axis.
        assert!(!svg.contains(">0.5</text>") && svg.contains(">10</text>"));
        if let Some(dir) = std::env::var_os("DRILLID_FIGURE_DIR") {
            std::fs::write(std::path::Path::new(&dir).join("fig7.svg"), &svg)
                .expect("writing the sample figure");
        }
        let nothing = [f64::NAN; 4];
        assert!(terms_chart(&[(0.01, f64::NAN, &nothing)], 0).is_none());
    }
}
