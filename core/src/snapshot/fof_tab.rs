//! GADGET-4's FoF/SUBFIND catalogues (`fof_subhalo_tab_NNN`) in binary format 1 and 2, either
//! byte order, single or double precision, and the checks every catalogue part gets whatever
//! its format (the HDF5 reader in the shell builds the same [`CataloguePart`] and calls
//! [`check_part`]).
//!
//! A binary catalogue is a sequence of Fortran records: an 80-byte header, then one record per
//! field. Format 1 has no labels and which fields exist depends on GADGET-4's compile options, so
//! blocks are recognised by size: the first six (present when the file holds groups) are always
//! GroupLen, GroupMass, GroupPos, GroupVel, GroupLenType, GroupOffsetType, and the subhalo
//! section starts at the first block after them whose sizes, with those of the following seven,
//! are those of SubhaloGroupNr, RankInGr, Len, Mass, Pos, Vel, LenType and OffsetType. GADGET-4
//! writes no block for an empty table, so a file without groups starts its subhaloes (if any)
//! right after the header. Format 2 puts an 8-byte label record before each block; labels are
//! skipped, never trusted, so the same size rules decide.

use std::io::{Read, Seek};

use super::SnapshotError;
use super::gadget::{Endian, Format};
use super::records::{Span, Stream};
use crate::halo::catalogue::{CatalogueObject, GroupCatalogue};

/// Size of a catalogue's header record payload (a snapshot's is 256).
pub const HEADER_BYTES: u64 = 80;

/// How a binary catalogue is laid out on disk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueLayout {
    /// Format 1 or 2.
    pub format: Format,
    /// Byte order.
    pub endian: Endian,
    /// Bytes per float (4 or 8; 4 when the file holds no objects to tell).
    pub float_bytes: u8,
}

/// The header of one catalogue file.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueHeader {
    /// FoF groups in this file.
    pub n_groups: u64,
    /// Subhaloes in this file.
    pub n_subhaloes: u64,
    /// Member IDs of this file's groups.
    pub n_ids: u64,
    /// Groups over all files.
    pub n_groups_total: u64,
    /// Subhaloes over all files.
    pub n_subhaloes_total: u64,
    /// IDs over all files.
    pub n_ids_total: u64,
    /// Files the catalogue is split into.
    pub num_files: u32,
    /// Scale factor.
    pub time: f64,
    /// Redshift.
    pub redshift: f64,
    /// Box side (file length units).
    pub box_size: f64,
}

impl CatalogueHeader {
    /// The part this header heads, holding `groups` and `subhaloes`, read from a binary file of
    /// `layout` (`None`: HDF5).
    pub fn into_part(
        self,
        groups: Vec<CatalogueObject>,
        subhaloes: Vec<CatalogueObject>,
        layout: Option<CatalogueLayout>,
    ) -> CataloguePart {
        CataloguePart {
            catalogue: GroupCatalogue {
                scale_factor: self.time,
                redshift: self.redshift,
                box_size: self.box_size,
                groups,
                subhaloes,
                member_ids: None,
                length_unit_mpc_h: None,
                unstated: Default::default(),
            },
            layout,
            num_files: self.num_files,
            n_groups_total: self.n_groups_total,
            n_subhaloes_total: self.n_subhaloes_total,
            n_ids_total: self.n_ids_total,
            n_ids: self.n_ids,
        }
    }
}

/// One file of a catalogue: its objects (global offsets and group numbers, as GADGET-4 writes
/// them) and what its header says about the whole.
#[derive(Debug, Clone, PartialEq)]
pub struct CataloguePart {
    /// This file's groups and subhaloes.
    pub catalogue: GroupCatalogue,
    /// The binary layout; `None` for a file in another container (HDF5).
    pub layout: Option<CatalogueLayout>,
    /// Files the catalogue is split into.
    pub num_files: u32,
    /// Groups over all files.
    pub n_groups_total: u64,
    /// Subhaloes over all files.
    pub n_subhaloes_total: u64,
    /// IDs over all files.
    pub n_ids_total: u64,
    /// IDs of this file's groups.
    pub n_ids: u64,
}

/// What is wrong with a part, found by [`check_part`]: the field (the block or dataset name),
/// the object's index in the file (none for a fault of the whole table), and the detail.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectFault {
    /// Field name as GADGET-4 writes it (`GroupLenType`, `SubhaloGroupNr`, …).
    pub field: &'static str,
    /// Index of the object in this file.
    pub index: Option<usize>,
    /// What is wrong.
    pub detail: String,
}

impl std::fmt::Display for ObjectFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.index {
            Some(i) => write!(f, "{} of object {i}: {}", self.field, self.detail),
            None => write!(f, "{}: {}", self.field, self.detail),
        }
    }
}

