//! `ttt serve`: the HTTP batch-analysis service.

use std::io::Write;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use crate::service::{self, Config};

/// Where a data directory is unless `--data` says otherwise.
pub const DEFAULT_DATA_DIR: &str = "tidal-torque-data";

/// The options of `ttt serve`.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// The address to listen on; port 0 picks a free one (the line printed says which).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// The data directory (created if missing): the database and the uploaded snapshots.
    #[arg(long = "data", default_value = DEFAULT_DATA_DIR)]
    pub data_dir: PathBuf,
    /// Analysis workers (default: the number of CPUs).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    pub workers: Option<u16>,
    /// The largest snapshot file one upload may send, in bytes.
    #[arg(long, default_value_t = service::DEFAULT_MAX_UPLOAD_BYTES)]
    pub max_upload_bytes: u64,
    /// Each job's memory (address-space) limit, e.g. `6GiB`, `512M` or `unlimited` (default: the
    /// machine's memory divided among the workers). A job that needs more fails alone. With
    /// `--executor slurm`, the `--mem` of a job whose spec states none (default: the estimate
    /// from its size).
    #[arg(long, value_parser = parse_job_memory)]
    pub job_memory: Option<JobMemory>,
    /// Threads each job's analysis uses (default: the number of CPUs); with `--executor slurm`,
    /// the `--cpus-per-task` of a job whose spec states none.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..))]
    pub job_threads: Option<u16>,
    /// Seconds an upload may go without receiving a byte before it is abandoned (408).
    #[arg(
        long,
        value_name = "SECS",
        default_value_t = service::limits::DEFAULT_UPLOAD_IDLE_TIMEOUT.as_secs(),
        value_parser = clap::value_parser!(u64).range(1..)
    )]
    pub upload_idle_timeout: u64,
    /// Uploads one token may have in progress at once; more get 429 with Retry-After.
    #[arg(
        long,
        value_name = "N",
        default_value_t = service::limits::DEFAULT_MAX_UPLOADS_PER_TOKEN,
        value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..)
    )]
    pub max_uploads_per_token: usize,
    /// A directory whose files users may register in place, without uploading them
    /// (repeatable; paths are given relative to it, and nothing outside it can be reached).
    #[arg(long, value_name = "DIR")]
    pub import_root: Vec<PathBuf>,
    /// Where jobs run: `local` (a child process of the server) or `slurm` (a Slurm batch job
    /// each, through `sbatch`; the job directory must be on a filesystem the nodes share).
    #[arg(long, value_enum, default_value_t = ExecutorArg::Local)]
    pub executor: ExecutorArg,
    /// With `--executor slurm`: the partition to submit to (default: Slurm's default).
    #[arg(long, value_name = "PARTITION")]
    pub slurm_partition: Option<String>,
    /// With `--executor slurm`: a further `sbatch` option, one argument each (repeatable),
    /// e.g. `--slurm-arg=--account=astro`.
    #[arg(long, value_name = "ARG", allow_hyphen_values = true)]
    pub slurm_arg: Vec<String>,
    /// Where job directories are made (default: `DATA/jobs`); with `--executor slurm`, on a
    /// filesystem the compute nodes share.
    #[arg(long, value_name = "DIR")]
    pub job_dir: Option<PathBuf>,
    /// Serve HTTPS: the server's certificate, PEM, followed by its intermediates (with
    /// --tls-key).
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert, PEM (PKCS#8, RSA or EC).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// A reverse proxy in front of the server (repeatable): only from these peers are
    /// `X-Forwarded-For` (the client's address) and `X-Forwarded-Proto` (whether it came
    /// over HTTPS) believed. Never needed without a proxy.
    #[arg(long, value_name = "IP")]
    pub trusted_proxy: Vec<IpAddr>,
}

/// `--executor`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExecutorArg {
    /// A child process of the server.
    Local,
    /// A Slurm batch job.
    Slurm,
}

/// `--job-memory`: bytes, or `None` for `unlimited`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JobMemory(pub Option<u64>);

fn parse_job_memory(text: &str) -> Result<JobMemory, String> {
    service::executor::parse_memory(text).map(JobMemory)
}

/// Runs the service until SIGTERM or Ctrl-C. Logs go to stderr (level from `RUST_LOG`, default
/// `info`); stdout gets exactly one line, `listening on http://ADDR` (`https://` with
/// `--tls-cert`), once the socket is bound.
///
/// # Errors
/// When the data directory or database cannot be opened, the address cannot be bound, or
/// serving fails.
pub fn run_serve(args: &ServeArgs) -> anyhow::Result<()> {
    init_tracing();
    let cpus = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let workers = args.workers.map_or(cpus, usize::from);
    // A Slurm job asks for `--job-memory` only when given, else for its estimate: the
    // server's own memory says nothing of the nodes'.
    let job_memory_bytes = match (args.job_memory, args.executor) {
        (Some(m), _) => m.0,
        (None, ExecutorArg::Local) => {
            service::executor::machine_memory().map(|m| m / workers as u64)
        }
        (None, ExecutorArg::Slurm) => None,
    };
    let executor = match args.executor {
        ExecutorArg::Local => service::ExecutorKind::Local,
        ExecutorArg::Slurm => service::ExecutorKind::Slurm {
            partition: args.slurm_partition.clone(),
            args: args.slurm_arg.clone(),
        },
    };
    if args.executor == ExecutorArg::Local
        && (args.slurm_partition.is_some() || !args.slurm_arg.is_empty())
    {
        anyhow::bail!("--slurm-partition and --slurm-arg need --executor slurm");
    }
    let job_threads = args.job_threads.map_or(cpus, usize::from);
    let config = Config {
        bind: args.bind,
        data_dir: args.data_dir.clone(),
        workers,
        max_upload_bytes: args.max_upload_bytes,
        job_memory_bytes,
        job_threads,
        upload_idle_timeout: std::time::Duration::from_secs(args.upload_idle_timeout),
        max_uploads_per_token: args.max_uploads_per_token,
        executor,
        job_dir: args.job_dir.clone(),
        import_roots: args.import_root.clone(),
        tls: match (&args.tls_cert, &args.tls_key) {
            (Some(cert), Some(key)) => Some(service::tls::TlsFiles {
                cert: cert.clone(),
                key: key.clone(),
            }),
            _ => None,
        },
        trusted_proxies: args.trusted_proxy.clone(),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        let service = service::Service::build(config).await?;
        let addr = service.local_addr()?;
        let url = service.url()?;
        tracing::info!(
            %addr,
            tls = args.tls_cert.is_some(),
            data = %args.data_dir.display(),
            workers,
            job_memory = job_memory_bytes.map_or_else(|| "unlimited".into(), service::executor::format_bytes),
            job_threads,
            "listening"
        );
        let mut out = std::io::stdout().lock();
        writeln!(out, "listening on {url}")?;
        out.flush()?;
        drop(out);
        service.run_until_stopped(service::shutdown_signal()).await
    })
}

fn init_tracing() {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}
