//! Slurm, live, on a single-node cluster the test starts: what the service reads from it (a
//! submitted job's id, its states from pending to completed, a failing job's exit code, a
//! refusal in Slurm's own words, a cancel), and jobs run through `ttt serve --executor slurm`.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::json;
use tidal_torque::service::slurm::{JobRecord, Slurm, SlurmError, SlurmState};
use ttt_core::analysis::resources::{self, JobSize};

use crate::common::slurm::Cluster;
use crate::common::{Client, Server, data_dir, token, wait_finished, wait_job};
use crate::service_jobs::{SPEC, analyze_reference, put_snapshots, submit};

fn script(dir: &Path, name: &str, body: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let p = dir.join(name);
    std::fs::write(&p, format!("#!/bin/sh\n{body}\n")).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    p
}

/// Polls job `id` until `done` holds of its record, for at most 60 s.
fn wait_for(slurm: &Slurm, id: u64, done: impl Fn(&JobRecord) -> bool) -> JobRecord {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(r) = slurm.job(id).unwrap()
            && done(&r)
        {
            return r;
        }
        assert!(Instant::now() < deadline, "job {id}: {:?}", slurm.job(id));
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn jobs_on_a_live_cluster_are_read_from_submission_to_their_end() {
    let cluster = Cluster::start();
    let slurm = Slurm {
        conf: Some(cluster.conf()),
        partition: Some("debug".into()),
        extra_args: vec!["--job-name=ttt-test".into()],
    };
    let dir = cluster.work_dir("jobs");

    // A job that runs the service's own binary on the node, and completes.
    let ttt = env!("CARGO_BIN_EXE_ttt");
    let version = script(
        &dir,
        "version.sh",
        &format!("'{ttt}' --version > version.txt"),
    );
    let id = slurm
        .submit(&version, &dir, &["--mem=100".into()])
        .unwrap_or_else(|e| panic!("{e}\n{}", cluster.logs()));
    let done = wait_for(&slurm, id, |r| r.state.is_final());
    assert_eq!(done.state, SlurmState::Completed, "{done:?}");
    assert_eq!((done.exit, done.failure()), (Some((0, 0)), None));
    let printed = std::fs::read_to_string(dir.join("version.txt")).unwrap();
    assert!(printed.starts_with("ttt "), "{printed}");

    // A non-zero exit is a failure naming the code.
    let fails = script(&dir, "fails.sh", "exit 3");
    let id = slurm.submit(&fails, &dir, &["--mem=100".into()]).unwrap();
    let done = wait_for(&slurm, id, |r| r.state.is_final());
    assert_eq!(done.state, SlurmState::Failed, "{done:?}");
    assert_eq!(
        done.failure().as_deref(),
        Some("the analysis process exited with code 3")
    );

    // More memory than the node has: refused at submission, in Slurm's words.
    let too_big = format!("--mem={}", cluster.memory_mb * 4);
    match slurm.submit(&version, &dir, &[too_big]) {
        Err(SlurmError::Refused(words)) => assert!(
            words.contains("Memory specification can not be satisfied"),
            "{words}"
        ),
        other => panic!("{other:?}"),
    }

    // Two jobs that each need most of the node's memory: the second waits, and says why.
    let sleeps = script(&dir, "sleeps.sh", "sleep 300");
    let most = format!("--mem={}", cluster.memory_mb * 3 / 4);
    let first = slurm
        .submit(&sleeps, &dir, std::slice::from_ref(&most))
        .unwrap();
    wait_for(&slurm, first, |r| r.state == SlurmState::Running);
    let second = slurm.submit(&sleeps, &dir, &[most]).unwrap();
    let waiting = wait_for(&slurm, second, |r| r.reason.is_some());
    assert!(waiting.state.is_waiting(), "{waiting:?}");
    assert!(
        matches!(waiting.reason.as_deref(), Some("Resources" | "Priority")),
        "{waiting:?}"
    );

    // Cancelled, both end as such; cancelling again is no error.
    for id in [second, first] {
        slurm.cancel(id).unwrap();
        let done = wait_for(&slurm, id, |r| r.state.is_final());
        assert_eq!(done.state, SlurmState::Cancelled, "{done:?}");
        assert!(done.failure().unwrap().contains("cancelled"));
        slurm.cancel(id).unwrap();
    }

    // An id Slurm never had.
    assert_eq!(slurm.job(999_999).unwrap(), None);
}

/// `ttt serve --executor slurm` with `extra` arguments, on the test's cluster.
fn serve_with_slurm(cluster: &Cluster, data: &Path, extra: &[&str]) -> Server {
    let conf = cluster.conf();
    let args: Vec<&str> = ["--executor", "slurm"]
        .into_iter()
        .chain(extra.iter().copied())
        .collect();
    Server::start_with_env(data, &args, &[("SLURM_CONF", conf.as_path())])
}

/// Jobs in Slurm's queue (any state), as `squeue` lists them.
fn queued(cluster: &Cluster) -> String {
    let out = Command::new("squeue")
        .args(["-h", "-o", "%i %T"])
        .env("SLURM_CONF", cluster.conf())
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

#[test]
fn a_job_run_through_slurm_gives_the_local_executors_bytes_and_cancels() {
    let cluster = Cluster::start();
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let reference = analyze_reference(dir.path(), SPEC);
    let server = serve_with_slurm(
        &cluster,
        &data,
        &[
            "--slurm-partition",
            "debug",
            "--slurm-arg=--job-name=ignored-for-ours",
            "--job-memory",
            "2GiB",
            "--job-threads",
            "1",
        ],
    );
    let client = Client::new(&server);
    let ready = client.get("/readyz", None).ok(200);
    assert_eq!(ready["executor"]["kind"], "slurm", "{ready}");
    let sim = client.post_json("/v1/simulations", &alice, &json!({"name": "tcdm-32"}));
    let sim_id = sim.ok(201)["id"].as_i64().unwrap();
    put_snapshots(&data, sim_id);
    let spec: serde_json::Value = serde_json::from_str(SPEC).unwrap();

    let id = submit(&client, &alice, sim_id, spec.clone()).ok(202)["id"]
        .as_i64()
        .unwrap();
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "succeeded", "{done}\n{}", cluster.logs());
    let result = client.get(&format!("/v1/jobs/{id}/result"), Some(&alice));
    assert_eq!(result.status, 200);
    assert!(
        result.body == reference,
        "the Slurm job's document differs from ttt analyze's"
    );

    // While the node is taken, a job waits in Slurm and says why; cancelled, its Slurm job
    // goes too.
    let slurm = Slurm {
        conf: Some(cluster.conf()),
        ..Slurm::default()
    };
    let work = cluster.work_dir("blocker");
    let sleeps = script(&work, "sleeps.sh", "sleep 300");
    let most = format!("--mem={}", cluster.memory_mb - 1024);
    let blocker = slurm
        .submit(&sleeps, &work, std::slice::from_ref(&most))
        .unwrap();
    wait_for(&slurm, blocker, |r| r.state == SlurmState::Running);
    let id = submit(&client, &alice, sim_id, spec).ok(202)["id"]
        .as_i64()
        .unwrap();
    let waiting = wait_job(&client, &alice, id, "Slurm's reason", |j| {
        j["stage"]
            .as_str()
            .is_some_and(|s| s.starts_with("waiting in Slurm") && s.contains(": "))
    });
    assert_eq!(waiting["status"], "running", "{waiting}");
    assert_eq!(queued(&cluster).lines().count(), 2, "{}", queued(&cluster));
    client
        .request("POST", &format!("/v1/jobs/{id}/cancel"), Some(&alice), None)
        .ok(200);
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "cancelled", "{done}");
    let deadline = Instant::now() + Duration::from_secs(30);
    while queued(&cluster) != format!("{blocker} RUNNING") {
        assert!(Instant::now() < deadline, "in Slurm: {}", queued(&cluster));
        std::thread::sleep(Duration::from_millis(200));
    }
    slurm.cancel(blocker).unwrap();
    server.terminate();
}

