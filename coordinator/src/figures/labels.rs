//! How the figures write the grid and what is said of it: δ values with the decimals
//! the grid needs, levels as percentages, counts grouped by thousands, a confidence set
//! as a phrase.

use shared::identification::IdentificationResult;
use shared::stats::calibration::ConfidenceSet;

use super::chart::label;

/// The grid δ of a result, in order.
pub(super) fn grid_of(result: &IdentificationResult) -> Vec<f64> {
    result.curve.iter().map(|p| p.delta).collect()
}

/// A level as a percentage: 0.9 → "90", 0.683 → "68.3".
pub fn percent(level: f64) -> String {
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
pub(super) fn grid_labels(grid: &[f64]) -> Vec<String> {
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
pub(super) fn same(a: f64, b: f64) -> bool {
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
