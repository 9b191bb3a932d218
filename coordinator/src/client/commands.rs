//! Each client command: its calls of the API (docs/api.md) and what it prints. Data go to
//! stdout (an id, a table, a result), everything for the person to stderr, so that
//! `ID=$(coordinator submit job.json)` and `coordinator result ID --format csv > r.csv`
//! work in a script.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use reqwest::Method;
use serde_json::Value;

use super::progress::Progress;
use super::{Client, refusal};
use crate::config::{
    FiguresArgs, JobArgs, ListArgs, ListOrder, PurgeArgs, ResultArgs, ResultFormat, SubmitArgs,
    WaitArgs,
};

/// The exit status of `wait` for a job that failed.
pub const EXIT_FAILED: u8 = 3;
/// The exit status of `wait` for a job that was cancelled.
pub const EXIT_CANCELLED: u8 = 4;
/// The exit status of `wait` when `--timeout` passed first.
pub const EXIT_TIMEOUT: u8 = 5;

/// Run `body` on a runtime of its own: a client command makes a few calls, one at a
/// time.
fn block_on<T>(body: impl std::future::Future<Output = Result<T>>) -> Result<T> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the client's runtime")?
        .block_on(body)
}

/// A job id as the path takes it: checked here so that a typo gets a clear message
/// instead of the path's `404`.
fn job_path(id: &str) -> Result<String> {
    if !crate::http::params::is_job_id(id) {
        bail!("'{id}' is not a job id (1 to 64 letters, digits, '-' or '_')");
    }
    Ok(format!("/v1/jobs/{id}"))
}

/// `coordinator submit JOB.json`: the spec read (records' paths inlined), posted; the id
/// on stdout.
pub fn submit(args: SubmitArgs) -> Result<ExitCode> {
    let (text, shown) = if args.job == Path::new("-") {
        let mut text = String::new();
        std::io::Read::read_to_string(&mut std::io::stdin(), &mut text)
            .context("reading the job from stdin")?;
        // A record's path is read relative to the working directory.
        let text = super::inline_record_files(&text, Path::new("stdin"))?;
        (text, "stdin".to_string())
    } else {
        let text = std::fs::read_to_string(&args.job)
            .with_context(|| format!("reading the job {}", args.job.display()))?;
        // A record's path is read here: the coordinator reads no client's files.
        let text = super::inline_record_files(&text, &args.job)?;
        (text, args.job.display().to_string())
    };
    let client = Client::new(&args.connection)?;
    block_on(async {
        let path = if args.dry_run {
            "/v1/jobs?dry_run=true"
        } else {
            "/v1/jobs"
        };
        let answer = client
            .call(Method::POST, path, Some(text.into_bytes()))
            .await?;
        if !answer.status.is_success() {
            bail!(
                "the job {shown} was {}",
                refusal(answer.status, &answer.body)
            );
        }
        if args.dry_run {
            std::io::stdout().write_all(&answer.body)?;
            println!();
            return Ok(ExitCode::SUCCESS);
        }
        let body = answer.json()?;
        let id = body["id"]
            .as_str()
            .ok_or_else(|| anyhow!("the coordinator's answer has no id: {body}"))?;
        println!("{id}");
        eprintln!(
            "submitted {shown}: {}{}",
            client.base(),
            body["status_url"].as_str().unwrap_or_default()
        );
        Ok(ExitCode::SUCCESS)
    })
}

/// `coordinator status ID`.
pub fn status(args: JobArgs) -> Result<ExitCode> {
    let client = Client::new(&args.connection)?;
    let path = job_path(&args.id)?;
    block_on(async {
        let answer = client.get(&path).await?;
        if args.json {
            std::io::stdout().write_all(&answer.body)?;
            println!();
        } else {
            print!("{}", summary(&answer.json()?));
        }
        Ok(ExitCode::SUCCESS)
    })
}

