//! `/v1/jobs`: an analysis job is a [`JobSpec`] run on a simulation's complete snapshots. The
//! spec is validated and every snapshot it names checked at submission; the worker pool
//! ([`super::worker`]) runs it. Jobs are visible to their owner (and admins) only.

use axum::extract::{Path, Query, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use sqlx::{Row, SqlitePool};
use ttt_core::analysis::spec::JobSpec;

use super::AppState;
use super::auth::Caller;
use super::db::{self, Scope};
use super::error::{ApiError, AppJson, JsonBody};
use super::simulations::{Page, PageQuery};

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

macro_rules! job_select {
    ($where:literal) => {
        concat!(
            "SELECT j.id AS id, j.simulation AS simulation, t.name AS owner, j.status AS status,
    j.stage AS stage, j.fraction AS fraction, j.attempts AS attempts,
    j.cancel_requested AS cancel_requested, j.error AS error, j.timings AS timings,
    j.spec AS spec, j.created_at AS created_at, j.started_at AS started_at,
    j.finished_at AS finished_at FROM jobs j JOIN tokens t ON t.id = j.owner ",
            $where
        )
    };
}

fn job_of(row: &sqlx::sqlite::SqliteRow) -> Result<Job, ApiError> {
    let status: String = row.try_get("status")?;
    let spec: String = row.try_get("spec")?;
    let timings: Option<String> = row.try_get("timings")?;
    let started: Option<i64> = row.try_get("started_at")?;
    let finished: Option<i64> = row.try_get("finished_at")?;
    Ok(Job {
        id: row.try_get("id")?,
        simulation: row.try_get("simulation")?,
        owner: row.try_get("owner")?,
        uws_phase: uws_phase(&status),
        status,
        stage: row.try_get("stage")?,
        fraction: row.try_get("fraction")?,
        attempts: row.try_get("attempts")?,
        cancel_requested: row.try_get::<i64, _>("cancel_requested")? == 1,
        error: row.try_get("error")?,
        timings: timings.and_then(|t| serde_json::from_str(&t).ok()),
        spec: serde_json::from_str(&spec).map_err(anyhow::Error::from)?,
        created_at: db::rfc3339(row.try_get("created_at")?),
        started_at: started.map(db::rfc3339),
        finished_at: finished.map(db::rfc3339),
    })
}

/// Job `id` if the scope may see it.
///
/// # Errors
/// Database errors, or 404.
pub async fn find_job(pool: &SqlitePool, scope: Scope, id: i64) -> Result<Job, ApiError> {
    let row = sqlx::query(job_select!("WHERE j.id = ?1 AND (?2 OR j.owner = ?3)"))
        .bind(id)
        .bind(scope.admin)
        .bind(scope.owner)
        .fetch_optional(pool)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no job {id}")))?;
    job_of(&row)
}

/// The status of a job the scope may see (the result routes need no more of the row).
///
/// # Errors
/// 404 when the scope may not see the job; database errors.
pub async fn find_job_status(pool: &SqlitePool, scope: Scope, id: i64) -> Result<String, ApiError> {
    sqlx::query_scalar("SELECT status FROM jobs WHERE id = ?1 AND (?2 OR owner = ?3)")
        .bind(id)
        .bind(scope.admin)
        .bind(scope.owner)
        .fetch_optional(pool)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no job {id}")))
}

/// The scope's jobs after id `after` in id order, of `status` if given, at most `limit`.
///
/// # Errors
/// Database errors, or a stored row that cannot be read.
pub async fn list_jobs(
    pool: &SqlitePool,
    scope: Scope,
    status: Option<&str>,
    after: i64,
    limit: i64,
) -> Result<Vec<Job>, ApiError> {
    let rows = sqlx::query(job_select!(
        "WHERE j.id > ?1 AND (?2 OR j.owner = ?3) AND (?4 IS NULL OR j.status = ?4)
         ORDER BY j.id LIMIT ?5"
    ))
    .bind(after)
    .bind(scope.admin)
    .bind(scope.owner)
    .bind(status)
    .bind(limit)
    .fetch_all(pool)
    .await?;
    rows.iter().map(job_of).collect()
}

/// The labels of the simulation's complete snapshots, in the order they were created.
///
/// # Errors
/// Database errors.
pub async fn complete_snapshots(
    pool: &SqlitePool,
    simulation: i64,
) -> Result<Vec<String>, sqlx::Error> {
    complete_of_kind(pool, simulation, "snapshot").await
}

/// The labels of a simulation's complete halo catalogues, in upload order.
///
/// # Errors
/// Database errors.
pub async fn complete_catalogues(
    pool: &SqlitePool,
    simulation: i64,
) -> Result<Vec<String>, sqlx::Error> {
    complete_of_kind(pool, simulation, "catalogue").await
}

async fn complete_of_kind(
    pool: &SqlitePool,
    simulation: i64,
    kind: &str,
) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar(
        "SELECT label FROM snapshots WHERE simulation = ?1 AND complete = 1 AND kind = ?2
         ORDER BY rowid",
    )
    .bind(simulation)
    .bind(kind)
    .fetch_all(pool)
    .await
}

