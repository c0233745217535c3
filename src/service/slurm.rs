//! Slurm's side of a cluster executor: submitting a batch script (`sbatch --parsable`), asking
//! for a job's state (`scontrol show job`), cancelling it (`scancel`), and turning what Slurm
//! says into words a user can act on.
//!
//! Everything here speaks to Slurm through its command-line tools, as a user at a login node
//! would, so the server needs no Slurm library and no database access on the compute nodes.
//! Parsing is kept apart from running the commands ([`parse_sbatch`], [`parse_job`],
//! [`sbatch_refusal`]) and is tested on Slurm's own output, live, against a single-node
//! cluster the tests start.
//!
//! Without accounting (`AccountingStorageType=accounting_storage/none`, common on small
//! clusters) a finished job stays visible to `scontrol` only for `MinJobAge` (300 s by
//! default); [`Slurm::job`] returns `None` after that, and the caller decides from what the job
//! left in its directory.

use std::ffi::OsString;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use ttt_core::analysis::resources::{self, Request};
use ttt_core::analysis::spec::JobSpec;

use super::executor::{
    ChildMessage, ExecOutcome, Executor, ExecutorInfo, JobEvents, JobInput, StopRequest,
    format_bytes, in_job_dir, succeeded, tail, write_input,
};

/// A job's state as Slurm names it (`JobState` of `scontrol show job`, `%T` of `squeue`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SlurmState {
    /// Waiting for resources or priority.
    Pending,
    /// Nodes are being readied.
    Configuring,
    /// Running.
    Running,
    /// Finished, its processes being cleaned up.
    Completing,
    /// Suspended by an administrator.
    Suspended,
    /// Exited with code 0.
    Completed,
    /// Cancelled (`scancel`).
    Cancelled,
    /// Exited with a non-zero code or a signal.
    Failed,
    /// Reached its time limit.
    Timeout,
    /// Ran out of the memory it was given.
    OutOfMemory,
    /// A node it ran on failed.
    NodeFail,
    /// Preempted by a higher-priority job.
    Preempted,
    /// Its nodes could not be booted.
    BootFail,
    /// Reached its deadline before it could run.
    Deadline,
    /// A state this code does not know (kept as Slurm wrote it).
    Other(String),
}

impl SlurmState {
    /// The state Slurm names `name` (case as Slurm writes it; a trailing `+`, which `squeue`
    /// adds to some states, is ignored).
    pub fn parse(name: &str) -> Self {
        match name.trim_end_matches('+') {
            "PENDING" => Self::Pending,
            "CONFIGURING" => Self::Configuring,
            "RUNNING" => Self::Running,
            "COMPLETING" => Self::Completing,
            "SUSPENDED" => Self::Suspended,
            "COMPLETED" => Self::Completed,
            "CANCELLED" => Self::Cancelled,
            "FAILED" => Self::Failed,
            "TIMEOUT" => Self::Timeout,
            "OUT_OF_MEMORY" => Self::OutOfMemory,
            "NODE_FAIL" => Self::NodeFail,
            "PREEMPTED" => Self::Preempted,
            "BOOT_FAIL" => Self::BootFail,
            "DEADLINE" => Self::Deadline,
            other => Self::Other(other.to_string()),
        }
    }

    /// Whether the job will not run (any more): every state after the batch script ended, or
    /// that ends it. `Completing` is not final: the result may still be being written.
    pub fn is_final(&self) -> bool {
        !matches!(
            self,
            Self::Pending | Self::Configuring | Self::Running | Self::Completing | Self::Suspended
        )
    }

    /// Whether the job is still waiting to start.
    pub fn is_waiting(&self) -> bool {
        matches!(self, Self::Pending | Self::Configuring)
    }
}

/// What `scontrol show job` says of one job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JobRecord {
    /// Its state.
    pub state: SlurmState,
    /// Why it waits (`Priority`, `Resources`, …), or why it ended; `None` for Slurm's `None`.
    pub reason: Option<String>,
    /// The batch script's exit code and the signal that ended it (`ExitCode=code:signal`).
    pub exit: Option<(i32, i32)>,
}

