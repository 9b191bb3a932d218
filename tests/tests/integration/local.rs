//! `coordinator local JOB.json` (the README's first command) as a user runs it: the real
//! binary, an embedded coordinator and two real worker processes, on a small job. Its
//! exit status, its output, `OUT/result.json` (docs/result.md) — byte for byte the
//! library's `identify` of the same spec — and the figures it writes; a bad job file
//! refused before anything starts, naming the field at fault; and a coordinator with no
//! worker binary to start refused at once, saying how to get one.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use drillid_tests::{TempDir, wait_exit};
use shared::identification::IdentificationResult;

use crate::service::{bins, reference};

/// The axial–torsional preset at Δt = 1e-3 s over 60 s, two δ, 10–20 realizations each,
/// the default calibration: a few seconds of work, every figure (fig6 included). The
/// figures test runs it too.
pub(crate) const LOCAL: &str = r#"{
  "name": "local",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.04, 0.08],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 5, "batch_size": 5, "min_realizations": 10, "max_realizations": 20, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// The figures `coordinator local` writes besides `result.json` (the names of
/// `coordinator::figures::write_all`).
const FIGURES: [&str; 12] = [
    "fig1a-bit-displacement.svg",
    "fig1b-axial-speed.svg",
    "fig2a-bit-rotation-speed.svg",
    "fig2b-spectrum-deterministic.svg",
    "fig3a-convergence.svg",
    "fig3b-likelihood.svg",
    "fig4a-realizations.svg",
    "fig4b-coefficient-of-variation.svg",
    "fig5-spectrum-envelope.svg",
    "fig6-calibration.svg",
    "fig6b-spread-and-floor.svg",
    "fig7-likelihood-terms.svg",
];

