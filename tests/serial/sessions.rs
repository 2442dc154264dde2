//! Sessions through `carpal serve --device serial:…` on the wall clock (so they take real time:
//! they are kept short), and the faults the emulator injects into them.
//!
//! What they need from the machine, and the name of this module says: the kernel's tty worker,
//! an ordinary SCHED_OTHER kworker, must hand the pty's bytes over within the link's 90 ms
//! timeout. On a saturated machine it does not (2 cores at load 10: each of these faulted in
//! one run or another, some before their session started), and the link then faults `device
//! timed out`, as it should. A test that meets that with no fault injected fails with
//! [`NEEDS_CPU`] (docs/device-protocol.md, "What the serial tests need").

use super::{Devsim, one_at_a_time};
use crate::app::{App, spawn_app, spawn_with_clock};
use serde_json::Value;
use std::time::{Duration, Instant};

/// Why a session with no fault injected can end `device timed out`.
const NEEDS_CPU: &str = "the link was quiet for 90 ms with no fault injected: this test needs \
    a machine whose tty worker delivers the pty's bytes within 90 ms, which a saturated one does \
    not (docs/device-protocol.md, 'What the serial tests need')";

/// A session given no fault has `status`; one that ended `device timed out` instead fails with
/// [`NEEDS_CPU`].
fn assert_unfaulted(s: &Value, status: &str) {
    if s["reason"] == "device timed out" {
        panic!("{NEEDS_CPU}: {s}");
    }
    assert_eq!(s["status"], status, "{s}");
}

/// Start a Group 1 session of `seconds`; returns (token, session id).
fn start(app: &App, seconds: f64) -> (String, i64) {
    let t = app.admin();
    let patient = app.patient(&t, "P-SER");
    let id = app.schedule(&t, patient, seconds);
    let r = app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null);
    if r.status != 200 {
        no_timeout(&app.get("/device", Some(&t)).expect(200));
    }
    r.expect(200);
    (t, id)
}

/// A server on `dev`'s port, on the wall clock, with a database of its own.
///
/// Its lateness limit is the loosest `serve` takes ([`LATE_PERIODS_MAX`]): these tests are of
/// the serial path, not of the machine's timing, and the shared VMs they run on do not keep
/// the default: on an idle 2-core VM, `carpal bench rt` (the loop alone, no server) saw up to
/// 57 periods late in 1000 where the default trips above 50, with steal time on the control
/// thread's CPU (docs/realtime.md, "The supervisor"); these sessions then faulted in CI. The
/// trip itself is tested with given latencies (`rt::supervisor`'s tests).
fn server(dev: &Devsim) -> App {
    let dir = tempfile::tempdir().unwrap().keep();
    let device = format!("serial:{}", dev.port.display());
    let late = LATE_PERIODS_MAX.to_string();
    let args = ["--device", &device, "--late-periods-max", &late];
    spawn_with_clock(&dir.join("carpal.db"), "wall", &args)
}

/// The loosest lateness limit `serve` takes (periods in 1000).
const LATE_PERIODS_MAX: u32 = 500;

/// Fail with [`NEEDS_CPU`] if `GET /device` shows the link timed out.
fn no_timeout(d: &Value) {
    if d["fault"] == "device timed out" {
        panic!("{NEEDS_CPU}: {d}");
    }
}

