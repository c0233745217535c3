//! VELOCIraptor's catalogues, as VELOCIraptor-STF 1.60 writes them (`src/io.cxx`,
//! `WriteGroupCatalog`, `WriteHierarchy` and `WriteProperties`; the names and types in
//! `src/allvars.h`, `DataGroupNames`, and `src/allvars.cxx`, `PropDataHeader`): per output, the
//! files `<prefix>.catalog_groups`, `<prefix>.catalog_particles`,
//! `<prefix>.catalog_particles.unbound` and `<prefix>.properties` (each with `.<task>` after
//! it when written by several MPI tasks, `File_id` of `Num_of_files`). The shell reads them
//! (HDF5: the shell's `hdf5` module) into the plain values here, and [`to_catalogue`] makes the
//! catalogue.
//!
//! - `catalog_groups`: per object `Group_Size` (its bound and unbound particles), `Offset` into
//!   the file's `catalog_particles` and `Offset_unbound` into its `catalog_particles.unbound`,
//!   both counted within the file; `Number_of_substructures_in_halo` and `Parent_halo_ID`
//!   (the `ID` of the object it lies directly inside, -1 for a field halo).
//! - `catalog_particles` (`.unbound`): `Num_of_particles_in_groups` and `Particle_IDs`, the
//!   objects' bound (unbound) member IDs in object order, so that object `i`'s bound members
//!   run from `Offset[i]` to `Offset[i + 1]` (the last to the end), likewise the unbound.
//! - `properties`: per object `ID`, `hostHaloID` (-1 for a field halo), `Xc`/`Yc`/`Zc`, a mass
//!   (`Mass_tot`) and a radius (`R_200crit`, else `R_size`, else `Rmax`); at the root
//!   `Cosmological_Sim`, `Comoving_or_Physical` (1: comoving, little-h units, `h/a` applied by
//!   `ConverttoComove`; 0: physical, no h), `Time` (the scale factor), `Period` (the box, in
//!   the same units) and `Length_unit_to_kpc`; `h` is in `SimulationInfo/h_val`.
//!
//! Each particle is listed once, under the object it is bound to (or unbound in), so a host's
//! members are its own and its subhaloes' ([`from_listed`]).

use super::SnapshotError;
use crate::halo::catalogue::{GroupCatalogue, ListedObject, Unstated, from_listed};

fn bad(detail: impl Into<String>) -> SnapshotError {
    SnapshotError::NotFinder {
        finder: "VELOCIraptor",
        detail: detail.into(),
    }
}

/// One file's `catalog_groups`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VrGroups {
    /// `File_id`.
    pub file_id: u32,
    /// `Num_of_files`.
    pub num_files: u32,
    /// `Total_num_of_groups`.
    pub total_groups: u64,
    /// `Group_Size`.
    pub group_size: Vec<u64>,
    /// `Offset`.
    pub offset: Vec<u64>,
    /// `Offset_unbound`.
    pub offset_unbound: Vec<u64>,
    /// `Parent_halo_ID`.
    pub parent_halo_id: Vec<i64>,
}

/// One file's `catalog_particles` or `catalog_particles.unbound`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct VrParticles {
    /// `File_id`.
    pub file_id: u32,
    /// `Num_of_files`.
    pub num_files: u32,
    /// `Num_of_particles_in_groups` as the file states it.
    pub n_stated: u64,
    /// `Particle_IDs`.
    pub ids: Vec<u64>,
}

/// How a `properties` file states its lengths.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VrUnits {
    /// `Cosmological_Sim` is 1: `Time` is a scale factor.
    pub cosmological: bool,
    /// `Comoving_or_Physical` is 1: comoving little-h lengths; 0: physical.
    pub comoving: bool,
    /// `Length_unit_to_kpc`.
    pub length_unit_to_kpc: f64,
    /// `SimulationInfo/h_val`, when stated.
    pub h: Option<f64>,
    /// `Time`: the scale factor.
    pub time: f64,
    /// `Period`: the box side, in the file's length unit.
    pub period: f64,
}

/// One file's `properties`.
#[derive(Debug, Clone, PartialEq)]
pub struct VrProperties {
    /// `File_id`.
    pub file_id: u32,
    /// `Num_of_files`.
    pub num_files: u32,
    /// The root attributes.
    pub units: VrUnits,
    /// `ID`.
    pub id: Vec<u64>,
    /// `hostHaloID`.
    pub host_halo_id: Vec<i64>,
    /// `Xc`, `Yc`, `Zc`.
    pub pos: Vec<[f64; 3]>,
    /// `Mass_tot`.
    pub mass: Vec<f64>,
    /// `R_200crit` (or `R_size`, `Rmax`).
    pub radius: Vec<f64>,
}

