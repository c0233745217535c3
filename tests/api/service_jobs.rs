//! Jobs, the worker pool and the result routes end to end: the real binary on 127.0.0.1 with a
//! temporary data directory. Snapshots are put in the store and recorded with SQL directly, as
//! the upload routes would.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::common::{
    Client, Reply, Server, connect, count, data_dir, runtime, token, ttt, wait_finished,
    wait_running,
};
use serde_json::{Value, json};

const LABELS: [&str; 6] = ["z50", "z3", "z1.2", "z0.6", "z0.2", "z0"];
pub(crate) const SPEC: &str = r#"{"haloes": {"softening": 0.011}}"#;

/// The fixture's binary snapshot number `i`.
fn fixture(i: usize) -> PathBuf {
    crate::common::fixture(&format!("format1/snapshot_{i:03}"))
}

pub(crate) fn put_snapshots(data: &Path, simulation: i64) -> Vec<String> {
    let files: Vec<Vec<u8>> = (0..LABELS.len())
        .map(|i| std::fs::read(fixture(i)).unwrap())
        .collect();
    let files: Vec<&[u8]> = files.iter().map(Vec::as_slice).collect();
    put_labels(data, simulation, &files)
}

/// Stores `files[i]` as `LABELS[i]` of `simulation`, as the upload routes would; the hashes.
fn put_labels(data: &Path, simulation: i64, files: &[&[u8]]) -> Vec<String> {
    use tidal_torque::service::store::Store;
    runtime().block_on(async {
        let store = Store::open(data).unwrap();
        let pool = connect(data).await;
        let mut shas = Vec::new();
        for (label, file) in LABELS.iter().zip(files) {
            let bytes = bytes::Bytes::copy_from_slice(file);
            let n = bytes.len() as i64;
            let body = futures_util::stream::iter(vec![Ok::<_, std::io::Error>(bytes)]);
            let staged = store.stage(body, u64::MAX).await.unwrap();
            let object = store.commit(staged).unwrap();
            sqlx::query(
                "INSERT INTO snapshots (simulation, label, parts, complete, created_at)
                 VALUES (?1, ?2, 1, 1, 0)",
            )
            .bind(simulation)
            .bind(label)
            .execute(&pool)
            .await
            .unwrap();
            sqlx::query(
                "INSERT INTO snapshot_parts (simulation, label, part, sha256, bytes)
                 VALUES (?1, ?2, 0, ?3, ?4)",
            )
            .bind(simulation)
            .bind(label)
            .bind(&object.sha256)
            .bind(n)
            .execute(&pool)
            .await
            .unwrap();
            shas.push(object.sha256);
        }
        pool.close().await;
        shas
    })
}

/// `ttt analyze --out` on the fixture with `spec_text`: the reference document.
pub(crate) fn analyze_reference(dir: &Path, spec_text: &str) -> String {
    let spec = dir.join("spec.json");
    std::fs::write(&spec, spec_text).unwrap();
    let out = dir.join("doc.json");
    let mut cmd = ttt();
    cmd.arg("analyze")
        .arg("--spec")
        .arg(&spec)
        .arg("--out")
        .arg(&out)
        .arg("--haloes-csv")
        .arg(dir.join("haloes.csv"))
        .arg("--haloes-hdf5")
        .arg(dir.join("haloes.hdf5"));
    for (i, label) in LABELS.iter().enumerate() {
        cmd.arg("--snapshot")
            .arg(format!("{label}={}", fixture(i).display()));
    }
    let started = Instant::now();
    let status = cmd.status().unwrap();
    assert!(status.success());
    eprintln!("ttt analyze: {:.2} s", started.elapsed().as_secs_f64());
    std::fs::read_to_string(out).unwrap()
}

pub(crate) fn submit(client: &Client, token: &str, simulation: i64, spec: Value) -> Reply {
    client.post_json(
        "/v1/jobs",
        token,
        &json!({"simulation": simulation, "spec": spec}),
    )
}

