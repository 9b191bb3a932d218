//! `GET /v1/jobs/{id}/spectra.npz` (docs/api.md): a done job's stored realizations as
//! NumPy arrays. NumPy itself loads the file, and every array is compared with the rows
//! read from the database, bit for bit. Without numpy the test says so and passes; with
//! `CI=true` a missing numpy fails it (.ci/run installs it).

use crate::common;

use axum::http::StatusCode;
use serde_json::{Value, json};
use sqlx::Row;

use common::{TINY, call, delete_job, finish, fixture, get_bytes, read_only, submit};
use coordinator::Settings;

/// Whether `python3` imports numpy (a failure under `CI=true`).
fn numpy() -> bool {
    let ok = std::process::Command::new("python3")
        .args(["-c", "import numpy"])
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true and python3 has no numpy (python3 -m pip install numpy)"
        );
        eprintln!("spectra.npz test skipped: python3 has no numpy (python3 -m pip install numpy)");
    }
    ok
}

/// Loads the file with NumPy and compares each array with the expected one: the same
/// names, dtypes and shapes, and the same values (floats by their bits).
const CHECK: &str = r#"
import json, sys
import numpy as np
expected = json.load(open(sys.argv[2]))
with np.load(sys.argv[1], allow_pickle=False) as z:
    assert sorted(z.files) == sorted(expected), (z.files, sorted(expected))
    for name, e in expected.items():
        a = z[name]
        assert a.dtype.str == e["dtype"], (name, a.dtype.str, e["dtype"])
        assert list(a.shape) == e["shape"], (name, a.shape, e["shape"])
        flat = np.ascontiguousarray(a).reshape(-1)
        if a.dtype.kind == "f":
            got = [format(int(b), "016x") for b in flat.view("<u8")]
        else:
            got = [int(v) for v in flat]
        assert got == e["values"], (name, got[:6], e["values"][:6])
    print("numpy read", len(z.files), "arrays")
"#;

fn bits(values: &[f64]) -> Vec<Value> {
    values
        .iter()
        .map(|v| json!(format!("{:016x}", v.to_bits())))
        .collect()
}

fn array(dtype: &str, shape: &[usize], values: Vec<Value>) -> Value {
    json!({"dtype": dtype, "shape": shape, "values": values})
}

