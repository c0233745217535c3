//! Opening halo catalogues on disk — GADGET-4's FoF/SUBFIND (`fof_subhalo_tab_NNN`, binary
//! format 1 or 2, or HDF5), Rockstar's binary halo files (`halos_NNN.<chunk>.bin`) and AHF's
//! pair `<prefix>.AHF_halos` + `<prefix>.AHF_particles` — told apart from snapshots and from
//! each other by content, never by name: a single file, or a multi-file set `base.0`, `base.1`,
//! … (`base.0.hdf5`, `base.0.bin`, …) named by its base path or by any of its parts, or either
//! file of AHF's pair. Names only find a file's companions (the other parts, AHF's other file)
//! and AHF's redshift, which its files do not hold.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ttt_core::halo::catalogue::GroupCatalogue;
use ttt_core::snapshot::Format;
use ttt_core::snapshot::fof_tab::{self, CataloguePart};
use ttt_core::snapshot::{ahf, rockstar, rockstar_ascii};

use crate::filekind::{FileKind, sniff};
use crate::hdf5;
use crate::snapfiles::PartNames;

/// What a catalogue (or one part of it) holds, from its headers and tables.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueInfo {
    /// `"1"`, `"2"` (Gadget binary), `"hdf5"`, `"rockstar"` or `"ahf"`.
    pub format: String,
    /// Files the catalogue is split into, as its header says (Rockstar's do not: the chunks
    /// given, or 1 for one chunk alone; AHF's pair: 2).
    pub num_files: u32,
    /// Groups read (all parts' for a whole catalogue, this file's for one part).
    pub n_groups: u64,
    /// Subhaloes read (likewise).
    pub n_subhaloes: u64,
    /// Member IDs of the groups read (likewise).
    pub n_ids: u64,
    /// Scale factor of the output; `None` when the files do not state it (AHF's, unless their
    /// names carry the redshift).
    pub scale_factor: Option<f64>,
    /// Redshift of the output, likewise.
    pub redshift: Option<f64>,
    /// Box side in file length units; `None` when the files do not state it (AHF's).
    pub box_file_units: Option<f64>,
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
    let kind = sniff(&paths[0])?;
    if kind == FileKind::RockstarCatalogue {
        return load_rockstar(paths);
    }
    if kind == FileKind::RockstarAscii {
        return Err(rockstar_ascii_refusal(&paths[0]));
    }
    if kind.is_ahf() {
        return load_ahf(paths);
    }
    if kind.is_velociraptor() {
        return load_velociraptor(paths);
    }
    if kind == FileKind::HbtSubSnap {
        return load_hbt(paths);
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
    let kind = sniff(path)?;
    if kind == FileKind::RockstarAscii {
        return Err(rockstar_ascii_refusal(path));
    }
    if kind == FileKind::RockstarCatalogue {
        // One chunk of a set, checked by itself; whether the set is whole (chunks 0 … n-1) is
        // for the set's check.
        let (chunk, bytes) = read_rockstar_chunk(path)?;
        let h = &chunk.header;
        return Ok(CatalogueInfo {
            format: "rockstar".to_string(),
            num_files: 1,
            n_groups: h.num_halos,
            n_subhaloes: 0,
            n_ids: h.num_particles,
            scale_factor: Some(h.scale_factor),
            redshift: Some(1.0 / h.scale_factor - 1.0),
            box_file_units: Some(h.box_size),
            bytes,
        });
    }
    if kind.is_ahf() {
        return validate_ahf_file(path, kind);
    }
    if kind.is_velociraptor() {
        return validate_velociraptor_file(path, kind);
    }
    if kind == FileKind::HbtSubSnap {
        return validate_hbt_file(path);
    }
    let (part, format, bytes) = read_part(path)?;
    if part.num_files == 1 {
        // A single-file catalogue must be whole by itself.
        fof_tab::combine_catalogues(vec![part.clone()])
            .with_context(|| format!("checking {}", path.display()))?;
    }
    Ok(info_of(&part, format, bytes))
}

/// Reads one of Rockstar's text catalogues (halos_*.ascii, out_*.list).
///
/// # Errors
/// What is wrong with the file, named.
pub fn read_rockstar_ascii(path: &Path) -> Result<rockstar_ascii::RockstarAscii> {
    rockstar_ascii::read_ascii(open_reader(path)?)
        .with_context(|| format!("reading {}", path.display()))
}

