//! Where a chart's data lands ([`Frame`]): the data ranges, padded so that markers and
//! the values of clipped points fit, a log axis to whole decades and a floor exactly,
//! with room for a legend inside the plot and one unit as long on both axes when asked;
//! and the mapping of data to canvas coordinates that every part of the drawing uses.

use super::canvas::{BOTTOM, Chart, H, LEFT, RIGHT, ROW, TOP, W, drawable};
use super::layout::Legend;

/// Where a chart's data lands: the data ranges (y in log10 on a log axis) and the plot
/// area's size.
pub(super) struct Frame {
    pub(super) x0: f64,
    pub(super) x1: f64,
    pub(super) y0: f64,
    pub(super) y1: f64,
    /// The plot area: width, height.
    pub(super) pw: f64,
    pub(super) ph: f64,
    log_y: bool,
}

impl Frame {
    /// The ranges of the points drawn where they are, padded (a log axis to whole
    /// decades, a floor exactly), with room above for a legend inside the plot.
    pub(super) fn of(chart: &Chart, legend: &Legend) -> Frame {
        let pw = if legend.outside {
            W - LEFT - RIGHT - legend.width - 12.0
        } else {
            W - LEFT - RIGHT
        };
        let ph = H - TOP - BOTTOM;
        let (x0, x1, y0, y1) = extent(chart);
        let (mut x0, mut x1) = x_range(chart, x0, x1);
        let (mut y0, mut y1) = y_range(chart, y0, y1);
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
    pub(super) fn ty(&self, y: f64) -> f64 {
        if self.log_y { y.log10() } else { y }
    }

    pub(super) fn px(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0) * self.pw
    }

    /// Of a y on the axis' scale.
    pub(super) fn py(&self, y: f64) -> f64 {
        TOP + self.ph - (y - self.y0) / (self.y1 - self.y0) * self.ph
    }

    pub(super) fn bottom(&self) -> f64 {
        TOP + self.ph
    }
}

/// y on the chart's axis scale (log10 on a log axis).
fn axis_y(chart: &Chart, y: f64) -> f64 {
    if chart.log_y { y.log10() } else { y }
}

/// The smallest and largest x of the points drawn (where they are or clipped) and y
/// (on the axis' scale) of those drawn where they are: x0, x1, y0, y1, infinite when
/// there are none.
fn extent(chart: &Chart) -> (f64, f64, f64, f64) {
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
            (y0, y1) = (y0.min(axis_y(chart, y)), y1.max(axis_y(chart, y)));
        }
    }
    (x0, x1, y0, y1)
}

/// The x range of the data, [0, 1] without any, never empty, and padded for whole
/// markers (and the values of clipped points) at either end.
fn x_range(chart: &Chart, mut x0: f64, mut x1: f64) -> (f64, f64) {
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
    (x0, x1)
}

/// The y range of the data on the axis' scale, [0, 1] without any: from the floor when
/// there is one, to whole decades on a log axis, else padded by 5 %.
fn y_range(chart: &Chart, mut y0: f64, mut y1: f64) -> (f64, f64) {
    let floor = chart.clip_below.filter(|f| drawable(chart.log_y, 0.0, *f));
    if !y0.is_finite() {
        (y0, y1) = (0.0, 1.0);
    }
    if let Some(f) = floor {
        y0 = axis_y(chart, f);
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
    (y0, y1)
}
