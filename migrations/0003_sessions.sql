-- Dashboard sign-ins: a browser holds a random session secret in an HttpOnly, SameSite=Strict
-- cookie; only its SHA-256 is kept, beside the token it stands for. A revoked token's sessions
-- stop working with it; signing out deletes the row.
CREATE TABLE sessions (
    hash       TEXT    PRIMARY KEY,
    token      INTEGER NOT NULL REFERENCES tokens (id) ON DELETE CASCADE,
    created_at INTEGER NOT NULL,
    expires_at INTEGER NOT NULL
) WITHOUT ROWID;
CREATE INDEX sessions_token ON sessions (token);
