//! GADGET-4's FoF/SUBFIND catalogues of the fixture run: the binary and HDF5 files against each
//! other, against the group lengths GADGET-4 reported and against the group-ordered snapshot
//! they index; format-2, big-endian and multi-file re-encodings; refusals; `ttt inspect`; a
//! multi-file catalogue uploaded part by part and used by a job.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::fixture;
use hdf5_pure::{AttrValue, FileBuilder};
use serde_json::Value;
use tidal_torque::catalogues::{
    is_catalogue, load_catalogue_files, open_catalogue, validate_catalogue_part,
};
use tidal_torque::snapfiles::open_snapshot;
use ttt_core::halo::catalogue::GroupCatalogue;

const BINARY: &str = "format1/fof_subhalo_tab_005";
const HDF5: &str = "hdf5/fof_subhalo_tab_005.hdf5";

fn open(rel: &str) -> GroupCatalogue {
    open_catalogue(&fixture(rel)).expect("fixture catalogue").0
}

fn err(r: anyhow::Result<impl std::fmt::Debug>) -> String {
    format!("{:#}", r.expect_err("refused"))
}

fn group_lengths(c: &GroupCatalogue) -> Vec<u64> {
    c.groups.iter().map(|g| g.len_type.iter().sum()).collect()
}

#[test]
fn binary_and_hdf5_catalogues_are_the_same_and_fit_gadget4s_group_lengths() {
    let bin = open(BINARY);
    let h5 = open(HDF5);
    assert_eq!(bin, h5);
    assert_eq!((bin.groups.len(), bin.subhaloes.len()), (80, 78));
    assert_eq!(
        (bin.scale_factor, bin.redshift, bin.box_size),
        (1.0, 0.0, 10568.75)
    );

    let text = std::fs::read_to_string(fixture("fof_grouplen_z0.txt")).unwrap();
    let want: Vec<u64> = text.lines().map(|l| l.trim().parse().unwrap()).collect();
    assert_eq!(group_lengths(&bin), want);

    // Dark matter only; groups are contiguous in the group-ordered snapshot from particle 0.
    let mut next = 0;
    for (g, o) in bin.groups.iter().enumerate() {
        assert_eq!(o.len_type[1], o.len_type.iter().sum::<u64>(), "group {g}");
        assert_eq!(o.offset_type[1], next, "group {g}");
        next += o.len_type[1];
    }
    assert_eq!(next, 9591);

    // Every subhalo lies inside its group, in group order.
    let mut last_group = 0;
    for (s, o) in bin.subhaloes.iter().enumerate() {
        let g = o.group.expect("SubhaloGroupNr") as usize;
        assert!(g >= last_group, "subhalo {s}");
        last_group = g;
        let host = &bin.groups[g];
        let (a, b) = (o.offset_type[1], o.offset_type[1] + o.len_type[1]);
        let (lo, hi) = (host.offset_type[1], host.offset_type[1] + host.len_type[1]);
        assert!(
            lo <= a && b <= hi,
            "subhalo {s}: {a}..{b} outside group {g}'s {lo}..{hi}"
        );
    }
}

