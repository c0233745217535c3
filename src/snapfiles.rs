//! Opening snapshots on disk — Gadget binary (formats 1 and 2) or HDF5 (GADGET-4, SWIFT,
//! AREPO), told apart by content, never by name: a single file, or a multi-file set `base.0`,
//! `base.1`, … (`base.0.hdf5`, … for HDF5) named by its base path or by any of its parts.

use std::ffi::OsString;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{GadgetFile, Header, Layout, Snapshot, SnapshotMeta, SnapshotUnits};

use crate::filekind::sniff;
use crate::hdf5::{self, FileUnits, Hdf5Info, Types};

/// Read buffer per file: big enough that the record-by-record reads stream.
const BUF_BYTES: usize = 1 << 20;

/// How a snapshot's files are laid out on disk.
#[derive(Debug, Clone, PartialEq)]
pub enum SnapshotFormat {
    /// Gadget binary, format 1 or 2.
    Gadget(Layout),
    /// HDF5, with what the file says about itself (layout, units) for the type read.
    Hdf5(Box<Hdf5Info>),
}

impl SnapshotFormat {
    /// The units to convert with: what the file states (HDF5) over `fallback` (the simulation's
    /// metadata or the command line); `fallback` itself for Gadget binary, whose header has none.
    pub fn units(&self, fallback: &SnapshotUnits) -> SnapshotUnits {
        match self {
            SnapshotFormat::Gadget(_) => *fallback,
            SnapshotFormat::Hdf5(info) => info.units.resolve(fallback),
        }
    }

    /// The units the file states (none for Gadget binary).
    pub fn file_units(&self) -> FileUnits {
        match self {
            SnapshotFormat::Gadget(_) => FileUnits::default(),
            SnapshotFormat::Hdf5(info) => info.units.clone(),
        }
    }
}

/// Whether the file at `path` is HDF5, as [`sniff`] says.
fn is_hdf5(path: &Path) -> Result<bool> {
    Ok(sniff(path)?.is_hdf5())
}

/// A halo catalogue ready for the analysis: its length unit is that of the loaded snapshot of
/// the same output (`loaded`: each snapshot's scale factor and the units it was read with), the
/// one it indexes and whose code wrote both, else `fallback`'s (the analysis then refuses the
/// pairing by time).
pub fn labelled_catalogue(
    label: &str,
    catalogue: ttt_core::halo::catalogue::GroupCatalogue,
    loaded: &[(f64, SnapshotUnits)],
    fallback: &SnapshotUnits,
) -> ttt_core::analysis::LabelledCatalogue {
    let units = loaded
        .iter()
        .find(|(a, _)| catalogue.is_of_output(*a))
        .map_or(fallback, |(_, u)| u);
    ttt_core::analysis::LabelledCatalogue {
        label: label.to_string(),
        length_unit_mpc_h: units.length_mpc_h,
        catalogue,
    }
}

/// Reads a snapshot, every particle type: `path` is a single file, a multi-file base path whose
/// parts `path.0`, `path.1`, … (or `path.0.hdf5`, …) exist, or one such part. Parts are combined
/// into one [`GadgetFile`]; the number of files read is returned alongside the format of part 0.
///
/// # Errors
/// When nothing is found at `path` (nor at `path.0`), a part named by part 0's file count is
/// missing, the parts' formats differ, or a file cannot be read or decoded; every message
/// names the path concerned.
pub fn open_snapshot(path: &Path) -> Result<(GadgetFile, SnapshotFormat, usize)> {
    open_types(path, Types::All)
}

/// A snapshot of one particle type in internal units, read from `path` (as [`open_snapshot`]
/// finds it) with the file's own units over `fallback`. Of an HDF5 file only that type's
/// datasets are read. Returns the units used.
///
/// # Errors
/// As [`open_snapshot`], or a type the snapshot does not hold.
pub fn load_snapshot(
    path: &Path,
    fallback: &SnapshotUnits,
    particle_type: usize,
) -> Result<(Snapshot, SnapshotUnits)> {
    let (file, format, _) = open_types(path, Types::One(particle_type))?;
    let units = format.units(fallback);
    let snap = Snapshot::from_gadget(file, &units, particle_type)
        .with_context(|| format!("{}: reading particle type {particle_type}", path.display()))?;
    Ok((snap, units))
}

