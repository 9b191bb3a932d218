-- A δ whose batch failed on its last allowed attempt:
-- the error, naming the batch, the attempts and the workers. NULL while the δ is fine.
ALTER TABLE job_deltas ADD COLUMN error TEXT;
