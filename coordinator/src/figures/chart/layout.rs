//! The layout of a chart's legend: which rows it has (the shaded set, the marked x, the
//! points below the floor, then the series, at most [`MAX_LEGEND_ROWS`] of them with an
//! "… and N more") and whether it sits inside the plot or in a column of its own. It is
//! decided before the frame ([`Legend::of`]), since a legend takes room from the plot
//! either way; its drawing is `legend`'s.

use super::canvas::{Chart, INSIDE_LEGEND_ROWS, LEFT, MAX_LEGEND_ROWS, RIGHT, W};

/// One row of a legend.
pub(super) enum Entry {
    Series(usize),
    Bands,
    XLine,
    Clipped,
    More(usize),
}

/// What the legend shows and where.
pub(super) struct Legend {
    pub(super) rows: Vec<Entry>,
    /// In a column right of the plot (else inside it, top right).
    pub(super) outside: bool,
    pub(super) width: f64,
}

impl Legend {
    pub(super) fn of(chart: &Chart) -> Legend {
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
    pub(super) fn entry_text(&self, entry: &Entry) -> String {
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
