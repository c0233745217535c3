//! `ttt remote` against the real `ttt serve` on 127.0.0.1, with the committed GADGET-4 run:
//! the whole flow (create, upload, submit, wait, tables, get, figures) and its failures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Instant;

use crate::common::{Client, Server, data_dir, token, ttt};
use serde_json::Value;

const LABELS: [&str; 6] = ["z50", "z3", "z1.2", "z0.6", "z0.2", "z0"];
const SPEC: &str = r#"{"haloes": {"softening": 0.011}}"#;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/gadget4-tcdm-32/format1")
}

/// `ttt remote --url … --token …` (the caller adds the command).
fn remote(server: &Server, token: &str) -> Command {
    let mut cmd = ttt();
    cmd.args(["remote", "--url", &server.url, "--token", token])
        .env_remove("TTT_URL")
        .env_remove("TTT_TOKEN");
    cmd
}

/// Runs `cmd`, asserts it succeeded, returns its output.
pub(crate) fn ok(cmd: &mut Command) -> Output {
    let out = cmd.output().expect("ttt runs");
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `cmd`, asserts it failed with a one-line message, returns the message.
pub(crate) fn fails(cmd: &mut Command) -> String {
    let out = cmd.output().expect("ttt runs");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{cmd:?} succeeded: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(stderr.contains("error: "), "{stderr}");
    stderr
}

pub(crate) fn json(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8(bytes.to_vec()).unwrap()
}

/// Creates a simulation named `name` and uploads the fixture directory; returns its id.
fn simulation_with_fixture(server: &Server, token: &str, name: &str) -> i64 {
    let created = ok(remote(server, token).args(["simulations", "create", name]));
    let id = json(&created)["id"].as_i64().unwrap();
    ok(remote(server, token)
        .args(["upload", &id.to_string()])
        .arg(fixture_dir()));
    id
}

fn submit(server: &Server, token: &str, simulation: i64, spec: &Path) -> Output {
    remote(server, token)
        .args(["submit", &simulation.to_string()])
        .arg(spec)
        .output()
        .unwrap()
}

#[test]
fn the_whole_flow_gives_what_ttt_analyze_gives() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    // The URL and token from the environment, as a script would set them.
    let env_remote = || {
        let mut cmd = ttt();
        cmd.arg("remote")
            .env("TTT_URL", &server.url)
            .env("TTT_TOKEN", &alice);
        cmd
    };

    let created = ok(env_remote().args([
        "simulations",
        "create",
        "gadget4-32",
        "--softening",
        "0.011",
    ]));
    let sim = json(&created);
    assert_eq!(sim["name"], "gadget4-32");
    assert_eq!(sim["softening"], 0.011);
    let sim_id = sim["id"].as_i64().unwrap().to_string();
    let listed = json(&ok(env_remote().args(["simulations", "list"])));
    assert_eq!(listed.as_array().unwrap().len(), 1, "{listed}");
    assert_eq!(listed[0]["id"], sim["id"]);

    // The directory: six snapshots labelled by redshift, and the group catalogue as fof_z0.
    let started = Instant::now();
    let first = ok(env_remote().args(["upload", &sim_id]).arg(fixture_dir()));
    eprintln!("upload: {:.2} s", started.elapsed().as_secs_f64());
    let stderr = text(&first.stderr);
    assert!(
        stderr.contains("7 file(s) uploaded, 0 already stored"),
        "{stderr}"
    );
    let stored = client.get(&format!("/v1/simulations/{sim_id}/snapshots"), Some(&alice));
    let stored = stored.ok(200);
    let mut labels: Vec<&str> = stored["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["label"].as_str().unwrap())
        .collect();
    labels.sort_unstable();
    let mut expected = LABELS.to_vec();
    expected.push("fof_z0");
    expected.sort_unstable();
    assert_eq!(labels, expected);
    assert_eq!(json(&first), stored, "stdout is the snapshot list");

    // Again: every file is already there, nothing is sent.
    let again = ok(env_remote().args(["upload", &sim_id]).arg(fixture_dir()));
    let stderr = text(&again.stderr);
    assert!(
        stderr.contains("0 file(s) uploaded, 7 already stored"),
        "{stderr}"
    );
    for label in LABELS.iter().chain(&["fof_z0"]) {
        assert!(
            stderr.contains(&format!("already stored as {label}, skipped")),
            "{stderr}"
        );
    }
    let metrics = client.get("/metrics", None).body;
    assert!(
        metrics.contains("ttt_uploads_total{outcome=\"stored\"} 7"),
        "{metrics}"
    );
    assert!(
        metrics.contains("ttt_uploads_total{outcome=\"duplicate\"} 0"),
        "{metrics}"
    );

    // Submit, wait, read the tables: exactly `ttt analyze --tables` on the same files.
    let spec = dir.path().join("spec.json");
    std::fs::write(&spec, SPEC).unwrap();
    let job = submit(&server, &alice, sim["id"].as_i64().unwrap(), &spec);
    assert!(job.status.success(), "{}", text(&job.stderr));
    let job = json(&job);
    assert_eq!(job["simulation"], sim["id"]);
    let job_id = job["id"].as_i64().unwrap().to_string();
    let started = Instant::now();
    let waited = ok(env_remote().args(["wait", &job_id, "--interval", "0.1"]));
    eprintln!("job: {:.2} s", started.elapsed().as_secs_f64());
    assert_eq!(json(&waited)["status"], "succeeded");
    // No terminal, no bar: a line per stage instead, ending with the outcome.
    let log = text(&waited.stderr);
    let last = log.lines().last().unwrap_or_default();
    assert!(
        last.starts_with(&format!("job {job_id}: succeeded")),
        "{log}"
    );

    let tables = ok(env_remote().args(["tables", &job_id]));
    let mut analyze = ttt();
    analyze
        .arg("analyze")
        .arg("--spec")
        .arg(&spec)
        .arg("--tables");
    for (i, label) in LABELS.iter().enumerate() {
        analyze.arg("--snapshot").arg(format!(
            "{label}={}",
            fixture_dir().join(format!("snapshot_{i:03}")).display()
        ));
    }
    let reference = ok(&mut analyze);
    assert!(text(&reference.stdout).contains("Table 1"));
    assert_eq!(text(&tables.stdout), text(&reference.stdout));

    // `get`: the server's answer, verbatim.
    for path in [
        "tables/amplitude",
        "correlations?variant=true_ic",
        "result",
        "tables/angle?format=csv",
    ] {
        let got = ok(env_remote().args(["get", &job_id, path]));
        let direct = client.get(&format!("/v1/jobs/{job_id}/{path}"), Some(&alice));
        assert_eq!(direct.status, 200, "{path}");
        assert_eq!(
            text(&got.stdout).trim_end(),
            direct.body.trim_end(),
            "{path}"
        );
    }
    let got = json(&ok(env_remote().args(["get", &job_id, ""])));
    assert_eq!(got["status"], "succeeded");
    // With no path at all: the job, as documented.
    let got = json(&ok(env_remote().args(["get", &job_id])));
    assert_eq!(got["status"], "succeeded");
    assert_eq!(got["id"].to_string(), job_id);

    // Figures: every one the job lists is saved as the server serves it.
    let figures = dir.path().join("figures");
    let listing = client
        .get(&format!("/v1/jobs/{job_id}/figures"), Some(&alice))
        .ok(200);
    let listing = listing.as_array().unwrap();
    assert!(listing.len() >= 12, "{listing:?}");
    ok(env_remote().args(["figures", &job_id]).arg(&figures));
    for f in listing {
        let name = f["name"].as_str().unwrap();
        let svg = std::fs::read_to_string(figures.join(format!("{name}.svg"))).unwrap();
        let direct = client.get(f["href"].as_str().unwrap(), Some(&alice));
        assert_eq!(svg, direct.body, "{name}");
    }
    assert_eq!(std::fs::read_dir(&figures).unwrap().count(), listing.len());
    server.terminate();
}

#[test]
fn refusals_are_one_line_with_the_status_and_detail() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);

    // A wrong token.
    let bogus = format!("ttt_{}", "0".repeat(64));
    let msg = fails(remote(&server, &bogus).args(["simulations", "list"]));
    assert!(msg.contains("401") && msg.contains("token"), "{msg}");

    // Nobody listening: the message names the URL.
    let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", closed.local_addr().unwrap());
    drop(closed);
    let out = ttt()
        .args([
            "remote",
            "--url",
            &url,
            "--token",
            &alice,
            "simulations",
            "list",
        ])
        .output()
        .unwrap();
    let msg = text(&out.stderr);
    assert!(!out.status.success());
    assert!(msg.contains(&url) && msg.contains("refused"), "{msg}");
    // An https:// URL is tried like any other (tests/api/tls.rs has the TLS itself).
    let msg = fails(ttt().args([
        "remote",
        "--url",
        "https://127.0.0.1:1",
        "--token",
        &alice,
        "simulations",
        "list",
    ]));
    assert!(
        msg.contains("https://127.0.0.1:1") && msg.contains("refused"),
        "{msg}"
    );

    // A misspelt field in the spec: the 422's detail names it.
    let sim = simulation_with_fixture(&server, &alice, "gadget4-32");
    let spec = dir.path().join("spec.json");
    std::fs::write(
        &spec,
        r#"{"haloes": {"linkin_length": 0.2, "softening": 0.011}}"#,
    )
    .unwrap();
    let out = submit(&server, &alice, sim, &spec);
    let msg = text(&out.stderr);
    assert!(!out.status.success());
    assert!(
        msg.contains("422") && msg.contains("spec.haloes.linkin_length"),
        "{msg}"
    );

    // A file that is neither a snapshot nor a catalogue, named on its own, is refused before anything is sent; a
    // label given for several snapshots too.
    let junk = dir.path().join("notes.txt");
    std::fs::write(&junk, "not a snapshot\n").unwrap();
    let msg = fails(
        remote(&server, &alice)
            .args(["upload", &sim.to_string()])
            .arg(&junk),
    );
    assert!(
        msg.contains("notes.txt") && msg.contains("neither a snapshot"),
        "{msg}"
    );
    let msg = fails(
        remote(&server, &alice)
            .args(["upload", &sim.to_string(), "--label", "x"])
            .arg(fixture_dir()),
    );
    assert!(msg.contains("--label"), "{msg}");

    // Other bytes under a stored label: the server's 409 detail.
    let msg = fails(
        remote(&server, &alice)
            .args(["upload", &sim.to_string(), "--label", "z0"])
            .arg(fixture_dir().join("snapshot_000")),
    );
    assert!(msg.contains("409"), "{msg}");

    // A job that fails: `wait` exits non-zero with the job's error.
    let client = Client::new(&server);
    let snapshots = client
        .get(&format!("/v1/simulations/{sim}/snapshots"), Some(&alice))
        .ok(200);
    let first_snapshot = snapshots["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["kind"] == "snapshot")
        .unwrap();
    let sha = first_snapshot["files"][0]["sha256"]
        .as_str()
        .unwrap()
        .to_string();
    std::fs::remove_file(data.join("objects").join(&sha[..2]).join(&sha)).unwrap();
    std::fs::write(&spec, SPEC).unwrap();
    let job = submit(&server, &alice, sim, &spec);
    assert!(job.status.success(), "{}", text(&job.stderr));
    let job_id = json(&job)["id"].as_i64().unwrap().to_string();
    let msg = fails(remote(&server, &alice).args(["wait", &job_id, "--interval", "0.1"]));
    assert!(
        msg.contains(&format!("job {job_id} failed")) && msg.contains(&sha),
        "{msg}"
    );
    let msg = fails(remote(&server, &alice).args(["tables", &job_id]));
    assert!(msg.contains("409"), "{msg}");
    server.terminate();
}