impl CatalogueHeader {
    /// Checks counts against totals and the cosmological values.
    ///
    /// # Errors
    /// [`SnapshotError::InvalidHeader`] naming the first bad field.
    pub fn validate(&self) -> Result<(), SnapshotError> {
        let bad = |field: &'static str, detail: String| {
            Err(SnapshotError::InvalidHeader { field, detail })
        };
        for (field, this, total) in [
            ("Ngroups", self.n_groups, self.n_groups_total),
            ("Nsubhalos", self.n_subhaloes, self.n_subhaloes_total),
            ("Nids", self.n_ids, self.n_ids_total),
        ] {
            if this > total {
                return bad(
                    field,
                    format!("{this} in this file, more than the total {total}"),
                );
            }
        }
        if self.num_files == 0 {
            return bad("NumFiles", "0 files".to_string());
        }
        super::gadget::check_output(
            [self.time, self.redshift, self.box_size],
            ["Time", "Redshift", "BoxSize"],
        )
    }

    /// Decodes the 80-byte payload `<6q i 4x 3d>`.
    ///
    /// # Errors
    /// [`SnapshotError::InvalidHeader`] for a negative count or file count.
    fn decode(b: &[u8; HEADER_BYTES as usize], e: Endian) -> Result<Self, SnapshotError> {
        let q = |o: usize| e.i64_at(b, o);
        let names = [
            "Ngroups",
            "Nsubhalos",
            "Nids",
            "TotNgroups",
            "TotNsubhalos",
            "TotNids",
        ];
        let mut c = [0u64; 6];
        for (i, name) in names.into_iter().enumerate() {
            c[i] = u64::try_from(q(8 * i)).map_err(|_| SnapshotError::InvalidHeader {
                field: name,
                detail: format!("{} is negative", q(8 * i)),
            })?;
        }
        let nf = e.i32_at(b, 48);
        let num_files = u32::try_from(nf).map_err(|_| SnapshotError::InvalidHeader {
            field: "NumFiles",
            detail: format!("{nf} is negative"),
        })?;
        Ok(Self {
            n_groups: c[0],
            n_subhaloes: c[1],
            n_ids: c[2],
            n_groups_total: c[3],
            n_subhaloes_total: c[4],
            n_ids_total: c[5],
            num_files,
            time: e.f64_at(b, 56),
            redshift: e.f64_at(b, 64),
            box_size: e.f64_at(b, 72),
        })
    }
}

trait Decode: Copy {
    fn u32_at(self, b: &[u8], o: usize) -> u32;
    fn u64_at(self, b: &[u8], o: usize) -> u64;
    fn i32_at(self, b: &[u8], o: usize) -> i32 {
        self.u32_at(b, o) as i32
    }
    fn i64_at(self, b: &[u8], o: usize) -> i64 {
        self.u64_at(b, o) as i64
    }
    fn f64_at(self, b: &[u8], o: usize) -> f64 {
        f64::from_bits(self.u64_at(b, o))
    }
    /// A float of `w` bytes (4 or 8).
    fn float_at(self, b: &[u8], o: usize, w: usize) -> f64 {
        if w == 4 {
            f64::from(f32::from_bits(self.u32_at(b, o)))
        } else {
            self.f64_at(b, o)
        }
    }
}

impl Decode for Endian {
    fn u32_at(self, b: &[u8], o: usize) -> u32 {
        let mut a = [0; 4];
        a.copy_from_slice(&b[o..o + 4]);
        match self {
            Endian::Little => u32::from_le_bytes(a),
            Endian::Big => u32::from_be_bytes(a),
        }
    }

    fn u64_at(self, b: &[u8], o: usize) -> u64 {
        let mut a = [0; 8];
        a.copy_from_slice(&b[o..o + 8]);
        match self {
            Endian::Little => u64::from_le_bytes(a),
            Endian::Big => u64::from_be_bytes(a),
        }
    }
}

fn not_catalogue(detail: String) -> SnapshotError {
    SnapshotError::NotCatalogue(detail)
}

/// Format and byte order from the first marker: 80 (the header, format 1) or 8 (a label,
/// format 2); a snapshot's 256 is named as such.
fn detect(first: [u8; 4]) -> Result<(Format, Endian), SnapshotError> {
    match (u32::from_le_bytes(first), u32::from_be_bytes(first)) {
        (80, _) => Ok((Format::One, Endian::Little)),
        (_, 80) => Ok((Format::One, Endian::Big)),
        (8, _) => Ok((Format::Two, Endian::Little)),
        (_, 8) => Ok((Format::Two, Endian::Big)),
        (256, _) | (_, 256) => Err(not_catalogue(
            "the first record holds 256 bytes, a snapshot header; a catalogue's holds 80"
                .to_string(),
        )),
        (le, _) => Err(not_catalogue(format!(
            "first record marker is {le} (little-endian), expected 80 (format 1) or 8 (format 2)"
        ))),
    }
}

/// Locates the header record and checks its size.
fn header_span<R: Read + Seek>(
    s: &mut Stream<'_, R>,
) -> Result<(Format, Endian, Span), SnapshotError> {
    if s.len < 4 {
        return Err(not_catalogue(format!(
            "stream holds {} bytes, too short for a record marker",
            s.len
        )));
    }
    let mut first = [0; 4];
    s.read_at(0, &mut first, "HEAD")?;
    let (format, endian) = detect(first)?;
    let head_at = match format {
        Format::One => 0,
        Format::Two => label_record(s, 0, "HEAD label", endian)?.1,
    };
    let head = s.record(head_at, "HEAD", endian, |_| Ok(()))?;
    if head.payload != HEADER_BYTES {
        return Err(not_catalogue(if head.payload == 256 {
            format!(
                "the header record at byte {head_at} holds 256 bytes, a snapshot header; a \
                 catalogue's holds 80"
            )
        } else {
            format!(
                "the header record at byte {head_at} holds {} bytes, a catalogue's holds 80",
                head.payload
            )
        }));
    }
    Ok((format, endian, head))
}