#[test]
fn each_subhalo_sits_on_one_of_its_particles_in_the_snapshot() {
    // SUBFIND's SubhaloPos is the member at the potential minimum: in the group-ordered
    // snapshot the catalogue indexes, one of the subhalo's own particles is exactly there.
    let cat = open(BINARY);
    let (snap, _, _) = open_snapshot(&fixture("format1/snapshot_005")).unwrap();
    assert_eq!(snap.header.time, cat.scale_factor);
    for (s, o) in cat.subhaloes.iter().enumerate() {
        let (a, n) = (o.offset_type[1] as usize, o.len_type[1] as usize);
        let best = snap.pos[a..a + n]
            .iter()
            .map(|p| {
                (0..3)
                    .map(|c| (p[c] - o.pos[c]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-3, "subhalo {s}: nearest member {best} kpc/h away");
    }
}

/// The payloads of a little-endian format-1 file's records.
fn records(bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut o = 0;
    while o < bytes.len() {
        let n = u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap()) as usize;
        out.push(bytes[o + 4..o + 4 + n].to_vec());
        o += n + 8;
    }
    out
}

/// Blocks of the fixture with 8-byte elements (GroupOffsetType, GroupFirstSub, SubhaloGroupNr,
/// SubhaloOffsetType); every other data block has 4-byte elements.
const WIDE: [usize; 4] = [6, 18, 19, 26];
/// The first subhalo block of the fixture (SubhaloGroupNr).
const FIRST_SUBHALO_BLOCK: usize = 19;

/// Writes `payloads` (little-endian, as read) in format 1 or 2, in either byte order.
fn encode(payloads: &[Vec<u8>], big: bool, format2: bool) -> Vec<u8> {
    let u32b = |v: u32| {
        if big {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        }
    };
    let mut out = Vec::new();
    for (i, p) in payloads.iter().enumerate() {
        let mut p = p.clone();
        if big {
            // The header: six i64 counts, an i32 and its padding, three f64.
            let widths: Vec<usize> = if i == 0 {
                [8, 8, 8, 8, 8, 8, 4, 4, 8, 8, 8].to_vec()
            } else {
                let w = if WIDE.contains(&i) { 8 } else { 4 };
                vec![w; p.len() / w]
            };
            let mut at = 0;
            for w in widths {
                p[at..at + w].reverse();
                at += w;
            }
        }
        if format2 {
            out.extend(u32b(8));
            out.extend(b"BLK ");
            out.extend(u32b(p.len() as u32 + 8));
            out.extend(u32b(8));
        }
        out.extend(u32b(p.len() as u32));
        out.extend(&p);
        out.extend(u32b(p.len() as u32));
    }
    out
}

#[test]
fn format_2_and_big_endian_re_encodings_read_the_same() {
    let bytes = std::fs::read(fixture(BINARY)).unwrap();
    let payloads = records(&bytes);
    assert_eq!(payloads.len(), 37);
    assert_eq!(encode(&payloads, false, false), bytes);
    let want = open(BINARY);
    let dir = tempfile::tempdir().unwrap();
    for (big, format2, name) in [(true, false, "1"), (false, true, "2"), (true, true, "2")] {
        let path = dir.path().join(format!("fof_subhalo_tab_{big}_{format2}"));
        std::fs::write(&path, encode(&payloads, big, format2)).unwrap();
        assert!(is_catalogue(&path).unwrap());
        let (got, info) = open_catalogue(&path).expect("re-encoded");
        assert_eq!(got, want, "big {big}, format 2 {format2}");
        assert_eq!(info.format, name);
    }
}

/// The fixture's records split into parts by groups: part `i` holds the groups `cuts[i]..
/// cuts[i + 1]` and their subhaloes (GADGET-4 keeps a group's subhaloes in its file).
fn split_binary(dir: &Path, cuts: &[usize]) -> Vec<PathBuf> {
    let bytes = std::fs::read(fixture(BINARY)).unwrap();
    let payloads = records(&bytes);
    let cat = open(BINARY);
    let lens = group_lengths(&cat);
    let n_files = cuts.len() - 1;
    let mut paths = Vec::new();
    for i in 0..n_files {
        let (g0, g1) = (cuts[i], cuts[i + 1]);
        let in_part = |g: u64| (g0..g1).contains(&(g as usize));
        let s0 = cat
            .subhaloes
            .iter()
            .take_while(|s| s.group.unwrap() < g0 as u64)
            .count();
        let s1 = s0
            + cat.subhaloes[s0..]
                .iter()
                .take_while(|s| in_part(s.group.unwrap()))
                .count();
        let (ng, ns) = (g1 - g0, s1 - s0);
        let nids: u64 = lens[g0..g1].iter().sum();
        let mut head = payloads[0].clone();
        head[0..8].copy_from_slice(&(ng as i64).to_le_bytes());
        head[8..16].copy_from_slice(&(ns as i64).to_le_bytes());
        head[16..24].copy_from_slice(&(nids as i64).to_le_bytes());
        head[48..52].copy_from_slice(&(n_files as i32).to_le_bytes());
        let mut part = vec![head];
        for (b, p) in payloads.iter().enumerate().skip(1) {
            let (rows, lo, n) = if b < FIRST_SUBHALO_BLOCK {
                (80, g0, ng)
            } else {
                (78, s0, ns)
            };
            // GADGET-4 writes no block for an empty table.
            if n > 0 {
                let w = p.len() / rows;
                part.push(p[lo * w..(lo + n) * w].to_vec());
            }
        }
        let path = dir.join(format!("fof_subhalo_tab_005.{i}"));
        std::fs::write(&path, encode(&part, false, false)).unwrap();
        paths.push(path);
    }
    paths
}

/// The fixture's catalogue written as GADGET-4 HDF5 parts split at `cuts`; a part without
/// groups gets empty `Group` and `Subhalo` groups (no datasets), as GADGET-4 writes it.
/// `negative_len` stores group 0's type-1 length as -1.
fn split_hdf5(dir: &Path, cuts: &[usize], negative_len: bool) -> Vec<PathBuf> {
    let cat = open(HDF5);
    let n_files = cuts.len() - 1;
    let mut paths = Vec::new();
    for i in 0..n_files {
        let (g0, g1) = (cuts[i], cuts[i + 1]);
        let s0 = cat
            .subhaloes
            .iter()
            .take_while(|s| s.group.unwrap() < g0 as u64)
            .count();
        let s1 = cat
            .subhaloes
            .iter()
            .take_while(|s| s.group.unwrap() < g1 as u64)
            .count();
        let groups = &cat.groups[g0..g1];
        let subs = &cat.subhaloes[s0..s1];
        let nids: u64 = groups.iter().flat_map(|g| g.len_type).sum();
        let mut f = FileBuilder::new();
        let mut h = f.create_group("Header");
        for (k, v) in [
            ("Ngroups_ThisFile", groups.len() as u64),
            ("Ngroups_Total", 80),
            ("Nsubhalos_ThisFile", subs.len() as u64),
            ("Nsubhalos_Total", 78),
            ("Nids_ThisFile", nids),
            ("Nids_Total", 9591),
        ] {
            h.set_attr(k, AttrValue::U64(v));
        }
        h.set_attr("NumFiles", AttrValue::I32(n_files as i32));
        h.set_attr("Time", AttrValue::F64(cat.scale_factor));
        h.set_attr("Redshift", AttrValue::F64(cat.redshift));
        h.set_attr("BoxSize", AttrValue::F64(cat.box_size));
        f.add_group(h.finish());
        for (table, objects) in [("Group", groups), ("Subhalo", subs)] {
            let mut g = f.create_group(table);
            let n = objects.len() as u64;
            if n > 0 {
                let mut lt: Vec<i32> = objects
                    .iter()
                    .flat_map(|o| o.len_type.map(|x| x as i32))
                    .collect();
                let len: Vec<i32> = objects
                    .iter()
                    .map(|o| o.len_type.iter().sum::<u64>() as i32)
                    .collect();
                if negative_len && table == "Group" {
                    lt[1] = -1;
                }
                let ot: Vec<i64> = objects
                    .iter()
                    .flat_map(|o| o.offset_type.map(|x| x as i64))
                    .collect();
                let pos: Vec<f32> = objects
                    .iter()
                    .flat_map(|o| o.pos.map(|x| x as f32))
                    .collect();
                let mass: Vec<f32> = objects.iter().map(|o| o.mass as f32).collect();
                g.create_dataset(&format!("{table}Len"))
                    .with_i32_data(&len)
                    .with_shape(&[n]);
                g.create_dataset(&format!("{table}LenType"))
                    .with_i32_data(&lt)
                    .with_shape(&[n, 6]);
                g.create_dataset(&format!("{table}OffsetType"))
                    .with_i64_data(&ot)
                    .with_shape(&[n, 6]);
                g.create_dataset(&format!("{table}Pos"))
                    .with_f32_data(&pos)
                    .with_shape(&[n, 3]);
                g.create_dataset(&format!("{table}Mass"))
                    .with_f32_data(&mass)
                    .with_shape(&[n]);
                if table == "Subhalo" {
                    let nr: Vec<i64> = objects.iter().map(|o| o.group.unwrap() as i64).collect();
                    g.create_dataset("SubhaloGroupNr")
                        .with_i64_data(&nr)
                        .with_shape(&[n]);
                }
            }
            f.add_group(g.finish());
        }
        let path = dir.join(format!("fof_subhalo_tab_005.{i}.hdf5"));
        f.write(&path).unwrap();
        paths.push(path);
    }
    paths
}

#[test]
fn multi_file_catalogues_combine_to_the_single_file() {
    let want = open(BINARY);
    let dir = tempfile::tempdir().unwrap();
    let bin = split_binary(dir.path(), &[0, 40, 80]);
    let h5 = split_hdf5(dir.path(), &[0, 40, 80], false);
    for parts in [&bin, &h5] {
        // By the base, by any part, and from the list the service keeps.
        let base = dir.path().join("fof_subhalo_tab_005");
        let (got, info) = load_catalogue_files(parts).expect("combine");
        assert_eq!(got, want);
        assert_eq!((info.num_files, info.n_groups, info.n_ids), (2, 80, 9591));
        assert_eq!(open_catalogue(&parts[1]).expect("by part").0, want);
        if parts == &bin {
            assert_eq!(open_catalogue(&base).expect("by base").0, want);
        }
        let one = validate_catalogue_part(&parts[1]).expect("one part");
        assert_eq!((one.num_files, one.n_groups), (2, 40));
        // A part alone, or twice, is not the catalogue.
        let msg = err(load_catalogue_files(&parts[..1]));
        assert!(msg.contains("2 files"), "{msg}");
        let msg = err(load_catalogue_files(&[parts[0].clone(), parts[0].clone()]));
        assert!(msg.contains("fof_subhalo_tab_005.0"), "{msg}");
    }
    let msg = err(load_catalogue_files(&[bin[0].clone(), h5[1].clone()]));
    assert!(msg.contains("format"), "{msg}");

    // A part without groups has no group blocks (binary) or datasets (HDF5).
    let d3 = tempfile::tempdir().unwrap();
    let bin3 = split_binary(d3.path(), &[0, 40, 40, 80]);
    assert_eq!(std::fs::metadata(&bin3[1]).unwrap().len(), 88);
    assert_eq!(
        load_catalogue_files(&bin3)
            .expect("binary with empty part")
            .0,
        want
    );
    let h53 = split_hdf5(d3.path(), &[0, 40, 40, 80], false);
    assert_eq!(
        load_catalogue_files(&h53).expect("HDF5 with empty part").0,
        want
    );
    assert_eq!(
        open_catalogue(&d3.path().join("fof_subhalo_tab_005"))
            .unwrap()
            .0,
        want
    );

    // A missing part is named.
    std::fs::remove_file(&bin3[2]).unwrap();
    let msg = err(open_catalogue(&bin3[0]));
    assert!(
        msg.contains("fof_subhalo_tab_005.2") && msg.contains("missing"),
        "{msg}"
    );
}

#[test]
fn damaged_files_are_refused_naming_the_file_and_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture(BINARY)).unwrap();
    let cut = dir.path().join("cut_tab");
    for len in [2, 50, 100, 420, 5_000, 14_400, bytes.len() - 1] {
        std::fs::write(&cut, &bytes[..len]).unwrap();
        let msg = err(open_catalogue(&cut));
        assert!(msg.contains("cut_tab"), "{len}: {msg}");
        assert!(
            len < 4 || msg.contains("truncated") || msg.contains("not found"),
            "{len}: {msg}"
        );
        assert!(validate_catalogue_part(&cut).is_err());
    }
    // Cut at the end of a group block: the subhaloes are missing.
    std::fs::write(&cut, &bytes[..13_336]).unwrap();
    let msg = err(open_catalogue(&cut));
    assert!(msg.contains("SubhaloGroupNr not found"), "{msg}");

    let mut flipped = bytes.clone();
    flipped[2680 + 4 + 960] ^= 0x40; // GroupVel's trailing marker
    let bad = dir.path().join("bad_marker");
    std::fs::write(&bad, &flipped).unwrap();
    let msg = err(open_catalogue(&bad));
    assert!(
        msg.contains("bad_marker") && msg.contains("marker") && msg.contains("2680"),
        "{msg}"
    );

    let mut negative = bytes.clone();
    negative[92..96].copy_from_slice(&(-3i32).to_le_bytes()); // GroupLen of group 0
    let neg = dir.path().join("negative");
    std::fs::write(&neg, &negative).unwrap();
    let msg = err(validate_catalogue_part(&neg));
    assert!(
        msg.contains("GroupLen") && msg.contains("negative"),
        "{msg}"
    );

    let h5 = std::fs::read(fixture(HDF5)).unwrap();
    let cut5 = dir.path().join("cut.hdf5");
    for len in [9, 2_000, 30_000, h5.len() - 1] {
        std::fs::write(&cut5, &h5[..len]).unwrap();
        let msg = err(open_catalogue(&cut5));
        assert!(msg.contains("cut.hdf5"), "{len}: {msg}");
    }
    std::fs::write(&cut5, &h5[..30_000]).unwrap();
    let msg = err(validate_catalogue_part(&cut5));
    assert!(msg.contains("truncated"), "{msg}");

    let bad5 = split_hdf5(dir.path(), &[0, 80], true);
    let msg = err(validate_catalogue_part(&bad5[0]));
    assert!(
        msg.contains("Group/GroupLenType") && msg.contains("negative"),
        "{msg}"
    );
}

