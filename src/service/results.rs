//! The result routes of a succeeded job (409 for any other): the whole document as stored,
//! byte for byte what `ttt analyze --out` writes, and its parts. The parts are serialized
//! once, by [`result_parts`] when the result is written, so a read is one row of `job_parts`
//! (only a filtered `/correlations` parses its part).
//!
//! Tables, histograms, the correlations and the per-halo records also come as CSV
//! (`Accept: text/csv` or `?format=csv`, see [`super::negotiate`]), columns named as
//! [`crate::tabular`] names them; the records also as HDF5 (`/haloes.hdf5`).
//!
//! A histogram is named by its index in the document's `histograms` array
//! (`/histograms/0`, …), or by `{table}:{index}` of the table row it belongs to
//! (`/histograms/amplitude:3`), matched on the row's key.

use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::Value;

use super::AppState;
use super::auth::Caller;
use super::error::ApiError;
use super::jobs::find_job_status;
use super::negotiate::{CSV, Format, FormatQuery, choose};
use super::page::PageQuery;
use super::parts::{PARTS_VERSION, result_parts};
use crate::tabular::{
    CORRELATION_ORDER, EVOLUTION_ORDER, HISTOGRAM_ORDER, TABLE_ROW_ORDER, UNBINDING_ORDER,
};

/// 404 unless the scope may see the job, 409 unless it has succeeded.
async fn check_succeeded(state: &AppState, caller: &Caller, id: i64) -> Result<(), ApiError> {
    let status = find_job_status(&state.db, caller.scope(), id).await?;
    if status != "succeeded" {
        return Err(ApiError::Conflict(format!(
            "job {id} has no result: it is {status}"
        )));
    }
    Ok(())
}

/// The stored document's text, once the scope may see the job and it has succeeded.
pub(crate) async fn document_text(
    state: &AppState,
    caller: &Caller,
    id: i64,
) -> Result<String, ApiError> {
    check_succeeded(state, caller, id).await?;
    stored_document(state, id).await
}

async fn stored_document(state: &AppState, id: i64) -> Result<String, ApiError> {
    state
        .db
        .result_document(id)
        .await?
        .ok_or_else(|| anyhow::anyhow!("job {id} succeeded without a stored result").into())
}

/// One stored part of a succeeded job, `None` if the result has no such part. A job whose
/// parts are missing or of an older [`PARTS_VERSION`] gets them from its document now.
async fn part_text(
    state: &AppState,
    caller: &Caller,
    id: i64,
    name: &str,
) -> Result<Option<String>, ApiError> {
    check_succeeded(state, caller, id).await?;
    let body = state.db.result_part(id, name).await?;
    if body.is_some() {
        return Ok(body);
    }
    let version = state.db.result_part(id, "version").await?;
    if version.as_deref() == Some(PARTS_VERSION) {
        return Ok(None);
    }
    let text = stored_document(state, id).await?;
    let doc: Value = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("job {id}: stored result unreadable: {e}"))?;
    let parts = result_parts(&doc)
        .map_err(|e| anyhow::anyhow!("job {id}: the result's parts cannot be serialized: {e}"))?;
    state.db.replace_result_parts(id, &parts).await?;
    Ok(parts.into_iter().find(|(p, _)| p == name).map(|(_, b)| b))
}

/// A part that every result has.
async fn required_part(
    state: &AppState,
    caller: &Caller,
    id: i64,
    name: &str,
) -> Result<String, ApiError> {
    part_text(state, caller, id, name)
        .await?
        .ok_or_else(|| anyhow::anyhow!("job {id}: the result part {name} is missing").into())
}

fn json_text(text: String) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], text).into_response()
}

fn csv_text(text: String) -> Response {
    ([(header::CONTENT_TYPE, CSV)], text).into_response()
}

/// A part as JSON, or as the CSV of the records `rows` draws from it.
fn part_as(
    format: Format,
    text: String,
    rows: fn(&Value) -> Vec<Value>,
    order: &[&str],
) -> Result<Response, ApiError> {
    match format {
        Format::Json => Ok(json_text(text)),
        Format::Csv => {
            let part: Value = serde_json::from_str(&text).map_err(anyhow::Error::from)?;
            Ok(csv_text(crate::tabular::records_csv(&rows(&part), order)))
        }
    }
}

/// The elements of an array part.
fn elements(v: &Value) -> Vec<Value> {
    v.as_array().cloned().unwrap_or_default()
}

/// `GET /v1/jobs/{id}/result`: the document as stored.
pub async fn result(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
    headers: HeaderMap,
    Query(q): Query<FormatQuery>,
) -> Result<Response, ApiError> {
    choose(&headers, q.format.as_deref(), false)?;
    let text = document_text(&state, &caller, id).await?;
    Ok(([(header::CONTENT_TYPE, "application/json")], text).into_response())
}