/// Reads the format-2 label record at `offset`: returns the size it announces for the next
/// record (markers included) and where that record starts. The label text is not used.
fn label_record<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    offset: u64,
    block: &str,
    e: Endian,
) -> Result<(u64, u64), SnapshotError> {
    let label = s.record(offset, block, e, |_| Ok(()))?;
    if label.payload != 8 {
        return Err(SnapshotError::Corrupt {
            block: block.to_string(),
            offset,
            detail: format!("label record holds {} bytes, expected 8", label.payload),
        });
    }
    let mut lb = [0u8; 8];
    s.read_at(offset + 4, &mut lb, block)?;
    Ok((u64::from(e.u32_at(&lb, 4)), label.end()))
}

/// Whether a stream starts as a catalogue does: a record marker of 80 (format 1), or a
/// format-2 label record followed by one, in either byte order. Nothing past the markers is
/// read, so a catalogue damaged further on still counts (and reading it says what is wrong),
/// while a snapshot (256) or anything else does not.
///
/// # Errors
/// [`SnapshotError::Io`] when the stream fails.
pub fn starts_as_catalogue<R: Read + Seek>(r: &mut R) -> Result<bool, SnapshotError> {
    let mut s = Stream::new(r)?;
    let mut first = [0; 4];
    if s.read_at(0, &mut first, "HEAD").is_err() {
        return Ok(false);
    }
    let is = |b: [u8; 4], v: u32| u32::from_le_bytes(b) == v || u32::from_be_bytes(b) == v;
    if is(first, 80) {
        return Ok(true);
    }
    let mut head = [0; 4];
    Ok(is(first, 8) && s.read_at(16, &mut head, "HEAD").is_ok() && is(head, 80))
}

/// Reads a catalogue file's header alone (and its layout's format and byte order).
///
/// # Errors
/// [`SnapshotError::NotCatalogue`] when the file does not start with an 80-byte header record
/// (directly or after a format-2 label); truncation, a corrupt marker or impossible header values
/// otherwise.
pub fn read_catalogue_header<R: Read + Seek>(
    r: &mut R,
) -> Result<(CatalogueHeader, Format, Endian), SnapshotError> {
    let mut s = Stream::new(r)?;
    let (format, endian, head) = header_span(&mut s)?;
    let header = decode_header(&mut s, head, endian)?;
    Ok((header, format, endian))
}

fn decode_header<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    head: Span,
    e: Endian,
) -> Result<CatalogueHeader, SnapshotError> {
    let mut hb = [0u8; HEADER_BYTES as usize];
    s.read_at(head.offset + 4, &mut hb, "HEAD")?;
    let header = CatalogueHeader::decode(&hb, e)?;
    header.validate()?;
    Ok(header)
}

/// Every data record after the header, in file order, markers (and format-2 labels) checked.
fn data_records<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    format: Format,
    e: Endian,
    head: Span,
) -> Result<Vec<Span>, SnapshotError> {
    let mut out: Vec<Span> = Vec::new();
    let mut offset = head.end();
    while offset < s.len {
        // The errors print "block {name}" and the byte offset themselves.
        let name = (out.len() + 1).to_string();
        let span = match format {
            Format::One => s.record(offset, &name, e, |_| Ok(()))?,
            Format::Two => {
                let (announced, at) = label_record(s, offset, &format!("label of {name}"), e)?;
                let span = s.record(at, &name, e, |_| Ok(()))?;
                if span.payload + 8 != announced {
                    return Err(SnapshotError::Corrupt {
                        block: name,
                        offset,
                        detail: format!(
                            "label says the record spans {announced} bytes, its marker says {} + 8",
                            span.payload
                        ),
                    });
                }
                span
            }
        };
        offset = span.end();
        out.push(span);
    }
    Ok(out)
}

/// The first six group blocks: name and fixed bytes per object (0: sized by the float width).
const GROUP_FIELDS: [(&str, u64); 6] = [
    ("GroupLen", 4),
    ("GroupMass", 0),
    ("GroupPos", 0),
    ("GroupVel", 0),
    ("GroupLenType", 24),
    ("GroupOffsetType", 48),
];

/// The first eight subhalo blocks: name, fixed bytes per object, floats per object.
const SUBHALO_FIELDS: [(&str, u64, u64); 8] = [
    ("SubhaloGroupNr", 8, 0),
    ("SubhaloRankInGr", 4, 0),
    ("SubhaloLen", 4, 0),
    ("SubhaloMass", 0, 1),
    ("SubhaloPos", 0, 3),
    ("SubhaloVel", 0, 3),
    ("SubhaloLenType", 24, 0),
    ("SubhaloOffsetType", 48, 0),
];

/// Whether the blocks from `k` on start the subhalo section for `s` subhaloes of float width `w`.
fn subhaloes_at(blocks: &[Span], k: usize, s: u64, w: u64) -> bool {
    blocks.len() >= k + SUBHALO_FIELDS.len()
        && SUBHALO_FIELDS
            .iter()
            .zip(&blocks[k..])
            .all(|(&(_, fixed, floats), b)| b.payload == s.saturating_mul(fixed + floats * w))
}

