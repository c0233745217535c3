//! HBT+ / HBT-HERONS `SubSnap` files (HBT+ v1.16 `src/io/subhalo_io.cpp`): root datasets of
//! one value (`NumberOfFiles`, `SnapshotId`, `NumberOfSubhalosInAllFiles`), the compound table
//! `Subhalos`, the variable-length sequences `SubhaloParticles`, `Cosmology/ScaleFactor` and
//! (HERONS) `Units/LengthInMpch`. Read into the core's [`HbtFile`], which
//! [`hbt::to_catalogue`](ttt_core::snapshot::hbt::to_catalogue) checks and joins.
//!
//! `hdf5-pure` reads variable-length strings but not sequences, so `SubhaloParticles` is read
//! as its raw elements (per row: a u32 length, the global heap collection's address, a u32
//! object index) and the collections ("GCOL", version 1) are parsed here from the file's
//! bytes, every length and address checked against the file before it is used.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use hdf5_pure::{Datatype, DatatypeByteOrder, File};
use ttt_core::snapshot::hbt::{HbtFile, HbtSubhalo};

use super::{Hdf5Error, check_not_truncated, lib_error};

/// Whether `file` is an HBT `SubSnap` file, by its datasets.
pub(crate) fn is_hbt(file: &File) -> bool {
    let has = |name: &str| file.dataset(name).is_ok();
    has("Subhalos") && has("SubhaloParticles") && has("NumberOfFiles")
}

struct Reader {
    name: String,
    file: File,
}

impl Reader {
    fn invalid(&self, detail: String) -> Hdf5Error {
        Hdf5Error::Invalid {
            path: self.name.clone(),
            detail,
        }
    }

    /// A dataset of one number (HBT writes its counts and cosmology so).
    fn scalar(&self, name: &str) -> Result<f64, Hdf5Error> {
        let d = self
            .file
            .dataset(name)
            .map_err(|e| self.invalid(format!("no dataset {name}: {e}")))?;
        let v = d
            .read_f64()
            .map_err(|e| self.invalid(format!("{name}: cannot be read: {e}")))?;
        match v.as_slice() {
            [x] if x.is_finite() => Ok(*x),
            other => Err(self.invalid(format!("{name} holds {other:?}, expected one number"))),
        }
    }

    fn count(&self, name: &str) -> Result<u64, Hdf5Error> {
        let x = self.scalar(name)?;
        if x < 0.0 || x.fract() != 0.0 || x > 9.0e15 {
            return Err(self.invalid(format!("{name} = {x} is not a count")));
        }
        Ok(x as u64)
    }
}

/// Reads one `SubSnap` file, `index` its place in the set (from its name).
///
/// # Errors
/// [`Hdf5Error::Invalid`] naming the dataset for a file that is not one, is truncated, or
/// whose `Subhalos` and `SubhaloParticles` cannot be read as HBT writes them.
pub fn read_subsnap(path: &Path, index: u32) -> Result<HbtFile, Hdf5Error> {
    let name = path.display().to_string();
    let file = File::open_streaming(path).map_err(|e| lib_error(&name, "opening", e))?;
    let r = Reader { name, file };
    check_not_truncated(&r.file, &|d| r.invalid(d))?;
    if !is_hbt(&r.file) {
        return Err(r.invalid(
            "not an HBT SubSnap file (no Subhalos, SubhaloParticles and NumberOfFiles)".into(),
        ));
    }
    let num_files = r.count("NumberOfFiles")?;
    let num_files = u32::try_from(num_files)
        .ok()
        .filter(|&n| n >= 1 && index < n)
        .ok_or_else(|| {
            r.invalid(format!(
                "NumberOfFiles = {num_files}, but its name makes it file {index} of the set"
            ))
        })?;
    let total_subhaloes = if r.file.dataset("NumberOfSubhalosInAllFiles").is_ok() {
        Some(r.count("NumberOfSubhalosInAllFiles")?)
    } else {
        None
    };
    let length_in_mpch = if r.file.dataset("Units/LengthInMpch").is_ok() {
        Some(r.scalar("Units/LengthInMpch")?)
    } else {
        None
    };
    let subhaloes = read_subhaloes(&r)?;
    let particles = read_particles(&r, path)?;
    Ok(HbtFile {
        index,
        num_files,
        snapshot_id: r.scalar("SnapshotId")? as i64,
        total_subhaloes,
        scale_factor: r.scalar("Cosmology/ScaleFactor")?,
        length_in_mpch,
        subhaloes,
        particles,
    })
}

