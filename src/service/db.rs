//! The SQLite store: opening the database (WAL, foreign keys, a busy timeout), the migrations of
//! `migrations/`, and every SQL statement the service runs, as plain functions over the pool.
//!
//! Queries are the runtime `sqlx::query*` functions with bound parameters, so building needs no
//! database. Times are unix milliseconds.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use anyhow::Context;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Row, SqlitePool};

/// The database file's name inside the data directory.
pub const DATABASE_FILE: &str = "tidal-torque.sqlite";

/// The schema migrations, embedded at compile time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!();

/// The database path of a data directory.
pub fn database_path(data_dir: &Path) -> PathBuf {
    data_dir.join(DATABASE_FILE)
}

/// Creates `data_dir` if needed, opens (or creates) its database and applies the migrations.
///
/// # Errors
/// When the directory or database cannot be created or opened, or a migration fails (for
/// example a database written by a newer version).
pub async fn open(data_dir: &Path) -> anyhow::Result<SqlitePool> {
    std::fs::create_dir_all(data_dir)
        .with_context(|| format!("creating the data directory {}", data_dir.display()))?;
    let path = database_path(data_dir);
    let pool = connect(&path).await?;
    MIGRATOR
        .run(&pool)
        .await
        .with_context(|| format!("migrating the database {}", path.display()))?;
    Ok(pool)
}

/// The pool on the database at `path`, not yet migrated.
async fn connect(path: &Path) -> anyhow::Result<SqlitePool> {
    let options = SqliteConnectOptions::from_str("sqlite:")?
        .filename(path)
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Normal)
        .foreign_keys(true)
        .busy_timeout(Duration::from_secs(5));
    SqlitePoolOptions::new()
        .max_connections(8)
        .connect_with(options)
        .await
        .with_context(|| format!("opening the database {}", path.display()))
}

/// Now, in unix milliseconds.
pub fn now_ms() -> i64 {
    let since = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    i64::try_from(since.as_millis()).unwrap_or(i64::MAX)
}

/// Unix milliseconds as an RFC 3339 UTC timestamp, e.g. `2026-12-12T13:05:00.123Z`.
pub fn rfc3339(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let millis = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let sod = secs.rem_euclid(86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{millis:03}Z",
        sod / 3600,
        sod / 60 % 60,
        sod % 60
    )
}

// ----- tokens ---------------------------------------------------------------------------------

/// A token's row, without its hash.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TokenRow {
    /// Row id: the owner id of what the token creates.
    pub id: i64,
    /// Unique name.
    pub name: String,
    /// Sees and manages everything.
    pub admin: bool,
    /// Unix ms.
    pub created_at: i64,
    /// Unix ms, if revoked.
    pub revoked_at: Option<i64>,
}

fn token_row(row: &sqlx::sqlite::SqliteRow) -> Result<TokenRow, sqlx::Error> {
    Ok(TokenRow {
        id: row.try_get("id")?,
        name: row.try_get("name")?,
        admin: row.try_get("admin")?,
        created_at: row.try_get("created_at")?,
        revoked_at: row.try_get("revoked_at")?,
    })
}

/// Records a new token by the SHA-256 hex of its secret. `Ok(None)` when the name is taken.
///
/// # Errors
/// Database errors.
pub async fn insert_token(
    pool: &SqlitePool,
    name: &str,
    hash_hex: &str,
    admin: bool,
) -> Result<Option<i64>, sqlx::Error> {
    let result = sqlx::query(
        "INSERT INTO tokens (name, hash, admin, created_at) VALUES (?1, ?2, ?3, ?4)
         ON CONFLICT (name) DO NOTHING",
    )
    .bind(name)
    .bind(hash_hex)
    .bind(admin)
    .bind(now_ms())
    .execute(pool)
    .await?;
    Ok((result.rows_affected() == 1).then(|| result.last_insert_rowid()))
}