/// Reads one catalogue file: its objects and header, every record located and size-checked
/// before any is read, then every object checked by [`check_part`].
///
/// # Errors
/// [`SnapshotError::NotCatalogue`] for a file that is not a catalogue (a snapshot among them);
/// truncation, corrupt markers, blocks of the wrong size, missing blocks and impossible values,
/// naming the block and the byte offset of its record.
pub fn read_catalogue<R: Read + Seek>(r: &mut R) -> Result<CataloguePart, SnapshotError> {
    let mut s = Stream::new(r)?;
    let (format, e, head) = header_span(&mut s)?;
    let h = decode_header(&mut s, head, e)?;
    let blocks = data_records(&mut s, format, e, head)?;
    let missing = |block: &str| SnapshotError::MissingBlock {
        block: block.to_string(),
        offset: s.len,
    };
    let corrupt = |block: &str, span: Span, detail: String| SnapshotError::Corrupt {
        block: block.to_string(),
        offset: span.offset,
        detail,
    };
    let ng = h.n_groups;
    let ns = h.n_subhaloes;
    let mut w: Option<u64> = None;
    let first_free = if ng > 0 {
        if blocks.len() < GROUP_FIELDS.len() {
            return Err(missing(GROUP_FIELDS[blocks.len()].0));
        }
        let mass = blocks[1];
        let width = match mass.payload.checked_div(ng) {
            Some(k @ (4 | 8)) if k * ng == mass.payload => k,
            _ => {
                return Err(corrupt(
                    "GroupMass",
                    mass,
                    format!(
                        "holds {} bytes, expected {} or {} for {ng} groups",
                        mass.payload,
                        ng.saturating_mul(4),
                        ng.saturating_mul(8)
                    ),
                ));
            }
        };
        w = Some(width);
        for (&(name, fixed), (i, b)) in GROUP_FIELDS.iter().zip(blocks.iter().enumerate()) {
            let per = match i {
                1 => width,
                2 | 3 => 3 * width,
                _ => fixed,
            };
            if b.payload != ng.saturating_mul(per) {
                return Err(corrupt(
                    name,
                    *b,
                    format!(
                        "holds {} bytes, expected {} ({ng} groups × {per} bytes)",
                        b.payload,
                        ng.saturating_mul(per)
                    ),
                ));
            }
        }
        GROUP_FIELDS.len()
    } else {
        0
    };
    let sub_at = if ns > 0 {
        let mut found = None;
        for k in first_free..blocks.len() {
            let widths: &[u64] = match w {
                Some(ref x) => std::slice::from_ref(x),
                None => &[4, 8],
            };
            if let Some(&width) = widths.iter().find(|&&x| subhaloes_at(&blocks, k, ns, x)) {
                found = Some((k, width));
                break;
            }
            // Every block before the subhaloes is a group field.
            let b = blocks[k];
            let group_sized = if ng > 0 {
                b.payload % ng == 0
            } else {
                b.payload == 0
            };
            if !group_sized {
                return Err(corrupt(
                    &(k + 1).to_string(),
                    b,
                    format!(
                        "holds {} bytes: neither a group field ({ng} groups) nor the start of \
                         the subhaloes ({ns} × 8 bytes of SubhaloGroupNr, then RankInGr, Len, \
                         Mass, Pos, Vel, LenType, OffsetType)",
                        b.payload
                    ),
                ));
            }
        }
        let Some((k, width)) = found else {
            return Err(missing("SubhaloGroupNr"));
        };
        w = Some(width);
        Some(k)
    } else {
        None
    };
    let w = w.unwrap_or(4);
    let wu = w as usize;

    let mut read = |i: usize, name: &'static str| -> Result<Field, SnapshotError> {
        Ok(Field {
            name,
            span: blocks[i],
            bytes: s.payload(blocks[i], name)?,
        })
    };
    let mut groups = Vec::new();
    if ng > 0 {
        let f = [
            read(0, "GroupLen")?,
            read(1, "GroupMass")?,
            read(2, "GroupPos")?,
            read(4, "GroupLenType")?,
            read(5, "GroupOffsetType")?,
        ];
        groups = decode_objects(e, wu, ng as usize, &f, None)?;
    }
    let mut subhaloes = Vec::new();
    if let Some(k) = sub_at {
        let f = [
            read(k + 2, "SubhaloLen")?,
            read(k + 3, "SubhaloMass")?,
            read(k + 4, "SubhaloPos")?,
            read(k + 6, "SubhaloLenType")?,
            read(k + 7, "SubhaloOffsetType")?,
        ];
        let nr = read(k, "SubhaloGroupNr")?;
        subhaloes = decode_objects(e, wu, ns as usize, &f, Some(&nr))?;
    }
    let layout = CatalogueLayout {
        format,
        endian: e,
        float_bytes: w as u8,
    };
    let part = h.into_part(groups, subhaloes, Some(layout));
    check_part(&part).map_err(|f| {
        let block = match f.field {
            "GroupLen" | "GroupLenType" | "GroupOffsetType" | "GroupPos" | "GroupMass" => {
                GROUP_FIELDS.iter().position(|(n, _)| *n == f.field)
            }
            other => SUBHALO_FIELDS
                .iter()
                .position(|(n, _, _)| *n == other)
                .and_then(|i| sub_at.map(|k| k + i)),
        };
        SnapshotError::Corrupt {
            block: f.field.to_string(),
            offset: block.map_or(head.offset, |i| blocks[i].offset),
            detail: match f.index {
                Some(i) => format!("object {i}: {}", f.detail),
                None => f.detail,
            },
        }
    })?;
    Ok(part)
}

/// One block's bytes, with its name and record for messages.
struct Field {
    name: &'static str,
    span: Span,
    bytes: Vec<u8>,
}

impl Field {
    fn corrupt(&self, i: usize, detail: String) -> SnapshotError {
        SnapshotError::Corrupt {
            block: self.name.to_string(),
            offset: self.span.offset,
            detail: format!("object {i}: {detail}"),
        }
    }
}

