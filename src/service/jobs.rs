//! `/v1/jobs`: an analysis job is a [`JobSpec`] run on a simulation's complete snapshots. The
//! spec is validated and every snapshot it names checked at submission; the worker pool
//! ([`super::worker`]) runs it. Jobs are visible to their owner (and admins) only.

use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use ttt_core::analysis::spec::JobSpec;

use super::AppState;
use super::auth::Caller;
use super::db::{self, Db, JobRow, Scope};
use super::error::{ApiError, AppJson, JsonBody};
use super::page::{Page, PageQuery};

/// The body of `POST /v1/jobs`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NewJob {
    /// The simulation's id.
    pub simulation: i64,
    /// The job spec (`openapi/job-spec.schema.json`); the paper's analysis when empty.
    #[serde(default)]
    pub spec: Option<serde_json::Value>,
}

impl JsonBody for NewJob {
    const OBJECT_FIELDS: &'static [&'static str] = &["spec"];
}

/// A job as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct Job {
    /// Id (the `{id}` of its URL).
    pub id: i64,
    /// The simulation's id.
    pub simulation: i64,
    /// The owning token's name.
    pub owner: String,
    /// `queued`, `running`, `succeeded`, `failed` or `cancelled`.
    pub status: String,
    /// The IVOA UWS phase of `status`: QUEUED, EXECUTING, COMPLETED, ERROR or ABORTED.
    pub uws_phase: &'static str,
    /// The analysis stage last reported, while running.
    pub stage: Option<String>,
    /// The fraction of `stage` done (0 to 1).
    pub fraction: Option<f64>,
    /// Times the job was started (a crash puts a running job back in the queue).
    pub attempts: i64,
    /// A cancel was requested and the worker has not stopped yet.
    pub cancel_requested: bool,
    /// Why it failed.
    pub error: Option<String>,
    /// Seconds spent reading and analysing, once succeeded.
    pub timings: Option<serde_json::Value>,
    /// The spec as submitted.
    pub spec: serde_json::Value,
    /// RFC 3339, UTC.
    pub created_at: String,
    /// RFC 3339, UTC.
    pub started_at: Option<String>,
    /// RFC 3339, UTC.
    pub finished_at: Option<String>,
    /// The id Slurm gave the job (`--executor slurm`), for `squeue -j`, `scontrol show job`
    /// and `sacct`.
    pub slurm_job_id: Option<String>,
}

/// The UWS phase of a status.
pub fn uws_phase(status: &str) -> &'static str {
    match status {
        "queued" => "QUEUED",
        "running" => "EXECUTING",
        "succeeded" => "COMPLETED",
        "failed" => "ERROR",
        "cancelled" => "ABORTED",
        _ => "UNKNOWN",
    }
}

impl TryFrom<JobRow> for Job {
    type Error = ApiError;

    fn try_from(row: JobRow) -> Result<Self, ApiError> {
        Ok(Self {
            id: row.id,
            simulation: row.simulation,
            owner: row.owner,
            uws_phase: uws_phase(&row.status),
            status: row.status,
            stage: row.stage,
            fraction: row.fraction,
            attempts: row.attempts,
            cancel_requested: row.cancel_requested == 1,
            error: row.error,
            timings: row.timings.and_then(|t| serde_json::from_str(&t).ok()),
            spec: serde_json::from_str(&row.spec).map_err(anyhow::Error::from)?,
            created_at: db::rfc3339(row.created_at),
            started_at: row.started_at.map(db::rfc3339),
            finished_at: row.finished_at.map(db::rfc3339),
            slurm_job_id: row.slurm_job_id,
        })
    }
}

