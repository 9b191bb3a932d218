//! The seed's figures 1–5 from a result (identification.md §5), as self-contained SVG
//! line charts: no plotting crate, no fonts (the text is SVG `<text>`, drawn by the
//! viewer). `coordinator local` writes them next to `result.json`.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use shared::identify::procedure::IdentificationResult;

const W: f64 = 760.0;
const H: f64 = 440.0;
const LEFT: f64 = 78.0;
const RIGHT: f64 = 24.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 56.0;
const COLORS: [&str; 10] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];

/// One line of a chart.
pub struct Series {
    pub label: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub dashed: bool,
}

impl Series {
    pub fn new(label: impl Into<String>, x: &[f64], y: &[f64]) -> Series {
        Series {
            label: label.into(),
            x: x.to_vec(),
            y: y.to_vec(),
            dashed: false,
        }
    }

    fn dashed(mut self) -> Series {
        self.dashed = true;
        self
    }
}

pub struct Chart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Logarithmic y axis (values ≤ 0 are left out).
    pub log_y: bool,
    /// Mark the points (for short series such as L(δ)).
    pub markers: bool,
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Round tick positions covering [lo, hi]: steps of 1, 2 or 5 × 10^k.
fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return vec![lo];
    }
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

fn label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e4 || v.abs() < 1e-2 {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// The chart as an SVG document.
pub fn render(chart: &Chart) -> String {
    let ty = |y: f64| if chart.log_y { y.log10() } else { y };
    let points: Vec<(f64, f64)> = chart
        .series
        .iter()
        .flat_map(|s| s.x.iter().zip(&s.y).map(|(&x, &y)| (x, y)))
        .filter(|(x, y)| x.is_finite() && y.is_finite() && (!chart.log_y || *y > 0.0))
        .map(|(x, y)| (x, ty(y)))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = points.iter().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(a, b, c, d), &(x, y)| (a.min(x), b.max(x), c.min(y), d.max(y)),
    );
    if points.is_empty() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        let pad = y0.abs().max(1.0) * 0.05;
        (y0, y1) = (y0 - pad, y1 + pad);
    } else {
        let pad = (y1 - y0) * 0.05;
        (y0, y1) = (y0 - pad, y1 + pad);
    }
    let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
    let px = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
    let py = |y: f64| TOP + ph - (y - y0) / (y1 - y0) * ph;

    let mut out = String::new();
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(out, r#"<rect width="{W}" height="{H}" fill="white"/>"#);
    let _ = writeln!(
        out,
        r#"<text x="{}" y="24" text-anchor="middle" font-size="15">{}</text>"#,
        W / 2.0,
        escape(&chart.title)
    );
    for t in ticks(x0, x1) {
        let x = px(t);
        let _ = writeln!(
            out,
            r##"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="#e6e6e6"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            TOP + ph,
            TOP + ph + 16.0,
            label(t)
        );
    }
    for t in ticks(y0, y1) {
        let y = py(t);
        let text = if chart.log_y {
            format!("1e{}", label(t))
        } else {
            label(t)
        };
        let _ = writeln!(
            out,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e6e6e6"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            LEFT + pw,
            LEFT - 6.0,
            y + 4.0,
            text
        );
    }
    let _ = writeln!(
        out,
        r##"<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#333"/>"##
    );
    let _ = writeln!(
        out,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        LEFT + pw / 2.0,
        H - 14.0,
        escape(&chart.x_label)
    );
    let _ = writeln!(
        out,
        r#"<text x="18" y="{:.1}" text-anchor="middle" transform="rotate(-90 18 {:.1})">{}</text>"#,
        TOP + ph / 2.0,
        TOP + ph / 2.0,
        escape(&chart.y_label)
    );
    for (k, s) in chart.series.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        let pts: Vec<String> =
            s.x.iter()
                .zip(&s.y)
                .filter(|(x, y)| x.is_finite() && y.is_finite() && (!chart.log_y || **y > 0.0))
                .map(|(&x, &y)| format!("{:.2},{:.2}", px(x), py(ty(y))))
                .collect();
        let dash = if s.dashed {
            r#" stroke-dasharray="6 4""#
        } else {
            ""
        };
        let _ = writeln!(
            out,
            r#"<polyline fill="none" stroke="{color}" stroke-width="1.5"{dash} points="{}"/>"#,
            pts.join(" ")
        );
        if chart.markers {
            for p in &pts {
                let (x, y) = p.split_once(',').unwrap_or(("0", "0"));
                let _ = writeln!(out, r#"<circle cx="{x}" cy="{y}" r="3" fill="{color}"/>"#);
            }
        }
    }
    let labelled: Vec<(usize, &Series)> = chart
        .series
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.label.is_empty())
        .collect();
    if !labelled.is_empty() {
        let lx = LEFT + pw - 170.0;
        let _ = writeln!(
            out,
            r##"<rect x="{:.1}" y="{:.1}" width="164" height="{:.1}" fill="white" fill-opacity="0.85" stroke="#ccc"/>"##,
            lx - 8.0,
            TOP + 4.0,
            16.0 * labelled.len() as f64 + 6.0
        );
        for (row, (k, s)) in labelled.iter().enumerate() {
            let color = COLORS[k % COLORS.len()];
            let dash = if s.dashed {
                r#" stroke-dasharray="6 4""#
            } else {
                ""
            };
            let ly = TOP + 18.0 + 16.0 * row as f64;
            let _ = writeln!(
                out,
                r#"<line x1="{lx:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{color}" stroke-width="2"{dash}/><text x="{:.1}" y="{ly:.1}">{}</text>"#,
                ly - 4.0,
                lx + 22.0,
                ly - 4.0,
                lx + 28.0,
                escape(&s.label)
            );
        }
    }
    out.push_str("</svg>\n");
    out
}

