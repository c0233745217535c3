//! The HTTP batch-analysis service behind `ttt serve`.
//!
//! # Layout
//! - [`routes`]: the route table the router is built from.
//! - [`error`]: [`ApiError`](error::ApiError), the JSON body extractor and the problem+json
//!   mapping of every error response.
//! - [`auth`]: tokens and the [`Caller`](auth::Caller) extractor.
//! - [`db`]: [`Db`](db::Db), the SQLite store and every SQL statement.
//! - [`simulations`], [`health`]: the handlers.
//! - [`dashboard`]: the HTML pages at `/` (sign-in, overview, a job's tables and figures).
//! - [`jobs`], [`results`]: analysis jobs and their results; [`worker`]: the pool that runs them;
//!   [`executor`]: where they run (a child process each); [`parts`]: a result's stored parts.
//! - [`page`]: the listings' cursor and limit, and their pages.
//! - [`snapshots`]: the upload routes and the listing of what was stored; [`uploads`]: the
//!   upload protocol behind them.
//! - [`store`]: the content-addressed files of uploaded snapshots; [`validate`]: the checks an
//!   upload passes before it is stored.
//! - [`limits`]: the concurrency limit of each class of route, body deadlines, upload slots.
//! - [`server`]: the HTTP/1 connections (header read timeout, TLS handshakes, graceful
//!   shutdown); [`tls`]: the certificate and key TLS is terminated with; [`client`]: who sent
//!   a request and whether it came encrypted (a trusted proxy's forwarded headers).
//!
//! [`Service::build`] opens the store and binds the socket, [`Service::run_until_stopped`]
//! serves until the shutdown future resolves, then drains in-flight requests and closes the
//! database cleanly.

pub mod auth;
pub mod client;
pub mod dashboard;
pub mod db;
pub mod error;
pub mod executor;
pub mod health;
pub mod in_place;
pub mod jobs;
pub mod limits;
pub mod negotiate;
pub mod page;
pub mod parts;
pub mod results;
pub mod routes;
pub mod server;
pub mod simulations;
pub mod slurm;
pub mod snapshots;
pub mod store;
pub mod tls;
pub mod uploads;
pub mod validate;
pub mod worker;

use std::convert::Infallible;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use axum::Router;
use axum::http::StatusCode;
use tower::limit::GlobalConcurrencyLimitLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::{DefaultOnResponse, TraceLayer};

use limits::{BodyTime, RouteClass};

/// The largest JSON body of a non-upload route.
pub const JSON_BODY_LIMIT_BYTES: usize = 1 << 20;
/// How long a non-upload request may take.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(30);
/// How long a stop waits for running jobs to reach a progress check and go back to the queue.
pub const WORKER_STOP_TIMEOUT: Duration = Duration::from_secs(20);
/// The default upload limit: 64 GiB.
pub const DEFAULT_MAX_UPLOAD_BYTES: u64 = 64 << 30;

/// What `ttt serve` was asked to do.
#[derive(Debug, Clone)]
pub struct Config {
    /// The address to listen on (port 0: any free port).
    pub bind: SocketAddr,
    /// The data directory: the database and the uploaded files.
    pub data_dir: PathBuf,
    /// Analysis workers.
    pub workers: usize,
    /// The largest snapshot file an upload may send.
    pub max_upload_bytes: u64,
    /// Each job's address-space limit, bytes (`None`: none).
    pub job_memory_bytes: Option<u64>,
    /// Threads of each job's analysis.
    pub job_threads: usize,
    /// How long an upload may go without receiving a byte before it is abandoned (408).
    pub upload_idle_timeout: Duration,
    /// Uploads one token may have in progress at once; more get 429.
    pub max_uploads_per_token: usize,
    /// Where jobs run.
    pub executor: ExecutorKind,
    /// Where job directories are made (`None`: `DATA/jobs`).
    pub job_dir: Option<PathBuf>,
    /// Directories whose files may be registered in place (`--import-root`).
    pub import_roots: Vec<PathBuf>,
    /// The certificate and key to terminate TLS with (`--tls-cert`, `--tls-key`); `None`:
    /// plain HTTP.
    pub tls: Option<tls::TlsFiles>,
    /// The reverse proxies whose `X-Forwarded-For`/`X-Forwarded-Proto` are believed
    /// (`--trusted-proxy`); see [`client`].
    pub trusted_proxies: Vec<IpAddr>,
}

