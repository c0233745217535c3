//! Validation of uploaded files: what [`Store`](super::store::Store) lets into `objects/`.
//!
//! An upload is staged first ([`Store::stage`](super::store::Store::stage)), then checked here,
//! and only a file that passes is committed. [`validate_upload`] reads one file completely as
//! whatever [`sniff`] says it is — a snapshot (Gadget binary or HDF5) or a halo catalogue — and
//! [`validate_upload_parts`], once every part of a multi-file set is in, checks the parts
//! against each other. Everything here is blocking: call it inside `spawn_blocking`.
//!
//! Messages are the readers' own, with the stored files' paths (content addresses the client
//! never sees) replaced by `part k` where a reader names them.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{Endian, Format, Header, Layout, SnapshotError};

use super::store::StoreError;
use crate::filekind::{FileKind, sniff};
use crate::hdf5::{Hdf5Error, Hdf5Layout, Hdf5Snapshot};

/// Read buffer (bytes) when validating: the header scan reads only markers, labels and the
/// header, seeking over the particle data, and the value check reads windows larger than the
/// buffer, which bypass it; so a small buffer is enough.
const READ_BUF_BYTES: usize = 1 << 16;

/// What a validated snapshot file (or complete set of parts) holds, for the API's response.
/// Field names follow `ttt inspect`; values are in the file's own units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SnapshotSummary {
    /// Gadget binary format 1 (plain records) or 2 (labelled blocks), or `"hdf5"`.
    pub format: SummaryFormat,
    /// For HDF5, the code whose layout the file follows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub layout: Option<Hdf5Layout>,
    /// Byte order, `"little"` or `"big"`.
    pub endianness: Endian,
    /// Bytes per particle ID: 4 or 8.
    pub id_bytes: u8,
    /// Bytes per float of POS, VEL and MASS: 4 or 8.
    pub float_bytes: u8,
    /// Files the snapshot is split into (the header's `num_files`, at least 1).
    pub num_files: u32,
    /// Particles of each type in this file (for a set of parts: in all of them).
    pub npart: [u64; 6],
    /// Particles of each type in the whole snapshot, as the header claims.
    pub npart_total: [u64; 6],
    /// Redshift z from the header.
    pub redshift: f64,
    /// Scale factor a from the header.
    pub scale_factor: f64,
    /// Box side (file length units; kpc/h for Gadget's defaults).
    pub box_file_units: f64,
    /// Ω_m.
    pub omega_m: f64,
    /// Ω_Λ.
    pub omega_lambda: f64,
    /// Hubble parameter h.
    pub h: f64,
    /// Mass of each type (file mass units); 0 where the masses are in the MASS block.
    pub mass_table: [f64; 6],
    /// Size of the file (for a set of parts: of all of them), bytes.
    pub bytes: u64,
}

/// What an uploaded file (or complete set of parts) holds: particles or a halo catalogue.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum PartSummary {
    /// A GADGET-4 FoF/SUBFIND catalogue (its `kind` says so).
    Catalogue(CatalogueSummary),
    /// A snapshot.
    Snapshot(SnapshotSummary),
}

impl PartSummary {
    /// `"snapshot"` or `"catalogue"`, as the `kind` column stores it.
    pub fn kind(&self) -> &'static str {
        match self {
            PartSummary::Catalogue(_) => "catalogue",
            PartSummary::Snapshot(_) => "snapshot",
        }
    }

    /// Files the snapshot or catalogue is split into, as its header says.
    pub fn num_files(&self) -> u32 {
        match self {
            PartSummary::Catalogue(c) => c.num_files,
            PartSummary::Snapshot(s) => s.num_files,
        }
    }

    /// Files the set is split into when one file's header says (what an upload's `parts` and
    /// a registration's files found must be); `None` for Rockstar's chunks, whose headers do
    /// not say (the set's check then requires chunks 0 … n-1 of the files given).
    pub fn stated_num_files(&self) -> Option<u32> {
        match self {
            PartSummary::Catalogue(c)
                if c.format == SummaryFormat::Rockstar(RockstarTag::Rockstar) =>
            {
                None
            }
            _ => Some(self.num_files()),
        }
    }
}

