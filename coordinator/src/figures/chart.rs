//! Line charts as self-contained SVG: the frame and its ticks (`Frame`, `axes`), the
//! series (`line`) and the legend (`legend`). No plotting crate and no fonts: text
//! is SVG `<text>`, drawn by the viewer, and every number is written with a fixed number
//! of decimals, so that a result gives the same bytes wherever it is rendered.
//!
//! What the charts of a result need beyond plain lines: a point that cannot be drawn
//! (NaN, ±∞, ≤ 0 on a log axis) breaks its line rather than being bridged; a family
//! of series in an order (one per grid δ) is coloured along a perceptual ramp, so that
//! colours never repeat; the legend holds at most [`MAX_LEGEND_ROWS`] rows, outside the
//! plot when it is long; a log axis has ticks at whole decades only; and a floor
//! ([`Chart::clip_below`]) keeps one far-off point from flattening the rest: the points
//! below it are marked on the bottom edge with their value.

use std::fmt::Write;

/// The canvas.
pub const W: f64 = 760.0;
pub const H: f64 = 440.0;
/// The margins of the plot area.
const LEFT: f64 = 78.0;
const RIGHT: f64 = 24.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 56.0;
/// The most rows a legend shows; beyond, the last says how many more there are.
pub const MAX_LEGEND_ROWS: usize = 12;
/// A legend of at most this many rows sits inside the plot, in room of its own above
/// the data; a longer one gets a column right of the plot.
const INSIDE_LEGEND_ROWS: usize = 5;
const ROW: f64 = 16.0;

/// Categorical colours (Tableau 10), for up to 10 series without an order.
const COLORS: [&str; 10] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];
/// Viridis at 0, 1/9, …, 1 (perceptually uniform, readable in grey and by most colour
/// blind readers): the ramp of ordered series and of more than 10 series.
const VIRIDIS: [(u8, u8, u8); 10] = [
    (0x44, 0x01, 0x54),
    (0x48, 0x28, 0x78),
    (0x3e, 0x4a, 0x89),
    (0x31, 0x68, 0x8e),
    (0x26, 0x82, 0x8e),
    (0x1f, 0x9e, 0x89),
    (0x35, 0xb7, 0x79),
    (0x6d, 0xcd, 0x59),
    (0xb4, 0xde, 0x2c),
    (0xfd, 0xe7, 0x25),
];
/// The ramp stops short of viridis' pale yellow end, too faint on white.
const RAMP_END: f64 = 0.85;
/// The confidence set's shade, the marked x line (δ_opt), the clipped points' marks.
const BAND: &str = "#2ca02c";
const X_LINE: &str = "#d62728";
const CLIPPED: &str = "#555555";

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

    pub fn dashed(mut self) -> Series {
        self.dashed = true;
        self
    }
}

/// Shaded x intervals with one legend label (the confidence set on the δ axis).
pub struct Bands {
    pub label: String,
    pub spans: Vec<(f64, f64)>,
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
    /// The series are one family in an order (one line per grid δ): coloured along a
    /// ramp, and a capped legend shows members spread over the family.
    pub ordered: bool,
    /// The bottom of the y axis: the points below it are not drawn where they are but
    /// marked on the bottom edge with their value, and lines to them leave the plot there.
    pub clip_below: Option<f64>,
    /// Shaded x intervals behind the data.
    pub bands: Option<Bands>,
    /// A dashed vertical line at x, with its legend label.
    pub x_line: Option<(f64, String)>,
    /// One unit is as long on both axes (an orbit, whose circle must look round): the
    /// shorter range widens about its middle.
    pub equal_aspect: bool,
}

