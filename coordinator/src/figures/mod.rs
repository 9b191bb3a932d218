//! The figures of a result (docs/result.md), as SVG: the seed's figures 1–5
//! (docs/method.md §5), the calibration of δ_opt (confusion matrix, acceptance regions,
//! confidence set) when the result has one, and the per-component terms of L(δ) near
//! δ_opt, which the README asks users to read beside δ_opt.
//!
//! One renderer for every way to get them — `coordinator local`, `coordinator figures
//! RESULT.json` and `GET /v1/jobs/{id}/figures/{name}.svg` (docs/api.md) — and it is a
//! pure function of the result, so the three give the same bytes.
//!
//! The SVG is written by hand ([`chart`], [`calibration`]) rather than by a plotting
//! crate: the defects a result's figures must avoid (a NaN bridged by a line, a legend
//! of 200 δ, a point at −46 000 flattening the curve) are decided by code of our own
//! either way, and the output stays a few kB of text whose bytes we control.

pub mod calibration;
pub mod chart;
pub mod command;
pub mod lateral;

use std::path::{Path, PathBuf};

use shared::identification::{FIGURE_DECIMATION, IdentificationResult};
use shared::identify::calibration::{CalibrationRow, ConfidenceSet};
use shared::model::realization::{Record, RunFile};

pub use calibration::render_calibration;
use chart::label;
pub use chart::{Bands, Chart, MAX_LEGEND_ROWS, Series, render};

/// One figure of a result: its name (the file is `NAME.svg`), a title for a list of
/// figures, and what it draws.
pub struct Figure<'a> {
    pub name: &'static str,
    pub title: String,
    drawing: Drawing<'a>,
}

enum Drawing<'a> {
    Chart(Chart),
    Calibration {
        rows: &'a [CalibrationRow],
        set: Option<&'a ConfidenceSet>,
        delta_opt: f64,
    },
}

impl Figure<'_> {
    /// The figure as an SVG document.
    pub fn svg(&self) -> String {
        match &self.drawing {
            Drawing::Chart(c) => render(c),
            Drawing::Calibration {
                rows,
                set,
                delta_opt,
            } => render_calibration(rows, *set, *delta_opt),
        }
    }

    /// `NAME.svg`.
    pub fn file_name(&self) -> String {
        format!("{}.svg", self.name)
    }
}

fn chart_figure<'a>(name: &'static str, chart: Chart) -> Figure<'a> {
    Figure {
        name,
        title: chart.title.clone(),
        drawing: Drawing::Chart(chart),
    }
}

/// Every figure of a result, by name: the seed's 1–5, the calibration (when the result
/// has one) and the terms of L(δ) (when there are terms to draw). Nothing is rendered
/// until [`Figure::svg`] is called.
pub fn figures(result: &IdentificationResult) -> Vec<Figure<'_>> {
    let mut list: Vec<Figure<'_>> = deterministic_charts(result)
        .into_iter()
        .chain(sampling_charts(result))
        .map(|(name, c)| chart_figure(name, c))
        .collect();
    if let Some(rows) = &result.calibration {
        list.push(Figure {
            name: "fig6-calibration",
            title: format!(
                "Calibration of δ_opt = {}: confusion matrix, acceptance regions, confidence set",
                grid_name(&grid_of(result), result.delta_opt)
            ),
            drawing: Drawing::Calibration {
                rows,
                set: result.confidence_set.as_ref(),
                delta_opt: result.delta_opt,
            },
        });
    }
    if let Some(c) = spread_and_floor(result) {
        list.push(chart_figure("fig6b-spread-and-floor", c));
    }
    if let Some(c) = likelihood_terms(result) {
        list.push(chart_figure("fig7-likelihood-terms", c));
    }
    list
}

