//! Run a whole identification in this process, without the service:
//! `cargo run --release -p shared --example identify -- JOB.json [THREADS] [RESULT.json]`.
//! Prints the curve L(δ) and δ_opt; the same numbers as `coordinator local`.

use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;

/// A whole identification in this process, without the service: progress on stderr, the
/// curve L(δ), δ_opt, its confidence set and the calibration on stdout.
#[derive(Parser, Debug)]
#[command(name = "identify")]
struct Args {
    /// The job spec (JSON, as for POST /v1/jobs; docs/api.md).
    #[arg(value_name = "JOB.json")]
    job: PathBuf,
    /// Realizations simulated at once.
    #[arg(default_value_t = 2)]
    threads: usize,
    /// Write the whole result (docs/result.md) to this file.
    #[arg(value_name = "RESULT.json")]
    result: Option<PathBuf>,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    let text = std::fs::read_to_string(&args.job)
        .map_err(|e| format!("reading {}: {e}", args.job.display()))?;
    // A record's "path" is read here, relative to the job file, as coordinator local does.
    let mut value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", args.job.display()))?;
    let base = args.job.parent().unwrap_or(std::path::Path::new("."));
    shared::job::record::inline_paths(&mut value, base)
        .map_err(|e| format!("{}: {e}", args.job.display()))?;
    let spec = shared::job::JobSpec::from_json(&value.to_string())
        .map_err(|e| format!("{}: {e}", args.job.display()))?;
    let threads = args.threads;
    let started = Instant::now();
    let result = shared::identification::identify(&spec, threads, &mut |p| {
        eprintln!(
            "{:>6} realizations, {:.1} s: {}",
            p.realizations_done,
            started.elapsed().as_secs_f64(),
            p.per_delta
                .iter()
                .map(|(d, n, c)| format!("{d}:{n}{}", if *c { "✓" } else { "" }))
                .collect::<Vec<_>>()
                .join(" ")
        )
    })?;
    println!(
        "{:>8} {:>14} {:>6} {:>6}",
        "delta", "log10 L", "N_red", "n_s"
    );
    for p in &result.curve {
        println!(
            "{:>8.4} {:>14.4} {:>6} {:>6}",
            p.delta, p.log_likelihood, p.n_red, p.n_s
        );
    }
    println!(
        "delta_opt = {} (on grid edge: {})",
        result.delta_opt, result.on_grid_edge
    );
    if let Some(c) = &result.confidence_set {
        match c.interval {
            Some([lo, hi]) => println!(
                "{:.0} % confidence set {lo} … {hi} ({:?}; calibrated on {} pseudo-experiments, coverage {:.2})",
                100.0 * c.level,
                c.deltas,
                c.pseudo_experiments,
                c.coverage
            ),
            None => println!("the {:.0} % confidence set is empty", 100.0 * c.level),
        }
    }
    if let Some(rows) = &result.calibration {
        println!("calibration: true delta, n, mean and sd of delta_opt, edge fraction, counts");
        for r in rows {
            println!(
                "{:>6.3} {:>5} {:>8.4} {:>8.4} {:>6.2} {:?}",
                r.delta, r.n, r.mean, r.sd, r.edge_fraction, r.counts
            );
        }
    }
    if let Some(out) = &args.result {
        std::fs::write(out, serde_json::to_vec(&result)?)
            .map_err(|e| format!("writing {}: {e}", out.display()))?;
    }
    Ok(())
}
