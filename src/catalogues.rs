//! Opening halo catalogues on disk — GADGET-4's FoF/SUBFIND (`fof_subhalo_tab_NNN`, binary
//! format 1 or 2, or HDF5) and Rockstar's binary halo files (`halos_NNN.<chunk>.bin`) — told
//! apart from snapshots and from each other by content, never by name: a single file, or a
//! multi-file set `base.0`, `base.1`, … (`base.0.hdf5`, `base.0.bin`, …) named by its base path
//! or by any of its parts.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ttt_core::halo::catalogue::GroupCatalogue;
use ttt_core::snapshot::Format;
use ttt_core::snapshot::fof_tab::{self, CataloguePart};
use ttt_core::snapshot::rockstar;

use crate::filekind::{FileKind, sniff};
use crate::hdf5;
use crate::snapfiles::PartNames;

/// What a catalogue (or one part of it) holds, from its headers and tables.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueInfo {
    /// `"1"`, `"2"` (Gadget binary) or `"hdf5"`.
    pub format: String,
    /// Files the catalogue is split into, as its header says.
    pub num_files: u32,
    /// Groups read (all parts' for a whole catalogue, this file's for one part).
    pub n_groups: u64,
    /// Subhaloes read (likewise).
    pub n_subhaloes: u64,
    /// Member IDs of the groups read (likewise).
    pub n_ids: u64,
    /// Scale factor of the output.
    pub scale_factor: f64,
    /// Redshift of the output.
    pub redshift: f64,
    /// Box side in file length units.
    pub box_file_units: f64,
    /// Bytes of the files read.
    pub bytes: u64,
}

/// Whether the file at `path` is a group catalogue, binary or HDF5, as [`sniff`] tells it
/// apart from a snapshot.
///
/// # Errors
/// A file that cannot be read, named.
pub fn is_catalogue(path: &Path) -> Result<bool> {
    Ok(sniff(path)?.is_catalogue())
}

/// Whether `path` names a catalogue: a file that [`is_catalogue`], or a multi-file base whose
/// part 0 is one. `false` when nothing is there.
///
/// # Errors
/// A file that cannot be read, named.
pub fn names_catalogue(path: &Path) -> Result<bool> {
    if path.is_file() {
        return is_catalogue(path);
    }
    match PartNames::for_base(path) {
        Some(names) => is_catalogue(&names.path(0)),
        None => Ok(false),
    }
}

/// Reads a catalogue: `path` is a single file, a multi-file base whose parts `path.0`, `path.1`,
/// … (or `path.0.hdf5`, …) exist, or one such part.
///
/// # Errors
/// When nothing is found, a part named by the header's file count is missing, or a part cannot
/// be read or does not fit the others; every message names the path concerned.
pub fn open_catalogue(path: &Path) -> Result<(GroupCatalogue, CatalogueInfo)> {
    let parts = locate(path)?;
    let n = parts.len();
    if n == 1 {
        // Every message of a single file's reading names it already.
        return load_catalogue_files(&parts);
    }
    load_catalogue_files(&parts)
        .with_context(|| format!("reading the {n} parts of the catalogue {}", path.display()))
}

/// Reads a catalogue from its part files given in part order (as the service stores them, under
/// content addresses rather than `base.N` names); one path is a single-file catalogue. Every
/// part is checked, then the parts are checked against each other and combined.
///
/// # Errors
/// When there are no paths, a part cannot be read (named), the parts are of different formats,
/// or they do not fit together.
pub fn load_catalogue_files(paths: &[PathBuf]) -> Result<(GroupCatalogue, CatalogueInfo)> {
    if paths.is_empty() {
        bail!("a catalogue needs at least one part file");
    }
    if sniff(&paths[0])? == FileKind::RockstarCatalogue {
        return load_rockstar(paths);
    }
    let mut parts = Vec::with_capacity(paths.len());
    let mut format0: Option<String> = None;
    let mut bytes = 0;
    for (i, p) in paths.iter().enumerate() {
        let (part, format, size) = read_part(p)?;
        match &format0 {
            None => format0 = Some(format),
            Some(f) if *f != format => bail!(
                "{} (part {i}) is a format-{format} catalogue, part 0 ({}) format {f}",
                p.display(),
                paths[0].display()
            ),
            Some(_) => {}
        }
        bytes += size;
        parts.push(part);
    }
    let whole = fof_tab::combine_catalogues(parts)
        .with_context(|| format!("combining the parts of {}", paths[0].display()))?;
    let info = info_of(&whole, format0.unwrap_or_default(), bytes);
    Ok((whole.catalogue, info))
}

