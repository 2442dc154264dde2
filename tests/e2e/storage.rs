//! Storage: one server per database file, sessions whose state changes are conditional, and a
//! storage failure that is a fault like any other (DESIGN §7, issue 11 defects 1 and 5).

use crate::app::{ADMIN_PASSWORD, WriteLock, db_arg, postgres, spawn_app, sqlite_only};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Run `carpal serve` on `db`, expecting it to refuse to start; returns its stderr. A server
/// that starts after all is killed and the test fails.
fn serve_refused(db: &Path) -> String {
    let mut child = Command::new(env!("CARGO_BIN_EXE_carpal"))
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--clock",
            "virtual",
            "--db",
        ])
        .arg(db_arg(db))
        .env("CARPAL_ADMIN_PASSWORD", ADMIN_PASSWORD)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("carpal serve runs");
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "a second server on one database started: {}",
                String::from_utf8_lossy(&out.stdout)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = child.wait_with_output().expect("output");
    assert!(!status.success(), "exit status {status}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_second_server_on_one_database_is_refused_and_the_first_session_runs_on() {
    let app = spawn_app();
    let t = app.admin();
    let patient = app.patient(&t, "P-500");
    let id = app.schedule(&t, patient, 1800.0);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);

    let err = serve_refused(&app.db);
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "one line: {err}");
    assert!(lines[0].starts_with("error: "), "{err}");
    if postgres().is_some() {
        // On PostgreSQL the lock is the robot's: both servers drive `robot-1`.
        assert!(
            lines[0].contains("robot robot-1 is driven by another carpal node"),
            "{err}"
        );
        assert!(
            lines[0].contains(&app.base),
            "names the holder's node: {err}"
        );
    } else {
        assert!(lines[0].contains("carpal.db.lock"), "names the lock: {err}");
        assert!(lines[0].contains("another carpal server"), "{err}");
    }

    // The first server's session was not touched: still running, and ends as it should.
    let s = app.get(&format!("/sessions/{id}"), Some(&t)).expect(200);
    assert_eq!(s["status"], "running", "{s}");
    let s = app
        .post(&format!("/sessions/{id}/stop"), Some(&t), &Value::Null)
        .expect(200);
    assert_eq!(s["status"], "stopped", "{s}");
}

#[test]
fn a_storage_failure_faults_the_session_and_counts_every_lost_sample() {
    let app = spawn_app();
    let t = app.admin();
    let patient = app.patient(&t, "P-501");
    let id = app.schedule(&t, patient, 1800.0);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    app.wait_session(&t, id, |s| s["samples"].as_i64().unwrap() >= 2000);
    let next = app.schedule(&t, patient, 1.0);

    let lock = WriteLock::take(&app.db);
    // The writer keeps 10 s of samples for the database, then the session faults: the robot
    // goes to its safe state while the database is still locked.
    // (The thread's state shows first; the reason once the recorder has handled the end.)
    let d = app.wait_device(&t, "the session never faulted on storage", |d| {
        d["state"] != "running" && !d["fault"].is_null()
    });
    assert_eq!(d["state"], "faulted", "{d}");
    assert_eq!(d["fault"], "storage failed", "{d}");
    assert_eq!(d["storage"]["ok"], false, "{d}");
    assert_eq!(d["storage"]["pending_chunks"], 10, "{d}");
    // Once the recorder has handed the end to the writer, the session shows how it ended,
    // although the database still says running (issue 11: it said running); a new session is
    // refused while storage fails.
    let d = app.wait_device(&t, "storage never showed its error and the end", |d| {
        d["storage"]["error"].is_string() && d["storage"]["pending_ends"] == 1
    });
    let s = app.get(&format!("/sessions/{id}"), Some(&t)).expect(200);
    assert_eq!(s["status"], "faulted", "{s}");
    assert_eq!(s["reason"], "storage failed", "{s}");
    assert!(s["ended_at"].is_null(), "the record has not ended yet: {s}");
    assert!(
        // SQLite: "database is locked"; PostgreSQL: "canceling statement due to lock timeout".
        d["storage"]["error"].as_str().unwrap().contains("lock"),
        "{d}"
    );
    let why = app
        .post(&format!("/sessions/{next}/start"), Some(&t), &Value::Null)
        .problem(503);
    assert!(why.contains("storage is failing"), "{why}");

    lock.release();
    let s = app.wait_session(&t, id, |s| !s["ended_at"].is_null());
    assert_eq!(s["status"], "faulted", "{s}");
    assert_eq!(s["reason"], "storage failed", "{s}");
    let stored = s["samples"].as_i64().unwrap();
    let dropped = s["dropped_samples"].as_i64().unwrap();
    let produced = s["timing"]["periods"].as_i64().unwrap();
    assert_eq!(
        stored + dropped,
        produced,
        "every sample stored or counted: {s}"
    );
    assert!(dropped > 0, "{s}");
    let csv = app.get(&format!("/sessions/{id}/samples.csv"), Some(&t));
    assert_eq!(
        crate::app::csv_table(&csv.text).lines().count() as i64 - 1,
        stored
    );
    crate::app::assert_metrics_as_far_as_it_ran(&s);

    // Storage is back: the fault shows until a reset, then sessions run again.
    let d = app.wait_device(&t, "storage never recovered", |d| {
        d["storage"]["ok"] == true
    });
    assert_eq!(d["storage"]["pending_chunks"], 0, "{d}");
    app.post("/device/reset", Some(&t), &Value::Null)
        .expect(200);
    app.post(&format!("/sessions/{next}/start"), Some(&t), &Value::Null)
        .expect(200);
    let s = app.wait_session(&t, next, |s| s["status"] == "completed");
    assert_eq!(s["samples"], 1000, "{s}");
}

#[test]
fn a_start_is_refused_when_the_disk_has_too_little_space_for_the_session() {
    if sqlite_only("a_start_is_refused_when_the_disk_has_too_little_space_for_the_session") {
        return;
    }
    let dir = tempfile::tempdir().expect("dir");
    // No file system has 100 TiB free: every start is refused.
    let app = crate::app::spawn_on(&dir.path().join("c.db"), &["--min-free-mib", "100000000"]);
    let t = app.admin();
    let patient = app.patient(&t, "P-503");
    let id = app.schedule(&t, patient, 60.0);
    let why = app
        .post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .problem(507);
    assert!(why.contains("not enough free space"), "{why}");
    assert!(why.contains("MiB needed for 60 s"), "{why}");
    // Nothing changed.
    let s = app.get(&format!("/sessions/{id}"), Some(&t)).expect(200);
    assert_eq!(s["status"], "scheduled", "{s}");
    assert_eq!(app.get("/device", Some(&t)).expect(200)["state"], "idle");
}

#[test]
fn db_is_taken_as_a_file_name() {
    if sqlite_only("db_is_taken_as_a_file_name") {
        return;
    }
    let dir = tempfile::tempdir().expect("dir");
    let app = crate::app::spawn_on(&dir.path().join("sp ace%20.db"), &[]);
    app.admin();
    let mut files: Vec<String> = std::fs::read_dir(dir.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert!(
        files.iter().any(|f| f == "sp ace%20.db"),
        "--db 'sp ace%20.db' made {files:?}"
    );
}
