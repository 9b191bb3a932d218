//! `worker simulate`, `worker modes`, `worker params` and the pull loop's flags as a user
//! runs them: the real binary, its stdout, its exit status and its error messages.

use std::process::{Command, Output};

fn worker(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_worker"))
        .args(args)
        .output()
        .expect("the worker binary runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "exit {:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

#[test]
fn simulate_prints_the_summary_of_the_window() {
    let out = worker(&[
        "simulate",
        "--preset",
        "axial-torsional",
        "--delta",
        "0",
        "--seed",
        "1",
        "--realization",
        "0",
    ]);
    let s = json(&out);
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim().lines().count(),
        1,
        "one line"
    );
    for key in [
        "mean_omega_bit",
        "min_omega_bit",
        "max_omega_bit",
        "mean_wob",
        "mean_rop",
        "peak_hz",
        "n_steps",
        "wall_s",
    ] {
        assert!(s.get(key).is_some(), "summary lacks {key}: {s}");
    }
    let omega = s["mean_omega_bit"].as_f64().unwrap();
    let wob = s["mean_wob"].as_f64().unwrap();
    assert!((omega - 5.24).abs() < 0.01 * 5.24, "{omega}");
    assert!((wob - 100e3).abs() < 0.01 * 100e3, "{wob}");
    // The self-excited torsional oscillation sits at the first fixed–free torsional
    // mode (0.2313 Hz), within the spectral resolution Δf = 0.006 Hz.
    let peak = s["peak_hz"].as_f64().unwrap();
    assert!((peak - 0.2313).abs() < 0.02, "{peak}");
    assert_eq!(s["n_steps"].as_u64().unwrap(), 4_999_800);
    // The deterministic model finishes at its own Δt, and its bit keeps turning.
    assert!(s["refined_dt"].is_null(), "{s}");
    assert_eq!(s["stick"], false, "{s}");
}

#[test]
fn simulate_writes_series_and_spectrum_with_out() {
    let dir = std::env::temp_dir().join(format!("drillid-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("r.json");
    let out = worker(&[
        "simulate",
        "--preset",
        "axial-torsional",
        "--delta",
        "0.06",
        "--seed",
        "3",
        "--realization",
        "7",
        "--window",
        "20,40",
        "--param",
        "dt=1e-3",
        "--out",
        path.to_str().unwrap(),
    ]);
    let s = json(&out);
    let full: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(full["record"]["omega_bit"].as_array().unwrap().len(), 2000);
    assert_eq!(full["spectrum"].as_array().unwrap().len(), 250);
    assert_eq!(full["params"]["dt"].as_f64(), Some(1e-3));
    assert_eq!(full["summary"], s);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn modes_prints_the_frequencies_by_family() {
    let m = json(&worker(&["modes", "--preset", "axial-torsional"]));
    let hz = |family: &str| -> Vec<f64> {
        m[family]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let close = |got: Vec<f64>, want: &[f64]| {
        assert_eq!(got.len(), want.len(), "{got:?}");
        for (g, w) in got.iter().zip(want) {
            assert!(((g - w) / w).abs() < 5e-3, "{got:?} vs {want:?}");
        }
    };
    close(hz("axial"), &[1.2006, 2.8768, 4.6608]);
    close(hz("torsional"), &[0.2313, 1.1978, 2.3193, 3.4562]);
    assert_eq!(hz("rigid").len(), 2);
    assert!(hz("lateral").is_empty());
}

/// Each bad argument exits non-zero with a message that names it.
#[test]
fn bad_arguments_are_named() {
    let sim = |extra: &[&str]| {
        let mut args = vec!["simulate", "--preset", "axial-torsional", "--delta", "0.06"];
        args.extend_from_slice(extra);
        worker(&args)
    };
    let cases: Vec<(Output, &str)> = vec![
        (
            worker(&["simulate", "--preset", "cubic", "--delta", "0"]),
            "cubic",
        ),
        (worker(&["modes", "--preset", "cubic"]), "cubic"),
        (sim(&["--param", "f_cc=1"]), "f_cc"),
        (sim(&["--param", "dt=-1"]), "dt"),
        (sim(&["--param", "dt"]), "KEY=VALUE"),
        (
            worker(&["simulate", "--preset", "axial-torsional", "--delta", "0.7"]),
            "delta",
        ),
        (
            worker(&["simulate", "--preset", "axial-torsional", "--delta", "-0.1"]),
            "delta",
        ),
        (sim(&["--window", "150,300"]), "past the simulated time"),
        (sim(&["--window", "150"]), "--window"),
        (sim(&["--window", "250,150"]), "T_I < T_F"),
        (sim(&["--window", "150,late"]), "T_F"),
        (sim(&["--window", "150,150.001"]), "holds no sample"),
        (sim(&["--delta", "lots"]), "delta"),
        (
            worker(&[
                "modes",
                "--preset",
                "axial-torsional",
                "--param",
                "n_axial_modes=500",
            ]),
            "500",
        ),
    ];
    for (out, needle) in cases {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "expected failure mentioning {needle}"
        );
        assert!(err.contains(needle), "stderr does not name {needle}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// The seed preset's linear structure: the lateral family of
/// docs/model.md §10.2 — 0.0223 Hz first (with fluid added mass), the 79th
/// near 2.34 Hz — and the torsional family of the bar model.
#[test]
fn modes_of_the_seed_preset() {
    let m = json(&worker(&["modes", "--preset", "seed"]));
    let lateral: Vec<f64> = m["lateral"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(lateral.len(), 79);
    assert!(
        (lateral[0] - 0.0223).abs() < 0.03 * 0.0223,
        "{}",
        lateral[0]
    );
    assert!((lateral[78] - 2.34).abs() < 0.01 * 2.34, "{}", lateral[78]);
    let torsional = m["torsional"][0].as_f64().unwrap();
    assert!((torsional - 0.2313).abs() < 5e-3 * 0.2313, "{torsional}");
}

/// `worker params` lists every parameter of the model with its unit, default and meaning
/// (as JSON and as a table), and the error for an unknown parameter points to it.
#[test]
fn params_lists_every_parameter_and_the_unknown_one_points_to_it() {
    let rows = json(&worker(&["params", "--json"]));
    let rows = rows.as_array().expect("an array");
    let names: Vec<&str> = rows.iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names.len(), shared::model::params::ModelParams::TABLE.len());
    let f_c = rows
        .iter()
        .find(|r| r["name"] == "f_c")
        .expect("f_c listed");
    assert_eq!(f_c["unit"], "N");
    assert_eq!(f_c["default"], 100e3);
    assert!(f_c["meaning"].as_str().unwrap().contains("weight on bit"));
    assert!(names.contains(&"max_refinements") && names.contains(&"n_lateral_modes"));

    let table = worker(&["params", "--preset", "seed"]);
    assert!(table.status.success());
    let text = String::from_utf8_lossy(&table.stdout);
    assert_eq!(text.lines().count(), names.len() + 1, "{text}");
    assert!(
        text.lines()
            .any(|l| l.starts_with("dt ") && l.contains("0.00005")),
        "{text}"
    );

    let unknown = worker(&[
        "simulate",
        "--preset",
        "axial-torsional",
        "--delta",
        "0",
        "--param",
        "f_cc=1",
    ]);
    assert!(!unknown.status.success());
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("worker params"));
    let bad = worker(&["params", "--preset", "cubic"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("cubic"));
}

/// The pull loop's flags are checked before it starts: a usage error (exit 2) naming
/// the flag, no attempt to reach a coordinator.
#[test]
fn bad_run_flags_are_named_before_anything_starts() {
    let cases: [(&[&str], &str); 5] = [
        (&["--coordinator", "ftp://coord:8080"], "--coordinator"),
        (&["--coordinator", "coord:8080"], "--coordinator"),
        (
            &[
                "--coordinator",
                "http://127.0.0.1:9",
                "--death-timeout",
                "0",
            ],
            "--death-timeout",
        ),
        (
            &[
                "--coordinator",
                "http://127.0.0.1:9",
                "--death-timeout",
                "soon",
            ],
            "--death-timeout",
        ),
        (
            &[
                "--coordinator",
                "http://127.0.0.1:9",
                "--death-timeout",
                "1e300",
            ],
            "--death-timeout",
        ),
    ];
    for (args, flag) in cases {
        let out = worker(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(flag), "{args:?}: {err}");
        assert!(!err.contains("worker started"), "{args:?}: {err}");
    }
    // Without --coordinator and without a subcommand: exit 1, naming what is missing.
    let out = worker(&[]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--coordinator URL is required"));
}
