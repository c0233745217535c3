//! The service under load and while jobs are stopped: the real binary on 127.0.0.1, a 64³
//! universe made with `ttt synth` and uploaded over HTTP (large enough that a job runs for
//! seconds), fifty clients reading while a job runs, a cancel of a running job, and a SIGTERM
//! during a job that a restart then finishes. And slow clients: hundreds of stalled sign-ins
//! and uploads while health checks and reads still answer at once.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use crate::common::{
    Client, Server, answer, count, data_dir, files_in, finished, stalled, token, ttt, wait_job,
};
use serde_json::{Value, json};

/// Redshift labels of the synthetic run's outputs, in file order.
const LABELS: [&str; 3] = ["z50", "z1", "z0"];
const SPEC: &str =
    r#"{"haloes": {"min_particles": 20}, "snapshots": {"ic": "z50", "select": "z0"}}"#;
const CLIENTS: usize = 50;

/// A 64³ τCDM run with outputs at z = 50, 1, 0 (a coarse PM step: the numbers do not matter
/// here, only that the analysis takes seconds).
fn synth(dir: &Path) -> Vec<PathBuf> {
    let out = dir.join("universe");
    let status = ttt()
        .args([
            "synth",
            "--grid",
            "64",
            "--outputs",
            "50,1,0",
            "--max-dlna",
            "0.1",
        ])
        .arg("--dir")
        .arg(&out)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    (0..LABELS.len())
        .map(|i| out.join(format!("snapshot_{i:03}")))
        .collect()
}

fn job_path(id: i64) -> String {
    format!("/v1/jobs/{id}")
}

fn submit(client: &Client, token: &str, simulation: i64) -> i64 {
    let spec: Value = serde_json::from_str(SPEC).unwrap();
    let reply = client.post_json(
        "/v1/jobs",
        token,
        &json!({"simulation": simulation, "spec": spec}),
    );
    reply.ok(202)["id"].as_i64().unwrap()
}

fn status(client: &Client, token: &str, id: i64) -> Value {
    client.get(&job_path(id), Some(token)).ok(200)
}

/// Running and past reading its inputs: in the middle of the analysis.
fn mid_run(job: &Value) -> bool {
    assert!(
        ["queued", "running"].contains(&job["status"].as_str().unwrap()),
        "the job ended before it could be caught running: {job}"
    );
    job["status"] == "running" && job["stage"].as_str().is_some_and(|s| s != "reading")
}

