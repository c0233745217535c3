//! The upload protocol behind `PUT …/snapshots/{label}`: [`Uploads::accept`] takes one part
//! of a label's files (a snapshot or a halo catalogue) from the request to its record, and
//! says how it ended.
//!
//! The body is streamed to disk and hashed by [`Store::stage`], scanned as a snapshot or a
//! catalogue by [`validate_upload`] (and, with the last missing part, the whole set by
//! [`validate_upload_parts`]) on a blocking thread, and only then committed to the object store
//! and recorded, in one transaction. An invalid file, an over-long body or a conflict leaves
//! nothing behind.
//!
//! Committing, recording and removing objects run one at a time (under [`Uploads`]' lock), so
//! the deletion of a simulation cannot remove an object an upload is about to refer to, and
//! the check that a set of parts is complete sees every part recorded before it.

use std::path::PathBuf;
use std::sync::Arc;

use axum::body::Bytes;
use futures_core::Stream;
use serde::Deserialize;

use super::Config;
use super::auth::Caller;
use super::db::{Db, PartRow, Recorded, SnapshotRow};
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
    /// Counts one request that ended as `outcome` after `bytes` of body.
    pub fn record(&self, outcome: UploadOutcome, bytes: u64) {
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

/// One upload as the route received it.
#[derive(Debug, Clone, Copy)]
pub struct Upload<'a> {
    /// Who sends it.
    pub caller: &'a Caller,
    /// The simulation's id, as in the path.
    pub simulation: i64,
    /// The label, as in the path.
    pub label: &'a str,
    /// Which part it is.
    pub part: PartQuery,
    /// The body's size as its `Content-Length` declares it.
    pub declared_bytes: Option<u64>,
}

/// An upload that was kept, or was that part already.
#[derive(Debug, Clone)]
pub struct Accepted {
    /// [`UploadOutcome::Stored`] or [`UploadOutcome::Duplicate`].
    pub outcome: UploadOutcome,
    /// The snapshot as it now is.
    pub snapshot: SnapshotRow,
    /// Which part the body was.
    pub part: u32,
    /// SHA-256 of the body, lowercase hex.
    pub sha256: String,
    /// The body's own header.
    pub part_header: PartSummary,
    /// The body's size (bytes).
    pub bytes: u64,
}

/// An upload that was refused or failed.
#[derive(Debug)]
pub struct Refused {
    /// Why.
    pub error: ApiError,
    /// The body bytes read to the end before it was refused (0 when it was not read whole).
    pub received: u64,
}

impl Uploads {
    /// Takes one upload from its checks to its record: the caller's upload slot (held until
    /// this returns), the label, the part, the simulation (404 unless the caller may see it),
    /// the declared size, then the body staged, validated, committed and recorded.
    ///
    /// # Errors
    /// As the route documents: 404, 409, 413, 422, 429, and database or disk errors.
    pub async fn accept<S, E>(
        self: &Arc<Self>,
        db: &Db,
        config: &Config,
        upload: Upload<'_>,
        body: S,
    ) -> Result<Accepted, Refused>
    where
        S: Stream<Item = Result<Bytes, E>> + Send + Unpin,
        E: std::fmt::Display,
    {
        let mut received = 0;
        self.receive(db, config, upload, body, &mut received)
            .await
            .map_err(|error| Refused { error, received })
    }