impl Chart {
    /// A plain chart: linear axes, lines without markers.
    pub fn new(title: &str, x_label: &str, y_label: &str, series: Vec<Series>) -> Chart {
        Chart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series,
            log_y: false,
            markers: false,
            integer_x: false,
            ordered: false,
            clip_below: None,
            bands: None,
            x_line: None,
            equal_aspect: false,
        }
    }

    /// The colour of series `k`.
    fn color(&self, k: usize) -> String {
        let n = self.series.len();
        if !self.ordered && n <= COLORS.len() {
            return COLORS[k].to_string();
        }
        let t = if n > 1 {
            k as f64 / (n - 1) as f64
        } else {
            0.0
        };
        ramp(t * RAMP_END)
    }

    /// The points drawn where they are: drawable and not below the floor.
    fn kept(&self, x: f64, y: f64) -> bool {
        drawable(self.log_y, x, y) && self.clip_below.is_none_or(|f| y >= f)
    }

    /// Drawable points below the floor.
    fn clipped(&self, x: f64, y: f64) -> bool {
        drawable(self.log_y, x, y) && self.clip_below.is_some_and(|f| y < f)
    }
}

/// A point that can be drawn: finite, and > 0 on a log axis.
fn drawable(log_y: bool, x: f64, y: f64) -> bool {
    x.is_finite() && y.is_finite() && (!log_y || y > 0.0)
}

/// The colour of t ∈ [0, 1] on [`VIRIDIS`], interpolated in RGB.
fn ramp(t: f64) -> String {
    interpolate(&VIRIDIS, t)
}

/// The colour of t ∈ [0, 1] on a ramp of evenly spaced RGB stops, interpolated
/// linearly in RGB (a non-finite t is the first stop).
pub(super) fn interpolate(stops: &[(u8, u8, u8)], t: f64) -> String {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let mix = |u: u8, v: u8| (f64::from(u) + (f64::from(v) - f64::from(u)) * f).round() as u8;
    format!(
        "#{:02x}{:02x}{:02x}",
        mix(a.0, b.0),
        mix(a.1, b.1),
        mix(a.2, b.2)
    )
}

pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Round tick positions covering [lo, hi]: steps of 1, 2 or 5 × 10^k.
pub fn ticks(lo: f64, hi: f64) -> Vec<f64> {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return vec![lo];
    }
    let step = tick_step(span);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// The step of about 6 ticks over `span`, one size finer when that leaves fewer than 4.
fn tick_step(span: f64) -> f64 {
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let steps = [0.5, 1.0, 2.0, 5.0, 10.0].map(|m| m * mag);
    let k = (1..steps.len()).find(|&k| steps[k] >= raw).unwrap_or(4);
    if span / steps[k] < 3.0 {
        steps[k - 1]
    } else {
        steps[k]
    }
}

/// The exponents of the whole decades in [lo, hi] (log10 values) and whether each is
/// labelled: every one when they are at most 8, else every second, fifth, … so that at
/// most 8 are (the others still get a grid line).
pub fn decades(lo: f64, hi: f64) -> Vec<(i32, bool)> {
    if !(lo.is_finite() && hi.is_finite()) {
        return Vec::new();
    }
    let (first, last) = (lo.ceil() as i32, hi.floor() as i32);
    if last < first {
        return Vec::new();
    }
    let count = last - first + 1;
    let every = [1, 2, 5, 10, 20, 50, 100]
        .into_iter()
        .find(|e| count <= 8 * e)
        .unwrap_or(100);
    // Too many decades for a line each: only the labelled ones.
    (first..=last)
        .map(|k| (k, k.rem_euclid(every) == 0))
        .filter(|&(_, labelled)| labelled || count <= 40)
        .collect()
}

/// A decade's label: 1e-3, 1e0, 1e2.
pub fn decade_label(k: i32) -> String {
    format!("1e{k}")
}

