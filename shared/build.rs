//! Records the versions of the numerical dependencies from the workspace's
//! Cargo.lock, so a result can say which crates computed it (docs/method.md §5).

fn main() {
    println!("cargo:rerun-if-changed=../Cargo.lock");
    let lock = std::fs::read_to_string("../Cargo.lock").unwrap_or_default();
    let wanted = ["nalgebra", "rustfft", "rand", "rand_chacha", "statrs"];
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
}
