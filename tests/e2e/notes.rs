//! Issue 13, part 4: a therapist's clinical notes on a session (pain before and after, fatigue,
//! why it ended early, free text), audited, and the record says when an early end has no
//! reason.

use crate::app::spawn_app;
use serde_json::{Value, json};

#[test]
fn an_early_end_asks_for_a_reason_and_notes_are_kept_and_audited() {
    let app = spawn_app();
    let admin = app.admin();
    let t = app.user("tess", "therapist");
    let patient = app.patient(&t, "P-201");
    let id = app.schedule(&t, patient, 1800.0);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    app.post("/estop", Some(&t), &Value::Null).expect(200);
    let s = app.wait_session(&t, id, |s| s["status"] != "running");
    assert_eq!(s["reason"], "e-stop");
    assert_eq!(s["missing"], json!(["notes.stop_reason"]), "{s}");
    assert_eq!(s["notes"], Value::Null);
    let url = format!("/sessions/{id}/notes");
    let notes = json!({"pain_before": 3, "pain_after": 5, "fatigue": 6,
                       "stop_reason": "the patient asked to stop", "text": "wrist felt tight"});
    let s = app.send("PUT", &url, Some(&t), &notes).expect(200);
    assert_eq!(s["notes"], notes);
    assert_eq!(s["missing"], json!([]), "{s}");
    // Editable: a second version replaces the first; both changes are in the audit log.
    let edited = json!({"pain_before": 3, "pain_after": 4, "fatigue": 6,
                        "stop_reason": "the patient asked to stop", "text": ""});
    let s = app.send("PUT", &url, Some(&t), &edited).expect(200);
    assert_eq!(s["notes"], edited);
    let log = app.get("/audit?limit=500", Some(&admin)).expect(200);
    let changes: Vec<&Value> = log
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["action"] == "notes" && e["target"] == format!("session:{id}"))
        .collect();
    assert_eq!(changes.len(), 2, "{log}");
    // Newest first: the edit, with the first version as its old value.
    let detail = changes[0]["detail"].as_str().unwrap();
    assert!(
        detail.contains("\"pain_after\":5") && detail.contains("\"pain_after\":4"),
        "{detail}"
    );
    // A completed session asks for nothing.
    app.post("/device/reset", Some(&t), &Value::Null)
        .expect(200);
    let done = app.schedule(&t, patient, 2.0);
    app.post(&format!("/sessions/{done}/start"), Some(&t), &Value::Null)
        .expect(200);
    let s = app.wait_session(&t, done, |s| s["status"] != "running");
    assert_eq!(s["status"], "completed");
    assert_eq!(s["missing"], json!([]));
}

#[test]
fn bad_notes_are_refused_and_change_nothing() {
    let app = spawn_app();
    let t = app.user("tess", "therapist");
    let sam = app.user("sam", "scheduler");
    let patient = app.patient(&t, "P-202");
    let id = app.schedule(&t, patient, 2.0);
    let url = format!("/sessions/{id}/notes");
    // Not yet run: nothing to note.
    app.send("PUT", &url, Some(&t), &json!({"pain_before": 2}))
        .problem(409);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    let before = app.wait_session(&t, id, |s| s["status"] != "running");
    for (body, field) in [
        (json!({"pain_before": 11}), "pain_before"),
        (json!({"pain_after": -1}), "pain_after"),
        (json!({"fatigue": 10.5}), "fatigue"),
        (json!({"fatigue": "high"}), "fatigue"),
        (json!({"text": "x".repeat(4001)}), "text"),
        (json!({"mood": 3}), "mood"),
    ] {
        let d = app.send("PUT", &url, Some(&t), &body).problem(422);
        assert!(d.contains(field), "{body}: {d}");
    }
    app.send("PUT", &url, Some(&sam), &json!({"pain_before": 2}))
        .problem(403);
    app.send("PUT", "/sessions/999/notes", Some(&t), &json!({}))
        .problem(404);
    assert_eq!(
        app.get(&format!("/sessions/{id}"), Some(&t)).expect(200),
        before
    );
}
