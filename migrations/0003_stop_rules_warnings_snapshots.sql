-- The early stop after the peak, the stop reason, the warnings and the snapshot at t_peak
-- of dem's UpliftResult (dem 0.1.0, commit a7b30a0). Never edit once applied.
-- Rows stored before this migration keep NULL in the new columns.

ALTER TABLE results ADD COLUMN stop_after_peak REAL; -- Scene::stop_after_peak [d]; NULL: off (the test runs to stop_displacement)
ALTER TABLE results ADD COLUMN stop_reason TEXT;     -- why the test ended: 'displacement', 'time' or 'after_peak'
ALTER TABLE results ADD COLUMN warnings TEXT;        -- JSON array of the result's warnings (unsafe dt_fraction, poor ledger closure); NULL when none
ALTER TABLE results ADD COLUMN snapshot TEXT;        -- JSON of dem::snapshot::Snapshot at t_peak (grains and contact forces); NULL unless the scene set snapshot_at_peak. Kept out of `result`, like the series; served by GET /api/runs/{id}/snapshot

-- The stable view, with every column of 0001 in the same order and the new ones appended.
DROP VIEW runs;
CREATE VIEW runs AS
SELECT sj.sweep_id, r.job_id AS run_id, sj.point, sj.realization, sj.reused,
       r.plate_width, r.depth_ratio, r.width_ratio, r.clearance_ratio, r.youngs_modulus,
       r.restitution, r.friction, r.polydispersity, r.v_inf, r.tau, r.dt_fraction, r.seed,
       r.stop_displacement,
       r.f0, r.t_peak, r.delta_y_peak, r.f_post, r.f_s, r.m_h, r.n_gamma, r.t_w, r.rho,
       r.plate_grains, r.plate_mass, r.f_initial, r.steps, r.dt, r.grains, r.max_overlap,
       r.wall_s, r.series_len, r.worker, r.finished_ms, r.group_key,
       r.stop_after_peak,                           -- [d]; NULL: off
       r.stop_reason,                               -- displacement, time, after_peak
       r.warnings,                                  -- JSON array; NULL when none
       r.steps * r.grains AS grain_steps,           -- work of the test [grain-steps]
       r.snapshot IS NOT NULL AS has_snapshot       -- 1 when GET /api/runs/{run_id}/snapshot has one
FROM results r JOIN sweep_jobs sj ON sj.job_id = r.job_id;
