//! Rockstar's binary halo files (`halos_<snap>.<chunk>.bin`): a 256-byte
//! `binary_output_header`, then `num_halos` `struct halo` records of 264 bytes, then the member
//! particle IDs (int64) of every halo, each halo's at `p_start .. p_start + num_p`. The layout
//! is that of Rockstar 0.99.9-RC3 (`io/io_internal.h`, `halo.h`, `HALO_FORMAT_REVISION` 1), in
//! the byte order of the machine that wrote it; files of the other byte order are refused.
//!
//! Units are Rockstar's own, whatever the snapshot's: positions in comoving Mpc/h, radii in
//! comoving kpc/h, velocities in physical peculiar km/s, masses in M☉/h.
//!
//! Each file is one chunk of the box (Rockstar's writers, `NUM_WRITERS`); a snapshot's haloes
//! are every chunk's, and nothing in a header says how many chunks there are.

use std::io::Read;

use super::SnapshotError;
use crate::halo::catalogue::{CatalogueObject, GroupCatalogue, MemberIds, ObjectMembers};
use crate::periodic::{separation, wrap};

/// The first eight bytes of a Rockstar binary file (little-endian).
pub const MAGIC: u64 = 0xfade_dace_c0c0_d0d0;
/// Bytes of the header.
pub const HEADER_BYTES: u64 = 256;
/// Bytes of one `struct halo` record.
pub const HALO_BYTES: u64 = 264;
/// The `struct halo` layout this reader knows (`HALO_FORMAT_REVISION`).
pub const FORMAT_REVISION: i32 = 1;
/// `particle_type` of a file that lists member IDs (`PARTICLE_TYPE_IDS`).
const PARTICLE_TYPE_IDS: i64 = 1;

/// What a chunk's header says.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RockstarHeader {
    /// Snapshot number.
    pub snap: i64,
    /// This file's chunk of the box.
    pub chunk: i64,
    /// Scale factor of the output.
    pub scale_factor: f64,
    /// Ω_m.
    pub omega_m: f64,
    /// Ω_Λ.
    pub omega_lambda: f64,
    /// h.
    pub h: f64,
    /// The chunk's bounds (min x, y, z, max x, y, z), Mpc/h.
    pub bounds: [f64; 6],
    /// Haloes in this file.
    pub num_halos: u64,
    /// Member IDs in this file.
    pub num_particles: u64,
    /// Box side, comoving Mpc/h.
    pub box_size: f64,
    /// Particle mass, M☉/h.
    pub particle_mass: f64,
    /// The Rockstar version that wrote it.
    pub version: String,
}

/// One halo of a chunk, in Rockstar's units.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RockstarHalo {
    /// Rockstar's id (unique over the snapshot's chunks).
    pub id: i64,
    /// Position, comoving Mpc/h.
    pub pos: [f64; 3],
    /// Bulk velocity of the core, physical peculiar km/s.
    pub vel: [f64; 3],
    /// Mass by the first mass definition (`mvir`), M☉/h.
    pub mass: f64,
    /// Radius of that definition (`rvir`), comoving kpc/h.
    pub radius_kpc: f64,
    /// Bound mass within that radius (`mbound_vir`), M☉/h.
    pub bound_mass: f64,
    /// Maximum circular velocity, km/s.
    pub vmax: f64,
    /// Member particles listed for it.
    pub num_p: u64,
    /// Particles of it and its substructure in Rockstar's own hierarchy.
    pub num_child_particles: u64,
    /// Index of its first member among the file's IDs.
    pub p_start: u64,
}

/// One Rockstar binary file.
#[derive(Debug, Clone, PartialEq)]
pub struct RockstarChunk {
    /// Its header.
    pub header: RockstarHeader,
    /// Its haloes, in file order.
    pub halos: Vec<RockstarHalo>,
    /// The member IDs of all its haloes, in file order.
    pub ids: Vec<u64>,
}

impl RockstarChunk {
    /// The member IDs of halo `i` of this chunk.
    pub fn members(&self, i: usize) -> &[u64] {
        let h = &self.halos[i];
        &self.ids[h.p_start as usize..(h.p_start + h.num_p) as usize]
    }
}

