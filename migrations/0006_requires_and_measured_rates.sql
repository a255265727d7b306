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

-- The early stop's guard, a scene field (dem::fields): a column of results, fits and runs.
ALTER TABLE results ADD COLUMN stop_after_peak_not_before REAL; -- Scene::stop_after_peak_not_before [t_g]; NULL: no guard
ALTER TABLE fits ADD COLUMN stop_after_peak_not_before REAL;    -- [t_g]; NULL: no guard
UPDATE results SET stop_after_peak_not_before = json_extract(group_key, '$.stop_after_peak_not_before');
UPDATE fits SET stop_after_peak_not_before = json_extract(group_key, '$.stop_after_peak_not_before');

DROP VIEW runs;
CREATE VIEW runs AS
SELECT sj.sweep_id, r.job_id AS run_id, sj.point, sj.realization, sj.reused,
       r.plate_width, r.depth_ratio, r.width_ratio, r.clearance_ratio, r.youngs_modulus,
       r.restitution, r.friction, r.polydispersity, r.v_inf, r.tau, r.dt_fraction, r.seed,
       r.stop_displacement,
       r.f0, r.t_peak, r.delta_y_peak, r.f_post, r.f_s, r.m_h, r.n_gamma, r.t_w, r.rho,
       r.plate_grains, r.plate_mass, r.f_initial, r.steps, r.dt, r.grains, r.max_overlap,
       r.wall_s, r.series_len, r.worker, r.finished_ms, r.group_key,
       r.stop_after_peak, r.stop_reason, r.warnings,
       r.steps * r.grains AS grain_steps,
       r.snapshot IS NOT NULL AS has_snapshot,
       r.stop_time, r.sample_interval, r.snapshot_at_peak, r.allow_unsafe,
       r.stop_after_peak_not_before                 -- [t_g]; NULL: no guard
FROM results r JOIN sweep_jobs sj ON sj.job_id = r.job_id;
