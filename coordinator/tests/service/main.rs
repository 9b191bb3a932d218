//! The coordinator's own tests, in one test binary (one link of the service, one copy
//! of `common`): the router driven without a socket over a real SQLite file
//! (`tower::ServiceExt::oneshot`), and the few that need a real socket.
//!
//! - [`app`]: the client API and the worker protocol end to end, figures, owners;
//! - [`hostile`]: malformed requests on every endpoint, cross-site and rebinding
//!   requests, panics and internal errors, random bodies, ids and query strings;
//! - [`access`]: tokens, limits and timeouts on a real socket;
//! - [`analyses`]: reanalysis and growth, each equal to a new job with the final spec;
//! - [`records`]: every fault of an `experiment.record` refused with its field, row or column;
//! - [`spectra`]: the spectra of a done job as NumPy reads them;
//! - [`sharing`] (with why a job waits, and the refused workers), [`retention`], [`space`],
//!   [`readyz`], [`figures`], [`docs`], [`dry_run`];
//! - [`openapi`]: `GET /v1/openapi.json` checked by openapi-spec-validator, every route in it,
//!   the examples valid against its job spec schema, and the server refusing what it refuses.

mod common;

mod access;
mod analyses;
mod app;
mod docs;
mod dry_run;
mod figures;
mod hostile;
mod openapi;
mod readyz;
mod records;
mod retention;
mod sharing;
mod space;
mod spectra;
