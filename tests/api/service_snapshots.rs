//! Snapshot uploads through `ttt serve` end to end: the real binary on 127.0.0.1 with a port it
//! picks and a temporary data directory, files sent over HTTP, the data directory and the
//! database inspected afterwards.

use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::common::{
    Client, Server, answer, count, data_dir, files_in, fixture, fixture_bytes, raw_request,
    stalled, token,
};
use serde_json::json;
use sha2::{Digest, Sha256};
use ttt_core::snapshot::gadget;
use ttt_core::snapshot::{Endian, Format, Layout};

/// Every file under `dir` except the database's, recursively, sorted.
fn stored_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if !p
                .file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("tidal-torque.sqlite")
            {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
fn single_files_are_validated_stored_listed_and_deleted_with_their_simulation() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let bob = token(&data, "bob", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "run-a");
    let base = format!("/v1/simulations/{sim}/snapshots");

    let z50 = fixture_bytes("format1/snapshot_000");
    let z0 = fixture_bytes("format1/snapshot_005");
    let (sha50, sha0) = (sha256_hex(&z50), sha256_hex(&z0));

    let up = client.put(&format!("{base}/z50"), &alice, &z50).ok(201);
    assert_eq!(up["label"], "z50");
    assert_eq!(
        (up["parts"].as_u64(), up["parts_received"].as_u64()),
        (Some(1), Some(1))
    );
    assert_eq!(up["complete"], true);
    assert_eq!(up["header"]["redshift"], 50.0);
    assert_eq!(up["header"]["npart_total"], json!([0, 32768, 0, 0, 0, 0]));
    assert_eq!(up["header"]["format"], 1);
    assert_eq!(up["part_header"], up["header"]);
    assert_eq!(up["sha256"], sha50.as_str());
    assert_eq!(
        up["files"],
        json!([{"part": 0, "sha256": sha50, "bytes": z50.len(), "path": null}])
    );
    assert_eq!(up["bytes"], z50.len());
    assert_eq!(up["registration"], json!(null));
    let object = data.join("objects").join(&sha50[..2]).join(&sha50);
    assert_eq!(std::fs::read(&object).unwrap(), z50);

    // The same bytes again: nothing new.
    let again = client.put(&format!("{base}/z50"), &alice, &z50).ok(200);
    assert_eq!(again["files"], up["files"]);
    assert_eq!(again["created_at"], up["created_at"]);
    assert_eq!(stored_files(&data), vec![object.clone()]);
    // Other bytes under that label: refused, and the staged copy is gone.
    let p = client.put(&format!("{base}/z50"), &alice, &z0).problem(409);
    assert!(p["detail"].as_str().unwrap().contains(&sha50), "{p}");
    assert_eq!(stored_files(&data), vec![object.clone()]);
    // A different split than the one recorded: refused before the body is read. (Requests the
    // server refuses up front send a short body here, since the client cannot read an answer
    // that arrives while it is still writing.)
    let head = &z50[..1024];
    client
        .put(&format!("{base}/z50?part=0&parts=2"), &alice, head)
        .problem(409);

    let up0 = client.put(&format!("{base}/z0"), &alice, &z0).ok(201);
    assert_eq!(up0["header"]["redshift"], 0.0);
    assert_eq!(up0["header"]["npart"][1], 32768);
    assert_eq!(up0["sha256"], sha0.as_str());

    // Invalid files: 422 with the reader's message, nothing on disk or in the database.
    let before = stored_files(&data);
    let truncated = &z50[..z50.len() / 2];
    let garbage = b"PK\x03\x04 this is a zip file, not a snapshot".repeat(100);
    for (bytes, expect) in [(truncated, "truncated"), (&garbage[..], "not a Gadget")] {
        let p = client
            .put(&format!("{base}/bad"), &alice, bytes)
            .problem(422);
        assert!(p["detail"].as_str().unwrap().contains(expect), "{p}");
    }
    assert_eq!(stored_files(&data), before);
    client
        .get(&format!("{base}/bad"), Some(&alice))
        .problem(404);
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshots"), 2);
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshot_parts"), 2);
    // Bad labels and part numbers.
    let p = client
        .put(&format!("{base}/a$b"), &alice, head)
        .problem(422);
    assert_eq!(p["field"], "label");
    // Only dots: `.` and `..` are path segments of their own, so `...` is refused too.
    let p = client
        .put(&format!("{base}/..."), &alice, head)
        .problem(422);
    assert_eq!(p["field"], "label");
    assert!(
        p["detail"].as_str().unwrap().contains("besides dots"),
        "{p}"
    );
    let p = client
        .put(&format!("{base}/x?part=2&parts=2"), &alice, head)
        .problem(422);
    assert_eq!(p["field"], "part");
    client
        .put(&format!("{base}/x?part=0"), &alice, head)
        .problem(400);

    // Another owner sees nothing.
    client.put(&format!("{base}/z50"), &bob, head).problem(404);
    client.get(&base, Some(&bob)).problem(404);
    client.get(&format!("{base}/z50"), Some(&bob)).problem(404);
    client
        .put("/v1/simulations/999999/snapshots/z50", &alice, head)
        .problem(404);

    // Listing and getting.
    let list = client.get(&base, Some(&alice)).ok(200);
    let items = list["items"].as_array().unwrap();
    let labels: Vec<&str> = items.iter().map(|s| s["label"].as_str().unwrap()).collect();
    assert_eq!(labels, ["z0", "z50"]);
    let got = client.get(&format!("{base}/z50"), Some(&alice)).ok(200);
    assert_eq!(got, items[1]);
    assert_eq!(got["header"], up["header"]);
    assert!(got.get("part_header").is_none());

    // A second simulation shares the z = 50 object; deleting the first keeps it.
    let sim2 = client.new_simulation(&alice, "run-b");
    client
        .put(
            &format!("/v1/simulations/{sim2}/snapshots/ic"),
            &alice,
            &z50,
        )
        .ok(201);
    let object0 = data.join("objects").join(&sha0[..2]).join(&sha0);
    assert_eq!(stored_files(&data).len(), 2);
    assert_eq!(
        client
            .delete(&format!("/v1/simulations/{sim}"), &alice)
            .status,
        204
    );
    assert!(!object0.exists());
    assert_eq!(stored_files(&data), vec![object]);
    assert_eq!(
        client
            .delete(&format!("/v1/simulations/{sim2}"), &alice)
            .status,
        204
    );
    assert!(stored_files(&data).is_empty());
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshot_parts"), 0);
}

