//! Fuzz targets for what parses untrusted bytes, as property tests (proptest): a job
//! spec from a client, and an upload from a worker. cargo-fuzz needs a nightly
//! toolchain, which the build machines do not have; proptest's generators are
//! structure-aware instead (mutations of the example jobs and of a valid upload, at the
//! JSON and at the byte level) and run a bounded number of cases: `DRILLID_FUZZ_CASES`
//! (default 5 000 a target), reported with what they found.
//!
//! The properties: nothing panics; a refusal names the field it stopped at; what parses
//! is checked (a job is prepared, an upload's vectors decode to whole f64s). A failure
//! proptest finds is shrunk and printed; it is then kept in this file as a test of its
//! own.

use std::collections::BTreeMap;
use std::sync::Mutex;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use serde_json::{Value, json};
use shared::job::JobSpec;
use shared::protocol::{F64s, UploadRequest};

fn cases() -> u32 {
    std::env::var("DRILLID_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5_000)
}

fn runner() -> TestRunner {
    TestRunner::new(Config {
        cases: cases(),
        failure_persistence: None,
        ..Config::default()
    })
}

/// The example jobs of the repository, as text.
fn examples() -> Vec<String> {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples");
    let mut texts: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect();
    texts.sort();
    assert!(texts.len() >= 3, "the example jobs");
    texts
}

/// A leaf that breaks parsers.
fn nasty_leaf() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        prop_oneof![
            Just(0.0),
            Just(-0.0),
            Just(1e308),
            Just(-1e308),
            Just(5e-324),
            Just(f64::EPSILON),
            any::<f64>().prop_filter("finite", |v| v.is_finite()),
        ]
        .prop_map(|v| json!(v)),
        "[a-z_]{0,12}".prop_map(Value::String),
        ".{0,40}".prop_map(Value::String),
        Just(json!([])),
        Just(json!({})),
        Just(json!("axial-torsional")),
        Just(json!("seed")),
    ]
}

/// Every JSON pointer of a value (its own "" included).
fn pointers(v: &Value, at: String, out: &mut Vec<String>) {
    out.push(at.clone());
    match v {
        Value::Object(m) => {
            for (k, child) in m {
                pointers(
                    child,
                    format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")),
                    out,
                );
            }
        }
        Value::Array(a) => {
            for (k, child) in a.iter().enumerate() {
                pointers(child, format!("{at}/{k}"), out);
            }
        }
        _ => {}
    }
}

/// A byte to put into JSON text: mostly one that means something to a JSON parser.
fn json_byte() -> impl Strategy<Value = u8> {
    prop_oneof![
        4 => prop::sample::select(b"{}[]\":,0123456789.eE-+ntrufals\\ ".to_vec()),
        1 => any::<u8>(),
    ]
}

/// A mutation of a JSON document: values replaced, removed or duplicated at random
/// places, then (sometimes) bytes flipped, cut or spliced in its text.
fn mutated(documents: Vec<String>) -> impl Strategy<Value = Vec<u8>> {
    let n = documents.len();
    (
        0..n,
        prop::collection::vec((any::<prop::sample::Index>(), 0..4u8, nasty_leaf()), 1..4),
        prop::collection::vec((any::<prop::sample::Index>(), json_byte(), 0..3u8), 0..3),
    )
        .prop_map(move |(which, edits, bytes)| {
            let mut v: Value = serde_json::from_str(&documents[which]).unwrap();
            for (at, kind, leaf) in edits {
                let mut all = Vec::new();
                pointers(&v, String::new(), &mut all);
                let pointer = at.get(&all).clone();
                if pointer.is_empty() {
                    continue;
                }
                let (parent, key) = pointer.rsplit_once('/').unwrap();
                let key = key.replace("~1", "/").replace("~0", "~");
                let copy = v.pointer(&pointer).cloned();
                match v.pointer_mut(parent) {
                    Some(Value::Object(m)) => match kind {
                        0 => {
                            m.remove(&key);
                        }
                        1 => {
                            m.insert(format!("{key}_x"), leaf);
                        }
                        _ => {
                            m.insert(key, leaf);
                        }
                    },
                    Some(Value::Array(a)) => {
                        let k: usize = key.parse().unwrap();
                        match kind {
                            0 => {
                                a.remove(k);
                            }
                            1 => a.push(copy.unwrap_or(Value::Null)),
                            _ => a[k] = leaf,
                        }
                    }
                    _ => {}
                }
            }
            let mut text = v.to_string().into_bytes();
            for (at, byte, kind) in bytes {
                if text.is_empty() {
                    break;
                }
                let k = at.index(text.len());
                match kind {
                    0 => text[k] = byte,
                    1 => text.truncate(k),
                    _ => text.insert(k, byte),
                }
            }
            text
        })
}