#[test]
fn fifty_clients_read_while_a_job_runs_and_running_jobs_stop_on_cancel_and_sigterm() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let files = synth(dir.path());
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "synth-64");
    let mut uploaded = 0;
    for (label, file) in LABELS.iter().zip(&files) {
        let bytes = std::fs::read(file).unwrap();
        uploaded += bytes.len();
        let path = format!("/v1/simulations/{sim}/snapshots/{label}");
        client.put(&path, &alice, &bytes).ok(201);
    }

    // A finished job for the readers, then a second one they poll while it runs.
    let first = submit(&client, &alice, sim);
    let done = wait_job(&client, &alice, first, "run", finished);
    assert_eq!(done["status"], "succeeded", "{done}");
    let reference = client.get(&format!("{}/result", job_path(first)), Some(&alice));
    assert_eq!(reference.status, 200);
    let second = submit(&client, &alice, sim);
    wait_job(&client, &alice, second, "start", |j| {
        j["status"] != "queued"
    });

    let requests = AtomicUsize::new(0);
    let saw_running = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let readers: Vec<Client> = (0..CLIENTS)
        .map(|_| Client::with_timeout(&server, Duration::from_secs(30)))
        .collect();
    let reads = [
        format!("{}/tables/amplitude", job_path(first)),
        format!("{}/tables/angle", job_path(first)),
        format!("{}/haloes?limit=50", job_path(first)),
        "/v1/jobs?limit=10".to_string(),
    ];
    std::thread::scope(|scope| {
        for reader in &readers {
            let (requests, saw_running, stop, reads, alice) =
                (&requests, &saw_running, &stop, &reads, &alice);
            scope.spawn(move || {
                let mut last_fraction = (String::new(), 0.0);
                while !stop.load(Ordering::SeqCst) {
                    let job = status(reader, alice, second);
                    if job["status"] == "running" {
                        saw_running.fetch_add(1, Ordering::Relaxed);
                        // Progress never goes back within a stage.
                        let stage = job["stage"].as_str().unwrap_or("").to_string();
                        let fraction = job["fraction"].as_f64().unwrap_or(0.0);
                        if stage == last_fraction.0 {
                            assert!(fraction >= last_fraction.1, "{job}");
                        }
                        last_fraction = (stage, fraction);
                    }
                    for path in reads {
                        reader.get(path, Some(alice)).ok(200);
                    }
                    requests.fetch_add(1 + reads.len(), Ordering::Relaxed);
                }
            });
        }
        let job = wait_job(&client, &alice, second, "run", finished);
        stop.store(true, Ordering::SeqCst);
        assert_eq!(job["status"], "succeeded", "{job}");
    });
    let requests = requests.into_inner();
    let saw_running = saw_running.into_inner();
    eprintln!(
        "{CLIENTS} clients: {requests} requests while the job ran, {saw_running} polls saw it running"
    );
    assert!(requests >= CLIENTS * (1 + reads.len()));
    // The reads overlapped the run: some poll found the job running.
    assert!(saw_running > 0, "no client saw the job running");
    // Under load the job's document is still the same bytes.
    let again = client.get(&format!("{}/result", job_path(second)), Some(&alice));
    assert!(
        again.body == reference.body,
        "the second run's document differs"
    );

    // A cancel in the middle of a run stops it and frees the worker for the next job.
    let cancelled = submit(&client, &alice, sim);
    wait_job(&client, &alice, cancelled, "mid-run", mid_run);
    let asked = Instant::now();
    let reply = client.request(
        "POST",
        &format!("{}/cancel", job_path(cancelled)),
        Some(&alice),
        None,
    );
    let job = reply.ok(200);
    assert!(
        job["cancel_requested"] == true || job["status"] == "cancelled",
        "{job}"
    );
    let job = wait_job(&client, &alice, cancelled, "cancel", finished);
    eprintln!(
        "a running job stopped {:.2} s after its cancel",
        asked.elapsed().as_secs_f64()
    );
    assert!(
        job["status"] == "cancelled" && job["uws_phase"] == "ABORTED",
        "{job}"
    );
    client
        .get(&format!("{}/result", job_path(cancelled)), Some(&alice))
        .problem(409);

    // SIGTERM during a job: the server exits cleanly, the job waits in the queue uncounted,
    // and the restarted server finishes it with the same document.
    let interrupted = submit(&client, &alice, sim);
    wait_job(&client, &alice, interrupted, "mid-run", mid_run);
    let metrics = client.get("/metrics", None).body;
    assert!(
        metrics.contains(&format!(
            "ttt_upload_bytes_total{{outcome=\"stored\"}} {uploaded}"
        )) && metrics.contains("ttt_uploads_total{outcome=\"stored\"} 3")
            && metrics.contains("ttt_jobs{status=\"cancelled\"} 1")
            && metrics.contains("ttt_jobs{status=\"running\"} 1"),
        "{metrics}"
    );
    drop(client);
    drop(readers);
    server.terminate();
    assert_eq!(
        count(
            &data,
            "SELECT COUNT(*) FROM jobs WHERE status = 'queued' AND attempts = 0 AND started_at IS NULL"
        ),
        1,
        "the interrupted job is back in the queue, not counted as an attempt"
    );
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let job = wait_job(&client, &alice, interrupted, "rerun", finished);
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 1, "{job}");
    let rerun = client.get(&format!("{}/result", job_path(interrupted)), Some(&alice));
    assert!(rerun.body == reference.body, "the rerun's document differs");
    server.terminate();
}

/// Stalled connections of each kind.
const STALLED: usize = 300;

