//! Halo finders' multi-file sets through `ttt serve`: Rockstar's chunks and HBT+'s `SubSnap`
//! files uploaded as the parts of one label, and Rockstar's chunks, AHF's pair and HBT+'s set
//! registered in place by naming one file, each giving the haloes the fixture's single Rockstar
//! file gives; Rockstar's text catalogue described, and refused as a halo source.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use serde_json::{Value, json};

use crate::catalogue_haloes::{write_ahf_of_rockstar, write_rockstar_chunks};
use crate::common::{Client, Server, data_dir, fixture_bytes, token, wait_finished};
use crate::in_place::{register, wait_registered};

const SPEC: &str = r#"{"haloes": {"source": "catalogue", "label": "LABEL", "softening": 0.011}}"#;

/// The haloes of a finished job on catalogue `label`.
fn haloes_of(client: &Client, token: &str, sim: i64, label: &str) -> Vec<Value> {
    let spec: Value = serde_json::from_str(&SPEC.replace("LABEL", label)).unwrap();
    let reply = client.post_json("/v1/jobs", token, &json!({"simulation": sim, "spec": spec}));
    assert_eq!(reply.status, 202, "{}", reply.body);
    let job = wait_finished(client, token, reply.json()["id"].as_i64().unwrap());
    assert_eq!(job["status"], "succeeded", "{job}");
    let result = client
        .get(&format!("/v1/jobs/{}/result", job["id"]), Some(token))
        .ok(200);
    result["haloes"].as_array().unwrap().clone()
}

/// Haloes as a set, without their catalogue numbers: the chunks deal Rockstar's haloes out in
/// another order, which renumbers them but must change nothing else.
fn unnumbered(haloes: &[Value]) -> BTreeSet<String> {
    haloes
        .iter()
        .map(|h| {
            let mut h = h.clone();
            h.as_object_mut().unwrap().remove("id");
            h.to_string()
        })
        .collect()
}

/// Uploads the fixture's z = 50 and z = 0 snapshots and Rockstar's file of z = 0, labelled
/// `z50`, `z0` and `rockstar`.
pub(crate) fn upload_rockstar_run(client: &Client, token: &str, sim: i64) {
    for (label, file) in [
        ("z50", "format1/snapshot_000"),
        ("z0", "format1/snapshot_005"),
        ("rockstar", "rockstar/halos_005.0.bin"),
    ] {
        client
            .put(
                &format!("/v1/simulations/{sim}/snapshots/{label}"),
                token,
                &fixture_bytes(file),
            )
            .ok(201);
    }
}

/// The counts of a catalogue's header: files, groups, subhaloes, member IDs.
fn counts(header: &Value) -> (Value, Value, Value, Value) {
    (
        header["num_files"].clone(),
        header["n_groups"].clone(),
        header["n_subhaloes"].clone(),
        header["n_ids"].clone(),
    )
}

const ROCKSTAR_COUNTS: (i64, i64, i64, i64) = (3, 106, 7, 12_367);

fn expected(num_files: i64) -> (Value, Value, Value, Value) {
    let (_, g, s, i) = ROCKSTAR_COUNTS;
    (json!(num_files), json!(g), json!(s), json!(i))
}

/// A server (with `import_root` for in-place files) and a user's token.
fn start(data: &Path, import_root: Option<&Path>) -> (Server, String) {
    let alice = token(data, "alice", false);
    let server = match import_root {
        Some(root) => {
            let root = root.display().to_string();
            Server::start_with(data, &["--import-root", &root])
        }
        None => Server::start(data),
    };
    (server, alice)
}

