//! What [`super::run`] is given: labelled snapshots and catalogues, and what the caller knows
//! beyond them.

use crate::halo::catalogue::GroupCatalogue;
use crate::snapshot::{Snapshot, SnapshotMeta};

use super::document::InputInfo;
use super::error::AnalysisError;

/// A snapshot and the user's label for it.
#[derive(Debug, Clone)]
pub struct LabelledSnapshot {
    /// Label (e.g. `z50`); labels of the form `z<number>` also give the rows' nominal redshift.
    pub label: String,
    /// The particles, in internal units.
    pub snapshot: Snapshot,
}

/// A snapshot's label and header.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelledMeta {
    /// The label.
    pub label: String,
    /// What its header says.
    pub meta: SnapshotMeta,
}

/// Where a run's snapshots come from: every header first, then each snapshot's particles when
/// the run gets to it. The run reads each snapshot once and keeps only what it needs of it: the
/// selection snapshot, the IC and the Lagrangian one whole while the haloes, q and the IC field
/// are made, and of every snapshot afterwards only the selected haloes' members. The shell
/// implements it over files; `[LabelledSnapshot]` over snapshots in memory.
pub trait SnapshotSource: Sync {
    /// Every snapshot's label and header, in order.
    ///
    /// # Errors
    /// A snapshot whose header cannot be read.
    fn headers(&self) -> Result<Vec<LabelledMeta>, AnalysisError>;

    /// Snapshot `i` (of [`SnapshotSource::headers`]), every particle. Its header must be the one
    /// `headers` gave.
    ///
    /// # Errors
    /// A snapshot that cannot be read.
    fn read(&self, i: usize) -> Result<Snapshot, AnalysisError>;
}

impl SnapshotSource for [LabelledSnapshot] {
    fn headers(&self) -> Result<Vec<LabelledMeta>, AnalysisError> {
        Ok(self
            .iter()
            .map(|s| LabelledMeta {
                label: s.label.clone(),
                meta: s.snapshot.meta(),
            })
            .collect())
    }

    fn read(&self, i: usize) -> Result<Snapshot, AnalysisError> {
        Ok(self[i].snapshot.clone())
    }
}

/// A simulation code's own halo catalogue and the user's label for it.
#[derive(Debug, Clone)]
pub struct LabelledCatalogue {
    /// Label, which `haloes.label` names.
    pub label: String,
    /// The catalogue, in its file units.
    pub catalogue: GroupCatalogue,
    /// Its length unit in Mpc/h: that of the snapshot it indexes, written by the same code.
    pub length_unit_mpc_h: f64,
}

/// What the caller knows beyond the snapshots.
#[derive(Debug, Clone, Default)]
pub struct RunContext {
    /// The simulation's softening from its metadata (comoving Mpc/h), used when the spec has none.
    pub softening: Option<f64>,
    /// Version string recorded in the provenance.
    pub code_version: String,
    /// Identity of the input files, by label.
    pub inputs: Vec<InputInfo>,
    /// The simulation's linear spectrum at z = 0 from its metadata, for the correlation
    /// models when the spec gives none.
    pub spectrum: Option<crate::spectrum::PowerSpectrum>,
    /// Halo catalogues, for `haloes.source = "catalogue"`.
    pub catalogues: Vec<LabelledCatalogue>,
}

impl SnapshotSource for Vec<LabelledSnapshot> {
    fn headers(&self) -> Result<Vec<LabelledMeta>, AnalysisError> {
        self[..].headers()
    }

    fn read(&self, i: usize) -> Result<Snapshot, AnalysisError> {
        self[..].read(i)
    }
}
