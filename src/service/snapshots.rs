//! `/v1/simulations/{id}/snapshots`: uploading a simulation's files under labels — snapshots
//! (Gadget binary or HDF5) and the simulation code's halo catalogues (GADGET-4
//! `fof_subhalo_tab`), told apart by content — and reading back what was stored.
//!
//! `PUT …/snapshots/{label}` takes the raw file as its body (`?part=k&parts=n` for part k of a
//! snapshot split into n files). The body is streamed to disk and hashed by [`Store::stage`],
//! scanned as a snapshot or a catalogue by [`validate_upload`] (and, with the last missing part,
//! the whole set by [`validate_upload_parts`]) on a blocking thread, and only then committed to the object store and
//! recorded, in one transaction. An invalid file, an over-long body or a conflict leaves
//! nothing behind.
//!
//! Committing, recording and removing objects run one at a time (under [`Uploads`]' lock), so
//! the deletion of a simulation cannot remove an object an upload is about to refer to, and
//! the check that a set of parts is complete sees every part recorded before it.

use std::path::PathBuf;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};

use super::AppState;
use super::auth::Caller;
use super::db::{self, PartRow, Recorded, SnapshotRow};
use super::error::ApiError;
use super::limits::UploadSlots;
use super::simulations::check_label;
use super::store::{PartSummary, Store, StoreError, validate_upload, validate_upload_parts};

/// The most files one snapshot may be split into.
pub const MAX_PARTS: u32 = 4096;

/// The upload store of a running service: one [`Store`] on `DATA/`, and the lock that
/// serialises commits, records and removals of objects.
#[derive(Debug)]
pub struct Uploads {
    store: Store,
    lock: tokio::sync::Mutex<()>,
    /// Counts for `/metrics`.
    pub stats: UploadStats,
    /// Uploads in progress per token.
    pub slots: Arc<UploadSlots>,
}

/// Upload bodies received since the start, by how they ended, for `/metrics`.
#[derive(Debug, Default)]
pub struct UploadStats {
    /// Per [`UploadOutcome`]: requests, and body bytes read to the end.
    counts: [(std::sync::atomic::AtomicU64, std::sync::atomic::AtomicU64); 3],
}

/// How an upload request ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UploadOutcome {
    /// A new part was stored (201).
    Stored,
    /// The bytes were that part already (200).
    Duplicate,
    /// Refused (4xx) or failed (5xx).
    Rejected,
}

impl UploadOutcome {
    /// Every outcome, in the order of the metric's label values.
    pub const ALL: [Self; 3] = [Self::Stored, Self::Duplicate, Self::Rejected];

    /// The metric's label value.
    pub fn label(self) -> &'static str {
        match self {
            Self::Stored => "stored",
            Self::Duplicate => "duplicate",
            Self::Rejected => "rejected",
        }
    }
}

impl UploadStats {
    fn record(&self, outcome: UploadOutcome, bytes: u64) {
        use std::sync::atomic::Ordering;
        let (requests, received) = &self.counts[outcome as usize];
        requests.fetch_add(1, Ordering::Relaxed);
        received.fetch_add(bytes, Ordering::Relaxed);
    }

    /// Requests and body bytes that ended as `outcome`.
    pub fn get(&self, outcome: UploadOutcome) -> (u64, u64) {
        use std::sync::atomic::Ordering;
        let (requests, received) = &self.counts[outcome as usize];
        (
            requests.load(Ordering::Relaxed),
            received.load(Ordering::Relaxed),
        )
    }
}

impl Uploads {
    /// Opens the store under `data_dir` (`objects/`, `incoming/`), emptying `incoming/`.
    ///
    /// # Errors
    /// When the directories cannot be created or emptied.
    pub fn open(data_dir: &std::path::Path) -> Result<Self, StoreError> {
        Ok(Self {
            store: Store::open(data_dir)?,
            lock: tokio::sync::Mutex::new(()),
            stats: UploadStats::default(),
            slots: Arc::default(),
        })
    }

    /// The store.
    pub fn store(&self) -> &Store {
        &self.store
    }
}

