//! Sampling that follows the analyses (docs/api.md, "Adaptive grids", "Racing"): an
//! adaptive grid that starts below the truth grows to it, stage by stage, and racing
//! stops the δ the data exclude; each in the library and through the service with real
//! workers, ending on the same bytes.

use drillid_tests::Http;
use serde_json::Value;

use crate::service::{Done, assert_result_is_reference, reference};

/// The service tests' small job on a range 0.01 … 0.05 whose synthetic record is at
/// δ = 0.08, beyond it: δ_opt sits on the upper edge and the grid must grow.
const ADAPTIVE: &str = r#"{
  "name": "adaptive",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": {"from": 0.01, "to": 0.05, "step": 0.01, "adapt": {}},
  "experiment": {"synthetic": {"delta": 0.08, "seed": 2024, "count": 3}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 20, "max_realizations": 40,
               "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// The library's result: the grid grew past the truth by edge stages, each stage's
/// record is what its analysis saw, and the truth is in the final set.
#[test]
fn a_grid_started_below_the_truth_grows_to_it_and_the_service_gives_the_librarys_bytes() {
    let library: Value = serde_json::from_slice(&reference(ADAPTIVE)).unwrap();
    let stages = library["spec"]["deltas"]["stages"]
        .as_array()
        .expect("stages in the result's spec");
    let grid: Vec<f64> = library["curve"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["delta"].as_f64().unwrap())
        .collect();
    let set: Vec<f64> = library["confidence_set"]["deltas"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_f64().unwrap())
        .collect();
    eprintln!(
        "adaptive: {} stages {stages:?}\n grid {grid:?}\n set {set:?}, δ_opt {}, adaptation {}",
        stages.len(),
        library["delta_opt"],
        library["adaptation"]
    );
    assert!(!stages.is_empty(), "the grid did not grow");
    assert_eq!(stages[0]["reason"], "edge", "{}", stages[0]);
    assert_eq!(stages[0]["added"], serde_json::json!([0.06, 0.07]));
    // Each stage's realizations are the draws of the grid before it, which only grows.
    let drawn: Vec<u64> = stages
        .iter()
        .map(|s| s["realizations"].as_u64().unwrap())
        .collect();
    assert!(drawn.windows(2).all(|w| w[0] < w[1]), "{drawn:?}");
    assert!(
        grid.iter().any(|&d| d.to_bits() == 0.08f64.to_bits()),
        "0.08 is not on the final grid {grid:?}"
    );
    assert!(
        set.iter().any(|&d| d.to_bits() == 0.08f64.to_bits()),
        "the truth 0.08 is outside the final set {set:?}"
    );
    let last = *grid.last().unwrap();
    assert!(
        set.last().is_some_and(|&s| s < last) || library["adaptation"]["stopped"] != "settled",
        "settled with the set on the edge: {set:?} of {grid:?}"
    );
    assert_eq!(
        library["adaptation"]["stages"].as_u64(),
        Some(stages.len() as u64)
    );
    let total: u64 = library["deltas"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["drawn"].as_u64().unwrap())
        .sum();
    assert_eq!(library["adaptation"]["realizations"].as_u64(), Some(total));

    // The service: the job is queued again for each stage, and ends on the same bytes
    // and the same grid.
    let run = Done::run("adaptive", ADAPTIVE);
    let (http, id) = (&run.http, &run.id);
    assert_result_is_reference(http, id, ADAPTIVE);
    let job = http.job(id);
    assert_eq!(
        job["deltas"].as_array().map(Vec::len),
        Some(grid.len()),
        "{job}"
    );
    // Neither a growth nor a reanalysis: 422 naming deltas, nothing changed.
    let grown = http
        .request(
            reqwest::Method::PATCH,
            &format!("/v1/jobs/{id}"),
            Some(br#"{"sampling": {"max_realizations": 80}}"#),
        )
        .unwrap();
    assert_eq!(grown.status, 422, "{}", grown.text());
    assert_eq!(
        grown.json()["detail"]["field"],
        "deltas",
        "{}",
        grown.text()
    );
    assert_no_reanalysis(http, id, "deltas");
    assert_result_is_reference(http, id, ADAPTIVE);
}

/// Six δ around a synthetic record at 0.10, with racing: every δ first gets its 20
/// realizations, then the δ the data exclude with margin stop there while the others
/// go on to the tolerance or 60.
const RACING: &str = r#"{
  "name": "racing",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.001, "t_end": 60}},
  "deltas": [0.01, 0.02, 0.04, 0.07, 0.10, 0.13],
  "experiment": {"synthetic": {"delta": 0.10, "seed": 2024}},
  "sampling": {"seed": 7, "batch_size": 5, "min_realizations": 20, "max_realizations": 60,
               "window": 2, "tol": 0.005, "racing": {}},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// The library's racing result: the raced δ are written into its spec, each analysed
/// with its first min_realizations, outside the set; the service with real workers gives
/// the same bytes, and neither a growth nor a reanalysis is taken.
#[test]
fn racing_stops_the_excluded_deltas_at_min_realizations_and_the_service_gives_the_librarys_bytes() {
    let library: Value = serde_json::from_slice(&reference(RACING)).unwrap();
    let raced: Vec<f64> = library["spec"]["sampling"]["racing"]["raced"]
        .as_array()
        .expect("the raced δ in the result's spec")
        .iter()
        .map(|d| d.as_f64().unwrap())
        .collect();
    let set = &library["confidence_set"]["deltas"];
    eprintln!(
        "racing: raced {raced:?}; set {set}; curve {}",
        library["curve"]
    );
    assert!(!raced.is_empty(), "nothing raced: {}", library["curve"]);
    for point in library["curve"].as_array().unwrap() {
        let delta = point["delta"].as_f64().unwrap();
        let n_s = point["n_s"].as_u64().unwrap();
        if raced.contains(&delta) {
            assert_eq!(n_s, 20, "raced δ {delta}");
            assert!(
                !set.as_array().unwrap().contains(&point["delta"]),
                "raced δ {delta} in the set {set}"
            );
        } else {
            assert!(n_s >= 20, "δ {delta}: {n_s}");
        }
    }
    assert!(
        library["curve"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p["n_s"].as_u64() > Some(20)),
        "no δ went on past min_realizations"
    );

    let run = Done::run("racing", RACING);
    let (http, id) = (&run.http, &run.id);
    assert_result_is_reference(http, id, RACING);
    assert_no_reanalysis(http, id, "sampling.racing");
}

/// A reanalysis of job `id` is 422 naming `field`: its sampling followed its own analysis.
fn assert_no_reanalysis(http: &Http, id: &str, field: &str) {
    let again = http.post(
        &format!("/v1/jobs/{id}/analyses"),
        br#"{"analysis": {"likelihood": "common_basis"}}"#,
    );
    assert_eq!(again.status, 422, "{}", again.text());
    assert_eq!(again.json()["detail"]["field"], field, "{}", again.text());
}
