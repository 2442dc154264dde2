-- Carpal's schema. Portable SQL (SQLite now, PostgreSQL later): times are RFC 3339 UTC text,
-- structured values (safe ranges, bounds, metrics) are JSON text, samples are binary chunks.

CREATE TABLE users (
    id            INTEGER PRIMARY KEY,
    username      TEXT NOT NULL UNIQUE,
    password_hash TEXT NOT NULL,
    role          TEXT NOT NULL CHECK (role IN ('admin', 'therapist', 'scheduler', 'researcher')),
    created_at    TEXT NOT NULL
);

-- Opaque bearer/cookie tokens, stored only as their SHA-256 (hex).
CREATE TABLE tokens (
    token_hash TEXT PRIMARY KEY,
    user_id    INTEGER NOT NULL REFERENCES users (id),
    created_at TEXT NOT NULL,
    expires_at TEXT NOT NULL
);

CREATE TABLE patients (
    id         INTEGER PRIMARY KEY,
    code       TEXT NOT NULL UNIQUE,
    notes      TEXT NOT NULL,
    limits     TEXT NOT NULL,
    created_at TEXT NOT NULL,
    updated_at TEXT NOT NULL
);

CREATE TABLE sessions (
    id              INTEGER PRIMARY KEY,
    patient_id      INTEGER NOT NULL REFERENCES patients (id),
    trajectory      TEXT NOT NULL,
    controller      TEXT NOT NULL,
    params          TEXT NOT NULL,
    duration_s      REAL NOT NULL,
    bounds          TEXT NOT NULL,
    scheduled_for   TEXT NOT NULL,
    status          TEXT NOT NULL CHECK (status IN ('scheduled', 'running', 'completed', 'stopped',
                                                    'faulted', 'interrupted', 'cancelled')),
    reason          TEXT,
    created_by      INTEGER REFERENCES users (id),
    created_at      TEXT NOT NULL,
    started_at      TEXT,
    ended_at        TEXT,
    metrics         TEXT,
    timing          TEXT,
    samples         INTEGER NOT NULL DEFAULT 0,
    dropped_samples INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX sessions_by_patient ON sessions (patient_id, scheduled_for);
CREATE INDEX sessions_by_status ON sessions (status);

-- Full-rate samples, one row per chunk of up to 1000 consecutive periods (see store/samples.rs
-- for the encoding).
CREATE TABLE sample_chunks (
    session_id INTEGER NOT NULL REFERENCES sessions (id),
    seq        INTEGER NOT NULL,
    k0         INTEGER NOT NULL,
    n          INTEGER NOT NULL,
    data       BLOB NOT NULL,
    PRIMARY KEY (session_id, seq)
);

-- Who did what: logins, starts, stops, e-stops, resets, exports, user creation.
CREATE TABLE audit (
    id      INTEGER PRIMARY KEY,
    at      TEXT NOT NULL,
    user_id INTEGER REFERENCES users (id),
    action  TEXT NOT NULL,
    target  TEXT,
    detail  TEXT
);
