-- The whole schema of the `ttt serve` store. Times are unix milliseconds (UTC); JSON columns
-- hold documents the service writes and reads back whole.

-- API tokens. Only the SHA-256 (lowercase hex) of a token is stored; revoked tokens stay, so
-- that what they own keeps its owner.
CREATE TABLE tokens (
    id         INTEGER PRIMARY KEY,
    name       TEXT    NOT NULL UNIQUE,
    hash       TEXT    NOT NULL UNIQUE,
    admin      INTEGER NOT NULL DEFAULT 0 CHECK (admin IN (0, 1)),
    created_at INTEGER NOT NULL,
    revoked_at INTEGER
);

-- A simulation: the metadata its Gadget files do not carry (cosmology, units, softening, the
-- Lagrangian-position source, an optional analytic spectrum), as JSON. Names are unique per
-- owner, so that a dashboard can address a run by name.
CREATE TABLE simulations (
    id         INTEGER PRIMARY KEY,
    owner      INTEGER NOT NULL REFERENCES tokens (id),
    name       TEXT    NOT NULL,
    metadata   TEXT    NOT NULL,
    created_at INTEGER NOT NULL,
    UNIQUE (owner, name)
);

-- A labelled snapshot of a simulation, uploaded in `parts` files; `complete` once every part
-- is recorded, `header` the parsed Gadget header.
CREATE TABLE snapshots (
    simulation INTEGER NOT NULL REFERENCES simulations (id) ON DELETE CASCADE,
    label      TEXT    NOT NULL,
    parts      INTEGER NOT NULL CHECK (parts >= 1),
    complete   INTEGER NOT NULL DEFAULT 0 CHECK (complete IN (0, 1)),
    header     TEXT,
    created_at INTEGER NOT NULL,
    PRIMARY KEY (simulation, label)
);

-- One file of a snapshot: the content address (SHA-256 hex) of its bytes in the store.
CREATE TABLE snapshot_parts (
    simulation INTEGER NOT NULL,
    label      TEXT    NOT NULL,
    part       INTEGER NOT NULL CHECK (part >= 0),
    sha256     TEXT    NOT NULL,
    bytes      INTEGER NOT NULL CHECK (bytes >= 0),
    PRIMARY KEY (simulation, label, part),
    FOREIGN KEY (simulation, label) REFERENCES snapshots (simulation, label) ON DELETE CASCADE
);
CREATE INDEX snapshot_parts_sha256 ON snapshot_parts (sha256);

-- An analysis job. Workers claim the oldest queued row with one UPDATE … RETURNING; a
-- simulation cannot be deleted while a queued or running job references it (checked by the
-- service), and deleting it deletes its finished jobs and their results.
CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY,
    owner            INTEGER NOT NULL REFERENCES tokens (id),
    simulation       INTEGER NOT NULL REFERENCES simulations (id) ON DELETE CASCADE,
    spec             TEXT    NOT NULL,
    status           TEXT    NOT NULL DEFAULT 'queued'
                     CHECK (status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')),
    stage            TEXT,
    fraction         REAL,
    attempts         INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0 CHECK (cancel_requested IN (0, 1)),
    error            TEXT,
    timings          TEXT,
    created_at       INTEGER NOT NULL,
    started_at       INTEGER,
    finished_at      INTEGER
);
CREATE INDEX jobs_status_id ON jobs (status, id);
CREATE INDEX jobs_simulation ON jobs (simulation);
CREATE INDEX jobs_owner_id ON jobs (owner, id);

-- The result document of a succeeded job, byte for byte what `ttt analyze --out` writes.
CREATE TABLE job_results (
    job      INTEGER PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    document TEXT    NOT NULL
);

-- One halo record of a job's result, for keyset pagination filtered by size.
CREATE TABLE job_haloes (
    job     INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    idx     INTEGER NOT NULL,
    n_bound INTEGER NOT NULL,
    record  TEXT    NOT NULL,
    PRIMARY KEY (job, idx)
);
