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

use super::executor::{
    ChildMessage, ExecOutcome, Executor, ExecutorInfo, JobEvents, JobInput, StopRequest,
    in_job_dir, succeeded, tail, write_input,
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
    /// Memory each job asks for (`--mem`), bytes; `None`: the partition's default.
    pub memory_bytes: Option<u64>,
    /// CPUs each job asks for (`--cpus-per-task`) and its analysis' threads.
    pub threads: usize,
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

impl SlurmExecutor {
    fn run_in(
        &self,
        dir: &Path,
        input: &JobInput,
        attach: Option<&str>,
        events: &dyn JobEvents,
    ) -> ExecOutcome {
        let id = match attach {
            Some(recorded) => match recorded.parse::<u64>() {
                Ok(id) => {
                    tracing::info!(job = input.job, slurm_job = id, "re-attached to Slurm");
                    id
                }
                Err(_) => {
                    return ExecOutcome::Failed(format!(
                        "the recorded Slurm job id {recorded:?} is not one Slurm gives"
                    ));
                }
            },
            None => match self.submit(dir, input, events) {
                Ok(id) => id,
                Err(outcome) => return outcome,
            },
        };
        self.follow(dir, input, id, events)
    }

    /// Writes the job's directory and submits its batch script; Slurm's job id, recorded.
    fn submit(
        &self,
        dir: &Path,
        input: &JobInput,
        events: &dyn JobEvents,
    ) -> Result<u64, ExecOutcome> {
        if let Err(e) = write_input(dir, input) {
            return Err(ExecOutcome::Failed(format!(
                "preparing the job's directory: {e:#}"
            )));
        }
        let script = dir.join("run.sh");
        let body = format!(
            "#!/bin/sh\nexec {} job run {} --threads {}\n",
            shell_quote(&self.program.display().to_string()),
            shell_quote(&dir.display().to_string()),
            self.threads
        );
        if let Err(e) = std::fs::write(&script, body) {
            return Err(ExecOutcome::Failed(format!(
                "writing the job's batch script: {e}"
            )));
        }
        let mut options = vec![
            format!("--job-name=ttt-job-{}", input.job),
            format!("--cpus-per-task={}", self.threads),
        ];
        if let Some(bytes) = self.memory_bytes {
            options.push(format!("--mem={}M", bytes.div_ceil(1 << 20)));
        }
        let id = self
            .slurm
            .submit(&script, dir, &options)
            .map_err(|e| ExecOutcome::Failed(e.to_string()))?;
        // Unrecorded, the Slurm job would run on unseen after a restart: it goes.
        if let Err(e) = events.submitted(&id.to_string()) {
            if let Err(c) = self.slurm.cancel(id) {
                tracing::warn!(job = input.job, slurm_job = id, error = %c, "scancel failed");
            }
            return Err(ExecOutcome::Failed(format!(
                "recording Slurm's job id {id} failed, so the job was cancelled: {e}"
            )));
        }
        tracing::info!(job = input.job, slurm_job = id, "submitted to Slurm");
        Ok(id)
    }

    /// Follows Slurm job `id` to its end: its waiting reason and the analysis' progress as
    /// the job's stage, a cancel passed on to Slurm, and the outcome from the job directory.
    fn follow(&self, dir: &Path, input: &JobInput, id: u64, events: &dyn JobEvents) -> ExecOutcome {
        let output = dir.join(OUTPUT_FILE);
        let mut offset = 0;
        let mut verdict: Option<ChildMessage> = None;
        let mut read_output = |verdict: &mut Option<ChildMessage>| {
            for line in new_lines(&output, &mut offset) {
                match serde_json::from_str::<ChildMessage>(&line) {
                    Ok(ChildMessage::Progress { stage, fraction }) => {
                        events.progress(&stage, fraction);
                    }
                    Ok(message) => *verdict = Some(message),
                    Err(_) => {}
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
            // before the cancel check, whose own write would otherwise keep a new stage out.
            if let Ok(Some(r)) = &polled
                && r.state.is_waiting()
            {
                let why = r
                    .reason
                    .as_deref()
                    .map(|w| format!(": {w}"))
                    .unwrap_or_default();
                events.progress(&format!("waiting in Slurm (job {id}){why}"), 0.0);
            }
            read_output(&mut verdict);
            if let Some(request) = events.stop_requested() {
                // The job runs on in Slurm; the restarted server re-attaches to it.
                if request == StopRequest::Shutdown {
                    tracing::info!(job = input.job, slurm_job = id, "left running in Slurm");
                    return ExecOutcome::Detached;
                }
                if let Err(e) = self.slurm.cancel(id) {
                    tracing::warn!(job = input.job, slurm_job = id, error = %e, "scancel failed");
                }
                let deadline = Instant::now() + CANCEL_WAIT;
                while Instant::now() < deadline
                    && matches!(self.slurm.job(id), Ok(Some(r)) if !r.state.is_final())
                {
                    std::thread::sleep(POLL);
                }
                return ExecOutcome::Cancelled;
            }
            match polled {
                Ok(Some(r)) if r.state.is_final() => {
                    read_output(&mut verdict);
                    return self.conclude(dir, id, Some(&r), verdict);
                }
                // Slurm no longer knows it: ended long enough ago to be purged.
                Ok(None) => {
                    read_output(&mut verdict);
                    return self.conclude(dir, id, None, verdict);
                }
                // Running or waiting; or `scontrol` failing, tried again until LOST_AFTER.
                Ok(Some(_)) | Err(_) => {}
            }
            std::thread::sleep(POLL);
        }
    }

    /// The outcome of Slurm job `id` that has ended: the child's verdict when it gave one, else
    /// Slurm's account of the end.
    fn conclude(
        &self,
        dir: &Path,
        id: u64,
        record: Option<&JobRecord>,
        verdict: Option<ChildMessage>,
    ) -> ExecOutcome {
        let completed = record.is_none_or(|r| r.state == SlurmState::Completed);
        match verdict {
            Some(ChildMessage::Succeeded { timings }) if completed => succeeded(dir, &timings),
            Some(ChildMessage::Failed { error }) => ExecOutcome::Failed(error),
            _ => {
                let why = record.and_then(JobRecord::failure).unwrap_or_else(|| {
                    format!("Slurm job {id} ended without the analysis' verdict")
                });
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
