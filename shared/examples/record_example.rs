//! Make the example record `examples/axial-torsional-record.csv` (docs/api.md, "A record from
//! a file") and, with `--series-job PATH`, the same record as a JSON `series` job to compare
//! with `examples/axial-torsional-record.json`:
//!
//! `cargo run --release -p shared --example record_example -- [--csv PATH] [--series-job PATH]`
//!
//! The record is a synthetic measurement: the bit speed of one realization of the
//! axial-torsional model at δ = 0.06 (germ 0 of the experiment stream of seed 2024, as in
//! examples/axial-torsional.json), simulated over [140, 260) s at the model's 100 Hz, kept as
//! its harmonics below 5 Hz (a trigonometric polynomial of period 120 s, known at any time),
//! plus measurement noise: 1 200 harmonics from 1/120 Hz to 10 Hz of equal amplitude and
//! random phase (ChaCha8, seed 7), 0.05 rad/s rms. A logger at 40 Hz writes it in rpm from its
//! own t = 0, which is 147.5 s on the simulation's clock, with 17 significant digits. Both
//! forms sample the same closed-form signal, so the two jobs' results agree (the record is
//! read by the band-limited resampler, the series at the window's instants).

use std::f64::consts::PI;
use std::path::PathBuf;

use clap::Parser;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use shared::identification::Task;
use shared::job::JobSpec;
use shared::math;

#[derive(Parser, Debug)]
#[command(name = "record_example")]
struct Args {
    /// Where the record goes.
    #[arg(long, default_value = "examples/axial-torsional-record.csv")]
    csv: PathBuf,
    /// Also write the same record as a JSON series job here.
    #[arg(long)]
    series_job: Option<PathBuf>,
}

/// The logger's rate, Hz, and the simulation's time of its t = 0, s.
const RATE: f64 = 40.0;
const OFFSET: f64 = 147.5;
/// Rows: 105 s of record, [147.5, 252.5] s of the simulation.
const ROWS: usize = 4201;

/// Σ (a_k cos + b_k sin)(2π f_k (t − t0)) + mean.
struct Closed {
    t0: f64,
    mean: f64,
    terms: Vec<(f64, f64, f64)>,
}

impl Closed {
    fn at(&self, t: f64) -> f64 {
        self.mean
            + self
                .terms
                .iter()
                .map(|&(f, a, b)| {
                    let (s, c) = math::sin_cos(2.0 * PI * f * (t - self.t0));
                    a * c + b * s
                })
                .sum::<f64>()
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args = Args::parse();
    // The realization, over a window wider than the job's [150, 250) s by the margins.
    let generator = JobSpec::from_json(
        &json!({
            "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 260}},
            "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
            "analysis": {"t_window": [140.0, 260.0], "n_t": 12000},
        })
        .to_string(),
    )?
    .prepare()?;
    let (_, record) = generator.run(Task::Experiment { index: 0 })?;
    let x = &record.omega_bit;
    let n = x.len();
    let (t0, period) = (140.0, 120.0);
    let mean = x.iter().sum::<f64>() / n as f64;
    let mut terms: Vec<(f64, f64, f64)> = (1..=(5.0 * period) as usize)
        .map(|k| {
            let (mut a, mut b) = (0.0, 0.0);
            for (j, v) in x.iter().enumerate() {
                let (s, c) = math::sin_cos(2.0 * PI * ((k * j) % n) as f64 / n as f64);
                a += v * c;
                b += v * s;
            }
            (k as f64 / period, 2.0 * a / n as f64, 2.0 * b / n as f64)
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let noise_terms = (10.0 * period) as usize;
    let amplitude = (2.0 * 0.05f64.powi(2) / noise_terms as f64).sqrt();
    for k in 1..=noise_terms {
        let phase = 2.0 * PI * (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let (s, c) = math::sin_cos(phase);
        terms.push((k as f64 / period, amplitude * c, amplitude * s));
    }
    let signal = Closed { t0, mean, terms };

    let mut csv = String::from(
        "# drillid example record: made by `cargo run --release -p shared --example record_example`\n\
         # (shared/examples/record_example.rs): a realization of the axial-torsional model at\n\
         # delta = 0.06, its harmonics below 5 Hz, plus 0.05 rad/s rms of noise to 10 Hz;\n\
         # 40 Hz, bit speed in rpm, t = 0 at 147.5 s of the simulation's clock.\n\
         time_s,bit_speed_rpm\n",
    );
    for k in 0..ROWS {
        let t = k as f64 / RATE;
        csv += &format!("{t:.16e},{:.16e}\n", signal.at(t + OFFSET) * 30.0 / PI);
    }
    std::fs::write(&args.csv, &csv)?;
    eprintln!("{}: {ROWS} rows, {} bytes", args.csv.display(), csv.len());

    if let Some(path) = &args.series_job {
        let job: serde_json::Value =
            serde_json::from_str(include_str!("../../examples/axial-torsional-record.json"))?;
        let window = JobSpec::from_json(
            &serde_json::json!({"model": job["model"],
            "experiment": {"spectrum": {"values": [1.0]}}, "analysis": job["analysis"]})
            .to_string(),
        )?;
        let [t_i, t_f] = window.analysis.t_window;
        let n_t = window.analysis.n_t;
        let dt = (t_f - t_i) / n_t as f64;
        let series: Vec<f64> = (0..n_t).map(|k| signal.at(t_i + k as f64 * dt)).collect();
        let mut job = job;
        job["name"] = json!("axial-torsional-record-as-series");
        job["experiment"] =
            json!({"series": {"sample_rate_hz": 1.0 / dt, "t0_s": t_i, "omega_bit": series}});
        std::fs::write(path, serde_json::to_string_pretty(&job)?)?;
        eprintln!(
            "{}: the same record as a series at {} Hz",
            path.display(),
            1.0 / dt
        );
    }
    Ok(())
}
