//! The result routes of a succeeded job (409 for any other): the whole document as stored,
//! byte for byte what `ttt analyze --out` writes, and its parts. Each request parses the
//! stored document once.
//!
//! A histogram is named by its index in the document's `histograms` array
//! (`/histograms/0`, …), or by `{table}:{index}` of the table row it belongs to
//! (`/histograms/amplitude:3`), matched on the row's key.

use axum::extract::{Path, Query, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::Value;
use sqlx::Row;

use super::AppState;
use super::auth::Caller;
use super::error::ApiError;
use super::jobs::find_job;
use super::simulations::{Page, PageQuery};

/// 404 unless the scope may see the job, 409 unless it has succeeded.
async fn check_succeeded(state: &AppState, caller: &Caller, id: i64) -> Result<(), ApiError> {
    let job = find_job(&state.pool, caller.scope(), id).await?;
    if job.status != "succeeded" {
        return Err(ApiError::Conflict(format!(
            "job {id} has no result: it is {}",
            job.status
        )));
    }
    Ok(())
}

/// The stored document's text, once the scope may see the job and it has succeeded.
async fn document_text(state: &AppState, caller: &Caller, id: i64) -> Result<String, ApiError> {
    check_succeeded(state, caller, id).await?;
    sqlx::query_scalar("SELECT document FROM job_results WHERE job = ?1")
        .bind(id)
        .fetch_optional(&state.pool)
        .await?
        .ok_or_else(|| anyhow::anyhow!("job {id} succeeded without a stored result").into())
}

async fn document(state: &AppState, caller: &Caller, id: i64) -> Result<Value, ApiError> {
    let text = document_text(state, caller, id).await?;
    serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("job {id}: stored result unreadable: {e}").into())
}

/// `GET /v1/jobs/{id}/result`: the document as stored.
pub async fn result(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<Response, ApiError> {
    let text = document_text(&state, &caller, id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], text).into_response())
}

/// The query string of `/haloes`.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct HaloQuery {
    /// The `next_cursor` of the previous page.
    pub cursor: Option<String>,
    /// Page size.
    pub limit: Option<u32>,
    /// Only haloes with at least this many bound particles.
    pub min_particles: Option<i64>,
    /// Only haloes with at most this many bound particles.
    pub max_particles: Option<i64>,
}

/// `GET /v1/jobs/{id}/haloes?cursor=&limit=&min_particles=&max_particles=`: the halo records in
/// document order (`idx`), with keyset pagination.
pub async fn haloes(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<HaloQuery>,
) -> Result<axum::Json<Page<Value>>, ApiError> {
    // The pages come from job_haloes; the document itself is not read.
    check_succeeded(&state, &caller, id).await?;
    // The cursor is the document position to continue from (0 for the first page).
    let (from, limit) = PageQuery {
        cursor: q.cursor.clone(),
        limit: q.limit,
    }
    .resolve()?;
    let rows = sqlx::query(
        "SELECT idx, record FROM job_haloes
         WHERE job = ?1 AND idx >= ?2 AND (?3 IS NULL OR n_bound >= ?3)
           AND (?4 IS NULL OR n_bound <= ?4)
         ORDER BY idx LIMIT ?5",
    )
    .bind(id)
    .bind(from)
    .bind(q.min_particles)
    .bind(q.max_particles)
    .bind(i64::from(limit) + 1)
    .fetch_all(&state.pool)
    .await?;
    let more = rows.len() > limit as usize;
    let mut items = Vec::with_capacity(rows.len());
    let mut last = None;
    for row in rows.iter().take(limit as usize) {
        let idx: i64 = row.try_get("idx")?;
        let record: String = row.try_get("record")?;
        items.push(serde_json::from_str(&record).map_err(anyhow::Error::from)?);
        last = Some(idx);
    }
    let next_cursor = more.then(|| last.map(|i| (i + 1).to_string())).flatten();
    Ok(axum::Json(Page { items, next_cursor }))
}

