//! User management by an admin: a new role or password takes effect at once and signs the user
//! out everywhere; a removed user cannot sign in and is not listed, while their history stays;
//! every refusal is a 4xx problem that changes nothing.

use crate::app::{ADMIN_PASSWORD, App, example_patient, spawn_app};
use crate::auth::with_cookie;
use serde_json::{Value, json};

/// Everything a refused request could have changed: users, the audit log, patients, sessions.
fn state(app: &App, admin: &str) -> Value {
    json!({
        "users": app.get("/users", Some(admin)).expect(200),
        "audit": app.get("/audit?limit=1000", Some(admin)).expect(200),
        "patients": app.get("/patients?limit=500", Some(admin)).expect(200),
        "sessions": app.get("/sessions?limit=500", Some(admin)).expect(200),
    })
}

/// The id of the listed user `name`.
fn id_of(app: &App, admin: &str, name: &str) -> i64 {
    let users = app.get("/users", Some(admin)).expect(200);
    users
        .as_array()
        .expect("a list")
        .iter()
        .find(|u| u["username"] == name)
        .unwrap_or_else(|| panic!("{name} is not listed: {users}"))["id"]
        .as_i64()
        .expect("id")
}

/// Log in, returning the token and the `carpal_session=...` cookie pair.
fn login_with_cookie(app: &App, name: &str, password: &str) -> (String, String) {
    let r = app.post(
        "/auth/login",
        None,
        &json!({"username": name, "password": password}),
    );
    let token = r.expect(200)["token"].as_str().expect("token").to_owned();
    let cookie = r.cookie.expect("Set-Cookie");
    (token, cookie.split(';').next().unwrap().trim().to_owned())
}

/// The newest audit entry with `action`.
fn last_audit(app: &App, admin: &str, action: &str) -> Value {
    let log = app.get("/audit?limit=1000", Some(admin)).expect(200);
    log.as_array()
        .expect("a list")
        .iter()
        .find(|e| e["action"] == action)
        .unwrap_or_else(|| panic!("no {action} in {log}"))
        .clone()
}

fn patch_user(app: &App, token: &str, id: i64, body: &Value) -> crate::app::Reply {
    app.send("PATCH", &format!("/users/{id}"), Some(token), body)
}

fn remove(app: &App, token: &str, id: i64) -> crate::app::Reply {
    app.send("DELETE", &format!("/users/{id}"), Some(token), &Value::Null)
}

#[test]
fn a_new_role_takes_effect_and_ends_the_users_sessions() {
    let app = spawn_app();
    let admin = app.admin();
    app.user("tom", "therapist");
    let (tom_token, tom_cookie) = login_with_cookie(&app, "tom", "tom-password");
    let tom = id_of(&app, &admin, "tom");
    app.patient(&tom_token, "P-001");

    let u = patch_user(&app, &admin, tom, &json!({"role": "scheduler"})).expect(200);
    assert_eq!(
        u,
        json!({"id": tom, "username": "tom", "role": "scheduler"})
    );
    // Signed out everywhere: the bearer token and the browser's cookie.
    app.get("/me", Some(&tom_token)).problem(401);
    with_cookie(&app, "GET", "/me", &tom_cookie).problem(401);
    // Signed in again, tom is a scheduler: no more patients, but scheduling.
    let tom_token = app.login("tom", "tom-password");
    assert_eq!(
        app.get("/me", Some(&tom_token)).expect(200)["role"],
        "scheduler"
    );
    let d = app
        .post("/patients", Some(&tom_token), &example_patient("P-002"))
        .problem(403);
    assert!(d.contains("scheduler"), "{d}");
    let e = last_audit(&app, &admin, "change-role");
    assert_eq!(e["target"], "user:tom");
    assert_eq!(e["detail"], "therapist -> scheduler");
    assert_eq!(e["user_id"], id_of(&app, &admin, "admin"));

    // A demoted admin keeps no admin power in an open browser.
    app.user("ada", "admin");
    let (ada_token, ada_cookie) = login_with_cookie(&app, "ada", "ada-password");
    let ada = id_of(&app, &admin, "ada");
    with_cookie(&app, "GET", "/users", &ada_cookie).expect(200);
    patch_user(&app, &admin, ada, &json!({"role": "researcher"})).expect(200);
    with_cookie(&app, "GET", "/users", &ada_cookie).problem(401);
    app.get("/users", Some(&ada_token)).problem(401);
    let ada_token = app.login("ada", "ada-password");
    let d = app.get("/users", Some(&ada_token)).problem(403);
    assert!(d.contains("researcher"), "{d}");
    // And promoted again, she manages users.
    patch_user(&app, &admin, ada, &json!({"role": "admin"})).expect(200);
    let ada_token = app.login("ada", "ada-password");
    app.get("/users", Some(&ada_token)).expect(200);
    // The admin who made the changes is still signed in.
    assert_eq!(
        app.get("/me", Some(&admin)).expect(200)["username"],
        "admin"
    );
}

