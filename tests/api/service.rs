//! `ttt serve` end to end: the real binary on 127.0.0.1 with a port it picks and a temporary
//! data directory, tokens made by `ttt token`, requests over HTTP.

use std::path::Path;

use crate::common::{
    Client, Server, answer, count, data_dir, integrity, raw_request, sql, stalled, token, ttt,
};
use serde_json::{Value, json};
use tidal_torque::service::routes::ROUTES;

fn new_simulation(name: &str) -> Value {
    json!({
        "name": name,
        "cosmology": {"omega_m": 1.0, "omega_lambda": 0.0, "h": 0.5},
        "units": {"length_mpc_h": "kpc/h", "mass_msun_h": 1e10, "velocity": "gadget_sqrt_a"},
        "softening": 0.01,
        "lagrangian": {"kind": "lattice"},
        "spectrum": {"transfer": "ebw", "gamma": 0.21, "n": 1, "sigma8": 0.51}
    })
}

#[test]
fn every_route_of_the_table_is_documented_and_guarded() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);

    // The served document is the committed one, and its operations are the route table.
    let served = client.get("/openapi.json", None);
    assert_eq!(served.status, 200);
    assert_eq!(served.content_type, "application/json");
    let committed: Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi/openapi.json"),
        )
        .unwrap(),
    )
    .unwrap();
    let doc = served.json();
    assert_eq!(doc, committed);
    assert_eq!(doc["openapi"], "3.1.0");
    let mut documented = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            if method == "parameters" {
                continue;
            }
            let public = op.get("security") == Some(&json!([]));
            documented.push((method.to_uppercase(), path.clone(), !public));
        }
    }
    let mut table: Vec<_> = ROUTES
        .iter()
        .map(|r| (r.method.to_string(), r.path.to_string(), r.auth))
        .collect();
    documented.sort();
    table.sort();
    assert_eq!(
        documented, table,
        "openapi/openapi.json against src/service/routes.rs"
    );

    // Every authenticated route refuses a request without a token (or with a bad one), with
    // the challenge header; the public ones answer.
    for route in ROUTES {
        let path = route.path.replace("{id}", "1");
        let body = (route.method == "POST").then_some(("application/json", "{}"));
        for token in [None, Some("not-a-token")] {
            let reply = client.request(route.method, &path, token, body);
            if route.auth {
                reply.problem(401);
                assert_eq!(
                    reply.www_authenticate.as_deref(),
                    Some("Bearer realm=\"tidal-torque\""),
                    "{} {}",
                    route.method,
                    route.path
                );
            } else {
                assert_eq!(reply.status, 200, "{} {}", route.method, route.path);
            }
        }
    }

    // Liveness and readiness.
    assert_eq!(client.get("/healthz", None).json()["status"], "ok");
    let ready = client.get("/readyz", None);
    assert_eq!(ready.status, 200);
    assert_eq!(ready.json()["database"], "ok");

    // Unknown, malformed, revoked.
    client
        .get("/v1/simulations", Some(&format!("ttt_{}", "0".repeat(64))))
        .problem(401);
    let basic = client
        .agent
        .get(format!("{}/v1/simulations", server.url))
        .header("Authorization", format!("Basic {alice}"));
    assert_eq!(basic.call().unwrap().status().as_u16(), 401);
    assert_eq!(client.get("/v1/simulations", Some(&alice)).status, 200);
    let carol = token(&data, "carol", false);
    assert_eq!(client.get("/v1/simulations", Some(&carol)).status, 200);
    let out = ttt()
        .args(["token", "revoke", "carol", "--data"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success());
    let p = client.get("/v1/simulations", Some(&carol)).problem(401);
    assert!(p["detail"].as_str().unwrap().contains("revoked"), "{p}");

    // The token list shows names and states, never secrets or hashes.
    let out = ttt()
        .args(["token", "list", "--data"])
        .arg(&data)
        .output()
        .unwrap();
    let list: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(list[0]["name"], "alice");
    assert!(list[0]["revoked"].is_null());
    assert_eq!(list[1]["name"], "carol");
    assert!(list[1]["revoked"].is_string());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        !text.contains(&alice[4..]) && !text.contains("hash"),
        "{text}"
    );
    // A name is a token's identity: a second one of the same name is refused.
    let dup = ttt()
        .args(["token", "create", "alice", "--data"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(!dup.status.success());

    // Errors outside the handlers come out as problems too.
    client.get("/no/such/route", None).problem(404);
    client.request("PUT", "/healthz", None, None).problem(405);
    client.get("/v1/simulations/abc", Some(&alice)).problem(400);
    client
        .get("/v1/simulations?limit=0", Some(&alice))
        .problem(400);
    client
        .get("/v1/simulations?limit=x", Some(&alice))
        .problem(400);
    client
        .get("/v1/simulations?cursor=zz", Some(&alice))
        .problem(400);
}

#[test]
fn simulations_are_created_listed_owned_and_deleted() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let bob = token(&data, "bob", false);
    let root = token(&data, "root", true);
    let server = Server::start(&data);
    let client = Client::new(&server);

    let created = client.post_json("/v1/simulations", &alice, &new_simulation("run-a"));
    assert_eq!(created.status, 201, "{}", created.body);
    let sim = created.json();
    let location = created.location.clone().unwrap();
    assert_eq!(location, format!("/v1/simulations/{}", sim["id"]));
    assert_eq!(sim["name"], "run-a");
    assert_eq!(sim["owner"], "alice");
    assert_eq!(sim["units"]["length_mpc_h"], 0.001);
    assert_eq!(sim["units"]["velocity"], "gadget_sqrt_a");
    assert_eq!(sim["lagrangian"], json!({"kind": "lattice"}));
    assert_eq!(sim["spectrum"]["transfer"], "ebw");
    assert!(sim["created_at"].as_str().unwrap().ends_with('Z'));
    assert_eq!(client.get(&location, Some(&alice)).json(), sim);

    // Only a name is needed; the rest defaults (Gadget's units, the ID lattice).
    let minimal = client.post_json("/v1/simulations", &alice, &json!({"name": "run-b"}));
    assert_eq!(minimal.status, 201, "{}", minimal.body);
    let minimal = minimal.json();
    assert_eq!(minimal["units"]["mass_msun_h"], 1e10);
    assert!(minimal["cosmology"].is_null() && minimal["softening"].is_null());
    // The stored units can be sent back as they are.
    let mut echo = new_simulation("run-c");
    echo["units"] = sim["units"].clone();
    assert_eq!(
        client.post_json("/v1/simulations", &alice, &echo).status,
        201
    );

    // Refusals name the field.
    for (body, status, field) in [
        (json!({"name": "x", "bogus": 1}), 422, "bogus"),
        (
            json!({"name": "x", "cosmology": {"omega_m": 1, "omega_lambda": 0, "h": 0.5, "w": -1}}),
            422,
            "cosmology.w",
        ),
        (
            json!({"name": "x", "cosmology": {"omega_m": -1, "omega_lambda": 0, "h": 0.5}}),
            422,
            "cosmology.omega_m",
        ),
        (
            json!({"name": "x", "units": {"mass_msun_h": -1}}),
            422,
            "units.mass_msun_h",
        ),
        (
            json!({"name": "x", "units": {"length_mpc_h": "pc"}}),
            422,
            "units.length_mpc_h",
        ),
        (json!({"name": "x", "softening": 0}), 422, "softening"),
        (
            json!({"name": "x", "lagrangian": {"kind": "glass"}}),
            422,
            "lagrangian.kind",
        ),
        (
            json!({"name": "x", "lagrangian": {"kind": "snapshot", "label": "a/b"}}),
            422,
            "lagrangian.label",
        ),
        (
            json!({"name": "x", "spectrum": {"transfer": "ebw", "gamma": -1, "sigma8": 1}}),
            422,
            "spectrum.gamma",
        ),
        (json!({"name": " "}), 422, "name"),
        (json!({"cosmology": null}), 422, "name"),
        (
            json!({"name": "x", "cosmology": {"omega_m": 1, "h": 0.5}}),
            422,
            "cosmology.omega_lambda",
        ),
        (json!(["name"]), 422, "(body)"),
        (
            json!({"name": "x", "cosmology": [1, 0, 0.5]}),
            422,
            "cosmology",
        ),
        (json!({"name": 3}), 422, "name"),
    ] {
        let reply = client.post_json("/v1/simulations", &alice, &body);
        let p = reply.problem(status);
        assert_eq!(p["field"], field, "{body} → {p}");
        assert!(p["detail"].as_str().unwrap().starts_with(field), "{p}");
    }
    let conflict = client.post_json("/v1/simulations", &alice, &new_simulation("run-a"));
    conflict.problem(409);
    // Names are per owner: bob may use alice's.
    let bobs = client.post_json("/v1/simulations", &bob, &new_simulation("run-a"));
    assert_eq!(bobs.status, 201);
    let bobs = bobs.json();

    // Body errors: syntax, media type, size.
    let post = |content_type: &str, text: &str| {
        client.request(
            "POST",
            "/v1/simulations",
            Some(&alice),
            Some((content_type, text)),
        )
    };
    post("application/json", "{\"name\": ").problem(400);
    post("text/plain", "{}").problem(415);
    // Over the 1 MiB limit by its declared length: refused before any of it is read (sent
    // without the body, so the refusal cannot race the upload).
    let raw = raw_request(
        &server.url,
        &format!(
            "POST /v1/simulations HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {alice}\r\n\
             Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            (1 << 20) + 1
        ),
        None,
    );
    assert!(raw.starts_with("HTTP/1.1 413"), "{raw}");
    assert!(
        raw.to_ascii_lowercase()
            .contains("content-type: application/problem+json"),
        "{raw}"
    );

    // Listing: one's own, in pages; an admin's: everyone's.
    let mut names = Vec::new();
    let mut cursor = String::new();
    loop {
        let page = client
            .get(
                &format!("/v1/simulations?limit=2&cursor={cursor}"),
                Some(&alice),
            )
            .json();
        assert!(page["items"].as_array().unwrap().len() <= 2);
        names.extend(
            page["items"]
                .as_array()
                .unwrap()
                .iter()
                .map(|s| s["name"].as_str().unwrap().to_string()),
        );
        match page["next_cursor"].as_str() {
            Some(c) => cursor = c.to_string(),
            None => break,
        }
    }
    assert_eq!(names, ["run-a", "run-b", "run-c"]);
    let all = client.get("/v1/simulations?limit=500", Some(&root)).json();
    assert_eq!(all["items"].as_array().unwrap().len(), 4);
    assert!(all["next_cursor"].is_null());
    let theirs = client.get("/v1/simulations", Some(&bob)).json();
    assert_eq!(theirs["items"].as_array().unwrap().len(), 1);

    // Another owner sees nothing (404, as for a missing id); an admin sees it.
    client.get(&location, Some(&bob)).problem(404);
    client.delete(&location, &bob).problem(404);
    client
        .get("/v1/simulations/999999", Some(&alice))
        .problem(404);
    assert_eq!(client.get(&location, Some(&root)).json(), sim);

    // A queued job holds its simulation; a finished one does not.
    let id = sim["id"].as_i64().unwrap();
    sql(
        &data,
        "INSERT INTO jobs (owner, simulation, spec, status, created_at)
         SELECT owner, id, '{}', 'queued', 0 FROM simulations WHERE id = ?1",
        id,
    );
    let p = client.delete(&location, &alice).problem(409);
    assert!(p["detail"].as_str().unwrap().contains("job"), "{p}");
    assert_eq!(client.get(&location, Some(&alice)).status, 200);
    sql(
        &data,
        "UPDATE jobs SET status = 'succeeded' WHERE simulation = ?1",
        id,
    );
    let deleted = client.delete(&location, &alice);
    assert_eq!(deleted.status, 204, "{}", deleted.body);
    client.get(&location, Some(&alice)).problem(404);
    client.delete(&location, &alice).problem(404);
    // An admin may delete anyone's.
    let bob_location = format!("/v1/simulations/{}", bobs["id"]);
    assert_eq!(client.delete(&bob_location, &root).status, 204);
}

