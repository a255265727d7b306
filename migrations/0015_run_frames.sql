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