/// What a validated GADGET-4 `fof_subhalo_tab` file (or set of parts) holds, in its own units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueSummary {
    /// Always `"catalogue"`.
    pub kind: CatalogueTag,
    /// Gadget binary format 1 or 2, or `"hdf5"`.
    pub format: SummaryFormat,
    /// Files the catalogue is split into.
    pub num_files: u32,
    /// FoF groups in this file (for a set of parts: in all of them).
    pub n_groups: u64,
    /// SUBFIND subhaloes, likewise.
    pub n_subhaloes: u64,
    /// Particle IDs in groups, likewise.
    pub n_ids: u64,
    /// Redshift z of the output; `null` when the files do not state it (AHF's).
    pub redshift: Option<f64>,
    /// Scale factor a of the output, likewise.
    pub scale_factor: Option<f64>,
    /// Box side (file length units); `null` when the files do not state it (AHF's).
    pub box_file_units: Option<f64>,
    /// Size of the file (for a set of parts: of all of them), bytes.
    pub bytes: u64,
}

/// The one value `"catalogue"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CatalogueTag {
    /// A halo catalogue.
    Catalogue,
}

impl CatalogueSummary {
    fn from_info(info: &crate::catalogues::CatalogueInfo) -> Result<Self, StoreError> {
        let format = match info.format.as_str() {
            "1" => SummaryFormat::Gadget(1),
            "2" => SummaryFormat::Gadget(2),
            "hdf5" => SummaryFormat::Hdf5(Hdf5Tag::Hdf5),
            "rockstar" => SummaryFormat::Rockstar(RockstarTag::Rockstar),
            "ahf" => SummaryFormat::Rockstar(RockstarTag::Ahf),
            "velociraptor" => SummaryFormat::Rockstar(RockstarTag::Velociraptor),
            "hbt" => SummaryFormat::Rockstar(RockstarTag::Hbt),
            other => {
                return Err(StoreError::Invalid(format!(
                    "unknown catalogue format {other:?}"
                )));
            }
        };
        Ok(Self {
            kind: CatalogueTag::Catalogue,
            format,
            num_files: info.num_files,
            n_groups: info.n_groups,
            n_subhaloes: info.n_subhaloes,
            n_ids: info.n_ids,
            redshift: info.redshift,
            scale_factor: info.scale_factor,
            box_file_units: info.box_file_units,
            bytes: info.bytes,
        })
    }
}

/// Validates one uploaded file, a snapshot or a halo catalogue (as [`sniff`] tells them
/// apart): [`validate_part`] or the catalogue reader's checks. Blocking.
///
/// # Errors
/// As [`validate_part`]; for a catalogue, [`StoreError::Invalid`] with the reader's message.
pub fn validate_upload(path: &Path) -> Result<PartSummary, StoreError> {
    let kind = kind_of(path)?;
    if kind.is_catalogue() {
        let info = crate::catalogues::validate_catalogue_part(path)
            .map_err(|e| catalogue_error(e, &[path]))?;
        return Ok(PartSummary::Catalogue(CatalogueSummary::from_info(&info)?));
    }
    validate_snapshot_part(path, Some(kind)).map(PartSummary::Snapshot)
}

