//! `ttt remote`: the command-line client of `ttt serve` (API v1), for driving the service from a
//! laptop or a script. Results go to stdout (JSON, or the tables' text); progress bars and
//! notes go to stderr, and every failure is one line naming the HTTP status and the problem's
//! `detail` (or the URL that could not be reached), with a non-zero exit.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{IsTerminal, Read};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Deserialize;
use serde_json::{Value, json};
use ttt_core::analysis::document::AnalysisResult;
use ttt_core::snapshot::gadget;
use ureq::http::Response;
use ureq::tls::{Certificate, PemItem, RootCerts, TlsConfig, TlsProvider};
use ureq::{Agent, Body, SendBody};

use crate::filekind::{FileKind, sniff};
use crate::snapfiles::part_of;

/// Where the service is and who is calling.
#[derive(Debug, Args)]
pub struct RemoteArgs {
    /// The service's base URL, e.g. https://ttt.example.org or http://127.0.0.1:8080. An
    /// https:// server's certificate is checked against the system's trusted CAs (or
    /// --ca-cert's).
    #[arg(long, env = "TTT_URL")]
    pub url: String,
    /// Trust the CA certificates in this PEM file, instead of the system's, for an https://
    /// server whose certificate a site's own CA signed.
    #[arg(long, value_name = "FILE", env = "TTT_CA_CERT")]
    pub ca_cert: Option<PathBuf>,
    /// An API token (`ttt token create` prints it).
    #[arg(long, env = "TTT_TOKEN", hide_env_values = true)]
    pub token: String,
    /// What to do.
    #[command(subcommand)]
    pub command: RemoteCommand,
}

/// The subcommands of `ttt remote`.
#[derive(Debug, Subcommand)]
pub enum RemoteCommand {
    /// Create or list simulations (the metadata Gadget files do not carry).
    Simulations {
        /// What to do.
        #[command(subcommand)]
        command: SimulationsCommand,
    },
    /// Upload snapshots: a run's directory, or files. Labels come from each header's redshift
    /// (`z0`, `z1.2`, …); parts already stored with the same SHA-256 are skipped, so an
    /// interrupted upload is resumed by running it again.
    Upload {
        /// The simulation's id.
        simulation: i64,
        /// Directories (every Gadget file in them), snapshot files, or the base name of a
        /// multi-file snapshot (`snapshot_005` for `snapshot_005.0`, `.1`, …).
        #[arg(required = true)]
        paths: Vec<PathBuf>,
        /// The label, instead of the redshift's (only for a single snapshot).
        #[arg(long)]
        label: Option<String>,
    },
    /// Register snapshots (or halo catalogues) where they lie, under one of the server's import
    /// roots (`ttt serve --import-root`), without uploading them. Each PATH is relative to a
    /// root: a file, one part of a multi-file set, or the set's base name. The label is the
    /// file's name without `.hdf5` and part number (`snap_005` for `snapdir_005/snap_005.3`)
    /// unless --label gives it. Prints the snapshots; the server checks and hashes the files in
    /// the background (--wait waits for that).
    Register {
        /// The simulation's id.
        simulation: i64,
        /// Paths relative to an import root of the server.
        #[arg(required = true)]
        paths: Vec<String>,
        /// The label (only for a single path).
        #[arg(long)]
        label: Option<String>,
        /// Wait until the server has checked the files; fails if it refused them.
        #[arg(long)]
        wait: bool,
    },
    /// Submit a job: `ttt analyze`'s job spec (a JSON file) on a simulation. Prints the job.
    Submit {
        /// The simulation's id.
        simulation: i64,
        /// The job spec (`ttt analyze --spec`'s file).
        spec: PathBuf,
    },
    /// Wait for a job to finish, showing its stage and progress; exits 0 once it succeeded,
    /// non-zero with its error when it failed or was cancelled.
    Wait {
        /// The job's id.
        job: i64,
        /// Seconds between polls.
        #[arg(long, default_value_t = 1.0)]
        interval: f64,
    },
    /// Print Tables 1 and 2 of a finished job as `ttt analyze --tables` does.
    Tables {
        /// The job's id.
        job: i64,
    },
    /// Print any part of a job as JSON: `result`, `tables/amplitude`,
    /// `correlations?variant=true_ic`, `haloes?limit=10`, … (none: the job itself), or as CSV
    /// with `?format=csv` (`tables/amplitude?format=csv`).
    Get {
        /// The job's id.
        job: i64,
        /// The route under /v1/jobs/{job}/ (default: the job itself).
        #[arg(default_value = "")]
        path: String,
    },
    /// Save every figure the job's document can draw as DIR/{name}.svg.
    Figures {
        /// The job's id.
        job: i64,
        /// Where to write the SVG files (created if missing).
        dir: PathBuf,
    },
}

