//! The axes of a chart: where its ticks go (round steps on a linear axis, whole
//! decades on a log axis), how their labels are written, and the drawing of the grid,
//! the plot's frame and the axis labels. Apart from the rest of [`super`] because the
//! choice of ticks is arithmetic of its own, which the calibration figure shares
//! ([`ticks`]) and the tests below pin.

use std::fmt::Write;

use super::canvas::{Chart, H, LEFT, TOP, escape, label};
use super::frame::Frame;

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

/// The grid lines with their ticks, the plot's frame and the axis labels.
pub(super) fn axes(out: &mut String, chart: &Chart, frame: &Frame) {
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
}
