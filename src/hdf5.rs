//! HDF5 snapshots in the GADGET-4, SWIFT and AREPO/TNG layouts, read with the pure-Rust
//! `hdf5-pure` into the same [`GadgetFile`] the binary readers produce, so that combining parts,
//! converting units and everything after reading is shared with the Gadget binary formats.
//!
//! Unlike a Gadget binary header, an HDF5 snapshot records its units: the unit system (`Units`
//! in SWIFT, `UnitLength_in_cm` … in `Parameters` or `Header` otherwise) and, per dataset, the
//! exponents of a and h it carries (`a-scale exponent` or `a_scaling`, `h-scale exponent` or
//! `h_scaling`). [`FileUnits`] holds what the file says; whatever it leaves out falls back to the
//! simulation's metadata. The velocity convention comes from the file too: an a-exponent of 1/2 is
//! Gadget's u = v_pec/√a, 0 is SWIFT's peculiar velocity.
//!
//! Only the particle types asked for are read, in row windows of at most [`WINDOW_ROWS`] rows,
//! straight into the output arrays. A corrupt file can make the library return wrong data
//! without an error, so every dataset's shape is checked against the header's counts, every value
//! read as the binary reader checks its blocks (the core's [`values`]: finite positions within the
//! box, finite velocities, positive masses; a(1+z) = 1 and a single file's counts equal to its
//! totals in the header), and a file shorter than its superblock says is refused.
//!
//! GADGET-4's FoF/SUBFIND catalogues (`fof_subhalo_tab_NNN.hdf5`) are read by the sibling
//! `catalogue` module, into the core's
//! [`CataloguePart`](ttt_core::snapshot::fof_tab::CataloguePart) ([`read_catalogue_part`]),
//! checked as the binary reader checks its blocks.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use hdf5_pure::{AttrValue, Dataset, Datatype, DatatypeByteOrder, File, FloatingPointLayout};
use rayon::prelude::*;
use ttt_core::snapshot::gadget::{self, GadgetFile, Header};
use ttt_core::snapshot::values::{self, BadValue};
use ttt_core::snapshot::{Endian, SnapshotError, SnapshotUnits, VelocityConvention};

use crate::filekind::FileKind;

mod catalogue;
pub mod hbt;
pub mod velociraptor;
pub use catalogue::{catalogue_num_files, read_catalogue_part};

/// The 8-byte signature an HDF5 superblock starts with.
pub const SIGNATURE: [u8; 8] = *b"\x89HDF\r\n\x1a\n";

/// Rows read per dataset call: large enough to stream, small enough (6 MiB of f64 triples) that
/// the window is nothing beside the particle arrays.
pub const WINDOW_ROWS: u64 = 1 << 18;

/// One megaparsec in cm (IAU 2015) and one solar mass in g (IAU 2015 nominal), used only for
/// units that are not within [`SNAP_TOLERANCE`] of a power of ten of Gadget's kpc and M☉.
const MPC_CM: f64 = 3.085_677_581_491_367e24;
const MSUN_G: f64 = 1.988_41e33;
/// Gadget's kpc (cm) and M☉ (g): what `UnitLength_in_cm = 3.085678e21` and
/// `UnitMass_in_g = 1.989e43` mean.
const GADGET_KPC_CM: f64 = 3.085_678e21;
const GADGET_MSUN_G: f64 = 1.989e33;
/// Codes define the parsec and the solar mass slightly differently (GADGET's 1.989e33 g and
/// SWIFT's 1.98841e33 g differ by 3e-4): a unit this close to a power of ten of kpc or M☉ is that
/// power of ten, so the same run gives the same numbers whichever code's constants wrote it.
const SNAP_TOLERANCE: f64 = 1e-3;

/// Which code's layout a file follows (detected from its groups and attributes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hdf5Layout {
    /// GADGET-4: cosmology and units as attributes of `Parameters`, 64-bit totals.
    Gadget4,
    /// SWIFT: `Units` and `Cosmology` groups, `Scale-factor`, peculiar velocities, no h.
    Swift,
    /// AREPO/TNG (and GADGET-2/3 HDF5): cosmology in `Header`, 32-bit totals plus high words.
    Arepo,
}

/// One unit the file states, and where it says so.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Stated<T> {
    /// The value, in internal units per file unit.
    pub value: T,
    /// The attributes it was derived from.
    pub from: String,
}

/// The units an HDF5 file states for the particle type read; `None` where it says nothing.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FileUnits {
    /// One file length unit in comoving Mpc/h.
    pub length_mpc_h: Option<Stated<f64>>,
    /// One file mass unit in M☉/h.
    pub mass_msun_h: Option<Stated<f64>>,
    /// One file velocity unit in km/s.
    pub velocity_kms: Option<Stated<f64>>,
    /// What the velocity dataset holds.
    pub velocity: Option<Stated<VelocityConvention>>,
}

impl FileUnits {
    /// The file's units where it states them, `fallback`'s (the simulation's metadata or the
    /// command line) elsewhere.
    pub fn resolve(&self, fallback: &SnapshotUnits) -> SnapshotUnits {
        SnapshotUnits {
            length_mpc_h: self
                .length_mpc_h
                .as_ref()
                .map_or(fallback.length_mpc_h, |s| s.value),
            mass_msun_h: self
                .mass_msun_h
                .as_ref()
                .map_or(fallback.mass_msun_h, |s| s.value),
            velocity_kms: self
                .velocity_kms
                .as_ref()
                .map_or(fallback.velocity_kms, |s| s.value),
            velocity: self
                .velocity
                .as_ref()
                .map_or(fallback.velocity, |s| s.value),
        }
    }

    /// Whether the file states no unit at all.
    pub fn is_empty(&self) -> bool {
        self.length_mpc_h.is_none()
            && self.mass_msun_h.is_none()
            && self.velocity_kms.is_none()
            && self.velocity.is_none()
    }
}

