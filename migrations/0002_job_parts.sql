-- The parts of a succeeded job's result that the part routes serve (Table 1's rows, one
-- histogram, …), each serialized once when the result is written, so that a read is one row
-- and no parse of the whole document. Jobs finished before this table existed get theirs
-- from the document at the first read.
CREATE TABLE job_parts (
    job  INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    name TEXT    NOT NULL,
    body TEXT    NOT NULL,
    PRIMARY KEY (job, name)
) WITHOUT ROWID;
