//! What this coordinator is: its version, commit and numerical crates, as `/metrics`,
//! `/v1/workers` and the logs show it.

/// This coordinator's build: version, commit and the numerical crates.
pub fn build() -> String {
    shared::identification::build_string("coordinator", env!("CARGO_PKG_VERSION"))
}
