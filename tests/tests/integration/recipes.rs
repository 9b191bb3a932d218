//! The README's client recipes, run as written against a real coordinator over HTTPS
//! with a tokens file (README.md, "From your machine, with the `coordinator` client" and
//! "With curl"): each fenced block is taken out of README.md and run by `bash -eu -o
//! pipefail` in a fresh environment (`env -i`) that holds only `PATH`, `HOME` and the
//! three variables the recipes name (`DRILLID_URL`, `DRILLID_CA_CERT`,
//! `DRILLID_TOKEN_FILE`).
//!
//! Two things differ from a user's machine, and only these: the block's first line, which
//! says where the coordinator is (`export DRILLID_URL=https://coord:8080 …`), is replaced
//! by the test's own coordinator (`https://127.0.0.1:PORT`, with the CA and token files
//! it made); and the directory the recipes run in has, as `examples/axial-torsional.json`,
//! the small job of the service tests, so that CI does not spend the example's minutes.
//! Every other line runs byte for byte as the README prints it.
//!
//! Also: `coordinator wait` on a cancelled job exits 4; a refused call exits 1 with the
//! coordinator's message; an unknown token is refused naming 401.

use std::path::Path;
use std::process::{Command, Output};

use drillid_tests::{TempDir, Worker};
use serde_json::Value;

use crate::service::{SMALL, bins, reference};
use crate::tls::Pki;

const ALICE: &str = "alice-token-0123456789abcdef";
const WORKER: &str = "worker-token-0123456789abcdef";

/// The first fenced block after the heading `heading` of README.md.
fn readme_block(heading: &str) -> String {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../README.md"))
        .expect("README.md");
    let at = readme
        .find(&format!("\n{heading}\n"))
        .unwrap_or_else(|| panic!("README.md has no heading {heading:?}"));
    let rest = &readme[at..];
    let open = rest
        .find("```sh\n")
        .expect("a ```sh block after the heading")
        + 6;
    let close = rest[open..].find("```").expect("the block ends") + open;
    rest[open..close].to_string()
}

/// Run `script` with bash in `dir`, with only `env` (and `PATH`, `HOME`) set.
fn run(dir: &Path, path: &str, env: &[(&str, String)], script: &str) -> Output {
    let mut command = Command::new("/usr/bin/env");
    command
        .current_dir(dir)
        .arg("-i")
        .arg(format!("PATH={path}"))
        .arg(format!("HOME={}", dir.display()));
    for (name, value) in env {
        command.arg(format!("{name}={value}"));
    }
    command
        .args(["bash", "-eu", "-o", "pipefail", "-c", script])
        .output()
        .expect("bash runs")
}