/// How far the estimator is from what a record can say: per grid δ, the sd of the
/// calibration's δ_opt (and of its continuous δ̂) beside the two information floors of
/// the job's number of records (docs/method.md §7). None without a calibration or
/// floors.
fn spread_and_floor(result: &IdentificationResult) -> Option<Chart> {
    let rows = result.calibration.as_ref()?;
    if result.floors.is_empty() || rows.is_empty() {
        return None;
    }
    let x: Vec<f64> = rows.iter().map(|r| r.delta).collect();
    let mut series = vec![Series::new(
        "sd of δ_opt (calibration)",
        &x,
        &rows.iter().map(|r| r.sd).collect::<Vec<_>>(),
    )];
    if rows.iter().all(|r| r.delta_hat.is_some()) {
        let sd: Vec<f64> = rows
            .iter()
            .filter_map(|r| r.delta_hat.map(|c| c.sd))
            .collect();
        series.push(Series::new("sd of δ̂ (calibration)", &x, &sd));
    }
    let fx: Vec<f64> = result.floors.iter().map(|f| f.delta).collect();
    let m = result.floors[0].records;
    series.push(
        Series::new(
            "floor seeing G₁₂ alone (what ω_bit reveals)",
            &fx,
            &result.floors.iter().map(|f| f.g12).collect::<Vec<_>>(),
        )
        .dashed(),
    );
    series.push(
        Series::new(
            "floor seeing all of G_b",
            &fx,
            &result.floors.iter().map(|f| f.all_g).collect::<Vec<_>>(),
        )
        .dashed(),
    );
    Some(Chart {
        markers: true,
        ..Chart::new(
            &format!(
                "Spread of the estimate beside the Cramér–Rao floors ({m} record{})",
                if m == 1 { "" } else { "s" }
            ),
            "true δ",
            "standard deviation of the estimate",
            series,
        )
    })
}

/// Write every figure of a result as `dir/NAME.svg`; returns the files written.
pub fn write_all(result: &IdentificationResult, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    write_figures(&figures(result), dir)
}

/// Write figures as `dir/NAME.svg`; returns the files written.
pub fn write_figures(list: &[Figure<'_>], dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for figure in list {
        let path = dir.join(figure.file_name());
        std::fs::write(&path, figure.svg())?;
        written.push(path);
    }
    Ok(written)
}

/// The grid δ of a result, in order.
fn grid_of(result: &IdentificationResult) -> Vec<f64> {
    result.curve.iter().map(|p| p.delta).collect()
}

/// A level as a percentage: 0.9 → "90", 0.683 → "68.3".
pub fn percent(level: f64) -> String {
    label(level * 100.0)
}

/// A count with its thousands apart: 2400 → "2 400".
pub fn grouped(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(' ');
        }
        out.push(c);
    }
    out
}

/// The grid's values with one number of decimals (0.1 beside 0.09 reads as 0.10), the
/// fewest that write each exactly; [`label`] beyond 6.
fn grid_labels(grid: &[f64]) -> Vec<String> {
    let finite = grid.iter().all(|g| g.is_finite());
    match (0..=6).find(|&d| {
        grid.iter()
            .all(|&g| format!("{g:.d$}").parse::<f64>().is_ok_and(|v| same(v, g)))
    }) {
        Some(d) if finite && grid.iter().all(|g| g.abs() < 1e4) => {
            grid.iter().map(|g| format!("{g:.d$}")).collect()
        }
        _ => grid.iter().map(|&g| label(g)).collect(),
    }
}

/// Whether two grid δ are the same value (they come from the same grid, but through JSON).
fn same(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs())
}

/// "90 % confidence set 0.03 … 0.09" (with the members when the set has gaps on `grid`),
/// "… set {0.06}" for one value, "… set empty".
pub fn confidence_phrase(set: &ConfidenceSet, grid: &[f64]) -> String {
    let head = format!("{} % confidence set", percent(set.level));
    let name = |v: f64| grid_name(grid, v);
    match set.interval {
        None => format!("{head} empty"),
        Some([a, b]) if same(a, b) => format!("{head} {{{}}}", name(a)),
        Some([a, b]) => {
            let spanned = grid.iter().filter(|&&g| g >= a && g <= b).count();
            if spanned > set.deltas.len() {
                let members: Vec<String> = set.deltas.iter().map(|&d| name(d)).collect();
                format!(
                    "{head} {} … {} (with gaps: {{{}}})",
                    name(a),
                    name(b),
                    members.join(", ")
                )
            } else {
                format!("{head} {} … {}", name(a), name(b))
            }
        }
    }
}

/// `v` as the grid writes it (`grid_labels`) when it is a grid value, else as `label` writes it.
pub fn grid_name(grid: &[f64], v: f64) -> String {
    match grid.iter().position(|&g| same(g, v)) {
        Some(i) => grid_labels(grid).swap_remove(i),
        None => label(v),
    }
}