#[test]
fn a_rockstar_chunk_set_uploads_as_the_parts_of_one_label_and_gives_the_single_files_haloes() {
    let (dir, data) = data_dir();
    let chunks = dir.path().join("chunks");
    std::fs::create_dir_all(&chunks).unwrap();
    write_rockstar_chunks(&chunks, 3, &[0, 1, 2]);
    let chunk = |k: usize| std::fs::read(chunks.join(format!("halos_005.{k}.bin"))).unwrap();
    let (server, alice) = start(&data, None);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    upload_rockstar_run(&client, &alice, sim);
    let url =
        |label: &str, k: usize| format!("/v1/simulations/{sim}/snapshots/{label}?part={k}&parts=3");

    // Two of three chunks are no catalogue yet: a job on it is refused, saying so.
    client.put(&url("chunks", 0), &alice, &chunk(0)).ok(201);
    client.put(&url("chunks", 1), &alice, &chunk(1)).ok(201);
    let listed = client
        .get(
            &format!("/v1/simulations/{sim}/snapshots/chunks"),
            Some(&alice),
        )
        .ok(200);
    assert_eq!(listed["complete"], false, "{listed}");
    let spec: Value = serde_json::from_str(&SPEC.replace("LABEL", "chunks")).unwrap();
    let early = client.post_json(
        "/v1/jobs",
        &alice,
        &json!({"simulation": sim, "spec": spec}),
    );
    let problem = early.problem(422);
    assert!(
        problem["detail"]
            .as_str()
            .unwrap()
            .contains("no complete halo catalogue"),
        "{problem}"
    );

    let whole = client.put(&url("chunks", 2), &alice, &chunk(2)).ok(201);
    assert_eq!(whole["header"]["format"], "rockstar", "{whole}");
    assert_eq!(counts(&whole["header"]), expected(3), "{whole}");

    let single = haloes_of(&client, &alice, sim, "rockstar");
    let split = haloes_of(&client, &alice, sim, "chunks");
    assert_eq!(single.len(), 33);
    assert_eq!(unnumbered(&split), unnumbered(&single));

    // Chunks uploaded in another order are the same set (Rockstar's chunks are a partition of
    // the box: any order gives the same haloes); one chunk given twice is refused, named.
    let (k0, k2) = (chunk(0), chunk(2));
    client.put(&url("shuffled", 0), &alice, &k2).ok(201);
    client.put(&url("shuffled", 1), &alice, &chunk(1)).ok(201);
    let last = client.put(&url("shuffled", 2), &alice, &k0).ok(201);
    assert_eq!(counts(&last["header"]), expected(3), "{last}");
    let shuffled = haloes_of(&client, &alice, sim, "shuffled");
    assert_eq!(unnumbered(&shuffled), unnumbered(&single));
    client.put(&url("twice", 0), &alice, &k0).ok(201);
    client.put(&url("twice", 1), &alice, &chunk(1)).ok(201);
    let twice = client.put(&url("twice", 2), &alice, &k0);
    let problem = twice.problem(422);
    assert!(
        problem["detail"].as_str().unwrap().contains("chunk"),
        "{problem}"
    );
    server.terminate();
}

