//! What the confidence set and δ̂ promise, measured on experiments that never entered the
//! job: a job's realizations and a pool of fresh records, simulated once and kept in a
//! file, then every likelihood and calibration of the analysis judged against them.
//!
//! **Simulate** (`--simulate`): the job's sample realizations (every δ, indices
//! 0 … n − 1 of its sampling stream) and `--fresh` records per grid δ from the
//! experiment stream (seed `--fresh-seed` + grid index, germs 0 … fresh − 1), which no
//! realization of the job uses. Each finished task is appended to `--cache` as one JSON
//! line, so an interrupted run resumes where it stopped.
//!
//! **Judge** (the default, from the cache): for each likelihood and each number of
//! records m of `--records`, the job's analysis (densities and calibration from the
//! realizations alone) is run on fresh experiments made of m fresh records of a grid δ
//! (disjoint groups), and the table of docs/method.md §7 is printed: per δ the sd and
//! RMSE of δ̂ (grid and continuous), the mean set size, the fresh coverage of the set and
//! of the interval, the calibration's claimed coverage, and the two information floors.
//!
//! `cargo run --release -p shared --example coverage_study -- --simulate --threads 1
//!  --cache target/coverage-study.jsonl`
//! `cargo run --release -p shared --example coverage_study -- --cache
//!  target/coverage-study.jsonl --records 1,10`

use std::collections::BTreeMap;
use std::io::{BufRead, BufWriter, Write};
use std::path::PathBuf;
use std::time::Instant;

use clap::Parser;
use serde::{Deserialize, Serialize};

use shared::identification::{Task, run_tasks};
use shared::job::{Experiment, JobSpec, PreparedJob};
use shared::random::GMatrix;
use shared::stats::channels::{Channel, Channels};

#[derive(Parser, Debug)]
#[command(name = "coverage_study")]
struct Args {
    /// Simulate (or resume simulating) into the cache instead of judging.
    #[arg(long)]
    simulate: bool,
    /// The cache of simulated tasks (JSON lines).
    #[arg(long, default_value = "target/coverage-study.jsonl")]
    cache: PathBuf,
    /// Realizations per δ of the job.
    #[arg(long, default_value_t = 400)]
    n: u64,
    /// Fresh records per grid δ.
    #[arg(long, default_value_t = 200)]
    fresh: u64,
    /// The job's sampling seed.
    #[arg(long, default_value_t = 99)]
    seed: u64,
    /// The fresh records' experiment seed (plus the grid index).
    #[arg(long, default_value_t = 5000)]
    fresh_seed: u64,
    /// Threads of the simulation.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Numbers of records per experiment to judge, comma-separated.
    #[arg(long, default_value = "1,10", value_delimiter = ',')]
    records: Vec<usize>,
}

/// One simulated task as the cache keeps it.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Line {
    /// "sample" or "fresh".
    kind: String,
    delta_index: usize,
    index: u64,
    spectrum: Vec<f64>,
    g: GMatrix,
    failed: bool,
    stick: bool,
    /// The window moments of ROP, TOB and WOB (absent from caches made before them).
    #[serde(default)]
    channels: Option<Channels>,
}

fn job(args: &Args) -> PreparedJob {
    JobSpec::from_json(&format!(
        r#"{{"name": "coverage-study",
            "model": {{"preset": "axial-torsional", "params": {{"dt": 0.001}}}},
            "experiment": {{"synthetic": {{"delta": 0.06, "seed": 2024}}}},
            "sampling": {{"seed": {}, "min_realizations": {n}, "max_realizations": {n}}}}}"#,
        args.seed,
        n = args.n
    ))
    .expect("valid spec")
    .prepare()
    .expect("valid job")
}

fn read_cache(args: &Args) -> Vec<Line> {
    let Ok(f) = std::fs::File::open(&args.cache) else {
        return Vec::new();
    };
    std::io::BufReader::new(f)
        .lines()
        .map_while(Result::ok)
        .filter_map(|l| serde_json::from_str(&l).ok())
        .collect()
}

