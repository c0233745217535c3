//! What the service reads from Slurm, read from a live single-node cluster: a submitted job's
//! id, its states from pending to completed, a failing job's exit code, a refusal in Slurm's
//! own words, and a cancel.

use std::path::Path;
use std::time::{Duration, Instant};

use tidal_torque::service::slurm::{JobRecord, Slurm, SlurmError, SlurmState};

use crate::common::slurm::Cluster;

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
