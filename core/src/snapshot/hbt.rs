//! HBT+ / HBT-HERONS subhalo catalogues (`SubSnap_<snap>.hdf5`, or `SubSnap_<snap>.<k>.hdf5`
//! for file `k` of `NumberOfFiles`), as HBT+ v1.16 (`src/io/subhalo_io.cpp`,
//! `SubhaloSnapshot_t::WriteFile`) and HBT-HERONS write them. The shell reads each file (HDF5:
//! the shell's `hdf5` module) into the plain values here, and [`to_catalogue`] makes the
//! catalogue.
//!
//! - `Subhalos`: one compound row per tracked subhalo, of which this reads `TrackId`, `Nbound`
//!   (bound particles; an orphan, a track that lost its subhalo, has 0 or 1), `Mbound`,
//!   `HostHaloId` (the input FoF group it lies in, -1 for none), `Rank` (0 for a host's central),
//!   `ComovingMostBoundPosition` and a radius (`R2SigmaComoving`, HERONS' `REncloseComoving`).
//! - `SubhaloParticles`: per row the bound member IDs, most bound first; each particle is
//!   listed once, under the subhalo it is bound to (sub-subhaloes' particles are theirs alone).
//! - `NumberOfFiles`, `SnapshotId`, `NumberOfSubhalosInAllFiles`, `Cosmology/ScaleFactor`, and
//!   in HBT-HERONS `Units/LengthInMpch` (HBT+ states no unit: its lengths are in the input
//!   snapshot's).
//!
//! The hosts are the resolved subhaloes (`Nbound` ≥ 2) grouped by `HostHaloId`, each holding
//! its subhaloes' members and placed at its central's position; a subhalo with no host is a
//! host by itself. The subhaloes are the satellites (`Rank` > 0) with their own members, as
//! for the other finders that list members: the objects inside another.

use super::SnapshotError;
use crate::halo::catalogue::{GroupCatalogue, ListedObject, Unstated, from_listed};

fn bad(detail: impl Into<String>) -> SnapshotError {
    SnapshotError::NotFinder {
        finder: "HBT+",
        detail: detail.into(),
    }
}

/// One row of `Subhalos`, the columns read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HbtSubhalo {
    /// `TrackId`.
    pub track_id: i64,
    /// `Nbound`.
    pub nbound: i64,
    /// `Mbound`, in the run's mass unit.
    pub mbound: f64,
    /// `HostHaloId`: -1 for none.
    pub host_halo_id: i64,
    /// `Rank`: 0 for the central.
    pub rank: i64,
    /// `ComovingMostBoundPosition`.
    pub pos: [f64; 3],
    /// `R2SigmaComoving` (`REncloseComoving`).
    pub radius: f64,
}

/// One `SubSnap` file.
#[derive(Debug, Clone, PartialEq)]
pub struct HbtFile {
    /// Its place in the set, from its name (`.<k>`; 0 for a single file).
    pub index: u32,
    /// `NumberOfFiles`.
    pub num_files: u32,
    /// `SnapshotId`.
    pub snapshot_id: i64,
    /// `NumberOfSubhalosInAllFiles`, when stated.
    pub total_subhaloes: Option<u64>,
    /// `Cosmology/ScaleFactor`.
    pub scale_factor: f64,
    /// `Units/LengthInMpch`, when stated.
    pub length_in_mpch: Option<f64>,
    /// `Subhalos`.
    pub subhaloes: Vec<HbtSubhalo>,
    /// `SubhaloParticles`, one list per row of `Subhalos`.
    pub particles: Vec<Vec<u64>>,
}