#[test]
fn a_multi_file_snapshot_is_sent_part_by_part_and_a_label_can_be_given() {
    use ttt_core::snapshot::gadget;
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);

    let (file, layout) = gadget::read_file(&mut std::io::BufReader::new(
        std::fs::File::open(fixture_dir().join("snapshot_005")).unwrap(),
    ))
    .unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir(&run).unwrap();
    for (k, part) in gadget::split(&file, 3).iter().enumerate() {
        let mut out = std::fs::File::create(run.join(format!("snapshot_005.{k}"))).unwrap();
        gadget::write_file(&mut out, part, layout).unwrap();
    }
    let created = ok(remote(&server, &alice).args(["simulations", "create", "split"]));
    let sim = json(&created)["id"].as_i64().unwrap().to_string();

    // Part 1 alone first, as an interrupted upload would leave it; then the directory.
    ok(remote(&server, &alice)
        .args(["upload", &sim])
        .arg(run.join("snapshot_005.1")));
    let out = ok(remote(&server, &alice).args(["upload", &sim]).arg(&run));
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("already stored as z0 part 1/3, skipped"),
        "{stderr}"
    );
    assert!(
        stderr.contains("2 file(s) uploaded, 1 already stored"),
        "{stderr}"
    );
    let snap = client
        .get(&format!("/v1/simulations/{sim}/snapshots/z0"), Some(&alice))
        .ok(200);
    assert_eq!(snap["complete"], true, "{snap}");
    assert_eq!(snap["parts"], 3);

    // A single file under a label of one's own choosing.
    ok(remote(&server, &alice)
        .args(["upload", &sim, "--label", "initial"])
        .arg(fixture_dir().join("snapshot_000")));
    let snap = client
        .get(
            &format!("/v1/simulations/{sim}/snapshots/initial"),
            Some(&alice),
        )
        .ok(200);
    assert_eq!(snap["complete"], true, "{snap}");
    server.terminate();
}

