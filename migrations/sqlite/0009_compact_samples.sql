-- Issue 15: sample chunks in the compact encoding (store/compact.rs, format 2), about a tenth
-- of format 1's 22 little-endian f64 per sample. Chunks written before this stay format 1 until
-- the server converts them at start-up (Store::open, in batches, each in a transaction), so a
-- conversion cut off half-way goes on at the next start.
ALTER TABLE sample_chunks ADD COLUMN format INTEGER NOT NULL DEFAULT 1;