#[test]
fn jobs_run_on_stored_snapshots_and_their_results_match_ttt_analyze() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let bob = token(&data, "bob", false);
    let reference = analyze_reference(dir.path(), SPEC);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.post_json("/v1/simulations", &alice, &json!({"name": "tcdm-32"}));
    assert_eq!(sim.status, 201, "{}", sim.body);
    let sim_id = sim.json()["id"].as_i64().unwrap();
    let shas = put_snapshots(&data, sim_id);
    let spec: Value = serde_json::from_str(SPEC).unwrap();

    // Refused at submission: a misspelt field, a snapshot that is not there, a stranger's
    // simulation.
    let bad = submit(
        &client,
        &alice,
        sim_id,
        json!({"haloes": {"linkin_length": 0.2}}),
    );
    let p = bad.problem(422);
    assert!(
        p["detail"]
            .as_str()
            .unwrap()
            .contains("spec.haloes.linkin_length"),
        "{p}"
    );
    // Work without a bound is refused, naming the field.
    let costly = submit(
        &client,
        &alice,
        sim_id,
        json!({"correlations": {"errors": {"method": "bootstrap", "samples": 1_000_000_000, "seed": 1}}}),
    );
    let p = costly.problem(422);
    let detail = p["detail"].as_str().unwrap();
    assert!(
        detail.contains("spec.correlations.errors.samples") && detail.contains("[2, 10000]"),
        "{p}"
    );
    let missing = submit(&client, &alice, sim_id, json!({"snapshots": {"ic": "z99"}}));
    let p = missing.problem(422);
    assert!(p["detail"].as_str().unwrap().contains("z99"), "{p}");
    submit(&client, &bob, sim_id, spec.clone()).problem(422);

    // A job, and a second one cancelled while it waits behind the first.
    let submitted = Instant::now();
    let reply = submit(&client, &alice, sim_id, spec.clone());
    assert_eq!(reply.status, 202, "{}", reply.body);
    let job = reply.json();
    let id = job["id"].as_i64().unwrap();
    assert_eq!(
        reply.location.as_deref(),
        Some(format!("/v1/jobs/{id}").as_str())
    );
    assert!(["queued", "running"].contains(&job["status"].as_str().unwrap()));
    let second = submit(&client, &alice, sim_id, spec.clone()).json();
    let second_id = second["id"].as_i64().unwrap();
    let cancelled = client.request(
        "POST",
        &format!("/v1/jobs/{second_id}/cancel"),
        Some(&alice),
        None,
    );
    assert_eq!(cancelled.status, 200, "{}", cancelled.body);
    let done = wait_finished(&client, &alice, id);
    eprintln!(
        "service job: {:.2} s from submission",
        submitted.elapsed().as_secs_f64()
    );
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["uws_phase"], "COMPLETED");
    assert_eq!(done["attempts"], 1);
    let second = wait_finished(&client, &alice, second_id);
    assert!(
        second["status"] == "cancelled" && second["uws_phase"] == "ABORTED",
        "{second}"
    );
    client
        .request(
            "POST",
            &format!("/v1/jobs/{second_id}/cancel"),
            Some(&alice),
            None,
        )
        .problem(409);
    client
        .get(&format!("/v1/jobs/{second_id}/result"), Some(&alice))
        .problem(409);

    // Another owner sees nothing.
    client
        .get(&format!("/v1/jobs/{id}"), Some(&bob))
        .problem(404);
    client
        .get(&format!("/v1/jobs/{id}/result"), Some(&bob))
        .problem(404);
    assert_eq!(
        client.get("/v1/jobs", Some(&bob)).json()["items"],
        json!([])
    );
    let listed = client
        .get("/v1/jobs?status=succeeded&limit=1", Some(&alice))
        .json();
    assert_eq!(listed["items"][0]["id"], id);

    // The result is the CLI's document byte for byte, and every part route agrees with it.
    let result = client.get(&format!("/v1/jobs/{id}/result"), Some(&alice));
    assert_eq!(result.status, 200);
    assert_eq!(result.content_type, "application/json");
    assert!(
        result.body == reference,
        "the service's document differs from ttt analyze's"
    );
    let doc: Value = serde_json::from_str(&reference).unwrap();
    let part = |path: &str| {
        let r = client.get(&format!("/v1/jobs/{id}/{path}"), Some(&alice));
        assert_eq!(r.status, 200, "{path}: {}", r.body);
        r.json()
    };
    assert_eq!(part("tables/amplitude"), doc["tables"]["amplitude"]);
    assert_eq!(part("tables/angle"), doc["tables"]["angle"]);
    crate::tabular::check_result_tables(&client, &server.url, &alice, id, dir.path());
    assert_eq!(part("evolution"), doc["evolution"]);
    assert_eq!(part("subsamples"), doc["subsamples"]);
    assert_eq!(part("unbinding"), doc["unbinding"]);
    assert_eq!(part("correlations"), doc["correlations"]);
    assert_eq!(part("histograms/0"), doc["histograms"][0]);
    let filtered = part("correlations?variant=true_ic&statistic=eta2");
    for set in filtered["sets"].as_array().into_iter().flatten() {
        let variants = set["variants"].as_array().unwrap();
        assert!(variants.iter().all(|v| v["name"] == "true_ic"), "{set}");
        for bin in variants.iter().flat_map(|v| v["bins"].as_array().unwrap()) {
            assert!(
                bin.get("eta").is_none() && bin.get("eta_error").is_none(),
                "{bin}"
            );
        }
    }
    // `table:row` finds the histogram of that row, named by the row's own fields.
    for (table, row) in [("amplitude", 0), ("amplitude", 7), ("angle", 12)] {
        let expected = &doc["tables"][table][row];
        let by_row = part(&format!("histograms/{table}:{row}"));
        assert_eq!(by_row["table"], table);
        for key in ["comparison", "method", "z", "z_pair", "stopping"] {
            assert_eq!(by_row[key], expected[key], "{table}:{row} {key}");
        }
        let n: i64 = by_row["counts"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_i64().unwrap())
            .sum::<i64>()
            + by_row["below"].as_i64().unwrap()
            + by_row["above"].as_i64().unwrap();
        assert_eq!(
            n,
            expected["n"].as_i64().unwrap(),
            "{table}:{row} counts every halo"
        );
    }
    assert_ne!(
        part("histograms/amplitude:0"),
        part("histograms/amplitude:7")
    );
    client
        .get(&format!("/v1/jobs/{id}/histograms/nope"), Some(&alice))
        .problem(404);
    client
        .get(
            &format!("/v1/jobs/{id}/histograms/amplitude:999"),
            Some(&alice),
        )
        .problem(404);
    // A result stored before its parts were (an older data directory) gets them at the
    // first read, from the document.
    let parts = "SELECT COUNT(*) FROM job_parts";
    let stored = count(&data, parts);
    assert!(stored > 90, "{stored} parts");
    crate::common::sql(&data, "DELETE FROM job_parts WHERE job = ?1", id);
    assert_eq!(count(&data, parts), 0);
    let row = &doc["tables"]["angle"][3];
    let expected = doc["histograms"]
        .as_array()
        .unwrap()
        .iter()
        .find(|h| {
            h["table"] == "angle"
                && ["comparison", "method", "z", "z_pair", "stopping"]
                    .iter()
                    .all(|k| h[k] == row[k])
        })
        .unwrap();
    assert_eq!(&part("histograms/angle:3"), expected);
    assert_eq!(count(&data, parts), stored);
    assert_eq!(part("tables/angle"), doc["tables"]["angle"]);
    let n_sets = doc["correlations"]["sets"].as_array().map_or(0, Vec::len);
    assert_eq!(part("models").as_array().unwrap().len(), n_sets);
    let haloes = doc["haloes"].as_array().unwrap();
    let mut paged = Vec::new();
    let mut cursor = String::new();
    loop {
        let page = part(&format!("haloes?limit=7&cursor={cursor}"));
        paged.extend(page["items"].as_array().unwrap().iter().cloned());
        match page["next_cursor"].as_str() {
            Some(c) => cursor = c.to_string(),
            None => break,
        }
    }
    assert_eq!(&paged, haloes);
    let big = part("haloes?min_particles=200&limit=500");
    let expected: Vec<&Value> = haloes
        .iter()
        .filter(|h| h["n_bound"].as_i64().unwrap() >= 200)
        .collect();
    assert_eq!(big["items"].as_array().unwrap().len(), expected.len());
    // A count cannot be negative: the schema's minimum, refused as the schema says.
    let negative = client.get(
        &format!("/v1/jobs/{id}/haloes?max_particles=-1"),
        Some(&alice),
    );
    negative.problem(400);

    // Every figure the result can draw is listed and served as SVG.
    let figures = part("figures");
    let figures = figures.as_array().unwrap();
    let names: Vec<&str> = figures
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    for expected in [
        "amplitude-initial",
        "angle-final",
        "evolution-amplitude",
        "eta2",
    ] {
        assert!(names.contains(&expected), "{names:?}");
    }
    for f in figures {
        let svg = client.get(f["href"].as_str().unwrap(), Some(&alice));
        assert_eq!(svg.status, 200, "{}", svg.body);
        assert_eq!(svg.content_type, "image/svg+xml");
        assert!(svg.body.contains("<svg") && svg.body.trim_end().ends_with("</svg>"));
        assert!(
            svg.body.contains(f["paper"].as_str().unwrap()),
            "{}",
            f["name"]
        );
    }
    let p = client
        .get(&format!("/v1/jobs/{id}/figures/nope.svg"), Some(&alice))
        .problem(404);
    assert!(p["detail"].as_str().unwrap().contains("eta2"), "{p}");
    client
        .get(&format!("/v1/jobs/{id}/figures/eta2.png"), Some(&alice))
        .problem(404);
    client
        .get(
            &format!("/v1/jobs/{id}/figures/eta2.svg?compare=x"),
            Some(&alice),
        )
        .problem(422);
    client
        .get(&format!("/v1/jobs/{id}/figures/eta2.svg"), Some(&bob))
        .problem(404);

    // Metrics count the jobs.
    let metrics = client.get("/metrics", None);
    assert!(
        metrics.body.contains("ttt_jobs{status=\"succeeded\"} 1"),
        "{}",
        metrics.body
    );
    assert_eq!(client.get("/readyz", None).status, 200);

    // A stored file gone missing fails that job with a message; the server stays up.
    let object = data.join("objects").join(&shas[3][..2]).join(&shas[3]);
    std::fs::remove_file(&object).unwrap();
    let broken = submit(&client, &alice, sim_id, spec.clone()).json();
    let broken = wait_finished(&client, &alice, broken["id"].as_i64().unwrap());
    assert_eq!(broken["status"], "failed", "{broken}");
    assert_eq!(broken["uws_phase"], "ERROR");
    assert!(
        broken["error"].as_str().unwrap().contains(&shas[3]),
        "{broken}"
    );
    assert_eq!(client.get("/readyz", None).status, 200);
    put_back(&data, &object, 3);

    // A job left running by a crash goes back to the queue on start-up and finishes with the
    // same document.
    drop(client);
    drop(server);
    let crashed = runtime().block_on(async {
        let pool = connect(&data).await;
        let id = sqlx::query(
            "INSERT INTO jobs (owner, simulation, spec, status, attempts, started_at, created_at)
             SELECT owner, simulation, spec, 'running', 1, 1, 1 FROM jobs WHERE id = ?1",
        )
        .bind(id)
        .execute(&pool)
        .await
        .unwrap()
        .last_insert_rowid();
        pool.close().await;
        id
    });
    let server = Server::start(&data);
    let client = Client::new(&server);
    let recovered = wait_finished(&client, &alice, crashed);
    assert_eq!(recovered["status"], "succeeded", "{recovered}");
    assert_eq!(recovered["attempts"], 2);
    let again = client.get(&format!("/v1/jobs/{crashed}/result"), Some(&alice));
    assert!(
        again.body == reference,
        "the recovered job's document differs"
    );
    // Two jobs on the same axes: one legend entry each; a job the caller cannot see is a 404.
    let both = client.get(
        &format!("/v1/jobs/{id}/figures/amplitude-initial.svg?compare={crashed}"),
        Some(&alice),
    );
    assert_eq!(both.status, 200, "{}", both.body);
    assert!(
        both.body.contains(&format!("job {id}")) && both.body.contains(&format!("job {crashed}")),
        "the overlay names both jobs"
    );
    client
        .get(
            &format!("/v1/jobs/{id}/figures/eta2.svg?compare={}", crashed + 100),
            Some(&alice),
        )
        .problem(404);
    server.terminate();
}

