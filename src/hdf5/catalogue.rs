//! GADGET-4's FoF/SUBFIND catalogues in HDF5 (`fof_subhalo_tab_NNN.hdf5`), read into the
//! core's [`CataloguePart`] and checked as the binary reader checks its blocks: the header's
//! counts against every table's shape, lengths and offsets not negative, each object's per-type
//! lengths summing to its length, then [`fof_tab::check_part`].

use std::path::Path;

use hdf5_pure::{Dataset, File};
use ttt_core::halo::catalogue::CatalogueObject;
use ttt_core::snapshot::fof_tab::{self, CatalogueHeader, CataloguePart};

use super::{Attrs, Hdf5Error, check_not_truncated, floats, group_attrs, ints, lib_error};

/// Why a file whose header lacks `Ngroups_Total` is not a catalogue.
fn not_a_catalogue(header: &Attrs) -> String {
    if header.contains_key("NumPart_ThisFile") {
        "the header has NumPart_ThisFile and no Ngroups_Total: a snapshot, not a group catalogue"
            .to_string()
    } else {
        "the header has no Ngroups_Total: not a FoF/SUBFIND group catalogue".to_string()
    }
}

/// The file count a catalogue file's header states (`Header/NumFiles`), reading nothing else.
///
/// # Errors
/// [`Hdf5Error::Invalid`] for a file without a readable, non-negative `Header/NumFiles`.
pub fn catalogue_num_files(path: &Path) -> Result<u32, Hdf5Error> {
    let name = path.display().to_string();
    let invalid = |detail: String| Hdf5Error::Invalid {
        path: name.clone(),
        detail,
    };
    let file = File::open_streaming(path).map_err(|e| lib_error(&name, "opening", e))?;
    let header = group_attrs(&file, "Header")
        .ok_or_else(|| invalid("no readable Header group: not a group catalogue".to_string()))?;
    if !header.contains_key("Ngroups_Total") {
        return Err(invalid(not_a_catalogue(&header)));
    }
    let v = header
        .get("NumFiles")
        .ok_or_else(|| invalid("the header has no NumFiles".to_string()))?;
    match ints(v).map(|(x, _)| x).as_deref() {
        Some([n]) => u32::try_from(*n)
            .map_err(|_| invalid(format!("Header/NumFiles = {n} is not a file count"))),
        _ => Err(invalid(format!(
            "Header/NumFiles is {v:?}, expected an integer"
        ))),
    }
}

/// Reads one file of a GADGET-4 FoF/SUBFIND catalogue in HDF5: the header's counts, totals and
/// cosmology, and the groups' and subhaloes' lengths, offsets, positions, masses and group
/// numbers, with their shapes checked against the counts, lengths and offsets not negative, each
/// object's per-type lengths summing to its length, and then [`fof_tab::check_part`].
///
/// # Errors
/// [`Hdf5Error::Invalid`] naming the attribute or dataset for a file that is not a catalogue,
/// is truncated, or holds values that cannot be right; [`Hdf5Error::Io`] for a disk error.
pub fn read_catalogue_part(path: &Path) -> Result<CataloguePart, Hdf5Error> {
    let name = path.display().to_string();
    let invalid = |detail: String| Hdf5Error::Invalid {
        path: name.clone(),
        detail,
    };
    let file = File::open_streaming(path).map_err(|e| lib_error(&name, "opening", e))?;
    check_not_truncated(&file, &invalid)?;
    let header = file.group("Header").and_then(|g| g.attrs()).map_err(|e| {
        invalid(format!(
            "no readable Header group ({e}): not a FoF/SUBFIND group catalogue"
        ))
    })?;
    if !header.contains_key("Ngroups_Total") {
        return Err(invalid(not_a_catalogue(&header)));
    }
    let count = |key: &str| -> Result<u64, Hdf5Error> {
        let v = header
            .get(key)
            .ok_or_else(|| invalid(format!("the header has no {key}")))?;
        match ints(v).map(|(x, _)| x).as_deref() {
            Some([n]) => {
                u64::try_from(*n).map_err(|_| invalid(format!("Header/{key} = {n} is negative")))
            }
            _ => Err(invalid(format!(
                "Header/{key} is {v:?}, expected an integer"
            ))),
        }
    };
    let number = |key: &str| -> Result<f64, Hdf5Error> {
        let v = header
            .get(key)
            .ok_or_else(|| invalid(format!("the header has no {key}")))?;
        match floats(v).as_deref() {
            Some([x]) => Ok(*x),
            _ => Err(invalid(format!(
                "Header/{key} is {v:?}, expected one number"
            ))),
        }
    };
    let num_files = count("NumFiles")?;
    let h = CatalogueHeader {
        n_groups: count("Ngroups_ThisFile")?,
        n_subhaloes: count("Nsubhalos_ThisFile")?,
        n_ids: count("Nids_ThisFile")?,
        n_groups_total: count("Ngroups_Total")?,
        n_subhaloes_total: count("Nsubhalos_Total")?,
        n_ids_total: count("Nids_Total")?,
        num_files: u32::try_from(num_files)
            .map_err(|_| invalid(format!("Header/NumFiles = {num_files} is too large")))?,
        time: number("Time")?,
        redshift: number("Redshift")?,
        box_size: number("BoxSize")?,
    };
    h.validate().map_err(|e| invalid(format!("header: {e}")))?;
    let groups = catalogue_objects(&file, &invalid, "Group", h.n_groups, "Ngroups_ThisFile")?;
    let subhaloes = catalogue_objects(
        &file,
        &invalid,
        "Subhalo",
        h.n_subhaloes,
        "Nsubhalos_ThisFile",
    )?;
    let part = h.into_part(groups, subhaloes, None);
    fof_tab::check_part(&part).map_err(|f| {
        let (table, kind) = if f.field.starts_with("Subhalo") {
            ("Subhalo", "subhalo")
        } else {
            ("Group", "group")
        };
        match f.index {
            Some(i) => invalid(format!("{table}/{}: {kind} {i}: {}", f.field, f.detail)),
            None => invalid(format!("{table}/{}: {}", f.field, f.detail)),
        }
    })?;
    Ok(part)
}