#[test]
fn a_new_password_replaces_the_old_one() {
    let app = spawn_app();
    let admin = app.admin();
    let pat_token = app.user("pat", "therapist");
    let pat = id_of(&app, &admin, "pat");
    let u = patch_user(&app, &admin, pat, &json!({"password": "brand-new-pw"})).expect(200);
    assert_eq!(u["role"], "therapist");
    app.get("/me", Some(&pat_token)).problem(401);
    app.post(
        "/auth/login",
        None,
        &json!({"username": "pat", "password": "pat-password"}),
    )
    .problem(401);
    let t = app.login("pat", "brand-new-pw");
    assert_eq!(app.get("/me", Some(&t)).expect(200)["username"], "pat");
    let e = last_audit(&app, &admin, "reset-password");
    assert_eq!(e["target"], "user:pat");
    assert!(e["detail"].is_null(), "no password in the log: {e}");

    // Both at once: two entries, one sign-out.
    patch_user(
        &app,
        &admin,
        pat,
        &json!({"role": "researcher", "password": "third-password"}),
    )
    .expect(200);
    app.get("/me", Some(&t)).problem(401);
    let t = app.login("pat", "third-password");
    assert_eq!(app.get("/me", Some(&t)).expect(200)["role"], "researcher");
    assert_eq!(
        last_audit(&app, &admin, "change-role")["detail"],
        "therapist -> researcher"
    );

    // An admin may set their own password, with their current one; it signs them out too.
    let me = id_of(&app, &admin, "admin");
    let r = patch_user(&app, &admin, me, &json!({"password": "admin-password-2"}));
    r.problem(422);
    assert_eq!(r.json()["field"], "current_password");
    let wrong = json!({"password": "admin-password-2", "current_password": "not-it-at-all"});
    patch_user(&app, &admin, me, &wrong).problem(403);
    app.get("/me", Some(&admin)).expect(200);
    let right = json!({"password": "admin-password-2", "current_password": ADMIN_PASSWORD});
    patch_user(&app, &admin, me, &right).expect(200);
    app.get("/me", Some(&admin)).problem(401);
    let admin = app.login("admin", "admin-password-2");
    app.get("/users", Some(&admin)).expect(200);
}

