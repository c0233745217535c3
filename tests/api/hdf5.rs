//! HDF5 snapshots: the GADGET-4 fixture against the same run's binary files, SWIFT-style files
//! written here with the same library the reader uses (chunked, shuffled, deflated, f64
//! coordinates, peculiar velocities, 64-bit IDs, Mpc and 1e10 M☉ without h, a 3-vector box), a
//! 2-file split, truncated and corrupted files, and `ttt inspect` and `ttt analyze` on them.

use std::path::{Path, PathBuf};

use hdf5_pure::{AttrValue, FileBuilder};
use serde_json::Value;
use tidal_torque::snapfiles::{SnapshotFormat, load_snapshot, open_snapshot};
use ttt_core::snapshot::gadget::{self, GadgetFile};
use ttt_core::snapshot::{ParticleMass, Snapshot, SnapshotUnits, VelocityConvention};

use crate::common::{bad_values, fixture, ttt};

fn binary(name: &str) -> GadgetFile {
    let mut r = std::io::BufReader::new(std::fs::File::open(fixture(name)).unwrap());
    gadget::read_file(&mut r).unwrap().0
}

#[test]
fn the_hdf5_and_binary_fixtures_hold_identical_particles_and_headers() {
    for (bin, h5) in [
        ("format1/snapshot_000", "hdf5/snapshot_000.hdf5"),
        ("format1/snapshot_005", "hdf5/snapshot_005.hdf5"),
    ] {
        let b = binary(bin);
        let (h, format, files) = open_snapshot(&fixture(h5)).expect(h5);
        assert_eq!(files, 1);
        let SnapshotFormat::Hdf5(info) = &format else {
            panic!("{h5} read as {format:?}");
        };
        assert_eq!(serde_json::to_value(info.layout).unwrap(), "gadget4");
        assert_eq!((info.float_bytes, info.id_bytes), (4, 4));
        let (bh, hh) = (&b.header, &h.header);
        assert_eq!(bh.npart, hh.npart, "{h5}");
        assert_eq!(bh.npart_total, hh.npart_total, "{h5}");
        assert_eq!(bh.mass, hh.mass, "{h5}");
        assert_eq!(bh.num_files.max(1), hh.num_files, "{h5}");
        for (name, x, y) in [
            ("time", bh.time, hh.time),
            ("redshift", bh.redshift, hh.redshift),
            ("box", bh.box_size, hh.box_size),
            ("omega0", bh.omega0, hh.omega0),
            ("omega_lambda", bh.omega_lambda, hh.omega_lambda),
            ("h", bh.hubble_param, hh.hubble_param),
        ] {
            assert_eq!(x.to_bits(), y.to_bits(), "{h5}: {name} {x} vs {y}");
        }
        assert!(b.pos == h.pos && b.vel == h.vel, "{h5}: particles differ");
        assert_eq!((&b.ids, &b.masses), (&h.ids, &h.masses), "{h5}");

        // In internal units, through the path an analysis takes: the same snapshot to the bit,
        // whatever units were given (the file's own attributes win over the fallback).
        let from_binary = Snapshot::from_gadget(b, &SnapshotUnits::default(), 1).unwrap();
        let odd = SnapshotUnits {
            length_mpc_h: 7.0,
            mass_msun_h: 3.0,
            velocity_kms: 2.0,
            velocity: VelocityConvention::Peculiar,
        };
        let (from_hdf5, units) = load_snapshot(&fixture(h5), &odd, 1).unwrap();
        assert_eq!(units, SnapshotUnits::default());
        assert!(from_binary == from_hdf5, "{h5}: snapshots differ");
    }
}

/// The fixture's z = 0 particles written as SWIFT would: comoving Mpc (no h), peculiar km/s,
/// 1e10 M☉ (no h), f64 coordinates and masses, f32 velocities, u64 IDs, 7 particle types, a
/// 3-vector box, `Scale-factor` beside a `Time` in internal units. `parts` files, each chunked,
/// shuffled and deflated; returns the path of each.
fn write_swift(dir: &Path, name: &str, parts: usize) -> Vec<PathBuf> {
    write_swift_ids(dir, name, parts, false)
}

