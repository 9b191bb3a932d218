-- Realizations shared between jobs (docs/api.md, "Reuse across jobs"). A stream is the
-- sequence of realizations of one kind that a job simulates — its deterministic run,
-- its synthetic experiments, the samples of one δ — named by a key that digests
-- everything they are a function of (shared/src/job/streams.rs). Realization i of a
-- stream is stored once, whichever job's batch computed it, and every job whose stream
-- has that key reads it: a job submitted again, by anyone, simulates only what is not
-- stored yet. `job_streams` says which stream each (job, kind, δ) reads: a stream's
-- references, so that purging a job removes only the rows no other job reads (each row
-- stays credited to a job that reads it: `realizations.job_id`, `delta_index`).
CREATE TABLE streams (
    id   INTEGER PRIMARY KEY,
    key  TEXT NOT NULL UNIQUE
);
CREATE TABLE job_streams (
    job_id       INTEGER NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
    kind         TEXT NOT NULL CHECK (kind IN ('deterministic', 'experiment', 'sample')),
    delta_index  INTEGER NOT NULL,              -- −1 for the fixed tasks
    stream_id    INTEGER NOT NULL REFERENCES streams (id),
    PRIMARY KEY (job_id, kind, delta_index)
) WITHOUT ROWID;
CREATE INDEX job_streams_by_stream ON job_streams (stream_id, job_id);
-- How many of a job's realizations were stored before it was submitted (by other jobs).
ALTER TABLE jobs ADD COLUMN reused INTEGER NOT NULL DEFAULT 0;

-- Every job stored before this has streams of its own, with keys no new job has.
CREATE TEMP TABLE slots AS
    SELECT job_id, kind, delta_index FROM batches
    UNION SELECT job_id, 'sample', delta_index FROM job_deltas
    UNION SELECT job_id, kind, delta_index FROM realizations;
INSERT INTO streams (key)
    SELECT 'job ' || job_id || ' ' || kind || ' ' || delta_index FROM slots ORDER BY job_id, kind, delta_index;
INSERT INTO job_streams (job_id, kind, delta_index, stream_id)
    SELECT s.job_id, s.kind, s.delta_index, t.id FROM slots s
    JOIN streams t ON t.key = 'job ' || s.job_id || ' ' || s.kind || ' ' || s.delta_index;
DROP TABLE slots;

ALTER TABLE realizations ADD COLUMN stream_id INTEGER REFERENCES streams (id);
UPDATE realizations SET stream_id = (SELECT js.stream_id FROM job_streams js
    WHERE js.job_id = realizations.job_id AND js.kind = realizations.kind
      AND js.delta_index = realizations.delta_index);
CREATE UNIQUE INDEX realizations_by_stream ON realizations (stream_id, idx);
-- The numerics fingerprint of the worker whose upload stored the row: a result names
-- those of the rows it reads, whichever job's batch computed them.
ALTER TABLE realizations ADD COLUMN numerics TEXT;
UPDATE realizations SET numerics = (SELECT b.numerics FROM batches b WHERE b.id = realizations.batch_id);
-- The prefix rule reads (conv, failure IS NOT NULL, stick) over a stream's prefix.
DROP INDEX realizations_prefix;
CREATE INDEX realizations_prefix ON realizations (stream_id, idx, conv, stick, failure);
