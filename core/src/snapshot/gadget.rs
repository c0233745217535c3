//! Classic binary Gadget snapshots: format 1 (Fortran records) and format 2 (8-byte block
//! labels before each record), either endianness, 32/64-bit IDs, single/double precision.
//!
//! Values here are in the file's own units (Gadget: kpc/h, 1e10 M☉/h, u = v_pec/√a); see
//! [`super::Snapshot`] for the conversion to internal units.

use std::io::{Read, Seek, Write};

use rayon::prelude::*;

use super::SnapshotError;
use super::records::{Span, Stream};
use super::values;

/// Gadget file variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Format {
    /// Fortran unformatted records, blocks in the fixed order HEAD, POS, VEL, ID, MASS.
    One,
    /// Each record preceded by an 8-byte-payload record holding a 4-character label and the
    /// size of the following record.
    Two,
}

/// Byte order of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    /// Little-endian.
    Little,
    /// Big-endian.
    Big,
}

/// How a file is laid out on disk (detected on read, chosen on write).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Layout {
    /// Format 1 or 2.
    pub format: Format,
    /// Byte order.
    pub endian: Endian,
    /// Bytes per float of POS, VEL and MASS: 4 or 8.
    pub float_bytes: u8,
    /// Bytes per particle ID: 4 or 8.
    pub id_bytes: u8,
}

/// The 256-byte Gadget header, decoded.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Header {
    /// Particles of each type in this file.
    pub npart: [u32; 6],
    /// Mass of each type (file units); 0 means the masses are in the MASS block.
    pub mass: [f64; 6],
    /// Scale factor a.
    pub time: f64,
    /// Redshift.
    pub redshift: f64,
    /// Star-formation flag.
    pub flag_sfr: i32,
    /// Feedback flag.
    pub flag_feedback: i32,
    /// Particle totals over all files, low and high 32-bit words combined.
    pub npart_total: [u64; 6],
    /// Cooling flag.
    pub flag_cooling: i32,
    /// Number of files in a multi-file snapshot.
    pub num_files: i32,
    /// Box side (file length units).
    pub box_size: f64,
    /// Ω_m.
    pub omega0: f64,
    /// Ω_Λ.
    pub omega_lambda: f64,
    /// h.
    pub hubble_param: f64,
    /// The remaining 96 bytes (bytes 160–255), raw in the file's byte order and kept verbatim so
    /// that a rewrite is exact (GADGET-4 stores a double at 160–167 and int64 totals at 208–255).
    /// Bytes 8–31 of the tail (header bytes 168–191, the high words of the totals) are decoded
    /// into `npart_total` and read as zeros here; [`Header::encode`] writes them from there.
    #[serde(skip)]
    pub tail: Vec<u8>,
}

/// One file of a Gadget snapshot, all particle types in file order (type 0 first), file units.
#[derive(Debug, Clone, PartialEq)]
pub struct GadgetFile {
    /// Decoded header.
    pub header: Header,
    /// Positions, `sum(npart)` entries.
    pub pos: Vec<[f64; 3]>,
    /// Velocities (Gadget's u = v_pec/√a for cosmological runs).
    pub vel: Vec<[f64; 3]>,
    /// Particle IDs.
    pub ids: Vec<u64>,
    /// Per-particle masses of the types whose header mass is 0, in file order; empty when the
    /// mass table covers every type present.
    pub masses: Vec<f64>,
}

/// Size of the Gadget header record's payload.
pub const HEADER_BYTES: usize = 256;

/// Size of [`Header::tail`]: header bytes 160–255.
pub const TAIL_BYTES: usize = HEADER_BYTES - TAIL_START;

/// Where [`Header::tail`] starts in the header.
const TAIL_START: usize = 160;

/// Where the high words of the particle totals sit, relative to the tail.
const HIGH_WORDS_IN_TAIL: usize = 168 - TAIL_START;

/// Smallest number of bytes one particle can occupy (f32 POS and VEL, 32-bit ID), used to tell
/// absurd header counts from a corrupt POS record. (Nothing is ever allocated from a count: only
/// from record sizes already checked against the stream length.)
const MIN_BYTES_PER_PARTICLE: u64 = 3 * 4 + 3 * 4 + 4;

impl Endian {
    #[inline]
    pub(crate) fn u32(self, b: [u8; 4]) -> u32 {
        match self {
            Endian::Little => u32::from_le_bytes(b),
            Endian::Big => u32::from_be_bytes(b),
        }
    }

    fn u32_bytes(self, v: u32) -> [u8; 4] {
        match self {
            Endian::Little => v.to_le_bytes(),
            Endian::Big => v.to_be_bytes(),
        }
    }

    #[inline]
    fn u64(self, b: [u8; 8]) -> u64 {
        match self {
            Endian::Little => u64::from_le_bytes(b),
            Endian::Big => u64::from_be_bytes(b),
        }
    }

    fn u64_bytes(self, v: u64) -> [u8; 8] {
        match self {
            Endian::Little => v.to_le_bytes(),
            Endian::Big => v.to_be_bytes(),
        }
    }
}

#[inline]
fn arr4(b: &[u8], o: usize) -> [u8; 4] {
    let mut a = [0; 4];
    a.copy_from_slice(&b[o..o + 4]);
    a
}

#[inline]
fn arr8(b: &[u8], o: usize) -> [u8; 8] {
    let mut a = [0; 8];
    a.copy_from_slice(&b[o..o + 8]);
    a
}

