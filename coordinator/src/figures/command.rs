//! `coordinator figures RESULT.json [--out DIR] [--png]`: the figures of a saved result,
//! offline — the same files as `coordinator local` writes and the same bytes as
//! `GET /v1/jobs/{id}/figures/{name}.svg` serves (docs/api.md); with `--png`, a PNG of
//! each SVG beside it ([`super::png`]).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use shared::identification::{IdentificationResult, RESULT_SCHEMA_VERSION};
use shared::model::realization::RunFile;

use crate::config::FiguresArgs;

/// Read a result as `GET /v1/jobs/{id}/result` gives it (docs/result.md), naming the
/// file and what is wrong with it.
pub fn read_result(path: &Path) -> Result<IdentificationResult> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading the result {}", path.display()))?;
    let result: IdentificationResult = serde_json::from_slice(&bytes).with_context(|| {
        format!(
            "{} is not the result of a drillid job (docs/result.md)",
            path.display()
        )
    })?;
    if result.schema_version > RESULT_SCHEMA_VERSION {
        bail!(
            "{} has schema_version {}; this coordinator reads results up to {RESULT_SCHEMA_VERSION}",
            path.display(),
            result.schema_version
        );
    }
    Ok(result)
}

/// What `coordinator figures FILE` reads: a job's result, or one run of `worker
/// simulate --out`.
pub enum Drawn {
    /// A job's result (docs/result.md).
    Result(Box<IdentificationResult>),
    /// One run of `worker simulate --out`.
    Run(Box<RunFile>),
}

/// Read FILE as a result (docs/result.md) or, when it has the keys of one, as a run of
/// `worker simulate --out` (docs/api.md, "One run on the command line"), naming the file and what is wrong with it.
pub fn read_drawn(path: &Path) -> Result<Drawn> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading the result {}", path.display()))?;
    let is_run = serde_json::from_slice::<serde_json::Value>(&bytes).is_ok_and(|v| {
        v.get("record").is_some() && v.get("summary").is_some() && v.get("deltas").is_none()
    });
    if is_run {
        let run: RunFile = serde_json::from_slice(&bytes).with_context(|| {
            format!(
                "{} looks like a run of worker simulate --out but is not one (docs/api.md)",
                path.display()
            )
        })?;
        return Ok(Drawn::Run(Box::new(run)));
    }
    read_result(path).map(|r| Drawn::Result(Box::new(r)))
}

/// Write every figure of the result (or of the run) under `--out` (default: the file's
/// directory), creating it if needed; prints where they went.
///
/// An argument that names no file but is a job id (letters, digits, `-`, `_`: a file
/// name has a `.`) is a job of the coordinator of `--url`, whose figures are fetched
/// (`coordinator::client::commands::figures`).
pub fn run(args: FiguresArgs) -> Result<ExitCode> {
    if let Some(id) = args.result.to_str()
        && !args.result.exists()
        && crate::http::params::is_job_id(id)
    {
        return crate::client::commands::figures(&args, id);
    }
    let drawn = read_drawn(&args.result)?;
    let out: PathBuf = match args.out {
        Some(dir) => dir,
        None => match args.result.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        },
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let figures = match &drawn {
        Drawn::Result(result) => super::figures(result),
        Drawn::Run(run) => super::run_figures(run),
    };
    let written = super::write_figures(&figures, &out)
        .with_context(|| format!("writing the figures under {}", out.display()))?;
    println!("figures: {} SVG files in {}", written.len(), out.display());
    if args.png {
        for figure in &figures {
            super::png::write(
                &figure.svg(),
                args.png_scale,
                &out.join(format!("{}.png", figure.name)),
            )?;
        }
        super::png::say_written(figures.len(), args.png_scale, &out);
    }
    Ok(ExitCode::SUCCESS)
}