/// One file of a VELOCIraptor set: its four files' contents.
#[derive(Debug, Clone, PartialEq)]
pub struct VrFile {
    /// `catalog_groups`.
    pub groups: VrGroups,
    /// `catalog_particles`.
    pub bound: VrParticles,
    /// `catalog_particles.unbound`.
    pub unbound: VrParticles,
    /// `properties`.
    pub properties: VrProperties,
}

impl VrUnits {
    /// The length unit in comoving Mpc/h: `Length_unit_to_kpc` / 1000, times `h / a` for
    /// physical lengths.
    ///
    /// # Errors
    /// When the units cannot be established: not a cosmological run, a unit or scale factor
    /// that is not positive, physical lengths without `h`.
    pub fn length_unit_mpc_h(&self) -> Result<f64, SnapshotError> {
        if !self.cosmological {
            return Err(bad(
                "Cosmological_Sim = 0: Time is not a scale factor, so the output cannot be \
                 paired with a cosmological snapshot",
            ));
        }
        let u = self.length_unit_to_kpc;
        if !(u.is_finite() && u > 0.0) {
            return Err(bad(format!(
                "Length_unit_to_kpc = {u} is not a length unit"
            )));
        }
        let a = self.time;
        if !(a.is_finite() && a > 0.0 && a <= 1.5) {
            return Err(bad(format!("Time = {a} is not a scale factor")));
        }
        let kpc = u * 1e-3;
        if self.comoving {
            return Ok(kpc);
        }
        match self.h {
            Some(h) if h.is_finite() && h > 0.0 => Ok(kpc * h / a),
            Some(h) => Err(bad(format!(
                "SimulationInfo/h_val = {h} is not a Hubble parameter"
            ))),
            None => Err(bad(
                "Comoving_or_Physical = 0 (physical lengths) but no SimulationInfo/h_val: the \
                 lengths cannot be put in comoving Mpc/h",
            )),
        }
    }
}

