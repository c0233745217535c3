//! The simulation code's own haloes through `ttt serve`: a GADGET-4 HDF5 run and its FoF/SUBFIND
//! catalogue uploaded as they are, a job taking its groups from the catalogue giving the
//! document of a job running FoF on the same files, and a catalogue kept to its role.

use std::time::Duration;

use crate::common::{Client, Server, data_dir, fixture_bytes, token, wait_finished};
use serde_json::{Value, json};

/// Runs a job to its end; its final state.
fn run_job(client: &Client, token: &str, sim: i64, spec: Value) -> Value {
    let reply = client.post_json("/v1/jobs", token, &json!({"simulation": sim, "spec": spec}));
    assert_eq!(reply.status, 202, "{}", reply.body);
    let id = reply.json()["id"].as_i64().unwrap();
    wait_finished(client, token, id)
}

fn result_of(client: &Client, token: &str, sim: i64, spec: Value) -> Value {
    let job = run_job(client, token, sim, spec);
    assert_eq!(job["status"], "succeeded", "{job}");
    client
        .get(&format!("/v1/jobs/{}/result", job["id"]), Some(token))
        .ok(200)
}

fn upload(client: &Client, token: &str, sim: i64, label: &str, file: &str) -> Value {
    client
        .put(
            &format!("/v1/simulations/{sim}/snapshots/{label}"),
            token,
            &fixture_bytes(file),
        )
        .ok(201)
}