fn simulate(args: &Args) {
    let job = job(args);
    let done: std::collections::BTreeSet<(String, usize, u64)> = read_cache(args)
        .into_iter()
        .map(|l| (l.kind, l.delta_index, l.index))
        .collect();
    let mut todo: Vec<(String, usize, u64)> = Vec::new();
    for d in 0..job.deltas.len() {
        for i in 0..args.n {
            todo.push(("sample".into(), d, i));
        }
    }
    for i in 0..args.fresh {
        for d in 0..job.deltas.len() {
            todo.push(("fresh".into(), d, i));
        }
    }
    todo.retain(|t| !done.contains(t));
    eprintln!("{} tasks to simulate ({} cached)", todo.len(), done.len());
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&args.cache)
        .expect("open the cache");
    let mut out = BufWriter::new(file);
    let start = Instant::now();
    let mut finished = 0usize;
    for chunk in todo.chunks(20 * args.threads.max(1)) {
        // A fresh record is experiment 0 of a job whose one experiment is that germ.
        let mut per_task_jobs = Vec::new();
        for (kind, d, i) in chunk {
            if kind == "fresh" {
                let mut j = job.clone();
                j.experiments = vec![Experiment::Synthetic {
                    delta: Some(job.deltas[*d]),
                    seed: args.fresh_seed + *d as u64,
                    germ: *i,
                }];
                per_task_jobs.push((j, Task::Experiment { index: 0 }));
            } else {
                per_task_jobs.push((
                    job.clone(),
                    Task::Sample {
                        delta_index: *d,
                        index: *i,
                    },
                ));
            }
        }
        let outcomes: Vec<_> = std::thread::scope(|s| {
            let per_thread = chunk.len().div_ceil(args.threads.max(1));
            let handles: Vec<_> = per_task_jobs
                .chunks(per_thread)
                .map(|part| {
                    s.spawn(move || {
                        part.iter()
                            .map(|(j, t)| run_tasks(j, std::slice::from_ref(t), 1).remove(0))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().expect("a simulation thread"))
                .collect()
        });
        for ((kind, d, i), outcome) in chunk.iter().zip(outcomes) {
            let (o, _) = outcome.expect("simulates");
            let line = Line {
                kind: kind.clone(),
                delta_index: *d,
                index: *i,
                spectrum: o.spectrum,
                g: o.g,
                failed: o.failure.is_some(),
                stick: o.stick,
                channels: o.channels,
            };
            serde_json::to_writer(&mut out, &line).expect("write");
            out.write_all(b"\n").expect("write");
        }
        out.flush().expect("flush");
        finished += chunk.len();
        eprintln!(
            "{finished}/{} in {:.0} s",
            todo.len(),
            start.elapsed().as_secs_f64()
        );
    }
}

/// A likelihood and calibration to judge.
struct Config {
    name: &'static str,
    likelihood: &'static str,
    method: &'static str,
    /// The channels each record carries besides ω_bit.
    channels: &'static [Channel],
}

const CONFIGS: [Config; 8] = [
    Config {
        name: "seed/keep_basis",
        likelihood: "seed",
        method: "keep_basis",
        channels: &[],
    },
    Config {
        name: "seed",
        likelihood: "seed",
        method: "cross_fit",
        channels: &[],
    },
    Config {
        name: "common_basis",
        likelihood: "common_basis",
        method: "cross_fit",
        channels: &[],
    },
    Config {
        name: "learned_summary",
        likelihood: "learned_summary",
        method: "cross_fit",
        channels: &[],
    },
    Config {
        name: "common/keep_basis",
        likelihood: "common_basis",
        method: "keep_basis",
        channels: &[],
    },
    Config {
        name: "auto",
        likelihood: "auto",
        method: "cross_fit",
        channels: &[],
    },
    Config {
        name: "learned_summary + rop, tob",
        likelihood: "learned_summary",
        method: "cross_fit",
        channels: &[Channel::Rop, Channel::Tob],
    },
    Config {
        name: "learned_summary + rop, tob, wob",
        likelihood: "learned_summary",
        method: "cross_fit",
        channels: &[Channel::Rop, Channel::Tob, Channel::Wob],
    },
];

/// Per grid δ, what the fresh experiments of one configuration gave.
#[derive(Default, Clone)]
struct Tally {
    grid_opt: Vec<f64>,
    hats: Vec<f64>,
    oracle: Vec<f64>,
    set_sizes: Vec<usize>,
    covered: usize,
    covered_hat: usize,
    widths: Vec<f64>,
}

fn sd(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

fn rmse(v: &[f64], truth: f64) -> f64 {
    (v.iter().map(|x| (x - truth).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

fn judge(args: &Args, lines: &[Line]) {
    use shared::identification::{calibrate, choose_likelihood, likelihood_settings};
    use shared::stats::calibration::{DeltaSamples, Observed, belt_interval};
    use shared::stats::floor::{floor_all_g, floor_g12, oracle_delta};
    use shared::stats::grid::GridModel;
    use shared::stats::likelihood::{optimum, refine};

    let base = job(args);
    let n_delta = base.deltas.len();
    let grid: Vec<f64> = base.deltas.iter().map(|d| d.value()).collect();
    let mut samples: Vec<Vec<&Line>> = vec![Vec::new(); n_delta];
    let mut fresh: Vec<Vec<&Line>> = vec![Vec::new(); n_delta];
    for l in lines {
        let to = if l.kind == "sample" {
            &mut samples
        } else {
            &mut fresh
        };
        to[l.delta_index].push(l);
    }
    for v in samples.iter_mut().chain(fresh.iter_mut()) {
        v.sort_by_key(|l| l.index);
    }
    let usable: Vec<Vec<&Line>> = samples
        .iter()
        .map(|v| v.iter().copied().filter(|l| !l.failed).collect())
        .collect();
    let have_channels = lines.iter().all(|l| l.failed || l.channels.is_some());
    let germs: Vec<Vec<u64>> = usable
        .iter()
        .map(|v| v.iter().map(|l| l.index).collect())
        .collect();
    let gs: Vec<Vec<GMatrix>> = usable
        .iter()
        .map(|v| v.iter().map(|l| l.g).collect())
        .collect();
    println!(
        "job: {} realizations per delta (usable: {:?}), fresh records per delta: {:?}",
        args.n,
        usable.iter().map(Vec::len).collect::<Vec<_>>(),
        fresh.iter().map(Vec::len).collect::<Vec<_>>()
    );
    for &m in &args.records {
        for c in &CONFIGS {
            if !c.channels.is_empty() && !have_channels {
                println!("{} m={m}: the cache holds no channels", c.name);
                continue;
            }
            // A record as the likelihood reads it: the spectrum, then the channel features.
            let record = |l: &Line| -> Vec<f64> {
                let mut r = l.spectrum.clone();
                if let Some(ch) = l.channels {
                    ch.features_into(c.channels, &mut r);
                }
                r
            };
            let spectra: Vec<Vec<Vec<f64>>> = usable
                .iter()
                .map(|v| v.iter().map(|l| record(l)).collect())
                .collect();
            let delta_samples: Vec<DeltaSamples> = (0..n_delta)
                .map(|d| DeltaSamples {
                    spectra: &spectra[d],
                    germs: &germs[d],
                    gs: &gs[d],
                })
                .collect();
            let mut spec = base.spec.clone();
            spec.analysis.likelihood =
                serde_json::from_value(serde_json::json!(c.likelihood)).expect("likelihood");
            if let Some(cal) = spec.analysis.calibration.as_mut() {
                cal.method = serde_json::from_value(serde_json::json!(c.method)).expect("method");
            }
            spec.experiment =
                shared::job::Experiments::One(shared::job::ExperimentSpec::Synthetic {
                    delta: 0.06,
                    seed: 2024,
                    count: m as u64,
                    channels: c.channels.to_vec(),
                });
            let job = match spec.prepare() {
                Ok(j) => j,
                Err(e) => {
                    println!("{} m={m}: {e}", c.name);
                    continue;
                }
            };
            let t0 = Instant::now();
            let choice = choose_likelihood(&job, &grid, &delta_samples, m).expect("chooses");
            let mut settings = likelihood_settings(&job);
            if let Some(ch) = &choice {
                settings.likelihood = ch.chosen;
                println!("\n{} m = {m}: {ch:?}", c.name);
            }
            let model = GridModel::fit(&grid, &delta_samples, &settings).expect("fits");
            let (rows, set) = calibrate(
                &job,
                &grid,
                &delta_samples,
                &model,
                m,
                Observed {
                    index: 0,
                    delta_hat: Some(grid[0]),
                },
                choice.as_ref(),
            )
            .expect("calibrates");
            let calib_s = t0.elapsed().as_secs_f64();
            let (rows, set) = (rows.expect("rows"), set.expect("set"));
            let belt: Vec<(f64, _)> = rows
                .iter()
                .filter_map(|r| r.delta_hat.map(|c| (r.delta, c)))
                .collect();
            let mut tally = vec![Tally::default(); n_delta];
            for d in 0..n_delta {
                for group in fresh[d].chunks_exact(m) {
                    let e: Vec<Vec<f64>> = group.iter().map(|l| record(l)).collect();
                    let analyses = model.analyses(&e).expect("analyses");
                    let opt = optimum(&analyses).expect("optimum");
                    let l: Vec<f64> = analyses.iter().map(|a| a.log_likelihood).collect();
                    let hat = refine(&grid, &l);
                    let t = &mut tally[d];
                    t.grid_opt.push(grid[opt.index]);
                    t.hats.push(hat);
                    let g: Vec<GMatrix> = group.iter().map(|l| l.g).collect();
                    t.oracle.push(oracle_delta(&g).expect("oracle"));
                    let size = rows
                        .iter()
                        .filter(|r| r.acceptance.contains(&grid[opt.index]))
                        .count();
                    t.set_sizes.push(size);
                    t.covered += usize::from(rows[d].acceptance.contains(&grid[opt.index]));
                    if let Some(c) = rows[d].delta_hat {
                        t.covered_hat += usize::from(c.lo <= hat && hat <= c.hi);
                    }
                    if let Some([a, b]) = belt_interval(&belt, hat) {
                        t.widths.push(b - a);
                    }
                }
            }
            println!(
                "\n## {} (calibration {}, folds {:?}), m = {m}: claimed coverage {:.3} \
                 (delta_hat {:?}), {} pseudo-experiments, calibrated in {calib_s:.1} s",
                c.name,
                c.method,
                set.folds,
                set.coverage,
                set.delta_hat_coverage
                    .map(|c| (c * 1000.0).round() / 1000.0),
                set.pseudo_experiments
            );
            println!(
                "| δ | fresh | sd δ_opt | RMSE δ_opt | sd δ̂ | RMSE δ̂ | mean set | covered (grid) | \
                 covered (δ̂ belt) | mean interval | oracle sd | floor all G | floor G12 |"
            );
            println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
            let (mut cov, mut cov_hat, mut total) = (0, 0, 0);
            for d in 0..n_delta {
                let t = &tally[d];
                let n = t.hats.len();
                if n < 2 {
                    continue;
                }
                cov += t.covered;
                cov_hat += t.covered_hat;
                total += n;
                println!(
                    "| {:.2} | {n} | {:.4} | {:.4} | {:.4} | {:.4} | {:.1} | {:.2} | {:.2} | {:.4} | {:.4} | {:.4} | {:.4} |",
                    grid[d],
                    sd(&t.grid_opt),
                    rmse(&t.grid_opt, grid[d]),
                    sd(&t.hats),
                    rmse(&t.hats, grid[d]),
                    t.set_sizes.iter().sum::<usize>() as f64 / n as f64,
                    t.covered as f64 / n as f64,
                    t.covered_hat as f64 / n as f64,
                    if t.widths.is_empty() {
                        f64::NAN
                    } else {
                        t.widths.iter().sum::<f64>() / t.widths.len() as f64
                    },
                    sd(&t.oracle),
                    floor_all_g(grid[d], m),
                    floor_g12(grid[d], m)
                );
            }
            println!(
                "fresh coverage: grid set {cov}/{total} = {:.3}, δ̂ belt {cov_hat}/{total} = {:.3}",
                cov as f64 / total as f64,
                cov_hat as f64 / total as f64
            );
        }
    }
}

fn main() {
    let args = Args::parse();
    if args.simulate {
        simulate(&args);
        return;
    }
    let lines = read_cache(&args);
    let mut by_kind: BTreeMap<String, usize> = BTreeMap::new();
    for l in &lines {
        *by_kind.entry(l.kind.clone()).or_default() += 1;
    }
    eprintln!("cache: {by_kind:?}");
    judge(&args, &lines);
}