/// Every token, oldest first.
///
/// # Errors
/// Database errors.
pub async fn list_tokens(pool: &SqlitePool) -> Result<Vec<TokenRow>, sqlx::Error> {
    sqlx::query("SELECT id, name, admin, created_at, revoked_at FROM tokens ORDER BY id")
        .fetch_all(pool)
        .await?
        .iter()
        .map(token_row)
        .collect()
}

/// Revokes the active token `name`; `false` when there is none.
///
/// # Errors
/// Database errors.
pub async fn revoke_token(pool: &SqlitePool, name: &str) -> Result<bool, sqlx::Error> {
    let result =
        sqlx::query("UPDATE tokens SET revoked_at = ?1 WHERE name = ?2 AND revoked_at IS NULL")
            .bind(now_ms())
            .bind(name)
            .execute(pool)
            .await?;
    Ok(result.rows_affected() == 1)
}

/// The token whose hash is `hash_hex`, with its stored hash (for the constant-time check).
///
/// # Errors
/// Database errors.
pub async fn token_by_hash(
    pool: &SqlitePool,
    hash_hex: &str,
) -> Result<Option<(TokenRow, String)>, sqlx::Error> {
    let row = sqlx::query(
        "SELECT id, name, admin, created_at, revoked_at, hash FROM tokens WHERE hash = ?1",
    )
    .bind(hash_hex)
    .fetch_optional(pool)
    .await?;
    row.map(|r| Ok((token_row(&r)?, r.try_get("hash")?)))
        .transpose()
}

// ----- sessions -------------------------------------------------------------------------------

/// Records a dashboard session for `token` by the SHA-256 hex of its secret.
///
/// # Errors
/// Database errors.
pub async fn insert_session(
    pool: &SqlitePool,
    hash_hex: &str,
    token: i64,
    expires_at: i64,
) -> Result<(), sqlx::Error> {
    let now = now_ms();
    // Expired sessions of anyone go on the way.
    sqlx::query("DELETE FROM sessions WHERE expires_at <= ?1")
        .bind(now)
        .execute(pool)
        .await?;
    sqlx::query(
        "INSERT INTO sessions (hash, token, created_at, expires_at) VALUES (?1, ?2, ?3, ?4)",
    )
    .bind(hash_hex)
    .bind(token)
    .bind(now)
    .bind(expires_at)
    .execute(pool)
    .await
    .map(|_| ())
}

/// The token of the unexpired session whose secret hashes to `hash_hex`, with the session's
/// stored hash (for the constant-time check).
///
/// # Errors
/// Database errors.
pub async fn session_token(
    pool: &SqlitePool,
    hash_hex: &str,
) -> Result<Option<(TokenRow, String)>, sqlx::Error> {
    let row = sqlx::query(
        "SELECT t.id AS id, t.name AS name, t.admin AS admin, t.created_at AS created_at,
                t.revoked_at AS revoked_at, s.hash AS hash
         FROM sessions s JOIN tokens t ON t.id = s.token
         WHERE s.hash = ?1 AND s.expires_at > ?2",
    )
    .bind(hash_hex)
    .bind(now_ms())
    .fetch_optional(pool)
    .await?;
    row.map(|r| Ok((token_row(&r)?, r.try_get("hash")?)))
        .transpose()
}

/// Ends a session (signing out).
///
/// # Errors
/// Database errors.
pub async fn delete_session(pool: &SqlitePool, hash_hex: &str) -> Result<(), sqlx::Error> {
    sqlx::query("DELETE FROM sessions WHERE hash = ?1")
        .bind(hash_hex)
        .execute(pool)
        .await
        .map(|_| ())
}

// ----- simulations ----------------------------------------------------------------------------

/// A simulation's row.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationRow {
    /// Row id.
    pub id: i64,
    /// The owning token's name.
    pub owner: String,
    /// Name, unique per owner.
    pub name: String,
    /// The metadata document (JSON text).
    pub metadata: String,
    /// Unix ms.
    pub created_at: i64,
}

