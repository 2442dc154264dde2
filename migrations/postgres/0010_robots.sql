-- Issue 15: many robots on one database. Each `carpal serve` node drives one robot and keeps
-- its row here: which node process holds it (a random id per process), where that node's API
-- answers, the robot's state and running record, and a heartbeat (RFC 3339 UTC text, every
-- second). A session or assessment is for one robot (`sessions.robot`); records made before
-- this have none and belong to whichever robot the database's one node drives.
CREATE TABLE robots (
    name         TEXT PRIMARY KEY,
    node         TEXT NOT NULL,
    url          TEXT NOT NULL,
    state        TEXT NOT NULL,
    session_id   BIGINT,
    started_at   TEXT NOT NULL,
    heartbeat_at TEXT NOT NULL
);
ALTER TABLE sessions ADD COLUMN robot TEXT;
CREATE INDEX sessions_by_robot ON sessions (robot, status);
