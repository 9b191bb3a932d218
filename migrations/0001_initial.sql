-- The coordinator's schema. One job travels one way through it:
-- jobs → job_deltas + batches → realizations → results.
-- Times: jobs carry RFC 3339 text (shown to clients); batches and workers carry
-- unix milliseconds (compared in leases).

CREATE TABLE jobs (
    id          INTEGER PRIMARY KEY,
    uid         TEXT NOT NULL UNIQUE,           -- the public id of the API
    name        TEXT NOT NULL,
    spec        TEXT NOT NULL,                  -- the JobSpec as JSON, every default written out
    state       TEXT NOT NULL CHECK (state IN ('queued', 'running', 'analyzing', 'done', 'failed', 'cancelled')),
    error       TEXT,
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    updated_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);
CREATE INDEX jobs_by_state ON jobs (state);

-- The candidates δ of a job and where their Monte Carlo stands.
CREATE TABLE job_deltas (
    job_id          INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    delta_index     INTEGER NOT NULL,
    delta           REAL NOT NULL,
    planned         INTEGER NOT NULL DEFAULT 0, -- realizations 0 … planned−1 have batches
    stored          INTEGER NOT NULL DEFAULT 0, -- realizations stored, any index
    prefix          INTEGER NOT NULL DEFAULT 0, -- realizations 0 … prefix−1 are all stored
    conv            REAL,                       -- conv(prefix) (docs/method.md §2)
    n_s             INTEGER,                    -- set once the prefix rule has converged
    n_red           INTEGER,                    -- from the result, once done
    log_likelihood  REAL,                       -- from the result, once done
    PRIMARY KEY (job_id, delta_index)
) WITHOUT ROWID;

-- Units of work. kind 'sample' covers realizations first_index … first_index+count−1 of
-- candidate delta_index; 'deterministic' and 'experiment' are one task each, delta_index −1.
-- attempt is the fencing token: every claim increments it, and a write carrying an older
-- attempt changes nothing.
CREATE TABLE batches (
    id                INTEGER PRIMARY KEY,
    job_id            INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    kind              TEXT NOT NULL CHECK (kind IN ('deterministic', 'experiment', 'sample')),
    delta_index       INTEGER NOT NULL,
    first_index       INTEGER NOT NULL,
    count             INTEGER NOT NULL CHECK (count >= 1),
    state             TEXT NOT NULL CHECK (state IN ('pending', 'leased', 'done', 'cancelled')),
    attempt           INTEGER NOT NULL DEFAULT 0,
    failures          INTEGER NOT NULL DEFAULT 0,
    last_error        TEXT,
    lease_owner       TEXT,
    lease_expires_at  INTEGER,                  -- unix ms
    created_at        INTEGER NOT NULL,
    updated_at        INTEGER NOT NULL,
    CHECK ((kind = 'sample') = (delta_index >= 0))
);
-- The claim order: oldest job first, then lowest realization index (prefixes of all
-- candidates fill together), the fixed tasks (delta_index −1) before the samples.
CREATE INDEX batches_queue ON batches (state, job_id, first_index, delta_index, id);
CREATE INDEX batches_leases ON batches (state, lease_expires_at);
CREATE INDEX batches_by_job ON batches (job_id, state);

-- One row per simulated task, stored once: (job, kind, δ, i) is unique, so a re-run
-- batch cannot add a second copy. Small columns first, the blobs last.
CREATE TABLE realizations (
    id                 INTEGER PRIMARY KEY,
    job_id             INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    kind               TEXT NOT NULL CHECK (kind IN ('deterministic', 'experiment', 'sample')),
    delta_index        INTEGER NOT NULL,        -- −1 for the fixed tasks
    idx                INTEGER NOT NULL,        -- realization index i (0 for the fixed tasks)
    conv               REAL NOT NULL,           -- conv_i = ∫‖U‖² dt
    g                  TEXT NOT NULL,           -- G_b of the realization (JSON of GMatrix)
    stats              TEXT NOT NULL,           -- solver counts (JSON of SolverStats)
    batch_id           INTEGER NOT NULL,
    attempt            INTEGER NOT NULL,
    worker_id          TEXT NOT NULL,
    stored_at          INTEGER NOT NULL,        -- unix ms
    spectrum           BLOB NOT NULL,           -- little-endian f64, n_freq values
    omega_decimated    BLOB NOT NULL,           -- little-endian f64
    record             TEXT,                    -- the deterministic run's full Record (JSON), for the figures
    UNIQUE (job_id, kind, delta_index, idx)
);
-- Covers the convergence rule's read of conv_i over a prefix (no row lookups).
CREATE INDEX realizations_conv ON realizations (job_id, kind, delta_index, idx, conv);

CREATE TABLE results (
    job_id      INTEGER PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
    summary     TEXT NOT NULL,                  -- {"delta_opt", "curve", "on_grid_edge"}
    result      TEXT NOT NULL,                  -- the IdentificationResult (docs/method.md §5)
    created_at  TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
);

CREATE TABLE workers (
    id          TEXT PRIMARY KEY,
    host        TEXT NOT NULL,
    build       TEXT NOT NULL,
    threads     INTEGER NOT NULL,
    first_seen  INTEGER NOT NULL,               -- unix ms
    last_seen   INTEGER NOT NULL                -- unix ms
);
