//! The worker pool: `--workers N` dedicated OS threads, each watching one job at a time. A
//! worker claims the oldest queued job with one `UPDATE … RETURNING`, resolves its inputs
//! (the spec, the simulation's metadata, the stored files of the labels it uses) and hands
//! them to the [`Executor`], which runs the analysis outside the server's process. The worker
//! writes the job's reported stage and fraction to its row (at most [`PROGRESS_INTERVAL`]
//! apart), tells the executor of a cancel or a stop, and writes the result in one
//! transaction. However a job ends, only that job is affected.
//!
//! Workers are woken on submission and poll every [`POLL_INTERVAL`] as a fallback. On start-up
//! [`recover`] puts jobs left `running` by a crash back in the queue (up to [`MAX_ATTEMPTS`]);
//! those that run on in Slurm are claimed first and re-attached to by their Slurm job id.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use tokio::runtime::Handle;
use ttt_core::analysis::resources::JobSize;
use ttt_core::analysis::spec::{CatalogueObjects, JobSpec, TophatEvaluationSpec};

use super::db::{Claimed, Db, DbError, PartRow, Success, now_ms};
use super::executor::{
    ExecOutcome, Executor, JobEvents, JobInput, PARTICLE_TYPE, StopRequest, StoredLabel,
};
use super::in_place::{Expected, ImportRoots};
use super::parts::{halo_rows, result_parts};
use super::simulations::SimulationMetadata;
use super::uploads::Uploads;
use super::validate::PartSummary;

/// How often an idle worker looks for work without being woken.
pub const POLL_INTERVAL: Duration = Duration::from_secs(2);
/// The shortest time between two progress writes of one job.
pub const PROGRESS_INTERVAL: Duration = Duration::from_millis(500);
/// The shortest time between two writes of one job when its stage changes.
pub const STAGE_INTERVAL: Duration = Duration::from_millis(50);
/// How often a job waiting for the check of in-place files looks again.
pub const REGISTRATION_POLL: Duration = Duration::from_millis(500);
/// A job interrupted this many times (by crashes) is failed instead of run again.
pub const MAX_ATTEMPTS: i64 = 3;

/// The shared side of the pool: the wake-up signal and the liveness count.
#[derive(Debug, Default)]
pub struct Workers {
    wake: Mutex<u64>,
    cond: Condvar,
    started: AtomicUsize,
    exited: AtomicUsize,
    stop: AtomicBool,
    threads: Mutex<Vec<std::thread::JoinHandle<()>>>,
}

impl Workers {
    /// Wakes the workers (a job was submitted).
    pub fn notify(&self) {
        if let Ok(mut n) = self.wake.lock() {
            *n = n.wrapping_add(1);
        }
        self.cond.notify_all();
    }

    /// Workers started and workers that have stopped (only by a bug: a worker loops forever).
    pub fn counts(&self) -> (usize, usize) {
        (
            self.started.load(Ordering::SeqCst),
            self.exited.load(Ordering::SeqCst),
        )
    }

