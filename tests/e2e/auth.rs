//! Authentication (tokens, the session cookie, logout, the login rate limit) and the roles.

use crate::app::{ADMIN_PASSWORD, App, example_patient, spawn_app};
use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;

/// Every route but the health check, with a body where it takes one.
fn protected_routes() -> Vec<(&'static str, &'static str, Value)> {
    let null = Value::Null;
    vec![
        ("POST", "/auth/logout", null.clone()),
        ("GET", "/me", null.clone()),
        ("GET", "/users", null.clone()),
        (
            "POST",
            "/users",
            json!({"username": "mallory", "password": "mallory-password", "role": "admin"}),
        ),
        ("PATCH", "/users/1", json!({"role": "researcher"})),
        ("DELETE", "/users/1", null.clone()),
        ("GET", "/patients", null.clone()),
        ("POST", "/patients", example_patient("P-666")),
        ("GET", "/patients/1", null.clone()),
        ("PATCH", "/patients/1", json!({"notes": "changed"})),
        ("DELETE", "/patients/1", null.clone()),
        ("GET", "/patients/1/sessions", null.clone()),
        ("GET", "/trajectories", null.clone()),
        ("GET", "/trajectories/group1/preview", null.clone()),
        ("GET", "/controllers", null.clone()),
        (
            "POST",
            "/controllers/check",
            json!({"controller": "dlfnn-ntsmc"}),
        ),
        ("GET", "/sessions", null.clone()),
        ("POST", "/sessions", crate::app::example_session(1, 10.0)),
        ("GET", "/sessions/1", null.clone()),
        (
            "PATCH",
            "/sessions/1",
            json!({"scheduled_for": "2030-01-13T10:00:00Z"}),
        ),
        ("DELETE", "/sessions/1", null.clone()),
        ("POST", "/sessions/1/start", null.clone()),
        ("POST", "/sessions/1/stop", null.clone()),
        ("GET", "/sessions/1/samples.csv", null.clone()),
        ("GET", "/device", null.clone()),
        ("POST", "/estop", null.clone()),
        ("POST", "/device/reset", null),
    ]
}

/// A patient and a scheduled session, and what the admin sees of everything.
fn seed(app: &App, admin: &str) -> (i64, i64) {
    let patient = app.patient(admin, "P-001");
    let session = app.schedule(admin, patient, 10.0);
    (patient, session)
}

/// What a refused request could have changed.
fn snapshot(app: &App, admin: &str) -> Value {
    json!({
        "patients": app.get("/patients?limit=500", Some(admin)).expect(200),
        "sessions": app.get("/sessions?limit=500", Some(admin)).expect(200),
        "users": app.get("/users", Some(admin)).expect(200),
        "device": app.get("/device", Some(admin)).expect(200)["state"],
    })
}

/// A request authenticated by the `carpal_session` cookie alone.
pub fn with_cookie(app: &App, method: &str, path: &str, cookie: &str) -> crate::app::Reply {
    app.request(
        method,
        &format!("/api/v1{path}"),
        &[("Cookie", cookie), ("Content-Type", "application/json")],
        Vec::new(),
    )
}

#[test]
fn the_health_check_needs_no_token() {
    let app = spawn_app();
    let r = app.get("/healthz", None);
    assert_eq!(r.expect(200)["status"], "ok");
    let r = app.request("GET", "/healthz", &[], Vec::new());
    assert_eq!(r.expect(200)["status"], "ok");
}

