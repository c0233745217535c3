//! The result tables: `job_results` (the document as the analysis wrote it), `job_haloes`
//! (its per-halo records, for paging) and `job_parts` (its parts, serialized once).

use sqlx::SqliteConnection;

use super::{Db, DbError};

/// One stored halo record.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
pub struct HaloRow {
    /// The record's position in the document's `haloes`.
    pub idx: i64,
    /// The record (JSON text).
    pub record: String,
}

/// What a succeeded job leaves: its document, halo records and parts.
#[derive(Debug, Clone, Copy)]
pub struct Success<'a> {
    /// The document (JSON text), byte for byte.
    pub document: &'a str,
    /// The timings (JSON text).
    pub timings: &'a str,
    /// Each halo's bound particle count and record (JSON text), in document order.
    pub haloes: &'a [(i64, String)],
    /// The parts, as (name, text).
    pub parts: &'a [(String, String)],
}

async fn replace_parts_in(
    conn: &mut SqliteConnection,
    id: i64,
    parts: &[(String, String)],
) -> Result<(), sqlx::Error> {
    sqlx::query("DELETE FROM job_parts WHERE job = ?1")
        .bind(id)
        .execute(&mut *conn)
        .await?;
    for (name, body) in parts {
        sqlx::query("INSERT INTO job_parts (job, name, body) VALUES (?1, ?2, ?3)")
            .bind(id)
            .bind(name)
            .bind(body)
            .execute(&mut *conn)
            .await?;
    }
    Ok(())
}

impl Db {
    /// Records job `id`'s success at `now` in one transaction: its halo records, its parts,
    /// its document and its status.
    ///
    /// # Errors
    /// Database errors (then nothing is recorded).
    pub async fn record_success(
        &self,
        id: i64,
        success: Success<'_>,
        now: i64,
    ) -> Result<(), DbError> {
        let mut tx = self.pool.begin().await?;
        sqlx::query("DELETE FROM job_haloes WHERE job = ?1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        for (idx, (n_bound, record)) in success.haloes.iter().enumerate() {
            sqlx::query(
                "INSERT INTO job_haloes (job, idx, n_bound, record) VALUES (?1, ?2, ?3, ?4)",
            )
            .bind(id)
            .bind(idx as i64)
            .bind(n_bound)
            .bind(record)
            .execute(&mut *tx)
            .await?;
        }
        replace_parts_in(&mut tx, id, success.parts).await?;
        sqlx::query("INSERT OR REPLACE INTO job_results (job, document) VALUES (?1, ?2)")
            .bind(id)
            .bind(success.document)
            .execute(&mut *tx)
            .await?;
        sqlx::query(
            "UPDATE jobs SET status = 'succeeded', stage = 'done', fraction = 1, error = NULL,
                    timings = ?2, finished_at = ?3
             WHERE id = ?1",
        )
        .bind(id)
        .bind(success.timings)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Job `id`'s stored document, if it has one.
    ///
    /// # Errors
    /// Database errors.
    pub async fn result_document(&self, id: i64) -> Result<Option<String>, DbError> {
        Ok(
            sqlx::query_scalar("SELECT document FROM job_results WHERE job = ?1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    /// Job `id`'s stored part `name`, if it has one.
    ///
    /// # Errors
    /// Database errors.
    pub async fn result_part(&self, id: i64, name: &str) -> Result<Option<String>, DbError> {
        Ok(
            sqlx::query_scalar("SELECT body FROM job_parts WHERE job = ?1 AND name = ?2")
                .bind(id)
                .bind(name)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    /// Replaces job `id`'s stored parts with `parts`, in one transaction.
    ///
    /// # Errors
    /// Database errors (then the old parts stay).
    pub async fn replace_result_parts(
        &self,
        id: i64,
        parts: &[(String, String)],
    ) -> Result<(), DbError> {
        let mut tx = self.pool.begin().await?;
        replace_parts_in(&mut tx, id, parts).await?;
        tx.commit().await?;
        Ok(())
    }

    /// The names of job `id`'s stored figure parts (`figures/{name}.svg`).
    ///
    /// # Errors
    /// Database errors.
    pub async fn figure_part_names(&self, id: i64) -> Result<Vec<String>, DbError> {
        Ok(sqlx::query_scalar(
            "SELECT name FROM job_parts WHERE job = ?1 AND name LIKE 'figures/%'",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?)
    }

    /// Up to `limit` of job `id`'s halo records from position `from` on, in document order,
    /// with at least `min_bound` and at most `max_bound` bound particles when given.
    ///
    /// # Errors
    /// Database errors.
    pub async fn halo_page(
        &self,
        id: i64,
        from: i64,
        min_bound: Option<i64>,
        max_bound: Option<i64>,
        limit: i64,
    ) -> Result<Vec<HaloRow>, DbError> {
        Ok(sqlx::query_as(
            "SELECT idx, record FROM job_haloes
             WHERE job = ?1 AND idx >= ?2 AND (?3 IS NULL OR n_bound >= ?3)
               AND (?4 IS NULL OR n_bound <= ?4)
             ORDER BY idx LIMIT ?5",
        )
        .bind(id)
        .bind(from)
        .bind(min_bound)
        .bind(max_bound)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?)
    }
}