/// The catalogue of a whole VELOCIraptor set, its files in `File_id` order.
///
/// # Errors
/// A file missing from the set or twice, files of different sets or outputs, counts that
/// disagree, offsets or sizes past the end of the member lists, IDs listed for two objects or
/// none, parents that are no object's `ID`, units that cannot be established. Messages name
/// the file, the object and the dataset.
pub fn to_catalogue(files: &[VrFile]) -> Result<GroupCatalogue, SnapshotError> {
    let Some(first) = files.first() else {
        return Err(bad("no files"));
    };
    let n_files = first.groups.num_files;
    if files.len() != n_files as usize {
        return Err(bad(format!(
            "Num_of_files = {n_files}, but {} file(s) were given",
            files.len()
        )));
    }
    let units = first.properties.units;
    let unit = units.length_unit_mpc_h()?;
    let inconsistent = SnapshotError::Inconsistent;
    let mut objects: Vec<ListedObject> = Vec::new();
    let mut ids: Vec<u64> = Vec::new();
    let mut parents: Vec<i64> = Vec::new();
    for (k, f) in files.iter().enumerate() {
        let g = &f.groups;
        let p = &f.properties;
        for (what, id, num) in [
            ("catalog_groups", g.file_id, g.num_files),
            ("catalog_particles", f.bound.file_id, f.bound.num_files),
            (
                "catalog_particles.unbound",
                f.unbound.file_id,
                f.unbound.num_files,
            ),
            ("properties", p.file_id, p.num_files),
        ] {
            if id as usize != k || num != n_files {
                return Err(bad(format!(
                    "file {k} of the set: its {what} says File_id = {id} of Num_of_files = \
                     {num} (a file of the set missing, or one of another set)"
                )));
            }
        }
        if p.units != units {
            return Err(inconsistent(format!(
                "file {k}'s properties state other units or another time than file 0's: \
                 {:?} against {units:?}",
                p.units
            )));
        }
        let n = g.group_size.len();
        for (what, len) in [
            ("Offset", g.offset.len()),
            ("Offset_unbound", g.offset_unbound.len()),
            ("Parent_halo_ID", g.parent_halo_id.len()),
            ("properties ID", p.id.len()),
            ("properties hostHaloID", p.host_halo_id.len()),
            ("properties Xc", p.pos.len()),
            ("properties mass", p.mass.len()),
            ("properties radius", p.radius.len()),
        ] {
            if len != n {
                return Err(inconsistent(format!(
                    "file {k}: catalog_groups has {n} objects (Group_Size), {what} {len}"
                )));
            }
        }
        for (what, list) in [
            ("catalog_particles", &f.bound),
            ("catalog_particles.unbound", &f.unbound),
        ] {
            if list.ids.len() as u64 != list.n_stated {
                return Err(bad(format!(
                    "file {k}: {what} says Num_of_particles_in_groups = {}, but Particle_IDs \
                     holds {} (a truncated file)",
                    list.n_stated,
                    list.ids.len()
                )));
            }
        }
        let span = |offsets: &[u64], total: usize, i: usize, what: &str| {
            let start = offsets[i];
            let end = offsets.get(i + 1).copied().unwrap_or(total as u64);
            if start > end || end > total as u64 {
                return Err(bad(format!(
                    "file {k}: object {i}'s {what} runs from {start} to {end}, past the {total} \
                     IDs listed (offsets out of order or past the end)"
                )));
            }
            Ok(start as usize..end as usize)
        };
        for i in 0..n {
            let b = span(&g.offset, f.bound.ids.len(), i, "Offset")?;
            let u = span(&g.offset_unbound, f.unbound.ids.len(), i, "Offset_unbound")?;
            let listed = (b.len() + u.len()) as u64;
            if listed != g.group_size[i] {
                return Err(inconsistent(format!(
                    "file {k}: object {i} (ID {}) has Group_Size = {}, but its offsets list {} \
                     bound and {} unbound IDs",
                    p.id[i],
                    g.group_size[i],
                    b.len(),
                    u.len()
                )));
            }
            if (g.parent_halo_id[i] == -1) != (p.host_halo_id[i] == -1) {
                return Err(inconsistent(format!(
                    "file {k}: object {i} (ID {}) has Parent_halo_ID = {} but hostHaloID = {}: \
                     catalog_groups and properties are not of one run",
                    p.id[i], g.parent_halo_id[i], p.host_halo_id[i]
                )));
            }
            let mut members = f.bound.ids[b].to_vec();
            members.extend_from_slice(&f.unbound.ids[u]);
            objects.push(ListedObject {
                pos: p.pos[i],
                mass: p.mass[i],
                radius: p.radius[i],
                parent: None,
                members,
            });
            ids.push(p.id[i]);
            parents.push(g.parent_halo_id[i]);
        }
    }
    if objects.len() as u64 != first.groups.total_groups {
        return Err(bad(format!(
            "Total_num_of_groups = {}, but the set's files hold {} objects",
            first.groups.total_groups,
            objects.len()
        )));
    }
    let index: std::collections::HashMap<u64, usize> =
        ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
    if index.len() != ids.len() {
        return Err(inconsistent("two objects have the same ID".to_string()));
    }
    for (i, &parent) in parents.iter().enumerate() {
        if parent == -1 {
            continue;
        }
        match u64::try_from(parent).ok().and_then(|p| index.get(&p)) {
            Some(&p) if p != i => objects[i].parent = Some(p),
            _ => {
                return Err(inconsistent(format!(
                    "object ID {} has Parent_halo_ID = {parent}, which is no other object's ID",
                    ids[i]
                )));
            }
        }
    }
    let mut seen = std::collections::HashSet::new();
    for (o, id) in objects.iter().zip(&ids) {
        if let Some(dup) = o.members.iter().find(|&&m| !seen.insert(m)) {
            return Err(inconsistent(format!(
                "particle ID {dup} is listed twice (the second time for object ID {id})"
            )));
        }
    }
    let listed = from_listed(&objects).map_err(|i| {
        inconsistent(format!(
            "the Parent_halo_ID chain of object ID {} does not end at a field halo (a loop)",
            ids[i]
        ))
    })?;
    let a = units.time;
    Ok(GroupCatalogue {
        scale_factor: a,
        redshift: 1.0 / a - 1.0,
        // `Period` is in the file's length unit, like the positions.
        box_size: units.period,
        groups: listed.groups,
        subhaloes: listed.subhaloes,
        member_ids: Some(listed.members),
        length_unit_mpc_h: Some(unit),
        unstated: Unstated::default(),
    })
}