/// The job view as a few lines a person reads.
fn summary(job: &Value) -> String {
    let mut out = String::new();
    let text = |v: &Value| v.as_str().map_or_else(|| v.to_string(), str::to_string);
    out += &format!(
        "job {}  {}  owner {}  priority {}\n",
        text(&job["id"]),
        text(&job["name"]),
        text(&job["owner"]),
        job["priority"]
    );
    out += &format!(
        "state {}  realizations {}/{}",
        text(&job["state"]),
        job["progress"]["realizations_done"],
        job["progress"]["realizations_planned"]
    );
    if let Some(reused) = job["progress"]["reused"].as_u64().filter(|r| *r > 0) {
        out += &format!(" ({reused} reused)");
    }
    out.push('\n');
    let queue = &job["queue"];
    if let Some(position) = queue["position"].as_u64() {
        out += &format!("queue position {position}");
        if let Some(rate) = queue["realizations_per_second"].as_f64() {
            out += &format!(", {rate:.1} realizations/s");
        }
        if let Some(eta) = queue["eta_seconds"].as_f64() {
            out += &format!(", at most {} left", super::progress::eta_text(eta));
        }
        out.push('\n');
    }
    if let Some(deltas) = job["deltas"].as_array() {
        out += &format!(
            "{:>10} {:>8} {:>8} {:>10} {:>12}\n",
            "delta", "stored", "planned", "converged", "conv"
        );
        for d in deltas {
            let converged = if d["converged"] == true {
                format!("n_s {}", d["n_s"])
            } else if d["failed"] == true {
                "failed".to_string()
            } else {
                "no".to_string()
            };
            let conv = d["conv"]
                .as_f64()
                .map_or(String::new(), |c| format!("{c:.3e}"));
            // A JSON value's Display ignores the width: the counts as text first.
            out += &format!(
                "{:>10.4} {:>8} {:>8} {:>10} {:>12}\n",
                d["delta"].as_f64().unwrap_or(f64::NAN),
                d["realizations"].to_string(),
                d["planned"].to_string(),
                converged,
                conv
            );
        }
    }
    if let Some(delta_opt) = job["result"]["delta_opt"].as_f64() {
        out += &format!("delta_opt = {delta_opt}");
        if let Some(set) = job["result"]["confidence_set"]["deltas"].as_array() {
            let values: Vec<String> = set.iter().map(Value::to_string).collect();
            out += &format!(", confidence set {{{}}}", values.join(", "));
        }
        out.push('\n');
    }
    if !job["error"].is_null() {
        out += &format!("error: {}\n", text(&job["error"]));
    }
    out
}

/// `coordinator wait ID`: the job's view every `--interval` until it ends.
pub fn wait(args: WaitArgs) -> Result<ExitCode> {
    if !(args.interval.is_finite() && args.interval > 0.0) {
        bail!(
            "--interval must be a positive number of seconds, got {}",
            args.interval
        );
    }
    if let Some(t) = args.timeout
        && !(t.is_finite() && t >= 0.0)
    {
        bail!("--timeout must be a number of seconds ≥ 0, got {t}");
    }
    let client = Client::new(&args.connection)?;
    let path = job_path(&args.id)?;
    let started = Instant::now();
    block_on(async {
        let mut progress = Progress::new();
        loop {
            let job = client.get(&path).await?.json()?;
            progress.update(&job);
            match job["state"].as_str() {
                Some("done") => {
                    progress.finish();
                    if let Some(d) = job["result"]["delta_opt"].as_f64() {
                        eprintln!("job {} is done: delta_opt = {d}", args.id);
                    }
                    return Ok(ExitCode::SUCCESS);
                }
                Some("failed") => {
                    eprintln!("job {} failed: {}", args.id, job["error"]);
                    return Ok(ExitCode::from(EXIT_FAILED));
                }
                Some("cancelled") => {
                    eprintln!("job {} was cancelled", args.id);
                    return Ok(ExitCode::from(EXIT_CANCELLED));
                }
                _ => {}
            }
            if let Some(t) = args.timeout
                && started.elapsed().as_secs_f64() >= t
            {
                eprintln!(
                    "job {} is still {} after {t} s (--timeout)",
                    args.id, job["state"]
                );
                return Ok(ExitCode::from(EXIT_TIMEOUT));
            }
            tokio::time::sleep(Duration::from_secs_f64(args.interval)).await;
        }
    })
}