impl Header {
    /// Decodes the 256-byte header payload.
    pub fn decode(bytes: &[u8; HEADER_BYTES], endian: Endian) -> Header {
        let u32_at = |o: usize| endian.u32(arr4(bytes, o));
        let i32_at = |o: usize| u32_at(o) as i32;
        let f64_at = |o: usize| f64::from_bits(endian.u64(arr8(bytes, o)));
        let npart = std::array::from_fn(|t| u32_at(4 * t));
        let mass = std::array::from_fn(|t| f64_at(24 + 8 * t));
        let npart_total = std::array::from_fn(|t| {
            u64::from(u32_at(96 + 4 * t)) | (u64::from(u32_at(168 + 4 * t)) << 32)
        });
        // The high words live in `npart_total`; zeroing them in the tail keeps every header byte
        // in exactly one field, so a header built with a zero tail survives a round trip.
        let mut tail = bytes[TAIL_START..].to_vec();
        tail[HIGH_WORDS_IN_TAIL..HIGH_WORDS_IN_TAIL + 24].fill(0);
        Header {
            npart,
            mass,
            time: f64_at(72),
            redshift: f64_at(80),
            flag_sfr: i32_at(88),
            flag_feedback: i32_at(92),
            npart_total,
            flag_cooling: i32_at(120),
            num_files: i32_at(124),
            box_size: f64_at(128),
            omega0: f64_at(136),
            omega_lambda: f64_at(144),
            hubble_param: f64_at(152),
            tail,
        }
    }

    /// Encodes the header as its 256-byte payload. The tail is written verbatim except for
    /// bytes 168–191, which always hold the high words of `npart_total` (whatever the tail has
    /// there is ignored); a tail shorter than [`TAIL_BYTES`] is padded with zeros.
    ///
    /// # Errors
    /// [`SnapshotError::Invalid`] when the tail is longer than [`TAIL_BYTES`].
    pub fn encode(&self, endian: Endian) -> Result<[u8; HEADER_BYTES], SnapshotError> {
        if self.tail.len() > TAIL_BYTES {
            return Err(SnapshotError::Invalid(format!(
                "header tail holds {} bytes, at most {TAIL_BYTES} fit",
                self.tail.len()
            )));
        }
        let mut b = [0u8; HEADER_BYTES];
        let mut put = |o: usize, v: &[u8]| b[o..o + v.len()].copy_from_slice(v);
        for t in 0..6 {
            put(4 * t, &endian.u32_bytes(self.npart[t]));
            put(24 + 8 * t, &endian.u64_bytes(self.mass[t].to_bits()));
        }
        put(72, &endian.u64_bytes(self.time.to_bits()));
        put(80, &endian.u64_bytes(self.redshift.to_bits()));
        put(88, &endian.u32_bytes(self.flag_sfr as u32));
        put(92, &endian.u32_bytes(self.flag_feedback as u32));
        put(120, &endian.u32_bytes(self.flag_cooling as u32));
        put(124, &endian.u32_bytes(self.num_files as u32));
        put(128, &endian.u64_bytes(self.box_size.to_bits()));
        put(136, &endian.u64_bytes(self.omega0.to_bits()));
        put(144, &endian.u64_bytes(self.omega_lambda.to_bits()));
        put(152, &endian.u64_bytes(self.hubble_param.to_bits()));
        put(TAIL_START, &self.tail);
        for t in 0..6 {
            let total = self.npart_total[t];
            put(96 + 4 * t, &endian.u32_bytes(total as u32));
            put(
                TAIL_START + HIGH_WORDS_IN_TAIL + 4 * t,
                &endian.u32_bytes((total >> 32) as u32),
            );
        }
        Ok(b)
    }

    /// Particles (all types) in this file.
    pub fn n_in_file(&self) -> u64 {
        self.npart.iter().map(|&n| u64::from(n)).sum()
    }

    /// Entries in the MASS block: the particles of the types whose header mass is 0.
    pub fn n_in_mass_block(&self) -> u64 {
        (0..6)
            .filter(|&t| self.mass[t] == 0.0)
            .map(|t| u64::from(self.npart[t]))
            .sum()
    }

    /// Index of the first particle of each type in this file's arrays, plus the end.
    pub fn type_offsets(&self) -> [usize; 7] {
        let mut off = [0usize; 7];
        for t in 0..6 {
            off[t + 1] = off[t] + self.npart[t] as usize;
        }
        off
    }

    /// Checks the values a cosmological snapshot must have: finite numbers, a > 0, z > −1,
    /// a(1+z) = 1 (see [`values::check_scale_factor`]), box > 0, masses ≥ 0, Ω_m ≥ 0, h > 0,
    /// num_files ≥ 0.
    ///
    /// # Errors
    /// [`SnapshotError::InvalidHeader`] naming the first bad field.
    pub fn validate(&self) -> Result<(), SnapshotError> {
        let bad = |field: &'static str, detail: String| {
            Err(SnapshotError::InvalidHeader { field, detail })
        };
        for (t, &m) in self.mass.iter().enumerate() {
            if !(m.is_finite() && m >= 0.0) {
                return bad("mass", format!("type {t} has mass {m}"));
            }
        }
        check_output(
            [self.time, self.redshift, self.box_size],
            ["time", "redshift", "box_size"],
        )?;
        values::check_scale_factor(self.time, self.redshift)?;
        if !(self.omega0.is_finite() && self.omega0 >= 0.0) {
            return bad("omega0", format!("{} is not >= 0", self.omega0));
        }
        if !self.omega_lambda.is_finite() {
            return bad(
                "omega_lambda",
                format!("{} is not finite", self.omega_lambda),
            );
        }
        if !(self.hubble_param.is_finite() && self.hubble_param > 0.0) {
            return bad("hubble_param", format!("{} is not > 0", self.hubble_param));
        }
        if self.num_files < 0 {
            return bad("num_files", format!("{} is negative", self.num_files));
        }
        for (t, &n) in self.npart.iter().enumerate() {
            if n > i32::MAX as u32 {
                return bad("npart", format!("type {t} count {} is negative", n as i32));
            }
        }
        Ok(())
    }
}