/// What one HDF5 snapshot file holds, from its metadata alone.
#[derive(Debug, Clone, PartialEq)]
pub struct Hdf5Info {
    /// The header as a Gadget header (file units; flags and tail zero).
    pub header: Header,
    /// The layout detected.
    pub layout: Hdf5Layout,
    /// Bytes per float and per ID, and byte order, of the particle type the units are for.
    pub float_bytes: u8,
    /// Bytes per particle ID.
    pub id_bytes: u8,
    /// Byte order of the coordinates.
    pub endian: Endian,
    /// The units the file states for that particle type.
    pub units: FileUnits,
}

/// Why an HDF5 snapshot cannot be read. Messages name the file and the dataset or attribute.
#[derive(Debug, thiserror::Error)]
pub enum Hdf5Error {
    /// The disk failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not a snapshot this reader understands, or is corrupt.
    #[error("{path}: {detail}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong, naming the dataset or attribute.
        detail: String,
    },
}

/// Whether the file at `path` is HDF5: its signature at byte 0, or at 512, 1024, 2048 … (after
/// a user block), as the format allows. Callers ask [`crate::filekind::sniff`].
///
/// # Errors
/// When the file cannot be opened or read.
pub(crate) fn is_hdf5(path: &Path) -> std::io::Result<bool> {
    let mut f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    let mut offset = 0u64;
    while offset + 8 <= len {
        let mut sig = [0u8; 8];
        f.seek(SeekFrom::Start(offset))?;
        f.read_exact(&mut sig)?;
        if sig == SIGNATURE {
            return Ok(true);
        }
        offset = if offset == 0 { 512 } else { offset * 2 };
    }
    Ok(false)
}

/// What an HDF5 file holds, from its groups and header attributes (one open, metadata only): a
/// catalogue (a `Group` group and `Header/Ngroups_Total`), else a snapshot
/// (`Header/NumPart_ThisFile`), else neither. Callers ask [`crate::filekind::sniff`].
pub(crate) fn kind_of(path: &Path) -> FileKind {
    let Ok(file) = File::open_streaming(path) else {
        return FileKind::Hdf5Other;
    };
    match velociraptor::vr_kind(&file) {
        Some(velociraptor::VrKind::Groups) => return FileKind::VrGroups,
        Some(velociraptor::VrKind::Particles) => return FileKind::VrParticles,
        Some(velociraptor::VrKind::Properties) => return FileKind::VrProperties,
        None => {}
    }
    if hbt::is_hbt(&file) {
        return FileKind::HbtSubSnap;
    }
    let header = group_attrs(&file, "Header");
    let has = |key: &str| header.as_ref().is_some_and(|h| h.contains_key(key));
    if file.group("Group").is_ok() && has("Ngroups_Total") {
        FileKind::Hdf5Catalogue
    } else if has("NumPart_ThisFile") {
        FileKind::Hdf5Snapshot
    } else {
        FileKind::Hdf5Other
    }
}

/// An open HDF5 snapshot file with its header.
pub struct Hdf5Snapshot {
    path: String,
    file: File,
    info: Hdf5Info,
}

type Attrs = HashMap<String, AttrValue>;

impl Hdf5Snapshot {
    /// Opens `path` (streaming: metadata and chunks are read on demand) and reads its header,
    /// checking every particle dataset's shape against the header's counts. The units are
    /// those stated for `particle_type` (or, when the file has none of it, for the most populous
    /// type).
    ///
    /// # Errors
    /// [`Hdf5Error::Invalid`] for a file that is not HDF5, is truncated, lacks a header value or
    /// dataset, or whose datasets disagree with the header; [`Hdf5Error::Io`] for a disk error.
    pub fn open(path: &Path, particle_type: usize) -> Result<Self, Hdf5Error> {
        let name = path.display().to_string();
        let file = File::open_streaming(path).map_err(|e| lib_error(&name, "opening", e))?;
        let info = read_info(&name, &file, particle_type)?;
        Ok(Self {
            path: name,
            file,
            info,
        })
    }

    /// The header and layout.
    pub fn info(&self) -> &Hdf5Info {
        &self.info
    }

    fn invalid(&self, detail: String) -> Hdf5Error {
        Hdf5Error::Invalid {
            path: self.path.clone(),
            detail,
        }
    }

    fn dataset(&self, name: &str) -> Result<Dataset, Hdf5Error> {
        self.file
            .dataset(name)
            .map_err(|e| lib_error(&self.path, name, e))
    }

    /// Appends the particles of type `t` to the arrays: positions and velocities (file units),
    /// IDs, and the masses when the mass table has none for the type, every value checked as the
    /// binary reader checks its blocks ([`values`]).
    ///
    /// # Errors
    /// A dataset that cannot be read or holds values that cannot be right, named.
    pub fn read_type(&self, t: usize, out: &mut GadgetFile) -> Result<(), Hdf5Error> {
        let n = u64::from(self.info.header.npart[t]);
        if n == 0 {
            return Ok(());
        }
        let group = format!("PartType{t}");
        let box_size = self.info.header.box_size;
        let coords = format!("{group}/Coordinates");
        let pos = self.grow(&coords, &mut out.pos, n, [0.0; 3])?;
        self.read_floats(&coords, 3, pos.as_flattened_mut(), |start, v| {
            values::check_positions(v, box_size)
                .map_err(|b| self.bad_particle(t, &coords, start, b))
        })?;
        let vel = format!("{group}/Velocities");
        let vels = self.grow(&vel, &mut out.vel, n, [0.0; 3])?;
        self.read_floats(&vel, 3, vels.as_flattened_mut(), |start, v| {
            values::check_velocities(v).map_err(|b| self.bad_particle(t, &vel, start, b))
        })?;
        let ids = format!("{group}/ParticleIDs");
        let id_out = self.grow(&ids, &mut out.ids, n, 0)?;
        self.read_ids(&ids, id_out)?;
        if self.info.header.mass[t] == 0.0 {
            let masses = format!("{group}/Masses");
            let m_out = self.grow(&masses, &mut out.masses, n, 0.0)?;
            self.read_floats(&masses, 1, m_out, |start, v| {
                values::check_masses(v).map_err(|b| self.bad_particle(t, &masses, start, b))
            })?;
        }
        Ok(())
    }

