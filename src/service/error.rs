//! The one place where errors become HTTP responses: [`ApiError`] and its RFC 9457
//! `application/problem+json` bodies `{type, title, status, detail}`.
//!
//! Handlers return `Result<_, ApiError>`; request bodies go through [`AppJson`], so a body that
//! does not fit its type names the offending field; and [`problem_for_plain_errors`] rewrites
//! every other error response (axum's own rejections, unknown routes and methods, the body
//! limit and the timeout of the tower layers) into the same shape, so no client ever sees an
//! error in another format.

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;
use ttt_core::analysis::spec::kind_of;

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// Everything a request can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// No usable credentials (401, with `WWW-Authenticate: Bearer`).
    #[error("{0}")]
    Unauthorized(String),
    /// The caller's token may not do this (403).
    #[error("{0}")]
    Forbidden(String),
    /// The resource does not exist, or belongs to someone else (404).
    #[error("{0}")]
    NotFound(String),
    /// The request conflicts with the resource's state (409).
    #[error("{0}")]
    Conflict(String),
    /// A request that cannot be parsed at all (400).
    #[error("{0}")]
    BadRequest(String),
    /// A well-formed body whose content is invalid, naming the field (422).
    #[error("{field}: {detail}")]
    Unprocessable {
        /// The JSON path of the field, e.g. `cosmology.omega_m`.
        field: String,
        /// What is wrong with it.
        detail: String,
    },
    /// The body is larger than the route accepts (413).
    #[error("{0}")]
    PayloadTooLarge(String),
    /// The body is not JSON (415).
    #[error("{0}")]
    UnsupportedMediaType(String),
    /// No representation the route has is one the request's `Accept` takes (406).
    #[error("{0}")]
    NotAcceptable(String),
    /// The caller has too much in progress already (429, with `Retry-After`).
    #[error("{detail}")]
    TooManyRequests {
        /// What is in progress, and what limit it reached.
        detail: String,
        /// When to try again (seconds).
        retry_after_secs: u64,
    },
    /// A dependency (the database) is not available (503).
    #[error("{0}")]
    Unavailable(String),
    /// Anything else: logged with its cause, answered as a bare 500.
    #[error(transparent)]
    Internal(#[from] anyhow::Error),
}

impl From<super::db::DbError> for ApiError {
    fn from(e: super::db::DbError) -> Self {
        Self::Internal(anyhow::Error::new(e).context("database"))
    }
}

impl ApiError {
    /// The HTTP status.
    pub fn status(&self) -> StatusCode {
        match self {
            Self::Unauthorized(_) => StatusCode::UNAUTHORIZED,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::BadRequest(_) => StatusCode::BAD_REQUEST,
            Self::Unprocessable { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            Self::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            Self::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::NotAcceptable(_) => StatusCode::NOT_ACCEPTABLE,
            Self::TooManyRequests { .. } => StatusCode::TOO_MANY_REQUESTS,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// A field's invalid value (422).
    pub fn invalid(field: impl Into<String>, detail: impl Into<String>) -> Self {
        Self::Unprocessable {
            field: field.into(),
            detail: detail.into(),
        }
    }
}

/// The problem type URN and title of a status.
fn problem_kind(status: StatusCode) -> (&'static str, &'static str) {
    match status.as_u16() {
        400 => ("bad-request", "Bad request"),
        401 => ("unauthorized", "Unauthorized"),
        403 => ("forbidden", "Forbidden"),
        404 => ("not-found", "Not found"),
        405 => ("method-not-allowed", "Method not allowed"),
        406 => ("not-acceptable", "Not acceptable"),
        408 | 504 => ("timeout", "Request timed out"),
        409 => ("conflict", "Conflict"),
        413 => ("payload-too-large", "Payload too large"),
        415 => ("unsupported-media-type", "Unsupported media type"),
        422 => ("invalid", "Invalid request"),
        429 => ("too-many-requests", "Too many requests"),
        503 => ("unavailable", "Service unavailable"),
        500 => ("internal", "Internal server error"),
        s if s < 500 => ("client-error", "Client error"),
        _ => ("server-error", "Server error"),
    }
}

/// A problem+json response.
pub fn problem(status: StatusCode, detail: &str) -> Response {
    problem_with_field(status, detail, None)
}

/// A problem+json response; a 422 also names the `field` on its own.
fn problem_with_field(status: StatusCode, detail: &str, field: Option<&str>) -> Response {
    let (kind, title) = problem_kind(status);
    let mut body = serde_json::json!({
        "type": format!("urn:tidal-torque:problem:{kind}"),
        "title": title,
        "status": status.as_u16(),
        "detail": detail,
    });
    if let Some(field) = field {
        body["field"] = field.into();
    }
    let mut response = (status, body.to_string()).into_response();
    response
        .headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    response
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let detail = match &self {
            Self::Internal(e) => {
                tracing::error!(error = format!("{e:#}"), "internal error");
                "internal error (logged on the server)".to_string()
            }
            other => other.to_string(),
        };
        let field = match &self {
            Self::Unprocessable { field, .. } => Some(field.as_str()),
            _ => None,
        };
        let mut response = problem_with_field(status, &detail, field);
        if status == StatusCode::UNAUTHORIZED {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"tidal-torque\""),
            );
        }
        if let Self::TooManyRequests {
            retry_after_secs, ..
        } = &self
        {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(*retry_after_secs));
        }
        response
    }
}

