//! Bearer-token authentication.
//!
//! A token is `ttt_` followed by 64 lowercase hex digits (32 bytes from the operating system's
//! random source). The database keeps only its SHA-256; a request's token is hashed, the row
//! is looked up by that hash, and the stored hash is compared with the computed one in constant
//! time ([`subtle`]), so neither the lookup nor the comparison reveals how much of a guess was
//! right. The [`Caller`] extractor gives handlers the authenticated token.

use axum::extract::FromRequestParts;
use axum::http::header;
use axum::http::request::Parts;
use rand::TryRngCore;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::AppState;
use super::db::Scope;
use super::error::ApiError;

/// The prefix of every token, so that a leaked one is recognisable.
pub const TOKEN_PREFIX: &str = "ttt_";

/// A new random token (shown once, never stored).
///
/// # Errors
/// When the operating system's random source fails.
pub fn generate_token() -> anyhow::Result<String> {
    let mut bytes = [0u8; 32];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| anyhow::anyhow!("reading the operating system's random source: {e}"))?;
    Ok(format!("{TOKEN_PREFIX}{}", hex(&bytes)))
}

/// The SHA-256 of a token, lowercase hex: what the database stores.
pub fn hash_token(token: &str) -> String {
    hex(&Sha256::digest(token.as_bytes()))
}

fn hex(bytes: &[u8]) -> String {
    use std::fmt::Write;
    bytes
        .iter()
        .fold(String::with_capacity(2 * bytes.len()), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        })
}

/// Whether `token` has the shape of one of ours.
pub fn is_well_formed(token: &str) -> bool {
    token.strip_prefix(TOKEN_PREFIX).is_some_and(|rest| {
        rest.len() == 64
            && rest
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    })
}

/// The authenticated caller of a `/v1` request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    /// The token's row id (the owner id of what it creates).
    pub id: i64,
    /// The token's name.
    pub name: String,
    /// Sees and manages every owner's resources.
    pub admin: bool,
}

impl Caller {
    /// The caller's view of the store.
    pub fn scope(&self) -> Scope {
        Scope {
            owner: self.id,
            admin: self.admin,
        }
    }
}

/// The name of the dashboard's session cookie.
pub const SESSION_COOKIE: &str = "ttt_session";
/// How long a dashboard sign-in lasts.
pub const SESSION_SECONDS: i64 = 12 * 3600;

/// The session secret in the request's `Cookie` header, if any.
pub fn session_secret(headers: &axum::http::HeaderMap) -> Option<&str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(name, _)| *name == SESSION_COOKIE)
        .map(|(_, value)| value.trim())
}

/// The caller a dashboard session cookie stands for, if the cookie is there and valid (its
/// token not revoked, the session not expired).
///
/// # Errors
/// Database errors.
pub async fn session_caller(
    state: &AppState,
    headers: &axum::http::HeaderMap,
) -> Result<Option<Caller>, ApiError> {
    let Some(secret) = session_secret(headers) else {
        return Ok(None);
    };
    if !is_well_formed(secret) {
        return Ok(None);
    }
    let hash = hash_token(secret);
    let Some((row, stored)) = state.db.session_token(&hash).await? else {
        return Ok(None);
    };
    if !bool::from(stored.as_bytes().ct_eq(hash.as_bytes())) || row.revoked_at.is_some() {
        return Ok(None);
    }
    Ok(Some(Caller {
        id: row.id,
        name: row.name,
        admin: row.admin,
    }))
}

/// The caller of `token` (a bearer token as sent), or why it is refused.
///
/// # Errors
/// 401 for a malformed, unknown or revoked token; database errors.
pub async fn token_caller(state: &AppState, token: &str) -> Result<Caller, ApiError> {
    if !is_well_formed(token) {
        return Err(ApiError::Unauthorized("the token is malformed".into()));
    }
    let hash = hash_token(token);
    let found = state.db.token_by_hash(&hash).await?;
    let Some((row, stored)) = found else {
        return Err(ApiError::Unauthorized("unknown token".into()));
    };
    if !bool::from(stored.as_bytes().ct_eq(hash.as_bytes())) {
        return Err(ApiError::Unauthorized("unknown token".into()));
    }
    if row.revoked_at.is_some() {
        return Err(ApiError::Unauthorized("the token has been revoked".into()));
    }
    Ok(Caller {
        id: row.id,
        name: row.name,
        admin: row.admin,
    })
}

impl FromRequestParts<AppState> for Caller {
    type Rejection = ApiError;

    /// A bearer token; or, for reads only (GET, HEAD), the dashboard's session cookie, so the
    /// signed-in browser can load figures and poll jobs. Anything that changes state needs
    /// the token itself, so a cookie can never be made to act for its owner.
    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> Result<Self, ApiError> {
        let read_only = matches!(
            parts.method,
            axum::http::Method::GET | axum::http::Method::HEAD
        );
        if read_only
            && !parts.headers.contains_key(header::AUTHORIZATION)
            && let Some(caller) = session_caller(state, &parts.headers).await?
        {
            return Ok(caller);
        }
        let header = parts.headers.get(header::AUTHORIZATION).ok_or_else(|| {
            ApiError::Unauthorized("an Authorization: Bearer token is required".into())
        })?;
        let token = header
            .to_str()
            .ok()
            .and_then(|v| {
                let (scheme, rest) = v.split_once(' ')?;
                scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
            })
            .ok_or_else(|| {
                ApiError::Unauthorized("the Authorization header must be `Bearer <token>`".into())
            })?;
        token_caller(state, token).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_are_well_formed_and_distinct() {
        let a = generate_token().unwrap();
        let b = generate_token().unwrap();
        assert!(is_well_formed(&a) && is_well_formed(&b));
        assert_ne!(a, b);
        assert_eq!(hash_token(&a).len(), 64);
        assert!(!is_well_formed("ttt_abc"));
        assert!(!is_well_formed(&a.to_uppercase()));
    }

    #[test]
    fn hash_is_sha256_hex() {
        assert_eq!(
            hash_token("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
