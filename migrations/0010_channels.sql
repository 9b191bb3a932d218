-- The window moments of the drilling channels beside ω_bit (rate of penetration, torque
-- on bit, weight on bit: mean and sd of each, 6 little-endian f64 = 48 bytes a row),
-- read by the learned-summary likelihood when the experiments carry channels. Empty for
-- a failed realization and for the rows stored before this column.
ALTER TABLE realizations ADD COLUMN channels BLOB NOT NULL DEFAULT x'';
