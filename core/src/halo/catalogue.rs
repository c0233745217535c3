//! A simulation code's own halo catalogue — GADGET-4's FoF/SUBFIND `fof_subhalo_tab` — as the
//! member lists of the group-ordered snapshot it indexes.
//!
//! GADGET-4 writes the snapshot of a step on which FoF ran with the particles of each type in
//! group order: group 0's, then group 1's, …, then the particles in no group; within a group,
//! its subhaloes' particles in subhalo order, then the group's unbound fuzz. The catalogue
//! does not list member IDs; it gives each object's offset and length per type
//! (`GroupOffsetType`, `GroupLenType`, and `Subhalo…` for SUBFIND), counted among that type's
//! particles over all files in file order. A snapshot read part by part and type by type keeps
//! that order, so object `g`'s type-t particles are indices `offset..offset + len` of the
//! snapshot of type t.
//!
//! Nothing in the files says that a snapshot *is* the one a catalogue indexes, and a wrong
//! pairing gives haloes of random particles. [`member_groups`] therefore checks, besides the
//! time, box and counts, every object against its particles: GADGET-4's `GroupPos`/`SubhaloPos`
//! is the position of the member at the potential minimum (SUBFIND), or the centre of mass of
//! the members (a group SUBFIND found no subhalo in, or FoF alone), so one of the two must match.

use crate::periodic::{separation, unwrap_around};
use crate::snapshot::Snapshot;
use crate::snapshot::ids::IdIndex;

use super::HaloError;
use super::fof::FofGroups;

/// One object of a catalogue: a FoF group or a SUBFIND subhalo.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CatalogueObject {
    /// Particles of each type (`GroupLenType`, `SubhaloLenType`).
    pub len_type: [u64; 6],
    /// Index of the first particle of each type among that type's particles of the snapshot,
    /// over all files in file order (`GroupOffsetType`, `SubhaloOffsetType`).
    pub offset_type: [u64; 6],
    /// Position in file length units (`GroupPos`, `SubhaloPos`): the potential minimum, or
    /// the centre of mass of the members.
    pub pos: [f64; 3],
    /// Mass in file mass units (`GroupMass`, `SubhaloMass`).
    pub mass: f64,
    /// For a subhalo, the FoF group it belongs to (`SubhaloGroupNr`).
    pub group: Option<u64>,
}

/// A whole catalogue (every file of a multi-file one, in file order).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GroupCatalogue {
    /// Scale factor of the output (`Time`).
    pub scale_factor: f64,
    /// Redshift of the output.
    pub redshift: f64,
    /// Box side in file length units.
    pub box_size: f64,
    /// FoF groups, in the catalogue's order (GADGET-4: by length, largest first).
    pub groups: Vec<CatalogueObject>,
    /// SUBFIND subhaloes, in the catalogue's order; empty without SUBFIND.
    pub subhaloes: Vec<CatalogueObject>,
    /// For a finder that lists its objects' members by particle ID (Rockstar), those IDs;
    /// `None` for GADGET-4, whose offsets index the group-ordered snapshot.
    #[serde(default)]
    pub member_ids: Option<MemberIds>,
    /// The unit of the catalogue's lengths, Mpc/h, when the catalogue states its own
    /// (Rockstar: 1); `None`: the snapshot's.
    #[serde(default)]
    pub length_unit_mpc_h: Option<f64>,
    /// What the catalogue's files do not state of their output: AHF's hold neither the time
    /// (only their names carry the redshift) nor the box. What is not stated is not checked
    /// against the snapshot, and the pairing rests on the members (every ID a particle, the
    /// centres where the finder puts them).
    #[serde(default)]
    pub unstated: Unstated,
}

/// What a catalogue's files leave unsaid of their output (see [`GroupCatalogue::unstated`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Unstated {
    /// The time: `scale_factor` and `redshift` are meaningless.
    #[serde(default)]
    pub time: bool,
    /// The box: `box_size` is meaningless.
    #[serde(default)]
    pub box_size: bool,
}

/// The members of a catalogue's objects by particle ID.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MemberIds {
    /// Every object's member IDs, each object's at its range.
    pub ids: Vec<u64>,
    /// Where each group's members are in `ids`, and its radius, in `groups`' order.
    pub groups: Vec<ObjectMembers>,
    /// The same for each subhalo.
    pub subhaloes: Vec<ObjectMembers>,
}

