//! The calibration of δ_opt as one figure (docs/result.md, "The calibration"): the
//! confusion matrix of the pseudo-experiments as a heat map, each row's acceptance
//! region outlined, the observed δ_opt, and the rows of the confidence set marked.

use std::fmt::Write;

use shared::stats::calibration::{CalibrationRow, ConfidenceSet, Method};

use super::chart::{escape, interpolate, label, ticks};
use super::labels::{confidence_phrase, grid_labels, grid_name, grouped, percent, same};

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
    interpolate(&BLUES, t)
}

/// The heat map's canvas and square.
const CW: f64 = 760.0;
const CH: f64 = 600.0;
/// Left and top of the square, and its side.
const HL: f64 = 112.0;
const HT: f64 = 64.0;
const S: f64 = 440.0;

/// The layout of a calibration heat map: the grid (its δ are the rows and the columns),
/// the cells' size and the top of the colour scale.
struct Heat<'a> {
    rows: &'a [CalibrationRow],
    set: Option<&'a ConfidenceSet>,
    grid: Vec<f64>,
    names: Vec<String>,
    cell: f64,
    vmax: f64,
    /// Every row has the same number of pseudo-experiments.
    uniform: bool,
}

impl<'a> Heat<'a> {
    fn new(rows: &'a [CalibrationRow], set: Option<&'a ConfidenceSet>) -> Heat<'a> {
        let grid: Vec<f64> = rows.iter().map(|r| r.delta).collect();
        let n = grid.len();
        let mut heat = Heat {
            rows,
            set,
            names: grid_labels(&grid),
            grid,
            cell: S / n.max(1) as f64,
            vmax: 1.0,
            uniform: rows.windows(2).all(|w| w[0].n == w[1].n),
        };
        let vmax = rows
            .iter()
            .flat_map(|r| (0..n).map(move |c| (r, c)))
            .map(|(r, c)| fraction(r, c))
            .filter(|f| f.is_finite())
            .fold(0.0f64, f64::max);
        // The top of the colour scale: the largest share, rounded up to 0.05 (0.01 below 0.05).
        let step = if vmax >= 0.05 { 0.05 } else { 0.01 };
        if vmax > 0.0 {
            heat.vmax = ((vmax / step - 1e-9).ceil() * step).min(1.0);
        }
        heat
    }

    fn col_x(&self, c: usize) -> f64 {
        HL + c as f64 * self.cell
    }

    fn row_y(&self, r: usize) -> f64 {
        HT + S - (r + 1) as f64 * self.cell
    }

    fn index_of(&self, v: f64) -> Option<usize> {
        self.grid.iter().position(|&g| same(g, v))
    }

    fn in_set(&self, d: f64) -> bool {
        self.set
            .is_some_and(|s| s.deltas.iter().any(|&m| same(m, d)))
    }
}

