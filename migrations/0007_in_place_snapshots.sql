-- Snapshots registered where they lie (`ttt serve --import-root`), not uploaded: each part's
-- file is read at `path` (absolute, resolved, inside an import root when registered) and must
-- still have its recorded size and modification time (ns) when a job reads it. Its `sha256`
-- is '' until the background check has validated the files and hashed them; the snapshot's
-- `registration` says how far that is (`checking`, `hashing`, `ready`, `failed` with
-- `registration_error`). Uploaded snapshots have NULL in all of these. Deleting a simulation
-- deletes these rows, never the files.
ALTER TABLE snapshots ADD COLUMN registration TEXT
    CHECK (registration IN ('checking', 'hashing', 'ready', 'failed'));
ALTER TABLE snapshots ADD COLUMN registration_fraction REAL;
ALTER TABLE snapshots ADD COLUMN registration_error TEXT;
ALTER TABLE snapshot_parts ADD COLUMN path TEXT;
ALTER TABLE snapshot_parts ADD COLUMN mtime_ns INTEGER;