impl GadgetFile {
    /// Checks that the arrays match the header counts.
    ///
    /// # Errors
    /// [`SnapshotError::Invalid`] naming the array whose length is wrong.
    pub fn check_lengths(&self) -> Result<(), SnapshotError> {
        let n = self.header.n_in_file();
        let nm = self.header.n_in_mass_block();
        for (name, len, want) in [
            ("pos", self.pos.len(), n),
            ("vel", self.vel.len(), n),
            ("ids", self.ids.len(), n),
            ("masses", self.masses.len(), nm),
        ] {
            if len as u64 != want {
                return Err(SnapshotError::Invalid(format!(
                    "{name} has {len} entries, the header implies {want}"
                )));
            }
        }
        Ok(())
    }
}

/// The records a snapshot needs, located and size-checked.
struct Blocks {
    pos: Span,
    vel: Span,
    id: Span,
    mass: Option<Span>,
}

/// The checks every output's header gets, snapshot or group catalogue: scale factor > 0,
/// redshift > −1 and box > 0, all finite; `names` are the header's own field names.
pub(crate) fn check_output(
    [time, redshift, box_size]: [f64; 3],
    names: [&'static str; 3],
) -> Result<(), SnapshotError> {
    let bad =
        |field: &'static str, detail: String| Err(SnapshotError::InvalidHeader { field, detail });
    if !(time.is_finite() && time > 0.0) {
        return bad(names[0], format!("scale factor {time} is not > 0"));
    }
    if !(redshift.is_finite() && redshift > -1.0) {
        return bad(names[1], format!("{redshift} is not > -1"));
    }
    if !(box_size.is_finite() && box_size > 0.0) {
        return bad(names[2], format!("{box_size} is not > 0"));
    }
    Ok(())
}

/// Detects format and byte order from the first marker.
fn detect(first: [u8; 4]) -> Result<(Format, Endian), SnapshotError> {
    match (u32::from_le_bytes(first), u32::from_be_bytes(first)) {
        (256, _) => Ok((Format::One, Endian::Little)),
        (_, 256) => Ok((Format::One, Endian::Big)),
        (8, _) => Ok((Format::Two, Endian::Little)),
        (_, 8) => Ok((Format::Two, Endian::Big)),
        (le, be) => {
            // GADGET-4's group catalogues share the record format with an 80-byte header.
            let hint = if le == 80 || be == 80 {
                " (an 80-byte header: a GADGET-4 FoF/SUBFIND group catalogue, not a snapshot)"
            } else {
                ""
            };
            Err(SnapshotError::NotGadget(format!(
                "first record marker is {le} (little-endian), expected 256 (format 1) or 8 \
                 (format 2){hint}"
            )))
        }
    }
}

/// A block label with its padding (spaces or NULs) removed.
fn label_name(raw: [u8; 4]) -> String {
    String::from_utf8_lossy(&raw)
        .trim_end_matches([' ', '\0'])
        .to_string()
}

/// Size check for an array block of `n` entries of `k` values each, element size 4 or 8.
fn element_size(payload: u64, n: u64, k: u64, what: &str) -> Result<u8, String> {
    if n == 0 {
        return if payload == 0 {
            Ok(4)
        } else {
            Err(format!("holds {payload} bytes for 0 particles"))
        };
    }
    match payload.checked_div(n * k) {
        Some(s @ (4 | 8)) if s * n * k == payload => Ok(s as u8),
        _ => Err(format!(
            "holds {payload} bytes, expected {} or {} for {n} {what}",
            4 * n * k,
            8 * n * k
        )),
    }
}

/// Finds and size-checks every record needed; no particle data is read.
fn scan<R: Read + Seek>(s: &mut Stream<'_, R>) -> Result<(Header, Layout, Blocks), SnapshotError> {
    let mut first = [0; 4];
    if s.len < 4 {
        return Err(SnapshotError::NotGadget(format!(
            "stream holds {} bytes, too short for a record marker",
            s.len
        )));
    }
    s.read_at(0, &mut first, "HEAD")?;
    let (format, endian) = detect(first)?;
    let (head, labelled) = match format {
        Format::One => (s.record(0, "HEAD", endian, |_| Ok(()))?, Vec::new()),
        Format::Two => {
            let labelled = scan_labels(s, endian)?;
            match labelled.first() {
                Some((name, span)) if name == "HEAD" => (*span, labelled),
                Some((name, _)) => {
                    return Err(SnapshotError::NotGadget(format!(
                        "first block label is {name:?}, expected \"HEAD\""
                    )));
                }
                None => return Err(SnapshotError::NotGadget("no blocks".to_string())),
            }
        }
    };
    if head.payload != HEADER_BYTES as u64 {
        return Err(SnapshotError::Corrupt {
            block: "HEAD".to_string(),
            offset: head.offset,
            detail: format!("header record holds {} bytes, expected 256", head.payload),
        });
    }
    let mut hb = [0u8; HEADER_BYTES];
    s.read_at(head.data(), &mut hb, "HEAD")?;
    let header = Header::decode(&hb, endian);
    header.validate()?;
    values::check_single_file_counts(&header)?;
    let n = header.n_in_file();
    // Counts that cannot fit in the stream are blamed on the header, but only when the POS
    // record disagrees with them too: a POS marker that matches means the file was cut short.
    let room = s.len.saturating_sub(head.end());
    let blame_counts = |err: SnapshotError| match err {
        SnapshotError::Corrupt { .. } if n.saturating_mul(MIN_BYTES_PER_PARTICLE) > room => {
            SnapshotError::InvalidHeader {
                field: "npart",
                detail: format!(
                    "{n} particles cannot fit in the {room} bytes after the header (npart {:?})",
                    header.npart
                ),
            }
        }
        other => other,
    };
    let n_mass = header.n_in_mass_block();

    let pos_check = |p| element_size(p, n, 3, "particles × 3").map(|_| ());
    let (blocks, float_bytes, id_bytes) = match format {
        Format::One => {
            let pos = s
                .record(head.end(), "POS", endian, pos_check)
                .map_err(blame_counts)?;
            let float_bytes = element_size(pos.payload, n, 3, "").unwrap_or(4);
            let want_vel = pos.payload;
            let vel = s.record(pos.end(), "VEL", endian, |p| same_size(p, want_vel))?;
            let id = s.record(vel.end(), "ID", endian, |p| {
                element_size(p, n, 1, "particles").map(|_| ())
            })?;
            let id_bytes = element_size(id.payload, n, 1, "").unwrap_or(4);
            let mass = if n_mass > 0 {
                let want = n_mass * u64::from(float_bytes);
                Some(s.record(id.end(), "MASS", endian, |p| same_size(p, want))?)
            } else {
                None
            };
            (Blocks { pos, vel, id, mass }, float_bytes, id_bytes)
        }
        Format::Two => {
            let find = |name: &str| labelled.iter().find(|(l, _)| l == name).map(|(_, sp)| *sp);
            let missing = |name: &str| SnapshotError::MissingBlock {
                block: name.to_string(),
                offset: s.len,
            };
            let pos = find("POS").ok_or_else(|| missing("POS"))?;
            let corrupt = |name: &str, sp: Span, detail: String| SnapshotError::Corrupt {
                block: name.to_string(),
                offset: sp.offset,
                detail,
            };
            let float_bytes = element_size(pos.payload, n, 3, "particles × 3")
                .map_err(|d| blame_counts(corrupt("POS", pos, d)))?;
            let vel = find("VEL").ok_or_else(|| missing("VEL"))?;
            same_size(vel.payload, pos.payload).map_err(|d| corrupt("VEL", vel, d))?;
            let id = find("ID").ok_or_else(|| missing("ID"))?;
            let id_bytes =
                element_size(id.payload, n, 1, "particles").map_err(|d| corrupt("ID", id, d))?;
            let mass = if n_mass > 0 {
                let m = find("MASS").ok_or_else(|| missing("MASS"))?;
                same_size(m.payload, n_mass * u64::from(float_bytes))
                    .map_err(|d| corrupt("MASS", m, d))?;
                Some(m)
            } else {
                None
            };
            (Blocks { pos, vel, id, mass }, float_bytes, id_bytes)
        }
    };
    let layout = Layout {
        format,
        endian,
        float_bytes,
        id_bytes,
    };
    Ok((header, layout, blocks))
}

fn same_size(payload: u64, want: u64) -> Result<(), String> {
    if payload == want {
        Ok(())
    } else {
        Err(format!("holds {payload} bytes, expected {want}"))
    }
}

/// Walks a format-2 stream: every block is a label record then a data record. Returns the
/// data records by label, in file order; duplicate labels are corrupt.
fn scan_labels<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    endian: Endian,
) -> Result<Vec<(String, Span)>, SnapshotError> {
    let mut out: Vec<(String, Span)> = Vec::new();
    let mut offset = 0;
    while offset < s.len {
        // A label record is named after the block before it, the only thing known about it.
        let block = match out.last() {
            Some((prev, _)) => format!("label after {prev}"),
            None => "HEAD label".to_string(),
        };
        let block = block.as_str();
        let label = s.record(offset, block, endian, |p| same_size(p, 8))?;
        let mut lb = [0u8; 8];
        s.read_at(label.data(), &mut lb, block)?;
        let name = label_name(arr4(&lb, 0));
        let next = u64::from(endian.u32(arr4(&lb, 4)));
        let data = s.record(label.end(), &name, endian, |p| {
            if p + 8 == next {
                Ok(())
            } else {
                Err(format!(
                    "label says the record spans {next} bytes, its marker says {p} + 8"
                ))
            }
        })?;
        if out.iter().any(|(l, _)| *l == name) {
            return Err(SnapshotError::Corrupt {
                block: name,
                offset: label.offset,
                detail: "block appears twice".to_string(),
            });
        }
        offset = data.end();
        out.push((name, data));
    }
    Ok(out)
}

