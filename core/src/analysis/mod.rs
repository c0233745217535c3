//! The whole analysis of one simulation (§§3–8 of the paper): haloes at the selection snapshot,
//! their proto-haloes, the TTT spin by every shear method, its growth and stopping, every row of
//! Tables 1 and 2 with the histograms, evolution curves and subsamples behind them, and the
//! spin–spin correlations with their alignment models (`correlate.rs`).
//!
//! [`run`] takes snapshots already in memory and a [`JobSpec`](spec::JobSpec), and returns the
//! [`AnalysisResult`] document; it reads no files and keeps no clock.
//!
//! # Growth and stopping
//! The TTT spin predicted at the IC time grows as a²Ḋ (∝ t in Einstein–de Sitter); so does the
//! "ZA" spin, the true IC spin grown linearly. At a later snapshot s it is compared with the
//! true spin there after growth to s (`stopping = "none"`). At the selection snapshot it is
//! also compared after growth until t_stop = min(f · t_x, t_sel) and no longer, with t_x the
//! halo's turn-around time (`t_ta`), its first-axis collapse time (`t_1D`), or the present age
//! t0 for all (`t0`); a halo whose t_x is undefined (δ0 or λ1 too small to ever collapse) grows
//! until t_sel. A fraction given as `"calibrate"` is the one for which the median over haloes of
//! L_model/L_true at selection is exactly 1; it is calibrated per method, and the ZA rows with a
//! stopping rule use the fraction of the first method of the spec (the paper's standard TTT).
//!
//! # Stages
//! [`run`] is [`prepare`] (roles, consistency checks, cosmology, haloes, particle matching,
//! Lagrangian positions, the IC field and its smoothing plan), then [`per_halo`] over every
//! halo (proto-haloes, true spins, the shear methods, the third-order term, δ0 and λ1), then
//! [`combine`] (stopping, tables, histograms, evolution, subsamples, correlations, the
//! document). A halo's [`PerHaloRecord`] depends on no other halo, so `per_halo` may run over
//! consecutive ranges apart, and `combine` of their records concatenated gives the same
//! document, to the byte, as `run`.

mod by_method;
mod combine;
mod correlate;
mod cosmology;
pub mod document;
mod error;
mod growth;
mod haloes;
mod inputs;
mod lagrangian;
mod per_halo;
mod prepare;
mod report;
pub mod resources;
mod roles;
mod selections;
mod shear;
pub mod spec;
mod tables;

use crate::progress::Progress;
use crate::snapshot::ids::IdIndex;

pub use by_method::ByMethod;
pub use combine::combine;
pub use document::AnalysisResult;
pub use error::AnalysisError;
pub use inputs::{LabelledCatalogue, LabelledMeta, LabelledSnapshot, RunContext, SnapshotSource};
pub use per_halo::{PerHaloRecord, per_halo};
pub use prepare::{Prepared, prepare};

/// The check [`run`] makes of the Lagrangian positions, alone: q from the ID lattice of `ic`
/// (`lagrangian` = `None`) or from a pre-initial snapshot with the same IDs, judged as for an
/// IC snapshot the spec names (`ic_named`) or one taken as the earliest. Returns how q was
/// obtained and the warning the document would carry.
///
/// # Errors
/// IDs missing from the pre-initial snapshot or forming no lattice, displacements that cannot
/// be unwrapped across the box, or an earliest snapshot that does not look like ICs.
pub fn check_lagrangian(
    ic: &LabelledSnapshot,
    lagrangian: Option<&LabelledSnapshot>,
    ic_named: bool,
) -> Result<(document::LagrangianInfo, Option<String>), AnalysisError> {
    let index = lagrangian
        .map(|l| {
            let index = IdIndex::new(&l.snapshot.ids)?;
            index.indices_of(&ic.snapshot.ids, &format!("{:?}", l.label))?;
            Ok::<_, AnalysisError>(index)
        })
        .transpose()?;
    let lag = lagrangian::LagrangianPositions::new(
        &ic.snapshot,
        lagrangian
            .zip(index)
            .map(|(l, i)| (std::borrow::Cow::Borrowed(&l.snapshot), i, l.label.as_str())),
        &ic.label,
        if ic_named {
            lagrangian::IcRole::Named
        } else {
            lagrangian::IcRole::Earliest
        },
    )?;
    Ok((lag.info(), lag.warning().map(str::to_string)))
}

/// Runs the analysis. `snaps` must hold every snapshot the spec names (labels unique); roles
/// left out of the spec are inferred from the scale factors.
///
/// # Errors
/// An invalid spec, snapshots that do not match (labels, particles, IDs, box), ICs whose IDs
/// do not give Lagrangian positions, halo-finding errors, or cancellation.
pub fn run<S: SnapshotSource + ?Sized>(
    snaps: &S,
    spec: &spec::JobSpec,
    context: &RunContext,
    progress: &dyn Progress,
) -> Result<AnalysisResult, AnalysisError> {
    let prepared = prepare(snaps, spec, context, progress)?;
    let records = per_halo(&prepared, 0..prepared.n_haloes(), progress)?;
    combine(&prepared, &records, progress)
}
