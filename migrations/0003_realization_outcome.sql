-- How each realization ended: re-run at a finer step, sticking bit, or not
-- finished at any step. A failed sample is stored like any other (empty spectrum and
-- decimated ω_bit, conv 0) and skipped by the prefix rule, which reads these columns.
-- A job may have several experiments: an 'experiment' batch's first_index and its row's
-- idx are the experiment's index (0 … m−1), delta_index −1 as before.
ALTER TABLE realizations ADD COLUMN refined_dt REAL;                       -- the step of a re-run at Δt/2, Δt/4, …; NULL at the model's Δt
ALTER TABLE realizations ADD COLUMN stick INTEGER NOT NULL DEFAULT 0;      -- 1: ω_bit ≤ 0 somewhere in the window
ALTER TABLE realizations ADD COLUMN failure TEXT;                          -- why the solver failed at every step; NULL when finished
-- The prefix rule now reads (conv, failure IS NOT NULL, stick) over a prefix: keep that
-- read inside an index (failure is NULL on nearly every row, so it costs next to nothing).
DROP INDEX realizations_conv;
CREATE INDEX realizations_prefix ON realizations (job_id, kind, delta_index, idx, conv, stick, failure);
