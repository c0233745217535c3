-- no-transaction
-- Simulation and job ids are in URLs (and figures at those URLs are cached), so an id must
-- never come back after a delete: SQLite reuses the largest rowid unless the key is
-- AUTOINCREMENT, which only a rebuild of the table can add. Ids given before this migration
-- stay; new ones start above the largest present now.
--
-- The rebuild follows SQLite's procedure for schema changes: foreign keys off (otherwise
-- dropping the old table would cascade into snapshots, jobs and results), one transaction,
-- the children's REFERENCES simulations / jobs then name the new tables, and the foreign-key
-- check must find nothing before the commit. foreign_keys cannot change inside a transaction,
-- hence no-transaction above and BEGIN/COMMIT here. Re-running it after a crash between the
-- commit and sqlx's bookkeeping rebuilds the same tables again.
PRAGMA foreign_keys = OFF;
BEGIN IMMEDIATE;

CREATE TABLE simulations_rebuilt (
    id         INTEGER PRIMARY KEY AUTOINCREMENT,
    owner      INTEGER NOT NULL REFERENCES tokens (id),
    name       TEXT    NOT NULL,
    metadata   TEXT    NOT NULL,
    created_at INTEGER NOT NULL,
    UNIQUE (owner, name)
);
INSERT INTO simulations_rebuilt (id, owner, name, metadata, created_at)
    SELECT id, owner, name, metadata, created_at FROM simulations;
DROP TABLE simulations;
ALTER TABLE simulations_rebuilt RENAME TO simulations;

CREATE TABLE jobs_rebuilt (
    id               INTEGER PRIMARY KEY AUTOINCREMENT,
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
INSERT INTO jobs_rebuilt (id, owner, simulation, spec, status, stage, fraction, attempts,
                          cancel_requested, error, timings, created_at, started_at, finished_at)
    SELECT id, owner, simulation, spec, status, stage, fraction, attempts,
           cancel_requested, error, timings, created_at, started_at, finished_at
    FROM jobs;
DROP TABLE jobs;
ALTER TABLE jobs_rebuilt RENAME TO jobs;
CREATE INDEX jobs_status_id ON jobs (status, id);
CREATE INDEX jobs_simulation ON jobs (simulation);
CREATE INDEX jobs_owner_id ON jobs (owner, id);

-- A dangling reference fails the CHECK, which aborts the migration before the commit.
CREATE TEMP TABLE rebuild_check (dangling INTEGER NOT NULL CHECK (dangling = 0));
INSERT INTO rebuild_check SELECT COUNT(*) FROM pragma_foreign_key_check;
DROP TABLE rebuild_check;

COMMIT;
PRAGMA foreign_keys = ON;
