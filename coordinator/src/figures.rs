//! The seed's figures 1–5 from a result (docs/method.md §5), as self-contained SVG
//! line charts: no plotting crate, no fonts (the text is SVG `<text>`, drawn by the
//! viewer). `coordinator local` writes them next to `result.json`, with two of its own:
//! the calibration of δ_opt (confusion matrix, acceptance regions, confidence set) when
//! the result has one, and the per-component terms of L(δ) near δ_opt.

use std::fmt::Write;
use std::path::{Path, PathBuf};

use shared::identify::calibration::{CalibrationRow, ConfidenceSet, Method};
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
    /// Only whole numbers as x ticks (an index such as n_s or k).
    pub integer_x: bool,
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
    // A short legend gets room of its own above the data (a long one, such as a line per
    // grid δ, would squeeze the data: it is drawn over it).
    let legend_rows = chart.series.iter().filter(|s| !s.label.is_empty()).count();
    if (1..=5).contains(&legend_rows) {
        let legend_h = 16.0 * legend_rows as f64 + 14.0;
        y1 += (y1 - y0) * legend_h / (ph - legend_h);
    }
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
    for t in ticks(x0, x1)
        .into_iter()
        .filter(|t| !chart.integer_x || t.fract() == 0.0)
    {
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
        // A point that cannot be drawn (not finite, or ≤ 0 on a log axis) breaks the line:
        // it is left out, not bridged.
        let mut runs: Vec<Vec<String>> = vec![Vec::new()];
        for (&x, &y) in s.x.iter().zip(&s.y) {
            if x.is_finite() && y.is_finite() && (!chart.log_y || y > 0.0) {
                if let Some(run) = runs.last_mut() {
                    run.push(format!("{:.2},{:.2}", px(x), py(ty(y))));
                }
            } else if runs.last().is_some_and(|r| !r.is_empty()) {
                runs.push(Vec::new());
            }
        }
        let dash = if s.dashed {
            r#" stroke-dasharray="6 4""#
        } else {
            ""
        };
        for run in runs.iter().filter(|r| r.len() > 1) {
            let _ = writeln!(
                out,
                r#"<polyline fill="none" stroke="{color}" stroke-width="1.5"{dash} points="{}"/>"#,
                run.join(" ")
            );
        }
        if !chart.markers {
            // A lone drawable point between gaps: a dot, since a line needs two.
            for p in runs.iter().filter(|r| r.len() == 1).flatten() {
                let (x, y) = p.split_once(',').unwrap_or(("0", "0"));
                let _ = writeln!(out, r#"<circle cx="{x}" cy="{y}" r="1.5" fill="{color}"/>"#);
            }
        }
        if chart.markers {
            for p in runs.iter().flatten() {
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
        // Wide enough for the longest label (≈ 6.7 px a character at 12 px).
        let chars = labelled
            .iter()
            .map(|(_, s)| s.label.chars().count())
            .max()
            .unwrap_or(0);
        let width = (36.0 + 6.7 * chars as f64).clamp(164.0, pw - 12.0);
        let lx = LEFT + pw - width - 6.0 + 8.0;
        let _ = writeln!(
            out,
            r##"<rect x="{:.1}" y="{:.1}" width="{width:.1}" height="{:.1}" fill="white" fill-opacity="0.85" stroke="#ccc"/>"##,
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
        integer_x: false,
    }
}

/// ColorBrewer's sequential "Blues" (9 classes), light to dark.
const BLUES: [(u8, u8, u8); 9] = [
    (0xf7, 0xfb, 0xff),
    (0xde, 0xeb, 0xf7),
    (0xc6, 0xdb, 0xef),
    (0x9e, 0xca, 0xe1),
    (0x6b, 0xae, 0xd6),
    (0x42, 0x92, 0xc6),
    (0x21, 0x71, 0xb5),
    (0x08, 0x51, 0x9c),
    (0x08, 0x30, 0x6b),
];
/// Outline of an acceptance region, the observed δ_opt, the confidence set.
const ACCEPT: &str = "#ff7f0e";
const OBSERVED: &str = "#d62728";
const IN_SET: &str = "#2ca02c";

/// The colour of t ∈ [0, 1] on [`BLUES`], interpolated in RGB.
fn blues(t: f64) -> String {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (BLUES.len() - 1) as f64;
    let i = (x.floor() as usize).min(BLUES.len() - 2);
    let f = x - i as f64;
    let (a, b) = (BLUES[i], BLUES[i + 1]);
    let mix = |u: u8, v: u8| (f64::from(u) + (f64::from(v) - f64::from(u)) * f).round() as u8;
    format!(
        "#{:02x}{:02x}{:02x}",
        mix(a.0, b.0),
        mix(a.1, b.1),
        mix(a.2, b.2)
    )
}

/// A level as a percentage: 0.9 → "90", 0.683 → "68.3".
fn percent(level: f64) -> String {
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

/// The calibration of δ_opt as a heat map: the confusion matrix (row = true grid δ, from
/// the smallest at the bottom; column = δ_opt of its pseudo-experiments; colour = share
/// of the row), each row's acceptance region outlined, the observed δ_opt as a dashed
/// column line, and the rows of the confidence set marked on the y axis.
///
/// `rows` are the calibration rows in grid order (their δ are the columns too); a row
/// without pseudo-experiments draws no cells.
pub fn render_calibration(
    rows: &[CalibrationRow],
    set: Option<&ConfidenceSet>,
    delta_opt: f64,
) -> String {
    const CW: f64 = 760.0;
    const CH: f64 = 600.0;
    const HL: f64 = 112.0;
    const HT: f64 = 64.0;
    const S: f64 = 440.0;
    let grid: Vec<f64> = rows.iter().map(|r| r.delta).collect();
    let names = grid_labels(&grid);
    let n = grid.len();
    let cell = S / n.max(1) as f64;
    let col_x = |c: usize| HL + c as f64 * cell;
    let row_y = |r: usize| HT + S - (r + 1) as f64 * cell;
    let index_of = |v: f64| grid.iter().position(|&g| same(g, v));

    let fraction = |r: &CalibrationRow, c: usize| -> f64 {
        match r.counts.get(c) {
            Some(&k) if r.n > 0 => k as f64 / r.n as f64,
            _ => f64::NAN,
        }
    };
    let vmax = rows
        .iter()
        .flat_map(|r| (0..n).map(move |c| (r, c)))
        .map(|(r, c)| fraction(r, c))
        .filter(|f| f.is_finite())
        .fold(0.0f64, f64::max);
    // The top of the colour scale: the largest share, rounded up to 0.05 (0.01 below 0.05).
    let step = if vmax >= 0.05 { 0.05 } else { 0.01 };
    let vmax = if vmax > 0.0 {
        ((vmax / step - 1e-9).ceil() * step).min(1.0)
    } else {
        1.0
    };

    let mut out = String::new();
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{CW}" height="{CH}" viewBox="0 0 {CW} {CH}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(out, r#"<rect width="{CW}" height="{CH}" fill="white"/>"#);
    let title = match set {
        Some(s) => format!(
            "{}, coverage {} over {} pseudo-experiments",
            confidence_phrase(s, &grid),
            if s.coverage.is_finite() {
                format!("{:.2}", s.coverage)
            } else {
                "n/a".into()
            },
            grouped(s.pseudo_experiments)
        ),
        None => "Calibration of δ_opt".into(),
    };
    let _ = writeln!(
        out,
        r#"<text x="{}" y="24" text-anchor="middle" font-size="15">{}</text>"#,
        CW / 2.0,
        escape(&title)
    );
    let per_row: Vec<usize> = rows.iter().map(|r| r.n).collect();
    let uniform = per_row.windows(2).all(|w| w[0] == w[1]);
    let mut sub = String::from("Confusion matrix of δ_opt");
    if uniform && let Some(&k) = per_row.first() {
        let _ = write!(sub, ", {} pseudo-experiments per true δ", grouped(k));
    }
    if let Some(s) = set {
        let _ = write!(
            sub,
            "; {} germ{} left out each, {}",
            s.group_size,
            if s.group_size == 1 { "" } else { "s" },
            match s.method {
                Method::KeepBasis => "bases kept",
                Method::Refit => "densities refitted",
            }
        );
    }
    let _ = writeln!(
        out,
        r##"<text x="{}" y="42" text-anchor="middle" fill="#444">{}</text>"##,
        CW / 2.0,
        escape(&sub)
    );

    // The cells, with their share in per cent when there is room (written after the line of
    // the observed δ_opt, on a halo of their cell's colour).
    let text_size = (cell * 0.3).min(11.0);
    let mut shares = String::new();
    for (r, row) in rows.iter().enumerate() {
        for c in 0..n {
            let f = fraction(row, c);
            if !f.is_finite() {
                continue;
            }
            let t = f / vmax;
            let (x, y) = (col_x(c), row_y(r));
            let _ = writeln!(
                out,
                r##"<rect class="cell" x="{x:.2}" y="{y:.2}" width="{cell:.2}" height="{cell:.2}" fill="{}" stroke="#ffffff" stroke-width="0.5"/>"##,
                blues(t)
            );
            if cell >= 24.0 && row.counts[c] > 0 {
                let pct = f * 100.0;
                let text = if pct < 0.5 {
                    "&lt;1".to_string()
                } else {
                    format!("{pct:.0}")
                };
                let ink = if t > 0.55 { "#ffffff" } else { "#222222" };
                let _ = writeln!(
                    shares,
                    r#"<text x="{:.2}" y="{:.2}" text-anchor="middle" font-size="{text_size:.1}" fill="{ink}" stroke="{}" stroke-width="7" stroke-linejoin="round" paint-order="stroke">{text}</text>"#,
                    x + cell / 2.0,
                    y + cell / 2.0 + text_size * 0.35,
                    blues(t)
                );
            }
        }
    }
    let _ = writeln!(
        out,
        r##"<rect x="{HL}" y="{HT}" width="{S}" height="{S}" fill="none" stroke="#333"/>"##
    );

    // Acceptance regions: one outline per run of neighbouring columns, inset so that the
    // regions of neighbouring rows stay apart.
    for (r, row) in rows.iter().enumerate() {
        let mut cols: Vec<usize> = row.acceptance.iter().filter_map(|&d| index_of(d)).collect();
        cols.sort_unstable();
        cols.dedup();
        let mut k = 0;
        while k < cols.len() {
            let mut end = k;
            while end + 1 < cols.len() && cols[end + 1] == cols[end] + 1 {
                end += 1;
            }
            let inset = (cell * 0.06).min(2.0);
            let _ = writeln!(
                out,
                r#"<rect class="acceptance" x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="none" stroke="{ACCEPT}" stroke-width="2"/>"#,
                col_x(cols[k]) + inset,
                row_y(r) + inset,
                (cols[end] - cols[k] + 1) as f64 * cell - 2.0 * inset,
                cell - 2.0 * inset
            );
            k = end + 1;
        }
    }

    // The observed δ_opt: its column (or where it falls between two).
    let observed_x = if !delta_opt.is_finite() {
        None
    } else if let Some(c) = index_of(delta_opt) {
        Some(col_x(c) + cell / 2.0)
    } else {
        grid.windows(2).enumerate().find_map(|(c, w)| {
            (w[0] < delta_opt && delta_opt < w[1])
                .then(|| col_x(c) + cell / 2.0 + (delta_opt - w[0]) / (w[1] - w[0]) * cell)
        })
    };
    if let Some(x) = observed_x {
        let _ = writeln!(
            out,
            r#"<line class="observed" x1="{x:.2}" y1="{HT}" x2="{x:.2}" y2="{}" stroke="{OBSERVED}" stroke-width="2" stroke-dasharray="6 4"/>"#,
            HT + S
        );
        let _ = writeln!(
            out,
            r#"<polygon points="{:.2},{:.2} {:.2},{:.2} {x:.2},{:.2}" fill="{OBSERVED}"/>"#,
            x - 6.0,
            HT - 12.0,
            x + 6.0,
            HT - 12.0,
            HT - 2.0
        );
    }
    out.push_str(&shares);

    // The y axis: true δ, the confidence set as a bar beside the rows it holds.
    let in_set = |d: f64| set.is_some_and(|s| s.deltas.iter().any(|&m| same(m, d)));
    let y_every = (14.0 / cell).ceil().max(1.0) as usize;
    for (r, &d) in grid.iter().enumerate() {
        let y = row_y(r);
        if in_set(d) {
            let _ = writeln!(
                out,
                r#"<rect class="in-set" x="{:.2}" y="{:.2}" width="8" height="{:.2}" fill="{IN_SET}"/>"#,
                HL - 12.0,
                y + 0.5,
                cell - 1.0
            );
        }
        if r % y_every == 0 {
            let weight = if in_set(d) {
                r#" font-weight="bold""#
            } else {
                ""
            };
            let _ = writeln!(
                out,
                r#"<text x="{:.2}" y="{:.2}" text-anchor="end"{weight}>{}</text>"#,
                HL - 18.0,
                y + cell / 2.0 + 4.0,
                names[r]
            );
        }
        if !uniform {
            let _ = writeln!(
                out,
                r##"<text x="{:.2}" y="{:.2}" font-size="10" fill="#555">n = {}</text>"##,
                HL + S + 6.0,
                y + cell / 2.0 + 3.5,
                rows[r].n
            );
        }
    }
    let x_every = (40.0 / cell).ceil().max(1.0) as usize;
    for (c, name) in names.iter().enumerate().step_by(x_every) {
        let _ = writeln!(
            out,
            r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">{name}</text>"#,
            col_x(c) + cell / 2.0,
            HT + S + 16.0,
        );
    }
    let _ = writeln!(
        out,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">δ_opt of a pseudo-experiment</text>"#,
        HL + S / 2.0,
        HT + S + 38.0
    );
    let _ = writeln!(
        out,
        r#"<text x="24" y="{:.1}" text-anchor="middle" transform="rotate(-90 24 {:.1})">true δ</text>"#,
        HT + S / 2.0,
        HT + S / 2.0
    );

    // The colour bar.
    let bx = HL + S + 58.0;
    let _ = writeln!(
        out,
        r#"<defs><linearGradient id="blues" x1="0" y1="1" x2="0" y2="0">{}</linearGradient></defs>"#,
        (0..BLUES.len())
            .map(|k| {
                let t = k as f64 / (BLUES.len() - 1) as f64;
                format!(r#"<stop offset="{t:.3}" stop-color="{}"/>"#, blues(t))
            })
            .collect::<String>()
    );
    let _ = writeln!(
        out,
        r##"<rect x="{bx}" y="{HT}" width="16" height="{S}" fill="url(#blues)" stroke="#333"/>"##
    );
    for t in ticks(0.0, vmax) {
        let y = HT + S - t / vmax * S;
        let _ = writeln!(
            out,
            r##"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#333"/><text x="{:.1}" y="{:.1}">{}</text>"##,
            bx + 16.0,
            bx + 20.0,
            bx + 23.0,
            y + 4.0,
            label(t)
        );
    }
    let _ = writeln!(
        out,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" transform="rotate(-90 {:.1} {:.1})">share of the row (cells: %)</text>"#,
        CW - 22.0,
        HT + S / 2.0,
        CW - 22.0,
        HT + S / 2.0
    );

    // The legend.
    let ly = CH - 20.0;
    let level = set.map_or(String::new(), |s| format!(" ({} %)", percent(s.level)));
    let _ = writeln!(
        out,
        r#"<rect x="{HL}" y="{:.1}" width="20" height="12" fill="none" stroke="{ACCEPT}" stroke-width="2"/><text x="{:.1}" y="{ly:.1}">acceptance region{level}</text>"#,
        ly - 10.0,
        HL + 26.0
    );
    let ox = HL + 230.0;
    if observed_x.is_some() {
        let _ = writeln!(
            out,
            r#"<line x1="{ox:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{OBSERVED}" stroke-width="2" stroke-dasharray="6 4"/><text x="{:.1}" y="{ly:.1}">observed δ_opt = {}</text>"#,
            ly - 4.0,
            ox + 22.0,
            ly - 4.0,
            ox + 28.0,
            grid_name(&grid, delta_opt)
        );
    }
    if set.is_some() {
        let sx = HL + 440.0;
        let _ = writeln!(
            out,
            r#"<rect x="{sx:.1}" y="{:.1}" width="8" height="14" fill="{IN_SET}"/><text x="{:.1}" y="{ly:.1}">confidence set (bold δ)</text>"#,
            ly - 11.0,
            sx + 14.0
        );
    }
    out.push_str("</svg>\n");
    out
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
        ..chart(
            "Terms of L(δ) per principal component, at δ_opt and its neighbours",
            "k",
            "log10 p̂_Yk(y_k^exp)",
            series,
        )
    })
}

/// Write the figures of the seed (1–5) under `dir`, the calibration (when the result has
/// one) and the terms of L(δ); returns the files written.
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
            Chart {
                integer_x: true,
                ..chart(
                    "Monte Carlo convergence conv(n_s)",
                    "n_s",
                    "conv(n_s)",
                    result
                        .deltas
                        .iter()
                        .map(|r| {
                            let n: Vec<f64> =
                                (1..=r.conv_history.len()).map(|i| i as f64).collect();
                            Series::new(format!("δ = {}", r.analysis.delta), &n, &r.conv_history)
                        })
                        .collect(),
                )
            },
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
    if let Some(c) = likelihood_terms(result) {
        charts.push(("fig7-likelihood-terms.svg", c));
    }
    let mut written = Vec::with_capacity(charts.len() + 1);
    for (name, c) in charts.drain(..) {
        let path = dir.join(name);
        std::fs::write(&path, render(&c))?;
        written.push(path);
    }
    if let Some(rows) = &result.calibration {
        let path = dir.join("fig6-calibration.svg");
        std::fs::write(
            &path,
            render_calibration(rows, result.confidence_set.as_ref(), result.delta_opt),
        )?;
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
        // Without markers a gap breaks the line: [1, 2] | NaN | [4, 5] | inf | [7] (a dot).
        let gappy = render(&chart(
            "g",
            "x",
            "y",
            vec![Series::new(
                "",
                &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                &[1.0, 2.0, f64::NAN, 4.0, 5.0, f64::INFINITY, 7.0],
            )],
        ));
        assert_eq!(gappy.matches("<polyline").count(), 2);
        assert_eq!(gappy.matches("<circle").count(), 1);
        assert!(!gappy.contains("NaN") && !gappy.contains("inf"));
    }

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
        assert_eq!(blues(0.0), "#f7fbff");
        assert_eq!(blues(1.0), "#08306b");
        assert_eq!(blues(f64::NAN), "#f7fbff");
        assert_eq!(grid_labels(&[0.01, 0.1]), vec!["0.01", "0.10"]);
        assert_eq!(grid_labels(&[0.0, 0.25, 0.5]), vec!["0.00", "0.25", "0.50"]);
        assert_eq!(grid_labels(&[1e-9, 0.5]), vec!["1.0e-9", "0.5"]);
    }

    /// A realistic confusion matrix: grid 0.01 … 0.10, 300 pseudo-experiments per row,
    /// δ_opt spread as a normal of sd 0.025 around the true δ, the tails piled on the
    /// grid's edges; the observed δ_opt 0.06 at level 0.9.
    fn sample_calibration() -> (Vec<CalibrationRow>, ConfidenceSet) {
        use shared::identify::calibration::summarize;
        let grid: Vec<f64> = (1..=10).map(|k| f64::from(k) / 100.0).collect();
        let n = 300usize;
        let sd = 0.025;
        // Φ by the Abramowitz–Stegun 7.1.26 erf (ample for counts).
        let phi = |x: f64| {
            let z = x.abs() / std::f64::consts::SQRT_2;
            let t = 1.0 / (1.0 + 0.327_591_1 * z);
            let poly = t
                * (0.254_829_592
                    + t * (-0.284_496_736
                        + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
            let erf = 1.0 - poly * (-z * z).exp();
            if x >= 0.0 {
                0.5 * (1.0 + erf)
            } else {
                0.5 * (1.0 - erf)
            }
        };
        let optima: Vec<Vec<usize>> = grid
            .iter()
            .map(|&truth| {
                // Probability of each cell: the normal's mass over [midpoints], the tails
                // to the edge cells.
                let p: Vec<f64> = (0..grid.len())
                    .map(|c| {
                        let lo = if c == 0 {
                            0.0
                        } else {
                            phi(((grid[c - 1] + grid[c]) / 2.0 - truth) / sd)
                        };
                        let hi = if c + 1 == grid.len() {
                            1.0
                        } else {
                            phi(((grid[c] + grid[c + 1]) / 2.0 - truth) / sd)
                        };
                        hi - lo
                    })
                    .collect();
                // Counts by largest remainder, so that they add to n.
                let raw: Vec<f64> = p.iter().map(|q| q * n as f64).collect();
                let mut counts: Vec<usize> = raw.iter().map(|r| r.floor() as usize).collect();
                let mut order: Vec<usize> = (0..raw.len()).collect();
                order.sort_by(|&a, &b| {
                    (raw[b] - raw[b].floor()).total_cmp(&(raw[a] - raw[a].floor()))
                });
                let missing = n - counts.iter().sum::<usize>();
                for &c in order.iter().take(missing) {
                    counts[c] += 1;
                }
                counts
                    .iter()
                    .enumerate()
                    .flat_map(|(c, &k)| std::iter::repeat_n(c, k))
                    .collect()
            })
            .collect();
        summarize(&grid, &optima, 5, 0.9, 1, Method::KeepBasis)
    }

    /// Tags that open and close in pairs, no number that is not one.
    fn assert_well_formed(svg: &str) {
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert_eq!(svg.matches("<svg").count(), 1);
        assert_eq!(svg.matches("<text").count(), svg.matches("</text>").count());
        assert_eq!(svg.matches('<').count(), svg.matches('>').count());
        for bad in ["NaN", "inf", "=\"\""] {
            assert!(!svg.contains(bad), "{bad} in the SVG");
        }
    }

    #[test]
    fn calibration_heat_map() {
        let (rows, set) = sample_calibration();
        assert_eq!(rows.len(), 10);
        assert!(rows.iter().all(|r| r.n == 300));
        let svg = render_calibration(&rows, Some(&set), 0.06);
        assert_well_formed(&svg);
        assert_eq!(svg.matches(r#"class="cell""#).count(), 100);
        let title = format!(
            "{}, coverage {:.2} over 3 000 pseudo-experiments",
            confidence_phrase(&set, &rows.iter().map(|r| r.delta).collect::<Vec<_>>()),
            set.coverage
        );
        assert!(title.starts_with("90 % confidence set 0.0"), "{title}");
        assert!(svg.contains(&title), "{title}");
        assert!(svg.contains("300 pseudo-experiments per true δ"));
        assert!(svg.contains(">0.10</text>") && svg.contains(">0.01</text>"));
        // Every row's region is one run of columns here; the set's rows are marked.
        assert_eq!(svg.matches(r#"class="acceptance""#).count(), 10);
        assert!(!set.deltas.is_empty());
        assert_eq!(svg.matches(r#"class="in-set""#).count(), set.deltas.len());
        assert_eq!(svg.matches(r#"class="observed""#).count(), 1);
        // The observed line stands in the middle of column 0.06 (index 5 of 10).
        assert!(svg.contains(r#"x1="354.00""#));

        if let Some(dir) = std::env::var_os("DRILLID_FIGURE_DIR") {
            std::fs::write(std::path::Path::new(&dir).join("fig6.svg"), &svg)
                .expect("writing the sample figure");
        }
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

    /// A row without pseudo-experiments draws no cells, an empty set no bar, a δ_opt that
    /// is not finite no line.
    #[test]
    fn calibration_heat_map_leaves_out_what_cannot_be_drawn() {
        let (mut rows, mut set) = sample_calibration();
        rows[3].n = 0;
        rows[3].counts = vec![0; 10];
        set.deltas.clear();
        set.interval = None;
        set.coverage = f64::NAN;
        let svg = render_calibration(&rows, Some(&set), f64::NAN);
        assert_well_formed(&svg);
        assert_eq!(svg.matches(r#"class="cell""#).count(), 90);
        assert_eq!(svg.matches(r#"class="in-set""#).count(), 0);
        assert_eq!(svg.matches(r#"class="observed""#).count(), 0);
        assert!(svg.contains("90 % confidence set empty, coverage n/a"));
        // The per-row counts differ now: each row says its n.
        assert_eq!(svg.matches(">n = ").count(), 10);
        let bare = render_calibration(&[], None, 0.05);
        assert_well_formed(&bare);
        assert!(bare.contains("Calibration of δ_opt"));
    }
}
