-- Purge and retention (docs/api.md, "DELETE /v1/jobs/{id}"; docs/deploy.md, "The database"):
-- a finished job can drop its realizations and batches and keep its result. The flag
-- says so to the clients ("realizations": "purged").
ALTER TABLE jobs ADD COLUMN realizations_purged INTEGER NOT NULL DEFAULT 0;
