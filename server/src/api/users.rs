//! User management (admin): list, create, change the role or password of, and remove users.

use super::AppState;
use super::auth::{CurrentUser, hash_password, verify_password};
use super::error::{ApiError, ApiJson, ApiResult};
use super::error::{Id, Problem};
use super::permissions::{Allowed, ChangeUsers, CreateUsers, ListUsers, RemoveUsers};
use crate::model::Role;
use crate::store::users::{ChangeError, User};
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Deserialize;
use utoipa::ToSchema;

fn check_password(password: &str) -> ApiResult<()> {
    if password.chars().count() < 8 {
        return Err(ApiError::Invalid(
            "password must have at least 8 characters".into(),
        ));
    }
    Ok(())
}

/// The argon2id hash of `password`, computed off the async threads through the hash gate
/// (as many at once as logins may run; 503 when it is full).
async fn hash(state: &AppState, password: String) -> ApiResult<String> {
    state
        .hasher
        .run(move || hash_password(&password))
        .await
        .map_err(|_| ApiError::Unavailable("too many passwords are being hashed; retry".into()))?
        .map_err(ApiError::Internal)
}

/// Refuse a change of `username`'s own password without their current one.
async fn check_current_password(
    state: &AppState,
    username: &str,
    current: Option<String>,
) -> ApiResult<()> {
    let Some(current) = current else {
        return Err(ApiError::InvalidField(
            "current_password".into(),
            "give your current password to change your own".into(),
        ));
    };
    let stored = state.store.user_by_name(username).await?.map(|(_, h)| h);
    let ok = state
        .hasher
        .run(move || stored.is_some_and(|h| verify_password(&current, &h)))
        .await
        .map_err(|_| ApiError::Unavailable("too many passwords are being hashed; retry".into()))?;
    if !ok {
        return Err(ApiError::Forbidden(
            "your current password is not that".into(),
        ));
    }
    Ok(())
}

/// Log what the admin `me` did to `user`.
async fn audit(
    state: &AppState,
    me: &CurrentUser,
    action: &str,
    user: &User,
    detail: Option<&str>,
) -> ApiResult<()> {
    let target = format!("user:{}", user.username);
    Ok(state
        .store
        .audit(Some(me.user.id), action, Some(&target), detail)
        .await?)
}

/// A user to create.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewUser {
    /// Login name: 1-64 letters, digits, `.`, `_` or `-`.
    #[schema(pattern = "^[A-Za-z0-9._-]{1,64}$")]
    pub username: String,
    /// At least 8 characters.
    #[schema(min_length = 8)]
    pub password: String,
    /// Role.
    pub role: Role,
}

/// Create a user (admin).
#[utoipa::path(post, path = "/users", tag = "auth", request_body = NewUser,
    responses((status = 201, body = User), (status = 403, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn create_user(
    State(state): State<AppState>,
    me: Allowed<CreateUsers>,
    ApiJson(body): ApiJson<NewUser>,
) -> ApiResult<(StatusCode, Json<User>)> {
    let name_ok = !body.username.is_empty()
        && body.username.len() <= 64
        && body
            .username
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || ".-_".contains(c));
    if !name_ok {
        return Err(ApiError::Invalid(
            "username must be 1-64 letters, digits, '.', '_' or '-'".into(),
        ));
    }
    check_password(&body.password)?;
    let hash = hash(&state, body.password).await?;
    let user = match state
        .store
        .create_user(&body.username, &hash, body.role)
        .await
    {
        Ok(u) => u,
        Err(e) if crate::store::is_unique_violation(&e) => {
            let removed = if state.store.username_removed(&body.username).await? {
                " by a removed user (names are not reused, so the audit log stays unambiguous)"
            } else {
                ""
            };
            return Err(ApiError::Conflict(format!(
                "the username {:?} is taken{removed}",
                body.username
            )));
        }
        Err(e) => return Err(e.into()),
    };
    audit(&state, &me, "create-user", &user, Some(user.role.as_str())).await?;
    Ok((StatusCode::CREATED, Json(user)))
}

/// Every user (admin).
#[utoipa::path(get, path = "/users", tag = "auth",
    responses((status = 200, body = Vec<User>), (status = 403, body = Problem)))]
pub async fn list_users(
    State(state): State<AppState>,
    _me: Allowed<ListUsers>,
) -> ApiResult<Json<Vec<User>>> {
    Ok(Json(state.store.users().await?))
}