macro_rules! part_route {
    ($(#[$doc:meta])* $name:ident, $($key:literal),+) => {
        $(#[$doc])*
        pub async fn $name(
            caller: Caller,
            State(state): State<AppState>,
            Path(id): Path<i64>,
        ) -> Result<axum::Json<Value>, ApiError> {
            let mut doc = document(&state, &caller, id).await?;
            let mut part = &mut doc;
            $( part = &mut part[$key]; )+
            Ok(axum::Json(part.take()))
        }
    };
}

part_route!(
    /// `GET /v1/jobs/{id}/tables/amplitude`: Table 1's rows.
    amplitude_table, "tables", "amplitude"
);
part_route!(
    /// `GET /v1/jobs/{id}/tables/angle`: Table 2's rows.
    angle_table, "tables", "angle"
);
part_route!(
    /// `GET /v1/jobs/{id}/evolution`.
    evolution, "evolution"
);
part_route!(
    /// `GET /v1/jobs/{id}/subsamples`.
    subsamples, "subsamples"
);
part_route!(
    /// `GET /v1/jobs/{id}/unbinding`.
    unbinding, "unbinding"
);

/// The fields that name a table row and its histogram.
const ROW_KEY: [&str; 5] = ["comparison", "method", "z", "z_pair", "stopping"];

/// `GET /v1/jobs/{id}/histograms/{name}`: by index, or `table:row` (see the module docs).
pub async fn histogram(
    caller: Caller,
    State(state): State<AppState>,
    Path((id, name)): Path<(i64, String)>,
) -> Result<axum::Json<Value>, ApiError> {
    let mut doc = document(&state, &caller, id).await?;
    let histograms = doc["histograms"].take();
    let list = histograms.as_array().cloned().unwrap_or_default();
    let found = match name.split_once(':') {
        None => name
            .parse::<usize>()
            .ok()
            .and_then(|i| list.get(i).cloned()),
        Some((table, row)) => {
            let row = row
                .parse::<usize>()
                .ok()
                .and_then(|i| doc["tables"][table].get(i));
            row.and_then(|row| {
                list.iter()
                    .find(|h| h["table"] == table && ROW_KEY.iter().all(|k| h[k] == row[k]))
                    .cloned()
            })
        }
    };
    found
        .map(axum::Json)
        .ok_or_else(|| ApiError::NotFound(format!("job {id} has no histogram {name:?}")))
}

/// The query string of `/correlations`.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct CorrelationQuery {
    /// Only the variant with this name.
    pub variant: Option<String>,
    /// `eta` or `eta2`: keep only that statistic (and its error) in each bin.
    pub statistic: Option<String>,
}

/// `GET /v1/jobs/{id}/correlations?variant=&statistic=`: the document's `correlations`, its
/// sets' variants filtered by name and their bins to one statistic.
pub async fn correlations(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<CorrelationQuery>,
) -> Result<axum::Json<Value>, ApiError> {
    let drop_keys: &[&str] = match q.statistic.as_deref() {
        None => &[],
        Some("eta") => &["eta2", "eta2_error"],
        Some("eta2") => &["eta", "eta_error"],
        Some(s) => {
            return Err(ApiError::BadRequest(format!(
                "statistic must be eta or eta2, not {s:?}"
            )));
        }
    };
    let mut doc = document(&state, &caller, id).await?;
    let mut correlations = doc["correlations"].take();
    if let Some(sets) = correlations["sets"].as_array_mut() {
        for set in sets {
            if let Some(variants) = set["variants"].as_array_mut() {
                if let Some(name) = &q.variant {
                    variants.retain(|v| v["name"] == name.as_str());
                }
                for v in variants {
                    for bin in v["bins"].as_array_mut().into_iter().flatten() {
                        if let Some(o) = bin.as_object_mut() {
                            for k in drop_keys {
                                o.remove(*k);
                            }
                        }
                    }
                }
            }
        }
    }
    Ok(axum::Json(correlations))
}

/// `GET /v1/jobs/{id}/models`: per correlation set, its selection and alignment-model fits.
pub async fn models(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<Value>, ApiError> {
    let doc = document(&state, &caller, id).await?;
    let sets = doc["correlations"]["sets"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let models: Vec<Value> = sets
        .into_iter()
        .map(|s| {
            serde_json::json!({
                "selection": s["selection"],
                "figure": s["figure"],
                "models": s["models"],
                "direct": s["direct"],
            })
        })
        .collect();
    Ok(axum::Json(Value::Array(models)))
}