/// As [`load_snapshot`], from part files given in part order (as the service stores them, under
/// content addresses rather than `base.N` names); one path is a single-file snapshot.
///
/// # Errors
/// When there are no paths, a file cannot be read or decoded (named), the parts do not fit
/// together, or the type is absent.
pub fn load_part_files(
    paths: &[PathBuf],
    fallback: &SnapshotUnits,
    particle_type: usize,
) -> Result<(Snapshot, SnapshotUnits)> {
    let (file, format) = read_parts(paths, Types::One(particle_type))?;
    let units = format.units(fallback);
    let snap = Snapshot::from_gadget(file, &units, particle_type)
        .with_context(|| format!("reading particle type {particle_type}"))?;
    Ok((snap, units))
}

/// What [`load_part_files`] would give of the snapshot in `paths`, from the headers alone (no
/// particle is read): its header values in internal units, the number of particles of the type
/// over every part, and the units it would be read with.
///
/// # Errors
/// When there are no paths, or a header cannot be read (the file named).
pub fn read_part_headers(
    paths: &[PathBuf],
    fallback: &SnapshotUnits,
    particle_type: usize,
) -> Result<(SnapshotMeta, SnapshotUnits)> {
    let Some(first) = paths.first() else {
        bail!("a snapshot needs at least one part file");
    };
    let (headers, units): (Vec<Header>, SnapshotUnits) = if is_hdf5(first)? {
        let infos = paths
            .iter()
            .map(|p| Ok(hdf5::Hdf5Snapshot::open(p, particle_type)?.info().clone()))
            .collect::<Result<Vec<Hdf5Info>>>()?;
        let units = infos[0].units.resolve(fallback);
        (infos.into_iter().map(|i| i.header).collect(), units)
    } else {
        let headers = paths
            .iter()
            .map(|p| {
                Ok(gadget::read_header(&mut open_reader(p)?)
                    .with_context(|| format!("reading {}", p.display()))?
                    .0)
            })
            .collect::<Result<Vec<Header>>>()?;
        (headers, *fallback)
    };
    let h = &headers[0];
    let t = particle_type.min(5);
    let n: u64 = headers.iter().map(|h| u64::from(h.npart[t])).sum();
    Ok((
        SnapshotMeta {
            redshift: h.redshift,
            scale_factor: h.time,
            box_mpc_h: h.box_size * units.length_mpc_h,
            omega_m: h.omega0,
            omega_lambda: h.omega_lambda,
            h: h.hubble_param,
            particle_type,
            n_particles: usize::try_from(n)?,
        },
        units,
    ))
}

/// [`read_part_headers`] of the snapshot at `path`, as [`load_snapshot`] finds its parts.
///
/// # Errors
/// As [`read_part_headers`], or nothing found at `path`.
pub fn read_headers(
    path: &Path,
    fallback: &SnapshotUnits,
    particle_type: usize,
) -> Result<(SnapshotMeta, SnapshotUnits)> {
    read_part_headers(&locate(path)?, fallback, particle_type)
}

/// Reads a snapshot from its part files given in part order (as the service stores them); one
/// path is a single-file snapshot. Every particle type.
///
/// # Errors
/// When there are no paths, a file cannot be read or decoded (named), or the parts do not fit
/// together.
pub fn open_part_files(paths: &[PathBuf]) -> Result<GadgetFile> {
    Ok(read_parts(paths, Types::All)?.0)
}