/// Counts of outcomes, printed at the end of a target.
#[derive(Default)]
struct Tally(Mutex<BTreeMap<String, usize>>);

impl Tally {
    fn add(&self, what: impl Into<String>) {
        *self.0.lock().unwrap().entry(what.into()).or_default() += 1;
    }
    fn print(&self, target: &str) -> BTreeMap<String, usize> {
        let t = self.0.lock().unwrap().clone();
        println!("{target}: {} cases: {t:?}", t.values().sum::<usize>());
        t
    }
}

/// One job spec's bytes through what the coordinator does with a body: parse, then
/// prepare what parsed. Refusals name a field.
fn check_job(bytes: &[u8], tally: &Tally) -> Result<(), TestCaseError> {
    let Ok(text) = std::str::from_utf8(bytes) else {
        tally.add("not UTF-8");
        return Ok(());
    };
    match JobSpec::from_json(text) {
        Err(e) => {
            prop_assert!(!e.field.is_empty(), "a parse error without a field: {e}");
            tally.add("refused at parse");
        }
        Ok(spec) => match spec.prepare() {
            Err(e) => {
                prop_assert!(!e.field.is_empty(), "a prepare error without a field: {e}");
                tally.add("refused at prepare");
            }
            Ok(_) => tally.add("prepared"),
        },
    }
    Ok(())
}

#[test]
fn job_specs_from_mutated_examples_never_panic_and_refusals_name_a_field() {
    let tally = Tally::default();
    let bodies = prop_oneof![
        8 => mutated(examples()),
        1 => prop::collection::vec(any::<u8>(), 0..512),
    ];
    runner()
        .run(&bodies, |bytes| check_job(&bytes, &tally))
        .unwrap();
    let t = tally.print("job specs");
    // The generator reaches every outcome: it is not all noise, nor all valid.
    for outcome in ["refused at parse", "refused at prepare", "prepared"] {
        assert!(t.contains_key(outcome), "no case {outcome}: {t:?}");
    }
}

/// A valid upload of two realizations (one failed), as a worker sends it.
fn valid_upload() -> String {
    let output = |failed: bool| {
        json!({
            "conv": 0.01,
            "g": {"g11": 1.02, "g12": -0.01, "g22": 0.97},
            "stats": shared::model::newmark::SolverStats::default(),
            "spectrum": F64s::from_values(if failed { &[] } else { &[1.0, 2.5, -0.0, 1e-300] }),
            "omega_decimated": F64s::from_values(if failed { &[] } else { &[8.0, 8.5] }),
            "stick": false,
            "failure": if failed { json!("the solver did not converge") } else { Value::Null },
            "channels": F64s::from_values(if failed { &[] } else { &[1.0, 0.1, 2.0, 0.2, 3.0, 0.3] }),
        })
    };
    json!({
        "worker_id": "w-1", "attempt": 1,
        "outputs": [
            {"task": {"sample": {"delta_index": 0, "index": 3}}, "output": output(false)},
            {"task": {"sample": {"delta_index": 1, "index": 4}}, "output": output(true)},
        ],
    })
    .to_string()
}

/// An upload's bytes through the coordinator's decoding: the JSON, then every output
/// to its realization; the vectors are whole f64s.
#[test]
fn worker_uploads_from_mutated_bytes_never_panic_and_decode_whole() {
    let upload = valid_upload();
    serde_json::from_str::<UploadRequest>(&upload).expect("the seed upload is valid");
    let tally = Tally::default();
    let bodies = prop_oneof![
        8 => mutated(vec![upload]),
        2 => "[A-Za-z0-9+/=]{0,64}".prop_map(|b64| {
            format!(r#"{{"worker_id":"w","attempt":1,"outputs":[{{"task":"deterministic","output":{{"conv":0,"g":{{"g11":1,"g12":0,"g22":1}},"stats":{{}},"spectrum":"{b64}","omega_decimated":""}}}}]}}"#).into_bytes()
        }),
        1 => prop::collection::vec(any::<u8>(), 0..512),
    ];
    runner()
        .run(&bodies, |bytes| {
            match serde_json::from_slice::<UploadRequest>(&bytes) {
                Err(_) => tally.add("refused"),
                Ok(upload) => {
                    tally.add("decoded");
                    for task in &upload.outputs {
                        let o = &task.output;
                        for v in [&o.spectrum, &o.omega_decimated, &o.channels] {
                            prop_assert_eq!(v.bytes().len() % 8, 0);
                            prop_assert_eq!(v.values().len(), v.len());
                        }
                        let realization = o.to_output();
                        prop_assert_eq!(realization.spectrum.len(), o.spectrum.len());
                    }
                }
            }
            Ok(())
        })
        .unwrap();
    let t = tally.print("uploads");
    assert!(
        t.contains_key("refused") && t.contains_key("decoded"),
        "{t:?}"
    );
}