#[test]
fn absurd_metadata_and_specs_are_refused_quickly_naming_the_field() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let with = |key: &str, value: Value| {
        let mut body = new_simulation("absurd");
        body[key] = value;
        body
    };
    let cosmology = |om: f64, ol: f64, h: f64| json!({"omega_m": om, "omega_lambda": ol, "h": h});
    let spectrum = |gamma: f64, n: f64, sigma8: f64| json!({"transfer": "ebw", "gamma": gamma, "n": n, "sigma8": sigma8});
    // Each once got 201; n = 4.1 also took 7–37 s normalizing the spectrum in the handler.
    let cases = [
        ("cosmology", cosmology(0.3, 0.7, 1.7e16), "cosmology.h"),
        (
            "cosmology",
            cosmology(0.3, -1e16, 0.7),
            "cosmology.omega_lambda",
        ),
        ("cosmology", cosmology(3.0, 0.0, 0.7), "cosmology.omega_m"),
        ("cosmology", cosmology(0.1, 2.0, 0.7), "cosmology"),
        ("spectrum", spectrum(0.21, 1.0, 5e-324), "spectrum.sigma8"),
        ("spectrum", spectrum(0.21, 4.1, 0.51), "spectrum.n"),
        ("spectrum", spectrum(0.0, 1.0, 0.51), "spectrum.gamma"),
        ("softening", json!(1e3), "softening"),
    ];
    for (key, value, field) in &cases {
        let started = std::time::Instant::now();
        let reply = client.post_json("/v1/simulations", &alice, &with(key, value.clone()));
        let took = started.elapsed().as_secs_f64();
        let p = reply.problem(422);
        assert_eq!(p["field"], *field, "{value} → {p}");
        assert!(p["detail"].as_str().unwrap().starts_with(field), "{p}");
        assert!(took < 2.0, "{value}: {took} s");
    }
    // At the edges of the ranges: created at once, the spectrum left to the job to normalize.
    let started = std::time::Instant::now();
    let edge = with("spectrum", spectrum(2.0, 2.0, 3.0));
    let created = client.post_json("/v1/simulations", &alice, &edge);
    assert_eq!(created.status, 201, "{}", created.body);
    assert!(started.elapsed().as_secs_f64() < 2.0);
    // A cosmology the headers are known to contradict keeps that in the metadata.
    let mut lcdm = with("cosmology", cosmology(0.3, 0.7, 0.7));
    lcdm["name"] = json!("lcdm");
    lcdm["cosmology"]["headers"] = json!("ignore");
    let created = client.post_json("/v1/simulations", &alice, &lcdm);
    assert_eq!(created.status, 201, "{}", created.body);
    let sim = created.json();
    assert_eq!(sim["cosmology"]["headers"], "ignore");
    assert!(
        !new_simulation("x")["cosmology"]
            .as_object()
            .unwrap()
            .contains_key("headers")
    );

    // A job spec is held to the same ranges, named under `spec`.
    let id = sim["id"].as_i64().unwrap();
    for (key, value, field) in cases {
        let spec = match key {
            "cosmology" => json!({"cosmology": value}),
            "spectrum" => json!({"correlations": {"spectrum": value}}),
            _ => json!({"haloes": {"softening": value}}),
        };
        let field = match key {
            "spectrum" => format!("spec.correlations.{field}"),
            "softening" => "spec.haloes.softening".to_string(),
            _ => format!("spec.{field}"),
        };
        let started = std::time::Instant::now();
        let reply = client.post_json("/v1/jobs", &alice, &json!({"simulation": id, "spec": spec}));
        let p = reply.problem(422);
        assert_eq!(p["field"], field.as_str(), "{spec} → {p}");
        assert!(started.elapsed().as_secs_f64() < 2.0, "{spec}");
    }
}

