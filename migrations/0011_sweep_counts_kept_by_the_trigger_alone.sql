-- `sweep_counts` has one owner: its triggers. Until now Rust wrote it too: the job writer
-- counted a claim and a stored result itself (0009, skipped by the trigger through
-- `jobs.self_counted`), and the submission added each chunk's memberships (0005). Now
-- - `job_counted` counts every change of a job's state or expirations, the claim and the
--   stored result included (0005's body, unchanged; its WHEN loses the `self_counted` test,
--   and the column goes);
-- - `sweep_job_counted` (new) adds a job's share when it joins a sweep, as
--   `sweep_job_uncounted` (0008) takes it away when it leaves;
-- - `sweep_uncounted` (new) removes a removed sweep's rows.
-- The counts are then right whichever statement changes a job. Cost: docs/performance.md.
DROP TRIGGER job_counted;

CREATE TRIGGER job_counted AFTER UPDATE OF state, expirations ON jobs
WHEN OLD.state IS NOT NEW.state OR OLD.expirations IS NOT NEW.expirations
BEGIN
    UPDATE sweep_counts SET n = n - 1, grain_steps = grain_steps - OLD.est_grain_steps,
           new_grain_steps = new_grain_steps
                             - CASE WHEN sj.reused THEN 0.0 ELSE OLD.est_grain_steps END,
           max_grain_steps = CASE WHEN n = 1 THEN NULL ELSE max_grain_steps END,
           expirations = expirations - OLD.expirations
    FROM sweep_jobs sj
    WHERE sj.job_id = OLD.id AND sweep_counts.sweep_id = sj.sweep_id
      AND sweep_counts.kind = OLD.kind AND sweep_counts.state = OLD.state;
    INSERT INTO sweep_counts (sweep_id, kind, state, n, grain_steps, new_grain_steps,
                              max_grain_steps, first_started_ms, expirations)
    SELECT sj.sweep_id, NEW.kind, NEW.state, 1, NEW.est_grain_steps,
           CASE WHEN sj.reused THEN 0.0 ELSE NEW.est_grain_steps END, NEW.est_grain_steps,
           CASE WHEN sj.reused THEN NULL ELSE NEW.started_ms END, NEW.expirations
    FROM sweep_jobs sj WHERE sj.job_id = NEW.id
    ON CONFLICT (sweep_id, kind, state) DO UPDATE SET
        n = n + 1, grain_steps = grain_steps + excluded.grain_steps,
        new_grain_steps = new_grain_steps + excluded.new_grain_steps,
        max_grain_steps = MAX(COALESCE(max_grain_steps, excluded.max_grain_steps),
                              excluded.max_grain_steps),
        first_started_ms = COALESCE(MIN(first_started_ms, excluded.first_started_ms),
                                    first_started_ms, excluded.first_started_ms),
        expirations = expirations + excluded.expirations;
END;

ALTER TABLE jobs DROP COLUMN self_counted;

CREATE TRIGGER sweep_job_counted AFTER INSERT ON sweep_jobs
BEGIN
    INSERT INTO sweep_counts (sweep_id, kind, state, n, grain_steps, new_grain_steps,
                              max_grain_steps, first_started_ms, expirations)
    SELECT NEW.sweep_id, j.kind, j.state, 1, j.est_grain_steps,
           CASE WHEN NEW.reused THEN 0.0 ELSE j.est_grain_steps END, j.est_grain_steps,
           CASE WHEN NEW.reused THEN NULL ELSE j.started_ms END, j.expirations
    FROM jobs j WHERE j.id = NEW.job_id
    ON CONFLICT (sweep_id, kind, state) DO UPDATE SET
        n = n + 1, grain_steps = grain_steps + excluded.grain_steps,
        new_grain_steps = new_grain_steps + excluded.new_grain_steps,
        max_grain_steps = MAX(COALESCE(max_grain_steps, excluded.max_grain_steps),
                              excluded.max_grain_steps),
        first_started_ms = COALESCE(MIN(first_started_ms, excluded.first_started_ms),
                                    first_started_ms, excluded.first_started_ms),
        expirations = expirations + excluded.expirations;
END;

CREATE TRIGGER sweep_uncounted AFTER DELETE ON sweeps
BEGIN
    DELETE FROM sweep_counts WHERE sweep_id = OLD.id;
END;