/// Reads and checks one part of a catalogue (every table read): what an upload gets before it
/// is stored. The counts are this file's.
///
/// # Errors
/// What is wrong with the file, naming it and the block or dataset.
pub fn validate_catalogue_part(path: &Path) -> Result<CatalogueInfo> {
    if sniff(path)? == FileKind::RockstarCatalogue {
        let (chunk, bytes) = read_rockstar_chunk(path)?;
        // A chunk alone must be chunk 0 of a one-writer run to be whole.
        let cat = rockstar::to_catalogue(std::slice::from_ref(&chunk))
            .with_context(|| format!("checking {}", path.display()))?;
        return Ok(rockstar_info(&cat, &[chunk], bytes));
    }
    let (part, format, bytes) = read_part(path)?;
    if part.num_files == 1 {
        // A single-file catalogue must be whole by itself.
        fof_tab::combine_catalogues(vec![part.clone()])
            .with_context(|| format!("checking {}", path.display()))?;
    }
    Ok(info_of(&part, format, bytes))
}

fn info_of(p: &CataloguePart, format: String, bytes: u64) -> CatalogueInfo {
    let c = &p.catalogue;
    CatalogueInfo {
        format,
        num_files: p.num_files,
        n_groups: c.groups.len() as u64,
        n_subhaloes: c.subhaloes.len() as u64,
        n_ids: p.n_ids,
        scale_factor: c.scale_factor,
        redshift: c.redshift,
        box_file_units: c.box_size,
        bytes,
    }
}

/// One Rockstar binary file, and its size in bytes.
fn read_rockstar_chunk(path: &Path) -> Result<(rockstar::RockstarChunk, u64)> {
    let bytes = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    let chunk = rockstar::read_chunk(&mut open_reader(path)?, bytes)
        .with_context(|| format!("reading {}", path.display()))?;
    Ok((chunk, bytes))
}

/// A Rockstar catalogue from its chunk files (hosts as groups, subhaloes below them).
fn load_rockstar(paths: &[PathBuf]) -> Result<(GroupCatalogue, CatalogueInfo)> {
    let mut chunks = Vec::with_capacity(paths.len());
    let mut bytes = 0;
    for p in paths {
        if sniff(p)? != FileKind::RockstarCatalogue {
            bail!(
                "{} is not a Rockstar halo file, but {} is: the parts of a catalogue are of one finder",
                p.display(),
                paths[0].display()
            );
        }
        let (chunk, size) = read_rockstar_chunk(p)?;
        bytes += size;
        chunks.push(chunk);
    }
    let cat = rockstar::to_catalogue(&chunks)
        .with_context(|| format!("combining the chunks of {}", paths[0].display()))?;
    let info = rockstar_info(&cat, &chunks, bytes);
    Ok((cat, info))
}

fn rockstar_info(
    cat: &GroupCatalogue,
    chunks: &[rockstar::RockstarChunk],
    bytes: u64,
) -> CatalogueInfo {
    CatalogueInfo {
        format: "rockstar".to_string(),
        num_files: u32::try_from(chunks.len()).unwrap_or(u32::MAX),
        n_groups: cat.groups.len() as u64,
        n_subhaloes: cat.subhaloes.len() as u64,
        n_ids: chunks.iter().map(|c| c.ids.len() as u64).sum(),
        scale_factor: cat.scale_factor,
        redshift: cat.redshift,
        box_file_units: cat.box_size,
        bytes,
    }
}

/// One part, with its format name and size in bytes.
fn read_part(path: &Path) -> Result<(CataloguePart, String, u64)> {
    let bytes = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    if sniff(path)?.is_hdf5() {
        let part = hdf5::read_catalogue_part(path)?;
        return Ok((part, "hdf5".to_string(), bytes));
    }
    let part = fof_tab::read_catalogue(&mut open_reader(path)?)
        .with_context(|| format!("reading {}", path.display()))?;
    let format = match part.layout.map(|l| l.format) {
        Some(Format::Two) => "2",
        _ => "1",
    };
    Ok((part, format.to_string(), bytes))
}

fn open_reader(path: &Path) -> Result<BufReader<File>> {
    let f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    Ok(BufReader::new(f))
}

/// The file count the catalogue at `path` says it has (its header only).
fn num_files(path: &Path) -> Result<usize> {
    let kind = sniff(path)?;
    if kind == FileKind::RockstarCatalogue {
        // Rockstar's headers do not say: the chunks present, 0, 1, … in a row.
        return Ok(crate::snapfiles::snapshot_parts(path).len().max(1));
    }
    let n = if kind.is_hdf5() {
        hdf5::catalogue_num_files(path)?
    } else {
        fof_tab::read_catalogue_header(&mut open_reader(path)?)
            .with_context(|| format!("reading {}", path.display()))?
            .0
            .num_files
    };
    Ok(usize::try_from(n.max(1)).unwrap_or(1))
}

/// The part files of the catalogue at `path`, in order, checked to exist.
fn locate(path: &Path) -> Result<Vec<PathBuf>> {
    crate::snapfiles::locate_parts(path, "catalogue", num_files)
}
