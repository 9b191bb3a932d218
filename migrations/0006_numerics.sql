-- The same bits on every node (docs/method.md §1 "The same bits on every node", docs/api.md "Numerics"). A job is
-- pinned to the numerics fingerprint of the coordinator it was submitted to, and only
-- workers whose fingerprint the coordinator admits get its batches. A batch records
-- the fingerprint of the worker that holds (and then uploaded) it, so a result can name
-- every fingerprint that contributed. Jobs stored before this migration have '' and
-- are pinned at the next start to the fingerprint of that coordinator.
ALTER TABLE jobs ADD COLUMN numerics TEXT NOT NULL DEFAULT '';
ALTER TABLE batches ADD COLUMN numerics TEXT;
ALTER TABLE workers ADD COLUMN numerics TEXT NOT NULL DEFAULT '';