/// The query string of an upload; both or neither (a single-file snapshot).
#[derive(Debug, Clone, Copy, Default, Deserialize)]
pub struct PartQuery {
    /// Which part this body is, 0-based.
    pub part: Option<u32>,
    /// How many files the snapshot has.
    pub parts: Option<u32>,
}

impl PartQuery {
    fn resolve(self) -> Result<(u32, u32), ApiError> {
        let (part, parts) = match (self.part, self.parts) {
            (None, None) => (0, 1),
            (Some(k), Some(n)) => (k, n),
            _ => {
                return Err(ApiError::BadRequest(
                    "give both part and parts, or neither for a single-file snapshot".into(),
                ));
            }
        };
        if !(1..=MAX_PARTS).contains(&parts) {
            return Err(ApiError::invalid(
                "parts",
                format!("must be between 1 and {MAX_PARTS}, not {parts}"),
            ));
        }
        if part >= parts {
            return Err(ApiError::invalid(
                "part",
                format!("must be below parts = {parts}, not {part}"),
            ));
        }
        Ok((part, parts))
    }
}

/// One stored file of a snapshot.
#[derive(Debug, Clone, Serialize)]
pub struct SnapshotFile {
    /// Index, 0 ≤ part < parts.
    pub part: u32,
    /// SHA-256 of its bytes, lowercase hex.
    pub sha256: String,
    /// Size (bytes).
    pub bytes: u64,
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

impl TryFrom<SnapshotRow> for Snapshot {
    type Error = ApiError;

    fn try_from(row: SnapshotRow) -> Result<Self, ApiError> {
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
                    sha256: f.sha256,
                    bytes: f.bytes,
                })
                .collect(),
            label: row.label,
            parts: row.parts,
            kind: row.kind,
            complete: row.complete,
            header,
            created_at: db::rfc3339(row.created_at),
        })
    }
}

fn store_error(e: StoreError) -> ApiError {
    match e {
        StoreError::TooLarge { .. } => ApiError::PayloadTooLarge(e.to_string()),
        StoreError::Body(_) => ApiError::BadRequest(e.to_string()),
        StoreError::Invalid(m) => ApiError::invalid("(body)", m),
        StoreError::Io(_) => ApiError::Internal(anyhow::Error::new(e)),
    }
}

/// Runs blocking store work (a Gadget scan, a commit) off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, StoreError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| anyhow::anyhow!("a blocking store task failed: {e}"))?
        .map_err(store_error)
}

/// The simulation if the caller may see it, else 404.
async fn simulation_id(state: &AppState, caller: &Caller, id: i64) -> Result<i64, ApiError> {
    db::get_simulation(&state.pool, caller.scope(), id)
        .await?
        .map(|row| row.id)
        .ok_or_else(|| simulation_gone(id))
}

/// The 404 of a simulation that is not there (any more).
fn simulation_gone(id: i64) -> ApiError {
    ApiError::NotFound(format!("no simulation {id}"))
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
    let mut received = 0;
    let answer = receive(
        &caller,
        &state,
        id,
        &label,
        query,
        &headers,
        body,
        &mut received,
    )
    .await;
    let outcome = match &answer {
        Ok(r) if r.status() == StatusCode::CREATED => UploadOutcome::Stored,
        Ok(_) => UploadOutcome::Duplicate,
        Err(_) => UploadOutcome::Rejected,
    };
    state.uploads.stats.record(outcome, received);
    answer
}

