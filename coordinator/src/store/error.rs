//! The store's error: the database, its migrations, or a row that does not read back.

/// Why the store could not answer.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite (or the connection) refused.
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    /// The migrations of the schema failed.
    #[error("migrating the database: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A stored row does not read back (a value out of its domain).
    #[error("corrupt row: {0}")]
    Corrupt(String),
}

impl From<crate::lifecycle::UnknownState> for StoreError {
    fn from(e: crate::lifecycle::UnknownState) -> StoreError {
        StoreError::Corrupt(e.to_string())
    }
}

impl StoreError {
    /// Whether SQLite refused a write because the database cannot grow: SQLITE_FULL,
    /// from a full disk or from the size limit of [`Store::limit_size`](super::Store::limit_size). Nothing of the
    /// refused transaction is stored (it is rolled back whole), and the same write
    /// succeeds once pages are free again.
    pub fn is_full(&self) -> bool {
        const SQLITE_FULL: &str = "13";
        matches!(self, StoreError::Db(sqlx::Error::Database(e)) if e.code().as_deref() == Some(SQLITE_FULL))
    }
}

/// A result of the store.
pub type Result<T, E = StoreError> = std::result::Result<T, E>;
