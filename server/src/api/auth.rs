//! Authentication and roles: argon2id password hashes, random opaque tokens stored as SHA-256,
//! sent back as a bearer token or the `carpal_session` cookie, at most
//! [`MAX_TOKENS_PER_USER`] per user; every login rate-limited per user name and per address
//! before its password is checked, and password checks bounded ([`super::throttle`]).

use super::AppState;
use super::error::{ApiError, ApiJson, ApiResult};
use crate::store::users::User;
use argon2::Argon2;
use argon2::password_hash::{PasswordHash, PasswordHasher, PasswordVerifier, SaltString};
use axum::Json;
use axum::extract::{ConnectInfo, FromRequestParts, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::{Arc, LazyLock, Mutex};
use std::time::Duration;
use utoipa::ToSchema;

pub use super::throttle::LoginLimiter;
use super::throttle::{Busy, HashGate};

/// The session cookie's name.
pub const COOKIE: &str = "carpal_session";
/// How long a token lives.
pub const TOKEN_TTL: Duration = Duration::from_secs(12 * 3600);
/// Tokens a user holds at most: a new login revokes their oldest beyond this.
pub const MAX_TOKENS_PER_USER: usize = 10;
/// How often expired tokens are purged besides at every login.
pub const TOKEN_PURGE_PERIOD: Duration = Duration::from_secs(3600);

/// Now, for tokens: the wall clock, moved ahead by however far tokio's clock has been advanced
/// past the real one. Only paused time in tests (`tokio::time::advance`) does that, so a test
/// can let a token's 12 h pass; in the server the two clocks agree and this is the wall clock.
pub fn token_now() -> time::OffsetDateTime {
    let tokio_now = tokio::time::Instant::now().into_std();
    let ahead = tokio_now.saturating_duration_since(std::time::Instant::now());
    time::OffsetDateTime::now_utc() + ahead
}

/// [`token_now`] as stored.
pub(crate) fn token_now_text() -> String {
    crate::store::format_time(token_now())
}

/// Hash a password with argon2id (the crate's default parameters: 19 MiB, 2 passes).
pub fn hash_password(password: &str) -> Result<String, String> {
    let mut salt = [0u8; 16];
    getrandom::fill(&mut salt).map_err(|e| format!("no randomness: {e}"))?;
    let salt = SaltString::encode_b64(&salt).map_err(|e| format!("salt: {e}"))?;
    Argon2::default()
        .hash_password(password.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| format!("cannot hash: {e}"))
}

/// The hash an unknown user's password is checked against, so that the answer takes as long as
/// for a known user (its password is random and thrown away: nothing verifies against it).
static DUMMY_HASH: LazyLock<String> = LazyLock::new(|| {
    random_secret()
        .and_then(|pw| hash_password(&pw))
        .unwrap_or_default()
});

/// Compute the dummy hash now (a blocking argon2 run), so the first unknown user's answer does
/// not take one hash longer than the others.
pub fn prepare_dummy_hash() {
    LazyLock::force(&DUMMY_HASH);
}

/// Whether `password` matches the argon2 `hash` (blocking: run it through the hash gate).
pub(crate) fn verify_password(password: &str, hash: &str) -> bool {
    PasswordHash::new(hash)
        .map(|h| {
            Argon2::default()
                .verify_password(password.as_bytes(), &h)
                .is_ok()
        })
        .unwrap_or(false)
}

/// A random secret of 32 bytes, hex-encoded.
pub fn random_secret() -> Result<String, String> {
    let mut b = [0u8; 32];
    getrandom::fill(&mut b).map_err(|e| format!("no randomness: {e}"))?;
    Ok(hex::encode(b))
}

fn token_hash(token: &str) -> String {
    hex::encode(Sha256::digest(token.as_bytes()))
}

/// The signed-in user of a request.
#[derive(Clone, Debug)]
pub struct CurrentUser {
    /// Who.
    pub user: User,
    /// The hash of the token they used.
    token_hash: String,
    /// When that token expires (RFC 3339, as stored).
    expires_at: String,
}

impl CurrentUser {
    /// The hash of the token they used.
    pub fn token_hash(&self) -> &str {
        &self.token_hash
    }

    /// When that token expires (RFC 3339, as stored).
    pub fn expires_at(&self) -> &str {
        &self.expires_at
    }
}

/// The token of a request: bearer header, else the session cookie.
pub fn request_token(headers: &HeaderMap) -> Option<String> {
    if let Some(t) = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
    {
        return Some(t.trim().to_owned());
    }
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|kv| kv.trim().split_once('='))
        .find(|(k, _)| *k == COOKIE)
        .map(|(_, v)| v.to_owned())
}

/// The user holding `token`, if it is valid.
pub async fn user_for_token(state: &AppState, token: &str) -> ApiResult<CurrentUser> {
    authenticate(&state.store, &state.tokens, token).await
}

