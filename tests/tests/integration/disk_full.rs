//! A coordinator whose disk fills up (docs/deploy.md, "The database"): its database on
//! a small tmpfs mounted by the test, a real worker uploading, and a ballast file that
//! takes the last free byte. The uploads are then refused with 503 (SQLITE_FULL), and
//! retried by the worker; once the ballast is removed the job finishes with the
//! library's bytes, so no stored row was lost, and the database is whole.
//!
//! Mounting needs root (`mount -t tmpfs`): without it the test says so and passes; with
//! `CI=true` it fails. The same refusals without a mount are tested against
//! `serve --max-database-size` in the coordinator's own tests (coordinator/tests/service/space.rs).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use drillid_tests::{Cell, Coordinator, TempDir, Worker, query, wait_for};

use crate::service::{LONG, MEDIUM, POLL, assert_result_is_reference, bins, follow};

/// A tmpfs of `size` mounted at `dir` for the test's life.
struct Mount(PathBuf);

impl Mount {
    /// None (the test skips) when this process may not mount; a failure with `CI=true`.
    fn tmpfs(dir: &Path, size: &str) -> Option<Mount> {
        std::fs::create_dir_all(dir).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .output();
        match out {
            Ok(o) if o.status.success() => Some(Mount(dir.to_path_buf())),
            other => {
                let why = match other {
                    Ok(o) => String::from_utf8_lossy(&o.stderr).trim().to_string(),
                    Err(e) => e.to_string(),
                };
                assert!(
                    std::env::var("CI").as_deref() != Ok("true"),
                    "CI=true and `mount -t tmpfs` fails ({why}): the disk-full test needs root"
                );
                eprintln!("skipped: `mount -t tmpfs` fails ({why}); the disk-full test needs root");
                None
            }
        }
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Write zeros to `path` until the file system has no byte left; the bytes written.
fn fill(path: &Path) -> u64 {
    let mut file = std::fs::File::create(path).unwrap();
    let chunk = vec![0u8; 64 << 10];
    let mut written = 0u64;
    let mut size = chunk.len();
    while size > 0 {
        match file.write(&chunk[..size]) {
            Ok(n) => written += n as u64,
            // Full: finish the last blocks with smaller writes.
            Err(_) => size /= 2,
        }
    }
    let _ = file.sync_all();
    written
}

#[test]
fn a_full_disk_refuses_uploads_with_503_and_the_job_finishes_when_space_returns() {
    let b = bins();
    let dir = TempDir::new("disk-full");
    let Some(mount) = Mount::tmpfs(&dir.path().join("fs"), "16m") else {
        return;
    };
    let db = mount.0.join("db.sqlite");
    let coordinator = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let http = coordinator.client();
    let id = http.submit(MEDIUM);
    let _worker = Worker::start(&b.worker, &coordinator.url, 2, dir.path(), "w1", &[]);
    wait_for(LONG, POLL, || {
        let job = http.job(&id);
        (job["progress"]["realizations_done"].as_u64() >= Some(6)).then_some(())
    })
    .expect("some realizations stored");

    let ballast = mount.0.join("ballast");
    let filled = fill(&ballast);
    let at_full = http.job(&id)["progress"]["realizations_done"]
        .as_u64()
        .unwrap();
    eprintln!("the disk is full: {filled} B of ballast, {at_full} realizations stored");
    // The uploads are refused, and the worker retries them.
    wait_for(LONG, POLL, || {
        (http.metric("drillid_writes_refused_full_total") >= Some(2.0)).then_some(())
    })
    .unwrap_or_else(|| panic!("no upload refused on a full disk: {}", coordinator.log()));
    let job = http.job(&id);
    assert_eq!(job["state"], "running", "{job}");
    let stored = job["progress"]["realizations_done"].as_u64().unwrap();
    assert!(stored >= at_full, "rows went missing: {stored} < {at_full}");
    let log = coordinator.log();
    let refusals: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("database full"))
        .collect();
    assert!(!refusals.is_empty(), "{log}");
    eprintln!(
        "{stored} realizations stored while full; the first refusal logged:\n{}",
        refusals[0]
    );

    // Space returns: the job goes on by itself, to the library's bytes.
    std::fs::remove_file(&ballast).unwrap();
    follow(&http, &id);
    assert_result_is_reference(&http, &id, MEDIUM);
    let report = query(&db, "PRAGMA integrity_check");
    assert!(
        matches!(&report[0][0], Cell::Text(t) if t == "ok"),
        "{report:?}"
    );
    drop(coordinator);
}
