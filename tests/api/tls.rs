//! Encrypted connections: `ttt serve --tls-cert/--tls-key` with a CA and server certificate
//! this test makes itself, `ttt remote --ca-cert` against it, what each side says when the
//! other is wrong (no CA, another CA, another host name, plain HTTP on the TLS port and TLS
//! to a plain port), a stalled handshake, and the session cookie's `Secure` over TLS and
//! behind a trusted proxy.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair, KeyUsagePurpose};
use ureq::tls::{Certificate, RootCerts, TlsConfig};

use crate::common::{Server, answer, data_dir, host_port, raw_request, token, ttt};
use crate::remote::{fails, json, ok};

/// A CA of the test's own, and the PEM files it writes.
struct Ca {
    issuer: Issuer<'static, KeyPair>,
    pem: String,
}

impl Ca {
    fn new(name: &str) -> Self {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.distinguished_name.push(DnType::CommonName, name);
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let key = KeyPair::generate().unwrap();
        let cert = params.self_signed(&key).unwrap();
        Self {
            issuer: Issuer::new(params, key),
            pem: cert.pem(),
        }
    }

    /// Writes the CA's certificate as `dir/name`.
    fn write(&self, dir: &Path, name: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, &self.pem).unwrap();
        path
    }

    /// A server certificate for `names` signed by this CA, as `dir/stem.crt` and
    /// `dir/stem.key`.
    fn server(&self, dir: &Path, stem: &str, names: &[&str]) -> (PathBuf, PathBuf) {
        let names: Vec<String> = names.iter().map(|n| (*n).to_string()).collect();
        let params = CertificateParams::new(names).unwrap();
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        let (crt, pem_key) = (
            dir.join(format!("{stem}.crt")),
            dir.join(format!("{stem}.key")),
        );
        std::fs::write(&crt, cert.pem()).unwrap();
        std::fs::write(&pem_key, key.serialize_pem()).unwrap();
        (crt, pem_key)
    }
}

