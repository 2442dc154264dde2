-- Issue 15: each ended session's decimated series (every channel's min and max per 250
-- samples, server/src/store/envelope.rs), made when it ends. The report's plots read it, and it
-- is what a session keeps when retention removes its raw samples (raw_removed_at, RFC 3339 UTC).
CREATE TABLE session_envelopes (
    session_id     INTEGER PRIMARY KEY REFERENCES sessions (id),
    samples        INTEGER NOT NULL,
    per            INTEGER NOT NULL,
    n_columns      INTEGER NOT NULL,
    data           BLOB NOT NULL,
    raw_removed_at TEXT
);
