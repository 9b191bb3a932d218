//! The lateral record of the `seed` preset as a user gets it (docs/result.md,
//! "lateral"): `worker simulate` prints the summary and `--out` writes the record, which
//! `coordinator figures` draws; a seed job run by `coordinator local` carries the record
//! and summary of its deterministic run in the result, and its figures are the same
//! bytes as `coordinator figures` draws from that result.
//!
//! The runs use a D9 perturbation 50 times the default (v0_lateral = 0.05 m/s), which
//! drives the bottom assembly into the wall within 10–30 s; the default one does not
//! (docs/result.md).

use std::path::Path;
use std::process::{Command, Output};

use drillid_tests::TempDir;

use crate::service::bins;

/// The lateral figures, by file.
const LATERAL: [&str; 4] = [
    "fig8a-whirl-near-bit.svg",
    "fig8b-whirl-stabilizer.svg",
    "fig9-lateral-envelope.svg",
    "fig10-contact-force.svg",
];

fn run(bin: &Path, args: &[&std::ffi::OsStr]) -> Output {
    let out = Command::new(bin)
        .args(args)
        .env_remove("DRILLID_WORKER_BIN")
        .env_remove("RUST_LOG")
        .output()
        .expect("the binary runs");
    assert!(
        out.status.success(),
        "{} {args:?}: {}",
        bin.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn worker_simulate_prints_the_lateral_summary_and_coordinator_figures_draws_it() {
    let b = bins();
    let dir = TempDir::new("lateral-run");
    let file = dir.path().join("run.json");
    let out = run(
        &b.worker,
        &[
            "simulate".as_ref(),
            "--preset".as_ref(),
            "seed".as_ref(),
            "--delta".as_ref(),
            "0".as_ref(),
            "--window".as_ref(),
            "10,30".as_ref(),
            "--param".as_ref(),
            "t_end=30".as_ref(),
            "--param".as_ref(),
            "dt=1e-3".as_ref(),
            "--param".as_ref(),
            "v0_lateral=0.05".as_ref(),
            "--out".as_ref(),
            file.as_os_str(),
        ],
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one line of JSON");
    eprintln!("{summary}");
    // It touches the wall on the collars, pushing into it by a small fraction of the gap.
    let ratio = summary["max_r_over_gap"].as_f64().unwrap();
    assert!(ratio > 1.0 && ratio < 1.05, "{summary}");
    assert!(summary["max_r_over_gap_x"].as_f64().unwrap() >= 1400.0);
    assert!(summary["impacts"].as_u64().unwrap() > 0);
    assert!(summary["max_contact_force"].as_f64().unwrap() > 0.0);
    let fraction = summary["contact_fraction"].as_f64().unwrap();
    assert!(fraction > 0.0 && fraction < 1.0);
    assert!(["forward", "backward", "none"].contains(&summary["whirl"].as_str().unwrap()));
    assert_eq!(summary["whirl_by_station"].as_array().unwrap().len(), 3);
    // The record has the planes, sampled like ω_bit.
    let written: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
    let lateral = &written["record"]["lateral"];
    assert_eq!(lateral["stations"][0]["name"], "near_bit");
    assert_eq!(
        lateral["stations"][0]["u_y"].as_array().unwrap().len(),
        2000
    );
    assert_eq!(lateral["contact_force"].as_array().unwrap().len(), 2000);
    assert_eq!(lateral["envelope"].as_array().unwrap().len(), 161);

    let figures = dir.path().join("figures");
    let drawn = run(
        &b.coordinator,
        &[
            "figures".as_ref(),
            file.as_os_str(),
            "--out".as_ref(),
            figures.as_os_str(),
        ],
    );
    assert!(String::from_utf8_lossy(&drawn.stdout).contains("figures: 8 SVG files in"));
    for name in LATERAL {
        let svg = std::fs::read_to_string(figures.join(name)).unwrap();
        assert!(svg.starts_with("<svg "), "{name}");
    }
    let force = std::fs::read_to_string(figures.join("fig10-contact-force.svg")).unwrap();
    let impacts = summary["impacts"].as_u64().unwrap();
    assert!(
        force.contains(&format!("Wall contact force: {impacts} impacts")),
        "{force}"
    );
    let orbit = std::fs::read_to_string(figures.join("fig8a-whirl-near-bit.svg")).unwrap();
    assert!(orbit.contains("borehole wall, r_g = 35.7 mm"));
}

/// A seed job small enough for a test: 2 δ × 4 realizations of 30 s.
const SEED_JOB: &str = r#"{
  "name": "seed-lateral",
  "model": {"preset": "seed", "params": {"dt": 0.001, "t_end": 30, "v0_lateral": 0.05}},
  "deltas": [0.03, 0.06],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 1, "batch_size": 2, "min_realizations": 4, "max_realizations": 4, "window": 1},
  "analysis": {"t_window": [10.0, 30.0], "n_t": 2000, "band_hz": [0.0, 1.5], "n_freq": 30,
               "calibration": false}
}"#;

#[test]
fn a_seed_jobs_result_carries_the_lateral_record_and_figures() {
    let b = bins();
    let dir = TempDir::new("lateral-job");
    let job = dir.path().join("job.json");
    std::fs::write(&job, SEED_JOB).unwrap();
    let out = dir.path().join("out");
    run(
        &b.coordinator,
        &[
            "local".as_ref(),
            job.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--workers".as_ref(),
            "2".as_ref(),
            "--worker-bin".as_ref(),
            b.worker.as_os_str(),
        ],
    );
    let result: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("result.json")).unwrap()).unwrap();
    let figures = &result["figures"];
    let summary = &figures["lateral_summary"];
    assert!(summary["impacts"].as_u64().unwrap() > 0, "{summary}");
    assert!(summary["max_r_over_gap"].as_f64().unwrap() > 1.0);
    // The figures keep every 10th displacement, the envelope whole.
    let lateral = &figures["deterministic"]["lateral"];
    assert_eq!(lateral["stations"][1]["u_z"].as_array().unwrap().len(), 200);
    assert_eq!(lateral["envelope"].as_array().unwrap().len(), 161);
    // `coordinator figures` on the result draws the same bytes as `local` wrote.
    let again = dir.path().join("again");
    run(
        &b.coordinator,
        &[
            "figures".as_ref(),
            out.join("result.json").as_os_str(),
            "--out".as_ref(),
            again.as_os_str(),
        ],
    );
    for name in LATERAL {
        let a = std::fs::read(out.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(a, std::fs::read(again.join(name)).unwrap(), "{name}");
    }
}
