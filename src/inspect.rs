//! `ttt inspect`: what a snapshot holds, as JSON — layout, header, ID range, the ID lattice and a
//! summary of the dominant particle type in internal units; or, for a FoF/SUBFIND catalogue, its
//! counts and largest groups (`"kind": "catalogue"`).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::{Value, json};
use ttt_core::snapshot::{Endian, Format, ParticleMass, Snapshot, SnapshotUnits};

use crate::snapfiles::{SnapshotFormat, open_snapshot};

/// Inspects each path with Gadget's default units (kpc/h, 1e10 M☉/h, km/s, u = v/√a) where the
/// file states none (an HDF5 file's own unit attributes win): one JSON object for one path, an
/// array of them for several.
///
/// # Errors
/// The first path that cannot be read, named in the message.
pub fn run_inspect(paths: &[PathBuf]) -> Result<Value> {
    run_inspect_with_units(paths, &SnapshotUnits::default(), None)
}

/// As [`run_inspect`], with the file units given, summarising `particle_type` (by default type
/// 1, dark matter, or the most populous type when a file has no type-1 particles).
///
/// # Errors
/// The first path that cannot be read, named in the message, or a requested particle type the
/// file does not hold.
pub fn run_inspect_with_units(
    paths: &[PathBuf],
    units: &SnapshotUnits,
    particle_type: Option<usize>,
) -> Result<Value> {
    let mut out = paths
        .iter()
        .map(|p| inspect_one(p, units, particle_type))
        .collect::<Result<Vec<_>>>()?;
    Ok(if out.len() == 1 {
        out.remove(0)
    } else {
        Value::Array(out)
    })
}

/// The JSON description of one snapshot (a single file or a multi-file set).
///
/// # Errors
/// When the snapshot cannot be read or converted; the message names the path.
pub fn inspect_one(
    path: &Path,
    units: &SnapshotUnits,
    particle_type: Option<usize>,
) -> Result<Value> {
    if crate::catalogues::names_catalogue(path)? {
        return inspect_catalogue(path);
    }
    let (file, format, files) = open_snapshot(path)?;
    let units = &format.units(units);
    let h = file.header.clone();
    let id_min = file.ids.iter().min().copied();
    let id_max = file.ids.iter().max().copied();
    let box_file = h.box_size;
    // Positions just outside [0, box) pass the reader (see `values::BOX_TOLERANCE`: rounding,
    // lazy wrapping) but are worth knowing.
    let outside = file
        .pos
        .iter()
        .filter(|p| p.iter().any(|&x| !(0.0..box_file).contains(&x)))
        .count();

    // Particles actually read per type, as 64-bit counts (a multi-file total can pass 2³²).
    let offsets = h.type_offsets();
    let counts: [u64; 6] = std::array::from_fn(|t| (offsets[t + 1] - offsets[t]) as u64);

    let (format_name, layout, endian, id_bytes, float_bytes) = match &format {
        SnapshotFormat::Gadget(l) => (
            json!(match l.format {
                Format::One => 1,
                Format::Two => 2,
            }),
            Value::Null,
            l.endian,
            l.id_bytes,
            l.float_bytes,
        ),
        SnapshotFormat::Hdf5(info) => (
            json!("hdf5"),
            json!(info.layout),
            info.endian,
            info.id_bytes,
            info.float_bytes,
        ),
    };
    let mut doc = json!({
        "path": path.display().to_string(),
        "format": format_name,
        "layout": layout,
        "endianness": match endian { Endian::Little => "little", Endian::Big => "big" },
        "id_bytes": id_bytes,
        "float_bytes": float_bytes,
        "files": files,
        // What was read (all parts combined), and what the header claims.
        "npart": counts,
        "npart_total_header": h.npart_total,
        "redshift": h.redshift,
        "scale_factor": h.time,
        "box_file_units": box_file,
        "box_mpc_h": box_file * units.length_mpc_h,
        "omega_m": h.omega0,
        "omega_lambda": h.omega_lambda,
        "h": h.hubble_param,
        "id_min": id_min,
        "id_max": id_max,
        "mass_table": h.mass,
        "mass_table_msun_h": h.mass.map(|m| m * units.mass_msun_h),
        "flags": {
            "sfr": h.flag_sfr,
            "feedback": h.flag_feedback,
            "cooling": h.flag_cooling,
        },
        "units": units,
        // Which units the file itself states (they win over the defaults and the flags); empty
        // for Gadget binary, whose header records none.
        "units_from_file": format.file_units(),
        "positions_outside_box": outside,
        "lattice": Value::Null,
        "particle_type": Value::Null,
    });

    // The summary and lattice are for dark matter (type 1) unless another type is asked for;
    // a file without type-1 particles is summarised by its most populous type.
    let chosen = match particle_type {
        Some(t) if t < 6 && counts[t] > 0 => Some(t),
        Some(t) => anyhow::bail!(
            "{}: no particles of type {t} (counts per type: {counts:?})",
            path.display()
        ),
        None if counts[1] > 0 => Some(1),
        None => (0..6)
            .filter(|&t| counts[t] > 0)
            .max_by_key(|&t| (counts[t], std::cmp::Reverse(t))),
    };
    if let Some(t) = chosen {
        let snap = Snapshot::from_gadget(file, units, t)
            .with_context(|| format!("converting {}", path.display()))?;
        summarise(&snap, &mut doc)?;
    }
    Ok(doc)
}