/// `coordinator local JOB --out OUT --worker-bin WORKER`, waited for.
fn local(job: &Path, out: &Path) -> Output {
    let b = bins();
    Command::new(&b.coordinator)
        .arg("local")
        .arg(job)
        .arg("--out")
        .arg(out)
        .arg("--worker-bin")
        .arg(&b.worker)
        .env_remove("DRILLID_WORKER_BIN")
        .env_remove("RUST_LOG")
        .output()
        .expect("coordinator local runs")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn coordinator_local_writes_the_librarys_result_and_every_figure() {
    let dir = TempDir::new("local");
    let job = dir.path().join("job.json");
    std::fs::write(&job, LOCAL).unwrap();
    let out = dir.path().join("out");
    let run = local(&job, &out);
    let (stdout, stderr) = (text(&run.stdout), text(&run.stderr));
    assert!(
        run.status.success(),
        "exit {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        run.status
    );

    // result.json: the bytes of the library's identify() of the same spec.
    let bytes = std::fs::read(out.join("result.json")).expect("result.json written");
    let result: IdentificationResult = serde_json::from_slice(&bytes).expect("result.json parses");
    assert_eq!(result.curve.len(), 2, "{:?}", result.curve);
    assert!(
        result
            .curve
            .iter()
            .all(|p| p.log_likelihood.is_finite() && p.n_s >= 10),
        "{:?}",
        result.curve
    );
    assert!(
        result.delta_opt == 0.04 || result.delta_opt == 0.08,
        "δ_opt {} is not a grid value",
        result.delta_opt
    );
    assert!(
        bytes == reference(LOCAL),
        "result.json differs from identify() of the same spec"
    );

    // Every figure, as SVG.
    for name in FIGURES {
        let svg = std::fs::read_to_string(out.join(name))
            .unwrap_or_else(|e| panic!("{name} not written: {e}"));
        assert!(
            svg.starts_with("<svg") || svg.starts_with("<?xml"),
            "{name}: {}",
            &svg[..svg.len().min(80)]
        );
        assert!(svg.trim_end().ends_with("</svg>"), "{name} is cut short");
    }
    for log in ["coordinator.log", "worker-0.log", "worker-1.log"] {
        assert!(out.join(log).is_file(), "{log} not written");
    }

    // The output ends with δ_opt and its confidence set, then where the files are.
    let lines: Vec<&str> = stdout.lines().collect();
    let [
        ..,
        verdict,
        hat_line,
        floor_line,
        result_line,
        table_line,
        figures_line,
    ] = lines[..]
    else {
        panic!("too short an output:\n{stdout}");
    };
    // Then δ̂ with its interval, and the information floor near it.
    assert!(
        hat_line.starts_with("delta_hat = ") && hat_line.contains("% interval"),
        "{hat_line}\n(stdout:\n{stdout})"
    );
    assert!(
        floor_line.starts_with("information floor at delta = ")
            && floor_line.contains("seeing all of G_b"),
        "{floor_line}"
    );
    let opt = if result.delta_opt == 0.04 {
        "0.04"
    } else {
        "0.08"
    };
    assert!(
        verdict.starts_with(&format!("delta_opt = {opt}, 90 % confidence set ")),
        "{verdict}\n(stdout:\n{stdout})"
    );
    assert!(
        verdict.contains("pseudo-experiments") && verdict.contains("coverage"),
        "{verdict}"
    );
    assert_eq!(
        result_line,
        format!("result: {}", out.join("result.json").display())
    );
    assert_eq!(
        table_line,
        format!("table: {}", out.join("result.csv").display())
    );
    assert_eq!(
        figures_line,
        format!("figures: {} SVG files in {}", FIGURES.len(), out.display())
    );
    assert!(stderr.contains("done in "), "{stderr}");
    table_reads_as_documented(&out);
}

/// `result.csv` read by Python's `csv` module, as a user's script would: its columns
/// are those docs/result.md lists under "As a table", in that order, and every field is
/// the result's own value (floats compared exactly: both sides parse the shortest
/// round-trip digits of the same f64).
fn table_reads_as_documented(out: &Path) {
    let Some(python) = drillid_tests::required_tool("python3", "apt-get install python3") else {
        return;
    };
    let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/result.md");
    let run = Command::new(python)
        .arg("-c")
        .arg(TABLE_CHECK)
        .arg(out.join("result.csv"))
        .arg(out.join("result.json"))
        .arg(docs)
        .output()
        .expect("python3 runs");
    assert!(
        run.status.success(),
        "result.csv does not read as documented:\n{}{}",
        text(&run.stdout),
        text(&run.stderr)
    );
}

/// The check of [`table_reads_as_documented`]: argv = result.csv, result.json,
/// docs/result.md.
const TABLE_CHECK: &str = r###"
import csv, json, math, re, sys
table, result, docs = sys.argv[1:4]
r = json.load(open(result))
doc = open(docs, encoding="utf-8").read()
section = doc.split("## As a table")[1].split("\n## ")[0]
documented = re.findall(r"^\| `([a-z0-9_]+)` \|", section, re.M)
with open(table, newline="") as f:
    rows = list(csv.DictReader(f))
    f.seek(0)
    header = next(csv.reader(f))
assert header == documented, f"columns {header}\n documented {documented}"
assert len(rows) == len(r["deltas"]), (len(rows), len(r["deltas"]))
cal = {c["delta"]: c for c in (r["calibration"] or [])}
floors = {x["delta"]: x for x in r.get("floors", [])}
inset = set(r["confidence_set"]["deltas"]) if r["confidence_set"] else None
def same(field, value):
    if value is None:
        assert field == "", field
    elif isinstance(value, bool):
        assert field == ("true" if value else "false"), (field, value)
    elif isinstance(value, int):
        assert int(field) == value, (field, value)
    else:
        assert float(field) == value, (field, value)
for row, d in zip(rows, r["deltas"]):
    x = d["delta"]
    c = cal.get(x)
    belt = c.get("delta_hat") if c else None
    fl = floors.get(x)
    expected = {
        "delta": x, "log_likelihood": d["log_likelihood"],
        "is_delta_opt": x == r["delta_opt"],
        "in_confidence_set": None if inset is None else x in inset,
        "n_s": d["n_s"], "drawn": d["drawn"], "n_red": d["n_red"], "residual": d["residual"],
        "converged_by_tol": d["converged_by_tol"], "stick": d["stick"], "rejected": d["rejected"],
        "refined": len(d["refined_dt"]), "failed": len(d["failed"]),
        "floor_all_g": fl and fl["all_g"], "floor_g12": fl and fl["g12"],
        "calibration_n": c and c["n"], "calibration_mean": c and c["mean"],
        "calibration_sd": c and c["sd"], "calibration_edge_fraction": c and c["edge_fraction"],
        "acceptance_min": min(c["acceptance"]) if c and c["acceptance"] else None,
        "acceptance_max": max(c["acceptance"]) if c and c["acceptance"] else None,
        "delta_hat_mean": belt and belt["mean"], "delta_hat_sd": belt and belt["sd"],
        "delta_hat_rmse": belt and belt["rmse"],
    }
    assert set(expected) == set(header), set(expected) ^ set(header)
    for k, v in expected.items():
        try:
            same(row[k], v)
        except AssertionError as e:
            raise AssertionError(f"delta {x}, column {k}: {e}")
assert any(row["is_delta_opt"] == "true" for row in rows)
print("ok", len(rows), "rows")
"###;

/// A bad job file: exit 1 before anything is started or written, and the message names
/// the file and the field at fault.
#[test]
fn coordinator_local_refuses_a_bad_job_naming_the_field() {
    let dir = TempDir::new("local-bad");
    let exp = r#""experiment": {"synthetic": {"delta": 0.06, "seed": 1}}"#;
    let cases = [
        (
            format!(r#"{{"model": {{"preset": "axial-torsional"}}, "deltas": [0.9], {exp}}}"#),
            "deltas[0]",
        ),
        (
            format!(
                r#"{{"model": {{"preset": "axial-torsional"}}, {exp}, "sampling": {{"min_realizations": "ten"}}}}"#
            ),
            "sampling.min_realizations",
        ),
        (
            format!(r#"{{"model": {{"preset": "axial-torsional"}}, {exp}, "bogus": 1}}"#),
            "bogus",
        ),
    ];
    for (k, (spec, field)) in cases.iter().enumerate() {
        let job = dir.path().join(format!("bad-{k}.json"));
        std::fs::write(&job, spec).unwrap();
        let out = dir.path().join(format!("out-{k}"));
        let run = local(&job, &out);
        let stderr = text(&run.stderr);
        assert_eq!(run.status.code(), Some(1), "{spec}: {stderr}");
        assert!(
            stderr.contains(field) && stderr.contains(&*job.to_string_lossy()),
            "{spec}: the message does not name {field} in {}: {stderr}",
            job.display()
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!out.exists(), "{spec}: {} was created", out.display());
    }
}

/// The coordinator alone in a directory, no `--worker-bin` and no `DRILLID_WORKER_BIN`:
/// exit 1 at once, the message names the coordinator's path, the build command of both
/// binaries and `--worker-bin`, and nothing is created (not even the default `out/`).
/// A `--worker-bin` that does not exist is refused the same way, naming it.
#[test]
fn coordinator_local_without_a_worker_binary_says_how_to_get_one() {
    let dir = TempDir::new("local-no-worker");
    let alone = dir
        .path()
        .join(format!("coordinator{}", std::env::consts::EXE_SUFFIX));
    std::fs::copy(&bins().coordinator, &alone).expect("copy the coordinator");
    let job = dir.path().join("job.json");
    std::fs::write(&job, LOCAL).unwrap();
    let missing = dir.path().join("no-such-worker");
    let cases: [(&[&std::ffi::OsStr], Vec<String>); 2] = [
        (
            &[],
            vec![
                format!("no worker binary next to {}", alone.display()),
                "cargo build --release --locked -p coordinator -p worker".into(),
                "--worker-bin PATH".into(),
            ],
        ),
        (
            &["--worker-bin".as_ref(), missing.as_os_str()],
            vec![format!(
                "--worker-bin (or DRILLID_WORKER_BIN) {}: no such file",
                missing.display()
            )],
        ),
    ];
    for (extra, expected) in cases {
        let mut child = Command::new(&alone)
            .arg("local")
            .arg(&job)
            .args(extra)
            .current_dir(dir.path())
            .env_remove("DRILLID_WORKER_BIN")
            .env_remove("RUST_LOG")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start the lone coordinator");
        let status = wait_exit(&mut child, Duration::from_secs(30));
        if status.is_none() {
            let _ = child.kill();
        }
        let run = child.wait_with_output().expect("its output");
        let stderr = text(&run.stderr);
        assert_eq!(
            status.and_then(|s| s.code()),
            Some(1),
            "{extra:?}: {stderr}"
        );
        for e in &expected {
            assert!(
                stderr.contains(e.as_str()),
                "{extra:?}: no '{e}' in: {stderr}"
            );
        }
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(run.stdout.is_empty(), "{}", text(&run.stdout));
        let mut left: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        let mut expected_files = vec![
            "job.json".to_string(),
            alone.file_name().unwrap().to_string_lossy().into_owned(),
        ];
        expected_files.sort();
        assert_eq!(left, expected_files, "{extra:?}: it created files");
    }
}

/// LOCAL analysed with the common-basis likelihood and a 0.8 confidence set.
const LOCAL_REANALYSED: &str = r#"{
  "name": "local",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.04, 0.08],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 5, "batch_size": 5, "min_realizations": 10, "max_realizations": 20, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000, "likelihood": "common_basis",
               "calibration": {"level": 0.8}}
}"#;