/// Parts 0..k of `file` written with the core's Gadget writer, as bytes.
fn write_parts(dir: &Path, file: &gadget::GadgetFile, k: usize) -> Vec<Vec<u8>> {
    let layout = Layout {
        format: Format::Two,
        endian: Endian::Big,
        float_bytes: 4,
        id_bytes: 4,
    };
    gadget::split(file, k)
        .iter()
        .enumerate()
        .map(|(i, part)| {
            let p = dir.join(format!("snap.{i}"));
            let mut out = BufWriter::new(std::fs::File::create(&p).unwrap());
            gadget::write_file(&mut out, part, layout).unwrap();
            out.flush().unwrap();
            drop(out);
            std::fs::read(&p).unwrap()
        })
        .collect()
}

#[test]
fn a_multi_file_snapshot_is_complete_after_its_last_part() {
    let (dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "split");
    let url = format!("/v1/simulations/{sim}/snapshots/z0");

    let mut r = BufReader::new(std::fs::File::open(fixture("format1/snapshot_005")).unwrap());
    let (z0, _) = gadget::read_file(&mut r).unwrap();
    let parts = write_parts(dir.path(), &z0, 3);

    let p1 = client
        .put(&format!("{url}?part=1&parts=3"), &alice, &parts[1])
        .ok(201);
    assert_eq!(
        (p1["parts"].as_u64(), p1["parts_received"].as_u64()),
        (Some(3), Some(1))
    );
    assert_eq!(p1["complete"], false);
    assert!(p1["header"].is_null());
    assert_eq!(p1["part_header"]["num_files"], 3);
    assert_eq!(p1["part_header"]["npart_total"][1], 32768);
    assert!(p1["part_header"]["npart"][1].as_u64().unwrap() < 32768);

    let p0 = client
        .put(&format!("{url}?part=0&parts=3"), &alice, &parts[0])
        .ok(201);
    assert_eq!(
        (p0["parts_received"].as_u64(), &p0["complete"]),
        (Some(2), &json!(false))
    );
    // A part of this snapshot sent as a single file disagrees with its `parts`.
    client.put(&url, &alice, &parts[2][..1024]).problem(409);
    // A single file declared as one of three: its header says otherwise.
    let single = fixture_bytes("format1/snapshot_005");
    let p = client
        .put(
            &format!("/v1/simulations/{sim}/snapshots/other?part=0&parts=3"),
            &alice,
            &single,
        )
        .problem(422);
    assert!(p["detail"].as_str().unwrap().contains("num_files"), "{p}");

    let p2 = client
        .put(&format!("{url}?part=2&parts=3"), &alice, &parts[2])
        .ok(201);
    assert_eq!(p2["complete"], true);
    assert_eq!(p2["parts_received"], 3);
    assert_eq!(p2["header"]["num_files"], 3);
    assert_eq!(p2["header"]["npart"], json!([0, 32768, 0, 0, 0, 0]));
    assert_eq!(p2["header"]["format"], 2);
    assert_eq!(p2["header"]["endianness"], "big");
    assert_eq!(p2["header"]["redshift"], 0.0);
    let total: usize = parts.iter().map(Vec::len).sum();
    assert_eq!(
        (p2["bytes"].as_u64(), p2["header"]["bytes"].as_u64()),
        (Some(total as u64), Some(total as u64))
    );
    let shas: Vec<String> = parts.iter().map(|b| sha256_hex(b)).collect();
    let listed: Vec<&str> = p2["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["sha256"].as_str().unwrap())
        .collect();
    assert_eq!(listed, shas);
    assert_eq!(client.get(&url, Some(&alice)).ok(200)["complete"], true);
    assert_eq!(stored_files(&data).len(), 3);
}

#[test]
fn uploads_with_impossible_values_are_422_naming_the_particle_and_the_field() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "impossible");
    let base = format!("/v1/simulations/{sim}/snapshots");
    for bad in crate::common::bad_values::bad_files() {
        let p = client
            .put(&format!("{base}/{}", bad.name), &alice, &bad.bytes)
            .problem(422);
        assert_eq!(p["field"], "(body)", "{}: {p}", bad.name);
        assert_eq!(
            p["detail"].as_str().unwrap(),
            format!("(body): {}", bad.message),
            "{}",
            bad.name
        );
    }
    assert!(stored_files(&data).is_empty());
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshots"), 0);

    // A part of a multi-file set is checked as it arrives: only the good part is kept.
    let mut r = BufReader::new(std::fs::File::open(fixture("format1/snapshot_005")).unwrap());
    let (z0, _) = gadget::read_file(&mut r).unwrap();
    let mut parts = gadget::split(&z0, 2);
    parts[1].vel[3][1] = f64::NAN;
    let bytes: Vec<Vec<u8>> = parts
        .iter()
        .map(|part| {
            let mut out = Vec::new();
            let layout = Layout {
                format: Format::Two,
                endian: Endian::Big,
                float_bytes: 8,
                id_bytes: 8,
            };
            gadget::write_file(&mut out, part, layout).unwrap();
            out
        })
        .collect();
    let url = format!("{base}/z0");
    client
        .put(&format!("{url}?part=0&parts=2"), &alice, &bytes[0])
        .ok(201);
    let p = client
        .put(&format!("{url}?part=1&parts=2"), &alice, &bytes[1])
        .problem(422);
    assert_eq!(
        p["detail"].as_str().unwrap(),
        format!(
            "(body): VEL: particle 3 (ID {}): velocity y is NaN",
            parts[1].ids[3]
        )
    );
    assert_eq!(stored_files(&data).len(), 1);
    let got = client.get(&url, Some(&alice)).ok(200);
    assert_eq!(
        (&got["complete"], got["parts_received"].as_u64()),
        (&json!(false), Some(1))
    );
}