/// Validates the parts 0..n of a snapshot or catalogue of `kind` (`"snapshot"` or
/// `"catalogue"`) as one: [`validate_parts`], or the catalogue reader's combination. Blocking.
///
/// # Errors
/// As [`validate_parts`]; a part of the other kind is refused.
pub fn validate_upload_parts(paths: &[PathBuf], kind: &str) -> Result<PartSummary, StoreError> {
    if kind == "catalogue" {
        for (i, p) in paths.iter().enumerate() {
            if !kind_of(p)?.is_catalogue() {
                return Err(StoreError::Invalid(format!(
                    "part {i} is not a halo catalogue"
                )));
            }
        }
        let (_, info) = crate::catalogues::load_catalogue_files(paths).map_err(|e| {
            let names: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
            catalogue_error(e, &names)
        })?;
        return Ok(PartSummary::Catalogue(CatalogueSummary::from_info(&info)?));
    }
    validate_parts(paths).map(PartSummary::Snapshot)
}

/// What [`sniff`] says the file is; a file it cannot read is a disk error, its whole chain.
fn kind_of(path: &Path) -> Result<FileKind, StoreError> {
    sniff(path).map_err(|e| StoreError::Io(std::io::Error::other(format!("{e:#}"))))
}

/// The catalogue reader's error: its whole chain, with the stored files' paths (content
/// addresses the client never sees) replaced by `part k`.
fn catalogue_error(e: anyhow::Error, paths: &[&Path]) -> StoreError {
    let mut text = format!("{e:#}");
    for (k, p) in paths.iter().enumerate() {
        text = text.replace(&p.display().to_string(), &format!("part {k}"));
    }
    match e.downcast_ref::<std::io::Error>() {
        Some(io) if io.kind() != std::io::ErrorKind::InvalidData => {
            StoreError::Io(std::io::Error::new(io.kind(), text))
        }
        _ => StoreError::Invalid(text),
    }
}

/// A snapshot file's format as the API reports it: `1`, `2` or `"hdf5"` (as `ttt inspect`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum SummaryFormat {
    /// Gadget binary format 1 or 2.
    Gadget(u8),
    /// HDF5.
    Hdf5(Hdf5Tag),
    /// A halo finder's files that list members by particle ID.
    Rockstar(RockstarTag),
}

/// The finders whose catalogues list members by particle ID, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RockstarTag {
    /// Rockstar's binary `halos_<snap>.<chunk>.bin`.
    Rockstar,
    /// AHF's `.AHF_halos` and `.AHF_particles`.
    Ahf,
    /// VELOCIraptor's `.catalog_groups`, `.catalog_particles`, `.catalog_particles.unbound`
    /// and `.properties` (HDF5).
    Velociraptor,
    /// HBT+ / HBT-HERONS `SubSnap_<snap>.hdf5` (or `.<k>.hdf5` of a set).
    Hbt,
}

/// The one value `"hdf5"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hdf5Tag {
    /// HDF5.
    Hdf5,
}

/// How one part is laid out; the parts of a snapshot must agree.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PartLayout {
    Gadget(Layout),
    Hdf5 {
        layout: Hdf5Layout,
        float_bytes: u8,
        id_bytes: u8,
        endian: Endian,
    },
}

/// Reads a staged or stored file completely as Gadget binary or HDF5 — blocking; call it inside
/// `spawn_blocking`.
///
/// For Gadget binary this is what [`gadget::read_file`] checks, by the same code
/// ([`gadget::check_file`]) but keeping no particle (memory stays at one window of values): the
/// format and byte order from the first marker, the header and its values, every block's
/// leading and trailing record markers (in format 2 every block label too) checked against each
/// other, against the header's counts and against the file's length, then every position,
/// velocity and per-particle mass (finite, within the box, > 0). Once that passes, `read_file`
/// cannot fail except on a disk error, so a job never meets a file its upload let through.
///
/// An HDF5 file's compressed chunks can be corrupt in ways its metadata does not show, so it is
/// read whole, in row windows (memory stays at one window): the superblock's length against the
/// file's, every dataset's shape against the header's counts, and every value as the binary
/// reader checks it.
///
/// # Errors
/// [`StoreError::Invalid`] for a file the readers would refuse (the message is theirs: block,
/// byte offset or dataset, and what is wrong), [`StoreError::Io`] when it cannot be read.
pub fn validate_part(path: &Path) -> Result<SnapshotSummary, StoreError> {
    validate_snapshot_part(path, None)
}

