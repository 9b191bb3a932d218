//! Graceful stop of the coordinator: SIGTERM while an upload is in
//! flight — its body half sent — stops new connections, lets that request finish with
//! 200, exits 0, and leaves a clean SQLite file (no WAL content left, integrity check
//! ok, every stored row there on reopening). The worker's side of item 8 is
//! `sigterm_drains_a_worker_handing_its_batches_back_at_once` in service.rs.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use drillid_tests::{
    Cell, Coordinator, FakeWorker, TempDir, batch_parts, query, sigterm, simulate, upload_body,
    wait_exit, wait_for,
};
use shared::job::JobSpec;

use crate::fencing::TINY;
use crate::service::bins;

#[test]
fn sigterm_on_the_coordinator_finishes_an_upload_in_flight_and_closes_the_database() {
    let b = bins();
    let dir = TempDir::new("coordinator-sigterm");
    let db = dir.path().join("db.sqlite");
    let mut c = Coordinator::start(
        &b.coordinator,
        &db,
        "127.0.0.1:0",
        &["--lease-seconds", "600"],
    );
    let http = c.client();
    let id = http.submit(TINY);
    let job = JobSpec::from_json(TINY).unwrap().prepare().unwrap();
    let w = FakeWorker::new(&http, "w");
    let det = w.claim_batch().expect("the deterministic batch");
    let (batch, attempt, tasks) = batch_parts(&det);
    let body = upload_body("w", attempt, &simulate(&job, &tasks));

    // The upload starts: its head and the first half of its body. A raw socket, not the
    // HTTP client: the test must hold a request whose body is half sent while the
    // coordinator gets SIGTERM, then send the rest, and no client exposes that.
    let mut stream = TcpStream::connect(c.addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let head = format!(
        "POST /v1/work/batches/{batch}/result HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n",
        c.addr,
        body.len()
    );
    let half = body.len() / 2;
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(&body[..half]).unwrap();
    stream.flush().unwrap();
    // Connections are accepted in order: once a later one is answered, the server holds
    // ours and is reading its body.
    assert_eq!(http.get("/healthz").text(), "ok");
    std::thread::sleep(Duration::from_millis(300));

    sigterm(c.child());
    // The listener closes at once: new connections are refused … (a bare connect: the
    // question is whether the port accepts, not what a request would get)
    wait_for(Duration::from_secs(20), Duration::from_millis(20), || {
        TcpStream::connect_timeout(&c.addr, Duration::from_millis(500))
            .is_err()
            .then_some(())
    })
    .expect("the coordinator stops accepting connections after SIGTERM");
    assert!(
        c.child().try_wait().unwrap().is_none(),
        "the coordinator exited with a request in flight"
    );
    // … while the request in flight completes. Its answer is read as bytes up to the
    // close (`Connection: close`): the status line and the stored count are all the test
    // needs from it, whatever the framing of the body.
    stream.write_all(&body[half..]).unwrap();
    let mut raw = Vec::new();
    stream.read_to_end(&mut raw).unwrap();
    let text = String::from_utf8_lossy(&raw);
    assert!(
        text.starts_with("HTTP/1.1 200"),
        "the upload in flight: {text}"
    );
    assert!(text.contains("\"stored\":1"), "{text}");

    let status =
        wait_exit(c.child(), Duration::from_secs(30)).expect("the coordinator exits after SIGTERM");
    assert!(status.success(), "exit status {status}; log:\n{}", c.log());

    // The database is closed cleanly: the WAL was checkpointed into the file.
    let wal = dir.path().join("db.sqlite-wal");
    let wal_len = std::fs::metadata(&wal).map_or(0, |m| m.len());
    assert_eq!(wal_len, 0, "WAL content left behind ({wal_len} bytes)");
    assert_eq!(
        query(&db, "PRAGMA integrity_check"),
        vec![vec![Cell::Text("ok".into())]]
    );
    assert_eq!(
        query(
            &db,
            &format!("SELECT state FROM batches WHERE id = {batch}")
        ),
        vec![vec![Cell::Text("done".into())]]
    );
    assert_eq!(
        query(&db, "SELECT kind, worker_id FROM realizations"),
        vec![vec![
            Cell::Text("deterministic".into()),
            Cell::Text("w".into())
        ]]
    );

    // Reopened, the service has the stored row.
    let again = Coordinator::start(&b.coordinator, &db, "127.0.0.1:0", &[]);
    let view = again.client().job(&id);
    assert_eq!(view["progress"]["realizations_done"], 1, "{view}");
    assert_eq!(view["state"], "running", "{view}");
}
