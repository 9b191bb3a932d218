//! The chaos run: a coordinator and three workers on one job; workers
//! are SIGKILLed at seeded random moments while they hold a batch, and restarted; the
//! coordinator is SIGKILLed once and restarted on the same SQLite file and port (the
//! workers, retrying, carry on). The job completes with a result equal, byte for byte,
//! to the library's undisturbed `identify`, and every realization the analysis used is
//! in the database exactly once.
//!
//! `DRILLID_CHAOS_SEED` replays another schedule (default 2024).

use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use drillid_tests::{
    Cell, Coordinator, SplitMix, TempDir, Worker, assert_prefixes_stored_once, query, wait_for,
};

use crate::service::{LONG, assert_result_is_reference, bins, follow};

/// Tests that load both cores for a long time take turns (chaos, load) when this binary
/// runs its tests as threads of one process (`cargo test`); under nextest each test is a
/// process of its own and the `busy-service` group of .config/nextest.toml does this.
pub(crate) static HEAVY: Mutex<()> = Mutex::new(());

/// Three δ, batches of eight realizations of 0.1–0.3 s each: a batch holds a one-thread
/// worker for one to two seconds, and the job lasts long enough for the schedule below.
const CHAOS: &str = r#"{
  "name": "chaos",
  "model": {"preset": "axial-torsional", "params": {"dt": 0.0001, "t_end": 60}},
  "deltas": [0.03, 0.06, 0.09],
  "experiment": {"synthetic": {"delta": 0.06, "seed": 2024}},
  "sampling": {"seed": 11, "batch_size": 8, "min_realizations": 24, "max_realizations": 48, "window": 2, "tol": 0.02},
  "analysis": {"t_window": [30.0, 60.0], "n_t": 3000}
}"#;

/// The batches `owner` holds in the database (two for a moment: a worker claims its
/// next batch while it uploads the last one).
fn leases_of(db: &Path, owner: &str) -> Vec<i64> {
    query(
        db,
        &format!("SELECT id FROM batches WHERE state = 'leased' AND lease_owner = '{owner}'"),
    )
    .iter()
    .map(|r| r[0].int())
    .collect()
}

fn job_state(db: &Path) -> String {
    query(db, "SELECT state FROM jobs")[0][0].text().to_string()
}

#[test]
fn a_chaos_run_gives_the_undisturbed_result_bit_for_bit() {
    let _heavy = HEAVY.lock().unwrap_or_else(|p| p.into_inner());
    let seed: u64 = std::env::var("DRILLID_CHAOS_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2024);
    let mut rng = SplitMix(seed);
    let started = Instant::now();
    let b = bins();
    let dir = TempDir::new("chaos");
    let db = dir.path().join("db.sqlite");
    let coordinator_args = ["--lease-seconds", "1.5"];
    let mut coordinator = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &coordinator_args);
    let addr = coordinator.addr.to_string();
    let url = coordinator.url.clone();
    let id = coordinator.client().submit(CHAOS);
    // Workers outlive a coordinator outage (they retry), and get a fresh id per restart.
    let worker_args = ["--death-timeout", "120"];
    let mut generation = [0usize; 3];
    let mut workers: Vec<Worker> = (0..3)
        .map(|k| {
            Worker::start(
                &b.worker,
                &url,
                1,
                dir.path(),
                &format!("w{k}-0"),
                &worker_args,
            )
        })
        .collect();

    // The schedule: worker kills, the coordinator's kill as the second event.
    let mut events = Vec::new();
    let mut kills_holding_a_batch = 0;
    let mut coordinator_killed = false;
    for event in 0..6 {
        if !matches!(job_state(&db).as_str(), "queued" | "running") {
            break;
        }
        if event == 1 {
            // Once some work is stored, at a random moment.
            wait_for(LONG, Duration::from_millis(50), || {
                let n = query(&db, "SELECT COUNT(*) FROM realizations")[0][0].int();
                (n >= 8).then_some(())
            })
            .expect("some realizations stored");
            std::thread::sleep(Duration::from_secs_f64(rng.uniform(0.0, 1.0)));
            coordinator.kill();
            let down = rng.uniform(0.3, 1.5);
            events.push(format!("coordinator SIGKILL, down {down:.2} s"));
            std::thread::sleep(Duration::from_secs_f64(down));
            coordinator =
                Coordinator::start_retrying(&b.coordinator, &db, &addr, &coordinator_args, LONG);
            coordinator_killed = true;
            continue;
        }
        let k = (rng.next_u64() % 3) as usize;
        let name = format!("w{k}-{}", generation[k]);
        // Mid-batch: wait until the worker takes a new batch (1–2 s of work), then a
        // random moment of it.
        let before = leases_of(&db, &name);
        let new_batch = wait_for(LONG, Duration::from_millis(20), || {
            if !matches!(job_state(&db).as_str(), "queued" | "running") {
                return Some(None);
            }
            leases_of(&db, &name)
                .into_iter()
                .find(|b| !before.contains(b))
                .map(Some)
        });
        let Some(Some(batch)) = new_batch else {
            break; // the job ran out of batches
        };
        std::thread::sleep(Duration::from_secs_f64(rng.uniform(0.05, 0.5)));
        let holding = leases_of(&db, &name).contains(&batch);
        workers[k].kill();
        if holding {
            kills_holding_a_batch += 1;
        }
        events.push(format!(
            "SIGKILL {name} (batch {batch}, holding: {holding})"
        ));
        generation[k] += 1;
        workers[k] = Worker::start(
            &b.worker,
            &url,
            1,
            dir.path(),
            &format!("w{k}-{}", generation[k]),
            &worker_args,
        );
        std::thread::sleep(Duration::from_secs_f64(rng.uniform(0.1, 0.8)));
    }

    let http = coordinator.client();
    follow(&http, &id);
    eprintln!(
        "chaos (seed {seed}): {} events in {:.1} s: {events:#?}",
        events.len(),
        started.elapsed().as_secs_f64()
    );
    assert!(
        coordinator_killed,
        "the coordinator was not killed: {events:?}"
    );
    assert!(
        kills_holding_a_batch >= 2,
        "fewer than two workers were killed holding a batch: {events:?}"
    );
    // Killed leases came back: some batch ran more than once.
    let max_attempt = query(&db, "SELECT MAX(attempt) FROM batches")[0][0].int();
    assert!(max_attempt >= 2, "no batch was run twice: {events:?}");
    assert_result_is_reference(&http, &id, CHAOS);
    let n_s = assert_prefixes_stored_once(&db, &id);
    // The realizations are the work of several worker processes.
    let authors = query(&db, "SELECT COUNT(DISTINCT worker_id) FROM realizations");
    assert!(
        matches!(authors[0][0], Cell::Int(n) if n >= 3),
        "{authors:?}"
    );
    eprintln!(
        "chaos: n_s {n_s:?}, max attempt {max_attempt}, {:.1} s in all",
        started.elapsed().as_secs_f64()
    );
}