    /// Asks the workers to stop: a running job is interrupted at its next progress check and
    /// goes back to the queue (not counted as an attempt), so a restart runs it again; one
    /// in Slurm runs on there, and a restart re-attaches to it.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::SeqCst);
        self.notify();
    }

    /// Whether [`Workers::stop`] was called.
    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Waits up to `timeout` for the worker threads to return; `false` if some did not (their
    /// jobs stay `running` and [`recover`] queues them at the next start).
    pub fn join(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut threads = match self.threads.lock() {
            Ok(mut t) => std::mem::take(&mut *t),
            Err(_) => return false,
        };
        while Instant::now() < deadline {
            threads.retain(|t| !t.is_finished());
            if threads.is_empty() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        threads.retain(|t| !t.is_finished());
        threads.is_empty()
    }

    fn wait(&self, seen: u64) -> u64 {
        let Ok(guard) = self.wake.lock() else {
            return seen;
        };
        if *guard != seen {
            return *guard;
        }
        match self.cond.wait_timeout(guard, POLL_INTERVAL) {
            Ok((g, _)) => *g,
            Err(_) => seen,
        }
    }
}

/// Puts jobs left `running` back in the queue, or fails those tried [`MAX_ATTEMPTS`] times.
///
/// # Errors
/// Database errors.
pub async fn recover(db: &Db) -> Result<(), DbError> {
    let (requeued, failed) = db.recover_running(MAX_ATTEMPTS).await?;
    if requeued + failed > 0 {
        tracing::warn!(
            requeued,
            failed,
            "jobs interrupted by a stop were recovered"
        );
    }
    Ok(())
}

/// Starts `n` worker threads.
///
/// # Errors
/// When a thread cannot be spawned.
pub fn start(
    n: usize,
    db: Db,
    uploads: Arc<Uploads>,
    workers: Arc<Workers>,
    executor: Arc<dyn Executor>,
    import_roots: Arc<ImportRoots>,
) -> anyhow::Result<()> {
    let handle = Handle::current();
    for i in 0..n {
        let ctx = WorkerCtx {
            db: db.clone(),
            uploads: uploads.clone(),
            workers: workers.clone(),
            handle: handle.clone(),
            executor: executor.clone(),
            import_roots: import_roots.clone(),
        };
        workers.started.fetch_add(1, Ordering::SeqCst);
        let thread = std::thread::Builder::new()
            .name(format!("worker-{i}"))
            .spawn(move || {
                ctx.run_loop();
                ctx.workers.exited.fetch_add(1, Ordering::SeqCst);
            })
            .context("spawning a worker thread")?;
        if let Ok(mut threads) = workers.threads.lock() {
            threads.push(thread);
        }
    }
    Ok(())
}

struct WorkerCtx {
    db: Db,
    /// The stored files jobs read (the upload store's, so that no second store is opened).
    uploads: Arc<Uploads>,
    workers: Arc<Workers>,
    handle: Handle,
    executor: Arc<dyn Executor>,
    /// The import roots in-place files must still lie under.
    import_roots: Arc<ImportRoots>,
}

impl WorkerCtx {
    fn run_loop(&self) {
        let mut seen = 0;
        while !self.workers.stop.load(Ordering::SeqCst) {
            match self.handle.block_on(self.db.claim_job()) {
                Ok(Some(job)) => self.execute(&job),
                Ok(None) => seen = self.workers.wait(seen),
                Err(e) => {
                    if self.db.is_closed() {
                        return;
                    }
                    tracing::error!(error = %e, "claiming a job failed");
                    seen = self.workers.wait(seen);
                }
            }
        }
    }

    fn execute(&self, job: &Claimed) {
        tracing::info!(job = job.id, "job started");
        let progress = JobProgress {
            handle: self.handle.clone(),
            db: self.db.clone(),
            workers: self.workers.clone(),
            id: job.id,
            last: Mutex::new(None),
            cancelled: AtomicBool::new(false),
        };
        let outcome = match self.wait_for_registrations(job, &progress) {
            Err(outcome) => outcome,
            Ok(()) => match self.prepare(job) {
                Ok(input) => self
                    .executor
                    .execute(&input, job.slurm_job_id.as_deref(), &progress),
                Err(e) => ExecOutcome::Failed(format!("{e:#}")),
            },
        };
        let written = self.handle.block_on(finish(&self.db, job.id, outcome));
        if let Err(e) = written {
            tracing::error!(job = job.id, error = %e, "recording the job's outcome failed");
        }
    }

    /// Waits while a snapshot or catalogue the job reads, registered in place, is being
    /// checked, with the check's state as the job's stage; a refused one fails the job.
    fn wait_for_registrations(
        &self,
        job: &Claimed,
        progress: &JobProgress,
    ) -> Result<(), ExecOutcome> {
        // A spec that no longer parses fails in `prepare`.
        let Ok(spec) = JobSpec::from_json(&job.spec) else {
            return Ok(());
        };
        let failed = |e: DbError| ExecOutcome::Failed(format!("database: {e}"));
        let mut waited: Vec<String> = Vec::new();
        loop {
            let pending = self
                .handle
                .block_on(awaited_labels(&self.db, job.simulation, &spec))
                .map_err(failed)?;
            let Some(label) = pending.first() else {
                break;
            };
            for l in &pending {
                if !waited.contains(l) {
                    waited.push(l.clone());
                }
            }
            let row = self
                .handle
                .block_on(self.db.get_snapshot(job.simulation, label))
                .map_err(failed)?;
            let (state, fraction) = row
                .and_then(|r| r.registration)
                .map_or(("checking".to_string(), 0.0), |r| (r.state, r.fraction));
            progress.progress(
                &format!("waiting for the {state} of the in-place files of {label:?}"),
                fraction,
            );
            match progress.stop_requested() {
                Some(StopRequest::Cancel) => return Err(ExecOutcome::Cancelled),
                Some(StopRequest::Shutdown) => return Err(ExecOutcome::Interrupted),
                None => std::thread::sleep(REGISTRATION_POLL),
            }
        }
        for label in waited {
            let row = self
                .handle
                .block_on(self.db.get_snapshot(job.simulation, &label))
                .map_err(failed)?;
            let refusal = row.and_then(|r| r.registration).and_then(|r| r.error);
            if let Some(error) = refusal {
                return Err(ExecOutcome::Failed(format!(
                    "the in-place files of {label:?} were refused: {error}"
                )));
            }
        }
        Ok(())
    }

    /// The job's inputs as the executor takes them: its spec and the stored files of the
    /// labels it uses. A spec or input that no longer resolves fails the job here.
    fn prepare(&self, job: &Claimed) -> anyhow::Result<JobInput> {
        let spec = JobSpec::from_json(&job.spec).map_err(|e| anyhow::anyhow!("spec: {e}"))?;
        let LoadedInputs {
            metadata,
            snapshots,
            catalogue,
            size,
        } = self
            .handle
            .block_on(load_inputs(&self.db, job.simulation, &spec))?;
        let stored = |(label, rows): StoredParts| -> anyhow::Result<StoredLabel> {
            let mut parts = Vec::with_capacity(rows.len());
            let mut expected = Vec::with_capacity(rows.len());
            for row in &rows {
                match &row.in_place {
                    Some(file) => {
                        let path = PathBuf::from(&file.path);
                        let shown = self.import_roots.shown(&path);
                        // A root dropped from the server's flags takes its files with it.
                        if self.import_roots.root_of(&path).is_none() {
                            anyhow::bail!(
                                "the in-place file {shown} of {label:?} is not under an import \
                                 root of this server (any more)"
                            );
                        }
                        parts.push(path);
                        expected.push(Some(Expected {
                            bytes: row.bytes,
                            mtime_ns: file.mtime_ns,
                            sha256: row.sha256.clone(),
                            shown,
                        }));
                    }
                    None => {
                        let object = self
                            .uploads
                            .store()
                            .existing_object(&row.sha256)
                            .with_context(|| {
                                format!("the stored file {} is missing from the store", row.sha256)
                            })?;
                        parts.push(object);
                        expected.push(None);
                    }
                }
            }
            let sha256 = match rows.as_slice() {
                [one] => Some(one.sha256.clone()),
                _ => None,
            };
            Ok(StoredLabel {
                label,
                parts,
                sha256,
                expected,
            })
        };
        Ok(JobInput {
            job: job.id,
            spec: job.spec.clone(),
            metadata,
            snapshots: snapshots
                .into_iter()
                .map(stored)
                .collect::<anyhow::Result<_>>()?,
            catalogue: catalogue.map(stored).transpose()?,
            size,
        })
    }
}

/// A label and its recorded parts, in part order.
type StoredParts = (String, Vec<PartRow>);

/// What a job reads, as the database records it.
struct LoadedInputs {
    metadata: SimulationMetadata,
    snapshots: Vec<StoredParts>,
    catalogue: Option<StoredParts>,
    size: JobSize,
}

/// The simulation's metadata, the label and parts' hashes of each snapshot the job uses and
/// of the halo catalogue it names, and the job's size from their recorded headers.
async fn load_inputs(db: &Db, simulation: i64, spec: &JobSpec) -> anyhow::Result<LoadedInputs> {
    let metadata = db
        .simulation_metadata(simulation)
        .await?
        .context("the simulation is gone")?;
    let metadata: SimulationMetadata =
        serde_json::from_str(&metadata).context("the simulation's stored metadata")?;
    let complete = db.complete_snapshots(simulation).await?;
    let labels = job_labels(spec, &complete);
    let mut snapshots = Vec::with_capacity(labels.len());
    let mut headers = Vec::with_capacity(labels.len());
    for label in labels {
        let (rows, header) = recorded(db, simulation, &label).await?;
        headers.push(header);
        snapshots.push((label, rows));
    }
    let (catalogue, catalogue_header) = match &spec.haloes.label {
        Some(label) => {
            let complete = db.complete_catalogues(simulation).await?;
            if !complete.contains(label) {
                anyhow::bail!("the simulation has no complete halo catalogue {label:?}");
            }
            let (rows, header) = recorded(db, simulation, label).await?;
            (Some((label.clone(), rows)), header)
        }
        None => (None, None),
    };
    let size = job_size(spec, &headers, catalogue_header.as_ref());
    Ok(LoadedInputs {
        metadata,
        snapshots,
        catalogue,
        size,
    })
}

/// A label's recorded parts, and the header summary recorded when its files were validated.
async fn recorded(
    db: &Db,
    simulation: i64,
    label: &str,
) -> anyhow::Result<(Vec<PartRow>, Option<PartSummary>)> {
    let row = db
        .get_snapshot(simulation, label)
        .await?
        .with_context(|| format!("{label:?} is gone"))?;
    if row.files.is_empty() {
        anyhow::bail!("{label:?} has no stored parts");
    }
    let header = row.header.and_then(|h| serde_json::from_str(&h).ok());
    Ok((row.files, header))
}

/// The labels the job reads whose in-place files are still being checked.
async fn awaited_labels(db: &Db, simulation: i64, spec: &JobSpec) -> Result<Vec<String>, DbError> {
    let named: Vec<&str> = spec.named_labels().into_iter().map(|(_, l)| l).collect();
    let every_snapshot = spec.snapshots.others.is_none();
    let mut out: Vec<String> = db
        .pending_labels(simulation, "snapshot")
        .await?
        .into_iter()
        .filter(|l| every_snapshot || named.contains(&l.as_str()))
        .collect();
    if let Some(label) = &spec.haloes.label
        && db
            .pending_labels(simulation, "catalogue")
            .await?
            .contains(label)
    {
        out.push(label.clone());
    }
    Ok(out)
}

/// What the resource estimate knows of a job before it runs: the analysed particles of its
/// largest snapshot, how many snapshots it reads and keeps, and its catalogue's groups.
fn job_size(
    spec: &JobSpec,
    snapshots: &[Option<PartSummary>],
    catalogue: Option<&PartSummary>,
) -> JobSize {
    let particles = snapshots
        .iter()
        .filter_map(|h| match h {
            Some(PartSummary::Snapshot(s)) => Some(s.npart_total[PARTICLE_TYPE]),
            _ => None,
        })
        .max()
        .unwrap_or(0);
    let groups = match catalogue {
        Some(PartSummary::Catalogue(c)) => Some(match spec.haloes.objects {
            CatalogueObjects::Groups => c.n_groups,
            CatalogueObjects::Subhaloes => c.n_subhaloes,
        }),
        _ => None,
    };
    JobSize {
        particles,
        snapshots: snapshots.len() as u64,
        whole_snapshots: spec
            .correlations
            .as_ref()
            .is_some_and(|c| !c.selections.is_empty()),
        groups,
        exact_tophat: spec.tophat.evaluation == TophatEvaluationSpec::Exact,
    }
}

/// The snapshots a job loads: every complete one unless the spec lists the others, else just
/// those it names (in the simulation's order).
fn job_labels(spec: &JobSpec, complete: &[String]) -> Vec<String> {
    if spec.snapshots.others.is_none() {
        return complete.to_vec();
    }
    let named: Vec<&str> = spec.named_labels().into_iter().map(|(_, l)| l).collect();
    complete
        .iter()
        .filter(|l| named.contains(&l.as_str()))
        .cloned()
        .collect()
}

/// Records how a job ended. A result that cannot be stored by parts fails its job.
async fn finish(db: &Db, id: i64, outcome: ExecOutcome) -> Result<(), DbError> {
    let now = now_ms();
    match outcome {
        ExecOutcome::Succeeded { document, timings } => {
            // A document that does not parse cannot be served by parts: the job fails.
            let parsed: serde_json::Value = match serde_json::from_str(&document) {
                Ok(v) => v,
                Err(e) => {
                    let message = format!("the analysis wrote a result that is not JSON: {e}");
                    return mark_failed(db, id, &message, now).await;
                }
            };
            let parts = match result_parts(&parsed) {
                Ok(parts) => parts,
                Err(e) => {
                    let message = format!("the result's parts cannot be serialized: {e}");
                    return mark_failed(db, id, &message, now).await;
                }
            };
            let success = Success {
                document: &document,
                timings: &timings,
                haloes: &halo_rows(&parsed),
                parts: &parts,
            };
            db.record_success(id, success, now).await?;
            tracing::info!(job = id, "job succeeded");
        }
        ExecOutcome::Cancelled => {
            tracing::info!(job = id, "job cancelled");
            db.mark_cancelled(id, now).await?;
        }
        ExecOutcome::Interrupted => {
            tracing::info!(job = id, "job interrupted by the stop; queued again");
            db.requeue_interrupted(id).await?;
        }
        // Queued again with its Slurm job id, which the next claim re-attaches to.
        ExecOutcome::Detached => {
            tracing::info!(job = id, "job left running in Slurm; queued to re-attach");
            db.requeue_interrupted(id).await?;
        }
        ExecOutcome::Failed(message) => mark_failed(db, id, &message, now).await?,
    }
    Ok(())
}

async fn mark_failed(db: &Db, id: i64, message: &str, now: i64) -> Result<(), DbError> {
    tracing::warn!(job = id, error = %message, "job failed");
    db.mark_failed(id, message, now).await
}

/// Writes a job's progress to its row, throttled, and learns of a cancel (or of the
/// service stopping) on the way.
struct JobProgress {
    handle: Handle,
    db: Db,
    workers: Arc<Workers>,
    id: i64,
    /// When the row was last written, and the stage it then showed.
    last: Mutex<Option<(Instant, String)>>,
    cancelled: AtomicBool,
}

impl JobProgress {
    /// Writes `stage`/`fraction` (if given) and reads `cancel_requested`, unless another
    /// thread is doing so or the last write is too recent.
    fn sync(&self, report: Option<(&str, f64)>) {
        let Ok(mut last) = self.last.try_lock() else {
            return;
        };
        // A new stage is written at once (at most every STAGE_INTERVAL), anything else at most
        // every PROGRESS_INTERVAL: however often the core reports, the row is written a few
        // times a second.
        let due = match (&*last, report) {
            (None, _) => true,
            (Some((at, stage)), Some((new, _))) if stage != new => at.elapsed() >= STAGE_INTERVAL,
            (Some((at, _)), _) => at.elapsed() >= PROGRESS_INTERVAL,
        };
        if !due {
            return;
        }
        let stage = report.map_or_else(
            || last.as_ref().map(|(_, s)| s.clone()).unwrap_or_default(),
            |(s, _)| s.to_string(),
        );
        *last = Some((Instant::now(), stage));
        let query = async {
            match report {
                Some((stage, fraction)) => {
                    self.db
                        .set_progress(self.id, stage, fraction.clamp(0.0, 1.0))
                        .await
                }
                None => self.db.cancel_requested(self.id).await,
            }
        };
        match self.handle.block_on(query) {
            Ok(Some(true) | None) => self.cancelled.store(true, Ordering::SeqCst),
            Ok(Some(false)) => {}
            Err(e) => tracing::warn!(job = self.id, error = %e, "writing progress failed"),
        }
    }
}

impl JobEvents for JobProgress {
    fn progress(&self, stage: &str, fraction: f64) {
        self.sync(Some((stage, fraction)));
    }

    fn stop_requested(&self) -> Option<StopRequest> {
        if !self.cancelled.load(Ordering::SeqCst) {
            self.sync(None);
        }
        if self.cancelled.load(Ordering::SeqCst) {
            Some(StopRequest::Cancel)
        } else if self.workers.stopping() {
            Some(StopRequest::Shutdown)
        } else {
            None
        }
    }

    fn submitted(&self, slurm_job_id: &str) -> Result<(), String> {
        self.handle
            .block_on(self.db.set_slurm_job_id(self.id, slurm_job_id))
            .map_err(|e| e.to_string())
    }
}
