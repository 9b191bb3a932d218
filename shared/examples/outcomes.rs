//! How often realizations need a finer step, stick, or fail, per δ:
//! `cargo run --release -p shared --example outcomes -- DT SEED N [THREADS]`
//! simulates realizations 0 … N − 1 of every δ of the seed's grid on the axial–torsional
//! preset at step DT with sampling seed SEED, and prints per δ the counts of re-runs at a
//! finer step (`refined_dt`), of realizations with ω_bit ≤ 0 in the window (`stick`) and
//! of failures, as a table and as one JSON line per δ.

use clap::Parser;
use shared::identification::{Task, run_tasks};
use shared::job::JobSpec;

/// Per δ of the seed's grid (axial–torsional preset): how many of realizations 0 … N − 1
/// are re-run at a finer step, stick (ω_bit ≤ 0 in the window) or fail.
#[derive(Parser, Debug)]
#[command(name = "outcomes")]
struct Args {
    /// The time step Δt, s (checked as the job's model.params.dt).
    dt: f64,
    /// The sampling seed (a job's sampling.seed).
    seed: u64,
    /// Realizations per δ.
    n: u64,
    /// Realizations simulated at once.
    #[arg(default_value_t = 1)]
    threads: usize,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let Args {
        dt,
        seed,
        n,
        threads,
    } = Args::parse();
    let spec = JobSpec::from_json(&format!(
        r#"{{"model": {{"preset": "axial-torsional", "params": {{"dt": {dt}}}}},
            "experiment": {{"synthetic": {{"delta": 0.06, "seed": 2024}}}},
            "sampling": {{"seed": {seed}}}}}"#
    ))?;
    let job = spec.prepare()?;
    println!("dt = {dt} s, sampling seed {seed}, {n} realizations per delta");
    println!(
        "{:>6} {:>8} {:>6} {:>7}",
        "delta", "refined", "stick", "failed"
    );
    for (d, delta) in job.deltas.iter().enumerate() {
        let tasks: Vec<Task> = (0..n)
            .map(|index| Task::Sample {
                delta_index: d,
                index,
            })
            .collect();
        let (mut refined, mut stick, mut failed) = (Vec::new(), 0, Vec::new());
        for (i, out) in run_tasks(&job, &tasks, threads).into_iter().enumerate() {
            let (o, _) = out?;
            if o.failure.is_some() {
                failed.push(i);
            } else if o.refined_dt.is_some() {
                refined.push(i);
            }
            stick += usize::from(o.stick);
        }
        println!(
            "{:>6.2} {:>8} {:>6} {:>7}",
            delta.value(),
            refined.len(),
            stick,
            failed.len()
        );
        eprintln!(
            "{}",
            serde_json::json!({"dt": dt, "seed": seed, "n": n, "delta": delta.value(),
                "refined": refined, "stick": stick, "failed": failed})
        );
    }
    Ok(())
}