impl JobRecord {
    /// Why the job failed, in words its owner can act on; `None` for a job that completed or
    /// has not ended.
    pub fn failure(&self) -> Option<String> {
        let reason = self
            .reason
            .as_deref()
            .map(|r| format!(" (Slurm's reason: {r})"))
            .unwrap_or_default();
        let message = match &self.state {
            SlurmState::Timeout => format!(
                "the job reached its Slurm time limit{reason}: submit it again with a longer \
                 time limit"
            ),
            SlurmState::OutOfMemory => format!(
                "the job ran out of the memory Slurm gave it{reason}: submit it again asking \
                 for more memory"
            ),
            SlurmState::NodeFail => {
                format!("a compute node the job ran on failed{reason}: submit it again")
            }
            SlurmState::BootFail => {
                format!("Slurm could not boot the job's nodes{reason}: submit it again")
            }
            SlurmState::Preempted => {
                format!("Slurm preempted the job for another{reason}: submit it again")
            }
            SlurmState::Deadline => format!("the job reached its Slurm deadline{reason}"),
            SlurmState::Cancelled => {
                format!("the job was cancelled in Slurm, outside the service{reason}")
            }
            SlurmState::Failed => match self.exit {
                Some((code, 0)) => format!("the analysis process exited with code {code}"),
                Some((_, signal)) => format!("the analysis process was killed by signal {signal}"),
                None => format!("the job failed in Slurm{reason}"),
            },
            SlurmState::Other(name) => format!("the job ended in Slurm state {name}{reason}"),
            _ => return None,
        };
        Some(message)
    }
}

/// The job id `sbatch --parsable` printed (`id` or `id;cluster`).
///
/// # Errors
/// Output that is not a job id, quoted.
pub fn parse_sbatch(stdout: &str) -> Result<u64, String> {
    let line = stdout.trim();
    let id = line.split(';').next().unwrap_or_default();
    id.parse::<u64>()
        .ok()
        .filter(|&id| id > 0)
        .ok_or_else(|| format!("sbatch printed {line:?}, not a job id"))
}

/// Slurm's own words for a refused submission: its `sbatch: error:` lines, joined, or the
/// whole of stderr when it has none.
pub fn sbatch_refusal(stderr: &str) -> String {
    let errors: Vec<&str> = stderr
        .lines()
        .filter_map(|l| l.trim().strip_prefix("sbatch: error:"))
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    if errors.is_empty() {
        stderr.trim().to_string()
    } else {
        errors.join("; ")
    }
}

/// The record of the first job in `scontrol show job` output: its `Key=Value` fields, split
/// on white space (a value with spaces, such as a command line, is only ever after the fields
/// read here). `None` when there is no `JobState`.
pub fn parse_job(text: &str) -> Option<JobRecord> {
    let field = |key: &str| {
        text.split_whitespace()
            .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
    };
    let state = SlurmState::parse(field("JobState")?);
    let reason = field("Reason")
        .filter(|r| *r != "None" && *r != "(null)")
        .map(str::to_string);
    let exit = field("ExitCode").and_then(|e| {
        let (code, signal) = e.split_once(':')?;
        Some((code.parse().ok()?, signal.parse().ok()?))
    });
    Some(JobRecord {
        state,
        reason,
        exit,
    })
}

/// Why a Slurm command could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SlurmError {
    /// The command could not be started (not installed, not on `PATH`).
    #[error("running {command}: {source}")]
    Spawn {
        /// The command.
        command: String,
        /// Why.
        source: std::io::Error,
    },
    /// `sbatch` refused the job; Slurm's words.
    #[error("Slurm refused the job: {0}")]
    Refused(String),
    /// A command failed or printed what it should not.
    #[error("{command}: {detail}")]
    Failed {
        /// The command.
        command: String,
        /// What it said.
        detail: String,
    },
}

/// The Slurm commands as the service runs them: each with the same environment (`SLURM_CONF`
/// when given) and the submission options of `ttt serve` (`--slurm-partition`, `--slurm-arg`).
#[derive(Debug, Clone, Default)]
pub struct Slurm {
    /// `slurm.conf` to use instead of the system's (`SLURM_CONF`).
    pub conf: Option<PathBuf>,
    /// The partition to submit to (`--partition`), else Slurm's default.
    pub partition: Option<String>,
    /// Further `sbatch` options, each one argument (`--account=astro`, `--qos=long`).
    pub extra_args: Vec<String>,
}