/// The user holding `token`, if it is valid (unexpired at [`token_now`], not revoked): from
/// the cache, else from the database (then cached).
pub async fn authenticate(
    store: &crate::store::Store,
    tokens: &TokenCache,
    token: &str,
) -> ApiResult<CurrentUser> {
    let h = token_hash(token);
    let (user, expires_at) = match tokens.get(&h) {
        Some(found) => found,
        None => {
            let generation = tokens.generation();
            let (user, expires_at) = store
                .user_by_token(&h, &token_now_text())
                .await?
                .ok_or(ApiError::Unauthenticated)?;
            tokens.put(&h, &user, expires_at.clone(), generation);
            (user, expires_at)
        }
    };
    Ok(CurrentUser {
        user,
        token_hash: h,
        expires_at,
    })
}

/// A new token for user `id`, valid for [`TOKEN_TTL`] from [`token_now`]; returns it and when
/// it expires. Every expired token goes, and the user's oldest beyond
/// [`MAX_TOKENS_PER_USER`] are revoked (in the database and the cache).
pub async fn issue_token(
    store: &crate::store::Store,
    tokens: &TokenCache,
    user_id: i64,
) -> ApiResult<(String, String)> {
    let token = random_secret().map_err(ApiError::Internal)?;
    let now = token_now();
    let expires_at = crate::store::format_time(now + TOKEN_TTL);
    let revoked = store
        .insert_token(
            &token_hash(&token),
            user_id,
            &crate::store::format_time(now),
            &expires_at,
            MAX_TOKENS_PER_USER,
        )
        .await?;
    tokens.forget_tokens(&revoked);
    Ok((token, expires_at))
}

/// Purge expired tokens every [`TOKEN_PURGE_PERIOD`] (logins purge them too), for ever.
pub async fn purge_tokens_periodically(store: crate::store::Store, tokens: Arc<TokenCache>) {
    let mut every = tokio::time::interval(TOKEN_PURGE_PERIOD);
    every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        every.tick().await;
        match store.purge_expired_tokens(&token_now_text()).await {
            Ok(gone) => tokens.forget_tokens(&gone),
            Err(e) => tracing::warn!("cannot purge expired tokens: {e}"),
        }
    }
}

/// Valid tokens seen recently, so that a request (an e-stop under load, above all) need not
/// wait for a database connection to be authenticated. Entries expire with their token, go at
/// logout, and go with every token of a user whose role or password changes or who is removed
/// ([`TokenCache::forget_user`], after the database has revoked them). Each removal is
/// announced ([`TokenCache::subscribe`]), so that open live sockets close (issue 11, defect 8).
pub struct TokenCache {
    entries: Mutex<Entries>,
    revoked: tokio::sync::broadcast::Sender<Revoked>,
}

impl Default for TokenCache {
    fn default() -> Self {
        TokenCache {
            entries: Mutex::default(),
            revoked: tokio::sync::broadcast::channel(256).0,
        }
    }
}

/// A revocation, as announced to open live sockets.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Revoked {
    /// This token (its hash) was logged out.
    Token(String),
    /// This user's tokens may have been revoked (removed, new role or password): each socket
    /// of theirs checks its token against the database.
    User(i64),
}

#[derive(Default)]
struct Entries {
    by_hash: HashMap<String, (User, String)>,
    /// Counts [`TokenCache::forget_user`] calls: a lookup that read the database before one
    /// must not put what it read back.
    generation: u64,
}

impl TokenCache {
    /// Bound on the entries kept (a full cache is emptied: the database stays the truth).
    const MAX: usize = 10_000;

    fn lock(&self) -> std::sync::MutexGuard<'_, Entries> {
        self.entries.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn get(&self, hash: &str) -> Option<(User, String)> {
        self.lock()
            .by_hash
            .get(hash)
            .filter(|(_, expires_at)| *expires_at > token_now_text())
            .cloned()
    }

    /// Hear of every revocation from now on.
    pub fn subscribe(&self) -> tokio::sync::broadcast::Receiver<Revoked> {
        self.revoked.subscribe()
    }

    fn generation(&self) -> u64 {
        self.lock().generation
    }

    /// Keep `user` for `hash`, unless a user was forgotten since `generation` was read.
    fn put(&self, hash: &str, user: &User, expires_at: String, generation: u64) {
        let mut m = self.lock();
        if m.generation != generation {
            return;
        }
        if m.by_hash.len() >= Self::MAX {
            m.by_hash.clear();
        }
        m.by_hash
            .insert(hash.to_owned(), (user.clone(), expires_at));
    }

    /// Drop the entries of these token hashes (the database revoked them: logout, the token
    /// cap, expiry). A lookup that read the database before must not put what it read back, as
    /// for [`Self::forget_user`].
    pub fn forget_tokens(&self, hashes: &[String]) {
        if hashes.is_empty() {
            return;
        }
        {
            let mut m = self.lock();
            for h in hashes {
                m.by_hash.remove(h);
            }
            m.generation += 1;
        }
        // Their live sockets close, as at a logout.
        for h in hashes {
            let _ = self.revoked.send(Revoked::Token(h.clone()));
        }
    }

