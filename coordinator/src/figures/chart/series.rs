//! One series of a chart drawn: a polyline per run of drawable points (a point that
//! cannot be drawn breaks the line rather than being bridged), its markers, and for
//! each point below the floor a mark on the bottom edge with its value.

use std::fmt::Write;

use super::canvas::{CLIPPED, Chart, LEFT, Series, drawable, label};
use super::frame::Frame;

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
pub(super) fn line(out: &mut String, chart: &Chart, frame: &Frame, color: &str, s: &Series) {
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