/// Reads the header and detects the layout. Cheap: besides the header it reads only record
/// markers (and, in format 2, the block labels), seeking over the particle data.
///
/// # Errors
/// [`SnapshotError::NotGadget`] when the first marker is neither 256 nor 8 in either byte order;
/// truncation, corrupt markers, wrongly sized blocks and impossible header values otherwise.
pub fn read_header<R: Read + Seek>(r: &mut R) -> Result<(Header, Layout), SnapshotError> {
    let mut s = Stream::new(r)?;
    let (header, layout, _) = scan(&mut s)?;
    Ok((header, layout))
}

/// Reads a whole file, every position, velocity and per-particle mass checked as it is decoded
/// (see [`values`]).
///
/// # Errors
/// As [`read_header`] (every block is located and size-checked before its data is read), and
/// [`SnapshotError::BadParticle`] for the first value that cannot be right.
pub fn read_file<R: Read + Seek>(r: &mut R) -> Result<(GadgetFile, Layout), SnapshotError> {
    let mut s = Stream::new(r)?;
    let (header, layout, blocks) = scan(&mut s)?;
    let (pos, vel, masses) = particle_values(&mut s, &header, layout, &blocks, true)?;
    let idb = s.payload(blocks.id, "ID")?;
    let ids = decode_ids(&idb, layout);
    Ok((
        GadgetFile {
            header,
            pos,
            vel,
            ids,
            masses,
        },
        layout,
    ))
}

