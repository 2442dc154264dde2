//! Users and their session tokens (stored as SHA-256 hashes only). A removed user keeps their
//! row (`removed_at` set) for the history that refers to them, but is invisible here: not
//! listed, not found by name or id, and holding no token.

use super::{Error, Store, now};
use crate::model::Role;

/// A user, without secrets.
#[derive(Clone, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct User {
    /// User id.
    pub id: i64,
    /// Login name.
    pub username: String,
    /// Role.
    pub role: Role,
}

#[derive(sqlx::FromRow)]
struct UserRow {
    id: i64,
    username: String,
    role: String,
    password_hash: String,
}

impl UserRow {
    fn user(&self) -> User {
        User {
            id: self.id,
            username: self.username.clone(),
            // The CHECK constraint admits only known roles.
            role: Role::parse(&self.role).unwrap_or(Role::Researcher),
        }
    }
}

/// The columns of [`UserRow`].
const COLUMNS: &str = "id, username, role, password_hash";

/// Whether the row `users` may stop being an admin: it is not one, or another active admin is
/// left. Checked inside the statement that changes the row, so two admins demoting each other
/// at once cannot both succeed.
const ANOTHER_ADMIN_STAYS: &str = "(users.role <> 'admin' OR EXISTS (SELECT 1 FROM users o \
     WHERE o.role = 'admin' AND o.removed_at IS NULL AND o.id <> users.id))";

/// Why a user could not be changed or removed.
#[derive(Debug)]
pub enum ChangeError {
    /// No such user (or removed already).
    NotFound,
    /// They are the last admin; the clinic would have none.
    LastAdmin,
    /// Storage failed.
    Store(Error),
}

impl From<Error> for ChangeError {
    fn from(e: Error) -> Self {
        ChangeError::Store(e)
    }
}

impl Store {
    /// How many users exist, removed ones included.
    pub async fn user_count(&self) -> Result<i64, Error> {
        sqlx::query_scalar("SELECT COUNT(*) FROM users")
            .fetch_one(self.pool())
            .await
    }