/// The query string of `/haloes`.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct HaloQuery {
    /// The page; its cursor is the document position to continue from.
    #[serde(flatten)]
    pub page: PageQuery,
    /// Only haloes with at least this many bound particles (a negative count is a 400).
    pub min_particles: Option<u64>,
    /// Only haloes with at most this many bound particles.
    pub max_particles: Option<u64>,
    /// `json` or `csv` (see [`super::negotiate`]).
    pub format: Option<String>,
}

/// Particle counts beyond i64 select as i64::MAX does.
fn saturating_i64(n: u64) -> i64 {
    i64::try_from(n).unwrap_or(i64::MAX)
}

/// `GET /v1/jobs/{id}/haloes?cursor=&limit=&min_particles=&max_particles=`: the halo records in
/// document order (`idx`), with keyset pagination.
pub async fn haloes(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<HaloQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let format = choose(&headers, q.format.as_deref(), true)?;
    // The pages come from job_haloes, their records passed on as stored.
    check_succeeded(&state, &caller, id).await?;
    if format == Format::Csv {
        return haloes_csv(&state, id, &q).await;
    }
    // The cursor is the document position to continue from (0 for the first page).
    let (from, limit) = q.page.resolve()?;
    let rows = state
        .db
        .halo_page(
            id,
            from,
            q.min_particles.map(saturating_i64),
            q.max_particles.map(saturating_i64),
            i64::from(limit) + 1,
        )
        .await?;
    let more = rows.len() > limit as usize;
    // The records are JSON the worker serialized: they are joined as they are, neither
    // parsed nor re-encoded.
    let mut body = String::from("{\"items\":[");
    let mut last = None;
    for (k, row) in rows.iter().take(limit as usize).enumerate() {
        if k > 0 {
            body.push(',');
        }
        body.push_str(&row.record);
        last = Some(row.idx);
    }
    let next_cursor = more.then(|| last.map(|i| (i + 1).to_string())).flatten();
    body.push_str("],\"next_cursor\":");
    body.push_str(&serde_json::to_string(&next_cursor).map_err(anyhow::Error::from)?);
    body.push('}');
    Ok(json_text(body))
}

/// Every record of a job passing the query's cuts, in one CSV (no pages: its columns are
/// those of every record).
async fn haloes_csv(state: &AppState, id: i64, q: &HaloQuery) -> Result<Response, ApiError> {
    let records = all_records(state, id, q).await?;
    Ok(csv_text(crate::tabular::records_csv(
        &records,
        &crate::tabular::halo_order(),
    )))
}

async fn all_records(state: &AppState, id: i64, q: &HaloQuery) -> Result<Vec<Value>, ApiError> {
    let rows = state
        .db
        .halo_page(
            id,
            0,
            q.min_particles.map(saturating_i64),
            q.max_particles.map(saturating_i64),
            i64::MAX,
        )
        .await?;
    rows.iter()
        .map(|r| serde_json::from_str(&r.record).map_err(|e| anyhow::anyhow!("{e}").into()))
        .collect()
}

/// `GET /v1/jobs/{id}/haloes.hdf5?min_particles=&max_particles=`: the records passing the cuts
/// as HDF5 ([`crate::tabular::haloes_hdf5`]).
pub async fn haloes_hdf5(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<HaloQuery>,
) -> Result<Response, ApiError> {
    if q.format.is_some() {
        return Err(ApiError::BadRequest(
            "haloes.hdf5 is HDF5 only; format= belongs to /haloes".into(),
        ));
    }
    let text = document_text(&state, &caller, id).await?;
    let doc: Value = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("job {id}: stored result unreadable: {e}"))?;
    // The records are the document's own (already parsed for the file's attributes), cut as
    // the halo pages cut them.
    let bound = |h: &Value| h["n_bound"].as_u64().unwrap_or(0);
    let records: Vec<Value> = doc["haloes"]
        .as_array()
        .into_iter()
        .flatten()
        .filter(|h| q.min_particles.is_none_or(|m| bound(h) >= m))
        .filter(|h| q.max_particles.is_none_or(|m| bound(h) <= m))
        .cloned()
        .collect();
    let bytes = tokio::task::spawn_blocking(move || {
        crate::tabular::haloes_hdf5(
            &records,
            &crate::tabular::document_attributes(&doc, Some(id)),
        )
    })
    .await
    .map_err(|e| anyhow::anyhow!("writing HDF5 failed: {e}"))??;
    Ok((
        [
            (header::CONTENT_TYPE, "application/x-hdf5".to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"job-{id}-haloes.hdf5\""),
            ),
        ],
        bytes,
    )
        .into_response())
}