#[test]
fn every_other_route_needs_a_token() {
    let app = spawn_app();
    let admin = app.admin();
    seed(&app, &admin);
    let before = snapshot(&app, &admin);
    let garbage = "0".repeat(64);
    for (method, path, body) in protected_routes() {
        let bytes = if body.is_null() {
            Vec::new()
        } else {
            body.to_string().into_bytes()
        };
        // No token, a made-up one, and an empty one. Refused before the body is read, so each
        // on a connection of its own (see send_closing).
        for token in [None, Some(garbage.as_str()), Some("")] {
            let r = app.send_closing(method, path, token, Some("application/json"), bytes.clone());
            let d = r.problem(401);
            assert_eq!(r.json()["type"], "urn:carpal:problem:unauthenticated");
            assert!(d.contains("/auth/login"), "{method} {path}: {d}");
        }
        // Other schemes and a made-up cookie.
        let full = format!("/api/v1{path}");
        for header in [
            ("Authorization", "Basic YWRtaW46YWRtaW4tcGFzc3dvcmQtMQ=="),
            ("Authorization", admin.as_str()),
            ("Cookie", "carpal_session=nope"),
            ("Cookie", "other=1"),
        ] {
            let r = app.request(
                method,
                &full,
                &[
                    header,
                    ("Content-Type", "application/json"),
                    ("Connection", "close"),
                ],
                bytes.clone(),
            );
            r.problem(401);
        }
    }
    // Not even the e-stop latched, no user was created.
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn the_live_socket_needs_a_token() {
    let app = spawn_app();
    let admin = app.admin();
    let ws = app.base.replace("http://", "ws://");
    for url in [
        format!("{ws}/api/v1/live"),
        format!("{ws}/api/v1/live?token=nope"),
    ] {
        let req = url.as_str().into_client_request().expect("ws request");
        match tungstenite::connect(req) {
            Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 401, "{url}"),
            Err(e) => panic!("{url}: {e}"),
            Ok(_) => panic!("{url}: connected without a valid token"),
        }
    }
    // With ?token= it connects and says hello.
    let url = format!("{ws}/api/v1/live?token={admin}");
    let (mut socket, _) = tungstenite::connect(url).expect("connects with ?token=");
    let hello = crate::app::frames_until(&mut socket, |f| f["type"] == "hello");
    assert_eq!(hello.len(), 1);
}

#[test]
fn a_wrong_password_is_401() {
    let app = spawn_app();
    for (user, pw) in [
        ("admin", "admin-password-2"),
        ("admin", ""),
        ("ADMIN", ADMIN_PASSWORD),
        ("nobody", ADMIN_PASSWORD),
    ] {
        let r = app.post(
            "/auth/login",
            None,
            &json!({"username": user, "password": pw}),
        );
        // The same answer whether the user exists or not.
        let d = r.problem(401);
        assert_eq!(r.json()["type"], "urn:carpal:problem:unauthenticated");
        assert!(d.contains("sign in"), "{d}");
        assert!(r.cookie.is_none(), "{r:?}");
    }
    // Without a password at all the body is invalid.
    app.post("/auth/login", None, &json!({"username": "admin"}))
        .problem(422);
    let token = app.admin();
    let me = app.get("/me", Some(&token)).expect(200);
    assert_eq!(me["username"], "admin");
    assert_eq!(me["role"], "admin");
}

#[test]
fn the_login_cookie_authenticates() {
    let app = spawn_app();
    let r = app.post(
        "/auth/login",
        None,
        &json!({"username": "admin", "password": ADMIN_PASSWORD}),
    );
    let body = r.expect(200);
    let token = body["token"].as_str().expect("token").to_owned();
    assert_eq!(token.len(), 64, "256 bits, hex");
    assert_eq!(body["user"]["username"], "admin");
    let set = r.cookie.expect("Set-Cookie");
    let pair = set.split(';').next().unwrap().trim().to_owned();
    assert_eq!(pair, format!("carpal_session={token}"));
    assert!(set.contains("HttpOnly"), "{set}");
    assert!(set.contains("SameSite=Strict"), "{set}");

    let me = with_cookie(&app, "GET", "/me", &pair).expect(200);
    assert_eq!(me["username"], "admin");
    // Among other cookies too.
    let many = format!("theme=dark; {pair}; lang=en");
    with_cookie(&app, "GET", "/patients", &many).expect(200);
    // The cookie is enough to act, not just to read.
    let r = app.request(
        "POST",
        "/api/v1/patients",
        &[("Cookie", &pair), ("Content-Type", "application/json")],
        example_patient("P-001").to_string().into_bytes(),
    );
    assert_eq!(r.expect(201)["code"], "P-001");
    // A changed cookie is not. (The last hex digit changed for certain: a fixed "0" would be
    // the real token one time in 16.)
    let last = if token.ends_with('0') { '1' } else { '0' };
    let forged = format!("carpal_session={}{last}", &token[..63]);
    assert_ne!(forged, pair);
    with_cookie(&app, "GET", "/me", &forged).problem(401);
}

