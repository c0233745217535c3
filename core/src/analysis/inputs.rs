//! What [`super::run`] is given: labelled snapshots and catalogues, and what the caller knows
//! beyond them.

use crate::halo::catalogue::GroupCatalogue;
use crate::snapshot::Snapshot;

use super::document::InputInfo;

/// A snapshot and the user's label for it.
#[derive(Debug, Clone)]
pub struct LabelledSnapshot {
    /// Label (e.g. `z50`); labels of the form `z<number>` also give the rows' nominal redshift.
    pub label: String,
    /// The particles, in internal units.
    pub snapshot: Snapshot,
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