/// The numbers of one of VELOCIraptor's ASCII files (`WriteGroupCatalog` with `OUTASCII`):
/// `ThisTask NProcs`, then `n ntot`, then one value a line. Returns `(task, tasks, n, ntot)`
/// and the values after the header.
fn ascii_numbers(text: &str, name: &str) -> Result<([u64; 4], Vec<i64>), SnapshotError> {
    let mut words = text.split_ascii_whitespace();
    let mut head = [0u64; 4];
    for (i, h) in head.iter_mut().enumerate() {
        let w = words.next().ok_or_else(|| {
            bad(format!(
                "{name}: the header ends after {i} of its 4 numbers"
            ))
        })?;
        *h = w
            .parse()
            .map_err(|_| bad(format!("{name}: header number {i} is {w:?}")))?;
    }
    let values = words
        .enumerate()
        .map(|(i, w)| {
            w.parse::<i64>()
                .map_err(|_| bad(format!("{name}: value {i} after the header is {w:?}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((head, values))
}

fn file_numbers(task: u64, tasks: u64, name: &str) -> Result<(u32, u32), SnapshotError> {
    match (u32::try_from(task), u32::try_from(tasks)) {
        (Ok(t), Ok(n)) if t < n => Ok((t, n)),
        _ => Err(bad(format!(
            "{name}: File_id = {task} of Num_of_files = {tasks}: not a file of the set"
        ))),
    }
}

/// An ASCII `catalog_groups`: the header, then `Group_Size`, `Offset`, `Offset_unbound`,
/// and the hierarchy `WriteHierarchy` appends (`Number_of_substructures_in_halo`, then
/// `Parent_halo_ID`), each one value a line per object.
///
/// # Errors
/// A header or value that is no integer, or a count of values other than five per object.
pub fn parse_ascii_groups(text: &str, name: &str) -> Result<VrGroups, SnapshotError> {
    let ([task, tasks, n, total], v) = ascii_numbers(text, name)?;
    let (file_id, num_files) = file_numbers(task, tasks, name)?;
    if v.len() as u64 != n.saturating_mul(5) {
        return Err(bad(format!(
            "{name}: {n} objects need 5 × {n} values (sizes, offsets, unbound offsets,              substructure counts, parents), the file holds {} (a truncated file?)",
            v.len()
        )));
    }
    let n = n as usize;
    let column = |k: usize, what: &str| -> Result<Vec<u64>, SnapshotError> {
        v[k * n..(k + 1) * n]
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                u64::try_from(x).map_err(|_| bad(format!("{name}: object {i}'s {what} is {x}")))
            })
            .collect()
    };
    Ok(VrGroups {
        file_id,
        num_files,
        total_groups: total,
        group_size: column(0, "Group_Size")?,
        offset: column(1, "Offset")?,
        offset_unbound: column(2, "Offset_unbound")?,
        parent_halo_id: v[4 * n..5 * n].to_vec(),
    })
}

/// An ASCII `catalog_particles` (or `.unbound`): the header, then one ID a line.
///
/// # Errors
/// A header or ID that is no integer, a negative ID.
pub fn parse_ascii_particles(text: &str, name: &str) -> Result<VrParticles, SnapshotError> {
    let ([task, tasks, n, _], v) = ascii_numbers(text, name)?;
    let (file_id, num_files) = file_numbers(task, tasks, name)?;
    let ids = v
        .iter()
        .enumerate()
        .map(|(i, &x)| {
            u64::try_from(x).map_err(|_| bad(format!("{name}: Particle_IDs entry {i} is {x}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(VrParticles {
        file_id,
        num_files,
        n_stated: n,
        ids,
    })
}

/// The `name : value # type` lines of VELOCIraptor's `<prefix>.siminfo` or `<prefix>.units`
/// (`WriteSimulationInfo`, `WriteUnitInfo`), which the ASCII and binary variants need: their
/// `.properties` hold neither units nor time.
pub fn parse_info(text: &str) -> std::collections::HashMap<String, String> {
    text.lines()
        .filter_map(|l| {
            let (key, rest) = l.split_once(':')?;
            let value = rest.split('#').next().unwrap_or("").trim();
            Some((key.trim().to_string(), value.to_string()))
        })
        .collect()
}

/// The units of an ASCII or binary set from its `.siminfo` and `.units`. `Period` there is the
/// physical box VELOCIraptor held before `WriteProperties` multiplied it by h/a for comoving
/// output, so it is put in the properties' units the same way.
///
/// # Errors
/// A value missing or not a number, named with its file.
pub fn units_from_info(
    siminfo: &std::collections::HashMap<String, String>,
    units: &std::collections::HashMap<String, String>,
) -> Result<VrUnits, SnapshotError> {
    let number = |m: &std::collections::HashMap<String, String>, file: &str, key: &str| {
        let v = m
            .get(key)
            .ok_or_else(|| bad(format!("{file} states no {key}")))?;
        v.parse::<f64>()
            .map_err(|_| bad(format!("{file}: {key} is {v:?}, not a number")))
    };
    let flag = |m: &std::collections::HashMap<String, String>, file: &str, key: &str| {
        let x = number(m, file, key)?;
        if x == 0.0 || x == 1.0 {
            Ok(x == 1.0)
        } else {
            Err(bad(format!("{file}: {key} is {x}, expected 0 or 1")))
        }
    };
    let cosmological = flag(units, ".units", "Cosmological_Sim")?;
    let comoving = flag(units, ".units", "Comoving_or_Physical")?;
    let (time, h) = if cosmological {
        (
            number(siminfo, ".siminfo", "ScaleFactor")?,
            Some(number(siminfo, ".siminfo", "h_val")?),
        )
    } else {
        (f64::NAN, None)
    };
    let period = number(siminfo, ".siminfo", "Period")?;
    let period = match h {
        Some(h) if comoving => period * h / time,
        _ => period,
    };
    Ok(VrUnits {
        cosmological,
        comoving,
        length_unit_to_kpc: number(units, ".units", "Length_unit_to_kpc")?,
        h,
        time,
        period,
    })
}

/// An ASCII `.properties` (`WriteProperties` with `OUTASCII`): `ThisTask NProcs`, `n ntot`,
/// a line of column names `ID(1) ID_mbp(2) hostHaloID(3) …`, then a row per object; the
/// columns are found by name.
///
/// # Errors
/// A missing column, a row of the wrong width, a value that is no number, a row count other
/// than the header's.
pub fn parse_ascii_properties(
    text: &str,
    name: &str,
    units: VrUnits,
) -> Result<VrProperties, SnapshotError> {
    let mut lines = text.lines();
    let mut header = |what: &str| {
        let l = lines
            .next()
            .ok_or_else(|| bad(format!("{name}: no {what} line")))?;
        let w: Vec<u64> = l
            .split_ascii_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|_| bad(format!("{name}: the {what} line is {l:?}")))?;
        match w.as_slice() {
            [a, b] => Ok((*a, *b)),
            _ => Err(bad(format!("{name}: the {what} line is {l:?}"))),
        }
    };
    let (task, tasks) = header("ThisTask NProcs")?;
    let (n, _) = header("count")?;
    let (file_id, num_files) = file_numbers(task, tasks, name)?;
    let names: Vec<&str> = lines
        .next()
        .ok_or_else(|| bad(format!("{name}: no line of column names")))?
        .split_ascii_whitespace()
        .map(|c| c.split_once('(').map_or(c, |(n, _)| n))
        .collect();
    let col = |want: &str| names.iter().position(|c| *c == want);
    let need = |want: &str| {
        col(want).ok_or_else(|| bad(format!("{name}: no column {want} in its header")))
    };
    let (id, host, x, y, z) = (
        need("ID")?,
        need("hostHaloID")?,
        need("Xc")?,
        need("Yc")?,
        need("Zc")?,
    );
    let radius = ["R_200crit", "R_size", "Rmax"]
        .into_iter()
        .find_map(col)
        .ok_or_else(|| {
            bad(format!(
                "{name}: no radius column (R_200crit, R_size, Rmax)"
            ))
        })?;
    let mass = col("Mass_tot");
    let mut p = VrProperties {
        file_id,
        num_files,
        units,
        id: vec![],
        host_halo_id: vec![],
        pos: vec![],
        mass: vec![],
        radius: vec![],
    };
    for (row, l) in lines.filter(|l| !l.trim().is_empty()).enumerate() {
        let w: Vec<&str> = l.split_ascii_whitespace().collect();
        if w.len() != names.len() {
            return Err(bad(format!(
                "{name}: row {row} has {} values, the header names {} columns",
                w.len(),
                names.len()
            )));
        }
        let f = |c: usize| {
            w[c].parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("{name}: row {row}, {}: {:?}", names[c], w[c])))
        };
        let int = |c: usize| {
            w[c].parse::<i64>()
                .map_err(|_| bad(format!("{name}: row {row}, {}: {:?}", names[c], w[c])))
        };
        p.id.push(
            u64::try_from(int(id)?)
                .map_err(|_| bad(format!("{name}: row {row}: a negative ID")))?,
        );
        p.host_halo_id.push(int(host)?);
        p.pos.push([f(x)?, f(y)?, f(z)?]);
        p.mass.push(mass.map(f).transpose()?.unwrap_or(0.0));
        p.radius.push(f(radius)?);
    }
    if p.id.len() as u64 != n {
        return Err(bad(format!(
            "{name}: the header says {n} objects, the file has {} rows (a truncated file?)",
            p.id.len()
        )));
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One object: its `ID`, `Parent_halo_ID`, bound and unbound member IDs.
    type Obj<'a> = (u64, i64, &'a [u64], &'a [u64]);

    const COMOVING: VrUnits = VrUnits {
        cosmological: true,
        comoving: true,
        length_unit_to_kpc: 1000.0,
        h: Some(0.7),
        time: 0.5,
        period: 100.0,
    };

    /// File `file_id` of `num_files` holding `objects`, laid out as `WriteGroupCatalog` does:
    /// the bound IDs of every object in order, likewise the unbound, each offset counted
    /// within this file; `hostHaloID` -1 exactly where `Parent_halo_ID` is.
    fn file(file_id: u32, num_files: u32, total: u64, objects: &[Obj]) -> VrFile {
        let mut g = VrGroups {
            file_id,
            num_files,
            total_groups: total,
            ..VrGroups::default()
        };
        let mut bound = VrParticles {
            file_id,
            num_files,
            ..VrParticles::default()
        };
        let mut unbound = bound.clone();
        let mut p = VrProperties {
            file_id,
            num_files,
            units: COMOVING,
            id: vec![],
            host_halo_id: vec![],
            pos: vec![],
            mass: vec![],
            radius: vec![],
        };
        for &(id, parent, b, u) in objects {
            g.group_size.push((b.len() + u.len()) as u64);
            g.offset.push(bound.ids.len() as u64);
            g.offset_unbound.push(unbound.ids.len() as u64);
            g.parent_halo_id.push(parent);
            bound.ids.extend_from_slice(b);
            unbound.ids.extend_from_slice(u);
            p.id.push(id);
            p.host_halo_id.push(if parent == -1 { -1 } else { 1 });
            p.pos.push([id as f64, 0.0, 0.0]);
            p.mass.push(1.0);
            p.radius.push(0.5);
        }
        bound.n_stated = bound.ids.len() as u64;
        unbound.n_stated = unbound.ids.len() as u64;
        VrFile {
            groups: g,
            bound,
            unbound,
            properties: p,
        }
    }

    fn members(c: &GroupCatalogue) -> (Vec<Vec<u64>>, Vec<Vec<u64>>) {
        let m = c.member_ids.as_ref().expect("listed by ID");
        let of = |o: &[crate::halo::catalogue::ObjectMembers]| {
            o.iter().map(|r| m.ids[r.start..r.end].to_vec()).collect()
        };
        (of(&m.groups), of(&m.subhaloes))
    }

    fn refused(files: &[VrFile]) -> String {
        to_catalogue(files).unwrap_err().to_string()
    }

    #[test]
    fn velociraptor_members_are_bound_then_unbound_at_each_objects_offsets() {
        let f = file(
            0,
            1,
            2,
            &[(1, -1, &[10, 11], &[12]), (2, -1, &[20], &[21, 22, 23])],
        );
        // The flat lists as the files hold them: [10 11 20] and [12 21 22 23].
        assert_eq!(f.bound.ids, [10, 11, 20]);
        assert_eq!(f.groups.offset, [0, 2]);
        assert_eq!(f.groups.offset_unbound, [0, 1]);
        let c = to_catalogue(&[f]).unwrap();
        let (groups, subs) = members(&c);
        assert_eq!(groups, vec![vec![10, 11, 12], vec![20, 21, 22, 23]]);
        assert!(subs.is_empty());
        assert_eq!(c.groups[1].len_type[1], 4);
        assert_eq!((c.scale_factor, c.redshift, c.box_size), (0.5, 1.0, 100.0));
    }

    #[test]
    fn velociraptor_hosts_hold_their_subhaloes_members_once_and_subhaloes_their_own() {
        // 1 is a field halo; 2 lies in 1 and 3 in 2 (a sub-subhalo); 4 is a field halo.
        let f = file(
            0,
            1,
            4,
            &[
                (1, -1, &[1, 2], &[3]),
                (2, 1, &[4], &[5]),
                (3, 2, &[6, 7], &[]),
                (4, -1, &[8], &[9]),
            ],
        );
        let c = to_catalogue(&[f]).unwrap();
        let (groups, subs) = members(&c);
        assert_eq!(groups, vec![vec![1, 2, 3, 4, 5, 6, 7], vec![8, 9]]);
        assert_eq!(subs, vec![vec![4, 5], vec![6, 7]]);
        // Each subhalo belongs to group 0, the host at the end of its chain.
        assert_eq!(
            c.subhaloes.iter().map(|s| s.group).collect::<Vec<_>>(),
            [Some(0), Some(0)]
        );
    }

    #[test]
    fn velociraptor_lengths_become_comoving_mpc_per_h() {
        // Comoving output: ConverttoComove has already applied h/a, so the values are
        // comoving little-h in units of Length_unit_to_kpc kpc: 1000 kpc → 1 Mpc/h.
        assert_eq!(COMOVING.length_unit_mpc_h().unwrap(), 1.0);
        let kpc = VrUnits {
            length_unit_to_kpc: 1.0,
            ..COMOVING
        };
        assert_eq!(kpc.length_unit_mpc_h().unwrap(), 1e-3);
        // Physical Mpc at a = 0.5 with h = 0.7: 1 Mpc physical is 2 Mpc comoving, 1.4 Mpc/h.
        let physical = VrUnits {
            comoving: false,
            ..COMOVING
        };
        assert!((physical.length_unit_mpc_h().unwrap() - 1.4).abs() < 1e-12);
        // Physical kpc at a = 0.25, h = 0.5: 0.5 / 0.25 / 1000 = 0.002.
        let physical_kpc = VrUnits {
            comoving: false,
            length_unit_to_kpc: 1.0,
            h: Some(0.5),
            time: 0.25,
            ..COMOVING
        };
        assert!((physical_kpc.length_unit_mpc_h().unwrap() - 0.002).abs() < 1e-15);
        // And the catalogue carries it.
        let mut f = file(0, 1, 1, &[(1, -1, &[1], &[])]);
        f.properties.units = physical;
        let c = to_catalogue(&[f]).unwrap();
        assert!((c.length_unit_mpc_h.unwrap() - 1.4).abs() < 1e-12);
        // Units that cannot be established are refused.
        for (units, says) in [
            (
                VrUnits {
                    h: None,
                    ..physical
                },
                "h_val",
            ),
            (
                VrUnits {
                    cosmological: false,
                    ..COMOVING
                },
                "Cosmological_Sim = 0",
            ),
            (
                VrUnits {
                    length_unit_to_kpc: 0.0,
                    ..COMOVING
                },
                "Length_unit_to_kpc",
            ),
        ] {
            let msg = units.length_unit_mpc_h().unwrap_err().to_string();
            assert!(msg.contains(says), "{msg}");
        }
    }

    #[test]
    fn velociraptor_files_of_a_set_join_in_file_order_with_offsets_per_file() {
        // Each file's offsets start at 0; the host of file 1 has its subhalo in file 0 (as a
        // task's halo may be another's host only through IDs).
        let a = file(0, 2, 3, &[(1, -1, &[1], &[2]), (3, 2, &[5], &[6])]);
        let b = file(1, 2, 3, &[(2, -1, &[3, 4], &[7])]);
        assert_eq!(b.groups.offset, [0]);
        let c = to_catalogue(&[a.clone(), b.clone()]).unwrap();
        let (groups, subs) = members(&c);
        assert_eq!(groups, vec![vec![1, 2], vec![3, 4, 7, 5, 6]]);
        assert_eq!(subs, vec![vec![5, 6]]);
        // A file of the set missing, or given in the wrong place.
        let msg = refused(std::slice::from_ref(&a));
        assert!(msg.contains("Num_of_files = 2, but 1 file(s)"), "{msg}");
        let msg = refused(&[b, a]);
        assert!(msg.contains("File_id = 1 of Num_of_files = 2"), "{msg}");
    }

    #[test]
    fn velociraptor_sets_that_lie_are_refused() {
        let good = || file(0, 1, 2, &[(1, -1, &[1, 2], &[3]), (2, -1, &[4], &[5])]);
        // Offsets past the end of the IDs listed (object 0 runs to the next's offset), or out
        // of order.
        let mut f = good();
        f.groups.offset[1] = 7;
        let msg = refused(&[f]);
        assert!(
            msg.contains("object 0's Offset runs from 0 to 7, past the 3"),
            "{msg}"
        );
        let mut f = good();
        f.groups.offset = vec![2, 0];
        let msg = refused(&[f]);
        assert!(msg.contains("object 0's Offset runs from 2 to 0"), "{msg}");
        let mut f = good();
        f.groups.offset_unbound = vec![0, 5];
        let msg = refused(&[f]);
        assert!(
            msg.contains("object 0's Offset_unbound runs from 0 to 5, past the 2"),
            "{msg}"
        );
        // Group_Size against what the offsets list.
        let mut f = good();
        f.groups.group_size[0] = 4;
        let msg = refused(&[f]);
        assert!(
            msg.contains("object 0 (ID 1) has Group_Size = 4, but its offsets list 2 bound and 1"),
            "{msg}"
        );
        // Num_of_particles_in_groups against Particle_IDs.
        let mut f = good();
        f.bound.n_stated = 9;
        let msg = refused(&[f]);
        assert!(msg.contains("Num_of_particles_in_groups = 9"), "{msg}");
        // Tables of different lengths.
        let mut f = good();
        f.properties.radius.pop();
        let msg = refused(&[f]);
        assert!(msg.contains("properties radius 1"), "{msg}");
        // Total_num_of_groups.
        let mut f = good();
        f.groups.total_groups = 3;
        let msg = refused(&[f]);
        assert!(msg.contains("Total_num_of_groups = 3"), "{msg}");
        // A File_id out of range of Num_of_files.
        let mut f = good();
        f.unbound.file_id = 1;
        let msg = refused(&[f]);
        assert!(
            msg.contains("catalog_particles.unbound says File_id = 1 of Num_of_files = 1"),
            "{msg}"
        );
        // A parent loop: 1 in 2 and 2 in 1.
        let mut f = good();
        f.groups.parent_halo_id = vec![2, 1];
        f.properties.host_halo_id = vec![2, 1];
        let msg = refused(&[f]);
        assert!(msg.contains("a loop"), "{msg}");
        // A parent that is no object, and a halo inside itself.
        let mut f = good();
        f.groups.parent_halo_id[1] = 9;
        f.properties.host_halo_id[1] = 9;
        let msg = refused(&[f.clone()]);
        assert!(
            msg.contains("Parent_halo_ID = 9, which is no other"),
            "{msg}"
        );
        f.groups.parent_halo_id[1] = 2;
        let msg = refused(&[f]);
        assert!(
            msg.contains("Parent_halo_ID = 2, which is no other"),
            "{msg}"
        );
        // catalog_groups and properties disagreeing about who is a field halo.
        let mut f = good();
        f.properties.host_halo_id[0] = 2;
        let msg = refused(&[f]);
        assert!(msg.contains("hostHaloID = 2"), "{msg}");
        // A particle listed twice.
        let mut f = good();
        f.unbound.ids[1] = 1;
        let msg = refused(&[f]);
        assert!(msg.contains("particle ID 1 is listed twice"), "{msg}");
    }

    #[test]
    fn velociraptor_ascii_groups_and_particles_parse_as_written() {
        // Two objects, the second inside the first: sizes 3 and 2, offsets 0 2, unbound 0 1.
        let g = "0 1\n2 2\n3\n2\n0\n2\n0\n1\n1\n0\n-1\n1\n";
        let groups = parse_ascii_groups(g, "x.catalog_groups").unwrap();
        assert_eq!(groups.group_size, [3, 2]);
        assert_eq!(groups.offset, [0, 2]);
        assert_eq!(groups.offset_unbound, [0, 1]);
        assert_eq!(groups.parent_halo_id, [-1, 1]);
        assert_eq!(
            (groups.file_id, groups.num_files, groups.total_groups),
            (0, 1, 2)
        );
        let p = parse_ascii_particles("0 1\n3 3\n7\n8\n9\n", "x.catalog_particles").unwrap();
        assert_eq!((p.ids, p.n_stated), (vec![7, 8, 9], 3));
        // Truncated: a value short; a task out of range; a word that is no number.
        let msg = parse_ascii_groups(&g[..g.len() - 2], "x.catalog_groups")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("x.catalog_groups: 2 objects need 5 × 2 values"),
            "{msg}"
        );
        let msg = parse_ascii_particles("2 2\n0 0\n", "p")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("File_id = 2 of Num_of_files = 2"), "{msg}");
        let msg = parse_ascii_particles("0 1\n1 1\n7x\n", "p")
            .unwrap_err()
            .to_string();
        assert!(msg.contains("value 0 after the header is \"7x\""), "{msg}");
        let msg = parse_ascii_particles("0 1\n", "p").unwrap_err().to_string();
        assert!(msg.contains("the header ends after 2"), "{msg}");
    }

    #[test]
    fn velociraptor_ascii_properties_and_info_files_parse_as_written() {
        let siminfo = parse_info(
            "Cosmological_Sim : 1 # int \nScaleFactor : 0.500000 # float \nh_val : 0.700000 # \
             float \nPeriod : 50.000000 # float \n",
        );
        let unit_lines = parse_info(
            "Cosmological_Sim : 1 # int \nComoving_or_Physical : 1 # int \n\
             Length_unit_to_kpc : 1000.000000 # float \n",
        );
        let units = units_from_info(&siminfo, &unit_lines).unwrap();
        // Comoving output: the physical 50 Mpc box × h/a = 70 Mpc/h.
        assert!((units.period - 70.0).abs() < 1e-12, "{units:?}");
        assert_eq!(
            (units.time, units.h, units.comoving),
            (0.5, Some(0.7), true)
        );
        let text = "0 1\n2 2\nID(1) ID_mbp(2) hostHaloID(3) Xc(4) Yc(5) Zc(6) Mass_tot(7) \
                    R_200crit(8) \n1 5 -1 1.5 2.5 3.5 10.0 0.25\n2 6 1 1.0 2.0 3.0 1.0 0.1\n";
        let p = parse_ascii_properties(text, "x.properties", units).unwrap();
        assert_eq!((p.id, p.host_halo_id), (vec![1, 2], vec![-1, 1]));
        assert_eq!(p.pos[0], [1.5, 2.5, 3.5]);
        assert_eq!((p.mass[0], p.radius[1]), (10.0, 0.1));
        // A row lost, a column missing, a value that is no number.
        let msg = parse_ascii_properties(&text[..text.len() - 26], "x.properties", units)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("header says 2 objects, the file has 1 rows"),
            "{msg}"
        );
        let msg = parse_ascii_properties(&text.replace("Xc(4)", "Q(4)"), "x.properties", units)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("no column Xc"), "{msg}");
        let msg = parse_ascii_properties(&text.replace("0.25", "nan"), "x.properties", units)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("row 0, R_200crit"), "{msg}");
        let mut no_h = siminfo.clone();
        no_h.remove("h_val");
        let msg = units_from_info(&no_h, &unit_lines).unwrap_err().to_string();
        assert!(msg.contains(".siminfo states no h_val"), "{msg}");
    }
}