#[test]
fn a_gadget4_hdf5_run_and_its_catalogue_are_analysed_as_uploaded() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    upload(&client, &alice, sim, "z50", "hdf5/snapshot_000.hdf5");
    let z0 = upload(&client, &alice, sim, "z0", "hdf5/snapshot_005.hdf5");
    assert_eq!(z0["kind"], "snapshot");
    let cat = upload(
        &client,
        &alice,
        sim,
        "fof_z0",
        "hdf5/fof_subhalo_tab_005.hdf5",
    );
    assert_eq!(cat["kind"], "catalogue");
    let header = &cat["header"];
    assert_eq!(header["kind"], "catalogue");
    assert_eq!(header["format"], "hdf5");
    assert_eq!(
        (
            &header["n_groups"],
            &header["n_subhaloes"],
            &header["n_ids"]
        ),
        (&json!(80), &json!(78), &json!(9591))
    );
    assert_eq!(header["scale_factor"], 1.0);
    assert_eq!(header["box_file_units"], 10568.75);
    // The binary catalogue of the same output, under its own label.
    let bin = upload(
        &client,
        &alice,
        sim,
        "fof_bin",
        "format1/fof_subhalo_tab_005",
    );
    assert_eq!(bin["header"]["format"], 1);
    assert_eq!(bin["header"]["n_groups"], 80);
    let listed = client
        .get(&format!("/v1/simulations/{sim}/snapshots"), Some(&alice))
        .ok(200);
    let kinds: Vec<(&str, &str)> = listed["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| (s["label"].as_str().unwrap(), s["kind"].as_str().unwrap()))
        .collect();
    assert_eq!(
        kinds,
        [
            ("fof_bin", "catalogue"),
            ("fof_z0", "catalogue"),
            ("z0", "snapshot"),
            ("z50", "snapshot")
        ]
    );

    // The catalogue's groups and FoF's on the same files are the same haloes, so everything
    // after them is the same too; only the provenance says where the groups came from.
    let fof = result_of(
        &client,
        &alice,
        sim,
        json!({"haloes": {"softening": 0.011}}),
    );
    let from_hdf5 = result_of(
        &client,
        &alice,
        sim,
        json!({"haloes": {"source": "catalogue", "label": "fof_z0", "softening": 0.011}}),
    );
    let from_binary = result_of(
        &client,
        &alice,
        sim,
        json!({"haloes": {"source": "catalogue", "label": "fof_bin", "softening": 0.011}}),
    );
    assert_eq!(
        from_hdf5["provenance"]["spec"]["haloes"]["source"],
        "catalogue"
    );
    let inputs: Vec<&str> = from_hdf5["provenance"]["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["label"].as_str().unwrap())
        .collect();
    assert_eq!(inputs, ["z50", "z0", "fof_z0"]);
    assert!(fof["haloes"].as_array().unwrap().len() > 10);
    for doc in [&from_hdf5, &from_binary] {
        let mut doc = doc.clone();
        let mut fof = fof.clone();
        doc["provenance"].take();
        fof["provenance"].take();
        assert!(
            doc == fof,
            "the catalogue job's document differs from the FoF job's"
        );
    }
}

#[test]
fn a_catalogue_is_kept_to_its_role_and_its_own_output() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    upload(&client, &alice, sim, "z50", "format1/snapshot_000");
    upload(&client, &alice, sim, "z0", "format1/snapshot_005");
    upload(
        &client,
        &alice,
        sim,
        "fof_z0",
        "format1/fof_subhalo_tab_005",
    );

    // A label holds one kind.
    let p = client
        .put(
            &format!("/v1/simulations/{sim}/snapshots/fof_z0?part=0&parts=1"),
            &alice,
            &fixture_bytes("format1/snapshot_004"),
        )
        .problem(409);
    assert!(
        p["detail"].as_str().unwrap().contains("holds a catalogue"),
        "{p}"
    );
    // A truncated catalogue is refused with the reader's message, and nothing is kept.
    let whole = fixture_bytes("hdf5/fof_subhalo_tab_005.hdf5");
    let p = client
        .put(
            &format!("/v1/simulations/{sim}/snapshots/cut"),
            &alice,
            &whole[..whole.len() - 1000],
        )
        .problem(422);
    let detail = p["detail"].as_str().unwrap();
    assert!(
        detail.contains("part 0") && !detail.contains("incoming"),
        "{detail}"
    );
    client
        .get(
            &format!("/v1/simulations/{sim}/snapshots/cut"),
            Some(&alice),
        )
        .problem(404);

    // The spec names a catalogue where it wants one, and a snapshot where it wants one.
    for (spec, field) in [
        (
            json!({"haloes": {"source": "catalogue", "label": "z0"}}),
            "spec.haloes.label",
        ),
        (
            json!({"haloes": {"source": "catalogue", "label": "fof_z1"}}),
            "spec.haloes.label",
        ),
        (
            json!({"snapshots": {"select": "fof_z0"}}),
            "spec.snapshots.select",
        ),
        (
            json!({"haloes": {"source": "catalogue"}}),
            "spec.haloes.label",
        ),
    ] {
        let reply = client.post_json(
            "/v1/jobs",
            &alice,
            &json!({"simulation": sim, "spec": spec}),
        );
        let p = reply.problem(422);
        assert_eq!(p["field"], field, "{p}");
    }

    // Paired with a snapshot of another output, the job fails and says why.
    upload(&client, &alice, sim, "z0.2", "format1/snapshot_004");
    let job = run_job(
        &client,
        &alice,
        sim,
        json!({
            "snapshots": {"ic": "z50", "select": "z0.2", "others": []},
            "haloes": {"source": "catalogue", "label": "fof_z0"}
        }),
    );
    assert_eq!(job["status"], "failed", "{job}");
    let error = job["error"].as_str().unwrap();
    assert!(error.contains("same output"), "{error}");
}

