//! Where a job's analysis runs: never inside the server. The [`Executor`] seam takes a job's
//! resolved inputs ([`JobInput`]) and returns how it ended ([`ExecOutcome`]); the worker pool
//! (`worker.rs`) owns the database side (claiming, progress rows, the result transaction).
//!
//! [`LocalProcess`] runs each job as a child `ttt job run DIR` of the server's own binary, in a
//! job directory `DATA/jobs/<id>/` holding `input.json` (written by the server) and, at the
//! end, `result.json` (written by the child). The child reports on stdout, one JSON
//! [`ChildMessage`] a line. Its address space is capped with `setrlimit(RLIMIT_AS)`, it dies
//! with the server (`PR_SET_PDEATHSIG`), and cancelling or stopping kills it (SIGTERM, then
//! SIGKILL after [`KILL_GRACE`]). However the child ends (an error, a panic, an allocation
//! failure, a signal), only its own job is affected.
//!
//! The child side is [`run_child`]: it loads the inputs (through [`crate::inputs::load`], as
//! `ttt analyze` does), runs [`ttt_core::analysis::run`] and writes the document. A cluster backend adds another
//! [`Executor`] that runs the same entry point elsewhere.

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use ttt_core::analysis::resources::{self, JobSize};
use ttt_core::analysis::spec::{JobSpec, LagrangianSpec, task_range};
use ttt_core::analysis::{PerHaloRecord, combine, per_halo, prepare, run};
use ttt_core::progress::Progress;

use super::in_place::{Expected, check_unchanged};
use super::simulations::SimulationMetadata;
use crate::inputs::{Files, InputSet, Inputs, Labelled};

/// How long a child may take to exit after SIGTERM before it gets SIGKILL.
pub const KILL_GRACE: Duration = Duration::from_secs(5);
/// How often the executor looks for a cancel or a stop while a child runs.
const POLL: Duration = Duration::from_millis(100);
/// The shortest time between two progress lines of one stage from the child.
const CHILD_PROGRESS_INTERVAL: Duration = Duration::from_millis(100);
/// How much of the child's stderr is kept to explain an abnormal end.
const STDERR_TAIL_BYTES: usize = 8 << 10;
/// The Gadget particle type analysed (dark matter), as `ttt analyze` by default.
pub const PARTICLE_TYPE: usize = 1;
/// The file the server writes into a job directory, and the one the child writes back.
pub const INPUT_FILE: &str = "input.json";
/// The result document a child writes into its job directory.
pub const RESULT_FILE: &str = "result.json";

/// The per-halo records task `task` of a split job writes into its job directory.
pub fn records_file(task: u32) -> String {
    format!("records-{task}.json")
}

/// What one job process does: `ttt job run DIR`, with `--task T --tasks K` or `--combine
/// --tasks K` for a job split over K tasks (`"execution": {"split": K}`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobStep {
    /// The whole analysis, to the document.
    Whole,
    /// The per-halo records of task `task`'s haloes, of `tasks`.
    Task {
        /// This task, 0-based.
        task: u32,
        /// The tasks of the split.
        tasks: u32,
    },
    /// The document, from the records of every task.
    Combine {
        /// The tasks of the split.
        tasks: u32,
    },
}

impl JobStep {
    /// The arguments after `ttt job run DIR` that select this step.
    pub fn args(self) -> Vec<String> {
        match self {
            Self::Whole => Vec::new(),
            Self::Task { task, tasks } => vec![
                "--task".into(),
                task.to_string(),
                "--tasks".into(),
                tasks.to_string(),
            ],
            Self::Combine { tasks } => {
                vec!["--combine".into(), "--tasks".into(), tasks.to_string()]
            }
        }
    }

