//! `carpal backup` while a session runs, and `carpal restore` (issue 15): the restored database
//! answers as the original did, and the session that was running is `interrupted` in it.

use crate::app::{db_arg, spawn_on};
use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn carpal(args: &[&std::ffi::OsStr]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_carpal"))
        .args(args)
        .output()
        .expect("carpal runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

fn os(s: &str) -> &std::ffi::OsStr {
    s.as_ref()
}

fn backup(db: &Path, to: &Path) -> (bool, String) {
    let db = db_arg(db);
    carpal(&[os("backup"), os("--db"), &db, os("--to"), to.as_os_str()])
}

fn restore(from: &Path, db: &Path) -> (bool, String) {
    let db = db_arg(db);
    carpal(&[
        os("restore"),
        os("--from"),
        from.as_os_str(),
        os("--db"),
        &db,
    ])
}

#[test]
fn a_backup_taken_while_a_session_runs_restores_to_the_same_answers() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("clinic.db");
    let app = spawn_on(&db, &[]);
    let t = app.admin();
    let patient = app.patient(&t, "P-900");
    let done = app.schedule(&t, patient, 3.0);
    app.post(&format!("/sessions/{done}/start"), Some(&t), &Value::Null)
        .expect(200);
    app.wait_session(&t, done, |s| s["status"] == "completed");
    let running = app.schedule(&t, patient, 1800.0);
    app.post(
        &format!("/sessions/{running}/start"),
        Some(&t),
        &Value::Null,
    )
    .expect(200);
    app.wait_session(&t, running, |s| s["samples"].as_i64().unwrap() >= 2000);

    let file = dir.path().join("clinic.backup");
    let (ok, said) = backup(&db, &file);
    assert!(ok, "{said}");
    assert!(said.contains("backed up"), "{said}");
    // Never over a file.
    let (ok, said) = backup(&db, &file);
    assert!(!ok && said.contains("exists"), "{said}");
    // The server ran on: its session is still running.
    let s = app
        .get(&format!("/sessions/{running}"), Some(&t))
        .expect(200);
    assert_eq!(s["status"], "running", "{s}");
    let want_patients = app.get("/patients", Some(&t)).expect(200);
    let want_done = app.get(&format!("/sessions/{done}"), Some(&t)).expect(200);
    let bearer = format!("Bearer {t}");
    let csv = |a: &crate::app::App| {
        a.get_bytes(
            &format!("/api/v1/sessions/{done}/samples.csv"),
            &[("Authorization", bearer.as_str())],
        )
        .2
    };
    let want_csv = csv(&app);

    let copy = dir.path().join("restored.db");
    let (ok, said) = restore(&file, &copy);
    assert!(ok, "{said}");
    // Never into a database that holds something.
    let (ok, said) = restore(&file, &copy);
    assert!(!ok, "{said}");
    let again = spawn_on(&copy, &[]);
    let t2 = again.admin();
    assert_eq!(again.get("/patients", Some(&t2)).expect(200), want_patients);
    assert_eq!(
        again
            .get(&format!("/sessions/{done}"), Some(&t2))
            .expect(200),
        want_done
    );
    let bearer = format!("Bearer {t2}");
    let got_csv = again
        .get_bytes(
            &format!("/api/v1/sessions/{done}/samples.csv"),
            &[("Authorization", bearer.as_str())],
        )
        .2;
    assert_eq!(got_csv, want_csv);
    // The session that ran while the backup was taken: interrupted, with the samples the
    // backup holds.
    let s = again
        .get(&format!("/sessions/{running}"), Some(&t2))
        .expect(200);
    assert_eq!(s["status"], "interrupted", "{s}");
    assert!(s["samples"].as_i64().unwrap() >= 2000, "{s}");
}
