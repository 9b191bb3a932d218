//! `coordinator backup --db PATH --to FILE` (or `--into DIR [--keep N]`): a consistent
//! copy of a coordinator's database while the service runs (docs/deploy.md, "The
//! database").
//!
//! `VACUUM INTO` reads the database in one read transaction, so the copy is the state
//! of one instant: every committed upload in it or none of its rows, whatever the
//! writer does meanwhile (WAL readers never block the writer, nor it them). The copy is
//! compacted as it is written and is itself a database a coordinator can start from,
//! resuming the jobs that were running from their stored realizations. It is checked
//! with `PRAGMA integrity_check` before the command reports success.
//!
//! `--into DIR` names the copy by its time, so that a timer can run the same command
//! every day; it is written under a hidden name and renamed once checked, so that an
//! interrupted backup never looks like a backup, and `--keep N` then removes the
//! oldest copies beyond N.

use std::path::{Path, PathBuf};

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

/// The names of the copies `--into` writes: `drillid-<UTC time>.sqlite`.
const PREFIX: &str = "drillid-";
const SUFFIX: &str = ".sqlite";

/// Copy `db` into the directory `dir` as `drillid-<UTC time>.sqlite`, check it, then
/// keep only the newest `keep` such copies. Returns the copy and the copies removed.
pub async fn backup_into(
    db: &Path,
    dir: &Path,
    keep: Option<usize>,
) -> Result<(PathBuf, Vec<PathBuf>)> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("--into {}: making the directory", dir.display()))?;
    let name = format!("{PREFIX}{}{SUFFIX}", utc_stamp().await?);
    let partial = dir.join(format!(".{name}.partial"));
    let to = dir.join(&name);
    if to.exists() {
        bail!(
            "{}: the file exists; a backup never overwrites",
            to.display()
        );
    }
    if let Err(e) = backup(db, &partial).await {
        let _ = std::fs::remove_file(&partial);
        return Err(e);
    }
    std::fs::rename(&partial, &to)
        .with_context(|| format!("renaming {} to {}", partial.display(), to.display()))?;
    let removed = match keep {
        Some(keep) => rotate(dir, keep)?,
        None => Vec::new(),
    };
    Ok((to, removed))
}

/// Now in UTC as `YYYYMMDDTHHMMSS.sssZ` (SQLite's clock, as the store's timestamps):
/// names that sort as the times they stand for.
async fn utc_stamp() -> Result<String> {
    let mut conn = SqliteConnectOptions::new()
        .in_memory(true)
        .connect()
        .await?;
    Ok(
        sqlx::query_scalar("SELECT strftime('%Y%m%dT%H%M%fZ', 'now')")
            .fetch_one(&mut conn)
            .await?,
    )
}

/// Remove the oldest `drillid-*.sqlite` of `dir` beyond the newest `keep`.
fn rotate(dir: &Path, keep: usize) -> Result<Vec<PathBuf>> {
    let mut copies: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(PREFIX) && n.ends_with(SUFFIX))
        })
        .collect();
    copies.sort();
    let old = copies.len().saturating_sub(keep);
    let removed: Vec<PathBuf> = copies.drain(..old).collect();
    for path in &removed {
        std::fs::remove_file(path).with_context(|| format!("removing {}", path.display()))?;
    }
    Ok(removed)
}

/// The command: copy, check, and say what was written (and removed).
pub fn run(args: BackupArgs) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let started = std::time::Instant::now();
    let (to, removed) = match (&args.to, &args.into) {
        (Some(to), _) => {
            rt.block_on(backup(&args.db, to))?;
            (to.clone(), Vec::new())
        }
        (None, Some(dir)) => {
            let keep = args.keep.map(|k| usize::try_from(k).unwrap_or(usize::MAX));
            rt.block_on(backup_into(&args.db, dir, keep))?
        }
        // clap: --to is required unless --into is given.
        (None, None) => bail!("give --to FILE or --into DIR"),
    };
    let bytes = std::fs::metadata(&to).map_or(0, |m| m.len());
    println!(
        "backup: {} ({bytes} bytes, integrity_check ok) from {} in {:.1} s",
        to.display(),
        args.db.display(),
        started.elapsed().as_secs_f64()
    );
    for path in removed {
        println!("removed the older backup {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn backups_into_a_directory_are_named_by_time_and_rotated() {
        let dir = std::env::temp_dir().join(format!(
            "drillid-backup-into-{}-{:?}",
            std::process::id(),
            std::time::SystemTime::now()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("db.sqlite");
        let store = crate::store::Store::open(&db).await.unwrap();
        let into = dir.join("backups");
        // Not a copy: another name, and an interrupted backup's hidden file.
        std::fs::create_dir_all(&into).unwrap();
        std::fs::write(into.join("notes.txt"), "kept").unwrap();
        std::fs::write(
            into.join(".drillid-20200101T000000.000Z.sqlite.partial"),
            "",
        )
        .unwrap();
        let mut made = Vec::new();
        for _ in 0..3 {
            let (to, removed) = backup_into(&db, &into, Some(2)).await.unwrap();
            let name = to.file_name().unwrap().to_str().unwrap().to_string();
            // drillid-YYYYMMDDTHHMMSS.sssZ.sqlite
            assert_eq!(
                name.len(),
                "drillid-20261221T010203.456Z.sqlite".len(),
                "{name}"
            );
            assert!(
                name.starts_with("drillid-2") && name.ends_with("Z.sqlite"),
                "{name}"
            );
            made.push(to);
            // The oldest beyond two, and nothing else.
            let expect: Vec<PathBuf> = made
                .len()
                .checked_sub(3)
                .map(|i| made[i].clone())
                .into_iter()
                .collect();
            assert_eq!(removed, expect);
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        }
        let mut left: Vec<String> = std::fs::read_dir(&into)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        let mut expect: Vec<String> = made[1..]
            .iter()
            .map(|p| p.file_name().unwrap().to_str().unwrap().to_string())
            .collect();
        expect.insert(0, ".drillid-20200101T000000.000Z.sqlite.partial".into());
        expect.push("notes.txt".into());
        assert_eq!(left, expect);
        check(&made[2]).await.unwrap();
        store.close().await;
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