/// `opt` and its two neighbours among 0 … n − 1 (the two nearest on one side at an edge),
/// increasing.
fn around(opt: usize, n: usize) -> Vec<usize> {
    let lo = opt.saturating_sub(1).min(n.saturating_sub(3));
    (lo..(lo + 3).min(n)).collect()
}

/// The per-component terms log10 p̂_Yk(y_k^exp) of L(δ) at δ_opt and its two neighbours
/// on the grid (the two nearest on one side at an edge). None without terms to draw.
fn likelihood_terms(result: &IdentificationResult) -> Option<Chart> {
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

/// The seed's figures 1 and 2: the deterministic run; then, with bending planes, the
/// lateral figures ([`lateral`]).
fn deterministic_charts(result: &IdentificationResult) -> Vec<(&'static str, Chart)> {
    let f = &result.figures;
    let mut charts = record_charts(
        &f.deterministic,
        &result.frequencies_hz,
        &f.deterministic_spectrum,
        "Deterministic",
    );
    if let (Some(l), Some(summary)) = (&f.deterministic.lateral, &f.lateral_summary) {
        charts.extend(lateral::charts(l, summary, &f.deterministic.time));
    }
    charts
}

/// The figures of one run written by `worker simulate --out` (docs/api.md, "One run on the command line"): those of
/// the result's deterministic run, drawn from its record kept as a result keeps it
/// (every [`FIGURE_DECIMATION`]-th sample), with the lateral summary of the whole record.
pub fn run_figures(run: &RunFile) -> Vec<Figure<'static>> {
    let kept = run.record.decimated(FIGURE_DECIMATION);
    let delta = run.summary["delta"].as_f64().unwrap_or(0.0);
    let what = if delta == 0.0 {
        "Deterministic".to_string()
    } else {
        format!(
            "δ = {}, realization {}",
            label(delta),
            run.summary["realization"].as_u64().unwrap_or(0)
        )
    };
    let mut charts = record_charts(&kept, &run.frequencies_hz, &run.spectrum, &what);
    if let Some(l) = &run.record.lateral {
        let dt = match run.record.time.as_slice() {
            [a, b, ..] => b - a,
            _ => 1.0,
        };
        let omega = run.params.get("omega").copied().unwrap_or(0.0);
        let summary = l.summary(dt, omega);
        if let Some(kept_lateral) = &kept.lateral {
            charts.extend(lateral::charts(kept_lateral, &summary, &kept.time));
        }
    }
    charts
        .into_iter()
        .map(|(name, c)| chart_figure(name, c))
        .collect()
}