fn chart(title: &str, x_label: &str, y_label: &str, series: Vec<Series>) -> Chart {
    Chart {
        title: title.into(),
        x_label: x_label.into(),
        y_label: y_label.into(),
        series,
        log_y: false,
        markers: false,
    }
}

/// Write the figures of the seed (1–5) under `dir`; returns the files written.
pub fn write_all(result: &IdentificationResult, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let f = &result.figures;
    let d = &f.deterministic;
    let mut charts = vec![
        (
            "fig1a-bit-displacement.svg",
            chart(
                "Deterministic: axial displacement of the bit",
                "t (s)",
                "u_bit (m)",
                vec![Series::new("", &d.time, &d.bit_displacement)],
            ),
        ),
        (
            "fig1b-axial-speed.svg",
            chart(
                "Deterministic: axial speed",
                "t (s)",
                "speed (m/s)",
                vec![
                    Series::new("bit", &d.time, &d.bit_speed),
                    Series::new("observation point", &d.time, &d.speed_at_observe).dashed(),
                ],
            ),
        ),
        (
            "fig2a-bit-rotation-speed.svg",
            chart(
                "Deterministic: bit speed against bit rotation",
                "θ_bit (rad)",
                "ω_bit (rad/s)",
                vec![Series::new("", &d.theta_bit, &d.omega_bit)],
            ),
        ),
        (
            "fig2b-spectrum-deterministic.svg",
            Chart {
                log_y: true,
                ..chart(
                    "Deterministic: spectrum of the bit speed",
                    "f (Hz)",
                    "|ω̂_bit|",
                    vec![Series::new(
                        "",
                        &result.frequencies_hz,
                        &f.deterministic_spectrum,
                    )],
                )
            },
        ),
        (
            "fig3a-convergence.svg",
            chart(
                "Monte Carlo convergence conv(n_s)",
                "n_s",
                "conv(n_s)",
                result
                    .deltas
                    .iter()
                    .map(|r| {
                        let n: Vec<f64> = (1..=r.conv_history.len()).map(|i| i as f64).collect();
                        Series::new(format!("δ = {}", r.analysis.delta), &n, &r.conv_history)
                    })
                    .collect(),
            ),
        ),
        (
            "fig3b-likelihood.svg",
            Chart {
                markers: true,
                ..chart(
                    &format!("Log-likelihood L(δ); δ_opt = {}", result.delta_opt),
                    "δ",
                    "L(δ)",
                    vec![Series::new(
                        "",
                        &result.curve.iter().map(|p| p.delta).collect::<Vec<_>>(),
                        &result
                            .curve
                            .iter()
                            .map(|p| p.log_likelihood)
                            .collect::<Vec<_>>(),
                    )],
                )
            },
        ),
        (
            "fig4a-realizations.svg",
            chart(
                &format!("Realizations of ω_bit at δ_opt = {}", result.delta_opt),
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
            "fig4b-coefficient-of-variation.svg",
            chart(
                &format!(
                    "Coefficient of variation of ω_bit at δ_opt = {}",
                    result.delta_opt
                ),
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
            "fig5-spectrum-envelope.svg",
            Chart {
                log_y: true,
                ..chart(
                    &format!("Spectrum at δ_opt = {}: 90 % envelope", result.delta_opt),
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
    ];
    let mut written = Vec::with_capacity(charts.len());
    for (name, c) in charts.drain(..) {
        let path = dir.join(name);
        std::fs::write(&path, render(&c))?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(
            ticks(0.0, 1.0),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        assert!(ticks(-3.0, 250.0).iter().all(|t| *t >= -3.0 && *t <= 250.0));
        assert_eq!(ticks(5.0, 5.0), vec![5.0]);
    }

    #[test]
    fn renders_lines_and_skips_what_cannot_be_drawn() {
        let c = Chart {
            log_y: true,
            markers: true,
            ..chart(
                "t <1>",
                "x",
                "y",
                vec![Series::new(
                    "a",
                    &[0.0, 1.0, 2.0, 3.0],
                    &[1.0, f64::NAN, -1.0, 10.0],
                )],
            )
        };
        let svg = render(&c);
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert!(svg.contains("t &lt;1&gt;"));
        assert_eq!(
            svg.matches("<circle").count(),
            2,
            "NaN and y ≤ 0 are left out on a log axis"
        );
        let empty = render(&chart("e", "x", "y", vec![]));
        assert!(empty.contains("</svg>"));
    }
}
