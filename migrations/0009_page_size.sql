-- no-transaction
-- 8 KiB pages. A sample realization's row is about 2.3 KB once its decimated ω_bit is
-- dropped after the analysis (its 250-frequency spectrum is 2 000 B of it): a 4 KiB page
-- holds one such row, an 8 KiB page three, so the rows of a finished job take a third
-- less room; a row still holding its series (about 10.3 KB) keeps one overflow page. A
-- new database is made with these pages (the connection settings of the store); an
-- existing one takes them through one VACUUM, which cannot change the page size in WAL
-- mode, so the journal leaves WAL for it and comes back. Outside a transaction, as
-- VACUUM must be; on a large database it takes about as long as copying the file.
PRAGMA journal_mode = DELETE;
PRAGMA page_size = 8192;
VACUUM;
PRAGMA journal_mode = WAL;