macro_rules! part_route {
    ($(#[$doc:meta])* $name:ident, $part:literal, $rows:expr, $order:expr) => {
        $(#[$doc])*
        pub async fn $name(
            caller: Caller,
            State(state): State<AppState>,
            Path(id): Path<i64>,
            headers: HeaderMap,
            Query(q): Query<FormatQuery>,
        ) -> Result<Response, ApiError> {
            let rows: Option<fn(&Value) -> Vec<Value>> = $rows;
            let format = choose(&headers, q.format.as_deref(), rows.is_some())?;
            let text = required_part(&state, &caller, id, $part).await?;
            match rows {
                Some(rows) => part_as(format, text, rows, $order),
                None => Ok(json_text(text)),
            }
        }
    };
}

part_route!(
    /// `GET /v1/jobs/{id}/tables/amplitude`: Table 1's rows (CSV: one line a row).
    amplitude_table, "tables/amplitude", Some(elements), TABLE_ROW_ORDER
);
part_route!(
    /// `GET /v1/jobs/{id}/tables/angle`: Table 2's rows (CSV: one line a row).
    angle_table, "tables/angle", Some(elements), TABLE_ROW_ORDER
);
part_route!(
    /// `GET /v1/jobs/{id}/evolution` (CSV: one line per snapshot of `points`).
    evolution, "evolution", Some(|v| elements(&v["points"])), EVOLUTION_ORDER
);
part_route!(
    /// `GET /v1/jobs/{id}/subsamples` (JSON only).
    subsamples, "subsamples", None, &[]
);
part_route!(
    /// `GET /v1/jobs/{id}/unbinding` (CSV: the removed fraction by size).
    unbinding, "unbinding", Some(|v| elements(&v["removed_fraction_by_size"])), UNBINDING_ORDER
);
part_route!(
    /// `GET /v1/jobs/{id}/models`: per correlation set, its selection and alignment-model fits
    /// (JSON only).
    models, "models", None, &[]
);

/// `GET /v1/jobs/{id}/histograms/{name}`: by index, or `table:row` (see the module docs).
pub async fn histogram(
    caller: Caller,
    State(state): State<AppState>,
    Path((id, name)): Path<(i64, String)>,
    headers: HeaderMap,
    Query(q): Query<FormatQuery>,
) -> Result<Response, ApiError> {
    let format = choose(&headers, q.format.as_deref(), true)?;
    let index = match name.split_once(':') {
        None => name.parse::<usize>().ok(),
        Some(_) => {
            let rows = required_part(&state, &caller, id, "histograms/rows").await?;
            let rows: serde_json::Map<String, Value> =
                serde_json::from_str(&rows).map_err(anyhow::Error::from)?;
            rows.get(&name)
                .and_then(Value::as_u64)
                .and_then(|i| usize::try_from(i).ok())
        }
    };
    let found = match index {
        Some(i) => part_text(&state, &caller, id, &format!("histograms/{i}")).await?,
        None => {
            check_succeeded(&state, &caller, id).await?;
            None
        }
    };
    let text =
        found.ok_or_else(|| ApiError::NotFound(format!("job {id} has no histogram {name:?}")))?;
    part_as(
        format,
        text,
        crate::tabular::histogram_records,
        HISTOGRAM_ORDER,
    )
}

/// The query string of `/correlations`.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct CorrelationQuery {
    /// Only the variant with this name.
    pub variant: Option<String>,
    /// `eta` or `eta2`: keep only that statistic (and its error) in each bin.
    pub statistic: Option<String>,
    /// `json` or `csv` (CSV: one line per bin, after its set's selection and its variant).
    pub format: Option<String>,
}

/// `GET /v1/jobs/{id}/correlations?variant=&statistic=`: the document's `correlations`, its
/// sets' variants filtered by name and their bins to one statistic.
pub async fn correlations(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<CorrelationQuery>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let format = choose(&headers, q.format.as_deref(), true)?;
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
    let text = required_part(&state, &caller, id, "correlations").await?;
    if q.variant.is_none() && q.statistic.is_none() {
        return part_as(
            format,
            text,
            crate::tabular::correlation_records,
            CORRELATION_ORDER,
        );
    }
    let mut correlations: Value = serde_json::from_str(&text).map_err(anyhow::Error::from)?;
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
    match format {
        Format::Json => Ok(axum::Json(correlations).into_response()),
        Format::Csv => Ok(csv_text(crate::tabular::records_csv(
            &crate::tabular::correlation_records(&correlations),
            CORRELATION_ORDER,
        ))),
    }
}

/// One entry of `GET /v1/jobs/{id}/figures`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FigureLink {
    /// The figure's name.
    pub name: &'static str,
    /// What it shows.
    pub title: &'static str,
    /// The paper's figure it reproduces.
    pub paper: &'static str,
    /// Where the SVG is.
    pub href: String,
}