#[test]
fn a_cosmology_the_headers_contradict_fails_the_job_unless_said_to_be_right() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let simulation = |name: &str, cosmology: Value| {
        let body = json!({"name": name, "cosmology": cosmology});
        let reply = client.post_json("/v1/simulations", &alice, &body);
        assert_eq!(reply.status, 201, "{}", reply.body);
        let id = reply.json()["id"].as_i64().unwrap();
        put_snapshots(&data, id);
        id
    };
    let run = |sim: i64, spec: Value| {
        let reply = submit(&client, &alice, sim, spec);
        assert_eq!(reply.status, 202, "{}", reply.body);
        let id = reply.json()["id"].as_i64().unwrap();
        (id, wait_finished(&client, &alice, id))
    };
    // Enough to reach the top-hat table, little more.
    let spec = json!({"haloes": {"softening": 0.011}, "shear_methods": ["tophat"],
                      "third_order": false, "correlations": null,
                      "stopping": [{"rule": "fixed", "fraction": 0.35}]});
    let lcdm = json!({"omega_m": 0.3, "omega_lambda": 0.7, "h": 0.7});
    let says_both = |job: &Value| {
        let error = job["error"].as_str().unwrap();
        assert!(
            error.contains(
                "has Ω_m = 0.3, Ω_Λ = 0.7, h = 0.7 but snapshot \"z50\"'s header says \
                            Omega0 = 1, OmegaLambda = 0, HubbleParam = 0.5"
            ) && error.contains("cosmology.headers = \"ignore\""),
            "{job}"
        );
    };

    // The fixture is Einstein–de Sitter: ΛCDM metadata once ran, with the top-hat mean at
    // 0.58 for 1.05. Now the job fails naming both, whether the cosmology is the
    // simulation's or the spec's.
    let wrong = simulation("lcdm", lcdm.clone());
    let (_, job) = run(wrong, spec.clone());
    assert_eq!(job["status"], "failed", "{job}");
    says_both(&job);
    let plain = simulation("plain", Value::Null);
    let mut stated = spec.clone();
    stated["cosmology"] = lcdm.clone();
    let (_, job) = run(plain, stated.clone());
    assert_eq!(job["status"], "failed", "{job}");
    says_both(&job);

    // Said to be right over the headers, it is used.
    let mut trusted = lcdm.clone();
    trusted["headers"] = json!("ignore");
    let overridden = simulation("lcdm-trusted", trusted.clone());
    let (id, job) = run(overridden, spec.clone());
    assert_eq!(job["status"], "succeeded", "{job}");
    let doc = client
        .get(&format!("/v1/jobs/{id}/result"), Some(&alice))
        .json();
    assert_eq!(doc["cosmology"]["omega_m"], 0.3);
    assert_eq!(doc["cosmology"]["source"], "spec");
    stated["cosmology"] = trusted;
    let (_, job) = run(plain, stated);
    assert_eq!(job["status"], "succeeded", "{job}");

    // The headers' own cosmology, stated or not, runs as before.
    let right = simulation("eds", json!({"omega_m": 1, "omega_lambda": 0, "h": 0.5}));
    let (id, job) = run(right, spec.clone());
    assert_eq!(job["status"], "succeeded", "{job}");
    let doc = client
        .get(&format!("/v1/jobs/{id}/result"), Some(&alice))
        .json();
    assert_eq!(doc["cosmology"]["omega_m"], 1.0);
    let (_, job) = run(plain, spec);
    assert_eq!(job["status"], "succeeded", "{job}");
    server.terminate();
}