impl Slurm {
    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        if let Some(conf) = &self.conf {
            c.env("SLURM_CONF", conf);
        }
        c
    }

    fn run(&self, mut command: Command) -> Result<Output, SlurmError> {
        let name = format!("{:?}", command.get_program());
        command.output().map_err(|source| SlurmError::Spawn {
            command: name,
            source,
        })
    }

    /// Submits `script` (run from `dir`, its output to `dir/slurm-out.txt`) with these
    /// `options` (`--mem=…`, `--time=…`) after the service's own; returns the job id.
    ///
    /// # Errors
    /// [`SlurmError::Refused`] with Slurm's words when `sbatch` refuses the job;
    /// [`SlurmError::Spawn`] without `sbatch`.
    pub fn submit(&self, script: &Path, dir: &Path, options: &[String]) -> Result<u64, SlurmError> {
        let mut c = self.command("sbatch");
        c.arg("--parsable")
            .arg("--chdir")
            .arg(dir)
            .arg("--output")
            .arg(dir.join("slurm-out.txt"));
        if let Some(p) = &self.partition {
            c.arg(format!("--partition={p}"));
        }
        c.args(self.extra_args.iter().map(OsString::from));
        c.args(options).arg(script);
        let out = self.run(c)?;
        if !out.status.success() {
            return Err(SlurmError::Refused(sbatch_refusal(
                &String::from_utf8_lossy(&out.stderr),
            )));
        }
        parse_sbatch(&String::from_utf8_lossy(&out.stdout)).map_err(|detail| SlurmError::Failed {
            command: "sbatch".into(),
            detail,
        })
    }

    /// What Slurm says of job `id`, or `None` when it no longer knows it (a finished job past
    /// `MinJobAge` without accounting, or an id it never had).
    ///
    /// # Errors
    /// [`SlurmError::Spawn`] without `scontrol`; [`SlurmError::Failed`] when it fails for
    /// another reason than an unknown job.
    pub fn job(&self, id: u64) -> Result<Option<JobRecord>, SlurmError> {
        let mut c = self.command("scontrol");
        c.args(["show", "job", &id.to_string()]);
        let out = self.run(c)?;
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        if !out.status.success() {
            if stderr.contains("Invalid job id") {
                return Ok(None);
            }
            return Err(SlurmError::Failed {
                command: format!("scontrol show job {id}"),
                detail: stderr.trim().to_string(),
            });
        }
        Ok(parse_job(&stdout))
    }

    /// Asks Slurm to cancel job `id` (a job that has already ended is no error).
    ///
    /// # Errors
    /// [`SlurmError::Spawn`] without `scancel`; [`SlurmError::Failed`] when it refuses.
    pub fn cancel(&self, id: u64) -> Result<(), SlurmError> {
        let mut c = self.command("scancel");
        c.arg(id.to_string());
        let out = self.run(c)?;
        let stderr = String::from_utf8_lossy(&out.stderr);
        if out.status.success() || stderr.contains("already completing or completed") {
            Ok(())
        } else {
            Err(SlurmError::Failed {
                command: format!("scancel {id}"),
                detail: stderr.trim().to_string(),
            })
        }
    }
}

/// How often a running Slurm job's state and output are looked at.
const POLL: Duration = Duration::from_millis(500);
/// How long `scontrol` may keep failing before the job is given up as lost.
const LOST_AFTER: Duration = Duration::from_secs(120);
/// How long a cancelled job may take to leave Slurm's running states.
const CANCEL_WAIT: Duration = Duration::from_secs(30);
/// The batch script's output (the child's JSON lines and its stderr) in the job directory.
pub const OUTPUT_FILE: &str = "slurm-out.txt";