#[test]
fn snapshots_and_catalogues_are_told_apart() {
    for snap in [
        "format1/snapshot_005",
        "format2/snapshot_005",
        "hdf5/snapshot_005.hdf5",
    ] {
        assert!(!is_catalogue(&fixture(snap)).unwrap(), "{snap}");
        let msg = err(open_catalogue(&fixture(snap)));
        assert!(
            msg.contains("snapshot") && msg.contains("not a"),
            "{snap}: {msg}"
        );
    }
    for cat in [BINARY, HDF5] {
        assert!(is_catalogue(&fixture(cat)).unwrap());
        let msg = err(open_snapshot(&fixture(cat)));
        assert!(msg.contains("fof_subhalo_tab_005"), "{msg}");
        assert!(
            msg.contains("not a Gadget snapshot")
                || msg.contains("group catalogue, not a snapshot"),
            "{cat}: {msg}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.txt");
    std::fs::write(&text, "neither a snapshot nor a catalogue\n").unwrap();
    assert!(!is_catalogue(&text).unwrap());
    let msg = err(open_catalogue(&text));
    assert!(
        msg.contains("notes.txt") && msg.contains("not a GADGET-4 group catalogue"),
        "{msg}"
    );
    let msg = err(open_snapshot(&text));
    assert!(
        msg.contains("notes.txt") && msg.contains("not a Gadget snapshot"),
        "{msg}"
    );
}

#[test]
fn ttt_inspect_describes_both_catalogue_files() {
    let text = std::fs::read_to_string(fixture("fof_grouplen_z0.txt")).unwrap();
    let largest: Vec<u64> = text
        .lines()
        .take(5)
        .map(|l| l.trim().parse().unwrap())
        .collect();
    for (rel, format) in [(BINARY, "1"), (HDF5, "hdf5")] {
        let out = Command::new(env!("CARGO_BIN_EXE_ttt"))
            .arg("inspect")
            .arg(fixture(rel))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["kind"], "catalogue");
        assert_eq!(v["format"], format);
        assert_eq!(
            (
                v["n_groups"].as_u64(),
                v["n_subhaloes"].as_u64(),
                v["n_ids"].as_u64()
            ),
            (Some(80), Some(78), Some(9591))
        );
        assert_eq!(v["num_files"], 1);
        assert_eq!(v["box_file_units"], 10568.75);
        assert_eq!(
            (v["scale_factor"].as_f64(), v["redshift"].as_f64()),
            (Some(1.0), Some(0.0))
        );
        assert_eq!(
            v["bytes"].as_u64(),
            Some(std::fs::metadata(fixture(rel)).unwrap().len())
        );
        let got: Vec<u64> = serde_json::from_value(v["largest_group_lengths"].clone()).unwrap();
        assert_eq!(got, largest);
    }
}

