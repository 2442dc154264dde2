-- Issue 13: assessments (passive-rom, active-rom, resistance) are run by the control thread
-- like sessions, and their records share the sessions table, so that they share the recorder,
-- the chunked samples, the e-stop and the repair of interrupted records. `kind` tells them
-- apart ('exercise' for the sessions of before); the API lists exercise sessions under
-- /sessions and assessments under /assessments, and a patient's history holds both.
ALTER TABLE sessions ADD COLUMN kind TEXT NOT NULL DEFAULT 'exercise'
    CHECK (kind IN ('exercise', 'passive-rom', 'active-rom', 'resistance'));
-- The assessment's configuration (JSON), its result (JSON, once ended), and when and by whom
-- its suggested range was accepted as the patient's safe range.
ALTER TABLE sessions ADD COLUMN assessment TEXT;
ALTER TABLE sessions ADD COLUMN result TEXT;
ALTER TABLE sessions ADD COLUMN accepted_at TEXT;
ALTER TABLE sessions ADD COLUMN accepted_by INTEGER REFERENCES users (id);