/// Objects from their blocks (sizes already checked): `f` holds Len, Mass, Pos, LenType and
/// OffsetType. Negative values are refused here, where the signed value is at hand, and each
/// length is checked against the sum of its per-type lengths (which alone are kept).
fn decode_objects(
    e: Endian,
    w: usize,
    n: usize,
    f: &[Field; 5],
    group_nr: Option<&Field>,
) -> Result<Vec<CatalogueObject>, SnapshotError> {
    let [len, mass, pos, len_type, offset_type] = f;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let l = e.i32_at(&len.bytes, 4 * i);
        if l < 0 {
            return Err(len.corrupt(i, format!("negative length {l}")));
        }
        let mut lt = [0u64; 6];
        let mut ot = [0u64; 6];
        for t in 0..6 {
            let x = e.i32_at(&len_type.bytes, 24 * i + 4 * t);
            lt[t] = u64::try_from(x)
                .map_err(|_| len_type.corrupt(i, format!("type {t}: negative length {x}")))?;
            let y = e.i64_at(&offset_type.bytes, 48 * i + 8 * t);
            ot[t] = u64::try_from(y)
                .map_err(|_| offset_type.corrupt(i, format!("type {t}: negative offset {y}")))?;
        }
        let sum: u64 = lt.iter().sum();
        if sum != l as u64 {
            return Err(len_type.corrupt(
                i,
                format!(
                    "the lengths per type {lt:?} sum to {sum}, {} says {l}",
                    len.name
                ),
            ));
        }
        let group = match group_nr {
            Some(nr) => {
                let g = e.i64_at(&nr.bytes, 8 * i);
                Some(u64::try_from(g).map_err(|_| nr.corrupt(i, format!("negative group {g}")))?)
            }
            None => None,
        };
        out.push(CatalogueObject {
            len_type: lt,
            offset_type: ot,
            pos: std::array::from_fn(|c| e.float_at(&pos.bytes, (3 * i + c) * w, w)),
            mass: e.float_at(&mass.bytes, i * w, w),
            group,
        });
    }
    Ok(out)
}

/// The checks every part gets, whatever its container: this file's counts, positions and masses
/// finite, every type range `offset..offset + len` within the catalogue's IDs (the particles in
/// groups come first in the group-ordered snapshot), a subhalo's group among the total, and the
/// groups' lengths adding up to this file's IDs.
///
/// # Errors
/// The first fault, naming the field and the object.
pub fn check_part(p: &CataloguePart) -> Result<(), ObjectFault> {
    let c = &p.catalogue;
    let fault = |field: &'static str, index: usize, detail: String| {
        Err(ObjectFault {
            field,
            index: Some(index),
            detail,
        })
    };
    for (objects, kind) in [(&c.groups, "Group"), (&c.subhaloes, "Subhalo")] {
        let (pos_f, mass_f, off_f) = if kind == "Group" {
            ("GroupPos", "GroupMass", "GroupOffsetType")
        } else {
            ("SubhaloPos", "SubhaloMass", "SubhaloOffsetType")
        };
        for (i, o) in objects.iter().enumerate() {
            if !o.pos.iter().all(|x| x.is_finite()) {
                return fault(pos_f, i, format!("position {:?} is not finite", o.pos));
            }
            if !(o.mass.is_finite() && o.mass >= 0.0) {
                return fault(mass_f, i, format!("mass {} is not finite and >= 0", o.mass));
            }
            for t in 0..6 {
                let end = o.offset_type[t].checked_add(o.len_type[t]);
                if end.is_none_or(|e| e > p.n_ids_total) {
                    return fault(
                        off_f,
                        i,
                        format!(
                            "type {t}: particles {}..{} lie beyond the catalogue's {} IDs",
                            o.offset_type[t],
                            o.offset_type[t].saturating_add(o.len_type[t]),
                            p.n_ids_total
                        ),
                    );
                }
            }
            match (kind, o.group) {
                ("Subhalo", Some(g)) if g >= p.n_groups_total => {
                    return fault(
                        "SubhaloGroupNr",
                        i,
                        format!("group {g}, but the catalogue has {}", p.n_groups_total),
                    );
                }
                ("Subhalo", None) => {
                    return fault("SubhaloGroupNr", i, "no group number".to_string());
                }
                _ => {}
            }
        }
    }
    let total: u64 = c.groups.iter().flat_map(|g| g.len_type).sum();
    if total != p.n_ids {
        return Err(ObjectFault {
            field: "GroupLen",
            index: None,
            detail: format!(
                "the file's groups hold {total} particles, its header says Nids = {}",
                p.n_ids
            ),
        });
    }
    Ok(())
}

