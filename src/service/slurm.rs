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
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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