#[test]
fn a_synth_manifest_gives_the_simulation_its_softening_and_spectrum() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let run = dir.path().join("run");
    ok(ttt()
        .args(["synth", "--grid", "16", "--outputs", "50,0", "--dir"])
        .arg(&run));
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("manifest.json")).unwrap()).unwrap();
    let server = Server::start(&data);
    let created = ok(remote(&server, &alice)
        .args(["simulations", "create", "synth", "--manifest"])
        .arg(run.join("manifest.json")));
    let sim = json(&created);
    assert_eq!(sim["softening"], manifest["softening_mpc_h"]);
    let spectrum = &manifest["params"]["spectrum"];
    for key in ["transfer", "gamma", "n", "sigma8"] {
        assert_eq!(sim["spectrum"][key], spectrum[key], "{key}");
    }
    assert!(sim["cosmology"].is_null(), "{sim}");

    let out = ok(remote(&server, &alice)
        .args(["upload", &sim["id"].to_string()])
        .arg(&run));
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("manifest.json: neither a snapshot nor a halo catalogue"),
        "{stderr}"
    );
    assert!(stderr.contains("snapshot_000: z50 stored"), "{stderr}");
    assert!(stderr.contains("snapshot_001: z0 stored"), "{stderr}");
    server.terminate();
}