    /// The step `ttt job run`'s flags select.
    ///
    /// # Errors
    /// Flags that name no step: a task without the tasks, a task beyond them, a combine
    /// without them.
    pub fn from_flags(
        task: Option<u32>,
        tasks: Option<u32>,
        combine: bool,
    ) -> anyhow::Result<Self> {
        match (task, tasks, combine) {
            (None, None, false) => Ok(Self::Whole),
            (Some(task), Some(tasks), false) if task < tasks => Ok(Self::Task { task, tasks }),
            (None, Some(tasks), true) if tasks >= 1 => Ok(Self::Combine { tasks }),
            _ => anyhow::bail!("give --task T --tasks K (T < K), --combine --tasks K, or neither"),
        }
    }
}

/// Everything a job reads, resolved by the server from the database: the child needs no
/// database and no network.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JobInput {
    /// The job's id (for messages).
    pub job: i64,
    /// The job's spec, as submitted.
    pub spec: String,
    /// The simulation's metadata: units, softening, defaults of the spec.
    pub metadata: SimulationMetadata,
    /// The snapshots the spec's roles use, in the order the analysis takes them.
    pub snapshots: Vec<StoredLabel>,
    /// The halo catalogue the spec names, if any.
    pub catalogue: Option<StoredLabel>,
    /// What the job's size is known to be before it runs, for the resources it asks for.
    pub size: JobSize,
}

/// A label and the stored files of its parts, in part order.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StoredLabel {
    /// The label.
    pub label: String,
    /// The stored files of its parts.
    pub parts: Vec<PathBuf>,
    /// The SHA-256 of its one part, as stored (several parts' is computed by the child).
    pub sha256: Option<String>,
    /// For each part registered in place, what it was when registered (checked before it is
    /// read); `None` for an uploaded part.
    pub expected: Vec<Option<Expected>>,
}

/// One line a child writes on stdout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ChildMessage {
    /// The stage the analysis is in and the fraction of it done.
    Progress {
        /// The stage's name.
        stage: String,
        /// In [0, 1].
        fraction: f64,
    },
    /// The analysis refused its inputs or failed; the words are the job's error.
    Failed {
        /// What went wrong, for the user.
        error: String,
    },
    /// The document is in [`RESULT_FILE`]; the timings go to the job's row.
    Succeeded {
        /// Seconds spent reading, analysing, and in all.
        timings: serde_json::Value,
    },
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq)]
pub enum ExecOutcome {
    /// The result document and the timings (JSON text).
    Succeeded {
        /// The result document (JSON text).
        document: String,
        /// The timings (JSON text).
        timings: String,
    },
    /// The job failed; the words are for its owner.
    Failed(String),
    /// Its owner cancelled it.
    Cancelled,
    /// The service is stopping: the job goes back to the queue.
    Interrupted,
    /// The service is stopping and the job runs on without it (in Slurm, under the id given
    /// to [`JobEvents::submitted`]): it goes back to the queue with its directory, for the
    /// restarted server to re-attach to.
    Detached,
}

/// Why a running job is to be stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopRequest {
    /// Its owner cancelled it.
    Cancel,
    /// The service is stopping.
    Shutdown,
}

/// What the worker learns from, and tells, a running job.
pub trait JobEvents {
    /// The child reported progress.
    fn progress(&self, stage: &str, fraction: f64);
    /// Whether the job should stop, and why.
    fn stop_requested(&self) -> Option<StopRequest>;
    /// The job now runs outside the server, in Slurm, as job `slurm_job_id`: recorded, so
    /// that a restarted server re-attaches to it. An error when it could not be recorded.
    ///
    /// # Errors
    /// When the id could not be stored.
    fn submitted(&self, slurm_job_id: &str) -> Result<(), String>;
}

/// Limits and identity of an executor, for `/readyz` and `/metrics`.
#[derive(Debug, Clone, Serialize)]
pub struct ExecutorInfo {
    /// `"local-process"` or `"slurm"`.
    pub kind: &'static str,
    /// Each job's address-space limit in bytes (`null`: none).
    pub job_memory_bytes: Option<u64>,
    /// Threads each job's analysis uses.
    pub job_threads: usize,
}