/// Restores a removed fixture object (read-only, as the store commits them).
fn put_back(data: &Path, object: &Path, i: usize) {
    let _ = data;
    std::fs::copy(fixture(i), object).unwrap();
}

/// Slow enough (exact top-hat sums for every small halo) to be caught running.
/// About 1.5 s on the fixture (most of it 10 000 bootstrap samples of three selections'
/// correlations), so that a test can act while it runs.
const SLOW_SPEC: &str = r#"{"haloes": {"softening": 0.011, "min_particles": 20},
    "tophat": {"evaluation": "exact"}, "third_order": true,
    "correlations": {"errors": {"method": "bootstrap", "samples": 10000, "seed": 1},
        "selections": [{"snapshot": "z0.6", "min_particles": 5}, {"snapshot": "z1.2", "min_particles": 5}]}}"#;

#[test]
fn a_job_killed_with_the_server_is_run_again_after_a_restart() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let reference = analyze_reference(dir.path(), SLOW_SPEC);
    let mut server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.post_json("/v1/simulations", &alice, &json!({"name": "tcdm-32"}));
    let sim_id = sim.json()["id"].as_i64().unwrap();
    put_snapshots(&data, sim_id);
    let spec: Value = serde_json::from_str(SLOW_SPEC).unwrap();
    let job = submit(&client, &alice, sim_id, spec).json();
    let id = job["id"].as_i64().unwrap();
    wait_running(&client, &alice, id);
    // SIGKILL: no shutdown code runs, the row stays `running`.
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    drop(client);
    drop(server);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["attempts"], 2, "{done}");
    let result = client.get(&format!("/v1/jobs/{id}/result"), Some(&alice));
    assert!(
        result.body == reference,
        "the rerun's document differs from ttt analyze's"
    );
    server.terminate();
}

