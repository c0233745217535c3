//! The `sessions` table: the dashboard's sign-ins, by the SHA-256 of their secret.

use super::tokens::{HashedTokenRow, TokenRow};
use super::{Db, DbError, now_ms};

impl Db {
    /// Records a dashboard session for `token` by the SHA-256 hex of its secret.
    ///
    /// # Errors
    /// Database errors.
    pub async fn insert_session(
        &self,
        hash_hex: &str,
        token: i64,
        expires_at: i64,
    ) -> Result<(), DbError> {
        let now = now_ms();
        // Expired sessions of anyone go on the way.
        sqlx::query("DELETE FROM sessions WHERE expires_at <= ?1")
            .bind(now)
            .execute(&self.pool)
            .await?;
        sqlx::query(
            "INSERT INTO sessions (hash, token, created_at, expires_at) VALUES (?1, ?2, ?3, ?4)",
        )
        .bind(hash_hex)
        .bind(token)
        .bind(now)
        .bind(expires_at)
        .execute(&self.pool)
        .await?;
        Ok(())
    }

    /// The token of the unexpired session whose secret hashes to `hash_hex`, with the
    /// session's stored hash (for the constant-time check).
    ///
    /// # Errors
    /// Database errors.
    pub async fn session_token(
        &self,
        hash_hex: &str,
    ) -> Result<Option<(TokenRow, String)>, DbError> {
        let row: Option<HashedTokenRow> = sqlx::query_as(
            "SELECT t.id AS id, t.name AS name, t.admin AS admin, t.created_at AS created_at,
                    t.revoked_at AS revoked_at, s.hash AS hash
             FROM sessions s JOIN tokens t ON t.id = s.token
             WHERE s.hash = ?1 AND s.expires_at > ?2",
        )
        .bind(hash_hex)
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|r| (r.token, r.hash)))
    }

    /// Ends a session (signing out).
    ///
    /// # Errors
    /// Database errors.
    pub async fn delete_session(&self, hash_hex: &str) -> Result<(), DbError> {
        sqlx::query("DELETE FROM sessions WHERE hash = ?1")
            .bind(hash_hex)
            .execute(&self.pool)
            .await?;
        Ok(())
    }
}
