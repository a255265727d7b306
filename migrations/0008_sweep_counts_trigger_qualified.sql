-- 0006 gave `jobs` a `grain_steps` column (what a worker measured), so the unqualified
-- `grain_steps` of 0005's `sweep_job_uncounted` trigger (an UPDATE of sweep_counts FROM jobs)
-- became ambiguous: removing a half-stored sweep at start-up failed. The same trigger with
-- every sweep_counts column named by its table.
DROP TRIGGER sweep_job_uncounted;

CREATE TRIGGER sweep_job_uncounted AFTER DELETE ON sweep_jobs
BEGIN
    UPDATE sweep_counts SET n = sweep_counts.n - 1,
           grain_steps = sweep_counts.grain_steps - j.est_grain_steps,
           new_grain_steps = sweep_counts.new_grain_steps
                             - CASE WHEN OLD.reused THEN 0.0 ELSE j.est_grain_steps END,
           expirations = sweep_counts.expirations - j.expirations
    FROM jobs j
    WHERE j.id = OLD.job_id AND sweep_counts.sweep_id = OLD.sweep_id
      AND sweep_counts.kind = j.kind AND sweep_counts.state = j.state;
END;