    /// Lengthens `v` by `n` copies of `zero`, written in parallel (so that the pages are first
    /// touched by as many threads as read into them), and returns the new part; a length the
    /// machine cannot hold is an error naming dataset `name`, not an abort.
    fn grow<'v, U: Clone + Send + Sync>(
        &self,
        name: &str,
        v: &'v mut Vec<U>,
        n: u64,
        zero: U,
    ) -> Result<&'v mut [U], Hdf5Error> {
        let start = v.len();
        let held = usize::try_from(n).map_err(|e| e.to_string()).and_then(|n| {
            v.try_reserve_exact(n)
                .map(|()| n)
                .map_err(|e| e.to_string())
        });
        let n = held.map_err(|e| self.invalid(format!("{name}: cannot hold {n} rows: {e}")))?;
        v.par_extend(rayon::iter::repeat_n(zero, n));
        Ok(&mut v[start..])
    }

    /// Reads the floats of dataset `name` (`width` to a row) into `out`, checking each window
    /// with `check` (given its first row); see [`Self::read_windows`].
    fn read_floats(
        &self,
        name: &str,
        width: usize,
        out: &mut [f64],
        check: impl Fn(u64, &[f64]) -> Result<(), Hdf5Error> + Sync,
    ) -> Result<(), Hdf5Error> {
        self.read_windows(
            name,
            width,
            out,
            false,
            |raw, w, out| gadget::decode_floats(raw, w.bytes, w.endian, out),
            Dataset::read_f64_rows,
            check,
        )
    }

    /// Reads the IDs of dataset `name` into `out`; see [`Self::read_windows`].
    fn read_ids(&self, name: &str, out: &mut [u64]) -> Result<(), Hdf5Error> {
        self.read_windows(
            name,
            1,
            out,
            true,
            |raw, w, out| gadget::decode_ids_into(raw, w.bytes, w.endian, out),
            Dataset::read_u64_rows,
            |_, _| Ok(()),
        )
    }

    /// Reads dataset `name` (`width` values to a row, one row per `width` elements of `out`)
    /// into `out`, one window of [`WINDOW_ROWS`] rows per task, in parallel. Values of a
    /// [`Wire`] layout (IEEE floats, or unsigned integers when `integer`) are decoded from the
    /// window's raw bytes by `decode`, straight into `out`; any other type goes through the
    /// library's conversion `convert`. Each window is checked to hold what it should, then by
    /// `check` (given its first row). The error reported is that of the first bad window in
    /// file order, as a sequential read would report.
    #[allow(clippy::too_many_arguments)]
    fn read_windows<U: Copy + Send>(
        &self,
        name: &str,
        width: usize,
        out: &mut [U],
        integer: bool,
        decode: impl Fn(&[u8], Wire, &mut [U]) + Sync,
        convert: impl Fn(&Dataset, u64, u64) -> Result<Vec<U>, hdf5_pure::Error> + Sync,
        check: impl Fn(u64, &[U]) -> Result<(), Hdf5Error> + Sync,
    ) -> Result<(), Hdf5Error> {
        let d = self.dataset(name)?;
        let wire = d.datatype().ok().and_then(|dt| wire(&dt, integer));
        let results: Vec<Result<(), Hdf5Error>> = out
            .par_chunks_mut(WINDOW_ROWS as usize * width)
            .enumerate()
            .map(|(w, out)| {
                let start = w as u64 * WINDOW_ROWS;
                let rows = (out.len() / width) as u64;
                let lib = |e| lib_error(&self.path, name, e);
                match wire {
                    Some(wire) => {
                        let raw = d.read_raw_rows(start, rows).map_err(lib)?;
                        let want = (out.len() * wire.bytes) as u64;
                        self.check_len(name, start, want, raw.len() as u64)?;
                        decode(&raw, wire, out);
                    }
                    None => {
                        let v = convert(&d, start, rows).map_err(lib)?;
                        self.check_len(name, start, out.len() as u64, v.len() as u64)?;
                        out.copy_from_slice(&v);
                    }
                }
                check(start, out)
            })
            .collect();
        results.into_iter().collect()
    }

    fn check_len(&self, name: &str, start: u64, rows: u64, got: u64) -> Result<(), Hdf5Error> {
        if got == rows {
            Ok(())
        } else {
            Err(self.invalid(format!(
                "{name}: rows {start}..{} gave {got} values, expected {rows}",
                start + rows
            )))
        }
    }

    /// A bad value of type `t`'s dataset `name`, in the window starting at row `start`, as the
    /// binary reader words it: the particle's row and (when it can be read) its ID.
    fn bad_particle(&self, t: usize, name: &str, start: u64, bad: BadValue) -> Hdf5Error {
        let index = start + bad.index as u64;
        let id = self
            .file
            .dataset(&format!("PartType{t}/ParticleIDs"))
            .and_then(|d| d.read_u64_rows(index, 1))
            .ok()
            .and_then(|v| v.first().copied());
        let e = SnapshotError::BadParticle {
            block: name.to_string(),
            index,
            id,
            detail: bad.detail,
        };
        self.invalid(e.to_string())
    }

    /// Reads every dataset of every type present, in windows, and drops the values: the check an
    /// upload gets before it is stored (the values are checked as [`Self::read_type`] does).
    ///
    /// # Errors
    /// As [`Self::read_type`].
    pub fn check_all(&self) -> Result<(), Hdf5Error> {
        for t in 0..6 {
            let mut scratch = GadgetFile {
                header: self.info.header.clone(),
                pos: Vec::new(),
                vel: Vec::new(),
                ids: Vec::new(),
                masses: Vec::new(),
            };
            // One type at a time, so at most one type's arrays are held.
            self.read_type(t, &mut scratch)?;
        }
        Ok(())
    }
}