/// The header of the fixture's snapshot `at` over an unperturbed lattice of `side`³ particles:
/// a valid snapshot of `side`³ · 28 bytes whose reading alone needs more than that in memory.
fn lattice_snapshot(side: u64, at: usize) -> Vec<u8> {
    use ttt_core::snapshot::gadget;
    let mut file = std::fs::File::open(fixture(at)).unwrap();
    let (mut snap, layout) = gadget::read_file(&mut file).unwrap();
    let n = side * side * side;
    let box_size = snap.header.box_size;
    let spacing = box_size / side as f64;
    snap.header.npart = [0, u32::try_from(n).unwrap(), 0, 0, 0, 0];
    snap.header.npart_total = [0, n, 0, 0, 0, 0];
    snap.pos = (0..n)
        .map(|i| {
            let (x, y, z) = (i / (side * side), (i / side) % side, i % side);
            [x, y, z].map(|c| (c as f64 + 0.5) * spacing)
        })
        .collect();
    snap.vel = vec![[0.0; 3]; n as usize];
    snap.ids = (1..=n).collect();
    snap.masses.clear();
    let mut out = Vec::new();
    gadget::write_file(&mut out, &snap, layout).unwrap();
    out
}

/// The child process of a running job of `server`'s (`ttt job run`), if there is one.
fn job_processes(server: &Server) -> Vec<u32> {
    let parent = server.child.id().to_string();
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // `pid (comm) state ppid …`: comm may hold spaces, so split after its ')'.
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1));
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let is_job = cmdline.split(|&b| b == 0).any(|arg| arg == b"job");
        if ppid == Some(parent.as_str()) && is_job {
            pids.push(pid);
        }
    }
    pids
}