/// Each job as a Slurm batch job running `ttt job run DIR`, the local executor's entry point,
/// on a compute node. The job directory (`--job-dir`, on a filesystem the nodes share) holds
/// `input.json`, the batch script `run.sh`, the child's output and finally `result.json`; the
/// server reads progress and the result from there, so the nodes need neither the database
/// nor a network path to the server.
#[derive(Debug, Clone)]
pub struct SlurmExecutor {
    /// How to reach Slurm, and the submission options.
    pub slurm: Slurm,
    /// The `ttt` binary (the same path on the nodes).
    pub program: PathBuf,
    /// Where job directories are made.
    pub jobs_dir: PathBuf,
    /// Memory each job asks for (`--mem`) unless its spec says, bytes; `None`: the estimate
    /// from the job's size.
    pub memory_bytes: Option<u64>,
    /// CPUs each job asks for (`--cpus-per-task`) and its analysis' threads, unless its spec
    /// says.
    pub threads: usize,
}

/// `--mem`, `--cpus-per-task` and `--time` in words: `3.6 GiB, 2 CPUs, 0-00:11:22`.
fn describe(request: &Request) -> String {
    format!(
        "{}, {} CPUs, {}",
        format_bytes(request.memory_bytes),
        request.cpus,
        resources::format_time(request.time_seconds)
    )
}

/// `text` quoted for `sh`.
fn shell_quote(text: &str) -> String {
    format!("'{}'", text.replace('\'', "'\\''"))
}

/// The complete lines added to `path` since `offset` (which moves past them).
fn new_lines(path: &Path, offset: &mut u64) -> Vec<String> {
    let Ok(mut f) = std::fs::File::open(path) else {
        return Vec::new();
    };
    let mut buf = Vec::new();
    if f.seek(SeekFrom::Start(*offset)).is_err() || f.read_to_end(&mut buf).is_err() {
        return Vec::new();
    }
    let Some(end) = buf.iter().rposition(|&b| b == b'\n') else {
        return Vec::new();
    };
    *offset += end as u64 + 1;
    String::from_utf8_lossy(&buf[..end])
        .lines()
        .map(str::to_string)
        .collect()
}

/// The Slurm jobs of one service job: the job that writes the document and, for a split job,
/// the job array of its tasks that it depends on. Stored as `"combine"` or `"array,combine"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Submission {
    /// The job array of the per-halo tasks, for a split job.
    pub array: Option<u64>,
    /// The job that writes the document (the whole analysis, or the combine step).
    pub main: u64,
}

impl Submission {
    /// The ids as stored and shown (`squeue -j` takes the list as it is).
    pub fn text(&self) -> String {
        match self.array {
            Some(array) => format!("{array},{}", self.main),
            None => self.main.to_string(),
        }
    }

    /// The submission stored as `text`.
    ///
    /// # Errors
    /// Text that is not one or two job ids.
    pub fn parse(text: &str) -> Result<Self, String> {
        let id = |t: &str| t.trim().parse::<u64>().ok().filter(|&id| id > 0);
        let ids: Option<Vec<u64>> = text.split(',').map(id).collect();
        match ids.as_deref() {
            Some([main]) => Ok(Self {
                array: None,
                main: *main,
            }),
            Some([array, main]) => Ok(Self {
                array: Some(*array),
                main: *main,
            }),
            _ => Err(format!(
                "the recorded Slurm job id {text:?} is not one Slurm gives"
            )),
        }
    }

    /// Every job id, array first.
    pub fn ids(&self) -> Vec<u64> {
        self.array.into_iter().chain([self.main]).collect()
    }
}

/// Whether a pending job's reason says it will never start as asked: a request beyond its
/// partition's configuration or time limit, constraints no node meets, an account or QOS that
/// does not exist or whose per-job limits it exceeds, a dependency that failed. Slurm keeps
/// such jobs pending (unless `EnforcePartLimits` refused them at submission).
pub fn never_starts(reason: &str) -> bool {
    matches!(
        reason,
        "PartitionConfig"
            | "PartitionTimeLimit"
            | "BadConstraints"
            | "InvalidAccount"
            | "InvalidQOS"
            | "DependencyNeverSatisfied"
    ) || ((reason.starts_with("QOSMax") || reason.starts_with("AssocMax"))
        && reason.contains("PerJob"))
}

/// The output file of task `task` of a split job's array (`%a` of `sbatch --output`).
fn task_output(task: u32) -> String {
    format!("slurm-out-{task}.txt")
}