/// A value in a sentence or beside a mark: "0" for zero, scientific beyond 1e4 or below
/// 1e-2, else up to 3 decimals.
pub fn label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e4 || v.abs() < 1e-2 {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// The labels of linear ticks: as many decimals as the step needs (0.001, 0.002 rather
/// than 1.0e-3), scientific with as many digits as the step needs beyond 1e5 or below a
/// step of 1e-4.
fn tick_labels(ticks: &[f64]) -> Vec<String> {
    let step = match ticks {
        [a, b, ..] => b - a,
        _ => return ticks.iter().map(|&t| label(t)).collect(),
    };
    let top = ticks.iter().fold(0.0f64, |m, t| m.max(t.abs()));
    let zero = |s: String| {
        if s.trim_start_matches('-')
            .chars()
            .all(|c| c == '0' || c == '.')
        {
            "0".to_string()
        } else {
            s
        }
    };
    if top >= 1e5 || step < 1e-4 {
        let digits = (top.log10().floor() - step.log10().floor()).max(0.0) as usize;
        ticks
            .iter()
            .map(|&t| {
                if t.abs() < step / 2.0 {
                    "0".into()
                } else {
                    format!("{t:.digits$e}")
                }
            })
            .collect()
    } else {
        let d = (-step.log10() - 1e-6).ceil().max(0.0) as usize;
        ticks.iter().map(|&t| zero(format!("{t:.d$}"))).collect()
    }
}

/// One row of a legend.
enum Entry {
    Series(usize),
    Bands,
    XLine,
    Clipped,
    More(usize),
}

/// What the legend shows and where.
struct Legend {
    rows: Vec<Entry>,
    /// In a column right of the plot (else inside it, top right).
    outside: bool,
    width: f64,
}

impl Legend {
    fn of(chart: &Chart) -> Legend {
        let mut rows = Vec::new();
        if chart.bands.as_ref().is_some_and(|b| !b.spans.is_empty()) {
            rows.push(Entry::Bands);
        }
        if chart.x_line.as_ref().is_some_and(|(x, _)| x.is_finite()) {
            rows.push(Entry::XLine);
        }
        let any_clipped = chart
            .series
            .iter()
            .any(|s| s.x.iter().zip(&s.y).any(|(&x, &y)| chart.clipped(x, y)));
        if any_clipped {
            rows.push(Entry::Clipped);
        }
        let labelled: Vec<usize> = (0..chart.series.len())
            .filter(|&k| !chart.series[k].label.is_empty())
            .collect();
        let room = MAX_LEGEND_ROWS - rows.len();
        if labelled.len() <= room {
            rows.extend(labelled.iter().map(|&k| Entry::Series(k)));
        } else {
            // room − 1 series, then "… and N more".
            let shown = room - 1;
            let picks: Vec<usize> = if chart.ordered && shown > 1 {
                // Spread over the family, its first and last included.
                (0..shown)
                    .map(|i| labelled[(i * (labelled.len() - 1) + (shown - 1) / 2) / (shown - 1)])
                    .collect()
            } else {
                labelled[..shown].to_vec()
            };
            rows.extend(picks.iter().map(|&k| Entry::Series(k)));
            rows.push(Entry::More(labelled.len() - shown));
        }
        // Wide enough for the longest label (≈ 6.7 px a character at 12 px).
        let chars = rows
            .iter()
            .map(|e| chart.entry_text(e).chars().count())
            .max()
            .unwrap_or(0);
        let outside = rows.len() > INSIDE_LEGEND_ROWS;
        let width = if outside {
            (36.0 + 6.7 * chars as f64).clamp(100.0, 240.0)
        } else {
            (36.0 + 6.7 * chars as f64).clamp(164.0, W - LEFT - RIGHT - 12.0)
        };
        Legend {
            rows,
            outside,
            width,
        }
    }
}

impl Chart {
    fn entry_text(&self, entry: &Entry) -> String {
        match entry {
            Entry::Series(k) => self.series[*k].label.clone(),
            Entry::Bands => self
                .bands
                .as_ref()
                .map_or(String::new(), |b| b.label.clone()),
            Entry::XLine => self.x_line.as_ref().map_or(String::new(), |l| l.1.clone()),
            Entry::Clipped => "below the axis (its value)".into(),
            Entry::More(n) => format!("… and {n} more"),
        }
    }
}

/// Where a chart's data lands: the data ranges (y in log10 on a log axis) and the plot
/// area's size.
struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    /// The plot area: width, height.
    pw: f64,
    ph: f64,
    log_y: bool,
}