/// The upload, with `received` set to the body's size once it has been read to the end.
#[allow(clippy::too_many_arguments)]
async fn receive(
    caller: &Caller,
    state: &AppState,
    id: i64,
    label: &str,
    query: PartQuery,
    headers: &HeaderMap,
    body: Body,
    received: &mut u64,
) -> Result<Response, ApiError> {
    // Held until the request ends, however it ends.
    let _slot = state
        .uploads
        .slots
        .acquire(caller.id, state.config.max_uploads_per_token)?;
    check_path_label(label)?;
    let (part, parts) = query.resolve()?;
    let simulation = simulation_id(state, caller, id).await?;
    let limit = state.config.max_upload_bytes;
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    if let Some(n) = declared.filter(|&n| n > limit) {
        return Err(ApiError::PayloadTooLarge(format!(
            "the upload of {n} bytes is larger than the limit of {limit} bytes"
        )));
    }
    // A disagreeing `parts` is refused before the body is read (and again when recording).
    if let Some(row) = db::get_snapshot(&state.pool, simulation, label).await?
        && row.parts != parts
    {
        return Err(parts_conflict(label, row.parts, parts));
    }

    let uploads = state.uploads.clone();
    let staged = uploads
        .store
        .stage(body.into_data_stream(), limit)
        .await
        .map_err(store_error)?;
    *received = staged.bytes();
    let staged_path = staged.path().to_path_buf();
    let part_header = blocking(move || validate_upload(&staged_path)).await?;
    let kind = part_header.kind();
    // The other kind under a label says more than its file count would (checked again below,
    // under the lock).
    if let Some(row) = db::get_snapshot(&state.pool, simulation, label).await?
        && row.kind != kind
    {
        return Err(kind_conflict(label, &row.kind, kind));
    }
    if part_header.num_files() != parts {
        return Err(ApiError::invalid(
            "(body)",
            format!(
                "the file's header says the {kind} has num_files = {}, but parts = {parts}",
                part_header.num_files()
            ),
        ));
    }
    let sha256 = staged.sha256().to_string();
    let file = PartRow {
        part,
        sha256: sha256.clone(),
        bytes: staged.bytes(),
    };

    let _guard = uploads.lock.lock().await;
    // The simulation may have been deleted while the body was arriving (a delete holds this
    // lock, so it cannot happen from here on in this process): nothing is committed for it.
    if !db::simulation_exists(&state.pool, simulation).await? {
        return Err(simulation_gone(id));
    }
    let current = db::get_snapshot(&state.pool, simulation, label).await?;
    if let Some(row) = &current {
        if row.kind != kind {
            return Err(kind_conflict(label, &row.kind, kind));
        }
        if row.parts != parts {
            return Err(parts_conflict(label, row.parts, parts));
        }
        if let Some(existing) = row.files.iter().find(|f| f.part == part) {
            // `staged` is dropped on return, which removes the file.
            if existing.sha256 == sha256 {
                let snapshot = Snapshot::try_from(row.clone())?;
                return Ok(answer(StatusCode::OK, snapshot, part, sha256, part_header));
            }
            return Err(part_conflict(label, part, &existing.sha256));
        }
    }
    // With this part every part is in: the set must be one snapshot before anything is kept.
    let others: Vec<&PartRow> = current.iter().flat_map(|r| &r.files).collect();
    let complete_header = if others.len() + 1 == parts as usize {
        let mut paths: Vec<(u32, PathBuf)> = others
            .iter()
            .map(|f| (f.part, uploads.store.object_path(&f.sha256)))
            .collect();
        paths.push((part, staged.path().to_path_buf()));
        paths.sort_by_key(|(k, _)| *k);
        let paths: Vec<PathBuf> = paths.into_iter().map(|(_, p)| p).collect();
        let combined = blocking(move || validate_upload_parts(&paths, kind)).await?;
        Some(serde_json::to_string(&combined).map_err(anyhow::Error::from)?)
    } else {
        None
    };
    let store_uploads = uploads.clone();
    blocking(move || store_uploads.store.commit(staged)).await?;
    let recorded = db::record_snapshot_part(
        &state.pool,
        simulation,
        label,
        parts,
        kind,
        &file,
        complete_header.as_deref(),
    )
    .await;
    match recorded {
        Ok(Recorded::Inserted(row)) => {
            let snapshot = Snapshot::try_from(row)?;
            Ok(answer(
                StatusCode::CREATED,
                snapshot,
                part,
                sha256,
                part_header,
            ))
        }
        // Checked under the lock above; only another process on the same database gets here.
        Ok(Recorded::PartsDiffer(stored)) => {
            remove_unreferenced(state, &[sha256]).await?;
            Err(parts_conflict(label, stored, parts))
        }
        Ok(Recorded::PartExists(existing)) => {
            remove_unreferenced(state, std::slice::from_ref(&sha256)).await?;
            Err(part_conflict(label, part, &existing))
        }
        Ok(Recorded::KindDiffers(stored)) => {
            remove_unreferenced(state, std::slice::from_ref(&sha256)).await?;
            Err(kind_conflict(label, &stored, kind))
        }
        // Another process deleted it after the check above.
        Ok(Recorded::NoSimulation) => {
            remove_unreferenced(state, std::slice::from_ref(&sha256)).await?;
            Err(simulation_gone(id))
        }
        Err(e) => {
            remove_unreferenced(state, &[sha256]).await?;
            Err(e.into())
        }
    }
}

