//! Bad input gets a 4xx problem document that names the problem, and changes nothing.

use crate::app::{App, example_patient, example_session, spawn_app};
use serde_json::{Value, json};

/// Everything a refused request could have changed: patients, sessions, users, the device.
fn snapshot(app: &App, token: &str) -> Value {
    json!({
        "patients": app.get("/patients?limit=500", Some(token)).expect(200),
        "sessions": app.get("/sessions?limit=500", Some(token)).expect(200),
        "users": app.get("/users", Some(token)).expect(200),
        "device": app.get("/device", Some(token)).expect(200)["state"],
    })
}

/// A patient body with these limits.
fn patient_with(code: &str, theta: Value, theta_v: Value) -> Value {
    json!({"code": code, "limits": {"theta_max_deg": theta, "theta_v_max_deg_s": theta_v}})
}

/// A patient body with this FE range (deg) and FE speed limit (deg/s).
fn patient_fe(code: &str, fe: f64, fe_v: f64) -> Value {
    patient_with(
        code,
        json!({"FE": fe, "AA": 20, "PS": 40}),
        json!({"FE": fe_v, "AA": 60, "PS": 60}),
    )
}

/// The example session with one top-level field replaced.
fn session_with(patient: i64, field: &str, value: Value) -> Value {
    let mut s = example_session(patient, 10.0);
    s[field] = value;
    s
}

/// Assert that `detail` mentions every one of `words`.
#[track_caller]
fn names(detail: &str, words: &[&str]) {
    for w in words {
        assert!(detail.contains(w), "{detail:?} does not mention {w:?}");
    }
}

/// A server with the admin's token and one example patient.
fn setup() -> (App, String, i64) {
    let app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P-001");
    (app, admin, patient)
}