#[test]
fn an_upload_over_the_servers_limit_says_so() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start_with(&data, &["--max-upload-bytes", "1000"]);
    let created = ok(remote(&server, &alice).args(["simulations", "create", "small"]));
    let sim = json(&created)["id"].as_i64().unwrap().to_string();
    let msg = fails(
        remote(&server, &alice)
            .args(["upload", &sim])
            .arg(fixture_dir().join("snapshot_000")),
    );
    assert!(
        msg.contains("snapshot_000") && (msg.contains("413") || msg.contains("max-upload-bytes")),
        "{msg}"
    );
    server.terminate();
}

#[test]
fn simulations_list_follows_every_page() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let ids: Vec<i64> = (0..105)
        .map(|i| client.new_simulation(&alice, &format!("run-{i}")))
        .collect();
    let listed = json(&ok(remote(&server, &alice).args(["simulations", "list"])));
    let listed: Vec<i64> = listed
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_i64().unwrap())
        .collect();
    assert_eq!(listed, ids);
    server.terminate();
}

/// A stand-in for the figure routes (`GET /v1/jobs/{id}/figures` and the SVGs it lists), to
/// test `ttt remote figures` against their contract: answers each request from `routes` (path
/// to status and body) on a fresh connection, until the test ends.
fn figure_stub(routes: Vec<(String, u16, String)>) -> String {
    use std::io::{BufRead, BufReader, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut request = String::new();
            reader.read_line(&mut request).unwrap();
            let mut line = String::new();
            while reader.read_line(&mut line).unwrap() > 2 {
                line.clear();
            }
            let path = request.split_whitespace().nth(1).unwrap_or_default();
            let (status, body) = routes
                .iter()
                .find(|(p, _, _)| p == path)
                .map_or((404, "{\"detail\": \"no such route\"}"), |(_, s, b)| {
                    (*s, b)
                });
            let head = format!(
                "HTTP/1.1 {status} X\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                body.len()
            );
            let _ = stream.write_all(head.as_bytes());
            let _ = stream.write_all(body.as_bytes());
        }
    });
    url
}