/// Runs jobs somewhere other than the server's own process.
pub trait Executor: Send + Sync + std::fmt::Debug {
    /// Runs one job to its end, blocking the calling worker thread. `attach` is the Slurm job
    /// it was submitted as before a restart, to follow instead of starting the job again.
    fn execute(
        &self,
        input: &JobInput,
        attach: Option<&str>,
        events: &dyn JobEvents,
    ) -> ExecOutcome;
    /// What `/readyz` and `/metrics` show.
    fn info(&self) -> ExecutorInfo;
}

/// Each job in a child process of the server's own binary (`ttt job run DIR`).
#[derive(Debug, Clone)]
pub struct LocalProcess {
    /// The `ttt` binary.
    pub program: PathBuf,
    /// Where job directories are made (`DATA/jobs`).
    pub jobs_dir: PathBuf,
    /// The address-space limit of each child, bytes.
    pub memory_bytes: Option<u64>,
    /// Threads of each child's analysis.
    pub threads: usize,
}

/// Removes the job directories under `jobs_dir` a previous run left behind (no job runs at
/// start-up, for either executor), except those of the jobs in `keep` (they run on in Slurm):
/// only directories named by a job id, since `--job-dir` may be a directory that holds other
/// things too. Returns how many.
///
/// # Errors
/// When the directory cannot be listed or cleared.
pub fn sweep_job_dirs(jobs_dir: &Path, keep: &[i64]) -> std::io::Result<usize> {
    let mut removed = 0;
    match std::fs::read_dir(jobs_dir) {
        Ok(entries) => {
            for entry in entries {
                let entry = entry?;
                let name = entry.file_name();
                let job = name
                    .to_str()
                    .filter(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
                    .and_then(|n| n.parse::<i64>().ok());
                let stale = job.is_some_and(|j| !keep.contains(&j));
                if stale && entry.file_type()?.is_dir() {
                    std::fs::remove_dir_all(entry.path())?;
                    removed += 1;
                }
            }
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    Ok(removed)
}

impl LocalProcess {
    fn spawn(&self, dir: &Path, step: JobStep) -> std::io::Result<Child> {
        let mut command = Command::new(&self.program);
        command
            .arg("job")
            .arg("run")
            .arg(dir)
            .arg("--threads")
            .arg(self.threads.to_string())
            .args(step.args())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .env_remove("RUST_LOG");
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::process::CommandExt;
            let limit = self.memory_bytes;
            // SAFETY: only async-signal-safe calls (setrlimit, prctl, getppid) run between
            // fork and exec, on values computed before the fork.
            let parent = std::process::id() as libc::pid_t;
            unsafe {
                command.pre_exec(move || {
                    if let Some(bytes) = limit {
                        let rlim = libc::rlimit {
                            rlim_cur: bytes as libc::rlim_t,
                            rlim_max: bytes as libc::rlim_t,
                        };
                        if libc::setrlimit(libc::RLIMIT_AS, &rlim) != 0 {
                            return Err(std::io::Error::last_os_error());
                        }
                    }
                    // The child must not outlive a server killed with SIGKILL: its job is
                    // queued again at the next start.
                    if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    if libc::getppid() != parent {
                        libc::_exit(1);
                    }
                    Ok(())
                });
            }
        }
        command.spawn()
    }

    /// The job in one child, or split over its tasks' children one after another and a
    /// combining one.
    fn run_in(&self, dir: &Path, input: &JobInput, events: &dyn JobEvents) -> ExecOutcome {
        if let Err(e) = write_input(dir, input) {
            return ExecOutcome::Failed(format!("preparing the job's directory: {e:#}"));
        }
        let tasks = JobSpec::from_json(&input.spec).map_or(1, |s| s.split());
        let ended = if tasks <= 1 {
            self.run_step(dir, input, JobStep::Whole, events)
        } else {
            (0..tasks)
                .try_for_each(|task| {
                    let events = Prefixed::new(events, format!("task {} of {tasks}: ", task + 1));
                    self.run_step(dir, input, JobStep::Task { task, tasks }, &events)
                        .map(drop)
                })
                .and_then(|()| {
                    let events = Prefixed::new(events, "combining: ".into());
                    self.run_step(dir, input, JobStep::Combine { tasks }, &events)
                })
        };
        match ended {
            Ok(timings) => succeeded(dir, &timings),
            Err(outcome) => outcome,
        }
    }

    /// One child running `step`: its timings once it succeeded, else how the job ends.
    fn run_step(
        &self,
        dir: &Path,
        input: &JobInput,
        step: JobStep,
        events: &dyn JobEvents,
    ) -> Result<serde_json::Value, ExecOutcome> {
        let mut child = match self.spawn(dir, step) {
            Ok(c) => c,
            Err(e) => {
                return Err(ExecOutcome::Failed(format!(
                    "starting the analysis process failed: {e}"
                )));
            }
        };
        let (lines, messages) = mpsc::channel();
        let stdout = child.stdout.take().map(|out| {
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines() {
                    let Ok(line) = line else { break };
                    if lines.send(line).is_err() {
                        break;
                    }
                }
            })
        });
        let stderr = child
            .stderr
            .take()
            .map(|err| std::thread::spawn(move || tail(err)));
        let mut last: Option<ChildMessage> = None;
        let mut stopped = None;
        let status = loop {
            match messages.recv_timeout(POLL) {
                Ok(line) => match serde_json::from_str::<ChildMessage>(&line) {
                    Ok(ChildMessage::Progress { stage, fraction }) => {
                        events.progress(&stage, fraction);
                    }
                    Ok(message) => last = Some(message),
                    Err(_) => tracing::debug!(job = input.job, %line, "unexpected child output"),
                },
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    // stdout closed: the child is exiting; wait for it (or for a stop).
                    match child.try_wait() {
                        Ok(Some(status)) => break Ok(status),
                        Ok(None) => std::thread::sleep(POLL),
                        Err(e) => break Err(e),
                    }
                }
            }
            if stopped.is_none()
                && let Some(request) = events.stop_requested()
            {
                stopped = Some(request);
                break terminate(&mut child);
            }
        };
        if let Some(t) = stdout {
            let _ = t.join();
        }
        // Messages written just before the end (the verdict line).
        while let Ok(line) = messages.try_recv() {
            if let Ok(message) = serde_json::from_str::<ChildMessage>(&line)
                && !matches!(message, ChildMessage::Progress { .. })
            {
                last = Some(message);
            }
        }
        let stderr = stderr.and_then(|t| t.join().ok()).unwrap_or_default();
        match stopped {
            Some(StopRequest::Cancel) => return Err(ExecOutcome::Cancelled),
            Some(StopRequest::Shutdown) => return Err(ExecOutcome::Interrupted),
            None => {}
        }
        let status = status
            .map_err(|e| ExecOutcome::Failed(format!("waiting for the analysis process: {e}")))?;
        match last {
            Some(ChildMessage::Succeeded { timings }) if status.success() => Ok(timings),
            Some(ChildMessage::Failed { error }) => Err(ExecOutcome::Failed(error)),
            _ => Err(ExecOutcome::Failed(abnormal_end(
                status,
                &stderr,
                self.memory_bytes,
            ))),
        }
    }
}