/// The Slurm jobs named `name`, in any state Slurm still shows.
fn named(cluster: &Cluster, name: &str) -> Vec<String> {
    let out = Command::new("squeue")
        .args(["-h", "-t", "all", "-o", "%i", "-n", name])
        .env("SLURM_CONF", cluster.conf())
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .map(str::to_string)
        .collect()
}

#[test]
fn a_restarted_server_re_attaches_to_its_slurm_jobs_instead_of_running_them_again() {
    let cluster = Cluster::start();
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let reference = analyze_reference(dir.path(), SPEC);
    let conf = cluster.conf();
    let jobs_dir = cluster.work_dir("service-jobs");
    let jobs_arg = jobs_dir.display().to_string();
    let args = [
        "--executor",
        "slurm",
        "--job-memory",
        "2GiB",
        "--job-threads",
        "1",
        "--job-dir",
        &jobs_arg,
    ];
    let env = [("SLURM_CONF", conf.as_path())];
    let server = Server::start_with_env(&data, &args, &env);
    let client = Client::new(&server);
    let sim_id = client.new_simulation(&alice, "tcdm-32");
    put_snapshots(&data, sim_id);
    let spec: serde_json::Value = serde_json::from_str(SPEC).unwrap();

    // The node is taken, so the job waits in Slurm while the server dies.
    let slurm = Slurm {
        conf: Some(cluster.conf()),
        ..Slurm::default()
    };
    let work = cluster.work_dir("blocker");
    let sleeps = script(&work, "sleeps.sh", "sleep 300");
    let most = format!("--mem={}", cluster.memory_mb - 1024);
    let blocker = slurm.submit(&sleeps, &work, &[most]).unwrap();
    wait_for(&slurm, blocker, |r| r.state == SlurmState::Running);
    let id = submit(&client, &alice, sim_id, spec.clone()).ok(202)["id"]
        .as_i64()
        .unwrap();
    let waiting = wait_job(&client, &alice, id, "waiting in Slurm", |j| {
        j["stage"]
            .as_str()
            .is_some_and(|s| s.starts_with("waiting in Slurm"))
    });
    let slurm_id = waiting["slurm_job_id"].as_str().unwrap().to_string();
    assert!(
        waiting["stage"].as_str().unwrap().contains(&slurm_id),
        "{waiting}"
    );
    let name = format!("ttt-job-{id}");
    assert_eq!(named(&cluster, &name), std::slice::from_ref(&slurm_id));

    // SIGKILL: nothing of the server's shutdown runs; the Slurm job waits on regardless.
    let mut server = server;
    server.child.kill().unwrap();
    server.child.wait().unwrap();
    let server = Server::start_with_env(&data, &args, &env);
    let client = Client::new(&server);
    let again = wait_job(&client, &alice, id, "re-attached", |j| {
        j["status"] == "running"
            && j["stage"]
                .as_str()
                .is_some_and(|s| s.starts_with("waiting in Slurm"))
    });
    assert_eq!(again["slurm_job_id"], slurm_id.as_str(), "{again}");
    assert_eq!(
        again["attempts"], 1,
        "a re-attach is not another attempt: {again}"
    );
    assert!(jobs_dir.join(id.to_string()).join("input.json").is_file());

    // A clean stop leaves it running in Slurm too, and its directory in place.
    server.terminate();
    assert_eq!(named(&cluster, &name), std::slice::from_ref(&slurm_id));
    assert!(jobs_dir.join(id.to_string()).join("run.sh").is_file());
    let server = Server::start_with_env(&data, &args, &env);
    let client = Client::new(&server);

    // The node freed, the one Slurm job runs, and its result is ttt analyze's.
    slurm.cancel(blocker).unwrap();
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "succeeded", "{done}\n{}", cluster.logs());
    assert_eq!(done["slurm_job_id"], slurm_id.as_str(), "{done}");
    assert_eq!(named(&cluster, &name), std::slice::from_ref(&slurm_id));
    let result = client.get(&format!("/v1/jobs/{id}/result"), Some(&alice));
    assert!(
        result.body == reference,
        "the re-attached job's document differs"
    );
    assert!(!jobs_dir.join(id.to_string()).exists());

    // Cancelled just after a restart, the re-attached job is cancelled in Slurm too.
    let blocker = slurm
        .submit(
            &sleeps,
            &work,
            &[format!("--mem={}", cluster.memory_mb - 1024)],
        )
        .unwrap();
    wait_for(&slurm, blocker, |r| r.state == SlurmState::Running);
    let id = submit(&client, &alice, sim_id, spec).ok(202)["id"]
        .as_i64()
        .unwrap();
    let waiting = wait_job(&client, &alice, id, "submitted", |j| {
        j["slurm_job_id"].is_string()
    });
    let slurm_id: u64 = waiting["slurm_job_id"].as_str().unwrap().parse().unwrap();
    server.terminate();
    let server = Server::start_with_env(&data, &args, &env);
    let client = Client::new(&server);
    client
        .request("POST", &format!("/v1/jobs/{id}/cancel"), Some(&alice), None)
        .ok(200);
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "cancelled", "{done}");
    let ended = wait_for(&slurm, slurm_id, |r| r.state.is_final());
    assert_eq!(ended.state, SlurmState::Cancelled, "{ended:?}");
    slurm.cancel(blocker).unwrap();
    server.terminate();
}

