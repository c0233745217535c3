//! The `snapshots` and `snapshot_parts` tables: a label's files (snapshot or halo catalogue)
//! and the content addresses they are stored under.

use sqlx::SqliteConnection;

use super::{Db, DbError, now_ms};

/// A snapshot's row with its parts.
#[derive(Debug, Clone, PartialEq)]
pub struct SnapshotRow {
    /// The user's label, unique per simulation.
    pub label: String,
    /// Files the snapshot is split into.
    pub parts: u32,
    /// `snapshot` (particles) or `catalogue` (a simulation code's halo catalogue).
    pub kind: String,
    /// Every part is recorded and the set validated as one snapshot.
    pub complete: bool,
    /// The combined header summary (JSON text) once complete.
    pub header: Option<String>,
    /// Unix ms.
    pub created_at: i64,
    /// The recorded parts, in part order.
    pub files: Vec<PartRow>,
    /// For files registered in place, how far their background check is; `None` for uploads.
    pub registration: Option<Registration>,
}

/// How far the background check of a snapshot registered in place is.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// `checking` (validating the files), `hashing`, `ready` or `failed`.
    pub state: String,
    /// The fraction of the current state's work done, in [0, 1].
    pub fraction: f64,
    /// Why it failed.
    pub error: Option<String>,
}

impl Registration {
    /// Whether the check is still running.
    pub fn pending(&self) -> bool {
        matches!(self.state.as_str(), "checking" | "hashing")
    }
}

/// The file of a part registered in place.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InPlaceFile {
    /// The absolute, resolved path.
    pub path: String,
    /// Its modification time when registered, ns since the epoch.
    pub mtime_ns: i64,
}

/// One recorded file of a snapshot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PartRow {
    /// Index, 0 ≤ part < parts.
    pub part: u32,
    /// SHA-256 hex of its bytes: its name in the object store.
    pub sha256: String,
    /// Size (bytes).
    pub bytes: u64,
    /// Where the file lies, when it was registered in place instead of uploaded.
    pub in_place: Option<InPlaceFile>,
}

/// What recording a part did.
#[derive(Debug, Clone, PartialEq)]
pub enum Recorded {
    /// The part is new; the snapshot as it now is.
    Inserted(SnapshotRow),
    /// The row says the snapshot has this many parts, not the number given; nothing changed.
    PartsDiffer(u32),
    /// The part is recorded already with these bytes (SHA-256 hex); nothing changed.
    PartExists(String),
    /// The label holds the other kind (`snapshot` or `catalogue`, given); nothing changed.
    KindDiffers(String),
    /// The simulation is gone (deleted while the body was arriving); nothing changed.
    NoSimulation,
}

/// What registering files in place did.
#[derive(Debug, Clone, PartialEq)]
pub enum Registered {
    /// Recorded, its check to run; the snapshot as it now is.
    Inserted(SnapshotRow),
    /// The label holds files already (uploaded, or registered and not failed); nothing changed.
    LabelTaken,
    /// The simulation is gone; nothing changed.
    NoSimulation,
}

/// One file to register in place.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NewInPlacePart {
    /// Its size (bytes).
    pub bytes: u64,
    /// Where it lies, and its modification time.
    pub file: InPlaceFile,
}

/// A `snapshots` row as stored.
#[derive(sqlx::FromRow)]
struct StoredSnapshot {
    label: String,
    parts: i64,
    kind: String,
    complete: bool,
    header: Option<String>,
    created_at: i64,
    registration: Option<String>,
    registration_fraction: Option<f64>,
    registration_error: Option<String>,
}

/// A `snapshot_parts` row as stored.
#[derive(sqlx::FromRow)]
struct StoredPart {
    part: i64,
    sha256: String,
    bytes: i64,
    path: Option<String>,
    mtime_ns: Option<i64>,
}

async fn snapshot_parts_of(
    conn: &mut SqliteConnection,
    simulation: i64,
    label: &str,
) -> Result<Vec<PartRow>, sqlx::Error> {
    let rows: Vec<StoredPart> = sqlx::query_as(
        "SELECT part, sha256, bytes, path, mtime_ns FROM snapshot_parts
         WHERE simulation = ?1 AND label = ?2 ORDER BY part",
    )
    .bind(simulation)
    .bind(label)
    .fetch_all(&mut *conn)
    .await?;
    Ok(rows
        .into_iter()
        .map(|r| PartRow {
            part: r.part as u32,
            sha256: r.sha256,
            bytes: r.bytes as u64,
            in_place: r.path.map(|path| InPlaceFile {
                path,
                mtime_ns: r.mtime_ns.unwrap_or_default(),
            }),
        })
        .collect())
}

