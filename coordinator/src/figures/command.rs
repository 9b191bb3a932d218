//! `coordinator figures RESULT.json [--out DIR]`: the figures of a saved result, offline
//! — the same files as `coordinator local` writes and the same bytes as
//! `GET /v1/jobs/{id}/figures/{name}.svg` serves (docs/api.md).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use shared::identification::{IdentificationResult, RESULT_SCHEMA_VERSION};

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

/// Write every figure of the result under `--out` (default: the result's directory),
/// creating it if needed; prints where they went.
pub fn run(args: FiguresArgs) -> Result<()> {
    let result = read_result(&args.result)?;
    let out: PathBuf = match args.out {
        Some(dir) => dir,
        None => match args.result.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        },
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let written = super::write_all(&result, &out)
        .with_context(|| format!("writing the figures under {}", out.display()))?;
    println!("figures: {} SVG files in {}", written.len(), out.display());
    Ok(())
}
