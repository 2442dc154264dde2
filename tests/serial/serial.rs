//! The serial path end to end: `carpal devsim` serves the simulated robot on a pty, `carpal
//! serve --device serial:…` drives it (wall clock, so these sessions take real time: they are
//! kept short), and the emulator injects faults on request.
//!
//! What the sessions need from the machine: the kernel's tty worker, an ordinary SCHED_OTHER
//! kworker, must hand the pty's bytes over within the link's 90 ms timeout. On a saturated
//! machine it does not always (2 cores at load 10: a 15 s session faulted in each of two runs),
//! and a session then faults `device timed out`, as it should. A session that faults so with no
//! fault injected fails with [`NEEDS_CPU`] (docs/device-protocol.md, "What the serial tests
//! need").

use crate::app::{App, spawn_app, spawn_with_clock};
use carpal_control::plant::PlantParams;
use carpal_server::device::serial::{Link, SerialConfig, SerialDevice};
use carpal_server::device::{Device, DeviceError, DeviceMeasurement};
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Mutex, MutexGuard, mpsc};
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

/// One wall-clock server and emulator at a time.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_at_a_time() -> MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running `carpal devsim --port PATH`, with its stdin for faults and its stdout lines.
struct Devsim {
    child: Child,
    stdin: ChildStdin,
    lines: mpsc::Receiver<String>,
    port: PathBuf,
    _dir: tempfile::TempDir,
}

impl Devsim {
    fn start() -> Devsim {
        let dir = tempfile::tempdir().unwrap();
        let port = dir.path().join("robot");
        let mut child = Command::new(env!("CARGO_BIN_EXE_carpal"))
            .args(["devsim", "--port"])
            .arg(&port)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("devsim starts");
        let stdin = child.stdin.take().unwrap();
        let out = BufReader::new(child.stdout.take().unwrap());
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for l in out.lines().map_while(Result::ok) {
                let _ = tx.send(l);
            }
        });
        let d = Devsim {
            child,
            stdin,
            lines,
            port,
            _dir: dir,
        };
        d.expect_line("pty: ");
        d
    }

    /// Wait (10 s at most) for a line starting with `prefix`.
    fn expect_line(&self, prefix: &str) -> String {
        let t0 = Instant::now();
        loop {
            let left = Duration::from_secs(10).saturating_sub(t0.elapsed());
            let l = self
                .lines
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("devsim never printed {prefix:?}"));
            if l.starts_with(prefix) {
                return l;
            }
        }
    }

    fn fault(&mut self, cmd: &str) {
        writeln!(self.stdin, "{cmd}").unwrap();
        self.expect_line(&format!("ok: {cmd}"));
    }

    /// The emulator's own counters (`stats`): frames written, dropped, not written.
    fn stats(&mut self) -> Value {
        writeln!(self.stdin, "stats").unwrap();
        let l = self.expect_line("ok: stats ");
        serde_json::from_str(&l["ok: stats ".len()..]).unwrap()
    }

    fn server(&self) -> App {
        let dir = tempfile::tempdir().unwrap().keep();
        let device = format!("serial:{}", self.port.display());
        spawn_with_clock(&dir.join("carpal.db"), "wall", &["--device", &device])
    }
}

impl Drop for Devsim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Start a Group 1 session of `seconds`; returns (token, session id).
fn start(app: &App, seconds: f64) -> (String, i64) {
    let t = app.admin();
    let patient = app.patient(&t, "P-SER");
    let id = app.schedule(&t, patient, seconds);
    app.post(&format!("/sessions/{id}/start"), Some(&t), &Value::Null)
        .expect(200);
    (t, id)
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
    assert_eq!(csv.text.lines().count() as i64 - 1, n, "every sample kept");
    let d = app.get("/device", Some(t)).expect(200);
    assert_eq!(d["state"], "faulted", "{d}");
    assert!(d["fault"].as_str().unwrap().contains(reason), "{d}");
    s
}

#[test]
fn a_group1_session_over_the_serial_path_matches_the_in_process_robot_given_cpu_to_spare() {
    let _one = one_at_a_time();
    let dev = Devsim::start();
    let app = dev.server();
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
    let app = dev.server();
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

#[test]
fn a_frozen_sensor_faults_the_session_as_stale() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let app = dev.server();
    let (t, id) = start(&app, 30.0);
    wait_samples(&app, &t, id, 1000);
    dev.fault("freeze");
    assert_faulted(&app, &t, id, "no new sensor sample");
}

#[test]
fn a_bridge_that_stops_answering_faults_the_session() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let app = dev.server();
    let (t, id) = start(&app, 30.0);
    wait_samples(&app, &t, id, 1000);
    dev.fault("silence");
    assert_faulted(&app, &t, id, "timed out");
}

