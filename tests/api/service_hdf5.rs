//! HDF5 snapshots through `ttt serve`: uploads validated as the binary files are (a truncated
//! one, or one with impossible values, refused with the reader's message), and a job on the HDF5
//! pair giving the document of a job on the binary pair of the same run.

use std::time::Duration;

use crate::common::{Client, Server, count, data_dir, fixture_bytes, token, wait_finished};
use serde_json::{Value, json};

fn job_document(client: &Client, token: &str, sim: i64) -> Value {
    let reply = client.post_json(
        "/v1/jobs",
        token,
        &json!({"simulation": sim, "spec": {"haloes": {"softening": 0.011}}}),
    );
    assert_eq!(reply.status, 202, "{}", reply.body);
    let id = reply.json()["id"].as_i64().unwrap();
    let job = wait_finished(client, token, id);
    assert_eq!(job["status"], "succeeded", "job {id}: {job}");
    client
        .get(&format!("/v1/jobs/{id}/result"), Some(token))
        .ok(200)
}

#[test]
fn hdf5_uploads_are_accepted_and_a_job_on_them_matches_the_binary_files() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));

    let h5 = client.new_simulation(&alice, "hdf5");
    let up = client
        .put(
            &format!("/v1/simulations/{h5}/snapshots/z50"),
            &alice,
            &fixture_bytes("hdf5/snapshot_000.hdf5"),
        )
        .ok(201);
    assert_eq!(
        (&up["header"]["format"], &up["header"]["layout"]),
        (&json!("hdf5"), &json!("gadget4"))
    );
    assert_eq!(up["header"]["redshift"], 50.0);
    assert_eq!(up["header"]["npart_total"], json!([0, 32768, 0, 0, 0, 0]));
    let z0 = fixture_bytes("hdf5/snapshot_005.hdf5");
    client
        .put(&format!("/v1/simulations/{h5}/snapshots/z0"), &alice, &z0)
        .ok(201);
    let p = client
        .put(
            &format!("/v1/simulations/{h5}/snapshots/cut"),
            &alice,
            &z0[..z0.len() / 2],
        )
        .problem(422);
    assert!(p["detail"].as_str().unwrap().contains("truncated"), "{p}");

    let bin = client.new_simulation(&alice, "binary");
    for (label, file) in [
        ("z50", "format1/snapshot_000"),
        ("z0", "format1/snapshot_005"),
    ] {
        let up = client
            .put(
                &format!("/v1/simulations/{bin}/snapshots/{label}"),
                &alice,
                &fixture_bytes(file),
            )
            .ok(201);
        assert_eq!(up["header"]["format"], 1);
        assert!(up["header"].get("layout").is_none());
    }

    let mut from_hdf5 = job_document(&client, &alice, h5);
    let mut from_binary = job_document(&client, &alice, bin);
    let (a, b) = (
        from_hdf5["provenance"]["inputs"].take(),
        from_binary["provenance"]["inputs"].take(),
    );
    for i in 0..2 {
        assert_eq!(a[i]["label"], b[i]["label"]);
        assert_ne!(a[i]["sha256"], b[i]["sha256"]);
    }
    assert!(
        from_hdf5 == from_binary,
        "the HDF5 job's document differs from the binary job's"
    );
}

#[test]
fn hdf5_uploads_with_impossible_values_are_422_naming_the_particle_and_the_field() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "impossible");
    for bad in crate::common::bad_values::bad_hdf5_files() {
        if bad.message.is_empty() {
            continue;
        }
        let p = client
            .put(
                &format!("/v1/simulations/{sim}/snapshots/{}", bad.name),
                &alice,
                &bad.bytes,
            )
            .problem(422);
        assert_eq!(
            p["detail"].as_str().unwrap(),
            format!("(body): HDF5: {}", bad.message),
            "{}",
            bad.name
        );
    }
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshots"), 0);
    let objects = data.join("objects");
    assert!(
        !objects.exists() || std::fs::read_dir(&objects).unwrap().next().is_none(),
        "nothing stored"
    );
}