/// Job `id` if the scope may see it.
///
/// # Errors
/// Database errors, or 404.
pub async fn find_job(db: &Db, scope: Scope, id: i64) -> Result<Job, ApiError> {
    db.get_job(scope, id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no job {id}")))?
        .try_into()
}

/// The status of a job the scope may see (the result routes need no more of the row).
///
/// # Errors
/// 404 when the scope may not see the job; database errors.
pub async fn find_job_status(db: &Db, scope: Scope, id: i64) -> Result<String, ApiError> {
    db.job_status(scope, id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no job {id}")))
}

/// The scope's jobs after id `after` in id order, of `status` if given, at most `limit`.
///
/// # Errors
/// Database errors, or a stored row that cannot be read.
pub async fn list_jobs(
    db: &Db,
    scope: Scope,
    status: Option<&str>,
    after: i64,
    limit: i64,
) -> Result<Vec<Job>, ApiError> {
    db.list_jobs(scope, status, after, limit)
        .await?
        .into_iter()
        .map(Job::try_from)
        .collect()
}

/// `POST /v1/jobs` → 202 with the queued job and its `Location`.
pub async fn create(
    caller: Caller,
    State(state): State<AppState>,
    AppJson(body): AppJson<NewJob>,
) -> Result<Response, ApiError> {
    let spec_value = body
        .spec
        .unwrap_or_else(|| serde_json::Value::Object(serde_json::Map::new()));
    let spec_text = spec_value.to_string();
    let spec = JobSpec::from_json(&spec_text)
        .map_err(|e| ApiError::invalid(format!("spec.{}", e.field), e.detail))?;
    if state
        .db
        .get_simulation(caller.scope(), body.simulation)
        .await?
        .is_none()
    {
        return Err(ApiError::invalid(
            "simulation",
            format!("no simulation {}", body.simulation),
        ));
    }
    // Files registered in place and still being checked count: the job waits for them.
    let mut usable = state.db.complete_snapshots(body.simulation).await?;
    usable.extend(state.db.pending_labels(body.simulation, "snapshot").await?);
    for (field, label) in spec.named_labels() {
        if !usable.iter().any(|c| c == label) {
            return Err(ApiError::invalid(
                format!("spec.{field}"),
                format!(
                    "simulation {} has no complete snapshot {label:?}",
                    body.simulation
                ),
            ));
        }
    }
    if let Some(label) = &spec.haloes.label {
        let mut catalogues = state.db.complete_catalogues(body.simulation).await?;
        catalogues.extend(
            state
                .db
                .pending_labels(body.simulation, "catalogue")
                .await?,
        );
        if !catalogues.contains(label) {
            return Err(ApiError::invalid(
                "spec.haloes.label",
                format!(
                    "simulation {} has no complete halo catalogue {label:?}",
                    body.simulation
                ),
            ));
        }
    }
    if usable.is_empty() {
        return Err(ApiError::invalid(
            "simulation",
            format!("simulation {} has no complete snapshot", body.simulation),
        ));
    }
    let id = state
        .db
        .insert_job(caller.id, body.simulation, &spec_text)
        .await?;
    state.workers.notify();
    let job = find_job(&state.db, caller.scope(), id).await?;
    let location = HeaderValue::from_str(&format!("/v1/jobs/{id}")).map_err(anyhow::Error::from)?;
    Ok((
        StatusCode::ACCEPTED,
        [(header::LOCATION, location)],
        axum::Json(job),
    )
        .into_response())
}

/// The query string of `GET /v1/jobs`.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct JobQuery {
    /// Only jobs with this status.
    pub status: Option<String>,
    /// The page.
    #[serde(flatten)]
    pub page: PageQuery,
}

/// `GET /v1/jobs?status=&cursor=&limit=`: the caller's jobs (an admin's: everyone's).
pub async fn list(
    caller: Caller,
    State(state): State<AppState>,
    Query(query): Query<JobQuery>,
) -> Result<axum::Json<Page<Job>>, ApiError> {
    let (after, limit) = query.page.resolve()?;
    if let Some(s) = &query.status
        && uws_phase(s) == "UNKNOWN"
    {
        return Err(ApiError::BadRequest(format!(
            "status must be queued, running, succeeded, failed or cancelled, not {s:?}"
        )));
    }
    let rows = list_jobs(
        &state.db,
        caller.scope(),
        query.status.as_deref(),
        after,
        i64::from(limit) + 1,
    )
    .await?;
    Ok(axum::Json(Page::from_overfetched(rows, limit, |j| j.id)))
}

/// `GET /v1/jobs/{id}`.
pub async fn get(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<Job>, ApiError> {
    Ok(axum::Json(find_job(&state.db, caller.scope(), id).await?))
}

/// `POST /v1/jobs/{id}/cancel`: a queued job is cancelled at once, a running one when its
/// worker next checks; a finished job is a 409.
pub async fn cancel(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<Job>, ApiError> {
    let scope = caller.scope();
    let job = find_job(&state.db, scope, id).await?;
    state.db.request_cancel(id).await?;
    let now = find_job(&state.db, scope, id).await?;
    if matches!(job.status.as_str(), "succeeded" | "failed" | "cancelled") {
        return Err(ApiError::Conflict(format!(
            "job {id} has finished ({})",
            job.status
        )));
    }
    Ok(axum::Json(now))
}
