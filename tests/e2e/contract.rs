//! The API keeps its word: search matches what it says (issue 11, `q=%` and `q=_`), and a
//! session is refused when it contradicts itself (issue 11, defect 10).

use crate::app::{example_patient, spawn_app};
use serde_json::Value;

/// The codes of a page of patients, in order.
fn codes(page: &Value) -> Vec<String> {
    page["items"]
        .as_array()
        .expect("items")
        .iter()
        .map(|p| p["code"].as_str().expect("code").to_owned())
        .collect()
}

#[test]
fn search_matches_percent_underscore_and_backslash_literally() {
    let app = spawn_app();
    let admin = app.admin();
    for code in ["A%B", "AxB", "A_B", "AyyB", r"A\B", "plain"] {
        app.patient(&admin, code);
    }
    // (query as sent, URL-encoded) -> the codes that contain it literally.
    for (q, want) in [
        ("%25", vec!["A%B"]),
        ("_", vec!["A_B"]),
        ("A%25B", vec!["A%B"]),
        ("A_B", vec!["A_B"]),
        ("%5C", vec![r"A\B"]),
        ("%25%25", vec![]),
        ("a", vec!["A%B", r"A\B", "A_B", "AxB", "AyyB", "plain"]),
    ] {
        let page = app
            .get(&format!("/patients?q={q}"), Some(&admin))
            .expect(200);
        assert_eq!(codes(&page), want, "q={q}");
        assert_eq!(page["total"], want.len(), "q={q}");
    }
    // Notes are searched the same way.
    let mut p = example_patient("N-1");
    p["notes"] = "50% of range".into();
    app.post("/patients", Some(&admin), &p).expect(201);
    let page = app.get("/patients?q=0%25%20of", Some(&admin)).expect(200);
    assert_eq!(codes(&page), vec!["N-1"]);
}

/// The example session with state-target bounds `fe` deg and `fe_v` deg/s on FE (AA 20 deg,
/// PS 40 deg, 60 deg/s: inside the example patient's range and above what group1 needs there).
/// 60 s, so group1 reaches its 17.6 deg peak.
fn state_bounded(patient: i64, fe: f64, fe_v: f64) -> Value {
    let mut s = crate::app::example_session(patient, 60.0);
    s["bounds"] = serde_json::json!({"target": "state",
        "theta_max_deg": {"FE": fe, "AA": 20, "PS": 40},
        "theta_v_max_deg_s": {"FE": fe_v, "AA": 60, "PS": 60}});
    s
}

#[test]
fn a_trajectory_beyond_its_own_state_bounds_is_422() {
    let app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P-001");
    let before = app.get("/sessions", Some(&admin)).expect(200);
    // group1 reaches 17.6 deg on FE (the patient allows 30) and moves FE at about 7.6 deg/s.
    let d = app
        .post(
            "/sessions",
            Some(&admin),
            &state_bounded(patient, 5.0, 60.0),
        )
        .problem(422);
    for w in ["17.6", "FE", "state bounds", "[-5, 5] deg"] {
        assert!(d.contains(w), "{d:?} does not mention {w:?}");
    }
    let d = app
        .post(
            "/sessions",
            Some(&admin),
            &state_bounded(patient, 25.0, 5.0),
        )
        .problem(422);
    for w in ["FE", "deg/s", "state bounds", "5 deg/s"] {
        assert!(d.contains(w), "{d:?} does not mention {w:?}");
    }
    // A hold at the bound itself is refused too: the constraint term is infinite there.
    let mut at = state_bounded(patient, 12.0, 60.0);
    at["trajectory"] = serde_json::json!({"kind": "hold", "theta_deg": [12, 0, 0]});
    let d = app.post("/sessions", Some(&admin), &at).problem(422);
    assert!(d.contains("12.00 deg on FE"), "{d}");
    assert_eq!(app.get("/sessions", Some(&admin)).expect(200), before);

    // Inside its bounds it is accepted, and error-target bounds of 5 deg do not limit θd.
    app.post(
        "/sessions",
        Some(&admin),
        &state_bounded(patient, 20.0, 60.0),
    )
    .expect(201);
    app.schedule(&admin, patient, 10.0);
}

#[test]
fn a_stored_session_beyond_its_own_state_bounds_does_not_start() {
    let mut app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P-001");
    let id = app
        .post(
            "/sessions",
            Some(&admin),
            &state_bounded(patient, 20.0, 60.0),
        )
        .expect(201)["id"]
        .as_i64()
        .unwrap();
    // As a server before this check would have stored it: θ̄ FE = 5 deg under group1.
    assert!(app.signal_and_wait(libc::SIGTERM));
    let db = app.db.clone();
    let n = crate::app::execute_on(
        &db,
        "UPDATE sessions SET bounds = json_set(bounds, '$.theta_max_deg.FE', 5.0) WHERE id = $1",
        "UPDATE sessions SET bounds = \
         jsonb_set(bounds::jsonb, '{theta_max_deg,FE}', '5.0')::text WHERE id = $1",
        id,
    );
    assert_eq!(n, 1);
    let app2 = crate::app::spawn_on(&db, &[]);
    let admin = app2.admin();
    let scheduled = app2
        .get(&format!("/sessions/{id}"), Some(&admin))
        .expect(200);
    assert_eq!(scheduled["bounds"]["theta_max_deg"]["FE"], 5.0);
    let d = app2
        .post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .problem(409);
    for w in ["own bounds", "17.6", "FE", "[-5, 5] deg"] {
        assert!(d.contains(w), "{d:?} does not mention {w:?}");
    }
    assert_eq!(
        app2.get(&format!("/sessions/{id}"), Some(&admin))
            .expect(200),
        scheduled
    );
    assert_eq!(
        app2.get("/device", Some(&admin)).expect(200)["state"],
        "idle"
    );
}
