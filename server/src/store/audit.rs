//! The audit log: who logged in, started, stopped, e-stopped, reset, exported, or created,
//! changed or removed which user.

use super::{Error, Store, now};

/// One audit entry.
#[derive(Clone, Debug, serde::Serialize, sqlx::FromRow, utoipa::ToSchema)]
pub struct AuditEntry {
    /// Entry id.
    pub id: i64,
    /// When (RFC 3339).
    pub at: String,
    /// Who (none for the server itself).
    pub user_id: Option<i64>,
    /// What: `login`, `login-failed`, `logout`, `start`, `stop`, `estop`, `reset`, `export`,
    /// `create-user`, `change-role`, `reset-password`, `remove-user`, `shutdown-stop`.
    pub action: String,
    /// On what (`session:7`, `user:alice`).
    pub target: Option<String>,
    /// More, when there is any.
    pub detail: Option<String>,
}

impl Store {
    /// Append to the audit log.
    pub async fn audit(
        &self,
        user_id: Option<i64>,
        action: &str,
        target: Option<&str>,
        detail: Option<&str>,
    ) -> Result<(), Error> {
        self.audit_at(&now(), user_id, action, target, detail).await
    }

    /// The latest entry of `action` on `target`: when, and by whom (their user name; `None`
    /// for a user since removed, or none recorded).
    pub async fn last_audit(
        &self,
        target: &str,
        action: &str,
    ) -> Result<Option<(String, Option<String>)>, Error> {
        sqlx::query_as(
            "SELECT a.at, u.username FROM audit a LEFT JOIN users u ON u.id = a.user_id \
             WHERE a.target = $1 AND a.action = $2 ORDER BY a.id DESC LIMIT 1",
        )
        .bind(target)
        .bind(action)
        .fetch_optional(self.pool())
        .await
    }

    /// Append to the audit log an entry of what happened `at` (RFC 3339, as stored), which may
    /// be a while ago (a queued entry, [`super::audit_queue`]).
    pub async fn audit_at(
        &self,
        at: &str,
        user_id: Option<i64>,
        action: &str,
        target: Option<&str>,
        detail: Option<&str>,
    ) -> Result<(), Error> {
        sqlx::query(
            "INSERT INTO audit (at, user_id, action, target, detail) VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(at)
        .bind(user_id)
        .bind(action)
        .bind(target)
        .bind(detail)
        .execute(self.pool())
        .await?;
        Ok(())
    }

    /// The newest `limit` entries, newest first.
    pub async fn audit_log(&self, limit: i64) -> Result<Vec<AuditEntry>, Error> {
        sqlx::query_as(
            "SELECT id, at, user_id, action, target, detail FROM audit ORDER BY id DESC LIMIT $1",
        )
        .bind(limit)
        .fetch_all(self.pool())
        .await
    }
}
