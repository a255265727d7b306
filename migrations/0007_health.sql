-- One row that GET /healthz writes through the job writer thread (at most once a second), so
-- the probe proves the writer thread runs and the file takes a commit. Never edit once
-- applied.
CREATE TABLE health (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    probed_ms INTEGER NOT NULL -- Unix ms of the last successful probe
);