#[test]
fn a_port_that_disappears_faults_the_session_and_the_link_comes_back() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let app = dev.server();
    let (t, id) = start(&app, 30.0);
    wait_samples(&app, &t, id, 1000);
    dev.fault("disappear");
    assert_faulted(&app, &t, id, "disconnected");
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
    let mut app = dev.server();
    let (t, id) = start(&app, 30.0);
    // Killed once the bridge reports itself armed (not vented), not a second later: the less
    // time on the wall clock, the less a loaded machine can end the session first.
    wait_samples(&app, &t, id, 1);
    wait_device(&app, &t, "saw the bridge armed", |d| {
        d["safe_state"] == false
    });
    app.signal_and_wait(libc::SIGKILL);
    dev.expect_line("watchdog: vented");
}

// The device itself, driven from the test's thread as the control thread drives it: one
// period every millisecond or so, each checked for allocations. These follow the link's states
// (`SerialDevice::link`) and counters, not the clock.

/// A device config for `dev`'s port, reconnecting every 100 ms to keep the tests short.
fn serial_config(dev: &Devsim) -> SerialConfig {
    let plant = PlantParams::nominal();
    let mut cfg = SerialConfig::new(
        dev.port.to_str().unwrap(),
        plant.p0_bar(),
        plant.valve.p_max_bar,
    );
    cfg.reconnect_ms = 100;
    cfg
}

/// One control period: read; then, as the idle control thread does, the safe state on an error
/// or a (vented) write otherwise. Neither allocates nor frees memory on this thread.
fn period(d: &mut SerialDevice) -> Result<DeviceMeasurement, DeviceError> {
    let link = d.link();
    let (r, n) = crate::allocations_during(|| {
        let r = d.read();
        let _ = match r {
            Ok(_) => d.write(&[0.0; 3]),
            Err(_) => d.safe_state(),
        };
        r
    });
    assert_eq!(n, 0, "a period from {link:?} allocated or freed");
    std::thread::sleep(Duration::from_millis(1));
    r
}

/// Run periods until `done` holds (at most 20 000 of them, 20 s and more: only so that a broken
/// link fails the test instead of hanging it); the result of the last one.
fn run_until(
    d: &mut SerialDevice,
    what: &str,
    mut done: impl FnMut(&SerialDevice, &Result<DeviceMeasurement, DeviceError>) -> bool,
) -> Result<DeviceMeasurement, DeviceError> {
    for _ in 0..20_000 {
        let r = period(d);
        if done(d, &r) {
            return r;
        }
    }
    panic!(
        "never {what}: link {:?}, counters {:?}",
        d.link(),
        d.counters()
    );
}

/// Open the device on `dev` and run until measurements flow.
fn open_and_measure(dev: &Devsim) -> SerialDevice {
    // Sanity: the counter sees an allocation and its free at all.
    let (_, n) = crate::allocations_during(|| drop(std::hint::black_box(vec![1u8; 64])));
    assert_eq!(n, 2);
    let mut d = SerialDevice::open(serial_config(dev)).expect("the device opens");
    run_until(&mut d, "measured", |_, r| r.is_ok()).unwrap();
    d
}

/// Open the device on `dev` and run until measurements flow, then take the port away.
fn open_then_disappear(dev: &mut Devsim) -> SerialDevice {
    let mut d = open_and_measure(dev);
    dev.fault("disappear");
    let r = run_until(&mut d, "noticed the port was gone", |_, r| r.is_err());
    assert_eq!(r, Err(DeviceError::Disconnected));
    d
}

#[test]
fn while_the_bridge_is_gone_each_period_returns_without_waiting_for_the_handshake() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let mut d = open_then_disappear(&mut dev);
    // The port comes back, but the bridge does not answer: the handshake's three HELLOs, 100 ms
    // apart, go out over many periods, and each period returns `Disconnected` meanwhile. (When
    // the handshake ran inside one call, no call could return between two HELLOs.)
    dev.fault("silence");
    dev.fault("reappear");
    let mut hellos_seen = [false; 4];
    let r = run_until(&mut d, "gave up the handshake", |d, r| {
        assert_eq!(*r, Err(DeviceError::Disconnected));
        match d.link() {
            Link::Hello { sent, .. } => hellos_seen[usize::from(sent)] = true,
            Link::Down { .. } => return hellos_seen[3],
            Link::Up => panic!("a silent bridge cannot complete the handshake"),
        }
        false
    });
    assert_eq!(r, Err(DeviceError::Disconnected));
    assert_eq!(
        hellos_seen,
        [false, true, true, true],
        "seen between periods"
    );
    assert_eq!(d.counters().reconnects, 0);
    // The bridge answers again: the next attempt gets through.
    dev.fault("resume");
    run_until(&mut d, "reconnected", |_, r| r.is_ok()).unwrap();
    assert_eq!(d.counters().reconnects, 1);
}

