//! The inputs of one analysis, loaded from files: the labelled snapshots, the halo catalogues and
//! the run context (each label's SHA-256 for the provenance, and the softening and spectrum a
//! demo universe's `manifest.json` states). `ttt analyze` names its files by path, the service's
//! job child by their stored parts; both load through [`load`], so that a job and the command
//! line read the same files the same way.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use rayon::prelude::*;
use ttt_core::analysis::document::InputInfo;
use ttt_core::analysis::{AnalysisError, LabelledMeta, RunContext, SnapshotSource};
use ttt_core::cosmology::Cosmology;
use ttt_core::halo::catalogue::GroupCatalogue;
use ttt_core::halo::default_softening;
use ttt_core::progress::Progress;
use ttt_core::snapshot::{Snapshot, SnapshotMeta, SnapshotUnits};

use crate::snapfiles::{labelled_catalogue, sha256_of, sidecar_manifest, snapshot_parts};

/// Where a label's files are.
#[derive(Debug, Clone, PartialEq)]
pub enum Files {
    /// A path as a user gives it: a file, one part of a multi-file set or the set's base. A
    /// `manifest.json` beside it that lists it states its units, softening and spectrum.
    Path(PathBuf),
    /// Stored part files in part order (content addresses, not `base.N` names), and the SHA-256
    /// of a single part when it is known already.
    Parts {
        /// The part files, in order.
        parts: Vec<PathBuf>,
        /// The one part's SHA-256, as stored.
        sha256: Option<String>,
    },
}

/// A label and its files.
#[derive(Debug, Clone, PartialEq)]
pub struct Labelled {
    /// The label.
    pub label: String,
    /// Its files.
    pub files: Files,
}

/// What to load.
pub struct InputSet<'a> {
    /// The snapshots, in the order the analysis takes them.
    pub snapshots: &'a [Labelled],
    /// The halo catalogues.
    pub catalogues: &'a [Labelled],
    /// The Gadget particle type analysed.
    pub particle_type: usize,
    /// The units of a file that states none, over a base (a manifest's units, else Gadget's
    /// defaults): the command line's flags, or the simulation's metadata.
    pub units: &'a (dyn Fn(SnapshotUnits) -> Result<SnapshotUnits> + Sync),
}

/// One snapshot's header, with what its manifest states and the units a read takes.
struct SnapshotHeader {
    meta: SnapshotMeta,
    /// The units its file states over the fallback: those the snapshot is read with.
    units: SnapshotUnits,
    /// The units given where the file states none.
    fallback: SnapshotUnits,
    softening: Option<f64>,
    spectrum: Option<ttt_core::spectrum::PowerSpectrum>,
}

/// The loaded inputs, ready for [`ttt_core::analysis::run`].
pub struct Inputs<'a> {
    /// The snapshots, read as the analysis asks for them.
    pub snapshots: SnapshotFiles<'a>,
    /// The provenance, catalogues, and the softening and spectrum of the manifests (the caller
    /// may put the simulation's own in their place).
    pub context: RunContext,
    /// Seconds spent reading the headers and the catalogues.
    pub read_s: f64,
    /// Seconds spent hashing the files.
    pub hash_s: f64,
}

/// An analysis's snapshots on disk: their headers, read up front, and their particles, read
/// when the analysis asks ([`SnapshotSource`]), each snapshot once.
pub struct SnapshotFiles<'a> {
    set: &'a InputSet<'a>,
    headers: Vec<SnapshotHeader>,
    /// Nanoseconds spent reading particles.
    read_ns: AtomicU64,
}

impl SnapshotFiles<'_> {
    /// Seconds spent reading particles so far.
    pub fn read_seconds(&self) -> f64 {
        self.read_ns.load(Ordering::Relaxed) as f64 * 1e-9
    }
}

