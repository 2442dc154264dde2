//! User management (admin): list, create, change the role or password of, and remove users.

use super::AppState;
use super::auth::hash_password;
use super::error::{ApiError, ApiJson, ApiResult};
use super::permissions::{Allowed, CreateUsers, ListUsers};
use crate::model::Role;
use crate::store::users::User;
use axum::Json;
use axum::extract::State;
use axum::http::StatusCode;
use serde::Deserialize;
use utoipa::ToSchema;

/// A user to create.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewUser {
    /// Login name: 1-64 letters, digits, `.`, `_` or `-`.
    pub username: String,
    /// At least 8 characters.
    pub password: String,
    /// Role.
    pub role: Role,
}

/// Create a user (admin).
#[utoipa::path(post, path = "/users", tag = "auth", request_body = NewUser,
    responses((status = 201, body = User), (status = 403, body = super::error::Problem),
              (status = 409, body = super::error::Problem), (status = 422, body = super::error::Problem)))]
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
    if body.password.chars().count() < 8 {
        return Err(ApiError::Invalid(
            "password must have at least 8 characters".into(),
        ));
    }
    let pw = body.password;
    let hash = tokio::task::spawn_blocking(move || hash_password(&pw))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
        .map_err(ApiError::Internal)?;
    let user = match state
        .store
        .create_user(&body.username, &hash, body.role)
        .await
    {
        Ok(u) => u,
        Err(e) if crate::store::is_unique_violation(&e) => {
            return Err(ApiError::Conflict(format!(
                "the username {:?} is taken",
                body.username
            )));
        }
        Err(e) => return Err(e.into()),
    };
    let target = format!("user:{}", user.username);
    state
        .store
        .audit(
            Some(me.user.id),
            "create-user",
            Some(&target),
            Some(user.role.as_str()),
        )
        .await?;
    Ok((StatusCode::CREATED, Json(user)))
}

/// Every user (admin).
#[utoipa::path(get, path = "/users", tag = "auth",
    responses((status = 200, body = Vec<User>), (status = 403, body = super::error::Problem)))]
pub async fn list_users(
    State(state): State<AppState>,
    _me: Allowed<ListUsers>,
) -> ApiResult<Json<Vec<User>>> {
    Ok(Json(state.store.users().await?))
}