fn wait_samples(app: &App, t: &str, id: i64, n: i64) {
    let t0 = Instant::now();
    loop {
        let s = app.get(&format!("/sessions/{id}"), Some(t)).expect(200);
        if s["samples"].as_i64().unwrap() >= n {
            return;
        }
        assert_unfaulted(&s, "running");
        assert!(t0.elapsed() < Duration::from_secs(20), "{s}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Poll `GET /device` until `done` holds (20 s at most: only so that a broken counter fails the
/// test instead of hanging it).
fn wait_device(app: &App, t: &str, what: &str, done: impl Fn(&Value) -> bool) {
    let t0 = Instant::now();
    loop {
        let d = app.get("/device", Some(t)).expect(200);
        if done(&d) {
            return;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "never {what}: {d}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A fault mid-session: the session ends faulted with `reason`, keeps its samples, and the
/// robot is in its safe state.
fn assert_faulted(app: &App, t: &str, id: i64, reason: &str) -> Value {
    let s = app.wait_session(t, id, |s| s["status"] != "running");
    assert_eq!(s["status"], "faulted", "{s}");
    assert!(s["reason"].as_str().unwrap().contains(reason), "{s}");
    let n = s["samples"].as_i64().unwrap();
    assert!(n >= 1000, "{s}");
    let csv = app.get(&format!("/sessions/{id}/samples.csv"), Some(t));
    assert_eq!(
        crate::app::csv_table(&csv.text).lines().count() as i64 - 1,
        n,
        "every sample kept"
    );
    let d = app.get("/device", Some(t)).expect(200);
    assert_eq!(d["state"], "faulted", "{d}");
    assert!(d["fault"].as_str().unwrap().contains(reason), "{d}");
    s
}

#[test]
fn a_group1_session_over_the_serial_path_matches_the_in_process_robot() {
    let _one = one_at_a_time();
    let dev = Devsim::start();
    let app = server(&dev);
    let d = app.get("/device", Some(&app.admin())).expect(200);
    assert_eq!(
        (d["mode"].as_str(), d["state"].as_str()),
        (Some("serial"), Some("idle")),
        "{d}"
    );
    let (t, id) = start(&app, 15.0);
    let s = app.wait_session(&t, id, |s| s["status"] != "running");
    assert_unfaulted(&s, "completed");
    assert_eq!(s["samples"], 15_000);

    // The same session on the in-process simulated robot.
    let sim = spawn_app();
    let (ts, sid) = start(&sim, 15.0);
    let r = sim.wait_session(&ts, sid, |s| s["status"] == "completed");
    for j in ["FE", "AA"] {
        let (a, b) = (&s["metrics"][j], &r["metrics"][j]);
        let rmse = (
            a["rmse_deg"].as_f64().unwrap(),
            b["rmse_deg"].as_f64().unwrap(),
        );
        let e_m = (
            a["e_m_deg"].as_f64().unwrap(),
            b["e_m_deg"].as_f64().unwrap(),
        );
        // Tolerance: the serial path adds up to a period of latency and quantises θ̇ to
        // 0.1 deg/s; RMSE within 0.03 deg, e_m within 0.15 deg.
        assert!(
            (rmse.0 - rmse.1).abs() < 0.03,
            "{j} RMSE serial {} vs in-process {}",
            rmse.0,
            rmse.1
        );
        assert!(
            (e_m.0 - e_m.1).abs() < 0.15,
            "{j} e_m serial {} vs in-process {}",
            e_m.0,
            e_m.1
        );
    }
    let d = app.get("/device", Some(&t)).expect(200);
    assert!(d["link"]["measurements"].as_u64().unwrap() > 10_000, "{d}");
}

#[test]
fn corrupted_bytes_are_counted_and_the_session_goes_on() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let app = server(&dev);
    let (t, id) = start(&app, 4.0);
    wait_samples(&app, &t, id, 1000);
    dev.fault("corrupt 30");
    let s = app.wait_session(&t, id, |s| s["status"] != "running");
    assert_unfaulted(&s, "completed");
    // GET /device publishes the link's counters once a second.
    wait_device(&app, &t, "counted the 30 corrupted frames", |d| {
        d["link"]["rejected"].as_u64() >= Some(30) && d["link"]["lost"].as_u64() >= Some(30)
    });
}

/// A 30 s session a second into its run, then `fault` from the emulator: the session must end
/// faulted with `reason`. Returns the emulator, the server and the token, for what follows.
fn fault_a_running_session(fault: &str, reason: &str) -> (Devsim, App, String) {
    let mut dev = Devsim::start();
    let app = server(&dev);
    let (t, id) = start(&app, 30.0);
    wait_samples(&app, &t, id, 1000);
    dev.fault(fault);
    assert_faulted(&app, &t, id, reason);
    (dev, app, t)
}

#[test]
fn a_frozen_sensor_faults_the_session_as_stale() {
    let _one = one_at_a_time();
    fault_a_running_session("freeze", "no new sensor sample");
}

#[test]
fn a_bridge_that_stops_answering_faults_the_session() {
    let _one = one_at_a_time();
    fault_a_running_session("silence", "timed out");
}

#[test]
fn a_port_that_disappears_faults_the_session_and_the_link_comes_back() {
    let _one = one_at_a_time();
    let (mut dev, app, t) = fault_a_running_session("disappear", "disconnected");
    dev.fault("reappear");
    // The device reconnects by itself; a reset then clears the latched fault.
    wait_device(&app, &t, "reconnected", |d| {
        d["link"]["reconnects"].as_u64() >= Some(1)
    });
    let r = app
        .post("/device/reset", Some(&t), &Value::Null)
        .expect(200);
    assert_eq!(r["state"], "idle", "{r}");
}

#[test]
fn the_emulators_watchdog_vents_when_the_server_dies() {
    let _one = one_at_a_time();
    let dev = Devsim::start();
    let mut app = server(&dev);
    let (t, id) = start(&app, 30.0);
    // Killed once the bridge reports itself armed (not vented), not a second later: the less
    // time on the wall clock, the less a loaded machine can end the session first.
    wait_samples(&app, &t, id, 1);
    wait_device(&app, &t, "saw the bridge armed", |d| {
        no_timeout(d);
        d["safe_state"] == false
    });
    app.signal_and_wait(libc::SIGKILL);
    dev.expect_line("watchdog: vented");
}
