//! `coordinator backup --db PATH --to FILE`: a consistent copy of a coordinator's
//! database while the service runs (docs/deploy.md, "The database").
//!
//! `VACUUM INTO` reads the database in one read transaction, so the copy is the state
//! of one instant: every committed upload in it or none of its rows, whatever the
//! writer does meanwhile (WAL readers never block the writer, nor it them). The copy is
//! compacted as it is written and is itself a database a coordinator can start from,
//! resuming the jobs that were running from their stored realizations. It is checked
//! with `PRAGMA integrity_check` before the command reports success.

use std::path::Path;

use anyhow::{Context, Result, bail};
use sqlx::ConnectOptions;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode};

use crate::config::BackupArgs;

/// Copy `db` into `to` (which must not exist) and check the copy.
pub async fn backup(db: &Path, to: &Path) -> Result<()> {
    if !db.exists() {
        bail!("--db {}: no such database", db.display());
    }
    if to.exists() {
        bail!(
            "--to {}: the file exists; a backup never overwrites",
            to.display()
        );
    }
    let target = to
        .to_str()
        .with_context(|| format!("--to {}: the path is not UTF-8", to.display()))?;
    // A plain reader: no migration, no write; the service's WAL is read as it stands.
    let mut conn = SqliteConnectOptions::new()
        .filename(db)
        .read_only(true)
        .busy_timeout(std::time::Duration::from_secs(30))
        .connect()
        .await
        .with_context(|| format!("--db {}: opening the database", db.display()))?;
    sqlx::query("VACUUM INTO ?")
        .bind(target)
        .execute(&mut conn)
        .await
        .with_context(|| format!("copying {} into {}", db.display(), to.display()))?;
    drop(conn);
    check(to).await
}

/// `PRAGMA integrity_check` of the database at `path`: "ok", or the problems it lists.
pub async fn check(path: &Path) -> Result<()> {
    let mut conn = SqliteConnectOptions::new()
        .filename(path)
        .read_only(true)
        .journal_mode(SqliteJournalMode::Delete)
        .connect()
        .await
        .with_context(|| format!("opening the copy {}", path.display()))?;
    let report: Vec<String> = sqlx::query_scalar("PRAGMA integrity_check")
        .fetch_all(&mut conn)
        .await
        .with_context(|| format!("checking {}", path.display()))?;
    if report != ["ok"] {
        bail!(
            "{}: integrity_check found {} problems: {}",
            path.display(),
            report.len(),
            report.join("; ")
        );
    }
    Ok(())
}

/// The command: copy, check, and say what was written.
pub fn run(args: BackupArgs) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let started = std::time::Instant::now();
    rt.block_on(backup(&args.db, &args.to))?;
    let bytes = std::fs::metadata(&args.to).map_or(0, |m| m.len());
    println!(
        "backup: {} ({bytes} bytes, integrity_check ok) from {} in {:.1} s",
        args.to.display(),
        args.db.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}