/// Whether `head` (a file's first bytes) starts as a Rockstar binary file, in either byte
/// order.
pub fn is_rockstar(head: &[u8]) -> bool {
    head.get(..8)
        .and_then(|b| <[u8; 8]>::try_from(b).ok())
        .is_some_and(|b| u64::from_le_bytes(b) == MAGIC || u64::from_be_bytes(b) == MAGIC)
}

fn bad(detail: impl Into<String>) -> SnapshotError {
    SnapshotError::NotRockstar(detail.into())
}

/// Little-endian fields of a byte slice, read in order.
struct Fields<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Fields<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.bytes[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn i64(&mut self) -> i64 {
        i64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f64 {
        f64::from(f32::from_le_bytes(self.take()))
    }
    fn floats<const N: usize>(&mut self) -> [f64; N] {
        std::array::from_fn(|_| self.f32())
    }
    fn skip(&mut self, n: usize) {
        self.at += n;
    }
}

fn read_exact(
    r: &mut impl Read,
    buf: &mut [u8],
    offset: u64,
    what: &str,
) -> Result<(), SnapshotError> {
    r.read_exact(buf).map_err(|source| {
        if source.kind() == std::io::ErrorKind::UnexpectedEof {
            SnapshotError::Truncated {
                block: what.into(),
                offset,
                needed: buf.len() as u64,
            }
        } else {
            SnapshotError::Io { offset, source }
        }
    })
}

/// A count read as `int64` that must be ≥ 0.
fn count(value: i64, field: &'static str) -> Result<u64, SnapshotError> {
    u64::try_from(value).map_err(|_| SnapshotError::InvalidHeader {
        field,
        detail: format!("{value} is negative"),
    })
}

/// Reads a header from its 256 bytes.
///
/// # Errors
/// Not Rockstar's magic (or the other byte order's), another `struct halo` revision, a file
/// without member IDs, impossible counts or cosmology.
pub fn parse_header(bytes: &[u8; HEADER_BYTES as usize]) -> Result<RockstarHeader, SnapshotError> {
    let mut f = Fields { bytes, at: 0 };
    let magic = u64::from_le_bytes(f.take());
    if magic != MAGIC {
        if magic.swap_bytes() == MAGIC {
            return Err(bad(
                "the file is in the other byte order than this machine's (Rockstar writes its \
                 own); convert it, or read it where it was written",
            ));
        }
        return Err(bad(format!(
            "it does not start with Rockstar's magic number ({magic:#018x}, not {MAGIC:#018x})"
        )));
    }
    let snap = f.i64();
    let chunk = f.i64();
    let [scale_factor, omega_m, omega_lambda, h] = f.floats();
    let bounds = f.floats();
    let num_halos = count(f.i64(), "num_halos")?;
    let num_particles = count(f.i64(), "num_particles")?;
    let [box_size, particle_mass] = f.floats();
    let particle_type = f.i64();
    let revision = i32::from_le_bytes(f.take());
    let version_bytes: [u8; 12] = f.take();
    let version = String::from_utf8_lossy(&version_bytes)
        .trim_end_matches('\0')
        .to_string();
    if revision != FORMAT_REVISION {
        return Err(bad(format!(
            "its halo records are of format revision {revision}; this reader knows revision \
             {FORMAT_REVISION} (Rockstar 0.99.9)"
        )));
    }
    if particle_type != PARTICLE_TYPE_IDS {
        return Err(bad(format!(
            "it lists no member IDs (particle_type = {particle_type}, not {PARTICLE_TYPE_IDS}): \
             Rockstar writes them into halos_<snap>.<chunk>.bin with its catalogue; the ASCII \
             halos_*.ascii and out_*.list give no members"
        )));
    }
    let positive = |v: f64, field: &'static str| {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(SnapshotError::InvalidHeader {
                field,
                detail: format!("{v} is not > 0"),
            })
        }
    };
    positive(box_size, "box_size")?;
    positive(scale_factor, "scale")?;
    if scale_factor > 1.0 + 1e-6 {
        return Err(SnapshotError::InvalidHeader {
            field: "scale",
            detail: format!("{scale_factor} is after today (a > 1)"),
        });
    }
    positive(particle_mass, "particle_mass")?;
    Ok(RockstarHeader {
        snap,
        chunk,
        scale_factor,
        omega_m,
        omega_lambda,
        h,
        bounds,
        num_halos,
        num_particles,
        box_size,
        particle_mass,
        version,
    })
}