/// How a dataset's values lie on disk when they can be decoded without the library: IEEE
/// floats, or unsigned integers, of 4 or 8 bytes.
#[derive(Clone, Copy)]
struct Wire {
    bytes: usize,
    endian: Endian,
}

/// The [`Wire`] of datatype `dt`: floats (`integer` false) or unsigned integers (`integer`
/// true) of the standard 4- or 8-byte layouts; `None` for anything the library must convert.
fn wire(dt: &Datatype, integer: bool) -> Option<Wire> {
    let order = |o: DatatypeByteOrder| match o {
        DatatypeByteOrder::LittleEndian => Some(Endian::Little),
        DatatypeByteOrder::BigEndian => Some(Endian::Big),
        _ => None,
    };
    let (size, endian) = match (dt, integer) {
        (
            Datatype::FloatingPoint {
                size,
                byte_order,
                layout,
            },
            false,
        ) if (*size == 4 && *layout == FloatingPointLayout::IEEE754_BINARY32)
            || (*size == 8 && *layout == FloatingPointLayout::IEEE754_BINARY64) =>
        {
            (*size, order(*byte_order)?)
        }
        (
            Datatype::FixedPoint {
                size,
                byte_order,
                layout,
            },
            true,
        ) if matches!(size, 4 | 8)
            && !layout.signed
            && layout.bit_offset == 0
            && u32::from(layout.bit_precision) == 8 * size =>
        {
            (*size, order(*byte_order)?)
        }
        _ => return None,
    };
    Some(Wire {
        bytes: size as usize,
        endian,
    })
}

/// Which particle types to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Types {
    /// Every type present (what `ttt inspect` shows).
    All,
    /// One type (what an analysis needs; other types are never read).
    One(usize),
}

impl Types {
    fn has(self, t: usize) -> bool {
        match self {
            Types::All => true,
            Types::One(u) => u == t,
        }
    }

    fn units_type(self) -> usize {
        match self {
            Types::All => 1,
            Types::One(t) => t,
        }
    }
}

/// Reads the parts of one snapshot (one path: a single file), in order, into one [`GadgetFile`]
/// with `num_files = 1` holding only the types selected (the header's counts of the others are
/// zero; its totals are the file's). Returns part 0's info beside it.
///
/// # Errors
/// A part that cannot be read (as [`Hdf5Snapshot::open`] and [`Hdf5Snapshot::read_type`]), or
/// parts that do not belong together (named).
pub fn read_parts(paths: &[PathBuf], types: Types) -> Result<(GadgetFile, Hdf5Info), Hdf5Error> {
    let Some(first) = paths.first() else {
        return Err(Hdf5Error::Invalid {
            path: String::new(),
            detail: "a snapshot needs at least one part file".to_string(),
        });
    };
    let parts = paths
        .iter()
        .map(|p| Hdf5Snapshot::open(p, types.units_type()))
        .collect::<Result<Vec<_>, _>>()?;
    let info0 = parts[0].info.clone();
    let set = first.display().to_string();
    let invalid = |detail: String| Hdf5Error::Invalid {
        path: set.clone(),
        detail,
    };
    if parts.len() > 1 || info0.header.num_files > 1 {
        let headers: Vec<&Header> = parts.iter().map(|p| &p.info.header).collect();
        gadget::check_part_headers(&headers).map_err(|e| invalid(e.to_string()))?;
        for (i, p) in parts.iter().enumerate() {
            if p.info.layout != info0.layout || p.info.units != info0.units {
                return Err(invalid(format!(
                    "part {i} ({}) is a {:?} file with units {:?}, part 0 a {:?} file with {:?}",
                    p.path, p.info.layout, p.info.units, info0.layout, info0.units
                )));
            }
        }
    }
    let h0 = &info0.header;
    let mut npart = [0u32; 6];
    for (t, count) in npart.iter_mut().enumerate() {
        if types.has(t) {
            let sum: u64 = parts
                .iter()
                .map(|p| u64::from(p.info.header.npart[t]))
                .sum();
            *count = u32::try_from(sum)
                .map_err(|_| invalid(format!("type {t}: {sum} particles do not fit one file")))?;
        }
    }
    let header = Header {
        npart,
        num_files: 1,
        ..h0.clone()
    };
    let n = header.n_in_file() as usize;
    let nm = header.n_in_mass_block() as usize;
    let mut out = GadgetFile {
        header,
        pos: Vec::new(),
        vel: Vec::new(),
        ids: Vec::new(),
        masses: Vec::new(),
    };
    // The counts were checked against the datasets' shapes; a failed reservation is an error,
    // not an abort.
    let reserve = |what: &str, r: Result<(), std::collections::TryReserveError>| {
        r.map_err(|e| invalid(format!("cannot hold {n} particles' {what}: {e}")))
    };
    reserve("positions", out.pos.try_reserve_exact(n))?;
    reserve("velocities", out.vel.try_reserve_exact(n))?;
    reserve("IDs", out.ids.try_reserve_exact(n))?;
    reserve("masses", out.masses.try_reserve_exact(nm))?;
    for t in (0..6).filter(|&t| types.has(t)) {
        for p in &parts {
            p.read_type(t, &mut out)?;
        }
    }
    Ok((out, info0))
}

/// Maps the library's error: I/O stays I/O, the rest names what was being read.
fn lib_error(path: &str, what: &str, e: hdf5_pure::Error) -> Hdf5Error {
    match e {
        hdf5_pure::Error::Io(source) => Hdf5Error::Io {
            path: path.to_string(),
            source,
        },
        other => Hdf5Error::Invalid {
            path: path.to_string(),
            detail: format!("{what}: {other}"),
        },
    }
}