/// A job's events with every stage prefixed (`task 2 of 3: proto_haloes`).
pub(super) struct Prefixed<'a> {
    inner: &'a dyn JobEvents,
    prefix: String,
}

impl<'a> Prefixed<'a> {
    pub(super) fn new(inner: &'a dyn JobEvents, prefix: String) -> Self {
        Self { inner, prefix }
    }
}

impl JobEvents for Prefixed<'_> {
    fn progress(&self, stage: &str, fraction: f64) {
        self.inner
            .progress(&format!("{}{stage}", self.prefix), fraction);
    }

    fn stop_requested(&self) -> Option<StopRequest> {
        self.inner.stop_requested()
    }

    fn submitted(&self, slurm_job_id: &str) -> Result<(), String> {
        self.inner.submitted(slurm_job_id)
    }
}

/// Runs `run` on job `job`'s directory under `jobs_dir`, then removes the directory, however
/// the job ended, unless it runs on without the server ([`ExecOutcome::Detached`]).
pub(super) fn in_job_dir(
    jobs_dir: &Path,
    job: i64,
    run: impl FnOnce(&Path) -> ExecOutcome,
) -> ExecOutcome {
    let dir = jobs_dir.join(job.to_string());
    let outcome = run(&dir);
    if outcome == ExecOutcome::Detached {
        return outcome;
    }
    if let Err(e) = std::fs::remove_dir_all(&dir)
        && e.kind() != std::io::ErrorKind::NotFound
    {
        tracing::warn!(job, error = %e, "removing the job's directory failed");
    }
    outcome
}