/// A JSON request body: `Content-Type: application/json` required, syntax errors 400, a body
/// that does not fit `T` (unknown fields, wrong types, missing fields) 422 naming the field by
/// its path, a body over the route's limit 413.
#[derive(Debug, Clone, Copy, Default)]
pub struct AppJson<T>(pub T);

/// A request body type: which of its fields must be JSON objects (or `null`). serde would
/// also build a struct from an array of its fields in order; a body or object field given as
/// an array is refused instead.
pub trait JsonBody: DeserializeOwned {
    /// Top-level fields that hold objects.
    const OBJECT_FIELDS: &'static [&'static str] = &[];
}

impl<T, S> FromRequest<S> for AppJson<T>
where
    T: JsonBody,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let is_json = req
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.split(';').next())
            .is_some_and(|mime| {
                let mime = mime.trim().to_ascii_lowercase();
                mime == "application/json" || mime.ends_with("+json")
            });
        if !is_json {
            return Err(ApiError::UnsupportedMediaType(
                "the body must be JSON (Content-Type: application/json)".into(),
            ));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|rejection| {
            if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::PayloadTooLarge(rejection.body_text())
            } else {
                ApiError::BadRequest(rejection.body_text())
            }
        })?;
        parse_json(&bytes).map(AppJson)
    }
}

/// Parses a JSON document into `T`: 400 for bad syntax, 422 naming the field for content.
///
/// # Errors
/// As above.
pub fn parse_json<T: JsonBody>(bytes: &[u8]) -> Result<T, ApiError> {
    let value: serde_json::Value = serde_json::from_slice(bytes)
        .map_err(|e| ApiError::BadRequest(format!("the body is not valid JSON: {e}")))?;
    let Some(object) = value.as_object() else {
        return Err(ApiError::invalid(
            "(body)",
            format!("expected an object, not {}", kind_of(&value)),
        ));
    };
    for &key in T::OBJECT_FIELDS {
        match object.get(key) {
            None | Some(serde_json::Value::Null | serde_json::Value::Object(_)) => {}
            Some(other) => {
                return Err(ApiError::invalid(
                    key,
                    format!("expected an object, not {}", kind_of(other)),
                ));
            }
        }
    }
    serde_path_to_error::deserialize(value).map_err(|e| {
        let path = e.path().to_string();
        let detail = e.into_inner().to_string();
        // A missing field is reported at its parent; name the field itself.
        let missing = detail
            .strip_prefix("missing field `")
            .and_then(|rest| rest.split_once('`'))
            .map(|(name, _)| name);
        let field = match (path.as_str(), missing) {
            (".", Some(name)) => name.to_string(),
            (".", None) => "(body)".to_string(),
            (parent, Some(name)) => format!("{parent}.{name}"),
            (_, None) => path,
        };
        ApiError::invalid(field, detail)
    })
}

/// Middleware: every error response (status ≥ 400) that is not already problem+json becomes
/// one, keeping a short plain-text body as its `detail`. This catches what never reaches
/// [`ApiError`]: unknown routes (404), wrong methods (405), axum's rejections of paths and
/// query strings, and the responses of the body-limit and timeout layers.
pub async fn problem_for_plain_errors(request: Request, next: Next) -> Response {
    let response = next.run(request).await;
    let status = response.status();
    // The dashboard's error pages are HTML for a browser and stay so.
    let html = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("text/html"));
    if status.as_u16() < 400 || html || is_problem(&response) {
        return response;
    }
    let (parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 4096)
        .await
        .map(|b| String::from_utf8_lossy(&b).trim().to_string())
        .unwrap_or_default();
    let detail = if text.is_empty() {
        match status {
            StatusCode::NOT_FOUND => "no such route".to_string(),
            StatusCode::METHOD_NOT_ALLOWED => "the route does not allow this method".to_string(),
            StatusCode::PAYLOAD_TOO_LARGE => "the body is larger than this route accepts".into(),
            StatusCode::SERVICE_UNAVAILABLE | StatusCode::REQUEST_TIMEOUT => {
                "the request took too long".to_string()
            }
            s => s.canonical_reason().unwrap_or("error").to_string(),
        }
    } else {
        text
    };
    let mut fresh = problem(status, &detail);
    // Keep headers such as `Allow` on a 405; the body's type and length are the new ones.
    for (name, value) in &parts.headers {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            fresh.headers_mut().insert(name.clone(), value.clone());
        }
    }
    fresh
}

fn is_problem(response: &Response) -> bool {
    response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with(PROBLEM_JSON))
}
