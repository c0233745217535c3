//! Snapshots registered where they lie (`ttt serve --import-root`): a job on them gives the
//! bytes `ttt analyze` gives on the same files; paths that escape their root are refused; a
//! file changed after registration fails the job that would read it; deleting the simulation
//! leaves the files.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use crate::common::{Client, Server, data_dir, sql, token, ttt, wait_finished, wait_job};
use crate::service_jobs::{SPEC, analyze_reference, submit};

/// The fixture's snapshots and the labels the job reference gives them.
const SNAPSHOTS: [(&str, &str); 6] = [
    ("z50", "snapshot_000"),
    ("z3", "snapshot_001"),
    ("z1.2", "snapshot_002"),
    ("z0.6", "snapshot_003"),
    ("z0.2", "snapshot_004"),
    ("z0", "snapshot_005"),
];

fn fixture(name: &str) -> PathBuf {
    crate::common::fixture(&format!("format1/{name}"))
}

pub(crate) fn register(
    client: &Client,
    token: &str,
    sim: i64,
    label: &str,
    path: &str,
) -> crate::common::Reply {
    client.post_json(
        &format!("/v1/simulations/{sim}/snapshots/{label}"),
        token,
        &json!({ "path": path }),
    )
}

/// Polls snapshot `label` until its registration has ended, for at most 60 s.
pub(crate) fn wait_registered(client: &Client, token: &str, sim: i64, label: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let snapshot = client
            .get(
                &format!("/v1/simulations/{sim}/snapshots/{label}"),
                Some(token),
            )
            .ok(200);
        let state = snapshot["registration"]["state"]
            .as_str()
            .unwrap_or_default();
        if state == "ready" || state == "failed" {
            return snapshot;
        }
        assert!(Instant::now() < deadline, "{snapshot}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Sets a file's modification time `seconds` after now.
fn touch_later(path: &Path, seconds: u64) {
    std::fs::File::options()
        .write(true)
        .open(path)
        .unwrap()
        .set_modified(std::time::SystemTime::now() + Duration::from_secs(seconds))
        .unwrap();
}

#[test]
fn snapshots_registered_in_place_are_analysed_where_they_lie() {
    let (dir, data) = data_dir();
    let root = dir.path().join("parallel-fs");
    let run = root.join("run7");
    std::fs::create_dir_all(&run).unwrap();
    for (_, name) in SNAPSHOTS {
        std::fs::copy(fixture(name), run.join(name)).unwrap();
    }
    let reference = analyze_reference(dir.path(), SPEC);
    let alice = token(&data, "alice", false);
    let admin = token(&data, "root", true);
    let root_arg = root.display().to_string();
    let server = Server::start_with(&data, &["--import-root", &root_arg]);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "tcdm-32");

    // Registered, and a job submitted at once: it waits for the checks if they still run.
    for (label, name) in SNAPSHOTS {
        let answer = register(&client, &alice, sim, label, &format!("run7/{name}")).ok(202);
        assert_eq!(
            answer["files"][0]["path"],
            format!("run7/{name}"),
            "{answer}"
        );
        assert!(answer["registration"]["state"].is_string(), "{answer}");
    }
    let spec: Value = serde_json::from_str(SPEC).unwrap();
    let id = submit(&client, &alice, sim, spec.clone()).ok(202)["id"]
        .as_i64()
        .unwrap();
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "succeeded", "{done}");
    let result = client.get(&format!("/v1/jobs/{id}/result"), Some(&alice));
    assert!(
        result.body == reference,
        "the in-place job's document differs from ttt analyze's"
    );
    let z0 = wait_registered(&client, &alice, sim, "z0");
    assert_eq!(z0["registration"]["state"], "ready", "{z0}");
    assert_eq!(z0["complete"], true);
    let bytes = std::fs::read(fixture("snapshot_005")).unwrap();
    let sha = {
        use sha2::{Digest, Sha256};
        Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    };
    assert_eq!(z0["files"][0]["sha256"], sha.as_str(), "{z0}");
    assert_eq!(z0["header"]["npart_total"][1], 32768, "{z0}");
    // Nothing was copied into the store.
    assert!(crate::common::files_in(&data.join("objects")).is_empty());

    // A job that starts while a snapshot it reads is still being hashed waits for it, saying
    // so; the check refusing the files then fails the job with its words. (The fixture hashes
    // in an instant, so the database is set back to the middle of a check.)
    sql(
        &data,
        "UPDATE snapshots SET registration = 'hashing', registration_fraction = 0.5
         WHERE simulation = ?1 AND label = 'z0'",
        sim,
    );
    let id = submit(&client, &alice, sim, spec.clone()).ok(202)["id"]
        .as_i64()
        .unwrap();
    let waiting = wait_job(&client, &alice, id, "waiting for the hash", |j| {
        j["stage"]
            .as_str()
            .is_some_and(|s| s.starts_with("waiting for the hashing"))
    });
    assert_eq!(waiting["status"], "running", "{waiting}");
    assert!(
        waiting["stage"].as_str().unwrap().contains("\"z0\""),
        "{waiting}"
    );
    sql(
        &data,
        "UPDATE snapshots SET registration = 'failed', registration_error = 'a test says no'
         WHERE simulation = ?1 AND label = 'z0'",
        sim,
    );
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "failed", "{done}");
    assert!(
        done["error"].as_str().unwrap().contains("a test says no"),
        "{done}"
    );
    sql(
        &data,
        "UPDATE snapshots SET registration = 'ready', registration_error = NULL
         WHERE simulation = ?1 AND label = 'z0'",
        sim,
    );

    // Only an admin sees where the roots are.
    let roots = client.get("/v1/import-roots", Some(&admin)).ok(200);
    let canonical = std::fs::canonicalize(&root).unwrap();
    assert_eq!(roots["roots"], json!([canonical.display().to_string()]));
    client.get("/v1/import-roots", Some(&alice)).problem(403);

    // Nothing outside the root is reached, whatever the path says.
    let outside = dir.path().join("outside");
    std::fs::create_dir_all(&outside).unwrap();
    std::fs::copy(fixture("snapshot_005"), outside.join("secret")).unwrap();
    std::os::unix::fs::symlink(outside.join("secret"), run.join("link")).unwrap();
    std::os::unix::fs::symlink(&outside, root.join("elsewhere")).unwrap();
    for (path, words) in [
        ("../outside/secret", "'..'"),
        ("run7/../../outside/secret", "'..'"),
        (outside.join("secret").to_str().unwrap(), "absolute"),
        ("run7/link", "outside its import root"),
        ("elsewhere/secret", "outside its import root"),
        ("run7", "directory"),
        ("run7/snapshot_999", "no file"),
    ] {
        let problem = register(&client, &alice, sim, "escape", path).problem(422);
        let detail = problem["detail"].as_str().unwrap();
        assert!(detail.contains(words), "{path}: {problem}");
        // Only a path the user gave may be quoted back.
        let server_path = dir.path().to_str().unwrap();
        assert!(
            path.contains(server_path) || !detail.contains(server_path),
            "{path}: the server's paths leak: {problem}"
        );
    }
    register(&client, &alice, sim, "z0", "run7/snapshot_005").problem(409);
    let unknown = client.post_json(
        &format!("/v1/simulations/{sim}/snapshots/x"),
        &alice,
        &json!({"path": "run7/snapshot_005", "copy": true}),
    );
    unknown.problem(422);

    // A file that is no snapshot is refused by the check, as its upload would be.
    std::fs::write(run.join("notes.txt"), "not a snapshot\n".repeat(100)).unwrap();
    let answer = register(&client, &alice, sim, "notes", "run7/notes.txt");
    if answer.status == 202 {
        let notes = wait_registered(&client, &alice, sim, "notes");
        assert_eq!(notes["registration"]["state"], "failed", "{notes}");
        assert!(notes["registration"]["error"].is_string(), "{notes}");
    } else {
        answer.problem(422);
    }

    // A file changed after its registration fails the job that would read it, naming it;
    // only touched (the same bytes), it is read.
    let copy = run.join("copy_005");
    std::fs::copy(fixture("snapshot_005"), &copy).unwrap();
    register(&client, &alice, sim, "late", "run7/copy_005").ok(202);
    assert_eq!(
        wait_registered(&client, &alice, sim, "late")["registration"]["state"],
        "ready"
    );
    let late_spec = json!({
        "snapshots": {"ic": "z50", "select": "late", "others": []},
        "haloes": {"softening": 0.011},
        "correlations": null
    });
    let mut changed = bytes.clone();
    let middle = changed.len() / 2;
    changed[middle] ^= 0x5a;
    std::fs::write(&copy, &changed).unwrap();
    touch_later(&copy, 10);
    let id = submit(&client, &alice, sim, late_spec.clone()).ok(202)["id"]
        .as_i64()
        .unwrap();
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "failed", "{done}");
    let error = done["error"].as_str().unwrap();
    assert!(
        error.contains("run7/copy_005") && error.contains("changed"),
        "{error}"
    );
    std::fs::write(&copy, &bytes).unwrap();
    touch_later(&copy, 20);
    let id = submit(&client, &alice, sim, late_spec.clone()).ok(202)["id"]
        .as_i64()
        .unwrap();
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "succeeded", "{done}");
    std::fs::write(&copy, b"short").unwrap();
    let id = submit(&client, &alice, sim, late_spec).ok(202)["id"]
        .as_i64()
        .unwrap();
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "failed", "{done}");
    assert!(
        done["error"].as_str().unwrap().contains("bytes now"),
        "{done}"
    );

    // `ttt remote register` mirrors `ttt remote upload`.
    let out = ttt()
        .args(["remote", "--url", &server.url, "--token", &alice])
        .args(["register", &sim.to_string(), "run7/snapshot_000", "--wait"])
        .env_remove("TTT_URL")
        .env_remove("TTT_TOKEN")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(printed[0]["label"], "snapshot_000", "{printed}");
    assert_eq!(printed[0]["registration"]["state"], "ready", "{printed}");

    // Deleting the simulation deletes the records, never the files.
    assert_eq!(
        client
            .delete(&format!("/v1/simulations/{sim}"), &alice)
            .status,
        204
    );
    for (_, name) in SNAPSHOTS {
        assert!(run.join(name).is_file(), "{name} is gone");
    }
    assert!(copy.is_file());
    server.terminate();

    // A server without roots registers nothing.
    let server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "tcdm-32");
    register(&client, &alice, sim, "z0", "run7/snapshot_005").problem(403);
    server.terminate();
}