impl SlurmExecutor {
    fn run_in(
        &self,
        dir: &Path,
        input: &JobInput,
        attach: Option<&str>,
        events: &dyn JobEvents,
    ) -> ExecOutcome {
        let submission = match attach {
            Some(recorded) => match Submission::parse(recorded) {
                Ok(s) => {
                    tracing::info!(
                        job = input.job,
                        slurm_job = recorded,
                        "re-attached to Slurm"
                    );
                    s
                }
                Err(e) => return ExecOutcome::Failed(e),
            },
            None => match self.submit(dir, input, events) {
                Ok(s) => s,
                Err(outcome) => return outcome,
            },
        };
        let tasks = JobSpec::from_json(&input.spec).map_or(1, |s| s.split());
        self.follow(dir, input, submission, tasks, events)
    }

    fn cancel_all(&self, job: i64, ids: &[u64]) {
        for &id in ids {
            if let Err(e) = self.slurm.cancel(id) {
                tracing::warn!(job, slurm_job = id, error = %e, "scancel failed");
            }
        }
    }

    /// Writes the job's directory and submits its batch script (for a split job, the job array
    /// of its tasks first, and the combine step depending on it); Slurm's job ids, recorded.
    fn submit(
        &self,
        dir: &Path,
        input: &JobInput,
        events: &dyn JobEvents,
    ) -> Result<Submission, ExecOutcome> {
        if let Err(e) = write_input(dir, input) {
            return Err(ExecOutcome::Failed(format!(
                "preparing the job's directory: {e:#}"
            )));
        }
        let request = match self.request(input) {
            Ok(r) => r,
            Err(e) => return Err(ExecOutcome::Failed(format!("spec: resources: {e}"))),
        };
        let tasks = JobSpec::from_json(&input.spec).map_or(1, |s| s.split());
        let program = shell_quote(&self.program.display().to_string());
        let job_dir = shell_quote(&dir.display().to_string());
        let write_script = |name: &str, step: &str| -> Result<std::path::PathBuf, ExecOutcome> {
            let path = dir.join(name);
            let body = format!(
                "#!/bin/sh\n# Asked of Slurm: {}\nexec {program} job run {job_dir} --threads {}{step}\n",
                describe(&request),
                request.cpus
            );
            std::fs::write(&path, body)
                .map_err(|e| ExecOutcome::Failed(format!("writing the job's batch script: {e}")))?;
            Ok(path)
        };
        let options = vec![
            format!("--job-name=ttt-job-{}", input.job),
            format!("--cpus-per-task={}", request.cpus),
            format!("--mem={}M", request.memory_bytes.div_ceil(1 << 20)),
            format!("--time={}", resources::format_time(request.time_seconds)),
        ];
        let submitted = |script: &Path, options: &[String]| {
            self.slurm
                .submit(script, dir, options)
                .map_err(|e| ExecOutcome::Failed(e.to_string()))
        };
        let submission = if tasks > 1 {
            let task_script = write_script(
                "task.sh",
                &format!(" --task \"$SLURM_ARRAY_TASK_ID\" --tasks {tasks}"),
            )?;
            let script = write_script("run.sh", &format!(" --combine --tasks {tasks}"))?;
            let mut array_options = options.clone();
            array_options.extend([
                format!("--job-name=ttt-job-{}-tasks", input.job),
                format!("--array=0-{}", tasks - 1),
                format!("--output={}", dir.join("slurm-out-%a.txt").display()),
            ]);
            let array = submitted(&task_script, &array_options)?;
            let mut combine_options = options;
            combine_options.extend([
                format!("--dependency=afterok:{array}"),
                "--kill-on-invalid-dep=yes".to_string(),
            ]);
            let main = submitted(&script, &combine_options).inspect_err(|_| {
                self.cancel_all(input.job, &[array]);
            })?;
            Submission {
                array: Some(array),
                main,
            }
        } else {
            let script = write_script("run.sh", "")?;
            Submission {
                array: None,
                main: submitted(&script, &options)?,
            }
        };
        // Unrecorded, the Slurm jobs would run on unseen after a restart: they go.
        let text = submission.text();
        if let Err(e) = events.submitted(&text) {
            self.cancel_all(input.job, &submission.ids());
            return Err(ExecOutcome::Failed(format!(
                "recording Slurm's job id {text} failed, so the job was cancelled: {e}"
            )));
        }
        tracing::info!(
            job = input.job,
            slurm_job = text,
            asked = %describe(&request),
            "submitted to Slurm"
        );
        Ok(submission)
    }

