//! Build facts the binaries and results report:
//! - the versions of the numerical dependencies from the workspace's Cargo.lock, so a
//!   result can say which crates computed it (docs/method.md §5);
//! - the git commit of the source (`DRILLID_COMMIT`), with `-dirty` when tracked files
//!   differed from it when this script last ran, for the build string a worker reports
//!   (docs/api.md, "Numerics"). `DRILLID_BUILD_COMMIT` in the environment overrides it
//!   (a build from a source archive, without git); without either it is `unknown`.

use std::path::Path;
use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=../Cargo.lock");
    let lock = std::fs::read_to_string("../Cargo.lock").unwrap_or_default();
    let wanted = ["nalgebra", "libm", "rand", "rand_chacha"];
    let mut found = Vec::new();
    let mut name: Option<String> = None;
    for line in lock.lines() {
        if let Some(n) = line.strip_prefix("name = ") {
            name = Some(n.trim_matches('"').to_string());
        } else if let Some(v) = line.strip_prefix("version = ")
            && let Some(n) = name.take()
            && wanted.contains(&n.as_str())
        {
            found.push(format!("{n}={}", v.trim_matches('"')));
        }
    }
    println!("cargo:rustc-env=DRILLID_DEP_VERSIONS={}", found.join(","));
    println!("cargo:rustc-env=DRILLID_COMMIT={}", commit());
}

/// The output of `git args…` in the workspace root, if git ran and succeeded.
fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .args(args)
        .current_dir("..")
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn commit() -> String {
    println!("cargo:rerun-if-env-changed=DRILLID_BUILD_COMMIT");
    if let Ok(c) = std::env::var("DRILLID_BUILD_COMMIT")
        && !c.trim().is_empty()
    {
        return c.trim().to_string();
    }
    // Run again when HEAD moves, the branch it names moves, or the index changes.
    for dir in [
        git(&["rev-parse", "--absolute-git-dir"]),
        git(&["rev-parse", "--path-format=absolute", "--git-common-dir"]),
    ]
    .into_iter()
    .flatten()
    {
        let dir = Path::new(&dir);
        let branch = git(&["symbolic-ref", "-q", "HEAD"]);
        // Only files that exist: cargo runs the script every time for a missing one.
        for file in ["HEAD", "index", "packed-refs"]
            .into_iter()
            .chain(branch.as_deref())
        {
            let path = dir.join(file);
            if path.exists() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        }
    }
    let Some(commit) = git(&["rev-parse", "--short=12", "HEAD"]) else {
        return "unknown".into();
    };
    let dirty =
        git(&["status", "--porcelain", "--untracked-files=no"]).is_some_and(|s| !s.is_empty());
    if dirty {
        format!("{commit}-dirty")
    } else {
        commit
    }
}
