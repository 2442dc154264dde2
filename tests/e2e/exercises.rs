//! Issue 14, part 1: exercises in clinical terms. A session scheduled from exercises runs the
//! minimum-jerk strokes planned in the patient's range; a program is a patient's ordered list of
//! exercises; "repeat" plans a session again in the current range; a bad setting is a 422 that
//! names its field; a session in the past is refused.

use crate::app::{App, example_session, spawn_app};
use serde_json::{Value, json};

/// The example patient (FE ±30, AA ±20, PS ±40 deg, 60 deg/s) and an admin's token.
fn setup() -> (App, String, i64) {
    let app = spawn_app();
    let admin = app.admin();
    let id = app.patient(&admin, "P-X");
    (app, admin, id)
}

fn fe(reps: u32) -> Value {
    json!({"exercise": "flexion-extension", "peak_speed_deg_s": 30, "repetitions": reps})
}

#[test]
fn the_catalogue_names_each_exercise_in_a_therapists_words() {
    let (app, admin, _) = setup();
    let c = app.get("/exercises", Some(&admin)).expect(200);
    let names: Vec<&str> = c["exercises"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    for want in [
        "flexion-extension",
        "radial-ulnar-deviation",
        "pronation-supination",
        "circumduction",
        "hold-stretch",
    ] {
        assert!(names.contains(&want), "{names:?}");
    }
    let first = &c["exercises"][0];
    assert_eq!(first["title"], "Wrist flexion and extension");
    assert_eq!(first["defaults"]["amplitude_pct"], json!([80.0, 80.0]));
    assert_eq!(c["directions"]["FE"], json!(["flexion", "extension"]));
}

#[test]
fn a_session_of_exercises_moves_the_wrist_to_the_planned_share_of_its_range() {
    let (app, admin, patient) = setup();
    let plan = app
        .post(
            "/exercises/plan",
            Some(&admin),
            &json!({"patient_id": patient, "exercises": [fe(2)]}),
        )
        .expect(200);
    // 80% of ±30 deg; 2 repetitions of 24 + 48 + 24 deg strokes at 30 deg/s peak
    // (T = 1.875 d / v), and a second at neutral to end.
    assert_eq!(
        plan["exercises"][0]["targets_deg"]["FE"],
        json!([-24.0, 24.0])
    );
    assert_eq!(plan["duration_s"], 13.0);
    let summary = plan["exercises"][0]["summary"].as_str().unwrap();
    assert!(
        summary.contains("80% of flexion (to -24 deg)") && summary.contains("2 repetitions"),
        "{summary}"
    );
    assert_eq!(plan["default_bounds"]["target"], "error");

    let s = app
        .post(
            "/sessions",
            Some(&admin),
            &json!({"patient_id": patient, "exercises": [fe(2)]}),
        )
        .expect(201);
    assert_eq!(s["duration_s"], 13.0);
    assert_eq!(s["controller"], "dlfnn-ntsmc");
    assert_eq!(s["trajectory"]["kind"], "min-jerk");
    assert_eq!(
        s["exercises"][0]["summary"],
        plan["exercises"][0]["summary"]
    );
    assert_eq!(s["bounds"], plan["default_bounds"]);
    let id = s["id"].as_i64().unwrap();
    app.post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .expect(200);
    let done = app.wait_session(&admin, id, |s| s["status"] != "running");
    assert_eq!(done["status"], "completed", "{done}");
    let rom = &done["outcomes"]["FE"]["rom_reached_deg"];
    let (lo, hi) = (rom[0].as_f64().unwrap(), rom[1].as_f64().unwrap());
    println!("FE reached [{lo}, {hi}] deg of the planned [-24, 24]");
    assert!((lo + 24.0).abs() < 2.0 && (hi - 24.0).abs() < 2.0, "{rom}");
    let aa = &done["outcomes"]["AA"]["rom_reached_deg"];
    assert!(
        aa[0].as_f64().unwrap() > -2.0 && aa[1].as_f64().unwrap() < 2.0,
        "AA is held at neutral: {aa}"
    );
    assert_eq!(
        done["outcomes"]["FE"]["repetitions"], 2,
        "{}",
        done["outcomes"]
    );
    // Progress names the exercise, for the patient page's filter.
    let progress = app
        .get(&format!("/patients/{patient}/progress"), Some(&admin))
        .expect(200);
    assert_eq!(
        progress["sessions"][0]["exercises"],
        json!(["flexion-extension"])
    );
    assert_eq!(progress["sessions"][0]["trajectory_kind"], "min-jerk");
}

#[test]
fn bad_settings_are_refused_naming_their_field_and_nothing_is_stored() {
    let (app, admin, patient) = setup();
    let cases = [
        (
            json!({"patient_id": patient, "exercises": [{"exercise": "flexion-extension", "amplitude_pct": [120, 50]}]}),
            "exercises[0].amplitude_pct",
        ),
        (
            json!({"patient_id": patient, "exercises": [{"exercise": "flexion-extension", "peak_speed_deg_s": 90}]}),
            "exercises[0].peak_speed_deg_s",
        ),
        (
            json!({"patient_id": patient, "exercises": [{"exercise": "juggling"}]}),
            "exercises[0].exercise",
        ),
        (
            json!({"patient_id": patient, "exercises": [fe(1)], "trajectory": "group1"}),
            "trajectory",
        ),
        (
            json!({"patient_id": patient, "exercises": [fe(1)], "duration_s": 20}),
            "duration_s",
        ),
        (
            json!({"patient_id": patient, "exercises": [fe(300)]}),
            "exercises",
        ),
        (json!({"patient_id": patient}), "exercises"),
        (
            json!({"patient_id": 999, "exercises": [fe(1)]}),
            "patient_id",
        ),
        (
            json!({"patient_id": patient, "exercises": [fe(1)], "scheduled_for": "2020-01-01T10:00:00Z"}),
            "scheduled_for",
        ),
        (
            json!({"patient_id": patient, "exercises": [fe(1)], "bounds": {"target": "error", "theta_max_deg": {"FE": -1, "AA": 5, "PS": 5}, "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}}}),
            "bounds",
        ),
    ];
    for (body, field) in cases {
        let r = app.post("/sessions", Some(&admin), &body);
        let detail = r.problem(422);
        assert_eq!(r.json()["field"], field, "{body}: {detail}");
        assert!(
            detail.starts_with(field) && detail.len() > field.len() + 10,
            "{detail}"
        );
    }
    // A body that does not parse names its field too.
    let r = app.post(
        "/sessions",
        Some(&admin),
        &json!({"patient_id": patient, "exercises": [{"exercise": "flexion-extension", "sets": "two"}]}),
    );
    r.problem(422);
    assert_eq!(r.json()["field"], "exercises[0].sets");
    let all = app.get("/sessions", Some(&admin)).expect(200);
    assert_eq!(all["total"], 0, "nothing was stored: {all}");
}

#[test]
fn a_session_in_the_past_is_refused_and_so_is_a_move_into_the_past() {
    let (app, admin, patient) = setup();
    let mut past = example_session(patient, 5.0);
    past["scheduled_for"] = json!("2026-01-01T09:00:00Z");
    let d = app.post("/sessions", Some(&admin), &past).problem(422);
    assert!(d.contains("in the past"), "{d}");
    // A minute ago is a session about to happen, not a record of the past.
    let a_minute_ago = time::OffsetDateTime::now_utc() - time::Duration::minutes(1);
    past["scheduled_for"] = json!(
        a_minute_ago
            .format(&time::format_description::well_known::Rfc3339)
            .unwrap()
    );
    let id = app.post("/sessions", Some(&admin), &past).expect(201)["id"]
        .as_i64()
        .unwrap();
    let r = app.send(
        "PATCH",
        &format!("/sessions/{id}"),
        Some(&admin),
        &json!({"scheduled_for": "2026-01-01T09:00:00Z"}),
    );
    r.problem(422);
    assert_eq!(r.json()["field"], "scheduled_for");
    let s = app
        .get(&format!("/sessions/{id}"), Some(&admin))
        .expect(200);
    assert_eq!(
        s["scheduled_for"].as_str().unwrap()[..16],
        past["scheduled_for"].as_str().unwrap()[..16],
        "unchanged"
    );
}

#[test]
fn a_program_is_kept_per_patient_and_schedules_its_exercises_in_order() {
    let (app, admin, patient) = setup();
    let path = format!("/patients/{patient}/program");
    let empty = app.get(&path, Some(&admin)).expect(200);
    assert_eq!(empty["exercises"], json!([]));
    let program = json!({"exercises": [
        fe(2),
        {"exercise": "hold-stretch", "repetitions": 1, "hold_s": 5},
    ]});
    let p = app.send("PUT", &path, Some(&admin), &program).expect(200);
    assert_eq!(p["exercises"].as_array().unwrap().len(), 2);
    assert_eq!(p["planned"][1]["title"], "Slow stretch and hold");
    assert!(p["duration_s"].as_f64().unwrap() > 13.0, "{p}");
    assert_eq!(app.get(&path, Some(&admin)).expect(200), p);
    // A program the range cannot hold is refused, and the old one kept.
    let r = app.send(
        "PUT",
        &path,
        Some(&admin),
        &json!({"exercises": [{"exercise": "flexion-extension", "peak_speed_deg_s": 100}]}),
    );
    r.problem(422);
    assert_eq!(r.json()["field"], "exercises[0].peak_speed_deg_s");
    assert_eq!(app.get(&path, Some(&admin)).expect(200), p);
    // A scheduler may read it, not change it.
    let scheduler = app.user("sched", "scheduler");
    app.get(&path, Some(&scheduler)).expect(200);
    app.send("PUT", &path, Some(&scheduler), &program)
        .problem(403);
    // Scheduling from it: its exercises, in order.
    let s = app
        .post(
            "/sessions",
            Some(&scheduler),
            &json!({"patient_id": patient, "exercises": p["exercises"]}),
        )
        .expect(201);
    assert_eq!(s["exercises"], p["planned"]);
    assert_eq!(s["duration_s"], p["duration_s"]);
    let audit = app.get("/audit", Some(&admin)).expect(200);
    assert!(audit.to_string().contains("set-program"), "{audit}");
    // Cleared with an empty list.
    let cleared = app
        .send("PUT", &path, Some(&admin), &json!({"exercises": []}))
        .expect(200);
    assert_eq!(cleared["exercises"], json!([]));
    app.get("/patients/999/program", Some(&admin)).problem(404);
}

#[test]
fn repeat_plans_the_exercises_again_in_the_current_range() {
    let (app, admin, patient) = setup();
    let s = app
        .post(
            "/sessions",
            Some(&admin),
            &json!({"patient_id": patient, "exercises": [fe(1)]}),
        )
        .expect(201);
    assert_eq!(s["exercises"][0]["targets_deg"]["FE"], json!([-24.0, 24.0]));
    // The patient's range grows to ±40 deg FE.
    app.send(
        "PATCH",
        &format!("/patients/{patient}"),
        Some(&admin),
        &json!({"limits": {"range_deg": {"FE": [-40, 40], "AA": [-20, 20], "PS": [-40, 40]},
                           "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}),
    )
    .expect(200);
    let again = app
        .post(
            &format!("/sessions/{}/repeat", s["id"]),
            Some(&admin),
            &json!({}),
        )
        .expect(201);
    assert_eq!(
        again["exercises"][0]["targets_deg"]["FE"],
        json!([-32.0, 32.0])
    );
    assert_eq!(again["exercises"][0]["spec"], s["exercises"][0]["spec"]);
    assert_eq!(again["status"], "scheduled");
    assert_ne!(again["id"], s["id"]);
    // A trajectory session repeats as it was.
    let g = app.schedule(&admin, patient, 5.0);
    let g2 = app
        .post(&format!("/sessions/{g}/repeat"), Some(&admin), &json!({}))
        .expect(201);
    assert_eq!(g2["trajectory"], "group1");
    assert_eq!(g2["duration_s"], 5.0);
    assert!(g2["exercises"].is_null());
    app.post("/sessions/999/repeat", Some(&admin), &json!({}))
        .problem(404);
    let r = app.post(
        &format!("/sessions/{g}/repeat"),
        Some(&admin),
        &json!({"scheduled_for": "2020-01-01T00:00:00Z"}),
    );
    r.problem(422);
    assert_eq!(r.json()["field"], "scheduled_for");
}