/// How many of the largest groups' lengths a catalogue's description lists.
const LARGEST_GROUPS: usize = 5;

/// The JSON description of a FoF/SUBFIND catalogue: `"kind": "catalogue"`, what
/// [`CatalogueInfo`](crate::catalogues::CatalogueInfo) holds, and the lengths of the largest
/// groups.
///
/// # Errors
/// When the catalogue cannot be read; the message names the path.
pub fn inspect_catalogue(path: &Path) -> Result<Value> {
    if path.is_file() && crate::filekind::sniff(path)? == crate::filekind::FileKind::RockstarAscii {
        return inspect_rockstar_ascii(path);
    }
    let (cat, info) = crate::catalogues::open_catalogue(path)?;
    let mut lengths: Vec<u64> = cat.groups.iter().map(|g| g.len_type.iter().sum()).collect();
    lengths.sort_unstable_by(|a, b| b.cmp(a));
    lengths.truncate(LARGEST_GROUPS);
    let mut doc = json!({
        "path": path.display().to_string(),
        "kind": "catalogue",
    });
    if let (Some(d), Value::Object(i)) = (doc.as_object_mut(), serde_json::to_value(&info)?) {
        d.extend(i);
        d.insert("largest_group_lengths".to_string(), json!(lengths));
    }
    Ok(doc)
}

/// The JSON description of one of Rockstar's text catalogues: what its header and rows say,
/// `"members": false`, and where the members it lacks are.
fn inspect_rockstar_ascii(path: &Path) -> Result<Value> {
    let cat = crate::catalogues::read_rockstar_ascii(path)?;
    let format = match cat.kind {
        ttt_core::snapshot::rockstar_ascii::AsciiKind::HalosAscii => "rockstar-ascii",
        ttt_core::snapshot::rockstar_ascii::AsciiKind::OutList => "rockstar-out-list",
    };
    Ok(json!({
        "path": path.display().to_string(),
        "kind": "catalogue",
        "format": format,
        "num_files": 1,
        "n_groups": cat.n_halos,
        "n_subhaloes": Value::Null,
        "n_ids": 0,
        "members": false,
        "scale_factor": cat.scale_factor,
        "redshift": 1.0 / cat.scale_factor - 1.0,
        "box_file_units": cat.box_size,
        "omega_m": cat.cosmology.map(|c| c[0]),
        "omega_lambda": cat.cosmology.map(|c| c[1]),
        "h": cat.cosmology.map(|c| c[2]),
        "particle_mass_msun_h": cat.particle_mass,
        "rockstar_version": cat.version,
        "largest_group_lengths": cat.largest,
        "note": format!(
            "Rockstar's text catalogue: {}",
            ttt_core::snapshot::rockstar_ascii::MEMBERS_ARE_ELSEWHERE
        ),
    }))
}