/// `/healthz` and an authenticated `GET /v1/simulations`, five times each on a fresh client:
/// each must answer within a second. Prints and returns the slowest of each (seconds).
fn probe(server: &Server, token: &str, scenario: &str) -> (f64, f64) {
    let client = Client::with_timeout(server, Duration::from_secs(5));
    let mut slowest = (0.0f64, 0.0f64);
    for _ in 0..5 {
        let asked = Instant::now();
        client.get("/healthz", None).ok(200);
        let health = asked.elapsed();
        let asked = Instant::now();
        client.get("/v1/simulations", Some(token)).ok(200);
        let read = asked.elapsed();
        assert!(
            health < Duration::from_secs(1) && read < Duration::from_secs(1),
            "{scenario}: /healthz took {health:?}, GET /v1/simulations {read:?}"
        );
        slowest = (
            slowest.0.max(health.as_secs_f64()),
            slowest.1.max(read.as_secs_f64()),
        );
    }
    eprintln!(
        "{scenario}: /healthz at most {:.1} ms, GET /v1/simulations at most {:.1} ms",
        slowest.0 * 1e3,
        slowest.1 * 1e3
    );
    slowest
}

#[test]
fn stalled_sign_ins_and_uploads_do_not_starve_health_checks_and_reads() {
    // Twice STALLED sockets here, as many in the server (which raises its own limit).
    let limit = tidal_torque::service::server::raise_open_files_limit().unwrap();
    assert!(
        limit.is_none_or(|n| n > 2 * STALLED as u64 + 100),
        "open-files limit {limit:?}"
    );
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    // Idle uploads are abandoned after 2 s. The per-token cap is lifted, so that all of them
    // are in progress at once and fill the upload class (the cap has a test of its own).
    let server = Server::start_with(
        &data,
        &[
            "--upload-idle-timeout",
            "2",
            "--max-uploads-per-token",
            "1000",
        ],
    );
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "stalled");
    probe(&server, &alice, "no stalled connections");

    // Sign-ins that declare a 100-byte form and send none of it.
    let sign_ins: Vec<_> = (0..STALLED)
        .map(|_| {
            stalled(
                &server.url,
                "POST /session HTTP/1.1\r\nHost: x\r\n\
                 Content-Type: application/x-www-form-urlencoded\r\nContent-Length: 100\r\n\r\n",
                b"",
            )
        })
        .collect();
    std::thread::sleep(Duration::from_millis(500));
    probe(&server, &alice, "300 stalled sign-ins");

    // Uploads that declare 900 kB and send 1 kB.
    let uploads: Vec<_> = (0..STALLED)
        .map(|i| {
            stalled(
                &server.url,
                &format!(
                    "PUT /v1/simulations/{sim}/snapshots/s{i} HTTP/1.1\r\nHost: x\r\n\
                     Authorization: Bearer {alice}\r\nContent-Type: application/octet-stream\r\n\
                     Content-Length: 900000\r\n\r\n"
                ),
                &[0u8; 1000],
            )
        })
        .collect();
    let incoming = data.join("incoming");
    let deadline = Instant::now() + Duration::from_secs(20);
    while files_in(&incoming).is_empty() {
        assert!(Instant::now() < deadline, "no upload started");
        std::thread::sleep(Duration::from_millis(10));
    }
    probe(
        &server,
        &alice,
        "300 stalled sign-ins and 300 stalled uploads",
    );
    drop(sign_ins);
    probe(&server, &alice, "300 stalled uploads");

    // Every upload is abandoned in turn (the class lets a limited number in at once), with a
    // 408, and leaves nothing in incoming/.
    let started = Instant::now();
    let mut timed_out = 0;
    for upload in uploads {
        let raw = answer(upload, Duration::from_secs(120));
        assert!(raw.starts_with("HTTP/1.1 408"), "{raw}");
        timed_out += 1;
    }
    eprintln!(
        "{timed_out} stalled uploads answered 408 within {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(files_in(&incoming).is_empty(), "{:?}", files_in(&incoming));
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshots"), 0);
    drop(client);
    server.terminate();
}
