//! GADGET-4's own FoF groups against the built-in friends-of-friends, on the fixture run:
//! `ttt haloes --catalogue` and `ttt analyze --catalogue` give the haloes FoF gives, SUBFIND's
//! subhaloes lie inside the groups, and a catalogue paired with a snapshot it does not index is
//! refused.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::{Value, json};
use ttt_core::snapshot::gadget;

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/gadget4-tcdm-32")
        .join(rel)
}

fn ttt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ttt"))
        .args(args)
        .output()
        .expect("ttt runs")
}

fn ok_json(args: &[&str]) -> Value {
    let out = ttt(args);
    assert!(
        out.status.success(),
        "ttt {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

fn failure(args: &[&str]) -> String {
    let out = ttt(args);
    assert!(!out.status.success(), "ttt {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn path(rel: &str) -> String {
    fixture(rel).display().to_string()
}

/// Each halo's member IDs.
fn member_sets(doc: &Value) -> Vec<BTreeSet<u64>> {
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

const ALL_MEMBERS: [&str; 6] = ["--no-unbind", "--min", "0", "--max", "0", "--members"];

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
