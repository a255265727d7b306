-- Initial schema of the sweep service. Never edit once applied: add a new numbered file.
-- Times are Unix milliseconds (INTEGER); physical quantities are in the reduced units of
-- the dem crate (m, d, g; time in t_g). Names of tables, views and the columns of `runs`
-- and `fits` are part of the public contract (README, "Service").

-- One row per submitted sweep.
CREATE TABLE sweeps (
    id           TEXT PRIMARY KEY,      -- UUID v4 (text form) given at submission
    name         TEXT NOT NULL,         -- the user's name for the sweep
    definition   TEXT NOT NULL,         -- the submitted definition, JSON {name, scene, grid, realizations}
    state        TEXT NOT NULL          -- 'active' (jobs pending), 'done' (all jobs ended), 'cancelled'
                 CHECK (state IN ('active', 'done', 'cancelled')),
    uplift_tests INTEGER NOT NULL,      -- uplift tests of the expansion: grid product x realizations
    reused       INTEGER NOT NULL,      -- of those, how many were already finished by an earlier sweep
    grain_steps  REAL NOT NULL,         -- estimated grain-steps of the new work (packings + uplift tests)
    core_seconds REAL NOT NULL,         -- grain_steps at the configured dem bench rate [core s]
    created_ms   INTEGER NOT NULL,      -- submission time
    finished_ms  INTEGER                -- when it became 'done' or 'cancelled'
);

-- Settled packings, content-addressed and shared by every sweep.
CREATE TABLE packings (
    hash             TEXT PRIMARY KEY,  -- sha256 hex of "packing", dem version, canonical PackingParams JSON
    params           TEXT NOT NULL,     -- the PackingParams, JSON
    dem_version      TEXT NOT NULL,     -- dem::VERSION that the hash was made with
    data             BLOB,              -- Packing::to_bytes(); NULL until a worker uploaded it
    bytes            INTEGER,           -- length of data
    grains           INTEGER,           -- grains of the packing, free and fixed
    packing_fraction REAL,              -- measured packing fraction [-]
    bulk_density     REAL,              -- measured bulk density rho [m/d^3]
    created_ms       INTEGER NOT NULL,  -- when a sweep first asked for it
    ready_ms         INTEGER            -- when its data arrived
);

-- The work: packing jobs and uplift jobs (an uplift job waits for its packing).
CREATE TABLE jobs (
    id               INTEGER PRIMARY KEY,  -- job id used in the worker endpoints
    kind             TEXT NOT NULL CHECK (kind IN ('packing', 'uplift')),
    hash             TEXT NOT NULL,        -- identity: the packing hash, or sha256 of "uplift", dem version, canonical Scene JSON
    packing_hash     TEXT NOT NULL REFERENCES packings (hash), -- the packing it needs (itself for packing jobs)
    payload          TEXT NOT NULL,        -- PackingParams JSON (packing jobs) or Scene JSON (uplift jobs)
    priority         INTEGER NOT NULL,     -- claim order: lower first (packings 0, uplift tests 1)
    state            TEXT NOT NULL         -- waiting (for its packing), queued, leased, done, failed, cancelled
                     CHECK (state IN ('waiting', 'queued', 'leased', 'done', 'failed', 'cancelled')),
    attempts         INTEGER NOT NULL DEFAULT 0, -- claims so far (a lease handed back on shutdown is not counted)
    max_attempts     INTEGER NOT NULL,     -- after this many attempts a failure or expiry is final
    token            INTEGER NOT NULL DEFAULT 0, -- fencing token: incremented by every claim
    worker           TEXT,                 -- name of the worker holding the lease
    lease_expires_ms INTEGER,              -- end of the current lease
    progress         REAL NOT NULL DEFAULT 0,    -- fraction done reported by the last heartbeat [0, 1]
    cancel_requested INTEGER NOT NULL DEFAULT 0, -- 1: the next heartbeat tells the worker to stop
    expirations      INTEGER NOT NULL DEFAULT 0, -- leases of this job that expired
    error            TEXT,                 -- text of the last failure (kept when the job fails for good)
    est_grain_steps  REAL NOT NULL,        -- estimated grain-steps of this job
    created_ms       INTEGER NOT NULL,     -- when it was first created
    started_ms       INTEGER,              -- first claim
    finished_ms      INTEGER,              -- when it became done, failed or cancelled
    UNIQUE (kind, hash)
);
CREATE INDEX jobs_claim ON jobs (state, priority, id);
CREATE INDEX jobs_packing ON jobs (packing_hash, state);
CREATE INDEX jobs_lease ON jobs (state, lease_expires_ms);

