//! The harness the end-to-end tests share: the binary, the fixture's files, a running server,
//! tokens, an HTTP client and its replies, raw requests, SQL on the service's database, and
//! files with impossible values.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

pub mod bad_values;
pub mod contract;
pub mod slurm;

pub fn ttt() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ttt"))
}

/// A file (or directory) of the GADGET-4 fixture, `rel` below `tests/fixtures/gadget4-tcdm-32`.
pub fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/gadget4-tcdm-32")
        .join(rel)
}

/// The bytes of a fixture file.
pub fn fixture_bytes(rel: &str) -> Vec<u8> {
    std::fs::read(fixture(rel)).expect("fixture")
}

/// A temporary directory and the data directory inside it (not yet created).
pub fn data_dir() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    (dir, data)
}

/// A running `ttt serve`, killed on drop (a test that fails must not leave it behind).
pub struct Server {
    pub child: Child,
    pub url: String,
    _stdout: BufReader<ChildStdout>,
}

impl Server {
    pub fn start(data: &Path) -> Self {
        Self::start_with(data, &[])
    }

    /// Starts with `extra` arguments after the usual ones (one worker unless they say).
    pub fn start_with(data: &Path, extra: &[&str]) -> Self {
        Self::start_with_env(data, extra, &[])
    }

    /// [`Server::start_with`], with these environment variables set for the server.
    pub fn start_with_env(data: &Path, extra: &[&str], env: &[(&str, &Path)]) -> Self {
        let workers: &[&str] = if extra.contains(&"--workers") {
            &[]
        } else {
            &["--workers", "1"]
        };
        let mut child = ttt()
            .args(["serve", "--bind", "127.0.0.1:0"])
            .args(workers)
            .arg("--data")
            .arg(data)
            .args(extra)
            .envs(env.iter().copied())
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("ttt serve starts");
        let mut stdout = BufReader::new(child.stdout.take().expect("stdout is piped"));
        let mut line = String::new();
        stdout
            .read_line(&mut line)
            .expect("ttt serve prints a line");
        let url = line
            .trim()
            .strip_prefix("listening on ")
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
            .to_string();
        assert!(
            url.starts_with("http://127.0.0.1:") || url.starts_with("https://127.0.0.1:"),
            "{url}"
        );
        Self {
            child,
            url,
            _stdout: stdout,
        }
    }