/// `ttt serve` over TLS with `crt` and `key`, plus `extra` arguments.
fn tls_server(data: &Path, crt: &Path, key: &Path, extra: &[&str]) -> Server {
    let mut args = vec![
        "--tls-cert",
        crt.to_str().unwrap(),
        "--tls-key",
        key.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let server = Server::start_with(data, &args);
    assert!(server.url.starts_with("https://"), "{}", server.url);
    server
}

/// `ttt remote --url url --token token` with nothing from the environment.
fn remote(url: &str, token: &str) -> Command {
    let mut cmd = ttt();
    cmd.args(["remote", "--url", url, "--token", token])
        .env_remove("TTT_URL")
        .env_remove("TTT_TOKEN")
        .env_remove("TTT_CA_CERT");
    cmd
}

/// An agent that trusts `ca` only, follows no redirect and gives 4xx/5xx as replies.
fn agent(ca: Option<&Ca>) -> ureq::Agent {
    let mut tls = TlsConfig::builder()
        .unversioned_rustls_crypto_provider(tidal_torque::service::tls::crypto_provider());
    if let Some(ca) = ca {
        let cert = Certificate::from_pem(ca.pem.as_bytes()).unwrap();
        tls = tls.root_certs(RootCerts::new_with_certs(&[cert]));
    }
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .max_redirects(0)
        .timeout_global(Some(Duration::from_secs(10)))
        .tls_config(tls.build())
        .build()
        .new_agent()
}

/// The `Set-Cookie` of a dashboard sign-in with `token`, sending `headers` besides.
fn sign_in_cookie(agent: &ureq::Agent, url: &str, token: &str, headers: &[(&str, &str)]) -> String {
    let mut request = agent.post(format!("{url}/session"));
    for (name, value) in headers {
        request = request.header(*name, *value);
    }
    let response = request
        .content_type("application/x-www-form-urlencoded")
        .send(format!("token={token}"))
        .unwrap();
    assert_eq!(response.status(), 303, "signing in");
    response.headers()["set-cookie"]
        .to_str()
        .unwrap()
        .to_string()
}

#[test]
fn ttt_remote_works_over_tls_with_the_sites_ca_and_says_what_is_wrong_without_it() {
    let (dir, data) = data_dir();
    let certs = dir.path().join("certs");
    std::fs::create_dir(&certs).unwrap();
    let ca = Ca::new("tidal-torque test CA");
    let ca_pem = ca.write(&certs, "ca.pem");
    let (crt, key) = ca.server(&certs, "server", &["127.0.0.1", "localhost"]);
    let alice = token(&data, "alice", false);
    let server = tls_server(&data, &crt, &key, &[]);
    let url = &server.url;

    let created = ok(remote(url, &alice).arg("--ca-cert").arg(&ca_pem).args([
        "simulations",
        "create",
        "over-tls",
    ]));
    let id = json(&created)["id"].as_i64().unwrap();
    // The CA from the environment, as a script would set it, and the host by name.
    let by_name = url.replace("127.0.0.1", "localhost");
    let mut list = remote(&by_name, &alice);
    list.env("TTT_CA_CERT", &ca_pem)
        .args(["simulations", "list"]);
    let listed = json(&ok(&mut list));
    assert_eq!(listed[0]["name"], "over-tls", "{listed}");
    let snapshot = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/gadget4-tcdm-32/format1/snapshot_005");
    let uploaded = ok(remote(url, &alice)
        .arg("--ca-cert")
        .arg(&ca_pem)
        .args(["upload", &id.to_string()])
        .arg(&snapshot));
    assert_eq!(
        json(&uploaded)["items"][0]["label"],
        "z0",
        "{}",
        json(&uploaded)
    );

    // Not signed by a CA the system trusts: say how to trust the site's.
    let msg = fails(remote(url, &alice).args(["simulations", "list"]));
    assert!(
        msg.contains("not signed by a CA") && msg.contains("--ca-cert"),
        "{msg}"
    );
    // Another CA is no better.
    let other = Ca::new("someone else's CA").write(&certs, "other.pem");
    let msg = fails(
        remote(url, &alice)
            .arg("--ca-cert")
            .arg(&other)
            .args(["simulations", "list"]),
    );
    assert!(msg.contains("--ca-cert"), "{msg}");
    // Plain HTTP to the TLS port: a plain answer saying to use https://, and the server
    // serves on.
    let plain = url.replace("https://", "http://");
    let msg = fails(remote(&plain, &alice).args(["simulations", "list"]));
    assert!(msg.contains("400") && msg.contains("https://"), "{msg}");
    let raw = raw_request(
        &plain,
        "GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
        None,
    );
    assert!(raw.starts_with("HTTP/1.1 400 "), "{raw}");
    let health = agent(Some(&ca))
        .get(format!("{url}/healthz"))
        .call()
        .unwrap();
    assert_eq!(health.status(), 200);
    server.terminate();
}

#[test]
fn a_certificate_for_another_host_and_tls_to_a_plain_server_are_named() {
    let (dir, data) = data_dir();
    let ca = Ca::new("tidal-torque test CA");
    let ca_pem = ca.write(dir.path(), "ca.pem");
    let (crt, key) = ca.server(dir.path(), "elsewhere", &["ttt.example.org"]);
    let alice = token(&data, "alice", false);
    let server = tls_server(&data, &crt, &key, &[]);
    let msg = fails(
        remote(&server.url, &alice)
            .arg("--ca-cert")
            .arg(&ca_pem)
            .args(["simulations", "list"]),
    );
    assert!(msg.contains("not for this host name"), "{msg}");
    drop(server);

    let (_plain_dir, plain_data) = data_dir();
    let bob = token(&plain_data, "bob", false);
    let plain = Server::start(&plain_data);
    let msg = fails(
        remote(&plain.url.replace("http://", "https://"), &bob).args(["simulations", "list"]),
    );
    assert!(msg.contains("use an http:// URL"), "{msg}");
}

#[test]
fn a_wrong_certificate_or_key_stops_ttt_serve_at_start() {
    let (dir, data) = data_dir();
    let ca = Ca::new("tidal-torque test CA");
    let (crt, _) = ca.server(dir.path(), "a", &["127.0.0.1"]);
    let (_, other_key) = ca.server(dir.path(), "b", &["127.0.0.1"]);
    let serve = |crt: &Path, key: &Path| {
        ttt()
            .args(["serve", "--bind", "127.0.0.1:0", "--data"])
            .arg(&data)
            .arg("--tls-cert")
            .arg(crt)
            .arg("--tls-key")
            .arg(key)
            .output()
            .unwrap()
    };
    let out = serve(&crt, &other_key);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("is not the key of the certificate"),
        "{stderr}"
    );
    let out = serve(&dir.path().join("missing.crt"), &other_key);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("cannot read --tls-cert"), "{stderr}");
    // One without the other is refused by the parser.
    let out = ttt()
        .args(["serve", "--bind", "127.0.0.1:0", "--data"])
        .arg(&data)
        .arg("--tls-cert")
        .arg(&crt)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--tls-key"));
}