/// [`write_swift`], with the IDs stored as signed 64-bit integers when `signed_ids`.
fn write_swift_ids(dir: &Path, name: &str, parts: usize, signed_ids: bool) -> Vec<PathBuf> {
    let b = binary("format1/snapshot_005");
    let h = &b.header;
    let hub = h.hubble_param;
    let a = h.time;
    let n = b.ids.len();
    let mpc = |x: f64| x / 1000.0 / hub;
    let mut out = Vec::new();
    for part in 0..parts {
        let lo = n * part / parts;
        let hi = n * (part + 1) / parts;
        let k = (hi - lo) as u64;
        let pos: Vec<f64> = b.pos[lo..hi].iter().flatten().map(|&x| mpc(x)).collect();
        let vel: Vec<f32> = b.vel[lo..hi]
            .iter()
            .flatten()
            .map(|&u| (u * a.sqrt()) as f32)
            .collect();
        let ids: Vec<u64> = b.ids[lo..hi].to_vec();
        let masses = vec![h.mass[1] / hub; hi - lo];

        let mut f = FileBuilder::new();
        let mut hg = f.create_group("Header");
        hg.set_attr("BoxSize", AttrValue::F64Array(vec![mpc(h.box_size); 3]));
        hg.set_attr("Code", AttrValue::String("SWIFT".into()));
        hg.set_attr("Dimension", AttrValue::I32(3));
        hg.set_attr(
            "NumPart_ThisFile",
            AttrValue::I64Array(vec![0, k as i64, 0, 0, 0, 0, 0]),
        );
        hg.set_attr(
            "NumPart_Total",
            AttrValue::U32Array(vec![0, n as u32, 0, 0, 0, 0, 0]),
        );
        hg.set_attr("NumPart_Total_HighWord", AttrValue::U32Array(vec![0; 7]));
        hg.set_attr("MassTable", AttrValue::F64Array(vec![0.0; 7]));
        hg.set_attr("NumFilesPerSnapshot", AttrValue::I32(parts as i32));
        hg.set_attr("Redshift", AttrValue::F64(h.redshift));
        hg.set_attr("Scale-factor", AttrValue::F64(a));
        hg.set_attr("Time", AttrValue::F64(0.0123));
        f.add_group(hg.finish());
        let mut ug = f.create_group("Units");
        ug.set_attr("Unit length in cgs (U_L)", AttrValue::F64(3.08567758149e24));
        ug.set_attr("Unit mass in cgs (U_M)", AttrValue::F64(1.98841e43));
        ug.set_attr("Unit time in cgs (U_t)", AttrValue::F64(3.08567758149e19));
        ug.set_attr("Unit current in cgs (U_I)", AttrValue::F64(1.0));
        ug.set_attr("Unit temperature in cgs (U_T)", AttrValue::F64(1.0));
        f.add_group(ug.finish());
        let mut cg = f.create_group("Cosmology");
        cg.set_attr("Omega_m", AttrValue::F64(h.omega0));
        cg.set_attr("Omega_lambda", AttrValue::F64(h.omega_lambda));
        cg.set_attr("h", AttrValue::F64(hub));
        f.add_group(cg.finish());
        let mut pt = f.create_group("PartType1");
        pt.create_dataset("Coordinates")
            .with_f64_data(&pos)
            .with_shape(&[k, 3])
            .with_chunks(&[4096, 3])
            .with_shuffle()
            .with_deflate(4)
            .set_attr("a-scale exponent", AttrValue::F32(1.0))
            .set_attr("h-scale exponent", AttrValue::F32(0.0));
        pt.create_dataset("Velocities")
            .with_f32_data(&vel)
            .with_shape(&[k, 3])
            .with_chunks(&[4096, 3])
            .with_shuffle()
            .with_deflate(4)
            .set_attr("a-scale exponent", AttrValue::F32(0.0))
            .set_attr("h-scale exponent", AttrValue::F32(0.0));
        let id_data = pt.create_dataset("ParticleIDs");
        let id_data = if signed_ids {
            let signed: Vec<i64> = ids.iter().map(|&i| i as i64).collect();
            id_data.with_i64_data(&signed)
        } else {
            id_data.with_u64_data(&ids)
        };
        id_data
            .with_shape(&[k])
            .with_chunks(&[4096])
            .with_shuffle()
            .with_deflate(4);
        pt.create_dataset("Masses")
            .with_f64_data(&masses)
            .with_shape(&[k])
            .with_chunks(&[4096])
            .with_shuffle()
            .with_deflate(4)
            .set_attr("h-scale exponent", AttrValue::F32(0.0));
        f.add_group(pt.finish());
        let path = if parts == 1 {
            dir.join(format!("{name}.hdf5"))
        } else {
            dir.join(format!("{name}.{part}.hdf5"))
        };
        f.write(&path).unwrap();
        out.push(path);
    }
    out
}