/// Where jobs run (`ttt serve --executor`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ExecutorKind {
    /// A child process of the server ([`executor::LocalProcess`]).
    Local,
    /// A Slurm batch job each ([`slurm::SlurmExecutor`]).
    Slurm {
        /// `--partition`, else Slurm's default.
        partition: Option<String>,
        /// Further `sbatch` options.
        args: Vec<String>,
    },
}

/// What every handler shares.
#[derive(Debug, Clone)]
pub struct AppState {
    /// The database.
    pub db: db::Db,
    /// The configuration the service runs with.
    pub config: std::sync::Arc<Config>,
    /// The analysis workers' wake-up signal and liveness.
    pub workers: std::sync::Arc<worker::Workers>,
    /// The uploaded files, under `DATA/objects/` (one store per data directory).
    pub uploads: std::sync::Arc<uploads::Uploads>,
    /// Where jobs run.
    pub executor: std::sync::Arc<dyn executor::Executor>,
    /// The directories files are registered from in place.
    pub import_roots: std::sync::Arc<in_place::ImportRoots>,
}

/// The router of [`routes::ROUTES`], with the error mapping and the tower layers.
pub fn router(state: AppState) -> Router {
    // One limit per class, shared by the class's routes (the layer holds one semaphore).
    let limits: std::collections::HashMap<RouteClass, GlobalConcurrencyLimitLayer> =
        RouteClass::ALL
            .iter()
            .map(|&c| (c, GlobalConcurrencyLimitLayer::new(c.concurrency())))
            .collect();
    let mut router = Router::new();
    for route in routes::ROUTES.iter().chain(dashboard::ROUTES) {
        let handler = (route.handler)();
        // Innermost first. A JSON route gets the body limit and the timeout; an upload
        // streams a file of up to `--max-upload-bytes` and takes as long as the transfer does,
        // as long as bytes keep coming.
        let handler = if route.streams_body() {
            handler
        } else {
            handler
                .layer::<_, Infallible>(RequestBodyLimitLayer::new(JSON_BODY_LIMIT_BYTES))
                .layer::<_, Infallible>(TimeoutLayer::with_status_code(
                    StatusCode::SERVICE_UNAVAILABLE,
                    REQUEST_TIMEOUT,
                ))
        };
        // The classes whose handlers read a body get a deadline on it (JSON) or an idle limit
        // (uploads). It starts once the request has its permit: waiting for one is the
        // server's doing, not the client's.
        let class = RouteClass::of(route);
        let handler = if class.reads_body() {
            let body_time = if route.streams_body() {
                BodyTime::Idle(state.config.upload_idle_timeout)
            } else {
                BodyTime::Deadline(limits::BODY_READ_DEADLINE)
            };
            handler.layer::<_, Infallible>(axum::middleware::from_fn_with_state(
                body_time,
                limits::body_deadline,
            ))
        } else {
            handler
        };
        let handler = handler.layer::<_, Infallible>(limits[&class].clone());
        router = router.route(route.path, handler);
    }
    router
        .fallback(|| async { StatusCode::NOT_FOUND })
        .with_state(state)
        // Every request is traced, and any error response that is not yet problem+json
        // becomes one.
        .layer(axum::middleware::from_fn(negotiate::enforce_accept))
        .layer(axum::middleware::from_fn(error::problem_for_plain_errors))
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(request_span)
                .on_response(DefaultOnResponse::new().level(tracing::Level::INFO)),
        )
}

/// The span of a request in the log: tower-http's fields and the client's address.
fn request_span<B>(request: &axum::http::Request<B>) -> tracing::Span {
    let client = request
        .extensions()
        .get::<client::Client>()
        .and_then(|c| c.addr)
        .map_or_else(String::new, |a| a.to_string());
    tracing::info_span!(
        "request",
        method = %request.method(),
        uri = %request.uri(),
        version = ?request.version(),
        client = %client,
    )
}

/// A service with its store open and its socket bound.
pub struct Service {
    listener: tokio::net::TcpListener,
    state: AppState,
    tls: Option<tokio_rustls::TlsAcceptor>,
}

impl std::fmt::Debug for Service {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Service")
            .field("listener", &self.listener)
            .field("state", &self.state)
            .field("tls", &self.tls.is_some())
            .finish()
    }
}