#[test]
fn a_removed_user_cannot_sign_in_and_their_history_stays() {
    let app = spawn_app();
    let admin = app.admin();
    let tess_token = app.user("tess", "therapist");
    let tess = id_of(&app, &admin, "tess");
    let patient = app.patient(&tess_token, "P-001");
    let done = app.schedule(&tess_token, patient, 1.0);
    app.post(
        &format!("/sessions/{done}/start"),
        Some(&tess_token),
        &Value::Null,
    )
    .expect(200);
    app.wait_session(&tess_token, done, |s| s["status"] == "completed");
    let waiting = app.schedule(&tess_token, patient, 10.0);
    let session_before = app
        .get(&format!("/sessions/{done}"), Some(&admin))
        .expect(200);
    let audit_before = app.get("/audit?limit=1000", Some(&admin)).expect(200);

    let r = remove(&app, &admin, tess);
    assert_eq!(r.status, 204, "{}", r.text);
    // Not listed, signed out, cannot sign in (the same answer as a wrong password).
    let users = app.get("/users", Some(&admin)).expect(200);
    assert!(
        users
            .as_array()
            .unwrap()
            .iter()
            .all(|u| u["username"] != "tess"),
        "{users}"
    );
    app.get("/me", Some(&tess_token)).problem(401);
    let d = app
        .post(
            "/auth/login",
            None,
            &json!({"username": "tess", "password": "tess-password"}),
        )
        .problem(401);
    assert!(d.contains("sign in"), "{d}");
    // Their history stays: the sessions they scheduled and ran, and every audit entry.
    let session_after = app
        .get(&format!("/sessions/{done}"), Some(&admin))
        .expect(200);
    assert_eq!(session_after, session_before);
    assert_eq!(session_after["created_by"], tess);
    assert_eq!(session_after["status"], "completed");
    let w = app
        .get(&format!("/sessions/{waiting}"), Some(&admin))
        .expect(200);
    assert_eq!(w["status"], "scheduled");
    let audit_after = app.get("/audit?limit=1000", Some(&admin)).expect(200);
    let audit_after = audit_after.as_array().unwrap();
    // Every earlier entry is still there, unchanged (newer ones come first).
    assert!(
        audit_after.ends_with(audit_before.as_array().unwrap()),
        "{audit_after:?}"
    );
    assert!(
        audit_after
            .iter()
            .any(|e| e["user_id"] == tess && e["action"] == "start"),
        "tess's start is still logged"
    );
    let e = last_audit(&app, &admin, "remove-user");
    assert_eq!(e["target"], "user:tess");
    assert_eq!(e["detail"], "therapist");
    // Gone for the API too, and the name stays taken.
    remove(&app, &admin, tess).problem(404);
    patch_user(&app, &admin, tess, &json!({"role": "admin"})).problem(404);
    let d = app
        .post(
            "/users",
            Some(&admin),
            &json!({"username": "tess", "password": "tess-password", "role": "therapist"}),
        )
        .problem(409);
    assert!(d.contains("taken") && d.contains("removed"), "{d}");
}

#[test]
fn refused_changes_change_nothing() {
    let app = spawn_app();
    let admin = app.admin();
    let me = id_of(&app, &admin, "admin");
    let tom_token = app.user("tom", "therapist");
    let tom = id_of(&app, &admin, "tom");
    let other_admin = app.user("ada", "admin");
    let before = state(&app, &admin);

    // 404: an unknown id.
    for r in [
        patch_user(&app, &admin, 999, &json!({"role": "scheduler"})),
        remove(&app, &admin, 999),
    ] {
        assert!(r.problem(404).contains("no user 999"), "{}", r.text);
    }
    // 422: naming the field.
    for (body, field) in [
        (json!({"role": "boss"}), "role"),
        (json!({"role": "Admin"}), "role"),
        (json!({"password": "1234567"}), "password"),
        (json!({"role": "admin", "password": "short"}), "password"),
        (json!({}), "role"),
        (json!({"role": null, "password": null}), "password"),
        (json!({"username": "thomas"}), "username"),
        (json!({"role": "admin", "enabled": false}), "enabled"),
    ] {
        let d = patch_user(&app, &admin, tom, &body).problem(422);
        assert!(d.contains(field), "{body}: {d}");
    }
    // 409: demoting or removing yourself (another admin must).
    for r in [
        patch_user(&app, &admin, me, &json!({"role": "therapist"})),
        patch_user(
            &app,
            &admin,
            me,
            &json!({"role": "therapist", "password": "admin-password-9"}),
        ),
        remove(&app, &admin, me),
    ] {
        let d = r.problem(409);
        assert!(d.contains("yourself") || d.contains("your own"), "{d}");
    }
    // 403: not an admin (before the body is looked at), 401: not signed in.
    for (method, body) in [
        ("PATCH", json!({"role": "admin"})),
        ("PATCH", json!({"no_such_field": 1})),
        ("DELETE", Value::Null),
    ] {
        let d = app
            .send(method, &format!("/users/{tom}"), Some(&tom_token), &body)
            .problem(403);
        assert!(
            d.contains("a therapist may not")
                && (d.contains("change users") || d.contains("remove users")),
            "{d}"
        );
        app.send(method, &format!("/users/{me}"), None, &body)
            .problem(401);
    }
    assert_eq!(state(&app, &admin), before);
    // Nobody was signed out.
    app.get("/me", Some(&tom_token)).expect(200);
    app.get("/users", Some(&other_admin)).expect(200);
    app.login("admin", ADMIN_PASSWORD);
    // Asking for the role a user has is no change: 200, nothing logged, still signed in.
    let u = patch_user(&app, &admin, tom, &json!({"role": "therapist"})).expect(200);
    assert_eq!(u["role"], "therapist");
    app.get("/me", Some(&tom_token)).expect(200);
}