    /// What the job asks Slurm for: its spec's `resources`, else the server's `--job-memory`
    /// and `--job-threads`, else the estimate from its size.
    fn request(&self, input: &JobInput) -> Result<Request, String> {
        let spec = JobSpec::from_json(&input.spec).map_err(|e| e.to_string())?;
        let cpus = u32::try_from(self.threads).unwrap_or(u32::MAX);
        resources::request(
            spec.resources.as_ref(),
            &input.size,
            self.memory_bytes,
            cpus,
        )
    }

    /// Follows the job's Slurm jobs to their end: the waiting reason and the analysis' progress
    /// (each task's, for a split job) as the job's stage, a cancel passed on to Slurm, and the
    /// outcome from the job directory.
    fn follow(
        &self,
        dir: &Path,
        input: &JobInput,
        submission: Submission,
        tasks: u32,
        events: &dyn JobEvents,
    ) -> ExecOutcome {
        let id = submission.main;
        let split = submission.array.is_some();
        // The main job's output, then each task's, with the prefix of its stages.
        let mut outputs: Vec<(std::path::PathBuf, String, u64)> = vec![(
            dir.join(OUTPUT_FILE),
            if split {
                "combining: ".into()
            } else {
                String::new()
            },
            0,
        )];
        if split {
            outputs.extend((0..tasks).map(|t| {
                (
                    dir.join(task_output(t)),
                    format!("task {} of {tasks}: ", t + 1),
                    0,
                )
            }));
        }
        let mut verdict: Option<ChildMessage> = None;
        let mut task_failure: Option<String> = None;
        let mut read_outputs = |verdict: &mut Option<ChildMessage>,
                                task_failure: &mut Option<String>| {
            for (k, (path, prefix, offset)) in outputs.iter_mut().enumerate() {
                for line in new_lines(path, offset) {
                    match serde_json::from_str::<ChildMessage>(&line) {
                        Ok(ChildMessage::Progress { stage, fraction }) => {
                            events.progress(&format!("{prefix}{stage}"), fraction);
                        }
                        Ok(ChildMessage::Failed { error }) if k > 0 => {
                            task_failure.get_or_insert(format!("{prefix}{error}"));
                        }
                        Ok(message) if k == 0 => *verdict = Some(message),
                        Ok(_) | Err(_) => {}
                    }
                }
            }
        };
        let mut failing_since: Option<Instant> = None;
        loop {
            let polled = self.slurm.job(id);
            match &polled {
                Ok(_) => failing_since = None,
                Err(e) => {
                    let since = *failing_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > LOST_AFTER {
                        return ExecOutcome::Failed(format!("lost track of Slurm job {id}: {e}"));
                    }
                }
            }
            // Said on every poll while it waits (the worker writes it at most so often), and
            // before the cancel check, whose own write would otherwise keep a new stage out. A
            // combine step waiting for its tasks says how they wait, or lets their progress show.
            if let Ok(Some(r)) = &polled
                && r.state.is_waiting()
            {
                let waiting = match submission.array {
                    Some(array) if r.reason.as_deref() == Some("Dependency") => {
                        match self.slurm.job(array) {
                            Ok(Some(a)) if a.state.is_waiting() => Some((array, a.reason)),
                            _ => None,
                        }
                    }
                    _ => Some((id, r.reason.clone())),
                };
                if let Some((waiting_id, reason)) = waiting {
                    if let Some(hopeless) = reason.as_deref().filter(|r| never_starts(r)) {
                        self.cancel_all(input.job, &submission.ids());
                        return ExecOutcome::Failed(format!(
                            "Slurm will never start job {waiting_id} as it was asked for (its \
                             reason: {hopeless}, a request beyond what the partition, account \
                             or QOS allows): ask for less in the spec's \"resources\", or \
                             submit elsewhere"
                        ));
                    }
                    let why = reason.map(|w| format!(": {w}")).unwrap_or_default();
                    events.progress(&format!("waiting in Slurm (job {waiting_id}){why}"), 0.0);
                }
            }
            read_outputs(&mut verdict, &mut task_failure);
            if let Some(request) = events.stop_requested() {
                // The job runs on in Slurm; the restarted server re-attaches to it.
                if request == StopRequest::Shutdown {
                    tracing::info!(job = input.job, slurm_job = %submission.text(), "left running in Slurm");
                    return ExecOutcome::Detached;
                }
                self.cancel_all(input.job, &submission.ids());
                let deadline = Instant::now() + CANCEL_WAIT;
                while Instant::now() < deadline
                    && matches!(self.slurm.job(id), Ok(Some(r)) if !r.state.is_final())
                {
                    std::thread::sleep(POLL);
                }
                return ExecOutcome::Cancelled;
            }
            let ended = match polled {
                Ok(Some(r)) if r.state.is_final() => Some(Some(r)),
                // Slurm no longer knows it: ended long enough ago to be purged.
                Ok(None) => Some(None),
                // Running or waiting; or `scontrol` failing, tried again until LOST_AFTER.
                Ok(Some(_)) | Err(_) => None,
            };
            if let Some(record) = ended {
                read_outputs(&mut verdict, &mut task_failure);
                if verdict.is_none()
                    && let Some(failure) = task_failure
                {
                    // The combine step never ran: a task failed.
                    self.cancel_all(input.job, &submission.ids());
                    return ExecOutcome::Failed(failure);
                }
                return self.conclude(dir, &submission, record.as_ref(), verdict);
            }
            std::thread::sleep(POLL);
        }
    }