fn simulation_row(row: &sqlx::sqlite::SqliteRow) -> Result<SimulationRow, sqlx::Error> {
    Ok(SimulationRow {
        id: row.try_get("id")?,
        owner: row.try_get("owner")?,
        name: row.try_get("name")?,
        metadata: row.try_get("metadata")?,
        created_at: row.try_get("created_at")?,
    })
}

/// Who is asking: resources are filtered to the owner's unless `admin`.
#[derive(Debug, Clone, Copy)]
pub struct Scope {
    /// The caller's token id.
    pub owner: i64,
    /// Sees everything.
    pub admin: bool,
}

/// Inserts a simulation; `Ok(None)` when the owner already has one of that name.
///
/// # Errors
/// Database errors.
pub async fn insert_simulation(
    pool: &SqlitePool,
    owner: i64,
    name: &str,
    metadata: &str,
) -> Result<Option<i64>, sqlx::Error> {
    let result = sqlx::query(
        "INSERT INTO simulations (owner, name, metadata, created_at) VALUES (?1, ?2, ?3, ?4)
         ON CONFLICT (owner, name) DO NOTHING",
    )
    .bind(owner)
    .bind(name)
    .bind(metadata)
    .bind(now_ms())
    .execute(pool)
    .await?;
    Ok((result.rows_affected() == 1).then(|| result.last_insert_rowid()))
}

/// The simulation `id` if the scope may see it.
///
/// # Errors
/// Database errors.
pub async fn get_simulation(
    pool: &SqlitePool,
    scope: Scope,
    id: i64,
) -> Result<Option<SimulationRow>, sqlx::Error> {
    sqlx::query(
        "SELECT s.id AS id, t.name AS owner, s.name AS name, s.metadata AS metadata,
                s.created_at AS created_at
         FROM simulations s JOIN tokens t ON t.id = s.owner
         WHERE s.id = ?1 AND (?2 OR s.owner = ?3)",
    )
    .bind(id)
    .bind(scope.admin)
    .bind(scope.owner)
    .fetch_optional(pool)
    .await?
    .as_ref()
    .map(simulation_row)
    .transpose()
}

/// Up to `limit` simulations the scope may see with ids above `after`, in id order.
///
/// # Errors
/// Database errors.
pub async fn list_simulations(
    pool: &SqlitePool,
    scope: Scope,
    after: i64,
    limit: i64,
) -> Result<Vec<SimulationRow>, sqlx::Error> {
    sqlx::query(
        "SELECT s.id AS id, t.name AS owner, s.name AS name, s.metadata AS metadata,
                s.created_at AS created_at
         FROM simulations s JOIN tokens t ON t.id = s.owner
         WHERE s.id > ?1 AND (?2 OR s.owner = ?3)
         ORDER BY s.id LIMIT ?4",
    )
    .bind(after)
    .bind(scope.admin)
    .bind(scope.owner)
    .bind(limit)
    .fetch_all(pool)
    .await?
    .iter()
    .map(simulation_row)
    .collect()
}

/// What deleting a simulation did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Deleted {
    /// Gone, with its snapshots and finished jobs.
    Deleted,
    /// The scope sees no such simulation.
    NotFound,
    /// A queued or running job references it; nothing changed.
    InUse,
}

/// Deletes simulation `id` unless a queued or running job uses it; the check and the delete are
/// one statement, so a job submitted meanwhile cannot slip in between.
///
/// # Errors
/// Database errors.
pub async fn delete_simulation(
    pool: &SqlitePool,
    scope: Scope,
    id: i64,
) -> Result<Deleted, sqlx::Error> {
    let result = sqlx::query(
        "DELETE FROM simulations
         WHERE id = ?1 AND (?2 OR owner = ?3)
           AND NOT EXISTS (SELECT 1 FROM jobs
                           WHERE simulation = ?1 AND status IN ('queued', 'running'))",
    )
    .bind(id)
    .bind(scope.admin)
    .bind(scope.owner)
    .execute(pool)
    .await?;
    if result.rows_affected() == 1 {
        return Ok(Deleted::Deleted);
    }
    Ok(match get_simulation(pool, scope, id).await? {
        Some(_) => Deleted::InUse,
        None => Deleted::NotFound,
    })
}