/// Positions agree modulo the box to `tol` (Mpc/h), velocities to a relative `vtol`.
fn assert_same_physics(a: &Snapshot, b: &Snapshot, tol: f64, vtol: f64) {
    assert_eq!(a.ids, b.ids);
    assert!((a.box_mpc_h - b.box_mpc_h).abs() < 1e-12, "box");
    assert_eq!(
        (a.redshift, a.scale_factor, a.h),
        (b.redshift, b.scale_factor, b.h)
    );
    let l = a.box_mpc_h;
    for (i, (p, q)) in a.pos.iter().zip(&b.pos).enumerate() {
        for c in 0..3 {
            let d = (p[c] - q[c]).rem_euclid(l);
            assert!(d.min(l - d) < tol, "particle {i}: {p:?} vs {q:?}");
        }
    }
    for (i, (v, w)) in a.vel.iter().zip(&b.vel).enumerate() {
        for c in 0..3 {
            assert!(
                (v[c] - w[c]).abs() <= vtol * w[c].abs().max(1.0),
                "particle {i}: {v:?} vs {w:?}"
            );
        }
    }
    for i in 0..a.n_particles() {
        let (m, n) = (a.particle_mass(i), b.particle_mass(i));
        assert!((m / n - 1.0).abs() < 1e-12, "mass {i}: {m} vs {n}");
    }
}

#[test]
fn a_swift_file_reads_back_to_the_binary_files_physics_and_a_split_reads_as_one() {
    let dir = tempfile::tempdir().unwrap();
    let one = write_swift(dir.path(), "swift_005", 1);
    let two = write_swift(dir.path(), "swift_005", 2);
    let (reference, _) = load_snapshot(
        &fixture("format1/snapshot_005"),
        &SnapshotUnits::default(),
        1,
    )
    .unwrap();

    // The fallback units are ignored: the file states every one of them.
    let fallback = SnapshotUnits {
        length_mpc_h: 1.0,
        mass_msun_h: 1.0,
        velocity_kms: 1.0,
        velocity: VelocityConvention::GadgetSqrtA,
    };
    let (swift, units) = load_snapshot(&one[0], &fallback, 1).unwrap();
    assert_eq!(units.velocity, VelocityConvention::Peculiar);
    assert_eq!(units.length_mpc_h, 0.5, "Mpc is h Mpc/h");
    assert_eq!(units.mass_msun_h, 0.5e10, "1e10 M☉ is h 1e10 M☉/h");
    assert_eq!(units.velocity_kms, 1.0);
    assert!(matches!(swift.mass, ParticleMass::PerParticle(_)));
    assert_same_physics(&swift, &reference, 1e-12, 1e-6);

    let (split, _) = load_snapshot(&dir.path().join("swift_005"), &fallback, 1).unwrap();
    assert!(
        split == swift,
        "the 2-file split differs from the single file"
    );
    let (by_part, _) = load_snapshot(&two[1], &fallback, 1).unwrap();
    assert!(by_part == swift, "opened by its part 1");
    let (_, format, files) = open_snapshot(&two[0]).unwrap();
    assert_eq!(files, 2);
    let SnapshotFormat::Hdf5(info) = format else {
        panic!("not HDF5");
    };
    assert_eq!(serde_json::to_value(info.layout).unwrap(), "swift");
    assert_eq!((info.float_bytes, info.id_bytes), (8, 8));

    // A missing part is named.
    std::fs::remove_file(&two[1]).unwrap();
    let msg = format!("{:#}", load_snapshot(&two[0], &fallback, 1).unwrap_err());
    assert!(
        msg.contains("swift_005.1.hdf5") && msg.contains("missing"),
        "{msg}"
    );
}