/// A number's place in a compound row: offset, size, integer (and signed) or float, order.
#[derive(Clone, Copy)]
struct Field {
    offset: usize,
    size: usize,
    float: bool,
    signed: bool,
    big: bool,
}

impl Field {
    fn of(dt: &Datatype, offset: usize) -> Option<Self> {
        let order = |o: &DatatypeByteOrder| match o {
            DatatypeByteOrder::LittleEndian => Some(false),
            DatatypeByteOrder::BigEndian => Some(true),
            _ => None,
        };
        match dt {
            Datatype::FixedPoint {
                size,
                byte_order,
                layout,
            } if matches!(size, 4 | 8) => Some(Field {
                offset,
                size: *size as usize,
                float: false,
                signed: layout.signed,
                big: order(byte_order)?,
            }),
            Datatype::FloatingPoint {
                size, byte_order, ..
            } if matches!(size, 4 | 8) => Some(Field {
                offset,
                size: *size as usize,
                float: true,
                signed: true,
                big: order(byte_order)?,
            }),
            _ => None,
        }
    }

    /// The value in `row` (whose length the caller checked against the compound's size).
    fn get(&self, row: &[u8]) -> f64 {
        let b = &row[self.offset..self.offset + self.size];
        let mut a = [0u8; 8];
        a[..self.size].copy_from_slice(b);
        if self.big {
            a[..self.size].reverse();
        }
        match (self.float, self.size, self.signed) {
            (true, 4, _) => f64::from(f32::from_le_bytes(a[..4].try_into().unwrap())),
            (true, _, _) => f64::from_le_bytes(a),
            (false, 4, true) => f64::from(i32::from_le_bytes(a[..4].try_into().unwrap())),
            (false, 4, false) => f64::from(u32::from_le_bytes(a[..4].try_into().unwrap())),
            (false, _, true) => i64::from_le_bytes(a) as f64,
            (false, _, false) => u64::from_le_bytes(a) as f64,
        }
    }
}

fn read_subhaloes(r: &Reader) -> Result<Vec<HbtSubhalo>, Hdf5Error> {
    let d = r
        .file
        .dataset("Subhalos")
        .map_err(|e| r.invalid(format!("Subhalos: {e}")))?;
    let dt = d
        .datatype()
        .map_err(|e| r.invalid(format!("Subhalos: its datatype cannot be read: {e}")))?;
    let Datatype::Compound { size, members } = &dt else {
        return Err(r.invalid(format!("Subhalos is {dt:?}, not HBT's compound table")));
    };
    let size = *size as usize;
    let member = |name: &str| members.iter().find(|m| m.name == name);
    let number = |name: &str| -> Result<Field, Hdf5Error> {
        let m = member(name).ok_or_else(|| r.invalid(format!("Subhalos has no field {name}")))?;
        let f = Field::of(&m.datatype, m.byte_offset as usize).ok_or_else(|| {
            r.invalid(format!("Subhalos.{name} is {:?}, not a number", m.datatype))
        })?;
        if f.offset + f.size > size {
            return Err(r.invalid(format!("Subhalos.{name} lies past the row's {size} bytes")));
        }
        Ok(f)
    };
    let [track, nbound, mbound, host, rank] =
        ["TrackId", "Nbound", "Mbound", "HostHaloId", "Rank"].map(number);
    let (track, nbound, mbound, host, rank) = (track?, nbound?, mbound?, host?, rank?);
    let radius_name = ["R2SigmaComoving", "REncloseComoving"]
        .into_iter()
        .find(|n| member(n).is_some())
        .ok_or_else(|| {
            r.invalid("Subhalos has no radius: neither R2SigmaComoving nor REncloseComoving".into())
        })?;
    let radius = number(radius_name)?;
    let pos_name = "ComovingMostBoundPosition";
    let m =
        member(pos_name).ok_or_else(|| r.invalid(format!("Subhalos has no field {pos_name}")))?;
    let pos = match &m.datatype {
        Datatype::Array {
            base_type,
            dimensions,
        } if dimensions.as_slice() == [3] => Field::of(base_type, m.byte_offset as usize)
            .filter(|f| f.float && f.offset + 3 * f.size <= size),
        _ => None,
    }
    .ok_or_else(|| {
        r.invalid(format!(
            "Subhalos.{pos_name} is {:?}, not three floats within the row",
            m.datatype
        ))
    })?;
    let raw = d
        .read_raw()
        .map_err(|e| r.invalid(format!("Subhalos cannot be read: {e}")))?;
    let shape = d
        .shape()
        .map_err(|e| r.invalid(format!("Subhalos: its shape cannot be read: {e}")))?;
    let n: u64 = shape.iter().product();
    if shape.len() != 1 || raw.len() as u64 != n * size as u64 {
        return Err(r.invalid(format!(
            "Subhalos: read {} bytes of shape {shape:?}, expected {n} rows of {size}",
            raw.len()
        )));
    }
    let int = |f: &Field, row: &[u8], what: &str| -> Result<i64, Hdf5Error> {
        let x = f.get(row);
        if f.float || x.fract() != 0.0 {
            return Err(r.invalid(format!("Subhalos.{what} is {x}, not an integer")));
        }
        Ok(x as i64)
    };
    raw.chunks_exact(size.max(1))
        .map(|row| {
            let at = |k: usize| {
                Field {
                    offset: pos.offset + k * pos.size,
                    ..pos
                }
                .get(row)
            };
            Ok(HbtSubhalo {
                track_id: int(&track, row, "TrackId")?,
                nbound: int(&nbound, row, "Nbound")?,
                mbound: mbound.get(row),
                host_halo_id: int(&host, row, "HostHaloId")?,
                rank: int(&rank, row, "Rank")?,
                pos: [at(0), at(1), at(2)],
                radius: radius.get(row),
            })
        })
        .collect()
}

