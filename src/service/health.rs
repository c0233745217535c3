//! Liveness, readiness and the API description: the routes that need no token.

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::AppState;
use super::db;
use super::error::ApiError;

/// The OpenAPI 3.1 document of the API, as committed in `openapi/openapi.json`.
pub const OPENAPI_JSON: &str = include_str!("../../openapi/openapi.json");

/// `GET /healthz`: the process is up.
pub async fn healthz() -> impl IntoResponse {
    axum::Json(serde_json::json!({"status": "ok"}))
}

/// `GET /readyz`: the database answers `SELECT 1` (503 otherwise).
pub async fn readyz(State(state): State<AppState>) -> Result<impl IntoResponse, ApiError> {
    match db::ping(&state.pool).await {
        Ok(()) => Ok(axum::Json(
            serde_json::json!({"status": "ready", "database": "ok"}),
        )),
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