/// Adds the lattice check and the summary of one particle type to `doc`.
fn summarise(s: &Snapshot, doc: &mut Value) -> Result<()> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &s.pos {
        for c in 0..3 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    let n = s.n_particles();
    let v2: f64 = s.vel.iter().flatten().map(|v| v * v).sum();
    let (uniform, m_lo, m_hi) = match &s.mass {
        ParticleMass::Uniform(m) => (Some(*m), *m, *m),
        ParticleMass::PerParticle(v) => (
            None,
            v.iter().copied().fold(f64::INFINITY, f64::min),
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        ),
    };
    let lattice = match s.lattice() {
        Some(c) => {
            let mut v = serde_json::to_value(c)?;
            v["displaced_lattice"] = json!(c.looks_like_displaced_lattice());
            v
        }
        None => Value::Null,
    };
    let extra = json!({
        "particle_type": s.particle_type,
        "n_particles": n,
        "particle_mass_msun_h": uniform,
        "particle_mass_range_msun_h": [m_lo, m_hi],
        "total_mass_msun_h": s.total_mass(),
        "pos_min_mpc_h": lo,
        "pos_max_mpc_h": hi,
        "vel_rms_kms": (v2 / n as f64).sqrt(),
        "lattice": lattice,
    });
    if let (Some(d), Value::Object(e)) = (doc.as_object_mut(), extra) {
        d.extend(e);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_fixture::FIXTURE;

    #[test]
    fn describes_the_fixture() {
        let v = run_inspect(&[PathBuf::from(format!("{FIXTURE}format1/snapshot_000"))])
            .expect("inspect");
        assert_eq!(v["format"], 1);
        assert_eq!(v["endianness"], "little");
        assert_eq!(
            (v["id_bytes"].as_u64(), v["float_bytes"].as_u64()),
            (Some(4), Some(4))
        );
        assert_eq!(v["files"], 1);
        assert_eq!(v["npart"], json!([0, 32768, 0, 0, 0, 0]));
        assert_eq!(v["redshift"], 50.0);
        assert!((v["box_mpc_h"].as_f64().unwrap() - 10.56875).abs() < 1e-12);
        assert_eq!(
            (v["omega_m"].as_f64(), v["h"].as_f64()),
            (Some(1.0), Some(0.5))
        );
        assert_eq!(
            (v["id_min"].as_u64(), v["id_max"].as_u64()),
            (Some(1), Some(32768))
        );
        let m = v["particle_mass_msun_h"].as_f64().unwrap();
        assert!((m / 0.99964309e10 - 1.0).abs() < 1e-8);
        assert_eq!(v["lattice"]["order"], "x_slowest");
        assert_eq!(v["lattice"]["id_offset"], 1);
        assert_eq!(v["lattice"]["half_cell"], false);
        assert_eq!(v["lattice"]["displaced_lattice"], true);
        for key in [
            "scale_factor",
            "omega_lambda",
            "mass_table",
            "pos_min_mpc_h",
            "pos_max_mpc_h",
        ] {
            assert!(!v[key].is_null(), "{key}");
        }
    }

    #[test]
    fn the_lattice_report_tells_ics_from_an_evolved_state_by_crossed_orbits() {
        let lattice = |name: &str| {
            let v =
                run_inspect(&[PathBuf::from(format!("{FIXTURE}format1/{name}"))]).expect("inspect");
            v["lattice"].clone()
        };
        let (ic, z3) = (lattice("snapshot_000"), lattice("snapshot_001"));
        assert_eq!(ic["displaced_lattice"], true);
        assert_eq!(ic["crossed_fraction"], 0.0);
        // z = 3 is 1.2 spacings rms from its sites, and orbits have crossed.
        assert_eq!(z3["displaced_lattice"], false);
        assert!(z3["crossed_fraction"].as_f64().unwrap() > 1e-3, "{z3}");
        assert!(
            z3["rms_displacement_over_spacing"].as_f64().unwrap() > 1.0,
            "{z3}"
        );
    }

    #[test]
    fn several_paths_give_an_array_and_errors_name_the_path() {
        let paths = [
            PathBuf::from(format!("{FIXTURE}format2/snapshot_005")),
            PathBuf::from(format!("{FIXTURE}format1/snapshot_005")),
        ];
        let v = run_inspect(&paths).expect("inspect");
        let a = v.as_array().expect("array");
        assert_eq!(a.len(), 2);
        assert_eq!(
            (a[0]["format"].as_u64(), a[1]["format"].as_u64()),
            (Some(2), Some(1))
        );
        assert_eq!(a[0]["lattice"]["displaced_lattice"], false);
        assert_eq!(a[0]["redshift"], 0.0);

        let cat = PathBuf::from(format!("{FIXTURE}format1/fof_subhalo_tab_005"));
        let v = run_inspect(&[cat]).expect("a catalogue is described");
        assert_eq!(
            (v["kind"].as_str(), v["format"].as_str()),
            (Some("catalogue"), Some("1"))
        );

        let bad = PathBuf::from(format!("{FIXTURE}parameters-usedvalues.txt"));
        let msg = format!("{:#}", run_inspect(&[bad]).unwrap_err());
        assert!(msg.contains("parameters-usedvalues.txt"), "{msg}");
    }
}