/// Changes to a user; at least one field. Either change signs the user out everywhere.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UserPatch {
    /// New role.
    #[schema(value_type = Option<Role>)]
    pub role: Option<String>,
    /// New password: at least 8 characters.
    #[schema(min_length = 8)]
    pub password: Option<String>,
    /// Your current password: needed to change your own (so that a browser left signed in
    /// cannot lock its owner out); ignored for another user's.
    pub current_password: Option<String>,
}

fn not_found(id: i64) -> ApiError {
    ApiError::NotFound(format!("no user {id}"))
}

fn last_admin(user: &User) -> ApiError {
    ApiError::Conflict(format!(
        "{} is the last admin; make another user admin first",
        user.username
    ))
}

/// The active user `id`, or 404.
async fn find(state: &AppState, id: i64) -> ApiResult<User> {
    state.store.user(id).await?.ok_or_else(|| not_found(id))
}

/// Change a user's role and/or password (admin). Every token the user holds is revoked, so an
/// open browser of theirs is signed out.
#[utoipa::path(patch, path = "/users/{id}", params(("id" = i64, Path, description = "The id")), tag = "auth", request_body = UserPatch,
    responses((status = 200, body = User), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn change_user(
    State(state): State<AppState>,
    me: Allowed<ChangeUsers>,
    Id(id): Id,
    ApiJson(body): ApiJson<UserPatch>,
) -> ApiResult<Json<User>> {
    if body.role.is_none() && body.password.is_none() {
        return Err(ApiError::Invalid(
            "give a new role, a new password, or both".into(),
        ));
    }
    let role = match body.role.as_deref() {
        None => None,
        Some(r) => Some(Role::parse(r).ok_or_else(|| {
            ApiError::Invalid(format!(
                "role must be admin, therapist, scheduler or researcher, not {r:?}"
            ))
        })?),
    };
    if let Some(pw) = &body.password {
        check_password(pw)?;
    }
    let user = find(&state, id).await?;
    // Asking for the role they have is no change.
    let role = role.filter(|&r| r != user.role);
    if role.is_some() && id == me.user.id {
        return Err(ApiError::Conflict(
            "you cannot change your own role; another admin can".into(),
        ));
    }
    if role.is_none() && body.password.is_none() {
        return Ok(Json(user));
    }
    if body.password.is_some() && id == me.user.id {
        check_current_password(&state, &user.username, body.current_password).await?;
    }
    let hash = match body.password {
        Some(pw) => Some(hash(&state, pw).await?),
        None => None,
    };
    let changed = match state.store.change_user(id, role, hash.as_deref()).await {
        Ok(u) => u,
        Err(ChangeError::NotFound) => return Err(not_found(id)),
        Err(ChangeError::LastAdmin) => return Err(last_admin(&user)),
        Err(ChangeError::Store(e)) => return Err(e.into()),
    };
    state.tokens.forget_user(id);
    if let Some(r) = role {
        let detail = format!("{} -> {}", user.role.as_str(), r.as_str());
        audit(&state, &me, "change-role", &changed, Some(&detail)).await?;
    }
    if hash.is_some() {
        audit(&state, &me, "reset-password", &changed, None).await?;
    }
    Ok(Json(changed))
}

/// Remove a user (admin). The row is kept, marked removed, for the audit log and the sessions
/// that refer to it; the user is no longer listed, cannot sign in, and their tokens are revoked.
#[utoipa::path(delete, path = "/users/{id}", params(("id" = i64, Path, description = "The id")), tag = "auth",
    responses((status = 204), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem)))]
pub async fn remove_user(
    State(state): State<AppState>,
    me: Allowed<RemoveUsers>,
    Id(id): Id,
) -> ApiResult<StatusCode> {
    let user = find(&state, id).await?;
    if id == me.user.id {
        return Err(ApiError::Conflict(
            "you cannot remove yourself; another admin can".into(),
        ));
    }
    match state.store.remove_user(id).await {
        Ok(_) => {}
        Err(ChangeError::NotFound) => return Err(not_found(id)),
        Err(ChangeError::LastAdmin) => return Err(last_admin(&user)),
        Err(ChangeError::Store(e)) => return Err(e.into()),
    }
    state.tokens.forget_user(id);
    audit(&state, &me, "remove-user", &user, Some(user.role.as_str())).await?;
    Ok(StatusCode::NO_CONTENT)
}