/// Checks a whole file as [`read_file`] reads it, keeping none of its particles: memory stays
/// at one window of values whatever the file's size (what an upload gets before it is stored).
///
/// # Errors
/// As [`read_file`].
pub fn check_file<R: Read + Seek>(r: &mut R) -> Result<(Header, Layout), SnapshotError> {
    let mut s = Stream::new(r)?;
    let (header, layout, blocks) = scan(&mut s)?;
    particle_values(&mut s, &header, layout, &blocks, false)?;
    Ok((header, layout))
}

/// Floats decoded per window of a block: a multiple of 3, so that a window holds whole
/// triples, and at most 6 MiB of f64, nothing beside the particle arrays.
const WINDOW_VALUES: usize = 3 << 18;

/// Values decoded per task: enough to outweigh a task's cost.
const DECODE_CHUNK: usize = 1 << 15;

/// Decodes 4- or 8-byte floats (`fb` bytes each) of byte order `e` into `out`, one per `fb`
/// bytes, in parallel. The HDF5 reader decodes its raw windows with it too.
pub fn decode_floats(bytes: &[u8], fb: usize, e: Endian, out: &mut [f64]) {
    out.par_chunks_mut(DECODE_CHUNK)
        .zip(bytes.par_chunks(DECODE_CHUNK * fb))
        .for_each(|(out, bytes)| {
            let words = bytes.chunks_exact(fb);
            match (fb, e) {
                (4, Endian::Little) => out.iter_mut().zip(words).for_each(|(v, c)| {
                    *v = f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
                }),
                (4, Endian::Big) => out.iter_mut().zip(words).for_each(|(v, c)| {
                    *v = f64::from(f32::from_be_bytes([c[0], c[1], c[2], c[3]]));
                }),
                (_, e) => out
                    .iter_mut()
                    .zip(words)
                    .for_each(|(v, c)| *v = f64::from_bits(e.u64(arr8(c, 0)))),
            }
        });
}

/// Decodes unsigned 4- or 8-byte integers (`ib` bytes each) of byte order `e` into `out`, in
/// parallel.
pub fn decode_ids_into(bytes: &[u8], ib: usize, e: Endian, out: &mut [u64]) {
    out.par_chunks_mut(DECODE_CHUNK)
        .zip(bytes.par_chunks(DECODE_CHUNK * ib))
        .for_each(|(out, bytes)| {
            let words = bytes.chunks_exact(ib);
            if ib == 4 {
                out.iter_mut()
                    .zip(words)
                    .for_each(|(v, c)| *v = u64::from(e.u32(arr4(c, 0))));
            } else {
                out.iter_mut()
                    .zip(words)
                    .for_each(|(v, c)| *v = e.u64(arr8(c, 0)));
            }
        });
}

/// The IDs of an ID record's payload, in parallel.
fn decode_ids(bytes: &[u8], layout: Layout) -> Vec<u64> {
    let ib = usize::from(layout.id_bytes);
    let mut ids = vec![0u64; bytes.len() / ib];
    decode_ids_into(bytes, ib, layout.endian, &mut ids);
    ids
}

/// Why a walk over a block stopped: the stream failed, or a value is bad (the particle's index
/// in the block, and what is wrong).
enum Stop {
    Read(SnapshotError),
    Bad(u64, String),
}

impl From<SnapshotError> for Stop {
    fn from(e: SnapshotError) -> Self {
        Stop::Read(e)
    }
}

/// Decodes the floats of record `span` window by window into `out` (all of them, when given)
/// or into a window of scratch space, checking each window with `check` (in parallel, the
/// first bad value in file order reported): `per` floats a particle.
fn walk_floats<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    span: Span,
    block: &str,
    layout: Layout,
    mut out: Option<&mut [f64]>,
    per: usize,
    check: impl Fn(&[f64]) -> Result<(), values::BadValue> + Sync,
) -> Result<(), Stop> {
    let e = layout.endian;
    let fb = usize::from(layout.float_bytes);
    // `scan` checked the payload against the stream's length and the element size.
    let total = span.payload as usize / fb;
    if out.as_ref().is_some_and(|o| o.len() != total) {
        return Err(Stop::Read(SnapshotError::Corrupt {
            block: block.to_string(),
            offset: span.data(),
            detail: format!(
                "{total} values where the header's counts need {}",
                out.map_or(0, |o| o.len())
            ),
        }));
    }
    let window = WINDOW_VALUES.min(total);
    let mut bytes = vec![0u8; window * fb];
    let mut scratch: Vec<f64> = if out.is_some() {
        Vec::new()
    } else {
        vec![0.0; window]
    };
    let mut done = 0;
    while done < total {
        let k = window.min(total - done);
        let buf = &mut bytes[..k * fb];
        s.read_at(span.data() + (done * fb) as u64, buf, block)?;
        let vals = match out.as_deref_mut() {
            Some(out) => &mut out[done..done + k],
            None => &mut scratch[..k],
        };
        decode_floats(buf, fb, e, vals);
        // Chunks of whole particles, so that a bad value's particle is the chunk's plus its own.
        let chunk = DECODE_CHUNK - DECODE_CHUNK % per;
        let bad = vals
            .par_chunks(chunk)
            .enumerate()
            .find_map_first(|(c, part)| check(part).err().map(|b| (c, b)));
        if let Some((c, b)) = bad {
            return Err(Stop::Bad(
                ((done + c * chunk) / per + b.index) as u64,
                b.detail,
            ));
        }
        done += k;
    }
    Ok(())
}