#[test]
fn a_job_whose_process_dies_fails_alone_and_is_not_run_again() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let bob = token(&data, "bob", false);
    let reference = analyze_reference(dir.path(), SPEC);
    let limit = "128MiB";
    let mut server = Server::start_with(&data, &["--workers", "2", "--job-memory", limit]);
    let client = Client::new(&server);
    let ready = client.get("/readyz", None).ok(200);
    assert_eq!(ready["executor"]["kind"], "local-process", "{ready}");
    assert_eq!(ready["executor"]["job_memory_bytes"], 128 << 20, "{ready}");
    let metrics = client.get("/metrics", None).body;
    assert!(
        metrics.contains(&format!("ttt_job_memory_limit_bytes {}", 128 << 20)),
        "{metrics}"
    );
    let small = client.post_json("/v1/simulations", &bob, &json!({"name": "tcdm-32"}));
    let small = small.json()["id"].as_i64().unwrap();
    put_snapshots(&data, small);
    let big = client.post_json("/v1/simulations", &alice, &json!({"name": "lattice"}));
    let big = big.json()["id"].as_i64().unwrap();
    // 160³ particles: 115 MB of file, read into more than 128 MiB.
    // The IC at the fixture's z = 50, every later label at its z = 0 (stored once).
    let (ic, later) = (lattice_snapshot(160, 0), lattice_snapshot(160, 5));
    let mut lattices = vec![later.as_slice(); LABELS.len()];
    lattices[0] = ic.as_slice();
    put_labels(&data, big, &lattices);

    // One job needs more than its limit, another beside it does not.
    let spec: Value = serde_json::from_str(SPEC).unwrap();
    let greedy = submit(&client, &alice, big, spec.clone()).json()["id"]
        .as_i64()
        .unwrap();
    let fine = submit(&client, &bob, small, spec.clone()).json()["id"]
        .as_i64()
        .unwrap();
    let failed = wait_finished(&client, &alice, greedy);
    assert_eq!(failed["status"], "failed", "{failed}");
    assert_eq!(
        failed["error"],
        "the analysis needed more than its 128 MiB memory limit (the server's --job-memory)",
        "{failed}"
    );
    let done = wait_finished(&client, &bob, fine);
    assert_eq!(done["status"], "succeeded", "{done}");
    let result = client.get(&format!("/v1/jobs/{fine}/result"), Some(&bob));
    assert!(
        result.body == reference,
        "a job beside a failing one differs from ttt analyze's"
    );

    // A job process killed by a signal fails its job, not the server or the job beside it.
    let slow: Value = serde_json::from_str(SLOW_SPEC).unwrap();
    let killed = submit(&client, &bob, small, slow).json()["id"]
        .as_i64()
        .unwrap();
    let beside = submit(&client, &bob, small, spec).json()["id"]
        .as_i64()
        .unwrap();
    wait_running(&client, &bob, killed);
    let pids = job_processes(&server);
    assert!(!pids.is_empty(), "no job process of the server's found");
    // The slow job's process is the one still running once the quick one is done.
    let done = wait_finished(&client, &bob, beside);
    assert_eq!(done["status"], "succeeded", "{done}");
    let pids = job_processes(&server);
    assert_eq!(pids.len(), 1, "{pids:?}");
    let status = std::process::Command::new("kill")
        .args(["-KILL", &pids[0].to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let failed = wait_finished(&client, &bob, killed);
    assert_eq!(failed["status"], "failed", "{failed}");
    let error = failed["error"].as_str().unwrap();
    assert!(
        error.starts_with("the analysis process was killed by signal 9 (SIGKILL): "),
        "{error}"
    );
    assert_eq!(client.get("/healthz", None).status, 200);
    assert_eq!(
        std::fs::read_dir(data.join("jobs")).unwrap().count(),
        0,
        "job directories are removed"
    );

    // Neither failure is a stop of the service: a restart runs neither again.
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    drop(client);
    drop(server);
    let server = Server::start(&data);
    let client = Client::new(&server);
    // Jobs are claimed oldest first: once a later job has run, a re-queued one would have been
    // claimed, and counted, before it.
    let spec: Value = serde_json::from_str(SPEC).unwrap();
    let later = submit(&client, &bob, small, spec).json()["id"]
        .as_i64()
        .unwrap();
    assert_eq!(wait_finished(&client, &bob, later)["status"], "succeeded");
    for (id, token) in [(greedy, &alice), (killed, &bob)] {
        let job = client.get(&format!("/v1/jobs/{id}"), Some(token)).json();
        assert_eq!(job["status"], "failed", "{job}");
        assert_eq!(job["attempts"], 1, "{job}");
    }
    server.terminate();
}

#[test]
fn a_job_split_over_three_tasks_gives_the_unsplit_document() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let reference = analyze_reference(dir.path(), SPEC);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "tcdm-32");
    put_snapshots(&data, sim);
    let mut spec: Value = serde_json::from_str(SPEC).unwrap();
    spec["execution"] = json!({"split": 3});
    let id = submit(&client, &alice, sim, spec).ok(202)["id"]
        .as_i64()
        .unwrap();
    let mut stages = std::collections::BTreeSet::new();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    let done = loop {
        let job = client.get(&format!("/v1/jobs/{id}"), Some(&alice)).ok(200);
        if let Some(stage) = job["stage"].as_str() {
            stages.insert(stage.split(':').next().unwrap_or_default().to_string());
        }
        if crate::common::finished(&job) {
            break job;
        }
        assert!(std::time::Instant::now() < deadline, "{job}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert_eq!(done["status"], "succeeded", "{done}");
    let result = client.get(&format!("/v1/jobs/{id}/result"), Some(&alice));
    assert!(
        result.body == reference,
        "the split job's document differs from the unsplit one's"
    );
    // Its stages came from the tasks (the combine step's, of this small run, can begin and end
    // between two polls: the document equal to the unsplit one is what shows it ran).
    assert!(stages.iter().any(|s| s.starts_with("task ")), "{stages:?}");
    // A split that is no number of tasks is refused at submission.
    let mut bad: Value = serde_json::from_str(SPEC).unwrap();
    bad["execution"] = json!({"split": 0});
    let p = submit(&client, &alice, sim, bad).problem(422);
    assert!(p.to_string().contains("execution.split"), "{p}");
    server.terminate();
}