/// Field `key` of `scontrol show job id`.
fn job_field(cluster: &Cluster, id: &str, key: &str) -> String {
    let out = Command::new("scontrol")
        .args(["show", "job", id])
        .env("SLURM_CONF", cluster.conf())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    text.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
        .unwrap_or_else(|| panic!("no {key} in {text}"))
        .to_string()
}

/// What Slurm gave job `id`: memory (bytes), CPUs, time limit (seconds).
fn granted(cluster: &Cluster, id: &str) -> (u64, u32, u64) {
    let memory = resources::parse_memory(&job_field(cluster, id, "MinMemoryNode")).unwrap();
    let cpus = job_field(cluster, id, "NumCPUs").parse().unwrap();
    let time = resources::parse_time(&job_field(cluster, id, "TimeLimit")).unwrap();
    (memory, cpus, time)
}

#[test]
fn a_job_asks_slurm_for_what_its_spec_states_or_else_for_its_estimate() {
    let cluster = Cluster::start();
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = serve_with_slurm(&cluster, &data, &["--job-threads", "2"]);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "tcdm-32");
    // Uploaded through the API, so that their headers are recorded: two snapshots.
    for (label, file) in [("z50", "snapshot_000"), ("z0", "snapshot_005")] {
        let bytes = crate::common::fixture_bytes(&format!("format1/{file}"));
        client
            .put(
                &format!("/v1/simulations/{sim}/snapshots/{label}"),
                &alice,
                &bytes,
            )
            .ok(201);
    }
    let run = |spec: serde_json::Value| {
        let id = submit(&client, &alice, sim, spec).ok(202)["id"]
            .as_i64()
            .unwrap();
        wait_finished(&client, &alice, id)
    };

    // Stated in the spec.
    let done = run(json!({
        "haloes": {"softening": 0.011},
        "resources": {"memory": "700M", "cpus": 1, "time": "1-02:03"}
    }));
    assert_eq!(done["status"], "succeeded", "{done}\n{}", cluster.logs());
    let id = done["slurm_job_id"].as_str().unwrap();
    assert_eq!(granted(&cluster, id), (700 << 20, 1, 93_780));

    // Unstated: the estimate from the recorded headers (32³ particles, two snapshots) and the
    // server's --job-threads.
    let done = run(json!({"haloes": {"softening": 0.011}}));
    assert_eq!(done["status"], "succeeded", "{done}\n{}", cluster.logs());
    let size = JobSize {
        particles: 32 * 32 * 32,
        snapshots: 2,
        whole_snapshots: false,
        groups: None,
        exact_tophat: false,
    };
    let memory = resources::estimate_memory(&size).div_ceil(1 << 20) << 20;
    let id = done["slurm_job_id"].as_str().unwrap();
    assert_eq!(
        granted(&cluster, id),
        (memory, 2, resources::estimate_seconds(&size, 2))
    );

    // More than the node has: refused by sbatch, or held by Slurm for ever (this cluster does
    // not enforce partition limits at submission); either way the job fails in Slurm's words.
    let done = run(json!({"haloes": {"softening": 0.011}, "resources": {"cpus": 64}}));
    assert_eq!(done["status"], "failed", "{done}");
    let error = done["error"].as_str().unwrap();
    assert!(
        error.contains("Slurm refused the job") || error.contains("Slurm will never start"),
        "{error}"
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    while !queued(&cluster).is_empty() {
        assert!(
            Instant::now() < deadline,
            "left in Slurm: {}",
            queued(&cluster)
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    // A resource that is not one is refused at submission, naming the field.
    let refused = submit(&client, &alice, sim, json!({"resources": {"time": "soon"}}));
    let problem = refused.problem(422);
    assert!(problem.to_string().contains("resources.time"), "{problem}");
    server.terminate();
}

#[test]
fn a_job_split_into_a_slurm_job_array_gives_the_unsplit_document() {
    let cluster = Cluster::start();
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let reference = analyze_reference(dir.path(), SPEC);
    let server = serve_with_slurm(
        &cluster,
        &data,
        &["--job-memory", "1GiB", "--job-threads", "1"],
    );
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "tcdm-32");
    put_snapshots(&data, sim);
    let mut spec: serde_json::Value = serde_json::from_str(SPEC).unwrap();
    spec["execution"] = json!({"split": 3});
    let id = submit(&client, &alice, sim, spec).ok(202)["id"]
        .as_i64()
        .unwrap();
    let done = wait_finished(&client, &alice, id);
    assert_eq!(done["status"], "succeeded", "{done}\n{}", cluster.logs());
    let result = client.get(&format!("/v1/jobs/{id}/result"), Some(&alice));
    assert!(
        result.body == reference,
        "the job array's document differs from the unsplit one's"
    );
    // The array of three tasks, then the combine step that depended on it.
    let ids = done["slurm_job_id"].as_str().unwrap();
    let (array, combine) = ids.split_once(',').expect("an array and a combine job");
    assert_eq!(named(&cluster, &format!("ttt-job-{id}")), [combine]);
    let tasks = named(&cluster, &format!("ttt-job-{id}-tasks"));
    assert_eq!(tasks.len(), 3, "{tasks:?}");
    assert!(
        tasks.iter().all(|t| t.starts_with(&format!("{array}_"))),
        "{tasks:?}"
    );
    server.terminate();
}
