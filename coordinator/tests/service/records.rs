//! `experiment.record` through `POST /v1/jobs` (docs/api.md, "A record from a file"): each
//! fault of a record is a 422 whose `detail.field` names the entry and whose message names
//! the row or the column; a `path` is refused (the service reads no client's files);
//! nothing is stored, and the same record without its fault is accepted.

use axum::http::StatusCode;
use serde_json::{Value, json};

use crate::common::{TINY, call, fixture, snapshot};
use coordinator::Settings;

/// A record of `n` rows at `rate` Hz from the record's t = 0, with a time and an rpm column
/// (10 rad/s and an oscillation of 0.23 Hz).
fn csv(rate: f64, n: usize) -> String {
    let mut s = String::from("t_s,bit_rpm\n");
    for k in 0..n {
        let t = k as f64 / rate;
        let w = 10.0 + 2.0 * shared::math::sin(2.0 * std::f64::consts::PI * 0.23 * t);
        s += &format!("{t:.17e},{:.17e}\n", w * 30.0 / std::f64::consts::PI);
    }
    s
}

/// The tiny job (a 20 s window from 20 s, at 100 Hz) with `record` as its experiment.
fn job(record: Value) -> String {
    let mut spec: Value = serde_json::from_str(TINY).unwrap();
    spec["experiment"] = json!({"record": record});
    spec.to_string()
}

#[tokio::test]
async fn every_fault_of_a_record_is_a_422_naming_it_and_nothing_is_stored() {
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    // 137 Hz from 19 s of the simulation's clock: 3 300 rows cover [19, 43.1] s.
    let good = json!({"content": csv(137.0, 3300), "time": "t_s", "omega_bit": "bit_rpm",
                      "unit": "rpm", "offset_s": 19.0});
    let text = good["content"].as_str().unwrap().to_string();
    let lines: Vec<&str> = text.lines().collect();
    let replace = |row: usize, line: &str| {
        let mut l = lines.clone();
        l[row - 1] = line;
        l.join("\n")
    };
    let time = |row: usize| lines[row - 1].split(',').next().unwrap();
    let with = |key: &str, v: Value| {
        let mut r = good.clone();
        r[key] = v;
        r
    };
    let mut gap = lines.clone();
    gap.drain(199..201);
    let cases: Vec<(Value, &str, Vec<&str>)> = vec![
        (
            with("omega_bit", json!("bit")),
            "experiment.record.omega_bit",
            vec!["no column \"bit\"", "\"t_s\", \"bit_rpm\""],
        ),
        (
            with("content", json!(replace(40, &format!("{},fast", time(40))))),
            "experiment.record.content",
            vec!["row 40", "column \"bit_rpm\"", "\"fast\" is not a number"],
        ),
        (
            with("content", json!(replace(41, &format!("{},NaN", time(41))))),
            "experiment.record.content",
            vec!["row 41", "column \"bit_rpm\"", "not a finite number"],
        ),
        (
            with("content", json!(replace(42, &format!("{},95.0", time(41))))),
            "experiment.record.content",
            vec!["row 42", "repeats that of row 41"],
        ),
        (
            with("content", json!(gap.join("\n"))),
            "experiment.record.content",
            vec!["1 gap", "between rows 199 and 200"],
        ),
        (
            with(
                "content",
                json!(replace(300, &format!("{},95.0", 298.3 / 137.0))),
            ),
            "experiment.record.content",
            vec!["row 300", "uniform"],
        ),
        (
            with("content", json!(csv(137.0, 2000))),
            "experiment.record.content",
            vec!["too short", "rows 2 to 2001", "cover 14.5"],
        ),
        (
            with("content", json!(csv(3.0, 100))),
            "experiment.record.time",
            vec!["3 Hz", "at least 3.75 Hz"],
        ),
        (
            with("unit", json!("rad/min")),
            "experiment.record.unit",
            vec!["\"rad/min\"", "\"rpm\""],
        ),
        (
            json!({"path": "data/well.csv", "time": "t_s", "omega_bit": "bit_rpm",
                   "unit": "rpm", "offset_s": 19.0}),
            "experiment.record.path",
            vec!["\"content\""],
        ),
    ];
    let before = snapshot(&f.db).await;
    for (record, field, needles) in cases {
        let (status, body) = call(s, "POST", "/v1/jobs", None, Some(job(record))).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{field}: {body}");
        assert_eq!(body["detail"]["field"], field, "{body}");
        let message = body["error"].as_str().unwrap();
        for n in needles {
            assert!(message.contains(n), "{field}: {n:?} not in {message}");
        }
    }
    // A list names the entry.
    let mut two: Value = serde_json::from_str(TINY).unwrap();
    two["experiment"] = json!([{"record": good.clone()}, {"record": with("unit", json!("RPM"))}]);
    let (status, body) = call(s, "POST", "/v1/jobs", None, Some(two.to_string())).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}");
    assert_eq!(
        body["detail"]["field"], "experiment[1].record.unit",
        "{body}"
    );

    let (status, list) = call(s, "GET", "/v1/jobs", None, None).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(list["jobs"], json!([]), "{list}");
    assert_eq!(snapshot(&f.db).await, before);
    // The record without a fault is a job.
    let (status, body) = call(s, "POST", "/v1/jobs", None, Some(job(good))).await;
    assert_eq!(status, StatusCode::CREATED, "{body}");
}
