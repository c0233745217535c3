//! The `jobs` table: the job queue's rows and every transition of its state machine
//! (queued → running → succeeded, failed or cancelled; running → queued on a stop or a crash).
//! The rules of when a transition happens are the worker's and the job routes'; the
//! statements are here.

use super::{Db, DbError, Scope, now_ms};

/// A job's row, with its owner's name.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
pub struct JobRow {
    /// Row id.
    pub id: i64,
    /// The simulation's id.
    pub simulation: i64,
    /// The owning token's name.
    pub owner: String,
    /// `queued`, `running`, `succeeded`, `failed` or `cancelled`.
    pub status: String,
    /// The analysis stage last reported.
    pub stage: Option<String>,
    /// The fraction of `stage` done.
    pub fraction: Option<f64>,
    /// Times the job was started.
    pub attempts: i64,
    /// 1 once a cancel of the running job was requested.
    pub cancel_requested: i64,
    /// Why it failed.
    pub error: Option<String>,
    /// The timings (JSON text), once succeeded.
    pub timings: Option<String>,
    /// The spec as submitted (JSON text).
    pub spec: String,
    /// Unix ms.
    pub created_at: i64,
    /// Unix ms.
    pub started_at: Option<i64>,
    /// Unix ms.
    pub finished_at: Option<i64>,
    /// The id Slurm gave it, once submitted there.
    pub slurm_job_id: Option<String>,
}

/// A job a worker has just claimed.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct Claimed {
    /// Row id.
    pub id: i64,
    /// The simulation's id.
    pub simulation: i64,
    /// The spec (JSON text).
    pub spec: String,
    /// Set when the job was submitted to Slurm before a restart: the executor re-attaches to
    /// this Slurm job instead of running the job again.
    pub slurm_job_id: Option<String>,
}

/// The summed run time and the count of succeeded jobs, for `/metrics`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, sqlx::FromRow)]
pub struct RunTimes {
    /// Milliseconds from start to finish, summed; `None` when there are none.
    pub sum_ms: Option<i64>,
    /// Succeeded jobs with a start time.
    pub count: i64,
}

macro_rules! job_select {
    ($where:literal) => {
        concat!(
            "SELECT j.id AS id, j.simulation AS simulation, t.name AS owner, j.status AS status,
    j.stage AS stage, j.fraction AS fraction, j.attempts AS attempts,
    j.cancel_requested AS cancel_requested, j.error AS error, j.timings AS timings,
    j.spec AS spec, j.created_at AS created_at, j.started_at AS started_at,
    j.finished_at AS finished_at, j.slurm_job_id AS slurm_job_id FROM jobs j JOIN tokens t ON t.id = j.owner ",
            $where
        )
    };
}

impl Db {
    /// Queues a job of `owner` on `simulation`; its id.
    ///
    /// # Errors
    /// Database errors.
    pub async fn insert_job(
        &self,
        owner: i64,
        simulation: i64,
        spec: &str,
    ) -> Result<i64, DbError> {
        Ok(sqlx::query(
            "INSERT INTO jobs (owner, simulation, spec, status, created_at)
             VALUES (?1, ?2, ?3, 'queued', ?4)",
        )
        .bind(owner)
        .bind(simulation)
        .bind(spec)
        .bind(now_ms())
        .execute(&self.pool)
        .await?
        .last_insert_rowid())
    }

