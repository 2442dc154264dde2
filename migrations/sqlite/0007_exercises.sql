-- Issue 14: exercises in clinical terms. A session scheduled from exercises keeps them, as
-- planned for the patient's range (JSON text: settings, summary, targets, start and length),
-- beside the trajectory generated from them; NULL for a session given a trajectory. A patient's
-- program is the ordered list of exercises the therapist schedules them by (JSON text), NULL
-- until one is set.
ALTER TABLE sessions ADD COLUMN exercises TEXT;
ALTER TABLE patients ADD COLUMN program TEXT;
