//! Authentication driven in-process through the real router (no server process): what needs
//! tokio's paused time (a token's 12 h) or a look inside the server (how many password checks
//! ran).

use super::{AppState, app, auth, throttle};
use crate::model::Role;
use crate::rt::control::{ControlHandle, LiveStatus};
use crate::session::Robot;
use crate::store::Store;
use axum::body::Body;
use axum::extract::connect_info::MockConnectInfo;
use axum::http::{Request, StatusCode};
use serde_json::{Value, json};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tower::ServiceExt;

const PASSWORD: &str = "admin-password-1";

/// A state on a fresh database with an admin; the robot is a control thread that never runs
/// (nothing here moves it).
async fn state(logins_per_minute: u32) -> (AppState, tempfile::TempDir) {
    let (store, dir) = Store::temporary().await;
    let hash = auth::hash_password(PASSWORD).unwrap();
    store
        .create_user("admin", &hash, Role::Admin)
        .await
        .unwrap();
    let h = ControlHandle {
        commands: rtrb::RingBuffer::new(8).0,
        samples: rtrb::RingBuffer::new(1).1,
        events: rtrb::RingBuffer::new(1).1,
        thread: std::thread::spawn(|| {}),
        status: Arc::new(LiveStatus::default()),
    };
    let (robot, _inputs) = Robot::new(h, "sim", "virtual");
    let state = AppState {
        node: Arc::new(
            crate::session::node::Node::new("robot-1", "http://127.0.0.1:0", 15).unwrap(),
        ),
        audits: crate::store::audit_queue::AuditQueue::start(store.clone()),
        store,
        robot,
        limiter: Arc::new(auth::LoginLimiter::new(logins_per_minute)),
        hasher: Arc::new(throttle::HashGate::default()),
        tokens: Arc::new(auth::TokenCache::default()),
        shutdown: tokio::sync::watch::channel(false).1,
        lab: Arc::new(tokio::sync::Semaphore::new(1)),
        idle_logout_s: 900,
    };
    (state, dir)
}

async fn call(
    state: &AppState,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Value,
) -> (StatusCode, Value) {
    let mut req = Request::builder()
        .method(method)
        .uri(format!("/api/v1{path}"));
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    let body = if body.is_null() {
        Body::empty()
    } else {
        req = req.header("content-type", "application/json");
        Body::from(body.to_string())
    };
    let addr: SocketAddr = "127.0.0.1:40000".parse().unwrap();
    let res = app(state.clone())
        .layer(MockConnectInfo(addr))
        .oneshot(req.body(body).unwrap())
        .await
        .unwrap();
    let status = res.status();
    let bytes = axum::body::to_bytes(res.into_body(), 1 << 20)
        .await
        .unwrap();
    let v = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
    (status, v)
}

async fn login(state: &AppState, user: &str, password: &str) -> (StatusCode, Value) {
    call(
        state,
        "POST",
        "/auth/login",
        None,
        json!({"username": user, "password": password}),
    )
    .await
}

/// Let `d` pass on tokio's clock (and so on [`auth::token_now`]), then let time run again: the
/// database works on threads of its own, which paused time must not wait on.
async fn let_pass(d: Duration) {
    tokio::time::pause();
    tokio::time::advance(d).await;
    tokio::time::resume();
}

/// A token lives 12 h: it works a minute before, from the cache and from the database, and not
/// a minute after; the next login purges its row.
#[tokio::test]
async fn a_token_expires_after_12_hours() {
    let (state, _dir) = state(100).await;
    let (status, reply) = login(&state, "admin", PASSWORD).await;
    assert_eq!(status, StatusCode::OK, "{reply}");
    let token = reply["token"].as_str().unwrap().to_owned();
    let id = reply["user"]["id"].as_i64().unwrap();
    assert_eq!(
        call(&state, "GET", "/me", Some(&token), Value::Null)
            .await
            .0,
        StatusCode::OK
    );

    let_pass(auth::TOKEN_TTL - Duration::from_secs(60)).await;
    // Cached by the request above.
    assert_eq!(
        call(&state, "GET", "/me", Some(&token), Value::Null)
            .await
            .0,
        StatusCode::OK
    );
    // From the database.
    state.tokens.forget_user(id);
    assert_eq!(
        call(&state, "GET", "/me", Some(&token), Value::Null)
            .await
            .0,
        StatusCode::OK
    );

    let_pass(Duration::from_secs(120)).await;
    let (status, p) = call(&state, "GET", "/me", Some(&token), Value::Null).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED, "{p}");
    state.tokens.forget_user(id);
    assert_eq!(
        call(&state, "GET", "/me", Some(&token), Value::Null)
            .await
            .0,
        StatusCode::UNAUTHORIZED
    );

    // The expired row stays until a login (or the hourly purge) removes it.
    assert_eq!(state.store.token_rows(id).await.unwrap(), 1);
    let (status, reply) = login(&state, "admin", PASSWORD).await;
    assert_eq!(status, StatusCode::OK, "{reply}");
    assert_eq!(
        state.store.token_rows(id).await.unwrap(),
        1,
        "only the new token is left"
    );
}