/// Integers of any width as i128, with whether the stored type was 64 bits wide.
fn ints(v: &AttrValue) -> Option<(Vec<i128>, bool)> {
    use AttrValue as A;
    let wide = matches!(v, A::I64(_) | A::I64Array(_) | A::U64(_) | A::U64Array(_));
    let out: Vec<i128> = match v {
        A::I8(x) => vec![i128::from(*x)],
        A::I16(x) => vec![i128::from(*x)],
        A::I32(x) => vec![i128::from(*x)],
        A::I64(x) => vec![i128::from(*x)],
        A::U8(x) => vec![i128::from(*x)],
        A::U16(x) => vec![i128::from(*x)],
        A::U32(x) => vec![i128::from(*x)],
        A::U64(x) => vec![i128::from(*x)],
        A::I8Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        A::I16Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        A::I32Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        A::I64Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        A::U8Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        A::U16Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        A::U32Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        A::U64Array(x) => x.iter().map(|&y| i128::from(y)).collect(),
        _ => return None,
    };
    Some((out, wide))
}

/// Floats (or integers) as f64.
fn floats(v: &AttrValue) -> Option<Vec<f64>> {
    use AttrValue as A;
    match v {
        A::F32(x) => Some(vec![f64::from(*x)]),
        A::F64(x) => Some(vec![*x]),
        A::F32Array(x) => Some(x.iter().map(|&y| f64::from(y)).collect()),
        A::F64Array(x) => Some(x.clone()),
        other => ints(other).map(|(v, _)| v.into_iter().map(|i| i as f64).collect()),
    }
}

fn string(v: &AttrValue) -> Option<String> {
    use AttrValue as A;
    match v {
        A::String(s)
        | A::AsciiString(s)
        | A::VarLenString(s)
        | A::VarLenAsciiString(s)
        | A::StringSized { value: s, .. }
        | A::AsciiStringSized { value: s, .. } => Some(s.clone()),
        _ => None,
    }
}

fn group_attrs(file: &File, name: &str) -> Option<Attrs> {
    file.group(name).ok().and_then(|g| g.attrs().ok())
}

/// The power of ten nearest `x`, when `x` is within [`SNAP_TOLERANCE`] of it.
fn snap_pow10(x: f64) -> Option<f64> {
    let p = 10f64.powi(x.log10().round() as i32);
    ((x / p - 1.0).abs() < SNAP_TOLERANCE).then_some(p)
}

/// What one particle type's datasets say about their storage and units.
struct TypeMeta {
    float_bytes: u8,
    id_bytes: u8,
    endian: Endian,
    coords: Attrs,
    vel: Attrs,
    masses: Option<Attrs>,
}

/// The attributes of `Header`, `Parameters` and `Cosmology` of the file at `path`, read as a
/// Gadget header's fields, with errors naming the attribute.
struct Meta<'a> {
    path: &'a str,
    header: &'a Attrs,
    params: &'a Attrs,
    cosmology: &'a Attrs,
}

impl<'a> Meta<'a> {
    fn invalid(&self, detail: String) -> Hdf5Error {
        Hdf5Error::Invalid {
            path: self.path.to_string(),
            detail,
        }
    }

    /// `Header` first, then `Parameters` (GADGET-4 keeps cosmology and units there), with where
    /// the value was found.
    fn lookup(&self, key: &str) -> Option<(&'a AttrValue, String)> {
        self.header
            .get(key)
            .map(|v| (v, format!("Header/{key}")))
            .or_else(|| {
                self.params
                    .get(key)
                    .map(|v| (v, format!("Parameters/{key}")))
            })
    }

    /// One number under `key`, if it is there.
    fn float(&self, key: &str) -> Result<Option<f64>, Hdf5Error> {
        match self.lookup(key) {
            None => Ok(None),
            Some((v, at)) => match floats(v).as_deref() {
                Some([x]) => Ok(Some(*x)),
                _ => Err(self.invalid(format!("{at} is {v:?}, expected one number"))),
            },
        }
    }

    /// One number under `key`, which must be there.
    fn need(&self, key: &str) -> Result<f64, Hdf5Error> {
        self.float(key)?
            .ok_or_else(|| self.invalid(format!("the header has no {key}")))
    }