/// Joins the parts of a multi-file catalogue, given in file order (one part: a single file,
/// checked the same way). Offsets and group numbers are global in GADGET-4 and kept as read.
///
/// # Errors
/// [`SnapshotError::Inconsistent`] when the number of parts is not the files' count, the parts
/// are of different outputs or layouts, or their counts do not add up to the totals.
pub fn combine_catalogues(parts: Vec<CataloguePart>) -> Result<CataloguePart, SnapshotError> {
    let bad = |m: String| Err(SnapshotError::Inconsistent(m));
    let Some(first) = parts.first() else {
        return bad("a catalogue needs at least one part".to_string());
    };
    let n = parts.len();
    let c0 = &first.catalogue;
    let mut out = CataloguePart {
        catalogue: GroupCatalogue {
            groups: Vec::new(),
            subhaloes: Vec::new(),
            ..c0.clone()
        },
        layout: first.layout,
        num_files: first.num_files,
        n_groups_total: first.n_groups_total,
        n_subhaloes_total: first.n_subhaloes_total,
        n_ids_total: first.n_ids_total,
        n_ids: 0,
    };
    for (i, p) in parts.into_iter().enumerate() {
        if p.num_files as usize != n {
            return bad(format!(
                "part {i} says the catalogue has {} files, {n} were given",
                p.num_files
            ));
        }
        let c = &p.catalogue;
        if (c.scale_factor, c.redshift, c.box_size)
            != (
                out.catalogue.scale_factor,
                out.catalogue.redshift,
                out.catalogue.box_size,
            )
        {
            return bad(format!(
                "part {i} is of a = {}, z = {}, box {}; part 0 of a = {}, z = {}, box {}",
                c.scale_factor,
                c.redshift,
                c.box_size,
                out.catalogue.scale_factor,
                out.catalogue.redshift,
                out.catalogue.box_size
            ));
        }
        let totals = (p.n_groups_total, p.n_subhaloes_total, p.n_ids_total);
        if totals != (out.n_groups_total, out.n_subhaloes_total, out.n_ids_total) {
            return bad(format!(
                "part {i} gives totals (groups, subhaloes, IDs) {totals:?}, part 0 {:?}",
                (out.n_groups_total, out.n_subhaloes_total, out.n_ids_total)
            ));
        }
        if let (Some(a), Some(b)) = (p.layout, out.layout)
            && (a.format, a.endian) != (b.format, b.endian)
        {
            return bad(format!(
                "part {i} is format {:?} {:?}-endian, part 0 format {:?} {:?}-endian",
                a.format, a.endian, b.format, b.endian
            ));
        }
        if p.layout.is_some() != out.layout.is_some() {
            return bad(format!(
                "part {i} and part 0 are not in the same container (binary and HDF5)"
            ));
        }
        out.n_ids += p.n_ids;
        let CataloguePart { catalogue, .. } = p;
        out.catalogue.groups.extend(catalogue.groups);
        out.catalogue.subhaloes.extend(catalogue.subhaloes);
    }
    let c = &out.catalogue;
    // SUBFIND splits each FoF group, so a subhalo's particles are some of its group's.
    for (i, sub) in c.subhaloes.iter().enumerate() {
        let g = sub.group.unwrap_or(u64::MAX);
        let Some(host) = usize::try_from(g).ok().and_then(|g| c.groups.get(g)) else {
            return bad(format!(
                "subhalo {i} belongs to group {g}, but there are {} groups",
                c.groups.len()
            ));
        };
        for t in 0..6 {
            let end = |o: &CatalogueObject| o.offset_type[t].saturating_add(o.len_type[t]);
            let (a, b) = (sub.offset_type[t], end(sub));
            let (lo, hi) = (host.offset_type[t], end(host));
            if sub.len_type[t] > 0 && (a < lo || b > hi) {
                return bad(format!(
                    "subhalo {i}: particles {a}..{b} of type {t} are not within those of its \
                     group {g} ({lo}..{hi})"
                ));
            }
        }
    }
    for (what, got, want) in [
        ("groups", c.groups.len() as u64, out.n_groups_total),
        ("subhaloes", c.subhaloes.len() as u64, out.n_subhaloes_total),
        ("IDs", out.n_ids, out.n_ids_total),
    ] {
        if got != want {
            return bad(format!(
                "the {n} file(s) hold {got} {what}, the header's total is {want}"
            ));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    /// Writes small catalogues: a header and blocks, in either format, byte order and width.
    struct Builder {
        e: Endian,
        format2: bool,
        w: usize,
    }

    impl Builder {
        fn i32s(&self, v: &[i32]) -> Vec<u8> {
            v.iter()
                .flat_map(|x| match self.e {
                    Endian::Little => x.to_le_bytes(),
                    Endian::Big => x.to_be_bytes(),
                })
                .collect()
        }

        fn i64s(&self, v: &[i64]) -> Vec<u8> {
            v.iter()
                .flat_map(|x| match self.e {
                    Endian::Little => x.to_le_bytes(),
                    Endian::Big => x.to_be_bytes(),
                })
                .collect()
        }

        fn floats(&self, v: &[f64]) -> Vec<u8> {
            let mut out = Vec::new();
            for &x in v {
                if self.w == 4 {
                    out.extend(self.i32s(&[(x as f32).to_bits() as i32]));
                } else {
                    out.extend(self.i64s(&[x.to_bits() as i64]));
                }
            }
            out
        }

        fn record(&self, out: &mut Vec<u8>, payload: &[u8]) {
            if self.format2 {
                let mut label = b"BLCK".to_vec();
                label.extend(self.i32s(&[payload.len() as i32 + 8]));
                out.extend(self.i32s(&[8]));
                out.extend(&label);
                out.extend(self.i32s(&[8]));
            }
            out.extend(self.i32s(&[payload.len() as i32]));
            out.extend(payload);
            out.extend(self.i32s(&[payload.len() as i32]));
        }

        fn file(&self, counts: [i64; 6], num_files: i32, blocks: &[Vec<u8>]) -> Vec<u8> {
            let mut head = self.i64s(&counts);
            head.extend(self.i32s(&[num_files, 0]));
            head.extend(self.i64s(&[1f64.to_bits() as i64, 0, 10_000f64.to_bits() as i64]));
            let mut out = Vec::new();
            self.record(&mut out, &head);
            for b in blocks {
                self.record(&mut out, b);
            }
            out
        }

        /// Two groups (lengths 30 and 20, type 1), `ns` subhaloes of group 0, with the SO and
        /// SUBFIND group blocks between.
        fn sample(&self, ns: usize) -> Vec<u8> {
            let g = [30i32, 20];
            let lt = [0, 30, 0, 0, 0, 0, 0, 20, 0, 0, 0, 0];
            let ot = [0, 0, 0, 0, 0, 0, 0, 30, 0, 0, 0, 0];
            let mut blocks = vec![
                self.i32s(&g),
                self.floats(&[3.0, 2.0]),
                self.floats(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
                self.floats(&[0.0; 6]),
                self.i32s(&lt),
                self.i64s(&ot),
                self.floats(&[0.0; 12]),
                self.floats(&[1.0; 2]),
                self.i32s(&[ns as i32, 0]),
                self.i64s(&[0, -1]),
            ];
            if ns > 0 {
                let lens: Vec<i32> = (0..ns).map(|i| 10 - i as i32).collect();
                let mut slt = Vec::new();
                let mut sot = Vec::new();
                let mut start = 0;
                for &l in &lens {
                    slt.extend([0, l, 0, 0, 0, 0]);
                    sot.extend([0, start, 0, 0, 0, 0]);
                    start += i64::from(l);
                }
                blocks.extend([
                    self.i64s(&vec![0; ns]),
                    self.i32s(&(0..ns as i32).collect::<Vec<_>>()),
                    self.i32s(&lens),
                    self.floats(&vec![0.5; ns]),
                    self.floats(&vec![7.0; 3 * ns]),
                    self.floats(&vec![0.0; 3 * ns]),
                    self.i32s(&slt),
                    self.i64s(&sot),
                    self.floats(&vec![0.0; 6 * ns]),
                ]);
            }
            self.file([2, ns as i64, 50, 2, ns as i64, 50], 1, &blocks)
        }
    }

    const LE4: Builder = Builder {
        e: Endian::Little,
        format2: false,
        w: 4,
    };

    fn read(bytes: &[u8]) -> Result<CataloguePart, SnapshotError> {
        read_catalogue(&mut Cursor::new(bytes))
    }

    #[test]
    fn reads_groups_and_subhaloes_in_every_layout() {
        let want = read(&LE4.sample(1)).expect("sample");
        let c = &want.catalogue;
        assert_eq!(c.groups.len(), 2);
        assert_eq!(c.groups[1].len_type[1], 20);
        assert_eq!(c.groups[1].offset_type[1], 30);
        assert_eq!(c.groups[1].pos, [4.0, 5.0, 6.0]);
        assert_eq!((c.groups[0].mass, c.groups[0].group), (3.0, None));
        assert_eq!(c.subhaloes.len(), 1);
        assert_eq!(c.subhaloes[0].group, Some(0));
        assert_eq!(c.subhaloes[0].len_type[1], 10);
        assert_eq!((c.box_size, c.scale_factor), (10_000.0, 1.0));
        for (e, format2, w) in [
            (Endian::Big, false, 4),
            (Endian::Little, true, 8),
            (Endian::Big, true, 8),
        ] {
            let got = read(&Builder { e, format2, w }.sample(1)).expect("layout");
            assert_eq!(got.catalogue, want.catalogue, "{e:?} {format2} {w}");
            let l = got.layout.unwrap();
            assert_eq!((l.endian, l.float_bytes), (e, w as u8));
            assert_eq!(l.format == Format::Two, format2);
        }
    }

    #[test]
    fn as_many_subhaloes_as_groups_and_none() {
        let two = read(&LE4.sample(2)).expect("Ngroups == Nsubhalos");
        assert_eq!(two.catalogue.subhaloes.len(), 2);
        assert_eq!(two.catalogue.subhaloes[1].offset_type[1], 10);
        let none = read(&LE4.sample(0)).expect("no subhaloes");
        assert!(none.catalogue.subhaloes.is_empty());
    }

    #[test]
    fn a_file_without_groups_has_no_group_blocks() {
        let b = Builder {
            e: Endian::Little,
            format2: false,
            w: 8,
        };
        let empty = read(&b.file([0, 0, 0, 2, 1, 50], 2, &[])).expect("header only");
        assert!(empty.catalogue.groups.is_empty());
        assert_eq!((empty.num_files, empty.n_groups_total), (2, 2));
        // Subhaloes right after the header; the float width comes from them.
        let blocks = [
            b.i64s(&[1]),
            b.i32s(&[0]),
            b.i32s(&[5]),
            b.floats(&[0.5]),
            b.floats(&[1.0, 2.0, 3.0]),
            b.floats(&[0.0; 3]),
            b.i32s(&[0, 5, 0, 0, 0, 0]),
            b.i64s(&[0, 30, 0, 0, 0, 0]),
        ];
        let p = read(&b.file([0, 1, 0, 2, 1, 50], 2, &blocks)).expect("subhaloes only");
        assert_eq!(p.catalogue.subhaloes[0].pos, [1.0, 2.0, 3.0]);
        assert_eq!(p.layout.unwrap().float_bytes, 8);
    }

    #[test]
    fn every_truncation_and_a_bad_marker_are_errors() {
        let bytes = Builder {
            e: Endian::Big,
            format2: true,
            w: 4,
        }
        .sample(1);
        // Every cut but the one that drops just the last block (SubhaloMassType, 6 floats with
        // its label), which leaves a whole file: format 1 and 2 cannot tell.
        let last = 16 + 8 + 24;
        for n in (0..bytes.len()).filter(|&n| n != bytes.len() - last) {
            assert!(read(&bytes[..n]).is_err(), "{n} bytes");
        }
        read(&bytes[..bytes.len() - last]).expect("cut after a whole block");
        let mut bad = LE4.sample(1);
        bad[88 + 4 + 8] ^= 1; // GroupLen's trailing marker
        let msg = read(&bad).unwrap_err().to_string();
        assert!(
            msg.contains("trailing marker") && msg.contains("at byte 88"),
            "{msg}"
        );
        let msg = read(&bad[..200]).unwrap_err().to_string();
        assert!(msg.contains("truncated") || msg.contains("marker"), "{msg}");
    }

    #[test]
    fn a_snapshot_header_is_not_a_catalogue() {
        let mut snap = vec![0u8; 264];
        snap[..4].copy_from_slice(&256u32.to_le_bytes());
        snap[260..].copy_from_slice(&256u32.to_le_bytes());
        let e = read(&snap).unwrap_err();
        assert!(matches!(e, SnapshotError::NotCatalogue(_)), "{e}");
        assert!(e.to_string().contains("snapshot"), "{e}");
        let e = read(b"hello world").unwrap_err();
        assert!(matches!(e, SnapshotError::NotCatalogue(_)), "{e}");
        let starts = |b: &[u8]| starts_as_catalogue(&mut Cursor::new(b)).unwrap();
        assert!(!starts(&snap) && !starts(b"hello world") && !starts(b"") && !starts(&snap[..10]));
        let big2 = Builder {
            e: Endian::Big,
            format2: true,
            w: 4,
        }
        .sample(1);
        assert!(starts(&LE4.sample(1)[..6]) && starts(&big2[..20]) && !starts(&big2[..19]));
    }

    #[test]
    fn bad_values_name_the_block() {
        let b = LE4;
        let base = |lens: [i32; 2], lt: [i32; 12], ot: [i64; 12], masses: usize| {
            b.file(
                [2, 0, 50, 2, 0, 50],
                1,
                &[
                    b.i32s(&lens),
                    b.floats(&vec![1.0; masses]),
                    b.floats(&[0.0; 6]),
                    b.floats(&[0.0; 6]),
                    b.i32s(&lt),
                    b.i64s(&ot),
                ],
            )
        };
        let lt = [0, 30, 0, 0, 0, 0, 0, 20, 0, 0, 0, 0];
        let ot = [0, 0, 0, 0, 0, 0, 0, 30, 0, 0, 0, 0];
        read(&base([30, 20], lt, ot, 2)).expect("good");
        for (bytes, want) in [
            (base([30, 20], lt, ot, 3), "GroupMass"),
            (base([-1, 20], lt, ot, 2), "GroupLen"),
            (base([31, 20], lt, ot, 2), "GroupLenType"),
            (
                base([30, 20], lt, [0, 0, 0, 0, 0, 0, 0, 31, 0, 0, 0, 0], 2),
                "GroupOffsetType",
            ),
            (
                base([30, 20], lt, [0, -5, 0, 0, 0, 0, 0, 30, 0, 0, 0, 0], 2),
                "GroupOffsetType",
            ),
        ] {
            let msg = read(&bytes).unwrap_err().to_string();
            assert!(
                msg.contains(want) && msg.contains("at byte"),
                "{want}: {msg}"
            );
        }
        // Header counts that disagree with the blocks.
        let mut more = base([30, 20], lt, ot, 2);
        more[4] = 3;
        assert!(read(&more).is_err());
        let mut fewer_ids = LE4.sample(0);
        fewer_ids[4 + 16] = 49;
        let msg = read(&fewer_ids).unwrap_err().to_string();
        assert!(
            msg.contains("GroupLen") && msg.contains("Nids = 49"),
            "{msg}"
        );
    }

    #[test]
    fn parts_combine_and_must_agree() {
        let b = LE4;
        let part = |g: i32, first: i64, this: [i64; 3]| {
            b.file(
                [this[0], this[1], this[2], 2, 0, 50],
                2,
                &[
                    b.i32s(&[g]),
                    b.floats(&[1.0]),
                    b.floats(&[0.0; 3]),
                    b.floats(&[0.0; 3]),
                    b.i32s(&[0, g, 0, 0, 0, 0]),
                    b.i64s(&[0, first, 0, 0, 0, 0]),
                ],
            )
        };
        let p0 = read(&part(30, 0, [1, 0, 30])).unwrap();
        let p1 = read(&part(20, 30, [1, 0, 20])).unwrap();
        let all = combine_catalogues(vec![p0.clone(), p1.clone()]).expect("combine");
        assert_eq!(all.catalogue.groups.len(), 2);
        assert_eq!(all.catalogue.groups[1].offset_type[1], 30);
        assert_eq!(all.n_ids, 50);
        let e = combine_catalogues(vec![p0.clone()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("2 files"), "{e}");
        let e = combine_catalogues(vec![p0.clone(), p0.clone(), p1.clone()]).unwrap_err();
        assert!(e.to_string().contains("files"), "{e}");
        let e = combine_catalogues(vec![p0.clone(), p0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("IDs"), "{e}");

        // A subhalo outside its group.
        let mut one = read(&LE4.sample(1)).unwrap();
        combine_catalogues(vec![one.clone()]).expect("inside");
        one.catalogue.subhaloes[0].offset_type[1] = 25;
        let e = combine_catalogues(vec![one]).unwrap_err().to_string();
        assert!(e.contains("subhalo 0") && e.contains("group 0"), "{e}");
    }
}
