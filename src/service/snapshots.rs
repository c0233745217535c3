//! `/v1/simulations/{id}/snapshots`: uploading a simulation's files under labels — snapshots
//! (Gadget binary or HDF5) and the simulation code's halo catalogues (GADGET-4
//! `fof_subhalo_tab`), told apart by content — and reading back what was stored.
//!
//! `PUT …/snapshots/{label}` takes the raw file as its body (`?part=k&parts=n` for part k of a
//! snapshot split into n files); [`Uploads::accept`] does the rest, and the handler answers
//! with what it says. `POST …/snapshots/{label}` registers files where they lie instead
//! ([`super::in_place`]).

use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use super::AppState;
use super::auth::Caller;
use super::db::{self, SnapshotRow};
use super::error::ApiError;
use super::in_place::ImportRoots;
use super::simulations::check_label;
use super::store::PartSummary;
use super::uploads::{Accepted, PartQuery, Refused, Upload, UploadOutcome};

/// One stored file of a snapshot.
#[derive(Debug, Clone, Serialize)]
pub struct SnapshotFile {
    /// Index, 0 ≤ part < parts.
    pub part: u32,
    /// SHA-256 of its bytes, lowercase hex; `null` while a registered file is being checked.
    pub sha256: Option<String>,
    /// Size (bytes).
    pub bytes: u64,
    /// For a file registered in place, its path relative to its import root; `null` for an
    /// uploaded one.
    pub path: Option<String>,
}

/// How far the background check of files registered in place is.
#[derive(Debug, Clone, Serialize)]
pub struct RegistrationView {
    /// `checking` (reading the files as an upload's are), `hashing`, `ready` or `failed`.
    pub state: String,
    /// The fraction of the current state's work done.
    pub fraction: f64,
    /// Why it failed, else `null`.
    pub error: Option<String>,
}

/// A snapshot as the API shows it.
#[derive(Debug, Clone, Serialize)]
pub struct Snapshot {
    /// The label, unique per simulation.
    pub label: String,
    /// Files the snapshot is split into.
    pub parts: u32,
    /// `snapshot` (particles) or `catalogue` (a simulation code's halo catalogue), from the
    /// first part's content.
    pub kind: String,
    /// Files received so far.
    pub parts_received: u32,
    /// Every part is in and the set was validated as one snapshot.
    pub complete: bool,
    /// The header of the whole snapshot (or catalogue) once complete, else `null`.
    pub header: Option<PartSummary>,
    /// The received files, in part order.
    pub files: Vec<SnapshotFile>,
    /// Size of the received files together (bytes).
    pub bytes: u64,
    /// RFC 3339, UTC.
    pub created_at: String,
    /// For files registered in place (`POST`), their check; `null` for uploads.
    pub registration: Option<RegistrationView>,
}

/// The answer to an upload: the snapshot, and the header of the file just sent.
#[derive(Debug, Clone, Serialize)]
pub struct Uploaded {
    /// The snapshot as it now is.
    #[serde(flatten)]
    pub snapshot: Snapshot,
    /// Which part the body was.
    pub part: u32,
    /// SHA-256 of the body, lowercase hex.
    pub sha256: String,
    /// The body's own header (for one part of several, its own counts).
    pub part_header: PartSummary,
}

impl Snapshot {
    /// The API's view of a row; in-place paths are shown relative to their root.
    ///
    /// # Errors
    /// A stored header that does not parse.
    pub fn from_row(row: SnapshotRow, roots: &ImportRoots) -> Result<Self, ApiError> {
        let header = row
            .header
            .as_deref()
            .map(serde_json::from_str::<PartSummary>)
            .transpose()
            .map_err(|e| {
                anyhow::anyhow!("snapshot {:?}: stored header unreadable: {e}", row.label)
            })?;
        Ok(Self {
            parts_received: row.files.len() as u32,
            bytes: row.files.iter().map(|f| f.bytes).sum(),
            files: row
                .files
                .into_iter()
                .map(|f| SnapshotFile {
                    part: f.part,
                    sha256: Some(f.sha256).filter(|s| !s.is_empty()),
                    bytes: f.bytes,
                    path: f
                        .in_place
                        .map(|p| roots.shown(std::path::Path::new(&p.path))),
                })
                .collect(),
            label: row.label,
            parts: row.parts,
            kind: row.kind,
            complete: row.complete,
            header,
            created_at: db::rfc3339(row.created_at),
            registration: row.registration.map(|r| RegistrationView {
                state: r.state,
                fraction: r.fraction,
                error: r.error,
            }),
        })
    }
}

