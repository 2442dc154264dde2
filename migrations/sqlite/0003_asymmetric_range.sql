-- Issue 13: a patient's safe range becomes asymmetric, `[min, max]` per joint, and is optional
-- (a new patient has none until a therapist enters one or accepts an assessment's suggestion).
--
-- `limits` stays a NOT NULL JSON text column (SQLite cannot drop NOT NULL without rebuilding
-- the table): no range is the JSON text `null`. The old form
--   {"theta_max_deg": {"FE": t, ...}, "theta_v_max_deg_s": {...}}
-- becomes
--   {"range_deg": {"FE": [-t, t], ...}, "theta_v_max_deg_s": {...}}.

ALTER TABLE patients ADD COLUMN side TEXT CHECK (side IN ('left', 'right'));

-- Every change to a range, with the old and the new value (JSON text, `null` for none), who
-- made it and why: `entered` (create or edit), `assessment:N` (a suggestion accepted), or
-- `migration` (the range this migration converted, as it stood).
CREATE TABLE range_history (
    id         INTEGER PRIMARY KEY,
    patient_id INTEGER NOT NULL REFERENCES patients (id),
    at         TEXT NOT NULL,
    user_id    INTEGER REFERENCES users (id),
    source     TEXT NOT NULL,
    old        TEXT NOT NULL,
    new        TEXT NOT NULL
);
CREATE INDEX range_history_by_patient ON range_history (patient_id, id);

UPDATE patients SET limits = json_object(
    'range_deg', json_object(
        'FE', json_array(-json_extract(limits, '$.theta_max_deg.FE'),
                         json_extract(limits, '$.theta_max_deg.FE')),
        'AA', json_array(-json_extract(limits, '$.theta_max_deg.AA'),
                         json_extract(limits, '$.theta_max_deg.AA')),
        'PS', json_array(-json_extract(limits, '$.theta_max_deg.PS'),
                         json_extract(limits, '$.theta_max_deg.PS'))),
    'theta_v_max_deg_s', json(json_extract(limits, '$.theta_v_max_deg_s')))
WHERE json_type(limits, '$.theta_max_deg') = 'object';

INSERT INTO range_history (patient_id, at, user_id, source, old, new)
SELECT id, strftime('%Y-%m-%dT%H:%M:%fZ', 'now'), NULL, 'migration', 'null', limits
FROM patients WHERE limits <> 'null';
