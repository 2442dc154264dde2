-- Removing a user keeps their row: the audit log and the sessions they scheduled refer to it
-- (foreign keys), and the history must stay whole. A removed user has `removed_at` set; they
-- cannot sign in, hold no tokens and are not listed. Their name stays taken, so `user:NAME` in
-- the audit log always means one person.
ALTER TABLE users ADD COLUMN removed_at TEXT;
