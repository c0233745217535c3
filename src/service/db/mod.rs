//! The SQLite store behind one [`Db`] type: opening the database (WAL, foreign keys, a busy
//! timeout), the migrations of `migrations/`, and every SQL statement the service runs, as
//! methods grouped by concern ([`tokens`], [`sessions`], [`simulations`], [`snapshots`],
//! [`jobs`], [`results`]). The rest of the service sees `Db`, its row types and [`DbError`],
//! never the pool or the SQL dialect, so another database touches this module and the
//! migrations only.
//!
//! Queries are the runtime `sqlx::query*` functions with bound parameters, so building needs no
//! database. Times are unix milliseconds.

pub mod jobs;
pub mod results;
pub mod sessions;
pub mod simulations;
pub mod snapshots;
pub mod tokens;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use anyhow::Context;
use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};

pub use jobs::{Claimed, JobRow, RunTimes};
pub use results::{HaloRow, Success};
pub use simulations::{Deleted, SimulationRow};
pub use snapshots::{
    InPlaceFile, NewInPlacePart, PartRow, Recorded, Registered, Registration, SnapshotRow,
};
pub use tokens::TokenRow;

/// The database file's name inside the data directory.
pub const DATABASE_FILE: &str = "tidal-torque.sqlite";

/// The schema migrations, embedded at compile time.
pub static MIGRATOR: sqlx::migrate::Migrator = sqlx::migrate!();

/// A database error: logged by the service, never shown to a client.
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct DbError(#[from] sqlx::Error);

/// The service's database: every statement the service runs is a method of it. Cloning shares
/// the pool.
#[derive(Debug, Clone)]
pub struct Db {
    pool: SqlitePool,
}

/// Who is asking: resources are filtered to the owner's unless `admin`.
#[derive(Debug, Clone, Copy)]
pub struct Scope {
    /// The caller's token id.
    pub owner: i64,
    /// Sees everything.
    pub admin: bool,
}

/// The database path of a data directory.
pub fn database_path(data_dir: &Path) -> PathBuf {
    data_dir.join(DATABASE_FILE)
}

/// Creates `data_dir` if needed, opens (or creates) its database and applies the migrations.
///
/// # Errors
/// When the directory or database cannot be created or opened, or a migration fails (for
/// example a database written by a newer version).
pub async fn open(data_dir: &Path) -> anyhow::Result<Db> {
    std::fs::create_dir_all(data_dir)
        .with_context(|| format!("creating the data directory {}", data_dir.display()))?;
    let path = database_path(data_dir);
    let pool = connect(&path).await?;
    MIGRATOR
        .run(&pool)
        .await
        .with_context(|| format!("migrating the database {}", path.display()))?;
    Ok(Db { pool })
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

impl Db {
    /// A transaction that holds the write lock from its start (`BEGIN IMMEDIATE`). A deferred
    /// one that reads before it writes fails at once with `database is locked` when another
    /// connection commits in between (WAL's snapshot cannot be upgraded); this one waits for
    /// the lock, up to the busy timeout, before its first read.
    async fn begin_write(&self) -> Result<sqlx::Transaction<'static, sqlx::Sqlite>, sqlx::Error> {
        self.pool.begin_with("BEGIN IMMEDIATE").await
    }

    /// `SELECT 1`: is the database answering?
    ///
    /// # Errors
    /// Database errors.
    pub async fn ping(&self) -> Result<(), DbError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// Closes every connection (which checkpoints the write-ahead log); later calls fail.
    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Whether [`Db::close`] has been called.
    pub fn is_closed(&self) -> bool {
        self.pool.is_closed()
    }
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

        let db = open(dir.path()).await.unwrap();
        let pool = db.pool.clone();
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
        let sim = db.insert_simulation(1, "d", "{}").await.unwrap().unwrap();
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
        assert_eq!(db.insert_simulation(1, "e", "{}").await.unwrap(), Some(7));
        pool.close().await;
    }

    /// A job that runs on in Slurm survives a crash of the server as a queued job with its
    /// Slurm id (the attempt not counted), is claimed before older jobs, and a cancel asked
    /// while it is queued waits for the worker that can cancel it in Slurm.
    #[tokio::test]
    async fn jobs_in_slurm_are_recovered_for_re_attaching() {
        let dir = tempfile::tempdir().unwrap();
        let db = open(dir.path()).await.unwrap();
        let pool = db.pool.clone();
        exec(
            &pool,
            "INSERT INTO tokens (id, name, hash, created_at) VALUES (1, 'alice', 'h1', 0);
             INSERT INTO simulations (id, owner, name, metadata, created_at)
                 VALUES (1, 1, 'a', '{}', 0);",
        )
        .await;
        let old = db.insert_job(1, 1, "{}").await.unwrap();
        let slurm = db.insert_job(1, 1, "{}").await.unwrap();
        let plain = db.insert_job(1, 1, "{}").await.unwrap();
        for expected in [old, slurm] {
            let claimed = db.claim_job().await.unwrap().unwrap();
            assert_eq!((claimed.id, claimed.slurm_job_id), (expected, None));
        }
        db.set_slurm_job_id(slurm, "4242").await.unwrap();
        // The server dies: both were running, attempt 1.
        assert_eq!(db.recover_running(3).await.unwrap(), (2, 0));
        assert_eq!(db.jobs_left_in_slurm().await.unwrap(), [slurm]);
        let attempts = |id| {
            let pool = pool.clone();
            async move {
                sqlx::query_scalar::<_, i64>("SELECT attempts FROM jobs WHERE id = ?1")
                    .bind(id)
                    .fetch_one(&pool)
                    .await
                    .unwrap()
            }
        };
        assert_eq!((attempts(old).await, attempts(slurm).await), (1, 0));

        db.request_cancel(slurm).await.unwrap();
        db.request_cancel(plain).await.unwrap();
        let scope = Scope {
            owner: 1,
            admin: false,
        };
        let row = db.get_job(scope, slurm).await.unwrap().unwrap();
        assert_eq!(
            (
                row.status.as_str(),
                row.cancel_requested,
                row.slurm_job_id.as_deref()
            ),
            ("queued", 1, Some("4242"))
        );
        let row = db.get_job(scope, plain).await.unwrap().unwrap();
        assert_eq!(row.status, "cancelled");

        let first = db.claim_job().await.unwrap().unwrap();
        assert_eq!(
            (first.id, first.slurm_job_id.as_deref()),
            (slurm, Some("4242"))
        );
        assert_eq!(db.cancel_requested(slurm).await.unwrap(), Some(true));
        assert_eq!(db.claim_job().await.unwrap().unwrap().id, old);
        pool.close().await;
    }
}
