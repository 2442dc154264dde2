-- Issue 13: clinical notes per session (JSON text: pain before and after, NRS 0-10; fatigue
-- 0-10; free text; why it ended early), written by therapists, every change audited.
ALTER TABLE sessions ADD COLUMN notes TEXT;