/// Figures 1 and 2 of one record: `what` heads their titles ("Deterministic").
fn record_charts(
    d: &Record,
    frequencies_hz: &[f64],
    spectrum: &[f64],
    what: &str,
) -> Vec<(&'static str, Chart)> {
    vec![
        (
            "fig1a-bit-displacement",
            Chart::new(
                &format!("{what}: axial displacement of the bit"),
                "t (s)",
                "u_bit (m)",
                vec![Series::new("", &d.time, &d.bit_displacement)],
            ),
        ),
        (
            "fig1b-axial-speed",
            Chart::new(
                &format!("{what}: axial speed"),
                "t (s)",
                "speed (m/s)",
                vec![
                    Series::new("bit", &d.time, &d.bit_speed),
                    Series::new("observation point", &d.time, &d.speed_at_observe).dashed(),
                ],
            ),
        ),
        (
            "fig2a-bit-rotation-speed",
            Chart::new(
                &format!("{what}: bit speed against bit rotation"),
                "θ_bit (rad)",
                "ω_bit (rad/s)",
                vec![Series::new("", &d.theta_bit, &d.omega_bit)],
            ),
        ),
        (
            "fig2b-spectrum-deterministic",
            Chart {
                log_y: true,
                ..Chart::new(
                    &format!("{what}: spectrum of the bit speed"),
                    "f (Hz)",
                    "|ω̂_bit|",
                    vec![Series::new("", frequencies_hz, spectrum)],
                )
            },
        ),
    ]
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

/// The seed's figures 3–5: the Monte Carlo, L(δ) and the sample at δ_opt.
fn sampling_charts(result: &IdentificationResult) -> Vec<(&'static str, Chart)> {
    let f = &result.figures;
    let grid = grid_of(result);
    let names = grid_labels(&grid);
    let opt = grid_name(&grid, result.delta_opt);
    vec![
        (
            "fig3a-convergence",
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
                            let n: Vec<f64> =
                                (1..=r.conv_history.len()).map(|i| i as f64).collect();
                            let name = names
                                .get(i)
                                .cloned()
                                .unwrap_or_else(|| label(r.analysis.delta));
                            Series::new(format!("δ = {name}"), &n, &r.conv_history)
                        })
                        .collect(),
                )
            },
        ),
        ("fig3b-likelihood", likelihood_chart(result)),
        (
            "fig4a-realizations",
            Chart::new(
                &format!("Realizations of ω_bit at δ_opt = {opt}"),
                "t (s)",
                "ω_bit (rad/s)",
                f.sample_omega
                    .iter()
                    .enumerate()
                    .map(|(i, w)| Series::new(format!("realization {i}"), &f.time_decimated, w))
                    .collect(),
            ),
        ),
        (
            "fig4b-coefficient-of-variation",
            Chart::new(
                &format!("Coefficient of variation of ω_bit at δ_opt = {opt}"),
                "t (s)",
                "δ_W(t)",
                vec![Series::new(
                    "",
                    &f.time_decimated,
                    &f.coefficient_of_variation,
                )],
            ),
        ),
        (
            "fig5-spectrum-envelope",
            Chart {
                log_y: true,
                ..Chart::new(
                    &format!("Spectrum at δ_opt = {opt}: 90 % envelope"),
                    "f (Hz)",
                    "|ω̂_bit|",
                    vec![
                        Series::new("5 % quantile", &result.frequencies_hz, &f.spectrum_q05)
                            .dashed(),
                        Series::new("95 % quantile", &result.frequencies_hz, &f.spectrum_q95)
                            .dashed(),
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
            },
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::chart::assert_well_formed;
    use shared::identify::calibration::Method;

    #[test]
    fn phrases_and_picks() {
        assert_eq!(grouped(2400), "2 400");
        assert_eq!(grouped(999), "999");
        assert_eq!(grouped(1_234_567), "1 234 567");
        assert_eq!(percent(0.9), "90");
        assert_eq!(percent(0.683), "68.3");
        let grid: Vec<f64> = (1..=10).map(|k| f64::from(k) / 100.0).collect();
        let mut set = ConfidenceSet {
            level: 0.9,
            deltas: vec![0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.09],
            interval: Some([0.03, 0.09]),
            coverage: 0.91,
            pseudo_experiments: 2400,
            group_size: 1,
            method: Method::KeepBasis,
            ordering: Default::default(),
            folds: None,
            contiguous: true,
            note: None,
            delta_hat_interval: None,
            delta_hat_coverage: None,
        };
        assert_eq!(
            confidence_phrase(&set, &grid),
            "90 % confidence set 0.03 … 0.09"
        );
        set.deltas = vec![0.03, 0.04, 0.09];
        assert_eq!(
            confidence_phrase(&set, &grid),
            "90 % confidence set 0.03 … 0.09 (with gaps: {0.03, 0.04, 0.09})"
        );
        set.deltas = vec![0.06];
        set.interval = Some([0.06, 0.06]);
        assert_eq!(confidence_phrase(&set, &grid), "90 % confidence set {0.06}");
        set.deltas.clear();
        set.interval = None;
        assert_eq!(confidence_phrase(&set, &grid), "90 % confidence set empty");
        set.deltas = vec![0.02, 0.04, 0.06, 0.08, 0.1];
        set.interval = Some([0.02, 0.1]);
        assert_eq!(
            confidence_phrase(&set, &[0.02, 0.04, 0.06, 0.08, 0.1]),
            "90 % confidence set 0.02 … 0.10"
        );
        assert_eq!(grid_name(&grid, 0.1), "0.10");
        assert_eq!(grid_name(&grid, 0.055), "0.055");
        assert_eq!(around(5, 10), vec![4, 5, 6]);
        assert_eq!(around(0, 10), vec![0, 1, 2]);
        assert_eq!(around(9, 10), vec![7, 8, 9]);
        assert_eq!(around(1, 2), vec![0, 1]);
        assert_eq!(around(0, 1), vec![0]);
        assert_eq!(grid_labels(&[0.01, 0.1]), vec!["0.01", "0.10"]);
        assert_eq!(grid_labels(&[0.0, 0.25, 0.5]), vec!["0.00", "0.25", "0.50"]);
        assert_eq!(grid_labels(&[1e-9, 0.5]), vec!["1.0e-9", "0.5"]);
    }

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
