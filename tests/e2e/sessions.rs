//! Sessions end to end: schedule, start, watch, finish, stop, e-stop, export.

use crate::app::{example_session, frames_until, spawn_app};
use serde_json::{Value, json};
use tungstenite::Message;

const METRIC_FIELDS: [&str; 6] = [
    "e_m_deg",
    "t_s_s",
    "rmse_deg",
    "band_deg",
    "violations",
    "max_abs_u_bar",
];

fn csv_rows(text: &str) -> Vec<Vec<f64>> {
    crate::app::csv_table(text)
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().expect("a number")).collect())
        .collect()
}

#[test]
fn a_session_is_scheduled_started_watched_finished_and_kept() {
    let app = spawn_app();
    let t = app.user("tess", "therapist");
    let patient = app.patient(&t, "P-001");
    let id = app.schedule(&t, patient, 20.0);
    let mut ws = app.live(&t);
    let hello = frames_until(&mut ws, |f| f["type"] == "hello");
    assert_eq!(hello[0]["device"]["state"], "idle");
    assert_eq!(hello[0]["device"]["safe_state"], true);

    let started = app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null);
    assert_eq!(started.expect(200)["status"], "running");

    // Live: sample frames of this session, in order, then the end.
    let frames = frames_until(&mut ws, |f| {
        f["type"] == "state" && f["status"] == "completed"
    });
    let samples: Vec<&Value> = frames.iter().filter(|f| f["type"] == "samples").collect();
    assert!(!samples.is_empty(), "no sample frames");
    let mut next_k = samples[0]["k0"].as_u64().unwrap();
    for f in &samples {
        assert_eq!(f["session_id"], id);
        assert_eq!(f["k0"].as_u64().unwrap(), next_k, "frames are consecutive");
        let n = f["t_s"].as_array().unwrap().len();
        for field in [
            "theta_d_deg",
            "theta_deg",
            "e1_deg",
            "u_bar",
            "d_hat_deg_s2",
        ] {
            for j in ["FE", "AA", "PS"] {
                assert_eq!(f[field][j].as_array().unwrap().len(), n, "{field} {j}");
            }
        }
        next_k += n as u64;
    }
    assert_eq!(next_k, 20_000, "every sample reached the live stream");

    // Stored: status, metrics with the `carpal simulate` fields, timing, every sample.
    let s = app.wait_session(&t, id, |s| s["status"] == "completed");
    assert_eq!(s["samples"], 20_000);
    assert_eq!(s["dropped_samples"], 0);
    assert_eq!(s["timing"]["periods"], 20_000);
    for j in ["FE", "AA", "PS"] {
        for f in METRIC_FIELDS {
            assert!(
                s["metrics"][j][f].is_number(),
                "{j}.{f} in {}",
                s["metrics"]
            );
        }
    }
    let rmse = s["metrics"]["FE"]["rmse_deg"].as_f64().unwrap();
    assert!(rmse > 0.0 && rmse < 0.2, "FE RMSE {rmse}");

    // History, newest first, with the metrics.
    let second = app.schedule(&t, patient, 5.0);
    let h = app
        .get(&format!("/patients/{patient}/sessions?limit=1"), Some(&t))
        .expect(200);
    assert_eq!(h["total"], 2);
    assert_eq!(h["items"].as_array().unwrap().len(), 1);
    let h = app
        .get(&format!("/patients/{patient}/sessions"), Some(&t))
        .expect(200);
    let ids: Vec<i64> = h["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_i64().unwrap())
        .collect();
    assert_eq!(ids, [second, id], "same scheduled time: newest first");
    assert_eq!(h["items"][1]["metrics"], s["metrics"]);
    let done = app.get("/sessions?status=completed", Some(&t)).expect(200);
    assert_eq!(done["total"], 1);

    // Export: every sample, at full rate, matching the live stream's first frame.
    let csv = app.get(&format!("/sessions/{id}/samples.csv"), Some(&t));
    assert_eq!(csv.status, 200);
    assert!(csv.content_type.starts_with("text/csv"));
    assert!(crate::app::csv_table(&csv.text).starts_with("k,t_s,theta_d_deg_FE,"));
    let rows = csv_rows(&csv.text);
    assert_eq!(rows.len(), 20_000);
    assert!(rows.iter().enumerate().all(|(i, r)| r[0] == i as f64));
    let first = samples[0];
    let k0 = first["k0"].as_u64().unwrap() as usize;
    let fe_theta = first["theta_deg"]["FE"][0].as_f64().unwrap();
    // Columns: k, t, θd×3, θ×3 → θ_FE is column 5.
    assert_eq!(rows[k0][5], fe_theta);

    // The audit log has the login, the start and the export, by the therapist.
    let admin = app.admin();
    let log = app.get("/audit", Some(&admin)).expect(200);
    let tess = app.get("/me", Some(&t)).expect(200)["id"].clone();
    let target = format!("session:{id}");
    for action in ["login", "start", "export"] {
        assert!(
            log.as_array().unwrap().iter().any(|e| e["action"] == action
                && e["user_id"] == tess
                && (action == "login" || e["target"] == target.as_str())),
            "{action} not in {log}"
        );
    }
    app.get("/audit", Some(&t)).problem(403);
}