/// `coordinator result ID [--format csv] [--out FILE]`.
pub fn result(args: ResultArgs) -> Result<ExitCode> {
    let client = Client::new(&args.connection)?;
    let path = job_path(&args.id)?;
    let path = match args.format {
        ResultFormat::Json => format!("{path}/result"),
        ResultFormat::Csv => format!("{path}/result.csv"),
    };
    let body = block_on(async { Ok(client.get(&path).await?.body) })?;
    match &args.out {
        Some(file) => {
            std::fs::write(file, &body).with_context(|| format!("writing {}", file.display()))?;
            eprintln!("{}", file.display());
        }
        None => std::io::stdout().write_all(&body)?,
    }
    Ok(ExitCode::SUCCESS)
}

/// `coordinator cancel ID`.
pub fn cancel(args: JobArgs) -> Result<ExitCode> {
    let client = Client::new(&args.connection)?;
    let path = job_path(&args.id)?;
    block_on(async {
        let answer = client.call(Method::DELETE, &path, None).await?.ok()?;
        if args.json {
            std::io::stdout().write_all(&answer.body)?;
            println!();
        } else {
            eprintln!("job {} is cancelled", args.id);
        }
        Ok(ExitCode::SUCCESS)
    })
}

/// `coordinator purge ID [--keep-results]`.
pub fn purge(args: PurgeArgs) -> Result<ExitCode> {
    let client = Client::new(&args.connection)?;
    let mut path = format!("{}?purge=true", job_path(&args.id)?);
    if args.keep_results {
        path += "&keep_results=true";
    }
    block_on(async {
        let body = client
            .call(Method::DELETE, &path, None)
            .await?
            .ok()?
            .json()?;
        eprintln!(
            "job {} purged: {} realizations removed{}",
            args.id,
            body["realizations_removed"],
            if body["kept_result"] == true {
                ", its result kept"
            } else {
                ""
            }
        );
        Ok(ExitCode::SUCCESS)
    })
}