#[test]
fn sigterm_stops_cleanly_and_a_restart_finds_the_data() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let created = client.post_json("/v1/simulations", &alice, &new_simulation("kept"));
    assert_eq!(created.status, 201);
    let sim = created.json();
    let location = created.location.unwrap();
    server.terminate();
    // A clean close checkpoints the write-ahead log into the database file.
    let wal = data.join("tidal-torque.sqlite-wal");
    assert!(
        !wal.exists() || std::fs::metadata(&wal).unwrap().len() == 0,
        "the WAL was left behind"
    );
    assert_eq!(integrity(&data), "ok");

    let server = Server::start(&data);
    let client = Client::new(&server);
    assert_eq!(client.get(&location, Some(&alice)).json(), sim);
    assert_eq!(client.get("/readyz", None).status, 200);
    server.terminate();
}

/// Ids are in URLs (and a figure at its URL is cached for an hour): a deleted simulation's or
/// job's id is never given to a new one, even when it was the largest.
#[test]
fn ids_of_deleted_simulations_and_jobs_are_never_given_again() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let client = Client::new(&server);
    let mut seen_simulations = Vec::new();
    let mut seen_jobs = Vec::new();
    for round in 0..3 {
        let sim = client.new_simulation(&alice, &format!("run-{round}"));
        // A finished job, as a worker leaves it, so that the simulation may be deleted.
        sql(
            &data,
            "INSERT INTO jobs (owner, simulation, spec, status, created_at)
             SELECT owner, id, '{}', 'succeeded', 0 FROM simulations WHERE id = ?1",
            sim,
        );
        let job = count(&data, "SELECT MAX(id) FROM jobs");
        assert_eq!(
            client.get(&format!("/v1/jobs/{job}"), Some(&alice)).status,
            200
        );
        assert_eq!(
            client
                .delete(&format!("/v1/simulations/{sim}"), &alice)
                .status,
            204
        );
        client
            .get(&format!("/v1/jobs/{job}"), Some(&alice))
            .problem(404);
        assert!(
            !seen_simulations.contains(&sim),
            "simulation id {sim} given again"
        );
        assert!(!seen_jobs.contains(&job), "job id {job} given again");
        seen_simulations.push(sim);
        seen_jobs.push(job);
    }
    server.terminate();
    assert_eq!(integrity(&data), "ok");
}