/// A child's success: the document it wrote into `dir`, with its `timings`.
pub(super) fn succeeded(dir: &Path, timings: &serde_json::Value) -> ExecOutcome {
    match std::fs::read_to_string(dir.join(RESULT_FILE)) {
        Ok(document) => ExecOutcome::Succeeded {
            document,
            timings: timings.to_string(),
        },
        Err(e) => ExecOutcome::Failed(format!(
            "the analysis process wrote no result document: {e}"
        )),
    }
}

impl Executor for LocalProcess {
    /// A local child never outlives the server, so there is nothing to attach to: a job left
    /// in Slurm by a server that now runs jobs locally runs again here.
    fn execute(
        &self,
        input: &JobInput,
        attach: Option<&str>,
        events: &dyn JobEvents,
    ) -> ExecOutcome {
        if let Some(slurm_job) = attach {
            tracing::warn!(
                job = input.job,
                slurm_job,
                "not re-attaching to a Slurm job: this server runs jobs locally"
            );
        }
        in_job_dir(&self.jobs_dir, input.job, |dir| {
            self.run_in(dir, input, events)
        })
    }

    fn info(&self) -> ExecutorInfo {
        ExecutorInfo {
            kind: "local-process",
            job_memory_bytes: self.memory_bytes,
            job_threads: self.threads,
        }
    }
}

pub(super) fn write_input(dir: &Path, input: &JobInput) -> anyhow::Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let text = serde_json::to_vec(input)?;
    std::fs::write(dir.join(INPUT_FILE), text).context("writing the job's inputs")?;
    Ok(())
}

/// SIGTERM, then SIGKILL if the child is still there after [`KILL_GRACE`]; waits for it.
fn terminate(child: &mut Child) -> std::io::Result<std::process::ExitStatus> {
    #[cfg(unix)]
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: kill(2) on our own child's pid, which is not reaped yet.
        unsafe {
            libc::kill(pid, libc::SIGTERM);
        }
        let deadline = Instant::now() + KILL_GRACE;
        while Instant::now() < deadline {
            if let Some(status) = child.try_wait()? {
                return Ok(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    child.kill()?;
    child.wait()
}

/// The last [`STDERR_TAIL_BYTES`] of a stream, read to its end.
pub(super) fn tail(mut stream: impl Read) -> String {
    let mut kept: Vec<u8> = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                kept.extend_from_slice(&buf[..n]);
                if kept.len() > 2 * STDERR_TAIL_BYTES {
                    kept.drain(..kept.len() - STDERR_TAIL_BYTES);
                }
            }
        }
    }
    if kept.len() > STDERR_TAIL_BYTES {
        kept.drain(..kept.len() - STDERR_TAIL_BYTES);
    }
    String::from_utf8_lossy(&kept).into_owned()
}