#[test]
fn logout_revokes_the_token() {
    let app = spawn_app();
    let first = app.admin();
    let second = app.admin();
    assert_ne!(first, second);
    let r = app.post("/auth/logout", Some(&first), &Value::Null);
    assert_eq!(r.status, 204, "{}", r.text);
    let cleared = r.cookie.expect("the cookie is cleared");
    assert!(cleared.starts_with("carpal_session=;"), "{cleared}");
    assert!(cleared.contains("Max-Age=0"), "{cleared}");

    app.get("/me", Some(&first)).problem(401);
    with_cookie(&app, "GET", "/me", &format!("carpal_session={first}")).problem(401);
    app.post("/auth/logout", Some(&first), &Value::Null)
        .problem(401);
    app.post("/estop", Some(&first), &Value::Null).problem(401);
    // Only that token: the other one still works.
    assert_eq!(
        app.get("/me", Some(&second)).expect(200)["username"],
        "admin"
    );
    assert_eq!(
        app.get("/device", Some(&second)).expect(200)["state"],
        "idle"
    );
    // Logging out by cookie works too.
    let cookie = format!("carpal_session={second}");
    let r = with_cookie(&app, "POST", "/auth/logout", &cookie);
    assert_eq!(r.status, 204, "{}", r.text);
    app.get("/me", Some(&second)).problem(401);
}

// The login limit: tests/e2e/login_flood.rs.

#[test]
fn a_scheduler_schedules_but_never_moves_the_robot() {
    let app = spawn_app();
    let admin = app.admin();
    let (patient, session) = seed(&app, &admin);
    let sched = app.user("sam", "scheduler");

    // May: read, schedule, reschedule, cancel.
    app.get("/patients", Some(&sched)).expect(200);
    app.get(&format!("/sessions/{session}"), Some(&sched))
        .expect(200);
    let mine = app.schedule(&sched, patient, 10.0);
    let moved = app
        .send(
            "PATCH",
            &format!("/sessions/{mine}"),
            Some(&sched),
            &json!({"scheduled_for": "2030-01-24T09:00:00Z"}),
        )
        .expect(200);
    assert_eq!(moved["scheduled_for"], "2030-01-24T09:00:00.000Z");
    let before = snapshot(&app, &admin);

    // May not: start or stop motion, reset the device, edit patients, export, manage users.
    let null = Value::Null;
    let refused: Vec<(&str, String, Value, &str)> = vec![
        (
            "POST",
            format!("/sessions/{session}/start"),
            null.clone(),
            "start motion",
        ),
        (
            "POST",
            format!("/sessions/{session}/stop"),
            null.clone(),
            "stop sessions",
        ),
        (
            "POST",
            "/device/reset".into(),
            null.clone(),
            "reset the device",
        ),
        (
            "POST",
            "/patients".into(),
            example_patient("P-002"),
            "create patients",
        ),
        (
            "PATCH",
            format!("/patients/{patient}"),
            json!({"notes": "x"}),
            "edit patients",
        ),
        (
            "DELETE",
            format!("/patients/{patient}"),
            null.clone(),
            "delete patients",
        ),
        (
            "GET",
            format!("/sessions/{session}/samples.csv"),
            null.clone(),
            "export samples",
        ),
        (
            "POST",
            "/users".into(),
            json!({"username": "x1", "password": "x1-password", "role": "admin"}),
            "create users",
        ),
        ("GET", "/users".into(), null, "list users"),
    ];
    for (method, path, body, what) in refused {
        let r = app.send(method, &path, Some(&sched), &body);
        let d = r.problem(403);
        assert_eq!(r.json()["type"], "urn:carpal:problem:forbidden");
        assert!(
            d.contains("scheduler") && d.contains(what),
            "{method} {path}: {d}"
        );
    }
    assert_eq!(snapshot(&app, &admin), before);
    assert_eq!(
        app.get(&format!("/sessions/{session}"), Some(&admin))
            .expect(200)["status"],
        "scheduled"
    );
    // Cancelling is scheduling work.
    let c = app
        .send(
            "DELETE",
            &format!("/sessions/{mine}"),
            Some(&sched),
            &Value::Null,
        )
        .expect(200);
    assert_eq!(c["status"], "cancelled");
}