    /// Create a user with an already hashed password.
    pub async fn create_user(
        &self,
        username: &str,
        password_hash: &str,
        role: Role,
    ) -> Result<User, Error> {
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO users (username, password_hash, role, created_at) VALUES ($1, $2, $3, $4) \
             RETURNING id",
        )
        .bind(username)
        .bind(password_hash)
        .bind(role.as_str())
        .bind(now())
        .fetch_one(self.pool())
        .await?;
        Ok(User {
            id,
            username: username.to_owned(),
            role,
        })
    }

    /// A user and their password hash, by name.
    pub async fn user_by_name(&self, username: &str) -> Result<Option<(User, String)>, Error> {
        let row: Option<UserRow> = sqlx::query_as(
            "SELECT id, username, role, password_hash FROM users \
             WHERE username = $1 AND removed_at IS NULL",
        )
        .bind(username)
        .fetch_optional(self.pool())
        .await?;
        Ok(row.map(|r| (r.user(), r.password_hash)))
    }

    /// Every user but the removed ones.
    pub async fn users(&self) -> Result<Vec<User>, Error> {
        let rows: Vec<UserRow> = sqlx::query_as(&format!(
            "SELECT {COLUMNS} FROM users WHERE removed_at IS NULL ORDER BY id"
        ))
        .fetch_all(self.pool())
        .await?;
        Ok(rows.iter().map(UserRow::user).collect())
    }

    /// The user `id`, unless removed.
    pub async fn user(&self, id: i64) -> Result<Option<User>, Error> {
        let row: Option<UserRow> = sqlx::query_as(&format!(
            "SELECT {COLUMNS} FROM users WHERE id = $1 AND removed_at IS NULL"
        ))
        .bind(id)
        .fetch_optional(self.pool())
        .await?;
        Ok(row.as_ref().map(UserRow::user))
    }

    /// Whether `username` belongs to a removed user (it stays taken).
    pub async fn username_removed(&self, username: &str) -> Result<bool, Error> {
        let n: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM users WHERE username = $1 AND removed_at IS NOT NULL",
        )
        .bind(username)
        .fetch_one(self.pool())
        .await?;
        Ok(n > 0)
    }

    /// Give user `id` a new role and/or password hash (`None` keeps it) and revoke every token
    /// they hold, in one transaction. Refused, changing nothing, if it would leave no admin.
    pub async fn change_user(
        &self,
        id: i64,
        role: Option<Role>,
        password_hash: Option<&str>,
    ) -> Result<User, ChangeError> {
        // The write lock from the start: on PostgreSQL two admins removing each other would
        // otherwise each see the other still an admin (write skew) and both succeed.
        let mut tx = self.write().await?;
        let row: Option<UserRow> = sqlx::query_as(&format!(
            "UPDATE users SET role = COALESCE($1, role), \
             password_hash = COALESCE($2, password_hash) \
             WHERE id = $3 AND removed_at IS NULL \
             AND (COALESCE($1, role) = 'admin' OR {ANOTHER_ADMIN_STAYS}) RETURNING {COLUMNS}"
        ))
        .bind(role.map(Role::as_str))
        .bind(password_hash)
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
        finish_change(tx, id, row).await
    }

    /// Remove user `id`: the row stays for the history, marked removed; their tokens go.
    /// Refused, changing nothing, if they are the last admin.
    pub async fn remove_user(&self, id: i64) -> Result<User, ChangeError> {
        // The write lock from the start: on PostgreSQL two admins removing each other would
        // otherwise each see the other still an admin (write skew) and both succeed.
        let mut tx = self.write().await?;
        let row: Option<UserRow> = sqlx::query_as(&format!(
            "UPDATE users SET removed_at = $1 WHERE id = $2 AND removed_at IS NULL \
             AND {ANOTHER_ADMIN_STAYS} RETURNING {COLUMNS}"
        ))
        .bind(now())
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?;
        finish_change(tx, id, row).await
    }

    /// Keep a token (its hash) for `user_id`, issued `now`, until `expires_at`; in the same
    /// transaction drop every token expired at `now` and the user's oldest beyond the `keep`
    /// newest. Returns the hashes of the tokens dropped.
    pub async fn insert_token(
        &self,
        token_hash: &str,
        user_id: i64,
        now: &str,
        expires_at: &str,
        keep: usize,
    ) -> Result<Vec<String>, Error> {
        // Serialised with other logins, so the cap holds on PostgreSQL too.
        let mut tx = self.write().await?;
        let mut gone: Vec<String> =
            sqlx::query_scalar("DELETE FROM tokens WHERE expires_at <= $1 RETURNING token_hash")
                .bind(now)
                .fetch_all(&mut *tx)
                .await?;
        sqlx::query(
            "INSERT INTO tokens (token_hash, user_id, created_at, expires_at) VALUES ($1, $2, $3, $4)",
        )
        .bind(token_hash)
        .bind(user_id)
        .bind(now)
        .bind(expires_at)
        .execute(&mut *tx)
        .await?;
        // Newest first by issue time, then by insertion (rowid) for tokens of the same ms.
        let revoked: Vec<String> = sqlx::query_scalar(
            "DELETE FROM tokens WHERE user_id = $1 AND token_hash NOT IN \
             (SELECT token_hash FROM tokens WHERE user_id = $1 \
              ORDER BY created_at DESC, rowid DESC LIMIT $2) RETURNING token_hash",
        )
        .bind(user_id)
        .bind(i64::try_from(keep).unwrap_or(i64::MAX))
        .fetch_all(&mut *tx)
        .await?;
        tx.commit().await?;
        gone.extend(revoked);
        Ok(gone)
    }

    /// How many token rows user `id` has (expired ones included until purged).
    pub async fn token_rows(&self, user_id: i64) -> Result<i64, Error> {
        sqlx::query_scalar("SELECT COUNT(*) FROM tokens WHERE user_id = $1")
            .bind(user_id)
            .fetch_one(self.pool())
            .await
    }

    /// Drop every token expired at `now`; returns their hashes.
    pub async fn purge_expired_tokens(&self, now: &str) -> Result<Vec<String>, Error> {
        sqlx::query_scalar("DELETE FROM tokens WHERE expires_at <= $1 RETURNING token_hash")
            .bind(now)
            .fetch_all(self.pool())
            .await
    }

    /// The user holding a token with this hash unexpired at `now`, and when it expires.
    pub async fn user_by_token(
        &self,
        token_hash: &str,
        now: &str,
    ) -> Result<Option<(User, String)>, Error> {
        #[derive(sqlx::FromRow)]
        struct TokenRow {
            #[sqlx(flatten)]
            user: UserRow,
            expires_at: String,
        }
        let row: Option<TokenRow> = sqlx::query_as(
            "SELECT u.id, u.username, u.role, u.password_hash, t.expires_at FROM tokens t \
             JOIN users u ON u.id = t.user_id \
             WHERE t.token_hash = $1 AND t.expires_at > $2 AND u.removed_at IS NULL",
        )
        .bind(token_hash)
        .bind(now)
        .fetch_optional(self.pool())
        .await?;
        Ok(row.map(|r| (r.user.user(), r.expires_at)))
    }

    /// Revoke a token; also drops every one expired at `now`.
    pub async fn delete_token(&self, token_hash: &str, now: &str) -> Result<(), Error> {
        sqlx::query("DELETE FROM tokens WHERE token_hash = $1 OR expires_at <= $2")
            .bind(token_hash)
            .bind(now)
            .execute(self.pool())
            .await?;
        Ok(())
    }
}