/// A small job to done (the library's outputs uploaded by a fake worker; one of its
/// realizations then marked sticking, one failed, as the solver stores them); its
/// export read by NumPy equals the stored rows bit for bit: the δ grid, the
/// frequencies, n_s, the counts, each realization's δ, index, state, G_b and spectrum
/// (NaN for the failed one). Before done it is 409, after a purge that keeps the result
/// 409 `not_stored`, and an unknown job 404.
#[tokio::test]
async fn the_spectra_of_a_done_job_load_in_numpy_bit_for_bit() {
    if !numpy() {
        return;
    }
    let f = fixture(Settings::default()).await;
    let s = &f.state;
    let spec = TINY.replace(r#""tol": 0.5}"#, r#""tol": 0.5, "reject": "stick"}"#);
    assert_ne!(spec, TINY);
    let id = submit(s, &spec).await;
    let path = format!("/v1/jobs/{id}/spectra.npz");
    let (status, _, body) = get_bytes(s, &path).await;
    assert_eq!(
        status,
        StatusCode::CONFLICT,
        "{}",
        String::from_utf8_lossy(&body)
    );
    finish(s, &id, &spec).await;

    // What the solver stores for a sticking and a failed realization (docs/api.md: a
    // failed one keeps its G_b, with an empty spectrum).
    {
        use sqlx::ConnectOptions;
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&f.db)
            .connect()
            .await
            .unwrap();
        sqlx::query("UPDATE realizations SET stick = 1 WHERE kind = 'sample' AND idx = 1")
            .execute(&mut conn)
            .await
            .unwrap();
        let failed = sqlx::query(
            "UPDATE realizations SET failure = 'not finished at any step', spectrum = x''
             WHERE kind = 'sample' AND idx = 0",
        )
        .execute(&mut conn)
        .await
        .unwrap();
        assert_eq!(failed.rows_affected(), 1);
    }

    let req = axum::http::Request::builder()
        .uri(&path)
        .body(axum::body::Body::empty())
        .unwrap();
    let response = common::respond(s, req).await;
    assert_eq!(response.status(), StatusCode::OK);
    let headers = response.headers().clone();
    assert_eq!(headers["content-type"], "application/zip");
    assert!(
        headers.get("content-length").is_none(),
        "a streamed body has no length up front: {headers:?}"
    );
    let npz = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();

    // The expected arrays, from the rows as stored.
    let mut db = read_only(&f.db).await;
    let (_, result) = call(s, "GET", &format!("/v1/jobs/{id}/result"), None, None).await;
    let freqs: Vec<f64> = serde_json::from_value(result["frequencies_hz"].clone()).unwrap();
    let deltas = sqlx::query("SELECT delta, n_s, prefix FROM job_deltas ORDER BY delta_index")
        .fetch_all(&mut db)
        .await
        .unwrap();
    let rows = sqlx::query(
        "SELECT delta_index, idx, g, stick, failure, spectrum FROM realizations
         WHERE kind = 'sample' ORDER BY delta_index, idx",
    )
    .fetch_all(&mut db)
    .await
    .unwrap();
    let prefix: i64 = deltas.iter().map(|d| d.get::<i64, _>("prefix")).sum();
    assert_eq!(
        rows.len() as i64,
        prefix,
        "every stored row is in the prefix"
    );
    let n = rows.len();
    assert!(n >= 2, "{n}");
    let (mut delta_index, mut index, mut state, mut g, mut spectrum) =
        (vec![], vec![], vec![], vec![], vec![]);
    for r in &rows {
        delta_index.push(json!(r.get::<i64, _>("delta_index")));
        index.push(json!(r.get::<i64, _>("idx")));
        let failed = r.get::<Option<String>, _>("failure").is_some();
        let code = if failed {
            1
        } else if r.get::<bool, _>("stick") {
            2
        } else {
            0
        };
        state.push(json!(code));
        let m: shared::random::GMatrix = serde_json::from_str(r.get("g")).unwrap();
        g.extend(bits(&[m.g11, m.g12, m.g22]));
        let blob: &[u8] = r.get("spectrum");
        let values: Vec<f64> = if failed {
            assert!(blob.is_empty());
            vec![f64::NAN; freqs.len()]
        } else {
            blob.chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
                .collect()
        };
        assert_eq!(values.len(), freqs.len());
        spectrum.extend(bits(&values));
    }
    assert_eq!(
        state.iter().filter(|s| **s == 0).count(),
        n - 2,
        "{state:?}"
    );
    let d = deltas.len();
    let expected = json!({
        "deltas": array("<f8", &[d], bits(&deltas.iter().map(|r| r.get::<f64, _>("delta")).collect::<Vec<_>>())),
        "frequencies_hz": array("<f8", &[freqs.len()], bits(&freqs)),
        "n_s": array("<i8", &[d], deltas.iter().map(|r| json!(r.get::<Option<i64>, _>("n_s").unwrap())).collect()),
        "counts": array("<i8", &[d], deltas.iter().map(|r| json!(r.get::<i64, _>("prefix"))).collect()),
        "delta_index": array("<i8", &[n], delta_index),
        "realization": array("<i8", &[n], index),
        "state": array("|u1", &[n], state),
        "g": array("<f8", &[n, 3], g),
        "spectrum": array("<f8", &[n, freqs.len()], spectrum),
    });
    let dir = common::TempDir::new("spectra-npz");
    let file = dir.0.join("spectra.npz");
    std::fs::write(&file, &npz).unwrap();
    let want = dir.0.join("expected.json");
    // NumPy's check of the file against the expected values.
    let check = |expected: &Value| {
        std::fs::write(&want, expected.to_string()).unwrap();
        std::process::Command::new("python3")
            .args(["-c", CHECK])
            .arg(&file)
            .arg(&want)
            .output()
            .expect("run python3")
    };
    let out = check(&expected);
    assert!(
        out.status.success(),
        "numpy's check failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // The control: the same check fails on a file whose spectrum differs by one bit.
    let mut off = expected.clone();
    let last = off["spectrum"]["values"].as_array().unwrap().len() - 1;
    let v = off["spectrum"]["values"][last]
        .as_str()
        .unwrap()
        .to_string();
    let flipped = u64::from_str_radix(&v, 16).unwrap() ^ 1;
    off["spectrum"]["values"][last] = json!(format!("{flipped:016x}"));
    let out = check(&off);
    assert!(!out.status.success(), "the check cannot tell one bit");

    // An unknown job, and a purge that keeps the result.
    let (status, _, _) = get_bytes(s, "/v1/jobs/no-such-job/spectra.npz").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    let (status, body) = delete_job(s, &id, "purge=true&keep_results=true").await;
    assert_eq!(status, StatusCode::OK, "{body}");
    let (status, body) = call(s, "GET", &path, None, None).await;
    assert_eq!(status, StatusCode::CONFLICT, "{body}");
    assert_eq!(body["detail"]["reason"], "not_stored", "{body}");
}