/// Positions, velocities and the MASS block's masses, in file order.
type ParticleValues = (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<f64>);

/// Positions, velocities and per-particle masses of a scanned file, each window checked as it
/// is decoded and kept only when `keep`.
fn particle_values<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    h: &Header,
    layout: Layout,
    blocks: &Blocks,
    keep: bool,
) -> Result<ParticleValues, SnapshotError> {
    // The counts were checked against the records' sizes, which fit in the stream.
    let n = if keep { h.n_in_file() as usize } else { 0 };
    let nm = if keep {
        h.n_in_mass_block() as usize
    } else {
        0
    };
    // Zeroed by the allocator, page by page as they are first written: no pass of its own.
    let (mut pos, mut vel, mut masses) = (vec![[0.0; 3]; n], vec![[0.0; 3]; n], vec![0.0; nm]);
    let box_size = h.box_size;
    let walked = walk_floats(
        s,
        blocks.pos,
        "POS",
        layout,
        keep.then_some(pos.as_flattened_mut()),
        3,
        |v| values::check_positions(v, box_size),
    );
    stopped(s, blocks, layout, "POS", walked, |i| i)?;
    let walked = walk_floats(
        s,
        blocks.vel,
        "VEL",
        layout,
        keep.then_some(vel.as_flattened_mut()),
        3,
        values::check_velocities,
    );
    stopped(s, blocks, layout, "VEL", walked, |i| i)?;
    if let Some(span) = blocks.mass {
        let walked = walk_floats(
            s,
            span,
            "MASS",
            layout,
            keep.then_some(&mut masses[..]),
            1,
            values::check_masses,
        );
        stopped(s, blocks, layout, "MASS", walked, |k| {
            mass_entry_particle(h, k)
        })?;
    }
    Ok((pos, vel, masses))
}

/// The error a walk over `block` stopped with: a bad value becomes
/// [`SnapshotError::BadParticle`], its particle (`particle` of the block's index) named by
/// index and ID.
fn stopped<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    blocks: &Blocks,
    layout: Layout,
    block: &str,
    walked: Result<(), Stop>,
    particle: impl Fn(u64) -> u64,
) -> Result<(), SnapshotError> {
    match walked {
        Ok(()) => Ok(()),
        Err(Stop::Read(e)) => Err(e),
        Err(Stop::Bad(i, detail)) => {
            let index = particle(i);
            Err(SnapshotError::BadParticle {
                block: block.to_string(),
                index,
                id: id_at(s, blocks.id, layout, index),
                detail,
            })
        }
    }
}

/// The ID of particle `index` (file order), read from the ID record; `None` if it cannot be.
fn id_at<R: Read + Seek>(
    s: &mut Stream<'_, R>,
    id: Span,
    layout: Layout,
    index: u64,
) -> Option<u64> {
    let e = layout.endian;
    let at = id.data() + index * u64::from(layout.id_bytes);
    if layout.id_bytes == 4 {
        let mut b = [0; 4];
        s.read_at(at, &mut b, "ID").ok()?;
        Some(u64::from(e.u32(b)))
    } else {
        let mut b = [0; 8];
        s.read_at(at, &mut b, "ID").ok()?;
        Some(e.u64(b))
    }
}

/// The particle (file order) that entry `k` of the MASS block belongs to: the block holds, type
/// by type, the particles of the types without a mass-table entry.
fn mass_entry_particle(h: &Header, k: u64) -> u64 {
    let offsets = h.type_offsets();
    let mut k = k;
    for t in (0..6).filter(|&t| h.mass[t] == 0.0) {
        let count = u64::from(h.npart[t]);
        if k < count {
            return offsets[t] as u64 + k;
        }
        k -= count;
    }
    k
}

/// A writer that knows its offset, for error messages.
struct Counting<'a, W> {
    w: &'a mut W,
    offset: u64,
}