/// Why a Rockstar text catalogue cannot be a halo source, or what is wrong with the file.
fn rockstar_ascii_refusal(path: &Path) -> anyhow::Error {
    match read_rockstar_ascii(path) {
        Ok(cat) => anyhow::anyhow!(
            "{} is Rockstar's text catalogue of {} haloes at a = {}: {}",
            path.display(),
            cat.n_halos,
            cat.scale_factor,
            rockstar_ascii::MEMBERS_ARE_ELSEWHERE
        ),
        Err(e) => e,
    }
}

fn info_of(p: &CataloguePart, format: String, bytes: u64) -> CatalogueInfo {
    let c = &p.catalogue;
    CatalogueInfo {
        format,
        num_files: p.num_files,
        n_groups: c.groups.len() as u64,
        n_subhaloes: c.subhaloes.len() as u64,
        n_ids: p.n_ids,
        scale_factor: c.stated_scale_factor(),
        redshift: c.stated_redshift(),
        box_file_units: c.stated_box_size(),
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
    let n_ids = chunks.iter().map(|c| c.ids.len() as u64).sum();
    let info = finder_info(&cat, "rockstar", chunks.len(), n_ids, bytes);
    Ok((cat, info))
}

/// What a finder's whole catalogue holds: its objects' counts and what its files state of
/// their output (a time or box they leave unsaid is `None`), with the member IDs the files
/// list, counted as each format counts them.
fn finder_info(
    cat: &GroupCatalogue,
    format: &str,
    num_files: usize,
    n_ids: u64,
    bytes: u64,
) -> CatalogueInfo {
    CatalogueInfo {
        format: format.to_string(),
        num_files: u32::try_from(num_files).unwrap_or(u32::MAX),
        n_groups: cat.groups.len() as u64,
        n_subhaloes: cat.subhaloes.len() as u64,
        n_ids,
        scale_factor: cat.stated_scale_factor(),
        redshift: cat.stated_redshift(),
        box_file_units: cat.stated_box_size(),
        bytes,
    }
}

/// AHF's pair, in either order: the catalogue, with the redshift from their names when they
/// carry it (`<prefix>.z0.000.AHF_halos`), else without a time.
fn load_ahf(paths: &[PathBuf]) -> Result<(GroupCatalogue, CatalogueInfo)> {
    let mut halos = None;
    let mut particles = None;
    let mut bytes = 0;
    for p in paths {
        let kind = sniff(p)?;
        let slot = match kind {
            FileKind::AhfHalos => &mut halos,
            FileKind::AhfParticles => &mut particles,
            _ => bail!(
                "{} is not one of AHF's files, but {} is: an AHF catalogue is its .AHF_halos and                  .AHF_particles files",
                p.display(),
                paths[0].display()
            ),
        };
        if slot.is_some() {
            bail!(
                "{} is AHF's {} file, and so is another part: an AHF catalogue is one                  .AHF_halos and one .AHF_particles file",
                p.display(),
                if kind == FileKind::AhfHalos {
                    ".AHF_halos"
                } else {
                    ".AHF_particles"
                }
            );
        }
        bytes += std::fs::metadata(p)
            .with_context(|| format!("reading {}", p.display()))?
            .len();
        *slot = Some(p.clone());
    }
    let (Some(halos_path), Some(particles_path)) = (halos, particles) else {
        bail!(
            "an AHF catalogue is its .AHF_halos and its .AHF_particles file; {} alone was given",
            paths[0].display()
        );
    };
    let halos = ahf::read_halos(open_reader(&halos_path)?)
        .with_context(|| format!("reading {}", halos_path.display()))?;
    let particles = ahf::read_particles(open_reader(&particles_path)?)
        .with_context(|| format!("reading {}", particles_path.display()))?;
    let redshift = ahf_redshift(&[&halos_path, &particles_path])?;
    let cat = ahf::to_catalogue(&halos, &particles, redshift).with_context(|| {
        format!(
            "pairing {} with {}",
            halos_path.display(),
            particles_path.display()
        )
    })?;
    // AHF's files state no box: `stated_box_size` is `None`.
    let info = finder_info(&cat, "ahf", 2, particles.ids.len() as u64, bytes);
    Ok((cat, info))
}

/// The redshift AHF's file names carry, if any does; names that disagree are refused.
fn ahf_redshift(paths: &[&Path]) -> Result<Option<f64>> {
    let zs: Vec<(f64, &Path)> = paths
        .iter()
        .filter_map(|p| {
            let name = p.file_name()?.to_string_lossy();
            Some((ahf::redshift_from_name(&name)?, *p))
        })
        .collect();
    if let [(z0, p0), rest @ ..] = zs.as_slice()
        && let Some((z, p)) = rest.iter().find(|(z, _)| z != z0)
    {
        bail!(
            "{} is named for z = {z0}, {} for z = {z}: they are not of one AHF output",
            p0.display(),
            p.display()
        );
    }
    Ok(zs.first().map(|(z, _)| *z))
}

/// One of AHF's two files, read and checked by itself (the pair is checked together once both
/// are in).
fn validate_ahf_file(path: &Path, kind: FileKind) -> Result<CatalogueInfo> {
    let bytes = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    let reader = open_reader(path)?;
    let (n_groups, n_subhaloes, n_ids) = if kind == FileKind::AhfHalos {
        let halos =
            ahf::read_halos(reader).with_context(|| format!("reading {}", path.display()))?;
        let ids: std::collections::HashSet<i64> = halos.iter().map(|h| h.id).collect();
        let hosts = halos
            .iter()
            .filter(|h| h.host == h.id || !ids.contains(&h.host))
            .count() as u64;
        let listed = halos.iter().map(|h| h.npart).sum();
        (hosts, halos.len() as u64 - hosts, listed)
    } else {
        let particles =
            ahf::read_particles(reader).with_context(|| format!("reading {}", path.display()))?;
        (0, 0, particles.ids.len() as u64)
    };
    let redshift = ahf_redshift(&[path])?;
    Ok(CatalogueInfo {
        format: "ahf".to_string(),
        num_files: 2,
        n_groups,
        n_subhaloes,
        n_ids,
        scale_factor: redshift.map(|z| 1.0 / (1.0 + z)),
        redshift,
        box_file_units: None,
        bytes,
    })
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

/// The part files of the catalogue at `path`, in order, checked to exist: a finder's set
/// ([`finder_files`]), else as the header's file count says.
fn locate(path: &Path) -> Result<Vec<PathBuf>> {
    if let Some(files) = finder_files(path)? {
        return Ok(files);
    }
    crate::snapfiles::locate_parts(path, "catalogue", num_files)
}

/// The files of a halo finder's catalogue that `path` names, when it is one whose headers do
/// not say how many files it has: Rockstar's chunks `<base>.<k>.bin` (every one beside it,
/// which must be 0 … n-1: a missing one is named), or AHF's pair (`.AHF_halos` then
/// `.AHF_particles`, the other found by name). `None` for any other file.
///
/// # Errors
/// A file that cannot be read, a missing chunk or AHF file, named.
pub fn finder_files(path: &Path) -> Result<Option<Vec<PathBuf>>> {
    if !path.is_file() {
        if let Some(names) = PartNames::for_base(path) {
            return finder_files(&names.path(0));
        }
        return Ok(None);
    }
    let kind = sniff(path)?;
    if kind == FileKind::RockstarCatalogue {
        return rockstar_chunks(path).map(Some);
    }
    if kind == FileKind::RockstarAscii {
        // One file, refused as a halo source when read; its chunks are not looked for.
        return Ok(Some(vec![path.to_path_buf()]));
    }
    if kind.is_velociraptor() {
        return velociraptor_files(path).map(Some);
    }
    if kind == FileKind::HbtSubSnap {
        return hbt_files(path).map(Some);
    }
    if !kind.is_ahf() {
        return Ok(None);
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let (mine, other) = if kind == FileKind::AhfHalos {
        (".AHF_halos", ".AHF_particles")
    } else {
        (".AHF_particles", ".AHF_halos")
    };
    let Some(prefix) = name.strip_suffix(mine) else {
        bail!(
            "{} is AHF's {mine} file by its content, but its name does not end in {mine}, so its {other} file cannot be found beside it",
            path.display()
        );
    };
    let companion = path.with_file_name(format!("{prefix}{other}"));
    if !companion.is_file() {
        bail!(
            "{} is AHF's {mine} file, but its {other} file {} is not there: an AHF catalogue is both",
            path.display(),
            companion.display()
        );
    }
    let mut files = vec![path.to_path_buf(), companion];
    if kind == FileKind::AhfParticles {
        files.reverse();
    }
    Ok(Some(files))
}

/// Every chunk of the Rockstar set `path` is one of, in chunk order, checked to be 0 … n-1.
fn rockstar_chunks(path: &Path) -> Result<Vec<PathBuf>> {
    let Some((names, own)) = crate::snapfiles::part_of(path) else {
        return Ok(vec![path.to_path_buf()]);
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut found: Vec<(u64, PathBuf)> = std::fs::read_dir(&dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter_map(|p| {
            let (n, k) = crate::snapfiles::part_of(&p)?;
            (n == names && p.is_file()).then_some((k, p))
        })
        .collect();
    found.sort();
    if !found.iter().any(|(k, _)| *k == own) {
        found.push((own, path.to_path_buf()));
        found.sort();
    }
    if let Some(missing) = (0..found.len() as u64).find(|k| found[*k as usize].0 != *k) {
        bail!(
            "{} is chunk {own} of a Rockstar set of which chunk {missing} ({}) is missing:              Rockstar's headers do not say how many chunks there are, so every one from 0 on              must be there",
            path.display(),
            names.path(missing as usize).display()
        );
    }
    Ok(found.into_iter().map(|(_, p)| p).collect())
}

/// VELOCIraptor's four files of one output, by the ends of their names (before any `.<k>`).
const VR_SUFFIXES: [&str; 4] = [
    ".catalog_groups",
    ".catalog_particles",
    ".catalog_particles.unbound",
    ".properties",
];

/// A VELOCIraptor file's name split: the prefix, which of [`VR_SUFFIXES`], and the `.<k>` of
/// a set written by several tasks.
fn vr_name(path: &Path) -> Option<(String, usize, Option<u64>)> {
    let name = path.file_name()?.to_string_lossy().into_owned();
    let (stem, k) = match name.rsplit_once('.') {
        Some((stem, k)) if !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit()) => {
            (stem.to_string(), k.parse().ok())
        }
        _ => (name.clone(), None),
    };
    // The longest suffix first: `.catalog_particles.unbound` ends no `.catalog_particles`.
    [2, 0, 1, 3].into_iter().find_map(|i| {
        stem.strip_suffix(VR_SUFFIXES[i])
            .map(|prefix| (prefix.to_string(), i, k))
    })
}

/// The prefix of VELOCIraptor's `<prefix>.siminfo` or `<prefix>.units`, which task 0 writes
/// once for the whole set (no `.<k>`).
fn vr_info_prefix(path: &Path) -> Option<String> {
    let name = path.file_name()?.to_string_lossy().into_owned();
    VR_INFO_SUFFIXES
        .into_iter()
        .find_map(|s| name.strip_suffix(s).map(str::to_string))
}

/// The ASCII variant's files written once, beside the set's per-task files.
const VR_INFO_SUFFIXES: [&str; 2] = [".siminfo", ".units"];

/// `NProcs` of an ASCII VELOCIraptor file: its first line, `ThisTask NProcs` (the first line
/// only is read, at most 4 KiB of it).
fn vr_ascii_num_files(path: &Path) -> Result<u32> {
    use std::io::BufRead;
    let mut line = String::new();
    std::io::Read::take(open_reader(path)?, 4096)
        .read_line(&mut line)
        .with_context(|| format!("reading {}", path.display()))?;
    let words: Vec<u64> = line
        .split_ascii_whitespace()
        .map(str::parse)
        .collect::<Result<_, _>>()
        .map_err(|_| {
            anyhow::anyhow!(
                "{}: its first line {line:?} is not ThisTask NProcs",
                path.display()
            )
        })?;
    match words.as_slice() {
        [task, tasks] if task < tasks => u32::try_from(*tasks)
            .map_err(|_| anyhow::anyhow!("{}: NProcs = {tasks} is no file count", path.display())),
        _ => bail!(
            "{}: its first line {line:?} is not ThisTask NProcs with ThisTask < NProcs",
            path.display()
        ),
    }
}

/// Every file of the VELOCIraptor set `path` is one of, by name: for each of its
/// `Num_of_files` files (from its `catalog_groups`: the HDF5 dataset, or the ASCII header's
/// `NProcs`), the groups, bound, unbound and properties files, each checked to be there; for
/// the ASCII variant then `<prefix>.siminfo` and `<prefix>.units`. Nothing is sized by the
/// stated count: the first file it names that is missing stops the listing.
fn velociraptor_files(path: &Path) -> Result<Vec<PathBuf>> {
    let (prefix, k) = match (vr_name(path), vr_info_prefix(path)) {
        (Some((prefix, _, k)), _) => (prefix, k),
        (None, Some(prefix)) => {
            // Written once: the per-task files are `.<k>` ones unless the single one is there.
            let single = path.with_file_name(format!("{prefix}{}", VR_SUFFIXES[0]));
            let k = (!single.is_file()).then_some(0);
            (prefix, k)
        }
        (None, None) => bail!(
            "{} is a VELOCIraptor file by its content, but its name does not end in one of {}, \
             {}, so the set's other files cannot be found beside it",
            path.display(),
            VR_SUFFIXES.join(", "),
            VR_INFO_SUFFIXES.join(", ")
        ),
    };
    let name_of = |i: usize, k: Option<u64>| {
        let tail = k.map(|k| format!(".{k}")).unwrap_or_default();
        path.with_file_name(format!("{prefix}{}{tail}", VR_SUFFIXES[i]))
    };
    let groups0 = name_of(0, k.map(|_| 0));
    if !groups0.is_file() {
        bail!(
            "{} is a VELOCIraptor file, but the set's {} is not there",
            path.display(),
            groups0.display()
        );
    }
    let kind0 = sniff(&groups0)?;
    let n = match kind0 {
        FileKind::VrGroups => hdf5::velociraptor::read_groups(&groups0)?.num_files,
        FileKind::VrAsciiGroups => vr_ascii_num_files(&groups0)?,
        _ => bail!(
            "{} is named as the catalog_groups of {}'s VELOCIraptor set, but it is none by \
             its content (an ASCII one cut short to as many values as objects reads as a \
             particles file)",
            groups0.display(),
            path.display()
        ),
    };
    if n > 1 && k.is_none() {
        bail!(
            "{} says the VELOCIraptor set has Num_of_files = {n}, but its name has no .<k>",
            groups0.display()
        );
    }
    let mut files = Vec::new();
    for f in 0..u64::from(n) {
        for i in 0..4 {
            let p = name_of(i, k.map(|_| f));
            if !p.is_file() {
                bail!(
                    "{} is of a VELOCIraptor set of {n} file(s), of which {} is missing",
                    path.display(),
                    p.display()
                );
            }
            files.push(p);
        }
    }
    if kind0 == FileKind::VrAsciiGroups {
        for s in VR_INFO_SUFFIXES {
            let p = path.with_file_name(format!("{prefix}{s}"));
            if !p.is_file() {
                bail!(
                    "{} is of VELOCIraptor's ASCII set, whose {} (written once, by task 0) is \
                     missing: the set's time, h and units are there",
                    path.display(),
                    p.display()
                );
            }
            files.push(p);
        }
    }
    Ok(files)
}

/// One VELOCIraptor file read by itself, with its kind; `bound` says which a particles file
/// is (by its name, else `fallback`).
enum VrRead {
    Groups(ttt_core::snapshot::velociraptor::VrGroups),
    Particles(ttt_core::snapshot::velociraptor::VrParticles, Option<bool>),
    Properties(ttt_core::snapshot::velociraptor::VrProperties),
}

/// The text of one of VELOCIraptor's ASCII files.
fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("reading {} as text", path.display()))
}

/// One VELOCIraptor file; an ASCII `.properties` needs `units` (from the set's `.siminfo` and
/// `.units`), which it does not state itself.
fn read_vr(
    path: &Path,
    kind: FileKind,
    units: Option<ttt_core::snapshot::velociraptor::VrUnits>,
) -> Result<VrRead> {
    use ttt_core::snapshot::velociraptor as vr;
    let ctx = || format!("reading {}", path.display());
    // The core's messages name the file by its name; the context adds its whole path.
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let bound = || {
        vr_name(path).and_then(|(_, i, _)| match i {
            1 => Some(true),
            2 => Some(false),
            _ => None,
        })
    };
    Ok(match kind {
        FileKind::VrGroups => {
            VrRead::Groups(hdf5::velociraptor::read_groups(path).with_context(ctx)?)
        }
        FileKind::VrParticles => VrRead::Particles(
            hdf5::velociraptor::read_particles(path).with_context(ctx)?,
            bound(),
        ),
        FileKind::VrProperties => {
            VrRead::Properties(hdf5::velociraptor::read_properties(path).with_context(ctx)?)
        }
        FileKind::VrAsciiGroups => {
            VrRead::Groups(vr::parse_ascii_groups(&read_text(path)?, &name).with_context(ctx)?)
        }
        FileKind::VrAsciiParticles => VrRead::Particles(
            vr::parse_ascii_particles(&read_text(path)?, &name).with_context(ctx)?,
            bound(),
        ),
        FileKind::VrAsciiProperties => {
            let Some(units) = units else {
                bail!(
                    "{} is VELOCIraptor's ASCII .properties, which states no time, h or units: \
                     they are in the set's .siminfo and .units, which are not among its files",
                    path.display()
                );
            };
            VrRead::Properties(
                vr::parse_ascii_properties(&read_text(path)?, &name, units).with_context(ctx)?,
            )
        }
        _ => bail!("{} is not one of VELOCIraptor's files", path.display()),
    })
}

/// The units of an ASCII set from its `.siminfo` and `.units` among `paths` (told apart by
/// what they state, as an upload has no names): `None` when neither is there.
fn vr_info_units(
    paths: &[(PathBuf, FileKind)],
) -> Result<Option<ttt_core::snapshot::velociraptor::VrUnits>> {
    use ttt_core::snapshot::velociraptor as vr;
    let (mut siminfo, mut units) = (None, None);
    for (p, kind) in paths {
        if *kind != FileKind::VrInfo {
            continue;
        }
        let map = vr::parse_info(&read_text(p)?);
        let (slot, what) = if map.contains_key("Length_unit_to_kpc") {
            (&mut units, ".units")
        } else if map.contains_key("Period") || map.contains_key("ScaleFactor") {
            (&mut siminfo, ".siminfo")
        } else {
            bail!(
                "{} has name : value lines, but neither a .siminfo's (Period, ScaleFactor) \
                 nor a .units' (Length_unit_to_kpc)",
                p.display()
            );
        };
        if slot.is_some() {
            bail!(
                "{} is the VELOCIraptor set's {what}, and so is another of its files",
                p.display()
            );
        }
        *slot = Some((p.clone(), map));
    }
    match (siminfo, units) {
        (None, None) => Ok(None),
        (Some((s, si)), Some((u, un))) => vr::units_from_info(&si, &un)
            .map(Some)
            .with_context(|| format!("reading {} and {}", s.display(), u.display())),
        (Some((p, _)), None) => bail!(
            "{} is the VELOCIraptor set's .siminfo, but its .units is not among its files",
            p.display()
        ),
        (None, Some((p, _))) => bail!(
            "{} is the VELOCIraptor set's .units, but its .siminfo is not among its files",
            p.display()
        ),
    }
}

/// VELOCIraptor's set, its files in any order: each file's place in the set by its `File_id`,
/// a particles file bound or unbound by its name (`.catalog_particles.unbound`), else by order
/// (bound first, as the set is listed); an ASCII set's `.siminfo` and `.units` by what they
/// state.
fn load_velociraptor(paths: &[PathBuf]) -> Result<(GroupCatalogue, CatalogueInfo)> {
    use ttt_core::snapshot::velociraptor::{VrFile, to_catalogue};
    type Slots = (
        Option<ttt_core::snapshot::velociraptor::VrGroups>,
        Option<ttt_core::snapshot::velociraptor::VrParticles>,
        Option<ttt_core::snapshot::velociraptor::VrParticles>,
        Option<ttt_core::snapshot::velociraptor::VrProperties>,
    );
    let mut slots: std::collections::BTreeMap<u32, Slots> = Default::default();
    let mut bytes = 0;
    let twice = |p: &Path, what: &str, k: u32| {
        anyhow::anyhow!(
            "{} is the {what} of file {k} of the VELOCIraptor set, and so is another part",
            p.display()
        )
    };
    let kinds = paths
        .iter()
        .map(|p| Ok((p.clone(), sniff(p)?)))
        .collect::<Result<Vec<_>>>()?;
    let units = vr_info_units(&kinds)?;
    for (p, kind) in &kinds {
        bytes += std::fs::metadata(p)
            .with_context(|| format!("reading {}", p.display()))?
            .len();
        if *kind == FileKind::VrInfo {
            continue;
        }
        match read_vr(p, *kind, units)? {
            VrRead::Groups(g) => {
                let s = slots.entry(g.file_id).or_default();
                if s.0.is_some() {
                    return Err(twice(p, "catalog_groups", g.file_id));
                }
                s.0 = Some(g);
            }
            VrRead::Particles(l, bound) => {
                let k = l.file_id;
                let s = slots.entry(k).or_default();
                let bound = bound.unwrap_or(s.1.is_none());
                let slot = if bound { &mut s.1 } else { &mut s.2 };
                if slot.is_some() {
                    let what = if bound {
                        "catalog_particles"
                    } else {
                        "catalog_particles.unbound"
                    };
                    return Err(twice(p, what, k));
                }
                *slot = Some(l);
            }
            VrRead::Properties(q) => {
                let s = slots.entry(q.file_id).or_default();
                if s.3.is_some() {
                    return Err(twice(p, "properties", q.file_id));
                }
                s.3 = Some(q);
            }
        }
    }
    let mut files = Vec::with_capacity(slots.len());
    for (k, s) in slots {
        match s {
            (Some(groups), Some(bound), Some(unbound), Some(properties)) => files.push(VrFile {
                groups,
                bound,
                unbound,
                properties,
            }),
            (g, b, u, q) => {
                let missing: Vec<&str> = [
                    (g.is_none(), "catalog_groups"),
                    (b.is_none(), "catalog_particles"),
                    (u.is_none(), "catalog_particles.unbound"),
                    (q.is_none(), "properties"),
                ]
                .into_iter()
                .filter_map(|(m, n)| m.then_some(n))
                .collect();
                bail!(
                    "file {k} of the VELOCIraptor set of {} lacks its {}",
                    paths[0].display(),
                    missing.join(", ")
                );
            }
        }
    }
    let cat = to_catalogue(&files)
        .with_context(|| format!("joining the VELOCIraptor set of {}", paths[0].display()))?;
    let n_ids = files
        .iter()
        .map(|f| (f.bound.ids.len() + f.unbound.ids.len()) as u64)
        .sum();
    let info = finder_info(&cat, "velociraptor", paths.len(), n_ids, bytes);
    Ok((cat, info))
}

/// One of VELOCIraptor's files, read and checked by itself (the set is checked together once
/// every file is in): its objects (hosts and subhaloes by `Parent_halo_ID` or `hostHaloID`),
/// its IDs, and the properties' time and box.
///
/// The ASCII variant is refused: its `.properties` cannot be read without the set's `.siminfo`
/// and `.units`, so a file of it is no checkable part by itself; read in place, it is whole.
fn validate_velociraptor_file(path: &Path, kind: FileKind) -> Result<CatalogueInfo> {
    if kind.is_velociraptor_ascii() {
        bail!(
            "{} is a file of VELOCIraptor's ASCII variant, which cannot be uploaded: its \
             .properties are read only with the set's .siminfo and .units, so no file of it \
             can be checked by itself. Register the set in place by the path of any of its \
             files, or upload its HDF5 variant",
            path.display()
        );
    }
    let bytes = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    let mut info = CatalogueInfo {
        format: "velociraptor".to_string(),
        num_files: 4,
        n_groups: 0,
        n_subhaloes: 0,
        n_ids: 0,
        scale_factor: None,
        redshift: None,
        box_file_units: None,
        bytes,
    };
    let hosts = |parents: &[i64]| parents.iter().filter(|&&p| p == -1).count() as u64;
    match read_vr(path, kind, None)? {
        VrRead::Groups(g) => {
            info.num_files = g.num_files.saturating_mul(4);
            info.n_groups = hosts(&g.parent_halo_id);
            info.n_subhaloes = g.parent_halo_id.len() as u64 - info.n_groups;
        }
        VrRead::Particles(l, _) => {
            info.num_files = l.num_files.saturating_mul(4);
            if l.ids.len() as u64 != l.n_stated {
                bail!(
                    "{}: Num_of_particles_in_groups = {}, but Particle_IDs holds {} (a \
                     truncated file)",
                    path.display(),
                    l.n_stated,
                    l.ids.len()
                );
            }
            info.n_ids = l.ids.len() as u64;
        }
        VrRead::Properties(q) => {
            info.num_files = q.num_files.saturating_mul(4);
            q.units
                .length_unit_mpc_h()
                .with_context(|| format!("reading {}", path.display()))?;
            info.n_groups = hosts(&q.host_halo_id);
            info.n_subhaloes = q.host_halo_id.len() as u64 - info.n_groups;
            info.scale_factor = Some(q.units.time);
            info.redshift = Some(1.0 / q.units.time - 1.0);
            info.box_file_units = Some(q.units.period);
        }
    }
    Ok(info)
}

/// An HBT file's name split: the name before `.<k>.hdf5` and `k`, or `None` for a name with
/// no `.<k>` (HBT+'s single `SubSnap_<snap>.hdf5`).
fn hbt_name(path: &Path) -> Option<(String, u32)> {
    let name = path.file_name()?.to_str()?;
    let stem = name.strip_suffix(".hdf5")?;
    let (prefix, k) = stem.rsplit_once('.')?;
    if k.is_empty() || !k.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((prefix.to_string(), k.parse().ok()?))
}

/// Every file of the HBT set `path` is one of: `<prefix>.<k>.hdf5` for `k` in 0 …
/// `NumberOfFiles` - 1 beside it, or `path` alone when its name has no `.<k>` (then
/// `NumberOfFiles` must be 1).
fn hbt_files(path: &Path) -> Result<Vec<PathBuf>> {
    let index = hbt_name(path).map_or(0, |(_, k)| k);
    let n = hdf5::hbt::read_subsnap(path, index)?.num_files;
    let Some((prefix, _)) = hbt_name(path) else {
        if n != 1 {
            bail!(
                "{} says the HBT set has NumberOfFiles = {n}, but its name has no .<k> before \
                 .hdf5 to find the others by",
                path.display()
            );
        }
        return Ok(vec![path.to_path_buf()]);
    };
    let dir = path.parent().unwrap_or(Path::new(""));
    (0..n)
        .map(|k| {
            let p = dir.join(format!("{prefix}.{k}.hdf5"));
            if p.is_file() {
                Ok(p)
            } else {
                bail!(
                    "{} is of an HBT set of NumberOfFiles = {n}, of which {} is missing",
                    path.display(),
                    p.display()
                )
            }
        })
        .collect()
}

/// An HBT set, each file's place in the set by its name (`.<k>`) when every name has one, else
/// by its place in the list (an upload's stored parts are named by content, in part order).
fn load_hbt(paths: &[PathBuf]) -> Result<(GroupCatalogue, CatalogueInfo)> {
    let mut files = Vec::with_capacity(paths.len());
    let mut bytes = 0;
    let named = paths.iter().all(|p| hbt_name(p).is_some());
    for (i, p) in paths.iter().enumerate() {
        bytes += std::fs::metadata(p)
            .with_context(|| format!("reading {}", p.display()))?
            .len();
        let k = match hbt_name(p) {
            Some((_, k)) if named => k,
            _ => i as u32,
        };
        files.push(hdf5::hbt::read_subsnap(p, k)?);
    }
    let cat = ttt_core::snapshot::hbt::to_catalogue(&files)
        .with_context(|| format!("joining the HBT set of {}", paths[0].display()))?;
    let n_ids = cat.member_ids.as_ref().map_or(0, |m| m.ids.len() as u64);
    let info = finder_info(&cat, "hbt", paths.len(), n_ids, bytes);
    Ok((cat, info))
}

/// One HBT file, read and checked by itself (the set is joined once every file is in): its
/// counts against each other, its time; the objects are its subhaloes (Nbound ≥ 2), the hosts
/// among them those of Rank 0 or with no host.
fn validate_hbt_file(path: &Path) -> Result<CatalogueInfo> {
    let bytes = std::fs::metadata(path)
        .with_context(|| format!("reading {}", path.display()))?
        .len();
    let k = hbt_name(path).map_or(0, |(_, k)| k);
    let f = hdf5::hbt::read_subsnap(path, k)?;
    if f.particles.len() != f.subhaloes.len() {
        bail!(
            "{}: Subhalos has {} rows, SubhaloParticles {}",
            path.display(),
            f.subhaloes.len(),
            f.particles.len()
        );
    }
    for (s, ids) in f.subhaloes.iter().zip(&f.particles) {
        if s.nbound < 0 || s.nbound as u64 != ids.len() as u64 {
            bail!(
                "{}: subhalo TrackId {} has Nbound = {}, but SubhaloParticles lists {} IDs for it",
                path.display(),
                s.track_id,
                s.nbound,
                ids.len()
            );
        }
    }
    let resolved: Vec<_> = f.subhaloes.iter().filter(|s| s.nbound >= 2).collect();
    let hosts = resolved
        .iter()
        .filter(|s| s.rank == 0 || s.host_halo_id == -1)
        .count() as u64;
    let a = f.scale_factor;
    Ok(CatalogueInfo {
        format: "hbt".to_string(),
        num_files: f.num_files,
        n_groups: hosts,
        n_subhaloes: resolved.len() as u64 - hosts,
        n_ids: f.particles.iter().map(|p| p.len() as u64).sum(),
        scale_factor: Some(a),
        redshift: Some(1.0 / a - 1.0),
        box_file_units: None,
        bytes,
    })
}