async fn snapshot_in(
    conn: &mut SqliteConnection,
    simulation: i64,
    label: &str,
) -> Result<Option<SnapshotRow>, sqlx::Error> {
    let Some(row) = sqlx::query_as::<_, StoredSnapshot>(
        "SELECT label, parts, kind, complete, header, created_at, registration,
                registration_fraction, registration_error FROM snapshots
         WHERE simulation = ?1 AND label = ?2",
    )
    .bind(simulation)
    .bind(label)
    .fetch_optional(&mut *conn)
    .await?
    else {
        return Ok(None);
    };
    Ok(Some(SnapshotRow {
        label: row.label,
        parts: row.parts as u32,
        kind: row.kind,
        complete: row.complete,
        header: row.header,
        created_at: row.created_at,
        files: snapshot_parts_of(conn, simulation, label).await?,
        registration: row.registration.map(|state| Registration {
            state,
            fraction: row.registration_fraction.unwrap_or_default(),
            error: row.registration_error,
        }),
    }))
}

impl Db {
    /// Snapshot `label` of simulation `simulation` (whose access the caller has checked).
    ///
    /// # Errors
    /// Database errors.
    pub async fn get_snapshot(
        &self,
        simulation: i64,
        label: &str,
    ) -> Result<Option<SnapshotRow>, DbError> {
        let mut conn = self.pool.acquire().await?;
        Ok(snapshot_in(&mut conn, simulation, label).await?)
    }

    /// Every snapshot of a simulation, by label.
    ///
    /// # Errors
    /// Database errors.
    pub async fn list_snapshots(&self, simulation: i64) -> Result<Vec<SnapshotRow>, DbError> {
        let mut tx = self.pool.begin().await?;
        let labels: Vec<String> =
            sqlx::query_scalar("SELECT label FROM snapshots WHERE simulation = ?1 ORDER BY label")
                .bind(simulation)
                .fetch_all(&mut *tx)
                .await?;
        let mut out = Vec::with_capacity(labels.len());
        for label in labels {
            if let Some(row) = snapshot_in(&mut tx, simulation, &label).await? {
                out.push(row);
            }
        }
        tx.commit().await?;
        Ok(out)
    }

    /// Records part `part` of snapshot `label` in one transaction: creates the snapshot row
    /// with `parts` files of `kind` if it is new, refuses a `parts` or a kind that disagrees
    /// with an existing row or a part recorded already, and when `complete_header` is given
    /// (the caller validated the whole set, this part included) marks the snapshot complete
    /// with that header. The simulation's existence is checked in the same transaction, so a
    /// delete that won the race is [`Recorded::NoSimulation`], not a foreign-key error.
    ///
    /// # Errors
    /// Database errors.
    pub async fn record_snapshot_part(
        &self,
        simulation: i64,
        label: &str,
        parts: u32,
        kind: &str,
        file: &PartRow,
        complete_header: Option<&str>,
    ) -> Result<Recorded, DbError> {
        let mut tx = self.begin_write().await?;
        let exists: bool =
            sqlx::query_scalar("SELECT EXISTS (SELECT 1 FROM simulations WHERE id = ?1)")
                .bind(simulation)
                .fetch_one(&mut *tx)
                .await?;
        if !exists {
            return Ok(Recorded::NoSimulation);
        }
        sqlx::query(
            "INSERT INTO snapshots (simulation, label, parts, kind, created_at)
             VALUES (?1, ?2, ?3, ?4, ?5)
             ON CONFLICT (simulation, label) DO NOTHING",
        )
        .bind(simulation)
        .bind(label)
        .bind(i64::from(parts))
        .bind(kind)
        .bind(now_ms())
        .execute(&mut *tx)
        .await?;
        let (stored, stored_kind): (i64, String) = sqlx::query_as(
            "SELECT parts, kind FROM snapshots WHERE simulation = ?1 AND label = ?2",
        )
        .bind(simulation)
        .bind(label)
        .fetch_one(&mut *tx)
        .await?;
        if stored_kind != kind {
            return Ok(Recorded::KindDiffers(stored_kind));
        }
        if stored != i64::from(parts) {
            return Ok(Recorded::PartsDiffer(stored as u32));
        }
        let existing: Option<String> = sqlx::query_scalar(
            "SELECT sha256 FROM snapshot_parts WHERE simulation = ?1 AND label = ?2 AND part = ?3",
        )
        .bind(simulation)
        .bind(label)
        .bind(i64::from(file.part))
        .fetch_optional(&mut *tx)
        .await?;
        if let Some(sha256) = existing {
            return Ok(Recorded::PartExists(sha256));
        }
        sqlx::query(
            "INSERT INTO snapshot_parts (simulation, label, part, sha256, bytes)
             VALUES (?1, ?2, ?3, ?4, ?5)",
        )
        .bind(simulation)
        .bind(label)
        .bind(i64::from(file.part))
        .bind(&file.sha256)
        .bind(i64::try_from(file.bytes).unwrap_or(i64::MAX))
        .execute(&mut *tx)
        .await?;
        if let Some(header) = complete_header {
            sqlx::query(
                "UPDATE snapshots SET complete = 1, header = ?3
                 WHERE simulation = ?1 AND label = ?2",
            )
            .bind(simulation)
            .bind(label)
            .bind(header)
            .execute(&mut *tx)
            .await?;
        }
        let row = snapshot_in(&mut tx, simulation, label)
            .await?
            .ok_or(sqlx::Error::RowNotFound)?;
        tx.commit().await?;
        Ok(Recorded::Inserted(row))
    }