impl<W: Write> Counting<'_, W> {
    fn put(&mut self, bytes: &[u8]) -> Result<(), SnapshotError> {
        self.w
            .write_all(bytes)
            .map_err(|source| SnapshotError::Io {
                offset: self.offset,
                source,
            })?;
        self.offset += bytes.len() as u64;
        Ok(())
    }

    /// Writes one block: its label record (format 2), then the record, filling the payload
    /// through `fill` in chunks so that no copy of the whole block is made.
    fn block(
        &mut self,
        layout: Layout,
        label: &[u8; 4],
        payload: u64,
        fill: impl FnOnce(
            &mut dyn FnMut(&[u8]) -> Result<(), SnapshotError>,
        ) -> Result<(), SnapshotError>,
    ) -> Result<(), SnapshotError> {
        let e = layout.endian;
        let marker = u32::try_from(payload)
            .ok()
            .filter(|m| m.checked_add(8).is_some())
            .ok_or_else(|| {
                SnapshotError::Invalid(format!(
                    "block {} of {payload} bytes is too large for 32-bit record markers",
                    label_name(*label)
                ))
            })?;
        if layout.format == Format::Two {
            self.put(&e.u32_bytes(8))?;
            self.put(label)?;
            self.put(&e.u32_bytes(marker + 8))?;
            self.put(&e.u32_bytes(8))?;
        }
        self.put(&e.u32_bytes(marker))?;
        let mut buf: Vec<u8> = Vec::with_capacity(1 << 16);
        {
            let mut sink = |bytes: &[u8]| -> Result<(), SnapshotError> {
                buf.extend_from_slice(bytes);
                if buf.len() >= 1 << 16 {
                    self.w.write_all(&buf).map_err(|source| SnapshotError::Io {
                        offset: self.offset,
                        source,
                    })?;
                    self.offset += buf.len() as u64;
                    buf.clear();
                }
                Ok(())
            };
            fill(&mut sink)?;
        }
        self.put(&buf)?;
        self.put(&e.u32_bytes(marker))
    }
}

/// Writes a file in the given layout. For `float_bytes == 4` values are rounded to f32, so
/// `read_file(write_file(x)) == x` exactly when they are f32-representable (as they are when
/// read from a single-precision file).
///
/// # Errors
/// [`SnapshotError::Invalid`] for a layout with other than 4 or 8 bytes per float or ID, arrays
/// that disagree with the header, IDs too large for 32 bits, or a block too large for 32-bit
/// record markers; [`SnapshotError::InvalidHeader`] for a header [`read_file`] would reject;
/// [`SnapshotError::Io`] when the writer fails.
pub fn write_file<W: Write>(
    w: &mut W,
    file: &GadgetFile,
    layout: Layout,
) -> Result<(), SnapshotError> {
    if !matches!(layout.float_bytes, 4 | 8) || !matches!(layout.id_bytes, 4 | 8) {
        return Err(SnapshotError::Invalid(format!(
            "layout needs 4 or 8 bytes per float and per ID, not {} and {}",
            layout.float_bytes, layout.id_bytes
        )));
    }
    file.header.validate()?;
    file.check_lengths()?;
    if layout.id_bytes == 4
        && let Some(id) = file.ids.iter().find(|&&id| id > u64::from(u32::MAX))
    {
        return Err(SnapshotError::Invalid(format!(
            "ID {id} does not fit in 32 bits"
        )));
    }
    let e = layout.endian;
    let fb = u64::from(layout.float_bytes);
    let n = file.ids.len() as u64;
    let float = move |v: f64, out: &mut dyn FnMut(&[u8]) -> Result<(), SnapshotError>| {
        if fb == 4 {
            out(&e.u32_bytes((v as f32).to_bits()))
        } else {
            out(&e.u64_bytes(v.to_bits()))
        }
    };
    let mut c = Counting { w, offset: 0 };
    let hb = file.header.encode(e)?;
    c.block(layout, b"HEAD", HEADER_BYTES as u64, |out| out(&hb))?;
    for (label, data) in [(b"POS ", &file.pos), (b"VEL ", &file.vel)] {
        c.block(layout, label, 3 * n * fb, |out| {
            data.iter().flatten().try_for_each(|&v| float(v, &mut *out))
        })?;
    }
    c.block(layout, b"ID  ", n * u64::from(layout.id_bytes), |out| {
        file.ids.iter().try_for_each(|&id| {
            if layout.id_bytes == 4 {
                out(&e.u32_bytes(id as u32))
            } else {
                out(&e.u64_bytes(id))
            }
        })
    })?;
    if !file.masses.is_empty() {
        c.block(layout, b"MASS", file.masses.len() as u64 * fb, |out| {
            file.masses.iter().try_for_each(|&m| float(m, &mut *out))
        })?;
    }
    Ok(())
}

fn inconsistent<T>(detail: String) -> Result<T, SnapshotError> {
    Err(SnapshotError::Inconsistent(detail))
}

/// Checks that the headers of a multi-file snapshot's parts, in order, belong together: each
/// part's `num_files` is the number of parts, they agree on time, redshift, box, cosmology,
/// mass table and totals, and the per-file counts add up to the totals. Returns those sums per
/// type. Shared by [`combine`] and by checks that see only the headers of large files.
///
/// # Errors
/// [`SnapshotError::Inconsistent`] naming the first part and field that disagree, or for no
/// parts.
pub fn check_part_headers(headers: &[&Header]) -> Result<[u64; 6], SnapshotError> {
    let Some(h0) = headers.first() else {
        return inconsistent("no parts".to_string());
    };
    let parts = headers.len();
    for (i, h) in headers.iter().enumerate() {
        let declared = h.num_files.max(1) as usize;
        if declared != parts {
            return inconsistent(format!(
                "part {i} says num_files = {}, but {parts} parts were given",
                h.num_files
            ));
        }
        let fields: [(&str, f64, f64); 6] = [
            ("time", h.time, h0.time),
            ("redshift", h.redshift, h0.redshift),
            ("box_size", h.box_size, h0.box_size),
            ("omega0", h.omega0, h0.omega0),
            ("omega_lambda", h.omega_lambda, h0.omega_lambda),
            ("hubble_param", h.hubble_param, h0.hubble_param),
        ];
        for (name, v, v0) in fields {
            if v.to_bits() != v0.to_bits() {
                return inconsistent(format!("part {i} has {name} = {v}, part 0 has {v0}"));
            }
        }
        if h.mass != h0.mass {
            return inconsistent(format!(
                "part {i} has mass table {:?}, part 0 has {:?}",
                h.mass, h0.mass
            ));
        }
        if h.npart_total != h0.npart_total {
            return inconsistent(format!(
                "part {i} has npart_total {:?}, part 0 has {:?}",
                h.npart_total, h0.npart_total
            ));
        }
    }
    let mut sums = [0u64; 6];
    for (t, sum) in sums.iter_mut().enumerate() {
        *sum = headers.iter().map(|h| u64::from(h.npart[t])).sum();
        if *sum != h0.npart_total[t] {
            return inconsistent(format!(
                "type {t}: the parts hold {sum} particles, npart_total says {}",
                h0.npart_total[t]
            ));
        }
    }
    Ok(sums)
}