/// Reads `SubhaloParticles`: the raw vlen references, then the objects they name in the
/// global heap collections.
fn read_particles(r: &Reader, path: &Path) -> Result<Vec<Vec<u64>>, Hdf5Error> {
    let what = "SubhaloParticles";
    let d = r
        .file
        .dataset(what)
        .map_err(|e| r.invalid(format!("{what}: {e}")))?;
    let dt = d
        .datatype()
        .map_err(|e| r.invalid(format!("{what}: its datatype cannot be read: {e}")))?;
    let base = match &dt {
        Datatype::VariableLength {
            is_string: false,
            base_type,
            ..
        } => Field::of(base_type, 0).filter(|f| !f.float),
        _ => None,
    }
    .ok_or_else(|| {
        r.invalid(format!(
            "{what} is {dt:?}, not variable-length sequences of 4- or 8-byte integers"
        ))
    })?;
    let sb = r.file.superblock();
    let (offset_size, length_size) = (sb.offset_size as usize, sb.length_size as usize);
    if !matches!(offset_size, 2 | 4 | 8) || !matches!(length_size, 2 | 4 | 8) {
        return Err(r.invalid(format!(
            "the superblock's offset size {offset_size} or length size {length_size} is not 2, 4 \
             or 8"
        )));
    }
    let base_address = sb.base_address.get();
    let raw = d
        .read_raw()
        .map_err(|e| r.invalid(format!("{what} cannot be read: {e}")))?;
    let shape = d
        .shape()
        .map_err(|e| r.invalid(format!("{what}: its shape cannot be read: {e}")))?;
    let n: u64 = shape.iter().product();
    let elem = 4 + offset_size + 4;
    if shape.len() != 1 || raw.len() as u64 != n * elem as u64 {
        return Err(r.invalid(format!(
            "{what}: read {} bytes of shape {shape:?}, expected {n} references of {elem}",
            raw.len()
        )));
    }
    let uint = |b: &[u8]| {
        let mut a = [0u8; 8];
        a[..b.len()].copy_from_slice(b);
        u64::from_le_bytes(a)
    };
    let mut disk = std::fs::File::open(path).map_err(|source| Hdf5Error::Io {
        path: r.name.clone(),
        source,
    })?;
    let file_len = disk
        .metadata()
        .map_err(|source| Hdf5Error::Io {
            path: r.name.clone(),
            source,
        })?
        .len();
    let mut heaps: HashMap<u64, Collection> = HashMap::new();
    let mut out = Vec::with_capacity(n as usize);
    for (i, e) in raw.chunks_exact(elem).enumerate() {
        let len = uint(&e[..4]);
        let addr = uint(&e[4..4 + offset_size]);
        let index = uint(&e[4 + offset_size..]);
        if len == 0 {
            out.push(Vec::new());
            continue;
        }
        let c = match heaps.entry(addr) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => e.insert(
                Collection::read(&mut disk, base_address, addr, file_len, length_size)
                    .map_err(|d| r.invalid(format!("{what} row {i}: {d}")))?,
            ),
        };
        let obj = c.objects.get(&index).ok_or_else(|| {
            r.invalid(format!(
                "{what} row {i}: object {index} is not in the global heap collection at byte \
                 {addr}"
            ))
        })?;
        let need = len
            .checked_mul(base.size as u64)
            .filter(|&b| b <= obj.len() as u64);
        let Some(need) = need else {
            return Err(r.invalid(format!(
                "{what} row {i}: {len} IDs of {} bytes do not fit its heap object of {} bytes",
                base.size,
                obj.len()
            )));
        };
        let bytes = &c.bytes[obj.start..obj.start + need as usize];
        let mut ids = Vec::with_capacity(len as usize);
        for b in bytes.chunks_exact(base.size) {
            let x = base.get(b);
            if x < 0.0 {
                return Err(r.invalid(format!("{what} row {i}: negative particle ID {x}")));
            }
            // Integers as wide as 8 bytes go exactly through u64, not the f64 above.
            let mut a = [0u8; 8];
            a[..base.size].copy_from_slice(b);
            if base.big {
                a[..base.size].reverse();
            }
            ids.push(u64::from_le_bytes(a));
        }
        out.push(ids);
    }
    Ok(out)
}