/// [`validate_part`], of a file whose kind was sniffed already (or `None`: sniffed here).
fn validate_snapshot_part(
    path: &Path,
    kind: Option<FileKind>,
) -> Result<SnapshotSummary, StoreError> {
    let (header, layout, bytes) = scan_part(path, kind, true)?;
    Ok(summarise(
        &header,
        layout,
        header.npart.map(u64::from),
        bytes,
    ))
}

/// Checks that parts 0..n (paths in order) form one multi-file snapshot — each valid as in
/// [`validate_part`], all with `num_files = n` and one layout, agreeing on time, redshift, box,
/// cosmology, mass table and totals, no file given twice, and the per-file counts adding up to
/// the totals (the checks [`gadget::combine`] makes, here on headers only) — and returns the
/// combined summary. A single path whose header says it is the only file is a single-file
/// snapshot, as `ttt inspect` reads it. Blocking.
///
/// # Errors
/// [`StoreError::Invalid`] naming the first part and field that disagree, [`StoreError::Io`]
/// when a part cannot be read.
pub fn validate_parts(paths: &[PathBuf]) -> Result<SnapshotSummary, StoreError> {
    let n = paths.len();
    if n == 0 {
        return Err(StoreError::Invalid("no parts given".to_string()));
    }
    let parts = paths
        .iter()
        .enumerate()
        // Each part was read whole when it was uploaded; the headers are what is new here.
        .map(|(i, p)| scan_part(p, None, false).map_err(|e| in_part(i, e)))
        .collect::<Result<Vec<_>, _>>()?;
    let bad = |detail: String| Err(StoreError::Invalid(detail));
    let (h0, layout0, _) = &parts[0];
    if n == 1 && h0.num_files <= 1 {
        return validate_part(&paths[0]);
    }
    // One layout and no file twice first: a part given twice can also make the counts
    // disagree, and "the same file" is the message that says what happened.
    for (i, (_, layout, _)) in parts.iter().enumerate() {
        if let Some(j) = (0..i).find(|&j| paths[j] == paths[i]) {
            return bad(format!("parts {j} and {i} are the same file"));
        }
        if layout != layout0 {
            return bad(format!(
                "part {i} is laid out as {layout:?}, part 0 as {layout0:?}"
            ));
        }
    }
    let headers: Vec<&Header> = parts.iter().map(|(h, _, _)| h).collect();
    let npart =
        gadget::check_part_headers(&headers).map_err(|e| StoreError::Invalid(e.to_string()))?;
    let bytes = parts.iter().map(|(_, _, b)| b).sum();
    Ok(summarise(h0, *layout0, npart, bytes))
}

/// Header, layout and size (bytes) of one file of `kind` (sniffed here when `None`), every
/// record checked; its particle values too when `read_data`.
fn scan_part(
    path: &Path,
    kind: Option<FileKind>,
    read_data: bool,
) -> Result<(Header, PartLayout, u64), StoreError> {
    let file = File::open(path)?;
    let bytes = file.metadata()?.len();
    let kind = match kind {
        Some(kind) => kind,
        None => sniff(path).map_err(unreadable)?,
    };
    if kind.is_hdf5() {
        let hdf5_error = |e: Hdf5Error| match e {
            Hdf5Error::Io { source, .. } => StoreError::Io(source),
            Hdf5Error::Invalid { detail, .. } => StoreError::Invalid(format!("HDF5: {detail}")),
        };
        let snap = Hdf5Snapshot::open(path, 1).map_err(hdf5_error)?;
        if read_data {
            snap.check_all().map_err(hdf5_error)?;
        }
        let info = snap.info();
        let layout = PartLayout::Hdf5 {
            layout: info.layout,
            float_bytes: info.float_bytes,
            id_bytes: info.id_bytes,
            endian: info.endian,
        };
        return Ok((info.header.clone(), layout, bytes));
    }
    let mut r = BufReader::with_capacity(READ_BUF_BYTES, file);
    let read = if read_data {
        gadget::check_file(&mut r)
    } else {
        gadget::read_header(&mut r)
    };
    let (header, layout) = read.map_err(|e| match e {
        SnapshotError::Io { offset, source } => StoreError::Io(std::io::Error::new(
            source.kind(),
            format!("reading byte {offset} of {}: {source}", path.display()),
        )),
        other => StoreError::Invalid(other.to_string()),
    })?;
    Ok((header, PartLayout::Gadget(layout), bytes))
}