/// Words a user can act on for a child that ended without a verdict.
fn abnormal_end(status: std::process::ExitStatus, stderr: &str, memory: Option<u64>) -> String {
    let allocation_failed = stderr.contains("memory allocation of");
    if allocation_failed {
        return match memory {
            Some(bytes) => format!(
                "the analysis needed more than its {} memory limit (the server's --job-memory)",
                format_bytes(bytes)
            ),
            None => "the analysis needed more memory than the machine could give it".into(),
        };
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        if let Some(signal) = status.signal() {
            let name = signal_name(signal);
            let hint = if signal == libc::SIGKILL {
                ": by an administrator, or by the system when the machine ran out of memory"
            } else {
                ""
            };
            return format!("the analysis process was killed by signal {signal} ({name}){hint}");
        }
    }
    let last = stderr
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim();
    match status.code() {
        Some(code) if last.is_empty() => {
            format!("the analysis process exited with status {code}")
        }
        Some(code) => format!("the analysis process exited with status {code}: {last}"),
        None => "the analysis process ended abnormally".into(),
    }
}

#[cfg(unix)]
fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGABRT => "SIGABRT",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGTERM => "SIGTERM",
        libc::SIGBUS => "SIGBUS",
        libc::SIGILL => "SIGILL",
        libc::SIGFPE => "SIGFPE",
        libc::SIGINT => "SIGINT",
        libc::SIGXCPU => "SIGXCPU",
        _ => "a signal",
    }
}

/// `6.0 GiB`, `512 MiB`.
pub fn format_bytes(bytes: u64) -> String {
    const GIB: f64 = (1u64 << 30) as f64;
    const MIB: f64 = (1u64 << 20) as f64;
    let b = bytes as f64;
    if b >= GIB {
        format!("{:.1} GiB", b / GIB)
    } else {
        format!("{:.0} MiB", b / MIB)
    }
}

/// Parses `--job-memory`: a size as [`resources::parse_memory`] takes it, or `unlimited`.
///
/// # Errors
/// Anything else, and limits under 64 MiB (too small to start the analysis at all).
pub fn parse_memory(text: &str) -> Result<Option<u64>, String> {
    if text.trim().eq_ignore_ascii_case("unlimited") {
        return Ok(None);
    }
    resources::parse_memory(text).map(Some)
}

/// The memory this process may use: the physical memory, or the cgroup's limit when lower.
pub fn machine_memory() -> Option<u64> {
    // SAFETY: sysconf has no preconditions.
    let (pages, page) = unsafe {
        (
            libc::sysconf(libc::_SC_PHYS_PAGES),
            libc::sysconf(libc::_SC_PAGESIZE),
        )
    };
    let physical = (pages > 0 && page > 0).then(|| pages as u64 * page as u64);
    let cgroup = std::fs::read_to_string("/sys/fs/cgroup/memory.max")
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok());
    match (physical, cgroup) {
        (Some(p), Some(c)) => Some(p.min(c)),
        (p, c) => p.or(c),
    }
}

// ---- The child's side ----

/// Progress written to stdout as [`ChildMessage::Progress`] lines, a new stage at once and the
/// same stage at most every [`CHILD_PROGRESS_INTERVAL`].
struct StdoutProgress {
    last: Mutex<Option<(Instant, String)>>,
}

impl Progress for StdoutProgress {
    fn report(&self, stage: &str, fraction: f64) {
        let Ok(mut last) = self.last.lock() else {
            return;
        };
        let due = match &*last {
            None => true,
            Some((_, s)) if s != stage => true,
            Some((at, _)) => at.elapsed() >= CHILD_PROGRESS_INTERVAL,
        };
        if due {
            *last = Some((Instant::now(), stage.to_string()));
            emit(&ChildMessage::Progress {
                stage: stage.to_string(),
                fraction,
            });
        }
    }

    fn is_cancelled(&self) -> bool {
        // The server stops a child by signal.
        false
    }
}

fn emit(message: &ChildMessage) {
    if let Ok(line) = serde_json::to_string(message) {
        let mut out = std::io::stdout().lock();
        // The server gone (a closed pipe) ends the child by PR_SET_PDEATHSIG anyway.
        let _ = writeln!(out, "{line}").and_then(|()| out.flush());
    }
}