/// A JSON body has its own deadline, shorter than the request timeout: a client that declares
/// a body and stops sending gets 408 and a closed connection.
#[test]
fn a_json_body_that_stops_arriving_is_a_408_and_the_connection_is_closed() {
    let (_dir, data) = data_dir();
    let alice = token(&data, "alice", false);
    let server = Server::start(&data);
    let started = std::time::Instant::now();
    let connection = stalled(
        &server.url,
        &format!(
            "POST /v1/simulations HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {alice}\r\n\
             Content-Type: application/json\r\nContent-Length: 100\r\n\r\n"
        ),
        b"{\"name\": ",
    );
    let raw = answer(connection, std::time::Duration::from_secs(60));
    eprintln!(
        "a stalled JSON body was answered after {:.1} s",
        started.elapsed().as_secs_f64()
    );
    assert!(raw.starts_with("HTTP/1.1 408"), "{raw}");
    assert!(raw.contains("application/problem+json"), "{raw}");
    assert!(raw.contains("urn:tidal-torque:problem:timeout"), "{raw}");
    assert!(
        raw.to_ascii_lowercase().contains("connection: close"),
        "{raw}"
    );
    let client = Client::new(&server);
    let listed = client.get("/v1/simulations", Some(&alice)).ok(200);
    assert_eq!(listed["items"], json!([]));
    server.terminate();
}
