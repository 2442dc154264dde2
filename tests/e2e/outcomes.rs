//! Issue 13, part 3: a completed session's clinical outcomes (ROM reached, repetitions, active
//! time, SPARC, resistance from the estimator), null for one that did not complete, and a
//! patient's progress over dates. On the simulated robot with a simulated patient: these say the
//! figures follow the models, not that they measure a patient (docs/assessments.md).

use crate::app::{App, example_patient, spawn_on};
use carpal_control::outcomes::repetitions;
use carpal_control::patient::PatientPreset;
use carpal_control::trajectory::Trajectory;
use serde_json::{Value, json};

const SECONDS: f64 = 20.0;

/// A server holding `preset`'s wrist; its admin's token and a patient with the example range.
fn server(preset: PatientPreset) -> (App, tempfile::TempDir, String, i64) {
    let dir = tempfile::tempdir().unwrap();
    let app = spawn_on(
        &dir.path().join("carpal.db"),
        &["--sim-patient", preset.name(), "--sim-seed", "1"],
    );
    let admin = app.admin();
    let id = app
        .post("/patients", Some(&admin), &example_patient("P-O"))
        .expect(201)["id"]
        .as_i64()
        .unwrap();
    (app, dir, admin, id)
}

fn run(app: &App, token: &str, patient: i64, seconds: f64) -> Value {
    let id = app.schedule(token, patient, seconds);
    app.post(&format!("/sessions/{id}/start"), Some(token), &Value::Null)
        .expect(200);
    app.wait_session(token, id, |s| s["status"] != "running")
}

/// A column of a samples CSV.
fn column(csv: &str, name: &str) -> Vec<f64> {
    let mut lines = crate::app::csv_table(csv).lines();
    let header = lines.next().unwrap();
    let i = header.split(',').position(|c| c == name).unwrap();
    lines
        .map(|l| l.split(',').nth(i).unwrap().parse().unwrap())
        .collect()
}

/// θd of Group 1 over `seconds` at 1 kHz, joint `j`.
fn group1(j: usize, seconds: f64) -> Vec<f64> {
    (0..(seconds * 1000.0) as usize)
        .map(|k| Trajectory::Group1.reference(k as f64 * 1e-3).theta_deg[j])
        .collect()
}

#[test]
fn a_completed_session_reports_outcomes_that_follow_the_motion_and_the_patient() {
    let mut peak_fe = Vec::new();
    for preset in [PatientPreset::Healthy, PatientPreset::StrokeSpastic] {
        let (app, _dir, admin, patient) = server(preset);
        let s = run(&app, &admin, patient, SECONDS);
        assert_eq!(s["status"], "completed", "{s}");
        let name = preset.name();
        println!("{name}: outcomes {}", s["outcomes"]);
        let csv = app
            .get(&format!("/sessions/{}/samples.csv", s["id"]), Some(&admin))
            .text;
        for (j, joint) in ["FE", "AA"].into_iter().enumerate() {
            let o = &s["outcomes"][joint];
            let want = group1(j, SECONDS);
            let (lo, hi) = want
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), v| {
                    (l.min(*v), h.max(*v))
                });
            let rom = &o["rom_reached_deg"];
            let (got_lo, got_hi) = (rom[0].as_f64().unwrap(), rom[1].as_f64().unwrap());
            // The extremes of the recorded θ, and near θd's: the spastic wrist, resting at
            // −15° FE, stays short of neutral (−4.7° on seed 1).
            let th = column(&csv, &format!("theta_deg_{joint}"));
            let (th_lo, th_hi) = (
                th.iter().copied().fold(f64::INFINITY, f64::min),
                th.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            );
            assert_eq!((got_lo, got_hi), (th_lo, th_hi), "{name} {joint}");
            assert!(
                (got_hi - hi).abs() < 8.0 && (got_lo - lo).abs() < 8.0,
                "{name} {joint}: {rom} against θd in [{lo}, {hi}]"
            );
            let reps = o["repetitions"].as_u64().unwrap() as usize;
            let want_reps = repetitions(&want).unwrap();
            assert!(
                reps.abs_diff(want_reps) <= 1,
                "{name} {joint}: {reps} repetitions, θd has {want_reps}"
            );
            let active = o["active_time_s"].as_f64().unwrap();
            assert!(active > 0.0 && active <= SECONDS, "{name} {joint}: {o}");
            // SPARC of each movement; AA's turns may leave no segment of 0.3 s.
            let sparc = o["sparc_median"].as_f64();
            assert!(sparc.is_some() || joint == "AA", "{name} {joint}: {o}");
            assert!(
                sparc.is_none_or(|v| (-20.0..0.0).contains(&v)),
                "{name} {joint}: {o}"
            );
            let r = &o["resistance"];
            assert!(
                r["peak_nm"].as_f64().unwrap() >= r["mean_nm"].as_f64().unwrap(),
                "{name} {joint}: {r}"
            );
        }
        // PS holds still in Group 1: not moving, no resistance to report.
        assert!(s["outcomes"]["PS"]["resistance"].is_null(), "{s}");
        peak_fe.push(
            s["outcomes"]["FE"]["resistance"]["peak_nm"]
                .as_f64()
                .unwrap(),
        );
    }
    // The spastic wrist resists the stretch more than the healthy one.
    assert!(peak_fe[1] > peak_fe[0], "FE peak resistance {peak_fe:?}");
}