/// A file [`sniff`] could not read, as the disk error underneath (without the path, which is
/// a content address).
fn unreadable(e: anyhow::Error) -> StoreError {
    let cause = e.root_cause();
    let kind = cause
        .downcast_ref::<std::io::Error>()
        .map_or(std::io::ErrorKind::Other, std::io::Error::kind);
    StoreError::Io(std::io::Error::new(kind, cause.to_string()))
}

/// Prefixes an error with the part it concerns.
fn in_part(i: usize, e: StoreError) -> StoreError {
    match e {
        StoreError::Invalid(m) => StoreError::Invalid(format!("part {i}: {m}")),
        StoreError::Io(e) => {
            StoreError::Io(std::io::Error::new(e.kind(), format!("part {i}: {e}")))
        }
        other => other,
    }
}

fn summarise(h: &Header, layout: PartLayout, npart: [u64; 6], bytes: u64) -> SnapshotSummary {
    let (format, hdf5_layout, endianness, id_bytes, float_bytes) = match layout {
        PartLayout::Gadget(l) => (
            SummaryFormat::Gadget(match l.format {
                Format::One => 1,
                Format::Two => 2,
            }),
            None,
            l.endian,
            l.id_bytes,
            l.float_bytes,
        ),
        PartLayout::Hdf5 {
            layout,
            float_bytes,
            id_bytes,
            endian,
        } => (
            SummaryFormat::Hdf5(Hdf5Tag::Hdf5),
            Some(layout),
            endian,
            id_bytes,
            float_bytes,
        ),
    };
    SnapshotSummary {
        format,
        layout: hdf5_layout,
        endianness,
        id_bytes,
        float_bytes,
        num_files: h.num_files.max(1) as u32,
        npart,
        npart_total: h.npart_total,
        redshift: h.redshift,
        scale_factor: h.time,
        box_file_units: h.box_size,
        omega_m: h.omega0,
        omega_lambda: h.omega_lambda,
        h: h.hubble_param,
        mass_table: h.mass,
        bytes,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;
    use std::io::{BufWriter, Write};
    use ttt_core::snapshot::GadgetFile;

    use crate::test_fixture::{FIXTURE, fixture};

    fn invalid_message(r: Result<SnapshotSummary, StoreError>) -> String {
        match r {
            Err(StoreError::Invalid(m)) => m,
            other => panic!("expected Invalid, got {other:?}"),
        }
    }

    fn write_parts(dir: &Path, name: &str, file: &GadgetFile, k: usize) -> Vec<PathBuf> {
        let layout = Layout {
            format: Format::Two,
            endian: Endian::Big,
            float_bytes: 4,
            id_bytes: 4,
        };
        write_files(dir, name, &gadget::split(file, k), layout)
    }

    /// Each of `parts` as `dir/{name}.{i}` in `layout`.
    fn write_files(dir: &Path, name: &str, parts: &[GadgetFile], layout: Layout) -> Vec<PathBuf> {
        parts
            .iter()
            .enumerate()
            .map(|(i, part)| {
                let p = dir.join(format!("{name}.{i}"));
                let mut out = BufWriter::new(File::create(&p).unwrap());
                gadget::write_file(&mut out, part, layout).unwrap();
                out.flush().unwrap();
                p
            })
            .collect()
    }

    fn read_fixture(name: &str) -> GadgetFile {
        let mut r = BufReader::new(File::open(format!("{FIXTURE}{name}")).unwrap());
        gadget::read_file(&mut r).unwrap().0
    }

    #[test]
    fn multi_file_parts_validate_together_or_not_at_all() {
        let dir = tempfile::tempdir().unwrap();
        let z0 = read_fixture("format2/snapshot_005");
        let z50 = read_fixture("format1/snapshot_000");
        let parts = write_parts(dir.path(), "snap_005", &z0, 3);

        for p in &parts {
            let s = validate_part(p).unwrap();
            assert_eq!((s.num_files, s.npart_total[1]), (3, 32768));
            assert!(s.npart[1] < 32768);
        }
        let s = validate_parts(&parts).unwrap();
        assert_eq!(s.num_files, 3);
        assert_eq!(s.npart, [0, 32768, 0, 0, 0, 0]);
        assert_eq!(
            (s.format, s.endianness),
            (SummaryFormat::Gadget(2), Endian::Big)
        );
        assert_eq!(s.redshift, 0.0);
        let total: u64 = parts.iter().map(|p| fs::metadata(p).unwrap().len()).sum();
        assert_eq!(s.bytes, total);

        let missing = invalid_message(validate_parts(&parts[..2]));
        assert!(missing.contains("num_files = 3"), "{missing}");
        let mut extra = parts.clone();
        extra.push(dir.path().join("snap_005.3"));
        fs::copy(&parts[2], &extra[3]).unwrap();
        let msg = invalid_message(validate_parts(&extra));
        assert!(msg.contains("4 parts"), "{msg}");
        let twice = vec![parts[0].clone(), parts[0].clone(), parts[2].clone()];
        let msg = invalid_message(validate_parts(&twice));
        assert!(msg.contains("same file"), "{msg}");

        let other = write_parts(dir.path(), "snap_000", &z50, 3);
        let mixed = vec![parts[0].clone(), other[1].clone(), parts[2].clone()];
        let msg = invalid_message(validate_parts(&mixed));
        assert!(msg.contains("part 1") && msg.contains("time"), "{msg}");

        // A part of the same snapshot split another way.
        let five = write_parts(dir.path(), "snap_005_in5", &z0, 5);
        let mut bad_counts = parts.clone();
        bad_counts[1] = five[1].clone();
        let msg = invalid_message(validate_parts(&bad_counts));
        assert!(msg.contains("num_files"), "{msg}");

        // One part of a multi-file snapshot is not a snapshot on its own.
        let msg = invalid_message(validate_parts(&parts[..1]));
        assert!(msg.contains("num_files = 3"), "{msg}");
        assert!(matches!(validate_parts(&[]), Err(StoreError::Invalid(_))));
        // A single file passes as itself.
        let single = PathBuf::from(format!("{FIXTURE}format1/snapshot_000"));
        assert_eq!(
            validate_parts(std::slice::from_ref(&single))
                .unwrap()
                .num_files,
            1
        );
    }

    #[test]
    fn parts_whose_counts_do_not_add_up_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let z0 = read_fixture("format2/snapshot_005");
        let mut parts = gadget::split(&z0, 2);
        // Part 1 loses its last 10 particles, but its header keeps the totals.
        let p1 = &mut parts[1];
        let n = p1.ids.len() - 10;
        p1.header.npart[1] -= 10;
        p1.pos.truncate(n);
        p1.vel.truncate(n);
        p1.ids.truncate(n);
        let layout = Layout {
            format: Format::One,
            endian: Endian::Little,
            float_bytes: 4,
            id_bytes: 4,
        };
        let paths = write_files(dir.path(), "s", &parts, layout);
        let msg = invalid_message(validate_parts(&paths));
        assert!(
            msg.contains("32758") && msg.contains("npart_total"),
            "{msg}"
        );
    }

    /// The fixture's z = 50 particles as a `k`-file GADGET-4-style HDF5 snapshot.
    fn write_hdf5_parts(dir: &Path, k: usize) -> Vec<PathBuf> {
        use hdf5_pure::{AttrValue, FileBuilder};
        let f = read_fixture("format1/snapshot_000");
        let h = &f.header;
        let n = f.ids.len();
        (0..k)
            .map(|part| {
                let (lo, hi) = (n * part / k, n * (part + 1) / k);
                let m = (hi - lo) as u64;
                let floats = |v: &[[f64; 3]]| -> Vec<f32> {
                    v[lo..hi].iter().flatten().map(|&x| x as f32).collect()
                };
                let ids: Vec<u32> = f.ids[lo..hi].iter().map(|&i| i as u32).collect();
                let mut b = FileBuilder::new();
                let mut hg = b.create_group("Header");
                hg.set_attr("BoxSize", AttrValue::F64(h.box_size));
                hg.set_attr("MassTable", AttrValue::F64Array(h.mass.to_vec()));
                hg.set_attr("NumFilesPerSnapshot", AttrValue::I32(k as i32));
                hg.set_attr(
                    "NumPart_ThisFile",
                    AttrValue::U32Array(vec![0, m as u32, 0, 0, 0, 0]),
                );
                hg.set_attr(
                    "NumPart_Total",
                    AttrValue::U64Array(vec![0, n as u64, 0, 0, 0, 0]),
                );
                hg.set_attr("Redshift", AttrValue::F64(h.redshift));
                hg.set_attr("Time", AttrValue::F64(h.time));
                b.add_group(hg.finish());
                let mut pg = b.create_group("Parameters");
                pg.set_attr("Omega0", AttrValue::F64(h.omega0));
                pg.set_attr("OmegaLambda", AttrValue::F64(h.omega_lambda));
                pg.set_attr("HubbleParam", AttrValue::F64(h.hubble_param));
                b.add_group(pg.finish());
                let mut pt = b.create_group("PartType1");
                pt.create_dataset("Coordinates")
                    .with_f32_data(&floats(&f.pos))
                    .with_shape(&[m, 3]);
                pt.create_dataset("Velocities")
                    .with_f32_data(&floats(&f.vel))
                    .with_shape(&[m, 3]);
                pt.create_dataset("ParticleIDs")
                    .with_u32_data(&ids)
                    .with_shape(&[m]);
                b.add_group(pt.finish());
                let path = dir.join(format!("snap.{part}.hdf5"));
                b.write(&path).unwrap();
                path
            })
            .collect()
    }

    #[test]
    fn hdf5_parts_validate_together_and_a_truncated_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let parts = write_hdf5_parts(dir.path(), 2);
        for p in &parts {
            let s = validate_part(p).unwrap();
            assert_eq!(s.format, SummaryFormat::Hdf5(Hdf5Tag::Hdf5));
            assert_eq!(s.layout, Some(Hdf5Layout::Gadget4));
            assert_eq!((s.num_files, s.npart[1]), (2, 16384));
        }
        let s = validate_parts(&parts).unwrap();
        assert_eq!(
            (s.npart[1], s.npart_total[1], s.redshift),
            (32768, 32768, 50.0)
        );
        let msg = invalid_message(validate_parts(&parts[..1]));
        assert!(msg.contains("num_files"), "{msg}");
        let binary = PathBuf::from(format!("{FIXTURE}format1/snapshot_000"));
        let msg = invalid_message(validate_parts(&[parts[0].clone(), binary]));
        assert!(msg.contains("part 1"), "{msg}");

        let bytes = fixture("hdf5/snapshot_005.hdf5");
        let cut = dir.path().join("cut.hdf5");
        std::fs::write(&cut, &bytes[..bytes.len() - 1000]).unwrap();
        let msg = invalid_message(validate_part(&cut));
        assert!(msg.contains("HDF5") && msg.contains("truncated"), "{msg}");
    }
}