impl Service {
    /// Reads the TLS certificate and key (if any), opens (creating and migrating) the store
    /// and binds the socket.
    ///
    /// # Errors
    /// When the certificate or key is unusable, the store cannot be opened or migrated, or
    /// the address cannot be bound.
    pub async fn build(config: Config) -> anyhow::Result<Self> {
        // First: a wrong file is the operator's typo, said before anything else is touched.
        let tls = config.tls.as_ref().map(tls::acceptor).transpose()?;
        match server::raise_open_files_limit() {
            Ok(limit) => tracing::debug!(?limit, "open files"),
            Err(e) => tracing::warn!(error = %e, "cannot raise the open-files limit"),
        }
        let db = db::open(&config.data_dir).await?;
        worker::recover(&db)
            .await
            .context("recovering interrupted jobs")?;
        let uploads = uploads::Uploads::open(&config.data_dir).with_context(|| {
            format!("opening the upload store in {}", config.data_dir.display())
        })?;
        let orphans = uploads
            .sweep_orphans(&db)
            .await
            .map_err(|e| anyhow::anyhow!("sweeping the upload store: {e}"))?;
        if orphans > 0 {
            tracing::warn!(orphans, "removed stored files no snapshot refers to");
        }
        let program =
            std::env::current_exe().context("finding the ttt binary for job processes")?;
        let jobs_dir = config
            .job_dir
            .clone()
            .unwrap_or_else(|| config.data_dir.join("jobs"));
        // No job runs here at start-up (interrupted ones went back to the queue), so a job
        // directory left behind is stale, unless its job runs on in Slurm.
        let in_slurm = db
            .jobs_left_in_slurm()
            .await
            .context("listing the jobs left in Slurm")?;
        let stale = executor::sweep_job_dirs(&jobs_dir, &in_slurm)
            .with_context(|| format!("clearing {}", jobs_dir.display()))?;
        if stale > 0 {
            tracing::warn!(stale, "removed job directories of interrupted jobs");
        }
        let executor: std::sync::Arc<dyn executor::Executor> = match &config.executor {
            ExecutorKind::Local => std::sync::Arc::new(executor::LocalProcess {
                program,
                jobs_dir,
                memory_bytes: config.job_memory_bytes,
                threads: config.job_threads,
            }),
            ExecutorKind::Slurm { partition, args } => {
                std::fs::create_dir_all(&jobs_dir)
                    .with_context(|| format!("creating {}", jobs_dir.display()))?;
                std::sync::Arc::new(slurm::SlurmExecutor {
                    slurm: slurm::Slurm {
                        conf: None,
                        partition: partition.clone(),
                        extra_args: args.clone(),
                    },
                    program,
                    jobs_dir,
                    memory_bytes: config.job_memory_bytes,
                    threads: config.job_threads,
                })
            }
        };
        let import_roots = std::sync::Arc::new(
            in_place::ImportRoots::new(&config.import_roots).context("--import-root")?,
        );
        let resumed = in_place::resume_checks(&db, &import_roots)
            .await
            .context("resuming the checks of registered files")?;
        if resumed > 0 {
            tracing::info!(resumed, "checking registered files again after a restart");
        }
        let listener = tokio::net::TcpListener::bind(config.bind)
            .await
            .with_context(|| format!("binding {}", config.bind))?;
        Ok(Self {
            listener,
            state: AppState {
                db,
                config: std::sync::Arc::new(config),
                workers: std::sync::Arc::default(),
                uploads: std::sync::Arc::new(uploads),
                executor,
                import_roots,
            },
            tls,
        })
    }

    /// The address actually bound.
    ///
    /// # Errors
    /// When the socket cannot report it.
    pub fn local_addr(&self) -> anyhow::Result<SocketAddr> {
        Ok(self.listener.local_addr()?)
    }

    /// The service's base URL on the bound address: `https://` when it terminates TLS.
    ///
    /// # Errors
    /// When the socket cannot report its address.
    pub fn url(&self) -> anyhow::Result<String> {
        let scheme = if self.tls.is_some() { "https" } else { "http" };
        Ok(format!("{scheme}://{}", self.local_addr()?))
    }