/// The snapshots a job loads: every complete one unless the spec lists the others, else just
/// those it names (in the simulation's order).
pub fn job_labels(spec: &JobSpec, complete: &[String]) -> Vec<String> {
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
    if db::get_simulation(&state.pool, caller.scope(), body.simulation)
        .await?
        .is_none()
    {
        return Err(ApiError::invalid(
            "simulation",
            format!("no simulation {}", body.simulation),
        ));
    }
    let complete = complete_snapshots(&state.pool, body.simulation).await?;
    for (field, label) in spec.named_labels() {
        if !complete.iter().any(|c| c == label) {
            return Err(ApiError::invalid(
                format!("spec.{field}"),
                format!(
                    "simulation {} has no complete snapshot {label:?}",
                    body.simulation
                ),
            ));
        }
    }
    if let Some(label) = &spec.haloes.label
        && !complete_catalogues(&state.pool, body.simulation)
            .await?
            .contains(label)
    {
        return Err(ApiError::invalid(
            "spec.haloes.label",
            format!(
                "simulation {} has no complete halo catalogue {label:?}",
                body.simulation
            ),
        ));
    }
    if complete.is_empty() {
        return Err(ApiError::invalid(
            "simulation",
            format!("simulation {} has no complete snapshot", body.simulation),
        ));
    }
    let id = sqlx::query(
        "INSERT INTO jobs (owner, simulation, spec, status, created_at)
         VALUES (?1, ?2, ?3, 'queued', ?4)",
    )
    .bind(caller.id)
    .bind(body.simulation)
    .bind(&spec_text)
    .bind(db::now_ms())
    .execute(&state.pool)
    .await?
    .last_insert_rowid();
    state.workers.notify();
    let job = find_job(&state.pool, caller.scope(), id).await?;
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
    /// The `next_cursor` of the previous page.
    pub cursor: Option<String>,
    /// Page size.
    pub limit: Option<u32>,
}

/// `GET /v1/jobs?status=&cursor=&limit=`: the caller's jobs (an admin's: everyone's).
pub async fn list(
    caller: Caller,
    State(state): State<AppState>,
    Query(query): Query<JobQuery>,
) -> Result<axum::Json<Page<Job>>, ApiError> {
    let (after, limit) = PageQuery {
        cursor: query.cursor.clone(),
        limit: query.limit,
    }
    .resolve()?;
    if let Some(s) = &query.status
        && uws_phase(s) == "UNKNOWN"
    {
        return Err(ApiError::BadRequest(format!(
            "status must be queued, running, succeeded, failed or cancelled, not {s:?}"
        )));
    }
    let rows = list_jobs(
        &state.pool,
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
    Ok(axum::Json(find_job(&state.pool, caller.scope(), id).await?))
}

/// `POST /v1/jobs/{id}/cancel`: a queued job is cancelled at once, a running one when its
/// worker next checks; a finished job is a 409.
pub async fn cancel(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<Job>, ApiError> {
    let scope = caller.scope();
    let job = find_job(&state.pool, scope, id).await?;
    sqlx::query(
        "UPDATE jobs SET
             status = CASE WHEN status = 'queued' THEN 'cancelled' ELSE status END,
             finished_at = CASE WHEN status = 'queued' THEN ?2 ELSE finished_at END,
             cancel_requested = CASE WHEN status = 'running' THEN 1 ELSE cancel_requested END
         WHERE id = ?1 AND status IN ('queued', 'running')",
    )
    .bind(id)
    .bind(db::now_ms())
    .execute(&state.pool)
    .await?;
    let now = find_job(&state.pool, scope, id).await?;
    if matches!(job.status.as_str(), "succeeded" | "failed" | "cancelled") {
        return Err(ApiError::Conflict(format!(
            "job {id} has finished ({})",
            job.status
        )));
    }
    Ok(axum::Json(now))
}
