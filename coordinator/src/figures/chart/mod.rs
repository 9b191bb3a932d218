//! Line charts as self-contained SVG. Here: what a chart is ([`Chart`], [`Series`],
//! [`Bands`]), its colours, and the document that puts its parts together
//! ([`render`]); the parts are modules of their own: `frame` (where the data lands),
//! `axes` (ticks, grid and axis labels), `series` (one line) and `legend`. No plotting
//! crate and no fonts: text is SVG `<text>`, drawn by the viewer, and every number is
//! written with a fixed number of decimals, so that a result gives the same bytes
//! wherever it is rendered.
//!
//! What the charts of a result need beyond plain lines: a point that cannot be drawn
//! (NaN, ±∞, ≤ 0 on a log axis) breaks its line rather than being bridged; a family
//! of series in an order (one per grid δ) is coloured along a perceptual ramp, so that
//! colours never repeat; the legend holds at most [`MAX_LEGEND_ROWS`] rows, outside the
//! plot when it is long; a log axis has ticks at whole decades only; and a floor
//! ([`Chart::clip_below`]) keeps one far-off point from flattening the rest: the points
//! below it are marked on the bottom edge with their value.

mod axes;
mod canvas;
mod frame;
mod layout;
mod legend;
mod series;

use std::fmt::Write;

pub use axes::{decade_label, decades, ticks};
pub(super) use canvas::interpolate;
use canvas::*;
pub use canvas::{Bands, Chart, H, MAX_LEGEND_ROWS, Series, W, escape, label};
use frame::Frame;
use layout::Legend;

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
    axes::axes(&mut out, chart, &frame);
    x_line(&mut out, chart, &frame);
    for (k, s) in chart.series.iter().enumerate() {
        series::line(&mut out, chart, &frame, &chart.color(k), s);
    }
    legend::legend(&mut out, chart, &frame, &legend_layout);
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