/// Where one object's members are among [`MemberIds::ids`], and how far from its position
/// they may lie.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObjectMembers {
    /// The first member's index.
    pub start: usize,
    /// One past the last member's index.
    pub end: usize,
    /// The object's radius (Rockstar: rvir) in the catalogue's length unit.
    pub radius: f64,
}

/// One object of a finder that lists its members by particle ID (AHF, VELOCIraptor, HBT+),
/// for [`from_listed`].
#[derive(Debug, Clone, PartialEq)]
pub struct ListedObject {
    /// Position in the catalogue's length unit.
    pub pos: [f64; 3],
    /// Mass in the finder's mass unit.
    pub mass: f64,
    /// Radius in the catalogue's length unit (how far its members' centre may lie).
    pub radius: f64,
    /// The object it lies directly inside, by index; `None` for a host.
    pub parent: Option<usize>,
    /// Its member IDs, as the finder lists them.
    pub members: Vec<u64>,
}

/// The groups and subhaloes of a finder's objects: the groups are the hosts (no parent), each
/// with its own members and those of every object below it, each ID once (AHF lists a host's
/// subhaloes' particles as its own too; VELOCIraptor and HBT+ list each particle once); the
/// subhaloes are the objects with a parent, each with its own members less those of objects
/// below it, so that no particle is in two subhaloes.
///
/// # Errors
/// The index of an object whose parents form a loop or point outside the list.
pub fn from_listed(objects: &[ListedObject]) -> Result<ListedCatalogue, usize> {
    let n = objects.len();
    // Each object's host, following parents (a chain longer than n is a loop).
    let mut root = vec![0usize; n];
    for (i, r) in root.iter_mut().enumerate() {
        let mut at = i;
        let mut steps = 0;
        while let Some(p) = objects[at].parent {
            at = p;
            steps += 1;
            if steps > n || p >= n {
                return Err(i);
            }
        }
        *r = at;
    }
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (i, o) in objects.iter().enumerate() {
        if let Some(p) = o.parent {
            children[p].push(i);
        }
    }
    // The IDs of every object strictly below `i`.
    let below = |i: usize| -> std::collections::HashSet<u64> {
        let mut out = std::collections::HashSet::new();
        let mut stack = children[i].clone();
        while let Some(j) = stack.pop() {
            out.extend(objects[j].members.iter().copied());
            stack.extend_from_slice(&children[j]);
        }
        out
    };
    let object = |o: &ListedObject, len: usize, group: Option<u64>| CatalogueObject {
        len_type: [0, len as u64, 0, 0, 0, 0],
        offset_type: [0; 6],
        pos: o.pos,
        mass: o.mass,
        group,
    };
    let hosts: Vec<usize> = (0..n).filter(|&i| objects[i].parent.is_none()).collect();
    let mut group_of = vec![0usize; n];
    for (g, &h) in hosts.iter().enumerate() {
        group_of[h] = g;
    }
    let mut ids = Vec::new();
    let mut all = Vec::with_capacity(n);
    let mut groups = Vec::with_capacity(hosts.len());
    for &h in &hosts {
        let start = ids.len();
        let mut seen = std::collections::HashSet::new();
        let mut stack = vec![h];
        while let Some(j) = stack.pop() {
            ids.extend(objects[j].members.iter().filter(|&&id| seen.insert(id)));
            stack.extend(children[j].iter().rev());
        }
        let o = &objects[h];
        all.push(object(o, ids.len() - start, None));
        groups.push(ObjectMembers {
            start,
            end: ids.len(),
            radius: o.radius,
        });
    }
    let mut subhaloes = Vec::new();
    let mut sub_objects = Vec::new();
    for (i, o) in objects.iter().enumerate() {
        if o.parent.is_none() {
            continue;
        }
        let inner = below(i);
        let start = ids.len();
        ids.extend(o.members.iter().filter(|id| !inner.contains(id)));
        sub_objects.push(object(o, ids.len() - start, Some(group_of[root[i]] as u64)));
        subhaloes.push(ObjectMembers {
            start,
            end: ids.len(),
            radius: o.radius,
        });
    }
    Ok(ListedCatalogue {
        groups: all,
        subhaloes: sub_objects,
        members: MemberIds {
            ids,
            groups,
            subhaloes,
        },
    })
}

