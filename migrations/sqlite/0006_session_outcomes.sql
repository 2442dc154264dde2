-- Issue 13: clinical outcomes per completed exercise session (JSON text, per joint: ROM
-- reached, repetitions, active time, SPARC, resistance from the estimator), beside the tracking
-- metrics. NULL for sessions that did not complete, and for those recorded before this.
ALTER TABLE sessions ADD COLUMN outcomes TEXT;
