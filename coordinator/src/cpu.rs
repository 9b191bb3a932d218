//! CPU work of a request (parsing a long series, building a model, drawing figures,
//! decoding an upload) on tokio's blocking threads, so that the async threads keep
//! answering claims and heartbeats.
//!
//! A panic in that work is the request's panic: it is resumed in the handler, where the
//! catch-panic layer answers a 500 with the request id and the log has the message
//! (`crate::http::request_id`). It is not a database error, and never reported as one.

/// Run `work` on a blocking thread and return its value; a panic of `work` is resumed
/// here.
pub async fn run<T: Send + 'static>(work: impl FnOnce() -> T + Send + 'static) -> T {
    match tokio::task::spawn_blocking(work).await {
        Ok(value) => value,
        Err(e) if e.is_panic() => std::panic::resume_unwind(e.into_panic()),
        // Only when the runtime shuts down under it.
        Err(e) => panic!("CPU work of a request was cancelled: {e}"),
    }
}
