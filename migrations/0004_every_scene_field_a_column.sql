-- Every field of dem::Scene a column of `results`, `runs` and (but v_inf and seed) `fits`.
-- The service derives its inserts and the columns of its runs API, CSV and fits from
-- dem::fields::SCENE_FIELDS; adding a scene field is the field in dem and a migration like
-- this one (ARCHITECTURE.md, "How to add a scene field"). At start-up the server refuses a
-- database whose `results`, `runs` or `fits` lack a field of the table. Never edit once
-- applied.
--
-- Rows stored before this migration get the new columns from their group_key, which holds
-- every scene field but v_inf and seed (a field absent from it is unset, a flag false).

ALTER TABLE results ADD COLUMN stop_time REAL;               -- Scene::stop_time [t_g]; NULL: none
ALTER TABLE results ADD COLUMN sample_interval REAL;         -- Scene::sample_interval [t_g]; NULL: about 1,000 samples
ALTER TABLE results ADD COLUMN snapshot_at_peak INTEGER NOT NULL DEFAULT 0; -- Scene::snapshot_at_peak, 0 or 1
ALTER TABLE results ADD COLUMN allow_unsafe INTEGER NOT NULL DEFAULT 0;     -- Scene::allow_unsafe, 0 or 1

UPDATE results SET
    stop_time        = json_extract(group_key, '$.stop_time'),
    sample_interval  = json_extract(group_key, '$.sample_interval'),
    snapshot_at_peak = coalesce(json_extract(group_key, '$.snapshot_at_peak'), 0),
    allow_unsafe     = coalesce(json_extract(group_key, '$.allow_unsafe'), 0);

-- The fit group's scene fields that `fits` lacked (clearance_ratio among them: two groups
-- of a sweep over it could not be told apart in SQL). NULL in an optional field: unset.
ALTER TABLE fits ADD COLUMN clearance_ratio REAL;            -- floor-to-plate clearance / B [-]
ALTER TABLE fits ADD COLUMN stop_time REAL;                  -- [t_g]; NULL: none
ALTER TABLE fits ADD COLUMN sample_interval REAL;            -- [t_g]; NULL: about 1,000 samples
ALTER TABLE fits ADD COLUMN stop_after_peak REAL;            -- [d]; NULL: off
ALTER TABLE fits ADD COLUMN snapshot_at_peak INTEGER NOT NULL DEFAULT 0; -- 0 or 1
ALTER TABLE fits ADD COLUMN allow_unsafe INTEGER NOT NULL DEFAULT 0;     -- 0 or 1

UPDATE fits SET
    clearance_ratio  = json_extract(group_key, '$.clearance_ratio'),
    stop_time        = json_extract(group_key, '$.stop_time'),
    sample_interval  = json_extract(group_key, '$.sample_interval'),
    stop_after_peak  = json_extract(group_key, '$.stop_after_peak'),
    snapshot_at_peak = coalesce(json_extract(group_key, '$.snapshot_at_peak'), 0),
    allow_unsafe     = coalesce(json_extract(group_key, '$.allow_unsafe'), 0);

-- The fit group now leaves v_inf and seed out instead of writing them as 0 (the one
-- definition, dem::fields::group_key, shared with the convergence studies): the same text
-- less the two members, in the same order (json_remove keeps the order and the numbers'
-- text).
UPDATE results SET group_key = json_remove(group_key, '$.v_inf', '$.seed');
UPDATE fits SET group_key = json_remove(group_key, '$.v_inf', '$.seed');

-- The stable view, with every column of 0003 in the same order and the new ones appended.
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
       r.stop_time,                                 -- [t_g]; NULL: none
       r.sample_interval,                           -- [t_g]; NULL: about 1,000 samples
       r.snapshot_at_peak,                          -- 0 or 1
       r.allow_unsafe                               -- 0 or 1
FROM results r JOIN sweep_jobs sj ON sj.job_id = r.job_id;
