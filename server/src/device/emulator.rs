//! `carpal devsim`: the simulated robot behind a pseudo-terminal, speaking the bridge's side of
//! the protocol (docs/device-protocol.md), so that tests and demos run the real serial path.
//! It runs the plant at 1 kHz on the wall clock, answers HELLO, applies commands, sends one
//! MEASUREMENT per millisecond, and keeps the bridge's watchdog: no valid command for the
//! configured time while armed and it vents by itself (printing `watchdog: vented`).
//!
//! Faults on request, one command per line on stdin:
//! `corrupt N` (flip a byte in each of the next N frames), `drop N` (skip the next N
//! measurements), `freeze` (repeat the last measurement: stale sensor), `silence` (send
//! nothing), `resume` (undo freeze and silence), `disappear` (close the pty: the port is gone),
//! `reappear` (a new pty behind the same `--port` link), `device-id N` (answer the next HELLOs
//! with serial number N: with `disappear` and `reappear`, a different robot), `quit`; and
//! `stats`, which answers `ok: stats {JSON}` with what the emulator did (measurements written,
//! frames the pty would not take, how late its loop ran), to tell frames never sent from frames
//! lost on the way.

use super::Device;
use super::protocol::{
    self, Decoder, Diag, Frame, HelloAck, MAX_WIRE_LEN, Measurement, Message, PROTOCOL_VERSION,
    Sender, StatusFlags,
};
use super::sim::SimDevice;
use crate::rt::clock::{now_ns, sleep_until};
use carpal_control::plant::PlantParams;
use carpal_control::trajectory::Disturbance;
use std::io::{BufRead, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::mpsc;

/// SCHED_FIFO priority of the emulator's 1 kHz loop (when permitted).
const EMULATOR_PRIORITY: u8 = 60;

/// The serial number HELLO_ACK carries until `device-id` changes it.
const DEVICE_ID: u32 = 0xCA4FA1;

/// A pseudo-terminal: the master end (ours) and the slave's path (the server's port).
struct Pty {
    master: OwnedFd,
    _slave: OwnedFd,
    path: PathBuf,
}

fn open_pty() -> Result<Pty, String> {
    let (mut m, mut s) = (0, 0);
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: openpty writes two fds and a NUL-terminated name into the buffers we pass.
    let r = unsafe {
        libc::openpty(
            &mut m,
            &mut s,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    if r != 0 {
        return Err(format!("openpty: {}", std::io::Error::last_os_error()));
    }
    // SAFETY: both fds were just opened for us and are owned from here on.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(m), OwnedFd::from_raw_fd(s)) };
    // Raw bytes both ways (no echo, no line discipline), and a master that never blocks.
    // SAFETY: termios calls on fds we own.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(slave.as_raw_fd(), &mut t) == 0 {
            libc::cfmakeraw(&mut t);
            libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &t);
        }
        let fl = libc::fcntl(master.as_raw_fd(), libc::F_GETFL);
        libc::fcntl(master.as_raw_fd(), libc::F_SETFL, fl | libc::O_NONBLOCK);
    }
    // SAFETY: openpty wrote a NUL-terminated string.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    Ok(Pty {
        master,
        _slave: slave,
        path: PathBuf::from(path),
    })
}

fn link(pty: &Pty, port: Option<&Path>) -> Result<PathBuf, String> {
    let Some(port) = port else {
        return Ok(pty.path.clone());
    };
    let _ = std::fs::remove_file(port);
    std::os::unix::fs::symlink(&pty.path, port).map_err(|e| {
        format!(
            "cannot link {} to {}: {e}",
            port.display(),
            pty.path.display()
        )
    })?;
    Ok(port.to_owned())
}

/// What the emulator itself did, for `stats` (to tell frames it never sent from frames lost
/// on the host's side).
#[derive(Default)]
struct Stats {
    /// MEASUREMENT frames written whole.
    measurements: u64,
    /// Frames the pty would not take at all (full: EAGAIN).
    write_failed: u64,
    /// Frames the pty took only in part (the rest is lost; the host sees a bad chunk).
    write_partial: u64,
    /// MEASUREMENTs skipped on request (`drop`).
    dropped: u64,
    /// Periods whose loop woke more than 1 ms after its deadline.
    late_over_1ms: u64,
    /// The latest wake-up after a deadline (µs).
    late_max_us: u64,
    /// The longest time spent reading what the host sent, in one period (µs).
    read_max_us: u64,
}

impl Stats {
    fn json(&self) -> String {
        format!(
            "{{\"measurements\":{},\"write_failed\":{},\"write_partial\":{},\"dropped\":{},\"late_over_1ms\":{},\"late_max_us\":{},\"read_max_us\":{}}}",
            self.measurements,
            self.write_failed,
            self.write_partial,
            self.dropped,
            self.late_over_1ms,
            self.late_max_us,
            self.read_max_us
        )
    }
}

