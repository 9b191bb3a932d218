//! A result as one table: a row per grid δ, as CSV (docs/result.md, "As a table").
//!
//! What a spreadsheet, pandas or OpenTURNS user reads first — the curve L(δ), the
//! sample behind each point, whether it is δ_opt or in the confidence set, and the
//! calibration's row — without walking the nested JSON. It is computed from the
//! result alone, so it is a pure function of the spec like the result itself, and the
//! service and the command line write the same bytes.
//!
//! The format: RFC 4180 (comma-separated, a header line, `\r\n` line ends, no field
//! needs quoting: every one is a number, `true`/`false` or empty). Numbers are written
//! in Rust's shortest round-trip form, so that parsing a field gives back the result's
//! f64 bit for bit. An empty field is a value the result does not have (no calibration,
//! no δ̂ belt outside cross-fit, no floor in a result written before floors).

use std::fmt::Write;

use crate::identification::IdentificationResult;

/// The columns, in order (docs/result.md, "As a table", says what each is).
pub const COLUMNS: [&str; 24] = [
    "delta",
    "log_likelihood",
    "is_delta_opt",
    "in_confidence_set",
    "n_s",
    "drawn",
    "n_red",
    "residual",
    "converged_by_tol",
    "stick",
    "rejected",
    "refined",
    "failed",
    "floor_all_g",
    "floor_g12",
    "calibration_n",
    "calibration_mean",
    "calibration_sd",
    "calibration_edge_fraction",
    "acceptance_min",
    "acceptance_max",
    "delta_hat_mean",
    "delta_hat_sd",
    "delta_hat_rmse",
];

/// The table of `result`: the header, then one line per grid δ in the grid's order.
pub fn per_delta_csv(result: &IdentificationResult) -> String {
    let mut out = COLUMNS.join(",");
    out.push_str("\r\n");
    let set = result.confidence_set.as_ref().map(|c| &c.deltas);
    for d in &result.deltas {
        let delta = d.analysis.delta;
        let same = |x: &f64| x.to_bits() == delta.to_bits();
        let floor = result.floors.iter().find(|f| same(&f.delta));
        let row = result.calibration.iter().flatten().find(|r| same(&r.delta));
        let belt = row.and_then(|r| r.delta_hat.as_ref());
        let fields: [Option<String>; 24] = [
            Some(number(delta)),
            Some(number(d.analysis.log_likelihood)),
            Some(same(&result.delta_opt).to_string()),
            set.map(|s| s.iter().any(same).to_string()),
            Some(d.analysis.n_s.to_string()),
            Some(d.drawn.to_string()),
            Some(d.analysis.n_red.to_string()),
            Some(number(d.analysis.residual)),
            Some(d.converged_by_tol.to_string()),
            Some(d.stick.to_string()),
            Some(d.rejected.to_string()),
            Some(d.refined_dt.len().to_string()),
            Some(d.failed.len().to_string()),
            floor.map(|f| number(f.all_g)),
            floor.map(|f| number(f.g12)),
            row.map(|r| r.n.to_string()),
            row.map(|r| number(r.mean)),
            row.map(|r| number(r.sd)),
            row.map(|r| number(r.edge_fraction)),
            row.and_then(|r| r.acceptance.iter().copied().reduce(f64::min).map(number)),
            row.and_then(|r| r.acceptance.iter().copied().reduce(f64::max).map(number)),
            belt.map(|b| number(b.mean)),
            belt.map(|b| number(b.sd)),
            belt.map(|b| number(b.rmse)),
        ];
        for (k, field) in fields.iter().enumerate() {
            if k > 0 {
                out.push(',');
            }
            out.push_str(field.as_deref().unwrap_or(""));
        }
        out.push_str("\r\n");
    }
    out
}

/// An f64 in the shortest form that parses back to the same bits; `nan`, `inf` and
/// `-inf` as Python's `float()` and pandas read them.
fn number(x: f64) -> String {
    let mut s = String::new();
    if x.is_nan() {
        s.push_str("nan");
    } else if x.is_infinite() {
        s.push_str(if x > 0.0 { "inf" } else { "-inf" });
    } else if x == 0.0 || (1e-5..1e16).contains(&x.abs()) {
        // Both forms are the shortest digits that round-trip; the plain one reads
        // better in a spreadsheet, the exponent one keeps a tiny floor from being
        // hundreds of zeros long. Every reader of CSV parses either.
        write!(s, "{x}").expect("writing to a String");
    } else {
        write!(s, "{x:e}").expect("writing to a String");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_parse_back_to_their_bits() {
        for x in [
            0.06,
            -1234.5678,
            1e-300,
            f64::MIN_POSITIVE,
            5e-324,
            1.0 / 3.0,
            0.0,
            -0.0,
            f64::MAX,
        ] {
            let s = number(x);
            let back: f64 = s.parse().unwrap();
            assert_eq!(back.to_bits(), x.to_bits(), "{x} written {s}");
        }
        assert_eq!(number(f64::NAN), "nan");
        assert_eq!(number(f64::NEG_INFINITY), "-inf");
    }
}