// ----- snapshots ------------------------------------------------------------------------------

/// A snapshot's row with its parts.
#[derive(Debug, Clone, PartialEq, Eq)]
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
}

fn part_rows(rows: &[sqlx::sqlite::SqliteRow]) -> Result<Vec<PartRow>, sqlx::Error> {
    rows.iter()
        .map(|r| {
            Ok(PartRow {
                part: r.try_get::<i64, _>("part")? as u32,
                sha256: r.try_get("sha256")?,
                bytes: r.try_get::<i64, _>("bytes")? as u64,
            })
        })
        .collect()
}

async fn snapshot_parts_of(
    conn: &mut sqlx::SqliteConnection,
    simulation: i64,
    label: &str,
) -> Result<Vec<PartRow>, sqlx::Error> {
    let rows = sqlx::query(
        "SELECT part, sha256, bytes FROM snapshot_parts
         WHERE simulation = ?1 AND label = ?2 ORDER BY part",
    )
    .bind(simulation)
    .bind(label)
    .fetch_all(&mut *conn)
    .await?;
    part_rows(&rows)
}

async fn snapshot_in(
    conn: &mut sqlx::SqliteConnection,
    simulation: i64,
    label: &str,
) -> Result<Option<SnapshotRow>, sqlx::Error> {
    let Some(row) = sqlx::query(
        "SELECT label, parts, kind, complete, header, created_at FROM snapshots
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
        label: row.try_get("label")?,
        parts: row.try_get::<i64, _>("parts")? as u32,
        kind: row.try_get("kind")?,
        complete: row.try_get("complete")?,
        header: row.try_get("header")?,
        created_at: row.try_get("created_at")?,
        files: snapshot_parts_of(conn, simulation, label).await?,
    }))
}

/// Snapshot `label` of simulation `simulation` (whose access the caller has checked).
///
/// # Errors
/// Database errors.
pub async fn get_snapshot(
    pool: &SqlitePool,
    simulation: i64,
    label: &str,
) -> Result<Option<SnapshotRow>, sqlx::Error> {
    let mut conn = pool.acquire().await?;
    snapshot_in(&mut conn, simulation, label).await
}

/// Every snapshot of a simulation, by label.
///
/// # Errors
/// Database errors.
pub async fn list_snapshots(
    pool: &SqlitePool,
    simulation: i64,
) -> Result<Vec<SnapshotRow>, sqlx::Error> {
    let mut tx = pool.begin().await?;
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

/// What recording a part did.
#[derive(Debug, Clone, PartialEq, Eq)]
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

/// Records part `part` of snapshot `label` in one transaction: creates the snapshot row with
/// `parts` files of `kind` if it is new, refuses a `parts` or a kind that disagrees with an
/// existing row or a part
/// recorded already, and when `complete_header` is given (the caller validated the whole set,
/// this part included) marks the snapshot complete with that header. The simulation's
/// existence is checked in the same transaction, so a delete that won the race is
/// [`Recorded::NoSimulation`], not a foreign-key error.
///
/// # Errors
/// Database errors.
pub async fn record_snapshot_part(
    pool: &SqlitePool,
    simulation: i64,
    label: &str,
    parts: u32,
    kind: &str,
    file: &PartRow,
    complete_header: Option<&str>,
) -> Result<Recorded, sqlx::Error> {
    let mut tx = pool.begin().await?;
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
    let (stored, stored_kind): (i64, String) =
        sqlx::query_as("SELECT parts, kind FROM snapshots WHERE simulation = ?1 AND label = ?2")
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
            "UPDATE snapshots SET complete = 1, header = ?3 WHERE simulation = ?1 AND label = ?2",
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

/// The content addresses of every part of a simulation's snapshots.
///
/// # Errors
/// Database errors.
pub async fn simulation_part_hashes(
    pool: &SqlitePool,
    simulation: i64,
) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT DISTINCT sha256 FROM snapshot_parts WHERE simulation = ?1")
        .bind(simulation)
        .fetch_all(pool)
        .await
}

/// Whether simulation `id` exists (whoever owns it).
///
/// # Errors
/// Database errors.
pub async fn simulation_exists(pool: &SqlitePool, id: i64) -> Result<bool, sqlx::Error> {
    sqlx::query_scalar("SELECT EXISTS (SELECT 1 FROM simulations WHERE id = ?1)")
        .bind(id)
        .fetch_one(pool)
        .await
}

/// Every object hash a snapshot part refers to.
///
/// # Errors
/// Database errors.
pub async fn referenced_objects(pool: &SqlitePool) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT DISTINCT sha256 FROM snapshot_parts")
        .fetch_all(pool)
        .await
}

