-- The three indexes of `jobs` that the lease path searches hold only the jobs in the state
-- each search asks for, instead of every job:
--
--   jobs_claim    the next job to claim       (state = 'queued', by priority then id)
--   jobs_lease    the leases that run out     (state = 'leased', by lease_expires_ms)
--   jobs_packing  the tests behind a packing  (state = 'waiting', by packing_hash)
--
-- A job that leaves these states for good (done, failed, cancelled) leaves the indexes, so
-- a stored result changes one of them (jobs_lease) instead of three, a claim two instead
-- of three, and the indexes no longer grow with the finished jobs of past campaigns. Every
-- query of the service that used them names the state they hold (the lease path, the
-- reaper, a packing's release and failure, the status's running leases).
DROP INDEX jobs_claim;
DROP INDEX jobs_lease;
DROP INDEX jobs_packing;
CREATE INDEX jobs_claim ON jobs (priority, id) WHERE state = 'queued';
CREATE INDEX jobs_lease ON jobs (lease_expires_ms) WHERE state = 'leased';
CREATE INDEX jobs_packing ON jobs (packing_hash) WHERE state = 'waiting';