#[test]
fn signed_ids_which_the_library_converts_read_as_unsigned_ones_do() {
    let dir = tempfile::tempdir().unwrap();
    let unsigned = write_swift_ids(dir.path(), "unsigned", 1, false);
    let signed = write_swift_ids(dir.path(), "signed", 1, true);
    let units = SnapshotUnits::default();
    let (a, _) = load_snapshot(&unsigned[0], &units, 1).unwrap();
    let (b, _) = load_snapshot(&signed[0], &units, 1).unwrap();
    assert!(a == b, "signed IDs read differently");
}

#[test]
fn inspect_reports_hdf5_its_layout_and_the_units_the_file_states() {
    let dir = tempfile::tempdir().unwrap();
    let swift = write_swift(dir.path(), "swift_005", 1);
    let out = ttt()
        .arg("inspect")
        .arg(fixture("hdf5/snapshot_005.hdf5"))
        .arg(&swift[0])
        .arg(fixture("format1/snapshot_005"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let (g4, sw, bin) = (&v[0], &v[1], &v[2]);
    assert_eq!(
        (&g4["format"], &g4["layout"]),
        (&"hdf5".into(), &"gadget4".into())
    );
    assert_eq!(
        (&sw["format"], &sw["layout"]),
        (&"hdf5".into(), &"swift".into())
    );
    assert_eq!(sw["units_from_file"]["velocity"]["value"], "peculiar");
    assert!(
        sw["units_from_file"]["length_mpc_h"]["from"]
            .as_str()
            .unwrap()
            .contains("Units/Unit length in cgs (U_L)")
    );
    assert_eq!(sw["float_bytes"], 8);
    assert_eq!(sw["id_bytes"], 8);
    // The same run in both formats: everything but the format and the path agrees.
    for key in [
        "npart",
        "npart_total_header",
        "redshift",
        "box_mpc_h",
        "id_min",
        "id_max",
        "lattice",
        "vel_rms_kms",
        "total_mass_msun_h",
        "units",
    ] {
        assert_eq!(g4[key], bin[key], "{key}");
    }
    assert_eq!(bin["format"], 1);
    assert!(bin["layout"].is_null());
}

#[test]
fn truncated_and_corrupted_files_are_errors_naming_the_file_never_panics() {
    let bytes = std::fs::read(fixture("hdf5/snapshot_005.hdf5")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cut.hdf5");
    for len in [9, 100, 2_000, 20_000, 500_000, bytes.len() - 1] {
        std::fs::write(&path, &bytes[..len]).unwrap();
        let msg = format!("{:#}", open_snapshot(&path).unwrap_err());
        assert!(msg.contains("cut.hdf5"), "{len}: {msg}");
    }
    std::fs::write(&path, &bytes[..500_000]).unwrap();
    let msg = format!("{:#}", open_snapshot(&path).unwrap_err());
    assert!(msg.contains("truncated"), "{msg}");

    // Flipped bytes, over the metadata and the data: an error or (for data bytes) a file that
    // still reads, never a panic. A fixed stride keeps the cases the same on every run.
    let flipped = dir.path().join("flipped.hdf5");
    let mut errors = 0;
    for (k, at) in (0..12_000)
        .step_by(37)
        .chain((12_000..bytes.len()).step_by(40_009))
        .enumerate()
    {
        let mut b = bytes.clone();
        b[at] ^= 0x5a ^ (k as u8);
        std::fs::write(&flipped, &b).unwrap();
        if let Err(e) = open_snapshot(&flipped) {
            let msg = format!("{e:#}");
            assert!(msg.contains("flipped.hdf5"), "byte {at}: {msg}");
            errors += 1;
        }
    }
    assert!(errors > 0);
}

#[test]
fn datasets_that_disagree_with_the_header_are_refused_naming_both() {
    let b = binary("format1/snapshot_000");
    let n = b.ids.len() as u64;
    let short = n - 10;
    let pos: Vec<f32> = b
        .pos
        .iter()
        .take(short as usize)
        .flatten()
        .map(|&x| x as f32)
        .collect();
    let vel: Vec<f32> = b.vel.iter().flatten().map(|&x| x as f32).collect();
    let ids: Vec<u32> = b.ids.iter().map(|&i| i as u32).collect();
    let mut f = FileBuilder::new();
    let mut hg = f.create_group("Header");
    hg.set_attr("BoxSize", AttrValue::F64(b.header.box_size));
    hg.set_attr("MassTable", AttrValue::F64Array(b.header.mass.to_vec()));
    hg.set_attr("NumFilesPerSnapshot", AttrValue::I32(1));
    hg.set_attr(
        "NumPart_ThisFile",
        AttrValue::U32Array(vec![0, n as u32, 0, 0, 0, 0]),
    );
    hg.set_attr("NumPart_Total", AttrValue::U64Array(vec![0, n, 0, 0, 0, 0]));
    hg.set_attr("Redshift", AttrValue::F64(b.header.redshift));
    hg.set_attr("Time", AttrValue::F64(b.header.time));
    f.add_group(hg.finish());
    let mut pg = f.create_group("Parameters");
    pg.set_attr("Omega0", AttrValue::F64(1.0));
    pg.set_attr("OmegaLambda", AttrValue::F64(0.0));
    pg.set_attr("HubbleParam", AttrValue::F64(0.5));
    f.add_group(pg.finish());
    let mut pt = f.create_group("PartType1");
    pt.create_dataset("Coordinates")
        .with_f32_data(&pos)
        .with_shape(&[short, 3]);
    pt.create_dataset("Velocities")
        .with_f32_data(&vel)
        .with_shape(&[n, 3]);
    pt.create_dataset("ParticleIDs")
        .with_u32_data(&ids)
        .with_shape(&[n]);
    f.add_group(pt.finish());
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("short.hdf5");
    f.write(&path).unwrap();
    let msg = format!("{:#}", open_snapshot(&path).unwrap_err());
    assert!(
        msg.contains("short.hdf5")
            && msg.contains("PartType1/Coordinates")
            && msg.contains("NumPart_ThisFile")
            && msg.contains(&short.to_string()),
        "{msg}"
    );
}

#[test]
fn impossible_values_are_refused_as_in_a_binary_file_naming_the_particle_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    for bad in bad_values::bad_hdf5_files() {
        let path = dir.path().join(format!("{}.hdf5", bad.name));
        std::fs::write(&path, &bad.bytes).unwrap();
        if bad.message.is_empty() {
            open_snapshot(&path).expect("the file as written is valid");
            continue;
        }
        let want = format!("{}: {}", path.display(), bad.message);
        // `ttt inspect` reads every type, an analysis only its own: both refuse.
        let msg = format!("{:#}", open_snapshot(&path).unwrap_err());
        assert!(msg.contains(&want), "{}: {msg}", bad.name);
        let msg = format!(
            "{:#}",
            load_snapshot(&path, &SnapshotUnits::default(), 1).unwrap_err()
        );
        assert!(msg.contains(&want), "{}: {msg}", bad.name);
        let out = ttt().arg("inspect").arg(&path).output().unwrap();
        assert!(!out.status.success(), "{}", bad.name);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&want), "{}: {err}", bad.name);
    }
}