/// What [`from_listed`] makes of a finder's objects.
#[derive(Debug, Clone, PartialEq)]
pub struct ListedCatalogue {
    /// The hosts.
    pub groups: Vec<CatalogueObject>,
    /// The objects inside another.
    pub subhaloes: Vec<CatalogueObject>,
    /// Their members.
    pub members: MemberIds,
}

impl GroupCatalogue {
    /// Whether the catalogue is of the output at scale factor `a` (to a part in 10⁶; a NaN on
    /// either side is a mismatch). A catalogue that does not state its time is of any output.
    pub fn is_of_output(&self, a: f64) -> bool {
        self.unstated.time || (self.scale_factor - a).abs() <= 1e-6 * a.max(self.scale_factor)
    }

    /// The scale factor, when the files state it.
    pub fn stated_scale_factor(&self) -> Option<f64> {
        (!self.unstated.time).then_some(self.scale_factor)
    }

    /// The redshift, when the files state the time.
    pub fn stated_redshift(&self) -> Option<f64> {
        (!self.unstated.time).then_some(self.redshift)
    }

    /// The box side in the catalogue's length unit, when the files state it.
    pub fn stated_box_size(&self) -> Option<f64> {
        (!self.unstated.box_size).then_some(self.box_size)
    }
}

/// Which objects of a catalogue are the haloes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CatalogueObjects {
    /// The FoF groups (the paper's haloes).
    #[default]
    Groups,
    /// The SUBFIND subhaloes (already bound by SUBFIND).
    Subhaloes,
}

impl CatalogueObjects {
    /// "group" or "subhalo", for messages.
    pub fn singular(self) -> &'static str {
        match self {
            CatalogueObjects::Groups => "group",
            CatalogueObjects::Subhaloes => "subhalo",
        }
    }
}

/// The members of a catalogue's objects in the snapshot it indexes.
#[derive(Debug, Clone, PartialEq)]
pub struct CatalogueGroups {
    /// Each kept object's particle indices in the snapshot, sorted by particle ID (as
    /// friends-of-friends returns them).
    pub groups: FofGroups,
    /// Each kept object's number in the catalogue.
    pub numbers: Vec<usize>,
}

fn mismatch(detail: String) -> HaloError {
    HaloError::Catalogue(detail)
}

/// The members of `which` objects of `cat` with at least `min_group` particles of the
/// snapshot's type, as indices into `snap` (the group-ordered snapshot of the same output).
/// `length_unit_mpc_h` is the catalogue's length unit (the snapshot's).
///
/// # Errors
/// [`HaloError::Catalogue`] when the catalogue and the snapshot are not of the same output
/// (time, box), when an object's particles fall outside the snapshot or overlap another's, or
/// when an object's position matches neither a member's nor the members' centre of mass (the
/// snapshot is not in the catalogue's group order); the message names the object.
pub fn member_groups(
    cat: &GroupCatalogue,
    which: CatalogueObjects,
    snap: &Snapshot,
    length_unit_mpc_h: f64,
    min_group: usize,
) -> Result<CatalogueGroups, HaloError> {
    let a = snap.scale_factor;
    if !cat.is_of_output(a) {
        return Err(mismatch(format!(
            "the catalogue is of the output at a = {} (z = {}), the snapshot at a = {a} \
             (z = {}): they must be of the same output",
            cat.scale_factor, cat.redshift, snap.redshift
        )));
    }
    let length_unit_mpc_h = cat.length_unit_mpc_h.unwrap_or(length_unit_mpc_h);
    let l = snap.box_mpc_h;
    let cat_box = cat.box_size * length_unit_mpc_h;
    let same_box = cat.unstated.box_size || (cat_box - l).abs() <= 1e-6 * l;
    if !same_box {
        return Err(mismatch(format!(
            "the catalogue's box is {cat_box} Mpc/h, the snapshot's {l} Mpc/h"
        )));
    }
    let t = snap.particle_type;
    let n = snap.n_particles() as u64;
    let objects = match which {
        CatalogueObjects::Groups => &cat.groups,
        CatalogueObjects::Subhaloes => &cat.subhaloes,
    };
    let kind = which.singular();
    if let Some(m) = &cat.member_ids {
        let ranges = match which {
            CatalogueObjects::Groups => &m.groups,
            CatalogueObjects::Subhaloes => &m.subhaloes,
        };
        return members_by_id(
            snap,
            objects,
            ranges,
            &m.ids,
            length_unit_mpc_h,
            kind,
            min_group,
        );
    }
    // Objects of one kind never share particles: check the type-t ranges do not overlap.
    let mut ranges: Vec<(u64, u64, usize)> = Vec::with_capacity(objects.len());
    for (g, o) in objects.iter().enumerate() {
        let (start, len) = (o.offset_type[t], o.len_type[t]);
        let end = start.checked_add(len).filter(|&e| e <= n).ok_or_else(|| {
            mismatch(format!(
                "{kind} {g}: particles {start}..{} of type {t}, but the snapshot has {n}",
                start.saturating_add(len)
            ))
        })?;
        if len > 0 {
            ranges.push((start, end, g));
        }
    }
    ranges.sort_unstable();
    for w in ranges.windows(2) {
        if w[1].0 < w[0].1 {
            return Err(mismatch(format!(
                "{kind}s {} and {} share particles {}..{} of type {t}",
                w[0].2,
                w[1].2,
                w[1].0,
                w[0].1.min(w[1].1)
            )));
        }
    }
    let mut kept = Kept::new();
    for (g, o) in objects.iter().enumerate() {
        let (start, len) = (o.offset_type[t] as usize, o.len_type[t] as usize);
        if len == 0 || len < min_group {
            continue;
        }
        let idx: Vec<usize> = (start..start + len).collect();
        check_position(snap, &idx, o, length_unit_mpc_h, kind, g)?;
        kept.push(snap, g, idx);
    }
    Ok(kept.into_groups())
}