/// `GET /v1/jobs/{id}/figures`: the figures the job's result can draw, in the paper's order.
pub async fn figures(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<Vec<FigureLink>>, ApiError> {
    Ok(axum::Json(figure_links(&state, &caller, id).await?))
}

/// The figures the job's result can draw.
pub async fn figure_links(
    state: &AppState,
    caller: &Caller,
    id: i64,
) -> Result<Vec<FigureLink>, ApiError> {
    // Reading `version` brings the parts of an older result up to date first.
    required_part(state, caller, id, "version").await?;
    let names = state.db.figure_part_names(id).await?;
    Ok(crate::figures::FIGURES
        .iter()
        .filter(|f| {
            names
                .iter()
                .any(|n| *n == format!("figures/{}.svg", f.name))
        })
        .map(|f| FigureLink {
            name: f.name,
            title: f.title,
            paper: f.paper,
            href: format!("/v1/jobs/{id}/figures/{}.svg", f.name),
        })
        .collect())
}

/// The query string of a figure.
#[derive(Debug, Clone, Default, Deserialize)]
pub struct FigureQuery {
    /// Other jobs, comma-separated ids, drawn on the same axes (`compare=4,7`).
    pub compare: Option<String>,
}

/// `GET /v1/jobs/{id}/figures/{name}.svg[?compare=ids]`: one figure as SVG. With `compare`,
/// the other jobs (each visible to the caller and succeeded) are overlaid on the same axes,
/// each labelled `job N`.
pub async fn figure(
    caller: Caller,
    State(state): State<AppState>,
    Path((id, file)): Path<(i64, String)>,
    Query(q): Query<FigureQuery>,
) -> Result<Response, ApiError> {
    let Some(name) = file.strip_suffix(".svg") else {
        return Err(ApiError::NotFound(format!(
            "figures are served as SVG: {file:?} should end in .svg"
        )));
    };
    let others = parse_ids(q.compare.as_deref())?;
    let svg = if others.is_empty() {
        match part_text(&state, &caller, id, &format!("figures/{name}.svg")).await? {
            Some(svg) => svg,
            // Not stored: say why (an unknown name, or the data the result lacks).
            None => render_jobs(&state, &caller, name, &[id]).await?,
        }
    } else {
        let mut ids = vec![id];
        ids.extend(others);
        render_jobs(&state, &caller, name, &ids).await?
    };
    Ok((
        [
            (header::CONTENT_TYPE, "image/svg+xml"),
            (header::CACHE_CONTROL, "private, max-age=3600"),
        ],
        svg,
    )
        .into_response())
}

fn parse_ids(list: Option<&str>) -> Result<Vec<i64>, ApiError> {
    let ids: Vec<i64> = list
        .unwrap_or("")
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<i64>()
                .map_err(|_| ApiError::invalid("compare", format!("{s:?} is not a job id")))
        })
        .collect::<Result<_, _>>()?;
    if ids.len() > 8 {
        return Err(ApiError::invalid(
            "compare",
            format!("at most 8 other jobs, not {}", ids.len()),
        ));
    }
    Ok(ids)
}

/// Renders `name` from the documents of `ids` (each checked like the job's own).
async fn render_jobs(
    state: &AppState,
    caller: &Caller,
    name: &str,
    ids: &[i64],
) -> Result<String, ApiError> {
    let mut docs = Vec::with_capacity(ids.len());
    for &id in ids {
        let text = document_text(state, caller, id).await?;
        let doc: Value = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("job {id}: stored result unreadable: {e}"))?;
        docs.push((format!("job {id}"), doc));
    }
    let name = name.to_string();
    let rendered = tokio::task::spawn_blocking(move || {
        let refs: Vec<(&str, &Value)> = docs.iter().map(|(l, d)| (l.as_str(), d)).collect();
        crate::figures::render(&name, &refs)
    })
    .await
    .map_err(|e| anyhow::anyhow!("rendering a figure failed: {e}"))?;
    rendered.map_err(|e| match e {
        crate::figures::FigureError::Unknown { .. }
        | crate::figures::FigureError::Missing { .. } => ApiError::NotFound(e.to_string()),
        crate::figures::FigureError::NoDocuments(_) => ApiError::Internal(anyhow::Error::new(e)),
    })
}