impl Frame {
    /// The ranges of the points drawn where they are, padded (a log axis to whole
    /// decades, a floor exactly), with room above for a legend inside the plot.
    fn of(chart: &Chart, legend: &Legend) -> Frame {
        let pw = if legend.outside {
            W - LEFT - RIGHT - legend.width - 12.0
        } else {
            W - LEFT - RIGHT
        };
        let ph = H - TOP - BOTTOM;
        let ty = |y: f64| if chart.log_y { y.log10() } else { y };
        let points = chart
            .series
            .iter()
            .flat_map(|s| s.x.iter().zip(&s.y).map(|(&x, &y)| (x, y)));
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for (x, y) in points {
            if chart.kept(x, y) || chart.clipped(x, y) {
                (x0, x1) = (x0.min(x), x1.max(x));
            }
            if chart.kept(x, y) {
                (y0, y1) = (y0.min(ty(y)), y1.max(ty(y)));
            }
        }
        if !x0.is_finite() {
            (x0, x1) = (0.0, 1.0);
        }
        if x1 <= x0 {
            x1 = x0 + 1.0;
        }
        if chart.markers || chart.clip_below.is_some() {
            // Room for a whole marker, and its value, at either end.
            let pad = (x1 - x0) * 0.03;
            (x0, x1) = (x0 - pad, x1 + pad);
        }
        let floor = chart.clip_below.filter(|f| drawable(chart.log_y, 0.0, *f));
        if !y0.is_finite() {
            (y0, y1) = (0.0, 1.0);
        }
        if let Some(f) = floor {
            y0 = ty(f);
            y1 = y1.max(y0);
        }
        if chart.log_y {
            // Whole decades at both ends, so that at least two are labelled.
            if floor.is_none() {
                y0 = y0.floor();
            }
            y1 = y1.ceil();
            if y1 <= y0 {
                y1 = y0.floor() + 1.0;
            }
        } else if y1 <= y0 {
            let pad = y0.abs().max(1.0) * 0.05;
            (y0, y1) = (y0 - pad, y1 + pad);
        } else {
            let pad = (y1 - y0) * 0.05;
            if floor.is_none() {
                y0 -= pad;
            }
            y1 += pad;
        }
        // A legend inside the plot gets room of its own above the data.
        if !legend.outside && !legend.rows.is_empty() {
            let legend_h = ROW * legend.rows.len() as f64 + 14.0;
            y1 += (y1 - y0) * legend_h / (ph - legend_h);
        }
        if chart.equal_aspect && !chart.log_y {
            let scale = ((x1 - x0) / pw).max((y1 - y0) / ph);
            let widen = |lo: f64, hi: f64, px: f64| {
                let (mid, half) = (0.5 * (lo + hi), 0.5 * scale * px);
                (mid - half, mid + half)
            };
            (x0, x1) = widen(x0, x1, pw);
            (y0, y1) = widen(y0, y1, ph);
        }
        Frame {
            x0,
            x1,
            y0,
            y1,
            pw,
            ph,
            log_y: chart.log_y,
        }
    }

    /// y on the axis' scale.
    fn ty(&self, y: f64) -> f64 {
        if self.log_y { y.log10() } else { y }
    }

    fn px(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0) * self.pw
    }

    /// Of a y on the axis' scale.
    fn py(&self, y: f64) -> f64 {
        TOP + self.ph - (y - self.y0) / (self.y1 - self.y0) * self.ph
    }

    fn bottom(&self) -> f64 {
        TOP + self.ph
    }
}

/// The chart as an SVG document.
pub fn render(chart: &Chart) -> String {
    let legend_layout = Legend::of(chart);
    let frame = Frame::of(chart, &legend_layout);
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
    if chart.clip_below.is_some() {
        // Lines to a point below the floor leave the plot at its bottom edge.
        let _ = writeln!(
            out,
            r#"<defs><clipPath id="plot-area"><rect x="{LEFT}" y="{TOP}" width="{:.2}" height="{:.2}"/></clipPath></defs>"#,
            frame.pw, frame.ph
        );
    }
    bands(&mut out, chart, &frame);
    axes(&mut out, chart, &frame);
    x_line(&mut out, chart, &frame);
    for (k, s) in chart.series.iter().enumerate() {
        line(&mut out, chart, &frame, &chart.color(k), s);
    }
    legend(&mut out, chart, &frame, &legend_layout);
    out.push_str("</svg>\n");
    out
}

