//! Reading the real data set (under construction).

/// A malformed or missing data file.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// Placeholder.
    #[error("not built yet")]
    Todo,
}
