//! What a chart is ([`Chart`], [`Series`], [`Bands`]), the canvas' size and margins, and
//! the colours: what every part of the drawing reads.

/// The canvas.
pub const W: f64 = 760.0;
/// The canvas' height (px); [`W`] is its width (px).
pub const H: f64 = 440.0;
/// The margins of the plot area.
pub(super) const LEFT: f64 = 78.0;
pub(super) const RIGHT: f64 = 24.0;
pub(super) const TOP: f64 = 40.0;
pub(super) const BOTTOM: f64 = 56.0;
/// The most rows a legend shows; beyond, the last says how many more there are.
pub const MAX_LEGEND_ROWS: usize = 12;
/// A legend of at most this many rows sits inside the plot, in room of its own above
/// the data; a longer one gets a column right of the plot.
pub(super) const INSIDE_LEGEND_ROWS: usize = 5;
pub(super) const ROW: f64 = 16.0;

/// Categorical colours (Tableau 10), for up to 10 series without an order.
pub(super) const COLORS: [&str; 10] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
    "#bcbd22", "#17becf",
];
/// Viridis at 0, 1/9, …, 1 (perceptually uniform, readable in grey and by most colour
/// blind readers): the ramp of ordered series and of more than 10 series.
pub(super) const VIRIDIS: [(u8, u8, u8); 10] = [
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
pub(super) const RAMP_END: f64 = 0.85;
/// The confidence set's shade, the marked x line (δ_opt), the clipped points' marks.
pub(super) const BAND: &str = "#2ca02c";
pub(super) const X_LINE: &str = "#d62728";
pub(super) const CLIPPED: &str = "#555555";

/// One line of a chart.
pub struct Series {
    /// The legend's text for the line.
    pub label: String,
    /// The x values of its points.
    pub x: Vec<f64>,
    /// The y values of its points, one per x (a non-finite one breaks the line).
    pub y: Vec<f64>,
    /// Draw the line dashed.
    pub dashed: bool,
}

impl Series {
    /// A solid line through the points (`x[i]`, `y[i]`), labelled `label`.
    pub fn new(label: impl Into<String>, x: &[f64], y: &[f64]) -> Series {
        Series {
            label: label.into(),
            x: x.to_vec(),
            y: y.to_vec(),
            dashed: false,
        }
    }

    /// The same line, dashed.
    pub fn dashed(mut self) -> Series {
        self.dashed = true;
        self
    }
}

/// Shaded x intervals with one legend label (the confidence set on the δ axis).
pub struct Bands {
    /// The legend's text for the intervals.
    pub label: String,
    /// The intervals, as (low, high) in x units.
    pub spans: Vec<(f64, f64)>,
}

/// A chart: its title, axis labels and lines, and how they are drawn
/// ([`render`](super::render) writes it as SVG).
pub struct Chart {
    /// The title, above the plot.
    pub title: String,
    /// The label of the x axis.
    pub x_label: String,
    /// The label of the y axis.
    pub y_label: String,
    /// The lines, drawn and listed in the legend in this order.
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
    pub(super) fn color(&self, k: usize) -> String {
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
    pub(super) fn kept(&self, x: f64, y: f64) -> bool {
        drawable(self.log_y, x, y) && self.clip_below.is_none_or(|f| y >= f)
    }

    /// Drawable points below the floor.
    pub(super) fn clipped(&self, x: f64, y: f64) -> bool {
        drawable(self.log_y, x, y) && self.clip_below.is_some_and(|f| y < f)
    }
}

/// A point that can be drawn: finite, and > 0 on a log axis.
pub(super) fn drawable(log_y: bool, x: f64, y: f64) -> bool {
    x.is_finite() && y.is_finite() && (!log_y || y > 0.0)
}

/// The colour of t ∈ [0, 1] on [`VIRIDIS`], interpolated in RGB.
pub(super) fn ramp(t: f64) -> String {
    interpolate(&VIRIDIS, t)
}

/// The colour of t ∈ [0, 1] on a ramp of evenly spaced RGB stops, interpolated
/// linearly in RGB (a non-finite t is the first stop).
pub(crate) fn interpolate(stops: &[(u8, u8, u8)], t: f64) -> String {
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

/// `s` as SVG text content: `&`, `<` and `>` escaped (not quotes, so not for attribute
/// values).
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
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
