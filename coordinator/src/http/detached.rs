//! Writes that finish even when their client leaves.

/// Runs a write of the service to its end on a task of its own. A client that hangs up,
/// or the request timeout, drops the handler's future; dropped halfway, a write would
/// have committed in SQLite while the steps after it were skipped: the store's row
/// counts in memory (`/metrics`, [`crate::store::Tally`]), the batches enqueued after an
/// upload, the job's next state. The answer of a detached write still goes to the
/// client if it is there.
pub(crate) async fn detached<T: Send + 'static>(
    write: impl std::future::Future<Output = T> + Send + 'static,
) -> T {
    use tracing::Instrument;
    // The request's span goes with it: what the write logs carries the request id.
    match tokio::spawn(write.in_current_span()).await {
        Ok(value) => value,
        Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
        // Only when the runtime shuts down under it.
        Err(e) => panic!("a write of the service was cancelled: {e}"),
    }
}