/// `ttt remote simulations …`.
#[derive(Debug, Subcommand)]
pub enum SimulationsCommand {
    /// Create a simulation; prints it (with its id). With --manifest, the softening and the
    /// spectrum are those of a `ttt synth` run, so a job matches `ttt analyze` on its files.
    Create {
        /// Unique among your simulations.
        name: String,
        /// Comoving Plummer softening in Mpc/h (overrides the manifest's).
        #[arg(long)]
        softening: Option<f64>,
        /// The linear spectrum as JSON, e.g. '{"transfer": "ebw", "gamma": 0.21, "n": 1,
        /// "sigma8": 0.51}' (overrides the manifest's).
        #[arg(long)]
        spectrum_json: Option<String>,
        /// A `ttt synth` run's manifest.json (or its directory).
        #[arg(long)]
        manifest: Option<PathBuf>,
    },
    /// List your simulations (every page) as a JSON array.
    List,
}

/// Runs `ttt remote …`.
///
/// # Errors
/// A request that fails (the status and the problem's detail), an unreachable server, or a
/// local file that cannot be read.
pub fn run_remote(args: &RemoteArgs) -> Result<()> {
    let remote = Remote::new(&args.url, &args.token, args.ca_cert.as_deref())?;
    match &args.command {
        RemoteCommand::Simulations { command } => match command {
            SimulationsCommand::Create {
                name,
                softening,
                spectrum_json,
                manifest,
            } => {
                let body = new_simulation(
                    name,
                    *softening,
                    spectrum_json.as_deref(),
                    manifest.as_deref(),
                )?;
                super::print_json(&remote.post_json("/v1/simulations", &body)?)
            }
            SimulationsCommand::List => super::print_json(&list_simulations(&remote)?),
        },
        RemoteCommand::Upload {
            simulation,
            paths,
            label,
        } => upload(&remote, *simulation, paths, label.as_deref()),
        RemoteCommand::Register {
            simulation,
            paths,
            label,
            wait,
        } => register(&remote, *simulation, paths, label.as_deref(), *wait),
        RemoteCommand::Submit { simulation, spec } => {
            let text = std::fs::read_to_string(spec)
                .with_context(|| format!("cannot read {}", spec.display()))?;
            let spec_value: Value = serde_json::from_str(&text)
                .with_context(|| format!("{} is not JSON", spec.display()))?;
            let body = json!({"simulation": simulation, "spec": spec_value});
            super::print_json(&remote.post_json("/v1/jobs", &body)?)
        }
        RemoteCommand::Wait { job, interval } => wait(&remote, *job, *interval),
        RemoteCommand::Tables { job } => {
            let text = remote.get_text(&format!("/v1/jobs/{job}/result"), true)?;
            let result: AnalysisResult = serde_json::from_str(&text)
                .with_context(|| format!("job {job}'s result is not an analysis document"))?;
            super::print_text(&super::format_tables(&result))
        }
        RemoteCommand::Get { job, path } => {
            let path = path.trim_start_matches('/');
            let route = match path {
                "" => format!("/v1/jobs/{job}"),
                p if p.starts_with('?') => format!("/v1/jobs/{job}{p}"),
                p => format!("/v1/jobs/{job}/{p}"),
            };
            let text = remote.get_text(&route, true)?;
            // Verbatim, so `get 3 result` is byte for byte the document.
            if !route.contains("format=csv") {
                serde_json::from_str::<serde::de::IgnoredAny>(&text)
                    .with_context(|| format!("{route} did not answer JSON"))?;
            }
            super::print_text(&if text.ends_with('\n') {
                text
            } else {
                text + "\n"
            })
        }
        RemoteCommand::Figures { job, dir } => figures(&remote, *job, dir),
    }
}

/// The certificates of a `--ca-cert` file, as the roots to trust.
fn read_ca_certs(path: &Path) -> Result<RootCerts> {
    let pem =
        std::fs::read(path).with_context(|| format!("cannot read --ca-cert {}", path.display()))?;
    let mut certs = Vec::new();
    for item in ureq::tls::parse_pem(&pem) {
        match item {
            Ok(PemItem::Certificate(cert)) => certs.push(cert),
            Ok(_) => {}
            Err(e) => bail!("--ca-cert {}: not PEM ({e})", path.display()),
        }
    }
    if certs.is_empty() {
        bail!(
            "--ca-cert {} holds no PEM certificate (-----BEGIN CERTIFICATE-----)",
            path.display()
        );
    }
    // Checked here, since the agent would skip a certificate it cannot use without a word.
    let mut store = rustls::RootCertStore::empty();
    for cert in &certs {
        store
            .add(rustls::pki_types::CertificateDer::from(cert.der()))
            .map_err(|e| {
                anyhow!(
                    "--ca-cert {}: not a usable CA certificate ({e})",
                    path.display()
                )
            })?;
    }
    Ok(RootCerts::new_with_certs(
        &certs.iter().map(Certificate::to_owned).collect::<Vec<_>>(),
    ))
}

/// The rustls error behind `err`: ureq gives one as it is, or inside the I/O error of the
/// handshake.
fn rustls_error(err: &ureq::Error) -> Option<&rustls::Error> {
    match err {
        ureq::Error::Rustls(e) => Some(e),
        ureq::Error::Io(e) => e.get_ref()?.downcast_ref::<rustls::Error>(),
        _ => None,
    }
}