#[test]
fn estop_ends_a_running_session_stopped_with_the_robot_safe_and_latches() {
    let app = spawn_app();
    let t = app.user("tess", "therapist");
    let patient = app.patient(&t, "P-002");
    let id = app.schedule(&t, patient, 1800.0);
    let next = app.schedule(&t, patient, 2.0);
    let mut ws = app.live(&t);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    frames_until(&mut ws, |f| f["type"] == "samples");
    let device = app.get("/device", Some(&t)).expect(200);
    assert_eq!(device["state"], "running");
    assert_eq!(device["safe_state"], false);

    let e = app.post("/estop", Some(&t), &Value::Null).expect(200);
    assert_eq!(e["device"]["state"], "estop");
    assert!(e["latency_ms"].as_f64().unwrap() < 1000.0);
    let s = app.wait_session(&t, id, |s| s["status"] != "running");
    assert_eq!(s["status"], "stopped");
    assert_eq!(s["reason"], "e-stop");
    let n = s["samples"].as_i64().unwrap();
    assert!(n > 0 && n < 1_800_000, "{n} samples");
    let csv = app.get(&format!("/sessions/{id}/samples.csv"), Some(&t));
    assert_eq!(csv_rows(&csv.text).len() as i64, n, "every sample kept");
    frames_until(&mut ws, |f| {
        f["type"] == "state" && f["status"] == "stopped"
    });

    // The robot vents and stays so; starts are refused until a reset.
    let device = app.get("/device", Some(&t)).expect(200);
    assert_eq!(device["state"], "estop");
    assert_eq!(device["safe_state"], true);
    let refused = app.post(&format!("/sessions/{next}/start"), Some(&t), &Value::Null);
    assert!(refused.problem(409).contains("reset"));
    assert_eq!(
        app.get(&format!("/sessions/{next}"), Some(&t)).expect(200)["status"],
        "scheduled",
        "a refused start changes nothing"
    );
    let r = app
        .post("/device/reset", Some(&t), &Value::Null)
        .expect(200);
    assert_eq!(r["state"], "idle");
    assert_eq!(r["safe_state"], true, "a reset never starts motion");
    app.post(&format!("/sessions/{next}/start"), Some(&t), &Value::Null)
        .expect(200);
    app.wait_session(&t, next, |s| s["status"] == "completed");
}

#[test]
fn a_stop_request_or_a_websocket_estop_ends_the_session_stopped() {
    let app = spawn_app();
    let t = app.user("tess", "therapist");
    let patient = app.patient(&t, "P-003");

    let id = app.schedule(&t, patient, 1800.0);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    let s = app
        .post(&format!("/sessions/{id}/stop"), Some(&t), &Value::Null)
        .expect(200);
    assert_eq!(s["status"], "stopped");
    assert_eq!(s["reason"], Value::Null);
    assert!(s["samples"].as_i64().unwrap() > 0);
    crate::app::assert_metrics_as_far_as_it_ran(&s);
    assert_eq!(app.get("/device", Some(&t)).expect(200)["state"], "idle");

    let id = app.schedule(&t, patient, 1800.0);
    let mut ws = app.live(&t);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    frames_until(&mut ws, |f| f["type"] == "samples");
    ws.send(Message::text(json!({"type": "estop"}).to_string()))
        .unwrap();
    let f = frames_until(&mut ws, |f| f["type"] == "estop");
    assert_eq!(f.last().unwrap()["ok"], true);
    let s = app.wait_session(&t, id, |s| s["status"] != "running");
    assert_eq!(
        (s["status"].as_str(), s["reason"].as_str()),
        (Some("stopped"), Some("e-stop"))
    );
}

#[test]
fn a_supervisor_fault_ends_the_session_faulted_with_its_reason_and_keeps_the_samples() {
    let app = spawn_app();
    let t = app.user("tess", "therapist");
    // A hold at the edge of a 10 deg range is allowed (θd never leaves it), but the measured
    // angle does, by the sensor's 0.1 deg quantum and the tracking error, and the supervisor
    // trips (the controller's bounds are on the error and allow it).
    let patient = app.post(
        "/patients",
        Some(&t),
        &json!({"code": "P-004", "limits": {
            "theta_max_deg": {"FE": 10, "AA": 20, "PS": 40},
            "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}),
    );
    let patient = patient.expect(201)["id"].as_i64().unwrap();
    let mut body = example_session(patient, 30.0);
    body["trajectory"] = json!({"kind": "hold", "theta_deg": [10.0, 0, 0]});
    let id = app.post("/sessions", Some(&t), &body).expect(201)["id"]
        .as_i64()
        .unwrap();
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    let s = app.wait_session(&t, id, |s| s["status"] != "running");
    assert_eq!(s["status"], "faulted", "{s}");
    assert!(
        s["reason"]
            .as_str()
            .unwrap()
            .contains("FE left its range of motion"),
        "{s}"
    );
    let n = s["samples"].as_i64().unwrap();
    assert!(n > 0);
    let csv = app.get(&format!("/sessions/{id}/samples.csv"), Some(&t));
    let rows = csv_rows(&csv.text);
    assert_eq!(rows.len() as i64, n);
    assert!(
        rows.iter().all(|r| r[5].abs() <= 10.0),
        "samples before the fault are in range"
    );
    let d = app.get("/device", Some(&t)).expect(200);
    assert_eq!(
        (d["state"].as_str(), d["safe_state"].as_bool()),
        (Some("faulted"), Some(true))
    );
}
