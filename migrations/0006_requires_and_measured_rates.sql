-- Issue 15: the outputs a sweep requires and the settings derived from them; the work each
-- job measured, reported by the worker with its completion, from which the coordinator
-- learns its rates. Never edit once applied. Rows from before keep NULL.

ALTER TABLE sweeps ADD COLUMN requires TEXT;  -- JSON array of the outputs required (f0, t_peak, f_post, series, snapshot), as resolved at submission
ALTER TABLE sweeps ADD COLUMN settings TEXT;  -- JSON array of the derived (or preset, or explicit) settings: {field, value, source, why, saves, grain_steps_change, summary}
ALTER TABLE sweeps ADD COLUMN estimate TEXT;  -- JSON of the estimate answered at submission (rates used and their source); core_seconds keeps its total

ALTER TABLE jobs ADD COLUMN grains INTEGER;       -- grains of the job (estimated at submission, measured once done)
ALTER TABLE jobs ADD COLUMN grain_steps REAL;     -- measured grain-steps (uplift: steps x grains; packing: settle steps x grains); NULL until a worker reports it
ALTER TABLE jobs ADD COLUMN core_seconds REAL;    -- measured CPU time of the job's threads [core s] (the slot's threads' CPU clocks)
ALTER TABLE jobs ADD COLUMN wall_seconds REAL;    -- wall time of the job in dem [s]
ALTER TABLE jobs ADD COLUMN threads INTEGER;      -- threads of the slot that ran it
CREATE INDEX jobs_measured ON jobs (kind, finished_ms) WHERE core_seconds IS NOT NULL;