    /// The outcome of the job's Slurm jobs once its main one has ended: the child's verdict
    /// when it gave one, else Slurm's account of the end.
    fn conclude(
        &self,
        dir: &Path,
        submission: &Submission,
        record: Option<&JobRecord>,
        verdict: Option<ChildMessage>,
    ) -> ExecOutcome {
        let id = submission.main;
        let completed = record.is_none_or(|r| r.state == SlurmState::Completed);
        match verdict {
            Some(ChildMessage::Succeeded { timings }) if completed => succeeded(dir, &timings),
            Some(ChildMessage::Failed { error }) => ExecOutcome::Failed(error),
            _ => {
                let dependency = record
                    .and_then(|r| r.reason.as_deref())
                    .is_some_and(|r| r.contains("Dependency"));
                let why = match submission.array {
                    Some(array) if dependency => format!(
                        "a task of the job array {array} ended without finishing its haloes, so \
                         the combine step never ran (sacct -j {array} says how)"
                    ),
                    _ => record.and_then(JobRecord::failure).unwrap_or_else(|| {
                        format!("Slurm job {id} ended without the analysis' verdict")
                    }),
                };
                let output = std::fs::File::open(dir.join(OUTPUT_FILE))
                    .map(tail)
                    .unwrap_or_default();
                let output = output.trim();
                if output.is_empty() {
                    ExecOutcome::Failed(why)
                } else {
                    ExecOutcome::Failed(format!("{why}; its output ended with: {output}"))
                }
            }
        }
    }
}

impl Executor for SlurmExecutor {
    fn execute(
        &self,
        input: &JobInput,
        attach: Option<&str>,
        events: &dyn JobEvents,
    ) -> ExecOutcome {
        in_job_dir(&self.jobs_dir, input.job, |dir| {
            self.run_in(dir, input, attach, events)
        })
    }