    /// Drop every entry of user `id` (their tokens were revoked).
    pub fn forget_user(&self, id: i64) {
        let mut m = self.lock();
        m.by_hash.retain(|_, (u, _)| u.id != id);
        m.generation += 1;
        drop(m);
        let _ = self.revoked.send(Revoked::User(id));
    }
}

impl FromRequestParts<AppState> for CurrentUser {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> ApiResult<Self> {
        let token = request_token(&parts.headers).ok_or(ApiError::Unauthenticated)?;
        user_for_token(state, &token).await
    }
}

/// Credentials.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Login {
    /// User name.
    pub username: String,
    /// Password.
    pub password: String,
}

/// A new token.
#[derive(Serialize, ToSchema)]
pub struct LoginReply {
    /// Bearer token (also set as the `carpal_session` cookie).
    pub token: String,
    /// When it expires (RFC 3339).
    pub expires_at: String,
    /// Who signed in.
    pub user: User,
}

/// Sign in.
#[utoipa::path(post, path = "/auth/login", tag = "auth", request_body = Login, security(()),
    responses((status = 200, body = LoginReply), (status = 401, body = super::error::Problem),
              (status = 429, body = super::error::Problem),
              (status = 503, body = super::error::Problem)))]
pub async fn login(
    State(state): State<AppState>,
    ConnectInfo(addr): ConnectInfo<SocketAddr>,
    ApiJson(body): ApiJson<Login>,
) -> ApiResult<Response> {
    // Counted before anything else, whether it will succeed or not.
    let keys = LoginLimiter::keys(&body.username, addr.ip());
    if let Err(wait) = state.limiter.admit(&keys) {
        state
            .limiter
            .limited
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        return Ok(retry_after(ApiError::RateLimited, wait));
    }
    let found = state.store.user_by_name(&body.username).await?;
    // An unknown user's password is checked too, against the dummy hash: the same work, the
    // same time.
    let hash = found.as_ref().map(|(_, h)| h.clone());
    let pw = body.password;
    let checked = state
        .hasher
        .run(move || verify_password(&pw, hash.as_deref().unwrap_or(&DUMMY_HASH)))
        .await;
    let ok = match checked {
        Ok(ok) => ok,
        Err(Busy) => {
            let busy = ApiError::Unavailable(format!(
                "too many logins are being checked ({} at once, {} waiting); retry in a moment",
                HashGate::RUNNING,
                HashGate::WAITING
            ));
            return Ok(retry_after(busy, Duration::from_secs(1)));
        }
    };
    let Some((user, _)) = found.filter(|_| ok) else {
        state
            .limiter
            .failures
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        state.store.audit(None, "login-failed", None, None).await?;
        return Err(ApiError::Unauthenticated);
    };
    let (token, expires_at) = issue_token(&state.store, &state.tokens, user.id).await?;
    state
        .store
        .audit(Some(user.id), "login", None, None)
        .await?;
    let cookie = format!(
        "{COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/; Max-Age={}",
        TOKEN_TTL.as_secs()
    );
    let reply = LoginReply {
        token,
        expires_at,
        user,
    };
    Ok(([(header::SET_COOKIE, cookie)], Json(reply)).into_response())
}

/// `err`'s problem document with `Retry-After` (whole seconds, rounded up).
fn retry_after(err: ApiError, wait: Duration) -> Response {
    let secs = wait.as_secs() + u64::from(wait.subsec_nanos() > 0);
    let mut res = err.into_response();
    res.headers_mut()
        .insert(header::RETRY_AFTER, header::HeaderValue::from(secs.max(1)));
    res
}

/// Sign out: revoke the token in use.
#[utoipa::path(post, path = "/auth/logout", tag = "auth",
    responses((status = 204), (status = 401, body = super::error::Problem)))]
pub async fn logout(State(state): State<AppState>, me: CurrentUser) -> ApiResult<Response> {
    state
        .tokens
        .forget_tokens(std::slice::from_ref(&me.token_hash));
    state
        .store
        .delete_token(&me.token_hash, &token_now_text())
        .await?;
    state
        .store
        .audit(Some(me.user.id), "logout", None, None)
        .await?;
    let cookie = format!("{COOKIE}=; HttpOnly; SameSite=Strict; Path=/; Max-Age=0");
    Ok((StatusCode::NO_CONTENT, [(header::SET_COOKIE, cookie)]).into_response())
}

/// Who is signed in, with what the dashboard needs to know for them.
#[derive(Serialize, ToSchema)]
pub struct Me {
    /// The user.
    #[serde(flatten)]
    pub user: User,
    /// The dashboard signs out after this many seconds without input (warning a minute
    /// before), never while a session runs on the robot; 0: never (`--idle-logout-min`).
    pub idle_logout_s: u32,
}

/// Who am I.
#[utoipa::path(get, path = "/me", tag = "auth",
    responses((status = 200, body = Me), (status = 401, body = super::error::Problem)))]
pub async fn me(State(state): State<AppState>, me: CurrentUser) -> Json<Me> {
    Json(Me {
        user: me.user,
        idle_logout_s: state.idle_logout_s,
    })
}