/// `ttt job run DIR`: runs the job in `DIR/input.json`, writes `DIR/result.json`, and says how
/// it ended on stdout. Not for people: the server starts it.
///
/// # Errors
/// When the job fails (after its [`ChildMessage::Failed`] line).
pub fn run_child(dir: &Path, threads: Option<usize>, step: JobStep) -> anyhow::Result<()> {
    if let Some(n) = threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("starting the analysis threads")?;
    }
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| analyse_dir(dir, step)))
        .unwrap_or_else(|panic| {
            let msg = panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            Err(anyhow::anyhow!("the analysis panicked: {msg}"))
        });
    match outcome {
        Ok(timings) => {
            emit(&ChildMessage::Succeeded { timings });
            Ok(())
        }
        Err(e) => {
            let error = format!("{e:#}");
            emit(&ChildMessage::Failed {
                error: error.clone(),
            });
            Err(anyhow::anyhow!(error))
        }
    }
}

fn analyse_dir(dir: &Path, step: JobStep) -> anyhow::Result<serde_json::Value> {
    let text = std::fs::read_to_string(dir.join(INPUT_FILE))
        .with_context(|| format!("reading {}", dir.join(INPUT_FILE).display()))?;
    let input: JobInput = serde_json::from_str(&text).context("the job's inputs")?;
    let progress = StdoutProgress {
        last: Mutex::new(None),
    };
    analyse(&input, step, dir, &progress)
}

/// Writes `bytes` to `dir/name` whole or not at all (a rename of a partial file).
fn write_whole(dir: &Path, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
    let partial = dir.join(format!("{name}.partial"));
    std::fs::write(&partial, bytes).with_context(|| format!("writing {name}"))?;
    std::fs::rename(&partial, dir.join(name)).with_context(|| format!("writing {name}"))?;
    Ok(())
}

/// The records task `task` of `tasks` wrote, checked to be those of its haloes.
fn read_records(
    dir: &Path,
    task: u32,
    tasks: u32,
    n_haloes: usize,
) -> anyhow::Result<Vec<PerHaloRecord>> {
    let name = records_file(task);
    let bytes = std::fs::read(dir.join(&name))
        .with_context(|| format!("task {task} of {tasks} left no records ({name})"))?;
    let records: Vec<PerHaloRecord> =
        serde_json::from_slice(&bytes).with_context(|| format!("reading {name}"))?;
    let range = task_range(n_haloes, task, tasks);
    let indices: Vec<usize> = records.iter().map(|r| r.index).collect();
    if indices != range.clone().collect::<Vec<_>>() {
        anyhow::bail!(
            "{name} holds the records of other haloes than task {task}'s {range:?} of {n_haloes}"
        );
    }
    Ok(records)
}