#[test]
fn of_bad_values_in_several_read_windows_the_first_in_the_file_is_named() {
    // 20 copies of 32³ particles: three windows of 2¹⁸ rows, read in parallel.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tiled.hdf5");
    let (first, later) = (300_000, 600_000);
    std::fs::write(&path, bad_values::tiled_hdf5_with_nans(20, &[later, first])).unwrap();
    let msg = format!(
        "{:#}",
        load_snapshot(&path, &SnapshotUnits::default(), 1).unwrap_err()
    );
    let want = format!(
        "PartType1/Coordinates: particle {first} (ID {}): position x is NaN",
        first + 1
    );
    assert!(msg.contains(&want), "{msg}");
    std::fs::write(&path, bad_values::tiled_hdf5_with_nans(20, &[])).unwrap();
    let (snap, _) = load_snapshot(&path, &SnapshotUnits::default(), 1).unwrap();
    assert_eq!(snap.ids.len(), 20 << 15);
    assert_eq!(snap.ids[later], later as u64 + 1);
}

#[test]
fn analyze_on_the_hdf5_pair_gives_the_binary_pairs_document() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.json");
    std::fs::write(&spec, r#"{"haloes": {"softening": 0.011}}"#).unwrap();
    let run = |z50: &str, z0: &str, out: &str| -> Value {
        let out = dir.path().join(out);
        let status = ttt()
            .arg("analyze")
            .arg("--snapshot")
            .arg(format!("z50={}", fixture(z50).display()))
            .arg("--snapshot")
            .arg(format!("z0={}", fixture(z0).display()))
            .arg("--spec")
            .arg(&spec)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            status.status.success(),
            "{}",
            String::from_utf8_lossy(&status.stderr)
        );
        serde_json::from_str(&std::fs::read_to_string(out).unwrap()).unwrap()
    };
    let mut bin = run("format1/snapshot_000", "format1/snapshot_005", "bin.json");
    let mut h5 = run(
        "hdf5/snapshot_000.hdf5",
        "hdf5/snapshot_005.hdf5",
        "h5.json",
    );
    // The inputs are different files, so their hashes must differ; everything else is equal.
    let bin_inputs = bin["provenance"]["inputs"].take();
    let h5_inputs = h5["provenance"]["inputs"].take();
    for i in 0..2 {
        assert_eq!(bin_inputs[i]["label"], h5_inputs[i]["label"]);
        assert_ne!(bin_inputs[i]["sha256"], h5_inputs[i]["sha256"]);
    }
    assert!(!bin["haloes"].as_array().unwrap().is_empty());
    assert!(bin == h5, "the documents differ beyond their inputs");
}