/// Faults injected on request.
#[derive(Default)]
struct Faults {
    corrupt: u32,
    drop: u32,
    freeze: bool,
    silence: bool,
}

/// Run the emulator until `quit` (or forever). `port`: a symlink to create for the pty (so
/// that the path survives `reappear`); without it the pty's own path is printed.
pub fn run(port: Option<&Path>, seed: u64) -> Result<(), String> {
    let mut pty = Some(open_pty()?);
    let shown = link(pty.as_ref().ok_or("no pty")?, port)?;
    println!("pty: {}", shown.display());
    let _ = std::io::stdout().flush();
    let (tx, rx) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });

    // The bridge is a microcontroller with a timer of its own: the 1 kHz loop runs SCHED_FIFO
    // when permitted (below the host's control thread and its reader), so that other work on
    // the machine does not make it late.
    if let Ok(p) = EMULATOR_PRIORITY.try_into() {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
            set_thread_priority_and_policy, thread_native_id,
        };
        let _ = set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(p),
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        );
    }
    let mut robot = SimDevice::new(PlantParams::nominal(), seed, Disturbance::None);
    let _ = robot.safe_state();
    let mut decoder = Decoder::new(Sender::Host);
    let mut faults = Faults::default();
    let (mut configured, mut armed, mut watchdog_tripped) = (false, false, false);
    let mut watchdog_ms: u16 = 50;
    let mut device_id = DEVICE_ID;
    let (mut dp_bar, mut last_cmd_ns, mut cmd_seq) = ([0.0f64; 3], now_ns(), 0u16);
    let mut seq: u16 = 0;
    let mut frozen: Option<Measurement> = None;
    let mut diag = Diag::default();
    let t0 = now_ns();
    let mut deadline = t0;
    let mut buf = [0u8; 1024];
    let mut stats = Stats::default();
    loop {
        deadline += 1_000_000;
        sleep_until(deadline);
        let late_us = now_ns().saturating_sub(deadline) / 1000;
        stats.late_max_us = stats.late_max_us.max(late_us);
        if late_us > 1000 {
            stats.late_over_1ms += 1;
        }
        while let Ok(cmd) = rx.try_recv() {
            let mut it = cmd.split_whitespace();
            let n = |it: &mut std::str::SplitWhitespace| {
                it.next().and_then(|x| x.parse().ok()).unwrap_or(1)
            };
            match it.next() {
                Some("corrupt") => faults.corrupt = n(&mut it),
                Some("drop") => faults.drop = n(&mut it),
                Some("freeze") => faults.freeze = true,
                Some("silence") => faults.silence = true,
                Some("device-id") => device_id = n(&mut it),
                Some("resume") => {
                    faults.freeze = false;
                    faults.silence = false;
                    frozen = None;
                }
                Some("disappear") => {
                    pty = None;
                    if let Some(p) = port {
                        let _ = std::fs::remove_file(p);
                    }
                }
                Some("reappear") if pty.is_none() => {
                    let p = open_pty()?;
                    link(&p, port)?;
                    pty = Some(p);
                    decoder = Decoder::new(Sender::Host);
                    configured = false;
                }
                Some("quit") => {
                    println!("ok: quit");
                    let _ = std::io::stdout().flush();
                    return Ok(());
                }
                Some("stats") => {
                    println!("ok: stats {}", stats.json());
                    let _ = std::io::stdout().flush();
                    continue;
                }
                _ => eprintln!("devsim: unknown command {cmd:?}"),
            }
            println!("ok: {cmd}");
            let _ = std::io::stdout().flush();
        }
        let Some(p) = pty.as_ref() else { continue };
        let fd = p.master.as_raw_fd();
        // Everything the host sent.
        let mut replies: [Option<Message>; 4] = [None; 4];
        let mut nr = 0;
        let read_t0 = now_ns();
        loop {
            // Only what the line discipline holds: a read (or poll) that finds it empty waits
            // for the kernel's tty worker (`tty_buffer_flush_work`), up to tens of ms under
            // load, even on a non-blocking fd. FIONREAD does not.
            let mut avail: libc::c_int = 0;
            // SAFETY: FIONREAD writes one int; reading into our own buffer from our own fd.
            let r = unsafe {
                if libc::ioctl(fd, libc::FIONREAD, &mut avail) != 0 || avail <= 0 {
                    break;
                }
                libc::read(fd, buf.as_mut_ptr().cast(), (avail as usize).min(buf.len()))
            };
            if r <= 0 {
                break;
            }
            for &b in &buf[..r as usize] {
                let Some(f) = decoder.push(b) else { continue };
                diag.rx_frames = diag.rx_frames.wrapping_add(1);
                cmd_seq = f.seq;
                match f.message {
                    Message::Hello(h) => {
                        configured = true;
                        watchdog_ms = h.watchdog_ms.max(1);
                        watchdog_tripped = false;
                        last_cmd_ns = now_ns();
                        let version = if (h.version_min..=h.version_max).contains(&PROTOCOL_VERSION)
                        {
                            PROTOCOL_VERSION
                        } else {
                            0
                        };
                        if nr < replies.len() {
                            replies[nr] = Some(Message::HelloAck(HelloAck {
                                version,
                                device_id,
                                firmware_version: 0x0100,
                                capabilities: protocol::Capabilities(
                                    protocol::Capabilities::DIAG
                                        | protocol::Capabilities::PRESSURE_SENSORS,
                                ),
                                watchdog_ms,
                                sample_period_us: 1000,
                                imu_period_us: 2000,
                                p_max_mbar: h.p_max_mbar.min(6000),
                            }));
                            nr += 1;
                        }
                    }
                    Message::CommandDp(c) if configured => {
                        last_cmd_ns = now_ns();
                        dp_bar = c.dp_bar();
                    }
                    Message::CommandPressures(c) if configured => {
                        // The simulated robot takes ΔP about P0: the pair's half-difference.
                        last_cmd_ns = now_ns();
                        dp_bar = std::array::from_fn(|j| {
                            (f64::from(c.pa_mbar[j]) - f64::from(c.pb_mbar[j])) / 2000.0
                        });
                    }
                    Message::Vent => {
                        armed = false;
                        let _ = robot.safe_state();
                    }
                    Message::Arm if configured => {
                        armed = true;
                        watchdog_tripped = false;
                        last_cmd_ns = now_ns();
                        let _ = robot.arm();
                    }
                    Message::GetDiag if nr < replies.len() => {
                        replies[nr] = Some(Message::Diag(diag));
                        nr += 1;
                    }
                    _ => {}
                }
            }
        }
        stats.read_max_us = stats.read_max_us.max((now_ns() - read_t0) / 1000);
        let c = decoder.counters();
        diag.rx_bad_crc = (c.bad_crc + c.too_short) as u32;
        diag.rx_cobs_errors = c.cobs_errors as u32;
        diag.rx_oversize = c.oversize as u32;
        // The watchdog.
        if armed && now_ns() - last_cmd_ns > u64::from(watchdog_ms) * 1_000_000 {
            armed = false;
            watchdog_tripped = true;
            diag.watchdog_trips = diag.watchdog_trips.wrapping_add(1);
            let _ = robot.safe_state();
            println!("watchdog: vented");
            let _ = std::io::stdout().flush();
        }
        let _ = robot.write(&dp_bar);
        diag.uptime_ms = ((now_ns() - t0) / 1_000_000) as u32;
        // The measurement.
        let m = robot.read().unwrap_or_default();
        let mut status = 0u16;
        if m.status.vented {
            status |= StatusFlags::VENTED;
        }
        if watchdog_tripped {
            status |= StatusFlags::WATCHDOG_TRIPPED;
        }
        if !configured {
            status |= StatusFlags::NOT_CONFIGURED;
        }
        let fresh = Measurement {
            t_us: ((now_ns() - t0) / 1000) as u32,
            imu_seq: m.seq as u16,
            cmd_seq,
            status: StatusFlags(status),
            ..Measurement::default()
        }
        .with_values(&m.theta_deg, &m.omega_deg_s, &m.pa_bar, &m.pb_bar)
        .unwrap_or_default();
        let meas = if faults.freeze {
            *frozen.get_or_insert(fresh)
        } else {
            fresh
        };
        if faults.silence {
            continue;
        }
        for msg in replies.iter().take(nr).flatten() {
            send(fd, &mut seq, &mut faults, &mut stats, msg);
        }
        if configured {
            if faults.drop > 0 {
                faults.drop -= 1;
                stats.dropped += 1;
                seq = seq.wrapping_add(1); // lost on the way: the host sees the gap
            } else if send(
                fd,
                &mut seq,
                &mut faults,
                &mut stats,
                &Message::Measurement(meas),
            ) {
                stats.measurements += 1;
            }
        }
    }
}

/// Encode and write one frame (corrupted if a `corrupt` fault is pending); true if it was
/// written whole. A full pty buffer drops the frame (counted), as a real UART would.
fn send(fd: i32, seq: &mut u16, faults: &mut Faults, stats: &mut Stats, message: &Message) -> bool {
    *seq = seq.wrapping_add(1);
    let mut out = [0u8; MAX_WIRE_LEN];
    let Ok(n) = protocol::encode(
        &Frame {
            seq: *seq,
            message: *message,
        },
        &mut out,
    ) else {
        return false;
    };
    if faults.corrupt > 0 && n > 2 {
        faults.corrupt -= 1;
        // Any non-zero byte in place of another: the delimiters stay, the CRC fails.
        out[n / 2] = out[n / 2].wrapping_add(0x5A).max(1);
    }
    // SAFETY: writing our own buffer to our own fd.
    let w = unsafe { libc::write(fd, out.as_ptr().cast(), n) };
    if w < 0 {
        stats.write_failed += 1;
        false
    } else if (w as usize) < n {
        stats.write_partial += 1;
        false
    } else {
        true
    }
}