/// The hourly purge removes expired tokens without any login.
#[tokio::test]
async fn expired_tokens_are_purged_hourly() {
    let (state, _dir) = state(100).await;
    let (status, reply) = login(&state, "admin", PASSWORD).await;
    assert_eq!(status, StatusCode::OK, "{reply}");
    let id = reply["user"]["id"].as_i64().unwrap();
    let purge = tokio::spawn(auth::purge_tokens_periodically(
        state.store.clone(),
        state.tokens.clone(),
    ));
    // The purge's first round (at once) finds nothing expired.
    let_pass(auth::TOKEN_TTL + auth::TOKEN_PURGE_PERIOD).await;
    let t0 = std::time::Instant::now();
    while state.store.token_rows(id).await.unwrap() != 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "the expired token was not purged"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    purge.abort();
}

/// An unknown user's password is checked too (against the dummy hash), so the answer takes the
/// time of a known user's; a known user's is checked once.
#[tokio::test]
async fn an_unknown_user_costs_one_password_check_like_a_known_one() {
    let (state, _dir) = state(100).await;
    assert_eq!(state.hasher.completed(), 0);
    let (status, _) = login(&state, "nobody", PASSWORD).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(
        state.hasher.completed(),
        1,
        "no password check for an unknown user"
    );
    let (status, _) = login(&state, "admin", "wrong-password").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    assert_eq!(state.hasher.completed(), 2);
}

/// A user holds at most 10 tokens: the 11th login revokes the oldest, also from the cache.
#[tokio::test]
async fn the_eleventh_login_revokes_the_oldest_token() {
    let (state, _dir) = state(100).await;
    let mut tokens = Vec::new();
    for _ in 0..auth::MAX_TOKENS_PER_USER {
        let (status, reply) = login(&state, "admin", PASSWORD).await;
        assert_eq!(status, StatusCode::OK, "{reply}");
        tokens.push(reply["token"].as_str().unwrap().to_owned());
    }
    // All cached.
    for t in &tokens {
        assert_eq!(
            call(&state, "GET", "/me", Some(t), Value::Null).await.0,
            StatusCode::OK
        );
    }
    let (status, reply) = login(&state, "admin", PASSWORD).await;
    assert_eq!(status, StatusCode::OK, "{reply}");
    let id = reply["user"]["id"].as_i64().unwrap();
    assert_eq!(
        state.store.token_rows(id).await.unwrap(),
        auth::MAX_TOKENS_PER_USER as i64
    );
    assert_eq!(
        call(&state, "GET", "/me", Some(&tokens[0]), Value::Null)
            .await
            .0,
        StatusCode::UNAUTHORIZED,
        "the oldest token still works"
    );
    for t in &tokens[1..] {
        assert_eq!(
            call(&state, "GET", "/me", Some(t), Value::Null).await.0,
            StatusCode::OK
        );
    }
}

/// `GET /me` names the user and tells the dashboard its idle logout (`--idle-logout-min`).
#[tokio::test]
async fn me_tells_the_dashboard_its_idle_logout() {
    let (state, _dir) = state(100).await;
    let (_, reply) = login(&state, "admin", PASSWORD).await;
    let token = reply["token"].as_str().unwrap().to_owned();
    let (status, me) = call(&state, "GET", "/me", Some(&token), Value::Null).await;
    assert_eq!(status, StatusCode::OK, "{me}");
    assert_eq!(me["username"], "admin");
    assert_eq!(me["role"], "admin");
    assert_eq!(me["idle_logout_s"], 900);
}
