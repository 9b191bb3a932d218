-- Sharing the cluster (docs/api.md, "Fair shares"). A claim picks, among the jobs
-- with a pending batch, the owner with the least virtual time `pass`, then that
-- owner's job with the least `pass`, then the job's first batch in the order of
-- batches_queue. A claim of c realizations advances the job's and the owner's pass
-- by c / priority (stride scheduling), so shares follow the priorities and no job
-- waits for all the batches of an older one.
ALTER TABLE jobs ADD COLUMN priority INTEGER NOT NULL DEFAULT 1 CHECK (priority BETWEEN 1 AND 100);
ALTER TABLE jobs ADD COLUMN pass REAL NOT NULL DEFAULT 0;
CREATE INDEX jobs_by_owner ON jobs (owner, state);

CREATE TABLE owners (
    owner  TEXT PRIMARY KEY,
    pass   REAL NOT NULL DEFAULT 0
) WITHOUT ROWID;
INSERT OR IGNORE INTO owners (owner) SELECT DISTINCT owner FROM jobs;

-- One row per claim: the shares and rates of the last minute (the job view's `queue`,
-- GET /v1/queue). The upkeep drops the rows older than ten minutes.
CREATE TABLE claims (
    id            INTEGER PRIMARY KEY,
    at            INTEGER NOT NULL,             -- unix ms
    job_id        INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    owner         TEXT NOT NULL,
    realizations  INTEGER NOT NULL
);
CREATE INDEX claims_by_time ON claims (at, owner, realizations);
CREATE INDEX claims_by_job ON claims (job_id, at, realizations);