    /// [`Uploads::accept`], with `received` set to the body's size once it has been read to
    /// the end.
    async fn receive<S, E>(
        self: &Arc<Self>,
        db: &Db,
        config: &Config,
        upload: Upload<'_>,
        body: S,
        received: &mut u64,
    ) -> Result<Accepted, ApiError>
    where
        S: Stream<Item = Result<Bytes, E>> + Send + Unpin,
        E: std::fmt::Display,
    {
        let Upload {
            caller,
            simulation: id,
            label,
            part: query,
            declared_bytes,
        } = upload;
        // Held until the upload ends, however it ends.
        let _slot = self
            .slots
            .acquire(caller.id, config.max_uploads_per_token)?;
        check_label(label).map_err(|m| ApiError::invalid("label", m))?;
        let (part, parts) = query.resolve()?;
        let simulation = db
            .get_simulation(caller.scope(), id)
            .await?
            .map(|row| row.id)
            .ok_or_else(|| simulation_gone(id))?;
        let limit = config.max_upload_bytes;
        if let Some(n) = declared_bytes.filter(|&n| n > limit) {
            return Err(ApiError::PayloadTooLarge(format!(
                "the upload of {n} bytes is larger than the limit of {limit} bytes"
            )));
        }
        // A disagreeing `parts` is refused before the body is read (and again when recording).
        if let Some(row) = db.get_snapshot(simulation, label).await?
            && row.parts != parts
        {
            return Err(parts_conflict(label, row.parts, parts));
        }

        let staged = self.store.stage(body, limit).await.map_err(store_error)?;
        *received = staged.bytes();
        let staged_path = staged.path().to_path_buf();
        let part_header = blocking(move || validate_upload(&staged_path)).await?;
        let kind = part_header.kind();
        // The other kind under a label says more than its file count would (checked again below,
        // under the lock).
        if let Some(row) = db.get_snapshot(simulation, label).await?
            && row.kind != kind
        {
            return Err(kind_conflict(label, &row.kind, kind));
        }
        if let Some(n) = part_header.stated_num_files()
            && n != parts
        {
            return Err(ApiError::invalid(
                "(body)",
                format!(
                    "the file's header says the {kind} has num_files = {n}, but parts = {parts}"
                ),
            ));
        }
        let sha256 = staged.sha256().to_string();
        let file = PartRow {
            part,
            sha256: sha256.clone(),
            bytes: staged.bytes(),
            in_place: None,
        };

        let _guard = self.lock.lock().await;
        // The simulation may have been deleted while the body was arriving (a delete holds this
        // lock, so it cannot happen from here on in this process): nothing is committed for it.
        if !db.simulation_exists(simulation).await? {
            return Err(simulation_gone(id));
        }
        let current = db.get_snapshot(simulation, label).await?;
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
                    return Ok(Accepted {
                        outcome: UploadOutcome::Duplicate,
                        snapshot: row.clone(),
                        part,
                        sha256,
                        part_header,
                        bytes: staged.bytes(),
                    });
                }
                return Err(part_conflict(label, part, &existing.sha256));
            }
        }
        // With this part every part is in: the set must be one snapshot before anything is kept.
        let others: Vec<&PartRow> = current.iter().flat_map(|r| &r.files).collect();
        let complete_header = if others.len() + 1 == parts as usize {
            let mut paths: Vec<(u32, PathBuf)> = others
                .iter()
                .map(|f| (f.part, self.store.object_path(&f.sha256)))
                .collect();
            paths.push((part, staged.path().to_path_buf()));
            paths.sort_by_key(|(k, _)| *k);
            let paths: Vec<PathBuf> = paths.into_iter().map(|(_, p)| p).collect();
            let combined = blocking(move || validate_upload_parts(&paths, kind)).await?;
            Some(serde_json::to_string(&combined).map_err(anyhow::Error::from)?)
        } else {
            None
        };
        let store_uploads = self.clone();
        blocking(move || store_uploads.store.commit(staged)).await?;
        let recorded = db
            .record_snapshot_part(
                simulation,
                label,
                parts,
                kind,
                &file,
                complete_header.as_deref(),
            )
            .await;
        let refused = match recorded {
            Ok(Recorded::Inserted(snapshot)) => {
                return Ok(Accepted {
                    outcome: UploadOutcome::Stored,
                    snapshot,
                    part,
                    sha256,
                    part_header,
                    bytes: file.bytes,
                });
            }
            // Checked under the lock above; only another process on the same database gets here.
            Ok(Recorded::PartsDiffer(stored)) => parts_conflict(label, stored, parts),
            Ok(Recorded::PartExists(existing)) => part_conflict(label, part, &existing),
            Ok(Recorded::KindDiffers(stored)) => kind_conflict(label, &stored, kind),
            // Another process deleted it after the check above.
            Ok(Recorded::NoSimulation) => simulation_gone(id),
            Err(e) => e.into(),
        };
        // The committed object is kept only if another record already refers to it.
        self.remove_unreferenced(db, &[sha256]).await?;
        Err(refused)
    }

    /// Removes the objects among `hashes` that no snapshot part refers to. Call it with the upload
    /// lock held.
    async fn remove_unreferenced(
        self: &Arc<Self>,
        db: &Db,
        hashes: &[String],
    ) -> Result<(), ApiError> {
        for sha256 in hashes {
            if !db.object_referenced(sha256).await? {
                let uploads = self.clone();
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
    pub async fn sweep_orphans(&self, db: &Db) -> Result<usize, ApiError> {
        let referenced: std::collections::HashSet<String> =
            db.referenced_objects().await?.into_iter().collect();
        let mut removed = 0;
        for sha256 in self.store.list().map_err(store_error)? {
            if !referenced.contains(&sha256) {
                self.store.remove(&sha256).map_err(store_error)?;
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
        self: &Arc<Self>,
        db: &Db,
        simulation: i64,
        delete: impl std::future::Future<Output = Result<T, ApiError>>,
        deleted: impl Fn(&T) -> bool,
    ) -> Result<T, ApiError> {
        let _guard = self.lock.lock().await;
        let hashes = db.simulation_part_hashes(simulation).await?;
        let outcome = delete.await?;
        if deleted(&outcome) {
            self.remove_unreferenced(db, &hashes).await?;
        }
        Ok(outcome)
    }
}

/// The 404 of a simulation that is not there (any more).
fn simulation_gone(id: i64) -> ApiError {
    ApiError::NotFound(format!("no simulation {id}"))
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
