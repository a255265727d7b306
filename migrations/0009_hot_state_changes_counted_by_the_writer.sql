-- The two state changes of every round trip, a claim (queued -> leased) and a stored result
-- (-> done), are counted into `sweep_counts` by the job writer itself, once per group
-- commit (server/src/store/counts.rs), instead of by 0005's trigger at an UPDATE and an
-- upsert each. Every other change is still counted by the trigger.
--
-- A statement that counts its own changes bumps `self_counted`; the trigger skips exactly
-- those changes. A change made by any other statement, or by any other connection, is
-- counted as before.
ALTER TABLE jobs ADD COLUMN self_counted INTEGER NOT NULL DEFAULT 0;

-- The trigger's body is 0005's, unchanged (SQLite cannot alter a trigger); only its WHEN
-- gains the `self_counted` test.
DROP TRIGGER job_counted;

CREATE TRIGGER job_counted AFTER UPDATE OF state, expirations ON jobs
WHEN (OLD.state IS NOT NEW.state OR OLD.expirations IS NOT NEW.expirations)
     AND NEW.self_counted IS OLD.self_counted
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

-- A stored result finishes its job in the statement after its INSERT
-- (server/src/completion.rs), which counts the change itself and records the `done` event.
DROP TRIGGER result_accepted;