/// The share of row `r`'s pseudo-experiments whose δ_opt is column `c` (NaN: none).
fn fraction(r: &CalibrationRow, c: usize) -> f64 {
    match r.counts.get(c) {
        Some(&k) if r.n > 0 => k as f64 / r.n as f64,
        _ => f64::NAN,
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
    let heat = Heat::new(rows, set);
    let mut out = String::new();
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{CW}" height="{CH}" viewBox="0 0 {CW} {CH}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(out, r#"<rect width="{CW}" height="{CH}" fill="white"/>"#);
    heat.titles(&mut out);
    // The shares are written after the line of the observed δ_opt, over it.
    let shares = heat.cells(&mut out);
    heat.acceptance(&mut out);
    let observed_x = heat.observed(&mut out, delta_opt);
    out.push_str(&shares);
    heat.axes(&mut out);
    heat.colour_bar(&mut out);
    heat.legend(&mut out, observed_x.is_some(), delta_opt);
    out.push_str("</svg>\n");
    out
}

impl Heat<'_> {
    /// The title (the confidence set and its coverage) and the subtitle (how it was
    /// calibrated).
    fn titles(&self, out: &mut String) {
        let title = match self.set {
            Some(s) => format!(
                "{}, coverage {} over {} pseudo-experiments",
                confidence_phrase(s, &self.grid),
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
        let mut sub = String::from("Confusion matrix of δ_opt");
        if self.uniform
            && let Some(k) = self.rows.first().map(|r| r.n)
        {
            let _ = write!(sub, ", {} pseudo-experiments per true δ", grouped(k));
        }
        if let Some(s) = self.set {
            let method = match (s.method, s.folds) {
                (Method::KeepBasis, _) => "bases kept".to_string(),
                (Method::Refit, _) => "densities refitted".to_string(),
                (Method::CrossFit, Some(k)) => format!("{k}-fold cross-fit"),
                (Method::CrossFit, None) => "cross-fit".to_string(),
            };
            let _ = write!(
                sub,
                "; {} germ{} per pseudo-experiment, {method}",
                s.group_size,
                if s.group_size == 1 { "" } else { "s" },
            );
        }
        let _ = writeln!(
            out,
            r##"<text x="{}" y="42" text-anchor="middle" fill="#444">{}</text>"##,
            CW / 2.0,
            escape(&sub)
        );
    }

    /// The cells and the square's frame; returns the cells' shares in per cent where
    /// there is room, each on a halo of its cell's colour, to be written last.
    fn cells(&self, out: &mut String) -> String {
        let cell = self.cell;
        let text_size = (cell * 0.3).min(11.0);
        let mut shares = String::new();
        for (r, row) in self.rows.iter().enumerate() {
            for c in 0..self.grid.len() {
                let f = fraction(row, c);
                if !f.is_finite() {
                    continue;
                }
                let t = f / self.vmax;
                let (x, y) = (self.col_x(c), self.row_y(r));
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
        shares
    }

    /// Acceptance regions: one outline per run of neighbouring columns, inset so that
    /// the regions of neighbouring rows stay apart.
    fn acceptance(&self, out: &mut String) {
        let cell = self.cell;
        for (r, row) in self.rows.iter().enumerate() {
            let mut cols: Vec<usize> = row
                .acceptance
                .iter()
                .filter_map(|&d| self.index_of(d))
                .collect();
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
                    self.col_x(cols[k]) + inset,
                    self.row_y(r) + inset,
                    (cols[end] - cols[k] + 1) as f64 * cell - 2.0 * inset,
                    cell - 2.0 * inset
                );
                k = end + 1;
            }
        }
    }

    /// The observed δ_opt: a dashed line down its column (or where it falls between
    /// two), with a marker above; returns its x (None: not drawn).
    fn observed(&self, out: &mut String, delta_opt: f64) -> Option<f64> {
        let cell = self.cell;
        let x = if !delta_opt.is_finite() {
            None
        } else if let Some(c) = self.index_of(delta_opt) {
            Some(self.col_x(c) + cell / 2.0)
        } else {
            self.grid.windows(2).enumerate().find_map(|(c, w)| {
                (w[0] < delta_opt && delta_opt < w[1])
                    .then(|| self.col_x(c) + cell / 2.0 + (delta_opt - w[0]) / (w[1] - w[0]) * cell)
            })
        }?;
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
        Some(x)
    }

    /// The y axis (true δ, the confidence set as a bar beside the rows it holds, each
    /// row's n when they differ) and the x axis.
    fn axes(&self, out: &mut String) {
        let cell = self.cell;
        let y_every = (14.0 / cell).ceil().max(1.0) as usize;
        for (r, &d) in self.grid.iter().enumerate() {
            let y = self.row_y(r);
            if self.in_set(d) {
                let _ = writeln!(
                    out,
                    r#"<rect class="in-set" x="{:.2}" y="{:.2}" width="8" height="{:.2}" fill="{IN_SET}"/>"#,
                    HL - 12.0,
                    y + 0.5,
                    cell - 1.0
                );
            }
            if r % y_every == 0 {
                let weight = if self.in_set(d) {
                    r#" font-weight="bold""#
                } else {
                    ""
                };
                let _ = writeln!(
                    out,
                    r#"<text x="{:.2}" y="{:.2}" text-anchor="end"{weight}>{}</text>"#,
                    HL - 18.0,
                    y + cell / 2.0 + 4.0,
                    self.names[r]
                );
            }
            if !self.uniform {
                let _ = writeln!(
                    out,
                    r##"<text x="{:.2}" y="{:.2}" font-size="10" fill="#555">n = {}</text>"##,
                    HL + S + 6.0,
                    y + cell / 2.0 + 3.5,
                    self.rows[r].n
                );
            }
        }
        let x_every = (40.0 / cell).ceil().max(1.0) as usize;
        for (c, name) in self.names.iter().enumerate().step_by(x_every) {
            let _ = writeln!(
                out,
                r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">{name}</text>"#,
                self.col_x(c) + cell / 2.0,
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
    }

    /// The colour bar, 0 … vmax.
    fn colour_bar(&self, out: &mut String) {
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
        for t in ticks(0.0, self.vmax) {
            let y = HT + S - t / self.vmax * S;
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
    }

    /// The legend under the square: acceptance region, observed δ_opt (when drawn),
    /// confidence set (when there is one).
    fn legend(&self, out: &mut String, observed: bool, delta_opt: f64) {
        let ly = CH - 20.0;
        let level = self
            .set
            .map_or(String::new(), |s| format!(" ({} %)", percent(s.level)));
        let _ = writeln!(
            out,
            r#"<rect x="{HL}" y="{:.1}" width="20" height="12" fill="none" stroke="{ACCEPT}" stroke-width="2"/><text x="{:.1}" y="{ly:.1}">acceptance region{level}</text>"#,
            ly - 10.0,
            HL + 26.0
        );
        let ox = HL + 230.0;
        if observed {
            let _ = writeln!(
                out,
                r#"<line x1="{ox:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{OBSERVED}" stroke-width="2" stroke-dasharray="6 4"/><text x="{:.1}" y="{ly:.1}">observed δ_opt = {}</text>"#,
                ly - 4.0,
                ox + 22.0,
                ly - 4.0,
                ox + 28.0,
                grid_name(&self.grid, delta_opt)
            );
        }
        if self.set.is_some() {
            let sx = HL + 440.0;
            let _ = writeln!(
                out,
                r#"<rect x="{sx:.1}" y="{:.1}" width="8" height="14" fill="{IN_SET}"/><text x="{:.1}" y="{ly:.1}">confidence set (bold δ)</text>"#,
                ly - 11.0,
                sx + 14.0
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::figures::chart::assert_well_formed;

    /// A realistic confusion matrix: grid 0.01 … 0.10, 300 pseudo-experiments per row,
    /// δ_opt spread as a normal of sd 0.025 around the true δ, the tails piled on the
    /// grid's edges; the observed δ_opt 0.06 at level 0.9.
    fn sample_calibration() -> (Vec<CalibrationRow>, ConfidenceSet) {
        use shared::stats::calibration::summarize;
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