/// One `struct halo` record.
fn parse_halo(bytes: &[u8]) -> (RockstarHalo, [i64; 3]) {
    let mut f = Fields { bytes, at: 0 };
    let id = f.i64();
    let [x, y, z, vx, vy, vz] = f.floats();
    f.skip(6 * 4); // corevel, bulkvel
    let [mass, radius_kpc] = f.floats();
    f.skip(2 * 4); // child_r, vmax_r
    let [bound_mass, vmax] = f.floats();
    // 29 more floats (rvmax … m_pe_d), then 4 bytes of padding before the int64 fields.
    f.skip(29 * 4 + 4);
    let num_p = f.i64();
    let num_child_particles = f.i64();
    let p_start = f.i64();
    let halo = RockstarHalo {
        id,
        pos: [x, y, z],
        vel: [vx, vy, vz],
        mass,
        radius_kpc,
        bound_mass,
        vmax,
        num_p: 0,
        num_child_particles: 0,
        p_start: 0,
    };
    (halo, [num_p, num_child_particles, p_start])
}

/// Reads one Rockstar binary file of `file_bytes` bytes.
///
/// # Errors
/// [`SnapshotError::NotRockstar`] and [`SnapshotError::InvalidHeader`] as [`parse_header`]
/// says; a length that is not the header's counts' (truncated, or more than it says); a halo
/// whose members are not the next ones in the ID list (as Rockstar writes them), or whose
/// position or mass is not finite; a negative ID; read errors.
pub fn read_chunk(r: &mut impl Read, file_bytes: u64) -> Result<RockstarChunk, SnapshotError> {
    let mut head = [0u8; HEADER_BYTES as usize];
    read_exact(r, &mut head, 0, "header")?;
    let header = parse_header(&head)?;
    let (nh, np) = (header.num_halos, header.num_particles);
    let expected = nh
        .checked_mul(HALO_BYTES)
        .and_then(|h| np.checked_mul(8).and_then(|p| h.checked_add(p)))
        .and_then(|b| b.checked_add(HEADER_BYTES));
    if expected != Some(file_bytes) {
        return Err(bad(format!(
            "its header says {nh} haloes and {np} member IDs, {} bytes, but the file has \
             {file_bytes} (truncated, or not a file Rockstar finished)",
            expected.map_or_else(|| "more than 2^64".to_string(), |b| b.to_string())
        )));
    }
    let mut records = vec![0u8; (nh * HALO_BYTES) as usize];
    read_exact(r, &mut records, HEADER_BYTES, "halos")?;
    let mut halos = Vec::with_capacity(nh as usize);
    let mut next = 0u64;
    for (i, rec) in records.chunks_exact(HALO_BYTES as usize).enumerate() {
        let (mut halo, [num_p, num_child, p_start]) = parse_halo(rec);
        let id = halo.id;
        let num_p = u64::try_from(num_p)
            .map_err(|_| bad(format!("halo {i} (id {id}) has num_p = {num_p}")))?;
        if p_start != next as i64 || next + num_p > np {
            return Err(bad(format!(
                "halo {i} (id {id}) lists members {p_start}..{p_start}+{num_p}, not the next \
                 ones ({next}..) of the file's {np} IDs"
            )));
        }
        let finite = halo.pos.iter().chain(&halo.vel).all(|v| v.is_finite())
            && halo.mass.is_finite()
            && halo.radius_kpc.is_finite();
        if !finite {
            return Err(bad(format!(
                "halo {i} (id {id}) has a position, velocity, mass or radius that is not finite"
            )));
        }
        halo.num_p = num_p;
        halo.num_child_particles = u64::try_from(num_child).unwrap_or(0);
        halo.p_start = next;
        next += num_p;
        halos.push(halo);
    }
    if next != np {
        return Err(bad(format!(
            "its haloes list {next} members, but the header says {np}"
        )));
    }
    let mut raw = vec![0u8; (np * 8) as usize];
    read_exact(r, &mut raw, HEADER_BYTES + nh * HALO_BYTES, "particle IDs")?;
    let ids = raw
        .chunks_exact(8)
        .enumerate()
        .map(|(k, b)| {
            let id = i64::from_le_bytes(b.try_into().expect("8 bytes"));
            u64::try_from(id).map_err(|_| bad(format!("member ID {k} is negative ({id})")))
        })
        .collect::<Result<Vec<u64>, _>>()?;
    Ok(RockstarChunk { header, halos, ids })
}