/// Why a TLS connection failed, in words that say what to do.
fn tls_failure(err: &rustls::Error) -> String {
    use rustls::CertificateError as C;
    match err {
        rustls::Error::InvalidCertificate(
            C::UnknownIssuer | C::BadSignature | C::UnhandledCriticalExtension | C::Other(_),
        ) => format!(
            "the server's certificate is not signed by a CA this client trusts ({err}); if the \
             site has its own CA, pass its certificate with --ca-cert FILE (or TTT_CA_CERT)"
        ),
        rustls::Error::InvalidCertificate(
            C::NotValidForName | C::NotValidForNameContext { .. },
        ) => {
            format!(
                "the server's certificate is not for this host name ({err}); use the name the \
                 certificate was made for in --url"
            )
        }
        rustls::Error::InvalidCertificate(C::Expired | C::ExpiredContext { .. }) => {
            format!("the server's certificate has expired ({err})")
        }
        rustls::Error::InvalidMessage(_) => {
            format!("no TLS answer ({err}); if the server speaks plain HTTP, use an http:// URL")
        }
        rustls::Error::General(_) => {
            format!("TLS failed: {err} (--ca-cert FILE, or TTT_CA_CERT, gives the CA to trust)")
        }
        _ => format!("TLS failed: {err}"),
    }
}

/// A connection to the service: the base URL and the bearer token.
struct Remote {
    /// For JSON requests: a hung server is an error after a while.
    agent: Agent,
    /// For uploads and downloads, which take as long as the bytes need.
    bulk: Agent,
    base: String,
    auth: String,
}

impl Remote {
    /// A client of the service at `url` with `token`; an https:// server's certificate must
    /// chain to a CA in `ca_cert` (PEM) if given, else to one the system trusts.
    fn new(url: &str, token: &str, ca_cert: Option<&Path>) -> Result<Self> {
        let base = url.trim_end_matches('/').to_string();
        if !base.starts_with("http://") && !base.starts_with("https://") {
            bail!(
                "--url {url:?} is not an http:// or https:// URL (e.g. https://ttt.example.org \
                 or http://127.0.0.1:8080)"
            );
        }
        // Read even for an http:// URL, so that a wrong TTT_CA_CERT is found at once.
        let roots = match ca_cert {
            Some(path) => read_ca_certs(path)?,
            None => RootCerts::PlatformVerifier,
        };
        let tls = TlsConfig::builder()
            .provider(TlsProvider::Rustls)
            .unversioned_rustls_crypto_provider(crate::service::tls::crypto_provider())
            .root_certs(roots)
            .build();
        let agent = |timeout: Option<Duration>| {
            Agent::new_with_config(
                Agent::config_builder()
                    .http_status_as_error(false)
                    .timeout_connect(Some(Duration::from_secs(10)))
                    .timeout_global(timeout)
                    .tls_config(tls.clone())
                    .build(),
            )
        };
        Ok(Self {
            agent: agent(Some(Duration::from_secs(120))),
            bulk: agent(None),
            base,
            auth: format!("Bearer {}", token.trim()),
        })
    }

    fn url(&self, route: &str) -> String {
        format!("{}{route}", self.base)
    }

    /// A transport failure (nothing came back) as one line that names the URL.
    fn transport(&self, route: &str, err: ureq::Error) -> anyhow::Error {
        let refused = matches!(&err, ureq::Error::ConnectionFailed)
            || matches!(&err, ureq::Error::Io(e) if e.kind() == std::io::ErrorKind::ConnectionRefused);
        if refused {
            anyhow!(
                "cannot connect to {}: connection refused (is `ttt serve` running there?)",
                self.base
            )
        } else if matches!(&err, ureq::Error::HostNotFound) {
            anyhow!("cannot connect to {}: host not found", self.base)
        } else if let Some(tls) = rustls_error(&err) {
            anyhow!("cannot connect to {}: {}", self.base, tls_failure(tls))
        } else if self.base.starts_with("http://")
            && matches!(&err, ureq::Error::Io(e) if e.kind() == std::io::ErrorKind::ConnectionReset
                || e.kind() == std::io::ErrorKind::UnexpectedEof)
        {
            anyhow!(
                "{}: {err} (if the server speaks HTTPS, use an https:// URL)",
                self.url(route)
            )
        } else {
            anyhow!("{}: {err}", self.url(route))
        }
    }