#[test]
fn after_the_bridge_comes_back_the_device_reconnects_and_measurements_flow_again() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let mut d = open_then_disappear(&mut dev);
    assert_eq!(d.counters().reconnects, 0);
    dev.fault("reappear");
    let m = run_until(&mut d, "reconnected", |_, r| r.is_ok()).unwrap();
    assert_eq!(d.link(), Link::Up);
    assert_eq!(d.counters().reconnects, 1);
    // New frames and new IMU samples, and commands go out again. (Not every period need be
    // Ok: an emulator stalled for 90 ms by a loaded machine reads as a timeout.)
    let frames = d.counters().measurements;
    let _ = run_until(&mut d, "measured 200 more frames", |d, _| {
        d.counters().measurements >= frames + 200
    });
    run_until(&mut d, "read a new IMU sample", |_, r| {
        r.is_ok_and(|later| later.seq > m.seq)
    })
    .unwrap();
    assert_eq!(d.arm(), Ok(()));
    assert_eq!(d.safe_state(), Ok(()));
    assert_eq!(d.counters().reconnects, 1);
}

#[test]
fn a_different_bridge_after_the_reconnection_is_a_protocol_error() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let mut d = open_then_disappear(&mut dev);
    dev.fault("device-id 4242");
    dev.fault("reappear");
    let refused = Err(DeviceError::Protocol(
        "a different bridge answered after the reconnection",
    ));
    // At the first attempt that reaches it, and at the next: it stays a different robot.
    for what in ["refused the other bridge", "refused it again"] {
        let r = run_until(&mut d, what, |_, r| {
            r.is_err() && *r != Err(DeviceError::Disconnected)
        });
        assert_eq!(r, refused);
        assert_eq!(d.link(), Link::Down { opening: false });
        assert_eq!(d.counters().reconnects, 0);
    }
}

#[test]
fn a_bridge_whose_pressure_ceiling_is_below_the_hosts_is_refused() {
    let _one = one_at_a_time();
    let dev = Devsim::start();
    // The emulator's own ceiling is 6.0 bar: a host that asks for 6.5 hears 6.0 back.
    let mut cfg = serial_config(&dev);
    cfg.p_max_bar = 6.5;
    let Err(why) = SerialDevice::open(cfg) else {
        panic!("a bridge that would clamp below the host's ceiling was accepted");
    };
    assert!(
        why.contains("pressure ceiling is below the host's"),
        "{why}"
    );
    // The host's ceiling set to the bridge's: accepted. (Another emulator: the refused port is
    // closed by the device's own threads, a moment after `open` returns.)
    let dev = Devsim::start();
    let mut cfg = serial_config(&dev);
    cfg.p_max_bar = 6.0;
    if let Err(why) = SerialDevice::open(cfg) {
        panic!("the matching ceiling was refused: {why}");
    }
}

#[test]
fn measurements_the_bridge_drops_are_counted_as_lost() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let mut d = open_and_measure(&dev);
    let emulator = dev.stats();
    let lost = d.counters().lost;
    dev.fault("drop 25");
    run_until(&mut d, "counted the 25 as lost", |d, _| {
        d.counters().lost >= lost + 25
    });
    // The frames after the gap arrive and are used.
    let frames = d.counters().measurements;
    run_until(&mut d, "measured after the gap", |d, r| {
        r.is_ok() && d.counters().measurements > frames + 10
    });
    let lost = d.counters().lost - lost;
    let now = dev.stats();
    let delta = |k: &str| now[k].as_u64().unwrap() - emulator[k].as_u64().unwrap();
    assert_eq!(delta("dropped"), 25, "{now}");
    // Beyond the 25, only frames the emulator could not write (a loaded machine) are lost.
    let unwritten = delta("write_failed") + delta("write_partial");
    assert!(lost <= 25 + unwritten, "lost {lost}, unwritten {unwritten}");
}

#[test]
fn quit_ends_the_emulator_and_the_host_sees_the_bridge_go() {
    let _one = one_at_a_time();
    let mut dev = Devsim::start();
    let mut d = open_and_measure(&dev);
    dev.fault("quit");
    let status = dev.child.wait().unwrap();
    assert!(status.success(), "devsim ended with {status}");
    let r = run_until(&mut d, "noticed the bridge was gone", |_, r| r.is_err());
    assert_eq!(r, Err(DeviceError::Disconnected));
}
