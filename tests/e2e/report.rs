//! Issue 14, part 3: what a report reads. The samples CSV is named after the patient and the
//! date and opens with a comment saying what it is; the decimated series (min/max per column)
//! keeps every excursion of the full-rate samples it stands for.

use crate::app::{csv_table, spawn_app};
use serde_json::{Value, json};

#[test]
fn the_csv_is_named_for_its_patient_and_date_and_the_decimated_series_keeps_every_extreme() {
    let app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P 7/x");
    let s = app
        .post(
            "/sessions",
            Some(&admin),
            &json!({"patient_id": patient, "exercises": [
                {"exercise": "flexion-extension", "peak_speed_deg_s": 40, "repetitions": 1}]}),
        )
        .expect(201);
    let id = s["id"].as_i64().unwrap();
    app.post(&format!("/sessions/{id}/start"), Some(&admin), &Value::Null)
        .expect(200);
    let done = app.wait_session(&admin, id, |s| s["status"] != "running");
    assert_eq!(done["status"], "completed", "{done}");
    let bearer = format!("Bearer {admin}");
    let (status, h, body) = app.get_bytes(
        &format!("/api/v1/sessions/{id}/samples.csv"),
        &[("Authorization", bearer.as_str())],
    );
    assert_eq!(status, 200);
    let date = &done["started_at"].as_str().unwrap()[..10];
    assert_eq!(
        h["content-disposition"],
        format!("attachment; filename=\"P_7_x_{date}_session-{id}.csv\"")
    );
    // Asked for gzip, the same bytes come compressed (issue 15: CSV export streams, with gzip
    // when the client asks).
    let (status, hz, zipped) = app.get_bytes(
        &format!("/api/v1/sessions/{id}/samples.csv"),
        &[
            ("Authorization", bearer.as_str()),
            ("Accept-Encoding", "gzip"),
        ],
    );
    assert_eq!(status, 200);
    assert_eq!(hz["content-encoding"], "gzip");
    assert!(hz.get("content-length").is_none(), "streamed: {hz:?}");
    let mut unzipped = Vec::new();
    std::io::Read::read_to_end(
        &mut flate2::read::GzDecoder::new(&zipped[..]),
        &mut unzipped,
    )
    .unwrap();
    assert_eq!(unzipped, body);
    assert!(
        zipped.len() * 2 < body.len(),
        "{} bytes of gzip for {} of CSV",
        zipped.len(),
        body.len()
    );
    let text = String::from_utf8(body).unwrap();
    let comment = text.lines().next().unwrap();
    for want in [
        format!("# Carpal session {id}; patient P 7/x; started {date}"),
        "Wrist flexion and extension: 80% of flexion (to -24 deg)".into(),
        "controller dlfnn-ntsmc".into(),
        "angles in deg".into(),
    ] {
        assert!(comment.contains(&want), "{want:?} in {comment}");
    }
    // The full-rate rows, by column name.
    let table = csv_table(&text);
    let names: Vec<&str> = table.lines().next().unwrap().split(',').collect();
    let rows: Vec<Vec<f64>> = table
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let n = rows.len();
    assert_eq!(n as i64, done["samples"].as_i64().unwrap());

    let d = app
        .get(
            &format!("/sessions/{id}/samples/decimated?columns=100"),
            Some(&admin),
        )
        .expect(200);
    let per = d["per_column"].as_u64().unwrap() as usize;
    assert_eq!(per, n.div_ceil(100));
    assert_eq!(d["samples"], n);
    for name in [
        "theta_deg_FE",
        "theta_d_deg_FE",
        "e1_deg_AA",
        "u_bar_PS",
        "d_hat_deg_s2_FE",
    ] {
        let c = names.iter().position(|x| *x == name).unwrap();
        let got: Vec<f64> = d["channels"][name]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(got.len(), 2 * n.div_ceil(per), "{name}");
        for (col, rows) in rows.chunks(per).enumerate() {
            let v: Vec<f64> = rows.iter().map(|r| r[c]).collect();
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let mut pair = [got[2 * col], got[2 * col + 1]];
            pair.sort_by(f64::total_cmp);
            assert_eq!(pair, [lo, hi], "{name}, column {col}");
        }
    }
    let t = d["t_s"].as_array().unwrap();
    assert_eq!(t[0].as_f64().unwrap(), rows[0][1]);
    assert_eq!(t[t.len() - 1].as_f64().unwrap(), rows[n - 1][1]);
    // Who started it and who signed its notes, for the report.
    let t = app.user("thera", "therapist");
    assert_eq!(done["signed"]["started_by"], "admin");
    assert!(done["signed"]["notes_by"].is_null());
    app.send(
        "PUT",
        &format!("/sessions/{id}/notes"),
        Some(&t),
        &json!({"pain_before": 1, "text": "went well"}),
    )
    .expect(200);
    let signed = app
        .get(&format!("/sessions/{id}"), Some(&admin))
        .expect(200)["signed"]
        .clone();
    assert_eq!(signed["notes_by"], "thera", "{signed}");
    assert!(
        signed["notes_at"].as_str().unwrap().starts_with(date),
        "{signed}"
    );
    // Bad settings, an unknown session, a role that may not export.
    app.get(
        &format!("/sessions/{id}/samples/decimated?columns=1"),
        Some(&admin),
    )
    .problem(422);
    app.get(
        &format!("/sessions/{id}/samples/decimated?rows=1"),
        Some(&admin),
    )
    .problem(400);
    app.get("/sessions/999/samples/decimated", Some(&admin))
        .problem(404);
    let sched = app.user("sched", "scheduler");
    app.get(&format!("/sessions/{id}/samples/decimated"), Some(&sched))
        .problem(403);
}