#[test]
fn uploads_over_the_limit_are_413_and_leave_nothing() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start_with(&data, &["--max-upload-bytes", "100000"]);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "small");
    let path = format!("/v1/simulations/{sim}/snapshots/z50");

    // By its declared length, before any of the body is read.
    let raw = raw_request(
        &server.url,
        &format!(
            "PUT {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {alice}\r\n\
             Content-Type: application/octet-stream\r\nContent-Length: 917792\r\n\
             Connection: close\r\n\r\n"
        ),
        None,
    );
    assert!(raw.starts_with("HTTP/1.1 413"), "{raw}");
    assert!(raw.contains("application/problem+json"), "{raw}");
    // Streamed without a length: counted as it arrives.
    let z50 = fixture_bytes("format1/snapshot_000");
    let mut chunked = Vec::new();
    for chunk in z50[..120_000].chunks(10_000) {
        chunked.extend_from_slice(format!("{:x}\r\n", chunk.len()).as_bytes());
        chunked.extend_from_slice(chunk);
        chunked.extend_from_slice(b"\r\n");
    }
    chunked.extend_from_slice(b"0\r\n\r\n");
    let raw = raw_request(
        &server.url,
        &format!(
            "PUT {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {alice}\r\n\
             Content-Type: application/octet-stream\r\nTransfer-Encoding: chunked\r\n\
             Connection: close\r\n\r\n"
        ),
        Some(&chunked),
    );
    assert!(raw.starts_with("HTTP/1.1 413"), "{raw}");
    assert!(raw.contains("100000"), "{raw}");
    assert!(stored_files(&data).is_empty());
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshots"), 0);
    // The route still takes what fits (nothing here does: the limit is below any fixture).
    client
        .get(&format!("/v1/simulations/{sim}/snapshots"), Some(&alice))
        .ok(200);
}