fn paths_of(snapshot: &Value) -> Vec<String> {
    snapshot["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["path"].as_str().unwrap().to_string())
        .collect()
}

#[test]
fn finder_sets_registered_in_place_are_found_whole_by_one_name_and_analysed() {
    let (dir, data) = data_dir();
    let root = dir.path().join("lustre");
    let run = root.join("run7");
    std::fs::create_dir_all(run.join("rockstar")).unwrap();
    std::fs::create_dir_all(run.join("ahf")).unwrap();
    std::fs::create_dir_all(run.join("broken")).unwrap();
    for name in ["snapshot_000", "snapshot_005"] {
        std::fs::copy(
            crate::common::fixture(&format!("format1/{name}")),
            run.join(name),
        )
        .unwrap();
    }
    write_rockstar_chunks(&run.join("rockstar"), 3, &[0, 1, 2]);
    write_ahf_of_rockstar(&run.join("ahf"), "snap_005.z0.000");
    // A set with its middle chunk missing.
    write_rockstar_chunks(&run.join("broken"), 3, &[0, 2]);
    let (server, alice) = start(&data, Some(&root));
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    register(&client, &alice, sim, "z50", "run7/snapshot_000").ok(202);
    register(&client, &alice, sim, "z0", "run7/snapshot_005").ok(202);
    client
        .put(
            &format!("/v1/simulations/{sim}/snapshots/rockstar"),
            &alice,
            &fixture_bytes("rockstar/halos_005.0.bin"),
        )
        .ok(201);

    // Naming the middle chunk registers all three.
    let answer = register(
        &client,
        &alice,
        sim,
        "chunks",
        "run7/rockstar/halos_005.1.bin",
    )
    .ok(202);
    assert_eq!(
        paths_of(&answer),
        (0..3)
            .map(|k| format!("run7/rockstar/halos_005.{k}.bin"))
            .collect::<Vec<_>>(),
        "{answer}"
    );
    let chunks = wait_registered(&client, &alice, sim, "chunks");
    assert_eq!(chunks["registration"]["state"], "ready", "{chunks}");
    assert_eq!(counts(&chunks["header"]), expected(3), "{chunks}");

    // Naming AHF's particles file registers the pair, and its names give the redshift.
    let answer = register(
        &client,
        &alice,
        sim,
        "ahf",
        "run7/ahf/snap_005.z0.000.AHF_particles",
    )
    .ok(202);
    let mut files = paths_of(&answer);
    files.sort();
    assert_eq!(
        files,
        [
            "run7/ahf/snap_005.z0.000.AHF_halos",
            "run7/ahf/snap_005.z0.000.AHF_particles"
        ],
        "{answer}"
    );
    let ahf = wait_registered(&client, &alice, sim, "ahf");
    assert_eq!(ahf["registration"]["state"], "ready", "{ahf}");
    assert_eq!(ahf["header"]["format"], "ahf", "{ahf}");
    // AHF lists a host's subhaloes' particles among its own too: 345 IDs more than Rockstar.
    assert_eq!(
        counts(&ahf["header"]),
        (json!(2), json!(106), json!(7), json!(12_712)),
        "{ahf}"
    );
    assert_eq!(ahf["header"]["redshift"], json!(0.0), "{ahf}");

    // A chunk missing inside a set is refused at registration, named.
    let broken = register(
        &client,
        &alice,
        sim,
        "broken",
        "run7/broken/halos_005.2.bin",
    );
    let detail = if broken.status == 202 {
        let state = wait_registered(&client, &alice, sim, "broken");
        assert_eq!(state["registration"]["state"], "failed", "{state}");
        state["registration"]["error"].to_string()
    } else {
        broken.problem(422)["detail"].to_string()
    };
    assert!(detail.contains("halos_005.1.bin"), "{detail}");

    let single = haloes_of(&client, &alice, sim, "rockstar");
    assert_eq!(single.len(), 33);
    assert_eq!(
        unnumbered(&haloes_of(&client, &alice, sim, "chunks")),
        unnumbered(&single)
    );
    assert_eq!(haloes_of(&client, &alice, sim, "ahf"), single);
    // Nothing of the in-place sets was copied into the store but the uploaded file.
    assert_eq!(crate::common::files_in(&data.join("objects")).len(), 1);
    server.terminate();
}

#[test]
fn rockstars_text_catalogue_is_described_and_refused_as_a_halo_source_saying_where_members_are() {
    let ascii = crate::common::fixture("rockstar/halos_005.0.ascii");
    let out = crate::common::ttt()
        .arg("inspect")
        .arg(&ascii)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    // What Rockstar's header and its 113 rows say: the haloes of the binary file beside it,
    // which has their members (106 hosts and 7 subhaloes).
    assert_eq!(
        (
            &v["kind"],
            &v["format"],
            &v["n_groups"],
            &v["members"],
            &v["scale_factor"],
            &v["rockstar_version"]
        ),
        (
            &json!("catalogue"),
            &json!("rockstar-ascii"),
            &json!(113),
            &json!(false),
            &json!(1.0),
            &json!("0.99.9-RC3")
        ),
        "{v}"
    );
    assert_eq!(v["largest_group_lengths"][0], 1219, "{v}");
    let note = v["note"].as_str().unwrap();
    assert!(note.contains("halos_<snap>.<chunk>.bin"), "{note}");

    // As a halo source it is refused, saying that members are needed and where they are.
    let out = crate::common::ttt()
        .arg("haloes")
        .arg(crate::common::fixture("format1/snapshot_005"))
        .arg("--catalogue")
        .arg(&ascii)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(
        msg.contains("113 haloes") && msg.contains("not their member particles"),
        "{msg}"
    );
    assert!(msg.contains("halos_<snap>.<chunk>.bin"), "{msg}");

    // So is an upload of it, with the same words.
    let (_dir, data) = data_dir();
    let (server, alice) = start(&data, None);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "gadget4");
    let reply = client.put(
        &format!("/v1/simulations/{sim}/snapshots/rockstar_ascii"),
        &alice,
        &fixture_bytes("rockstar/halos_005.0.ascii"),
    );
    let detail = reply.problem(422)["detail"].as_str().unwrap().to_string();
    assert!(
        detail.contains("not their member particles") && detail.contains("OUTPUT_FORMAT"),
        "{detail}"
    );
    server.terminate();
}