/// Two admins demoting (or removing) each other at the same moment, as the only admins: the
/// guard inside the statement lets exactly one through, so an admin is always left. (Whether
/// the two requests really overlap is up to the scheduler; the store's unit tests check the
/// guard deterministically.)
#[test]
fn two_admins_cannot_demote_or_remove_each_other_at_once() {
    let app = spawn_app();
    for round in 0..6 {
        let (a, b) = (format!("a{round}"), format!("b{round}"));
        let ta = app.user(&a, "admin");
        let tb = app.user(&b, "admin");
        let admin = app.admin();
        let (ia, ib) = (id_of(&app, &admin, &a), id_of(&app, &admin, &b));
        let first = id_of(&app, &admin, "admin");
        // The first admin steps aside: a and b are the only admins.
        patch_user(&app, &ta, first, &json!({"role": "researcher"})).expect(200);
        let (method, body) = if round % 2 == 0 {
            ("PATCH", json!({"role": "therapist"}))
        } else {
            ("DELETE", Value::Null)
        };
        let statuses = std::thread::scope(|s| {
            let h1 = s.spawn(|| {
                app.send(method, &format!("/users/{ib}"), Some(&ta), &body)
                    .status
            });
            let h2 = s.spawn(|| {
                app.send(method, &format!("/users/{ia}"), Some(&tb), &body)
                    .status
            });
            [h1.join().unwrap(), h2.join().unwrap()]
        });
        let ok = statuses.iter().filter(|&&s| s == 200 || s == 204).count();
        assert_eq!(ok, 1, "round {round}: {statuses:?}");
        // The other was refused as the last admin (409) or was signed out already (401).
        assert!(
            statuses.iter().all(|s| [200, 204, 401, 409].contains(s)),
            "round {round}: {statuses:?}"
        );
        let (survivor, survivor_id) = if app.get("/me", Some(&ta)).status == 200 {
            (&ta, ia)
        } else {
            (&tb, ib)
        };
        let users = app.get("/users", Some(survivor)).expect(200);
        let admins: Vec<&Value> = users
            .as_array()
            .unwrap()
            .iter()
            .filter(|u| u["role"] == "admin")
            .collect();
        assert_eq!(admins.len(), 1, "round {round}: {users}");
        assert_eq!(admins[0]["id"], survivor_id);
        // Back to one first admin for the next round.
        patch_user(&app, survivor, first, &json!({"role": "admin"})).expect(200);
        let admin = app.admin();
        remove(&app, &admin, survivor_id).expect(204);
    }
}
