-- The coordinator at campaign scale (issue 12): kept progress counts, sweeps stored in
-- chunks, idempotent claims. Never edit once applied.

-- A sweep whose jobs are still being stored (chunk by chunk, on the job writer) is
-- 'submitting' = 1: it is in no list, no detail, no stream and no watcher until its last
-- chunk flips it to 0 (with its packing jobs, in one call). A coordinator that restarts
-- with such a sweep removes it (the submission was never answered).
ALTER TABLE sweeps ADD COLUMN submitting INTEGER NOT NULL DEFAULT 0;

-- The worker-chosen request id of the claim that made the current lease (NULL: none given).
-- A claim retried with the same id gets the same lease back; a completion's claim of the
-- next job uses 'next:<job id>:<token>' of the completed lease, so a repeated
-- complete-with-next answers the same next job.
ALTER TABLE jobs ADD COLUMN claim_request TEXT;
CREATE INDEX jobs_claim_request ON jobs (claim_request) WHERE claim_request IS NOT NULL;

-- Progress kept as jobs change state: one row per (sweep, kind, state) with the count and
-- sums that GET /api/sweeps, GET /api/sweeps/{id} and the event streams need, maintained
-- by the triggers below inside the statements that change a job, and by the submission in
-- the statements that add a sweep's jobs (so it is exact at every commit). Readers never
-- aggregate over the jobs of a sweep.
CREATE TABLE sweep_counts (
    sweep_id        TEXT NOT NULL,          -- sweeps.id
    kind            TEXT NOT NULL,          -- packing, uplift
    state           TEXT NOT NULL,          -- jobs.state
    n               INTEGER NOT NULL,       -- jobs of the sweep in this kind and state
    grain_steps     REAL NOT NULL,          -- their summed est_grain_steps [-]
    new_grain_steps REAL NOT NULL,          -- the same over the jobs not reused by the sweep [-]
    max_grain_steps REAL,                   -- largest est_grain_steps that entered this row since it was last empty (an upper bound of the largest now) [-]
    first_started_ms INTEGER,               -- earliest started_ms of a non-reused job that entered this row
    expirations     INTEGER NOT NULL,       -- summed jobs.expirations
    PRIMARY KEY (sweep_id, kind, state)
);

INSERT INTO sweep_counts
SELECT sj.sweep_id, j.kind, j.state, COUNT(*), TOTAL(j.est_grain_steps),
       TOTAL(CASE WHEN sj.reused THEN 0.0 ELSE j.est_grain_steps END),
       MAX(j.est_grain_steps), MIN(CASE WHEN sj.reused THEN NULL ELSE j.started_ms END),
       TOTAL(j.expirations)
FROM sweep_jobs sj JOIN jobs j ON j.id = sj.job_id
GROUP BY sj.sweep_id, j.kind, j.state;

-- A job joins a sweep: the submission adds its chunk's jobs to these rows itself, one
-- upsert per (kind, state) per chunk (server/src/submission.rs), cheaper than a trigger per
-- membership row.

-- A job leaves a sweep (a sweep removed because its submission never finished).
CREATE TRIGGER sweep_job_uncounted AFTER DELETE ON sweep_jobs
BEGIN
    UPDATE sweep_counts SET n = n - 1, grain_steps = grain_steps - j.est_grain_steps,
           new_grain_steps = new_grain_steps
                             - CASE WHEN OLD.reused THEN 0.0 ELSE j.est_grain_steps END,
           expirations = sweep_counts.expirations - j.expirations
    FROM jobs j
    WHERE j.id = OLD.job_id AND sweep_counts.sweep_id = OLD.sweep_id
      AND sweep_counts.kind = j.kind AND sweep_counts.state = j.state;
END;

-- A job changes state (or a lease expires): its contribution moves from the old row to the
-- new one in every sweep it serves.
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
