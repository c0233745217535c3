//! VELOCIraptor's HDF5 catalogues (VELOCIraptor-STF 1.60, `src/io.cxx`): `catalog_groups`,
//! `catalog_particles` (and `.unbound`) hold their counts and tables as datasets at the root;
//! `properties` holds its tables as root datasets and its units and time as root attributes
//! (`h` as `SimulationInfo/h_val`, which VELOCIraptor writes as a string). Read into the
//! core's [`velociraptor`] values, which [`velociraptor::to_catalogue`] checks and joins.

use std::path::Path;

use hdf5_pure::File;
use ttt_core::snapshot::velociraptor::{self, VrGroups, VrParticles, VrProperties, VrUnits};

use super::{Hdf5Error, check_not_truncated, floats, ints, lib_error, string};

/// Which of VELOCIraptor's files an HDF5 file is, by its root datasets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VrKind {
    /// `catalog_groups`: `Group_Size` and `Offset_unbound`.
    Groups,
    /// `catalog_particles` or `.unbound`: `Particle_IDs` and `Num_of_particles_in_groups`.
    Particles,
    /// `properties`: `hostHaloID` and `Xc`.
    Properties,
}

/// Which VELOCIraptor file `file` is, if any.
pub(crate) fn vr_kind(file: &File) -> Option<VrKind> {
    let has = |name: &str| file.dataset(name).is_ok();
    if has("Group_Size") && has("Offset_unbound") {
        Some(VrKind::Groups)
    } else if has("Particle_IDs") && has("Num_of_particles_in_groups") {
        Some(VrKind::Particles)
    } else if has("hostHaloID") && has("Xc") && has("ID") {
        Some(VrKind::Properties)
    } else {
        None
    }
}

struct Reader {
    name: String,
    file: File,
}

impl Reader {
    fn open(path: &Path, want: VrKind) -> Result<Self, Hdf5Error> {
        let name = path.display().to_string();
        let file = File::open_streaming(path).map_err(|e| lib_error(&name, "opening", e))?;
        let r = Reader { name, file };
        check_not_truncated(&r.file, &|d| r.invalid(d))?;
        match vr_kind(&r.file) {
            Some(k) if k == want => Ok(r),
            other => Err(r.invalid(format!(
                "not a VELOCIraptor {want:?} file (its datasets make it {})",
                other.map_or("no VELOCIraptor file".to_string(), |k| format!("{k:?}"))
            ))),
        }
    }

    fn invalid(&self, detail: String) -> Hdf5Error {
        Hdf5Error::Invalid {
            path: self.name.clone(),
            detail,
        }
    }

    fn shape(&self, name: &str) -> Result<Vec<u64>, Hdf5Error> {
        let d = self
            .file
            .dataset(name)
            .map_err(|e| self.invalid(format!("no dataset {name}: {e}")))?;
        d.shape()
            .map_err(|e| self.invalid(format!("{name}: cannot read its shape: {e}")))
    }

    /// A one-dimensional dataset, checked to hold what its shape says.
    fn i64s(&self, name: &str) -> Result<Vec<i64>, Hdf5Error> {
        let shape = self.shape(name)?;
        let d = self.file.dataset(name).expect("opened above");
        let v = d
            .read_i64()
            .map_err(|e| self.invalid(format!("{name}: cannot be read: {e}")))?;
        let want: u64 = shape.iter().product();
        if v.len() as u64 != want || shape.len() > 1 {
            return Err(self.invalid(format!(
                "{name}: read {} values of shape {shape:?}, expected one per object",
                v.len()
            )));
        }
        Ok(v)
    }

    fn u64s(&self, name: &str) -> Result<Vec<u64>, Hdf5Error> {
        let v = self.i64s(name)?;
        if let Some(i) = v.iter().position(|&x| x < 0) {
            return Err(self.invalid(format!("{name}: entry {i}: negative value {}", v[i])));
        }
        Ok(v.into_iter().map(|x| x as u64).collect())
    }

    fn f64s(&self, name: &str) -> Result<Vec<f64>, Hdf5Error> {
        let shape = self.shape(name)?;
        let d = self.file.dataset(name).expect("opened above");
        let v = d
            .read_f64()
            .map_err(|e| self.invalid(format!("{name}: cannot be read: {e}")))?;
        if v.len() as u64 != shape.iter().product::<u64>() || shape.len() > 1 {
            return Err(self.invalid(format!(
                "{name}: read {} values of shape {shape:?}, expected one per object",
                v.len()
            )));
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(self.invalid(format!("{name}: entry {i} is {}", v[i])));
        }
        Ok(v)
    }

    /// A dataset of one value (VELOCIraptor writes its counts so).
    fn scalar(&self, name: &str) -> Result<u64, Hdf5Error> {
        match self.u64s(name)?.as_slice() {
            [x] => Ok(*x),
            other => {
                Err(self.invalid(format!("{name} holds {} values, expected one", other.len())))
            }
        }
    }

    fn file_numbers(&self) -> Result<(u32, u32), Hdf5Error> {
        let id = self.scalar("File_id")?;
        let n = self.scalar("Num_of_files")?;
        match (u32::try_from(id), u32::try_from(n)) {
            (Ok(id), Ok(n)) if id < n => Ok((id, n)),
            _ => Err(self.invalid(format!(
                "File_id = {id} of Num_of_files = {n}: not a file of the set"
            ))),
        }
    }
}