/// Not a check: prints how fast a large valid snapshot goes through `PUT` (staging, hashing,
/// the fsync, the Gadget scan, the commit). `TTT_THROUGHPUT_SIDE` sets the particles per side
/// (default 256, a 470 MB file).
#[test]
#[ignore = "writes a large file; run with --ignored --nocapture to print the throughput"]
fn upload_throughput() {
    let side: u64 = std::env::var("TTT_THROUGHPUT_SIDE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(256);
    let n = side.pow(3);
    let (dir, data) = data_dir();
    let mut r = BufReader::new(std::fs::File::open(fixture("format1/snapshot_005")).unwrap());
    let (mut file, _) = gadget::read_file(&mut r).unwrap();
    let cell = file.header.box_size / side as f64;
    file.header.npart = [0, n as u32, 0, 0, 0, 0];
    file.header.npart_total = [0, n, 0, 0, 0, 0];
    file.pos = (0..n)
        .map(|i| {
            let (x, y, z) = (i / (side * side), i / side % side, i % side);
            [x as f64 * cell, y as f64 * cell, z as f64 * cell]
        })
        .collect();
    file.vel = vec![[0.0; 3]; n as usize];
    file.ids = (1..=n).collect();
    file.masses.clear();
    let path = dir.path().join("big_snapshot");
    let layout = Layout {
        format: Format::One,
        endian: Endian::Little,
        float_bytes: 4,
        id_bytes: 4,
    };
    let mut out = BufWriter::new(std::fs::File::create(&path).unwrap());
    gadget::write_file(&mut out, &file, layout).unwrap();
    out.flush().unwrap();
    drop(out);
    drop(file);
    let bytes = std::fs::metadata(&path).unwrap().len();

    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let sim = client.new_simulation(&alice, "big");
    let url = format!("{}/v1/simulations/{sim}/snapshots/big", server.url);
    for round in 0..2 {
        let body = std::fs::File::open(&path).unwrap();
        let start = std::time::Instant::now();
        let reply = Client::reply(
            client
                .agent
                .put(&url)
                .header("Authorization", format!("Bearer {alice}"))
                .header("Content-Type", "application/octet-stream")
                .header("Content-Length", bytes.to_string())
                .send(ureq::SendBody::from_owned_reader(body)),
        );
        let secs = start.elapsed().as_secs_f64();
        let v = reply.ok(if round == 0 { 201 } else { 200 });
        assert_eq!(v["header"]["npart_total"][1], n);
        println!(
            "round {round}: {bytes} bytes in {secs:.2} s = {:.0} MB/s",
            bytes as f64 / secs / 1e6
        );
    }
}

#[test]
fn a_restart_removes_stored_files_no_snapshot_refers_to() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "kept");
    let bytes = fixture_bytes("format1/snapshot_005");
    let kept = sha256_hex(&bytes);
    client
        .put(
            &format!("/v1/simulations/{sim}/snapshots/z0"),
            &alice,
            &bytes,
        )
        .ok(201);
    server.terminate();

    // What a crash between an upload's commit and its record would leave.
    let orphan = sha256_hex(b"an upload that was never recorded");
    let orphan_path = data.join("objects").join(&orphan[..2]).join(&orphan);
    std::fs::create_dir_all(orphan_path.parent().unwrap()).unwrap();
    std::fs::write(&orphan_path, b"an upload that was never recorded").unwrap();
    let kept_path = data.join("objects").join(&kept[..2]).join(&kept);
    assert!(kept_path.is_file());

    let server = Server::start(&data);
    let client = Client::new(&server);
    assert!(!orphan_path.exists(), "the orphan is swept at start-up");
    assert!(kept_path.is_file(), "a recorded object stays");
    let snapshot = client
        .get(&format!("/v1/simulations/{sim}/snapshots/z0"), Some(&alice))
        .ok(200);
    assert_eq!(snapshot["files"][0]["sha256"], kept.as_str());
    server.terminate();
}

