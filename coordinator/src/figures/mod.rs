//! The figures of a result (docs/result.md), as SVG: the seed's figures 1–5
//! (docs/method.md §5), the calibration of δ_opt (confusion matrix, acceptance regions,
//! confidence set) when the result has one, and the per-component terms of L(δ) near
//! δ_opt, which the README asks users to read beside δ_opt.
//!
//! One renderer for every way to get them — `coordinator local`, `coordinator figures
//! RESULT.json` and `GET /v1/jobs/{id}/figures/{name}.svg` (docs/api.md) — and it is a
//! pure function of the result, so the three give the same bytes.
//!
//! `coordinator figures --png` also rasterizes them ([`png`]), with one embedded font.
//!
//! The SVG is written by hand ([`chart`], [`calibration`]) rather than by a plotting
//! crate: the defects a result's figures must avoid (a NaN bridged by a line, a legend
//! of 200 δ, a point at −46 000 flattening the curve) are decided by code of our own
//! either way, and the output stays a few kB of text whose bytes we control.

pub mod calibration;
pub mod chart;
pub mod command;
mod labels;
pub mod lateral;
pub mod png;
mod sampling;

use std::path::{Path, PathBuf};

use shared::identification::{FIGURE_DECIMATION, IdentificationResult};
use shared::model::realization::{Record, RunFile};
use shared::stats::calibration::{CalibrationRow, ConfidenceSet};

pub use calibration::render_calibration;
use chart::label;
pub use chart::{Bands, Chart, MAX_LEGEND_ROWS, Series, render};
use labels::grid_of;
pub use labels::{confidence_phrase, grid_name, grouped, percent};
use sampling::{likelihood_terms, sampling_charts};

/// One figure of a result: its name (the file is `NAME.svg`), a title for a list of
/// figures, and what it draws.
pub struct Figure<'a> {
    /// The figure's name: its file is `NAME.svg` (e.g. `fig6-calibration`).
    pub name: &'static str,
    /// Its title, for a list of figures.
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

#[cfg(test)]
mod tests {
    use super::labels::grid_labels;
    use super::sampling::around;
    use super::*;
    use shared::stats::calibration::Method;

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
}