#[test]
fn a_researcher_reads_but_changes_nothing() {
    let app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P-001");
    let done = app.schedule(&admin, patient, 1.0);
    app.post(
        &format!("/sessions/{done}/start"),
        Some(&admin),
        &Value::Null,
    )
    .expect(200);
    let s = app.wait_session(&admin, done, |s| {
        s["status"] != "scheduled" && s["status"] != "running"
    });
    assert_eq!(s["status"], "completed", "{s}");
    let waiting = app.schedule(&admin, patient, 10.0);
    let res = app.user("rita", "researcher");

    let patients = app.get("/patients", Some(&res)).expect(200);
    assert_eq!(patients["total"], 1, "{patients}");
    let sessions = app.get("/sessions", Some(&res)).expect(200);
    assert_eq!(sessions["total"], 2, "{sessions}");
    app.get(&format!("/patients/{patient}/sessions"), Some(&res))
        .expect(200);
    app.get(&format!("/sessions/{done}"), Some(&res))
        .expect(200);
    app.get("/device", Some(&res)).expect(200);
    app.get("/trajectories", Some(&res)).expect(200);
    app.get("/controllers", Some(&res)).expect(200);
    let csv = app.get(&format!("/sessions/{done}/samples.csv"), Some(&res));
    assert_eq!(csv.status, 200, "{}", csv.text);
    assert!(csv.content_type.starts_with("text/csv"), "{csv:?}");
    assert!(
        crate::app::csv_table(&csv.text).starts_with("k,t_s,theta_d_deg_FE"),
        "{}",
        &csv.text[..80]
    );
    assert_eq!(crate::app::csv_table(&csv.text).lines().count(), 1 + 1000);
    let before = snapshot(&app, &admin);

    let null = Value::Null;
    let refused: Vec<(&str, String, Value)> = vec![
        ("POST", "/patients".into(), example_patient("P-002")),
        (
            "PATCH",
            format!("/patients/{patient}"),
            json!({"notes": "x"}),
        ),
        ("DELETE", format!("/patients/{patient}"), null.clone()),
        (
            "POST",
            "/sessions".into(),
            crate::app::example_session(patient, 10.0),
        ),
        (
            "PATCH",
            format!("/sessions/{waiting}"),
            json!({"scheduled_for": "2030-01-24T09:00:00Z"}),
        ),
        ("DELETE", format!("/sessions/{waiting}"), null.clone()),
        ("POST", format!("/sessions/{waiting}/start"), null.clone()),
        ("POST", format!("/sessions/{waiting}/stop"), null.clone()),
        ("POST", "/device/reset".into(), null.clone()),
        ("GET", "/users".into(), null),
    ];
    for (method, path, body) in refused {
        let d = app.send(method, &path, Some(&res), &body).problem(403);
        assert!(d.contains("researcher"), "{method} {path}: {d}");
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn a_therapist_cannot_manage_users() {
    let app = spawn_app();
    let admin = app.admin();
    let ther = app.user("tom", "therapist");
    let before = snapshot(&app, &admin);
    for role in ["admin", "therapist", "researcher"] {
        let d = app
            .post(
                "/users",
                Some(&ther),
                &json!({"username": "new-user", "password": "new-user-password", "role": role}),
            )
            .problem(403);
        assert!(d.contains("therapist") && d.contains("create users"), "{d}");
    }
    app.get("/users", Some(&ther)).problem(403);
    assert_eq!(snapshot(&app, &admin), before);
    // What a therapist may do: patients and sessions.
    let patient = app.patient(&ther, "P-001");
    let id = app.schedule(&ther, patient, 1.0);
    app.post(&format!("/sessions/{id}/start"), Some(&ther), &Value::Null)
        .expect(200);
    app.wait_session(&ther, id, |s| s["status"] == "completed");
    let csv = app.get(&format!("/sessions/{id}/samples.csv"), Some(&ther));
    assert_eq!(csv.status, 200, "{}", csv.text);
}

#[test]
fn new_users_are_checked() {
    let app = spawn_app();
    let admin = app.admin();
    let before = snapshot(&app, &admin);
    for (user, why) in [
        (
            json!({"username": "admin", "password": "another-password", "role": "therapist"}),
            409,
        ),
        (
            json!({"username": "two words", "password": "long-enough", "role": "therapist"}),
            422,
        ),
        (
            json!({"username": "", "password": "long-enough", "role": "therapist"}),
            422,
        ),
        (
            json!({"username": "short", "password": "1234567", "role": "therapist"}),
            422,
        ),
    ] {
        let d = app.post("/users", Some(&admin), &user).problem(why);
        let field = if why == 409 { "taken" } else { "must" };
        assert!(d.contains(field), "{user}: {d}");
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn every_role_can_estop() {
    let app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P-001");
    let tokens = [
        ("admin", admin.clone()),
        ("therapist", app.user("tess", "therapist")),
        ("scheduler", app.user("stan", "scheduler")),
        ("researcher", app.user("ruth", "researcher")),
    ];
    for (role, token) in &tokens {
        // Idle: the e-stop latches; pressing it again needs no reset.
        for _ in 0..2 {
            let r = app.post("/estop", Some(token), &Value::Null).expect(200);
            assert_eq!(r["device"]["state"], "estop", "{role}: {r}");
            assert!(r["latency_ms"].as_f64().is_some(), "{r}");
        }
        assert_eq!(
            app.get("/device", Some(token)).expect(200)["state"],
            "estop"
        );
        let r = app
            .post("/device/reset", Some(&admin), &Value::Null)
            .expect(200);
        assert_eq!(r["state"], "idle", "{role}: {r}");
    }
    // And while a session runs, the least privileged role stops it.
    let id = app.schedule(&admin, patient, 1800.0);
    app.post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .expect(200);
    let researcher = &tokens[3].1;
    app.post("/estop", Some(researcher), &Value::Null)
        .expect(200);
    let s = app.wait_session(&admin, id, |s| s["status"] != "running");
    assert_eq!(s["status"], "stopped", "{s}");
    assert_eq!(s["reason"], "e-stop", "{s}");
    app.post("/device/reset", Some(&admin), &Value::Null)
        .expect(200);
}

#[test]
fn the_openapi_document_lists_every_route() {
    let app = spawn_app();
    // Served by the Swagger UI layer, outside the API's authentication.
    let r = app.get("/openapi.json", None);
    let doc = r.expect(200);
    assert!(r.content_type.starts_with("application/json"), "{r:?}");
    assert_eq!(doc["servers"][0]["url"], "/api/v1");
    let paths = doc["paths"].as_object().expect("paths");
    let has = |method: &str, path: &str| {
        paths
            .get(path)
            .and_then(|p| p.get(method.to_lowercase()))
            .is_some()
    };
    let expected = [
        ("POST", "/auth/login"),
        ("POST", "/auth/logout"),
        ("GET", "/me"),
        ("GET", "/users"),
        ("POST", "/users"),
        ("PATCH", "/users/{id}"),
        ("DELETE", "/users/{id}"),
        ("GET", "/patients"),
        ("POST", "/patients"),
        ("GET", "/patients/{id}"),
        ("PATCH", "/patients/{id}"),
        ("DELETE", "/patients/{id}"),
        ("GET", "/patients/{id}/sessions"),
        ("GET", "/trajectories"),
        ("GET", "/trajectories/{name}/preview"),
        ("GET", "/controllers"),
        ("POST", "/controllers/check"),
        ("GET", "/sessions"),
        ("POST", "/sessions"),
        ("GET", "/sessions/{id}"),
        ("PATCH", "/sessions/{id}"),
        ("DELETE", "/sessions/{id}"),
        ("POST", "/sessions/{id}/start"),
        ("POST", "/sessions/{id}/stop"),
        ("GET", "/sessions/{id}/samples.csv"),
        ("GET", "/device"),
        ("POST", "/estop"),
        ("POST", "/device/reset"),
        ("GET", "/healthz"),
    ];
    for (method, path) in expected {
        assert!(
            has(method, path),
            "{method} {path} is not in the OpenAPI document"
        );
    }
    // Every "METHOD /path" docs/api.md names (the WebSocket aside, which OpenAPI cannot show).
    let md = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/api.md"))
        .expect("docs/api.md");
    let mut named = 0;
    for method in ["GET", "POST", "PATCH", "DELETE"] {
        for (at, _) in md.match_indices(&format!("{method} /")) {
            let rest = &md[at + method.len() + 1..];
            let end = rest
                .find(|c: char| "`?,;)".contains(c) || c.is_whitespace())
                .unwrap_or(rest.len());
            let path = rest[..end]
                .trim_end_matches(['.', ':'])
                .trim_start_matches("/api/v1");
            assert!(
                has(method, path),
                "docs/api.md names {method} {path}; OpenAPI lacks it"
            );
            named += 1;
        }
    }
    assert!(named >= 10, "found only {named} routes in docs/api.md");
    // The browsable copy is served too.
    let ui = app.request("GET", "/api/v1/docs/", &[], Vec::new());
    assert_eq!(ui.status, 200);
    assert!(ui.content_type.starts_with("text/html"), "{ui:?}");
}

/// A role that may not act is told so whatever the body holds: the 403 comes before the body is
/// parsed, so no field error tells it what a valid request would look like.
#[test]
fn a_refusal_by_role_comes_before_any_look_at_the_body() {
    let app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P-001");
    let session = app.schedule(&admin, patient, 5.0);
    let res = app.user("rex", "researcher");
    let sched = app.user("sid", "scheduler");
    let ther = app.user("tia", "therapist");
    let bad = json!({"code": 7, "no_such_field": true});
    for (who, token, method, path) in [
        ("researcher", &res, "POST", "/patients".to_owned()),
        ("researcher", &res, "PATCH", format!("/patients/{patient}")),
        ("researcher", &res, "POST", "/sessions".to_owned()),
        ("researcher", &res, "PATCH", format!("/sessions/{session}")),
        ("researcher", &res, "POST", "/users".to_owned()),
        ("scheduler", &sched, "POST", "/compare".to_owned()),
        ("therapist", &ther, "POST", "/compare".to_owned()),
        ("therapist", &ther, "POST", "/users".to_owned()),
    ] {
        let d = app.send(method, &path, Some(token), &bad).problem(403);
        assert!(
            d.starts_with(&format!("a {who} may not ")),
            "{method} {path}: {d}"
        );
        // Not even JSON: still the 403.
        let r = app.send_raw(
            method,
            &path,
            Some(token),
            "application/json",
            b"{oops".to_vec(),
        );
        assert_eq!(r.status, 403, "{method} {path}: {}", r.text);
    }
    // Nothing changed.
    let p = app
        .get(&format!("/patients/{patient}"), Some(&admin))
        .expect(200);
    assert_eq!(p["code"], "P-001");
    assert_eq!(
        app.get("/users", Some(&admin))
            .expect(200)
            .as_array()
            .map(Vec::len),
        Some(4)
    );
}
