-- The frames output (issue 23): a run's grains and contact forces every frame_interval,
-- one row a frame, out of `results` and the `runs` view (a run of 15,000 grains records tens
-- of MB of them). Written by `PUT /api/jobs/{id}/frames` while the job is leased, read by
-- `GET /api/runs/{id}/frames` (JSON), `.../frames/{k}.vtp` and `.../frames.pvd`, deleted by
-- `DELETE /api/sweeps/{id}/frames`. No foreign key to jobs: the removal of a half-stored
-- submission deletes jobs that never ran, and frames outlive nothing but their job.
CREATE TABLE run_frames (
    job_id    INTEGER NOT NULL,  -- the run (= its uplift job's id)
    k         INTEGER NOT NULL,  -- frame index: 0 at t = 0, in time order
    t         REAL NOT NULL,     -- time of the frame [t_g]
    delta_y   REAL NOT NULL,     -- plate displacement at that time [d]
    f         REAL NOT NULL,     -- drag on the plate at that time [mg]
    grains    INTEGER NOT NULL,  -- grains in the frame
    contacts  INTEGER NOT NULL,  -- loaded contacts in the frame
    raw_bytes INTEGER NOT NULL,  -- bytes of the frame before compression (protocol::frames)
    bytes     INTEGER NOT NULL,  -- bytes of `data`
    data      BLOB NOT NULL,     -- the frame as one zlib stream (protocol::frames::compress)
    PRIMARY KEY (job_id, k)
);

-- The sweeps that asked for their frames to be deleted (DELETE /api/sweeps/{id}/frames).
-- Jobs are content-addressed and shared between sweeps: a run's frames go once every sweep
-- that has the run asked, so no sweep deletes frames another still keeps.
CREATE TABLE sweep_frames_deleted (
    sweep_id   TEXT PRIMARY KEY,  -- the sweep
    deleted_ms INTEGER NOT NULL   -- when it first asked [Unix ms]
);

-- The scene field that asks for them (dem::fields): a column of results and runs (not of
-- fits: it is not a fit-group field). NULL: the run recorded no frames.
ALTER TABLE results ADD COLUMN frame_interval REAL; -- Scene::frame_interval [t_g]

-- The runs view of 0006 with the field and whether the run's frames are kept (the frames
-- themselves stay in run_frames). The server makes it again at start-up from dem::fields.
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
       r.stop_after_peak_not_before,                -- [t_g]; NULL: no guard
       r.frame_interval,                            -- [t_g]; NULL: no frames
       EXISTS (SELECT 1 FROM run_frames f WHERE f.job_id = r.job_id) AS has_frames
FROM results r JOIN sweep_jobs sj ON sj.job_id = r.job_id;