/// One step of a job from its resolved inputs, its output written into `dir`: the whole
/// analysis's document ([`RESULT_FILE`]), one task's per-halo records
/// ([`records_file`]), or the document combined from every task's records. The timings.
///
/// # Errors
/// Unreadable inputs, a spec the inputs do not fit, and the analysis's own refusals.
pub fn analyse(
    input: &JobInput,
    step: JobStep,
    dir: &Path,
    progress: &dyn Progress,
) -> anyhow::Result<serde_json::Value> {
    let started = Instant::now();
    let metadata = &input.metadata;
    let mut spec = JobSpec::from_json(&input.spec).map_err(|e| anyhow::anyhow!("spec: {e}"))?;
    if spec.cosmology.is_none() {
        spec.cosmology = metadata.cosmology;
    }
    if spec.lagrangian == LagrangianSpec::default() {
        spec.lagrangian = metadata.lagrangian.clone();
    }
    // In-place files must be what was registered; uploaded ones cannot change.
    for stored in input.snapshots.iter().chain(&input.catalogue) {
        for (path, expected) in stored.parts.iter().zip(&stored.expected) {
            if let Some(expected) = expected {
                check_unchanged(path, expected).map_err(anyhow::Error::msg)?;
            }
        }
    }
    let labelled = |stored: &StoredLabel| Labelled {
        label: stored.label.clone(),
        files: Files::Parts {
            parts: stored.parts.clone(),
            sha256: stored.sha256.clone(),
        },
    };
    let snapshots: Vec<Labelled> = input.snapshots.iter().map(labelled).collect();
    let catalogues: Vec<Labelled> = input.catalogue.iter().map(labelled).collect();
    let set = InputSet {
        snapshots: &snapshots,
        catalogues: &catalogues,
        particle_type: PARTICLE_TYPE,
        units: &|_| Ok(metadata.units),
    };
    let Inputs {
        snapshots,
        mut context,
        read_s,
        hash_s,
    } = crate::inputs::load(&set, progress)?;
    context.softening = metadata.softening;
    context.spectrum = metadata
        .spectrum
        .map(|p| ttt_core::spectrum::PowerSpectrum::normalized(p.transfer, p.gamma, p.n, p.sigma8))
        .transpose()
        .map_err(|e| anyhow::anyhow!("the simulation's spectrum: {e}"))?;
    let analysing = Instant::now();
    let document = |result: &ttt_core::analysis::AnalysisResult| -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(result)? + "\n";
        write_whole(dir, RESULT_FILE, text.as_bytes())
    };
    match step {
        JobStep::Whole => document(&run(&snapshots, &spec, &context, progress)?)?,
        JobStep::Task { task, tasks } => {
            let prepared = prepare(&snapshots, &spec, &context, progress)?;
            let range = task_range(prepared.n_haloes(), task, tasks);
            let records = per_halo(&prepared, range, progress)?;
            write_whole(dir, &records_file(task), &serde_json::to_vec(&records)?)?;
        }
        JobStep::Combine { tasks } => {
            let prepared = prepare(&snapshots, &spec, &context, progress)?;
            let n = prepared.n_haloes();
            let mut records = Vec::with_capacity(n);
            for task in 0..tasks {
                records.extend(read_records(dir, task, tasks, n)?);
            }
            document(&combine(&prepared, &records, progress)?)?;
        }
    }
    // The particles are read as the analysis goes; their reading is counted as reading.
    let particles_s = snapshots.read_seconds();
    let timings = serde_json::json!({
        "read_s": read_s + hash_s + particles_s,
        "analysis_s": analysing.elapsed().as_secs_f64() - particles_s,
        "total_s": started.elapsed().as_secs_f64(),
    });
    Ok(timings)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_sizes_parse_in_powers_of_1024() {
        assert_eq!(parse_memory("6GiB"), Ok(Some(6 << 30)));
        assert_eq!(parse_memory("512M"), Ok(Some(512 << 20)));
        assert_eq!(parse_memory("1.5g"), Ok(Some(3 << 29)));
        assert_eq!(parse_memory("unlimited"), Ok(None));
        assert_eq!(parse_memory("134217728"), Ok(Some(128 << 20)));
        assert!(parse_memory("1M").is_err());
        assert!(parse_memory("lots").is_err());
        assert!(parse_memory("6 parsecs").is_err());
        assert!(parse_memory("1e30G").is_err());
    }

    #[test]
    fn sizes_print_as_a_user_reads_them() {
        assert_eq!(format_bytes(6 << 30), "6.0 GiB");
        assert_eq!(format_bytes(512 << 20), "512 MiB");
    }

    #[cfg(unix)]
    #[test]
    fn abnormal_ends_are_explained() {
        use std::os::unix::process::ExitStatusExt;
        let abort = std::process::ExitStatus::from_raw(libc::SIGABRT);
        assert_eq!(
            abnormal_end(
                abort,
                "memory allocation of 83599450549297536 bytes failed\n",
                Some(6 << 30)
            ),
            "the analysis needed more than its 6.0 GiB memory limit (the server's --job-memory)"
        );
        let killed = std::process::ExitStatus::from_raw(libc::SIGKILL);
        assert!(
            abnormal_end(killed, "", None)
                .starts_with("the analysis process was killed by signal 9 (SIGKILL): ")
        );
        let exited = std::process::ExitStatus::from_raw(3 << 8);
        assert_eq!(
            abnormal_end(exited, "a\nlast words\n\n", None),
            "the analysis process exited with status 3: last words"
        );
    }
}
