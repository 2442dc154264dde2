//! `GET /metrics` (issue 15): the Prometheus text format, and counters that count what
//! happened.

use crate::app::{example_session, spawn_app};
use serde_json::{Value, json};
use std::collections::HashMap;

/// The samples of a text-format page, `name{labels}` → value; panics on a line that is not
/// a comment or a sample, or a sample of a family without HELP and TYPE.
fn parse(text: &str) -> HashMap<String, f64> {
    let mut typed = std::collections::HashSet::new();
    let mut out = HashMap::new();
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let mut w = rest.split(' ');
            let name = w.next().unwrap();
            assert!(["counter", "gauge"].contains(&w.next().unwrap()), "{line}");
            typed.insert(name.to_owned());
            continue;
        }
        if line.starts_with("# HELP ") {
            continue;
        }
        let (key, value) = line.rsplit_once(' ').unwrap_or_else(|| panic!("{line:?}"));
        let name = key.split('{').next().unwrap();
        assert!(
            name.bytes()
                .all(|b| b.is_ascii_lowercase() || b == b'_' || b.is_ascii_digit()),
            "{line}"
        );
        assert!(typed.contains(name), "{name} has no TYPE line");
        if let Some(labels) = key.strip_prefix(name) {
            assert!(
                labels.is_empty() || (labels.starts_with('{') && labels.ends_with('}')),
                "{line}"
            );
        }
        out.insert(
            key.to_owned(),
            value.parse::<f64>().unwrap_or_else(|_| panic!("{line}")),
        );
    }
    out
}

#[test]
fn metrics_are_prometheus_text_and_count_what_happened() {
    let app = spawn_app();
    let t = app.admin();
    // A wrong password, counted.
    let r = app.post(
        "/auth/login",
        None,
        &json!({"username": "admin", "password": "wrong-password"}),
    );
    assert_eq!(r.status, 401);
    let patient = app.patient(&t, "P-800");
    let id = app
        .post("/sessions", Some(&t), &example_session(patient, 2.0))
        .expect(201)["id"]
        .as_i64()
        .unwrap();
    app.schedule(&t, patient, 5.0);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    let s = app.wait_session(&t, id, |s| s["status"] == "completed");

    // No token needed, as for /healthz.
    let (status, h, body) = app.get_bytes("/metrics", &[]);
    assert_eq!(status, 200);
    assert_eq!(
        h["content-type"],
        "text/plain; version=0.0.4; charset=utf-8"
    );
    let m = parse(&String::from_utf8(body).unwrap());
    // The same under /api/v1, where the OpenAPI document has it.
    let (status, h, _) = app.get_bytes("/api/v1/metrics", &[]);
    assert_eq!(status, 200);
    assert!(
        h["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/plain")
    );
    let r = "robot=\"robot-1\"";
    let get = |k: &str| *m.get(k).unwrap_or_else(|| panic!("no {k} in {m:?}"));
    assert_eq!(
        get(&format!("carpal_samples_written_total{{{r}}}")),
        s["samples"].as_f64().unwrap()
    );
    assert_eq!(get(&format!("carpal_samples_lost_total{{{r}}}")), 0.0);
    assert_eq!(
        get(&format!("carpal_storage_write_errors_total{{{r}}}")),
        0.0
    );
    assert_eq!(get(&format!("carpal_storage_ok{{{r}}}")), 1.0);
    assert!(get(&format!("carpal_loop_periods_total{{{r}}}")) >= 2000.0);
    assert_eq!(
        get(&format!("carpal_robot_state{{{r},state=\"idle\"}}")),
        1.0
    );
    assert_eq!(
        get(&format!("carpal_robot_state{{{r},state=\"running\"}}")),
        0.0
    );
    assert_eq!(get("carpal_logins_failed_total"), 1.0);
    assert_eq!(get("carpal_database_up"), 1.0);
    assert_eq!(
        get("carpal_records{kind=\"exercise\",status=\"completed\"}"),
        1.0
    );
    assert_eq!(
        get("carpal_records{kind=\"exercise\",status=\"scheduled\"}"),
        1.0
    );
    assert!(m.contains_key(&format!(
        "carpal_loop_wake_latency_microseconds{{{r},quantile=\"0.99\"}}"
    )));
}