/// The kept objects' members as they are collected.
struct Kept {
    offsets: Vec<usize>,
    members: Vec<usize>,
    numbers: Vec<usize>,
}

impl Kept {
    fn new() -> Self {
        Self {
            offsets: vec![0],
            members: Vec::new(),
            numbers: Vec::new(),
        }
    }

    /// Object `number`'s members (snapshot indices), sorted by particle ID as
    /// friends-of-friends returns them.
    fn push(&mut self, snap: &Snapshot, number: usize, mut idx: Vec<usize>) {
        idx.sort_unstable_by_key(|&i| snap.ids[i]);
        self.members.extend_from_slice(&idx);
        self.offsets.push(self.members.len());
        self.numbers.push(number);
    }

    fn into_groups(self) -> CatalogueGroups {
        CatalogueGroups {
            groups: FofGroups {
                offsets: self.offsets,
                members: self.members,
            },
            numbers: self.numbers,
        }
    }
}

/// The members of objects listed by particle ID: each ID found among the snapshot's (its
/// type's) particles, no particle in two objects of a kind, and the members' centre of mass
/// within twice the object's radius of its position (a catalogue of another run, or of other
/// particles, fails this).
fn members_by_id(
    snap: &Snapshot,
    objects: &[CatalogueObject],
    ranges: &[ObjectMembers],
    ids: &[u64],
    length_unit_mpc_h: f64,
    kind: &str,
    min_group: usize,
) -> Result<CatalogueGroups, HaloError> {
    if ranges.len() != objects.len() || ranges.iter().any(|r| r.start > r.end || r.end > ids.len())
    {
        return Err(mismatch(format!(
            "the catalogue's {kind} member lists do not fit its {} {kind}s",
            objects.len()
        )));
    }
    let index = IdIndex::new(&snap.ids).map_err(|e| mismatch(e.to_string()))?;
    let l = snap.box_mpc_h;
    let t = snap.particle_type;
    let mut owner: Vec<Option<usize>> = vec![None; snap.n_particles()];
    let mut kept = Kept::new();
    for (g, (o, r)) in objects.iter().zip(ranges).enumerate() {
        let listed = &ids[r.start..r.end];
        let mut idx = Vec::with_capacity(listed.len());
        for &id in listed {
            let i = index.get(id).ok_or_else(|| {
                mismatch(format!(
                    "{kind} {g}: member ID {id} is not a particle of type {t} of the snapshot"
                ))
            })?;
            if let Some(other) = owner[i].replace(g) {
                return Err(mismatch(format!(
                    "{kind}s {other} and {g} both list particle ID {id}"
                )));
            }
            idx.push(i);
        }
        if idx.is_empty() || idx.len() < min_group {
            continue;
        }
        let raw: Vec<[f64; 3]> = idx.iter().map(|&i| snap.pos[i]).collect();
        let unwrapped = unwrap_around(&raw, &raw[0], l);
        let mut cm = [0.0; 3];
        for p in &unwrapped {
            for k in 0..3 {
                cm[k] += p[k] / unwrapped.len() as f64;
            }
        }
        let at = o.pos.map(|x| x * length_unit_mpc_h);
        let d = separation(&cm, &at, l);
        let off = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let radius = r.radius * length_unit_mpc_h;
        // A NaN distance (a radius or position not finite) fails too.
        let near = off <= 2.0 * radius;
        if !near {
            return Err(mismatch(format!(
                "{kind} {g}: the catalogue puts it at ({:.4}, {:.4}, {:.4}) Mpc/h with radius \
                 {radius:.4} Mpc/h, but its {} members' centre of mass is {off:.4} Mpc/h away: \
                 the snapshot is not the output this catalogue was made of",
                at[0],
                at[1],
                at[2],
                idx.len()
            )));
        }
        kept.push(snap, g, idx);
    }
    Ok(kept.into_groups())
}