#[test]
fn stalled_handshakes_block_nobody_and_are_dropped_after_the_timeout() {
    let (dir, data) = data_dir();
    let ca = Ca::new("tidal-torque test CA");
    let (crt, key) = ca.server(dir.path(), "server", &["127.0.0.1"]);
    let server = tls_server(&data, &crt, &key, &[]);
    let addr = host_port(&server.url);
    // Some say nothing, some start a TLS record and stop.
    let stalled: Vec<std::net::TcpStream> = (0..20)
        .map(|i| {
            let mut stream = std::net::TcpStream::connect(addr).unwrap();
            if i % 2 == 1 {
                stream.write_all(&[0x16, 0x03, 0x01]).unwrap();
            }
            stream
        })
        .collect();
    let started = Instant::now();
    let health = agent(Some(&ca))
        .get(format!("{}/healthz", server.url))
        .call()
        .unwrap();
    assert_eq!(health.status(), 200);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "{:?}",
        started.elapsed()
    );
    // The server's limit is 10 s from each accept.
    for stream in stalled {
        let left = answer(stream, Duration::from_secs(20));
        assert!(left.is_empty(), "{left:?}");
    }
    // A stop does not wait for a handshake under way: no request of it is in flight.
    let _still = std::net::TcpStream::connect(addr).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let stopping = Instant::now();
    server.terminate();
    assert!(
        stopping.elapsed() < Duration::from_secs(5),
        "{:?}",
        stopping.elapsed()
    );
}

#[test]
fn the_session_cookie_is_secure_over_tls_and_behind_a_trusted_proxy_only() {
    let (dir, data) = data_dir();
    let ca = Ca::new("tidal-torque test CA");
    let (crt, key) = ca.server(dir.path(), "server", &["127.0.0.1"]);
    let alice = token(&data, "alice", false);
    let server = tls_server(&data, &crt, &key, &[]);
    // As a browser posts the sign-in form of the page it got over HTTPS.
    let origin = [("Origin", server.url.as_str())];
    let cookie = sign_in_cookie(&agent(Some(&ca)), &server.url, &alice, &origin);
    assert!(cookie.starts_with("ttt_session=ttt_"), "{cookie}");
    assert!(cookie.contains("; Secure"), "{cookie}");
    drop(server);

    // Plain HTTP, no proxy trusted: a forged X-Forwarded-Proto changes nothing.
    let plain = Server::start(&data);
    let forged = [("X-Forwarded-Proto", "https")];
    let cookie = sign_in_cookie(&agent(None), &plain.url, &alice, &forged);
    assert!(!cookie.contains("Secure"), "{cookie}");
    drop(plain);

    // Behind a trusted proxy (the test, on loopback) that says the browser used HTTPS.
    let proxied = Server::start_with(&data, &["--trusted-proxy", "127.0.0.1"]);
    let cookie = sign_in_cookie(&agent(None), &proxied.url, &alice, &forged);
    assert!(cookie.contains("; Secure"), "{cookie}");
    let cookie = sign_in_cookie(&agent(None), &proxied.url, &alice, &[]);
    assert!(!cookie.contains("Secure"), "{cookie}");
    let signed_out = agent(None)
        .post(format!("{}/session/end", proxied.url))
        .header("X-Forwarded-Proto", "https")
        .send_empty()
        .unwrap();
    let cleared = signed_out.headers()["set-cookie"].to_str().unwrap();
    assert!(
        cleared.contains("Max-Age=0") && cleared.contains("; Secure"),
        "{cleared}"
    );
}
