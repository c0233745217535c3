//! GADGET-4's own FoF groups against the built-in friends-of-friends, on the fixture run:
//! `ttt haloes --catalogue` and `ttt analyze --catalogue` give the haloes FoF gives, SUBFIND's
//! subhaloes lie inside the groups, the fixture tiled 2³ times gives every group once per tile
//! by either route, and a catalogue paired with a snapshot it does not index is refused.
//! Rockstar's haloes are its own member lists, hosts with their subhaloes'.
//! AHF's and VELOCIraptor's files written with Rockstar's membership give Rockstar's haloes and
//! analysis: from the command line, a VELOCIraptor set of several tasks, and through the service
//! (uploaded as parts, registered in place).

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common::fixture;
use serde_json::{Value, json};
use ttt_core::snapshot::gadget;

fn ttt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ttt"))
        .args(args)
        .output()
        .expect("ttt runs")
}

pub(crate) fn ok_json(args: &[&str]) -> Value {
    let out = ttt(args);
    assert!(
        out.status.success(),
        "ttt {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

pub(crate) fn failure(args: &[&str]) -> String {
    let out = ttt(args);
    assert!(!out.status.success(), "ttt {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub(crate) fn path(rel: &str) -> String {
    fixture(rel).display().to_string()
}

/// Each halo's member IDs.
pub(crate) fn member_sets(doc: &Value) -> Vec<BTreeSet<u64>> {
    doc["haloes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| {
            h["members"]
                .as_array()
                .unwrap()
                .iter()
                .map(|m| m.as_u64().unwrap())
                .collect()
        })
        .collect()
}

pub(crate) const ALL_MEMBERS: [&str; 6] = ["--no-unbind", "--min", "0", "--max", "0", "--members"];

#[test]
fn every_group_of_the_catalogue_is_a_fof_group_of_the_same_particles() {
    let lengths: Vec<usize> = std::fs::read_to_string(fixture("fof_grouplen_z0.txt"))
        .unwrap()
        .lines()
        .map(|l| l.trim().parse().unwrap())
        .collect();
    for (snapshot, catalogue) in [
        ("format1/snapshot_005", "format1/fof_subhalo_tab_005"),
        ("hdf5/snapshot_005.hdf5", "hdf5/fof_subhalo_tab_005.hdf5"),
    ] {
        let snap = path(snapshot);
        let mut args = vec!["haloes", snap.as_str()];
        args.extend(ALL_MEMBERS);
        let fof = ok_json(&args);
        let cat = path(catalogue);
        args.extend(["--catalogue", cat.as_str()]);
        let from_catalogue = ok_json(&args);
        let sizes: Vec<usize> = from_catalogue["haloes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| h["n_fof"].as_u64().unwrap() as usize)
            .collect();
        assert_eq!(sizes, lengths, "{catalogue}: GroupLen");
        let (a, b) = (member_sets(&fof), member_sets(&from_catalogue));
        assert_eq!(a.len(), 80);
        let a: BTreeSet<_> = a.into_iter().collect();
        let b: BTreeSet<_> = b.into_iter().collect();
        assert!(a == b, "{catalogue}: the groups are not FoF's");
    }
}

#[test]
fn unbound_and_cut_the_catalogue_gives_the_fof_catalogue() {
    let run = |snapshot: &str, catalogue: Option<&str>| {
        let snap = path(snapshot);
        let cat = catalogue.map(path);
        let mut args = vec!["haloes", snap.as_str(), "--softening", "0.011"];
        if let Some(c) = &cat {
            args.extend(["--catalogue", c.as_str()]);
        }
        let mut doc = ok_json(&args);
        let source = doc["parameters"]["source"].take();
        doc["snapshot"]["path"].take();
        (doc, source)
    };
    let (fof, source) = run("format1/snapshot_005", None);
    assert_eq!(source, "fof");
    assert!(fof["haloes"].as_array().unwrap().len() > 10);
    for (snapshot, catalogue) in [
        ("format1/snapshot_005", "format1/fof_subhalo_tab_005"),
        ("hdf5/snapshot_005.hdf5", "hdf5/fof_subhalo_tab_005.hdf5"),
    ] {
        let (doc, source) = run(snapshot, Some(catalogue));
        assert_eq!(source["objects"], "groups");
        assert!(doc == fof, "{catalogue}: the haloes differ from FoF's");
    }
}

#[test]
fn subfind_subhaloes_lie_inside_the_fof_groups() {
    let snap = path("format1/snapshot_005");
    let cat = path("format1/fof_subhalo_tab_005");
    let mut args = vec!["haloes", snap.as_str()];
    args.extend(ALL_MEMBERS);
    let groups = member_sets(&ok_json(&args));
    let owner: HashMap<u64, usize> = groups
        .iter()
        .enumerate()
        .flat_map(|(g, ids)| ids.iter().map(move |&id| (id, g)))
        .collect();
    args.extend(["--catalogue", cat.as_str(), "--objects", "subhaloes"]);
    let subhaloes = ok_json(&args);
    let sets = member_sets(&subhaloes);
    assert!(sets.len() > 40, "{} subhaloes", sets.len());
    let mut seen = BTreeSet::new();
    for (s, ids) in sets.iter().enumerate() {
        let parents: BTreeSet<usize> = ids.iter().map(|id| owner[id]).collect();
        assert_eq!(parents.len(), 1, "subhalo {s} spans groups {parents:?}");
        // Subhaloes share no particles.
        assert!(ids.iter().all(|id| seen.insert(*id)), "subhalo {s}");
    }
}

#[test]
fn a_catalogue_with_a_snapshot_it_does_not_index_is_refused() {
    let cat = path("format1/fof_subhalo_tab_005");
    let other_output = path("format1/snapshot_004");
    let msg = failure(&["haloes", &other_output, "--catalogue", &cat]);
    assert!(msg.contains("same output"), "{msg}");

    // The same particles in another order: what a snapshot written without FoF looks like.
    let mut file = {
        let bytes = std::fs::read(fixture("format1/snapshot_005")).unwrap();
        gadget::read_file(&mut std::io::Cursor::new(bytes))
            .unwrap()
            .0
    };
    let n = file.ids.len();
    let order: Vec<usize> = (0..n).map(|i| (i * 7919) % n).collect();
    file.pos = order.iter().map(|&i| file.pos[i]).collect();
    file.vel = order.iter().map(|&i| file.vel[i]).collect();
    file.ids = order.iter().map(|&i| file.ids[i]).collect();
    let dir = tempfile::tempdir().unwrap();
    let shuffled = dir.path().join("snapshot_005");
    let mut out = std::fs::File::create(&shuffled).unwrap();
    let layout = gadget::Layout {
        format: gadget::Format::One,
        endian: gadget::Endian::Little,
        float_bytes: 4,
        id_bytes: 4,
    };
    gadget::write_file(&mut out, &file, layout).unwrap();
    drop(out);
    let shuffled = shuffled.display().to_string();
    // FoF does not care about the order; the catalogue does.
    ok_json(&["haloes", &shuffled]);
    let msg = failure(&["haloes", &shuffled, "--catalogue", &cat]);
    assert!(msg.contains("not the group-ordered"), "{msg}");
}

#[test]
fn analyze_with_the_catalogue_gives_the_fof_document() {
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.json");
    std::fs::write(
        &spec,
        json!({"haloes": {"source": "catalogue", "label": "fof", "softening": 0.011}}).to_string(),
    )
    .unwrap();
    let fof_spec = dir.path().join("fof.json");
    std::fs::write(
        &fof_spec,
        json!({"haloes": {"softening": 0.011}}).to_string(),
    )
    .unwrap();
    let z50 = format!("z50={}", path("format1/snapshot_000"));
    let z0 = format!("z0={}", path("format1/snapshot_005"));
    let cat = format!("fof={}", path("hdf5/fof_subhalo_tab_005.hdf5"));
    let spec = spec.display().to_string();
    let fof_spec = fof_spec.display().to_string();
    let mut fof = ok_json(&[
        "analyze",
        "--snapshot",
        &z50,
        "--snapshot",
        &z0,
        "--spec",
        &fof_spec,
    ]);
    let mut from_catalogue = ok_json(&[
        "analyze",
        "--snapshot",
        &z50,
        "--snapshot",
        &z0,
        "--catalogue",
        &cat,
        "--spec",
        &spec,
    ]);
    let inputs = from_catalogue["provenance"]["inputs"].clone();
    assert_eq!(inputs[2]["label"], "fof");
    assert_eq!(inputs[2]["sha256"].as_str().unwrap().len(), 64);
    fof["provenance"].take();
    from_catalogue["provenance"].take();
    assert!(!fof["haloes"].as_array().unwrap().is_empty());
    assert!(fof == from_catalogue, "the documents differ");

    // A spec naming a catalogue that was not given says so.
    let msg = failure(&[
        "analyze",
        "--snapshot",
        &z50,
        "--snapshot",
        &z0,
        "--spec",
        &spec,
    ]);
    assert!(
        msg.contains("haloes.label") && msg.contains("\"fof\""),
        "{msg}"
    );
}

/// The fixture's z = 0 output tiled `TTT_TILES`³ times (default 8: 256³ particles in a box of
/// 84.55 Mpc/h) into `TTT_TILED_DIR`: the benchmark of reading a 256³ file and of the catalogue
/// route against FoF. `TTT_TILED_DIR=DIR cargo test --release --test catalogue_haloes --
/// --ignored --nocapture`, then time `ttt haloes DIR/snapshot_005.hdf5 [--catalogue
/// DIR/fof_subhalo_tab_005.hdf5]`.
#[test]
#[ignore = "writes a 256³ run to TTT_TILED_DIR"]
fn write_a_tiled_run_for_the_benchmark() {
    let dir = PathBuf::from(std::env::var("TTT_TILED_DIR").expect("TTT_TILED_DIR"));
    let tiles: usize = std::env::var("TTT_TILES").map_or(8, |t| t.parse().unwrap());
    write_tiled(&dir, tiles);
}

#[test]
fn in_a_tiled_box_fof_finds_every_group_once_per_tile_and_the_catalogue_agrees() {
    let dir = tempfile::tempdir().unwrap();
    write_tiled(dir.path(), 2);
    let snap = dir.path().join("snapshot_005.hdf5").display().to_string();
    let cat = dir
        .path()
        .join("fof_subhalo_tab_005.hdf5")
        .display()
        .to_string();
    let run = |extra: &[&str]| {
        let mut args = vec!["haloes", snap.as_str(), "--softening", "0.011"];
        args.extend(extra);
        ok_json(&args)
    };
    let small = path("format1/snapshot_005");
    let one = ok_json(&["haloes", &small, "--softening", "0.011"]);
    let fof = run(&[]);
    let from_catalogue = run(&["--catalogue", &cat]);
    // Periodic images tile exactly: the same haloes, eight times, however a group straddled the
    // small box's boundary; the catalogue's groups (each tile's members taken across tiles) too.
    let sizes = |doc: &Value| {
        let mut v: Vec<(u64, u64)> = doc["haloes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| (h["n_fof"].as_u64().unwrap(), h["n_bound"].as_u64().unwrap()))
            .collect();
        v.sort_unstable();
        v
    };
    let eight: Vec<(u64, u64)> = {
        let mut v: Vec<_> = sizes(&one).into_iter().flat_map(|s| [s; 8]).collect();
        v.sort_unstable();
        v
    };
    assert_eq!(sizes(&fof), eight);
    assert_eq!(sizes(&from_catalogue), eight);
    let members = |doc: &Value| -> BTreeSet<Vec<u64>> {
        doc["haloes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| serde_json::from_value(h["members"].clone()).unwrap_or_default())
            .collect()
    };
    let with_members = |extra: &[&str]| {
        let mut e = vec!["--members"];
        e.extend(extra);
        members(&run(&e))
    };
    assert!(with_members(&[]) == with_members(&["--catalogue", &cat]));
}

/// Writes the fixture's z = 0 output tiled `tiles`³ times into `dir`, as a GADGET-4-layout HDF5
/// snapshot (f32, contiguous, in GADGET-4's group order) and its catalogue. Tiling a periodic
/// box keeps every neighbourhood, so FoF must find each group once per tile.
fn write_tiled(dir: &Path, tiles: usize) {
    use hdf5_pure::{AttrValue, FileBuilder};
    let bytes = std::fs::read(fixture("format1/snapshot_005")).unwrap();
    let snap = gadget::read_file(&mut std::io::Cursor::new(bytes))
        .unwrap()
        .0;
    let (cat, _) =
        tidal_torque::catalogues::open_catalogue(&fixture("hdf5/fof_subhalo_tab_005.hdf5"))
            .unwrap();
    let h = &snap.header;
    let (l, n) = (h.box_size, snap.ids.len());
    let copies = tiles.pow(3);
    let shift = |c: usize| {
        let (x, y, z) = (c / (tiles * tiles), (c / tiles) % tiles, c % tiles);
        [x, y, z].map(|i| i as f64 * l)
    };
    // GADGET-4's order: every group's particles, group by group, then the rest. The fixture's
    // first `in_groups` particles are its groups'. A group across the small box's boundary
    // takes each member from the tile where it lies next to the group's position, so that each
    // tile's group is one group of the large box.
    let in_groups = cat.groups.iter().map(|g| g.len_type[1]).sum::<u64>() as usize;
    let big = l * tiles as f64;
    let index = |x: [i64; 3]| {
        let t = tiles as i64;
        let w = x.map(|i| i.rem_euclid(t) as usize);
        (w[0] * tiles + w[1]) * tiles + w[2]
    };
    let (mut pos, mut vel, mut ids) = (Vec::new(), Vec::new(), Vec::new());
    for c in 0..copies {
        let s = shift(c);
        let cell = s.map(|x| (x / l).round() as i64);
        for g in &cat.groups {
            let (off, len) = (g.offset_type[1] as usize, g.len_type[1] as usize);
            for i in off..off + len {
                let mut at = [0.0; 3];
                let mut from = cell;
                for d in 0..3 {
                    let dx = snap.pos[i][d] - g.pos[d];
                    let k = -(dx / l).round();
                    at[d] = (snap.pos[i][d] + k * l + s[d]).rem_euclid(big);
                    from[d] += k as i64;
                }
                pos.extend(at.map(|x| x as f32));
                vel.extend(snap.vel[i].map(|v| v as f32));
                ids.push(snap.ids[i] as u32 + (index(from) * n) as u32);
            }
        }
    }
    for c in 0..copies {
        let s = shift(c);
        for i in in_groups..n {
            pos.extend((0..3).map(|d| (snap.pos[i][d] + s[d]) as f32));
            vel.extend(snap.vel[i].map(|v| v as f32));
            ids.push(snap.ids[i] as u32 + (c * n) as u32);
        }
    }
    let total = (n * copies) as u64;
    let mut f = FileBuilder::new();
    let mut hg = f.create_group("Header");
    hg.set_attr("BoxSize", AttrValue::F64(l * tiles as f64));
    hg.set_attr("MassTable", AttrValue::F64Array(h.mass.to_vec()));
    hg.set_attr(
        "NumPart_ThisFile",
        AttrValue::I32Array(vec![0, total as i32, 0, 0, 0, 0]),
    );
    hg.set_attr(
        "NumPart_Total",
        AttrValue::U32Array(vec![0, total as u32, 0, 0, 0, 0]),
    );
    hg.set_attr("NumFilesPerSnapshot", AttrValue::I32(1));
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
        .with_f32_data(&pos)
        .with_shape(&[total, 3]);
    pt.create_dataset("Velocities")
        .with_f32_data(&vel)
        .with_shape(&[total, 3])
        .set_attr("a_scaling", AttrValue::F64(0.5));
    pt.create_dataset("ParticleIDs")
        .with_u32_data(&ids)
        .with_shape(&[total]);
    f.add_group(pt.finish());
    f.write(dir.join("snapshot_005.hdf5")).unwrap();
    drop((pos, vel, ids));

    let mut f = FileBuilder::new();
    let mut hg = f.create_group("Header");
    let (ng, ns) = (cat.groups.len(), cat.subhaloes.len());
    let nids = in_groups as u64;
    for (k, v) in [
        ("Ngroups_ThisFile", ng * copies),
        ("Ngroups_Total", ng * copies),
        ("Nsubhalos_ThisFile", ns * copies),
        ("Nsubhalos_Total", ns * copies),
        ("Nids_ThisFile", nids as usize * copies),
        ("Nids_Total", nids as usize * copies),
    ] {
        hg.set_attr(k, AttrValue::U64(v as u64));
    }
    hg.set_attr("NumFiles", AttrValue::I32(1));
    hg.set_attr("Time", AttrValue::F64(cat.scale_factor));
    hg.set_attr("Redshift", AttrValue::F64(cat.redshift));
    hg.set_attr("BoxSize", AttrValue::F64(cat.box_size * tiles as f64));
    f.add_group(hg.finish());
    for (table, objects) in [("Group", &cat.groups), ("Subhalo", &cat.subhaloes)] {
        let rows = (objects.len() * copies) as u64;
        let (mut len, mut lt, mut ot, mut pos, mut mass, mut nr) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for c in 0..copies {
            let s = shift(c);
            for o in objects.iter() {
                len.push(o.len_type.iter().sum::<u64>() as i32);
                lt.extend(o.len_type.map(|x| x as i32));
                let mut off = o.offset_type;
                off[1] += (c * in_groups) as u64;
                ot.extend(off.map(|x| x as i64));
                pos.extend((0..3).map(|d| (o.pos[d] + s[d]) as f32));
                mass.push(o.mass as f32);
                nr.extend(o.group.map(|g| (g as usize + c * ng) as i64));
            }
        }
        let mut g = f.create_group(table);
        g.create_dataset(&format!("{table}Len"))
            .with_i32_data(&len)
            .with_shape(&[rows]);
        g.create_dataset(&format!("{table}LenType"))
            .with_i32_data(&lt)
            .with_shape(&[rows, 6]);
        g.create_dataset(&format!("{table}OffsetType"))
            .with_i64_data(&ot)
            .with_shape(&[rows, 6]);
        g.create_dataset(&format!("{table}Pos"))
            .with_f32_data(&pos)
            .with_shape(&[rows, 3]);
        g.create_dataset(&format!("{table}Mass"))
            .with_f32_data(&mass)
            .with_shape(&[rows]);
        if table == "Subhalo" {
            g.create_dataset("SubhaloGroupNr")
                .with_i64_data(&nr)
                .with_shape(&[rows]);
        }
        f.add_group(g.finish());
    }
    f.write(dir.join("fof_subhalo_tab_005.hdf5")).unwrap();
    println!(
        "{} particles, {} groups in {}",
        total,
        ng * copies,
        dir.display()
    );
}

/// Each halo's member-ID list in a Rockstar binary file, read straight from its layout (the
/// 256-byte header, 264-byte halo records with num_p at +200 and p_start at +216, then the IDs).
fn rockstar_lists(rel: &str) -> Vec<BTreeSet<u64>> {
    let b = std::fs::read(fixture(rel)).unwrap();
    let int = |at: usize| i64::from_le_bytes(b[at..at + 8].try_into().unwrap());
    let n = int(64) as usize;
    let ids_at = 256 + 264 * n;
    (0..n)
        .map(|i| {
            let (num_p, start) = (int(256 + 264 * i + 200), int(256 + 264 * i + 216));
            (start..start + num_p)
                .map(|k| int(ids_at + 8 * k as usize) as u64)
                .collect()
        })
        .collect()
}

#[test]
fn rockstar_haloes_are_its_own_member_lists_hosts_with_their_subhaloes() {
    let snap = path("format1/snapshot_005");
    let cat = path("rockstar/halos_005.0.bin");
    let lists = rockstar_lists("rockstar/halos_005.0.bin");
    assert_eq!(lists.len(), 113);
    let owner: HashMap<u64, usize> = lists
        .iter()
        .enumerate()
        .flat_map(|(h, ids)| ids.iter().map(move |&id| (id, h)))
        .collect();
    let mut args = vec!["haloes", snap.as_str(), "--catalogue", cat.as_str()];
    args.extend(ALL_MEMBERS);
    let hosts = member_sets(&ok_json(&args));
    // Every Rockstar halo's list lies whole in one host, and the hosts hold nothing else.
    let mut seen = vec![0usize; lists.len()];
    for (g, ids) in hosts.iter().enumerate() {
        let halos: BTreeSet<usize> = ids.iter().map(|id| owner[id]).collect();
        for &h in &halos {
            assert!(
                lists[h].is_subset(ids),
                "host {g} holds part of Rockstar halo {h}"
            );
            seen[h] += 1;
        }
        let total: usize = halos.iter().map(|&h| lists[h].len()).sum();
        assert_eq!(total, ids.len(), "host {g}");
    }
    assert!(seen.iter().all(|&s| s == 1), "{seen:?}");
    assert_eq!(hosts.len(), 106);
    // The subhaloes are Rockstar's own lists, inside their hosts.
    args.extend(["--objects", "subhaloes"]);
    let subs = member_sets(&ok_json(&args));
    assert_eq!(subs.len(), 7);
    for ids in &subs {
        assert!(lists.contains(ids));
        assert!(hosts.iter().any(|h| ids.is_subset(h)));
    }

    // The analysis on them, end to end; a catalogue of another output is refused.
    let dir = tempfile::tempdir().unwrap();
    let spec = dir.path().join("spec.json");
    std::fs::write(
        &spec,
        r#"{"haloes": {"source": "catalogue", "label": "rockstar", "softening": 0.011}}"#,
    )
    .unwrap();
    let mut analyze: Vec<String> = ["analyze", "--spec", spec.to_str().unwrap(), "--tables"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    for (label, file) in [("z50", "snapshot_000"), ("z0", "snapshot_005")] {
        analyze.push("--snapshot".into());
        analyze.push(format!("{label}={}", path(&format!("format1/{file}"))));
    }
    analyze.push("--catalogue".into());
    analyze.push(format!("rockstar={cat}"));
    let args: Vec<&str> = analyze.iter().map(String::as_str).collect();
    let out = ttt(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tables = String::from_utf8_lossy(&out.stdout);
    assert!(
        tables.contains("Table 1: spin amplitude ratios (33 haloes)"),
        "{tables}"
    );
    let early = path("format1/snapshot_004");
    let msg = failure(&["haloes", &early, "--catalogue", &cat]);
    assert!(msg.contains("same output"), "{msg}");
}

/// Writes AHF's pair for the membership Rockstar found on the fixture (as AHF 1.0's
/// `WriteHalosLegacy` and `WriteParticlesLegacy` lay it out: hosts by Rockstar's parents, a
/// halo's list its own members and those of every halo below it, kpc/h) into `dir`, named
/// `<name>.AHF_halos` and `<name>.AHF_particles`; the two paths.
pub(crate) fn write_ahf_of_rockstar(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    use ttt_core::snapshot::rockstar;
    let bytes = std::fs::read(fixture("rockstar/halos_005.0.bin")).unwrap();
    let chunk = rockstar::read_chunk(&mut &bytes[..], bytes.len() as u64).unwrap();
    let parent = rockstar::parents(&chunk.halos, chunk.header.box_size);
    let n = chunk.halos.len();
    let mut lists: Vec<Vec<u64>> = (0..n).map(|i| chunk.members(i).to_vec()).collect();
    for i in 0..n {
        let mut at = parent[i];
        while let Some(p) = at {
            lists[p].extend_from_slice(chunk.members(i));
            at = parent[p];
        }
    }
    let mut halos = String::from(
        "#ID(1)\thostHalo(2)\tnumSubStruct(3)\tMhalo(4)\tnpart(5)\tXc(6)\tYc(7)\tZc(8)\tVXc(9)\t\
         VYc(10)\tVZc(11)\tRhalo(12)\n",
    );
    let mut particles = format!("{n:15}\n");
    for (i, h) in chunk.halos.iter().enumerate() {
        let subs = parent.iter().filter(|p| **p == Some(i)).count();
        let host = parent[i].map_or(-1, |p| p as i64);
        let [x, y, z] = h.pos.map(|v| v * 1000.0);
        halos.push_str(&format!(
            "{i}\t{host}\t{subs}\t{:.6e}\t{}\t{x:.8}\t{y:.8}\t{z:.8}\t0.00\t0.00\t0.00\t{:.2}\n",
            h.mass,
            lists[i].len(),
            h.radius_kpc
        ));
        particles.push_str(&format!("{} {i}\n", lists[i].len()));
        for id in &lists[i] {
            particles.push_str(&format!("{id}\t1\n"));
        }
    }
    let h = dir.join(format!("{name}.AHF_halos"));
    let p = dir.join(format!("{name}.AHF_particles"));
    std::fs::write(&h, halos).unwrap();
    std::fs::write(&p, particles).unwrap();
    (h, p)
}

/// `ttt analyze` on the fixture's z50 and z0 snapshots with catalogue `label=path`; its
/// document.
pub(crate) fn analyze_with(label: &str, catalogue: &Path, spec_dir: &Path) -> Value {
    let spec = spec_dir.join(format!("{label}.json"));
    std::fs::write(
        &spec,
        format!(
            r#"{{"haloes": {{"source": "catalogue", "label": "{label}", "softening": 0.011}}}}"#
        ),
    )
    .unwrap();
    let mut args: Vec<String> = vec![
        "analyze".into(),
        "--spec".into(),
        spec.display().to_string(),
    ];
    for (l, file) in [("z50", "snapshot_000"), ("z0", "snapshot_005")] {
        args.push("--snapshot".into());
        args.push(format!("{l}={}", path(&format!("format1/{file}"))));
    }
    args.push("--catalogue".into());
    args.push(format!("{label}={}", catalogue.display()));
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    ok_json(&args)
}

#[test]
fn ahf_haloes_of_rockstars_membership_are_rockstars_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let (halos, particles) = write_ahf_of_rockstar(dir.path(), "snap_005.z0.000");
    let snap = path("format1/snapshot_005");
    let rockstar = path("rockstar/halos_005.0.bin");
    for objects in ["groups", "subhaloes"] {
        let sets = |cat: &str| {
            let mut args = vec!["haloes", snap.as_str(), "--catalogue", cat];
            args.extend(ALL_MEMBERS);
            args.extend(["--objects", objects]);
            member_sets(&ok_json(&args))
        };
        // Either file of the pair names the catalogue.
        let by_halos = sets(halos.to_str().unwrap());
        assert_eq!(by_halos, sets(&rockstar), "{objects}");
        assert_eq!(by_halos, sets(particles.to_str().unwrap()), "{objects}");
    }
    // The analysis: the same haloes as through Rockstar's files.
    let ahf = analyze_with("ahf", &halos, dir.path());
    let reference = analyze_with("rockstar", Path::new(&rockstar), dir.path());
    assert_eq!(ahf["haloes"], reference["haloes"]);
    assert_eq!(ahf["haloes"].as_array().unwrap().len(), 33);

    // ttt inspect describes the pair.
    let v = ok_json(&["inspect", halos.to_str().unwrap()]);
    assert_eq!(
        (v["kind"].as_str(), v["format"].as_str()),
        (Some("catalogue"), Some("ahf"))
    );
    assert_eq!(
        (
            &v["n_groups"],
            &v["n_subhaloes"],
            &v["num_files"],
            &v["scale_factor"]
        ),
        (&json!(106), &json!(7), &json!(2), &json!(1.0)),
        "{v}"
    );
    assert!(v["box_file_units"].is_null(), "{v}");

    // Named for z = 0, paired with the z = 0.2 snapshot: refused by the time.
    let early = path("format1/snapshot_004");
    let msg = failure(&["haloes", &early, "--catalogue", halos.to_str().unwrap()]);
    assert!(msg.contains("same output"), "{msg}");
    // Without the name's redshift, by where the members are.
    let bare = dir.path().join("bare");
    std::fs::create_dir(&bare).unwrap();
    let (unnamed, _) = write_ahf_of_rockstar(&bare, "snap");
    let msg = failure(&["haloes", &early, "--catalogue", unnamed.to_str().unwrap()]);
    assert!(msg.contains("not the output"), "{msg}");
    // A pair without its particles file is refused, naming it.
    std::fs::remove_file(&particles).unwrap();
    let msg = failure(&["haloes", &snap, "--catalogue", halos.to_str().unwrap()]);
    assert!(msg.contains("snap_005.z0.000.AHF_particles"), "{msg}");
}

/// The fixture's Rockstar file split into chunks `halos_005.<k>.bin` in `dir`, `k` in `chunks`
/// (the haloes dealt out in turn, each chunk's header, `p_start`s and IDs its own).
pub(crate) fn write_rockstar_chunks(dir: &Path, n: usize, chunks: &[usize]) {
    let b = std::fs::read(fixture("rockstar/halos_005.0.bin")).unwrap();
    let int = |at: usize| i64::from_le_bytes(b[at..at + 8].try_into().unwrap());
    let halos = int(64) as usize;
    let ids_at = 256 + 264 * halos;
    for &k in chunks {
        let mut head = b[..256].to_vec();
        let mut records = Vec::new();
        let mut ids = Vec::new();
        for i in (k..halos).step_by(n) {
            let rec = &b[256 + 264 * i..256 + 264 * (i + 1)];
            let (num_p, start) = (int(256 + 264 * i + 200), int(256 + 264 * i + 216));
            let mut rec = rec.to_vec();
            rec[216..224].copy_from_slice(&((ids.len() / 8) as i64).to_le_bytes());
            records.extend_from_slice(&rec);
            let from = ids_at + 8 * start as usize;
            ids.extend_from_slice(&b[from..from + 8 * num_p as usize]);
        }
        head[16..24].copy_from_slice(&(k as i64).to_le_bytes());
        head[64..72].copy_from_slice(&((records.len() / 264) as i64).to_le_bytes());
        head[72..80].copy_from_slice(&((ids.len() / 8) as i64).to_le_bytes());
        let out = [head, records, ids].concat();
        std::fs::write(dir.join(format!("halos_005.{k}.bin")), out).unwrap();
    }
}

#[test]
fn a_rockstar_set_is_every_chunk_beside_the_one_named_and_a_missing_one_is_named() {
    let dir = tempfile::tempdir().unwrap();
    write_rockstar_chunks(dir.path(), 3, &[0, 1, 2]);
    let chunk = |k: usize| dir.path().join(format!("halos_005.{k}.bin"));
    // Named by any chunk, the set is all three: the fixture's haloes, found the same.
    let v = ok_json(&["inspect", chunk(1).to_str().unwrap()]);
    assert_eq!(
        (
            &v["format"],
            &v["num_files"],
            &v["n_groups"],
            &v["n_subhaloes"],
            &v["n_ids"]
        ),
        (
            &json!("rockstar"),
            &json!(3),
            &json!(106),
            &json!(7),
            &json!(12_367)
        ),
        "{v}"
    );
    let snap = path("format1/snapshot_005");
    let sets = |cat: &str| {
        let mut args = vec!["haloes", snap.as_str(), "--catalogue", cat];
        args.extend(ALL_MEMBERS);
        // The chunks deal the haloes out in another order: compare the hosts as a set.
        member_sets(&ok_json(&args))
            .into_iter()
            .collect::<BTreeSet<_>>()
    };
    assert_eq!(
        sets(chunk(2).to_str().unwrap()),
        sets(&path("rockstar/halos_005.0.bin"))
    );
    // A chunk missing inside the set is named.
    std::fs::remove_file(chunk(1)).unwrap();
    let msg = failure(&["inspect", chunk(2).to_str().unwrap()]);
    assert!(
        msg.contains("chunk 1") && msg.contains("halos_005.1.bin"),
        "{msg}"
    );
}

/// VELOCIraptor's HDF5 set (VELOCIraptor-STF 1.60's `WriteGroupCatalog`, `WriteHierarchy`,
/// `WriteProperties`: root datasets, the properties' units as root attributes, `h_val` a string
/// in `SimulationInfo`) with the membership Rockstar found on the fixture: each halo's own
/// members, the first half bound and the rest unbound; lengths physical Mpc (the reader puts
/// them back in comoving Mpc/h by h/a). `Particle_IDs` of the bound file cut by `cut` IDs.
/// Returns the four paths.
pub(crate) fn write_velociraptor_of_rockstar(
    dir: &Path,
    prefix: &str,
    scale_factor: Option<f64>,
    cut: usize,
) -> [PathBuf; 4] {
    let set = VrSet::of_rockstar(scale_factor);
    let files = set.write_hdf5(dir, prefix, 1, cut);
    files.try_into().unwrap()
}

/// The fixture's Rockstar membership as VELOCIraptor's tables: object `i` has `ID` i + 1.
pub(crate) struct VrSet {
    a: f64,
    h: f64,
    /// Physical Mpc.
    period: f64,
    bound: Vec<Vec<i64>>,
    unbound: Vec<Vec<i64>>,
    parent_id: Vec<i64>,
    host_id: Vec<i64>,
    nsub: Vec<u32>,
    /// Physical Mpc.
    pos: Vec<[f64; 3]>,
    /// 10¹⁰ M☉ (Rockstar's are M☉/h).
    mass: Vec<f64>,
    /// Physical Mpc.
    radius: Vec<f64>,
}

impl VrSet {
    pub(crate) fn of_rockstar(scale_factor: Option<f64>) -> VrSet {
        use ttt_core::snapshot::rockstar;
        let bytes = std::fs::read(fixture("rockstar/halos_005.0.bin")).unwrap();
        let chunk = rockstar::read_chunk(&mut &bytes[..], bytes.len() as u64).unwrap();
        let parent = rockstar::parents(&chunk.halos, chunk.header.box_size);
        let n = chunk.halos.len();
        let (a, h) = (
            scale_factor.unwrap_or(chunk.header.scale_factor),
            chunk.header.h,
        );
        let phys = a / h;
        let root = |i: usize| {
            let mut at = i;
            while let Some(p) = parent[at] {
                at = p;
            }
            at
        };
        let own = |i: usize| {
            chunk
                .members(i)
                .iter()
                .map(|&id| id as i64)
                .collect::<Vec<_>>()
        };
        VrSet {
            a,
            h,
            period: chunk.header.box_size * phys,
            bound: (0..n)
                .map(|i| own(i)[..own(i).len() / 2].to_vec())
                .collect(),
            unbound: (0..n)
                .map(|i| own(i)[own(i).len() / 2..].to_vec())
                .collect(),
            parent_id: parent
                .iter()
                .map(|p| p.map_or(-1, |p| p as i64 + 1))
                .collect(),
            host_id: (0..n)
                .map(|i| {
                    if parent[i].is_none() {
                        -1
                    } else {
                        root(i) as i64 + 1
                    }
                })
                .collect(),
            nsub: (0..n)
                .map(|i| parent.iter().filter(|p| **p == Some(i)).count() as u32)
                .collect(),
            pos: chunk
                .halos
                .iter()
                .map(|h| h.pos.map(|v| v * phys))
                .collect(),
            mass: chunk.halos.iter().map(|m| m.mass / h * 1e-10).collect(),
            radius: chunk
                .halos
                .iter()
                .map(|h| h.radius_kpc * 1e-3 * phys)
                .collect(),
        }
    }

    /// The objects of each of `tasks` files: contiguous runs, so that the set lists them in
    /// the single file's order.
    pub(crate) fn ranges(&self, tasks: usize) -> Vec<std::ops::Range<usize>> {
        let n = self.bound.len();
        (0..tasks)
            .map(|k| k * n / tasks..(k + 1) * n / tasks)
            .collect()
    }

    /// The four file names of task `k` of `tasks` (`.<k>` after each when several).
    pub(crate) fn paths(dir: &Path, prefix: &str, tasks: usize, k: usize) -> [PathBuf; 4] {
        let tail = if tasks > 1 {
            format!(".{k}")
        } else {
            String::new()
        };
        VR_SUFFIXES_TEST.map(|s| dir.join(format!("{prefix}{s}{tail}")))
    }

    /// Each file's `Offset` and `Offset_unbound`, counted within it, and its flat ID lists.
    fn flat(&self, r: std::ops::Range<usize>) -> (Vec<u64>, Vec<u64>, Vec<i64>, Vec<i64>) {
        let (mut off, mut off_u, mut b, mut u) = (vec![], vec![], vec![], vec![]);
        for i in r {
            off.push(b.len() as u64);
            off_u.push(u.len() as u64);
            b.extend_from_slice(&self.bound[i]);
            u.extend_from_slice(&self.unbound[i]);
        }
        (off, off_u, b, u)
    }

    /// Writes the set as `tasks` HDF5 files of each kind; the last file's bound IDs cut by
    /// `cut`. Every path, task by task.
    pub(crate) fn write_hdf5(
        &self,
        dir: &Path,
        prefix: &str,
        tasks: usize,
        cut: usize,
    ) -> Vec<PathBuf> {
        use hdf5_pure::{AttrValue, FileBuilder};
        let total = self.bound.len() as u64;
        let mut out = Vec::new();
        for (k, r) in self.ranges(tasks).into_iter().enumerate() {
            let paths = Self::paths(dir, prefix, tasks, k);
            let n = r.len();
            let (off, off_u, mut bound, unbound) = self.flat(r.clone());
            let cut = if k + 1 == tasks { cut } else { 0 };
            bound.truncate(bound.len() - cut);
            let counts = |f: &mut FileBuilder, n_this: u64, n_all: u64, this: &str, all: &str| {
                f.create_dataset("File_id")
                    .with_i32_data(&[k as i32])
                    .with_shape(&[1]);
                f.create_dataset("Num_of_files")
                    .with_i32_data(&[tasks as i32])
                    .with_shape(&[1]);
                f.create_dataset(this)
                    .with_u64_data(&[n_this])
                    .with_shape(&[1]);
                f.create_dataset(all)
                    .with_u64_data(&[n_all])
                    .with_shape(&[1]);
            };

            let mut f = FileBuilder::new();
            counts(
                &mut f,
                n as u64,
                total,
                "Num_of_groups",
                "Total_num_of_groups",
            );
            let size: Vec<u64> = r
                .clone()
                .map(|i| (self.bound[i].len() + self.unbound[i].len()) as u64)
                .collect();
            for (name, v) in [
                ("Group_Size", &size),
                ("Offset", &off),
                ("Offset_unbound", &off_u),
            ] {
                f.create_dataset(name)
                    .with_u64_data(v)
                    .with_shape(&[n as u64]);
            }
            f.create_dataset("Number_of_substructures_in_halo")
                .with_u32_data(&self.nsub[r.clone()])
                .with_shape(&[n as u64]);
            f.create_dataset("Parent_halo_ID")
                .with_i64_data(&self.parent_id[r.clone()])
                .with_shape(&[n as u64]);
            f.write(&paths[0]).unwrap();

            for (path, ids, stated) in [
                (&paths[1], &bound, bound.len() + cut),
                (&paths[2], &unbound, unbound.len()),
            ] {
                let mut f = FileBuilder::new();
                counts(
                    &mut f,
                    stated as u64,
                    stated as u64,
                    "Num_of_particles_in_groups",
                    "Total_num_of_particles_in_all_groups",
                );
                f.create_dataset("Particle_IDs")
                    .with_i64_data(ids)
                    .with_shape(&[ids.len() as u64]);
                f.write(path).unwrap();
            }

            let mut f = FileBuilder::new();
            counts(
                &mut f,
                n as u64,
                total,
                "Num_of_groups",
                "Total_num_of_groups",
            );
            f.set_attr("Cosmological_Sim", AttrValue::U32(1));
            f.set_attr("Comoving_or_Physical", AttrValue::U32(0));
            f.set_attr("Period", AttrValue::F64(self.period));
            f.set_attr("Time", AttrValue::F64(self.a));
            f.set_attr("Length_unit_to_kpc", AttrValue::F64(1000.0));
            f.set_attr("Velocity_to_kms", AttrValue::F64(1.0));
            f.set_attr("Mass_unit_to_solarmass", AttrValue::F64(1e10));
            let ids: Vec<u64> = r.clone().map(|i| i as u64 + 1).collect();
            f.create_dataset("ID")
                .with_u64_data(&ids)
                .with_shape(&[n as u64]);
            f.create_dataset("hostHaloID")
                .with_i64_data(&self.host_id[r.clone()])
                .with_shape(&[n as u64]);
            for (d, name) in ["Xc", "Yc", "Zc"].into_iter().enumerate() {
                let v: Vec<f64> = r.clone().map(|i| self.pos[i][d]).collect();
                f.create_dataset(name)
                    .with_f64_data(&v)
                    .with_shape(&[n as u64]);
            }
            f.create_dataset("Mass_tot")
                .with_f64_data(&self.mass[r.clone()])
                .with_shape(&[n as u64]);
            f.create_dataset("R_200crit")
                .with_f64_data(&self.radius[r.clone()])
                .with_shape(&[n as u64]);
            let mut sim = f.create_group("SimulationInfo");
            sim.set_attr("h_val", AttrValue::String(format!("{:.6}", self.h)));
            f.add_group(sim.finish());
            f.write(&paths[3]).unwrap();
            out.extend(paths);
        }
        out
    }

    /// Writes the set in VELOCIraptor's ASCII variant as `tasks` files of each kind, as
    /// `src/io.cxx` writes it with `OUTASCII`: every file begins `ThisTask NProcs` and then
    /// `n ntot`; `catalog_groups` goes on with one value a line, `Group_Size`, `Offset`,
    /// `Offset_unbound` and then what `WriteHierarchy` appends (`Number_of_substructures_in_halo`,
    /// `Parent_halo_ID`); `catalog_particles` (`.unbound`) with one ID a line; `.properties`
    /// with a line of `name(column)` headers and a row per object; task 0 writes
    /// `<prefix>.siminfo` and `<prefix>.units` once, `name : value # type` lines. The last
    /// file's bound IDs cut by `cut` (the count still stating them). Every path, task by task,
    /// then the two info files.
    pub(crate) fn write_ascii(
        &self,
        dir: &Path,
        prefix: &str,
        tasks: usize,
        cut: usize,
    ) -> Vec<PathBuf> {
        use std::fmt::Write as _;
        let total = self.bound.len();
        let mut out = Vec::new();
        for (k, r) in self.ranges(tasks).into_iter().enumerate() {
            let paths = Self::paths(dir, prefix, tasks, k);
            let n = r.len();
            let (off, off_u, mut bound, unbound) = self.flat(r.clone());
            let cut = if k + 1 == tasks { cut } else { 0 };
            bound.truncate(bound.len() - cut);
            let head = |n_this: usize, n_all: usize| format!("{k} {tasks}\n{n_this} {n_all}\n");

            let mut t = head(n, total);
            let size = r
                .clone()
                .map(|i| (self.bound[i].len() + self.unbound[i].len()) as u64);
            let nsub = r.clone().map(|i| u64::from(self.nsub[i]));
            for v in size.chain(off).chain(off_u).chain(nsub) {
                writeln!(t, "{v}").unwrap();
            }
            for i in r.clone() {
                writeln!(t, "{}", self.parent_id[i]).unwrap();
            }
            std::fs::write(&paths[0], t).unwrap();

            for (path, ids, stated) in [
                (&paths[1], &bound, bound.len() + cut),
                (&paths[2], &unbound, unbound.len()),
            ] {
                let mut t = head(stated, stated);
                for id in ids {
                    writeln!(t, "{id}").unwrap();
                }
                std::fs::write(path, t).unwrap();
            }

            let mut t = head(n, total);
            t.push_str(
                "ID(1) ID_mbp(2) hostHaloID(3) numSubStruct(4) npart(5) Mvir(6) Xc(7) Yc(8) \
                 Zc(9) Mass_tot(10) R_size(11) R_200crit(12) \n",
            );
            for i in r {
                let [x, y, z] = self.pos[i];
                let npart = self.bound[i].len() + self.unbound[i].len();
                writeln!(
                    t,
                    "{} {} {} {} {npart} {} {x} {y} {z} {} {} {} ",
                    i + 1,
                    self.bound[i].first().copied().unwrap_or(0),
                    self.host_id[i],
                    self.nsub[i],
                    self.mass[i],
                    self.mass[i],
                    self.radius[i],
                    self.radius[i]
                )
                .unwrap();
            }
            std::fs::write(&paths[3], t).unwrap();
            out.extend(paths);
        }
        let siminfo = dir.join(format!("{prefix}.siminfo"));
        std::fs::write(
            &siminfo,
            format!(
                "Cosmological_Sim : 1 # int \nPeriod : {} # float \nScaleFactor : {} # float \n\
                 h_val : {:.6} # float \n",
                self.period, self.a, self.h
            ),
        )
        .unwrap();
        let units = dir.join(format!("{prefix}.units"));
        std::fs::write(
            &units,
            "Cosmological_Sim : 1 # int \nComoving_or_Physical : 0 # int \n\
             Length_unit_to_kpc : 1000 # float \nVelocity_unit_to_kms : 1 # float \n\
             Mass_unit_to_solarmass : 10000000000 # float \n",
        )
        .unwrap();
        out.extend([siminfo, units]);
        out
    }
}

const VR_SUFFIXES_TEST: [&str; 4] = [
    ".catalog_groups",
    ".catalog_particles",
    ".catalog_particles.unbound",
    ".properties",
];

#[test]
fn velociraptor_haloes_of_rockstars_membership_are_rockstars_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let files = write_velociraptor_of_rockstar(dir.path(), "out_005", None, 0);
    let snap = path("format1/snapshot_005");
    let rockstar = path("rockstar/halos_005.0.bin");
    for objects in ["groups", "subhaloes"] {
        let sets = |cat: &str| {
            let mut args = vec!["haloes", snap.as_str(), "--catalogue", cat];
            args.extend(ALL_MEMBERS);
            args.extend(["--objects", objects]);
            member_sets(&ok_json(&args))
        };
        let reference = sets(&rockstar);
        // Any file of the set names it.
        for f in &files {
            assert_eq!(sets(f.to_str().unwrap()), reference, "{objects} {f:?}");
        }
    }
    let vr = analyze_with("vr", &files[3], dir.path());
    let reference = analyze_with("rockstar", Path::new(&rockstar), dir.path());
    assert_eq!(vr["haloes"], reference["haloes"]);

    let v = ok_json(&["inspect", files[0].to_str().unwrap()]);
    assert_eq!(
        (v["kind"].as_str(), v["format"].as_str()),
        (Some("catalogue"), Some("velociraptor"))
    );
    assert_eq!(
        (&v["n_groups"], &v["n_subhaloes"], &v["num_files"]),
        (&json!(106), &json!(7), &json!(4)),
        "{v}"
    );
    assert!(
        (v["scale_factor"].as_f64().unwrap() - 1.0).abs() < 1e-9,
        "{v}"
    );

    // Paired with the z = 0.2 snapshot: refused by the time.
    let early = path("format1/snapshot_004");
    let msg = failure(&["haloes", &early, "--catalogue", files[0].to_str().unwrap()]);
    assert!(msg.contains("same output"), "{msg}");
    // One file of the set missing: named.
    std::fs::remove_file(&files[2]).unwrap();
    let msg = failure(&["haloes", &snap, "--catalogue", files[0].to_str().unwrap()]);
    assert!(msg.contains("out_005.catalog_particles.unbound"), "{msg}");
}

#[test]
fn a_velociraptor_set_that_lies_is_refused_naming_what_is_wrong() {
    let snap = path("format1/snapshot_005");
    let refused = |files: &[PathBuf; 4]| {
        failure(&["haloes", &snap, "--catalogue", files[0].to_str().unwrap()])
    };
    // Particle_IDs cut short of Num_of_particles_in_groups.
    let dir = tempfile::tempdir().unwrap();
    let files = write_velociraptor_of_rockstar(dir.path(), "cut", None, 5);
    let msg = refused(&files);
    assert!(msg.contains("truncated"), "{msg}");
    // Of another output by its scale factor.
    let dir = tempfile::tempdir().unwrap();
    let files = write_velociraptor_of_rockstar(dir.path(), "early", Some(0.8), 0);
    let msg = refused(&files);
    assert!(msg.contains("same output"), "{msg}");
    // Offsets past the end: the last object's Offset beyond the IDs listed.
    let dir = tempfile::tempdir().unwrap();
    let files = write_velociraptor_of_rockstar(dir.path(), "past", None, 0);
    {
        use hdf5_pure::FileBuilder;
        let n = 113u64;
        let mut f = FileBuilder::new();
        f.create_dataset("File_id")
            .with_i32_data(&[0])
            .with_shape(&[1]);
        f.create_dataset("Num_of_files")
            .with_i32_data(&[1])
            .with_shape(&[1]);
        f.create_dataset("Num_of_groups")
            .with_u64_data(&[n])
            .with_shape(&[1]);
        f.create_dataset("Total_num_of_groups")
            .with_u64_data(&[n])
            .with_shape(&[1]);
        let big: Vec<u64> = (0..n).map(|i| i * 1_000_000).collect();
        for name in ["Group_Size", "Offset", "Offset_unbound"] {
            f.create_dataset(name).with_u64_data(&big).with_shape(&[n]);
        }
        f.create_dataset("Parent_halo_ID")
            .with_i64_data(&vec![-1; n as usize])
            .with_shape(&[n]);
        f.write(&files[0]).unwrap();
    }
    let msg = refused(&files);
    assert!(msg.contains("past the"), "{msg}");
}

#[test]
fn a_velociraptor_set_of_several_tasks_is_the_single_files_catalogue() {
    let dir = tempfile::tempdir().unwrap();
    let set = VrSet::of_rockstar(None);
    let single = set.write_hdf5(dir.path(), "one", 1, 0);
    let multi = set.write_hdf5(dir.path(), "out_005", 3, 0);
    assert!(multi[4].ends_with("out_005.catalog_groups.1"), "{multi:?}");
    let snap = path("format1/snapshot_005");
    let sets = |cat: &Path, objects: &str| {
        let mut args = vec![
            "haloes",
            snap.as_str(),
            "--catalogue",
            cat.to_str().unwrap(),
        ];
        args.extend(ALL_MEMBERS);
        args.extend(["--objects", objects]);
        member_sets(&ok_json(&args))
    };
    for objects in ["groups", "subhaloes"] {
        assert_eq!(
            sets(&multi[5], objects),
            sets(&single[0], objects),
            "{objects}"
        );
    }
    // Any one of the twelve files names the set.
    let reference = sets(&single[0], "groups");
    for f in &multi {
        assert_eq!(sets(f, "groups"), reference, "{f:?}");
    }
    let v = ok_json(&["inspect", multi[11].to_str().unwrap()]);
    assert_eq!(
        (
            &v["format"],
            &v["num_files"],
            &v["n_groups"],
            &v["n_subhaloes"]
        ),
        (&json!("velociraptor"), &json!(12), &json!(106), &json!(7)),
        "{v}"
    );
    // The analysis is the single file's, and so Rockstar's.
    let three = analyze_with("vr3", &multi[2], dir.path());
    let one = analyze_with("vr1", &single[0], dir.path());
    assert_eq!(three["haloes"], one["haloes"]);
    assert_eq!(three["haloes"].as_array().unwrap().len(), 33);
    // A task's file missing is named, whichever file names the set.
    std::fs::remove_file(&multi[7]).unwrap();
    for named in [&multi[0], &multi[9]] {
        let msg = failure(&["haloes", &snap, "--catalogue", named.to_str().unwrap()]);
        assert!(msg.contains("out_005.properties.1"), "{msg}");
    }
}

#[test]
fn velociraptor_ascii_set_is_the_hdf5_sets_catalogue_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let set = VrSet::of_rockstar(None);
    let hdf5 = set.write_hdf5(dir.path(), "h5", 1, 0);
    let ascii = set.write_ascii(dir.path(), "out_005", 1, 0);
    assert!(ascii[5].ends_with("out_005.units"), "{ascii:?}");
    let snap = path("format1/snapshot_005");
    let rockstar = path("rockstar/halos_005.0.bin");
    for objects in ["groups", "subhaloes"] {
        let sets = |cat: &str| {
            let mut args = vec!["haloes", snap.as_str(), "--catalogue", cat];
            args.extend(ALL_MEMBERS);
            args.extend(["--objects", objects]);
            member_sets(&ok_json(&args))
        };
        let reference = sets(&rockstar);
        assert_eq!(sets(hdf5[0].to_str().unwrap()), reference, "{objects}");
        // Any of the six files names the set, .siminfo and .units too.
        for f in &ascii {
            assert_eq!(sets(f.to_str().unwrap()), reference, "{objects} {f:?}");
        }
    }
    let from_ascii = analyze_with("vra", &ascii[4], dir.path());
    let from_hdf5 = analyze_with("vrh", &hdf5[0], dir.path());
    assert_eq!(from_ascii["haloes"], from_hdf5["haloes"]);
    assert_eq!(from_ascii["haloes"].as_array().unwrap().len(), 33);

    let v = ok_json(&["inspect", ascii[1].to_str().unwrap()]);
    assert_eq!(
        (v["kind"].as_str(), v["format"].as_str()),
        (Some("catalogue"), Some("velociraptor"))
    );
    assert_eq!(
        (&v["n_groups"], &v["n_subhaloes"], &v["num_files"]),
        (&json!(106), &json!(7), &json!(6)),
        "{v}"
    );
    assert!(
        (v["scale_factor"].as_f64().unwrap() - 1.0).abs() < 1e-9,
        "{v}"
    );
}

#[test]
fn velociraptor_ascii_set_of_several_tasks_is_the_single_files_catalogue() {
    let dir = tempfile::tempdir().unwrap();
    let set = VrSet::of_rockstar(None);
    let single = set.write_ascii(dir.path(), "one", 1, 0);
    let multi = set.write_ascii(dir.path(), "out_005", 3, 0);
    assert!(multi[4].ends_with("out_005.catalog_groups.1"), "{multi:?}");
    assert!(multi[12].ends_with("out_005.siminfo"), "{multi:?}");
    let snap = path("format1/snapshot_005");
    let sets = |cat: &Path| {
        let mut args = vec![
            "haloes",
            snap.as_str(),
            "--catalogue",
            cat.to_str().unwrap(),
        ];
        args.extend(ALL_MEMBERS);
        args.extend(["--objects", "subhaloes"]);
        member_sets(&ok_json(&args))
    };
    let reference = sets(&single[0]);
    for f in [&multi[0], &multi[6], &multi[12], &multi[13]] {
        assert_eq!(sets(f), reference, "{f:?}");
    }
    let v = ok_json(&["inspect", multi[13].to_str().unwrap()]);
    assert_eq!(
        (&v["num_files"], &v["n_groups"], &v["n_subhaloes"]),
        (&json!(14), &json!(106), &json!(7)),
        "{v}"
    );
}

#[test]
fn a_velociraptor_ascii_set_missing_a_file_or_cut_short_is_refused_naming_it() {
    let snap = path("format1/snapshot_005");
    let set = VrSet::of_rockstar(None);
    let refused =
        |named: &Path| failure(&["haloes", &snap, "--catalogue", named.to_str().unwrap()]);
    // No .siminfo: named, whichever file names the set.
    let dir = tempfile::tempdir().unwrap();
    let files = set.write_ascii(dir.path(), "nosim", 1, 0);
    std::fs::remove_file(&files[4]).unwrap();
    for named in [&files[0], &files[3], &files[5]] {
        let msg = refused(named);
        assert!(
            msg.contains("nosim.siminfo") && msg.contains("missing"),
            "{msg}"
        );
    }
    // A task's part missing: named.
    let dir = tempfile::tempdir().unwrap();
    let files = set.write_ascii(dir.path(), "two", 2, 0);
    std::fs::remove_file(&files[6]).unwrap();
    let msg = refused(&files[8]);
    assert!(msg.contains("two.catalog_particles.unbound.1"), "{msg}");
    // Particle IDs cut short of the stated count: refused as truncated.
    let dir = tempfile::tempdir().unwrap();
    let files = set.write_ascii(dir.path(), "cut", 1, 5);
    let msg = refused(&files[0]);
    assert!(msg.contains("truncated"), "{msg}");
    // A groups file cut short, and one stating a file count it does not have.
    let dir = tempfile::tempdir().unwrap();
    let files = set.write_ascii(dir.path(), "short", 1, 0);
    let text = std::fs::read_to_string(&files[0]).unwrap();
    std::fs::write(&files[0], &text[..text.len() / 2]).unwrap();
    let msg = refused(&files[3]);
    assert!(msg.contains("short.catalog_groups"), "{msg}");
    let dir = tempfile::tempdir().unwrap();
    let files = set.write_ascii(dir.path(), "lies", 1, 0);
    let text = std::fs::read_to_string(&files[0]).unwrap();
    std::fs::write(&files[0], text.replacen("0 1\n", "0 4000000000\n", 1)).unwrap();
    let msg = refused(&files[0]);
    assert!(msg.contains("Num_of_files = 4000000000"), "{msg}");
}

#[test]
fn an_upload_of_velociraptor_ascii_files_is_refused_saying_why() {
    use crate::common::{Client, Server, data_dir, token};
    let (dir, data) = data_dir();
    let files = VrSet::of_rockstar(None).write_ascii(dir.path(), "out_005", 1, 0);
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "gadget4");
    for f in [&files[0], &files[3], &files[4]] {
        let reply = client.put(
            &format!("/v1/simulations/{sim}/snapshots/vr?part=0&parts=6"),
            &alice,
            &std::fs::read(f).unwrap(),
        );
        assert!(reply.status >= 400 && reply.status < 500, "{}", reply.body);
        assert!(
            reply
                .body
                .contains("ASCII variant, which cannot be uploaded"),
            "{}",
            reply.body
        );
    }
    server.terminate();
}

/// A job's result document through the service, the job submitted on simulation `sim`.
fn service_result(client: &crate::common::Client, token: &str, sim: i64, label: &str) -> Value {
    let spec = json!({"haloes": {"source": "catalogue", "label": label, "softening": 0.011}});
    let reply = client.post_json("/v1/jobs", token, &json!({"simulation": sim, "spec": spec}));
    assert_eq!(reply.status, 202, "{}", reply.body);
    let id = reply.json()["id"].as_i64().unwrap();
    let job = crate::common::wait_finished(client, token, id);
    assert_eq!(job["status"], "succeeded", "{job}");
    client
        .get(&format!("/v1/jobs/{id}/result"), Some(token))
        .ok(200)
}

#[test]
fn a_velociraptor_set_uploads_as_parts_and_registers_in_place_and_gives_rockstars_haloes() {
    use crate::common::{Client, Server, data_dir, token};
    let (dir, data) = data_dir();
    let root = dir.path().join("runs");
    std::fs::create_dir_all(root.join("vr")).unwrap();
    let set = VrSet::of_rockstar(None);
    let single = set.write_hdf5(dir.path(), "out_005", 1, 0);
    let multi = set.write_hdf5(&root.join("vr"), "out_005", 2, 0);
    assert!(multi[7].ends_with("vr/out_005.properties.1"), "{multi:?}");
    let alice = token(&data, "alice", false);
    let root_arg = root.display().to_string();
    let server = Server::start_with(&data, &["--import-root", &root_arg]);
    let client = Client::with_timeout(&server, std::time::Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    crate::finder_sets::upload_rockstar_run(&client, &alice, sim);
    // An upload carries no file names: the four files are the parts of one label, the bound
    // particles (catalog_particles) before the unbound, the others in any order.
    let url = |k: usize| format!("/v1/simulations/{sim}/snapshots/vr?part={k}&parts=4");
    for (k, i) in [3, 1, 0, 2].into_iter().enumerate() {
        let reply = client.put(&url(k), &alice, &std::fs::read(&single[i]).unwrap());
        assert_eq!(reply.status, 201, "part {k}: {}", reply.body);
        if k == 3 {
            let header = &reply.json()["header"];
            assert_eq!(header["format"], "velociraptor", "{header}");
            assert_eq!(
                (
                    &header["n_groups"],
                    &header["n_subhaloes"],
                    &header["num_files"]
                ),
                (&json!(106), &json!(7), &json!(4)),
                "{header}"
            );
        }
    }
    // Registered in place by one file of a two-task set: the set is its eight files.
    let answer = client
        .post_json(
            &format!("/v1/simulations/{sim}/snapshots/vr_here"),
            &alice,
            &json!({"path": "vr/out_005.properties.1"}),
        )
        .ok(202);
    assert_eq!(answer["files"].as_array().unwrap().len(), 8, "{answer}");
    let reference = service_result(&client, &alice, sim, "rockstar");
    assert_eq!(reference["haloes"].as_array().unwrap().len(), 33);
    for label in ["vr", "vr_here"] {
        let doc = service_result(&client, &alice, sim, label);
        assert_eq!(doc["haloes"], reference["haloes"], "{label}");
    }
    server.terminate();
}
