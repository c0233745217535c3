//! Liveness, readiness and the API description: the routes that need no token.

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::AppState;
use super::db::RunTimes;
use super::error::ApiError;
use super::uploads::UploadOutcome;

/// The OpenAPI 3.1 document of the API, as committed in `openapi/openapi.json`.
pub const OPENAPI_JSON: &str = include_str!("../../openapi/openapi.json");

/// `GET /healthz`: the process is up.
pub async fn healthz() -> impl IntoResponse {
    axum::Json(serde_json::json!({"status": "ok"}))
}

/// `GET /readyz`: the database answers `SELECT 1` and every analysis worker is alive (503
/// otherwise); also says where jobs run and each job's memory and thread limits.
pub async fn readyz(State(state): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    let (started, exited) = state.workers.counts();
    if exited > 0 {
        return Err(ApiError::Unavailable(format!(
            "{exited} of {started} analysis workers have stopped"
        )));
    }
    match state.db.ping().await {
        Ok(()) => Ok(axum::Json(serde_json::json!({
            "status": "ready",
            "database": "ok",
            "workers": started,
            "executor": state.executor.info(),
        }))),
        Err(e) => {
            tracing::warn!(error = %e, "readiness check failed");
            Err(ApiError::Unavailable(
                "the database is not reachable".into(),
            ))
        }
    }
}

/// `GET /openapi.json`.
pub async fn openapi() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI_JSON)
}

/// `GET /metrics`: Prometheus text: jobs by status, the queue depth, the summed run time
/// and count of finished jobs, live workers, each job's memory and thread limits, and upload
/// requests and bytes by outcome.
pub async fn metrics(State(state): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    use std::fmt::Write as _;
    let counts = state.db.job_counts().await?;
    let RunTimes { sum_ms, count } = state.db.run_times().await?;
    let (started, exited) = state.workers.counts();
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# HELP ttt_jobs Jobs by status.\n# TYPE ttt_jobs gauge"
    );
    for status in ["queued", "running", "succeeded", "failed", "cancelled"] {
        let n = counts.iter().find(|(s, _)| s == status).map_or(0, |c| c.1);
        let _ = writeln!(out, "ttt_jobs{{status=\"{status}\"}} {n}");
    }
    let queued = counts
        .iter()
        .find(|(s, _)| s == "queued")
        .map_or(0, |c| c.1);
    let _ = writeln!(
        out,
        "# HELP ttt_queue_depth Jobs waiting for a worker.\n# TYPE ttt_queue_depth gauge\nttt_queue_depth {queued}"
    );
    let _ = writeln!(
        out,
        "# HELP ttt_job_duration_seconds Run time of succeeded jobs.\n# TYPE ttt_job_duration_seconds summary\nttt_job_duration_seconds_sum {}\nttt_job_duration_seconds_count {count}",
        sum_ms.unwrap_or(0) as f64 / 1000.0
    );
    let _ = writeln!(
        out,
        "# HELP ttt_workers_alive Analysis worker threads running.\n# TYPE ttt_workers_alive gauge\nttt_workers_alive {}",
        started - exited
    );
    let executor = state.executor.info();
    let _ = writeln!(
        out,
        "# HELP ttt_job_memory_limit_bytes Each job process's address-space limit (0: none).\n# TYPE ttt_job_memory_limit_bytes gauge\nttt_job_memory_limit_bytes {}",
        executor.job_memory_bytes.unwrap_or(0)
    );
    let _ = writeln!(
        out,
        "# HELP ttt_job_threads Threads of each job process's analysis.\n# TYPE ttt_job_threads gauge\nttt_job_threads {}",
        executor.job_threads
    );
    let uploads = UploadOutcome::ALL.map(|o| (o, state.uploads.stats.get(o)));
    for (name, help, bytes) in [
        (
            "ttt_uploads_total",
            "Snapshot upload requests since the start, by outcome.",
            false,
        ),
        (
            "ttt_upload_bytes_total",
            "Upload body bytes received in full since the start, by outcome.",
            true,
        ),
    ] {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} counter");
        for (outcome, (requests, received)) in uploads {
            let value = if bytes { received } else { requests };
            let _ = writeln!(out, "{name}{{outcome=\"{}\"}} {value}", outcome.label());
        }
    }
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out))
}
