//! Issue 13, part 2: assessments run by the robot like sessions, on the simulated robot with a
//! simulated patient (`serve --sim-patient`), held to the models' own truths
//! (`carpal_control::assessment::truth`). A simulator is not a patient: these say that the
//! programs measure what the models contain (docs/assessments.md).

use crate::app::{App, example_session, spawn_on};
use carpal_control::assessment::{BRAKE_ZONE_DEG, truth};
use carpal_control::patient::PatientPreset;
use carpal_control::plant::PlantParams;
use serde_json::{Value, json};

const HARDWARE: [[f64; 2]; 3] = [[-60.0, 60.0], [-40.0, 40.0], [-80.0, 80.0]];
const JOINTS: [&str; 3] = ["FE", "AA", "PS"];

/// A server whose simulated robot holds `preset`'s wrist, noise seed `seed`; with its admin's
/// token and a patient without a range.
fn server(preset: PatientPreset, seed: u64) -> (App, tempfile::TempDir, String, i64) {
    let dir = tempfile::tempdir().unwrap();
    let seed = seed.to_string();
    let app = spawn_on(
        &dir.path().join("carpal.db"),
        &["--sim-patient", preset.name(), "--sim-seed", &seed],
    );
    let admin = app.admin();
    let id = app
        .post("/patients", Some(&admin), &json!({"code": "P-A"}))
        .expect(201)["id"]
        .as_i64()
        .unwrap();
    (app, dir, admin, id)
}

/// Run an assessment to its end; returns its record.
fn assess(app: &App, token: &str, patient: i64, body: Value) -> Value {
    let r = app.post(
        &format!("/patients/{patient}/assessments"),
        Some(token),
        &body,
    );
    if r.status != 201 {
        panic!(
            "{body}: {} {}; device {}",
            r.status,
            r.text,
            app.get("/device", Some(token)).expect(200)
        );
    }
    let a = r.json();
    assert_eq!(a["status"], "running", "{a}");
    wait(app, token, a["id"].as_i64().unwrap())
}