/// Each halo's parent as Rockstar's `find_parents` gives it (the PID of `out_*.list`): haloes
/// are taken by decreasing `vmax`, and each takes as its children the haloes of smaller radius
/// whose centres lie within its radius (periodic, at most box/2.01), so that a halo's parent is
/// the last, smallest such halo. `None` for a host.
pub fn parents(halos: &[RockstarHalo], box_size: f64) -> Vec<Option<usize>> {
    let n = halos.len();
    let range = |h: &RockstarHalo| (h.radius_kpc * 1e-3).clamp(0.0, box_size / 2.01);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| halos[b].vmax.total_cmp(&halos[a].vmax).then(a.cmp(&b)));
    // A grid of cells no smaller than the largest range: each search looks at the cells a
    // range reaches.
    let largest = halos.iter().map(range).fold(0.0, f64::max);
    let cells = if largest > 0.0 {
        ((box_size / largest).floor() as usize).clamp(1, 64)
    } else {
        1
    };
    let side = box_size / cells as f64;
    let cell_of = |x: f64| ((wrap(x, box_size) / side) as usize).min(cells - 1);
    let mut grid: Vec<Vec<usize>> = vec![Vec::new(); cells * cells * cells];
    for (i, h) in halos.iter().enumerate() {
        let [a, b, c] = h.pos.map(cell_of);
        grid[(a * cells + b) * cells + c].push(i);
    }
    let mut parent = vec![None; n];
    for &i in &order {
        let h1 = &halos[i];
        let r = range(h1);
        let reach = (r / side).ceil() as usize;
        // The cells within reach along one axis, each once.
        let near = |c: usize| -> Vec<usize> {
            if 2 * reach + 1 >= cells {
                (0..cells).collect()
            } else {
                (0..=2 * reach)
                    .map(|k| (c + cells + k - reach) % cells)
                    .collect()
            }
        };
        let [a, b, c] = h1.pos.map(cell_of);
        for &x in &near(a) {
            for &y in &near(b) {
                for &z in &near(c) {
                    for &j in &grid[(x * cells + y) * cells + z] {
                        let h2 = &halos[j];
                        if h2.radius_kpc < h1.radius_kpc {
                            let d = separation(&h2.pos, &h1.pos, box_size);
                            if d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < r * r {
                                parent[j] = Some(i);
                            }
                        }
                    }
                }
            }
        }
    }
    parent
}

