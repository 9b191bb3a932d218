//! The drawing of a chart's legend, in the place its layout ([`super::layout`]) gave it.

use std::fmt::Write;

use super::canvas::{BAND, CLIPPED, Chart, LEFT, RIGHT, ROW, TOP, W, X_LINE, escape};
use super::frame::Frame;
use super::layout::{Entry, Legend};

/// The legend: top right inside the plot when short, in its own column right of the
/// plot when long; at most [`MAX_LEGEND_ROWS`] rows.
pub(super) fn legend(out: &mut String, chart: &Chart, frame: &Frame, layout: &Legend) {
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