    /// Serves until `shutdown` resolves, lets in-flight requests finish, then closes the store
    /// (which checkpoints the write-ahead log).
    ///
    /// # Errors
    /// When serving fails.
    pub async fn run_until_stopped(
        self,
        shutdown: impl std::future::Future<Output = ()> + Send + 'static,
    ) -> anyhow::Result<()> {
        worker::start(
            self.state.config.workers,
            self.state.db.clone(),
            self.state.uploads.clone(),
            self.state.workers.clone(),
            self.state.executor.clone(),
            self.state.import_roots.clone(),
        )?;
        let app = router(self.state.clone());
        let trusted = client::TrustedProxies::new(&self.state.config.trusted_proxies);
        server::serve(self.listener, app, self.tls, trusted, shutdown).await;
        // A running job is interrupted and queued again before the database closes.
        self.state.workers.stop();
        let workers = self.state.workers.clone();
        let joined = tokio::task::spawn_blocking(move || workers.join(WORKER_STOP_TIMEOUT))
            .await
            .unwrap_or(false);
        if !joined {
            tracing::warn!("a worker did not stop in time; its job is recovered at the next start");
        }
        self.state.db.close().await;
        tracing::info!("stopped");
        Ok(())
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %e, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    tracing::info!("shutting down: finishing in-flight requests");
}

#[cfg(test)]
mod tests {
    use axum::body::Body;
    use axum::http::{Request, StatusCode, header};
    use tower::ServiceExt;

    use super::*;

    async fn state(dir: &std::path::Path) -> AppState {
        let config = Config {
            bind: "127.0.0.1:0".parse().unwrap(),
            data_dir: dir.to_path_buf(),
            workers: 1,
            max_upload_bytes: DEFAULT_MAX_UPLOAD_BYTES,
            job_memory_bytes: None,
            job_threads: 1,
            upload_idle_timeout: limits::DEFAULT_UPLOAD_IDLE_TIMEOUT,
            max_uploads_per_token: limits::DEFAULT_MAX_UPLOADS_PER_TOKEN,
            executor: ExecutorKind::Local,
            job_dir: None,
            import_roots: Vec::new(),
            tls: None,
            trusted_proxies: Vec::new(),
        };
        let executor = executor::LocalProcess {
            program: std::path::PathBuf::from("ttt"),
            jobs_dir: dir.join("jobs"),
            memory_bytes: None,
            threads: 1,
        };
        AppState {
            db: db::open(dir).await.unwrap(),
            config: std::sync::Arc::new(config),
            workers: std::sync::Arc::default(),
            uploads: std::sync::Arc::new(uploads::Uploads::open(dir).unwrap()),
            executor: std::sync::Arc::new(executor),
            import_roots: std::sync::Arc::new(in_place::ImportRoots::new(&[]).unwrap()),
        }
    }

    async fn body_json(response: axum::response::Response) -> serde_json::Value {
        let bytes = axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .unwrap();
        serde_json::from_slice(&bytes).unwrap()
    }

    #[tokio::test]
    async fn a_body_without_length_over_the_limit_is_a_413_problem() {
        let dir = tempfile::tempdir().unwrap();
        let state = state(dir.path()).await;
        let token = auth::generate_token().unwrap();
        state
            .db
            .insert_token("alice", &auth::hash_token(&token), false)
            .await
            .unwrap();
        // No Content-Length: the limit is found while reading, by the extractor.
        let request = Request::post("/v1/simulations")
            .header(header::AUTHORIZATION, format!("Bearer {token}"))
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(vec![b' '; JSON_BODY_LIMIT_BYTES + 1]))
            .unwrap();
        let response = router(state).oneshot(request).await.unwrap();
        assert_eq!(response.status(), StatusCode::PAYLOAD_TOO_LARGE);
        assert_eq!(
            response.headers()[header::CONTENT_TYPE],
            error::PROBLEM_JSON
        );
        assert_eq!(body_json(response).await["status"], 413);
    }

    #[tokio::test]
    async fn readiness_fails_with_a_503_problem_when_the_database_is_gone() {
        let dir = tempfile::tempdir().unwrap();
        let state = state(dir.path()).await;
        let app = router(state.clone());
        let ready = Request::get("/readyz").body(Body::empty()).unwrap();
        assert_eq!(
            app.clone().oneshot(ready).await.unwrap().status(),
            StatusCode::OK
        );
        state.db.close().await;
        let ready = Request::get("/readyz").body(Body::empty()).unwrap();
        let response = app.oneshot(ready).await.unwrap();
        assert_eq!(response.status(), StatusCode::SERVICE_UNAVAILABLE);
        let problem = body_json(response).await;
        assert_eq!(problem["type"], "urn:tidal-torque:problem:unavailable");
    }
}