#[test]
fn figures_are_saved_by_name_as_the_list_gives_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut list = Vec::new();
    let mut routes = Vec::new();
    for (i, f) in tidal_torque::figures::FIGURES.iter().take(3).enumerate() {
        let href = format!("/v1/jobs/7/figures/{}.svg", f.name);
        list.push(
            serde_json::json!({"name": f.name, "title": f.title, "paper": f.paper, "href": href}),
        );
        routes.push((href, 200, format!("<svg id=\"{i}\"/>")));
    }
    routes.push((
        "/v1/jobs/7/figures".into(),
        200,
        Value::Array(list.clone()).to_string(),
    ));
    let url = figure_stub(routes);
    let out_dir = dir.path().join("figs");
    let out = ok(ttt()
        .args(["remote", "--url", &url, "--token", "t", "figures", "7"])
        .arg(&out_dir));
    assert!(
        text(&out.stderr).contains("3 figure(s) written"),
        "{}",
        text(&out.stderr)
    );
    for (i, f) in list.iter().enumerate() {
        let name = f["name"].as_str().unwrap();
        let svg = std::fs::read_to_string(out_dir.join(format!("{name}.svg"))).unwrap();
        assert_eq!(svg, format!("<svg id=\"{i}\"/>"));
    }

    // A name that would leave the directory is refused, and nothing is written outside it.
    let evil = serde_json::json!([{"name": "../evil", "title": "", "paper": "", "href": "/x.svg"}]);
    let url = figure_stub(vec![("/v1/jobs/7/figures".into(), 200, evil.to_string())]);
    let msg = fails(
        ttt()
            .args(["remote", "--url", &url, "--token", "t", "figures", "7"])
            .arg(&out_dir),
    );
    assert!(msg.contains("../evil"), "{msg}");
    assert!(!dir.path().join("evil.svg").exists());
}

#[test]
fn an_hdf5_directory_uploads_labelled_by_redshift_with_its_catalogue() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let created = ok(remote(&server, &alice).args(["simulations", "create", "hdf5"]));
    let id = json(&created)["id"].as_i64().unwrap().to_string();
    let hdf5_dir = fixture_dir().with_file_name("hdf5");
    let out = ok(remote(&server, &alice).args(["upload", &id]).arg(&hdf5_dir));
    let stderr = text(&out.stderr);
    assert!(
        stderr.contains("3 file(s) uploaded, 0 already stored"),
        "{stderr}"
    );
    let stored = client
        .get(&format!("/v1/simulations/{id}/snapshots"), Some(&alice))
        .ok(200);
    let mut labels: Vec<&str> = stored["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["label"].as_str().unwrap())
        .collect();
    labels.sort_unstable();
    assert_eq!(labels, ["fof_z0", "z0", "z50"]);
    let catalogue = stored["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["label"] == "fof_z0")
        .unwrap();
    assert_eq!(catalogue["kind"], "catalogue");
    assert_eq!(catalogue["header"]["n_groups"], 80);
}