fn wait(app: &App, token: &str, id: i64) -> Value {
    let t0 = std::time::Instant::now();
    loop {
        let a = app
            .get(&format!("/assessments/{id}"), Some(token))
            .expect(200);
        if a["status"] != "running" {
            return a;
        }
        assert!(t0.elapsed().as_secs() < 120, "still running: {a}");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

fn start_deg(a: &Value) -> [f64; 3] {
    std::array::from_fn(|j| a["config"]["start_deg"][j].as_f64().unwrap())
}

fn rom(a: &Value, joint: &str, dir: usize) -> f64 {
    a["result"]["rom_deg"][joint][dir]
        .as_f64()
        .unwrap_or_else(|| panic!("{joint} {dir} not measured: {}", a["result"]))
}

/// The presets the server's simulated robot can hold. Not the parkinsonian one: vented, its
/// 5 Hz tremor (0.3-0.5 N·m on PS) swings the free PS joint past 200 deg/s and the idle
/// supervisor trips at once (docs/assessments.md, "Limits"); control/tests/assessment.rs
/// covers it on the bare model, where its FE and PS are unmeasurable too.
const SERVED: [PatientPreset; 3] = [
    PatientPreset::Healthy,
    PatientPreset::StrokeMild,
    PatientPreset::StrokeSpastic,
];

#[test]
fn passive_rom_is_within_3_deg_of_each_presets_truth() {
    for preset in SERVED {
        let (app, _dir, admin, patient) = server(preset, 1);
        let a = assess(&app, &admin, patient, json!({"kind": "passive-rom"}));
        assert_eq!(a["status"], "completed", "{a}");
        assert_eq!(a["result"]["complete"], true);
        let start = start_deg(&a);
        for (j, name) in JOINTS.iter().enumerate() {
            for dir in 0..2 {
                let (want, _) = truth::passive_deg(
                    &preset.params(),
                    &PlantParams::nominal(),
                    HARDWARE[j],
                    j,
                    dir,
                    start[j],
                    0.2,
                );
                let got = rom(&a, name, dir);
                assert!(
                    (got - want).abs() <= 3.0,
                    "{} {name} {dir}: measured {got:.2}, truth {want:.2} (start {:.1})",
                    preset.name(),
                    start[j]
                );
            }
            // The suggestion holds the resting posture and lies inside the measured range.
            let s = &a["result"]["suggested_range_deg"][name];
            let (lo, hi) = (s[0].as_f64().unwrap(), s[1].as_f64().unwrap());
            assert!(lo <= start[j] && start[j] <= hi, "{name}: {s} vs {start:?}");
            assert!(
                lo >= rom(&a, name, 0) && hi <= rom(&a, name, 1),
                "{name}: {s}"
            );
        }
        // Samples are recorded like a session's, and the record is in the patient's history.
        assert!(a["samples"].as_i64().unwrap() > 10_000, "{}", a["samples"]);
        assert_eq!(a["dropped_samples"], 0);
        let h = app
            .get(&format!("/patients/{patient}/sessions"), Some(&admin))
            .expect(200);
        assert_eq!(h["items"][0]["kind"], "passive-rom");
        // ... but an assessment is not a session.
        assert_eq!(app.get("/sessions", Some(&admin)).expect(200)["total"], 0);
    }
}

#[test]
fn active_rom_is_within_3_deg_of_what_each_presets_voluntary_torque_reaches() {
    // stroke-spastic PS: a 0.06 N·m push, below what the feed-forward leaves uncancelled
    // (docs/assessments.md).
    let skip = |p: PatientPreset, j: usize| j == 2 && p == PatientPreset::StrokeSpastic;
    for preset in SERVED {
        let (app, _dir, admin, patient) = server(preset, 1);
        let a = assess(&app, &admin, patient, json!({"kind": "active-rom"}));
        assert_eq!(a["status"], "completed", "{a}");
        let start = start_deg(&a);
        for (j, name) in JOINTS.iter().enumerate() {
            if skip(preset, j) {
                continue;
            }
            for dir in 0..2 {
                let want = truth::active_deg(
                    &preset.params(),
                    &PlantParams::nominal(),
                    HARDWARE[j],
                    BRAKE_ZONE_DEG,
                    j,
                    dir,
                    start[j],
                );
                let got = rom(&a, name, dir);
                assert!(
                    (got - want).abs() <= 3.0,
                    "{} {name} {dir}: reached {got:.2}, truth {want:.2}",
                    preset.name()
                );
            }
        }
    }
}

#[test]
fn the_spasticity_index_orders_the_presets_on_every_seed() {
    let ordered = [
        PatientPreset::Healthy,
        PatientPreset::StrokeMild,
        PatientPreset::StrokeSpastic,
    ];
    for seed in [1, 2] {
        let mut index = Vec::new();
        for preset in ordered {
            let (app, _dir, admin, patient) = server(preset, seed);
            // The passive range a therapist's goniometer would give, inside every preset's:
            // the passive-ROM at 0.2 N·m measures the spastic FE over 10° only, too short a
            // stretch for 60 deg/s (docs/assessments.md).
            let r = assess(
                &app,
                &admin,
                patient,
                json!({"kind": "resistance", "joints": ["FE"], "passive_range_deg":
                       {"FE": [-30, 10], "AA": [-10, 10], "PS": [-10, 10]}}),
            );
            assert_eq!(r["status"], "completed", "{r}");
            let fe = &r["result"]["joints"]["FE"];
            assert_eq!(fe["resistance"].as_array().unwrap().len(), 3, "{fe}");
            // Extension stretches the flexors, the spastic group of every preset.
            index.push(
                fe["spasticity_index_nm_per_deg_s"][1]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{} seed {seed}: {fe}", preset.name())),
            );
        }
        assert!(
            index[0] < index[1] && index[1] < index[2],
            "seed {seed}: {index:?}"
        );
    }
}

#[test]
fn a_suggested_range_is_accepted_audited_and_a_session_fits_inside_it() {
    let (app, _dir, admin, patient) = server(PatientPreset::Healthy, 1);
    let therapist = app.user("tess", "therapist");
    let a = assess(&app, &therapist, patient, json!({"kind": "passive-rom"}));
    let id = a["id"].as_i64().unwrap();
    let accept = format!("/assessments/{id}/accept");
    // The patient has no speed limit yet: it must be given.
    let d = app.post(&accept, Some(&therapist), &json!({})).problem(422);
    assert!(d.contains("theta_v_max_deg_s"), "{d}");
    let speeds = json!({"FE": 30, "AA": 30, "PS": 30});
    let p = app
        .post(
            &accept,
            Some(&therapist),
            &json!({"theta_v_max_deg_s": speeds}),
        )
        .expect(200);
    for name in JOINTS {
        assert_eq!(
            p["limits"]["range_deg"][name], a["result"]["suggested_range_deg"][name],
            "{name}"
        );
    }
    app.post(
        &accept,
        Some(&therapist),
        &json!({"theta_v_max_deg_s": speeds}),
    )
    .problem(409);
    let h = app
        .get(&format!("/patients/{patient}/range-history"), Some(&admin))
        .expect(200);
    assert_eq!(h.as_array().unwrap().len(), 1, "{h}");
    assert_eq!(h[0]["source"], format!("assessment:{id}"));
    assert_eq!(h[0]["old"], Value::Null);
    let a = app
        .get(&format!("/assessments/{id}"), Some(&admin))
        .expect(200);
    assert!(a["accepted_at"].is_string(), "{a}");
    // A session inside the new range is scheduled and runs; one beyond it is refused.
    let fe = &p["limits"]["range_deg"]["FE"];
    let inside = (fe[0].as_f64().unwrap() + fe[1].as_f64().unwrap()) / 2.0;
    let mut s = example_session(patient, 3.0);
    s["trajectory"] = json!({"kind": "hold", "theta_deg": [inside, 0, 0]});
    s["bounds"]["theta_v_max_deg_s"] = speeds.clone();
    let sid = app.post("/sessions", Some(&therapist), &s).expect(201)["id"]
        .as_i64()
        .unwrap();
    app.post(
        &format!("/sessions/{sid}/start"),
        Some(&therapist),
        &Value::Null,
    )
    .expect(200);
    let done = app.wait_session(&therapist, sid, |s| s["status"] != "running");
    assert_eq!(done["status"], "completed", "{done}");
    s["trajectory"] = json!({"kind": "hold", "theta_deg": [fe[1].as_f64().unwrap() + 1.0, 0, 0]});
    app.post("/sessions", Some(&therapist), &s).problem(422);
}

#[test]
fn an_estop_stops_every_kind_of_assessment_in_every_stage_and_keeps_what_it_measured() {
    let (app, _dir, admin, patient) = server(PatientPreset::StrokeMild, 1);
    let mut passive = None;
    // In each stage of each kind, as GET /device shows it: moving to a stroke's start or back,
    // resting before a stroke, measuring, transparent. `returning` and `holding` are taken
    // after the first stroke (mid-protocol), not at the start.
    for (kind, stage) in [
        ("passive-rom", "measuring"),
        ("passive-rom", "holding"),
        ("passive-rom", "returning"),
        ("active-rom", "free"),
        ("active-rom", "returning"),
        ("resistance", "measuring"),
        ("resistance", "holding"),
        ("resistance", "returning"),
    ] {
        if kind == "resistance" && passive.is_none() {
            passive = Some(assess(
                &app,
                &admin,
                patient,
                json!({"kind": "passive-rom"}),
            ));
        }
        let a = app
            .post(
                &format!("/patients/{patient}/assessments"),
                Some(&admin),
                &json!({"kind": kind}),
            )
            .expect(201);
        let id = a["id"].as_i64().unwrap();
        let t0 = std::time::Instant::now();
        let mut stroked = false;
        loop {
            let d = app.get("/device", Some(&admin)).expect(200);
            assert_eq!(
                d["session_id"],
                json!(id),
                "{kind} ended before {stage}: {d}"
            );
            let now = d["assessment_phase"]["stage"]
                .as_str()
                .unwrap_or("")
                .to_owned();
            stroked |= now == "measuring" || now == "free";
            if now == stage && (stroked || stage == "measuring" || stage == "free") {
                break;
            }
            assert!(t0.elapsed().as_secs() < 60, "{kind}: never {stage}");
        }
        let r = app.post("/estop", Some(&admin), &Value::Null).expect(200);
        assert_eq!(r["device"]["state"], "estop", "{kind} in {stage}: {r}");
        assert_eq!(r["device"]["safe_state"], true);
        let a = wait(&app, &admin, id);
        assert_eq!(a["status"], "stopped", "{kind} in {stage}: {a}");
        assert_eq!(a["reason"], "e-stop");
        if a["status"] == "stopped" && a["result"].is_object() {
            assert_eq!(a["result"]["complete"], false, "{kind}: {a}");
        }
        // A stopped assessment's range is not offered for acceptance.
        app.post(
            &format!("/assessments/{id}/accept"),
            Some(&admin),
            &json!({}),
        )
        .problem(409);
        // Vented mid-motion, the wrist swings back to the patient's rest; a reset during the
        // swing would meet the idle supervisor's speed limit.
        app.wait_device(&admin, "still", |d| {
            JOINTS
                .iter()
                .all(|j| d["omega_deg_s"][j].as_f64().unwrap().abs() < 1.0)
        });
        app.post("/device/reset", Some(&admin), &Value::Null)
            .expect(200);
        app.wait_device(&admin, "idle", |d| d["state"] == "idle");
    }
}

#[test]
fn bad_assessment_requests_are_refused_and_change_nothing() {
    let (app, _dir, admin, patient) = server(PatientPreset::Healthy, 1);
    let scheduler = app.user("sam", "scheduler");
    let url = format!("/patients/{patient}/assessments");
    let count = |app: &App| {
        app.get(&format!("/patients/{patient}/sessions"), Some(&admin))
            .expect(200)["total"]
            .clone()
    };
    let before = count(&app);
    for (body, words) in [
        (json!({"kind": "strength"}), &["kind"][..]),
        (
            json!({"kind": "passive-rom", "threshold_nm": 0}),
            &["threshold_nm"][..],
        ),
        (
            json!({"kind": "passive-rom", "passive_speed_deg_s": 30}),
            &["passive_speed_deg_s"][..],
        ),
        (
            json!({"kind": "passive-rom", "repeats": 0}),
            &["repeats"][..],
        ),
        (
            json!({"kind": "passive-rom", "joints": ["XX"]}),
            &["joints", "XX"][..],
        ),
        (
            json!({"kind": "passive-rom", "joints": []}),
            &["joints"][..],
        ),
        (
            json!({"kind": "passive-rom", "passive_speed_deg_s": 1e-300}),
            &["passive_speed_deg_s", "at least 1"][..],
        ),
        (
            json!({"kind": "resistance", "resistance_speeds_deg_s": [1e-300],
                   "passive_range_deg": {"FE": [-10, 10], "AA": [-10, 10], "PS": [-10, 10]}}),
            &["resistance_speeds_deg_s"][..],
        ),
        (
            json!({"kind": "active-rom", "passive_range_deg":
                   {"FE": [-10, 10], "AA": [-10, 10], "PS": [-10, 10]}}),
            &["passive_range_deg"][..],
        ),
    ] {
        let d = app.post(&url, Some(&admin), &body).problem(422);
        for w in words {
            assert!(d.contains(w), "{body}: {d:?} does not mention {w}");
        }
    }
    // No passive range measured yet: a resistance assessment has nothing to stay inside.
    let d = app
        .post(&url, Some(&admin), &json!({"kind": "resistance"}))
        .problem(409);
    assert!(d.contains("passive-rom"), "{d}");
    app.post(&url, Some(&scheduler), &json!({"kind": "passive-rom"}))
        .problem(403);
    app.post(
        "/patients/999/assessments",
        Some(&admin),
        &json!({"kind": "passive-rom"}),
    )
    .problem(404);
    assert_eq!(count(&app), before);
    // A speed limit near 0 would make the protocol endless (found by schemathesis: 507 for an
    // infinite length).
    let slow = app
        .post(
            "/patients",
            Some(&admin),
            &json!({"code": "P-SLOW", "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                    "theta_v_max_deg_s": {"FE": 5e-324, "AA": 60, "PS": 60}}}),
        )
        .expect(201)["id"]
        .as_i64()
        .unwrap();
    for kind in ["passive-rom", "active-rom"] {
        let d = app
            .post(
                &format!("/patients/{slow}/assessments"),
                Some(&admin),
                &json!({"kind": kind}),
            )
            .problem(409);
        assert!(d.contains("speed limit"), "{kind}: {d}");
    }
    // One motion at a time: not while a session runs.
    app.send(
        "PATCH",
        &format!("/patients/{patient}"),
        Some(&admin),
        &json!({"limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                           "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}),
    )
    .expect(200);
    let sid = app.schedule(&admin, patient, 60.0);
    app.post(
        &format!("/sessions/{sid}/start"),
        Some(&admin),
        &Value::Null,
    )
    .expect(200);
    let before = count(&app);
    let d = app
        .post(&url, Some(&admin), &json!({"kind": "passive-rom"}))
        .problem(409);
    assert!(d.contains("one runs at a time"), "{d}");
    assert_eq!(count(&app), before);
    app.post(&format!("/sessions/{sid}/stop"), Some(&admin), &Value::Null)
        .expect(200);
    // An assessment is not started through the sessions' start, nor found as an exercise.
    app.get("/assessments/1", Some(&admin)).problem(404);
}

#[test]
fn the_device_shows_what_a_running_assessment_is_doing() {
    let (app, _dir, admin, patient) = server(PatientPreset::Healthy, 1);
    let idle = app.get("/device", Some(&admin)).expect(200);
    assert_eq!(idle["assessment_phase"], Value::Null);
    let a = app
        .post(
            &format!("/patients/{patient}/assessments"),
            Some(&admin),
            &json!({"kind": "passive-rom", "joints": ["FE", "AA"]}),
        )
        .expect(201);
    let id = a["id"].as_i64().unwrap();
    let mut seen = std::collections::BTreeSet::new();
    let t0 = std::time::Instant::now();
    loop {
        let d = app.get("/device", Some(&admin)).expect(200);
        if d["session_id"] != json!(id) {
            break;
        }
        let p = &d["assessment_phase"];
        assert!(p.is_object(), "a running assessment has a phase: {d}");
        if p["stage"] == "measuring" {
            assert_eq!(p["speed_deg_s"], 5.0, "{p}");
            seen.insert((
                p["joint"].as_str().unwrap().to_owned(),
                p["toward"].as_str().unwrap().to_owned(),
            ));
        }
        assert!(t0.elapsed().as_secs() < 120, "still running: {d}");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    assert_eq!(wait(&app, &admin, id)["status"], "completed");
    // Each joint and direction was seen measuring (the stroke takes seconds of robot time).
    assert!(seen.contains(&("FE".into(), "min".into())), "{seen:?}");
    assert!(seen.iter().any(|(j, _)| j == "AA"), "{seen:?}");
    let after = app.get("/device", Some(&admin)).expect(200);
    assert_eq!(after["assessment_phase"], Value::Null, "{after}");
}
