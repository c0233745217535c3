-- A label of a simulation holds either particles or a simulation code's halo catalogue (a
-- GADGET-4 fof_subhalo_tab), uploaded the same way; the kind is what the first part's content
-- was, and every further part must be of the same kind.
ALTER TABLE snapshots ADD COLUMN kind TEXT NOT NULL DEFAULT 'snapshot'
    CHECK (kind IN ('snapshot', 'catalogue'));