/// One global heap collection: its bytes and where each object's data lie in them.
struct Collection {
    bytes: Vec<u8>,
    objects: HashMap<u64, std::ops::Range<usize>>,
}

impl Collection {
    /// Reads the collection at `addr` (relative to `base`), bounded by the file's length.
    fn read(
        disk: &mut std::fs::File,
        base: u64,
        addr: u64,
        file_len: u64,
        length_size: usize,
    ) -> Result<Self, String> {
        let at = base
            .checked_add(addr)
            .filter(|&a| a.saturating_add(8 + length_size as u64) <= file_len)
            .ok_or_else(|| {
                format!("its global heap collection at byte {addr} lies past the file's end")
            })?;
        let io = |e: std::io::Error| format!("reading the global heap collection at {addr}: {e}");
        let mut head = vec![0u8; 8 + length_size];
        disk.seek(SeekFrom::Start(at)).map_err(io)?;
        disk.read_exact(&mut head).map_err(io)?;
        if &head[..4] != b"GCOL" || head[4] != 1 {
            return Err(format!(
                "byte {addr} is not a global heap collection (GCOL, version 1)"
            ));
        }
        let mut a = [0u8; 8];
        a[..length_size].copy_from_slice(&head[8..]);
        let size = u64::from_le_bytes(a);
        if size < head.len() as u64 || at.saturating_add(size) > file_len {
            return Err(format!(
                "the global heap collection at byte {addr} says it holds {size} bytes, past the \
                 file's {file_len}"
            ));
        }
        let mut bytes = vec![0u8; size as usize];
        disk.seek(SeekFrom::Start(at)).map_err(io)?;
        disk.read_exact(&mut bytes).map_err(io)?;
        let mut objects = HashMap::new();
        let mut pos = head.len();
        let header = 8 + length_size;
        while pos + header <= bytes.len() {
            let index = u64::from(u16::from_le_bytes([bytes[pos], bytes[pos + 1]]));
            if index == 0 {
                // The free space: the rest of the collection.
                break;
            }
            let mut a = [0u8; 8];
            a[..length_size].copy_from_slice(&bytes[pos + 8..pos + header]);
            let len = u64::from_le_bytes(a);
            let start = pos + header;
            let end = (start as u64)
                .checked_add(len)
                .filter(|&e| e <= bytes.len() as u64)
                .ok_or_else(|| {
                    format!(
                        "object {index} of the global heap collection at byte {addr} runs past \
                         its end"
                    )
                })? as usize;
            objects.insert(index, start..end);
            pos = start + (len as usize).div_ceil(8) * 8;
        }
        Ok(Collection { bytes, objects })
    }
}