#[test]
fn malformed_json_is_400() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    let json = "application/json";
    let cases: &[(&str, String, &[u8])] = &[
        ("POST", "/patients".into(), br#"{"code": "P-002", "#),
        ("POST", "/patients".into(), b"{code: 'P-002'}"),
        // A wrong field before the syntax error: still not JSON.
        ("POST", "/patients".into(), br#"{"code": 5, "limits": "#),
        ("POST", "/patients".into(), b""),
        (
            "POST",
            "/patients".into(),
            br#"{"code": "P-002", "limits": {}} and more"#,
        ),
        ("POST", "/sessions".into(), br#"{"patient_id": 1,,}"#),
        ("PATCH", format!("/patients/{patient}"), br#"{"notes": "x"#),
        ("POST", "/auth/login".into(), br#"{"username": "admin""#),
    ];
    for (method, path, body) in cases {
        let r = app.send_raw(method, path, Some(&admin), json, body.to_vec());
        let detail = r.problem(400);
        names(&detail, &["not valid JSON"]);
        assert_eq!(r.json()["type"], "urn:carpal:problem:malformed", "{path}");
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn unknown_fields_are_422() {
    let (app, admin, patient) = setup();
    let session = app.schedule(&admin, patient, 10.0);
    let before = snapshot(&app, &admin);

    let mut p = example_patient("P-002");
    p["colour"] = json!("blue");
    let d = app.post("/patients", Some(&admin), &p).problem(422);
    names(&d, &["unknown field `colour`"]);

    let mut p = example_patient("P-002");
    p["limits"]["theta_max_deg"]["XX"] = json!(5);
    let d = app.post("/patients", Some(&admin), &p).problem(422);
    names(&d, &["unknown field `XX`"]);

    let d = app
        .post(
            "/sessions",
            Some(&admin),
            &session_with(patient, "speed", json!(2)),
        )
        .problem(422);
    names(&d, &["unknown field `speed`"]);

    let mut s = example_session(patient, 10.0);
    s["bounds"]["margin"] = json!(1);
    let d = app.post("/sessions", Some(&admin), &s).problem(422);
    names(&d, &["unknown field `margin`"]);

    // Inside a trajectory object too.
    for t in [
        json!({"kind": "hold", "theta_deg": [1, 0, 0], "extra": 1}),
        json!({"kind": "group1", "speed": 100}),
        json!({"kind": "min-jerk", "waypoints": [{"t_s": 1, "theta_deg": [0, 0, 0], "v": 1}]}),
    ] {
        let d = app
            .post(
                "/sessions",
                Some(&admin),
                &session_with(patient, "trajectory", t),
            )
            .problem(422);
        names(&d, &["unknown field"]);
    }
    // And in the controller's parameters.
    let mut s = session_with(patient, "controller", json!("pid"));
    s["params"] = json!({"kp": [1, 1, 1], "ki": [1, 1, 1], "kd": [0, 0, 0], "kx": [1, 1, 1]});
    let d = app.post("/sessions", Some(&admin), &s).problem(422);
    names(&d, &["unknown field `kx`"]);

    let d = app
        .send(
            "PATCH",
            &format!("/patients/{patient}"),
            Some(&admin),
            &json!({"notes": "x", "name": "Jane Doe"}),
        )
        .problem(422);
    names(&d, &["unknown field `name`"]);
    let d = app
        .send(
            "PATCH",
            &format!("/sessions/{session}"),
            Some(&admin),
            &json!({"scheduled_for": "2030-01-13T10:00:00Z", "duration_s": 5}),
        )
        .problem(422);
    names(&d, &["unknown field `duration_s`"]);
    let d = app
        .post(
            "/users",
            Some(&admin),
            &json!({"username": "u1", "password": "long-enough", "role": "therapist", "x": 1}),
        )
        .problem(422);
    names(&d, &["unknown field `x`"]);

    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn wrong_types_are_422() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);

    let mut p = example_patient("P-002");
    p["code"] = json!(7);
    names(
        &app.post("/patients", Some(&admin), &p).problem(422),
        &["invalid type", "expected a string"],
    );
    let mut p = example_patient("P-002");
    p["limits"]["theta_max_deg"]["FE"] = json!("30");
    names(
        &app.post("/patients", Some(&admin), &p).problem(422),
        &["invalid type", "f64"],
    );
    let p = patient_with("P-002", json!({"FE": 30, "AA": 20}), json!({}));
    names(
        &app.post("/patients", Some(&admin), &p).problem(422),
        &["missing field `PS`"],
    );
    for body in [json!([]), json!("P-002"), json!(42)] {
        app.post("/patients", Some(&admin), &body).problem(422);
    }
    names(
        &app.send_raw(
            "POST",
            "/patients",
            Some(&admin),
            "application/json",
            b"null".to_vec(),
        )
        .problem(422),
        &["invalid type: null"],
    );

    let cases = [
        ("patient_id", json!("1"), "expected i64"),
        ("patient_id", json!(1.5), "expected i64"),
        ("duration_s", json!("60"), "expected f64"),
        ("controller", json!(3), "expected a string"),
        ("bounds", json!("paper"), "invalid type"),
        ("scheduled_for", json!(20261212), "expected a string"),
        (
            "trajectory",
            json!(7),
            "trajectory must be a name or a trajectory object",
        ),
    ];
    for (field, value, why) in cases {
        let d = app
            .post(
                "/sessions",
                Some(&admin),
                &session_with(patient, field, value),
            )
            .problem(422);
        names(&d, &[why]);
    }
    let mut s = example_session(patient, 10.0);
    s["bounds"]["target"] = json!("sideways");
    names(
        &app.post("/sessions", Some(&admin), &s).problem(422),
        &["unknown variant `sideways`"],
    );
    let mut s = session_with(patient, "controller", json!("pid"));
    s["params"] = json!({"kp": "x", "ki": [1, 1, 1], "kd": [0, 0, 0]});
    names(
        &app.post("/sessions", Some(&admin), &s).problem(422),
        &["bad params for pid"],
    );
    names(
        &app.send(
            "PATCH",
            &format!("/patients/{patient}"),
            Some(&admin),
            &json!({"notes": ["a", "b"]}),
        )
        .problem(422),
        &["invalid type"],
    );
    names(
        &app.post(
            "/users",
            Some(&admin),
            &json!({"username": "u1", "password": "long-enough", "role": "janitor"}),
        )
        .problem(422),
        &["unknown variant `janitor`"],
    );

    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn a_body_that_is_not_json_is_415() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    let body = example_patient("P-002").to_string().into_bytes();
    for ct in [
        "text/plain",
        "application/x-www-form-urlencoded",
        "multipart/form-data; boundary=x",
        "application/xml",
        "",
    ] {
        // Refused before the body is read: on a connection of its own (see send_closing).
        let r = app.send_closing("POST", "/patients", Some(&admin), Some(ct), body.clone());
        names(&r.problem(415), &["application/json"]);
    }
    // No Content-Type header at all.
    let r = app.send_closing("POST", "/patients", Some(&admin), None, body.clone());
    r.problem(415);
    let r = app.send_closing(
        "PATCH",
        &format!("/patients/{patient}"),
        Some(&admin),
        Some("text/plain"),
        br#"{"notes": "changed"}"#.to_vec(),
    );
    r.problem(415);
    let s = example_session(patient, 10.0).to_string().into_bytes();
    app.send_closing("POST", "/sessions", Some(&admin), Some("text/csv"), s)
        .problem(415);
    assert_eq!(snapshot(&app, &admin), before);

    // Media types are case-insensitive, and parameters are allowed.
    let r = app.send_raw(
        "POST",
        "/patients",
        Some(&admin),
        "Application/JSON; charset=UTF-8",
        body,
    );
    assert_eq!(r.expect(201)["code"], "P-002");
}

#[test]
fn numbers_too_large_for_a_double_are_422() {
    // JSON cannot carry NaN or infinity; 1e400 is the nearest a client can send. It is
    // well-formed JSON with a value out of range (serde_json refuses it rather than read it
    // as infinity).
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    let cases: Vec<(&str, String)> = vec![
        (
            "/patients",
            r#"{"code": "P-002", "limits": {"theta_max_deg": {"FE": 1e400, "AA": 20, "PS": 40},
                "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}"#
                .into(),
        ),
        (
            "/patients",
            r#"{"code": "P-002", "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                "theta_v_max_deg_s": {"FE": 60, "AA": -1e400, "PS": 60}}}"#
                .into(),
        ),
        (
            "/sessions",
            format!(
                r#"{{"patient_id": {patient}, "trajectory": "group1", "controller": "pid",
                "duration_s": 1e400, "bounds": {{"target": "error",
                "theta_max_deg": {{"FE": 5, "AA": 5, "PS": 5}},
                "theta_v_max_deg_s": {{"FE": 10, "AA": 10, "PS": 10}}}}}}"#
            ),
        ),
        (
            "/sessions",
            format!(
                r#"{{"patient_id": {patient}, "trajectory": "group1", "controller": "pid",
                "duration_s": 10, "bounds": {{"target": "state",
                "theta_max_deg": {{"FE": 1e999, "AA": 5, "PS": 5}},
                "theta_v_max_deg_s": {{"FE": 10, "AA": 10, "PS": 10}}}}}}"#
            ),
        ),
    ];
    for (path, body) in cases {
        let r = app.send_raw(
            "POST",
            path,
            Some(&admin),
            "application/json",
            body.into_bytes(),
        );
        names(&r.problem(422), &["number out of range"]);
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn negative_and_zero_bounds_are_422() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    let ok_v = json!({"FE": 60, "AA": 60, "PS": 60});
    let cases = [
        (
            patient_with(
                "P-002",
                json!({"FE": -30, "AA": 20, "PS": 40}),
                ok_v.clone(),
            ),
            "limits.theta_max_deg.FE",
        ),
        (
            patient_with("P-002", json!({"FE": 30, "AA": 0, "PS": 40}), ok_v.clone()),
            "limits.theta_max_deg.AA",
        ),
        (
            patient_with("P-002", json!({"FE": 30, "AA": 20, "PS": -0.0}), ok_v),
            "limits.theta_max_deg.PS",
        ),
        (
            patient_with(
                "P-002",
                json!({"FE": 30, "AA": 20, "PS": 40}),
                json!({"FE": 60, "AA": 60, "PS": -1}),
            ),
            "limits.theta_v_max_deg_s.PS",
        ),
    ];
    for (body, field) in cases {
        let d = app.post("/patients", Some(&admin), &body).problem(422);
        names(&d, &[field, "finite number > 0"]);
    }
    for (key, joint) in [("theta_max_deg", "FE"), ("theta_v_max_deg_s", "AA")] {
        for bad in [0.0, -5.0] {
            let mut s = example_session(patient, 10.0);
            s["bounds"][key][joint] = json!(bad);
            let d = app.post("/sessions", Some(&admin), &s).problem(422);
            names(&d, &[&format!("bounds.{key}.{joint}"), "> 0"]);
        }
    }
    // Editing a patient to a bad range changes none of it, not even the valid parts.
    let d = app
        .send(
            "PATCH",
            &format!("/patients/{patient}"),
            Some(&admin),
            &json!({"notes": "changed", "limits": {"theta_max_deg": {"FE": 0, "AA": 20, "PS": 40},
                    "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}),
        )
        .problem(422);
    names(&d, &["limits.theta_max_deg.FE"]);
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn bounds_beyond_the_hardware_are_422() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    // Hardware: 60 deg FE, 40 deg AA, 80 deg PS, 200 deg/s.
    let cases = [
        (
            patient_with(
                "P-002",
                json!({"FE": 60.5, "AA": 20, "PS": 40}),
                json!({"FE": 60, "AA": 60, "PS": 60}),
            ),
            &["limits.theta_max_deg.FE", "hardware", "60 deg"][..],
        ),
        (
            patient_with(
                "P-002",
                json!({"FE": 30, "AA": 41, "PS": 40}),
                json!({"FE": 60, "AA": 60, "PS": 60}),
            ),
            &["limits.theta_max_deg.AA", "40 deg"][..],
        ),
        (
            patient_with(
                "P-002",
                json!({"FE": 30, "AA": 20, "PS": 81}),
                json!({"FE": 60, "AA": 60, "PS": 60}),
            ),
            &["limits.theta_max_deg.PS", "80 deg"][..],
        ),
        (
            patient_with(
                "P-002",
                json!({"FE": 30, "AA": 20, "PS": 40}),
                json!({"FE": 201, "AA": 60, "PS": 60}),
            ),
            &["limits.theta_v_max_deg_s.FE", "200 deg/s"][..],
        ),
    ];
    for (body, words) in cases {
        names(
            &app.post("/patients", Some(&admin), &body).problem(422),
            words,
        );
    }
    let mut s = example_session(patient, 10.0);
    s["bounds"]["theta_max_deg"]["FE"] = json!(61);
    names(
        &app.post("/sessions", Some(&admin), &s).problem(422),
        &["bounds.theta_max_deg.FE", "hardware"],
    );
    let mut s = example_session(patient, 10.0);
    s["bounds"]["theta_v_max_deg_s"]["PS"] = json!(250);
    names(
        &app.post("/sessions", Some(&admin), &s).problem(422),
        &["bounds.theta_v_max_deg_s.PS", "hardware"],
    );
    names(
        &app.send(
            "PATCH",
            &format!("/patients/{patient}"),
            Some(&admin),
            &json!({"limits": {"theta_max_deg": {"FE": 70, "AA": 20, "PS": 40},
                    "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}),
        )
        .problem(422),
        &["limits.theta_max_deg.FE", "hardware"],
    );
    assert_eq!(snapshot(&app, &admin), before);

    // The hardware's limits themselves are allowed.
    let edge = patient_with(
        "P-002",
        json!({"FE": 60, "AA": 40, "PS": 80}),
        json!({"FE": 200, "AA": 200, "PS": 200}),
    );
    app.post("/patients", Some(&admin), &edge).expect(201);
}

#[test]
fn a_trajectory_beyond_the_patients_range_is_422() {
    let app = spawn_app();
    let admin = app.admin();
    // Group 1 reaches 17.6 deg FE and moves FE at about 7.6 deg/s at the start.
    let narrow = app
        .post("/patients", Some(&admin), &patient_fe("P-010", 10.0, 60.0))
        .expect(201)["id"]
        .as_i64()
        .unwrap();
    let slow = app
        .post("/patients", Some(&admin), &patient_fe("P-011", 30.0, 5.0))
        .expect(201)["id"]
        .as_i64()
        .unwrap();
    let before = snapshot(&app, &admin);

    let d = app
        .post("/sessions", Some(&admin), &example_session(narrow, 60.0))
        .problem(422);
    names(&d, &["FE", "17.6", "[-10, 10] deg"]);
    let d = app
        .post("/sessions", Some(&admin), &example_session(slow, 60.0))
        .problem(422);
    names(&d, &["FE", "deg/s", "5 deg/s"]);
    let hold = session_with(
        narrow,
        "trajectory",
        json!({"kind": "hold", "theta_deg": [12, 0, 0]}),
    );
    names(
        &app.post("/sessions", Some(&admin), &hold).problem(422),
        &["12.00 deg on FE"],
    );
    let hold_aa = session_with(
        narrow,
        "trajectory",
        json!({"kind": "hold", "theta_deg": [0, -25, 0]}),
    );
    names(
        &app.post("/sessions", Some(&admin), &hold_aa).problem(422),
        &["AA", "[-20, 20] deg"],
    );
    // Moves quicker than one control period fall between 1 kHz samples; they are still seen.
    for waypoints in [
        json!([{"t_s": 1.0002, "theta_deg": [0, 0, 0]}, {"t_s": 1.0004, "theta_deg": [25, 0, 0]},
               {"t_s": 1.0006, "theta_deg": [0, 0, 0]}]),
        json!([{"t_s": 1.0001, "theta_deg": [0, 0, 0]}, {"t_s": 1.0009, "theta_deg": [8, 0, 0]}]),
    ] {
        let s = session_with(
            narrow,
            "trajectory",
            json!({"kind": "min-jerk", "waypoints": waypoints}),
        );
        names(
            &app.post("/sessions", Some(&admin), &s).problem(422),
            &["FE"],
        );
    }
    assert_eq!(snapshot(&app, &admin), before);

    // The range of the patient at start time counts too: narrowing it after scheduling
    // makes the start a 409, and the session stays scheduled.
    let wide = app.patient(&admin, "P-012");
    let id = app.schedule(&admin, wide, 10.0);
    let narrowed = json!({"limits": {"theta_max_deg": {"FE": 10, "AA": 20, "PS": 40},
                          "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}});
    app.send(
        "PATCH",
        &format!("/patients/{wide}"),
        Some(&admin),
        &narrowed,
    )
    .expect(200);
    let scheduled = app
        .get(&format!("/sessions/{id}"), Some(&admin))
        .expect(200);
    let d = app
        .post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .problem(409);
    names(&d, &["safe range", "FE"]);
    assert_eq!(
        app.get(&format!("/sessions/{id}"), Some(&admin))
            .expect(200),
        scheduled
    );
    assert_eq!(
        app.get("/device", Some(&admin)).expect(200)["state"],
        "idle"
    );

    // Within the range, the same patient can be scheduled: the refusals were for the range.
    let ok = session_with(
        narrow,
        "trajectory",
        json!({"kind": "hold", "theta_deg": [9, 0, 0]}),
    );
    app.post("/sessions", Some(&admin), &ok).expect(201);
}

#[test]
fn state_bounds_beyond_the_patients_range_are_422() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    // The example patient: 30/20/40 deg, 60 deg/s.
    let state_bounds = |theta: Value, theta_v: Value| {
        let mut s = example_session(patient, 10.0);
        s["bounds"] = json!({"target": "state", "theta_max_deg": theta,
                             "theta_v_max_deg_s": theta_v});
        s
    };
    let s = state_bounds(
        json!({"FE": 35, "AA": 20, "PS": 40}),
        json!({"FE": 60, "AA": 60, "PS": 60}),
    );
    names(
        &app.post("/sessions", Some(&admin), &s).problem(422),
        &[
            "bounds.theta_max_deg.FE",
            "35",
            "patient's safe range",
            "[-30, 30] deg",
        ],
    );
    let s = state_bounds(
        json!({"FE": 30, "AA": 20, "PS": 40}),
        json!({"FE": 60, "AA": 60, "PS": 100}),
    );
    names(
        &app.post("/sessions", Some(&admin), &s).problem(422),
        &["bounds.theta_v_max_deg_s.PS", "60 deg/s"],
    );
    assert_eq!(snapshot(&app, &admin), before);

    // At the patient's range they are accepted.
    let s = state_bounds(
        json!({"FE": 30, "AA": 20, "PS": 40}),
        json!({"FE": 60, "AA": 60, "PS": 60}),
    );
    app.post("/sessions", Some(&admin), &s).expect(201);
}

#[test]
fn duration_out_of_range_is_422() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    for bad in [0.0, 0.999, -60.0, 1800.5, 1e9] {
        let d = app
            .post("/sessions", Some(&admin), &example_session(patient, bad))
            .problem(422);
        names(&d, &["duration_s", "1-1800"]);
    }
    assert_eq!(snapshot(&app, &admin), before);
    for good in [1.0, 1800.0] {
        let s = app
            .post("/sessions", Some(&admin), &example_session(patient, good))
            .expect(201);
        assert_eq!(s["duration_s"], good);
    }
}

#[test]
fn unknown_trajectories_and_controllers_are_422() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    let trajectories = [
        (json!("group9"), "unknown trajectory \"group9\""),
        (json!(""), "unknown trajectory"),
        (json!({"kind": "bogus"}), "unknown variant `bogus`"),
        (json!({"waypoints": []}), "bad trajectory object"),
        (
            json!({"kind": "min-jerk", "waypoints": []}),
            "at least one waypoint",
        ),
        (
            json!({"kind": "min-jerk", "waypoints": [{"t_s": 2, "theta_deg": [0, 0, 0]},
                                                     {"t_s": 1, "theta_deg": [5, 0, 0]}]}),
            "strictly increasing",
        ),
        (
            json!({"kind": "sine-sweep", "amplitude_deg": [5, 0, 0], "f0_hz": -1,
                   "f1_hz": 0.2, "duration_s": 10}),
            "f0_hz",
        ),
    ];
    for (t, why) in trajectories {
        let d = app
            .post(
                "/sessions",
                Some(&admin),
                &session_with(patient, "trajectory", t),
            )
            .problem(422);
        names(&d, &[why]);
    }
    let d = app
        .post(
            "/sessions",
            Some(&admin),
            &session_with(patient, "trajectory", json!("group9")),
        )
        .problem(422);
    names(&d, &["group1", "sweep"]);

    for c in ["nope", "PID", ""] {
        let d = app
            .post(
                "/sessions",
                Some(&admin),
                &session_with(patient, "controller", json!(c)),
            )
            .problem(422);
        names(&d, &["unknown controller", "dlfnn-ntsmc", "pid"]);
    }
    let mut s = session_with(patient, "controller", json!("pid"));
    s["params"] = json!({"kp": [-1, 1, 1], "ki": [1, 1, 1], "kd": [0, 0, 0]});
    names(
        &app.post("/sessions", Some(&admin), &s).problem(422),
        &["kp", "FE"],
    );
    // A catalogue preview of an unknown trajectory is a 404.
    names(
        &app.get("/trajectories/group9/preview", Some(&admin))
            .problem(404),
        &["group9"],
    );
    names(
        &app.post(
            "/controllers/check",
            Some(&admin),
            &json!({"controller": "nope"}),
        )
        .problem(422),
        &["unknown controller"],
    );
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn bad_scheduled_for_is_422() {
    let (app, admin, patient) = setup();
    let id = app.schedule(&admin, patient, 10.0);
    let before = snapshot(&app, &admin);
    for bad in [
        "tomorrow",
        "",
        "2026-13-01T10:00:00Z",
        "2026-12-32T10:00:00Z",
        "2026-12-12T25:00:00Z",
        "2026-12-12",
        "2026-12-12T10:00:00",
    ] {
        let d = app
            .post(
                "/sessions",
                Some(&admin),
                &session_with(patient, "scheduled_for", json!(bad)),
            )
            .problem(422);
        names(&d, &["scheduled_for", "RFC 3339"]);
        let d = app
            .send(
                "PATCH",
                &format!("/sessions/{id}"),
                Some(&admin),
                &json!({"scheduled_for": bad}),
            )
            .problem(422);
        names(&d, &["scheduled_for"]);
    }
    names(
        &app.send(
            "PATCH",
            &format!("/sessions/{id}"),
            Some(&admin),
            &json!({}),
        )
        .problem(422),
        &["missing field `scheduled_for`"],
    );
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn unknown_ids_are_404() {
    let (app, admin, patient) = setup();
    let session = app.schedule(&admin, patient, 10.0);
    let before = snapshot(&app, &admin);
    let null = Value::Null;
    let patch_patient = json!({"notes": "changed"});
    let patch_session = json!({"scheduled_for": "2030-01-13T10:00:00Z"});
    let cases: Vec<(&str, String, &Value, &str)> = vec![
        ("GET", "/patients/999".into(), &null, "no patient 999"),
        (
            "PATCH",
            "/patients/999".into(),
            &patch_patient,
            "no patient 999",
        ),
        ("DELETE", "/patients/999".into(), &null, "no patient 999"),
        (
            "GET",
            "/patients/999/sessions".into(),
            &null,
            "no patient 999",
        ),
        ("GET", "/patients/-1".into(), &null, "no patient -1"),
        ("GET", "/sessions/999".into(), &null, "no session 999"),
        (
            "PATCH",
            "/sessions/999".into(),
            &patch_session,
            "no session 999",
        ),
        ("DELETE", "/sessions/999".into(), &null, "no session 999"),
        (
            "POST",
            "/sessions/999/start".into(),
            &null,
            "no session 999",
        ),
        ("POST", "/sessions/999/stop".into(), &null, "no session 999"),
        (
            "GET",
            "/sessions/999/samples.csv".into(),
            &null,
            "no session 999",
        ),
        // An id past the last one.
        (
            "POST",
            format!("/sessions/{}/start", session + 100),
            &null,
            "no session",
        ),
        ("GET", "/no-such-route".into(), &null, "no such route"),
    ];
    for (method, path, body, why) in cases {
        let r = app.send(method, &path, Some(&admin), body);
        let d = r.problem(404);
        assert_eq!(r.json()["type"], "urn:carpal:problem:not-found");
        names(&d, &[why]);
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn a_session_for_an_unknown_patient_is_422() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    for id in [999, 0, -1] {
        let d = app
            .post("/sessions", Some(&admin), &example_session(id, 10.0))
            .problem(422);
        names(&d, &[&format!("no patient {id}")]);
    }
    assert_eq!(snapshot(&app, &admin), before);
    app.post("/sessions", Some(&admin), &example_session(patient, 10.0))
        .expect(201);
}

#[test]
fn a_non_integer_id_in_the_path_is_400() {
    let (app, admin, _) = setup();
    let before = snapshot(&app, &admin);
    let null = Value::Null;
    let patch = json!({"notes": "changed"});
    for (method, path, body) in [
        ("GET", "/patients/abc", &null),
        ("GET", "/patients/1.5", &null),
        ("GET", "/patients/99999999999999999999", &null),
        ("PATCH", "/patients/abc", &patch),
        ("DELETE", "/patients/one", &null),
        ("GET", "/patients/abc/sessions", &null),
        ("GET", "/sessions/abc", &null),
        ("DELETE", "/sessions/1e3", &null),
        ("POST", "/sessions/abc/start", &null),
        ("POST", "/sessions/abc/stop", &null),
        ("GET", "/sessions/abc/samples.csv", &null),
    ] {
        // The id is refused before the body is read (see send_closing).
        let bytes = if body.is_null() {
            Vec::new()
        } else {
            body.to_string().into_bytes()
        };
        let d = app
            .send_closing(method, path, Some(&admin), Some("application/json"), bytes)
            .problem(400);
        names(&d, &["id", "integer"]);
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn a_second_session_cannot_start_while_one_runs() {
    let (app, admin, patient) = setup();
    // 1800 s on the virtual clock runs as fast as the recorder drains: many seconds.
    let first = app.schedule(&admin, patient, 1800.0);
    let second = app.schedule(&admin, patient, 60.0);
    let running = app
        .post(
            &format!("/sessions/{first}/start"),
            Some(&admin),
            &Value::Null,
        )
        .expect(200);
    assert_eq!(running["status"], "running");
    let scheduled = app
        .get(&format!("/sessions/{second}"), Some(&admin))
        .expect(200);

    let d = app
        .post(
            &format!("/sessions/{second}/start"),
            Some(&admin),
            &Value::Null,
        )
        .problem(409);
    names(&d, &["already running"]);
    // Starting the running one again is refused too.
    let d = app
        .post(
            &format!("/sessions/{first}/start"),
            Some(&admin),
            &Value::Null,
        )
        .problem(409);
    names(&d, &["running", "not scheduled"]);
    // A running session cannot be cancelled or rescheduled.
    app.send(
        "DELETE",
        &format!("/sessions/{first}"),
        Some(&admin),
        &Value::Null,
    )
    .problem(409);
    app.send(
        "PATCH",
        &format!("/sessions/{first}"),
        Some(&admin),
        &json!({"scheduled_for": "2030-01-13T10:00:00Z"}),
    )
    .problem(409);

    assert_eq!(
        app.get(&format!("/sessions/{second}"), Some(&admin))
            .expect(200),
        scheduled
    );
    let device = app.get("/device", Some(&admin)).expect(200);
    assert_eq!(device["state"], "running", "{device}");
    assert_eq!(device["session_id"].as_i64(), Some(first), "{device}");
    assert_eq!(
        app.get(&format!("/sessions/{first}"), Some(&admin))
            .expect(200)["status"],
        "running"
    );

    // Clean up: e-stop ends the first; the latched e-stop refuses starts until the reset.
    app.post("/estop", Some(&admin), &Value::Null).expect(200);
    let s = app.wait_session(&admin, first, |s| s["status"] != "running");
    assert_eq!(s["status"], "stopped", "{s}");
    assert_eq!(s["reason"], "e-stop", "{s}");
    let d = app
        .post(
            &format!("/sessions/{second}/start"),
            Some(&admin),
            &Value::Null,
        )
        .problem(409);
    names(&d, &["reset"]);
    assert_eq!(
        app.get(&format!("/sessions/{second}"), Some(&admin))
            .expect(200),
        scheduled
    );
    let device = app
        .post("/device/reset", Some(&admin), &Value::Null)
        .expect(200);
    assert_eq!(device["state"], "idle", "{device}");
}

#[test]
fn a_cancelled_session_cannot_start() {
    let (app, admin, patient) = setup();
    let id = app.schedule(&admin, patient, 10.0);
    let cancelled = app
        .send(
            "DELETE",
            &format!("/sessions/{id}"),
            Some(&admin),
            &Value::Null,
        )
        .expect(200);
    assert_eq!(cancelled["status"], "cancelled");
    let before = snapshot(&app, &admin);

    let d = app
        .post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .problem(409);
    names(&d, &["cancelled", "not scheduled"]);
    app.send(
        "DELETE",
        &format!("/sessions/{id}"),
        Some(&admin),
        &Value::Null,
    )
    .problem(409);
    app.send(
        "PATCH",
        &format!("/sessions/{id}"),
        Some(&admin),
        &json!({"scheduled_for": "2030-01-13T10:00:00Z"}),
    )
    .problem(409);
    names(
        &app.post(&format!("/sessions/{id}/stop"), Some(&admin), &Value::Null)
            .problem(409),
        &["not running"],
    );

    assert_eq!(snapshot(&app, &admin), before);
    assert_eq!(
        app.get(&format!("/sessions/{id}"), Some(&admin))
            .expect(200),
        cancelled
    );
}

#[test]
fn a_completed_session_cannot_be_cancelled() {
    let (app, admin, patient) = setup();
    let id = app.schedule(&admin, patient, 1.0);
    app.post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .expect(200);
    let done = app.wait_session(&admin, id, |s| {
        s["status"] != "running" && s["status"] != "scheduled"
    });
    assert_eq!(done["status"], "completed", "{done}");
    let before = snapshot(&app, &admin);

    let d = app
        .send(
            "DELETE",
            &format!("/sessions/{id}"),
            Some(&admin),
            &Value::Null,
        )
        .problem(409);
    names(&d, &["completed", "not scheduled"]);
    app.post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .problem(409);
    app.post(&format!("/sessions/{id}/stop"), Some(&admin), &Value::Null)
        .problem(409);
    app.send(
        "PATCH",
        &format!("/sessions/{id}"),
        Some(&admin),
        &json!({"scheduled_for": "2030-01-13T10:00:00Z"}),
    )
    .problem(409);
    // A patient with a history cannot be deleted.
    names(
        &app.send(
            "DELETE",
            &format!("/patients/{patient}"),
            Some(&admin),
            &Value::Null,
        )
        .problem(409),
        &["1 sessions"],
    );

    assert_eq!(snapshot(&app, &admin), before);
    assert_eq!(
        app.get(&format!("/sessions/{id}"), Some(&admin))
            .expect(200),
        done
    );
}

#[test]
fn an_oversized_body_is_413() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    let with_notes = |n: usize| {
        let mut p = example_patient("P-002");
        p["notes"] = json!("x".repeat(n));
        p
    };
    // Just under the limit, the notes are checked (and too long): the limit is not lower.
    let p = with_notes(60 * 1024);
    assert!(p.to_string().len() < 64 * 1024);
    names(
        &app.post("/patients", Some(&admin), &p).problem(422),
        &["notes"],
    );
    // Refused before the whole body is read: each on a connection of its own (see
    // send_closing).
    let json = Some("application/json");
    for n in [64 * 1024, 200 * 1024] {
        let p = with_notes(n).to_string().into_bytes();
        names(
            &app.send_closing("POST", "/patients", Some(&admin), json, p.clone())
                .problem(413),
            &["65536"],
        );
        let path = format!("/patients/{patient}");
        app.send_closing("PATCH", &path, Some(&admin), json, p)
            .problem(413);
    }
    // Even as a session.
    let mut s = example_session(patient, 10.0);
    s["trajectory"] = json!({"kind": "min-jerk", "waypoints":
        (0..4000).map(|i| json!({"t_s": i, "theta_deg": [0, 0, 0]})).collect::<Vec<_>>()});
    assert!(s.to_string().len() > 64 * 1024);
    app.send_closing(
        "POST",
        "/sessions",
        Some(&admin),
        json,
        s.to_string().into_bytes(),
    )
    .problem(413);
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn a_duplicate_patient_code_is_409() {
    let (app, admin, patient) = setup();
    let other = app.patient(&admin, "P-002");
    let before = snapshot(&app, &admin);
    let d = app
        .post("/patients", Some(&admin), &example_patient("P-001"))
        .problem(409);
    names(&d, &["P-001"]);
    let d = app
        .send(
            "PATCH",
            &format!("/patients/{other}"),
            Some(&admin),
            &json!({"code": "P-001", "notes": "renamed"}),
        )
        .problem(409);
    names(&d, &["P-001"]);
    // Bad codes.
    let long = "x".repeat(33);
    for code in ["", long.as_str(), "P\n1"] {
        let d = app
            .post("/patients", Some(&admin), &example_patient(code))
            .problem(422);
        names(&d, &["code"]);
    }
    assert_eq!(snapshot(&app, &admin), before);
    // Renaming a patient to its own code is fine.
    app.send(
        "PATCH",
        &format!("/patients/{patient}"),
        Some(&admin),
        &json!({"code": "P-001"}),
    )
    .expect(200);
}

#[test]
fn bad_pagination_is_refused() {
    let (app, admin, patient) = setup();
    app.patient(&admin, "P-002");
    app.schedule(&admin, patient, 10.0);
    let before = snapshot(&app, &admin);
    let lists = [
        "/patients".to_owned(),
        "/sessions".to_owned(),
        format!("/patients/{patient}/sessions"),
    ];
    for list in &lists {
        for (q, status, why) in [
            ("limit=0", 422, "limit must be 1-500"),
            ("limit=501", 422, "limit must be 1-500"),
            ("limit=-1", 422, "limit must be 1-500"),
            ("offset=-1", 422, "offset must be >= 0"),
            ("limit=abc", 400, "limit"),
            ("limit=1.5", 400, "limit"),
            ("offset=x", 400, "offset"),
        ] {
            let d = app
                .get(&format!("{list}?{q}"), Some(&admin))
                .problem(status);
            names(&d, &[why]);
        }
        // In range, paging works.
        let page = app
            .get(&format!("{list}?limit=1&offset=0"), Some(&admin))
            .expect(200);
        assert_eq!(page["items"].as_array().map(Vec::len), Some(1), "{page}");
        assert_eq!(page["limit"], 1);
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn unknown_or_bad_query_parameters_are_refused() {
    let (app, admin, patient) = setup();
    let before = snapshot(&app, &admin);
    for (path, status, why) in [
        (
            "/patients?name=Jane".to_owned(),
            400,
            "unknown field `name`",
        ),
        ("/sessions?sort=asc".to_owned(), 400, "unknown field `sort`"),
        (
            format!("/patients/{patient}/sessions?status=completed"),
            400,
            "unknown field `status`",
        ),
        (
            "/trajectories/group1/preview?step=1".to_owned(),
            400,
            "unknown field `step`",
        ),
        ("/sessions?patient_id=x".to_owned(), 400, "patient_id"),
        ("/sessions?status=bogus".to_owned(), 422, "unknown status"),
        (
            "/sessions?from=yesterday".to_owned(),
            422,
            "from: must be an RFC 3339 time",
        ),
        (
            "/sessions?to=soon".to_owned(),
            422,
            "to: must be an RFC 3339 time",
        ),
        (
            "/trajectories/group1/preview?points=1".to_owned(),
            422,
            "points",
        ),
        (
            "/trajectories/group1/preview?duration_s=inf".to_owned(),
            422,
            "duration_s",
        ),
        (
            "/trajectories/group1/preview?duration_s=NaN".to_owned(),
            422,
            "duration_s",
        ),
    ] {
        let d = app.get(&path, Some(&admin)).problem(status);
        names(&d, &[why]);
    }
    assert_eq!(snapshot(&app, &admin), before);
}

#[test]
fn text_with_a_nul_character_is_refused_on_either_backend() {
    // PostgreSQL's text cannot hold U+0000: before this check it was a 500 there.
    let (app, admin, _patient) = setup();
    let before = snapshot(&app, &admin);
    let json = "application/json";
    let cases: &[(&str, &str, &str)] = &[
        ("/patients", r#"{"code": "P-0\u0000", "notes": ""}"#, "code"),
        (
            "/patients",
            r#"{"code": "P-009", "notes": "a\u0000b"}"#,
            "notes",
        ),
        (
            "/users",
            r#"{"username": "n\u0000", "password": "long-enough-1", "role": "therapist"}"#,
            "username",
        ),
    ];
    for (path, body, field) in cases {
        let r = app.send_raw("POST", path, Some(&admin), json, body.as_bytes().to_vec());
        let d = r.problem(422);
        names(&d, &["NUL"]);
        assert_eq!(r.json()["field"], *field, "{}", r.text);
    }
    // A backslash before "u0000" is text, not a NUL: accepted.
    let ok = app.send_raw(
        "POST",
        "/patients",
        Some(&admin),
        json,
        br#"{"code": "P-010", "notes": "\\u0000"}"#.to_vec(),
    );
    assert_eq!(ok.expect(201)["notes"], "\\u0000");
    let r = app.send_raw(
        "POST",
        "/auth/login",
        None,
        json,
        br#"{"username": "ad\u0000min", "password": "x"}"#.to_vec(),
    );
    r.problem(422);
    let d = app.get("/patients?q=%00", Some(&admin)).problem(400);
    names(&d, &["NUL"]);
    app.send_raw(
        "DELETE",
        &format!("/patients/{}", ok.json()["id"]),
        Some(&admin),
        json,
        Vec::new(),
    )
    .expect(204);
    assert_eq!(snapshot(&app, &admin), before);
}
