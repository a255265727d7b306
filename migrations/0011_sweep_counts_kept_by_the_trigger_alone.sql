-- `sweep_counts` has one owner again: the `job_counted` trigger counts every change of a
-- job's state or expirations, the claim and the stored result included. 0009 had the job
-- writer count those two itself (skipped by the trigger through `jobs.self_counted`), for
-- about 10 % of the coordinator's CPU per round trip; two owners of one table proved one too
-- many (issue "a field declared once, the server by concern"), and the trigger counts a
-- change whoever makes it. The trigger's body is 0005's, unchanged; its WHEN loses the
-- `self_counted` test, and the column goes.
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