/// The catalogue of a snapshot's Rockstar chunks: the groups are the host haloes, each with
/// its own members and those of every halo below it ([`parents`]), and the subhaloes are the
/// haloes that have a parent, with their own members (Rockstar lists each particle under one
/// halo at most). Lengths are Rockstar's Mpc/h; a group's radius is its host's `rvir`.
///
/// # Errors
/// No chunk, chunks of different outputs (snapshot, time, box), a chunk twice.
pub fn to_catalogue(chunks: &[RockstarChunk]) -> Result<GroupCatalogue, SnapshotError> {
    let Some(first) = chunks.first() else {
        return Err(bad("no chunk to read"));
    };
    let h0 = &first.header;
    let mut seen = Vec::new();
    for c in chunks {
        let h = &c.header;
        if h.snap != h0.snap || h.scale_factor != h0.scale_factor || h.box_size != h0.box_size {
            return Err(SnapshotError::Inconsistent(format!(
                "Rockstar chunk {} is of snapshot {} at a = {} in a {} Mpc/h box, chunk {} of \
                 snapshot {} at a = {} in a {} Mpc/h box",
                h.chunk,
                h.snap,
                h.scale_factor,
                h.box_size,
                h0.chunk,
                h0.snap,
                h0.scale_factor,
                h0.box_size
            )));
        }
        if seen.contains(&h.chunk) {
            return Err(SnapshotError::Inconsistent(format!(
                "Rockstar chunk {} is given twice",
                h.chunk
            )));
        }
        seen.push(h.chunk);
    }
    // Nothing in a header says how many chunks a snapshot has; those given must at least be
    // 0 … n-1, so that a chunk alone, or a set with one missing inside, is not taken as whole.
    seen.sort_unstable();
    if let Some(missing) = (0..seen.len() as i64).find(|k| seen.binary_search(k).is_err()) {
        return Err(SnapshotError::Inconsistent(format!(
            "Rockstar chunks {seen:?} of snapshot {} were given, without chunk {missing}: give \
             every chunk, halos_{}.0.bin … (one per Rockstar writer)",
            h0.snap, h0.snap
        )));
    }
    let halos: Vec<(&RockstarHalo, &[u64])> = chunks
        .iter()
        .flat_map(|c| (0..c.halos.len()).map(move |i| (&c.halos[i], c.members(i))))
        .collect();
    let plain: Vec<RockstarHalo> = halos.iter().map(|(h, _)| (*h).clone()).collect();
    let parent = parents(&plain, h0.box_size);
    let root = |mut i: usize| {
        while let Some(p) = parent[i] {
            i = p;
        }
        i
    };
    let object = |h: &RockstarHalo, n: usize, group: Option<u64>| CatalogueObject {
        len_type: [0, n as u64, 0, 0, 0, 0],
        offset_type: [0; 6],
        pos: h.pos,
        mass: h.mass,
        group,
    };
    let hosts: Vec<usize> = (0..halos.len()).filter(|&i| parent[i].is_none()).collect();
    let group_of: std::collections::HashMap<usize, usize> =
        hosts.iter().enumerate().map(|(g, &i)| (i, g)).collect();
    let mut below: Vec<Vec<usize>> = vec![Vec::new(); hosts.len()];
    for i in 0..halos.len() {
        below[group_of[&root(i)]].push(i);
    }
    let mut ids = Vec::new();
    let mut groups = Vec::with_capacity(hosts.len());
    let mut group_members = Vec::with_capacity(hosts.len());
    for (g, &host) in hosts.iter().enumerate() {
        let start = ids.len();
        for &i in &below[g] {
            ids.extend_from_slice(halos[i].1);
        }
        let h = halos[host].0;
        groups.push(object(h, ids.len() - start, None));
        group_members.push(ObjectMembers {
            start,
            end: ids.len(),
            radius: h.radius_kpc * 1e-3,
        });
    }
    let mut subhaloes = Vec::new();
    let mut sub_members = Vec::new();
    for (i, (h, members)) in halos.iter().enumerate() {
        if parent[i].is_none() {
            continue;
        }
        let start = ids.len();
        ids.extend_from_slice(members);
        subhaloes.push(object(h, members.len(), Some(group_of[&root(i)] as u64)));
        sub_members.push(ObjectMembers {
            start,
            end: ids.len(),
            radius: h.radius_kpc * 1e-3,
        });
    }
    Ok(GroupCatalogue {
        scale_factor: h0.scale_factor,
        redshift: 1.0 / h0.scale_factor - 1.0,
        box_size: h0.box_size,
        groups,
        subhaloes,
        member_ids: Some(MemberIds {
            ids,
            groups: group_members,
            subhaloes: sub_members,
        }),
        length_unit_mpc_h: Some(1.0),
        unstated: Default::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file of `halos` (id, pos, members) written as Rockstar writes one.
    fn write(halos: &[(i64, [f32; 3], Vec<i64>)]) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend_from_slice(&MAGIC.to_le_bytes());
        out.extend_from_slice(&5i64.to_le_bytes());
        out.extend_from_slice(&0i64.to_le_bytes());
        for v in [1.0f32, 0.3, 0.7, 0.7] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&[0u8; 24]);
        let np: usize = halos.iter().map(|h| h.2.len()).sum();
        out.extend_from_slice(&(halos.len() as i64).to_le_bytes());
        out.extend_from_slice(&(np as i64).to_le_bytes());
        for v in [10.0f32, 1e10] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&1i64.to_le_bytes());
        out.extend_from_slice(&1i32.to_le_bytes());
        out.extend_from_slice(b"0.99.9-RC3\0\0");
        out.resize(HEADER_BYTES as usize, 0);
        let mut start = 0i64;
        for (id, pos, members) in halos {
            let mut rec = Vec::new();
            rec.extend_from_slice(&id.to_le_bytes());
            let mut floats = vec![0f32; 47];
            floats[..3].copy_from_slice(pos);
            floats[12] = 1e12;
            floats[13] = 100.0;
            for f in floats {
                rec.extend_from_slice(&f.to_le_bytes());
            }
            rec.extend_from_slice(&[0u8; 4]);
            let n = members.len() as i64;
            for v in [n, n, start, -1, 0, 0] {
                rec.extend_from_slice(&v.to_le_bytes());
            }
            rec.resize(HALO_BYTES as usize, 0);
            out.extend_from_slice(&rec);
            start += n;
        }
        for (_, _, members) in halos {
            for id in members {
                out.extend_from_slice(&id.to_le_bytes());
            }
        }
        out
    }

    fn read(bytes: &[u8]) -> Result<RockstarChunk, SnapshotError> {
        read_chunk(&mut &bytes[..], bytes.len() as u64)
    }

    #[test]
    fn a_written_file_reads_back() {
        let bytes = write(&[
            (0, [1.0, 2.0, 3.0], vec![5, 6, 7]),
            (1, [4.0, 5.0, 6.0], vec![]),
            (2, [7.0, 8.0, 9.0], vec![1, 2]),
        ]);
        assert!(is_rockstar(&bytes));
        let chunk = read(&bytes).unwrap();
        assert_eq!(chunk.header.snap, 5);
        assert_eq!(chunk.header.version, "0.99.9-RC3");
        assert_eq!(chunk.halos.len(), 3);
        assert_eq!(chunk.members(0), [5, 6, 7]);
        assert!(chunk.members(1).is_empty());
        assert_eq!(chunk.members(2), [1, 2]);
        assert_eq!(chunk.halos[2].pos, [7.0, 8.0, 9.0]);
        assert_eq!(chunk.halos[2].mass, f64::from(1e12f32));
        assert_eq!(chunk.halos[2].radius_kpc, 100.0);
    }

    #[test]
    fn files_that_lie_are_refused_with_what_is_wrong() {
        let good = write(&[(0, [1.0, 2.0, 3.0], vec![5, 6, 7])]);
        let refuse = |bytes: &[u8], words: &str| {
            let e = read(bytes).unwrap_err().to_string();
            assert!(e.contains(words), "{words:?} not in {e:?}");
        };
        refuse(&good[..good.len() - 8], "but the file has");
        refuse(&good[..100], "header");
        let mut longer = good.clone();
        longer.extend_from_slice(&[0u8; 8]);
        refuse(&longer, "but the file has");
        let mut swapped = good.clone();
        swapped[..8].copy_from_slice(&MAGIC.to_be_bytes());
        assert!(is_rockstar(&swapped));
        refuse(&swapped, "other byte order");
        let mut other = good.clone();
        other[..8].copy_from_slice(&[0x7f; 8]);
        assert!(!is_rockstar(&other));
        refuse(&other, "magic");
        let mut no_ids = good.clone();
        no_ids[88..96].copy_from_slice(&0i64.to_le_bytes());
        refuse(&no_ids, "no member IDs");
        let mut revision = good.clone();
        revision[96..100].copy_from_slice(&2i32.to_le_bytes());
        refuse(&revision, "revision 2");
        let mut negative = good.clone();
        let at = good.len() - 8;
        negative[at..].copy_from_slice(&(-3i64).to_le_bytes());
        refuse(&negative, "negative");
        let mut start = good.clone();
        let p_start = HEADER_BYTES as usize + 216;
        start[p_start..p_start + 8].copy_from_slice(&1i64.to_le_bytes());
        refuse(&start, "not the next");
        let mut nan = good.clone();
        let x = HEADER_BYTES as usize + 8;
        nan[x..x + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        refuse(&nan, "not finite");
        let mut huge = good.clone();
        huge[64..72].copy_from_slice(&i64::MAX.to_le_bytes());
        refuse(&huge, "more than 2^64");
        let mut no_box = good;
        no_box[80..84].copy_from_slice(&0f32.to_le_bytes());
        refuse(&no_box, "box_size");
    }
}
