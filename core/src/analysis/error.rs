//! Why an analysis could not run.

use crate::cosmology::CosmologyError;
use crate::halo::HaloError;
use crate::progress::Cancelled;
use crate::snapshot::SnapshotError;

use super::spec;

/// Why an analysis could not run.
#[derive(Debug, thiserror::Error)]
pub enum AnalysisError {
    /// The spec is invalid.
    #[error(transparent)]
    Spec(#[from] spec::SpecError),
    /// The snapshots do not fit the spec or each other; the message says which and why.
    #[error("{0}")]
    Input(String),
    /// A snapshot is inconsistent in itself.
    #[error(transparent)]
    Snapshot(#[from] SnapshotError),
    /// Halo finding failed.
    #[error(transparent)]
    Halo(#[from] HaloError),
    /// The cosmology is invalid.
    #[error(transparent)]
    Cosmology(#[from] CosmologyError),
    /// Cancelled through the progress handle.
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

pub(super) fn input_error(msg: impl Into<String>) -> AnalysisError {
    AnalysisError::Input(msg.into())
}