/// Joins the parts of a multi-file snapshot, in order, into one file with `num_files = 1`
/// (particles grouped by type, each type in part order).
///
/// # Errors
/// [`SnapshotError::Inconsistent`] when there are no parts, when a part's `num_files` is not the
/// number of parts, when the parts disagree on time, redshift, box, cosmology, mass table or
/// totals, when the per-file counts do not add up to the totals, or when a type's total does not
/// fit one file's 32-bit count.
pub fn combine(files: Vec<GadgetFile>) -> Result<GadgetFile, SnapshotError> {
    let headers: Vec<&Header> = files.iter().map(|f| &f.header).collect();
    let sums = check_part_headers(&headers)?;
    let h0 = files[0].header.clone();
    for (i, f) in files.iter().enumerate() {
        f.check_lengths()
            .or_else(|err| inconsistent(format!("part {i}: {err}")))?;
    }
    let mut npart = [0u32; 6];
    for (t, (count, sum)) in npart.iter_mut().zip(sums).enumerate() {
        *count = u32::try_from(sum).or_else(|_| {
            inconsistent(format!("type {t}: {sum} particles do not fit in one file"))
        })?;
    }
    let n = h0.npart_total.iter().sum::<u64>() as usize;
    let n_mass: usize = (0..6)
        .filter(|&t| h0.mass[t] == 0.0)
        .map(|t| npart[t] as usize)
        .sum();
    let mut out = GadgetFile {
        header: Header {
            npart,
            num_files: 1,
            ..h0
        },
        pos: Vec::with_capacity(n),
        vel: Vec::with_capacity(n),
        ids: Vec::with_capacity(n),
        masses: Vec::with_capacity(n_mass),
    };
    for t in 0..6 {
        for f in &files {
            let r = f.header.type_offsets();
            let range = r[t]..r[t + 1];
            out.pos.extend_from_slice(&f.pos[range.clone()]);
            out.vel.extend_from_slice(&f.vel[range.clone()]);
            out.ids.extend_from_slice(&f.ids[range]);
            if f.header.mass[t] == 0.0 {
                let m = mass_block_range(&f.header, t);
                out.masses.extend_from_slice(&f.masses[m]);
            }
        }
    }
    Ok(out)
}

/// The slice of the MASS block that holds type `t` (empty when the mass table covers it).
fn mass_block_range(h: &Header, t: usize) -> std::ops::Range<usize> {
    let start: usize = (0..t)
        .filter(|&u| h.mass[u] == 0.0)
        .map(|u| h.npart[u] as usize)
        .sum();
    let len = if h.mass[t] == 0.0 {
        h.npart[t] as usize
    } else {
        0
    };
    start..start + len
}

/// Splits a file into `num_files` parts (at least one), each type's particles shared out in
/// order as evenly as possible, the first parts taking the remainder. Every part's header has
/// `num_files` set and `npart_total` equal to this file's counts, so that
/// `combine(split(x, k)) == x` for a file with `num_files = 1`.
///
/// # Panics
/// When the arrays do not match the header counts (see [`GadgetFile::check_lengths`]).
pub fn split(file: &GadgetFile, num_files: usize) -> Vec<GadgetFile> {
    let k = num_files.max(1);
    let h = &file.header;
    let offsets = h.type_offsets();
    let mut parts: Vec<GadgetFile> = (0..k)
        .map(|_| GadgetFile {
            header: Header {
                num_files: i32::try_from(k).unwrap_or(i32::MAX),
                npart: [0; 6],
                npart_total: h.npart.map(u64::from),
                ..h.clone()
            },
            pos: Vec::new(),
            vel: Vec::new(),
            ids: Vec::new(),
            masses: Vec::new(),
        })
        .collect();
    for (t, &type_start) in offsets.iter().take(6).enumerate() {
        let total = h.npart[t] as usize;
        let mut start = type_start;
        let mut mstart = mass_block_range(h, t).start;
        for (i, part) in parts.iter_mut().enumerate() {
            let cnt = total / k + usize::from(i < total % k);
            let r = start..start + cnt;
            part.header.npart[t] = cnt as u32;
            part.pos.extend_from_slice(&file.pos[r.clone()]);
            part.vel.extend_from_slice(&file.vel[r.clone()]);
            part.ids.extend_from_slice(&file.ids[r]);
            if h.mass[t] == 0.0 {
                part.masses
                    .extend_from_slice(&file.masses[mstart..mstart + cnt]);
                mstart += cnt;
            }
            start += cnt;
        }
    }
    parts
}