/// `PUT` head of an upload of `bytes` bytes to `path` by `token`.
fn upload_head(path: &str, token: &str, bytes: usize) -> String {
    format!(
        "PUT {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {token}\r\n\
         Content-Type: application/octet-stream\r\nContent-Length: {bytes}\r\n\
         Connection: close\r\n\r\n"
    )
}

/// Waits until `incoming/` holds `n` staged files: the uploads are past their checks and
/// receiving their bodies.
fn wait_for_staged(data: &Path, n: usize) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while files_in(&data.join("incoming")).len() < n {
        assert!(Instant::now() < deadline, "the uploads never started");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn an_upload_whose_simulation_is_deleted_meanwhile_is_a_404_and_leaves_nothing() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let sim = client.new_simulation(&alice, "doomed");
    let z50 = fixture_bytes("format1/snapshot_000");
    let path = format!("/v1/simulations/{sim}/snapshots/z50");

    // Half the body, then the delete while the server waits for the rest.
    let half = z50.len() / 2;
    let mut upload = stalled(
        &server.url,
        &upload_head(&path, &alice, z50.len()),
        &z50[..half],
    );
    wait_for_staged(&data, 1);
    assert_eq!(
        client
            .delete(&format!("/v1/simulations/{sim}"), &alice)
            .status,
        204
    );
    upload.write_all(&z50[half..]).unwrap();
    let raw = answer(upload, Duration::from_secs(30));
    assert!(raw.starts_with("HTTP/1.1 404"), "{raw}");
    assert!(raw.contains("application/problem+json"), "{raw}");
    assert!(raw.contains(&format!("no simulation {sim}")), "{raw}");
    assert!(stored_files(&data).is_empty(), "{:?}", stored_files(&data));
    assert_eq!(count(&data, "SELECT COUNT(*) FROM snapshots"), 0);
    server.terminate();
}

#[test]
fn stalled_uploads_are_abandoned_and_a_token_has_a_limited_number_at_once() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let bob = token(&data, "bob", false);
    let server = Server::start_with(
        &data,
        &["--upload-idle-timeout", "2", "--max-uploads-per-token", "2"],
    );
    let client = Client::with_timeout(&server, Duration::from_secs(60));
    let alices = client.new_simulation(&alice, "a");
    let bobs = client.new_simulation(&bob, "b");
    let z50 = fixture_bytes("format1/snapshot_000");
    let path = |sim: i64, label: &str| format!("/v1/simulations/{sim}/snapshots/{label}");

    // Two uploads that send 1 kB of their 900 and then nothing.
    let started = Instant::now();
    let waiting: Vec<_> = ["s1", "s2"]
        .iter()
        .map(|label| {
            stalled(
                &server.url,
                &upload_head(&path(alices, label), &alice, z50.len()),
                &z50[..1000],
            )
        })
        .collect();
    wait_for_staged(&data, 2);
    // A third from the same token is refused at once, without its body being read…
    let raw = raw_request(
        &server.url,
        &upload_head(&path(alices, "s3"), &alice, z50.len()),
        None,
    );
    assert!(raw.starts_with("HTTP/1.1 429"), "{raw}");
    assert!(raw.contains("application/problem+json"), "{raw}");
    assert!(
        raw.to_ascii_lowercase().contains("retry-after: 5\r\n"),
        "{raw}"
    );
    assert!(raw.contains("--max-uploads-per-token"), "{raw}");
    // …while another token's goes through.
    client.put(&path(bobs, "z50"), &bob, &z50).ok(201);

    // Two seconds without a byte end the stalled ones: 408, closed, staged files gone.
    for upload in waiting {
        let raw = answer(upload, Duration::from_secs(30));
        assert!(raw.starts_with("HTTP/1.1 408"), "{raw}");
        assert!(raw.contains("application/problem+json"), "{raw}");
        assert!(
            raw.to_ascii_lowercase().contains("connection: close"),
            "{raw}"
        );
    }
    eprintln!(
        "stalled uploads answered 408 after {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(files_in(&data.join("incoming")).is_empty());
    assert_eq!(
        count(
            &data,
            "SELECT COUNT(*) FROM snapshots WHERE label IN ('s1', 's2', 's3')"
        ),
        0
    );
    // The token's slots are free again.
    client.put(&path(alices, "z50"), &alice, &z50).ok(201);
    let metrics = client.get("/metrics", None).body;
    assert!(
        metrics.contains("ttt_uploads_total{outcome=\"rejected\"} 3"),
        "{metrics}"
    );
    server.terminate();
}
