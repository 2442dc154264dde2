//! Nothing is lost: SIGTERM and kill -9 during a session.

use crate::app::{spawn_app, spawn_on};
use serde_json::Value;
use std::time::{Duration, Instant};

/// Start a 30-minute session and wait until at least `chunks` seconds of samples are stored.
fn running_session(app: &crate::app::App, t: &str, chunks: i64) -> (i64, i64) {
    let patient = app.patient(t, "P-100");
    let id = app.schedule(t, patient, 1800.0);
    app.post(&format!("/sessions/{id}/start"), Some(t), &Value::Null)
        .expect(200);
    let t0 = Instant::now();
    loop {
        let s = app.get(&format!("/sessions/{id}"), Some(t)).expect(200);
        assert_eq!(s["status"], "running", "{s}");
        let n = s["samples"].as_i64().unwrap();
        if n >= chunks * 1000 {
            return (id, n);
        }
        assert!(t0.elapsed() < Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn stored_rows(app: &crate::app::App, t: &str, id: i64) -> usize {
    let csv = app.get(&format!("/sessions/{id}/samples.csv"), Some(t));
    assert_eq!(csv.status, 200);
    crate::app::csv_table(&csv.text).lines().count() - 1
}

#[test]
fn sigterm_during_a_session_stops_it_flushes_the_samples_and_exits_cleanly() {
    let mut app = spawn_app();
    let t = app.admin();
    let (id, seen) = running_session(&app, &t, 2);
    assert!(app.signal_and_wait(libc::SIGTERM), "exit status 0");

    let again = spawn_on(&app.db, &[]);
    let t = again.admin();
    let s = again.get(&format!("/sessions/{id}"), Some(&t)).expect(200);
    assert_eq!(s["status"], "stopped", "{s}");
    assert_eq!(
        s["reason"], "server shutdown",
        "a shutdown's stop is not a user's: {s}"
    );
    let n = s["samples"].as_i64().unwrap();
    assert!(n >= seen, "{n} stored, {seen} seen before the signal");
    assert_eq!(
        stored_rows(&again, &t, id) as i64,
        n,
        "the last partial chunk was flushed"
    );
    crate::app::assert_metrics_as_far_as_it_ran(&s);
    let audit_free_restart = again.get("/device", Some(&t)).expect(200);
    assert_eq!(audit_free_restart["state"], "idle");
}

#[test]
fn after_kill_9_the_next_start_marks_the_session_interrupted_and_keeps_its_chunks() {
    let mut app = spawn_app();
    let t = app.admin();
    let (id, seen) = running_session(&app, &t, 3);
    app.signal_and_wait(libc::SIGKILL);

    let again = spawn_on(&app.db, &[]);
    let t = again.admin();
    let s = again.get(&format!("/sessions/{id}"), Some(&t)).expect(200);
    assert_eq!(s["status"], "interrupted", "{s}");
    let n = s["samples"].as_i64().unwrap();
    assert!(n >= seen, "{n} stored, {seen} seen stored before the kill");
    assert_eq!(n % 1000, 0, "whole chunks only");
    assert_eq!(stored_rows(&again, &t, id) as i64, n);
    assert_eq!(
        s["dropped_samples"], 0,
        "no gap between the kept chunks: {s}"
    );
    // Its metrics, from the kept chunks (computed just after the start).
    let s = again.wait_session(&t, id, |s| !s["metrics"].is_null());
    crate::app::assert_metrics_as_far_as_it_ran(&s);
    assert_eq!(s["status"], "interrupted", "{s}");
    // The robot is free for the next session.
    let patient = again.patient(&t, "P-101");
    let next = again.schedule(&t, patient, 1.0);
    again
        .post(&format!("/sessions/{next}/start"), Some(&t), &Value::Null)
        .expect(200);
    again.wait_session(&t, next, |s| s["status"] == "completed");
}
