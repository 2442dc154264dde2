//! Issue 15: the stored decimated series and retention. An ended session's series answers the
//! report's coarse plots exactly as its raw samples would; `--keep-raw-samples-days` removes the
//! raw samples of old records and keeps their metrics and that series.

use crate::app::{App, csv_table, execute_on, spawn_on};
use serde_json::{Value, json};

/// Every row of a session's samples CSV, by column name.
fn samples(app: &App, token: &str, id: i64) -> (Vec<String>, Vec<Vec<f64>>) {
    let bearer = format!("Bearer {token}");
    let (status, _, body) = app.get_bytes(
        &format!("/api/v1/sessions/{id}/samples.csv"),
        &[("Authorization", bearer.as_str())],
    );
    assert_eq!(status, 200);
    let text = String::from_utf8(body).unwrap();
    let table = csv_table(&text);
    let names = table.lines().next().unwrap().split(',').map(str::to_owned);
    let rows = table.lines().skip(1);
    (
        names.collect(),
        rows.map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
            .collect(),
    )
}

/// Min and max of each `per` rows of column `c`, the one that came first first (the first of
/// equal values), as the server's decimation promises.
fn decimate(rows: &[Vec<f64>], c: usize, per: usize) -> Vec<f64> {
    let mut out = Vec::new();
    for col in rows.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, r) in col.iter().enumerate() {
            if r[c] < col[lo][c] {
                lo = i;
            }
            if r[c] > col[hi][c] {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.extend([col[a][c], col[b][c]]);
    }
    out
}

#[test]
fn old_raw_samples_go_and_the_metrics_and_the_decimated_series_stay() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("retention.db");
    let app = spawn_on(&db, &[]);
    let t = app.admin();
    let patient = app.patient(&t, "P-RET");
    let run = |seconds: f64| {
        let id = app.schedule(&t, patient, seconds);
        app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
            .expect(200);
        app.wait_session(&t, id, |s| s["status"] == "completed");
        id
    };
    let (old, recent) = (run(5.5), run(2.0));
    let before = app.get(&format!("/sessions/{old}"), Some(&t)).expect(200);
    let (names, rows) = samples(&app, &t, old);
    assert_eq!(rows.len() as i64, before["samples"].as_i64().unwrap());
    let coarse = |app: &App, columns: usize| {
        app.get(
            &format!("/sessions/{old}/samples/decimated?columns={columns}"),
            Some(&t),
        )
        .expect(200)
    };
    // 5 500 samples in 3 columns: 1 834 a column, rounded up to 2 000 (a multiple of the stored
    // series' 250), read from the stored series; the same numbers as from the raw rows.
    let d = coarse(&app, 3);
    assert_eq!(d["samples"], rows.len());
    assert_eq!(d["per_column"], 2000);
    for name in [
        "t_s",
        "theta_deg_FE",
        "theta_d_deg_AA",
        "u_bar_PS",
        "d_hat_deg_s2_FE",
    ] {
        let c = names.iter().position(|x| x == name).unwrap();
        let want = decimate(&rows, c, 2000);
        let got: Vec<f64> = if name == "t_s" {
            serde_json::from_value(d["t_s"].clone()).unwrap()
        } else {
            serde_json::from_value(d["channels"][name].clone()).unwrap()
        };
        if name == "t_s" {
            // Times: each column's first and last.
            let ends: Vec<f64> = rows
                .chunks(2000)
                .flat_map(|r| [r[0][c], r[r.len() - 1][c]])
                .collect();
            assert_eq!(got, ends);
        } else {
            assert_eq!(got, want, "{name}");
        }
    }
    drop(app);

    // Make the first session 40 days old, and take its stored series away: the retention sweep
    // makes it again from the raw samples before it removes them.
    let started = "2020-01-01T00:00:00.000Z";
    let sql = format!("UPDATE sessions SET started_at = '{started}' WHERE id = $1");
    assert_eq!(execute_on(&db, &sql, &sql, old), 1);
    let sql = "DELETE FROM session_envelopes WHERE session_id = $1";
    assert_eq!(execute_on(&db, sql, sql, old), 1);
    let app = spawn_on(&db, &["--keep-raw-samples-days", "30"]);
    let t = app.admin();
    let t0 = std::time::Instant::now();
    let detail = loop {
        let r = app.get(&format!("/sessions/{old}/samples.csv"), Some(&t));
        if r.status == 410 {
            break r.problem(410);
        }
        assert_eq!(r.status, 200, "{}", r.text);
        assert!(t0.elapsed().as_secs() < 30, "raw samples still there");
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert!(
        detail.contains("retention") && detail.contains("decimated"),
        "{detail}"
    );
    // What the record keeps: the same metrics and counts, and the same series.
    let after = app.get(&format!("/sessions/{old}"), Some(&t)).expect(200);
    for key in ["metrics", "samples", "status", "outcomes"] {
        assert_eq!(after[key], before[key], "{key}");
    }
    assert!(before["raw_samples_removed_at"].is_null(), "{before}");
    let removed = after["raw_samples_removed_at"]
        .as_str()
        .expect("when they went");
    assert!(detail.contains(removed), "{detail}");
    assert_eq!(coarse(&app, 3), d);
    // A plot finer than the stored series gets the stored series' columns.
    let fine = coarse(&app, 1200);
    assert_eq!(fine["per_column"], 250);
    assert_eq!(fine["t_s"].as_array().unwrap().len(), 2 * 22);
    // The recent session keeps its raw samples.
    let (_, recent_rows) = samples(&app, &t, recent);
    assert_eq!(recent_rows.len(), 2000);
    // Bad retention settings are refused at start.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_carpal"))
        .args(["serve", "--keep-raw-samples-days", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("keep-raw-samples-days"),
        "{}",
        json!(String::from_utf8_lossy(&out.stderr))
    );
}