fn read_parts(paths: &[PathBuf], types: Types) -> Result<(GadgetFile, SnapshotFormat)> {
    let Some(first) = paths.first() else {
        bail!("a snapshot needs at least one part file");
    };
    if is_hdf5(first)? {
        for p in &paths[1..] {
            if !is_hdf5(p)? {
                bail!(
                    "{} is not HDF5, but part 0 ({}) is",
                    p.display(),
                    first.display()
                );
            }
        }
        let (file, info) = hdf5::read_parts(paths, types)?;
        return Ok((file, SnapshotFormat::Hdf5(Box::new(info))));
    }
    let mut parts = Vec::with_capacity(paths.len());
    let mut layout0 = None;
    for p in paths {
        if is_hdf5(p)? {
            bail!(
                "{} is HDF5, but part 0 ({}) is Gadget binary",
                p.display(),
                first.display()
            );
        }
        let (file, layout) = read_one(p)?;
        match layout0 {
            None => layout0 = Some(layout),
            Some(l) if l != layout => bail!(
                "{} is laid out as {layout:?}, but part 0 as {l:?}",
                p.display()
            ),
            Some(_) => {}
        }
        parts.push(file);
    }
    let layout = layout0.unwrap_or(Layout {
        format: ttt_core::snapshot::Format::One,
        endian: ttt_core::snapshot::Endian::Little,
        float_bytes: 4,
        id_bytes: 4,
    });
    let file = if parts.len() == 1 {
        parts.remove(0)
    } else {
        gadget::combine(parts).context("combining the snapshot's parts")?
    };
    Ok((file, SnapshotFormat::Gadget(layout)))
}

/// How many files the snapshot `path` belongs to says it has (its header's file count).
fn num_files(path: &Path) -> Result<usize> {
    let n = if is_hdf5(path)? {
        hdf5::Hdf5Snapshot::open(path, 1)?.info().header.num_files
    } else {
        gadget::read_header(&mut open_reader(path)?)
            .with_context(|| format!("reading {}", path.display()))?
            .0
            .num_files
    };
    Ok(usize::try_from(n.max(1)).unwrap_or(1))
}

/// The part files of the snapshot at `path`, in order, checked to exist (reading headers only).
fn locate(path: &Path) -> Result<Vec<PathBuf>> {
    locate_parts(path, "snapshot", num_files)
}

/// The part files of the `what` (`snapshot`, `catalogue`) at `path` — a file, one part of a
/// multi-file set, or the set's base — in order, checked to exist; `num_files` reads the file
/// count a part's header states.
pub(crate) fn locate_parts(
    path: &Path,
    what: &str,
    num_files: impl Fn(&Path) -> Result<usize>,
) -> Result<Vec<PathBuf>> {
    if path.is_file() {
        let n = num_files(path)?;
        if n <= 1 {
            return Ok(vec![path.to_path_buf()]);
        }
        let Some(names) = part_names(path) else {
            bail!(
                "{} says it is one of {n} files, but its name does not end in .<part>",
                path.display()
            );
        };
        return names.all(n, what);
    }
    let Some(names) = PartNames::for_base(path) else {
        bail!(
            "no {what} at {} (neither a file nor a multi-file base with {} or {})",
            path.display(),
            PartNames::new(path, "").path(0).display(),
            PartNames::new(path, ".hdf5").path(0).display()
        );
    };
    let n = num_files(&names.path(0))?;
    names.all(n, what)
}

fn open_types(path: &Path, types: Types) -> Result<(GadgetFile, SnapshotFormat, usize)> {
    let parts = locate(path)?;
    let n = parts.len();
    // Every part's own errors name its file; a set is named as well.
    let read = read_parts(&parts, types);
    let (file, format) = if n > 1 {
        read.with_context(|| format!("reading the {n} parts of {}", path.display()))?
    } else {
        read?
    };
    Ok((file, format, n))
}