    /// The response if its status is below 400; otherwise an error with the status and the
    /// problem's detail.
    fn checked(
        &self,
        method: &str,
        route: &str,
        response: std::result::Result<Response<Body>, ureq::Error>,
    ) -> Result<Response<Body>> {
        let mut response = response.map_err(|e| self.transport(route, e))?;
        let status = response.status();
        if status.as_u16() < 400 {
            return Ok(response);
        }
        let body = response
            .body_mut()
            .with_config()
            .limit(1 << 20)
            .read_to_string()
            .unwrap_or_default();
        let reason = status.canonical_reason().unwrap_or("error");
        let detail = match serde_json::from_str::<Value>(&body) {
            Ok(p) if p["detail"].is_string() => {
                let mut d = p["detail"].as_str().unwrap_or_default().to_string();
                if let Some(field) = p["field"].as_str().filter(|f| !d.contains(f)) {
                    d = format!("{d} (field {field})");
                }
                d
            }
            _ => body.trim().chars().take(200).collect(),
        };
        let hint = if status.as_u16() == 401 {
            " — check --token / TTT_TOKEN"
        } else {
            ""
        };
        bail!(
            "{method} {route}: HTTP {} {reason}: {detail}{hint}",
            status.as_u16()
        )
    }

    fn get(&self, route: &str, bulk: bool) -> Result<Response<Body>> {
        let agent = if bulk { &self.bulk } else { &self.agent };
        let response = agent
            .get(self.url(route))
            .header("Authorization", &self.auth)
            .call();
        self.checked("GET", route, response)
    }

    fn get_json<T: serde::de::DeserializeOwned>(&self, route: &str) -> Result<T> {
        let text = self.get_text(route, false)?;
        serde_json::from_str(&text).with_context(|| format!("GET {route}: unexpected answer"))
    }

    /// The body of `GET route` as text; `progress` draws a bar of the bytes received.
    fn get_text(&self, route: &str, progress: bool) -> Result<String> {
        let response = self.get(route, progress)?;
        let length = response
            .headers()
            .get("content-length")
            .and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
        let bar = if progress {
            bytes_bar(length, &format!("GET {route}"))
        } else {
            ProgressBar::hidden()
        };
        let mut text = String::new();
        bar.wrap_read(response.into_body().into_reader())
            .read_to_string(&mut text)
            .with_context(|| format!("GET {route}: reading the answer"))?;
        bar.finish_and_clear();
        Ok(text)
    }

    fn post_json(&self, route: &str, body: &Value) -> Result<Value> {
        let response = self
            .agent
            .post(self.url(route))
            .header("Authorization", &self.auth)
            .header("Content-Type", "application/json")
            .send(body.to_string());
        let mut response = self.checked("POST", route, response)?;
        let text = response
            .body_mut()
            .read_to_string()
            .with_context(|| format!("POST {route}: reading the answer"))?;
        serde_json::from_str(&text).with_context(|| format!("POST {route}: unexpected answer"))
    }
}

/// The label a registered path gets by default: its file name without `.hdf5` and without a
/// part number, with characters a label cannot hold as `_`.
pub fn register_label(path: &str) -> String {
    let path = Path::new(path);
    let base = part_of(path).map_or_else(
        || path.to_path_buf(),
        |(names, _)| names.base().to_path_buf(),
    );
    let name = base
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = name
        .strip_suffix(".hdf5")
        .or_else(|| name.strip_suffix(".h5"))
        .unwrap_or(&name);
    stem.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .take(100)
        .collect()
}

/// Registers each path in place under its label; with `wait`, until the server has checked
/// them. Prints the snapshots as a JSON array.
fn register(
    remote: &Remote,
    simulation: i64,
    paths: &[String],
    label: Option<&str>,
    wait: bool,
) -> Result<()> {
    if label.is_some() && paths.len() > 1 {
        bail!("--label names one snapshot: register several paths without it");
    }
    let mut labels = Vec::with_capacity(paths.len());
    for path in paths {
        let label = label.map_or_else(|| register_label(path), str::to_string);
        if labels.contains(&label) {
            bail!(
                "two paths would both be labelled {label}; register them separately with --label"
            );
        }
        labels.push(label);
    }
    let mut registered = Vec::with_capacity(paths.len());
    for (path, label) in paths.iter().zip(&labels) {
        let route = format!("/v1/simulations/{simulation}/snapshots/{label}");
        registered.push(remote.post_json(&route, &json!({ "path": path }))?);
    }
    if wait {
        for (snapshot, label) in registered.iter_mut().zip(&labels) {
            let route = format!("/v1/simulations/{simulation}/snapshots/{label}");
            loop {
                let state = snapshot["registration"]["state"]
                    .as_str()
                    .unwrap_or("ready");
                match state {
                    "ready" => break,
                    "failed" => {
                        let error = snapshot["registration"]["error"]
                            .as_str()
                            .unwrap_or("no error recorded");
                        bail!("{label}: the server refused the files: {error}");
                    }
                    _ => {
                        std::thread::sleep(Duration::from_millis(500));
                        *snapshot = remote.get_json(&route)?;
                    }
                }
            }
        }
    }
    super::print_json(&Value::Array(registered))
}

/// Whether bars are drawn: only on a terminal, so logs and pipes get none.
fn draw_target() -> ProgressDrawTarget {
    if std::io::stderr().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    }
}

