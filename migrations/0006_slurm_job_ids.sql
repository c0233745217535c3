-- The id Slurm gave a job that `ttt serve --executor slurm` submitted, written as soon as
-- sbatch returns it and kept after the job ends (for sacct and the job's page). A server
-- restarted while the job runs in Slurm re-attaches to it by this id instead of running it
-- again, and keeps its job directory.
ALTER TABLE jobs ADD COLUMN slurm_job_id TEXT;