/// `coordinator reanalyze --db` on the database `coordinator local --db` leaves, as the
/// README runs it: exit 0, `result.json` the library's bytes of the revised spec, every
/// figure, the time and "nothing simulated" printed; a request that changes the window
/// is refused (exit 1, naming the field and the file) and stores no analysis.
#[test]
fn coordinator_reanalyze_gives_the_librarys_bytes_of_the_revised_spec() {
    let b = bins();
    let dir = TempDir::new("reanalyze");
    let job = dir.path().join("job.json");
    std::fs::write(&job, LOCAL).unwrap();
    let db = dir.path().join("drillid.sqlite");
    let run = Command::new(&b.coordinator)
        .arg("local")
        .arg(&job)
        .arg("--db")
        .arg(&db)
        .arg("--out")
        .arg(dir.path().join("out"))
        .arg("--worker-bin")
        .arg(&b.worker)
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", text(&run.stderr));
    let reanalyze = |request: &str, out: &str| {
        let file = dir.path().join(format!("{out}.json"));
        std::fs::write(&file, request).unwrap();
        let output = Command::new(&b.coordinator)
            .arg("reanalyze")
            .arg("--db")
            .arg(&db)
            .arg(&file)
            .arg("--out")
            .arg(dir.path().join(out))
            .env_remove("RUST_LOG")
            .output()
            .unwrap();
        (output, file)
    };
    let (run, _) = reanalyze(
        r#"{"analysis": {"likelihood": "common_basis", "calibration": {"level": 0.8}}}"#,
        "again",
    );
    let stdout = text(&run.stdout);
    assert!(run.status.success(), "{}{}", stdout, text(&run.stderr));
    assert!(
        stdout.contains("analysis 1 of job") && stdout.contains("nothing simulated"),
        "{stdout}"
    );
    let result = std::fs::read(dir.path().join("again/result.json")).unwrap();
    assert!(
        result == reference(LOCAL_REANALYSED),
        "coordinator reanalyze differs from identify() of the revised spec"
    );
    for f in FIGURES {
        assert!(dir.path().join("again").join(f).exists(), "{f}");
    }

    let (run, file) = reanalyze(r#"{"analysis": {"t_window": [20.0, 60.0]}}"#, "bad");
    let stderr = text(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("analysis.t_window") && stderr.contains(&*file.to_string_lossy()),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    let analyses = drillid_tests::query(&db, "SELECT number FROM analyses");
    assert_eq!(analyses.len(), 1, "the refused request stored an analysis");
}