impl SnapshotSource for SnapshotFiles<'_> {
    fn headers(&self) -> Result<Vec<LabelledMeta>, AnalysisError> {
        Ok(self
            .set
            .snapshots
            .iter()
            .zip(&self.headers)
            .map(|(l, h)| LabelledMeta {
                label: l.label.clone(),
                meta: h.meta,
            })
            .collect())
    }

    fn read(&self, i: usize) -> Result<Snapshot, AnalysisError> {
        let started = Instant::now();
        let Labelled { label, files } = &self.set.snapshots[i];
        let fallback = &self.headers[i].fallback;
        let read = match files {
            Files::Path(path) => {
                crate::snapfiles::load_snapshot(path, fallback, self.set.particle_type)
            }
            Files::Parts { parts, .. } => {
                crate::snapfiles::load_part_files(parts, fallback, self.set.particle_type)
            }
        };
        let elapsed = u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.read_ns.fetch_add(elapsed, Ordering::Relaxed);
        let (snapshot, _) = read
            .with_context(|| format!("snapshot {label:?}"))
            .map_err(|e| AnalysisError::Input(format!("{e:#}")))?;
        Ok(snapshot)
    }
}

/// Loads `set`: every snapshot's header (the file's own units over [`InputSet::units`]), then
/// every catalogue (its length unit that of the snapshot it indexes), then the SHA-256 of
/// every label, in parallel. The particles are read later, as the analysis asks for them.
///
/// # Errors
/// A file that cannot be read, named with its label (`snapshot "z0"`, `halo catalogue "fof"`).
pub fn load<'a>(set: &'a InputSet<'a>, progress: &dyn Progress) -> Result<Inputs<'a>> {
    let started = Instant::now();
    progress.report("reading", 0.0);
    let header = |Labelled { label, files }: &Labelled| -> Result<SnapshotHeader> {
        match files {
            Files::Path(path) => {
                let manifest = sidecar_manifest(path)?;
                let base = manifest
                    .as_ref()
                    .map_or_else(SnapshotUnits::default, |m| m.units);
                // An HDF5 file's own unit attributes win over these; the metadata is the fallback.
                let fallback = (set.units)(base)?;
                let (meta, units) =
                    crate::snapfiles::read_headers(path, &fallback, set.particle_type)
                        .with_context(|| format!("snapshot {label:?}"))?;
                Ok(SnapshotHeader {
                    meta,
                    units,
                    fallback,
                    softening: manifest.as_ref().map(|m| m.softening_mpc_h),
                    spectrum: manifest.map(|m| m.params.spectrum),
                })
            }
            // An HDF5 file's own units win over the simulation's metadata.
            Files::Parts { parts, .. } => {
                let fallback = (set.units)(SnapshotUnits::default())?;
                let (meta, units) =
                    crate::snapfiles::read_part_headers(parts, &fallback, set.particle_type)
                        .with_context(|| format!("snapshot {label:?}"))?;
                Ok(SnapshotHeader {
                    meta,
                    units,
                    fallback,
                    softening: None,
                    spectrum: None,
                })
            }
        }
    };
    let headers = set
        .snapshots
        .iter()
        .map(header)
        .collect::<Result<Vec<_>>>()?;
    // The first manifest that states them, in label order.
    let spectrum = headers.iter().find_map(|h| h.spectrum);
    let softening = headers.iter().rev().find_map(|h| h.softening);
    let units_read: Vec<(f64, SnapshotUnits)> = headers
        .iter()
        .map(|h| (h.meta.scale_factor, h.units))
        .collect();
    let fallback = (set.units)(SnapshotUnits::default())?;
    let catalogues = set
        .catalogues
        .iter()
        .map(|Labelled { label, files }| {
            let cat = load_catalogue(files).with_context(|| format!("halo catalogue {label:?}"))?;
            Ok(labelled_catalogue(label, cat, &units_read, &fallback))
        })
        .collect::<Result<Vec<_>>>()?;
    let read_s = started.elapsed().as_secs_f64();
    let hashing = Instant::now();
    let inputs = set
        .snapshots
        .iter()
        .chain(set.catalogues)
        .collect::<Vec<_>>()
        .par_iter()
        .map(|l| {
            Ok(InputInfo {
                label: l.label.clone(),
                sha256: Some(sha256(&l.files)?),
            })
        })
        .collect::<Result<_>>()?;
    let hash_s = hashing.elapsed().as_secs_f64();
    Ok(Inputs {
        snapshots: SnapshotFiles {
            set,
            headers,
            read_ns: AtomicU64::new(0),
        },
        context: RunContext {
            softening,
            code_version: env!("CARGO_PKG_VERSION").into(),
            inputs,
            spectrum,
            catalogues,
        },
        read_s,
        hash_s,
    })
}