#[test]
fn an_hbt_set_uploads_as_its_parts_and_registers_in_place_and_gives_rockstars_haloes() {
    let hbt = |rel: &str| {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/hbt")
            .join(rel)
    };
    let (dir, data) = data_dir();
    let root = dir.path().join("runs");
    std::fs::create_dir_all(root.join("hbt")).unwrap();
    for k in 0..2 {
        let name = format!("SubSnap_005.{k}.hdf5");
        std::fs::copy(hbt(&format!("set/{name}")), root.join("hbt").join(&name)).unwrap();
    }
    let (server, alice) = start(&data, Some(&root));
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    upload_rockstar_run(&client, &alice, sim);
    let single = client
        .put(
            &format!("/v1/simulations/{sim}/snapshots/hbt1"),
            &alice,
            &std::fs::read(hbt("SubSnap_005.hdf5")).unwrap(),
        )
        .ok(201);
    assert_eq!(single["header"]["format"], "hbt", "{single}");
    let url = |k: usize| format!("/v1/simulations/{sim}/snapshots/hbt2?part={k}&parts=2");
    for k in 0..2 {
        let bytes = std::fs::read(hbt(&format!("set/SubSnap_005.{k}.hdf5"))).unwrap();
        let reply = client.put(&url(k), &alice, &bytes).ok(201);
        if k == 1 {
            assert_eq!(
                (
                    &reply["header"]["format"],
                    &reply["header"]["num_files"],
                    &reply["header"]["n_groups"],
                    &reply["header"]["n_subhaloes"]
                ),
                (&json!("hbt"), &json!(2), &json!(106), &json!(7)),
                "{reply}"
            );
        }
    }
    // Registered in place by its second file: both are found.
    let answer = register(&client, &alice, sim, "hbt3", "hbt/SubSnap_005.1.hdf5").ok(202);
    assert_eq!(
        paths_of(&answer),
        ["hbt/SubSnap_005.0.hdf5", "hbt/SubSnap_005.1.hdf5"],
        "{answer}"
    );
    let registered = wait_registered(&client, &alice, sim, "hbt3");
    assert_eq!(registered["registration"]["state"], "ready", "{registered}");

    let rockstar = haloes_of(&client, &alice, sim, "rockstar");
    assert_eq!(rockstar.len(), 33);
    assert_eq!(haloes_of(&client, &alice, sim, "hbt1"), rockstar);
    // The set's files hold the hosts in another order, which renumbers them.
    for label in ["hbt2", "hbt3"] {
        let haloes = haloes_of(&client, &alice, sim, label);
        assert_eq!(unnumbered(&haloes), unnumbered(&rockstar), "{label}");
    }
    server.terminate();
}

#[test]
fn a_velociraptor_ascii_set_registered_in_place_gives_rockstars_haloes() {
    let (dir, data) = data_dir();
    let root = dir.path().join("runs");
    let vr = root.join("vr");
    std::fs::create_dir_all(&vr).unwrap();
    let files = crate::catalogue_haloes::VrSet::of_rockstar(None).write_ascii(&vr, "out_005", 2, 0);
    let (server, alice) = start(&data, Some(&root));
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    upload_rockstar_run(&client, &alice, sim);
    // Named by its .siminfo, the set is every file of both tasks and the two info files.
    let answer = register(&client, &alice, sim, "vr", "vr/out_005.siminfo").ok(202);
    let mut listed = paths_of(&answer);
    listed.sort();
    let mut written: Vec<String> = files
        .iter()
        .map(|f| format!("vr/{}", f.file_name().unwrap().to_string_lossy()))
        .collect();
    written.sort();
    assert_eq!(listed, written, "{answer}");
    let registered = wait_registered(&client, &alice, sim, "vr");
    assert_eq!(registered["registration"]["state"], "ready", "{registered}");
    assert_eq!(
        registered["header"]["format"], "velociraptor",
        "{registered}"
    );
    let rockstar = haloes_of(&client, &alice, sim, "rockstar");
    assert_eq!(rockstar.len(), 33);
    assert_eq!(
        unnumbered(&haloes_of(&client, &alice, sim, "vr")),
        unnumbered(&rockstar)
    );
    server.terminate();
}