/// Time and memory of reading a large file: `TTT_LARGE_HDF5=path cargo test --release --test
/// hdf5 -- --ignored --nocapture`, under `/usr/bin/time -f "%e s %M KB"` for the peak.
#[test]
#[ignore = "needs a large file named by TTT_LARGE_HDF5"]
fn reads_a_large_file_named_by_the_environment() {
    let path = PathBuf::from(std::env::var("TTT_LARGE_HDF5").expect("TTT_LARGE_HDF5"));
    let started = std::time::Instant::now();
    let (snap, _) = load_snapshot(&path, &SnapshotUnits::default(), 1).unwrap();
    println!(
        "{}: {} particles in {:.2} s",
        path.display(),
        snap.n_particles(),
        started.elapsed().as_secs_f64()
    );
}

/// The fixture's z = 0 particles in AREPO/TNG's layout, split over `parts` files: cosmology and
/// units in `Header`, i32 per-file counts, u32 totals with `high` as their high words, f64
/// coordinates and velocities, u64 IDs, per-dataset `a_scaling`/`h_scaling`.
fn write_arepo(dir: &Path, parts: usize, high: u32) -> Vec<PathBuf> {
    let b = binary("format1/snapshot_005");
    let h = &b.header;
    let n = b.ids.len();
    let mut out = Vec::new();
    for part in 0..parts {
        let lo = n * part / parts;
        let hi = n * (part + 1) / parts;
        let k = (hi - lo) as u64;
        let pos: Vec<f64> = b.pos[lo..hi].iter().flatten().copied().collect();
        let vel: Vec<f64> = b.vel[lo..hi].iter().flatten().copied().collect();
        let ids: Vec<u64> = b.ids[lo..hi].to_vec();
        let mut f = FileBuilder::new();
        let mut hg = f.create_group("Header");
        hg.set_attr("BoxSize", AttrValue::F64(h.box_size));
        hg.set_attr("MassTable", AttrValue::F64Array(h.mass.to_vec()));
        hg.set_attr(
            "NumPart_ThisFile",
            AttrValue::I32Array(vec![0, k as i32, 0, 0, 0, 0]),
        );
        hg.set_attr(
            "NumPart_Total",
            AttrValue::U32Array(vec![0, n as u32, 0, 0, 0, 0]),
        );
        hg.set_attr(
            "NumPart_Total_HighWord",
            AttrValue::U32Array(vec![0, high, 0, 0, 0, 0]),
        );
        hg.set_attr("NumFilesPerSnapshot", AttrValue::I32(parts as i32));
        hg.set_attr("Omega0", AttrValue::F64(h.omega0));
        hg.set_attr("OmegaLambda", AttrValue::F64(h.omega_lambda));
        hg.set_attr("HubbleParam", AttrValue::F64(h.hubble_param));
        hg.set_attr("Redshift", AttrValue::F64(h.redshift));
        hg.set_attr("Time", AttrValue::F64(h.time));
        hg.set_attr("UnitLength_in_cm", AttrValue::F64(3.085678e21));
        hg.set_attr("UnitMass_in_g", AttrValue::F64(1.989e43));
        hg.set_attr("UnitVelocity_in_cm_per_s", AttrValue::F64(1e5));
        f.add_group(hg.finish());
        let mut pt = f.create_group("PartType1");
        pt.create_dataset("Coordinates")
            .with_f64_data(&pos)
            .with_shape(&[k, 3])
            .with_chunks(&[1000, 3])
            .with_shuffle()
            .with_deflate(6)
            .set_attr("a_scaling", AttrValue::F64(1.0))
            .set_attr("h_scaling", AttrValue::F64(-1.0));
        pt.create_dataset("Velocities")
            .with_f64_data(&vel)
            .with_shape(&[k, 3])
            .with_chunks(&[1000, 3])
            .with_shuffle()
            .with_deflate(6)
            .set_attr("a_scaling", AttrValue::F64(0.5))
            .set_attr("h_scaling", AttrValue::F64(0.0));
        pt.create_dataset("ParticleIDs")
            .with_u64_data(&ids)
            .with_shape(&[k])
            .with_chunks(&[1000])
            .with_shuffle()
            .with_deflate(6);
        f.add_group(pt.finish());
        let path = dir.join(format!("snap_005.{part}.hdf5"));
        f.write(&path).unwrap();
        out.push(path);
    }
    out
}