/// The objects of one table (`Group` or `Subhalo`) of a catalogue file, `n` of them as the
/// header's `count_key` says. A table with no rows may have no datasets at all: GADGET-4 writes
/// none for an empty table.
fn catalogue_objects(
    file: &File,
    invalid: &dyn Fn(String) -> Hdf5Error,
    table: &str,
    n: u64,
    count_key: &str,
) -> Result<Vec<CatalogueObject>, Hdf5Error> {
    let open = |field: &str, width: u64| -> Result<Option<Dataset>, Hdf5Error> {
        let full = format!("{table}/{table}{field}");
        let d = match file.dataset(&full) {
            Ok(d) => d,
            Err(_) if n == 0 => return Ok(None),
            Err(e) => {
                return Err(invalid(format!(
                    "Header/{count_key} = {n}, but {full} cannot be opened: {e}"
                )));
            }
        };
        let shape = d
            .shape()
            .map_err(|e| invalid(format!("{full}: cannot read its shape: {e}")))?;
        let ok = if width == 1 {
            shape == [n] || shape == [n, 1]
        } else {
            shape == [n, width]
        };
        if !ok {
            return Err(invalid(format!(
                "{full} has shape {shape:?}, but Header/{count_key} = {n} implies [{n}{}]",
                if width == 1 {
                    String::new()
                } else {
                    format!(", {width}")
                }
            )));
        }
        Ok(Some(d))
    };
    let read_err = |field: &str, e: hdf5_pure::Error| {
        invalid(format!("{table}/{table}{field}: cannot be read: {e}"))
    };
    // A dataset read whole must hold what its checked shape says.
    let counted = |field: &str, width: u64, read: usize| {
        let want = n.saturating_mul(width);
        if read as u64 == want {
            Ok(())
        } else {
            Err(invalid(format!(
                "{table}/{table}{field}: read {read} values, expected {want}"
            )))
        }
    };
    let ints = |field: &str, width: u64| -> Result<Option<Vec<i64>>, Hdf5Error> {
        let Some(d) = open(field, width)? else {
            return Ok(None);
        };
        let v = d.read_i64().map_err(|e| read_err(field, e))?;
        counted(field, width, v.len())?;
        if let Some(i) = v.iter().position(|&x| x < 0) {
            return Err(invalid(format!(
                "{table}/{table}{field}: {} {}: negative value {}",
                table.to_ascii_lowercase(),
                i as u64 / width,
                v[i]
            )));
        }
        Ok(Some(v))
    };
    let reals = |field: &str, width: u64| -> Result<Option<Vec<f64>>, Hdf5Error> {
        let Some(d) = open(field, width)? else {
            return Ok(None);
        };
        let v = d.read_f64().map_err(|e| read_err(field, e))?;
        counted(field, width, v.len())?;
        Ok(Some(v))
    };
    let len = ints("Len", 1)?;
    let len_type = ints("LenType", 6)?;
    let offset_type = ints("OffsetType", 6)?;
    let pos = reals("Pos", 3)?;
    let mass = reals("Mass", 1)?;
    let group_nr = if table == "Subhalo" {
        ints("GroupNr", 1)?
    } else {
        None
    };
    let (Some(len), Some(len_type), Some(offset_type), Some(pos), Some(mass)) =
        (len, len_type, offset_type, pos, mass)
    else {
        if n == 0 {
            return Ok(Vec::new());
        }
        // `open` refuses a missing dataset when there are rows.
        return Err(invalid(format!("{table}: datasets missing")));
    };
    let n = n as usize;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let lt: [u64; 6] = std::array::from_fn(|t| len_type[6 * i + t] as u64);
        let sum: u64 = lt.iter().sum();
        if sum != len[i] as u64 {
            return Err(invalid(format!(
                "{table}/{table}LenType: {} {i}: the lengths per type {lt:?} sum to {sum}, \
                 {table}/{table}Len says {}",
                table.to_ascii_lowercase(),
                len[i]
            )));
        }
        out.push(CatalogueObject {
            len_type: lt,
            offset_type: std::array::from_fn(|t| offset_type[6 * i + t] as u64),
            pos: [pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]],
            mass: mass[i],
            group: group_nr.as_ref().map(|g| g[i] as u64),
        });
    }
    Ok(out)
}