/// The files that make up the snapshot at `path`, in part order (as [`open_snapshot`] reads
/// them): the file itself, or every part `base.0`, `base.1`, … of a multi-file set.
pub fn snapshot_parts(path: &Path) -> Vec<PathBuf> {
    let names = match (path.is_file(), part_names(path)) {
        (true, Some(names)) if names.path(1).is_file() => names,
        (true, _) => return vec![path.to_path_buf()],
        (false, _) => match PartNames::for_base(path) {
            Some(names) => names,
            None => return Vec::new(),
        },
    };
    (0..)
        .map(|i| names.path(i))
        .take_while(|p| p.is_file())
        .collect()
}

/// SHA-256 (hex) of the bytes of `files`, concatenated in order.
///
/// # Errors
/// A file that cannot be read, named.
pub fn sha256_of(files: &[PathBuf]) -> Result<String> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; BUF_BYTES];
    for path in files {
        let mut f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
        loop {
            let k = f
                .read(&mut buf)
                .with_context(|| format!("reading {}", path.display()))?;
            if k == 0 {
                break;
            }
            hasher.update(&buf[..k]);
        }
    }
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// How the parts of a multi-file set are named: `base.i` then `suffix` (`""` for Gadget
/// binary's `snap_005.3`, `".hdf5"` for `snap_005.3.hdf5`); snapshots and halo catalogues
/// alike.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PartNames {
    base: PathBuf,
    suffix: OsString,
}

impl PartNames {
    pub(crate) fn new(base: &Path, suffix: &str) -> Self {
        Self {
            base: base.to_path_buf(),
            suffix: suffix.into(),
        }
    }

    /// The naming whose part 0 exists beside a base path that is not a file itself (`.bin`:
    /// Rockstar's `halos_005.0.bin`).
    pub(crate) fn for_base(base: &Path) -> Option<Self> {
        ["", ".hdf5", ".h5", ".bin"]
            .into_iter()
            .map(|s| Self::new(base, s))
            .find(|n| n.path(0).is_file())
    }

    /// The set's base path (`snap_005` of `snap_005.3.hdf5`).
    pub(crate) fn base(&self) -> &Path {
        &self.base
    }

    pub(crate) fn path(&self, i: usize) -> PathBuf {
        let mut s = OsString::from(self.base.as_os_str());
        s.push(format!(".{i}"));
        s.push(&self.suffix);
        PathBuf::from(s)
    }

    /// Parts 0..n of a `what` (`snapshot`, `catalogue`), each checked to exist.
    pub(crate) fn all(&self, n: usize, what: &str) -> Result<Vec<PathBuf>> {
        (0..n)
            .map(|i| {
                let p = self.path(i);
                if p.is_file() {
                    Ok(p)
                } else {
                    bail!(
                        "part {i} of the {n}-file {what} {} is missing: no file {}",
                        self.base.display(),
                        p.display()
                    )
                }
            })
            .collect()
    }
}

/// The naming of a path `base.<digits>` or `base.<digits>.<ext>` (ext not all digits).
fn part_names(path: &Path) -> Option<PartNames> {
    split_part(path).map(|(names, _)| names)
}

/// The naming of a part `base.<digits>` or `base.<digits>.<ext>` and its index (as the
/// multi-file readers find parts); `None` for any other name, or an index beyond `u64`.
pub(crate) fn part_of(path: &Path) -> Option<(PartNames, u64)> {
    let (names, digits) = split_part(path)?;
    Some((names, digits.parse().ok()?))
}

/// A part's naming and the digits of its index.
fn split_part(path: &Path) -> Option<(PartNames, String)> {
    let digits = |p: &Path| {
        p.extension()
            .and_then(|e| e.to_str())
            .filter(|e| !e.is_empty() && e.bytes().all(|b| b.is_ascii_digit()))
            .map(str::to_string)
    };
    if let Some(k) = digits(path) {
        return Some((PartNames::new(&path.with_extension(""), ""), k));
    }
    let ext = path.extension()?.to_str()?;
    let stem = path.with_extension("");
    let k = digits(&stem)?;
    Some((
        PartNames::new(&stem.with_extension(""), &format!(".{ext}")),
        k,
    ))
}

fn open_reader(path: &Path) -> Result<BufReader<File>> {
    let f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    Ok(BufReader::with_capacity(BUF_BYTES, f))
}