    /// The six per-type counts of `Header/{key}`, if it is there, with whether they are stored
    /// 64 bits wide.
    fn counts(&self, key: &str) -> Result<Option<(Vec<u64>, bool)>, Hdf5Error> {
        let Some(v) = self.header.get(key) else {
            return Ok(None);
        };
        let (vals, wide) = ints(v).filter(|(x, _)| x.len() >= 6).ok_or_else(|| {
            self.invalid(format!(
                "Header/{key} is {v:?}, expected 6 or more integers"
            ))
        })?;
        let vals = vals
            .iter()
            .take(6)
            .map(|&x| u64::try_from(x))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| self.invalid(format!("Header/{key} holds a negative count: {v:?}")))?;
        Ok(Some((vals, wide)))
    }

    /// A cosmological parameter: GADGET-4's or AREPO's name in `Header` or `Parameters`, else
    /// SWIFT's in `Cosmology`.
    fn cosmo(&self, gadget_key: &str, swift_key: &str) -> Result<f64, Hdf5Error> {
        if let Some(x) = self.float(gadget_key)? {
            return Ok(x);
        }
        match self.cosmology.get(swift_key).and_then(floats).as_deref() {
            Some([x]) => Ok(*x),
            _ => Err(self.invalid(format!(
                "no {gadget_key} in Header or Parameters, nor Cosmology/{swift_key}"
            ))),
        }
    }

    /// `NumPart_ThisFile`, each count fitting a Gadget header's 32 bits.
    fn npart_this_file(&self) -> Result<[u32; 6], Hdf5Error> {
        let (this_file, _) = self.counts("NumPart_ThisFile")?.ok_or_else(|| {
            self.invalid(if self.header.contains_key("Ngroups_Total") {
                "the header has no NumPart_ThisFile but Ngroups_Total: a FoF/SUBFIND group \
                 catalogue, not a snapshot"
                    .to_string()
            } else {
                "the header has no NumPart_ThisFile".to_string()
            })
        })?;
        let mut npart = [0u32; 6];
        for t in 0..6 {
            npart[t] = u32::try_from(this_file[t]).map_err(|_| {
                self.invalid(format!(
                    "Header/NumPart_ThisFile[{t}] = {} is more than one file can hold",
                    this_file[t]
                ))
            })?;
        }
        Ok(npart)
    }

    /// `NumPart_Total`, with AREPO's `NumPart_Total_HighWord` when the totals are 32-bit.
    fn npart_total(&self) -> Result<[u64; 6], Hdf5Error> {
        let (total, wide) = self
            .counts("NumPart_Total")?
            .ok_or_else(|| self.invalid("the header has no NumPart_Total".to_string()))?;
        let high = if wide {
            None
        } else {
            self.counts("NumPart_Total_HighWord")?.map(|(h, _)| h)
        };
        Ok(std::array::from_fn(|t| {
            let lo = total[t] & u64::from(u32::MAX);
            match &high {
                Some(h) if !wide => lo | (h[t] << 32),
                _ => total[t],
            }
        }))
    }

    fn mass_table(&self) -> Result<[f64; 6], Hdf5Error> {
        match self.lookup("MassTable") {
            None => Ok([0.0; 6]),
            Some((v, at)) => match floats(v) {
                Some(m) if m.len() >= 6 => Ok(std::array::from_fn(|t| m[t])),
                _ => Err(self.invalid(format!("{at} is {v:?}, expected 6 or more numbers"))),
            },
        }
    }

    /// The scale factor: SWIFT's `Time` is the time in internal units, its scale factor
    /// `Scale-factor`.
    fn scale_factor(&self) -> Result<f64, Hdf5Error> {
        match self.header.get("Scale-factor") {
            Some(v) => match floats(v).as_deref() {
                Some([x]) => Ok(*x),
                _ => Err(self.invalid(format!("Header/Scale-factor is {v:?}"))),
            },
            None => self.need("Time"),
        }
    }

    /// The side of a cubic box (SWIFT writes three).
    fn box_size(&self) -> Result<f64, Hdf5Error> {
        match self.lookup("BoxSize") {
            None => Err(self.invalid("the header has no BoxSize".to_string())),
            Some((v, at)) => match floats(v).as_deref() {
                Some([l]) => Ok(*l),
                Some([l, m, n]) if l == m && m == n => Ok(*l),
                _ => Err(self.invalid(format!(
                    "{at} is {v:?}: only a cubic box (one side) can be analysed"
                ))),
            },
        }
    }

    fn num_files(&self) -> Result<i32, Hdf5Error> {
        match self.lookup("NumFilesPerSnapshot") {
            None => Ok(1),
            Some((v, at)) => match ints(v).map(|(x, _)| x).as_deref() {
                Some([n]) => i32::try_from(*n)
                    .ok()
                    .filter(|&n| n >= 0)
                    .ok_or_else(|| self.invalid(format!("{at} = {n} is not a file count"))),
                _ => Err(self.invalid(format!("{at} is {v:?}, expected an integer"))),
            },
        }
    }

    /// The header as a Gadget header (file units; flags and tail zero), checked as a binary
    /// file's is (a(1+z) = 1 among the rest).
    fn gadget_header(&self) -> Result<Header, Hdf5Error> {
        let npart = self.npart_this_file()?;
        let npart_total = self.npart_total()?;
        let mass = self.mass_table()?;
        let time = self.scale_factor()?;
        let redshift = self.need("Redshift")?;
        let box_size = self.box_size()?;
        let omega0 = self.cosmo("Omega0", "Omega_m")?;
        let omega_lambda = self.cosmo("OmegaLambda", "Omega_lambda")?;
        let hubble_param = self.cosmo("HubbleParam", "h")?;
        let num_files = self.num_files()?;
        let header = Header {
            npart,
            mass,
            time,
            redshift,
            flag_sfr: 0,
            flag_feedback: 0,
            npart_total,
            flag_cooling: 0,
            num_files,
            box_size,
            omega0,
            omega_lambda,
            hubble_param,
            tail: vec![0; gadget::TAIL_BYTES],
        };
        header
            .validate()
            .and_then(|()| values::check_single_file_counts(&header))
            .map_err(|e| self.invalid(format!("header: {e}")))?;
        Ok(header)
    }
}

/// Refuses a file shorter than its superblock says it is.
fn check_not_truncated(
    file: &File,
    invalid: &dyn Fn(String) -> Hdf5Error,
) -> Result<(), Hdf5Error> {
    let sb = file.superblock();
    let end = sb.base_address.get().saturating_add(sb.eof_address);
    let size = file.file_size();
    if size < end {
        return Err(invalid(format!(
            "truncated: the superblock says the file ends at byte {end}, it holds {size} bytes"
        )));
    }
    Ok(())
}

/// Which code's layout the file follows: SWIFT by its `Code` or its `Units` group, AREPO by a
/// cosmology in `Header`, GADGET-4 otherwise.
fn detect_layout(code: &str, units_group: Option<&Attrs>, header: &Attrs) -> Hdf5Layout {
    if code.to_ascii_uppercase().contains("SWIFT")
        || units_group.is_some_and(|u| u.contains_key("Unit length in cgs (U_L)"))
    {
        Hdf5Layout::Swift
    } else if header.contains_key("Omega0") || header.contains_key("HubbleParam") {
        Hdf5Layout::Arepo
    } else {
        Hdf5Layout::Gadget4
    }
}