fn answer(
    status: StatusCode,
    snapshot: Snapshot,
    part: u32,
    sha256: String,
    part_header: PartSummary,
) -> Response {
    (
        status,
        axum::Json(Uploaded {
            snapshot,
            part,
            sha256,
            part_header,
        }),
    )
        .into_response()
}

fn parts_conflict(label: &str, stored: u32, given: u32) -> ApiError {
    ApiError::Conflict(format!(
        "snapshot {label:?} has parts = {stored}, not {given}"
    ))
}

fn kind_conflict(label: &str, stored: &str, given: &str) -> ApiError {
    ApiError::Conflict(format!(
        "{label:?} holds a {stored}, and this file is a {given}: a label holds one or the other"
    ))
}

fn part_conflict(label: &str, part: u32, sha256: &str) -> ApiError {
    ApiError::Conflict(format!(
        "part {part} of snapshot {label:?} holds other bytes already (SHA-256 {sha256})"
    ))
}

/// Removes the objects among `hashes` that no snapshot part refers to. Call it with the upload
/// lock held.
async fn remove_unreferenced(state: &AppState, hashes: &[String]) -> Result<(), ApiError> {
    for sha256 in hashes {
        if !db::object_referenced(&state.pool, sha256).await? {
            let uploads = state.uploads.clone();
            let sha256 = sha256.clone();
            blocking(move || uploads.store.remove(&sha256)).await?;
        }
    }
    Ok(())
}

/// Removes the objects no snapshot part refers to: those a crash left between the commit of
/// an upload and its record. Run at start-up, before any upload can begin. Returns how many.
///
/// # Errors
/// Database or disk errors.
pub async fn sweep_orphans(pool: &sqlx::SqlitePool, uploads: &Uploads) -> Result<usize, ApiError> {
    let referenced: std::collections::HashSet<String> =
        db::referenced_objects(pool).await?.into_iter().collect();
    let mut removed = 0;
    for sha256 in uploads.store.list().map_err(store_error)? {
        if !referenced.contains(&sha256) {
            uploads.store.remove(&sha256).map_err(store_error)?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Deletes a simulation through `delete` and then the objects only its snapshots referred to.
/// Runs under the upload lock, so no upload can start referring to one of them meanwhile.
///
/// # Errors
/// What `delete` returns, and database or disk errors of the clean-up.
pub async fn delete_with_objects<T>(
    state: &AppState,
    simulation: i64,
    delete: impl std::future::Future<Output = Result<T, ApiError>>,
    deleted: impl Fn(&T) -> bool,
) -> Result<T, ApiError> {
    let uploads: Arc<Uploads> = state.uploads.clone();
    let _guard = uploads.lock.lock().await;
    let hashes = db::simulation_part_hashes(&state.pool, simulation).await?;
    let outcome = delete.await?;
    if deleted(&outcome) {
        remove_unreferenced(state, &hashes).await?;
    }
    Ok(outcome)
}

/// `GET /v1/simulations/{id}/snapshots`: every snapshot of the simulation, by label.
pub async fn list(
    caller: Caller,
    State(state): State<AppState>,
    Path(id): Path<i64>,
) -> Result<axum::Json<serde_json::Value>, ApiError> {
    let simulation = simulation_id(&state, &caller, id).await?;
    let items = db::list_snapshots(&state.pool, simulation)
        .await?
        .into_iter()
        .map(Snapshot::try_from)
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
    let row = db::get_snapshot(&state.pool, simulation, &label)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("no snapshot {label:?} in simulation {id}")))?;
    Ok(axum::Json(Snapshot::try_from(row)?))
}