/// The shaded intervals, within the x range.
fn bands(out: &mut String, chart: &Chart, frame: &Frame) {
    let Some(b) = &chart.bands else { return };
    for &(from, to) in &b.spans {
        let (a, z) = (from.max(frame.x0), to.min(frame.x1));
        if !(a.is_finite() && z.is_finite() && z > a) {
            continue;
        }
        let _ = writeln!(
            out,
            r#"<rect class="band" x="{:.2}" y="{TOP}" width="{:.2}" height="{:.2}" fill="{BAND}" fill-opacity="0.12"/>"#,
            frame.px(a),
            frame.px(z) - frame.px(a),
            frame.ph
        );
    }
}

/// The marked x (δ_opt): a dashed vertical line.
fn x_line(out: &mut String, chart: &Chart, frame: &Frame) {
    let Some((x, _)) = &chart.x_line else { return };
    if !(x.is_finite() && *x >= frame.x0 && *x <= frame.x1) {
        return;
    }
    let px = frame.px(*x);
    let _ = writeln!(
        out,
        r#"<line class="x-line" x1="{px:.2}" y1="{TOP}" x2="{px:.2}" y2="{:.2}" stroke="{X_LINE}" stroke-width="1.5" stroke-dasharray="6 4"/>"#,
        frame.bottom()
    );
}