fn shown(out: &Output) -> String {
    format!(
        "exit {}\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn the_readmes_client_and_curl_recipes_run_as_written_over_https() {
    let b = bins();
    let pki = Pki::new("recipes");
    let clients = pki.dir.path().join("client-tokens");
    std::fs::write(&clients, format!("alice {ALICE}\n")).unwrap();
    let worker_token = pki.dir.path().join("worker-token");
    std::fs::write(&worker_token, format!("{WORKER}\n")).unwrap();
    for f in [&clients, &worker_token] {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(f, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let c = pki.serve(&[
        "--client-tokens",
        clients.to_str().unwrap(),
        "--worker-token-file",
        worker_token.to_str().unwrap(),
    ]);
    let url = format!("https://127.0.0.1:{}", c.addr.port());
    let _w = Worker::start(
        &b.worker,
        &url,
        2,
        pki.dir.path(),
        "w-recipes",
        &[
            "--ca-cert",
            pki.ca.to_str().unwrap(),
            "--token-file",
            worker_token.to_str().unwrap(),
        ],
    );

    // The user's directory: the CA, the token file, the job, and `coordinator` on PATH.
    let home = TempDir::new("recipes-home");
    let dir = home.path();
    std::fs::write(dir.join("ca.crt"), &pki.ca_pem).unwrap();
    std::fs::write(dir.join("my-token"), format!("{ALICE}\n")).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(dir.join("my-token"), std::fs::Permissions::from_mode(0o600))
            .unwrap();
    }
    std::fs::create_dir_all(dir.join("examples")).unwrap();
    std::fs::write(dir.join("examples/axial-torsional.json"), SMALL).unwrap();
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    std::os::unix::fs::symlink(&b.coordinator, bin.join("coordinator")).unwrap();
    let path = format!("{}:/usr/local/bin:/usr/bin:/bin", bin.display());
    let env = [
        ("DRILLID_URL", url.clone()),
        ("DRILLID_CA_CERT", "ca.crt".to_string()),
        ("DRILLID_TOKEN_FILE", "my-token".to_string()),
    ];
    let expected: Value = serde_json::from_slice(&reference(SMALL)).unwrap();

    // The client recipe, its first line (where the coordinator is) replaced by `env`.
    let client = readme_block("### From your machine, with the `coordinator` client");
    let (first, rest) = client.split_once('\n').unwrap();
    assert!(
        first.starts_with("export DRILLID_URL=")
            && first.contains("DRILLID_CA_CERT=")
            && first.contains("DRILLID_TOKEN_FILE="),
        "the recipe starts by saying where the coordinator is: {first}"
    );
    let out = run(dir, &path, &env, rest);
    assert!(out.status.success(), "{}", shown(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.starts_with("alice\n"), "whoami: {}", shown(&out));
    let result: Value =
        serde_json::from_slice(&std::fs::read(dir.join("result.json")).unwrap()).unwrap();
    assert_eq!(
        result, expected,
        "the client's result.json is the library's"
    );
    let csv = std::fs::read_to_string(dir.join("result.csv")).unwrap();
    assert_eq!(
        csv,
        shared::table::per_delta_csv(&serde_json::from_value(expected.clone()).unwrap())
    );
    let figures = std::fs::read_dir(dir.join("figures")).unwrap().count();
    assert!(figures >= 10, "{figures} figures: {}", shown(&out));
    assert!(
        stdout.contains("done") && stdout.contains("alice"),
        "list --mine: {stdout}"
    );

    // The curl recipe, in the same directory and environment: the same job, whose
    // realizations the first submit stored, is done at once with the same result.
    for f in ["result.json", "result.csv"] {
        std::fs::remove_file(dir.join(f)).unwrap();
    }
    let out = run(dir, &path, &env, &readme_block("### With curl"));
    assert!(out.status.success(), "{}", shown(&out));
    let result: Value =
        serde_json::from_slice(&std::fs::read(dir.join("result.json")).unwrap()).unwrap();
    assert_eq!(result, expected, "curl's result.json is the library's");
    assert_eq!(
        std::fs::read_to_string(dir.join("result.csv")).unwrap(),
        csv
    );
    let svg = std::fs::read_to_string(dir.join("fig3b.svg")).unwrap();
    assert!(
        svg.starts_with("<svg") || svg.starts_with("<?xml"),
        "{svg:.80}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("job "), "{}", shown(&out));
    assert!(stdout.contains(r#""user":"alice""#), "{}", shown(&out));
    assert!(
        std::fs::read_to_string(dir.join("metrics.txt"))
            .unwrap()
            .contains("drillid_"),
        "metrics"
    );

    // `wait` on a cancelled job exits 4; the job is another seed's, so nothing is reused.
    let other = SMALL.replace(r#""seed": 7"#, r#""seed": 8"#);
    std::fs::write(dir.join("other.json"), other).unwrap();
    let out = run(
        dir,
        &path,
        &env,
        "ID=$(coordinator submit other.json)\ncoordinator cancel \"$ID\"\n\
         set +e\ncoordinator wait \"$ID\" --interval 0.2\necho \"wait: $?\"",
    );
    assert!(out.status.success(), "{}", shown(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("wait: 4"),
        "{}",
        shown(&out)
    );
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("was cancelled"),
        "{}",
        shown(&out)
    );

    // A record's path is read by the client beside its job file and sent as content: the
    // dry run answers the spec the coordinator would store.
    let examples = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples");
    for f in ["axial-torsional-record.json", "axial-torsional-record.csv"] {
        std::fs::copy(format!("{examples}/{f}"), dir.join("examples").join(f)).unwrap();
    }
    let out = run(
        dir,
        &path,
        &env,
        "coordinator submit --dry-run examples/axial-torsional-record.json",
    );
    assert!(out.status.success(), "{}", shown(&out));
    let plan: Value = serde_json::from_slice(&out.stdout).expect("the plan as JSON");
    let record = &plan["spec"]["experiment"]["record"];
    let csv_text =
        std::fs::read_to_string(format!("{examples}/axial-torsional-record.csv")).unwrap();
    assert_eq!(record["content"], csv_text, "the file's text, sent");
    assert!(record.get("path").is_none(), "{record:.200}");
    assert!(plan["cpu_seconds"]["per_realization"].as_f64().unwrap() > 0.0);

    // A refusal: exit 1 and the coordinator's words, for an unknown job and a bad token.
    let out = run(dir, &path, &env, "coordinator status no-such-job");
    assert_eq!(out.status.code(), Some(1), "{}", shown(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("refused (404)"),
        "{}",
        shown(&out)
    );
    std::fs::write(dir.join("wrong-token"), "not-a-token-of-anyone-here\n").unwrap();
    let wrong = [
        env[0].clone(),
        env[1].clone(),
        ("DRILLID_TOKEN_FILE", "wrong-token".to_string()),
    ];
    let out = run(dir, &path, &wrong, "coordinator whoami");
    assert_eq!(out.status.code(), Some(1), "{}", shown(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("refused (401)"),
        "{}",
        shown(&out)
    );
    // Without the CA the certificate is not trusted, and the message says what to pass.
    let out = run(
        dir,
        &path,
        &[env[0].clone(), env[2].clone()],
        "coordinator whoami",
    );
    assert_eq!(out.status.code(), Some(1), "{}", shown(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--ca-cert"),
        "{}",
        shown(&out)
    );
}