    /// The labels of the simulation's complete snapshots, in the order they were created.
    ///
    /// # Errors
    /// Database errors.
    pub async fn complete_snapshots(&self, simulation: i64) -> Result<Vec<String>, DbError> {
        self.complete_of_kind(simulation, "snapshot").await
    }

    /// The labels of the simulation's complete halo catalogues, in upload order.
    ///
    /// # Errors
    /// Database errors.
    pub async fn complete_catalogues(&self, simulation: i64) -> Result<Vec<String>, DbError> {
        self.complete_of_kind(simulation, "catalogue").await
    }

    async fn complete_of_kind(&self, simulation: i64, kind: &str) -> Result<Vec<String>, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT label FROM snapshots WHERE simulation = ?1 AND complete = 1 AND kind = ?2
             ORDER BY rowid",
        )
        .bind(simulation)
        .bind(kind)
        .fetch_all(&self.pool)
        .await?)
    }

    /// The content addresses of a label's parts, in part order.
    ///
    /// # Errors
    /// Database errors.
    pub async fn part_hashes(&self, simulation: i64, label: &str) -> Result<Vec<String>, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT sha256 FROM snapshot_parts WHERE simulation = ?1 AND label = ?2 ORDER BY part",
        )
        .bind(simulation)
        .bind(label)
        .fetch_all(&self.pool)
        .await?)
    }

    /// The content addresses of every stored (uploaded) part of a simulation's snapshots.
    ///
    /// # Errors
    /// Database errors.
    pub async fn simulation_part_hashes(&self, simulation: i64) -> Result<Vec<String>, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT DISTINCT sha256 FROM snapshot_parts
                 WHERE simulation = ?1 AND path IS NULL",
        )
        .bind(simulation)
        .fetch_all(&self.pool)
        .await?)
    }

    /// Every object hash an uploaded snapshot part refers to.
    ///
    /// # Errors
    /// Database errors.
    pub async fn referenced_objects(&self) -> Result<Vec<String>, DbError> {
        Ok(
            sqlx::query_scalar("SELECT DISTINCT sha256 FROM snapshot_parts WHERE path IS NULL")
                .fetch_all(&self.pool)
                .await?,
        )
    }

    /// Whether any uploaded part of any snapshot refers to the object `sha256`.
    ///
    /// # Errors
    /// Database errors.
    pub async fn object_referenced(&self, sha256: &str) -> Result<bool, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT EXISTS (SELECT 1 FROM snapshot_parts WHERE sha256 = ?1 AND path IS NULL)",
        )
        .bind(sha256)
        .fetch_one(&self.pool)
        .await?)
    }

    /// Records `files` as the parts of `label`, registered in place, their check to run
    /// (`registration = checking`). A label whose earlier registration failed is replaced;
    /// any other label that exists is [`Registered::LabelTaken`].
    ///
    /// # Errors
    /// Database errors.
    pub async fn register_in_place(
        &self,
        simulation: i64,
        label: &str,
        kind: &str,
        files: &[NewInPlacePart],
    ) -> Result<Registered, DbError> {
        let mut tx = self.begin_write().await?;
        let exists: bool =
            sqlx::query_scalar("SELECT EXISTS (SELECT 1 FROM simulations WHERE id = ?1)")
                .bind(simulation)
                .fetch_one(&mut *tx)
                .await?;
        if !exists {
            return Ok(Registered::NoSimulation);
        }
        let current: Option<Option<String>> = sqlx::query_scalar(
            "SELECT registration FROM snapshots WHERE simulation = ?1 AND label = ?2",
        )
        .bind(simulation)
        .bind(label)
        .fetch_optional(&mut *tx)
        .await?;
        match current {
            None => {}
            Some(Some(state)) if state == "failed" => {
                sqlx::query("DELETE FROM snapshots WHERE simulation = ?1 AND label = ?2")
                    .bind(simulation)
                    .bind(label)
                    .execute(&mut *tx)
                    .await?;
            }
            Some(_) => return Ok(Registered::LabelTaken),
        }
        sqlx::query(
            "INSERT INTO snapshots (simulation, label, parts, kind, created_at, registration,
                                    registration_fraction)
             VALUES (?1, ?2, ?3, ?4, ?5, 'checking', 0)",
        )
        .bind(simulation)
        .bind(label)
        .bind(files.len() as i64)
        .bind(kind)
        .bind(now_ms())
        .execute(&mut *tx)
        .await?;
        for (part, f) in files.iter().enumerate() {
            sqlx::query(
                "INSERT INTO snapshot_parts (simulation, label, part, sha256, bytes, path, mtime_ns)
                 VALUES (?1, ?2, ?3, '', ?4, ?5, ?6)",
            )
            .bind(simulation)
            .bind(label)
            .bind(part as i64)
            .bind(i64::try_from(f.bytes).unwrap_or(i64::MAX))
            .bind(&f.file.path)
            .bind(f.file.mtime_ns)
            .execute(&mut *tx)
            .await?;
        }
        let row = snapshot_in(&mut tx, simulation, label)
            .await?
            .ok_or(sqlx::Error::RowNotFound)?;
        tx.commit().await?;
        Ok(Registered::Inserted(row))
    }

    /// Moves a pending registration on: its state (`checking`, `hashing`) and fraction.
    ///
    /// # Errors
    /// Database errors.
    pub async fn registration_progress(
        &self,
        simulation: i64,
        label: &str,
        state: &str,
        fraction: f64,
    ) -> Result<(), DbError> {
        sqlx::query(
            "UPDATE snapshots SET registration = ?3, registration_fraction = ?4
             WHERE simulation = ?1 AND label = ?2 AND registration IN ('checking', 'hashing')",
        )
        .bind(simulation)
        .bind(label)
        .bind(state)
        .bind(fraction.clamp(0.0, 1.0))
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Ends a pending registration that passed: the parts' hashes (in part order), the whole
    /// set's header, and the snapshot complete.
    ///
    /// # Errors
    /// Database errors.
    pub async fn registration_ready(
        &self,
        simulation: i64,
        label: &str,
        header: &str,
        hashes: &[String],
    ) -> Result<(), DbError> {
        let mut tx = self.pool.begin().await?;
        let updated = sqlx::query(
            "UPDATE snapshots SET registration = 'ready', registration_fraction = 1,
                    complete = 1, header = ?3
             WHERE simulation = ?1 AND label = ?2 AND registration IN ('checking', 'hashing')",
        )
        .bind(simulation)
        .bind(label)
        .bind(header)
        .execute(&mut *tx)
        .await?;
        if updated.rows_affected() == 1 {
            for (part, sha256) in hashes.iter().enumerate() {
                sqlx::query(
                    "UPDATE snapshot_parts SET sha256 = ?4
                     WHERE simulation = ?1 AND label = ?2 AND part = ?3",
                )
                .bind(simulation)
                .bind(label)
                .bind(part as i64)
                .bind(sha256)
                .execute(&mut *tx)
                .await?;
            }
        }
        tx.commit().await?;
        Ok(())
    }

    /// Ends a pending registration that did not pass, with the reason.
    ///
    /// # Errors
    /// Database errors.
    pub async fn registration_failed(
        &self,
        simulation: i64,
        label: &str,
        error: &str,
    ) -> Result<(), DbError> {
        sqlx::query(
            "UPDATE snapshots SET registration = 'failed', registration_error = ?3
             WHERE simulation = ?1 AND label = ?2 AND registration IN ('checking', 'hashing')",
        )
        .bind(simulation)
        .bind(label)
        .bind(error)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// Every registration whose check has not ended (a stopped server's), to run again.
    ///
    /// # Errors
    /// Database errors.
    pub async fn pending_registrations(&self) -> Result<Vec<(i64, String)>, DbError> {
        Ok(sqlx::query_as(
            "SELECT simulation, label FROM snapshots
             WHERE registration IN ('checking', 'hashing') ORDER BY rowid",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    /// The labels of `kind` of a simulation whose registration is still being checked.
    ///
    /// # Errors
    /// Database errors.
    pub async fn pending_labels(
        &self,
        simulation: i64,
        kind: &str,
    ) -> Result<Vec<String>, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT label FROM snapshots WHERE simulation = ?1 AND kind = ?2
             AND registration IN ('checking', 'hashing') ORDER BY rowid",
        )
        .bind(simulation)
        .bind(kind)
        .fetch_all(&self.pool)
        .await?)
    }

    /// How many registrations of the simulations `owner` owns are being checked.
    ///
    /// # Errors
    /// Database errors.
    pub async fn pending_registrations_of(&self, owner: i64) -> Result<i64, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT COUNT(*) FROM snapshots s JOIN simulations m ON m.id = s.simulation
             WHERE m.owner = ?1 AND s.registration IN ('checking', 'hashing')",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?)
    }
}