-- Which jobs make up which sweep (a job may serve several sweeps).
CREATE TABLE sweep_jobs (
    sweep_id    TEXT NOT NULL REFERENCES sweeps (id),
    job_id      INTEGER NOT NULL REFERENCES jobs (id),
    point       INTEGER,            -- index of the grid point (row-major over the sorted grid fields); NULL for packing jobs
    realization INTEGER NOT NULL,   -- realisation index r: the scene's seed is scene.seed + r
    reused      INTEGER NOT NULL,   -- 1 when the job was already done before this sweep was submitted
    PRIMARY KEY (sweep_id, job_id)
);
CREATE INDEX sweep_jobs_job ON sweep_jobs (job_id);

-- Every change of a job's lease: the audit trail of claims, expiries and completions.
CREATE TABLE job_events (
    id      INTEGER PRIMARY KEY,
    job_id  INTEGER NOT NULL REFERENCES jobs (id),
    at_ms   INTEGER NOT NULL,
    event   TEXT NOT NULL,  -- claimed, expired, done, duplicate, stale, retry, failed, released, cancelled
    attempt INTEGER,        -- jobs.attempts at the time
    token   INTEGER,        -- fencing token concerned
    worker  TEXT,           -- worker concerned
    detail  TEXT            -- error text or other detail
);
CREATE INDEX job_events_job ON job_events (job_id);

-- One row per finished uplift test (per job, whatever the number of sweeps it serves).
CREATE TABLE results (
    job_id            INTEGER PRIMARY KEY REFERENCES jobs (id),
    token             INTEGER NOT NULL, -- fencing token of the lease that delivered it
    worker            TEXT,             -- worker that delivered it
    group_key         TEXT NOT NULL,    -- canonical JSON of the scene less v_inf and seed: the fit group
    -- Scene parameters (dem::Scene):
    plate_width       REAL NOT NULL,    -- B [d]
    depth_ratio       REAL NOT NULL,    -- H/B [-]
    width_ratio       REAL NOT NULL,    -- L/B [-]
    clearance_ratio   REAL NOT NULL,    -- floor-to-plate clearance / B [-]
    youngs_modulus    REAL NOT NULL,    -- E [mg/d^2]
    restitution       REAL NOT NULL,    -- e_r [-]
    friction          REAL NOT NULL,    -- mu [-]
    polydispersity    REAL NOT NULL,    -- p [-]
    v_inf             REAL NOT NULL,    -- final plate velocity [sqrt(g d)]
    tau               REAL NOT NULL,    -- acceleration time [t_g]
    dt_fraction       REAL NOT NULL,    -- dt / min(t_c, tau, t_p) [-]
    seed              INTEGER NOT NULL, -- packing realisation seed
    stop_displacement REAL NOT NULL,    -- plate displacement at which the test ends [d]
    -- Measurements (dem::UpliftResult):
    f0                REAL NOT NULL,    -- peak drag F0 [mg]
    t_peak            REAL NOT NULL,    -- time of the peak [t_g]
    delta_y_peak      REAL NOT NULL,    -- plate displacement at the peak [d]
    f_post            REAL,             -- mean drag over delta_y in [4 d, 8 d] [mg]; NULL when stopped before 8 d
    f_s               REAL NOT NULL,    -- quasi-static capacity N_gamma M_h g [mg]
    m_h               REAL NOT NULL,    -- hydrostatic mass rho B H d [m]
    n_gamma           REAL NOT NULL,    -- 1 + (H/B) tan 15 deg [-]
    t_w               REAL NOT NULL,    -- elastic wave time (H/d) t_c [t_g]
    rho               REAL NOT NULL,    -- bulk density of the packing [m/d^3]
    plate_grains      INTEGER NOT NULL, -- grains tagged as the plate
    plate_mass        REAL NOT NULL,    -- plate mass [m]
    f_initial         REAL NOT NULL,    -- drag at t = 0 [mg]
    steps             INTEGER NOT NULL, -- time steps taken
    dt                REAL NOT NULL,    -- time step [t_g]
    grains            INTEGER NOT NULL, -- grains in the system
    max_overlap       REAL NOT NULL,    -- largest overlap / smaller diameter [-]
    wall_s            REAL NOT NULL,    -- wall time of the uplift test, packing excluded [s]
    result            TEXT NOT NULL,    -- the whole UpliftResult as JSON, series left out
    series_len        INTEGER NOT NULL, -- samples in series
    series            BLOB NOT NULL,    -- samples as little-endian f32 triples (t, delta_y, F), 12 bytes each
    finished_ms       INTEGER NOT NULL  -- when it was accepted
);

