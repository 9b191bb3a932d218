//! The numbers of a result that the seed's figures 2b, 4b and 5 show, for setting a run
//! beside the seed (docs/validation/): per δ the realizations analysed and N_red at the
//! job's ε; at δ_opt the coefficient of variation δ_W(t) of ω_bit over the window, and
//! the 90 % envelope of the spectrum at the deterministic spectrum's peaks.
//!
//! `cargo run --release -p shared --example summarize -- RESULT.json`

use std::path::PathBuf;

use clap::Parser;

use shared::identification::IdentificationResult;

/// Print what a result says next to the seed's figures.
#[derive(Parser, Debug)]
#[command(name = "summarize")]
struct Args {
    /// A result (JSON, docs/result.md), as `GET /v1/jobs/{id}/result` or `identify` write it.
    #[arg(value_name = "RESULT.json")]
    result: PathBuf,
    /// Peaks of the deterministic spectrum to list (above f = 0, highest first).
    #[arg(long, default_value_t = 5)]
    peaks: usize,
}

/// Indices of the local maxima of `s` above index 0, highest first.
fn peaks(s: &[f64], n: usize) -> Vec<usize> {
    let mut p: Vec<usize> = (1..s.len().saturating_sub(1))
        .filter(|&k| s[k] > s[k - 1] && s[k] >= s[k + 1])
        .collect();
    p.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
    p.truncate(n);
    p
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let bytes = std::fs::read(&args.result)
        .map_err(|e| format!("reading {}: {e}", args.result.display()))?;
    let r: IdentificationResult = serde_json::from_slice(&bytes)
        .map_err(|e| format!("{}: not a result ({e})", args.result.display()))?;
    let eps = r.spec.analysis.pca_eps;
    println!(
        "{}: {} preset, dt = {} s, window {:?} s, delta_opt = {}",
        r.name,
        r.spec.model.preset,
        r.model_params.get("dt").copied().unwrap_or(f64::NAN),
        r.spec.analysis.t_window,
        r.delta_opt
    );
    println!(
        "{:>8} {:>6} {:>6} {:>12}",
        "delta", "n_s", "N_red", "residual"
    );
    for d in &r.deltas {
        println!(
            "{:>8} {:>6} {:>6} {:>12.3e}   (eps = {eps:e})",
            d.analysis.delta, d.analysis.n_s, d.analysis.n_red, d.analysis.residual
        );
    }
    let f = &r.figures;
    let cov = &f.coefficient_of_variation;
    if !cov.is_empty() {
        let mean = cov.iter().sum::<f64>() / cov.len() as f64;
        let mut sorted = cov.clone();
        sorted.sort_by(f64::total_cmp);
        let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
        println!(
            "coefficient of variation of omega_bit at delta_opt over the window ({} samples): mean {mean:.3}, median {:.3}, 5 % {:.3}, 95 % {:.3}, min {:.3}, max {:.3}",
            cov.len(),
            q(0.5),
            q(0.05),
            q(0.95),
            sorted[0],
            sorted[sorted.len() - 1]
        );
    }
    let det = &f.deterministic_spectrum;
    let w = &f.deterministic.omega_bit;
    if !w.is_empty() {
        let mean = w.iter().sum::<f64>() / w.len() as f64;
        let min = w.iter().copied().fold(f64::INFINITY, f64::min);
        let max = w.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        println!(
            "deterministic omega_bit over the window: mean {mean:.4}, min {min:.4}, max {max:.4} rad/s"
        );
    }
    println!(
        "{:>10} {:>14} {:>12} {:>12} {:>12}",
        "f [Hz]", "deterministic", "5 %", "mean", "95 %"
    );
    let at = |v: &[f64], k: usize| v.get(k).map_or("—".to_string(), |x| format!("{x:.4}"));
    println!(
        "{:>10.4} {:>14.4} {:>12} {:>12} {:>12}   (f = 0: the mean speed times the window)",
        r.frequencies_hz[0],
        det[0],
        at(&f.spectrum_q05, 0),
        at(&f.spectrum_mean, 0),
        at(&f.spectrum_q95, 0)
    );
    for k in peaks(det, args.peaks) {
        println!(
            "{:>10.4} {:>14.4} {:>12} {:>12} {:>12}",
            r.frequencies_hz[k],
            det[k],
            at(&f.spectrum_q05, k),
            at(&f.spectrum_mean, k),
            at(&f.spectrum_q95, k)
        );
    }
    if !f.spectrum_q05.is_empty() {
        let inside = det
            .iter()
            .zip(f.spectrum_q05.iter().zip(&f.spectrum_q95))
            .filter(|(d, (lo, hi))| lo <= d && d <= hi)
            .count();
        let width: Vec<f64> = f
            .spectrum_q05
            .iter()
            .zip(&f.spectrum_q95)
            .zip(&f.spectrum_mean)
            .skip(1)
            .map(|((lo, hi), m)| (hi - lo) / m)
            .collect();
        println!(
            "the deterministic spectrum lies inside the 90 % envelope at {inside} of {} frequencies; \
             envelope width over the mean above f = 0: median {:.2}",
            det.len(),
            {
                let mut s = width.clone();
                s.sort_by(f64::total_cmp);
                s[s.len() / 2]
            }
        );
    }
    Ok(())
}
