//! One renderer, three ways to a job's figures, the same bytes (docs/api.md, README):
//! `GET /v1/jobs/{id}/figures/{name}.svg` of a real `coordinator serve` with a real
//! worker, `coordinator figures result.json --out DIR` on the result it served, and
//! `coordinator local` on the same spec. And `coordinator figures` on a missing or
//! malformed result exits non-zero, naming the file and the fault.

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Output};

use drillid_tests::{Coordinator, TempDir, Worker};

use crate::local::LOCAL as SPEC;
use crate::service::{bins, follow};

fn coordinator(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(bins().coordinator)
        .args(args)
        .env_remove("DRILLID_WORKER_BIN")
        .env_remove("RUST_LOG")
        .output()
        .expect("the coordinator runs")
}

/// The `*.svg` files of a directory, by name.
fn svgs(dir: &Path) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".svg"))
        .collect()
}

#[test]
fn the_service_the_offline_command_and_local_write_the_same_figures() {
    let b = bins();
    let dir = TempDir::new("figures");
    let c = Coordinator::start(
        &b.coordinator,
        &dir.path().join("db.sqlite"),
        "127.0.0.1:0",
        &[],
    );
    let _worker = Worker::start(&b.worker, &c.url, 2, dir.path(), "w0", &[]);
    let http = c.client();
    let id = http.submit(SPEC);
    let early = http.get(&format!("/v1/jobs/{id}/figures"));
    // Seconds of work: the job cannot be done yet, so the list is refused.
    assert_eq!(early.status, 409, "{}", early.text());
    follow(&http, &id);

    // The service: the list, then each figure.
    let listed = http.get(&format!("/v1/jobs/{id}/figures"));
    assert_eq!(listed.status, 200, "{}", listed.text());
    let names: Vec<String> = listed.json()["figures"]
        .as_array()
        .expect("figures")
        .iter()
        .map(|f| f["name"].as_str().expect("name").to_string())
        .collect();
    assert_eq!(names.len(), 12, "{names:?}");
    assert!(names.iter().any(|n| n == "fig6-calibration"), "{names:?}");
    let served: Vec<(String, Vec<u8>)> = names
        .iter()
        .map(|name| {
            let r = http.get(&format!("/v1/jobs/{id}/figures/{name}.svg"));
            assert_eq!(r.status, 200, "{name}: {}", r.text());
            assert!(r.body.starts_with(b"<svg "), "{name}");
            (format!("{name}.svg"), r.body)
        })
        .collect();
    let result = http.get(&format!("/v1/jobs/{id}/result"));
    assert_eq!(result.status, 200);
    let result_json = dir.path().join("result.json");
    std::fs::write(&result_json, &result.body).unwrap();

    // Offline, from the result the service gave.
    let offline = dir.path().join("offline");
    let run = coordinator(&[
        "figures".as_ref(),
        result_json.as_os_str(),
        "--out".as_ref(),
        offline.as_os_str(),
    ]);
    assert!(
        run.status.success(),
        "coordinator figures: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("figures: 12 SVG files in"));

    // `coordinator local` on the same spec.
    let job = dir.path().join("job.json");
    std::fs::write(&job, SPEC).unwrap();
    let local = dir.path().join("local");
    let run = coordinator(&[
        "local".as_ref(),
        job.as_os_str(),
        "--out".as_ref(),
        local.as_os_str(),
        "--worker-bin".as_ref(),
        b.worker.as_os_str(),
    ]);
    assert!(
        run.status.success(),
        "coordinator local: {}",
        String::from_utf8_lossy(&run.stderr)
    );

    // The table: the service's and `coordinator local`'s, the same bytes.
    let table = http.get(&format!("/v1/jobs/{id}/result.csv"));
    assert_eq!(table.status, 200, "{}", table.text());
    let written = std::fs::read(local.join("result.csv")).expect("local writes result.csv");
    assert!(
        written == table.body,
        "coordinator local's result.csv differs from GET /v1/jobs/{{id}}/result.csv"
    );

    let expected: BTreeSet<String> = served.iter().map(|(n, _)| n.clone()).collect();
    for (what, out) in [
        ("coordinator figures", &offline),
        ("coordinator local", &local),
    ] {
        assert_eq!(svgs(out), expected, "{what} wrote other files");
        for (name, bytes) in &served {
            let written = std::fs::read(out.join(name)).unwrap();
            assert!(
                &written == bytes,
                "{what}: {name} differs from GET /v1/jobs/{{id}}/figures/{name}"
            );
        }
    }
}

#[test]
fn a_missing_or_malformed_result_is_named() {
    let dir = TempDir::new("figures-bad");
    let out = dir.path().join("out");
    let missing = dir.path().join("no-such-result.json");
    let not_json = dir.path().join("not-json.json");
    std::fs::write(&not_json, "this is not JSON").unwrap();
    let not_a_result = dir.path().join("other.json");
    std::fs::write(&not_a_result, r#"{"name": "x", "delta_opt": 0.05}"#).unwrap();
    for (file, says) in [
        (&missing, "reading the result"),
        (&not_json, "is not the result of a drillid job"),
        (&not_a_result, "missing field"),
    ] {
        let run = coordinator(&[
            "figures".as_ref(),
            file.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
        ]);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(
            !run.status.success(),
            "{}: exit {:?}",
            file.display(),
            run.status
        );
        assert!(
            stderr.contains(&*file.to_string_lossy()) && stderr.contains(says),
            "{}: {stderr}",
            file.display()
        );
    }
    assert!(!out.exists() || svgs(&out).is_empty(), "nothing written");
}