/// The datasets of particle type `t` (`n` of them, `mass` its mass-table entry) that a reader
/// would touch, each shape checked against the header's count, with their element sizes, byte
/// order and attributes.
fn type_meta(
    path: &str,
    file: &File,
    invalid: &dyn Fn(String) -> Hdf5Error,
    t: usize,
    n: u64,
    mass: f64,
) -> Result<TypeMeta, Hdf5Error> {
    let g = format!("PartType{t}");
    let open = |name: &str, width: Option<u64>| -> Result<Dataset, Hdf5Error> {
        let full = format!("{g}/{name}");
        let d = file.dataset(&full).map_err(|e| {
            invalid(format!(
                "NumPart_ThisFile[{t}] = {n}, but {full} cannot be opened: {e}"
            ))
        })?;
        let shape = d.shape().map_err(|e| lib_error(path, &full, e))?;
        let ok = match width {
            Some(w) => shape == [n, w],
            None => shape == [n] || shape == [n, 1],
        };
        if !ok {
            return Err(invalid(format!(
                "{full} has shape {shape:?}, but Header/NumPart_ThisFile[{t}] = {n} implies [{n}{}]",
                width.map_or(String::new(), |w| format!(", {w}"))
            )));
        }
        Ok(d)
    };
    let coords = open("Coordinates", Some(3))?;
    let vel = open("Velocities", Some(3))?;
    let ids = open("ParticleIDs", None)?;
    let masses = if mass == 0.0 {
        Some(open("Masses", None)?)
    } else {
        None
    };
    let size = |d: &Dataset, name: &str| -> Result<u8, Hdf5Error> {
        let s = d
            .element_size()
            .map_err(|e| lib_error(path, &format!("{g}/{name}"), e))?;
        u8::try_from(s)
            .ok()
            .filter(|s| matches!(s, 4 | 8))
            .ok_or_else(|| invalid(format!("{g}/{name} has {s}-byte elements, expected 4 or 8")))
    };
    let float_bytes = size(&coords, "Coordinates")?;
    size(&vel, "Velocities")?;
    let id_bytes = size(&ids, "ParticleIDs")?;
    if let Some(m) = &masses {
        size(m, "Masses")?;
    }
    let endian = match coords.datatype() {
        Ok(
            Datatype::FloatingPoint { byte_order, .. } | Datatype::FixedPoint { byte_order, .. },
        ) if byte_order == DatatypeByteOrder::BigEndian => Endian::Big,
        _ => Endian::Little,
    };
    let attrs = |d: &Dataset| d.attrs().unwrap_or_default();
    Ok(TypeMeta {
        float_bytes,
        id_bytes,
        endian,
        coords: attrs(&coords),
        vel: attrs(&vel),
        masses: masses.as_ref().map(attrs),
    })
}

/// The type whose units the file's are taken to be: the type asked for, else the most
/// populous.
fn units_type(npart: &[u32; 6], want_type: usize) -> Option<usize> {
    if npart[want_type.min(5)] > 0 {
        Some(want_type.min(5))
    } else {
        (0..6).filter(|&t| npart[t] > 0).max_by_key(|&t| npart[t])
    }
}

/// What the file at `path` says about itself: the header, the layout, and the storage and units
/// of `want_type` (see [`units_type`]). Every dataset a reader of a present type would touch is
/// shape-checked here, so a file whose datasets disagree with its header is refused before
/// anything is allocated.
fn read_info(path: &str, file: &File, want_type: usize) -> Result<Hdf5Info, Hdf5Error> {
    let invalid = |detail: String| Hdf5Error::Invalid {
        path: path.to_string(),
        detail,
    };
    check_not_truncated(file, &invalid)?;
    let header = file.group("Header").and_then(|g| g.attrs()).map_err(|e| {
        invalid(format!(
            "no readable Header group ({e}): not a GADGET-4, SWIFT or AREPO snapshot"
        ))
    })?;
    let params = group_attrs(file, "Parameters").unwrap_or_default();
    let units_group = group_attrs(file, "Units");
    let cosmology = group_attrs(file, "Cosmology").unwrap_or_default();
    let code = header.get("Code").and_then(string).unwrap_or_default();
    let layout = detect_layout(&code, units_group.as_ref(), &header);
    let meta = Meta {
        path,
        header: &header,
        params: &params,
        cosmology: &cosmology,
    };
    let gadget_header = meta.gadget_header()?;
    let mut types: [Option<TypeMeta>; 6] = Default::default();
    for (t, slot) in types.iter_mut().enumerate() {
        let n = u64::from(gadget_header.npart[t]);
        if n > 0 {
            *slot = Some(type_meta(
                path,
                file,
                &invalid,
                t,
                n,
                gadget_header.mass[t],
            )?);
        }
    }
    let chosen = units_type(&gadget_header.npart, want_type);
    let (float_bytes, id_bytes, endian, units) =
        match chosen.and_then(|t| types[t].take().map(|s| (t, s))) {
            Some((t, m)) => {
                let units = file_units(
                    &invalid,
                    layout,
                    &code,
                    units_group.as_ref(),
                    &meta,
                    gadget_header.hubble_param,
                    t,
                    (&m.coords, &m.vel, m.masses.as_ref()),
                )?;
                (m.float_bytes, m.id_bytes, m.endian, units)
            }
            None => (4, 4, Endian::Little, FileUnits::default()),
        };
    Ok(Hdf5Info {
        header: gadget_header,
        layout,
        float_bytes,
        id_bytes,
        endian,
        units,
    })
}

/// A dataset attribute under either of its names (GADGET-4/AREPO or SWIFT), as one number.
fn dataset_number(attrs: &Attrs, names: &[&str]) -> Option<(f64, String)> {
    names
        .iter()
        .find_map(|n| match attrs.get(*n).and_then(floats).as_deref() {
            Some([x]) => Some((*x, (*n).to_string())),
            _ => None,
        })
}

const A_EXPONENT: [&str; 2] = ["a_scaling", "a-scale exponent"];
const H_EXPONENT: [&str; 2] = ["h_scaling", "h-scale exponent"];
const TO_CGS: [&str; 2] = [
    "to_cgs",
    "Conversion factor to CGS (not including cosmological corrections)",
];