#[test]
fn an_arepo_split_reads_as_the_binary_file_and_high_words_count() {
    let dir = tempfile::tempdir().unwrap();
    let parts = write_arepo(dir.path(), 2, 0);
    let (reference, _) = load_snapshot(
        &fixture("format1/snapshot_005"),
        &SnapshotUnits::default(),
        1,
    )
    .unwrap();
    let (arepo, units) =
        load_snapshot(&dir.path().join("snap_005"), &SnapshotUnits::default(), 1).unwrap();
    assert_eq!(units, SnapshotUnits::default());
    assert!(
        arepo == reference,
        "the AREPO split differs from the binary file"
    );
    let (_, format, files) = open_snapshot(&parts[1]).unwrap();
    assert_eq!(files, 2);
    let SnapshotFormat::Hdf5(info) = format else {
        panic!("not HDF5");
    };
    assert_eq!(serde_json::to_value(info.layout).unwrap(), "arepo");
    assert_eq!((info.float_bytes, info.id_bytes), (8, 8));

    // A high word of 1 makes the total 2³² + 32768, which the parts do not hold.
    let other = tempfile::tempdir().unwrap();
    write_arepo(other.path(), 2, 1);
    let msg = format!(
        "{:#}",
        load_snapshot(&other.path().join("snap_005"), &SnapshotUnits::default(), 1).unwrap_err()
    );
    assert!(msg.contains(&(32768u64 + (1 << 32)).to_string()), "{msg}");
}

#[test]
fn haloes_on_the_hdf5_file_are_the_binary_files_catalogue() {
    let run = |file: &str| -> Value {
        let out = ttt()
            .arg("haloes")
            .arg(fixture(file))
            .args(["--softening", "0.011"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let mut v: Value = serde_json::from_slice(&out.stdout).unwrap();
        v["snapshot"]["path"].take();
        v
    };
    let (bin, h5) = (run("format1/snapshot_005"), run("hdf5/snapshot_005.hdf5"));
    assert!(!bin["haloes"].as_array().unwrap().is_empty());
    assert!(bin == h5, "the catalogues differ");
}