/// End a guarded change of user `id` whose statement returned `row`: none means it was refused
/// (rolled back, with the reason); else their tokens are revoked and the change committed.
async fn finish_change(
    mut tx: sqlx::Transaction<'_, sqlx::Any>,
    id: i64,
    row: Option<UserRow>,
) -> Result<User, ChangeError> {
    let Some(row) = row else {
        return Err(why_unchanged(&mut tx, id).await);
    };
    sqlx::query("DELETE FROM tokens WHERE user_id = $1")
        .bind(id)
        .execute(&mut *tx)
        .await?;
    tx.commit().await?;
    Ok(row.user())
}

/// Why a guarded update of user `id` touched no row: they are gone, or the last admin.
async fn why_unchanged(tx: &mut sqlx::AnyConnection, id: i64) -> ChangeError {
    let active: Result<i64, Error> =
        sqlx::query_scalar("SELECT COUNT(*) FROM users WHERE id = $1 AND removed_at IS NULL")
            .bind(id)
            .fetch_one(tx)
            .await;
    match active {
        Ok(n) if n > 0 => ChangeError::LastAdmin,
        Ok(_) => ChangeError::NotFound,
        Err(e) => ChangeError::Store(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The guard inside the statements: through the API an admin can only reach the last admin
    /// by a race (they may not demote or remove themselves), so it is tested here directly.
    #[tokio::test]
    async fn the_last_admin_can_be_neither_demoted_nor_removed() {
        let (s, _dir) = Store::temporary().await;
        let a = s.create_user("a", "hash-a", Role::Admin).await.unwrap();
        let t = s.create_user("t", "hash-t", Role::Therapist).await.unwrap();
        s.insert_token("tok-a", a.id, &now(), "2999-01-01T00:00:00.000Z", 10)
            .await
            .unwrap();
        assert!(matches!(
            s.change_user(a.id, Some(Role::Scheduler), None).await,
            Err(ChangeError::LastAdmin)
        ));
        assert!(matches!(
            s.remove_user(a.id).await,
            Err(ChangeError::LastAdmin)
        ));
        // Refused: nothing changed, the token still works.
        assert_eq!(s.user(a.id).await.unwrap(), Some(a.clone()));
        assert_eq!(s.user_by_name("a").await.unwrap().unwrap().1, "hash-a");
        assert!(s.user_by_token("tok-a", &now()).await.unwrap().is_some());
        // A new password for the last admin is fine (and revokes their token).
        let a2 = s.change_user(a.id, None, Some("hash-a2")).await.unwrap();
        assert_eq!(a2.role, Role::Admin);
        assert_eq!(s.user_by_name("a").await.unwrap().unwrap().1, "hash-a2");
        assert!(s.user_by_token("tok-a", &now()).await.unwrap().is_none());
        // With a second admin, either one may go.
        s.change_user(t.id, Some(Role::Admin), None).await.unwrap();
        let removed = s.remove_user(a.id).await.unwrap();
        assert_eq!(removed.username, "a");
        assert!(matches!(
            s.change_user(t.id, Some(Role::Therapist), None).await,
            Err(ChangeError::LastAdmin)
        ));
        assert_eq!(s.users().await.unwrap().len(), 1);
    }

    #[tokio::test]
    async fn a_removed_user_is_gone_but_their_row_stays() {
        let (s, _dir) = Store::temporary().await;
        let _admin = s.create_user("admin", "h", Role::Admin).await.unwrap();
        let r = s
            .create_user("r", "hash-r", Role::Researcher)
            .await
            .unwrap();
        s.insert_token("tok-r", r.id, &now(), "2999-01-01T00:00:00.000Z", 10)
            .await
            .unwrap();
        s.audit(Some(r.id), "login", None, None).await.unwrap();
        s.remove_user(r.id).await.unwrap();
        assert!(s.user(r.id).await.unwrap().is_none());
        assert!(s.user_by_name("r").await.unwrap().is_none());
        assert!(s.user_by_token("tok-r", &now()).await.unwrap().is_none());
        assert!(s.username_removed("r").await.unwrap());
        assert!(!s.username_removed("admin").await.unwrap());
        assert_eq!(s.user_count().await.unwrap(), 2);
        let log = s.audit_log(10).await.unwrap();
        assert_eq!(log[0].user_id, Some(r.id));
        // Gone means gone: a second removal, or a change, finds no one.
        assert!(matches!(
            s.remove_user(r.id).await,
            Err(ChangeError::NotFound)
        ));
        assert!(matches!(
            s.change_user(r.id, None, Some("x")).await,
            Err(ChangeError::NotFound)
        ));
        assert!(matches!(
            s.change_user(999, Some(Role::Admin), None).await,
            Err(ChangeError::NotFound)
        ));
    }
}
