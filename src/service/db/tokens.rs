//! The `tokens` table: API tokens by the SHA-256 of their secret.

use super::{Db, DbError, now_ms};

/// A token's row, without its hash.
#[derive(Debug, Clone, PartialEq, Eq, sqlx::FromRow)]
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

/// A token's row with its stored hash (for the constant-time check).
#[derive(sqlx::FromRow)]
pub(super) struct HashedTokenRow {
    #[sqlx(flatten)]
    pub(super) token: TokenRow,
    pub(super) hash: String,
}

impl Db {
    /// Records a new token by the SHA-256 hex of its secret. `Ok(None)` when the name is taken.
    ///
    /// # Errors
    /// Database errors.
    pub async fn insert_token(
        &self,
        name: &str,
        hash_hex: &str,
        admin: bool,
    ) -> Result<Option<i64>, DbError> {
        let result = sqlx::query(
            "INSERT INTO tokens (name, hash, admin, created_at) VALUES (?1, ?2, ?3, ?4)
             ON CONFLICT (name) DO NOTHING",
        )
        .bind(name)
        .bind(hash_hex)
        .bind(admin)
        .bind(now_ms())
        .execute(&self.pool)
        .await?;
        Ok((result.rows_affected() == 1).then(|| result.last_insert_rowid()))
    }

    /// Every token, oldest first.
    ///
    /// # Errors
    /// Database errors.
    pub async fn list_tokens(&self) -> Result<Vec<TokenRow>, DbError> {
        Ok(
            sqlx::query_as(
                "SELECT id, name, admin, created_at, revoked_at FROM tokens ORDER BY id",
            )
            .fetch_all(&self.pool)
            .await?,
        )
    }

    /// Revokes the active token `name`; `false` when there is none.
    ///
    /// # Errors
    /// Database errors.
    pub async fn revoke_token(&self, name: &str) -> Result<bool, DbError> {
        let result =
            sqlx::query("UPDATE tokens SET revoked_at = ?1 WHERE name = ?2 AND revoked_at IS NULL")
                .bind(now_ms())
                .bind(name)
                .execute(&self.pool)
                .await?;
        Ok(result.rows_affected() == 1)
    }

    /// The token whose hash is `hash_hex`, with its stored hash (for the constant-time check).
    ///
    /// # Errors
    /// Database errors.
    pub async fn token_by_hash(
        &self,
        hash_hex: &str,
    ) -> Result<Option<(TokenRow, String)>, DbError> {
        let row: Option<HashedTokenRow> = sqlx::query_as(
            "SELECT id, name, admin, created_at, revoked_at, hash FROM tokens WHERE hash = ?1",
        )
        .bind(hash_hex)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|r| (r.token, r.hash)))
    }
}