fn load_catalogue(files: &Files) -> Result<GroupCatalogue> {
    let (cat, _) = match files {
        Files::Path(path) => crate::catalogues::open_catalogue(path)?,
        Files::Parts { parts, .. } => crate::catalogues::load_catalogue_files(parts)?,
    };
    Ok(cat)
}

/// A label's identity for the provenance: the SHA-256 of its one file, or of its parts'
/// concatenation in part order.
fn sha256(files: &Files) -> Result<String> {
    match files {
        Files::Path(path) => sha256_of(&snapshot_parts(path)),
        Files::Parts {
            parts,
            sha256: Some(sha),
        } if parts.len() == 1 => Ok(sha.clone()),
        Files::Parts { parts, .. } => sha256_of(parts),
    }
}

/// A snapshot named by path in internal units, with the metadata an analysis needs: units and
/// cosmology from a `manifest.json` beside it when there is one (else Gadget's defaults and the
/// header), and the softening given, else the manifest's, else a tenth of the mean spacing.
pub struct LoadedSnapshot {
    /// The snapshot.
    pub snap: Snapshot,
    /// The units it was read with.
    pub units: SnapshotUnits,
    /// The manifest's cosmology, else the header's.
    pub cosmo: Cosmology,
    /// Comoving softening (Mpc/h).
    pub softening: f64,
    /// Where the softening came from.
    pub softening_source: &'static str,
}

/// Reads the snapshot at `path` (as [`crate::snapfiles::load_snapshot`] finds it) as
/// [`LoadedSnapshot`] says; `units` puts the command line's flags over the manifest's units.
///
/// # Errors
/// An unreadable snapshot or manifest, bad units, or a header cosmology that is none.
pub fn load_named_snapshot(
    path: &Path,
    units: &(dyn Fn(SnapshotUnits) -> Result<SnapshotUnits> + Sync),
    particle_type: usize,
    softening: Option<f64>,
) -> Result<LoadedSnapshot> {
    let manifest = sidecar_manifest(path)?;
    let base_units = manifest
        .as_ref()
        .map_or_else(SnapshotUnits::default, |m| m.units);
    // An HDF5 file's own unit attributes win over these; the metadata is the fallback.
    let fallback = units(base_units)?;
    let (snap, units) = crate::snapfiles::load_snapshot(path, &fallback, particle_type)?;
    let cosmo = match &manifest {
        Some(m) => m.params.cosmology,
        None => Cosmology::new(snap.omega_m, snap.omega_lambda, snap.h)
            .with_context(|| format!("{}: the header's cosmology", path.display()))?,
    };
    let (softening, softening_source) = match (softening, &manifest) {
        (Some(s), _) => (s, "command line"),
        (None, Some(m)) => (m.softening_mpc_h, "manifest.json"),
        (None, None) => (
            default_softening(snap.box_mpc_h, snap.n_particles()),
            "0.1 of the mean spacing",
        ),
    };
    Ok(LoadedSnapshot {
        snap,
        units,
        cosmo,
        softening,
        softening_source,
    })
}