/// The catalogue of a whole HBT set, its files in any order.
///
/// # Errors
/// A file of the set missing or twice, files of other outputs or units, counts that disagree
/// (`Subhalos` against `SubhaloParticles`, `Nbound` against a row's IDs, the total against
/// `NumberOfSubhalosInAllFiles`), a host with no central or two, an ID listed twice, a scale
/// factor or unit that is not one. Messages name the file, the subhalo (by `TrackId`) and the
/// dataset.
pub fn to_catalogue(files: &[HbtFile]) -> Result<GroupCatalogue, SnapshotError> {
    let inconsistent = SnapshotError::Inconsistent;
    let Some(first) = files.first() else {
        return Err(bad("no files"));
    };
    let n_files = first.num_files;
    let mut order: Vec<&HbtFile> = files.iter().collect();
    order.sort_by_key(|f| f.index);
    for (k, f) in order.iter().enumerate() {
        if f.num_files != n_files {
            return Err(inconsistent(format!(
                "file {} says NumberOfFiles = {}, file {} {n_files}",
                f.index, f.num_files, first.index
            )));
        }
        if f.index as usize != k {
            let what = if (f.index as usize) < k {
                "is given twice"
            } else {
                "is missing"
            };
            let which = if (f.index as usize) < k {
                f.index
            } else {
                k as u32
            };
            return Err(bad(format!(
                "file {which} of the set of NumberOfFiles = {n_files} {what}"
            )));
        }
        if (
            f.snapshot_id,
            f.scale_factor.to_bits(),
            f.length_in_mpch.map(f64::to_bits),
        ) != (
            first.snapshot_id,
            first.scale_factor.to_bits(),
            first.length_in_mpch.map(f64::to_bits),
        ) {
            return Err(inconsistent(format!(
                "file {} is of SnapshotId {} at ScaleFactor {} (LengthInMpch {:?}), file {} of \
                 SnapshotId {} at {} ({:?}): not one output",
                f.index,
                f.snapshot_id,
                f.scale_factor,
                f.length_in_mpch,
                first.index,
                first.snapshot_id,
                first.scale_factor,
                first.length_in_mpch
            )));
        }
    }
    if order.len() != n_files as usize {
        return Err(bad(format!(
            "NumberOfFiles = {n_files}, but {} file(s) were given (file {} is missing)",
            order.len(),
            order.len()
        )));
    }
    let a = first.scale_factor;
    if !(a.is_finite() && a > 0.0 && a <= 1.5) {
        return Err(bad(format!(
            "Cosmology/ScaleFactor = {a} is not a scale factor"
        )));
    }
    if let Some(u) = first.length_in_mpch
        && !(u.is_finite() && u > 0.0)
    {
        return Err(bad(format!(
            "Units/LengthInMpch = {u} is not a length unit"
        )));
    }

    // Every resolved subhalo, in file order, with its file for messages.
    let mut rows: Vec<(u32, &HbtSubhalo, &[u64])> = Vec::new();
    let mut total = 0u64;
    for f in &order {
        let k = f.index;
        if f.particles.len() != f.subhaloes.len() {
            return Err(inconsistent(format!(
                "file {k}: Subhalos has {} rows, SubhaloParticles {}",
                f.subhaloes.len(),
                f.particles.len()
            )));
        }
        total += f.subhaloes.len() as u64;
        for (s, ids) in f.subhaloes.iter().zip(&f.particles) {
            if s.nbound < 0 || s.nbound as u64 != ids.len() as u64 {
                return Err(inconsistent(format!(
                    "file {k}: subhalo TrackId {} has Nbound = {}, but SubhaloParticles lists {} \
                     IDs for it",
                    s.track_id,
                    s.nbound,
                    ids.len()
                )));
            }
            if s.nbound >= 2 {
                rows.push((k, s, ids));
            }
        }
    }
    if let Some(t) = first.total_subhaloes
        && t != total
    {
        return Err(bad(format!(
            "NumberOfSubhalosInAllFiles = {t}, but the set's files hold {total} subhaloes"
        )));
    }

    // The hosts by HostHaloId, in the order their first subhalo comes.
    let mut host_of: std::collections::HashMap<i64, usize> = Default::default();
    let mut hosts: Vec<Vec<usize>> = Vec::new();
    for (r, (_, s, _)) in rows.iter().enumerate() {
        if s.host_halo_id < 0 {
            if s.host_halo_id != -1 {
                return Err(inconsistent(format!(
                    "subhalo TrackId {} has HostHaloId = {}: neither a group nor -1",
                    s.track_id, s.host_halo_id
                )));
            }
            hosts.push(vec![r]);
            continue;
        }
        let h = *host_of.entry(s.host_halo_id).or_insert_with(|| {
            hosts.push(Vec::new());
            hosts.len() - 1
        });
        hosts[h].push(r);
    }
    // Each host's central; the hosts then in their centrals' order, the satellites in theirs,
    // so that the catalogue keeps the files' order whichever subhalo of a host comes first.
    let mut centrals = Vec::with_capacity(hosts.len());
    for members in &hosts {
        let (_, first_sub, _) = rows[members[0]];
        let central = if first_sub.host_halo_id == -1 {
            members[0]
        } else {
            let centrals: Vec<usize> = members
                .iter()
                .copied()
                .filter(|&r| rows[r].1.rank == 0)
                .collect();
            match centrals.as_slice() {
                [c] => *c,
                [] => {
                    return Err(inconsistent(format!(
                        "host HostHaloId = {} has {} resolved subhalo(es) but none of Rank 0 (its \
                         central)",
                        first_sub.host_halo_id,
                        members.len()
                    )));
                }
                [c, d, ..] => {
                    return Err(inconsistent(format!(
                        "host HostHaloId = {} has two centrals (Rank 0): TrackId {} and {}",
                        first_sub.host_halo_id, rows[*c].1.track_id, rows[*d].1.track_id
                    )));
                }
            }
        };
        centrals.push(central);
    }
    let mut by_central: Vec<usize> = (0..hosts.len()).collect();
    by_central.sort_by_key(|&h| centrals[h]);
    let mut objects: Vec<ListedObject> = Vec::with_capacity(rows.len());
    let mut track: Vec<i64> = Vec::with_capacity(rows.len());
    let mut host_object = vec![0usize; rows.len()];
    for &h in &by_central {
        let (members, central) = (&hosts[h], centrals[h]);
        let c = rows[central].1;
        // How far the host's members may lie: its satellites reach their distance from the
        // central plus their own radius (no box is stated, so a host across the boundary gets a
        // wider reach, never a narrower one).
        let mut reach = c.radius;
        let mut mass = 0.0;
        for &r in members {
            let s = rows[r].1;
            mass += s.mbound;
            let d: f64 = (0..3)
                .map(|k| (s.pos[k] - c.pos[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            reach = reach.max(d + s.radius);
        }
        for &r in members {
            host_object[r] = objects.len();
        }
        objects.push(ListedObject {
            pos: c.pos,
            mass,
            radius: reach,
            parent: None,
            members: rows[central].2.to_vec(),
        });
        track.push(c.track_id);
    }
    let central_rows: std::collections::HashSet<usize> = centrals.iter().copied().collect();
    for (r, (_, s, ids)) in rows.iter().enumerate() {
        if central_rows.contains(&r) {
            continue;
        }
        objects.push(ListedObject {
            pos: s.pos,
            mass: s.mbound,
            radius: s.radius,
            parent: Some(host_object[r]),
            members: ids.to_vec(),
        });
        track.push(s.track_id);
    }
    for (o, t) in objects.iter().zip(&track) {
        let bad_value = o
            .pos
            .iter()
            .chain([&o.radius, &o.mass])
            .any(|x| !x.is_finite());
        if bad_value || o.radius < 0.0 {
            return Err(bad(format!(
                "subhalo TrackId {t}: position {:?}, radius {} or mass {} is not a number",
                o.pos, o.radius, o.mass
            )));
        }
    }
    let mut seen = std::collections::HashSet::new();
    for (o, t) in objects.iter().zip(&track) {
        if let Some(dup) = o.members.iter().find(|&&m| !seen.insert(m)) {
            return Err(inconsistent(format!(
                "particle ID {dup} is listed twice (the second time for subhalo TrackId {t})"
            )));
        }
    }
    let listed = from_listed(&objects)
        .map_err(|i| inconsistent(format!("subhalo TrackId {}: parents form a loop", track[i])))?;
    Ok(GroupCatalogue {
        scale_factor: a,
        redshift: 1.0 / a - 1.0,
        box_size: 0.0,
        groups: listed.groups,
        subhaloes: listed.subhaloes,
        member_ids: Some(listed.members),
        length_unit_mpc_h: first.length_in_mpch,
        unstated: Unstated {
            time: false,
            box_size: true,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sub(track_id: i64, host: i64, rank: i64, nbound: i64, x: f64) -> HbtSubhalo {
        HbtSubhalo {
            track_id,
            nbound,
            mbound: nbound as f64,
            host_halo_id: host,
            rank,
            pos: [x, 1.0, 1.0],
            radius: 0.1,
        }
    }

    fn file(index: u32, num_files: u32, subs: Vec<HbtSubhalo>, first_id: u64) -> HbtFile {
        let mut next = first_id;
        let particles = subs
            .iter()
            .map(|s| {
                let ids: Vec<u64> = (next..next + s.nbound.max(0) as u64).collect();
                next += s.nbound.max(0) as u64;
                ids
            })
            .collect();
        HbtFile {
            index,
            num_files,
            snapshot_id: 5,
            total_subhaloes: None,
            scale_factor: 1.0,
            length_in_mpch: None,
            subhaloes: subs,
            particles,
        }
    }

    #[test]
    fn hbt_hosts_group_by_host_halo_id_and_orphans_are_skipped() {
        // Host 7: central (track 1) and satellite (track 2); track 3 an orphan in host 7;
        // track 4 hostless, its own host; track 5 the central of host 9 in the second file.
        let f0 = file(
            0,
            2,
            vec![
                sub(2, 7, 1, 3, 1.5),
                sub(1, 7, 0, 4, 1.0),
                sub(3, 7, 2, 1, 1.2),
                sub(4, -1, 0, 2, 5.0),
            ],
            100,
        );
        let f1 = file(1, 2, vec![sub(5, 9, 0, 2, 8.0), sub(6, 9, 1, 0, 8.0)], 200);
        let cat = to_catalogue(&[f1.clone(), f0.clone()]).unwrap();
        assert_eq!(cat.groups.len(), 3);
        assert_eq!(cat.subhaloes.len(), 1);
        let m = cat.member_ids.as_ref().unwrap();
        let ids = |r: &crate::halo::catalogue::ObjectMembers| m.ids[r.start..r.end].to_vec();
        // Host 7 at its central's position, with the central's members then the satellite's.
        assert_eq!(cat.groups[0].pos, [1.0, 1.0, 1.0]);
        assert_eq!(ids(&m.groups[0]), vec![103, 104, 105, 106, 100, 101, 102]);
        assert_eq!(cat.groups[0].mass, 7.0);
        assert!((m.groups[0].radius - 0.6).abs() < 1e-12);
        assert_eq!(ids(&m.groups[1]), vec![108, 109]);
        assert_eq!(ids(&m.groups[2]), vec![200, 201]);
        assert_eq!(ids(&m.subhaloes[0]), vec![100, 101, 102]);
        assert_eq!(cat.subhaloes[0].group, Some(0));
        assert!(cat.unstated.box_size && !cat.unstated.time);
        assert_eq!(cat.length_unit_mpc_h, None);
    }

    #[test]
    fn hbt_sets_and_counts_that_disagree_are_refused() {
        let one = || file(0, 1, vec![sub(1, 0, 0, 3, 1.0), sub(2, 0, 1, 2, 1.1)], 1);
        let err = |files: &[HbtFile]| to_catalogue(files).unwrap_err().to_string();
        // Nbound against the IDs listed.
        let mut f = one();
        f.particles[1].pop();
        assert!(err(&[f]).contains("TrackId 2 has Nbound = 2"));
        // Rows of Subhalos against SubhaloParticles.
        let mut f = one();
        f.particles.pop();
        assert!(err(&[f]).contains("Subhalos has 2 rows, SubhaloParticles 1"));
        // A file of the set missing, one twice.
        let mut f = one();
        f.num_files = 3;
        let mut g = f.clone();
        g.index = 2;
        assert!(err(&[f.clone(), g]).contains("file 1 of the set of NumberOfFiles = 3 is missing"));
        assert!(err(&[f.clone(), f]).contains("is given twice"));
        // The stated total.
        let mut f = one();
        f.total_subhaloes = Some(3);
        assert!(err(&[f]).contains("NumberOfSubhalosInAllFiles = 3"));
        // A host without its central, and with two.
        let f = file(0, 1, vec![sub(1, 0, 1, 3, 1.0)], 1);
        assert!(err(&[f]).contains("none of Rank 0"));
        let f = file(0, 1, vec![sub(1, 0, 0, 3, 1.0), sub(2, 0, 0, 2, 1.0)], 1);
        assert!(err(&[f]).contains("two centrals"));
        // An ID twice; a scale factor that is none.
        let mut f = one();
        f.particles[1][0] = 1;
        assert!(err(&[f]).contains("particle ID 1 is listed twice"));
        let mut f = one();
        f.scale_factor = 0.0;
        assert!(err(&[f]).contains("ScaleFactor = 0"));
        // Files of two outputs.
        let mut f = one();
        f.num_files = 2;
        let mut g = f.clone();
        g.index = 1;
        g.scale_factor = 0.5;
        assert!(err(&[f, g]).contains("not one output"));
    }
}
