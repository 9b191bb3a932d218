//! A client that hangs up while its write waits for SQLite's single writer: the write
//! still runs to its end, and what the coordinator keeps in memory (the row counts of
//! `/metrics`) agrees with the database afterwards. A worker draining on SIGTERM does
//! exactly this when it gives up on a release in flight.

use std::io::Write;
use std::net::TcpStream;
use std::time::Duration;

use drillid_tests::{Coordinator, FakeWorker, TempDir, batch_parts, query, wait_for};

use crate::fencing::TINY;
use crate::service::bins;

/// Batches in `state`, counted in the database by a connection of the test's own.
fn batches_in(db: &std::path::Path, state: &str) -> i64 {
    query(
        db,
        &format!("SELECT count(*) FROM batches WHERE state = '{state}'"),
    )[0][0]
        .int()
}

#[test]
fn a_release_whose_worker_hangs_up_still_moves_the_counts() {
    let b = bins();
    let dir = TempDir::new("hangup");
    let db = dir.path().join("db.sqlite");
    let c = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let http = c.client();
    http.submit(TINY);
    let w = FakeWorker::new(&http, "hangup-w");
    let batch = w
        .claim_within(Duration::from_secs(20))
        .expect("a batch to claim");
    let (batch_id, attempt, _) = batch_parts(&batch);
    assert_eq!(batches_in(&db, "leased"), 1);
    assert_eq!(http.metric("drillid_batches{state=\"leased\"}"), Some(1.0));

    // Hold SQLite's write lock from outside the coordinator, so that its release waits
    // (busy_timeout), then send the release and hang up before the answer.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut lock = runtime.block_on(async {
        use sqlx::{ConnectOptions, Connection};
        let mut conn = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&db)
            .connect()
            .await
            .expect("open the database");
        sqlx::query("BEGIN IMMEDIATE")
            .execute(&mut conn)
            .await
            .expect("take the write lock");
        conn.ping().await.unwrap();
        conn
    });
    let body = format!(r#"{{"worker_id": "hangup-w", "attempt": {attempt}}}"#);
    let mut stream = TcpStream::connect(c.addr).expect("connect");
    write!(
        stream,
        "POST /v1/work/batches/{batch_id}/release HTTP/1.1\r\nHost: {}\r\nContent-Type: \
         application/json\r\nContent-Length: {}\r\n\r\n{body}",
        c.addr,
        body.len()
    )
    .unwrap();
    stream.flush().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    drop(stream);
    std::thread::sleep(Duration::from_millis(300));
    runtime.block_on(async {
        sqlx::query("ROLLBACK")
            .execute(&mut lock)
            .await
            .expect("let the write go");
    });
    drop(lock);

    // The release committed although nobody waited for its answer …
    let released = wait_for(Duration::from_secs(20), Duration::from_millis(50), || {
        (batches_in(&db, "leased") == 0).then_some(())
    });
    assert!(
        released.is_some(),
        "the release of a hung-up worker never committed"
    );
    // … and the counts in memory moved with it.
    let agreed = wait_for(Duration::from_secs(10), Duration::from_millis(50), || {
        (http.metric("drillid_batches{state=\"leased\"}") == Some(0.0)
            && http.metric("drillid_batches{state=\"pending\"}")
                == Some(batches_in(&db, "pending") as f64))
        .then_some(())
    });
    assert!(
        agreed.is_some(),
        "/metrics disagrees with the database after a hang-up: leased {:?}, pending {:?} (database: {})",
        http.metric("drillid_batches{state=\"leased\"}"),
        http.metric("drillid_batches{state=\"pending\"}"),
        batches_in(&db, "pending")
    );
}