/// A bar of bytes (a spinner with a byte count when the length is unknown).
fn bytes_bar(length: Option<u64>, message: &str) -> ProgressBar {
    let bar = match length {
        Some(n) => ProgressBar::with_draw_target(Some(n), draw_target()).with_style(
            ProgressStyle::with_template(
                "{msg} [{bar:30}] {bytes}/{total_bytes} {binary_bytes_per_sec} eta {eta}",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        ),
        None => ProgressBar::with_draw_target(None, draw_target()).with_style(
            ProgressStyle::with_template("{spinner} {msg} {bytes}").expect("a valid template"),
        ),
    };
    bar.set_message(message.to_string());
    bar
}

/// Prints a note on stderr without tearing a bar that is being drawn.
fn note(bar: &ProgressBar, text: &str) {
    bar.suspend(|| eprintln!("{text}"));
}

/// The body of `POST /v1/simulations`: the name, and the softening and spectrum from the
/// flags or the manifest. The manifest's cosmology is not sent: the Gadget header carries it.
fn new_simulation(
    name: &str,
    softening: Option<f64>,
    spectrum_json: Option<&str>,
    manifest: Option<&Path>,
) -> Result<Value> {
    let mut body = json!({"name": name});
    if let Some(path) = manifest {
        let path = if path.is_dir() {
            path.join("manifest.json")
        } else {
            path.to_path_buf()
        };
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let manifest: Value = serde_json::from_str(&text)
            .with_context(|| format!("{} is not JSON", path.display()))?;
        let soft = manifest["softening_mpc_h"]
            .as_f64()
            .with_context(|| format!("{} has no softening_mpc_h", path.display()))?;
        let s = &manifest["params"]["spectrum"];
        if !s.is_object() {
            bail!("{} has no params.spectrum", path.display());
        }
        body["softening"] = json!(soft);
        body["spectrum"] = json!({
            "transfer": s["transfer"], "gamma": s["gamma"], "n": s["n"], "sigma8": s["sigma8"],
        });
    }
    if let Some(s) = softening {
        body["softening"] = json!(s);
    }
    if let Some(text) = spectrum_json {
        body["spectrum"] = serde_json::from_str(text).context("--spectrum-json is not JSON")?;
    }
    Ok(body)
}

#[derive(Deserialize)]
struct Page {
    items: Vec<Value>,
    next_cursor: Option<String>,
}

fn list_simulations(remote: &Remote) -> Result<Vec<Value>> {
    let mut all = Vec::new();
    let mut cursor: Option<String> = None;
    loop {
        let route = match &cursor {
            Some(c) => format!("/v1/simulations?limit=100&cursor={}", query_escape(c)),
            None => "/v1/simulations?limit=100".to_string(),
        };
        let page: Page = remote.get_json(&route)?;
        all.extend(page.items);
        match page.next_cursor {
            Some(c) => cursor = Some(c),
            None => return Ok(all),
        }
    }
}

/// `text` percent-encoded for a query string (cursors are opaque to the client).
fn query_escape(text: &str) -> String {
    text.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
                char::from(b).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

/// The label of a snapshot at redshift `z`, as `ttt demo` names them: one decimal (`z1.2`,
/// `z0.6`, `z50`), more only when one would round a non-zero redshift to zero.
pub fn redshift_label(z: f64) -> String {
    let mut decimals = 1;
    let mut text = format!("{z:.1}");
    while z != 0.0 && text.parse::<f64>() == Ok(0.0) && decimals < 6 {
        decimals += 1;
        text = format!("{z:.decimals$}");
    }
    if text.contains('.') {
        text = text.trim_end_matches('0').trim_end_matches('.').to_string();
    }
    if text == "-0" {
        text = "0".into();
    }
    format!("z{text}")
}

/// One file to upload.
struct Part {
    path: PathBuf,
    label: String,
    part: u64,
    parts: u64,
    bytes: u64,
}

/// The header of the snapshot `path` of `kind` (Gadget binary, or HDF5 as a Gadget header), or
/// `None` if it is not a snapshot at all (an HDF5 file without `NumPart_ThisFile`, a file that
/// is no Gadget file).
fn header_of(path: &Path, kind: FileKind) -> Result<Option<gadget::Header>> {
    match kind {
        FileKind::Hdf5Snapshot => {
            let snap = crate::hdf5::Hdf5Snapshot::open(path, 1)?;
            return Ok(Some(snap.info().header.clone()));
        }
        FileKind::Hdf5Catalogue
        | FileKind::Hdf5Other
        | FileKind::RockstarCatalogue
        | FileKind::RockstarAscii
        | FileKind::AhfHalos
        | FileKind::AhfParticles
        | FileKind::VrGroups
        | FileKind::VrParticles
        | FileKind::VrProperties
        | FileKind::VrAsciiGroups
        | FileKind::VrAsciiParticles
        | FileKind::VrAsciiProperties
        | FileKind::VrInfo
        | FileKind::HbtSubSnap => {
            return Ok(None);
        }
        FileKind::GadgetSnapshot | FileKind::GadgetCatalogue => {}
    }
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut reader = std::io::BufReader::new(file);
    match gadget::read_header(&mut reader) {
        Ok((header, _)) => Ok(Some(header)),
        Err(ttt_core::snapshot::SnapshotError::NotGadget(_)) => Ok(None),
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}

/// The files to upload, with their labels and parts: snapshots labelled by redshift, halo
/// catalogues by `fof_` and theirs. In a directory, files that are neither (a manifest) are
/// passed over with a note.
fn collect_parts(paths: &[PathBuf], label: Option<&str>) -> Result<Vec<Part>> {
    let mut files: Vec<(PathBuf, bool)> = Vec::new();
    for path in paths {
        if path.is_dir() {
            let mut entries: Vec<PathBuf> = std::fs::read_dir(path)
                .with_context(|| format!("cannot list {}", path.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect();
            entries.sort();
            files.extend(entries.into_iter().map(|p| (p, true)));
        } else if path.is_file() {
            files.push((path.clone(), false));
        } else {
            let parts = crate::snapfiles::snapshot_parts(path);
            if parts.is_empty() {
                bail!("no snapshot at {}", path.display());
            }
            files.extend(parts.into_iter().map(|p| (p, false)));
        }
    }
    let mut out = Vec::new();
    // Which snapshot (the file, or a multi-file set's base) each label came from.
    let mut owners: HashMap<String, PathBuf> = HashMap::new();
    for (path, in_dir) in files {
        // A halo catalogue goes up like a snapshot, labelled `fof_` and its redshift's label.
        let kind = sniff(&path)?;
        let header = if kind.is_catalogue() {
            let info = crate::catalogues::validate_catalogue_part(&path)?;
            // A catalogue that does not state its time (AHF's without a z in its names) is
            // labelled by the NaN label "fof_NaN" unless --label names it.
            Some((info.num_files, info.redshift.unwrap_or(f64::NAN), "fof_"))
        } else {
            header_of(&path, kind)?.map(|h| (h.num_files.max(1).unsigned_abs(), h.redshift, ""))
        };
        let Some((num_files, redshift, prefix)) = header else {
            if in_dir {
                eprintln!(
                    "{}: neither a snapshot nor a halo catalogue, passed over",
                    path.display()
                );
                continue;
            }
            bail!(
                "{} is neither a snapshot (Gadget binary or HDF5) nor a halo catalogue",
                path.display()
            );
        };
        let mut parts = u64::from(num_files.max(1));
        // A finder's set whose headers do not say how many files it has: the files beside it
        // (Rockstar's chunks; AHF's pair, its .AHF_halos part 0).
        let finder = if kind.is_ahf()
            || kind.is_velociraptor()
            || kind == FileKind::HbtSubSnap
            || kind == FileKind::RockstarCatalogue
        {
            crate::catalogues::finder_files(&path)?
        } else {
            None
        };
        let (part, owner) = if let Some(set) = finder {
            parts = set.len() as u64;
            let k = set.iter().position(|p| *p == path).unwrap_or(0) as u64;
            (k, set[0].clone())
        } else if parts > 1 {
            let (names, k) = part_of(&path).with_context(|| {
                format!(
                    "{} says it is one of {parts} files, but its name does not end in .<part>",
                    path.display()
                )
            })?;
            (k, names.base().to_path_buf())
        } else {
            (0, path.clone())
        };
        let label = label.map_or_else(
            || format!("{prefix}{}", redshift_label(redshift)),
            str::to_string,
        );
        if let Some(other) = owners.insert(label.clone(), owner.clone())
            && other != owner
        {
            bail!(
                "{} and {} would both be labelled {label}; upload them separately with --label",
                other.display(),
                owner.display()
            );
        }
        let bytes = std::fs::metadata(&path)
            .with_context(|| format!("cannot stat {}", path.display()))?
            .len();
        out.push(Part {
            path,
            label,
            part,
            parts,
            bytes,
        });
    }
    if out.is_empty() {
        bail!("no snapshot found to upload");
    }
    Ok(out)
}

#[derive(Deserialize)]
struct StoredFile {
    part: u64,
    /// `null` while a file registered in place is being checked.
    sha256: Option<String>,
}

#[derive(Deserialize)]
struct StoredSnapshot {
    label: String,
    files: Vec<StoredFile>,
}

#[derive(Deserialize)]
struct SnapshotList {
    items: Vec<StoredSnapshot>,
}

/// SHA-256 (hex) of the file, streamed, with a bar: a big snapshot takes a while to hash.
fn sha256_with_bar(path: &Path, bytes: u64) -> Result<String> {
    use sha2::{Digest, Sha256};
    let name = path.display().to_string();
    let file = File::open(path).with_context(|| format!("opening {name}"))?;
    let bar = bytes_bar(Some(bytes), &format!("hashing {name}"));
    let mut hasher = Sha256::new();
    std::io::copy(&mut bar.wrap_read(file), &mut hasher)
        .with_context(|| format!("reading {name}"))?;
    bar.finish_and_clear();
    Ok(hasher
        .finalize()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// Uploads every part not yet stored under its label (same SHA-256), streaming each file.
fn upload(remote: &Remote, simulation: i64, paths: &[PathBuf], label: Option<&str>) -> Result<()> {
    let parts = collect_parts(paths, label)?;
    let route = format!("/v1/simulations/{simulation}/snapshots");
    let stored: SnapshotList = remote.get_json(&route)?;
    let stored: BTreeMap<(String, u64), String> = stored
        .items
        .into_iter()
        .flat_map(|s| {
            let label = s.label;
            s.files
                .into_iter()
                .map(move |f| ((label.clone(), f.part), f.sha256.unwrap_or_default()))
        })
        .collect();

    let total: u64 = parts.iter().map(|p| p.bytes).sum();
    let bar = bytes_bar(Some(total), "upload");
    let (mut sent, mut skipped) = (0, 0);
    for p in &parts {
        let name = p.path.display().to_string();
        let what = if p.parts > 1 {
            format!("{} part {}/{}", p.label, p.part, p.parts)
        } else {
            p.label.clone()
        };
        if let Some(sha) = stored.get(&(p.label.clone(), p.part)) {
            let local = bar.suspend(|| sha256_with_bar(&p.path, p.bytes))?;
            if &local == sha {
                note(&bar, &format!("{name}: already stored as {what}, skipped"));
                bar.inc(p.bytes);
                skipped += 1;
                continue;
            }
        }
        // The file's name only: a long path would wrap the bar on a narrow terminal.
        let short = p
            .path
            .file_name()
            .map_or(name.clone(), |n| n.to_string_lossy().into());
        bar.set_message(format!("{short} → {what}"));
        let file = File::open(&p.path).with_context(|| format!("opening {name}"))?;
        let mut put = format!("{route}/{}", p.label);
        if p.parts > 1 {
            put = format!("{put}?part={}&parts={}", p.part, p.parts);
        }
        let response = remote
            .bulk
            .put(remote.url(&put))
            .header("Authorization", &remote.auth)
            .header("Content-Type", "application/octet-stream")
            .header("Content-Length", p.bytes.to_string())
            .send(SendBody::from_owned_reader(bar.wrap_read(file)));
        let closed = matches!(&response, Err(ureq::Error::Io(e))
            if matches!(e.kind(), std::io::ErrorKind::BrokenPipe | std::io::ErrorKind::ConnectionReset));
        if closed {
            bail!(
                "uploading {name}: the server closed the connection while the file was being \
                 sent (it answers 413 before reading a body over its --max-upload-bytes, or it \
                 stopped)"
            );
        }
        let mut response = remote
            .checked("PUT", &put, response)
            .with_context(|| format!("uploading {name}"))?;
        let outcome = if response.status().as_u16() == 201 {
            "stored"
        } else {
            "the same bytes were already stored"
        };
        let answer: Value = response
            .body_mut()
            .read_to_string()
            .map_err(anyhow::Error::from)
            .and_then(|text| Ok(serde_json::from_str(&text)?))
            .with_context(|| format!("PUT {put}: unexpected answer"))?;
        let complete = if answer["complete"] == true {
            ""
        } else {
            " (snapshot incomplete: more parts to come)"
        };
        note(&bar, &format!("{name}: {what} {outcome}{complete}"));
        sent += 1;
    }
    bar.finish_and_clear();
    eprintln!("{sent} file(s) uploaded, {skipped} already stored");
    super::print_json(&remote.get_json::<Value>(&route)?)
}

/// Polls the job until it finishes: success prints the job, failure is an error with its
/// `error`.
fn wait(remote: &Remote, job: i64, interval: f64) -> Result<()> {
    if !(interval.is_finite() && interval > 0.0) {
        bail!("--interval must be a positive number of seconds");
    }
    let route = format!("/v1/jobs/{job}");
    let bar = ProgressBar::with_draw_target(Some(1000), draw_target()).with_style(
        ProgressStyle::with_template("job {prefix} {msg:24} [{bar:30}] {percent:>3}% {elapsed}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix(job.to_string());
    let mut last = String::new();
    loop {
        let status: Value = remote.get_json(&route)?;
        let state = status["status"].as_str().unwrap_or("unknown");
        let stage = status["stage"].as_str().unwrap_or("");
        let fraction = status["fraction"].as_f64().unwrap_or(0.0).clamp(0.0, 1.0);
        let message = if stage.is_empty() {
            state.to_string()
        } else {
            format!("{state}: {stage}")
        };
        // Without a terminal there is no bar: a log line per change of stage instead.
        if bar.is_hidden() && message != last {
            eprintln!("job {job}: {message}");
        }
        last.clone_from(&message);
        bar.set_message(message);
        // Truncation is the point: a per-mille position.
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        bar.set_position((fraction * 1000.0) as u64);
        match state {
            "succeeded" => {
                bar.finish_and_clear();
                return super::print_json(&status);
            }
            "failed" | "cancelled" => {
                bar.finish_and_clear();
                let error = status["error"].as_str().unwrap_or("no error recorded");
                bail!("job {job} {state}: {error}");
            }
            _ => std::thread::sleep(Duration::from_secs_f64(interval)),
        }
    }
}

#[derive(Deserialize)]
struct FigureEntry {
    name: String,
    #[serde(default)]
    title: String,
    #[serde(default)]
    paper: String,
    href: String,
}

/// Saves each figure listed at `/v1/jobs/{job}/figures` as `dir/{name}.svg`.
fn figures(remote: &Remote, job: i64, dir: &Path) -> Result<()> {
    let list: Vec<FigureEntry> = remote.get_json(&format!("/v1/jobs/{job}/figures"))?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let bar = ProgressBar::with_draw_target(Some(list.len() as u64), draw_target()).with_style(
        ProgressStyle::with_template("figures [{bar:30}] {pos}/{len} {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    for f in &list {
        // The name becomes a file name: nothing that could leave `dir`.
        let safe = !f.name.is_empty()
            && !f.name.starts_with('.')
            && f.name
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b));
        if !safe {
            bail!("the server listed a figure named {:?}", f.name);
        }
        bar.set_message(f.name.clone());
        let href = f.href.strip_prefix(remote.base.as_str()).unwrap_or(&f.href);
        if !href.starts_with('/') {
            bail!("the server gave figure {} the address {:?}", f.name, f.href);
        }
        let svg = remote.get_text(href, false)?;
        let path = dir.join(format!("{}.svg", f.name));
        std::fs::write(&path, svg).with_context(|| format!("cannot write {}", path.display()))?;
        note(
            &bar,
            &format!("{}: {} {}", path.display(), f.paper, f.title),
        );
        bar.inc(1);
    }
    bar.finish_and_clear();
    eprintln!("{} figure(s) written to {}", list.len(), dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_registered_path_is_labelled_by_its_file_or_set_name() {
        for (path, label) in [
            ("run7/snapdir_005/snap_005", "snap_005"),
            ("run7/snapdir_005/snap_005.3", "snap_005"),
            ("run7/snap_005.3.hdf5", "snap_005"),
            ("snapshot_005.hdf5", "snapshot_005"),
            (
                "groups_005/fof_subhalo_tab_005.0.hdf5",
                "fof_subhalo_tab_005",
            ),
            ("odd name+1", "odd_name_1"),
        ] {
            assert_eq!(register_label(path), label, "{path}");
        }
    }

    #[test]
    fn labels_as_the_demo_names_them() {
        for (z, label) in [
            (50.0, "z50"),
            (3.01469667236608, "z3"),
            (1.2055407892147634, "z1.2"),
            (0.5975004089668314, "z0.6"),
            (0.2023816840732786, "z0.2"),
            (0.0, "z0"),
            (-0.0, "z0"),
            (0.02, "z0.02"),
            (127.0, "z127"),
        ] {
            assert_eq!(redshift_label(z), label, "z = {z}");
        }
    }

    #[test]
    fn other_schemes_and_unusable_ca_files_are_refused_clearly() {
        Remote::new("https://example.org", "t", None).unwrap();
        let msg = Remote::new("localhost:8080", "t", None)
            .err()
            .unwrap()
            .to_string();
        assert!(msg.contains("http://") && msg.contains("https://"), "{msg}");
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.pem");
        let msg = format!(
            "{:#}",
            Remote::new("https://example.org", "t", Some(&missing))
                .err()
                .unwrap()
        );
        assert!(
            msg.contains("cannot read --ca-cert") && msg.contains("nope.pem"),
            "{msg}"
        );
        let junk = dir.path().join("junk.pem");
        std::fs::write(&junk, "hello\n").unwrap();
        let msg = Remote::new("https://example.org", "t", Some(&junk))
            .err()
            .unwrap()
            .to_string();
        assert!(msg.contains("holds no PEM certificate"), "{msg}");
        let garbled = dir.path().join("garbled.pem");
        std::fs::write(
            &garbled,
            "-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n",
        )
        .unwrap();
        let msg = Remote::new("https://example.org", "t", Some(&garbled))
            .err()
            .unwrap()
            .to_string();
        assert!(msg.contains("not a usable CA certificate"), "{msg}");
    }

    #[test]
    fn a_manifest_gives_softening_and_spectrum_but_not_cosmology() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("manifest.json"),
            r#"{"params": {"cosmology": {"omega_m": 1, "omega_lambda": 0, "h": 0.5},
                "spectrum": {"transfer": "ebw", "gamma": 0.21, "n": 1.0, "sigma8": 0.51,
                             "amplitude": 7.0}},
                "softening_mpc_h": 0.66}"#,
        )
        .unwrap();
        let body = new_simulation("run", None, None, Some(dir.path())).unwrap();
        assert_eq!(
            body,
            json!({"name": "run", "softening": 0.66,
                   "spectrum": {"transfer": "ebw", "gamma": 0.21, "n": 1.0, "sigma8": 0.51}})
        );
        let body = new_simulation("run", Some(0.1), None, Some(dir.path())).unwrap();
        assert_eq!(body["softening"], 0.1);
    }
}
