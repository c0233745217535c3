//! HBT+ / HBT-HERONS `SubSnap` files (`tests/fixtures/hbt`, written with h5py by its
//! `make_subsnap.py` from the membership Rockstar found on the fixture): the hosts and
//! subhaloes are Rockstar's, the analysis is Rockstar's end to end, the HERONS two-file set is
//! the single file, and files that lie are refused naming what is wrong.

use std::path::{Path, PathBuf};

use crate::catalogue_haloes::{ALL_MEMBERS, analyze_with, failure, member_sets, ok_json, path};
use serde_json::json;

fn hbt(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/hbt")
        .join(rel)
}

fn sets(cat: &Path, objects: &str) -> Vec<std::collections::BTreeSet<u64>> {
    let snap = path("format1/snapshot_005");
    let cat = cat.display().to_string();
    let mut args = vec!["haloes", snap.as_str(), "--catalogue", cat.as_str()];
    args.extend(ALL_MEMBERS);
    args.extend(["--objects", objects]);
    member_sets(&ok_json(&args))
}

#[test]
fn hbt_haloes_of_rockstars_membership_are_rockstars_end_to_end() {
    let single = hbt("SubSnap_005.hdf5");
    let rockstar = PathBuf::from(path("rockstar/halos_005.0.bin"));
    for objects in ["groups", "subhaloes"] {
        let reference = sets(&rockstar, objects);
        assert_eq!(sets(&single, objects), reference, "{objects}");
        // Either file of the two-file set names the set, which holds the single file's
        // objects (in its files' order).
        let mut sorted = reference.clone();
        sorted.sort();
        for k in 0..2 {
            let part = hbt(&format!("set/SubSnap_005.{k}.hdf5"));
            let mut got = sets(&part, objects);
            got.sort();
            assert!(
                got == sorted,
                "{objects} {part:?}: not the single file's objects"
            );
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let doc = analyze_with("hbt", &single, dir.path());
    let reference = analyze_with("rockstar", &rockstar, dir.path());
    assert_eq!(doc["haloes"], reference["haloes"]);
    assert_eq!(doc["haloes"].as_array().unwrap().len(), 33);

    for (file, num_files) in [("SubSnap_005.hdf5", 1), ("set/SubSnap_005.0.hdf5", 2)] {
        let v = ok_json(&["inspect", hbt(file).to_str().unwrap()]);
        assert_eq!(
            (v["kind"].as_str(), v["format"].as_str()),
            (Some("catalogue"), Some("hbt"))
        );
        assert_eq!(
            (
                &v["n_groups"],
                &v["n_subhaloes"],
                &v["num_files"],
                &v["scale_factor"]
            ),
            (&json!(106), &json!(7), &json!(num_files), &json!(1.0)),
            "{v}"
        );
        assert!(v["box_file_units"].is_null(), "{v}");
    }
}

#[test]
fn an_hbt_catalogue_that_lies_is_refused_naming_what_is_wrong() {
    let snap = path("format1/snapshot_005");
    let refused = |cat: &Path| failure(&["haloes", &snap, "--catalogue", cat.to_str().unwrap()]);
    // Of another output: paired with the z = 0.2 snapshot, refused by its ScaleFactor.
    let early = path("format1/snapshot_004");
    let single = hbt("SubSnap_005.hdf5");
    let msg = failure(&["haloes", &early, "--catalogue", single.to_str().unwrap()]);
    assert!(msg.contains("same output"), "{msg}");
    // Nbound one more than the IDs listed.
    let msg = refused(&hbt("lying/SubSnap_005.hdf5"));
    assert!(
        msg.contains("TrackId 5 has Nbound = 44, but SubhaloParticles lists 43"),
        "{msg}"
    );
    // A part of the set missing: named.
    let dir = tempfile::tempdir().unwrap();
    let part0 = dir.path().join("SubSnap_005.0.hdf5");
    std::fs::copy(hbt("set/SubSnap_005.0.hdf5"), &part0).unwrap();
    let msg = refused(&part0);
    assert!(
        msg.contains("SubSnap_005.1.hdf5") && msg.contains("missing"),
        "{msg}"
    );
    // A file of a set that has lost its .<k>: NumberOfFiles says there are others.
    let bare = dir.path().join("SubSnap_005.hdf5");
    std::fs::copy(hbt("set/SubSnap_005.1.hdf5"), &bare).unwrap();
    let msg = refused(&bare);
    assert!(msg.contains("NumberOfFiles = 2"), "{msg}");
    // Truncated.
    let bytes = std::fs::read(&single).unwrap();
    let cut = dir.path().join("cut.hdf5");
    std::fs::write(&cut, &bytes[..bytes.len() - 4096]).unwrap();
    let msg = refused(&cut);
    assert!(msg.contains("truncated"), "{msg}");
}

#[test]
fn hbt_heap_references_that_lie_are_refused_not_followed() {
    // SubhaloParticles' global heap collections found by their signature and corrupted: a
    // collection size past the file's end, then an object size past the collection's.
    let bytes = std::fs::read(hbt("SubSnap_005.hdf5")).unwrap();
    let at: Vec<usize> = bytes
        .windows(5)
        .enumerate()
        .filter(|(_, w)| w == b"GCOL\x01")
        .map(|(i, _)| i)
        .collect();
    assert!(!at.is_empty());
    let dir = tempfile::tempdir().unwrap();
    let snap = path("format1/snapshot_005");
    for (name, offset, value) in [
        ("size", 8usize, u64::MAX / 2),
        ("object", 16 + 8, 1u64 << 40),
    ] {
        let mut b = bytes.clone();
        for &g in &at {
            b[g + offset..g + offset + 8].copy_from_slice(&value.to_le_bytes());
        }
        let p = dir.path().join(format!("{name}.hdf5"));
        std::fs::write(&p, &b).unwrap();
        let msg = failure(&["haloes", &snap, "--catalogue", p.to_str().unwrap()]);
        assert!(msg.contains("global heap collection"), "{name}: {msg}");
    }
}