/// Reads a `catalog_groups` file.
///
/// # Errors
/// [`Hdf5Error::Invalid`] naming the dataset for a file that is not one, or is truncated.
pub fn read_groups(path: &Path) -> Result<VrGroups, Hdf5Error> {
    let r = Reader::open(path, VrKind::Groups)?;
    let (file_id, num_files) = r.file_numbers()?;
    let n = r.scalar("Num_of_groups")?;
    let g = VrGroups {
        file_id,
        num_files,
        total_groups: r.scalar("Total_num_of_groups")?,
        group_size: r.u64s("Group_Size")?,
        offset: r.u64s("Offset")?,
        offset_unbound: r.u64s("Offset_unbound")?,
        parent_halo_id: r.i64s("Parent_halo_ID")?,
    };
    if g.group_size.len() as u64 != n {
        return Err(r.invalid(format!(
            "Num_of_groups = {n}, but Group_Size holds {}",
            g.group_size.len()
        )));
    }
    Ok(g)
}

/// Reads a `catalog_particles` or `catalog_particles.unbound` file.
///
/// # Errors
/// As [`read_groups`].
pub fn read_particles(path: &Path) -> Result<VrParticles, Hdf5Error> {
    let r = Reader::open(path, VrKind::Particles)?;
    let (file_id, num_files) = r.file_numbers()?;
    Ok(VrParticles {
        file_id,
        num_files,
        n_stated: r.scalar("Num_of_particles_in_groups")?,
        ids: r.u64s("Particle_IDs")?,
    })
}

/// Reads a `properties` file: its units and time, and the columns [`VrProperties`] holds.
///
/// # Errors
/// As [`read_groups`]; a unit attribute missing or not a number.
pub fn read_properties(path: &Path) -> Result<VrProperties, Hdf5Error> {
    let r = Reader::open(path, VrKind::Properties)?;
    let (file_id, num_files) = r.file_numbers()?;
    let root = r
        .file
        .root()
        .attrs()
        .map_err(|e| r.invalid(format!("the root attributes cannot be read: {e}")))?;
    let number = |key: &str| -> Result<f64, Hdf5Error> {
        let v = root.get(key).ok_or_else(|| {
            r.invalid(format!(
                "no root attribute {key}: the units of its lengths cannot be established"
            ))
        })?;
        match floats(v).as_deref() {
            Some([x]) => Ok(*x),
            _ => Err(r.invalid(format!("{key} is {v:?}, expected one number"))),
        }
    };
    let flag = |key: &str| -> Result<bool, Hdf5Error> {
        let v = root
            .get(key)
            .ok_or_else(|| r.invalid(format!("no root attribute {key}")))?;
        match ints(v).map(|(x, _)| x).as_deref() {
            Some([0]) => Ok(false),
            Some([1]) => Ok(true),
            _ => Err(r.invalid(format!("{key} is {v:?}, expected 0 or 1"))),
        }
    };
    // VELOCIraptor writes SimulationInfo's values as strings; a number is taken too.
    let h = match r
        .file
        .group("SimulationInfo")
        .ok()
        .and_then(|g| g.attrs().ok())
        .and_then(|a| a.get("h_val").cloned())
    {
        None => None,
        Some(v) => Some(
            string(&v)
                .and_then(|s| s.trim().trim_end_matches('\0').parse::<f64>().ok())
                .or_else(|| floats(&v).and_then(|x| x.first().copied()))
                .ok_or_else(|| {
                    r.invalid(format!("SimulationInfo/h_val is {v:?}, expected a number"))
                })?,
        ),
    };
    let units = VrUnits {
        cosmological: flag("Cosmological_Sim")?,
        comoving: flag("Comoving_or_Physical")?,
        length_unit_to_kpc: number("Length_unit_to_kpc")?,
        h,
        time: number("Time")?,
        period: number("Period")?,
    };
    let [x, y, z] = [r.f64s("Xc")?, r.f64s("Yc")?, r.f64s("Zc")?];
    let radius_name = ["R_200crit", "R_size", "Rmax"]
        .into_iter()
        .find(|n| r.file.dataset(n).is_ok())
        .ok_or_else(|| r.invalid("no radius: none of R_200crit, R_size, Rmax".to_string()))?;
    let mass = if r.file.dataset("Mass_tot").is_ok() {
        r.f64s("Mass_tot")?
    } else {
        vec![0.0; x.len()]
    };
    if y.len() != x.len() || z.len() != x.len() {
        return Err(r.invalid(format!(
            "Xc, Yc, Zc hold {}, {}, {} values",
            x.len(),
            y.len(),
            z.len()
        )));
    }
    Ok(VrProperties {
        file_id,
        num_files,
        units,
        id: r.u64s("ID")?,
        host_halo_id: r.i64s("hostHaloID")?,
        pos: (0..x.len()).map(|i| [x[i], y[i], z[i]]).collect(),
        mass,
        radius: r.f64s(radius_name)?,
    })
}

/// Reads one file of the set from its four files.
///
/// # Errors
/// As [`read_groups`], naming the file.
pub fn read_file(
    groups: &Path,
    bound: &Path,
    unbound: &Path,
    properties: &Path,
) -> Result<velociraptor::VrFile, Hdf5Error> {
    Ok(velociraptor::VrFile {
        groups: read_groups(groups)?,
        bound: read_particles(bound)?,
        unbound: read_particles(unbound)?,
        properties: read_properties(properties)?,
    })
}