    /// Job `id` if the scope may see it.
    ///
    /// # Errors
    /// Database errors.
    pub async fn get_job(&self, scope: Scope, id: i64) -> Result<Option<JobRow>, DbError> {
        Ok(
            sqlx::query_as(job_select!("WHERE j.id = ?1 AND (?2 OR j.owner = ?3)"))
                .bind(id)
                .bind(scope.admin)
                .bind(scope.owner)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    /// The status of job `id` if the scope may see it.
    ///
    /// # Errors
    /// Database errors.
    pub async fn job_status(&self, scope: Scope, id: i64) -> Result<Option<String>, DbError> {
        Ok(
            sqlx::query_scalar("SELECT status FROM jobs WHERE id = ?1 AND (?2 OR owner = ?3)")
                .bind(id)
                .bind(scope.admin)
                .bind(scope.owner)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    /// The scope's jobs after id `after` in id order, of `status` if given, at most `limit`.
    ///
    /// # Errors
    /// Database errors.
    pub async fn list_jobs(
        &self,
        scope: Scope,
        status: Option<&str>,
        after: i64,
        limit: i64,
    ) -> Result<Vec<JobRow>, DbError> {
        Ok(sqlx::query_as(job_select!(
            "WHERE j.id > ?1 AND (?2 OR j.owner = ?3) AND (?4 IS NULL OR j.status = ?4)
             ORDER BY j.id LIMIT ?5"
        ))
        .bind(after)
        .bind(scope.admin)
        .bind(scope.owner)
        .bind(status)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?)
    }

    /// Cancels job `id` if it is queued, or asks its worker to stop it if it is running; a
    /// finished job is left as it is. A queued job that runs on in Slurm (queued again by a
    /// restart) is only marked: the worker that re-attaches to it cancels it in Slurm.
    ///
    /// # Errors
    /// Database errors.
    pub async fn request_cancel(&self, id: i64) -> Result<(), DbError> {
        sqlx::query(
            "UPDATE jobs SET
                 status = CASE WHEN status = 'queued' AND slurm_job_id IS NULL THEN 'cancelled'
                          ELSE status END,
                 finished_at = CASE WHEN status = 'queued' AND slurm_job_id IS NULL THEN ?2
                               ELSE finished_at END,
                 cancel_requested = CASE WHEN status = 'running' OR slurm_job_id IS NOT NULL
                                    THEN 1 ELSE cancel_requested END
             WHERE id = ?1 AND status IN ('queued', 'running')",
        )
        .bind(id)
        .bind(now_ms())
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Claims the oldest queued job for a worker, in one statement (so two workers never
    /// claim the same job), counting the attempt. Jobs that run on in Slurm come first: they
    /// take no resources of the server's, and their owners see them as running.
    ///
    /// # Errors
    /// Database errors.
    pub async fn claim_job(&self) -> Result<Option<Claimed>, DbError> {
        Ok(sqlx::query_as(
            "UPDATE jobs SET status = 'running', attempts = attempts + 1, started_at = ?1,
                    stage = NULL, fraction = NULL
             WHERE id = (SELECT id FROM jobs WHERE status = 'queued'
                         ORDER BY slurm_job_id IS NULL, id LIMIT 1)
               AND status = 'queued'
             RETURNING id, simulation, spec, slurm_job_id",
        )
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?)
    }

    /// Puts jobs left `running` (by a crash) back in the queue if they were started fewer
    /// than `max_attempts` times and no cancel was asked; fails (or cancels) the others.
    /// Jobs submitted to Slurm run on without the server: they are queued again, the attempt
    /// not counted, for a worker to re-attach to (and to cancel, if that was asked).
    /// Returns how many were queued again and how many finished.
    ///
    /// # Errors
    /// Database errors.
    pub async fn recover_running(&self, max_attempts: i64) -> Result<(u64, u64), DbError> {
        let in_slurm = sqlx::query(
            "UPDATE jobs SET status = 'queued', attempts = MAX(attempts - 1, 0),
                    stage = NULL, fraction = NULL, started_at = NULL
             WHERE status = 'running' AND slurm_job_id IS NOT NULL",
        )
        .execute(&self.pool)
        .await?
        .rows_affected();
        let requeued = in_slurm + sqlx::query(
            "UPDATE jobs SET status = 'queued', stage = NULL, fraction = NULL, started_at = NULL
             WHERE status = 'running' AND attempts < ?1 AND cancel_requested = 0",
        )
        .bind(max_attempts)
        .execute(&self.pool)
        .await?
        .rows_affected();
        let failed = sqlx::query(
            "UPDATE jobs SET status = CASE WHEN cancel_requested = 1 THEN 'cancelled' ELSE 'failed' END,
                    error = CASE WHEN cancel_requested = 1 THEN NULL
                            ELSE 'the service stopped during each of ' || attempts || ' attempts' END,
                    finished_at = ?1
             WHERE status = 'running'",
        )
        .bind(now_ms())
        .execute(&self.pool)
        .await?
        .rows_affected();
        Ok((requeued, failed))
    }

    /// Writes a running job's stage and fraction; whether a cancel was requested, `None`
    /// when the job is gone.
    ///
    /// # Errors
    /// Database errors.
    pub async fn set_progress(
        &self,
        id: i64,
        stage: &str,
        fraction: f64,
    ) -> Result<Option<bool>, DbError> {
        let cancel: Option<i64> = sqlx::query_scalar(
            "UPDATE jobs SET stage = ?2, fraction = ?3 WHERE id = ?1
             RETURNING cancel_requested",
        )
        .bind(id)
        .bind(stage)
        .bind(fraction)
        .fetch_optional(&self.pool)
        .await?;
        Ok(cancel.map(|c| c == 1))
    }

    /// Whether a cancel of job `id` was requested, `None` when the job is gone.
    ///
    /// # Errors
    /// Database errors.
    pub async fn cancel_requested(&self, id: i64) -> Result<Option<bool>, DbError> {
        let cancel: Option<i64> =
            sqlx::query_scalar("SELECT cancel_requested FROM jobs WHERE id = ?1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?;
        Ok(cancel.map(|c| c == 1))
    }

    /// Records the id Slurm gave running job `id`.
    ///
    /// # Errors
    /// Database errors.
    pub async fn set_slurm_job_id(&self, id: i64, slurm_job_id: &str) -> Result<(), DbError> {
        sqlx::query("UPDATE jobs SET slurm_job_id = ?2 WHERE id = ?1")
            .bind(id)
            .bind(slurm_job_id)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// The jobs that run on in Slurm for a worker to re-attach to (their job directories
    /// must stay).
    ///
    /// # Errors
    /// Database errors.
    pub async fn jobs_left_in_slurm(&self) -> Result<Vec<i64>, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT id FROM jobs WHERE status IN ('queued', 'running')
               AND slurm_job_id IS NOT NULL ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    /// Marks job `id` failed with `message` at `now`.
    ///
    /// # Errors
    /// Database errors.
    pub async fn mark_failed(&self, id: i64, message: &str, now: i64) -> Result<(), DbError> {
        sqlx::query(
            "UPDATE jobs SET status = 'failed', error = ?2, finished_at = ?3 WHERE id = ?1",
        )
        .bind(id)
        .bind(message)
        .bind(now)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Marks job `id` cancelled at `now`.
    ///
    /// # Errors
    /// Database errors.
    pub async fn mark_cancelled(&self, id: i64, now: i64) -> Result<(), DbError> {
        sqlx::query("UPDATE jobs SET status = 'cancelled', finished_at = ?2 WHERE id = ?1")
            .bind(id)
            .bind(now)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Puts running job `id`, interrupted by a stop of the service, back in the queue without
    /// counting the attempt.
    ///
    /// # Errors
    /// Database errors.
    pub async fn requeue_interrupted(&self, id: i64) -> Result<(), DbError> {
        sqlx::query(
            "UPDATE jobs SET status = 'queued', attempts = MAX(attempts - 1, 0),
                    stage = NULL, fraction = NULL, started_at = NULL
             WHERE id = ?1 AND status = 'running'",
        )
        .bind(id)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// How many jobs have each status (statuses without jobs are absent).
    ///
    /// # Errors
    /// Database errors.
    pub async fn job_counts(&self) -> Result<Vec<(String, i64)>, DbError> {
        Ok(
            sqlx::query_as("SELECT status, COUNT(*) FROM jobs GROUP BY status")
                .fetch_all(&self.pool)
                .await?,
        )
    }

    /// The run time of the succeeded jobs.
    ///
    /// # Errors
    /// Database errors.
    pub async fn run_times(&self) -> Result<RunTimes, DbError> {
        Ok(sqlx::query_as(
            "SELECT SUM(finished_at - started_at) AS sum_ms, COUNT(*) AS count FROM jobs
             WHERE status = 'succeeded' AND started_at IS NOT NULL",
        )
        .fetch_one(&self.pool)
        .await?)
    }
}