    /// Sends SIGTERM and waits for a clean exit.
    pub fn terminate(mut self) {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(status.success());
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = self.child.try_wait().expect("wait") {
                assert!(status.success(), "ttt serve exited with {status}");
                return;
            }
            assert!(Instant::now() < deadline, "ttt serve ignored SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// `ttt token create name` (with `--admin` if `admin`): the new token.
pub fn token(data: &Path, name: &str, admin: bool) -> String {
    let mut cmd = ttt();
    cmd.args(["token", "create", name, "--data"]).arg(data);
    if admin {
        cmd.arg("--admin");
    }
    let out = cmd.output().expect("ttt token runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let token = String::from_utf8(out.stdout).unwrap().trim().to_string();
    assert!(token.starts_with("ttt_") && token.len() == 68, "{token}");
    token
}

/// One response: status, content type, `Location` and `WWW-Authenticate`, body.
#[derive(Debug)]
pub struct Reply {
    pub status: u16,
    pub content_type: String,
    pub location: Option<String>,
    pub www_authenticate: Option<String>,
    pub body: String,
}

impl Reply {
    pub fn json(&self) -> Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("{e}: {}", self.body))
    }

    /// Asserts an RFC 9457 problem of `status` and returns it.
    pub fn problem(&self, status: u16) -> Value {
        assert_eq!(self.status, status, "{}", self.body);
        assert_eq!(self.content_type, "application/problem+json", "{self:?}");
        let p = self.json();
        assert_eq!(p["status"], status);
        assert!(
            p["type"]
                .as_str()
                .unwrap()
                .starts_with("urn:tidal-torque:problem:")
        );
        assert!(p["title"].is_string() && p["detail"].is_string(), "{p}");
        p
    }

    /// Asserts `status` and returns the JSON body.
    pub fn ok(&self, status: u16) -> Value {
        assert_eq!(self.status, status, "{}", self.body);
        self.json()
    }
}

pub struct Client {
    pub agent: ureq::Agent,
    base: String,
}

impl Client {
    /// A client of `server` whose requests time out after 10 s.
    pub fn new(server: &Server) -> Self {
        Self::with_timeout(server, Duration::from_secs(10))
    }

    pub fn with_timeout(server: &Server, timeout: Duration) -> Self {
        let config = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(timeout))
            .build();
        Self {
            agent: ureq::Agent::new_with_config(config),
            base: server.url.clone(),
        }
    }

    /// The reply to a request made with `agent` directly.
    pub fn reply(response: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Reply {
        Self::read(response.unwrap_or_else(|e| panic!("request: {e}")))
    }

    fn read(mut response: ureq::http::Response<ureq::Body>) -> Reply {
        let header = |name: &str| {
            response
                .headers()
                .get(name)
                .map(|v| v.to_str().unwrap().to_string())
        };
        let content_type = header("content-type").unwrap_or_default();
        let location = header("location");
        let www_authenticate = header("www-authenticate");
        let status = response.status().as_u16();
        let body = response.body_mut().read_to_string().unwrap_or_default();
        Reply {
            status,
            content_type,
            location,
            www_authenticate,
            body,
        }
    }

    /// `method path`, with the token (if any) as a bearer and the body (content type and
    /// text) if any.
    pub fn request(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<(&str, &str)>,
    ) -> Reply {
        self.send(
            method,
            path,
            token,
            body.map(|(content_type, text)| (content_type, text.as_bytes())),
        )
    }

    fn send(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<(&str, &[u8])>,
    ) -> Reply {
        let url = format!("{}{path}", self.base);
        let auth = token.map(|t| format!("Bearer {t}"));
        let response = match method {
            "GET" | "DELETE" => {
                let mut req = if method == "GET" {
                    self.agent.get(&url)
                } else {
                    self.agent.delete(&url)
                };
                if let Some(a) = &auth {
                    req = req.header("Authorization", a);
                }
                req.call()
            }
            "POST" | "PUT" => {
                let mut req = if method == "POST" {
                    self.agent.post(&url)
                } else {
                    self.agent.put(&url)
                };
                if let Some(a) = &auth {
                    req = req.header("Authorization", a);
                }
                match body {
                    Some((content_type, bytes)) => {
                        req.header("Content-Type", content_type).send(bytes)
                    }
                    None => req.send_empty(),
                }
            }
            other => panic!("method {other}"),
        };
        let reply = Self::read(response.unwrap_or_else(|e| panic!("{method} {path}: {e}")));
        contract::check(method, path, reply.status, &reply.content_type, &reply.body);
        reply
    }

    pub fn get(&self, path: &str, token: Option<&str>) -> Reply {
        self.request("GET", path, token, None)
    }

    pub fn delete(&self, path: &str, token: &str) -> Reply {
        self.request("DELETE", path, Some(token), None)
    }

    pub fn post_json(&self, path: &str, token: &str, body: &Value) -> Reply {
        self.request(
            "POST",
            path,
            Some(token),
            Some(("application/json", &body.to_string())),
        )
    }

    /// `PUT` of `bytes` as `application/octet-stream`.
    pub fn put(&self, path: &str, token: &str, bytes: &[u8]) -> Reply {
        self.send(
            "PUT",
            path,
            Some(token),
            Some(("application/octet-stream", bytes)),
        )
    }

    /// Creates a simulation with nothing but a name; returns its id.
    pub fn new_simulation(&self, token: &str, name: &str) -> i64 {
        let reply = self.post_json("/v1/simulations", token, &serde_json::json!({"name": name}));
        reply.ok(201)["id"].as_i64().unwrap()
    }
}

/// The `HOST:PORT` of a base URL, `http://` or `https://`.
pub fn host_port(base: &str) -> &str {
    base.strip_prefix("http://")
        .or_else(|| base.strip_prefix("https://"))
        .unwrap_or_else(|| panic!("{base} is not an http(s) URL"))
}

/// Writes `head` (and `body`, if any) on a fresh connection and reads the answer until the
/// server closes it. Write errors are ignored: the server may answer and close before reading
/// all, and the answer is what the caller checks.
pub fn raw_request(base: &str, head: &str, body: Option<&[u8]>) -> String {
    let addr = host_port(base);
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let _ = stream.write_all(head.as_bytes());
    if let Some(body) = body {
        let _ = stream.write_all(body);
    }
    let mut answer = Vec::new();
    let _ = stream.read_to_end(&mut answer);
    String::from_utf8_lossy(&answer).into_owned()
}

/// A connection that has sent `head` and `body` (the start of a body, or none of it) and
/// stays open, for a request the server is still waiting on.
pub fn stalled(base: &str, head: &str, body: &[u8]) -> std::net::TcpStream {
    let addr = host_port(base);
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(body).unwrap();
    stream
}

/// What the server answers on `stream`; panics unless the server closes the connection
/// within `timeout`.
pub fn answer(mut stream: std::net::TcpStream, timeout: Duration) -> String {
    stream.set_read_timeout(Some(timeout)).unwrap();
    let mut answer = Vec::new();
    let read = stream.read_to_end(&mut answer);
    let text = String::from_utf8_lossy(&answer).into_owned();
    match read {
        Ok(_) => text,
        // The server may reset a connection whose body it did not read, after its answer.
        Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset && !answer.is_empty() => text,
        Err(e) => {
            panic!("the server did not close the connection within {timeout:?} ({e}): {text:?}")
        }
    }
}

/// The files in `dir` (not recursive), for `incoming/` and the like.
pub fn files_in(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .map(|entries| entries.map(|e| e.unwrap().path()).collect())
        .unwrap_or_default()
}

pub fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// A pool on the service's database, as another process would open it.
pub async fn connect(data: &Path) -> sqlx::SqlitePool {
    use sqlx::sqlite::SqliteConnectOptions;
    let options = SqliteConnectOptions::new()
        .filename(data.join("tidal-torque.sqlite"))
        .foreign_keys(true)
        .busy_timeout(Duration::from_secs(5));
    sqlx::SqlitePool::connect_with(options).await.unwrap()
}

/// Runs `statement` with `id` bound on the service's database.
pub fn sql(data: &Path, statement: &'static str, id: i64) {
    runtime().block_on(async {
        let pool = connect(data).await;
        sqlx::query(statement)
            .bind(id)
            .execute(&pool)
            .await
            .unwrap();
        pool.close().await;
    });
}

/// One number from the service's database.
pub fn count(data: &Path, statement: &'static str) -> i64 {
    runtime().block_on(async {
        let pool = connect(data).await;
        let n: i64 = sqlx::query_scalar(statement)
            .fetch_one(&pool)
            .await
            .unwrap();
        pool.close().await;
        n
    })
}

/// `PRAGMA integrity_check` of the service's database, with the server stopped.
pub fn integrity(data: &Path) -> String {
    use sqlx::sqlite::SqliteConnectOptions;
    runtime().block_on(async {
        let options = SqliteConnectOptions::new()
            .filename(data.join("tidal-torque.sqlite"))
            .read_only(true);
        let pool = sqlx::SqlitePool::connect_with(options).await.unwrap();
        let verdict: String = sqlx::query_scalar("PRAGMA integrity_check")
            .fetch_one(&pool)
            .await
            .unwrap();
        pool.close().await;
        verdict
    })
}

/// How long a job may show the same status, stage and fraction before a wait gives up: a wait
/// follows the job's state, and fails on a job that stopped moving, not on one that is slow.
const STALLED_AFTER: Duration = Duration::from_secs(300);

/// Whether a job is in a final state.
pub fn finished(job: &Value) -> bool {
    ["succeeded", "failed", "cancelled"].contains(&job["status"].as_str().unwrap_or_default())
}

/// Polls job `id` until `done(job)` holds and returns that state. It fails when the job ends
/// without `done` holding (a final state is final), or when the job's status, stage and
/// fraction stay the same for [`STALLED_AFTER`].
pub fn wait_job(
    client: &Client,
    token: &str,
    id: i64,
    what: &str,
    done: impl Fn(&Value) -> bool,
) -> Value {
    let mut seen = Value::Null;
    let mut since = Instant::now();
    loop {
        let job = client.get(&format!("/v1/jobs/{id}"), Some(token)).ok(200);
        if done(&job) {
            return job;
        }
        assert!(!finished(&job), "job {id} ended before {what}: {job}");
        let state = serde_json::json!([job["status"], job["stage"], job["fraction"]]);
        if state != seen {
            (seen, since) = (state, Instant::now());
        }
        assert!(
            since.elapsed() < STALLED_AFTER,
            "job {id} stopped moving while waiting for {what}: {job}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Polls job `id` until it is in a final state, and returns that state.
pub fn wait_finished(client: &Client, token: &str, id: i64) -> Value {
    wait_job(client, token, id, "its end", finished)
}

/// Polls job `id` until it is running and has reported a stage: its process has started work.
pub fn wait_running(client: &Client, token: &str, id: i64) -> Value {
    wait_job(client, token, id, "it to run", |job| {
        job["status"] == "running" && job["stage"].is_string()
    })
}
