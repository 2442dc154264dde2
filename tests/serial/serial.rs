//! The serial path end to end: `carpal devsim` serves the simulated robot on a pty and injects
//! faults on request; `carpal serve --device serial:…` drives it in sessions on the wall clock
//! ([`given_cpu_to_spare`]), and the tests below drive a [`SerialDevice`] as the control thread
//! does, one period at a time.

use carpal_control::plant::PlantParams;
use carpal_server::device::serial::{Link, SerialConfig, SerialDevice};
use carpal_server::device::{Device, DeviceError, DeviceMeasurement};
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Mutex, MutexGuard, mpsc};
use std::time::{Duration, Instant};

#[path = "sessions.rs"]
mod given_cpu_to_spare;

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
}

impl Drop for Devsim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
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
    // (A timeout may come first: a loaded machine's tty worker can hold the last frames.)
    let _ = run_until(&mut d, "noticed the port was gone", |_, r| {
        *r == Err(DeviceError::Disconnected)
    });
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
    let _ = run_until(&mut d, "counted the 25 as lost", |d, _| {
        d.counters().lost >= lost + 25
    });
    // The frames after the gap arrive and are used.
    let frames = d.counters().measurements;
    let _ = run_until(&mut d, "measured after the gap", |d, r| {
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
    // (A timeout may come first: a loaded machine's tty worker can hold the last frames.)
    let _ = run_until(&mut d, "noticed the bridge was gone", |_, r| {
        *r == Err(DeviceError::Disconnected)
    });
}
