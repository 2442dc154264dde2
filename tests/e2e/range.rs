//! Issue 13, part 1: the asymmetric safe range. A patient's range is `[min, max]` per joint
//! (`theta_max_deg` stays as shorthand for `[−θ̄, θ̄]`), there is no default range, every
//! change is in the range history, and the records of the previous schema are converted.

use crate::app::{App, example_session, spawn_app, spawn_on};
use serde_json::{Value, json};

/// A patient body with this range (deg) and 60 deg/s on every joint.
fn ranged(code: &str, range: Value) -> Value {
    json!({"code": code, "side": "left", "limits": {"range_deg": range,
           "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}})
}

/// FE [-20, 2]: open to flexion, where group 1 goes (FE = −16 g(t) ≤ 0), closed to extension.
fn flexion_only() -> Value {
    json!({"FE": [-20, 2], "AA": [-15, 25], "PS": [-40, 30]})
}

fn create(app: &App, token: &str, body: &Value) -> Value {
    app.post("/patients", Some(token), body).expect(201)
}

#[track_caller]
fn mentions(detail: &str, words: &[&str]) {
    for w in words {
        assert!(detail.contains(w), "{detail:?} does not mention {w:?}");
    }
}

#[test]
fn an_asymmetric_range_is_kept_and_checked_against_each_end() {
    let app = spawn_app();
    let admin = app.admin();
    let p = create(&app, &admin, &ranged("P-101", flexion_only()));
    assert_eq!(p["side"], "left");
    assert_eq!(p["limits"]["range_deg"]["FE"], json!([-20.0, 2.0]));
    assert!(p["limits"].get("theta_max_deg").is_none(), "{p}");
    let id = p["id"].as_i64().unwrap();
    // Group 1 fits [-20, 2] on FE: it is scheduled, and runs to the end under the supervisor's
    // asymmetric range.
    let s = app
        .post("/sessions", Some(&admin), &example_session(id, 5.0))
        .expect(201);
    let sid = s["id"].as_i64().unwrap();
    app.post(
        &format!("/sessions/{sid}/start"),
        Some(&admin),
        &Value::Null,
    )
    .expect(200);
    let done = app.wait_session(&admin, sid, |s| s["status"] != "running");
    assert_eq!(done["status"], "completed", "{done}");

    // The same trajectory under a range closed to flexion at -17 deg is refused, naming the end.
    let q = create(
        &app,
        &admin,
        &ranged(
            "P-102",
            json!({"FE": [-17, 30], "AA": [-15, 25], "PS": [-40, 30]}),
        ),
    )["id"]
        .as_i64()
        .unwrap();
    let d = app
        .post("/sessions", Some(&admin), &example_session(q, 60.0))
        .problem(422);
    mentions(&d, &["FE", "-17.", "[-17, 30] deg"]);

    // State bounds [−θ̄, θ̄] must lie inside the range: with AA [-15, 25], 16 deg is beyond the
    // radial end though inside the ulnar one.
    let mut s = example_session(id, 10.0);
    s["trajectory"] = json!({"kind": "hold", "theta_deg": [-5, 0, 0]});
    s["bounds"] = json!({"target": "state", "theta_max_deg": {"FE": 2, "AA": 16, "PS": 30},
                         "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}});
    let d = app.post("/sessions", Some(&admin), &s).problem(422);
    mentions(
        &d,
        &["bounds.theta_max_deg.AA", "[-16, 16]", "[-15, 25] deg"],
    );
    // ... and the trajectory inside its own state bounds: FE −5° is beyond θ̄ FE = 2°.
    s["bounds"]["theta_max_deg"]["AA"] = json!(15);
    let d = app.post("/sessions", Some(&admin), &s).problem(422);
    mentions(&d, &["-5.00 deg on FE", "state bounds"]);
    s["trajectory"] = json!({"kind": "hold", "theta_deg": [-1, 0, 0]});
    app.post("/sessions", Some(&admin), &s).expect(201);
}

#[test]
fn a_patient_without_a_range_cannot_be_given_a_session() {
    let app = spawn_app();
    let admin = app.admin();
    let p = create(&app, &admin, &json!({"code": "P-103"}));
    assert_eq!(p["limits"], Value::Null, "no default range: {p}");
    assert_eq!(p["side"], Value::Null);
    let id = p["id"].as_i64().unwrap();
    let d = app
        .post("/sessions", Some(&admin), &example_session(id, 10.0))
        .problem(422);
    mentions(&d, &["P-103", "no safe range"]);
    assert_eq!(
        app.get(&format!("/sessions?patient_id={id}"), Some(&admin))
            .expect(200)["total"],
        0
    );
    // Entering one opens the way.
    app.send(
        "PATCH",
        &format!("/patients/{id}"),
        Some(&admin),
        &json!({"limits": {"range_deg": flexion_only(),
                           "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}),
    )
    .expect(200);
    app.post("/sessions", Some(&admin), &example_session(id, 10.0))
        .expect(201);
}

#[test]
fn bad_ranges_are_422_and_change_nothing() {
    let app = spawn_app();
    let admin = app.admin();
    let id = create(&app, &admin, &ranged("P-104", flexion_only()))["id"]
        .as_i64()
        .unwrap();
    let before = app
        .get(&format!("/patients/{id}"), Some(&admin))
        .expect(200);
    let speeds = json!({"FE": 60, "AA": 60, "PS": 60});
    let range = |fe: Value| json!({"FE": fe, "AA": [-15, 25], "PS": [-40, 30]});
    let cases = [
        (
            json!({"range_deg": range(json!([10, -10])), "theta_v_max_deg_s": speeds}),
            &["limits.range_deg.FE", "min must be below max"][..],
        ),
        (
            json!({"range_deg": range(json!([5, 5])), "theta_v_max_deg_s": speeds}),
            &["limits.range_deg.FE", "min must be below max"][..],
        ),
        (
            json!({"range_deg": range(json!([-61, 10])), "theta_v_max_deg_s": speeds}),
            &["limits.range_deg.FE", "hardware", "[-60, 60]"][..],
        ),
        (
            json!({"range_deg": range(json!([-10])), "theta_v_max_deg_s": speeds}),
            &["range_deg"][..],
        ),
        (
            json!({"range_deg": range(json!([-10, 10])),
                   "theta_max_deg": {"FE": 10, "AA": 10, "PS": 10}, "theta_v_max_deg_s": speeds}),
            &["not both"][..],
        ),
        (
            json!({"theta_v_max_deg_s": speeds}),
            &["range_deg", "required"][..],
        ),
    ];
    for (limits, words) in cases {
        let d = app
            .send(
                "PATCH",
                &format!("/patients/{id}"),
                Some(&admin),
                &json!({"notes": "changed", "limits": limits}),
            )
            .problem(422);
        mentions(&d, words);
        let d = app
            .post(
                "/patients",
                Some(&admin),
                &json!({"code": "P-105", "limits": limits}),
            )
            .problem(422);
        mentions(&d, words);
    }
    let d = app
        .post(
            "/patients",
            Some(&admin),
            &json!({"code": "P-105", "side": "middle"}),
        )
        .problem(422);
    mentions(&d, &["side"]);
    assert_eq!(
        app.get(&format!("/patients/{id}"), Some(&admin))
            .expect(200),
        before
    );
    assert_eq!(
        app.get(&format!("/patients/{id}/range-history"), Some(&admin))
            .expect(200)
            .as_array()
            .unwrap()
            .len(),
        1,
        "a refused change leaves no history"
    );
    assert_eq!(
        app.get("/patients?q=P-105", Some(&admin)).expect(200)["total"],
        0
    );
}

#[test]
fn every_change_to_a_range_is_in_its_history_with_the_old_and_new_values() {
    let app = spawn_app();
    let admin = app.admin();
    let therapist = app.user("tess", "therapist");
    let p = create(&app, &admin, &ranged("P-106", flexion_only()));
    let id = p["id"].as_i64().unwrap();
    // Not the range: no entry.
    app.send(
        "PATCH",
        &format!("/patients/{id}"),
        Some(&therapist),
        &json!({"notes": "new notes", "side": "right"}),
    )
    .expect(200);
    // The same range again, as the symmetric shorthand would not give: no entry either.
    app.send(
        "PATCH",
        &format!("/patients/{id}"),
        Some(&therapist),
        &json!({"limits": p["limits"]}),
    )
    .expect(200);
    let changed = app
        .send(
            "PATCH",
            &format!("/patients/{id}"),
            Some(&therapist),
            &json!({"limits": {"theta_max_deg": {"FE": 25, "AA": 15, "PS": 35},
                               "theta_v_max_deg_s": {"FE": 40, "AA": 40, "PS": 40}}}),
        )
        .expect(200);
    assert_eq!(changed["limits"]["range_deg"]["FE"], json!([-25.0, 25.0]));
    assert_eq!(changed["side"], "right");
    let h = app
        .get(&format!("/patients/{id}/range-history"), Some(&therapist))
        .expect(200);
    let h = h.as_array().unwrap();
    assert_eq!(h.len(), 2, "{h:?}");
    assert_eq!(h[0]["source"], "entered");
    assert_eq!(h[0]["old"], Value::Null);
    assert_eq!(h[0]["new"], p["limits"]);
    let tess = app.get("/me", Some(&therapist)).expect(200)["id"].clone();
    assert_eq!(h[1]["user_id"], tess);
    assert_eq!(h[1]["old"], p["limits"]);
    assert_eq!(h[1]["new"], changed["limits"]);
    let log = app.get("/audit?limit=500", Some(&admin)).expect(200);
    let ranges: Vec<&Value> = log
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["action"] == "range" && e["target"] == format!("patient:{id}"))
        .collect();
    assert_eq!(ranges.len(), 2, "{log}");
    app.get("/patients/999/range-history", Some(&admin))
        .problem(404);
}

/// A database made by the previous schema (migrations 0001 and 0002), with a patient in the
/// symmetric form and a scheduled session: the server converts the patient's range, records
/// it in the history, and the session still starts.
#[test]
fn the_range_migration_converts_the_records_of_the_previous_schema() {
    if crate::app::sqlite_only("the_range_migration_converts_the_records_of_the_previous_schema") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("old.db");
    tokio::runtime::Runtime::new().unwrap().block_on(async {
        use sqlx::Connection;
        let old = tempfile::tempdir().unwrap();
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../migrations/sqlite");
        for f in ["0001_init.sql", "0002_user_removal.sql"] {
            std::fs::copy(root.join(f), old.path().join(f)).unwrap();
        }
        let opts = sqlx::sqlite::SqliteConnectOptions::new()
            .filename(&db)
            .create_if_missing(true);
        let mut c = sqlx::SqliteConnection::connect_with(&opts).await.unwrap();
        sqlx::migrate::Migrator::new(old.path())
            .await
            .unwrap()
            .run(&mut c)
            .await
            .unwrap();
        sqlx::query(
            "INSERT INTO patients (id, code, notes, limits, created_at, updated_at) VALUES \
             (1, 'P-OLD', 'from the first schema', \
              '{\"theta_max_deg\":{\"FE\":30.0,\"AA\":20.0,\"PS\":40.0},\
                \"theta_v_max_deg_s\":{\"FE\":60.0,\"AA\":60.0,\"PS\":60.0}}', \
              '2026-12-01T10:00:00.000Z', '2026-12-01T10:00:00.000Z')",
        )
        .execute(&mut c)
        .await
        .unwrap();
        sqlx::query(
            "INSERT INTO sessions (id, patient_id, trajectory, controller, params, duration_s, \
             bounds, scheduled_for, status, created_at) VALUES (1, 1, '\"group1\"', 'pid', \
             'null', 2.0, '{\"target\":\"error\",\"theta_max_deg\":{\"FE\":5,\"AA\":5,\"PS\":5},\
             \"theta_v_max_deg_s\":{\"FE\":10,\"AA\":10,\"PS\":10}}', \
             '2026-12-01T11:00:00.000Z', 'scheduled', '2026-12-01T10:00:00.000Z')",
        )
        .execute(&mut c)
        .await
        .unwrap();
        c.close().await.unwrap();
    });
    let app = spawn_on(&db, &[]);
    let admin = app.admin();
    let p = app.get("/patients/1", Some(&admin)).expect(200);
    assert_eq!(
        p["limits"],
        json!({"range_deg": {"FE": [-30.0, 30.0], "AA": [-20.0, 20.0], "PS": [-40.0, 40.0]},
               "theta_v_max_deg_s": {"FE": 60.0, "AA": 60.0, "PS": 60.0}})
    );
    assert_eq!(p["side"], Value::Null);
    assert_eq!(p["notes"], "from the first schema");
    let h = app
        .get("/patients/1/range-history", Some(&admin))
        .expect(200);
    assert_eq!(h.as_array().unwrap().len(), 1, "{h}");
    assert_eq!(h[0]["source"], "migration");
    assert_eq!(h[0]["old"], Value::Null);
    assert_eq!(h[0]["new"], p["limits"]);
    app.post("/sessions/1/start", Some(&admin), &Value::Null)
        .expect(200);
    let done = app.wait_session(&admin, 1, |s| s["status"] != "running");
    assert_eq!(done["status"], "completed", "{done}");
}