#[test]
fn a_multi_file_catalogue_is_uploaded_part_by_part_and_used_by_a_job() {
    use crate::common::{Client, Server, data_dir, token};
    use serde_json::json;
    let dir = tempfile::tempdir().unwrap();
    let parts = split_binary(dir.path(), &[0, 30, 80]);
    let (_data_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, std::time::Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    for (label, file) in [
        ("z50", "format1/snapshot_000"),
        ("z0", "format1/snapshot_005"),
    ] {
        let bytes = std::fs::read(fixture(file)).unwrap();
        client
            .put(
                &format!("/v1/simulations/{sim}/snapshots/{label}"),
                &alice,
                &bytes,
            )
            .ok(201);
    }
    let url = |k: usize| format!("/v1/simulations/{sim}/snapshots/fof_z0?part={k}&parts=2");
    let first = client
        .put(&url(1), &alice, &std::fs::read(&parts[1]).unwrap())
        .ok(201);
    assert_eq!(first["kind"], "catalogue");
    assert_eq!(first["complete"], false);
    assert_eq!(first["part_header"]["n_groups"], 50);
    // Part 0 of a snapshot cannot join a catalogue's parts.
    let snapshot = std::fs::read(fixture("format1/snapshot_004")).unwrap();
    client.put(&url(0), &alice, &snapshot).problem(409);
    let whole = client
        .put(&url(0), &alice, &std::fs::read(&parts[0]).unwrap())
        .ok(201);
    assert_eq!(whole["complete"], true);
    assert_eq!(whole["header"]["n_groups"], 80);
    assert_eq!(whole["header"]["n_ids"], 9591);
    assert_eq!(whole["header"]["num_files"], 2);

    let spec = json!({"haloes": {"source": "catalogue", "label": "fof_z0",
                                 "unbind": false, "min_particles": 19, "max_particles": null}});
    let reply = client.post_json(
        "/v1/jobs",
        &alice,
        &json!({"simulation": sim, "spec": spec}),
    );
    assert_eq!(reply.status, 202, "{}", reply.body);
    let id = reply.json()["id"].as_i64().unwrap();
    let job = crate::common::wait_finished(&client, &alice, id);
    assert_eq!(job["status"], "succeeded", "{job}");
    // Without unbinding every one of the 80 groups is a halo, numbered as in the catalogue.
    let result = client
        .get(&format!("/v1/jobs/{id}/result"), Some(&alice))
        .ok(200);
    let lengths = group_lengths(&open(BINARY));
    let haloes = result["haloes"].as_array().unwrap();
    assert_eq!(haloes.len(), 80);
    for h in haloes {
        let g = h["id"].as_u64().unwrap() as usize;
        assert_eq!(h["n_bound"].as_u64(), Some(lengths[g]), "group {g}");
    }
    let inputs = &result["provenance"]["inputs"];
    assert_eq!(inputs[2]["label"], "fof_z0");
}
