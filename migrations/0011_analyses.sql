-- Analyses of a job beyond its own (docs/api.md, "Reanalysis"): the same stored
-- realizations under another `analysis` block, with no simulation. Number 0 is the job's
-- own analysis (its `results` row); these are 1, 2, … in the order they were asked,
-- each with the whole spec it ran (the job's, its `analysis` block replaced), its
-- summary and its result. They go with the job (ON DELETE CASCADE) and stay when a
-- purge keeps the results.
CREATE TABLE analyses (
    id            INTEGER PRIMARY KEY,
    job_id        INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    number        INTEGER NOT NULL CHECK (number >= 1),
    spec          TEXT NOT NULL,                -- the JobSpec of this analysis (JSON, every default written out)
    state         TEXT NOT NULL CHECK (state IN ('analyzing', 'done', 'failed')),
    error         TEXT,
    requested_by  TEXT NOT NULL,
    summary       TEXT,                         -- as results.summary, once done
    result        TEXT,                         -- as results.result, once done
    created_at    TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    updated_at    TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    UNIQUE (job_id, number)
);
CREATE INDEX analyses_by_state ON analyses (state);
-- A done job may grow (docs/api.md, "Jobs that grow"): its spec changes, and each change
-- is a revision. Workers know a job by its id and revision (`ID~rN` once N > 0), so
-- that none computes with a spec it held before the growth.
ALTER TABLE jobs ADD COLUMN revision INTEGER NOT NULL DEFAULT 0;
