-- no-transaction
-- Freed pages go back to the file system: with auto_vacuum = INCREMENTAL the free list
-- can be released page by page (`PRAGMA incremental_vacuum`, after a purge), without
-- the full VACUUM that rewrites the whole file. The mode takes effect on an existing
-- database only through one VACUUM, here, once (outside a transaction, as VACUUM must
-- be); on a large database it takes about as long as copying the file.
PRAGMA auto_vacuum = INCREMENTAL;
VACUUM;
