-- Job events written by triggers, so that a claim stays one statement (UPDATE ... RETURNING)
-- and an accepted result one INSERT: fewer round trips on the single writer connection.

-- Every claim increments the fencing token: record it.
CREATE TRIGGER job_claimed AFTER UPDATE OF token ON jobs
BEGIN
    INSERT INTO job_events (job_id, at_ms, event, attempt, token, worker)
    VALUES (NEW.id, CAST(unixepoch('subsec') * 1000 AS INTEGER), 'claimed', NEW.attempts,
            NEW.token, NEW.worker);
END;

-- A stored result finishes its uplift job.
CREATE TRIGGER result_accepted AFTER INSERT ON results
BEGIN
    UPDATE jobs SET state = 'done', progress = 1, finished_ms = NEW.finished_ms,
                    lease_expires_ms = NULL
    WHERE id = NEW.job_id;
    INSERT INTO job_events (job_id, at_ms, event, attempt, token, worker)
    VALUES (NEW.job_id, NEW.finished_ms, 'done',
            (SELECT attempts FROM jobs WHERE id = NEW.job_id), NEW.token, NEW.worker);
END;