/// Whether any part of any snapshot refers to the object `sha256`.
///
/// # Errors
/// Database errors.
pub async fn object_referenced(pool: &SqlitePool, sha256: &str) -> Result<bool, sqlx::Error> {
    sqlx::query_scalar("SELECT EXISTS (SELECT 1 FROM snapshot_parts WHERE sha256 = ?1)")
        .bind(sha256)
        .fetch_one(pool)
        .await
}

/// `SELECT 1`: is the database answering?
///
/// # Errors
/// Database errors.
pub async fn ping(pool: &SqlitePool) -> Result<(), sqlx::Error> {
    sqlx::query("SELECT 1").execute(pool).await.map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rfc3339_formats_known_instants() {
        assert_eq!(rfc3339(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339(951_782_400_123), "2000-02-29T00:00:00.123Z");
        assert_eq!(rfc3339(1_796_994_305_000), "2026-12-11T13:05:05.000Z");
        assert_eq!(rfc3339(-1), "1969-12-31T23:59:59.999Z");
    }

    async fn exec(pool: &SqlitePool, sql: &str) {
        sqlx::raw_sql(sqlx::AssertSqlSafe(sql.to_string()))
            .execute(pool)
            .await
            .unwrap_or_else(|e| panic!("{e}: {sql}"));
    }

    async fn scalar(pool: &SqlitePool, sql: &'static str) -> i64 {
        sqlx::query_scalar(sql).fetch_one(pool).await.unwrap()
    }

    async fn ids(pool: &SqlitePool, sql: &'static str) -> Vec<i64> {
        sqlx::query_scalar(sql).fetch_all(pool).await.unwrap()
    }

    /// A store written before ids were AUTOINCREMENT keeps every row, id and reference through
    /// the upgrade, and from then on a deleted simulation's or job's id is never given again.
    #[tokio::test]
    async fn the_upgrade_keeps_ids_and_references_and_ids_are_never_reused() {
        let dir = tempfile::tempdir().unwrap();
        let path = database_path(dir.path());
        let old = connect(&path).await.unwrap();
        MIGRATOR.run_to(4, &old).await.unwrap();
        exec(
            &old,
            "INSERT INTO tokens (id, name, hash, created_at) VALUES (1, 'alice', 'h1', 0);
             INSERT INTO simulations (id, owner, name, metadata, created_at)
                 VALUES (1, 1, 'a', '{}', 0), (2, 1, 'b', '{}', 0), (5, 1, 'c', '{}', 0);
             INSERT INTO snapshots (simulation, label, parts, complete, created_at)
                 VALUES (2, 'z0', 1, 1, 0), (5, 'z0', 1, 1, 0);
             INSERT INTO snapshot_parts (simulation, label, part, sha256, bytes)
                 VALUES (2, 'z0', 0, 'x', 1), (5, 'z0', 0, 'y', 1);
             INSERT INTO jobs (id, owner, simulation, spec, status, created_at)
                 VALUES (3, 1, 2, '{}', 'succeeded', 0), (7, 1, 5, '{}', 'succeeded', 0),
                        (8, 1, 1, '{}', 'queued', 0);
             INSERT INTO job_results (job, document) VALUES (3, '{}'), (7, '{}');
             INSERT INTO job_haloes (job, idx, n_bound, record) VALUES (7, 0, 10, '{}');
             INSERT INTO job_parts (job, name, body) VALUES (7, 'table', '[]');
             INSERT INTO sessions (hash, token, created_at, expires_at) VALUES ('s', 1, 0, 1);",
        )
        .await;
        old.close().await;

        let pool = open(dir.path()).await.unwrap();
        assert_eq!(
            ids(&pool, "SELECT id FROM simulations ORDER BY id").await,
            [1, 2, 5]
        );
        assert_eq!(
            ids(&pool, "SELECT id FROM jobs ORDER BY id").await,
            [3, 7, 8]
        );
        assert_eq!(
            ids(&pool, "SELECT simulation FROM jobs ORDER BY id").await,
            [2, 5, 1]
        );
        for (sql, n) in [
            ("SELECT COUNT(*) FROM snapshots", 2),
            ("SELECT COUNT(*) FROM snapshot_parts", 2),
            ("SELECT COUNT(*) FROM job_results", 2),
            ("SELECT COUNT(*) FROM job_haloes", 1),
            ("SELECT COUNT(*) FROM job_parts", 1),
            ("SELECT COUNT(*) FROM sessions", 1),
            ("SELECT COUNT(*) FROM pragma_foreign_key_check", 0),
            ("PRAGMA foreign_keys", 1),
        ] {
            assert_eq!(scalar(&pool, sql).await, n, "{sql}");
        }
        let verdict: String = sqlx::query_scalar("PRAGMA integrity_check")
            .fetch_one(&pool)
            .await
            .unwrap();
        assert_eq!(verdict, "ok");
        let mut indexes: Vec<String> = sqlx::query_scalar(
            "SELECT name FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL ORDER BY name",
        )
        .fetch_all(&pool)
        .await
        .unwrap();
        indexes.sort();
        assert_eq!(
            indexes,
            [
                "jobs_owner_id",
                "jobs_simulation",
                "jobs_status_id",
                "sessions_token",
                "snapshot_parts_sha256"
            ]
        );
        // The children still reference the tables by name, and their cascades still run.
        let parents: Vec<String> = sqlx::query_scalar(
            "SELECT DISTINCT \"table\" FROM pragma_foreign_key_list('jobs') ORDER BY 1",
        )
        .fetch_all(&pool)
        .await
        .unwrap();
        assert_eq!(parents, ["simulations", "tokens"]);
        exec(&pool, "DELETE FROM simulations WHERE id = 5").await;
        for (sql, n) in [
            ("SELECT COUNT(*) FROM snapshots", 1),
            ("SELECT COUNT(*) FROM snapshot_parts", 1),
            ("SELECT COUNT(*) FROM jobs", 2),
            ("SELECT COUNT(*) FROM job_results", 1),
            ("SELECT COUNT(*) FROM job_haloes", 0),
            ("SELECT COUNT(*) FROM job_parts", 0),
        ] {
            assert_eq!(scalar(&pool, sql).await, n, "{sql}");
        }
        // The largest ids were just deleted; the next ones are new all the same.
        let sim = insert_simulation(&pool, 1, "d", "{}")
            .await
            .unwrap()
            .unwrap();
        assert_eq!(sim, 6);
        let job = sqlx::query(
            "INSERT INTO jobs (owner, simulation, spec, created_at) VALUES (1, ?1, '{}', 0)",
        )
        .bind(sim)
        .execute(&pool)
        .await
        .unwrap()
        .last_insert_rowid();
        assert_eq!(job, 9);
        exec(&pool, "DELETE FROM simulations WHERE id = 6").await;
        assert_eq!(
            insert_simulation(&pool, 1, "e", "{}").await.unwrap(),
            Some(7)
        );
        pool.close().await;
    }
}