/// The simulation if the caller may see it, else 404.
async fn simulation_id(state: &AppState, caller: &Caller, id: i64) -> Result<i64, ApiError> {
    state
        .db
        .get_simulation(caller.scope(), id)
        .await?
        .map(|row| row.id)
        .ok_or_else(|| ApiError::NotFound(format!("no simulation {id}")))
}

fn check_path_label(label: &str) -> Result<(), ApiError> {
    check_label(label).map_err(|m| ApiError::invalid("label", m))
}

/// `PUT /v1/simulations/{id}/snapshots/{label}?part=&parts=` with the raw file as the body →
/// 201 when the part is new, 200 when these bytes are that part already; 404 when the
/// simulation is not there (or was deleted while the body arrived), 409 for other bytes
/// under a recorded part or a `parts` that disagrees with the snapshot's, 413 over
/// `--max-upload-bytes`, 422 for a file that is not valid Gadget (or a set of parts that is
/// not one snapshot), 429 when the token has `--max-uploads-per-token` uploads in progress
/// (and 408, from [`super::limits::body_deadline`], after `--upload-idle-timeout` without a
/// byte).
pub async fn upload(
    caller: Caller,
    State(state): State<AppState>,
    Path((id, label)): Path<(i64, String)>,
    Query(query): Query<PartQuery>,
    headers: HeaderMap,
    body: Body,
) -> Result<Response, ApiError> {
    let upload = Upload {
        caller: &caller,
        simulation: id,
        label: &label,
        part: query,
        declared_bytes: headers
            .get(header::CONTENT_LENGTH)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.trim().parse::<u64>().ok()),
    };
    let accepted = state
        .uploads
        .accept(&state.db, &state.config, upload, body.into_data_stream())
        .await;
    let (answer, received) = match accepted {
        Ok(accepted) => {
            let bytes = accepted.bytes;
            (respond(accepted, &state.import_roots), bytes)
        }
        Err(Refused { error, received }) => (Err(error), received),
    };
    let outcome = match &answer {
        Ok(r) if r.status() == StatusCode::CREATED => UploadOutcome::Stored,
        Ok(_) => UploadOutcome::Duplicate,
        Err(_) => UploadOutcome::Rejected,
    };
    state.uploads.stats.record(outcome, received);
    answer
}

/// 201 with a new part, 200 with one that was there already.
fn respond(accepted: Accepted, roots: &ImportRoots) -> Result<Response, ApiError> {
    let status = match accepted.outcome {
        UploadOutcome::Stored => StatusCode::CREATED,
        _ => StatusCode::OK,
    };
    let uploaded = Uploaded {
        snapshot: Snapshot::from_row(accepted.snapshot, roots)?,
        part: accepted.part,
        sha256: accepted.sha256,
        part_header: accepted.part_header,
    };
    Ok((status, axum::Json(uploaded)).into_response())
}

/// `GET /v1/simulations/{id}/snapshots`: every snapshot of the simulation, by label.
pub async fn list(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<serde_json::Value>, ApiError> {
    let simulation = simulation_id(&state, &caller, id).await?;
    let items = state
        .db
        .list_snapshots(simulation)
        .await?
        .into_iter()
        .map(|row| Snapshot::from_row(row, &state.import_roots))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(axum::Json(serde_json::json!({ "items": items })))
}

/// `GET /v1/simulations/{id}/snapshots/{label}`.
pub async fn get(
    caller: Caller,
    State(state): State<AppState>,
    Path((id, label)): Path<(i64, String)>,
) -> Result<axum::Json<Snapshot>, ApiError> {
    check_path_label(&label)?;
    let simulation = simulation_id(&state, &caller, id).await?;
    let row = state
        .db
        .get_snapshot(simulation, &label)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no snapshot {label:?} in simulation {id}")))?;
    Ok(axum::Json(Snapshot::from_row(row, &state.import_roots)?))
}