/// The units the file states for type `t`: the unit system in cgs, turned into internal units
/// with each dataset's h exponent (physical value = stored × hᵉ × unit, and internal lengths and
/// masses carry h⁻¹, so the factor is unit × h^(1+e)), and the velocity convention from the
/// velocities' a exponent (or, without one, SWIFT's documented peculiar velocities).
#[allow(clippy::too_many_arguments)]
fn file_units(
    invalid: &dyn Fn(String) -> Hdf5Error,
    layout: Hdf5Layout,
    code: &str,
    units_group: Option<&Attrs>,
    meta: &Meta<'_>,
    h: f64,
    t: usize,
    (coords, vel, masses): (&Attrs, &Attrs, Option<&Attrs>),
) -> Result<FileUnits, Hdf5Error> {
    let g = format!("PartType{t}");
    let one = |a: Option<(&AttrValue, String)>| match a {
        Some((v, at)) => match floats(v).as_deref() {
            Some([x]) if x.is_finite() && *x > 0.0 => Ok(Some((*x, at))),
            _ => Err(invalid(format!(
                "{at} is {v:?}, expected a positive number"
            ))),
        },
        None => Ok(None),
    };
    // The unit system, cgs per file unit.
    let (length_cgs, mass_cgs, velocity_cgs) = match units_group {
        Some(u) => {
            let get = |k: &str| one(u.get(k).map(|v| (v, format!("Units/{k}"))));
            let l = get("Unit length in cgs (U_L)")?;
            let m = get("Unit mass in cgs (U_M)")?;
            let time = get("Unit time in cgs (U_t)")?;
            let v = match (&l, time) {
                (Some((l, la)), Some((t, ta))) => Some((l / t, format!("{la} / {ta}"))),
                _ => None,
            };
            (l, m, v)
        }
        None => (
            one(meta.lookup("UnitLength_in_cm"))?,
            one(meta.lookup("UnitMass_in_g"))?,
            one(meta.lookup("UnitVelocity_in_cm_per_s"))?,
        ),
    };
    // Without a unit system, a dataset's own conversion factor.
    let or_dataset = |sys: Option<(f64, String)>, attrs: &Attrs, name: &str| {
        sys.or_else(|| {
            dataset_number(attrs, &TO_CGS)
                .filter(|(x, _)| x.is_finite() && *x > 0.0)
                .map(|(x, n)| (x, format!("{g}/{name} {n}")))
        })
    };
    let length_cgs = or_dataset(length_cgs, coords, "Coordinates");
    let velocity_cgs = or_dataset(velocity_cgs, vel, "Velocities");
    let mass_cgs = match masses {
        Some(m) => or_dataset(mass_cgs, m, "Masses"),
        None => mass_cgs,
    };
    // Gadget-like codes write h-scaled code units; SWIFT never uses h.
    let default_h = match layout {
        Hdf5Layout::Swift => 0.0,
        _ => -1.0,
    };
    let h_exp = |attrs: Option<&Attrs>, name: &str| match attrs
        .and_then(|a| dataset_number(a, &H_EXPONENT))
    {
        Some((e, n)) => (e, format!("{g}/{name} {n} = {e}")),
        None => (
            default_h,
            format!("{layout:?} codes' h exponent {default_h}"),
        ),
    };
    if let Some((e, n)) = dataset_number(coords, &A_EXPONENT)
        && e != 1.0
    {
        return Err(invalid(format!(
            "{g}/Coordinates {n} = {e}: only comoving coordinates (exponent 1) are understood"
        )));
    }
    let (lh, lh_from) = h_exp(Some(coords), "Coordinates");
    let length_mpc_h = length_cgs.map(|(cgs, at)| Stated {
        value: length_factor(cgs) * h.powf(1.0 + lh),
        from: format!("{at}, {lh_from}"),
    });
    let (mh, mh_from) = h_exp(masses, "Masses");
    let mass_msun_h = mass_cgs.map(|(cgs, at)| Stated {
        value: mass_factor(cgs) * h.powf(1.0 + mh),
        from: format!("{at}, {mh_from}"),
    });
    let velocity_kms = velocity_cgs.map(|(cgs, at)| Stated {
        value: snap_pow10(cgs / 1e5).unwrap_or(cgs / 1e5),
        from: at,
    });
    let velocity = match dataset_number(vel, &A_EXPONENT) {
        Some((0.5, n)) => Some(Stated {
            value: VelocityConvention::GadgetSqrtA,
            from: format!("{g}/Velocities {n} = 0.5"),
        }),
        Some((0.0, n)) => Some(Stated {
            value: VelocityConvention::Peculiar,
            from: format!("{g}/Velocities {n} = 0"),
        }),
        Some((e, n)) => {
            return Err(invalid(format!(
                "{g}/Velocities {n} = {e}: only 0 (peculiar) and 0.5 (Gadget's u = v/√a) are \
                 understood"
            )));
        }
        None if layout == Hdf5Layout::Swift => Some(Stated {
            value: VelocityConvention::Peculiar,
            from: format!("Header/Code = {code:?} (SWIFT writes peculiar velocities)"),
        }),
        None => None,
    };
    Ok(FileUnits {
        length_mpc_h,
        mass_msun_h,
        velocity_kms,
        velocity,
    })
}

/// Mpc per file length unit: a power of ten of Gadget's kpc when within [`SNAP_TOLERANCE`] of it.
fn length_factor(cgs: f64) -> f64 {
    snap_pow10(cgs / GADGET_KPC_CM).map_or(cgs / MPC_CM, |kpc| kpc * 1e-3)
}

/// M☉ per file mass unit: a power of ten of Gadget's M☉ when within [`SNAP_TOLERANCE`] of it.
fn mass_factor(cgs: f64) -> f64 {
    snap_pow10(cgs / GADGET_MSUN_G).unwrap_or(cgs / MSUN_G)
}