/// A query string's value, percent-encoded (RFC 3986's unreserved characters kept).
fn encoded(value: &str) -> String {
    value
        .bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

/// `coordinator list`.
pub fn list(args: ListArgs) -> Result<ExitCode> {
    if !(1..=1000).contains(&args.limit) {
        bail!("--limit must be 1 to 1000, got {}", args.limit);
    }
    let client = Client::new(&args.connection)?;
    block_on(async {
        let owner = if args.mine {
            let me = client.get("/v1/whoami").await?.json()?;
            me["user"].as_str().map(str::to_string)
        } else {
            args.owner.clone()
        };
        let order = match args.order {
            ListOrder::Newest => "newest",
            ListOrder::Oldest => "oldest",
        };
        let mut query = format!("?order={order}&limit={}", args.limit);
        for (name, value) in [
            ("owner", &owner),
            ("state", &args.state),
            ("name", &args.name),
        ] {
            if let Some(v) = value {
                query += &format!("&{name}={}", encoded(v));
            }
        }
        let answer = client.get(&format!("/v1/jobs{query}")).await?;
        if args.json {
            std::io::stdout().write_all(&answer.body)?;
            println!();
            return Ok(ExitCode::SUCCESS);
        }
        let body = answer.json()?;
        let jobs = body["jobs"].as_array().cloned().unwrap_or_default();
        println!(
            "{:<36}  {:<10}  {:<12}  {:>8}  {:<24}  name",
            "id", "state", "owner", "position", "created"
        );
        for job in &jobs {
            let text = |v: &Value| v.as_str().unwrap_or_default().to_string();
            let position = job["queue"]["position"]
                .as_u64()
                .map_or(String::new(), |p| p.to_string());
            println!(
                "{:<36}  {:<10}  {:<12}  {:>8}  {:<24}  {}",
                text(&job["id"]),
                text(&job["state"]),
                text(&job["owner"]),
                position,
                text(&job["created_at"]),
                text(&job["name"])
            );
        }
        if let Some(next) = body["next_after"].as_str() {
            eprintln!("more: the next page starts after {next} (the API's `after`)");
        }
        Ok(ExitCode::SUCCESS)
    })
}

/// `coordinator whoami`.
pub fn whoami(args: crate::config::ConnectionArgs) -> Result<ExitCode> {
    let client = Client::new(&args.connection)?;
    block_on(async {
        let me = client.get("/v1/whoami").await?.json()?;
        println!("{}", me["user"].as_str().unwrap_or_default());
        Ok(ExitCode::SUCCESS)
    })
}

/// `coordinator figures ID`: every figure of a done job, as the service draws it, into
/// `--out` (default `figures-ID`).
pub fn figures(args: &FiguresArgs, id: &str) -> Result<ExitCode> {
    let client = Client::new(&args.connection)?;
    let path = job_path(id)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("figures-{id}")));
    block_on(async {
        let list = client.get(&format!("{path}/figures")).await?.json()?;
        let names: Vec<String> = list["figures"]
            .as_array()
            .map(|f| {
                f.iter()
                    .filter_map(|f| f["name"].as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
        for name in &names {
            let svg = client
                .get(&format!("{path}/figures/{name}.svg"))
                .await?
                .body;
            let file = out.join(format!("{name}.svg"));
            std::fs::write(&file, &svg).with_context(|| format!("writing {}", file.display()))?;
            if args.png {
                // Drawn from the bytes the coordinator served, as the offline command
                // draws the SVG it wrote: the same SVG, the same PNG.
                let text = std::str::from_utf8(&svg)
                    .with_context(|| format!("{name}.svg from the coordinator is not UTF-8"))?;
                crate::figures::png::write(text, args.png_scale, &out.join(format!("{name}.png")))?;
            }
        }
        println!("figures: {} SVG files in {}", names.len(), out.display());
        if args.png {
            crate::figures::png::say_written(names.len(), args.png_scale, &out);
        }
        Ok(ExitCode::SUCCESS)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_id_is_checked_before_any_call() {
        assert_eq!(job_path("0199f0c2-6b1e").unwrap(), "/v1/jobs/0199f0c2-6b1e");
        for bad in ["", "a/b", "../x", "id?x=1", &"x".repeat(65)] {
            let e = job_path(bad).unwrap_err().to_string();
            assert!(e.contains("is not a job id"), "{bad}: {e}");
        }
    }

    #[test]
    fn query_values_are_percent_encoded() {
        assert_eq!(encoded("alice"), "alice");
        assert_eq!(encoded("a b&c=d/é"), "a%20b%26c%3Dd%2F%C3%A9");
    }

    #[test]
    fn the_summary_reads_the_job_view() {
        let job = serde_json::json!({
            "id": "j1", "name": "ten-records", "owner": "alice", "priority": 2,
            "state": "running", "progress": {"realizations_done": 40, "realizations_planned": 110, "reused": 0},
            "queue": {"position": 1, "realizations_per_second": 12.5, "eta_seconds": 30.0},
            "deltas": [{"delta": 0.01, "realizations": 40, "planned": 50, "converged": false, "conv": 0.00123},
                       {"delta": 0.02, "realizations": 0, "planned": 50, "converged": true, "n_s": 50, "conv": null}],
            "result": null, "error": null
        });
        let text = summary(&job);
        assert!(
            text.contains("job j1  ten-records  owner alice  priority 2"),
            "{text}"
        );
        assert!(
            text.contains("state running  realizations 40/110\n"),
            "{text}"
        );
        assert!(
            text.contains("queue position 1, 12.5 realizations/s, at most 30 s left"),
            "{text}"
        );
        assert!(
            text.contains("    0.0200        0       50     n_s 50             \n"),
            "{text}"
        );
        assert!(!text.contains("delta_opt"), "{text}");
    }
}