#[test]
fn an_aborted_session_has_no_outcomes_and_progress_lists_everything_over_dates() {
    let (app, _dir, admin, patient) = server(PatientPreset::Healthy);
    let t = app.user("tess", "therapist");
    let url = format!("/patients/{patient}/progress");
    let empty = app.get(&url, Some(&t)).expect(200);
    assert_eq!(
        empty,
        json!({"patient_id": patient, "sessions": [], "assessments": []})
    );
    let done = run(&app, &t, patient, 12.0);
    assert_eq!(done["status"], "completed");
    // E-stopped while it runs: an aborted record reports no outcome at all, never a figure of
    // the part it ran.
    let id = app.schedule(&t, patient, 1800.0);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    std::thread::sleep(std::time::Duration::from_millis(300));
    app.post("/estop", Some(&t), &Value::Null).expect(200);
    let stopped = app.wait_session(&t, id, |s| s["status"] != "running");
    assert_eq!(stopped["reason"], "e-stop");
    assert_eq!(stopped["outcomes"], Value::Null, "{stopped}");
    app.send(
        "PUT",
        &format!("/sessions/{id}/notes"),
        Some(&t),
        &json!({"pain_before": 2, "pain_after": 6, "stop_reason": "pain"}),
    )
    .expect(200);
    app.post("/device/reset", Some(&t), &Value::Null)
        .expect(200);
    let a = app
        .post(
            &format!("/patients/{patient}/assessments"),
            Some(&t),
            &json!({"kind": "passive-rom", "joints": ["FE"]}),
        )
        .expect(201);
    let aid = a["id"].as_i64().unwrap();
    let t0 = std::time::Instant::now();
    while app
        .get(&format!("/assessments/{aid}"), Some(&t))
        .expect(200)["status"]
        == "running"
    {
        assert!(
            t0.elapsed().as_secs() < 120,
            "assessment {aid} still running"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    // A session scheduled but never run is not progress.
    app.schedule(&t, patient, 5.0);
    let p = app.get(&url, Some(&t)).expect(200);
    let sessions = p["sessions"].as_array().unwrap();
    assert_eq!(sessions.len(), 2, "{p}");
    assert_eq!(sessions[0]["session_id"], done["id"]);
    assert_eq!(sessions[0]["status"], "completed");
    assert_eq!(sessions[0]["trajectory_kind"], "group1");
    assert_eq!(sessions[0]["outcomes"], done["outcomes"]);
    assert!(sessions[0]["outcomes"]["FE"]["repetitions"].is_number());
    assert_eq!(sessions[1]["session_id"], id);
    assert_eq!(sessions[1]["status"], "stopped");
    assert_eq!(sessions[1]["outcomes"], Value::Null);
    assert_eq!(
        (&sessions[1]["pain_before"], &sessions[1]["pain_after"]),
        (&json!(2), &json!(6))
    );
    assert!(sessions[0]["started_at"].as_str() < sessions[1]["started_at"].as_str());
    let assessments = p["assessments"].as_array().unwrap();
    assert_eq!(assessments.len(), 1, "{p}");
    let ap = &assessments[0];
    assert_eq!(
        (&ap["assessment_id"], &ap["kind"], &ap["complete"]),
        (&json!(aid), &json!("passive-rom"), &json!(true))
    );
    let full = app
        .get(&format!("/assessments/{aid}"), Some(&t))
        .expect(200);
    assert_eq!(
        ap["joints"]["FE"]["rom_deg"],
        full["result"]["rom_deg"]["FE"]
    );
    assert_eq!(ap["joints"]["AA"], Value::Null, "not assessed");
    // An unknown patient is a 404; the progress of one patient holds only theirs.
    app.get("/patients/999/progress", Some(&t)).problem(404);
    let other = app.patient(&admin, "P-O2");
    let p = app
        .get(&format!("/patients/{other}/progress"), Some(&t))
        .expect(200);
    assert_eq!(p["sessions"], json!([]));
}