#[test]
fn a_rockstar_catalogue_uploads_and_a_job_takes_its_hosts() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    upload(&client, &alice, sim, "z50", "format1/snapshot_000");
    upload(&client, &alice, sim, "z0", "format1/snapshot_005");
    let cat = upload(&client, &alice, sim, "rockstar", "rockstar/halos_005.0.bin");
    assert_eq!(cat["kind"], "catalogue", "{cat}");
    let header = &cat["header"];
    assert_eq!(header["format"], "rockstar", "{cat}");
    assert_eq!(
        (
            &header["n_groups"],
            &header["n_subhaloes"],
            &header["n_ids"]
        ),
        (&json!(106), &json!(7), &json!(12_367)),
        "{cat}"
    );
    // The ASCII catalogue holds no members: refused as neither a snapshot nor a catalogue.
    let ascii = client.put(
        &format!("/v1/simulations/{sim}/snapshots/rockstar_ascii"),
        &alice,
        &fixture_bytes("rockstar/halos_005.0.ascii"),
    );
    ascii.problem(422);
    let spec = r#"{"haloes": {"source": "catalogue", "label": "rockstar", "softening": 0.011}}"#;
    let job = result_of(&client, &alice, sim, serde_json::from_str(spec).unwrap());
    // The same document as `ttt analyze` on the same files.
    let spec_path = dir.path().join("spec.json");
    std::fs::write(&spec_path, spec).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ttt"))
        .arg("analyze")
        .arg("--spec")
        .arg(&spec_path)
        .arg("--snapshot")
        .arg(format!(
            "z50={}",
            crate::common::fixture("format1/snapshot_000").display()
        ))
        .arg("--snapshot")
        .arg(format!(
            "z0={}",
            crate::common::fixture("format1/snapshot_005").display()
        ))
        .arg("--catalogue")
        .arg(format!(
            "rockstar={}",
            crate::common::fixture("rockstar/halos_005.0.bin").display()
        ))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reference: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(job["haloes"], reference["haloes"]);
    assert_eq!(job["haloes"].as_array().unwrap().len(), 33);
    server.terminate();
}

#[test]
fn an_ahf_pair_uploads_as_two_parts_told_apart_by_content_and_a_job_takes_its_hosts() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "gadget4");
    upload(&client, &alice, sim, "z50", "format1/snapshot_000");
    upload(&client, &alice, sim, "z0", "format1/snapshot_005");
    let (halos, particles) =
        crate::catalogue_haloes::write_ahf_of_rockstar(dir.path(), "snap_005.z0.000");
    let url = |k: usize| format!("/v1/simulations/{sim}/snapshots/ahf?part={k}&parts=2");
    // The particles file first, as part 0: the parts are told apart by content, not order.
    let first = client.put(&url(0), &alice, &std::fs::read(&particles).unwrap());
    assert_eq!(first.status, 201, "{}", first.body);
    // One file alone is no whole catalogue; a single-part AHF upload is refused.
    let alone = client.put(
        &format!("/v1/simulations/{sim}/snapshots/ahf_alone"),
        &alice,
        &std::fs::read(&halos).unwrap(),
    );
    alone.problem(422);
    let cat = client
        .put(&url(1), &alice, &std::fs::read(&halos).unwrap())
        .ok(201);
    let header = &cat["header"];
    assert_eq!(header["format"], "ahf", "{cat}");
    assert_eq!(
        (
            &header["n_groups"],
            &header["n_subhaloes"],
            &header["num_files"]
        ),
        (&json!(106), &json!(7), &json!(2)),
        "{cat}"
    );
    // The files hold no time (the upload has no names), nor a box.
    assert!(
        header["scale_factor"].is_null() && header["box_file_units"].is_null(),
        "{cat}"
    );
    let spec = r#"{"haloes": {"source": "catalogue", "label": "ahf", "softening": 0.011}}"#;
    let job = result_of(&client, &alice, sim, serde_json::from_str(spec).unwrap());
    // The same haloes as Rockstar's files give for the same membership.
    let rockstar = upload(&client, &alice, sim, "rockstar", "rockstar/halos_005.0.bin");
    assert_eq!(rockstar["kind"], "catalogue");
    let spec = r#"{"haloes": {"source": "catalogue", "label": "rockstar", "softening": 0.011}}"#;
    let reference = result_of(&client, &alice, sim, serde_json::from_str(spec).unwrap());
    assert_eq!(job["haloes"], reference["haloes"]);
    assert_eq!(job["haloes"].as_array().unwrap().len(), 33);
    server.terminate();
}