/// Checks that `o`'s position is one of its members' or their centre of mass, to a part in
/// 10⁵ of the box (the catalogue stores single precision).
fn check_position(
    snap: &Snapshot,
    idx: &[usize],
    o: &CatalogueObject,
    length_unit_mpc_h: f64,
    kind: &str,
    g: usize,
) -> Result<(), HaloError> {
    let l = snap.box_mpc_h;
    let tol = 1e-5 * l;
    let at = o.pos.map(|x| x * length_unit_mpc_h);
    let dist = |p: &[f64; 3]| {
        let d = separation(p, &at, l);
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    };
    let nearest = idx
        .iter()
        .map(|&i| dist(&snap.pos[i]))
        .fold(f64::INFINITY, f64::min);
    if nearest <= tol {
        return Ok(());
    }
    let raw: Vec<[f64; 3]> = idx.iter().map(|&i| snap.pos[i]).collect();
    let unwrapped = unwrap_around(&raw, &raw[0], l);
    let mut cm = [0.0; 3];
    let mut total = 0.0;
    for (p, &i) in unwrapped.iter().zip(idx) {
        let m = snap.particle_mass(i);
        total += m;
        for k in 0..3 {
            cm[k] += m * p[k];
        }
    }
    let cm = cm.map(|c| c / total);
    let off_cm = dist(&cm);
    if off_cm <= tol {
        return Ok(());
    }
    Err(mismatch(format!(
        "{kind} {g}: the catalogue puts it at ({:.6}, {:.6}, {:.6}) Mpc/h, but its particles \
         {}..{} of the snapshot have their centre of mass {off_cm:.4} Mpc/h away and none \
         nearer than {nearest:.4} Mpc/h: the snapshot is not the group-ordered one this \
         catalogue indexes (GADGET-4 writes it at the same step as the catalogue)",
        at[0],
        at[1],
        at[2],
        o.offset_type[snap.particle_type],
        o.offset_type[snap.particle_type] + o.len_type[snap.particle_type]
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::snapshot::ParticleMass;

    const L: f64 = 10.0;

    /// A group-ordered snapshot: three clumps (6, 4 and 3 particles, IDs descending inside each
    /// so that sorting by ID shows), then 5 field particles; and its catalogue, in kpc/h.
    fn pair() -> (Snapshot, GroupCatalogue) {
        let clumps: [([f64; 3], usize); 3] = [
            ([9.9, 5.0, 5.0], 6),
            ([2.0, 2.0, 2.0], 4),
            ([7.0, 1.0, 8.0], 3),
        ];
        let mut pos = Vec::new();
        let mut groups = Vec::new();
        for (g, (c, n)) in clumps.iter().enumerate() {
            let offset = pos.len() as u64;
            let mut cm = [0.0; 3];
            for k in 0..*n {
                // The first clump straddles x = 0, so its centre of mass needs unwrapping.
                let p = [c[0] + 0.05 * k as f64, c[1] + 0.01 * k as f64, c[2]];
                for d in 0..3 {
                    cm[d] += p[d] / *n as f64;
                }
                pos.push(p.map(|x| x.rem_euclid(L)));
            }
            // Group 0's position is its centre of mass, the others' a member (the potential
            // minimum), as GADGET-4 writes them without and with subhaloes.
            let at = if g == 0 {
                cm.map(|x| x.rem_euclid(L))
            } else {
                pos[offset as usize + 1]
            };
            let mut len_type = [0; 6];
            let mut offset_type = [0; 6];
            len_type[1] = *n as u64;
            offset_type[1] = offset;
            groups.push(CatalogueObject {
                len_type,
                offset_type,
                pos: at.map(|x| x * 1000.0),
                mass: *n as f64,
                group: None,
            });
        }
        for k in 0..5 {
            pos.push([0.5 + k as f64, 9.0, 0.5]);
        }
        let n = pos.len();
        let snap = Snapshot {
            redshift: 0.0,
            scale_factor: 1.0,
            box_mpc_h: L,
            omega_m: 1.0,
            omega_lambda: 0.0,
            h: 0.5,
            particle_type: 1,
            vel: vec![[0.0; 3]; n],
            ids: (0..n as u64).rev().map(|i| i + 100).collect(),
            pos,
            mass: ParticleMass::Uniform(1e10),
        };
        let cat = GroupCatalogue {
            scale_factor: 1.0,
            redshift: 0.0,
            box_size: L * 1000.0,
            groups,
            subhaloes: Vec::new(),
            member_ids: None,
            length_unit_mpc_h: None,
            unstated: Default::default(),
        };
        (snap, cat)
    }

    fn members(snap: &Snapshot, cat: &GroupCatalogue, min_group: usize) -> CatalogueGroups {
        member_groups(cat, CatalogueObjects::Groups, snap, 1e-3, min_group).unwrap()
    }

    fn refusal(snap: &Snapshot, cat: &GroupCatalogue) -> String {
        match member_groups(cat, CatalogueObjects::Groups, snap, 1e-3, 2) {
            Err(HaloError::Catalogue(m)) => m,
            other => panic!("expected a refusal, got {other:?}"),
        }
    }

    #[test]
    fn groups_are_their_offset_ranges_sorted_by_id() {
        let (snap, cat) = pair();
        let got = members(&snap, &cat, 2);
        assert_eq!(got.numbers, [0, 1, 2]);
        assert_eq!(got.groups.group(0), [5, 4, 3, 2, 1, 0]);
        assert_eq!(got.groups.group(1), [9, 8, 7, 6]);
        assert_eq!(got.groups.group(2), [12, 11, 10]);
        for g in 0..3 {
            let ids: Vec<u64> = got.groups.group(g).iter().map(|&i| snap.ids[i]).collect();
            assert!(ids.is_sorted(), "{ids:?}");
        }
        // Groups below min_group are dropped and the rest keep their catalogue numbers.
        let got = members(&snap, &cat, 4);
        assert_eq!(got.numbers, [0, 1]);
    }

    #[test]
    fn subhaloes_are_read_from_their_own_table() {
        let (snap, mut cat) = pair();
        cat.subhaloes = vec![CatalogueObject {
            group: Some(0),
            ..cat.groups[0].clone()
        }];
        let got = member_groups(&cat, CatalogueObjects::Subhaloes, &snap, 1e-3, 2).unwrap();
        assert_eq!(got.numbers, [0]);
        assert_eq!(got.groups.group(0).len(), 6);
    }

    #[test]
    fn a_snapshot_not_in_group_order_is_refused() {
        let (mut snap, cat) = pair();
        // Another output's particle order: the same particles, rotated by two.
        snap.pos.rotate_left(2);
        snap.ids.rotate_left(2);
        let msg = refusal(&snap, &cat);
        assert!(
            msg.contains("group 0") && msg.contains("not the group-ordered"),
            "{msg}"
        );
    }

    #[test]
    fn another_output_or_box_is_refused() {
        let (snap, mut cat) = pair();
        cat.scale_factor = 0.5;
        let msg = refusal(&snap, &cat);
        assert!(msg.contains("same output"), "{msg}");
        let (snap, mut cat) = pair();
        cat.box_size = 20_000.0;
        assert!(refusal(&snap, &cat).contains("box"));
    }

    #[test]
    fn ranges_outside_the_snapshot_or_shared_are_refused() {
        let (snap, mut cat) = pair();
        cat.groups[2].offset_type[1] = 17;
        let msg = refusal(&snap, &cat);
        assert!(msg.contains("group 2") && msg.contains("has 18"), "{msg}");
        let (snap, mut cat) = pair();
        cat.groups[1].offset_type[1] = 4;
        let msg = refusal(&snap, &cat);
        assert!(msg.contains("groups 0 and 1 share"), "{msg}");
        let (snap, mut cat) = pair();
        cat.groups[1].offset_type[1] = u64::MAX;
        assert!(refusal(&snap, &cat).contains("group 1"));
    }
}