-- The stable view for users: one row per finished uplift test of each sweep.
CREATE VIEW runs AS
SELECT sj.sweep_id, r.job_id AS run_id, sj.point, sj.realization, sj.reused,
       r.plate_width, r.depth_ratio, r.width_ratio, r.clearance_ratio, r.youngs_modulus,
       r.restitution, r.friction, r.polydispersity, r.v_inf, r.tau, r.dt_fraction, r.seed,
       r.stop_displacement,
       r.f0, r.t_peak, r.delta_y_peak, r.f_post, r.f_s, r.m_h, r.n_gamma, r.t_w, r.rho,
       r.plate_grains, r.plate_mass, r.f_initial, r.steps, r.dt, r.grains, r.max_overlap,
       r.wall_s, r.series_len, r.worker, r.finished_ms, r.group_key
FROM results r JOIN sweep_jobs sj ON sj.job_id = r.job_id;

-- Fits of F0 = F_s + alpha v_inf per group (all scene fields but v_inf and seed) of a sweep.
-- Refreshed when a sweep ends and whenever its fits are requested over the API.
CREATE TABLE fits (
    sweep_id          TEXT NOT NULL REFERENCES sweeps (id),
    group_key         TEXT NOT NULL,    -- canonical JSON of the group's scene less v_inf and seed
    plate_width       REAL NOT NULL,    -- B [d]
    depth_ratio       REAL NOT NULL,    -- H/B [-]
    width_ratio       REAL NOT NULL,    -- L/B [-]
    youngs_modulus    REAL NOT NULL,    -- E [mg/d^2]
    restitution       REAL NOT NULL,    -- e_r [-]
    friction          REAL NOT NULL,    -- mu [-]
    polydispersity    REAL NOT NULL,    -- p [-]
    tau               REAL NOT NULL,    -- acceleration time [t_g]
    dt_fraction       REAL NOT NULL,    -- [-]
    stop_displacement REAL NOT NULL,    -- [d]
    runs              INTEGER NOT NULL, -- finished uplift tests in the group
    velocities        INTEGER NOT NULL, -- distinct v_inf values
    realizations      INTEGER NOT NULL, -- distinct seeds
    f_s               REAL NOT NULL,    -- F_s used as the fixed intercept: mean f_s of the group's runs [mg]
    alpha             REAL,             -- slope with the intercept fixed at f_s [m sqrt(g/d)]
    alpha_error       REAL,             -- its standard error
    alpha_free        REAL,             -- slope of the free-intercept fit
    intercept_free    REAL,             -- intercept of the free-intercept fit [mg]
    alpha_free_error  REAL,             -- its standard error
    alpha_spread      REAL,             -- standard deviation across realisations of the per-seed fixed-intercept alpha
    m_h               REAL NOT NULL,    -- mean measured M_h [m]
    t_w               REAL NOT NULL,    -- mean measured t_w [t_g]
    model_alpha       REAL NOT NULL,    -- (M_h/t_w) / (tau/(2 t_w) + 1): the model with beta = 2
    beta              REAL,             -- beta fitted over all groups of the sweep (same for every row)
    model_alpha_beta  REAL,             -- the model with the fitted beta
    updated_ms        INTEGER NOT NULL, -- when this row was computed
    PRIMARY KEY (sweep_id, group_key)
);
