//! Robots (issue 15): every node drives one robot, registered with a heartbeat; records are
//! for a robot and only its node starts them; a dead node's running record becomes
//! `interrupted` when its heartbeat lapses. The tests of several nodes need a database they
//! share, PostgreSQL (`CARPAL_TEST_POSTGRES`); on the SQLite run they say so and return.

use crate::app::{App, example_session, postgres, spawn_app, spawn_on};
use serde_json::{Value, json};
use std::time::{Duration, Instant};

fn robots(app: &App, t: &str) -> Vec<Value> {
    app.get("/robots", Some(t))
        .expect(200)
        .as_array()
        .unwrap()
        .clone()
}

fn robot<'a>(list: &'a [Value], name: &str) -> &'a Value {
    list.iter()
        .find(|r| r["name"] == name)
        .unwrap_or_else(|| panic!("no robot {name} in {list:?}"))
}

/// Poll `GET /robots` on `app` until robot `name` satisfies `want` (30 s at most).
fn wait_robot(app: &App, t: &str, name: &str, want: impl Fn(&Value) -> bool) -> Value {
    let t0 = Instant::now();
    loop {
        let list = robots(app, t);
        let r = robot(&list, name).clone();
        if want(&r) {
            return r;
        }
        assert!(t0.elapsed() < Duration::from_secs(30), "robot {name}: {r}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn session_for(app: &App, t: &str, patient: i64, seconds: f64, robot: &str) -> i64 {
    let mut body = example_session(patient, seconds);
    body["robot"] = json!(robot);
    let s = app.post("/sessions", Some(t), &body).expect(201);
    assert_eq!(s["robot"], robot, "{s}");
    s["id"].as_i64().unwrap()
}

/// Whether this run has a shared database; if not, say so.
fn shared_database(test: &str) -> bool {
    let pg = postgres().is_some();
    if !pg {
        eprintln!("{test}: needs nodes sharing a database: checked on the PostgreSQL run");
    }
    pg
}

#[test]
fn the_nodes_robot_is_listed_and_records_are_for_it() {
    let app = spawn_app();
    let t = app.admin();
    let list = robots(&app, &t);
    assert_eq!(list.len(), 1, "{list:?}");
    let r = &list[0];
    assert_eq!(r["name"], "robot-1", "the default --robot: {r}");
    assert_eq!(r["state"], "idle", "{r}");
    assert_eq!(r["this_node"], true, "{r}");
    assert_eq!(r["node_url"], app.base, "{r}");
    assert!(r["heartbeat_age_s"].as_f64().unwrap() < 5.0, "{r}");

    let patient = app.patient(&t, "P-700");
    // With one robot, `robot` may be left out.
    let id = app.schedule(&t, patient, 1800.0);
    let s = app.get(&format!("/sessions/{id}"), Some(&t)).expect(200);
    assert_eq!(s["robot"], "robot-1", "{s}");
    // A robot that does not exist is a 422 naming the field, and nothing is made.
    let mut body = example_session(patient, 10.0);
    body["robot"] = json!("robot-9");
    let r = app.post("/sessions", Some(&t), &body);
    let d = r.problem(422);
    assert_eq!(r.json()["field"], "robot", "{}", r.text);
    assert!(d.contains("robot-9") && d.contains("robot-1"), "{d}");
    let n = app.get("/sessions", Some(&t)).expect(200)["total"].clone();
    assert_eq!(n, 1);

    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    let r = wait_robot(&app, &t, "robot-1", |r| r["state"] == "running");
    assert_eq!(r["session_id"], id, "{r}");
    assert_eq!(r["patient_id"], patient, "{r}");
    app.post(&format!("/sessions/{id}/stop"), Some(&t), &Value::Null)
        .expect(200);
    wait_robot(&app, &t, "robot-1", |r| {
        r["state"] == "idle" && r["session_id"].is_null()
    });
    // A repeat is for the same robot.
    let again = app
        .post(&format!("/sessions/{id}/repeat"), Some(&t), &json!({}))
        .expect(201);
    assert_eq!(again["robot"], "robot-1", "{again}");
}

#[test]
fn two_nodes_racing_to_start_one_session_exactly_one_starts_it_and_an_estop_stays_on_its_robot() {
    if !shared_database("two_nodes_racing_to_start_one_session") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("clinic.db");
    let a = spawn_on(&db, &["--robot", "robot-a"]);
    let b = spawn_on(&db, &["--robot", "robot-b"]);
    let (ta, tb) = (a.admin(), b.admin());
    let list = robots(&b, &tb);
    assert_eq!(list.len(), 2, "{list:?}");
    assert_eq!(robot(&list, "robot-a")["this_node"], false);
    assert_eq!(robot(&list, "robot-b")["this_node"], true);
    assert_eq!(robot(&list, "robot-a")["node_url"], a.base);

    let patient = a.patient(&ta, "P-701");
    let other = b.patient(&tb, "P-702");
    // With two robots a session must name one.
    let r = b.post("/sessions", Some(&tb), &example_session(patient, 10.0));
    r.problem(422);
    assert_eq!(r.json()["field"], "robot");
    // Scheduled through robot-b's node, for robot-a.
    let id = session_for(&b, &tb, patient, 1800.0, "robot-a");
    for round in 0..4 {
        let statuses = std::thread::scope(|s| {
            let on_a =
                s.spawn(|| a.post(&format!("/sessions/{id}/start"), Some(&ta), &Value::Null));
            let on_b =
                s.spawn(|| b.post(&format!("/sessions/{id}/start"), Some(&tb), &Value::Null));
            [on_a.join().unwrap(), on_b.join().unwrap()]
        });
        let ok: Vec<&crate::app::Reply> = statuses.iter().filter(|r| r.status == 200).collect();
        if round == 0 {
            assert_eq!(ok.len(), 1, "exactly one start: {statuses:?}");
            assert_eq!(
                statuses[0].status, 200,
                "robot-a's node starts it: {statuses:?}"
            );
            let why = statuses[1].problem(409);
            assert!(why.contains("robot-a") && why.contains(&a.base), "{why}");
        } else {
            // Running now: neither node starts it again.
            assert!(ok.is_empty(), "{statuses:?}");
        }
    }
    let s = b.get(&format!("/sessions/{id}"), Some(&tb)).expect(200);
    assert_eq!(s["status"], "running", "{s}");
    // robot-b's node sees robot-a running it within a heartbeat or two.
    wait_robot(&b, &tb, "robot-a", |r| {
        r["state"] == "running" && r["session_id"] == id
    });
    assert_eq!(b.get("/device", Some(&tb)).expect(200)["state"], "idle");
    // A session on robot-b runs beside it; robot-a's e-stop does not touch it.
    let on_b = session_for(&a, &ta, other, 1800.0, "robot-b");
    b.post(&format!("/sessions/{on_b}/start"), Some(&tb), &Value::Null)
        .expect(200);
    a.post("/estop", Some(&ta), &Value::Null).expect(200);
    let s = a.wait_session(&ta, id, |s| s["status"] == "stopped");
    assert!(s["reason"].as_str().unwrap_or("").contains("e-stop"), "{s}");
    let s = b.get(&format!("/sessions/{on_b}"), Some(&tb)).expect(200);
    assert_eq!(s["status"], "running", "{s}");
    assert_eq!(b.get("/device", Some(&tb)).expect(200)["state"], "running");
    // Only its robot's node stops it.
    let why = a
        .post(&format!("/sessions/{on_b}/stop"), Some(&ta), &Value::Null)
        .problem(409);
    assert!(why.contains("robot-b"), "{why}");
    b.post(&format!("/sessions/{on_b}/stop"), Some(&tb), &Value::Null)
        .expect(200);
}

#[test]
fn a_node_killed_mid_session_is_interrupted_when_its_heartbeat_lapses_and_the_other_completes() {
    if !shared_database("a_node_killed_mid_session") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("clinic.db");
    let lapse = ["--heartbeat-lapse-s", "3"];
    let mut a = spawn_on(&db, &[&["--robot", "robot-a"][..], &lapse].concat());
    let b = spawn_on(&db, &[&["--robot", "robot-b"][..], &lapse].concat());
    let (ta, tb) = (a.admin(), b.admin());
    let p = a.patient(&ta, "P-703");
    let on_a = session_for(&a, &ta, p, 1800.0, "robot-a");
    let on_b = session_for(&b, &tb, p, 20.0, "robot-b");
    a.post(&format!("/sessions/{on_a}/start"), Some(&ta), &Value::Null)
        .expect(200);
    a.wait_session(&ta, on_a, |s| s["samples"].as_i64().unwrap_or(0) >= 2000);
    b.post(&format!("/sessions/{on_b}/start"), Some(&tb), &Value::Null)
        .expect(200);
    a.signal_and_wait(libc::SIGKILL);

    // robot-b's node marks robot-a's record interrupted once the heartbeat is 3 s old.
    let t0 = Instant::now();
    let s = b.wait_session(&tb, on_a, |s| s["status"] == "interrupted");
    assert!(
        s["reason"].as_str().unwrap_or("").contains("heartbeat"),
        "{s}"
    );
    assert!(
        s["samples"].as_i64().unwrap() >= 2000,
        "its chunks are kept: {s}"
    );
    eprintln!(
        "interrupted {:.1} s after the kill was seen",
        t0.elapsed().as_secs_f64()
    );
    let r = wait_robot(&b, &tb, "robot-a", |r| r["state"] == "offline");
    assert!(r["heartbeat_age_s"].as_f64().unwrap() >= 3.0, "{r}");
    // The other robot's session goes on to the end.
    let s = b.wait_session(&tb, on_b, |s| s["status"] != "running");
    assert_eq!(s["status"], "completed", "{s}");
    // Its metrics come from the chunks it kept.
    let s = b.wait_session(&tb, on_a, |s| !s["metrics"].is_null());
    assert!(s["metrics"].is_object(), "{s}");

    // robot-a's node comes back: its robot is idle again and its record stays interrupted.
    let a2 = spawn_on(&db, &[&["--robot", "robot-a"][..], &lapse].concat());
    let ta2 = a2.admin();
    wait_robot(&b, &tb, "robot-a", |r| r["state"] == "idle");
    let s = a2.get(&format!("/sessions/{on_a}"), Some(&ta2)).expect(200);
    assert_eq!(s["status"], "interrupted", "{s}");
}

#[test]
fn an_estop_sent_to_any_node_reaches_the_robots_node() {
    // This node's robot by name: as POST /estop.
    let app = spawn_app();
    let t = app.admin();
    let e = app
        .post("/robots/robot-1/estop", Some(&t), &Value::Null)
        .expect(200);
    assert_eq!(e["device"]["state"], "estop", "{e}");
    app.post("/robots/robot-9/estop", Some(&t), &Value::Null)
        .problem(404);
    app.post("/robots/robot-1/estop", None, &Value::Null)
        .problem(401);
    if !shared_database("an_estop_sent_to_any_node_reaches_the_robots_node") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("clinic.db");
    let mut a = spawn_on(&db, &["--robot", "robot-a"]);
    let b = spawn_on(&db, &["--robot", "robot-b"]);
    let (ta, tb) = (a.admin(), b.admin());
    let p = a.patient(&ta, "P-704");
    let id = session_for(&a, &ta, p, 1800.0, "robot-a");
    a.post(&format!("/sessions/{id}/start"), Some(&ta), &Value::Null)
        .expect(200);
    // Sent to robot-b's node, with robot-b's node's token: robot-a's node answers.
    let r = b.post("/robots/robot-a/estop", Some(&tb), &Value::Null);
    let e = r.expect(200);
    assert_eq!(e["device"]["state"], "estop", "robot-a's device: {e}");
    assert_eq!(e["device"]["session_id"], Value::Null, "{e}");
    let s = a.wait_session(&ta, id, |s| s["status"] != "running");
    assert_eq!(
        (s["status"].clone(), s["reason"].clone()),
        (json!("stopped"), json!("e-stop"))
    );
    assert_eq!(a.get("/device", Some(&ta)).expect(200)["state"], "estop");
    assert_eq!(b.get("/device", Some(&tb)).expect(200)["state"], "idle");
    // Without credentials the relay carries none, and robot-a's node refuses.
    b.post("/robots/robot-a/estop", None, &Value::Null)
        .problem(401);
    // A node that does not answer: 502, saying the robot may still move.
    a.signal_and_wait(libc::SIGKILL);
    let why = b
        .post("/robots/robot-a/estop", Some(&tb), &Value::Null)
        .problem(502);
    assert!(why.contains("may still be moving"), "{why}");
}