/// The grid lines with their ticks, the plot's frame and the axis labels.
fn axes(out: &mut String, chart: &Chart, frame: &Frame) {
    let (pw, ph) = (frame.pw, frame.ph);
    let xt: Vec<f64> = ticks(frame.x0, frame.x1)
        .into_iter()
        .filter(|t| !chart.integer_x || t.fract() == 0.0)
        .collect();
    for (t, text) in xt.iter().zip(tick_labels(&xt)) {
        let x = frame.px(*t);
        let _ = writeln!(
            out,
            r##"<line x1="{x:.1}" y1="{TOP}" x2="{x:.1}" y2="{:.1}" stroke="#e6e6e6"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{text}</text>"##,
            TOP + ph,
            TOP + ph + 16.0,
        );
    }
    let yt: Vec<(f64, String)> = if chart.log_y {
        decades(frame.y0, frame.y1)
            .into_iter()
            .map(|(k, labelled)| {
                let text = if labelled {
                    decade_label(k)
                } else {
                    String::new()
                };
                (f64::from(k), text)
            })
            .collect()
    } else {
        let t = ticks(frame.y0, frame.y1);
        let labels = tick_labels(&t);
        t.into_iter().zip(labels).collect()
    };
    for (t, text) in yt {
        let y = frame.py(t);
        if text.is_empty() {
            let _ = writeln!(
                out,
                r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#eeeeee"/>"##,
                LEFT + pw
            );
            continue;
        }
        let _ = writeln!(
            out,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e6e6e6"/><text class="y-tick" x="{:.1}" y="{:.1}" text-anchor="end">{text}</text>"##,
            LEFT + pw,
            LEFT - 6.0,
            y + 4.0,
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
}

/// A clipped point's value beside its mark: whole numbers from 100 on.
fn clipped_value(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else {
        label(v)
    }
}

/// One series: a polyline per run of drawable points, its markers (or a dot for a lone
/// point between gaps), and a triangle on the bottom edge for each point below the floor.
fn line(out: &mut String, chart: &Chart, frame: &Frame, color: &str, s: &Series) {
    // A point that cannot be drawn (not finite, or ≤ 0 on a log axis) breaks the line:
    // it is left out, not bridged. A point below the floor stays in the line, which the
    // clip path cuts at the bottom edge.
    let mut runs: Vec<Vec<(f64, f64, bool)>> = vec![Vec::new()];
    for (&x, &y) in s.x.iter().zip(&s.y) {
        if drawable(chart.log_y, x, y) {
            if let Some(run) = runs.last_mut() {
                run.push((frame.px(x), frame.py(frame.ty(y)), chart.kept(x, y)));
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
    let clip = if chart.clip_below.is_some() {
        r#" clip-path="url(#plot-area)""#
    } else {
        ""
    };
    for run in runs.iter().filter(|r| r.len() > 1) {
        let points: Vec<String> = run
            .iter()
            .map(|(x, y, _)| format!("{x:.2},{y:.2}"))
            .collect();
        let _ = writeln!(
            out,
            r#"<polyline fill="none" stroke="{color}" stroke-width="1.5"{dash}{clip} points="{}"/>"#,
            points.join(" ")
        );
    }
    let radius = if chart.markers { 3.0 } else { 1.5 };
    for run in &runs {
        // Every kept point with markers; without, a lone one (a line needs two).
        if !chart.markers && run.len() != 1 {
            continue;
        }
        for &(x, y, _) in run.iter().filter(|p| p.2) {
            let _ = writeln!(
                out,
                r#"<circle cx="{x:.2}" cy="{y:.2}" r="{radius}" fill="{color}"/>"#
            );
        }
    }
    let bottom = frame.bottom();
    for (&x, &y) in s.x.iter().zip(&s.y) {
        if !chart.clipped(x, y) {
            continue;
        }
        let px = frame.px(x);
        // The value beside its mark, kept inside the plot near either edge.
        let (tx, anchor) = if px - LEFT < 24.0 {
            (px - 6.0, "start")
        } else if LEFT + frame.pw - px < 24.0 {
            (px + 6.0, "end")
        } else {
            (px, "middle")
        };
        let _ = writeln!(
            out,
            r#"<polygon class="clipped" points="{:.2},{:.2} {:.2},{:.2} {px:.2},{:.2}" fill="{CLIPPED}"/><text x="{tx:.2}" y="{:.2}" text-anchor="{anchor}" font-size="10" fill="{CLIPPED}">{}</text>"#,
            px - 6.0,
            bottom - 11.0,
            px + 6.0,
            bottom - 11.0,
            bottom - 1.0,
            bottom - 14.0,
            clipped_value(y)
        );
    }
}

/// The legend: top right inside the plot when short, in its own column right of the
/// plot when long; at most [`MAX_LEGEND_ROWS`] rows.
fn legend(out: &mut String, chart: &Chart, frame: &Frame, layout: &Legend) {
    if layout.rows.is_empty() {
        return;
    }
    let width = layout.width;
    let lx = if layout.outside {
        W - RIGHT - width + 8.0
    } else {
        LEFT + frame.pw - width - 6.0 + 8.0
    };
    let _ = writeln!(
        out,
        r##"<rect class="legend" x="{:.1}" y="{:.1}" width="{width:.1}" height="{:.1}" fill="white" fill-opacity="0.85" stroke="#ccc"/>"##,
        lx - 8.0,
        TOP + 4.0,
        ROW * layout.rows.len() as f64 + 6.0
    );
    for (row, entry) in layout.rows.iter().enumerate() {
        let ly = TOP + 18.0 + ROW * row as f64;
        let glyph = match entry {
            Entry::Series(k) => {
                let dash = if chart.series[*k].dashed {
                    r#" stroke-dasharray="6 4""#
                } else {
                    ""
                };
                format!(
                    r#"<line x1="{lx:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}" stroke-width="2"{dash}/>"#,
                    ly - 4.0,
                    lx + 22.0,
                    ly - 4.0,
                    chart.color(*k)
                )
            }
            Entry::Bands => format!(
                r#"<rect x="{lx:.1}" y="{:.1}" width="22" height="10" fill="{BAND}" fill-opacity="0.25"/>"#,
                ly - 9.0
            ),
            Entry::XLine => format!(
                r#"<line x1="{lx:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{X_LINE}" stroke-width="1.5" stroke-dasharray="6 4"/>"#,
                ly - 4.0,
                lx + 22.0,
                ly - 4.0
            ),
            Entry::Clipped => format!(
                r#"<polygon points="{:.1},{:.1} {:.1},{:.1} {:.1},{:.1}" fill="{CLIPPED}"/>"#,
                lx + 5.0,
                ly - 9.0,
                lx + 17.0,
                ly - 9.0,
                lx + 11.0,
                ly + 1.0
            ),
            Entry::More(_) => String::new(),
        };
        let class = if matches!(entry, Entry::More(_)) {
            r#" class="legend-more""#
        } else {
            r#" class="legend-entry""#
        };
        let _ = writeln!(
            out,
            r#"{glyph}<text{class} x="{:.1}" y="{ly:.1}">{}</text>"#,
            lx + 28.0,
            escape(&chart.entry_text(entry))
        );
    }
}

/// Tags that open and close in pairs, no number that is not one.
#[cfg(test)]
pub(crate) fn assert_well_formed(svg: &str) {
    assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
    assert_eq!(svg.matches("<svg").count(), 1);
    assert_eq!(svg.matches("<text").count(), svg.matches("</text>").count());
    assert_eq!(svg.matches('<').count(), svg.matches('>').count());
    for bad in ["NaN", "inf", "=\"\""] {
        assert!(!svg.contains(bad), "{bad} in the SVG");
    }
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
        assert_eq!(
            tick_labels(&ticks(0.0, 1.0)),
            vec!["0", "0.2", "0.4", "0.6", "0.8", "1.0"]
        );
        assert_eq!(
            tick_labels(&[0.001, 0.002, 0.003]),
            vec!["0.001", "0.002", "0.003"]
        );
        assert_eq!(
            tick_labels(&[-4000.0, -2000.0, 0.0]),
            vec!["-4000", "-2000", "0"]
        );
        assert_eq!(
            tick_labels(&[0.0, 1e5, 2e5, 3e5]),
            vec!["0", "1e5", "2e5", "3e5"]
        );
        assert_eq!(tick_labels(&[2.0e5, 2.5e5]), vec!["2.0e5", "2.5e5"]);
    }

    #[test]
    fn decades_are_whole_and_at_most_eight() {
        let labelled = |lo, hi| -> Vec<i32> {
            decades(lo, hi)
                .into_iter()
                .filter(|d| d.1)
                .map(|d| d.0)
                .collect()
        };
        assert_eq!(labelled(-2.5, 0.3), vec![-2, -1, 0]);
        assert_eq!(labelled(-0.7, -0.2), Vec::<i32>::new());
        assert_eq!(labelled(-3.0, 12.0), vec![-2, 0, 2, 4, 6, 8, 10, 12]);
        assert_eq!(decades(-3.0, 12.0).len(), 16, "a grid line at every decade");
        assert!(labelled(-300.0, 300.0).len() <= 8);
        assert!(decades(-300.0, 300.0).len() <= 8);
        assert_eq!(decade_label(-3), "1e-3");
    }

    #[test]
    fn renders_lines_and_skips_what_cannot_be_drawn() {
        let c = Chart {
            log_y: true,
            markers: true,
            ..Chart::new(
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
        assert_well_formed(&svg);
        assert!(svg.contains("t &lt;1&gt;"));
        assert_eq!(
            svg.matches("<circle").count(),
            2,
            "NaN and y ≤ 0 are left out on a log axis"
        );
        let empty = render(&Chart::new("e", "x", "y", vec![]));
        assert!(empty.contains("</svg>"));
        // Without markers a gap breaks the line: [1, 2] | NaN | [4, 5] | inf | [7] (a dot).
        let gappy = render(&Chart::new(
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
    fn ordered_and_many_series_never_share_a_colour() {
        let x = [0.0, 1.0];
        let many = |n: usize, ordered: bool| Chart {
            ordered,
            ..Chart::new(
                "c",
                "x",
                "y",
                (0..n)
                    .map(|k| Series::new(format!("s{k}"), &x, &[k as f64, k as f64]))
                    .collect(),
            )
        };
        for (n, ordered) in [(3, true), (10, true), (11, false), (40, true)] {
            let c = many(n, ordered);
            let colors: std::collections::BTreeSet<String> = (0..n).map(|k| c.color(k)).collect();
            assert_eq!(colors.len(), n, "{n} series, ordered {ordered}");
        }
        assert_eq!(many(3, false).color(0), COLORS[0]);
        assert_eq!(ramp(0.0), "#440154");
        assert_eq!(ramp(1.0), "#fde725");
    }
}