fn read_one(path: &Path) -> Result<(GadgetFile, Layout)> {
    let mut r = open_reader(path)?;
    gadget::read_file(&mut r).with_context(|| format!("reading {}", path.display()))
}

/// The `manifest.json` of a demo universe beside `path`, if there is one that lists this file
/// (so a stray manifest never applies to someone else's snapshot).
///
/// # Errors
/// A manifest that lists the file but cannot be read or parsed.
pub fn sidecar_manifest(path: &Path) -> anyhow::Result<Option<ttt_core::synth::Manifest>> {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return Ok(None);
    };
    let manifest_path = path.with_file_name("manifest.json");
    let Ok(text) = std::fs::read_to_string(&manifest_path) else {
        return Ok(None);
    };
    let manifest: ttt_core::synth::Manifest = serde_json::from_str(&text)
        .with_context(|| format!("cannot parse {}", manifest_path.display()))?;
    Ok(manifest
        .outputs
        .iter()
        .any(|o| o.file == name)
        .then_some(manifest))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ttt_core::snapshot::{Endian, Format};

    use crate::test_fixture::FIXTURE;

    fn write_parts(dir: &Path, name: &str, file: &GadgetFile, k: usize) -> PathBuf {
        let layout = Layout {
            format: Format::Two,
            endian: Endian::Big,
            float_bytes: 4,
            id_bytes: 4,
        };
        let base = dir.join(name);
        for (i, part) in gadget::split(file, k).iter().enumerate() {
            let path = PartNames::new(&base, "").path(i);
            let mut out = std::io::BufWriter::new(File::create(path).unwrap());
            gadget::write_file(&mut out, part, layout).unwrap();
        }
        base
    }

    #[test]
    fn single_file() {
        let (f, layout, n) =
            open_snapshot(Path::new(&format!("{FIXTURE}format1/snapshot_001"))).expect("fixture");
        assert_eq!(n, 1);
        assert!(matches!(layout, SnapshotFormat::Gadget(l) if l.format == Format::One));
        assert_eq!(f.ids.len(), 32 * 32 * 32);
    }

    #[test]
    fn multi_file_by_base_and_by_part() {
        let (f, _, _) =
            open_snapshot(Path::new(&format!("{FIXTURE}format2/snapshot_005"))).expect("fixture");
        let dir = tempfile::tempdir().unwrap();
        let base = write_parts(dir.path(), "snap_005", &f, 3);
        let (g, layout, n) = open_snapshot(&base).expect("multi-file");
        assert_eq!(n, 3);
        assert!(matches!(layout, SnapshotFormat::Gadget(l) if l.endian == Endian::Big));
        assert_eq!(g, f);
        let (h, _, n) = open_snapshot(&PartNames::new(&base, "").path(2)).expect("by part");
        assert_eq!((n, h), (3, f));
    }

    #[test]
    fn missing_part_and_missing_file_name_the_path() {
        let (f, _, _) =
            open_snapshot(Path::new(&format!("{FIXTURE}format1/snapshot_000"))).expect("fixture");
        let dir = tempfile::tempdir().unwrap();
        let base = write_parts(dir.path(), "snap", &f, 3);
        std::fs::remove_file(PartNames::new(&base, "").path(1)).unwrap();
        let msg = format!("{:#}", open_snapshot(&base).unwrap_err());
        assert!(msg.contains("snap.1") && msg.contains("missing"), "{msg}");

        let nowhere = dir.path().join("nothing_here");
        let msg = format!("{:#}", open_snapshot(&nowhere).unwrap_err());
        assert!(msg.contains("nothing_here"), "{msg}");

        let text = dir.path().join("notes.txt");
        std::fs::write(&text, "not a snapshot\n").unwrap();
        let msg = format!("{:#}", open_snapshot(&text).unwrap_err());
        assert!(
            msg.contains("notes.txt") && msg.contains("not a Gadget"),
            "{msg}"
        );
    }
}
