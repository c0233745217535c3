//! The `simulations` table: a simulation's metadata under a name unique to its owner.

use super::{Db, DbError, Scope, now_ms};

/// A simulation's row.
#[derive(Debug, Clone, PartialEq, sqlx::FromRow)]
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

impl Db {
    /// Inserts a simulation; `Ok(None)` when the owner already has one of that name.
    ///
    /// # Errors
    /// Database errors.
    pub async fn insert_simulation(
        &self,
        owner: i64,
        name: &str,
        metadata: &str,
    ) -> Result<Option<i64>, DbError> {
        let result = sqlx::query(
            "INSERT INTO simulations (owner, name, metadata, created_at) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (owner, name) DO NOTHING",
        )
        .bind(owner)
        .bind(name)
        .bind(metadata)
        .bind(now_ms())
        .execute(&self.pool)
        .await?;
        Ok((result.rows_affected() == 1).then(|| result.last_insert_rowid()))
    }

    /// The simulation `id` if the scope may see it.
    ///
    /// # Errors
    /// Database errors.
    pub async fn get_simulation(
        &self,
        scope: Scope,
        id: i64,
    ) -> Result<Option<SimulationRow>, DbError> {
        Ok(sqlx::query_as(
            "SELECT s.id AS id, t.name AS owner, s.name AS name, s.metadata AS metadata,
                    s.created_at AS created_at
             FROM simulations s JOIN tokens t ON t.id = s.owner
             WHERE s.id = ?1 AND (?2 OR s.owner = ?3)",
        )
        .bind(id)
        .bind(scope.admin)
        .bind(scope.owner)
        .fetch_optional(&self.pool)
        .await?)
    }

    /// Up to `limit` simulations the scope may see with ids above `after`, in id order.
    ///
    /// # Errors
    /// Database errors.
    pub async fn list_simulations(
        &self,
        scope: Scope,
        after: i64,
        limit: i64,
    ) -> Result<Vec<SimulationRow>, DbError> {
        Ok(sqlx::query_as(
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
        .fetch_all(&self.pool)
        .await?)
    }

    /// Deletes simulation `id` unless a queued or running job uses it; the check and the
    /// delete are one statement, so a job submitted meanwhile cannot slip in between.
    ///
    /// # Errors
    /// Database errors.
    pub async fn delete_simulation(&self, scope: Scope, id: i64) -> Result<Deleted, DbError> {
        let result = sqlx::query(
            "DELETE FROM simulations
             WHERE id = ?1 AND (?2 OR owner = ?3)
               AND NOT EXISTS (SELECT 1 FROM jobs
                               WHERE simulation = ?1 AND status IN ('queued', 'running'))",
        )
        .bind(id)
        .bind(scope.admin)
        .bind(scope.owner)
        .execute(&self.pool)
        .await?;
        if result.rows_affected() == 1 {
            return Ok(Deleted::Deleted);
        }
        Ok(match self.get_simulation(scope, id).await? {
            Some(_) => Deleted::InUse,
            None => Deleted::NotFound,
        })
    }

    /// Whether simulation `id` exists (whoever owns it).
    ///
    /// # Errors
    /// Database errors.
    pub async fn simulation_exists(&self, id: i64) -> Result<bool, DbError> {
        Ok(
            sqlx::query_scalar("SELECT EXISTS (SELECT 1 FROM simulations WHERE id = ?1)")
                .bind(id)
                .fetch_one(&self.pool)
                .await?,
        )
    }

    /// The metadata document (JSON text) of simulation `id`, whoever owns it; `None` when it
    /// is gone.
    ///
    /// # Errors
    /// Database errors.
    pub async fn simulation_metadata(&self, id: i64) -> Result<Option<String>, DbError> {
        Ok(
            sqlx::query_scalar("SELECT metadata FROM simulations WHERE id = ?1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?,
        )
    }
}
