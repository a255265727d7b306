-- Sweeps that ask for a precision instead of a number of realisations (dem::precision,
-- server/src/analysis/precision.rs). One row per unit of a precision sweep: a fit group
-- (target alpha) or a grid point (f0, f_post), with the seeds it has been given so far and
-- the decisions taken (`batch`). Every decision is one transaction with the jobs it adds,
-- guarded by `batch`, so a coordinator killed mid-decision neither loses it nor takes it
-- twice. `precision_decisions` keeps each decision for the record.
CREATE TABLE precision_units (
    sweep_id   TEXT NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
    unit       TEXT NOT NULL,     -- the fit group's key, or the grid point's index
    points     TEXT NOT NULL,     -- JSON array of the grid points it holds
    seeds      INTEGER NOT NULL,  -- realisations asked for so far
    batch      INTEGER NOT NULL,  -- decisions taken
    state      TEXT NOT NULL,     -- sampling | met | max_reached | no_result
    achieved   REAL,              -- relative standard error at the last decision [-]
    updated_ms INTEGER NOT NULL,
    PRIMARY KEY (sweep_id, unit)
);
CREATE INDEX precision_units_sampling ON precision_units (sweep_id) WHERE state = 'sampling';

CREATE TABLE precision_decisions (
    sweep_id     TEXT NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
    unit         TEXT NOT NULL,
    batch        INTEGER NOT NULL,  -- 1 for the first decision
    seeds_before INTEGER NOT NULL,
    seeds_after  INTEGER NOT NULL,
    achieved     REAL,              -- relative standard error at seeds_before [-]
    decision     TEXT NOT NULL,     -- grow | met | max_reached | no_result
    priority     INTEGER,           -- claim priority of the added tests (grow)
    decided_ms   INTEGER NOT NULL,
    PRIMARY KEY (sweep_id, unit, batch)
);

-- The estimate's expected seeds and cost beside what the sweep took, written when it ends.
ALTER TABLE sweeps ADD COLUMN precision_outcome TEXT;
