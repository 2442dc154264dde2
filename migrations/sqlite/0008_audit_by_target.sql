-- Issue 14: a report names who started a session and who signed its notes, from the audit log
-- (its latest `start` and `notes` entries for `session:ID`): an index keeps that one lookup per
-- report from scanning the whole log.
CREATE INDEX audit_by_target ON audit (target, action, id);