    fn info(&self) -> ExecutorInfo {
        ExecutorInfo {
            kind: "slurm",
            job_memory_bytes: self.memory_bytes,
            job_threads: self.threads,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `scontrol show job` of a job that ran into its time limit (Slurm 22.05, shortened).
    const TIMED_OUT: &str = "JobId=7 JobName=ttt-job-3\n   UserId=root(0) GroupId=root(0) \
        MCS_label=N/A\n   Priority=4294901754 Nice=0 Account=(null) QOS=(null)\n   \
        JobState=TIMEOUT Reason=TimeLimit Dependency=(null)\n   Requeue=1 Restarts=0 \
        BatchFlag=1 Reboot=0 ExitCode=0:15\n   RunTime=00:01:07 TimeLimit=00:01:00\n   \
        Command=/data/jobs/3/run.sh --flag with spaces\n";

    #[test]
    fn a_reason_that_never_resolves_is_told_from_one_that_does() {
        for hopeless in [
            "PartitionConfig",
            "PartitionTimeLimit",
            "DependencyNeverSatisfied",
            "QOSMaxCpuPerJobLimit",
            "AssocMaxWallDurationPerJobLimit",
        ] {
            assert!(never_starts(hopeless), "{hopeless}");
        }
        for waits in [
            "Priority",
            "Resources",
            "Dependency",
            "ReqNodeNotAvail",
            "QOSMaxCpuPerUserLimit",
            "AssocGrpCpuLimit",
            "PartitionDown",
        ] {
            assert!(!never_starts(waits), "{waits}");
        }
    }

    #[test]
    fn a_split_jobs_slurm_ids_are_stored_array_first() {
        let split = Submission {
            array: Some(41),
            main: 42,
        };
        assert_eq!(split.text(), "41,42");
        assert_eq!(Submission::parse("41,42"), Ok(split));
        assert_eq!(split.ids(), [41, 42]);
        let whole = Submission::parse("42").unwrap();
        assert_eq!((whole.array, whole.main), (None, 42));
        for bad in ["", "x", "1,2,3", "0", "1,", "-4"] {
            assert!(Submission::parse(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn states_are_read_as_slurm_writes_them() {
        let r = parse_job(TIMED_OUT).unwrap();
        assert_eq!(r.state, SlurmState::Timeout);
        assert_eq!(r.reason.as_deref(), Some("TimeLimit"));
        assert_eq!(r.exit, Some((0, 15)));
        assert!(r.state.is_final());
        let f = r.failure().unwrap();
        assert!(f.contains("time limit") && f.contains("TimeLimit"), "{f}");

        let pending = "JobId=3 JobName=x\n   JobState=PENDING Reason=Resources Dependency=(null)\n";
        let r = parse_job(pending).unwrap();
        assert_eq!(
            (r.state.clone(), r.reason.as_deref()),
            (SlurmState::Pending, Some("Resources"))
        );
        assert!(r.state.is_waiting() && !r.state.is_final() && r.failure().is_none());

        let oom = "JobState=OUT_OF_MEMORY Reason=OutOfMemory ExitCode=0:125";
        assert!(
            parse_job(oom)
                .unwrap()
                .failure()
                .unwrap()
                .contains("memory")
        );
        let failed = "JobState=FAILED Reason=NonZeroExitCode ExitCode=3:0";
        assert_eq!(
            parse_job(failed).unwrap().failure().unwrap(),
            "the analysis process exited with code 3"
        );
        let node = "JobState=NODE_FAIL Reason=None ExitCode=0:0";
        assert!(parse_job(node).unwrap().failure().unwrap().contains("node"));
        assert_eq!(SlurmState::parse("COMPLETING+"), SlurmState::Completing);
        assert_eq!(
            SlurmState::parse("RESV_DEL_HOLD"),
            SlurmState::Other("RESV_DEL_HOLD".into())
        );
        assert!(parse_job("slurm_load_jobs error: Invalid job id specified").is_none());
    }

    #[test]
    fn sbatch_output_and_refusals_are_read() {
        assert_eq!(parse_sbatch("42\n"), Ok(42));
        assert_eq!(parse_sbatch("42;cluster7\n"), Ok(42));
        assert!(parse_sbatch("Submitted batch job 42").is_err());
        assert!(parse_sbatch("0").is_err());
        let refused = "sbatch: error: invalid partition specified: nosuch\n\
                       sbatch: error: Batch job submission failed: Invalid partition name specified\n";
        assert_eq!(
            sbatch_refusal(refused),
            "invalid partition specified: nosuch; Batch job submission failed: Invalid \
             partition name specified"
        );
        assert_eq!(sbatch_refusal("  something else\n"), "something else");
    }
}
